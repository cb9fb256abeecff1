//! The station's real plugins, headless (`MinimalPlugins`, no window, no renderer): a scripted
//! trainee practises on the simulated rig; a demonstration goes to the rig; an emergency stop
//! halts the rig and keeps the session; a lost link is reported and the trial kept.

mod common;

use std::time::{Duration, Instant};

use bevy::prelude::*;
use station::config::{Dirs, RigChoice, StationConfig, TaskChoice};
use station::demonstration::{Demonstration, StartDemonstration, demonstration_trajectory};
use station::models::Models;
use station::practice::{Outcome, TrialResult};
use station::rig_link::{RigLink, RigStatus};
use station::session::{EmergencyStop, HandCommand, PracticeRun, StartPractice};
use twin::board::TargetId;
use twin::session::SessionRecording;

use common::{headless_station, run_until, scripted_hand, steer};

/// Trials the records thread has committed since the station started.
fn committed(app: &mut App) -> usize {
    app.world()
        .get_resource::<station::records::RecordsLink>()
        .map_or(0, |l| *l.committed.lock().unwrap())
}

fn connected(app: &mut App) -> bool {
    app.world().resource::<RigStatus>().connected
        && app.world().resource::<RigStatus>().state.is_some()
}

#[test]
fn a_scripted_trainee_practises_a_whole_session() {
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T1", "T9"], RigChoice::Simulated);
    app.add_systems(Update, scripted_hand);
    run_until(&mut app, Duration::from_secs(10), connected);
    assert!(
        app.world().resource::<Models>().scorer.is_some(),
        "the shipped bundle loads"
    );
    app.world_mut().write_message(StartPractice);
    let frame = run_until(&mut app, Duration::from_secs(60), |app| {
        app.world()
            .get_resource::<PracticeRun>()
            .is_some_and(|r| r.ended)
    });
    let run = app.world().resource::<PracticeRun>();
    let results = run.practice.results.clone();
    // Free order: the nearest first (T1 at 10 cm), then T9.
    let targets: Vec<&str> = results.iter().filter_map(|r| r.target.as_deref()).collect();
    assert_eq!(targets, ["T1", "T9"], "{results:?}");
    for r in &results {
        assert_eq!(r.outcome, Outcome::Reached, "{r:?}");
        let d = r.d_w.expect("scored by the discriminator");
        assert!((0.0..=1.0).contains(&d));
        assert!(
            (r.score - (100.0 * d - 2.0 * r.time_s)).abs() < 1e-9,
            "eq. (6)"
        );
        assert!(r.time_s > 0.5 && r.time_s < 20.0, "{r:?}");
        assert!(r.path_length_m > 0.09, "{r:?}");
    }
    assert_eq!(run.practice.failures(), 0);
    // Recorded as it happened: every sample, both trials and the end, readable and exportable.
    run.wait_for_disk();
    let rec = SessionRecording::load(&run.path).unwrap();
    assert_eq!(rec.header.trainee.as_deref(), Some("scripted trainee"));
    let ends: Vec<TrialResult> = rec
        .events
        .iter()
        .filter(|e| e.event == "trial_end")
        .map(|e| serde_json::from_str(&e.detail).unwrap())
        .collect();
    assert_eq!(ends, results);
    assert!(rec.events.iter().any(|e| e.event == "session_end"));
    let total: f64 = results.iter().map(|r| r.time_s).sum();
    let span = rec.samples.last().unwrap().t;
    assert!((span - total).abs() < 0.05, "{span} vs {total}");
    assert!(
        rec.samples.len() as f64 > span / 0.01 * 0.8,
        "samples: {}",
        rec.samples.len()
    );
    assert!(rec.to_measurement(&run.path).is_ok());
    // And in the records database, each trial committed as it ended (on its own thread).
    let started = run.started.clone();
    let n = results.len();
    run_until(&mut app, Duration::from_secs(10), |app| committed(app) >= n);
    let dirs = app.world().resource::<Dirs>().clone();
    let stored = station::lookups::history(&dirs, "scripted trainee").unwrap();
    assert_eq!(
        stored.iter().map(|(_, r)| r.clone()).collect::<Vec<_>>(),
        results
    );
    assert_eq!(stored[0].0, started);
    let db = records::db::Records::open(&station::records::database_path(&dirs)).unwrap();
    assert_eq!(
        db.group_of("scripted trainee").unwrap().as_deref(),
        Some("station")
    );
    let run = app.world().resource::<PracticeRun>();
    eprintln!(
        "headless ECS update: {:.0} µs mean; rig sample to live score: {:.0} µs mean, {:.0} µs max over {} samples",
        frame.as_secs_f64() * 1e6,
        run.latency.mean_us(),
        run.latency.max_us,
        run.latency.samples
    );
}

#[test]
fn a_demonstration_sends_the_bundles_trajectory_to_the_rig() {
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T3"], RigChoice::Simulated);
    run_until(&mut app, Duration::from_secs(10), connected);
    let target = TargetId::new(3).unwrap();
    app.world_mut().write_message(StartDemonstration(target));
    run_until(&mut app, Duration::from_secs(5), |app| {
        app.world().get_resource::<Demonstration>().is_some()
    });
    let expected = demonstration_trajectory(app.world().resource::<Models>(), target).unwrap();
    let demo = app.world().resource::<Demonstration>().clone();
    assert_eq!(demo.trajectory, expected, "the generator's own trajectory");
    assert!(
        demo.waiting_for_rig,
        "the ghost waits for the rig's approach"
    );
    // The rig approaches, plays, and ends where the demonstration ends; the ghost played too.
    run_until(&mut app, Duration::from_secs(30), |app| {
        let d = app.world().resource::<Demonstration>();
        !d.waiting_for_rig && !app.world().resource::<RigStatus>().replaying && d.t > 0.0
    });
    run_until(&mut app, Duration::from_secs(3), |app| {
        !app.world().resource::<Demonstration>().playing
    });
    let end = *expected.positions.last().unwrap();
    let q = app.world().resource::<RigStatus>().q;
    for j in 0..3 {
        assert!((q[j] - end[j]).abs() < 0.01, "joint {j}: {q:?} vs {end:?}");
    }
    let d = app.world().resource::<Demonstration>();
    assert!((d.t - expected.duration()).abs() < 1e-9);
}

