//! `hotcell selftest` on a cell with real backends (issue 8's real
//! assembly, `hotcell::cell::real`): the program opens every device with
//! its driver and runs the self-test over the real wires, against
//! emulated devices started by the test:
//!
//! - a FLIR PTU and a Pelco-D unit on pseudo-terminals and an ATI Net F/T
//!   on a loopback UDP port (`hotcell emulate …` subprocesses);
//! - the arm's two CiA 402 drives, the cobot's six steering drives and its
//!   cylinder drive, and the projector's CiA 401 I/O node, all on one CAN
//!   bus: emulated nodes on an in-process virtual bus whose plants are a
//!   simulated cell stepped in real time, reached through the emulated
//!   slcan adapter on a pseudo-terminal;
//! - a file camera replaying a directory of PNGs.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use core::time::Duration;
use std::path::PathBuf;
use std::process::{Command, Output};

use hotcell_can::canopen::NodeId;
use hotcell_hal::Timestamp;
use hotcell_hal::camera::{Frame, FrameFormat, FrameMeta, PixelFormat};
use hotcell_sim::emulate::cia401::{Cia401Emulator, Cia401EmulatorConfig};
use hotcell_sim::emulate::cia402::{Cia402Emulator, Cia402EmulatorConfig};
use hotcell_sim::emulate::motor::{CylinderMotor, WheelMotor};

#[path = "support/emulator.rs"]
mod emulator;
#[path = "support/output.rs"]
mod output;
#[path = "support/real_cell.rs"]
mod real_cell;

use emulator::Emulator;
use output::text;
use real_cell::CanRig;

const HEADER: &str = r#"
[cell]
name = "bench-real"
seed = 3
"#;

/// The CAN-backed devices besides the arm; `@PROJECTOR@` and `@COBOT@`
/// are their backends.
const CAN_DEVICES: &str = r#"
[[projector]]
name = "projector"
mount = { world = { xyz = [0.0, 0.0, 1.0], rpy = [0.0, 0.0, 0.0] } }
pattern = { rows = 5, cols = 5, pitch_px = 40.0, intrinsics = { width = 800, height = 600, fx = 900.0, fy = 900.0, cx = 399.5, cy = 299.5 } }
backend = @PROJECTOR@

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

/// The serial, UDP and file devices; `@FLIR@`, `@PELCO@`, `@NETFT@`,
/// `@FRAMES@` are their ports, address and directory.
const OTHER_DEVICES: &str = r#"
[[pan_tilt]]
name = "flir-pt"
mount = { world = { xyz = [0.0, 0.5, 0.9], rpy = [0.0, 0.0, 0.0] } }
limits = { pan = [-2.775, 2.775], tilt = [-0.82, 0.54], max_speed = [1.0, 1.0], max_acceleration = [4.0, 4.0] }
backend = { kind = "ptu-flir", port = "@FLIR@", baud = 9600, reply_timeout = 0.5 }

[[pan_tilt]]
name = "pelco-pt"
mount = { world = { xyz = [0.0, -0.5, 0.9], rpy = [0.0, 0.0, 0.0] } }
limits = { pan = [-2.9, 2.9], tilt = [-0.5, 1.5], max_speed = [1.0, 1.0], max_acceleration = [4.0, 4.0] }
backend = { kind = "pelco-d", port = "@PELCO@", baud = 9600, address = 1, reply_timeout = 0.5 }

[[camera]]
name = "replay-camera"
mount = { world = { xyz = [0.0, 0.0, 1.0], rpy = [0.0, 0.0, 0.0] } }
intrinsics = { width = 64, height = 48, fx = 60.0, fy = 60.0, cx = 31.5, cy = 23.5 }
backend = { kind = "file", path = "@FRAMES@", fps = 30.0 }

[[force_sensor]]
name = "wrist-ft"
measures = "unloaded"
monitor = { max_age = 0.05, max_repeats = 50 }
backend = { kind = "netft", address = "@NETFT@", counts_per_force = 1000000, counts_per_torque = 1000000, rate = 1000, timeout = 0.2 }
"#;

const SIM_ARM: &str = r#"{ kind = "sim" }"#;
const SIM_PROJECTOR: &str = r#"{ kind = "sim" }"#;
const SIM_COBOT: &str = r#"{ kind = "sim", cylinder_radius = 0.02 }"#;

/// Node ids (the arm's: [`real_cell::ARM_NODES`]): steering drives,
/// cylinder drive, I/O node.
const WHEEL_NODES: [u8; 6] = [11, 12, 13, 14, 15, 16];
const CYLINDER_NODE: u8 = 17;
const IO_NODE: u8 = 20;
/// Encoder counts per rad (per rad/s): steering, cylinder.
const STEERING_COUNTS: f64 = 1e6;
const CYLINDER_COUNTS: f64 = 1e5;

fn arm_backend(port: &str, nodes: &str) -> String {
    real_cell::canopen_arm_backend(port, nodes)
}

fn projector_backend(port: &str) -> String {
    format!(
        r#"{{ kind = "canopen", port = "{port}", bitrate = 1000000, node_id = {IO_NODE}, heartbeat = 0.5 }}"#
    )
}

