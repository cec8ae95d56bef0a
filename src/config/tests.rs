//! Tests of the config module: every error names the file, the line and
//! the column of the offending value; the shipped configs load.

use approx::assert_relative_eq;
use hotcell_hal::DeviceClass;
use hotcell_kinematics::chain::SerialChain;
use hotcell_kinematics::platform::{self, PlatformGeometry};
use hotcell_sim::{FaultKind, FaultSpec};

use super::*;

/// A small valid cell; tests replace one line (keeping the numbering).
const BASE: &str = r#"[cell]
name = "t"
seed = 3

[[arm]]
name = "arm"
world_from_base = { xyz = [0.0, 0.0, 0.0], rpy = [0.0, 0.0, 0.0] }
flange_from_tool = { xyz = [0.0, 0.0, 0.15], rpy = [0.0, 0.0, 0.0] }
backend = { kind = "sim" }
joints = [
    { name = "j1", kind = "revolute", a = 0.0, alpha = 0.0, d = 0.1, limits = { position = [-3.0, 3.0], max_velocity = 1.0, max_acceleration = 5.0, max_effort = 50.0 } },
]

[[pan_tilt]]
name = "pt-base"
mount = { world = { xyz = [0.0, 0.0, 1.0], rpy = [0.0, 0.0, 0.0] } }
limits = { pan = [-2.0, 2.0], tilt = [-0.5, 0.5], max_speed = [1.0, 1.0], max_acceleration = [4.0, 4.0] }
backend = { kind = "sim" }

[[camera]]
name = "cam"
mount = { pan-tilt = "pt-base", pose = { xyz = [0.0, 0.05, 0.0], rpy = [-1.5707963267948966, 0.0, -1.5707963267948966] } }
intrinsics = { width = 640, height = 480, fx = 500.0, fy = 500.0, cx = 319.5, cy = 239.5 }
backend = { kind = "sim" }

[[fault]]
device = "cam"
kind = "nan"
at = 1.0
"#;

/// `BASE` with 1-based line `n` replaced by `line`.
fn with_line(n: usize, line: &str) -> String {
    let mut lines: Vec<&str> = BASE.lines().collect();
    lines[n - 1] = line;
    lines.join("\n") + "\n"
}

/// `BASE` with `extra` appended.
fn with_extra(extra: &str) -> String {
    format!("{BASE}\n{extra}")
}

fn err(text: &str) -> ConfigError {
    match parse(text, "test.toml") {
        Ok(_) => panic!("config accepted:\n{text}"),
        Err(e) => e,
    }
}

#[track_caller]
fn assert_at(e: &ConfigError, kind: ConfigErrorKind, line: usize, column: usize) {
    let at = e.location().unwrap_or_else(|| panic!("no location in {e}"));
    assert_eq!((e.kind(), at.line, at.column), (kind, line, column), "{e}");
    assert_eq!(at.file, "test.toml");
    assert!(
        e.to_string()
            .starts_with(&format!("test.toml:{line}:{column}: ")),
        "{e}"
    );
}

#[test]
fn the_base_cell_is_valid() {
    let c = parse(BASE, "test.toml").unwrap();
    assert_eq!(c.name(), "t");
    assert_eq!(c.seed(), 3);
    assert_eq!(c.physics_step().unwrap(), Duration::from_millis(1));
    assert_eq!(c.file(), "test.toml");
    let names: Vec<&str> = c
        .devices()
        .iter()
        .map(|d| d.name.get_ref().as_str())
        .collect();
    assert_eq!(names, ["arm", "j1", "pt-base", "cam"]);
    assert_eq!(c.device("j1").map(|d| d.class), Some(DeviceClass::Servo));
    assert!(c.devices().iter().all(|d| d.backend == BackendKind::Sim));
    let spec = c.fault[0].get_ref().spec().unwrap();
    assert_eq!(
        spec,
        FaultSpec {
            kind: FaultKind::Nan,
            at: 1.0,
            duration: None
        }
    );
}

