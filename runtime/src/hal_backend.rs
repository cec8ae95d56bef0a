//! HAL devices over iceoryx2: the client side of `hotcell run`'s services,
//! so that a controller generic over the HAL runs unchanged in its own
//! process against the daemon.
//!
//! - [`IpcForceSensor`] ([`ForceSensor`] + [`ForceSensorBias`]): the newest
//!   sample of `<sensor>/wrench` ("drain to newest"); a sensor that has
//!   not published for longer than its `stale_after` is
//!   [`ErrorKind::Stale`], one that never published [`ErrorKind::Timeout`].
//!   The tare is the device's own, as in process: [`ForceSensorBias::tare`]
//!   asks the daemon (`<sensor>/tare`), which tares the sensor in that
//!   cycle and republishes the cycle's sample tared; the call returns when
//!   that sample, acknowledging this client's controller id and tare
//!   sequence, is here (the simulated sensor tares noiselessly, so an
//!   out-of-process controller reads what the same one reads in process).
//! - [`cobot`] gives six [`IpcWheel`]s ([`SteeredWheel`]) and an
//!   [`IpcCylinder`] ([`PowerCylinder`]) over `cobot/wheel_states` and
//!   `cobot/command`. Commands are checked like a device would (NaN →
//!   [`ErrorKind::InvalidCommand`], outside the limits →
//!   [`ErrorKind::OutOfRange`], refused) and collected; the cylinder's
//!   command sends the cobot command message with every wheel's angle
//!   (controllers command the wheels, then the cylinder, once per tick).
//!   [`CobotLink::send`] sends it explicitly.
//! - [`IpcPanTilt`] ([`PanTilt`]), [`IpcProjector`] ([`Projector`]) and
//!   [`IpcCamera`] ([`Camera`] + [`CameraCalibration`]) over
//!   `<unit>/{state,command}`, `<projector>/{state,command}` and
//!   `<camera>/{grab,image}`: a command is checked (NaN →
//!   [`ErrorKind::InvalidCommand`], outside the travel →
//!   [`ErrorKind::OutOfRange`]), sent, and the call returns when the
//!   daemon's state acknowledges it (`command_controller_id` and
//!   `command_sequence` both this client's: a restarted controller never
//!   takes its predecessor's acknowledgement), as a device call returns in
//!   process; a grab returns the frame read in place in the
//!   shared-memory sample. Limits, pattern and intrinsics come from the
//!   cell config.
//! - The arm over `<arm>/joint_states` and `<arm>/command` is in the
//!   `hotcell` crate (`hotcell::ipc_arm`): its model type belongs to
//!   `hotcell-kinematics`, which this crate does not depend on.
//!
//! Staleness uses the process's monotonic clock: these devices live in a
//! real-time process next to the daemon.

use std::cell::RefCell;
use std::rc::Rc;
use std::time::{Duration, Instant};

use hotcell_hal::camera::{
    Camera, CameraCalibration, CameraIntrinsics, Frame, FrameFormat, FrameMeta, PixelFormat,
};
use hotcell_hal::cylinder::{CylinderLimits, CylinderState, PowerCylinder};
use hotcell_hal::force::{ForceSensor, ForceSensorBias, Wrench, WrenchSample};
use hotcell_hal::pantilt::{PanTilt, PanTiltLimits, PanTiltPair, PanTiltState};
use hotcell_hal::projector::{BeamPattern, Projector};
use hotcell_hal::wheel::{SteeredWheel, SteeringLimits, SteeringState};
use hotcell_hal::{ErrorKind, ErrorType, Timestamp};
use nalgebra::Vector6;

use crate::ipc::{
    self, COMMAND_APPLIED, CameraGrabMsg, CobotCommandMsg, ForceSampleMsg, ForceTareMsg, Image,
    ImageHeaderMsg, ImageSub, Ipc, IpcError, MAX_WHEELS, PANTILT_HALT, PANTILT_MOVE_BY,
    PANTILT_MOVE_TO, PanTiltCommandMsg, PanTiltStateMsg, ProjectorCommandMsg, ProjectorStateMsg,
    Pub, Sub, WheelStatesMsg,
};

/// Wheels of the cobot.
pub const WHEELS: usize = 6;

/// A HAL-over-iceoryx2 failure.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum IpcDeviceError {
    /// The transport failed (or a message broke the contract).
    #[error("iceoryx2 transport")]
    Ipc(#[from] IpcError),
    /// Nothing was ever received on the service.
    #[error("no message yet on `{service}`")]
    NoData {
        /// The service.
        service: String,
    },
    /// The newest message is too old.
    #[error("the newest message on `{service}` is {age:?} old (more than {limit:?})")]
    Stale {
        /// The service.
        service: String,
        /// Its age.
        age: Duration,
        /// The limit.
        limit: Duration,
    },
    /// The daemon did not confirm a tare in time.
    #[error("no tared sample on `{service}` within {waited:?} of the tare request")]
    TareTimeout {
        /// The sample service.
        service: String,
        /// How long the client waited.
        waited: Duration,
    },
    /// The daemon did not answer a command or grab in time.
    #[error("no reply on `{service}` within {waited:?}")]
    NoReply {
        /// The service the reply was awaited on.
        service: String,
        /// How long the client waited.
        waited: Duration,
    },
    /// The daemon's device failed (or refused) the command or grab.
    #[error("the device behind `{service}` failed request {sequence}")]
    Failed {
        /// The request service.
        service: String,
        /// The request.
        sequence: u64,
    },
    /// An image's pixel format is not one the HAL knows.
    #[error("image on `{service}` has the unknown FourCC {fourcc:?}")]
    UnknownFormat {
        /// The service.
        service: String,
        /// The code.
        fourcc: [u8; 4],
    },
    /// An image's length does not match its format.
    #[error("image on `{service}` has {got} bytes; its format needs {expected}")]
    ImageLength {
        /// The service.
        service: String,
        /// Bytes received.
        got: usize,
        /// Bytes the format needs.
        expected: usize,
    },
    /// The daemon publishes fewer wheels than the client needs.
    #[error("`{service}` carries {count} wheels; wheel {index} was asked for")]
    MissingWheel {
        /// The service.
        service: String,
        /// Wheels published.
        count: u32,
        /// The wheel asked for.
        index: usize,
    },
    /// A command or buffer has the wrong number of values.
    #[error("{what}: {got} values given, {expected} expected")]
    WrongLength {
        /// What was given.
        what: &'static str,
        /// Values given.
        got: usize,
        /// Values expected.
        expected: usize,
    },
    /// A command is NaN or infinite.
    #[error("{what}: {value} is not a finite command")]
    NotFinite {
        /// What was commanded.
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// A command is outside the device's limits (refused).
    #[error("{what}: {value} is outside [{min}, {max}]")]
    OutOfRange {
        /// What was commanded.
        what: &'static str,
        /// The value.
        value: f64,
        /// Lower limit.
        min: f64,
        /// Upper limit.
        max: f64,
    },
}

impl hotcell_hal::Error for IpcDeviceError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Ipc(e) => hotcell_hal::Error::kind(e),
            Self::NoData { .. } | Self::TareTimeout { .. } | Self::NoReply { .. } => {
                ErrorKind::Timeout
            }
            Self::Failed { .. } => ErrorKind::Other,
            Self::UnknownFormat { .. } | Self::ImageLength { .. } => ErrorKind::Protocol,
            Self::Stale { .. } => ErrorKind::Stale,
            Self::MissingWheel { .. } => ErrorKind::Protocol,
            Self::NotFinite { .. } | Self::WrongLength { .. } => ErrorKind::InvalidCommand,
            Self::OutOfRange { .. } => ErrorKind::OutOfRange,
        }
    }
}

