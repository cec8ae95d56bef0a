//! Calibration of the structured-light system's own parameters: the
//! projector's intrinsics as an inverse camera and the baseline,
//! `cam_from_projector`, from the projected dots seen on a flat board at
//! several known poses.
//!
//! # Model
//! The projector is an inverse camera (`hotcell_hal::projector`): dot
//! (row, col) sits at a known design position `(u, v)` of its virtual
//! image (the pattern's [`BeamDot::pixel`](hotcell_hal::projector::BeamDot)),
//! and leaves along the ray `d_p = ((u − cx)/fx, (v − cy)/fy, 1)` in the
//! projector frame. In the camera frame the ray is `o + s·R d_p`
//! (`cam_from_projector = (R, o)`); it meets the board plane
//! (`cam_from_board`, the board's z = 0) at `X`, which the camera images at
//! `π(X)` in undistorted normalised coordinates. The detection `m` of the
//! dot is the only noisy quantity: its covariance `Σ_m` is the detector's
//! centroid covariance carried through the camera's intrinsics
//! ([`Observation::from_pixel`]).
//!
//! # Estimate
//! Levenberg–Marquardt (the iteration shared with the online extrinsic
//! estimate) on `Σ (m − π(X))ᵀ Σ_m⁻¹ (m − π(X))`, the maximum-likelihood
//! estimate under the pixel-noise model, with the analytic Jacobian:
//! with `A = I − d nᵀ/(n·d)` (motion of `X` along the ray's direction
//! projected into the plane of normal `n`),
//! `∂X/∂δt = A`, `∂X/∂δθ = −A [X]×` for the left perturbation
//! `cam_from_projector ← exp([δt; δθ]) · cam_from_projector` (camera frame),
//! and `∂X/∂k = s A R ∂d_p/∂k` for the intrinsics `k = (fx, fy, cx, cy)`.
//! The covariance is the inverse of the Gauss–Newton information at the
//! solution, in the order `[fx, fy, cx, cy, δt, δθ]` (px, m, rad).
//!
//! # What is observable
//! In the HAL's model ([`BeamPattern::grid`]) the grid is centred on the
//! principal point, so the rays depend on `fx`, `fy` only and the
//! principal point is the grid's centre by construction:
//! [`CalibrationConfig::estimate_principal_point`] `= false` (the default)
//! estimates `fx`, `fy` and the baseline (8 parameters), and the result
//! builds the calibrated [`BeamPattern`] ([`ProjectorCalibration::pattern`]).
//! With `true`, the principal point is estimated too (a general inverse
//! camera with the dots at their design positions; 10 parameters): like a
//! camera's, it is weakly determined over a narrow field, and it is not
//! determined at all when every point lies on one plane.
//!
//! The board's pose per view is an input: in the cell it comes from the
//! printed target on the board seen by the calibrated camera (its
//! `solvePnP`), or from the fixture holding the board. The metric scale
//! of the baseline comes from it: unknown planes determine the geometry
//! only up to scale.

use hotcell_hal::camera::CameraIntrinsics;
use hotcell_hal::projector::BeamPattern;
use nalgebra::{
    Isometry3, Matrix2, Matrix2x3, Matrix3, Point2, Point3, SMatrix, SVector, Translation3,
    UnitQuaternion, Vector2, Vector3,
};

use super::PerceptionError;
use super::extrinsic::pose_error;
use super::lm::{Normal, Settings, minimise};
use super::triangulate::Observation;

/// Parameters estimated: `[fx, fy, cx, cy, δt (3), δθ (3)]`.
pub const PARAMETERS: usize = 10;

/// A covariance (or information) over the calibration's parameters.
pub type CalibrationCovariance = SMatrix<f64, PARAMETERS, PARAMETERS>;

/// A vector over the calibration's parameters.
pub type CalibrationVector = SVector<f64, PARAMETERS>;

const STAGE: &str = "projector calibration";

/// One detected projector dot on the board, labelled with its grid
/// position (from the layout, [`super::grid::label_grid`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardDot {
    /// Grid row.
    pub row: u16,
    /// Grid column.
    pub col: u16,
    /// Detected centroid, pixels (distorted image).
    pub pixel: Point2<f64>,
    /// Its covariance, px².
    pub covariance: Matrix2<f64>,
}

