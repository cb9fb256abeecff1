//! A station's trials, pushed to a lab's server in the background. Offline-safe by order:
//! a trial is committed to the station's own file first (as always), and only then pushed.
//! A server that is down is a status line and a backlog, never a lost trial.
//!
//! Every trial has a stable key on the server: the station's id, the station's own key for
//! the session (its start and its id in the station's file) and the trial's ordinal. A push is
//! one server transaction that creates the trainee and the session if they are not there and
//! inserts the trial unless that key is; only after it commits does the station note how far
//! it got (`sync_state`). A push repeated after any failure (the server killed mid-commit, the
//! station killed before it noted the push) therefore finds what it made and adds nothing.

use std::path::PathBuf;
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::db::{Records, RecordsError, trial_of};
use crate::pg::redact;

/// What the sync reports, for the station's status line.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SyncStatus {
    /// The server's address without its password.
    pub server: String,
    pub connected: bool,
    /// Trials committed here and not yet on the server.
    pub backlog: i64,
    /// Trials pushed since this station started.
    pub pushed: u64,
    /// Why the server is not reached, in words.
    pub problem: Option<String>,
    /// How the last connection was secured, in words ([`Records::security`]).
    pub security: Option<String>,
}

impl SyncStatus {
    /// One line for the station's status bar.
    pub fn line(&self) -> String {
        let how = self
            .security
            .as_ref()
            .map_or(String::new(), |s| format!(" ({s})"));
        match (&self.problem, self.connected) {
            (None, true) if self.backlog == 0 => {
                format!("records server {}{how}: up to date", self.server)
            }
            (None, true) => format!(
                "records server {}{how}: sending {} trials",
                self.server, self.backlog
            ),
            (Some(problem), _) => format!(
                "records server unreachable ({problem}); {} trials kept on this station, sent when it returns",
                self.backlog
            ),
            (None, false) => format!("records server {}: connecting", self.server),
        }
    }
}

/// The key a station's session has on a server.
fn station_session_key(started: &str, local_id: i64) -> String {
    format!("{started}#{local_id}")
}

/// How far this station's trials have reached `server` (the id of the last trial pushed).
fn pushed_up_to(local: &Records, server: &str) -> Result<i64, RecordsError> {
    let rows = local.rows(
        "SELECT last_trial FROM sync_state WHERE server = ?1",
        &[crate::pg::server_key(server).into()],
    )?;
    Ok(rows.first().and_then(|r| r.int(0).ok()).unwrap_or(0))
}

/// Trials committed here and not yet on `server`.
pub fn backlog(local: &Records, server: &str) -> Result<i64, RecordsError> {
    let last = pushed_up_to(local, server)?;
    let rows = local.rows("SELECT COUNT(*) FROM trials WHERE id > ?1", &[last.into()])?;
    Ok(rows.first().and_then(|r| r.int(0).ok()).unwrap_or(0))
}

/// Pushes every trial of `local` not yet on `server`, oldest first, one server transaction
/// each, and the scores entered by hand. `on_commit` hears each push's commit time. Stops at
/// the first failure (what was pushed stays pushed). The count of trials pushed.
pub fn push_backlog(
    local: &Records,
    server: &Records,
    station: &str,
    mut on_commit: impl FnMut(Duration),
) -> Result<usize, RecordsError> {
    let key = crate::pg::server_key(server.place());
    let mut last = pushed_up_to(local, &key)?;
    // A station login (roles.rs) adds a trainee with the group it has here, and leaves a
    // group the server has to the instructors; an owner's login keeps the server's in step.
    let may_set_groups = server.may("trainees", "UPDATE")?;
    let mut pushed = 0;
    loop {
        // A few hundred at a time keeps memory flat on a long backlog.
        let batch = local.rows(
            "SELECT tr.ordinal, tr.target, tr.outcome, tr.time_s, tr.d_w, tr.score,
                    tr.path_length_m, tr.contacts, tr.detail,
                    tr.id, s.id, s.started, s.phase, s.tasks, s.recording,
                    t.name, t.study_group, t.created
             FROM trials tr JOIN sessions s ON s.id = tr.session_id
             JOIN trainees t ON t.id = s.trainee_id
             WHERE tr.id > ?1 ORDER BY tr.id LIMIT 256",
            &[last.into()],
        )?;
        if batch.is_empty() {
            break;
        }
        for row in &batch {
            let bad = |e: String| local.fail(e);
            let trial = trial_of(row).map_err(bad)?;
            let id = row.int(9).map_err(bad)?;
            let session_id = row.int(10).map_err(bad)?;
            let started = row.text(11).map_err(bad)?;
            let phase = row.text(12).map_err(bad)?;
            let tasks = row.text(13).map_err(bad)?;
            let recording = row.opt_text(14).map_err(bad)?;
            let trainee = row.text(15).map_err(bad)?;
            let group = row.opt_text(16).map_err(bad)?;
            let created = row.text(17).map_err(bad)?;
            let session_key = station_session_key(&started, session_id);
            let begun = Instant::now();
            server
                .transaction(|db| {
                    let trainee_id = db.trainee_in_group(&trainee, group.as_deref(), &created)?;
                    if group.is_some() && may_set_groups {
                        db.exec(
                            "UPDATE trainees SET study_group = ?1 WHERE id = ?2",
                            &[group.as_ref().into(), trainee_id.into()],
                        )?;
                    }
                    db.exec(
                        "INSERT INTO sessions
                     (trainee_id, started, phase, tasks, recording, station, station_session)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)
                     ON CONFLICT (station, station_session) DO NOTHING",
                        &[
                            trainee_id.into(),
                            (&started).into(),
                            (&phase).into(),
                            (&tasks).into(),
                            // Recordings are paths on the station that made them; on the server
                            // they say which station that is.
                            recording.map(|r| format!("{station}: {r}")).as_ref().into(),
                            station.into(),
                            (&session_key).into(),
                        ],
                    )?;
                    let server_session = db
                        .rows(
                            "SELECT id FROM sessions WHERE station = ?1 AND station_session = ?2",
                            &[station.into(), (&session_key).into()],
                        )?
                        .first()
                        .and_then(|r| r.int(0).ok())
                        .ok_or_else(|| RecordsError::Database {
                            place: db.place().to_string(),
                            message: format!("session {session_key} of {station} was not made"),
                        })?;
                    db.insert_trial(server_session, &trial)
                })
                .map_err(|e| claims_another_station(e, station))?;
            on_commit(begun.elapsed());
            // Noted only after the server committed: a crash in between repeats the push,
            // which adds nothing.
            local.exec(
                "INSERT INTO sync_state (server, last_trial) VALUES (?1, ?2)
                 ON CONFLICT (server) DO UPDATE SET last_trial = excluded.last_trial",
                &[(&key).into(), id.into()],
            )?;
            last = id;
            pushed += 1;
        }
    }
    push_manual_scores(local, server)?;
    Ok(pushed)
}

