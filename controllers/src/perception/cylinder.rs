//! Cylinder fit: a robust start, then Levenberg–Marquardt on the geometric
//! residual, and the Cramér–Rao bound of the same noise model.
//!
//! # Model and residual
//! A cylinder is an axis line (point `p`, unit direction `a`) and a radius
//! `r`. The residual of a point `x` is its geometric distance to the
//! surface, `ρ = |(x − p) − ((x − p)·a) a| − r`, weighted by the variance of
//! the point's noise along the surface normal `n`, `σ_n² = nᵀ Σ_x n`. This
//! is the maximum-likelihood fit for Gaussian point noise (to first order),
//! and it has none of the radius bias of algebraic fits (which minimise
//! `|x − p|² − r²`, a residual that grows with `r` and weighs far points
//! more) or of RANSAC (which picks the radius of a minimal sample).
//!
//! # Parameters and covariance
//! LM works in local parameters `θ = (u, v, α, β, r)` around the current
//! estimate: the axis point moved by `u e₁ + v e₂`, the direction tilted to
//! `a + α e₁ + β e₂` (normalised), with `(e₁, e₂)` an orthonormal basis
//! across the axis ([`Cylinder::basis`]), and the axis point kept at the
//! projection of the inliers' centroid (where `u, v` and `α, β` are least
//! correlated). The covariance is the inverse of the normal matrix
//! `JᵀWJ` at the optimum, from the noise model (not rescaled by the
//! residuals: the normalised RMS is reported to check the model).
//! [`cramer_rao`] is the inverse Fisher information `Σ JᵢᵀJᵢ / σ_n,ᵢ²` at
//! the true cylinder, with the points' own covariances.
//!
//! # Robust start
//! Normals from each point's nearest neighbours (PCA); the axis is
//! perpendicular to the surface normals: RANSAC over pairs of normals
//! (`a = n_i × n_j`), refined as the least eigenvector of `Σ n nᵀ` of the
//! agreeing normals; the points projected across the axis, RANSAC over
//! three-point circles, refined by an algebraic (Kåsa) circle on the
//! inliers. LM then iterates with a χ² inlier gate.

use nalgebra::{Matrix3, Matrix5, Point2, Point3, SymmetricEigen, Unit, Vector3, Vector5};

use super::PerceptionError;

/// A point with its covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WeightedPoint {
    /// The point, m.
    pub point: Point3<f64>,
    /// Its covariance, m² (may be rank one, as triangulated points are).
    pub covariance: Matrix3<f64>,
}

/// An infinite circular cylinder.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cylinder {
    /// A point on the axis.
    pub axis_point: Point3<f64>,
    /// The axis direction.
    pub axis_dir: Unit<Vector3<f64>>,
    /// Radius, m.
    pub radius: f64,
}

impl Cylinder {
    /// An orthonormal basis `(e₁, e₂)` across the axis (right-handed with
    /// the axis), the one the local parameters use.
    #[must_use]
    pub fn basis(&self) -> (Vector3<f64>, Vector3<f64>) {
        let a = self.axis_dir.into_inner();
        let helper = if a.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let e1 = (helper - a * a.dot(&helper)).normalize();
        let e2 = a.cross(&e1);
        (e1, e2)
    }

    /// Signed distance of `x` to the surface (positive outside), m.
    #[must_use]
    pub fn residual(&self, x: &Point3<f64>) -> f64 {
        let w = x - self.axis_point;
        let a = self.axis_dir.into_inner();
        (w - a * w.dot(&a)).norm() - self.radius
    }

    /// The outward surface normal at (the radial direction of) `x`.
    #[must_use]
    pub fn normal_at(&self, x: &Point3<f64>) -> Vector3<f64> {
        let w = x - self.axis_point;
        let a = self.axis_dir.into_inner();
        let q = w - a * w.dot(&a);
        let n = q.norm();
        if n > 0.0 { q / n } else { self.basis().0 }
    }

    /// The same cylinder with its axis point moved along the axis to the
    /// foot of `x`.
    #[must_use]
    pub fn with_axis_point_near(&self, x: &Point3<f64>) -> Self {
        let a = self.axis_dir.into_inner();
        let s = (x - self.axis_point).dot(&a);
        Self {
            axis_point: self.axis_point + a * s,
            ..*self
        }
    }

    /// The Jacobian row of the residual at `x` in the local parameters
    /// `(u, v, α, β, r)` at this cylinder.
    fn jacobian(&self, x: &Point3<f64>, e1: &Vector3<f64>, e2: &Vector3<f64>) -> Vector5<f64> {
        let a = self.axis_dir.into_inner();
        let w = x - self.axis_point;
        let wa = w.dot(&a);
        let n = self.normal_at(x);
        let (n1, n2) = (n.dot(e1), n.dot(e2));
        Vector5::new(-n1, -n2, -wa * n1, -wa * n2, -1.0)
    }

    /// The cylinder moved by the local parameters `d`.
    pub(crate) fn retract(&self, d: &Vector5<f64>, e1: &Vector3<f64>, e2: &Vector3<f64>) -> Self {
        let a = self.axis_dir.into_inner() + e1 * d[2] + e2 * d[3];
        Self {
            axis_point: self.axis_point + e1 * d[0] + e2 * d[1],
            axis_dir: Unit::new_normalize(a),
            radius: self.radius + d[4],
        }
    }
}

