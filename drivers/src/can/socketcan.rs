//! [`SocketCan`]: a Linux SocketCAN interface (`can0`, `vcan0`, …) as a
//! [`CanBus`], on the `socketcan` crate's blocking raw [`CanSocket`].
//!
//! - **Frames**: classic CAN 2.0 data and remote frames, standard and
//!   extended identifiers, converted to and from the checked
//!   [`hotcell_can`] frame types.
//! - **Timestamps**: the kernel's receive time (`SO_TIMESTAMPNS`, taken when
//!   the frame entered the socket layer), carried over to the transport's
//!   [`Clock`]: the stamp is the clock's time at receipt minus how long the
//!   frame waited in the socket queue (the `CLOCK_REALTIME` age of the kernel
//!   stamp, clamped to zero). Without a kernel stamp the clock's time at
//!   receipt is used.
//! - **Error frames**: the socket subscribes to the controller's error
//!   frames ([`SocketCan::set_error_mask`], all classes by default). Each is
//!   decoded with the `socketcan` crate into its causes, and every cause
//!   that [`BusError`] can name comes out of [`CanBus::receive`] as its own
//!   [`CanFrame::Error`] (bus-off, controller problems with their status
//!   byte, arbitration lost, no acknowledgement, restarted, protocol and
//!   transceiver errors, transmit timeout, bus error).
//! - **Bus state**: [`CanBus::bus_state`] is tracked from those error
//!   frames (the controller's own error-passive/warning/active reports,
//!   error-counter reports, bus-off, restarted). It starts error active.
//! - **Filters**: [`SocketCan::set_filters`] installs kernel acceptance
//!   filters ([`AcceptanceFilter`], identifier and mask).
//! - **Errors**: errno `ENETDOWN`, `ENODEV`, `ENXIO` (interface down or
//!   gone) map to [`ErrorKind::Disconnected`], `ENOBUFS`/`EAGAIN` (transmit
//!   queue full) to [`ErrorKind::Busy`]. A missing interface at open is
//!   `Disconnected`; a kernel without SocketCAN (`EAFNOSUPPORT`) is
//!   [`SocketCanError::Unsupported`].
//!
//! A socket does not receive the frames it sent itself (the kernel's
//! default), but does receive those of other sockets on the same
//! interface, as a second node on the bus would.

use core::time::Duration;
use std::collections::VecDeque;
use std::io;
use std::time::SystemTime;

use hotcell_can::{
    BusError, BusState, CanBus, CanFrame, CanId, ErrorFrame, ExtendedId, ReceivedFrame, StandardId,
};
use hotcell_hal::{Clock, Error, ErrorKind, MonotonicClock, Timestamp};
use socketcan::{
    CanErrorFrame, CanSocket, EmbeddedFrame, ErrorCause, Socket, SocketOptions, errors,
};

/// The longest interface name the kernel takes (`IFNAMSIZ` - 1).
const MAX_IFNAME: usize = 15;

/// The error-frame classes (`CAN_ERR_*` bits of the identifier).
pub mod error_class {
    /// Transmit timeout.
    pub const TX_TIMEOUT: u32 = 0x0001;
    /// Arbitration lost.
    pub const LOST_ARBITRATION: u32 = 0x0002;
    /// Controller problems (warning, passive, overflow, back to active).
    pub const CONTROLLER: u32 = 0x0004;
    /// Protocol violations.
    pub const PROTOCOL: u32 = 0x0008;
    /// Transceiver status.
    pub const TRANSCEIVER: u32 = 0x0010;
    /// No acknowledgement on transmission.
    pub const NO_ACK: u32 = 0x0020;
    /// Bus off.
    pub const BUS_OFF: u32 = 0x0040;
    /// Bus error.
    pub const BUS_ERROR: u32 = 0x0080;
    /// Controller restarted.
    pub const RESTARTED: u32 = 0x0100;
    /// Error counters in data bytes 6 and 7.
    pub const COUNTERS: u32 = 0x0200;
    /// Every class.
    pub const ALL: u32 = 0x1FFF_FFFF;
}

/// What a [`SocketCan`] was doing when an error occurred.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Operation {
    /// Opening the socket and binding it to the interface.
    Open,
    /// Setting a socket option.
    Configure,
    /// Sending a frame.
    Send,
    /// Receiving a frame.
    Receive,
}

