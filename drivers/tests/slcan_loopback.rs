//! The slcan transport over a pseudo-terminal pair to the emulated USB-CAN
//! adapter (`hotcell_sim::emulate::slcan`), which bridges to a virtual bus:
//! first on its own (frames both ways, garbage, BEL replies, bus-off, a
//! hung-up line, the dialects), then carrying the CiA 402 servo driver to
//! the emulated drive through the HAL servo conformance suite.
//!
//! Unlike the lockstep virtual-bus test, the drive's answers arrive
//! asynchronously through the adapter's thread; the driver's waits are
//! generous wall-time timeouts (they only run out when something is
//! wrong), and nothing here asserts on wall time.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use core::time::Duration;

use hotcell_can::canopen::NodeId;
use hotcell_can::slcan::{Bitrate, Command, DecodeError, Dialect};
use hotcell_drivers::can::{
    BusState, CanBus, CanFrame, Slcan, SlcanConfig, SlcanError, VirtualBus, VirtualBusConfig,
};
use hotcell_drivers::canopen::SdoClient;
use hotcell_drivers::cia402::{Cia402Config, Cia402Servo};
use hotcell_hal::conformance::{Harness, servo};
use hotcell_hal::servo::{Servo, ServoPosition};
use hotcell_hal::{Device, Error, ErrorKind, FaultCode, Health, ManualClock, Timestamp};
use hotcell_sim::{FaultKind, FaultSpec};
use serialport::TTYPort;
use support::{
    CYCLE, HB_TIMEOUT, OnSlcan, SLCAN_WAIT as WAIT, ServoRig as Rig, run, sample_frames as frames,
    slcan_adapter as adapter, slcan_line as line, slcan_link_config as link_config,
};

type Link = Slcan<TTYPort, ManualClock>;
type Drive = Cia402Servo<Link, ManualClock>;

// ----- the transport alone ------------------------------------------------

fn recv(link: &mut Link) -> hotcell_drivers::can::ReceivedFrame {
    link.receive(WAIT)
        .unwrap()
        .expect("a frame within the wait")
}

#[test]
fn frames_cross_in_both_directions_with_adapter_timestamps() {
    let mut l = line(Dialect::Lawicel, true);
    assert_eq!(l.link.version().unwrap(), "1013");
    for f in frames() {
        l.link.send(&f).unwrap();
        assert_eq!(l.peer.receive(Duration::ZERO).unwrap().unwrap().frame, f);
    }
    // Stamped on the adapter's clock (the bus clock here), unwrapped across
    // the 60 s wrap of the millisecond counter.
    for (i, f) in frames().into_iter().enumerate() {
        l.clock.advance(Duration::from_millis(25_000));
        l.peer.send(&f).unwrap();
        let r = recv(&mut l.link);
        assert_eq!(r.frame, f);
        let want = 25_000 * (i as u64 + 1);
        assert_eq!(
            r.stamp,
            Timestamp::from_nanos(want * 1_000_000),
            "frame {i}"
        );
    }
    assert_eq!(l.link.receive(Duration::ZERO).unwrap(), None);
    assert_eq!(l.link.bus_state().unwrap(), BusState::ErrorActive);
}

