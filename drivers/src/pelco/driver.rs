//! [`PelcoD`]: a Pelco-D pan/tilt unit over a serial byte stream.

use core::fmt;
use core::time::Duration;
use std::io::{self, Read, Write};
use std::time::Instant;

use hotcell_hal::pantilt::{PanTilt, PanTiltLimits, PanTiltPair, PanTiltState};
use hotcell_hal::{
    Bounds, Clock, Device, DeviceClass, DeviceInfo, Error, ErrorKind, ErrorType, Health,
    MonotonicClock, Timestamp,
};

use super::codec::{Command, FrameParser, POSITION_SPAN, ProtocolError};
#[cfg(unix)]
use crate::relink::serial_opener;
use crate::relink::{Relink, is_disconnect, write_and_drain};

/// Radians per wire position (a hundredth of a degree).
pub const RAD_PER_POSITION: f64 = core::f64::consts::PI / 18_000.0;

/// The wire position (hundredths of a degree, `0..36000`) of the angle
/// `rad`, taken modulo a full turn and rounded to the nearest position;
/// `None` for a non-finite angle.
#[must_use]
pub fn position_of(rad: f64) -> Option<u16> {
    if !rad.is_finite() {
        return None;
    }
    let span = f64::from(POSITION_SPAN);
    let n = (rad / RAD_PER_POSITION).round().rem_euclid(span);
    // rem_euclid of a finite value lies in [0, span]; span itself (from
    // rounding) is position 0.
    u16::try_from(n as i64 % i64::from(POSITION_SPAN)).ok()
}

/// The angle, rad, of the wire position `pos` that lies nearest `center`
/// (a position is an angle modulo a full turn: this picks the turn).
#[must_use]
pub fn angle_of(pos: u16, center: f64) -> f64 {
    let turn = 2.0 * core::f64::consts::PI;
    let a = f64::from(pos) * RAD_PER_POSITION;
    a + ((center - a) / turn).round() * turn
}

/// How the driver talks to the unit.
#[derive(Debug, Clone, PartialEq)]
pub struct PelcoConfig {
    /// The device's name in the cell config.
    pub name: String,
    /// The model reported in [`DeviceInfo`] (the protocol does not say).
    pub model: String,
    /// The unit's address on the bus (set by its DIP switches).
    pub address: u8,
    /// The unit's limits. Pelco-D has no limit query: travel comes from the
    /// cell config and must span at most one turn; the speeds and
    /// accelerations are the unit's own (it moves to positions at its
    /// preset speed) and only bound the velocity estimate.
    pub limits: PanTiltLimits,
    /// How long to wait for the answer to a position query. The port's own
    /// read timeout must not be longer.
    pub reply_timeout: Duration,
    /// How far from its target an axis may stand and count as arrived, rad
    /// (default one wire position, 0.01°).
    pub position_tolerance: f64,
    /// How long the position must stay unchanged before the unit counts as
    /// stopped (the protocol has no motion status).
    pub settle_time: Duration,
    /// After the link was lost, how long to wait between attempts to
    /// re-open it (only for a driver that knows how: [`PelcoD::open_serial`]
    /// or [`PelcoD::reopen_with`]).
    pub reconnect_interval: Duration,
}

impl Default for PelcoConfig {
    fn default() -> Self {
        Self {
            name: "pelco".into(),
            model: "Pelco-D".into(),
            address: 1,
            limits: PanTiltLimits {
                pan: Bounds::try_new(-3.0, 3.0).unwrap_or(Bounds::ZERO),
                tilt: Bounds::try_new(-1.5, 0.5).unwrap_or(Bounds::ZERO),
                max_speed: PanTiltPair::new(1.0, 1.0),
                max_acceleration: PanTiltPair::new(4.0, 4.0),
            },
            reply_timeout: Duration::from_millis(200),
            position_tolerance: 1.0001 * RAD_PER_POSITION,
            settle_time: Duration::from_millis(100),
            reconnect_interval: Duration::from_millis(500),
        }
    }
}

