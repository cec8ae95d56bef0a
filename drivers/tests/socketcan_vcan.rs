//! The SocketCAN transport on a real kernel's `vcan` interface: frame round
//! trips between sockets, error frames, acceptance filters, the interface
//! going down and up, and the CiA 402 servo driver through the HAL servo
//! conformance suite against the emulated drive
//! (`hotcell_sim::emulate::cia402`) bridged from its in-process virtual bus
//! onto `vcan0`; then the cobot's wheel and cylinder drives and the
//! projector's CiA 401 I/O node through theirs, on the rigs that
//! `cia402_cobot.rs` and `cia401_projector.rs` run on the virtual bus and
//! over slcan (`support`).
//!
//! These need a kernel with `vcan` and an interface `vcan0` that is up
//! (`HOTCELL_VCAN` names another), as root (the tests set the interface
//! down and up through netlink). This machine's kernel has none, so they
//! are ignored here; `scripts/vm/test.sh` runs them in a VM with Debian's
//! kernel.
//!
//! Time: the driver stamps and times heartbeats on the cell's manual clock,
//! which the harness steps through the emulator, while its waits for
//! answers (SDO, the TPDOs after SYNC) are wall time: the emulated drive
//! now answers from the bridge thread, asynchronously, so those timeouts
//! are generous. The harness's `advance` flushes the bridge, so frames the
//! emulator sends from it (heartbeats, EMCY) are on vcan before the
//! driver's next read, as on the virtual bus.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use core::time::Duration;

use hotcell_can::canopen::NodeId;
use hotcell_drivers::can::socketcan::{AcceptanceFilter, SocketCan, error_class};
use hotcell_drivers::can::{BusError, BusState, CanBus, CanFrame, CanId};
use hotcell_drivers::cia402::Cia402Servo;
use hotcell_hal::conformance::{Harness, servo};
use hotcell_hal::servo::Servo;
use hotcell_hal::{Device, Error, ErrorKind, Health, ManualClock, Timestamp};
use socketcan::Socket;
use support::{CYCLE, HB_TIMEOUT, OnVcan, ServoRig, VCAN_WAIT as WAIT, down, iface, run, up};

type Drive = Cia402Servo<SocketCan<ManualClock>, ManualClock>;

fn node() -> NodeId {
    NodeId::try_new(5).unwrap()
}

fn setup() -> (Drive, ServoRig) {
    support::servo_rig(
        &OnVcan,
        node(),
        support::servo_config("j0", node(), &OnVcan),
    )
}

fn tol() -> servo::Tolerance {
    support::servo_tol()
}

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn cia402_opens_and_reads_the_drive() {
    let (mut d, r) = setup();
    let info = d.info();
    assert_eq!(info.model, "hotcell emulated CiA 402 drive");
    assert_eq!(info.serial.as_deref(), Some("0x00000001"));
    assert_eq!(d.health(), Health::Ok);
    let s = d.state().unwrap();
    assert!((s.position - 0.3).abs() < 1e-6, "{s:?}");
    assert!(!d.is_enabled().unwrap());
    let stats = r.wire.bridge_stats();
    assert!(stats.a_to_b > 20 && stats.b_to_a > 20, "{stats:?}");
    assert_eq!(stats.dropped, 0);
}

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn cia402_position() {
    let (mut d, mut h) = setup();
    run(servo::position(&mut d, &mut h, &tol()));
}

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn cia402_velocity() {
    let (mut d, mut h) = setup();
    run(servo::velocity(&mut d, &mut h, &tol()));
}

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn cia402_torque() {
    let (mut d, mut h) = setup();
    run(servo::torque(&mut d, &mut h, &tol()));
}

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn cia402_quick_stop() {
    let (mut d, mut h) = setup();
    run(servo::quick_stop(&mut d, &mut h, &tol()));
}

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn cia402_reports_disconnect() {
    let (mut d, mut h) = setup();
    run(servo::reports_disconnect(&mut d, &mut h, &tol()));
    assert_eq!(d.health(), Health::Disconnected);
    assert_eq!(d.disable().unwrap_err().kind(), ErrorKind::Disconnected);
    // The bridge saw the interface go down too.
    let e = h.wire.take_bridge().stop().unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
    up();
}

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn cia402_heartbeat_loss_is_a_disconnect() {
    let (mut d, mut h) = setup();
    for _ in 0..60 {
        h.advance(CYCLE);
        d.state().unwrap();
    }
    // The node stays on the bus (frames still flow) but falls mute.
    h.emu.set_silent(true);
    let silent_at = h.cell.now();
    let mut lost_at = None;
    for _ in 0..100 {
        h.advance(CYCLE);
        match d.state() {
            Ok(_) => {}
            Err(e) if e.kind() == ErrorKind::Timeout => {}
            Err(e) => {
                assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
                lost_at = Some(h.cell.now());
                break;
            }
        }
    }
    let after = lost_at.expect("loss detected").saturating_since(silent_at);
    assert!(
        after > HB_TIMEOUT / 2 && after <= HB_TIMEOUT + 2 * CYCLE,
        "{after:?}"
    );
    assert_eq!(d.health(), Health::Disconnected);
}