impl core::fmt::Display for Operation {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::Open => "open",
            Self::Configure => "configure",
            Self::Send => "send",
            Self::Receive => "receive",
        })
    }
}

/// An error of the SocketCAN transport; every variant names the interface.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SocketCanError {
    /// The interface name is not one the kernel can have.
    #[error("SocketCAN: invalid interface name {iface:?}: {why}")]
    InvalidName {
        /// The name given.
        iface: String,
        /// What is wrong with it.
        why: &'static str,
    },
    /// No network interface of that name.
    #[error("SocketCAN {iface}: no such interface")]
    NoSuchInterface {
        /// The interface.
        iface: String,
        /// The OS error.
        #[source]
        source: io::Error,
    },
    /// The kernel has no SocketCAN support (`EAFNOSUPPORT`: `CONFIG_CAN` or
    /// `can-raw` missing).
    #[error("SocketCAN {iface}: the kernel does not support SocketCAN (CAN_RAW sockets)")]
    Unsupported {
        /// The interface.
        iface: String,
        /// The OS error.
        #[source]
        source: io::Error,
    },
    /// A system call failed.
    #[error("SocketCAN {iface}: {op} failed")]
    Io {
        /// The interface.
        iface: String,
        /// What was being done.
        op: Operation,
        /// The OS error.
        #[source]
        source: io::Error,
    },
    /// Error frames come from the controller; they cannot be sent.
    #[error("SocketCAN {iface}: error frames cannot be sent")]
    ErrorFrameNotSendable {
        /// The interface.
        iface: String,
    },
    /// A frame that does not convert (which the checked frame types should
    /// make impossible), or a received frame hotcell cannot represent.
    #[error("SocketCAN {iface}: frame {what} does not convert")]
    Frame {
        /// The interface.
        iface: String,
        /// The frame, as text.
        what: String,
    },
}

/// The portable kind of an OS error of an open interface.
fn errno_kind(e: &io::Error) -> ErrorKind {
    match e.raw_os_error() {
        Some(libc::ENETDOWN | libc::ENODEV | libc::ENXIO | libc::ENETUNREACH) => {
            ErrorKind::Disconnected
        }
        Some(libc::ENOBUFS | libc::EAGAIN) => ErrorKind::Busy,
        Some(libc::ETIMEDOUT) => ErrorKind::Timeout,
        _ => match e.kind() {
            io::ErrorKind::TimedOut => ErrorKind::Timeout,
            io::ErrorKind::WouldBlock => ErrorKind::Busy,
            io::ErrorKind::InvalidData => ErrorKind::Protocol,
            _ => ErrorKind::Other,
        },
    }
}

impl Error for SocketCanError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::InvalidName { .. } | Self::ErrorFrameNotSendable { .. } => {
                ErrorKind::InvalidCommand
            }
            Self::NoSuchInterface { .. } => ErrorKind::Disconnected,
            Self::Unsupported { .. } => ErrorKind::Other,
            Self::Io { source, .. } => errno_kind(source),
            Self::Frame { .. } => ErrorKind::Protocol,
        }
    }
}

/// A kernel acceptance filter: a frame passes when its identifier, masked,
/// equals the filter's identifier, masked, and it has the filter
/// identifier's format (standard or extended). Data and remote frames pass
/// alike.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AcceptanceFilter {
    id: CanId,
    mask: u32,
}

impl AcceptanceFilter {
    /// A filter on `id` under `mask`; mask bits above the identifier's
    /// width (11 or 29 bits) are ignored.
    #[must_use]
    pub const fn new(id: CanId, mask: u32) -> Self {
        let width = if id.is_extended() { 0x1FFF_FFFF } else { 0x7FF };
        Self {
            id,
            mask: mask & width,
        }
    }

    /// Exactly `id`.
    #[must_use]
    pub const fn exact(id: CanId) -> Self {
        Self::new(id, u32::MAX)
    }

    /// The identifier.
    #[must_use]
    pub const fn id(&self) -> CanId {
        self.id
    }

    /// The mask (within the identifier's width).
    #[must_use]
    pub const fn mask(&self) -> u32 {
        self.mask
    }

