//! The station's panels (egui): the instructor's set-up, demonstration controls, the live
//! practice readout, the review with the trainee's history, and the always-visible
//! emergency stop. The panels only send messages and read resources; the work happens in the
//! core plugins, which the headless tests run without any of this.

use bevy::prelude::*;
use bevy_egui::{EguiContexts, EguiPlugin, EguiPrimaryContextPass, egui};
use egui_plot::{Legend, Line, Plot, PlotPoints, Points};
use twin::board::TargetId;

use crate::config::{self, Dirs, RigChoice, StationConfig, TaskChoice};
use crate::demonstration::{DemoControl, DemoProblem, Demonstration, StartDemonstration};
use crate::models::Models;
use crate::practice::Outcome;
use crate::rig_link::RigStatus;
use crate::session::{EmergencyStop, LiveReadout, PracticeRun, ResumePractice, StartPractice};
use crate::vision::Vision;
use crate::workbench::{Workbench, WorkbenchAction};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Tab {
    #[default]
    Setup,
    Demonstrate,
    Practise,
    Review,
    Camera,
    Workbench,
}

#[derive(Resource, Default)]
struct PanelState {
    tab: Tab,
    demo_target: usize,
    ports: Vec<String>,
    cameras: Vec<(u32, String)>,
    /// The gates for the rules they were computed with.
    gates: Option<(crate::practice::Rules, Vec<crate::gates::Gate>)>,
    saved: Option<String>,
    history: Option<Vec<(String, crate::practice::TrialResult)>>,
    measurement_path: String,
    model_path: String,
    overlay_joint: usize,
    /// (revisions seen, joint) → measured and simulated series, recomputed when they change.
    overlay: Option<((usize, usize), Vec<[f64; 2]>, Vec<[f64; 2]>)>,
    /// The camera panel's image and the frame it shows.
    camera_texture: Option<(u64, egui::TextureHandle)>,
}

pub(crate) fn plugin(app: &mut App) {
    app.add_plugins(EguiPlugin::default())
        .init_resource::<PanelState>()
        .add_systems(Startup, open_on_request)
        .add_systems(EguiPrimaryContextPass, panels);
}

/// `--practise`: open on the practice page with a session started.
fn open_on_request(
    args: Option<Res<crate::cli::StationArgs>>,
    mut state: ResMut<PanelState>,
    mut start: MessageWriter<StartPractice>,
) {
    if args.as_ref().is_some_and(|a| a.practise) {
        state.tab = Tab::Practise;
        start.write(StartPractice);
    }
    if args.is_some_and(|a| a.camera) {
        state.tab = Tab::Camera;
    }
}

/// Every finished trial of `trainee` in the records database, oldest session first.
pub fn history(
    dirs: &Dirs,
    trainee: &str,
) -> Result<Vec<(String, crate::practice::TrialResult)>, String> {
    let db = records::db::Records::open(&crate::records::database_path(dirs))
        .map_err(|e| e.to_string())?;
    let sessions = db.history(trainee).map_err(|e| e.to_string())?;
    Ok(sessions
        .into_iter()
        .flat_map(|(session, trials)| {
            trials.into_iter().filter_map(move |t| {
                serde_json::from_str(&t.detail)
                    .ok()
                    .map(|r| (session.started.clone(), r))
            })
        })
        .collect())
}

