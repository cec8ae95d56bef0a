//! Waiting in the root package's daemon suites: for a condition, for a
//! line of a child's output (`#[path = "support/wait.rs"] mod wait;`).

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

/// The next line of `r` containing `needle`.
pub(crate) fn read_line_containing(r: &mut impl std::io::BufRead, needle: &str) -> String {
    let mut line = String::new();
    loop {
        line.clear();
        let n = r.read_line(&mut line).unwrap();
        assert!(n > 0, "stream ended before a line containing `{needle}`");
        if line.contains(needle) {
            return line;
        }
    }
}