/// An error of the Pelco-D driver.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PelcoError {
    /// No answer within the deadline.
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
    /// Only bytes that are not the answer came within the deadline
    /// (garbage, bad checksums, a cut-off frame, a frame of another kind).
    #[error("{device}: bad reply to `{command}`")]
    Protocol {
        /// Device name.
        device: String,
        /// The command sent.
        command: Command,
        /// The last thing that was wrong.
        #[source]
        source: ProtocolError,
    },
    /// A target outside the configured travel, refused by the driver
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
    /// A NaN or infinite target, refused before anything was sent.
    #[error("{device}: {what} is not finite ({value})")]
    NonFinite {
        /// Device name.
        device: String,
        /// What was commanded.
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// The unit answered a position outside `0..36000`.
    #[error("{device}: implausible {what} from the unit: {value}")]
    InvalidData {
        /// Device name.
        device: String,
        /// Which value.
        what: &'static str,
        /// The value.
        value: u16,
    },
    /// The configuration is unusable (travel of more than a turn, non-finite
    /// limits).
    #[error("{device}: invalid configuration: {detail}")]
    InvalidConfig {
        /// Device name.
        device: String,
        /// What is wrong.
        detail: String,
    },
}

impl Error for PelcoError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Timeout { .. } => ErrorKind::Timeout,
            Self::Disconnected { .. } => ErrorKind::Disconnected,
            Self::Io { .. } => ErrorKind::Other,
            Self::Protocol { .. } => ErrorKind::Protocol,
            Self::OutOfRange { .. } => ErrorKind::OutOfRange,
            Self::NonFinite { .. } | Self::InvalidConfig { .. } => ErrorKind::InvalidCommand,
            Self::InvalidData { .. } => ErrorKind::InvalidData,
        }
    }
}

/// A position reading.
#[derive(Debug, Clone, Copy)]
struct Reading {
    stamp: Timestamp,
    pos: [f64; 2],
}

/// A Pelco-D pan/tilt unit (absolute positioning through the extended
/// commands `0x4B`/`0x4D` and position queries `0x51`/`0x53`).
///
/// - [`PanTilt::move_to`] sends set-pan and set-tilt frames; Pelco-D units
///   do not acknowledge them. Targets outside the configured travel are
///   refused locally ([`ErrorKind::OutOfRange`]) before anything is sent.
/// - Pelco-D units move to absolute positions at their own preset speed:
///   the protocol has no speed or acceleration for absolute moves, so this
///   driver does not implement [`hotcell_hal::pantilt::PanTiltProfile`].
///   The speed bytes of the basic drive commands are for manual jogging.
/// - [`PanTilt::state`] queries both positions (the stamp is the clock's
///   time when the pan query was sent). The velocity is estimated from
///   successive readings, bounded by the configured maximum speed; the
///   unit counts as settled when both positions have been unchanged for
///   [`PelcoConfig::settle_time`] (over at least two readings) within
///   [`PelcoConfig::position_tolerance`] of the target.
/// - [`PanTilt::halt`] sends stop, reads the positions back and makes them
///   the target; until the unit has come to rest the target follows it.
/// - [`PanTilt::move_by`] moves from the last target.
/// - Frames from other addresses (other units on an RS-485 bus) and the
///   host's own frames (heard back on a two-wire bus) are ignored; bytes
///   that do not make a frame are skipped by scanning for the sync byte and
///   checking the checksum.
pub struct PelcoD<P, C = MonotonicClock> {
    port: P,
    clock: C,
    config: PelcoConfig,
    parser: FrameParser,
    target: [f64; 2],
    /// After a halt: the target follows the position until it rests.
    tracking: bool,
    last: Option<Reading>,
    /// Since when both positions have been unchanged.
    unchanged_since: Option<Timestamp>,
    /// Readings in a row with both positions unchanged.
    unchanged_reads: u32,
    velocity: [f64; 2],
    ignored: u64,
    tx: Vec<u8>,
    link_lost: bool,
    relink: Relink<P>,
    health: Health,
}

impl<P, C> fmt::Debug for PelcoD<P, C> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PelcoD")
            .field("name", &self.config.name)
            .field("address", &self.config.address)
            .field("target", &self.target)
            .field("health", &self.health)
            .finish_non_exhaustive()
    }
}

impl<P: Read + Write> PelcoD<P, MonotonicClock> {
    /// Opens the unit on `port`, stamping feedback with the host's
    /// monotonic clock. See [`PelcoD::open_with_clock`].
    ///
    /// # Errors
    /// As [`PelcoD::open_with_clock`].
    pub fn open(port: P, config: PelcoConfig) -> Result<Self, PelcoError> {
        Self::open_with_clock(port, config, MonotonicClock::new())
    }
}

