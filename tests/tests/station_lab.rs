//! The station in a lab: its real plugins, headless, with a records server set. A scripted
//! trainee's trials reach the server under the station's name and the review page reads them
//! back from there; with a server that refuses it, the trials stay on the station and the
//! status says so. Needs the tests' PostgreSQL server (`packaging/test-postgres.sh`, started by
//! `.ci/run`).

mod common;
// The records crate's own helpers for the tests' server.
#[path = "../../records/tests/support/mod.rs"]
mod support;

use std::time::Duration;

use bevy::prelude::*;
use station::config::{RigChoice, StationConfig};
use station::lookups::{HistorySource, RecordsDatabase};
use station::records::RecordsLink;
use station::session::{PracticeRun, StartPractice};

use common::{headless_station, run_until, scripted_hand};

fn practise(app: &mut App) -> usize {
    app.add_systems(Update, scripted_hand);
    run_until(app, Duration::from_secs(10), |app| {
        app.world()
            .resource::<station::rig_link::RigStatus>()
            .connected
    });
    app.world_mut().write_message(StartPractice);
    run_until(app, Duration::from_secs(60), |app| {
        app.world()
            .get_resource::<PracticeRun>()
            .is_some_and(|r| r.ended)
    });
    let n = app.world().resource::<PracticeRun>().practice.results.len();
    // Generous: this file's tests run stations side by side on a saturated machine, and the
    // records thread runs at a lower priority (the commit's own latency is measured by
    // `station records bench`, not here).
    run_until(app, Duration::from_secs(30), |app| {
        *app.world()
            .resource::<RecordsLink>()
            .committed
            .lock()
            .unwrap()
            >= n
    });
    n
}

fn sync_status(app: &App) -> records::sync::SyncStatus {
    // Before the first update the records have not started.
    app.world()
        .get_resource::<RecordsLink>()
        .map(|l| {
            l.sync_status
                .as_ref()
                .expect("a server is set")
                .lock()
                .unwrap()
                .clone()
        })
        .unwrap_or_default()
}

#[test]
fn a_stations_trials_reach_the_lab_server_and_the_review_reads_them_there() {
    let Some(admin) = support::admin_url() else {
        return;
    };
    let url = support::fresh_database(&admin, "station_lab_review");
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T1", "T9"], RigChoice::Simulated);
    {
        let mut settings = app.world_mut().resource_mut::<StationConfig>();
        settings.records_server = Some(url.clone());
        settings.station_id = Some("room-2-station-a".into());
    }
    let n = practise(&mut app);
    assert_eq!(n, 2);
    run_until(&mut app, Duration::from_secs(20), |app| {
        let s = sync_status(app);
        s.connected && s.backlog == 0 && s.pushed as usize >= n
    });
    assert!(sync_status(&app).line().contains("up to date"));
    let server = records::db::Records::open_url(&url).unwrap();
    let h = server.history("scripted trainee").unwrap();
    assert_eq!(h.len(), 1);
    assert_eq!(h[0].0.station.as_deref(), Some("room-2-station-a"));
    assert_eq!(h[0].1.len(), 2);
    assert_eq!(
        server.group_of("scripted trainee").unwrap().as_deref(),
        Some("station")
    );
    // The review page's source reads the server: the session says which station it was.
    let dirs = app.world().resource::<station::config::Dirs>().clone();
    let review = RecordsDatabase::new(dirs, Some(url.clone()));
    let history = review.history("scripted trainee").unwrap();
    assert_eq!(history.len(), 2);
    assert!(
        history[0].0.ends_with(" · room-2-station-a"),
        "{:?}",
        history[0].0
    );
    // The instructor's report across stations, from the server.
    let out = tmp.path().join("report");
    use station::cli::{StationCommand, StudyCommand};
    let code = station::cli::run_command(
        StationCommand::Study(StudyCommand::Report {
            out: out.clone(),
            c7: 300.0,
            c8: 100.0,
            json: false,
        }),
        Some(&url),
        review.dirs(),
    );
    assert_eq!(code, 0);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("study.json")).unwrap()).unwrap();
    let trainees = json["trainees"].as_array().unwrap();
    assert!(
        trainees.iter().any(|t| t["trainee"] == "scripted trainee"),
        "{json}"
    );
    assert!(out.join("index.html").exists());
}

