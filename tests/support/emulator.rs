//! `hotcell emulate …` as a child process, shared by the root package's
//! suites (`#[path = "support/emulator.rs"] mod emulator;`).

use std::io::BufRead as _;
use std::process::{Child, Command, Stdio};

/// A running `hotcell emulate …`, killed on drop.
pub(crate) struct Emulator {
    child: Child,
    /// The first line it printed (what it listens on), trimmed.
    pub(crate) first_line: String,
}

impl Emulator {
    /// Starts `hotcell ARGS…` and reads its first line.
    pub(crate) fn spawn(args: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_hotcell"))
            .args(args)
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let mut first_line = String::new();
        std::io::BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut first_line)
            .unwrap();
        Self {
            child,
            first_line: first_line.trim().to_owned(),
        }
    }

    /// What follows `prefix` on the first line.
    pub(crate) fn after(&self, prefix: &str) -> String {
        self.first_line
            .strip_prefix(prefix)
            .unwrap_or_else(|| panic!("no `{prefix}` line: {}", self.first_line))
            .to_owned()
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