#[test]
fn garbage_and_truncated_lines_are_typed_errors_and_the_link_resynchronises() {
    let mut l = line(Dialect::Lawicel, false);
    let mut garbage = b"t12\rq!\rt1232AA\x07t9990\rt1239\r".to_vec();
    garbage.extend_from_slice(&[b'x'; 300]);
    garbage.push(b'\r');
    l.handle.inject(&garbage);
    l.peer
        .send(&CanFrame::standard(0x181, &[7]).unwrap())
        .unwrap();
    let mut errors = Vec::new();
    let good = loop {
        match l.link.receive(WAIT) {
            Ok(Some(rf)) => break rf,
            Ok(None) => panic!("nothing after {errors:?}"),
            Err(SlcanError::Decode { source }) => errors.push(source),
            Err(e) => panic!("{e}"),
        }
    };
    assert_eq!(good.frame, CanFrame::standard(0x181, &[7]).unwrap());
    assert!(
        matches!(errors[0], DecodeError::Length { got: 3, .. }),
        "{errors:?}"
    );
    assert_eq!(errors[1], DecodeError::Unknown { first: b'q' });
    assert_eq!(errors[2], DecodeError::Truncated { len: 7 });
    assert!(matches!(errors[3], DecodeError::Id { .. }), "{errors:?}");
    assert!(
        matches!(errors[4], DecodeError::Dlc { dlc: 9, .. }),
        "{errors:?}"
    );
    assert_eq!(errors[5], DecodeError::Overlong { max: 40 });
    assert_eq!(errors.len(), 6);
    let e = SlcanError::Decode { source: errors[0] };
    assert_eq!(e.kind(), ErrorKind::Protocol);
    // The BEL that cut a line short was nobody's answer.
    assert_eq!(l.link.stale_replies(), 1);
    // The next transaction succeeds.
    l.link.send(&frames()[2]).unwrap();
    assert_eq!(
        l.peer.receive(Duration::ZERO).unwrap().unwrap().frame,
        frames()[2]
    );
    // Garbage without a terminator swallows the next reply: a timeout, then
    // the link is back.
    let mut l = line(Dialect::Lawicel, false);
    l.handle.inject(b"#@!");
    let e = l.link.send(&frames()[0]).unwrap_err();
    assert!(
        matches!(e.kind(), ErrorKind::Protocol | ErrorKind::Timeout),
        "{e}"
    );
    // Drain the decode error of the merged line, if it was queued.
    while let Err(e) = l.link.receive(Duration::from_millis(20)) {
        assert_eq!(e.kind(), ErrorKind::Protocol, "{e}");
    }
    l.link.send(&frames()[1]).unwrap();
    let mut seen = Vec::new();
    while let Some(rf) = l.peer.receive(Duration::ZERO).unwrap() {
        seen.push(rf.frame);
    }
    assert_eq!(seen.last(), Some(&frames()[1]));
}

#[test]
fn a_bel_reply_is_a_typed_error_naming_the_command() {
    let mut l = line(Dialect::Lawicel, false);
    // Lawicel refuses a bitrate change while the channel is open.
    let e = l
        .link
        .command(&Command::SetBitrate(Bitrate::K125))
        .unwrap_err();
    assert!(
        matches!(
            e,
            SlcanError::Refused {
                command: "S (set bitrate)"
            }
        ),
        "{e}"
    );
    assert_eq!(e.kind(), ErrorKind::Protocol);
    assert!(e.to_string().contains("S (set bitrate)"), "{e}");
    // Closed, frames are refused by BEL.
    l.link.command(&Command::Close).unwrap();
    let e = l.link.send(&frames()[0]).unwrap_err();
    assert!(
        matches!(
            e,
            SlcanError::Refused {
                command: "t (transmit)"
            }
        ),
        "{e}"
    );
    l.link.command(&Command::Open).unwrap();
    l.link.send(&frames()[0]).unwrap();
}

#[test]
fn bus_off_and_error_passive_come_from_the_status_flags() {
    // CANable reports bus off (bit 4): a refused frame says why.
    let mut l = line(Dialect::Canable, false);
    l.handle.set_bus_off(true);
    let e = l.link.send(&frames()[0]).unwrap_err();
    assert!(matches!(e, SlcanError::BusOff { .. }), "{e}");
    assert_eq!(e.kind(), ErrorKind::Disconnected);
    assert_eq!(l.link.bus_state().unwrap(), BusState::BusOff);
    // Restarted, it transmits again.
    l.handle.set_bus_off(false);
    l.link.send(&frames()[0]).unwrap();
    assert_eq!(l.link.bus_state().unwrap(), BusState::ErrorActive);
    assert_eq!(
        l.peer.receive(Duration::ZERO).unwrap().unwrap().frame,
        frames()[0]
    );

    // Lawicel has no bus-off bit: the same controller shows error passive
    // and the BEL stays a refusal.
    let mut l = line(Dialect::Lawicel, false);
    l.handle.set_bus_off(true);
    let e = l.link.send(&frames()[0]).unwrap_err();
    assert!(matches!(e, SlcanError::Refused { .. }), "{e}");
    assert_eq!(l.link.bus_state().unwrap(), BusState::ErrorPassive);

    // Alone on the bus: frames are queued (acknowledged) but nobody acks
    // them on the wire; the transmit error counter climbs to passive.
    let mut l = line(Dialect::Lawicel, false);
    drop(l.peer);
    for _ in 0..16 {
        l.link.send(&frames()[0]).unwrap();
    }
    let flags = l.link.status().unwrap();
    assert!(flags.bus_error() && flags.error_passive(), "{flags}");
    assert_eq!(l.link.bus_state().unwrap(), BusState::ErrorPassive);
}

