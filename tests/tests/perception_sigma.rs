//! Whether perception's reported uncertainty is the actual error: the pipe
//! of the reference cell (config/sim-cell.toml, Ø 0.30 m), measured over 60
//! seeds of the simulator's pixel noise, each error divided by the σ the
//! measurement reported for it, twice: where the config puts the pipe
//! (partly across the view, its far silhouette seen at grazing incidence)
//! and at the `sl-base` sensor's planned stand-off.
//! When the reported σ is right, each normalised error has unit RMS; the
//! window [0.7, 1.4] is what 60 seeds allow (the RMS of 60 unit normals
//! lies within ±0.2 of 1 at about 2.2σ) plus a margin for the noise
//! model's approximations.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use core::time::Duration;

use hotcell::cell::{SimCellHandle, build_sim};
use hotcell::config;
use hotcell::measure::aim_and_measure_pipe;
use hotcell_controllers::perception::cylinder::Cylinder;
use hotcell_controllers::perception::{Perception, PerceptionConfig};
use hotcell_hal::camera::{Camera, CameraCalibration};
use hotcell_hal::projector::Projector;
use hotcell_sim::scene::Shape;
use hotcell_tests::config_path;
use nalgebra::{Isometry3, Matrix3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

const CAMERA: &str = "sl-base-camera";
const PROJECTOR: &str = "sl-base-projector";

/// The reference pipe's scene pose in config/sim-cell.toml.
const NOMINAL_POSE: &str =
    "pose = { xyz = [0.65, 0.0, 0.35], rpy = [1.5707963267948966, 0.0, 0.0] }";

/// The reference pipe moved by a few centimetres and turned by a few
/// degrees about the vertical, from `seed` (a fixed hash, uniform in
/// ±3 cm, ±5 cm, ±2 cm along x, y, z and ±0.05 rad): the sensor's aim, and
/// with it the encoders' quantisation error, differs from seed to seed.
fn jittered_pose(seed: u64) -> String {
    let mut h = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD1B5_4A32_D192_ED03;
    let mut next = || {
        h ^= h >> 31;
        h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h ^= h >> 29;
        (h >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    let (dx, dy, dz, yaw) = (0.03 * next(), 0.05 * next(), 0.02 * next(), 0.05 * next());
    format!(
        "pose = {{ xyz = [{}, {}, {}], rpy = [1.5707963267948966, 0.0, {}] }}",
        0.65 + dx,
        dy,
        0.35 + dz,
        yaw
    )
}

fn cell(seed: u64) -> (config::CellConfig, SimCellHandle) {
    cell_with_pipe(seed, NOMINAL_POSE)
}

fn cell_with_pipe(seed: u64, pipe_pose: &str) -> (config::CellConfig, SimCellHandle) {
    let text = std::fs::read_to_string(config_path("sim-cell.toml")).unwrap();
    assert!(text.contains(NOMINAL_POSE));
    let text = text.replace(NOMINAL_POSE, pipe_pose);
    let text: String = text
        .lines()
        .map(|l| {
            if l.trim_start().starts_with("seed") {
                format!("seed = {seed}\n")
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    let cfg = config::parse(&text, "sim-cell.toml").unwrap();
    let handle = build_sim(&cfg).unwrap();
    (cfg, handle)
}

/// Where the pipe is measured.
#[derive(Clone, Copy, Debug)]
enum Pose {
    /// Where config/sim-cell.toml puts it, the sensor aimed at it
    /// (`hotcell measure --aim`); scored through the camera's actual pose
    /// (perception's own error: the chain's uncertainty taken out of the
    /// reported covariance).
    Configured,
    /// Near where config/sim-cell.toml puts it (moved and turned a little
    /// per seed, [`jittered_pose`]), the sensor aimed at it, scored in the
    /// robot base frame against the configured pose: the encoders'
    /// quantisation in base_from_cam is part of the error, and of the
    /// reported covariance.
    Base,
    /// As `Base`, located by the scan (`hotcell measure`): the find
    /// verified, the model fused over the re-centred view and more views
    /// along the axis.
    Scanned,
    /// Where config/sim-cell.toml puts it, seen from the sensor's start
    /// pose (not aimed: the pipe about 1 m deep, its far silhouette at
    /// grazing incidence), the correspondence window centred on it.
    StartView,
    /// Across the view, its front 0.78 m deep (the sensor's planned
    /// stand-off, inside the unambiguous working range of
    /// `CorrespondenceConfig::default`).
    StandOff,
}

/// RMS of err/σ for radius, axis position and axis direction over `trials`
/// seeds.
fn normalised_errors(pose: Pose, trials: u64) -> [f64; 3] {
    let (mut zr2, mut zp2, mut zd2, mut maha_p) = (0.0, 0.0, 0.0, 0.0);
    let (mut er2, mut sr2) = (0.0, 0.0);
    let (mut used, mut triangulated) = (0, 0);
    let mut worst: Vec<(f64, u64)> = Vec::new();
    for seed in 0..trials {
        let (cfg, handle) = if matches!(pose, Pose::Base | Pose::Scanned) {
            cell_with_pipe(1000 + seed, &jittered_pose(seed))
        } else {
            cell(1000 + seed)
        };
        let sim = handle.sim();
        let radius = sim.with_scene(|s| match s.primitive("pipe").unwrap().shape {
            Shape::Cylinder { radius, .. } => radius,
            _ => panic!("the reference pipe is a cylinder"),
        });
        let (m, base_from_pipe, base_from_cam) = match pose {
            // The same, scored against the configured pipe in the robot
            // base frame: nothing of the simulator's truth but the scene.
            Pose::Base | Pose::Scanned => {
                let pm = if matches!(pose, Pose::Base) {
                    aim_and_measure_pipe(&cfg, &handle, Some("sl-base")).unwrap()
                } else {
                    hotcell::measure::measure_pipe(&cfg, &handle, Some("sl-base")).unwrap()
                };
                let base_from_pipe = pm.configured.as_ref().unwrap().base_from_pipe;
                (pm.measurement, base_from_pipe, pm.base_from_cam)
            }
            // `hotcell measure --aim`: the sensor aimed at the configured
            // pipe through its pan/tilt unit, reported in the robot base.
            Pose::Configured => {
                let pm = aim_and_measure_pipe(&cfg, &handle, Some("sl-base")).unwrap();
                // The truth through the camera's actual pose: the chain's
                // own error (joint angles, mount) is not perception's σ.
                let world_from_cam = sim.optical_pose(CAMERA).unwrap();
                let base_from_pipe = pm.base_from_cam
                    * world_from_cam.inverse()
                    * pm.world_from_base
                    * pm.configured.as_ref().unwrap().base_from_pipe;
                // The covariance without the chain's part: perception's own.
                let mut own = pm.measurement;
                let cov = hotcell_controllers::perception::fuse::base_covariance(
                    &own.camera_fit,
                    &pm.base_from_cam,
                    &nalgebra::Matrix6::zeros(),
                    &own.base_from_cylinder,
                );
                let (cp, cd) = hotcell_controllers::perception::fuse::axis_covariances(
                    &own.base_from_cylinder,
                    &cov,
                );
                own.axis_point_covariance = cp;
                own.axis_dir_covariance = cd;
                (own, base_from_pipe, pm.base_from_cam)
            }
            Pose::StandOff | Pose::StartView => {
                let world_from_cam = sim.optical_pose(CAMERA).unwrap();
                let mut pc = PerceptionConfig::default();
                let world_from_pipe = if matches!(pose, Pose::StandOff) {
                    let centre = world_from_cam * Point3::new(0.0, 0.0, 0.78 + radius);
                    let axis = world_from_cam.rotation * Vector3::x();
                    let world_from_pipe = Isometry3::from_parts(
                        Translation3::from(centre.coords),
                        UnitQuaternion::rotation_between(&Vector3::z(), &axis).unwrap(),
                    );
                    sim.with_scene(|s| {
                        s.primitive_mut("pipe").unwrap().world_from_shape = world_from_pipe;
                    });
                    world_from_pipe
                } else {
                    let world_from_pipe =
                        sim.with_scene(|s| s.primitive("pipe").unwrap().world_from_shape);
                    // The default window's width in inverse depth, centred
                    // between the pipe's front and its axis.
                    let axis_depth = (world_from_cam.inverse()
                        * Point3::from(world_from_pipe.translation.vector))
                    .z;
                    let (lo, hi) = pc.correspond.depth_range;
                    let half = 0.5 * (1.0 / lo - 1.0 / hi);
                    let inv = 1.0 / (axis_depth - 0.5 * radius);
                    pc.correspond.depth_range = (1.0 / (inv + half), 1.0 / (inv - half));
                    world_from_pipe
                };
                let mut proj = sim.projector(PROJECTOR).unwrap();
                proj.set_enabled(true).unwrap();
                let pattern = proj.pattern().clone();
                let mut cam = sim.camera(CAMERA).unwrap();
                sim.step(Duration::from_millis(40));
                let k = cam.intrinsics();
                let frame = cam.capture().unwrap().to_owned_frame();
                let cam_from_projector =
                    world_from_cam.inverse() * sim.optical_pose(PROJECTOR).unwrap();
                let m = Perception::new(pc)
                    .measure(
                        &frame.as_frame(),
                        &k,
                        &pattern,
                        &cam_from_projector,
                        &world_from_cam,
                    )
                    .unwrap();
                (m, world_from_pipe, world_from_cam)
            }
        };
        let on_axis = base_from_pipe.translation.vector;
        let axis = base_from_pipe.rotation * Vector3::z();
        used += m.points_used;
        triangulated += m.diagnostics.triangulated;
        // Radius.
        let er = m.radius - radius;
        zr2 += (er / m.radius_sigma).powi(2);
        er2 += er * er;
        sr2 += m.radius_sigma.powi(2);
        // Axis position: the reported point's offset across the true axis.
        let across = Matrix3::identity() - axis * axis.transpose();
        let dp = across * (m.axis_point.coords - on_axis);
        zp2 += dp.norm_squared() / m.axis_point_covariance.trace();
        // The same in the covariance's own metric (rank 2: its pseudo-inverse).
        let pinv = m.axis_point_covariance.pseudo_inverse(1e-18).unwrap();
        maha_p += (dp.transpose() * pinv * dp)[(0, 0)] / 2.0;
        // Axis direction: the angle to the true axis.
        let angle = m.axis_dir.dot(&axis).abs().clamp(0.0, 1.0).acos();
        zd2 += angle * angle / m.axis_dir_covariance.trace();
        // The inliers farthest from the true surface, in their own σ.
        let cam_from_world = base_from_cam.inverse();
        let truth = Cylinder {
            axis_point: cam_from_world * Point3::from(on_axis),
            axis_dir: Unit::new_normalize(cam_from_world.rotation * axis),
            radius,
        };
        let far = m
            .camera_fit
            .inliers
            .iter()
            .map(|&i| {
                let p = &m.points[i];
                let n = truth.normal_at(&p.point);
                let s = (n.transpose() * p.covariance * n)[0].sqrt();
                (
                    truth.residual(&p.point) / s,
                    truth.residual(&p.point),
                    p.point.z,
                )
            })
            .fold((0.0_f64, 0.0, 0.0), |a, b| {
                if b.0.abs() > a.0.abs() { b } else { a }
            });
        println!(
            "  seed {seed}: err r {:+.3} mm ({:+.2}σ), pos {:.2}σ; {} of {} points; worst inlier {:+.1}σ_n ({:+.2} mm, z {:.3} m)",
            er * 1e3,
            er / m.radius_sigma,
            (dp.norm_squared() / m.axis_point_covariance.trace()).sqrt(),
            m.points_used,
            m.diagnostics.triangulated,
            far.0,
            far.1 * 1e3,
            far.2
        );
        worst.push(((er / m.radius_sigma).abs(), seed));
    }
    let n = trials as f64;
    let (zr, zp, zd) = ((zr2 / n).sqrt(), (zp2 / n).sqrt(), (zd2 / n).sqrt());
    worst.sort_by(|a, b| b.0.total_cmp(&a.0));
    println!(
        "{pose:?} pipe, {trials} seeds: RMS of err/σ — radius {zr:.3} (RMS error {:.3} mm, RMS σ {:.3} mm), \
         axis position {zp:.3} (Mahalanobis {:.3}), axis direction {zd:.3}",
        (er2 / n).sqrt() * 1e3,
        (sr2 / n).sqrt() * 1e3,
        (maha_p / n).sqrt()
    );
    println!(
        "  {} of {} points per fit on average; worst radius seeds {:?}",
        used / trials as usize,
        triangulated / trials as usize,
        &worst[..3]
    );
    [zr, zp, zd]
}

fn check(pose: Pose) {
    check_within(pose, 60, (0.7, 1.4));
}

fn check_within(pose: Pose, trials: u64, window: (f64, f64)) {
    let z = normalised_errors(pose, trials);
    for (name, z) in ["radius", "axis position", "axis direction"].iter().zip(z) {
        assert!(
            (window.0..=window.1).contains(&z),
            "{pose:?}: {name}: RMS normalised error {z}"
        );
    }
}

#[test]
fn reported_sigmas_match_the_actual_errors_at_the_configured_pose() {
    check(Pose::Configured);
}

#[test]
fn reported_sigmas_match_the_actual_errors_from_the_start_view() {
    check(Pose::StartView);
}

#[test]
fn reported_sigmas_match_the_actual_errors_at_the_stand_off() {
    check(Pose::StandOff);
}

/// The measurement in the robot base frame, the chain's uncertainty (the
/// pan/tilt encoders' quantisation, σ = count/√12 per axis, through the
/// head's kinematics) in its covariance: over 60 seeds, each with the pipe
/// a little elsewhere (so the aim and its quantisation error differ), the
/// normalised errors have unit RMS within 0.8–1.25.
#[test]
fn reported_sigmas_match_the_actual_errors_in_the_base_frame() {
    check_within(Pose::Base, 60, (0.8, 1.25));
}

/// The scanned model (`hotcell measure`: found, verified, re-centred and
/// fused over five views of four frames each), in the robot base frame,
/// over 40 seeds of the pipe a little elsewhere: radius, axis position and
/// direction errors have unit RMS in their reported σ within 0.8–1.25.
/// The radius is fused to σ ≈ 0.04 mm, where an error common to every
/// view shows: the fit's weights and Jacobians taken at the noisy points
/// once biased every view's radius by ≈ −0.04 mm (an RMS of 1.6 σ); what
/// is left is the background plane's error under spots near the
/// silhouettes, ≈ −0.02 mm (1.1 σ; `InspectionConfig::ambient_frames`
/// removes it).
#[test]
fn reported_sigmas_of_the_scanned_model_in_the_base_frame() {
    check_within(Pose::Scanned, 40, (0.8, 1.25));
}
