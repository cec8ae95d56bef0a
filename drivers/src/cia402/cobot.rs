//! The cobot's actuators on CiA 402 drives: [`Cia402Wheel`] (a steering
//! motor in cyclic synchronous position mode, rate-limited by the master)
//! and [`Cia402Cylinder`] (the power cylinder's motor in the configured
//! velocity mode), each a [`Cia402Servo`] seen through the HAL trait of the
//! actuator.

use hotcell_can::CanBus;
use hotcell_hal::cylinder::{CylinderLimits, CylinderState, PowerCylinder};
use hotcell_hal::servo::{Servo, ServoPosition, ServoVelocity};
use hotcell_hal::wheel::{SteeredWheel, SteeringLimits, SteeringRateLimit, SteeringState};
use hotcell_hal::{Clock, Device, DeviceClass, DeviceInfo, ErrorType, Health};

use super::driver::{Cia402Error, Cia402Servo, PositionMode};

/// A steered wheel's steering motor on a CiA 402 drive.
///
/// - The steering angle φ (rad) is the drive's position, scaled by the
///   servo's [`super::Cia402Config::position`] (counts per rad, count at
///   φ = 0); the angle range is the servo's travel, the rate limit its
///   `max_velocity`. A range reaching ±π/2 is refused at construction
///   (the wheel would decouple).
/// - Set-points go in **cyclic synchronous position** mode (the servo's
///   [`super::Cia402Config::position_mode`] must be
///   [`PositionMode::CyclicSync`]): the master moves the set-point towards
///   the commanded angle by at most the steering rate limit per cycle and
///   sends it at every SYNC. The rate limit ([`SteeringRateLimit`]) is
///   therefore the master's: the drive's own profile velocity (0x6081) has
///   no part in CSP.
/// - The drive is enabled by [`Cia402Wheel::new`]; after a fault,
///   [`Cia402Wheel::servo_mut`] gives access to `reset_fault` and
///   `enable`.
#[derive(Debug)]
pub struct Cia402Wheel<B: CanBus, C: Clock> {
    servo: Cia402Servo<B, C>,
    limits: SteeringLimits,
}

impl<B: CanBus, C: Clock> Cia402Wheel<B, C> {
    /// The wheel on an opened drive; enables it (it holds its angle).
    ///
    /// # Errors
    /// [`Cia402Error::InvalidConfig`] for an angle range reaching ±π/2 or
    /// a servo not configured for cyclic synchronous position; the drive's
    /// errors while enabling.
    pub fn new(mut servo: Cia402Servo<B, C>) -> Result<Self, Cia402Error> {
        let l = servo.config().limits;
        if servo.config().position_mode != PositionMode::CyclicSync {
            return Err(Cia402Error::InvalidConfig {
                device: servo.config().name.clone(),
                detail: "a steered wheel runs in cyclic synchronous position mode".into(),
            });
        }
        let half_pi = core::f64::consts::FRAC_PI_2;
        if l.position.min() <= -half_pi || l.position.max() >= half_pi {
            return Err(Cia402Error::InvalidConfig {
                device: servo.config().name.clone(),
                detail: format!("steering range {} must lie inside ±π/2", l.position),
            });
        }
        servo.enable()?;
        Ok(Self {
            servo,
            limits: SteeringLimits {
                angle: l.position,
                max_rate: l.max_velocity,
            },
        })
    }

    /// The drive.
    #[must_use]
    pub const fn servo(&self) -> &Cia402Servo<B, C> {
        &self.servo
    }

    /// The drive, to reset a fault and enable it again.
    pub const fn servo_mut(&mut self) -> &mut Cia402Servo<B, C> {
        &mut self.servo
    }
}

impl<B: CanBus, C: Clock> ErrorType for Cia402Wheel<B, C> {
    type Error = Cia402Error;
}

impl<B: CanBus, C: Clock> Device for Cia402Wheel<B, C> {
    fn info(&self) -> DeviceInfo {
        DeviceInfo {
            class: DeviceClass::SteeredWheel,
            ..self.servo.info()
        }
    }
    fn health(&mut self) -> Health {
        self.servo.health()
    }
}

