//! The cobotic hand controller in free mode as a master input device: an
//! [`OperatorInput`] whose master command `(v_m, Ω_m)` is the velocity of
//! the handle the operator moves.
//!
//! [`CobotMaster`] owns the cobot's six steered wheels, its power cylinder
//! and its handle force sensor, and runs the free-mode
//! [`CobotController`] on them: each [`OperatorInput::read`] is one cobot
//! tick (admittance on the handle wrench, steering solve, commands), with
//! the period measured on the injected clock since the previous read. The
//! operator pushes the handle, the wheels are steered so that the platform
//! follows the push through the admittance (a mass–damper), and the
//! platform's twist — the change of the pose estimate, i.e. the forward
//! kinematics of the six actuator coordinates, between two reads — is the
//! master command.
//!
//! # The mapping: velocity, not rate
//!
//! The paper writes the teleoperation schema as `v = k_v·v_m`,
//! `Ω = k_Ω·Ω_m` with `k_v`, `k_Ω` "the motion scale factors between master
//! input devices and slave manipulators" (§III.B), i.e. the slave follows
//! the master's *motion*, scaled. This adapter therefore uses **velocity
//! mapping**: `v_m = v_handle / linear_full_scale` and
//! `Ω_m = ω_handle / angular_full_scale` (base frame of the hand
//! controller), so with `k_v = s·linear_full_scale` the tool moves at `s`
//! times the handle's speed. Rate control (the handle's displacement from
//! home as a speed, the SpaceMouse mapping) was rejected: in free mode the
//! cobot renders a mass–damper with no spring (§IV.B: "the intent of the
//! operator … is followed completely"), so a released handle stays where it
//! was left and would keep commanding motion — an operator lets go to
//! stop. With velocity mapping the released handle comes to rest (the
//! admittance's rest snap; every wheel back to φ = 0, the locked, safe
//! state) and the command is exactly zero. The price is the hand
//! controller's bounded workspace (a sphere of 17 cm diameter, ±40°, ±45°,
//! ±85°, §IV.B): to re-centre the handle without moving the slave, open
//! the clutch ([`CobotMaster::set_engaged`]); the command is then zero.
//!
//! The handle's displacement from its home pose is available for display
//! ([`CobotMaster::home_from_platform`]); it plays no part in the command.
//!
//! # Shaping
//!
//! The linear and the angular parts are shaped separately by a **radial**
//! rescaling deadband: with `n` the normalised part and `d` the deadband,
//! `|n| ≤ d` gives 0 and otherwise `n·(|n| − d)/((1 − d)·|n|)`, so the
//! direction of the push is kept (a per-axis deadband would bend a
//! diagonal motion towards the axes) and the command is continuous; each
//! component is then clamped to `[-1, 1]`. The cobot has no buttons: the
//! command's buttons are always [`Buttons::NONE`].
//!
//! # Faults
//!
//! Every error of the cobot's tick is returned, never a command: the
//! controller has then commanded the safe state (every φ = 0, cylinder
//! stopped) before returning, and the error's kind is the cobot's — a NaN
//! handle wrench is [`ErrorKind::InvalidData`], a stale handle sensor
//! [`ErrorKind::Stale`], both of which
//! [`ErrorKind::requires_safe_state`]. A gap between two reads longer than
//! [`CobotMasterConfig::max_period`] means the cobot ran unsupervised on
//! its last steering command: the read locks the cobot, fails with
//! [`CobotMasterError::Starved`] ([`ErrorKind::Stale`]) and latches, like
//! any error that latches the cobot's controller, until
//! [`CobotMaster::reset`] re-references the pose.

use core::time::Duration;

use hotcell_hal::cylinder::PowerCylinder;
use hotcell_hal::force::ForceSensor;
use hotcell_hal::operator::{Buttons, MasterCommand, MasterSample, OperatorInput};
use hotcell_hal::wheel::SteeredWheel;
use hotcell_hal::{
    Clock, Device, DeviceClass, DeviceInfo, Error as HalError, ErrorKind, ErrorType, FaultCode,
    Health, Timestamp,
};
use hotcell_kinematics::platform::LEG_COUNT;
use nalgebra::{Isometry3, Vector3, Vector6};

use super::{CobotController, CobotError, ConfigError, TickReport};

/// The fault code [`CobotMaster`]'s health reports while it is latched:
/// CiA 301's generic error.
pub const LATCHED_FAULT: FaultCode = FaultCode(0x1000);

