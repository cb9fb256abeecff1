//! The calibration workbench in the station: load a measurement (or record one on the rig with
//! the standard excitation), compare the twin with it, rank the physical effects the model
//! lacks, add one, refit, and watch the error history fall; save the model for training.
//!
//! The engine is `identify`; the work runs on a background thread (a diagnosis takes
//! seconds) and the result is picked up by a system, so the station never freezes.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::mpsc::{Receiver, channel};

use bevy::prelude::*;
use identify::{self, Comparison, Diagnosis, FittedParameter, Split};
use twin::actuator::{ActuatorModel, EffectKind};
use twin::joints::Joint;
use twin::measurement::Measurement;

use crate::rig_link::{RigLink, RigRequest};

#[derive(Message, Clone, Debug)]
pub enum WorkbenchAction {
    /// Read a measurement file.
    Load(PathBuf),
    /// Choose a measurement file in the desktop's file dialog, then read it.
    Browse,
    /// Record the standard excitation of this length on the rig.
    Record { seconds: f64 },
    /// Rank the missing effects on the current measurement.
    Diagnose,
    /// Add one effect and refit.
    Add(EffectKind, Joint),
    /// Add a custom term, `JOINT:NAME=EXPRESSION` (rig-model.md §3), with starting values
    /// `NAME=VALUE` separated by spaces or commas, and refit.
    AddTerm { spec: String, starts: String },
    /// Take an effect out of the model (with `simpler`, put that one in its place), as a
    /// diagnosis' re-examination offers, and refit.
    Remove {
        effect: EffectKind,
        joint: Joint,
        simpler: Option<EffectKind>,
    },
    /// Write the current model.
    Save(PathBuf),
    /// Write the HTML report of the current model on the measurement (the report `rig
    /// calibrate report` writes) under the data directory, and open it in the browser.
    OpenReport,
}

/// One step of the error history.
#[derive(Clone, Debug, PartialEq)]
pub struct Revision {
    pub label: String,
    pub comparison: Comparison,
    /// What the fit behind this revision gave, per joint it refitted, each parameter with its
    /// standard error; empty for the model as loaded.
    pub parameters: Vec<(Joint, Vec<FittedParameter>)>,
}

enum Job {
    /// A measurement (read from a file or recorded on the rig) and the current model's
    /// errors on it; for a file, the recent list with it at the front.
    Measured(
        String,
        Result<(Measurement, Comparison), String>,
        Option<Vec<PathBuf>>,
    ),
    Diagnosis(Diagnosis),
    Fitted(String, Result<identify::FitResult, String>),
    /// The report's page, and whether a browser was started on it.
    Report(Result<(PathBuf, bool), String>),
}

#[derive(Resource)]
pub struct Workbench {
    pub measurement: Option<(String, Measurement)>,
    pub model: ActuatorModel,
    pub diagnosis: Option<Diagnosis>,
    /// Validation errors after each revision, oldest first.
    pub history: Vec<Revision>,
    pub busy: Option<String>,
    pub message: Option<String>,
    /// The measurements loaded last, newest first (kept in the config directory).
    pub recent: Vec<PathBuf>,
    /// Diagnose as soon as the measurement being read arrives (`station --workbench F
    /// --diagnose`).
    pub diagnose_on_load: bool,
    job: Option<Mutex<Receiver<Job>>>,
    /// The file dialog open on its own thread (it blocks until the engineer chooses).
    dialog: Option<Mutex<Receiver<Option<PathBuf>>>>,
}

impl Default for Workbench {
    fn default() -> Self {
        Workbench {
            measurement: None,
            model: ActuatorModel::nominal(),
            diagnosis: None,
            history: Vec::new(),
            busy: None,
            message: None,
            recent: Vec::new(),
            diagnose_on_load: false,
            job: None,
            dialog: None,
        }
    }
}

impl Workbench {
    /// Whether the file dialog is open, waiting for the engineer.
    pub fn dialog_open(&self) -> bool {
        self.dialog.is_some()
    }

    fn split(&self) -> Option<(Measurement, Split)> {
        self.measurement
            .as_ref()
            .map(|(_, m)| (m.clone(), Split::default_for(m.len())))
    }

