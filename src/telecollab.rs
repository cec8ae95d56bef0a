//! Telecollaboration experiments on the simulated cell (the paper's
//! §IV): the cobotic hand controller of a [`CellConfig`] run by
//! [`CobotController`] against the simulated cobot, with the simulated
//! operator's hand on the handle. Shared by `hotcell demo` and the
//! integration tests, so both measure the same thing.
//!
//! - [`sphere_exploration`]: the paper's Fig. 12. Rotation locked,
//!   translation on a 17 cm-diameter sphere; the operator's hand (a spring
//!   of the operator's `hand_stiffness`, with tremor and bias) follows a
//!   target swinging across the upper sphere at a moderate exploration
//!   speed. Measured: the operator's tangential force and how it splits
//!   into the admittance's simulated mass (`M·a`) and damping (`B·v`) and
//!   the rest, and the motion normal to the sphere (ground truth).
//! - [`approach_from_pipe`] + [`approach`]: the paper's tunnel and cone
//!   (Fig. 9) with rotation **free**: a noisy operator pushes the handle
//!   towards the goal and turns it towards the goal orientation; guided by
//!   an [`ApproachFixture`], or in free mode for comparison. Measured
//!   against ground truth: final position and angle errors, time, path
//!   length and the ticks spent outside the tunnel or the cone.
//! - [`arm_approach_from_pipe`] + [`arm_teleop_approach`]: teleoperation.
//!   The saw's tunnel and cones are built in the arm's space (start pose to
//!   the cut station), mapped onto the hand controller by a
//!   [`TeleopMap`]; the same operator pushes the handle and
//!   [`TeleopController`] drives the simulated arm. Measured on the arm
//!   (ground truth): the saw's final errors, path, violations of its own
//!   tunnel and cones, the arm's tracking, and the operator's push against
//!   the wall.
//!
//! The approach's tunnel and cone come from the pipe in the simulated
//! scene and the saw's start pose (**ground truth**, until perception's
//! model of the pipe replaces it), mapped into the hand controller's
//! workspace by a scaled teleoperation map (see [`approach_from_pipe`]).

use core::time::Duration;

use hotcell_controllers::cobot::fixtures::{
    AlignmentCone, ApproachFixture, Fixture, VirtualTunnel,
};
use hotcell_controllers::cobot::guidance::ConstraintRows;
use hotcell_controllers::cobot::guidance::{GuidanceConfig, GuidanceError};
use hotcell_controllers::cobot::steering::CvtConfig;
use hotcell_controllers::cobot::surface::{RotationLock, Sphere, Stacked};
use hotcell_controllers::cobot::teleop::{
    Anchor, TeleopConfig, TeleopController, TeleopError, TeleopMap,
};
use hotcell_controllers::cobot::{CobotConfig, CobotController, CobotError, Guidance, TickReport};
use hotcell_controllers::teleauto::{RateConfig, TeleautoError};
use hotcell_hal::force::{ForceSensorBias, Wrench};
use hotcell_hal::monitor::Monitored;
use hotcell_hal::servo::Arm;
use hotcell_hal::{ErrorKind, ManualClock};
use hotcell_kinematics::platform::{LEG_COUNT, PlatformGeometry, WorkspaceLimits};
use hotcell_sim::scene::Shape;
use hotcell_sim::{OperatorIntent, SimArm, SimCylinder, SimError, SimForceSensor, SimWheel};
use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::cell::{SimCellHandle, build_sim};
use crate::config::{CellConfig, ConfigError, MeasuresConfig, ToolConfig, ValueError};

/// The control period: the handle sensor's 1 kHz.
pub const DT: Duration = Duration::from_millis(1);