#[test]
fn a_server_that_refuses_the_station_costs_a_status_line_not_a_trial() {
    let Some(admin) = support::admin_url() else {
        return;
    };
    let url = support::fresh_database(&admin, "station_lab_refused");
    let wrong = url.replace(":lapsim-test@", ":wrong-password@");
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T1"], RigChoice::Simulated);
    app.world_mut()
        .resource_mut::<StationConfig>()
        .records_server = Some(wrong.clone());
    let n = practise(&mut app);
    assert_eq!(n, 1);
    run_until(&mut app, Duration::from_secs(10), |app| {
        let s = sync_status(app);
        s.problem.is_some() && s.backlog == 1
    });
    let line = sync_status(&app).line();
    assert!(
        line.contains("unreachable") && line.contains("1 trials kept on this station"),
        "{line}"
    );
    assert!(line.contains("password authentication failed"), "{line}");
    assert!(
        !line.contains("wrong-password"),
        "a password on the screen: {line}"
    );
    // The trial is in the station's own file.
    let dirs = app.world().resource::<station::config::Dirs>().clone();
    assert_eq!(
        station::lookups::history(&dirs, "scripted trainee")
            .unwrap()
            .len(),
        1
    );
    // Put right, the next start sends it.
    drop(app);
    let mut app = headless_station(tmp.path(), &["T1"], RigChoice::Simulated);
    app.world_mut()
        .resource_mut::<StationConfig>()
        .records_server = Some(url.clone());
    run_until(&mut app, Duration::from_secs(20), |app| {
        let s = sync_status(app);
        s.connected && s.backlog == 0
    });
    let server = records::db::Records::open_url(&url).unwrap();
    assert_eq!(server.trial_count().unwrap(), 1);
}

#[test]
fn a_station_under_its_own_login_sends_its_trials_over_verified_tls_and_no_others() {
    let Some(admin) = support::admin_url() else {
        return;
    };
    let url = support::fresh_database(&admin, "station_lab_locked");
    drop(records::db::Records::open_url(&url).unwrap());
    records::roles::init_server(&url).unwrap();
    let login = "lapsim_test_room_3";
    let password = "room three's password";
    records::roles::add_login(&url, records::roles::Login::Station, login, password).unwrap();
    let station_url = records::pg::with_login(&url, login, password);

    // Named as its login: its trials go up, and the status says the server was verified.
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T1"], RigChoice::Simulated);
    {
        let mut settings = app.world_mut().resource_mut::<StationConfig>();
        settings.records_server = Some(station_url.clone());
        settings.station_id = Some(login.into());
    }
    let n = practise(&mut app);
    run_until(&mut app, Duration::from_secs(20), |app| {
        let s = sync_status(app);
        s.connected && s.backlog == 0 && s.pushed as usize >= n
    });
    let line = sync_status(&app).line();
    assert!(line.contains("certificate and name verified"), "{line}");
    assert!(!line.contains("three"), "a password on the screen: {line}");
    let server = records::db::Records::open_url(&url).unwrap();
    let h = server.history("scripted trainee").unwrap();
    assert_eq!(h.len(), 1);
    assert_eq!(h[0].0.station.as_deref(), Some(login));
    drop(app);
    // No file the station wrote holds the password (its settings file aside, which is
    // written owner-only): not the records file, not its session files.
    let mut files = vec![tmp.path().to_path_buf()];
    while let Some(p) = files.pop() {
        if p.is_dir() {
            files.extend(std::fs::read_dir(&p).unwrap().flatten().map(|e| e.path()));
        } else if p.file_name().is_some_and(|n| n != "station.json") {
            let bytes = match std::fs::read(&p) {
                Ok(bytes) => bytes,
                // Gone between the listing and the read (a journal the records worker
                // removed as it wound down): no file left holds anything.
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
                Err(e) => panic!("{}: {e}", p.display()),
            };
            for secret in ["room three's password", "room%20three%27s%20password"] {
                assert!(
                    !bytes.windows(secret.len()).any(|w| w == secret.as_bytes()),
                    "{} holds the password",
                    p.display()
                );
            }
        }
    }

    // The same login calling itself another station: the server refuses, the trial stays.
    let other = tempfile::tempdir().unwrap();
    let mut app = headless_station(other.path(), &["T1"], RigChoice::Simulated);
    {
        let mut settings = app.world_mut().resource_mut::<StationConfig>();
        settings.records_server = Some(station_url);
        settings.station_id = Some("room-4".into());
    }
    let n = practise(&mut app);
    assert_eq!(n, 1);
    run_until(&mut app, Duration::from_secs(20), |app| {
        let s = sync_status(app);
        s.problem.is_some() && s.backlog == 1
    });
    let line = sync_status(&app).line();
    assert!(line.contains("row-level security"), "{line}");
    assert_eq!(server.history("scripted trainee").unwrap().len(), 1);
    drop(app);
    records::roles::drop_login(&url, login).unwrap();
}

