//! Teleautonomy's move_to_goal bending the tool's trajectory around an
//! obstacle (the paper's mid_range_tracking: "the trajectory is further
//! modified to avoid obstacles"), on a copy of `config/sim-cell.toml` with
//! a 6 cm box (a valve body on a bracket, `bracket`) hanging across the
//! straight line from the arm's start pose to the cut's start.
//!
//! The obstacle points come from perception: the structured-light
//! measurement of the pipe the cut's model comes from (the config's
//! `[inspection] perceived_pipe`: the scan, `hotcell::measure::measure_pipe`,
//! or the sensor aimed at the nominal pipe) supplies the fitted cylinder
//! and its range points near it (within a third of an alias's depth step of
//! the fitted surface: the rest of a range map matched in the pipe's
//! working range may be surfaces outside it aliased into it); the range map
//! is completed by ray casting the simulator's scene through the same
//! camera at its measured pose (an idealised range sensor: one ray every
//! 8 px over the camera's image, each hit kept when the projector sees it
//! too, with the structured-light depth noise model `σ_z = z² σ_px / (f b)`
//! as its covariance along the ray). The obstacle agent
//! (`agents::obstacle_points`) keeps the points the fitted cylinder does
//! not explain, beyond a margin of its surface (the pipe's own spots,
//! biased off the surface at its silhouette, are not obstacles); they go to
//! the controller in the world frame through `CutParams::obstacles`. The
//! cut's pipe model is the perceived one (`PerceivedPipe`, on the cut's own
//! cell with the bracket in it).
//!
//! The tool's clearance is the blade's: the sphere of the blade radius
//! about the blade centre (ground truth) against the box's exact signed
//! distance. Without avoid_obstacle the tool goes through the box; with
//! it the tool stays clear by at least the safety radius R and the cut
//! still meets its 1 mm path budget.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use hotcell::cell::build_sim;
use hotcell::config::{self, CellConfig, ToolConfig};
use hotcell::teleauto::{CutParams, CutRun, Driver, GroundTruthPipe, PerceivedPipe, run_cut};
use hotcell_controllers::perception::agents;
use hotcell_controllers::perception::triangulate::RangePoint;
use hotcell_controllers::teleauto::{State, TeleautoConfig};
use nalgebra::{Point2, Point3};

/// The obstacle: a 6 cm box 0.1 m beside the middle of the straight line
/// from the start pose's blade centre to the docking stand-off.
const BRACKET: &str = r#"
[[scene]]
name = "bracket"
shape = "box"
half_extents = [0.03, 0.03, 0.03]
pose = { xyz = [0.386, 0.16, 0.386], rpy = [0.0, 0.0, 0.0] }
reflectance = 0.5
"#;

/// The sensor's baseline (sl-base), m, and disparity noise, px, of the
/// idealised range map's depth noise.
const BASELINE: f64 = 0.12;
/// The projected grid's pitch (40 px at 1400 px focal length), rad.
const PITCH: f64 = 40.0 / 1400.0;
const SIGMA_PX: f64 = 0.2;
/// The obstacle agent's gate, σ.
const GATE: f64 = 3.0;
/// The obstacle agent's margin about the fitted surface, m.
const PIPE_MARGIN: f64 = 0.01;

fn scenario() -> CellConfig {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/sim-cell.toml");
    let text = std::fs::read_to_string(path).unwrap() + BRACKET;
    config::parse(&text, "sim-cell.toml + bracket").unwrap()
}

/// What perception reports of the obstacle.
struct Perceived {
    /// The obstacle agent's points, world frame.
    world: Vec<Point3<f64>>,
    /// Range points cast (the range map's ray-cast part).
    cast: usize,
    /// Obstacle points on the bracket (within 2 mm of its surface).
    on_bracket: usize,
    /// Obstacle points within 5 mm of the pipe's surface (false alarms:
    /// grazing points at the silhouette, beyond the fitted patch), world
    /// frame.
    near_pipe: Vec<Point3<f64>>,
    /// The sensor used.
    sensor: String,
    /// How the pipe was located.
    located_by: hotcell::measure::Locate,
}

/// The measurement the cut's perceived model comes from
/// (`PerceivedPipe`'s choice).
fn measure(
    config: &CellConfig,
    handle: &hotcell::cell::SimCellHandle,
) -> hotcell::measure::PipeMeasurement {
    let aim = config
        .inspection
        .as_ref()
        .and_then(|i| i.get_ref().perceived_pipe)
        == Some(config::PerceivedPipeLocate::Aim);
    if aim {
        hotcell::measure::aim_and_measure_pipe(config, handle, None).unwrap()
    } else {
        hotcell::measure::measure_pipe(config, handle, None).unwrap()
    }
}

