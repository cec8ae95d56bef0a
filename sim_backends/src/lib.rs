#![doc = include_str!("../README.md")]

mod arm;
mod axis;
mod builder;
mod camera;
mod cobot;
mod error;
mod estop;
pub mod fault;
mod force;
mod operator;
mod operator_input;
mod pantilt;
mod projector;
mod world;

pub mod emulate;
pub mod render;
pub mod scene;

use core::time::Duration;

pub use arm::{SawParams, SimArm, SimJointParams, SimServo};
pub use builder::{ArmSpec, CobotSpec, ForceMount, JointSpec, MAX_TIMEOUT, SimCellBuilder};
pub use camera::{EXPOSURE_RANGE, GAIN_RANGE, SimCamera, SimCameraParams};
pub use cobot::{CobotTruth, SimCobotParams, SimCylinder, SimWheel};
pub use error::{FOLLOWING_ERROR, SimError};
pub use estop::SimEStopInput;
pub use fault::{FaultKind, FaultSpec, applies, fault_text};
pub use force::{SimForceParams, SimForceSensor};
pub use operator::{OperatorIntent, OperatorParams};
pub use operator_input::{SimOperatorInput, SimOperatorInputParams};
pub use pantilt::{SimPanTilt, SimPanTiltParams};
pub use projector::SimProjector;
pub use world::{Mount, SimCell, device_rng};

/// How long a jammed actuator may be commanded to move before its drive
/// latches a following-error fault ([`FOLLOWING_ERROR`]).
pub const FOLLOWING_ERROR_TIME: Duration = Duration::from_millis(100);

#[cfg(any(test, feature = "conformance"))]
mod harness;
#[cfg(any(test, feature = "conformance"))]
pub use harness::SimHarness;

#[cfg(test)]
mod tests;