/// Why an experiment could not run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TelecollabError {
    /// The cell did not assemble.
    #[error("cell config")]
    Config(#[from] ConfigError),
    /// A simulated device was missing or refused.
    #[error("simulator")]
    Sim(#[from] SimError),
    /// The cobot controller failed a tick.
    #[error("cobot controller")]
    Cobot(#[from] CobotError),
    /// A surface or fixture refused its parameters.
    #[error("guidance")]
    Guidance(#[from] GuidanceError),
    /// Teleoperation of the arm failed a tick or refused its map.
    #[error("teleoperation")]
    Teleop(#[from] TeleopError),
    /// The cell lacks something the experiment needs.
    #[error("the cell has no {what}")]
    Missing {
        /// What is missing.
        what: &'static str,
    },
    /// A run commanded a wheel lateral force above the slip limit, or a
    /// tick had no slip figures.
    #[error(
        "slip limit: commanded lateral force {ratio} of the limit, {unreported_ticks} ticks unreported"
    )]
    SlipLimit {
        /// The largest commanded ratio.
        ratio: f64,
        /// Ticks without a slip report.
        unreported_ticks: usize,
    },
    /// The teleautonomy controller (its path generation, pipe model or
    /// tick) refused or stopped.
    #[error("teleautonomy controller")]
    Teleauto(#[from] TeleautoError),
    /// The arm's joint drives (a driver-backed arm, CAN drives, say)
    /// failed during a run.
    #[error("arm drives: {kind}")]
    ArmDrives {
        /// The drives' error kind.
        kind: ErrorKind,
        /// The drives' error, with its own source chain.
        #[source]
        source: Box<dyn core::error::Error + Send + Sync>,
    },
    /// A parameter of the experiment is unusable.
    #[error("{what}: {reason}")]
    Invalid {
        /// Which parameter.
        what: &'static str,
        /// What is wrong with it.
        reason: String,
    },
}

impl TelecollabError {
    /// The portable classification.
    #[must_use]
    pub fn kind(&self) -> ErrorKind {
        match self {
            Self::Config(_) | Self::Missing { .. } | Self::Invalid { .. } => {
                ErrorKind::InvalidCommand
            }
            Self::Sim(e) => hotcell_hal::Error::kind(e),
            Self::SlipLimit { .. } => ErrorKind::Other,
            Self::Cobot(e) => e.kind(),
            Self::Guidance(_) => ErrorKind::InvalidCommand,
            Self::Teleop(e) => e.kind(),
            Self::Teleauto(e) => e.kind(),
            Self::ArmDrives { kind, .. } => *kind,
        }
    }
}

impl hotcell_hal::Error for TelecollabError {
    fn kind(&self) -> ErrorKind {
        Self::kind(self)
    }
}

fn invalid(what: &'static str, reason: impl Into<String>) -> TelecollabError {
    TelecollabError::Invalid {
        what,
        reason: reason.into(),
    }
}

/// The slip heuristic over a run: the largest per-tick figures of
/// [`TickReport::slip`] (see
/// [`hotcell_controllers::cobot::steering::SlipReport`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SlipTally {
    /// Ticks recorded.
    pub ticks: usize,
    /// Ticks without a slip report (heuristic off or leg forces not
    /// formed).
    pub unreported_ticks: usize,
    /// Largest commanded lateral force over the limit, wheels not forced.
    pub max_lateral_force_ratio: f64,
    /// Largest commanded ratio of a forced wheel (0: none was).
    pub max_forced_ratio: f64,
    /// Largest `|f_i| / F_max`, the ratio of a locked wheel.
    pub max_locked_force_ratio: f64,
    /// Ticks with a forced wheel.
    pub forced_ticks: usize,
}

impl SlipTally {
    /// Adds one tick.
    pub fn record(&mut self, report: &TickReport) {
        self.ticks += 1;
        let Some(s) = report.slip else {
            self.unreported_ticks += 1;
            return;
        };
        // NaN-propagating maxima: a NaN ratio must not vanish.
        let worse = |a: f64, b: f64| if b > a || b.is_nan() { b } else { a };
        self.max_lateral_force_ratio =
            worse(self.max_lateral_force_ratio, s.max_lateral_force_ratio);
        self.max_forced_ratio = worse(self.max_forced_ratio, s.max_forced_ratio);
        self.max_locked_force_ratio = worse(self.max_locked_force_ratio, s.locked_force_ratio);
        self.forced_ticks += usize::from(s.forced_legs != 0);
    }

    /// The largest commanded lateral force over the limit, forced wheels
    /// included: what the commands asked of the wheels' friction.
    #[must_use]
    pub fn max_commanded_ratio(&self) -> f64 {
        self.max_lateral_force_ratio.max(self.max_forced_ratio)
    }

    /// Checks the run: every tick reported, no commanded lateral force
    /// above the limit.
    ///
    /// # Errors
    /// [`TelecollabError::SlipLimit`] otherwise.
    pub fn check(&self) -> Result<(), TelecollabError> {
        let ratio = self.max_commanded_ratio();
        if self.unreported_ticks > 0 || ratio.is_nan() || ratio > 1.0 {
            return Err(TelecollabError::SlipLimit {
                ratio,
                unreported_ticks: self.unreported_ticks,
            });
        }
        Ok(())
    }
}

/// The cobot controller's config and the cobot's initial pose, from the
/// cell config's `[cobot]` alone, whatever its backend (what
/// [`CobotRig::new`] builds its controller with, `hotcell control … cobot`
/// runs on a real cobot and `hotcell replay` rebuilds from a tape's
/// config): the platform's `geometry`, `initial_pose`, `admittance`, the
/// `steering_limits` and `cylinder_limits`, and the backend's
/// `cylinder_radius` (the transmission). The handle sensor may repeat its
/// sample for its `monitor.max_age` in control periods (`physics_step`,
/// rounded, at least 1; 5 without a `cobot-handle` sensor) before a tick
/// fails stale: the bound the daemon's monitor of the same sensor keeps.
///
/// # Errors
/// [`TelecollabError::Missing`] without a `[cobot]`; the config's value
/// errors, located.
pub fn cobot_controller(
    config: &CellConfig,
) -> Result<(CobotConfig, Isometry3<f64>), TelecollabError> {
    let cobot = config
        .cobot
        .as_ref()
        .ok_or(TelecollabError::Missing { what: "[cobot]" })?
        .get_ref();
    let cylinder_radius = cobot.backend.get_ref().cylinder_radius();
    let loc = |e: ValueError| config.locate(e);
    let geometry = cobot.geometry().map_err(loc)?;
    let steering = cobot.steering_limits().map_err(loc)?;
    let cylinder_limits = cobot.cylinder_limits().map_err(loc)?;
    let period = config.physics_step().map_err(loc)?.as_secs_f64();
    let max_stale_ticks = match config
        .force_sensor
        .iter()
        .map(|s| s.get_ref())
        .find(|s| *s.measures.get_ref() == MeasuresConfig::CobotHandle)
    {
        Some(s) => {
            let monitor = s.monitor.get_ref();
            // Validated: max_age in (0, 3600] s.
            monitor.detector().map_err(loc)?;
            let ticks = (*monitor.max_age.get_ref() / period).round();
            // In [1, u32::MAX]: the cast saturates nothing.
            ticks.clamp(1.0, f64::from(u32::MAX)) as u32
        }
        None => 5,
    };
    let ctl_config = CobotConfig {
        geometry,
        cvt: CvtConfig::from_limits(cylinder_radius, &steering, &cylinder_limits),
        admittance: cobot.admittance().map_err(loc)?,
        max_stale_ticks,
    };
    let home = cobot.initial_pose().map_err(loc)?;
    Ok((ctl_config, home))
}

/// The simulated cell with the cobot controller wired to it.
pub struct CobotRig {
    handle: SimCellHandle,
    ctl: CobotController,
    wheels: [SimWheel; LEG_COUNT],
    cylinder: SimCylinder,
    sensor: Monitored<SimForceSensor, ManualClock>,
    geometry: PlatformGeometry,
    home: Isometry3<f64>,
    blade_radius: f64,
    slip: SlipTally,
    tape: Option<crate::replay::CobotTape>,
    pending: Option<PendingTape>,
}

/// A recording asked for ([`CobotRig::record`]) and not yet begun: it
/// begins when the experiment knows its guidance ([`CobotRig::start_tape`]).
#[derive(Debug, Clone)]
struct PendingTape {
    tape: hotcell_runtime::replay::Tape,
    name: String,
    config_text: String,
    config_file: String,
    seed: u64,
}

fn recording_error(e: &hotcell_runtime::replay::TapeError) -> TelecollabError {
    invalid("recording", e.to_string())
}

impl core::fmt::Debug for CobotRig {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("CobotRig")
            .field("home", &self.home)
            .finish_non_exhaustive()
    }
}

impl CobotRig {
    /// Builds the simulated cell of `config` and a controller for its cobot
    /// (the configured admittance, the transmission's limits), at rest at
    /// the cobot's initial pose, with the handle sensor tared.
    ///
    /// # Errors
    /// [`TelecollabError::Missing`] without a simulated cobot or a handle
    /// sensor; the cell's or controller's errors.
    pub fn new(config: &CellConfig) -> Result<Self, TelecollabError> {
        let handle = build_sim(config)?;
        let cobot = config
            .cobot
            .as_ref()
            .ok_or(TelecollabError::Missing { what: "[cobot]" })?
            .get_ref();
        let loc = |e: ValueError| config.locate(e);
        let (ctl_config, home) = cobot_controller(config)?;
        let geometry = ctl_config.geometry.clone();
        let ctl = CobotController::new(ctl_config, home)?;
        let sim = handle.sim();
        let names = cobot.wheel_names().map_err(loc)?;
        let mut wheels = Vec::with_capacity(LEG_COUNT);
        for n in &names {
            wheels.push(sim.wheel(n)?);
        }
        let wheels: [SimWheel; LEG_COUNT] = wheels
            .try_into()
            .map_err(|_| TelecollabError::Missing { what: "six wheels" })?;
        let cylinder = sim.cylinder(cobot.cylinder.get_ref())?;
        let sensor_name = config
            .force_sensor
            .iter()
            .map(|s| s.get_ref())
            .find(|s| *s.measures.get_ref() == MeasuresConfig::CobotHandle)
            .ok_or(TelecollabError::Missing {
                what: "handle force sensor",
            })?
            .name
            .get_ref()
            .clone();
        let mut sensor = handle.monitored_force_sensor(&sensor_name)?;
        // Hands off: take the sensor's bias.
        sensor
            .tare()
            .map_err(|e| invalid("handle sensor tare", e.to_string()))?;
        let blade_radius = config
            .arm
            .iter()
            .find_map(|a| {
                a.get_ref().tool.as_ref().map(|t| match *t.get_ref() {
                    ToolConfig::CircularSaw(s) => s.blade_radius,
                })
            })
            .unwrap_or(0.0);
        Ok(Self {
            handle,
            ctl,
            wheels,
            cylinder,
            sensor,
            geometry,
            home,
            blade_radius,
            slip: SlipTally::default(),
            tape: None,
            pending: None,
        })
    }

    /// Records the rig's controller as tape run `name` (`config`: the cell
    /// config's text, file name and seed, from which `hotcell replay`
    /// rebuilds the controller with [`cobot_controller`]) from the
    /// experiment's first tick: the experiment ([`sphere_exploration`],
    /// [`approach`], [`arm_teleop_approach`]) puts its guidance on the tape
    /// ([`Self::start_tape`]). A tick in the other mode (guided on a free
    /// run or free on a guided one) ends the recording.
    ///
    /// # Errors
    /// [`hotcell_runtime::replay::TapeError::Name`] for a bad run name.
    pub fn record(
        &mut self,
        tape: &hotcell_runtime::replay::Tape,
        name: &str,
        config: (&str, &str, u64),
    ) -> Result<(), hotcell_runtime::replay::TapeError> {
        hotcell_runtime::replay::check_name(name)?;
        self.pending = Some(PendingTape {
            tape: tape.clone(),
            name: name.to_owned(),
            config_text: config.0.to_owned(),
            config_file: config.1.to_owned(),
            seed: config.2,
        });
        Ok(())
    }

    /// Begins the recording asked for by [`Self::record`] (if any), guided
    /// by `guidance` (`None`: free mode).
    ///
    /// # Errors
    /// [`TelecollabError::Invalid`] when the tape refuses the run.
    pub fn start_tape(
        &mut self,
        guidance: Option<&crate::replay::RecordedGuidance>,
    ) -> Result<(), TelecollabError> {
        let Some(p) = self.pending.take() else {
            return Ok(());
        };
        self.tape = Some(
            crate::replay::CobotTape::begin(
                &p.tape,
                &p.name,
                (&p.config_text, &p.config_file, p.seed),
                DT,
                guidance,
                &self.wheels,
                &self.cylinder,
                &self.sensor,
            )
            .map_err(|e| recording_error(&e))?,
        );
        Ok(())
    }

    /// The simulated cell.
    #[must_use]
    pub const fn handle(&self) -> &SimCellHandle {
        &self.handle
    }

    /// The controller.
    #[must_use]
    pub const fn controller(&self) -> &CobotController {
        &self.ctl
    }

    /// The platform's geometry.
    #[must_use]
    pub const fn geometry(&self) -> &PlatformGeometry {
        &self.geometry
    }

    /// The cobot's initial pose.
    #[must_use]
    pub const fn home(&self) -> &Isometry3<f64> {
        &self.home
    }

    /// One control tick (guided or free), then one period of simulated
    /// time.
    ///
    /// # Errors
    /// The controller's.
    pub fn tick(&mut self, guidance: Option<&Guidance<'_>>) -> Result<TickReport, CobotError> {
        if self
            .tape
            .as_ref()
            .is_some_and(|t| t.guided() != guidance.is_some())
        {
            self.tape = None;
        }
        let r = match (&self.tape, guidance) {
            (Some(t), g) => t.tick(
                &mut self.ctl,
                &mut self.wheels,
                &mut self.cylinder,
                &mut self.sensor,
                DT,
                g,
                self.handle.sim().now(),
            ),
            (None, Some(g)) => self.ctl.tick_guided(
                &mut self.wheels,
                &mut self.cylinder,
                &mut self.sensor,
                DT,
                g,
            ),
            (None, None) => {
                self.ctl
                    .tick(&mut self.wheels, &mut self.cylinder, &mut self.sensor, DT)
            }
        };
        self.handle.sim().step(DT);
        if let Ok(report) = &r {
            self.slip.record(report);
        }
        r
    }

    /// The slip figures since the last [`Self::take_slip`].
    #[must_use]
    pub const fn slip(&self) -> &SlipTally {
        &self.slip
    }

    /// The slip figures since the last call, restarting the tally.
    pub fn take_slip(&mut self) -> SlipTally {
        core::mem::take(&mut self.slip)
    }

    /// Ground truth `base_from_platform`.
    ///
    /// # Errors
    /// [`TelecollabError::Missing`] when the simulator has no cobot.
    pub fn truth(&self) -> Result<Isometry3<f64>, TelecollabError> {
        self.handle
            .sim()
            .cobot_truth()
            .map(|t| t.base_from_platform)
            .ok_or(TelecollabError::Missing { what: "cobot" })
    }

    /// Simulated time, s.
    #[must_use]
    pub fn now(&self) -> f64 {
        self.handle.sim().now().as_secs_f64()
    }

    /// Hands off for `ticks` ticks.
    fn settle(&mut self, ticks: usize, guidance: Option<&Guidance<'_>>) -> Result<(), CobotError> {
        self.handle.sim().set_operator_intent(OperatorIntent::Idle);
        for _ in 0..ticks {
            self.tick(guidance)?;
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------
// Fig. 12: the sphere.
// ---------------------------------------------------------------------------

/// The sphere exploration's script.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SphereParams {
    /// Sphere radius, m (the paper: 17 cm diameter).
    pub radius: f64,
    /// Duration, s.
    pub seconds: f64,
    /// Amplitude of the polar swing about the top, rad.
    pub swing: f64,
    /// Angular frequency of the swing, rad/s.
    pub swing_rate: f64,
    /// Precession rate of the swing's plane, rad/s.
    pub precession: f64,
}

impl Default for SphereParams {
    /// 8.5 cm radius; 12 s of a ±0.8 rad swing at 0.6 rad/s with the swing
    /// plane precessing at 0.3 rad/s: a speed along the sphere of 41 mm/s
    /// at the top of the swing, about 30 mm/s on average (a deliberate,
    /// moderate exploration of the surface).
    fn default() -> Self {
        Self {
            radius: 0.085,
            seconds: 12.0,
            swing: 0.8,
            swing_rate: 0.6,
            precession: 0.3,
        }
    }
}

/// One tick of the sphere exploration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SphereSample {
    /// Time since the exploration began, s.
    pub t: f64,
    /// The operator's force tangent to the sphere (magnitude), N.
    pub tangential_force: f64,
    /// The admittance's simulated-mass force `M·a` along the tangent, N.
    pub mass_force: f64,
    /// The admittance's damping force `B·v` along the tangent, N.
    pub damping_force: f64,
    /// Distance of the platform from the sphere (truth), m.
    pub normal_deviation: f64,
}

/// The sphere exploration's figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SphereStats {
    /// Mean tangential force, N (the paper: ≈ 0.5 N).
    pub tangential_force_mean: f64,
    /// Mean `|M·a|` (tangent), N.
    pub mass_force_mean: f64,
    /// Mean `|B·v|` (tangent), N.
    pub damping_force_mean: f64,
    /// Mean `|f − M·a − B·v|` (tangent): what the model did not turn into
    /// motion (the deadband, tremor across the write-back), N.
    pub residual_force_mean: f64,
    /// Additive split of the mean tangential force: the mean of each
    /// part's component along the force, N (`mass + damping + rest` =
    /// `tangential_force_mean`).
    pub split_mass: f64,
    /// See [`Self::split_mass`].
    pub split_damping: f64,
    /// See [`Self::split_mass`].
    pub split_rest: f64,
    /// Mean normal force the wheels held, N.
    pub normal_force_mean: f64,
    /// Largest distance from the sphere (truth), m.
    pub normal_deviation_max: f64,
    /// RMS distance from the sphere, m.
    pub normal_deviation_rms: f64,
    /// Largest rotation away from the locked orientation, rad.
    pub rotation_error_max: f64,
    /// Path length, m.
    pub path_length: f64,
    /// Mean speed, m/s.
    pub mean_speed: f64,
    /// The admittance's linear mass, kg.
    pub mass: f64,
    /// The admittance's linear damping, N·s/m.
    pub damping: f64,
}

/// A sphere exploration: the trace (one sample per tick) and its figures.
#[derive(Debug, Clone, PartialEq)]
pub struct SphereRun {
    /// Per tick.
    pub samples: Vec<SphereSample>,
    /// Summary.
    pub stats: SphereStats,
    /// The slip heuristic over the run (checked: never above the limit).
    pub slip: SlipTally,
}

fn on_sphere(centre: &Point3<f64>, radius: f64, theta: f64, phi: f64) -> Point3<f64> {
    centre
        + Vector3::new(
            theta.sin() * phi.cos(),
            theta.sin() * phi.sin(),
            theta.cos(),
        ) * radius
}

/// The paper's Fig. 12 on `rig`: see the [module docs](self).
///
/// # Errors
/// [`TelecollabError::Invalid`] when the path leaves the platform's
/// workspace; a failed tick.
pub fn sphere_exploration(
    rig: &mut CobotRig,
    params: &SphereParams,
) -> Result<SphereRun, TelecollabError> {
    let _ = rig.take_slip();
    let home = *rig.home();
    let radius = params.radius;
    let centre = Point3::from(home.translation.vector - Vector3::new(0.0, 0.0, radius));
    let surface = Stacked(
        Sphere::new(centre, radius)?,
        RotationLock::new(home.rotation)?,
    );
    let guidance = Guidance {
        surface: Some(&surface),
        fixtures: &[],
        config: GuidanceConfig::default(),
    };
    rig.start_tape(Some(&crate::replay::RecordedGuidance {
        sphere: Some(surface),
        saw: None,
        config: guidance.config,
    }))?;
    let target = |t: f64| {
        let swing = params.swing * (params.swing_rate * t).sin();
        let phi = params.precession * t
            + if swing < 0.0 {
                core::f64::consts::PI
            } else {
                0.0
            };
        let p = on_sphere(&centre, radius, swing.abs(), phi);
        Isometry3::from_parts(Translation3::from(p.coords), home.rotation)
    };
    let limits = WorkspaceLimits::reference();
    let checks = (params.seconds * 20.0).ceil().max(1.0) as u32;
    for k in 0..=checks {
        let t = params.seconds * f64::from(k) / f64::from(checks);
        if !rig.geometry().in_workspace(&target(t), &limits) {
            return Err(invalid(
                "sphere exploration",
                format!("the path leaves the workspace at t = {t:.2} s"),
            ));
        }
    }
    let adm = *rig.controller().admittance().config();
    let (mass, damping) = (adm.mass[0], adm.damping[0]);
    rig.settle(100, Some(&guidance))?;
    let t0 = rig.now();
    let ticks = (params.seconds / DT.as_secs_f64()).round() as usize;
    let h = DT.as_secs_f64();
    let mut samples = Vec::with_capacity(ticks);
    let mut prev_p = rig.truth()?.translation.vector;
    let mut prev_v = Vector3::zeros();
    let (mut path, mut sum_sq, mut max_rot, mut fn_sum) = (0.0, 0.0, 0.0_f64, 0.0);
    let (mut split_m, mut split_b, mut split_r, mut resid) = (0.0, 0.0, 0.0, 0.0);
    for _ in 0..ticks {
        let t = rig.now() - t0;
        rig.handle()
            .sim()
            .set_operator_intent(OperatorIntent::GuideHandleTo(target(t)));
        let r = rig.tick(Some(&guidance))?;
        let x = rig.truth()?;
        let p = x.translation.vector;
        let dev = (p - centre.coords).norm() - radius;
        sum_sq += dev * dev;
        max_rot = max_rot.max(x.rotation.angle_to(&home.rotation));
        path += (p - prev_p).norm();
        prev_p = p;
        // Split about the sphere's normal at the estimated pose (the
        // controller's tangent space).
        let pe = r.base_from_platform.translation.vector;
        let n = (pe - centre.coords).normalize();
        let tangent = |v: Vector3<f64>| v - n * v.dot(&n);
        let f = r.wrench.fixed_rows::<3>(0).into_owned();
        fn_sum += f.dot(&n).abs();
        let ft = tangent(f);
        // The admittance's own state along the tangent: its velocity after
        // this tick (the constrained intent it continues from).
        let v = r
            .guidance
            .map_or(r.desired_twist, |g| g.intent)
            .fixed_rows::<3>(0)
            .into_owned();
        let ma = tangent((v - prev_v) * (mass / h));
        let bv = tangent(v * damping);
        prev_v = v;
        let rest = ft - ma - bv;
        let fnorm = ft.norm();
        if fnorm > 0.0 {
            let u = ft / fnorm;
            split_m += ma.dot(&u);
            split_b += bv.dot(&u);
            split_r += rest.dot(&u);
        }
        resid += rest.norm();
        samples.push(SphereSample {
            t,
            tangential_force: fnorm,
            mass_force: ma.norm(),
            damping_force: bv.norm(),
            normal_deviation: dev,
        });
    }
    let n = samples.len().max(1) as f64;
    let mean = |f: fn(&SphereSample) -> f64| samples.iter().map(f).sum::<f64>() / n;
    let stats = SphereStats {
        tangential_force_mean: mean(|s| s.tangential_force),
        mass_force_mean: mean(|s| s.mass_force),
        damping_force_mean: mean(|s| s.damping_force),
        residual_force_mean: resid / n,
        split_mass: split_m / n,
        split_damping: split_b / n,
        split_rest: split_r / n,
        normal_force_mean: fn_sum / n,
        normal_deviation_max: samples
            .iter()
            .map(|s| s.normal_deviation.abs())
            .fold(0.0, f64::max),
        normal_deviation_rms: (sum_sq / n).sqrt(),
        rotation_error_max: max_rot,
        path_length: path,
        mean_speed: path / params.seconds,
        mass,
        damping,
    };
    let slip = rig.take_slip();
    slip.check()?;
    Ok(SphereRun {
        samples,
        stats,
        slip,
    })
}

// ---------------------------------------------------------------------------
// The approach: tunnel + cone.
// ---------------------------------------------------------------------------

/// The saw's approach fixture: the paper's tunnel with a cone on the
/// saw's approach axis and a second on the blade's axle (two of the
/// paper's three cones on `r_1d, r_2d, r_3d`: the third follows), all at
/// the tunnel's progress t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SawApproachFixture {
    /// The tunnel.
    pub tunnel: VirtualTunnel,
    /// The cone on the approach axis.
    pub cone: AlignmentCone,
    /// The cone on the blade's axle (same q_s, q_f and α).
    pub axle: AlignmentCone,
}