/// Cylinder fit parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CylinderConfig {
    /// Fewest points accepted.
    pub min_points: usize,
    /// Neighbours used for each point's normal.
    pub normal_neighbours: usize,
    /// Inlier gate of the final fit, in σ of the normal residual.
    pub gate_sigmas: f64,
    /// Inlier tolerance of the robust start, m (added to the gate).
    pub ransac_tolerance: f64,
    /// RANSAC iterations of each robust stage (deterministic sampling).
    pub ransac_iterations: usize,
    /// Largest radius reported, m.
    pub max_radius: f64,
    /// Smallest `r / σ_r` for the radius to count as observed.
    pub min_radius_snr: f64,
    /// Smallest variance along the normal, m² (keeps grazing points from
    /// dominating through a vanishing linearised variance).
    pub min_normal_variance: f64,
    /// Most Levenberg–Marquardt iterations.
    pub max_iterations: usize,
}

impl Default for CylinderConfig {
    fn default() -> Self {
        Self {
            min_points: 12,
            normal_neighbours: 8,
            gate_sigmas: 4.0,
            ransac_tolerance: 0.004,
            ransac_iterations: 200,
            max_radius: 5.0,
            min_radius_snr: 10.0,
            min_normal_variance: 1e-12,
            max_iterations: 200,
        }
    }
}

/// A fitted cylinder with its covariance.
#[derive(Debug, Clone, PartialEq)]
pub struct CylinderFit {
    /// The cylinder; its axis point is the foot of the inliers' centroid.
    pub cylinder: Cylinder,
    /// Covariance of the local parameters `(u, v, α, β, r)` at
    /// `cylinder` (m, m, rad, rad, m).
    pub covariance: Matrix5<f64>,
    /// The inliers' extent along the axis from the axis point, m (min, max).
    pub extent: [f64; 2],
    /// Indices of the points used.
    pub inliers: Vec<usize>,
    /// RMS of the residuals normalised by their σ.
    pub normalized_rms: f64,
    /// LM iterations of the final pass.
    pub iterations: usize,
}

impl CylinderFit {
    /// Radius standard deviation, m.
    #[must_use]
    pub fn radius_sigma(&self) -> f64 {
        self.covariance[(4, 4)].max(0.0).sqrt()
    }

    /// RMS of the axis direction error (angle), rad.
    #[must_use]
    pub fn axis_dir_sigma(&self) -> f64 {
        (self.covariance[(2, 2)] + self.covariance[(3, 3)])
            .max(0.0)
            .sqrt()
    }

    /// RMS of the axis position error across the axis at the axis point, m.
    #[must_use]
    pub fn axis_position_sigma(&self) -> f64 {
        (self.covariance[(0, 0)] + self.covariance[(1, 1)])
            .max(0.0)
            .sqrt()
    }
}

/// The variance of `p`'s residual on `c`: its noise along the surface
/// normal, `nᵀ Σ n`, with the normal taken at the point's foot on `c` in the
/// metric of its covariance ([`mahalanobis_foot`]: for a triangulated
/// point, where its projector ray meets `c`), not at the measured point.
///
/// The normal at the measured point turns with the point's own error: a
/// point measured too deep on an oblique ray lies nearer the ray's chord
/// midpoint, where the ray runs along the surface, so its `|n·d|` is
/// smaller and its weight larger than one measured too shallow. Weights
/// correlated with the errors pull the fit inwards: on the reference pipe
/// (Ø 0.30 m at 0.85 m) the radius came out ≈ 0.08 mm (a quarter of its σ)
/// small in every view, which fusion cannot average away. At the foot the
/// weight depends on the model alone.
fn normal_variance(c: &Cylinder, p: &WeightedPoint, floor: f64) -> f64 {
    let n = c.normal_at(&mahalanobis_foot(c, p).unwrap_or(p.point));
    (n.transpose() * p.covariance * n)[0].max(floor)
}

/// `p`'s residual on `c` and where its Jacobian is taken: at its foot `y`
/// ([`mahalanobis_foot`]) the offset `n·(x − y)` along the foot's normal
/// `n` — for a triangulated point, its offset along its ray from where the
/// ray meets `c`, times `n·d`: linear in the point's error, with the
/// Jacobian `J(y)` of the model alone (`½ d_M²`'s gradient at the foot,
/// the envelope theorem); without a foot, the radial residual at `x` and
/// its Jacobian there. At `x` the Jacobian (the normal's direction) turns
/// with the point's own error, which correlates with the residual and
/// biases the axis along the view, and the radius with it.
fn residual_at_foot(c: &Cylinder, p: &WeightedPoint) -> (f64, Point3<f64>) {
    match mahalanobis_foot(c, p) {
        Some(y) => (c.normal_at(&y).dot(&(p.point - y)), y),
        None => (c.residual(&p.point), p.point),
    }
}

