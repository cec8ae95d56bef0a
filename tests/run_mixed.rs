//! `hotcell run` on mixed cells — some devices real, some simulated — and
//! the CiA 401 projector through the daemon:
//!
//! - the arm's two CiA 402 drives and the projector's CiA 401 I/O node
//!   (emulated nodes on one in-process virtual bus behind an emulated
//!   slcan adapter on a pty, their plants a simulated cell stepped in real
//!   time) next to a simulated force sensor: a controller in this process
//!   arms the cell — the daemon reports it arming, cycle after cycle, while
//!   the drives enable on their driver task, then armed — and switches the
//!   projector through the daemon's projector service (`IpcProjector`):
//!   the emulated node's laser output follows, and the daemon's shutdown
//!   switches it off;
//! - a simulated arm next to a CiA 401 projector served by
//!   `hotcell emulate cia401 --slcan` in its own process: killing that
//!   process puts the cell in its safe state naming the projector.
//!
//! The loop's lateness and misses while arming (from `daemon/loop_stats`)
//! are printed; the checks are on cycles and states, not on time.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use core::time::Duration;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use hotcell_can::canopen::NodeId;
use hotcell_hal::Bounds;
use hotcell_hal::camera::CameraIntrinsics;
use hotcell_hal::pantilt::{PanTilt as _, PanTiltLimits, PanTiltPair};
use hotcell_hal::projector::{BeamPattern, Projector as _};
use hotcell_runtime::hal_backend::{IpcPanTilt, IpcProjector};
use hotcell_runtime::ipc::{
    self, ESTOP_ENGAGE, EStopMsg, ForceSampleMsg, HeartbeatMsg, Ipc, JointStatesMsg, LoopStatsMsg,
    ProjectorStateMsg, SAFETY_ARMED, SAFETY_ARMING, SAFETY_SAFE, SafetyStateMsg, Sub, ToolPoseMsg,
};
use hotcell_runtime::record::Recording;
use hotcell_runtime::supervisor::SafeReason;
use hotcell_sim::SimProjector;
use hotcell_sim::emulate::cia401::{Cia401Emulator, Cia401EmulatorConfig};

#[path = "support/daemon.rs"]
mod daemon;
#[path = "support/emulator.rs"]
mod emulator;
#[path = "support/lines.rs"]
mod lines;
#[path = "support/real_cell.rs"]
mod real_cell;
#[path = "support/wait.rs"]
mod wait;

use daemon::{start_daemon, status, stop_daemon};
use wait::wait_for;

use emulator::Emulator;
use real_cell::CanRig;

/// The loop period (the config's `physics_step`), s.
const PERIOD: f64 = 0.001;
const IO_NODE: u8 = 20;
/// The I/O node's heartbeat (consumer timeout), s.
const IO_HEARTBEAT: f64 = 0.2;

fn header(name: &str) -> String {
    format!("[cell]\nname = \"{name}\"\nseed = 7\nphysics_step = {PERIOD}\n")
}

/// The projector; `@BACKEND@` is its backend.
const PROJECTOR: &str = r#"
[[projector]]
name = "projector"
mount = { world = { xyz = [0.0, 0.0, 1.0], rpy = [0.0, 0.0, 0.0] } }
pattern = { rows = 5, cols = 5, pitch_px = 40.0, intrinsics = { width = 800, height = 600, fx = 900.0, fy = 900.0, cx = 399.5, cy = 299.5 } }
backend = @BACKEND@
"#;

/// A FLIR PTU; `@PORT@` is its serial port.
const FLIR_PTU: &str = r#"
[[pan_tilt]]
name = "flir-pt"
mount = { world = { xyz = [0.0, 0.5, 0.9], rpy = [0.0, 0.0, 0.0] } }
limits = { pan = [-2.775, 2.775], tilt = [-0.82, 0.54], max_speed = [1.0, 1.0], max_acceleration = [4.0, 4.0] }
backend = { kind = "ptu-flir", port = "@PORT@", baud = 9600, reply_timeout = 0.5 }
"#;

/// The FLIR PTU's limits, as its config gives them.
fn flir_limits() -> PanTiltLimits {
    PanTiltLimits {
        pan: Bounds::try_new(-2.775, 2.775).unwrap(),
        tilt: Bounds::try_new(-0.82, 0.54).unwrap(),
        max_speed: PanTiltPair::new(1.0, 1.0),
        max_acceleration: PanTiltPair::new(4.0, 4.0),
    }
}