    /// The kernel's `can_filter` (`can_id`, `can_mask`): the extended-frame
    /// flag is part of both, so the format must match.
    #[must_use]
    pub const fn to_raw(&self) -> (u32, u32) {
        let eff = if self.id.is_extended() {
            libc::CAN_EFF_FLAG
        } else {
            0
        };
        (self.id.as_raw() | eff, self.mask | libc::CAN_EFF_FLAG)
    }

    /// Whether a frame with identifier `id` passes (what the kernel
    /// computes).
    #[must_use]
    pub const fn accepts(&self, id: CanId) -> bool {
        let (fid, fmask) = self.to_raw();
        let eff = if id.is_extended() {
            libc::CAN_EFF_FLAG
        } else {
            0
        };
        (id.as_raw() | eff) & fmask == fid & fmask
    }
}

/// An error frame decoded: the [`BusError`]s it reports and the bus state
/// it implies (if it says anything about it).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct DecodedError {
    /// The reported conditions, in the kernel's class order.
    pub errors: Vec<BusError>,
    /// The fault-confinement state the frame reports, if any.
    pub state: Option<BusState>,
}

/// Decodes a SocketCAN error frame (class bits `class`, the 8 data bytes)
/// into [`BusError`]s and the bus state, given the state before it.
/// Controller warning and back-to-active reports mean error active,
/// passive reports error passive; a bus-off controller stays bus-off until
/// it reports a restart.
#[must_use]
pub fn decode_error_frame(class: u32, data: &[u8; 8], before: BusState) -> DecodedError {
    let Ok(frame) = CanErrorFrame::new_error(class, data) else {
        return DecodedError::default();
    };
    let mut out = DecodedError::default();
    let mut state = before;
    let mut said = false;
    let set = |s: BusState, said: &mut bool, state: &mut BusState| {
        // Only a restart brings a bus-off controller back.
        if *state != BusState::BusOff || s == BusState::BusOff {
            *state = s;
        }
        *said = true;
    };
    for cause in frame.into_error() {
        match cause {
            ErrorCause::TransmitTimeout => out.errors.push(BusError::TxTimeout),
            ErrorCause::LostArbitration(bit) => out.errors.push(BusError::LostArbitration { bit }),
            ErrorCause::Controller(p) => {
                out.errors.push(BusError::Controller(p.bits()));
                use errors::ControllerProblems as P;
                if p.intersects(P::RX_PASSIVE | P::TX_PASSIVE) {
                    set(BusState::ErrorPassive, &mut said, &mut state);
                } else if p.intersects(P::RX_WARNING | P::TX_WARNING | P::ACTIVE) {
                    set(BusState::ErrorActive, &mut said, &mut state);
                }
            }
            ErrorCause::Protocol { types, .. } => out.errors.push(BusError::Protocol(types.bits())),
            ErrorCause::Transceiver { .. } => out.errors.push(BusError::Transceiver(data[4])),
            ErrorCause::NoAck => out.errors.push(BusError::NoAck),
            ErrorCause::BusOff => {
                out.errors.push(BusError::BusOff);
                set(BusState::BusOff, &mut said, &mut state);
            }
            ErrorCause::BusError => out.errors.push(BusError::BusError),
            ErrorCause::Restarted => {
                out.errors.push(BusError::Restarted);
                state = BusState::ErrorActive;
                said = true;
            }
            ErrorCause::Counters { tx, rx } => {
                let s = if tx >= 128 || rx >= 128 {
                    BusState::ErrorPassive
                } else {
                    BusState::ErrorActive
                };
                set(s, &mut said, &mut state);
            }
            // Decoding failures and unknown classes carry nothing
            // BusError can name.
            _ => {}
        }
    }
    out.state = said.then_some(state);
    out
}

fn to_socketcan_id(id: CanId) -> Option<socketcan::Id> {
    match id {
        CanId::Standard(s) => socketcan::StandardId::new(s.as_raw()).map(socketcan::Id::Standard),
        CanId::Extended(e) => socketcan::ExtendedId::new(e.as_raw()).map(socketcan::Id::Extended),
    }
}

fn from_socketcan_id(id: socketcan::Id) -> Option<CanId> {
    match id {
        socketcan::Id::Standard(s) => StandardId::try_new(s.as_raw()).ok().map(CanId::Standard),
        socketcan::Id::Extended(e) => ExtendedId::try_new(e.as_raw()).ok().map(CanId::Extended),
    }
}

