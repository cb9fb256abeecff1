//! Trainee records in the SQLite database (`records.sqlite` in the data directory), written on
//! a thread of their own: each finished trial is one transaction, committed as it ends. At
//! start the sessions recorded as files before the database existed are imported (again
//! harmlessly: a recording and its trials are stored once).
//!
//! With a lab's records server set (`records_server`, or `--records postgres://…`), a second
//! thread pushes every committed trial there ([`records::sync::Syncer`]); the station's own
//! file stays the first place each trial is committed, so a server that is away costs a status
//! line and a backlog, never a trial.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{Sender, channel};
use std::sync::{Arc, Mutex};

use bevy::prelude::*;
use records::db::{Phase, Records, TrialRow};

use crate::config::Dirs;
use crate::practice::TrialResult;
use crate::session::PracticeRun;

pub fn database_path(dirs: &Dirs) -> PathBuf {
    dirs.data.join("records.sqlite")
}

struct Job {
    trainee: String,
    started: String,
    tasks: String,
    phase: Phase,
    /// The study group to record for the trainee; empty leaves it as it is.
    group: String,
    recording: String,
    result: TrialResult,
}

/// The database thread's mailbox and what it last reported.
#[derive(Resource)]
pub struct RecordsLink {
    jobs: Mutex<Option<Sender<Job>>>,
    thread: Mutex<Option<std::thread::JoinHandle<()>>>,
    /// A write or open failure, in words (the panels show it); trials stay in the session files.
    pub problem: Arc<Mutex<Option<String>>>,
    /// Trials committed since the station started (imports included).
    pub committed: Arc<Mutex<usize>>,
    /// The push to the lab's server, when one is set; dropped (one last push) at exit.
    sync: Mutex<Option<Arc<records::sync::Syncer>>>,
    /// What the push reports (the status bar shows its line).
    pub sync_status: Option<Arc<Mutex<records::sync::SyncStatus>>>,
}

pub(crate) fn plugin(app: &mut App) {
    app.add_systems(Startup, start)
        .add_systems(PostUpdate, forward_finished_trials)
        .add_systems(Last, finish_on_exit);
}

pub fn row_of(result: &TrialResult) -> TrialRow {
    let outcome = serde_json::to_value(result.outcome)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default();
    TrialRow {
        ordinal: result.index as i64,
        target: result.target.clone(),
        outcome,
        time_s: result.time_s,
        d_w: result.d_w,
        score: result.score,
        path_length_m: result.path_length_m,
        contacts: result.contacts as i64,
        detail: serde_json::to_string(result).expect("results serialise"),
    }
}

fn store(db: &mut Records, job: &Job) -> Result<bool, records::db::RecordsError> {
    if !job.group.is_empty() {
        db.set_group(&job.trainee, Some(&job.group), &job.started)?;
    }
    let session = db.begin_session(
        &job.trainee,
        &job.started,
        job.phase,
        &job.tasks,
        Some(&job.recording),
    )?;
    db.add_trial(session, &row_of(&job.result))
}

/// Sessions of a synthetic trainee into the database, marked as such (their recording is
/// `synthetic: …`), for showing the review page before there are real trainees; the count of
/// trials added.
pub fn store_synthetic_sessions(
    db: &mut Records,
    trainee: &str,
    sessions: &[(String, Vec<TrialResult>)],
) -> Result<usize, String> {
    let mut added = 0;
    for (started, results) in sessions {
        for (ordinal, result) in results.iter().enumerate() {
            // A session is known by its recording, and a trial by its ordinal in it.
            let job = Job {
                trainee: trainee.to_string(),
                started: started.clone(),
                tasks: String::new(),
                phase: Phase::Practice,
                group: String::new(),
                recording: format!("synthetic: station study demo, {trainee}, {started}"),
                result: TrialResult {
                    index: ordinal,
                    ..result.clone()
                },
            };
            added += store(db, &job).map_err(|e| e.to_string())? as usize;
        }
    }
    Ok(added)
}

/// Every trial of the session files under `sessions` into the database; the count added.
pub fn import_session_files(db: &mut Records, sessions: &Path) -> Result<usize, String> {
    let mut files: Vec<PathBuf> = Vec::new();
    for dir in std::fs::read_dir(sessions).into_iter().flatten().flatten() {
        for f in std::fs::read_dir(dir.path())
            .into_iter()
            .flatten()
            .flatten()
        {
            if f.path().extension().is_some_and(|e| e == "jsonl") {
                files.push(f.path());
            }
        }
    }
    files.sort();
    let mut added = 0;
    for f in files {
        let rec = twin::session::SessionRecording::load(&f).map_err(|e| e.to_string())?;
        let (Some(trainee), Some(started)) =
            (rec.header.trainee.clone(), rec.header.started.clone())
        else {
            continue;
        };
        // An erased trainee's file that outlived the erasure (the sync deletes them) is not
        // brought back.
        if db
            .is_erased(&trainee, &started)
            .map_err(|e| e.to_string())?
        {
            let _ = std::fs::remove_file(&f);
            continue;
        }
        for e in rec.events.iter().filter(|e| e.event == "trial_end") {
            let Ok(result) = serde_json::from_str::<TrialResult>(&e.detail) else {
                continue;
            };
            let job = Job {
                trainee: trainee.clone(),
                started: started.clone(),
                tasks: String::new(),
                phase: Phase::Practice,
                group: String::new(),
                recording: f.display().to_string(),
                result,
            };
            added += store(db, &job).map_err(|e| e.to_string())? as usize;
        }
    }
    Ok(added)
}