/// A simulated force sensor (the mixed cell's simulated part).
const SIM_FORCE: &str = r#"
[[force_sensor]]
name = "sim-ft"
measures = "unloaded"
monitor = { max_age = 0.05, max_repeats = 50 }
backend = { kind = "sim", rate = 1000.0, force_range = 290.0, torque_range = 10.0 }
"#;

fn projector(backend: &str) -> String {
    PROJECTOR.replace("@BACKEND@", backend)
}

fn canopen_projector(port: &str) -> String {
    projector(&format!(
        r#"{{ kind = "canopen", port = "{port}", bitrate = 1000000, node_id = {IO_NODE}, heartbeat = {IO_HEARTBEAT} }}"#
    ))
}

/// The config's pattern (for the projector's client).
fn pattern() -> BeamPattern {
    let k = CameraIntrinsics::try_new(800, 600, 900.0, 900.0, 399.5, 299.5).unwrap();
    BeamPattern::grid(5, 5, 40.0, k).unwrap()
}

/// The daemon tests one at a time (each runs a 1 kHz loop, driver threads
/// and emulators on a small machine).
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The arm's CiA 402 drives and the projector's CiA 401 I/O node on one
/// emulated bus; `laser` is the simulated projector the node switches.
struct Rig {
    can: CanRig,
    laser: SimProjector,
}