#[test]
fn an_emergency_stop_halts_the_rig_and_keeps_the_session() {
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T10"], RigChoice::Simulated);
    app.add_systems(Update, scripted_hand);
    run_until(&mut app, Duration::from_secs(10), connected);
    app.world_mut().write_message(StartPractice);
    // Let the trainee get going, then stop.
    run_until(&mut app, Duration::from_secs(10), |app| {
        app.world()
            .resource::<RigStatus>()
            .state
            .is_some_and(|s| s.qd[0].abs() + s.qd[1].abs() > 0.1)
    });
    app.world_mut().write_message(EmergencyStop);
    let stopped_at = Instant::now();
    run_until(&mut app, Duration::from_secs(5), |_| {
        stopped_at.elapsed() > Duration::from_millis(300)
    });
    let q0 = app.world().resource::<RigStatus>().q;
    let later = Instant::now();
    run_until(&mut app, Duration::from_secs(5), |_| {
        later.elapsed() > Duration::from_millis(300)
    });
    let state = app.world().resource::<RigStatus>().state.unwrap();
    assert!(
        !state.faults().is_empty(),
        "the stop is latched as a fault: {state:?}"
    );
    // Halted: the joints no longer move (beyond the encoder's noise), though the hand still
    // pushes.
    for j in 0..4 {
        assert!(
            (state.q[j] - q0[j]).abs() < 1e-3,
            "joint {j} moved: {q0:?} → {:?}",
            state.q
        );
    }
    let run = app.world().resource::<PracticeRun>();
    assert!(run.paused.is_some());
    let last = run.practice.results.last().unwrap();
    assert_eq!(last.outcome, Outcome::Interrupted);
    assert_eq!(last.note.as_deref(), Some("emergency stop"));
    run.wait_for_disk();
    let rec = SessionRecording::load(&run.path).unwrap();
    assert!(
        rec.events
            .iter()
            .any(|e| e.event == "trial_end" && e.detail.contains("emergency stop"))
    );
}

#[test]
fn the_workbench_finds_a_hidden_effect_in_a_recording_and_the_error_falls() {
    use station::workbench::{Workbench, WorkbenchAction};
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T0"], RigChoice::Simulated);
    run_until(&mut app, Duration::from_secs(10), connected);
    // Record the standard excitation on the (simulated) rig, whose true dynamics hide effects
    // the nominal model lacks.
    app.world_mut()
        .write_message(WorkbenchAction::Record { seconds: 20.0 });
    run_until(&mut app, Duration::from_secs(60), |app| {
        !app.world().resource::<Workbench>().recordings.is_empty()
    });
    app.world_mut().write_message(WorkbenchAction::Diagnose);
    run_until(&mut app, Duration::from_secs(300), |app| {
        app.world().resource::<Workbench>().diagnosis.is_some()
    });
    let bench = app.world().resource::<Workbench>();
    let top = bench.diagnosis.as_ref().unwrap().candidates[0].clone();
    assert!(top.significant, "{}", top.evidence);
    let truth = twin::true_model::default_true_model();
    assert!(
        truth.joint(top.joint).effect(top.effect).is_some(),
        "{} on {} is not among the rig's hidden effects",
        top.effect,
        top.joint
    );
    app.world_mut()
        .write_message(WorkbenchAction::Add(top.effect, top.joint));
    run_until(&mut app, Duration::from_secs(300), |app| {
        app.world().resource::<Workbench>().history.len() == 2
    });
    let bench = app.world().resource::<Workbench>();
    let (before, after) = (
        bench.history[0]
            .comparison
            .tip_rmse_mm
            .expect("every joint recorded"),
        bench.history[1]
            .comparison
            .tip_rmse_mm
            .expect("every joint recorded"),
    );
    assert!(
        after < 0.8 * before,
        "tip error {before:.3} → {after:.3} mm"
    );
    // The panel has the added effect's parameters with their uncertainty to show.
    let (_, fitted) = bench.history[1]
        .parameters
        .iter()
        .find(|(j, _)| *j == top.joint)
        .expect("the fitted joint's parameters");
    let added = format!("{}.", top.effect.name());
    assert!(
        fitted
            .iter()
            .any(|p| p.name.starts_with(&added) && p.is_determined() && p.std_error > 0.0),
        "{fitted:?}"
    );
    let saved = tmp.path().join("rev1.toml");
    app.world_mut()
        .write_message(WorkbenchAction::Save(saved.clone()));
    app.update();
    let model = twin::model_file::load_model(&saved).unwrap();
    assert!(model.joint(top.joint).effect(top.effect).is_some());
    eprintln!(
        "workbench: {} on {} found; tip error {:.3} → {:.3} mm",
        top.effect, top.joint, before, after
    );
}

/// The scripted trainee who touches the board on the way: down onto it (2 mm into it) and up
/// again at points along the reach, staying each time long enough for a control sample
/// (0.2 s of the rig's time), then on to the target.
#[derive(Resource, Default)]
struct Dips {
    /// Touches made so far, and whether the tip is down now (since when, rig ms).
    made: usize,
    down_since_ms: Option<u32>,
}

const DIPS: usize = 3;

