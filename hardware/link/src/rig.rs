//! The host side of the link, behind the [`Rig`] trait.
//!
//! One protocol client, [`RigClient`], over two transports: [`SerialTransport`] (a real
//! serial port, or the pseudo-terminal of `rig sim-device`) and [`InProcessTransport`] (the
//! device firmware logic run in this process on the twin). So the simulated rig and the
//! serial rig share every line of host code: handshake, uploads, recording, safety.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use crate::device::{DeviceConfig, DeviceCore};
use crate::protocol::*;
use twin::actuator::period_steps;
use twin::joints::{JointVector, N_JOINTS};
use twin::measurement::Measurement;
use twin::safety::{ClampReport, clamp_command, clamp_velocity};
use twin::trajectory::Trajectory;

/// How long a request waits for its acknowledgement.
const ACK_TIMEOUT: Duration = Duration::from_millis(500);
/// The handshake is tried this often before the port is declared not a rig.
const HELLO_TRIES: usize = 3;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RigError {
    #[error("serial port {port}: {message}")]
    Port { port: String, message: String },
    #[error(
        "{port} is not a rig: no protocol answer to the handshake ({rejected} blocks of other data received)"
    )]
    NotARig { port: String, rejected: u64 },
    #[error(
        "the rig speaks protocol version {device}, this program version {host}; update the firmware or the station"
    )]
    VersionMismatch { device: u16, host: u16 },
    #[error("the rig refused {what}: {status:?}")]
    Rejected { what: String, status: AckStatus },
    #[error("no answer from the rig to {0} (link lost?)")]
    Timeout(String),
    #[error("the rig is disconnected")]
    Disconnected,
    #[error("the rig stopped: {}", .0.iter().map(|f| f.describe()).collect::<Vec<_>>().join("; "))]
    Faulted(Vec<FaultCode>),
    #[error("interrupted")]
    Interrupted,
    #[error("{0}")]
    InvalidArgument(String),
}

/// Moves messages between host and device.
pub trait Transport: Send {
    /// Sends one message with sequence number `seq`.
    fn send(&mut self, seq: u16, msg: &HostMessage) -> Result<(), RigError>;
    /// Returns the messages that arrived, waiting up to `timeout` for the first one.
    fn receive(&mut self, timeout: Duration) -> Result<Vec<DeviceMessage>, RigError>;
    /// Lets `duration` pass on the link's clock and returns every message that arrived.
    fn sleep(&mut self, duration: Duration) -> Result<Vec<DeviceMessage>, RigError> {
        let deadline = Instant::now() + duration;
        let mut out = Vec::new();
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            out.extend(self.receive(left.min(Duration::from_millis(5)))?);
            if left.is_zero() {
                return Ok(out);
            }
        }
    }
    /// Delimited blocks received that were not valid frames.
    fn rejected_frames(&self) -> u64;
    /// Human-readable name ("/dev/ttyUSB0", "simulated").
    fn name(&self) -> String;
}

/// How the in-process device's clock runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SimClock {
    /// Device time follows the wall clock, as on the real rig (the station).
    RealTime,
    /// Device time advances only while the host waits: fast and deterministic (tests, batch).
    Virtual,
}

/// The device firmware run in this process.
pub struct InProcessTransport {
    device: DeviceCore,
    clock: SimClock,
    start: Instant,
    inbox: VecDeque<DeviceMessage>,
}

impl InProcessTransport {
    pub fn new(config: DeviceConfig, clock: SimClock) -> Self {
        InProcessTransport {
            device: DeviceCore::new(config),
            clock,
            start: Instant::now(),
            inbox: VecDeque::new(),
        }
    }

    /// The simulated device itself (ground truth for tests and the station).
    pub fn device(&self) -> &DeviceCore {
        &self.device
    }

    fn collect(&mut self) {
        self.inbox.extend(self.device.drain_outbox());
    }

    fn catch_up(&mut self) {
        if self.clock == SimClock::RealTime {
            let target = self.start.elapsed().as_millis() as u32;
            while self.device.now_ms() < target {
                self.device.tick();
            }
            self.collect();
        }
    }

    /// Advances virtual time by `ms` (no effect on a real-time clock).
    pub fn advance_ms(&mut self, ms: u32) {
        if self.clock == SimClock::Virtual {
            for _ in 0..ms {
                self.device.tick();
            }
            self.collect();
        }
    }
}

