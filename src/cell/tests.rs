//! Tests of cell assembly.

use core::time::Duration;

use hotcell_hal::force::ForceSensor;
use hotcell_hal::pantilt::{PanTilt, PanTiltPair};
use hotcell_hal::{DeviceClass, Health};
use nalgebra::{Point3, Vector3};

use super::*;
use crate::config::{self, ConfigErrorKind};

const SIM_CELL: &str = include_str!("../../config/sim-cell.toml");
const REAL_CELL: &str = include_str!("../../config/example-real-cell.toml");

fn sim_cell() -> SimCellHandle {
    let c = config::parse(SIM_CELL, "config/sim-cell.toml").unwrap();
    build_sim(&c).unwrap()
}

#[test]
fn the_reference_cell_builds_with_every_device() {
    for (text, file) in [(SIM_CELL, "config/sim-cell.toml")] {
        let c = config::parse(text, file).unwrap();
        let cell = build_sim(&c).unwrap_or_else(|e| panic!("{e}"));
        let inv = cell.inventory();
        assert_eq!(inv.len(), 26);
        assert_eq!(cell.sim().devices().len(), 26);
        let names = |v: &[DeviceEntry]| v.iter().map(|e| e.name.clone()).collect::<Vec<_>>();
        assert_eq!(names(&inv.arms), ["arm"]);
        assert_eq!(
            names(&inv.servos),
            ["arm-j1", "arm-j2", "arm-j3", "arm-j4", "arm-j5", "arm-j6"]
        );
        assert_eq!(
            names(&inv.pan_tilts),
            ["sl-base-pt", "sl-wrist-pt", "sl-tool-pt"]
        );
        assert_eq!(
            names(&inv.projectors),
            [
                "sl-base-projector",
                "sl-wrist-projector",
                "sl-tool-projector"
            ]
        );
        assert_eq!(
            names(&inv.cameras),
            ["sl-base-camera", "sl-wrist-camera", "sl-tool-camera"]
        );
        assert_eq!(
            names(&inv.force_sensors),
            ["arm-wrist-ft", "cobot-handle-ft"]
        );
        assert_eq!(
            names(&inv.wheels),
            [
                "cobot-w0", "cobot-w1", "cobot-w2", "cobot-w3", "cobot-w4", "cobot-w5"
            ]
        );
        assert_eq!(names(&inv.cylinders), ["cobot-cylinder"]);
        assert_eq!(names(&inv.operator_inputs), ["master"]);
        for (class, entry) in inv.iter() {
            assert_eq!(entry.backend, BackendKind::Sim);
            assert_eq!(
                cell.health(class, &entry.name),
                Ok(Health::Ok),
                "{}",
                entry.name
            );
            assert_eq!(inv.find(&entry.name).map(|(c, _)| c), Some(class));
        }
        // The simulator lists the same devices with the same classes.
        for (name, class) in cell.sim().devices() {
            assert_eq!(inv.find(name).map(|(c, _)| c), Some(*class), "{name}");
        }
    }
}

#[test]
fn the_base_camera_looks_at_the_pipe_and_the_saw_starts_clear() {
    let cell = sim_cell();
    let cam = cell.sim().optical_pose("sl-base-camera").unwrap();
    let axis = nalgebra::Unit::new_normalize(cam.rotation * Vector3::z());
    let hit = cell.sim().with_scene(|s| {
        s.raycast(&Point3::from(cam.translation.vector), &axis, 10.0)
            .map(|h| s.primitives()[h.primitive].name.clone())
    });
    assert_eq!(hit.as_deref(), Some("pipe"));
    // The baseline between the base camera and projector.
    let proj = cell.sim().optical_pose("sl-base-projector").unwrap();
    let baseline = (cam.translation.vector - proj.translation.vector).norm();
    assert!((baseline - 0.12).abs() < 1e-9, "{baseline}");
    // The saw blade (radius 0.1 m about the tool origin) touches nothing.
    let tool = cell.sim().arm_tool_pose("arm").unwrap();
    let clearance = cell
        .sim()
        .with_scene(|s| s.signed_distance(&Point3::from(tool.translation.vector)));
    let (d, _) = clearance.unwrap();
    assert!(d > 0.12, "saw clearance {d}");
    // The pipe is in reach, about 0.6 m in front of the arm.
    let pipe = cell.sim().with_scene(|s| {
        s.primitive("pipe")
            .map(|p| p.world_from_shape.translation.vector)
    });
    let pipe = pipe.unwrap();
    assert!((pipe.x - 0.65).abs() < 1e-12 && pipe.norm() < 0.85);
}

#[test]
fn devices_move_and_sensors_read_in_the_built_cell() {
    let cell = sim_cell();
    let mut pt = cell.sim().pan_tilt("sl-wrist-pt").unwrap();
    pt.move_to(PanTiltPair::new(0.3, -0.2)).unwrap();
    cell.sim().step(Duration::from_secs(2));
    let s = pt.state().unwrap();
    assert!(s.settled && (s.position.pan - 0.3).abs() < 1e-3, "{s:?}");
    let mut ft = cell.monitored_force_sensor("arm-wrist-ft").unwrap();
    for _ in 0..5 {
        cell.sim().step(Duration::from_millis(1));
        let sample = ft.read().unwrap();
        assert!(sample.wrench.is_finite());
    }
    assert!(cell.monitored_force_sensor("sl-base-camera").is_err());
}

