//! [`FlirPtu`]: a FLIR (Directed Perception) PTU over a serial byte stream.

use core::fmt;
use core::time::Duration;
use std::io::{self, Read, Write};
use std::time::Instant;

use hotcell_hal::pantilt::{
    PanTilt, PanTiltHome, PanTiltLimits, PanTiltPair, PanTiltProfile, PanTiltState,
};
use hotcell_hal::{
    Bounds, Clock, Device, DeviceClass, DeviceInfo, Error, ErrorKind, ErrorType, FaultCode, Health,
    MonotonicClock,
};

use super::codec::{
    Axis, Command, MAX_LINE, ProtocolError, Query, Reply, ReplyValue, Setting, parse_reply,
};
#[cfg(unix)]
use crate::relink::serial_opener;
use crate::relink::{Relink, is_disconnect, write_and_drain};
use crate::scale::{Scale, ScaleError};

/// Arc-seconds per radian.
const ARCSEC_PER_RAD: f64 = 180.0 * 3600.0 / core::f64::consts::PI;

/// The fault code of a `!` reply the driver cannot class as a refused
/// argument or command (the PTU has no numeric error codes): `0x0021`,
/// ASCII `!`.
pub const PTU_FAULT: FaultCode = FaultCode(0x0021);

/// The fault code of the unit's asynchronous `!P` (pan limit hit: the axis
/// lost synchrony and needs a reset).
pub const PAN_LIMIT_HIT: FaultCode = FaultCode(0x2150);

/// The fault code of the unit's asynchronous `!T` (tilt limit hit).
pub const TILT_LIMIT_HIT: FaultCode = FaultCode(0x2154);

/// How the driver talks to the unit.
#[derive(Debug, Clone, PartialEq)]
pub struct FlirPtuConfig {
    /// The device's name in the cell config.
    pub name: String,
    /// The model reported in [`DeviceInfo`] (the protocol does not say).
    pub model: String,
    /// How long to wait for a reply line. The port's own read timeout must
    /// not be longer (see [`FlirPtu::open`]).
    pub reply_timeout: Duration,
    /// How long to wait for the answer to `R` (reset) and `A` (await),
    /// which the unit gives only when the motion is over.
    pub motion_timeout: Duration,
    /// Whether [`PanTiltHome::home`] re-references the axes with `R` before
    /// moving to (0, 0). Off by default: the unit references itself at
    /// power-up, and `R` blocks for the whole calibration run.
    pub reset_on_home: bool,
    /// The highest acceleration accepted, rad/s²; `None` takes the
    /// acceleration the unit reports at open (the protocol has no query for
    /// an acceleration limit).
    pub max_acceleration: Option<PanTiltPair>,
    /// After the link was lost, how long to wait between attempts to
    /// re-open it (only for a driver that knows how: [`FlirPtu::open_serial`]
    /// or [`FlirPtu::reopen_with`]).
    pub reconnect_interval: Duration,
}

impl Default for FlirPtuConfig {
    fn default() -> Self {
        Self {
            name: "ptu".into(),
            model: "PTU-D46".into(),
            reply_timeout: Duration::from_millis(200),
            motion_timeout: Duration::from_secs(60),
            reset_on_home: false,
            max_acceleration: None,
            reconnect_interval: Duration::from_millis(500),
        }
    }
}

/// An error of the FLIR PTU driver.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PtuError {
    /// No (complete) reply within the deadline.
    #[error("{device}: no reply to `{command}` within {timeout:?}")]
    Timeout {
        /// Device name.
        device: String,
        /// The command sent.
        command: Command,
        /// The deadline.
        timeout: Duration,
    },
    /// The link is gone (end of file, broken pipe, I/O error on the tty).
    /// The driver stays disconnected: open it again to recover.
    #[error("{device}: link lost at `{command}`")]
    Disconnected {
        /// Device name.
        device: String,
        /// The command being exchanged.
        command: Command,
        /// The I/O error, if there was one (none for end of file).
        #[source]
        source: Option<io::Error>,
    },
    /// Another I/O error.
    #[error("{device}: I/O error at `{command}`")]
    Io {
        /// Device name.
        device: String,
        /// The command being exchanged.
        command: Command,
        /// The error.
        #[source]
        source: io::Error,
    },
    /// The reply did not follow the protocol.
    #[error("{device}: bad reply to `{command}`")]
    Protocol {
        /// Device name.
        device: String,
        /// The command sent.
        command: Command,
        /// What was wrong.
        #[source]
        source: ProtocolError,
    },
    /// The unit answered `!`: the command was not executed.
    #[error("{device}: unit refused `{command}`: {message}")]
    Refused {
        /// Device name.
        device: String,
        /// The command sent.
        command: Command,
        /// The unit's message.
        message: String,
        /// Its classification ([`refusal_kind`]).
        kind: ErrorKind,
    },
    /// A command argument outside the unit's limits, refused by the driver
    /// before anything was sent.
    #[error("{device}: {what} {value} outside {bounds}; refused")]
    OutOfRange {
        /// Device name.
        device: String,
        /// What was commanded.
        what: &'static str,
        /// The value.
        value: f64,
        /// The allowed range.
        bounds: Bounds,
    },
    /// A NaN or infinite command argument, refused before anything was
    /// sent.
    #[error("{device}: {what} is not finite ({value})")]
    NonFinite {
        /// Device name.
        device: String,
        /// What was commanded.
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// A counts ↔ SI conversion failed.
    #[error("{device}: {what}")]
    Scale {
        /// Device name.
        device: String,
        /// What was converted.
        what: &'static str,
        /// The conversion error.
        #[source]
        source: ScaleError,
    },
    /// The unit reported an implausible value (a zero resolution, inverted
    /// limits…).
    #[error("{device}: implausible {what} from the unit: {detail}")]
    InvalidData {
        /// Device name.
        device: String,
        /// Which value.
        what: &'static str,
        /// What was wrong.
        detail: String,
    },
}

impl Error for PtuError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Timeout { .. } => ErrorKind::Timeout,
            Self::Disconnected { .. } => ErrorKind::Disconnected,
            Self::Io { .. } => ErrorKind::Other,
            Self::Protocol { .. } => ErrorKind::Protocol,
            Self::Refused { kind, .. } => *kind,
            Self::OutOfRange { .. } => ErrorKind::OutOfRange,
            Self::NonFinite { .. } => ErrorKind::InvalidCommand,
            Self::Scale { source, .. } => source.kind(),
            Self::InvalidData { .. } => ErrorKind::InvalidData,
        }
    }
}

