//! Erasing a trainee: their rows leave the lab's server and every station, and do not come back.
//!
//! The admin's [`erase`] deletes, in one server transaction, every session, trial and score of
//! the trainee, and the trainee, and records the erasure in `erasures` by a hash of the name
//! ([`trainee_key`]: the name itself is not kept) with the server's time. Every sync round a
//! station reads that table and drops what it holds of an erased trainee from before that
//! time ([`drop_erased`]): rows (with SQLite's `secure_delete`, so no copy stays in the file's
//! free pages) and the session files the rows name. A trigger on the server refuses any
//! session or score of an erased trainee from before the erasure, whoever sends it, so a
//! station that was offline cannot push them back before it has heard. A trainee who comes
//! back after the erasure starts a new record under the same name.

use sha2::{Digest, Sha256};

use crate::db::{Records, RecordsError};

/// The key an erasure is known by: SHA-256 of the name, in hex, the same on every station.
pub fn trainee_key(name: &str) -> String {
    let digest = Sha256::digest(format!("lapsim trainee:{name}").as_bytes());
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// What [`erase`] removed from the server.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Erased {
    pub sessions: u64,
    pub trials: u64,
    pub scores: u64,
    /// When (server time, RFC 3339 UTC): what was recorded before is gone everywhere.
    pub at: String,
}

/// The server's refusal of what an erasure removed (made by [`guard`]).
const REFUSE_ERASED: &str = "CREATE OR REPLACE FUNCTION lapsim_refuse_erased() RETURNS trigger
    LANGUAGE plpgsql SECURITY DEFINER SET search_path = public AS $$
    DECLARE
        name_of TEXT;
        stamp TEXT;
    BEGIN
        SELECT t.name INTO name_of FROM trainees t WHERE t.id = NEW.trainee_id;
        IF TG_TABLE_NAME = 'sessions' THEN stamp := NEW.started; ELSE stamp := NEW.entered; END IF;
        IF EXISTS (SELECT 1 FROM erasures e
                   WHERE e.trainee_key = encode(sha256(convert_to('lapsim trainee:' || name_of, 'UTF8')), 'hex')
                     AND stamp < e.erased) THEN
            RAISE EXCEPTION 'this trainee was erased from the records at the lab''s request: what was recorded before the erasure may not be sent again';
        END IF;
        RETURN NEW;
    END $$";

/// Sets the server's refusal up (idempotent; the admin's, from [`erase`] and `init_server`).
pub(crate) fn guard(db: &Records) -> Result<(), RecordsError> {
    db.exec(REFUSE_ERASED, &[])?;
    for table in ["sessions", "manual_scores"] {
        db.exec(
            &format!("DROP TRIGGER IF EXISTS refuse_erased ON {table}"),
            &[],
        )?;
        db.exec(
            &format!(
                "CREATE TRIGGER refuse_erased BEFORE INSERT ON {table} FOR EACH ROW EXECUTE FUNCTION lapsim_refuse_erased()"
            ),
            &[],
        )?;
    }
    Ok(())
}

/// Erases `trainee` from the server at `admin_url`, as its admin. A trainee the server does
/// not know is still recorded as erased: a station may hold them.
pub fn erase(admin_url: &str, trainee: &str) -> Result<Erased, RecordsError> {
    let db = crate::roles::as_admin(admin_url)?;
    let key = trainee_key(trainee);
    let erased = db.transaction(|db| {
        guard(db)?;
        let at = db
            .rows(
                "SELECT to_char(now() AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS\"Z\"')",
                &[],
            )?
            .first()
            .and_then(|r| r.text(0).ok())
            .ok_or_else(|| db.fail("the server gave no time"))?;
        let id = db
            .rows("SELECT id FROM trainees WHERE name = ?1", &[trainee.into()])?
            .first()
            .and_then(|r| r.int(0).ok());
        let mut erased = Erased {
            at: at.clone(),
            ..Default::default()
        };
        // A course assigned to the trainee by name goes too.
        db.exec(
            "DELETE FROM course_assignments WHERE assignee_kind = 'trainee' AND assignee = ?1",
            &[trainee.into()],
        )?;
        if let Some(id) = id {
            erased.trials = db.exec(
                "DELETE FROM trials WHERE session_id IN (SELECT id FROM sessions WHERE trainee_id = ?1)",
                &[id.into()],
            )?;
            erased.sessions = db.exec("DELETE FROM sessions WHERE trainee_id = ?1", &[id.into()])?;
            erased.scores = db.exec("DELETE FROM manual_scores WHERE trainee_id = ?1", &[id.into()])?;
            db.exec("DELETE FROM trainees WHERE id = ?1", &[id.into()])?;
        }
        db.exec(
            "INSERT INTO erasures (trainee_key, erased) VALUES (?1, ?2)
             ON CONFLICT (trainee_key) DO UPDATE SET erased = excluded.erased",
            &[(&key).into(), (&at).into()],
        )?;
        db.exec(
            &format!(
                "INSERT INTO {} (at, by_login, action) VALUES (?1, current_user, ?2)",
                crate::roles::ADMIN_LOG
            ),
            &[
                (&at).into(),
                format!(
                    "erased a trainee: {} sessions, {} trials, {} scores",
                    erased.sessions, erased.trials, erased.scores
                )
                .as_str()
                .into(),
            ],
        )?;
        Ok(erased)
    })?;
    // Dead rows stay in the tables' pages until vacuumed: now, not some night later.
    for table in ["trials", "sessions", "manual_scores", "trainees"] {
        db.exec(&format!("VACUUM {table}"), &[])?;
    }
    Ok(erased)
}