#[cfg(unix)]
impl PelcoD<serialport::TTYPort, MonotonicClock> {
    /// Opens the serial device at `path` (8N1 at `baud`, read timeout
    /// [`PelcoConfig::reply_timeout`]) and the unit on it.
    ///
    /// # Errors
    /// [`PelcoError::Disconnected`] when the port cannot be opened, else as
    /// [`PelcoD::open_with_clock`].
    ///
    /// When the link is lost later, each call after
    /// [`PelcoConfig::reconnect_interval`] tries to open `path` again and,
    /// when it opens, reads both positions (they become the target) before
    /// the command.
    pub fn open_serial(path: &str, baud: u32, config: PelcoConfig) -> Result<Self, PelcoError> {
        let open = serial_opener(path, baud, config.reply_timeout);
        let mut first = open.clone();
        let port = first().map_err(|e| PelcoError::Disconnected {
            device: config.name.clone(),
            command: Command::QueryPan,
            source: Some(e),
        })?;
        Ok(Self::open(port, config)?.reopen_with(open))
    }
}

impl<P: Read + Write, C: Clock> PelcoD<P, C> {
    /// Opens the unit on `port` (a serial port whose read timeout is at
    /// most [`PelcoConfig::reply_timeout`]), stamping feedback with
    /// `clock`: checks the configuration and reads both positions, which
    /// become the target.
    ///
    /// # Errors
    /// [`PelcoError::InvalidConfig`] for limits that are not finite or a
    /// travel longer than a turn; [`PelcoError::Timeout`],
    /// [`PelcoError::Disconnected`] or [`PelcoError::Protocol`] from the
    /// position queries.
    pub fn open_with_clock(port: P, config: PelcoConfig, clock: C) -> Result<Self, PelcoError> {
        let invalid = |detail: String| PelcoError::InvalidConfig {
            device: config.name.clone(),
            detail,
        };
        let l = config.limits;
        let turn = 2.0 * core::f64::consts::PI;
        for (what, b) in [("pan", l.pan), ("tilt", l.tilt)] {
            if !(b.min().is_finite() && b.max().is_finite()) || b.width() > turn + 1e-9 {
                return Err(invalid(format!(
                    "{what} travel {b} must be finite and at most one turn"
                )));
            }
        }
        let rates = [
            l.max_speed.pan,
            l.max_speed.tilt,
            l.max_acceleration.pan,
            l.max_acceleration.tilt,
        ];
        if !rates.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(invalid(format!(
                "speeds {:?} and accelerations {:?} must be positive",
                l.max_speed, l.max_acceleration
            )));
        }
        if !(config.position_tolerance.is_finite() && config.position_tolerance >= 0.0) {
            return Err(invalid(format!(
                "position tolerance {}",
                config.position_tolerance
            )));
        }
        let interval = config.reconnect_interval;
        let mut d = Self {
            port,
            clock,
            config,
            parser: FrameParser::new(),
            target: [0.0; 2],
            tracking: false,
            last: None,
            unchanged_since: None,
            unchanged_reads: 0,
            velocity: [0.0; 2],
            ignored: 0,
            tx: Vec::with_capacity(16),
            link_lost: false,
            relink: Relink::none(interval),
            health: Health::Ok,
        };
        d.init()?;
        Ok(d)
    }

    /// Makes the driver re-open its link with `reopen` once it was lost:
    /// each call after [`PelcoConfig::reconnect_interval`] tries it and,
    /// when it gives a port, reads both positions again (they become the
    /// target) before the command.
    #[must_use]
    pub fn reopen_with(mut self, reopen: impl FnMut() -> io::Result<P> + Send + 'static) -> Self {
        self.relink.set(reopen);
        self
    }

    /// Reads both positions: they become the target.
    fn init(&mut self) -> Result<(), PelcoError> {
        self.tracking = false;
        self.velocity = [0.0; 2];
        self.unchanged_reads = 0;
        let r = self.read_positions()?;
        self.target = r.pos;
        self.last = Some(r);
        self.unchanged_since = Some(r.stamp);
        Ok(())
    }

    /// Re-opens a lost link (at most once per reconnect interval) and reads
    /// the unit again; the error of the attempt otherwise.
    fn relink(&mut self, cmd: Command) -> Result<(), PelcoError> {
        let device = self.config.name.clone();
        let Some(opened) = self.relink.attempt() else {
            return Err(PelcoError::Disconnected {
                device,
                command: cmd,
                source: None,
            });
        };
        let port = opened.map_err(|e| PelcoError::Disconnected {
            device,
            command: cmd,
            source: Some(e),
        })?;
        self.port = port;
        self.link_lost = false;
        self.parser = FrameParser::new();
        self.init()
    }

    /// The configured address.
    #[must_use]
    pub const fn address(&self) -> u8 {
        self.config.address
    }

    /// How many well-formed frames from other addresses were skipped.
    #[must_use]
    pub const fn ignored_frames(&self) -> u64 {
        self.ignored
    }

    /// Gives the port back.
    #[must_use]
    pub fn into_inner(self) -> P {
        self.port
    }

    /// Sends any command without the local limit checks, and, for the
    /// position queries, returns the unit's answer. For diagnostics and
    /// tests; a command that may move the unit makes the target follow the
    /// unit's position until it rests (as after a halt).
    ///
    /// # Errors
    /// As the exchange fails ([`PelcoError::Timeout`],
    /// [`PelcoError::Disconnected`], [`PelcoError::Protocol`]).
    pub fn exec(&mut self, cmd: Command) -> Result<Option<u16>, PelcoError> {
        let r = match cmd {
            Command::QueryPan | Command::QueryTilt => self.query(cmd).map(Some),
            Command::PanPosition(_) | Command::TiltPosition(_) => self.send(cmd).map(|()| None),
            _ => {
                self.tracking = true;
                self.send(cmd).map(|()| None)
            }
        };
        self.track(r)
    }

    fn name(&self) -> String {
        self.config.name.clone()
    }

    fn track<T>(&mut self, r: Result<T, PelcoError>) -> Result<T, PelcoError> {
        match &r {
            Ok(_) => self.health = Health::Ok,
            Err(e) => match e.kind() {
                ErrorKind::Disconnected | ErrorKind::Timeout => {
                    self.health = Health::Disconnected;
                }
                ErrorKind::OutOfRange | ErrorKind::InvalidCommand => {}
                _ => self.health = Health::Degraded(e.to_string()),
            },
        }
        r
    }

    fn send(&mut self, cmd: Command) -> Result<(), PelcoError> {
        if self.link_lost {
            self.relink(cmd)?;
        }
        self.tx.clear();
        cmd.encode(self.config.address, &mut self.tx);
        let r = write_and_drain(&mut self.port, &self.tx);
        r.map_err(|e| self.io_error(cmd, e))
    }

    fn io_error(&mut self, cmd: Command, e: io::Error) -> PelcoError {
        if is_disconnect(&e) {
            self.link_lost = true;
            PelcoError::Disconnected {
                device: self.name(),
                command: cmd,
                source: Some(e),
            }
        } else {
            PelcoError::Io {
                device: self.name(),
                command: cmd,
                source: e,
            }
        }
    }

    /// Sends a position query and waits for its answer from our address.
    ///
    /// Whatever the parser still held belongs to no request of ours and is
    /// dropped. The deadline is checked only after a read that brought
    /// nothing (a waiting answer is never reported late), and
    /// unconditionally at twice the deadline (a unit spewing frames).
    fn query(&mut self, cmd: Command) -> Result<u16, PelcoError> {
        self.parser.clear();
        self.send(cmd)?;
        let timeout = self.config.reply_timeout;
        let expected = match cmd {
            Command::QueryTilt => "a tilt position answer (0x5B)",
            _ => "a pan position answer (0x59)",
        };
        let start = Instant::now();
        let mut buf = [0u8; 64];
        let mut problem: Option<ProtocolError> = None;
        loop {
            while let Some(r) = self.parser.next_frame() {
                match r {
                    Ok(f) if f.address() != self.config.address => self.ignored += 1,
                    Ok(f) => match (cmd, f.command()) {
                        (Command::QueryPan, Command::PanPosition(v))
                        | (Command::QueryTilt, Command::TiltPosition(v)) => return Ok(v),
                        // Our own frame, heard back on a two-wire bus.
                        (_, c) if c == cmd => {}
                        (_, got) => problem = Some(ProtocolError::Unexpected { expected, got }),
                    },
                    // The bytes after a corrupted frame's sync byte are
                    // stray: keep the more telling error.
                    Err(ProtocolError::Stray { .. }) if problem.is_some() => {}
                    Err(e) => problem = Some(e),
                }
            }
            self.parser.trim();
            let got = match self.port.read(&mut buf) {
                Ok(0) => {
                    self.link_lost = true;
                    return Err(PelcoError::Disconnected {
                        device: self.name(),
                        command: cmd,
                        source: None,
                    });
                }
                Ok(n) => {
                    self.parser.push(&buf[..n]);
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
                let pending = self.parser.pending();
                self.parser.clear();
                let source = if pending > 0 {
                    Some(ProtocolError::Truncated { len: pending })
                } else {
                    problem
                };
                return Err(match source {
                    Some(source) => PelcoError::Protocol {
                        device: self.name(),
                        command: cmd,
                        source,
                    },
                    None => PelcoError::Timeout {
                        device: self.name(),
                        command: cmd,
                        timeout,
                    },
                });
            }
        }
    }

    fn position(
        &mut self,
        cmd: Command,
        what: &'static str,
        center: f64,
    ) -> Result<f64, PelcoError> {
        let v = self.query(cmd)?;
        if v >= POSITION_SPAN {
            return Err(PelcoError::InvalidData {
                device: self.name(),
                what,
                value: v,
            });
        }
        Ok(angle_of(v, center))
    }

    fn read_positions(&mut self) -> Result<Reading, PelcoError> {
        let stamp = self.clock.now();
        let l = self.config.limits;
        let pan = self.position(Command::QueryPan, "pan position", l.pan.mid())?;
        let tilt = self.position(Command::QueryTilt, "tilt position", l.tilt.mid())?;
        Ok(Reading {
            stamp,
            pos: [pan, tilt],
        })
    }

    fn finite(&self, what: &'static str, value: f64) -> Result<f64, PelcoError> {
        if value.is_finite() {
            Ok(value)
        } else {
            Err(PelcoError::NonFinite {
                device: self.name(),
                what,
                value,
            })
        }
    }

    /// Checks a target against the travel and converts it to wire
    /// positions (and the angles they stand for).
    fn target_positions(&self, target: PanTiltPair) -> Result<([u16; 2], [f64; 2]), PelcoError> {
        let p = self.finite("pan target", target.pan)?;
        let t = self.finite("tilt target", target.tilt)?;
        let l = self.config.limits;
        let mut wire = [0; 2];
        let mut angle = [0.0; 2];
        for (i, (v, b, what)) in [(p, l.pan, "pan target"), (t, l.tilt, "tilt target")]
            .into_iter()
            .enumerate()
        {
            if !b.contains(v) {
                return Err(PelcoError::OutOfRange {
                    device: self.name(),
                    what,
                    value: v,
                    bounds: b,
                });
            }
            // Finite, so position_of gives Some.
            let n = position_of(v).ok_or_else(|| PelcoError::NonFinite {
                device: self.name(),
                what,
                value: v,
            })?;
            wire[i] = n;
            angle[i] = angle_of(n, v);
        }
        Ok((wire, angle))
    }

    fn move_to_inner(&mut self, target: PanTiltPair) -> Result<(), PelcoError> {
        let (wire, angle) = self.target_positions(target)?;
        self.tracking = false;
        self.target = angle;
        self.send(Command::SetPan(wire[0]))?;
        self.send(Command::SetTilt(wire[1]))
    }

    fn move_by_inner(&mut self, delta: PanTiltPair) -> Result<(), PelcoError> {
        self.finite("pan delta", delta.pan)?;
        self.finite("tilt delta", delta.tilt)?;
        let [p, t] = self.target;
        self.move_to_inner(PanTiltPair::new(p + delta.pan, t + delta.tilt))
    }

    fn halt_inner(&mut self) -> Result<(), PelcoError> {
        self.tracking = true;
        self.send(Command::Stop)?;
        let r = self.read_positions()?;
        self.target = r.pos;
        self.observe(r);
        Ok(())
    }

    /// Folds a reading into the velocity estimate and the rest detection.
    fn observe(&mut self, r: Reading) -> bool {
        let half = 0.5 * RAD_PER_POSITION;
        let max = [
            self.config.limits.max_speed.pan,
            self.config.limits.max_speed.tilt,
        ];
        let mut unchanged = false;
        if let Some(last) = self.last {
            let dt = (r.stamp - last.stamp).as_secs_f64();
            unchanged = (0..2).all(|i| (r.pos[i] - last.pos[i]).abs() < half);
            for (i, m) in max.into_iter().enumerate() {
                let d = r.pos[i] - last.pos[i];
                if d.abs() < half {
                    self.velocity[i] = 0.0;
                } else if dt > 0.0 {
                    self.velocity[i] = (d / dt).clamp(-m, m);
                }
            }
        }
        if unchanged {
            self.unchanged_reads = self.unchanged_reads.saturating_add(1);
        } else {
            self.unchanged_reads = 0;
            self.unchanged_since = Some(r.stamp);
        }
        self.last = Some(r);
        let since = self.unchanged_since.unwrap_or(r.stamp);
        self.unchanged_reads >= 1 && r.stamp - since >= self.config.settle_time
    }

    fn state_inner(&mut self) -> Result<PanTiltState, PelcoError> {
        let r = self.read_positions()?;
        let resting = self.observe(r);
        if self.tracking {
            self.target = r.pos;
            if resting {
                self.tracking = false;
            }
        }
        let tol = self.config.position_tolerance;
        let here = (0..2).all(|i| (r.pos[i] - self.target[i]).abs() <= tol);
        Ok(PanTiltState {
            stamp: r.stamp,
            position: PanTiltPair::new(r.pos[0], r.pos[1]),
            velocity: PanTiltPair::new(self.velocity[0], self.velocity[1]),
            settled: resting && here,
        })
    }
}

