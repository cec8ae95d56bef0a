//! `hotcell demo`: the cell's experiments end to end on the simulated
//! cell, on the injected clock (faster than real time), deterministic from
//! the seed; writes `metrics.json` and `report.md` (with SVG figures)
//! into the output directory, and `timing.json`: each phase's (and each
//! cut run's) simulated and wall-clock time and their ratio, apart because
//! wall time differs run to run while `metrics.json` is byte-identical for
//! a seed (it holds the simulated seconds per phase, `simulated_s`).
//!
//! The demo is a list of **phases** ([`PHASES`]); each runs on its own
//! freshly built cell (so adding a phase does not change another's
//! figures), adds its object to the [`Metrics`] and its sections and
//! figures to the report. Today:
//!
//! - `telecollaboration` (the paper's §IV): the Fig. 12 sphere exploration
//!   and the approach to the scene's pipe along the virtual tunnel and
//!   cone, guided and in free mode ([`crate::telecollab`]).
//!
//! Inspection/perception and the teleautonomy cut slot in as further
//! entries of [`PHASES`] and fields of [`Metrics`].

use core::fmt::Write as _;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use hotcell_controllers::teleauto::{Hold, MoveStage, State, ToolStage};

use crate::config::{self, CellConfig, ConfigError};
use crate::teleauto::{CutRun, CutSample};
use crate::telecollab::{
    ApproachParams, ApproachRun, ApproachSizes, ApproachSpec, ArmTeleopRun, CobotRig, SphereParams,
    SphereRun, TelecollabError, TeleopRig, approach, approach_from_pipe, arm_approach_from_pipe,
    arm_teleop_approach, sphere_exploration,
};

/// The config `hotcell demo` uses by default.
pub const DEFAULT_CONFIG: &str = "config/sim-cell.toml";
/// The output directory `hotcell demo` uses by default.
pub const DEFAULT_OUT: &str = "target/hotcell-demo";

/// Why the demo failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DemoError {
    /// The config did not load.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A phase failed.
    #[error("phase {phase}")]
    Phase {
        /// The phase.
        phase: &'static str,
        /// Why.
        #[source]
        source: TelecollabError,
    },
    /// Writing the output failed.
    #[error("writing {path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The metrics did not serialise.
    #[error("serialising the metrics")]
    Json(#[from] serde_json::Error),
    /// The recording (`--record`) failed.
    #[error("recording")]
    Record(#[source] hotcell_runtime::replay::TapeError),
}

impl DemoError {
    /// The portable classification.
    #[must_use]
    pub fn kind(&self) -> hotcell_hal::ErrorKind {
        match self {
            Self::Config(_) => hotcell_hal::ErrorKind::InvalidCommand,
            Self::Phase { source, .. } => source.kind(),
            Self::Io { .. } | Self::Json(_) => hotcell_hal::ErrorKind::Other,
            Self::Record(e) => hotcell_hal::Error::kind(e),
        }
    }
}

/// What to run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DemoOptions {
    /// The cell config.
    pub config: PathBuf,
    /// Overrides the config's seed.
    pub seed: Option<u64>,
    /// The output directory (created).
    pub out: PathBuf,
    /// Record the controllers' runs at the HAL boundary into this MCAP
    /// file (`hotcell replay` checks it; [`crate::replay`]).
    pub record: Option<PathBuf>,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            config: PathBuf::from(DEFAULT_CONFIG),
            seed: None,
            out: PathBuf::from(DEFAULT_OUT),
            record: None,
        }
    }
}

/// `metrics.json`: one object per phase that ran.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Metrics {
    /// The cell's name.
    pub cell: String,
    /// The simulator seed.
    pub seed: u64,
    /// The phases that ran, in order.
    pub phases: Vec<&'static str>,
    /// Simulated time of each phase's cells, s (the wall time and the
    /// real-time factor are in `timing.json`: they differ run to run).
    pub simulated_s: BTreeMap<&'static str, f64>,
    /// The telecollaboration phase.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub telecollaboration: Option<TelecollabMetrics>,
    /// The teleautonomy phase.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub teleautonomy: Option<TeleautoMetrics>,
}

/// The teleautonomy phase's object: the circumferential cut, manual and
/// teleautonomous on the same seed, and teleautonomy with a jam and a
/// sensor dropout injected.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TeleautoMetrics {
    /// Where the controller's pipe model came from.
    pub pipe_source: String,
    /// Manual teleoperation by the simulated operator.
    pub manual: crate::teleauto::CutMetrics,
    /// Teleautonomy.
    pub teleautonomy: crate::teleauto::CutMetrics,
    /// Teleautonomy with a jam and a wrist-sensor dropout injected.
    pub teleautonomy_faults: crate::teleauto::CutMetrics,
}

/// One approach's figures (guided, or in `free_mode`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ApproachMetrics {
    /// Distance of the tool point from p_f at the end, mm.
    pub approach_final_pos_err_mm: f64,
    /// Angle of the tool axis from the goal's at the end, deg.
    pub approach_final_ang_err_deg: f64,
    /// First time within ε_f and α of the goal, s (`null`: never).
    pub approach_time_s: Option<f64>,
    /// Path length of the tool point, mm.
    pub approach_path_length_mm: f64,
    /// Ticks (1 ms) outside the tunnel or the cone (ground truth).
    pub fixture_violations: usize,
    /// Ticks outside the tunnel.
    pub tunnel_violations: usize,
    /// Ticks outside the cone.
    pub cone_violations: usize,
}

impl From<&ApproachRun> for ApproachMetrics {
    fn from(r: &ApproachRun) -> Self {
        Self {
            approach_final_pos_err_mm: r.final_pos_err * 1e3,
            approach_final_ang_err_deg: r.final_ang_err.to_degrees(),
            approach_time_s: r.reached_after,
            approach_path_length_mm: r.path_length * 1e3,
            fixture_violations: r.fixture_violations(),
            tunnel_violations: r.tunnel_violations,
            cone_violations: r.cone_violations,
        }
    }
}

/// The telecollaboration phase's object.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TelecollabMetrics {
    /// Mean tangential force on the sphere, N (the paper: ≈ 0.5 N).
    pub sphere_tangential_force_mean_n: f64,
    /// Of which the simulated mass (mean component of `M·a` along the
    /// force), N.
    pub sphere_mass_force_n: f64,
    /// Of which the simulated damping (`B·v`), N.
    pub sphere_damping_force_n: f64,
    /// The rest (deadband, tremor not followed), N.
    pub sphere_rest_force_n: f64,
    /// Mean normal force the wheels held, N.
    pub sphere_normal_force_mean_n: f64,
    /// Largest distance from the sphere, µm (target ≤ 25 µm).
    pub sphere_normal_dev_max_um: f64,
    /// RMS distance from the sphere, µm.
    pub sphere_normal_dev_rms_um: f64,
    /// Mean exploration speed, mm/s.
    pub sphere_mean_speed_mm_s: f64,
    /// The admittance's linear mass, kg.
    pub admittance_mass_kg: f64,
    /// The admittance's linear damping, N·s/m.
    pub admittance_damping_n_s_per_m: f64,
    /// Where the tunnel and cone came from.
    pub approach_source: String,
    /// Tunnel length in the hand controller, mm.
    pub approach_length_mm: f64,
    /// Tunnel radius at the goal ε_f, mm.
    pub approach_eps_f_mm: f64,
    /// Cone half-angle α, deg.
    pub approach_alpha_deg: f64,
    /// Rotation between start and goal orientation, deg.
    pub approach_rotation_deg: f64,
    /// Translation scale saw : hand controller.
    pub approach_k_v: f64,
    /// Rotation scale saw : hand controller.
    pub approach_k_omega: f64,
    /// The guided approach.
    #[serde(flatten)]
    pub guided: ApproachMetrics,
    /// The same operator in free mode.
    pub free_mode: ApproachMetrics,
    /// Teleoperation of the arm's saw through the hand controller.
    pub arm_teleop: ArmTeleopMetrics,
    /// Largest commanded wheel lateral force over the slip limit in any of
    /// the runs above (checked ≤ 1; `telecollab::SlipTally`).
    pub max_wheel_lateral_force_ratio: f64,
}