impl SawApproachFixture {
    /// The two cones.
    #[must_use]
    pub const fn cones(&self) -> [&AlignmentCone; 2] {
        [&self.cone, &self.axle]
    }

    /// The larger angle of the two tool axes from their cone axes at the
    /// pose's progress, rad.
    ///
    /// # Errors
    /// A refused pose or parameter.
    pub fn deviation(&self, base_from_platform: &Isometry3<f64>) -> Result<f64, GuidanceError> {
        let t = self.tunnel.state(base_from_platform)?.t;
        let mut worst = 0.0_f64;
        for c in self.cones() {
            worst = worst.max(c.deviation(base_from_platform, t)?);
        }
        Ok(worst)
    }
}

impl Fixture for SawApproachFixture {
    fn walls(
        &self,
        base_from_platform: &Isometry3<f64>,
        out: &mut ConstraintRows,
    ) -> Result<(), GuidanceError> {
        ApproachFixture {
            tunnel: self.tunnel,
            cone: self.cone,
        }
        .walls(base_from_platform, out)?;
        let s = self.tunnel.state(base_from_platform)?;
        self.axle
            .wall_at(base_from_platform, s.t, &s.progress_row, out)
    }
}

/// The approach in the hand controller's workspace, and where it came
/// from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ApproachSpec {
    /// The tunnel and cones (hand-controller base frame).
    pub fixture: SawApproachFixture,
    /// The goal pose of the platform.
    pub goal: Isometry3<f64>,
    /// The arm's approach: saw start and goal poses, world frame.
    pub world_from_saw_start: Isometry3<f64>,
    /// See [`Self::world_from_saw_start`].
    pub world_from_saw_goal: Isometry3<f64>,
    /// Translation scale saw : hand controller (k_v).
    pub k_v: f64,
    /// Rotation scale saw : hand controller (k_Ω, about the same axis).
    pub k_omega: f64,
}

