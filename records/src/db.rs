//! The records database: one schema and one set of migrations on two backends.
//!
//! - **SQLite** (bundled; WAL, full sync): the station's own file, always written first. One
//!   trial is one transaction, committed as the trial ends: a station killed at any moment
//!   loses no committed trial, and SQLite's journal keeps the file readable.
//! - **PostgreSQL** (through libpq, [`crate::pg`]): a lab's server that every station pushes to
//!   ([`crate::sync`]) and the instructor reads across stations. Opened with
//!   [`Records::open_url`].
//!
//! Every method is written once in SQL both understand (`?N` parameters, `ON CONFLICT`,
//! `RETURNING`); the migrations name their column types through three placeholders that each
//! backend spells its own way. Migrations are numbered; each runs in one transaction with
//! its version bump, and a database of a newer schema is refused.

use std::cell::RefCell;
use std::path::Path;
use std::time::Duration;

use rusqlite::Connection;
use serde::{Deserialize, Serialize};

use crate::pg::{PgConnection, redact};

/// Each entry moves the schema one version up. `{id}` is an integer primary key the database
/// numbers, `{int}` a 64-bit integer, `{real}` a double.
const MIGRATIONS: &[&str] = &[
    // 1: trainees, sessions, trials.
    "CREATE TABLE trainees (
        id {id},
        name TEXT NOT NULL UNIQUE,
        study_group TEXT,
        created TEXT NOT NULL
    );
    CREATE TABLE sessions (
        id {id},
        trainee_id {int} NOT NULL REFERENCES trainees(id),
        started TEXT NOT NULL,
        phase TEXT NOT NULL,
        tasks TEXT NOT NULL,
        recording TEXT UNIQUE
    );
    CREATE TABLE trials (
        id {id},
        session_id {int} NOT NULL REFERENCES sessions(id),
        ordinal {int} NOT NULL,
        target TEXT,
        outcome TEXT NOT NULL,
        time_s {real} NOT NULL,
        d_w {real},
        score {real} NOT NULL,
        path_length_m {real} NOT NULL,
        contacts {int} NOT NULL,
        detail TEXT NOT NULL,
        UNIQUE (session_id, ordinal)
    );
    CREATE INDEX trials_by_session ON trials(session_id);",
    // 2: study scores entered by hand (the box-trainer group has no station sessions).
    "CREATE TABLE manual_scores (
        id {id},
        trainee_id {int} NOT NULL REFERENCES trainees(id),
        phase TEXT NOT NULL,
        score {real} NOT NULL,
        entered TEXT NOT NULL,
        UNIQUE (trainee_id, phase)
    );",
    // 3: a lab of stations. On a server a session is known by the station that recorded it
    // and that station's own key for it, so a push repeated after a failure finds the
    // session it already made; a station's own sessions leave both empty. `sync_state` is how
    // far a station's trials have reached each server it pushes to.
    "ALTER TABLE sessions ADD COLUMN station TEXT;
    ALTER TABLE sessions ADD COLUMN station_session TEXT;
    CREATE UNIQUE INDEX sessions_by_station ON sessions(station, station_session);
    CREATE TABLE sync_state (
        server TEXT PRIMARY KEY,
        last_trial {int} NOT NULL
    );",
    // 4: trainees erased from the records (`erasure.rs`), known by a hash of the name only:
    // what was recorded before `erased` (RFC 3339, UTC) is gone and may not come back.
    "CREATE TABLE erasures (
        trainee_key TEXT PRIMARY KEY,
        erased TEXT NOT NULL
    );",
    // 5: curricula (`courses.rs`): a course's steps as JSON, and who takes which course (a
    // trainee by name, or a study group).
    "CREATE TABLE courses (
        id {id},
        name TEXT NOT NULL UNIQUE,
        steps TEXT NOT NULL,
        updated TEXT NOT NULL
    );
    CREATE TABLE course_assignments (
        assignee_kind TEXT NOT NULL,
        assignee TEXT NOT NULL,
        course_id {int} NOT NULL REFERENCES courses(id),
        assigned TEXT NOT NULL,
        PRIMARY KEY (assignee_kind, assignee)
    );",
];

