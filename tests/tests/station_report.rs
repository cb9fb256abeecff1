//! "Open the report" from the station's workbench: the calibration report (the `report`
//! library, the same `rig calibrate report` calls) written under the data directory, with the
//! measurement and the model beside it.

mod common;

use std::time::Duration;

use common::{headless_station, settle_workbench};
use station::config::{Dirs, RigChoice};
use station::workbench::{Workbench, WorkbenchAction};

#[test]
fn the_workbench_writes_the_calibration_report() {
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
    assert!(message.contains("report written to"), "{message}");
    let reports = app.world().resource::<Dirs>().data.join("reports");
    let dir = std::fs::read_dir(&reports)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    for file in [
        "index.html",
        "overlay.png",
        "candidates.png",
        "measurement.csv",
        "model.toml",
    ] {
        assert!(
            dir.join(file).is_file(),
            "{file} missing in {}",
            dir.display()
        );
    }
    // The page names the recording it is about, which the station wrote beside it.
    let page = std::fs::read_to_string(dir.join("index.html")).unwrap();
    assert!(
        page.contains("measurement.csv"),
        "the page does not name its recording"
    );
}