/// The point of `c`'s surface nearest `p` in the metric of its covariance
/// ([`FOOT_STEPS`] Newton steps along `Σ n` from the point: for a rank-one
/// covariance, along the projector ray to where it meets `c`). `None`
/// where the steps would leave the point's neighbourhood (a ray grazing or
/// missing the surface: its residual many σ beyond its noise).
fn mahalanobis_foot(c: &Cylinder, p: &WeightedPoint) -> Option<Point3<f64>> {
    let x = p.point;
    let mut y = x;
    for _ in 0..FOOT_STEPS {
        let n = c.normal_at(&y);
        let sn = p.covariance * n;
        let v = n.dot(&sn);
        // The tangent plane at y: r(y) + n·(z − y) = 0, z = x − λ Σ n.
        let r = c.residual(&y) + n.dot(&(x - y));
        if !(v > 0.0 && v.is_finite()) || r * r > FOOT_SIGMAS * FOOT_SIGMAS * v {
            return None;
        }
        y = x - sn * (r / v);
    }
    Some(y)
}

/// Newton steps to the foot: from within a few σ of the surface (a few mm
/// on a pipe of decimetres) the second leaves an error of order
/// `(σ²/r)²`, far below the noise.
const FOOT_STEPS: usize = 2;

/// How far (in σ of its noise along the normal) a point may be from the
/// surface for its weight to be taken at its foot (beyond: at itself; such
/// points are outside any inlier gate).
const FOOT_SIGMAS: f64 = 8.0;

/// A deterministic generator for the RANSAC samples (reproducible fits).
struct SplitMix(u64);

impl SplitMix {
    fn below(&mut self, n: usize) -> usize {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z % n.max(1) as u64) as usize
    }
}

/// Checks the points and returns their centroid and principal spreads
/// (ascending eigenvalues).
fn check_points(
    points: &[WeightedPoint],
    min: usize,
    stage: &'static str,
) -> Result<(Point3<f64>, SymmetricEigen<f64, nalgebra::U3>), PerceptionError> {
    if points.len() < min {
        return Err(PerceptionError::TooFewPoints {
            stage,
            got: points.len(),
            needed: min,
        });
    }
    for p in points {
        if !p.point.coords.iter().all(|v| v.is_finite())
            || !p.covariance.iter().all(|v| v.is_finite())
        {
            return Err(PerceptionError::NonFinite { what: "point" });
        }
    }
    let n = points.len() as f64;
    let centroid = Point3::from(points.iter().map(|p| p.point.coords).sum::<Vector3<f64>>() / n);
    let scatter = points
        .iter()
        .map(|p| {
            let d = p.point - centroid;
            d * d.transpose()
        })
        .sum::<Matrix3<f64>>()
        / n;
    let eig = SymmetricEigen::new(scatter);
    let mut ev: Vec<f64> = eig.eigenvalues.iter().copied().collect();
    ev.sort_by(f64::total_cmp);
    let ratio = if ev[2] > 0.0 {
        (ev[1] / ev[2]).max(0.0).sqrt()
    } else {
        0.0
    };
    if ratio < 1e-3 {
        return Err(PerceptionError::Collinear { stage, ratio });
    }
    Ok((centroid, eig))
}

/// Unit normals of each point from its `k` nearest neighbours.
fn normals(points: &[WeightedPoint], k: usize) -> Vec<Vector3<f64>> {
    let mut dist: Vec<(f64, usize)> = Vec::with_capacity(points.len());
    points
        .iter()
        .map(|p| {
            dist.clear();
            dist.extend(
                points
                    .iter()
                    .enumerate()
                    .map(|(j, q)| ((q.point - p.point).norm_squared(), j)),
            );
            let kk = (k + 1).min(dist.len());
            if kk < dist.len() {
                dist.select_nth_unstable_by(kk, |a, b| a.0.total_cmp(&b.0));
            }
            let nb = &dist[..kk];
            let c = nb
                .iter()
                .map(|&(_, j)| points[j].point.coords)
                .sum::<Vector3<f64>>()
                / kk as f64;
            let s = nb
                .iter()
                .map(|&(_, j)| {
                    let d = points[j].point.coords - c;
                    d * d.transpose()
                })
                .sum::<Matrix3<f64>>();
            let e = SymmetricEigen::new(s);
            let i = e.eigenvalues.imin();
            e.eigenvectors.column(i).into_owned()
        })
        .collect()
}

/// A circle through three 2-D points.
fn circle3(a: Point2<f64>, b: Point2<f64>, c: Point2<f64>) -> Option<(Point2<f64>, f64)> {
    let d = 2.0 * (a.x * (b.y - c.y) + b.x * (c.y - a.y) + c.x * (a.y - b.y));
    if d.abs() < 1e-12 {
        return None;
    }
    let (a2, b2, c2) = (
        a.coords.norm_squared(),
        b.coords.norm_squared(),
        c.coords.norm_squared(),
    );
    let ux = (a2 * (b.y - c.y) + b2 * (c.y - a.y) + c2 * (a.y - b.y)) / d;
    let uy = (a2 * (c.x - b.x) + b2 * (a.x - c.x) + c2 * (b.x - a.x)) / d;
    let centre = Point2::new(ux, uy);
    Some((centre, (a - centre).norm()))
}

