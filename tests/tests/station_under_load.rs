//! The rig's control loop keeps its period while the computer is busy: the station headless on
//! the simulated rig for 60 s, every core saturated by programs outside it, the workbench
//! diagnosing all the while. And the watchdog it must not trip still trips when the loop
//! really goes silent.

mod common;

use std::process::{Child, Command};
use std::time::{Duration, Instant};

use common::headless_station;
use station::config::RigChoice;
use station::rig_link::{RigLink, RigRequest, RigStatus};
use station::workbench::{Workbench, WorkbenchAction};

/// Busy loops, one per core, killed when dropped.
struct BusyCores(Vec<Child>);

impl BusyCores {
    fn every_core() -> Self {
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        BusyCores(
            (0..cores)
                .map(|_| {
                    Command::new("sh")
                        .args(["-c", "while :; do :; done"])
                        .spawn()
                        .expect("a busy process")
                })
                .collect(),
        )
    }
}

impl Drop for BusyCores {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn excitation_file(dir: &std::path::Path) -> std::path::PathBuf {
    let path = dir.join("excitation.csv");
    std::fs::write(&path, common::true_rig_excitation(20.0).to_csv()).unwrap();
    path
}

#[test]
fn the_control_loop_keeps_its_period_with_every_core_busy_and_a_diagnosis_running() {
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T0"], RigChoice::Simulated);
    app.world_mut()
        .write_message(WorkbenchAction::Load(excitation_file(tmp.path())));
    let busy = BusyCores::every_core();
    let started = Instant::now();
    let (mut frames, mut diagnoses) = (0u32, 0u32);
    while started.elapsed() < Duration::from_secs(60) {
        app.update();
        frames += 1;
        let mut bench = app.world_mut().resource_mut::<Workbench>();
        if bench.busy.is_none() && !bench.recordings.is_empty() {
            if bench.diagnosis.take().is_some() {
                diagnoses += 1;
            }
            app.world_mut().write_message(WorkbenchAction::Diagnose);
        }
        // About the frame rate of the software-rendered station.
        std::thread::sleep(Duration::from_millis(16));
    }
    drop(busy);
    let report = station::smoke::health_report(
        frames,
        app.world().resource::<RigStatus>(),
        app.world().get_resource::<RigLink>(),
    );
    // The numbers docs/results/benchmarks.md quotes come from this line.
    println!("under load: {report}, {diagnoses} diagnoses");
    assert_eq!(report["watchdog_trips"], 0, "{report:#}");
    assert!(
        report["faults"].as_array().unwrap().is_empty(),
        "{report:#}"
    );
    // 100 Hz for the whole minute, and the diagnoses really ran beside it.
    assert!(
        report["control_periods"].as_u64().unwrap() > 5000,
        "{report:#}"
    );
    let bench = app.world().resource::<Workbench>();
    assert!(
        diagnoses >= 1,
        "{diagnoses} diagnoses; loaded: {}, busy: {:?}, message: {:?}",
        !bench.recordings.is_empty(),
        bench.busy,
        bench.message
    );
    let max = report["control_period_ms"]["max"].as_f64().unwrap();
    assert!(max < 100.0, "{report:#}");
}

#[test]
fn the_watchdog_still_trips_when_the_control_loop_goes_silent() {
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T0"], RigChoice::Simulated);
    let settle = |app: &mut bevy::app::App, ms: u64| {
        let until = Instant::now() + Duration::from_millis(ms);
        while Instant::now() < until {
            app.update();
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    settle(&mut app, 500);
    assert!(app.world().resource::<RigStatus>().connected);
    assert_eq!(app.world().resource::<RigStatus>().watchdog_trips, 0);
    app.world()
        .resource::<RigLink>()
        .request(RigRequest::CheckWatchdog);
    settle(&mut app, 500);
    let status = app.world().resource::<RigStatus>();
    assert_eq!(status.watchdog_trips, 1, "{:?}", status.faults_seen);
    assert!(
        status.line.contains("watchdog"),
        "the status line says why the rig stopped: {}",
        status.line
    );
    // The silence was the check's, not the loop's: it is not counted as a late period.
    let (timing, _) = app.world().resource::<RigLink>().control();
    assert!(timing.max_ms() < 100.0, "{}", timing.max_ms());
}