/// Classifies the message of a `!` reply: limit and bound violations
/// ("Maximum allowable Pan position is 3090", "Pan speed cannot exceed…")
/// are [`ErrorKind::OutOfRange`]; unknown commands and malformed arguments
/// ("Illegal command") [`ErrorKind::InvalidCommand`]; the asynchronous
/// limit hits `!P` / `!T` and anything else [`ErrorKind::DeviceFault`].
#[must_use]
pub fn refusal_kind(message: &str) -> ErrorKind {
    let m = message.to_ascii_lowercase();
    match m.trim() {
        "p" => return ErrorKind::DeviceFault(PAN_LIMIT_HIT),
        "t" => return ErrorKind::DeviceFault(TILT_LIMIT_HIT),
        _ => {}
    }
    let has = |w: &[&str]| w.iter().any(|w| m.contains(w));
    if has(&[
        "allowable",
        "exceed",
        "cannot be less",
        "out of range",
        "limit",
        "bound",
        "too ",
    ]) {
        ErrorKind::OutOfRange
    } else if has(&["illegal", "unknown", "invalid", "unrecognized", "syntax"]) {
        ErrorKind::InvalidCommand
    } else {
        ErrorKind::DeviceFault(PTU_FAULT)
    }
}

/// One axis' calibration, read from the unit at open.
#[derive(Debug, Clone, Copy)]
struct AxisCal {
    scale: Scale,
    min: i64,
    max: i64,
    lower_speed: i64,
    upper_speed: i64,
    /// Highest acceleration accepted, rad/s².
    max_accel: f64,
}

/// A profile value: the counts sent and the SI value they were asked as.
#[derive(Debug, Clone, Copy)]
struct Sent {
    counts: i64,
    si: f64,
}

/// A FLIR PTU (PTU-D46 family ASCII command set) on a serial byte stream.
///
/// [`FlirPtu::open`] puts the unit in echo-off, terse, immediate-execution
/// mode with limits enforced, reads its resolution (`PR`/`TR`), position
/// limits (`PN`/`PX`/`TN`/`TX`), speed bounds (`PU`/`TU`, `PL`/`TL`) and
/// profile, and converts everything to rad with one [`Scale`] per axis.
///
/// - Every exchange is blocking: one command, one reply line, within
///   [`FlirPtuConfig::reply_timeout`].
/// - Targets outside the limits and speeds or accelerations outside their
///   bounds are refused locally ([`ErrorKind::OutOfRange`]) before
///   anything is sent.
/// - [`PanTilt::state`] reads `PP`/`TP` (position) and `PD`/`TD` (the
///   unit's *current* speed, a magnitude): the velocity's sign is the
///   direction towards the target, or, with no target (after a halt), of
///   the last position change. `settled` means both current speeds are
///   zero and each axis is at its commanded target (after a halt: stopped
///   anywhere). The stamp is the clock's time when `PP` was sent.
/// - Speeds are sent as whole positions/s rounded down, so a move never
///   runs faster than asked; [`PanTiltProfile::profile`] reports the SI
///   value that was asked while the unit still holds the counts it was
///   sent.
pub struct FlirPtu<P, C = MonotonicClock> {
    port: P,
    clock: C,
    config: FlirPtuConfig,
    axes: [AxisCal; 2],
    limits: PanTiltLimits,
    firmware: Option<String>,
    target: [Option<i64>; 2],
    last_pos: [Option<i64>; 2],
    speed: [Sent; 2],
    accel: [Sent; 2],
    rx: Vec<u8>,
    tx: Vec<u8>,
    link_lost: bool,
    /// A reply may still be on its way (the last exchange timed out or
    /// read something that was not its reply): drain before the next
    /// command so replies stay paired with their commands.
    resync: bool,
    relink: Relink<P>,
    health: Health,
}

impl<P, C> fmt::Debug for FlirPtu<P, C> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FlirPtu")
            .field("name", &self.config.name)
            .field("limits", &self.limits)
            .field("target", &self.target)
            .field("health", &self.health)
            .finish_non_exhaustive()
    }
}

impl<P: Read + Write> FlirPtu<P, MonotonicClock> {
    /// Opens the unit on `port`, stamping feedback with the host's
    /// monotonic clock. See [`FlirPtu::open_with_clock`].
    ///
    /// # Errors
    /// As [`FlirPtu::open_with_clock`].
    pub fn open(port: P, config: FlirPtuConfig) -> Result<Self, PtuError> {
        Self::open_with_clock(port, config, MonotonicClock::new())
    }
}

#[cfg(unix)]
impl FlirPtu<serialport::TTYPort, MonotonicClock> {
    /// Opens the serial device at `path` (8N1 at `baud`, read timeout
    /// [`FlirPtuConfig::reply_timeout`]) and the unit on it.
    ///
    /// # Errors
    /// [`PtuError::Disconnected`] when the port cannot be opened, else as
    /// [`FlirPtu::open_with_clock`].
    ///
    /// When the link is lost later (the adapter unplugged, the unit
    /// powered off), each call after [`FlirPtuConfig::reconnect_interval`]
    /// tries to open `path` again and, when it opens, repeats the open
    /// sequence (the unit may have been power-cycled) before the command.
    pub fn open_serial(path: &str, baud: u32, config: FlirPtuConfig) -> Result<Self, PtuError> {
        let open = serial_opener(path, baud, config.reply_timeout);
        let mut first = open.clone();
        let port = first().map_err(|e| PtuError::Disconnected {
            device: config.name.clone(),
            command: Command::EchoDisable,
            source: Some(e),
        })?;
        Ok(Self::open(port, config)?.reopen_with(open))
    }
}

