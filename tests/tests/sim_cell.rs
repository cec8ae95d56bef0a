//! The reference cell `config/sim-cell.toml`: it builds, every device
//! passes the HAL conformance suite, the self-test passes on it and names
//! the failing device under an injected fault, and it is bit-reproducible
//! per seed.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use core::time::Duration;

use hotcell::cell::{SimCellHandle, build_sim};
use hotcell::config;
use hotcell_hal::conformance::{camera, cobot, force, pantilt, projector, servo};
use hotcell_hal::force::ForceSensor;
use hotcell_hal::servo::{Arm, ArmPosition};
use hotcell_hal::{DeviceClass, ErrorKind};
use hotcell_sim::SimHarness;
use hotcell_tests::config_path;

fn reference(seed_override: Option<u64>) -> SimCellHandle {
    let mut text = std::fs::read_to_string(config_path("sim-cell.toml")).unwrap();
    if let Some(seed) = seed_override {
        text = text
            .lines()
            .map(|l| {
                if l.trim_start().starts_with("seed") {
                    format!("seed = {seed}")
                } else {
                    l.to_owned()
                }
            })
            .collect::<Vec<_>>()
            .join("\n");
    }
    let cfg = config::parse(&text, "sim-cell.toml").unwrap();
    build_sim(&cfg).unwrap()
}

fn with_fault(fault: &str) -> SimCellHandle {
    let text = std::fs::read_to_string(config_path("sim-cell.toml")).unwrap();
    let cfg = config::parse(&format!("{text}\n{fault}\n"), "sim-cell+fault.toml").unwrap();
    build_sim(&cfg).unwrap()
}

const CYCLE: Duration = Duration::from_millis(2);

#[test]
fn every_device_of_the_reference_cell_conforms() {
    let handle = reference(None);
    let inv = handle.inventory().clone();
    let check = |r: hotcell_hal::conformance::Outcome| {
        if let Err(f) = r {
            panic!("{f}");
        }
    };
    // A fresh cell per device keeps the checks independent (disconnect is
    // last and final).
    for (class, entry) in inv.iter() {
        let handle = reference(None);
        let sim = handle.sim();
        let name = entry.name.as_str();
        let mut h = SimHarness::new(sim, name);
        match class {
            DeviceClass::PanTilt => {
                let mut d = sim.pan_tilt(name).unwrap();
                let tol = pantilt::Tolerance {
                    position: 1e-3,
                    cycle: CYCLE,
                };
                check(pantilt::profile(&mut d, &mut h, &tol));
                check(pantilt::home(&mut d, &mut h, &tol));
                check(pantilt::all(&mut d, &mut h, &tol));
            }
            DeviceClass::Projector => {
                let mut d = sim.projector(name).unwrap();
                check(projector::switching(&mut d, &mut h, CYCLE));
                check(projector::reports_disconnect(&mut d, &mut h, CYCLE));
            }
            DeviceClass::Camera => {
                let mut d = sim.camera(name).unwrap();
                let period = Duration::from_secs_f64(1.0 / 30.0);
                check(camera::capture(&mut d, &mut h, period));
                check(camera::formats(&mut d, &mut h, period));
                check(camera::exposure(&mut d));
                check(camera::calibration(&mut d));
                check(camera::reports_disconnect(&mut d, &mut h, period));
            }
            DeviceClass::Servo => {
                let mut d = sim.servo(name).unwrap();
                let tol = servo::Tolerance {
                    position: 1e-4,
                    velocity: 1e-3,
                    effort: 1e-9,
                    cycle: CYCLE,
                };
                check(servo::position(&mut d, &mut h, &tol));
                check(servo::velocity(&mut d, &mut h, &tol));
                check(servo::torque(&mut d, &mut h, &tol));
                check(servo::quick_stop(&mut d, &mut h, &tol));
                check(servo::reports_disconnect(&mut d, &mut h, &tol));
            }
            DeviceClass::Arm => {
                let mut d = sim.arm(name).unwrap();
                let tol = servo::Tolerance {
                    position: 1e-4,
                    velocity: 1e-3,
                    effort: 1e-9,
                    cycle: CYCLE,
                };
                check(servo::arm_position(&mut d, &mut h, &tol));
                check(servo::arm_velocity(&mut d, &mut h, &tol));
                check(servo::arm_torque(&mut d, &mut h, &tol));
                check(servo::arm_reports_disconnect(&mut d, &mut h, &tol));
            }
            DeviceClass::ForceSensor => {
                let mut d = handle.monitored_force_sensor(name).unwrap();
                let tol = force::Tolerance {
                    force: 0.1,
                    torque: 0.01,
                    cycle: Duration::from_millis(1),
                };
                check(force::stream(&mut d, &mut h, &tol));
                check(force::tare(&mut d, &mut h, &tol));
                check(force::reports_disconnect(&mut d, &mut h, &tol));
            }
            DeviceClass::SteeredWheel => {
                let mut d = sim.wheel(name).unwrap();
                let tol = cobot::Tolerance {
                    angle: 1e-6,
                    velocity: 0.05,
                    cycle: CYCLE,
                };
                check(cobot::steering(&mut d, &mut h, &tol));
                check(cobot::rate_limit(&mut d, &mut h, &tol));
                check(cobot::wheel_reports_disconnect(&mut d, &mut h, &tol));
            }
            DeviceClass::PowerCylinder => {
                let mut d = sim.cylinder(name).unwrap();
                let tol = cobot::Tolerance {
                    angle: 1e-6,
                    velocity: 0.05,
                    cycle: CYCLE,
                };
                check(cobot::cylinder(&mut d, &mut h, &tol));
                check(cobot::cylinder_reports_disconnect(&mut d, &mut h, &tol));
            }
            DeviceClass::OperatorInput => {
                use hotcell_hal::conformance::Harness as _;
                use hotcell_hal::operator::OperatorInput as _;
                let mut d = sim.operator_input(name).unwrap();
                h.advance(CYCLE);
                let c = d.read().unwrap().command.to_vector6();
                assert!(c.iter().all(|x| x.is_finite() && x.abs() <= 1.0), "{c}");
                h.disconnect();
                h.advance(CYCLE);
                let e = d.read().unwrap_err();
                assert_eq!(
                    hotcell_hal::Error::kind(&e),
                    hotcell_hal::ErrorKind::Disconnected
                );
            }
            other => panic!("no conformance checks for {other}"),
        }
    }
    assert_eq!(inv.len(), 26);
}