impl<B: CanBus, C: Clock> SteeredWheel for Cia402Wheel<B, C> {
    fn limits(&self) -> SteeringLimits {
        self.limits
    }

    fn command_angle(&mut self, angle: f64) -> Result<(), Cia402Error> {
        // The servo refuses NaN (InvalidCommand) and angles outside the
        // range (OutOfRange) before sending anything.
        self.servo.command_position(angle)
    }

    fn state(&mut self) -> Result<SteeringState, Cia402Error> {
        let s = Servo::state(&mut self.servo)?;
        Ok(SteeringState {
            stamp: s.stamp,
            angle: s.position,
            rate: s.velocity,
        })
    }
}

impl<B: CanBus, C: Clock> SteeringRateLimit for Cia402Wheel<B, C> {
    fn set_rate_limit(&mut self, rate: f64) -> Result<(), Cia402Error> {
        self.servo.set_position_rate_limit(rate)
    }

    fn rate_limit(&self) -> f64 {
        self.servo.position_rate_limit()
    }
}

/// The power cylinder's motor on a CiA 402 drive.
///
/// - ω (rad/s) is the drive's velocity (0x60FF) in profile or cyclic
///   synchronous velocity mode ([`super::Cia402Config::velocity_mode`]),
///   scaled by [`super::Cia402Config::velocity`]; the
///   accumulated angle is its position (0x6064), scaled by
///   [`super::Cia402Config::position`] — a 32-bit count, so choose the
///   counts per rad for the travel the cell needs before it wraps.
/// - Limits: the servo's `max_velocity` and `max_acceleration`; faster
///   commands are refused, NaN too.
/// - Enabled by [`Cia402Cylinder::new`].
#[derive(Debug)]
pub struct Cia402Cylinder<B: CanBus, C: Clock> {
    servo: Cia402Servo<B, C>,
    limits: CylinderLimits,
}

impl<B: CanBus, C: Clock> Cia402Cylinder<B, C> {
    /// The cylinder on an opened drive; enables it (at rest).
    ///
    /// # Errors
    /// The drive's errors while enabling.
    pub fn new(mut servo: Cia402Servo<B, C>) -> Result<Self, Cia402Error> {
        let l = servo.config().limits;
        servo.enable()?;
        servo.command_velocity(0.0)?;
        Ok(Self {
            servo,
            limits: CylinderLimits {
                max_velocity: l.max_velocity,
                max_acceleration: l.max_acceleration,
            },
        })
    }

    /// The drive.
    #[must_use]
    pub const fn servo(&self) -> &Cia402Servo<B, C> {
        &self.servo
    }

    /// The drive, to reset a fault and enable it again.
    pub const fn servo_mut(&mut self) -> &mut Cia402Servo<B, C> {
        &mut self.servo
    }
}

impl<B: CanBus, C: Clock> ErrorType for Cia402Cylinder<B, C> {
    type Error = Cia402Error;
}

impl<B: CanBus, C: Clock> Device for Cia402Cylinder<B, C> {
    fn info(&self) -> DeviceInfo {
        DeviceInfo {
            class: DeviceClass::PowerCylinder,
            ..self.servo.info()
        }
    }
    fn health(&mut self) -> Health {
        self.servo.health()
    }
}

impl<B: CanBus, C: Clock> PowerCylinder for Cia402Cylinder<B, C> {
    fn limits(&self) -> CylinderLimits {
        self.limits
    }

    fn command_velocity(&mut self, velocity: f64) -> Result<(), Cia402Error> {
        ServoVelocity::command_velocity(&mut self.servo, velocity)
    }

    fn state(&mut self) -> Result<CylinderState, Cia402Error> {
        let s = Servo::state(&mut self.servo)?;
        Ok(CylinderState {
            stamp: s.stamp,
            angle: s.position,
            velocity: s.velocity,
        })
    }
}
