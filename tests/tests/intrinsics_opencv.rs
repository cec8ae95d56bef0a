//! Camera intrinsics and distortion calibrated with OpenCV's
//! `calibrateCamera` on a target imaged by the simulated camera: the
//! `sl-base` projector's dots on a flat board held at 12 poses in front of
//! `sl-base-camera` (config/sim-cell.toml), detected by our dot detector.
//! The board's dot positions (the object points, in the board's frame) are
//! where the projector rays meet it, from the simulator's geometry (the
//! target's layout, as a printed target's is known); each detection is
//! labelled with its dot from the image layout alone
//! (`perception::grid::label_grid`: no intrinsics, no pose), and every
//! label is checked against the simulator's ground truth. A view whose grid
//! is cut (by the board's edge or the floor) is refused by the labelling
//! and dropped, as a real calibration drops a view whose target is not
//! found whole; at least 10 of the 12 must remain.
//!
//! The dots cover the image's central ±0.2 rad only (the projector rides
//! with the camera), so the radial terms are weakly determined there: the
//! check is statistical, every estimated parameter within 3σ of OpenCV's
//! own standard deviations of the configured value, and the calibrated
//! model reprojecting the covered region as the true one does.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use core::time::Duration;

use hotcell::cell::{SimCellHandle, build_sim};
use hotcell::config;
use hotcell_controllers::perception::detect::Detector;
use hotcell_controllers::perception::grid::{GridConfig, label_grid};
use hotcell_controllers::perception::{PerceptionConfig, PerceptionError};
use hotcell_hal::camera::{Camera, CameraCalibration, CameraIntrinsics};
use hotcell_hal::projector::Projector;
use hotcell_sim::scene::Shape;
use hotcell_tests::config_path;
use nalgebra::{Isometry3, Point2, Point3, Translation3, Unit, UnitQuaternion, Vector2};
use opencv::calib3d;
use opencv::core::{Mat, MatTraitConst as _, Point2f, Point3f, Size, TermCriteria, Vector};

const CAMERA: &str = "sl-base-camera";
const PROJECTOR: &str = "sl-base-projector";

fn cell() -> SimCellHandle {
    let cfg = config::load(config_path("sim-cell.toml")).unwrap();
    build_sim(&cfg).unwrap()
}

