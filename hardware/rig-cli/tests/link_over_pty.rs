//! The serial path end to end: `rig sim-device` behind a real pseudo-terminal, the host's
//! `SerialRig` (and the `rig` CLI) on the other end. Nothing here is mocked.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use link::device::APPROACH_SPEED_FRACTION;
use link::protocol::{FaultCode, Mode, ReplayAction, ReplayEventKind};
use link::rig::{Rig, RigError, RigEvent, SerialRig};
use twin::actuator::simulate;
use twin::board::HOME;
use twin::joints::{JointVector, velocity_limits};
use twin::measurement::Measurement;
use twin::trajectory::Trajectory;
use twin::true_model::default_true_model;

const RIG: &str = env!("CARGO_BIN_EXE_rig");

/// `rig sim-device` as a child process; killed on drop.
struct SimDevice {
    child: Child,
    port: String,
}

impl SimDevice {
    fn spawn(extra: &[&str]) -> SimDevice {
        let mut child = Command::new(RIG)
            .arg("sim-device")
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("starting rig sim-device");
        let mut line = String::new();
        BufReader::new(child.stdout.take().expect("stdout"))
            .read_line(&mut line)
            .expect("reading the pty path");
        let port = line.trim().to_string();
        assert!(
            port.starts_with("/dev/pts/"),
            "first line should be the pty path, got {line:?}"
        );
        SimDevice { child, port }
    }

    /// Noise off, so that measurements can be compared with the twin exactly.
    fn noiseless() -> SimDevice {
        SimDevice::spawn(&["--noise-scale", "0"])
    }
}

