//! [`Cia402Servo`]: one CiA 402 drive node as a HAL servo.

use core::fmt;
use core::time::Duration;
use std::time::Instant;

use hotcell_can::canopen::pdo::{PdoMapping, sign_extend};
use hotcell_can::canopen::{
    CodecError, FunctionCode, Message, NmtCommand, NmtState, NodeId, classify,
};
use hotcell_can::cia402::{
    self as p402, Command, InvalidStatusWord, Mode, State, StatusWord, command_towards_enabled,
};
use hotcell_can::eds::{MappingError, ObjectDictionary};
use hotcell_can::{CanBus, CanFrame, ReceivedFrame};
use hotcell_hal::servo::{
    JointLimits, JointState, Servo, ServoPosition, ServoTorque, ServoVelocity,
};
use hotcell_hal::{
    Bounds, Clock, Device, DeviceClass, DeviceInfo, Error, ErrorKind, ErrorType, FaultCode, Health,
    MonotonicClock, Timestamp,
};

use crate::canopen::network::{
    CanNetwork, EmergencyCause, NetworkEmergency, NodeOptions, NodePort, NodeTaken, ProcessImage,
    StopSignal,
};
use crate::canopen::{
    BusIoError, HeartbeatConsumer, IdentityMismatch, NodeIdentity, PdoConfig, PdoKind, SdoClient,
    SdoError, check_identity, check_pdo, configure_pdo, default_pdo_cob_id, send_nmt, sync_frame,
};
use crate::scale::{Scale, ScaleError};

/// RPDO1 mapping: controlword (0x6040, 16 bit) + target position (0x607A,
/// 32 bit).
pub const RPDO1_MAP: [u32; 2] = [0x6040_0010, 0x607A_0020];
/// RPDO2 mapping: target velocity (0x60FF, 32 bit) + target torque
/// (0x6071, 16 bit).
pub const RPDO2_MAP: [u32; 2] = [0x60FF_0020, 0x6071_0010];
/// TPDO1 mapping: statusword (0x6041) + position actual (0x6064) + mode
/// display (0x6061).
pub const TPDO1_MAP: [u32; 3] = [0x6041_0010, 0x6064_0020, 0x6061_0008];
/// TPDO2 mapping: velocity actual (0x606C) + torque actual (0x6077).
pub const TPDO2_MAP: [u32; 2] = [0x606C_0020, 0x6077_0010];

/// Bus cycles the driver gives the drive for one state transition or a
/// set-point acknowledge before it gives up.
const MAX_CYCLES: usize = 8;

/// The controlword bits of "enable operation".
const CW_ENABLED: u16 = 0x0F;

/// How the driver talks to the drive.
#[derive(Debug, Clone, PartialEq)]
pub struct Cia402Config {
    /// The device's name in the cell config.
    pub name: String,
    /// The drive's CANopen node id.
    pub node_id: NodeId,
    /// Position: counts (0x6064/0x607A) per rad (or m), and the count at
    /// zero.
    pub position: Scale,
    /// Velocity: counts/s (0x606C/0x60FF) per rad/s (or m/s); the offset is
    /// not used.
    pub velocity: Scale,
    /// Torque: per mille of the rated torque (0x6077/0x6071) per N·m (or
    /// N), i.e. 1000 / rated torque.
    pub torque: Scale,
    /// The joint's limits: commands outside them are refused locally.
    pub limits: JointLimits,
    /// Heartbeat consumer time: no heartbeat for longer means the drive is
    /// lost. The drive is told to produce one every half of it (0x1017);
    /// zero switches heartbeats off.
    pub heartbeat_timeout: Duration,
    /// Wall time to wait for each SDO response.
    pub sdo_timeout: Duration,
    /// Wall time to wait for the TPDOs after a SYNC.
    pub pdo_timeout: Duration,
    /// How position commands reach the drive.
    pub position_mode: PositionMode,
    /// How velocity commands reach the drive.
    pub velocity_mode: VelocityMode,
    /// The bus cycle the drive runs at (the network's or the caller's
    /// loop period): in cyclic synchronous position mode the set-point
    /// moves by at most the rate limit times this per update.
    pub cycle: Duration,
}

/// How [`ServoPosition::command_position`] drives the drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PositionMode {
    /// Profile position (1): the target is handed over once (new-set-point
    /// handshake, several bus cycles) and the drive's own profile
    /// generator moves there.
    #[default]
    Profile,
    /// Cyclic synchronous position (8): the master interpolates. The
    /// commanded position is a goal; at every update (each HAL call, at
    /// most one cycle's worth per [`Cia402Config::cycle`]) the driver moves
    /// the set-point towards it by at most the rate limit
    /// ([`Cia402Servo::set_position_rate_limit`], the joint's
    /// `max_velocity` by default) and stages it for the next SYNC.
    CyclicSync,
}

/// How [`ServoVelocity::command_velocity`] drives the drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum VelocityMode {
    /// Profile velocity (3): the drive ramps to the target itself.
    #[default]
    Profile,
    /// Cyclic synchronous velocity (9): the set-point is sent at every
    /// SYNC and taken at the SYNC.
    CyclicSync,
}

/// The master-side interpolation of cyclic synchronous position.
#[derive(Debug, Clone, Copy)]
struct Interpolation {
    /// The commanded position, SI.
    goal: f64,
    /// The set-point in force, SI.
    setpoint: f64,
    /// When it was last moved.
    last: Timestamp,
}