/// Converts a hotcell frame to the socketcan crate's (none for error
/// frames, which are not sendable).
#[must_use]
pub fn to_socketcan_frame(frame: &CanFrame) -> Option<socketcan::CanFrame> {
    match frame {
        CanFrame::Data(d) => socketcan::CanFrame::new(to_socketcan_id(d.id())?, d.data()),
        CanFrame::Remote(r) => socketcan::CanFrame::new_remote(to_socketcan_id(r.id())?, r.dlc()),
        CanFrame::Error(_) => None,
    }
}

/// Converts a received data or remote frame (none for error frames and for
/// what the checked types refuse).
#[must_use]
pub fn from_socketcan_frame(frame: &socketcan::CanFrame) -> Option<CanFrame> {
    match frame {
        socketcan::CanFrame::Data(d) => {
            CanFrame::try_new(from_socketcan_id(d.id())?, d.data()).ok()
        }
        socketcan::CanFrame::Remote(r) => {
            CanFrame::remote(from_socketcan_id(r.id())?, r.dlc().min(8)).ok()
        }
        socketcan::CanFrame::Error(_) => None,
    }
}

fn check_name(iface: &str) -> Result<(), SocketCanError> {
    let why = if iface.is_empty() {
        Some("empty")
    } else if iface.len() > MAX_IFNAME {
        Some("longer than 15 bytes")
    } else if iface
        .bytes()
        .any(|b| b == b'/' || b == b':' || b.is_ascii_whitespace() || b == 0)
    {
        Some("contains '/', ':', whitespace or NUL")
    } else {
        None
    };
    match why {
        Some(why) => Err(SocketCanError::InvalidName {
            iface: iface.to_owned(),
            why,
        }),
        None => Ok(()),
    }
}

/// A SocketCAN interface.
#[derive(Debug)]
pub struct SocketCan<C: Clock = MonotonicClock> {
    socket: CanSocket,
    iface: String,
    clock: C,
    state: BusState,
    pending: VecDeque<ReceivedFrame>,
    error_frames: u64,
}

impl SocketCan<MonotonicClock> {
    /// Opens interface `iface` (`can0`, `vcan0`), stamping with the host's
    /// monotonic clock. See [`SocketCan::open_with_clock`].
    ///
    /// # Errors
    /// As [`SocketCan::open_with_clock`].
    pub fn open(iface: &str) -> Result<Self, SocketCanError> {
        Self::open_with_clock(iface, MonotonicClock::new())
    }
}

impl<C: Clock> SocketCan<C> {
    /// Opens interface `iface`, stamping received frames on `clock`, with
    /// every error class subscribed and kernel receive timestamps on.
    ///
    /// # Errors
    /// [`SocketCanError::InvalidName`]; [`SocketCanError::NoSuchInterface`]
    /// (kind `Disconnected`); [`SocketCanError::Unsupported`] on a kernel
    /// without SocketCAN; [`SocketCanError::Io`] for other failures.
    pub fn open_with_clock(iface: &str, clock: C) -> Result<Self, SocketCanError> {
        check_name(iface)?;
        let name = iface.to_owned();
        let socket = CanSocket::open(iface).map_err(|source| match source.raw_os_error() {
            Some(libc::ENODEV | libc::ENXIO) => SocketCanError::NoSuchInterface {
                iface: name.clone(),
                source,
            },
            Some(libc::EAFNOSUPPORT | libc::EPROTONOSUPPORT) => SocketCanError::Unsupported {
                iface: name.clone(),
                source,
            },
            _ => SocketCanError::Io {
                iface: name.clone(),
                op: Operation::Open,
                source,
            },
        })?;
        let me = Self {
            socket,
            iface: name,
            clock,
            state: BusState::ErrorActive,
            pending: VecDeque::new(),
            error_frames: 0,
        };
        me.socket
            .set_recv_timestamp(true)
            .map_err(|e| me.io(Operation::Configure, e))?;
        me.set_error_mask(error_class::ALL)?;
        Ok(me)
    }

    /// The interface name.
    #[must_use]
    pub fn interface(&self) -> &str {
        &self.iface
    }

    /// Error frames received so far.
    #[must_use]
    pub const fn error_frames(&self) -> u64 {
        self.error_frames
    }

    fn io(&self, op: Operation, source: io::Error) -> SocketCanError {
        SocketCanError::Io {
            iface: self.iface.clone(),
            op,
            source,
        }
    }

