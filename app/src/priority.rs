//! Thread priorities. The rig's control thread asks to run above everything else (through
//! `link::priority`, which the device end shares); the heavy workers (workbench fits, vision,
//! records, lookups) run below normal (nice 5: a third of a normal thread's share), so that
//! when they and other programs fill every core, the frame and the 100 Hz control loop get a
//! core when they wake, and the workers still finish (at the lowest priority a diagnosis
//! beside a build got no CPU at all within a minute).
//!
//! Without the permission to raise (see `link::priority`) the control thread stays at normal
//! priority, says so once, and relies on the workers being lowered: lowering needs no
//! permission.

use thread_priority::{ThreadPriority, ThreadPriorityValue, set_current_thread_priority};

/// The workers' priority on the crate's 0..=99 scale, which Linux maps to nice 5.
const WORKER_PRIORITY: u8 = 35;

/// What the control thread got, in words (for the log and the health report).
pub fn raise_control_thread() -> String {
    match link::priority::raise_loop_thread() {
        Ok(got) => got,
        Err(why) => format!("normal: {why}; the heavy workers run lowered"),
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