impl<P: Read + Write, C: Clock> FlirPtu<P, C> {
    /// Opens the unit on `port` (a serial port whose read timeout is at
    /// most [`FlirPtuConfig::reply_timeout`]: the driver checks its
    /// deadline between reads), stamping feedback with `clock`.
    ///
    /// # Errors
    /// [`PtuError::Timeout`], [`PtuError::Disconnected`],
    /// [`PtuError::Protocol`] or [`PtuError::Refused`] from the set-up
    /// exchanges; [`PtuError::InvalidData`] for an unusable resolution or
    /// limits.
    pub fn open_with_clock(port: P, config: FlirPtuConfig, clock: C) -> Result<Self, PtuError> {
        let placeholder = AxisCal {
            scale: Scale::try_new(1.0, 0).map_err(|source| PtuError::Scale {
                device: config.name.clone(),
                what: "placeholder scale",
                source,
            })?,
            min: 0,
            max: 0,
            lower_speed: 0,
            upper_speed: 0,
            max_accel: 0.0,
        };
        let interval = config.reconnect_interval;
        let zero = Sent { counts: 0, si: 0.0 };
        let mut ptu = Self {
            port,
            clock,
            config,
            axes: [placeholder; 2],
            limits: PanTiltLimits {
                pan: Bounds::ZERO,
                tilt: Bounds::ZERO,
                max_speed: PanTiltPair::default(),
                max_acceleration: PanTiltPair::default(),
            },
            firmware: None,
            target: [None; 2],
            last_pos: [None; 2],
            speed: [zero; 2],
            accel: [zero; 2],
            rx: Vec::with_capacity(MAX_LINE),
            tx: Vec::with_capacity(32),
            link_lost: false,
            resync: false,
            relink: Relink::none(interval),
            health: Health::Ok,
        };
        ptu.init()?;
        Ok(ptu)
    }

    /// Makes the driver re-open its link with `reopen` once it was lost:
    /// each call after [`FlirPtuConfig::reconnect_interval`] tries it and,
    /// when it gives a port, repeats the open sequence on it before the
    /// command (so a unit that was power-cycled is set up again; its
    /// targets become its current position).
    #[must_use]
    pub fn reopen_with(mut self, reopen: impl FnMut() -> io::Result<P> + Send + 'static) -> Self {
        self.relink.set(reopen);
        self
    }

    /// The open sequence: modes, calibration, limits, profile, position.
    fn init(&mut self) -> Result<(), PtuError> {
        let ptu = self;
        // Echo may be on and feedback verbose (the factory defaults): the
        // first two replies may carry the echoed command.
        ptu.exchange_echoed(Command::EchoDisable)?;
        ptu.exchange_echoed(Command::FeedbackTerse)?;
        ptu.command(Command::ImmediateMode)?;
        ptu.command(Command::LimitsEnable)?;
        ptu.firmware = ptu.exchange(Command::Version)?.map(|v| v.to_string());
        let mut pos = [0; 2];
        for axis in Axis::BOTH {
            let i = axis.index();
            let res = ptu.query_f64(axis, Query::Resolution)?;
            if !(res.is_finite() && res > 0.0) {
                return Err(ptu.invalid("resolution", format!("{res} arc-seconds per position")));
            }
            let scale = Scale::from_resolution(res / ARCSEC_PER_RAD, 0).map_err(|source| {
                PtuError::Scale {
                    device: ptu.config.name.clone(),
                    what: "resolution",
                    source,
                }
            })?;
            let min = ptu.query_int(axis, Query::MinPosition)?;
            let max = ptu.query_int(axis, Query::MaxPosition)?;
            if min >= max {
                return Err(ptu.invalid("position limits", format!("[{min}, {max}]")));
            }
            let lower_speed = ptu.query_int(axis, Query::LowerSpeed)?.max(0);
            let upper_speed = ptu.query_int(axis, Query::UpperSpeed)?;
            if upper_speed <= 0 || upper_speed < lower_speed {
                return Err(ptu.invalid(
                    "speed bounds",
                    format!("[{lower_speed}, {upper_speed}] positions/s"),
                ));
            }
            let speed = ptu.query_int(axis, Query::Speed)?;
            let accel = ptu.query_int(axis, Query::Acceleration)?;
            let max_accel = match ptu.config.max_acceleration {
                Some(m) if axis == Axis::Pan => m.pan,
                Some(m) => m.tilt,
                None => scale.rate_to_si(accel),
            };
            if !(max_accel.is_finite() && max_accel > 0.0) {
                return Err(ptu.invalid("acceleration limit", format!("{max_accel} rad/s²")));
            }
            ptu.axes[i] = AxisCal {
                scale,
                min,
                max,
                lower_speed,
                upper_speed,
                max_accel,
            };
            ptu.speed[i] = Sent {
                counts: speed,
                si: scale.rate_to_si(speed),
            };
            ptu.accel[i] = Sent {
                counts: accel,
                si: scale.rate_to_si(accel),
            };
            pos[i] = ptu.query_int(axis, Query::Position)?;
        }
        let [p, t] = ptu.axes;
        let bounds = |c: &AxisCal, what| {
            Bounds::try_new(c.scale.to_si(c.min), c.scale.to_si(c.max))
                .map_err(|e| ptu.invalid(what, e.to_string()))
        };
        ptu.limits = PanTiltLimits {
            pan: bounds(&p, "pan limits")?,
            tilt: bounds(&t, "tilt limits")?,
            max_speed: PanTiltPair::new(
                p.scale.rate_to_si(p.upper_speed),
                t.scale.rate_to_si(t.upper_speed),
            ),
            max_acceleration: PanTiltPair::new(p.max_accel, t.max_accel),
        };
        ptu.target = [Some(pos[0]), Some(pos[1])];
        ptu.last_pos = ptu.target;
        Ok(())
    }

    /// Re-opens a lost link (at most once per reconnect interval) and sets
    /// the unit up again; the error of the attempt otherwise.
    fn relink(&mut self, cmd: Command) -> Result<(), PtuError> {
        let device = self.name();
        let lost = || PtuError::Disconnected {
            device: device.clone(),
            command: cmd,
            source: None,
        };
        let Some(opened) = self.relink.attempt() else {
            return Err(lost());
        };
        let port = opened.map_err(|e| PtuError::Disconnected {
            device: device.clone(),
            command: cmd,
            source: Some(e),
        })?;
        self.port = port;
        self.link_lost = false;
        self.rx.clear();
        // A failure part-way leaves the link lost again (or the error's
        // health); the next call retries.
        self.init()
    }

    /// The firmware banner the unit reported (`V`).
    #[must_use]
    pub fn firmware(&self) -> Option<&str> {
        self.firmware.as_deref()
    }

    /// The counts ↔ rad scale of `axis`.
    #[must_use]
    pub fn scale(&self, axis: Axis) -> Scale {
        self.axes[axis.index()].scale
    }

    /// Gives the port back.
    #[must_use]
    pub fn into_inner(self) -> P {
        self.port
    }

