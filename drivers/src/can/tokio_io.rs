//! The tokio side of the CAN transports: [`AsyncCan`] receives and sends
//! on a [`SocketCan`] or an [`Slcan`] adapter from async code, for the
//! tools that listen (`hotcell can dump`, `scan`) and a daemon's control
//! surface.
//!
//! It is the same transport, not a second implementation: the descriptor
//! (the CAN_RAW socket, the serial port) is registered with tokio's reactor
//! ([`tokio::io::unix::AsyncFd`]) and, once it is readable, the
//! synchronous transport is asked with a zero timeout
//! ([`CanBus::receive`]`(Duration::ZERO)`), so frames come out with the
//! same timestamps, the same decoded SocketCAN error frames and the same
//! typed errors ([`SocketCanError`], [`SlcanError`], slcan decode errors in
//! stream order) as on the synchronous side. No call here waits in the
//! kernel: the transports poll before they read.
//!
//! Sending: on SocketCAN the socket is made non-blocking and a full socket
//! buffer waits for writability; on slcan the transmit command goes out and
//! its acknowledgement is awaited (up to [`SlcanConfig::reply_timeout`]),
//! frames arriving meanwhile are queued for [`AsyncCan::recv`] as the
//! synchronous driver queues them. (Only a refused slcan frame waits
//! synchronously, for the status flags that say why, up to the reply
//! timeout.)
//!
//! The fixed-rate paths (the CANopen network's cycle, the runtime's driver
//! threads) stay on the synchronous [`CanBus`]: see the crate README.
//!
//! [`SlcanConfig::reply_timeout`]: super::SlcanConfig::reply_timeout

use core::time::Duration;
use std::io;
use std::os::fd::{AsFd as _, AsRawFd, OwnedFd, RawFd};

use hotcell_can::{CanBus, CanFrame, ReceivedFrame};
use hotcell_hal::{Clock, Error, ErrorKind, MonotonicClock};
use tokio::io::Interest;
use tokio::io::unix::AsyncFd;

use super::slcan::{Slcan, SlcanError, SlcanPort};
use super::socketcan::{SocketCan, SocketCanError};

/// What a send attempt that does not wait came to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SendStep {
    /// The frame is out.
    Sent,
    /// The transport would have to wait for room: retry once writable.
    WouldBlock,
    /// The command is out; its acknowledgement (the command's name) is
    /// still to come.
    AwaitReply(&'static str),
}

/// A [`CanBus`] that [`AsyncCan`] can drive: its descriptor, and sending
/// in steps that never wait.
pub trait AsyncTransport: CanBus {
    /// A duplicate of the descriptor to wait on, for the reactor to own.
    ///
    /// # Errors
    /// When the descriptor cannot be duplicated (`EMFILE`…).
    fn reactor_fd(&self) -> io::Result<ReactorFd>;

    /// Prepares the transport for the reactor (SocketCAN: non-blocking).
    ///
    /// # Errors
    /// As the transport reports.
    fn prepare(&mut self) -> Result<(), Self::Error>;

    /// Starts sending `frame` without waiting.
    ///
    /// # Errors
    /// As [`CanBus::send`] fails before any wait.
    fn try_send(&mut self, frame: &CanFrame) -> Result<SendStep, Self::Error>;

