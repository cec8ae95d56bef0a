//! The cobotic hand controller's control loop (telecollaboration, free
//! mode): the operator's wrench on the handle, through an admittance
//! model, becomes a desired platform twist; the steering solve turns it
//! into six steering angles and a power-cylinder speed.
//!
//! - [`admittance`]: the free-mode mass–damper [`admittance::Admittance`];
//! - [`steering`]: the steered-wheel (CVT) solve [`steering::CvtSolver`];
//! - [`CobotController`]: one tick reads the handle sensor, the wheels and
//!   the cylinder, estimates the pose, runs both, and commands the devices;
//! - **virtual-surface mode and virtual fixtures**
//!   ([`CobotController::tick_guided`] with a [`Guidance`]): between the
//!   admittance and the steering solve, the twist is projected onto the
//!   tangent space of a [`surface::VirtualSurface`] (1 to 5 dimensions),
//!   with a small drift correction back onto it, and kept inside the walls
//!   of [`fixtures::Fixture`]s ([`fixtures::VirtualTunnel`],
//!   [`fixtures::AlignmentCone`]); see [`guidance`] for the projection.
//!   The steering solve then realises only that twist: motion normal to
//!   the surface is prevented by the wheels' rolling constraint, not by
//!   actuator torque. The constrained intent is written back into the
//!   admittance (a mass–damper living on the surface), and with no intent
//!   the guidance asks for nothing (the wheels lock; the cobot never moves
//!   by itself).
//! - [`master::CobotMaster`]: the cobot in free mode read as a 6-DOF
//!   master input device (an `OperatorInput`): each read is one tick, and
//!   the handle's velocity is the master command (velocity mapping, see
//!   [`master`]).
//!
//! # Pose estimate
//!
//! The controller does not measure the actuators: it integrates the leg
//! rates the transmission implies, `q̇_i = −r·tan(φ_i)·ω`, from the
//! *measured* steering angles and cylinder speed (trapezoidal rule between
//! ticks), and solves the platform's forward kinematics
//! ([`PlatformGeometry::forward`], Newton from the previous pose) for
//! `base_from_platform`. This assumes the wheels do not slip and the
//! controller ticks every `dt`; the estimate drifts slowly and must be
//! re-referenced ([`CobotController::reset`]) after any fault. Designs with
//! leg encoders would replace the integration by the readings.
//!
//! # Faults
//!
//! On any error — a device error, a NaN or implausible reading, a
//! saturated or stale handle sensor, a lost pose estimate — the tick
//! commands the safe state before returning: every wheel to φ = 0
//! (outright, best effort on every wheel even when some fail; the servos
//! slew at their own rate) and then the cylinder to 0 (a wheel that faulted
//! while steered holds its angle, so the cylinder must not keep driving
//! it). Errors of the wheels, the cylinder or the pose estimate also
//! **latch** the controller ([`CobotError::latches`]): later ticks only
//! re-command the safe state and return [`CobotError::Latched`] until
//! [`CobotController::reset`] re-references the pose. Sensor errors do not
//! latch: the model is brought to rest and the next good sample resumes
//! from rest.

pub mod admittance;
pub mod fixtures;
pub mod guidance;
pub mod master;
pub mod steering;
pub mod surface;
pub mod teleop;

use core::time::Duration;

use hotcell_hal::cylinder::PowerCylinder;
use hotcell_hal::force::{ForceSensor, Wrench};
use hotcell_hal::wheel::SteeredWheel;
use hotcell_hal::{Error as HalError, ErrorKind};
use hotcell_kinematics::platform::{LEG_COUNT, PlatformGeometry};
use nalgebra::{Isometry3, Vector6};

use admittance::{Admittance, AdmittanceConfig, AdmittanceError};
use fixtures::Fixture;
use guidance::{ConstraintRows, GuidanceConfig, GuidanceError, project_twist};
use steering::{CvtConfig, CvtSolver, CvtState, SlipReport, SolveError, SteeringCommand};
use surface::VirtualSurface;

/// A boxed device error, kept as the source of a [`CobotError`].
pub type BoxError = Box<dyn core::error::Error + Send + Sync + 'static>;

/// A configuration value was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("invalid configuration: {field} {reason}")]
pub struct ConfigError {
    /// The offending field.
    pub field: &'static str,
    /// What is wrong with it.
    pub reason: &'static str,
}