    /// Sends any command and returns the unit's answer, without the local
    /// limit checks (the unit's own limits still apply). For diagnostics
    /// and tests; a command that moves the unit makes the driver forget its
    /// targets, so `settled` then only means "both axes stopped".
    ///
    /// # Errors
    /// [`PtuError::Refused`] for a `!` reply, else as the exchange fails
    /// ([`PtuError::Timeout`], [`PtuError::Disconnected`],
    /// [`PtuError::Protocol`]).
    pub fn exec(&mut self, cmd: Command) -> Result<Option<ReplyValue>, PtuError> {
        if cmd.moves() {
            self.target = [None; 2];
        }
        let r = match cmd {
            Command::Await | Command::Reset => {
                self.exchange_within(cmd, self.config.motion_timeout)
            }
            _ => self.exchange(cmd),
        };
        self.track(r)
    }

    /// Blocks until the commanded moves are finished (`A`), at most
    /// [`FlirPtuConfig::motion_timeout`].
    ///
    /// # Errors
    /// As [`FlirPtu::exec`].
    pub fn await_motion(&mut self) -> Result<(), PtuError> {
        let r = self
            .exchange_within(Command::Await, self.config.motion_timeout)
            .map(|_| ());
        self.track(r)
    }

    fn name(&self) -> String {
        self.config.name.clone()
    }

    fn invalid(&self, what: &'static str, detail: String) -> PtuError {
        PtuError::InvalidData {
            device: self.name(),
            what,
            detail,
        }
    }

    fn track<T>(&mut self, r: Result<T, PtuError>) -> Result<T, PtuError> {
        match &r {
            Ok(_) => {
                if !matches!(self.health, Health::Fault(_)) {
                    self.health = Health::Ok;
                }
            }
            Err(e) => match e.kind() {
                ErrorKind::Disconnected | ErrorKind::Timeout => {
                    self.health = Health::Disconnected;
                }
                ErrorKind::DeviceFault(code) => self.health = Health::Fault(code),
                ErrorKind::OutOfRange | ErrorKind::InvalidCommand => {}
                _ => self.health = Health::Degraded(e.to_string()),
            },
        }
        r
    }

    fn exchange(&mut self, cmd: Command) -> Result<Option<ReplyValue>, PtuError> {
        self.exchange_within(cmd, self.config.reply_timeout)
    }

    fn exchange_within(
        &mut self,
        cmd: Command,
        timeout: Duration,
    ) -> Result<Option<ReplyValue>, PtuError> {
        self.send(cmd)?;
        let r = self
            .read_line(cmd, timeout)
            .and_then(|line| self.interpret(cmd, &line));
        if let Err(e) = &r
            && matches!(e.kind(), ErrorKind::Timeout | ErrorKind::Protocol)
        {
            self.resync = true;
        }
        r
    }

    /// Reads and drops whatever arrives until the port's read times out (at
    /// most a few lines' worth): a late reply to a command that timed out.
    fn drain_late_replies(&mut self) {
        let mut buf = [0u8; 64];
        for _ in 0..16 {
            match self.port.read(&mut buf) {
                Ok(n) if n > 0 => {}
                _ => break,
            }
        }
        self.resync = false;
    }

    /// An exchange whose reply may be preceded by the echoed command, on
    /// the same line (`ED *`) or on a line of its own.
    fn exchange_echoed(&mut self, cmd: Command) -> Result<Option<ReplyValue>, PtuError> {
        self.send(cmd)?;
        let token = cmd.to_string();
        loop {
            let line = self.read_line(cmd, self.config.reply_timeout)?;
            let text = String::from_utf8_lossy(&line);
            let t = text.trim();
            if t.eq_ignore_ascii_case(&token) {
                continue;
            }
            let stripped = match t.get(..token.len()) {
                Some(head) if head.eq_ignore_ascii_case(&token) => &t.as_bytes()[token.len()..],
                _ => &line[..],
            };
            let stripped = stripped.to_vec();
            return self.interpret(cmd, &stripped);
        }
    }

    fn interpret(&mut self, cmd: Command, line: &[u8]) -> Result<Option<ReplyValue>, PtuError> {
        match parse_reply(line) {
            Ok(Reply::Ok(v)) => Ok(v),
            Ok(Reply::Err(message)) => Err(PtuError::Refused {
                device: self.name(),
                command: cmd,
                kind: refusal_kind(&message),
                message,
            }),
            Err(source) => Err(PtuError::Protocol {
                device: self.name(),
                command: cmd,
                source,
            }),
        }
    }

    fn send(&mut self, cmd: Command) -> Result<(), PtuError> {
        if self.link_lost {
            self.relink(cmd)?;
        }
        if self.resync {
            self.drain_late_replies();
        }
        // Whatever is left over belongs to no command of ours (a late reply,
        // an asynchronous `!P`): drop it so replies stay paired.
        self.rx.clear();
        self.tx.clear();
        cmd.encode(&mut self.tx);
        let r = write_and_drain(&mut self.port, &self.tx);
        r.map_err(|e| self.io_error(cmd, e))
    }

    fn io_error(&mut self, cmd: Command, e: io::Error) -> PtuError {
        if is_disconnect(&e) {
            self.link_lost = true;
            PtuError::Disconnected {
                device: self.name(),
                command: cmd,
                source: Some(e),
            }
        } else if matches!(
            e.kind(),
            io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock
        ) {
            PtuError::Timeout {
                device: self.name(),
                command: cmd,
                timeout: self.config.reply_timeout,
            }
        } else {
            PtuError::Io {
                device: self.name(),
                command: cmd,
                source: e,
            }
        }
    }

