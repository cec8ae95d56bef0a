//! `hotcell run` as a child process, with a controller in a second child
//! process speaking iceoryx2: the controller arms the cell and jogs a joint;
//! killing it puts the cell in its safe state within two cycles of the
//! heartbeat deadline, for the reason that names it.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::io::BufReader;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use hotcell_runtime::ipc::{
    self, ARM_MODE_VELOCITY, ArmCommandMsg, HeartbeatMsg, Ipc, JointStatesMsg, SAFETY_ARMED,
    SAFETY_SAFE, SafetyStateMsg,
};
use hotcell_runtime::ipc::{LOOP_LOCKSTEP, LoopStatsMsg};
use hotcell_runtime::supervisor::SafeReason;

#[path = "support/lines.rs"]
mod lines;
#[path = "support/wait.rs"]
mod wait;
use lines::read_line_containing;
use wait::{PHASE, wait_for};

/// The environment variable that turns the ignored `controller_process`
/// test into the controller child: the cell name to control.
const CONTROLLER_ENV: &str = "HOTCELL_TEST_CONTROLLER_CELL";
/// Heartbeat deadline given to the daemon, cycles.
const DEADLINE: u64 = 20;
/// Joint velocity the controller commands on joint 1, rad/s.
const JOG: f64 = 0.5;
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