fn dipping_hand(
    link: Option<Res<RigLink>>,
    status: Res<RigStatus>,
    run: Option<Res<PracticeRun>>,
    mut hand: ResMut<HandCommand>,
    mut dips: ResMut<Dips>,
) {
    let (Some(link), Some(run), Some(state)) = (link, run, status.state.as_ref()) else {
        return;
    };
    let Some(target) = run.practice.remaining().first().copied() else {
        link.command([0.0; 4]);
        return;
    };
    let tip = twin::kinematics::forward(&status.q);
    let home = twin::kinematics::forward(&twin::board::HOME);
    let aim = if dips.made < DIPS {
        // The k-th touch a quarter, a half and three quarters of the way.
        let mut at = home.lerp(
            &target.position(),
            (dips.made + 1) as f64 / (DIPS + 1) as f64,
        );
        match dips.down_since_ms {
            None => {
                at.z = twin::board::TARGET_PLANE_Z - 0.002;
                if twin::board::touches_board(&tip) {
                    dips.down_since_ms = Some(state.time_ms);
                }
            }
            Some(since) => {
                if state.time_ms < since + 200 {
                    at.z = twin::board::TARGET_PLANE_Z - 0.002;
                } else {
                    at.z = twin::board::TARGET_PLANE_Z + 0.004;
                    if tip.z > twin::board::TARGET_PLANE_Z + 0.003 {
                        dips.made += 1;
                        dips.down_since_ms = None;
                    }
                }
            }
        }
        at
    } else {
        target.position()
    };
    let u = steer(status.q, &aim);
    link.command(u);
    hand.0 = u;
}

#[test]
fn touching_the_board_is_counted_live_and_in_the_debrief_alike_against_the_experts() {
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T0"], RigChoice::Simulated);
    app.init_resource::<Dips>();
    app.add_systems(Update, dipping_hand);
    run_until(&mut app, Duration::from_secs(10), connected);
    app.world_mut().write_message(StartPractice);
    run_until(&mut app, Duration::from_secs(60), |app| {
        app.world()
            .get_resource::<PracticeRun>()
            .is_some_and(|r| r.ended)
    });
    assert_eq!(app.world().resource::<Dips>().made, DIPS);
    let readout = app.world().resource::<station::session::LiveReadout>();
    let last = readout.last_result.clone().expect("a trial ended");
    assert_eq!(last.outcome, Outcome::Reached, "{last:?}");
    // The physics saw every touch (and any the final approach made), each once.
    assert!(last.contacts as usize >= DIPS, "{last:?}");
    assert!(app.world().resource::<station::contacts::ContactCount>().0 >= DIPS as u32);
    // The debrief counts the same touches from the control samples, the shape of the
    // physics' colliders: each lasted past a sample, so the two counts agree.
    let debrief = last.debrief.expect("a debrief with the discriminator");
    assert_eq!(debrief.metrics.contacts, last.contacts as usize);
    let contacts = debrief
        .findings
        .iter()
        .find(|f| f.metric == learning::debrief::Metric::Contacts)
        .unwrap();
    eprintln!("{} (live count {})", contacts.words, last.contacts);
    assert!(contacts.outside, "{}", contacts.words);
    assert!(
        contacts.words.contains("touched the board"),
        "{}",
        contacts.words
    );
}

#[test]
fn a_silent_serial_rig_is_reported_at_once_the_trial_kept_and_reconnecting_resumes() {
    use station::session::ResumePractice;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    let pty = Arc::new(link::pty::Pty::open().unwrap());
    let port = pty.path().to_str().unwrap().to_string();
    let serve = |stop: Arc<AtomicBool>| {
        let pty = pty.clone();
        std::thread::spawn(move || {
            let device = link::device::DeviceCore::new(link::device::DeviceConfig::default());
            link::pty::serve(&pty, device, &stop).unwrap();
        })
    };
    let stop = Arc::new(AtomicBool::new(false));
    let server = serve(stop.clone());
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T2"], RigChoice::Serial { port });
    app.add_systems(Update, scripted_hand);
    run_until(&mut app, Duration::from_secs(20), connected);
    app.world_mut().write_message(StartPractice);
    run_until(&mut app, Duration::from_secs(10), |app| {
        app.world()
            .get_resource::<PracticeRun>()
            .is_some_and(|r| r.practice.live().is_some())
    });
    // The rig goes silent (unplugged, powered off).
    stop.store(true, Ordering::SeqCst);
    let silent_at = Instant::now();
    server.join().unwrap();
    run_until(&mut app, Duration::from_secs(5), |app| {
        app.world().resource::<PracticeRun>().paused.is_some()
    });
    let noticed = silent_at.elapsed();
    assert!(
        noticed < Duration::from_secs(1),
        "noticed after {noticed:?}"
    );
    let status = app.world().resource::<RigStatus>();
    assert!(
        !status.connected && status.line.contains("sent nothing"),
        "{}",
        status.line
    );
    let run = app.world().resource::<PracticeRun>();
    let kept = run.practice.results.last().unwrap();
    assert_eq!(kept.outcome, Outcome::Interrupted);
    assert!(
        kept.note.as_deref().unwrap().contains("rig link lost"),
        "{kept:?}"
    );
    run.wait_for_disk();
    let rec = SessionRecording::load(&run.path).unwrap();
    assert!(
        rec.events
            .iter()
            .any(|e| e.event == "trial_end" && e.detail.contains("interrupted"))
    );
    // Plugged in again: the station reconnects by itself; the trainee carries on.
    let stop = Arc::new(AtomicBool::new(false));
    let server = serve(stop.clone());
    run_until(&mut app, Duration::from_secs(20), |app| {
        app.world().resource::<RigStatus>().connected
    });
    app.world_mut().write_message(ResumePractice);
    run_until(&mut app, Duration::from_secs(60), |app| {
        app.world().resource::<PracticeRun>().ended
    });
    let run = app.world().resource::<PracticeRun>();
    assert_eq!(
        run.practice.results.last().unwrap().outcome,
        Outcome::Reached
    );
    // The new rig's clock started again; the session's time carries on.
    run.wait_for_disk();
    let rec = SessionRecording::load(&run.path).unwrap();
    assert!(rec.samples.windows(2).all(|w| w[1].t > w[0].t));
    assert!(rec.samples.last().unwrap().t < 120.0);
    eprintln!("a silent rig was noticed after {} ms", noticed.as_millis());
    stop.store(true, Ordering::SeqCst);
    server.join().unwrap();
}

