//! The structured-light calibration scenario shared by the projector
//! calibration suites: the reference cell at a seed, the six board poses,
//! and the datasheet and mounting-drawing starting values.

use hotcell::cell::{SimCellHandle, build_sim};
use hotcell::config;
use hotcell_hal::camera::CameraIntrinsics;
use hotcell_hal::projector::BeamPattern;
use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::config_path;

/// The reference cell (`config/sim-cell.toml`) built with its `seed`
/// replaced by `seed`.
///
/// # Panics
/// When the shipped config does not read, parse or build.
#[must_use]
pub fn sim_cell_with_seed(seed: u64) -> SimCellHandle {
    let path = config_path("sim-cell.toml");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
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
    let cfg = config::parse(&text, "sim-cell.toml")
        .unwrap_or_else(|e| panic!("parsing sim-cell.toml: {e}"));
    build_sim(&cfg).unwrap_or_else(|e| panic!("building sim-cell.toml: {e}"))
}

/// The six board poses (`cam_from_board`): 0.75–1.0 m away, turned up to
/// 0.35 rad about the camera's x and y axes, the face towards the camera.
#[must_use]
pub fn boards() -> Vec<Isometry3<f64>> {
    (0..6)
        .map(|i| {
            let ax = [-0.35, 0.0, 0.35, 0.2, -0.2, 0.05][i];
            let ay = [0.3, -0.3, 0.1, 0.35, -0.25, 0.0][i];
            let depth = [0.75, 0.85, 0.95, 0.8, 0.9, 1.0][i];
            let fi = i as f64;
            Isometry3::from_parts(
                Translation3::new(0.01 * fi, -0.06, depth),
                UnitQuaternion::from_euler_angles(core::f64::consts::PI + ax, ay, 0.1 * fi),
            )
        })
        .collect()
}

/// The projector's datasheet pattern: `truth`'s grid with the nominal
/// focal lengths 1440 × 1360 px and a 40 px pitch.
///
/// # Panics
/// When `truth`'s size makes no valid intrinsics or grid.
#[must_use]
pub fn datasheet(truth: &BeamPattern) -> BeamPattern {
    let k = truth.intrinsics();
    let nominal = CameraIntrinsics::try_new(k.width, k.height, 1440.0, 1360.0, k.cx, k.cy)
        .unwrap_or_else(|e| panic!("datasheet intrinsics: {e}"));
    BeamPattern::grid(truth.rows(), truth.cols(), 40.0, nominal)
        .unwrap_or_else(|e| panic!("datasheet grid: {e}"))
}

/// The mounting drawing: the true baseline `truth` 5 mm and 1.5° off.
#[must_use]
pub fn drawing(truth: &Isometry3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.003, -0.003, 0.0025),
        UnitQuaternion::from_axis_angle(
            &Unit::new_normalize(Vector3::new(0.3, -0.8, 0.5)),
            1.5f64.to_radians(),
        ),
    ) * truth
}