/// An error of the CiA 402 driver.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Cia402Error {
    /// An SDO transfer failed; the text names the object and, for an abort,
    /// the abort code.
    #[error("{device}: {source}")]
    Sdo {
        /// Device name.
        device: String,
        /// The SDO error.
        #[source]
        source: SdoError,
    },
    /// The drive is gone: a frame was not acknowledged, the controller is
    /// bus-off, the heartbeat stopped or the node rebooted. Latched: open
    /// the driver again to recover.
    #[error("{device}: disconnected: {why}")]
    Disconnected {
        /// Device name.
        device: String,
        /// What happened.
        why: String,
        /// The transport error, on the call that found it.
        #[source]
        source: Option<BusIoError>,
    },
    /// Another transport error.
    #[error("{device}: CAN {what} failed")]
    Bus {
        /// Device name.
        device: String,
        /// Send or receive.
        what: &'static str,
        /// The transport error.
        #[source]
        source: BusIoError,
    },
    /// The TPDOs did not all arrive after a SYNC.
    #[error("{device}: TPDOs missing {timeout:?} after SYNC")]
    NoPdo {
        /// Device name.
        device: String,
        /// The wait.
        timeout: Duration,
    },
    /// The drive reports a fault (EMCY, or the fault state in the
    /// statusword with the code of 0x603F).
    #[error("{device}: drive fault {code}")]
    Fault {
        /// Device name.
        device: String,
        /// The EMCY / error code.
        code: FaultCode,
    },
    /// The node is not a CiA 402 drive.
    #[error("{device}: device type {device_type:#010X} is not a CiA 402 drive")]
    NotADrive {
        /// Device name.
        device: String,
        /// Object 0x1000.
        device_type: u32,
    },
    /// The drive did not take the mode of operation.
    #[error("{device}: mode {wanted:?} written, 0x6061 shows {shown}")]
    ModeNotAccepted {
        /// Device name.
        device: String,
        /// The mode written.
        wanted: Mode,
        /// The mode displayed.
        shown: i8,
    },
    /// The power state machine did not reach the state asked for.
    #[error("{device}: drive stays in {state}, wanted {wanted}")]
    StateMachine {
        /// Device name.
        device: String,
        /// The state asked for.
        wanted: State,
        /// The state it is in.
        state: State,
    },
    /// A profile-position set-point was not acknowledged (statusword bit
    /// 12).
    #[error("{device}: set-point not acknowledged within {cycles} cycles")]
    SetpointNotAcknowledged {
        /// Device name.
        device: String,
        /// Cycles waited.
        cycles: usize,
    },
    /// A command outside the configured limits, refused before anything
    /// was sent.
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
    /// A NaN or infinite command, refused before anything was sent.
    #[error("{device}: {what} is not finite ({value})")]
    NonFinite {
        /// Device name.
        device: String,
        /// What was commanded.
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// A command while the drive is not in operation enabled.
    #[error("{device}: {what} refused: drive is {state}, not operation enabled")]
    NotEnabled {
        /// Device name.
        device: String,
        /// What was commanded.
        what: &'static str,
        /// The drive's state.
        state: State,
    },
    /// A value does not fit the drive's object.
    #[error("{device}: {what} does not convert to drive units")]
    Scale {
        /// Device name.
        device: String,
        /// What was converted.
        what: &'static str,
        /// The conversion error.
        #[source]
        source: ScaleError,
    },
    /// The statusword encodes no state.
    #[error("{device}: bad statusword")]
    Statusword {
        /// Device name.
        device: String,
        /// The decoding error.
        #[source]
        source: InvalidStatusWord,
    },
    /// A PDO could not be built or decoded.
    #[error("{device}: PDO codec error")]
    Pdo {
        /// Device name.
        device: String,
        /// The codec error.
        #[source]
        source: CodecError,
    },
    /// Another drive of the network raised an emergency (EMCY, heartbeat
    /// loss): this drive was sent to quick stop and stays there until
    /// [`Servo::reset_fault`] acknowledges it.
    #[error("{device}: quick-stopped by the network emergency of {emergency}")]
    EmergencyStop {
        /// Device name.
        device: String,
        /// The other node's emergency.
        emergency: NetworkEmergency,
    },
    /// The configuration is unusable.
    #[error("{device}: invalid configuration: {detail}")]
    InvalidConfig {
        /// Device name.
        device: String,
        /// What is wrong.
        detail: String,
    },
    /// The node is not the device its EDS describes (vendor, product code
    /// or device type differ); nothing was configured.
    #[error("{device}: {source}")]
    Identity {
        /// Device name.
        device: String,
        /// What the node reported and what its EDS says (boxed: the
        /// error stays small).
        #[source]
        source: Box<IdentityMismatch>,
    },
    /// A PDO mapping the driver needs does not fit the node's EDS (an
    /// object missing, not PDO-mappable, of another length); no PDO was
    /// configured.
    #[error("{device}: {kind}{number} mapping refused by the node's EDS: {source}")]
    EdsMapping {
        /// Device name.
        device: String,
        /// RPDO or TPDO.
        kind: PdoKind,
        /// Its number.
        number: u8,
        /// The entry that does not fit, by index:sub.
        #[source]
        source: MappingError,
    },
}

impl Error for Cia402Error {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Sdo { source, .. } => source.kind(),
            Self::Disconnected { .. } => ErrorKind::Disconnected,
            Self::Bus { source, .. } => source.kind(),
            Self::NoPdo { .. } | Self::SetpointNotAcknowledged { .. } => ErrorKind::Timeout,
            Self::Fault { code, .. } => ErrorKind::DeviceFault(*code),
            Self::EmergencyStop { emergency, .. } => match emergency.cause {
                EmergencyCause::Emcy { code, .. } => ErrorKind::DeviceFault(FaultCode(code.into())),
                _ => ErrorKind::Disconnected,
            },
            Self::NotADrive { .. } => ErrorKind::InvalidData,
            Self::ModeNotAccepted { .. } | Self::Statusword { .. } | Self::Pdo { .. } => {
                ErrorKind::Protocol
            }
            Self::StateMachine { .. } => ErrorKind::Other,
            Self::OutOfRange { .. } => ErrorKind::OutOfRange,
            Self::NonFinite { .. } | Self::NotEnabled { .. } | Self::InvalidConfig { .. } => {
                ErrorKind::InvalidCommand
            }
            Self::Scale { source, .. } => source.kind(),
            Self::Identity { source, .. } => source.kind(),
            Self::EdsMapping { source, .. } => source.kind(),
        }
    }
}

/// The set-points as the drive's objects hold them (the last RPDOs).
#[derive(Debug, Clone, Copy, Default)]
struct Targets {
    position: i32,
    velocity: i32,
    torque: i16,
}

/// The feedback of the last cycle.
#[derive(Debug, Clone, Copy, Default)]
struct Feedback {
    sw: StatusWord,
    position: i32,
    mode_display: i8,
    velocity: i32,
    torque: i16,
    stamp: Timestamp,
}

