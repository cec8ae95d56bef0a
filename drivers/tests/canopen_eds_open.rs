//! The CiA 402 drive and CiA 401 I/O node drivers opened with the node's
//! EDS, over the virtual bus against the emulated devices: the shipped EDS
//! opens; an EDS of another product is refused by the identity check
//! before anything is configured; an EDS that lacks, or does not let a PDO
//! carry, an object the driver maps is refused by the mapping check before
//! any PDO is written; without an EDS the drivers open as before.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use hotcell_can::canopen::{NmtState, NodeId};
use hotcell_can::eds::{CIA401_IO_EDS, CIA402_DRIVE_EDS, MappingError, ObjectDictionary};
use hotcell_drivers::can::{VirtualBus, VirtualBusConfig};
use hotcell_drivers::canopen::PdoKind;
use hotcell_drivers::canopen::network::{CanNetwork, NetworkConfig, NodeOptions};
use hotcell_drivers::cia401::{Cia401Config, Cia401Error, Cia401Node, Cia401Projector};
use hotcell_drivers::cia402::{Cia402Error, Cia402Servo};
use hotcell_hal::servo::{Servo, ServoPosition};
use hotcell_hal::{Device, Error, ErrorKind, Health};
use hotcell_sim::emulate::cia401::{Cia401Emulator, Cia401EmulatorConfig};
use hotcell_sim::emulate::cia402::Cia402Emulator;
use hotcell_sim::{Mount, SimCell, SimServo};
use nalgebra::Isometry3;
use support::{IO_HB_TIMEOUT, IO_NODE, OnVirtual, Transport};

const DRIVE: u8 = 5;

fn drive_node() -> NodeId {
    NodeId::try_new(DRIVE).unwrap()
}

/// `text` without object `index` (its section, its sub-index sections and
/// its line in the object lists).
fn without_object(text: &str, index: &str) -> String {
    let own = format!("[{index}]");
    let sub = format!("[{index}sub");
    let listed = format!("=0x{index}");
    let mut out = String::new();
    let mut skipping = false;
    for line in text.lines() {
        if line.starts_with('[') {
            skipping = line.eq_ignore_ascii_case(&own)
                || line
                    .to_ascii_lowercase()
                    .starts_with(&sub.to_ascii_lowercase());
        }
        if skipping || line.ends_with(&listed) {
            continue;
        }
        out.push_str(line);
        out.push('\n');
    }
    assert_ne!(out.len(), text.len(), "{index} not in the EDS");
    out
}

/// `text` with `key=old` replaced by `key=new` in section `section`.
fn with_value(text: &str, section: &str, key: &str, old: &str, new: &str) -> String {
    let head = format!("[{section}]");
    let mut out = String::new();
    let mut inside = false;
    let mut done = false;
    for line in text.lines() {
        if line.starts_with('[') {
            inside = line == head;
        }
        if inside && line == format!("{key}={old}") {
            out.push_str(&format!("{key}={new}"));
            done = true;
        } else {
            out.push_str(line);
        }
        out.push('\n');
    }
    assert!(done, "[{section}] {key}={old} not in the EDS");
    out
}

fn dictionary(text: &str, node: u8) -> ObjectDictionary {
    ObjectDictionary::parse(text, Some(NodeId::try_new(node).unwrap())).unwrap()
}

/// The emulated drive at node 5 (joints at 0.3 rad) on a virtual bus.
fn drive_rig() -> (SimCell, VirtualBus, Cia402Emulator<SimServo>) {
    let cell = support::arm_cell(|_| 0.3);
    let bus = VirtualBus::new(cell.clock(), VirtualBusConfig::default());
    let stepper = cell.clone();
    let emu = Cia402Emulator::new(
        &bus,
        cell.servo("j0").unwrap(),
        move |dt| stepper.step(dt),
        support::servo_emu_config(drive_node()),
    );
    (cell, bus, emu)
}

