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
/// The emergency stop button, and its label.
pub const STOP: Color32 = Color32::from_rgb(190, 20, 20);
pub const STOP_LABEL: Color32 = Color32::WHITE;
/// The line where a session starts in the review's curves.
pub const SESSION_START: Color32 = Color32::DARK_GRAY;

/// A verdict per joint: explained, missing (a candidate names the effect), unexplained.
pub const EXPLAINED: Color32 = Color32::from_rgb(60, 150, 60);
pub const MISSING: Color32 = Color32::from_rgb(200, 120, 20);
pub const UNEXPLAINED: Color32 = Color32::from_rgb(200, 50, 50);
/// In the workbench's plots: what stands out (lines up, outside the band, significant)
/// against what does not.
pub const STANDS_OUT: Color32 = Color32::from_rgb(220, 60, 60);
pub const BACKGROUND: Color32 = Color32::GRAY;