/// One CiA 402 drive node on a CAN bus, as a HAL servo.
///
/// - Alone on its bus, each HAL call runs bus cycles (RPDO1 + RPDO2 + SYNC
///   → TPDO1 + TPDO2). On a network the steady-state calls stage the RPDOs
///   for the network's next cycle and read the TPDOs of its last one (see
///   the [module docs](super)). [`Servo::state`] converts the feedback to
///   SI through the configured scales, stamped when the TPDOs arrived
///   (alone: the driver's clock; on a network: the cycle's SYNC, on the
///   network's clock).
/// - [`Servo::enable`] first makes the set-points "hold here" (target
///   position = actual position, zero velocity and torque, profile
///   position mode, no new set-point), then runs the power state machine
///   to operation enabled ([`command_towards_enabled`]). Enabling an
///   enabled drive changes nothing. [`Servo::disable`] sends "disable
///   voltage" (→ switch on disabled), [`Servo::quick_stop`] the quick-stop
///   command, [`Servo::reset_fault`] a rising edge of controlword bit 7.
/// - Commands are checked locally first: NaN → [`ErrorKind::InvalidCommand`],
///   outside [`Cia402Config::limits`] → [`ErrorKind::OutOfRange`], a drive
///   not in operation enabled → [`ErrorKind::InvalidCommand`]; nothing is
///   sent then.
/// - Drives take the set-points in force at every SYNC (cyclic synchronous
///   semantics); on a mode change a drive holds until the next SYNC.
/// - An unacknowledged frame, a bus-off controller, heartbeat loss (no
///   heartbeat for [`Cia402Config::heartbeat_timeout`], timed on the
///   driver's clock when the frames are read) or a boot-up message latch
///   [`ErrorKind::Disconnected`].
/// - An EMCY with a non-zero code latches [`ErrorKind::DeviceFault`] with
///   that code until [`Servo::reset_fault`]; a fault statusword without an
///   EMCY reports the code of 0x603F. [`Servo::state`],
///   [`Servo::is_enabled`], [`Servo::enable`] and the commands report it;
///   [`Servo::disable`] and [`Servo::quick_stop`] still work.
pub struct Cia402Servo<B: CanBus, C: Clock = MonotonicClock> {
    bus: B,
    clock: C,
    config: Cia402Config,
    sdo: SdoClient,
    info: DeviceInfo,
    heartbeat: Option<HeartbeatConsumer>,
    cw: u16,
    targets: Targets,
    mode: Option<Mode>,
    fb: Feedback,
    got: [bool; 2],
    fault: Option<FaultCode>,
    lost: Option<String>,
    timed_out: bool,
    malformed: u64,
    stop: Option<StopSignal>,
    emergency: Option<NetworkEmergency>,
    /// On a network: its process image (set-points staged, the network
    /// cycles); none: the driver is its bus' SYNC producer.
    image: Option<ProcessImage>,
    /// The network cycle whose TPDOs were last checked.
    checked_cycle: u64,
    /// Cyclic synchronous position: the path to the goal.
    interp: Option<Interpolation>,
    /// The position set-point's rate limit, SI.
    rate_limit: f64,
}

impl<B: CanBus, C: Clock> fmt::Debug for Cia402Servo<B, C> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Cia402Servo")
            .field("name", &self.config.name)
            .field("node", &self.config.node_id)
            .field("statusword", &self.fb.sw)
            .field("mode", &self.mode)
            .field("fault", &self.fault)
            .field("lost", &self.lost)
            .field("emergency", &self.emergency)
            .finish_non_exhaustive()
    }
}

impl<B: CanBus> Cia402Servo<B, MonotonicClock> {
    /// Opens the drive on `bus`, timing with the host's monotonic clock.
    /// See [`Cia402Servo::open_with_clock`].
    ///
    /// # Errors
    /// As [`Cia402Servo::open_with_clock`].
    pub fn open(bus: B, config: Cia402Config) -> Result<Self, Cia402Error> {
        Self::open_with_clock(bus, config, MonotonicClock::new())
    }
}

impl<B: CanBus + Send + 'static, C: Clock> Cia402Servo<NodePort<B>, C> {
    /// Opens drive `config.node_id` of a shared `network` (its port
    /// watched for heartbeat loss at [`Cia402Config::heartbeat_timeout`])
    /// and arms the network's emergency stop: when another node of the
    /// network raises an emergency, this drive's next bus cycle sends
    /// quick stop, and until [`Servo::reset_fault`] the driver sends no
    /// controlword that would re-enable it ([`Servo::enable`] reports
    /// [`Cia402Error::EmergencyStop`]).
    ///
    /// # Errors
    /// [`Cia402Error::InvalidConfig`] when the node already has a port,
    /// else as [`Cia402Servo::open_with_clock`].
    pub fn open_on_network(
        network: &CanNetwork<B>,
        config: Cia402Config,
        clock: C,
    ) -> Result<Self, Cia402Error> {
        Self::open_on_network_with_eds(network, config, clock, None)
    }

    /// [`Cia402Servo::open_on_network`], checking the drive against its
    /// object dictionary `eds` (from its EDS or DCF) when one is given: see
    /// [`Cia402Servo::open_with_eds`].
    ///
    /// # Errors
    /// As [`Cia402Servo::open_on_network`] and
    /// [`Cia402Servo::open_with_eds`].
    pub fn open_on_network_with_eds(
        network: &CanNetwork<B>,
        config: Cia402Config,
        clock: C,
        eds: Option<&ObjectDictionary>,
    ) -> Result<Self, Cia402Error> {
        let options = NodeOptions {
            heartbeat_timeout: (!config.heartbeat_timeout.is_zero())
                .then_some(config.heartbeat_timeout),
        };
        let port = network
            .port(config.node_id, options)
            .map_err(|e: NodeTaken| Cia402Error::InvalidConfig {
                device: config.name.clone(),
                detail: e.to_string(),
            })?;
        let stop = port.stop_signal();
        let image = port.process_image();
        let n = u16::from(config.node_id.get());
        image.expect(&[0x180 + n, 0x280 + n], config.pdo_timeout);
        Self::open_inner(port, config, clock, Some((image, stop)), eds)
    }
}

fn le_u32(d: &[u8]) -> u32 {
    let mut b = [0u8; 4];
    let n = d.len().min(4);
    b[..n].copy_from_slice(&d[..n]);
    u32::from_le_bytes(b)
}

impl<B: CanBus, C: Clock> Cia402Servo<B, C> {
    /// Opens the drive on `bus`, stamping feedback and timing heartbeats
    /// with `clock`: checks 0x1000, reads 0x1008 (and the identity 0x1018
    /// where the drive has it), maps the PDOs, sets the heartbeat, selects
    /// profile position mode and starts the node; the drive is left
    /// switch on disabled, its target position at its actual position.
    ///
    /// # Errors
    /// [`Cia402Error::InvalidConfig`] for unusable limits or timeouts;
    /// [`Cia402Error::Sdo`] (aborts named), [`Cia402Error::NotADrive`],
    /// [`Cia402Error::ModeNotAccepted`], [`Cia402Error::Disconnected`],
    /// [`Cia402Error::NoPdo`] from the start-up exchanges.
    pub fn open_with_clock(bus: B, config: Cia402Config, clock: C) -> Result<Self, Cia402Error> {
        Self::open_inner(bus, config, clock, None, None)
    }

