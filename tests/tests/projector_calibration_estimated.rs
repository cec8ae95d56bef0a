//! The structured-light calibration (issue 5) end to end without the
//! simulator's board poses: each view's `cam_from_board` is estimated from
//! the camera's own image of the board's target with OpenCV's `solvePnP`
//! (configured intrinsics and distortion of `sl-base-camera`), and fed with
//! the projected dots' detections to `calibrate_projector`.
//!
//! The target is the one tests/intrinsics_opencv.rs uses for
//! `calibrateCamera`: the sim renders no printed texture, so the target's
//! marks are the `sl-base` dots on the board, their board-frame positions
//! known (where the rays meet the board, from the simulator's geometry, as
//! a printed target's layout is known), each detection labelled from the
//! image layout alone and checked against the truth. The target image is
//! its own exposure (the next frame, with its own noise), as a printed
//! target is imaged apart from the projected dots; the calibration uses
//! the frame after it.
//!
//! The bound: the calibration's covariance `C` holds the poses exact. The
//! estimate is a function of the dots and of the poses, so to first order
//! its error is `C`'s plus `Σ_v S_v Σ_v S_vᵀ`, with `S_v` the sensitivity
//! of the 8 parameters to view v's pose (central differences of
//! `calibrate_projector` in the left perturbation of `cam_from_board`) and
//! `Σ_v` the pose covariance of the unweighted `solvePnP` fit (the sandwich
//! `A⁻¹ (Σ Jᵀ Σ_m J) A⁻¹`, `A = Σ JᵀJ`, `J` the projection's Jacobian in the
//! same perturbation, `Σ_m` the detector's centroid covariance). The target
//! frame's noise is independent of the calibration frame's and of the other
//! views', so there are no cross terms. Checked over 16 seeds: the pose
//! errors are distributed as `Σ_v` says (mean χ²₆), the parameter error
//! against the configured projector as the inflated covariance says (mean
//! χ²₈, every seed below χ²₈'s 0.9999 quantile, every parameter within 4σ).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use core::time::Duration;

use hotcell::cell::SimCellHandle;
use hotcell_controllers::perception::PerceptionConfig;
use hotcell_controllers::perception::calibrate::{
    BoardDot, BoardView, CalibrationConfig, CalibrationCovariance, ProjectorCalibration,
    calibrate_projector,
};
use hotcell_controllers::perception::detect::Detector;
use hotcell_controllers::perception::extrinsic::pose_error;
use hotcell_controllers::perception::grid::{GridConfig, label_grid};
use hotcell_hal::camera::{Camera, CameraCalibration, CameraIntrinsics};
use hotcell_hal::projector::{BeamPattern, Projector};
use hotcell_sim::scene::Shape;
use hotcell_tests::calibration::{boards, datasheet, drawing, sim_cell_with_seed as cell};
use nalgebra::{
    Isometry3, Matrix6, Point2, Point3, SMatrix, Translation3, Unit, UnitQuaternion, Vector2,
    Vector3, Vector6,
};
use opencv::calib3d;
use opencv::core::{Mat, MatTraitConst as _, Point2d, Point3d, Vector};

const CAMERA: &str = "sl-base-camera";
const PROJECTOR: &str = "sl-base-projector";

/// One exposure of the board: its labelled dots and their board-frame
/// positions (z = 0).
struct Shot {
    dots: Vec<BoardDot>,
    board_points: Vec<Point3<f64>>,
}

