//! Serial-line CAN (slcan, Lawicel) adapters — CANable, USBtin, CAN232,
//! CANUSB — as a [`CanBus`]: [`Slcan`].
//!
//! The wire format is [`hotcell_can::slcan`] (shared with the emulated
//! adapter). The driver sends one command at a time and, unless the
//! adapter's [`Dialect`] never replies, waits up to
//! [`SlcanConfig::reply_timeout`] for its acknowledgement (`\r`, `z\r` or
//! `Z\r`) or BEL; frames received meanwhile are queued for
//! [`CanBus::receive`] (at most [`SlcanConfig::rx_capacity`], further ones
//! are counted and dropped, as an adapter's FIFO would).
//!
//! # Opening
//! [`Slcan::new`] discards stale input, closes the channel (a BEL is
//! accepted here: the channel was closed already), sets the bitrate
//! (`Sn` from [`SlcanConfig::bitrate`] as the dialect numbers its rates),
//! turns timestamps on if asked (`Z1`) and opens the channel (`O`, or `L`
//! listen-only). Every reply is checked; a BEL is
//! [`SlcanError::Refused`] naming the command.
//!
//! # Errors on the line
//! - A garbled, truncated or overlong line is a [`SlcanError::Decode`]
//!   returned by the next [`CanBus::receive`], in stream order; the decoder
//!   resynchronises at the next `\r` and the link goes on.
//! - A BEL after a frame: the driver reads the status flags to say why —
//!   [`SlcanError::BusOff`], [`SlcanError::TxQueueFull`] — or
//!   [`SlcanError::Refused`].
//! - No reply in time: [`SlcanError::NoReply`]. A reply arriving later,
//!   when no command waits, is dropped ([`Slcan::stale_replies`]).
//! - End of file or a hung-up line (the adapter unplugged, the pty's other
//!   end closed): [`SlcanError::Disconnected`], latched.
//!
//! # Bus state
//! [`CanBus::bus_state`] polls `F` at most once per
//! [`SlcanConfig::status_interval`] (the last flags in between). Error
//! passive and bus off (bit 4, where the adapter reports it) give the
//! [`BusState`]; lost frames (receive FIFO full, data overrun) queue a
//! [`SlcanError::FramesLost`] for the next `receive`.
//!
//! # Timestamps
//! Without adapter timestamps a frame is stamped with the driver's clock
//! when its line is decoded. With them ([`SlcanConfig::timestamps`]) it is
//! stamped on the adapter's clock: the 16-bit millisecond counter (wrapping
//! at 60 000) unwrapped, which assumes a frame at least once a minute.

use core::fmt;
use core::time::Duration;
use std::collections::VecDeque;
use std::io::{self, Read, Write};
use std::time::Instant;

use hotcell_can::slcan::{
    Bitrate, Command, DecodeError, Decoder, Dialect, MILLIS_WRAP, Reply, SlcanFrame, StatusFlags,
    WireStamp,
};
use hotcell_can::{BusState, CanBus, CanFrame, ReceivedFrame};
use hotcell_hal::{Clock, Error, ErrorKind, MonotonicClock, Timestamp};

use crate::relink::{is_disconnect, write_and_drain};

/// A byte stream to an slcan adapter whose read timeout the driver can set
/// (it polls with a zero timeout and waits with the time left).
pub trait SlcanPort: Read + Write {
    /// Sets how long a `read` waits for a first byte (zero: poll).
    ///
    /// # Errors
    /// As the port reports.
    fn set_read_timeout(&mut self, timeout: Duration) -> io::Result<()>;
}

#[cfg(unix)]
impl SlcanPort for serialport::TTYPort {
    fn set_read_timeout(&mut self, timeout: Duration) -> io::Result<()> {
        serialport::SerialPort::set_timeout(self, timeout).map_err(io::Error::from)
    }
}

impl SlcanPort for Box<dyn serialport::SerialPort> {
    fn set_read_timeout(&mut self, timeout: Duration) -> io::Result<()> {
        self.set_timeout(timeout).map_err(io::Error::from)
    }
}