#[test]
fn without_a_model_bundle_practice_is_scored_on_time_and_the_station_says_why() {
    let tmp = tempfile::tempdir().unwrap();
    let mut app = App::new();
    app.add_plugins((MinimalPlugins, TransformPlugin));
    let missing = tmp.path().join("no-such-bundle");
    app.insert_resource(StationConfig {
        tasks: TaskChoice::Custom(vec!["T1".into()]),
        bundle: Some(missing.clone()),
        ..StationConfig::default()
    })
    .insert_resource(Dirs {
        config: tmp.path().join("config"),
        data: tmp.path().join("data"),
    })
    .add_plugins(station::core)
    .add_systems(Update, scripted_hand);
    run_until(&mut app, Duration::from_secs(10), connected);
    let problem = app.world().resource::<Models>().problem.clone().unwrap();
    assert!(
        problem.contains("no-such-bundle") && problem.contains("time only"),
        "{problem}"
    );
    app.world_mut()
        .write_message(StartDemonstration(TargetId::new(1).unwrap()));
    app.world_mut().write_message(StartPractice);
    run_until(&mut app, Duration::from_secs(60), |app| {
        app.world()
            .get_resource::<PracticeRun>()
            .is_some_and(|r| r.ended)
    });
    assert!(app.world().get_resource::<Demonstration>().is_none());
    let why = app
        .world()
        .resource::<station::demonstration::DemoProblem>()
        .0
        .clone()
        .unwrap();
    assert!(why.contains("no-such-bundle"), "{why}");
    let r = &app.world().resource::<PracticeRun>().practice.results[0];
    assert_eq!(r.outcome, Outcome::Reached);
    assert!(r.d_w.is_none());
    assert!((r.score + 2.0 * r.time_s).abs() < 1e-9);
}

#[test]
fn sessions_recorded_as_files_are_imported_into_the_records_once() {
    let tmp = tempfile::tempdir().unwrap();
    // A session file from before the database: two trials.
    let dir = tmp.path().join("data/sessions/old_trainee");
    std::fs::create_dir_all(&dir).unwrap();
    let mut header = twin::session::SessionHeader::new(0.01, "simulated rig");
    header.trainee = Some("old trainee".into());
    header.started = Some("2026-11-02T09:00:00Z".into());
    let path = dir.join("2026-11-02T09-00-00Z.jsonl");
    let mut writer = twin::session::SessionWriter::create(&path, &header).unwrap();
    let trials: Vec<TrialResult> = (0..2)
        .map(|i| TrialResult {
            index: i,
            target: Some(format!("T{i}")),
            outcome: if i == 0 {
                Outcome::Reached
            } else {
                Outcome::TimedOut
            },
            time_s: 4.0 + i as f64,
            d_w: Some(0.6),
            score: 52.0,
            path_length_m: 0.15,
            contacts: 0,
            note: None,
            debrief: None,
        })
        .collect();
    for t in &trials {
        writer
            .event(&twin::session::SessionEvent {
                event: "trial_end".into(),
                t: t.time_s,
                detail: serde_json::to_string(t).unwrap(),
            })
            .unwrap();
    }
    writer.sync().unwrap();
    drop(writer);
    for start in 0..2 {
        // Started twice: the second start finds everything already there.
        let mut app = headless_station(tmp.path(), &["T1"], RigChoice::Simulated);
        run_until(&mut app, Duration::from_secs(20), |app| {
            committed(app) >= if start == 0 { 2 } else { 0 }
                && station::lookups::history(app.world().resource::<Dirs>(), "old trainee")
                    .is_ok_and(|h| h.len() == 2)
        });
        let dirs = app.world().resource::<Dirs>().clone();
        let stored = station::lookups::history(&dirs, "old trainee").unwrap();
        assert_eq!(
            stored.iter().map(|(_, r)| r.clone()).collect::<Vec<_>>(),
            trials
        );
        assert_eq!(stored[0].0, "2026-11-02T09:00:00Z");
    }
}

/// One joint driven at 1 kHz, the others still (columns of exact zeros), written to `path`;
/// with `driven` false, no joint moves at all.
fn write_one_axis_drive(path: &std::path::Path, driven: bool) {
    use twin::actuator::{ActuatorModel, Effect};
    use twin::joints::{Joint, N_JOINTS};
    use twin::measurement::Measurement;
    let period = 0.001;
    let yaw = Joint::Yaw.index();
    let commands: Vec<[f64; N_JOINTS]> = identify::standard_excitation(8.0, period)
        .iter()
        .map(|u| {
            let mut v = [0.0; N_JOINTS];
            if driven {
                v[yaw] = u[yaw];
            }
            v
        })
        .collect();
    let mut truth = ActuatorModel::nominal();
    truth
        .joint_mut(Joint::Yaw)
        .set_effect(Effect::Coulomb { c: 0.3 });
    let run = Measurement::simulated(&truth, [0.0; N_JOINTS], commands.clone(), period, None);
    let positions = run
        .positions
        .iter()
        .map(|q| {
            let mut p = [0.0; N_JOINTS];
            p[yaw] = q[yaw];
            p
        })
        .collect();
    Measurement::new(period, commands, positions)
        .save(path)
        .unwrap();
}

/// Loads `path` in the workbench, diagnoses it, and returns the updates the station ran while
/// the diagnosis worked: the frame never waits on the worker.
fn diagnose_in_the_station(app: &mut App, path: &std::path::Path) -> usize {
    use station::workbench::{Workbench, WorkbenchAction};
    app.world_mut()
        .write_message(WorkbenchAction::Load(path.to_path_buf()));
    // This file read (an earlier one may still be the workbench's), and the worker free.
    let name = path.display().to_string();
    run_until(app, Duration::from_secs(60), |app| {
        let bench = app.world().resource::<Workbench>();
        bench.busy.is_none() && bench.recordings.first().is_some_and(|r| r.name == name)
    });
    app.world_mut().write_message(WorkbenchAction::Diagnose);
    app.update();
    let mut updates_while_busy = 0;
    run_until(app, Duration::from_secs(300), |app| {
        let busy = app.world().resource::<Workbench>().busy.is_some();
        updates_while_busy += busy as usize;
        !busy
    });
    updates_while_busy
}

