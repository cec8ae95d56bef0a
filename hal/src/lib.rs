#![doc = include_str!("../README.md")]

mod bounds;
mod device;
mod error;
mod forward;
mod time;

pub mod camera;
pub mod projector;

pub use bounds::{Bounds, InvalidBounds};
pub use device::{Device, DeviceClass, DeviceInfo, Health};
pub use error::{DeviceError, Error, ErrorKind, ErrorType, FaultCode, ensure_finite};
pub use time::{Clock, ManualClock, MonotonicClock, Timestamp};
pub mod cylinder;
pub mod digital;
pub mod force;
pub mod limit;
pub mod monitor;
pub mod operator;
pub mod pantilt;
pub mod servo;
pub mod wheel;

#[cfg(feature = "conformance")]
pub mod conformance;
