//! SIGTERM and SIGINT (a systemd stop, Ctrl-C) as a request, not a kill: the handler
//! only records the signal; each process's loop sees it and ends safely (the arm holds,
//! stops, and the process exits 0).

use std::sync::atomic::{AtomicI32, Ordering};

static SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn record(sig: libc::c_int) {
    // Async-signal-safe: one atomic store.
    SIGNAL.store(sig, Ordering::SeqCst);
}

/// Route SIGTERM and SIGINT to the request flag.
pub fn install() {
    // SAFETY: installs a handler that performs one atomic store.
    unsafe {
        libc::signal(libc::SIGTERM, record as *const () as libc::sighandler_t);
        libc::signal(libc::SIGINT, record as *const () as libc::sighandler_t);
    }
}

/// The signal that asked this process to end, if any ("SIGTERM", "SIGINT").
pub fn requested() -> Option<&'static str> {
    match SIGNAL.load(Ordering::Relaxed) {
        0 => None,
        libc::SIGTERM => Some("SIGTERM"),
        libc::SIGINT => Some("SIGINT"),
        _ => Some("a signal"),
    }
}

/// Run a process's loop with the handler installed. An error once a signal asked the
/// process to end is how the loop ended (a wait the signal interrupted, a peer that
/// stopped): said on stderr under `name`, and the process ends well.
pub fn until_signal<E: std::fmt::Display>(name: &str, run: impl FnOnce() -> Result<(), E>) -> Result<(), E> {
    install();
    match run() {
        Err(e) if requested().is_some() => {
            eprintln!("{name}: stopping: {e}");
            Ok(())
        }
        r => r,
    }
}
