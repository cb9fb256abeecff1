//! The records database: SQLite (bundled), WAL, full sync, versioned migrations.
//!
//! One trial is one transaction, committed as the trial ends: a station killed at any moment
//! loses no committed trial, and SQLite's journal keeps the file readable.

use std::path::{Path, PathBuf};

use rusqlite::{Connection, OptionalExtension, params};
use serde::{Deserialize, Serialize};

/// Each entry moves the schema one version up; `PRAGMA user_version` says where a file is.
const MIGRATIONS: &[&str] = &[
    // 1: trainees, sessions, trials.
    "CREATE TABLE trainees (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL UNIQUE,
        study_group TEXT,
        created TEXT NOT NULL
    );
    CREATE TABLE sessions (
        id INTEGER PRIMARY KEY,
        trainee_id INTEGER NOT NULL REFERENCES trainees(id),
        started TEXT NOT NULL,
        phase TEXT NOT NULL,
        tasks TEXT NOT NULL,
        recording TEXT UNIQUE
    );
    CREATE TABLE trials (
        id INTEGER PRIMARY KEY,
        session_id INTEGER NOT NULL REFERENCES sessions(id),
        ordinal INTEGER NOT NULL,
        target TEXT,
        outcome TEXT NOT NULL,
        time_s REAL NOT NULL,
        d_w REAL,
        score REAL NOT NULL,
        path_length_m REAL NOT NULL,
        contacts INTEGER NOT NULL,
        detail TEXT NOT NULL,
        UNIQUE (session_id, ordinal)
    );
    CREATE INDEX trials_by_session ON trials(session_id);",
    // 2: study scores entered by hand (the box-trainer group has no station sessions).
    "CREATE TABLE manual_scores (
        id INTEGER PRIMARY KEY,
        trainee_id INTEGER NOT NULL REFERENCES trainees(id),
        phase TEXT NOT NULL,
        score REAL NOT NULL,
        entered TEXT NOT NULL,
        UNIQUE (trainee_id, phase)
    );",
];

pub const SCHEMA_VERSION: i64 = MIGRATIONS.len() as i64;

#[derive(Debug, thiserror::Error)]
pub enum RecordsError {
    #[error("{path}: {message}")]
    Database { path: PathBuf, message: String },
    #[error("{path}: written by a newer station (schema {found}, this one knows up to {known})")]
    TooNew {
        path: PathBuf,
        found: i64,
        known: i64,
    },
}

/// Which part of a study a session is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    Practice,
    PreTest,
    PostTest,
}

impl Phase {
    pub fn as_str(self) -> &'static str {
        match self {
            Phase::Practice => "practice",
            Phase::PreTest => "pre_test",
            Phase::PostTest => "post_test",
        }
    }

    pub fn parse(s: &str) -> Option<Phase> {
        [Phase::Practice, Phase::PreTest, Phase::PostTest]
            .into_iter()
            .find(|p| p.as_str() == s)
    }
}

/// One finished trial as stored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialRow {
    pub ordinal: i64,
    pub target: Option<String>,
    /// `reached`, `timed_out` or `interrupted`.
    pub outcome: String,
    pub time_s: f64,
    pub d_w: Option<f64>,
    pub score: f64,
    pub path_length_m: f64,
    pub contacts: i64,
    /// The station's whole trial result as JSON (nothing it records is lost).
    pub detail: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SessionRow {
    pub id: i64,
    pub trainee: String,
    pub started: String,
    pub phase: Phase,
    pub tasks: String,
    pub recording: Option<String>,
}

pub struct Records {
    connection: Connection,
    path: PathBuf,
}