/// The approach's sizes in the hand controller's workspace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ApproachSizes {
    /// Length of the tunnel, m (sets k_v).
    pub length: f64,
    /// Tunnel radius at the start ε_s, m.
    pub eps_s: f64,
    /// Tunnel radius at the goal ε_f, m.
    pub eps_f: f64,
    /// Cone half-angle α, rad.
    pub alpha: f64,
    /// Largest turn asked of the hand controller, rad (sets k_Ω ≥ 1).
    pub max_turn: f64,
}

impl Default for ApproachSizes {
    /// 6 cm, ε 20 → 1 mm, α = 5°, turns of at most 30°.
    fn default() -> Self {
        Self {
            length: 0.06,
            eps_s: 0.02,
            eps_f: 0.001,
            alpha: 5f64.to_radians(),
            max_turn: 30f64.to_radians(),
        }
    }
}

/// The approach to the pipe named `pipe` of the scene, mapped into the
/// hand controller's workspace.
///
/// Ground truth for now (perception's pipe model will replace it): the
/// saw's start pose is the arm's simulated tool pose; its goal puts the
/// blade rim on the pipe at the saw's station along the pipe, where the
/// pipe's normal is nearest the saw's approach axis (tool z, the least
/// turn), the approach axis along the inward normal and the blade's axle
/// (tool y) along the pipe's axis (a circumferential cut), the sign of
/// the axle chosen nearest the start. The hand controller's base frame is
/// taken as aligned with the world; its translation maps 1 : k_v to the
/// saw's, with k_v chosen so that the tunnel is `sizes.length` long; its
/// rotation (relative to `home`) maps to the saw's about the same axis
/// through k_Ω = max(1, turn / `sizes.max_turn`). The cones' tool axes are
/// the saw's approach axis and axle seen in the platform frame.
///
/// # Errors
/// [`TelecollabError::Missing`] for no such cylinder or arm,
/// [`TelecollabError::Invalid`] for a saw on the pipe's axis or inside
/// it, or a goal the platform cannot reach; a refused fixture.
pub fn approach_from_pipe(
    rig: &CobotRig,
    pipe: &str,
    arm: &str,
    sizes: &ApproachSizes,
) -> Result<ApproachSpec, TelecollabError> {
    let (world_from_pipe, radius) = rig
        .handle()
        .sim()
        .with_scene(|s| {
            s.primitive(pipe).and_then(|p| match p.shape {
                Shape::Cylinder { radius, .. } => Some((p.world_from_shape, radius)),
                _ => None,
            })
        })
        .ok_or(TelecollabError::Missing {
            what: "pipe (a cylinder of the scene)",
        })?;
    let start = rig.handle().sim().arm_tool_pose(arm)?;
    let axis = world_from_pipe.rotation * Vector3::z();
    let c = world_from_pipe.translation.vector;
    let p0 = start.translation.vector;
    let along = axis * (p0 - c).dot(&axis);
    let dist = (p0 - c - along).norm();
    if dist <= radius + rig.blade_radius {
        return Err(invalid(
            "approach",
            format!("the saw is {dist:.3} m from the pipe's axis: not outside the pipe"),
        ));
    }
    // The cut's normal: the pipe's outward normal most against the saw's
    // current approach axis (the least turn), at the saw's station along
    // the pipe.
    let z0 = start.rotation * Vector3::z();
    let across = z0 - axis * z0.dot(&axis);
    if across.norm() < 1e-6 {
        return Err(invalid(
            "approach",
            "the saw's approach axis is along the pipe's axis",
        ));
    }
    let n = -across.normalize();
    let p_goal = c + along + n * (radius + rig.blade_radius);
    let z = -n;
    let y0 = start.rotation * Vector3::y();
    let y = if axis.dot(&y0) >= 0.0 { axis } else { -axis };
    let x = y.cross(&z);
    let r_goal =
        UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_basis_unchecked(&[
            x, y, z,
        ]));
    let world_from_saw_goal = Isometry3::from_parts(Translation3::from(p_goal), r_goal);
    let d = p_goal - p0;
    let k_v = d.norm() / sizes.length;
    if !(k_v.is_finite() && k_v > 0.0) {
        return Err(invalid("approach", "the saw is already at the goal"));
    }
    let home = *rig.home();
    let delta = r_goal * start.rotation.inverse();
    if !(sizes.max_turn.is_finite() && sizes.max_turn > 0.0) {
        return Err(invalid("approach max_turn", "must be finite and > 0"));
    }
    let k_omega = (delta.angle() / sizes.max_turn).max(1.0);
    let turn = UnitQuaternion::from_scaled_axis(delta.scaled_axis() / k_omega);
    let goal = Isometry3::from_parts(
        Translation3::from(home.translation.vector + d / k_v),
        turn * home.rotation,
    );
    let tunnel = VirtualTunnel::new(
        Point3::from(home.translation.vector),
        Point3::from(goal.translation.vector),
        sizes.eps_s,
        sizes.eps_f,
    )?;
    let in_platform =
        |v: Vector3<f64>| Unit::new_normalize(home.rotation.inverse() * (start.rotation * v));
    let base = AlignmentCone::new(home.rotation, goal.rotation, sizes.alpha)?;
    let cone = AlignmentCone {
        tool_axis: in_platform(Vector3::z()),
        ..base
    };
    let axle = AlignmentCone {
        tool_axis: in_platform(Vector3::y()),
        ..base
    };
    let limits = WorkspaceLimits::reference();
    for k in 0..=20 {
        let s = f64::from(k) / 20.0;
        let pose = Isometry3::from_parts(
            Translation3::from(home.translation.vector.lerp(&goal.translation.vector, s)),
            home.rotation.slerp(&goal.rotation, s),
        );
        if !rig.geometry().in_workspace(&pose, &limits) {
            return Err(invalid(
                "approach",
                format!(
                    "the mapped approach (saw from {:?} to {:?}, {:.1}° of rotation, start \
                     rpy {:?}) leaves the hand controller's workspace at {s:.2} of the way",
                    p0.as_slice(),
                    p_goal.as_slice(),
                    delta.angle().to_degrees(),
                    start.rotation.euler_angles()
                ),
            ));
        }
    }
    Ok(ApproachSpec {
        fixture: SawApproachFixture { tunnel, cone, axle },
        goal,
        world_from_saw_start: start,
        world_from_saw_goal,
        k_v,
        k_omega,
    })
}