/// Kåsa's algebraic circle on 2-D points.
fn kasa(pts: &[Point2<f64>]) -> Option<(Point2<f64>, f64)> {
    let mut m = Matrix3::zeros();
    let mut rhs = Vector3::zeros();
    for p in pts {
        let row = Vector3::new(p.x, p.y, 1.0);
        m += row * row.transpose();
        rhs += row * -(p.x * p.x + p.y * p.y);
    }
    let s = m.lu().solve(&rhs)?;
    let c = Point2::new(-s.x / 2.0, -s.y / 2.0);
    let r2 = c.coords.norm_squared() - s.z;
    (r2 > 0.0).then(|| (c, r2.sqrt()))
}

/// The robust initial cylinder.
fn initial(
    points: &[WeightedPoint],
    centroid: &Point3<f64>,
    cfg: &CylinderConfig,
) -> Result<Cylinder, PerceptionError> {
    let ns = normals(points, cfg.normal_neighbours);
    let n = points.len();
    let mut rng = SplitMix(0x5EED);
    let sin_tol = (10.0_f64).to_radians().sin();
    let (mut best_axis, mut best_count) = (None, 0);
    for _ in 0..cfg.ransac_iterations {
        let (i, j) = (rng.below(n), rng.below(n));
        let c = ns[i].cross(&ns[j]);
        let norm = c.norm();
        if norm < (15.0_f64).to_radians().sin() {
            continue;
        }
        let a = c / norm;
        let count = ns.iter().filter(|m| m.dot(&a).abs() < sin_tol).count();
        if count > best_count {
            best_count = count;
            best_axis = Some(a);
        }
    }
    let Some(axis0) = best_axis else {
        // Every pair of normals (nearly) parallel: a plane.
        return Err(PerceptionError::RadiusUnobservable {
            radius: f64::INFINITY,
            sigma: f64::INFINITY,
        });
    };
    let agree = ns
        .iter()
        .filter(|m| m.dot(&axis0).abs() < sin_tol)
        .map(|m| m * m.transpose())
        .sum::<Matrix3<f64>>();
    let e = SymmetricEigen::new(agree);
    let axis = Unit::new_normalize(e.eigenvectors.column(e.eigenvalues.imin()).into_owned());
    // Points across the axis.
    let probe = Cylinder {
        axis_point: *centroid,
        axis_dir: axis,
        radius: 0.0,
    };
    let (e1, e2) = probe.basis();
    let flat: Vec<Point2<f64>> = points
        .iter()
        .map(|p| {
            let d = p.point - centroid;
            Point2::new(d.dot(&e1), d.dot(&e2))
        })
        .collect();
    let tol =
        |p: &WeightedPoint| cfg.ransac_tolerance + cfg.gate_sigmas * p.covariance.trace().sqrt();
    let (mut best, mut best_count) = (None, 0);
    for _ in 0..cfg.ransac_iterations {
        let (i, j, k) = (rng.below(n), rng.below(n), rng.below(n));
        if i == j || j == k || i == k {
            continue;
        }
        let Some((c, r)) = circle3(flat[i], flat[j], flat[k]) else {
            continue;
        };
        if r >= cfg.max_radius || r.is_nan() {
            continue;
        }
        let count = flat
            .iter()
            .zip(points)
            .filter(|(f, p)| ((*f - c).norm() - r).abs() < tol(p))
            .count();
        if count > best_count {
            best_count = count;
            best = Some((c, r));
        }
    }
    let Some((c, r)) = best else {
        return Err(PerceptionError::RadiusUnobservable {
            radius: f64::INFINITY,
            sigma: f64::INFINITY,
        });
    };
    let inl: Vec<Point2<f64>> = flat
        .iter()
        .zip(points)
        .filter(|(f, p)| ((*f - c).norm() - r).abs() < tol(p))
        .map(|(f, _)| *f)
        .collect();
    let (c, r) = kasa(&inl).unwrap_or((c, r));
    Ok(Cylinder {
        axis_point: centroid + e1 * c.x + e2 * c.y,
        axis_dir: axis,
        radius: r,
    })
}

/// Weighted normal matrix and gradient at `c` over `idx`, weights at `c`.
fn normal_equations(
    c: &Cylinder,
    points: &[WeightedPoint],
    idx: &[usize],
    floor: f64,
) -> (Matrix5<f64>, Vector5<f64>, f64) {
    let (h, g, cost, _) = normal_equations_with(c, points, idx, floor, None);
    (h, g, cost)
}

/// Weighted normal matrix, gradient and cost at `c` over `idx`, with the
/// weights `frozen` (one per index) or, without, those at `c` (returned).
/// Each point's residual and Jacobian are taken at its foot
/// ([`residual_at_foot`]), in one pass with its weight.
fn normal_equations_with(
    c: &Cylinder,
    points: &[WeightedPoint],
    idx: &[usize],
    floor: f64,
    frozen: Option<&[f64]>,
) -> (Matrix5<f64>, Vector5<f64>, f64, Vec<f64>) {
    let (e1, e2) = c.basis();
    let mut h = Matrix5::zeros();
    let mut g = Vector5::zeros();
    let mut cost = 0.0;
    let mut weights = Vec::with_capacity(if frozen.is_some() { 0 } else { idx.len() });
    for (k, &i) in idx.iter().enumerate() {
        let p = &points[i];
        let (r, y) = residual_at_foot(c, p);
        let w = match frozen {
            Some(w) => w.get(k).copied().unwrap_or(0.0),
            None => {
                let n = c.normal_at(&y);
                let w = 1.0 / (n.transpose() * p.covariance * n)[0].max(floor);
                weights.push(w);
                w
            }
        };
        let j = c.jacobian(&y, &e1, &e2);
        h += j * j.transpose() * w;
        g += j * (r * w);
        cost += r * r * w;
    }
    (h, g, cost, weights)
}