fn open_drive(
    eds: Option<&ObjectDictionary>,
) -> (
    Result<
        Cia402Servo<hotcell_drivers::can::VirtualEndpoint, hotcell_hal::ManualClock>,
        Cia402Error,
    >,
    Cia402Emulator<SimServo>,
    SimCell,
) {
    let (cell, bus, emu) = drive_rig();
    let cfg = support::servo_config("j0", drive_node(), &OnVirtual);
    let d = Cia402Servo::open_with_eds(bus.endpoint(), cfg, cell.clock(), eds);
    (d, emu, cell)
}

#[test]
fn a_drive_opens_with_its_shipped_eds_and_moves() {
    let eds = dictionary(CIA402_DRIVE_EDS, DRIVE);
    let (d, emu, _cell) = open_drive(Some(&eds));
    let mut d = d.unwrap();
    assert_eq!(emu.nmt_state(), NmtState::Operational);
    assert_eq!(d.health(), Health::Ok);
    assert_eq!(d.info().model, "hotcell emulated CiA 402 drive");
    assert!((d.state().unwrap().position - 0.3).abs() < 1e-6);
    d.enable().unwrap();
    d.command_position(0.35).unwrap();
}

#[test]
fn a_drive_opens_with_its_eds_on_a_network() {
    let eds = dictionary(CIA402_DRIVE_EDS, DRIVE);
    let (cell, bus, emu) = drive_rig();
    let net = CanNetwork::new(bus.endpoint(), cell.clock(), NetworkConfig::default());
    let cfg = support::servo_config("j0", drive_node(), &OnVirtual);
    let mut d = Cia402Servo::open_on_network_with_eds(&net, cfg, cell.clock(), Some(&eds)).unwrap();
    assert_eq!(emu.nmt_state(), NmtState::Operational);
    net.cycle().unwrap();
    assert!((d.state().unwrap().position - 0.3).abs() < 1e-6);
}

#[test]
fn a_drive_of_another_product_is_refused_before_it_is_configured() {
    let text = CIA402_DRIVE_EDS.replace("ProductNumber=0x00000402", "ProductNumber=0x00000403");
    let eds = dictionary(&text, DRIVE);
    let (d, emu, _cell) = open_drive(Some(&eds));
    let e = d.unwrap_err();
    assert!(matches!(e, Cia402Error::Identity { .. }), "{e:?}");
    assert_eq!(e.kind(), ErrorKind::InvalidData);
    let t = e.to_string();
    assert!(
        t.contains("node 5 is vendor 0x00000DEA product 0x00000402"),
        "{t}"
    );
    assert!(
        t.contains("its EDS says vendor 0x00000DEA product 0x00000403"),
        "{t}"
    );
    // Neither mapped nor started.
    assert_eq!(emu.nmt_state(), NmtState::PreOperational);

    // A device type of another profile variant in the EDS is refused too.
    let text = with_value(
        CIA402_DRIVE_EDS,
        "1000",
        "DefaultValue",
        "0x00020192",
        "0x00010192",
    );
    let (d, _emu, _cell) = open_drive(Some(&dictionary(&text, DRIVE)));
    let t = d.unwrap_err().to_string();
    assert!(t.contains("device type 0x00020192, its EDS says"), "{t}");
    assert!(t.ends_with("device type 0x00010192"), "{t}");
}

