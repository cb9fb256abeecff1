//! The station's panels (egui): the instructor's set-up, demonstration controls, the live
//! practice readout, the review with the trainee's history, the camera and the calibration
//! workbench, one file each, and the always-visible emergency stop.
//!
//! Panels only draw resources and send messages. Whatever takes time (the records database,
//! the proficiency gates, a free-run simulation, scanning for serial ports and cameras) is a
//! [`Lookup`] answered by a worker (`crate::lookups`); the work itself happens in the core
//! plugins, which the headless tests run without any of this.

use bevy::ecs::system::SystemParam;
use bevy::prelude::*;
use bevy_egui::{EguiContexts, EguiPlugin, EguiPrimaryContextPass, egui};

use crate::config::{Dirs, StationConfig};
use crate::demonstration::{DemoControl, DemoProblem, Demonstration, StartDemonstration};
use crate::lookups::{Answers, Lookup};
use crate::models::Models;
use crate::rig_link::RigStatus;
use crate::session::{EmergencyStop, LiveReadout, PracticeRun, ResumePractice, StartPractice};
use crate::vision::Vision;
use crate::workbench::{Workbench, WorkbenchAction};

mod camera;
mod course_editor;
mod demonstration;
mod lab;
pub mod palette;
mod practice;
mod review;
mod setup;
mod workbench;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Tab {
    #[default]
    Setup,
    Demonstrate,
    Practise,
    Review,
    Lab,
    Camera,
    Workbench,
}

/// What the panels remember between frames: choices and text being edited, never results.
#[derive(Resource, Default)]
struct PanelState {
    tab: Tab,
    demo_target: usize,
    saved: Option<String>,
    measurement_path: String,
    model_path: String,
    /// The workbench's custom term being typed, and its parameters' starting values.
    term_spec: String,
    term_starts: String,
    /// What the workbench's right column shows for each joint.
    force_view: ForceView,
    /// The camera panel's image and the frame it shows.
    camera_texture: Option<(u64, egui::TextureHandle)>,
    // What has been asked of the lookup worker, so that a frame asks once, not every frame.
    asked_ports: bool,
    asked_cameras: bool,
    /// The trainee and the records' commit count the history was asked for.
    history_asked: Option<(String, usize)>,
    gates_asked: Option<crate::practice::Rules>,
    /// The revision (history length) the overlay was asked for.
    overlay_asked: Option<usize>,
    /// The course Set-up would assign (`None`: take the assignment away).
    assign_course: Option<String>,
    /// The course being edited, unsaved.
    course_draft: Option<records::courses::Course>,
    /// The editor was closed: it no longer opens on the trainee's course by itself.
    course_editor_closed: bool,
    /// What the lab view was asked for: the rules, the CUSUM's settings, the commit count.
    lab_asked: Option<(crate::practice::Rules, records::cusum::CusumSettings, usize)>,
    /// The trainee whose CUSUM curves the lab plots.
    lab_selected: Option<String>,
}

/// What the panels read.
#[derive(SystemParam)]
struct Shown<'w> {
    dirs: Res<'w, Dirs>,
    rig: Res<'w, RigStatus>,
    models: Res<'w, Models>,
    readout: Res<'w, LiveReadout>,
    run: Option<Res<'w, PracticeRun>>,
    demo: Option<Res<'w, Demonstration>>,
    demo_problem: Res<'w, DemoProblem>,
    bench: Res<'w, Workbench>,
    vision: Res<'w, Vision>,
    records: Option<Res<'w, crate::records::RecordsLink>>,
    answers: Res<'w, Answers>,
    course: Res<'w, crate::courses::CourseState>,
    refused: Res<'w, crate::session::StartRefused>,
}

/// What the panels send.
#[derive(SystemParam)]
struct Requests<'w> {
    stop: MessageWriter<'w, EmergencyStop>,
    start_practice: MessageWriter<'w, StartPractice>,
    resume_practice: MessageWriter<'w, ResumePractice>,
    start_demonstration: MessageWriter<'w, StartDemonstration>,
    demo_control: MessageWriter<'w, DemoControl>,
    workbench: MessageWriter<'w, WorkbenchAction>,
    lookup: MessageWriter<'w, Lookup>,
}

pub(crate) fn plugin(app: &mut App) {
    app.add_plugins(EguiPlugin::default())
        .init_resource::<PanelState>()
        .add_systems(Startup, open_on_request)
        .add_systems(Update, load_dropped_files)
        .add_systems(EguiPrimaryContextPass, panels);
}

/// Asks for the trainee's history when the trainee changes or a trial has been committed since
/// the last answer (the review and the practice page share it).
fn ask_history(
    state: &mut PanelState,
    settings: &StationConfig,
    shown: &Shown,
    send: &mut Requests,
) {
    let committed = shown
        .records
        .as_ref()
        .and_then(|r| r.committed.lock().ok().map(|c| *c))
        .unwrap_or(0);
    let wanted = (settings.trainee.clone(), committed);
    if state.history_asked.as_ref() != Some(&wanted) {
        send.lookup.write(Lookup::History {
            trainee: settings.trainee.clone(),
        });
        state.history_asked = Some(wanted);
    }
}

/// What the workbench's right column plots for each joint.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
enum ForceView {
    /// The force error against the quantity it lines up with best.
    #[default]
    BestAligned,
    /// The force error against this quantity.
    Against(identify::Quantity),
    /// The free-run residual's correlation with the command at lags.
    CommandLags,
    /// The free-run residual's autocorrelation (its whiteness test).
    Autocorrelation,
}

