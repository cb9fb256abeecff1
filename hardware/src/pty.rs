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
}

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
        let target = start.elapsed().as_millis() as u64;
        while (device.now_ms() as u64) < target {
            device.tick();
        }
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