    /// [`Cia402Servo::open_with_clock`], checking the drive against its
    /// object dictionary `eds` (from its EDS or DCF; none: as
    /// [`Cia402Servo::open_with_clock`]). After the device-type check the
    /// driver compares what the node reports in 0x1000 and 0x1018:01/02
    /// with the EDS's `[DeviceInfo] VendorNumber` / `ProductNumber` and the
    /// default of 0x1000 ([`check_identity`]), then checks each PDO
    /// mapping it is about to write ([`RPDO1_MAP`] … [`TPDO2_MAP`]) against
    /// the EDS ([`check_pdo`]: the objects exist, are PDO-mappable, have
    /// the access and bit length mapped) before it writes any.
    ///
    /// # Errors
    /// As [`Cia402Servo::open_with_clock`]; [`Cia402Error::Identity`] when
    /// the node is not the device of its EDS, [`Cia402Error::EdsMapping`]
    /// when a mapping the driver needs does not fit it (both before any
    /// PDO is configured).
    pub fn open_with_eds(
        bus: B,
        config: Cia402Config,
        clock: C,
        eds: Option<&ObjectDictionary>,
    ) -> Result<Self, Cia402Error> {
        Self::open_inner(bus, config, clock, None, eds)
    }

    fn open_inner(
        bus: B,
        config: Cia402Config,
        clock: C,
        network: Option<(ProcessImage, StopSignal)>,
        eds: Option<&ObjectDictionary>,
    ) -> Result<Self, Cia402Error> {
        let l = config.limits;
        let invalid = |detail: String| Cia402Error::InvalidConfig {
            device: config.name.clone(),
            detail,
        };
        if !(l.position.min().is_finite() && l.position.max().is_finite()) {
            return Err(invalid(format!("travel {} must be finite", l.position)));
        }
        for (what, v) in [
            ("max_velocity", l.max_velocity),
            ("max_acceleration", l.max_acceleration),
            ("max_effort", l.max_effort),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(format!("{what} {v} must be positive")));
            }
        }
        if config.sdo_timeout.is_zero() {
            return Err(invalid("sdo_timeout must be non-zero".into()));
        }
        let sdo = SdoClient {
            node: config.node_id,
            timeout: config.sdo_timeout,
        };
        let info = DeviceInfo {
            name: config.name.clone(),
            class: DeviceClass::Servo,
            vendor: String::new(),
            model: String::new(),
            serial: None,
            firmware: None,
        };
        let mut d = Self {
            bus,
            clock,
            config,
            sdo,
            info,
            heartbeat: None,
            cw: Command::DisableVoltage.controlword(),
            targets: Targets::default(),
            mode: None,
            fb: Feedback::default(),
            got: [false; 2],
            fault: None,
            lost: None,
            timed_out: false,
            malformed: 0,
            stop: None,
            emergency: None,
            image: None,
            checked_cycle: 0,
            interp: None,
            rate_limit: l.max_velocity,
        };
        if let Some((image, stop)) = network {
            d.image = Some(image);
            d.stop = Some(stop);
        }
        // Whatever waits (the boot-up message) predates us.
        while d.receive(Duration::ZERO)?.is_some() {}
        let dt = le_u32(&d.upload(p402::DEVICE_TYPE, 0)?);
        if dt & 0xFFFF != p402::PROFILE_402 {
            return Err(Cia402Error::NotADrive {
                device: d.name(),
                device_type: dt,
            });
        }
        let name = d.upload(p402::DEVICE_NAME, 0)?;
        d.info.model = String::from_utf8_lossy(&name)
            .trim_end_matches('\0')
            .trim()
            .to_owned();
        let (vendor, product) = d.read_identity()?;
        let node = d.config.node_id;
        if let Some(eds) = eds {
            let read = NodeIdentity {
                device_type: Some(dt),
                vendor,
                product,
            };
            check_identity(eds, node, &read).map_err(|source| Cia402Error::Identity {
                device: d.name(),
                source: Box::new(source),
            })?;
        }
        let pdos = [
            (PdoKind::Rpdo, 1, &RPDO1_MAP[..]),
            (PdoKind::Rpdo, 2, &RPDO2_MAP[..]),
            (PdoKind::Tpdo, 1, &TPDO1_MAP[..]),
            (PdoKind::Tpdo, 2, &TPDO2_MAP[..]),
        ];
        let mut configs = Vec::with_capacity(pdos.len());
        for (kind, number, raw) in pdos {
            let mapping = PdoMapping::try_new(raw).map_err(|source| Cia402Error::Pdo {
                device: d.name(),
                source,
            })?;
            let pdo = PdoConfig {
                kind,
                number,
                cob_id: default_pdo_cob_id(kind, number, node),
                transmission: 1,
                mapping,
            };
            if let Some(eds) = eds {
                check_pdo(eds, &pdo).map_err(|source| Cia402Error::EdsMapping {
                    device: d.name(),
                    kind,
                    number,
                    source,
                })?;
            }
            configs.push(pdo);
        }
        for pdo in &configs {
            d.with_sdo(|bus, sdo, other| configure_pdo(bus, sdo, pdo, other))?;
        }
        let hb_ms = if d.config.heartbeat_timeout.is_zero() {
            0
        } else {
            u16::try_from((d.config.heartbeat_timeout / 2).as_millis())
                .unwrap_or(u16::MAX)
                .max(1)
        };
        d.download(p402::HEARTBEAT_PRODUCER, 0, &hb_ms.to_le_bytes())?;
        d.write_mode(Mode::ProfilePosition)?;
        let pos = le_u32(&d.upload(p402::POSITION_ACTUAL, 0)?) as i32;
        d.targets = Targets {
            position: pos,
            velocity: 0,
            torque: 0,
        };
        d.fb.position = pos;
        send_nmt(&mut d.bus, NmtCommand::Start, Some(node)).map_err(|e| {
            let e = BusIoError::new(e);
            d.bus_failed("NMT start", e)
        })?;
        if !d.config.heartbeat_timeout.is_zero() {
            d.heartbeat = Some(HeartbeatConsumer::new(
                node,
                d.config.heartbeat_timeout,
                d.clock.now(),
            ));
        }
        d.cycle()?;
        Ok(d)
    }

    /// The configuration.
    #[must_use]
    pub const fn config(&self) -> &Cia402Config {
        &self.config
    }

    /// The drive's power state in the last statusword.
    ///
    /// # Errors
    /// [`Cia402Error::Statusword`] for a statusword of no state.
    pub fn drive_state(&self) -> Result<State, Cia402Error> {
        self.fb
            .sw
            .state()
            .map_err(|source| Cia402Error::Statusword {
                device: self.name(),
                source,
            })
    }

    /// The last statusword.
    #[must_use]
    pub const fn statusword(&self) -> StatusWord {
        self.fb.sw
    }

    /// The mode of operation the driver last set.
    #[must_use]
    pub const fn mode(&self) -> Option<Mode> {
        self.mode
    }

    /// Frames from the drive that did not decode (TPDOs, EMCY, heartbeats).
    #[must_use]
    pub const fn malformed_frames(&self) -> u64 {
        self.malformed
    }

    /// The other node's emergency that quick-stopped this drive, until
    /// [`Servo::reset_fault`] acknowledges it.
    #[must_use]
    pub const fn emergency(&self) -> Option<NetworkEmergency> {
        self.emergency
    }

    /// Arms the emergency stop with `signal` (done by
    /// [`Cia402Servo::open_on_network`]).
    pub fn set_stop_signal(&mut self, signal: StopSignal) {
        self.stop = Some(signal);
    }

    /// Gives the bus back.
    #[must_use]
    pub fn into_inner(self) -> B {
        self.bus
    }

    fn name(&self) -> String {
        self.config.name.clone()
    }

    /// Reads 0x1018:01 ..= 04 into the device info; returns the vendor-ID
    /// and product code (none: the node aborted the read).
    fn read_identity(&mut self) -> Result<(Option<u32>, Option<u32>), Cia402Error> {
        let read = |d: &mut Self, sub| match d.upload(0x1018, sub) {
            Ok(v) => Ok(Some(le_u32(&v))),
            Err(Cia402Error::Sdo {
                source: SdoError::Abort { .. },
                ..
            }) => Ok(None),
            Err(e) => Err(e),
        };
        let vendor = read(self, 1)?;
        let product = read(self, 2)?;
        let revision = read(self, 3)?;
        let serial = read(self, 4)?;
        self.info.vendor = vendor.map_or_else(
            || "CANopen".to_owned(),
            |v| format!("CANopen vendor {v:#010X}"),
        );
        self.info.firmware = match (product, revision) {
            (None, None) => None,
            (p, r) => Some(format!(
                "product {:#010X}, revision {:#010X}",
                p.unwrap_or(0),
                r.unwrap_or(0)
            )),
        };
        self.info.serial = serial.map(|s| format!("{s:#010X}"));
        Ok((vendor, product))
    }

    // ----- link ---------------------------------------------------------

    fn lost_error(&self) -> Option<Cia402Error> {
        self.lost.as_ref().map(|why| Cia402Error::Disconnected {
            device: self.name(),
            why: why.clone(),
            source: None,
        })
    }

    fn ensure_link(&self) -> Result<(), Cia402Error> {
        self.lost_error().map_or(Ok(()), Err)
    }

    /// Classifies a transport error, latching a disconnect.
    fn bus_failed(&mut self, what: &'static str, e: BusIoError) -> Cia402Error {
        if e.kind() == ErrorKind::Disconnected {
            let why = format!("{what}: {e}");
            self.lost = Some(why.clone());
            Cia402Error::Disconnected {
                device: self.name(),
                why,
                source: Some(e),
            }
        } else {
            Cia402Error::Bus {
                device: self.name(),
                what,
                source: e,
            }
        }
    }

    fn send(&mut self, f: &CanFrame) -> Result<(), Cia402Error> {
        self.ensure_link()?;
        self.bus
            .send(f)
            .map_err(BusIoError::new)
            .map_err(|e| self.bus_failed("send", e))
    }

    fn receive(&mut self, timeout: Duration) -> Result<Option<ReceivedFrame>, Cia402Error> {
        self.bus
            .receive(timeout)
            .map_err(BusIoError::new)
            .map_err(|e| self.bus_failed("receive", e))
    }

    /// Handles what arrived before now (heartbeats, EMCY, stray PDOs).
    fn drain(&mut self) -> Result<(), Cia402Error> {
        while let Some(rf) = self.receive(Duration::ZERO)? {
            self.absorb(&rf);
        }
        Ok(())
    }

    fn absorb(&mut self, rf: &ReceivedFrame) {
        let node = self.config.node_id;
        let n = u32::from(node.get());
        let Some(id) = rf.frame.id() else {
            return;
        };
        if id.is_extended() {
            return;
        }
        let raw = id.as_raw();
        if raw == 0x180 + n || raw == 0x280 + n {
            let (k, map) = if raw == 0x180 + n {
                (0, &TPDO1_MAP[..])
            } else {
                (1, &TPDO2_MAP[..])
            };
            let values = PdoMapping::try_new(map).and_then(|m| m.unpack(rf.frame.data()));
            match values {
                Ok(v) if k == 0 && v.len() == 3 => {
                    self.fb.sw = StatusWord(v[0] as u16);
                    self.fb.position = sign_extend(v[1], 32) as i32;
                    self.fb.mode_display = sign_extend(v[2], 8) as i8;
                    self.got[0] = true;
                }
                Ok(v) if k == 1 && v.len() == 2 => {
                    self.fb.velocity = sign_extend(v[0], 32) as i32;
                    self.fb.torque = sign_extend(v[1], 16) as i16;
                    self.got[1] = true;
                }
                _ => self.malformed += 1,
            }
            return;
        }
        match classify(&rf.frame) {
            Ok(Message::Emcy { node: from, emcy }) if from == node && emcy.code != 0 => {
                self.fault = Some(FaultCode(u32::from(emcy.code)));
            }
            Ok(Message::Heartbeat { node: from, state }) if from == node => {
                if state == NmtState::BootUp {
                    self.lost = Some("the node rebooted (boot-up message)".into());
                } else if let Some(hb) = &mut self.heartbeat {
                    hb.observe(self.clock.now(), state);
                }
            }
            Err(_) if matches!(FunctionCode::split(raw as u16), Ok((_, Some(f))) if f == node) => {
                self.malformed += 1;
            }
            _ => {}
        }
    }

    fn check_heartbeat(&mut self) -> Result<(), Cia402Error> {
        let now = self.clock.now();
        if let Some(hb) = &self.heartbeat
            && hb.is_lost(now)
        {
            self.lost = Some(format!(
                "no heartbeat for {:?} (last at {}, timeout {:?})",
                now.saturating_since(hb.last()),
                hb.last(),
                hb.timeout
            ));
        }
        self.ensure_link()
    }

    // ----- SDO ----------------------------------------------------------

    fn with_sdo<T>(
        &mut self,
        f: impl FnOnce(&mut B, &SdoClient, &mut dyn FnMut(&ReceivedFrame)) -> Result<T, SdoError>,
    ) -> Result<T, Cia402Error> {
        self.ensure_link()?;
        // A stale SDO response must not be taken for this transfer's.
        self.drain()?;
        let mut stash = Vec::new();
        let sdo = self.sdo;
        let r = f(&mut self.bus, &sdo, &mut |rf| stash.push(*rf));
        for rf in &stash {
            self.absorb(rf);
        }
        r.map_err(|source| match source {
            SdoError::Bus { source, .. } if source.kind() == ErrorKind::Disconnected => {
                self.bus_failed("SDO", source)
            }
            source => Cia402Error::Sdo {
                device: self.name(),
                source,
            },
        })
    }

    fn upload(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, Cia402Error> {
        self.with_sdo(|bus, sdo, other| sdo.upload(bus, index, sub, other))
    }

    fn download(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), Cia402Error> {
        self.with_sdo(|bus, sdo, other| sdo.download(bus, index, sub, data, other))
    }

    fn write_mode(&mut self, mode: Mode) -> Result<(), Cia402Error> {
        self.download(p402::MODES_OF_OPERATION, 0, &mode.value().to_le_bytes())?;
        let shown = self
            .upload(p402::MODES_DISPLAY, 0)?
            .first()
            .map_or(0, |b| *b as i8);
        if shown != mode.value() {
            self.mode = None;
            return Err(Cia402Error::ModeNotAccepted {
                device: self.name(),
                wanted: mode,
                shown,
            });
        }
        self.mode = Some(mode);
        Ok(())
    }

    // ----- cycles -------------------------------------------------------

    /// The RPDOs of the current controlword and set-points, after the
    /// link, heartbeat and network-emergency checks.
    fn prepare(&mut self) -> Result<[CanFrame; 2], Cia402Error> {
        self.ensure_link()?;
        self.interpolate();
        self.drain()?;
        self.check_heartbeat()?;
        if let Some(e) = self.stop.as_mut().and_then(StopSignal::take)
            && self.emergency.is_none()
        {
            self.emergency = Some(e);
            self.cw = Command::QuickStop.controlword();
        }
        if self.emergency.is_some()
            && matches!(
                Command::decode(self.cw),
                Command::Shutdown | Command::SwitchOn | Command::EnableOperation
            )
        {
            // Interlock: nothing that leads back to operation enabled while
            // the emergency stands.
            self.cw = Command::QuickStop.controlword();
        }
        let node = self.config.node_id;
        let t = self.targets;
        let pdo_err = |d: &Self, source: CodecError| Cia402Error::Pdo {
            device: d.name(),
            source,
        };
        let r1 = PdoMapping::try_new(&RPDO1_MAP)
            .and_then(|m| m.pack(&[u64::from(self.cw), u64::from(t.position as u32)]))
            .map_err(|e| pdo_err(self, e))?;
        let r2 = PdoMapping::try_new(&RPDO2_MAP)
            .and_then(|m| m.pack(&[u64::from(t.velocity as u32), u64::from(t.torque as u16)]))
            .map_err(|e| pdo_err(self, e))?;
        let f1 = CanFrame::standard(default_pdo_cob_id(PdoKind::Rpdo, 1, node), &r1)
            .map_err(|e| pdo_err(self, e.into()))?;
        let f2 = CanFrame::standard(default_pdo_cob_id(PdoKind::Rpdo, 2, node), &r2)
            .map_err(|e| pdo_err(self, e.into()))?;
        Ok([f1, f2])
    }

    /// One bus cycle now: RPDOs, SYNC, TPDOs. On a network, a cycle of the
    /// whole network (one SYNC for every node), with this drive's
    /// set-points staged first.
    fn cycle(&mut self) -> Result<(), Cia402Error> {
        let frames = self.prepare()?;
        self.got = [false; 2];
        if let Some(image) = self.image.clone() {
            image.stage(&frames);
            if let Err(e) = image.cycle() {
                return Err(self.bus_failed("network cycle", e));
            }
            self.drain()?;
            self.check_heartbeat()?;
            return self.check_image(&image, true);
        }
        for f in &frames {
            self.send(f)?;
        }
        self.send(&sync_frame())?;
        let deadline = Instant::now() + self.config.pdo_timeout;
        while self.got != [true; 2] {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.receive(left)? {
                Some(rf) => self.absorb(&rf),
                None => break,
            }
        }
        // An EMCY or heartbeat sent with the TPDOs.
        self.drain()?;
        self.check_heartbeat()?;
        if self.got != [true; 2] {
            self.timed_out = true;
            return Err(Cia402Error::NoPdo {
                device: self.name(),
                timeout: self.config.pdo_timeout,
            });
        }
        self.timed_out = false;
        self.fb.stamp = self.clock.now();
        Ok(())
    }

    /// Cyclic synchronous position: moves the set-point towards the goal
    /// by at most the rate limit times the time since the last move
    /// (capped at one [`Cia402Config::cycle`]).
    fn interpolate(&mut self) {
        if self.mode != Some(Mode::CyclicSyncPosition) {
            return;
        }
        let Some(ip) = &mut self.interp else {
            return;
        };
        let now = self.clock.now();
        let dt = now.saturating_since(ip.last).min(self.config.cycle);
        ip.last = now;
        let step = self.rate_limit * dt.as_secs_f64();
        let next = ip.setpoint + (ip.goal - ip.setpoint).clamp(-step, step);
        if let Ok(c) = self.config.position.to_counts(next, 32) {
            ip.setpoint = next;
            self.targets.position = c as i32;
        }
    }

    /// The position set-point's rate limit (cyclic synchronous position).
    #[must_use]
    pub const fn position_rate_limit(&self) -> f64 {
        self.rate_limit
    }

    /// Sets the rate limit of the cyclic synchronous position set-point
    /// stream, rad/s (or m/s).
    ///
    /// # Errors
    /// [`Cia402Error::NonFinite`] for NaN or infinity,
    /// [`Cia402Error::OutOfRange`] when not positive or above the joint's
    /// `max_velocity`; the limit is unchanged then.
    pub fn set_position_rate_limit(&mut self, rate: f64) -> Result<(), Cia402Error> {
        const WHAT: &str = "position rate limit";
        self.finite(WHAT, rate)?;
        let max = self.config.limits.max_velocity;
        if !(rate > 0.0 && rate <= max) {
            return Err(Cia402Error::OutOfRange {
                device: self.name(),
                what: WHAT,
                value: rate,
                bounds: Bounds::try_new(0.0, max).unwrap_or(Bounds::ZERO),
            });
        }
        self.rate_limit = rate;
        Ok(())
    }

    /// The bus I/O of a steady-state HAL call (reading the state, a
    /// cyclic set-point). Alone on its bus the driver runs a cycle; on a
    /// network it stages its RPDOs for the network's next cycle and reads
    /// the TPDOs of the last one (no SYNC of its own).
    fn io(&mut self) -> Result<(), Cia402Error> {
        let Some(image) = self.image.clone() else {
            return self.cycle();
        };
        let frames = self.prepare()?;
        image.stage(&frames);
        self.check_image(&image, false)
    }

    /// After the network's last cycle: its failure, or this drive's TPDOs
    /// missing from it.
    fn check_image(&mut self, image: &ProcessImage, fresh: bool) -> Result<(), Cia402Error> {
        if let Some(e) = image.cycle_error() {
            return Err(self.bus_failed("network cycle", BusIoError::new(e)));
        }
        let n = image.cycles();
        if fresh || n != self.checked_cycle {
            self.checked_cycle = n;
            self.timed_out = !image.tpdos_complete();
            if !self.timed_out {
                self.fb.stamp = image.cycle_stamp();
            }
        }
        if self.timed_out {
            return Err(Cia402Error::NoPdo {
                device: self.name(),
                timeout: self.config.pdo_timeout,
            });
        }
        Ok(())
    }

    fn state_now(&self) -> Result<State, Cia402Error> {
        self.drive_state()
    }

    /// The latched fault, or the fault the statusword shows.
    fn check_fault(&mut self) -> Result<(), Cia402Error> {
        if self.fault.is_none()
            && matches!(self.state_now()?, State::Fault | State::FaultReactionActive)
        {
            let code = self
                .upload(p402::ERROR_CODE, 0)
                .map(|v| le_u32(&v) & 0xFFFF)
                .unwrap_or(0);
            self.fault = Some(FaultCode(code));
        }
        match self.fault {
            Some(code) => Err(Cia402Error::Fault {
                device: self.name(),
                code,
            }),
            None => Ok(()),
        }
    }

    /// Link and latched fault, before any I/O.
    fn precheck(&self) -> Result<(), Cia402Error> {
        self.ensure_link()?;
        match self.fault {
            Some(code) => Err(Cia402Error::Fault {
                device: self.name(),
                code,
            }),
            None => Ok(()),
        }
    }

    fn finite(&self, what: &'static str, value: f64) -> Result<(), Cia402Error> {
        if value.is_finite() {
            Ok(())
        } else {
            Err(Cia402Error::NonFinite {
                device: self.name(),
                what,
                value,
            })
        }
    }

    fn within(&self, what: &'static str, value: f64, bounds: Bounds) -> Result<(), Cia402Error> {
        if bounds.contains(value) {
            Ok(())
        } else {
            Err(Cia402Error::OutOfRange {
                device: self.name(),
                what,
                value,
                bounds,
            })
        }
    }

    fn scale_err(&self, what: &'static str) -> impl FnOnce(ScaleError) -> Cia402Error + use<B, C> {
        let device = self.name();
        move |source| Cia402Error::Scale {
            device,
            what,
            source,
        }
    }

    fn require_enabled(&self, what: &'static str) -> Result<(), Cia402Error> {
        let state = self.state_now()?;
        if state == State::OperationEnabled {
            Ok(())
        } else {
            Err(Cia402Error::NotEnabled {
                device: self.name(),
                what,
                state,
            })
        }
    }

    /// Selects `mode` (the drive holds its position until the mode's
    /// set-point reaches it at the next SYNC).
    fn select_mode(&mut self, mode: Mode) -> Result<(), Cia402Error> {
        if self.mode == Some(mode) {
            return Ok(());
        }
        self.write_mode(mode)
    }

    /// Runs cycles with the current controlword until `done` holds.
    fn cycle_until(
        &mut self,
        wanted: State,
        mut next_cw: impl FnMut(State) -> Option<u16>,
    ) -> Result<(), Cia402Error> {
        for _ in 0..MAX_CYCLES {
            let s = self.state_now()?;
            match next_cw(s) {
                None => return Ok(()),
                Some(cw) => self.cw = cw,
            }
            self.cycle()?;
            self.check_fault()?;
            if wanted == State::OperationEnabled {
                self.check_emergency()?;
            }
        }
        let state = self.state_now()?;
        if next_cw(state).is_none() {
            return Ok(());
        }
        Err(Cia402Error::StateMachine {
            device: self.name(),
            wanted,
            state,
        })
    }

    fn check_emergency(&self) -> Result<(), Cia402Error> {
        match self.emergency {
            Some(emergency) => Err(Cia402Error::EmergencyStop {
                device: self.name(),
                emergency,
            }),
            None => Ok(()),
        }
    }

    /// A cyclic synchronous position goal (checked, converted): entering
    /// the mode the set-point starts at the actual position.
    fn command_csp(&mut self, position: f64) -> Result<(), Cia402Error> {
        if self.mode != Some(Mode::CyclicSyncPosition) || self.interp.is_none() {
            let here = self.config.position.to_si(i64::from(self.fb.position));
            self.targets.position = self.fb.position;
            self.interp = Some(Interpolation {
                goal: here,
                setpoint: here,
                last: self.clock.now(),
            });
            self.select_mode(Mode::CyclicSyncPosition)?;
        }
        if let Some(ip) = &mut self.interp {
            ip.goal = position;
        }
        self.cw = CW_ENABLED;
        self.after_command("position")
    }

    fn after_command(&mut self, what: &'static str) -> Result<(), Cia402Error> {
        self.io()?;
        self.check_fault()?;
        self.require_enabled(what)
    }
}