/// The approaching operator's script (on top of the simulated operator's
/// own tremor and bias).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ApproachParams {
    /// Duration, s.
    pub seconds: f64,
    /// Push towards the goal, N (faded in the last 2 mm).
    pub push: f64,
    /// Torque towards the goal orientation, N·m (faded in the last 3°).
    pub turn: f64,
    /// A steady sideways push normal to the tunnel's axis, N.
    pub lateral: f64,
    /// The guidance's wall margin, m: how far inside the walls the
    /// guidance keeps the tool (the transmission's lag and the tremor
    /// must not carry it through).
    pub wall_margin: f64,
}

impl Default for ApproachParams {
    /// 5 s, 0.8 N, 0.1 N·m, 0.3 N sideways; walls kept 0.1 mm away.
    fn default() -> Self {
        Self {
            seconds: 5.0,
            push: 0.8,
            turn: 0.1,
            lateral: 0.3,
            wall_margin: 1e-4,
        }
    }
}

/// One tick of an approach.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ApproachSample {
    /// Time since the approach began, s.
    pub t: f64,
    /// The tool point (truth, hand-controller base frame).
    pub point: Point3<f64>,
    /// The tool axis's angle from the cone's axis at its progress, rad.
    pub cone_deviation: f64,
}

/// An approach's figures, against ground truth.
#[derive(Debug, Clone, PartialEq)]
pub struct ApproachRun {
    /// Whether the fixture guided it (else free mode).
    pub guided: bool,
    /// Per tick.
    pub samples: Vec<ApproachSample>,
    /// Distance from p_f at the end, m.
    pub final_pos_err: f64,
    /// The larger angle of the tool's approach axis and axle from the
    /// goal's (the cone axes at t = 1) at the end, rad.
    pub final_ang_err: f64,
    /// The platform's rotation from the goal orientation at the end, rad.
    pub final_rotation_err: f64,
    /// First time within ε_f of p_f and α of the goal axis, s.
    pub reached_after: Option<f64>,
    /// Path length of the tool point, m.
    pub path_length: f64,
    /// Ticks outside the tunnel (truth).
    pub tunnel_violations: usize,
    /// Ticks outside the cone (truth).
    pub cone_violations: usize,
    /// Deepest excursion through the tunnel wall, m (≤ 0: never).
    pub max_penetration: f64,
    /// Largest excess over the cone angle, rad (≤ 0: never).
    pub max_cone_excess: f64,
    /// The slip heuristic over the run (checked: never above the limit).
    pub slip: SlipTally,
}

impl ApproachRun {
    /// Ticks outside the tunnel or the cone.
    #[must_use]
    pub const fn fixture_violations(&self) -> usize {
        self.tunnel_violations + self.cone_violations
    }
}

/// The operator's intent at `x`: push towards the goal, turn towards its
/// orientation, and a steady sideways push.
fn approach_intent(
    x: &Isometry3<f64>,
    goal: &Isometry3<f64>,
    lateral: &Vector3<f64>,
    params: &ApproachParams,
) -> OperatorIntent {
    let d = goal.translation.vector - x.translation.vector;
    let dist = d.norm();
    let f = if dist > 1e-9 {
        d / dist * (params.push * (dist / 0.002).min(1.0))
    } else {
        Vector3::zeros()
    };
    let e = (goal.rotation * x.rotation.inverse()).scaled_axis();
    let angle = e.norm();
    let tq = if angle > 1e-9 {
        e / angle * (params.turn * (angle / 3f64.to_radians()).min(1.0))
    } else {
        Vector3::zeros()
    };
    OperatorIntent::Push(Wrench::from_parts(f + lateral * params.lateral, tq))
}

