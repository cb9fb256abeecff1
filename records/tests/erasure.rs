//! Erasing a trainee (`records::erasure`) on the tests' real PostgreSQL server, set up as a lab
//! (`init_server`, station logins): the trainee's rows leave the server; a station that was
//! offline meanwhile drops its copy and the session files at its next sync and pushes none of
//! it back; the server itself refuses an old session sent anyway; the other trainees stay; a
//! trainee who comes back afterwards starts a new record.

mod support;

use records::db::{Phase, Records, TrialRow};
use records::erasure::{erase, trainee_key};
use records::roles::{Login, add_login, drop_login, init_server};
use records::sync::{push_backlog, sync_round};

const PASSWORD: &str = "an erasure test password";

fn as_login(admin: &str, login: &str) -> String {
    records::pg::with_login(admin, login, PASSWORD)
}

fn trial(ordinal: i64) -> TrialRow {
    TrialRow {
        ordinal,
        target: Some("T2".into()),
        outcome: "reached".into(),
        time_s: 5.0,
        d_w: Some(0.1),
        score: 40.0,
        path_length_m: 0.2,
        contacts: 1,
        detail: "{}".into(),
    }
}

/// A session of `trials` trials for `trainee` in the station's file, with its session file.
fn practise(
    db: &mut Records,
    dir: &std::path::Path,
    trainee: &str,
    started: &str,
    trials: i64,
) -> std::path::PathBuf {
    let file = dir.join(format!(
        "{}-{}.jsonl",
        trainee.replace(' ', "_"),
        started.replace(':', "")
    ));
    std::fs::write(
        &file,
        "{\"header\": \"the rig's motions of this session\"}\n",
    )
    .unwrap();
    let s = db
        .begin_session(
            trainee,
            started,
            Phase::Practice,
            "T2",
            Some(file.to_str().unwrap()),
        )
        .unwrap();
    for n in 0..trials {
        db.add_trial(s, &trial(n)).unwrap();
    }
    file
}

#[test]
fn an_erased_trainee_leaves_the_server_and_every_station_and_does_not_come_back() {
    let Some(admin) = support::admin_url() else {
        return;
    };
    let url = support::fresh_database(&admin, "lab_erasure");
    drop(Records::open_url(&url).unwrap());
    init_server(&url).unwrap();
    let (a, b) = ("lapsim_test_erasure_a", "lapsim_test_erasure_b");
    for login in [a, b] {
        add_login(&url, Login::Station, login, PASSWORD).unwrap();
    }
    let tmp = tempfile::tempdir().unwrap();
    let (dir_a, dir_b) = (tmp.path().join("a"), tmp.path().join("b"));
    std::fs::create_dir_all(&dir_a).unwrap();
    std::fs::create_dir_all(&dir_b).unwrap();
    let mut local_a = Records::open(&dir_a.join("records.sqlite")).unwrap();
    let mut local_b = Records::open(&dir_b.join("records.sqlite")).unwrap();

    // Station A pushes two trainees' sessions; station B practises the erased-to-be trainee
    // too, then goes offline before it has sent anything.
    let gone_a = practise(
        &mut local_a,
        &dir_a,
        "asks to be erased",
        "2026-12-01T09:00:00Z",
        3,
    );
    let kept_a = practise(&mut local_a, &dir_a, "stays", "2026-12-01T10:00:00Z", 2);
    let server_a = Records::open_url(&as_login(&url, a)).unwrap();
    assert_eq!(sync_round(&local_a, &server_a, a, |_| {}).unwrap(), 5);
    let gone_b = practise(
        &mut local_b,
        &dir_b,
        "asks to be erased",
        "2026-12-02T09:00:00Z",
        4,
    );
    let admin_view = Records::open_url(&url).unwrap();
    assert_eq!(admin_view.history("asks to be erased").unwrap().len(), 1);

    // Only the admin may erase.
    assert!(erase(&as_login(&url, a), "asks to be erased").is_err());
    let erased = erase(&url, "asks to be erased").unwrap();
    assert_eq!((erased.sessions, erased.trials), (1, 3));
    assert!(admin_view.history("asks to be erased").unwrap().is_empty());
    let names: Vec<String> = admin_view
        .trainees()
        .unwrap()
        .into_iter()
        .map(|(n, _)| n)
        .collect();
    assert_eq!(names, vec!["stays".to_string()]);
    assert_eq!(admin_view.trial_count().unwrap(), 2);
    // The name is nowhere on the server: only its hash.
    let out = std::process::Command::new("psql")
        .args([
            url.as_str(),
            "-tA",
            "-c",
            "SELECT trainee_key FROM erasures",
        ])
        .output()
        .unwrap();
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).trim(),
        trainee_key("asks to be erased")
    );

    // The server refuses the old session even from a station that does not ask first.
    let server_b = Records::open_url(&as_login(&url, b)).unwrap();
    let e = push_backlog(&local_b, &server_b, b, |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("erased"), "{e}");
    assert!(admin_view.history("asks to be erased").unwrap().is_empty());

    // Station B's next sync: its copy and its session file go, nothing goes up.
    assert_eq!(sync_round(&local_b, &server_b, b, |_| {}).unwrap(), 0);
    assert!(local_b.history("asks to be erased").unwrap().is_empty());
    assert_eq!(local_b.trial_count().unwrap(), 0);
    assert!(!gone_b.exists(), "the session file is the trainee's too");
    assert!(
        local_b
            .is_erased("asks to be erased", "2026-12-02T09:00:00Z")
            .unwrap()
    );
    // Station A drops its own copy as well, and keeps the other trainee's.
    assert_eq!(sync_round(&local_a, &server_a, a, |_| {}).unwrap(), 0);
    assert!(local_a.history("asks to be erased").unwrap().is_empty());
    assert!(!gone_a.exists());
    assert!(kept_a.exists());
    assert_eq!(local_a.history("stays").unwrap().len(), 1);
    assert!(admin_view.history("asks to be erased").unwrap().is_empty());
    // No byte of the name stays in the station's file (secure_delete, the log checkpointed).
    drop(local_b);
    let needle = b"asks to be erased";
    for file in ["records.sqlite", "records.sqlite-wal"] {
        let bytes = std::fs::read(dir_b.join(file)).unwrap_or_default();
        assert!(
            !bytes.windows(needle.len()).any(|w| w == needle),
            "the erased name is still in the station's {file}"
        );
    }

    // A trainee who comes back afterwards (here: a year on) starts a new record, which is
    // sent as any other.
    let next_day = format!(
        "{}{}",
        erased.at[..4].parse::<i32>().unwrap() + 1,
        &erased.at[4..]
    );
    practise(&mut local_a, &dir_a, "asks to be erased", &next_day, 1);
    assert_eq!(sync_round(&local_a, &server_a, a, |_| {}).unwrap(), 1);
    assert_eq!(admin_view.history("asks to be erased").unwrap().len(), 1);
    drop((server_a, server_b, admin_view));
    for login in [a, b] {
        drop_login(&url, login).unwrap();
    }
}
