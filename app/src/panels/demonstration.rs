//! 2 Demonstration: choose a target; the rig replays the GAIL demonstration while the trainee
//! holds the handle, and the ghost tool plays it in the scene.

use bevy_egui::egui;

use super::{PanelState, Requests, Shown, palette};
use crate::config::StationConfig;
use crate::demonstration::{DemoControl, StartDemonstration};

pub(super) fn show(
    ui: &mut egui::Ui,
    state: &mut PanelState,
    settings: &StationConfig,
    shown: &Shown,
    send: &mut Requests,
) {
    let demo = shown.demo.as_deref();
    let problem = &*shown.demo_problem;
    ui.heading("Demonstration");
    ui.label("The ghost tool shows the expert-like motion; the rig replays it while you hold the handle.");
    let targets = settings.tasks.targets().unwrap_or_default();
    if targets.is_empty() {
        ui.label("choose tasks in set-up first");
        return;
    }
    state.demo_target = state.demo_target.min(targets.len() - 1);
    egui::ComboBox::from_label("target")
        .selected_text(targets[state.demo_target].to_string())
        .show_ui(ui, |ui| {
            for (i, t) in targets.iter().enumerate() {
                ui.selectable_value(&mut state.demo_target, i, t.to_string());
            }
        });
    if ui.button("▶ Demonstrate on the rig").clicked() {
        send.start_demonstration
            .write(StartDemonstration(targets[state.demo_target]));
    }
    if let Some(p) = &problem.0 {
        ui.colored_label(palette::WARNING, p);
    }
    if let Some(d) = demo {
        ui.separator();
        ui.label(if d.waiting_for_rig {
            "the rig is moving slowly to the start…".to_string()
        } else {
            format!(
                "{}: {:.2} / {:.2} s",
                d.target,
                d.t,
                d.trajectory.duration()
            )
        });
        ui.horizontal(|ui| {
            if ui
                .button(if d.playing { "pause" } else { "play" })
                .clicked()
            {
                send.demo_control.write(if d.playing {
                    DemoControl::Pause
                } else {
                    DemoControl::Play
                });
            }
            if ui.button("step ◀").clicked() {
                send.demo_control.write(DemoControl::Step(-0.05));
            }
            if ui.button("▶ step").clicked() {
                send.demo_control.write(DemoControl::Step(0.05));
            }
            if ui.button("stop").clicked() {
                send.demo_control.write(DemoControl::Stop);
            }
        });
        let mut speed = d.speed;
        if ui
            .add(egui::Slider::new(&mut speed, 0.1..=2.0).text("ghost speed"))
            .changed()
        {
            send.demo_control.write(DemoControl::Speed(speed));
        }
        let mut looping = d.looping;
        if ui.checkbox(&mut looping, "loop").changed() {
            send.demo_control.write(DemoControl::Loop(looping));
        }
    }
}
