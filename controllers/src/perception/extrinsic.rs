//! Online extrinsic estimation (paper §II.B): the hand camera's pose
//! relative to the structured-light sensor, the paper's HC1toC1 —
//! `hc_from_sl` here — re-estimated at every measurement from the range
//! map's 3-D points `X_c` (structured-light camera frame) and the same dots
//! seen in the hand camera's image, `x_hc`.
//!
//! # Method
//! Levenberg–Marquardt on the reprojection error in the hand camera,
//! weighted by its noise. Each observation is carried into undistorted
//! normalised coordinates `m` with its covariance `Σ_m`
//! ([`Observation::from_pixel`]); the model is `m = π(R·X + t)` with
//! `π(p) = (p.x/p.z, p.y/p.z)`. A point's own covariance `Σ_X` (from
//! triangulation, rank one along its projector ray) is projected into the
//! image and added, `Σ = Σ_m + J_π R Σ_X Rᵀ J_πᵀ` (first-order errors in
//! variables), so noisy range points are not over-trusted. The pose is
//! updated on the left, `hc_from_sl ← exp([δt; δθ]) · hc_from_sl`, with
//! the analytic Jacobian `∂m/∂[δt; δθ] = J_π [I | −[p]×]` at
//! `p = R·X + t`. The estimate's covariance is the inverse of the
//! Gauss–Newton information `Σᵢ Jᵢᵀ Σᵢ⁻¹ Jᵢ` at the solution, in the same
//! left tangent coordinates `[δt; δθ]` (m, rad; hand-camera frame): the
//! error `log(estimate · truth⁻¹)` is distributed `N(0, covariance)` to
//! first order, which the tests check by Monte Carlo.
//!
//! The start is the previous estimate (or the nominal mounting): the
//! sensors move between measurements but the estimate tracks them. The
//! basin is wide — the tests converge from 5 cm / 10° off — but not global;
//! a start on the wrong side of the scene is refused as not converged.

use hotcell_hal::camera::CameraIntrinsics;
use nalgebra::{
    Isometry3, Matrix2, Matrix2x3, Matrix3, Matrix6, Point2, Point3, Translation3, UnitQuaternion,
    Vector3, Vector6,
};

use super::PerceptionError;
use super::triangulate::Observation;

/// One 3-D point of the range map seen in the hand camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExtrinsicObservation {
    /// The point in the structured-light camera frame, m.
    pub point: Point3<f64>,
    /// Its covariance, m² (zero when it is treated as exact).
    pub point_covariance: Matrix3<f64>,
    /// Where the hand camera sees it, pixels (distorted image).
    pub pixel: Point2<f64>,
    /// The pixel's covariance, px².
    pub pixel_covariance: Matrix2<f64>,
}

/// Levenberg–Marquardt settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExtrinsicConfig {
    /// Fewest observations accepted (at least 4).
    pub min_points: usize,
    /// Iteration limit.
    pub max_iterations: usize,
    /// Converged when a step's rotation (rad) plus translation (m) is
    /// below this.
    pub step_tolerance: f64,
}

impl Default for ExtrinsicConfig {
    fn default() -> Self {
        Self {
            min_points: 6,
            max_iterations: 50,
            step_tolerance: 1e-12,
        }
    }
}

/// The estimated hand camera pose with its covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExtrinsicEstimate {
    /// HC1toC1: points of the structured-light frame into the hand camera
    /// frame.
    pub hc_from_sl: Isometry3<f64>,
    /// Covariance of the left perturbation `[δt; δθ]` (m, rad; hand-camera
    /// frame).
    pub covariance: Matrix6<f64>,
    /// Sum of squared normalised residuals at the solution (χ² with
    /// `2n − 6` degrees of freedom when the noise model holds).
    pub chi2: f64,
    /// Observations used.
    pub points: usize,
    /// Iterations taken.
    pub iterations: usize,
}

impl ExtrinsicEstimate {
    /// Standard deviation of the translation, m (root of the trace of its
    /// covariance block).
    #[must_use]
    pub fn translation_sigma(&self) -> f64 {
        self.covariance.fixed_view::<3, 3>(0, 0).trace().sqrt()
    }