impl Transport for InProcessTransport {
    fn send(&mut self, seq: u16, msg: &HostMessage) -> Result<(), RigError> {
        self.catch_up();
        self.device.handle(seq, msg.clone());
        self.collect();
        Ok(())
    }

    fn receive(&mut self, timeout: Duration) -> Result<Vec<DeviceMessage>, RigError> {
        let deadline_ms = timeout.as_millis() as u32;
        match self.clock {
            SimClock::RealTime => {
                let until = Instant::now() + timeout;
                loop {
                    self.catch_up();
                    if !self.inbox.is_empty() || Instant::now() >= until {
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
            SimClock::Virtual => {
                let mut waited = 0;
                while self.inbox.is_empty() && waited < deadline_ms {
                    self.device.tick();
                    self.collect();
                    waited += 1;
                }
            }
        }
        Ok(self.inbox.drain(..).collect())
    }

    fn sleep(&mut self, duration: Duration) -> Result<Vec<DeviceMessage>, RigError> {
        match self.clock {
            SimClock::Virtual => {
                self.advance_ms(duration.as_millis() as u32);
                Ok(self.inbox.drain(..).collect())
            }
            SimClock::RealTime => {
                std::thread::sleep(duration);
                self.catch_up();
                Ok(self.inbox.drain(..).collect())
            }
        }
    }

    fn rejected_frames(&self) -> u64 {
        0
    }

    fn name(&self) -> String {
        "simulated rig (in-process)".into()
    }
}

/// What the host saw of the line.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkStats {
    pub decode: DecodeStats,
    /// Device frames that never arrived, from gaps in their sequence numbers.
    pub frames_lost: u64,
}

/// A serial port, with a reader thread decoding frames as they arrive.
pub struct SerialTransport {
    port_name: String,
    writer: Box<dyn serialport::SerialPort>,
    frames: mpsc::Receiver<Result<DeviceMessage, RigError>>,
    stats: std::sync::Arc<std::sync::Mutex<LinkStats>>,
    stop: std::sync::Arc<AtomicBool>,
    reader: Option<std::thread::JoinHandle<()>>,
}

impl SerialTransport {
    pub fn open(port: &str) -> Result<Self, RigError> {
        let err = |e: serialport::Error| RigError::Port {
            port: port.to_string(),
            message: e.to_string(),
        };
        let writer = serialport::new(port, 921_600)
            .timeout(Duration::from_millis(20))
            .open()
            .map_err(err)?;
        let mut reader_port = writer.try_clone().map_err(err)?;
        let (tx, frames) = mpsc::channel();
        let stats = std::sync::Arc::new(std::sync::Mutex::new(LinkStats::default()));
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let (stats2, stop2, name) = (stats.clone(), stop.clone(), port.to_string());
        let reader = std::thread::Builder::new()
            .name("rig-serial-reader".into())
            .spawn(move || {
                let mut decoder = FrameDecoder::<DeviceMessage>::new();
                let mut last_seq: Option<u16> = None;
                let mut buf = [0u8; 4096];
                while !stop2.load(Ordering::Relaxed) {
                    match reader_port.read(&mut buf) {
                        Ok(0) => continue,
                        Ok(n) => {
                            let mut lost = 0;
                            decoder.feed(&buf[..n], |r| {
                                if let Ok(f) = r {
                                    // The device numbers its frames: a gap is frames lost on the line.
                                    if let Some(prev) = last_seq {
                                        lost += f.seq.wrapping_sub(prev).wrapping_sub(1) as u64;
                                    }
                                    last_seq = Some(f.seq);
                                    let _ = tx.send(Ok(f.msg));
                                }
                            });
                            let mut stats = stats2.lock().expect("stats");
                            stats.decode = decoder.stats;
                            stats.frames_lost += lost;
                        }
                        Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        Err(e) => {
                            let _ = tx.send(Err(RigError::Port {
                                port: name.clone(),
                                message: e.to_string(),
                            }));
                            break;
                        }
                    }
                }
            })
            .map_err(|e| RigError::Port {
                port: port.to_string(),
                message: e.to_string(),
            })?;
        Ok(SerialTransport {
            port_name: port.to_string(),
            writer,
            frames,
            stats,
            stop,
            reader: Some(reader),
        })
    }

    /// Health of the line: frames decoded, rejected, and lost (gaps in the device's numbering).
    pub fn link_stats(&self) -> LinkStats {
        *self.stats.lock().expect("stats")
    }
}

impl Drop for SerialTransport {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
    }
}

impl Transport for SerialTransport {
    fn send(&mut self, seq: u16, msg: &HostMessage) -> Result<(), RigError> {
        use std::io::Write;
        self.writer
            .write_all(&encode_frame(seq, msg))
            .and_then(|_| self.writer.flush())
            .map_err(|e| RigError::Port {
                port: self.port_name.clone(),
                message: e.to_string(),
            })
    }