fn pair() -> (SocketCan, SocketCan) {
    up();
    (
        SocketCan::open(&iface()).unwrap(),
        SocketCan::open(&iface()).unwrap(),
    )
}

fn frames() -> Vec<CanFrame> {
    let s = |i| CanId::standard(i).unwrap();
    let e = |i| CanId::extended(i).unwrap();
    vec![
        CanFrame::try_new(s(0x123), &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap(),
        CanFrame::try_new(s(0x000), &[]).unwrap(),
        CanFrame::try_new(s(0x7FF), &[0xAA]).unwrap(),
        CanFrame::try_new(e(0x1ABC_DEF0), &[9, 8, 7]).unwrap(),
        CanFrame::try_new(e(0x0000_0123), &[0; 8]).unwrap(),
        CanFrame::remote(s(0x605), 4).unwrap(),
        CanFrame::remote(e(0x1FFF_FFFF), 0).unwrap(),
        CanFrame::remote(s(0x100), 8).unwrap(),
    ]
}

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn frames_round_trip_between_sockets() {
    let (mut a, mut b) = pair();
    let sent = frames();
    for f in &sent {
        a.send(f).unwrap();
    }
    let mut got = Vec::new();
    let mut last = Timestamp::ZERO;
    while got.len() < sent.len() {
        let rf = b.receive(WAIT).unwrap().expect("frame within 2 s");
        assert!(
            rf.stamp >= last,
            "stamps go back: {} after {last}",
            rf.stamp
        );
        last = rf.stamp;
        got.push(rf.frame);
    }
    assert_eq!(got, sent);
    // Nothing more, and the sender does not hear itself.
    assert_eq!(b.receive(Duration::from_millis(50)).unwrap(), None);
    assert_eq!(a.receive(Duration::ZERO).unwrap(), None);
    // The other way.
    b.send(&sent[3]).unwrap();
    assert_eq!(a.receive(WAIT).unwrap().map(|r| r.frame), Some(sent[3]));
    // A zero wait on an empty queue returns at once; a wait times out.
    assert_eq!(a.receive(Duration::ZERO).unwrap(), None);
    let t = std::time::Instant::now();
    assert_eq!(a.receive(Duration::from_millis(30)).unwrap(), None);
    assert!(t.elapsed() >= Duration::from_millis(30));
    assert_eq!(a.bus_state().unwrap(), BusState::ErrorActive);
    // Error frames are not sendable.
    let e = a
        .send(&CanFrame::Error(hotcell_can::ErrorFrame::new(
            BusError::NoAck,
        )))
        .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::InvalidCommand);
}

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn acceptance_filters() {
    let (mut a, mut b) = pair();
    let s = |i| CanId::standard(i).unwrap();
    let e = |i| CanId::extended(i).unwrap();
    // TPDO1 of any node, and one extended id exactly.
    b.set_filters(&[
        AcceptanceFilter::new(s(0x180), 0x780),
        AcceptanceFilter::exact(e(0x0ABC_0001)),
    ])
    .unwrap();
    let ids = [
        s(0x181),
        s(0x201),
        e(0x181),
        s(0x1FF),
        e(0x0ABC_0001),
        e(0x0ABC_0002),
    ];
    for id in ids {
        a.send(&CanFrame::try_new(id, &[1]).unwrap()).unwrap();
    }
    let marker = CanFrame::try_new(s(0x185), &[0xEE]).unwrap();
    a.send(&marker).unwrap();
    let mut got = Vec::new();
    loop {
        let f = b.receive(WAIT).unwrap().expect("frame").frame;
        if f == marker {
            break;
        }
        got.push(f.id().unwrap());
    }
    assert_eq!(got, [s(0x181), s(0x1FF), e(0x0ABC_0001)]);
    // Nothing at all, then everything again.
    b.set_filters(&[]).unwrap();
    a.send(&marker).unwrap();
    assert_eq!(b.receive(Duration::from_millis(50)).unwrap(), None);
    b.accept_all().unwrap();
    a.send(&CanFrame::try_new(s(0x201), &[]).unwrap()).unwrap();
    assert_eq!(
        b.receive(WAIT).unwrap().and_then(|r| r.frame.id()),
        Some(s(0x201))
    );
}