impl ConfigError {
    /// An error for `field`.
    #[must_use]
    pub const fn new(field: &'static str, reason: &'static str) -> Self {
        Self { field, reason }
    }
}

/// Why a tick failed. Every error has a portable [`ErrorKind`]
/// ([`CobotError::kind`]); device errors keep their source.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CobotError {
    /// A steered wheel's call failed.
    #[error("steered wheel {index}: {kind}")]
    Wheel {
        /// The leg.
        index: usize,
        /// The device error's kind.
        kind: ErrorKind,
        /// The device error.
        #[source]
        source: BoxError,
    },
    /// The power cylinder's call failed.
    #[error("power cylinder: {kind}")]
    Cylinder {
        /// The device error's kind.
        kind: ErrorKind,
        /// The device error.
        #[source]
        source: BoxError,
    },
    /// The handle force sensor's read failed (stale samples from a
    /// monitored sensor arrive here with [`ErrorKind::Stale`]).
    #[error("handle force sensor: {kind}")]
    Sensor {
        /// The device error's kind.
        kind: ErrorKind,
        /// The device error.
        #[source]
        source: BoxError,
    },
    /// The handle sensor returned NaN/∞.
    #[error("handle force sensor returned a non-finite wrench")]
    NonFiniteWrench,
    /// The handle sensor is saturated: its wrench is only a lower bound.
    #[error("handle force sensor is saturated")]
    SensorSaturated,
    /// The handle sensor produced no new sample for too many ticks.
    #[error("handle force sensor: no new sample for {ticks} ticks")]
    StaleSensor {
        /// Consecutive ticks with the same sample.
        ticks: u32,
    },
    /// A wheel or the cylinder returned an implausible reading.
    #[error("implausible feedback: {what}")]
    InvalidFeedback {
        /// Which reading.
        what: &'static str,
    },
    /// The forward kinematics lost the pose estimate.
    #[error("pose estimate lost")]
    PoseEstimate(#[source] hotcell_kinematics::Error),
    /// The steering solve refused its input.
    #[error("steering solve")]
    Solve(#[from] SolveError),
    /// The tick period was zero or not representable.
    #[error("invalid tick period {dt:?}")]
    InvalidPeriod {
        /// The period.
        dt: Duration,
    },
    /// The controller's configuration was refused.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The virtual surface or a fixture refused the pose or its
    /// parameters.
    #[error("guidance")]
    Guidance(#[from] GuidanceError),
    /// An earlier error latched the controller; it holds the safe state
    /// until [`CobotController::reset`].
    #[error("latched after a {kind} error; reset required")]
    Latched {
        /// The kind of the error that latched it.
        kind: ErrorKind,
    },
}

impl CobotError {
    /// The portable classification.
    #[must_use]
    pub fn kind(&self) -> ErrorKind {
        match self {
            Self::Wheel { kind, .. }
            | Self::Cylinder { kind, .. }
            | Self::Sensor { kind, .. }
            | Self::Latched { kind } => *kind,
            Self::NonFiniteWrench | Self::SensorSaturated | Self::InvalidFeedback { .. } => {
                ErrorKind::InvalidData
            }
            Self::StaleSensor { .. } => ErrorKind::Stale,
            Self::Solve(SolveError::NonFinite { .. } | SolveError::ImplausibleSteering { .. }) => {
                ErrorKind::InvalidData
            }
            Self::InvalidPeriod { .. }
            | Self::Config(_)
            | Self::Solve(SolveError::InvalidPeriod { .. }) => ErrorKind::InvalidCommand,
            Self::Guidance(GuidanceError::NonFinite { .. }) => ErrorKind::InvalidData,
            Self::Guidance(
                GuidanceError::InvalidParameter { .. } | GuidanceError::Dimension { .. },
            ) => ErrorKind::InvalidCommand,
            Self::PoseEstimate(_) | Self::Solve(_) | Self::Guidance(_) => ErrorKind::Other,
        }
    }

    /// Whether the error latches the controller until
    /// [`CobotController::reset`]: anything from the wheels, the cylinder or
    /// the pose estimate (the estimate cannot be trusted after it).
    #[must_use]
    pub const fn latches(&self) -> bool {
        matches!(
            self,
            Self::Wheel { .. }
                | Self::Cylinder { .. }
                | Self::InvalidFeedback { .. }
                | Self::PoseEstimate(_)
                | Self::Solve(_)
                | Self::Latched { .. }
        )
    }
}

impl HalError for CobotError {
    fn kind(&self) -> ErrorKind {
        Self::kind(self)
    }
}

/// The controller's configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct CobotConfig {
    /// The platform's geometry.
    pub geometry: PlatformGeometry,
    /// The steering solve.
    pub cvt: CvtConfig,
    /// The free-mode admittance.
    pub admittance: AdmittanceConfig,
    /// Consecutive ticks the handle sensor may repeat its sample (same
    /// sequence number) before the tick fails with
    /// [`CobotError::StaleSensor`]; 0 disables the check.
    pub max_stale_ticks: u32,
}

/// What the safe-state commands of the last failed tick achieved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LockOutcome {
    /// Per wheel: whether its φ = 0 command was accepted.
    pub wheels: [bool; LEG_COUNT],
    /// Whether the cylinder's stop command was accepted.
    pub cylinder: bool,
}