    fn receive(&mut self, timeout: Duration) -> Result<Vec<DeviceMessage>, RigError> {
        let mut out = Vec::new();
        match self.frames.recv_timeout(timeout) {
            Ok(m) => out.push(m?),
            Err(mpsc::RecvTimeoutError::Timeout) => return Ok(out),
            Err(mpsc::RecvTimeoutError::Disconnected) => return Err(RigError::Disconnected),
        }
        while let Ok(m) = self.frames.try_recv() {
            out.push(m?);
        }
        Ok(out)
    }

    fn rejected_frames(&self) -> u64 {
        self.link_stats().decode.rejected()
    }

    fn name(&self) -> String {
        self.port_name.clone()
    }
}

/// What the rig reported last.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigState {
    pub time_ms: u32,
    pub mode: Mode,
    pub faults: u16,
    /// Clamps the device applied since its previous telemetry.
    pub device_clamps: ClampReport,
    pub replay_index: u32,
    pub q: JointVector,
    pub qd: JointVector,
    pub grip: f64,
}

impl RigState {
    pub fn faults(&self) -> Vec<FaultCode> {
        FaultCode::from_bits(self.faults)
    }

    fn from_telemetry(t: &Telemetry) -> Self {
        RigState {
            time_ms: t.time_ms,
            mode: t.mode,
            faults: t.faults,
            device_clamps: ClampReport::from_bits(t.clamps),
            replay_index: t.replay_index,
            q: std::array::from_fn(|j| t.q[j] as f64),
            qd: std::array::from_fn(|j| t.qd[j] as f64),
            grip: t.q[N_JOINTS] as f64,
        }
    }
}

/// Things that happened on the rig, in order.
#[derive(Clone, Debug, PartialEq)]
pub enum RigEvent {
    Fault { code: FaultCode, time_ms: u32 },
    Replay { event: ReplayEventKind, index: u32 },
}

#[derive(Clone, Debug, PartialEq)]
pub struct RigInfo {
    pub link: String,
    pub firmware: String,
    pub protocol_version: u16,
}

/// How many unread telemetry samples a client keeps (10 s at 100 Hz).
pub const TELEMETRY_QUEUE: usize = 1000;

/// The serial ports present (names to pass to [`SerialRig::open`]).
pub fn serial_ports() -> Result<Vec<String>, RigError> {
    serialport::available_ports()
        .map(|ports| ports.into_iter().map(|p| p.port_name).collect())
        .map_err(|e| RigError::Port {
            port: "(listing ports)".into(),
            message: e.to_string(),
        })
}

/// What the station and the tools need from a rig.
pub trait Rig: Send {
    fn info(&self) -> &RigInfo;
    /// Reads what has arrived (without waiting) and returns the latest state.
    fn poll(&mut self) -> Result<RigState, RigError>;
    /// Every telemetry sample received since the last call, in order (at most the last
    /// [`TELEMETRY_QUEUE`]): what a recorder writes, so no sample is skipped when the caller
    /// polls less often than the rig reports.
    fn take_telemetry(&mut self) -> Vec<RigState>;
    /// Events since the last call.
    fn take_events(&mut self) -> Vec<RigEvent>;
    /// Keeps the device's watchdog fed; the control loop calls it every cycle.
    fn heartbeat(&mut self) -> Result<(), RigError>;
    fn set_mode(&mut self, mode: Mode) -> Result<(), RigError>;
    /// Streams one velocity command (follow mode), clamped host-side first; returns the clamp.
    fn command_velocity(&mut self, u: JointVector) -> Result<ClampReport, RigError>;
    fn upload_trajectory(&mut self, trajectory: &Trajectory) -> Result<(), RigError>;
    /// `free_joints`: bit j set leaves joint j to the hand (the expert's handle, §III-E).
    fn replay(&mut self, action: ReplayAction, free_joints: u8) -> Result<(), RigError>;
    fn emergency_stop(&mut self) -> Result<(), RigError>;
    fn clear_faults(&mut self) -> Result<(), RigError>;
    /// Plays `commands` on the device's own sample grid and returns what it measured.
    fn record(
        &mut self,
        commands: &[JointVector],
        period: f64,
        cancel: &AtomicBool,
        progress: &mut dyn FnMut(usize),
    ) -> Result<Measurement, RigError>;
    /// Lets `duration` pass on the rig's clock (sending nothing), then returns the latest state.
    fn wait(&mut self, duration: Duration) -> Result<RigState, RigError>;
}