/// One view of the board: object points (board frame, z = 0) and image
/// points.
fn view(
    handle: &SimCellHandle,
    cam_from_board: &Isometry3<f64>,
) -> Option<(Vec<Point3f>, Vec<Point2f>, Vec<f64>)> {
    let sim = handle.sim();
    let world_from_cam = sim.optical_pose(CAMERA).unwrap();
    let world_from_board = world_from_cam * cam_from_board;
    sim.with_scene(|s| {
        let p = s.primitive_mut("pipe").unwrap();
        p.world_from_shape = world_from_board;
        p.shape = Shape::Plane {
            half_size: Some(Vector2::new(0.4, 0.4)),
        };
    });
    let mut proj = sim.projector(PROJECTOR).unwrap();
    proj.set_enabled(true).unwrap();
    let pattern = proj.pattern().clone();
    let mut cam = sim.camera(CAMERA).unwrap();
    sim.step(Duration::from_millis(40));
    let k = cam.intrinsics();
    let frame = cam.capture().unwrap().to_owned_frame();
    let mut det = Detector::new(PerceptionConfig::default().detect);
    let detections: Vec<(Point2<f64>, f64)> = det
        .detect(&frame.as_frame(), &k)
        .unwrap()
        .iter()
        .map(|d| (d.centroid, d.covariance.trace()))
        .collect();
    // Labels from the layout of the detections alone.
    let centroids: Vec<Point2<f64>> = detections.iter().map(|d| d.0).collect();
    let labels = label_grid(
        &centroids,
        pattern.rows(),
        pattern.cols(),
        &GridConfig::default(),
    );
    // A grid the layout does not determine (cut by the board's edge or
    // the floor) is refused, and the view dropped, as a real calibration
    // drops a view whose target is not found whole.
    let labels = match labels {
        Ok(l) => l,
        Err(PerceptionError::GridNotFound { reason }) => {
            println!("  view dropped: {reason}");
            proj.set_enabled(false).unwrap();
            return None;
        }
        Err(e) => panic!("{e}"),
    };
    let world_from_proj = sim.optical_pose(PROJECTOR).unwrap();
    let origin = Point3::from(world_from_proj.translation.vector);
    let cam_origin = Point3::from(world_from_cam.translation.vector);
    let board = sim.with_scene(|s| s.index_of("pipe").unwrap());
    let (mut obj, mut img, mut var) = (Vec::new(), Vec::new(), Vec::new());
    sim.with_scene(|s| {
        for (&(q, v), label) in detections.iter().zip(&labels) {
            let Some(l) = label else { continue };
            let d = pattern.dot(l.row, l.col).unwrap();
            let dir = Unit::new_normalize(world_from_proj.rotation * d.ray.into_inner());
            let hit = s
                .raycast(&origin, &dir, f64::INFINITY)
                .filter(|h| h.primitive == board && s.is_visible(&cam_origin, &h.point))
                .unwrap_or_else(|| {
                    panic!("dot ({}, {}) labelled but not on the board", l.row, l.col)
                });
            // The check (not the labelling) uses the simulator's truth: a
            // wrong label is a whole grid pitch (≥ 25 px) off.
            let px = k.project(&(world_from_cam.inverse() * hit.point)).unwrap();
            assert!(
                (px - q).norm() < 3.0,
                "dot ({}, {}) labelled at {q}, truth {px}",
                l.row,
                l.col
            );
            let b = world_from_board.inverse() * hit.point;
            obj.push(Point3f::new(b.x as f32, b.y as f32, 0.0));
            img.push(Point2f::new(q.x as f32, q.y as f32));
            var.push(v);
        }
    });
    proj.set_enabled(false).unwrap();
    Some((obj, img, var))
}

