//! A lab server locked down: three kinds of login, each allowed what its job needs and no more,
//! enforced by the server (grants and row-level security), not by trust in the station.
//!
//! - **station** (members of [`STATION_ROLE`]): adds trainees, its own sessions (`station` is
//!   its login name) and their trials; reads what the review needs. No UPDATE or DELETE on
//!   anything; a session that names another station, or a trial in one, is refused by a
//!   row-level policy; the admin's tables are not readable.
//! - **instructor** (members of [`INSTRUCTOR_ROLE`]): reads everything, enters scores by hand,
//!   sets trainees' groups.
//! - **admin**: the login that owns the tables (the one that ran [`init_server`]): migrations,
//!   logins, erasure ([`crate::erasure::erase`]). A table's owner is not subject to its
//!   row-level policies.
//!
//! [`init_server`] is idempotent: run again after an upgrade it migrates and re-grants.

use crate::db::{Records, RecordsError, SCHEMA_VERSION};

/// The group role every station login is a member of.
pub const STATION_ROLE: &str = "lapsim_station";
/// The group role every instructor login is a member of.
pub const INSTRUCTOR_ROLE: &str = "lapsim_instructor";
/// What the admin did, when (no trainee's name): readable by the admin alone.
pub const ADMIN_LOG: &str = "lapsim_admin_log";

/// The records' tables a station or an instructor reads.
const RECORD_TABLES: &[&str] = &[
    "trainees",
    "sessions",
    "trials",
    "manual_scores",
    "courses",
    "course_assignments",
];

/// Which kind of login [`add_login`] makes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Login {
    Station,
    Instructor,
}

impl Login {
    fn group(self) -> &'static str {
        match self {
            Login::Station => STATION_ROLE,
            Login::Instructor => INSTRUCTOR_ROLE,
        }
    }
}

/// An SQL identifier, quoted (any name a lab gives a station is safe in a statement).
fn identifier(name: &str) -> String {
    format!("\"{}\"", name.replace('"', "\"\""))
}

/// An SQL string literal (standard_conforming_strings, on since PostgreSQL 9.1).
fn literal(text: &str) -> String {
    format!("'{}'", text.replace('\'', "''"))
}

/// The admin's connection: a server (not a file), reached as the owner of the records' tables.
pub(crate) fn as_admin(admin_url: &str) -> Result<Records, RecordsError> {
    if !Records::is_server_address(admin_url) {
        return Err(RecordsError::Database {
            place: admin_url.to_string(),
            message: "roles are a server's: give its address (postgres://…)".into(),
        });
    }
    let db = Records::open_url(admin_url)?;
    let owner = db.rows(
        "SELECT (tableowner::text = current_user::text)::text FROM pg_tables
         WHERE schemaname = current_schema() AND tablename = 'trials'",
        &[],
    )?;
    let owns = owner
        .first()
        .and_then(|r| r.text(0).ok())
        .is_some_and(|t| t == "true");
    if !owns {
        return Err(db.fail(
            "this login does not own the records' tables: roles, migrations and erasure are \
             the admin's (the login that made the records database)",
        ));
    }
    Ok(db)
}

/// What [`init_server`] did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct InitReport {
    pub schema_version: i64,
    /// The group roles made now (none when they were there already).
    pub roles_made: Vec<String>,
}