/// The master mapping's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CobotMasterConfig {
    /// The handle's linear speed that is full deflection, m/s.
    pub linear_full_scale: f64,
    /// The handle's angular speed that is full deflection, rad/s.
    pub angular_full_scale: f64,
    /// Radial deadband of the linear and of the angular part, fraction of
    /// full deflection in `[0, 1)`.
    pub deadband: f64,
    /// The period of the first tick (no previous read to measure from).
    pub first_period: Duration,
    /// The longest gap between two reads the cobot may run unsupervised;
    /// a longer one locks it and fails the read
    /// ([`CobotMasterError::Starved`]).
    pub max_period: Duration,
}

impl Default for CobotMasterConfig {
    /// Full deflection at 0.1 m/s and 0.5 rad/s (the simulated master's
    /// scales), a 5 % deadband, a 1 ms first tick (the handle sensor's
    /// 1 kHz), reads at least every 20 ms.
    fn default() -> Self {
        Self {
            linear_full_scale: 0.1,
            angular_full_scale: 0.5,
            deadband: 0.05,
            first_period: Duration::from_millis(1),
            max_period: Duration::from_millis(20),
        }
    }
}

impl CobotMasterConfig {
    /// Checks the numbers.
    ///
    /// # Errors
    /// [`ConfigError`] naming the first field that is not finite and
    /// positive, a deadband outside `[0, 1)`, a zero period or a first
    /// period longer than the longest.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (v, field) in [
            (self.linear_full_scale, "master.linear_full_scale"),
            (self.angular_full_scale, "master.angular_full_scale"),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ConfigError::new(field, "must be finite and > 0"));
            }
        }
        if !(self.deadband.is_finite() && (0.0..1.0).contains(&self.deadband)) {
            return Err(ConfigError::new("master.deadband", "must be in [0, 1)"));
        }
        if self.max_period.is_zero() {
            return Err(ConfigError::new("master.max_period", "must be > 0"));
        }
        if self.first_period.is_zero() || self.first_period > self.max_period {
            return Err(ConfigError::new(
                "master.first_period",
                "must be > 0 and at most max_period",
            ));
        }
        Ok(())
    }
}