#[allow(clippy::too_many_arguments)]
fn panels(
    mut contexts: EguiContexts,
    mut state: ResMut<PanelState>,
    mut settings: ResMut<StationConfig>,
    dirs: Res<Dirs>,
    rig: Res<RigStatus>,
    models: Res<Models>,
    readout: Res<LiveReadout>,
    run: Option<Res<PracticeRun>>,
    demo: Option<Res<Demonstration>>,
    demo_problem: Res<DemoProblem>,
    bench: Res<Workbench>,
    vision: Res<Vision>,
    records: Option<Res<crate::records::RecordsLink>>,
    mut out: (
        MessageWriter<EmergencyStop>,
        MessageWriter<StartPractice>,
        MessageWriter<ResumePractice>,
        MessageWriter<StartDemonstration>,
        MessageWriter<DemoControl>,
        MessageWriter<WorkbenchAction>,
    ),
) -> Result {
    let ctx = contexts.ctx_mut()?;
    let mut root = egui::Ui::new(
        ctx.clone(),
        "station".into(),
        egui::UiBuilder::new()
            .layer_id(egui::LayerId::background())
            .max_rect(ctx.viewport_rect()),
    );
    egui::Panel::top("status").show(&mut root, |ui| {
        ui.horizontal(|ui| {
            let stop = egui::Button::new(
                egui::RichText::new(" STOP ")
                    .strong()
                    .color(egui::Color32::WHITE),
            )
            .fill(egui::Color32::from_rgb(190, 20, 20));
            if ui
                .add(stop)
                .on_hover_text("Emergency stop: halts the rig at once")
                .clicked()
            {
                out.0.write(EmergencyStop);
            }
            let colour = if rig.error.is_some() {
                egui::Color32::from_rgb(240, 90, 80)
            } else {
                egui::Color32::from_rgb(120, 220, 120)
            };
            ui.colored_label(colour, &rig.line);
            ui.separator();
            match &models.problem {
                None => ui.label("models: GAIL bundle loaded"),
                Some(p) => ui.colored_label(egui::Color32::from_rgb(240, 180, 60), p),
            };
            if let Some(why) = records
                .as_ref()
                .and_then(|r| r.problem.lock().ok()?.clone())
            {
                ui.separator();
                ui.colored_label(egui::Color32::from_rgb(240, 180, 60), why);
            }
        });
        ui.horizontal(|ui| {
            for (tab, name) in [
                (Tab::Setup, "1 Set-up"),
                (Tab::Demonstrate, "2 Demonstration"),
                (Tab::Practise, "3 Practice"),
                (Tab::Review, "4 Review"),
                (Tab::Camera, "Camera"),
                (Tab::Workbench, "Workbench (engineer)"),
            ] {
                ui.selectable_value(&mut state.tab, tab, name);
            }
        });
    });
    egui::Panel::left("work")
        .min_size(330.0)
        .show(&mut root, |ui| match state.tab {
            Tab::Setup => setup(ui, &mut state, &mut settings, &dirs),
            Tab::Demonstrate => demonstrate(
                ui,
                &mut state,
                &settings,
                demo.as_deref(),
                &demo_problem,
                &mut out.3,
                &mut out.4,
            ),
            Tab::Practise => practise(
                ui,
                &settings,
                &readout,
                run.as_deref(),
                &mut out.1,
                &mut out.2,
            ),
            Tab::Review => review(ui, &mut state, &settings, &dirs, &models),
            Tab::Camera => camera(ui, &mut state, &vision),
            Tab::Workbench => workbench(ui, &mut state, &*bench, &mut out.5),
        });
    Ok(())
}