    /// Installs kernel acceptance filters: only frames that pass one of them
    /// are received (error frames are governed by the error mask instead).
    /// An empty list receives no data or remote frames at all.
    ///
    /// # Errors
    /// [`SocketCanError::Io`] when the kernel refuses the filters.
    pub fn set_filters(&mut self, filters: &[AcceptanceFilter]) -> Result<(), SocketCanError> {
        let r = if filters.is_empty() {
            self.socket.set_filter_drop_all()
        } else {
            let raw: Vec<(u32, u32)> = filters.iter().map(AcceptanceFilter::to_raw).collect();
            self.socket.set_filters(&raw)
        };
        r.map_err(|e| self.io(Operation::Configure, e))
    }

    /// Receives every data and remote frame again (the default).
    ///
    /// # Errors
    /// [`SocketCanError::Io`] when the kernel refuses.
    pub fn accept_all(&mut self) -> Result<(), SocketCanError> {
        self.socket
            .set_filter_accept_all()
            .map_err(|e| self.io(Operation::Configure, e))
    }

    /// Chooses the error-frame classes received ([`error_class`] bits;
    /// [`error_class::ALL`] by default, 0 for none).
    ///
    /// # Errors
    /// [`SocketCanError::Io`] when the kernel refuses.
    pub fn set_error_mask(&self, mask: u32) -> Result<(), SocketCanError> {
        self.socket
            .set_error_filter(mask & error_class::ALL)
            .map_err(|e| self.io(Operation::Configure, e))
    }

    /// The stamp of a frame the kernel stamped at `kernel` (realtime), read
    /// now.
    fn stamp(&self, kernel: Option<SystemTime>) -> Timestamp {
        let now = self.clock.now();
        let age = kernel
            .and_then(|k| SystemTime::now().duration_since(k).ok())
            .unwrap_or(Duration::ZERO);
        Timestamp::from_nanos(
            now.as_nanos()
                .saturating_sub(u64::try_from(age.as_nanos()).unwrap_or(u64::MAX)),
        )
    }

    fn read_one(&mut self) -> Result<(), SocketCanError> {
        let (frame, ts) = self
            .socket
            .read_frame_with_timestamps()
            .map_err(|e| self.io(Operation::Receive, e))?;
        let stamp = self.stamp(ts.socket);
        match frame {
            socketcan::CanFrame::Error(e) => {
                self.error_frames += 1;
                let mut data = [0u8; 8];
                let d = e.data();
                let n = d.len().min(8);
                data[..n].copy_from_slice(&d[..n]);
                let decoded = decode_error_frame(e.error_bits(), &data, self.state);
                if let Some(s) = decoded.state {
                    self.state = s;
                }
                self.pending
                    .extend(decoded.errors.into_iter().map(|err| ReceivedFrame {
                        stamp,
                        frame: CanFrame::Error(ErrorFrame::new(err)),
                    }));
                Ok(())
            }
            other => match from_socketcan_frame(&other) {
                Some(frame) => {
                    self.pending.push_back(ReceivedFrame { stamp, frame });
                    Ok(())
                }
                None => Err(SocketCanError::Frame {
                    iface: self.iface.clone(),
                    what: format!("{other:?}"),
                }),
            },
        }
    }

    /// Waits up to `timeout` for the socket to be readable.
    fn readable(&self, timeout: Duration) -> Result<bool, SocketCanError> {
        use std::os::fd::AsFd;
        let mut fds = [nix::poll::PollFd::new(
            self.socket.as_fd(),
            nix::poll::PollFlags::POLLIN,
        )];
        let ms = u16::try_from(timeout.as_millis().min(u128::from(u16::MAX)))
            .unwrap_or(u16::MAX)
            // Round a sub-millisecond wait up, except a zero one.
            .max(u16::from(!timeout.is_zero()));
        match nix::poll::poll(&mut fds, nix::poll::PollTimeout::from(ms)) {
            Ok(n) => Ok(n > 0),
            Err(nix::errno::Errno::EINTR) => Ok(false),
            Err(e) => Err(self.io(Operation::Receive, io::Error::from(e))),
        }
    }
}

impl<C: Clock> std::os::fd::AsFd for SocketCan<C> {
    fn as_fd(&self) -> std::os::fd::BorrowedFd<'_> {
        self.socket.as_fd()
    }
}

