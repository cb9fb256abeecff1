//! The priority of a 100 Hz loop's thread, the `thread-priority` crate kept to this file for
//! the link's two ends: the station's control thread (the host end) and `rig sim-device`'s
//! device loop both ask to run above everything else, so that a busy computer delays them as
//! little as possible.
//!
//! First choice is the real-time policy SCHED_FIFO, as robot control loops on Linux use: a
//! thread under it runs the moment it wakes, ahead of every normal thread whatever their nice
//! values, so a saturated machine cannot hold it off. The loops sleep most of each period, and
//! the kernel's real-time throttling (`kernel.sched_rt_runtime_us`, 95 % by default) still
//! leaves normal threads the rest should one ever spin. Second choice is nice −20. Either
//! needs a permission (Linux: CAP_SYS_NICE; or `RLIMIT_RTPRIO`, e.g. `LimitRTPRIO=50` in a
//! systemd unit, for the first and `RLIMIT_NICE`, `LimitNICE=-20`, for the second). Without
//! one the thread stays at normal priority, and the caller says why.

use thread_priority::{
    Error, RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
    set_current_thread_priority, set_thread_priority_and_policy, thread_native_id,
};

/// The SCHED_FIFO priority asked for (1..=99): the middle of the range, above every normal
/// thread and below the kernel's own per-CPU real-time threads, which run at 99.
pub const REALTIME_PRIORITY: u8 = 50;

/// Raises the calling thread: SCHED_FIFO at [`REALTIME_PRIORITY`] where permitted, else nice
/// −20. Says what it got, in words; the error says why the OS refused both and what grants
/// them. Threads the caller spawns afterwards inherit the policy.
pub fn raise_loop_thread() -> Result<String, String> {
    let realtime = ThreadPriorityValue::try_from(REALTIME_PRIORITY)
        .map_err(|e| e.to_string())
        .and_then(|value| {
            set_thread_priority_and_policy(
                thread_native_id(),
                ThreadPriority::Crossplatform(value),
                ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
            )
            .map_err(in_words)
        });
    let realtime_refused = match realtime {
        Ok(()) => return Ok(format!("real-time (SCHED_FIFO {REALTIME_PRIORITY})")),
        Err(e) => e,
    };
    match set_current_thread_priority(ThreadPriority::Max) {
        Ok(()) => Ok("raised (nice -20)".to_string()),
        Err(e) => Err(format!(
            "raising it was refused (real-time: {realtime_refused}; nice: {}; grant \
             CAP_SYS_NICE, or an RLIMIT_RTPRIO or RLIMIT_NICE, to raise it)",
            in_words(e)
        )),
    }
}

/// The OS's refusal as its message ("Operation not permitted"), not its number.
fn in_words(e: Error) -> String {
    match e {
        Error::OS(code) => std::io::Error::from_raw_os_error(code).to_string(),
        other => format!("{other:?}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Whatever the permissions, the thread ends at what the answer says.
    #[test]
    fn the_answer_names_the_priority_the_thread_got() {
        let got = std::thread::spawn(|| {
            let answer = raise_loop_thread();
            let policy = thread_priority::thread_schedule_policy().unwrap();
            (answer, policy)
        })
        .join()
        .unwrap();
        match got {
            (Ok(words), ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo)) => {
                assert!(words.contains("SCHED_FIFO"), "{words}")
            }
            (Ok(words), ThreadSchedulePolicy::Normal(_)) => {
                assert_eq!(words, "raised (nice -20)");
                // The nice value is per thread on Linux: this one's.
                let nice = unsafe { libc_getpriority() };
                assert_eq!(nice, -20);
            }
            (Err(why), ThreadSchedulePolicy::Normal(_)) => {
                assert!(why.contains("CAP_SYS_NICE"), "{why}")
            }
            other => panic!("{other:?}"),
        }
    }

    /// The calling thread's nice value (`getpriority(PRIO_PROCESS, 0)` is per thread on Linux).
    unsafe fn libc_getpriority() -> i32 {
        unsafe extern "C" {
            fn getpriority(which: i32, who: u32) -> i32;
        }
        unsafe { getpriority(0, 0) }
    }
}
