//! The cobot's steered wheels and power cylinder on CiA 402 drives
//! (`Cia402Wheel`, `Cia402Cylinder`) over a shared CAN network against
//! emulated drives whose motors are the simulated cobot's wheel and
//! cylinder (`hotcell_sim::emulate::motor`), through the HAL conformance
//! suite: on the virtual bus, and over slcan on a pseudo-terminal pair
//! through the emulated USB-CAN adapter (`socketcan_vcan.rs` runs the same
//! rigs over SocketCAN).

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use hotcell_drivers::cia402::{Cia402Config, Cia402Servo, Cia402Wheel, PositionMode};
use hotcell_hal::{Bounds, Error, ErrorKind};
use support::{OnSlcan, OnVirtual};

#[test]
fn wheel_and_cylinder_conform_on_one_bus() {
    support::wheel_and_cylinder_conform(&OnVirtual);
}

#[test]
fn wheel_reports_disconnect() {
    support::wheel_reports_disconnect(&OnVirtual);
}

#[test]
fn cylinder_reports_disconnect() {
    support::cylinder_reports_disconnect(&OnVirtual);
}

#[test]
fn steering_range_must_stay_inside_a_quarter_turn() {
    let r = support::cobot_rig(&OnVirtual, true, false);
    let mut l = support::wheel_limits();
    l.position = Bounds::try_new(-1.6, 1.6).unwrap();
    let s = Cia402Servo::open_on_network(
        &r.net,
        support::cobot_drive_config("w0", support::WHEEL_NODE, l, &OnVirtual),
        r.cell.clock(),
    )
    .unwrap();
    let e = Cia402Wheel::new(s).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::InvalidCommand, "{e}");
}

#[test]
fn a_wheel_needs_cyclic_synchronous_position() {
    let r = support::cobot_rig(&OnVirtual, true, false);
    let cfg = Cia402Config {
        position_mode: PositionMode::Profile,
        ..support::cobot_drive_config(
            "w0",
            support::WHEEL_NODE,
            support::wheel_limits(),
            &OnVirtual,
        )
    };
    let s = Cia402Servo::open_on_network(&r.net, cfg, r.cell.clock()).unwrap();
    let e = Cia402Wheel::new(s).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::InvalidCommand, "{e}");
    assert!(e.to_string().contains("cyclic synchronous"), "{e}");
}

// ----- over slcan ---------------------------------------------------------

#[test]
fn slcan_wheel_and_cylinder_conform_on_one_bus() {
    support::wheel_and_cylinder_conform(&OnSlcan::LAWICEL);
}

#[test]
fn slcan_wheel_reports_disconnect() {
    support::wheel_reports_disconnect(&OnSlcan::LAWICEL);
}

#[test]
fn slcan_cylinder_reports_disconnect() {
    support::cylinder_reports_disconnect(&OnSlcan::LAWICEL);
}
