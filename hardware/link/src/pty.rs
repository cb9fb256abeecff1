//! The simulated rig behind a pseudo-terminal: [`DeviceCore`] speaking the real protocol on
//! the master side, so the host's serial path (`SerialRig`) runs end to end without hardware.

use std::os::fd::{AsFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use nix::errno::Errno;
use nix::fcntl::{FcntlArg, OFlag, fcntl};
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};

use crate::device::DeviceCore;
use crate::protocol::{FrameDecoder, HostMessage, encode_frame};

/// A pseudo-terminal pair. The slave end (`path`) is what a host opens as its serial port.
pub struct Pty {
    master: OwnedFd,
    /// Held open so that the line stays up while hosts connect and disconnect.
    _slave: OwnedFd,
    path: PathBuf,
}

impl Pty {
    pub fn open() -> std::io::Result<Self> {
        let pair = nix::pty::openpty(None, None)?;
        // Raw mode: no echo, no line editing, no byte translation (the protocol is binary).
        let mut tio = tcgetattr(&pair.slave)?;
        cfmakeraw(&mut tio);
        tcsetattr(&pair.slave, SetArg::TCSANOW, &tio)?;
        // A device never blocks on a host that does not read: frames are dropped instead.
        let flags = OFlag::from_bits_truncate(fcntl(&pair.master, FcntlArg::F_GETFL)?);
        fcntl(&pair.master, FcntlArg::F_SETFL(flags | OFlag::O_NONBLOCK))?;
        let path = nix::unistd::ttyname(&pair.slave)?;
        Ok(Pty {
            master: pair.master,
            _slave: pair.slave,
            path,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// Counters of a serving run.
#[derive(Debug, Default, Clone, Copy)]
pub struct ServeStats {
    pub frames_in: u64,
    pub rejected_in: u64,
    pub frames_out: u64,
    pub frames_dropped: u64,
    /// Longest the device clock fell behind the wall clock (this process starved of CPU).
    pub max_lag_ms: u64,
}

/// Ticks run per read of the line at most (the loop itself waits ≤ 1 ms per turn).
const MAX_CATCH_UP: u32 = 5;

/// Runs the device in real time on the pseudo-terminal until `stop` is set.
pub fn serve(pty: &Pty, mut device: DeviceCore, stop: &AtomicBool) -> std::io::Result<ServeStats> {
    let start = Instant::now();
    let mut decoder = FrameDecoder::<HostMessage>::new();
    let mut stats = ServeStats::default();
    let mut tx_seq = 0u16;
    let mut buf = [0u8; 4096];
    while !stop.load(Ordering::Relaxed) {
        let mut fds = [PollFd::new(pty.master.as_fd(), PollFlags::POLLIN)];
        match poll(&mut fds, PollTimeout::from(1u8)) {
            Ok(_) | Err(Errno::EINTR) => {}
            Err(e) => return Err(e.into()),
        }
        loop {
            match nix::unistd::read(&pty.master, &mut buf) {
                Ok(0) => break,
                Ok(n) => decoder.feed(&buf[..n], |r| {
                    if let Ok(frame) = r {
                        device.handle(frame.seq, frame.msg);
                    }
                }),
                Err(Errno::EAGAIN) | Err(Errno::EINTR) => break,
                // EIO: no process has the slave open right now; keep serving.
                Err(Errno::EIO) => break,
                Err(e) => return Err(e.into()),
            }
        }
        stats.frames_in = decoder.stats.frames;
        stats.rejected_in = decoder.stats.rejected();
        // Follow the wall clock, but at most MAX_CATCH_UP ticks between two reads of the line:
        // when this process was not scheduled for a while, the frames that arrived meanwhile
        // are then interleaved with the ticks instead of all handled before a long burst of
        // silent ticks (which would trip the watchdog although the host never went quiet).
        // The device clock then runs behind the wall clock and catches up at up to 5×.
        let target = start.elapsed().as_millis() as u64;
        let mut ticks = 0;
        while (device.now_ms() as u64) < target && ticks < MAX_CATCH_UP {
            device.tick();
            ticks += 1;
        }
        stats.max_lag_ms = stats
            .max_lag_ms
            .max(target.saturating_sub(device.now_ms() as u64));
        for msg in device.drain_outbox() {
            tx_seq = tx_seq.wrapping_add(1);
            let wire = encode_frame(tx_seq, &msg);
            match nix::unistd::write(&pty.master, &wire) {
                Ok(n) if n == wire.len() => stats.frames_out += 1,
                Ok(_) | Err(Errno::EAGAIN) => stats.frames_dropped += 1,
                Err(Errno::EIO) => stats.frames_dropped += 1,
                Err(Errno::EINTR) => stats.frames_dropped += 1,
                Err(e) => return Err(e.into()),
            }
        }
    }
    Ok(stats)
}