impl<C: Clock> SocketCan<C> {
    /// Puts the socket in non-blocking mode (or back): a send with the
    /// socket buffer full then fails at once with `EAGAIN` (kind
    /// [`ErrorKind::Busy`]) instead of waiting. Receiving polls before it
    /// reads, so it behaves alike either way.
    ///
    /// # Errors
    /// [`SocketCanError::Io`] when the kernel refuses.
    pub fn set_nonblocking(&self, nonblocking: bool) -> Result<(), SocketCanError> {
        self.socket
            .set_nonblocking(nonblocking)
            .map_err(|e| self.io(Operation::Configure, e))
    }

    /// Whether `e` is a send that would have blocked (`EAGAIN`; the
    /// socket is non-blocking).
    pub(crate) fn would_block(e: &SocketCanError) -> bool {
        matches!(e, SocketCanError::Io { op: Operation::Send, source, .. }
            if source.kind() == io::ErrorKind::WouldBlock)
    }
}

impl<C: Clock> CanBus for SocketCan<C> {
    type Error = SocketCanError;

    fn send(&mut self, frame: &CanFrame) -> Result<(), SocketCanError> {
        let Some(f) = to_socketcan_frame(frame) else {
            return Err(match frame {
                CanFrame::Error(_) => SocketCanError::ErrorFrameNotSendable {
                    iface: self.iface.clone(),
                },
                other => SocketCanError::Frame {
                    iface: self.iface.clone(),
                    what: other.to_string(),
                },
            });
        };
        self.socket
            .write_frame(&f)
            .map_err(|e| self.io(Operation::Send, e))
    }

