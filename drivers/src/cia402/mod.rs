//! CiA 402 servo drives over CANopen: [`Cia402Servo`], a HAL
//! [`hotcell_hal::servo::Servo`] with position, velocity and torque
//! command over any [`hotcell_can::CanBus`].
//!
//! The driver is the CANopen master of one drive node. On open it checks
//! the device type (0x1000, profile 402), reads the device name (0x1008,
//! reported as [`hotcell_hal::DeviceInfo::model`]), maps its PDOs through
//! SDO ([`RPDO1_MAP`] … [`TPDO2_MAP`], all synchronous, on their default
//! COB-IDs), sets the producer heartbeat (0x1017) and starts the node.
//! Given the drive's object dictionary (its EDS or DCF,
//! [`Cia402Servo::open_with_eds`], [`Cia402Servo::open_on_network_with_eds`])
//! it first checks the node's identity (0x1000, 0x1018:01/02) against the
//! EDS and every PDO mapping against the EDS's objects, and configures
//! nothing when either does not fit.
//!
//! A bus cycle is the RPDOs with the current controlword and set-points, a
//! SYNC, then the TPDOs with the statusword and the actual values, which
//! update the cached feedback. With the virtual bus' lockstep responders
//! the TPDOs arrive inside the SYNC's `send`; on a real bus the driver (or
//! the network) waits up to [`Cia402Config::pdo_timeout`] for them.
//!
//! - **On a shared network** ([`Cia402Servo::open_on_network`]) the
//!   network is the bus' one SYNC producer and runs one cycle per tick
//!   ([`crate::canopen::network::CanNetwork::cycle`], called by the loop —
//!   or, in lockstep tests, by whoever steps the cell). The steady-state
//!   HAL calls ([`hotcell_hal::servo::Servo::state`], the cyclic
//!   set-points) only stage RPDOs in the network's process image and read
//!   the TPDOs of its last cycle: no SYNC of their own. Calls that need the
//!   drive to act at once — enabling, disabling, fault reset, quick stop,
//!   the profile-position handshake — run network cycles themselves.
//! - **Alone on its bus** ([`Cia402Servo::open`]) the driver is the SYNC
//!   producer and every HAL call runs a cycle.
//!
//! Modes (written to 0x6060, checked in 0x6061 by SDO), from
//! [`Cia402Config::position_mode`] and [`Cia402Config::velocity_mode`]:
//! - position, [`PositionMode::Profile`]: **profile position** (1). A
//!   target is sent once with the new-set-point bit (4) and
//!   change-set-immediately bit (5), the driver waits for the set-point
//!   acknowledge (statusword bit 12) and clears bit 4 again; the drive's
//!   own profile generator limits speed and acceleration.
//! - position, [`PositionMode::CyclicSync`]: **cyclic synchronous
//!   position** (8). The master interpolates: the set-point moves towards
//!   the commanded position by at most the rate limit per cycle and is sent
//!   at every SYNC.
//! - velocity: profile velocity (3) or cyclic synchronous velocity (9),
//!   target 0x60FF sent at every SYNC.
//! - torque: cyclic synchronous torque (10), target 0x6071 in per mille of
//!   the rated torque.
//!
//! See [`Cia402Servo`] for the error and fault behaviour.

mod cobot;
mod driver;

pub use cobot::{Cia402Cylinder, Cia402Wheel};
pub use driver::{
    Cia402Config, Cia402Error, Cia402Servo, PositionMode, RPDO1_MAP, RPDO2_MAP, TPDO1_MAP,
    TPDO2_MAP, VelocityMode,
};
