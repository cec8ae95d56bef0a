//! `hotcell measure` on a cell with real backends (issue 5's `hotcell
//! measure CONFIG` on the configured cell): the real assembly opens the
//! structured-light sensor's drivers and the same measurement as on the
//! simulator runs on them, in wall time, against emulated devices started
//! by the test:
//!
//! - the pan/tilt unit: a FLIR PTU on a pseudo-terminal (`hotcell emulate
//!   ptu-flir`);
//! - the projector: a CiA 401 I/O node behind an emulated slcan adapter on
//!   a pseudo-terminal (`hotcell emulate cia401 --slcan`);
//! - the camera: a `file` camera replaying one image, rendered beforehand
//!   by the simulator at the pan/tilt pose the measurement commands.
//!
//! The measurement aims (`--aim`: at the configured pipe) rather than
//! scanning: a scan's views depend on what each image shows, which a
//! replayed image cannot follow; aimed, the one view is known beforehand,
//! so the replayed image is the one the real camera would give there.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::process::Command;

use nalgebra::{Point3, Vector3};

#[path = "support/emulator.rs"]
mod emulator;
#[path = "support/output.rs"]
mod output;

use emulator::Emulator;
use output::text;

/// The cell: a structured-light sensor on a pan/tilt unit (the reference
/// cell's `sl-base` head, set lower so the pipe is within the PTU-D46's
/// 31° up / 47° down), the reference pipe. `@PT@`, `@CAMERA@` and
/// `@PROJECTOR@` are the backends.
const CELL: &str = r#"
[cell]
name = "measure-real"
seed = 7
physics_step = 0.001

[[pan_tilt]]
name = "sl-pt"
mount = { world = { xyz = [-0.15, 0.5, 0.6], rpy = [0.0, 0.0, 0.0] } }
limits = { pan = [-2.775, 2.775], tilt = [-0.82, 0.54], max_speed = [1.0, 1.0], max_acceleration = [4.0, 4.0] }
backend = @PT@

[[camera]]
name = "sl-camera"
mount = { pan-tilt = "sl-pt", pose = { xyz = [0.0, 0.06, 0.0], rpy = [-1.5707963267948966, 0.0, -1.5707963267948966] } }
intrinsics = { width = 1280, height = 960, fx = 1100.0, fy = 1100.0, cx = 639.5, cy = 479.5, distortion = [-0.08, 0.05, 0.0002, -0.0001, 0.0] }
backend = @CAMERA@

[[projector]]
name = "sl-projector"
mount = { pan-tilt = "sl-pt", pose = { xyz = [0.0, -0.06, 0.0], rpy = [-1.5707963267948966, 0.0, -1.5707963267948966] } }
pattern = { rows = 15, cols = 15, pitch_px = 40.0, intrinsics = { width = 1024, height = 768, fx = 1400.0, fy = 1400.0, cx = 511.5, cy = 383.5 } }
backend = @PROJECTOR@

[[scene]]
name = "floor"
shape = "plane"
pose = { xyz = [0.0, 0.0, 0.0], rpy = [0.0, 0.0, 0.0] }
reflectance = 0.3

[[scene]]
name = "pipe"
shape = "cylinder"
radius = 0.15
half_length = 1.0
pose = { xyz = [0.65, 0.0, 0.35], rpy = [1.5707963267948966, 0.0, 0.0] }
reflectance = 0.6
"#;

/// The CiA 401 node's id.
const IO_NODE: u8 = 20;

fn cell(pt: &str, camera: &str, projector: &str) -> String {
    CELL.replace("@PT@", pt)
        .replace("@CAMERA@", camera)
        .replace("@PROJECTOR@", projector)
}

fn v3(v: &serde_json::Value) -> Vector3<f64> {
    let a: Vec<f64> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    Vector3::new(a[0], a[1], a[2])
}

fn f(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no number `{key}` in {v}"))
}

