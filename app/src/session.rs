//! Practice sessions in the ECS: a session starts on [`StartPractice`], every rig sample goes
//! through the [`Practice`] engine in the frame it arrives, and everything is written as it
//! happens: the samples and each trial's result go to the session file (one JSON line each,
//! synced to disk at every trial's end), so a crash or power cut loses at most the trial in
//! progress. Faults, a lost link and the emergency stop end the trial in progress as
//! interrupted, kept and marked.

use std::path::PathBuf;

use bevy::prelude::*;
use link::rig::RigEvent;
use twin::joints::JointVector;
use twin::session::{SessionEvent, SessionHeader, SessionSample, SessionWriter};

use crate::config::{Dirs, StationConfig};
use crate::models::Models;
use crate::practice::{Live, Practice, TrialResult};
use crate::rig_link::{LinkLost, ReadRig, RigLink, RigNotice, RigRequest, RigSample};

#[derive(Message, Clone, Debug, Default)]
pub struct StartPractice;

#[derive(Message, Clone, Debug, Default)]
pub struct EmergencyStop;

/// After a stop, fault or lost link: clear the rig's faults and go on with the next trial.
#[derive(Message, Clone, Debug, Default)]
pub struct ResumePractice;

/// The hand command last sent (recorded with each sample as `u`).
#[derive(Resource, Default, Clone, Copy, Debug)]
pub struct HandCommand(pub JointVector);

/// Delay from a sample arriving from the rig to the live score being updated with it.
#[derive(Clone, Copy, Debug, Default)]
pub struct Latency {
    pub samples: u64,
    pub total_us: f64,
    pub max_us: f64,
}

impl Latency {
    pub fn mean_us(&self) -> f64 {
        self.total_us / self.samples.max(1) as f64
    }
}

type WriteJob = Box<dyn FnOnce(&mut SessionWriter) -> std::io::Result<()> + Send>;

/// The session file's writer on its own thread: the ECS hands it lines and never waits on the
/// disk (a trial's `fsync` can take 100 ms on a slow disk, longer than several frames).
struct Recorder {
    jobs: std::sync::mpsc::Sender<WriteJob>,
    failed: std::sync::Arc<std::sync::Mutex<Option<String>>>,
}

impl Recorder {
    fn start(mut writer: SessionWriter, path: PathBuf) -> Recorder {
        let (jobs, rx) = std::sync::mpsc::channel::<WriteJob>();
        let failed = std::sync::Arc::new(std::sync::Mutex::new(None));
        let report = failed.clone();
        crate::priority::spawn_worker("session-writer", move || {
            for job in rx {
                if let Err(e) = job(&mut writer) {
                    *report.lock().expect("recorder") =
                        Some(format!("{}: recording stopped: {e}", path.display()));
                    break;
                }
            }
            let _ = writer.sync();
        })
        .expect("spawning the session writer");
        Recorder { jobs, failed }
    }
}

#[derive(Resource)]
pub struct PracticeRun {
    pub practice: Practice,
    pub path: PathBuf,
    pub trainee: String,
    /// When the session started (RFC 3339 UTC), as in the session file's header.
    pub started: String,
    /// The task list, e.g. "T0,T1,T2".
    pub tasks: String,
    pub phase: records::db::Phase,
    pub study_group: String,
    recorder: Option<Recorder>,
    /// The rig clock's reading at `clock_offset_s` of session time; a reconnected rig's clock
    /// starts again, and the session time carries on from where it was.
    clock_base_ms: Option<u32>,
    clock_offset_s: f64,
    last_ms: u32,
    /// Session time of the last sample (what an interruption is stamped with).
    last_t: f64,
    pub latency: Latency,
    /// A write failed: recording stopped, and the station says so.
    pub problem: Option<String>,
    pub ended: bool,
    /// Why the session is paused (after an interruption) until [`ResumePractice`].
    pub paused: Option<String>,
}

/// What the live panels show, refreshed whenever a sample is processed.
#[derive(Resource, Default, Clone, Debug)]
pub struct LiveReadout {
    pub live: Option<Live>,
    pub last_result: Option<TrialResult>,
}

/// Why the last start of a session was refused (the practice page shows it); a start that
/// goes ahead clears it.
#[derive(Resource, Default, Clone, Debug)]
pub struct StartRefused(pub Option<String>);

/// Practice runs after the rig is read, in the same frame.
#[derive(SystemSet, Debug, Clone, PartialEq, Eq, Hash)]
pub struct RunPractice;