#[test]
fn a_hung_up_line_is_a_latched_disconnect() {
    let mut l = line(Dialect::Lawicel, false);
    l.peer.send(&frames()[0]).unwrap();
    assert_eq!(recv(&mut l.link).frame, frames()[0]);
    l.handle.disconnect().unwrap();
    assert!(!l.handle.is_running());
    let e = l.link.receive(WAIT).unwrap_err();
    assert!(matches!(e, SlcanError::Disconnected { .. }), "{e}");
    assert_eq!(e.kind(), ErrorKind::Disconnected);
    let e = l.link.send(&frames()[0]).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
    assert_eq!(
        l.link.bus_state().unwrap_err().kind(),
        ErrorKind::Disconnected
    );
}

#[test]
fn silent_firmware_opens_and_carries_frames_without_replies() {
    let mut l = line(Dialect::Silent, false);
    for f in frames() {
        l.link.send(&f).unwrap();
    }
    // No acknowledgements to wait for: the frames arrive in their own time.
    let mut got = Vec::new();
    for _ in 0..100 {
        while let Some(rf) = l.peer.receive(Duration::from_millis(10)).unwrap() {
            got.push(rf.frame);
        }
        if got.len() == frames().len() {
            break;
        }
    }
    // Sent at the same bus instant: the bus delivers them by priority.
    assert_eq!(got.len(), frames().len());
    assert!(frames().iter().all(|f| got.contains(f)), "{got:?}");
    l.peer.send(&frames()[3]).unwrap();
    assert_eq!(recv(&mut l.link).frame, frames()[3]);
    assert!(matches!(
        l.link.bus_state().unwrap_err(),
        SlcanError::NoStatus(Dialect::Silent)
    ));
}

#[test]
fn unsupported_bitrates_are_refused_before_sending() {
    let clock = ManualClock::new();
    let bus = VirtualBus::new(clock.clone(), VirtualBusConfig::default());
    let (port, handle) = adapter(&bus, Dialect::Lawicel, None);
    let e = Slcan::new(
        port,
        SlcanConfig {
            bitrate: 750_000,
            ..link_config(Dialect::Lawicel)
        },
    )
    .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::InvalidCommand, "{e}");
    assert_eq!(handle.stats().commands + handle.stats().refused, 0);
}

// ----- the CiA 402 drive over the adapter ---------------------------------

fn node() -> NodeId {
    NodeId::try_new(5).unwrap()
}

fn config() -> Cia402Config {
    support::servo_config("j0", node(), &OnSlcan::LAWICEL)
}

fn setup_with(dialect: Dialect, pacing: Option<u32>, cfg: Cia402Config) -> (Drive, Rig) {
    support::servo_rig(&OnSlcan { dialect, pacing }, node(), cfg)
}

fn setup() -> (Drive, Rig) {
    setup_with(Dialect::Lawicel, None, config())
}

fn tol() -> servo::Tolerance {
    support::servo_tol()
}

#[test]
fn opens_and_reads_the_drive() {
    let (mut d, r) = setup();
    assert_eq!(d.info().model, "hotcell emulated CiA 402 drive");
    assert_eq!(d.health(), Health::Ok);
    let s = d.state().unwrap();
    assert!((s.position - 0.3).abs() < 1e-6, "{s:?}");
    let stats = r.wire.adapter().stats();
    assert!(stats.sent > 10 && stats.forwarded > 10, "{stats:?}");
    assert_eq!(stats.refused, 1, "only the first C (already closed)");
}

#[test]
fn position() {
    let (mut d, mut h) = setup();
    run(servo::position(&mut d, &mut h, &tol()));
}

#[test]
fn velocity() {
    let (mut d, mut h) = setup();
    run(servo::velocity(&mut d, &mut h, &tol()));
}