/// The newest message of a subscription and when it arrived: the building
/// block of every device here (and of `hotcell::ipc_arm`).
#[derive(Debug)]
pub struct Newest<T: ipc::Message> {
    sub: Sub<T>,
    last: Option<(T, Instant)>,
    stale_after: Duration,
}

impl<T: ipc::Message> Newest<T> {
    /// Over `sub`; a message older than `stale_after` is stale.
    #[must_use]
    pub const fn new(sub: Sub<T>, stale_after: Duration) -> Self {
        Self {
            sub,
            last: None,
            stale_after,
        }
    }

    /// The service name.
    #[must_use]
    pub fn service(&self) -> &str {
        self.sub.name()
    }

    /// Drains to the newest message and returns it.
    ///
    /// # Errors
    /// [`IpcDeviceError::NoData`] when nothing ever arrived,
    /// [`IpcDeviceError::Stale`] when the newest is older than the limit,
    /// [`IpcDeviceError::Ipc`] for a transport or contract failure.
    pub fn get(&mut self) -> Result<T, IpcDeviceError> {
        self.get_ref().copied()
    }

    /// As [`Newest::get`], the message left in place (no copy of it).
    ///
    /// # Errors
    /// As [`Newest::get`].
    pub fn get_ref(&mut self) -> Result<&T, IpcDeviceError> {
        // One clock read per call, before the receive: a message that
        // arrived in this call is zero old, and its arrival stamp (the
        // staleness reference later) is no later than its arrival; nothing
        // is left to do once it is taken.
        let now = Instant::now();
        if let Some(m) = self.sub.latest()? {
            let (m, _) = self.last.insert((m, now));
            return Ok(m);
        }
        match &self.last {
            None => Err(IpcDeviceError::NoData {
                service: self.sub.name().to_owned(),
            }),
            Some((m, at)) => {
                let age = now.saturating_duration_since(*at);
                if age > self.stale_after {
                    Err(IpcDeviceError::Stale {
                        service: self.sub.name().to_owned(),
                        age,
                        limit: self.stale_after,
                    })
                } else {
                    Ok(m)
                }
            }
        }
    }
}

/// `value` if finite.
///
/// # Errors
/// [`IpcDeviceError::NotFinite`] naming `what`.
#[inline]
pub fn check_finite(what: &'static str, value: f64) -> Result<(), IpcDeviceError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(IpcDeviceError::NotFinite { what, value })
    }
}

/// `value` if finite and in `[min, max]`.
///
/// # Errors
/// [`IpcDeviceError::NotFinite`], [`IpcDeviceError::OutOfRange`].
#[inline]
pub fn check_range(
    what: &'static str,
    value: f64,
    min: f64,
    max: f64,
) -> Result<(), IpcDeviceError> {
    check_finite(what, value)?;
    if (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(IpcDeviceError::OutOfRange {
            what,
            value,
            min,
            max,
        })
    }
}

/// A force sensor published by the daemon (`<sensor>/wrench`, tared
/// through `<sensor>/tare`).
#[derive(Debug)]
pub struct IpcForceSensor {
    newest: Newest<ForceSampleMsg>,
    tare_pub: Pub<ForceTareMsg>,
    controller_id: u64,
    tare_sequence: u64,
    range: Wrench,
}

impl IpcForceSensor {
    /// Subscribes to `hotcell/<cell>/<sensor>/wrench` and tares through
    /// `hotcell/<cell>/<sensor>/tare` as `controller_id` (as in its
    /// heartbeat: the daemon honours the armed controller's tares only).
    /// `range` is the sensor's full scale (from the cell config); a sample
    /// older than `stale_after` is [`ErrorKind::Stale`], and a tare not
    /// confirmed within `stale_after` is [`ErrorKind::Timeout`].
    ///
    /// # Errors
    /// [`IpcError`] naming the service.
    pub fn open(
        ipc: &Ipc,
        cell: &str,
        sensor: &str,
        controller_id: u64,
        range: Wrench,
        stale_after: Duration,
    ) -> Result<Self, IpcError> {
        let sub = ipc.newest(&ipc::service_name(cell, sensor, "wrench")?)?;
        let tare_pub = ipc.publisher(&ipc::service_name(cell, sensor, "tare")?)?;
        Ok(Self {
            newest: Newest::new(sub, stale_after),
            tare_pub,
            controller_id,
            tare_sequence: 0,
            range,
        })
    }
}

impl ErrorType for IpcForceSensor {
    type Error = IpcDeviceError;
}

impl ForceSensor for IpcForceSensor {
    fn range(&self) -> Wrench {
        self.range
    }

    fn read(&mut self) -> Result<WrenchSample, IpcDeviceError> {
        let m = self.newest.get()?;
        Ok(WrenchSample {
            stamp: Timestamp::from_nanos(m.stamp_ns),
            sequence: m.sequence,
            wrench: Wrench::from_vector6(&Vector6::from_column_slice(&m.wrench)),
            saturated: m.saturated != 0,
        })
    }
}