/// Writes a raw error frame (`CAN_ERR_FLAG`) on the interface, as a
/// controller driver would report one.
fn inject(raw: &socketcan::CanSocket, class: u32, data: &[u8]) {
    let f = socketcan::CanErrorFrame::new_error(class, data).unwrap();
    raw.write_frame(&socketcan::CanFrame::Error(f)).unwrap();
}

fn next(a: &mut SocketCan) -> BusError {
    match a.receive(WAIT).unwrap().expect("frame").frame {
        CanFrame::Error(e) => e.error(),
        other => panic!("not an error frame: {other}"),
    }
}

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn error_frames_are_decoded_and_tracked() {
    let (mut a, _b) = pair();
    let raw = socketcan::CanSocket::open(&iface()).unwrap();
    // TX passive.
    inject(&raw, error_class::CONTROLLER, &[0, 0x20]);
    assert_eq!(next(&mut a), BusError::Controller(0x20));
    assert_eq!(a.bus_state().unwrap(), BusState::ErrorPassive);
    inject(&raw, error_class::BUS_OFF, &[]);
    assert_eq!(next(&mut a), BusError::BusOff);
    assert_eq!(a.bus_state().unwrap(), BusState::BusOff);
    // Still bus-off until restarted.
    inject(&raw, error_class::CONTROLLER, &[0, 0x40]);
    assert_eq!(next(&mut a), BusError::Controller(0x40));
    assert_eq!(a.bus_state().unwrap(), BusState::BusOff);
    inject(&raw, error_class::RESTARTED, &[]);
    assert_eq!(next(&mut a), BusError::Restarted);
    assert_eq!(a.bus_state().unwrap(), BusState::ErrorActive);
    // One frame, several causes: each comes out, in class order.
    inject(
        &raw,
        error_class::LOST_ARBITRATION | error_class::NO_ACK,
        &[12],
    );
    assert_eq!(next(&mut a), BusError::LostArbitration { bit: 12 });
    assert_eq!(next(&mut a), BusError::NoAck);
    assert_eq!(a.error_frames(), 5);
    // Masked out: only bus-off reaches the socket.
    a.set_error_mask(error_class::BUS_OFF).unwrap();
    inject(&raw, error_class::NO_ACK, &[]);
    inject(&raw, error_class::BUS_OFF, &[]);
    assert_eq!(next(&mut a), BusError::BusOff);
    a.set_error_mask(0).unwrap();
    inject(&raw, error_class::BUS_OFF, &[]);
    assert_eq!(a.receive(Duration::from_millis(50)).unwrap(), None);
}

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn interface_down_is_a_disconnect_and_up_again_reopens() {
    let (mut a, mut b) = pair();
    let f = CanFrame::standard(0x321, &[1]).unwrap();
    a.send(&f).unwrap();
    assert_eq!(b.receive(WAIT).unwrap().map(|r| r.frame), Some(f));
    down();
    let e = a.send(&f).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
    assert!(e.to_string().contains(&iface()), "{e}");
    // The receiver is told too.
    let e = b.receive(WAIT).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
    up();
    let (mut a, mut b) = pair();
    a.send(&f).unwrap();
    assert_eq!(b.receive(WAIT).unwrap().map(|r| r.frame), Some(f));
}

// ----- the cobot's drives and the projector's I/O node on vcan ------------

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn wheel_and_cylinder_conform_on_vcan() {
    support::wheel_and_cylinder_conform(&OnVcan);
}

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn wheel_reports_disconnect_on_vcan() {
    support::wheel_reports_disconnect(&OnVcan);
}

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn cylinder_reports_disconnect_on_vcan() {
    support::cylinder_reports_disconnect(&OnVcan);
}

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn projector_opens_and_switches_on_vcan() {
    support::projector_opens_and_switches(&OnVcan);
}

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn projector_switching_conforms_on_vcan() {
    support::projector_switching(&OnVcan);
}

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn projector_reports_disconnect_on_vcan() {
    support::projector_reports_disconnect(&OnVcan);
}

#[test]
#[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
fn emcy_of_one_drive_quick_stops_the_others() {
    support::emcy_quick_stops_the_others(&OnVcan);
}