/// The approach of `spec` by the scripted operator, guided by its fixture
/// (rotation free: no surface) or in free mode.
///
/// # Errors
/// A failed tick, a refused fixture.
pub fn approach(
    rig: &mut CobotRig,
    spec: &ApproachSpec,
    params: &ApproachParams,
    guided: bool,
) -> Result<ApproachRun, TelecollabError> {
    let _ = rig.take_slip();
    let fixture = spec.fixture;
    let fixtures: [&dyn Fixture; 1] = [&fixture];
    let guidance = Guidance {
        surface: None,
        fixtures: &fixtures,
        config: GuidanceConfig {
            wall_margin: params.wall_margin,
            ..GuidanceConfig::default()
        },
    };
    let g = guided.then_some(&guidance);
    let recorded = crate::replay::RecordedGuidance {
        sphere: None,
        saw: Some(fixture),
        config: guidance.config,
    };
    rig.start_tape(guided.then_some(&recorded))?;
    let axis = fixture.tunnel.axis();
    let seed = if axis.normalize().z.abs() < 0.9 {
        Vector3::z()
    } else {
        Vector3::x()
    };
    let lateral = axis.cross(&seed).normalize();
    rig.settle(100, g)?;
    let t0 = rig.now();
    let ticks = (params.seconds / DT.as_secs_f64()).round() as usize;
    let goal_axes = [fixture.cone.axis(1.0)?, fixture.axle.axis(1.0)?];
    let mut samples = Vec::with_capacity(ticks);
    let mut prev = rig.truth()?.translation.vector;
    let (mut path, mut tv, mut cv) = (0.0, 0, 0);
    let (mut max_pen, mut max_cone) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
    let mut reached = None;
    let angle_to_goal = |x: &Isometry3<f64>| {
        let mut worst = 0.0_f64;
        for (c, a) in fixture.cones().into_iter().zip(&goal_axes) {
            let z = x.rotation * c.tool_axis;
            worst = worst.max(z.cross(a).norm().atan2(z.dot(a)));
        }
        worst
    };
    for _ in 0..ticks {
        let x = rig.truth()?;
        rig.handle()
            .sim()
            .set_operator_intent(approach_intent(&x, &spec.goal, &lateral, params));
        rig.tick(g)?;
        let x = rig.truth()?;
        let p = x.translation.vector;
        let s = fixture.tunnel.state(&x)?;
        let dev = fixture.deviation(&x)?;
        max_pen = max_pen.max(s.penetration);
        max_cone = max_cone.max(dev - fixture.cone.alpha);
        tv += usize::from(s.penetration > 0.0);
        cv += usize::from(dev > fixture.cone.alpha);
        path += (p - prev).norm();
        prev = p;
        let t = rig.now() - t0;
        if reached.is_none()
            && (p - fixture.tunnel.p_f.coords).norm() <= fixture.tunnel.eps_f
            && angle_to_goal(&x) <= fixture.cone.alpha
        {
            reached = Some(t);
        }
        samples.push(ApproachSample {
            t,
            point: Point3::from(p),
            cone_deviation: dev,
        });
    }
    let x = rig.truth()?;
    let slip = rig.take_slip();
    slip.check()?;
    Ok(ApproachRun {
        slip,
        guided,
        samples,
        final_pos_err: (x.translation.vector - fixture.tunnel.p_f.coords).norm(),
        final_ang_err: angle_to_goal(&x),
        final_rotation_err: x.rotation.angle_to(&spec.goal.rotation),
        reached_after: reached,
        path_length: path,
        tunnel_violations: tv,
        cone_violations: cv,
        max_penetration: max_pen,
        max_cone_excess: max_cone,
    })
}

// ---------------------------------------------------------------------------
// Teleoperation: the hand controller drives the arm's saw.
// ---------------------------------------------------------------------------

/// The reference arm's joints.
const ARM_DOF: usize = 6;

/// The hand controller renders the saw's cones at this fraction of
/// `α/k_Ω`: the rotation scaling `(D·E)^k ≠ D^k·E^k` makes a deviation `E`
/// off the cone's axis path grow by a little more than `k_Ω` on the saw
/// (measured: 0.77° over a 16.5° cone with the full `α/k_Ω`).
pub const ARM_CONE_MARGIN: f64 = 0.9;

/// The saw's approach in the arm's base frame, and its image on the hand
/// controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmApproachSpec {
    /// The fixture in the arm's space: the saw's tunnel from its start to
    /// the cut station (radii `k_v·ε`) and its cones (`k_Ω·α`), arm base
    /// frame.
    pub arm_fixture: SawApproachFixture,
    /// The fixture mapped into the cobot's space by [`TeleopMap`]: what the
    /// operator feels.
    pub cobot_fixture: SawApproachFixture,
    /// The platform's goal pose (the saw's goal mapped).
    pub cobot_goal: Isometry3<f64>,
    /// The map hand controller → arm.
    pub map: TeleopMap,
    /// The engagement poses the fixture was mapped with (cobot home, saw
    /// start).
    pub anchor: Anchor,
    /// The arm's base in the world (from the joints and the saw's pose).
    pub world_from_arm_base: Isometry3<f64>,
    /// The saw's goal, arm base frame.
    pub base_from_saw_goal: Isometry3<f64>,
}

/// The hand controller's rig with the arm it teleoperates.
pub struct TeleopRig {
    cobot: CobotRig,
    arm: SimArm,
    arm_name: String,
    chain: hotcell_kinematics::chain::SerialChain,
    limits: Vec<hotcell_hal::servo::JointLimits>,
}

impl core::fmt::Debug for TeleopRig {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("TeleopRig")
            .field("cobot", &self.cobot)
            .field("arm", &self.arm_name)
            .finish_non_exhaustive()
    }
}

impl TeleopRig {
    /// The [`CobotRig`] of `config` and its arm named `arm`, enabled.
    ///
    /// # Errors
    /// As [`CobotRig::new`]; [`TelecollabError::Sim`] for no such arm or a
    /// refused enable.
    pub fn new(config: &CellConfig, arm: &str) -> Result<Self, TelecollabError> {
        let cobot = CobotRig::new(config)?;
        let mut dev = cobot.handle().sim().arm(arm)?;
        dev.enable()?;
        let chain = dev.model().clone();
        let limits = dev.joint_limits();
        Ok(Self {
            cobot,
            arm: dev,
            arm_name: arm.to_owned(),
            chain,
            limits,
        })
    }

    /// Records the teleoperation (cobot and arm controllers) as tape run
    /// `name`, as [`CobotRig::record`].
    ///
    /// # Errors
    /// As [`CobotRig::record`].
    pub fn record(
        &mut self,
        tape: &hotcell_runtime::replay::Tape,
        name: &str,
        config: (&str, &str, u64),
    ) -> Result<(), hotcell_runtime::replay::TapeError> {
        self.cobot.record(tape, name, config)
    }

    /// Begins the recording asked for by [`Self::record`] (if any) of the
    /// teleoperation loop `config` anchored at `anchor`, guided by
    /// `guidance` (`None`: free mode).
    fn start_tape(
        &mut self,
        guidance: Option<&crate::replay::RecordedGuidance>,
        config: &TeleopConfig,
        anchor: &Anchor,
    ) -> Result<(), TelecollabError> {
        let c = &mut self.cobot;
        let Some(p) = c.pending.take() else {
            return Ok(());
        };
        c.tape = Some(
            crate::replay::CobotTape::begin_teleop(
                &p.tape,
                &p.name,
                (&p.config_text, &p.config_file, p.seed),
                DT,
                guidance,
                crate::replay::TeleopArm {
                    config,
                    anchor,
                    chain: &self.chain,
                    arm: &self.arm,
                },
                &c.wheels,
                &c.cylinder,
                &c.sensor,
            )
            .map_err(|e| recording_error(&e))?,
        );
        Ok(())
    }

    /// The hand controller's rig.
    #[must_use]
    pub const fn cobot(&self) -> &CobotRig {
        &self.cobot
    }

    /// Ground truth `arm_base_from_tool` given the arm's base.
    fn saw_truth(&self, spec: &ArmApproachSpec) -> Result<Isometry3<f64>, TelecollabError> {
        let w = self.cobot.handle().sim().arm_tool_pose(&self.arm_name)?;
        Ok(spec.world_from_arm_base.inverse() * w)
    }
}

