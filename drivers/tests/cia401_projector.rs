//! The projector's laser driver on a CiA 401 I/O node (`Cia401Projector`)
//! over a shared CAN network against the emulated I/O node
//! (`hotcell_sim::emulate::cia401`, object dictionary from its EDS) that
//! switches the simulated projector, through the HAL conformance suite: on
//! the virtual bus, and over slcan on a pseudo-terminal pair through the
//! emulated USB-CAN adapter (`socketcan_vcan.rs` runs the same rig over
//! SocketCAN).

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use hotcell_can::canopen::SdoAbortCode;
use hotcell_drivers::can::VirtualEndpoint;
use hotcell_drivers::canopen::SdoError;
use hotcell_drivers::cia401::Cia401Error;
use hotcell_hal::conformance::Harness;
use hotcell_hal::projector::Projector;
use hotcell_hal::{Error, ErrorKind};
use support::{
    IO_HB_TIMEOUT as HB_TIMEOUT, IO_NODE as NODE, OnSlcan, OnVirtual, PROJECTOR_CYCLE as CYCLE,
};

type Proj = support::ProjectorOn<VirtualEndpoint>;

fn setup() -> (Proj, support::ProjectorRig<VirtualEndpoint>) {
    support::projector_rig(&OnVirtual)
}

#[test]
fn opens_and_switches_the_simulated_projector() {
    support::projector_opens_and_switches(&OnVirtual);
}

#[test]
fn switching_conforms() {
    support::projector_switching(&OnVirtual);
}

#[test]
fn reports_disconnect() {
    support::projector_reports_disconnect(&OnVirtual);
}

#[test]
fn other_output_lines_keep_their_state() {
    let (mut p, r) = setup();
    p.node_mut().write_outputs(1, 0b1000_0100).unwrap();
    p.set_enabled(true).unwrap();
    assert_eq!(r.emu.outputs(), 0b1000_0101);
    p.set_enabled(false).unwrap();
    assert_eq!(r.emu.outputs(), 0b1000_0100);
    assert!(!p.is_enabled().unwrap());
}

#[test]
fn inputs_are_read_and_limits_enforced_by_the_node() {
    let (mut p, r) = setup();
    r.emu.set_inputs(0b0000_0001);
    assert_eq!(p.node_mut().read_inputs(1).unwrap(), 1);
    // The EDS's HighLimit / LowLimit of 0x6411:01 are the node's: a value
    // below it is refused with the abort code, named.
    let e = p.node_mut().write_analogue(1, -5).unwrap_err();
    assert!(
        matches!(
            e,
            Cia401Error::Sdo {
                source: SdoError::Abort {
                    code: SdoAbortCode::VALUE_TOO_LOW,
                    ..
                },
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("6411:01"), "{e}");
    // Inputs are read-only.
    let e = p.node_mut().write_outputs(2, 1).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::InvalidCommand, "{e}");
    assert_eq!(r.emu.stats().sdo_aborts, 2);
}

#[test]
fn heartbeat_loss_with_others_on_the_bus_is_a_disconnect() {
    let (mut p, mut h) = setup();
    // Another node keeps acknowledging frames after the I/O node is gone.
    let _other = h.bus.endpoint();
    for _ in 0..20 {
        h.advance(CYCLE);
        p.is_enabled().unwrap();
    }
    h.emu.disconnect();
    h.advance(HB_TIMEOUT + CYCLE);
    let e = p.set_enabled(true).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
    assert!(e.to_string().contains("heartbeat"), "{e}");
    // The network saw it too.
    h.net.poll().unwrap();
    assert!(
        h.net.emergencies().iter().any(|e| e.node.get() == NODE),
        "{:?}",
        h.net.emergencies()
    );
}

#[test]
fn rpdo1_is_mapped_to_the_laser_lines_and_writes_the_outputs() {
    use hotcell_can::canopen::NodeId;
    use hotcell_can::{CanBus as _, CanFrame};
    use hotcell_drivers::canopen::SdoClient;
    use hotcell_hal::projector::ProjectorIntensity as _;
    let (_p, r) = setup();
    let mut tool = r.bus.endpoint();
    // The driver mapped RPDO1 at start-up: 0x6200:01 (8 bit) + 0x6411:01
    // (16 bit), applied on receipt.
    let sdo = SdoClient {
        node: NodeId::try_new(NODE).unwrap(),
        timeout: core::time::Duration::from_millis(100),
    };
    let mut read = |index, sub| {
        let v = sdo.upload(&mut tool, index, sub, &mut |_| {}).unwrap();
        let mut b = [0u8; 4];
        b[..v.len().min(4)].copy_from_slice(&v[..v.len().min(4)]);
        u32::from_le_bytes(b)
    };
    assert_eq!(read(0x1600, 0), 2);
    assert_eq!(read(0x1600, 1), 0x6200_0108);
    assert_eq!(read(0x1600, 2), 0x6411_0110);
    assert_eq!(read(0x1400, 2), 255);
    // Another master's RPDO in that layout switches the projector.
    tool.send(&CanFrame::standard(0x200 + u16::from(NODE), &[0b1, 0x00, 0x40]).unwrap())
        .unwrap();
    assert_eq!(r.emu.outputs(), 1);
    assert_eq!(r.emu.analogue_output(1), 0x4000);
    let mut sim = r.cell.projector("proj").unwrap();
    assert!(sim.is_enabled().unwrap());
    assert!((sim.intensity().unwrap() - 0.5).abs() < 1e-4);
}

// ----- over slcan ---------------------------------------------------------

#[test]
fn slcan_opens_and_switches_the_simulated_projector() {
    support::projector_opens_and_switches(&OnSlcan::LAWICEL);
}

#[test]
fn slcan_switching_conforms() {
    support::projector_switching(&OnSlcan::LAWICEL);
}

#[test]
fn slcan_reports_disconnect() {
    support::projector_reports_disconnect(&OnSlcan::LAWICEL);
}
