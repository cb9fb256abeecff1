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

/// Twelve colours told apart in one plot, a task each (the lab's CUSUM curves).
const SERIES: [Color32; 12] = [
    Color32::from_rgb(31, 119, 180),
    Color32::from_rgb(255, 127, 14),
    Color32::from_rgb(44, 160, 44),
    Color32::from_rgb(214, 39, 40),
    Color32::from_rgb(148, 103, 189),
    Color32::from_rgb(140, 86, 75),
    Color32::from_rgb(227, 119, 194),
    Color32::from_rgb(127, 127, 127),
    Color32::from_rgb(188, 189, 34),
    Color32::from_rgb(23, 190, 207),
    Color32::from_rgb(250, 200, 80),
    Color32::from_rgb(120, 200, 255),
];

pub fn series(i: usize) -> Color32 {
    SERIES[i % SERIES.len()]
}