/// Constraints for [`CobotController::tick_guided`]: an optional virtual
/// surface (virtual-surface mode; `None` is free mode) and any number of
/// fixtures. Borrowed, so nothing is copied or allocated per tick.
#[derive(Clone, Copy)]
pub struct Guidance<'a> {
    /// The surface the platform is kept on (1 to 5 constraints).
    pub surface: Option<&'a dyn VirtualSurface>,
    /// Unilateral fixtures (at most six wall rows in all).
    pub fixtures: &'a [&'a dyn Fixture],
    /// Metric, correction gains and limits.
    pub config: GuidanceConfig,
}

impl core::fmt::Debug for Guidance<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Guidance")
            .field("surface", &self.surface.map(|s| s.constraint_count()))
            .field("fixtures", &self.fixtures.len())
            .field("config", &self.config)
            .finish()
    }
}

/// What the guidance did in a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuidanceReport {
    /// The surface's constraint values `c(x)` at the estimated pose (the
    /// first `surface_rows` entries).
    pub residual: Vector6<f64>,
    /// The surface's constraint count k.
    pub surface_rows: usize,
    /// Bit i: the fixtures' wall row i was active.
    pub active_walls: u8,
    /// The motion was blocked by dependent constraints.
    pub blocked: bool,
    /// The constrained intent (tangent, no correction).
    pub intent: Vector6<f64>,
}

/// One successful tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickReport {
    /// The pose estimate after this tick's feedback.
    pub base_from_platform: Isometry3<f64>,
    /// The estimated actuator coordinates, m.
    pub legs: Vector6<f64>,
    /// The measured steering angles, rad.
    pub measured_steering: [f64; LEG_COUNT],
    /// The measured cylinder speed, rad/s.
    pub measured_cylinder_velocity: f64,
    /// The operator's wrench `[f; τ]`, base frame, at the platform origin.
    pub wrench: Vector6<f64>,
    /// The admittance's twist before the transmission's limits.
    pub desired_twist: Vector6<f64>,
    /// The twist handed to the steering solve: the desired twist in free
    /// mode, the constrained and corrected one under guidance.
    pub guided_twist: Vector6<f64>,
    /// What the guidance did (`None` in free mode).
    pub guidance: Option<GuidanceReport>,
    /// The slip heuristic applied to the command: each wheel's commanded
    /// lateral force `|f_i| / cos φ_i` (commanded φ_i, leg forces of this
    /// tick's wrench) against the limit, see [`SlipReport`]. `None` when
    /// [`CvtConfig::slip`] is off or the leg forces could not be formed.
    pub slip: Option<SlipReport>,
    /// What was commanded.
    pub command: SteeringCommand,
}

/// The free-mode controller. See the [module docs](self).
#[derive(Debug, Clone)]
pub struct CobotController {
    solver: CvtSolver,
    admittance: Admittance,
    max_stale_ticks: u32,
    base_from_platform: Isometry3<f64>,
    legs: Vector6<f64>,
    leg_rates: Vector6<f64>,
    last_sequence: Option<u64>,
    stale_ticks: u32,
    latched: Option<ErrorKind>,
    lock_outcome: LockOutcome,
}