/// Each task's proficiency gate (from the experts) and the trainee's progress towards it.
fn gates_table(
    ui: &mut egui::Ui,
    state: &mut PanelState,
    settings: &StationConfig,
    models: &Models,
    history: &[(String, crate::practice::TrialResult)],
) {
    let (Some(bundle), Some(scorer)) = (&models.bundle, &models.scorer) else {
        ui.label("proficiency gates need the model bundle (its expert demonstrations)");
        return;
    };
    if state
        .gates
        .as_ref()
        .is_none_or(|(rules, _)| *rules != settings.rules)
    {
        state.gates = Some((
            settings.rules.clone(),
            crate::gates::expert_gates(bundle, scorer, &settings.rules),
        ));
    }
    let Some((_, gates)) = &state.gates else {
        return;
    };
    let trials: Vec<crate::practice::TrialResult> =
        history.iter().map(|(_, t)| t.clone()).collect();
    ui.label(format!(
        "Proficiency gates: the experts' time and score, met on {} attempts in a row",
        crate::gates::CONSECUTIVE
    ));
    egui::Grid::new("gates").striped(true).show(ui, |ui| {
        for h in ["task", "time ≤", "score ≥", "attempts", "progress"] {
            ui.strong(h);
        }
        ui.end_row();
        for gate in gates {
            let p = crate::gates::progress(gate, &trials);
            ui.label(gate.target.to_string());
            ui.label(format!("{:.1} s", gate.max_time_s));
            ui.label(format!("{:.0}", gate.min_score));
            ui.label(p.attempts.to_string());
            if p.passed {
                ui.colored_label(egui::Color32::from_rgb(120, 220, 120), "passed");
            } else {
                ui.label(format!("{} of {}", p.streak, crate::gates::CONSECUTIVE));
            }
            ui.end_row();
        }
    });
}

/// The camera with the masks, the live tip error and the heading.
fn camera(ui: &mut egui::Ui, state: &mut PanelState, vision: &Vision) {
    ui.heading("Camera and vision");
    let colour = if vision.running {
        egui::Color32::from_rgb(120, 220, 120)
    } else {
        egui::Color32::from_rgb(240, 180, 60)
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
    let name =
        |t: Option<twin::board::TargetId>| t.map_or("—".to_string(), |t| t.to_string());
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

fn setup(ui: &mut egui::Ui, state: &mut PanelState, settings: &mut StationConfig, dirs: &Dirs) {
    ui.heading("Instructor set-up");
    ui.horizontal(|ui| {
        ui.label("Trainee");
        ui.text_edit_singleline(&mut settings.trainee);
    });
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
    ui.label("Task set");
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
            state.ports = link::rig::serial_ports().unwrap_or_default();
            settings.rig = RigChoice::Serial {
                port: state.ports.first().cloned().unwrap_or_default(),
            };
        }
    });
    if let RigChoice::Serial { port } = &mut settings.rig {
        ui.horizontal(|ui| {
            egui::ComboBox::from_id_salt("port")
                .selected_text(port.as_str())
                .show_ui(ui, |ui| {
                    for p in &state.ports {
                        ui.selectable_value(port, p.clone(), p);
                    }
                });
            if ui.button("refresh").clicked() {
                state.ports = link::rig::serial_ports().unwrap_or_default();
            }
        });
        if state.ports.is_empty() {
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
            state.cameras = vision::list_devices();
            let first = state.cameras.first().map_or(0, |c| c.0);
            settings.camera = crate::config::CameraChoice::Device { index: first };
        }
    });
    if let crate::config::CameraChoice::Device { index } = &mut settings.camera {
        ui.horizontal(|ui| {
            let shown = state
                .cameras
                .iter()
                .find(|c| c.0 == *index)
                .map_or(format!("camera {index}"), |c| format!("{}: {}", c.0, c.1));
            egui::ComboBox::from_id_salt("camera")
                .selected_text(shown)
                .show_ui(ui, |ui| {
                    for (i, name) in &state.cameras {
                        ui.selectable_value(index, *i, format!("{i}: {name}"));
                    }
                });
            if ui.button("refresh").clicked() {
                state.cameras = vision::list_devices();
            }
        });
        if state.cameras.is_empty() {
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

fn demonstrate(
    ui: &mut egui::Ui,
    state: &mut PanelState,
    settings: &StationConfig,
    demo: Option<&Demonstration>,
    problem: &DemoProblem,
    start: &mut MessageWriter<StartDemonstration>,
    control: &mut MessageWriter<DemoControl>,
) {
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
        start.write(StartDemonstration(targets[state.demo_target]));
    }
    if let Some(p) = &problem.0 {
        ui.colored_label(egui::Color32::from_rgb(240, 180, 60), p);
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
                control.write(if d.playing {
                    DemoControl::Pause
                } else {
                    DemoControl::Play
                });
            }
            if ui.button("step ◀").clicked() {
                control.write(DemoControl::Step(-0.05));
            }
            if ui.button("▶ step").clicked() {
                control.write(DemoControl::Step(0.05));
            }
            if ui.button("stop").clicked() {
                control.write(DemoControl::Stop);
            }
        });
        let mut speed = d.speed;
        if ui
            .add(egui::Slider::new(&mut speed, 0.1..=2.0).text("ghost speed"))
            .changed()
        {
            control.write(DemoControl::Speed(speed));
        }
        let mut looping = d.looping;
        if ui.checkbox(&mut looping, "loop").changed() {
            control.write(DemoControl::Loop(looping));
        }
    }
}