/// A locked-down server's refusal of a session that names another station, said in the
/// station's terms (roles.rs: a station login adds only sessions named as itself).
fn claims_another_station(e: RecordsError, station: &str) -> RecordsError {
    match e {
        RecordsError::Database { place, message }
            if message.contains("row-level security policy for table \"sessions\"") =>
        {
            RecordsError::Database {
                place,
                message: format!(
                    "{message} (this login may add only its own station's sessions: this station calls itself {station:?}, so its station_id must be its login's name)"
                ),
            }
        }
        other => other,
    }
}

/// One round of the sync: first what the server says was erased leaves this station's file
/// ([`crate::erasure::drop_erased`]), then the backlog goes up ([`push_backlog`]), then the
/// server's courses come down ([`crate::courses::pull_courses`]). The count of trials pushed.
pub fn sync_round(
    local: &Records,
    server: &Records,
    station: &str,
    on_commit: impl FnMut(Duration),
) -> Result<usize, RecordsError> {
    crate::erasure::drop_erased(local, server)?;
    let pushed = push_backlog(local, server, station, on_commit)?;
    crate::courses::pull_courses(local, server)?;
    Ok(pushed)
}

/// Scores entered by hand at this station, onto the server; a newer entry there wins.
fn push_manual_scores(local: &Records, server: &Records) -> Result<(), RecordsError> {
    // Scores by hand are an instructor's to enter on a locked-down server; a station login
    // keeps them here (`station study score --records` enters them there).
    if !server.may("manual_scores", "UPDATE")? {
        return Ok(());
    }
    let scores = local.rows(
        "SELECT t.name, t.created, m.phase, m.score, m.entered FROM manual_scores m
         JOIN trainees t ON t.id = m.trainee_id",
        &[],
    )?;
    for r in &scores {
        let bad = |e: String| local.fail(e);
        let (name, created, phase, score, entered) = (
            r.text(0).map_err(bad)?,
            r.text(1).map_err(bad)?,
            r.text(2).map_err(bad)?,
            r.real(3).map_err(bad)?,
            r.text(4).map_err(bad)?,
        );
        server.transaction(|db| {
            let id = db.trainee(&name, &created)?;
            db.exec(
                "INSERT INTO manual_scores (trainee_id, phase, score, entered)
                 VALUES (?1, ?2, ?3, ?4)
                 ON CONFLICT (trainee_id, phase) DO UPDATE
                 SET score = excluded.score, entered = excluded.entered
                 WHERE manual_scores.entered < excluded.entered",
                &[id.into(), (&phase).into(), score.into(), (&entered).into()],
            )?;
            Ok(())
        })?;
    }
    Ok(())
}

/// The background push: a thread of its own with its own connections to the station's file
/// and the server. Wake it after a commit; it also retries on its own while the server is
/// away (every second, then every 10 s).
pub struct Syncer {
    local: PathBuf,
    status: Arc<Mutex<SyncStatus>>,
    wake: Option<Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
    commits: Arc<Mutex<Vec<Duration>>>,
}

