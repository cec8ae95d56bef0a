//! `hotcell control` (a controller in its own process) against `hotcell
//! run` on the sim cell, both as child processes: the teleautonomy cut out
//! of process gets the in-process figures bit for bit and its HAL tape
//! replays bit for bit; the cobot controller moves the platform under the
//! simulated operator's push in lockstep, stops on SIGTERM against a
//! free-running daemon (which then puts the cell in its safe state), and
//! its tapes replay; with no daemon both fail clearly. SIGTERM stops the
//! cut cleanly mid-cut (the arm held, the tape replaying, exit 1
//! "interrupted"). On a cell whose cobot is real (its CiA 402 drives on an
//! emulated slcan bus, a Net F/T emulator on the handle) the cobot
//! controller, built from the `[cobot]` alone, steers the drives and leaves
//! them at φ = 0.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

#[path = "support/lines.rs"]
mod lines;
#[path = "support/output.rs"]
mod output;
#[allow(dead_code)]
#[path = "support/real_cell.rs"]
mod real_cell;

use std::io::{BufReader, Read as _};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Output, Stdio};
use std::time::{Duration, Instant};

use lines::read_line_containing;

use hotcell_runtime::ipc::{
    self, CONTROL_OPERATOR_IDLE, CONTROL_OPERATOR_PUSH, Ipc, SAFETY_ARMED, SAFETY_SAFE,
    SafetyStateMsg, SimControlMsg,
};
use hotcell_runtime::supervisor::SafeReason;

const CONFIG: &str = "config/sim-cell.toml";
/// Liveness bound of each wait (not a timing assertion).
const PHASE: Duration = Duration::from_secs(120);

/// Kills the children when the test ends, however it ends.
struct Reap(Vec<Child>);