pub const SCHEMA_VERSION: i64 = MIGRATIONS.len() as i64;

#[derive(Debug, thiserror::Error)]
pub enum RecordsError {
    /// `place` is the database file, or the server's address without its password.
    #[error("{place}: {message}")]
    Database { place: String, message: String },
    #[error(
        "{place}: the server's records are at schema {found} and this station needs {needed}, which this login may not make: the lab's admin runs `station records init-server --url ADMIN_URL` (docs/lab.md)"
    )]
    NotMigrated {
        place: String,
        found: i64,
        needed: i64,
    },
    #[error("{place}: written by a newer station (schema {found}, this one knows up to {known})")]
    TooNew {
        place: String,
        found: i64,
        known: i64,
    },
}

/// A name as a person reads it: lower case, runs of spaces as one, none at the ends.
pub fn same_person(name: &str) -> String {
    name.split_whitespace()
        .map(str::to_lowercase)
        .collect::<Vec<_>>()
        .join(" ")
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
    /// The station that recorded it, on a lab's server; `None` in a station's own file.
    pub station: Option<String>,
}

/// A value bound to a statement or read from a row.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Value {
    Null,
    Int(i64),
    Real(f64),
    Text(String),
}

impl From<i64> for Value {
    fn from(v: i64) -> Value {
        Value::Int(v)
    }
}
impl From<f64> for Value {
    fn from(v: f64) -> Value {
        Value::Real(v)
    }
}
impl From<&str> for Value {
    fn from(v: &str) -> Value {
        Value::Text(v.to_string())
    }
}
impl From<String> for Value {
    fn from(v: String) -> Value {
        Value::Text(v)
    }
}
impl From<&String> for Value {
    fn from(v: &String) -> Value {
        Value::Text(v.clone())
    }
}
impl<T: Into<Value>> From<Option<T>> for Value {
    fn from(v: Option<T>) -> Value {
        v.map_or(Value::Null, Into::into)
    }
}

/// One row of a result; the getters say which column they expected when it is something else.
pub(crate) struct Row(Vec<Value>);

impl Row {
    fn get(&self, i: usize) -> &Value {
        self.0.get(i).unwrap_or(&Value::Null)
    }
    pub(crate) fn int(&self, i: usize) -> Result<i64, String> {
        match self.get(i) {
            Value::Int(v) => Ok(*v),
            other => Err(format!("column {i}: expected an integer, found {other:?}")),
        }
    }
    pub(crate) fn real(&self, i: usize) -> Result<f64, String> {
        match self.get(i) {
            Value::Real(v) => Ok(*v),
            Value::Int(v) => Ok(*v as f64),
            other => Err(format!("column {i}: expected a number, found {other:?}")),
        }
    }
    pub(crate) fn opt_real(&self, i: usize) -> Result<Option<f64>, String> {
        match self.get(i) {
            Value::Null => Ok(None),
            _ => self.real(i).map(Some),
        }
    }
    pub(crate) fn text(&self, i: usize) -> Result<String, String> {
        match self.get(i) {
            Value::Text(v) => Ok(v.clone()),
            other => Err(format!("column {i}: expected text, found {other:?}")),
        }
    }
    pub(crate) fn opt_text(&self, i: usize) -> Result<Option<String>, String> {
        match self.get(i) {
            Value::Null => Ok(None),
            _ => self.text(i).map(Some),
        }
    }
}

enum Backend {
    Sqlite(Connection),
    /// libpq's calls need `&mut`; a `Records` is used by one thread at a time.
    Postgres(RefCell<PgConnection>),
}

pub struct Records {
    backend: Backend,
    /// The file, or the server's address without its password.
    place: String,
}

/// How long opening a server may take before the station says it is unreachable.
pub const SERVER_TIMEOUT: Duration = Duration::from_secs(3);