/// One teleoperated approach's figures, the saw in the arm's space.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ArmTeleopFigures {
    /// The saw's distance from p_f at the end, mm.
    pub final_pos_err_mm: f64,
    /// The saw's axes from the goal's at the end, deg.
    pub final_ang_err_deg: f64,
    /// First time within ε_f and α (arm space), s (`null`: never).
    pub time_s: Option<f64>,
    /// The saw's path length, mm.
    pub path_length_mm: f64,
    /// Ticks (1 ms) the saw was outside its tunnel or cones.
    pub fixture_violations: usize,
    /// Deepest excursion through the saw's tunnel wall, mm (≤ 0: never).
    pub max_penetration_mm: f64,
    /// Mean outward force of the operator along the tunnel wall's normal
    /// where the wall held, N.
    pub felt_normal_force_mean_n: f64,
    /// Largest distance of the saw from the cobot's mapped pose, mm.
    pub tracking_err_max_mm: f64,
}

impl From<&ArmTeleopRun> for ArmTeleopFigures {
    fn from(r: &ArmTeleopRun) -> Self {
        Self {
            final_pos_err_mm: r.final_pos_err * 1e3,
            final_ang_err_deg: r.final_ang_err.to_degrees(),
            time_s: r.reached_after,
            path_length_mm: r.path_length * 1e3,
            fixture_violations: r.fixture_violations(),
            max_penetration_mm: r.max_penetration * 1e3,
            felt_normal_force_mean_n: r.felt_normal_force_mean,
            tracking_err_max_mm: r.tracking_err_max * 1e3,
        }
    }
}

/// `telecollaboration.arm_teleop`: the saw driven through the hand
/// controller along its tunnel into the pipe.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ArmTeleopMetrics {
    /// The saw's tunnel length, mm.
    pub length_mm: f64,
    /// The saw's tunnel radius at the goal ε_f, mm.
    pub eps_f_mm: f64,
    /// The saw's cone half-angle α, deg.
    pub alpha_deg: f64,
    /// Translation scale saw : hand controller.
    pub k_v: f64,
    /// Rotation scale saw : hand controller.
    pub k_omega: f64,
    /// Guided by the mapped fixture.
    pub guided: ArmTeleopFigures,
    /// The same operator in free mode.
    pub free_mode: ArmTeleopFigures,
}

/// `timing.json`'s entry for a phase (or one run of a phase,
/// `phase.run`): simulated against wall-clock time.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PhaseTiming {
    /// The phase, or `phase.run`.
    pub name: String,
    /// Simulated time, s.
    pub simulated_s: f64,
    /// Wall-clock time, s ([`Instant`]).
    pub wall_s: f64,
    /// `simulated_s / wall_s`: how many times faster than real time.
    pub real_time_factor: f64,
}

impl PhaseTiming {
    fn new(name: impl Into<String>, simulated_s: f64, started: Instant) -> Self {
        let wall_s = started.elapsed().as_secs_f64();
        Self {
            name: name.into(),
            simulated_s,
            wall_s,
            real_time_factor: if wall_s > 0.0 {
                simulated_s / wall_s
            } else {
                f64::INFINITY
            },
        }
    }

    /// One line for the terminal.
    #[must_use]
    pub fn line(&self) -> String {
        format!(
            "{}: simulated {:.2} s in {:.2} s wall time ({:.1}× real time)",
            self.name, self.simulated_s, self.wall_s, self.real_time_factor
        )
    }
}

/// `timing.json`: wall-clock figures, kept out of `metrics.json` (which is
/// byte-identical for a seed).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Timing {
    /// The cell's name.
    pub cell: String,
    /// The simulator seed.
    pub seed: u64,
    /// Each phase, and the runs of phases that time them.
    pub phases: Vec<PhaseTiming>,
    /// The whole demo's phases.
    pub total: PhaseTiming,
}

/// A report section: markdown and the SVG files it references.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Section {
    /// Markdown, starting with a `##` heading.
    pub markdown: String,
    /// `(file name, SVG text)`.
    pub figures: Vec<(String, String)>,
}

/// Everything the phases produce.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoOutput {
    /// `metrics.json`'s content.
    pub metrics: Metrics,
    /// The report's sections.
    pub sections: Vec<Section>,
    /// One line per phase for the terminal.
    pub summary: Vec<String>,
    /// Simulated time of every phase's cells, s.
    pub simulated_seconds: f64,
    /// Wall-clock timings of the phases and their runs.
    pub timing: Vec<PhaseTiming>,
    /// Where the phases record their controllers (`--record`).
    pub record: Option<crate::replay::DemoRecord>,
}

/// A phase: its name and what it runs.
pub type Phase = (
    &'static str,
    fn(&CellConfig, &mut DemoOutput) -> Result<(), TelecollabError>,
);

/// The demo's phases, in order.
pub const PHASES: &[Phase] = &[
    ("telecollaboration", telecollaboration),
    ("teleautonomy", teleautonomy),
];

/// Runs every phase on `config` (its seed already chosen).
///
/// # Errors
/// [`DemoError::Phase`] naming the phase that failed.
pub fn run_phases(config: &CellConfig) -> Result<DemoOutput, DemoError> {
    run_phases_recorded(config, None)
}

/// [`run_phases`], recording the controllers into `record`.
///
/// # Errors
/// As [`run_phases`].
pub fn run_phases_recorded(
    config: &CellConfig,
    record: Option<crate::replay::DemoRecord>,
) -> Result<DemoOutput, DemoError> {
    let mut out = DemoOutput {
        record,
        metrics: Metrics {
            cell: config.name().to_owned(),
            seed: config.seed(),
            phases: Vec::new(),
            simulated_s: BTreeMap::new(),
            telecollaboration: None,
            teleautonomy: None,
        },
        sections: Vec::new(),
        summary: Vec::new(),
        simulated_seconds: 0.0,
        timing: Vec::new(),
    };
    for (name, phase) in PHASES {
        let started = Instant::now();
        let before = out.simulated_seconds;
        phase(config, &mut out).map_err(|source| DemoError::Phase {
            phase: name,
            source,
        })?;
        let simulated = out.simulated_seconds - before;
        out.metrics.phases.push(name);
        out.metrics.simulated_s.insert(name, simulated);
        out.timing.push(PhaseTiming::new(*name, simulated, started));
    }
    Ok(out)
}

/// What [`run`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoOutcome {
    /// `DIR/metrics.json`.
    pub metrics_path: PathBuf,
    /// `DIR/report.md`.
    pub report_path: PathBuf,
    /// `DIR/timing.json`.
    pub timing_path: PathBuf,
    /// The figures written beside the report.
    pub figure_paths: Vec<PathBuf>,
    /// One line per phase, then one per timed phase and run.
    pub summary: Vec<String>,
    /// Simulated time, s (every phase's cell).
    pub simulated_seconds: f64,
    /// What `--record` wrote.
    pub recording: Option<(PathBuf, hotcell_runtime::replay::TapeSummary)>,
}

fn write(path: &Path, text: &str) -> Result<(), DemoError> {
    std::fs::write(path, text).map_err(|source| DemoError::Io {
        path: path.to_owned(),
        source,
    })
}