impl Rig {
    fn start() -> Self {
        let text = format!(
            "{}{}{}",
            header("rig"),
            real_cell::arm(r#"{ kind = "sim" }"#),
            projector(r#"{ kind = "sim" }"#)
        );
        let (sim, bus) = real_cell::sim_bus(&text);
        let mut drives = real_cell::arm_drives(&bus, &sim);
        let laser = sim.projector("projector").unwrap();
        let mut io = Cia401Emulator::new(
            &bus,
            sim.projector("projector").unwrap(),
            Cia401EmulatorConfig {
                node: NodeId::try_new(IO_NODE).unwrap(),
                ..Cia401EmulatorConfig::default()
            },
        )
        .unwrap();
        let can = CanRig::start(&bus, sim, move || {
            for d in &mut drives {
                d.advance(Duration::ZERO);
            }
            io.advance(Duration::ZERO);
        });
        Self { can, laser }
    }

    fn laser_on(&mut self) -> bool {
        hotcell_hal::projector::Projector::is_enabled(&mut self.laser).unwrap()
    }
}

/// The cell `mixed-run-WHAT-PID`: its name and its config (the header,
/// then `devices`) in `cell.toml` of the temp dir `what`.
fn cell_config(what: &str, devices: &str) -> (String, PathBuf) {
    let cell = format!("mixed-run-{what}-{}", std::process::id());
    let config = real_cell::temp_dir("run-mixed", what).join("cell.toml");
    std::fs::write(&config, format!("{}{devices}", header(&cell))).unwrap();
    (cell, config)
}

/// The controller's heartbeat: every millisecond, arming the cell once
/// (echoing the safe state's epoch).
fn spawn_heartbeat(cell: &str, id: u64, stop: &Arc<AtomicBool>) -> JoinHandle<()> {
    let (cell, stop) = (cell.to_owned(), Arc::clone(stop));
    std::thread::spawn(move || {
        let ipc = Ipc::new(false).unwrap();
        let svc = |d: &str, s: &str| ipc::service_name(&cell, d, s).unwrap();
        let hb = ipc
            .publisher::<HeartbeatMsg>(&svc("controller", "heartbeat"))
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
            was_armed |= state.is_some_and(|s| s.state != SAFETY_SAFE && s.controller_id == id);
            let epoch = match state {
                Some(s) if s.state == SAFETY_SAFE && !was_armed => s.epoch,
                _ => 0,
            };
            hb.publish(HeartbeatMsg::new(id, seq, epoch)).unwrap();
            std::thread::sleep(Duration::from_millis(1));
        }
    })
}

/// Arms the cell with a heartbeat thread, following the safety state
/// every millisecond: returns the first armed state and the distinct
/// cycles the daemon published as arming.
fn arm(
    safety: &Sub<SafetyStateMsg>,
    cell: &str,
    id: u64,
    stop: &Arc<AtomicBool>,
) -> (SafetyStateMsg, Vec<u64>) {
    let _hb = spawn_heartbeat(cell, id, stop);
    let mut arming = Vec::new();
    let armed = wait_for("the controller to arm the cell", || {
        let m = safety.latest().unwrap()?;
        if m.state == SAFETY_ARMING {
            assert_eq!(m.controller_id, id, "{}", m.text());
            if arming.last() != Some(&m.cycle) {
                arming.push(m.cycle);
            }
        }
        assert!(
            m.state != SAFETY_SAFE || m.reason == SafeReason::Startup.code(),
            "tripped while arming: {}",
            m.text()
        );
        (m.state == SAFETY_ARMED).then_some(m)
    });
    assert_eq!(armed.controller_id, id, "{}", armed.text());
    (armed, arming)
}

/// The tool position of the test arm (`real_cell::arm`: its base at the
/// world origin, DH joints `d = 0.1, α = π/2` and `a = 0.3`, the tool
/// 0.1 m along the flange's z) at joints `q`, in closed form.
fn tool_position(q: [f64; 2]) -> [f64; 3] {
    let (s1, c1) = q[0].sin_cos();
    let (s2, c2) = q[1].sin_cos();
    [
        0.3 * c2 * c1 + 0.1 * s1,
        0.3 * c2 * s1 - 0.1 * c1,
        0.3 * s2 + 0.1,
    ]
}

/// The arm's `tool_pose` is the forward kinematics of its `joint_states`
/// of the same cycle; returns that cycle.
fn check_tool_pose(node: &Ipc, cell: &str) -> u64 {
    let svc = |s: &str| ipc::service_name(cell, "arm", s).unwrap();
    let poses = node.subscriber::<ToolPoseMsg>(&svc("tool_pose")).unwrap();
    let joints = node
        .subscriber::<JointStatesMsg>(&svc("joint_states"))
        .unwrap();
    let mut seen = Vec::new();
    let (pose, j) = wait_for("a tool pose and the joint states of its cycle", || {
        while let Some(m) = joints.next().unwrap() {
            seen.push(m);
        }
        let pose = poses.latest().unwrap()?;
        seen.iter()
            .find(|m| m.cycle == pose.cycle)
            .map(|j| (pose, *j))
    });
    assert_eq!(pose.stamp_ns, j.stamp_ns);
    let want = tool_position([j.position[0], j.position[1]]);
    for (got, want) in pose.translation.iter().zip(want) {
        assert!(
            (got - want).abs() < 1e-9,
            "{:?} vs {want:?}",
            pose.translation
        );
    }
    let norm = pose.rotation.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!((norm - 1.0).abs() < 1e-9, "{:?}", pose.rotation);
    pose.cycle
}

/// The newest loop statistics published at or after `cycle`.
fn stats_after(sub: &Sub<LoopStatsMsg>, cycle: u64) -> LoopStatsMsg {
    wait_for("loop statistics", || {
        sub.latest().unwrap().filter(|m| m.cycle >= cycle)
    })
}

#[test]
fn a_mixed_cell_arms_at_its_period_and_switches_the_cia401_projector() {
    let _serial = serial();
    let mut rig = Rig::start();
    let devices = format!(
        "{}{}{SIM_FORCE}",
        real_cell::arm(&real_cell::canopen_arm_backend(&rig.can.path, "[1, 2]")),
        canopen_projector(&rig.can.path),
    );
    let (cell, config) = cell_config("cia401", &devices);
    let stderr = config.with_file_name("stderr.txt");
    let recording = config.with_file_name("run.mcap");
    let (daemon, mut out) = start_daemon(
        &config,
        &cell,
        &stderr,
        &["--record", recording.to_str().unwrap()],
    );

    let node = Ipc::new(false).unwrap();
    let svc = |d: &str, s: &str| ipc::service_name(&cell, d, s).unwrap();
    let safety = node
        .subscriber::<SafetyStateMsg>(&svc("daemon", "safety"))
        .unwrap();
    let stats = node
        .subscriber::<LoopStatsMsg>(&svc("daemon", "loop_stats"))
        .unwrap();
    let joints = node
        .subscriber::<JointStatesMsg>(&svc("arm", "joint_states"))
        .unwrap();
    let wrench = node
        .subscriber::<ForceSampleMsg>(&svc("sim-ft", "wrench"))
        .unwrap();
    let projector_state = node
        .subscriber::<ProjectorStateMsg>(&svc("projector", "state"))
        .unwrap();
    // Both parts are served: the real arm's joints, the simulated
    // sensor's fresh samples, the real projector's state (off).
    let j = wait_for("joint states", || joints.latest().unwrap());
    assert_eq!(j.count, 2);
    assert!((j.position[0] - 0.3).abs() < 0.01, "{:?}", j.position);
    let w1 = wait_for("a wrench", || wrench.latest().unwrap());
    wait_for("a newer wrench", || {
        wrench
            .latest()
            .unwrap()
            .filter(|m| m.sequence > w1.sequence)
    });
    // The real arm's tool pose, from its measured joints.
    check_tool_pose(&node, &cell);
    let p = wait_for("the projector's state", || {
        projector_state.latest().unwrap()
    });
    assert_eq!(p.enabled, 0);
    assert!(!rig.laser_on());

    // Arming: the loop keeps running (and publishing) while the drives
    // enable.
    let first = wait_for("the first safety state", || safety.latest().unwrap());
    assert_eq!(first.state, SAFETY_SAFE);
    let before = stats_after(&stats, first.cycle);
    let stop = Arc::new(AtomicBool::new(false));
    let id = (u64::from(std::process::id()) << 24) ^ 0x00f7_1001;
    let (armed, arming) = arm(&safety, &cell, id, &stop);
    let after = stats_after(&stats, armed.cycle + 1);
    eprintln!(
        "arming: seen arming in cycles {arming:?}, armed (asked at cycle {}); \
         loop misses {} -> {} (+{}), max lateness {:.1} -> {:.1} µs, p99 {:.1} µs",
        armed.since_cycle,
        before.misses,
        after.misses,
        after.misses - before.misses,
        before.max_ns as f64 / 1e3,
        after.max_ns as f64 / 1e3,
        after.p99_ns as f64 / 1e3,
    );
    // The joints are read again once enabled.
    wait_for("joint states after arming", || {
        joints.latest().unwrap().filter(|m| m.cycle > armed.cycle)
    });
    let s = status(&cell);
    assert!(s.contains("safety: ARMED"), "{s}");

    // The projector through the daemon: the emulated node's laser output
    // follows.
    let mut projector = IpcProjector::open(
        &node,
        &cell,
        "projector",
        id,
        pattern(),
        Duration::from_secs(2),
    )
    .unwrap();
    projector.set_enabled(true).unwrap();
    assert!(projector.is_enabled().unwrap());
    wait_for("the laser on", || rig.laser_on().then_some(()));
    projector.set_enabled(false).unwrap();
    assert!(!projector.is_enabled().unwrap());
    wait_for("the laser off", || (!rig.laser_on()).then_some(()));
    projector.set_enabled(true).unwrap();
    wait_for("the laser on again", || rig.laser_on().then_some(()));

    // The console's E-stop: the safe state switches the laser off.
    let estop = node.publisher::<EStopMsg>(&svc("daemon", "estop")).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    let before = stats_after(&stats, 0);
    estop.update_connections();
    estop.publish(EStopMsg::new(1, ESTOP_ENGAGE)).unwrap();
    let t = wait_for("the safe state", || {
        safety
            .latest()
            .unwrap()
            .filter(|m| m.state == SAFETY_SAFE && m.since_cycle > armed.cycle)
    });
    assert_eq!(t.reason, SafeReason::EStop.code(), "{}", t.text());
    wait_for("the laser off", || (!rig.laser_on()).then_some(()));
    let after = stats_after(&stats, t.since_cycle + 1);
    eprintln!(
        "e-stop: safe at cycle {}; loop misses {} -> {} (+{}), max lateness {:.1} -> {:.1} µs",
        t.since_cycle,
        before.misses,
        after.misses,
        after.misses - before.misses,
        before.max_ns as f64 / 1e3,
        after.max_ns as f64 / 1e3,
    );
    projector.set_enabled(true).unwrap_err();
    assert!(!rig.laser_on(), "a safe cell switched the laser on");

    // The daemon's shutdown is a safe state too.
    stop.store(true, Ordering::Relaxed);
    let errors = stop_daemon(daemon, &mut out, &stderr);
    eprintln!("{errors}");
    assert!(!rig.laser_on(), "the laser stayed on after the shutdown");
    let stats = rig.can.adapter.stats();
    assert!(stats.sent > 100 && stats.forwarded > 100, "{stats:?}");

    // The recording's safety transitions: arming in the cycle the
    // controller armed, armed in a later cycle once the drives were
    // enabled — the loop ran its cycles meanwhile (on the cell clock).
    let rec = Recording::read(&recording).unwrap();
    let states = rec
        .topic::<SafetyStateMsg>(&svc("daemon", "safety"))
        .unwrap();
    let (arming_at, arming) = states
        .iter()
        .find(|(_, m)| m.state == SAFETY_ARMING)
        .copied()
        .unwrap_or_else(|| panic!("no arming state recorded: {states:?}"));
    let (armed_at, armed_rec) = states
        .iter()
        .find(|(_, m)| m.state == SAFETY_ARMED)
        .copied()
        .unwrap();
    eprintln!(
        "recorded: arming at cycle {}, armed at cycle {} ({:.1} ms later on the cell clock)",
        arming.cycle,
        armed_rec.cycle,
        (armed_at - arming_at) as f64 / 1e6
    );
    assert_eq!(arming.cycle, armed.since_cycle);
    assert_eq!(armed_rec.since_cycle, arming.cycle, "{}", armed_rec.text());
    assert!(
        armed_rec.cycle > arming.cycle && armed_at > arming_at,
        "armed in the cycle it was asked for: the enable ran in the loop"
    );
    assert!(
        states
            .iter()
            .filter(|(_, m)| m.state == SAFETY_SAFE)
            .all(
                |(_, m)| [SafeReason::EStop.code(), SafeReason::Shutdown.code()]
                    .contains(&m.reason)
            ),
        "tripped: {:?}",
        states.iter().map(|(_, m)| m.text()).collect::<Vec<_>>()
    );
}

#[test]
fn killing_the_cia401_emulator_trips_a_mixed_cell_naming_the_projector() {
    let _serial = serial();
    let emu = Emulator::spawn(&[
        "emulate",
        "cia401",
        "--slcan",
        "--node",
        &IO_NODE.to_string(),
    ]);
    let port = emu.after("pty: ");
    let flir = Emulator::spawn(&["emulate", "ptu-flir"]);
    // A simulated arm, a real projector and a real pan/tilt unit.
    let devices = format!(
        "{}{}{}",
        real_cell::arm(r#"{ kind = "sim" }"#),
        canopen_projector(&port),
        FLIR_PTU.replace("@PORT@", &flir.after("pty: "))
    );
    let (cell, config) = cell_config("kill401", &devices);
    let stderr = config.with_file_name("stderr.txt");
    let (daemon, mut out) = start_daemon(&config, &cell, &stderr, &[]);
    let node = Ipc::new(false).unwrap();
    let svc = |d: &str, s: &str| ipc::service_name(&cell, d, s).unwrap();
    let safety = node
        .subscriber::<SafetyStateMsg>(&svc("daemon", "safety"))
        .unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let id = (u64::from(std::process::id()) << 24) ^ 0x00f7_1002;
    let (armed, _) = arm(&safety, &cell, id, &stop);
    // The simulated arm's tool pose, from its measured joints.
    check_tool_pose(&node, &cell);
    let mut projector = IpcProjector::open(
        &node,
        &cell,
        "projector",
        id,
        pattern(),
        Duration::from_secs(2),
    )
    .unwrap();
    projector.set_enabled(true).unwrap();
    assert!(projector.is_enabled().unwrap());
    // The PTU through the daemon: a move over its serial line (longer
    // than the loop's reply wait) is acknowledged and settles.
    let mut unit = IpcPanTilt::open(
        &node,
        &cell,
        "flir-pt",
        id,
        flir_limits(),
        Duration::from_secs(2),
    )
    .unwrap();
    let start = wait_for("the unit's state", || unit.state().ok());
    let target = PanTiltPair::new(start.position.pan + 0.05, start.position.tilt - 0.02);
    unit.move_to(target).unwrap();
    wait_for("the unit settled on the target", || {
        unit.state().ok().filter(|s| {
            s.settled
                && (s.position.pan - target.pan).abs() < 2e-3
                && (s.position.tilt - target.tilt).abs() < 2e-3
        })
    });

    // The I/O node's process dies: the cell is safe within the node's
    // heartbeat timeout (in cycles), for a reason naming the projector.
    let killed_at = safety.latest().unwrap().map_or(armed.cycle, |m| m.cycle);
    drop(emu);
    let t = wait_for("the safe state", || {
        safety
            .latest()
            .unwrap()
            .filter(|m| m.state == SAFETY_SAFE && m.since_cycle > armed.since_cycle)
    });
    let late = t.since_cycle.saturating_sub(killed_at);
    let bound = (IO_HEARTBEAT / PERIOD) as u64 + 50;
    eprintln!("safe {late} cycles after the kill: {}", t.text());
    assert!(
        late <= bound,
        "safe {late} cycles after the kill (bound {bound})"
    );
    assert!(
        matches!(
            SafeReason::from_code(t.reason),
            Some(SafeReason::DriverDead | SafeReason::DriverLate | SafeReason::StaleData)
        ),
        "{}",
        t.text()
    );
    assert!(t.text().contains("`projector`"), "{}", t.text());
    let s = status(&cell);
    assert!(
        s.contains("safety: SAFE") && s.contains("`projector`"),
        "{s}"
    );
    stop.store(true, Ordering::Relaxed);
    let errors = stop_daemon(daemon, &mut out, &stderr);
    eprintln!("{errors}");
}
