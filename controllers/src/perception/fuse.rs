//! Cylinder models in the robot base frame with their joint covariance:
//! the camera-frame fit carried through the kinematic chain with the
//! chain's own uncertainty, and several views' models fused and checked
//! against each other.
//!
//! # Parameters
//! A model is stated at a reference frame `base_from_ref` whose origin is
//! on the axis and whose z is along it: `φ = (u, v, α, β, r)`, the axis
//! crossing the reference's xy plane at `(u, v, 0)` with its direction
//! along `(α, β, 1)`, and the radius `r` ([`local_parameters`],
//! [`from_local`]). At the reference itself `φ = (0, 0, 0, 0, r)`.
//!
//! # The chain's uncertainty
//! `base_from_cam` (the paper's B1toC1) is known up to a small right
//! perturbation `δ = (t, ω)` in the camera frame (m, rad): the camera's
//! actual pose is `base_from_cam · (Translation(t), exp(ω))`, with
//! covariance `Σ_δ` (6 × 6). For a pan/tilt head it is its angles' error
//! through the head's kinematics (`scan::SensorGeometry::chain_covariance`:
//! a quantising encoder leaves a uniform error of ± half a count, σ =
//! count/√12). The fit's noise and the chain's are independent:
//! `Σ_φ = J_θ Σ_θ J_θᵀ + J_δ Σ_δ J_δᵀ`, with `θ` the fit's camera-frame
//! local parameters ([`super::cylinder::CylinderFit::covariance`]) and both
//! Jacobians taken by central differences of the exact map (checked
//! against the closed form and against sampling in the tests).
//!
//! # Fusion
//! Views at different pan/tilt angles carry independent fit noise and
//! independent encoder errors. [`fuse`] is the information-weighted mean
//! of their models, re-linearised at the result until it stops moving;
//! [`disagreement`] is the squared Mahalanobis distance between two
//! models (χ² with 5 degrees of freedom when both are right), the check a
//! found model must pass against its re-measurement.

use nalgebra::{
    Isometry3, Matrix3, Matrix5, Matrix6, Point3, Translation3, Unit, UnitQuaternion, Vector3,
    Vector5, Vector6,
};

use super::cylinder::CylinderFit;
use super::{CylinderMeasurement, PerceptionError};

/// The step of the central differences (m for positions, rad for
/// angles): the maps are smooth on the scale of metres and radians, so the
/// truncation error (∝ h²) and the rounding error (∝ ε/h) are both far
/// below 1e-8 of the result.
const STEP: f64 = 1e-6;

/// The frame a model is stated at: origin `point`, z along `dir`.
#[must_use]
pub fn cylinder_frame(point: &Point3<f64>, dir: &Unit<Vector3<f64>>) -> Isometry3<f64> {
    let rotation = UnitQuaternion::rotation_between(&Vector3::z(), dir).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), core::f64::consts::PI)
    });
    Isometry3::from_parts(Translation3::from(point.coords), rotation)
}

/// The local parameters `(u, v, α, β, r)` at `base_from_ref` of the
/// cylinder with axis through `point` along `dir` (base frame) and radius
/// `radius`; `None` when the axis is (nearly) perpendicular to the
/// reference's.
#[must_use]
pub fn local_parameters(
    base_from_ref: &Isometry3<f64>,
    point: &Point3<f64>,
    dir: &Vector3<f64>,
    radius: f64,
) -> Option<Vector5<f64>> {
    let p = base_from_ref.inverse_transform_point(point);
    let d = base_from_ref.inverse_transform_vector(dir);
    if !d.z.is_finite() || d.z.abs() <= 1e-9 * d.norm() {
        return None;
    }
    let x = p - d * (p.z / d.z);
    Some(Vector5::new(x.x, x.y, d.x / d.z, d.y / d.z, radius))
}

