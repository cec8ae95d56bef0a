//! The tokio side of the CAN transports ([`AsyncCan`]): slcan over a
//! pseudo-terminal pair to the emulated USB-CAN adapter
//! (`hotcell_sim::emulate::slcan`), and SocketCAN on a real kernel's `vcan`
//! interface (in the VM: `scripts/vm/test.sh`). The same frames, stamps and
//! typed errors as the synchronous side (`slcan_loopback.rs`,
//! `socketcan_vcan.rs`), from a current-thread runtime.
//!
//! The waits are generous wall-time guards (`tokio::time::timeout`): they
//! only run out when something is wrong; nothing asserts on wall time.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use core::time::Duration;

use hotcell_can::slcan::{Command, DecodeError, Dialect};
use hotcell_drivers::can::{AsyncCan, AsyncCanError, CanBus, CanFrame, ReceivedFrame, SlcanError};
use hotcell_hal::{Error, ErrorKind, Timestamp};
use support::{SLCAN_WAIT, sample_frames as frames, slcan_line as line};

/// A guard on every await: far longer than anything should take.
const GUARD: Duration = Duration::from_secs(10);

fn block_on<F: Future>(f: F) -> F::Output {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
        .block_on(f)
}

async fn recv<B>(a: &mut AsyncCan<B>) -> Result<ReceivedFrame, AsyncCanError<B::Error>>
where
    B: hotcell_drivers::can::AsyncTransport,
    B::Error: core::error::Error + 'static,
{
    tokio::time::timeout(GUARD, a.recv())
        .await
        .expect("the guard ran out: nothing came")
}

#[test]
fn slcan_frames_cross_both_ways_with_adapter_timestamps() {
    let mut l = line(Dialect::Lawicel, true);
    block_on(async {
        let mut a = AsyncCan::new(&mut l.link).unwrap();
        for f in frames() {
            a.send(&f).await.unwrap();
            assert_eq!(l.peer.receive(Duration::ZERO).unwrap().unwrap().frame, f);
        }
        // Stamped on the adapter's clock, unwrapped across the 60 s wrap of
        // its millisecond counter, as the synchronous side stamps them.
        for (i, f) in frames().into_iter().enumerate() {
            l.clock.advance(Duration::from_millis(25_000));
            l.peer.send(&f).unwrap();
            let r = recv(&mut a).await.unwrap();
            assert_eq!(r.frame, f);
            let want = 25_000 * (i as u64 + 1);
            assert_eq!(
                r.stamp,
                Timestamp::from_nanos(want * 1_000_000),
                "frame {i}"
            );
        }
        // Nothing more: a zero-timeout receive of the transport says so.
        assert_eq!(a.get_mut().receive(Duration::ZERO).unwrap(), None);
    });
}

#[test]
fn frames_queued_during_a_send_come_out_of_recv() {
    let mut l = line(Dialect::Lawicel, false);
    block_on(async {
        let mut a = AsyncCan::new(&mut l.link).unwrap();
        // The peer's frames reach the line before our transmit is
        // acknowledged: the send's wait queues them, and recv hands them
        // over without the descriptor becoming readable again.
        l.peer.send(&frames()[0]).unwrap();
        l.peer.send(&frames()[1]).unwrap();
        assert!(l.handle.sync(SLCAN_WAIT), "the adapter wrote them");
        a.send(&frames()[2]).await.unwrap();
        assert_eq!(recv(&mut a).await.unwrap().frame, frames()[0]);
        assert_eq!(recv(&mut a).await.unwrap().frame, frames()[1]);
        assert_eq!(
            l.peer.receive(Duration::ZERO).unwrap().unwrap().frame,
            frames()[2]
        );
    });
}

#[test]
fn recv_is_cancel_safe_under_select() {
    let mut l = line(Dialect::Lawicel, false);
    block_on(async {
        let mut a = AsyncCan::new(&mut l.link).unwrap();
        // A recv that loses the race to a timer takes nothing with it.
        tokio::select! {
            r = a.recv() => panic!("nothing was sent, yet {r:?}"),
            () = tokio::time::sleep(Duration::from_millis(20)) => {}
        }
        l.peer.send(&frames()[3]).unwrap();
        assert_eq!(recv(&mut a).await.unwrap().frame, frames()[3]);
    });
}