fn cobot_backend(port: &str) -> String {
    format!(
        r#"{{ kind = "canopen", port = "{port}", bitrate = 1000000, wheel_node_ids = {WHEEL_NODES:?}, cylinder_node_id = {CYLINDER_NODE}, sync_period = 0.005, heartbeat = 0.5, steering_counts_per_rad = {STEERING_COUNTS:?}, cylinder_counts_per_rad = {CYLINDER_COUNTS:?}, cylinder_radius = 0.02 }}"#
    )
}

/// `backend` (an inline table) with `eds = "{eds}"`.
fn with_eds(backend: &str, eds: &str) -> String {
    let head = backend.strip_suffix(" }").unwrap();
    format!("{head}, eds = \"{eds}\" }}")
}

/// The shipped EDS `file` (`can/eds/`), by absolute path.
fn shipped_eds(file: &str) -> String {
    format!("{}/can/eds/{file}", env!("CARGO_MANIFEST_DIR"))
}

fn can_devices(arm: &str, projector: &str, cobot: &str) -> String {
    real_cell::arm(arm)
        + &CAN_DEVICES
            .replace("@PROJECTOR@", projector)
            .replace("@COBOT@", cobot)
}

/// Every CAN node of the cell on the emulated bus ([`CanRig`]), their plants
/// a simulated cell.
fn can_rig() -> CanRig {
    let text = format!("{HEADER}{}", can_devices(SIM_ARM, SIM_PROJECTOR, SIM_COBOT));
    let (sim, bus) = real_cell::sim_bus(&text);
    let node = |n: u8| NodeId::try_new(n).unwrap();
    let mut arm = real_cell::arm_drives(&bus, &sim);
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
    let mut io = Cia401Emulator::new(
        &bus,
        sim.projector("projector").unwrap(),
        Cia401EmulatorConfig {
            node: node(IO_NODE),
            ..Cia401EmulatorConfig::default()
        },
    )
    .unwrap();
    // The plants in real time; the nodes send their heartbeats.
    CanRig::start(&bus, sim, move || {
        for e in &mut arm {
            e.advance(Duration::ZERO);
        }
        for e in &mut wheels {
            e.advance(Duration::ZERO);
        }
        cylinder.advance(Duration::ZERO);
        io.advance(Duration::ZERO);
    })
}

fn temp_dir(what: &str) -> PathBuf {
    real_cell::temp_dir("selftest-real", what)
}

/// Three 64 × 48 grey PNGs (a gradient moving right) in `dir`.
fn write_frames(dir: &std::path::Path) {
    for k in 0..3u32 {
        let data: Vec<u8> = (0..48u32)
            .flat_map(|y| (0..64u32).map(move |x| ((x + 2 * y + 10 * k) % 200) as u8))
            .collect();
        let frame = Frame {
            meta: FrameMeta {
                stamp: Timestamp::ZERO,
                sequence: u64::from(k),
                format: FrameFormat::packed(PixelFormat::Grey8, 64, 48),
                exposure: Duration::from_millis(5),
            },
            data: &data,
        };
        hotcell_drivers::v4l2::write_image("frames", &frame, &dir.join(format!("frame-{k}.png")))
            .unwrap();
    }
}

/// `hotcell selftest` of `text_of_config` (written to `cell.toml` in
/// `dir`), exiting with `code`: its output (printed too).
fn selftest(dir: &std::path::Path, text_of_config: &str, code: i32) -> String {
    let path = dir.join("cell.toml");
    std::fs::write(&path, text_of_config).unwrap();
    let o: Output = Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args(["selftest", path.to_str().unwrap()])
        .output()
        .unwrap();
    let t = text(&o);
    eprintln!("{t}");
    assert_eq!(o.status.code(), Some(code), "{t}");
    t
}

/// The table row of `device`.
fn row<'a>(t: &'a str, device: &str) -> &'a str {
    t.lines()
        .find(|l| l.split_whitespace().next() == Some(device))
        .unwrap_or_else(|| panic!("no row for {device}: {t}"))
}