fn perceive(config: &CellConfig, margin: f64) -> Perceived {
    let handle = build_sim(config).unwrap();
    let sim = handle.sim();
    let r = measure(config, &handle);
    let k = r.intrinsics;
    let world_from_cam = sim.optical_pose(&r.camera).unwrap();
    let projector = sim.optical_pose(&r.projector).unwrap().translation.vector;
    let origin = Point3::from(world_from_cam.translation.vector);
    let mut cast = Vec::new();
    for v in (0..k.height).step_by(8) {
        for u in (0..k.width).step_by(8) {
            let ray_cam = k.ray(Point2::new(f64::from(u), f64::from(v)));
            let dir = nalgebra::Unit::new_normalize(world_from_cam.rotation * ray_cam.into_inner());
            let Some(hit) = sim.with_scene(|s| {
                s.raycast(&origin, &dir, 3.0)
                    .filter(|h| s.is_visible(&Point3::from(projector), &h.point))
            }) else {
                continue;
            };
            let point = world_from_cam.inverse() * hit.point;
            let sigma = point.z * point.z * SIGMA_PX / (k.fx * BASELINE);
            let ray = ray_cam.into_inner();
            cast.push(RangePoint {
                point,
                covariance: ray * ray.transpose() * sigma * sigma,
                ray,
                detection: usize::MAX,
                dot: usize::MAX,
            });
        }
    }
    let mut m = r.measurement.clone();
    // The structured-light points are matched in the pipe's working range
    // (one disparity pitch wide): a surface outside it aliases into it by
    // a whole pitch, a depth step of z² · pitch / b (≈ 0.15 m at 0.8 m) —
    // the floor behind the pipe reappears as a phantom patch 0.1 m above
    // it. Only the points within a third of that step of the fitted
    // surface are unambiguous (the pipe, its silhouette's biased spots
    // included); the rest of the range map is the ray-cast one.
    let cyl = m.camera_fit.cylinder;
    m.points.retain(|p| {
        let step = p.point.z * p.point.z * PITCH / BASELINE;
        cyl.residual(&p.point).abs() < step / 3.0
    });
    let n_cast = cast.len();
    m.points.extend(cast);
    let base = agents::obstacle_points(&m, &r.base_from_cam, GATE, margin);
    let world: Vec<Point3<f64>> = base.iter().map(|p| r.world_from_base * p).collect();
    let (on_bracket, near_pipe) = sim.with_scene(|s| {
        let near = |name: &str, p: &Point3<f64>, tol: f64| {
            s.primitive(name)
                .and_then(|b| b.signed_distance(p))
                .is_some_and(|d| d.abs() < tol)
        };
        (
            world.iter().filter(|p| near("bracket", p, 2e-3)).count(),
            world
                .iter()
                .filter(|p| near("pipe", p, 5e-3))
                .copied()
                .collect(),
        )
    });
    Perceived {
        world,
        cast: n_cast,
        on_bracket,
        near_pipe,
        sensor: r.sensor,
        located_by: r.located_by,
    }
}

/// The smallest clearance of the blade's sphere from the bracket over the
/// run, m (negative: the tool is in the box), and when.
fn min_clearance(config: &CellConfig, run: &CutRun, blade_radius: f64) -> (f64, f64) {
    let handle = build_sim(config).unwrap();
    handle.sim().with_scene(|s| {
        let b = s.primitive("bracket").unwrap();
        run.samples
            .iter()
            .map(|smp| {
                let p = Point3::from(smp.world_from_tool.translation.vector);
                (b.signed_distance(&p).unwrap() - blade_radius, smp.t)
            })
            .fold((f64::INFINITY, 0.0), |a, x| if x.0 < a.0 { x } else { a })
    })
}

/// The saw's blade radius in `config`, m.
fn blade_radius(config: &CellConfig) -> f64 {
    let arm = config.arm[0].get_ref();
    let ToolConfig::CircularSaw(s) = *arm.tool.as_ref().unwrap().get_ref() else {
        panic!("the arm carries a circular saw");
    };
    s.blade_radius
}

fn ground_truth() -> GroundTruthPipe {
    GroundTruthPipe {
        name: "pipe".to_owned(),
    }
}

/// The reference cell (its box obstacle well to the arm's right): the
/// obstacle agent's points (the floor, that box, the pipe's silhouette)
/// handed to the controller leave the cut exactly as without them —
/// avoid_obstacle is inactive when nothing is within its sphere of
/// influence.
#[test]
fn far_obstacles_leave_the_cut_unchanged() {
    let config = config::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/sim-cell.toml"
    ))
    .unwrap();
    let seen = perceive(&config, PIPE_MARGIN);
    eprintln!("reference cell: {} obstacle points", seen.world.len());
    assert!(!seen.world.is_empty());
    let plain = run_cut(
        &config,
        Driver::Teleautonomy,
        &CutParams::default(),
        &ground_truth(),
    )
    .unwrap();
    let params = CutParams {
        obstacles: seen.world,
        ..CutParams::default()
    };
    let with = run_cut(&config, Driver::Teleautonomy, &params, &ground_truth()).unwrap();
    assert!(with.samples.iter().all(|s| s.active & 64 == 0));
    assert_eq!(plain.metrics, with.metrics);
    assert_eq!(plain.samples.len(), with.samples.len());
}

