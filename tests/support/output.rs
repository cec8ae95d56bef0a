//! A finished command's output, shared by the root package's suites
//! (`#[path = "support/output.rs"] mod output;`).

use std::process::Output;

/// Its stdout then its stderr, as text.
pub(crate) fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}
