//! Thread priorities, the `thread-priority` crate kept to this file. The rig's control
//! thread asks to run above everything else; the heavy workers (workbench fits, vision,
//! records, lookups) run below normal (nice 5: a third of a normal thread's share), so that
//! when they and other programs fill every core, the frame and the 100 Hz control loop get a
//! core when they wake, and the workers still finish (at the lowest priority a diagnosis
//! beside a build got no CPU at all within a minute).
//!
//! Raising a thread above normal needs a permission (Linux: CAP_SYS_NICE, or an `RLIMIT_NICE`
//! such as `ulimit -e 40` or `LimitNICE=-20` in a systemd unit). Without it the control
//! thread stays at normal priority, says so once, and relies on the workers being lowered:
//! lowering needs no permission.

use thread_priority::{ThreadPriority, ThreadPriorityValue, set_current_thread_priority};

/// The workers' priority on the crate's 0..=99 scale, which Linux maps to nice 5.
const WORKER_PRIORITY: u8 = 35;

/// What the control thread got, in words (for the log and the health report).
pub fn raise_control_thread() -> String {
    match set_current_thread_priority(ThreadPriority::Max) {
        Ok(()) => "raised (nice -20)".to_string(),
        Err(e) => format!(
            "normal: raising it was refused ({e:?}; grant CAP_SYS_NICE or an RLIMIT_NICE to raise it); the heavy workers run lowered"
        ),
    }
}

/// Lowers the calling thread below normal; threads it spawns afterwards inherit it (Linux
/// keeps the nice value per thread and copies it to new threads).
pub fn lower_worker_thread() {
    // Lowering is always permitted; should it fail, the worker merely competes as before.
    if let Ok(value) = ThreadPriorityValue::try_from(WORKER_PRIORITY) {
        let _ = set_current_thread_priority(ThreadPriority::Crossplatform(value));
    }
}