/// The saw's approach to the cut station on the pipe named `pipe`, built
/// in the arm's space and mapped onto the hand controller.
///
/// Ground truth for now (as [`approach_from_pipe`]). The goal puts the
/// blade rim on the pipe at the saw's station along it, `angle_from_top`
/// from the top of the pipe towards the arm (where the teleautonomous cut
/// starts: the top itself is beyond the arm's reach with the saw pointing
/// down), the approach axis (tool z) along the inward normal, the axle
/// (tool y) along the pipe's axis with the sign nearest the start. The
/// tunnel runs from the saw's start to that goal with radii `k_v·ε`
/// (`k_v` = its length over `sizes.length`), the cones about the approach
/// axis and the axle with `α·k_Ω` (`k_Ω = max(1, turn/sizes.max_turn)`),
/// both mapped into the cobot's space by a [`TeleopMap`] whose cobot base
/// frame is aligned with the world, anchored at (cobot home, saw start).
///
/// # Errors
/// [`TelecollabError::Missing`] for no such cylinder,
/// [`TelecollabError::Invalid`] for a saw inside the pipe, an arm base on
/// the pipe's axis, or a mapped approach outside the hand controller's
/// workspace; a refused map or fixture.
pub fn arm_approach_from_pipe(
    rig: &mut TeleopRig,
    pipe: &str,
    sizes: &ApproachSizes,
    angle_from_top: f64,
) -> Result<ArmApproachSpec, TelecollabError> {
    let (world_from_pipe, radius) = rig
        .cobot
        .handle()
        .sim()
        .with_scene(|s| {
            s.primitive(pipe).and_then(|p| match p.shape {
                Shape::Cylinder { radius, .. } => Some((p.world_from_shape, radius)),
                _ => None,
            })
        })
        .ok_or(TelecollabError::Missing {
            what: "pipe (a cylinder of the scene)",
        })?;
    if !(sizes.max_turn.is_finite() && sizes.max_turn > 0.0) {
        return Err(invalid("approach max_turn", "must be finite and > 0"));
    }
    if !angle_from_top.is_finite() {
        return Err(invalid("approach angle_from_top", "must be finite"));
    }
    let mut js = [hotcell_hal::servo::JointState {
        stamp: hotcell_hal::Timestamp::from_nanos(0),
        position: 0.0,
        velocity: 0.0,
        effort: 0.0,
    }; ARM_DOF];
    rig.arm.joint_states(&mut js)?;
    let q: Vec<f64> = js.iter().map(|s| s.position).collect();
    let base_from_tool = rig
        .chain
        .forward(&q)
        .map_err(|e| invalid("arm model", e.to_string()))?;
    let world_start = rig.cobot.handle().sim().arm_tool_pose(&rig.arm_name)?;
    let world_from_arm_base = world_start * base_from_tool.inverse();
    let base_from_world = world_from_arm_base.inverse();
    // The cut station, world frame.
    let axis = world_from_pipe.rotation * Vector3::z();
    let c = world_from_pipe.translation.vector;
    let p0 = world_start.translation.vector;
    let along = axis * (p0 - c).dot(&axis);
    let dist = (p0 - c - along).norm();
    if dist <= radius + rig.cobot.blade_radius {
        return Err(invalid(
            "approach",
            format!("the saw is {dist:.3} m from the pipe's axis: not outside the pipe"),
        ));
    }
    let up = Vector3::z();
    let to_arm = {
        let r = world_from_arm_base.translation.vector - c;
        let r = r - axis * r.dot(&axis) - up * r.dot(&up);
        r.try_normalize(1e-9)
            .ok_or_else(|| invalid("approach", "the arm stands on the pipe's axis"))?
    };
    let n = up * angle_from_top.cos() + to_arm * angle_from_top.sin();
    let p_goal = c + along + n * (radius + rig.cobot.blade_radius);
    let z = -n;
    let y0 = world_start.rotation * Vector3::y();
    let y = if axis.dot(&y0) >= 0.0 { axis } else { -axis };
    let x = y.cross(&z);
    let r_goal =
        UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_basis_unchecked(&[
            x, y, z,
        ]));
    let start = base_from_world * world_start;
    let goal = base_from_world * Isometry3::from_parts(Translation3::from(p_goal), r_goal);
    let k_v = (goal.translation.vector - start.translation.vector).norm() / sizes.length;
    if !(k_v.is_finite() && k_v > 0.0) {
        return Err(invalid("approach", "the saw is already at the goal"));
    }
    let turn = goal.rotation.angle_to(&start.rotation);
    let k_omega = (turn / sizes.max_turn).max(1.0);
    let map = TeleopMap::try_new(k_v, k_omega, base_from_world)?;
    let anchor = Anchor {
        cobot: *rig.cobot.home(),
        arm: start,
    };
    let tunnel = VirtualTunnel::new(
        Point3::from(start.translation.vector),
        Point3::from(goal.translation.vector),
        sizes.eps_s * k_v,
        sizes.eps_f * k_v,
    )?;
    let base = AlignmentCone::new(start.rotation, goal.rotation, sizes.alpha * k_omega)?;
    let arm_fixture = SawApproachFixture {
        tunnel,
        cone: base,
        axle: AlignmentCone {
            tool_axis: Vector3::y_axis(),
            ..base
        },
    };
    // The cones render tightened by ARM_CONE_MARGIN: α/k_Ω is exact only to
    // first order away from the cone's axis path (see `teleop`).
    let tight = |c: &AlignmentCone| -> Result<AlignmentCone, TelecollabError> {
        let m = map.cone_to_cobot(&anchor, c)?;
        Ok(AlignmentCone {
            alpha: m.alpha * ARM_CONE_MARGIN,
            ..m
        })
    };
    let cobot_fixture = SawApproachFixture {
        tunnel: map.tunnel_to_cobot(&anchor, &arm_fixture.tunnel)?,
        cone: tight(&arm_fixture.cone)?,
        axle: tight(&arm_fixture.axle)?,
    };
    let cobot_goal = map.pose_to_cobot(&anchor, &goal);
    let home = anchor.cobot;
    let limits = WorkspaceLimits::reference();
    for k in 0..=20 {
        let s = f64::from(k) / 20.0;
        let pose = Isometry3::from_parts(
            Translation3::from(
                home.translation
                    .vector
                    .lerp(&cobot_goal.translation.vector, s),
            ),
            home.rotation.slerp(&cobot_goal.rotation, s),
        );
        if !rig.cobot.geometry().in_workspace(&pose, &limits) {
            return Err(invalid(
                "approach",
                format!(
                    "the mapped approach leaves the hand controller's workspace at {s:.2} of \
                     the way"
                ),
            ));
        }
    }
    Ok(ArmApproachSpec {
        arm_fixture,
        cobot_fixture,
        cobot_goal,
        map,
        anchor,
        world_from_arm_base,
        base_from_saw_goal: goal,
    })
}

/// A teleoperated approach's figures, in the arm's space against ground
/// truth (the simulated arm's tool pose).
#[derive(Debug, Clone, PartialEq)]
pub struct ArmTeleopRun {
    /// Whether the fixture guided it (else free mode).
    pub guided: bool,
    /// The saw's distance from p_f at the end, m.
    pub final_pos_err: f64,
    /// The larger angle of the saw's approach axis and axle from the
    /// goal's at the end, rad.
    pub final_ang_err: f64,
    /// First time within ε_f (arm space) of p_f and α (arm space) of the
    /// goal axes, s.
    pub reached_after: Option<f64>,
    /// The saw's path length, m.
    pub path_length: f64,
    /// Ticks the saw was outside its tunnel.
    pub tunnel_violations: usize,
    /// Ticks the saw was outside its cones.
    pub cone_violations: usize,
    /// Deepest excursion of the saw through its tunnel wall, m (≤ 0:
    /// never).
    pub max_penetration: f64,
    /// Largest excess of the saw over its cone angle, rad (≤ 0: never).
    pub max_cone_excess: f64,
    /// Mean outward force of the operator along the tunnel wall's normal
    /// over the ticks the wall held (guided: a wall row active; free mode:
    /// the handle outside the tunnel), N.
    pub felt_normal_force_mean: f64,
    /// The ticks counted in [`Self::felt_normal_force_mean`].
    pub felt_ticks: usize,
    /// Largest distance of the saw from the cobot's mapped pose, m (the
    /// arm's tracking).
    pub tracking_err_max: f64,
    /// Largest joint speed commanded as a fraction of its limit.
    pub joint_speed_max_fraction: f64,
    /// The saw's path, arm base frame, every 10 ms.
    pub path: Vec<Point3<f64>>,
    /// The cobot's slip heuristic over the run (checked: never above the
    /// limit).
    pub slip: SlipTally,
}

impl ArmTeleopRun {
    /// Ticks outside the tunnel or the cones.
    #[must_use]
    pub const fn fixture_violations(&self) -> usize {
        self.tunnel_violations + self.cone_violations
    }
}

/// The larger angle of the fixture's two tool axes (approach axis, axle)
/// at `x` from their goal directions.
fn angle_to_goal_axes(
    fixture: &SawApproachFixture,
    x: &Isometry3<f64>,
) -> Result<f64, GuidanceError> {
    let mut worst = 0.0_f64;
    for c in fixture.cones() {
        let a = c.axis(1.0)?;
        let z = x.rotation * c.tool_axis;
        worst = worst.max(z.cross(&a).norm().atan2(z.dot(&a)));
    }
    Ok(worst)
}