/// The board at `cam_from_board`, one frame: detected, labelled from the
/// layout, every label checked against the simulator's truth.
fn shoot(handle: &SimCellHandle, cam_from_board: &Isometry3<f64>) -> Shot {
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
    proj.set_enabled(false).unwrap();
    let mut det = Detector::new(PerceptionConfig::default().detect);
    let detections = det.detect(&frame.as_frame(), &k).unwrap().to_vec();
    let centroids: Vec<Point2<f64>> = detections.iter().map(|d| d.centroid).collect();
    let labels = label_grid(
        &centroids,
        pattern.rows(),
        pattern.cols(),
        &GridConfig::default(),
    )
    .unwrap();
    let world_from_proj = sim.optical_pose(PROJECTOR).unwrap();
    let origin = Point3::from(world_from_proj.translation.vector);
    let cam_origin = Point3::from(world_from_cam.translation.vector);
    let board = sim.with_scene(|s| s.index_of("pipe").unwrap());
    let mut shot = Shot {
        dots: Vec::new(),
        board_points: Vec::new(),
    };
    sim.with_scene(|s| {
        for (d, l) in detections.iter().zip(&labels) {
            let Some(l) = l else { continue };
            let beam = pattern.dot(l.row, l.col).unwrap();
            let dir = Unit::new_normalize(world_from_proj.rotation * beam.ray.into_inner());
            let hit = s
                .raycast(&origin, &dir, f64::INFINITY)
                .filter(|h| h.primitive == board && s.is_visible(&cam_origin, &h.point))
                .unwrap_or_else(|| panic!("dot ({}, {}) labelled, not on the board", l.row, l.col));
            // A wrong label is a whole grid pitch (≥ 25 px) off.
            let px = k.project(&(world_from_cam.inverse() * hit.point)).unwrap();
            assert!((px - d.centroid).norm() < 3.0, "dot ({}, {})", l.row, l.col);
            let b = world_from_board.inverse() * hit.point;
            shot.board_points.push(Point3::new(b.x, b.y, 0.0));
            shot.dots.push(BoardDot {
                row: l.row,
                col: l.col,
                pixel: d.centroid,
                covariance: d.covariance,
            });
        }
    });
    shot
}

/// The left perturbation `exp([δt; δθ]) · pose`, as the calibration's.
fn left(pose: &Isometry3<f64>, d: &Vector6<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(d[0], d[1], d[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(d[3], d[4], d[5])),
    ) * pose
}

/// `cam_from_board` from the target image: OpenCV's `solvePnP` with the
/// camera's intrinsics and distortion.
fn solve_pnp(k: &CameraIntrinsics, shot: &Shot) -> Isometry3<f64> {
    let obj: Vector<Point3d> = shot
        .board_points
        .iter()
        .map(|p| Point3d::new(p.x, p.y, p.z))
        .collect();
    let img: Vector<Point2d> = shot
        .dots
        .iter()
        .map(|d| Point2d::new(d.pixel.x, d.pixel.y))
        .collect();
    let m = Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]]).unwrap();
    let d = &k.distortion;
    let dist = Mat::from_slice_2d(&[[d.k1, d.k2, d.p1, d.p2, d.k3]]).unwrap();
    let (mut rvec, mut tvec) = (Mat::default(), Mat::default());
    let ok = calib3d::solve_pnp(
        &obj,
        &img,
        &m,
        &dist,
        &mut rvec,
        &mut tvec,
        false,
        calib3d::SOLVEPNP_ITERATIVE,
    )
    .unwrap();
    assert!(ok, "solvePnP failed");
    let at = |m: &Mat, i: i32| *m.at::<f64>(i).unwrap();
    Isometry3::from_parts(
        Translation3::new(at(&tvec, 0), at(&tvec, 1), at(&tvec, 2)),
        UnitQuaternion::from_scaled_axis(Vector3::new(at(&rvec, 0), at(&rvec, 1), at(&rvec, 2))),
    )
}

/// Covariance of the unweighted PnP fit in the left perturbation:
/// `A⁻¹ (Σ Jᵀ Σ_m J) A⁻¹`, `A = Σ JᵀJ`.
fn pose_covariance(k: &CameraIntrinsics, pose: &Isometry3<f64>, shot: &Shot) -> Matrix6<f64> {
    let h = 1e-6;
    let (mut a, mut b) = (Matrix6::zeros(), Matrix6::zeros());
    for (p, dot) in shot.board_points.iter().zip(&shot.dots) {
        let mut j = SMatrix::<f64, 2, 6>::zeros();
        for c in 0..6 {
            let mut d = Vector6::zeros();
            d[c] = h;
            let plus = k.project(&(left(pose, &d) * p)).unwrap();
            let minus = k.project(&(left(pose, &-d) * p)).unwrap();
            j.set_column(c, &((plus - minus) / (2.0 * h)));
        }
        a += j.transpose() * j;
        b += j.transpose() * dot.covariance * j;
    }
    let ai = a.try_inverse().unwrap();
    ai * b * ai
}