#[test]
fn measure_on_a_real_cell_agrees_with_the_simulated_measurement_within_its_sigma() {
    let dir = std::env::temp_dir().join(format!("hotcell-measure-real-{}", std::process::id()));
    let frames = dir.join("frames");
    std::fs::create_dir_all(&frames).unwrap();

    // The simulated cell of the same scene: its measurement, and the image
    // its camera gives at the pose the measurement aims at.
    let sim_text = cell(
        r#"{ kind = "sim" }"#,
        r#"{ kind = "sim", frame_rate = 30.0 }"#,
        r#"{ kind = "sim" }"#,
    );
    let sim_config = hotcell::config::parse(&sim_text, "sim.toml").unwrap();
    let handle = hotcell::cell::build_sim(&sim_config).unwrap();
    let sim = hotcell::measure::aim_and_measure_pipe(&sim_config, &handle, None).unwrap();
    hotcell_drivers::v4l2::write_image("frame", &sim.frame.as_frame(), &frames.join("frame-0.png"))
        .unwrap();

    // The real cell: a FLIR PTU, a CiA 401 projector over slcan, the
    // image replayed.
    let flir = Emulator::spawn(&["emulate", "ptu-flir"]);
    let io_node = IO_NODE.to_string();
    let cia401 = Emulator::spawn(&["emulate", "cia401", "--slcan", "--node", &io_node]);
    let real_text = cell(
        &format!(
            r#"{{ kind = "ptu-flir", port = "{}", baud = 9600, reply_timeout = 0.5 }}"#,
            flir.after("pty: ")
        ),
        &format!(
            r#"{{ kind = "file", path = "{}", fps = 30.0 }}"#,
            frames.display()
        ),
        &format!(
            r#"{{ kind = "canopen", port = "{}", bitrate = 1000000, node_id = {IO_NODE}, heartbeat = 0.5 }}"#,
            cia401.after("pty: ")
        ),
    );
    let path = dir.join("real.toml");
    std::fs::write(&path, &real_text).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args([
            "measure",
            path.to_str().unwrap(),
            "--aim",
            "--json",
            "--out",
            dir.join("out").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    let real: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    eprintln!("real: {real}");
    eprintln!(
        "sim: radius {} ± {}, axis point {:?} ± {}, dir {:?} ± {}, pan/tilt {:?}",
        sim.measurement.radius,
        sim.measurement.radius_sigma,
        sim.measurement.axis_point,
        sim.measurement.axis_point_covariance.trace().sqrt(),
        sim.measurement.axis_dir,
        sim.measurement.axis_dir_covariance.trace().sqrt(),
        sim.pan_tilt
    );

    // What was measured with what.
    assert_eq!(real["sensor"], "sl");
    assert_eq!(real["camera"], "sl-camera");
    assert_eq!(real["projector"], "sl-projector");
    assert_eq!(real["located_by"], "aim");
    assert_eq!(real["frame"], "world");
    // No ground truth on a real cell.
    assert!(real["chain_error_m"].is_null(), "{real}");
    assert!(real["chain_error_rad"].is_null(), "{real}");
    // The unit reached the aim the simulated one did, to within one count
    // of its encoder (185.1428″).
    let count = 185.1428 / 3600.0 * core::f64::consts::PI / 180.0;
    let pt = v3(&serde_json::json!([
        real["pan_tilt_rad"][0],
        real["pan_tilt_rad"][1],
        0.0
    ]));
    assert!(
        (pt.x - sim.pan_tilt.pan).abs() <= count && (pt.y - sim.pan_tilt.tilt).abs() <= count,
        "real {pt:?}, sim {:?}",
        sim.pan_tilt
    );
    // The dots were lit: a grid's worth of points on the pipe.
    assert!(real["points_used"].as_u64().unwrap() >= 50, "{real}");

    // The same pipe within the two measurements' σ (3σ of their
    // difference, each σ as reported).
    let m = &sim.measurement;
    let within = |what: &str, d: f64, s_real: f64, s_sim: f64| {
        let s = s_real.hypot(s_sim);
        assert!(
            d <= 3.0 * s,
            "{what}: real and simulated differ by {d:e}, σ {s_real:e} and {s_sim:e}"
        );
    };
    within(
        "radius",
        (f(&real, "radius_m") - m.radius).abs(),
        f(&real, "radius_sigma_m"),
        m.radius_sigma,
    );
    let axis = v3(&real["axis_dir"]);
    let sim_axis = m.axis_dir.into_inner();
    // A fitted axis has no sign.
    let angle = axis.dot(&sim_axis).abs().min(1.0).acos();
    within(
        "axis direction",
        angle,
        f(&real, "axis_dir_sigma_rad"),
        m.axis_dir_covariance.trace().sqrt(),
    );
    // Axis points: the distance across the axis (a point may slide along
    // it).
    let p = Point3::from(v3(&real["axis_point_m"]));
    let d = p - m.axis_point;
    let across = (d - sim_axis * d.dot(&sim_axis)).norm();
    within(
        "axis point",
        across,
        f(&real, "axis_point_sigma_m"),
        m.axis_point_covariance.trace().sqrt(),
    );
    // And both are the configured pipe (radius 0.15 m).
    assert!((f(&real, "radius_m") - 0.15).abs() < 2e-3, "{real}");
    for name in ["grid.png", "range.png", "range.csv"] {
        assert!(dir.join("out").join(name).is_file(), "{name}");
    }
    drop((flir, cia401));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A real device that does not open fails the measurement by name (its
/// port), with nothing measured.
#[test]
fn measure_on_a_real_cell_names_the_device_that_does_not_open() {
    let dir = std::env::temp_dir().join(format!(
        "hotcell-measure-real-{}-missing",
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let missing = dir.join("no-such-tty");
    let text_of_config = cell(
        &format!(
            r#"{{ kind = "ptu-flir", port = "{}", baud = 9600, reply_timeout = 0.5 }}"#,
            missing.display()
        ),
        r#"{ kind = "sim", frame_rate = 30.0 }"#,
        r#"{ kind = "sim" }"#,
    );
    let path = dir.join("cell.toml");
    std::fs::write(&path, &text_of_config).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args([
            "measure",
            path.to_str().unwrap(),
            "--aim",
            "--json",
            "--out",
            dir.join("out").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let t = text(&o);
    assert!(!o.status.success(), "{t}");
    assert!(o.stdout.is_empty(), "nothing measured: {t}");
    assert!(
        t.contains("sl-pt") && t.contains(missing.to_str().unwrap()),
        "{t}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