impl<P: SlcanPort + ?Sized> SlcanPort for &mut P {
    fn set_read_timeout(&mut self, timeout: Duration) -> io::Result<()> {
        (**self).set_read_timeout(timeout)
    }
}

/// How to talk to the adapter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SlcanConfig {
    /// CAN bitrate, bit/s: one of the adapter's `Sn` rates.
    pub bitrate: u32,
    /// The adapter's firmware family.
    pub dialect: Dialect,
    /// Open listen-only (`L`: no transmission, no acknowledgement).
    pub listen_only: bool,
    /// Turn adapter timestamps on (`Z1`).
    pub timestamps: bool,
    /// Wall time to wait for each command's reply.
    pub reply_timeout: Duration,
    /// Least wall time between two `F` polls of [`CanBus::bus_state`].
    pub status_interval: Duration,
    /// Received frames the driver queues while waiting for replies.
    pub rx_capacity: usize,
    /// Serial baud rate for [`Slcan::open_port`] (USB adapters ignore it;
    /// a CAN232 defaults to 57 600).
    pub serial_baud: u32,
}

impl Default for SlcanConfig {
    fn default() -> Self {
        Self {
            bitrate: 500_000,
            dialect: Dialect::Lawicel,
            listen_only: false,
            timestamps: false,
            reply_timeout: Duration::from_millis(100),
            status_interval: Duration::from_millis(100),
            rx_capacity: 1024,
            serial_baud: 115_200,
        }
    }
}

/// An slcan transport error.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SlcanError {
    /// The link is gone (end of file, hang-up, unplugged). Latched.
    #[error("slcan: link lost during {what}")]
    Disconnected {
        /// What the driver was doing.
        what: &'static str,
        /// The I/O error, if any (none for end of file or once latched).
        #[source]
        source: Option<io::Error>,
    },
    /// Another I/O error.
    #[error("slcan: I/O error during {what}")]
    Io {
        /// What the driver was doing.
        what: &'static str,
        /// The error.
        #[source]
        source: io::Error,
    },
    /// The adapter answered BEL.
    #[error("slcan: adapter refused {command} (BEL)")]
    Refused {
        /// The command.
        command: &'static str,
    },
    /// No reply within the timeout.
    #[error("slcan: no reply to {command} within {timeout:?}")]
    NoReply {
        /// The command.
        command: &'static str,
        /// The wait.
        timeout: Duration,
    },
    /// A reply that does not answer the command.
    #[error("slcan: unexpected reply {reply:?} to {command}")]
    UnexpectedReply {
        /// The command.
        command: &'static str,
        /// The reply.
        reply: Reply,
    },
    /// A malformed line from the adapter (skipped; the link goes on).
    #[error("slcan: malformed line from the adapter")]
    Decode {
        /// What was wrong.
        #[source]
        source: DecodeError,
    },
    /// The adapter's controller is bus-off (a frame was refused).
    #[error("slcan: controller is bus-off ({flags})")]
    BusOff {
        /// The status flags.
        flags: StatusFlags,
    },
    /// The adapter's transmit FIFO is full.
    #[error("slcan: transmit FIFO full ({flags})")]
    TxQueueFull {
        /// The status flags.
        flags: StatusFlags,
    },
    /// The adapter lost received frames (FIFO full or overrun).
    #[error("slcan: adapter lost received frames ({flags})")]
    FramesLost {
        /// The status flags.
        flags: StatusFlags,
    },
    /// The adapter has no `Sn` rate for the configured bitrate.
    #[error("slcan: no {dialect:?} bitrate code for {bps} bit/s")]
    UnsupportedBitrate {
        /// The bitrate asked for.
        bps: u32,
        /// The dialect.
        dialect: Dialect,
    },
    /// Error frames cannot be sent.
    #[error("slcan: error frames cannot be sent")]
    ErrorFrameNotSendable,
    /// The adapter's dialect has no status command.
    #[error("slcan: a {0:?} adapter reports no status")]
    NoStatus(Dialect),
}

