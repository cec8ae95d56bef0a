//! The Levenberg–Marquardt iteration shared by the perception fits that
//! work on a state with a retraction (a pose, a pose and intrinsics): the
//! caller supplies the Gauss–Newton normal equations at a state and the
//! update rule; this module owns the damping schedule and the stopping
//! rules.

use nalgebra::{SMatrix, SVector};

/// Gauss–Newton normal equations at one state: the weighted cost
/// `Σ rᵀ W r`, the information `H = Σ Jᵀ W J` and the descent vector
/// `g = Σ Jᵀ W r` (`J` the model's Jacobian, `r = observed − model`), so
/// the Gauss–Newton step is `H⁻¹ g`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Normal<const N: usize> {
    pub(crate) cost: f64,
    pub(crate) h: SMatrix<f64, N, N>,
    pub(crate) g: SVector<f64, N>,
}

/// Damping schedule and iteration limit.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Settings {
    /// Iteration limit.
    pub(crate) max_iterations: usize,
    /// Initial damping, relative to the information's diagonal.
    pub(crate) lambda: f64,
    /// Damping beyond which no descent is left: the state is at a minimum
    /// to the precision of the cost.
    pub(crate) max_lambda: f64,
}

/// Where the iteration stopped.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Solution<X, const N: usize> {
    pub(crate) x: X,
    pub(crate) normal: Normal<N>,
    pub(crate) iterations: usize,
    /// A step was below the caller's tolerance, or no descent was left.
    pub(crate) converged: bool,
}

/// Levenberg–Marquardt from `x0`: the step solves
/// `(H + λ·diag H) δ = g`, the trial `retract(x, δ)` is kept when its cost
/// does not increase (λ ÷ 10) and refused otherwise (λ × 10); converged
/// when `small(new state, δ)` holds for a kept step or λ exceeds
/// `max_lambda`. `None` when the normal equations cannot be formed at
/// `x0`; a trial where they cannot be formed is refused.
pub(crate) fn minimise<X, const N: usize>(
    x0: X,
    normal: impl Fn(&X) -> Option<Normal<N>>,
    retract: impl Fn(&X, &SVector<f64, N>) -> X,
    small: impl Fn(&X, &SVector<f64, N>) -> bool,
    settings: &Settings,
) -> Option<Solution<X, N>> {
    let mut x = x0;
    let mut current = normal(&x)?;
    let mut lambda = settings.lambda;
    let mut iterations = 0;
    let mut converged = false;
    while iterations < settings.max_iterations {
        iterations += 1;
        let mut damped = current.h;
        for i in 0..N {
            damped[(i, i)] += lambda * current.h[(i, i)].max(1e-12);
        }
        let Some(step) = damped.cholesky().map(|c| c.solve(&current.g)) else {
            lambda *= 10.0;
            continue;
        };
        let candidate = retract(&x, &step);
        match normal(&candidate) {
            Some(n) if n.cost <= current.cost => {
                x = candidate;
                current = n;
                lambda = (lambda * 0.1).max(1e-12);
                if small(&x, &step) {
                    converged = true;
                    break;
                }
            }
            _ => {
                lambda *= 10.0;
                if lambda > settings.max_lambda {
                    converged = true;
                    break;
                }
            }
        }
    }
    Some(Solution {
        x,
        normal: current,
        iterations,
        converged,
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;
    use nalgebra::{Matrix2, Vector2};

    /// Rosenbrock's valley as a least-squares problem:
    /// r = (1 − x, 10 (y − x²)).
    #[test]
    fn finds_the_rosenbrock_minimum() {
        // Model m(p) = (x, 10 (y − x²)), observed (1, 0).
        let normal = |p: &Vector2<f64>| {
            let r = Vector2::new(1.0 - p.x, -10.0 * (p.y - p.x * p.x));
            let j = Matrix2::new(1.0, 0.0, -20.0 * p.x, 10.0);
            Some(Normal {
                cost: r.norm_squared(),
                h: j.transpose() * j,
                g: j.transpose() * r,
            })
        };
        let s = minimise(
            Vector2::new(-1.2, 1.0),
            normal,
            |p, d| p + d,
            |_, d| d.norm() < 1e-14,
            &Settings {
                max_iterations: 200,
                lambda: 1e-3,
                max_lambda: 1e12,
            },
        )
        .unwrap();
        assert!(s.converged);
        assert!((s.x - Vector2::new(1.0, 1.0)).norm() < 1e-10, "{}", s.x);
    }
}
