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

/// The one way the station starts a worker thread: named, and lowered below normal before
/// `work` runs, so no worker can compete with the frame or the control loop by being
/// forgotten. Threads the worker spawns inherit the lowered priority (Linux keeps the nice
/// value per thread and copies it to new threads).
pub fn spawn_worker<T: Send + 'static>(
    name: &str,
    work: impl FnOnce() -> T + Send + 'static,
) -> std::io::Result<std::thread::JoinHandle<T>> {
    std::thread::Builder::new()
        .name(name.to_string())
        .spawn(move || {
            lower_worker_thread();
            work()
        })
}

/// Lowers the calling thread below normal. Only for a thread another crate starts and lets
/// us prepare (the records sync's); the station's own workers start through [`spawn_worker`].
pub fn lower_worker_thread() {
    // Lowering is always permitted; should it fail, the worker merely competes as before.
    if let Ok(value) = ThreadPriorityValue::try_from(WORKER_PRIORITY) {
        let _ = set_current_thread_priority(ThreadPriority::Crossplatform(value));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The calling thread's nice value, from /proc (field 19 of its stat line).
    fn own_nice() -> i64 {
        let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
        let after_name = &stat[stat.rfind(')').unwrap() + 2..];
        after_name.split(' ').nth(16).unwrap().parse().unwrap()
    }

    #[test]
    fn a_worker_runs_below_the_thread_that_started_it_and_so_do_its_threads() {
        let parent = own_nice();
        let (worker, grandchild) = spawn_worker("test worker", || {
            let grandchild = std::thread::spawn(own_nice).join().unwrap();
            (own_nice(), grandchild)
        })
        .unwrap()
        .join()
        .unwrap();
        // Nice 5, or lower still where the starter already ran lower.
        assert!(worker >= 5, "worker nice {worker}, starter {parent}");
        assert_eq!(grandchild, worker);
        assert_eq!(own_nice(), parent, "the starter keeps its priority");
    }
}