#[test]
fn a_recording_with_idle_joints_is_diagnosed_on_the_joint_that_moves_and_the_station_runs_on() {
    use station::workbench::Workbench;
    use twin::joints::Joint;
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T0"], RigChoice::Simulated);
    let one_axis = tmp.path().join("one-axis.csv");
    write_one_axis_drive(&one_axis, true);
    let updates = diagnose_in_the_station(&mut app, &one_axis);
    let bench = app.world().resource::<Workbench>();
    let message = bench.message.clone().unwrap_or_default();
    let d = bench
        .diagnosis
        .as_ref()
        .unwrap_or_else(|| panic!("no diagnosis; the panel says: {message}"));
    // The idle joints are named idle, not given a fit of 0 %, and only yaw is judged.
    let baseline = &bench.history[0].comparison;
    assert!(baseline.idle[Joint::Pitch.index()] && !baseline.present[Joint::Pitch.index()]);
    assert_eq!(
        d.verdicts.iter().map(|v| v.joint).collect::<Vec<_>>(),
        vec![Joint::Yaw]
    );
    assert!(
        message.contains("coulomb") && message.contains("yaw"),
        "{message}"
    );
    assert!(updates >= 10, "only {updates} updates while diagnosing");

    // A recording in which nothing moves: the diagnosis has nothing to judge, and says so.
    let still = tmp.path().join("still.csv");
    write_one_axis_drive(&still, false);
    let updates = diagnose_in_the_station(&mut app, &still);
    let bench = app.world().resource::<Workbench>();
    let message = bench.message.clone().unwrap_or_default();
    assert!(
        message.contains("nothing to judge") && message.contains("yaw"),
        "{message}"
    );
    assert!(updates >= 1, "the diagnosis never ran");
    // The station goes on: another frame, the rig still connected.
    app.update();
    run_until(&mut app, Duration::from_secs(10), connected);
}

/// A yaw-only recording of a rig with Coulomb friction `c` on yaw: the standard excitation at
/// `scale` of its speed, sampled every `period`, with its own encoder noise (a day's run).
fn write_yaw_day(path: &std::path::Path, c: f64, scale: f64, period: f64, seed: u64) {
    use twin::actuator::{ActuatorModel, Effect, MeasurementNoise};
    use twin::joints::{Joint, JointVector};
    use twin::measurement::Measurement;
    let commands: Vec<JointVector> = identify::standard_excitation(12.0, period)
        .into_iter()
        .map(|u| u.map(|x| scale * x))
        .collect();
    let mut truth = ActuatorModel::nominal();
    truth
        .joint_mut(Joint::Yaw)
        .set_effect(Effect::Coulomb { c });
    let noise = MeasurementNoise {
        std: [1e-4; 4],
        seed,
    };
    let mut m = Measurement::simulated(&truth, twin::board::HOME, commands, period, Some(&noise));
    m.present = Joint::ALL.map(|j| j == Joint::Yaw);
    m.save(path).unwrap();
}

/// Waits for the workbench to finish its step and returns its message.
fn workbench_step(app: &mut App, action: station::workbench::WorkbenchAction) -> String {
    use station::workbench::Workbench;
    app.world_mut().write_message(action);
    app.update();
    run_until(app, Duration::from_secs(300), |app| {
        app.world().resource::<Workbench>().busy.is_none()
    });
    app.world()
        .resource::<Workbench>()
        .message
        .clone()
        .unwrap_or_default()
}

#[test]
fn the_workbench_fits_one_model_to_several_recordings_and_says_whether_they_repeat() {
    use station::workbench::{Workbench, WorkbenchAction};
    use twin::actuator::{Effect, EffectKind};
    use twin::joints::Joint;
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T0"], RigChoice::Simulated);
    let day = |name: &str, c: f64, scale: f64, period: f64, seed: u64| {
        let path = tmp.path().join(name);
        write_yaw_day(&path, c, scale, period, seed);
        path
    };
    let (a, b, c) = (
        day("monday.csv", 0.3, 1.0, 0.005, 1),
        day("tuesday.csv", 0.3, 0.8, 0.005, 2),
        day("wednesday.csv", 0.3, 0.9, 0.005, 3),
    );
    workbench_step(&mut app, WorkbenchAction::Load(a.clone()));
    workbench_step(&mut app, WorkbenchAction::AddRecording(b.clone()));
    workbench_step(&mut app, WorkbenchAction::AddRecording(c.clone()));
    {
        let bench = app.world().resource::<Workbench>();
        assert_eq!(bench.recordings.len(), 3, "{:?}", bench.message);
        // The newest judges the model fitted to the others.
        assert_eq!(bench.validate_on, 2);
        let label = &bench.history[0].label;
        assert!(
            label.contains("monday.csv + ")
                && label.contains("validated on ")
                && label.ends_with("wednesday.csv: current model"),
            "{label}"
        );
    }
    // A recording at another period cannot join: refused with the reason, nothing lost.
    let other_period = day("thursday-100hz.csv", 0.3, 1.0, 0.01, 4);
    let message = workbench_step(&mut app, WorkbenchAction::AddRecording(other_period));
    assert!(message.contains("share one period"), "{message}");
    assert_eq!(app.world().resource::<Workbench>().recordings.len(), 3);
    // The same file twice is refused too.
    let message = workbench_step(&mut app, WorkbenchAction::AddRecording(b.clone()));
    assert!(message.contains("loaded already"), "{message}");
    assert_eq!(app.world().resource::<Workbench>().recordings.len(), 3);

    // Diagnosed and fitted over all of them: the friction found, the error falls.
    let message = workbench_step(&mut app, WorkbenchAction::Diagnose);
    assert!(message.contains("coulomb on yaw"), "{message}");
    workbench_step(
        &mut app,
        WorkbenchAction::Add(EffectKind::Coulomb, Joint::Yaw),
    );
    let bench = app.world().resource::<Workbench>();
    assert_eq!(bench.history.len(), 2, "{:?}", bench.message);
    let (before, after) = (
        bench.history[0].comparison.rmse[Joint::Yaw.index()],
        bench.history[1].comparison.rmse[Joint::Yaw.index()],
    );
    assert!(after < 0.5 * before, "yaw {before:e} → {after:e} rad");
    match bench.model.joint(Joint::Yaw).effect(EffectKind::Coulomb) {
        Some(Effect::Coulomb { c }) => assert!((c - 0.3).abs() < 0.05 * 0.3, "c = {c}"),
        other => panic!("{other:?}"),
    }

    // Each alone gives the same friction: the recordings agree.
    let message = workbench_step(&mut app, WorkbenchAction::Repeatability);
    assert!(message.contains("agree on every parameter"), "{message}");
    let r = app
        .world()
        .resource::<Workbench>()
        .repeatability
        .clone()
        .unwrap();
    assert!(r.parameters.iter().any(|p| p.name == "coulomb.c"));
    assert!(r.disagreeing().next().is_none());

    // A day on which the friction was 30 % higher: the check says so, on that parameter.
    let changed = day("friday.csv", 0.39, 1.0, 0.005, 5);
    workbench_step(&mut app, WorkbenchAction::AddRecording(changed));
    let message = workbench_step(&mut app, WorkbenchAction::Repeatability);
    assert!(
        message.contains("disagree on coulomb.c on yaw"),
        "{message}"
    );
    let r = app
        .world()
        .resource::<Workbench>()
        .repeatability
        .clone()
        .unwrap();
    let disagreeing: Vec<&str> = r.disagreeing().map(|p| p.name.as_str()).collect();
    assert_eq!(disagreeing, ["coulomb.c"], "{message}");

    // Another recording judges the model; one set aside leaves the others.
    workbench_step(&mut app, WorkbenchAction::ValidateOn(0));
    let bench = app.world().resource::<Workbench>();
    assert_eq!(bench.validate_on, 0);
    let label = &bench.history[0].label;
    assert!(
        label.ends_with(&format!("validated on {}: current model", a.display())),
        "{label}"
    );
    assert!(bench.repeatability.is_none());
    workbench_step(&mut app, WorkbenchAction::RemoveRecording(3));
    let bench = app.world().resource::<Workbench>();
    assert_eq!(bench.recordings.len(), 3);
    assert_eq!(bench.validate_on, 0);
    assert!(
        bench
            .recordings
            .iter()
            .all(|r| !r.name.ends_with("friday.csv"))
    );
}

