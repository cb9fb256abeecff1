//! The device side of the link: what the rig's FPGA firmware does, run here over the twin.
//! The simulated rig (in-process or behind a pseudo-terminal) is this code; a firmware
//! engineer can read it as the reference for `PROTOCOL.md`.
//!
//! Time advances in 1 ms ticks ([`DeviceCore::tick`]); messages are handled between ticks.
//! Safety (§6) lives here as on the host: every command passes [`clamp_command`], the
//! watchdog stops all motion 100 ms after the last valid frame, and an emergency stop or any
//! fault brakes the joints and latches until the host clears it.

use std::collections::VecDeque;

use crate::protocol::*;
use twin::actuator::{ActuatorModel, MeasurementNoise, Twin};
use twin::board::HOME;
use twin::joints::{Joint, JointVector, N_JOINTS, velocity_limits};
use twin::kinematics::{CONE_HALF_ANGLE, cone_angle};
use twin::safety::{ClampReport, DEFAULT_LOOKAHEAD, clamp_command};
use twin::trajectory::Trajectory;
use twin::true_model::{default_noise, default_true_model};

/// Approach to a replay's start pose: at most this fraction of the velocity limits (§6).
pub const APPROACH_SPEED_FRACTION: f64 = 0.2;
/// Gain of the approach and of the replay's position feedback, 1/s.
const APPROACH_GAIN: f64 = 4.0;
const REPLAY_GAIN: f64 = 10.0;
/// The start pose counts as reached within this distance per joint (rad, m, rad, rad).
pub const APPROACH_TOLERANCE: JointVector = [0.004, 0.004, 0.001, 0.01];
/// Longest trajectory the device stores (10 min at 10 ms).
pub const MAX_TRAJECTORY_SAMPLES: u32 = 60_000;

/// How the simulated device is built.
#[derive(Clone, Debug)]
pub struct DeviceConfig {
    /// The "true" dynamics of the simulated rig.
    pub model: ActuatorModel,
    pub noise: Option<MeasurementNoise>,
    pub initial_pose: JointVector,
    pub telemetry_period_ms: u32,
    pub firmware: String,
}

impl Default for DeviceConfig {
    fn default() -> Self {
        DeviceConfig {
            model: default_true_model(),
            noise: Some(default_noise(1)),
            initial_pose: HOME,
            telemetry_period_ms: 10,
            firmware: format!("lapsim sim-rig {}", env!("CARGO_PKG_VERSION")),
        }
    }
}

struct RecordRun {
    period_ms: u32,
    samples: u32,
    /// Device time of sample 0, set when command 0 arrives.
    started_at: Option<u32>,
    queue: VecDeque<(u32, JointVector)>,
    /// The index the next command must have: the stream is in order, anything else is dropped.
    next_index: u32,
    current: JointVector,
}

struct Upload {
    id: u32,
    period_ms: u16,
    checksum: u32,
    data: Vec<Option<[f32; WIRE_JOINTS]>>,
}

struct Stored {
    trajectory: Trajectory,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum ReplayPhase {
    Approach,
    Play { started_at: u32 },
    Paused { elapsed_ms: u32 },
}

struct ReplayRun {
    phase: ReplayPhase,
    free_joints: u8,
}

/// The firmware state machine.
pub struct DeviceCore {
    config: DeviceConfig,
    twin: Twin,
    now_ms: u32,
    mode: Mode,
    faults: u16,
    last_frame_ms: u32,
    follow_u: JointVector,
    grip: f64,
    grip_u: f64,
    record: Option<RecordRun>,
    upload: Option<Upload>,
    stored: Option<Stored>,
    replay: Option<ReplayRun>,
    clamps: ClampReport,
    measured: JointVector,
    last_telemetry_q: JointVector,
    outbox: Vec<DeviceMessage>,
}

impl DeviceCore {
    pub fn new(config: DeviceConfig) -> Self {
        let mut twin = Twin::new(&config.model, config.initial_pose);
        if let Some(n) = &config.noise {
            twin = twin.with_noise(n);
        }
        let measured = twin.measure();
        DeviceCore {
            twin,
            now_ms: 0,
            mode: Mode::Idle,
            faults: 0,
            last_frame_ms: 0,
            follow_u: [0.0; N_JOINTS],
            grip: 0.0,
            grip_u: 0.0,
            record: None,
            upload: None,
            stored: None,
            replay: None,
            clamps: ClampReport::default(),
            measured,
            last_telemetry_q: measured,
            outbox: Vec::new(),
            config,
        }
    }