/// The protocol client: one implementation of [`Rig`] for any [`Transport`].
pub struct RigClient<T: Transport> {
    transport: T,
    info: RigInfo,
    seq: u16,
    latest: Option<RigState>,
    telemetry: std::collections::VecDeque<RigState>,
    events: Vec<RigEvent>,
    acks: HashMap<u16, AckStatus>,
    record_samples: VecDeque<(u32, [f32; N_JOINTS])>,
    next_upload_id: u32,
}

/// The serial rig: a real rig or `rig sim-device` at the end of a serial line.
pub type SerialRig = RigClient<SerialTransport>;
/// The simulated rig: the device firmware and twin in this process.
pub type SimulatedRig = RigClient<InProcessTransport>;

impl SerialRig {
    pub fn open(port: &str) -> Result<Self, RigError> {
        RigClient::connect(SerialTransport::open(port)?)
    }
}

impl SimulatedRig {
    pub fn simulated(config: DeviceConfig, clock: SimClock) -> Result<Self, RigError> {
        RigClient::connect(InProcessTransport::new(config, clock))
    }
}

impl<T: Transport> RigClient<T> {
    /// Opens the link with the versioned handshake.
    pub fn connect(transport: T) -> Result<Self, RigError> {
        let mut client = RigClient {
            info: RigInfo {
                link: transport.name(),
                firmware: String::new(),
                protocol_version: 0,
            },
            transport,
            seq: 0,
            latest: None,
            telemetry: std::collections::VecDeque::new(),
            events: Vec::new(),
            acks: HashMap::new(),
            record_samples: VecDeque::new(),
            next_upload_id: 1,
        };
        for _ in 0..HELLO_TRIES {
            client.send(HostMessage::Hello {
                version: PROTOCOL_VERSION,
            })?;
            let deadline = Instant::now() + ACK_TIMEOUT;
            while Instant::now() < deadline {
                for msg in client.transport.receive(Duration::from_millis(20))? {
                    if let DeviceMessage::HelloAck {
                        version, firmware, ..
                    } = &msg
                    {
                        if *version != PROTOCOL_VERSION {
                            return Err(RigError::VersionMismatch {
                                device: *version,
                                host: PROTOCOL_VERSION,
                            });
                        }
                        client.info.firmware = firmware.clone();
                        client.info.protocol_version = *version;
                    }
                    client.dispatch(msg);
                }
                if client.info.protocol_version != 0 {
                    // Wait for a first telemetry so that poll() has a state to give.
                    client.wait_for(|c| c.latest.is_some(), "telemetry")?;
                    return Ok(client);
                }
            }
        }
        Err(RigError::NotARig {
            port: client.transport.name(),
            rejected: client.transport.rejected_frames(),
        })
    }

    pub fn transport(&self) -> &T {
        &self.transport
    }

    pub fn transport_mut(&mut self) -> &mut T {
        &mut self.transport
    }

    fn send(&mut self, msg: HostMessage) -> Result<u16, RigError> {
        self.seq = self.seq.wrapping_add(1);
        self.transport.send(self.seq, &msg)?;
        Ok(self.seq)
    }