fn recentre(c: &Cylinder, points: &[WeightedPoint], idx: &[usize]) -> Cylinder {
    let n = idx.len().max(1) as f64;
    let centroid = Point3::from(
        idx.iter()
            .map(|&i| points[i].point.coords)
            .sum::<Vector3<f64>>()
            / n,
    );
    c.with_axis_point_near(&centroid)
}

/// Levenberg–Marquardt from `c` over the points `idx`, as iteratively
/// re-weighted least squares: each step's weights are those at its start,
/// held while the step is tried and renewed once it is taken. The fit is
/// then the root of the weighted normal equations `Σ wᵢ(θ) Jᵢ ρᵢ = 0`,
/// unbiased to first order; minimising `Σ wᵢ(θ) ρᵢ²` with the weights moving
/// would add `Σ ρᵢ² ∂wᵢ/∂θ`, whose mean `Σ ∂ ln wᵢ/∂θ` does not vanish and
/// grows with the points (a bias that more points do not shrink).
fn lm(
    mut c: Cylinder,
    points: &[WeightedPoint],
    idx: &[usize],
    cfg: &CylinderConfig,
) -> Result<(Cylinder, usize), PerceptionError> {
    let floor = cfg.min_normal_variance;
    let mut lambda = 1e-3;
    c = recentre(&c, points, idx);
    let (mut h, mut g, mut cost, mut w) = normal_equations_with(&c, points, idx, floor, None);
    for it in 0..cfg.max_iterations {
        let mut damped = h;
        for k in 0..5 {
            damped[(k, k)] += lambda * h[(k, k)].max(1e-12);
        }
        let Some(step) = damped.cholesky().map(|ch| ch.solve(&(-g))) else {
            lambda *= 10.0;
            continue;
        };
        let (e1, e2) = c.basis();
        let trial = recentre(&c.retract(&step, &e1, &e2), points, idx);
        let (_, _, cost2, _) = normal_equations_with(&trial, points, idx, floor, Some(&w));
        if cost2.is_finite() && cost2 <= cost {
            let small = step.fixed_rows::<4>(0).norm() < 1e-10
                && step[4].abs() < 1e-10 * (1.0 + c.radius.abs());
            let rel = (cost - cost2) / cost.max(1e-300);
            c = trial;
            (h, g, cost, w) = normal_equations_with(&c, points, idx, floor, None);
            lambda = (lambda / 10.0).max(1e-12);
            if small || rel < 1e-12 {
                return Ok((c, it + 1));
            }
        } else {
            // No descent even with strong damping: at the minimum (to the
            // precision of the cost).
            lambda *= 10.0;
            if lambda > 1e8 {
                return Ok((c, it + 1));
            }
        }
        if !(c.radius.is_finite() && c.radius.abs() < 1e3 * cfg.max_radius) {
            return Err(PerceptionError::RadiusUnobservable {
                radius: c.radius,
                sigma: f64::INFINITY,
            });
        }
    }
    Err(PerceptionError::NotConverged {
        stage: "cylinder fit",
    })
}

/// A refined fit: the cylinder, its inliers, the last pass's LM
/// iterations, its cost per inlier.
type Refined = (Cylinder, Vec<usize>, usize, f64);

/// LM from `c` over `idx`, then reject–refit with the χ² gate over all
/// the points until the inliers are stable (at most four passes): the
/// cylinder, its inliers, the last pass's iterations and its cost per
/// inlier.
fn refine(
    mut c: Cylinder,
    mut idx: Vec<usize>,
    points: &[WeightedPoint],
    config: &CylinderConfig,
) -> Result<Refined, PerceptionError> {
    let floor = config.min_normal_variance;
    let mut iterations = 0;
    for _ in 0..4 {
        if idx.len() < config.min_points.max(6) {
            return Err(PerceptionError::TooFewPoints {
                stage: "cylinder fit (inliers)",
                got: idx.len(),
                needed: config.min_points.max(6),
            });
        }
        let (fit, it) = lm(c, points, &idx, config)?;
        c = fit;
        iterations = it;
        let next: Vec<usize> = (0..points.len())
            .filter(|&i| {
                let p = &points[i];
                c.residual(&p.point).abs()
                    <= config.gate_sigmas * normal_variance(&c, p, floor).sqrt()
            })
            .collect();
        if next == idx {
            break;
        }
        idx = next;
    }
    let (_, _, cost) = normal_equations(&c, points, &idx, floor);
    let per_point = cost / idx.len().max(1) as f64;
    Ok((c, idx, iterations, per_point))
}

