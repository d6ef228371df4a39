//! Test-only fault injection (cargo feature `fault-injection`): arms a panic inside the next
//! estimation job, so the fault-injection suite can check that the daemon survives one
//! (`docs/reliability.md`). Not built into a release daemon.

use std::sync::atomic::{AtomicU64, Ordering};

static PANICS: AtomicU64 = AtomicU64::new(0);

/// Makes the next `n` estimation jobs panic.
pub fn panic_next_jobs(n: u64) {
    PANICS.store(n, Ordering::SeqCst);
}

/// Called at the start of each job (`what` it is): panics when armed.
pub(crate) fn maybe_panic(what: &str) {
    let armed = PANICS.fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| n.checked_sub(1)).is_ok();
    if armed {
        panic!("injected fault in `{what}`");
    }
}