    /// The next non-empty line (without its terminator).
    ///
    /// The deadline is checked only after a read that brought nothing (so
    /// a reply already waiting is never reported late because this thread
    /// was descheduled), and unconditionally at twice the deadline (a unit
    /// spewing blank lines).
    fn read_line(&mut self, cmd: Command, timeout: Duration) -> Result<Vec<u8>, PtuError> {
        let start = Instant::now();
        let mut buf = [0u8; 64];
        // Bytes of an overlong line dropped so far: the rest of that line is
        // read and dropped too, so the next reply starts clean.
        let mut overlong: Option<usize> = None;
        loop {
            while let Some(end) = self.rx.iter().position(|&b| b == b'\r' || b == b'\n') {
                let line: Vec<u8> = self.rx.drain(..=end).take(end).collect();
                if let Some(len) = overlong {
                    return Err(self.protocol(
                        cmd,
                        ProtocolError::Overlong {
                            len: len + line.len(),
                            max: MAX_LINE,
                        },
                    ));
                }
                if line.iter().any(|b| !b.is_ascii_whitespace()) {
                    return Ok(line);
                }
            }
            if self.rx.len() > MAX_LINE || overlong.is_some() {
                *overlong.get_or_insert(0) += self.rx.len();
                self.rx.clear();
            }
            let got = match self.port.read(&mut buf) {
                Ok(0) => {
                    self.link_lost = true;
                    return Err(PtuError::Disconnected {
                        device: self.name(),
                        command: cmd,
                        source: None,
                    });
                }
                Ok(n) => {
                    self.rx.extend_from_slice(&buf[..n]);
                    true
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::TimedOut
                            | io::ErrorKind::WouldBlock
                            | io::ErrorKind::Interrupted
                    ) =>
                {
                    false
                }
                Err(e) => return Err(self.io_error(cmd, e)),
            };
            let waited = start.elapsed();
            if (!got && waited >= timeout) || waited >= 2 * timeout {
                return Err(self.expired(cmd, timeout, overlong));
            }
        }
    }

    /// The error for a reply that did not complete in time.
    fn expired(&mut self, cmd: Command, timeout: Duration, overlong: Option<usize>) -> PtuError {
        if let Some(len) = overlong {
            self.rx.clear();
            return self.protocol(cmd, ProtocolError::Overlong { len, max: MAX_LINE });
        }
        if self.rx.iter().all(u8::is_ascii_whitespace) {
            self.rx.clear();
            return PtuError::Timeout {
                device: self.name(),
                command: cmd,
                timeout,
            };
        }
        let partial = String::from_utf8_lossy(&self.rx).into_owned();
        self.rx.clear();
        self.protocol(cmd, ProtocolError::Truncated { partial })
    }

    fn protocol(&self, cmd: Command, source: ProtocolError) -> PtuError {
        PtuError::Protocol {
            device: self.name(),
            command: cmd,
            source,
        }
    }

    fn command(&mut self, cmd: Command) -> Result<(), PtuError> {
        self.exchange(cmd).map(|_| ())
    }

    fn query_value(&mut self, axis: Axis, q: Query) -> Result<ReplyValue, PtuError> {
        let cmd = Command::Get(axis, q);
        self.exchange(cmd)?.ok_or_else(|| PtuError::Protocol {
            device: self.name(),
            command: cmd,
            source: ProtocolError::Unexpected {
                expected: "a value",
                got: "*".into(),
            },
        })
    }

    fn query_int(&mut self, axis: Axis, q: Query) -> Result<i64, PtuError> {
        match self.query_value(axis, q)? {
            ReplyValue::Int(i) => Ok(i),
            ReplyValue::Text(got) => Err(PtuError::Protocol {
                device: self.name(),
                command: Command::Get(axis, q),
                source: ProtocolError::Unexpected {
                    expected: "an integer",
                    got,
                },
            }),
        }
    }

    fn query_f64(&mut self, axis: Axis, q: Query) -> Result<f64, PtuError> {
        let v = self.query_value(axis, q)?;
        v.as_f64().ok_or_else(|| PtuError::Protocol {
            device: self.name(),
            command: Command::Get(axis, q),
            source: ProtocolError::Unexpected {
                expected: "a decimal number",
                got: v.to_string(),
            },
        })
    }

    fn finite(&self, what: &'static str, value: f64) -> Result<f64, PtuError> {
        if value.is_finite() {
            Ok(value)
        } else {
            Err(PtuError::NonFinite {
                device: self.name(),
                what,
                value,
            })
        }
    }

    fn out_of_range(&self, what: &'static str, value: f64, bounds: Bounds) -> PtuError {
        PtuError::OutOfRange {
            device: self.name(),
            what,
            value,
            bounds,
        }
    }

    /// Checks a target against the limits and converts it to counts.
    fn target_counts(&self, target: PanTiltPair) -> Result<[i64; 2], PtuError> {
        let p = self.finite("pan target", target.pan)?;
        let t = self.finite("tilt target", target.tilt)?;
        let mut out = [0; 2];
        for (axis, v, b, what) in [
            (Axis::Pan, p, self.limits.pan, "pan target"),
            (Axis::Tilt, t, self.limits.tilt, "tilt target"),
        ] {
            let c = &self.axes[axis.index()];
            if !b.contains(v) {
                return Err(self.out_of_range(what, v, b));
            }
            let n = c.scale.to_counts(v, 32).map_err(|source| PtuError::Scale {
                device: self.name(),
                what,
                source,
            })?;
            out[axis.index()] = n.clamp(c.min, c.max);
        }
        Ok(out)
    }

    fn send_targets(&mut self, counts: [i64; 2]) -> Result<(), PtuError> {
        for axis in Axis::BOTH {
            let i = axis.index();
            self.target[i] = None;
            self.command(Command::Set(axis, Setting::Position, counts[i]))?;
            self.target[i] = Some(counts[i]);
        }
        Ok(())
    }

    fn move_to_inner(&mut self, target: PanTiltPair) -> Result<(), PtuError> {
        let counts = self.target_counts(target)?;
        self.send_targets(counts)
    }

    fn move_by_inner(&mut self, delta: PanTiltPair) -> Result<(), PtuError> {
        self.finite("pan delta", delta.pan)?;
        self.finite("tilt delta", delta.tilt)?;
        let mut base = [0.0; 2];
        for axis in Axis::BOTH {
            let i = axis.index();
            let counts = match self.target[i] {
                Some(t) => t,
                None => self.query_int(axis, Query::DesiredPosition)?,
            };
            base[i] = self.axes[i].scale.to_si(counts);
        }
        self.move_to_inner(PanTiltPair::new(base[0] + delta.pan, base[1] + delta.tilt))
    }

