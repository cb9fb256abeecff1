//! The priority of a 100 Hz loop's thread, the `thread-priority` crate kept to this file for
//! the link's two ends: the station's control thread (the host end) and `rig sim-device`'s
//! device loop both ask to run above everything else, so that a busy computer delays them as
//! little as possible.
//!
//! Raising a thread above normal needs a permission (Linux: CAP_SYS_NICE, or an `RLIMIT_NICE`
//! such as `ulimit -e 40` or `LimitNICE=-20` in a systemd unit). Without it the thread stays
//! at normal priority, and the caller says why.

use thread_priority::{ThreadPriority, set_current_thread_priority};

/// Raises the calling thread to the highest priority (nice -20 on Linux); the error says why
/// the OS refused and what grants it.
pub fn raise_loop_thread() -> Result<(), String> {
    set_current_thread_priority(ThreadPriority::Max).map_err(|e| {
        format!("raising it was refused ({e:?}; grant CAP_SYS_NICE or an RLIMIT_NICE to raise it)")
    })
}