/// `hotcell demo`: loads the config, runs [`PHASES`], writes
/// `metrics.json`, `report.md` and the figures into `options.out`.
///
/// # Errors
/// [`DemoError`]: a bad config, a failed phase, an unwritable directory.
pub fn run(options: &DemoOptions) -> Result<DemoOutcome, DemoError> {
    let started = Instant::now();
    let mut config = config::load(&options.config)?;
    if let Some(seed) = options.seed {
        config.cell.get_mut().seed = seed;
    }
    let record = crate::replay::DemoRecord::start(options.record.as_deref(), &options.config)
        .map_err(DemoError::Record)?;
    let mut out = run_phases_recorded(&config, record)?;
    let recording = match (&out.record, &options.record) {
        (Some(r), Some(p)) => {
            let s = r.tape.finish().map_err(|e| DemoError::Record(e.into()))?;
            Some((p.clone(), s))
        }
        _ => None,
    };
    std::fs::create_dir_all(&options.out).map_err(|source| DemoError::Io {
        path: options.out.clone(),
        source,
    })?;
    let metrics_path = options.out.join("metrics.json");
    let mut json = serde_json::to_string_pretty(&out.metrics)?;
    json.push('\n');
    write(&metrics_path, &json)?;
    let timing = Timing {
        cell: out.metrics.cell.clone(),
        seed: out.metrics.seed,
        phases: out.timing.clone(),
        total: PhaseTiming::new("demo", out.simulated_seconds, started),
    };
    let timing_path = options.out.join("timing.json");
    let mut json = serde_json::to_string_pretty(&timing)?;
    json.push('\n');
    write(&timing_path, &json)?;
    out.summary.extend(
        timing
            .phases
            .iter()
            .chain([&timing.total])
            .map(|t| format!("timing: {}", t.line())),
    );
    let mut md = format!(
        "# hotcell demo: {}\n\nSeed {}; config `{}`; phases: {}. Figures are SVG files beside \
         this report; the numbers are in `metrics.json`.\n\n",
        out.metrics.cell,
        out.metrics.seed,
        options.config.display(),
        out.metrics.phases.join(", ")
    );
    let mut figure_paths = Vec::new();
    for s in &out.sections {
        md.push_str(&s.markdown);
        md.push('\n');
        for (name, svg) in &s.figures {
            let p = options.out.join(name);
            write(&p, svg)?;
            figure_paths.push(p);
        }
    }
    let report_path = options.out.join("report.md");
    write(&report_path, &md)?;
    Ok(DemoOutcome {
        metrics_path,
        report_path,
        timing_path,
        figure_paths,
        summary: out.summary,
        simulated_seconds: out.simulated_seconds,
        recording,
    })
}

// ---------------------------------------------------------------------------
// The telecollaboration phase.
// ---------------------------------------------------------------------------

/// The pipe and the arm the approach is planned for.
const PIPE: &str = "pipe";
const ARM: &str = "arm";
/// Where the teleoperated saw's approach ends: this angle from the top of
/// the pipe towards the arm (the teleautonomous cut's start), rad.
const ARM_ANGLE_FROM_TOP: f64 = 0.8;

fn telecollaboration(config: &CellConfig, out: &mut DemoOutput) -> Result<(), TelecollabError> {
    let sphere_params = SphereParams::default();
    let mut rig = CobotRig::new(config)?;
    let run = "telecollaboration.sphere";
    crate::replay::record_rig(out.record.as_ref(), &mut rig, run, config)?;
    let sphere = sphere_exploration(&mut rig, &sphere_params)?;
    out.simulated_seconds += rig.now();
    let sizes = ApproachSizes::default();
    let params = ApproachParams::default();
    let mut rig = CobotRig::new(config)?;
    let spec = approach_from_pipe(&rig, PIPE, ARM, &sizes)?;
    let run = "telecollaboration.approach-guided";
    crate::replay::record_rig(out.record.as_ref(), &mut rig, run, config)?;
    let guided = approach(&mut rig, &spec, &params, true)?;
    out.simulated_seconds += rig.now();
    let mut rig = CobotRig::new(config)?;
    let run = "telecollaboration.approach-free";
    crate::replay::record_rig(out.record.as_ref(), &mut rig, run, config)?;
    let free = approach(&mut rig, &spec, &params, false)?;
    out.simulated_seconds += rig.now();
    let mut trig = TeleopRig::new(config, ARM)?;
    let arm_spec = arm_approach_from_pipe(&mut trig, PIPE, &sizes, ARM_ANGLE_FROM_TOP)?;
    let run = "telecollaboration.arm-teleop-guided";
    crate::replay::record_teleop_rig(out.record.as_ref(), &mut trig, run, config)?;
    let arm_guided = arm_teleop_approach(&mut trig, &arm_spec, &params, true)?;
    out.simulated_seconds += trig.cobot().now();
    let mut trig = TeleopRig::new(config, ARM)?;
    let run = "telecollaboration.arm-teleop-free";
    crate::replay::record_teleop_rig(out.record.as_ref(), &mut trig, run, config)?;
    let arm_free = arm_teleop_approach(&mut trig, &arm_spec, &params, false)?;
    out.simulated_seconds += trig.cobot().now();
    let afx = &arm_spec.arm_fixture;
    let arm_teleop = ArmTeleopMetrics {
        length_mm: afx.tunnel.axis().norm() * 1e3,
        eps_f_mm: afx.tunnel.eps_f * 1e3,
        alpha_deg: afx.cone.alpha.to_degrees(),
        k_v: arm_spec.map.k_v(),
        k_omega: arm_spec.map.k_omega(),
        guided: ArmTeleopFigures::from(&arm_guided),
        free_mode: ArmTeleopFigures::from(&arm_free),
    };
    let s = &sphere.stats;
    let m = TelecollabMetrics {
        sphere_tangential_force_mean_n: s.tangential_force_mean,
        sphere_mass_force_n: s.split_mass,
        sphere_damping_force_n: s.split_damping,
        sphere_rest_force_n: s.split_rest,
        sphere_normal_force_mean_n: s.normal_force_mean,
        sphere_normal_dev_max_um: s.normal_deviation_max * 1e6,
        sphere_normal_dev_rms_um: s.normal_deviation_rms * 1e6,
        sphere_mean_speed_mm_s: s.mean_speed * 1e3,
        admittance_mass_kg: s.mass,
        admittance_damping_n_s_per_m: s.damping,
        approach_source: format!(
            "ground truth: scene cylinder `{PIPE}` and the tool pose of arm `{ARM}` (to be \
             replaced by perception's pipe model)"
        ),
        approach_length_mm: sizes.length * 1e3,
        approach_eps_f_mm: sizes.eps_f * 1e3,
        approach_alpha_deg: sizes.alpha.to_degrees(),
        approach_rotation_deg: spec
            .fixture
            .cone
            .q_s
            .angle_to(&spec.fixture.cone.q_f)
            .to_degrees(),
        approach_k_v: spec.k_v,
        approach_k_omega: spec.k_omega,
        guided: ApproachMetrics::from(&guided),
        free_mode: ApproachMetrics::from(&free),
        arm_teleop,
        max_wheel_lateral_force_ratio: [
            &sphere.slip,
            &guided.slip,
            &free.slip,
            &arm_guided.slip,
            &arm_free.slip,
        ]
        .iter()
        .map(|t| t.max_commanded_ratio())
        .fold(0.0, f64::max),
    };
    out.summary.push(format!(
        "telecollaboration slip: commanded wheel lateral force at most {:.4} of the limit",
        m.max_wheel_lateral_force_ratio
    ));
    out.summary.push(format!(
        "telecollaboration: sphere (Fig. 12) mean tangential force {:.3} N (mass {:.3} N, \
         damping {:.3} N, rest {:.3} N), normal deviation max {:.2} µm; approach guided: final \
         {:.3} mm / {:.2}°, {} violations; free mode: final {:.3} mm / {:.2}°, {} violations",
        m.sphere_tangential_force_mean_n,
        m.sphere_mass_force_n,
        m.sphere_damping_force_n,
        m.sphere_rest_force_n,
        m.sphere_normal_dev_max_um,
        m.guided.approach_final_pos_err_mm,
        m.guided.approach_final_ang_err_deg,
        m.guided.fixture_violations,
        m.free_mode.approach_final_pos_err_mm,
        m.free_mode.approach_final_ang_err_deg,
        m.free_mode.fixture_violations,
    ));
    out.summary.push(format!(
        "  guided deepest {:.1} µm through the tunnel, {:.3}° over α; free {:.1} µm, {:.3}°",
        guided.max_penetration * 1e6,
        guided.max_cone_excess.to_degrees(),
        free.max_penetration * 1e6,
        free.max_cone_excess.to_degrees()
    ));
    let at = &m.arm_teleop;
    let arm_line = format!(
        "arm teleoperation through the hand controller (k_v {:.2}, k_Ω {:.2}; saw tunnel {:.0} \
         mm, ε_f {:.2} mm, α {:.1}°): guided saw final {:.2} mm / {:.2}°, {} violations, felt \
         {:.3} N against the wall, tracking ≤ {:.2} mm; free mode: final {:.2} mm / {:.2}°, {} \
         violations",
        at.k_v,
        at.k_omega,
        at.length_mm,
        at.eps_f_mm,
        at.alpha_deg,
        at.guided.final_pos_err_mm,
        at.guided.final_ang_err_deg,
        at.guided.fixture_violations,
        at.guided.felt_normal_force_mean_n,
        at.guided.tracking_err_max_mm,
        at.free_mode.final_pos_err_mm,
        at.free_mode.final_ang_err_deg,
        at.free_mode.fixture_violations,
    );
    out.summary.push(format!("  {arm_line}"));
    out.sections.push(Section {
        markdown: format!(
            "{}\n\n### Teleoperation of the saw\n\nThe same operator on the hand controller \
             drives the simulated arm (resolved rate, the cobot's twist scaled and rotated into \
             the arm's base frame); the saw's tunnel and cones are built in the arm's space, \
             from the saw's start to the cut station {:.2} rad from the top of the pipe towards \
             the arm, and mapped onto the hand controller. Measured on the simulated arm: \
             {arm_line}.\n",
            telecollab_markdown(&m, &sphere_params, &params),
            ARM_ANGLE_FROM_TOP
        ),
        figures: vec![
            ("sphere_force.svg".to_owned(), force_svg(&sphere)),
            (
                "approach.svg".to_owned(),
                approach_svg(&spec, &guided, &free),
            ),
        ],
    });
    out.metrics.telecollaboration = Some(m);
    Ok(())
}