#[test]
fn selftest_opens_and_passes_every_real_device() {
    let rig = can_rig();
    let flir = Emulator::spawn(&["emulate", "ptu-flir"]);
    let pelco = Emulator::spawn(&["emulate", "pelco-d"]);
    let netft = Emulator::spawn(&["emulate", "netft", "--bind", "127.0.0.1:0"]);
    let dir = temp_dir("all");
    let frames = dir.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    write_frames(&frames);
    let text_of_config = format!(
        "{HEADER}{}{}",
        // Every node checked against its shipped EDS at open.
        can_devices(
            &with_eds(
                &arm_backend(&rig.path, "[1, 2]"),
                &shipped_eds("hotcell-cia402-drive.eds")
            ),
            &with_eds(
                &projector_backend(&rig.path),
                &shipped_eds("hotcell-cia401-io.eds")
            ),
            &with_eds(
                &cobot_backend(&rig.path),
                &shipped_eds("hotcell-cia402-drive.eds")
            )
        ),
        OTHER_DEVICES
            .replace("@FLIR@", &flir.after("pty: "))
            .replace("@PELCO@", &pelco.after("pty: "))
            .replace("@NETFT@", &netft.after("netft: "))
            .replace("@FRAMES@", frames.to_str().unwrap())
    );
    let t = selftest(&dir, &text_of_config, 0);
    // Arm + 2 joints, 2 pan/tilts, projector, camera, force sensor, 6
    // wheels, the cylinder: every one real, on one CAN bus.
    assert!(t.contains("selftest: all 15 devices passed"), "{t}");
    assert!(t.contains("(15 real, 1 CAN buses"), "{t}");
    for (device, detail) in [
        ("flir-pt", "move in"),
        ("pelco-pt", "move in"),
        ("replay-camera", "GREY"),
        ("wrist-ft", "20 samples"),
        ("projector", "intensity 0.5 ok"),
        ("arm-j1", "disabled"),
        ("w3", "lock to 0.000 rad"),
        ("cyl", "rad/s reached"),
    ] {
        let r = row(&t, device);
        assert!(r.contains("pass") && r.contains(detail), "{r}");
    }
    assert!(row(&t, "arm").contains("2 joints"), "{t}");
    // Everything crossed the emulated adapter: the master's frames went
    // out on the virtual bus, the nodes' answers came back.
    let stats = rig.adapter.stats();
    assert!(stats.sent > 1000 && stats.forwarded > 1000, "{stats:?}");
}

#[test]
fn a_missing_port_and_a_node_that_never_boots_fail_by_name() {
    let rig = can_rig();
    let dir = temp_dir("missing");
    let missing_tty = dir.join("no-such-tty");
    let missing_slcan = dir.join("no-such-slcan");
    // Joint 2 on node 9, which nothing on the bus answers; the projector
    // on an slcan adapter that is not plugged in; the PTU's port absent.
    let text_of_config = format!(
        "{HEADER}{}",
        can_devices(
            &arm_backend(&rig.path, "[1, 9]"),
            &projector_backend(missing_slcan.to_str().unwrap()),
            SIM_COBOT
        ) + &OTHER_DEVICES
            .split("[[pan_tilt]]")
            .nth(1)
            .map(|s| format!("[[pan_tilt]]{s}"))
            .unwrap()
            .replace("@FLIR@", missing_tty.to_str().unwrap())
    );
    let t = selftest(&dir, &text_of_config, 1);
    assert!(!t.contains("panicked"), "{t}");
    let r = row(&t, "arm-j2");
    assert!(
        r.contains("FAIL") && r.contains("node 9 on slcan port") && r.contains("no answer"),
        "{r}"
    );
    assert!(
        row(&t, "arm").contains("joint `arm-j2` did not open"),
        "{t}"
    );
    assert!(row(&t, "arm-j1").contains("pass"), "{t}");
    let r = row(&t, "flir-pt");
    assert!(
        r.contains("FAIL")
            && r.contains(&format!(
                "serial port `{}` does not open",
                missing_tty.display()
            )),
        "{r}"
    );
    let r = row(&t, "projector");
    assert!(
        r.contains(&format!(
            "CAN bus slcan port `{}` does not open",
            missing_slcan.display()
        )),
        "{r}"
    );
    // The simulated cobot of the same config still passes.
    assert!(row(&t, "cyl").contains("pass"), "{t}");
    assert!(t.contains("FAILED: projector, flir-pt, arm-j2, arm"), "{t}");
}

#[test]
fn nodes_that_do_not_fit_their_eds_fail_by_name() {
    let rig = can_rig();
    let dir = temp_dir("eds");
    // The drives' EDS says another product; the I/O node's does not parse.
    // Both relative to the config file.
    std::fs::write(
        dir.join("other-product.eds"),
        hotcell_can::eds::CIA402_DRIVE_EDS
            .replace("ProductNumber=0x00000402", "ProductNumber=0x00000403"),
    )
    .unwrap();
    std::fs::write(
        dir.join("broken.eds"),
        hotcell_can::eds::CIA401_IO_EDS.replace("[DeviceInfo]", "[DeviceInfo"),
    )
    .unwrap();
    let text_of_config = format!(
        "{HEADER}{}",
        can_devices(
            &with_eds(&arm_backend(&rig.path, "[1, 2]"), "other-product.eds"),
            &with_eds(&projector_backend(&rig.path), "broken.eds"),
            SIM_COBOT
        )
    );
    let t = selftest(&dir, &text_of_config, 1);
    assert!(!t.contains("panicked"), "{t}");
    for joint in ["arm-j1", "arm-j2"] {
        let r = row(&t, joint);
        assert!(
            r.contains("FAIL")
                && r.contains("is vendor 0x00000DEA product 0x00000402")
                && r.contains("its EDS says vendor 0x00000DEA product 0x00000403"),
            "{r}"
        );
    }
    let r = row(&t, "projector");
    assert!(
        r.contains("FAIL") && r.contains("broken.eds` does not parse") && r.contains("EDS line"),
        "{r}"
    );
    assert!(row(&t, "cyl").contains("pass"), "{t}");
}
