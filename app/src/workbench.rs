//! The calibration workbench in the station: load a measurement (or record one on the rig with
//! the standard excitation), compare the twin with it, rank the physical effects the model
//! lacks, add one, refit, and watch the error history fall; save the model for training.
//! Several recordings (days of one rig) may be loaded together: the model is fitted to all but
//! one, each simulated from its own start, and judged on that one; the repeatability check
//! fits it to each alone and says per parameter whether they agree.
//!
//! The engine is `identify`; the work runs on a background thread (a diagnosis takes
//! seconds) and the result is picked up by a system, so the station never freezes.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::mpsc::{Receiver, channel};

use bevy::prelude::*;
use identify::{self, Comparison, Data, Diagnosis, FittedParameter, Split};
use twin::actuator::{ActuatorModel, EffectKind};
use twin::joints::Joint;
use twin::measurement::Measurement;

use crate::rig_link::{RigLink, RigRequest};

#[derive(Message, Clone, Debug)]
pub enum WorkbenchAction {
    /// Read a measurement file; it replaces the recordings the workbench holds.
    Load(PathBuf),
    /// Read several measurement files, fitted together; the last one validates.
    LoadTogether(Vec<PathBuf>),
    /// Read one more measurement file and fit it together with those held; it validates
    /// (the newest recording judges a model fitted to the older ones).
    AddRecording(PathBuf),
    /// With several recordings: judge the model on this one (an index into
    /// [`Workbench::recordings`]); the others estimate.
    ValidateOn(usize),
    /// Set this recording aside (an index into [`Workbench::recordings`]).
    RemoveRecording(usize),
    /// Fit the model to each recording alone and compare the parameters
    /// ([`identify::repeatability`]).
    Repeatability,
    /// Choose a measurement file in the desktop's file dialog, then read it; with `add`, it
    /// joins the recordings held instead of replacing them.
    Browse { add: bool },
    /// Record the standard excitation of this length on the rig.
    Record { seconds: f64 },
    /// Rank the missing effects on the current measurement.
    Diagnose,
    /// Add one effect and refit.
    Add(EffectKind, Joint),
    /// Add a custom term, `JOINT:NAME=EXPRESSION` (rig-model.md §3), with starting values
    /// `NAME=VALUE` separated by spaces or commas, and refit.
    AddTerm { spec: String, starts: String },
    /// Take an effect out of the model (with `replacement`, put that one in its place: its
    /// simpler form or a rival), as a diagnosis' re-examination offers, and refit.
    Remove {
        effect: EffectKind,
        joint: Joint,
        replacement: Option<EffectKind>,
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

/// A recording the workbench holds.
#[derive(Clone, Debug)]
pub struct Recording {
    /// As the panel and the messages name it: the file's path, or "recording on the rig".
    pub name: String,
    pub measurement: Measurement,
}

/// The recordings a step works on, owned so that the worker can take them.
struct FitSet {
    estimates: Vec<Measurement>,
    /// `None` with one recording: its first 70 % estimates and its last 30 % validates.
    validate: Option<Measurement>,
}

impl FitSet {
    fn new(recordings: &[Recording], validate_on: usize) -> Option<FitSet> {
        match recordings {
            [] => None,
            [one] => Some(FitSet {
                estimates: vec![one.measurement.clone()],
                validate: None,
            }),
            several => Some(FitSet {
                estimates: several
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| *i != validate_on)
                    .map(|(_, r)| r.measurement.clone())
                    .collect(),
                validate: several.get(validate_on).map(|r| r.measurement.clone()),
            }),
        }
    }

    fn data(&self) -> Data<'_> {
        match &self.validate {
            None => {
                let m = &self.estimates[0];
                Data::one_file(m, &Split::default_for(m.len()))
            }
            Some(v) => {
                let estimates: Vec<&Measurement> = self.estimates.iter().collect();
                Data::several(&estimates, v)
            }
        }
    }
}