/// `Σ_v S_v Σ_v S_vᵀ`: the parameters' covariance from the poses' errors,
/// `S_v` by central differences of the calibration (warm-started at `c`).
fn pose_induced(
    views: &[BoardView],
    pose_cov: &[Matrix6<f64>],
    k: &CameraIntrinsics,
    design: &BeamPattern,
    c: &ProjectorCalibration,
) -> CalibrationCovariance {
    let h = 1e-5;
    let start = c.pattern(design).unwrap();
    let solve = |v: usize, d: &Vector6<f64>| {
        let mut moved = views.to_vec();
        moved[v].cam_from_board = left(&views[v].cam_from_board, d);
        calibrate_projector(
            &moved,
            k,
            &start,
            &c.cam_from_projector,
            &CalibrationConfig::default(),
        )
        .unwrap()
        .error(&c.intrinsics, &c.cam_from_projector)
    };
    let mut total = CalibrationCovariance::zeros();
    for (v, cov) in pose_cov.iter().enumerate() {
        let mut s = SMatrix::<f64, 10, 6>::zeros();
        for j in 0..6 {
            let mut d = Vector6::zeros();
            d[j] = h;
            s.set_column(j, &((solve(v, &d) - solve(v, &-d)) / (2.0 * h)));
        }
        total += s * cov * s.transpose();
    }
    total
}

/// Sums over seeds of squared errors and of predicted variances: focal
/// lengths (px²), baseline translation (m²) and rotation (rad²).
#[derive(Default)]
struct Tally {
    chi2: f64,
    worst_chi2: f64,
    err: [f64; 3],
    var: [f64; 3],
}

impl Tally {
    fn add(&mut self, e: &nalgebra::SVector<f64, 10>, cov: &CalibrationCovariance, chi2: f64) {
        self.chi2 += chi2;
        self.worst_chi2 = self.worst_chi2.max(chi2);
        self.err[0] += e[0] * e[0] + e[1] * e[1];
        self.var[0] += cov[(0, 0)] + cov[(1, 1)];
        self.err[1] += e.fixed_rows::<3>(4).norm_squared();
        self.var[1] += cov.fixed_view::<3, 3>(4, 4).trace();
        self.err[2] += e.fixed_rows::<3>(7).norm_squared();
        self.var[2] += cov.fixed_view::<3, 3>(7, 7).trace();
    }

    fn line(&self, n: f64) -> String {
        let r = |x: f64| (x / n).sqrt();
        format!(
            "χ² mean {:.2} (worst {:.2}); focal RMS {:.3} px (σ {:.3}); baseline RMS {:.3} mm \
             (σ {:.3}), {:.4}° (σ {:.4})",
            self.chi2 / n,
            self.worst_chi2,
            r(self.err[0]),
            r(self.var[0]),
            r(self.err[1]) * 1e3,
            r(self.var[1]) * 1e3,
            r(self.err[2]).to_degrees(),
            r(self.var[2]).to_degrees()
        )
    }
}