impl ForceSensorBias for IpcForceSensor {
    /// Asks the daemon to tare the sensor and waits (polling every 20 µs,
    /// up to `stale_after`) for the tared sample, the one acknowledging
    /// this request (`tare_controller_id` and `tare_sequence` both this
    /// client's, as a pan/tilt command's): every read after this returns
    /// the daemon's tared samples. A tare the device failed is
    /// [`IpcDeviceError::Failed`].
    fn tare(&mut self) -> Result<(), IpcDeviceError> {
        // A sensor that never published has nothing to tare.
        self.newest.get()?;
        self.tare_sequence += 1;
        let (id, seq) = (self.controller_id, self.tare_sequence);
        // A daemon that subscribed after this client opened is reached too.
        let _ = self.tare_pub.update_connections();
        self.tare_pub.publish(ForceTareMsg::new(id, seq))?;
        let limit = self.newest.stale_after;
        let m = await_reply(&mut self.newest, limit, |m| {
            m.tare_controller_id == id && m.tare_sequence == seq
        })
        .map_err(|e| match e {
            IpcDeviceError::NoReply { service, waited } => {
                IpcDeviceError::TareTimeout { service, waited }
            }
            e => e,
        })?;
        if m.tare_error == COMMAND_APPLIED {
            Ok(())
        } else {
            Err(IpcDeviceError::Failed {
                service: self.tare_pub.name().to_owned(),
                sequence: seq,
            })
        }
    }
}

/// The cobot's shared link: the wheel-state subscription and the command
/// publisher, shared by its [`IpcWheel`]s and [`IpcCylinder`].
#[derive(Debug)]
pub struct CobotLink {
    states: Newest<WheelStatesMsg>,
    command_pub: Pub<CobotCommandMsg>,
    pending: CobotCommandMsg,
}

impl CobotLink {
    fn state(&mut self) -> Result<WheelStatesMsg, IpcDeviceError> {
        self.states.get()
    }

    /// Sends the collected command (every wheel's angle and the cylinder's
    /// speed), with the next sequence number.
    ///
    /// # Errors
    /// [`IpcError`] when publishing fails.
    pub fn send(&mut self) -> Result<(), IpcError> {
        self.pending.sequence += 1;
        self.command_pub.publish(self.pending)
    }

    /// The last command collected (sent or not).
    #[must_use]
    pub const fn pending(&self) -> &CobotCommandMsg {
        &self.pending
    }
}

/// A shared [`CobotLink`] (one process, one thread: iceoryx2 ports are not
/// `Send`).
pub type SharedCobotLink = Rc<RefCell<CobotLink>>;

/// One of the cobot's steered wheels over iceoryx2.
#[derive(Debug)]
pub struct IpcWheel {
    link: SharedCobotLink,
    index: usize,
    limits: SteeringLimits,
}

/// The cobot's power cylinder over iceoryx2; its command sends the cobot
/// command.
#[derive(Debug)]
pub struct IpcCylinder {
    link: SharedCobotLink,
    limits: CylinderLimits,
}

/// The cobot's devices over iceoryx2.
#[derive(Debug)]
pub struct IpcCobot {
    /// The six wheels, in the daemon's order (the config's).
    pub wheels: [IpcWheel; WHEELS],
    /// The power cylinder.
    pub cylinder: IpcCylinder,
    /// The link they share.
    pub link: SharedCobotLink,
}

/// Opens the cobot of `cell` for the controller `controller_id` (as in its
/// heartbeat): `wheel_limits` and `cylinder_limits` from the cell config;
/// states older than `stale_after` are [`ErrorKind::Stale`].
///
/// # Errors
/// [`IpcError`] naming the service.
pub fn cobot(
    ipc: &Ipc,
    cell: &str,
    controller_id: u64,
    wheel_limits: [SteeringLimits; WHEELS],
    cylinder_limits: CylinderLimits,
    stale_after: Duration,
) -> Result<IpcCobot, IpcError> {
    let sub = ipc.newest(&ipc::service_name(cell, "cobot", "wheel_states")?)?;
    let command_pub = ipc.publisher(&ipc::service_name(cell, "cobot", "command")?)?;
    let mut pending = CobotCommandMsg {
        version: <CobotCommandMsg as ipc::Message>::VERSION,
        size: <CobotCommandMsg as ipc::Message>::expected_size(),
        controller_id,
        sequence: 0,
        count: 0,
        reserved: 0,
        angle: [0.0; MAX_WHEELS],
        cylinder_velocity: 0.0,
    };
    pending.count = u32::try_from(WHEELS).unwrap_or(0);
    let link = Rc::new(RefCell::new(CobotLink {
        states: Newest::new(sub, stale_after),
        command_pub,
        pending,
    }));
    let wheels = core::array::from_fn(|index| IpcWheel {
        link: Rc::clone(&link),
        index,
        limits: wheel_limits[index],
    });
    Ok(IpcCobot {
        wheels,
        cylinder: IpcCylinder {
            link: Rc::clone(&link),
            limits: cylinder_limits,
        },
        link,
    })
}

impl ErrorType for IpcWheel {
    type Error = IpcDeviceError;
}

impl SteeredWheel for IpcWheel {
    fn limits(&self) -> SteeringLimits {
        self.limits
    }

    fn command_angle(&mut self, angle: f64) -> Result<(), IpcDeviceError> {
        check_range(
            "steering angle",
            angle,
            self.limits.angle.min(),
            self.limits.angle.max(),
        )?;
        self.link.borrow_mut().pending.angle[self.index] = angle;
        Ok(())
    }

    fn state(&mut self) -> Result<SteeringState, IpcDeviceError> {
        let m = self.link.borrow_mut().state()?;
        if self.index >= (m.count as usize).min(MAX_WHEELS) {
            return Err(IpcDeviceError::MissingWheel {
                service: self.link.borrow().states.sub.name().to_owned(),
                count: m.count,
                index: self.index,
            });
        }
        Ok(SteeringState {
            stamp: Timestamp::from_nanos(m.stamp_ns),
            angle: m.angle[self.index],
            rate: m.rate[self.index],
        })
    }
}

impl ErrorType for IpcCylinder {
    type Error = IpcDeviceError;
}

impl PowerCylinder for IpcCylinder {
    fn limits(&self) -> CylinderLimits {
        self.limits
    }

    fn command_velocity(&mut self, velocity: f64) -> Result<(), IpcDeviceError> {
        let v = self.limits.max_velocity;
        check_range("cylinder velocity", velocity, -v, v)?;
        let mut link = self.link.borrow_mut();
        link.pending.cylinder_velocity = velocity;
        link.send()?;
        Ok(())
    }

    fn state(&mut self) -> Result<CylinderState, IpcDeviceError> {
        let m = self.link.borrow_mut().state()?;
        Ok(CylinderState {
            stamp: Timestamp::from_nanos(m.stamp_ns),
            angle: m.cylinder_angle,
            velocity: m.cylinder_velocity,
        })
    }
}