/// One pose of the board with the dots seen on it.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardView {
    /// The board in the camera frame; the board's surface is its z = 0
    /// plane.
    pub cam_from_board: Isometry3<f64>,
    /// The dots detected on it.
    pub dots: Vec<BoardDot>,
}

/// Calibration settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationConfig {
    /// Estimate the principal point (10 parameters) instead of holding it
    /// at the grid's centre (8, the HAL's model).
    pub estimate_principal_point: bool,
    /// Fewest board views accepted (at least 2).
    pub min_views: usize,
    /// Fewest dots accepted over all views (at least 10).
    pub min_dots: usize,
    /// Iteration limit.
    pub max_iterations: usize,
}

impl Default for CalibrationConfig {
    /// The HAL's model, at least 3 views and 50 dots, 100 iterations.
    fn default() -> Self {
        Self {
            estimate_principal_point: false,
            min_views: 3,
            min_dots: 50,
            max_iterations: 100,
        }
    }
}

/// The calibrated projector.
#[derive(Debug, Clone, PartialEq)]
pub struct ProjectorCalibration {
    /// The projector's intrinsics as an inverse camera (image size and
    /// distortion as the design's).
    pub intrinsics: CameraIntrinsics,
    /// The baseline: projector frame into the camera frame.
    pub cam_from_projector: Isometry3<f64>,
    /// Covariance of `[fx, fy, cx, cy, δt, δθ]` (px², m², rad²; the pose as
    /// the left perturbation in the camera frame, as
    /// [`pose_error`]). Rows and columns of parameters held fixed are zero.
    pub covariance: CalibrationCovariance,
    /// Whether the principal point was estimated.
    pub principal_point_estimated: bool,
    /// Sum of squared normalised residuals at the solution (χ² with
    /// [`ProjectorCalibration::degrees_of_freedom`] when the noise model
    /// holds).
    pub chi2: f64,
    /// Dots used.
    pub dots: usize,
    /// Iterations taken.
    pub iterations: usize,
}

impl ProjectorCalibration {
    /// Parameters estimated (8 or 10).
    #[must_use]
    pub const fn free_parameters(&self) -> usize {
        if self.principal_point_estimated {
            PARAMETERS
        } else {
            PARAMETERS - 2
        }
    }

    /// Residual degrees of freedom, `2·dots − parameters`.
    #[must_use]
    pub const fn degrees_of_freedom(&self) -> usize {
        (2 * self.dots).saturating_sub(self.free_parameters())
    }

    /// The error of this estimate against `intrinsics` and
    /// `cam_from_projector`, in the covariance's coordinates.
    #[must_use]
    pub fn error(
        &self,
        intrinsics: &CameraIntrinsics,
        cam_from_projector: &Isometry3<f64>,
    ) -> CalibrationVector {
        let k = &self.intrinsics;
        let p = pose_error(&self.cam_from_projector, cam_from_projector);
        let mut e = CalibrationVector::zeros();
        e[0] = k.fx - intrinsics.fx;
        e[1] = k.fy - intrinsics.fy;
        if self.principal_point_estimated {
            e[2] = k.cx - intrinsics.cx;
            e[3] = k.cy - intrinsics.cy;
        }
        e.fixed_rows_mut::<6>(4).copy_from(&p);
        e
    }

    /// The squared Mahalanobis distance of `error` under the covariance,
    /// over the estimated parameters (χ² with
    /// [`ProjectorCalibration::free_parameters`] degrees of freedom for
    /// the error against the truth).
    #[must_use]
    pub fn mahalanobis(&self, error: &CalibrationVector) -> f64 {
        let free = free_indices(self.principal_point_estimated);
        let n = free.len();
        let mut c = nalgebra::DMatrix::zeros(n, n);
        let mut e = nalgebra::DVector::zeros(n);
        for (a, &i) in free.iter().enumerate() {
            e[a] = error[i];
            for (b, &j) in free.iter().enumerate() {
                c[(a, b)] = self.covariance[(i, j)];
            }
        }
        c.cholesky()
            .map_or(f64::INFINITY, |ch| e.dot(&ch.solve(&e)))
    }