fn boxed<E: core::error::Error + Send + Sync + 'static>(e: E) -> BoxError {
    Box::new(e)
}

impl CobotController {
    /// A controller at rest with the platform at `base_from_platform`.
    ///
    /// # Errors
    /// [`CobotError::Config`] for a refused configuration,
    /// [`CobotError::PoseEstimate`] when the pose is not reachable.
    pub fn new(
        config: CobotConfig,
        base_from_platform: Isometry3<f64>,
    ) -> Result<Self, CobotError> {
        let legs = config
            .geometry
            .inverse(&base_from_platform)
            .map_err(CobotError::PoseEstimate)?;
        Ok(Self {
            solver: CvtSolver::new(config.cvt, config.geometry)?,
            admittance: Admittance::new(config.admittance)?,
            max_stale_ticks: config.max_stale_ticks,
            base_from_platform,
            legs,
            leg_rates: Vector6::zeros(),
            last_sequence: None,
            stale_ticks: 0,
            latched: None,
            lock_outcome: LockOutcome::default(),
        })
    }

    /// The steering solve.
    #[must_use]
    pub const fn solver(&self) -> &CvtSolver {
        &self.solver
    }

    /// The admittance model.
    #[must_use]
    pub const fn admittance(&self) -> &Admittance {
        &self.admittance
    }

    /// The pose estimate.
    #[must_use]
    pub const fn base_from_platform(&self) -> &Isometry3<f64> {
        &self.base_from_platform
    }

    /// The kind of the error that latched the controller, if any.
    #[must_use]
    pub const fn latched(&self) -> Option<ErrorKind> {
        self.latched
    }

    /// What the safe-state commands of the last failed tick achieved.
    #[must_use]
    pub const fn lock_outcome(&self) -> LockOutcome {
        self.lock_outcome
    }

    /// Clears a latch and re-references the pose estimate (after homing,
    /// or from an external measurement); the model restarts at rest.
    ///
    /// # Errors
    /// [`CobotError::PoseEstimate`] when the pose is not reachable (the
    /// controller stays as it was).
    pub fn reset(&mut self, base_from_platform: Isometry3<f64>) -> Result<(), CobotError> {
        self.legs = self
            .solver
            .geometry()
            .inverse(&base_from_platform)
            .map_err(CobotError::PoseEstimate)?;
        self.base_from_platform = base_from_platform;
        self.leg_rates = Vector6::zeros();
        self.admittance.reset();
        self.last_sequence = None;
        self.stale_ticks = 0;
        self.latched = None;
        Ok(())
    }

    /// One control tick of period `dt`: read, estimate, solve, command.
    ///
    /// # Errors
    /// Any [`CobotError`]; the safe state (every φ = 0, cylinder stopped)
    /// has then been commanded, best effort, on every device (see
    /// [`Self::lock_outcome`]).
    pub fn tick<W, C, F>(
        &mut self,
        wheels: &mut [W; LEG_COUNT],
        cylinder: &mut C,
        sensor: &mut F,
        dt: Duration,
    ) -> Result<TickReport, CobotError>
    where
        W: SteeredWheel,
        C: PowerCylinder,
        F: ForceSensor,
        W::Error: Send + Sync + 'static,
        C::Error: Send + Sync + 'static,
        F::Error: Send + Sync + 'static,
    {
        self.tick_with(wheels, cylinder, sensor, dt, None)
    }

    /// [`Self::tick`] in virtual-surface mode and/or with fixtures: the
    /// admittance twist is constrained by `guidance` (see [`guidance`])
    /// before the steering solve, at the estimated pose.
    ///
    /// # Errors
    /// As [`Self::tick`], and [`CobotError::Guidance`] when the surface or
    /// a fixture refuses the pose or its parameters, or the surface has not
    /// 1 to 5 constraints (the safe state is then commanded; the error does
    /// not latch).
    pub fn tick_guided<W, C, F>(
        &mut self,
        wheels: &mut [W; LEG_COUNT],
        cylinder: &mut C,
        sensor: &mut F,
        dt: Duration,
        guidance: &Guidance<'_>,
    ) -> Result<TickReport, CobotError>
    where
        W: SteeredWheel,
        C: PowerCylinder,
        F: ForceSensor,
        W::Error: Send + Sync + 'static,
        C::Error: Send + Sync + 'static,
        F::Error: Send + Sync + 'static,
    {
        self.tick_with(wheels, cylinder, sensor, dt, Some(guidance))
    }