    fn start(&mut self, what: &str, work: impl FnOnce() -> Job + Send + 'static) {
        let (tx, rx) = channel();
        // The fits' own threads inherit the worker's lowered priority.
        let spawned = crate::priority::spawn_worker("workbench", move || {
            let _ = tx.send(work());
        });
        match spawned {
            Ok(_) => {
                self.job = Some(Mutex::new(rx));
                self.busy = Some(what.to_string());
            }
            Err(e) => self.message = Some(format!("{what}: cannot start the worker: {e}")),
        }
    }

    /// Gets a measurement and compares the current model with it (a free run of the whole
    /// file), both on the worker; the result becomes the workbench's measurement.
    fn measure(
        &mut self,
        what: &str,
        name: String,
        get: impl FnOnce() -> Result<Measurement, String> + Send + 'static,
        recent: Option<(PathBuf, PathBuf)>,
    ) {
        let model = self.model.clone();
        let known = self.recent.clone();
        self.start(what, move || {
            let compared = get().map(|m| {
                let c = identify::compare(&model, &m, &Split::default_for(m.len()));
                (m, c)
            });
            // A file that read well goes to the front of the recent list (written here, on
            // the worker, not in a frame).
            let recent = match (&compared, recent) {
                (Ok(_), Some((file, list))) => {
                    let mut paths = vec![file.clone()];
                    paths.extend(known.into_iter().filter(|p| *p != file));
                    paths.truncate(RECENT_FILES);
                    let text: String = paths.iter().map(|p| format!("{}\n", p.display())).collect();
                    if let Some(dir) = list.parent() {
                        let _ = std::fs::create_dir_all(dir);
                    }
                    if let Err(e) = twin::error::write_text(&list, &text) {
                        warn!("{e}");
                    }
                    Some(paths)
                }
                _ => None,
            };
            Job::Measured(name, compared, recent)
        });
    }

    fn use_measurement(&mut self, name: String, m: Measurement, c: Comparison) {
        self.history = vec![Revision {
            label: format!("{name}: current model"),
            comparison: c,
            parameters: Vec::new(),
        }];
        self.diagnosis = None;
        self.measurement = Some((name, m));
    }
}

/// Measurements the workbench remembers.
const RECENT_FILES: usize = 5;

/// The recent list's file in the config directory.
fn recent_list(dirs: &crate::config::Dirs) -> PathBuf {
    dirs.config.join("recent-measurements.txt")
}

pub(crate) fn plugin(app: &mut App) {
    app.init_resource::<Workbench>()
        .add_message::<WorkbenchAction>()
        .add_systems(Startup, open_on_request)
        .add_systems(
            Update,
            (act, pick_up_results, pick_up_recording, pick_up_dialog).chain(),
        );
}

/// The file the dialog returned, read as if its path had been typed.
fn pick_up_dialog(mut bench: ResMut<Workbench>, mut actions: MessageWriter<WorkbenchAction>) {
    let Some(rx) = &bench.dialog else { return };
    let chosen = match rx.lock().expect("file dialog").try_recv() {
        Err(std::sync::mpsc::TryRecvError::Empty) => return,
        Err(std::sync::mpsc::TryRecvError::Disconnected) => {
            Err("the file dialog failed: type the path, or drop the file on the window")
        }
        Ok(None) => Err("no file chosen"),
        Ok(Some(path)) => Ok(path),
    };
    bench.dialog = None;
    match chosen {
        Ok(path) => {
            actions.write(WorkbenchAction::Load(path));
        }
        Err(why) => {
            bench.diagnose_on_load = false;
            bench.message = Some(why.into());
        }
    }
}

/// The recent list, and `--workbench FILE [--diagnose]`.
fn open_on_request(
    dirs: Res<crate::config::Dirs>,
    args: Option<Res<crate::cli::StationArgs>>,
    mut bench: ResMut<Workbench>,
    mut actions: MessageWriter<WorkbenchAction>,
) {
    // A short file written by the station itself: read once at start.
    if let Ok(text) = std::fs::read_to_string(recent_list(&dirs)) {
        bench.recent = text
            .lines()
            .filter(|l| !l.trim().is_empty())
            .map(PathBuf::from)
            .take(RECENT_FILES)
            .collect();
    }
    let Some(args) = args else { return };
    let opened = match &args.workbench {
        Some(path) => WorkbenchAction::Load(path.clone()),
        None if args.browse => WorkbenchAction::Browse,
        None => return,
    };
    actions.write(opened);
    bench.diagnose_on_load = args.diagnose;
}