impl Records {
    /// Opens (creating if need be) and migrates the database at `path`.
    pub fn open(path: &Path) -> Result<Records, RecordsError> {
        let place = path.display().to_string();
        let fail = |message: String| RecordsError::Database {
            place: place.clone(),
            message,
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| RecordsError::Database {
                place: dir.display().to_string(),
                message: format!("cannot create: {e}"),
            })?;
        }
        let connection = Connection::open(path).map_err(|e| fail(e.to_string()))?;
        connection
            .execute_batch(
                // secure_delete: what is deleted (an erased trainee) is overwritten, not left in
                // the file's free pages.
                "PRAGMA journal_mode = WAL; PRAGMA synchronous = FULL; PRAGMA foreign_keys = ON; PRAGMA secure_delete = ON;",
            )
            .map_err(|e| fail(e.to_string()))?;
        connection
            .busy_timeout(Duration::from_secs(5))
            .map_err(|e| fail(e.to_string()))?;
        let records = Records {
            backend: Backend::Sqlite(connection),
            place: place.clone(),
        };
        records.migrate()?;
        Ok(records)
    }

    /// Opens and migrates a lab's PostgreSQL server (`postgres://user:password@host/db`).
    /// Wrong addresses, passwords and newer schemas are errors that name the server, never
    /// its password.
    pub fn open_url(url: &str) -> Result<Records, RecordsError> {
        let place = redact(url);
        let connection =
            PgConnection::connect(url, SERVER_TIMEOUT).map_err(|e| RecordsError::Database {
                place: place.clone(),
                message: format!(
                    "cannot reach the records server: {e}{}",
                    tls_hint(&e.to_string())
                ),
            })?;
        let records = Records {
            backend: Backend::Postgres(RefCell::new(connection)),
            place,
        };
        records.migrate()?;
        Ok(records)
    }

    /// How the connection is secured, in words (see [`crate::pg::security_words`]); `None`
    /// for a file.
    pub fn security(&self) -> Option<String> {
        match &self.backend {
            Backend::Sqlite(_) => None,
            Backend::Postgres(c) => Some(crate::pg::security_words(
                &self.place,
                c.borrow().tls_protocol().as_deref(),
            )),
        }
    }

    /// `password` hashed for `user` as the server stores it (see `PgConnection::encrypt_password`).
    pub(crate) fn encrypted_password(
        &self,
        user: &str,
        password: &str,
    ) -> Result<String, RecordsError> {
        match &self.backend {
            Backend::Sqlite(_) => Err(self.fail("a file has no logins")),
            Backend::Postgres(c) => c
                .borrow_mut()
                .encrypt_password(user, password)
                .map_err(|e| self.fail(e)),
        }
    }

    /// Whether this login may `privilege` (`UPDATE`, `INSERT`…) on `table`: always in a file;
    /// on a server, what its grants say (a station login may not update anything).
    pub fn may(&self, table: &str, privilege: &str) -> Result<bool, RecordsError> {
        match &self.backend {
            Backend::Sqlite(_) => Ok(true),
            Backend::Postgres(_) => {
                let rows = self.rows(
                    "SELECT has_any_column_privilege(?1, ?2)::text",
                    &[table.into(), privilege.into()],
                )?;
                Ok(rows.first().and_then(|r| r.text(0).ok()).as_deref() == Some("true"))
            }
        }
    }

    /// Whether the connection runs over TLS (false for a file).
    pub fn uses_tls(&self) -> bool {
        match &self.backend {
            Backend::Sqlite(_) => false,
            Backend::Postgres(c) => c.borrow().tls_protocol().is_some(),
        }
    }

    /// Whether `location` names a server rather than a file.
    pub fn is_server_address(location: &str) -> bool {
        location.starts_with("postgres://") || location.starts_with("postgresql://")
    }

    /// The file, or the server without its password: how messages name this database.
    pub fn place(&self) -> &str {
        &self.place
    }

    /// A connection that failed a statement may be gone (the server restarted); the owner
    /// opens a new one.
    pub fn is_broken(&self) -> bool {
        match &self.backend {
            Backend::Sqlite(_) => false,
            Backend::Postgres(c) => !c.borrow().is_ok(),
        }
    }

    /// An error naming this database.
    pub(crate) fn fail(&self, message: impl std::fmt::Display) -> RecordsError {
        RecordsError::Database {
            place: self.place.clone(),
            message: message.to_string(),
        }
    }

    /// Runs one statement; its rows. `?N` parameters on both backends.
    pub(crate) fn rows(&self, sql: &str, params: &[Value]) -> Result<Vec<Row>, RecordsError> {
        match &self.backend {
            Backend::Sqlite(c) => {
                let mut stmt = c.prepare_cached(sql).map_err(|e| self.fail(e))?;
                let columns = stmt.column_count();
                let mut rows = stmt
                    .query(rusqlite::params_from_iter(sqlite_parameters(params)))
                    .map_err(|e| self.fail(e))?;
                let mut out = Vec::new();
                while let Some(r) = rows.next().map_err(|e| self.fail(e))? {
                    let mut row = Vec::with_capacity(columns);
                    for i in 0..columns {
                        use rusqlite::types::ValueRef;
                        row.push(match r.get_ref(i).map_err(|e| self.fail(e))? {
                            ValueRef::Null => Value::Null,
                            ValueRef::Integer(v) => Value::Int(v),
                            ValueRef::Real(v) => Value::Real(v),
                            ValueRef::Text(t) => Value::Text(String::from_utf8_lossy(t).into()),
                            ValueRef::Blob(b) => Value::Text(String::from_utf8_lossy(b).into()),
                        });
                    }
                    out.push(Row(row));
                }
                Ok(out)
            }
            Backend::Postgres(c) => c
                .borrow_mut()
                .execute(&dollar_parameters(sql), &text_parameters(params))
                .map(|(rows, _)| rows.into_iter().map(Row).collect())
                .map_err(|e| self.fail(e)),
        }
    }

    /// Runs one statement; the count of rows it changed.
    pub(crate) fn exec(&self, sql: &str, params: &[Value]) -> Result<u64, RecordsError> {
        match &self.backend {
            Backend::Sqlite(c) => {
                let mut stmt = c.prepare_cached(sql).map_err(|e| self.fail(e))?;
                stmt.execute(rusqlite::params_from_iter(sqlite_parameters(params)))
                    .map(|n| n as u64)
                    .map_err(|e| self.fail(e))
            }
            Backend::Postgres(c) => c
                .borrow_mut()
                .execute(&dollar_parameters(sql), &text_parameters(params))
                .map(|(_, n)| n)
                .map_err(|e| self.fail(e)),
        }
    }

    /// Runs `work` in one transaction: all of it is committed, or none. On SQLite it takes
    /// the write lock as it begins (IMMEDIATE), so the station and its sync writing the same
    /// file at once wait for each other instead of failing half-way.
    pub(crate) fn transaction<T>(
        &self,
        work: impl FnOnce(&Records) -> Result<T, RecordsError>,
    ) -> Result<T, RecordsError> {
        match self.backend {
            Backend::Sqlite(_) => self.batch("BEGIN IMMEDIATE")?,
            Backend::Postgres(_) => self.batch("BEGIN")?,
        }
        match work(self).and_then(|t| self.exec("COMMIT", &[]).map(|_| t)) {
            Ok(t) => Ok(t),
            Err(e) => {
                // A connection that is gone has nothing to roll back.
                let _ = self.exec("ROLLBACK", &[]);
                Err(e)
            }
        }
    }

    /// A station's file: the write-ahead log folded into the file and emptied (after an
    /// erasure, so no copy of the rows stays in the log). Nothing on a server.
    pub(crate) fn checkpoint(&self) -> Result<(), RecordsError> {
        match self.backend {
            Backend::Sqlite(_) => self
                .rows("PRAGMA wal_checkpoint(TRUNCATE)", &[])
                .map(|_| ()),
            Backend::Postgres(_) => Ok(()),
        }
    }

    /// Several statements at once (a migration step).
    fn batch(&self, sql: &str) -> Result<(), RecordsError> {
        match &self.backend {
            Backend::Sqlite(c) => c.execute_batch(sql).map_err(|e| self.fail(e)),
            // PostgreSQL takes one statement per call with parameters; ours hold no `;`
            // inside a statement.
            Backend::Postgres(_) => sql
                .split(';')
                .filter(|statement| !statement.trim().is_empty())
                .try_for_each(|statement| self.exec(statement, &[]).map(|_| ())),
        }
    }

    /// Inside a transaction: only one connection changes the schema at a time (on SQLite the
    /// transaction's write lock already is that).
    fn lock_schema(&self) -> Result<(), RecordsError> {
        match self.backend {
            Backend::Sqlite(_) => Ok(()),
            Backend::Postgres(_) => self.batch("SELECT pg_advisory_xact_lock(7215019)"),
        }
    }

    fn dialect(&self) -> Dialect {
        match self.backend {
            Backend::Sqlite(_) => Dialect::Sqlite,
            Backend::Postgres(_) => Dialect::Postgres,
        }
    }

    /// The migrations from the database's version on, each step and its version number in
    /// one transaction. Stations of a lab start together (and a station's sync opens its file
    /// beside the station): the transaction's lock makes one of them migrate while the others
    /// wait, then find the step done.
    fn migrate(&self) -> Result<(), RecordsError> {
        if let Backend::Postgres(_) = self.backend {
            // A locked-down server's stations may not change the schema (roles.rs): one that
            // is up to date needs nothing, one that is behind is the admin's to migrate.
            let found = self.server_schema_version()?;
            if found == Some(SCHEMA_VERSION) {
                return Ok(());
            }
            if let Some(found) = found
                && found > SCHEMA_VERSION
            {
                return Err(self.too_new(found));
            }
            if !self.may_change_schema()? {
                return Err(RecordsError::NotMigrated {
                    place: self.place.clone(),
                    found: found.unwrap_or(0),
                    needed: SCHEMA_VERSION,
                });
            }
            // A server keeps its version in a table (SQLite has `user_version`).
            self.transaction(|db| {
                db.lock_schema()?;
                db.batch(
                    "CREATE TABLE IF NOT EXISTS lapsim_schema (version BIGINT NOT NULL);
                     INSERT INTO lapsim_schema (version) SELECT 0
                     WHERE NOT EXISTS (SELECT 1 FROM lapsim_schema)",
                )
            })?;
        }
        let version = self.schema_version()?;
        if version > SCHEMA_VERSION {
            return Err(self.too_new(version));
        }
        for (i, sql) in MIGRATIONS.iter().enumerate().skip(version as usize) {
            self.transaction(|db| {
                db.lock_schema()?;
                if db.schema_version()? > i as i64 {
                    return Ok(());
                }
                db.batch(&spell(sql, db.dialect()))?;
                db.batch(&match db.dialect() {
                    Dialect::Sqlite => format!("PRAGMA user_version = {}", i + 1),
                    Dialect::Postgres => format!("UPDATE lapsim_schema SET version = {}", i + 1),
                })
            })?;
        }
        Ok(())
    }

    /// A server's schema version, `None` where it has no records yet.
    fn server_schema_version(&self) -> Result<Option<i64>, RecordsError> {
        let exists = self.rows("SELECT to_regclass('lapsim_schema')::text", &[])?;
        if exists
            .first()
            .and_then(|r| r.opt_text(0).ok())
            .flatten()
            .is_none()
        {
            return Ok(None);
        }
        self.schema_version().map(Some)
    }

    /// Whether this login may create tables in the server's schema (a station login may not).
    fn may_change_schema(&self) -> Result<bool, RecordsError> {
        let rows = self.rows(
            "SELECT has_schema_privilege(current_schema(), 'CREATE')::text",
            &[],
        )?;
        Ok(rows.first().and_then(|r| r.text(0).ok()).as_deref() == Some("true"))
    }

    fn too_new(&self, found: i64) -> RecordsError {
        RecordsError::TooNew {
            place: self.place.clone(),
            found,
            known: SCHEMA_VERSION,
        }
    }

    pub fn schema_version(&self) -> Result<i64, RecordsError> {
        let sql = match self.backend {
            Backend::Sqlite(_) => "PRAGMA user_version",
            Backend::Postgres(_) => "SELECT version FROM lapsim_schema",
        };
        let rows = self.rows(sql, &[])?;
        rows.first()
            .map_or(Ok(0), |r| r.int(0))
            .map_err(|e| self.fail(e))
    }

    /// The database's own consistency check ("ok" when sound; a server checks itself).
    pub fn integrity(&self) -> Result<String, RecordsError> {
        match self.backend {
            Backend::Sqlite(_) => {
                let rows = self.rows("PRAGMA integrity_check", &[])?;
                rows.first()
                    .map_or(Ok(String::new()), |r| r.text(0))
                    .map_err(|e| self.fail(e))
            }
            Backend::Postgres(_) => Ok("ok".into()),
        }
    }

    fn one_int(&self, sql: &str, params: &[Value]) -> Result<Option<i64>, RecordsError> {
        let rows = self.rows(sql, params)?;
        rows.first()
            .map(|r| r.int(0))
            .transpose()
            .map_err(|e| self.fail(e))
    }

    /// The trainee's id, created on first use.
    pub fn trainee(&self, name: &str, now: &str) -> Result<i64, RecordsError> {
        self.exec(
            "INSERT INTO trainees (name, created) VALUES (?1, ?2) ON CONFLICT (name) DO NOTHING",
            &[name.into(), now.into()],
        )?;
        self.one_int("SELECT id FROM trainees WHERE name = ?1", &[name.into()])?
            .ok_or_else(|| self.fail(format!("trainee {name:?} vanished")))
    }

    /// The trainee's id, created on first use in `group` (an existing trainee's group is left
    /// as it is).
    pub fn trainee_in_group(
        &self,
        name: &str,
        group: Option<&str>,
        now: &str,
    ) -> Result<i64, RecordsError> {
        self.exec(
            "INSERT INTO trainees (name, study_group, created) VALUES (?1, ?2, ?3)
             ON CONFLICT (name) DO NOTHING",
            &[name.into(), group.into(), now.into()],
        )?;
        self.one_int("SELECT id FROM trainees WHERE name = ?1", &[name.into()])?
            .ok_or_else(|| self.fail(format!("trainee {name:?} vanished")))
    }

    pub fn set_group(
        &self,
        trainee: &str,
        group: Option<&str>,
        now: &str,
    ) -> Result<(), RecordsError> {
        let id = self.trainee(trainee, now)?;
        self.exec(
            "UPDATE trainees SET study_group = ?1 WHERE id = ?2",
            &[group.into(), id.into()],
        )?;
        Ok(())
    }

    pub fn group_of(&self, trainee: &str) -> Result<Option<String>, RecordsError> {
        let rows = self.rows(
            "SELECT study_group FROM trainees WHERE name = ?1",
            &[trainee.into()],
        )?;
        rows.first()
            .map(|r| r.opt_text(0))
            .transpose()
            .map(Option::flatten)
            .map_err(|e| self.fail(e))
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
            && let Some(id) =
                self.one_int("SELECT id FROM sessions WHERE recording = ?1", &[r.into()])?
        {
            return Ok(id);
        }
        let trainee_id = self.trainee(trainee, started)?;
        self.one_int(
            "INSERT INTO sessions (trainee_id, started, phase, tasks, recording)
             VALUES (?1, ?2, ?3, ?4, ?5) RETURNING id",
            &[
                trainee_id.into(),
                started.into(),
                phase.as_str().into(),
                tasks.into(),
                recording.into(),
            ],
        )?
        .ok_or_else(|| self.fail("a new session has no id"))
    }

    /// Stores one finished trial in one transaction. A trial already stored (same session
    /// and ordinal) is left as it is, so importing twice changes nothing.
    pub fn add_trial(&mut self, session: i64, trial: &TrialRow) -> Result<bool, RecordsError> {
        self.transaction(|db| db.insert_trial(session, trial))
    }

    /// The insert of [`Records::add_trial`], inside a caller's transaction.
    pub(crate) fn insert_trial(
        &self,
        session: i64,
        trial: &TrialRow,
    ) -> Result<bool, RecordsError> {
        let added = self.exec(
            "INSERT INTO trials
             (session_id, ordinal, target, outcome, time_s, d_w, score, path_length_m, contacts, detail)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)
             ON CONFLICT (session_id, ordinal) DO NOTHING",
            &[
                session.into(),
                trial.ordinal.into(),
                trial.target.as_ref().into(),
                (&trial.outcome).into(),
                trial.time_s.into(),
                trial.d_w.into(),
                trial.score.into(),
                trial.path_length_m.into(),
                trial.contacts.into(),
                (&trial.detail).into(),
            ],
        )?;
        Ok(added == 1)
    }

    /// Another trainee of the records whose name is this one's to a person, not to the
    /// records: the same once case and spacing are set aside ("Ana  Ruiz" for "ana ruiz").
    /// A session under such a name would split one person's records in two.
    pub fn name_collision(&self, name: &str) -> Result<Option<String>, RecordsError> {
        let key = same_person(name);
        Ok(self
            .trainees()?
            .into_iter()
            .map(|(other, _)| other)
            .find(|other| other != name && same_person(other) == key))
    }

    pub fn trainees(&self) -> Result<Vec<(String, Option<String>)>, RecordsError> {
        self.rows("SELECT name, study_group FROM trainees ORDER BY name", &[])?
            .iter()
            .map(|r| Ok((r.text(0)?, r.opt_text(1)?)))
            .collect::<Result<_, String>>()
            .map_err(|e| self.fail(e))
    }

    /// Every session of `trainee`, oldest first, with its trials in order (on a server: from
    /// every station).
    pub fn history(&self, trainee: &str) -> Result<Vec<(SessionRow, Vec<TrialRow>)>, RecordsError> {
        let sessions: Vec<SessionRow> = self
            .rows(
                "SELECT s.id, t.name, s.started, s.phase, s.tasks, s.recording, s.station
                 FROM sessions s JOIN trainees t ON t.id = s.trainee_id
                 WHERE t.name = ?1 ORDER BY s.started, s.id",
                &[trainee.into()],
            )?
            .iter()
            .map(|r| {
                Ok(SessionRow {
                    id: r.int(0)?,
                    trainee: r.text(1)?,
                    started: r.text(2)?,
                    phase: Phase::parse(&r.text(3)?).unwrap_or(Phase::Practice),
                    tasks: r.text(4)?,
                    recording: r.opt_text(5)?,
                    station: r.opt_text(6)?,
                })
            })
            .collect::<Result<_, String>>()
            .map_err(|e| self.fail(e))?;
        sessions
            .into_iter()
            .map(|s| {
                let trials = self.trials(s.id)?;
                Ok((s, trials))
            })
            .collect()
    }

    pub fn trials(&self, session: i64) -> Result<Vec<TrialRow>, RecordsError> {
        self.rows(
            "SELECT ordinal, target, outcome, time_s, d_w, score, path_length_m, contacts, detail
             FROM trials WHERE session_id = ?1 ORDER BY ordinal",
            &[session.into()],
        )?
        .iter()
        .map(trial_of)
        .collect::<Result<_, String>>()
        .map_err(|e| self.fail(e))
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
        self.exec(
            "INSERT INTO manual_scores (trainee_id, phase, score, entered) VALUES (?1, ?2, ?3, ?4)
             ON CONFLICT (trainee_id, phase) DO UPDATE SET score = excluded.score, entered = excluded.entered",
            &[id.into(), phase.as_str().into(), score.into(), now.into()],
        )?;
        Ok(())
    }

    pub fn manual_score(&self, trainee: &str, phase: Phase) -> Result<Option<f64>, RecordsError> {
        let rows = self.rows(
            "SELECT m.score FROM manual_scores m JOIN trainees t ON t.id = m.trainee_id
             WHERE t.name = ?1 AND m.phase = ?2",
            &[trainee.into(), phase.as_str().into()],
        )?;
        rows.first()
            .map(|r| r.real(0))
            .transpose()
            .map_err(|e| self.fail(e))
    }

    pub fn trial_count(&self) -> Result<i64, RecordsError> {
        Ok(self
            .one_int("SELECT COUNT(*) FROM trials", &[])?
            .unwrap_or(0))
    }
}