impl Error for SlcanError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Disconnected { .. } | Self::BusOff { .. } => ErrorKind::Disconnected,
            Self::Io { .. } | Self::NoStatus(_) => ErrorKind::Other,
            Self::Refused { .. }
            | Self::UnexpectedReply { .. }
            | Self::Decode { .. }
            | Self::FramesLost { .. } => ErrorKind::Protocol,
            Self::NoReply { .. } => ErrorKind::Timeout,
            Self::TxQueueFull { .. } => ErrorKind::Busy,
            Self::UnsupportedBitrate { .. } | Self::ErrorFrameNotSendable => {
                ErrorKind::InvalidCommand
            }
        }
    }
}

fn is_timeout(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
    )
}

/// Replies kept for a waiting command (more is a confused adapter).
const MAX_REPLIES: usize = 16;

/// An slcan adapter on a serial port, as a [`CanBus`] (see the module
/// docs).
pub struct Slcan<P: SlcanPort, C: Clock = MonotonicClock> {
    port: P,
    clock: C,
    config: SlcanConfig,
    decoder: Decoder,
    rx: VecDeque<Result<ReceivedFrame, SlcanError>>,
    replies: VecDeque<Reply>,
    lost: Option<&'static str>,
    flags: Option<(Instant, StatusFlags)>,
    wire_epoch_ms: u64,
    last_ms: Option<u16>,
    wire_epoch_us: u64,
    last_us: Option<u32>,
    dropped: u64,
    stale: u64,
    tx_events: u64,
    out: Vec<u8>,
}

impl<P: SlcanPort, C: Clock> fmt::Debug for Slcan<P, C> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Slcan")
            .field("config", &self.config)
            .field("queued", &self.rx.len())
            .field("lost", &self.lost)
            .finish_non_exhaustive()
    }
}

#[cfg(unix)]
impl Slcan<serialport::TTYPort, MonotonicClock> {
    /// Opens the adapter on the serial device `path` (e.g. `/dev/ttyACM0`)
    /// at [`SlcanConfig::serial_baud`].
    ///
    /// # Errors
    /// [`SlcanError::Disconnected`] if the port cannot be opened; as
    /// [`Slcan::new`].
    pub fn open_port(path: &str, config: SlcanConfig) -> Result<Self, SlcanError> {
        let port = serialport::new(path, config.serial_baud)
            .timeout(config.reply_timeout)
            .open_native()
            .map_err(|e| SlcanError::Disconnected {
                what: "opening the port",
                source: Some(e.into()),
            })?;
        Self::new(port, config)
    }
}

impl<P: SlcanPort> Slcan<P, MonotonicClock> {
    /// Opens the channel on `port`, stamping frames with the host's
    /// monotonic clock. See [`Slcan::with_clock`].
    ///
    /// # Errors
    /// As [`Slcan::with_clock`].
    pub fn new(port: P, config: SlcanConfig) -> Result<Self, SlcanError> {
        Self::with_clock(port, config, MonotonicClock::new())
    }
}

impl<P: SlcanPort, C: Clock> Slcan<P, C> {
    /// Opens the channel on `port` (the sequence in the module docs),
    /// stamping frames without adapter timestamps with `clock`.
    ///
    /// # Errors
    /// [`SlcanError::UnsupportedBitrate`] before anything is sent; then the
    /// first command's failure: [`SlcanError::Refused`],
    /// [`SlcanError::NoReply`], [`SlcanError::Disconnected`]…
    pub fn with_clock(port: P, config: SlcanConfig, clock: C) -> Result<Self, SlcanError> {
        let bitrate = Bitrate::for_bps(config.bitrate, config.dialect).ok_or(
            SlcanError::UnsupportedBitrate {
                bps: config.bitrate,
                dialect: config.dialect,
            },
        )?;
        let mut me = Self {
            port,
            clock,
            config,
            decoder: Decoder::new(),
            rx: VecDeque::new(),
            replies: VecDeque::new(),
            lost: None,
            flags: None,
            wire_epoch_ms: 0,
            last_ms: None,
            wire_epoch_us: 0,
            last_us: None,
            dropped: 0,
            stale: 0,
            tx_events: 0,
            out: Vec::with_capacity(64),
        };
        me.discard_input()?;
        match me.command(&Command::Close) {
            Ok(()) | Err(SlcanError::Refused { .. }) => {}
            Err(e) => return Err(e),
        }
        me.command(&Command::SetBitrate(bitrate))?;
        if config.timestamps {
            me.command(&Command::Timestamps(true))?;
        }
        me.command(if config.listen_only {
            &Command::ListenOnly
        } else {
            &Command::Open
        })?;
        Ok(me)
    }