/// A measurement dropped on the window opens in the workbench; several dropped together are
/// fitted together.
fn load_dropped_files(
    mut drops: MessageReader<bevy::window::FileDragAndDrop>,
    mut state: ResMut<PanelState>,
    mut workbench: MessageWriter<WorkbenchAction>,
) {
    let mut dropped: Vec<std::path::PathBuf> = drops
        .read()
        .filter_map(|drop| match drop {
            bevy::window::FileDragAndDrop::DroppedFile { path_buf, .. } => Some(path_buf.clone()),
            _ => None,
        })
        .collect();
    let Some(first) = dropped.first() else { return };
    state.tab = Tab::Workbench;
    state.measurement_path = first.display().to_string();
    workbench.write(if dropped.len() == 1 {
        WorkbenchAction::Load(dropped.remove(0))
    } else {
        WorkbenchAction::LoadTogether(dropped)
    });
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
    if args.as_ref().is_some_and(|a| a.camera) {
        state.tab = Tab::Camera;
    }
    if args.as_ref().is_some_and(|a| a.review) {
        state.tab = Tab::Review;
    }
    if args.as_ref().is_some_and(|a| a.lab) {
        state.tab = Tab::Lab;
    }
    if args.as_ref().is_some_and(|a| a.setup) {
        state.tab = Tab::Setup;
    }
    if args.as_ref().is_some_and(|a| a.browse) {
        state.tab = Tab::Workbench;
    }
    if let Some(path) = args.as_ref().and_then(|a| a.workbench.first()) {
        state.tab = Tab::Workbench;
        state.measurement_path = path.display().to_string();
    }
}

fn panels(
    mut contexts: EguiContexts,
    mut covered: ResMut<crate::hud::SceneCovered>,
    mut state: ResMut<PanelState>,
    mut settings: ResMut<StationConfig>,
    shown: Shown,
    mut send: Requests,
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
        status_bar(ui, &shown, &mut send);
        ui.horizontal(|ui| {
            for (tab, name) in [
                (Tab::Setup, "1 Set-up"),
                (Tab::Demonstrate, "2 Demonstration"),
                (Tab::Practise, "3 Practice"),
                (Tab::Review, "4 Review"),
                (Tab::Lab, "Lab (instructor)"),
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
            Tab::Setup => {
                // The course editor makes Set-up longer than a window.
                egui::ScrollArea::vertical().show(ui, |ui| {
                    setup::show(ui, &mut state, &mut settings, &shown, &mut send)
                });
            }
            Tab::Demonstrate => demonstration::show(ui, &mut state, &settings, &shown, &mut send),
            Tab::Practise => practice::show(ui, &mut state, &settings, &shown, &mut send),
            Tab::Review => review::show(ui, &mut state, &settings, &shown, &mut send),
            Tab::Lab => lab::show(ui, &mut state, &mut settings, &shown, &mut send),
            Tab::Camera => camera::show(ui, &mut state, &shown.vision),
            Tab::Workbench => workbench::show(ui, &mut state, &shown, &mut send),
        });
    // The workbench's and the review's plots take the central area: the engineer and the
    // instructor need them, not the board.
    let cover = matches!(state.tab, Tab::Workbench | Tab::Review | Tab::Lab);
    if covered.0 != cover {
        covered.0 = cover;
    }
    match state.tab {
        Tab::Workbench => {
            egui::CentralPanel::default_margins().show(&mut root, |ui| {
                workbench::show_plots(ui, &mut state, &shown, &mut send)
            });
        }
        Tab::Review => {
            egui::CentralPanel::default_margins()
                .show(&mut root, |ui| review::show_plots(ui, &settings, &shown));
        }
        Tab::Lab => {
            egui::CentralPanel::default_margins().show(&mut root, |ui| {
                lab::show_plots(ui, &mut state, &mut settings, &shown)
            });
        }
        _ => {}
    }
    Ok(())
}

/// The stop button, the rig's state, and any problem with the models or the records.
fn status_bar(ui: &mut egui::Ui, shown: &Shown, send: &mut Requests) {
    ui.horizontal(|ui| {
        let stop = egui::Button::new(
            egui::RichText::new(" STOP ")
                .strong()
                .color(palette::STOP_LABEL),
        )
        .fill(palette::STOP);
        if ui
            .add(stop)
            .on_hover_text("Emergency stop: halts the rig at once")
            .clicked()
        {
            send.stop.write(EmergencyStop);
        }
        let colour = if shown.rig.error.is_some() {
            palette::FAULT
        } else {
            palette::GOOD
        };
        ui.colored_label(colour, &shown.rig.line);
        ui.separator();
        match &shown.models.problem {
            None => ui.label("models: GAIL bundle loaded"),
            Some(p) => ui.colored_label(palette::WARNING, p),
        };
        if let Some(why) = shown
            .records
            .as_ref()
            .and_then(|r| r.problem.lock().ok()?.clone())
        {
            ui.separator();
            ui.colored_label(palette::WARNING, why);
        }
        if let Some(sync) = shown
            .records
            .as_ref()
            .and_then(|r| Some(r.sync_status.as_ref()?.lock().ok()?.clone()))
        {
            ui.separator();
            let colour = if sync.problem.is_some() {
                palette::WARNING
            } else {
                palette::GOOD
            };
            ui.colored_label(colour, sync.line());
        }
    });
}

/// One row per trial: number, target, outcome, time, D_w and score.
fn trials_table<'a>(
    ui: &mut egui::Ui,
    results: impl Iterator<Item = &'a crate::practice::TrialResult>,
) {
    use crate::practice::Outcome;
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