pub(crate) fn trial_of(r: &Row) -> Result<TrialRow, String> {
    Ok(TrialRow {
        ordinal: r.int(0)?,
        target: r.opt_text(1)?,
        outcome: r.text(2)?,
        time_s: r.real(3)?,
        d_w: r.opt_real(4)?,
        score: r.real(5)?,
        path_length_m: r.real(6)?,
        contacts: r.int(7)?,
        detail: r.text(8)?,
    })
}

#[derive(Clone, Copy)]
enum Dialect {
    Sqlite,
    Postgres,
}

/// A migration in the backend's own words for its column types.
fn spell(sql: &str, dialect: Dialect) -> String {
    let (id, int, real) = match dialect {
        Dialect::Sqlite => ("INTEGER PRIMARY KEY", "INTEGER", "REAL"),
        Dialect::Postgres => (
            "BIGINT GENERATED BY DEFAULT AS IDENTITY PRIMARY KEY",
            "BIGINT",
            "DOUBLE PRECISION",
        ),
    };
    sql.replace("{id}", id)
        .replace("{int}", int)
        .replace("{real}", real)
}

fn sqlite_parameters(params: &[Value]) -> Vec<rusqlite::types::Value> {
    use rusqlite::types::Value as V;
    params
        .iter()
        .map(|v| match v {
            Value::Null => V::Null,
            Value::Int(i) => V::Integer(*i),
            Value::Real(r) => V::Real(*r),
            Value::Text(t) => V::Text(t.clone()),
        })
        .collect()
}