impl<B: CanBus, C: Clock> ErrorType for Cia402Servo<B, C> {
    type Error = Cia402Error;
}

impl<B: CanBus, C: Clock> Device for Cia402Servo<B, C> {
    fn info(&self) -> DeviceInfo {
        self.info.clone()
    }

    fn health(&mut self) -> Health {
        if self.lost.is_some() {
            Health::Disconnected
        } else if let Some(code) = self.fault {
            Health::Fault(code)
        } else if let Some(e) = self.emergency {
            Health::Degraded(format!("quick-stopped by the emergency of {e}"))
        } else if self.timed_out {
            Health::Degraded("TPDOs missing after SYNC".into())
        } else {
            Health::Ok
        }
    }
}

impl<B: CanBus, C: Clock> Servo for Cia402Servo<B, C> {
    fn limits(&self) -> JointLimits {
        self.config.limits
    }

    fn enable(&mut self) -> Result<(), Cia402Error> {
        self.precheck()?;
        self.check_emergency()?;
        self.cycle()?;
        self.check_fault()?;
        if self.state_now()? == State::OperationEnabled {
            return Ok(());
        }
        // Hold here: target position = actual, nothing else commanded.
        self.cw &= !(p402::CW_NEW_SETPOINT | p402::CW_FAULT_RESET);
        self.interp = None;
        self.targets.position = self.fb.position;
        self.targets.velocity = 0;
        self.targets.torque = 0;
        self.select_mode(Mode::ProfilePosition)?;
        self.cycle_until(State::OperationEnabled, |s| {
            command_towards_enabled(s)
                .ok()
                .flatten()
                .map(Command::controlword)
                .or(if s == State::OperationEnabled {
                    None
                } else {
                    Some(CW_ENABLED)
                })
        })
    }

