//! Waiting in the root package's daemon suites for a condition
//! (`#[path = "support/wait.rs"] mod wait;`; a line of a child's output:
//! `support/lines.rs`).

use std::time::{Duration, Instant};

/// How long a phase of a test may wait for the daemon.
pub(crate) const PHASE: Duration = Duration::from_secs(30);

/// `f`'s first `Some`, polled every millisecond for up to [`PHASE`].
pub(crate) fn wait_for<T>(what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(start.elapsed() < PHASE, "gave up waiting for {what}");
        std::thread::sleep(Duration::from_millis(1));
    }
}