#[test]
fn move_to_goal_bends_around_a_perceived_obstacle() {
    let config = scenario();
    let seen = perceive(&config, PIPE_MARGIN);
    eprintln!(
        "perception ({}, {}): {} range points cast, {} obstacle points, {} on the bracket, {} within 5 mm of the pipe",
        seen.sensor,
        seen.located_by.as_str(),
        seen.cast,
        seen.world.len(),
        seen.on_bracket,
        seen.near_pipe.len()
    );
    // The agent sees the bracket.
    assert!(seen.on_bracket >= 20, "{}", seen.on_bracket);

    let source = PerceivedPipe {
        config: config.clone(),
        sensor: None,
    };
    let blade = blade_radius(&config);
    let r_safe = TeleautoConfig::default().avoid_r;
    let off = run_cut(
        &config,
        Driver::Teleautonomy,
        &CutParams::default(),
        &source,
    )
    .unwrap();
    let on_params = CutParams {
        obstacles: seen.world.clone(),
        ..CutParams::default()
    };
    let on = run_cut(&config, Driver::Teleautonomy, &on_params, &source).unwrap();
    let (c_off, t_off) = min_clearance(&config, &off, blade);
    let (c_on, t_on) = min_clearance(&config, &on, blade);
    eprintln!(
        "avoidance off: min clearance {:.1} mm at {t_off:.2} s; {:?}",
        c_off * 1e3,
        off.metrics
    );
    eprintln!(
        "avoidance on:  min clearance {:.1} mm at {t_on:.2} s; {:?}",
        c_on * 1e3,
        on.metrics
    );
    // No point of the pipe itself reaches avoid_obstacle (the margin).
    assert!(seen.near_pipe.is_empty(), "{:?}", seen.near_pipe);
    // Without avoidance the straight move goes through the box.
    assert!(c_off < 0.0, "{c_off}");
    // With it the blade keeps at least the safety radius.
    assert!(c_on >= r_safe, "{c_on}");
    // avoid_obstacle was active, in move_to_goal only.
    assert!(on.samples.iter().any(|s| s.active & 64 != 0));
    assert!(
        on.samples
            .iter()
            .filter(|s| s.active & 64 != 0)
            .all(|s| matches!(s.state, State::MoveToGoal(_)))
    );
    assert!(off.samples.iter().all(|s| s.active & 64 == 0));
    // And the cut still completes within its budgets.
    let m = on.metrics;
    assert!(m.completed);
    assert_eq!((m.jams, m.recoveries), (0, 0));
    assert!(m.path_rms_mm <= 1.0, "{}", m.path_rms_mm);
    assert!(m.orientation_err_deg <= 1.0, "{}", m.orientation_err_deg);
}

/// The pipe's own range points are not obstacles: without the margin the
/// agent flags spots of the pipe (clipped at its silhouette, biased off
/// the fitted surface by millimetres, many of their σ); with it, none
/// within 5 mm of the pipe reaches avoid_obstacle, and the bracket is
/// still seen whole.
#[test]
fn the_pipes_own_points_are_not_obstacles() {
    let config = scenario();
    let bare = perceive(&config, 0.0);
    let seen = perceive(&config, PIPE_MARGIN);
    let run = run_cut(
        &config,
        Driver::Teleautonomy,
        &CutParams::default(),
        &ground_truth(),
    )
    .unwrap();
    let reach = TeleautoConfig::default().avoid_s + blade_radius(&config);
    let length = run.ideal.length();
    // The nearest distance of `points` to the ideal path of the blade's
    // centre (sampled).
    let nearest = |points: &[Point3<f64>]| {
        points
            .iter()
            .map(|p| {
                (0..=200)
                    .map(|i| (p.coords - run.ideal.point(length * f64::from(i) / 200.0)).norm())
                    .fold(f64::INFINITY, f64::min)
            })
            .fold(f64::INFINITY, f64::min)
    };
    let (d_bare, d_seen) = (nearest(&bare.near_pipe), nearest(&seen.near_pipe));
    eprintln!(
        "{}: without the margin {} obstacle points within 5 mm of the pipe, nearest {:.0} mm from the path \
         (avoid_obstacle's reach of the blade centre {:.0} mm); with it {} ({} obstacle points, {} on the bracket)",
        bare.located_by.as_str(),
        bare.near_pipe.len(),
        d_bare * 1e3,
        reach * 1e3,
        seen.near_pipe.len(),
        seen.world.len(),
        seen.on_bracket
    );
    assert!(!bare.near_pipe.is_empty());
    assert!(seen.near_pipe.is_empty() && d_seen.is_infinite());
    assert!(seen.on_bracket >= 20 && seen.on_bracket == bare.on_bracket);
}
