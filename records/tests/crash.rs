//! A station killed with SIGKILL while writing trials loses no committed trial, and the
//! database always opens. The writer is this test binary itself, started again as a child
//! running the ignored test `child_writer`.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use records::db::{Phase, Records, TrialRow};

fn trial(ordinal: i64) -> TrialRow {
    TrialRow {
        ordinal,
        target: Some(format!("T{}", ordinal % 12)),
        outcome: "reached".into(),
        time_s: 3.0 + ordinal as f64 * 0.01,
        d_w: Some(0.5),
        score: 40.0,
        path_length_m: 0.12,
        contacts: 0,
        detail: format!(
            "{{\"index\":{ordinal},\"padding\":\"{}\"}}",
            "x".repeat(2000)
        ),
    }
}

/// Writes trials one transaction each, printing each ordinal once it is committed.
#[test]
#[ignore = "run by the crash test as its child"]
fn child_writer() {
    let Ok(path) = std::env::var("RECORDS_CRASH_DB") else {
        return;
    };
    let mut db = Records::open(std::path::Path::new(&path)).unwrap();
    let session = db
        .begin_session(
            "crash trainee",
            "2026-12-14T00:00:00Z",
            Phase::Practice,
            "T0",
            Some("crash.jsonl"),
        )
        .unwrap();
    let start = db.trials(session).unwrap().len() as i64;
    for ordinal in start.. {
        db.add_trial(session, &trial(ordinal)).unwrap();
        println!("committed {ordinal}");
    }
}

#[test]
fn sigkill_at_random_moments_loses_no_committed_trial() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("records.sqlite");
    let mut seed = 0x2545F4914F6CDD1Du64;
    let mut acknowledged = -1i64;
    for round in 0..25 {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args([
                "--ignored",
                "--exact",
                "child_writer",
                "--nocapture",
                "--test-threads",
                "1",
            ])
            .env("RECORDS_CRASH_DB", &path)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // Kill after a random 20–120 ms of writing.
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        let wait = Duration::from_millis(20 + seed % 100);
        let stdout = child.stdout.take().unwrap();
        let (writing, first_commit) = std::sync::mpsc::channel();
        let reader = std::thread::spawn(move || {
            let mut last = -1i64;
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if let Some(n) = line.strip_prefix("committed ") {
                    last = n.parse().unwrap();
                    let _ = writing.send(());
                }
            }
            last
        });
        // The random moment counts from the writer's first commit: on a busy machine the
        // child may take longer than the whole wait just to start.
        first_commit
            .recv_timeout(Duration::from_secs(60))
            .unwrap_or_else(|_| panic!("round {round}: the writer never committed"));
        let started = Instant::now();
        while started.elapsed() < wait {
            std::thread::sleep(Duration::from_millis(2));
        }
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        let last = reader.join().unwrap();
        acknowledged = acknowledged.max(last);
        let db = Records::open(&path).unwrap_or_else(|e| panic!("round {round}: {e}"));
        assert_eq!(db.integrity().unwrap(), "ok", "round {round}");
        let history = db.history("crash trainee").unwrap();
        let trials = &history[0].1;
        // Every acknowledged trial is there, whole, and in order.
        assert!(
            trials.len() as i64 > acknowledged,
            "round {round}: {} stored, {acknowledged} acknowledged",
            trials.len()
        );
        for (k, t) in trials.iter().enumerate() {
            assert_eq!(*t, trial(k as i64), "round {round}");
        }
    }
    assert!(
        acknowledged > 25,
        "the writer made progress ({acknowledged})"
    );
}