    /// The configuration.
    #[must_use]
    pub const fn config(&self) -> &SlcanConfig {
        &self.config
    }

    /// Received frames dropped because the queue was full.
    #[must_use]
    pub const fn dropped_frames(&self) -> u64 {
        self.dropped
    }

    /// Replies that arrived when no command waited (late answers).
    #[must_use]
    pub const fn stale_replies(&self) -> u64 {
        self.stale
    }

    /// Transmit events (CANable 2 `z…` reports) seen.
    #[must_use]
    pub const fn tx_events(&self) -> u64 {
        self.tx_events
    }

    /// The port.
    pub const fn port(&self) -> &P {
        &self.port
    }

    /// The port (e.g. to inspect it in a test).
    pub fn port_mut(&mut self) -> &mut P {
        &mut self.port
    }

    /// Closes the channel (`C`) and gives the port back.
    ///
    /// # Errors
    /// As the `C` command fails; the port is lost then.
    pub fn close(mut self) -> Result<P, SlcanError> {
        self.command(&Command::Close)?;
        Ok(self.port)
    }

    /// Reads the status flags now (`F`), whatever the poll interval.
    ///
    /// # Errors
    /// [`SlcanError::NoStatus`] for adapters without `F`; as the command.
    pub fn status(&mut self) -> Result<StatusFlags, SlcanError> {
        if !self.config.dialect.replies() {
            return Err(SlcanError::NoStatus(self.config.dialect));
        }
        let cmd = Command::Status;
        self.write_command(&cmd)?;
        let flags = self.wait_reply(&cmd, |r| match r {
            Reply::Status(s) => Some(*s),
            _ => None,
        })?;
        self.flags = Some((Instant::now(), flags));
        if flags.frames_lost() {
            self.enqueue(Err(SlcanError::FramesLost { flags }));
        }
        Ok(flags)
    }

    /// Sends `cmd` and checks its acknowledgement (for the commands that
    /// answer with `\r`, `z\r`/`Z\r` or BEL; `F`, `V`, `N` have typed
    /// accessors).
    ///
    /// # Errors
    /// [`SlcanError::Refused`] on BEL, [`SlcanError::NoReply`],
    /// [`SlcanError::UnexpectedReply`], I/O errors.
    pub fn command(&mut self, cmd: &Command) -> Result<(), SlcanError> {
        self.write_command(cmd)?;
        if !self.config.dialect.replies() {
            return Ok(());
        }
        self.wait_reply(cmd, |r| {
            matches!(r, Reply::Ok | Reply::Transmitted { .. }).then_some(())
        })
    }

    /// The adapter's version text (`V`).
    ///
    /// # Errors
    /// As [`Slcan::command`]; [`SlcanError::NoStatus`] for silent adapters.
    pub fn version(&mut self) -> Result<String, SlcanError> {
        if !self.config.dialect.replies() {
            return Err(SlcanError::NoStatus(self.config.dialect));
        }
        let cmd = Command::Version;
        self.write_command(&cmd)?;
        self.wait_reply(&cmd, |r| match r {
            Reply::Version(t) => Some(t.as_str().to_owned()),
            _ => None,
        })
    }

    fn link_lost(&self) -> Result<(), SlcanError> {
        match self.lost {
            Some(what) => Err(SlcanError::Disconnected { what, source: None }),
            None => Ok(()),
        }
    }