/// Migrates the server to this build's schema and sets up the roles, grants and row-level
/// policies, as the admin (the login that owns the tables, or an empty database's owner).
pub fn init_server(admin_url: &str) -> Result<InitReport, RecordsError> {
    let db = as_admin(admin_url)?;
    let mut roles_made = Vec::new();
    db.transaction(|db| {
        db.exec("SELECT pg_advisory_xact_lock(7215019)", &[])?;
        for group in [STATION_ROLE, INSTRUCTOR_ROLE] {
            let exists = !db
                .rows("SELECT 1 FROM pg_roles WHERE rolname = ?1", &[group.into()])?
                .is_empty();
            if !exists {
                db.exec(&format!("CREATE ROLE {} NOLOGIN", identifier(group)), &[])?;
                roles_made.push(group.to_string());
            }
        }
        let (station, instructor) = (identifier(STATION_ROLE), identifier(INSTRUCTOR_ROLE));
        let tables = RECORD_TABLES.join(", ");
        let statements = [
            format!(
                "CREATE TABLE IF NOT EXISTS {ADMIN_LOG} (at TEXT NOT NULL, by_login TEXT NOT NULL, action TEXT NOT NULL)"
            ),
            // Nothing for anyone but what follows.
            format!("REVOKE ALL ON {tables}, lapsim_schema, erasures, {ADMIN_LOG} FROM PUBLIC, {station}, {instructor}"),
            format!("GRANT USAGE ON SCHEMA public TO {station}, {instructor}"),
            format!("GRANT USAGE ON ALL SEQUENCES IN SCHEMA public TO {station}, {instructor}"),
            // `erasures` holds hashes of names only: every station reads it to drop its copies.
            format!("GRANT SELECT ON {tables}, lapsim_schema, erasures TO {station}, {instructor}"),
            format!("GRANT INSERT ON trainees, sessions, trials TO {station}"),
            format!("GRANT INSERT ON trainees, manual_scores TO {instructor}"),
            format!("GRANT UPDATE (score, entered) ON manual_scores TO {instructor}"),
            format!("GRANT UPDATE (study_group) ON trainees TO {instructor}"),
            // Courses are the instructors' to set (a station reads them, and copies them).
            format!("GRANT INSERT, UPDATE, DELETE ON courses, course_assignments TO {instructor}"),
        ];
        for sql in &statements {
            db.exec(sql, &[])?;
        }
        for table in RECORD_TABLES {
            db.exec(&format!("ALTER TABLE {table} ENABLE ROW LEVEL SECURITY"), &[])?;
            // Reading is open to both (the review shows a trainee's sessions from every
            // station); writing is what the policies below allow.
            policy(db, table, "station_reads", &format!("FOR SELECT TO {station} USING (true)"))?;
            policy(db, table, "instructor_all", &format!("FOR ALL TO {instructor} USING (true) WITH CHECK (true)"))?;
        }
        crate::erasure::guard(db)?;
        policy(db, "trainees", "station_adds", &format!("FOR INSERT TO {station} WITH CHECK (true)"))?;
        policy(
            db,
            "sessions",
            "station_adds_its_own",
            &format!("FOR INSERT TO {station} WITH CHECK (station = current_user::text)"),
        )?;
        policy(
            db,
            "trials",
            "station_adds_to_its_own",
            &format!(
                "FOR INSERT TO {station} WITH CHECK (EXISTS (SELECT 1 FROM sessions s \
                 WHERE s.id = session_id AND s.station = current_user::text))"
            ),
        )?;
        db.exec(
            &format!(
                "INSERT INTO {ADMIN_LOG} (at, by_login, action) VALUES (now()::text, current_user, ?1)"
            ),
            &[format!("init-server: schema {SCHEMA_VERSION}, roles and policies").as_str().into()],
        )?;
        Ok(())
    })?;
    Ok(InitReport {
        schema_version: db.schema_version()?,
        roles_made,
    })
}

/// A row-level policy, made anew (so a second `init_server` leaves one of each).
fn policy(db: &Records, table: &str, name: &str, body: &str) -> Result<(), RecordsError> {
    db.exec(&format!("DROP POLICY IF EXISTS {name} ON {table}"), &[])?;
    db.exec(&format!("CREATE POLICY {name} ON {table} {body}"), &[])?;
    Ok(())
}

/// Makes (or gives a new password to) a login of `kind` named `name`. A station's login name
/// is its `station_id`: the server lets it add only sessions that name it. The password goes
/// to the server already hashed (SCRAM), never in clear.
pub fn add_login(
    admin_url: &str,
    kind: Login,
    name: &str,
    password: &str,
) -> Result<(), RecordsError> {
    // `?` would read as a statement's parameter (db.rs spells `?N` as `$N`).
    if name.trim().is_empty() || name.len() > 63 || name.contains(['?', '\0']) {
        return Err(RecordsError::Database {
            place: crate::pg::redact(admin_url),
            message: format!("a login name has 1 to 63 characters, none of them `?`: {name:?}"),
        });
    }
    if password.len() < 12 {
        return Err(RecordsError::Database {
            place: crate::pg::redact(admin_url),
            message: "a login's password has at least 12 characters".into(),
        });
    }
    let db = as_admin(admin_url)?;
    let hashed = db.encrypted_password(name, password)?;
    db.transaction(|db| {
        let exists = !db
            .rows("SELECT 1 FROM pg_roles WHERE rolname = ?1", &[name.into()])?
            .is_empty();
        let verb = if exists { "ALTER" } else { "CREATE" };
        db.exec(
            &format!("{verb} ROLE {} LOGIN PASSWORD {}", identifier(name), literal(&hashed)),
            &[],
        )?;
        db.exec(
            &format!("GRANT {} TO {}", identifier(kind.group()), identifier(name)),
            &[],
        )?;
        db.exec(
            &format!("INSERT INTO {ADMIN_LOG} (at, by_login, action) VALUES (now()::text, current_user, ?1)"),
            &[
                format!("{} login {name}", if exists { "new password for" } else { "made" })
                    .as_str()
                    .into(),
            ],
        )?;
        Ok(())
    })
}

/// Removes a login (its sessions stay: they are the trainees' records).
pub fn drop_login(admin_url: &str, name: &str) -> Result<(), RecordsError> {
    let db = as_admin(admin_url)?;
    db.exec(&format!("DROP ROLE IF EXISTS {}", identifier(name)), &[])?;
    Ok(())
}