    fn state_inner(&mut self) -> Result<PanTiltState, PtuError> {
        let stamp = self.clock.now();
        let pos = [
            self.query_int(Axis::Pan, Query::Position)?,
            self.query_int(Axis::Tilt, Query::Position)?,
        ];
        let speed = [
            self.query_int(Axis::Pan, Query::CurrentSpeed)?,
            self.query_int(Axis::Tilt, Query::CurrentSpeed)?,
        ];
        let mut vel = [0.0; 2];
        let mut settled = true;
        for i in 0..2 {
            let s = speed[i];
            let dir = if s < 0 {
                -1
            } else if let Some(t) = self.target[i].filter(|&t| t != pos[i]) {
                (t - pos[i]).signum()
            } else if let Some(l) = self.last_pos[i].filter(|&l| l != pos[i]) {
                (pos[i] - l).signum()
            } else {
                1
            };
            vel[i] = self.axes[i].scale.rate_to_si(s.abs() * dir);
            let here = self.target[i].is_none_or(|t| t == pos[i]);
            settled &= s == 0 && here;
            if s == 0 && self.target[i].is_none() {
                // Stopped after a halt: where it stands is the target now.
                self.target[i] = Some(pos[i]);
            }
        }
        self.last_pos = [Some(pos[0]), Some(pos[1])];
        Ok(PanTiltState {
            stamp,
            position: PanTiltPair::new(
                self.axes[0].scale.to_si(pos[0]),
                self.axes[1].scale.to_si(pos[1]),
            ),
            velocity: PanTiltPair::new(vel[0], vel[1]),
            settled,
        })
    }

    fn set_speed_inner(&mut self, speed: PanTiltPair) -> Result<(), PtuError> {
        let mut counts = [0; 2];
        for (axis, v, what) in [
            (Axis::Pan, speed.pan, "pan speed"),
            (Axis::Tilt, speed.tilt, "tilt speed"),
        ] {
            let v = self.finite(what, v)?;
            let c = self.axes[axis.index()];
            let lo = c.scale.rate_to_si(c.lower_speed.max(1));
            let hi = c.scale.rate_to_si(c.upper_speed);
            let bounds = Bounds::try_new(lo.min(hi), hi).unwrap_or(Bounds::ZERO);
            // Whole positions/s, rounded down (a hair of slack for a value
            // that is itself a whole count converted to rad/s).
            let n = (v * c.scale.counts_per_unit() + 1e-6).floor();
            if !(v > 0.0 && v <= hi * (1.0 + 1e-12)) || n < c.lower_speed.max(1) as f64 {
                return Err(self.out_of_range(what, v, bounds));
            }
            counts[axis.index()] = (n as i64).min(c.upper_speed);
        }
        for axis in Axis::BOTH {
            let i = axis.index();
            self.command(Command::Set(axis, Setting::Speed, counts[i]))?;
            self.speed[i] = Sent {
                counts: counts[i],
                si: if axis == Axis::Pan {
                    speed.pan
                } else {
                    speed.tilt
                },
            };
        }
        Ok(())
    }

    fn set_acceleration_inner(&mut self, a: PanTiltPair) -> Result<(), PtuError> {
        let mut counts = [0; 2];
        for (axis, v, what) in [
            (Axis::Pan, a.pan, "pan acceleration"),
            (Axis::Tilt, a.tilt, "tilt acceleration"),
        ] {
            let v = self.finite(what, v)?;
            let c = self.axes[axis.index()];
            let bounds = Bounds::try_new(0.0, c.max_accel).unwrap_or(Bounds::ZERO);
            if !(v > 0.0 && v <= c.max_accel * (1.0 + 1e-12)) {
                return Err(self.out_of_range(what, v, bounds));
            }
            let n = c
                .scale
                .rate_to_counts(v, 32)
                .map_err(|source| PtuError::Scale {
                    device: self.name(),
                    what,
                    source,
                })?;
            counts[axis.index()] = n.max(1);
        }
        for axis in Axis::BOTH {
            let i = axis.index();
            self.command(Command::Set(axis, Setting::Acceleration, counts[i]))?;
            self.accel[i] = Sent {
                counts: counts[i],
                si: if axis == Axis::Pan { a.pan } else { a.tilt },
            };
        }
        Ok(())
    }

    fn profile_inner(&mut self) -> Result<(PanTiltPair, PanTiltPair), PtuError> {
        let mut out = [[0.0; 2]; 2];
        for axis in Axis::BOTH {
            let i = axis.index();
            let scale = self.axes[i].scale;
            for (k, q) in [Query::Speed, Query::Acceleration].into_iter().enumerate() {
                let n = self.query_int(axis, q)?;
                let sent = if k == 0 { self.speed[i] } else { self.accel[i] };
                out[k][i] = if n == sent.counts {
                    sent.si
                } else {
                    scale.rate_to_si(n)
                };
            }
        }
        Ok((
            PanTiltPair::new(out[0][0], out[0][1]),
            PanTiltPair::new(out[1][0], out[1][1]),
        ))
    }

    fn home_inner(&mut self) -> Result<(), PtuError> {
        let home = self.target_counts(PanTiltPair::default())?;
        if self.config.reset_on_home {
            self.target = [None; 2];
            self.exchange_within(Command::Reset, self.config.motion_timeout)?;
        }
        self.send_targets(home)
    }
}

impl<P, C> ErrorType for FlirPtu<P, C> {
    type Error = PtuError;
}

impl<P: Read + Write, C: Clock> Device for FlirPtu<P, C> {
    fn info(&self) -> DeviceInfo {
        DeviceInfo {
            name: self.config.name.clone(),
            class: DeviceClass::PanTilt,
            vendor: "FLIR".into(),
            model: self.config.model.clone(),
            serial: None,
            firmware: self.firmware.clone(),
        }
    }

    fn health(&mut self) -> Health {
        self.health.clone()
    }
}

impl<P: Read + Write, C: Clock> PanTilt for FlirPtu<P, C> {
    fn limits(&self) -> PanTiltLimits {
        self.limits
    }

    fn move_to(&mut self, target: PanTiltPair) -> Result<(), PtuError> {
        let r = self.move_to_inner(target);
        self.track(r)
    }

    fn move_by(&mut self, delta: PanTiltPair) -> Result<(), PtuError> {
        let r = self.move_by_inner(delta);
        self.track(r)
    }

    fn halt(&mut self) -> Result<(), PtuError> {
        self.target = [None; 2];
        let r = self.command(Command::Halt(None));
        self.track(r)
    }

    fn state(&mut self) -> Result<PanTiltState, PtuError> {
        let r = self.state_inner();
        self.track(r)
    }
}

impl<P: Read + Write, C: Clock> PanTiltProfile for FlirPtu<P, C> {
    fn set_speed(&mut self, speed: PanTiltPair) -> Result<(), PtuError> {
        let r = self.set_speed_inner(speed);
        self.track(r)
    }

    fn set_acceleration(&mut self, acceleration: PanTiltPair) -> Result<(), PtuError> {
        let r = self.set_acceleration_inner(acceleration);
        self.track(r)
    }

