//! The `hotcell` program's commands, run as a user would.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::path::PathBuf;
use std::process::{Command, Output};

#[path = "support/emulator.rs"]
mod emulator;
#[path = "support/output.rs"]
mod output;

use emulator::Emulator;
use output::text;

fn hotcell(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

fn temp_config(name: &str, extra: &str) -> PathBuf {
    let base =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim-cell.toml"))
            .unwrap();
    let dir = std::env::temp_dir().join(format!("hotcell-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, format!("{base}\n{extra}\n")).unwrap();
    p
}

#[test]
fn selftest_of_the_simulated_cell_passes() {
    let o = hotcell(&["selftest", "config/sim-cell.toml"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("selftest: all 26 devices passed"), "{t}");
    let line = t.lines().find(|l| l.starts_with("master ")).unwrap();
    assert!(
        line.contains("operator-input") && line.contains("pass"),
        "{line}"
    );
}

#[test]
fn selftest_reads_a_cobot_master() {
    let p = temp_config(
        "cobot-master.toml",
        "[[operator_input]]\nname = \"hand\"\nbackend = { kind = \"cobot\" }\n",
    );
    let o = hotcell(&["selftest", p.to_str().unwrap()]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("selftest: all 27 devices passed"), "{t}");
    let line = t.lines().find(|l| l.starts_with("hand ")).unwrap();
    assert!(line.contains("pass") && line.contains("20 reads"), "{line}");
    // `devices` lists it with the cobot's health.
    let o = hotcell(&["devices", p.to_str().unwrap()]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    let line = t.lines().find(|l| l.starts_with("hand ")).unwrap();
    assert!(
        line.contains("operator-input") && line.ends_with(" ok"),
        "{line}"
    );
}

#[test]
fn selftest_with_an_injected_fault_fails_and_names_the_device() {
    let p = temp_config(
        "fault.toml",
        "[[fault]]\ndevice = \"sl-tool-camera\"\nkind = \"timeout\"\nat = 0.0\n",
    );
    let o = hotcell(&["selftest", p.to_str().unwrap()]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(t.contains("FAILED: sl-tool-camera"), "{t}");
    let line = t.lines().find(|l| l.starts_with("sl-tool-camera")).unwrap();
    assert!(line.contains("FAIL") && line.contains("timeout"), "{line}");
}

#[test]
fn check_and_devices() {
    let o = hotcell(&["check", "config/sim-cell.toml"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("ok: sim-cell: 26 devices"));
    let o = hotcell(&["check", "config/example-real-cell.toml"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("ok: example-real-cell: 26 devices (21 with real backends"),
        "{}",
        text(&o)
    );
    let o = hotcell(&["devices", "config/sim-cell.toml"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert_eq!(t.lines().filter(|l| l.ends_with(" ok")).count(), 26, "{t}");
    let master = t.lines().find(|l| l.starts_with("master ")).unwrap();
    assert!(
        master.contains("operator-input") && master.contains(" sim "),
        "{master}"
    );
    let o = hotcell(&["devices", "config/example-real-cell.toml"]);
    let t = text(&o);
    let sm = t.lines().find(|l| l.starts_with("spacemouse ")).unwrap();
    assert!(
        sm.contains("operator-input") && sm.contains("evdev"),
        "{sm}"
    );
}

#[test]
fn a_faulted_operator_input_shows_in_devices_and_a_bad_one_names_its_field() {
    let p = temp_config(
        "master-fault.toml",
        "[[fault]]\ndevice = \"master\"\nkind = \"disconnect\"\nat = 0.0\n",
    );
    let o = hotcell(&["devices", p.to_str().unwrap()]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    let master = t.lines().find(|l| l.starts_with("master ")).unwrap();
    assert!(master.ends_with("disconnected"), "{master}");
    let p = temp_config(
        "master-bad.toml",
        "[[operator_input]]\nname = \"stick\"\nbackend = { kind = \"evdev\", device = \"joystick\", deadband = 1.5 }\n",
    );
    let o = hotcell(&["check", p.to_str().unwrap()]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(
        t.contains("operator_input `stick`: evdev backend") && t.contains("deadband"),
        "{t}"
    );
}

#[test]
fn a_bad_config_names_file_line_and_column() {
    let p = temp_config("dup.toml", "[[pan_tilt]]\nname = \"sl-base-pt\"\n");
    let o = hotcell(&["check", p.to_str().unwrap()]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    let needle = format!("{}:", p.display());
    assert!(t.contains(&needle), "{t}");
    let o = hotcell(&["selftest", "does-not-exist.toml"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
}

#[test]
fn devices_of_a_real_cell_are_listed_not_opened() {
    let o = hotcell(&["devices", "config/example-real-cell.toml"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    let line = |name: &str| {
        t.lines()
            .find(|l| l.starts_with(&format!("{name} ")))
            .unwrap_or_else(|| panic!("{name} missing: {t}"))
            .to_owned()
    };
    for (name, backend) in [
        ("sl-base-pt", "ptu-flir"),
        ("arm-wrist-ft", "netft"),
        ("cobot-handle-ft", "netft"),
    ] {
        let l = line(name);
        assert!(l.contains(backend), "{l}");
        assert!(
            l.ends_with("not opened (real backend: `hotcell selftest` and `hotcell run` open it)"),
            "{l}"
        );
    }
    assert!(line("sl-wrist-pt").contains(" sim "), "{t}");
    // The self-test opens the devices: none of the hardware is here, so
    // the real ones fail by name (the simulated ones pass).
    let o = hotcell(&["selftest", "config/example-real-cell.toml"]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    let l = t.lines().find(|r| r.starts_with("arm-j1 ")).unwrap();
    assert!(l.contains("FAIL") && l.contains("can-arm"), "{l}");
    let l = t.lines().find(|r| r.starts_with("sl-wrist-pt ")).unwrap();
    assert!(l.contains("pass"), "{l}");
}

#[test]
fn emulate_netft_streams_to_the_real_driver() {
    use hotcell_drivers::netft::{NetFt, NetFtConfig};
    use hotcell_hal::force::{ForceSensor as _, ForceSensorBias as _};

    let emu = Emulator::spawn(&["emulate", "netft", "--bind", "127.0.0.1:0"]);
    let addr = emu.after("netft: ").parse().unwrap();
    let mut ft = NetFt::open(NetFtConfig {
        address: addr,
        timeout: std::time::Duration::from_secs(2),
        ..NetFtConfig::default()
    })
    .unwrap();
    let first = ft.read().unwrap();
    std::thread::sleep(std::time::Duration::from_millis(20));
    let later = ft.read().unwrap();
    // Real time at 1 kHz: about 20 samples later, never an old one.
    assert!(later.sequence >= first.sequence + 10, "{first:?} {later:?}");
    assert!(later.wrench.is_finite());
    ft.tare().unwrap();
    std::thread::sleep(std::time::Duration::from_millis(20));
    assert!(ft.read().unwrap().wrench.force.norm() < 0.5);
}

#[test]
fn emulate_ptu_flir_serves_a_pty_to_the_real_driver() {
    use hotcell_drivers::ptu::{FlirPtu, FlirPtuConfig};
    use hotcell_hal::pantilt::{PanTilt as _, PanTiltPair};

    let emu = Emulator::spawn(&["emulate", "ptu-flir"]);
    let path = emu
        .first_line
        .strip_prefix("pty: ")
        .unwrap_or_else(|| panic!("{}", emu.first_line))
        .to_owned();
    let config = FlirPtuConfig {
        reply_timeout: std::time::Duration::from_secs(2),
        ..FlirPtuConfig::default()
    };
    let mut ptu = FlirPtu::open_serial(&path, 9600, config).unwrap();
    let target = PanTiltPair::new(0.2, -0.1);
    ptu.move_to(target).unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    loop {
        let s = ptu.state().unwrap();
        if s.settled {
            assert!((s.position.pan - 0.2).abs() < 1e-3, "{s:?}");
            assert!((s.position.tilt + 0.1).abs() < 1e-3, "{s:?}");
            break;
        }
        assert!(std::time::Instant::now() < deadline, "never settled: {s:?}");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

#[test]
fn emulate_pelco_d_serves_a_pty_to_the_real_driver() {
    use hotcell_drivers::pelco::{PelcoConfig, PelcoD};
    use hotcell_hal::Bounds;
    use hotcell_hal::pantilt::{PanTilt as _, PanTiltLimits, PanTiltPair};

    let emu = Emulator::spawn(&["emulate", "pelco-d", "--address", "9"]);
    let path = emu
        .first_line
        .strip_prefix("pty: ")
        .unwrap_or_else(|| panic!("{}", emu.first_line))
        .to_owned();
    let config = PelcoConfig {
        address: 9,
        limits: PanTiltLimits {
            pan: Bounds::try_new(-2.9, 2.9).unwrap(),
            tilt: Bounds::try_new(-0.5, 1.5).unwrap(),
            max_speed: PanTiltPair::new(1.0, 1.0),
            max_acceleration: PanTiltPair::new(4.0, 4.0),
        },
        reply_timeout: std::time::Duration::from_secs(2),
        ..PelcoConfig::default()
    };
    let mut d = PelcoD::open_serial(&path, 9600, config).unwrap();
    let target = PanTiltPair::new(0.2, -0.1);
    d.move_to(target).unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    loop {
        let s = d.state().unwrap();
        if s.settled {
            assert!((s.position.pan - 0.2).abs() < 1e-3, "{s:?}");
            assert!((s.position.tilt + 0.1).abs() < 1e-3, "{s:?}");
            break;
        }
        assert!(std::time::Instant::now() < deadline, "never settled: {s:?}");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

#[test]
fn camera_grab_of_a_missing_device_names_it_and_exits_1() {
    let out = std::env::temp_dir().join(format!("hotcell-cli-grab-{}.png", std::process::id()));
    let o = hotcell(&[
        "camera",
        "grab",
        "/dev/hotcell/camera-nowhere",
        out.to_str().unwrap(),
    ]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(
        t.contains("/dev/hotcell/camera-nowhere: not present (disconnected)"),
        "{t}"
    );
    assert!(!out.exists());
    // A node that is not a V4L2 device is refused, naming it.
    let o = hotcell(&["camera", "grab", "/dev/null", out.to_str().unwrap()]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(t.contains("/dev/null"), "{t}");
}

#[test]
fn camera_grab_with_a_bad_format_is_a_usage_error() {
    let o = hotcell(&[
        "camera",
        "grab",
        "/dev/video0",
        "out.png",
        "--format",
        "NV12",
    ]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(
        t.contains("`NV12` is not one of GREY, Y16, YUYV, RGB3, MJPG"),
        "{t}"
    );
}

#[test]
fn camera_list_reports_the_devices_or_that_there_are_none() {
    let o = hotcell(&["camera", "list"]);
    let t = text(&o);
    let has_nodes = std::fs::read_dir("/dev")
        .unwrap()
        .filter_map(Result::ok)
        .any(|e| e.file_name().to_string_lossy().starts_with("video"));
    if has_nodes {
        // Each listed device says its driver and formats like v4l2-ctl.
        assert!(t.contains("[driver: ") || t.contains("error: "), "{t}");
    } else {
        assert_eq!(o.status.code(), Some(1), "{t}");
        assert!(t.contains("no V4L2 capture devices"), "{t}");
    }
}

fn demo_metrics(out: &std::path::Path) -> (String, Output) {
    let o = hotcell(&["demo", "--out", out.to_str().unwrap(), "--seed", "1"]);
    let metrics = std::fs::read_to_string(out.join("metrics.json")).unwrap_or_default();
    (metrics, o)
}

#[test]
fn demo_writes_metrics_and_report_deterministically() {
    let base = std::env::temp_dir().join(format!("hotcell-cli-demo-{}", std::process::id()));
    let (a, o) = demo_metrics(&base.join("a"));
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("metrics: ") && t.contains("report: "), "{t}");
    let (b, o2) = demo_metrics(&base.join("b"));
    assert!(o2.status.success(), "{}", text(&o2));
    assert_eq!(a, b, "same seed, different metrics.json");

    let m: serde_json::Value = serde_json::from_str(&a).unwrap();
    let tc = &m["telecollaboration"];
    let num = |v: &serde_json::Value, k: &str| {
        v[k].as_f64()
            .unwrap_or_else(|| panic!("{k} missing in {v}"))
    };
    // Done-when 2: ≈ 0.5 N; the band ±20 % (0.4–0.6 N) is the tremor's
    // spread between seeds with margin, and "about 0.5 N" in the paper's
    // own words.
    let f = num(tc, "sphere_tangential_force_mean_n");
    assert!((0.4..=0.6).contains(&f), "{f}");
    let md = num(tc, "sphere_mass_force_n") + num(tc, "sphere_damping_force_n");
    assert!(md > 0.0 && md < f, "{md} of {f}");
    assert!(num(tc, "sphere_normal_dev_max_um") <= 25.0);
    // Done-when 3: within ε_f and α, never outside tunnel or cone.
    assert!(num(tc, "approach_final_pos_err_mm") <= num(tc, "approach_eps_f_mm"));
    assert!(num(tc, "approach_final_ang_err_deg") <= num(tc, "approach_alpha_deg"));
    assert_eq!(tc["fixture_violations"].as_u64(), Some(0), "{tc}");
    let free = &tc["free_mode"];
    for k in [
        "approach_final_pos_err_mm",
        "approach_final_ang_err_deg",
        "approach_path_length_mm",
    ] {
        assert!(num(free, k).is_finite(), "{k}");
    }
    assert!(free["fixture_violations"].as_u64().is_some());
    let report = std::fs::read_to_string(base.join("a/report.md")).unwrap();
    assert!(report.contains("sphere_force.svg") && report.contains("approach.svg"));
    for svg in ["sphere_force.svg", "approach.svg"] {
        let s = std::fs::read_to_string(base.join("a").join(svg)).unwrap();
        assert!(s.starts_with("<svg") && s.contains("<polyline"), "{svg}");
    }

    // The behaviour activation and state timelines: a lane per schema in
    // each, linked from the report; escape (schema and state) and the
    // dropout hold show in the faults run's.
    let lane = |svg: &str, id: &str| -> Option<usize> {
        let start = svg.find(&format!("<g data-lane=\"{id}\">"))?;
        let end = start + svg[start..].find("</g>")?;
        Some(svg[start..end].matches("<rect").count())
    };
    let mut timelines = std::collections::BTreeMap::new();
    for name in [
        "teleauto_timeline.svg",
        "teleauto_faults_timeline.svg",
        "manual_timeline.svg",
    ] {
        assert!(report.contains(name), "{name} not in the report");
        let s = std::fs::read_to_string(base.join("a").join(name)).unwrap();
        assert!(
            s.starts_with("<svg") && s.trim_end().ends_with("</svg>"),
            "{name}"
        );
        for id in [
            "teleoperation",
            "move_forward",
            "stay_on_path",
            "align_tool",
            "tool_offset",
            "escape",
            "state:move_to_goal",
            "state:apply_tool",
            "state:escape",
            "hold:dropout",
        ] {
            assert!(lane(&s, id).is_some(), "{name}: no lane {id}");
        }
        timelines.insert(name, s);
    }
    let faults = &timelines["teleauto_faults_timeline.svg"];
    for id in ["escape", "state:escape", "hold:dropout", "move_forward"] {
        assert!(lane(faults, id) > Some(0), "faults timeline: {id} never on");
    }
    let manual = &timelines["manual_timeline.svg"];
    assert!(lane(manual, "teleoperation") > Some(0));
    assert_eq!(lane(manual, "move_forward"), Some(0));
    assert!(lane(manual, "state:manual") > Some(0));

    // Simulated time per phase in metrics.json; wall time beside it.
    for phase in ["telecollaboration", "teleautonomy"] {
        assert!(num(&m["simulated_s"], phase) > 0.0, "{phase}");
    }
    let timing: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(base.join("a/timing.json")).unwrap())
            .unwrap();
    let phases = timing["phases"].as_array().unwrap();
    for name in [
        "telecollaboration",
        "teleautonomy",
        "teleautonomy.teleautonomy",
    ] {
        let p = phases.iter().find(|p| p["name"] == name).unwrap();
        let (sim, wall, rtf) = (
            num(p, "simulated_s"),
            num(p, "wall_s"),
            num(p, "real_time_factor"),
        );
        assert!(sim > 0.0 && wall > 0.0, "{p}");
        assert!((rtf - sim / wall).abs() <= 1e-9 * rtf, "{p}");
    }
    assert!(t.contains("timing: teleautonomy: simulated "), "{t}");
    let _ = std::fs::remove_dir_all(&base);
}

/// Runs `hotcell measure CONFIG --json` and checks the pipe against the
/// configured one (axis through `point` along `dir`, radius `radius`; the
/// arm's base is the world in these configs) within 3σ of the σ it
/// reports.
fn check_measurement(
    config: &str,
    out: &std::path::Path,
    point: nalgebra::Point3<f64>,
    dir: nalgebra::Vector3<f64>,
    radius: f64,
) {
    let o = hotcell(&["measure", config, "--json", "--out", out.to_str().unwrap()]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let f = |k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} in {t}"));
    let vec3 = |k: &str| {
        let a: Vec<f64> = v[k]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        nalgebra::Vector3::new(a[0], a[1], a[2])
    };
    let (r, sr) = (f("radius_m"), f("radius_sigma_m"));
    let p = vec3("axis_point_m");
    let d = vec3("axis_dir");
    let (sp, sd) = (f("axis_point_sigma_m"), f("axis_dir_sigma_rad"));
    // The σ reported is the whole error's: the fit's and the chain's (the
    // pan/tilt encoders' quantisation through the head's kinematics).
    let dir = dir.normalize();
    let off = p - point.coords;
    let across = (off - dir * off.dot(&dir)).norm();
    let angle = d.dot(&dir).abs().clamp(0.0, 1.0).acos();
    println!(
        "{config}: r = {r:.5} ± {sr:.5} m ({:+.2}σ), axis {:.2e} m off (σ {sp:.1e}), {angle:.2e} rad (σ {sd:.1e}), {} points",
        (r - radius) / sr,
        across,
        v["points_used"]
    );
    assert!((d.norm() - 1.0).abs() < 1e-9);
    assert!((r - radius).abs() <= 3.0 * sr, "radius {r} ± {sr}");
    assert!(across <= 3.0 * sp, "axis off by {across} m (σ {sp})");
    assert!(angle <= 3.0 * sd, "axis tilted by {angle} rad (σ {sd})");
    // The scan's view of the thinner, turned pipe triangulates ≈ 110 dots
    // (the aimed view of the reference pipe ≈ 190); the fit's σ carries the
    // count, the bound only refuses a starved fit.
    assert!(v["points_used"].as_u64().unwrap() >= 60, "{t}");
    for k in ["grid_image", "range_image", "range_csv"] {
        let path = std::path::PathBuf::from(v[k].as_str().unwrap());
        assert!(std::fs::metadata(&path).unwrap().len() > 1000, "{k}");
    }
}

#[test]
fn measure_reports_the_configured_pipe_in_the_base_frame() {
    let out = std::env::temp_dir().join(format!("hotcell-measure-{}", std::process::id()));
    // config/sim-cell.toml: axis along world y through (0.65, 0, 0.35),
    // r = 0.15 m.
    check_measurement(
        "config/sim-cell.toml",
        &out,
        nalgebra::Point3::new(0.65, 0.0, 0.35),
        nalgebra::Vector3::y(),
        0.15,
    );
    // The pipe moved, turned and thinner: the command aims at the config's
    // pipe, not at a remembered one.
    let base =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim-cell.toml"))
            .unwrap();
    let nominal = "radius = 0.15\nhalf_length = 1.0\npose = { xyz = [0.65, 0.0, 0.35], rpy = [1.5707963267948966, 0.0, 0.0] }";
    assert!(base.contains(nominal));
    let moved = base.replace(
        nominal,
        "radius = 0.12\nhalf_length = 1.0\npose = { xyz = [0.6, 0.15, 0.3], rpy = [1.5707963267948966, 0.0, 0.3] }",
    );
    let dir = std::env::temp_dir().join(format!("hotcell-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let moved_path = dir.join("moved-pipe.toml");
    std::fs::write(&moved_path, moved).unwrap();
    // Shape z is Rz(0.3)·Rx(π/2)·z = Rz(0.3)·(0, −1, 0).
    let (s, c) = 0.3f64.sin_cos();
    check_measurement(
        moved_path.to_str().unwrap(),
        &out,
        nalgebra::Point3::new(0.6, 0.15, 0.3),
        nalgebra::Vector3::new(s, -c, 0.0),
        0.12,
    );
    // The text form names the sensor and the frame; an unknown sensor is
    // refused with the list of the cell's.
    let o = hotcell(&["measure", "--out", out.to_str().unwrap()]);
    let t = text(&o);
    assert!(
        o.status.success() && t.contains("measured by `sl-base`") && t.contains("base of arm"),
        "{t}"
    );
    let o = hotcell(&[
        "measure",
        "--sensor",
        "nope",
        "--out",
        out.to_str().unwrap(),
    ]);
    let t = text(&o);
    assert!(
        !o.status.success() && t.contains("no sensor `nope`") && t.contains("sl-wrist"),
        "{t}"
    );
}

/// `check` prints each CAN bus's cyclic load and refuses a bus whose
/// cyclic traffic cannot fit: the example cell at a 1 ms SYNC.
#[test]
fn check_refuses_an_overloaded_can_bus() {
    let o = hotcell(&["check", "config/example-real-cell.toml"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(
        t.contains("bus SocketCAN interface `can-cobot` at 1000 kbit/s"),
        "{t}"
    );
    assert!(t.contains("% of the bitrate"), "{t}");
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let example = std::fs::read_to_string(root.join("config/example-real-cell.toml")).unwrap();
    assert!(example.contains("sync_period = 0.005"));
    // In target/, so the config's `../can/eds/…` paths still resolve.
    let path = root.join(format!("target/overloaded-{}.toml", std::process::id()));
    std::fs::write(
        &path,
        example.replace("sync_period = 0.005", "sync_period = 0.001"),
    )
    .unwrap();
    let o = hotcell(&["check", path.to_str().unwrap()]);
    let _ = std::fs::remove_file(&path);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(t.contains("the cyclic traffic does not fit"), "{t}");
    assert!(t.contains("can-cobot"), "{t}");
}
