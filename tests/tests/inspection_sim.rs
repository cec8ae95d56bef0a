//! Inspection on the simulated cell of `config/sim-cell.toml`: the
//! structured-light sensor `sl-base` scans its pan/tilt range
//! (`hotcell_controllers::perception::scan`) for a pipe whose pose it is
//! not given, through `hotcell::measure::measure_pipe`.
//!
//! The scene of the test's config copy has the pipe moved and turned away
//! from where the sensor looks at start (its configured initial pan/tilt,
//! the scan's start): the scan must search, find it and model it, the
//! radius and axis within 3σ of the truth (the σ it reports: the pan/tilt
//! encoders' quantisation is in its covariance, the model fused over
//! several views).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use hotcell::config::{self, CellConfig};
use hotcell::measure::{Locate, measure_pipe};
use hotcell::teleauto::world_pipe;
use hotcell_hal::pantilt::PanTilt as _;

const NOMINAL: &str = "radius = 0.15\nhalf_length = 1.0\npose = { xyz = [0.65, 0.0, 0.35], rpy = [1.5707963267948966, 0.0, 0.0] }";

fn config_with_pipe(pipe: &str) -> CellConfig {
    let base = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/sim-cell.toml"
    ))
    .unwrap();
    assert!(base.contains(NOMINAL));
    config::parse(&base.replace(NOMINAL, pipe), "moved-pipe.toml").unwrap()
}

/// Scans for the pipe of `pipe` (a scene entry's radius, half length and
/// pose) and checks the model against the scene's cylinder.
fn finds_and_models(pipe: &str) -> usize {
    let config = config_with_pipe(pipe);
    let cell = hotcell::cell::build_sim(&config).unwrap();
    let start = cell
        .sim()
        .pan_tilt("sl-base-pt")
        .unwrap()
        .state()
        .unwrap()
        .position;
    let t0 = cell.sim().now();
    let r = measure_pipe(&config, &cell, Some("sl-base")).unwrap();
    let spent = cell.sim().now().saturating_since(t0).as_secs_f64();
    let truth = world_pipe(&cell, "pipe").unwrap();
    let m = &r.measurement;
    // The measurement's frame is the arm's base, the world here.
    assert_eq!(r.world_from_base, nalgebra::Isometry3::identity());
    let k = truth.axis.into_inner();
    let w = m.axis_point.coords - truth.axis_point;
    let across = (w - k * w.dot(&k)).norm();
    let angle = m.axis_dir.dot(&k).abs().clamp(0.0, 1.0).acos();
    let (sp, sd) = (
        m.axis_point_covariance.trace().sqrt(),
        m.axis_dir_covariance.trace().sqrt(),
    );
    eprintln!(
        "start pan/tilt ({:.3}, {:.3}), found at ({:.3}, {:.3}) after {} views, {spent:.2} s simulated; \
         r = {:.5} ± {:.5} m ({:+.2}σ, truth {:.3}), axis {:.2e} m off (σ {sp:.1e}, {:.2}σ), {angle:.2e} rad (σ {sd:.1e}, {:.2}σ), {} points, {} views fused",
        start.pan,
        start.tilt,
        r.pan_tilt.pan,
        r.pan_tilt.tilt,
        r.views_scanned,
        m.radius,
        m.radius_sigma,
        (m.radius - truth.radius) / m.radius_sigma,
        truth.radius,
        across,
        across / sp,
        angle / sd,
        m.points_used,
        m.views
    );
    for v in &r.scan_views {
        eprintln!("  {v:?}");
    }
    assert_eq!(r.located_by, Locate::Scan);
    assert!((r.locate_seconds - spent).abs() < 1e-9);
    assert!(
        (m.radius - truth.radius).abs() <= 3.0 * m.radius_sigma,
        "radius"
    );
    assert!(across <= 3.0 * sp, "axis off by {across} m (σ {sp})");
    assert!(angle <= 3.0 * sd, "axis tilted by {angle} rad (σ {sd})");
    assert!(m.points_used >= 80, "{} points", m.points_used);
    // The find was verified against its re-measurement, and the model
    // fuses the re-centred view with more views along the axis.
    let finding = r
        .scan_views
        .iter()
        .rev()
        .find(|v| v.found && !v.rejected)
        .unwrap();
    assert!(
        finding.verification.is_some_and(|d| d <= 20.5),
        "{finding:?}"
    );
    assert!(m.views >= 3, "{} views fused", m.views);
    r.views_scanned
}

#[test]
fn the_scan_finds_a_pipe_moved_away_from_the_sensor_aim() {
    // Moved to the sensor's left and turned: at start the sensor looks
    // at where the config's pipe was (pan −0.656 rad).
    let views = finds_and_models(
        "radius = 0.13\nhalf_length = 0.6\npose = { xyz = [0.5, 1.0, 0.3], rpy = [1.5707963267948966, 0.0, 0.7] }",
    );
    assert!(
        views > 1,
        "found in the start view: the test does not search"
    );
}