    fn io_failed(&mut self, what: &'static str, e: io::Error) -> SlcanError {
        if is_disconnect(&e) {
            self.lost = Some(what);
            SlcanError::Disconnected {
                what,
                source: Some(e),
            }
        } else {
            SlcanError::Io { what, source: e }
        }
    }

    fn write_command(&mut self, cmd: &Command) -> Result<(), SlcanError> {
        self.link_lost()?;
        // Answers to earlier commands (late ones) are not this one's.
        self.stale += self.replies.len() as u64;
        self.replies.clear();
        self.out.clear();
        cmd.encode(&mut self.out);
        let r = write_and_drain(&mut self.port, &self.out);
        r.map_err(|e| self.io_failed(cmd.name(), e))
    }

    /// Reads once (waiting up to `timeout`) and decodes what came.
    /// Returns whether anything was read.
    fn read_some(&mut self, what: &'static str, timeout: Duration) -> Result<bool, SlcanError> {
        self.link_lost()?;
        if let Err(e) = self.port.set_read_timeout(timeout) {
            return Err(self.io_failed(what, e));
        }
        let mut buf = [0u8; 256];
        let n = match self.port.read(&mut buf) {
            Ok(0) => {
                self.lost = Some(what);
                return Err(SlcanError::Disconnected { what, source: None });
            }
            Ok(n) => n,
            Err(e) if is_timeout(&e) => return Ok(false),
            Err(e) => return Err(self.io_failed(what, e)),
        };
        let mut decoder = core::mem::take(&mut self.decoder);
        for item in decoder.decode(&buf[..n]) {
            self.absorb(item);
        }
        self.decoder = decoder;
        Ok(true)
    }

    fn enqueue(&mut self, item: Result<ReceivedFrame, SlcanError>) {
        if self.rx.len() >= self.config.rx_capacity.max(1) {
            self.dropped += 1;
        } else {
            self.rx.push_back(item);
        }
    }

    fn absorb(&mut self, item: Result<Reply, DecodeError>) {
        match item {
            Err(source) => self.enqueue(Err(SlcanError::Decode { source })),
            Ok(Reply::Frame { frame, stamp }) => {
                let stamp = self.stamp(stamp);
                self.enqueue(Ok(ReceivedFrame {
                    stamp,
                    frame: frame.to_can(),
                }));
            }
            Ok(Reply::TxEvent { .. }) => self.tx_events += 1,
            Ok(r) => {
                if self.replies.len() >= MAX_REPLIES {
                    self.stale += 1;
                } else {
                    self.replies.push_back(r);
                }
            }
        }
    }

    fn stamp(&mut self, stamp: Option<WireStamp>) -> Timestamp {
        match stamp {
            None => self.clock.now(),
            Some(WireStamp::Millis(ms)) => {
                if self.last_ms.is_some_and(|last| ms < last) {
                    self.wire_epoch_ms += u64::from(MILLIS_WRAP);
                }
                self.last_ms = Some(ms);
                Timestamp::from_nanos((self.wire_epoch_ms + u64::from(ms)) * 1_000_000)
            }
            Some(WireStamp::Micros(us)) => {
                if self.last_us.is_some_and(|last| us < last) {
                    self.wire_epoch_us += 1 << 32;
                }
                self.last_us = Some(us);
                Timestamp::from_nanos((self.wire_epoch_us + u64::from(us)) * 1_000)
            }
        }
    }

