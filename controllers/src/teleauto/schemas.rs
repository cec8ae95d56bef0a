//! The motor schemas of the paper's §III.B, each a pure function of a small
//! typed input returning a twist `[v; Ω]` (linear first, base frame, at the
//! tool-frame origin).
//!
//! The formulas are the paper's; where the paper leaves a quantity open the
//! input names it (`d`, the distance the schema's weight depends on, is
//! documented per schema). Outputs are finite for finite inputs; non-finite
//! inputs give a zero twist (a schema never produces a NaN command).

use nalgebra::{Point3, Rotation3, UnitQuaternion, Vector3, Vector6};

/// A twist from its linear and angular parts.
#[must_use]
pub fn twist(v: &Vector3<f64>, omega: &Vector3<f64>) -> Vector6<f64> {
    Vector6::new(v.x, v.y, v.z, omega.x, omega.y, omega.z)
}

/// `t` if every component is finite, else zero.
#[must_use]
pub fn finite_or_zero(t: Vector6<f64>) -> Vector6<f64> {
    if t.iter().all(|c| c.is_finite()) {
        t
    } else {
        Vector6::zeros()
    }
}

/// The sphere-of-influence weight `W_max · d / S`, 0 outside the sphere
/// (`d > S`) — the paper's `W_align`, and `V_path`'s magnitude inside the
/// sphere.
#[must_use]
pub fn influence(w_max: f64, d: f64, s: f64) -> f64 {
    if s.is_nan() || s <= 0.0 || d > s {
        0.0
    } else {
        w_max * d / s
    }
}

/// Teleoperation: the operator's bias, `v = k_v · v_m`, `Ω = k_Ω · Ω_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Teleoperation {
    /// The master device's command `[v_m; Ω_m]` (m/s, rad/s).
    pub master: Vector6<f64>,
    /// Translation scale master → slave, `k_v`.
    pub k_v: f64,
    /// Rotation scale master → slave, `k_Ω`.
    pub k_omega: f64,
}

/// [`Teleoperation`]'s output.
#[must_use]
pub fn teleoperation(i: &Teleoperation) -> Vector6<f64> {
    let v = i.master.fixed_rows::<3>(0) * i.k_v;
    let w = i.master.fixed_rows::<3>(3) * i.k_omega;
    finite_or_zero(twist(&v.into_owned(), &w.into_owned()))
}

/// Move_forward: constant speed along the tool path,
/// `v = V · (p_next − p)/|p_next − p|`, `Ω = W · (δ_next − δ)/|δ_next − δ|`.
///
/// Orientations are compared as the rotation taking the current tool
/// orientation to the next one (its rotation vector, base frame): for the
/// small steps of a path this is `δ_next − δ`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveForward {
    /// The tool's position `p(t)`, m.
    pub p: Vector3<f64>,
    /// The next path point `p_next`, m.
    pub p_next: Vector3<f64>,
    /// The tool's orientation `δ(t)`.
    pub delta: UnitQuaternion<f64>,
    /// The next path orientation `δ_next`.
    pub delta_next: UnitQuaternion<f64>,
    /// Speed `V_move_f`, m/s.
    pub speed: f64,
    /// Turn rate `W_move_f`, rad/s.
    pub turn_rate: f64,
}

/// [`MoveForward`]'s output (a direction shorter than 1 µm or 1 µrad
/// contributes nothing: the tool is there).
#[must_use]
pub fn move_forward(i: &MoveForward) -> Vector6<f64> {
    let v = (i.p_next - i.p)
        .try_normalize(1e-6)
        .map_or_else(Vector3::zeros, |u| u * i.speed);
    let w = (i.delta_next * i.delta.inverse())
        .scaled_axis()
        .try_normalize(1e-6)
        .map_or_else(Vector3::zeros, |u| u * i.turn_rate);
    finite_or_zero(twist(&v, &w))
}

/// Stay_on_path: `v = V_path · n_path`, `V_path = W_max · d / S`, `d` the
/// distance of the tool to the centre of the path, `n_path` the unit
/// vector from the tool towards it. Beyond the sphere of influence
/// (`d > S`) the magnitude saturates at `W_max`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StayOnPath {
    /// The tool's position, m.
    pub p: Vector3<f64>,
    /// The nearest point of the path's centre line, m.
    pub centre: Vector3<f64>,
    /// Largest speed `W_max`, m/s.
    pub w_max: f64,
    /// Radius of the sphere of influence `S`, m.
    pub s: f64,
}