pub(crate) fn plugin(app: &mut App) {
    app.init_resource::<HandCommand>()
        .init_resource::<LiveReadout>()
        .init_resource::<StartRefused>()
        .add_message::<StartPractice>()
        .add_message::<EmergencyStop>()
        .add_message::<ResumePractice>()
        .configure_sets(PreUpdate, RunPractice.after(ReadRig))
        .add_systems(
            PreUpdate,
            (
                start_practice,
                emergency_stop,
                resume_practice,
                feed_practice,
                interrupt_on_faults,
            )
                .chain()
                .in_set(RunPractice),
        );
}

fn targets_text(practice: &Practice) -> String {
    practice
        .remaining()
        .iter()
        .map(|t| t.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

pub fn file_safe(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() { "trainee".into() } else { s }
}

/// Why `trainee` may not start a session: no name, or one that collides with another
/// trainee's in this station's records (read now: a start is rare, and the file is local) or,
/// as the lookups last read them, on the lab's server.
fn name_problem(trainee: &str, dirs: &Dirs, answers: &crate::lookups::Answers) -> Option<String> {
    if trainee.trim().is_empty() {
        return Some("the trainee needs a name (Set-up)".into());
    }
    let here = records::db::Records::open(&crate::records::database_path(dirs))
        .ok()
        .and_then(|db| crate::lookups::name_collision(&db, trainee).ok().flatten());
    here.or_else(|| match answers.courses_of(trainee) {
        Some(Ok(r)) => r.collision.clone(),
        _ => None,
    })
}

fn start_practice(
    mut commands: Commands,
    mut starts: MessageReader<StartPractice>,
    config: Res<StationConfig>,
    dirs: Res<Dirs>,
    models: Res<Models>,
    link: Option<Res<RigLink>>,
    answers: Res<crate::lookups::Answers>,
    mut refused: ResMut<StartRefused>,
) {
    if starts.read().last().is_none() {
        return;
    }
    let targets = match config.tasks.targets() {
        Ok(t) => t,
        Err(why) => {
            warn!("cannot start practice: {why}");
            refused.0 = Some(format!("cannot start: {why}"));
            return;
        }
    };
    // Nothing is written under a name that would split a person's records in two.
    if let Some(why) = name_problem(&config.trainee, &dirs, &answers) {
        warn!("cannot start practice: {why}");
        refused.0 = Some(format!("cannot start: {why}"));
        return;
    }
    refused.0 = None;
    // Starting a session is when the instructor's choices are settled: remember them.
    if let Err(e) = crate::config::save(&dirs.config_file(), &config) {
        warn!("settings not saved: {e}");
    }
    let mut practice = Practice::new(config.rules.clone(), targets, models.scorer.clone());
    if !config.free_order {
        practice = practice.in_order();
    }
    let started = twin::clock::now_rfc3339_utc();
    let dir = dirs.sessions().join(file_safe(&config.trainee));
    let path = dir.join(format!("{}.jsonl", started.replace(':', "-")));
    let mut header = SessionHeader::new(
        0.01,
        link.map(|l| l.description.clone()).unwrap_or_default(),
    );
    header.trainee = Some(config.trainee.clone());
    header.started = Some(started.clone());
    let tasks = targets_text(&practice);
    let opened = std::fs::create_dir_all(&dir)
        .and_then(|_| SessionWriter::create(&path, &header))
        .map_err(|e| format!("{}: cannot record: {e}", path.display()));
    let (recorder, problem) = match opened {
        Ok(w) => (Some(Recorder::start(w, path.clone())), None),
        Err(e) => (None, Some(e)),
    };
    commands.insert_resource(PracticeRun {
        practice,
        path,
        trainee: config.trainee.clone(),
        started,
        tasks,
        phase: config.phase,
        study_group: config.study_group.trim().to_string(),
        recorder,
        clock_base_ms: None,
        clock_offset_s: 0.0,
        last_ms: 0,
        last_t: 0.0,
        latency: Latency::default(),
        problem,
        ended: false,
        paused: None,
    });
}

impl PracticeRun {
    fn write(
        &mut self,
        f: impl FnOnce(&mut SessionWriter) -> std::io::Result<()> + Send + 'static,
    ) {
        let Some(r) = &self.recorder else { return };
        let failed = r.failed.lock().expect("recorder").clone();
        if let Some(why) = failed {
            self.problem = Some(why);
            self.recorder = None;
            return;
        }
        let _ = r.jobs.send(Box::new(f));
    }

    /// Waits until everything handed to the writer is on disk (for tests and exports).
    pub fn wait_for_disk(&self) {
        if let Some(r) = &self.recorder {
            let (done, wait) = std::sync::mpsc::channel();
            let sent = r.jobs.send(Box::new(move |w: &mut SessionWriter| {
                let result = w.sync();
                let _ = done.send(());
                result
            }));
            if sent.is_ok() {
                let _ = wait.recv_timeout(std::time::Duration::from_secs(10));
            }
        }
    }

    /// Session time of a sample stamped `time_ms` by the rig.
    fn t_of(&mut self, time_ms: u32) -> f64 {
        let base = match self.clock_base_ms {
            Some(base) if time_ms >= self.last_ms => base,
            Some(_) => {
                // A new rig clock (reconnected): continue one sample after the last time.
                self.clock_offset_s = self.last_t + 0.01;
                self.clock_base_ms = Some(time_ms);
                time_ms
            }
            None => *self.clock_base_ms.insert(time_ms),
        };
        self.last_ms = time_ms;
        self.last_t = self.clock_offset_s + (time_ms - base) as f64 * 1e-3;
        self.last_t
    }

    fn record_result(&mut self, t: f64, result: &TrialResult) {
        let detail = serde_json::to_string(result).expect("results serialise");
        self.write(move |w| {
            w.event(&SessionEvent {
                event: "trial_end".into(),
                t,
                detail,
            })?;
            w.sync()
        });
    }

    /// Ends the trial in progress as interrupted, recorded at once, and pauses the session.
    pub fn interrupt(&mut self, why: &str) -> Option<TrialResult> {
        if self.paused.is_none() && !self.ended {
            self.paused = Some(why.to_string());
        }
        let result = self.practice.interrupt(why)?;
        self.record_result(self.last_t, &result);
        Some(result)
    }
}

fn feed_practice(
    run: Option<ResMut<PracticeRun>>,
    mut samples: MessageReader<RigSample>,
    hand: Res<HandCommand>,
    mut readout: ResMut<LiveReadout>,
) {
    let Some(mut run) = run else {
        samples.clear();
        return;
    };
    let mut processed = false;
    for RigSample(sample) in samples.read() {
        if run.ended {
            break;
        }
        let t = run.t_of(sample.state.time_ms);
        let q = sample.state.q;
        let u = hand.0;
        let grip = sample.state.grip;
        run.write(move |w| w.sample(&SessionSample { t, u, q, grip }));
        if run.paused.is_some() {
            continue;
        }
        if let Some(result) = run.practice.on_sample(t, q) {
            run.record_result(t, &result);
            readout.last_result = Some(result);
        }
        let delay = sample.arrived.elapsed().as_secs_f64() * 1e6;
        let l = &mut run.latency;
        l.samples += 1;
        l.total_us += delay;
        l.max_us = l.max_us.max(delay);
        processed = true;
        if run.practice.finished() {
            run.ended = true;
            run.write(move |w| {
                w.event(&SessionEvent {
                    event: "session_end".into(),
                    t,
                    detail: String::new(),
                })?;
                w.sync()
            });
        }
    }
    if processed {
        readout.live = run.practice.live();
    }
}

fn emergency_stop(
    mut stops: MessageReader<EmergencyStop>,
    link: Option<Res<RigLink>>,
    run: Option<ResMut<PracticeRun>>,
    mut readout: ResMut<LiveReadout>,
) {
    if stops.read().last().is_none() {
        return;
    }
    // The rig first: stopping it must not wait on anything else.
    if let Some(link) = &link {
        link.request(RigRequest::EmergencyStop);
    }
    if let Some(mut run) = run
        && let Some(r) = run.interrupt("emergency stop")
    {
        readout.last_result = Some(r);
        readout.live = None;
    }
}

fn resume_practice(
    mut resumes: MessageReader<ResumePractice>,
    link: Option<Res<RigLink>>,
    run: Option<ResMut<PracticeRun>>,
) {
    if resumes.read().last().is_none() {
        return;
    }
    if let Some(link) = &link {
        link.request(RigRequest::ClearFaults);
    }
    if let Some(mut run) = run {
        run.paused = None;
    }
}

fn interrupt_on_faults(
    run: Option<ResMut<PracticeRun>>,
    mut lost: MessageReader<LinkLost>,
    mut notices: MessageReader<RigNotice>,
    mut readout: ResMut<LiveReadout>,
) {
    let mut why = lost
        .read()
        .last()
        .map(|l| format!("rig link lost: {}", l.0));
    for RigNotice(e) in notices.read() {
        if let RigEvent::Fault { code, .. } = e {
            why = Some(format!("rig fault: {}", code.describe()));
        }
    }
    if let (Some(why), Some(mut run)) = (why, run)
        && let Some(r) = run.interrupt(&why)
    {
        readout.last_result = Some(r);
        readout.live = None;
    }
}
