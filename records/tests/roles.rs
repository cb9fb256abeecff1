//! A locked-down lab server (`records::roles`), against the tests' real PostgreSQL server over
//! TLS: a station login adds its own sessions and trials and nothing else, each other attempt
//! an error from the server itself; an instructor login enters scores, groups and courses
//! (which a station only reads); a station
//! meeting a server that was never set up says who must set it up; eight station logins at
//! once lose and double nothing.

mod support;

use std::process::Command;

use records::db::{Phase, Records, RecordsError, TrialRow};
use records::roles::{Login, add_login, drop_login, init_server};

/// One station of the benchmark, as a process.
#[test]
#[ignore = "run by the roles tests as a station"]
fn bench_station_child() {
    support::bench_station();
}

/// The admin URL with another login.
fn as_login(admin: &str, login: &str, password: &str) -> String {
    records::pg::with_login(admin, login, password)
}

fn trial(ordinal: i64) -> TrialRow {
    TrialRow {
        ordinal,
        target: Some("T1".into()),
        outcome: "reached".into(),
        time_s: 4.0 + ordinal as f64,
        d_w: Some(0.2),
        score: 50.0,
        path_length_m: 0.3,
        contacts: 0,
        detail: "{}".into(),
    }
}

/// A station's own file holding one session of `trials` trials.
fn station_file(dir: &std::path::Path, trainee: &str, trials: i64) -> Records {
    let mut db = Records::open(&dir.join("records.sqlite")).unwrap();
    let s = db
        .begin_session(trainee, "2026-12-23T10:00:00Z", Phase::Practice, "T1", None)
        .unwrap();
    for n in 0..trials {
        db.add_trial(s, &trial(n)).unwrap();
    }
    db
}