const SMALL: &str = r#"[cell]
name = "small"

[[pan_tilt]]
name = "pt"
mount = { world = { xyz = [0.0, 0.0, 1.0], rpy = [0.0, 0.0, 0.0] } }
limits = { pan = [-2.0, 2.0], tilt = [-0.5, 0.5], max_speed = [1.0, 1.0], max_acceleration = [4.0, 4.0] }
backend = { kind = "sim" }

[[fault]]
device = "pt"
kind = "disconnect"
at = 0.5
duration = 1.0
"#;

#[test]
fn faults_from_the_config_are_injected() {
    let c = config::parse(SMALL, "small.toml").unwrap();
    let cell = build_sim(&c).unwrap();
    assert_eq!(cell.health(DeviceClass::PanTilt, "pt"), Ok(Health::Ok));
    cell.sim().step(Duration::from_millis(600));
    assert_eq!(
        cell.health(DeviceClass::PanTilt, "pt"),
        Ok(Health::Disconnected)
    );
    cell.sim().step(Duration::from_secs(1));
    assert_eq!(cell.health(DeviceClass::PanTilt, "pt"), Ok(Health::Ok));
    assert!(cell.health(DeviceClass::Camera, "pt").is_err());
}

#[test]
fn simulator_errors_point_at_the_device_they_name() {
    let c = config::parse(SMALL, "small.toml").unwrap();
    let e = sim_error(
        &c,
        &SimError::Build("`pt`: something the config did not check".into()),
    );
    assert_eq!(e.kind(), ConfigErrorKind::Build);
    assert_eq!(
        e.to_string(),
        "small.toml:5:8: the simulator refused the cell: simulated cell: `pt`: something the config did not check"
    );
    // Nothing named: at [cell].
    let e = sim_error(&c, &SimError::Build("no".into()));
    let at = e.location().unwrap();
    assert_eq!((at.line, at.column), (1, 1));
}

#[test]
fn a_cell_with_real_backends_is_refused_clearly() {
    let c = config::parse(REAL_CELL, "config/example-real-cell.toml").unwrap();
    assert!(c.has_real_backends());
    let inv = Inventory::from_config(&c);
    assert_eq!(inv.len(), 26);
    assert_eq!(inv.operator_inputs[0].backend, BackendKind::Evdev);
    assert_eq!(inv.pan_tilts[0].backend, BackendKind::PtuFlir);
    assert_eq!(inv.force_sensors[1].backend, BackendKind::Netft);
    let e = build_sim(&c).unwrap_err();
    assert_eq!(e.kind(), ConfigErrorKind::Build);
    let t = e.to_string();
    assert!(t.starts_with("config/example-real-cell.toml:"), "{t}");
    assert!(
        t.contains("`arm` has the real backend `canopen`") && t.contains("hotcell run"),
        "{t}"
    );
    assert_eq!(health_note(BackendKind::Netft), REAL_BACKEND_NOTE);
    assert!(health_note(BackendKind::Sim).starts_with("not opened"));
}

#[test]
fn the_sim_operator_input_is_built_from_the_config_and_takes_its_faults() {
    use hotcell_hal::ErrorKind;
    use hotcell_hal::operator::OperatorInput;
    use hotcell_sim::OperatorIntent;
    let text = format!(
        "{SIM_CELL}\n[[fault]]\ndevice = \"master\"\nkind = \"nan\"\nat = 0.05\nduration = 0.05\n\n\
         [[fault]]\ndevice = \"master\"\nkind = \"disconnect\"\nat = 0.2\n"
    );
    let c = config::parse(&text, "sim-cell+fault.toml").unwrap();
    let cell = build_sim(&c).unwrap();
    let sim = cell.sim();
    assert_eq!(
        cell.inventory().find("master").map(|(c, _)| c),
        Some(DeviceClass::OperatorInput)
    );
    let mut m = sim.operator_input("master").unwrap();
    // The config's parameters: 125 Hz, 0.1 m/s full scale.
    sim.set_operator_intent(OperatorIntent::Master(nalgebra::Vector6::new(
        0.05, 0.0, 0.0, 0.0, 0.0, 0.0,
    )));
    let mut seen = Vec::new();
    for _ in 0..250 {
        sim.step(Duration::from_millis(1));
        let t = sim.now().as_secs_f64();
        match m.read() {
            Ok(s) => {
                assert!(t < 0.05 || (0.1..0.2).contains(&t), "{t}");
                assert_eq!(s.stamp.as_nanos() % 8_000_000, 0);
                let vx = s.command.to_vector6()[0];
                assert!((vx - 0.5).abs() < 0.2, "{vx}");
            }
            Err(e) => seen.push((t >= 0.2, hotcell_hal::Error::kind(&e))),
        }
    }
    assert!(seen.contains(&(false, ErrorKind::InvalidData)), "{seen:?}");
    assert!(seen.contains(&(true, ErrorKind::Disconnected)), "{seen:?}");
    assert_eq!(
        cell.health(DeviceClass::OperatorInput, "master"),
        Ok(Health::Disconnected)
    );
}