    /// Looks, without waiting, for the acknowledgement of `command` (from
    /// [`SendStep::AwaitReply`]): `None` while it has not come.
    fn poll_reply(&mut self, command: &'static str) -> Option<Result<(), Self::Error>>;

    /// How long an acknowledgement may take.
    fn reply_timeout(&self) -> Duration;

    /// The outcome of `command` once [`AsyncTransport::reply_timeout`] has
    /// passed: the reply if it came at last, else the transport's timeout
    /// error.
    ///
    /// # Errors
    /// The transport's no-reply error, or the refusal.
    fn reply_expired(&mut self, command: &'static str) -> Result<(), Self::Error>;
}

impl<T: AsyncTransport + ?Sized> AsyncTransport for &mut T {
    fn reactor_fd(&self) -> io::Result<ReactorFd> {
        (**self).reactor_fd()
    }
    fn prepare(&mut self) -> Result<(), Self::Error> {
        (**self).prepare()
    }
    fn try_send(&mut self, frame: &CanFrame) -> Result<SendStep, Self::Error> {
        (**self).try_send(frame)
    }
    fn poll_reply(&mut self, command: &'static str) -> Option<Result<(), Self::Error>> {
        (**self).poll_reply(command)
    }
    fn reply_timeout(&self) -> Duration {
        (**self).reply_timeout()
    }
    fn reply_expired(&mut self, command: &'static str) -> Result<(), Self::Error> {
        (**self).reply_expired(command)
    }
}

impl<C: Clock> AsyncTransport for SocketCan<C> {
    fn reactor_fd(&self) -> io::Result<ReactorFd> {
        Ok(ReactorFd::Owned(self.as_fd().try_clone_to_owned()?))
    }
    fn prepare(&mut self) -> Result<(), SocketCanError> {
        self.set_nonblocking(true)
    }
    fn try_send(&mut self, frame: &CanFrame) -> Result<SendStep, SocketCanError> {
        match self.send(frame) {
            Ok(()) => Ok(SendStep::Sent),
            Err(e) if SocketCan::<C>::would_block(&e) => Ok(SendStep::WouldBlock),
            Err(e) => Err(e),
        }
    }
    fn poll_reply(&mut self, _command: &'static str) -> Option<Result<(), SocketCanError>> {
        // SocketCAN acknowledges nothing: a written frame is sent.
        Some(Ok(()))
    }
    fn reply_timeout(&self) -> Duration {
        Duration::ZERO
    }
    fn reply_expired(&mut self, _command: &'static str) -> Result<(), SocketCanError> {
        Ok(())
    }
}

impl<P: SlcanPort + PortFd, C: Clock> AsyncTransport for Slcan<P, C> {
    fn reactor_fd(&self) -> io::Result<ReactorFd> {
        self.port().reactor_fd()
    }
    fn prepare(&mut self) -> Result<(), SlcanError> {
        // Reads poll (zero timeout) before they read, so the port's
        // blocking mode does not matter.
        Ok(())
    }
    fn try_send(&mut self, frame: &CanFrame) -> Result<SendStep, SlcanError> {
        Ok(match self.begin_transmit(frame)? {
            Some(command) => SendStep::AwaitReply(command),
            None => SendStep::Sent,
        })
    }
    fn poll_reply(&mut self, command: &'static str) -> Option<Result<(), SlcanError>> {
        self.poll_transmit(command)
    }
    fn reply_timeout(&self) -> Duration {
        self.config().reply_timeout
    }
    fn reply_expired(&mut self, command: &'static str) -> Result<(), SlcanError> {
        match self.poll_transmit(command) {
            Some(r) => r,
            None => Err(self.transmit_unanswered(command)),
        }
    }
}

/// An error of [`AsyncCan`]: the transport's, or the reactor's.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AsyncCanError<E: core::error::Error + 'static> {
    /// The transport's error, as its synchronous side reports it.
    #[error(transparent)]
    Bus(E),
    /// Registering with, or waiting on, tokio's reactor failed.
    #[error("CAN: waiting on the descriptor failed")]
    Reactor(#[source] io::Error),
}

impl<E: Error + 'static> Error for AsyncCanError<E> {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Bus(e) => e.kind(),
            Self::Reactor(_) => ErrorKind::Other,
        }
    }
}

/// A duplicate of a transport's descriptor (the same socket or serial
/// line), owned by the reactor's registration: it stays open, and the same
/// number, for as long as the registration lives, whatever the transport
/// does with its own descriptor. Readiness is the open file's, so it is
/// the transport's.
#[derive(Debug)]
pub enum ReactorFd {
    /// A duplicated descriptor.
    Owned(OwnedFd),
    /// A serial port's clone (`TTYPort::try_clone_native`).
    Tty(serialport::TTYPort),
}

impl AsRawFd for ReactorFd {
    fn as_raw_fd(&self) -> RawFd {
        match self {
            Self::Owned(fd) => fd.as_raw_fd(),
            Self::Tty(t) => t.as_raw_fd(),
        }
    }
}

/// A serial port whose descriptor can be duplicated for the reactor.
pub trait PortFd {
    /// A duplicate of the port's descriptor.
    ///
    /// # Errors
    /// When it cannot be duplicated.
    fn reactor_fd(&self) -> io::Result<ReactorFd>;
}

impl PortFd for serialport::TTYPort {
    fn reactor_fd(&self) -> io::Result<ReactorFd> {
        self.try_clone_native()
            .map(ReactorFd::Tty)
            .map_err(io::Error::from)
    }
}

impl<P: PortFd + ?Sized> PortFd for &mut P {
    fn reactor_fd(&self) -> io::Result<ReactorFd> {
        (**self).reactor_fd()
    }
}

/// A CAN transport driven from tokio (see the module docs). `B` is the
/// transport, owned or borrowed (`&mut`).
#[derive(Debug)]
pub struct AsyncCan<B> {
    fd: AsyncFd<ReactorFd>,
    bus: B,
}

/// A SocketCAN interface on tokio.
pub type TokioSocketCan<C = MonotonicClock> = AsyncCan<SocketCan<C>>;

/// An slcan adapter on tokio.
pub type TokioSlcan<P = serialport::TTYPort, C = MonotonicClock> = AsyncCan<Slcan<P, C>>;

