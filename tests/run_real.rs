//! `hotcell run` on a cell with real backends (`hotcell::cell::real`): the
//! daemon hosts the arm's two CiA 402 drives (emulated nodes on an
//! in-process virtual bus, reached through an emulated slcan adapter on a
//! pseudo-terminal, their plants a simulated arm stepped in real time) and
//! an ATI Net F/T (`hotcell emulate netft` on a loopback UDP port). A
//! controller in this process speaks iceoryx2: it reads the joint states
//! and wrenches, arms the cell and jogs joint 1, which the emulated drive
//! moves. Killing the Net F/T emulator, or muting a drive, puts the cell
//! in its safe state within the device's bound, and `hotcell status`
//! names the device; a drive that never boots refuses the start.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use core::time::Duration;
use std::io::{BufRead as _, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use hotcell_runtime::ipc::{
    self, ARM_MODE_VELOCITY, ArmCommandMsg, ForceSampleMsg, HeartbeatMsg, Ipc, JointStatesMsg,
    SAFETY_ARMED, SAFETY_SAFE, SafetyStateMsg,
};
use hotcell_runtime::supervisor::SafeReason;

#[path = "support/daemon.rs"]
mod daemon;
#[path = "support/lines.rs"]
mod lines;
#[path = "support/real_cell.rs"]
mod real_cell;
#[path = "support/wait.rs"]
mod wait;

use daemon::{Reaped, start_daemon, status, stop_daemon};
use wait::wait_for;

use real_cell::{CanRig, HEARTBEAT};

/// The loop period (the config's `physics_step`), s.
const PERIOD: f64 = 0.001;
/// Joint 1's commanded velocity, rad/s.
const JOG: f64 = 0.3;
/// The Net F/T's read timeout and the monitor's maximum sample age, s.
const NETFT_TIMEOUT: f64 = 0.2;
const NETFT_MAX_AGE: f64 = 0.05;

fn header(name: &str) -> String {
    format!("[cell]\nname = \"{name}\"\nseed = 5\nphysics_step = {PERIOD}\n")
}

fn canopen_arm(port: &str, nodes: &str) -> String {
    real_cell::arm(&real_cell::canopen_arm_backend(port, nodes))
}

fn netft(address: &str) -> String {
    format!(
        r#"
[[force_sensor]]
name = "wrist-ft"
measures = "unloaded"
monitor = {{ max_age = {NETFT_MAX_AGE}, max_repeats = 50 }}
backend = {{ kind = "netft", address = "{address}", counts_per_force = 1000000, counts_per_torque = 1000000, rate = 1000, timeout = {NETFT_TIMEOUT} }}
"#
    )
}

/// The daemon tests one at a time (each runs a 1 kHz loop, driver threads
/// and emulators on a 2-core machine).
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The arm's CiA 402 drives on the emulated bus ([`CanRig`]), their plants
/// a simulated arm. `mute` silences joint 2's drive (no heartbeats, no
/// PDOs).
struct ArmRig {
    can: CanRig,
    mute: Arc<AtomicBool>,
}

impl ArmRig {
    fn start() -> Self {
        let text = format!("{}{}", header("rig"), real_cell::arm(r#"{ kind = "sim" }"#));
        let (sim, bus) = real_cell::sim_bus(&text);
        let mut drives = real_cell::arm_drives(&bus, &sim);
        let mute = Arc::new(AtomicBool::new(false));
        let muted = Arc::clone(&mute);
        let can = CanRig::start(&bus, sim, move || {
            drives[1].set_silent(muted.load(Ordering::Relaxed));
            for d in &mut drives {
                d.advance(Duration::ZERO);
            }
        });
        Self { can, mute }
    }
}

/// `hotcell emulate netft` on a loopback port: the child and its address.
fn spawn_netft() -> (Reaped, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args(["emulate", "netft", "--bind", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let address = line
        .trim()
        .strip_prefix("netft: ")
        .unwrap_or_else(|| panic!("{line}"))
        .to_owned();
    (Reaped(child), address)
}

/// The cell `real-run-WHAT-PID`: its name and its config (the header,
/// then `devices`) in `cell.toml` of the temp dir `what`.
fn cell_config(what: &str, devices: &str) -> (String, PathBuf) {
    let cell = format!("real-run-{what}-{}", std::process::id());
    let config = real_cell::temp_dir("run-real", what).join("cell.toml");
    std::fs::write(&config, format!("{}{devices}", header(&cell))).unwrap();
    (cell, config)
}

/// The controller: heartbeats every millisecond, arms the cell once (by
/// echoing the safe state's epoch) and jogs joint 1 while armed.
fn spawn_controller(cell: &str, id: u64, stop: &Arc<AtomicBool>) -> JoinHandle<()> {
    let (cell, stop) = (cell.to_owned(), Arc::clone(stop));
    std::thread::spawn(move || {
        let ipc = Ipc::new(false).unwrap();
        let svc = |d: &str, s: &str| ipc::service_name(&cell, d, s).unwrap();
        let hb = ipc
            .publisher::<HeartbeatMsg>(&svc("controller", "heartbeat"))
            .unwrap();
        let cmd = ipc
            .publisher::<ArmCommandMsg>(&svc("arm", "command"))
            .unwrap();
        let safety = ipc
            .subscriber::<SafetyStateMsg>(&svc("daemon", "safety"))
            .unwrap();
        let (mut state, mut was_armed) = (None::<SafetyStateMsg>, false);
        let mut seq = 0;
        while !stop.load(Ordering::Relaxed) {
            seq += 1;
            if let Some(m) = safety.latest().unwrap() {
                state = Some(m);
            }
            let armed = state.is_some_and(|s| s.state == SAFETY_ARMED && s.controller_id == id);
            was_armed |= armed;
            let epoch = match state {
                Some(s) if s.state == SAFETY_SAFE && !was_armed => s.epoch,
                _ => 0,
            };
            hb.publish(HeartbeatMsg::new(id, seq, epoch)).unwrap();
            if armed {
                cmd.publish(ArmCommandMsg::new(id, seq, ARM_MODE_VELOCITY, &[JOG, 0.0]))
                    .unwrap();
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    })
}

struct Client {
    safety: hotcell_runtime::ipc::Sub<SafetyStateMsg>,
    joints: hotcell_runtime::ipc::Sub<JointStatesMsg>,
}

impl Client {
    /// Subscribed to `cell`'s safety state and its arm's joint states.
    fn subscribe(node: &Ipc, cell: &str) -> Self {
        let svc = |d: &str, s: &str| ipc::service_name(cell, d, s).unwrap();
        Self {
            safety: node.subscriber(&svc("daemon", "safety")).unwrap(),
            joints: node.subscriber(&svc("arm", "joint_states")).unwrap(),
        }
    }
}

/// Arms the cell with a controller thread and checks joint 1 moves:
/// returns the armed state.
fn arm_and_jog(c: &Client, cell: &str, id: u64, stop: &Arc<AtomicBool>) -> SafetyStateMsg {
    let first = wait_for("the first safety state", || c.safety.latest().unwrap());
    assert_eq!(first.state, SAFETY_SAFE);
    assert_eq!(first.reason, SafeReason::Startup.code());
    let start = wait_for("joint states", || c.joints.latest().unwrap());
    assert_eq!(start.count, 2);
    // The emulated drives start where the simulated arm's joints do.
    assert!(
        (start.position[0] - 0.3).abs() < 0.01,
        "{:?}",
        start.position
    );
    assert!(
        (start.position[1] + 0.2).abs() < 0.01,
        "{:?}",
        start.position
    );
    let _controller = spawn_controller(cell, id, stop);
    let armed = wait_for("the controller to arm the cell", || {
        c.safety
            .latest()
            .unwrap()
            .filter(|m| m.state == SAFETY_ARMED)
    });
    assert_eq!(armed.controller_id, id, "{}", armed.text());
    // The command reaches the emulated drive, which moves the joint: read
    // back through its TPDOs and the daemon.
    let moving = wait_for("joint 1 to move", || {
        c.joints
            .latest()
            .unwrap()
            .filter(|m| m.position[0] - start.position[0] > 0.03)
    });
    assert!(
        moving.velocity[0] > 0.0 && moving.velocity[0] <= JOG + 0.05,
        "{:?}",
        moving.velocity
    );
    assert!(
        (moving.position[1] - start.position[1]).abs() < 0.01,
        "joint 2 holds"
    );
    let s = status(cell);
    assert!(s.contains("safety: ARMED"), "{s}");
    armed
}

/// The safe state entered after `after` (a cycle seen once the fault was
/// made), for `reason` naming `device`, within `bound` cycles.
fn tripped(c: &Client, after: u64, armed: u64, bound: u64) -> SafetyStateMsg {
    let t = wait_for("the safe state", || {
        c.safety
            .latest()
            .unwrap()
            .filter(|m| m.state == SAFETY_SAFE && m.since_cycle > armed)
    });
    let late = t.since_cycle.saturating_sub(after);
    assert!(
        late <= bound,
        "safe {late} cycles after the fault (bound {bound}): {}",
        t.text()
    );
    t
}

#[test]
fn the_daemon_hosts_canopen_drives_and_a_netft_and_a_dead_sensor_trips_the_cell() {
    let _serial = serial();
    let rig = ArmRig::start();
    let (netft_child, address) = spawn_netft();
    let devices = canopen_arm(&rig.can.path, "[1, 2]") + &netft(&address);
    let (cell, config) = cell_config("netft", &devices);
    let stderr = config.with_file_name("stderr.txt");
    let (daemon, mut out) = start_daemon(&config, &cell, &stderr, &[]);

    let ipc = Ipc::new(false).unwrap();
    let c = Client::subscribe(&ipc, &cell);
    let wrench = ipc
        .subscriber::<ForceSampleMsg>(&ipc::service_name(&cell, "wrist-ft", "wrench").unwrap())
        .unwrap();
    // The Net F/T's stream through the daemon: fresh samples.
    let w1 = wait_for("a wrench", || wrench.latest().unwrap());
    let w2 = wait_for("a newer wrench", || {
        wrench
            .latest()
            .unwrap()
            .filter(|m| m.sequence > w1.sequence)
    });
    assert!(w2.wrench.iter().all(|x| x.is_finite()), "{:?}", w2.wrench);
    assert!(w2.stamp_ns > w1.stamp_ns);

    let stop = Arc::new(AtomicBool::new(false));
    let id = (u64::from(std::process::id()) << 24) ^ 0x00f7_0001;
    let armed = arm_and_jog(&c, &cell, id, &stop);

    // The sensor dies: the cell is safe within its read timeout and the
    // monitor's age bound (in cycles), for a reason naming it.
    drop(netft_child);
    let after = c.safety.latest().unwrap().map_or(armed.cycle, |m| m.cycle);
    let bound = ((NETFT_TIMEOUT + NETFT_MAX_AGE) / PERIOD) as u64 + 2;
    let t = tripped(&c, after, armed.since_cycle, bound);
    let reason = SafeReason::from_code(t.reason);
    assert!(
        matches!(
            reason,
            Some(SafeReason::DriverDead | SafeReason::StaleData | SafeReason::DriverLate)
        ),
        "{}",
        t.text()
    );
    assert!(t.text().contains("`wrist-ft`"), "{}", t.text());
    let s = status(&cell);
    assert!(
        s.contains("safety: SAFE") && s.contains("`wrist-ft`"),
        "{s}"
    );
    // The arm's drives were quick-stopped: joint 1 comes to rest.
    wait_for("joint 1 to stop", || {
        c.joints
            .latest()
            .unwrap()
            .filter(|m| m.cycle > t.since_cycle + 100 && m.velocity[0].abs() < 1e-3)
    });
    stop.store(true, Ordering::Relaxed);
    let errors = stop_daemon(daemon, &mut out, &stderr);
    eprintln!("{errors}");
    // Everything crossed the emulated adapter.
    let stats = rig.can.adapter.stats();
    assert!(stats.sent > 100 && stats.forwarded > 100, "{stats:?}");
}

#[test]
fn a_drive_that_stops_heartbeating_trips_the_cell_naming_the_arm() {
    let _serial = serial();
    let rig = ArmRig::start();
    let (cell, config) = cell_config("mute", &canopen_arm(&rig.can.path, "[1, 2]"));
    let stderr = config.with_file_name("stderr.txt");
    let (daemon, mut out) = start_daemon(&config, &cell, &stderr, &[]);
    let ipc = Ipc::new(false).unwrap();
    let c = Client::subscribe(&ipc, &cell);
    let stop = Arc::new(AtomicBool::new(false));
    let id = (u64::from(std::process::id()) << 24) ^ 0x00f7_0002;
    let armed = arm_and_jog(&c, &cell, id, &stop);

    // Joint 2's drive goes silent: no PDOs, no heartbeat. Safe within
    // the heartbeat's consumer timeout (cycles), naming the arm or its
    // joint.
    rig.mute.store(true, Ordering::Relaxed);
    let after = c.safety.latest().unwrap().map_or(armed.cycle, |m| m.cycle);
    let bound = (HEARTBEAT / PERIOD) as u64 + 10;
    let t = tripped(&c, after, armed.since_cycle, bound);
    let text = t.text();
    assert!(
        text.contains("`arm`") || text.contains("`arm-j2`"),
        "{text}"
    );
    let s = status(&cell);
    assert!(s.contains("safety: SAFE") && s.contains("`arm"), "{s}");
    stop.store(true, Ordering::Relaxed);
    let errors = stop_daemon(daemon, &mut out, &stderr);
    eprintln!("{errors}");
}

#[test]
fn a_drive_that_never_boots_refuses_the_start_naming_it() {
    let _serial = serial();
    let rig = ArmRig::start();
    // Joint 2 on node 9, which nothing on the bus answers.
    let (_, config) = cell_config("noboot", &canopen_arm(&rig.can.path, "[1, 9]"));
    let o = Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args(["run", config.to_str().unwrap(), "--duration", "5"])
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(o.status.code(), Some(1), "{text}");
    assert!(!text.contains("panicked"), "{text}");
    assert!(
        text.contains("`arm-j2` did not open") && text.contains("node 9"),
        "{text}"
    );
    assert!(text.contains("refusing to start"), "{text}");
    assert!(!text.contains("waiting for a controller"), "{text}");
    // Simulation-only options are refused on a real cell (bad usage).
    for flag in ["--lockstep", "--sim-control"] {
        let o = Command::new(env!("CARGO_BIN_EXE_hotcell"))
            .args(["run", config.to_str().unwrap(), flag])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{flag}: {err}");
        assert!(err.contains("for simulated cells only"), "{err}");
    }
}
