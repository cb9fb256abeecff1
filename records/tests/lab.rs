//! A lab of stations on one PostgreSQL server (the tests' own, see `support`): concurrent
//! stations, a station killed mid-trial, and servers that are wrong in every way a lab meets.
//! The station processes are this test binary itself, started again running an ignored test.

mod support;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use records::db::{Phase, Records, RecordsError, TrialRow};
use records::sync::Syncer;

use support::{bench, child};

/// One station of the benchmark, as a process.
#[test]
#[ignore = "run by the lab tests as a station"]
fn bench_station_child() {
    support::bench_station();
}

#[test]
fn eight_stations_at_once_put_every_trial_on_the_server_once() {
    let Some(admin) = support::admin_url() else {
        return;
    };
    let url = support::fresh_database(&admin, "lab_eight_stations");
    let r = bench(&url, 8, 200, 0);
    eprintln!("{r:?}");
    assert_eq!(r.written, 1600);
    assert_eq!(r.read_back, 1600);
    assert_eq!(r.duplicates, 0);
    assert_eq!(r.lost, 0);
    assert!(r.commit_ms.p50 > 0.0 && r.commit_ms.p99 >= r.commit_ms.p50);
    // The instructor's view: five trainees, each with sessions from several stations.
    let server = Records::open_url(&url).unwrap();
    let trainees = server.trainees().unwrap();
    assert!(trainees.len() <= 5 && !trainees.is_empty(), "{trainees:?}");
    let stations: std::collections::BTreeSet<String> = trainees
        .iter()
        .flat_map(|(name, _)| server.history(name).unwrap())
        .filter_map(|(s, _)| s.station)
        .collect();
    assert_eq!(stations.len(), 8);
    assert_eq!(server.trial_count().unwrap(), 1600);
}

/// Writes trials as fast as it can, its sync pushing, printing each committed ordinal.
#[test]
#[ignore = "run by the station-kill test as the station"]
fn killed_station_child() {
    let (Ok(dir), Ok(url)) = (std::env::var("LAB_DIR"), std::env::var("LAB_URL")) else {
        return;
    };
    let path = std::path::Path::new(&dir).join("records.sqlite");
    let mut db = Records::open(&path).unwrap();
    let _sync = Syncer::start(path, url, "killed station".into(), || {}).unwrap();
    let session = db
        .begin_session(
            "kill trainee",
            "2026-12-17T09:00:00Z",
            Phase::Practice,
            "T0",
            Some("kill.jsonl"),
        )
        .unwrap();
    for n in 0.. {
        db.add_trial(session, &trial(n)).unwrap();
        println!("committed {n}");
        _sync.wake();
    }
}

fn trial(n: i64) -> TrialRow {
    TrialRow {
        ordinal: n,
        target: Some("T4".into()),
        outcome: "reached".into(),
        time_s: 2.5,
        d_w: Some(0.6),
        score: 50.0,
        path_length_m: 0.1,
        contacts: 0,
        detail: format!("{{\"n\":{n}}}"),
    }
}

#[test]
fn a_station_killed_mid_trial_sends_every_committed_trial_at_its_next_start() {
    let Some(admin) = support::admin_url() else {
        return;
    };
    let url = support::fresh_database(&admin, "lab_killed_station");
    let dir = tempfile::tempdir().unwrap();
    let mut seed = 0x9E3779B97F4A7C15u64;
    for round in 0..4 {
        let mut c = child("killed_station_child")
            .env("LAB_DIR", dir.path())
            .env("LAB_URL", &url)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        let wait = Duration::from_millis(300 + seed % 700);
        let out = c.stdout.take().unwrap();
        let reader = std::thread::spawn(move || {
            BufReader::new(out)
                .lines()
                .map_while(Result::ok)
                .filter(|l| l.contains("committed "))
                .count()
        });
        std::thread::sleep(wait);
        c.kill().unwrap(); // SIGKILL
        c.wait().unwrap();
        let acknowledged = reader.join().unwrap();
        eprintln!("round {round}: killed after {wait:?}, {acknowledged} commits acknowledged");
        assert!(acknowledged > 0, "the station wrote nothing in {wait:?}");
    }
    // Everything the station's file holds now (at least what it acknowledged) reaches the
    // server when the station starts again.
    let path = dir.path().join("records.sqlite");
    let local = Records::open(&path).unwrap();
    let committed = local.trial_count().unwrap();
    let before = records::sync::backlog(&local, &records::pg::redact(&url)).unwrap();
    eprintln!("{committed} trials committed on the station, {before} not yet on the server");
    let sync = Syncer::start(path, url.clone(), "killed station".into(), || {}).unwrap();
    assert!(sync.settle(Duration::from_secs(60)), "{:?}", sync.status());
    drop(sync);
    let server = Records::open_url(&url).unwrap();
    assert_eq!(
        server.trial_count().unwrap(),
        committed,
        "each trial once, none lost"
    );
    let h = server.history("kill trainee").unwrap();
    assert_eq!(
        h.len(),
        1,
        "one session on the server, however often the push was cut"
    );
    let ordinals: Vec<i64> = h[0].1.iter().map(|t| t.ordinal).collect();
    assert_eq!(ordinals, (0..committed).collect::<Vec<_>>());
}