    fn dispatch(&mut self, msg: DeviceMessage) {
        match msg {
            DeviceMessage::HelloAck { .. } => {}
            DeviceMessage::Ack { seq, status } => {
                self.acks.insert(seq, status);
            }
            DeviceMessage::Telemetry(t) => {
                let state = RigState::from_telemetry(&t);
                self.latest = Some(state);
                if self.telemetry.len() == TELEMETRY_QUEUE {
                    self.telemetry.pop_front();
                }
                self.telemetry.push_back(state);
            }
            DeviceMessage::Fault { code, time_ms } => {
                self.events.push(RigEvent::Fault { code, time_ms })
            }
            DeviceMessage::RecordSample { index, q } => self.record_samples.push_back((index, q)),
            DeviceMessage::ReplayEvent { event, index } => {
                self.events.push(RigEvent::Replay { event, index })
            }
        }
    }

    /// Dispatches what arrives within `timeout`; returns how many messages came.
    fn pump(&mut self, timeout: Duration) -> Result<usize, RigError> {
        let messages = self.transport.receive(timeout)?;
        let n = messages.len();
        for msg in messages {
            self.dispatch(msg);
        }
        Ok(n)
    }

    fn wait_for(
        &mut self,
        mut done: impl FnMut(&Self) -> bool,
        what: &str,
    ) -> Result<(), RigError> {
        let deadline = Instant::now() + ACK_TIMEOUT;
        while !done(self) {
            if Instant::now() >= deadline {
                return Err(RigError::Timeout(what.to_string()));
            }
            self.pump(Duration::from_millis(10))?;
        }
        Ok(())
    }

    /// Sends a message the device acknowledges and waits for the acknowledgement.
    fn request(&mut self, msg: HostMessage, what: &str) -> Result<(), RigError> {
        let seq = self.send(msg)?;
        self.wait_for(|c| c.acks.contains_key(&seq), what)?;
        match self.acks.remove(&seq).expect("waited for it") {
            AckStatus::Ok => Ok(()),
            AckStatus::Faulted => Err(RigError::Faulted(
                self.latest.map(|s| s.faults()).unwrap_or_default(),
            )),
            status => Err(RigError::Rejected {
                what: what.to_string(),
                status,
            }),
        }
    }

    fn state(&self) -> Result<RigState, RigError> {
        self.latest.ok_or(RigError::Timeout("telemetry".into()))
    }
}

impl<T: Transport> Rig for RigClient<T> {
    fn info(&self) -> &RigInfo {
        &self.info
    }

    fn poll(&mut self) -> Result<RigState, RigError> {
        self.pump(Duration::ZERO)?;
        self.state()
    }

    fn take_telemetry(&mut self) -> Vec<RigState> {
        self.telemetry.drain(..).collect()
    }

    fn wait(&mut self, duration: Duration) -> Result<RigState, RigError> {
        for msg in self.transport.sleep(duration)? {
            self.dispatch(msg);
        }
        self.state()
    }

    fn take_events(&mut self) -> Vec<RigEvent> {
        std::mem::take(&mut self.events)
    }

    fn heartbeat(&mut self) -> Result<(), RigError> {
        self.send(HostMessage::Heartbeat)?;
        self.pump(Duration::ZERO).map(|_| ())
    }

    fn set_mode(&mut self, mode: Mode) -> Result<(), RigError> {
        if !matches!(mode, Mode::Idle | Mode::Follow) {
            return Err(RigError::InvalidArgument(format!(
                "mode {} is entered with replay() or record(), not set_mode()",
                mode.name()
            )));
        }
        self.request(
            HostMessage::SetMode { mode },
            &format!("mode {}", mode.name()),
        )
    }

    fn command_velocity(&mut self, u: JointVector) -> Result<ClampReport, RigError> {
        let q = self.state()?.q;
        // Look ahead by the watchdog period: a command may stay in force that long.
        let (u, report) = clamp_command(&q, &u, WATCHDOG_MS as f64 / 1000.0);
        let mut wire = [0f32; WIRE_JOINTS];
        for j in 0..N_JOINTS {
            wire[j] = u[j] as f32;
        }
        self.send(HostMessage::Velocity { u: wire })?;
        self.pump(Duration::ZERO)?;
        Ok(report)
    }