#[test]
fn projector_calibration_with_board_poses_from_the_camera_is_within_its_inflated_covariance() {
    let trials = 16u64;
    let (mut with_truth, mut nominal, mut inflated) =
        (Tally::default(), Tally::default(), Tally::default());
    let (mut pose_chi2, mut pose_views) = (0.0, 0usize);
    let (mut pose_dt2, mut pose_dr2) = (0.0, 0.0);
    for seed in 0..trials {
        let handle = cell(seed + 1);
        let sim = handle.sim();
        let truth_pattern = sim.projector(PROJECTOR).unwrap().pattern().clone();
        let truth_pose =
            sim.optical_pose(CAMERA).unwrap().inverse() * sim.optical_pose(PROJECTOR).unwrap();
        let k = sim.camera(CAMERA).unwrap().intrinsics();
        let (mut truth_views, mut est_views, mut pose_cov) = (Vec::new(), Vec::new(), Vec::new());
        for b in boards() {
            let target = shoot(&handle, &b);
            let dots = shoot(&handle, &b);
            assert!(
                target.dots.len() > 200,
                "seed {seed}: {}",
                target.dots.len()
            );
            assert!(dots.dots.len() > 200, "seed {seed}: {}", dots.dots.len());
            assert_ne!(target.dots[0].pixel, dots.dots[0].pixel, "same noise");
            let est = solve_pnp(&k, &target);
            let cov = pose_covariance(&k, &est, &target);
            let pe = pose_error(&est, &b);
            pose_chi2 += pe.dot(&(cov.try_inverse().unwrap() * pe));
            pose_dt2 += pe.fixed_rows::<3>(0).norm_squared();
            pose_dr2 += pe.fixed_rows::<3>(3).norm_squared();
            pose_views += 1;
            pose_cov.push(cov);
            truth_views.push(BoardView {
                cam_from_board: b,
                dots: dots.dots.clone(),
            });
            est_views.push(BoardView {
                cam_from_board: est,
                dots: dots.dots,
            });
        }
        let design = datasheet(&truth_pattern);
        let start = drawing(&truth_pose);
        let cfg = CalibrationConfig::default();
        let ct = calibrate_projector(&truth_views, &k, &design, &start, &cfg).unwrap();
        let et = ct.error(truth_pattern.intrinsics(), &truth_pose);
        with_truth.add(&et, &ct.covariance, ct.mahalanobis(&et));
        let ce = calibrate_projector(&est_views, &k, &design, &start, &cfg).unwrap();
        let ee = ce.error(truth_pattern.intrinsics(), &truth_pose);
        nominal.add(&ee, &ce.covariance, ce.mahalanobis(&ee));
        let extra = pose_induced(&est_views, &pose_cov, &k, &design, &ce);
        let ci = ProjectorCalibration {
            covariance: ce.covariance + extra,
            ..ce.clone()
        };
        let chi2 = ci.mahalanobis(&ee);
        inflated.add(&ee, &ci.covariance, chi2);
        println!(
            "  seed {seed}: χ² {:.2} with the simulator's poses; estimated poses {:.2} \
             (calibration σ), {chi2:.2} (inflated)",
            ct.mahalanobis(&et),
            ce.mahalanobis(&ee)
        );
        // χ²₈'s 0.9999 quantile.
        assert!(
            chi2 < 31.83,
            "seed {seed}: χ² {chi2} under the inflated covariance"
        );
        for i in [0, 1, 4, 5, 6, 7, 8, 9] {
            let z = ee[i] / ci.covariance[(i, i)].sqrt();
            assert!(z.abs() < 4.0, "seed {seed}: parameter {i} at {z:.2}σ");
        }
    }
    let n = trials as f64;
    let pv = pose_views as f64;
    println!(
        "solvePnP board poses, {pose_views} views: χ²₆ mean {:.2} (6 expected); RMS {:.4} mm, {:.5}°",
        pose_chi2 / pv,
        (pose_dt2 / pv).sqrt() * 1e3,
        (pose_dr2 / pv).sqrt().to_degrees()
    );
    println!("{trials} seeds × 6 views, against the configured projector:");
    println!(
        "  simulator's poses, calibration σ:      {}",
        with_truth.line(n)
    );
    println!(
        "  estimated poses, calibration σ:        {}",
        nominal.line(n)
    );
    println!(
        "  estimated poses, σ inflated by poses:  {}",
        inflated.line(n)
    );
    // χ²₆ mean over 96 views: σ = √(12/96) ≈ 0.35; ±4σ.
    assert!(
        (4.59..7.41).contains(&(pose_chi2 / pv)),
        "pose χ² {}",
        pose_chi2 / pv
    );
    // χ²₈ mean over 16 seeds: σ = √(16/16) = 1; ±4σ.
    let mean = inflated.chi2 / n;
    assert!((4.0..12.0).contains(&mean), "inflated χ² mean {mean}");
}