#[test]
fn an_eds_without_the_position_actual_value_refuses_the_mapping() {
    let eds = dictionary(&without_object(CIA402_DRIVE_EDS, "6064"), DRIVE);
    let (d, emu, _cell) = open_drive(Some(&eds));
    let e = d.unwrap_err();
    match &e {
        Cia402Error::EdsMapping {
            kind,
            number,
            source,
            ..
        } => {
            assert_eq!((*kind, *number), (PdoKind::Tpdo, 1));
            assert_eq!(
                *source,
                MappingError::NoObject {
                    index: 0x6064,
                    sub: 0
                }
            );
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(e.kind(), ErrorKind::InvalidCommand);
    let t = e.to_string();
    assert!(t.contains("TPDO1"), "{t}");
    assert!(t.contains("6064:00"), "{t}");
    assert_eq!(emu.nmt_state(), NmtState::PreOperational);
}

#[test]
fn an_eds_where_the_target_position_is_not_mappable_refuses_the_mapping() {
    let text = with_value(CIA402_DRIVE_EDS, "607A", "PDOMapping", "1", "0");
    let (d, _emu, _cell) = open_drive(Some(&dictionary(&text, DRIVE)));
    match d.unwrap_err() {
        Cia402Error::EdsMapping {
            kind: PdoKind::Rpdo,
            number: 1,
            source: MappingError::NotMappable { index, sub },
            ..
        } => assert_eq!((index, sub), (0x607A, 0)),
        other => panic!("{other:?}"),
    }
}

#[test]
fn without_an_eds_a_drive_opens_as_before() {
    // The EDS of another product refuses this drive; none does not check.
    let (d, emu, _cell) = open_drive(None);
    let mut d = d.unwrap();
    assert_eq!(emu.nmt_state(), NmtState::Operational);
    assert_eq!(d.health(), Health::Ok);
}

// ----- the CiA 401 I/O node ---------------------------------------------------

fn open_projector(
    eds: Option<&ObjectDictionary>,
) -> Result<
    Cia401Projector<
        hotcell_drivers::canopen::network::NodePort<hotcell_drivers::can::VirtualEndpoint>,
        hotcell_hal::ManualClock,
    >,
    Cia401Error,
> {
    let cell = SimCell::builder(5)
        .projector(
            "proj",
            Mount::World(Isometry3::identity()),
            support::pattern(),
        )
        .build()
        .unwrap();
    let bus = VirtualBus::new(cell.clock(), VirtualBusConfig::default());
    let node = NodeId::try_new(IO_NODE).unwrap();
    let _emu = Cia401Emulator::new(
        &bus,
        cell.projector("proj").unwrap(),
        Cia401EmulatorConfig {
            node,
            ..Cia401EmulatorConfig::default()
        },
    )
    .unwrap();
    let net = CanNetwork::new(bus.endpoint(), cell.clock(), NetworkConfig::default());
    let port = net
        .port(
            node,
            NodeOptions {
                heartbeat_timeout: Some(IO_HB_TIMEOUT),
            },
        )
        .unwrap();
    let cfg = Cia401Config {
        name: "proj".into(),
        node_id: node,
        heartbeat_timeout: IO_HB_TIMEOUT,
        sdo_timeout: OnVirtual.sdo_timeout(),
    };
    let io = Cia401Node::open_with_eds(port, cfg, cell.clock(), eds)?;
    Cia401Projector::new(io, support::wiring(), support::pattern())
}

#[test]
fn an_io_node_opens_with_its_shipped_eds() {
    let eds = dictionary(CIA401_IO_EDS, IO_NODE);
    let mut p = open_projector(Some(&eds)).unwrap();
    assert_eq!(p.health(), Health::Ok);
    assert!(open_projector(None).is_ok());
}

#[test]
fn an_io_node_of_another_product_is_refused() {
    let text = CIA401_IO_EDS.replace("ProductNumber=0x00000401", "ProductNumber=0x00000402");
    let e = open_projector(Some(&dictionary(&text, IO_NODE))).unwrap_err();
    assert!(matches!(e, Cia401Error::Identity { .. }), "{e:?}");
    assert_eq!(e.kind(), ErrorKind::InvalidData);
    let t = e.to_string();
    assert!(
        t.contains("node 20 is vendor 0x00000DEA product 0x00000401"),
        "{t}"
    );
    assert!(
        t.contains("its EDS says vendor 0x00000DEA product 0x00000402"),
        "{t}"
    );
}

#[test]
fn an_io_node_eds_without_the_analogue_output_refuses_the_mapping() {
    let e = open_projector(Some(&dictionary(
        &without_object(CIA401_IO_EDS, "6411"),
        IO_NODE,
    )))
    .unwrap_err();
    match &e {
        Cia401Error::EdsMapping { source, .. } => assert_eq!(
            *source,
            MappingError::NoObject {
                index: 0x6411,
                sub: 1
            }
        ),
        other => panic!("{other:?}"),
    }
    assert!(e.to_string().contains("6411:01"), "{e}");
}
