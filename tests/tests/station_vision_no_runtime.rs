//! Without the ONNX Runtime library the station says so, and how to install it, and runs on.
//! (Its own test binary: the library is loaded once per process.)

use std::path::Path;
use std::time::{Duration, Instant};

use bevy::prelude::*;
use station::config::{Dirs, StationConfig};
use station::rig_link::RigStatus;
use station::vision::Vision;

#[test]
fn a_missing_onnx_runtime_is_reported_with_the_fix() {
    let dir = tempfile::tempdir().unwrap();
    let mut app = App::new();
    app.add_plugins((MinimalPlugins, TransformPlugin));
    app.insert_resource(StationConfig {
        bundle: Some(Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/models/reach-bundle")),
        onnx_runtime: Some(dir.path().join("no-such/libonnxruntime.so")),
        ..StationConfig::default()
    })
    .insert_resource(Dirs {
        config: dir.path().join("config"),
        data: dir.path().join("data"),
    })
    .add_plugins(station::core);
    let started = Instant::now();
    loop {
        app.update();
        let vision = app.world().resource::<Vision>();
        let rig = app.world().resource::<RigStatus>();
        if vision.status.starts_with("vision off") && rig.state.is_some() {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "vision says: {}",
            vision.status
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let status = &app.world().resource::<Vision>().status;
    assert!(
        status.contains("no-such/libonnxruntime.so") && status.contains("packaging/setup.sh"),
        "{status}"
    );
}