/// The daemon tests one at a time: each runs a daemon with a thread per
/// driver at a fixed rate, and several at once on a 2-core machine starve
/// each other's loops into false late-driver and stale-data trips.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[test]
fn killing_the_controller_puts_the_cell_in_its_safe_state_within_two_cycles() {
    let _serial = serial();
    let cell = format!("sim-cell-run-{}", std::process::id());
    let mut daemon = Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args([
            "run",
            "config/sim-cell.toml",
            "--name",
            &cell,
            "--heartbeat-deadline",
            &DEADLINE.to_string(),
            "--driver-deadline",
            "20",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut daemon_out = BufReader::new(daemon.stdout.take().unwrap());
    let daemon_pid = daemon.id();
    let mut reap = Reap(vec![daemon]);
    read_line_containing(&mut daemon_out, "waiting for a controller");

    let ipc = Ipc::new(false).unwrap();
    let safety = ipc
        .subscriber::<SafetyStateMsg>(&ipc::service_name(&cell, "daemon", "safety").unwrap())
        .unwrap();
    let joints = ipc
        .subscriber::<JointStatesMsg>(&ipc::service_name(&cell, "arm", "joint_states").unwrap())
        .unwrap();

    // No controller yet: safe, waiting.
    let first = wait_for("the first safety state", || safety.latest().unwrap());
    assert_eq!(first.state, SAFETY_SAFE);
    assert_eq!(first.reason, SafeReason::Startup.code());
    let start_pos = wait_for("joint states", || joints.latest().unwrap()).position[0];

    // The controller process arms the cell and jogs joint 1.
    let mut controller = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "controller_process", "--ignored", "--nocapture"])
        .env(CONTROLLER_ENV, &cell)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut ctl_out = BufReader::new(controller.stdout.take().unwrap());
    reap.0.push(controller);
    let id_line = read_line_containing(&mut ctl_out, "controller id ");
    let id = id_line.trim().rsplit(' ').next().unwrap().to_owned();
    let armed = wait_for("the controller to arm the cell", || {
        safety.latest().unwrap().filter(|m| m.state == SAFETY_ARMED)
    });
    assert!(armed.text().contains(&id), "{}", armed.text());

    // The command moves the simulated joint (read back from the daemon).
    let moving = wait_for("joint 1 to move", || {
        joints
            .latest()
            .unwrap()
            .filter(|m| m.position[0] - start_pos > 0.05)
    });
    assert!(moving.velocity[0] > 0.0 && moving.velocity[0] <= JOG + 1e-9);

    // `hotcell status` sees the loop and who is in charge.
    let status = Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args(["status", "--name", &cell])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&status.stdout);
    assert!(status.status.success(), "{out}");
    assert!(
        out.contains("lateness: p50 ") && out.contains("misses "),
        "{out}"
    );
    assert!(out.contains("safety: ARMED") && out.contains(&id), "{out}");

    // Kill the controller (SIGKILL: no goodbye). The last cycle seen armed
    // is before the trip.
    let last_armed = safety
        .latest()
        .unwrap()
        .filter(|m| m.state == SAFETY_ARMED)
        .map_or(armed.cycle, |m| m.cycle);
    let mut controller = reap.0.pop().unwrap();
    controller.kill().unwrap();
    controller.wait().unwrap();

    let tripped = wait_for("the safe state after the kill", || {
        safety
            .latest()
            .unwrap()
            .filter(|m| m.state == SAFETY_SAFE && m.since_cycle >= last_armed)
    });
    assert_eq!(
        SafeReason::from_code(tripped.reason),
        Some(SafeReason::ControllerLate),
        "{}",
        tripped.text()
    );
    let text = tripped.text();
    assert!(
        text.contains(&id),
        "the reason names the controller: {text}"
    );
    // "… last at cycle N, …": the safe state was entered within two
    // cycles of the deadline (last + DEADLINE).
    let last_beat: u64 = text
        .split("last at cycle ")
        .nth(1)
        .and_then(|t| t.split(',').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no heartbeat cycle in: {text}"));
    let after_deadline = tripped.since_cycle - (last_beat + DEADLINE);
    assert!(
        (1..=2).contains(&after_deadline),
        "safe state {after_deadline} cycles after the deadline: {text}"
    );
    assert!(
        tripped.epoch > armed.epoch,
        "a new epoch is needed to re-arm"
    );
    println!("tripped at cycle {}: {text}", tripped.since_cycle);

    // The quick stop brings the joint to rest.
    wait_for("joint 1 to stop", || {
        joints
            .latest()
            .unwrap()
            .filter(|m| m.cycle > tripped.since_cycle + 200 && m.velocity[0].abs() < 1e-3)
    });

    // A restarted controller finds the cell safe and re-arms it with the
    // new epoch (the old one is refused): armed again, after the trip.
    let still = safety.latest().unwrap().unwrap();
    assert_eq!(still.state, SAFETY_SAFE, "nothing re-armed by itself");
    let restarted = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "controller_process", "--ignored", "--nocapture"])
        .env(CONTROLLER_ENV, &cell)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    reap.0.push(restarted);
    let rearmed = wait_for("the restarted controller to re-arm", || {
        safety
            .latest()
            .unwrap()
            .filter(|m| m.state == SAFETY_ARMED && m.since_cycle > tripped.since_cycle)
    });
    assert_eq!(rearmed.epoch, tripped.epoch);
    let mut restarted = reap.0.pop().unwrap();
    restarted.kill().unwrap();
    restarted.wait().unwrap();

    // SIGTERM: safe state (reason shutdown) and exit 0.
    let st = Command::new("kill")
        .args(["-TERM", &daemon_pid.to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let mut daemon = reap.0.pop().unwrap();
    let status = daemon.wait().unwrap();
    assert!(status.success(), "daemon exit: {status}");
    let last = read_line_containing(&mut daemon_out, "stopped at cycle");
    assert!(last.contains("in the safe state"), "{last}");
    let final_state = wait_for("the shutdown state", || {
        safety
            .latest()
            .unwrap()
            .filter(|m| m.reason == SafeReason::Shutdown.code())
    });
    assert_eq!(final_state.state, SAFETY_SAFE);
}

/// The controller child of the test above (run only by it, with
/// `HOTCELL_TEST_CONTROLLER_CELL` set): heartbeats every millisecond, arms
/// the cell by echoing the safe-state epoch, commands joint 1 at `JOG`.
#[test]
#[ignore = "the controller process of killing_the_controller_…; spawned by that test"]
fn controller_process() {
    let cell = std::env::var(CONTROLLER_ENV)
        .expect("run by killing_the_controller_puts_the_cell_in_its_safe_state_within_two_cycles");
    let id = (u64::from(std::process::id()) << 24) ^ 0x00c0_ffee;
    let ipc = Ipc::new(false).unwrap();
    let hb = ipc
        .publisher::<HeartbeatMsg>(&ipc::service_name(&cell, "controller", "heartbeat").unwrap())
        .unwrap();
    let cmd = ipc
        .publisher::<ArmCommandMsg>(&ipc::service_name(&cell, "arm", "command").unwrap())
        .unwrap();
    let safety = ipc
        .subscriber::<SafetyStateMsg>(&ipc::service_name(&cell, "daemon", "safety").unwrap())
        .unwrap();
    println!("controller id {id:#x}");
    let mut state = None;
    for seq in 1.. {
        if let Some(m) = safety.latest().unwrap() {
            state = Some(m);
        }
        let arm_epoch = match state {
            Some(s) if s.state == SAFETY_SAFE => s.epoch,
            _ => 0,
        };
        hb.publish(HeartbeatMsg::new(id, seq, arm_epoch)).unwrap();
        if state.is_some_and(|s| s.state == SAFETY_ARMED && s.controller_id == id) {
            let v = [JOG, 0.0, 0.0, 0.0, 0.0, 0.0];
            cmd.publish(ArmCommandMsg::new(id, seq, ARM_MODE_VELOCITY, &v))
                .unwrap();
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

// ---------------------------------------------------------------------------
// Faults injected into the daemon's devices; the recording; Python.
// ---------------------------------------------------------------------------

use hotcell_runtime::ipc::{
    CONTROL_INJECT_FAULT, FAULT_DISCONNECT, FAULT_TIMEOUT, ForceSampleMsg, SimControlMsg,
};
use hotcell_runtime::record::Recording;

/// `hotcell run` on the sim cell as `cell`, with `extra` arguments; returns
/// once it is waiting for a controller.
fn start_daemon(cell: &str, extra: &[&str]) -> (Child, BufReader<std::process::ChildStdout>) {
    let mut args = vec!["run", "config/sim-cell.toml", "--name", cell];
    // The heartbeat deadline is generous by default here (the tests share
    // the machine); a test of the heartbeat sets its own.
    if !extra.contains(&"--heartbeat-deadline") {
        args.extend_from_slice(&["--heartbeat-deadline", "20"]);
    }
    // As the heartbeat deadline, the drivers' is generous by default here
    // (the tests share the machine); a test of the driver deadline sets it.
    if !extra.contains(&"--driver-deadline") {
        args.extend_from_slice(&["--driver-deadline", "20"]);
    }
    args.extend_from_slice(extra);
    let mut daemon = Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args(&args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(daemon.stdout.take().unwrap());
    read_line_containing(&mut out, "waiting for a controller");
    (daemon, out)
}

/// SIGTERM, exit 0, the recording finished (the daemon is killed when
/// the test fails before this).
fn stop_daemon(mut guard: Reap, out: &mut impl std::io::BufRead) -> String {
    let mut daemon = guard.0.pop().unwrap();
    let st = Command::new("kill")
        .args(["-TERM", &daemon.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    assert!(daemon.wait().unwrap().success());
    read_line_containing(out, "recorded ")
}

fn spawn_controller(cell: &str) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "controller_process", "--ignored", "--nocapture"])
        .env(CONTROLLER_ENV, cell)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

fn target_dir() -> std::path::PathBuf {
    let d = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/hotcell-run-tests");
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Killing the daemon's driver (the arm's link lost) and cutting a
/// sensor's stream (the handle sensor stops answering), injected through
/// the simulator's fault table while a controller has the cell armed: each
/// ends in the safe state within two cycles of the injection, measured on
/// the cell clock in the recording, for the reason that names the device;
/// `hotcell status` reports it.
#[test]
fn injected_faults_end_in_the_safe_state_within_two_cycles_of_the_recording() {
    let _serial = serial();
    let cases = [
        ("arm", FAULT_DISCONNECT, SafeReason::DriverDead),
        ("cobot-handle-ft", FAULT_TIMEOUT, SafeReason::StaleData),
    ];
    for (i, (device, fault, reason)) in cases.into_iter().enumerate() {
        let cell = format!("sim-cell-fault-{}-{i}", std::process::id());
        let path = target_dir().join(format!("fault-{i}.mcap"));
        let path_s = path.to_str().unwrap();
        let (daemon, mut out) = start_daemon(&cell, &["--record", path_s, "--sim-control"]);
        let daemon = Reap(vec![daemon]);
        let mut reap = Reap(vec![]);
        let ipc = Ipc::new(false).unwrap();
        let safety = ipc
            .subscriber::<SafetyStateMsg>(&ipc::service_name(&cell, "daemon", "safety").unwrap())
            .unwrap();
        let control = ipc
            .publisher::<SimControlMsg>(&ipc::service_name(&cell, "daemon", "sim_control").unwrap())
            .unwrap();
        reap.0.push(spawn_controller(&cell));
        let armed = wait_for("the controller to arm the cell", || {
            safety.latest().unwrap().filter(|m| m.state == SAFETY_ARMED)
        });
        control
            .publish(SimControlMsg::new(
                1,
                CONTROL_INJECT_FAULT,
                device,
                fault,
                0,
                [0.0; 6],
            ))
            .unwrap();
        let tripped = wait_for("the safe state after the fault", || {
            safety
                .latest()
                .unwrap()
                .filter(|m| m.state == SAFETY_SAFE && m.since_cycle > armed.since_cycle)
        });
        assert_eq!(
            SafeReason::from_code(tripped.reason),
            Some(reason),
            "{}",
            tripped.text()
        );
        assert!(tripped.text().contains(device), "{}", tripped.text());
        // The device's own error text travels with the safe state.
        let error = tripped.error();
        assert!(
            error.starts_with(&format!("`{device}`: ")) && error.len() > device.len() + 4,
            "{error}"
        );
        let status = Command::new(env!("CARGO_BIN_EXE_hotcell"))
            .args(["status", "--name", &cell])
            .output()
            .unwrap();
        let st = String::from_utf8_lossy(&status.stdout);
        assert!(
            st.contains("safety: SAFE") && st.contains(reason.as_str()) && st.contains(device),
            "{st}"
        );
        // (The controller keeps asking to arm: a later trip's error may
        // be the one printed, of the same device.)
        assert!(st.contains(&format!("\nerror: `{device}`: ")), "{st}");
        drop(reap);
        let recorded = stop_daemon(daemon, &mut out);
        assert!(recorded.contains("(0 dropped)"), "{recorded}");

        // Measured from the recording, on the cell clock.
        let rec = Recording::read(&path).unwrap();
        let period_ns: u64 = rec.metadata["hotcell-run"]["period_ns"].parse().unwrap();
        let ctl = rec
            .topic::<SimControlMsg>(&ipc::service_name(&cell, "daemon", "sim_control").unwrap())
            .unwrap();
        assert_eq!(ctl.len(), 1);
        let injected_at = ctl[0].0;
        let states = rec
            .topic::<SafetyStateMsg>(&ipc::service_name(&cell, "daemon", "safety").unwrap())
            .unwrap();
        let (safe_at, safe) = states
            .iter()
            .find(|(t, m)| *t >= injected_at && m.state == SAFETY_SAFE)
            .copied()
            .unwrap();
        assert_eq!(SafeReason::from_code(safe.reason), Some(reason));
        let cycles = (safe_at - injected_at) / period_ns;
        // The daemon's cycles around the injection (the cobot's wheel
        // states are published every cycle): on failure, whether the loop
        // fell behind the cell clock or the trip came cycles late.
        let wheels = rec
            .topic::<WheelStatesMsg>(&ipc::service_name(&cell, "cobot", "wheel_states").unwrap())
            .unwrap();
        let around: Vec<(u64, u64)> = wheels
            .iter()
            .filter(|(t, _)| *t + 3 * period_ns >= injected_at && *t <= safe_at + period_ns)
            .map(|(t, m)| (m.cycle, *t / period_ns))
            .collect();
        assert!(
            cycles <= 2,
            "`{device}`: safe {cycles} periods of the cell clock after the injection (safe \
             at cycle {}, injected in period {}; (cycle, period) of the wheel states around: \
             {around:?}): {}",
            safe.since_cycle,
            injected_at / period_ns,
            safe.text()
        );
        // The arm's drives are quick-stopped: joint 1 comes to rest.
        let joints = rec
            .topic::<JointStatesMsg>(&ipc::service_name(&cell, "arm", "joint_states").unwrap())
            .unwrap();
        if let Some((_, last)) = joints.last().filter(|_| device != "arm") {
            assert!(last.velocity[0].abs() < 1e-3, "{:?}", last.velocity);
        }
        println!(
            "{device}: injected at {:.3} s, safe at {:.3} s ({cycles} cycles): {}",
            injected_at as f64 * 1e-9,
            safe_at as f64 * 1e-9,
            safe.text()
        );
    }
}

/// A second daemon on a cell name that a daemon serves is refused (its
/// state publishers are: each state service has one writer), exit 1 with
/// the reason, and the first daemon runs on undisturbed.
#[test]
fn a_second_daemon_on_the_same_cell_name_is_refused_and_the_first_runs_on() {
    let _serial = serial();
    let cell = format!("sim-cell-second-{}", std::process::id());
    let path = target_dir().join("second-daemon.mcap");
    let (daemon, mut out) = start_daemon(&cell, &["--record", path.to_str().unwrap()]);
    let daemon = Reap(vec![daemon]);
    let ipc = Ipc::new(false).unwrap();
    let safety = ipc
        .subscriber::<SafetyStateMsg>(&ipc::service_name(&cell, "daemon", "safety").unwrap())
        .unwrap();
    let before = wait_for("the first daemon's safety state", || {
        safety.latest().unwrap()
    });
    let second = Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args([
            "run",
            "config/sim-cell.toml",
            "--name",
            &cell,
            "--no-record",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(1), "{err}");
    assert!(
        err.contains("already has its one publisher: another daemon serves this cell"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    // The first daemon's cycles go on.
    let after = wait_for("the first daemon to run on", || {
        safety
            .latest()
            .unwrap()
            .filter(|m| m.cycle > before.cycle + 100)
    });
    assert_eq!(after.state, before.state);
    let recorded = stop_daemon(daemon, &mut out);
    assert!(recorded.contains("(0 dropped)"), "{recorded}");
}

/// The iceoryx2 crate's version, from Cargo.lock (the Python package must
/// be the same: shared-memory names contain it).
fn iceoryx2_version() -> String {
    let lock = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.lock")).unwrap();
    let at = lock.find("name = \"iceoryx2\"\n").unwrap();
    lock[at..]
        .lines()
        .nth(1)
        .and_then(|l| l.strip_prefix("version = \""))
        .and_then(|v| v.strip_suffix('"'))
        .unwrap()
        .to_owned()
}

/// A venv under target/ with the PyPI `iceoryx2` of the crate's version
/// (created once; pip is idempotent).
fn python_with_iceoryx2() -> std::path::PathBuf {
    let venv = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/py-iceoryx2");
    let py = venv.join("bin/python");
    if !py.exists() {
        let st = Command::new("python3")
            .args(["-m", "venv"])
            .arg(&venv)
            .status()
            .unwrap();
        assert!(
            st.success(),
            "python3 -m venv (Debian: apt-get install python3-venv)"
        );
    }
    let want = format!("iceoryx2=={}", iceoryx2_version());
    let st = Command::new(&py)
        .args([
            "-m",
            "pip",
            "install",
            "-q",
            "--disable-pip-version-check",
            &want,
        ])
        .status()
        .unwrap();
    assert!(st.success(), "pip install {want}");
    py
}

/// A Python process subscribes to the daemon's handle force samples with
/// the PyPI package and a ctypes struct of the documented layout; every
/// value it read is bit-identical to what the daemon recorded for the same
/// sample.
#[test]
fn python_subscriber_reads_the_daemons_force_samples() {
    let _serial = serial();
    let py = python_with_iceoryx2();
    let cell = format!("sim-cell-py-{}", std::process::id());
    let path = target_dir().join("python.mcap");
    let (daemon, mut out) = start_daemon(&cell, &["--record", path.to_str().unwrap()]);
    let daemon = Reap(vec![daemon]);
    let reap = Reap(vec![]);
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/python/subscribe_wrench.py"
    );
    let o = Command::new(&py)
        .args([script, &cell, "cobot-handle-ft", "50"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    drop(reap);
    stop_daemon(daemon, &mut out);
    let rec = Recording::read(&path).unwrap();
    let recorded = rec
        .topic::<ForceSampleMsg>(&ipc::service_name(&cell, "cobot-handle-ft", "wrench").unwrap())
        .unwrap();
    let mut checked = 0;
    for line in text.lines().filter(|l| l.starts_with("sample ")) {
        let f: Vec<&str> = line.split(' ').collect();
        let seq: u64 = f[1].parse().unwrap();
        let (_, m) = recorded
            .iter()
            .find(|(_, m)| m.sequence == seq)
            .unwrap_or_else(|| panic!("sample {seq} not recorded"));
        assert_eq!(f[2].parse::<u64>().unwrap(), m.cycle);
        assert_eq!(f[3].parse::<u64>().unwrap(), m.stamp_ns);
        for (s, v) in f[4..10].iter().zip(m.wrench) {
            assert_eq!(s.parse::<f64>().unwrap().to_bits(), v.to_bits(), "{line}");
        }
        checked += 1;
    }
    assert_eq!(checked, 50, "{text}");
    println!("python read {checked} samples, bit-identical to the recording");
}

// ---------------------------------------------------------------------------
// The cobot controller, unchanged, in its own process over iceoryx2.
// ---------------------------------------------------------------------------

use hotcell::config::{CellConfig, CobotBackend};
use hotcell_controllers::cobot::steering::CvtConfig;
use hotcell_controllers::cobot::{CobotConfig, CobotController};
use hotcell_hal::force::{ForceSensorBias, Wrench};
use hotcell_runtime::hal_backend::{self, IpcForceSensor};
use hotcell_runtime::ipc::{CONTROL_OPERATOR_IDLE, CONTROL_OPERATOR_PUSH, CycleDoneMsg};
use nalgebra::{Isometry3, Vector3};

/// The environment variable that turns `cobot_controller_process` into the
/// cobot controller child: the cell name.
const COBOT_ENV: &str = "HOTCELL_TEST_COBOT_CELL";
/// The operator's push on the handle, N (base frame).
const PUSH: [f64; 6] = [1.5, 0.0, 0.0, 0.0, 0.0, 0.0];
/// Ticks hands off before the push, and ticks of the push.
const SETTLE_TICKS: usize = 100;
const PUSH_TICKS: usize = 1000;

/// The cobot controller of the reference cell, as `hotcell demo` builds it
/// (`CobotRig::new`), and the config's limits.
fn cobot_setup(
    config: &CellConfig,
) -> (
    CobotController,
    Isometry3<f64>,
    hotcell_hal::wheel::SteeringLimits,
    hotcell_hal::cylinder::CylinderLimits,
) {
    let cobot = config.cobot.as_ref().unwrap().get_ref();
    let CobotBackend::Sim(params) = *cobot.backend.get_ref() else {
        panic!("the reference cell's cobot is simulated")
    };
    let steering = cobot.steering_limits().unwrap();
    let cylinder = cobot.cylinder_limits().unwrap();
    let ctl_config = CobotConfig {
        geometry: cobot.geometry().unwrap(),
        cvt: CvtConfig::from_limits(params.cylinder_radius, &steering, &cylinder),
        admittance: cobot.admittance().unwrap(),
        // `CobotRig` allows 5; the out-of-process controller shares the
        // machine with the other tests' daemons, where a starved driver
        // thread can leave a few cycles without a fresh sample (no effect
        // on the result while samples are fresh).
        max_stale_ticks: 50,
    };
    let home = cobot.initial_pose().unwrap();
    (
        CobotController::new(ctl_config, home).unwrap(),
        home,
        steering,
        cylinder,
    )
}

fn displacement(line: &str) -> Vector3<f64> {
    let v: Vec<f64> = line
        .split_whitespace()
        .skip(1)
        .map(|x| x.parse().unwrap())
        .collect();
    Vector3::new(v[0], v[1], v[2])
}

/// The cobot free-mode controller, generic over the HAL and unchanged,
/// runs in a child process against `hotcell run` through the HAL over
/// iceoryx2; the simulated operator's push moves the platform as it does
/// in process on the same seed.
#[test]
fn the_cobot_controller_runs_out_of_process_and_the_push_moves_the_platform() {
    let _serial = serial();
    // In process: the demo's rig, the same script.
    let config =
        hotcell::config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim-cell.toml"))
            .unwrap();
    let mut rig = hotcell::telecollab::CobotRig::new(&config).unwrap();
    let home = *rig.home();
    for _ in 0..SETTLE_TICKS {
        rig.tick(None).unwrap();
    }
    rig.handle()
        .sim()
        .set_operator_intent(hotcell_sim::OperatorIntent::Push(Wrench::from_vector6(
            &nalgebra::Vector6::from_column_slice(&PUSH),
        )));
    let mut last = None;
    for _ in 0..PUSH_TICKS {
        last = Some(rig.tick(None).unwrap());
    }
    let in_process = last.unwrap().base_from_platform.translation.vector - home.translation.vector;

    // Out of process.
    let cell = format!("sim-cell-cobot-{}", std::process::id());
    let (daemon, mut out) = start_daemon(&cell, &["--sim-control"]);
    let mut reap = Reap(vec![daemon]);
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "cobot_controller_process",
            "--ignored",
            "--nocapture",
        ])
        .env(COBOT_ENV, &cell)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut child_out = BufReader::new(child.stdout.take().unwrap());
    reap.0.push(child);
    let line = read_line_containing(&mut child_out, "displacement ");
    let out_of_process = displacement(&line);
    let _ = read_line_containing(&mut child_out, "test result");
    let mut child = reap.0.pop().unwrap();
    assert!(child.wait().unwrap().success());
    let daemon = reap.0.pop().unwrap();
    let _ = stop_or_kill(daemon, &mut out);
    let along = out_of_process.dot(&in_process.normalize());
    let ratio = along / in_process.norm();
    println!(
        "push {:?} N for {PUSH_TICKS} ticks: in process {:.3?} mm, out of process {:.3?} mm \
         (ratio along the in-process motion {ratio:.3}, difference {:.3} mm)",
        &PUSH[..3],
        (in_process * 1e3).as_slice(),
        (out_of_process * 1e3).as_slice(),
        (out_of_process - in_process).norm() * 1e3
    );
    assert!(
        in_process.norm() > 1e-3,
        "the push moves the rig: {in_process:?}"
    );
    assert!(
        (0.7..=1.3).contains(&ratio),
        "out of process moved {ratio:.3} × as far"
    );
    let cos = along / out_of_process.norm();
    assert!(cos > 0.95, "direction differs: cos {cos:.3}");
}

fn stop_or_kill(mut daemon: Child, out: &mut impl std::io::Read) -> String {
    let _ = Command::new("kill")
        .args(["-TERM", &daemon.id().to_string()])
        .status();
    let _ = daemon.wait();
    let mut s = String::new();
    let _ = out.read_to_string(&mut s);
    s
}

/// The cobot controller child (run by the test above): heartbeats every
/// daemon cycle, arms the cell, tares the handle sensor, then ticks the
/// controller once per daemon cycle; asks the simulated operator to push
/// after `SETTLE_TICKS` and prints the estimated displacement after
/// `PUSH_TICKS` more.
#[test]
#[ignore = "the cobot controller process of the_cobot_controller_runs_out_of_process_…"]
fn cobot_controller_process() {
    let cell = std::env::var(COBOT_ENV).expect("run by the_cobot_controller_runs_out_of_process_…");
    let config =
        hotcell::config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim-cell.toml"))
            .unwrap();
    let (mut ctl, home, steering, cylinder) = cobot_setup(&config);
    let id = (u64::from(std::process::id()) << 24) ^ 0x00c0_0b07;
    let ipc = Ipc::new(false).unwrap();
    let stale = Duration::from_millis(200);
    let hb = ipc
        .publisher::<HeartbeatMsg>(&ipc::service_name(&cell, "controller", "heartbeat").unwrap())
        .unwrap();
    let control = ipc
        .publisher::<SimControlMsg>(&ipc::service_name(&cell, "daemon", "sim_control").unwrap())
        .unwrap();
    let safety = ipc
        .subscriber::<SafetyStateMsg>(&ipc::service_name(&cell, "daemon", "safety").unwrap())
        .unwrap();
    // The handle sensor's full scale from config/sim-cell.toml.
    let range = Wrench::from_parts(Vector3::repeat(290.0), Vector3::repeat(10.0));
    let mut sensor =
        IpcForceSensor::open(&ipc, &cell, "cobot-handle-ft", id, range, stale).unwrap();
    let mut dev = hal_backend::cobot(&ipc, &cell, id, [steering; 6], cylinder, stale).unwrap();
    // Lockstep (`hotcell run --lockstep`): "done with cycle k" after the
    // commands of cycle k (a free-running daemon does not listen).
    let done = ipc
        .publisher::<CycleDoneMsg>(&ipc::service_name(&cell, "controller", "cycle_done").unwrap())
        .unwrap();
    let mut seq = 0;
    let mut ticks = 0;
    let mut tared = false;
    let start = Instant::now();
    while start.elapsed() < PHASE {
        let Some(s) = safety.latest().unwrap() else {
            std::thread::sleep(Duration::from_micros(200));
            continue;
        };
        seq += 1;
        let armed = s.state == SAFETY_ARMED && s.controller_id == id;
        let epoch = if s.state == SAFETY_SAFE { s.epoch } else { 0 };
        hb.publish(HeartbeatMsg::new(id, seq, epoch)).unwrap();
        if !armed {
            continue;
        }
        if !tared {
            sensor.tare().unwrap();
            tared = true;
        }
        let r = ctl
            .tick(
                &mut dev.wheels,
                &mut dev.cylinder,
                &mut sensor,
                Duration::from_millis(1),
            )
            .unwrap();
        ticks += 1;
        if ticks == SETTLE_TICKS {
            control
                .publish(SimControlMsg::new(1, CONTROL_OPERATOR_PUSH, "", 0, 0, PUSH))
                .unwrap();
        }
        if ticks == SETTLE_TICKS + PUSH_TICKS {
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
            let d = r.base_from_platform.translation.vector - home.translation.vector;
            println!("displacement {} {} {}", d.x, d.y, d.z);
            return;
        }
        done.publish(CycleDoneMsg::new(id, s.cycle)).unwrap();
    }
    panic!("the cobot controller did not finish ({ticks} ticks)");
}

/// The lockstep daemon (`hotcell run --lockstep`) steps the simulated cell
/// one cycle per controller cycle: the unchanged cobot controller in its
/// own process over iceoryx2 moves the platform exactly (bit for bit) as
/// the same controller in process on the same seed, against the same
/// device semantics (the cell starts in its safe state, wheels at φ = 0
/// and the cylinder stopped; the handle sensor is tared by the device, in
/// process by the simulator, out of process by the daemon on the
/// controller's request through the HAL over iceoryx2). When the controller
/// process ends, the lockstep timeout hands the cell to the heartbeat
/// deadline, which puts it in its safe state.
#[test]
fn in_lockstep_the_out_of_process_cobot_controller_matches_the_in_process_run_exactly() {
    let _serial = serial();
    use hotcell_hal::cylinder::PowerCylinder as _;
    use hotcell_hal::wheel::SteeredWheel as _;
    let config =
        hotcell::config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim-cell.toml"))
            .unwrap();
    let (mut ctl, home, _, _) = cobot_setup(&config);
    let handle = hotcell::cell::build_sim(&config).unwrap();
    let sim = handle.sim();
    let cobot = config.cobot.as_ref().unwrap().get_ref();
    let names = cobot.wheel_names().unwrap();
    let mut wheels: [hotcell_sim::SimWheel; 6] = names
        .iter()
        .map(|n| sim.wheel(n).unwrap())
        .collect::<Vec<_>>()
        .try_into()
        .unwrap();
    let mut cyl = sim.cylinder(cobot.cylinder.get_ref()).unwrap();
    for w in &mut wheels {
        w.command_angle(0.0).unwrap();
    }
    cyl.command_velocity(0.0).unwrap();
    let mut sensor = handle.monitored_force_sensor("cobot-handle-ft").unwrap();
    sensor.tare().unwrap();
    let dt = Duration::from_millis(1);
    let mut last = None;
    for tick in 1..=SETTLE_TICKS + PUSH_TICKS {
        if tick == SETTLE_TICKS + 1 {
            sim.set_operator_intent(hotcell_sim::OperatorIntent::Push(Wrench::from_vector6(
                &nalgebra::Vector6::from_column_slice(&PUSH),
            )));
        }
        last = Some(ctl.tick(&mut wheels, &mut cyl, &mut sensor, dt).unwrap());
        sim.step(dt);
    }
    let in_process = last.unwrap().base_from_platform.translation.vector - home.translation.vector;

    let cell = format!("sim-cell-lockstep-{}", std::process::id());
    let (daemon, mut out) = start_daemon(
        &cell,
        &["--sim-control", "--lockstep", "--lockstep-timeout", "0.5"],
    );
    let mut reap = Reap(vec![daemon]);
    let ipc = Ipc::new(false).unwrap();
    let safety = ipc
        .subscriber::<SafetyStateMsg>(&ipc::service_name(&cell, "daemon", "safety").unwrap())
        .unwrap();
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "cobot_controller_process",
            "--ignored",
            "--nocapture",
        ])
        .env(COBOT_ENV, &cell)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut child_out = BufReader::new(child.stdout.take().unwrap());
    reap.0.push(child);
    let line = read_line_containing(&mut child_out, "displacement ");
    let out_of_process = displacement(&line);
    let _ = read_line_containing(&mut child_out, "test result");
    let mut child = reap.0.pop().unwrap();
    assert!(child.wait().unwrap().success());
    println!(
        "lockstep: in process {:?} m, out of process {:?} m, difference {:e} m",
        in_process.as_slice(),
        out_of_process.as_slice(),
        (out_of_process - in_process).norm()
    );
    assert!(
        in_process.norm() > 1e-3,
        "the push moves the rig: {in_process:?}"
    );
    for i in 0..3 {
        assert_eq!(
            out_of_process[i].to_bits(),
            in_process[i].to_bits(),
            "axis {i}: out of process {out_of_process:?}, in process {in_process:?}"
        );
    }
    // The controller is gone: the lockstep timeout, then the heartbeat
    // deadline (20 cycles) puts the cell in its safe state.
    let tripped = wait_for("the safe state after the controller ended", || {
        safety
            .latest()
            .unwrap()
            .filter(|m| m.state == SAFETY_SAFE && m.since_cycle > 1)
    });
    assert_eq!(
        SafeReason::from_code(tripped.reason),
        Some(SafeReason::ControllerLate),
        "{}",
        tripped.text()
    );
    // The loop statistics measured the controller: a wait per tick it
    // answered, and the wait it never answered once it had ended.
    let stats = ipc
        .subscriber::<LoopStatsMsg>(&ipc::service_name(&cell, "daemon", "loop_stats").unwrap())
        .unwrap();
    let st = wait_for("the loop statistics after the trip", || {
        stats.latest().unwrap().filter(|m| m.cycle > tripped.cycle)
    });
    assert_eq!(st.mode, LOOP_LOCKSTEP);
    assert!(st.samples >= (SETTLE_TICKS + PUSH_TICKS) as u64, "{st:?}");
    assert!(st.misses >= 1 && st.misses < st.samples, "{st:?}");
    assert!(
        st.p50_ns > 0 && st.p50_ns <= st.p99_ns && st.p99_ns <= st.max_ns,
        "{st:?}"
    );
    let status = Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args(["status", "--name", &cell])
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&status.stdout);
    assert!(
        said.contains("in lockstep with the controller")
            && said.contains("controller wait per cycle: p50 ")
            && said.contains(" cycles waited for"),
        "{said}"
    );
    let daemon = reap.0.pop().unwrap();
    let _ = stop_or_kill(daemon, &mut out);
}

// ---------------------------------------------------------------------------
// E-stop: the operator console (`hotcell estop`) and an E-stop input.
// ---------------------------------------------------------------------------

use hotcell_runtime::ipc::{CONTROL_ESTOP_PRESS, CONTROL_ESTOP_RELEASE, EStopMsg};

/// `hotcell estop [--reset]` against `cell`: its stdout.
fn estop_cli(cell: &str, reset: bool) -> String {
    let mut args = vec!["estop", "--name", cell];
    if reset {
        args.push("--reset");
    }
    let o = Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args(&args)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "hotcell estop: {text}");
    text
}

/// An E-stop from the operator console and one from the E-stop input each
/// put the armed cell in its safe state within two cycles of the request,
/// measured on the cell clock in the recording, with the reason naming the
/// source (`e-stop (console)`, `e-stop (input estop)`) in `hotcell
/// status`; the cell stays safe while the E-stop is engaged, and after the
/// reset the controller has to re-arm it with the new epoch.
#[test]
fn console_and_input_e_stops_put_the_cell_in_its_safe_state_within_two_cycles() {
    let _serial = serial();
    let cell = format!("sim-cell-estop-{}", std::process::id());
    let path = target_dir().join(format!("estop-{}.mcap", std::process::id()));
    let path_s = path.to_str().unwrap();
    let (daemon, mut out) = start_daemon(
        &cell,
        &[
            "--record",
            path_s,
            "--sim-control",
            "--estop-input",
            "estop",
        ],
    );
    let daemon = Reap(vec![daemon]);
    let mut reap = Reap(vec![]);
    let ipc = Ipc::new(false).unwrap();
    let safety = ipc
        .subscriber::<SafetyStateMsg>(&ipc::service_name(&cell, "daemon", "safety").unwrap())
        .unwrap();
    let control = ipc
        .publisher::<SimControlMsg>(&ipc::service_name(&cell, "daemon", "sim_control").unwrap())
        .unwrap();
    reap.0.push(spawn_controller(&cell));
    let mut armed = wait_for("the controller to arm the cell", || {
        safety.latest().unwrap().filter(|m| m.state == SAFETY_ARMED)
    });
    let sources = ["console", "input estop"];
    for source in sources {
        if source == "console" {
            let said = estop_cli(&cell, false);
            assert!(said.contains("console E-stop engaged"), "{said}");
        } else {
            control
                .publish(SimControlMsg::new(
                    1,
                    CONTROL_ESTOP_PRESS,
                    "estop",
                    0,
                    0,
                    [0.0; 6],
                ))
                .unwrap();
        }
        let tripped = wait_for("the safe state after the E-stop", || {
            safety
                .latest()
                .unwrap()
                .filter(|m| m.state == SAFETY_SAFE && m.since_cycle > armed.since_cycle)
        });
        assert_eq!(
            SafeReason::from_code(tripped.reason),
            Some(SafeReason::EStop),
            "{}",
            tripped.text()
        );
        let wanted = format!("e-stop ({source})");
        assert!(tripped.text().contains(&wanted), "{}", tripped.text());
        let status = Command::new(env!("CARGO_BIN_EXE_hotcell"))
            .args(["status", "--name", &cell])
            .output()
            .unwrap();
        let st = String::from_utf8_lossy(&status.stdout);
        assert!(st.contains("safety: SAFE") && st.contains(&wanted), "{st}");
        // Engaged: the controller keeps asking to arm, and is refused.
        let later = wait_for("100 cycles with the E-stop engaged", || {
            safety
                .latest()
                .unwrap()
                .filter(|m| m.cycle > tripped.cycle + 100)
        });
        assert_eq!(later.state, SAFETY_SAFE, "{}", later.text());
        // Reset: the controller re-arms, with the new epoch.
        if source == "console" {
            let said = estop_cli(&cell, true);
            assert!(said.contains("console E-stop released"), "{said}");
        } else {
            control
                .publish(SimControlMsg::new(
                    2,
                    CONTROL_ESTOP_RELEASE,
                    "estop",
                    0,
                    0,
                    [0.0; 6],
                ))
                .unwrap();
        }
        armed = wait_for("the controller to re-arm after the reset", || {
            safety
                .latest()
                .unwrap()
                .filter(|m| m.state == SAFETY_ARMED && m.since_cycle > later.cycle)
        });
        assert_eq!(armed.epoch, tripped.epoch, "re-armed from the new epoch");
    }
    drop(reap);
    let recorded = stop_daemon(daemon, &mut out);
    assert!(recorded.contains("(0 dropped)"), "{recorded}");

    // Measured from the recording, on the cell clock: the first console
    // request, and the input's press, to the safe state.
    let rec = Recording::read(&path).unwrap();
    let period_ns: u64 = rec.metadata["hotcell-run"]["period_ns"].parse().unwrap();
    let console = rec
        .topic::<EStopMsg>(&ipc::service_name(&cell, "daemon", "estop").unwrap())
        .unwrap();
    let presses = rec
        .topic::<SimControlMsg>(&ipc::service_name(&cell, "daemon", "sim_control").unwrap())
        .unwrap();
    let states = rec
        .topic::<SafetyStateMsg>(&ipc::service_name(&cell, "daemon", "safety").unwrap())
        .unwrap();
    let joints = rec
        .topic::<JointStatesMsg>(&ipc::service_name(&cell, "arm", "joint_states").unwrap())
        .unwrap();
    let requested = [
        console.first().unwrap().0,
        presses
            .iter()
            .find(|(_, m)| m.op == CONTROL_ESTOP_PRESS)
            .unwrap()
            .0,
    ];
    for (source, at) in sources.into_iter().zip(requested) {
        let (safe_at, safe) = states
            .iter()
            .find(|(t, m)| *t >= at && m.state == SAFETY_SAFE)
            .copied()
            .unwrap();
        assert_eq!(SafeReason::from_code(safe.reason), Some(SafeReason::EStop));
        assert!(
            safe.text().contains(&format!("e-stop ({source})")),
            "{}",
            safe.text()
        );
        let cycles = (safe_at - at) / period_ns;
        assert!(
            cycles <= 2,
            "{source}: safe {cycles} cycles after the E-stop"
        );
        // The arm's drives are quick-stopped: joint 1 is at rest 100 ms on.
        let (_, rest) = joints
            .iter()
            .find(|(t, _)| *t >= safe_at + 100 * period_ns)
            .unwrap();
        assert!(rest.velocity[0].abs() < 1e-3, "{:?}", rest.velocity);
        println!(
            "{source}: E-stop at {:.3} s, safe at {:.3} s ({cycles} cycles): {}",
            at as f64 * 1e-9,
            safe_at as f64 * 1e-9,
            safe.text()
        );
    }
    let _ = std::fs::remove_file(&path);
}

// ---------------------------------------------------------------------------
// The daemon's driver tasks: one killed, one hung.
// ---------------------------------------------------------------------------

use hotcell_runtime::ipc::{CONTROL_DRIVER_HANG, CONTROL_DRIVER_KILL, WheelStatesMsg};

/// Every device's driver runs in its own task (thread) of the daemon.
/// Killing one mid-run (its job panics on its thread; the panic is caught
/// there) and hanging another (it stops answering) while a controller has
/// the cell armed each end in the safe state within two cycles of the
/// sabotage, measured on the cell clock in the recording, for the reason
/// (`driver-dead`, `driver-late`) naming the device in `hotcell status`;
/// the daemon runs on and stops cleanly (nothing panics to the top level).
#[test]
fn killing_or_hanging_a_driver_task_ends_in_the_safe_state_within_two_cycles() {
    let _serial = serial();
    // (device, sabotage, reason, driver deadline): a dead driver is seen
    // at once, whatever the deadline; a hung one after the deadline.
    let cases = [
        (
            "cobot-handle-ft",
            CONTROL_DRIVER_KILL,
            SafeReason::DriverDead,
            1000,
        ),
        ("arm", CONTROL_DRIVER_HANG, SafeReason::DriverLate, 2),
    ];
    for (i, (device, op, reason, deadline)) in cases.into_iter().enumerate() {
        let deadline = deadline.to_string();
        let cell = format!("sim-cell-driver-{}-{i}", std::process::id());
        let path = target_dir().join(format!("driver-{}-{i}.mcap", std::process::id()));
        let path_s = path.to_str().unwrap();
        let (daemon, mut out) = start_daemon(
            &cell,
            &[
                "--record",
                path_s,
                "--sim-control",
                "--driver-deadline",
                &deadline,
            ],
        );
        let daemon = Reap(vec![daemon]);
        let mut reap = Reap(vec![]);
        let ipc = Ipc::new(false).unwrap();
        let safety = ipc
            .subscriber::<SafetyStateMsg>(&ipc::service_name(&cell, "daemon", "safety").unwrap())
            .unwrap();
        let control = ipc
            .publisher::<SimControlMsg>(&ipc::service_name(&cell, "daemon", "sim_control").unwrap())
            .unwrap();
        reap.0.push(spawn_controller(&cell));
        let armed = wait_for("the controller to arm the cell", || {
            safety.latest().unwrap().filter(|m| m.state == SAFETY_ARMED)
        });
        control
            .publish(SimControlMsg::new(1, op, device, 0, 0, [0.0; 6]))
            .unwrap();
        let tripped = wait_for("the safe state after the sabotage", || {
            safety
                .latest()
                .unwrap()
                .filter(|m| m.state == SAFETY_SAFE && m.since_cycle > armed.since_cycle)
        });
        assert_eq!(
            SafeReason::from_code(tripped.reason),
            Some(reason),
            "{}",
            tripped.text()
        );
        assert!(tripped.text().contains(device), "{}", tripped.text());
        let status = Command::new(env!("CARGO_BIN_EXE_hotcell"))
            .args(["status", "--name", &cell])
            .output()
            .unwrap();
        let st = String::from_utf8_lossy(&status.stdout);
        assert!(
            st.contains("safety: SAFE") && st.contains(reason.as_str()) && st.contains(device),
            "{st}"
        );
        // The driver stays dead (or hung): the controller's arm requests
        // are refused, the cell stays safe.
        let later = wait_for("100 more cycles", || {
            safety
                .latest()
                .unwrap()
                .filter(|m| m.cycle > tripped.cycle + 100)
        });
        assert_eq!(later.state, SAFETY_SAFE, "{}", later.text());
        drop(reap);
        let recorded = stop_daemon(daemon, &mut out);
        assert!(recorded.contains("(0 dropped)"), "{recorded}");

        let rec = Recording::read(&path).unwrap();
        let period_ns: u64 = rec.metadata["hotcell-run"]["period_ns"].parse().unwrap();
        let ctl = rec
            .topic::<SimControlMsg>(&ipc::service_name(&cell, "daemon", "sim_control").unwrap())
            .unwrap();
        assert_eq!(ctl.len(), 1);
        let sabotaged_at = ctl[0].0;
        let states = rec
            .topic::<SafetyStateMsg>(&ipc::service_name(&cell, "daemon", "safety").unwrap())
            .unwrap();
        let (safe_at, safe) = states
            .iter()
            .find(|(t, m)| *t >= sabotaged_at && m.state == SAFETY_SAFE)
            .copied()
            .unwrap();
        assert_eq!(SafeReason::from_code(safe.reason), Some(reason));
        let on_clock = (safe_at - sabotaged_at) / period_ns;
        // In executed cycles (the loop's, as every message carries): the
        // cycle of the sabotage is that of the samples recorded with it.
        let wheels = rec
            .topic::<WheelStatesMsg>(&ipc::service_name(&cell, "cobot", "wheel_states").unwrap())
            .unwrap();
        let sabotage_cycle = wheels
            .iter()
            .find(|(t, _)| *t >= sabotaged_at)
            .map(|(_, m)| m.cycle)
            .unwrap();
        let cycles = safe.since_cycle - sabotage_cycle;
        assert!(cycles <= 2, "safe {cycles} cycles after the sabotage");
        println!(
            "{device}: driver task {} at {:.3} s, safe at {:.3} s ({cycles} cycles, {on_clock} periods of the cell clock): {}",
            if op == CONTROL_DRIVER_KILL {
                "killed"
            } else {
                "hung"
            },
            sabotaged_at as f64 * 1e-9,
            safe_at as f64 * 1e-9,
            safe.text()
        );
        let _ = std::fs::remove_file(&path);
    }
}

// ---------------------------------------------------------------------------
// A device-clocked loop on the simulated force sensor's stream.
// ---------------------------------------------------------------------------

/// `hotcell_runtime::periodic::DeviceClocked` paced by the simulated
/// handle force sensor's stream: the sensor's driver thread steps the cell
/// one period per sample and sends each sample; the loop, held up while a
/// burst of five arrives, runs once on the newest (four drained), then
/// follows the stream sample by sample; a silent sensor ends a wait in an
/// error, not a tick.
#[test]
fn a_device_clocked_loop_follows_the_sim_force_stream_draining_to_the_newest() {
    let _serial = serial();
    use hotcell_hal::force::ForceSensor as _;
    use hotcell_runtime::periodic::DeviceClocked;
    let config =
        hotcell::config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim-cell.toml"))
            .unwrap();
    let handle = hotcell::cell::build_sim(&config).unwrap();
    let (samples_tx, samples_rx) = std::sync::mpsc::channel();
    let (more_tx, more_rx) = std::sync::mpsc::channel::<usize>();
    let (sent_tx, sent_rx) = std::sync::mpsc::channel();
    let driver = std::thread::spawn(move || {
        let mut sensor = handle.sim().force_sensor("cobot-handle-ft").unwrap();
        let mut sent = Vec::new();
        while let Ok(n) = more_rx.recv() {
            for _ in 0..n {
                handle.sim().step(Duration::from_millis(1));
                let s = sensor.read().unwrap();
                sent.push(s.sequence);
                samples_tx.send(s).unwrap();
            }
            sent_tx.send(sent.clone()).unwrap();
        }
    });
    let mut lp = DeviceClocked::new(samples_rx, PHASE);
    // The loop is held up while five samples arrive.
    more_tx.send(5).unwrap();
    let sent = sent_rx.recv().unwrap();
    let t = lp.wait().unwrap();
    assert_eq!(t.sample.sequence, sent[4], "the newest of {sent:?}");
    assert_eq!((t.index, t.drained), (1, 4));
    // Then it keeps up: one tick per sample, nothing drained.
    for k in 0..3 {
        more_tx.send(1).unwrap();
        let sent = sent_rx.recv().unwrap();
        let t = lp.wait().unwrap();
        assert_eq!(t.sample.sequence, *sent.last().unwrap());
        assert!(t.sample.sequence > sent[4 + k], "{sent:?}");
        assert_eq!(t.drained, 0);
    }
    assert_eq!((lp.ticks(), lp.drained()), (4, 4));
    // The sensor's driver ends: silence is an error after the timeout.
    drop(more_tx);
    driver.join().unwrap();
    let mut silent = DeviceClocked::new(std::sync::mpsc::channel::<u8>().1, Duration::ZERO);
    assert!(silent.wait().is_err());
    assert_eq!(silent.silences(), 1);
}

// ---------------------------------------------------------------------------
// The demo's teleautonomy cut out of process.
// ---------------------------------------------------------------------------

/// The environment variable that turns `teleauto_controller_process` into
/// the cut's controller child: the cell name.
const TELEAUTO_ENV: &str = "HOTCELL_TEST_TELEAUTO_CELL";

/// The figures of a cut, as exact bits, named.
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

/// `hotcell demo`'s teleautonomy cut (`teleautonomy.auto`: the pipe
/// perceived by structured light, no faults) runs out of process: the
/// daemon (`hotcell run --lockstep --sim-control`) hosts the arm and its
/// wrist sensor, the controller child builds the same controller on
/// `IpcArm` + `IpcForceSensor` (`hotcell::teleauto_ipc`) and cuts to the
/// end; every figure equals the in-process run's on the same seed, bit for
/// bit. The child runs no simulator: it measures the pipe through the
/// daemon (the inspection scan on `IpcPanTilt`, `IpcProjector` and
/// `IpcCamera`, paced by the lockstep cycles, the images rendered by the
/// daemon's simulator); the truth the figures are scored against is the
/// daemon's `arm/sim_tool_pose` and the config's scene.
#[test]
fn in_lockstep_the_out_of_process_teleautonomy_cut_matches_the_in_process_run_exactly() {
    let _serial = serial();
    use hotcell::teleauto::{CutParams, Driver, PerceivedPipe, run_cut};
    let config =
        hotcell::config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim-cell.toml"))
            .unwrap();
    let source = PerceivedPipe {
        config: config.clone(),
        sensor: None,
    };
    let reference = run_cut(
        &config,
        Driver::Teleautonomy,
        &CutParams::default(),
        &source,
    )
    .unwrap();
    let m = reference.metrics;
    assert!(m.completed, "the in-process cut completes: {m:?}");

    let cell = format!("sim-cell-teleauto-{}", std::process::id());
    let (daemon, mut out) = start_daemon(
        &cell,
        &["--sim-control", "--lockstep", "--lockstep-timeout", "10"],
    );
    let mut reap = Reap(vec![daemon]);
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "teleauto_controller_process",
            "--ignored",
            "--nocapture",
        ])
        .env(TELEAUTO_ENV, &cell)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut child_out = BufReader::new(child.stdout.take().unwrap());
    reap.0.push(child);
    let line = read_line_containing(&mut child_out, "metrics ");
    let _ = read_line_containing(&mut child_out, "test result");
    let mut child = reap.0.pop().unwrap();
    assert!(child.wait().unwrap().success());
    let daemon = reap.0.pop().unwrap();
    let _ = stop_or_kill(daemon, &mut out);
    let got: Vec<(String, u64)> = line
        .split_whitespace()
        .skip(1)
        .map(|kv| {
            let (k, v) = kv.split_once('=').unwrap();
            (k.to_owned(), u64::from_str_radix(v, 16).unwrap())
        })
        .collect();
    let want = metric_bits(&m);
    println!("in process:     {m:?}");
    println!("out of process: {line}");
    assert_eq!(got.len(), want.len(), "{line}");
    for ((gk, gv), (wk, wv)) in got.iter().zip(&want) {
        assert_eq!(gk, wk);
        assert_eq!(
            gv, wv,
            "{wk}: out of process {gv:#x}, in process {wv:#x} ({m:?})"
        );
    }
}

/// The cut's controller child (run by the test above): the teleautonomy
/// cut over iceoryx2 against the lockstep daemon; prints its figures as
/// exact bits.
#[test]
#[ignore = "the controller process of in_lockstep_the_out_of_process_teleautonomy_cut_…"]
fn teleauto_controller_process() {
    let cell =
        std::env::var(TELEAUTO_ENV).expect("run by in_lockstep_the_out_of_process_teleautonomy_…");
    let config =
        hotcell::config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim-cell.toml"))
            .unwrap();
    let ipc = Ipc::new(false).unwrap();
    let at = hotcell::teleauto_ipc::IpcCut {
        cell,
        controller_id: (u64::from(std::process::id()) << 24) ^ 0x007e_1ea0,
        wait: Duration::from_secs(10),
    };
    let run = hotcell::teleauto_ipc::run_cut_over_ipc(
        &config,
        &ipc,
        &at,
        &hotcell::teleauto::CutParams::default(),
    )
    .unwrap();
    let fields: Vec<String> = metric_bits(&run.metrics)
        .iter()
        .map(|(k, v)| format!("{k}={v:x}"))
        .collect();
    eprintln!("out of process: {:?}", run.metrics);
    println!("metrics {}", fields.join(" "));
}

// ---------------------------------------------------------------------------
// Pan/tilt units, projectors and cameras over iceoryx2.
// ---------------------------------------------------------------------------

use hotcell_hal::camera::{Camera as _, CameraCalibration as _, PixelFormat};
use hotcell_hal::pantilt::{PanTilt as _, PanTiltPair};
use hotcell_hal::projector::Projector as _;
use hotcell_runtime::hal_backend::{IpcCamera, IpcPanTilt, IpcProjector};
use hotcell_runtime::ipc::{ImageHeaderMsg, PanTiltCommandMsg};

/// Heartbeats as `id` every millisecond on a thread of its own (a grab
/// holds the test's thread) until the flag is set; arms the cell.
fn heartbeat_thread(
    cell: String,
    id: u64,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let ipc = Ipc::new(false).unwrap();
        let hb = ipc
            .publisher::<HeartbeatMsg>(
                &ipc::service_name(&cell, "controller", "heartbeat").unwrap(),
            )
            .unwrap();
        let safety = ipc
            .subscriber::<SafetyStateMsg>(&ipc::service_name(&cell, "daemon", "safety").unwrap())
            .unwrap();
        let mut state = None;
        let mut seq = 0;
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            seq += 1;
            if let Some(m) = safety.latest().unwrap() {
                state = Some(m);
            }
            let epoch = match state {
                Some(s) if s.state == SAFETY_SAFE => s.epoch,
                _ => 0,
            };
            hb.publish(HeartbeatMsg::new(id, seq, epoch)).unwrap();
            std::thread::sleep(Duration::from_millis(1));
        }
    })
}

