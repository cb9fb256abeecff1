//! The station's colours, named by what they mean, so every panel says "warning" the same way.

use bevy_egui::egui::Color32;

/// Healthy, passed, running.
pub const GOOD: Color32 = Color32::from_rgb(120, 220, 120);
/// Needs attention but nothing stopped (a missing model, a camera being retried).
pub const WARNING: Color32 = Color32::from_rgb(240, 180, 60);
/// A fault, a pause, a rig error.
pub const FAULT: Color32 = Color32::from_rgb(240, 90, 80);
/// Failed or interrupted trials in plots.
pub const FAILED: Color32 = Color32::from_rgb(230, 80, 60);
/// The emergency stop button.
pub const STOP: Color32 = Color32::from_rgb(190, 20, 20);