    fn disable(&mut self) -> Result<(), Cia402Error> {
        self.ensure_link()?;
        let off = Command::DisableVoltage.controlword();
        self.cw = off;
        self.cycle()?;
        self.cycle_until(State::SwitchOnDisabled, |s| match s {
            State::SwitchOnDisabled | State::Fault | State::NotReadyToSwitchOn => None,
            _ => Some(off),
        })
        .or_else(|e| match e {
            // Disabling a faulted drive: it is off already.
            Cia402Error::Fault { .. } => Ok(()),
            e => Err(e),
        })
    }

    fn is_enabled(&mut self) -> Result<bool, Cia402Error> {
        self.precheck()?;
        self.io()?;
        self.check_fault()?;
        Ok(self.state_now()? == State::OperationEnabled)
    }

    fn reset_fault(&mut self) -> Result<(), Cia402Error> {
        self.ensure_link()?;
        // Bit 7 low first, so the reset is an edge.
        self.cw = Command::DisableVoltage.controlword();
        self.cycle()?;
        if matches!(self.state_now()?, State::Fault | State::FaultReactionActive) {
            self.cw = Command::FaultReset.controlword();
            self.cycle()?;
            self.cw = Command::DisableVoltage.controlword();
            self.cycle()?;
        }
        if matches!(self.state_now()?, State::Fault | State::FaultReactionActive) {
            let code = self
                .upload(p402::ERROR_CODE, 0)
                .map(|v| FaultCode(le_u32(&v) & 0xFFFF))
                .ok()
                .or(self.fault)
                .unwrap_or(FaultCode(0));
            self.fault = Some(code);
            return Err(Cia402Error::Fault {
                device: self.name(),
                code,
            });
        }
        self.fault = None;
        self.emergency = None;
        Ok(())
    }