#[test]
fn wrong_servers_are_named_and_the_station_keeps_its_own_records() {
    let Some(admin) = support::admin_url() else {
        return;
    };
    // Nothing listening.
    let nowhere = "postgres://lapsim:lapsim-test@127.0.0.1:1/none";
    let e = Records::open_url(nowhere).err().unwrap().to_string();
    assert!(
        e.contains("127.0.0.1:1") && e.contains("cannot reach the records server"),
        "{e}"
    );
    assert!(!support::shows_password(&e), "a password in a message: {e}");
    // Wrong password.
    let url = support::fresh_database(&admin, "lab_wrong_servers");
    let wrong = url.replace(":lapsim-test@", ":not-the-password@");
    let e = Records::open_url(&wrong).err().unwrap().to_string();
    assert!(e.contains("password authentication failed"), "{e}");
    assert!(
        !e.contains("not-the-password"),
        "a password in a message: {e}"
    );
    // A server a newer station migrated.
    drop(Records::open_url(&url).unwrap());
    let psql = Command::new("psql")
        .args([
            url.as_str(),
            "-q",
            "-c",
            "UPDATE lapsim_schema SET version = 99",
        ])
        .status()
        .unwrap();
    assert!(psql.success());
    match Records::open_url(&url) {
        Err(RecordsError::TooNew {
            place,
            found: 99,
            known,
        }) => {
            assert!(place.contains("lab_wrong_servers") && !support::shows_password(&place));
            assert_eq!(known, records::db::SCHEMA_VERSION);
        }
        other => panic!("a newer schema was not refused: {:?}", other.err()),
    }
    // The station goes on: its trials commit locally, the sync says why they wait.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("records.sqlite");
    let mut db = Records::open(&path).unwrap();
    let s = db
        .begin_session(
            "offline trainee",
            "2026-12-17T10:00:00Z",
            Phase::Practice,
            "T0",
            None,
        )
        .unwrap();
    let sync = Syncer::start(path.clone(), wrong.clone(), "offline".into(), || {}).unwrap();
    for n in 0..3 {
        assert!(db.add_trial(s, &trial(n)).unwrap());
        sync.wake();
    }
    std::thread::sleep(Duration::from_millis(1500));
    let status = sync.status();
    assert!(!status.connected);
    assert!(
        status
            .problem
            .as_deref()
            .unwrap_or("")
            .contains("password authentication failed")
    );
    assert_eq!(status.backlog, 3);
    assert!(
        status.line().contains("3 trials kept on this station"),
        "{}",
        status.line()
    );
    assert_eq!(db.trial_count().unwrap(), 3);
}

#[test]
fn the_same_schema_on_both_backends() {
    let Some(admin) = support::admin_url() else {
        return;
    };
    let url = support::fresh_database(&admin, "lab_same_schema");
    let dir = tempfile::tempdir().unwrap();
    for mut db in [
        Records::open(&dir.path().join("r.sqlite")).unwrap(),
        Records::open_url(&url).unwrap(),
    ] {
        assert_eq!(db.schema_version().unwrap(), records::db::SCHEMA_VERSION);
        let s = db
            .begin_session(
                "both",
                "2026-12-17T11:00:00Z",
                Phase::PreTest,
                "T1",
                Some("b.jsonl"),
            )
            .unwrap();
        let mut t = trial(0);
        t.d_w = None;
        t.time_s = 0.1 + 0.2; // a double that prints with all its digits
        assert!(db.add_trial(s, &t).unwrap());
        assert!(
            !db.add_trial(s, &t).unwrap(),
            "{}: stored twice",
            db.place()
        );
        db.enter_score("both", Phase::PostTest, 71.5, "now")
            .unwrap();
        db.set_group("both", Some("station"), "now").unwrap();
        let h = db.history("both").unwrap();
        assert_eq!(h[0].1, vec![t.clone()], "{}", db.place());
        assert_eq!(h[0].0.phase, Phase::PreTest);
        assert_eq!(
            db.manual_score("both", Phase::PostTest).unwrap(),
            Some(71.5)
        );
        assert_eq!(db.group_of("both").unwrap().as_deref(), Some("station"));
        // Opening again migrates nothing and keeps everything.
        drop(db);
    }
    assert_eq!(Records::open_url(&url).unwrap().trial_count().unwrap(), 1);
}