impl Records {
    /// Opens (creating if need be) and migrates the database at `path`.
    pub fn open(path: &Path) -> Result<Records, RecordsError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| RecordsError::Database {
                path: dir.to_path_buf(),
                message: format!("cannot create: {e}"),
            })?;
        }
        let connection = Connection::open(path).map_err(|e| err(path, e))?;
        let records = Records {
            connection,
            path: path.to_path_buf(),
        };
        records
            .connection
            .execute_batch(
                "PRAGMA journal_mode = WAL; PRAGMA synchronous = FULL; PRAGMA foreign_keys = ON;",
            )
            .map_err(|e| records.err(e))?;
        records
            .connection
            .busy_timeout(std::time::Duration::from_secs(5))
            .map_err(|e| records.err(e))?;
        records.migrate()?;
        Ok(records)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn err(&self, e: rusqlite::Error) -> RecordsError {
        err(&self.path, e)
    }

    fn migrate(&self) -> Result<(), RecordsError> {
        let version: i64 = self
            .connection
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .map_err(|e| self.err(e))?;
        if version > SCHEMA_VERSION {
            return Err(RecordsError::TooNew {
                path: self.path.clone(),
                found: version,
                known: SCHEMA_VERSION,
            });
        }
        for (i, sql) in MIGRATIONS.iter().enumerate().skip(version as usize) {
            // Each step and its version number in one transaction: never half a migration.
            let step = format!("BEGIN; {sql}; PRAGMA user_version = {}; COMMIT;", i + 1);
            self.connection
                .execute_batch(&step)
                .map_err(|e| self.err(e))?;
        }
        Ok(())
    }

    pub fn schema_version(&self) -> Result<i64, RecordsError> {
        self.connection
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .map_err(|e| self.err(e))
    }

    /// SQLite's own consistency check ("ok" when the file is sound).
    pub fn integrity(&self) -> Result<String, RecordsError> {
        self.connection
            .query_row("PRAGMA integrity_check", [], |r| r.get(0))
            .map_err(|e| self.err(e))
    }

    /// The trainee's id, created on first use.
    pub fn trainee(&self, name: &str, now: &str) -> Result<i64, RecordsError> {
        self.connection
            .execute(
                "INSERT OR IGNORE INTO trainees (name, created) VALUES (?1, ?2)",
                params![name, now],
            )
            .map_err(|e| self.err(e))?;
        self.connection
            .query_row(
                "SELECT id FROM trainees WHERE name = ?1",
                params![name],
                |r| r.get(0),
            )
            .map_err(|e| self.err(e))
    }

    pub fn set_group(
        &self,
        trainee: &str,
        group: Option<&str>,
        now: &str,
    ) -> Result<(), RecordsError> {
        let id = self.trainee(trainee, now)?;
        self.connection
            .execute(
                "UPDATE trainees SET study_group = ?1 WHERE id = ?2",
                params![group, id],
            )
            .map_err(|e| self.err(e))?;
        Ok(())
    }

    pub fn group_of(&self, trainee: &str) -> Result<Option<String>, RecordsError> {
        self.connection
            .query_row(
                "SELECT study_group FROM trainees WHERE name = ?1",
                params![trainee],
                |r| r.get(0),
            )
            .optional()
            .map(|g| g.flatten())
            .map_err(|e| self.err(e))
    }

    /// A new session; with a `recording` already imported, that session's id instead.
    pub fn begin_session(
        &self,
        trainee: &str,
        started: &str,
        phase: Phase,
        tasks: &str,
        recording: Option<&str>,
    ) -> Result<i64, RecordsError> {
        if let Some(r) = recording
            && let Some(id) = self
                .connection
                .query_row(
                    "SELECT id FROM sessions WHERE recording = ?1",
                    params![r],
                    |row| row.get(0),
                )
                .optional()
                .map_err(|e| self.err(e))?
        {
            return Ok(id);
        }
        let trainee_id = self.trainee(trainee, started)?;
        self.connection
            .execute(
                "INSERT INTO sessions (trainee_id, started, phase, tasks, recording) VALUES (?1, ?2, ?3, ?4, ?5)",
                params![trainee_id, started, phase.as_str(), tasks, recording],
            )
            .map_err(|e| self.err(e))?;
        Ok(self.connection.last_insert_rowid())
    }

    /// Stores one finished trial in one transaction. A trial already stored (same session
    /// and ordinal) is left as it is, so importing twice changes nothing.
    pub fn add_trial(&mut self, session: i64, trial: &TrialRow) -> Result<bool, RecordsError> {
        let path = self.path.clone();
        let tx = self.connection.transaction().map_err(|e| err(&path, e))?;
        let added = tx
            .execute(
                "INSERT OR IGNORE INTO trials
                 (session_id, ordinal, target, outcome, time_s, d_w, score, path_length_m, contacts, detail)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
                params![
                    session,
                    trial.ordinal,
                    trial.target,
                    trial.outcome,
                    trial.time_s,
                    trial.d_w,
                    trial.score,
                    trial.path_length_m,
                    trial.contacts,
                    trial.detail
                ],
            )
            .map_err(|e| err(&path, e))?;
        tx.commit().map_err(|e| err(&path, e))?;
        Ok(added == 1)
    }

    pub fn trainees(&self) -> Result<Vec<(String, Option<String>)>, RecordsError> {
        let mut stmt = self
            .connection
            .prepare("SELECT name, study_group FROM trainees ORDER BY name")
            .map_err(|e| self.err(e))?;
        let rows = stmt
            .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
            .map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    /// Every session of `trainee`, oldest first, with its trials in order.
    pub fn history(&self, trainee: &str) -> Result<Vec<(SessionRow, Vec<TrialRow>)>, RecordsError> {
        let mut stmt = self
            .connection
            .prepare(
                "SELECT s.id, t.name, s.started, s.phase, s.tasks, s.recording FROM sessions s
                 JOIN trainees t ON t.id = s.trainee_id WHERE t.name = ?1 ORDER BY s.started, s.id",
            )
            .map_err(|e| self.err(e))?;
        let sessions: Vec<SessionRow> = stmt
            .query_map(params![trainee], |r| {
                let phase: String = r.get(3)?;
                Ok(SessionRow {
                    id: r.get(0)?,
                    trainee: r.get(1)?,
                    started: r.get(2)?,
                    phase: Phase::parse(&phase).unwrap_or(Phase::Practice),
                    tasks: r.get(4)?,
                    recording: r.get(5)?,
                })
            })
            .map_err(|e| self.err(e))?
            .collect::<Result<_, _>>()
            .map_err(|e| self.err(e))?;
        sessions
            .into_iter()
            .map(|s| {
                let trials = self.trials(s.id)?;
                Ok((s, trials))
            })
            .collect()
    }

    pub fn trials(&self, session: i64) -> Result<Vec<TrialRow>, RecordsError> {
        let mut stmt = self
            .connection
            .prepare(
                "SELECT ordinal, target, outcome, time_s, d_w, score, path_length_m, contacts, detail
                 FROM trials WHERE session_id = ?1 ORDER BY ordinal",
            )
            .map_err(|e| self.err(e))?;
        let rows = stmt
            .query_map(params![session], |r| {
                Ok(TrialRow {
                    ordinal: r.get(0)?,
                    target: r.get(1)?,
                    outcome: r.get(2)?,
                    time_s: r.get(3)?,
                    d_w: r.get(4)?,
                    score: r.get(5)?,
                    path_length_m: r.get(6)?,
                    contacts: r.get(7)?,
                    detail: r.get(8)?,
                })
            })
            .map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    /// A study score entered by hand (pre- or post-test), replacing an earlier entry.
    pub fn enter_score(
        &self,
        trainee: &str,
        phase: Phase,
        score: f64,
        now: &str,
    ) -> Result<(), RecordsError> {
        let id = self.trainee(trainee, now)?;
        self.connection
            .execute(
                "INSERT INTO manual_scores (trainee_id, phase, score, entered) VALUES (?1, ?2, ?3, ?4)
                 ON CONFLICT (trainee_id, phase) DO UPDATE SET score = excluded.score, entered = excluded.entered",
                params![id, phase.as_str(), score, now],
            )
            .map_err(|e| self.err(e))?;
        Ok(())
    }

    pub fn manual_score(&self, trainee: &str, phase: Phase) -> Result<Option<f64>, RecordsError> {
        self.connection
            .query_row(
                "SELECT m.score FROM manual_scores m JOIN trainees t ON t.id = m.trainee_id
                 WHERE t.name = ?1 AND m.phase = ?2",
                params![trainee, phase.as_str()],
                |r| r.get(0),
            )
            .optional()
            .map_err(|e| self.err(e))
    }

    pub fn trial_count(&self) -> Result<i64, RecordsError> {
        self.connection
            .query_row("SELECT COUNT(*) FROM trials", [], |r| r.get(0))
            .map_err(|e| self.err(e))
    }
}

fn err(path: &Path, e: rusqlite::Error) -> RecordsError {
    RecordsError::Database {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(ordinal: i64) -> TrialRow {
        TrialRow {
            ordinal,
            target: Some("T3".into()),
            outcome: "reached".into(),
            time_s: 4.5,
            d_w: Some(0.7),
            score: 55.0,
            path_length_m: 0.2,
            contacts: 1,
            detail: "{}".into(),
        }
    }

    #[test]
    fn trials_round_trip_and_importing_twice_changes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r/records.sqlite");
        let mut db = Records::open(&path).unwrap();
        assert_eq!(db.schema_version().unwrap(), SCHEMA_VERSION);
        let s = db
            .begin_session(
                "A. Resident",
                "2026-12-01T10:00:00Z",
                Phase::PreTest,
                "T0,T1",
                Some("a.jsonl"),
            )
            .unwrap();
        assert!(db.add_trial(s, &row(0)).unwrap());
        assert!(db.add_trial(s, &row(1)).unwrap());
        // The same recording and trial again: no duplicates.
        let again = db
            .begin_session(
                "A. Resident",
                "2026-12-01T10:00:00Z",
                Phase::PreTest,
                "T0,T1",
                Some("a.jsonl"),
            )
            .unwrap();
        assert_eq!(again, s);
        assert!(!db.add_trial(s, &row(1)).unwrap());
        drop(db);
        let db = Records::open(&path).unwrap();
        let h = db.history("A. Resident").unwrap();
        assert_eq!(h.len(), 1);
        assert_eq!(h[0].0.phase, Phase::PreTest);
        assert_eq!(h[0].1, vec![row(0), row(1)]);
        db.set_group("A. Resident", Some("station"), "now").unwrap();
        assert_eq!(
            db.group_of("A. Resident").unwrap().as_deref(),
            Some("station")
        );
    }

    #[test]
    fn a_newer_schema_is_refused_and_a_broken_file_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("records.sqlite");
        drop(Records::open(&path).unwrap());
        let c = Connection::open(&path).unwrap();
        c.execute_batch("PRAGMA user_version = 99;").unwrap();
        drop(c);
        assert!(matches!(
            Records::open(&path),
            Err(RecordsError::TooNew { found: 99, .. })
        ));
        let junk = dir.path().join("junk.sqlite");
        std::fs::write(&junk, vec![7u8; 4096]).unwrap();
        let e = Records::open(&junk).err().unwrap().to_string();
        assert!(e.contains("junk.sqlite"), "{e}");
    }
}