    /// The calibrated pattern: `design`'s grid (rows, columns, pitch)
    /// with the calibrated intrinsics, for the measurement chain.
    ///
    /// # Errors
    /// [`PerceptionError::InvalidParameter`] when the principal point was
    /// estimated (the HAL's grid pattern is centred on the principal
    /// point, so it cannot carry an offset one), when `design` is a single
    /// dot (no pitch), or when the grid does not fit the calibrated image.
    pub fn pattern(&self, design: &BeamPattern) -> Result<BeamPattern, PerceptionError> {
        if self.principal_point_estimated {
            return Err(PerceptionError::InvalidParameter {
                what: "calibrated pattern",
                reason: "the HAL's grid is centred on the principal point: calibrate with it fixed",
            });
        }
        let pitch = match (design.dot(0, 0), design.dot(0, 1), design.dot(1, 0)) {
            (Some(a), Some(b), _) => b.pixel.x - a.pixel.x,
            (Some(a), None, Some(b)) => b.pixel.y - a.pixel.y,
            _ => {
                return Err(PerceptionError::InvalidParameter {
                    what: "design pattern",
                    reason: "a single dot has no pitch",
                });
            }
        };
        BeamPattern::grid(design.rows(), design.cols(), pitch, self.intrinsics).map_err(|_| {
            PerceptionError::InvalidParameter {
                what: "calibrated pattern",
                reason: "the grid does not fit the calibrated projector image",
            }
        })
    }
}

fn free_indices(principal_point: bool) -> Vec<usize> {
    (0..PARAMETERS)
        .filter(|&i| principal_point || !(2..4).contains(&i))
        .collect()
}

/// The state: intrinsics `[fx, fy, cx, cy]` and `cam_from_projector`.
#[derive(Debug, Clone, Copy)]
struct State {
    k: [f64; 4],
    pose: Isometry3<f64>,
}

fn retract(x: &State, d: &CalibrationVector) -> State {
    let dt = Vector3::new(d[4], d[5], d[6]);
    let dr = UnitQuaternion::from_scaled_axis(Vector3::new(d[7], d[8], d[9]));
    State {
        k: [x.k[0] + d[0], x.k[1] + d[1], x.k[2] + d[2], x.k[3] + d[3]],
        pose: Isometry3::from_parts(Translation3::from(dt), dr) * x.pose,
    }
}

/// A prepared observation.
struct Prepared {
    /// Design pixel of the dot in the projector image.
    design: Point2<f64>,
    /// Board plane in the camera frame: unit normal and a point.
    normal: Vector3<f64>,
    origin: Point3<f64>,
    m: Point2<f64>,
    information: Matrix2<f64>,
}

/// Residual `m − π(X)` and the model's Jacobian at `x`; `None` when the
/// ray misses the board (parallel, or the board behind the projector) or
/// the point is behind the camera.
fn linearise(o: &Prepared, x: &State) -> Option<(Vector2<f64>, SMatrix<f64, 2, PARAMETERS>)> {
    let [fx, fy, cx, cy] = x.k;
    let (du, dv) = (o.design.x - cx, o.design.y - cy);
    let dp = Vector3::new(du / fx, dv / fy, 1.0);
    let rot = x.pose.rotation.to_rotation_matrix().into_inner();
    let t = x.pose.translation.vector;
    let d = rot * dp;
    let nd = o.normal.dot(&d);
    if nd.abs() < 1e-9 {
        return None;
    }
    let s = o.normal.dot(&(o.origin.coords - t)) / nd;
    let p = t + d * s;
    if !(s > 0.0 && p.z > 1e-9 && p.iter().all(|v| v.is_finite())) {
        return None;
    }
    let iz = 1.0 / p.z;
    let jpi = Matrix2x3::new(iz, 0.0, -p.x * iz * iz, 0.0, iz, -p.y * iz * iz);
    let a = Matrix3::identity() - d * o.normal.transpose() / nd;
    let sar = a * rot * s;
    let mut jx = SMatrix::<f64, 3, PARAMETERS>::zeros();
    jx.set_column(0, &(sar * Vector3::new(-du / (fx * fx), 0.0, 0.0)));
    jx.set_column(1, &(sar * Vector3::new(0.0, -dv / (fy * fy), 0.0)));
    jx.set_column(2, &(sar * Vector3::new(-1.0 / fx, 0.0, 0.0)));
    jx.set_column(3, &(sar * Vector3::new(0.0, -1.0 / fy, 0.0)));
    jx.fixed_view_mut::<3, 3>(0, 4).copy_from(&a);
    jx.fixed_view_mut::<3, 3>(0, 7)
        .copy_from(&(-a * p.cross_matrix()));
    let r = Vector2::new(o.m.x - p.x * iz, o.m.y - p.y * iz);
    Some((r, jpi * jx))
}