#[test]
fn frames_a_synchronous_command_took_in_are_not_lost() {
    let mut l = line(Dialect::Lawicel, false);
    block_on(async {
        let mut a = AsyncCan::new(&mut l.link).unwrap();
        // A recv that finds nothing leaves the descriptor marked drained.
        tokio::select! {
            r = a.recv() => panic!("nothing was sent, yet {r:?}"),
            () = tokio::time::sleep(Duration::from_millis(20)) => {}
        }
        // A frame on the line, then a synchronous command that reads it
        // (queued) with its own reply: the descriptor has nothing new, the
        // frame must still come out.
        l.peer.send(&frames()[4]).unwrap();
        assert!(l.handle.sync(SLCAN_WAIT), "the adapter wrote it");
        assert_eq!(a.get_mut().version().unwrap(), "1013");
        assert_eq!(recv(&mut a).await.unwrap().frame, frames()[4]);
    });
}

#[test]
fn slcan_garbage_is_typed_errors_in_stream_order_then_the_link_resynchronises() {
    let mut l = line(Dialect::Lawicel, false);
    let mut garbage = b"t12\rq!\rt1232AA\x07t9990\rt1239\r".to_vec();
    garbage.extend_from_slice(&[b'x'; 300]);
    garbage.push(b'\r');
    l.handle.inject(&garbage);
    l.peer
        .send(&CanFrame::standard(0x181, &[7]).unwrap())
        .unwrap();
    block_on(async {
        let mut a = AsyncCan::new(&mut l.link).unwrap();
        let mut errors = Vec::new();
        let good = loop {
            match recv(&mut a).await {
                Ok(rf) => break rf,
                Err(AsyncCanError::Bus(SlcanError::Decode { source })) => errors.push(source),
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
        let e: AsyncCanError<SlcanError> =
            AsyncCanError::Bus(SlcanError::Decode { source: errors[0] });
        assert_eq!(e.kind(), ErrorKind::Protocol);
        // The next transaction succeeds.
        a.send(&frames()[2]).await.unwrap();
        assert_eq!(
            l.peer.receive(Duration::ZERO).unwrap().unwrap().frame,
            frames()[2]
        );
    });
}

#[test]
fn slcan_refusals_and_silence_are_the_synchronous_errors() {
    let mut l = line(Dialect::Lawicel, false);
    block_on(async {
        let mut a = AsyncCan::new(&mut l.link).unwrap();
        // Closed, the adapter refuses frames with BEL.
        a.get_mut().command(&Command::Close).unwrap();
        let e = a.send(&frames()[0]).await.unwrap_err();
        assert!(
            matches!(
                e,
                AsyncCanError::Bus(SlcanError::Refused {
                    command: "t (transmit)"
                })
            ),
            "{e}"
        );
        assert_eq!(e.kind(), ErrorKind::Protocol);
        a.get_mut().command(&Command::Open).unwrap();
        a.send(&frames()[0]).await.unwrap();
        // Error frames are not sendable, before anything goes out.
        let err = CanFrame::Error(hotcell_drivers::can::ErrorFrame::new(
            hotcell_drivers::can::BusError::NoAck,
        ));
        let e = a.send(&err).await.unwrap_err();
        assert!(
            matches!(e, AsyncCanError::Bus(SlcanError::ErrorFrameNotSendable)),
            "{e}"
        );
        assert_eq!(e.kind(), ErrorKind::InvalidCommand);
    });
    // An adapter that stops answering: no reply within the reply timeout.
    let mut l = line(Dialect::Lawicel, false);
    // Garbage without a terminator swallows the acknowledgement.
    l.handle.inject(b"#@!");
    block_on(async {
        let mut a = AsyncCan::new(&mut l.link).unwrap();
        let e = tokio::time::timeout(GUARD, a.send(&frames()[1]))
            .await
            .unwrap()
            .unwrap_err();
        assert!(
            matches!(e.kind(), ErrorKind::Protocol | ErrorKind::Timeout),
            "{e}"
        );
        assert_eq!(
            a.get_ref().config().reply_timeout,
            SLCAN_WAIT,
            "the wait was the link's"
        );
    });
}

#[test]
fn a_silent_adapter_sends_without_waiting() {
    let mut l = line(Dialect::Silent, false);
    block_on(async {
        let mut a = AsyncCan::new(&mut l.link).unwrap();
        for f in frames() {
            a.send(&f).await.unwrap();
        }
        let mut got = Vec::new();
        for _ in 0..100 {
            while let Some(rf) = l.peer.receive(Duration::from_millis(10)).unwrap() {
                got.push(rf.frame);
            }
            if got.len() == frames().len() {
                break;
            }
        }
        assert_eq!(got.len(), frames().len());
        assert!(frames().iter().all(|f| got.contains(f)), "{got:?}");
        l.peer.send(&frames()[3]).unwrap();
        assert_eq!(recv(&mut a).await.unwrap().frame, frames()[3]);
    });
}

#[test]
fn a_hung_up_line_ends_recv_with_a_disconnect() {
    let mut l = line(Dialect::Lawicel, false);
    block_on(async {
        // Owned this time, and given back.
        let mut a = AsyncCan::new(l.link).unwrap();
        l.peer.send(&frames()[0]).unwrap();
        assert_eq!(recv(&mut a).await.unwrap().frame, frames()[0]);
        l.handle.disconnect().unwrap();
        let e = recv(&mut a).await.unwrap_err();
        assert!(
            matches!(e, AsyncCanError::Bus(SlcanError::Disconnected { .. })),
            "{e}"
        );
        assert_eq!(e.kind(), ErrorKind::Disconnected);
        let e = a.send(&frames()[0]).await.unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
        let mut link = a.into_inner();
        assert_eq!(
            link.bus_state().unwrap_err().kind(),
            ErrorKind::Disconnected
        );
    });
}

// ----- SocketCAN on vcan (the VM) ----------------------------------------------

mod vcan {
    use super::*;
    use hotcell_drivers::can::BusError;
    use hotcell_drivers::can::socketcan::{SocketCan, error_class};
    use hotcell_drivers::can::{BusState, TokioSocketCan};
    use support::{VCAN_WAIT, iface, up};

    fn inject(raw: &socketcan::CanSocket, class: u32, data: &[u8]) {
        use socketcan::Socket as _;
        let f = socketcan::CanErrorFrame::new_error(class, data).unwrap();
        raw.write_frame(&socketcan::CanFrame::Error(f)).unwrap();
    }

    #[test]
    #[ignore = "needs kernel vcan: scripts/vm/test.sh runs it"]
    fn socketcan_frames_and_error_frames_on_tokio() {
        up();
        let mut b = SocketCan::open(&iface()).unwrap();
        let raw = {
            use socketcan::Socket as _;
            socketcan::CanSocket::open(&iface()).unwrap()
        };
        block_on(async {
            let mut a: TokioSocketCan = AsyncCan::new(SocketCan::open(&iface()).unwrap()).unwrap();
            // Both ways.
            for f in frames() {
                a.send(&f).await.unwrap();
                assert_eq!(b.receive(VCAN_WAIT).unwrap().unwrap().frame, f);
                b.send(&f).unwrap();
                assert_eq!(recv(&mut a).await.unwrap().frame, f);
            }
            // Several frames queued in the kernel come out one by one.
            for f in frames() {
                b.send(&f).unwrap();
            }
            for f in frames() {
                assert_eq!(recv(&mut a).await.unwrap().frame, f);
            }
            // Error frames: decoded as on the synchronous side, each cause
            // its own frame, the bus state tracked.
            inject(&raw, error_class::BUS_OFF, &[]);
            let r = recv(&mut a).await.unwrap();
            assert_eq!(
                r.frame,
                CanFrame::Error(hotcell_drivers::can::ErrorFrame::new(BusError::BusOff))
            );
            assert_eq!(a.get_mut().bus_state().unwrap(), BusState::BusOff);
            inject(
                &raw,
                error_class::LOST_ARBITRATION | error_class::NO_ACK,
                &[12],
            );
            let causes =
                [recv(&mut a).await.unwrap(), recv(&mut a).await.unwrap()].map(|r| r.frame);
            assert_eq!(
                causes,
                [
                    CanFrame::Error(hotcell_drivers::can::ErrorFrame::new(
                        BusError::LostArbitration { bit: 12 }
                    )),
                    CanFrame::Error(hotcell_drivers::can::ErrorFrame::new(BusError::NoAck)),
                ]
            );
            inject(&raw, error_class::RESTARTED, &[]);
            recv(&mut a).await.unwrap();
            assert_eq!(a.get_mut().bus_state().unwrap(), BusState::ErrorActive);
            assert_eq!(a.get_ref().error_frames(), 3);
            // Error frames are not sendable.
            let e = a
                .send(&CanFrame::Error(hotcell_drivers::can::ErrorFrame::new(
                    BusError::NoAck,
                )))
                .await
                .unwrap_err();
            assert_eq!(e.kind(), ErrorKind::InvalidCommand, "{e}");
        });
    }
}