#[test]
fn torque() {
    let (mut d, mut h) = setup();
    run(servo::torque(&mut d, &mut h, &tol()));
}

#[test]
fn quick_stop() {
    let (mut d, mut h) = setup();
    run(servo::quick_stop(&mut d, &mut h, &tol()));
}

#[test]
fn reports_disconnect() {
    let (mut d, mut h) = setup();
    run(servo::reports_disconnect(&mut d, &mut h, &tol()));
    assert_eq!(d.health(), Health::Disconnected);
    assert_eq!(d.disable().unwrap_err().kind(), ErrorKind::Disconnected);
}

#[test]
fn whole_suite_in_sequence_on_a_canable() {
    let (mut d, mut h) = setup_with(Dialect::Canable, None, config());
    let tol = tol();
    run(servo::position(&mut d, &mut h, &tol));
    run(servo::velocity(&mut d, &mut h, &tol));
    run(servo::torque(&mut d, &mut h, &tol));
    run(servo::quick_stop(&mut d, &mut h, &tol));
    run(servo::position(&mut d, &mut h, &tol));
    run(servo::reports_disconnect(&mut d, &mut h, &tol));
}

#[test]
fn position_over_a_paced_uart_adapter() {
    // A CAN232-style adapter on a 115 200 baud UART: real latency per byte.
    let (mut d, mut h) = setup_with(Dialect::Lawicel, Some(115_200), config());
    run(servo::position(&mut d, &mut h, &tol()));
}

#[test]
fn garbage_on_the_line_fails_one_call_and_the_next_succeeds() {
    let (mut d, mut h) = setup();
    d.enable().unwrap();
    h.wire.adapter().inject(b"t18\rZZZZ\r\x01\x02\x03\r");
    let mut errors = 0;
    for _ in 0..20 {
        h.advance(CYCLE);
        match d.state() {
            Ok(_) if errors > 0 => break,
            Ok(_) => {}
            Err(e) => {
                assert_eq!(e.kind(), ErrorKind::Protocol, "{e}");
                errors += 1;
            }
        }
    }
    assert!(errors >= 1, "the garbage surfaced as an error");
    assert_eq!(d.health(), Health::Ok);
    d.command_position(0.8).unwrap();
    h.advance(Duration::from_secs(2));
    assert!((d.state().unwrap().position - 0.8).abs() < 1e-4);
}

#[test]
fn emcy_reports_a_device_fault_with_its_code() {
    let (mut d, mut h) = setup();
    d.enable().unwrap();
    let t = h.cell.now().as_secs_f64();
    h.cell
        .inject(
            "j0",
            FaultSpec {
                kind: FaultKind::DeviceFault { code: 0x2310 },
                at: t,
                duration: Some(0.1),
            },
        )
        .unwrap();
    h.advance(CYCLE);
    let want = ErrorKind::DeviceFault(FaultCode(0x2310));
    let e = d.state().unwrap_err();
    assert_eq!(e.kind(), want, "{e}");
    assert_eq!(d.health(), Health::Fault(FaultCode(0x2310)));
    h.advance(Duration::from_millis(200));
    d.reset_fault().unwrap();
    assert_eq!(d.health(), Health::Ok);
}

#[test]
fn heartbeat_loss_is_a_disconnect() {
    let (mut d, mut h) = setup();
    for _ in 0..50 {
        h.advance(CYCLE);
        d.state().unwrap();
    }
    // Another master on the bus switches the producer off.
    let mut tool = h.bus.endpoint();
    let sdo = SdoClient {
        node: node(),
        timeout: WAIT,
    };
    sdo.download(&mut tool, 0x1017, 0, &0u16.to_le_bytes(), &mut |_| {})
        .unwrap();
    let silent_at = h.cell.now();
    let mut lost_at = None;
    for _ in 0..100 {
        h.advance(CYCLE);
        if let Err(e) = d.state() {
            assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
            lost_at = Some(h.cell.now());
            break;
        }
    }
    let after = lost_at.expect("loss detected").saturating_since(silent_at);
    assert!(
        after > HB_TIMEOUT / 2 && after <= HB_TIMEOUT + 2 * CYCLE,
        "{after:?}"
    );
    assert_eq!(d.health(), Health::Disconnected);
}