impl<B: AsyncTransport> AsyncCan<B>
where
    B::Error: core::error::Error + 'static,
{
    /// Registers `bus` with the current tokio runtime's reactor. A
    /// [`SocketCan`] is left non-blocking (its receive is unaffected; a
    /// synchronous send with the socket buffer full fails `Busy` instead
    /// of waiting; [`SocketCan::set_nonblocking`] turns that back).
    ///
    /// # Errors
    /// [`AsyncCanError::Bus`] when the transport cannot be prepared;
    /// [`AsyncCanError::Reactor`] when the descriptor cannot be registered.
    ///
    /// # Panics
    /// Outside a tokio runtime with I/O enabled (tokio's rule).
    pub fn new(mut bus: B) -> Result<Self, AsyncCanError<B::Error>> {
        bus.prepare().map_err(AsyncCanError::Bus)?;
        let dup = bus.reactor_fd().map_err(AsyncCanError::Reactor)?;
        // tokio deprecates its safe constructors (tokio#8587) because an
        // `AsRawFd` that does not own its descriptor may close it while
        // registered; `ReactorFd` owns its duplicate, so the registration
        // is sound (the crate forbids `unsafe`, hence this constructor).
        #[allow(deprecated)]
        let fd = AsyncFd::with_interest(dup, Interest::READABLE | Interest::WRITABLE)
            .map_err(AsyncCanError::Reactor)?;
        Ok(Self { fd, bus })
    }

    /// The next received frame (data, remote, or a decoded error frame),
    /// stamped as the synchronous side stamps it. Cancel-safe: a frame is
    /// taken only by the call that returns it.
    ///
    /// # Errors
    /// The transport's receive errors ([`AsyncCanError::Bus`]: a lost
    /// interface or line, an slcan decode error — the link goes on),
    /// [`AsyncCanError::Reactor`].
    pub async fn recv(&mut self) -> Result<ReceivedFrame, AsyncCanError<B::Error>> {
        // Frames the transport has queued already (during an slcan
        // command's wait) come first; they make the descriptor no readier.
        if let Some(rf) = self
            .bus
            .receive(Duration::ZERO)
            .map_err(AsyncCanError::Bus)?
        {
            return Ok(rf);
        }
        loop {
            let mut guard = self.fd.readable().await.map_err(AsyncCanError::Reactor)?;
            if let Some(rf) = self
                .bus
                .receive(Duration::ZERO)
                .map_err(AsyncCanError::Bus)?
            {
                // More may be there: the readiness stays.
                return Ok(rf);
            }
            // Nothing came of it: the descriptor is drained.
            guard.clear_ready();
        }
    }

    /// Sends `frame`, waiting (asynchronously) for room on SocketCAN and
    /// for the adapter's acknowledgement on slcan.
    ///
    /// # Errors
    /// The transport's send errors (as [`CanBus::send`]: an error frame,
    /// a refusal, bus-off, no reply within the timeout, a lost link);
    /// [`AsyncCanError::Reactor`].
    pub async fn send(&mut self, frame: &CanFrame) -> Result<(), AsyncCanError<B::Error>> {
        let command = loop {
            match self.bus.try_send(frame).map_err(AsyncCanError::Bus)? {
                SendStep::Sent => return Ok(()),
                SendStep::AwaitReply(command) => break command,
                SendStep::WouldBlock => {
                    let mut guard = self.fd.writable().await.map_err(AsyncCanError::Reactor)?;
                    guard.clear_ready();
                }
            }
        };
        let deadline = tokio::time::Instant::now() + self.bus.reply_timeout();
        loop {
            let Ok(ready) = tokio::time::timeout_at(deadline, self.fd.readable()).await else {
                return self.bus.reply_expired(command).map_err(AsyncCanError::Bus);
            };
            let mut guard = ready.map_err(AsyncCanError::Reactor)?;
            if let Some(r) = self.bus.poll_reply(command) {
                return r.map_err(AsyncCanError::Bus);
            }
            guard.clear_ready();
        }
    }

    /// The transport.
    pub const fn get_ref(&self) -> &B {
        &self.bus
    }

    /// The transport, e.g. for [`CanBus::bus_state`] or synchronous
    /// commands.
    pub const fn get_mut(&mut self) -> &mut B {
        &mut self.bus
    }

    /// Deregisters from the reactor and gives the transport back.
    pub fn into_inner(self) -> B {
        drop(self.fd);
        self.bus
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_keep_the_transport_kind_and_chain() {
        let e: AsyncCanError<SlcanError> = AsyncCanError::Bus(SlcanError::NoReply {
            command: "t (transmit)",
            timeout: Duration::from_millis(5),
        });
        assert_eq!(e.kind(), ErrorKind::Timeout);
        assert!(e.to_string().contains("t (transmit)"), "{e}");
        let e: AsyncCanError<SocketCanError> =
            AsyncCanError::Reactor(io::Error::from_raw_os_error(libc::EBADF));
        assert_eq!(e.kind(), ErrorKind::Other);
        assert!(core::error::Error::source(&e).is_some());
    }
}