/// [`StayOnPath`]'s output.
#[must_use]
pub fn stay_on_path(i: &StayOnPath) -> Vector6<f64> {
    let e = i.centre - i.p;
    let d = e.norm();
    let Some(n) = e.try_normalize(1e-12) else {
        return Vector6::zeros();
    };
    let mag = if i.s.is_nan() || i.s <= 0.0 || d > i.s {
        i.w_max
    } else {
        i.w_max * d / i.s
    };
    finite_or_zero(twist(&(n * mag), &Vector3::zeros()))
}

/// Align_tool: `Ω = W_align · (n × n_d + o × o_d + a × a_d)`,
/// `W_align = 0` for `d > S`, `W_max · d / S` for `d ≤ S`, `d` the tool's
/// distance from the work piece's surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignTool {
    /// The tool's orientation (columns `n, o, a`).
    pub current: Rotation3<f64>,
    /// The desired orientation (columns `n_d, o_d, a_d`).
    pub desired: Rotation3<f64>,
    /// The tool's distance from the surface, m.
    pub d: f64,
    /// Largest weight `W_max`, 1/s.
    pub w_max: f64,
    /// Radius of the sphere of influence `S`, m.
    pub s: f64,
}

/// [`AlignTool`]'s output.
#[must_use]
pub fn align_tool(i: &AlignTool) -> Vector6<f64> {
    let w_align = influence(i.w_max, i.d, i.s);
    let c = i.current.matrix();
    let d = i.desired.matrix();
    let mut sum = Vector3::zeros();
    for k in 0..3 {
        sum += c.column(k).cross(&d.column(k));
    }
    finite_or_zero(twist(&Vector3::zeros(), &(sum * w_align)))
}

/// Tool_offset: `v = V_offset · a`, `V_offset = 0` for `d > D + S`,
/// `W_max · (d − D)/S` for `d ≤ D + S`, `a` the approach vector, `d` the
/// tool's distance from the surface along it, `D` the desired offset.
/// Inside the surface's offset (`d < D`) it backs away, at most `W_max`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolOffset {
    /// The approach vector `a` (unit), base frame.
    pub a: Vector3<f64>,
    /// The tool's distance from the surface, m.
    pub d: f64,
    /// The desired offset `D`, m.
    pub offset: f64,
    /// Largest speed `W_max`, m/s.
    pub w_max: f64,
    /// Radius of the sphere of influence `S`, m.
    pub s: f64,
}

/// [`ToolOffset`]'s output.
#[must_use]
pub fn tool_offset(i: &ToolOffset) -> Vector6<f64> {
    let w = i.w_max.abs();
    if !(i.s > 0.0 && w.is_finite()) || i.d > i.offset + i.s {
        return Vector6::zeros();
    }
    let mag = i.w_max * (i.d - i.offset) / i.s;
    let mag = if mag.is_nan() { 0.0 } else { mag.clamp(-w, w) };
    finite_or_zero(twist(&(i.a * mag), &Vector3::zeros()))
}

/// Escape: `v = V₁ · e_random − V₂ · v_path/|v_path|`, `ω = W · e_random`:
/// backward-biased random motion out of a jam. The random unit vector is
/// an input (the coordinator draws it from its seeded generator).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Escape {
    /// The random unit vector `e_random`.
    pub e_random: Vector3<f64>,
    /// The path direction `v_path` (any length; zero: no backward bias).
    pub v_path: Vector3<f64>,
    /// Random gain `V₁`, m/s.
    pub v1: f64,
    /// Backward gain `V₂`, m/s.
    pub v2: f64,
    /// Rotation gain `W`, rad/s.
    pub w: f64,
}

/// [`Escape`]'s output.
#[must_use]
pub fn escape(i: &Escape) -> Vector6<f64> {
    let back = i
        .v_path
        .try_normalize(1e-12)
        .map_or_else(Vector3::zeros, |u| u * i.v2);
    let v = i.e_random * i.v1 - back;
    finite_or_zero(twist(&v, &(i.e_random * i.w)))
}

