//! Ctrl-C, SIGTERM and SIGHUP: a watcher thread receives them (they are blocked in every
//! other thread, so no handler runs at an arbitrary point). A batch job that can stop
//! cleanly between files holds a [`Cooperate`] guard and polls [`interrupted`]; without
//! one, or on a second signal, the watcher removes this process's registered temporary
//! files and exits with status 128 + the signal number.
use std::sync::atomic::{AtomicI32, AtomicUsize, Ordering};

/// The first signal received (0: none).
static SIGNAL: AtomicI32 = AtomicI32::new(0);
/// How many [`Cooperate`] guards are alive.
static COOPERATING: AtomicUsize = AtomicUsize::new(0);

/// The signal that asked this process to stop, if one did.
pub fn interrupted() -> Option<i32> {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// The exit status for a process stopped by `signal` (the shell's convention).
pub fn exit_status(signal: i32) -> u8 {
    (128 + signal).clamp(0, 255) as u8
}

/// While alive, the first interrupt only sets [`interrupted`]: the holder stops at its next
/// safe point (a batch of files written and journaled) and exits itself.
pub struct Cooperate(());

impl Cooperate {
    pub fn new() -> Cooperate {
        COOPERATING.fetch_add(1, Ordering::SeqCst);
        Cooperate(())
    }
}

impl Default for Cooperate {
    fn default() -> Self {
        Cooperate::new()
    }
}

impl Drop for Cooperate {
    fn drop(&mut self) {
        COOPERATING.fetch_sub(1, Ordering::SeqCst);
    }
}

/// Records a signal and says whether the process must exit now (no cooperating job, or
/// a second signal); kept apart from the waiting so it can be tested.
fn exit_now(signal: i32) -> bool {
    let first = SIGNAL
        .compare_exchange(0, signal, Ordering::SeqCst, Ordering::SeqCst)
        .is_ok();
    !(first && COOPERATING.load(Ordering::SeqCst) > 0)
}

/// Blocks SIGINT, SIGTERM and SIGHUP in the calling thread (and so in every thread it
/// starts afterwards) and starts the watcher. Call first thing in `main`, before any
/// thread exists. Elsewhere than on Unix this does nothing: the default handling stays.
pub fn install() {
    #[cfg(unix)]
    unix::install();
}

#[cfg(unix)]
mod unix {
    use super::exit_now;

    fn signal_set() -> libc::sigset_t {
        // SAFETY: sigemptyset/sigaddset initialise and fill a local set.
        unsafe {
            let mut set: libc::sigset_t = std::mem::zeroed();
            libc::sigemptyset(&mut set);
            libc::sigaddset(&mut set, libc::SIGINT);
            libc::sigaddset(&mut set, libc::SIGTERM);
            libc::sigaddset(&mut set, libc::SIGHUP);
            set
        }
    }

    pub fn install() {
        let set = signal_set();
        // SAFETY: changes this thread's signal mask; threads started later inherit it.
        let r = unsafe { libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut()) };
        if r != 0 {
            return;
        }
        let spawned = std::thread::Builder::new()
            .name("fmgpu-signals".into())
            .spawn(move || loop {
                let mut sig: libc::c_int = 0;
                // SAFETY: waits for one of the blocked signals of `set`.
                if unsafe { libc::sigwait(&set, &mut sig) } != 0 {
                    continue;
                }
                if exit_now(sig) {
                    crate::fsutil::remove_registered_temps();
                    std::process::exit(super::exit_status(sig) as i32);
                }
                eprintln!(
                    "\ninterrupted: stopping after the files in progress (again to stop at once)"
                );
            });
        if spawned.is_err() {
            // No watcher: give the signals back their default handling.
            // SAFETY: as above.
            unsafe { libc::pthread_sigmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut()) };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cooperating_job_sees_the_first_signal_and_the_second_stops_it() {
        let guard = Cooperate::new();
        assert_eq!(interrupted(), None);
        assert!(!exit_now(15), "the first signal only asks the job to stop");
        assert_eq!(interrupted(), Some(15));
        assert!(exit_now(2), "the second stops the process");
        assert_eq!(
            interrupted(),
            Some(15),
            "the first signal is the one reported"
        );
        drop(guard);
        assert_eq!(exit_status(15), 143);
        assert_eq!(exit_status(2), 130);
        SIGNAL.store(0, Ordering::SeqCst);
    }
}