/// Parameters in PostgreSQL's text form.
fn text_parameters(params: &[Value]) -> Vec<Option<String>> {
    params
        .iter()
        .map(|v| match v {
            Value::Null => None,
            Value::Int(i) => Some(i.to_string()),
            // Rust prints the shortest text that reads back to the same double.
            Value::Real(r) => Some(format!("{r:?}")),
            Value::Text(t) => Some(t.clone()),
        })
        .collect()
}

/// `?N` parameters as PostgreSQL writes them (`$N`); our statements hold no `?` elsewhere.
fn dollar_parameters(sql: &str) -> String {
    sql.replace('?', "$")
}

/// What to do about a refused certificate, where libpq's words leave it to the reader.
fn tls_hint(message: &str) -> &'static str {
    if message.contains("root certificate file") {
        " (the server's certificate is checked against the lab's CA: give its file as \
         sslrootcert=FILE in the address, which is a station's `records_ca` setting)"
    } else if message.contains("certificate verify failed") {
        " (the server's certificate is not signed by the CA given: the lab's CA file, or a \
         server posing as the lab's)"
    } else if message.contains("does not support SSL") {
        " (the server has no TLS: turn it on there, docs/lab.md; a plain connection only with \
         sslmode=disable in the address)"
    } else if message.contains("does not match host name") {
        " (the address must name the server as its certificate does)"
    } else {
        ""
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
    fn a_name_that_is_another_trainees_to_a_person_is_found() {
        let dir = tempfile::tempdir().unwrap();
        let db = Records::open(&dir.path().join("records.sqlite")).unwrap();
        db.trainee("Ana Ruiz", "now").unwrap();
        db.trainee("Ben", "now").unwrap();
        for same in ["ana ruiz", "  Ana   Ruiz ", "ANA RUIZ"] {
            assert_eq!(
                db.name_collision(same).unwrap().as_deref(),
                Some("Ana Ruiz"),
                "{same:?}"
            );
        }
        // The name itself, and names that differ in letters, are not collisions.
        assert_eq!(db.name_collision("Ana Ruiz").unwrap(), None);
        assert_eq!(db.name_collision("Ana Ruiz-Lopez").unwrap(), None);
        assert_eq!(db.name_collision("Bena").unwrap(), None);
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