/// When the hesitating hand stood still, in the rig's milliseconds: (trial start, pause start,
/// pause end).
#[derive(Resource, Default)]
struct Hesitation {
    trial_started_ms: Option<u32>,
    paused: Option<(u32, u32)>,
}

/// The scripted trainee's reach to its one target, with a stop of 0.6 s late in it (once 60 %
/// of the way is behind it).
fn hesitating_hand(
    link: Option<Res<RigLink>>,
    status: Res<RigStatus>,
    run: Option<Res<PracticeRun>>,
    mut hand: ResMut<HandCommand>,
    mut hesitation: ResMut<Hesitation>,
) {
    let (Some(link), Some(run), Some(state)) = (link, run, status.state.as_ref()) else {
        return;
    };
    let now = state.time_ms;
    let started = *hesitation.trial_started_ms.get_or_insert(now);
    let Some(target) = run.practice.remaining().first().copied() else {
        link.command([0.0; 4]);
        return;
    };
    let tip = twin::kinematics::forward(&status.q);
    let from_home = (target.position() - twin::kinematics::forward(&twin::board::HOME)).norm();
    let left = (target.position() - tip).norm();
    if hesitation.paused.is_none() && left < 0.4 * from_home && now > started {
        hesitation.paused = Some((now, now + 600));
    }
    let u = match hesitation.paused {
        Some((a, b)) if now >= a && now < b => [0.0; 4],
        _ => steer(status.q, &target.position()),
    };
    link.command(u);
    hand.0 = u;
}

#[test]
fn a_late_hesitation_is_shown_as_the_stretch_that_cost_the_most_when_it_happened() {
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T1"], RigChoice::Simulated);
    app.init_resource::<Hesitation>();
    app.add_systems(Update, hesitating_hand);
    run_until(&mut app, Duration::from_secs(10), connected);
    app.world_mut().write_message(StartPractice);
    run_until(&mut app, Duration::from_secs(60), |app| {
        app.world()
            .get_resource::<PracticeRun>()
            .is_some_and(|r| r.ended)
    });
    let h = app.world().resource::<Hesitation>();
    let started = h.trial_started_ms.unwrap();
    let (a, b) = h.paused.expect("the hand stopped on the way");
    let (pause_from, pause_to) = ((a - started) as f64 / 1000.0, (b - started) as f64 / 1000.0);
    let readout = app.world().resource::<station::session::LiveReadout>();
    let last = readout.last_result.clone().expect("a trial ended");
    assert_eq!(last.outcome, Outcome::Reached, "{last:?}");
    let debrief = last.debrief.expect("a debrief with the discriminator");
    let stretch = debrief.stretch.expect("a stretch that cost the most");
    eprintln!(
        "stop at {pause_from:.2}–{pause_to:.2} s; the debrief: cost the most: {}",
        stretch.words
    );
    for f in &debrief.findings {
        eprintln!("  {}{}", if f.outside { "! " } else { "  " }, f.words);
    }
    assert_eq!(
        stretch.symptom,
        learning::debrief::Symptom::Hesitation,
        "{}",
        stretch.words
    );
    assert!(
        (stretch.start_s - pause_from).abs() <= 0.2 && (stretch.end_s - pause_to).abs() <= 0.2,
        "{} for a stop at {pause_from:.2}–{pause_to:.2} s",
        stretch.words
    );
    // The idle time is among the findings, outside the experts' range.
    let idle = debrief
        .findings
        .iter()
        .find(|f| f.metric == learning::debrief::Metric::Idle)
        .unwrap();
    assert!(idle.outside, "{}", idle.words);
    // The path is drawn from the steps' joints: one more than the scores, step k from
    // positions[k] to positions[k + 1], starting at the trial's start.
    assert_eq!(debrief.positions.len(), debrief.step_scores.len() + 1);
    // Nothing about the score changed: the steps the path is coloured by average, to the
    // bit, to the D_w the station shows.
    assert_eq!(
        learning::scoring::mean_in_order(&debrief.step_scores),
        last.d_w
    );
}

