//! A `hotcell run` daemon on a cell with real backends, as the root
//! package's real-device suites start, watch and stop it
//! (`#[path = "support/daemon.rs"] mod daemon;`, beside
//! `#[path = "support/wait.rs"] mod wait;`).

use std::io::BufReader;
use std::path::Path;
use std::process::{Child, ChildStdout, Command, Stdio};

use crate::lines::read_line_containing;

/// A child process killed and reaped when dropped (a failing test leaves
/// no daemon or emulator behind).
pub(crate) struct Reaped(pub(crate) Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `hotcell run CONFIG --name CELL EXTRA…` (its stderr to `stderr`), a
/// cell with real backends on one CAN bus, once it is waiting for a
/// controller.
pub(crate) fn start_daemon(
    config: &Path,
    cell: &str,
    stderr: &Path,
    extra: &[&str],
) -> (Reaped, BufReader<ChildStdout>) {
    let mut daemon = Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args([
            "run",
            config.to_str().unwrap(),
            "--name",
            cell,
            "--duration",
            "120",
            "--heartbeat-deadline",
            "50",
        ])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(stderr).unwrap())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(daemon.stdout.take().unwrap());
    let daemon = Reaped(daemon);
    let first = read_line_containing(&mut out, "hotcell run: cell ");
    assert!(first.contains("real backends, 1 CAN buses"), "{first}");
    read_line_containing(&mut out, "waiting for a controller");
    (daemon, out)
}

/// SIGTERM: exit 0 in the safe state; nothing panicked. Returns stderr.
pub(crate) fn stop_daemon(
    mut daemon: Reaped,
    out: &mut impl std::io::BufRead,
    stderr: &Path,
) -> String {
    let st = Command::new("kill")
        .args(["-TERM", &daemon.0.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let status = daemon.0.wait().unwrap();
    let errors = std::fs::read_to_string(stderr).unwrap();
    assert!(status.success(), "daemon exit {status}: {errors}");
    let last = read_line_containing(out, "stopped at cycle");
    assert!(last.contains("in the safe state"), "{last}");
    assert!(!errors.contains("panicked"), "{errors}");
    errors
}

/// `hotcell status --name CELL`'s output (it must succeed).
pub(crate) fn status(cell: &str) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args(["status", "--name", cell])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{out}");
    out
}