/// Fits a cylinder to `points` (camera or any frame).
///
/// # Errors
/// [`PerceptionError::TooFewPoints`] below [`CylinderConfig::min_points`]
/// (also after outlier rejection), [`PerceptionError::Collinear`] for
/// points on a line, [`PerceptionError::RadiusUnobservable`] for a plane or
/// a patch too flat for its noise (radius above
/// [`CylinderConfig::max_radius`] or `r/σ_r` below
/// [`CylinderConfig::min_radius_snr`]), [`PerceptionError::NonFinite`] for
/// NaN input, [`PerceptionError::NotConverged`].
pub fn fit_cylinder(
    points: &[WeightedPoint],
    config: &CylinderConfig,
) -> Result<CylinderFit, PerceptionError> {
    let (centroid, _) = check_points(points, config.min_points.max(6), "cylinder fit")?;
    let c = initial(points, &centroid, config)?;
    let floor = config.min_normal_variance;
    // Start from the robust stage's inliers (gate on the absolute
    // tolerance too: the start is approximate).
    let idx: Vec<usize> = (0..points.len())
        .filter(|&i| {
            let p = &points[i];
            c.residual(&p.point).abs()
                < config.ransac_tolerance
                    + config.gate_sigmas * normal_variance(&c, p, floor).sqrt()
        })
        .collect();
    // A second start from the better half of the robust start's points
    // (in their σ): a few biased points (spots clipped at a silhouette)
    // can pull the first pass into a wrong optimum whose gate then drops
    // good points; the trimmed start does not see them. The pass keeping
    // more points (then the lower cost) wins.
    let mut ranked: Vec<(f64, usize)> = idx
        .iter()
        .map(|&i| {
            let p = &points[i];
            (
                c.residual(&p.point).abs() / normal_variance(&c, p, floor).sqrt(),
                i,
            )
        })
        .collect();
    ranked.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut trimmed: Vec<usize> = ranked[..ranked.len().div_ceil(2)]
        .iter()
        .map(|&(_, i)| i)
        .collect();
    trimmed.sort_unstable();
    let first = refine(c, idx, points, config);
    let second = refine(c, trimmed, points, config);
    let pick =
        |f: Result<Refined, PerceptionError>, s: Result<Refined, PerceptionError>| match (f, s) {
            (Ok(f), Ok(s)) => Ok(if (s.1.len(), -s.3) > (f.1.len(), -f.3) {
                s
            } else {
                f
            }),
            (Ok(r), Err(_)) | (Err(_), Ok(r)) => Ok(r),
            (Err(e), Err(_)) => Err(e),
        };
    let best = pick(first, second)?;
    // A third start: the better half of all the points at that result.
    let mut ranked: Vec<(f64, usize)> = (0..points.len())
        .map(|i| {
            let p = &points[i];
            (
                best.0.residual(&p.point).abs() / normal_variance(&best.0, p, floor).sqrt(),
                i,
            )
        })
        .collect();
    ranked.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut trimmed: Vec<usize> = ranked[..best.1.len().div_ceil(2)]
        .iter()
        .map(|&(_, i)| i)
        .collect();
    trimmed.sort_unstable();
    let third = refine(best.0, trimmed, points, config);
    let (c, idx, iterations, _) = pick(Ok(best), third)?;
    if idx.len() < config.min_points.max(6) {
        return Err(PerceptionError::TooFewPoints {
            stage: "cylinder fit (inliers)",
            got: idx.len(),
            needed: config.min_points.max(6),
        });
    }
    let c = recentre(&c, points, &idx);
    let (h, _, cost) = normal_equations(&c, points, &idx, floor);
    let covariance = h.try_inverse().ok_or(PerceptionError::RadiusUnobservable {
        radius: c.radius,
        sigma: f64::INFINITY,
    })?;
    let sigma_r = covariance[(4, 4)].max(0.0).sqrt();
    if !(c.radius > 0.0
        && c.radius <= config.max_radius
        && c.radius >= config.min_radius_snr * sigma_r)
    {
        return Err(PerceptionError::RadiusUnobservable {
            radius: c.radius,
            sigma: sigma_r,
        });
    }
    let a = c.axis_dir.into_inner();
    let (lo, hi) = idx
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &i| {
            let s = (points[i].point - c.axis_point).dot(&a);
            (lo.min(s), hi.max(s))
        });
    Ok(CylinderFit {
        cylinder: c,
        covariance,
        extent: [lo, hi],
        normalized_rms: (cost / idx.len() as f64).sqrt(),
        inliers: idx,
        iterations,
    })
}

/// The Cramér–Rao bound of the local parameters `(u, v, α, β, r)` at
/// `truth` (its axis point is where the bound is stated) for points with
/// the covariances of `points` lying on `truth`'s surface: each point is
/// taken at its foot on the surface and contributes the Fisher information
/// `JᵢᵀJᵢ / σ_n,ᵢ²` of its noise along the normal.
///
/// # Errors
/// [`PerceptionError::TooFewPoints`] below five points,
/// [`PerceptionError::RadiusUnobservable`] when the information matrix is
/// singular.
pub fn cramer_rao(
    truth: &Cylinder,
    points: &[WeightedPoint],
) -> Result<Matrix5<f64>, PerceptionError> {
    if points.len() < 5 {
        return Err(PerceptionError::TooFewPoints {
            stage: "Cramér–Rao bound",
            got: points.len(),
            needed: 5,
        });
    }
    let (e1, e2) = truth.basis();
    let mut fisher = Matrix5::zeros();
    for p in points {
        let n = truth.normal_at(&p.point);
        let foot = p.point - n * truth.residual(&p.point);
        let var = (n.transpose() * p.covariance * n)[0].max(1e-18);
        let j = truth.jacobian(&foot, &e1, &e2);
        fisher += j * j.transpose() / var;
    }
    fisher
        .try_inverse()
        .ok_or(PerceptionError::RadiusUnobservable {
            radius: truth.radius,
            sigma: f64::INFINITY,
        })
}