/// Avoid_obstacle (Arkin's classic repulsive field, in the paper's
/// magnitude-and-direction form): for each obstacle point within the
/// sphere of influence, `v = V_obst · (p − o)/|p − o|` with
///
/// ```text
/// V_obst = 0                       for d > S
///          G · (S − d)/(S − R)     for R < d ≤ S
///          V_sat                   for d ≤ R
/// ```
///
/// `d` the point's clearance from the tool (`|p − o| − r_tool`: the tool
/// is a sphere of radius `r_tool` about `p`), `S` the sphere of influence,
/// `R` the safety radius and `V_sat` the saturation that stands in for
/// Arkin's infinite magnitude inside `R` (commands stay finite). The
/// vectors of the `nearest` closest points in `S` are summed (all of them
/// for `nearest = 0`) and the sum's magnitude is capped at `V_sat`.
///
/// Non-finite points, points at the tool centre (no direction) and a
/// non-finite tool position are ignored; unusable parameters (non-finite,
/// `G < 0`, `R < 0`, `S ≤ R`, `V_sat < 0`) give a zero twist.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AvoidObstacle<'a> {
    /// The tool's centre `p`, m.
    pub p: Vector3<f64>,
    /// The tool's radius `r_tool` (its clearance is measured from this
    /// sphere), m.
    pub tool_radius: f64,
    /// The obstacle points `o`, same frame as `p`, m.
    pub obstacles: &'a [Point3<f64>],
    /// Gain `G` at the safety radius, m/s.
    pub gain: f64,
    /// Sphere of influence `S` (clearance), m.
    pub s: f64,
    /// Safety radius `R` (clearance), m.
    pub r: f64,
    /// Saturation `V_sat` inside `R` and cap of the sum, m/s.
    pub saturation: f64,
    /// How many of the nearest points in `S` are summed (0: all;
    /// at most [`AVOID_MAX_NEAREST`] otherwise).
    pub nearest: usize,
}

/// The largest `nearest` [`AvoidObstacle`] keeps (larger values sum this
/// many).
pub const AVOID_MAX_NEAREST: usize = 32;

/// [`AvoidObstacle`]'s repulsion magnitude at clearance `d` (the piecewise
/// `V_obst`, never above `V_sat`); 0 for unusable parameters or a NaN
/// `d`.
#[must_use]
pub fn avoid_magnitude(d: f64, gain: f64, s: f64, r: f64, saturation: f64) -> f64 {
    if !avoid_usable(gain, s, r, saturation) || d.is_nan() || d > s {
        0.0
    } else if d > r {
        (gain * (s - d) / (s - r)).min(saturation)
    } else {
        saturation
    }
}

fn avoid_usable(gain: f64, s: f64, r: f64, saturation: f64) -> bool {
    [gain, s, r, saturation].iter().all(|x| x.is_finite())
        && gain >= 0.0
        && r >= 0.0
        && s > r
        && saturation >= 0.0
}