    /// Standard deviation of the rotation, rad (root of the trace of its
    /// covariance block).
    #[must_use]
    pub fn rotation_sigma(&self) -> f64 {
        self.covariance.fixed_view::<3, 3>(3, 3).trace().sqrt()
    }
}

/// The left-perturbation error `[δt; δθ]` taking `truth` to `estimate`,
/// `log(estimate · truth⁻¹)` to first order (m, rad).
#[must_use]
pub fn pose_error(estimate: &Isometry3<f64>, truth: &Isometry3<f64>) -> Vector6<f64> {
    let d = estimate * truth.inverse();
    let w = d.rotation.scaled_axis();
    let t = d.translation.vector;
    Vector6::new(t.x, t.y, t.z, w.x, w.y, w.z)
}

/// The left update `exp([δt; δθ]) · pose` (to first order in the
/// translation, exact in the rotation).
fn retract(pose: &Isometry3<f64>, delta: &Vector6<f64>) -> Isometry3<f64> {
    let dt = Vector3::new(delta[0], delta[1], delta[2]);
    let dr = UnitQuaternion::from_scaled_axis(Vector3::new(delta[3], delta[4], delta[5]));
    Isometry3::from_parts(Translation3::from(dt), dr) * pose
}

/// A prepared observation: normalised coordinates and their covariance.
struct Prepared {
    point: Point3<f64>,
    point_covariance: Matrix3<f64>,
    m: Point2<f64>,
    m_covariance: Matrix2<f64>,
}

/// Residual `m − π(p)`, its Jacobian with respect to `[δt; δθ]` (of the
/// model, sign included) and its information, at `pose`.
fn linearise(
    o: &Prepared,
    pose: &Isometry3<f64>,
) -> Option<(
    nalgebra::Vector2<f64>,
    nalgebra::Matrix2x6<f64>,
    Matrix2<f64>,
)> {
    let p = pose * o.point;
    if p.z.is_nan() || p.z <= 1e-9 {
        return None;
    }
    let iz = 1.0 / p.z;
    let jpi = Matrix2x3::new(iz, 0.0, -p.x * iz * iz, 0.0, iz, -p.y * iz * iz);
    let r = nalgebra::Vector2::new(o.m.x - p.x * iz, o.m.y - p.y * iz);
    let mut jp = nalgebra::Matrix3x6::<f64>::zeros();
    jp.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&Matrix3::identity());
    jp.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-p.coords.cross_matrix()));
    let j = jpi * jp;
    let rot = pose.rotation.to_rotation_matrix().into_inner();
    let cov = o.m_covariance + jpi * rot * o.point_covariance * rot.transpose() * jpi.transpose();
    let info = cov.try_inverse()?;
    Some((r, j, info))
}

/// Cost, information matrix and gradient at `pose`.
fn normal_equations(
    obs: &[Prepared],
    pose: &Isometry3<f64>,
) -> Option<(f64, Matrix6<f64>, Vector6<f64>)> {
    let mut cost = 0.0;
    let mut h = Matrix6::zeros();
    let mut g = Vector6::zeros();
    for o in obs {
        let (r, j, info) = linearise(o, pose)?;
        cost += (r.transpose() * info * r)[(0, 0)];
        h += j.transpose() * info * j;
        g += j.transpose() * info * r;
    }
    Some((cost, h, g))
}

