//! What the panels show is computed off the frame: a records database that takes 200 ms a
//! query (a test double around the real one) delays the review's answer, never the station's
//! updates; the workbench reads and compares a measurement on its worker.

mod common;

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::ThreadId;
use std::time::{Duration, Instant};

use bevy::prelude::*;
use station::config::{Dirs, RigChoice};
use station::lookups::{Answers, History, HistoryFrom, HistorySource, Lookup, RecordsDatabase};
use station::rig_link::RigStatus;

use common::{headless_station, settle_workbench, true_rig_excitation};

/// The real records database behind a 200 ms wait per query, as a loaded server would be.
struct SlowDatabase {
    inner: RecordsDatabase,
    in_query: AtomicBool,
    queries: AtomicUsize,
    thread: Mutex<Option<ThreadId>>,
}

impl HistorySource for SlowDatabase {
    fn history(&self, trainee: &str) -> Result<History, String> {
        self.in_query.store(true, Ordering::SeqCst);
        *self.thread.lock().unwrap() = Some(std::thread::current().id());
        std::thread::sleep(Duration::from_millis(200));
        let answer = self.inner.history(trainee);
        self.queries.fetch_add(1, Ordering::SeqCst);
        self.in_query.store(false, Ordering::SeqCst);
        answer
    }
}

#[test]
fn a_slow_records_database_does_not_slow_the_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T1"], RigChoice::Simulated);
    let dirs = app.world().resource::<Dirs>().clone();
    let slow = Arc::new(SlowDatabase {
        inner: RecordsDatabase::new(dirs, None),
        in_query: AtomicBool::new(false),
        queries: AtomicUsize::new(0),
        thread: Mutex::new(None),
    });
    app.insert_resource(HistoryFrom(slow.clone()));
    app.update();

    // Three reviews asked at once: 600 ms of database time.
    for _ in 0..3 {
        app.world_mut().write_message(Lookup::History {
            trainee: "scripted trainee".into(),
        });
    }
    let started = Instant::now();
    let (mut frames, mut frames_during_a_query) = (0usize, 0usize);
    let device_time = |app: &App| {
        app.world()
            .resource::<RigStatus>()
            .state
            .as_ref()
            .map_or(0, |s| s.time_ms)
    };
    let telemetry_before = device_time(&app);
    loop {
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "no answer in 20 s"
        );
        app.update();
        frames += 1;
        if slow.in_query.load(Ordering::SeqCst) {
            frames_during_a_query += 1;
        }
        let answers = app.world().resource::<Answers>();
        if answers.pending == 0 && slow.queries.load(Ordering::SeqCst) == 3 {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let answers = app.world().resource::<Answers>();
    let history = answers
        .history_of("scripted trainee")
        .expect("the review got its answer");
    assert_eq!(
        history.as_ref().map(Vec::len),
        Ok(0),
        "a new trainee has no trials"
    );
    // Done on the worker, not in a system on this thread...
    assert_ne!(
        slow.thread.lock().unwrap().expect("queried"),
        std::thread::current().id()
    );
    // ...so the station kept updating while the database was busy: a query inside an update
    // would have ended before the update returned, and no frame would see one in progress.
    assert!(
        frames_during_a_query >= 10,
        "{frames_during_a_query} of {frames} frames ran while a query was in progress"
    );
    // And the rig's telemetry kept arriving meanwhile.
    assert!(device_time(&app) > telemetry_before);
}