    fn tick_with<W, C, F>(
        &mut self,
        wheels: &mut [W; LEG_COUNT],
        cylinder: &mut C,
        sensor: &mut F,
        dt: Duration,
        guidance: Option<&Guidance<'_>>,
    ) -> Result<TickReport, CobotError>
    where
        W: SteeredWheel,
        C: PowerCylinder,
        F: ForceSensor,
        W::Error: Send + Sync + 'static,
        C::Error: Send + Sync + 'static,
        F::Error: Send + Sync + 'static,
    {
        match self.run(wheels, cylinder, sensor, dt, guidance) {
            Ok(report) => Ok(report),
            Err(e) => {
                self.safe_state(wheels, cylinder);
                if e.latches() {
                    self.latched.get_or_insert(e.kind());
                }
                Err(e)
            }
        }
    }

    /// Every wheel to φ = 0 (each tried whatever the others do), then the
    /// cylinder to 0; the model to rest.
    fn safe_state<W: SteeredWheel, C: PowerCylinder>(
        &mut self,
        wheels: &mut [W; LEG_COUNT],
        cylinder: &mut C,
    ) {
        for (ok, w) in self.lock_outcome.wheels.iter_mut().zip(wheels.iter_mut()) {
            *ok = w.command_angle(0.0).is_ok();
        }
        self.lock_outcome.cylinder = cylinder.command_velocity(0.0).is_ok();
        self.admittance.reset();
    }

    /// The guidance step: constrains `desired` at the estimated pose and
    /// writes the constrained intent back into the admittance.
    fn guide(
        &mut self,
        guidance: &Guidance<'_>,
        desired: &Vector6<f64>,
    ) -> Result<(Vector6<f64>, GuidanceReport), CobotError> {
        let mut rows = ConstraintRows::new();
        if let Some(s) = guidance.surface {
            s.evaluate(&self.base_from_platform, &mut rows)?;
            if rows.is_empty() || rows.len() > 5 {
                return Err(GuidanceError::Dimension { count: rows.len() }.into());
            }
        }
        let mut walls = ConstraintRows::new();
        for f in guidance.fixtures {
            f.walls(&self.base_from_platform, &mut walls)?;
        }
        let out = project_twist(&guidance.config, desired, &rows, &walls)?;
        self.admittance.set_velocity(out.homogeneous);
        Ok((
            out.twist,
            GuidanceReport {
                residual: *rows.values(),
                surface_rows: rows.len(),
                active_walls: out.active,
                blocked: out.blocked,
                intent: out.homogeneous,
            },
        ))
    }