/// Estimates HC1toC1 (`hc_from_sl`) from `observations` of range points in
/// the hand camera of intrinsics `k`, starting from `initial`.
///
/// # Errors
/// [`PerceptionError::TooFewPoints`] below [`ExtrinsicConfig::min_points`];
/// [`PerceptionError::NonFinite`] for a NaN point, pixel, covariance or
/// start; [`PerceptionError::InvalidParameter`] for a bad configuration, a
/// covariance that is not positive definite, or a point behind the hand
/// camera at the start; [`PerceptionError::Collinear`] when the pose is
/// not observable from the points (all on a line through the camera, or
/// too few distinct); [`PerceptionError::NotConverged`] when the
/// iteration does not settle.
pub fn estimate_hc_from_sl(
    observations: &[ExtrinsicObservation],
    k: &CameraIntrinsics,
    initial: &Isometry3<f64>,
    config: &ExtrinsicConfig,
) -> Result<ExtrinsicEstimate, PerceptionError> {
    const STAGE: &str = "extrinsic estimation";
    if config.min_points < 4
        || config.max_iterations == 0
        || config.step_tolerance.is_nan()
        || config.step_tolerance <= 0.0
    {
        return Err(PerceptionError::InvalidParameter {
            what: "extrinsic configuration",
            reason: "need min_points ≥ 4, max_iterations ≥ 1, a positive tolerance",
        });
    }
    super::check_pose(initial, "initial hc_from_sl")?;
    if observations.len() < config.min_points {
        return Err(PerceptionError::TooFewPoints {
            stage: STAGE,
            got: observations.len(),
            needed: config.min_points,
        });
    }
    let mut prepared = Vec::with_capacity(observations.len());
    for o in observations {
        if !(o.point.coords.iter().all(|v| v.is_finite())
            && o.point_covariance.iter().all(|v| v.is_finite()))
        {
            return Err(PerceptionError::NonFinite {
                what: "range point",
            });
        }
        let obs = Observation::from_pixel(k, o.pixel, &o.pixel_covariance)?;
        prepared.push(Prepared {
            point: o.point,
            point_covariance: o.point_covariance,
            m: obs.normalized,
            m_covariance: obs.covariance,
        });
    }
    let solution = super::lm::minimise(
        *initial,
        |pose| {
            normal_equations(&prepared, pose).map(|(cost, h, g)| super::lm::Normal { cost, h, g })
        },
        retract,
        |pose, step| {
            let size = step.fixed_rows::<3>(0).norm() + step.fixed_rows::<3>(3).norm();
            size < config.step_tolerance * (1.0 + pose.translation.vector.norm())
        },
        &super::lm::Settings {
            max_iterations: config.max_iterations,
            lambda: 1e-4,
            max_lambda: 1e12,
        },
    )
    .ok_or(PerceptionError::InvalidParameter {
        what: "initial hc_from_sl",
        reason: "a point lies behind the hand camera",
    })?;
    let (pose, iterations) = (solution.x, solution.iterations);
    let super::lm::Normal { cost, h, g } = solution.normal;
    if !solution.converged && g.norm() > 1e-6 * (1.0 + cost) {
        return Err(PerceptionError::NotConverged { stage: STAGE });
    }
    // Observability: the information matrix must be well conditioned
    // (scaled to unit diagonal, so metres and radians compare).
    let d = h.diagonal().map(|v| 1.0 / v.max(f64::MIN_POSITIVE).sqrt());
    let scaled = Matrix6::from_diagonal(&d) * h * Matrix6::from_diagonal(&d);
    let eig = scaled.symmetric_eigen().eigenvalues;
    let (lo, hi) = (eig.min(), eig.max());
    if lo.is_nan() || lo <= 1e-9 * hi {
        return Err(PerceptionError::Collinear {
            stage: STAGE,
            ratio: lo / hi,
        });
    }
    let covariance = h.try_inverse().ok_or(PerceptionError::Collinear {
        stage: STAGE,
        ratio: 0.0,
    })?;
    let covariance = 0.5 * (covariance + covariance.transpose());
    Ok(ExtrinsicEstimate {
        hc_from_sl: pose,
        covariance,
        chi2: cost,
        points: prepared.len(),
        iterations,
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;
    use hotcell_hal::camera::Distortion;
    use rand::SeedableRng as _;
    use rand_chacha::ChaCha8Rng;

    fn hand_camera() -> CameraIntrinsics {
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

    /// A nominal mounting: the hand camera 0.25 m beside the sensor,
    /// turned 12° towards it.
    fn nominal() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(-0.25, 0.03, 0.02),
            UnitQuaternion::from_euler_angles(0.02, 0.21, -0.01),
        )
    }

    /// A range map: the front of a pipe (r = 0.15 m, axis along x, 0.95 m
    /// deep) on the projector's 15 × 15 grid, points with a covariance
    /// along their projector ray.
    fn range_points() -> Vec<(Point3<f64>, Matrix3<f64>)> {
        let mut out = Vec::new();
        let proj = Vector3::new(0.0, -0.12, 0.0);
        for i in -7..=7 {
            for j in -7..=7 {
                let d = Vector3::new(f64::from(i) * 0.0286, f64::from(j) * 0.0286, 1.0).normalize();
                // Ray o + s·d against the cylinder y'² + (z − 0.95)² = r².
                let (oy, oz) = (proj.y, proj.z - 0.95);
                let a = d.y * d.y + d.z * d.z;
                let b = 2.0 * (oy * d.y + oz * d.z);
                let c = oy * oy + oz * oz - 0.15 * 0.15;
                let disc = b * b - 4.0 * a * c;
                let s = if disc > 0.0 {
                    (-b - disc.sqrt()) / (2.0 * a)
                } else {
                    // Misses the pipe: the wall behind at 1.3 m.
                    (1.3 - proj.z) / d.z
                };
                let p = Point3::from(proj + d * s);
                out.push((p, d * d.transpose() * (0.4e-3f64).powi(2)));
            }
        }
        out
    }

    fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
        use rand::Rng as _;
        // Box–Muller.
        let u1: f64 = rng.random_range(f64::EPSILON..1.0);
        let u2: f64 = rng.random_range(0.0..1.0);
        (-2.0 * u1.ln()).sqrt() * (core::f64::consts::TAU * u2).cos()
    }

    /// Observations of the range points by the hand camera at `truth`,
    /// pixel noise `sigma_px`, point noise along the rays when `point_noise`.
    fn observe(
        truth: &Isometry3<f64>,
        sigma_px: f64,
        point_noise: bool,
        rng: &mut ChaCha8Rng,
    ) -> Vec<ExtrinsicObservation> {
        let k = hand_camera();
        range_points()
            .into_iter()
            .filter_map(|(x, cov)| {
                let px = k.project(&(truth * x)).filter(|p| k.contains(*p))?;
                let noise = nalgebra::Vector2::new(gaussian(rng), gaussian(rng)) * sigma_px;
                let (point, point_covariance) = if point_noise {
                    // Rank one along the ray: σ_t · unit ray.
                    let sd = cov.trace().sqrt();
                    let dir = (x.coords - Vector3::new(0.0, -0.12, 0.0)).normalize();
                    (x + dir * sd * gaussian(rng), cov)
                } else {
                    (x, Matrix3::zeros())
                };
                Some(ExtrinsicObservation {
                    point,
                    point_covariance,
                    pixel: px + noise,
                    pixel_covariance: Matrix2::identity() * (sigma_px * sigma_px).max(1e-6),
                })
            })
            .collect()
    }

    fn perturbed(truth: &Isometry3<f64>, mm: f64, deg: f64) -> Isometry3<f64> {
        let t = Vector3::new(0.6, -0.5, 0.62).normalize() * mm * 1e-3;
        let axis = nalgebra::Unit::new_normalize(Vector3::new(-0.3, 0.8, 0.5));
        Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_axis_angle(&axis, deg.to_radians()),
        ) * truth
    }

    #[test]
    fn recovers_a_perturbed_extrinsic_on_noiseless_data() {
        let truth = nominal();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let obs = observe(&truth, 0.0, false, &mut rng);
        assert!(obs.len() > 150, "{} points seen", obs.len());
        for (mm, deg) in [(5.0, 2.0), (50.0, 10.0)] {
            let start = perturbed(&truth, mm, deg);
            let e = estimate_hc_from_sl(&obs, &hand_camera(), &start, &ExtrinsicConfig::default())
                .unwrap();
            let err = pose_error(&e.hc_from_sl, &truth);
            let (dt, dr) = (err.fixed_rows::<3>(0).norm(), err.fixed_rows::<3>(3).norm());
            println!(
                "start {mm} mm / {deg}°: error {:.2e} mm, {:.2e}°, {} iterations",
                dt * 1e3,
                dr.to_degrees(),
                e.iterations
            );
            assert!(dt < 0.5e-3 && dr < 0.1f64.to_radians());
            // Noiseless: far below the requirement.
            assert!(dt < 1e-7 && dr < 1e-7, "{dt} {dr}");
        }
    }

    #[test]
    fn noisy_errors_follow_the_predicted_covariance() {
        let truth = nominal();
        let trials = 200;
        for point_noise in [false, true] {
            let (mut chi2_sum, mut res_sum, mut dof_sum) = (0.0, 0.0, 0.0);
            let (mut dt2, mut dr2, mut st2, mut sr2) = (0.0, 0.0, 0.0, 0.0);
            for seed in 0..trials {
                let mut rng = ChaCha8Rng::seed_from_u64(1000 + seed);
                let obs = observe(&truth, 0.3, point_noise, &mut rng);
                let start = perturbed(&truth, 5.0, 2.0);
                let e =
                    estimate_hc_from_sl(&obs, &hand_camera(), &start, &ExtrinsicConfig::default())
                        .unwrap();
                let err = pose_error(&e.hc_from_sl, &truth);
                let info = e.covariance.try_inverse().unwrap();
                chi2_sum += (err.transpose() * info * err)[(0, 0)];
                res_sum += e.chi2;
                dof_sum += (2 * e.points - 6) as f64;
                dt2 += err.fixed_rows::<3>(0).norm_squared();
                dr2 += err.fixed_rows::<3>(3).norm_squared();
                st2 += e.translation_sigma().powi(2);
                sr2 += e.rotation_sigma().powi(2);
            }
            let n = trials as f64;
            let mean = chi2_sum / n;
            println!(
                "point noise {point_noise}: normalised error χ² mean {mean:.2} (6 expected, {trials} seeds); \
                 translation RMS {:.3} mm (predicted {:.3}), rotation RMS {:.4}° (predicted {:.4}); \
                 residual χ²/dof {:.3}",
                (dt2 / n).sqrt() * 1e3,
                (st2 / n).sqrt() * 1e3,
                (dr2 / n).sqrt().to_degrees(),
                (sr2 / n).sqrt().to_degrees(),
                res_sum / dof_sum
            );
            // χ²₆ mean over 200 trials: σ = √(12/200) ≈ 0.24; ±1 is 4σ.
            assert!((5.0..7.0).contains(&mean), "χ² mean {mean}");
            assert!((0.95..1.05).contains(&(res_sum / dof_sum)));
        }
    }

    #[test]
    fn degenerate_input_is_refused() {
        let truth = nominal();
        let k = hand_camera();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let obs = observe(&truth, 0.0, false, &mut rng);
        let cfg = ExtrinsicConfig::default();
        assert!(matches!(
            estimate_hc_from_sl(&obs[..4], &k, &truth, &cfg),
            Err(PerceptionError::TooFewPoints { .. })
        ));
        let mut nan = obs.clone();
        nan[3].pixel.x = f64::NAN;
        assert!(matches!(
            estimate_hc_from_sl(&nan, &k, &truth, &cfg),
            Err(PerceptionError::NonFinite { .. })
        ));
        let mut nan = obs.clone();
        nan[5].point.z = f64::INFINITY;
        assert!(matches!(
            estimate_hc_from_sl(&nan, &k, &truth, &cfg),
            Err(PerceptionError::NonFinite { .. })
        ));
        // Every point on one line: the rotation about it is unobservable.
        let line: Vec<ExtrinsicObservation> = (0..20)
            .map(|i| {
                let point = Point3::new(-0.2 + 0.02 * f64::from(i), 0.0, 1.0);
                ExtrinsicObservation {
                    point,
                    point_covariance: Matrix3::zeros(),
                    pixel: k.project(&(truth * point)).unwrap(),
                    pixel_covariance: Matrix2::identity() * 0.01,
                }
            })
            .collect();
        let e = estimate_hc_from_sl(&line, &k, &truth, &cfg).unwrap_err();
        assert!(matches!(e, PerceptionError::Collinear { .. }), "{e}");
        let behind = Isometry3::translation(0.0, 0.0, -5.0) * truth;
        assert!(matches!(
            estimate_hc_from_sl(&obs, &k, &behind, &cfg),
            Err(PerceptionError::InvalidParameter { .. })
        ));
        let bad_cfg = ExtrinsicConfig {
            step_tolerance: f64::NAN,
            ..cfg
        };
        assert!(estimate_hc_from_sl(&obs, &k, &truth, &bad_cfg).is_err());
    }
}
