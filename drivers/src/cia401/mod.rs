//! CiA 401 generic I/O nodes over CANopen: [`Cia401Node`] (digital inputs
//! 0x6000, digital outputs 0x6200, analogue outputs 0x6411, through
//! confirmed SDO transfers) and [`Cia401Projector`], the structured-light
//! projector's laser driver on one (HAL [`hotcell_hal::projector::Projector`]
//! and [`hotcell_hal::projector::ProjectorIntensity`]).
//!
//! The node runs over any [`hotcell_can::CanBus`], a port of a shared
//! [`crate::canopen::network::CanNetwork`] included. Its digital inputs
//! are readable for a later hard-wired E-stop or interlock chain. Opened
//! with the node's EDS or DCF ([`Cia401Node::open_with_eds`]), the node's
//! identity and the outputs' PDO mapping are checked against it.

mod node;
mod projector;

pub use node::{
    ANALOGUE_OUTPUTS, Cia401Config, Cia401Error, Cia401Node, DIGITAL_INPUTS, DIGITAL_OUTPUTS,
    PROFILE_401,
};
pub use projector::{Cia401Projector, LaserWiring};