    fn upload_trajectory(&mut self, trajectory: &Trajectory) -> Result<(), RigError> {
        let period_ms = period_steps(trajectory.period).map_err(RigError::InvalidArgument)?;
        if trajectory.is_empty()
            || trajectory.len() > crate::device::MAX_TRAJECTORY_SAMPLES as usize
        {
            return Err(RigError::InvalidArgument(format!(
                "a trajectory needs 1..=60000 samples, got {}",
                trajectory.len()
            )));
        }
        if let Some((i, q)) = trajectory
            .positions
            .iter()
            .enumerate()
            .find(|(_, q)| !twin::kinematics::in_workspace(q))
        {
            return Err(RigError::InvalidArgument(format!(
                "sample {i} ({q:?}) is outside the workspace"
            )));
        }
        let samples: Vec<[f32; WIRE_JOINTS]> = trajectory
            .positions
            .iter()
            .map(|q| std::array::from_fn(|j| if j < N_JOINTS { q[j] as f32 } else { 0.0 }))
            .collect();
        let id = self.next_upload_id;
        self.next_upload_id += 1;
        self.request(
            HostMessage::TrajectoryBegin {
                id,
                samples: samples.len() as u32,
                period_ms: period_ms as u16,
                checksum: trajectory_checksum(&samples),
            },
            "trajectory upload",
        )?;
        for (k, chunk) in samples.chunks(CHUNK_SAMPLES).enumerate() {
            let first = (k * CHUNK_SAMPLES) as u32;
            self.request(
                HostMessage::TrajectoryChunk {
                    id,
                    first,
                    positions: chunk.to_vec(),
                },
                "trajectory chunk",
            )?;
        }
        self.request(HostMessage::TrajectoryCommit { id }, "trajectory commit")
    }

    fn replay(&mut self, action: ReplayAction, free_joints: u8) -> Result<(), RigError> {
        self.request(
            HostMessage::Replay {
                action,
                free_joints,
            },
            &format!("replay {action:?}"),
        )
    }

    fn emergency_stop(&mut self) -> Result<(), RigError> {
        self.request(HostMessage::EmergencyStop, "emergency stop")
    }

    fn clear_faults(&mut self) -> Result<(), RigError> {
        self.request(HostMessage::ClearFaults, "clear faults")
    }

