//! Compute threads yield to the async runtime: decoding, preprocessing and inference run at a
//! lower scheduling priority than the threads that accept connections and answer, so that when
//! the cores are saturated a refusal (429), a health probe or a WebSocket control message is not
//! queued behind seconds of CPU work. The compute threads still get every cycle nobody else
//! wants, so throughput does not change.

use std::cell::Cell;

/// How much lower than the runtime's threads (a nice value: 0 is normal, 19 the lowest).
const COMPUTE_NICE: i32 = 10;

thread_local! {
    /// Whether this thread has been lowered already (blocking threads are reused).
    static LOWERED: Cell<bool> = const { Cell::new(false) };
}

/// Lowers the calling thread's priority, once per thread. Linux keeps the nice value per thread;
/// where it cannot be changed the thread simply keeps its priority.
pub(crate) fn lower_this_thread() {
    LOWERED.with(|done| {
        if !done.replace(true) {
            // SAFETY: setpriority only reads its arguments; `0` names the calling thread on Linux.
            let _ = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, COMPUTE_NICE) };
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lowered_thread_runs_at_the_compute_nice_value_and_others_do_not() {
        let nice = || unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) };
        let before = std::thread::spawn(nice).join().unwrap();
        let lowered = std::thread::spawn(move || {
            lower_this_thread();
            lower_this_thread();
            nice()
        })
        .join()
        .unwrap();
        assert_eq!(lowered, (before + COMPUTE_NICE).min(19));
        assert_eq!(std::thread::spawn(nice).join().unwrap(), before, "other threads keep their priority");
    }
}