impl<P, C> ErrorType for PelcoD<P, C> {
    type Error = PelcoError;
}

impl<P: Read + Write, C: Clock> Device for PelcoD<P, C> {
    fn info(&self) -> DeviceInfo {
        DeviceInfo {
            name: self.config.name.clone(),
            class: DeviceClass::PanTilt,
            vendor: "Pelco-D".into(),
            model: self.config.model.clone(),
            serial: None,
            firmware: None,
        }
    }

    fn health(&mut self) -> Health {
        self.health.clone()
    }
}

impl<P: Read + Write, C: Clock> PanTilt for PelcoD<P, C> {
    fn limits(&self) -> PanTiltLimits {
        self.config.limits
    }

    fn move_to(&mut self, target: PanTiltPair) -> Result<(), PelcoError> {
        let r = self.move_to_inner(target);
        self.track(r)
    }

    fn move_by(&mut self, delta: PanTiltPair) -> Result<(), PelcoError> {
        let r = self.move_by_inner(delta);
        self.track(r)
    }

    fn halt(&mut self) -> Result<(), PelcoError> {
        let r = self.halt_inner();
        self.track(r)
    }

    fn state(&mut self) -> Result<PanTiltState, PelcoError> {
        let r = self.state_inner();
        self.track(r)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use std::cell::RefCell;
    use std::collections::VecDeque;
    use std::rc::Rc;

    use super::*;
    use crate::pelco::codec::{FRAME_LEN, PelcoFrame};

    /// Answers position queries with `pos` (or with the scripted bytes in
    /// `script`, one entry per query), records every frame received.
    #[derive(Default)]
    struct Shared {
        pos: [u16; 2],
        script: VecDeque<Vec<u8>>,
        sent: Vec<Command>,
        eof: bool,
    }

    struct FakeUnit {
        rx: Vec<u8>,
        out: VecDeque<u8>,
        s: Rc<RefCell<Shared>>,
    }

    impl Write for FakeUnit {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            self.rx.extend_from_slice(buf);
            while self.rx.len() >= FRAME_LEN {
                let f = PelcoFrame::try_from(&self.rx[..FRAME_LEN]).unwrap();
                self.rx.drain(..FRAME_LEN);
                let mut s = self.s.borrow_mut();
                let cmd = f.command();
                s.sent.push(cmd);
                let reply = match cmd {
                    Command::QueryPan | Command::QueryTilt => {
                        s.script.pop_front().unwrap_or_else(|| {
                            let mut v = Vec::new();
                            match cmd {
                                Command::QueryPan => Command::PanPosition(s.pos[0]),
                                _ => Command::TiltPosition(s.pos[1]),
                            }
                            .encode(f.address(), &mut v);
                            v
                        })
                    }
                    Command::SetPan(p) => {
                        s.pos[0] = p;
                        Vec::new()
                    }
                    Command::SetTilt(t) => {
                        s.pos[1] = t;
                        Vec::new()
                    }
                    _ => Vec::new(),
                };
                self.out.extend(reply);
            }
            Ok(buf.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    impl Read for FakeUnit {
        fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
            if self.out.is_empty() {
                return if self.s.borrow().eof {
                    Ok(0)
                } else {
                    Err(io::Error::new(io::ErrorKind::TimedOut, "no data"))
                };
            }
            let n = buf.len().min(self.out.len()).min(3);
            for (d, s) in buf.iter_mut().zip(self.out.drain(..n)) {
                *d = s;
            }
            Ok(n)
        }
    }

    fn rig() -> (
        PelcoD<FakeUnit, hotcell_hal::ManualClock>,
        Rc<RefCell<Shared>>,
        hotcell_hal::ManualClock,
    ) {
        let s = Rc::new(RefCell::new(Shared::default()));
        let unit = FakeUnit {
            rx: Vec::new(),
            out: VecDeque::new(),
            s: Rc::clone(&s),
        };
        let clock = hotcell_hal::ManualClock::new();
        let config = PelcoConfig {
            reply_timeout: Duration::from_millis(20),
            settle_time: Duration::from_millis(10),
            ..PelcoConfig::default()
        };
        let d = PelcoD::open_with_clock(unit, config, clock.clone()).unwrap();
        (d, s, clock)
    }

    fn protocol_error(e: &PelcoError) -> ProtocolError {
        match e {
            PelcoError::Protocol { source, .. } => *source,
            other => panic!("not a protocol error: {other:?}"),
        }
    }

    #[test]
    fn positions_map_modulo_a_turn() {
        assert_eq!(position_of(0.0), Some(0));
        assert_eq!(position_of(-RAD_PER_POSITION), Some(35_999));
        assert_eq!(position_of(core::f64::consts::PI), Some(18_000));
        assert_eq!(position_of(2.0 * core::f64::consts::PI - 1e-9), Some(0));
        assert_eq!(position_of(f64::NAN), None);
        assert!((angle_of(35_999, 0.0) + RAD_PER_POSITION).abs() < 1e-12);
        assert!((angle_of(35_999, 5.0) - 35_999.0 * RAD_PER_POSITION).abs() < 1e-12);
    }

    #[test]
    fn moves_send_wire_positions_and_settle() {
        let (mut d, s, clock) = rig();
        d.move_to(PanTiltPair::new(-0.5, 0.25)).unwrap();
        let sent = s.borrow().sent.clone();
        let n = |r: f64| position_of(r).unwrap();
        assert_eq!(
            sent[sent.len() - 2..],
            [Command::SetPan(n(-0.5)), Command::SetTilt(n(0.25))]
        );
        // The fake arrives at once; settled needs the settle time at rest.
        let st = d.state().unwrap();
        assert!((st.position.pan - angle_of(n(-0.5), 0.0)).abs() < 1e-12);
        assert!(!st.settled);
        clock.advance(Duration::from_millis(20));
        assert!(d.state().unwrap().settled);
        // move_by from the last target.
        d.move_by(PanTiltPair::new(0.1, 0.0)).unwrap();
        assert_eq!(s.borrow().pos[0], n(-0.4));
    }

    #[test]
    fn local_refusals_send_nothing() {
        let (mut d, s, _) = rig();
        let n = s.borrow().sent.len();
        let l = d.limits();
        let kinds: Vec<_> = [
            d.move_to(PanTiltPair::new(l.pan.max() + 0.01, 0.0)),
            d.move_to(PanTiltPair::new(0.0, f64::INFINITY)),
            d.move_by(PanTiltPair::new(0.0, -10.0)),
        ]
        .into_iter()
        .map(|r| r.unwrap_err().kind())
        .collect();
        assert_eq!(
            kinds,
            [
                ErrorKind::OutOfRange,
                ErrorKind::InvalidCommand,
                ErrorKind::OutOfRange
            ]
        );
        assert_eq!(s.borrow().sent.len(), n);
        assert_eq!(d.health(), Health::Ok);
    }

    #[test]
    fn garbage_and_other_addresses_are_skipped() {
        let (mut d, s, _) = rig();
        let mut reply = vec![0x00, 0x42, 0xFF];
        Command::PanPosition(500).encode(9, &mut reply); // another unit
        Command::QueryPan.encode(1, &mut reply); // our own echo
        Command::PanPosition(100).encode(1, &mut reply);
        s.borrow_mut().script.push_back(reply);
        let st = d.state().unwrap();
        assert!((st.position.pan - 100.0 * RAD_PER_POSITION).abs() < 1e-12);
        assert_eq!(d.ignored_frames(), 1);
    }

    #[test]
    fn bad_replies_are_typed_protocol_errors() {
        let (mut d, s, _) = rig();
        let mut bad = Command::PanPosition(100).frame(1).as_bytes().to_vec();
        bad[6] ^= 1;
        let mut truncated = Vec::new();
        Command::PanPosition(100).encode(1, &mut truncated);
        truncated.truncate(4);
        let mut wrong = Vec::new();
        Command::TiltPosition(100).encode(1, &mut wrong);
        for (reply, check) in [
            (bad, "checksum"),
            (truncated, "truncated"),
            (wrong, "unexpected"),
            (vec![0x11; 5], "stray"),
        ] {
            s.borrow_mut().script.push_back(reply);
            let e = d.state().unwrap_err();
            assert_eq!(e.kind(), ErrorKind::Protocol, "{check}: {e:?}");
            let p = protocol_error(&e);
            let ok = match check {
                "checksum" => matches!(p, ProtocolError::BadChecksum { .. }),
                "truncated" => matches!(p, ProtocolError::Truncated { len: 4 }),
                "unexpected" => matches!(p, ProtocolError::Unexpected { .. }),
                _ => matches!(p, ProtocolError::Stray { .. }),
            };
            assert!(ok, "{check}: {p:?}");
        }
        assert!(matches!(d.health(), Health::Degraded(_)));
        // Good replies work again afterwards.
        d.state().unwrap();
        assert_eq!(d.health(), Health::Ok);
    }

    #[test]
    fn silence_is_a_timeout_and_eof_a_latched_disconnect() {
        let (mut d, s, _) = rig();
        s.borrow_mut().script.push_back(Vec::new());
        assert_eq!(d.state().unwrap_err().kind(), ErrorKind::Timeout);
        assert_eq!(d.health(), Health::Disconnected);
        s.borrow_mut().script.push_back(Vec::new());
        s.borrow_mut().eof = true;
        assert_eq!(d.state().unwrap_err().kind(), ErrorKind::Disconnected);
        let n = s.borrow().sent.len();
        assert_eq!(
            d.move_to(PanTiltPair::default()).unwrap_err().kind(),
            ErrorKind::Disconnected
        );
        assert_eq!(s.borrow().sent.len(), n, "nothing sent once disconnected");
    }

    #[test]
    fn halt_stops_and_reads_back_the_target() {
        let (mut d, s, _) = rig();
        d.move_to(PanTiltPair::new(1.0, 0.0)).unwrap();
        s.borrow_mut().pos[0] = 2000;
        d.halt().unwrap();
        assert!(s.borrow().sent.contains(&Command::Stop));
        d.move_by(PanTiltPair::new(0.0, 0.0)).unwrap();
        assert_eq!(s.borrow().pos[0], 2000);
    }

    #[test]
    fn open_refuses_a_travel_of_more_than_a_turn() {
        let s = Rc::new(RefCell::new(Shared::default()));
        let unit = FakeUnit {
            rx: Vec::new(),
            out: VecDeque::new(),
            s,
        };
        let mut config = PelcoConfig::default();
        config.limits.pan = Bounds::try_new(-4.0, 4.0).unwrap();
        let e = PelcoD::open(unit, config).unwrap_err();
        assert!(matches!(e, PelcoError::InvalidConfig { .. }));
    }
}