    fn quick_stop(&mut self) -> Result<(), Cia402Error> {
        self.ensure_link()?;
        self.cw = Command::QuickStop.controlword();
        self.cycle()
    }

    fn state(&mut self) -> Result<JointState, Cia402Error> {
        self.precheck()?;
        self.io()?;
        self.check_fault()?;
        Ok(JointState {
            stamp: self.fb.stamp,
            position: self.config.position.to_si(i64::from(self.fb.position)),
            velocity: self.config.velocity.rate_to_si(i64::from(self.fb.velocity)),
            effort: self.config.torque.to_si(i64::from(self.fb.torque)),
        })
    }
}

impl<B: CanBus, C: Clock> ServoPosition for Cia402Servo<B, C> {
    fn command_position(&mut self, position: f64) -> Result<(), Cia402Error> {
        const WHAT: &str = "position";
        self.precheck()?;
        self.finite(WHAT, position)?;
        self.within(WHAT, position, self.config.limits.position)?;
        let counts = self
            .config
            .position
            .to_counts(position, 32)
            .map_err(self.scale_err(WHAT))?;
        self.require_enabled(WHAT)?;
        if self.config.position_mode == PositionMode::CyclicSync {
            return self.command_csp(position);
        }
        self.select_mode(Mode::ProfilePosition)?;
        self.targets.position = counts as i32;
        self.cw = CW_ENABLED | p402::CW_NEW_SETPOINT | p402::CW_CHANGE_IMMEDIATELY;
        let mut acked = false;
        for _ in 0..MAX_CYCLES {
            self.cycle()?;
            self.check_fault()?;
            if self.state_now()? != State::OperationEnabled {
                break;
            }
            if self.fb.sw.has(p402::SW_SETPOINT_ACK) {
                acked = true;
                break;
            }
        }
        self.cw = CW_ENABLED;
        self.after_command(WHAT)?;
        if acked {
            Ok(())
        } else {
            Err(Cia402Error::SetpointNotAcknowledged {
                device: self.name(),
                cycles: MAX_CYCLES,
            })
        }
    }
}