#[test]
fn unknown_backend_kind_names_the_device_and_the_alternatives() {
    let e = err(&with_line(18, r#"backend = { kind = "canopen-x" }"#));
    assert_at(&e, ConfigErrorKind::UnknownVariant, 18, 20);
    assert_eq!(
        e.to_string(),
        "test.toml:18:20: unknown backend kind `canopen-x` for pan_tilt `pt-base`, expected one of: sim, ptu-flir, pelco-d"
    );
}

#[test]
fn unknown_joint_kind_names_the_joint() {
    let line = r#"    { name = "j1", kind = "rotary", a = 0.0, alpha = 0.0, d = 0.1, limits = { position = [-3.0, 3.0], max_velocity = 1.0, max_acceleration = 5.0, max_effort = 50.0 } },"#;
    let e = err(&with_line(11, line));
    assert_at(&e, ConfigErrorKind::UnknownVariant, 11, 27);
    assert!(e.to_string().contains("unknown joint kind `rotary` for arm `arm` (`joints[0].kind`), expected one of: revolute, prismatic"), "{e}");
}

#[test]
fn unknown_fields_are_refused_where_they_are() {
    let e = err(&with_line(
        23,
        "intrinsics = { width = 640, height = 480, fx = 500.0, fy = 500.0, cx = 319.5, cy = 239.5, focal = 3.0 }",
    ));
    assert_at(&e, ConfigErrorKind::UnknownField, 23, 91);
    assert!(
        e.to_string().contains(
            "unknown field `focal` in `intrinsics` of camera `cam`, expected one of: width, height"
        ),
        "{e}"
    );
    // Inside a backend (an internally tagged table): at the table.
    let e = err(&with_line(
        18,
        r#"backend = { kind = "sim", resolutio = 0.001 }"#,
    ));
    assert_at(&e, ConfigErrorKind::UnknownField, 18, 11);
    assert!(e.to_string().contains("unknown field `resolutio` in `backend` of pan_tilt `pt-base`, expected one of: resolution, head_height, timeout"), "{e}");
    // The projector's sim backend has no parameters at all.
    let e = err(&with_extra(
        "[[projector]]\nname = \"proj\"\nmount = { world = { xyz = [0, 0, 1], rpy = [0, 0, 0] } }\n\
         pattern = { rows = 3, cols = 3, pitch_px = 10.0, intrinsics = { width = 64, height = 48, fx = 50.0, fy = 50.0, cx = 31.5, cy = 23.5 } }\n\
         backend = { kind = \"sim\", power = 1.0 }\n",
    ));
    assert_at(&e, ConfigErrorKind::UnknownField, 35, 11);
}

#[test]
fn missing_fields_point_at_their_table() {
    let e = err(&with_line(17, ""));
    assert_at(&e, ConfigErrorKind::MissingField, 14, 1);
    assert!(
        e.to_string()
            .ends_with("missing field `limits` in pan_tilt `pt-base`"),
        "{e}"
    );
    let line = r#"    { name = "j1", kind = "revolute", a = 0.0, alpha = 0.0, d = 0.1, limits = { position = [-3.0, 3.0], max_velocity = 1.0, max_acceleration = 5.0 } },"#;
    let e = err(&with_line(11, line));
    assert_at(&e, ConfigErrorKind::MissingField, 11, 79);
    assert!(
        e.to_string()
            .ends_with("missing field `max_effort` in `joints[0].limits` of arm `arm`"),
        "{e}"
    );
    // A mount other than `world` needs a pose.
    let e = err(&with_line(22, r#"mount = { pan-tilt = "pt-base" }"#));
    assert_at(&e, ConfigErrorKind::InvalidValue, 22, 9);
    assert!(e.to_string().contains("needs a `pose`"), "{e}");
}

#[test]
fn limits_out_of_range_point_at_the_value() {
    let limits = |pan: &str, tilt: &str, speed: &str, acc: &str| {
        with_line(
            17,
            &format!(
                "limits = {{ pan = {pan}, tilt = {tilt}, max_speed = {speed}, max_acceleration = {acc} }}"
            ),
        )
    };
    // lo > hi.
    let e = err(&limits(
        "[2.0, -2.0]",
        "[-0.5, 0.5]",
        "[1.0, 1.0]",
        "[4.0, 4.0]",
    ));
    assert_at(&e, ConfigErrorKind::InvalidValue, 17, 18);
    assert!(
        e.to_string()
            .contains("pan travel [2, -2] must be finite with lo <= hi"),
        "{e}"
    );
    // A negative speed.
    let e = err(&limits(
        "[-2.0, 2.0]",
        "[-0.5, 0.5]",
        "[1.0, -1.0]",
        "[4.0, 4.0]",
    ));
    assert_at(&e, ConfigErrorKind::InvalidValue, 17, 63);
    assert!(
        e.to_string()
            .contains("max_speed [1, -1] must be finite and > 0"),
        "{e}"
    );
    // A NaN (TOML `nan`).
    let e = err(&limits(
        "[-2.0, 2.0]",
        "[-0.5, 0.5]",
        "[1.0, 1.0]",
        "[nan, 4.0]",
    ));
    assert_at(&e, ConfigErrorKind::InvalidValue, 17, 94);
    let e = err(&limits(
        "[-2.0, 2.0]",
        "[-0.5, nan]",
        "[1.0, 1.0]",
        "[4.0, 4.0]",
    ));
    assert_at(&e, ConfigErrorKind::InvalidValue, 17, 38);
    // The initial position must lie inside the travel.
    let e = err(&with_line(19, "initial = [0.0, 0.7]"));
    assert_at(&e, ConfigErrorKind::InvalidValue, 19, 11);
}

#[test]
fn joint_limits_are_checked() {
    let line = r#"    { name = "j1", kind = "revolute", a = 0.0, alpha = 0.0, d = 0.1, limits = { position = [-3.0, 3.0], max_velocity = nan, max_acceleration = 5.0, max_effort = -50.0 } },"#;
    let e = err(&with_line(11, line));
    // Both are wrong; the first in the file is reported.
    assert_at(&e, ConfigErrorKind::InvalidValue, 11, 120);
    let line = line.replace("max_velocity = nan", "max_velocity = 1.0");
    let e = err(&with_line(11, &line));
    assert_at(&e, ConfigErrorKind::InvalidValue, 11, 162);
    assert!(
        e.to_string()
            .contains("joint `j1`: max_effort -50 must be finite and > 0"),
        "{e}"
    );
    let line = r#"    { name = "j1", kind = "revolute", a = 0.0, alpha = 0.0, d = 0.1, limits = { position = [-3.0, 3.0], max_velocity = 1.0, max_acceleration = 5.0, max_effort = 50.0 }, initial = 4.0 },"#;
    let e = err(&with_line(11, line));
    assert_at(&e, ConfigErrorKind::InvalidValue, 11, 180);
}

#[test]
fn duplicate_names_point_at_the_second() {
    let e = err(&with_line(21, r#"name = "pt-base""#));
    assert_at(&e, ConfigErrorKind::DuplicateName, 21, 8);
    assert!(
        e.to_string()
            .contains("duplicate device name `pt-base` (first used at line 15, column 8)"),
        "{e}"
    );
    // Joint drives share the namespace.
    let line = r#"    { name = "arm", kind = "revolute", a = 0.0, alpha = 0.0, d = 0.1, limits = { position = [-3.0, 3.0], max_velocity = 1.0, max_acceleration = 5.0, max_effort = 50.0 } },"#;
    let e = err(&with_line(11, line));
    assert_at(&e, ConfigErrorKind::DuplicateName, 11, 14);
    // Scene primitives have their own namespace.
    let prim = "[[scene]]\nname = \"cam\"\nshape = \"sphere\"\nradius = 0.1\npose = { xyz = [1, 0, 0], rpy = [0, 0, 0] }\n";
    assert!(parse(&with_extra(prim), "test.toml").is_ok());
    let e = err(&with_extra(&format!("{prim}\n{prim}")));
    assert_at(&e, ConfigErrorKind::DuplicateName, 38, 8);
}

#[test]
fn mounts_must_refer_to_existing_devices_of_the_right_class() {
    let e = err(&with_line(
        22,
        r#"mount = { pan-tilt = "pt-bse", pose = { xyz = [0.0, 0.05, 0.0], rpy = [-1.5707963267948966, 0.0, -1.5707963267948966] } }"#,
    ));
    assert_at(&e, ConfigErrorKind::UnknownReference, 22, 22);
    assert!(
        e.to_string().contains(
            "camera `cam` is mounted on unknown pan/tilt unit `pt-bse` (known: `pt-base`)"
        ),
        "{e}"
    );
    let e = err(&with_line(
        22,
        r#"mount = { arm-tool = "cam", pose = { xyz = [0.0, 0.05, 0.0], rpy = [0.0, 0.0, 0.0] } }"#,
    ));
    assert_at(&e, ConfigErrorKind::UnknownReference, 22, 22);
    assert!(
        e.to_string().contains(
            "camera `cam` is mounted on the tool of `cam`, which is a camera, not an arm"
        ),
        "{e}"
    );
    // A pan/tilt unit on its own head.
    let e = err(&with_line(
        16,
        r#"mount = { pan-tilt = "pt-base", pose = { xyz = [0.0, 0.0, 1.0], rpy = [0.0, 0.0, 0.0] } }"#,
    ));
    assert_at(&e, ConfigErrorKind::UnknownReference, 16, 22);
    // Exactly one mount key.
    let e = err(&with_line(
        22,
        r#"mount = { pan-tilt = "pt-base", world = { xyz = [0.0, 0.0, 0.0], rpy = [0.0, 0.0, 0.0] } }"#,
    ));
    assert_at(&e, ConfigErrorKind::InvalidValue, 22, 9);
    assert!(
        e.to_string()
            .contains("`mount` of camera `cam`: a mount needs exactly one of"),
        "{e}"
    );
}

#[test]
fn faults_must_name_a_simulated_device_and_fit_it() {
    let e = err(&with_line(27, r#"device = "camm""#));
    assert_at(&e, ConfigErrorKind::UnknownReference, 27, 10);
    assert!(
        e.to_string().ends_with("fault on unknown device `camm`"),
        "{e}"
    );
    // Parameters: needed ones present, others absent.
    let e = err(&with_line(28, r#"kind = "latency""#));
    assert_at(&e, ConfigErrorKind::MissingField, 28, 8);
    let e = err(&with_line(29, "delay = 0.1"));
    assert_at(&e, ConfigErrorKind::InvalidValue, 29, 9);
    let e = err(&with_line(29, "at = -1.0"));
    assert_at(&e, ConfigErrorKind::InvalidValue, 29, 6);
    // A noise burst does not apply to a pan/tilt unit.
    let e = err(&with_extra(
        "[[fault]]\ndevice = \"pt-base\"\nkind = \"noise-burst\"\nsigma = 0.1\n",
    ));
    assert_at(&e, ConfigErrorKind::InvalidValue, 33, 8);
    let e = err(&with_line(28, r#"kind = "meltdown""#));
    assert_at(&e, ConfigErrorKind::UnknownVariant, 28, 8);
    assert!(e.to_string().contains("unknown fault kind `meltdown` for fault #1 (on `cam`), expected one of: disconnect, timeout, latency, stuck, noise-burst, nan, device-fault"), "{e}");
}

#[test]
fn garbage_is_a_syntax_error_with_a_position() {
    let e = err("[cell]\nname = \"x\"\nthis is not toml\n");
    assert_at(&e, ConfigErrorKind::Syntax, 3, 6);
    let e = err("\u{1}\u{2}garbage{{{");
    assert_eq!(e.kind(), ConfigErrorKind::Syntax);
    assert_eq!(e.location().map(|l| l.line), Some(1));
    // A duplicate key is a syntax error of TOML itself.
    let e = err(&with_line(3, "name = \"again\""));
    assert_at(&e, ConfigErrorKind::Syntax, 3, 1);
    // Wrong types.
    let e = err(&with_line(3, "seed = \"three\""));
    assert_at(&e, ConfigErrorKind::InvalidType, 3, 8);
    // No [cell] at all.
    let e = err(
        "[[scene]]\nname = \"floor\"\nshape = \"plane\"\npose = { xyz = [0, 0, 0], rpy = [0, 0, 0] }\n",
    );
    assert_eq!(e.kind(), ConfigErrorKind::MissingField, "{e}");
    assert_eq!(
        e.to_string(),
        "test.toml:1:1: missing field `cell` at the top level of the cell config"
    );
}

#[test]
fn a_file_that_is_not_utf8_is_a_syntax_error_at_the_first_bad_byte() {
    let dir = std::env::temp_dir().join(format!("hotcell-config-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("binary.toml");
    std::fs::write(&path, b"[cell]\nname = \"a\xffb\"\n").unwrap();
    let e = load(&path).unwrap_err();
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(e.kind(), ConfigErrorKind::Syntax);
    let at = e.location().unwrap();
    assert_eq!((at.line, at.column), (2, 10), "{e}");
}

#[test]
fn io_errors_name_the_file() {
    let e = load("/nonexistent/hotcell/cell.toml").unwrap_err();
    assert_eq!(e.kind(), ConfigErrorKind::Io);
    assert_eq!(e.file(), "/nonexistent/hotcell/cell.toml");
    assert!(
        e.to_string()
            .starts_with("/nonexistent/hotcell/cell.toml: cannot read"),
        "{e}"
    );
}

#[test]
fn cell_level_values_are_checked() {
    let e = err(&with_line(3, "physics_step = 0.5"));
    assert_at(&e, ConfigErrorKind::InvalidValue, 3, 16);
    let e = err(&with_line(
        18,
        r#"backend = { kind = "sim", resolution = -1.0 }"#,
    ));
    assert_at(&e, ConfigErrorKind::InvalidValue, 18, 11);
    assert!(
        e.to_string()
            .contains("`resolution` = -1 must be finite and > 0"),
        "{e}"
    );
    let e = err(&with_line(
        23,
        "intrinsics = { width = 0, height = 480, fx = 500.0, fy = 500.0, cx = 319.5, cy = 239.5 }",
    ));
    assert_at(&e, ConfigErrorKind::InvalidValue, 23, 14);
}

#[test]
fn scene_primitives_take_the_sizes_of_their_shape() {
    let prim = |body: &str| {
        with_extra(&format!(
            "[[scene]]\nname = \"p\"\n{body}\npose = {{ xyz = [1, 0, 0], rpy = [0, 0, 0] }}\n"
        ))
    };
    assert!(
        parse(
            &prim("shape = \"cylinder\"\nradius = 0.1\nhalf_length = 1.0"),
            "t"
        )
        .is_ok()
    );
    let e = err(&prim("shape = \"cylinder\"\nradius = 0.1"));
    assert_at(&e, ConfigErrorKind::MissingField, 33, 9);
    let e = err(&prim(
        "shape = \"box\"\nhalf_extents = [0.1, 0.1, 0.1]\nradius = 0.1",
    ));
    assert_at(&e, ConfigErrorKind::InvalidValue, 35, 10);
    let e = err(&prim("shape = \"box\"\nhalf_extents = [0.1, -0.1, 0.1]"));
    assert_at(&e, ConfigErrorKind::InvalidValue, 34, 16);
    let e = err(&prim("shape = \"sphere\"\nradius = 0.1\nreflectance = 1.5"));
    assert_at(&e, ConfigErrorKind::InvalidValue, 35, 15);
}

const SIM_CELL: &str = include_str!("../../config/sim-cell.toml");
const REAL_CELL: &str = include_str!("../../config/example-real-cell.toml");

fn count(c: &CellConfig, class: DeviceClass) -> usize {
    c.devices().iter().filter(|d| d.class == class).count()
}

#[test]
fn the_shipped_configs_load() {
    for (text, file) in [
        (SIM_CELL, "config/sim-cell.toml"),
        (REAL_CELL, "config/example-real-cell.toml"),
    ] {
        let c = parse(text, file).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(c.devices().len(), 26, "{file}");
        for (class, n) in [
            (DeviceClass::Arm, 1),
            (DeviceClass::Servo, 6),
            (DeviceClass::PanTilt, 3),
            (DeviceClass::Projector, 3),
            (DeviceClass::Camera, 3),
            (DeviceClass::ForceSensor, 2),
            (DeviceClass::SteeredWheel, 6),
            (DeviceClass::PowerCylinder, 1),
            (DeviceClass::OperatorInput, 1),
        ] {
            assert_eq!(count(&c, class), n, "{file}: {class}");
        }
        assert_eq!(c.scene.len(), 3);
    }
    // The sim cell (shared by the test suites) records only when asked;
    // the real one every run, into the systemd unit's state directory.
    assert!(
        parse(SIM_CELL, "sim-cell.toml")
            .unwrap()
            .recording
            .is_none()
    );
    let real = parse(REAL_CELL, "example-real-cell.toml").unwrap();
    let r = real.recording.as_ref().unwrap().get_ref();
    assert!(r.enabled);
    assert_eq!(
        r.directory(),
        std::path::PathBuf::from("/var/lib/hotcell/recordings")
    );
    assert_eq!(
        (*r.keep.get_ref(), r.compression),
        (50, RecordingCompression::Zstd)
    );
}

#[test]
fn the_shipped_cobot_is_the_reference_platform() {
    for text in [SIM_CELL, REAL_CELL] {
        let c = parse(text, "cell.toml").unwrap();
        let cobot = c.cobot.as_ref().unwrap().get_ref();
        let g = cobot.geometry().unwrap();
        let r = PlatformGeometry::reference();
        for leg in 0..6 {
            assert_relative_eq!(
                g.rails()[leg].origin,
                r.rails()[leg].origin,
                epsilon = 1e-12
            );
            assert_relative_eq!(
                g.rails()[leg].direction.into_inner(),
                r.rails()[leg].direction.into_inner(),
                epsilon = 1e-12
            );
            assert_relative_eq!(
                g.platform_points()[leg],
                r.platform_points()[leg],
                epsilon = 1e-12
            );
            assert_relative_eq!(
                g.link_lengths()[leg],
                r.link_lengths()[leg],
                epsilon = 1e-12
            );
            assert_relative_eq!(g.stroke()[leg].0, r.stroke()[leg].0, epsilon = 1e-12);
            assert_relative_eq!(g.stroke()[leg].1, r.stroke()[leg].1, epsilon = 1e-12);
        }
        let home = platform::home_pose();
        let p = cobot.initial_pose().unwrap();
        assert_relative_eq!(
            p.translation.vector,
            home.translation.vector,
            epsilon = 1e-12
        );
        assert!(p.rotation.angle_to(&home.rotation) < 1e-12);
        let wheels = cobot.wheel_names().unwrap();
        assert_eq!(
            wheels,
            [
                "cobot-w0", "cobot-w1", "cobot-w2", "cobot-w3", "cobot-w4", "cobot-w5"
            ]
        );
        assert_eq!(cobot.cylinder.get_ref(), "cobot-cylinder");
    }
}

#[test]
fn the_shipped_arm_is_the_reference_6dof_model() {
    let c = parse(SIM_CELL, "config/sim-cell.toml").unwrap();
    let arm = c.arm[0].get_ref();
    let chain = arm.chain().unwrap();
    let r = SerialChain::reference_6dof();
    assert_eq!(chain.dof(), r.dof());
    for (a, b) in chain.joints().iter().zip(r.joints()) {
        assert_eq!(a.kind, b.kind);
        assert_relative_eq!(a.a, b.a, epsilon = 1e-12);
        assert_relative_eq!(a.alpha, b.alpha, epsilon = 1e-12);
        assert_relative_eq!(a.d, b.d, epsilon = 1e-12);
        assert_relative_eq!(a.theta_offset, b.theta_offset, epsilon = 1e-12);
    }
    assert_relative_eq!(
        chain.flange_from_tool().to_homogeneous(),
        r.flange_from_tool().to_homogeneous(),
        epsilon = 1e-12
    );
    assert_relative_eq!(arm.saw().unwrap().unwrap().blade_radius, 0.1);
}

#[test]
fn poses_use_roll_pitch_yaw_about_fixed_axes() {
    use nalgebra::Vector3;
    let half = core::f64::consts::FRAC_PI_2;
    // The optical convention: optical z onto head x, optical x onto head −y.
    let p = Pose {
        xyz: [1.0, 2.0, 3.0],
        rpy: [-half, 0.0, -half],
    }
    .to_isometry();
    assert_relative_eq!(p.rotation * Vector3::z(), Vector3::x(), epsilon = 1e-12);
    assert_relative_eq!(p.rotation * Vector3::x(), -Vector3::y(), epsilon = 1e-12);
    assert_relative_eq!(p.rotation * Vector3::y(), -Vector3::z(), epsilon = 1e-12);
    assert_relative_eq!(p.translation.vector, Vector3::new(1.0, 2.0, 3.0));
    // R = Rz(yaw)·Ry(pitch)·Rx(roll).
    let (r, pi, y) = (0.3, -0.2, 1.1);
    let q = Pose {
        xyz: [0.0; 3],
        rpy: [r, pi, y],
    }
    .to_isometry()
    .rotation;
    let expect = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), y)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pi)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), r);
    assert!(q.angle_to(&expect) < 1e-12);
}

#[test]
fn the_module_docs_example_is_a_valid_cell() {
    let source = include_str!("../config.rs");
    let start = source.find("//! ## A small cell").unwrap();
    let body: Vec<&str> = source[start..]
        .lines()
        .skip_while(|l| !l.starts_with("//! ```toml"))
        .skip(1)
        .take_while(|l| !l.starts_with("//! ```"))
        .map(|l| {
            l.strip_prefix("//! ")
                .unwrap_or("")
                .trim_start_matches("//!")
        })
        .collect();
    let c = parse(&body.join("\n"), "docs.toml").unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(c.devices().len(), 3);
    assert_eq!(c.fault.len(), 1);
}

const NETFT: &str = r#"[[force_sensor]]
name = "ft"
measures = "unloaded"
monitor = { max_age = 0.01, max_repeats = 0 }
backend = { kind = "netft", address = "192.168.1.1:49152", counts_per_force = 1000000, counts_per_torque = 1000000, rate = 1000, timeout = 0.05 }"#;

#[test]
fn real_backends_parse_and_are_listed() {
    let text = with_line(
        18,
        r#"backend = { kind = "ptu-flir", port = "/dev/ttyUSB0", baud = 9600, reply_timeout = 0.5 }"#,
    );
    // Faults only apply to simulated devices; the base's fault is on `cam`.
    let c = parse(&format!("{text}\n{NETFT}\n"), "test.toml").unwrap();
    assert!(c.has_real_backends());
    assert_eq!(c.device("pt-base").unwrap().backend, BackendKind::PtuFlir);
    assert_eq!(c.device("ft").unwrap().backend, BackendKind::Netft);
    assert_eq!(BackendKind::PtuFlir.to_string(), "ptu-flir");
    let PanTiltBackend::PtuFlir(p) = c.pan_tilt[0].get_ref().backend.get_ref() else {
        panic!("not ptu-flir");
    };
    assert_eq!(
        (p.port.as_str(), p.baud, p.reply_timeout),
        ("/dev/ttyUSB0", 9600, 0.5)
    );
    let ForceBackend::Netft(n) = c.force_sensor[0].get_ref().backend.get_ref() else {
        panic!("not netft");
    };
    assert_eq!(n.counts_per_force, 1e6);
    assert_eq!(
        n.socket_addr().unwrap(),
        "192.168.1.1:49152".parse().unwrap()
    );
    // Defaults, and a bare IP gets the RDT port.
    let c = parse(
        &with_line(
            18,
            r#"backend = { kind = "ptu-flir", port = "/dev/ttyS0" }"#,
        ),
        "test.toml",
    )
    .unwrap();
    let PanTiltBackend::PtuFlir(p) = c.pan_tilt[0].get_ref().backend.get_ref() else {
        panic!("not ptu-flir");
    };
    assert_eq!((p.baud, p.reply_timeout), (9600, 0.5));
    let short = NETFT.replace(
        r#"address = "192.168.1.1:49152", counts_per_force = 1000000, counts_per_torque = 1000000, rate = 1000, timeout = 0.05"#,
        r#"address = "10.0.0.7", counts_per_force = 1e6, counts_per_torque = 1e6"#,
    );
    let c = parse(&with_extra(&short), "test.toml").unwrap();
    let ForceBackend::Netft(n) = c.force_sensor[0].get_ref().backend.get_ref() else {
        panic!("not netft");
    };
    assert_eq!(n.socket_addr().unwrap(), "10.0.0.7:49152".parse().unwrap());
    assert_eq!((n.rate, n.timeout, n.force_range), (1000.0, 0.05, None));
}

#[test]
fn real_backend_values_are_checked_where_they_are() {
    let bad = |line: &str| err(&with_line(18, line));
    let e = bad(r#"backend = { kind = "ptu-flir", port = "", baud = 9600 }"#);
    assert_at(&e, ConfigErrorKind::InvalidValue, 18, 11);
    assert!(
        e.to_string()
            .contains("pan_tilt `pt-base`: ptu-flir backend: `port`"),
        "{e}"
    );
    let e = bad(r#"backend = { kind = "ptu-flir", port = "/dev/ttyUSB0", reply_timeout = -1.0 }"#);
    assert_at(&e, ConfigErrorKind::InvalidValue, 18, 11);
    assert!(e.to_string().contains("`reply_timeout` = -1"), "{e}");
    let e = bad(r#"backend = { kind = "ptu-flir", port = "/dev/ttyUSB0", baud = 0 }"#);
    assert!(e.to_string().contains("`baud` must be > 0"), "{e}");
    let e = bad(r#"backend = { kind = "ptu-flir" }"#);
    assert_eq!(e.kind(), ConfigErrorKind::MissingField, "{e}");
    assert!(e.to_string().contains("port"), "{e}");
    let e = bad(r#"backend = { kind = "ptu-flir", port = "/dev/ttyUSB0", parity = "even" }"#);
    assert_eq!(e.kind(), ConfigErrorKind::UnknownField, "{e}");
    // The netft table is line 5 of NETFT, line 35 of the whole file.
    let netft = |from: &str, to: &str| err(&with_extra(&NETFT.replace(from, to)));
    let e = netft("192.168.1.1:49152", "cell-box:49152");
    assert_at(&e, ConfigErrorKind::InvalidValue, 35, 11);
    assert!(
        e.to_string()
            .contains("force_sensor `ft`: netft backend: address `cell-box:49152`"),
        "{e}"
    );
    let e = netft("counts_per_torque = 1000000", "counts_per_torque = 0");
    assert_at(&e, ConfigErrorKind::InvalidValue, 35, 11);
    assert!(
        e.to_string()
            .contains("`counts_per_torque` = 0 must be finite and > 0"),
        "{e}"
    );
    let e = netft("timeout = 0.05", "timeout = 100.0");
    assert!(
        e.to_string()
            .contains("`timeout` = 100 s must be at most 60"),
        "{e}"
    );
    let e = netft(", counts_per_torque = 1000000", "");
    assert_eq!(e.kind(), ConfigErrorKind::MissingField, "{e}");
    let e = netft("rate = 1000", "rate = 1000, force_range = -3.0");
    assert!(e.to_string().contains("`force_range` = -3"), "{e}");
}

#[test]
fn faults_cannot_target_real_devices() {
    let text = with_line(
        18,
        r#"backend = { kind = "ptu-flir", port = "/dev/ttyUSB0" }"#,
    );
    let e = err(&format!(
        "{text}\n[[fault]]\ndevice = \"pt-base\"\nkind = \"timeout\"\n"
    ));
    assert_eq!(e.kind(), ConfigErrorKind::InvalidValue, "{e}");
    assert!(e.to_string().contains("`pt-base` is ptu-flir"), "{e}");
}

#[test]
fn pelco_d_backend_parses_with_defaults_and_is_listed() {
    let text = with_line(
        18,
        r#"backend = { kind = "pelco-d", port = "/dev/ttyUSB1", baud = 2400, address = 7, reply_timeout = 0.3 }"#,
    );
    let c = parse(&text, "test.toml").unwrap();
    assert!(c.has_real_backends());
    assert_eq!(c.device("pt-base").unwrap().backend, BackendKind::PelcoD);
    assert_eq!(BackendKind::PelcoD.to_string(), "pelco-d");
    assert!(BackendKind::PelcoD.is_real());
    let PanTiltBackend::PelcoD(p) = c.pan_tilt[0].get_ref().backend.get_ref() else {
        panic!("not pelco-d");
    };
    assert_eq!(
        (p.port.as_str(), p.baud, p.address, p.reply_timeout),
        ("/dev/ttyUSB1", 2400, 7, 0.3)
    );
    let c = parse(
        &with_line(18, r#"backend = { kind = "pelco-d", port = "/dev/ttyS1" }"#),
        "test.toml",
    )
    .unwrap();
    let PanTiltBackend::PelcoD(p) = c.pan_tilt[0].get_ref().backend.get_ref() else {
        panic!("not pelco-d");
    };
    assert_eq!((p.baud, p.address, p.reply_timeout), (9600, 1, 0.5));
}

#[test]
fn pelco_d_values_are_checked_where_they_are() {
    let bad = |line: &str| err(&with_line(18, line));
    let e = bad(r#"backend = { kind = "pelco-d", port = " " }"#);
    assert_at(&e, ConfigErrorKind::InvalidValue, 18, 11);
    assert!(
        e.to_string()
            .contains("pan_tilt `pt-base`: pelco-d backend: `port`"),
        "{e}"
    );
    let e = bad(r#"backend = { kind = "pelco-d", port = "/dev/ttyUSB0", baud = 4800 }"#);
    assert_at(&e, ConfigErrorKind::InvalidValue, 18, 11);
    assert!(
        e.to_string().contains("`baud` = 4800 must be 2400 or 9600"),
        "{e}"
    );
    let e = bad(r#"backend = { kind = "pelco-d", port = "/dev/ttyUSB0", address = 0 }"#);
    assert_at(&e, ConfigErrorKind::InvalidValue, 18, 11);
    assert!(e.to_string().contains("`address` must be 1 to 255"), "{e}");
    let e = bad(r#"backend = { kind = "pelco-d", port = "/dev/ttyUSB0", address = 300 }"#);
    assert_eq!(e.to_string().split(':').nth(1), Some("18"), "{e}");
    let e = bad(r#"backend = { kind = "pelco-d", port = "/dev/ttyUSB0", reply_timeout = 0.0 }"#);
    assert!(e.to_string().contains("`reply_timeout` = 0"), "{e}");
    let e = bad(r#"backend = { kind = "pelco-d", port = "/dev/ttyUSB0", reply_timeout = 61.0 }"#);
    assert!(e.to_string().contains("must be at most 60"), "{e}");
    let e = bad(r#"backend = { kind = "pelco-d" }"#);
    assert_eq!(e.kind(), ConfigErrorKind::MissingField, "{e}");
    let e = bad(r#"backend = { kind = "pelco-d", port = "/dev/ttyUSB0", speed = 3 }"#);
    assert_eq!(e.kind(), ConfigErrorKind::UnknownField, "{e}");
    // More than a turn of travel cannot be addressed: the error is at the
    // limits table.
    let text = with_line(
        18,
        r#"backend = { kind = "pelco-d", port = "/dev/ttyUSB0" }"#,
    )
    .replace("pan = [-2.0, 2.0]", "pan = [-3.2, 3.2]");
    let e = err(&text);
    assert_at(&e, ConfigErrorKind::InvalidValue, 17, 10);
    assert!(e.to_string().contains("longer than one turn"), "{e}");
}

const V4L2_CAM: &str = r#"[[camera]]
name = "cam2"
mount = { world = { xyz = [0.0, 0.0, 1.0], rpy = [0.0, 0.0, 0.0] } }
intrinsics = { width = 640, height = 480, fx = 500.0, fy = 500.0, cx = 319.5, cy = 239.5 }
backend = { kind = "v4l2", device = "/dev/hotcell/camera-left", format = "YUYV", width = 640, height = 480, fps = 30 }"#;

#[test]
fn v4l2_and_file_camera_backends_parse_and_are_checked_where_they_are() {
    use hotcell_hal::camera::PixelFormat;
    let c = parse(&with_extra(V4L2_CAM), "test.toml").unwrap();
    assert!(c.has_real_backends());
    assert_eq!(c.device("cam2").unwrap().backend, BackendKind::V4l2);
    assert_eq!(BackendKind::V4l2.to_string(), "v4l2");
    let CameraBackend::V4l2(v) = c.camera[1].get_ref().backend.get_ref() else {
        panic!("not v4l2");
    };
    assert_eq!(v.pixel_format(), Ok(PixelFormat::Yuyv));
    assert_eq!(
        (
            v.device.as_str(),
            v.width,
            v.height,
            v.fps,
            v.exposure,
            v.gain
        ),
        ("/dev/hotcell/camera-left", 640, 480, 30.0, None, None)
    );
    // Y16 is spelt without its trailing space.
    let y16 = V4L2_CAM.replace("\"YUYV\"", "\"Y16\"");
    let c = parse(&with_extra(&y16), "test.toml").unwrap();
    let CameraBackend::V4l2(v) = c.camera[1].get_ref().backend.get_ref() else {
        panic!("not v4l2");
    };
    assert_eq!(v.pixel_format(), Ok(PixelFormat::Grey16));

    // The backend table is line 5 of V4L2_CAM, line 35 of the whole file.
    let v4l2 = |from: &str, to: &str| err(&with_extra(&V4L2_CAM.replace(from, to)));
    let e = v4l2("\"YUYV\"", "\"NV12\"");
    assert_at(&e, ConfigErrorKind::InvalidValue, 35, 11);
    assert!(
        e.to_string()
            .contains("camera `cam2`: v4l2 backend: format `NV12` is not one of GREY"),
        "{e}"
    );
    let e = v4l2("fps = 30", "fps = 0");
    assert_at(&e, ConfigErrorKind::InvalidValue, 35, 11);
    assert!(
        e.to_string().contains("`fps` = 0 must be in (0, 1000] Hz"),
        "{e}"
    );
    let e = v4l2(
        "width = 640, height = 480, fps",
        "width = 0, height = 480, fps",
    );
    assert!(e.to_string().contains("0x480 must not be empty"), "{e}");
    let e = v4l2("fps = 30", "fps = 30, gain = 6.0");
    assert!(e.to_string().contains("needs `gain_db_per_step`"), "{e}");
    let ok = V4L2_CAM.replace(
        "fps = 30",
        "fps = 30, exposure = 0.004, gain = 6.0, gain_db_per_step = 0.1",
    );
    assert!(parse(&with_extra(&ok), "test.toml").is_ok());
    let e = v4l2("fps = 30", "fps = 30, exposure = -0.004");
    assert!(e.to_string().contains("`exposure` = -0.004"), "{e}");
    let e = v4l2(", format = \"YUYV\"", "");
    assert_eq!(e.kind(), ConfigErrorKind::MissingField, "{e}");
    let e = v4l2("fps = 30", "fps = 30, brightness = 3");
    assert_eq!(e.kind(), ConfigErrorKind::UnknownField, "{e}");
    let e = v4l2("\"/dev/hotcell/camera-left\"", "\" \"");
    assert!(
        e.to_string().contains("`device` must name a video device"),
        "{e}"
    );

    let file = V4L2_CAM.replace(
        r#"kind = "v4l2", device = "/dev/hotcell/camera-left", format = "YUYV", width = 640, height = 480, fps = 30"#,
        r#"kind = "file", path = "recordings/left", fps = 15"#,
    );
    let c = parse(&with_extra(&file), "test.toml").unwrap();
    assert_eq!(c.device("cam2").unwrap().backend, BackendKind::File);
    assert!(BackendKind::File.is_real());
    assert_eq!(
        c.camera[1].get_ref().backend.get_ref(),
        &CameraBackend::File(FileBackend {
            path: "recordings/left".into(),
            fps: 15.0
        })
    );
    let e = err(&with_extra(&file.replace("fps = 15", "fps = inf")));
    assert_at(&e, ConfigErrorKind::InvalidValue, 35, 11);
    assert!(
        e.to_string()
            .contains("camera `cam2`: file backend: `fps` = inf"),
        "{e}"
    );
    let e = err(&with_extra(&file.replace("\"recordings/left\"", "\"\"")));
    assert!(e.to_string().contains("`path` must name"), "{e}");
    let e = err(&with_extra(&file.replace(", fps = 15", "")));
    assert_eq!(e.kind(), ConfigErrorKind::MissingField, "{e}");
}

/// `[[operator_input]]` named `name` with `backend`, appended to `BASE`:
/// its backend table is on line [`OI_LINE`], column 11.
fn operator_input(name: &str, backend: &str) -> String {
    with_extra(&format!(
        "[[operator_input]]\nname = \"{name}\"\nbackend = {backend}\n"
    ))
}

/// The line of [`operator_input`]'s backend.
fn oi_line() -> usize {
    BASE.lines().count() + 4
}

#[test]
fn a_sim_operator_input_parses_and_is_listed() {
    let c = parse(
        &operator_input(
            "master",
            r#"{ kind = "sim", rate = 250.0, linear_full_scale = 0.2, deadband = 0.1 }"#,
        ),
        "test.toml",
    )
    .unwrap();
    let d = c.device("master").unwrap();
    assert_eq!(
        (d.class, d.backend),
        (DeviceClass::OperatorInput, BackendKind::Sim)
    );
    assert!(!c.has_real_backends());
    let OperatorInputBackend::Sim(p) = c.operator_input[0].get_ref().backend.get_ref() else {
        panic!("not sim");
    };
    assert_eq!(
        *p,
        SimOperatorInputParams {
            rate: 250.0,
            linear_full_scale: 0.2,
            deadband: 0.1,
            ..SimOperatorInputParams::default()
        }
    );
    assert_eq!(c.operator_input[0].get_ref().evdev_config().unwrap(), None);
    // The base's fault is on `cam`; one on the operator input is accepted.
    let text = operator_input("master", r#"{ kind = "sim" }"#)
        + "[[fault]]\ndevice = \"master\"\nkind = \"disconnect\"\n";
    assert_eq!(parse(&text, "test.toml").unwrap().fault.len(), 2);
}

#[test]
fn sim_operator_input_errors_name_the_field() {
    for (backend, field) in [
        (r#"{ kind = "sim", rate = 0.0 }"#, "`rate`"),
        (
            r#"{ kind = "sim", angular_full_scale = -1.0 }"#,
            "`angular_full_scale`",
        ),
        (r#"{ kind = "sim", deadband = 1.0 }"#, "`deadband`"),
        (r#"{ kind = "sim", deadband = nan }"#, "`deadband`"),
    ] {
        let e = err(&operator_input("master", backend));
        assert_at(&e, ConfigErrorKind::InvalidValue, oi_line(), 11);
        let m = e.to_string();
        assert!(
            m.contains("operator_input `master`: sim backend") && m.contains(field),
            "{m}"
        );
    }
    let e = err(&operator_input("master", r#"{ kind = "sim", rat = 1.0 }"#));
    assert_eq!(e.kind(), ConfigErrorKind::UnknownField, "{e}");
    let e = err(&operator_input("master", r#"{ kind = "hid" }"#));
    assert_eq!(e.kind(), ConfigErrorKind::UnknownVariant, "{e}");
    assert!(e.to_string().contains("evdev"), "{e}");
    let e = err(&operator_input("cam", r#"{ kind = "sim" }"#));
    assert_eq!(e.kind(), ConfigErrorKind::DuplicateName, "{e}");
    // A noise burst does not apply to an operator input.
    let text = operator_input("master", r#"{ kind = "sim" }"#)
        + "[[fault]]\ndevice = \"master\"\nkind = \"noise-burst\"\nsigma = 1.0\n";
    let e = err(&text);
    assert!(
        e.to_string()
            .contains("a `noise-burst` fault does not apply to an operator input"),
        "{e}"
    );
}

#[test]
fn an_evdev_operator_input_becomes_the_driver_config() {
    use hotcell_drivers::evdev::map::{AxisBinding, AxisMap, code};
    use hotcell_drivers::evdev::{DEFAULT_PATH, EvdevConfig};
    let c = parse(&operator_input("sm", r#"{ kind = "evdev" }"#), "test.toml").unwrap();
    assert!(c.has_real_backends());
    assert_eq!(c.device("sm").unwrap().backend, BackendKind::Evdev);
    assert_eq!(BackendKind::Evdev.to_string(), "evdev");
    let e = c.operator_input[0]
        .get_ref()
        .evdev_config()
        .unwrap()
        .unwrap();
    assert_eq!(
        e,
        EvdevConfig {
            name: "sm".into(),
            ..EvdevConfig::default()
        }
    );
    assert_eq!(e.path, std::path::PathBuf::from(DEFAULT_PATH));

    let c = parse(
        &operator_input(
            "stick",
            r#"{ kind = "evdev", path = "/dev/input/event7", device = "joystick", deadband = 0.1, scale = 2.0, axes = { vz = { code = 2, invert = true }, wz = { code = 5, scale = 0.5 } }, unmapped = ["vy"], buttons = [288], rel_full_scale = 100.0, rel_hold = 0.1, max_age = 0.0, reopen_interval = 1.0, grab = false }"#,
        ),
        "test.toml",
    )
    .unwrap();
    let e = c.operator_input[0]
        .get_ref()
        .evdev_config()
        .unwrap()
        .unwrap();
    let b = |code, invert, scale| AxisBinding {
        code,
        invert,
        deadband: 0.1,
        scale,
    };
    assert_eq!(
        e,
        EvdevConfig {
            name: "stick".into(),
            path: "/dev/input/event7".into(),
            axes: AxisMap([
                Some(b(code::X, false, 2.0)),
                None,
                Some(b(code::Z, true, 2.0)),
                None,
                None,
                Some(b(code::RZ, false, 0.5)),
            ]),
            buttons: vec![code::BTN_TRIGGER],
            rel_full_scale: 100.0,
            rel_hold: Duration::from_millis(100),
            max_age: None,
            reopen_interval: Duration::from_secs(1),
            grab: false,
        }
    );
    // The joystick's own buttons by default.
    let c = parse(
        &operator_input("stick", r#"{ kind = "evdev", device = "joystick" }"#),
        "test.toml",
    )
    .unwrap();
    let e = c.operator_input[0]
        .get_ref()
        .evdev_config()
        .unwrap()
        .unwrap();
    assert_eq!(e.buttons, [code::BTN_TRIGGER, code::BTN_THUMB]);
    assert_eq!(e.axes, AxisMap::joystick());
}

#[test]
fn evdev_operator_input_errors_name_the_field() {
    let many: Vec<String> = (0..33).map(|k| (0x100 + k).to_string()).collect();
    let many = format!(r#"{{ kind = "evdev", buttons = [{}] }}"#, many.join(", "));
    for (backend, field) in [
        (
            r#"{ kind = "evdev", deadband = 1.5 }"#,
            "`deadband` = 1.5 must be in [0, 1)",
        ),
        (r#"{ kind = "evdev", deadband = -0.1 }"#, "`deadband`"),
        (r#"{ kind = "evdev", scale = 0.0 }"#, "`scale`"),
        (
            r#"{ kind = "evdev", rel_full_scale = inf }"#,
            "`rel_full_scale`",
        ),
        (r#"{ kind = "evdev", rel_hold = 0.0 }"#, "`rel_hold`"),
        (r#"{ kind = "evdev", max_age = 7200.0 }"#, "`max_age`"),
        (r#"{ kind = "evdev", path = " " }"#, "`path`"),
        (
            r#"{ kind = "evdev", axes = { vq = { code = 1 } } }"#,
            "unknown component `vq`",
        ),
        (
            r#"{ kind = "evdev", axes = { vx = { code = 0, deadband = 2.0 } } }"#,
            "`axes.vx.deadband` = 2 must be in [0, 1)",
        ),
        (
            r#"{ kind = "evdev", unmapped = ["vx", "vy", "vz", "wx", "wy", "wz"] }"#,
            "`axes`: no command component",
        ),
        (
            r#"{ kind = "evdev", axes = { vx = { code = 0 } }, unmapped = ["vx"] }"#,
            "`vx` is both",
        ),
        (many.as_str(), "`buttons`: 33 buttons"),
    ] {
        let e = err(&operator_input("sm", backend));
        assert_at(&e, ConfigErrorKind::InvalidValue, oi_line(), 11);
        let m = e.to_string();
        assert!(
            m.contains("operator_input `sm`: evdev backend") && m.contains(field),
            "{field}: {m}"
        );
    }
    let e = err(&operator_input(
        "sm",
        r#"{ kind = "evdev", device = "wiimote" }"#,
    ));
    assert_eq!(e.kind(), ConfigErrorKind::UnknownVariant, "{e}");
    let e = err(&operator_input(
        "sm",
        r#"{ kind = "evdev", dedband = 0.1 }"#,
    ));
    assert_eq!(e.kind(), ConfigErrorKind::UnknownField, "{e}");
    // Faults go to simulated devices only.
    let text = operator_input("sm", r#"{ kind = "evdev" }"#)
        + "[[fault]]\ndevice = \"sm\"\nkind = \"disconnect\"\n";
    let e = err(&text);
    assert!(
        e.to_string()
            .contains("only be injected into simulated devices"),
        "{e}"
    );
}

#[test]
fn the_shipped_operator_inputs() {
    let c = parse(SIM_CELL, "config/sim-cell.toml").unwrap();
    let o = c.operator_input[0].get_ref();
    assert_eq!(o.name(), "master");
    assert_eq!(
        *o.backend.get_ref(),
        OperatorInputBackend::Sim(SimOperatorInputParams::default())
    );
    let c = parse(REAL_CELL, "config/example-real-cell.toml").unwrap();
    let e = c.operator_input[0]
        .get_ref()
        .evdev_config()
        .unwrap()
        .unwrap();
    assert_eq!(
        e,
        hotcell_drivers::evdev::EvdevConfig {
            name: "spacemouse".into(),
            ..hotcell_drivers::evdev::EvdevConfig::default()
        }
    );
}

#[test]
fn a_cobot_operator_input_needs_the_cobot_and_names_its_fields() {
    use core::time::Duration;

    use hotcell_controllers::cobot::master::CobotMasterConfig;

    // Without a [cobot] (the base cell has none).
    let e = err(&operator_input("hand", r#"{ kind = "cobot" }"#));
    assert_at(&e, ConfigErrorKind::UnknownReference, oi_line(), 11);
    assert!(e.to_string().contains("needs a [cobot]"), "{e}");
    // On the reference cell: the fields over the defaults, listed with the
    // cobot's backend.
    let with = |backend: &str| {
        format!("{SIM_CELL}\n[[operator_input]]\nname = \"hand\"\nbackend = {backend}\n")
    };
    let c = parse(
        &with(r#"{ kind = "cobot", linear_full_scale = 0.2, deadband = 0.1, max_period = 0.01 }"#),
        "test.toml",
    )
    .unwrap();
    let d = c.device("hand").unwrap();
    assert_eq!(
        (d.class, d.backend),
        (DeviceClass::OperatorInput, BackendKind::Sim)
    );
    let o = c.operator_input.last().unwrap().get_ref();
    assert_eq!(
        o.cobot_master_config().unwrap(),
        Some(CobotMasterConfig {
            linear_full_scale: 0.2,
            deadband: 0.1,
            max_period: Duration::from_millis(10),
            ..CobotMasterConfig::default()
        })
    );
    assert_eq!(
        c.operator_input[0].get_ref().cobot_master_config().unwrap(),
        None
    );
    for (backend, field) in [
        (r#"{ kind = "cobot", deadband = 1.0 }"#, "`master.deadband`"),
        (r#"{ kind = "cobot", deadband = -0.5 }"#, "`deadband`"),
        (
            r#"{ kind = "cobot", linear_full_scale = 0.0 }"#,
            "`linear_full_scale`",
        ),
        (
            r#"{ kind = "cobot", angular_full_scale = nan }"#,
            "`angular_full_scale`",
        ),
        (r#"{ kind = "cobot", max_period = 0.0 }"#, "`max_period`"),
        (r#"{ kind = "cobot", max_period = 1e300 }"#, "`max_period`"),
    ] {
        let e = err(&with(backend));
        assert_eq!(e.kind(), ConfigErrorKind::InvalidValue, "{e}");
        let m = e.to_string();
        assert!(
            m.contains("operator_input `hand`: cobot backend") && m.contains(field),
            "{m}"
        );
    }
    let e = err(&with(r#"{ kind = "cobot", rate = 1.0 }"#));
    assert_eq!(e.kind(), ConfigErrorKind::UnknownField, "{e}");
    // The cobot is the master of one input at most.
    let two = with(r#"{ kind = "cobot" }"#)
        + "[[operator_input]]\nname = \"hand2\"\nbackend = { kind = \"cobot\" }\n";
    let e = err(&two);
    assert!(e.to_string().contains("already the master"), "{e}");
    // Without a handle sensor.
    let no_handle = with(r#"{ kind = "cobot" }"#)
        .replace("measures = \"cobot-handle\"", "measures = \"unloaded\"");
    assert_ne!(no_handle, with(r#"{ kind = "cobot" }"#));
    let e = err(&no_handle);
    assert!(e.to_string().contains("cobot-handle"), "{e}");
}

#[test]
fn the_recording_section_parses_with_defaults_and_is_optional() {
    let c = parse(BASE, "test.toml").unwrap();
    assert!(c.recording.is_none(), "absent: no recording policy");
    let c = parse(
        &with_extra("[recording]\ndirectory = \"/var/lib/hotcell/recordings\"\n"),
        "test.toml",
    )
    .unwrap();
    let r = c.recording.as_ref().unwrap().get_ref();
    assert_eq!(
        r.directory(),
        std::path::PathBuf::from("/var/lib/hotcell/recordings")
    );
    assert_eq!(*r.keep.get_ref(), DEFAULT_RECORDING_KEEP);
    assert_eq!(r.compression, RecordingCompression::Zstd);
    assert!(r.enabled);
    let c = parse(
        &with_extra(
            "[recording]\ndirectory = \"rec\"\nkeep = 0\ncompression = \"none\"\nenabled = false\n",
        ),
        "test.toml",
    )
    .unwrap();
    let r = c.recording.as_ref().unwrap().get_ref();
    assert_eq!(r.directory(), std::path::PathBuf::from("rec"));
    assert_eq!(*r.keep.get_ref(), 0);
    assert_eq!(
        hotcell_runtime::record::Compression::from(r.compression),
        hotcell_runtime::record::Compression::None
    );
    assert!(!r.enabled);
}

#[test]
fn recording_errors_name_the_key() {
    // BASE has 29 lines; the blank line of `with_extra` is 30, `[recording]` 31.
    let rec = |body: &str| with_extra(&format!("[recording]\n{body}\n"));
    let e = err(&rec("keep = 3"));
    assert_at(&e, ConfigErrorKind::MissingField, 31, 1);
    assert!(
        e.to_string()
            .contains("missing field `directory` in [recording]"),
        "{e}"
    );
    let e = err(&rec("directory = \"d\"\ncompression = \"lz4\""));
    assert_at(&e, ConfigErrorKind::UnknownVariant, 33, 15);
    assert!(
        e.to_string()
            .contains("unknown compression `lz4` for [recording], expected one of: none, zstd"),
        "{e}"
    );
    let e = err(&rec("directory = \"d\"\nkeep = -1"));
    assert_at(&e, ConfigErrorKind::InvalidValue, 33, 8);
    assert!(e.to_string().contains("`keep` of [recording]"), "{e}");
    let e = err(&rec("directory = \"d\"\nkeep = \"all\""));
    assert_at(&e, ConfigErrorKind::InvalidType, 33, 8);
    assert!(e.to_string().contains("`keep` of [recording]"), "{e}");
    let e = err(&rec("directory = \"d\"\nenabled = \"yes\""));
    assert_at(&e, ConfigErrorKind::InvalidType, 33, 11);
    assert!(e.to_string().contains("`enabled` of [recording]"), "{e}");
    let e = err(&rec("directory = \"  \""));
    assert_at(&e, ConfigErrorKind::InvalidValue, 32, 13);
    assert!(e.to_string().contains("[recording]: `directory`"), "{e}");
    let e = err(&rec("directory = \"d\"\nkept = 3"));
    assert_at(&e, ConfigErrorKind::UnknownField, 33, 1);
    assert!(
        e.to_string().contains(
            "unknown field `kept` in [recording], expected one of: directory, keep, compression, enabled"
        ),
        "{e}"
    );
}