#[test]
fn opencv_calibration_on_sim_images_recovers_the_configured_intrinsics() {
    let handle = cell();
    let truth: CameraIntrinsics = handle.sim().camera(CAMERA).unwrap().intrinsics();
    let mut objects = Vector::<Vector<Point3f>>::new();
    let mut images = Vector::<Vector<Point2f>>::new();
    let mut n_points = 0;
    let mut var_sum = 0.0;
    // The board 0.75–0.95 m away, turned ±0.4 rad about the camera's x and
    // y axes, its face towards the camera (board z against the view).
    let mut i = 0.0f64;
    for ax in [-0.4, 0.0, 0.4] {
        for ay in [-0.4, 0.4] {
            for depth in [0.75, 0.95] {
                i += 1.0;
                let cam_from_board = Isometry3::from_parts(
                    Translation3::new(0.01 * i - 0.06, 0.02 * (i * 0.7).sin(), depth),
                    UnitQuaternion::from_euler_angles(core::f64::consts::PI + ax, ay, 0.1 * i),
                );
                let Some((o, p, v)) = view(&handle, &cam_from_board) else {
                    continue;
                };
                var_sum += v.iter().sum::<f64>();
                assert!(o.len() > 100, "view {i}: {} dots", o.len());
                n_points += o.len();
                objects.push(Vector::from_iter(o));
                images.push(Vector::from_iter(p));
            }
        }
    }
    // At most two of the twelve views lose their grid's edge.
    assert!(
        objects.len() >= 10,
        "{} views with a whole grid",
        objects.len()
    );
    // A datasheet start: f = 1000 px, the principal point at the centre,
    // no distortion; k3 fixed at zero (a 5-parameter lens model is not
    // observable from the central field alone).
    let mut k = Mat::from_slice_2d(&[
        [1000.0f64, 0.0, 640.0],
        [0.0, 1000.0, 480.0],
        [0.0, 0.0, 1.0],
    ])
    .unwrap();
    let mut dist = Mat::from_slice_2d(&[[0.0f64, 0.0, 0.0, 0.0, 0.0]]).unwrap();
    let (mut rvecs, mut tvecs) = (Vector::<Mat>::new(), Vector::<Mat>::new());
    let (mut sd_int, mut sd_ext, mut per_view) = (Mat::default(), Mat::default(), Mat::default());
    let size = Size::new(truth.width as i32, truth.height as i32);
    let criteria = TermCriteria::new(3, 200, 1e-12).unwrap();
    let rms = calib3d::calibrate_camera_extended(
        &objects,
        &images,
        size,
        &mut k,
        &mut dist,
        &mut rvecs,
        &mut tvecs,
        &mut sd_int,
        &mut sd_ext,
        &mut per_view,
        calib3d::CALIB_USE_INTRINSIC_GUESS | calib3d::CALIB_FIX_K3,
        criteria,
    )
    .unwrap();
    let kk = |i: i32, j: i32| *k.at_2d::<f64>(i, j).unwrap();
    let dd = |i: i32| *dist.at::<f64>(i).unwrap();
    let sd = |i: i32| *sd_int.at::<f64>(i).unwrap();
    let est = [
        kk(0, 0),
        kk(1, 1),
        kk(0, 2),
        kk(1, 2),
        dd(0),
        dd(1),
        dd(2),
        dd(3),
    ];
    let d = &truth.distortion;
    let want = [
        truth.fx, truth.fy, truth.cx, truth.cy, d.k1, d.k2, d.p1, d.p2,
    ];
    let names = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"];
    println!(
        "calibrateCamera: {} views, {n_points} dots, RMS reprojection {rms:.3} px",
        objects.len()
    );
    for (i, name) in names.iter().enumerate() {
        let s = sd(i as i32);
        let z = (est[i] - want[i]) / s;
        println!(
            "  {name}: {:>12.6} (configured {:>10.6}, σ {s:.2e}, {z:+.2}σ)",
            est[i], want[i]
        );
        assert!(z.abs() < 3.0, "{name}: {} vs {} (σ {s})", est[i], want[i]);
    }
    // The residual is the detector's noise: the pixel-noise model's
    // predicted centroid σ (root of the mean covariance trace).
    let predicted = (var_sum / n_points as f64).sqrt();
    println!("  predicted centroid noise {predicted:.3} px");
    assert!(
        rms > 0.8 * predicted && rms < 1.25 * predicted,
        "RMS reprojection {rms} px, predicted {predicted} px"
    );
    // The calibrated model against the true one over the covered field.
    let cal = CameraIntrinsics::try_new(truth.width, truth.height, est[0], est[1], est[2], est[3])
        .unwrap()
        .with_distortion(hotcell_hal::camera::Distortion {
            k1: est[4],
            k2: est[5],
            p1: est[6],
            p2: est[7],
            k3: 0.0,
        });
    let mut worst = 0.0f64;
    for u in -10..=10 {
        for v in -10..=10 {
            let p = Point3::new(0.02 * f64::from(u), 0.02 * f64::from(v), 1.0);
            let dpx = cal.project(&p).unwrap() - truth.project(&p).unwrap();
            worst = worst.max(dpx.norm());
        }
    }
    // What the principal point's and focal lengths' σ allow at 0.2 rad
    // off axis (3σ; the distortion terms and the correlations, which
    // mostly cancel, left out).
    let allowed = 3.0
        * (sd(2).powi(2) + sd(3).powi(2) + (0.2 * sd(0)).powi(2) + (0.2 * sd(1)).powi(2)).sqrt();
    println!(
        "  calibrated vs configured projection over ±0.2 rad: max {worst:.3} px (3σ: {allowed:.3} px)"
    );
    assert!(worst < allowed, "{worst} px");
}
