//! The framed binary protocol of the serial link. `hardware/link/PROTOCOL.md` is the message
//! table for the firmware side; this module is its reference implementation.
//!
//! Wire form of a frame: `0x00 COBS(payload) 0x00`, payload = `seq:u16 | type:u8 | body | crc:u32`,
//! all little-endian, the CRC-32 (IEEE) over `seq | type | body`. The zero delimiter lets a
//! receiver resynchronise after garbage: it drops bytes up to the next zero.

use twin::joints::N_JOINTS;

pub const PROTOCOL_VERSION: u16 = 1;
/// Largest payload (before COBS) either side accepts.
pub const MAX_PAYLOAD: usize = 1024;
/// Samples per trajectory chunk (32 × 20 bytes fits in [`MAX_PAYLOAD`]).
pub const CHUNK_SAMPLES: usize = 32;
/// Joints on the wire: the four of the twin plus `grip`.
pub const WIRE_JOINTS: usize = N_JOINTS + 1;
/// The device's watchdog, milliseconds without a valid frame.
pub const WATCHDOG_MS: u32 = 100;

/// CRC-32/ISO-HDLC (the zlib CRC): reflected polynomial 0xEDB88320, init and xorout !0.
pub fn crc32(data: &[u8]) -> u32 {
    const TABLE: [u32; 256] = {
        let mut t = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
                k += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    };
    let mut crc = !0u32;
    for &b in data {
        crc = TABLE[((crc ^ b as u32) & 0xFF) as usize] ^ (crc >> 8);
    }
    !crc
}

/// Consistent Overhead Byte Stuffing: the output has no zero byte.
pub fn cobs_encode(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(data.len() + data.len() / 254 + 2);
    let mut code_at = 0;
    out.push(0);
    let mut code = 1u8;
    for &b in data {
        if b == 0 {
            out[code_at] = code;
            code_at = out.len();
            out.push(0);
            code = 1;
        } else {
            out.push(b);
            code += 1;
            if code == 0xFF {
                out[code_at] = code;
                code_at = out.len();
                out.push(0);
                code = 1;
            }
        }
    }
    out[code_at] = code;
    out
}

/// Inverse of [`cobs_encode`]; `None` for a malformed block.
pub fn cobs_decode(data: &[u8]) -> Option<Vec<u8>> {
    let mut out = Vec::with_capacity(data.len());
    let mut i = 0;
    while i < data.len() {
        let code = data[i] as usize;
        let end = i + code;
        if code == 0 || end > data.len() {
            return None;
        }
        out.extend_from_slice(&data[i + 1..end]);
        i = end;
        if code < 0xFF && i < data.len() {
            out.push(0);
        }
    }
    Some(out)
}

/// Operating mode of the device.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Mode {
    /// Brakes on, nothing moves.
    Idle = 0,
    /// Streams of velocity commands are followed (latest wins).
    Follow = 1,
    /// An uploaded trajectory is replayed.
    Replay = 2,
    /// Indexed commands are applied on the device's own sample grid and the positions sent back.
    Record = 3,
}

impl Mode {
    fn from_u8(v: u8) -> Option<Mode> {
        [Mode::Idle, Mode::Follow, Mode::Replay, Mode::Record]
            .into_iter()
            .find(|m| *m as u8 == v)
    }

    pub fn name(self) -> &'static str {
        match self {
            Mode::Idle => "idle",
            Mode::Follow => "follow",
            Mode::Replay => "replay",
            Mode::Record => "record",
        }
    }
}

/// Why the device stopped. Telemetry carries the active ones as a bit set (bit = code).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FaultCode {
    /// No valid frame from the host for [`WATCHDOG_MS`].
    Watchdog = 0,
    EmergencyStop = 1,
    /// A record command was not there when its sample time came.
    RecordUnderrun = 2,
    /// A joint was found outside its range or the cone (the device's own check).
    LimitViolation = 3,
    /// A drive reported an error (real rig only).
    Drive = 4,
}

impl FaultCode {
    pub const ALL: [FaultCode; 5] = [
        FaultCode::Watchdog,
        FaultCode::EmergencyStop,
        FaultCode::RecordUnderrun,
        FaultCode::LimitViolation,
        FaultCode::Drive,
    ];