#[test]
fn selftest_passes_on_the_reference_cell() {
    let handle = reference(None);
    let reports = hotcell::selftest::run_sim(&handle);
    let table = hotcell::selftest::render(&reports);
    assert_eq!(reports.len(), 26, "{table}");
    assert!(reports.iter().all(|r| r.passed()), "{table}");
    // It left the cobot locked and the arm disabled.
    let truth = handle.sim().cobot_truth().unwrap();
    assert!(truth.steering.iter().all(|p| *p == 0.0));
}

#[test]
fn selftest_names_the_device_an_injected_fault_breaks() {
    let cases = [
        (
            "[[fault]]\ndevice = \"sl-wrist-pt\"\nkind = \"disconnect\"\nat = 0.0",
            "sl-wrist-pt",
            ErrorKind::Disconnected,
        ),
        (
            "[[fault]]\ndevice = \"arm-j3\"\nkind = \"device-fault\"\ncode = 0x2310\nat = 0.0",
            "arm-j3",
            ErrorKind::DeviceFault(hotcell_hal::FaultCode(0x2310)),
        ),
        (
            "[[fault]]\ndevice = \"cobot-handle-ft\"\nkind = \"stuck\"\nat = 0.0",
            "cobot-handle-ft",
            ErrorKind::Stale,
        ),
        (
            "[[fault]]\ndevice = \"cobot-w4\"\nkind = \"stuck\"\nat = 0.0",
            "cobot-w4",
            ErrorKind::DeviceFault(hotcell_sim::FOLLOWING_ERROR),
        ),
    ];
    for (fault, device, kind) in cases {
        let handle = with_fault(fault);
        let reports = hotcell::selftest::run_sim(&handle);
        let table = hotcell::selftest::render(&reports);
        let failed: Vec<_> = reports.iter().filter(|r| !r.passed()).collect();
        assert!(
            failed.iter().any(|r| r.device == device),
            "{device} should fail:\n{table}"
        );
        let (_, why) = failed
            .iter()
            .find(|r| r.device == device)
            .unwrap()
            .failure()
            .unwrap();
        assert_eq!(why.kind, Some(kind), "{table}");
        assert!(
            table.contains(&format!("FAILED: {device}")) || table.contains(device),
            "{table}"
        );
    }
}