    fn run<W, C, F>(
        &mut self,
        wheels: &mut [W; LEG_COUNT],
        cylinder: &mut C,
        sensor: &mut F,
        dt: Duration,
        guidance: Option<&Guidance<'_>>,
    ) -> Result<TickReport, CobotError>
    where
        W: SteeredWheel,
        C: PowerCylinder,
        F: ForceSensor,
        W::Error: Send + Sync + 'static,
        C::Error: Send + Sync + 'static,
        F::Error: Send + Sync + 'static,
    {
        if let Some(kind) = self.latched {
            return Err(CobotError::Latched { kind });
        }
        let h = dt.as_secs_f64();
        if !(h > 0.0 && h.is_finite()) {
            return Err(CobotError::InvalidPeriod { dt });
        }

        // Feedback.
        let mut steering = [0.0; LEG_COUNT];
        for (index, (phi, w)) in steering.iter_mut().zip(wheels.iter_mut()).enumerate() {
            let s = w.state().map_err(|e| CobotError::Wheel {
                index,
                kind: e.kind(),
                source: boxed(e),
            })?;
            if !(s.angle.is_finite() && s.angle.abs() < core::f64::consts::FRAC_PI_2) {
                return Err(CobotError::InvalidFeedback {
                    what: "steering angle",
                });
            }
            *phi = s.angle;
        }
        let cyl = cylinder.state().map_err(|e| CobotError::Cylinder {
            kind: e.kind(),
            source: boxed(e),
        })?;
        if !cyl.velocity.is_finite() {
            return Err(CobotError::InvalidFeedback {
                what: "cylinder velocity",
            });
        }
        let omega = cyl.velocity;

        // Pose estimate: integrate the implied leg rates.
        let r = self.solver.config().cylinder_radius;
        let rates = Vector6::from_fn(|i, _| -r * steering[i].tan() * omega);
        let dq = (self.leg_rates + rates) * (0.5 * h);
        self.leg_rates = rates;
        if dq.iter().any(|x| *x != 0.0) {
            let legs = self.legs + dq;
            let pose = self
                .solver
                .geometry()
                .forward(&legs, &self.base_from_platform)
                .map_err(CobotError::PoseEstimate)?;
            self.legs = legs;
            self.base_from_platform = pose;
        }

        // The operator's wrench, sensor (= platform) frame to base frame.
        let sample = sensor.read().map_err(|e| CobotError::Sensor {
            kind: e.kind(),
            source: boxed(e),
        })?;
        if !sample.wrench.is_finite() {
            return Err(CobotError::NonFiniteWrench);
        }
        if sample.saturated {
            return Err(CobotError::SensorSaturated);
        }
        if self.last_sequence == Some(sample.sequence) {
            self.stale_ticks += 1;
            if self.max_stale_ticks > 0 && self.stale_ticks > self.max_stale_ticks {
                return Err(CobotError::StaleSensor {
                    ticks: self.stale_ticks,
                });
            }
        } else {
            self.stale_ticks = 0;
        }
        self.last_sequence = Some(sample.sequence);
        let rot = self.base_from_platform.rotation;
        let base = Wrench::from_parts(rot * sample.wrench.force, rot * sample.wrench.torque);
        let wrench = base.to_vector6();

        // Admittance, Jacobian, leg forces, steering solve.
        let desired = self.admittance.step(&wrench, h).map_err(|e| match e {
            AdmittanceError::NonFiniteWrench => CobotError::NonFiniteWrench,
            AdmittanceError::InvalidStep { .. } => CobotError::InvalidPeriod { dt },
        })?;
        let (twist, report, intent) = match guidance {
            None => (desired, None, desired),
            Some(g) => {
                let (twist, report) = self.guide(g, &desired)?;
                (twist, Some(report), report.intent)
            }
        };
        let jinv = self
            .solver
            .geometry()
            .jacobian_inverse(&self.base_from_platform)
            .map_err(CobotError::PoseEstimate)?;
        let forces = if self.solver.config().slip.is_some() {
            jinv.transpose().lu().solve(&wrench)
        } else {
            None
        };
        let state = CvtState {
            steering,
            cylinder_velocity: omega,
        };
        let command = self
            .solver
            .solve_with_jacobian(&jinv, &twist, &state, forces.as_ref(), h)?;

        // The lateral forces of what is commanded (the angles as the wheels
        // are sent them, after their own clamp).
        let mut sent = [0.0; LEG_COUNT];
        for (phi, (w, cmd)) in sent.iter_mut().zip(wheels.iter().zip(command.steering)) {
            *phi = w.limits().angle.clamp(cmd).unwrap_or(0.0);
        }
        let slip = match (self.solver.config().slip, forces.as_ref()) {
            (Some(limit), Some(f)) => Some(limit.report(
                f,
                &sent,
                &steering,
                self.solver.config().max_steering_rate * h,
            )),
            _ => None,
        };

        // Command the devices.
        for (index, (w, phi)) in wheels.iter_mut().zip(sent).enumerate() {
            w.command_angle(phi).map_err(|e| CobotError::Wheel {
                index,
                kind: e.kind(),
                source: boxed(e),
            })?;
        }
        let wmax = cylinder.limits().max_velocity;
        cylinder
            .command_velocity(command.cylinder_velocity.clamp(0.0, wmax.max(0.0)))
            .map_err(|e| CobotError::Cylinder {
                kind: e.kind(),
                source: boxed(e),
            })?;

        // Anti-windup: the model continues from what the cobot can do.
        if command.scale < 1.0 {
            self.admittance
                .set_velocity(intent * command.scale.max(0.0));
        }

        Ok(TickReport {
            base_from_platform: self.base_from_platform,
            legs: self.legs,
            measured_steering: steering,
            measured_cylinder_velocity: omega,
            wrench,
            desired_twist: desired,
            guided_twist: twist,
            guidance: report,
            slip,
            command,
        })
    }
}