    fn profile(&mut self) -> Result<(PanTiltPair, PanTiltPair), PtuError> {
        let r = self.profile_inner();
        self.track(r)
    }
}

impl<P: Read + Write, C: Clock> PanTiltHome for FlirPtu<P, C> {
    fn home(&mut self) -> Result<(), PtuError> {
        let r = self.home_inner();
        self.track(r)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use std::cell::RefCell;
    use std::collections::{HashMap, VecDeque};
    use std::rc::Rc;

    use super::*;
    use crate::ptu::codec::DELIM;

    /// Replies by command token; `overrides` take precedence over the
    /// defaults of a PTU-D46 (echo on at power-up for `ED`).
    type Overrides = Rc<RefCell<HashMap<String, Vec<u8>>>>;

    struct FakeUnit {
        pending: Vec<u8>,
        out: VecDeque<u8>,
        sent: Rc<RefCell<Vec<String>>>,
        overrides: Overrides,
        eof: Rc<RefCell<bool>>,
        /// Until then the unit's replies are held back (reads time out).
        stall_until: Rc<RefCell<Option<Instant>>>,
    }

    fn default_reply(token: &str) -> &'static [u8] {
        match token {
            "ED" => b"ED *\r\n",
            "V" => b"* Pan-Tilt Controller v2.14.0\r\n",
            "PR" | "TR" => b"* 185.1428\r\n",
            "PN" => b"* -3090\r\n",
            "PX" => b"* 3090\r\n",
            "TN" => b"* -907\r\n",
            "TX" => b"* 604\r\n",
            "PL" | "TL" => b"* 57\r\n",
            "PU" | "TU" => b"* 2902\r\n",
            "PS" | "TS" => b"* 1000\r\n",
            "PA" | "TA" => b"* 2000\r\n",
            "PP" | "TP" | "PD" | "TD" | "PO" | "TO" => b"* 0\r\n",
            _ => b"*\r\n",
        }
    }

    impl Write for FakeUnit {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            for &b in buf {
                if b == DELIM {
                    let token = String::from_utf8(core::mem::take(&mut self.pending)).unwrap();
                    let reply = self
                        .overrides
                        .borrow()
                        .get(&token)
                        .cloned()
                        .unwrap_or_else(|| default_reply(&token).to_vec());
                    self.out.extend(reply);
                    self.sent.borrow_mut().push(token);
                } else {
                    self.pending.push(b);
                }
            }
            Ok(buf.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    impl Read for FakeUnit {
        fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
            let stalled = self
                .stall_until
                .borrow()
                .is_some_and(|t| Instant::now() < t);
            if stalled {
                std::thread::sleep(Duration::from_millis(1));
                return Err(io::Error::new(io::ErrorKind::TimedOut, "stalled"));
            }
            if self.out.is_empty() {
                return if *self.eof.borrow() {
                    Ok(0)
                } else {
                    Err(io::Error::new(io::ErrorKind::TimedOut, "no data"))
                };
            }
            let n = buf.len().min(self.out.len()).min(7);
            for (d, s) in buf.iter_mut().zip(self.out.drain(..n)) {
                *d = s;
            }
            Ok(n)
        }
    }

    struct Rig {
        ptu: FlirPtu<FakeUnit>,
        sent: Rc<RefCell<Vec<String>>>,
        overrides: Overrides,
        eof: Rc<RefCell<bool>>,
        stall_until: Rc<RefCell<Option<Instant>>>,
    }

    impl Rig {
        fn reply(&self, token: &str, bytes: &[u8]) {
            self.overrides
                .borrow_mut()
                .insert(token.into(), bytes.to_vec());
        }
    }

    fn rig() -> Rig {
        let sent = Rc::default();
        let overrides = Overrides::default();
        let eof = Rc::default();
        let stall_until = Rc::default();
        let unit = FakeUnit {
            pending: Vec::new(),
            out: VecDeque::new(),
            sent: Rc::clone(&sent),
            overrides: Rc::clone(&overrides),
            eof: Rc::clone(&eof),
            stall_until: Rc::clone(&stall_until),
        };
        let config = FlirPtuConfig {
            reply_timeout: Duration::from_millis(20),
            ..FlirPtuConfig::default()
        };
        let ptu = FlirPtu::open(unit, config).unwrap();
        Rig {
            ptu,
            sent,
            overrides,
            eof,
            stall_until,
        }
    }

    /// A reply that comes after the driver gave up on it is drained before
    /// the next command, so that command gets its own reply, not the late
    /// one.
    #[test]
    fn a_late_reply_is_not_taken_for_the_next_commands() {
        let mut r = rig();
        r.reply("PP", b"* 11\r\n");
        *r.stall_until.borrow_mut() = Some(Instant::now() + Duration::from_millis(60));
        let e = r
            .ptu
            .exec(Command::Get(Axis::Pan, Query::Position))
            .unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Timeout, "{e}");
        // The late "* 11" is now waiting on the line.
        std::thread::sleep(Duration::from_millis(70));
        r.reply("PP", b"* 22\r\n");
        let v = r
            .ptu
            .exec(Command::Get(Axis::Pan, Query::Position))
            .unwrap();
        assert_eq!(v, Some(ReplyValue::Int(22)));
        let v = r
            .ptu
            .exec(Command::Get(Axis::Pan, Query::Position))
            .unwrap();
        assert_eq!(v, Some(ReplyValue::Int(22)));
    }

    fn protocol_error(e: &PtuError) -> &ProtocolError {
        match e {
            PtuError::Protocol { source, .. } => source,
            other => panic!("not a protocol error: {other:?}"),
        }
    }

    #[test]
    fn open_handles_echo_and_reads_the_d46_figures() {
        let r = rig();
        let sent = r.sent.borrow();
        assert_eq!(&sent[..4], ["ED", "FT", "I", "LE"]);
        let res = 185.1428 / ARCSEC_PER_RAD;
        let l = r.ptu.limits();
        assert!((l.pan.max() - 3090.0 * res).abs() < 1e-12);
        assert!((l.tilt.min() + 907.0 * res).abs() < 1e-12);
        assert!((l.max_speed.tilt - 2902.0 * res).abs() < 1e-12);
        assert!((l.max_acceleration.pan - 2000.0 * res).abs() < 1e-12);
        assert_eq!(r.ptu.firmware(), Some("Pan-Tilt Controller v2.14.0"));
    }

