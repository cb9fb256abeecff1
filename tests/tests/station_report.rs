//! "Open the report" from the station's workbench: the report written by the rig tools'
//! `rig calibrate report` under the data directory, the measurement and model beside it.
//! Alone in its binary, because it names the `rig` program in the environment.

mod common;

use std::time::Duration;

use common::{headless_station, settle_workbench};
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
    let path = tmp.path().join("excitation.csv");
    std::fs::write(&path, common::true_rig_excitation(10.0).to_csv()).unwrap();
    app.world_mut().write_message(WorkbenchAction::Load(path));
    settle_workbench(&mut app, Duration::from_secs(300));
    app.world_mut().write_message(WorkbenchAction::OpenReport);
    settle_workbench(&mut app, Duration::from_secs(300));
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