/// What [`drop_erased`] removed from a station's own file.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Dropped {
    pub sessions: u64,
    pub trials: u64,
    /// Session files deleted (the rows named them).
    pub files: usize,
}

/// Drops from the station's own file (`local`) what it holds of trainees the server says
/// were erased, from before each erasure, and the session files those rows name; the
/// erasures are kept in the file too, so a session file found later is not imported again.
pub fn drop_erased(local: &Records, server: &Records) -> Result<Dropped, RecordsError> {
    let erasures: Vec<(String, String)> = server
        .rows("SELECT trainee_key, erased FROM erasures", &[])?
        .iter()
        .filter_map(|r| Some((r.text(0).ok()?, r.text(1).ok()?)))
        .collect();
    let mut dropped = Dropped::default();
    if erasures.is_empty() {
        return Ok(dropped);
    }
    let erased: std::collections::HashMap<String, String> = erasures.into_iter().collect();
    let trainees: Vec<(i64, String)> = local
        .rows("SELECT id, name FROM trainees", &[])?
        .iter()
        .filter_map(|r| Some((r.int(0).ok()?, r.text(1).ok()?)))
        .collect();
    for (id, name) in trainees {
        let key = trainee_key(&name);
        let Some(at) = erased.get(&key) else {
            continue;
        };
        let files = local.transaction(|db| {
            db.exec(
                "INSERT INTO erasures (trainee_key, erased) VALUES (?1, ?2)
                 ON CONFLICT (trainee_key) DO UPDATE SET erased = excluded.erased",
                &[(&key).into(), at.into()],
            )?;
            let files: Vec<String> = db
                .rows(
                    "SELECT recording FROM sessions WHERE trainee_id = ?1 AND started < ?2
                     AND recording IS NOT NULL",
                    &[id.into(), at.into()],
                )?
                .iter()
                .filter_map(|r| r.text(0).ok())
                .collect();
            dropped.trials += db.exec(
                "DELETE FROM trials WHERE session_id IN
                 (SELECT id FROM sessions WHERE trainee_id = ?1 AND started < ?2)",
                &[id.into(), at.into()],
            )?;
            dropped.sessions += db.exec(
                "DELETE FROM sessions WHERE trainee_id = ?1 AND started < ?2",
                &[id.into(), at.into()],
            )?;
            db.exec(
                "DELETE FROM manual_scores WHERE trainee_id = ?1 AND entered < ?2",
                &[id.into(), at.into()],
            )?;
            db.exec(
                "DELETE FROM trainees WHERE id = ?1
                 AND NOT EXISTS (SELECT 1 FROM sessions WHERE trainee_id = ?1)
                 AND NOT EXISTS (SELECT 1 FROM manual_scores WHERE trainee_id = ?1)",
                &[id.into()],
            )?;
            Ok(files)
        })?;
        for f in files {
            // A recording is a path on this station (synthetic ones name no file).
            let path = std::path::Path::new(&f);
            if path.is_file() && std::fs::remove_file(path).is_ok() {
                dropped.files += 1;
            }
        }
    }
    if dropped.sessions > 0 {
        // Out of the write-ahead log too.
        local.checkpoint()?;
    }
    Ok(dropped)
}

impl Records {
    /// Whether what `trainee` did at `started` was erased (a session file found after the
    /// erasure is not imported again).
    pub fn is_erased(&self, trainee: &str, started: &str) -> Result<bool, RecordsError> {
        let rows = self.rows(
            "SELECT 1 FROM erasures WHERE trainee_key = ?1 AND ?2 < erased",
            &[trainee_key(trainee).into(), started.into()],
        )?;
        Ok(!rows.is_empty())
    }
}
