//! Camera: the board camera's image with the segmenter's masks, the live tip error and the
//! target the trainee heads for.

use bevy_egui::egui;
use egui_plot::{Line, Plot, PlotPoints};

use super::{PanelState, palette};
use crate::vision::Vision;

/// The camera with the masks, the live tip error and the heading.
pub(super) fn show(ui: &mut egui::Ui, state: &mut PanelState, vision: &Vision) {
    ui.heading("Camera and vision");
    let colour = if vision.running {
        palette::GOOD
    } else {
        palette::WARNING
    };
    ui.colored_label(colour, &vision.status);
    let Some(frame) = &vision.latest else {
        return;
    };
    let stale = state
        .camera_texture
        .as_ref()
        .is_none_or(|(seq, _)| *seq != frame.seq);
    if stale {
        let image = egui::ColorImage::from_rgb([frame.width, frame.height], &frame.overlay);
        match &mut state.camera_texture {
            Some((seq, texture)) => {
                texture.set(image, egui::TextureOptions::NEAREST);
                *seq = frame.seq;
            }
            None => {
                let texture = ui
                    .ctx()
                    .load_texture("camera", image, egui::TextureOptions::NEAREST);
                state.camera_texture = Some((frame.seq, texture));
            }
        }
    }
    if let Some((_, texture)) = &state.camera_texture {
        let width = ui.available_width().min(2.0 * frame.width as f32);
        let size = egui::vec2(width, width * frame.height as f32 / frame.width as f32);
        ui.image(egui::load::SizedTexture::new(texture.id(), size));
    }
    ui.label("shaft blue, tip yellow, targets green");
    match (frame.tip_error_mm, &frame.tip) {
        (Some(e), Some(tip)) => ui.label(format!(
            "tip error (vision vs kinematics): {e:.1} mm  [{:?}]",
            tip.method
        )),
        _ => ui.label("tip not visible"),
    };
    let name = |t: Option<twin::board::TargetId>| t.map_or("—".to_string(), |t| t.to_string());
    ui.label(format!(
        "heading for: {} (masks), {} (motion)",
        name(frame.heading_from_masks),
        name(frame.heading_from_motion)
    ));
    ui.label(format!("{:.1} frames/s", vision.fps));
    let points: Vec<[f64; 2]> = vision.error_history.iter().copied().collect();
    Plot::new("tip error")
        .height(140.0)
        .x_axis_label("s")
        .y_axis_label("mm")
        .include_y(0.0)
        .show(ui, |plot| {
            plot.line(Line::new("tip error (mm)", PlotPoints::from(points)))
        });
}