    fn receive(&mut self, timeout: Duration) -> Result<Option<ReceivedFrame>, SocketCanError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(rf) = self.pending.pop_front() {
                return Ok(Some(rf));
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if !self.readable(left)? {
                if left.is_zero() || std::time::Instant::now() >= deadline {
                    return Ok(None);
                }
                continue;
            }
            self.read_one()?;
        }
    }

    fn bus_state(&mut self) -> Result<BusState, SocketCanError> {
        Ok(self.state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn names_are_checked() {
        for bad in ["", "a-very-long-name0", "can/0", "can 0", "vcan0:1"] {
            let e = SocketCan::open(bad).unwrap_err();
            assert!(
                matches!(e, SocketCanError::InvalidName { .. }),
                "{bad:?}: {e}"
            );
            assert_eq!(e.kind(), ErrorKind::InvalidCommand);
        }
    }

    #[test]
    fn a_missing_interface_is_a_disconnect_naming_it() {
        let e = SocketCan::open("hotcellnone0").unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
        assert!(e.to_string().contains("hotcellnone0"), "{e}");
    }

    #[test]
    fn errno_kinds() {
        let k = |n| errno_kind(&io::Error::from_raw_os_error(n));
        assert_eq!(k(libc::ENETDOWN), ErrorKind::Disconnected);
        assert_eq!(k(libc::ENODEV), ErrorKind::Disconnected);
        assert_eq!(k(libc::ENXIO), ErrorKind::Disconnected);
        assert_eq!(k(libc::ENOBUFS), ErrorKind::Busy);
        assert_eq!(k(libc::EAGAIN), ErrorKind::Busy);
        assert_eq!(k(libc::EINVAL), ErrorKind::Other);
        let e = SocketCanError::Unsupported {
            iface: "can0".into(),
            source: io::Error::from_raw_os_error(libc::EAFNOSUPPORT),
        };
        assert!(e.to_string().contains("can0"), "{e}");
        assert!(e.to_string().contains("does not support SocketCAN"), "{e}");
    }

    #[test]
    fn error_frames_decode() {
        let d = |class, data: [u8; 8], before| decode_error_frame(class, &data, before);
        let active = BusState::ErrorActive;
        let r = d(error_class::BUS_OFF, [0; 8], active);
        assert_eq!(r.errors, [BusError::BusOff]);
        assert_eq!(r.state, Some(BusState::BusOff));
        // Bus-off is left only by a restart.
        let r = d(
            error_class::CONTROLLER,
            [0, 0x04, 0, 0, 0, 0, 0, 0],
            BusState::BusOff,
        );
        assert_eq!(r.errors, [BusError::Controller(0x04)]);
        assert_eq!(r.state, Some(BusState::BusOff));
        let r = d(error_class::RESTARTED, [0; 8], BusState::BusOff);
        assert_eq!(r.errors, [BusError::Restarted]);
        assert_eq!(r.state, Some(active));
        // TX passive (0x20), RX warning (0x04), back to active (0x40).
        let r = d(error_class::CONTROLLER, [0, 0x20, 0, 0, 0, 0, 0, 0], active);
        assert_eq!(r.state, Some(BusState::ErrorPassive));
        let r = d(
            error_class::CONTROLLER,
            [0, 0x04, 0, 0, 0, 0, 0, 0],
            BusState::ErrorPassive,
        );
        assert_eq!(r.state, Some(active));
        let r = d(
            error_class::CONTROLLER,
            [0, 0x40, 0, 0, 0, 0, 0, 0],
            BusState::ErrorPassive,
        );
        assert_eq!(r.state, Some(active));
        // Several classes in one frame, in class order; counters say passive.
        let r = d(
            error_class::LOST_ARBITRATION
                | error_class::NO_ACK
                | error_class::PROTOCOL
                | error_class::TRANSCEIVER
                | error_class::COUNTERS,
            [7, 0, 0x08, 0x02, 0x04, 0, 130, 3],
            active,
        );
        assert_eq!(
            r.errors,
            [
                BusError::LostArbitration { bit: 7 },
                BusError::Protocol(0x08),
                BusError::Transceiver(0x04),
                BusError::NoAck,
            ]
        );
        assert_eq!(r.state, Some(BusState::ErrorPassive));
        // Nothing about the state.
        let r = d(
            error_class::TX_TIMEOUT | error_class::BUS_ERROR,
            [0; 8],
            active,
        );
        assert_eq!(r.errors, [BusError::TxTimeout, BusError::BusError]);
        assert_eq!(r.state, None);
    }

    #[test]
    fn filters_match_as_the_kernel_does() {
        let s = |i| CanId::standard(i).unwrap();
        let e = |i| CanId::extended(i).unwrap();
        let f = AcceptanceFilter::new(s(0x180), 0x780);
        assert!(f.accepts(s(0x185)));
        assert!(f.accepts(s(0x1FF)));
        assert!(!f.accepts(s(0x205)));
        // Format must match.
        assert!(!f.accepts(e(0x185)));
        let x = AcceptanceFilter::exact(e(0x1234_5678));
        assert_eq!(x.mask(), 0x1FFF_FFFF);
        assert!(x.accepts(e(0x1234_5678)));
        assert!(!x.accepts(e(0x1234_5679)));
        assert_eq!(
            x.to_raw(),
            (
                0x1234_5678 | libc::CAN_EFF_FLAG,
                0x1FFF_FFFF | libc::CAN_EFF_FLAG
            )
        );
        assert_eq!(AcceptanceFilter::exact(s(0x7FF)).mask(), 0x7FF);
    }

    fn any_frame() -> impl Strategy<Value = CanFrame> {
        let id = prop_oneof![
            (0u16..=0x7FF).prop_map(|i| CanId::standard(i).unwrap()),
            (0u32..=0x1FFF_FFFF).prop_map(|i| CanId::extended(i).unwrap()),
        ];
        (
            id,
            proptest::collection::vec(any::<u8>(), 0..=8),
            any::<bool>(),
        )
            .prop_map(|(id, data, remote)| {
                if remote {
                    CanFrame::remote(id, data.len()).unwrap()
                } else {
                    CanFrame::try_new(id, &data).unwrap()
                }
            })
    }

    proptest! {
        #[test]
        fn frames_convert_both_ways(f in any_frame()) {
            let s = to_socketcan_frame(&f).unwrap();
            prop_assert_eq!(from_socketcan_frame(&s), Some(f));
        }

        #[test]
        fn any_error_frame_decodes_without_panic(class in any::<u32>(), data in any::<[u8; 8]>()) {
            let r = decode_error_frame(class, &data, BusState::ErrorActive);
            prop_assert!(r.errors.len() <= 10);
        }
    }

    #[test]
    fn error_frames_are_not_sendable() {
        assert!(to_socketcan_frame(&CanFrame::Error(ErrorFrame::new(BusError::NoAck))).is_none());
    }
}
