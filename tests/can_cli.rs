//! `hotcell emulate cia402|cia401` and `hotcell can …` as an engineer
//! runs them: the emulated node behind an emulated slcan adapter on a pty
//! (host), or bridged to `vcan0` (the VM tests, scripts/vm/test.sh runs
//! them). A pty has one client at a time: the commands run one after the
//! other. Waits are generous wall-time limits (they run out only when
//! something is wrong); nothing asserts on wall time.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::process::{Command, Output};

use hotcell_can::eds::{CIA401_IO_EDS, CIA402_DRIVE_EDS, ObjectDictionary};

const DRIVE_EDS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/can/eds/hotcell-cia402-drive.eds"
);
const IO_EDS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/can/eds/hotcell-cia401-io.eds");

#[path = "support/emulator.rs"]
mod emulator;

use emulator::Emulator;

impl Emulator {
    /// The pty of `--slcan` without a port.
    fn pty(&self) -> String {
        self.after("pty: ")
    }
}

/// `hotcell can --slcan PORT ARGS…` (or `--socketcan`), to completion.
fn can(interface: &[&str], args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .arg("can")
        .args(interface)
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

fn out(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn err(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The command failed (exit 1: the device or the bus said no) with
/// `what` on stderr.
fn refused(o: &Output, what: &str) {
    let e = err(o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains(what), "`{what}` not in: {e}");
}

/// Reading what node `node` does not have fails with its SDO abort: the
/// object `missing` (sub-index 0), and sub-index `sub` of object `index`.
fn missing_entries_abort(at: &[&str], node: &str, missing: &str, [index, sub]: [&str; 2]) {
    let o = can(at, &["sdo", "read", node, missing, "0"]);
    refused(
        &o,
        "abort 0x06020000: object does not exist in the object dictionary",
    );
    let o = can(at, &["sdo", "read", node, index, sub]);
    refused(&o, "abort 0x06090011: sub-index does not exist");
}

/// `dump` of six frames, a SYNC every 50 ms, decoded as `decode` says
/// (`--eds NODE=FILE` or `--read-mappings NODE`).
fn sync_dump(at: &[&str], decode: [&str; 2]) -> String {
    let mut args = vec!["dump", "--count", "6", "--timeout", "30", "--sync", "0.05"];
    args.extend(decode);
    ok(&can(at, &args))
}

fn ok(o: &Output) -> String {
    assert_eq!(
        o.status.code(),
        Some(0),
        "stdout: {}\nstderr: {}",
        out(o),
        err(o)
    );
    out(o)
}

/// The identity the shipped EDS gives the node, as `scan` prints it.
fn identity(eds: &str) -> [String; 3] {
    let od = ObjectDictionary::parse(eds, None).unwrap();
    let d = od.device_info();
    [
        format!("0x{:08X}", d.vendor_number.unwrap()),
        format!("0x{:08X}", d.product_number.unwrap()),
        format!("0x{:08X}", d.revision_number.unwrap()),
    ]
}

fn scan_row(text: &str, node: u8) -> String {
    text.lines()
        .find(|l| l.split_whitespace().next() == Some(&node.to_string()))
        .unwrap_or_else(|| panic!("node {node} not in the scan:\n{text}"))
        .to_owned()
}

#[test]
fn commissioning_an_emulated_cia402_drive_over_slcan() {
    let emu = Emulator::spawn(&["emulate", "cia402", "--slcan", "--node", "5"]);
    let pty = emu.pty();
    let at: &[&str] = &["--slcan", &pty];

    // scan: node 5, pre-operational, with the EDS's identity.
    let o = can(at, &["scan", "--timeout", "1"]);
    let text = ok(&o);
    let row = scan_row(&text, 5);
    assert!(row.contains("pre-operational"), "{row}");
    assert!(row.contains("0x00020192"), "device type: {row}");
    for id in identity(CIA402_DRIVE_EDS) {
        assert!(row.contains(&id), "{id} not in {row}");
    }
    assert!(text.contains("1 node(s)"), "{text}");

    // sdo read, typed by the EDS, by --type, and untyped.
    let vendor = ObjectDictionary::parse(CIA402_DRIVE_EDS, None)
        .unwrap()
        .device_info()
        .vendor_number
        .unwrap();
    let o = can(at, &["sdo", "read", "5", "0x1018", "1", "--eds", DRIVE_EDS]);
    assert_eq!(ok(&o).trim(), format!("{vendor} (0x{vendor:08X})"));
    let o = can(at, &["sdo", "read", "5", "0x1018", "1"]);
    assert_eq!(
        ok(&o).trim(),
        vendor.to_le_bytes().map(|b| format!("{b:02x}")).join(" ")
    );
    let o = can(
        at,
        &[
            "sdo",
            "read",
            "5",
            "0x1008",
            "0",
            "--type",
            "visible_string",
        ],
    );
    assert_eq!(ok(&o).trim(), "hotcell emulated CiA 402 drive");

    // sdo write, read back (a negative target position, typed by the EDS).
    let o = can(
        at,
        &[
            "sdo", "write", "5", "0x607A", "0", "-12345", "--eds", DRIVE_EDS,
        ],
    );
    ok(&o);
    let o = can(at, &["sdo", "read", "5", "24698", "0", "--type", "i32"]);
    assert_eq!(ok(&o).trim(), "-12345");

    // The device says no: exit 1, the abort code and its name on stderr.
    missing_entries_abort(at, "5", "0x1234", ["0x1018", "9"]);
    // No answer at all (no node 6): exit 1 too.
    let o = can(
        at,
        &["--sdo-timeout", "0.2", "sdo", "read", "6", "0x1018", "1"],
    );
    assert_eq!(o.status.code(), Some(1), "{}", err(&o));
    assert!(err(&o).starts_with("timeout: node 6"), "{}", err(&o));
    let o = can(
        at,
        &["sdo", "write", "5", "0x6041", "0", "1", "--type", "u16"],
    );
    refused(&o, "abort 0x06010002: attempt to write a read only object");
    // Bad arguments: exit 2, nothing sent.
    let o = can(
        at,
        &["sdo", "write", "5", "0x6060", "0", "300", "--type", "i8"],
    );
    assert_eq!(o.status.code(), Some(2), "{}", err(&o));
    let o = can(at, &["sdo", "read", "5", "0x1018", "1", "--type", "u128"]);
    assert_eq!(o.status.code(), Some(2), "{}", err(&o));

    // pdo show: the emulator's default mapping, named from the EDS.
    let o = can(at, &["pdo", "show", "5", "--eds", DRIVE_EDS]);
    let text = ok(&o);
    let line = |p: &str| {
        text.lines()
            .find(|l| l.starts_with(p))
            .unwrap_or_else(|| panic!("{p} missing:\n{text}"))
            .to_owned()
    };
    let t1 = line("TPDO1");
    assert!(t1.contains("0x185") && t1.contains(" yes "), "{t1}");
    assert!(
        t1.contains("6041:00:16 (Statusword), 6064:00:32 (Position actual value), 6061:00:8"),
        "{t1}"
    );
    let r1 = line("RPDO1");
    assert!(r1.contains("0x205") && r1.contains("6040:00:16 (Controlword), 607A:00:32"));
    assert!(line("TPDO3").contains(" no "), "{text}");

    // dump decodes the heartbeats.
    let o = can(at, &["dump", "--count", "3", "--timeout", "30"]);
    let text = ok(&o);
    assert_eq!(text.lines().count(), 3, "{text}");
    assert!(
        text.lines()
            .all(|l| l.contains(" 705 [1] 7f") && l.ends_with("heartbeat node 5: pre-operational")),
        "{text}"
    );

    // nmt stop: the heartbeats say stopped, in dump and in scan (where the
    // stopped node no longer answers SDO).
    ok(&can(at, &["nmt", "stop", "5"]));
    let o = can(at, &["dump", "--count", "2", "--timeout", "30"]);
    let text = ok(&o);
    assert!(
        text.lines()
            .all(|l| l.ends_with("heartbeat node 5: stopped")),
        "{text}"
    );
    let o = can(at, &["--sdo-timeout", "0.3", "scan", "--timeout", "1"]);
    let row = scan_row(&ok(&o), 5);
    assert!(
        row.contains("stopped") && row.contains("no answer"),
        "{row}"
    );
    // nmt to all, by name: back to operational.
    ok(&can(at, &["nmt", "start", "all"]));
    let o = can(at, &["dump", "--count", "2", "--timeout", "30"]);
    assert!(
        ok(&o)
            .lines()
            .all(|l| l.ends_with("heartbeat node 5: operational")),
        "{}",
        out(&o)
    );
    // Operational, the drive answers SYNC with its TPDOs: decoded through
    // the EDS's default mapping, or through the mapping read by SDO.
    let eds_arg = format!("5={DRIVE_EDS}");
    let text = sync_dump(at, ["--eds", &eds_arg]);
    assert!(
        text.lines().any(|l| l.contains(" 185 [7] ")
            && l.contains("TPDO1 node 5: Statusword=")
            && l.contains(" Position actual value=0 Modes of operation display=")),
        "{text}"
    );
    assert!(
        text.lines()
            .any(|l| l.contains("TPDO2 node 5: Velocity actual value=0 Torque actual value=0")),
        "{text}"
    );
    let text = sync_dump(at, ["--read-mappings", "5"]);
    assert!(
        text.lines().any(
            |l| l.contains("TPDO1 node 5: 6041:00=") && l.contains(" 6064:00=0 (0x0) 6061:00=")
        ),
        "{text}"
    );
    // Usage errors are exit 2.
    let o = can(at, &["nmt", "stop", "128"]);
    assert_eq!(o.status.code(), Some(2), "{}", err(&o));
}

#[test]
fn an_emulated_cia401_io_node_serves_its_inputs_and_outputs() {
    let emu = Emulator::spawn(&["emulate", "cia401", "--slcan", "--node", "9"]);
    let pty = emu.pty();
    let at: &[&str] = &["--slcan", &pty];
    let o = can(at, &["scan", "--timeout", "1"]);
    let row = scan_row(&ok(&o), 9);
    for id in identity(CIA401_IO_EDS) {
        assert!(row.contains(&id), "{id} not in {row}");
    }
    // Digital inputs: read-only, all off.
    let o = can(at, &["sdo", "read", "9", "0x6000", "1", "--eds", IO_EDS]);
    assert_eq!(ok(&o).trim(), "0 (0x00)");
    let o = can(
        at,
        &["sdo", "write", "9", "0x6000", "1", "1", "--eds", IO_EDS],
    );
    refused(&o, "abort 0x06010002");
    // Digital outputs: written and read back.
    ok(&can(
        at,
        &["sdo", "write", "9", "0x6200", "1", "0x05", "--eds", IO_EDS],
    ));
    let o = can(at, &["sdo", "read", "9", "0x6200", "1", "--eds", IO_EDS]);
    assert_eq!(ok(&o).trim(), "5 (0x05)");
    // An object the node does not have; a sub-index the outputs object
    // does not have.
    missing_entries_abort(at, "9", "0x2FFF", ["0x6200", "0x7F"]);
}

#[test]
fn nothing_on_the_bus_and_no_interface() {
    // An adapter with no node behind it: scan finds nothing (exit 1).
    let emu = Emulator::spawn(&[
        "emulate",
        "cia401",
        "--slcan",
        "--node",
        "3",
        "--heartbeat-ms",
        "0",
    ]);
    let pty = emu.pty();
    let at: &[&str] = &["--slcan", &pty];
    let o = can(at, &["scan", "--timeout", "0.3"]);
    assert_eq!(o.status.code(), Some(1), "{}", out(&o));
    assert!(out(&o).contains("no node heard"), "{}", out(&o));
    // … but probing finds the silent node by SDO.
    let o = can(
        at,
        &["--sdo-timeout", "0.05", "scan", "--timeout", "0", "--probe"],
    );
    let row = scan_row(&ok(&o), 3);
    assert!(row.contains("SDO") && row.contains("0x000F0191"), "{row}");
    // A missing port, a bad EDS: exit 2.
    let o = can(&["--slcan", "/nonexistent/tty"], &["scan"]);
    assert_eq!(o.status.code(), Some(2), "{}", err(&o));
    let o = can(at, &["pdo", "show", "3", "--eds", "/nonexistent.eds"]);
    assert_eq!(o.status.code(), Some(2), "{}", err(&o));
    let o = Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args([
            "emulate",
            "cia402",
            "--slcan",
            "--node",
            "4",
            "--eds",
            "/nonexistent.eds",
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", err(&o));
}

#[test]
fn the_eds_given_is_the_emulated_nodes_dictionary() {
    // The shipped drive EDS with another vendor id and one more object.
    assert!(CIA402_DRIVE_EDS.contains("0x00000DEA"));
    let mut eds = CIA402_DRIVE_EDS.replace("0x00000DEA", "0x00001234");
    eds.push_str(
        "\n[2100]\nParameterName=Commissioning note\nObjectType=0x7\nDataType=0x0007\n\
         AccessType=rw\nDefaultValue=0xCAFE\nPDOMapping=0\n",
    );
    let listed = "[ManufacturerObjects]\nSupportedObjects=1\n1=0x2000\n";
    assert!(eds.contains(listed));
    eds = eds.replace(
        listed,
        "[ManufacturerObjects]\nSupportedObjects=2\n1=0x2000\n2=0x2100\n",
    );
    let dir = std::env::temp_dir().join(format!("hotcell-can-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("drive.eds");
    std::fs::write(&path, &eds).unwrap();
    let path = path.to_str().unwrap();
    let emu = Emulator::spawn(&[
        "emulate", "cia402", "--slcan", "--node", "12", "--eds", path,
    ]);
    let pty = emu.pty();
    let at: &[&str] = &["--slcan", &pty];
    let o = can(at, &["sdo", "read", "12", "0x1018", "1", "--eds", path]);
    assert_eq!(ok(&o).trim(), "4660 (0x00001234)");
    let o = can(at, &["sdo", "read", "12", "0x2100", "0", "--eds", path]);
    assert_eq!(ok(&o).trim(), "51966 (0x0000CAFE)");
}

#[test]
fn the_emulated_adapter_serves_a_serial_port_given() {
    use hotcell_can::CanBus as _;
    use hotcell_drivers::can::{Slcan, SlcanConfig};
    use hotcell_drivers::canopen::SdoClient;
    use serialport::SerialPort as _;

    // A pty pair stands for a serial cable: the emulator serves the slave
    // end, our own slcan driver and SDO client talk on the master end.
    let (mut master, slave) = serialport::TTYPort::pair().unwrap();
    master
        .set_timeout(std::time::Duration::from_millis(100))
        .unwrap();
    let path = slave.name().unwrap();
    let emu = Emulator::spawn(&["emulate", "cia401", "--slcan", &path, "--node", "4"]);
    assert_eq!(
        emu.first_line,
        format!("slcan: serving {path}, cia401 node 4")
    );
    let mut link = Slcan::new(
        master,
        SlcanConfig {
            reply_timeout: std::time::Duration::from_secs(2),
            ..SlcanConfig::default()
        },
    )
    .unwrap();
    let sdo = SdoClient {
        node: hotcell_can::canopen::NodeId::try_new(4).unwrap(),
        timeout: std::time::Duration::from_secs(2),
    };
    let vendor = sdo.upload(&mut link, 0x1018, 1, &mut |_| {}).unwrap();
    let od = ObjectDictionary::parse(CIA401_IO_EDS, None).unwrap();
    assert_eq!(
        vendor,
        od.device_info().vendor_number.unwrap().to_le_bytes()
    );
    // Its heartbeats come through too.
    let hb = loop {
        let rf = link
            .receive(std::time::Duration::from_secs(5))
            .unwrap()
            .expect("a heartbeat");
        if rf.frame.id().map(|i| i.as_raw()) == Some(0x704) {
            break rf.frame;
        }
    };
    assert_eq!(hb.data(), [0x7F]);
    drop(slave);
}

// ----- in the kernel VM -------------------------------------------------------

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn emulated_drive_on_vcan_is_scanned_and_read_over_socketcan() {
    let emu = Emulator::spawn(&["emulate", "cia402", "--socketcan", "vcan0", "--node", "7"]);
    assert!(
        emu.first_line.starts_with("socketcan: vcan0"),
        "{}",
        emu.first_line
    );
    let at: &[&str] = &["--socketcan", "vcan0"];
    let o = can(at, &["scan", "--timeout", "1"]);
    let row = scan_row(&ok(&o), 7);
    for id in identity(CIA402_DRIVE_EDS) {
        assert!(row.contains(&id), "{id} not in {row}");
    }
    let o = can(at, &["sdo", "read", "7", "0x1000", "0", "--eds", DRIVE_EDS]);
    assert_eq!(ok(&o).trim(), "131474 (0x00020192)");
    let o = can(at, &["sdo", "read", "7", "0x1234", "0"]);
    refused(&o, "abort 0x06020000");
    let o = can(at, &["dump", "--count", "2", "--timeout", "30"]);
    assert!(
        ok(&o)
            .lines()
            .all(|l| l.ends_with("heartbeat node 7: pre-operational")),
        "{}",
        out(&o)
    );
}
