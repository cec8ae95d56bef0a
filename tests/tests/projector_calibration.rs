//! Calibration of the structured-light system's own parameters (issue 5):
//! the `sl-base` projector's intrinsics as an inverse camera and the
//! baseline `cam_from_projector`, from its dots cast on a flat board held at
//! six poses in front of `sl-base-camera` (config/sim-cell.toml), rendered
//! by the simulator and found by our detector.
//!
//! Each detection is labelled with its grid position from the image layout
//! alone ([`label_grid`]: no camera or projector model), and the labels
//! are checked against the simulator's ground truth. The board's pose per
//! view is the simulator's (in the cell: the board's printed target seen
//! by the calibrated camera, or its fixture). The start is a datasheet
//! (f = 1440 × 1360 px, 3 % off) and a mounting drawing (5 mm, 1.5° off).
//!
//! Checked: over 20 seeds the error against the configured projector is
//! distributed as the calibration's covariance predicts (mean χ² of the
//! 8 estimated parameters), the residual matches the detector's noise
//! model, and a pipe measured with the calibrated parameters is the pipe
//! measured with the configured ones, within the measurement's σ.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use core::time::Duration;

use hotcell::cell::SimCellHandle;
use hotcell_controllers::perception::calibrate::{
    BoardDot, BoardView, CalibrationConfig, calibrate_projector,
};
use hotcell_controllers::perception::correspond::CorrespondenceConfig;
use hotcell_controllers::perception::detect::Detector;
use hotcell_controllers::perception::grid::{GridConfig, label_grid};
use hotcell_controllers::perception::{Perception, PerceptionConfig};
use hotcell_hal::camera::{Camera, CameraCalibration};
use hotcell_hal::projector::Projector;
use hotcell_sim::scene::Shape;
use hotcell_tests::calibration::{boards, datasheet, drawing, sim_cell_with_seed as cell};
use nalgebra::{Isometry3, Point2, Point3, Unit, Vector2};

const CAMERA: &str = "sl-base-camera";
const PROJECTOR: &str = "sl-base-projector";

/// One view: the board at `cam_from_board`, its dots detected and
/// labelled from the layout; returns the view and the largest distance of
/// a labelled detection from the true image of its labelled dot, px.
fn view(handle: &SimCellHandle, cam_from_board: &Isometry3<f64>) -> (BoardView, f64) {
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
    // Ground truth: where each dot's ray meets the board, imaged.
    let world_from_proj = sim.optical_pose(PROJECTOR).unwrap();
    let origin = Point3::from(world_from_proj.translation.vector);
    let truth = |row: u16, col: u16| -> Option<Point2<f64>> {
        let d = pattern.dot(row, col)?;
        let dir = Unit::new_normalize(world_from_proj.rotation * d.ray.into_inner());
        let hit = sim.with_scene(|s| s.raycast(&origin, &dir, f64::INFINITY))?;
        k.project(&(world_from_cam.inverse() * hit.point))
    };
    let mut worst = 0.0f64;
    let mut dots = Vec::new();
    for (d, l) in detections.iter().zip(&labels) {
        let Some(l) = l else { continue };
        let t = truth(l.row, l.col).unwrap_or(Point2::new(f64::INFINITY, 0.0));
        worst = worst.max((t - d.centroid).norm());
        dots.push(BoardDot {
            row: l.row,
            col: l.col,
            pixel: d.centroid,
            covariance: d.covariance,
        });
    }
    (
        BoardView {
            cam_from_board: *cam_from_board,
            dots,
        },
        worst,
    )
}