/// Records what the HAL shows of a scripted run.
fn record(handle: &SimCellHandle) -> Vec<u64> {
    let sim = handle.sim();
    let mut arm = sim.arm("arm").unwrap();
    arm.enable().unwrap();
    let lims = arm.joint_limits();
    let target: Vec<f64> = lims
        .iter()
        .map(|l| l.position.mid() + 0.1 * l.position.width())
        .collect();
    arm.command_positions(&target).unwrap();
    let mut fts: Vec<_> = ["arm-wrist-ft", "cobot-handle-ft"]
        .iter()
        .map(|n| sim.force_sensor(n).unwrap())
        .collect();
    let mut out = Vec::new();
    for _ in 0..300 {
        sim.step(Duration::from_millis(1));
        for f in &mut fts {
            let s = f.read().unwrap();
            out.push(s.sequence);
            out.extend(
                s.wrench
                    .force
                    .iter()
                    .chain(s.wrench.torque.iter())
                    .map(|v| v.to_bits()),
            );
        }
    }
    let reports = hotcell::selftest::run_sim(handle);
    out.extend(
        reports
            .iter()
            .flat_map(|r| r.summary().into_bytes())
            .map(u64::from),
    );
    out
}

#[test]
fn same_seed_same_samples_other_seed_other_noise() {
    let a = record(&reference(None));
    let b = record(&reference(None));
    assert!(a == b, "two runs of one seed differ");
    let c = record(&reference(Some(987_654)));
    assert_ne!(a, c, "a different seed gives the same noise");
}

/// A cell may have two arms, as the paper's dual-arm work platform did.
#[test]
fn a_dual_arm_cell_builds_and_both_arms_move() {
    let text = std::fs::read_to_string(config_path("sim-cell.toml")).unwrap();
    let start = text.find("[[arm]]").unwrap();
    let end = start + text[start..].find("\n# ---").unwrap();
    let second = text[start..end]
        .replace("name = \"arm\"", "name = \"arm2\"")
        .replace("\"arm-j", "\"arm2-j")
        .replace(
            "world_from_base = { xyz = [0.0, 0.0, 0.0]",
            "world_from_base = { xyz = [0.0, 1.2, 0.0]",
        );
    assert!(second.contains("arm2-j6"));
    let cfg = config::parse(&format!("{text}\n{second}\n"), "dual-arm.toml").unwrap();
    let handle = build_sim(&cfg).unwrap();
    assert_eq!(handle.inventory().len(), 33);
    let sim = handle.sim();
    for name in ["arm", "arm2"] {
        let mut arm = sim.arm(name).unwrap();
        arm.enable().unwrap();
        let lims = arm.joint_limits();
        let before = sim.arm_tool_pose(name).unwrap();
        let target: Vec<f64> = lims
            .iter()
            .map(|l| l.position.mid() + 0.05 * l.position.width())
            .collect();
        arm.command_positions(&target).unwrap();
        sim.step(Duration::from_secs(3));
        let after = sim.arm_tool_pose(name).unwrap();
        assert!(
            (after.translation.vector - before.translation.vector).norm() > 0.01,
            "{name} did not move"
        );
    }
    let a = sim.arm_tool_pose("arm").unwrap();
    let b = sim.arm_tool_pose("arm2").unwrap();
    approx::assert_relative_eq!(
        b.translation.vector.y - a.translation.vector.y,
        1.2,
        epsilon = 1e-9
    );
}

/// A wheel lost while steered must keep the self-test from turning the
/// power cylinder (which would move the platform).
#[test]
fn selftest_never_turns_the_cylinder_with_a_wheel_unlocked() {
    // The wheels are tested from about 1.5 s of simulated time on; cobot-w0
    // is lost while it is steered away from φ = 0.
    for at in [1.45, 1.5, 1.55, 1.58, 1.6] {
        let handle = with_fault(&format!(
            "[[fault]]\ndevice = \"cobot-w0\"\nkind = \"disconnect\"\nat = {at}"
        ));
        let legs_before = handle.sim().cobot_truth().unwrap().legs;
        let reports = hotcell::selftest::run_sim(&handle);
        let table = hotcell::selftest::render(&reports);
        let w0 = reports.iter().find(|r| r.device == "cobot-w0").unwrap();
        let cyl = reports
            .iter()
            .find(|r| r.device == "cobot-cylinder")
            .unwrap();
        if !w0.passed() {
            assert!(!cyl.passed(), "{table}");
            assert_eq!(cyl.failure().unwrap().0, "not run", "{table}");
        }
        let legs_after = handle.sim().cobot_truth().unwrap().legs;
        assert_eq!(legs_before, legs_after, "the platform moved:\n{table}");
    }
}