/// Waits (polling every 20 µs, up to `limit`) for a message on `newest`
/// that `done` accepts; every message received meanwhile becomes the
/// newest.
fn await_reply<T: ipc::Message>(
    newest: &mut Newest<T>,
    limit: Duration,
    mut done: impl FnMut(&T) -> bool,
) -> Result<T, IpcDeviceError> {
    let started = Instant::now();
    loop {
        while let Some(m) = newest.sub.next()? {
            newest.last = Some((m, Instant::now()));
            if done(&m) {
                return Ok(m);
            }
        }
        let waited = started.elapsed();
        if waited > limit {
            return Err(IpcDeviceError::NoReply {
                service: newest.service().to_owned(),
                waited,
            });
        }
        std::thread::sleep(Duration::from_micros(20));
    }
}

/// A pan/tilt unit hosted by the daemon (`<unit>/state`, `<unit>/command`).
///
/// A move or halt is checked like the device would (NaN →
/// [`ErrorKind::InvalidCommand`], outside the travel →
/// [`ErrorKind::OutOfRange`], refused), sent, and returns when the daemon
/// has applied it (the state acknowledging it is here, so a following
/// [`PanTilt::state`] is the one after the command, as in process); a
/// command the device failed is [`IpcDeviceError::Failed`]. States older
/// than `stale_after` are [`ErrorKind::Stale`]; an unacknowledged command
/// is [`ErrorKind::Timeout`] after `stale_after`.
#[derive(Debug)]
pub struct IpcPanTilt {
    newest: Newest<PanTiltStateMsg>,
    command_pub: Pub<PanTiltCommandMsg>,
    controller_id: u64,
    sequence: u64,
    limits: PanTiltLimits,
}

impl IpcPanTilt {
    /// Opens `hotcell/<cell>/<unit>/{state,command}` as `controller_id` (as
    /// in its heartbeat); `limits` from the cell config.
    ///
    /// # Errors
    /// [`IpcError`] naming the service.
    pub fn open(
        ipc: &Ipc,
        cell: &str,
        unit: &str,
        controller_id: u64,
        limits: PanTiltLimits,
        stale_after: Duration,
    ) -> Result<Self, IpcError> {
        let sub = ipc.newest(&ipc::service_name(cell, unit, "state")?)?;
        let command_pub = ipc.publisher(&ipc::service_name(cell, unit, "command")?)?;
        Ok(Self {
            newest: Newest::new(sub, stale_after),
            command_pub,
            controller_id,
            sequence: 0,
            limits,
        })
    }

    fn send(&mut self, op: u32, pair: PanTiltPair) -> Result<(), IpcDeviceError> {
        self.sequence += 1;
        let seq = self.sequence;
        let _ = self.command_pub.update_connections();
        self.command_pub.publish(PanTiltCommandMsg::new(
            self.controller_id,
            seq,
            op,
            pair.pan,
            pair.tilt,
        ))?;
        let limit = self.newest.stale_after;
        let id = self.controller_id;
        let m = await_reply(&mut self.newest, limit, |m| {
            m.command_controller_id == id && m.command_sequence == seq
        })?;
        if m.command_error == COMMAND_APPLIED {
            Ok(())
        } else {
            Err(IpcDeviceError::Failed {
                service: self.command_pub.name().to_owned(),
                sequence: seq,
            })
        }
    }
}

impl ErrorType for IpcPanTilt {
    type Error = IpcDeviceError;
}

impl PanTilt for IpcPanTilt {
    fn limits(&self) -> PanTiltLimits {
        self.limits
    }

    fn move_to(&mut self, target: PanTiltPair) -> Result<(), IpcDeviceError> {
        let l = self.limits;
        check_range("pan target", target.pan, l.pan.min(), l.pan.max())?;
        check_range("tilt target", target.tilt, l.tilt.min(), l.tilt.max())?;
        self.send(PANTILT_MOVE_TO, target)
    }

    fn move_by(&mut self, delta: PanTiltPair) -> Result<(), IpcDeviceError> {
        // The resulting target is checked by the device (it knows its
        // current target).
        check_finite("pan delta", delta.pan)?;
        check_finite("tilt delta", delta.tilt)?;
        self.send(PANTILT_MOVE_BY, delta)
    }

    fn halt(&mut self) -> Result<(), IpcDeviceError> {
        self.send(PANTILT_HALT, PanTiltPair::default())
    }

    fn state(&mut self) -> Result<PanTiltState, IpcDeviceError> {
        let m = self.newest.get()?;
        Ok(PanTiltState {
            stamp: Timestamp::from_nanos(m.stamp_ns),
            position: PanTiltPair::new(m.pan, m.tilt),
            velocity: PanTiltPair::new(m.pan_rate, m.tilt_rate),
            settled: m.settled != 0,
        })
    }
}

/// A projector hosted by the daemon (`<projector>/state`,
/// `<projector>/command`): [`Projector::set_enabled`] returns when the
/// daemon has switched the beam (acknowledged in its state); the pattern is
/// the config's. Staleness and timeouts as [`IpcPanTilt`].
#[derive(Debug)]
pub struct IpcProjector {
    newest: Newest<ProjectorStateMsg>,
    command_pub: Pub<ProjectorCommandMsg>,
    controller_id: u64,
    sequence: u64,
    pattern: BeamPattern,
}

impl IpcProjector {
    /// Opens `hotcell/<cell>/<projector>/{state,command}` as
    /// `controller_id`; `pattern` from the cell config.
    ///
    /// # Errors
    /// [`IpcError`] naming the service.
    pub fn open(
        ipc: &Ipc,
        cell: &str,
        projector: &str,
        controller_id: u64,
        pattern: BeamPattern,
        stale_after: Duration,
    ) -> Result<Self, IpcError> {
        let sub = ipc.newest(&ipc::service_name(cell, projector, "state")?)?;
        let command_pub = ipc.publisher(&ipc::service_name(cell, projector, "command")?)?;
        Ok(Self {
            newest: Newest::new(sub, stale_after),
            command_pub,
            controller_id,
            sequence: 0,
            pattern,
        })
    }
}

impl ErrorType for IpcProjector {
    type Error = IpcDeviceError;
}

impl Projector for IpcProjector {
    fn set_enabled(&mut self, on: bool) -> Result<(), IpcDeviceError> {
        self.sequence += 1;
        let seq = self.sequence;
        let _ = self.command_pub.update_connections();
        self.command_pub
            .publish(ProjectorCommandMsg::new(self.controller_id, seq, on))?;
        let limit = self.newest.stale_after;
        let id = self.controller_id;
        let m = await_reply(&mut self.newest, limit, |m| {
            m.command_controller_id == id && m.command_sequence == seq
        })?;
        if m.command_error == COMMAND_APPLIED {
            Ok(())
        } else {
            Err(IpcDeviceError::Failed {
                service: self.command_pub.name().to_owned(),
                sequence: seq,
            })
        }
    }

