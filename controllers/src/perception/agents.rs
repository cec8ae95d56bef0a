//! Perceptual agents (paper §III): each motor behaviour is handed only
//! what it needs from a [`CylinderMeasurement`], never the range map:
//! - [`pipe_model`]: the fitted cylinder as the [`PipeModel`] that
//!   `generate_tool_path` turns into the circumferential cut (robot base
//!   frame);
//! - [`landmark`]: whether the pipe is seen, and the tool's distance from
//!   its surface (gross_move_forward / mid_range_tracking);
//! - [`surface_normal`]: the outward surface normal at a target point
//!   (close_range_docking, align_tool);
//! - [`obstacle_points`]: the range points the fitted cylinder does not
//!   explain, beyond `k σ` of their own noise along the surface normal
//!   and beyond a margin of its surface (mid_range_tracking bends around
//!   them; the pipe itself, its silhouette's biased spots included, is not
//!   an obstacle).

use nalgebra::{Isometry3, Point3, Unit, Vector3};

use super::CylinderMeasurement;
use crate::teleauto::{PipeModel, TeleautoError};

/// What the landmark agent reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Landmark {
    /// Whether the pipe is seen: a measurement with at least the agent's
    /// minimum of points used.
    pub seen: bool,
    /// The tool's signed distance from the pipe's surface, m (negative
    /// inside); NaN when not seen.
    pub distance: f64,
}

/// The fitted cylinder as the tool-path generator's model, base frame.
///
/// # Errors
/// [`TeleautoError::InvalidParameter`] for a non-finite axis or a radius
/// that is not finite and > 0.
pub fn pipe_model(m: &CylinderMeasurement) -> Result<PipeModel, TeleautoError> {
    PipeModel::try_new(m.axis_point.coords, m.axis_dir, m.radius)
}

/// The landmark agent: is the pipe seen (a measurement `m` with at least
/// `min_points` points used), and how far is the tool at `tool` (base
/// frame) from its surface.
#[must_use]
pub fn landmark(
    m: Option<&CylinderMeasurement>,
    tool: &Point3<f64>,
    min_points: usize,
) -> Landmark {
    match m.and_then(|m| pipe_model(m).ok().filter(|_| m.points_used >= min_points)) {
        Some(p) if tool.coords.iter().all(|c| c.is_finite()) => Landmark {
            seen: true,
            distance: p.surface_distance(&tool.coords),
        },
        _ => Landmark {
            seen: false,
            distance: f64::NAN,
        },
    }
}

/// The outward surface normal of the measured pipe at (the radial
/// direction of) `target`, base frame; `None` for a target on the axis or
/// not finite.
#[must_use]
pub fn surface_normal(m: &CylinderMeasurement, target: &Point3<f64>) -> Option<Unit<Vector3<f64>>> {
    if !target.coords.iter().all(|c| c.is_finite()) {
        return None;
    }
    let w = target - m.axis_point;
    let a = m.axis_dir.into_inner();
    Unit::try_new(w - a * w.dot(&a), 1e-9)
}

