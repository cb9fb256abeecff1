//! Vision in the headless station: frames from the synthetic camera of the simulated rig's
//! tool are segmented by the shipped model and the tip error is shown; a bad model file turns
//! vision off with the reason while the rest of the station runs on.

mod common;

use std::path::Path;
use std::time::{Duration, Instant};

use bevy::prelude::*;
use station::config::{Dirs, StationConfig};
use station::rig_link::{RigLink, RigStatus};
use station::vision::Vision;
use twin::board::TargetId;

fn station(dirs: &Path, config: StationConfig) -> App {
    let mut app = App::new();
    app.add_plugins((MinimalPlugins, TransformPlugin));
    app.insert_resource(StationConfig {
        bundle: Some(Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/models/reach-bundle")),
        ..config
    })
    .insert_resource(Dirs {
        config: dirs.join("config"),
        data: dirs.join("data"),
    })
    .add_plugins(station::core);
    app
}

fn run_until(app: &mut App, timeout: Duration, mut done: impl FnMut(&mut App) -> bool) {
    let started = Instant::now();
    while !done(app) {
        assert!(
            started.elapsed() < timeout,
            "timed out; vision says: {}",
            app.world().resource::<Vision>().status
        );
        app.update();
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn the_synthetic_camera_gives_masks_and_a_live_tip_error() {
    let dir = tempfile::tempdir().unwrap();
    let mut app = station(dir.path(), StationConfig::default());
    run_until(&mut app, Duration::from_secs(60), |app| {
        let connected = app.world().resource::<RigStatus>().state.is_some();
        let vision = app.world().resource::<Vision>();
        connected
            && vision
                .latest
                .as_ref()
                .is_some_and(|f| f.seq >= 5 && f.tip_error_mm.is_some())
    });
    let vision = app.world().resource::<Vision>();
    assert!(vision.running, "{}", vision.status);
    assert!(vision.status.contains("synthetic"), "{}", vision.status);
    let frame = vision.latest.as_ref().unwrap();
    assert_eq!((frame.width, frame.height), (320, 240));
    // The tool at home: the masks find its tip within a few millimetres of the kinematics.
    let error = frame.tip_error_mm.unwrap();
    assert!(error < 4.0, "tip error {error:.2} mm");
    // At rest between targets the station names no heading.
    assert_eq!(frame.heading_from_motion, None);
    assert!(!vision.error_history.is_empty());
    assert_eq!(frame.overlay.len(), 320 * 240 * 3);

    // The hand moves towards T4: the motion says so, and so do the masks.
    let goal = TargetId::new(4).unwrap();
    app.add_systems(
        Update,
        move |link: Option<Res<RigLink>>, status: Res<RigStatus>| {
            if let Some(link) = link {
                link.command(common::steer(status.q, &goal.position()));
            }
        },
    );
    run_until(&mut app, Duration::from_secs(30), |app| {
        let f = app.world().resource::<Vision>().latest.clone().unwrap();
        f.heading_from_motion == Some(goal) && f.heading_from_masks == Some(goal)
    });
    // Still within a few millimetres once it has arrived.
    run_until(&mut app, Duration::from_secs(30), |app| {
        let q = app.world().resource::<RigStatus>().q;
        (twin::kinematics::forward(&q) - goal.position()).norm() < 0.003
    });
    let seen = app
        .world()
        .resource::<Vision>()
        .latest
        .as_ref()
        .unwrap()
        .seq;
    run_until(&mut app, Duration::from_secs(10), |app| {
        app.world()
            .resource::<Vision>()
            .latest
            .as_ref()
            .unwrap()
            .seq
            > seen + 2
    });
    let frame = app.world().resource::<Vision>().latest.clone().unwrap();
    let error = frame.tip_error_mm.expect("tip seen at the target");
    assert!(error < 4.0, "tip error at T4 {error:.2} mm");
}

#[test]
fn a_broken_model_turns_vision_off_and_the_station_runs_on() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("broken.onnx");
    std::fs::write(&model, b"\x08\x08\x12\x04lapsim-truncated").unwrap();
    let mut app = station(
        dir.path(),
        StationConfig {
            vision_model: Some(model),
            ..StationConfig::default()
        },
    );
    run_until(&mut app, Duration::from_secs(30), |app| {
        let vision = app.world().resource::<Vision>();
        let rig = app.world().resource::<RigStatus>();
        vision.status.starts_with("vision off") && rig.state.is_some()
    });
    let vision = app.world().resource::<Vision>();
    assert!(vision.status.contains("broken.onnx"), "{}", vision.status);
    assert!(vision.latest.is_none() && !vision.running);
    // The rig keeps reporting: the station did not stop with vision.
    let before = app.world().resource::<RigStatus>().state.unwrap().time_ms;
    run_until(&mut app, Duration::from_secs(10), |app| {
        app.world().resource::<RigStatus>().state.unwrap().time_ms > before + 200
    });
}

#[test]
fn an_absent_usb_camera_is_retried_and_choosing_the_synthetic_one_switches_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let absent = (0..64u32)
        .find(|i| vision::list_devices().iter().all(|(p, _)| p != i))
        .unwrap();
    let mut app = station(
        dir.path(),
        StationConfig {
            camera: station::config::CameraChoice::Device { index: absent },
            ..StationConfig::default()
        },
    );
    run_until(&mut app, Duration::from_secs(30), |app| {
        app.world().resource::<Vision>().status.contains("retrying")
    });
    let status = app.world().resource::<Vision>().status.clone();
    assert!(status.contains(&format!("index {absent}")), "{status}");
    assert!(app.world().resource::<Vision>().latest.is_none());
    // The instructor picks the synthetic camera in Set-up: frames come without a restart.
    app.world_mut().resource_mut::<StationConfig>().camera =
        station::config::CameraChoice::Synthetic;
    run_until(&mut app, Duration::from_secs(30), |app| {
        app.world().resource::<Vision>().latest.is_some()
    });
    assert!(
        app.world()
            .resource::<Vision>()
            .status
            .contains("synthetic")
    );
}