/// A client in another process moves the base pan/tilt unit, switches its
/// projector and grabs images through the daemon: the commands are checked
/// and acknowledged, the unit settles on the target, the images come in
/// the camera's format with increasing sequence numbers, the projector's
/// dots appear only with the beam on, and the recording holds every
/// command, grab and image header.
#[test]
fn a_client_moves_a_pan_tilt_unit_switches_the_projector_and_grabs_images_through_the_daemon() {
    use hotcell_hal::{Error as _, ErrorKind};
    let _serial = serial();
    let config =
        hotcell::config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim-cell.toml"))
            .unwrap();
    // Limits, pattern and intrinsics as the config gives them.
    let sim = hotcell::cell::build_sim(&config).unwrap();
    let limits = sim.sim().pan_tilt("sl-base-pt").unwrap().limits();
    let pattern = hotcell_hal::projector::Projector::pattern(
        &sim.sim().projector("sl-base-projector").unwrap(),
    )
    .clone();
    let mut sim_camera = sim.sim().camera("sl-base-camera").unwrap();
    let intrinsics = hotcell_hal::camera::CameraCalibration::intrinsics(&sim_camera);
    let format = sim_camera.format().unwrap();
    drop(sim);

    let cell = format!("sim-cell-sl-{}", std::process::id());
    let path = target_dir().join("structured-light.mcap");
    // The services are under test here, not the heartbeat's timing: a
    // deadline no starved client thread misses on a loaded machine.
    let (daemon, mut out) = start_daemon(
        &cell,
        &[
            "--record",
            path.to_str().unwrap(),
            "--heartbeat-deadline",
            "1000",
        ],
    );
    let daemon = Reap(vec![daemon]);
    // A Python subscriber (the PyPI package) reads the images too; it
    // starts (a second of CPU) before the cell is armed.
    let py = python_with_iceoryx2();
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/python/subscribe_image.py"
    );
    let mut python = Command::new(&py)
        .args([script, &cell, "sl-base-camera", "2"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut py_out = BufReader::new(python.stdout.take().unwrap());
    let python = Reap(vec![python]);
    read_line_containing(&mut py_out, "subscribed");
    let id = (u64::from(std::process::id()) << 24) ^ 0x005c_a7ed;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let beat = heartbeat_thread(cell.clone(), id, std::sync::Arc::clone(&stop));
    let ipc = Ipc::new(false).unwrap();
    let safety = ipc
        .subscriber::<SafetyStateMsg>(&ipc::service_name(&cell, "daemon", "safety").unwrap())
        .unwrap();
    wait_for("the cell armed by the client", || {
        safety
            .latest()
            .unwrap()
            .filter(|s| s.state == SAFETY_ARMED && s.controller_id == id)
    });
    let stale = Duration::from_secs(5);
    let mut unit = IpcPanTilt::open(&ipc, &cell, "sl-base-pt", id, limits, stale).unwrap();
    let mut projector =
        IpcProjector::open(&ipc, &cell, "sl-base-projector", id, pattern.clone(), stale).unwrap();
    let mut camera = IpcCamera::open(
        &ipc,
        &cell,
        "sl-base-camera",
        id,
        (intrinsics, format),
        Duration::from_secs(20),
    )
    .unwrap();
    assert_eq!(camera.intrinsics(), intrinsics);
    assert_eq!(projector.pattern(), &pattern);
    let start = wait_for("the unit's state", || unit.state().ok());
    assert!(
        (start.position.pan - (-0.656)).abs() < 1e-2,
        "the config's initial pan: {start:?}"
    );

    // Checked in the client: nothing is sent.
    let e = unit.move_to(PanTiltPair::new(f64::NAN, 0.0)).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::InvalidCommand, "{e}");
    let e = unit.move_to(PanTiltPair::new(3.0, 0.0)).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::OutOfRange, "{e}");
    let e = unit
        .move_by(PanTiltPair::new(0.0, f64::INFINITY))
        .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::InvalidCommand, "{e}");

    // A small move, acknowledged by the daemon, settles on the target.
    let target = PanTiltPair::new(start.position.pan + 0.02, start.position.tilt - 0.01);
    unit.move_to(target).unwrap();
    let settled = wait_for("the unit settled on the target", || {
        unit.state().ok().filter(|s| {
            s.settled
                && (s.position.pan - target.pan).abs() < 2e-3
                && (s.position.tilt - target.tilt).abs() < 2e-3
        })
    });
    assert!(settled.stamp > start.stamp);

    // Beam off, then on: a frame with the dots differs from one without.
    let grab = |camera: &mut IpcCamera| {
        wait_for("a frame", || match camera.capture() {
            Ok(f) => Some((f.meta, f.data.to_vec())),
            // The simulated camera exposes 30 frames a second: a grab
            // inside the same frame period is refused.
            Err(e) if e.kind() == ErrorKind::Other => None,
            Err(e) => panic!("grab: {e}"),
        })
    };
    projector.set_enabled(false).unwrap();
    assert!(!projector.is_enabled().unwrap());
    let (dark_meta, dark) = grab(&mut camera);
    projector.set_enabled(true).unwrap();
    assert!(projector.is_enabled().unwrap());
    let (lit_meta, lit) = grab(&mut camera);
    for m in [&dark_meta, &lit_meta] {
        assert_eq!(m.format, format);
        assert_eq!(m.format.pixel_format, PixelFormat::Grey8);
        assert_eq!((m.format.width, m.format.height), (1280, 960));
    }
    assert_eq!(dark.len(), format.frame_len().unwrap());
    assert!(lit_meta.sequence > dark_meta.sequence);
    assert!(lit_meta.stamp > dark_meta.stamp);
    let bright = |img: &[u8]| img.iter().filter(|&&p| p > 200).count();
    assert!(
        bright(&lit) > bright(&dark) + 50,
        "the dots show with the beam on: {} vs {} bright pixels",
        bright(&lit),
        bright(&dark)
    );
    assert_eq!(camera.format().unwrap(), format);
    // What Python read: the same headers and bytes.
    let mut py_text = String::new();
    std::io::Read::read_to_string(&mut py_out, &mut py_text).unwrap();
    let mut python = python;
    assert!(
        python.0.pop().unwrap().wait().unwrap().success(),
        "{py_text}"
    );
    let py_images: Vec<Vec<&str>> = py_text
        .lines()
        .filter(|l| l.starts_with("image ") && l.split(' ').nth(11) == Some("0"))
        .map(|l| l.split(' ').collect())
        .collect();
    assert_eq!(py_images.len(), 2, "{py_text}");
    for (f, (meta, data)) in py_images
        .iter()
        .zip([(&dark_meta, &dark), (&lit_meta, &lit)])
    {
        let sum: u64 = data.iter().map(|&b| u64::from(b)).sum();
        let want = [
            meta.sequence.to_string(),
            meta.stamp.as_nanos().to_string(),
            "1280".to_owned(),
            "960".to_owned(),
            meta.format.stride.to_string(),
            "GREY".to_owned(),
        ];
        assert_eq!(f[2], want[0], "{f:?}");
        assert_eq!(f[4], want[1], "{f:?}");
        assert_eq!(&f[5..9], &want[2..6], "{f:?}");
        assert_eq!(f[9], meta.exposure.as_nanos().to_string(), "{f:?}");
        assert_eq!(f[10], data.len().to_string(), "{f:?}");
        assert_eq!(f[12], sum.to_string(), "python's byte sum: {f:?}");
    }
    let now = wait_for("the safety state", || safety.latest().unwrap());
    assert_eq!(
        now.state,
        SAFETY_ARMED,
        "the cell stayed armed: {}",
        now.text()
    );
    projector.set_enabled(false).unwrap();

    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    beat.join().unwrap();
    let _ = stop_daemon(daemon, &mut out);
    let rec = Recording::read(&path).unwrap();
    let commands = rec
        .topic::<PanTiltCommandMsg>(&ipc::service_name(&cell, "sl-base-pt", "command").unwrap())
        .unwrap();
    assert_eq!(commands.len(), 1, "only the checked move was sent");
    assert_eq!(
        (commands[0].1.pan, commands[0].1.tilt),
        (target.pan, target.tilt)
    );
    let images = rec
        .topic::<ImageHeaderMsg>(&ipc::service_name(&cell, "sl-base-camera", "image").unwrap())
        .unwrap();
    let sent: Vec<_> = images.iter().filter(|(_, h)| h.error == 0).collect();
    assert_eq!(sent.len(), 2, "{images:?}");
    assert_eq!(sent[1].1.sequence, lit_meta.sequence);
    assert_eq!(sent[1].1.data_len as usize, lit.len());
    assert_eq!(sent[1].1.controller_id, id);
    println!(
        "moved to {target:?}, settled at {:?}; frames {} and {}: {} vs {} bright pixels",
        settled.position,
        dark_meta.sequence,
        lit_meta.sequence,
        bright(&dark),
        bright(&lit)
    );
}