    pub fn now_ms(&self) -> u32 {
        self.now_ms
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn faults(&self) -> Vec<FaultCode> {
        FaultCode::from_bits(self.faults)
    }

    /// True joint output of the twin (for tests and the station's ground truth).
    pub fn true_pose(&self) -> JointVector {
        self.twin.output()
    }

    pub fn true_velocity(&self) -> JointVector {
        self.twin.velocity()
    }

    /// Messages produced since the last call.
    pub fn drain_outbox(&mut self) -> Vec<DeviceMessage> {
        std::mem::take(&mut self.outbox)
    }

    fn ack(&mut self, seq: u16, status: AckStatus) {
        self.outbox.push(DeviceMessage::Ack { seq, status });
    }

    fn enter_idle(&mut self) {
        if self.replay.take().is_some() {
            self.outbox.push(DeviceMessage::ReplayEvent {
                event: ReplayEventKind::Stopped,
                index: self.replay_index(),
            });
        }
        self.mode = Mode::Idle;
        self.record = None;
        self.follow_u = [0.0; N_JOINTS];
        self.grip_u = 0.0;
        self.twin.brake();
    }

    /// Latches a fault: all motion stops at once (brakes), and the host is told why.
    pub fn raise_fault(&mut self, code: FaultCode) {
        let new = self.faults & code.bit() == 0;
        self.faults |= code.bit();
        if self.mode != Mode::Idle {
            self.enter_idle();
        }
        if new {
            self.outbox.push(DeviceMessage::Fault {
                code,
                time_ms: self.now_ms,
            });
        }
    }

    /// Handles one valid frame from the host.
    pub fn handle(&mut self, seq: u16, msg: HostMessage) {
        self.last_frame_ms = self.now_ms;
        let faulted = self.faults != 0;
        match msg {
            HostMessage::Hello { .. } => self.outbox.push(DeviceMessage::HelloAck {
                version: PROTOCOL_VERSION,
                firmware: self.config.firmware.clone(),
                joints: WIRE_JOINTS as u8,
            }),
            HostMessage::Heartbeat => {}
            HostMessage::SetMode { mode: Mode::Idle } => {
                self.enter_idle();
                self.ack(seq, AckStatus::Ok);
            }
            HostMessage::SetMode { mode: Mode::Follow } => {
                if faulted {
                    self.ack(seq, AckStatus::Faulted);
                } else {
                    self.enter_idle();
                    self.mode = Mode::Follow;
                    self.ack(seq, AckStatus::Ok);
                }
            }
            HostMessage::SetMode { .. } => self.ack(seq, AckStatus::BadArgument),
            HostMessage::Velocity { u } => {
                if self.mode == Mode::Follow {
                    self.follow_u = std::array::from_fn(|j| u[j] as f64);
                    self.grip_u = u[N_JOINTS] as f64;
                }
            }
            HostMessage::RecordStart { period_ms, samples } => {
                if faulted {
                    self.ack(seq, AckStatus::Faulted);
                } else if period_ms == 0 || samples == 0 {
                    self.ack(seq, AckStatus::BadArgument);
                } else {
                    self.enter_idle();
                    self.mode = Mode::Record;
                    self.record = Some(RecordRun {
                        period_ms: period_ms as u32,
                        samples,
                        started_at: None,
                        queue: VecDeque::new(),
                        next_index: 0,
                        current: [0.0; N_JOINTS],
                    });
                    self.ack(seq, AckStatus::Ok);
                }
            }
            HostMessage::RecordCommand { index, u } => {
                let now = self.now_ms;
                if let Some(run) = &mut self.record {
                    if index == run.next_index && index < run.samples {
                        run.next_index += 1;
                        run.queue
                            .push_back((index, std::array::from_fn(|j| u[j] as f64)));
                        if index == 0 && run.started_at.is_none() {
                            run.started_at = Some(now);
                        }
                    }
                }
            }
            HostMessage::TrajectoryBegin {
                id,
                samples,
                period_ms,
                checksum,
            } => {
                if samples == 0 || samples > MAX_TRAJECTORY_SAMPLES || period_ms == 0 {
                    self.ack(seq, AckStatus::BadArgument);
                } else {
                    self.upload = Some(Upload {
                        id,
                        period_ms,
                        checksum,
                        data: vec![None; samples as usize],
                    });
                    self.ack(seq, AckStatus::Ok);
                }
            }
            HostMessage::TrajectoryChunk {
                id,
                first,
                positions,
            } => {
                let status = match &mut self.upload {
                    Some(up)
                        if up.id == id && (first as usize + positions.len()) <= up.data.len() =>
                    {
                        for (k, p) in positions.into_iter().enumerate() {
                            up.data[first as usize + k] = Some(p);
                        }
                        AckStatus::Ok
                    }
                    _ => AckStatus::BadArgument,
                };
                self.ack(seq, status);
            }
            HostMessage::TrajectoryCommit { id } => {
                let status = match self.upload.take() {
                    Some(up) if up.id == id => {
                        match up.data.iter().copied().collect::<Option<Vec<_>>>() {
                            Some(samples) if trajectory_checksum(&samples) == up.checksum => {
                                let positions = samples
                                    .iter()
                                    .map(|s| std::array::from_fn(|j| s[j] as f64))
                                    .collect();
                                self.stored = Some(Stored {
                                    trajectory: Trajectory::new(
                                        up.period_ms as f64 / 1000.0,
                                        positions,
                                    ),
                                });
                                AckStatus::Ok
                            }
                            Some(_) => AckStatus::ChecksumMismatch,
                            None => AckStatus::BadArgument,
                        }
                    }
                    _ => AckStatus::BadArgument,
                };
                self.ack(seq, status);
            }
            HostMessage::Replay {
                action,
                free_joints,
            } => {
                let status = match action {
                    ReplayAction::Start if faulted => AckStatus::Faulted,
                    ReplayAction::Start if self.stored.is_none() => AckStatus::NoTrajectory,
                    ReplayAction::Start => {
                        self.enter_idle();
                        self.mode = Mode::Replay;
                        self.replay = Some(ReplayRun {
                            phase: ReplayPhase::Approach,
                            free_joints,
                        });
                        self.outbox.push(DeviceMessage::ReplayEvent {
                            event: ReplayEventKind::Approaching,
                            index: 0,
                        });
                        AckStatus::Ok
                    }
                    _ if self.replay.is_none() => AckStatus::WrongMode,
                    ReplayAction::Pause => {
                        let now = self.now_ms;
                        let run = self.replay.as_mut().expect("checked");
                        if let ReplayPhase::Play { started_at } = run.phase {
                            run.phase = ReplayPhase::Paused {
                                elapsed_ms: now - started_at,
                            };
                        }
                        let index = self.replay_index();
                        self.outbox.push(DeviceMessage::ReplayEvent {
                            event: ReplayEventKind::Paused,
                            index,
                        });
                        AckStatus::Ok
                    }
                    ReplayAction::Resume => {
                        let now = self.now_ms;
                        let run = self.replay.as_mut().expect("checked");
                        if let ReplayPhase::Paused { elapsed_ms } = run.phase {
                            run.phase = ReplayPhase::Play {
                                started_at: now - elapsed_ms,
                            };
                        }
                        let index = self.replay_index();
                        self.outbox.push(DeviceMessage::ReplayEvent {
                            event: ReplayEventKind::Playing,
                            index,
                        });
                        AckStatus::Ok
                    }
                    ReplayAction::Stop => {
                        self.enter_idle();
                        AckStatus::Ok
                    }
                };
                self.ack(seq, status);
            }
            HostMessage::EmergencyStop => {
                self.raise_fault(FaultCode::EmergencyStop);
                self.ack(seq, AckStatus::Ok);
            }
            HostMessage::ClearFaults => {
                self.faults = 0;
                self.ack(seq, AckStatus::Ok);
            }
        }
    }

    fn replay_index(&self) -> u32 {
        let (Some(run), Some(stored)) = (&self.replay, &self.stored) else {
            return 0;
        };
        let elapsed = match run.phase {
            ReplayPhase::Approach => 0,
            ReplayPhase::Play { started_at } => self.now_ms - started_at,
            ReplayPhase::Paused { elapsed_ms } => elapsed_ms,
        };
        ((elapsed as f64 / 1000.0) / stored.trajectory.period).floor() as u32
    }

    /// The replay's command at this tick, or `None` when it has ended.
    fn replay_command(&mut self) -> Option<JointVector> {
        let now = self.now_ms;
        let q = self.measured;
        let run = self.replay.as_mut()?;
        let traj = &self.stored.as_ref()?.trajectory;
        let free = |j: usize| run.free_joints & (1 << j) != 0;
        let limits = velocity_limits();
        match run.phase {
            ReplayPhase::Approach => {
                let start = traj.positions[0];
                let reached = (0..N_JOINTS)
                    .all(|j| free(j) || (start[j] - q[j]).abs() <= APPROACH_TOLERANCE[j]);
                if reached {
                    run.phase = ReplayPhase::Play { started_at: now };
                    self.outbox.push(DeviceMessage::ReplayEvent {
                        event: ReplayEventKind::Playing,
                        index: 0,
                    });
                    return Some([0.0; N_JOINTS]);
                }
                Some(std::array::from_fn(|j| {
                    let cap = APPROACH_SPEED_FRACTION * limits[j];
                    if free(j) {
                        0.0
                    } else {
                        (APPROACH_GAIN * (start[j] - q[j])).clamp(-cap, cap)
                    }
                }))
            }
            ReplayPhase::Paused { .. } => Some([0.0; N_JOINTS]),
            ReplayPhase::Play { started_at } => {
                let t = (now - started_at) as f64 / 1000.0;
                if t > traj.duration() {
                    return None;
                }
                let (q_ref, qd_ref) = (traj.sample(t), traj.velocity(t));
                Some(std::array::from_fn(|j| {
                    if free(j) {
                        0.0
                    } else {
                        qd_ref[j] + REPLAY_GAIN * (q_ref[j] - q[j])
                    }
                }))
            }
        }
    }

    /// Advances the device by 1 ms: sample, decide the command, enforce the limits, step.
    pub fn tick(&mut self) {
        self.measured = self.twin.measure();
        if self.mode != Mode::Idle && self.now_ms.wrapping_sub(self.last_frame_ms) >= WATCHDOG_MS {
            self.raise_fault(FaultCode::Watchdog);
        }
        if self.mode != Mode::Idle && self.outside_workspace() {
            self.raise_fault(FaultCode::LimitViolation);
        }
        let command = match self.mode {
            Mode::Idle => None,
            Mode::Follow => Some(self.follow_u),
            Mode::Record => self.record_command(),
            Mode::Replay => match self.replay_command() {
                Some(u) => Some(u),
                None => {
                    let index = self.replay_index();
                    self.replay = None;
                    self.outbox.push(DeviceMessage::ReplayEvent {
                        event: ReplayEventKind::Finished,
                        index,
                    });
                    self.enter_idle();
                    None
                }
            },
        };
        if let Some(u) = command {
            let (u, report) = clamp_command(&self.measured, &u, DEFAULT_LOOKAHEAD);
            self.clamps.merge(&report);
            self.twin.advance(&u, 1);
            self.grip = (self.grip + 0.001 * self.grip_u.clamp(-2.0, 2.0)).clamp(0.0, 1.0);
        }
        self.now_ms += 1;
        if self.now_ms % self.config.telemetry_period_ms == 0 {
            self.send_telemetry();
        }
    }

    fn outside_workspace(&self) -> bool {
        // The limiter keeps the joints inside; this catches what it cannot (a drive pushed
        // by hand, a model far off), with a margin so that noise never trips it.
        let q = &self.measured;
        let range_margin = [0.02, 0.02, 0.005, 0.05];
        let out_of_range = Joint::ALL.into_iter().any(|j| {
            let (lo, hi) = j.range();
            q[j.index()] < lo - range_margin[j.index()]
                || q[j.index()] > hi + range_margin[j.index()]
        });
        out_of_range || cone_angle(q[0], q[1]) > CONE_HALF_ANGLE + 0.02
    }

    fn record_command(&mut self) -> Option<JointVector> {
        let now = self.now_ms;
        let run = self.record.as_mut()?;
        let started_at = run.started_at?;
        let elapsed = now - started_at;
        if elapsed % run.period_ms == 0 {
            let index = elapsed / run.period_ms;
            if index >= run.samples {
                self.enter_idle();
                return None;
            }
            let q = self.measured;
            self.outbox.push(DeviceMessage::RecordSample {
                index,
                q: std::array::from_fn(|j| q[j] as f32),
            });
            match run.queue.pop_front() {
                Some((i, u)) if i == index => run.current = u,
                _ => {
                    self.raise_fault(FaultCode::RecordUnderrun);
                    return None;
                }
            }
        }
        Some(run.current)
    }

    fn send_telemetry(&mut self) {
        let period = self.config.telemetry_period_ms as f64 / 1000.0;
        let q = self.measured;
        let qd: JointVector = std::array::from_fn(|j| (q[j] - self.last_telemetry_q[j]) / period);
        self.last_telemetry_q = q;
        let wire = |v: &JointVector, grip: f64| -> [f32; WIRE_JOINTS] {
            std::array::from_fn(|j| {
                if j < N_JOINTS {
                    v[j] as f32
                } else {
                    grip as f32
                }
            })
        };
        self.outbox.push(DeviceMessage::Telemetry(Telemetry {
            time_ms: self.now_ms,
            mode: self.mode,
            faults: self.faults,
            clamps: self.clamps.bits(),
            replay_index: self.replay_index(),
            q: wire(&q, self.grip),
            qd: wire(&qd, self.grip_u),
        }));
        self.clamps = ClampReport::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn device() -> DeviceCore {
        DeviceCore::new(DeviceConfig {
            noise: None,
            ..DeviceConfig::default()
        })
    }

    /// Uploads `samples` (with the given checksum) and asks for a replay.
    fn upload_and_replay(d: &mut DeviceCore, samples: Vec<[f32; WIRE_JOINTS]>, checksum: u32) {
        let n = samples.len() as u32;
        d.handle(
            1,
            HostMessage::TrajectoryBegin {
                id: 9,
                samples: n,
                period_ms: 20,
                checksum,
            },
        );
        d.handle(
            2,
            HostMessage::TrajectoryChunk {
                id: 9,
                first: 0,
                positions: samples,
            },
        );
        d.handle(3, HostMessage::TrajectoryCommit { id: 9 });
        d.handle(
            4,
            HostMessage::Replay {
                action: ReplayAction::Start,
                free_joints: 0,
            },
        );
    }

    fn faults_in(outbox: &[DeviceMessage]) -> Vec<(FaultCode, u32)> {
        outbox
            .iter()
            .filter_map(|m| match m {
                DeviceMessage::Fault { code, time_ms } => Some((*code, *time_ms)),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn the_watchdog_stops_everything_exactly_100_ms_after_the_last_frame() {
        let mut d = device();
        d.handle(1, HostMessage::SetMode { mode: Mode::Follow });
        d.handle(
            2,
            HostMessage::Velocity {
                u: [0.3, 0.0, 0.0, 0.0, 0.0],
            },
        );
        for ms in 0..250 {
            if ms % 50 == 0 {
                d.handle(3, HostMessage::Heartbeat);
            }
            d.tick();
        }
        d.handle(3, HostMessage::Heartbeat);
        let last_frame = d.now_ms();
        let mut outbox = d.drain_outbox();
        // Ticks cover [t, t+1 ms): 100 of them take the device to the 100 ms mark, still moving.
        for _ in 0..100 {
            d.tick();
        }
        outbox.extend(d.drain_outbox());
        assert!(
            faults_in(&outbox).is_empty(),
            "less than 100 ms of silence is allowed"
        );
        assert!(d.true_velocity()[0] > 0.2);
        d.tick();
        assert_eq!(
            faults_in(&d.drain_outbox()),
            vec![(FaultCode::Watchdog, last_frame + WATCHDOG_MS)]
        );
        assert_eq!(d.mode(), Mode::Idle);
        assert_eq!(d.true_velocity(), [0.0; 4], "braked at once");
        let held = d.true_pose();
        for _ in 0..500 {
            d.tick();
        }
        assert_eq!(
            d.true_pose(),
            held,
            "nothing moves while the fault is latched (gravity included)"
        );
        d.handle(4, HostMessage::SetMode { mode: Mode::Follow });
        assert!(d.drain_outbox().contains(&DeviceMessage::Ack {
            seq: 4,
            status: AckStatus::Faulted
        }));
    }

    #[test]
    fn the_approach_never_exceeds_a_fifth_of_the_velocity_limits() {
        let mut d = device();
        let start: [f32; WIRE_JOINTS] = [0.3, -0.25, 0.35, 2.0, 0.0];
        upload_and_replay(
            &mut d,
            vec![start, start],
            trajectory_checksum(&[start, start]),
        );
        assert!(
            d.drain_outbox()
                .iter()
                .filter(|m| matches!(
                    m,
                    DeviceMessage::Ack {
                        status: AckStatus::Ok,
                        ..
                    }
                ))
                .count()
                == 4
        );
        let limits = velocity_limits();
        let mut playing_at = None;
        for ms in 0..20_000 {
            if ms % 50 == 0 {
                d.handle(5, HostMessage::Heartbeat);
            }
            d.tick();
            let w = d.true_velocity();
            for j in 0..N_JOINTS {
                assert!(
                    w[j].abs() <= APPROACH_SPEED_FRACTION * limits[j] * 1.0001,
                    "joint {j} at {} after {ms} ms",
                    w[j]
                );
            }
            if d.drain_outbox().iter().any(|m| {
                matches!(
                    m,
                    DeviceMessage::ReplayEvent {
                        event: ReplayEventKind::Playing,
                        ..
                    }
                )
            }) {
                playing_at = Some(ms);
                break;
            }
        }
        // Roll has the farthest to go: 2 rad at 0.5 rad/s is at least 4 s.
        assert!(playing_at.expect("reached the start pose") >= 4000);
    }

    #[test]
    fn a_corrupt_upload_is_refused_and_nothing_is_stored() {
        let mut d = device();
        let p: [f32; WIRE_JOINTS] = [0.0, 0.0, 0.28, 0.0, 0.0];
        upload_and_replay(&mut d, vec![p, p], 12345);
        let acks: Vec<AckStatus> = d
            .drain_outbox()
            .into_iter()
            .filter_map(|m| match m {
                DeviceMessage::Ack { status, .. } => Some(status),
                _ => None,
            })
            .collect();
        assert_eq!(
            acks,
            [
                AckStatus::Ok,
                AckStatus::Ok,
                AckStatus::ChecksumMismatch,
                AckStatus::NoTrajectory
            ]
        );
    }
}