/// The angle between two axis directions (sign-free), rad.
#[must_use]
pub fn axis_angle(a: &Unit<Vector3<f64>>, b: &Unit<Vector3<f64>>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b).abs())
}

/// The distance from `x` to the axis line of `c`, m.
#[must_use]
pub fn distance_to_axis(c: &Cylinder, x: &Point3<f64>) -> f64 {
    let w = x - c.axis_point;
    let a = c.axis_dir.into_inner();
    (w - a * w.dot(&a)).norm()
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    /// Points on a cylinder patch seen from the origin, with noise along a
    /// ray from a projector at `(0.12, 0, 0)`, deterministic.
    fn patch(truth: &Cylinder, sigma: f64, seed: u64, with_outliers: bool) -> Vec<WeightedPoint> {
        let (e1, e2) = truth.basis();
        let a = truth.axis_dir.into_inner();
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut uniform = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut pts = Vec::new();
        // The side facing the camera: normals towards −centre.
        let towards = -truth.axis_point.coords.normalize();
        let phi0 = towards.dot(&e2).atan2(towards.dot(&e1));
        for i in 0..12 {
            for k in 0..14 {
                let phi = phi0 + (f64::from(i) - 5.5) * 0.11;
                let s = (f64::from(k) - 6.5) * 0.03;
                let n = e1 * phi.cos() + e2 * phi.sin();
                let x = truth.axis_point + a * s + n * truth.radius;
                let ray = (x.coords - Vector3::new(0.12, 0.0, 0.0)).normalize();
                let z: f64 = (0..12).map(|_| uniform()).sum::<f64>() - 6.0;
                pts.push(WeightedPoint {
                    point: x + ray * (sigma * z),
                    covariance: ray * ray.transpose() * sigma * sigma,
                });
            }
        }
        if with_outliers {
            for i in 0..10 {
                let p = pts[i * 13].point + Vector3::new(0.0, 0.0, -0.05 - 0.01 * i as f64);
                pts.push(WeightedPoint {
                    point: p,
                    covariance: Matrix3::identity() * sigma * sigma,
                });
            }
        }
        pts
    }

    /// Points on the side of `truth` facing the origin (the camera),
    /// `cols` profile angles `spread` rad apart by 14 along the axis, each
    /// on the ray of a projector at `(0.12, 0, 0)` and perturbed along it
    /// by Gaussian noise of σ `sigma` (Box–Muller, deterministic).
    fn ray_patch(
        truth: &Cylinder,
        sigma: f64,
        seed: u64,
        cols: u32,
        spread: f64,
    ) -> Vec<WeightedPoint> {
        let (e1, e2) = truth.basis();
        let a = truth.axis_dir.into_inner();
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut uniform = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let towards = -truth.axis_point.coords.normalize();
        let phi0 = towards.dot(&e2).atan2(towards.dot(&e1));
        let o = Vector3::new(0.12, 0.0, 0.0);
        let mut pts = Vec::new();
        for i in 0..cols {
            for k in 0..14 {
                let phi = phi0 + (f64::from(i) - f64::from(cols - 1) / 2.0) * spread;
                let s = (f64::from(k) - 6.5) * 0.03;
                let n = e1 * phi.cos() + e2 * phi.sin();
                let x = truth.axis_point + a * s + n * truth.radius;
                let ray = (x.coords - o).normalize();
                let (u, v) = (uniform(), uniform());
                let z = (-2.0 * u.ln()).sqrt() * (core::f64::consts::TAU * v).cos();
                pts.push(WeightedPoint {
                    point: x + ray * (sigma * z),
                    covariance: ray * ray.transpose() * sigma * sigma,
                });
            }
        }
        pts
    }

    /// The radius is unbiased on a patch seen out to oblique incidence
    /// (±1.1 rad about the facing normal), with the noise along the
    /// projector rays: over 400 fits the mean error is within 3 standard
    /// errors of zero. Weights and Jacobians taken at the measured points
    /// (whose normals turn with their errors) biased it by ≈ −0.3 σ_r.
    #[test]
    fn the_radius_is_unbiased_out_to_oblique_incidence() {
        let t = truth();
        let sigma = 0.001;
        let n = 400;
        let (mut bias, mut e2, mut s2) = (0.0, 0.0, 0.0);
        for seed in 0..n {
            let pts = ray_patch(&t, sigma, seed, 16, 0.146);
            let fit = fit_cylinder(&pts, &CylinderConfig::default()).unwrap();
            let e = fit.cylinder.radius - t.radius;
            bias += e;
            e2 += e * e;
            s2 += fit.radius_sigma().powi(2);
        }
        let nn = n as f64;
        let (mean, rms, sig) = (bias / nn, (e2 / nn).sqrt(), (s2 / nn).sqrt());
        println!(
            "radius: mean error {mean:.3e} m, RMS {rms:.3e} m, reported σ {sig:.3e} m ({:.2} σ of the mean)",
            mean / (rms / nn.sqrt())
        );
        assert!(
            mean.abs() < 3.0 * rms / nn.sqrt(),
            "radius bias {mean:.3e} m"
        );
        assert!((0.85..1.15).contains(&(rms / sig)), "RMS/σ {}", rms / sig);
    }

    fn truth() -> Cylinder {
        Cylinder {
            axis_point: Point3::new(0.05, -0.02, 1.1),
            axis_dir: Unit::new_normalize(Vector3::new(0.1, 1.0, 0.2)),
            radius: 0.15,
        }
    }

    #[test]
    fn noiseless_patch_is_fitted_exactly() {
        let t = truth();
        let pts = patch(&t, 1e-9, 1, false);
        let fit = fit_cylinder(&pts, &CylinderConfig::default()).unwrap();
        assert_relative_eq!(fit.cylinder.radius, 0.15, epsilon = 1e-7);
        assert!(axis_angle(&fit.cylinder.axis_dir, &t.axis_dir) < 1e-7);
        assert!(distance_to_axis(&t, &fit.cylinder.axis_point) < 1e-7);
        assert_eq!(fit.inliers.len(), pts.len());
    }

    #[test]
    fn fit_is_efficient_and_unbiased_with_outliers() {
        let t = truth();
        let sigma = 0.0008;
        let (mut er, mut ea, mut ep) = (0.0, 0.0, 0.0);
        let (mut cr, mut ca, mut cp) = (0.0, 0.0, 0.0);
        let mut bias = 0.0;
        let n = 60;
        for seed in 0..n {
            let pts = patch(&t, sigma, seed, true);
            let fit = fit_cylinder(&pts, &CylinderConfig::default()).unwrap();
            assert!(fit.inliers.iter().all(|&i| i < 168), "an outlier was kept");
            let tt = t.with_axis_point_near(&fit.cylinder.axis_point);
            let crb = cramer_rao(&tt, &pts[..168]).unwrap();
            bias += fit.cylinder.radius - 0.15;
            er += (fit.cylinder.radius - 0.15).powi(2);
            ea += axis_angle(&fit.cylinder.axis_dir, &t.axis_dir).powi(2);
            ep += distance_to_axis(&fit.cylinder, &tt.axis_point).powi(2);
            cr += crb[(4, 4)];
            ca += crb[(2, 2)] + crb[(3, 3)];
            cp += crb[(0, 0)] + crb[(1, 1)];
        }
        let nn = n as f64;
        let ratios = [(er / cr).sqrt(), (ea / ca).sqrt(), (ep / cp).sqrt()];
        println!(
            "RMS/CRB radius, axis dir, axis pos: {ratios:?}; radius bias {:.2e}",
            bias / nn
        );
        assert!(ratios.iter().all(|r| (0.6..1.4).contains(r)), "{ratios:?}");
        assert!((bias / nn).abs() < 3.0 * (cr / nn).sqrt() / nn.sqrt());
    }

    #[test]
    fn degenerate_inputs_are_refused() {
        let cfg = CylinderConfig::default();
        let t = truth();
        let pts = patch(&t, 1e-4, 3, false);
        assert!(matches!(
            fit_cylinder(&pts[..5], &cfg),
            Err(PerceptionError::TooFewPoints { .. })
        ));
        let line: Vec<WeightedPoint> = (0..30)
            .map(|i| WeightedPoint {
                point: Point3::new(0.01 * f64::from(i), 0.0, 1.0),
                covariance: Matrix3::identity() * 1e-8,
            })
            .collect();
        assert!(matches!(
            fit_cylinder(&line, &cfg),
            Err(PerceptionError::Collinear { .. })
        ));
        let plane: Vec<WeightedPoint> = (0..200)
            .map(|i| {
                let (u, v) = (f64::from(i % 15) * 0.03, f64::from(i / 15) * 0.03);
                let z = 1.0 + 0.2 * u + 1e-4 * ((f64::from(i) * 1.7).sin());
                WeightedPoint {
                    point: Point3::new(u, v, z),
                    covariance: Matrix3::identity() * 1e-8,
                }
            })
            .collect();
        assert!(matches!(
            fit_cylinder(&plane, &cfg),
            Err(PerceptionError::RadiusUnobservable { .. })
        ));
        let mut nan = pts.clone();
        nan[4].point.x = f64::NAN;
        assert!(matches!(
            fit_cylinder(&nan, &cfg),
            Err(PerceptionError::NonFinite { .. })
        ));
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]
        #[test]
        fn any_cylinder_in_view_is_recovered(x in -0.1_f64..0.1, z in 0.8_f64..1.4, r in 0.1_f64..0.3,
                                             ax in -0.5_f64..0.5, az in -0.3_f64..0.3) {
            let t = Cylinder {
                axis_point: Point3::new(x, 0.0, z + r),
                axis_dir: Unit::new_normalize(Vector3::new(ax, 1.0, az)),
                radius: r,
            };
            let pts = patch(&t, 1e-7, 9, false);
            let fit = fit_cylinder(&pts, &CylinderConfig::default()).unwrap();
            proptest::prop_assert!((fit.cylinder.radius - r).abs() < 1e-5);
            proptest::prop_assert!(axis_angle(&fit.cylinder.axis_dir, &t.axis_dir) < 1e-4);
        }
    }
}