/// The obstacle agent: the range points of `m` whose distance from the
/// fitted surface exceeds `k` times their standard deviation along the
/// surface normal (`σ_n² = nᵀ Σ n`) and `margin` (m), in the base frame
/// (`base_from_cam`, the chain the measurement used). Points within
/// `margin` of the surface are the modelled pipe's own (a spot clipped at
/// the silhouette is biased off the surface by millimetres, many of its σ):
/// the tool cuts that surface, and avoiding it would bend the cut. A point
/// with a degenerate covariance counts as an obstacle when it is off the
/// surface by more than 1 µm and the margin. A non-finite `k` or `margin`
/// reports nothing.
#[must_use]
pub fn obstacle_points(
    m: &CylinderMeasurement,
    base_from_cam: &Isometry3<f64>,
    k: f64,
    margin: f64,
) -> Vec<Point3<f64>> {
    let c = &m.camera_fit.cylinder;
    let k = if k.is_finite() { k.max(0.0) } else { f64::MAX };
    let margin = if margin.is_finite() {
        margin.max(0.0)
    } else {
        f64::MAX
    };
    m.points
        .iter()
        .filter(|p| {
            let n = c.normal_at(&p.point);
            let sigma = (n.dot(&(p.covariance * n))).max(0.0).sqrt();
            let r = c.residual(&p.point).abs();
            r.is_finite() && r > (k * sigma).max(1e-6).max(margin)
        })
        .map(|p| base_from_cam * p.point)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::cylinder::{Cylinder, CylinderFit};
    use crate::perception::triangulate::RangePoint;
    use crate::perception::{Diagnostics, to_base};
    use approx::assert_relative_eq;
    use nalgebra::{Matrix3, Matrix5, Translation3, UnitQuaternion};

    const SIGMA: f64 = 1e-4;

    /// A measurement of a 0.2 m pipe along camera x at 0.9 m depth, points
    /// on its front patch plus the `extra` points, seen from a camera at
    /// `base_from_cam`.
    fn measurement(base_from_cam: &Isometry3<f64>, extra: &[Point3<f64>]) -> CylinderMeasurement {
        let cyl = Cylinder {
            axis_point: Point3::new(0.0, 0.0, 0.9),
            axis_dir: Vector3::x_axis(),
            radius: 0.2,
        };
        let mut points = Vec::new();
        for i in 0..10 {
            for j in -4..=4 {
                let th = f64::from(j) * 0.15;
                let x = -0.1 + 0.02 * f64::from(i);
                let p = Point3::new(x, 0.2 * th.sin(), 0.9 - 0.2 * th.cos());
                points.push(p);
            }
        }
        points.extend_from_slice(extra);
        let points: Vec<RangePoint> = points
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let ray = p.coords.normalize();
                RangePoint {
                    point: *p,
                    covariance: ray * ray.transpose() * SIGMA * SIGMA,
                    ray,
                    detection: i,
                    dot: i,
                }
            })
            .collect();
        let fit = CylinderFit {
            cylinder: cyl,
            covariance: Matrix5::identity() * 1e-8,
            extent: [-0.1, 0.08],
            inliers: (0..90).collect(),
            normalized_rms: 1.0,
            iterations: 3,
        };
        to_base(
            fit,
            points,
            base_from_cam,
            &nalgebra::Matrix6::zeros(),
            Diagnostics::default(),
        )
    }

    fn base_from_cam() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.3, -0.2, 1.1),
            UnitQuaternion::from_euler_angles(0.4, -0.3, 1.2),
        )
    }

    #[test]
    fn the_pipe_model_is_the_fit_in_the_base_frame() {
        let b = base_from_cam();
        let m = measurement(&b, &[]);
        let p = pipe_model(&m).unwrap();
        assert_relative_eq!(p.radius, 0.2, epsilon = 1e-12);
        let axis_base = b.rotation * Vector3::x();
        assert_relative_eq!(p.axis.dot(&axis_base).abs(), 1.0, epsilon = 1e-12);
        // The model's axis point is on the true axis (base frame).
        let true_point = b * Point3::new(0.5, 0.0, 0.9);
        let w = true_point.coords - p.axis_point;
        assert_relative_eq!(
            (w - axis_base * w.dot(&axis_base)).norm(),
            0.0,
            epsilon = 1e-12
        );
        // And a point on the measured surface is on the model's.
        let s = b * Point3::new(0.0, 0.0, 0.7);
        assert_relative_eq!(p.surface_distance(&s.coords), 0.0, epsilon = 1e-12);
    }

    #[test]
    fn the_landmark_is_seen_with_its_distance() {
        let b = base_from_cam();
        let m = measurement(&b, &[]);
        let tool = b * Point3::new(0.0, 0.0, 0.55);
        let l = landmark(Some(&m), &tool, 20);
        assert!(l.seen);
        assert_relative_eq!(l.distance, 0.15, epsilon = 1e-12);
        let unseen = landmark(Some(&m), &tool, 1000);
        assert!(!unseen.seen && unseen.distance.is_nan());
        assert!(!landmark(None, &tool, 0).seen);
        let nan = Point3::new(f64::NAN, 0.0, 0.0);
        assert!(!landmark(Some(&m), &nan, 0).seen);
    }

    #[test]
    fn the_surface_normal_points_out_of_the_pipe() {
        let b = base_from_cam();
        let m = measurement(&b, &[]);
        // Towards the camera from the front of the pipe: camera −z.
        let target = b * Point3::new(0.05, 0.0, 0.7);
        let n = surface_normal(&m, &target).unwrap();
        let expected = b.rotation * -Vector3::z();
        assert_relative_eq!(n.into_inner(), expected, epsilon = 1e-12);
        // On the side: camera +y.
        let side = b * Point3::new(0.0, 0.2, 0.9);
        assert_relative_eq!(
            surface_normal(&m, &side).unwrap().into_inner(),
            b.rotation * Vector3::y(),
            epsilon = 1e-12
        );
        assert!(surface_normal(&m, &(b * Point3::new(0.3, 0.0, 0.9))).is_none());
        assert!(surface_normal(&m, &Point3::new(f64::INFINITY, 0.0, 0.0)).is_none());
    }

    #[test]
    fn obstacles_are_the_points_the_cylinder_does_not_explain() {
        let b = base_from_cam();
        // 3σ and 10σ in front of the surface along its normal, and one
        // 0.5σ (noise, not an obstacle).
        let extra = [
            Point3::new(0.0, 0.0, 0.7 - 30.0 * SIGMA),
            Point3::new(0.02, 0.0, 0.7 - 1e-3),
            Point3::new(0.04, 0.0, 0.7 - 0.5 * SIGMA),
        ];
        let m = measurement(&b, &extra);
        let obstacles = obstacle_points(&m, &b, 3.0, 0.0);
        assert_eq!(obstacles.len(), 2);
        assert_relative_eq!(obstacles[0], b * extra[0], epsilon = 1e-12);
        assert_relative_eq!(obstacles[1], b * extra[1], epsilon = 1e-12);
        // A gate wider than the 10σ point leaves only the 30σ one.
        assert_eq!(obstacle_points(&m, &b, 20.0, 0.0).len(), 1);
        // A non-finite gate reports nothing, never everything.
        assert!(obstacle_points(&m, &b, f64::NAN, 0.0).is_empty());
        // A degenerate covariance: only points off the surface.
        let mut flat = measurement(&b, &extra);
        for p in &mut flat.points {
            p.covariance = Matrix3::zeros();
        }
        assert_eq!(obstacle_points(&flat, &b, 3.0, 0.0).len(), 3);
        // A 2 mm margin about the surface: the 1 mm point is the pipe's
        // own, the 3 mm one (30σ) still an obstacle; a non-finite margin
        // reports nothing.
        let obstacles = obstacle_points(&m, &b, 3.0, 2e-3);
        assert_eq!(obstacles.len(), 1);
        assert_relative_eq!(obstacles[0], b * extra[0], epsilon = 1e-12);
        assert!(obstacle_points(&m, &b, 3.0, f64::NAN).is_empty());
        assert_eq!(obstacle_points(&flat, &b, 3.0, 2e-3).len(), 1);
    }
}