    fn from_u8(v: u8) -> Option<FaultCode> {
        FaultCode::ALL.into_iter().find(|f| *f as u8 == v)
    }

    pub fn bit(self) -> u16 {
        1 << (self as u8)
    }

    pub fn describe(self) -> &'static str {
        match self {
            FaultCode::Watchdog => "watchdog: no frame from the host for 100 ms",
            FaultCode::EmergencyStop => "emergency stop",
            FaultCode::RecordUnderrun => "record underrun: a command came too late",
            FaultCode::LimitViolation => "a joint left its range or the workspace cone",
            FaultCode::Drive => "drive fault",
        }
    }

    /// The faults set in a telemetry bit set.
    pub fn from_bits(bits: u16) -> Vec<FaultCode> {
        FaultCode::ALL
            .into_iter()
            .filter(|f| bits & f.bit() != 0)
            .collect()
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AckStatus {
    Ok = 0,
    /// A fault is latched: send ClearFaults first.
    Faulted = 1,
    /// Not allowed in the current mode.
    WrongMode = 2,
    BadArgument = 3,
    ChecksumMismatch = 4,
    VersionMismatch = 5,
    NoTrajectory = 6,
}

impl AckStatus {
    fn from_u8(v: u8) -> Option<AckStatus> {
        use AckStatus::*;
        [
            Ok,
            Faulted,
            WrongMode,
            BadArgument,
            ChecksumMismatch,
            VersionMismatch,
            NoTrajectory,
        ]
        .into_iter()
        .find(|s| *s as u8 == v)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReplayAction {
    Start = 0,
    Pause = 1,
    Resume = 2,
    Stop = 3,
}

impl ReplayAction {
    fn from_u8(v: u8) -> Option<Self> {
        use ReplayAction::*;
        [Start, Pause, Resume, Stop]
            .into_iter()
            .find(|s| *s as u8 == v)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReplayEventKind {
    /// Moving slowly to the trajectory's start pose (§6).
    Approaching = 0,
    Playing = 1,
    Paused = 2,
    Finished = 3,
    Stopped = 4,
}

impl ReplayEventKind {
    fn from_u8(v: u8) -> Option<Self> {
        use ReplayEventKind::*;
        [Approaching, Playing, Paused, Finished, Stopped]
            .into_iter()
            .find(|s| *s as u8 == v)
    }
}

/// Frames the host sends.
#[derive(Clone, Debug, PartialEq)]
pub enum HostMessage {
    Hello {
        version: u16,
    },
    Heartbeat,
    /// Only `Idle` and `Follow`; replay and record have their own messages.
    SetMode {
        mode: Mode,
    },
    Velocity {
        u: [f32; WIRE_JOINTS],
    },
    RecordStart {
        period_ms: u16,
        samples: u32,
    },
    RecordCommand {
        index: u32,
        u: [f32; N_JOINTS],
    },
    TrajectoryBegin {
        id: u32,
        samples: u32,
        period_ms: u16,
        checksum: u32,
    },
    TrajectoryChunk {
        id: u32,
        first: u32,
        positions: Vec<[f32; WIRE_JOINTS]>,
    },
    TrajectoryCommit {
        id: u32,
    },
    /// `free_joints`: bit j set = joint j is left to the hand during the replay.
    Replay {
        action: ReplayAction,
        free_joints: u8,
    },
    EmergencyStop,
    ClearFaults,
}

/// Frames the device sends.
#[derive(Clone, Debug, PartialEq)]
pub enum DeviceMessage {
    HelloAck {
        version: u16,
        firmware: String,
        joints: u8,
    },
    Ack {
        seq: u16,
        status: AckStatus,
    },
    Telemetry(Telemetry),
    Fault {
        code: FaultCode,
        time_ms: u32,
    },
    RecordSample {
        index: u32,
        q: [f32; N_JOINTS],
    },
    ReplayEvent {
        event: ReplayEventKind,
        index: u32,
    },
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Telemetry {
    /// Device clock, ms since power-up.
    pub time_ms: u32,
    pub mode: Mode,
    /// Active faults, bit set of [`FaultCode`].
    pub faults: u16,
    /// Clamps applied since the last telemetry, bits of [`twin::safety::ClampReport::bits`].
    pub clamps: u16,
    /// Sample index of the replay, when replaying.
    pub replay_index: u32,
    pub q: [f32; WIRE_JOINTS],
    pub qd: [f32; WIRE_JOINTS],
}

/// A decoded frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame<M> {
    pub seq: u16,
    pub msg: M,
}

/// Messages of one direction of the link.
pub trait WireMessage: Sized {
    fn type_id(&self) -> u8;
    fn encode_body(&self, out: &mut Vec<u8>);
    fn decode_body(type_id: u8, body: &mut Reader<'_>) -> Option<Self>;
}

/// Byte reader over a frame body; every read is checked.
pub struct Reader<'a> {
    data: &'a [u8],
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        if self.data.len() < n {
            return None;
        }
        let (a, b) = self.data.split_at(n);
        self.data = b;
        Some(a)
    }
    fn u8(&mut self) -> Option<u8> {
        self.take(1).map(|b| b[0])
    }
    fn u16(&mut self) -> Option<u16> {
        self.take(2).map(|b| u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self) -> Option<u32> {
        self.take(4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn f32(&mut self) -> Option<f32> {
        self.u32().map(f32::from_bits)
    }
    fn f32s<const N: usize>(&mut self) -> Option<[f32; N]> {
        let mut a = [0f32; N];
        for x in &mut a {
            *x = self.f32()?;
        }
        Some(a)
    }
    fn finished(&self) -> bool {
        self.data.is_empty()
    }
}

fn put_f32s(out: &mut Vec<u8>, xs: &[f32]) {
    for x in xs {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

impl WireMessage for HostMessage {
    fn type_id(&self) -> u8 {
        match self {
            HostMessage::Hello { .. } => 0x01,
            HostMessage::Heartbeat => 0x02,
            HostMessage::SetMode { .. } => 0x03,
            HostMessage::Velocity { .. } => 0x04,
            HostMessage::RecordStart { .. } => 0x05,
            HostMessage::RecordCommand { .. } => 0x06,
            HostMessage::TrajectoryBegin { .. } => 0x07,
            HostMessage::TrajectoryChunk { .. } => 0x08,
            HostMessage::TrajectoryCommit { .. } => 0x09,
            HostMessage::Replay { .. } => 0x0A,
            HostMessage::EmergencyStop => 0x0B,
            HostMessage::ClearFaults => 0x0C,
        }
    }

    fn encode_body(&self, out: &mut Vec<u8>) {
        match self {
            HostMessage::Hello { version } => out.extend_from_slice(&version.to_le_bytes()),
            HostMessage::Heartbeat | HostMessage::EmergencyStop | HostMessage::ClearFaults => {}
            HostMessage::SetMode { mode } => out.push(*mode as u8),
            HostMessage::Velocity { u } => put_f32s(out, u),
            HostMessage::RecordStart { period_ms, samples } => {
                out.extend_from_slice(&period_ms.to_le_bytes());
                out.extend_from_slice(&samples.to_le_bytes());
            }
            HostMessage::RecordCommand { index, u } => {
                out.extend_from_slice(&index.to_le_bytes());
                put_f32s(out, u);
            }
            HostMessage::TrajectoryBegin {
                id,
                samples,
                period_ms,
                checksum,
            } => {
                out.extend_from_slice(&id.to_le_bytes());
                out.extend_from_slice(&samples.to_le_bytes());
                out.extend_from_slice(&period_ms.to_le_bytes());
                out.extend_from_slice(&checksum.to_le_bytes());
            }
            HostMessage::TrajectoryChunk {
                id,
                first,
                positions,
            } => {
                out.extend_from_slice(&id.to_le_bytes());
                out.extend_from_slice(&first.to_le_bytes());
                out.push(positions.len() as u8);
                for p in positions {
                    put_f32s(out, p);
                }
            }
            HostMessage::TrajectoryCommit { id } => out.extend_from_slice(&id.to_le_bytes()),
            HostMessage::Replay {
                action,
                free_joints,
            } => {
                out.push(*action as u8);
                out.push(*free_joints);
            }
        }
    }

    fn decode_body(type_id: u8, r: &mut Reader<'_>) -> Option<Self> {
        Some(match type_id {
            0x01 => HostMessage::Hello { version: r.u16()? },
            0x02 => HostMessage::Heartbeat,
            0x03 => HostMessage::SetMode {
                mode: Mode::from_u8(r.u8()?)?,
            },
            0x04 => HostMessage::Velocity { u: r.f32s()? },
            0x05 => HostMessage::RecordStart {
                period_ms: r.u16()?,
                samples: r.u32()?,
            },
            0x06 => HostMessage::RecordCommand {
                index: r.u32()?,
                u: r.f32s()?,
            },
            0x07 => HostMessage::TrajectoryBegin {
                id: r.u32()?,
                samples: r.u32()?,
                period_ms: r.u16()?,
                checksum: r.u32()?,
            },
            0x08 => {
                let (id, first, n) = (r.u32()?, r.u32()?, r.u8()? as usize);
                if n > CHUNK_SAMPLES {
                    return None;
                }
                let positions = (0..n).map(|_| r.f32s()).collect::<Option<Vec<_>>>()?;
                HostMessage::TrajectoryChunk {
                    id,
                    first,
                    positions,
                }
            }
            0x09 => HostMessage::TrajectoryCommit { id: r.u32()? },
            0x0A => HostMessage::Replay {
                action: ReplayAction::from_u8(r.u8()?)?,
                free_joints: r.u8()?,
            },
            0x0B => HostMessage::EmergencyStop,
            0x0C => HostMessage::ClearFaults,
            _ => return None,
        })
    }
}

impl WireMessage for DeviceMessage {
    fn type_id(&self) -> u8 {
        match self {
            DeviceMessage::HelloAck { .. } => 0x81,
            DeviceMessage::Ack { .. } => 0x82,
            DeviceMessage::Telemetry(_) => 0x83,
            DeviceMessage::Fault { .. } => 0x84,
            DeviceMessage::RecordSample { .. } => 0x85,
            DeviceMessage::ReplayEvent { .. } => 0x86,
        }
    }

    fn encode_body(&self, out: &mut Vec<u8>) {
        match self {
            DeviceMessage::HelloAck {
                version,
                firmware,
                joints,
            } => {
                out.extend_from_slice(&version.to_le_bytes());
                out.push(*joints);
                let name = &firmware.as_bytes()[..firmware.len().min(64)];
                out.push(name.len() as u8);
                out.extend_from_slice(name);
            }
            DeviceMessage::Ack { seq, status } => {
                out.extend_from_slice(&seq.to_le_bytes());
                out.push(*status as u8);
            }
            DeviceMessage::Telemetry(t) => {
                out.extend_from_slice(&t.time_ms.to_le_bytes());
                out.push(t.mode as u8);
                out.extend_from_slice(&t.faults.to_le_bytes());
                out.extend_from_slice(&t.clamps.to_le_bytes());
                out.extend_from_slice(&t.replay_index.to_le_bytes());
                put_f32s(out, &t.q);
                put_f32s(out, &t.qd);
            }
            DeviceMessage::Fault { code, time_ms } => {
                out.push(*code as u8);
                out.extend_from_slice(&time_ms.to_le_bytes());
            }
            DeviceMessage::RecordSample { index, q } => {
                out.extend_from_slice(&index.to_le_bytes());
                put_f32s(out, q);
            }
            DeviceMessage::ReplayEvent { event, index } => {
                out.push(*event as u8);
                out.extend_from_slice(&index.to_le_bytes());
            }
        }
    }

    fn decode_body(type_id: u8, r: &mut Reader<'_>) -> Option<Self> {
        Some(match type_id {
            0x81 => {
                let (version, joints, n) = (r.u16()?, r.u8()?, r.u8()? as usize);
                let firmware = String::from_utf8(r.take(n)?.to_vec()).ok()?;
                DeviceMessage::HelloAck {
                    version,
                    firmware,
                    joints,
                }
            }
            0x82 => DeviceMessage::Ack {
                seq: r.u16()?,
                status: AckStatus::from_u8(r.u8()?)?,
            },
            0x83 => DeviceMessage::Telemetry(Telemetry {
                time_ms: r.u32()?,
                mode: Mode::from_u8(r.u8()?)?,
                faults: r.u16()?,
                clamps: r.u16()?,
                replay_index: r.u32()?,
                q: r.f32s()?,
                qd: r.f32s()?,
            }),
            0x84 => DeviceMessage::Fault {
                code: FaultCode::from_u8(r.u8()?)?,
                time_ms: r.u32()?,
            },
            0x85 => DeviceMessage::RecordSample {
                index: r.u32()?,
                q: r.f32s()?,
            },
            0x86 => DeviceMessage::ReplayEvent {
                event: ReplayEventKind::from_u8(r.u8()?)?,
                index: r.u32()?,
            },
            _ => return None,
        })
    }
}

/// A frame ready for the wire: `0x00 COBS(payload) 0x00`. The leading delimiter ends any
/// garbage or damaged frame before it, so damage never spreads to the next frame.
pub fn encode_frame<M: WireMessage>(seq: u16, msg: &M) -> Vec<u8> {
    let mut payload = Vec::with_capacity(64);
    payload.extend_from_slice(&seq.to_le_bytes());
    payload.push(msg.type_id());
    msg.encode_body(&mut payload);
    let crc = crc32(&payload);
    payload.extend_from_slice(&crc.to_le_bytes());
    let mut wire = Vec::with_capacity(payload.len() + payload.len() / 254 + 3);
    wire.push(0);
    wire.extend(cobs_encode(&payload));
    wire.push(0);
    wire
}

/// Why a delimited block was not a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecodeError {
    /// Longer than [`MAX_PAYLOAD`]: dropped up to the next delimiter.
    Oversize,
    /// Not valid COBS.
    Stuffing,
    /// Too short to hold a header and CRC.
    Short,
    Crc,
    /// CRC good but the type or body is not one this side knows.
    Malformed,
}

/// Counters of what the decoder saw, for link diagnostics.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DecodeStats {
    pub frames: u64,
    pub oversize: u64,
    pub stuffing: u64,
    pub short: u64,
    pub crc: u64,
    pub malformed: u64,
}

impl DecodeStats {
    pub fn rejected(&self) -> u64 {
        self.oversize + self.stuffing + self.short + self.crc + self.malformed
    }
}

/// Incremental decoder: feed it bytes as they come, it yields frames and errors.
pub struct FrameDecoder<M> {
    block: Vec<u8>,
    overflowed: bool,
    pub stats: DecodeStats,
    _m: std::marker::PhantomData<M>,
}

impl<M: WireMessage> Default for FrameDecoder<M> {
    fn default() -> Self {
        FrameDecoder {
            block: Vec::new(),
            overflowed: false,
            stats: DecodeStats::default(),
            _m: std::marker::PhantomData,
        }
    }
}

impl<M: WireMessage> FrameDecoder<M> {
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds bytes; calls `sink` for every delimited block, in order.
    pub fn feed(&mut self, bytes: &[u8], mut sink: impl FnMut(Result<Frame<M>, DecodeError>)) {
        // COBS of MAX_PAYLOAD bytes is at most this long.
        let max_block = MAX_PAYLOAD + MAX_PAYLOAD / 254 + 1;
        for &b in bytes {
            if b != 0 {
                if self.block.len() < max_block {
                    self.block.push(b);
                } else {
                    self.overflowed = true;
                }
                continue;
            }
            if self.block.is_empty() && !self.overflowed {
                continue; // back-to-back delimiters
            }
            let result = if self.overflowed {
                Err(DecodeError::Oversize)
            } else {
                Self::decode_block(&self.block)
            };
            match &result {
                Ok(_) => self.stats.frames += 1,
                Err(DecodeError::Oversize) => self.stats.oversize += 1,
                Err(DecodeError::Stuffing) => self.stats.stuffing += 1,
                Err(DecodeError::Short) => self.stats.short += 1,
                Err(DecodeError::Crc) => self.stats.crc += 1,
                Err(DecodeError::Malformed) => self.stats.malformed += 1,
            }
            sink(result);
            self.block.clear();
            self.overflowed = false;
        }
    }

    /// Convenience: feeds bytes and returns only the good frames.
    pub fn frames(&mut self, bytes: &[u8]) -> Vec<Frame<M>> {
        let mut out = Vec::new();
        self.feed(bytes, |r| {
            if let Ok(f) = r {
                out.push(f)
            }
        });
        out
    }

    fn decode_block(block: &[u8]) -> Result<Frame<M>, DecodeError> {
        let payload = cobs_decode(block).ok_or(DecodeError::Stuffing)?;
        if payload.len() > MAX_PAYLOAD {
            return Err(DecodeError::Oversize);
        }
        if payload.len() < 7 {
            return Err(DecodeError::Short);
        }
        let (head, crc_bytes) = payload.split_at(payload.len() - 4);
        let crc = u32::from_le_bytes([crc_bytes[0], crc_bytes[1], crc_bytes[2], crc_bytes[3]]);
        if crc32(head) != crc {
            return Err(DecodeError::Crc);
        }
        let seq = u16::from_le_bytes([head[0], head[1]]);
        let mut reader = Reader { data: &head[3..] };
        let msg = M::decode_body(head[2], &mut reader).ok_or(DecodeError::Malformed)?;
        if !reader.finished() {
            return Err(DecodeError::Malformed);
        }
        Ok(Frame { seq, msg })
    }
}

/// CRC over a trajectory's samples as the device checks it: every `f32` little-endian,
/// sample after sample, `WIRE_JOINTS` values each.
pub fn trajectory_checksum(samples: &[[f32; WIRE_JOINTS]]) -> u32 {
    let mut bytes = Vec::with_capacity(samples.len() * WIRE_JOINTS * 4);
    for s in samples {
        put_f32s(&mut bytes, s);
    }
    crc32(&bytes)
}

/// Deterministic random streams for the decoder's robustness test and bench.
pub mod fuzz {
    use super::*;
    use twin::noise::NoiseSource;

    /// A random but valid host message.
    pub fn random_host_message(rng: &mut NoiseSource) -> HostMessage {
        let f = |rng: &mut NoiseSource| (rng.uniform() * 2.0 - 1.0) as f32;
        match rng.next_u64() % 12 {
            0 => HostMessage::Hello {
                version: rng.next_u64() as u16,
            },
            1 => HostMessage::Heartbeat,
            2 => HostMessage::SetMode {
                mode: if rng.next_u64() % 2 == 0 {
                    Mode::Idle
                } else {
                    Mode::Follow
                },
            },
            3 => HostMessage::Velocity {
                u: std::array::from_fn(|_| f(rng)),
            },
            4 => HostMessage::RecordStart {
                period_ms: rng.next_u64() as u16,
                samples: rng.next_u64() as u32,
            },
            5 => HostMessage::RecordCommand {
                index: rng.next_u64() as u32,
                u: std::array::from_fn(|_| f(rng)),
            },
            6 => HostMessage::TrajectoryBegin {
                id: rng.next_u64() as u32,
                samples: rng.next_u64() as u32,
                period_ms: rng.next_u64() as u16,
                checksum: rng.next_u64() as u32,
            },
            7 => {
                let n = (rng.next_u64() % (CHUNK_SAMPLES as u64 + 1)) as usize;
                HostMessage::TrajectoryChunk {
                    id: rng.next_u64() as u32,
                    first: rng.next_u64() as u32,
                    positions: (0..n).map(|_| std::array::from_fn(|_| f(rng))).collect(),
                }
            }
            8 => HostMessage::TrajectoryCommit {
                id: rng.next_u64() as u32,
            },
            9 => HostMessage::Replay {
                action: ReplayAction::from_u8((rng.next_u64() % 4) as u8).unwrap(),
                free_joints: rng.next_u64() as u8,
            },
            10 => HostMessage::EmergencyStop,
            _ => HostMessage::ClearFaults,
        }
    }

    /// Flips, drops or inserts a few bytes of a wire frame.
    pub fn mutate(wire: &mut Vec<u8>, rng: &mut NoiseSource) {
        let n = 1 + rng.next_u64() % 3;
        for _ in 0..n {
            if wire.is_empty() {
                break;
            }
            let i = (rng.next_u64() % wire.len() as u64) as usize;
            match rng.next_u64() % 3 {
                0 => wire[i] ^= 1 << (rng.next_u64() % 8),
                1 => {
                    wire.remove(i);
                }
                _ => wire.insert(i, rng.next_u64() as u8),
            }
        }
    }

    /// Outcome of a robustness run.
    #[derive(Debug, Default, Clone, Copy)]
    pub struct FuzzOutcome {
        pub frames_sent: u64,
        pub valid_sent: u64,
        pub valid_decoded_intact: u64,
        pub corrupt_accepted: u64,
        pub bytes: u64,
    }

    /// Streams `frames` frames through one decoder: a third intact, a third mutated, a third
    /// preceded by random garbage. A frame may come out one frame late (a mutation that only
    /// removed its closing delimiter leaves it to the next frame's opening one), so decoded
    /// frames are matched against the last few sent. Counts intact frames decoded exactly,
    /// and decoded frames that match nothing sent (a CRC escape).
    pub fn run(frames: u64, seed: u64) -> (FuzzOutcome, DecodeStats) {
        struct Sent {
            seq: u16,
            msg: HostMessage,
            intact: bool,
            decoded: bool,
        }
        let mut rng = NoiseSource::new(seed);
        let mut decoder = FrameDecoder::<HostMessage>::new();
        let mut outcome = FuzzOutcome::default();
        let mut window: std::collections::VecDeque<Sent> = std::collections::VecDeque::new();
        let settle = |s: Sent, outcome: &mut FuzzOutcome| {
            if s.intact && s.decoded {
                outcome.valid_decoded_intact += 1;
            }
        };
        for i in 0..frames {
            let msg = random_host_message(&mut rng);
            let seq = i as u16;
            let mut wire = encode_frame(seq, &msg);
            let kind = rng.next_u64() % 3;
            if kind == 1 {
                mutate(&mut wire, &mut rng);
            } else if kind == 2 {
                let garbage: Vec<u8> = (0..rng.next_u64() % 40)
                    .map(|_| rng.next_u64() as u8)
                    .collect();
                outcome.bytes += garbage.len() as u64;
                decoder.feed(&garbage, |_| {});
            }
            outcome.frames_sent += 1;
            outcome.bytes += wire.len() as u64;
            if kind != 1 {
                outcome.valid_sent += 1;
            }
            window.push_back(Sent {
                seq,
                msg,
                intact: kind != 1,
                decoded: false,
            });
            if window.len() > 3 {
                settle(window.pop_front().expect("non-empty"), &mut outcome);
            }
            decoder.feed(&wire, |r| {
                if let Ok(f) = r {
                    match window.iter_mut().find(|s| s.seq == f.seq && s.msg == f.msg) {
                        Some(s) => s.decoded = true,
                        None => outcome.corrupt_accepted += 1,
                    }
                }
            });
        }
        for s in window {
            settle(s, &mut outcome);
        }
        (outcome, decoder.stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use twin::noise::NoiseSource;

    #[test]
    fn crc32_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn cobs_known_vectors_and_round_trips() {
        assert_eq!(cobs_encode(&[0x00]), [0x01, 0x01]);
        assert_eq!(
            cobs_encode(&[0x11, 0x22, 0x00, 0x33]),
            [0x03, 0x11, 0x22, 0x02, 0x33]
        );
        assert_eq!(cobs_encode(&[]), [0x01]);
        let mut rng = NoiseSource::new(1);
        for len in [0usize, 1, 253, 254, 255, 256, 508, 600, 1024] {
            for _ in 0..20 {
                let data: Vec<u8> = (0..len).map(|_| (rng.next_u64() % 4) as u8 * 85).collect();
                let enc = cobs_encode(&data);
                assert!(!enc.contains(&0));
                assert_eq!(cobs_decode(&enc).as_deref(), Some(&data[..]), "len {len}");
            }
            let ones = vec![1u8; len];
            assert_eq!(cobs_decode(&cobs_encode(&ones)).unwrap(), ones);
        }
        assert_eq!(cobs_decode(&[0x05, 0x11]), None);
    }

    #[test]
    fn every_message_round_trips() {
        let mut rng = NoiseSource::new(5);
        for i in 0..2000 {
            let msg = fuzz::random_host_message(&mut rng);
            let frames = FrameDecoder::<HostMessage>::new().frames(&encode_frame(i as u16, &msg));
            assert_eq!(frames, vec![Frame { seq: i as u16, msg }]);
        }
        let device_msgs = [
            DeviceMessage::HelloAck {
                version: 1,
                firmware: "sim-rig 0.1".into(),
                joints: 5,
            },
            DeviceMessage::Ack {
                seq: 65535,
                status: AckStatus::ChecksumMismatch,
            },
            DeviceMessage::Telemetry(Telemetry {
                time_ms: 123456,
                mode: Mode::Replay,
                faults: FaultCode::Watchdog.bit(),
                clamps: 0x101,
                replay_index: 7,
                q: [0.1, -0.2, 0.28, 3.0, 0.5],
                qd: [0.0, 0.01, -0.02, 1.0, 0.0],
            }),
            DeviceMessage::Fault {
                code: FaultCode::EmergencyStop,
                time_ms: 99,
            },
            DeviceMessage::RecordSample {
                index: 42,
                q: [1.0, 2.0, 3.0, 4.0],
            },
            DeviceMessage::ReplayEvent {
                event: ReplayEventKind::Finished,
                index: 40,
            },
        ];
        for (i, msg) in device_msgs.into_iter().enumerate() {
            let frames = FrameDecoder::<DeviceMessage>::new().frames(&encode_frame(i as u16, &msg));
            assert_eq!(frames, vec![Frame { seq: i as u16, msg }]);
        }
    }

    #[test]
    fn resynchronises_after_garbage_and_rejects_corruption() {
        let msg = HostMessage::Velocity {
            u: [0.1, 0.2, 0.3, 0.4, 0.5],
        };
        let mut stream = vec![0x13, 0x37, 0xFF, 0x00, 0x42];
        stream.push(0);
        stream.extend(encode_frame(9, &msg));
        let mut corrupt = encode_frame(10, &msg);
        corrupt[5] ^= 0x10;
        stream.extend(corrupt);
        stream.extend(encode_frame(11, &msg));
        stream.extend(std::iter::repeat_n(0x55, 3000)); // an endless block
        stream.push(0);
        stream.extend(encode_frame(12, &msg));
        let mut dec = FrameDecoder::<HostMessage>::new();
        let seqs: Vec<u16> = dec.frames(&stream).into_iter().map(|f| f.seq).collect();
        assert_eq!(seqs, [9, 11, 12]);
        assert_eq!(dec.stats.oversize, 1);
        assert!(dec.stats.crc + dec.stats.stuffing >= 1);
    }

    #[test]
    fn seeded_robustness_run_never_panics_nor_accepts_corruption() {
        // The bench runs the same with ≥ 1M frames: `rig bench decoder`.
        let (outcome, stats) = fuzz::run(30_000, 7);
        assert_eq!(outcome.corrupt_accepted, 0, "{outcome:?}");
        assert_eq!(
            outcome.valid_decoded_intact, outcome.valid_sent,
            "{outcome:?} {stats:?}"
        );
        assert!(stats.rejected() > 5_000, "{stats:?}");
    }

    #[test]
    fn random_bytes_never_panic() {
        let mut rng = NoiseSource::new(99);
        let mut dec = FrameDecoder::<DeviceMessage>::new();
        for _ in 0..2000 {
            let chunk: Vec<u8> = (0..rng.next_u64() % 300)
                .map(|_| rng.next_u64() as u8)
                .collect();
            dec.feed(&chunk, |_| {});
        }
        assert!(dec.stats.rejected() > 0);
    }
}