fn normal_equations(
    obs: &[Prepared],
    x: &State,
    principal_point: bool,
) -> Option<Normal<PARAMETERS>> {
    let mut cost = 0.0;
    let mut h = CalibrationCovariance::zeros();
    let mut g = CalibrationVector::zeros();
    for o in obs {
        let (r, j) = linearise(o, x)?;
        let wj = o.information * j;
        cost += r.dot(&(o.information * r));
        h += j.transpose() * wj;
        g += wj.transpose() * r;
    }
    if !principal_point {
        // Hold cx, cy: no coupling, unit information, no step.
        for i in 2..4 {
            h.row_mut(i).fill(0.0);
            h.column_mut(i).fill(0.0);
            h[(i, i)] = 1.0;
            g[i] = 0.0;
        }
    }
    cost.is_finite().then_some(Normal { cost, h, g })
}

/// Calibrates the projector from `views` of a flat board, the camera of
/// intrinsics `camera`, the pattern's design `design` (its dots' design
/// positions and the nominal intrinsics, the iteration's start with
/// `initial_cam_from_projector`).
///
/// # Errors
/// [`PerceptionError::InvalidParameter`] for a bad configuration, a dot
/// label outside the grid, a non-positive-definite covariance, or a start
/// where a ray misses its board; [`PerceptionError::NonFinite`] for a NaN
/// pixel, covariance, pose or intrinsic; [`PerceptionError::TooFewViews`]
/// below [`CalibrationConfig::min_views`] views with dots;
/// [`PerceptionError::TooFewPoints`] below
/// [`CalibrationConfig::min_dots`]; [`PerceptionError::Unobservable`]
/// when the data do not determine the parameters (one plane with the
/// principal point free); [`PerceptionError::NotConverged`].
pub fn calibrate_projector(
    views: &[BoardView],
    camera: &CameraIntrinsics,
    design: &BeamPattern,
    initial_cam_from_projector: &Isometry3<f64>,
    config: &CalibrationConfig,
) -> Result<ProjectorCalibration, PerceptionError> {
    if config.min_views < 2 || config.min_dots < 10 || config.max_iterations == 0 {
        return Err(PerceptionError::InvalidParameter {
            what: "calibration configuration",
            reason: "need min_views ≥ 2, min_dots ≥ 10, max_iterations ≥ 1",
        });
    }
    super::check_intrinsics(camera)?;
    let nominal = design.intrinsics();
    super::check_intrinsics(nominal)?;
    super::check_pose(initial_cam_from_projector, "initial cam_from_projector")?;
    let used_views = views.iter().filter(|v| !v.dots.is_empty()).count();
    if used_views < config.min_views {
        return Err(PerceptionError::TooFewViews {
            stage: STAGE,
            got: used_views,
            needed: config.min_views,
        });
    }
    let mut prepared = Vec::new();
    for v in views {
        super::check_pose(&v.cam_from_board, "cam_from_board")?;
        let normal = v.cam_from_board.rotation * Vector3::z();
        let origin = Point3::from(v.cam_from_board.translation.vector);
        for dot in &v.dots {
            let Some(beam) = design.dot(dot.row, dot.col) else {
                return Err(PerceptionError::InvalidParameter {
                    what: "board dot",
                    reason: "grid position outside the pattern",
                });
            };
            let obs = Observation::from_pixel(camera, dot.pixel, &dot.covariance)?;
            prepared.push(Prepared {
                design: beam.pixel,
                normal,
                origin,
                m: obs.normalized,
                information: obs.information,
            });
        }
    }
    if prepared.len() < config.min_dots {
        return Err(PerceptionError::TooFewPoints {
            stage: STAGE,
            got: prepared.len(),
            needed: config.min_dots,
        });
    }
    let pp = config.estimate_principal_point;
    let start = State {
        k: [nominal.fx, nominal.fy, nominal.cx, nominal.cy],
        pose: *initial_cam_from_projector,
    };
    let solution = minimise(
        start,
        |x| normal_equations(&prepared, x, pp),
        retract,
        |x, d| {
            // Relative to the focal length for the intrinsics, to the
            // baseline's size for the pose.
            let dk = d.fixed_rows::<4>(0).norm() / x.k[0].abs().max(1.0);
            let dp = d.fixed_rows::<3>(4).norm() / (1.0 + x.pose.translation.vector.norm())
                + d.fixed_rows::<3>(7).norm();
            dk + dp < 1e-13
        },
        &Settings {
            max_iterations: config.max_iterations,
            lambda: 1e-3,
            max_lambda: 1e12,
        },
    )
    .ok_or(PerceptionError::InvalidParameter {
        what: "initial projector parameters",
        reason: "a projector ray misses its board at the start",
    })?;
    let Normal { cost, h, g } = solution.normal;
    if !solution.converged && g.norm() > 1e-6 * (1.0 + cost) {
        return Err(PerceptionError::NotConverged { stage: STAGE });
    }
    // Observability on the information scaled to unit diagonal (pixels,
    // metres and radians compared).
    let dg = h.diagonal().map(|v| 1.0 / v.max(f64::MIN_POSITIVE).sqrt());
    let scaled =
        CalibrationCovariance::from_diagonal(&dg) * h * CalibrationCovariance::from_diagonal(&dg);
    let eig = scaled.symmetric_eigen().eigenvalues;
    let (lo, hi) = (eig.min(), eig.max());
    if lo.is_nan() || lo <= 1e-9 * hi {
        return Err(PerceptionError::Unobservable {
            stage: STAGE,
            ratio: lo / hi,
        });
    }
    let mut covariance = h.try_inverse().ok_or(PerceptionError::Unobservable {
        stage: STAGE,
        ratio: 0.0,
    })?;
    if !pp {
        for i in 2..4 {
            covariance.row_mut(i).fill(0.0);
            covariance.column_mut(i).fill(0.0);
        }
    }
    let covariance = 0.5 * (covariance + covariance.transpose());
    let [fx, fy, cx, cy] = solution.x.k;
    let intrinsics = CameraIntrinsics::try_new(nominal.width, nominal.height, fx, fy, cx, cy)
        .map_err(|_| PerceptionError::NotConverged { stage: STAGE })?
        .with_distortion(nominal.distortion);
    Ok(ProjectorCalibration {
        intrinsics,
        cam_from_projector: solution.x.pose,
        covariance,
        principal_point_estimated: pp,
        chi2: cost,
        dots: prepared.len(),
        iterations: solution.iterations,
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;
    use hotcell_hal::camera::Distortion;
    use rand::SeedableRng as _;
    use rand_chacha::ChaCha8Rng;

    fn camera() -> CameraIntrinsics {
        CameraIntrinsics::try_new(1280, 960, 1100.0, 1100.0, 639.5, 479.5)
            .unwrap()
            .with_distortion(Distortion {
                k1: -0.08,
                k2: 0.05,
                p1: 0.0002,
                p2: -0.0001,
                k3: 0.0,
            })
    }

    /// The sim cell's projector: 15 × 15 dots, 40 px pitch, f = 1400 px.
    fn projector(fx: f64, fy: f64) -> BeamPattern {
        let k = CameraIntrinsics::try_new(1024, 768, fx, fy, 511.5, 383.5).unwrap();
        BeamPattern::grid(15, 15, 40.0, k).unwrap()
    }

    /// The baseline: 0.12 m along the camera's y, toed in slightly.
    fn truth_pose() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.004, -0.12, 0.003),
            UnitQuaternion::from_euler_angles(0.02, -0.01, 0.005),
        )
    }

    fn board(i: usize) -> Isometry3<f64> {
        let ax = [-0.35, 0.0, 0.35, 0.2, -0.2, 0.05][i % 6];
        let ay = [0.3, -0.3, 0.1, 0.35, -0.25, 0.0][i % 6];
        let depth = [0.75, 0.85, 0.95, 0.8, 0.9, 1.0][i % 6];
        Isometry3::from_parts(
            Translation3::new(0.01 * i as f64, -0.06, depth),
            UnitQuaternion::from_euler_angles(core::f64::consts::PI + ax, ay, 0.1 * i as f64),
        )
    }

    fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
        use rand::Rng as _;
        let u1: f64 = rng.random_range(f64::EPSILON..1.0);
        let u2: f64 = rng.random_range(0.0..1.0);
        (-2.0 * u1.ln()).sqrt() * (core::f64::consts::TAU * u2).cos()
    }

    /// The dots of `pattern` at `pose` seen on each of `boards`, with
    /// isotropic pixel noise `sigma`.
    fn views(
        pattern: &BeamPattern,
        pose: &Isometry3<f64>,
        boards: &[Isometry3<f64>],
        sigma: f64,
        rng: &mut ChaCha8Rng,
    ) -> Vec<BoardView> {
        let k = camera();
        boards
            .iter()
            .map(|b| {
                let n = b.rotation * Vector3::z();
                let q = b.translation.vector;
                let o = pose.translation.vector;
                let dots = pattern
                    .dots()
                    .iter()
                    .filter_map(|d| {
                        let dir = pose.rotation * d.ray.into_inner();
                        let s = n.dot(&(q - o)) / n.dot(&dir);
                        let x = Point3::from(o + dir * s);
                        let px = k.project(&x).filter(|p| k.contains(*p))?;
                        let noise = Vector2::new(gaussian(rng), gaussian(rng)) * sigma;
                        Some(BoardDot {
                            row: d.row,
                            col: d.col,
                            pixel: px + noise,
                            covariance: Matrix2::identity() * (sigma * sigma).max(1e-4),
                        })
                    })
                    .collect();
                BoardView {
                    cam_from_board: *b,
                    dots,
                }
            })
            .collect()
    }

    /// A start off the truth by 5 mm, 1.5° and 3 % in focal length.
    fn start() -> (BeamPattern, Isometry3<f64>) {
        let off = Isometry3::from_parts(
            Translation3::new(0.003, -0.003, 0.0025),
            UnitQuaternion::from_axis_angle(
                &nalgebra::Unit::new_normalize(Vector3::new(0.3, -0.8, 0.5)),
                1.5f64.to_radians(),
            ),
        );
        (projector(1440.0, 1360.0), off * truth_pose())
    }

    #[test]
    fn noiseless_views_give_the_parameters_back() {
        let truth = projector(1400.0, 1400.0);
        let boards: Vec<_> = (0..6).map(board).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let v = views(&truth, &truth_pose(), &boards, 0.0, &mut rng);
        let (design, pose0) = start();
        for pp in [false, true] {
            let cfg = CalibrationConfig {
                estimate_principal_point: pp,
                ..CalibrationConfig::default()
            };
            let c = calibrate_projector(&v, &camera(), &design, &pose0, &cfg).unwrap();
            let e = c.error(truth.intrinsics(), &truth_pose());
            let rel_k = e.fixed_rows::<4>(0).norm() / 1400.0;
            let dt = e.fixed_rows::<3>(4).norm() / 0.12;
            let dr = e.fixed_rows::<3>(7).norm();
            println!(
                "principal point free {pp}: {} dots, {} iterations, relative errors \
                 intrinsics {rel_k:.1e}, baseline {dt:.1e}, rotation {dr:.1e} rad",
                c.dots, c.iterations
            );
            assert!(rel_k < 1e-9 && dt < 1e-9 && dr < 1e-9, "{e}");
            if !pp {
                // The calibrated pattern casts the true rays.
                let p = c.pattern(&design).unwrap();
                for (a, b) in p.dots().iter().zip(truth.dots()) {
                    assert!((a.ray.into_inner() - b.ray.into_inner()).norm() < 1e-10);
                }
            } else {
                assert!(c.pattern(&design).is_err());
            }
        }
    }

    #[test]
    fn noisy_errors_follow_the_predicted_covariance() {
        let truth = projector(1400.0, 1400.0);
        let boards: Vec<_> = (0..6).map(board).collect();
        let (design, pose0) = start();
        let trials = 100;
        for pp in [false, true] {
            let cfg = CalibrationConfig {
                estimate_principal_point: pp,
                ..CalibrationConfig::default()
            };
            let (mut chi2, mut res, mut dof, mut dfx2, mut sfx2) = (0.0, 0.0, 0.0, 0.0, 0.0);
            let mut free = 0;
            for seed in 0..trials {
                let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
                let v = views(&truth, &truth_pose(), &boards, 0.2, &mut rng);
                let c = calibrate_projector(&v, &camera(), &design, &pose0, &cfg).unwrap();
                let e = c.error(truth.intrinsics(), &truth_pose());
                chi2 += c.mahalanobis(&e);
                res += c.chi2;
                dof += c.degrees_of_freedom() as f64;
                dfx2 += e[0] * e[0];
                sfx2 += c.covariance[(0, 0)];
                free = c.free_parameters();
            }
            let n = trials as f64;
            let mean = chi2 / n;
            println!(
                "principal point free {pp}: parameter error χ² mean {mean:.2} ({free} expected, \
                 {trials} seeds); fx RMS error {:.3} px (predicted {:.3}); residual χ²/dof {:.3}",
                (dfx2 / n).sqrt(),
                (sfx2 / n).sqrt(),
                res / dof
            );
            // χ²_k mean over 100 trials: σ = √(2k/100) ≈ 0.4–0.45; ±2 is
            // about 4.5σ.
            let k = free as f64;
            assert!((k - 2.0..k + 2.0).contains(&mean), "χ² mean {mean}");
            assert!((0.97..1.03).contains(&(res / dof)), "{}", res / dof);
        }
    }

    #[test]
    fn degenerate_input_is_refused() {
        let truth = projector(1400.0, 1400.0);
        let (design, pose0) = start();
        let cfg = CalibrationConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let boards: Vec<_> = (0..4).map(board).collect();
        let v = views(&truth, &truth_pose(), &boards, 0.0, &mut rng);
        let k = camera();
        // One view.
        let e = calibrate_projector(&v[..1], &k, &design, &pose0, &cfg).unwrap_err();
        assert!(
            matches!(e, PerceptionError::TooFewViews { got: 1, .. }),
            "{e}"
        );
        // Too few dots.
        let few: Vec<BoardView> = v
            .iter()
            .map(|b| BoardView {
                cam_from_board: b.cam_from_board,
                dots: b.dots[..5].to_vec(),
            })
            .collect();
        let e = calibrate_projector(&few, &k, &design, &pose0, &cfg).unwrap_err();
        assert!(matches!(e, PerceptionError::TooFewPoints { .. }), "{e}");
        // Every view of one plane, the principal point free: a plane's
        // image fixes 8 of the 10 parameters.
        let same: Vec<_> = (0..4).map(|_| board(1)).collect();
        let coplanar = views(&truth, &truth_pose(), &same, 0.0, &mut rng);
        let free = CalibrationConfig {
            estimate_principal_point: true,
            ..cfg
        };
        let e = calibrate_projector(&coplanar, &k, &design, &pose0, &free).unwrap_err();
        assert!(matches!(e, PerceptionError::Unobservable { .. }), "{e}");
        // NaN pixel, pose, covariance.
        let mut nan = v.clone();
        nan[1].dots[7].pixel.y = f64::NAN;
        let e = calibrate_projector(&nan, &k, &design, &pose0, &cfg).unwrap_err();
        assert!(matches!(e, PerceptionError::NonFinite { .. }), "{e}");
        let mut nan = v.clone();
        nan[2].cam_from_board.translation.vector.x = f64::NAN;
        let e = calibrate_projector(&nan, &k, &design, &pose0, &cfg).unwrap_err();
        assert!(matches!(e, PerceptionError::NonFinite { .. }), "{e}");
        let mut nan = v.clone();
        nan[0].dots[0].covariance[(0, 0)] = f64::INFINITY;
        assert!(calibrate_projector(&nan, &k, &design, &pose0, &cfg).is_err());
        // A label outside the grid.
        let mut bad = v.clone();
        bad[0].dots[0].row = 15;
        let e = calibrate_projector(&bad, &k, &design, &pose0, &cfg).unwrap_err();
        assert!(matches!(e, PerceptionError::InvalidParameter { .. }), "{e}");
        // A start with the projector behind the boards.
        let behind = Isometry3::translation(0.0, 0.0, 3.0) * pose0;
        assert!(calibrate_projector(&v, &k, &design, &behind, &cfg).is_err());
        let bad_cfg = CalibrationConfig {
            min_views: 1,
            ..cfg
        };
        assert!(calibrate_projector(&v, &k, &design, &pose0, &bad_cfg).is_err());
    }
}