// ---------------------------------------------------------------------------
// The teleautonomy phase.
// ---------------------------------------------------------------------------

fn teleautonomy(config: &CellConfig, out: &mut DemoOutput) -> Result<(), TelecollabError> {
    use crate::teleauto::{CutFaults, CutParams, Driver, PerceivedPipe, run_cut};
    let rec = |run: &str| out.record.as_ref().map(|r| r.cut(run));
    let params = CutParams {
        record: rec("teleautonomy.manual"),
        ..CutParams::default()
    };
    // The pipe's pose unknown to the controller until perceived: measured
    // by structured light on each run's cell (the figures are against the
    // true path, so perception's error shows as offset).
    let source = PerceivedPipe {
        config: config.clone(),
        sensor: None,
    };
    let started = Instant::now();
    let manual = run_cut(config, Driver::Manual, &params, &source)?;
    out.timing.push(PhaseTiming::new(
        "teleautonomy.manual",
        manual.simulated_seconds,
        started,
    ));
    let auto_params = CutParams {
        record: rec("teleautonomy.auto"),
        ..params.clone()
    };
    let started = Instant::now();
    let auto = run_cut(config, Driver::Teleautonomy, &auto_params, &source)?;
    out.timing.push(PhaseTiming::new(
        "teleautonomy.teleautonomy",
        auto.simulated_seconds,
        started,
    ));
    let faulty_params = CutParams {
        faults: CutFaults {
            jam_at: Some(0.4),
            jam_duration: 0.3,
            dropout_at: Some(0.7),
            dropout_duration: 0.5,
        },
        record: rec("teleautonomy.faults"),
        ..params.clone()
    };
    let started = Instant::now();
    let faulty = run_cut(config, Driver::Teleautonomy, &faulty_params, &source)?;
    out.timing.push(PhaseTiming::new(
        "teleautonomy.teleautonomy_faults",
        faulty.simulated_seconds,
        started,
    ));
    out.simulated_seconds +=
        manual.simulated_seconds + auto.simulated_seconds + faulty.simulated_seconds;
    let m = TeleautoMetrics {
        pipe_source: format!(
            "perceived: the structured-light measurement of `hotcell measure` on the cut's cell, \
             cylinder fit to model by the perceptual agent (hotcell::teleauto::PerceivedPipe); \
             path figures against the true `{PIPE}`"
        ),
        manual: manual.metrics,
        teleautonomy: auto.metrics,
        teleautonomy_faults: faulty.metrics,
    };
    let (a, b) = (&m.manual, &m.teleautonomy);
    out.summary.push(format!(
        "teleautonomy: cut path RMS {:.3} mm (manual {:.3} mm), max {:.3} mm (manual {:.3} mm), \
         orientation {:.3}° (manual {:.3}°), {:.2} s (manual {:.2} s, ratio {:.2}); with a jam and \
         a dropout: {} jam(s), {} recovery(ies), held {:.2} s, completed {}",
        b.path_rms_mm,
        a.path_rms_mm,
        b.path_max_mm,
        a.path_max_mm,
        b.orientation_err_deg,
        a.orientation_err_deg,
        b.duration_s,
        a.duration_s,
        b.duration_s / a.duration_s,
        m.teleautonomy_faults.jams,
        m.teleautonomy_faults.recoveries,
        m.teleautonomy_faults.dropout_hold_s,
        m.teleautonomy_faults.completed,
    ));
    let row = |name: &str, c: &crate::teleauto::CutMetrics| {
        format!(
            "| {name} | {:.3} | {:.3} | {:.3} / {:.3} | {:.3} | {:.2} | {} | {} | {} |\n",
            c.path_rms_mm,
            c.path_max_mm,
            c.orientation_err_deg,
            c.orientation_max_deg,
            c.depth_err_mm,
            c.duration_s,
            c.jams,
            c.recoveries,
            c.completed
        )
    };
    let mut md = String::new();
    let _ = write!(
        md,
        "## Teleautonomy\n\n### Circumferential cut of the pipe (the paper's §III.C, Fig. 8)\n\n\
         The saw cuts {:.0} mm deep along {:.0}° of the pipe's circumference, starting {:.0}° from \
         the top towards the arm. Pipe model: {}. Manual: the simulated operator steers the \
         master device through the teleoperation schema (looking at the tool with {:.1} mm noise, \
         {:.0} ms delay, at {:.0} mm/s; the simulator adds tremor and bias). Teleautonomy: \
         move_to_goal then apply_tool (move_forward at {:.0} mm/s, stay_on_path, align_tool, \
         tool_offset), the operator hands off.\n\n\
         | run | path RMS, mm | path max, mm | orientation RMS / max, deg | depth RMS, mm | time, s | \
         jams | recoveries | completed |\n|---|---|---|---|---|---|---|---|---|\n{}{}{}\n\
         The faults run: the arm's mechanism sticks for {:.1} s at 40 % of the cut (the drives latch \
         a following error; escape, then the cut resumes) and the wrist sensor returns NaN for {:.1} s \
         at 70 % (the arm is held still {:.2} s; the tool moved {:.3} mm while held).\n\n\
         ![cut paths](teleauto_paths.svg)\n\n\
         ### Behaviour activation and D&D state timelines\n\n\
         For each run: which motor schemas contributed to the command tick by tick, the D&D \
         state (move_to_goal and apply_tool coloured by stage) and when the arm was held \
         (paused, sensor dropout, recovering the drives after a jam).\n\n\
         ![teleautonomy timeline](teleauto_timeline.svg)\n\n\
         With the jam and the dropout injected: escape after the jam, the drives recovered, the \
         cut resumed; held still during the dropout.\n\n\
         ![teleautonomy with faults timeline](teleauto_faults_timeline.svg)\n\n\
         Manual teleoperation: the teleoperation schema alone, no state machine.\n\n\
         ![manual timeline](manual_timeline.svg)\n\n",
        params.depth * 1e3,
        params.sweep.to_degrees(),
        params.start_angle.to_degrees(),
        m.pipe_source,
        params.vision_noise * 1e3,
        params.reaction_delay * 1e3,
        params.manual_speed * 1e3,
        params.cut_speed * 1e3,
        row("manual teleoperation", &m.manual),
        row("teleautonomy", &m.teleautonomy),
        row("teleautonomy, jam + dropout", &m.teleautonomy_faults),
        faulty_params.faults.jam_duration,
        faulty_params.faults.dropout_duration,
        m.teleautonomy_faults.dropout_hold_s,
        m.teleautonomy_faults.dropout_motion_mm,
    );
    out.sections.push(Section {
        markdown: md,
        figures: vec![
            ("teleauto_paths.svg".to_owned(), cut_svg(&manual, &auto)),
            (
                "teleauto_timeline.svg".to_owned(),
                timeline_svg("Teleautonomy: the circumferential cut", &auto.samples),
            ),
            (
                "teleauto_faults_timeline.svg".to_owned(),
                timeline_svg(
                    "Teleautonomy with a jam and a sensor dropout injected",
                    &faulty.samples,
                ),
            ),
            (
                "manual_timeline.svg".to_owned(),
                timeline_svg(
                    "Manual teleoperation: the circumferential cut",
                    &manual.samples,
                ),
            ),
        ],
    });
    out.metrics.teleautonomy = Some(m);
    Ok(())
}