impl<B: CanBus, C: Clock> ServoVelocity for Cia402Servo<B, C> {
    fn command_velocity(&mut self, velocity: f64) -> Result<(), Cia402Error> {
        const WHAT: &str = "velocity";
        self.precheck()?;
        self.finite(WHAT, velocity)?;
        let m = self.config.limits.max_velocity;
        self.within(
            WHAT,
            velocity,
            Bounds::try_new(-m, m).unwrap_or(Bounds::ZERO),
        )?;
        let counts = self
            .config
            .velocity
            .rate_to_counts(velocity, 32)
            .map_err(self.scale_err(WHAT))? as i32;
        self.require_enabled(WHAT)?;
        self.select_mode(match self.config.velocity_mode {
            VelocityMode::Profile => Mode::ProfileVelocity,
            VelocityMode::CyclicSync => Mode::CyclicSyncVelocity,
        })?;
        self.targets.velocity = counts;
        self.cw = CW_ENABLED;
        self.after_command(WHAT)
    }
}

impl<B: CanBus, C: Clock> ServoTorque for Cia402Servo<B, C> {
    fn command_effort(&mut self, effort: f64) -> Result<(), Cia402Error> {
        const WHAT: &str = "effort";
        self.precheck()?;
        self.finite(WHAT, effort)?;
        let m = self.config.limits.max_effort;
        self.within(WHAT, effort, Bounds::try_new(-m, m).unwrap_or(Bounds::ZERO))?;
        let counts = self
            .config
            .torque
            .to_counts(effort, 16)
            .map_err(self.scale_err(WHAT))? as i16;
        self.require_enabled(WHAT)?;
        self.select_mode(Mode::CyclicSyncTorque)?;
        self.targets.torque = counts;
        self.cw = CW_ENABLED;
        self.after_command(WHAT)
    }
}