fn act(
    mut actions: MessageReader<WorkbenchAction>,
    mut bench: ResMut<Workbench>,
    link: Option<Res<RigLink>>,
    dirs: Res<crate::config::Dirs>,
) {
    for a in actions.read() {
        if bench.busy.is_some() {
            bench.message = Some("busy: wait for the current step".into());
            continue;
        }
        bench.message = None;
        match a.clone() {
            WorkbenchAction::Browse => {
                if bench.dialog.is_some() {
                    continue;
                }
                // GTK needs a display; without one its thread never starts and the dialog
                // would wait for ever.
                if std::env::var_os("DISPLAY").is_none()
                    && std::env::var_os("WAYLAND_DISPLAY").is_none()
                {
                    bench.message = Some(
                        "no display for the file dialog: type the path, or drop the file on the window"
                            .into(),
                    );
                    bench.diagnose_on_load = false;
                    continue;
                }
                let (tx, rx) = channel();
                let start = bench
                    .recent
                    .first()
                    .and_then(|p| p.parent())
                    .map(PathBuf::from);
                let spawned = crate::priority::spawn_worker("file dialog", move || {
                    let mut dialog = rfd::FileDialog::new()
                        .set_title("Open a measurement")
                        .add_filter("measurement (CSV)", &["csv"]);
                    if let Some(dir) = start {
                        dialog = dialog.set_directory(dir);
                    }
                    let _ = tx.send(dialog.pick_file());
                });
                match spawned {
                    Ok(_) => bench.dialog = Some(Mutex::new(rx)),
                    Err(e) => {
                        bench.message = Some(format!(
                            "the file dialog cannot start ({e}): type the path, or drop the file on the window"
                        ))
                    }
                }
            }
            WorkbenchAction::Load(path) => {
                let name = path.display().to_string();
                let recent = Some((path.clone(), recent_list(&dirs)));
                bench.measure(
                    "reading the measurement",
                    name,
                    move || Measurement::load(&path).map_err(|e| e.to_string()),
                    recent,
                );
            }
            WorkbenchAction::Record { seconds } => match &link {
                Some(link) => {
                    link.request(RigRequest::Record {
                        commands: identify::standard_excitation(seconds, 0.01),
                        period: 0.01,
                    });
                    bench.busy = Some(format!("recording {seconds:.0} s of excitation on the rig"));
                }
                None => bench.message = Some("no rig to record on".into()),
            },
            WorkbenchAction::Diagnose => match bench.split() {
                Some((m, split)) => {
                    let model = bench.model.clone();
                    bench.start("ranking the missing effects", move || {
                        Job::Diagnosis(identify::diagnose(&model, &m, &split))
                    });
                }
                None => bench.message = Some("load or record a measurement first".into()),
            },
            WorkbenchAction::Add(kind, joint) => match bench.split() {
                Some((m, split)) => {
                    let model = bench.model.clone();
                    // As the diagnosis judged it: with the effects it put in their simpler
                    // form swapped in the same fit.
                    let (label, change) = match bench.diagnosis.as_ref().and_then(|d| {
                        d.candidates
                            .iter()
                            .find(|c| c.effect == kind && c.joint == joint)
                    }) {
                        Some(c) => (c.label(), c.additions()),
                        None => (
                            format!("+ {kind} on {joint}"),
                            identify::Additions::effects(&[(kind, joint)]),
                        ),
                    };
                    bench.start(&format!("fitting {label}"), move || {
                        let data = identify::Data::one_file(&m, &split);
                        Job::Fitted(label, identify::fit_data(&model, &data, &change))
                    });
                }
                None => bench.message = Some("load or record a measurement first".into()),
            },
            WorkbenchAction::AddTerm { spec, starts } => {
                let term = custom_term(&spec, &starts);
                match (bench.split(), term) {
                    (Some((m, split)), Ok((joint, term))) => {
                        let model = bench.model.clone();
                        let label = format!("+ {} = {} on {joint}", term.name, term.expression());
                        let add = identify::Additions {
                            effects: Vec::new(),
                            terms: vec![(joint, term)],
                            removals: Vec::new(),
                        };
                        bench.start(&format!("fitting {label}"), move || {
                            let data = identify::Data::one_file(&m, &split);
                            Job::Fitted(label, identify::fit_data(&model, &data, &add))
                        });
                    }
                    (None, _) => bench.message = Some("load or record a measurement first".into()),
                    (_, Err(e)) => bench.message = Some(e),
                }
            }
            WorkbenchAction::Remove {
                effect,
                joint,
                simpler,
            } => match bench.split() {
                Some((m, split)) => {
                    let model = bench.model.clone();
                    let label = match simpler {
                        Some(k) => format!("{effect} -> {k} on {joint}"),
                        None => format!("- {effect} on {joint}"),
                    };
                    let change = identify::Additions {
                        effects: simpler.map(|k| (k, joint)).into_iter().collect(),
                        terms: Vec::new(),
                        removals: vec![(effect, joint)],
                    };
                    bench.start(&format!("fitting {label}"), move || {
                        let data = identify::Data::one_file(&m, &split);
                        Job::Fitted(label, identify::fit_data(&model, &data, &change))
                    });
                }
                None => bench.message = Some("load or record a measurement first".into()),
            },
            WorkbenchAction::OpenReport => match bench.split() {
                Some((m, split)) => {
                    let model = bench.model.clone();
                    let stamp = twin::clock::now_rfc3339_utc().replace(':', "-");
                    let dir = dirs.data.join("reports").join(stamp);
                    bench.start("writing the report", move || {
                        Job::Report(write_report(&m, &split, &model, &dir))
                    });
                }
                None => bench.message = Some("load or record a measurement first".into()),
            },
            WorkbenchAction::Save(path) => {
                bench.message = Some(match twin::model_file::save_model(&bench.model, &path) {
                    Ok(()) => format!(
                        "model saved to {}; train on it with --model",
                        path.display()
                    ),
                    Err(e) => e.to_string(),
                });
            }
        }
    }
}