impl Drop for SimDevice {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn excitation(samples: usize, period: f64) -> Vec<JointVector> {
    (0..samples)
        .map(|i| {
            let t = i as f64 * period;
            [
                0.3 * (2.1 * t).sin(),
                -0.25 * (1.3 * t).sin(),
                0.03 * (1.7 * t).cos(),
                1.5 * (2.9 * t).sin(),
            ]
        })
        .collect()
}

fn replay_events(rig: &mut SerialRig, until: ReplayEventKind, timeout: Duration) -> Vec<RigEvent> {
    let deadline = Instant::now() + timeout;
    let mut seen = Vec::new();
    while Instant::now() < deadline {
        rig.heartbeat().unwrap();
        rig.wait(Duration::from_millis(20)).unwrap();
        let events = rig.take_events();
        let done = events
            .iter()
            .any(|e| matches!(e, RigEvent::Replay { event, .. } if *event == until));
        seen.extend(events);
        if done {
            return seen;
        }
    }
    panic!("no {until:?} within {timeout:?}; saw {seen:?}");
}

#[test]
fn handshake_then_recorded_telemetry_matches_the_twin() {
    let dev = SimDevice::noiseless();
    let mut rig = SerialRig::open(&dev.port).unwrap();
    assert!(rig.info().firmware.contains("sim-rig"), "{:?}", rig.info());
    assert_eq!(
        rig.info().protocol_version,
        link::protocol::PROTOCOL_VERSION
    );
    let state = rig.poll().unwrap();
    assert_eq!(state.mode, Mode::Idle);
    for j in 0..4 {
        assert!((state.q[j] - HOME[j]).abs() < 1e-6);
    }

    let period = 0.010;
    let commands = excitation(150, period);
    let measured = rig
        .record(&commands, period, &AtomicBool::new(false), &mut |_| {})
        .unwrap();
    assert_eq!(measured.len(), commands.len());
    let link = rig.transport().link_stats();
    assert!(
        link.decode.frames > 150 && link.frames_lost == 0,
        "{link:?}"
    );
    assert_eq!(measured.period, period);
    // The twin, run here with the device's true model on the commands as the device got them
    // (f32 on the wire), gives the same positions to f32 precision.
    let expected = simulate(
        &default_true_model(),
        HOME,
        &measured.commands,
        period,
        None,
    );
    let mut worst = 0.0f64;
    for (m, e) in measured.positions.iter().zip(&expected) {
        for j in 0..4 {
            worst = worst.max((m[j] - e[j]).abs());
        }
    }
    assert!(worst < 1e-6, "telemetry differs from the twin by {worst}");
    // And the excitation really moved every joint.
    let last = measured.positions.last().unwrap();
    assert!((0..4).all(|j| (last[j] - HOME[j]).abs() > 1e-3), "{last:?}");
}

#[test]
fn streamed_velocity_commands_move_the_tool() {
    let dev = SimDevice::noiseless();
    let mut rig = SerialRig::open(&dev.port).unwrap();
    rig.set_mode(Mode::Follow).unwrap();
    let start = rig.poll().unwrap();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(800) {
        let clamp = rig.command_velocity([0.1, -0.05, 0.0, 0.0]).unwrap();
        assert!(!clamp.any());
        rig.wait(Duration::from_millis(20)).unwrap();
    }
    let end = rig.poll().unwrap();
    let elapsed = (end.time_ms - start.time_ms) as f64 / 1000.0;
    // First-order lag: about tau = 40 ms of motion is lost; yaw also loses to Coulomb friction.
    let moved_pitch = end.q[0] - start.q[0];
    assert!(
        (moved_pitch - 0.1 * (elapsed - 0.04)).abs() < 0.015,
        "pitch moved {moved_pitch} in {elapsed} s"
    );
    assert!(end.q[1] < start.q[1] - 0.01, "yaw should decrease");
    assert!(end.faults().is_empty());
    // Commands beyond the velocity limit are clamped host-side and the clamp is reported.
    let clamp = rig.command_velocity([5.0, 0.0, 0.0, 0.0]).unwrap();
    assert!(clamp.velocity[0]);
}

#[test]
fn trajectory_upload_then_replay_with_a_slow_approach() {
    let dev = SimDevice::noiseless();
    let mut rig = SerialRig::open(&dev.port).unwrap();
    // A trajectory that starts away from home: the device must first approach slowly.
    let period = 0.02;
    let positions: Vec<JointVector> = (0..60)
        .map(|i| {
            let s = i as f64 / 59.0;
            [0.08 + 0.1 * s, -0.05 + 0.08 * s, 0.27 + 0.02 * s, 0.5 * s]
        })
        .collect();
    let trajectory = Trajectory::new(period, positions.clone());
    rig.upload_trajectory(&trajectory).unwrap();
    rig.replay(ReplayAction::Start, 0).unwrap();

    // During the approach, no joint exceeds 20 % of its velocity limit.
    let limits = velocity_limits();
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut events = Vec::new();
    let mut approach_samples = 0;
    loop {
        assert!(
            Instant::now() < deadline,
            "approach did not finish: {events:?}"
        );
        rig.heartbeat().unwrap();
        let state = rig.wait(Duration::from_millis(20)).unwrap();
        let new = rig.take_events();
        let playing = new.iter().any(|e| {
            matches!(
                e,
                RigEvent::Replay {
                    event: ReplayEventKind::Playing,
                    ..
                }
            )
        });
        events.extend(new);
        if playing {
            break;
        }
        approach_samples += 1;
        for j in 0..4 {
            // Telemetry velocity is a 10 ms finite difference: allow for the servo's overshoot.
            assert!(
                state.qd[j].abs() <= APPROACH_SPEED_FRACTION * limits[j] * 1.1 + 1e-3,
                "joint {j} at {} during approach",
                state.qd[j]
            );
        }
    }
    assert!(
        matches!(
            events[0],
            RigEvent::Replay {
                event: ReplayEventKind::Approaching,
                ..
            }
        ),
        "{events:?}"
    );
    assert!(
        approach_samples > 5,
        "the start pose was away from home, the approach must take a while"
    );
    let rest = replay_events(&mut rig, ReplayEventKind::Finished, Duration::from_secs(5));
    assert!(
        rest.iter().all(|e| !matches!(e, RigEvent::Fault { .. })),
        "{rest:?}"
    );
    let end = rig.wait(Duration::from_millis(50)).unwrap();
    assert_eq!(end.mode, Mode::Idle);
    let goal = positions.last().unwrap();
    for j in 0..4 {
        assert!(
            (end.q[j] - goal[j]).abs() < [0.01, 0.01, 0.002, 0.03][j],
            "joint {j}: {} vs {}",
            end.q[j],
            goal[j]
        );
    }
}

#[test]
fn a_silent_host_stops_the_rig_within_100_ms_with_a_watchdog_fault() {
    let dev = SimDevice::noiseless();
    let mut rig = SerialRig::open(&dev.port).unwrap();
    rig.set_mode(Mode::Follow).unwrap();
    for _ in 0..15 {
        rig.command_velocity([0.2, 0.0, 0.0, 0.0]).unwrap();
        rig.wait(Duration::from_millis(20)).unwrap();
    }
    // The state read just before the last command is at most one telemetry period (10 ms,
    // plus scheduling on a loaded machine) older than that command.
    let before_last_command = rig.poll().unwrap();
    assert!(
        before_last_command.qd[0] > 0.1,
        "moving before the silence: {:?}",
        before_last_command.qd
    );
    let last = rig.command_velocity([0.2, 0.0, 0.0, 0.0]).unwrap();
    assert!(!last.any());
    // Silence: the host only listens from here on.
    let after = rig.wait(Duration::from_millis(300)).unwrap();
    let fault_time = rig
        .take_events()
        .into_iter()
        .find_map(|e| match e {
            RigEvent::Fault {
                code: FaultCode::Watchdog,
                time_ms,
            } => Some(time_ms),
            _ => None,
        })
        .expect("a watchdog fault is reported");
    let silence = fault_time - before_last_command.time_ms;
    // The exact 100 ms is checked on the device logic itself (device.rs); over the pty the
    // host only knows the last command's device time to within a telemetry period.
    assert!(
        (100..=160).contains(&silence),
        "stopped {silence} ms after the state before the last command"
    );
    assert_eq!(after.mode, Mode::Idle);
    assert!(after.faults().contains(&FaultCode::Watchdog));
    // Stopped means stopped: nothing moves any more.
    let later = rig.wait(Duration::from_millis(100)).unwrap();
    assert_eq!(later.q, after.q);
    assert_eq!(later.qd[0], 0.0);
    // A latched fault refuses motion until it is cleared.
    assert!(matches!(
        rig.set_mode(Mode::Follow),
        Err(RigError::Faulted(_))
    ));
    rig.clear_faults().unwrap();
    rig.set_mode(Mode::Follow).unwrap();
}

#[test]
fn emergency_stop_mid_replay_halts_and_latches() {
    let dev = SimDevice::noiseless();
    let mut rig = SerialRig::open(&dev.port).unwrap();
    let positions: Vec<JointVector> = (0..100)
        .map(|i| [0.002 * i as f64, 0.0, 0.28, 0.02 * i as f64])
        .collect();
    rig.upload_trajectory(&Trajectory::new(0.02, positions))
        .unwrap();
    rig.replay(ReplayAction::Start, 0).unwrap();
    replay_events(&mut rig, ReplayEventKind::Playing, Duration::from_secs(3));
    for _ in 0..15 {
        rig.heartbeat().unwrap();
        rig.wait(Duration::from_millis(20)).unwrap();
    }
    let moving = rig.poll().unwrap();
    assert_eq!(moving.mode, Mode::Replay);
    assert!(moving.replay_index > 5 && moving.qd[0] > 0.05, "{moving:?}");
    rig.emergency_stop().unwrap();
    let stopped = rig.wait(Duration::from_millis(30)).unwrap();
    let events = rig.take_events();
    assert!(
        events.iter().any(|e| matches!(
            e,
            RigEvent::Fault {
                code: FaultCode::EmergencyStop,
                ..
            }
        )),
        "{events:?}"
    );
    assert!(
        events.iter().any(|e| matches!(
            e,
            RigEvent::Replay {
                event: ReplayEventKind::Stopped,
                ..
            }
        )),
        "{events:?}"
    );
    assert_eq!(stopped.mode, Mode::Idle);
    rig.heartbeat().unwrap();
    let later = rig.wait(Duration::from_millis(100)).unwrap();
    assert_eq!(later.q, stopped.q, "nothing moves after an emergency stop");
    assert!(matches!(
        rig.replay(ReplayAction::Start, 0),
        Err(RigError::Faulted(_))
    ));
    rig.clear_faults().unwrap();
    rig.replay(ReplayAction::Start, 0).unwrap();
}

#[test]
fn a_port_that_is_not_a_rig_is_refused_clearly() {
    let pty = link::pty::Pty::open().unwrap();
    let err = match SerialRig::open(pty.path().to_str().unwrap()) {
        Err(e) => e,
        Ok(_) => panic!("an empty line is not a rig"),
    };
    assert!(matches!(err, RigError::NotARig { .. }), "{err}");
    assert!(err.to_string().contains("is not a rig"), "{err}");
    let err = SerialRig::open("/dev/does-not-exist").err().unwrap();
    assert!(err.to_string().contains("/dev/does-not-exist"), "{err}");
}

fn rig_cli(args: &[&str]) -> std::process::Output {
    Command::new(RIG).args(args).output().expect("running rig")
}

#[test]
fn cli_record_replay_and_bad_input() {
    let dev = SimDevice::noiseless();
    let dir = tempfile::tempdir().unwrap();
    let commands = Measurement::new(0.02, excitation(50, 0.02), vec![HOME; 50])
        .with_extra("note_col", vec![1.0; 50]);
    let cmd_path = dir.path().join("cmd.csv");
    commands.save(&cmd_path).unwrap();
    let out_path = dir.path().join("meas.csv");
    let out = rig_cli(&[
        "record",
        "--port",
        &dev.port,
        "--commands",
        cmd_path.to_str().unwrap(),
        "--out",
        out_path.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let measured = Measurement::load(&out_path).unwrap();
    assert_eq!(measured.len(), 50);
    assert_eq!(measured.times(), commands.times());
    assert!(measured.positions[49][0] != HOME[0]);

    // Replay what was measured.
    let traj_path = dir.path().join("traj.csv");
    Trajectory::from_measurement(&measured)
        .save(&traj_path)
        .unwrap();
    let out = rig_cli(&["replay", "--port", &dev.port, traj_path.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // Replay again with the roll left to the hand, recording what the joints did (the live
    // trajectory correction): nobody turns the simulated handle, so the roll stays put
    // while the other joints follow the trajectory.
    let rec_path = dir.path().join("played.csv");
    let out = rig_cli(&[
        "replay",
        "--port",
        &dev.port,
        traj_path.to_str().unwrap(),
        "--free",
        "roll",
        "--record",
        rec_path.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let played = Trajectory::load(&rec_path).unwrap();
    let traj = Trajectory::from_measurement(&measured);
    assert!((played.period - 0.01).abs() < 1e-12);
    assert!(
        (played.duration() - traj.duration()).abs() < 0.1,
        "{} vs {}",
        played.duration(),
        traj.duration()
    );
    let roll: Vec<f64> = played.positions.iter().map(|q| q[3]).collect();
    let spread = roll.iter().cloned().fold(f64::MIN, f64::max)
        - roll.iter().cloned().fold(f64::MAX, f64::min);
    assert!(spread < 1e-3, "the free roll moved by {spread} rad");
    let end = played.positions.last().unwrap();
    let goal = traj.positions.last().unwrap();
    assert!((end[0] - goal[0]).abs() < 0.02, "{end:?} vs {goal:?}");

    // A commands file with a bad cell: refused with line and column, nothing written.
    let bad = dir.path().join("bad.csv");
    let text = std::fs::read_to_string(&cmd_path).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut cells: Vec<&str> = lines[2].split(',').collect();
    cells[1] = "oops";
    lines[2] = cells.join(",");
    std::fs::write(&bad, lines.join("\n")).unwrap();
    let never = dir.path().join("never.csv");
    let out = rig_cli(&[
        "record",
        "--port",
        &dev.port,
        "--commands",
        bad.to_str().unwrap(),
        "--out",
        never.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("bad.csv:3") && stderr.contains("u_pitch"),
        "{stderr}"
    );
    assert!(!never.exists());
}