    fn is_enabled(&mut self) -> Result<bool, IpcDeviceError> {
        Ok(self.newest.get()?.enabled != 0)
    }

    fn pattern(&self) -> &BeamPattern {
        &self.pattern
    }
}

/// A camera hosted by the daemon (`<camera>/grab`, `<camera>/image`):
/// [`Camera::capture`] asks for a frame and returns it when the daemon has
/// published it, read in place in the shared-memory sample (valid until
/// the next call, as a driver's buffer). The intrinsics are the config's.
/// No image within `timeout` is [`ErrorKind::Timeout`]; a grab the device
/// failed is [`IpcDeviceError::Failed`].
#[derive(Debug)]
pub struct IpcCamera {
    sub: ImageSub,
    grab_pub: Pub<CameraGrabMsg>,
    controller_id: u64,
    sequence: u64,
    intrinsics: CameraIntrinsics,
    format: FrameFormat,
    timeout: Duration,
    held: Option<(Image, FrameMeta)>,
}

impl IpcCamera {
    /// Opens `hotcell/<cell>/<camera>/{grab,image}` as `controller_id`;
    /// `intrinsics` and `format` (what [`Camera::format`] answers before
    /// the first frame) from the cell config.
    ///
    /// # Errors
    /// [`IpcError`] naming the service.
    pub fn open(
        ipc: &Ipc,
        cell: &str,
        camera: &str,
        controller_id: u64,
        (intrinsics, format): (CameraIntrinsics, FrameFormat),
        timeout: Duration,
    ) -> Result<Self, IpcError> {
        let sub = ipc.image_subscriber(&ipc::service_name(cell, camera, "image")?)?;
        let grab_pub = ipc.publisher(&ipc::service_name(cell, camera, "grab")?)?;
        Ok(Self {
            sub,
            grab_pub,
            controller_id,
            sequence: 0,
            intrinsics,
            format,
            timeout,
            held: None,
        })
    }

    fn meta(&self, h: &ImageHeaderMsg) -> Result<FrameMeta, IpcDeviceError> {
        let pixel_format =
            PixelFormat::from_fourcc(h.fourcc).ok_or_else(|| IpcDeviceError::UnknownFormat {
                service: self.sub.name().to_owned(),
                fourcc: h.fourcc,
            })?;
        let format = FrameFormat {
            pixel_format,
            width: h.width,
            height: h.height,
            stride: h.stride,
        };
        if format.frame_len().is_some_and(|n| n != h.data_len as usize) {
            return Err(IpcDeviceError::ImageLength {
                service: self.sub.name().to_owned(),
                got: h.data_len as usize,
                expected: format.frame_len().unwrap_or(0),
            });
        }
        Ok(FrameMeta {
            stamp: Timestamp::from_nanos(h.stamp_ns),
            sequence: h.sequence,
            format,
            exposure: Duration::from_nanos(h.exposure_ns),
        })
    }
}

impl ErrorType for IpcCamera {
    type Error = IpcDeviceError;
}

impl Camera for IpcCamera {
    fn format(&mut self) -> Result<FrameFormat, IpcDeviceError> {
        Ok(self.held.as_ref().map_or(self.format, |(_, m)| m.format))
    }

    fn capture(&mut self) -> Result<Frame<'_>, IpcDeviceError> {
        // The last frame's sample goes back to the daemon first.
        self.held = None;
        self.sequence += 1;
        let seq = self.sequence;
        let _ = self.grab_pub.update_connections();
        self.grab_pub
            .publish(CameraGrabMsg::new(self.controller_id, seq))?;
        let started = Instant::now();
        let image = loop {
            if let Some(img) = self.sub.next()? {
                let h = img.header();
                if h.controller_id == self.controller_id && h.grab_sequence == seq {
                    break img;
                }
                continue;
            }
            let waited = started.elapsed();
            if waited > self.timeout {
                return Err(IpcDeviceError::NoReply {
                    service: self.sub.name().to_owned(),
                    waited,
                });
            }
            std::thread::sleep(Duration::from_micros(20));
        };
        let h = *image.header();
        if h.error != COMMAND_APPLIED {
            return Err(IpcDeviceError::Failed {
                service: self.grab_pub.name().to_owned(),
                sequence: seq,
            });
        }
        let meta = self.meta(&h)?;
        self.format = meta.format;
        let (image, meta) = self.held.insert((image, meta));
        Ok(Frame {
            meta: *meta,
            data: image.data(),
        })
    }
}