/// The cylinder of the local parameters `phi` at `base_from_ref`: (axis
/// point on the reference's xy plane, direction, radius), base frame.
#[must_use]
pub fn from_local(
    base_from_ref: &Isometry3<f64>,
    phi: &Vector5<f64>,
) -> (Point3<f64>, Unit<Vector3<f64>>, f64) {
    let p = base_from_ref * Point3::new(phi[0], phi[1], 0.0);
    let d = Unit::new_normalize(base_from_ref.rotation * Vector3::new(phi[2], phi[3], 1.0));
    (p, d, phi[4])
}

/// `base_from_cam` moved by the right perturbation `delta = (t, ω)`.
#[must_use]
pub fn perturbed(base_from_cam: &Isometry3<f64>, delta: &Vector6<f64>) -> Isometry3<f64> {
    base_from_cam
        * Isometry3::from_parts(
            Translation3::new(delta[0], delta[1], delta[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(delta[3], delta[4], delta[5])),
        )
}

/// The covariance of the local parameters at `base_from_ref` of `fit`
/// (camera frame) seen through `base_from_cam`, whose right perturbation
/// has covariance `chain` (camera frame; zero: an exact chain).
#[must_use]
pub fn base_covariance(
    fit: &CylinderFit,
    base_from_cam: &Isometry3<f64>,
    chain: &Matrix6<f64>,
    base_from_ref: &Isometry3<f64>,
) -> Matrix5<f64> {
    let c = &fit.cylinder;
    let (e1, e2) = c.basis();
    let eval = |theta: &Vector5<f64>, delta: &Vector6<f64>| -> Vector5<f64> {
        let m = c.retract(theta, &e1, &e2);
        let pose = perturbed(base_from_cam, delta);
        local_parameters(
            base_from_ref,
            &(pose * m.axis_point),
            &(pose.rotation * m.axis_dir.into_inner()),
            m.radius,
        )
        .unwrap_or_else(Vector5::zeros)
    };
    let (t0, d0) = (Vector5::zeros(), Vector6::zeros());
    let mut jt = Matrix5::zeros();
    for i in 0..5 {
        let mut h = Vector5::zeros();
        h[i] = STEP;
        jt.set_column(
            i,
            &((eval(&(t0 + h), &d0) - eval(&(t0 - h), &d0)) / (2.0 * STEP)),
        );
    }
    let mut jd = nalgebra::Matrix5x6::zeros();
    if chain.iter().any(|v| *v != 0.0) {
        for i in 0..6 {
            let mut h = Vector6::zeros();
            h[i] = STEP;
            jd.set_column(
                i,
                &((eval(&t0, &(d0 + h)) - eval(&t0, &(d0 - h))) / (2.0 * STEP)),
            );
        }
    }
    let s = jt * fit.covariance * jt.transpose() + jd * chain * jd.transpose();
    0.5 * (s + s.transpose())
}

/// The 3-D covariances of the axis point across the axis and of the axis
/// direction (both rank 2) from the local covariance `cov` at
/// `base_from_ref`.
#[must_use]
pub fn axis_covariances(
    base_from_ref: &Isometry3<f64>,
    cov: &Matrix5<f64>,
) -> (Matrix3<f64>, Matrix3<f64>) {
    let r = base_from_ref.rotation.to_rotation_matrix().into_inner();
    let f = r.fixed_view::<3, 2>(0, 0).into_owned();
    let cp = cov.fixed_view::<2, 2>(0, 0).into_owned();
    let cd = cov.fixed_view::<2, 2>(2, 2).into_owned();
    (f * cp * f.transpose(), f * cd * f.transpose())
}

/// `m`'s model as local parameters at `base_from_ref` with their
/// covariance; `None` when its axis is perpendicular to the reference's.
#[must_use]
pub fn reframe(
    m: &CylinderMeasurement,
    base_from_ref: &Isometry3<f64>,
) -> Option<(Vector5<f64>, Matrix5<f64>)> {
    let own = &m.base_from_cylinder;
    let eval = |phi: &Vector5<f64>| {
        let (p, d, r) = from_local(own, phi);
        local_parameters(base_from_ref, &p, &d.into_inner(), r)
    };
    let phi0 = Vector5::new(0.0, 0.0, 0.0, 0.0, m.radius);
    let x = eval(&phi0)?;
    let mut j = Matrix5::zeros();
    for i in 0..5 {
        let mut h = Vector5::zeros();
        h[i] = STEP;
        j.set_column(
            i,
            &((eval(&(phi0 + h))? - eval(&(phi0 - h))?) / (2.0 * STEP)),
        );
    }
    let s = j * m.covariance * j.transpose();
    Some((x, 0.5 * (s + s.transpose())))
}

/// The squared Mahalanobis distance between the models `a` and `b`, at
/// `a`'s frame with the sum of their covariances (independent errors): χ²
/// with 5 degrees of freedom when both models and their covariances are
/// right. `None` when it cannot be stated (axes perpendicular, a singular
/// covariance, non-finite values).
#[must_use]
pub fn disagreement(a: &CylinderMeasurement, b: &CylinderMeasurement) -> Option<f64> {
    let (xb, sb) = reframe(b, &a.base_from_cylinder)?;
    let xa = Vector5::new(0.0, 0.0, 0.0, 0.0, a.radius);
    let d = xb - xa;
    let w = (a.covariance + sb).try_inverse()?;
    let m2 = (d.transpose() * w * d)[(0, 0)];
    m2.is_finite().then_some(m2)
}

/// The information-weighted fusion of `models` (independent views of one
/// cylinder, each with its full base-frame covariance): the last model's
/// range map, camera fit and diagnostics, with the fused axis, radius and
/// covariances; its axis point is the fused axis' crossing of the last
/// model's cross-section plane.
///
/// # Errors
/// [`PerceptionError::TooFewViews`] without a model,
/// [`PerceptionError::Unobservable`] when a covariance or the fused
/// information cannot be inverted or a model's axis is perpendicular to
/// the last one's.
pub fn fuse(models: &[CylinderMeasurement]) -> Result<CylinderMeasurement, PerceptionError> {
    let last = models.last().ok_or(PerceptionError::TooFewViews {
        stage: "model fusion",
        got: 0,
        needed: 1,
    })?;
    let unobservable = PerceptionError::Unobservable {
        stage: "model fusion",
        ratio: 0.0,
    };
    let information =
        |frame: &Isometry3<f64>| -> Result<(Matrix5<f64>, Vector5<f64>), PerceptionError> {
            let (mut info, mut b) = (Matrix5::zeros(), Vector5::zeros());
            for m in models {
                let (x, s) = reframe(m, frame).ok_or_else(|| unobservable.clone())?;
                let w = s.try_inverse().ok_or_else(|| unobservable.clone())?;
                info += w;
                b += w * x;
            }
            Ok((info, b))
        };
    let mut frame = last.base_from_cylinder;
    let mut radius = last.radius;
    for _ in 0..6 {
        let (info, b) = information(&frame)?;
        let cov = info.try_inverse().ok_or_else(|| unobservable.clone())?;
        let x = cov * b;
        let (p, d, r) = from_local(&frame, &x);
        frame = cylinder_frame(&p, &d);
        radius = r;
        if x.fixed_rows::<4>(0).norm() < 1e-12 {
            break;
        }
    }
    let (info, _) = information(&frame)?;
    let cov = info.try_inverse().ok_or_else(|| unobservable.clone())?;
    let cov = 0.5 * (cov + cov.transpose());
    if !(cov.iter().all(|v| v.is_finite()) && radius.is_finite()) {
        return Err(PerceptionError::NonFinite {
            what: "fused model",
        });
    }
    let (axis_point_covariance, axis_dir_covariance) = axis_covariances(&frame, &cov);
    let mut out = last.clone();
    out.base_from_cylinder = frame;
    out.axis_point = Point3::from(frame.translation.vector);
    out.axis_dir = Unit::new_normalize(frame.rotation * Vector3::z());
    out.radius = radius;
    out.radius_sigma = cov[(4, 4)].max(0.0).sqrt();
    out.covariance = cov;
    out.axis_point_covariance = axis_point_covariance;
    out.axis_dir_covariance = axis_dir_covariance;
    out.views = models.iter().map(|m| m.views).sum();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::cylinder::Cylinder;
    use crate::perception::{Diagnostics, to_base};
    use approx::assert_relative_eq;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn base_from_cam() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.3, -0.2, 1.1),
            UnitQuaternion::from_euler_angles(0.4, -0.3, 1.2),
        )
    }

    /// A symmetric positive definite 5 × 5 of scale `s²`.
    fn spd(s: f64) -> Matrix5<f64> {
        let a = Matrix5::from_fn(|i, j| ((i * 7 + j * 3) % 5) as f64 * 0.1 + f64::from(i == j));
        a * a.transpose() * s * s
    }

    fn fit(cov: Matrix5<f64>) -> CylinderFit {
        CylinderFit {
            cylinder: Cylinder {
                axis_point: Point3::new(0.02, -0.01, 0.9),
                axis_dir: Unit::new_normalize(Vector3::new(1.0, 0.1, -0.05)),
                radius: 0.15,
            },
            covariance: cov,
            extent: [-0.1, 0.16],
            inliers: Vec::new(),
            normalized_rms: 1.0,
            iterations: 1,
        }
    }

    fn measurement(cov: Matrix5<f64>, chain: &Matrix6<f64>) -> CylinderMeasurement {
        to_base(
            fit(cov),
            Vec::new(),
            &base_from_cam(),
            chain,
            Diagnostics::default(),
        )
    }

    fn normal(rng: &mut ChaCha8Rng) -> f64 {
        // Box–Muller.
        let (u, v): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
        (-2.0 * u.ln()).sqrt() * (core::f64::consts::TAU * v).cos()
    }

    #[test]
    fn local_parameters_invert_from_local() {
        let frame = cylinder_frame(
            &Point3::new(0.5, 0.1, 0.3),
            &Unit::new_normalize(Vector3::new(0.2, 1.0, 0.1)),
        );
        let phi = Vector5::new(1e-3, -2e-3, 0.01, -0.02, 0.15);
        let (p, d, r) = from_local(&frame, &phi);
        let back = local_parameters(&frame, &(p + d.into_inner() * 0.37), &(-d.into_inner()), r);
        assert_relative_eq!(back.unwrap(), phi, epsilon = 1e-12);
        // An axis across the reference's has no crossing.
        let across = frame.rotation * Vector3::x();
        assert!(local_parameters(&frame, &p, &across, r).is_none());
    }

    /// Without a chain error the base-frame covariances are the fit's
    /// rotated into the base frame, the axis point moved to the middle of
    /// the extent (the closed form: across-axis offsets grow by `mid` times
    /// the tilts).
    #[test]
    fn an_exact_chain_rotates_the_fits_covariance() {
        let cov = spd(1e-4);
        let m = measurement(cov, &Matrix6::zeros());
        let f = fit(cov);
        let (e1, e2) = f.cylinder.basis();
        let basis = nalgebra::Matrix3x2::from_columns(&[e1, e2]);
        let mid = 0.5 * (f.extent[0] + f.extent[1]);
        let mut jp = nalgebra::Matrix2x5::<f64>::zeros();
        jp[(0, 0)] = 1.0;
        jp[(1, 1)] = 1.0;
        jp[(0, 2)] = mid;
        jp[(1, 3)] = mid;
        let r = base_from_cam().rotation.to_rotation_matrix().into_inner();
        let p = r * basis * (jp * cov * jp.transpose()) * basis.transpose() * r.transpose();
        let ab = cov.fixed_view::<2, 2>(2, 2).into_owned();
        let d = r * basis * ab * basis.transpose() * r.transpose();
        assert_relative_eq!(
            m.axis_point_covariance,
            p,
            epsilon = 1e-14,
            max_relative = 1e-6
        );
        assert_relative_eq!(
            m.axis_dir_covariance,
            d,
            epsilon = 1e-14,
            max_relative = 1e-6
        );
        assert_relative_eq!(m.radius_sigma, cov[(4, 4)].sqrt(), max_relative = 1e-6);
        assert_eq!(m.views, 1);
    }

    /// The chain's part of the covariance is what sampling the chain's
    /// perturbation gives (the fit exact).
    #[test]
    fn the_chains_covariance_matches_sampling() {
        let l = Matrix6::from_fn(|i, j| {
            if j <= i {
                (((i * 5 + j * 11) % 7) as f64 + 1.0) * if i < 3 { 2e-4 } else { 5e-4 }
            } else {
                0.0
            }
        });
        let chain = l * l.transpose();
        let m = measurement(Matrix5::zeros(), &chain);
        let f = fit(Matrix5::zeros());
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let n = 20_000;
        let mut samples = Vec::with_capacity(n);
        for _ in 0..n {
            let z = Vector6::from_fn(|_, _| normal(&mut rng));
            let pose = perturbed(&base_from_cam(), &(l * z));
            let c = &f.cylinder;
            let x = local_parameters(
                &m.base_from_cylinder,
                &(pose * c.axis_point),
                &(pose.rotation * c.axis_dir.into_inner()),
                c.radius,
            )
            .unwrap();
            samples.push(x);
        }
        let mean = samples.iter().sum::<Vector5<f64>>() / n as f64;
        let sample = samples
            .iter()
            .map(|x| (x - mean) * (x - mean).transpose())
            .sum::<Matrix5<f64>>()
            / (n - 1) as f64;
        for i in 0..4 {
            let (s, p) = (sample[(i, i)], m.covariance[(i, i)]);
            assert!(p > 0.0 && (s / p - 1.0).abs() < 0.05, "{i}: {s} vs {p}");
        }
        // The radius does not depend on the pose.
        assert!(m.covariance[(4, 4)].abs() < 1e-20);
    }

    #[test]
    fn fusion_weighs_by_information_and_disagreement_is_chi_square() {
        let cov = spd(2e-4);
        let a = measurement(cov, &Matrix6::zeros());
        assert!(disagreement(&a, &a).unwrap() < 1e-12);
        // Two equal views: the same model, half the covariance.
        let f = fuse(&[a.clone(), a.clone()]).unwrap();
        assert_relative_eq!(f.axis_point, a.axis_point, epsilon = 1e-12);
        assert_relative_eq!(f.covariance, a.covariance * 0.5, max_relative = 1e-6);
        assert_eq!(f.views, 2);
        // A model moved across its axis by d along the frame's x: its
        // disagreement is d² / (2 σ_u²)-like, the quadratic form of the
        // summed covariance.
        let mut b = a.clone();
        let x = a.base_from_cylinder.rotation * Vector3::x();
        b.axis_point += x * 1e-3;
        b.base_from_cylinder = cylinder_frame(&b.axis_point, &b.axis_dir);
        let d = Vector5::new(1e-3, 0.0, 0.0, 0.0, 0.0);
        let expected = (d.transpose() * (a.covariance * 2.0).try_inverse().unwrap() * d)[(0, 0)];
        assert_relative_eq!(disagreement(&a, &b).unwrap(), expected, max_relative = 1e-6);
        // Fused, the two meet half way (equal information).
        let f = fuse(&[a.clone(), b.clone()]).unwrap();
        let across = |p: &Point3<f64>| {
            let w = p - a.axis_point;
            w - a.axis_dir.into_inner() * w.dot(&a.axis_dir)
        };
        assert_relative_eq!(across(&f.axis_point), x * 0.5e-3, epsilon = 1e-9);
        // A more certain view pulls harder.
        let mut c = b.clone();
        c.covariance = a.covariance * 0.25;
        let f = fuse(&[a.clone(), c]).unwrap();
        assert_relative_eq!(across(&f.axis_point), x * 0.8e-3, epsilon = 1e-9);
        assert!(fuse(&[]).is_err());
    }
}