/// The paper's Fig. 8: the two tool paths against the ideal arc in the
/// cut plane, and their radial deviation (mm) against the cut's progress.
fn cut_svg(manual: &CutRun, auto: &CutRun) -> String {
    let ideal = &auto.ideal;
    let c = *ideal.centre();
    let e1 = ideal.radial(0.0);
    let e2 = ideal.tangent(0.0);
    let plane = |p: &nalgebra::Vector3<f64>| {
        let d = p - c;
        (d.dot(&e2) * 1e3, d.dot(&e1) * 1e3)
    };
    let r = ideal.radius() * 1e3;
    let mut svg = svg_open(1000, 420);
    let p = Panel {
        x0: 70.0,
        y0: 40.0,
        w: 340.0,
        h: 320.0,
        xr: (-0.2 * r, 1.15 * r),
        yr: (-0.2 * r, 1.15 * r),
    };
    p.frame(
        &mut svg,
        "Tool paths in the cut plane",
        "along the start tangent, mm",
        "along the start radial, mm",
        4,
    );
    let n = 90;
    p.polyline(
        &mut svg,
        (0..=n).map(|k| plane(&ideal.point(ideal.length() * f64::from(k) / f64::from(n)))),
        "stroke=\"#888\" stroke-width=\"4\"",
    );
    let total = ideal.length() / ideal.radius();
    let dev = Panel {
        x0: 520.0,
        y0: 40.0,
        w: 440.0,
        h: 320.0,
        xr: (0.0, total.to_degrees()),
        yr: (-6.0, 6.0),
    };
    dev.frame(
        &mut svg,
        "Radial deviation from the ideal path",
        "progress, deg",
        "mm",
        4,
    );
    for (run, color) in [(manual, "#c0392b"), (auto, "#1f5fbf")] {
        let cut = run.samples.iter().filter(|s| s.counted).step_by(10);
        p.polyline(
            &mut svg,
            cut.clone()
                .map(|s| plane(&s.world_from_tool.translation.vector)),
            &format!("stroke=\"{color}\" stroke-width=\"1.2\""),
        );
        dev.polyline(
            &mut svg,
            cut.map(|s| {
                (
                    s.progress.to_degrees(),
                    (s.depth_error.clamp(-0.006, 0.006)) * 1e3,
                )
            }),
            &format!("stroke=\"{color}\" stroke-width=\"1.2\""),
        );
    }
    legend(
        &mut svg,
        80.0,
        395.0,
        &[
            ("#888", "ideal circumferential path"),
            ("#c0392b", "manual teleoperation"),
            ("#1f5fbf", "teleautonomy"),
        ],
    );
    svg.push_str("</svg>\n");
    svg
}

/// The motor schemas in [`crate::teleauto::CutSample::active`]'s bit
/// order: lane id (the schema's name) and colour.
const SCHEMA_LANES: [(&str, &str); 6] = [
    ("teleoperation", "#7f4fbf"),
    ("move_forward", "#1f5fbf"),
    ("stay_on_path", "#2a9d3a"),
    ("align_tool", "#d0742a"),
    ("tool_offset", "#0f8f8f"),
    ("escape", "#c0392b"),
];

/// The D&D state's lane (`state:…` id and label), its stage's name and
/// colour.
const fn state_lane(state: State) -> (&'static str, &'static str, &'static str, &'static str) {
    match state {
        State::Manual => ("state:manual", "manual", "manual", "#888888"),
        State::Inspection => ("state:inspection", "inspection", "inspection", "#6a5acd"),
        State::MoveToGoal(stage) => {
            let (what, color) = match stage {
                MoveStage::GrossMoveForward => ("gross_move_forward", "#9ecae1"),
                MoveStage::MidRangeTracking => ("mid_range_tracking", "#4292c6"),
                MoveStage::CloseRangeDocking => ("close_range_docking", "#08519c"),
            };
            ("state:move_to_goal", "move_to_goal", what, color)
        }
        State::ApplyTool(stage) => {
            let (what, color) = match stage {
                ToolStage::Plunge => ("plunge", "#a1d99b"),
                ToolStage::Cut => ("cut", "#41ab5d"),
                ToolStage::Retract => ("retract", "#006d2c"),
            };
            ("state:apply_tool", "apply_tool", what, color)
        }
        State::Escape => ("state:escape", "escape", "escape", "#c0392b"),
        State::Done => ("state:done", "done", "done", "#444444"),
        State::Aborted => ("state:aborted", "aborted", "aborted", "#000000"),
    }
}

/// The hold lanes: id, label, which hold, colour.
const HOLD_LANES: [(&str, &str, Hold, &str); 3] = [
    ("hold:paused", "held: paused", Hold::Paused, "#e6a800"),
    ("hold:dropout", "held: dropout", Hold::Dropout, "#d62728"),
    (
        "hold:recovering",
        "held: recovering",
        Hold::Recovering,
        "#8c564b",
    ),
];

/// Run-length spans of `key` over `samples` (`None`: off), each sample
/// lasting until the next one, the last one control period; neighbours
/// with the same `(what, colour)` merge.
fn spans_of(
    samples: &[CutSample],
    key: impl Fn(&CutSample) -> Option<(&'static str, &'static str)>,
) -> Vec<Span> {
    let dt = crate::teleauto::DT.as_secs_f64();
    let mut out: Vec<Span> = Vec::new();
    for (k, s) in samples.iter().enumerate() {
        let t1 = samples.get(k + 1).map_or(s.t + dt, |n| n.t);
        let Some((what, color)) = key(s) else {
            continue;
        };
        match out.last_mut() {
            Some(last) if last.what == what && last.color == color && last.t1 == s.t => {
                last.t1 = t1;
            }
            _ => out.push(Span {
                t0: s.t,
                t1,
                color,
                what,
            }),
        }
    }
    out
}

/// The lanes of a cut's timeline: one per motor schema (when it
/// contributed), one per D&D state (coloured by stage; `manual` only when
/// the run was manual), one per reason the arm was held.
fn cut_lanes(samples: &[CutSample]) -> (Vec<Lane>, Vec<Lane>) {
    let schemas = SCHEMA_LANES
        .iter()
        .enumerate()
        .map(|(bit, &(id, color))| Lane {
            id,
            label: id,
            spans: spans_of(samples, |s| {
                (s.active & (1 << bit) != 0).then_some((id, color))
            }),
        })
        .collect();
    let mut states: Vec<Lane> = [
        State::Manual,
        State::Inspection,
        State::MoveToGoal(MoveStage::GrossMoveForward),
        State::ApplyTool(ToolStage::Plunge),
        State::Escape,
        State::Done,
        State::Aborted,
    ]
    .into_iter()
    .map(|st| {
        let (id, label, _, _) = state_lane(st);
        Lane {
            id,
            label,
            spans: spans_of(samples, |s| {
                let (lane, _, what, color) = state_lane(s.state);
                (lane == id).then_some((what, color))
            }),
        }
    })
    .filter(|l| l.id != "state:manual" || !l.spans.is_empty())
    .collect();
    states.extend(HOLD_LANES.iter().map(|&(id, label, hold, color)| Lane {
        id,
        label,
        spans: spans_of(samples, |s| (s.hold == hold).then_some((label, color))),
    }));
    (schemas, states)
}