/// The term an engineer typed: `JOINT:NAME=EXPRESSION` and `NAME=VALUE` starting values.
fn custom_term(spec: &str, starts: &str) -> Result<(Joint, twin::custom_term::CustomTerm), String> {
    use twin::custom_term::{TermSpec, parse_assignment};
    let spec: TermSpec = spec.trim().parse()?;
    let starts = starts
        .split([',', ' '])
        .filter(|s| !s.trim().is_empty())
        .map(parse_assignment)
        .collect::<Result<Vec<_>, _>>()?;
    Ok((spec.joint, spec.build(&starts, &[])?))
}

fn pick_up_results(mut bench: ResMut<Workbench>) {
    let Some(rx) = &bench.job else { return };
    let received = rx.lock().expect("workbench job").try_recv();
    let job = match received {
        Ok(job) => job,
        Err(std::sync::mpsc::TryRecvError::Empty) => return,
        // The worker ended without an answer (it panicked): say so instead of staying busy.
        Err(std::sync::mpsc::TryRecvError::Disconnected) => {
            let what = bench.busy.take().unwrap_or_default();
            bench.job = None;
            bench.message = Some(format!("{what}: the worker stopped without a result"));
            return;
        }
    };
    bench.job = None;
    bench.busy = None;
    match job {
        Job::Measured(name, Ok((m, c)), recent) => {
            if let Some(recent) = recent {
                bench.recent = recent;
            }
            bench.use_measurement(name, m, c);
            if std::mem::take(&mut bench.diagnose_on_load)
                && let Some((m, split)) = bench.split()
            {
                let model = bench.model.clone();
                bench.start("ranking the missing effects", move || {
                    Job::Diagnosis(identify::diagnose(&model, &m, &split))
                });
            }
        }
        Job::Measured(_, Err(e), _) => bench.message = Some(e),
        Job::Diagnosis(d) => {
            let unexplained: Vec<String> = d
                .verdicts
                .iter()
                .filter(|v| v.state == identify::VerdictState::Unexplained)
                .map(|v| v.joint.to_string())
                .collect();
            bench.message = Some(
                match (d.baseline.nothing_to_judge(), d.candidates.first()) {
                    (Some(why), _) => why,
                    (None, Some(c)) if c.significant => format!(
                        "most likely missing: {} on {} ({:.0} % of the error){}",
                        c.effect,
                        c.joint,
                        100.0 * c.improvement,
                        c.replaced
                            .iter()
                            .map(|(old, simpler)| format!(", with {simpler} in {old}'s place"))
                            .collect::<String>()
                    ),
                    _ if unexplained.is_empty() => {
                        "nothing is missing: every joint is at its noise floor".into()
                    }
                    _ => format!(
                        "no catalogue effect explains {}: see the residuals, or add a term of your own",
                        unexplained.join(", ")
                    ),
                },
            );
            bench.diagnosis = Some(d);
        }
        Job::Fitted(label, Ok(fit)) => {
            bench.model = fit.model;
            let parameters = Joint::ALL
                .into_iter()
                .zip(fit.parameters)
                .filter(|(_, p)| !p.is_empty())
                .collect();
            bench.history.push(Revision {
                label,
                comparison: fit.after,
                parameters,
            });
            bench.diagnosis = None;
        }
        Job::Fitted(_, Err(e)) => bench.message = Some(e),
        Job::Report(Ok((page, opened))) => {
            bench.message = Some(if opened {
                format!(
                    "report written to {} and opened in the browser",
                    page.display()
                )
            } else {
                format!(
                    "report written to {} (no browser could be started: open it yourself)",
                    page.display()
                )
            });
        }
        Job::Report(Err(e)) => bench.message = Some(e),
    }
}

