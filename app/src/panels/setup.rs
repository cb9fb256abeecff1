//! 1 Set-up (instructor): trainee, session phase and study group, task set, score weights,
//! the rig and the camera, saved in the user's config directory; and the trainee's course
//! (`course_editor`), kept in the records.

use bevy_egui::egui;
use twin::board::TargetId;

use super::{PanelState, Requests, Shown};
use crate::config::{self, RigChoice, StationConfig, TaskChoice};
use crate::lookups::Lookup;

pub(super) fn show(
    ui: &mut egui::Ui,
    state: &mut PanelState,
    settings: &mut StationConfig,
    shown: &Shown,
    send: &mut Requests,
) {
    let dirs = &*shown.dirs;
    let no_ports = Vec::new();
    let ports = shown.answers.ports.as_ref().unwrap_or(&no_ports);
    let no_cameras = Vec::new();
    let cameras = shown.answers.cameras.as_ref().unwrap_or(&no_cameras);
    ui.heading("Instructor set-up");
    ui.horizontal(|ui| {
        ui.label("Trainee");
        ui.text_edit_singleline(&mut settings.trainee);
    });
    if let Some(Ok(records)) = shown.answers.courses_of(&settings.trainee)
        && let Some(why) = &records.collision
    {
        ui.colored_label(super::palette::FAULT, why);
    }
    ui.horizontal(|ui| {
        use records::db::Phase;
        ui.label("Session");
        ui.selectable_value(&mut settings.phase, Phase::Practice, "practice");
        ui.selectable_value(&mut settings.phase, Phase::PreTest, "pre-test");
        ui.selectable_value(&mut settings.phase, Phase::PostTest, "post-test");
    })
    .response
    .on_hover_text("Study mode: the pre- and post-test are scored by eq. (7); `station study report` compares the groups");
    ui.horizontal(|ui| {
        ui.label("Study group");
        ui.add(
            egui::TextEdit::singleline(&mut settings.study_group).hint_text("none (e.g. station)"),
        );
    });
    // The course decides the task set and the phase, so it comes before them.
    ui.separator();
    super::course_editor::show(ui, state, settings, shown, send);
    ui.separator();
    ui.label("Task set");
    if let (Some((course, _)), Some(standing)) = (&shown.course.course, &shown.course.standing) {
        ui.label(format!(
            "(set by the course `{}`: {})",
            course.name,
            standing.words(course)
        ));
    }
    let mut custom = matches!(settings.tasks, TaskChoice::Custom(_));
    ui.horizontal(|ui| {
        if ui
            .radio(matches!(settings.tasks, TaskChoice::Learn), "learn T0–T7")
            .clicked()
        {
            settings.tasks = TaskChoice::Learn;
            custom = false;
        }
        if ui
            .radio(matches!(settings.tasks, TaskChoice::Play), "play T8–T11")
            .clicked()
        {
            settings.tasks = TaskChoice::Play;
            custom = false;
        }
        if ui.radio(custom, "custom").clicked() && !custom {
            settings.tasks = TaskChoice::Custom(vec!["T0".into()]);
        }
    });
    if let TaskChoice::Custom(list) = &mut settings.tasks {
        ui.horizontal_wrapped(|ui| {
            for t in TargetId::all() {
                let name = t.to_string();
                let mut on = list.contains(&name);
                if ui.checkbox(&mut on, &name).changed() {
                    if on {
                        list.push(name);
                    } else {
                        list.retain(|n| *n != name);
                    }
                }
            }
        });
    }
    ui.checkbox(
        &mut settings.free_order,
        "free order (the attempted target is recognised)",
    );
    ui.separator();
    ui.label("Live score (eq. 6): c5·D_w − c6·time");
    ui.horizontal(|ui| {
        ui.add(
            egui::DragValue::new(&mut settings.rules.c5)
                .prefix("c5 ")
                .speed(1.0),
        );
        ui.add(
            egui::DragValue::new(&mut settings.rules.c6)
                .prefix("c6 ")
                .speed(0.1),
        );
    });
    ui.horizontal(|ui| {
        ui.add(
            egui::DragValue::new(&mut settings.rules.timeout_s)
                .prefix("time per trial ")
                .suffix(" s")
                .range(5.0..=600.0),
        );
    });
    ui.separator();
    ui.label("Rig");
    let mut serial = matches!(settings.rig, RigChoice::Serial { .. });
    ui.horizontal(|ui| {
        if ui.radio(!serial, "simulated").clicked() {
            settings.rig = RigChoice::Simulated;
            serial = false;
        }
        if ui.radio(serial, "serial port").clicked() && !serial {
            send.lookup.write(Lookup::SerialPorts);
            state.asked_ports = true;
            settings.rig = RigChoice::Serial {
                port: ports.first().cloned().unwrap_or_default(),
            };
        }
    });
    if let RigChoice::Serial { port } = &mut settings.rig {
        if !state.asked_ports {
            send.lookup.write(Lookup::SerialPorts);
            state.asked_ports = true;
        }
        if port.is_empty()
            && let Some(first) = ports.first()
        {
            *port = first.clone();
        }
        ui.horizontal(|ui| {
            egui::ComboBox::from_id_salt("port")
                .selected_text(port.as_str())
                .show_ui(ui, |ui| {
                    for p in ports {
                        ui.selectable_value(port, p.clone(), p);
                    }
                });
            if ui.button("refresh").clicked() {
                send.lookup.write(Lookup::SerialPorts);
            }
        });
        if shown.answers.ports.is_none() {
            ui.label("looking for serial ports…");
        } else if ports.is_empty() {
            ui.label("no serial ports found");
        }
    }
    ui.label("(a new rig choice takes effect at the next start)");
    ui.separator();
    ui.label("Camera");
    ui.horizontal(|ui| {
        let device = matches!(settings.camera, crate::config::CameraChoice::Device { .. });
        if ui.radio(!device, "synthetic (from the twin)").clicked() {
            settings.camera = crate::config::CameraChoice::Synthetic;
        }
        if ui.radio(device, "USB camera").clicked() && !device {
            send.lookup.write(Lookup::Cameras);
            state.asked_cameras = true;
            let first = cameras.first().map_or(0, |c| c.0);
            settings.camera = crate::config::CameraChoice::Device { index: first };
        }
    });
    if let crate::config::CameraChoice::Device { index } = &mut settings.camera {
        if !state.asked_cameras {
            send.lookup.write(Lookup::Cameras);
            state.asked_cameras = true;
        }
        ui.horizontal(|ui| {
            let selected = cameras
                .iter()
                .find(|c| c.0 == *index)
                .map_or(format!("camera {index}"), |c| format!("{}: {}", c.0, c.1));
            egui::ComboBox::from_id_salt("camera")
                .selected_text(selected)
                .show_ui(ui, |ui| {
                    for (i, name) in cameras {
                        ui.selectable_value(index, *i, format!("{i}: {name}"));
                    }
                });
            if ui.button("refresh").clicked() {
                send.lookup.write(Lookup::Cameras);
            }
        });
        if shown.answers.cameras.is_none() {
            ui.label("looking for USB cameras…");
        } else if cameras.is_empty() {
            ui.label("no USB cameras found");
        }
    }
    ui.label("(the camera panel switches at once)");
    ui.separator();
    if ui.button("Save settings").clicked() {
        state.saved = Some(match config::save(&dirs.config_file(), settings) {
            Ok(()) => format!("saved to {}", dirs.config_file().display()),
            Err(e) => e.to_string(),
        });
    }
    if let Some(s) = &state.saved {
        ui.label(s);
    }
}