/// Recordings too short to estimate and validate on.
const FEWEST_SAMPLES: usize = 20;

/// Reads a measurement file for the workbench, refusing one too short to fit.
fn read_recording(path: &std::path::Path) -> Result<Recording, String> {
    let measurement = Measurement::load(path).map_err(|e| e.to_string())?;
    if measurement.len() < FEWEST_SAMPLES {
        return Err(format!(
            "{}: {} samples are too few to estimate and validate",
            path.display(),
            measurement.len()
        ));
    }
    Ok(Recording {
        name: path.display().to_string(),
        measurement,
    })
}

/// Why `recordings` cannot be fitted together, if they cannot: each must hold the first's
/// joints at its period, and none may be held twice.
fn refuses_together(recordings: &[Recording]) -> Option<String> {
    let first = recordings.first()?;
    for (k, r) in recordings.iter().enumerate().skip(1) {
        if recordings[..k].iter().any(|o| o.name == r.name) {
            return Some(format!("{} is loaded already", r.name));
        }
        if let Some(why) =
            Data::refuses_together((&first.name, &first.measurement), (&r.name, &r.measurement))
        {
            return Some(why);
        }
    }
    None
}

enum Job {
    /// The recordings (read from files or recorded on the rig), which of them validates,
    /// and the current model's errors on them; for files, the recent list with them at the
    /// front.
    Measured(
        Result<(Vec<Recording>, usize, Comparison), String>,
        Option<Vec<PathBuf>>,
    ),
    Repeatability(Result<identify::Repeatability, String>),
    Diagnosis(Diagnosis),
    Fitted(String, Result<identify::FitResult, String>),
    /// The report's page, and whether a browser was started on it.
    Report(Result<(PathBuf, bool), String>),
}

#[derive(Resource)]
pub struct Workbench {
    /// In the order loaded; empty until one is read or recorded.
    pub recordings: Vec<Recording>,
    /// With several recordings, the one the model is judged on (the others estimate, each
    /// whole); with one, its own last 30 % judges it.
    pub validate_on: usize,
    /// The last repeatability check over the recordings (cleared when they change).
    pub repeatability: Option<identify::Repeatability>,
    /// Counts the changes of recordings or model, so that what is drawn from them (the
    /// overlay) is asked for again after each.
    pub changes: usize,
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
    /// The file dialog open on its own thread (it blocks until the engineer chooses), and
    /// whether the file it returns joins the recordings held.
    dialog: Option<(Mutex<Receiver<Option<PathBuf>>>, bool)>,
}