fn practise(
    ui: &mut egui::Ui,
    settings: &StationConfig,
    readout: &LiveReadout,
    run: Option<&PracticeRun>,
    start: &mut MessageWriter<StartPractice>,
    resume: &mut MessageWriter<ResumePractice>,
) {
    ui.heading("Practice");
    let Some(run) = run else {
        ui.label(format!("Trainee: {}", settings.trainee));
        ui.label("Reach each target and hold the tip on it for half a second. Any order.");
        if ui.button("▶ Start practice").clicked() {
            start.write(StartPractice);
        }
        return;
    };
    if run.ended {
        ui.label("Session complete.");
        if ui.button("▶ New session").clicked() {
            start.write(StartPractice);
        }
    }
    if let Some(why) = &run.paused {
        ui.colored_label(
            egui::Color32::from_rgb(240, 90, 80),
            format!("paused: {why}"),
        );
        if ui.button("clear and continue").clicked() {
            resume.write(ResumePractice);
        }
    }
    if let Some(p) = &run.problem {
        ui.colored_label(egui::Color32::from_rgb(240, 90, 80), p);
    }
    if !run.practice.has_discriminator() {
        ui.label("no discriminator: scored on time only");
    }
    if let Some(last) = &readout.last_result {
        let what = match last.outcome {
            Outcome::Reached => format!("reached {}", last.target.clone().unwrap_or_default()),
            Outcome::TimedOut => "time ran out".to_string(),
            Outcome::Interrupted => {
                format!("interrupted: {}", last.note.clone().unwrap_or_default())
            }
        };
        ui.strong(format!(
            "last trial: {what} in {:.1} s, score {:.1}",
            last.time_s, last.score
        ));
    }
    let remaining: Vec<String> = run
        .practice
        .remaining()
        .iter()
        .map(|t| t.to_string())
        .collect();
    ui.label(format!("to do: {}", remaining.join(" ")));
    if let Some(live) = &readout.live {
        egui::Grid::new("live").num_columns(2).show(ui, |ui| {
            ui.label("trial");
            ui.label(format!("{}", live.index + 1));
            ui.end_row();
            ui.label("heading for");
            ui.label(live.attempted.map(|t| t.to_string()).unwrap_or_default());
            ui.end_row();
            ui.label("distance");
            ui.label(
                live.distance_m
                    .map(|d| format!("{:.1} mm", d * 1e3))
                    .unwrap_or_default(),
            );
            ui.end_row();
            ui.label("time");
            ui.label(format!(
                "{:.1} / {:.0} s",
                live.elapsed_s, run.practice.rules.timeout_s
            ));
            ui.end_row();
            ui.label("D_w (expert-likeness)");
            ui.label(live.d_w.map(|d| format!("{d:.2}")).unwrap_or("–".into()));
            ui.end_row();
            ui.label("score");
            ui.label(live.score.map(|s| format!("{s:.1}")).unwrap_or("–".into()));
            ui.end_row();
            ui.label("path");
            ui.label(format!("{:.0} mm", live.path_length_m * 1e3));
            ui.end_row();
            ui.label("board contacts");
            ui.label(format!("{}", live.contacts));
            ui.end_row();
        });
    }
    ui.separator();
    trials_table(ui, run.practice.results.iter());
}