#[test]
fn the_lab_view_lists_the_trainees_of_two_stations_from_the_server() {
    let Some(admin) = support::admin_url() else {
        return;
    };
    let url = support::fresh_database(&admin, "station_lab_view");
    let tmp = tempfile::tempdir().unwrap();
    // Two stations, a trainee each, both pushing to the lab's server; the first is closed
    // once its trials are there (the lab view reads the server, not the station).
    let mut apps = Vec::new();
    for (station, trainee) in [("room-1", "ana (room 1)"), ("room-2", "ben (room 2)")] {
        let dir = tmp.path().join(station);
        let mut app = headless_station(&dir, &["T1", "T9"], RigChoice::Simulated);
        {
            let mut settings = app.world_mut().resource_mut::<StationConfig>();
            settings.records_server = Some(url.clone());
            settings.station_id = Some(station.into());
            settings.trainee = trainee.into();
        }
        let n = practise(&mut app);
        run_until(&mut app, Duration::from_secs(20), |app| {
            let s = sync_status(app);
            s.connected && s.backlog == 0 && s.pushed as usize >= n
        });
        apps.clear();
        apps.push(app);
    }
    // Station 2's lab page: both trainees, from the server, each with their station.
    let app = &mut apps[0];
    let rules = app.world().resource::<StationConfig>().rules.clone();
    app.world_mut()
        .write_message(station::lookups::Lookup::Lab {
            rules,
            cusum: records::cusum::CusumSettings::default(),
        });
    run_until(app, Duration::from_secs(60), |app| {
        app.world()
            .resource::<station::lookups::Answers>()
            .lab
            .is_some()
    });
    let answers = app.world().resource::<station::lookups::Answers>();
    let lab = answers.lab.as_ref().unwrap().as_ref().unwrap();
    assert!(lab.place.contains("station_lab_view"), "{}", lab.place);
    let names: Vec<&str> = lab.rows.iter().map(|r| r.trainee.as_str()).collect();
    assert_eq!(names, ["ana (room 1)", "ben (room 2)"]);
    for (row, station) in lab.rows.iter().zip(["room-1", "room-2"]) {
        assert_eq!((row.trials, row.sessions), (2, 1), "{row:?}");
        assert!(
            row.last_session
                .as_deref()
                .is_some_and(|s| s.ends_with(station)),
            "{row:?}"
        );
        // Each tried T1 and T9 once: a curve of one attempt each, no gate passed on one.
        assert_eq!(row.tasks.len(), 2);
        assert!(
            row.tasks
                .iter()
                .all(|t| t.curve.values.len() == 1 && !t.passed)
        );
    }
    // The review's report of the other station's trainee, written from the server.
    let out = tmp.path().join("report of ana");
    let rules = app.world().resource::<StationConfig>().rules.clone();
    app.world_mut()
        .write_message(station::lookups::Lookup::Report {
            trainee: "ana (room 1)".into(),
            rules,
            cusum: records::cusum::CusumSettings::default(),
            out: out.clone(),
        });
    run_until(app, Duration::from_secs(60), |app| {
        app.world()
            .resource::<station::lookups::Answers>()
            .report
            .is_some()
    });
    let answers = app.world().resource::<station::lookups::Answers>();
    let page = answers.report.clone().unwrap().unwrap();
    let html = std::fs::read_to_string(&page).unwrap();
    assert!(html.contains("ana (room 1): training report"), "{html}");
    assert!(html.contains("2 trials in 1 sessions"), "{html}");
    assert!(
        html.contains("· room-1"),
        "the last session's station: {html}"
    );
    assert!(out.join("curves.png").exists() && out.join("cusum.png").exists());
}