    fn record(
        &mut self,
        commands: &[JointVector],
        period: f64,
        cancel: &AtomicBool,
        progress: &mut dyn FnMut(usize),
    ) -> Result<Measurement, RigError> {
        let period_ms = period_steps(period).map_err(RigError::InvalidArgument)?;
        if commands.is_empty() || period_ms > u16::MAX as usize {
            return Err(RigError::InvalidArgument(
                "nothing to record, or a period over 65 s".into(),
            ));
        }
        // Host-side velocity clamp; the device adds range and cone on its own measurements.
        let sent: Vec<[f32; N_JOINTS]> = commands
            .iter()
            .map(|u| clamp_velocity(u).0.map(|v| v as f32))
            .collect();
        self.record_samples.clear();
        self.take_events();
        self.request(
            HostMessage::RecordStart {
                period_ms: period_ms as u16,
                samples: commands.len() as u32,
            },
            "record",
        )?;
        // Keep ~200 ms of commands queued on the device so that host jitter never starves it.
        let lead = (200 / period_ms).clamp(2, 64).min(commands.len());
        let mut next_to_send = 0;
        let mut positions: Vec<JointVector> = Vec::with_capacity(commands.len());
        let mut last_send = Instant::now();
        let mut last_sample = Instant::now();
        let mut heard_since_send = false;
        while positions.len() < commands.len() {
            if cancel.load(Ordering::Relaxed) {
                let _ = self.set_mode(Mode::Idle);
                return Err(RigError::Interrupted);
            }
            let mut sent_now = false;
            while next_to_send < commands.len() && next_to_send < positions.len() + lead {
                self.send(HostMessage::RecordCommand {
                    index: next_to_send as u32,
                    u: sent[next_to_send],
                })?;
                next_to_send += 1;
                sent_now = true;
            }
            // Once every command is out, keep the watchdog fed: on the link's clock (each
            // message that arrives) and on the wall clock, whichever comes first.
            if sent_now {
                last_send = Instant::now();
            } else if heard_since_send || last_send.elapsed() > Duration::from_millis(40) {
                self.send(HostMessage::Heartbeat)?;
                last_send = Instant::now();
            }
            heard_since_send = self.pump(Duration::from_millis(5))? > 0;
            let faults: Vec<FaultCode> = self
                .events
                .iter()
                .filter_map(|e| match e {
                    RigEvent::Fault { code, .. } => Some(*code),
                    _ => None,
                })
                .collect();
            if !faults.is_empty() {
                return Err(RigError::Faulted(faults));
            }
            let before = positions.len();
            while let Some((index, q)) = self.record_samples.pop_front() {
                if index as usize == positions.len() {
                    positions.push(std::array::from_fn(|j| q[j] as f64));
                }
            }
            if positions.len() > before {
                last_sample = Instant::now();
                progress(positions.len());
            } else if last_sample.elapsed()
                > Duration::from_millis(period_ms as u64) + ACK_TIMEOUT * 2
            {
                return Err(RigError::Timeout(format!(
                    "record sample {}",
                    positions.len()
                )));
            }
        }
        Ok(Measurement::new(
            period_ms as f64 / 1000.0,
            sent.iter()
                .map(|u| std::array::from_fn(|j| u[j] as f64))
                .collect(),
            positions,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use twin::actuator::simulate;
    use twin::board::HOME;
    use twin::true_model::default_true_model;

    fn noiseless() -> DeviceConfig {
        DeviceConfig {
            noise: None,
            ..DeviceConfig::default()
        }
    }

    #[test]
    fn the_in_process_rig_records_exactly_what_the_twin_predicts() {
        let mut rig = SimulatedRig::simulated(noiseless(), SimClock::Virtual).unwrap();
        let commands: Vec<JointVector> = (0..400)
            .map(|i| [0.2 * (i as f64 * 0.05).sin(), 0.1, -0.01, 0.8])
            .collect();
        let m = rig
            .record(&commands, 0.005, &AtomicBool::new(false), &mut |_| {})
            .unwrap();
        let expected = simulate(&default_true_model(), HOME, &m.commands, 0.005, None);
        for (a, b) in m.positions.iter().zip(&expected) {
            for j in 0..N_JOINTS {
                assert!((a[j] - b[j]).abs() < 1e-6, "{a:?} vs {b:?}");
            }
        }
        assert_eq!(
            rig.wait(Duration::from_millis(20)).unwrap().mode,
            Mode::Idle,
            "the device goes idle after the last sample"
        );
    }

    #[test]
    fn a_record_that_starves_the_device_is_a_fault() {
        let mut rig = SimulatedRig::simulated(noiseless(), SimClock::Virtual).unwrap();
        rig.request(
            HostMessage::RecordStart {
                period_ms: 10,
                samples: 5,
            },
            "record",
        )
        .unwrap();
        rig.send(HostMessage::RecordCommand {
            index: 0,
            u: [0.1; 4],
        })
        .unwrap();
        let state = rig.wait(Duration::from_millis(30)).unwrap();
        assert!(
            state.faults().contains(&FaultCode::RecordUnderrun),
            "{state:?}"
        );
        assert_eq!(state.mode, Mode::Idle);
    }

    #[test]
    fn interrupting_a_record_leaves_the_rig_idle() {
        let mut rig = SimulatedRig::simulated(noiseless(), SimClock::Virtual).unwrap();
        let cancel = AtomicBool::new(false);
        let commands = vec![[0.1, 0.0, 0.0, 0.0]; 200];
        let err = rig
            .record(&commands, 0.01, &cancel, &mut |n| {
                if n == 20 {
                    cancel.store(true, Ordering::SeqCst);
                }
            })
            .unwrap_err();
        assert_eq!(err, RigError::Interrupted);
        assert_eq!(
            rig.wait(Duration::from_millis(20)).unwrap().mode,
            Mode::Idle
        );
    }

    #[test]
    fn uploads_are_checked_before_anything_is_sent() {
        let mut rig = SimulatedRig::simulated(noiseless(), SimClock::Virtual).unwrap();
        let outside = Trajectory::new(0.02, vec![[0.5, 0.5, 0.28, 0.0]]);
        assert!(matches!(
            rig.upload_trajectory(&outside),
            Err(RigError::InvalidArgument(_))
        ));
        let odd_period = Trajectory::new(0.0125, vec![HOME; 3]);
        assert!(matches!(
            rig.upload_trajectory(&odd_period),
            Err(RigError::InvalidArgument(_))
        ));
        assert!(matches!(
            rig.replay(ReplayAction::Start, 0),
            Err(RigError::Rejected {
                status: AckStatus::NoTrajectory,
                ..
            })
        ));
    }
}