fn trials_table<'a>(
    ui: &mut egui::Ui,
    results: impl Iterator<Item = &'a crate::practice::TrialResult>,
) {
    egui::Grid::new(ui.next_auto_id())
        .striped(true)
        .show(ui, |ui| {
            for h in ["#", "target", "result", "time", "D_w", "score"] {
                ui.strong(h);
            }
            ui.end_row();
            for r in results {
                ui.label(format!("{}", r.index + 1));
                ui.label(r.target.clone().unwrap_or_default());
                ui.label(match r.outcome {
                    Outcome::Reached => "reached",
                    Outcome::TimedOut => "timed out",
                    Outcome::Interrupted => "interrupted",
                });
                ui.label(format!("{:.1} s", r.time_s));
                ui.label(r.d_w.map(|d| format!("{d:.2}")).unwrap_or("–".into()));
                ui.label(format!("{:.1}", r.score));
                ui.end_row();
            }
        });
}

fn review(
    ui: &mut egui::Ui,
    state: &mut PanelState,
    settings: &StationConfig,
    dirs: &Dirs,
    models: &Models,
) {
    ui.heading(format!("Review: {}", settings.trainee));
    if state.history.is_none() || ui.button("reload").clicked() {
        state.history = Some(history(dirs, &settings.trainee).unwrap_or_else(|e| {
            warn!("history: {e}");
            Vec::new()
        }));
    }
    let history = state.history.clone().unwrap_or_default();
    gates_table(ui, state, settings, models, &history);
    if history.is_empty() {
        ui.label("no recorded trials yet");
        return;
    }
    let reached: Vec<[f64; 2]> = history
        .iter()
        .enumerate()
        .filter(|(_, (_, r))| r.outcome == Outcome::Reached)
        .map(|(i, (_, r))| [i as f64 + 1.0, r.score])
        .collect();
    let failed: Vec<[f64; 2]> = history
        .iter()
        .enumerate()
        .filter(|(_, (_, r))| r.outcome != Outcome::Reached)
        .map(|(i, (_, r))| [i as f64 + 1.0, r.score])
        .collect();
    let sessions = history
        .iter()
        .map(|(s, _)| s)
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    ui.label(format!("{} trials in {sessions} sessions", history.len()));
    Plot::new("history")
        .height(220.0)
        .legend(Legend::default())
        .x_axis_label("trial")
        .y_axis_label("score")
        .show(ui, |plot| {
            plot.line(Line::new("score", PlotPoints::from(reached.clone())));
            plot.points(Points::new("reached", PlotPoints::from(reached)).radius(3.0));
            plot.points(
                Points::new("failed / interrupted", PlotPoints::from(failed))
                    .radius(4.0)
                    .color(egui::Color32::from_rgb(230, 80, 60)),
            );
        });
    egui::ScrollArea::vertical().show(ui, |ui| trials_table(ui, history.iter().map(|(_, r)| r)));
}