#[test]
fn the_workbench_reads_and_compares_a_measurement_off_the_frame() {
    use station::workbench::{Workbench, WorkbenchAction};
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T0"], RigChoice::Simulated);
    app.update();

    // A file that is not a measurement: the error names it, and the station goes on.
    let bad = tmp.path().join("not-a-measurement.csv");
    std::fs::write(&bad, "t,u_pitch\n0,zero\n").unwrap();
    app.world_mut()
        .write_message(WorkbenchAction::Load(bad.clone()));
    let started = Instant::now();
    app.update();
    while app.world().resource::<Workbench>().busy.is_some() {
        assert!(started.elapsed() < Duration::from_secs(20));
        app.update();
        std::thread::sleep(Duration::from_millis(5));
    }
    let message = app.world().resource::<Workbench>().message.clone().unwrap();
    assert!(message.contains("not-a-measurement.csv"), "{message}");

    // 20 s of the standard excitation on the simulated rig's true dynamics.
    let m = true_rig_excitation(20.0);
    let good = tmp.path().join("excitation.csv");
    std::fs::write(&good, m.to_csv()).unwrap();
    app.world_mut().write_message(WorkbenchAction::Load(good));
    let started = Instant::now();
    let mut frames_while_busy = 0;
    loop {
        assert!(started.elapsed() < Duration::from_secs(60));
        app.update();
        let bench = app.world().resource::<Workbench>();
        if bench.busy.is_some() {
            frames_while_busy += 1;
        } else if !bench.recordings.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let bench = app.world().resource::<Workbench>();
    assert_eq!(bench.recordings[0].measurement.len(), m.len());
    // The nominal model lacks the rig's hidden effects: a visible error, one revision.
    assert_eq!(bench.history.len(), 1);
    assert!(
        bench.history[0]
            .comparison
            .tip_rmse_mm
            .expect("every joint")
            > 0.0
    );
    assert!(frames_while_busy >= 1, "the comparison ran inside a frame");
}

/// A term of the engineer's own, typed into the workbench, is fitted on the worker and becomes
/// a revision; a term with a syntax error is a message, not a revision.
#[test]
fn the_workbench_fits_a_custom_term_typed_by_the_engineer() {
    use station::workbench::{Revision, Workbench, WorkbenchAction};
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T0"], RigChoice::Simulated);
    let path = tmp.path().join("excitation.csv");
    std::fs::write(&path, true_rig_excitation(20.0).to_csv()).unwrap();
    app.world_mut().write_message(WorkbenchAction::Load(path));
    settle_workbench(&mut app, Duration::from_secs(120));
    app.world_mut().write_message(WorkbenchAction::AddTerm {
        spec: "yaw:dry=-c*tanh(w/0.01".into(),
        starts: String::new(),
    });
    settle_workbench(&mut app, Duration::from_secs(120));
    let bench = app.world().resource::<Workbench>();
    assert_eq!(bench.history.len(), 1);
    assert!(
        bench
            .message
            .as_deref()
            .unwrap_or("")
            .contains("cannot read"),
        "{:?}",
        bench.message
    );
    // The simulated rig's yaw has dry friction of 0.35: a term written as Coulomb finds it.
    app.world_mut().write_message(WorkbenchAction::AddTerm {
        spec: "yaw:dry=-c*tanh(w/0.01)".into(),
        starts: "c=0.1".into(),
    });
    settle_workbench(&mut app, Duration::from_secs(120));
    let bench = app.world().resource::<Workbench>();
    assert_eq!(bench.history.len(), 2, "{:?}", bench.message);
    assert!(
        bench.history[1].label.contains("dry"),
        "{}",
        bench.history[1].label
    );
    let yaw = |r: &Revision| r.comparison.rmse[twin::joints::Joint::Yaw.index()];
    assert!(yaw(&bench.history[1]) < 0.5 * yaw(&bench.history[0]));
    let c = bench
        .model
        .joint(twin::joints::Joint::Yaw)
        .custom_term("dry")
        .and_then(|t| t.parameter("c"))
        .map(|p| p.value)
        .expect("the term is in the model");
    assert!((c - 0.35).abs() < 0.05, "c = {c}");
}

/// An effect the re-examination offers to replace is taken out from the workbench and its
/// simpler form fitted in its place; taking out one the model lacks is a message.
#[test]
fn the_workbench_replaces_an_effect_by_its_simpler_form() {
    use station::workbench::{Revision, Workbench, WorkbenchAction};
    use twin::actuator::EffectKind;
    use twin::joints::Joint;
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T0"], RigChoice::Simulated);
    let path = tmp.path().join("excitation.csv");
    std::fs::write(&path, true_rig_excitation(20.0).to_csv()).unwrap();
    app.world_mut().write_message(WorkbenchAction::Load(path));
    settle_workbench(&mut app, Duration::from_secs(120));
    app.world_mut().write_message(WorkbenchAction::Remove {
        effect: EffectKind::Stribeck,
        joint: Joint::Yaw,
        replacement: None,
    });
    settle_workbench(&mut app, Duration::from_secs(120));
    let bench = app.world().resource::<Workbench>();
    assert_eq!(bench.history.len(), 1);
    assert!(
        bench
            .message
            .as_deref()
            .unwrap_or("")
            .contains("no stribeck on yaw"),
        "{:?}",
        bench.message
    );
    app.world_mut()
        .write_message(WorkbenchAction::Add(EffectKind::Stribeck, Joint::Yaw));
    settle_workbench(&mut app, Duration::from_secs(120));
    app.world_mut().write_message(WorkbenchAction::Remove {
        effect: EffectKind::Stribeck,
        joint: Joint::Yaw,
        replacement: Some(EffectKind::Coulomb),
    });
    settle_workbench(&mut app, Duration::from_secs(120));
    let bench = app.world().resource::<Workbench>();
    assert_eq!(bench.history.len(), 3, "{:?}", bench.message);
    assert!(
        bench.history[2].label.contains("stribeck -> coulomb"),
        "{}",
        bench.history[2].label
    );
    let yaw_model = bench.model.joint(Joint::Yaw);
    assert!(yaw_model.effect(EffectKind::Stribeck).is_none());
    assert!(yaw_model.effect(EffectKind::Coulomb).is_some());
    // The simulated rig's yaw has dry friction: Coulomb does what Stribeck did.
    let yaw = |r: &Revision| r.comparison.rmse[Joint::Yaw.index()];
    assert!(
        yaw(&bench.history[2]) <= 1.1 * yaw(&bench.history[1]),
        "{} against {}",
        yaw(&bench.history[2]),
        yaw(&bench.history[1])
    );
}

/// Review with several sessions: the trainee's trials from the records database, every
/// session, in order, as the review page's learning curves draw them.
#[test]
fn the_review_reads_every_session_of_a_trainee() {
    use station::practice::{Outcome, TrialResult};
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T0"], RigChoice::Simulated);
    let dirs = app.world().resource::<Dirs>().clone();
    let trial = |i: usize, time_s: f64| TrialResult {
        index: i,
        target: Some(format!("T{i}")),
        outcome: if time_s < 30.0 {
            Outcome::Reached
        } else {
            Outcome::TimedOut
        },
        time_s,
        d_w: Some(1.0 / time_s),
        score: -time_s,
        path_length_m: 0.1,
        contacts: 0,
        note: None,
        debrief: None,
    };
    // Three sessions, five trials each, faster each time.
    let sessions: Vec<(String, Vec<TrialResult>)> = (0..3)
        .map(|k| {
            (
                format!("2026-02-0{}T10:00:00Z", k + 1),
                (0..5)
                    .map(|i| trial(i, 30.0 / (k + 1) as f64 - i as f64 * 0.1))
                    .collect(),
            )
        })
        .collect();
    {
        let mut db = records::db::Records::open(&station::records::database_path(&dirs)).unwrap();
        let added =
            station::records::store_synthetic_sessions(&mut db, "scripted trainee", &sessions)
                .unwrap();
        assert_eq!(added, 15);
        // Written twice, stored once.
        let again =
            station::records::store_synthetic_sessions(&mut db, "scripted trainee", &sessions)
                .unwrap();
        assert_eq!(again, 0);
    }
    app.update();
    app.world_mut().write_message(Lookup::History {
        trainee: "scripted trainee".into(),
    });
    let started = Instant::now();
    let history = loop {
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "no answer in 20 s"
        );
        app.update();
        if let Some(Ok(h)) = app
            .world()
            .resource::<Answers>()
            .history_of("scripted trainee")
        {
            break h.clone();
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    assert_eq!(history.len(), 15);
    let distinct: std::collections::BTreeSet<&String> = history.iter().map(|(s, _)| s).collect();
    assert_eq!(distinct.len(), 3);
    // In the order they happened: the first session's trials first, the times falling.
    let firsts: Vec<f64> = history.iter().step_by(5).map(|(_, r)| r.time_s).collect();
    assert!(firsts.windows(2).all(|w| w[1] < w[0]), "{firsts:?}");
    assert_eq!(history[0].1.outcome, Outcome::TimedOut);
}

/// A recording from elsewhere in which the drive gave way (the heaviest BAM pendulum at kp 16:
/// the arm falls 0.5 rad from a goal that holds): the workbench's diagnosis, which its panel
/// shows, says where, from the one file the station has.
#[test]
fn the_workbench_says_where_a_recorded_drive_gave_way() {
    use station::workbench::{Workbench, WorkbenchAction};
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T0"], RigChoice::Simulated);
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../assets/data/bam-sts3032/csv/m0.457_l0.1_kp16_up_and_down.csv");
    app.world_mut().write_message(WorkbenchAction::Load(path));
    settle_workbench(&mut app, Duration::from_secs(120));
    app.world_mut().write_message(WorkbenchAction::Diagnose);
    settle_workbench(&mut app, Duration::from_secs(300));
    let bench = app.world().resource::<Workbench>();
    let d = bench.diagnosis.as_ref().expect("a diagnosis");
    let roll = d
        .verdicts
        .iter()
        .find(|v| v.joint == twin::joints::Joint::Roll)
        .expect("the recording's one joint");
    let g = roll.gave_way.as_ref().expect("the fall");
    assert!((4.4..5.0).contains(&g.start), "{g:?}");
    assert!(g.describe(roll.joint).contains("the drive gave way"));
}