    /// Waits for the reply `accept` takes; BEL is [`SlcanError::Refused`].
    fn wait_reply<T>(
        &mut self,
        cmd: &Command,
        accept: impl Fn(&Reply) -> Option<T>,
    ) -> Result<T, SlcanError> {
        let command = cmd.name();
        let timeout = self.config.reply_timeout;
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(r) = self.replies.pop_front() {
                if let Some(v) = accept(&r) {
                    return Ok(v);
                }
                if r == Reply::Error {
                    return Err(SlcanError::Refused { command });
                }
                return Err(SlcanError::UnexpectedReply { command, reply: r });
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(SlcanError::NoReply { command, timeout });
            }
            self.read_some(command, left)?;
        }
    }

    /// Discards what the adapter sent before we opened.
    fn discard_input(&mut self) -> Result<(), SlcanError> {
        while self.read_some("discarding stale input", Duration::ZERO)? {}
        self.decoder.reset();
        self.rx.clear();
        self.replies.clear();
        Ok(())
    }

    /// A BEL after a frame: the status flags say why.
    fn refused_frame(&mut self, command: &'static str) -> SlcanError {
        match self.status() {
            Ok(flags) if flags.bus_off() => SlcanError::BusOff { flags },
            Ok(flags) if flags.tx_fifo_full() => SlcanError::TxQueueFull { flags },
            _ => SlcanError::Refused { command },
        }
    }
}

/// The non-waiting halves of [`CanBus::send`], for the tokio side
/// ([`super::tokio_io`]): the command goes out, then the reply is looked
/// for in what has arrived, without waiting for more.
impl<P: SlcanPort, C: Clock> Slcan<P, C> {
    /// Writes the transmit command for `frame`. Returns the command's name
    /// when the adapter will acknowledge it (none for silent dialects).
    pub(crate) fn begin_transmit(
        &mut self,
        frame: &CanFrame,
    ) -> Result<Option<&'static str>, SlcanError> {
        let f = SlcanFrame::from_can(frame).ok_or(SlcanError::ErrorFrameNotSendable)?;
        let cmd = Command::Transmit(f);
        self.write_command(&cmd)?;
        Ok(self.config.dialect.replies().then(|| cmd.name()))
    }

    /// Reads what is there (no wait) and takes the acknowledgement of
    /// transmit `command` if it has come: `Some(Ok)` sent, `Some(Err)`
    /// refused (the status flags say why, as [`CanBus::send`] reports it),
    /// `None` not yet.
    pub(crate) fn poll_transmit(
        &mut self,
        command: &'static str,
    ) -> Option<Result<(), SlcanError>> {
        loop {
            match self.read_some(command, Duration::ZERO) {
                Ok(true) => {}
                Ok(false) => break,
                Err(e) => return Some(Err(e)),
            }
        }
        let r = self.replies.pop_front()?;
        Some(match r {
            Reply::Ok | Reply::Transmitted { .. } => Ok(()),
            Reply::Error => Err(self.refused_frame(command)),
            reply => Err(SlcanError::UnexpectedReply { command, reply }),
        })
    }

    /// The error of transmit `command` unanswered within the reply timeout.
    pub(crate) const fn transmit_unanswered(&self, command: &'static str) -> SlcanError {
        SlcanError::NoReply {
            command,
            timeout: self.config.reply_timeout,
        }
    }
}

impl<P: SlcanPort, C: Clock> CanBus for Slcan<P, C> {
    type Error = SlcanError;

    fn send(&mut self, frame: &CanFrame) -> Result<(), SlcanError> {
        let f = SlcanFrame::from_can(frame).ok_or(SlcanError::ErrorFrameNotSendable)?;
        let cmd = Command::Transmit(f);
        match self.command(&cmd) {
            Err(SlcanError::Refused { command }) => Err(self.refused_frame(command)),
            r => r,
        }
    }

    fn receive(&mut self, timeout: Duration) -> Result<Option<ReceivedFrame>, SlcanError> {
        let deadline = Instant::now() + timeout;
        loop {
            // Control replies now are late answers to commands that gave up.
            self.stale += self.replies.len() as u64;
            self.replies.clear();
            if let Some(item) = self.rx.pop_front() {
                return item.map(Some);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            let got = self.read_some("receive", left)?;
            if !got && left.is_zero() && self.rx.is_empty() {
                return Ok(None);
            }
        }
    }

    fn bus_state(&mut self) -> Result<BusState, SlcanError> {
        let fresh = self
            .flags
            .filter(|(at, _)| at.elapsed() < self.config.status_interval);
        let flags = match fresh {
            Some((_, f)) => f,
            None => self.status()?,
        };
        Ok(flags.bus_state())
    }
}