fn start(mut commands: Commands, dirs: Res<Dirs>, settings: Res<crate::config::StationConfig>) {
    let (tx, rx) = channel::<Job>();
    let problem = Arc::new(Mutex::new(None));
    let committed = Arc::new(Mutex::new(0usize));
    let (report, count) = (problem.clone(), committed.clone());
    let path = database_path(&dirs);
    let sessions = dirs.sessions();
    let sync = settings.records_address().and_then(|url| {
        match records::sync::Syncer::start(
            path.clone(),
            url,
            settings.station_name(),
            crate::priority::lower_worker_thread,
        ) {
            Ok(s) => Some(Arc::new(s)),
            Err(e) => {
                *problem.lock().unwrap_or_else(|p| p.into_inner()) =
                    Some(format!("records server not used: {e}"));
                None
            }
        }
    });
    let sync_status = sync.as_ref().map(|s| s.status_handle());
    let wake = sync.clone();
    let spawned = crate::priority::spawn_worker("records", move || {
        let say = |why: String| *report.lock().unwrap_or_else(|p| p.into_inner()) = Some(why);
        let mut db = match Records::open(&path) {
            Ok(db) => db,
            Err(e) => return say(format!("records not kept: {e}")),
        };
        match import_session_files(&mut db, &sessions) {
            Ok(n) => *count.lock().unwrap_or_else(|p| p.into_inner()) += n,
            Err(e) => say(format!("importing earlier sessions: {e}")),
        }
        // Whatever an earlier run left unsent goes now.
        if let Some(s) = &wake {
            s.wake();
        }
        for job in rx {
            match store(&mut db, &job) {
                Ok(_) => {
                    *count.lock().unwrap_or_else(|p| p.into_inner()) += 1;
                    if let Some(s) = &wake {
                        s.wake();
                    }
                }
                Err(e) => say(format!(
                    "trial not stored in the records (it is in {}): {e}",
                    job.recording
                )),
            }
        }
    });
    let thread = match spawned {
        Ok(handle) => Some(handle),
        Err(e) => {
            *problem.lock().unwrap_or_else(|p| p.into_inner()) =
                Some(format!("records not kept: {e}"));
            None
        }
    };
    commands.insert_resource(RecordsLink {
        jobs: Mutex::new(Some(tx)),
        thread: Mutex::new(thread),
        problem,
        committed,
        sync: Mutex::new(sync),
        sync_status,
    });
}

/// When the station closes, the trials still queued are committed before it goes (the
/// session file has them anyway, and the next start would import them).
fn finish_on_exit(mut exits: MessageReader<AppExit>, link: Option<Res<RecordsLink>>) {
    if exits.read().last().is_none() {
        return;
    }
    let Some(link) = link else { return };
    drop(link.jobs.lock().unwrap_or_else(|p| p.into_inner()).take());
    if let Some(handle) = link.thread.lock().unwrap_or_else(|p| p.into_inner()).take() {
        let _ = handle.join();
    }
    // The records thread held the other handle; this drop makes the last push and waits.
    drop(link.sync.lock().unwrap_or_else(|p| p.into_inner()).take());
}

/// Hands every newly finished trial to the database thread, in the frame it finished.
fn forward_finished_trials(
    run: Option<Res<PracticeRun>>,
    link: Option<Res<RecordsLink>>,
    mut sent: Local<(PathBuf, usize)>,
) {
    let (Some(run), Some(link)) = (run, link) else {
        return;
    };
    if sent.0 != run.path {
        *sent = (run.path.clone(), 0);
    }
    let jobs = link.jobs.lock().unwrap_or_else(|p| p.into_inner());
    let Some(jobs) = jobs.as_ref() else { return };
    for result in &run.practice.results[sent.1..] {
        let _ = jobs.send(Job {
            trainee: run.trainee.clone(),
            started: run.started.clone(),
            tasks: run.tasks.clone(),
            phase: run.phase,
            group: run.study_group.clone(),
            recording: run.path.display().to_string(),
            result: result.clone(),
        });
    }
    sent.1 = run.practice.results.len();
}