/// Whether the overshooting hand has turned back yet, and whether it is to go home (between
/// sessions, so each attempt starts where the first did).
#[derive(Resource, Default)]
struct Overshot(bool, bool);

/// The scripted trainee who aims 30 mm past the target along the reach before coming back to
/// it (the experts' own overshoot benchmark on T1 is about 21 mm: the brisk style overshoots).
fn overshooting_hand(
    link: Option<Res<RigLink>>,
    status: Res<RigStatus>,
    run: Option<Res<PracticeRun>>,
    mut hand: ResMut<HandCommand>,
    mut overshot: ResMut<Overshot>,
) {
    let Some(link) = link else {
        return;
    };
    let home = twin::kinematics::forward(&twin::board::HOME);
    if overshot.1 {
        let u = steer(status.q, &home);
        link.command(u);
        hand.0 = u;
        return;
    }
    let Some(run) = run else {
        return;
    };
    let Some(target) = run.practice.remaining().first().copied() else {
        link.command([0.0; 4]);
        return;
    };
    let past = target.position() + (target.position() - home).normalize() * 0.03;
    let tip = twin::kinematics::forward(&status.q);
    if (tip - past).norm() < 0.003 {
        overshot.0 = true;
    }
    let aim = if overshot.0 { target.position() } else { past };
    let u = steer(status.q, &aim);
    link.command(u);
    hand.0 = u;
}

#[test]
fn a_trainee_who_overshoots_fails_the_gate_on_overshoot_and_the_review_names_it() {
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T1"], RigChoice::Simulated);
    app.init_resource::<Overshot>();
    app.add_systems(Update, overshooting_hand);
    run_until(&mut app, Duration::from_secs(10), connected);
    let mut results = Vec::new();
    // Two sessions of the one task: two attempts, as a gate needs.
    for _ in 0..2 {
        // From home, as the first attempt.
        app.world_mut().resource_mut::<Overshot>().1 = true;
        run_until(&mut app, Duration::from_secs(20), |app| {
            let q = app.world().resource::<RigStatus>().q;
            (twin::kinematics::forward(&q) - twin::kinematics::forward(&twin::board::HOME)).norm()
                < 0.002
        });
        *app.world_mut().resource_mut::<Overshot>() = Overshot(false, false);
        app.world_mut().write_message(StartPractice);
        app.update();
        run_until(&mut app, Duration::from_secs(60), |app| {
            app.world()
                .get_resource::<PracticeRun>()
                .is_some_and(|r| r.ended)
        });
        results.extend(
            app.world()
                .resource::<PracticeRun>()
                .practice
                .results
                .clone(),
        );
    }
    assert_eq!(results.len(), 2, "{results:?}");
    let models = app.world().resource::<Models>();
    let (bundle, scorer) = (
        models.bundle.clone().expect("the shipped bundle"),
        models.scorer.clone().unwrap(),
    );
    let rules = app.world().resource::<StationConfig>().rules.clone();
    let gates = station::gates::expert_gates(&bundle, &scorer, &rules);
    let gate = gates
        .iter()
        .find(|g| g.target == TargetId::new(1).unwrap())
        .unwrap();
    use learning::debrief::Metric;
    use station::gates::Miss;
    for r in &results {
        let d = r.debrief.as_ref().unwrap();
        eprintln!(
            "{:.1} s, score {:.1}, overshoot {:.1} mm: misses {:?} (overshoot limit {:?})",
            r.time_s,
            r.score,
            d.metrics.overshoot_mm,
            gate.misses(r),
            gate.limits.iter().find(|(m, _)| *m == Metric::Overshoot)
        );
        // The overshoot is past the experts' benchmark; the shipped discriminator also marks
        // it down, so time and score may miss with it (the gate logic alone, with nothing
        // else missed, is `gates::tests`).
        assert!(gate.misses(r).contains(&Miss::Metric(Metric::Overshoot)));
        let overshoot = d
            .findings
            .iter()
            .find(|f| f.metric == Metric::Overshoot)
            .unwrap();
        assert!(overshoot.outside, "{}", overshoot.words);
    }
    let p = station::gates::progress(gate, &results);
    assert!(!p.passed);
    // The review names the motion, not its consequences.
    assert_eq!(p.holding_back, Some((Miss::Metric(Metric::Overshoot), 2)));
}

/// The scripted trainee between sessions: home first, then the nearest target still to do.
fn homing_hand(
    link: Option<Res<RigLink>>,
    status: Res<RigStatus>,
    run: Option<Res<PracticeRun>>,
    mut hand: ResMut<HandCommand>,
) {
    let Some(link) = link else {
        return;
    };
    let tip = twin::kinematics::forward(&status.q);
    let aim = match run.as_deref().filter(|r| !r.ended) {
        Some(run) => match run.practice.remaining().iter().min_by(|a, b| {
            (a.position() - tip)
                .norm()
                .total_cmp(&(b.position() - tip).norm())
        }) {
            Some(target) => target.position(),
            None => tip,
        },
        None => twin::kinematics::forward(&twin::board::HOME),
    };
    let u = steer(status.q, &aim);
    link.command(u);
    hand.0 = u;
}

fn at_home(app: &mut App) -> bool {
    let q = app.world().resource::<RigStatus>().q;
    (twin::kinematics::forward(&q) - twin::kinematics::forward(&twin::board::HOME)).norm() < 0.002
}

/// The station's own records file as earlier work left it, opened before the station under
/// `root` starts, and the directories `headless_station` gives it.
fn records_before_start(root: &std::path::Path) -> (Dirs, records::db::Records) {
    let dirs = Dirs {
        config: root.join("config"),
        data: root.join("data"),
    };
    std::fs::create_dir_all(&dirs.data).unwrap();
    let db = records::db::Records::open(&station::records::database_path(&dirs)).unwrap();
    (dirs, db)
}