/// Why a read of the cobot master failed. No command is given with an
/// error; the cobot has been locked (see the [module docs](self)).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CobotMasterError {
    /// The cobot's tick failed (its controller commanded the safe state).
    #[error("cobot hand controller")]
    Cobot(#[from] CobotError),
    /// The reads came too far apart: the cobot ran unsupervised.
    #[error("no read for {gap:?} (at most {max:?}): cobot locked")]
    Starved {
        /// The gap since the previous read.
        gap: Duration,
        /// The configured limit.
        max: Duration,
    },
    /// A tick at this same instant already failed (the cobot is locked;
    /// the next read after time has passed ticks again).
    #[error("the tick at this instant failed: {kind}")]
    Failed {
        /// The kind of that tick's error.
        kind: ErrorKind,
    },
    /// An earlier error latched the master until [`CobotMaster::reset`].
    #[error("latched after a {kind} error; reset required")]
    Latched {
        /// The kind of the error that latched it.
        kind: ErrorKind,
    },
    /// The configuration was refused.
    #[error(transparent)]
    Config(#[from] ConfigError),
}

impl CobotMasterError {
    /// The portable classification: the cobot's error's kind; a starved
    /// loop is [`ErrorKind::Stale`].
    #[must_use]
    pub fn kind(&self) -> ErrorKind {
        match self {
            Self::Cobot(e) => e.kind(),
            Self::Starved { .. } => ErrorKind::Stale,
            Self::Failed { kind } | Self::Latched { kind } => *kind,
            Self::Config(_) => ErrorKind::InvalidCommand,
        }
    }
}

impl HalError for CobotMasterError {
    fn kind(&self) -> ErrorKind {
        Self::kind(self)
    }
}

/// The radially deadbanded, normalised part `x / full_scale` (see the
/// module's *Shaping*); a non-finite part gives 0.
fn shape(x: &Vector3<f64>, full_scale: f64, deadband: f64) -> Vector3<f64> {
    let n = x / full_scale;
    let m = n.norm();
    if !m.is_finite() || m <= deadband {
        return Vector3::zeros();
    }
    n * ((m - deadband) / ((1.0 - deadband) * m))
}

/// The twist `[v; ω]` (base frame, at the platform origin) that moves
/// `from` to `to` in `h` seconds.
fn twist_between(from: &Isometry3<f64>, to: &Isometry3<f64>, h: f64) -> Vector6<f64> {
    let v = (to.translation.vector - from.translation.vector) / h;
    let w = (to.rotation * from.rotation.inverse()).scaled_axis() / h;
    Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

/// The cobotic hand controller in free mode as an [`OperatorInput`]. See
/// the [module docs](self).
#[derive(Debug)]
pub struct CobotMaster<W, C, F, K> {
    name: String,
    config: CobotMasterConfig,
    ctl: CobotController,
    wheels: [W; LEG_COUNT],
    cylinder: C,
    sensor: F,
    clock: K,
    home: Isometry3<f64>,
    engaged: bool,
    /// The time and pose estimate of the last tick (successful or not).
    last_tick: Option<(Timestamp, Isometry3<f64>)>,
    /// The outcome of the last tick.
    last: Option<Result<MasterSample, ErrorKind>>,
    last_report: Option<TickReport>,
    sequence: u64,
    latched: Option<ErrorKind>,
}

impl<W, C, F, K> CobotMaster<W, C, F, K>
where
    W: SteeredWheel,
    C: PowerCylinder,
    F: ForceSensor,
    K: Clock,
    W::Error: Send + Sync + 'static,
    C::Error: Send + Sync + 'static,
    F::Error: Send + Sync + 'static,
{
    /// A master named `name` on a cobot controller at rest (its pose
    /// estimate is the home pose the command's displacement is measured
    /// from), its devices, and the cell's clock. Nothing is commanded
    /// before the first read.
    ///
    /// # Errors
    /// [`CobotMasterError::Config`] for a refused `config`.
    pub fn new(
        name: impl Into<String>,
        config: CobotMasterConfig,
        ctl: CobotController,
        wheels: [W; LEG_COUNT],
        cylinder: C,
        sensor: F,
        clock: K,
    ) -> Result<Self, CobotMasterError> {
        config.validate()?;
        Ok(Self {
            name: name.into(),
            config,
            home: *ctl.base_from_platform(),
            ctl,
            wheels,
            cylinder,
            sensor,
            clock,
            engaged: true,
            last_tick: None,
            last: None,
            last_report: None,
            sequence: 0,
            latched: None,
        })
    }

    /// The mapping's parameters.
    #[must_use]
    pub const fn config(&self) -> &CobotMasterConfig {
        &self.config
    }

    /// The cobot's controller.
    #[must_use]
    pub const fn controller(&self) -> &CobotController {
        &self.ctl
    }

    /// The last successful tick's report.
    #[must_use]
    pub const fn last_report(&self) -> Option<&TickReport> {
        self.last_report.as_ref()
    }

    /// The handle's displacement from its home pose (the pose estimate at
    /// construction or at the last [`Self::reset`]).
    #[must_use]
    pub fn home_from_platform(&self) -> Isometry3<f64> {
        self.home.inverse() * self.ctl.base_from_platform()
    }

    /// Whether the clutch is closed (the default): with it open the cobot
    /// still follows the hand (so the handle can be re-centred) but the
    /// command is zero.
    #[must_use]
    pub const fn engaged(&self) -> bool {
        self.engaged
    }

    /// Opens (`false`) or closes (`true`) the clutch.
    pub const fn set_engaged(&mut self, engaged: bool) {
        self.engaged = engaged;
    }

    /// The kind of the error that latched the master, if any.
    #[must_use]
    pub fn latched(&self) -> Option<ErrorKind> {
        self.latched.or(self.ctl.latched())
    }

    /// Every wheel to φ = 0, then the cylinder to 0 (best effort: each is
    /// tried whatever the others do). Returns whether every command was
    /// accepted. Call it when the master is no longer read: the cobot
    /// otherwise keeps its last steering.
    pub fn lock(&mut self) -> bool {
        let mut ok = true;
        for w in &mut self.wheels {
            ok &= w.command_angle(0.0).is_ok();
        }
        ok & self.cylinder.command_velocity(0.0).is_ok()
    }

    /// Clears a latch and re-references the pose estimate and the home
    /// pose at `base_from_platform`; the next read starts afresh.
    ///
    /// # Errors
    /// [`CobotMasterError::Cobot`] when the pose is not reachable (the
    /// master stays as it was).
    pub fn reset(&mut self, base_from_platform: Isometry3<f64>) -> Result<(), CobotMasterError> {
        self.ctl.reset(base_from_platform)?;
        self.home = base_from_platform;
        self.latched = None;
        self.last_tick = None;
        self.last = None;
        self.last_report = None;
        Ok(())
    }

    /// The devices, handed back (the cobot keeps its last command: call
    /// [`Self::lock`] first).
    pub fn into_parts(self) -> ([W; LEG_COUNT], C, F) {
        (self.wheels, self.cylinder, self.sensor)
    }

    fn tick(&mut self) -> Result<MasterSample, CobotMasterError> {
        let now = self.clock.now();
        if let Some(kind) = self.latched() {
            self.lock();
            return Err(CobotMasterError::Latched { kind });
        }
        let (dt, from) = match self.last_tick {
            None => (self.config.first_period, *self.ctl.base_from_platform()),
            Some((t, pose)) => {
                let gap = now.saturating_since(t);
                if gap.is_zero() {
                    return match self.last {
                        Some(Ok(s)) => Ok(s),
                        Some(Err(kind)) => Err(CobotMasterError::Failed { kind }),
                        None => Err(CobotMasterError::Failed {
                            kind: ErrorKind::Other,
                        }),
                    };
                }
                if gap > self.config.max_period {
                    self.lock();
                    self.latched = Some(ErrorKind::Stale);
                    self.last = Some(Err(ErrorKind::Stale));
                    return Err(CobotMasterError::Starved {
                        gap,
                        max: self.config.max_period,
                    });
                }
                (gap, pose)
            }
        };
        let r = self
            .ctl
            .tick(&mut self.wheels, &mut self.cylinder, &mut self.sensor, dt);
        let to = *self.ctl.base_from_platform();
        self.last_tick = Some((now, to));
        let report = match r {
            Ok(report) => report,
            Err(e) => {
                self.last = Some(Err(e.kind()));
                self.last_report = None;
                return Err(e.into());
            }
        };
        self.last_report = Some(report);
        self.sequence += 1;
        let command = if self.engaged {
            let twist = twist_between(&from, &to, dt.as_secs_f64());
            let c = &self.config;
            let lin = shape(
                &twist.fixed_rows::<3>(0).into_owned(),
                c.linear_full_scale,
                c.deadband,
            );
            let ang = shape(
                &twist.fixed_rows::<3>(3).into_owned(),
                c.angular_full_scale,
                c.deadband,
            );
            MasterCommand::saturating(lin, ang, Buttons::NONE)
        } else {
            MasterCommand::ZERO
        };
        let sample = MasterSample {
            stamp: now,
            age: Duration::ZERO,
            sequence: self.sequence,
            command,
        };
        self.last = Some(Ok(sample));
        Ok(sample)
    }
}

impl<W, C, F, K> ErrorType for CobotMaster<W, C, F, K> {
    type Error = CobotMasterError;
}

impl<W, C, F, K> OperatorInput for CobotMaster<W, C, F, K>
where
    W: SteeredWheel,
    C: PowerCylinder,
    F: ForceSensor,
    K: Clock,
    W::Error: Send + Sync + 'static,
    C::Error: Send + Sync + 'static,
    F::Error: Send + Sync + 'static,
{
    /// One cobot tick (see the [module docs](self)); reads at the same
    /// instant as the previous one repeat its outcome without ticking.
    ///
    /// # Errors
    /// [`CobotMasterError`]: the cobot's tick's errors (the cobot is then
    /// locked), [`CobotMasterError::Starved`] after a gap longer than
    /// [`CobotMasterConfig::max_period`], [`CobotMasterError::Latched`]
    /// until [`CobotMaster::reset`] after either latches.
    fn read(&mut self) -> Result<MasterSample, CobotMasterError> {
        self.tick()
    }
}

impl<W, C, F, K> Device for CobotMaster<W, C, F, K>
where
    W: SteeredWheel,
    C: PowerCylinder,
    F: ForceSensor,
    K: Clock,
    W::Error: Send + Sync + 'static,
    C::Error: Send + Sync + 'static,
    F::Error: Send + Sync + 'static,
{
    fn info(&self) -> DeviceInfo {
        DeviceInfo {
            name: self.name.clone(),
            class: DeviceClass::OperatorInput,
            vendor: "hotcell".into(),
            model: "cobotic hand controller (free mode, velocity mapping)".into(),
            serial: None,
            firmware: None,
        }
    }

    /// [`Health::Fault`] with [`LATCHED_FAULT`] while latched,
    /// [`Health::Degraded`] when the last read failed, otherwise
    /// [`Health::Ok`].
    fn health(&mut self) -> Health {
        if self.latched().is_some() {
            return Health::Fault(LATCHED_FAULT);
        }
        match self.last {
            Some(Err(kind)) => Health::Degraded(format!("last read failed: {kind}")),
            _ => Health::Ok,
        }
    }
}

#[cfg(test)]
mod tests {
    use core::cell::Cell;
    use core::convert::Infallible;
    use std::rc::Rc;

    use hotcell_hal::cylinder::{CylinderLimits, CylinderState};
    use hotcell_hal::force::{Wrench, WrenchSample};
    use hotcell_hal::wheel::{SteeringLimits, SteeringState};
    use hotcell_hal::{Bounds, ManualClock};
    use hotcell_kinematics::platform::{PlatformGeometry, home_pose};
    use proptest::prelude::*;

    use super::*;
    use crate::cobot::CobotConfig;
    use crate::cobot::admittance::AdmittanceConfig;
    use crate::cobot::steering::CvtConfig;

    const DT: Duration = Duration::from_millis(1);

    /// A wheel that reaches its command within the tick; `phi` is shared
    /// so the test sees what was commanded.
    #[derive(Debug)]
    struct Wheel {
        phi: Rc<Cell<f64>>,
    }

    impl ErrorType for Wheel {
        type Error = Infallible;
    }

    fn steering_limits() -> SteeringLimits {
        SteeringLimits {
            angle: Bounds::symmetric(1.4).unwrap(),
            max_rate: 20.0,
        }
    }

    impl SteeredWheel for Wheel {
        fn limits(&self) -> SteeringLimits {
            steering_limits()
        }
        fn command_angle(&mut self, angle: f64) -> Result<(), Infallible> {
            self.phi.set(angle);
            Ok(())
        }
        fn state(&mut self) -> Result<SteeringState, Infallible> {
            Ok(SteeringState {
                stamp: Timestamp::ZERO,
                angle: self.phi.get(),
                rate: 0.0,
            })
        }
    }

    /// A cylinder that reaches its command within the tick.
    #[derive(Debug)]
    struct Cylinder {
        omega: Rc<Cell<f64>>,
    }

    impl ErrorType for Cylinder {
        type Error = Infallible;
    }

    const CYLINDER: CylinderLimits = CylinderLimits {
        max_velocity: 30.0,
        max_acceleration: 300.0,
    };

    impl PowerCylinder for Cylinder {
        fn limits(&self) -> CylinderLimits {
            CYLINDER
        }
        fn command_velocity(&mut self, velocity: f64) -> Result<(), Infallible> {
            self.omega.set(velocity);
            Ok(())
        }
        fn state(&mut self) -> Result<CylinderState, Infallible> {
            Ok(CylinderState {
                stamp: Timestamp::ZERO,
                angle: 0.0,
                velocity: self.omega.get(),
            })
        }
    }

    /// The handle sensor: the wrench the test sets; `frozen` repeats the
    /// sequence number (a stalled stream).
    #[derive(Debug)]
    struct Sensor {
        wrench: Rc<Cell<Wrench>>,
        frozen: Rc<Cell<bool>>,
        sequence: u64,
    }

    impl ErrorType for Sensor {
        type Error = Infallible;
    }

    impl ForceSensor for Sensor {
        fn range(&self) -> Wrench {
            Wrench::from_parts(Vector3::repeat(290.0), Vector3::repeat(10.0))
        }
        fn read(&mut self) -> Result<WrenchSample, Infallible> {
            if !self.frozen.get() {
                self.sequence += 1;
            }
            Ok(WrenchSample {
                stamp: Timestamp::from_nanos(self.sequence * 1_000_000),
                sequence: self.sequence,
                wrench: self.wrench.get(),
                saturated: false,
            })
        }
    }

    struct Rig {
        master: CobotMaster<Wheel, Cylinder, Sensor, ManualClock>,
        clock: ManualClock,
        phis: Vec<Rc<Cell<f64>>>,
        omega: Rc<Cell<f64>>,
        wrench: Rc<Cell<Wrench>>,
        frozen: Rc<Cell<bool>>,
    }

    impl Rig {
        fn new(config: CobotMasterConfig) -> Self {
            let geometry = PlatformGeometry::reference();
            let ctl = CobotController::new(
                CobotConfig {
                    geometry,
                    cvt: CvtConfig::from_limits(0.02, &steering_limits(), &CYLINDER),
                    admittance: AdmittanceConfig::default(),
                    max_stale_ticks: 5,
                },
                home_pose(),
            )
            .unwrap();
            let phis: Vec<_> = (0..LEG_COUNT).map(|_| Rc::new(Cell::new(0.0))).collect();
            let wheels = core::array::from_fn(|i| Wheel {
                phi: phis[i].clone(),
            });
            let omega = Rc::new(Cell::new(0.0));
            let wrench = Rc::new(Cell::new(Wrench::default()));
            let frozen = Rc::new(Cell::new(false));
            let clock = ManualClock::new();
            let master = CobotMaster::new(
                "cobot-master",
                config,
                ctl,
                wheels,
                Cylinder {
                    omega: omega.clone(),
                },
                Sensor {
                    wrench: wrench.clone(),
                    frozen: frozen.clone(),
                    sequence: 0,
                },
                clock.clone(),
            )
            .unwrap();
            Self {
                master,
                clock,
                phis,
                omega,
                wrench,
                frozen,
            }
        }

        fn push(&self, force: Vector3<f64>, torque: Vector3<f64>) {
            self.wrench.set(Wrench::from_parts(force, torque));
        }

        /// `n` periods: advance the clock, read.
        fn run(&mut self, n: usize) -> Vec<Result<MasterSample, CobotMasterError>> {
            (0..n)
                .map(|_| {
                    self.clock.advance(DT);
                    self.master.read()
                })
                .collect()
        }

        fn last_ok(&mut self, n: usize) -> MasterSample {
            let r = self.run(n);
            assert!(r.iter().all(Result::is_ok), "{r:?}");
            *r.last().unwrap().as_ref().unwrap()
        }

        fn locked(&self) -> bool {
            self.phis.iter().all(|p| p.get() == 0.0) && self.omega.get() == 0.0
        }
    }

    /// The shaped value of a speed `x` at full scale `fs`, deadband `d`.
    fn shaped(x: f64, fs: f64, d: f64) -> f64 {
        let n = x / fs;
        if n.abs() <= d {
            0.0
        } else {
            (n.abs() - d) / (1.0 - d) * n.signum()
        }
    }

    #[test]
    fn a_push_becomes_a_scaled_command_along_it() {
        let c = CobotMasterConfig::default();
        let mut rig = Rig::new(c);
        assert!(rig.last_ok(10).command.is_at_rest());
        // 5 N along +x, damping 100 N·s/m: the handle settles at 50 mm/s
        // (time constant 20 ms), half of full scale.
        rig.push(Vector3::new(5.0, 0.0, 0.0), Vector3::zeros());
        let s = rig.last_ok(300);
        let want = shaped(0.05, c.linear_full_scale, c.deadband);
        let v = s.command.to_vector6();
        assert!((v[0] - want).abs() < 1e-3 * want, "{v} vs {want}");
        // Off-axis: within the steering solve's direction tolerance (1e-3).
        assert!(v.rows(1, 5).norm() < 1e-3, "{v}");
        assert_eq!(s.command.buttons(), Buttons::NONE);
        assert_eq!(s.age, Duration::ZERO);
        assert_eq!(s.stamp, rig.clock.now());
        // The handle moved that way, and the command is its velocity.
        let d = rig.master.home_from_platform().translation.vector;
        assert!(d.x > 0.01 && d.y.abs() < 1e-4 && d.z.abs() < 1e-4, "{d}");
        // A diagonal push: the direction is kept.
        rig.push(Vector3::new(0.0, -3.0, 4.0), Vector3::zeros());
        let v = rig.last_ok(300).command.to_vector6();
        let dir = Vector3::new(v[0], v[1], v[2]);
        let want = shaped(0.05, c.linear_full_scale, c.deadband);
        assert!(
            (dir - Vector3::new(0.0, -0.6, 0.8) * want).norm() < 1e-3,
            "{dir}"
        );
        // A twist about z: Ω_m along +z, 0.1 N·m / 1 N·m·s/rad = 0.1 rad/s.
        rig.push(Vector3::zeros(), Vector3::new(0.0, 0.0, 0.1));
        let v = rig.last_ok(300).command.to_vector6();
        let want = shaped(0.1, c.angular_full_scale, c.deadband);
        assert!((v[5] - want).abs() < 1e-3 * want, "{v} vs {want}");
        assert!(v.rows(0, 5).norm() < 1e-4, "{v}");
    }

    #[test]
    fn released_and_inside_the_deadband_the_command_is_zero_and_the_cobot_locks() {
        let c = CobotMasterConfig {
            deadband: 0.3,
            ..CobotMasterConfig::default()
        };
        let mut rig = Rig::new(c);
        // 2 N: 20 mm/s, 0.2 of full scale, inside the 0.3 deadband, but
        // the handle moves.
        rig.push(Vector3::new(0.0, 2.0, 0.0), Vector3::zeros());
        let r = rig.run(300);
        assert!(r.iter().all(|s| s.as_ref().unwrap().command.is_at_rest()));
        assert!(rig.master.home_from_platform().translation.vector.y > 1e-3);
        assert!(rig.phis.iter().any(|p| p.get() != 0.0));
        // 5 N: outside.
        rig.push(Vector3::new(0.0, 5.0, 0.0), Vector3::zeros());
        assert!(rig.last_ok(300).command.linear().y > 0.2);
        // Released: the handle comes to rest, every wheel back to φ = 0,
        // the command exactly zero.
        rig.push(Vector3::zeros(), Vector3::zeros());
        let s = rig.last_ok(500);
        assert!(s.command.is_at_rest(), "{:?}", s.command);
        assert!(rig.phis.iter().all(|p| p.get() == 0.0));
        let still = rig.master.home_from_platform();
        rig.last_ok(50);
        assert_eq!(rig.master.home_from_platform(), still);
    }

    #[test]
    fn a_nan_or_stale_handle_sensor_fails_the_read_and_locks_the_cobot() {
        let mut rig = Rig::new(CobotMasterConfig::default());
        rig.push(Vector3::new(5.0, 0.0, 0.0), Vector3::zeros());
        rig.last_ok(100);
        assert!(!rig.locked());
        rig.push(Vector3::new(f64::NAN, 0.0, 0.0), Vector3::zeros());
        let e = rig.run(1).pop().unwrap().unwrap_err();
        assert_eq!(e.kind(), ErrorKind::InvalidData, "{e}");
        assert!(e.kind().requires_safe_state());
        assert!(rig.locked());
        assert!(matches!(rig.master.health(), Health::Degraded(_)));
        // A read at the same instant repeats the failure, without a tick.
        let again = rig.master.read().unwrap_err();
        assert!(matches!(
            again,
            CobotMasterError::Failed {
                kind: ErrorKind::InvalidData
            }
        ));
        // Sensor errors do not latch: good data resumes from rest.
        rig.push(Vector3::new(5.0, 0.0, 0.0), Vector3::zeros());
        assert!(rig.last_ok(100).command.linear().x > 0.1);
        assert_eq!(rig.master.health(), Health::Ok);
        // A stalled stream: stale after the controller's 5 ticks.
        rig.frozen.set(true);
        let r = rig.run(10);
        let first = r.iter().position(Result::is_err).unwrap();
        assert!((5..=6).contains(&first), "{first}");
        let e = r[first].as_ref().unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Stale, "{e}");
        assert!(e.kind().requires_safe_state());
        assert!(rig.locked());
        assert!(r[first..].iter().all(Result::is_err));
    }

    #[test]
    fn a_starved_loop_locks_and_latches_until_reset() {
        let mut rig = Rig::new(CobotMasterConfig::default());
        rig.push(Vector3::new(5.0, 0.0, 0.0), Vector3::zeros());
        rig.last_ok(50);
        rig.clock.advance(Duration::from_millis(25));
        let e = rig.master.read().unwrap_err();
        assert!(matches!(e, CobotMasterError::Starved { .. }), "{e}");
        assert_eq!(e.kind(), ErrorKind::Stale);
        assert!(rig.locked());
        assert_eq!(rig.master.latched(), Some(ErrorKind::Stale));
        assert_eq!(rig.master.health(), Health::Fault(LATCHED_FAULT));
        let e = rig.run(1).pop().unwrap().unwrap_err();
        assert!(matches!(
            e,
            CobotMasterError::Latched {
                kind: ErrorKind::Stale
            }
        ));
        rig.master.reset(home_pose()).unwrap();
        assert_eq!(rig.master.latched(), None);
        assert!(rig.last_ok(100).command.linear().x > 0.1);
    }

    #[test]
    fn the_open_clutch_gives_zero_while_the_handle_moves() {
        let mut rig = Rig::new(CobotMasterConfig::default());
        rig.master.set_engaged(false);
        assert!(!rig.master.engaged());
        rig.push(Vector3::new(5.0, 0.0, 0.0), Vector3::zeros());
        assert!(rig.last_ok(200).command.is_at_rest());
        assert!(rig.master.home_from_platform().translation.vector.x > 5e-3);
        rig.master.set_engaged(true);
        assert!(rig.last_ok(1).command.linear().x > 0.1);
        // Same instant: the same sample, no tick.
        let s = rig.master.read().unwrap();
        assert_eq!(s, rig.master.read().unwrap());
        assert_eq!(rig.master.info().class, DeviceClass::OperatorInput);
        assert!(rig.master.lock());
        assert!(rig.locked());
    }

    #[test]
    fn bad_configs_are_refused() {
        let ok = CobotMasterConfig::default();
        assert_eq!(ok.validate(), Ok(()));
        for bad in [
            CobotMasterConfig {
                linear_full_scale: 0.0,
                ..ok
            },
            CobotMasterConfig {
                angular_full_scale: f64::NAN,
                ..ok
            },
            CobotMasterConfig {
                deadband: 1.0,
                ..ok
            },
            CobotMasterConfig {
                deadband: -0.1,
                ..ok
            },
            CobotMasterConfig {
                max_period: Duration::ZERO,
                ..ok
            },
            CobotMasterConfig {
                first_period: Duration::from_millis(30),
                ..ok
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
        let rig = Rig::new(ok);
        let (wheels, cylinder, sensor) = rig.master.into_parts();
        let ctl = CobotController::new(
            CobotConfig {
                geometry: PlatformGeometry::reference(),
                cvt: CvtConfig::from_limits(0.02, &steering_limits(), &CYLINDER),
                admittance: AdmittanceConfig::default(),
                max_stale_ticks: 5,
            },
            home_pose(),
        )
        .unwrap();
        let e = CobotMaster::new(
            "m",
            CobotMasterConfig {
                deadband: 2.0,
                ..ok
            },
            ctl,
            wheels,
            cylinder,
            sensor,
            rig.clock,
        )
        .unwrap_err();
        assert_eq!(e.kind(), ErrorKind::InvalidCommand);
    }

    proptest! {
        /// The shaping keeps the direction, is zero inside the deadband,
        /// grows with the input and never leaves the unit ball for inputs
        /// up to full scale; anything non-finite gives zero.
        #[test]
        fn shape_keeps_direction_and_bounds(
            x in proptest::array::uniform3(-0.3..0.3_f64),
            k in 1.0..2.0_f64,
            d in 0.0..0.9_f64,
        ) {
            let x = Vector3::from(x);
            let fs = 0.1;
            let s = shape(&x, fs, d);
            let n = x.norm() / fs;
            if n <= d {
                prop_assert_eq!(s, Vector3::zeros());
            } else {
                prop_assert!(s.normalize().dot(&x.normalize()) > 1.0 - 1e-12);
                prop_assert!((s.norm() - (n - d) / (1.0 - d)).abs() < 1e-12);
                prop_assert!(shape(&(x * k), fs, d).norm() >= s.norm() - 1e-15);
            }
            if n <= 1.0 {
                prop_assert!(s.norm() <= 1.0 + 1e-12);
            }
            for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                prop_assert_eq!(shape(&Vector3::new(x.x, bad, x.z), fs, d), Vector3::zeros());
            }
        }

        /// Whatever the handle sensor reads — NaN and infinities included —
        /// a read is an error (the cobot locked) or a command in range.
        #[test]
        fn any_wrench_gives_a_bounded_command_or_an_error(
            w in proptest::collection::vec(
                proptest::array::uniform6(prop_oneof![
                    8 => -50.0..50.0_f64,
                    1 => Just(f64::NAN),
                    1 => Just(f64::INFINITY),
                ]),
                1..40,
            ),
        ) {
            let mut rig = Rig::new(CobotMasterConfig::default());
            for w in &w {
                rig.push(Vector3::new(w[0], w[1], w[2]), Vector3::new(w[3], w[4], w[5]) * 0.02);
                match rig.run(1).pop().unwrap() {
                    Ok(s) => {
                        let v = s.command.to_vector6();
                        prop_assert!(v.iter().all(|c| c.is_finite() && c.abs() <= 1.0));
                    }
                    Err(e) => {
                        prop_assert!(e.kind().requires_safe_state(), "{e}");
                        prop_assert!(rig.locked());
                    }
                }
            }
        }
    }
}