impl Drop for Reap {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// One daemon at a time (several at once on a 2-core machine starve each
/// other's loops).
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn out_dir() -> PathBuf {
    let d = root().join("target/hotcell-control-tests");
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `hotcell run` on the sim cell as `cell` with `extra`; returns once it
/// waits for a controller.
fn start_daemon(cell: &str, extra: &[&str]) -> (Child, BufReader<ChildStdout>) {
    let mut args = vec![
        "run",
        CONFIG,
        "--name",
        cell,
        "--heartbeat-deadline",
        "20",
        "--driver-deadline",
        "20",
    ];
    args.extend_from_slice(extra);
    let mut daemon = Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args(&args)
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(daemon.stdout.take().unwrap());
    read_line_containing(&mut out, "waiting for a controller");
    (daemon, out)
}

fn sigterm(c: &Child) {
    let st = Command::new("kill")
        .args(["-TERM", &c.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
}

/// SIGTERM to the daemon; its exit status and the rest of its output.
fn stop_daemon(mut daemon: Child, out: &mut BufReader<ChildStdout>) -> String {
    sigterm(&daemon);
    let st = daemon.wait().unwrap();
    let mut s = String::new();
    let _ = out.read_to_string(&mut s);
    assert!(st.success(), "daemon: {st}: {s}");
    s
}

fn hotcell(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_hotcell"));
    c.args(args).current_dir(root());
    c
}

/// `hotcell replay FILE`: succeeds, and the run `run` of kind `kind`
/// reproduced every command of its ticks; returns (ticks, commands).
fn replays(file: &Path, run: &str, kind: &str) -> (u64, u64) {
    let o = hotcell(&["replay", file.to_str().unwrap()])
        .output()
        .unwrap();
    let text = output::text(&o);
    assert!(o.status.success(), "hotcell replay: {text}");
    assert!(text.contains("reproduced bit for bit"), "{text}");
    let line = text
        .lines()
        .find(|l| l.starts_with(&format!("{run}: {kind}: ")))
        .unwrap_or_else(|| panic!("no run `{run}` of kind `{kind}`: {text}"));
    let words: Vec<&str> = line.split_whitespace().collect();
    let ticks: u64 = words[2].parse().unwrap();
    let commands: u64 = words[4].parse().unwrap();
    assert!(ticks > 0 && commands > 0, "{line}");
    (ticks, commands)
}

/// The ticks `hotcell control --record` reported writing.
fn recorded_ticks(stdout: &str) -> u64 {
    let line = stdout
        .lines()
        .find(|l| l.starts_with("recording: "))
        .unwrap_or_else(|| panic!("no recording line: {stdout}"));
    let (_, rest) = line.split_once(" runs, ").unwrap();
    rest.split_whitespace().next().unwrap().parse().unwrap()
}

/// The figures of a cut as exact bits, named as `hotcell control` prints
/// them.
fn metric_bits(m: &hotcell::teleauto::CutMetrics) -> Vec<(&'static str, u64)> {
    vec![
        ("path_rms_mm", m.path_rms_mm.to_bits()),
        ("path_max_mm", m.path_max_mm.to_bits()),
        ("orientation_err_deg", m.orientation_err_deg.to_bits()),
        ("orientation_max_deg", m.orientation_max_deg.to_bits()),
        ("depth_err_mm", m.depth_err_mm.to_bits()),
        ("duration_s", m.duration_s.to_bits()),
        ("jams", u64::from(m.jams)),
        ("recoveries", u64::from(m.recoveries)),
        ("completed", u64::from(m.completed)),
        ("dropout_hold_s", m.dropout_hold_s.to_bits()),
        ("dropout_motion_mm", m.dropout_motion_mm.to_bits()),
    ]
}

/// `hotcell control CONFIG teleauto-cut --record T.mcap` against `hotcell
/// run --lockstep --sim-control`: the cut completes with every figure
/// equal, bit for bit, to the in-process cut's on the same seed (the
/// demo's `teleautonomy.auto`), and `hotcell replay T.mcap` reproduces
/// every command of every recorded tick.
#[test]
fn the_teleauto_cut_out_of_process_matches_in_process_and_its_tape_replays() {
    let _serial = serial();
    use hotcell::teleauto::{CutParams, Driver, PerceivedPipe, run_cut};
    let config = hotcell::config::load(root().join(CONFIG)).unwrap();
    let reference = run_cut(
        &config,
        Driver::Teleautonomy,
        &CutParams::default(),
        &PerceivedPipe {
            config: config.clone(),
            sensor: None,
        },
    )
    .unwrap();
    let m = reference.metrics;
    assert!(m.completed, "the in-process cut completes: {m:?}");

    let cell = format!("sim-cell-control-cut-{}", std::process::id());
    let (daemon, mut out) = start_daemon(
        &cell,
        &["--sim-control", "--lockstep", "--lockstep-timeout", "10"],
    );
    let reap = Reap(vec![daemon]);
    let tape = out_dir().join(format!("cut-{}.mcap", std::process::id()));
    let o = hotcell(&[
        "control",
        CONFIG,
        "teleauto-cut",
        "--cell",
        &cell,
        "--record",
        tape.to_str().unwrap(),
        "--wait",
        "10",
    ])
    .output()
    .unwrap();
    let text = output::text(&o);
    assert!(o.status.success(), "hotcell control: {text}");
    let mut reap = reap;
    let daemon_out = stop_daemon(reap.0.pop().unwrap(), &mut out);
    println!("{text}{daemon_out}");
    assert!(text.contains("completed after"), "{text}");
    let line = text
        .lines()
        .find(|l| l.starts_with("bits "))
        .unwrap_or_else(|| panic!("no bits line: {text}"));
    let got: Vec<(String, u64)> = line
        .split_whitespace()
        .skip(1)
        .map(|kv| {
            let (k, v) = kv.split_once('=').unwrap();
            (k.to_owned(), u64::from_str_radix(v, 16).unwrap())
        })
        .collect();
    let want = metric_bits(&m);
    assert_eq!(got.len(), want.len(), "{line}");
    for ((gk, gv), (wk, wv)) in got.iter().zip(&want) {
        assert_eq!(gk, wk);
        assert_eq!(
            gv, wv,
            "{wk}: out of process {gv:#x}, in process {wv:#x} ({m:?})"
        );
    }
    let (ticks, commands) = replays(&tape, "control.teleauto-cut", "teleauto");
    assert_eq!(ticks, recorded_ticks(&text), "{text}");
    // One arm command per tick of the cut.
    assert_eq!(commands, ticks);
    let _ = std::fs::remove_file(&tape);
}

/// The platform displacement `hotcell control … cobot` printed, mm.
fn displacement(stdout: &str) -> nalgebra::Vector3<f64> {
    let line = stdout
        .lines()
        .find(|l| l.contains("platform displacement (estimated)"))
        .unwrap_or_else(|| panic!("no displacement: {stdout}"));
    let v: Vec<f64> = line
        .split(')')
        .nth(1)
        .unwrap()
        .split_whitespace()
        .take(3)
        .map(|x| x.parse().unwrap())
        .collect();
    nalgebra::Vector3::new(v[0], v[1], v[2])
}

/// The simulated operator's push along +x, N, and for how many cycles.
const PUSH: f64 = 0.5;
const PUSH_CYCLES: u64 = 300;

/// `hotcell control CONFIG cobot --cycles N --record C.mcap` against a
/// lockstep daemon: it arms the cell, tares the handle hands-off, and the
/// simulated operator's push along +x (asked by this test once the cell
/// has been armed for 100 cycles, for `PUSH_CYCLES`) moves the platform
/// along +x; it stops
/// after N cycles (exit 0) and `hotcell replay` reproduces every command.
#[test]
fn the_cobot_controller_out_of_process_follows_the_push_and_its_tape_replays() {
    let _serial = serial();
    let cell = format!("sim-cell-control-cobot-{}", std::process::id());
    let (daemon, mut out) = start_daemon(
        &cell,
        &["--sim-control", "--lockstep", "--lockstep-timeout", "2"],
    );
    let mut reap = Reap(vec![daemon]);
    let ipc = Ipc::new(false).unwrap();
    let safety = ipc
        .subscriber::<SafetyStateMsg>(&ipc::service_name(&cell, "daemon", "safety").unwrap())
        .unwrap();
    let control = ipc
        .publisher::<SimControlMsg>(&ipc::service_name(&cell, "daemon", "sim_control").unwrap())
        .unwrap();
    let tape = out_dir().join(format!("cobot-{}.mcap", std::process::id()));
    let cycles = 1500;
    let mut child = hotcell(&[
        "control",
        CONFIG,
        "cobot",
        "--cell",
        &cell,
        "--cycles",
        &cycles.to_string(),
        "--record",
        tape.to_str().unwrap(),
    ])
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let mut child_out = child.stdout.take().unwrap();
    let mut child_err = child.stderr.take().unwrap();
    reap.0.push(child);
    let started = Instant::now();
    let mut pushed_at = None;
    let mut released = false;
    let status = loop {
        if let Some(st) = reap.0[1].try_wait().unwrap() {
            break st;
        }
        if pushed_at.is_none()
            && let Some(s) = safety.latest().unwrap()
            && s.state == SAFETY_ARMED
            && s.cycle >= s.since_cycle + 100
        {
            control
                .publish(SimControlMsg::new(
                    1,
                    CONTROL_OPERATOR_PUSH,
                    "",
                    0,
                    0,
                    [PUSH, 0.0, 0.0, 0.0, 0.0, 0.0],
                ))
                .unwrap();
            pushed_at = Some(s.cycle - s.since_cycle);
        }
        // Hands off again after PUSH_CYCLES (within the workspace).
        if !released
            && let Some(p) = pushed_at
            && let Some(s) = safety.latest().unwrap()
            && s.state == SAFETY_ARMED
            && s.cycle >= s.since_cycle + p + PUSH_CYCLES
        {
            control
                .publish(SimControlMsg::new(
                    2,
                    CONTROL_OPERATOR_IDLE,
                    "",
                    0,
                    0,
                    [0.0; 6],
                ))
                .unwrap();
            released = true;
        }
        assert!(
            started.elapsed() < PHASE,
            "the cobot controller did not end"
        );
        std::thread::sleep(Duration::from_micros(200));
    };
    let mut text = String::new();
    child_out.read_to_string(&mut text).unwrap();
    child_err.read_to_string(&mut text).unwrap();
    println!("{text}(push asked after {pushed_at:?} armed cycles)");
    assert!(status.success(), "hotcell control: {status}: {text}");
    let pushed_at = pushed_at.expect("the push was asked while the controller ran");
    assert!(
        pushed_at + PUSH_CYCLES + 100 < cycles,
        "the push came too late to tell: {pushed_at}"
    );
    assert!(
        text.contains(&format!("stopped after {cycles} cycles")),
        "{text}"
    );
    let d = displacement(&text);
    assert!(d.norm() > 0.5, "the push moves the platform: {d:?} mm");
    // Mostly along the push (the simulated operator has a bias and tremor).
    assert!(d.x / d.norm() > 0.85, "along the push: {d:?} mm");
    let (ticks, commands) = replays(&tape, "control.cobot", "cobot");
    assert_eq!(ticks, cycles);
    assert_eq!(ticks, recorded_ticks(&text));
    // Six wheel angles and the cylinder's speed per tick.
    assert_eq!(commands, 7 * ticks);
    reap.0.pop();
    let _ = stop_daemon(reap.0.pop().unwrap(), &mut out);
    let _ = std::fs::remove_file(&tape);
}

/// Against a free-running daemon, `hotcell control CONFIG cobot` runs
/// until SIGTERM (exit 0, its tape finished and replaying bit for bit);
/// its heartbeat stopping then puts the cell in its safe state for the
/// late controller. The teleauto cut is refused against it (it needs
/// lockstep).
#[test]
fn the_cobot_controller_stops_on_sigterm_and_the_daemon_goes_safe() {
    let _serial = serial();
    let cell = format!("sim-cell-control-free-{}", std::process::id());
    let (daemon, mut out) = start_daemon(&cell, &[]);
    let mut reap = Reap(vec![daemon]);
    let ipc = Ipc::new(false).unwrap();
    let safety = ipc
        .subscriber::<SafetyStateMsg>(&ipc::service_name(&cell, "daemon", "safety").unwrap())
        .unwrap();
    let tape = out_dir().join(format!("cobot-free-{}.mcap", std::process::id()));
    let mut child = hotcell(&[
        "control",
        CONFIG,
        "cobot",
        "--cell",
        &cell,
        "--record",
        tape.to_str().unwrap(),
    ])
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let mut child_out = BufReader::new(child.stdout.take().unwrap());
    let mut child_err = child.stderr.take().unwrap();
    reap.0.push(child);
    let armed = read_line_containing(&mut child_out, "armed at cycle");
    // Let it control the cell for 300 cycles.
    let started = Instant::now();
    loop {
        if let Some(s) = safety.latest().unwrap() {
            assert_eq!(s.state, SAFETY_ARMED, "{armed}: {}", s.text());
            if s.cycle >= s.since_cycle + 300 {
                break;
            }
        }
        assert!(started.elapsed() < PHASE, "the cell did not stay armed");
        std::thread::sleep(Duration::from_millis(1));
    }
    let child = reap.0.pop().unwrap();
    sigterm(&child);
    let mut child = child;
    let status = child.wait().unwrap();
    let mut text = String::new();
    child_out.read_to_string(&mut text).unwrap();
    child_err.read_to_string(&mut text).unwrap();
    println!("{armed}{text}");
    assert!(status.success(), "hotcell control: {status}: {text}");
    assert!(text.contains("stopped: SIGINT/SIGTERM"), "{text}");
    let (ticks, _) = replays(&tape, "control.cobot", "cobot");
    // One tick per daemon cycle it saw (free-running, it may skip some).
    assert!(ticks > 0, "{ticks} ticks");
    assert_eq!(ticks, recorded_ticks(&text));
    // The controller is gone: the heartbeat deadline trips the cell.
    let started = Instant::now();
    let tripped = loop {
        if let Some(s) = safety.latest().unwrap()
            && s.state == SAFETY_SAFE
        {
            break s;
        }
        assert!(started.elapsed() < PHASE, "the cell stayed armed");
        std::thread::sleep(Duration::from_millis(1));
    };
    assert_eq!(
        SafeReason::from_code(tripped.reason),
        Some(SafeReason::ControllerLate),
        "{}",
        tripped.text()
    );
    // The cut needs lockstep: refused against this daemon, saying so.
    let o = hotcell(&["control", CONFIG, "teleauto-cut", "--cell", &cell])
        .output()
        .unwrap();
    let cut = output::text(&o);
    assert_eq!(o.status.code(), Some(1), "{cut}");
    assert!(cut.contains("needs a lockstep daemon"), "{cut}");
    let _ = stop_daemon(reap.0.pop().unwrap(), &mut out);
    let _ = std::fs::remove_file(&tape);
}

fn control_no_daemon(controller: &str) -> Output {
    let cell = format!("nobody-{}-{controller}", std::process::id());
    hotcell(&[
        "control", CONFIG, controller, "--cell", &cell, "--wait", "0.5",
    ])
    .output()
    .unwrap()
}

/// With no daemon for the cell, each controller exits 1 naming the
/// service it waited on and the cell.
#[test]
fn without_a_daemon_the_controllers_fail_clearly() {
    for controller in ["teleauto-cut", "cobot"] {
        let o = control_no_daemon(controller);
        let text = output::text(&o);
        assert_eq!(o.status.code(), Some(1), "{controller}: {text}");
        let cell = format!("nobody-{}-{controller}", std::process::id());
        assert!(
            text.contains(&format!(
                "no daemon answers on `hotcell/{cell}/daemon/safety`"
            )),
            "{text}"
        );
        assert!(text.contains("is `hotcell run` running"), "{text}");
    }
}

/// The daemon publishes its run facts on `daemon/info` (history: a
/// client joining later gets them): `hotcell status` prints them, and
/// `hotcell control` takes the daemon's seed (`hotcell run --seed 11`, not
/// the config's 1) when `--seed` is not given; the teleauto cut refuses
/// another (exit 2, naming both), the cobot controller only warns.
#[test]
fn controllers_take_the_daemons_seed_and_the_cut_refuses_another() {
    let _serial = serial();
    let cell = format!("sim-cell-control-seed-{}", std::process::id());
    let (daemon, mut out) = start_daemon(
        &cell,
        &[
            "--seed",
            "11",
            "--sim-control",
            "--lockstep",
            "--lockstep-timeout",
            "2",
        ],
    );
    let mut reap = Reap(vec![daemon]);
    // Well after the start: the facts come as the service's history.
    std::thread::sleep(Duration::from_millis(300));
    let o = hotcell(&["status", "--name", &cell]).output().unwrap();
    let text = output::text(&o);
    assert!(o.status.success(), "{text}");
    assert!(
        text.contains("daemon: seed 11, 1000 Hz (period 1000000 ns), lockstep, simulated backends, sim-control, pid "),
        "{text}"
    );
    let o = hotcell(&[
        "control",
        CONFIG,
        "teleauto-cut",
        "--cell",
        &cell,
        "--seed",
        "12",
        "--wait",
        "5",
    ])
    .output()
    .unwrap();
    let text = output::text(&o);
    assert_eq!(o.status.code(), Some(2), "{text}");
    assert!(
        text.contains("--seed 12 is not the daemon's seed 11"),
        "{text}"
    );
    let cobot = |extra: &[&str]| {
        let mut args = vec![
            "control", CONFIG, "cobot", "--cell", &cell, "--cycles", "5", "--wait", "5",
        ];
        args.extend_from_slice(extra);
        let o = hotcell(&args).output().unwrap();
        let text = output::text(&o);
        assert!(o.status.success(), "{text}");
        text
    };
    let text = cobot(&[]);
    assert!(text.contains("hotcell control: seed 11\n"), "{text}");
    assert!(!text.contains("warning"), "{text}");
    let text = cobot(&["--seed", "12"]);
    assert!(text.contains("hotcell control: seed 12\n"), "{text}");
    assert!(
        text.contains("warning: --seed 12 is not the daemon's seed 11"),
        "{text}"
    );
    stop_daemon(reap.0.pop().unwrap(), &mut out);
}

/// A bad config is exit 2, before any daemon is looked for.
#[test]
fn a_bad_config_is_exit_2() {
    let o = hotcell(&["control", "no/such/cell.toml", "cobot", "--wait", "0.1"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", output::text(&o));
}

/// `hotcell run --record-dir DIR --record-keep 2`: every run records into
/// its own zstd-compressed file `DIR/<cell>-YYYYmmddTHHMMSSZ[-N].mcap`
/// (the run's metadata naming the cell and its seed), the oldest beyond
/// two deleted; `--no-record` records nothing. The same from a config's
/// `[recording]` section alone (its directory, keep count and
/// compression), the command line overriding it key by key; a garbage
/// value there is exit 2 naming the key.
#[test]
fn every_run_records_into_the_recording_directory_the_oldest_pruned() {
    let _serial = serial();
    let cell = format!("sim-cell-control-rec-{}", std::process::id());
    let dir = out_dir().join(format!("recordings-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let files_in = |dir: &Path| {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .map(|d| {
                d.map(|e| e.unwrap().file_name().into_string().unwrap())
                    .collect()
            })
            .unwrap_or_default();
        v.sort();
        v
    };
    let files = || files_in(&dir);
    let run = |extra: &[&str]| {
        let mut args = vec![
            "run",
            CONFIG,
            "--name",
            &cell,
            "--duration",
            "0.2",
            "--record-dir",
            dir.to_str().unwrap(),
            "--record-keep",
            "2",
        ];
        args.extend_from_slice(extra);
        let o = hotcell(&args).output().unwrap();
        let text = output::text(&o);
        assert!(o.status.success(), "{text}");
        text
    };
    let text = run(&["--no-record"]);
    assert!(!text.contains("recording to"), "{text}");
    assert!(files().is_empty(), "{:?}", files());
    let mut seen = Vec::new();
    for _ in 0..3 {
        let text = run(&[]);
        let line = text
            .lines()
            .find(|l| l.contains("hotcell run: recording to "))
            .unwrap_or_else(|| panic!("{text}"));
        assert!(line.contains("(zstd chunks)"), "{line}");
        let recorded = text.lines().find(|l| l.contains("recorded ")).unwrap();
        assert!(recorded.contains("(0 dropped)"), "{recorded}");
        let path = PathBuf::from(
            line.trim_start_matches("hotcell run: recording to ")
                .split(" (")
                .next()
                .unwrap(),
        );
        assert!(recorded.contains(path.to_str().unwrap()), "{recorded}");
        let name = path.file_name().unwrap().to_str().unwrap().to_owned();
        let stamp = name
            .strip_prefix(&format!("{cell}-"))
            .unwrap_or_else(|| panic!("{name}"));
        assert_eq!(stamp.as_bytes()[8], b'T', "{name}");
        assert_eq!(stamp.as_bytes()[15], b'Z', "{name}");
        let rec = hotcell_runtime::record::Recording::read(&path).unwrap();
        assert_eq!(rec.metadata["hotcell-run"]["cell"], cell);
        assert_eq!(rec.metadata["hotcell-run"]["seed"], "1", "sim-cell.toml's");
        assert!(!rec.messages.is_empty());
        seen.push(name);
    }
    // The newest two are kept.
    let mut newest = seen[1..].to_vec();
    newest.sort();
    assert_eq!(files(), newest, "runs {seen:?}");
    let _ = std::fs::remove_dir_all(&dir);

    // The config's `[recording]`, no recording flag: its directory, its
    // keep count (1) and compression (none).
    let pid = std::process::id();
    let cfg_dir = out_dir().join(format!("recordings-cfg-{pid}"));
    let _ = std::fs::remove_dir_all(&cfg_dir);
    let sim_cell = std::fs::read_to_string(root().join(CONFIG)).unwrap();
    let with_recording = |name: &str, section: &str| {
        let path = out_dir().join(format!("{name}-{pid}.toml"));
        std::fs::write(&path, format!("{sim_cell}\n[recording]\n{section}\n")).unwrap();
        path
    };
    let cfg = with_recording(
        "recording",
        &format!(
            "directory = \"{}\"\nkeep = 1\ncompression = \"none\"",
            cfg_dir.display()
        ),
    );
    let run_cfg = |extra: &[&str]| {
        let mut args = vec![
            "run",
            cfg.to_str().unwrap(),
            "--name",
            &cell,
            "--duration",
            "0.2",
        ];
        args.extend_from_slice(extra);
        let o = hotcell(&args).output().unwrap();
        let text = output::text(&o);
        assert!(o.status.success(), "{text}");
        let line = text
            .lines()
            .find(|l| l.contains("hotcell run: recording to "))
            .unwrap_or_else(|| panic!("{text}"))
            .to_owned();
        let name = PathBuf::from(
            line.trim_start_matches("hotcell run: recording to ")
                .split(" (")
                .next()
                .unwrap(),
        );
        assert_eq!(name.parent(), Some(cfg_dir.as_path()), "{line}");
        (line, name.file_name().unwrap().to_str().unwrap().to_owned())
    };
    let (line, first) = run_cfg(&[]);
    assert!(line.contains("(none chunks)"), "{line}");
    assert_eq!(files_in(&cfg_dir), std::slice::from_ref(&first));
    let (_, second) = run_cfg(&[]);
    assert_ne!(first, second);
    assert_eq!(
        files_in(&cfg_dir),
        std::slice::from_ref(&second),
        "keep = 1"
    );
    // The command line overrides the section key by key.
    let (line, third) = run_cfg(&["--record-keep", "2", "--record-compression", "zstd"]);
    assert!(line.contains("(zstd chunks)"), "{line}");
    let mut kept = vec![second, third];
    kept.sort();
    assert_eq!(files_in(&cfg_dir), kept, "--record-keep 2");
    let text = output::text(
        &hotcell(&[
            "run",
            cfg.to_str().unwrap(),
            "--no-record",
            "--name",
            &cell,
            "--duration",
            "0.1",
        ])
        .output()
        .unwrap(),
    );
    assert!(!text.contains("recording to"), "{text}");
    assert_eq!(files_in(&cfg_dir).len(), 2);
    // A garbage value: exit 2, before anything runs, naming the key.
    let bad = with_recording("recording-bad", "directory = \"x\"\ncompression = \"lz4\"");
    let o = hotcell(&["run", bad.to_str().unwrap(), "--duration", "0.1"])
        .output()
        .unwrap();
    let text = output::text(&o);
    assert_eq!(o.status.code(), Some(2), "{text}");
    assert!(
        text.contains("unknown compression `lz4` for [recording], expected one of: none, zstd"),
        "{text}"
    );
    for f in [&cfg, &bad] {
        let _ = std::fs::remove_file(f);
    }
    let _ = std::fs::remove_dir_all(&cfg_dir);
}

/// `hotcell control CONFIG teleauto-cut --record T.mcap`, SIGTERM'd in
/// the middle of the cut (once it has sent 300 moving arm commands): it
/// stops at the next lockstep cycle, exit 1 saying "interrupted"; its last
/// arm command holds the arm (zero joint velocity); the tape is finished
/// and `hotcell replay` reproduces every recorded tick bit for bit.
#[test]
fn the_teleauto_cut_stops_cleanly_on_sigterm() {
    use hotcell_runtime::ipc::{ARM_MODE_VELOCITY, ArmCommandMsg};
    let _serial = serial();
    let cell = format!("sim-cell-control-cut-int-{}", std::process::id());
    let (daemon, mut out) = start_daemon(
        &cell,
        &["--sim-control", "--lockstep", "--lockstep-timeout", "10"],
    );
    let mut reap = Reap(vec![daemon]);
    let ipc = Ipc::new(false).unwrap();
    let commands = ipc
        .subscriber::<ArmCommandMsg>(&ipc::service_name(&cell, "arm", "command").unwrap())
        .unwrap();
    let tape = out_dir().join(format!("cut-int-{}.mcap", std::process::id()));
    let mut child = hotcell(&[
        "control",
        CONFIG,
        "teleauto-cut",
        "--cell",
        &cell,
        "--record",
        tape.to_str().unwrap(),
        "--wait",
        "10",
    ])
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let mut child_out = child.stdout.take().unwrap();
    let mut child_err = child.stderr.take().unwrap();
    reap.0.push(child);
    let started = Instant::now();
    let mut moving = 0u32;
    let mut last = None;
    while moving < 300 {
        while let Some(m) = commands.next().unwrap() {
            if m.values.iter().any(|v| *v != 0.0) {
                moving += 1;
            }
            last = Some(m);
        }
        assert!(
            reap.0[1].try_wait().unwrap().is_none(),
            "the cut ended before the signal"
        );
        assert!(started.elapsed() < PHASE, "the cut did not start moving");
        std::thread::sleep(Duration::from_millis(1));
    }
    let mut child = reap.0.pop().unwrap();
    sigterm(&child);
    let status = child.wait().unwrap();
    let mut text = String::new();
    child_out.read_to_string(&mut text).unwrap();
    child_err.read_to_string(&mut text).unwrap();
    println!("{text}");
    assert_eq!(status.code(), Some(1), "hotcell control: {status}: {text}");
    assert!(text.contains("interrupted"), "{text}");
    assert!(!text.contains("panicked"), "{text}");
    while let Some(m) = commands.next().unwrap() {
        last = Some(m);
    }
    let last = last.unwrap();
    assert_eq!(last.mode, ARM_MODE_VELOCITY, "{last:?}");
    assert!(
        last.values.iter().all(|v| *v == 0.0),
        "the last command holds the arm: {last:?}"
    );
    let (ticks, commands) = replays(&tape, "control.teleauto-cut", "teleauto");
    assert_eq!(ticks, recorded_ticks(&text), "{text}");
    assert_eq!(commands, ticks);
    assert!(ticks >= 300, "{ticks} ticks");
    let _ = stop_daemon(reap.0.pop().unwrap(), &mut out);
    let _ = std::fs::remove_file(&tape);
}

/// The cobot of the real-cobot test, its backend `@COBOT@`: the reference
/// platform (as `config/sim-cell.toml`'s).
const REAL_COBOT: &str = r#"
[cobot]
wheels = ["w0", "w1", "w2", "w3", "w4", "w5"]
cylinder = "cyl"
initial_pose = { xyz = [0.0, 0.0, 0.3], rpy = [0.0, 0.0, 0.0] }
steering_limits = { angle = [-1.4, 1.4], max_rate = 20.0 }
cylinder_limits = { max_velocity = 30.0, max_acceleration = 300.0 }
backend = @COBOT@

[cobot.geometry]
rails = [
    { origin = [0.14871672920607154, -0.019578928833007735, 0.0], direction = [0.0, 0.0, 1.0] },
    { origin = [0.14871672920607154, 0.019578928833007735, 0.0], direction = [0.0, 0.0, 1.0] },
    { origin = [-0.05740251485476342, 0.13858192987669302, 0.0], direction = [0.0, 0.0, 1.0] },
    { origin = [-0.09131421435130804, 0.1190030010436853, 0.0], direction = [0.0, 0.0, 1.0] },
    { origin = [-0.09131421435130813, -0.11900300104368523, 0.0], direction = [0.0, 0.0, 1.0] },
    { origin = [-0.057402514854763546, -0.13858192987669296, 0.0], direction = [0.0, 0.0, 1.0] },
]
platform_points = [
    [0.048700914320697654, -0.06346826722329882, 0.0],
    [0.048700914320697654, 0.06346826722329882, 0.0],
    [0.030614674589207188, 0.07391036260090295, 0.0],
    [-0.07931558890990484, 0.010442095377604125, 0.0],
    [-0.07931558890990484, -0.010442095377604106, 0.0],
    [0.030614674589207136, -0.07391036260090296, 0.0],
]
link_lengths = [0.25, 0.25, 0.25, 0.25, 0.25, 0.25]
stroke = [
    [-0.17487899579213073, 0.32512100420786927],
    [-0.17487899579213073, 0.32512100420786927],
    [-0.17487899579213073, 0.32512100420786927],
    [-0.17487899579213073, 0.32512100420786927],
    [-0.17487899579213073, 0.32512100420786927],
    [-0.17487899579213073, 0.32512100420786927],
]
"#;

/// The real cobot's node ids and encoder counts per rad (per rad/s).
const WHEEL_NODES: [u8; 6] = [11, 12, 13, 14, 15, 16];
const CYLINDER_NODE: u8 = 17;
const STEERING_COUNTS: f64 = 1e6;
const CYLINDER_COUNTS: f64 = 1e5;
/// Where the test parks the steering before the daemon starts, rad.
const PARKED: f64 = 0.3;

/// The cobot's six steering drives and its cylinder drive, emulated CiA
/// 402 nodes behind an slcan adapter on a pty ([`real_cell::CanRig`]),
/// their plants a simulated cobot, every wheel first steered to
/// [`PARKED`].
fn cobot_rig() -> real_cell::CanRig {
    use hotcell_can::canopen::NodeId;
    use hotcell_hal::wheel::SteeredWheel as _;
    use hotcell_sim::emulate::cia402::{Cia402Emulator, Cia402EmulatorConfig};
    use hotcell_sim::emulate::motor::{CylinderMotor, WheelMotor};
    let text = format!(
        "[cell]\nname = \"rig\"\nseed = 3\n{}",
        REAL_COBOT.replace("@COBOT@", r#"{ kind = "sim", cylinder_radius = 0.02 }"#)
    );
    let (sim, bus) = real_cell::sim_bus(&text);
    for i in 0..6 {
        sim.wheel(&format!("w{i}"))
            .unwrap()
            .command_angle(PARKED)
            .unwrap();
    }
    for _ in 0..100 {
        sim.step(Duration::from_millis(1));
    }
    for i in 0..6 {
        let a = sim.wheel(&format!("w{i}")).unwrap().state().unwrap().angle;
        assert!((a - PARKED).abs() < 1e-9, "w{i} parked at {a}");
    }
    let node = |n: u8| NodeId::try_new(n).unwrap();
    let mut wheels: Vec<_> = WHEEL_NODES
        .iter()
        .enumerate()
        .map(|(i, n)| {
            Cia402Emulator::new(
                &bus,
                WheelMotor::new(sim.wheel(&format!("w{i}")).unwrap()),
                |_| {},
                Cia402EmulatorConfig {
                    node: node(*n),
                    position_counts_per_unit: STEERING_COUNTS,
                    velocity_counts_per_unit: STEERING_COUNTS,
                    ..Cia402EmulatorConfig::default()
                },
            )
        })
        .collect();
    let mut cylinder = Cia402Emulator::new(
        &bus,
        CylinderMotor::new(sim.cylinder("cyl").unwrap()),
        |_| {},
        Cia402EmulatorConfig {
            node: node(CYLINDER_NODE),
            position_counts_per_unit: CYLINDER_COUNTS,
            velocity_counts_per_unit: CYLINDER_COUNTS,
            ..Cia402EmulatorConfig::default()
        },
    );
    real_cell::CanRig::start(&bus, sim, move || {
        for e in &mut wheels {
            e.advance(Duration::ZERO);
        }
        cylinder.advance(Duration::ZERO);
    })
}

/// `hotcell emulate netft` on a loopback port: the child and its address.
fn spawn_netft() -> (Child, String) {
    let mut child = hotcell(&["emulate", "netft", "--bind", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let line = read_line_containing(&mut out, "netft: ");
    let address = line.trim().strip_prefix("netft: ").unwrap().to_owned();
    (child, address)
}

/// `hotcell run` on a cell whose cobot is real (its six steering drives
/// and its cylinder drive CiA 402 nodes over CANopen on an slcan pty, its
/// handle sensor a Net F/T, all emulated) and `hotcell control CONFIG
/// cobot --cycles N --record C.mcap` against it: the controller's config
/// comes from the `[cobot]` (no simulated cobot anywhere in either
/// process; the handle monitor's 250 ms is its staleness bound: the Net
/// F/T emulator, paced by 1 ms sleeps on a loaded machine, sends in bursts
/// with gaps of tens of cycles; SYNC every 20 ms, its TPDOs waited for
/// 100 ms, for the same reason); it arms the cell, tares the handle
/// sensor and ticks N cycles (exit 0); the drives, parked at φ = 0.3 rad
/// before the daemon started, are at φ = 0 (the daemon's
/// `cobot/wheel_states`) after its exit, the cell still armed, and its tape
/// replays bit for bit (rebuilt from the tape's config text).
#[test]
fn the_cobot_controller_runs_a_real_cobot_and_returns_its_wheels_to_zero() {
    use hotcell_runtime::ipc::WheelStatesMsg;
    let _serial = serial();
    let rig = cobot_rig();
    let (netft, address) = spawn_netft();
    let mut reap = Reap(vec![netft]);
    let cell = format!("real-cobot-control-{}", std::process::id());
    let dir = real_cell::temp_dir("control", "real-cobot");
    let config = dir.join("cell.toml");
    let backend = format!(
        r#"{{ kind = "canopen", port = "{}", bitrate = 1000000, wheel_node_ids = {WHEEL_NODES:?}, cylinder_node_id = {CYLINDER_NODE}, sync_period = 0.02, heartbeat = {}, steering_counts_per_rad = {STEERING_COUNTS:?}, cylinder_counts_per_rad = {CYLINDER_COUNTS:?}, cylinder_radius = 0.02 }}"#,
        rig.path,
        real_cell::HEARTBEAT
    );
    std::fs::write(
        &config,
        format!(
            r#"[cell]
name = "{cell}"
seed = 5
physics_step = 0.001
{}
[[force_sensor]]
name = "handle-ft"
measures = "cobot-handle"
monitor = {{ max_age = 0.25, max_repeats = 50 }}
backend = {{ kind = "netft", address = "{address}", counts_per_force = 1000000, counts_per_torque = 1000000, rate = 1000, timeout = 0.2, force_range = 290.0, torque_range = 10.0 }}
"#,
            REAL_COBOT.replace("@COBOT@", &backend)
        ),
    )
    .unwrap();
    let config_path = config.to_str().unwrap();
    // The cell stays armed after the controller's exit (a long heartbeat
    // deadline): the wheels' φ = 0 is its last command, not the safe state.
    let mut daemon = hotcell(&[
        "run",
        config_path,
        "--heartbeat-deadline",
        "100000",
        "--no-record",
    ])
    .stdout(Stdio::piped())
    .stderr(Stdio::null())
    .spawn()
    .unwrap();
    let mut out = BufReader::new(daemon.stdout.take().unwrap());
    reap.0.push(daemon);
    let first = read_line_containing(&mut out, "hotcell run: cell ");
    assert!(first.contains("real backends"), "{first}");
    read_line_containing(&mut out, "waiting for a controller");
    let ipc = Ipc::new(false).unwrap();
    let svc = |d: &str, s: &str| ipc::service_name(&cell, d, s).unwrap();
    let states = ipc
        .subscriber::<WheelStatesMsg>(&svc("cobot", "wheel_states"))
        .unwrap();
    let safety = ipc
        .subscriber::<SafetyStateMsg>(&svc("daemon", "safety"))
        .unwrap();
    let newest = |what: &str| {
        let started = Instant::now();
        loop {
            if let Some(m) = states.latest().unwrap() {
                return m;
            }
            assert!(started.elapsed() < PHASE, "no wheel states {what}");
            std::thread::sleep(Duration::from_millis(1));
        }
    };
    let first = newest("before the controller");
    let tape = out_dir().join(format!("real-cobot-{}.mcap", std::process::id()));
    let cycles = 2000;
    let mut child = hotcell(&[
        "control",
        config_path,
        "cobot",
        "--cycles",
        &cycles.to_string(),
        "--record",
        tape.to_str().unwrap(),
    ])
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let mut child_out = child.stdout.take().unwrap();
    let mut child_err = child.stderr.take().unwrap();
    reap.0.push(child);
    // The first daemon cycle whose wheel states are all at φ = 0.
    let at_zero = |m: &WheelStatesMsg| m.angle[..6].iter().all(|a| a.abs() < 1e-4);
    let mut zero_at = None;
    let started = Instant::now();
    let status = loop {
        while let Some(m) = states.next().unwrap() {
            if zero_at.is_none() && at_zero(&m) {
                zero_at = Some(m.cycle);
            }
        }
        if let Some(st) = reap.0[2].try_wait().unwrap() {
            break st;
        }
        assert!(started.elapsed() < PHASE, "the controller did not end");
        std::thread::sleep(Duration::from_millis(1));
    };
    reap.0.pop();
    let mut text = String::new();
    child_out.read_to_string(&mut text).unwrap();
    child_err.read_to_string(&mut text).unwrap();
    println!("{text}");
    assert!(status.success(), "hotcell control: {status}: {text}");
    assert!(
        text.contains(&format!("stopped after {cycles} cycles")),
        "{text}"
    );
    assert!(text.contains("armed at cycle"), "{text}");
    // The drives left their parked φ = 0.3 rad (the daemon's safe state
    // steers to φ = 0 before arming; at rest the controller commands φ =
    // 0, and at its exit too): at φ = 0 while it ran and after its exit,
    // the cell still armed by the gone controller.
    let zero_at = zero_at.expect("the wheels reached φ = 0 while it ran");
    println!(
        "first wheel states at cycle {} (φ = {:?}); all at φ = 0 from cycle {zero_at}",
        first.cycle,
        &first.angle[..6]
    );
    let end = newest("after the controller");
    assert!(at_zero(&end), "{end:?}");
    let s = safety.latest().unwrap().unwrap();
    assert_eq!(s.state, SAFETY_ARMED, "{}", s.text());
    let (ticks, commands) = replays(&tape, "control.cobot", "cobot");
    assert_eq!(ticks, recorded_ticks(&text));
    assert_eq!(commands, 7 * ticks);
    let daemon = reap.0.pop().unwrap();
    let _ = stop_daemon(daemon, &mut out);
    drop(rig);
    let _ = std::fs::remove_file(&tape);
}