/// The behaviour activation timeline (which motor schemas contributed,
/// tick by tick) and the state timeline (the D&D state with its stages,
/// and when the arm was held) of one cut, against time.
fn timeline_svg(title: &str, samples: &[CutSample]) -> String {
    const LANE: f64 = 20.0;
    let (schemas, states) = cut_lanes(samples);
    let dt = crate::teleauto::DT.as_secs_f64();
    let t0 = samples.first().map_or(0.0, |s| s.t).min(0.0);
    let t1 = samples.last().map_or(1.0, |s| s.t + dt).max(t0 + dt);
    let top = Panel {
        x0: 150.0,
        y0: 50.0,
        w: 800.0,
        h: LANE * schemas.len() as f64,
        xr: (t0, t1),
        yr: (0.0, schemas.len() as f64),
    };
    let bottom = Panel {
        y0: top.y0 + top.h + 70.0,
        h: LANE * states.len() as f64,
        yr: (0.0, states.len() as f64),
        ..top
    };
    let legend_y = bottom.y0 + bottom.h + 50.0;
    let mut svg = svg_open(1000, (legend_y + 50.0).ceil() as u32);
    let _ = writeln!(
        svg,
        "<text x=\"500\" y=\"18\" font-size=\"14\" text-anchor=\"middle\">{title}</text>"
    );
    top.outline(
        &mut svg,
        "Behaviour activation: the motor schemas contributing to the command",
        "time, s",
        "",
    );
    top.time_ticks(&mut svg);
    top.lanes(&mut svg, &schemas);
    bottom.outline(
        &mut svg,
        "D&amp;D state (by stage) and holds",
        "time, s",
        "",
    );
    bottom.time_ticks(&mut svg);
    bottom.lanes(&mut svg, &states);
    let stages = [
        State::MoveToGoal(MoveStage::GrossMoveForward),
        State::MoveToGoal(MoveStage::MidRangeTracking),
        State::MoveToGoal(MoveStage::CloseRangeDocking),
        State::ApplyTool(ToolStage::Plunge),
        State::ApplyTool(ToolStage::Cut),
        State::ApplyTool(ToolStage::Retract),
    ]
    .map(|st| {
        let (_, _, what, color) = state_lane(st);
        (color, what)
    });
    legend(&mut svg, 160.0, legend_y, &stages[..3]);
    legend(&mut svg, 420.0, legend_y, &stages[3..]);
    svg.push_str("</svg>\n");
    svg
}

fn opt_time(t: Option<f64>) -> String {
    t.map_or_else(|| "never".to_owned(), |t| format!("{t:.3} s"))
}

fn telecollab_markdown(
    m: &TelecollabMetrics,
    sphere: &SphereParams,
    params: &ApproachParams,
) -> String {
    let mut s = String::new();
    let share = |x: f64| 100.0 * x / m.sphere_tangential_force_mean_n;
    let _ = write!(
        s,
        "## Telecollaboration\n\n### Sphere exploration (the paper's Fig. 12)\n\n\
         Rotation locked, translation on a {:.0} cm-diameter sphere; the simulated operator's \
         hand (a spring, with tremor and bias) follows a target swinging ±{:.2} rad across the \
         top at {:.2} rad/s, the swing's plane precessing at {:.2} rad/s, for {:.0} s. \
         Admittance: M = {} kg, B = {} N·s/m.\n\n\
         | figure | value |\n|---|---|\n\
         | mean tangential force | {:.3} N (the paper: ≈ 0.5 N, about half of it mass and damping) |\n\
         | of which simulated mass `M·a` | {:.3} N ({:.0} %) |\n\
         | of which simulated damping `B·v` | {:.3} N ({:.0} %) |\n\
         | rest (deadband, tremor not followed) | {:.3} N ({:.0} %) |\n\
         | mean normal force (held by the wheels) | {:.3} N |\n\
         | normal deviation max / RMS | {:.2} µm / {:.2} µm (device resolution 25 µm) |\n\
         | mean speed | {:.1} mm/s |\n\n\
         The split is additive: each part's mean component along the operator's tangential \
         force.\n\n![force trace](sphere_force.svg)\n\n",
        2.0 * sphere.radius * 100.0,
        sphere.swing,
        sphere.swing_rate,
        sphere.precession,
        sphere.seconds,
        m.admittance_mass_kg,
        m.admittance_damping_n_s_per_m,
        m.sphere_tangential_force_mean_n,
        m.sphere_mass_force_n,
        share(m.sphere_mass_force_n),
        m.sphere_damping_force_n,
        share(m.sphere_damping_force_n),
        m.sphere_rest_force_n,
        share(m.sphere_rest_force_n),
        m.sphere_normal_force_mean_n,
        m.sphere_normal_dev_max_um,
        m.sphere_normal_dev_rms_um,
        m.sphere_mean_speed_mm_s,
    );
    let row = |name: &str, a: &ApproachMetrics| {
        format!(
            "| {name} | {:.3} mm | {:.2}° | {} | {:.1} mm | {} ({} tunnel, {} cone) |\n",
            a.approach_final_pos_err_mm,
            a.approach_final_ang_err_deg,
            opt_time(a.approach_time_s),
            a.approach_path_length_mm,
            a.fixture_violations,
            a.tunnel_violations,
            a.cone_violations
        )
    };
    let _ = write!(
        s,
        "### Approach to the pipe along the virtual tunnel and cone (rotation free)\n\n\
         Tunnel and cone from {}. In the hand controller: a {:.0} mm tunnel, ε {:.0} → {:.0} mm, \
         cones of α = {:.1}° on the saw's approach axis and on its axle, {:.1}° of rotation from \
         start to goal; the saw moves k_v = {:.2} times the handle's translation and turns \
         k_Ω = {:.2} times its rotation. The operator pushes {:.1} N towards the goal, turns with {:.2} N·m towards \
         its orientation and pushes {:.1} N sideways, with the simulator's tremor and bias, for \
         {:.0} s.\n\n\
         | run | final position error | final angle error | within ε_f and α after | path | \
         ticks outside tunnel/cone |\n|---|---|---|---|---|---|\n{}{}\n\
         ![tunnel, cone and paths](approach.svg)\n",
        m.approach_source,
        m.approach_length_mm,
        ApproachSizes::default().eps_s * 1e3,
        m.approach_eps_f_mm,
        m.approach_alpha_deg,
        m.approach_rotation_deg,
        m.approach_k_v,
        m.approach_k_omega,
        params.push,
        params.turn,
        params.lateral,
        params.seconds,
        row("guided (tunnel + cone)", &m.guided),
        row("free mode", &m.free_mode),
    );
    s
}

// ---------------------------------------------------------------------------
// SVG figures (hand-written: polylines in a box).
// ---------------------------------------------------------------------------

/// A plot panel: data ranges mapped to a pixel box.
struct Panel {
    x0: f64,
    y0: f64,
    w: f64,
    h: f64,
    xr: (f64, f64),
    yr: (f64, f64),
}

impl Panel {
    fn px(&self, x: f64, y: f64) -> (f64, f64) {
        let sx = (x - self.xr.0) / (self.xr.1 - self.xr.0);
        let sy = (y - self.yr.0) / (self.yr.1 - self.yr.0);
        (self.x0 + sx * self.w, self.y0 + self.h - sy * self.h)
    }

    fn polyline(&self, svg: &mut String, pts: impl Iterator<Item = (f64, f64)>, style: &str) {
        let mut d = String::new();
        for (x, y) in pts {
            let (u, v) = self.px(x, y);
            let _ = write!(d, "{u:.1},{v:.1} ");
        }
        let _ = writeln!(
            svg,
            "<polyline fill=\"none\" {style} points=\"{}\"/>",
            d.trim_end()
        );
    }