impl CameraCalibration for IpcCamera {
    fn intrinsics(&self) -> CameraIntrinsics {
        self.intrinsics
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hotcell_hal::{Bounds, Error as _};

    fn cell() -> String {
        format!("hal-backend-{}", std::process::id())
    }

    #[test]
    fn newest_drains_to_the_newest_and_ages_from_its_arrival() {
        let ipc = Ipc::new(false).unwrap();
        // Over a newest-only subscriber (one receive: the HAL devices')
        // and over a buffering one (a drain), alike.
        for newest_only in [true, false] {
            let name =
                ipc::service_name(&cell(), "newest", &format!("states-{newest_only}")).unwrap();
            let publisher = ipc.publisher::<WheelStatesMsg>(&name).unwrap();
            let sub = if newest_only {
                ipc.newest::<WheelStatesMsg>(&name).unwrap()
            } else {
                ipc.subscriber::<WheelStatesMsg>(&name).unwrap()
            };
            let mut newest = Newest::new(sub, Duration::ZERO);
            let e = newest.get_ref().unwrap_err();
            assert_eq!(e.kind(), ErrorKind::Timeout, "{e}");
            for cycle in 1..=3 {
                publisher.publish(WheelStatesMsg::empty(cycle)).unwrap();
            }
            // Arrived in this call: zero old, fresh even with a zero limit.
            assert_eq!(newest.get_ref().unwrap().cycle, 3);
            std::thread::sleep(Duration::from_millis(1));
            let e = newest.get().unwrap_err();
            assert_eq!(e.kind(), ErrorKind::Stale, "{e}");
            publisher.publish(WheelStatesMsg::empty(4)).unwrap();
            assert_eq!(newest.get().unwrap().cycle, 4);
            // More than a buffer's worth: still the newest.
            for cycle in 5..=5 + ipc::SUBSCRIBER_BUFFER as u64 {
                publisher.publish(WheelStatesMsg::empty(cycle)).unwrap();
            }
            assert_eq!(
                newest.get().unwrap().cycle,
                5 + ipc::SUBSCRIBER_BUFFER as u64
            );
        }
    }

    #[test]
    fn force_sensor_reads_the_newest_sample_tares_through_the_daemon_and_goes_stale() {
        let ipc = Ipc::new(false).unwrap();
        let cell = cell();
        // The daemon's side (the wrench's one writer): publishes the
        // samples handed to it (`publish` returns once it has), takes the
        // tare request and republishes the cycle's sample tared (its ack).
        let daemon_cell = cell.clone();
        let (ready_tx, ready) = std::sync::mpsc::channel();
        let (sample_tx, sample_rx) = std::sync::mpsc::channel::<ForceSampleMsg>();
        let (sent_tx, sent_rx) = std::sync::mpsc::channel();
        let daemon = std::thread::spawn(move || {
            let ipc = Ipc::new(false).unwrap();
            let requests = ipc
                .subscriber::<ForceTareMsg>(&ipc::service_name(&daemon_cell, "ft", "tare").unwrap())
                .unwrap();
            let samples = ipc
                .publisher::<ForceSampleMsg>(
                    &ipc::service_name(&daemon_cell, "ft", "wrench").unwrap(),
                )
                .unwrap();
            ready_tx.send(()).unwrap();
            let started = Instant::now();
            let mut request = None;
            loop {
                match sample_rx.try_recv() {
                    Ok(m) => {
                        samples.publish(m).unwrap();
                        sent_tx.send(()).unwrap();
                    }
                    Err(std::sync::mpsc::TryRecvError::Disconnected) => return request,
                    Err(std::sync::mpsc::TryRecvError::Empty) => {}
                }
                if request.is_none()
                    && let Some(r) = requests.latest().unwrap()
                {
                    let tared = WrenchSample {
                        stamp: Timestamp::from_nanos(1_000),
                        sequence: 1,
                        wrench: Wrench::default(),
                        saturated: false,
                    };
                    samples
                        .publish(
                            ForceSampleMsg::new(1, &tared)
                                .with_tare((r.controller_id, r.sequence), COMMAND_APPLIED),
                        )
                        .unwrap();
                    request = Some(r);
                }
                assert!(started.elapsed() < Duration::from_secs(20), "stuck");
                std::thread::sleep(Duration::from_micros(100));
            }
        });
        let publish = |m: ForceSampleMsg| {
            sample_tx.send(m).unwrap();
            sent_rx.recv().unwrap();
        };
        ready.recv().unwrap();
        let stale = Duration::from_millis(300);
        let mut s = IpcForceSensor::open(&ipc, &cell, "ft", 5, Wrench::default(), stale).unwrap();
        let e = s.read().unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Timeout, "{e}");
        let e = s.tare().unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Timeout, "no sample to tare: {e}");
        let mut w = WrenchSample {
            stamp: Timestamp::from_nanos(1_000),
            sequence: 1,
            wrench: Wrench::from_vector6(&Vector6::new(1.0, 2.0, 3.0, 0.1, 0.2, 0.3)),
            saturated: false,
        };
        // The tare's wait is bounded by `stale`: a request the daemon did
        // not answer in time is retried, with a fresh sample to tare.
        let started = Instant::now();
        loop {
            publish(ForceSampleMsg::new(1, &w));
            match s.tare() {
                Ok(()) => break,
                Err(e) => {
                    assert_eq!(e.kind(), ErrorKind::Timeout, "{e}");
                    assert!(started.elapsed() < Duration::from_secs(10), "{e}");
                }
            }
        }
        let r = s.read().unwrap();
        assert_eq!(r.wrench.force.x, 0.0, "the daemon's tared sample");
        w.sequence = 2;
        w.wrench = Wrench::from_vector6(&Vector6::new(1.5, 2.0, 3.0, 0.1, 0.2, 0.3));
        publish(ForceSampleMsg::new(2, &w));
        w.sequence = 3;
        w.wrench = Wrench::from_vector6(&Vector6::new(0.5, 0.25, 3.0, 0.1, 0.2, 0.3));
        publish(ForceSampleMsg::new(3, &w));
        drop(sample_tx);
        let request = daemon.join().unwrap().unwrap();
        assert_eq!(request.controller_id, 5);
        let r = s.read().unwrap();
        assert_eq!(r.sequence, 3, "drained to the newest");
        assert_eq!(r.wrench.force.x, 0.5, "published as the daemon tared it");
        assert_eq!(r.wrench.force.y, 0.25);
        std::thread::sleep(Duration::from_millis(400));
        let e = s.read().unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Stale, "{e}");
    }

    #[test]
    fn cobot_commands_are_checked_collected_and_sent_by_the_cylinder() {
        let ipc = Ipc::new(false).unwrap();
        let cell = cell();
        let states = ipc
            .publisher::<WheelStatesMsg>(
                &ipc::service_name(&cell, "cobot", "wheel_states").unwrap(),
            )
            .unwrap();
        let commands = ipc
            .subscriber::<CobotCommandMsg>(&ipc::service_name(&cell, "cobot", "command").unwrap())
            .unwrap();
        let wl = SteeringLimits {
            angle: Bounds::try_new(-1.0, 1.0).unwrap(),
            max_rate: 5.0,
        };
        let cl = CylinderLimits {
            max_velocity: 10.0,
            max_acceleration: 100.0,
        };
        let mut c = cobot(&ipc, &cell, 77, [wl; WHEELS], cl, Duration::from_secs(5)).unwrap();
        let mut m = WheelStatesMsg::empty(4);
        m.count = 6;
        m.angle = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6];
        m.cylinder_velocity = 2.5;
        states.publish(m).unwrap();
        assert_eq!(c.wheels[4].state().unwrap().angle, 0.5);
        assert_eq!(c.cylinder.state().unwrap().velocity, 2.5);
        assert_eq!(
            c.wheels[0].command_angle(f64::NAN).unwrap_err().kind(),
            ErrorKind::InvalidCommand
        );
        assert_eq!(
            c.wheels[0].command_angle(1.5).unwrap_err().kind(),
            ErrorKind::OutOfRange
        );
        for (i, w) in c.wheels.iter_mut().enumerate() {
            w.command_angle(0.1 * i as f64).unwrap();
        }
        assert_eq!(commands.latest().unwrap(), None, "nothing sent yet");
        assert_eq!(
            c.cylinder.command_velocity(11.0).unwrap_err().kind(),
            ErrorKind::OutOfRange
        );
        c.cylinder.command_velocity(3.0).unwrap();
        let sent = commands.latest().unwrap().unwrap();
        assert_eq!(sent.controller_id, 77);
        assert_eq!(sent.count, 6);
        assert_eq!(sent.angle[5].to_bits(), (0.1 * 5.0f64).to_bits());
        assert_eq!(sent.cylinder_velocity, 3.0);
        assert_eq!(sent.sequence, 1);
    }

    #[test]
    fn pan_tilt_and_camera_commands_are_checked_sent_and_acknowledged() {
        use hotcell_hal::camera::FrameMeta;
        let ipc = Ipc::new(false).unwrap();
        let cell = format!("{}-sl", cell());
        let limits = PanTiltLimits {
            pan: Bounds::try_new(-1.0, 1.0).unwrap(),
            tilt: Bounds::try_new(-0.5, 0.5).unwrap(),
            max_speed: PanTiltPair::new(2.0, 2.0),
            max_acceleration: PanTiltPair::new(4.0, 4.0),
        };
        let k = CameraIntrinsics::try_new(4, 2, 10.0, 10.0, 1.5, 0.5).unwrap();
        let format = FrameFormat::packed(PixelFormat::Grey8, 4, 2);
        // The daemon's side: acknowledges one move (failing a second one)
        // and answers one grab.
        let (ready_tx, ready) = std::sync::mpsc::channel();
        let daemon_cell = cell.clone();
        let daemon = std::thread::spawn(move || {
            let ipc = Ipc::new(false).unwrap();
            let svc = |d: &str, s: &str| ipc::service_name(&daemon_cell, d, s).unwrap();
            let commands = ipc
                .subscriber::<PanTiltCommandMsg>(&svc("pt", "command"))
                .unwrap();
            let states = ipc
                .publisher::<PanTiltStateMsg>(&svc("pt", "state"))
                .unwrap();
            let grabs = ipc
                .subscriber::<CameraGrabMsg>(&svc("cam", "grab"))
                .unwrap();
            let images = ipc.image_publisher(&svc("cam", "image")).unwrap();
            let mut st = PanTiltState {
                stamp: Timestamp::from_nanos(10),
                position: PanTiltPair::new(0.0, 0.0),
                velocity: PanTiltPair::default(),
                settled: true,
            };
            states
                .publish(PanTiltStateMsg::new(1, &st, (0, 0), 0))
                .unwrap();
            ready_tx.send(()).unwrap();
            let started = Instant::now();
            let mut seen = Vec::new();
            while seen.len() < 3 {
                assert!(started.elapsed() < Duration::from_secs(10), "{seen:?}");
                let _ = states.update_connections();
                if let Some(c) = commands.next().unwrap() {
                    let error = if seen.is_empty() {
                        st.position = PanTiltPair::new(c.pan, c.tilt);
                        st.settled = false;
                        ipc::COMMAND_APPLIED
                    } else {
                        ipc::COMMAND_FAILED
                    };
                    states
                        .publish(PanTiltStateMsg::new(
                            2,
                            &st,
                            (c.controller_id, c.sequence),
                            error,
                        ))
                        .unwrap();
                    seen.push((c.op, c.sequence));
                }
                if let Some(g) = grabs.next().unwrap() {
                    let meta = FrameMeta {
                        stamp: Timestamp::from_nanos(20),
                        sequence: 5,
                        format,
                        exposure: Duration::from_micros(100),
                    };
                    let h = ImageHeaderMsg::new(2, &meta, 0, (g.controller_id, g.sequence));
                    images.publish(h, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap();
                    seen.push((0, g.sequence));
                }
                std::thread::sleep(Duration::from_micros(100));
            }
            seen
        });
        ready.recv().unwrap();
        let stale = Duration::from_secs(5);
        let mut unit = IpcPanTilt::open(&ipc, &cell, "pt", 9, limits, stale).unwrap();
        let mut cam =
            IpcCamera::open(&ipc, &cell, "cam", 9, (k, format), Duration::from_secs(5)).unwrap();
        assert_eq!(cam.intrinsics(), k);
        assert_eq!(
            unit.move_to(PanTiltPair::new(f64::NAN, 0.0))
                .unwrap_err()
                .kind(),
            ErrorKind::InvalidCommand
        );
        assert_eq!(
            unit.move_to(PanTiltPair::new(0.2, 0.7)).unwrap_err().kind(),
            ErrorKind::OutOfRange
        );
        unit.move_to(PanTiltPair::new(0.2, -0.1)).unwrap();
        let st = unit.state().unwrap();
        assert_eq!(st.position, PanTiltPair::new(0.2, -0.1), "acknowledged");
        assert!(!st.settled);
        let e = unit.move_by(PanTiltPair::new(0.1, 0.0)).unwrap_err();
        assert!(
            matches!(e, IpcDeviceError::Failed { sequence: 2, .. }),
            "{e}"
        );
        let f = cam.capture().unwrap();
        assert_eq!(f.meta.sequence, 5);
        assert_eq!(f.meta.format, format);
        assert_eq!(f.data, &[1, 2, 3, 4, 5, 6, 7, 8]);
        let seen = daemon.join().unwrap();
        assert_eq!(
            seen,
            vec![(PANTILT_MOVE_TO, 1), (PANTILT_MOVE_BY, 2), (0, 1)]
        );
        // Nobody answers now: a grab times out.
        let mut cam = IpcCamera::open(
            &ipc,
            &cell,
            "cam",
            9,
            (k, format),
            Duration::from_millis(50),
        )
        .unwrap();
        assert_eq!(cam.capture().unwrap_err().kind(), ErrorKind::Timeout);
    }

    #[test]
    fn an_acknowledgement_of_another_controller_is_not_taken() {
        // A controller restarted (a new id, its sequence from 1 again)
        // finds its predecessor's acknowledgement of the same sequence in
        // the state stream: it waits for its own.
        let ipc = Ipc::new(false).unwrap();
        let cell = format!("{}-stale-ack", cell());
        let (old, new) = (8, 9);
        let (ready_tx, ready) = std::sync::mpsc::channel();
        let daemon_cell = cell.clone();
        let daemon = std::thread::spawn(move || {
            let ipc = Ipc::new(false).unwrap();
            let svc = |d: &str, s: &str| ipc::service_name(&daemon_cell, d, s).unwrap();
            let pt_commands = ipc
                .subscriber::<PanTiltCommandMsg>(&svc("pt", "command"))
                .unwrap();
            let pt_states = ipc
                .publisher::<PanTiltStateMsg>(&svc("pt", "state"))
                .unwrap();
            let pr_commands = ipc
                .subscriber::<ProjectorCommandMsg>(&svc("beam", "command"))
                .unwrap();
            let pr_states = ipc
                .publisher::<ProjectorStateMsg>(&svc("beam", "state"))
                .unwrap();
            let st = PanTiltState {
                stamp: Timestamp::from_nanos(10),
                position: PanTiltPair::new(0.0, 0.0),
                velocity: PanTiltPair::default(),
                settled: true,
            };
            ready_tx.send(()).unwrap();
            let started = Instant::now();
            let mut seen = Vec::new();
            while seen.len() < 4 {
                assert!(started.elapsed() < Duration::from_secs(10), "{seen:?}");
                let _ = pt_states.update_connections();
                let _ = pr_states.update_connections();
                // Each command is answered twice, in this order: first the
                // old controller's acknowledgement of the same sequence
                // (applied), then the new one's (the first failed, the
                // second applied).
                let own = |n: usize| {
                    if n == 0 {
                        ipc::COMMAND_FAILED
                    } else {
                        ipc::COMMAND_APPLIED
                    }
                };
                if let Some(c) = pt_commands.next().unwrap() {
                    let n = seen.iter().filter(|s: &&(u32, u64, u64)| s.0 == 1).count();
                    for (who, error) in [(old, ipc::COMMAND_APPLIED), (c.controller_id, own(n))] {
                        pt_states
                            .publish(PanTiltStateMsg::new(2, &st, (who, c.sequence), error))
                            .unwrap();
                    }
                    seen.push((1, c.controller_id, c.sequence));
                }
                if let Some(c) = pr_commands.next().unwrap() {
                    let n = seen.iter().filter(|s| s.0 == 2).count();
                    for (who, error) in [(old, ipc::COMMAND_APPLIED), (c.controller_id, own(n))] {
                        pr_states
                            .publish(ProjectorStateMsg::new(
                                2,
                                20,
                                c.enabled != 0,
                                (who, c.sequence),
                                error,
                            ))
                            .unwrap();
                    }
                    seen.push((2, c.controller_id, c.sequence));
                }
                std::thread::sleep(Duration::from_micros(100));
            }
            seen
        });
        ready.recv().unwrap();
        let stale = Duration::from_secs(5);
        let limits = PanTiltLimits {
            pan: Bounds::try_new(-1.0, 1.0).unwrap(),
            tilt: Bounds::try_new(-0.5, 0.5).unwrap(),
            max_speed: PanTiltPair::new(2.0, 2.0),
            max_acceleration: PanTiltPair::new(4.0, 4.0),
        };
        let mut unit = IpcPanTilt::open(&ipc, &cell, "pt", new, limits, stale).unwrap();
        let k = CameraIntrinsics::try_new(64, 48, 50.0, 50.0, 32.0, 24.0).unwrap();
        let pattern = BeamPattern::grid(2, 2, 10.0, k).unwrap();
        let mut beam = IpcProjector::open(&ipc, &cell, "beam", new, pattern, stale).unwrap();
        // Taking the old controller's "applied" would make these succeed.
        let e = unit.move_to(PanTiltPair::new(0.2, -0.1)).unwrap_err();
        assert!(
            matches!(e, IpcDeviceError::Failed { sequence: 1, .. }),
            "{e}"
        );
        let e = beam.set_enabled(true).unwrap_err();
        assert!(
            matches!(e, IpcDeviceError::Failed { sequence: 1, .. }),
            "{e}"
        );
        // Its own acknowledgements of the next commands are taken.
        unit.halt().unwrap();
        beam.set_enabled(false).unwrap();
        let seen = daemon.join().unwrap();
        assert_eq!(
            seen,
            vec![(1, new, 1), (2, new, 1), (1, new, 2), (2, new, 2)]
        );
    }

    #[test]
    fn a_tare_acknowledgement_of_another_controller_is_not_taken() {
        // As the pan/tilt and projector commands': a restarted controller
        // (a new id, its tare sequence from 1 again) finds its
        // predecessor's acknowledgement of the same sequence in the
        // samples: it waits for its own.
        let ipc = Ipc::new(false).unwrap();
        let cell = format!("{}-stale-tare", cell());
        let (old, new) = (8, 9);
        let (ready_tx, ready) = std::sync::mpsc::channel();
        let daemon_cell = cell.clone();
        let daemon = std::thread::spawn(move || {
            let ipc = Ipc::new(false).unwrap();
            let svc = |d: &str, s: &str| ipc::service_name(&daemon_cell, d, s).unwrap();
            let requests = ipc.subscriber::<ForceTareMsg>(&svc("ft", "tare")).unwrap();
            let samples = ipc
                .publisher::<ForceSampleMsg>(&svc("ft", "wrench"))
                .unwrap();
            let mut w = WrenchSample {
                stamp: Timestamp::from_nanos(1_000),
                sequence: 1,
                wrench: Wrench::from_vector6(&Vector6::new(1.0, 2.0, 3.0, 0.1, 0.2, 0.3)),
                saturated: false,
            };
            samples.publish(ForceSampleMsg::new(1, &w)).unwrap();
            ready_tx.send(()).unwrap();
            let started = Instant::now();
            let mut seen = Vec::new();
            while seen.len() < 2 {
                assert!(started.elapsed() < Duration::from_secs(10), "{seen:?}");
                let _ = samples.update_connections();
                if let Some(r) = requests.next().unwrap() {
                    // Each tare is answered twice, in this order: first the
                    // old controller's acknowledgement of the same sequence
                    // (applied), then the new one's (the first failed, the
                    // second applied).
                    let own = if seen.is_empty() {
                        ipc::COMMAND_FAILED
                    } else {
                        COMMAND_APPLIED
                    };
                    for (who, error) in [(old, COMMAND_APPLIED), (r.controller_id, own)] {
                        w.sequence += 1;
                        samples
                            .publish(
                                ForceSampleMsg::new(w.sequence, &w)
                                    .with_tare((who, r.sequence), error),
                            )
                            .unwrap();
                        // The client (polling every 20 µs) sees the old
                        // acknowledgement before its own.
                        std::thread::sleep(Duration::from_millis(20));
                    }
                    seen.push((r.controller_id, r.sequence));
                }
                std::thread::sleep(Duration::from_micros(100));
            }
            seen
        });
        ready.recv().unwrap();
        let stale = Duration::from_secs(5);
        let mut s = IpcForceSensor::open(&ipc, &cell, "ft", new, Wrench::default(), stale).unwrap();
        let started = Instant::now();
        while s.read().is_err() {
            assert!(started.elapsed() < stale, "no sample");
            std::thread::sleep(Duration::from_millis(1));
        }
        // Taking the old controller's "applied" would make this succeed.
        let e = s.tare().unwrap_err();
        assert!(
            matches!(e, IpcDeviceError::Failed { sequence: 1, .. }),
            "{e}"
        );
        // Its own acknowledgement of the next tare is taken.
        s.tare().unwrap();
        assert_eq!(s.read().unwrap().sequence, 5, "the acknowledging sample");
        assert_eq!(daemon.join().unwrap(), vec![(new, 1), (new, 2)]);
    }
}
