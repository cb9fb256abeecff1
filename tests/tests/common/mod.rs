//! What the headless station tests share.

use std::path::Path;
use std::time::{Duration, Instant};

use bevy::prelude::*;
use station::config::{Dirs, RigChoice, StationConfig, TaskChoice};
use station::rig_link::{RigLink, RigStatus};
use station::session::{HandCommand, PracticeRun};
use twin::joints::JointVector;
use twin::kinematics::inverse;

#[allow(dead_code)] // not every test binary steers
/// A saturating joint-space P-controller that takes the tip to `tip`, the roll left alone.
pub fn steer(q: JointVector, tip: &nalgebra::Vector3<f64>) -> JointVector {
    let goal = inverse(tip, q[3]).unwrap();
    let limits = [0.4, 0.4, 0.05, 1.0];
    std::array::from_fn(|j| {
        if j == 3 {
            0.0
        } else {
            (4.0 * (goal[j] - q[j])).clamp(-limits[j], limits[j])
        }
    })
}

#[allow(dead_code)] // not every test binary uses each helper
pub fn bundle() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/models/reach-bundle")
}

/// The station's core plugins headless (`MinimalPlugins`, no window), on `rig`, for a scripted
/// trainee with these tasks, the shipped bundle and vision off.
#[allow(dead_code)]
pub fn headless_station(dirs: &Path, tasks: &[&str], rig: RigChoice) -> App {
    let mut app = App::new();
    // The pieces the core needs besides the minimal ones: transforms (for the contact physics).
    app.add_plugins((MinimalPlugins, TransformPlugin));
    app.insert_resource(StationConfig {
        trainee: "scripted trainee".into(),
        tasks: TaskChoice::Custom(tasks.iter().map(|t| t.to_string()).collect()),
        rig,
        bundle: Some(bundle()),
        // Vision has its own tests (station_vision.rs); here it would only load the CPU.
        vision: false,
        study_group: "station".into(),
        ..StationConfig::default()
    })
    .insert_resource(Dirs {
        config: dirs.join("config"),
        data: dirs.join("data"),
    })
    .add_plugins(station::core);
    app
}

#[allow(dead_code)]
/// `seconds` of the standard excitation at 100 Hz on the simulated rig's true dynamics.
pub fn true_rig_excitation(seconds: f64) -> twin::measurement::Measurement {
    twin::measurement::Measurement::simulated(
        &twin::true_model::default_true_model(),
        twin::board::HOME,
        identify::standard_excitation(seconds, 0.01),
        0.01,
        None,
    )
}

#[allow(dead_code)]
/// Runs frames until the workbench's worker is done, for at most `limit`.
pub fn settle_workbench(app: &mut App, limit: std::time::Duration) {
    let started = std::time::Instant::now();
    app.update();
    while app
        .world()
        .resource::<station::workbench::Workbench>()
        .busy
        .is_some()
    {
        assert!(started.elapsed() < limit);
        app.update();
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

#[allow(dead_code)]
/// Updates until `done` or `timeout`, pacing at about 100 Hz like a display would; returns the
/// mean duration of one update.
pub fn run_until(
    app: &mut App,
    timeout: Duration,
    mut done: impl FnMut(&mut App) -> bool,
) -> Duration {
    let started = Instant::now();
    let (mut total, mut n) = (Duration::ZERO, 0u32);
    while !done(app) {
        assert!(started.elapsed() < timeout, "timed out");
        let t = Instant::now();
        app.update();
        total += t.elapsed();
        n += 1;
        std::thread::sleep(Duration::from_millis(10));
    }
    total / n.max(1)
}

#[allow(dead_code)]
/// The scripted trainee: a hand that steers the tool to the nearest target still to do with a
/// saturating joint-space P-controller, as a steady resident would.
pub fn scripted_hand(
    link: Option<Res<RigLink>>,
    status: Res<RigStatus>,
    run: Option<Res<PracticeRun>>,
    mut hand: ResMut<HandCommand>,
) {
    let (Some(link), Some(run)) = (link, run) else {
        return;
    };
    let q = status.q;
    let tip = twin::kinematics::forward(&q);
    let Some(target) = run.practice.remaining().iter().min_by(|a, b| {
        (a.position() - tip)
            .norm()
            .total_cmp(&(b.position() - tip).norm())
    }) else {
        link.command([0.0; 4]);
        return;
    };
    let u = steer(q, &target.position());
    link.command(u);
    hand.0 = u;
}