    fn frame(&self, svg: &mut String, title: &str, xlabel: &str, ylabel: &str, ticks: usize) {
        self.outline(svg, title, xlabel, ylabel);
        self.ticks(svg, ticks);
    }

    /// The box, the title above it and the axis labels.
    fn outline(&self, svg: &mut String, title: &str, xlabel: &str, ylabel: &str) {
        let _ = writeln!(
            svg,
            "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"none\" \
             stroke=\"#444\"/>",
            self.x0, self.y0, self.w, self.h
        );
        let _ = writeln!(
            svg,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"13\" text-anchor=\"middle\">{title}</text>",
            self.x0 + self.w / 2.0,
            self.y0 - 8.0
        );
        let _ = writeln!(
            svg,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" text-anchor=\"middle\">{xlabel}</text>",
            self.x0 + self.w / 2.0,
            self.y0 + self.h + 30.0
        );
        if !ylabel.is_empty() {
            let _ = writeln!(
                svg,
                "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" text-anchor=\"middle\" \
                 transform=\"rotate(-90 {:.1} {:.1})\">{ylabel}</text>",
                self.x0 - 42.0,
                self.y0 + self.h / 2.0,
                self.x0 - 42.0,
                self.y0 + self.h / 2.0
            );
        }
    }

    /// `ticks + 1` labels along each axis.
    fn ticks(&self, svg: &mut String, ticks: usize) {
        for k in 0..=ticks {
            let f = k as f64 / ticks as f64;
            let x = self.xr.0 + f * (self.xr.1 - self.xr.0);
            let y = self.yr.0 + f * (self.yr.1 - self.yr.0);
            let (u, _) = self.px(x, self.yr.0);
            let (_, v) = self.px(self.xr.0, y);
            let _ = writeln!(
                svg,
                "<text x=\"{u:.1}\" y=\"{:.1}\" font-size=\"10\" \
                 text-anchor=\"middle\">{}</text>\n<text x=\"{:.1}\" y=\"{:.1}\" \
                 font-size=\"10\" text-anchor=\"end\">{}</text>",
                self.y0 + self.h + 14.0,
                tick_label(x),
                self.x0 - 4.0,
                v + 3.0,
                tick_label(y)
            );
        }
    }

    /// Labels along x at round steps (1, 2 or 5 × 10ⁿ, about eight of
    /// them) with faint grid lines: a time axis.
    fn time_ticks(&self, svg: &mut String) {
        let span = self.xr.1 - self.xr.0;
        if !(span.is_finite() && span > 0.0) {
            return;
        }
        let raw = span / 8.0;
        let mag = 10f64.powf(raw.log10().floor());
        let step = [1.0, 2.0, 5.0, 10.0]
            .into_iter()
            .map(|m| m * mag)
            .find(|s| *s >= raw)
            .unwrap_or(10.0 * mag);
        let mut k = (self.xr.0 / step).ceil();
        while k * step <= self.xr.1 + 1e-9 * span {
            let x = k * step;
            let (u, _) = self.px(x, self.yr.0);
            let _ = writeln!(
                svg,
                "<line x1=\"{u:.1}\" y1=\"{:.1}\" x2=\"{u:.1}\" y2=\"{:.1}\" stroke=\"#ddd\"/>\
                 <text x=\"{u:.1}\" y=\"{:.1}\" font-size=\"10\" text-anchor=\"middle\">{}</text>",
                self.y0,
                self.y0 + self.h,
                self.y0 + self.h + 14.0,
                tick_label(x)
            );
            k += 1.0;
        }
    }

    /// Timeline lanes, the first at the top, one unit of y each (the
    /// panel's `yr` is `(0, lanes.len())`): each lane a group
    /// `<g data-lane="ID">` with its label left of the box and one
    /// `<rect>` per span.
    fn lanes(&self, svg: &mut String, lanes: &[Lane]) {
        let n = lanes.len() as f64;
        for (k, lane) in lanes.iter().enumerate() {
            let top = n - k as f64 - 0.15;
            let bottom = n - k as f64 - 0.85;
            let (_, v0) = self.px(self.xr.0, top);
            let (_, v1) = self.px(self.xr.0, bottom);
            let _ = writeln!(
                svg,
                "<g data-lane=\"{}\"><text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\" \
                 text-anchor=\"end\">{}</text>",
                lane.id,
                self.x0 - 6.0,
                (v0 + v1) / 2.0 + 3.0,
                lane.label
            );
            for sp in &lane.spans {
                let (u0, _) = self.px(sp.t0, top);
                let (u1, _) = self.px(sp.t1, top);
                let _ = writeln!(
                    svg,
                    "<rect x=\"{u0:.1}\" y=\"{v0:.1}\" width=\"{:.1}\" height=\"{:.1}\" \
                     fill=\"{}\"><title>{} {:.3}–{:.3} s</title></rect>",
                    (u1 - u0).max(0.5),
                    v1 - v0,
                    sp.color,
                    sp.what,
                    sp.t0,
                    sp.t1
                );
            }
            svg.push_str("</g>\n");
        }
    }
}

/// One lane of a timeline.
struct Lane {
    /// The `data-lane` id.
    id: &'static str,
    /// The label left of the lane.
    label: &'static str,
    /// When it is on.
    spans: Vec<Span>,
}

/// An interval `[t0, t1)` of a lane, s.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Span {
    t0: f64,
    t1: f64,
    color: &'static str,
    what: &'static str,
}

fn tick_label(v: f64) -> String {
    if v.abs() >= 10.0 || v == v.round() {
        format!("{v:.0}")
    } else {
        format!("{v:.2}")
    }
}

fn legend(svg: &mut String, x: f64, y: f64, items: &[(&str, &str)]) {
    for (k, (color, label)) in items.iter().enumerate() {
        let yy = y + 14.0 * k as f64;
        let _ = writeln!(
            svg,
            "<line x1=\"{x:.1}\" y1=\"{yy:.1}\" x2=\"{:.1}\" y2=\"{yy:.1}\" stroke=\"{color}\" \
             stroke-width=\"2\"/><text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\">{label}</text>",
            x + 18.0,
            x + 22.0,
            yy + 3.0
        );
    }
}

fn svg_open(w: u32, h: u32) -> String {
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 \
         {w} {h}\" font-family=\"sans-serif\">\n<rect width=\"{w}\" height=\"{h}\" \
         fill=\"white\"/>\n"
    )
}

/// The Fig. 12 force trace: the operator's tangential force, `|M·a|` and
/// `|B·v|` along the tangent, 10 ms apart, and the mean.
fn force_svg(run: &SphereRun) -> String {
    let mut svg = svg_open(900, 360);
    let t_end = run.samples.last().map_or(1.0, |s| s.t).max(1e-3);
    let fmax = run
        .samples
        .iter()
        .map(|s| s.tangential_force)
        .fold(1.0, f64::max);
    let p = Panel {
        x0: 70.0,
        y0: 40.0,
        w: 800.0,
        h: 260.0,
        xr: (0.0, t_end),
        yr: (0.0, (fmax * 10.0).ceil() / 10.0),
    };
    p.frame(
        &mut svg,
        "Operator's tangential force during the sphere exploration (Fig. 12)",
        "time, s",
        "force, N",
        6,
    );
    let every = run.samples.iter().step_by(10);
    p.polyline(
        &mut svg,
        every.clone().map(|s| (s.t, s.tangential_force)),
        "stroke=\"#1f5fbf\" stroke-width=\"1\"",
    );
    p.polyline(
        &mut svg,
        every.clone().map(|s| (s.t, s.damping_force)),
        "stroke=\"#2a9d3a\" stroke-width=\"1\"",
    );
    p.polyline(
        &mut svg,
        every.map(|s| (s.t, s.mass_force)),
        "stroke=\"#d0742a\" stroke-width=\"1\"",
    );
    let mean = run.stats.tangential_force_mean;
    p.polyline(
        &mut svg,
        [(0.0, mean), (t_end, mean)].into_iter(),
        "stroke=\"#000\" stroke-dasharray=\"6 4\"",
    );
    let mean_label = format!("mean {mean:.2} N");
    legend(
        &mut svg,
        700.0,
        52.0,
        &[
            ("#1f5fbf", "|f| tangential"),
            ("#2a9d3a", "|B·v| damping"),
            ("#d0742a", "|M·a| mass"),
            ("#000", mean_label.as_str()),
        ],
    );
    svg.push_str("</svg>\n");
    svg
}

