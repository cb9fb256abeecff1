//! "Open the report" from the station's workbench: the report written by the rig tools'
//! `rig calibrate report` under the data directory, the measurement and model beside it.
//! Alone in its binary, because it names the `rig` program in the environment.

mod common;

use std::time::{Duration, Instant};

use common::headless_station;
use station::config::{Dirs, RigChoice};
use station::workbench::{Workbench, WorkbenchAction};

#[test]
fn the_workbench_writes_the_report_with_the_rig_tools() {
    // `cargo test --workspace` builds `rig` beside the test binaries' folder.
    let exe = std::env::current_exe().unwrap();
    let rig = exe
        .parent()
        .and_then(|deps| deps.parent())
        .unwrap()
        .join("rig");
    // SAFETY: set before the station starts its threads; no other test runs in this binary.
    unsafe { std::env::set_var("LAPSIM_RIG", &rig) };
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T0"], RigChoice::Simulated);
    let m = twin::measurement::Measurement::simulated(
        &twin::true_model::default_true_model(),
        twin::board::HOME,
        identify::standard_excitation(10.0, 0.01),
        0.01,
        None,
    );
    let path = tmp.path().join("excitation.csv");
    std::fs::write(&path, m.to_csv()).unwrap();
    let settle = |app: &mut bevy::app::App| {
        let started = Instant::now();
        app.update();
        while app.world().resource::<Workbench>().busy.is_some() {
            assert!(started.elapsed() < Duration::from_secs(300));
            app.update();
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    app.world_mut().write_message(WorkbenchAction::Load(path));
    settle(&mut app);
    app.world_mut().write_message(WorkbenchAction::OpenReport);
    settle(&mut app);
    let message = app
        .world()
        .resource::<Workbench>()
        .message
        .clone()
        .unwrap_or_default();
    let reports = app.world().resource::<Dirs>().data.join("reports");
    if rig.is_file() {
        assert!(message.contains("report written to"), "{message}");
        let dir = std::fs::read_dir(&reports)
            .unwrap()
            .next()
            .unwrap()
            .unwrap()
            .path();
        for file in ["index.html", "overlay.png", "measurement.csv", "model.toml"] {
            assert!(
                dir.join(file).is_file(),
                "{file} missing in {}",
                dir.display()
            );
        }
    } else {
        // Built alone (`cargo test -p integration-tests`), there is no rig program: the
        // workbench says which program it could not run and how to name another.
        assert!(message.contains("cannot run"), "{message}");
        assert!(message.contains("LAPSIM_RIG"), "{message}");
    }
}
