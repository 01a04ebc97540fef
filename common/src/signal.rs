//! Termination requests (SIGINT from Ctrl-C, SIGTERM): a process's one owner of both
//! signals. The handler only sets a flag, and every loop and wait stops at its next check.
//! iceoryx2 nodes are created with iceoryx2's own handling disabled, so nothing else
//! installs a handler over this one. The learner and the actor each install it first
//! thing in `main`.

use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    REQUESTED.store(true, Ordering::SeqCst);
}

/// Routes SIGINT and SIGTERM to the flag read by [`termination_requested`].
pub fn install() {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: a zeroed sigaction with an async-signal-safe handler (one atomic store)
        // and an empty mask is a valid argument to sigaction(2).
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_signal as *const () as libc::sighandler_t;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(sig, &action, std::ptr::null_mut());
        }
    }
}

/// True once SIGINT or SIGTERM arrived after [`install`].
pub fn termination_requested() -> bool {
    REQUESTED.load(Ordering::SeqCst)
}