/// [`AvoidObstacle`]'s output (linear only).
#[must_use]
pub fn avoid_obstacle(i: &AvoidObstacle<'_>) -> Vector6<f64> {
    if !(i.p.iter().all(|c| c.is_finite())
        && i.tool_radius.is_finite()
        && avoid_usable(i.gain, i.s, i.r, i.saturation))
    {
        return Vector6::zeros();
    }
    let n = if i.nearest == 0 {
        usize::MAX
    } else {
        i.nearest.min(AVOID_MAX_NEAREST)
    };
    // The nearest `n` points in S: (clearance, unit direction away).
    let mut best = [(f64::INFINITY, Vector3::zeros()); AVOID_MAX_NEAREST];
    let mut kept = 0usize;
    let mut sum = Vector3::zeros();
    for o in i.obstacles {
        let e = i.p - o.coords;
        let dist = e.norm();
        let d = dist - i.tool_radius;
        if !d.is_finite() || d > i.s || dist < 1e-12 {
            continue;
        }
        let u = e / dist;
        if n == usize::MAX {
            sum += u * avoid_magnitude(d, i.gain, i.s, i.r, i.saturation);
        } else if kept < n {
            best[kept] = (d, u);
            kept += 1;
        } else {
            // Replace the farthest kept point if this one is nearer.
            let (far, _) =
                best[..n]
                    .iter()
                    .enumerate()
                    .fold((0, f64::NEG_INFINITY), |(k, m), (j, b)| {
                        if b.0 > m { (j, b.0) } else { (k, m) }
                    });
            if d < best[far].0 {
                best[far] = (d, u);
            }
        }
    }
    for (d, u) in &best[..kept] {
        sum += u * avoid_magnitude(*d, i.gain, i.s, i.r, i.saturation);
    }
    let mag = sum.norm();
    if mag > i.saturation {
        sum *= i.saturation / mag;
    }
    finite_or_zero(twist(&sum, &Vector3::zeros()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn lin(t: &Vector6<f64>) -> Vector3<f64> {
        t.fixed_rows::<3>(0).into_owned()
    }
    fn ang(t: &Vector6<f64>) -> Vector3<f64> {
        t.fixed_rows::<3>(3).into_owned()
    }

    #[test]
    fn teleoperation_scales_master() {
        let t = teleoperation(&Teleoperation {
            master: Vector6::new(0.1, -0.2, 0.3, 0.01, 0.02, -0.03),
            k_v: 0.5,
            k_omega: 2.0,
        });
        assert_relative_eq!(lin(&t), Vector3::new(0.05, -0.1, 0.15), epsilon = 1e-15);
        assert_relative_eq!(ang(&t), Vector3::new(0.02, 0.04, -0.06), epsilon = 1e-15);
        let nan = teleoperation(&Teleoperation {
            master: Vector6::repeat(f64::NAN),
            k_v: 1.0,
            k_omega: 1.0,
        });
        assert_eq!(nan, Vector6::zeros());
    }

    #[test]
    fn move_forward_is_unit_direction_times_speed() {
        let q0 = UnitQuaternion::identity();
        let q1 = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.03, 0.04));
        let t = move_forward(&MoveForward {
            p: Vector3::new(1.0, 1.0, 1.0),
            p_next: Vector3::new(1.3, 1.4, 1.0),
            delta: q0,
            delta_next: q1,
            speed: 0.02,
            turn_rate: 0.1,
        });
        assert_relative_eq!(lin(&t), Vector3::new(0.6, 0.8, 0.0) * 0.02, epsilon = 1e-12);
        assert_relative_eq!(ang(&t), Vector3::new(0.0, 0.6, 0.8) * 0.1, epsilon = 1e-12);
        let at = move_forward(&MoveForward {
            p: Vector3::zeros(),
            p_next: Vector3::zeros(),
            delta: q0,
            delta_next: q0,
            speed: 1.0,
            turn_rate: 1.0,
        });
        assert_eq!(at, Vector6::zeros());
    }

    #[test]
    fn stay_on_path_is_proportional_then_saturates() {
        let i = |d: f64| StayOnPath {
            p: Vector3::new(0.0, 0.0, d),
            centre: Vector3::zeros(),
            w_max: 0.05,
            s: 0.01,
        };
        let t = stay_on_path(&i(0.004));
        assert_relative_eq!(
            lin(&t),
            Vector3::new(0.0, 0.0, -0.05 * 0.4),
            epsilon = 1e-15
        );
        let far = stay_on_path(&i(0.5));
        assert_relative_eq!(lin(&far), Vector3::new(0.0, 0.0, -0.05), epsilon = 1e-15);
        assert_eq!(stay_on_path(&i(0.0)), Vector6::zeros());
    }

    #[test]
    fn align_tool_piecewise_weight_and_direction() {
        let desired = Rotation3::identity();
        let theta = Vector3::new(0.001, -0.002, 0.0015);
        let current = Rotation3::from_scaled_axis(-theta);
        // Inside: n×n_d + o×o_d + a×a_d ≈ 2θ (small rotation θ to desired).
        let t = align_tool(&AlignTool {
            current,
            desired,
            d: 0.05,
            w_max: 4.0,
            s: 0.2,
        });
        assert_relative_eq!(ang(&t), theta * 2.0 * (4.0 * 0.05 / 0.2), epsilon = 1e-8);
        assert_eq!(lin(&t), Vector3::zeros());
        // Outside the sphere of influence: nothing.
        let out = align_tool(&AlignTool {
            current,
            desired,
            d: 0.21,
            w_max: 4.0,
            s: 0.2,
        });
        assert_eq!(out, Vector6::zeros());
        // Exactly the cross-product sum for a large rotation.
        let current = Rotation3::from_scaled_axis(Vector3::new(0.3, 1.0, -0.2));
        let t = align_tool(&AlignTool {
            current,
            desired,
            d: 0.1,
            w_max: 1.0,
            s: 0.2,
        });
        let c = current.matrix();
        let sum = c.column(0).cross(&Vector3::x())
            + c.column(1).cross(&Vector3::y())
            + c.column(2).cross(&Vector3::z());
        assert_relative_eq!(ang(&t), sum * 0.5, epsilon = 1e-12);
    }

    #[test]
    fn tool_offset_piecewise() {
        let a = Vector3::new(0.0, 0.0, -1.0);
        let i = |d: f64| ToolOffset {
            a,
            d,
            offset: 0.08,
            w_max: 0.02,
            s: 0.05,
        };
        assert_eq!(tool_offset(&i(0.131)), Vector6::zeros());
        let t = tool_offset(&i(0.1));
        assert_relative_eq!(lin(&t), a * (0.02 * 0.02 / 0.05), epsilon = 1e-15);
        let back = tool_offset(&i(0.07));
        assert_relative_eq!(lin(&back), a * (0.02 * -0.01 / 0.05), epsilon = 1e-15);
        // Deep inside: backs away at most W_max.
        let deep = tool_offset(&i(0.0));
        assert_relative_eq!(lin(&deep), -a * 0.02, epsilon = 1e-15);
    }

    #[test]
    fn escape_is_random_minus_backward() {
        let e = Vector3::new(0.0, 1.0, 0.0);
        let t = escape(&Escape {
            e_random: e,
            v_path: Vector3::new(3.0, 0.0, 0.0),
            v1: 0.01,
            v2: 0.02,
            w: 0.1,
        });
        assert_relative_eq!(lin(&t), Vector3::new(-0.02, 0.01, 0.0), epsilon = 1e-15);
        assert_relative_eq!(ang(&t), Vector3::new(0.0, 0.1, 0.0), epsilon = 1e-15);
    }

    #[test]
    fn avoid_obstacle_is_arkins_piecewise_repulsion() {
        let (g, s, r, sat) = (0.1, 0.08, 0.02, 0.5);
        let tool_r = 0.1;
        let one = |d: f64| {
            // A point along -x at clearance d from the tool sphere.
            let o = [Point3::new(-(tool_r + d), 0.0, 0.0)];
            lin(&avoid_obstacle(&AvoidObstacle {
                p: Vector3::zeros(),
                tool_radius: tool_r,
                obstacles: &o,
                gain: g,
                s,
                r,
                saturation: sat,
                nearest: 0,
            }))
        };
        // Beyond S: nothing.
        assert_eq!(one(0.081), Vector3::zeros());
        // Between R and S: G (S − d)/(S − R), away from the point (+x).
        for d in [0.021, 0.05, 0.079] {
            let v = one(d);
            assert_relative_eq!(v, Vector3::x() * (g * (s - d) / (s - r)), epsilon = 1e-12);
        }
        // At S it is 0, at R it is G: continuous ramp.
        assert_relative_eq!(one(s).norm(), 0.0, epsilon = 1e-12);
        assert_relative_eq!(avoid_magnitude(r + 1e-12, g, s, r, sat), g, epsilon = 1e-9);
        // Inside R (and inside the tool): saturated, never infinite.
        assert_relative_eq!(one(0.01), Vector3::x() * sat, epsilon = 1e-12);
        assert_relative_eq!(one(-0.05), Vector3::x() * sat, epsilon = 1e-12);
        // The ramp never exceeds the saturation.
        assert_relative_eq!(avoid_magnitude(0.021, 10.0, s, r, sat), sat);
    }

    #[test]
    fn avoid_obstacle_sums_the_nearest_points_and_caps_the_sum() {
        let (g, s, r, sat) = (0.1, 0.1, 0.0, 1.0);
        let mag = |d: f64| g * (s - d) / (s - r);
        let pts = [
            Point3::new(0.03, 0.0, 0.0),          // d = 0.03, pushes −x
            Point3::new(0.0, 0.05, 0.0),          // d = 0.05, pushes −y
            Point3::new(0.0, 0.0, -0.09),         // d = 0.09, pushes +z
            Point3::new(0.5, 0.0, 0.0),           // outside S
            Point3::new(f64::NAN, 0.0, 0.0),      // ignored
            Point3::new(f64::INFINITY, 0.0, 0.0), // ignored
            Point3::origin(),                     // at the centre: ignored
        ];
        let run = |nearest: usize, saturation: f64| {
            lin(&avoid_obstacle(&AvoidObstacle {
                p: Vector3::zeros(),
                tool_radius: 0.0,
                obstacles: &pts,
                gain: g,
                s,
                r,
                saturation,
                nearest,
            }))
        };
        let all = Vector3::new(-mag(0.03), -mag(0.05), mag(0.09));
        assert_relative_eq!(run(0, sat), all, epsilon = 1e-12);
        assert_relative_eq!(run(3, sat), all, epsilon = 1e-12);
        assert_relative_eq!(run(100, sat), all, epsilon = 1e-12);
        // The two nearest only.
        assert_relative_eq!(
            run(2, sat),
            Vector3::new(-mag(0.03), -mag(0.05), 0.0),
            epsilon = 1e-12
        );
        assert_relative_eq!(
            run(1, sat),
            Vector3::new(-mag(0.03), 0.0, 0.0),
            epsilon = 1e-12
        );
        // The sum's magnitude (0.087) is capped at the saturation, direction
        // kept (0.08 is above every single point's magnitude, 0.07 at most).
        let capped = run(0, 0.08);
        assert_relative_eq!(capped.norm(), 0.08, epsilon = 1e-12);
        assert_relative_eq!(capped.normalize(), all.normalize(), epsilon = 1e-12);
        // No points, a NaN tool or unusable parameters: nothing.
        let none = |p: Vector3<f64>, s: f64, r: f64| {
            avoid_obstacle(&AvoidObstacle {
                p,
                tool_radius: 0.0,
                obstacles: &pts,
                gain: g,
                s,
                r,
                saturation: sat,
                nearest: 0,
            })
        };
        assert_eq!(
            none(Vector3::new(f64::NAN, 0.0, 0.0), s, r),
            Vector6::zeros()
        );
        assert_eq!(none(Vector3::zeros(), 0.01, 0.02), Vector6::zeros());
        assert_eq!(none(Vector3::zeros(), f64::INFINITY, 0.0), Vector6::zeros());
    }

    proptest! {
        #[test]
        fn avoid_obstacle_is_finite_and_bounded(
            p in prop::array::uniform3(prop_oneof![
                Just(f64::NAN), Just(f64::INFINITY), -1e9..1e9f64, -1.0..1.0f64]),
            pts in prop::collection::vec(prop::array::uniform3(prop_oneof![
                Just(f64::NAN), Just(f64::NEG_INFINITY), -1e9..1e9f64, -1.0..1.0f64]), 0..40),
            k in prop::array::uniform6(prop_oneof![
                Just(f64::NAN), Just(f64::INFINITY), -1e9..1e9f64, 0.0..1.0f64]),
            nearest in 0usize..50,
        ) {
            let obstacles: Vec<Point3<f64>> =
                pts.iter().map(|q| Point3::new(q[0], q[1], q[2])).collect();
            let t = avoid_obstacle(&AvoidObstacle {
                p: Vector3::new(p[0], p[1], p[2]),
                tool_radius: k[0],
                obstacles: &obstacles,
                gain: k[1],
                s: k[2],
                r: k[3],
                saturation: k[4],
                nearest,
            });
            prop_assert!(t.iter().all(|c| c.is_finite()));
            prop_assert!(ang(&t) == Vector3::zeros());
            if avoid_usable(k[1], k[2], k[3], k[4]) {
                prop_assert!(lin(&t).norm() <= k[4] * (1.0 + 1e-12));
            }
        }

        #[test]
        fn schemas_never_emit_nan(x in prop::array::uniform6(prop_oneof![
            Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY), -1e9..1e9f64])) {
            let v = Vector3::new(x[0], x[1], x[2]);
            let w = Vector3::new(x[3], x[4], x[5]);
            let outs = [
                teleoperation(&Teleoperation { master: Vector6::from(x), k_v: x[0], k_omega: x[1] }),
                stay_on_path(&StayOnPath { p: v, centre: w, w_max: x[2], s: x[3] }),
                tool_offset(&ToolOffset { a: v, d: x[4], offset: x[5], w_max: x[0], s: x[1] }),
                escape(&Escape { e_random: v, v_path: w, v1: x[0], v2: x[1], w: x[2] }),
            ];
            for o in outs {
                prop_assert!(o.iter().all(|c| c.is_finite()));
            }
        }
    }
}