/// `sql` run by psql as the login of `url`: stderr where the server refused it.
fn refused(url: &str, sql: &str) -> String {
    let out = Command::new("psql")
        .args([url, "-v", "ON_ERROR_STOP=1", "-tA", "-c", sql])
        .output()
        .expect("psql runs");
    assert!(
        !out.status.success(),
        "the server let `{sql}` through: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

const STATION_A: &str = "lapsim_test_station_a";
const STATION_B: &str = "lapsim_test_station_b";
const INSTRUCTOR: &str = "lapsim_test_instructor";
const PASSWORD: &str = "a station's password";

#[test]
fn a_station_login_adds_its_own_trials_and_the_server_refuses_it_everything_else() {
    let Some(admin) = support::admin_url() else {
        return;
    };
    // The lab's admin as the lab guide makes it: no superuser, allowed to make roles, the
    // owner of the records database.
    let superuser = support::fresh_database(&admin, "lab_roles");
    let made = Command::new("psql")
        .args([superuser.as_str(), "-v", "ON_ERROR_STOP=1", "-c"])
        .arg(format!(
            "DO $$ BEGIN CREATE ROLE lapsim_test_admin LOGIN CREATEROLE; \
             EXCEPTION WHEN duplicate_object THEN NULL; END $$; \
             ALTER ROLE lapsim_test_admin PASSWORD '{}'; \
             ALTER DATABASE lab_roles OWNER TO lapsim_test_admin",
            PASSWORD.replace('\'', "''")
        ))
        .output()
        .unwrap();
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let url = as_login(&superuser, "lapsim_test_admin", PASSWORD);
    drop(Records::open_url(&url).unwrap());
    let first = init_server(&url).unwrap();
    assert_eq!(first.schema_version, records::db::SCHEMA_VERSION);
    // Again: nothing breaks, one policy of each.
    init_server(&url).unwrap();
    for login in [STATION_A, STATION_B] {
        add_login(&url, Login::Station, login, PASSWORD).unwrap();
    }
    add_login(&url, Login::Instructor, INSTRUCTOR, PASSWORD).unwrap();
    assert!(add_login(&url, Login::Station, "x", "short").is_err());
    let (a_url, b_url) = (
        as_login(&url, STATION_A, PASSWORD),
        as_login(&url, STATION_B, PASSWORD),
    );

    // Each station pushes its own session under its own name.
    let dir = tempfile::tempdir().unwrap();
    let (da, db_) = (dir.path().join("a"), dir.path().join("b"));
    std::fs::create_dir_all(&da).unwrap();
    std::fs::create_dir_all(&db_).unwrap();
    let local_a = station_file(&da, "trainee one", 3);
    let local_b = station_file(&db_, "trainee one", 2);
    let server_a = Records::open_url(&a_url).unwrap();
    assert!(!server_a.may("trials", "UPDATE").unwrap());
    assert_eq!(
        records::sync::push_backlog(&local_a, &server_a, STATION_A, |_| {}).unwrap(),
        3
    );
    let server_b = Records::open_url(&b_url).unwrap();
    assert_eq!(
        records::sync::push_backlog(&local_b, &server_b, STATION_B, |_| {}).unwrap(),
        2
    );
    // The review reads every station's sessions.
    assert_eq!(server_a.history("trainee one").unwrap().len(), 2);

    // Station A claiming to be B: refused by the server's row-level policy.
    let other = dir.path().join("c");
    std::fs::create_dir_all(&other).unwrap();
    let local_c = station_file(&other, "trainee two", 1);
    let e = records::sync::push_backlog(&local_c, &server_a, STATION_B, |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("row-level security"), "{e}");
    assert_eq!(Records::open_url(&url).unwrap().trial_count().unwrap(), 5);

    // Straight SQL as station A: no update, no delete, no other station's rows, no admin table.
    for sql in [
        "UPDATE trials SET score = 100",
        "DELETE FROM trials",
        "DELETE FROM sessions",
        "UPDATE trainees SET study_group = 'x'",
        "DELETE FROM trainees",
        "TRUNCATE trials",
        "SELECT * FROM lapsim_admin_log",
        "INSERT INTO manual_scores (trainee_id, phase, score, entered) SELECT id, 'pre_test', 1, 'now' FROM trainees",
        "CREATE TABLE mine (x int)",
    ] {
        let e = refused(&a_url, sql);
        assert!(e.contains("permission denied"), "{sql}: {e}");
    }
    let claims_b = format!(
        "INSERT INTO sessions (trainee_id, started, phase, tasks, station, station_session)
         SELECT id, 'now', 'practice', 'T1', '{STATION_B}', 'forged' FROM trainees LIMIT 1"
    );
    let e = refused(&a_url, &claims_b);
    assert!(e.contains("row-level security policy"), "{e}");
    let into_b = format!(
        "INSERT INTO trials (session_id, ordinal, outcome, time_s, score, path_length_m, contacts, detail)
         SELECT id, 99, 'reached', 1, 1, 1, 0, '{{}}' FROM sessions WHERE station = '{STATION_B}'"
    );
    let e = refused(&a_url, &into_b);
    assert!(e.contains("row-level security policy"), "{e}");

    // The instructor: scores by hand and groups, but no deleting either.
    let instructor = Records::open_url(&as_login(&url, INSTRUCTOR, PASSWORD)).unwrap();
    instructor
        .enter_score("trainee one", Phase::PreTest, 61.0, "2026-12-23T11:00:00Z")
        .unwrap();
    instructor
        .set_group("trainee one", Some("simulator"), "2026-12-23T11:00:00Z")
        .unwrap();
    assert_eq!(
        server_a
            .manual_score("trainee one", Phase::PreTest)
            .unwrap(),
        Some(61.0)
    );
    // Courses are the instructors' to set; a station reads them (its sync copies them).
    let parts = ["time", "score"];
    let course = records::courses::Course::from_toml(
        "name = \"basic\"\n[[step]]\nname = \"learn\"\ntasks = [\"learn\"]\ngate = [\"all\"]\n",
        "basic.toml",
        &parts,
    )
    .unwrap();
    records::courses::save_course(&instructor, &course, &parts, "2026-12-23T11:00:00Z").unwrap();
    records::courses::assign(
        &instructor,
        &records::courses::Assignee::Group("simulator".into()),
        Some("basic"),
        "2026-12-23T11:00:00Z",
    )
    .unwrap();
    let book = records::courses::course_book(&server_a).unwrap();
    assert_eq!(
        book.course_of("trainee one", Some("simulator")).unwrap().0,
        &course
    );
    let e = records::courses::save_course(&server_a, &course, &parts, "2026-12-23T11:00:00Z")
        .unwrap_err()
        .to_string();
    assert!(e.contains("permission denied"), "{e}");
    for sql in [
        "DELETE FROM courses",
        "UPDATE course_assignments SET assignee = 'x'",
    ] {
        let e = refused(&a_url, sql);
        assert!(e.contains("permission denied"), "{sql}: {e}");
    }
    records::sync::sync_round(&local_a, &server_a, STATION_A, |_| {}).unwrap();
    assert_eq!(records::courses::course_book(&local_a).unwrap(), book);
    let e = refused(&as_login(&url, INSTRUCTOR, PASSWORD), "DELETE FROM trials");
    assert!(e.contains("permission denied"), "{e}");
    let e = refused(
        &as_login(&url, INSTRUCTOR, PASSWORD),
        "SELECT * FROM lapsim_admin_log",
    );
    assert!(e.contains("permission denied"), "{e}");

    // Only the admin sets roles up.
    let e = init_server(&a_url).unwrap_err().to_string();
    assert!(e.contains("does not own"), "{e}");
    drop((server_a, server_b, instructor));
    for login in [STATION_A, STATION_B, INSTRUCTOR] {
        drop_login(&url, login).unwrap();
    }
}

#[test]
fn a_station_meeting_a_server_never_set_up_says_who_must_set_it_up() {
    let Some(admin) = support::admin_url() else {
        return;
    };
    let url = support::fresh_database(&admin, "lab_roles_empty");
    // The login exists (made on another database of the cluster: roles are the cluster's).
    let setup = support::fresh_database(&admin, "lab_roles_setup");
    drop(Records::open_url(&setup).unwrap());
    init_server(&setup).unwrap();
    let login = "lapsim_test_station_unmigrated";
    add_login(&setup, Login::Station, login, PASSWORD).unwrap();
    match Records::open_url(&as_login(&url, login, PASSWORD)) {
        Err(e @ RecordsError::NotMigrated { found: 0, .. }) => {
            let words = e.to_string();
            assert!(words.contains("station records init-server"), "{words}");
        }
        other => panic!("expected NotMigrated, got {:?}", other.map(|_| ())),
    }
    // Nothing was made there by the station.
    let out = Command::new("psql")
        .args([
            url.as_str(),
            "-tA",
            "-c",
            "SELECT count(*) FROM pg_tables WHERE schemaname = 'public'",
        ])
        .output()
        .unwrap();
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "0");
    drop_login(&setup, login).unwrap();
}

#[test]
fn eight_station_logins_at_once_put_every_trial_on_the_server_once() {
    let Some(admin) = support::admin_url() else {
        return;
    };
    let url = support::fresh_database(&admin, "lab_roles_eight");
    drop(Records::open_url(&url).unwrap());
    init_server(&url).unwrap();
    let work = tempfile::tempdir().unwrap();
    let made = std::cell::RefCell::new(Vec::new());
    let r = records::lab::run_bench(&url, 8, 200, work.path(), |_, dir, id| {
        // Each station its own login, named as the station.
        add_login(&url, Login::Station, id, PASSWORD).unwrap();
        made.borrow_mut().push(id.to_string());
        let mut c = support::child("bench_station_child");
        c.env("LAB_DIR", dir)
            .env("LAB_URL", as_login(&url, id, PASSWORD))
            .env("LAB_STATION", id)
            .env("LAB_TRIALS", "200")
            .env("LAB_PACE_MS", "0");
        c
    })
    .unwrap();
    eprintln!("under station logins, over TLS: {r:?}");
    assert_eq!(r.written, 1600);
    assert_eq!(r.read_back, 1600);
    assert_eq!(r.duplicates, 0);
    assert_eq!(r.lost, 0);
    for login in made.into_inner() {
        drop_login(&url, &login).unwrap();
    }
}