impl Syncer {
    /// Starts pushing the trials of the file at `local` to `url` as station `station`.
    /// `on_start` runs first on the new thread (the station lowers its priority there).
    pub fn start(
        local: PathBuf,
        url: String,
        station: String,
        on_start: impl FnOnce() + Send + 'static,
    ) -> std::io::Result<Syncer> {
        let status = Arc::new(Mutex::new(SyncStatus {
            server: redact(&url),
            ..Default::default()
        }));
        let commits = Arc::new(Mutex::new(Vec::new()));
        let (tx, rx) = channel();
        let (s, c) = (status.clone(), commits.clone());
        let thread_local = local.clone();
        let thread = std::thread::Builder::new()
            .name("records sync".into())
            .spawn(move || {
                on_start();
                run(&thread_local, &url, &station, &rx, &s, &c);
            })?;
        Ok(Syncer {
            local,
            status,
            wake: Some(tx),
            thread: Some(thread),
            commits,
        })
    }

    pub fn status(&self) -> SyncStatus {
        self.status
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// The shared status (the station's panels read it).
    pub fn status_handle(&self) -> Arc<Mutex<SyncStatus>> {
        self.status.clone()
    }

    /// Asks for a push now (a trial was just committed).
    pub fn wake(&self) {
        if let Some(tx) = &self.wake {
            let _ = tx.send(());
        }
    }

    /// The commit time of every push so far (for the benchmark).
    pub fn commit_times(&self) -> Vec<Duration> {
        self.commits
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Waits until nothing is left to push, or `deadline` passes; whether it got there. Asks
    /// the station's file itself (the status may be a round behind).
    pub fn settle(&self, deadline: Duration) -> bool {
        let until = Instant::now() + deadline;
        self.wake();
        let Ok(local) = Records::open(&self.local) else {
            return false;
        };
        let server = self.status().server;
        while Instant::now() < until {
            if backlog(&local, &server).is_ok_and(|n| n == 0) && self.status().connected {
                return true;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        false
    }
}

impl Drop for Syncer {
    /// One last push, then the thread ends (what is left goes at the next start).
    fn drop(&mut self) {
        drop(self.wake.take());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn run(
    local_path: &std::path::Path,
    url: &str,
    station: &str,
    wake: &Receiver<()>,
    status: &Mutex<SyncStatus>,
    commits: &Mutex<Vec<Duration>>,
) {
    let set =
        |f: &dyn Fn(&mut SyncStatus)| f(&mut status.lock().unwrap_or_else(|p| p.into_inner()));
    let local = match Records::open(local_path) {
        Ok(l) => l,
        Err(e) => {
            let why = e.to_string();
            set(&|s| s.problem = Some(format!("the station's own records: {why}")));
            return;
        }
    };
    let mut server: Option<Records> = None;
    let mut retry = Duration::from_secs(1);
    // A server that refused is asked again only after the back-off, however many trials
    // are committed meanwhile (each would otherwise be a new login attempt).
    let mut next_connect = Instant::now();
    loop {
        if server.as_ref().is_some_and(Records::is_broken) {
            server = None;
        }
        if server.is_none() && Instant::now() >= next_connect {
            match Records::open_url(url) {
                Ok(s) => {
                    let security = s.security();
                    set(&|st| st.security = security.clone());
                    server = Some(s);
                    retry = Duration::from_secs(1);
                }
                Err(e) => {
                    let why = e.to_string();
                    set(&|s| {
                        s.connected = false;
                        s.problem = Some(why.clone());
                    });
                    next_connect = Instant::now() + retry;
                    retry = (retry * 2).min(Duration::from_secs(10));
                }
            }
        }
        if let Some(s) = &server {
            let pushed = sync_round(&local, s, station, |t| {
                commits.lock().unwrap_or_else(|p| p.into_inner()).push(t);
                set(&|st| st.pushed += 1);
            });
            match pushed {
                Ok(_) => set(&|st| {
                    st.connected = true;
                    st.problem = None;
                }),
                Err(e) => {
                    let why = e.to_string();
                    set(&|st| {
                        st.connected = false;
                        st.problem = Some(why.clone());
                    });
                    // The next round opens a fresh connection.
                    server = None;
                }
            }
        }
        if let Ok(n) = backlog(&local, &redact(url)) {
            set(&|st| st.backlog = n);
        }
        let wait = if server.is_some() {
            Duration::from_secs(2)
        } else {
            next_connect.saturating_duration_since(Instant::now()) + Duration::from_millis(10)
        };
        match wake.recv_timeout(wait) {
            Ok(()) => {
                // Several commits close together are one push.
                while wake.try_recv().is_ok() {}
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => {
                // Closing: one last push if the server is there.
                if let Some(s) = &server {
                    let _ = sync_round(&local, s, station, |_| {});
                }
                return;
            }
        }
    }
}