    #[test]
    fn garbage_replies_are_protocol_errors() {
        let mut r = rig();
        for (reply, check) in [
            (&b"?? 12\r\n"[..], "status"),
            (b"* \xff\xfe\r\n", "utf8"),
            (b"* 1\x07\r\n", "control"),
            (b"* twelve\r\n", "unexpected"),
            (b"*\r\n", "unexpected"),
        ] {
            r.reply("PP", reply);
            let e = r.ptu.state().unwrap_err();
            assert_eq!(e.kind(), ErrorKind::Protocol, "{check}: {e:?}");
            let p = protocol_error(&e);
            let ok = match check {
                "status" => matches!(p, ProtocolError::BadStatus { .. }),
                "utf8" => matches!(p, ProtocolError::NotUtf8 { .. }),
                "control" => matches!(p, ProtocolError::ControlCharacter { .. }),
                _ => matches!(p, ProtocolError::Unexpected { .. }),
            };
            assert!(ok, "{check}: {p:?}");
        }
        assert!(matches!(r.ptu.health(), Health::Degraded(_)));
    }

    #[test]
    fn truncated_and_overlong_replies_are_protocol_errors() {
        let mut r = rig();
        r.reply("PP", b"* 12");
        let e = r.ptu.state().unwrap_err();
        assert!(matches!(
            protocol_error(&e),
            ProtocolError::Truncated { partial } if partial == "* 12"
        ));
        r.reply("PP", &[b'7'; 2 * MAX_LINE]);
        let e = r.ptu.state().unwrap_err();
        assert!(matches!(protocol_error(&e), ProtocolError::Overlong { .. }));
        // The error chain keeps the protocol error as source.
        let src = core::error::Error::source(&e).unwrap();
        assert!(src.to_string().contains("exceeds"));
        // Good replies work again afterwards.
        r.overrides.borrow_mut().clear();
        assert!(r.ptu.state().unwrap().settled);
    }

    #[test]
    fn silence_is_a_timeout() {
        let mut r = rig();
        r.reply("TP", b"");
        let e = r.ptu.state().unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Timeout);
        assert_eq!(r.ptu.health(), Health::Disconnected);
    }

    #[test]
    fn end_of_file_is_a_latched_disconnect() {
        let mut r = rig();
        r.reply("PP", b"");
        *r.eof.borrow_mut() = true;
        assert_eq!(r.ptu.state().unwrap_err().kind(), ErrorKind::Disconnected);
        let n = r.sent.borrow().len();
        assert_eq!(
            r.ptu.move_to(PanTiltPair::default()).unwrap_err().kind(),
            ErrorKind::Disconnected
        );
        assert_eq!(r.sent.borrow().len(), n, "nothing sent once disconnected");
    }

    #[test]
    fn refusals_map_by_message_and_keep_it() {
        let mut r = rig();
        r.reply("PP100", b"! Maximum allowable Pan position is 50\r\n");
        let target = PanTiltPair::new(100.0 / r.ptu.scale(Axis::Pan).counts_per_unit(), 0.0);
        let e = r.ptu.move_to(target).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::OutOfRange);
        assert!(
            matches!(&e, PtuError::Refused { message, .. } if message == "Maximum allowable Pan position is 50")
        );
        r.reply("H", b"! Illegal command\r\n");
        assert_eq!(r.ptu.halt().unwrap_err().kind(), ErrorKind::InvalidCommand);
        r.reply("H", b"! Motor driver overheated\r\n");
        assert_eq!(
            r.ptu.halt().unwrap_err().kind(),
            ErrorKind::DeviceFault(PTU_FAULT)
        );
        assert_eq!(r.ptu.health(), Health::Fault(PTU_FAULT));
    }

    #[test]
    fn local_refusals_send_nothing() {
        let mut r = rig();
        let n = r.sent.borrow().len();
        let l = r.ptu.limits();
        let cases = [
            r.ptu.move_to(PanTiltPair::new(l.pan.max() + 0.01, 0.0)),
            r.ptu.move_to(PanTiltPair::new(0.0, f64::INFINITY)),
            r.ptu
                .set_speed(PanTiltPair::new(l.max_speed.pan * 1.01, 0.1)),
            r.ptu.set_speed(PanTiltPair::new(0.0, 0.1)),
            r.ptu.set_speed(PanTiltPair::new(0.1, -0.1)),
            r.ptu
                .set_acceleration(PanTiltPair::new(1.0, l.max_acceleration.tilt * 2.0)),
        ];
        let kinds: Vec<_> = cases.into_iter().map(|c| c.unwrap_err().kind()).collect();
        assert_eq!(
            kinds,
            [
                ErrorKind::OutOfRange,
                ErrorKind::InvalidCommand,
                ErrorKind::OutOfRange,
                ErrorKind::OutOfRange,
                ErrorKind::OutOfRange,
                ErrorKind::OutOfRange,
            ]
        );
        assert_eq!(r.sent.borrow().len(), n);
    }

    #[test]
    fn velocity_sign_follows_the_target() {
        let mut r = rig();
        let res = 1.0 / r.ptu.scale(Axis::Pan).counts_per_unit();
        r.ptu.move_to(PanTiltPair::new(-500.0 * res, 0.0)).unwrap();
        r.reply("PP", b"* -100\r\n");
        r.reply("PD", b"* 900\r\n");
        let s = r.ptu.state().unwrap();
        assert!((s.velocity.pan + 900.0 * res).abs() < 1e-12);
        assert!(!s.settled);
        r.reply("PP", b"* -500\r\n");
        r.reply("PD", b"* 0\r\n");
        assert!(r.ptu.state().unwrap().settled);
    }

    #[test]
    fn refusal_kinds() {
        assert_eq!(
            refusal_kind("Pan speed cannot exceed 1985 positions/sec"),
            ErrorKind::OutOfRange
        );
        assert_eq!(
            refusal_kind("Motor speed cannot be less than 31 pos/sec"),
            ErrorKind::OutOfRange
        );
        assert_eq!(refusal_kind("Illegal command"), ErrorKind::InvalidCommand);
        assert_eq!(refusal_kind("P"), ErrorKind::DeviceFault(PAN_LIMIT_HIT));
        assert_eq!(refusal_kind("T"), ErrorKind::DeviceFault(TILT_LIMIT_HIT));
        assert_eq!(refusal_kind(""), ErrorKind::DeviceFault(PTU_FAULT));
    }
}
