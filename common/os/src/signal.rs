//! Termination requests: a process's one owner of the signals that ask it to stop.
//! SIGINT (Ctrl-C), SIGTERM, SIGHUP (the terminal or ssh connection closed) and SIGQUIT
//! all mean "stop cleanly": the handler only sets a flag, and every loop and wait stops at
//! its next check, so a run still writes its checkpoint and `metrics.json`. SIGUSR1 and
//! SIGUSR2 mean nothing here and are ignored, so a stray one cannot kill a run either.
//! iceoryx2 nodes are created with iceoryx2's own handling disabled, so nothing else
//! installs a handler over this one. The learner and the actor each install it first
//! thing in `main`.

use std::sync::atomic::{AtomicI32, Ordering};

/// The signals that ask for a clean stop.
pub const STOP_SIGNALS: [libc::c_int; 4] =
    [libc::SIGINT, libc::SIGTERM, libc::SIGHUP, libc::SIGQUIT];

/// The signals that are ignored.
pub const IGNORED_SIGNALS: [libc::c_int; 2] = [libc::SIGUSR1, libc::SIGUSR2];

/// The first stop signal that arrived, or 0.
static REQUESTED: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    let _ = REQUESTED.compare_exchange(0, sig, Ordering::SeqCst, Ordering::SeqCst);
}

/// Routes the [`STOP_SIGNALS`] to the flag read by [`termination_requested`], ignores
/// the [`IGNORED_SIGNALS`], and makes a bus error say what it most likely is.
pub fn install() {
    name_bus_errors();
    for sig in STOP_SIGNALS {
        set_action(sig, on_signal as *const () as libc::sighandler_t);
    }
    for sig in IGNORED_SIGNALS {
        set_action(sig, libc::SIG_IGN);
    }
}

/// What a process says on stderr when it dies of a bus error.
const BUS_ERROR: &[u8] = b"bus error (SIGBUS): a page of shared memory could not be backed, most likely because /dev/shm is full (see `df -h /dev/shm`)\n";

extern "C" fn on_bus_error(_: libc::c_int) {
    // SAFETY: write(2) is async-signal-safe; the buffer is static.
    unsafe {
        libc::write(2, BUS_ERROR.as_ptr().cast(), BUS_ERROR.len());
    }
}

/// Makes a bus error (a write to shared memory that `/dev/shm` cannot back) say what it
/// most likely is before it kills the process as before: the handler runs once, and the
/// faulting write then meets the default action (exit status: signal 7).
fn name_bus_errors() {
    // SAFETY: as in `set_action`; SA_RESETHAND restores the default action on entry, so
    // the write that faulted kills the process when it runs again.
    unsafe {
        let mut action: libc::sigaction = std::mem::zeroed();
        action.sa_sigaction = on_bus_error as *const () as libc::sighandler_t;
        action.sa_flags = libc::SA_RESETHAND;
        libc::sigemptyset(&mut action.sa_mask);
        libc::sigaction(libc::SIGBUS, &action, std::ptr::null_mut());
    }
}

fn set_action(sig: libc::c_int, handler: libc::sighandler_t) {
    // SAFETY: a zeroed sigaction with either SIG_IGN or an async-signal-safe handler (one
    // atomic compare-exchange) and an empty mask is a valid argument to sigaction(2).
    unsafe {
        let mut action: libc::sigaction = std::mem::zeroed();
        action.sa_sigaction = handler;
        libc::sigemptyset(&mut action.sa_mask);
        libc::sigaction(sig, &action, std::ptr::null_mut());
    }
}

/// True once one of the [`STOP_SIGNALS`] arrived after [`install`].
pub fn termination_requested() -> bool {
    REQUESTED.load(Ordering::SeqCst) != 0
}

/// The name of the first stop signal that arrived ("SIGHUP"), if one did.
pub fn requested_signal() -> Option<&'static str> {
    match REQUESTED.load(Ordering::SeqCst) {
        0 => None,
        libc::SIGINT => Some("SIGINT"),
        libc::SIGTERM => Some("SIGTERM"),
        libc::SIGHUP => Some("SIGHUP"),
        libc::SIGQUIT => Some("SIGQUIT"),
        _ => Some("a stop signal"),
    }
}