#[test]
fn projector_intrinsics_and_baseline_are_calibrated_within_their_covariance() {
    let trials = 20u64;
    let (mut chi2, mut res, mut dof) = (0.0, 0.0, 0.0);
    let (mut dfx2, mut sfx2, mut dt2, mut st2) = (0.0, 0.0, 0.0, 0.0);
    let mut worst_label = 0.0f64;
    let mut dots = 0;
    let mut last = None;
    for seed in 0..trials {
        let handle = cell(seed + 1);
        let sim = handle.sim();
        let pipe = sim.with_scene(|s| s.primitive("pipe").unwrap().clone());
        let truth_pattern = sim.projector(PROJECTOR).unwrap().pattern().clone();
        let truth_pose =
            sim.optical_pose(CAMERA).unwrap().inverse() * sim.optical_pose(PROJECTOR).unwrap();
        let k_cam = sim.camera(CAMERA).unwrap().intrinsics();
        let mut views = Vec::new();
        for b in boards() {
            let (v, worst) = view(&handle, &b);
            assert!(v.dots.len() > 200, "seed {seed}: {} dots", v.dots.len());
            worst_label = worst_label.max(worst);
            views.push(v);
        }
        let design = datasheet(&truth_pattern);
        let c = calibrate_projector(
            &views,
            &k_cam,
            &design,
            &drawing(&truth_pose),
            &CalibrationConfig::default(),
        )
        .unwrap();
        let e = c.error(truth_pattern.intrinsics(), &truth_pose);
        chi2 += c.mahalanobis(&e);
        res += c.chi2;
        dof += c.degrees_of_freedom() as f64;
        dfx2 += e[0] * e[0] + e[1] * e[1];
        sfx2 += c.covariance[(0, 0)] + c.covariance[(1, 1)];
        dt2 += e.fixed_rows::<3>(4).norm_squared();
        st2 += c.covariance.fixed_view::<3, 3>(4, 4).trace();
        dots = c.dots;
        sim.with_scene(|s| *s.primitive_mut("pipe").unwrap() = pipe);
        last = Some((handle, c, design, truth_pattern, truth_pose, k_cam));
    }
    let n = trials as f64;
    let mean = chi2 / n;
    println!(
        "projector calibration, {trials} seeds × 6 views ({dots} dots): parameter error χ² mean \
         {mean:.2} (8 expected); focal RMS error {:.3} px (predicted {:.3}); baseline RMS error \
         {:.3} mm (predicted {:.3}); residual χ²/dof {:.3}; worst label-to-truth distance {worst_label:.2} px",
        (dfx2 / n).sqrt(),
        (sfx2 / n).sqrt(),
        (dt2 / n).sqrt() * 1e3,
        (st2 / n).sqrt() * 1e3,
        res / dof
    );
    // Every label is its dot's (a wrong one is a whole pitch, ≥ 25 px, off).
    assert!(worst_label < 3.0, "{worst_label} px");
    // χ²₈ mean over 20 seeds: σ = √(16/20) ≈ 0.9; the window is ±4σ.
    assert!((4.4..11.6).contains(&mean), "χ² mean {mean}");
    // The detector's noise model holds on the board.
    assert!((0.8..1.25).contains(&(res / dof)), "{}", res / dof);

    // The pipe measured with the calibrated parameters and with the
    // configured ones, on one frame.
    let (handle, c, design, truth_pattern, truth_pose, k) = last.unwrap();
    let sim = handle.sim();
    let mut proj = sim.projector(PROJECTOR).unwrap();
    proj.set_enabled(true).unwrap();
    let mut cam = sim.camera(CAMERA).unwrap();
    sim.step(Duration::from_millis(40));
    let frame = cam.capture().unwrap().to_owned_frame();
    let base_from_cam = sim.optical_pose(CAMERA).unwrap();
    // The pipe's front is ≈ 0.88–1.0 m from sl-base at its configured
    // aim: the working range centred there (as tests/extrinsic_sim.rs).
    let mut pc = PerceptionConfig::default();
    pc.correspond.depth_range = CorrespondenceConfig::unambiguous_range(0.94, 0.12, 0.02857, 0.9);
    let mut chain = Perception::new(pc);
    let with_truth = chain
        .measure(
            &frame.as_frame(),
            &k,
            &truth_pattern,
            &truth_pose,
            &base_from_cam,
        )
        .unwrap();
    let calibrated = c.pattern(&design).unwrap();
    let with_cal = chain
        .measure(
            &frame.as_frame(),
            &k,
            &calibrated,
            &c.cam_from_projector,
            &base_from_cam,
        )
        .unwrap();
    let dr = with_cal.radius - with_truth.radius;
    let d = with_truth.axis_dir.into_inner();
    let dp = with_cal.axis_point - with_truth.axis_point;
    let across = (dp - d * dp.dot(&d)).norm();
    let angle = with_cal.axis_dir.angle(&with_truth.axis_dir);
    let sp = with_truth.axis_point_covariance.trace().sqrt();
    let sd = with_truth.axis_dir_covariance.trace().sqrt();
    println!(
        "pipe with calibrated vs configured parameters: radius {:.2} vs {:.2} mm (Δ {:.3} mm, σ {:.3} mm); \
         axis {:.3} mm apart (σ {:.3} mm), {:.4}° apart (σ {:.4}°); {} vs {} points",
        with_cal.radius * 1e3,
        with_truth.radius * 1e3,
        dr * 1e3,
        with_truth.radius_sigma * 1e3,
        across * 1e3,
        sp * 1e3,
        angle.to_degrees(),
        sd.to_degrees(),
        with_cal.points_used,
        with_truth.points_used
    );
    assert!(dr.abs() < with_truth.radius_sigma, "Δr {dr}");
    assert!(across < sp, "axis {across} m apart");
    assert!(angle < sd, "axis {angle} rad apart");
}