/// The tunnel's outline, the paths and the cone deviation, in the
/// tunnel's frame (axis, lateral, normal): top and side projections and
/// the tool axis's angle from the cone axis against progress.
fn approach_svg(spec: &ApproachSpec, guided: &ApproachRun, free: &ApproachRun) -> String {
    let tunnel = &spec.fixture.tunnel;
    let cone = &spec.fixture.cone;
    let len = tunnel.axis().norm();
    let ea = tunnel.axis() / len;
    let seed = if ea.z.abs() < 0.9 {
        nalgebra::Vector3::z()
    } else {
        nalgebra::Vector3::x()
    };
    let e1 = ea.cross(&seed).normalize();
    let e2 = ea.cross(&e1);
    let to_frame = |p: &nalgebra::Point3<f64>| {
        let d = p - tunnel.p_s;
        (d.dot(&ea) * 1e3, d.dot(&e1) * 1e3, d.dot(&e2) * 1e3)
    };
    let lmm = len * 1e3;
    let rmax = tunnel.eps_s.max(tunnel.eps_f) * 1e3;
    let mut all = guided.samples.iter().chain(free.samples.iter());
    let wmax = all
        .by_ref()
        .map(|s| {
            let (_, a, b) = to_frame(&s.point);
            a.abs().max(b.abs())
        })
        .fold(rmax, f64::max)
        * 1.1;
    let mut svg = svg_open(1200, 380);
    let outline = |svg: &mut String, p: &Panel| {
        let n = 60;
        let r = |k: usize| {
            let t = k as f64 / n as f64;
            (t * lmm, tunnel.radius(t) * 1e3)
        };
        p.polyline(svg, (0..=n).map(r), "stroke=\"#888\" stroke-width=\"1.5\"");
        p.polyline(
            svg,
            (0..=n).map(|k| {
                let (x, y) = r(k);
                (x, -y)
            }),
            "stroke=\"#888\" stroke-width=\"1.5\"",
        );
        p.polyline(
            svg,
            [(0.0, 0.0), (lmm, 0.0)].into_iter(),
            "stroke=\"#bbb\" stroke-dasharray=\"4 3\"",
        );
    };
    let xr = (-0.1 * lmm, 1.15 * lmm);
    for (k, (title, ylabel, pick)) in [
        ("Tunnel, top view (axis × lateral)", "lateral, mm", 1_usize),
        ("Tunnel, side view (axis × normal)", "normal, mm", 2),
    ]
    .into_iter()
    .enumerate()
    {
        let p = Panel {
            x0: 70.0 + 390.0 * k as f64,
            y0: 40.0,
            w: 320.0,
            h: 280.0,
            xr,
            yr: (-wmax, wmax),
        };
        p.frame(&mut svg, title, "along the axis, mm", ylabel, 4);
        outline(&mut svg, &p);
        for (run, color) in [(free, "#c0392b"), (guided, "#1f5fbf")] {
            p.polyline(
                &mut svg,
                run.samples.iter().step_by(5).map(|s| {
                    let (a, b, c) = to_frame(&s.point);
                    (a, if pick == 1 { b } else { c })
                }),
                &format!("stroke=\"{color}\" stroke-width=\"1.2\""),
            );
        }
    }
    let alpha = cone.alpha.to_degrees();
    let dmax = guided
        .samples
        .iter()
        .chain(free.samples.iter())
        .map(|s| s.cone_deviation.to_degrees())
        .fold(alpha, f64::max)
        * 1.15;
    let t_end = guided
        .samples
        .last()
        .map_or(1.0, |s| s.t)
        .max(free.samples.last().map_or(1.0, |s| s.t));
    let p = Panel {
        x0: 850.0,
        y0: 40.0,
        w: 320.0,
        h: 280.0,
        xr: (0.0, t_end),
        yr: (0.0, dmax),
    };
    p.frame(
        &mut svg,
        "Cones: tool axes from the cone axes",
        "time, s",
        "angle, deg",
        4,
    );
    p.polyline(
        &mut svg,
        [(0.0, alpha), (t_end, alpha)].into_iter(),
        "stroke=\"#888\" stroke-width=\"1.5\"",
    );
    for (run, color) in [(free, "#c0392b"), (guided, "#1f5fbf")] {
        p.polyline(
            &mut svg,
            run.samples
                .iter()
                .step_by(5)
                .map(|s| (s.t, s.cone_deviation.to_degrees())),
            &format!("stroke=\"{color}\" stroke-width=\"1.2\""),
        );
    }
    legend(
        &mut svg,
        80.0,
        340.0,
        &[
            ("#1f5fbf", "guided (tunnel + cone)"),
            ("#c0392b", "free mode"),
            ("#888", "tunnel wall / cone angle α"),
        ],
    );
    svg.push_str("</svg>\n");
    svg
}

#[cfg(test)]
mod tests {
    use nalgebra::Isometry3;

    use super::*;

    fn sample(t: f64, state: State, hold: Hold, active: u8) -> CutSample {
        CutSample {
            t,
            world_from_tool: Isometry3::identity(),
            state,
            hold,
            active,
            deviation: 0.0,
            depth_error: 0.0,
            orientation_error: 0.0,
            progress: 0.0,
            counted: false,
        }
    }

    #[test]
    fn lanes_are_run_lengths_of_the_samples() {
        let cut = State::ApplyTool(ToolStage::Cut);
        let samples: Vec<CutSample> = [
            (0.0, cut, Hold::None, 0b0_0110),
            (0.002, cut, Hold::None, 0b0_0110),
            (0.004, State::Escape, Hold::Recovering, 0b10_0000),
            (0.006, State::Escape, Hold::None, 0b10_0000),
            (0.008, cut, Hold::Dropout, 0),
        ]
        .into_iter()
        .map(|(t, s, h, a)| sample(t, s, h, a))
        .collect();
        let spans = |id: &str, lanes: &[Lane]| -> Vec<(f64, f64, &'static str)> {
            lanes
                .iter()
                .find(|l| l.id == id)
                .unwrap_or_else(|| panic!("no lane {id}"))
                .spans
                .iter()
                .map(|s| (s.t0, s.t1, s.what))
                .collect()
        };
        let (schemas, states) = cut_lanes(&samples);
        let ids: Vec<&str> = schemas.iter().map(|l| l.id).collect();
        assert_eq!(
            ids,
            [
                "teleoperation",
                "move_forward",
                "stay_on_path",
                "align_tool",
                "tool_offset",
                "escape"
            ]
        );
        assert!(spans("teleoperation", &schemas).is_empty());
        assert_eq!(
            spans("move_forward", &schemas),
            [(0.0, 0.004, "move_forward")]
        );
        assert_eq!(spans("escape", &schemas), [(0.004, 0.008, "escape")]);
        assert_eq!(
            spans("state:apply_tool", &states),
            [(0.0, 0.004, "cut"), (0.008, 0.010, "cut")]
        );
        assert_eq!(spans("state:escape", &states), [(0.004, 0.008, "escape")]);
        assert_eq!(
            spans("hold:recovering", &states),
            [(0.004, 0.006, "held: recovering")]
        );
        assert_eq!(
            spans("hold:dropout", &states),
            [(0.008, 0.010, "held: dropout")]
        );
        assert!(!states.iter().any(|l| l.id == "state:manual"));
        let svg = timeline_svg("t", &samples);
        assert_eq!(svg.matches("<g data-lane=").count(), 6 + 6 + 3);
        let svg = timeline_svg("none", &[]);
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>\n"));
    }
}