impl Default for Workbench {
    fn default() -> Self {
        Workbench {
            recordings: Vec::new(),
            validate_on: 0,
            repeatability: None,
            changes: 0,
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

    /// The recording the history's errors are of: the one that validates.
    pub fn shown(&self) -> Option<&Recording> {
        self.recordings
            .get(self.validate_on)
            .or(self.recordings.first())
    }

    /// The recordings as one name: "A", or "A + B, validated on C".
    pub fn recordings_label(&self) -> String {
        match self.recordings.as_slice() {
            [] => String::new(),
            [one] => one.name.clone(),
            several => {
                let estimates: Vec<&str> = several
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| *i != self.validate_on)
                    .map(|(_, r)| r.name.as_str())
                    .collect();
                format!(
                    "{}, validated on {}",
                    estimates.join(" + "),
                    self.shown().map_or("", |r| r.name.as_str())
                )
            }
        }
    }

    fn fit_set(&self) -> Option<FitSet> {
        FitSet::new(&self.recordings, self.validate_on)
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

    /// Gets the recordings to hold (and which validates) and compares the current model with
    /// them, both on the worker; the result replaces the workbench's recordings. `files` are
    /// the files read, for the recent list.
    fn measure(
        &mut self,
        what: &str,
        get: impl FnOnce() -> Result<(Vec<Recording>, usize), String> + Send + 'static,
        files: Vec<PathBuf>,
        recent_list: PathBuf,
    ) {
        let model = self.model.clone();
        let known = self.recent.clone();
        self.start(what, move || {
            let compared = get().and_then(|(recordings, validate_on)| {
                if let Some(why) = refuses_together(&recordings) {
                    return Err(why);
                }
                let set = FitSet::new(&recordings, validate_on)
                    .ok_or_else(|| "no recording to compare with".to_string())?;
                let c = identify::compare_data(&model, &set.data());
                Ok((recordings, validate_on, c))
            });
            // Files that read well go to the front of the recent list (written here, on the
            // worker, not in a frame).
            let recent = match &compared {
                Ok(_) if !files.is_empty() => {
                    let mut paths = files.clone();
                    paths.extend(known.into_iter().filter(|p| !files.contains(p)));
                    paths.truncate(RECENT_FILES);
                    let text: String = paths.iter().map(|p| format!("{}\n", p.display())).collect();
                    if let Some(dir) = recent_list.parent() {
                        let _ = std::fs::create_dir_all(dir);
                    }
                    if let Err(e) = twin::error::write_text(&recent_list, &text) {
                        warn!("{e}");
                    }
                    Some(paths)
                }
                _ => None,
            };
            Job::Measured(compared, recent)
        });
    }

    /// Replaces the recordings by the ones the worker read (or keeps the ones held with
    /// another validating, or one set aside), and compares the model with them.
    fn change_recordings(
        &mut self,
        what: &str,
        add: Vec<PathBuf>,
        keep: Vec<Recording>,
        validate_on: Option<usize>,
        recent_list: PathBuf,
    ) {
        let files = add.clone();
        self.measure(
            what,
            move || {
                let mut recordings = keep;
                for path in &add {
                    recordings.push(read_recording(path)?);
                }
                // The newest validates unless told otherwise.
                let last = recordings.len().saturating_sub(1);
                Ok((recordings, validate_on.unwrap_or(last).min(last)))
            },
            files,
            recent_list,
        );
    }

    fn use_recordings(&mut self, recordings: Vec<Recording>, validate_on: usize, c: Comparison) {
        self.recordings = recordings;
        self.validate_on = validate_on;
        self.history = vec![Revision {
            label: format!("{}: current model", self.recordings_label()),
            comparison: c,
            parameters: Vec::new(),
        }];
        self.diagnosis = None;
        self.repeatability = None;
        self.changes += 1;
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
    let Some((rx, add)) = &bench.dialog else {
        return;
    };
    let add = *add;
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
        Ok(path) if add => {
            actions.write(WorkbenchAction::AddRecording(path));
        }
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
    let opened = match args.workbench.as_slice() {
        [] if args.browse => WorkbenchAction::Browse { add: false },
        [] => return,
        [path] => WorkbenchAction::Load(path.clone()),
        several => WorkbenchAction::LoadTogether(several.to_vec()),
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
            WorkbenchAction::Browse { add } => {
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
                    Ok(_) => bench.dialog = Some((Mutex::new(rx), add)),
                    Err(e) => {
                        bench.message = Some(format!(
                            "the file dialog cannot start ({e}): type the path, or drop the file on the window"
                        ))
                    }
                }
            }
            WorkbenchAction::Load(path) => {
                bench.change_recordings(
                    "reading the measurement",
                    vec![path],
                    Vec::new(),
                    None,
                    recent_list(&dirs),
                );
            }
            WorkbenchAction::LoadTogether(paths) => {
                let what = format!("reading {} measurements", paths.len());
                bench.change_recordings(&what, paths, Vec::new(), None, recent_list(&dirs));
            }
            WorkbenchAction::AddRecording(path) => {
                let keep = bench.recordings.clone();
                let what = if keep.is_empty() {
                    "reading the measurement"
                } else {
                    "reading another recording"
                };
                bench.change_recordings(what, vec![path], keep, None, recent_list(&dirs));
            }
            WorkbenchAction::ValidateOn(index) => match bench.recordings.get(index) {
                Some(r) if bench.recordings.len() > 1 && index != bench.validate_on => {
                    let what = format!("comparing the model on {}", r.name);
                    let keep = bench.recordings.clone();
                    bench.change_recordings(
                        &what,
                        Vec::new(),
                        keep,
                        Some(index),
                        recent_list(&dirs),
                    );
                }
                Some(_) => {}
                None => bench.message = Some(format!("no recording #{}", index + 1)),
            },
            WorkbenchAction::RemoveRecording(index) => {
                if index >= bench.recordings.len() {
                    bench.message = Some(format!("no recording #{}", index + 1));
                    continue;
                }
                let mut keep = bench.recordings.clone();
                let removed = keep.remove(index);
                // The one validating stays so; where it is the one set aside, the newest does.
                let validate_on = match index.cmp(&bench.validate_on) {
                    std::cmp::Ordering::Less => Some(bench.validate_on - 1),
                    std::cmp::Ordering::Equal => None,
                    std::cmp::Ordering::Greater => Some(bench.validate_on),
                };
                if keep.is_empty() {
                    bench.recordings.clear();
                    bench.validate_on = 0;
                    bench.history.clear();
                    bench.diagnosis = None;
                    bench.repeatability = None;
                    bench.changes += 1;
                    bench.message = Some(format!("{} set aside: no recording left", removed.name));
                } else {
                    let what = format!("setting {} aside", removed.name);
                    bench.change_recordings(
                        &what,
                        Vec::new(),
                        keep,
                        validate_on,
                        recent_list(&dirs),
                    );
                }
            }
            WorkbenchAction::Repeatability => {
                if bench.recordings.len() < 2 {
                    bench.message = Some(
                        "the repeatability check needs two recordings or more: add another".into(),
                    );
                    continue;
                }
                let model = bench.model.clone();
                let recordings: Vec<Measurement> = bench
                    .recordings
                    .iter()
                    .map(|r| r.measurement.clone())
                    .collect();
                bench.start("fitting each recording alone", move || {
                    let refs: Vec<&Measurement> = recordings.iter().collect();
                    Job::Repeatability(identify::repeatability(&model, &refs))
                });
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
            WorkbenchAction::Diagnose => match bench.fit_set() {
                Some(set) => {
                    let model = bench.model.clone();
                    bench.start("ranking the missing effects", move || {
                        Job::Diagnosis(identify::diagnose_data(&model, &set.data()))
                    });
                }
                None => bench.message = Some("load or record a measurement first".into()),
            },
            WorkbenchAction::Add(kind, joint) => match bench.fit_set() {
                Some(set) => {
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
                        let data = set.data();
                        Job::Fitted(label, identify::fit_data(&model, &data, &change))
                    });
                }
                None => bench.message = Some("load or record a measurement first".into()),
            },
            WorkbenchAction::AddTerm { spec, starts } => {
                let term = custom_term(&spec, &starts);
                match (bench.fit_set(), term) {
                    (Some(set), Ok((joint, term))) => {
                        let model = bench.model.clone();
                        let label = format!("+ {} = {} on {joint}", term.name, term.expression());
                        let add = identify::Additions {
                            effects: Vec::new(),
                            terms: vec![(joint, term)],
                            removals: Vec::new(),
                        };
                        bench.start(&format!("fitting {label}"), move || {
                            let data = set.data();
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
                replacement,
            } => match bench.fit_set() {
                Some(set) => {
                    let model = bench.model.clone();
                    let label = match replacement {
                        Some(k) => format!("{effect} -> {k} on {joint}"),
                        None => format!("- {effect} on {joint}"),
                    };
                    let change = identify::Additions {
                        effects: replacement.map(|k| (k, joint)).into_iter().collect(),
                        terms: Vec::new(),
                        removals: vec![(effect, joint)],
                    };
                    bench.start(&format!("fitting {label}"), move || {
                        let data = set.data();
                        Job::Fitted(label, identify::fit_data(&model, &data, &change))
                    });
                }
                None => bench.message = Some("load or record a measurement first".into()),
            },
            WorkbenchAction::OpenReport => match bench.fit_set() {
                Some(set) => {
                    let model = bench.model.clone();
                    let stamp = twin::clock::now_rfc3339_utc().replace(':', "-");
                    let dir = dirs.data.join("reports").join(stamp);
                    bench.start("writing the report", move || {
                        Job::Report(write_report(&set, &model, &dir))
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
        Job::Measured(Ok((recordings, validate_on, c)), recent) => {
            if let Some(recent) = recent {
                bench.recent = recent;
            }
            bench.use_recordings(recordings, validate_on, c);
            if std::mem::take(&mut bench.diagnose_on_load)
                && let Some(set) = bench.fit_set()
            {
                let model = bench.model.clone();
                bench.start("ranking the missing effects", move || {
                    Job::Diagnosis(identify::diagnose_data(&model, &set.data()))
                });
            }
        }
        // What was held stays: a file that cannot join is refused whole.
        Job::Measured(Err(e), _) => {
            bench.diagnose_on_load = false;
            bench.message = Some(e);
        }
        Job::Repeatability(Ok(r)) => {
            let disagreeing: Vec<String> = r
                .disagreeing()
                .map(|p| format!("{} on {}", p.name, p.joint))
                .collect();
            let undetermined = r
                .parameters
                .iter()
                .filter(|p| p.agreement == identify::Agreement::Undetermined)
                .count();
            bench.message = Some(if disagreeing.is_empty() {
                format!(
                    "the recordings agree on every parameter they determine ({} of {}): no sign that the rig changed",
                    r.parameters.len() - undetermined,
                    r.parameters.len()
                )
            } else {
                format!(
                    "the recordings disagree on {}: the rig changed between them, or the model lacks an effect they excite differently",
                    disagreeing.join(", ")
                )
            });
            bench.repeatability = Some(r);
        }
        Job::Repeatability(Err(e)) => bench.message = Some(e),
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
            bench.changes += 1;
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
            Ok(measurement) => {
                let recording = Recording {
                    name: "recording on the rig".into(),
                    measurement,
                };
                bench.measure(
                    "comparing the twin with the recording",
                    move || Ok((vec![recording], 0)),
                    Vec::new(),
                    PathBuf::new(),
                )
            }
            Err(e) => bench.message = Some(format!("recording failed: {e}")),
        }
    }
}

/// The report of `model` on the recordings in `dir`, by the same library `rig calibrate
/// report` calls, with the recordings and the model written beside it so that it can be
/// regenerated; then a browser on it.
fn write_report(
    set: &FitSet,
    model: &ActuatorModel,
    dir: &std::path::Path,
) -> Result<(PathBuf, bool), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: cannot create: {e}", dir.display()))?;
    let write = |name: String, m: &Measurement| -> Result<PathBuf, String> {
        let path = dir.join(name);
        twin::error::write_text(&path, &m.to_csv()).map_err(|e| e.to_string())?;
        Ok(path)
    };
    let estimates: Vec<PathBuf> = match set.estimates.as_slice() {
        [one] => vec![write("measurement.csv".into(), one)?],
        several => several
            .iter()
            .enumerate()
            .map(|(k, m)| write(format!("measurement-{}.csv", k + 1), m))
            .collect::<Result<_, _>>()?,
    };
    let validate = match &set.validate {
        Some(v) => Some(write("validation.csv".into(), v)?),
        None => None,
    };
    let model_file = dir.join("model.toml");
    twin::model_file::save_model(model, &model_file).map_err(|e| e.to_string())?;
    let data: Vec<&std::path::Path> = estimates.iter().map(PathBuf::as_path).collect();
    let sources = report::Sources {
        data: &data,
        validate: validate.as_deref(),
        model: Some(&model_file),
    };
    report::write(dir, &sources, &set.data(), model)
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