#[test]
fn a_course_moves_on_after_its_gate_is_met_twice_in_a_row_and_not_before() {
    use records::courses::{Assignee, Course};
    use station::courses::{CourseState, gate_parts};
    let tmp = tempfile::tempdir().unwrap();
    // The instructor's course, in the station's own records, assigned to the trainee's group:
    // T1 until its time and path are met twice in a row, then T9.
    let (_, db) = records_before_start(tmp.path());
    let parts = gate_parts();
    let course = Course::from_toml(
        "name = \"first reaches\"\n\
         [[step]]\nname = \"near\"\ntasks = [\"T1\"]\ngate = [\"time\", \"path\"]\n\
         [[step]]\nname = \"far\"\ntasks = [\"T9\"]\ngate = [\"all\"]\n",
        "first-reaches.toml",
        &parts,
    )
    .unwrap();
    let now = "2026-12-23T09:00:00Z";
    records::courses::save_course(&db, &course, &parts, now).unwrap();
    records::courses::assign(
        &db,
        &Assignee::Group("station".into()),
        Some("first reaches"),
        now,
    )
    .unwrap();
    drop(db);

    // The station was set to T1 and T9; the course opens the trainee on its first step.
    let mut app = headless_station(tmp.path(), &["T1", "T9"], RigChoice::Simulated);
    app.add_systems(Update, homing_hand);
    run_until(&mut app, Duration::from_secs(10), connected);
    let step_of = |app: &mut App| {
        app.world()
            .resource::<CourseState>()
            .standing
            .as_ref()
            .map(|s| (s.step, s.tasks.iter().map(|t| t.attempts).sum::<usize>()))
    };
    run_until(&mut app, Duration::from_secs(60), |app| {
        step_of(app) == Some((Some(0), 0))
    });
    let tasks = |app: &mut App| app.world().resource::<StationConfig>().tasks.clone();
    assert_eq!(tasks(&mut app), TaskChoice::Custom(vec!["T1".into()]));

    let models = app.world().resource::<Models>();
    let gates = station::gates::expert_gates(
        models.bundle.as_ref().unwrap(),
        models.scorer.as_ref().unwrap(),
        &app.world().resource::<StationConfig>().rules,
    );
    let t1 = gates
        .iter()
        .find(|g| g.target == TargetId::new(1).unwrap())
        .unwrap()
        .clone();
    let session = |app: &mut App, n: usize| -> TrialResult {
        run_until(app, Duration::from_secs(20), at_home);
        app.world_mut().write_message(StartPractice);
        app.update();
        run_until(app, Duration::from_secs(60), |app| {
            app.world()
                .get_resource::<PracticeRun>()
                .is_some_and(|r| r.ended)
        });
        run_until(app, Duration::from_secs(10), |app| committed(app) >= n);
        app.world().resource::<PracticeRun>().practice.results[0].clone()
    };
    let first = session(&mut app, 1);
    eprintln!(
        "first attempt: {:.2} s (gate {:.2} s), misses {:?}",
        first.time_s,
        t1.max_time_s,
        t1.misses(&first)
    );
    let counted = |trial: &TrialResult| {
        !t1.misses(trial).into_iter().any(|m| {
            matches!(
                m,
                station::gates::Miss::NotReached | station::gates::Miss::Time
            ) || m == station::gates::Miss::Metric(learning::debrief::Metric::PathRatio)
        })
    };
    assert!(
        counted(&first),
        "the scripted hand meets T1's time and path"
    );
    // Met once: still the first step, and the next session is T1 again.
    run_until(&mut app, Duration::from_secs(30), |app| {
        step_of(app) == Some((Some(0), 1))
    });
    let standing = app
        .world()
        .resource::<CourseState>()
        .standing
        .clone()
        .unwrap();
    assert_eq!(standing.tasks[0].streak, 1);
    assert_eq!(tasks(&mut app), TaskChoice::Custom(vec!["T1".into()]));

    // Met twice in a row: the course moves on, and the station opens T9.
    let second = session(&mut app, 2);
    assert!(counted(&second), "{:?}", t1.misses(&second));
    run_until(&mut app, Duration::from_secs(30), |app| {
        step_of(app) == Some((Some(1), 0))
    });
    let standing = app
        .world()
        .resource::<CourseState>()
        .standing
        .clone()
        .unwrap();
    assert_eq!(standing.met_after, vec![2]);
    assert_eq!(tasks(&mut app), TaskChoice::Custom(vec!["T9".into()]));
    let third = session(&mut app, 3);
    assert_eq!(third.target.as_deref(), Some("T9"));
}

#[test]
fn a_trainee_name_that_collides_with_anothers_starts_nothing_and_says_why() {
    let tmp = tempfile::tempdir().unwrap();
    let (dirs, db) = records_before_start(tmp.path());
    db.trainee("scripted trainee", "2026-12-23T09:00:00Z")
        .unwrap();
    drop(db);
    let mut app = headless_station(tmp.path(), &["T1"], RigChoice::Simulated);
    app.world_mut().resource_mut::<StationConfig>().trainee = "Scripted  Trainee".into();
    run_until(&mut app, Duration::from_secs(10), connected);
    app.world_mut().write_message(StartPractice);
    for _ in 0..5 {
        app.update();
    }
    assert!(app.world().get_resource::<PracticeRun>().is_none());
    let why = app
        .world()
        .resource::<station::session::StartRefused>()
        .0
        .clone()
        .expect("the refusal is said");
    assert!(
        why.contains("\"Scripted  Trainee\" collides with \"scripted trainee\""),
        "{why}"
    );
    // Nothing was written under the colliding name.
    assert!(!dirs.sessions().join("Scripted__Trainee").exists());
    // The name as the records have it starts, and the refusal goes.
    app.world_mut().resource_mut::<StationConfig>().trainee = "scripted trainee".into();
    app.world_mut().write_message(StartPractice);
    app.update();
    assert!(app.world().get_resource::<PracticeRun>().is_some());
    assert_eq!(
        app.world().resource::<station::session::StartRefused>().0,
        None
    );
}