fn workbench(
    ui: &mut egui::Ui,
    state: &mut PanelState,
    bench: &Workbench,
    act: &mut MessageWriter<WorkbenchAction>,
) {
    use twin::joints::Joint;
    ui.heading("Calibration workbench");
    ui.label(
        "Compare the twin with the rig, find the missing effect, add it, watch the error fall.",
    );
    ui.horizontal(|ui| {
        ui.text_edit_singleline(&mut state.measurement_path)
            .on_hover_text("measurement CSV (t, u_*, q_*)");
        if ui.button("load").clicked() {
            act.write(WorkbenchAction::Load(state.measurement_path.clone().into()));
        }
    });
    if ui
        .button("record 30 s of standard excitation on the rig")
        .clicked()
    {
        act.write(WorkbenchAction::Record { seconds: 30.0 });
    }
    if let Some(b) = &bench.busy {
        ui.horizontal(|ui| {
            ui.spinner();
            ui.label(b);
        });
    }
    if let Some(m) = &bench.message {
        ui.label(m);
    }
    let Some((name, m)) = &bench.measurement else {
        return;
    };
    ui.label(format!(
        "{name}: {} samples at {:.0} ms",
        m.len(),
        m.period * 1e3
    ));
    if let Some(last) = bench.history.last() {
        ui.label(format!(
            "tip error {:.2} mm; fit per joint {:.0} / {:.0} / {:.0} / {:.0} %",
            last.comparison.tip_rmse_mm,
            last.comparison.fit_percent[0],
            last.comparison.fit_percent[1],
            last.comparison.fit_percent[2],
            last.comparison.fit_percent[3]
        ));
    }
    // Overlay: measured against the model's free run, one joint.
    egui::ComboBox::from_label("joint")
        .selected_text(Joint::ALL[state.overlay_joint].to_string())
        .show_ui(ui, |ui| {
            for (i, j) in Joint::ALL.iter().enumerate() {
                ui.selectable_value(&mut state.overlay_joint, i, j.to_string());
            }
        });
    let key = (bench.history.len(), state.overlay_joint);
    if state.overlay.as_ref().is_none_or(|o| o.0 != key) {
        let sim = identify::free_run(&bench.model, m);
        let stride = (m.len() / 1500).max(1);
        let j = state.overlay_joint;
        let measured = (0..m.len())
            .step_by(stride)
            .map(|i| [i as f64 * m.period, m.positions[i][j]])
            .collect();
        let simulated = (0..sim.len())
            .step_by(stride)
            .map(|i| [i as f64 * m.period, sim[i][j]])
            .collect();
        state.overlay = Some((key, measured, simulated));
    }
    if let Some((_, measured, simulated)) = &state.overlay {
        Plot::new("overlay")
            .height(160.0)
            .legend(Legend::default())
            .show(ui, |plot| {
                plot.line(Line::new("measured", PlotPoints::from(measured.clone())));
                plot.line(Line::new("twin", PlotPoints::from(simulated.clone())));
            });
    }
    if ui.button("find what is missing").clicked() {
        act.write(WorkbenchAction::Diagnose);
    }
    if let Some(d) = &bench.diagnosis {
        egui::Grid::new("candidates").striped(true).show(ui, |ui| {
            ui.strong("effect");
            ui.strong("joint");
            ui.strong("error removed");
            ui.strong("");
            ui.end_row();
            for c in d.candidates.iter().take(6) {
                ui.label(c.effect.to_string());
                ui.label(c.joint.to_string());
                ui.label(format!(
                    "{:.0} %{}",
                    100.0 * c.improvement,
                    if c.significant { "" } else { " (n.s.)" }
                ))
                .on_hover_text(&c.evidence);
                if ui.button("add").clicked() {
                    act.write(WorkbenchAction::Add(c.effect, c.joint));
                }
                ui.end_row();
            }
        });
    }
    if bench.history.len() > 1 {
        let pts: Vec<[f64; 2]> = bench
            .history
            .iter()
            .enumerate()
            .map(|(i, r)| [i as f64, r.comparison.tip_rmse_mm])
            .collect();
        ui.label("tip error per revision (mm)");
        Plot::new("error history").height(120.0).show(ui, |plot| {
            plot.line(Line::new("tip RMSE", PlotPoints::from(pts.clone())));
            plot.points(Points::new("revisions", PlotPoints::from(pts)).radius(3.0));
        });
        for r in &bench.history {
            ui.label(format!("{}: {:.3} mm", r.label, r.comparison.tip_rmse_mm));
        }
    }
    ui.horizontal(|ui| {
        ui.text_edit_singleline(&mut state.model_path);
        if ui.button("save model").clicked() {
            act.write(WorkbenchAction::Save(state.model_path.clone().into()));
        }
    });
}