fn pick_up_recording(mut bench: ResMut<Workbench>, link: Option<Res<RigLink>>) {
    let Some(link) = link else { return };
    if let Some(result) = link.take_recording() {
        bench.busy = None;
        match result {
            Ok(m) => bench.measure(
                "comparing the twin with the recording",
                "recording on the rig".into(),
                move || Ok(m),
                None,
            ),
            Err(e) => bench.message = Some(format!("recording failed: {e}")),
        }
    }
}

/// The report of `model` on `m` in `dir`, by the same library `rig calibrate report` calls,
/// with the measurement and the model written beside it so that it can be regenerated; then
/// a browser on it.
fn write_report(
    m: &Measurement,
    split: &Split,
    model: &ActuatorModel,
    dir: &std::path::Path,
) -> Result<(PathBuf, bool), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: cannot create: {e}", dir.display()))?;
    let data = dir.join("measurement.csv");
    twin::error::write_text(&data, &m.to_csv()).map_err(|e| e.to_string())?;
    let model_file = dir.join("model.toml");
    twin::model_file::save_model(model, &model_file).map_err(|e| e.to_string())?;
    let sources = report::Sources {
        data: &data,
        validate: None,
        model: Some(&model_file),
    };
    report::write(dir, &sources, &identify::Data::one_file(m, split), model)
        .map_err(|e| format!("the report failed: {e:#}"))?;
    let page = dir.join("index.html");
    let opened = std::process::Command::new("xdg-open")
        .arg(&page)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .is_ok();
    Ok((page, opened))
}

#[cfg(test)]
mod tests {
    use bevy::ecs::system::RunSystemOnce;

    use super::*;

    /// A worker that dies (a panic in a fit) must end the busy state with a message: the
    /// workbench never waits forever on a thread that is gone.
    #[test]
    fn a_worker_that_dies_is_a_message_not_a_workbench_busy_forever() {
        let mut bench = Workbench::default();
        bench.start("ranking the missing effects", || -> Job {
            panic!("a fit that fails")
        });
        assert!(bench.busy.is_some());
        let mut world = World::new();
        world.insert_resource(bench);
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
        while world.resource::<Workbench>().busy.is_some() {
            assert!(
                std::time::Instant::now() < deadline,
                "still busy after 30 s"
            );
            std::thread::sleep(std::time::Duration::from_millis(10));
            world.run_system_once(pick_up_results).unwrap();
        }
        let message = world
            .resource::<Workbench>()
            .message
            .clone()
            .unwrap_or_default();
        assert!(
            message.contains("ranking the missing effects") && message.contains("stopped"),
            "{message}"
        );
        assert!(world.resource::<Workbench>().job.is_none());
    }
}
