//! Stop requests from SIGINT, SIGTERM and SIGUSR1: the handler only sets a flag (async-signal-safe);
//! the training loop polls it after every environment step, writes a checkpoint and returns, so an
//! interrupted run resumes without losing or repeating any step. SIGTERM is what a batch system sends
//! on preemption or cancellation, SIGUSR1 what Slurm sends before the time limit when asked to
//! (`sbatch --signal=USR1@SECONDS`).

use std::sync::atomic::{AtomicBool, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

/// Routes SIGINT, SIGTERM and SIGUSR1 to the stop flag (instead of killing the process).
pub fn install() {
    let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: `on_signal` only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
        libc::signal(libc::SIGUSR1, handler);
    }
}

/// True once a stop signal arrived (stays true).
pub fn stop_requested() -> bool {
    STOP.load(Ordering::SeqCst)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stop_signals_set_the_flag_and_do_not_kill_the_process() {
        install();
        for sig in [libc::SIGTERM, libc::SIGUSR1] {
            STOP.store(false, Ordering::SeqCst);
            // SAFETY: raising a signal whose handler was just installed.
            unsafe { libc::raise(sig) };
            assert!(stop_requested(), "signal {sig}");
        }
    }
}