/// The operator of [`approach`] pushing the handle, the hand controller
/// driving the simulated arm through [`TeleopController`]: guided by the
/// mapped fixture, or in free mode. The saw is measured against its own
/// tunnel and cones in the arm's space.
///
/// # Errors
/// A failed tick (cobot or arm), a refused fixture.
#[allow(clippy::too_many_lines)]
pub fn arm_teleop_approach(
    rig: &mut TeleopRig,
    spec: &ArmApproachSpec,
    params: &ApproachParams,
    guided: bool,
) -> Result<ArmTeleopRun, TelecollabError> {
    let _ = rig.cobot.take_slip();
    let fixture = spec.cobot_fixture;
    let fixtures: [&dyn Fixture; 1] = [&fixture];
    let guidance = Guidance {
        surface: None,
        fixtures: &fixtures,
        config: GuidanceConfig {
            wall_margin: params.wall_margin,
            ..GuidanceConfig::default()
        },
    };
    let g = guided.then_some(&guidance);
    let teleop_config = TeleopConfig {
        map: spec.map,
        rate: RateConfig {
            max_linear: 0.6,
            max_angular: 2.0,
            ..RateConfig::default()
        },
        position_gain: 10.0,
    };
    let mut teleop = TeleopController::<ARM_DOF>::try_new(teleop_config, &rig.chain, &rig.limits)?;
    teleop.set_anchor(spec.anchor);
    let recorded = crate::replay::RecordedGuidance {
        sphere: None,
        saw: Some(fixture),
        config: guidance.config,
    };
    rig.start_tape(guided.then_some(&recorded), &teleop_config, &spec.anchor)?;
    let axis = fixture.tunnel.axis();
    let seed = if axis.normalize().z.abs() < 0.9 {
        Vector3::z()
    } else {
        Vector3::x()
    };
    let lateral = axis.cross(&seed).normalize();
    let cobot_goal = spec.cobot_goal;
    let arm_fx = spec.arm_fixture;
    let ticks = (params.seconds / DT.as_secs_f64()).round() as usize;
    let t0 = rig.cobot.now();
    let mut prev = rig.saw_truth(spec)?.translation.vector;
    let (mut path_len, mut tv, mut cv, mut felt_n, mut felt_sum) = (0.0, 0, 0, 0usize, 0.0);
    let (mut max_pen, mut max_cone, mut track, mut speed) =
        (f64::NEG_INFINITY, f64::NEG_INFINITY, 0.0_f64, 0.0_f64);
    let mut reached = None;
    let mut path = Vec::with_capacity(ticks / 10 + 1);
    let vmax: Vec<f64> = rig.limits.iter().map(|l| l.max_velocity).collect();
    for k in 0..ticks {
        let x = rig.cobot.truth()?;
        rig.cobot.handle.sim().set_operator_intent(approach_intent(
            &x,
            &cobot_goal,
            &lateral,
            params,
        ));
        let c = &mut rig.cobot;
        let r = match &c.tape {
            Some(t) => t.tick_teleop(
                &mut teleop,
                &mut c.ctl,
                &mut c.wheels,
                &mut c.cylinder,
                &mut c.sensor,
                &mut rig.arm,
                DT,
                g,
                c.handle.sim().now(),
            ),
            None => teleop.tick(
                &mut c.ctl,
                &mut c.wheels,
                &mut c.cylinder,
                &mut c.sensor,
                &mut rig.arm,
                DT,
                g,
            ),
        };
        c.handle.sim().step(DT);
        let r = r?;
        c.slip.record(&r.cobot);
        // The operator's push against the tunnel's wall where it held.
        let s_c = fixture.tunnel.state(&x)?;
        let holding = match r.cobot.guidance {
            Some(gr) => gr.active_walls != 0,
            None => s_c.penetration > 0.0,
        };
        if holding && s_c.offset.norm() > 1e-12 {
            let n = s_c.offset.normalize();
            felt_sum += r.cobot.wrench.fixed_rows::<3>(0).dot(&n).max(0.0);
            felt_n += 1;
        }
        for (v, m) in r.command.qdot.iter().zip(&vmax) {
            speed = speed.max(v.abs() / m);
        }
        let saw = rig.saw_truth(spec)?;
        let p = saw.translation.vector;
        if let Some(t) = r.target {
            track = track.max((t.translation.vector - p).norm());
        }
        let s = arm_fx.tunnel.state(&saw)?;
        let dev = arm_fx.deviation(&saw)?;
        max_pen = max_pen.max(s.penetration);
        max_cone = max_cone.max(dev - arm_fx.cone.alpha);
        tv += usize::from(s.penetration > 0.0);
        cv += usize::from(dev > arm_fx.cone.alpha);
        path_len += (p - prev).norm();
        prev = p;
        if k % 10 == 0 {
            path.push(Point3::from(p));
        }
        if reached.is_none()
            && (p - arm_fx.tunnel.p_f.coords).norm() <= arm_fx.tunnel.eps_f
            && angle_to_goal_axes(&arm_fx, &saw)? <= arm_fx.cone.alpha
        {
            reached = Some(rig.cobot.now() - t0);
        }
    }
    let saw = rig.saw_truth(spec)?;
    let slip = rig.cobot.take_slip();
    slip.check()?;
    Ok(ArmTeleopRun {
        slip,
        guided,
        final_pos_err: (saw.translation.vector - arm_fx.tunnel.p_f.coords).norm(),
        final_ang_err: angle_to_goal_axes(&arm_fx, &saw)?,
        reached_after: reached,
        path_length: path_len,
        tunnel_violations: tv,
        cone_violations: cv,
        max_penetration: max_pen,
        max_cone_excess: max_cone,
        felt_normal_force_mean: if felt_n > 0 {
            felt_sum / felt_n as f64
        } else {
            0.0
        },
        felt_ticks: felt_n,
        tracking_err_max: track,
        joint_speed_max_fraction: speed,
        path,
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::cobot_controller;
    use crate::config;

    const REAL_CELL: &str = include_str!("../config/example-real-cell.toml");
    const REAL_BACKEND: &str = r#"backend = { kind = "canopen", interface = "can-cobot""#;

    /// The real cell's cobot (CiA 402 drives over CANopen) has the same
    /// controller as the same cobot simulated: geometry, transmission,
    /// admittance, staleness and home all come from `[cobot]`.
    #[test]
    fn the_controller_of_a_real_cobot_is_its_simulated_twins() {
        let real = config::parse(REAL_CELL, "config/example-real-cell.toml").unwrap();
        let line = REAL_CELL
            .lines()
            .find(|l| l.starts_with(REAL_BACKEND))
            .unwrap();
        let sim_text = REAL_CELL.replace(
            line,
            r#"backend = { kind = "sim", cylinder_radius = 0.02 }"#,
        );
        let sim = config::parse(&sim_text, "sim.toml").unwrap();
        let (r, r_home) = cobot_controller(&real).unwrap();
        let (s, s_home) = cobot_controller(&sim).unwrap();
        assert_eq!(r.cvt.cylinder_radius, 0.02);
        // monitor max_age 0.005 s at a 1 ms physics step.
        assert_eq!(r.max_stale_ticks, 5);
        assert_eq!(r, s);
        assert_eq!(r_home, s_home);
        // Another radius on the real backend is the controller's.
        let wider = config::parse(
            &REAL_CELL.replace("cylinder_radius = 0.02, eds", "cylinder_radius = 0.03, eds"),
            "wider.toml",
        )
        .unwrap();
        assert_eq!(
            cobot_controller(&wider).unwrap().0.cvt.cylinder_radius,
            0.03
        );
    }

    /// The handle sensor's `monitor.max_age` in control periods is the
    /// controller's staleness bound.
    #[test]
    fn the_staleness_bound_is_the_handle_monitors_max_age() {
        let text = REAL_CELL.replace(
            "name = \"cobot-handle-ft\"\nmeasures = \"cobot-handle\"\nmonitor = { max_age = 0.005,",
            "name = \"cobot-handle-ft\"\nmeasures = \"cobot-handle\"\nmonitor = { max_age = 0.05,",
        );
        assert_ne!(text, REAL_CELL);
        let c = config::parse(&text, "slow.toml").unwrap();
        assert_eq!(cobot_controller(&c).unwrap().0.max_stale_ticks, 50);
    }
}
