//! The iceoryx2 contract between the cell daemon and its clients
//! (controllers, `hotcell status`, Python subscribers).
//!
//! Every device stream is a publish/subscribe service named
//! `hotcell/<cell>/<device>/<stream>` ([`service_name`]). Every message is a
//! `#[repr(C)]` struct with no implicit padding that starts with
//! `version: u32` and `size: u32` (the struct's size in bytes); a receiver
//! refuses a message whose version or size differs from its own
//! ([`Message::check`]), so a layout change is caught, not misread. The
//! layouts, service names and service settings are documented in
//! `runtime/README.md`. A service's settings ([`open_service`]) follow
//! who writes it ([`Flow`]): a daemon's state stream has one writer and
//! history 1, a request to the daemon any number of writers and history 0;
//! a Python subscriber must request the same settings.

use core::fmt::Debug;

use hotcell_hal::ErrorKind;
use hotcell_hal::Timestamp;
use hotcell_hal::servo::JointState;
use iceoryx2::node::{Node, NodeBuilder, NodeCreationFailure};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::{SignalHandlingMode, ZeroCopySend};
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::ipc;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use iceoryx2::service::service_name::{ServiceName, ServiceNameError};

/// Most joints an arm message carries.
pub const MAX_JOINTS: usize = 8;
/// Most steered wheels a cobot message carries.
pub const MAX_WHEELS: usize = 6;
/// Bytes of the safety-state text (UTF-8, NUL-padded).
pub const SAFETY_TEXT_LEN: usize = 160;
/// Bytes of the `error` of a [`SafetyStateMsg`].
pub const SAFETY_ERROR_LEN: usize = 192;

/// Service setting: publishers of a [`Flow::State`] service (the daemon
/// alone).
pub const STATE_MAX_PUBLISHERS: usize = 1;
/// Service setting: publishers of a [`Flow::Request`] service.
pub const REQUEST_MAX_PUBLISHERS: usize = 4;
/// Service setting: subscribers per service.
pub const MAX_SUBSCRIBERS: usize = 8;
/// Service setting: nodes per service.
pub const MAX_NODES: usize = 32;
/// Service setting: samples a subscriber buffers at most (oldest dropped
/// first); a [`Sub`] buffers this many, a [`Ipc::newest`] reader
/// [`NEWEST_BUFFER`].
pub const SUBSCRIBER_BUFFER: usize = 8;
/// Samples a newest-only reader ([`Ipc::newest`]) buffers.
pub const NEWEST_BUFFER: usize = 1;
/// Service setting: samples of a [`Flow::State`] service delivered to a
/// late-joining subscriber.
pub const STATE_HISTORY: usize = 1;
/// Service setting: samples of a [`Flow::Request`] service delivered to a
/// late-joining subscriber.
pub const REQUEST_HISTORY: usize = 0;

/// Who writes a service, which decides two of its settings
/// ([`Flow::max_publishers`], [`Flow::history`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Flow {
    /// A stream the daemon publishes (states, samples, statistics, the
    /// safety state): one writer, so the newest message is the one sample
    /// a one-deep subscriber holds ([`Ipc::newest`]); history 1, so a
    /// subscriber that joins late still gets the newest. A second daemon
    /// on the same cell name cannot publish (its publisher is refused).
    State,
    /// A request to the daemon (commands, heartbeats, tares, grabs, cycle
    /// completions, E-stops, test controls): any client may write; history
    /// 0, so a daemon that starts (or restarts) never acts on a request
    /// sent before it was there.
    Request,
}

impl Flow {
    /// The service's max publishers.
    #[must_use]
    pub const fn max_publishers(self) -> usize {
        match self {
            Self::State => STATE_MAX_PUBLISHERS,
            Self::Request => REQUEST_MAX_PUBLISHERS,
        }
    }

    /// The service's history size.
    #[must_use]
    pub const fn history(self) -> usize {
        match self {
            Self::State => STATE_HISTORY,
            Self::Request => REQUEST_HISTORY,
        }
    }
}

/// An IPC failure.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum IpcError {
    /// A service name is not valid.
    #[error("service name `{name}` is not valid")]
    Name {
        /// The name.
        name: String,
        /// Why.
        #[source]
        source: ServiceNameError,
    },
    /// A name part is empty or contains `/`.
    #[error("service name part `{0}` must be non-empty and contain no `/`")]
    NamePart(String),
    /// The iceoryx2 node could not be created.
    #[error("creating the iceoryx2 node")]
    Node(#[source] NodeCreationFailure),
    /// A service could not be opened or created (settings or type differ?).
    #[error("opening service `{name}`")]
    Service {
        /// The service.
        name: String,
        /// Why.
        #[source]
        source: PublishSubscribeOpenOrCreateError,
    },
    /// A publisher could not be created.
    #[error("creating a publisher on `{name}`")]
    Publisher {
        /// The service.
        name: String,
        /// Why.
        #[source]
        source: PublisherCreateError,
    },
    /// A state service already has its one writer ([`Flow::State`]):
    /// another daemon serves this cell name.
    #[error(
        "`{name}` already has its one publisher: another daemon serves this cell (stop it, or give this one another `--name`)"
    )]
    SecondWriter {
        /// The service.
        name: String,
    },
    /// A subscriber could not be created.
    #[error("creating a subscriber on `{name}`")]
    Subscriber {
        /// The service.
        name: String,
        /// Why.
        #[source]
        source: SubscriberCreateError,
    },
    /// No sample could be loaned.
    #[error("loaning a sample on `{name}`")]
    Loan {
        /// The service.
        name: String,
        /// Why.
        #[source]
        source: LoanError,
    },
    /// A sample could not be sent.
    #[error("sending on `{name}`")]
    Send {
        /// The service.
        name: String,
        /// Why.
        #[source]
        source: SendError,
    },
    /// Receiving failed.
    #[error("receiving on `{name}`")]
    Receive {
        /// The service.
        name: String,
        /// Why.
        #[source]
        source: ReceiveError,
    },
    /// An image is larger than the service's samples.
    #[error("an image of {len} bytes does not fit `{name}` (at most {capacity})")]
    TooLarge {
        /// The service.
        name: String,
        /// Bytes given.
        len: usize,
        /// Bytes a sample holds.
        capacity: usize,
    },
    /// A message's version or size is not this build's.
    #[error(
        "message on `{name}` has version {version} and size {size}; expected version {expected_version} and size {expected_size}"
    )]
    Contract {
        /// The service.
        name: String,
        /// Version received.
        version: u32,
        /// Size received.
        size: u32,
        /// Version expected.
        expected_version: u32,
        /// Size expected.
        expected_size: u32,
    },
}

impl hotcell_hal::Error for IpcError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Contract { .. } => ErrorKind::Protocol,
            Self::Receive { .. } | Self::Send { .. } => ErrorKind::Disconnected,
            Self::Loan { .. } => ErrorKind::Busy,
            Self::TooLarge { .. } => ErrorKind::OutOfRange,
            Self::SecondWriter { .. } => ErrorKind::Busy,
            _ => ErrorKind::Other,
        }
    }
}

/// `hotcell/<cell>/<device>/<stream>`.
///
/// # Errors
/// [`IpcError::NamePart`] for an empty part or one containing `/`.
pub fn service_name(cell: &str, device: &str, stream: &str) -> Result<String, IpcError> {
    for part in [cell, device, stream] {
        if part.is_empty() || part.contains('/') {
            return Err(IpcError::NamePart(part.to_owned()));
        }
    }
    Ok(format!("hotcell/{cell}/{device}/{stream}"))
}

/// A versioned message of the contract.
pub trait Message: Debug + Copy + ZeroCopySend + bytemuck::Pod + 'static {
    /// The layout version.
    const VERSION: u32;

    /// The iceoryx2 type name (also the recording's schema name).
    const TYPE_NAME: &'static str;

    /// The layout, one `offset name: type` line per field (the
    /// recording's schema text).
    const LAYOUT: &'static str;

    /// Who writes its services.
    const FLOW: Flow;

    /// The `version` field.
    fn version(&self) -> u32;

    /// The `size` field.
    fn size(&self) -> u32;

    /// This build's size of the message.
    #[must_use]
    fn expected_size() -> u32 {
        // Every message is a few hundred bytes.
        u32::try_from(size_of::<Self>()).unwrap_or(u32::MAX)
    }

    /// Whether the message has this build's version and size.
    ///
    /// # Errors
    /// [`IpcError::Contract`] naming `service` otherwise.
    fn check(&self, service: &str) -> Result<(), IpcError> {
        if self.version() == Self::VERSION && self.size() == Self::expected_size() {
            Ok(())
        } else {
            Err(IpcError::Contract {
                name: service.to_owned(),
                version: self.version(),
                size: self.size(),
                expected_version: Self::VERSION,
                expected_size: Self::expected_size(),
            })
        }
    }
}

macro_rules! message {
    ($flow:ident $t:ty, $v:expr, $name:literal, $layout:literal) => {
        impl Message for $t {
            const VERSION: u32 = $v;
            const TYPE_NAME: &'static str = $name;
            const LAYOUT: &'static str = $layout;
            const FLOW: Flow = Flow::$flow;
            fn version(&self) -> u32 {
                self.version
            }
            fn size(&self) -> u32 {
                self.size
            }
        }
    };
}

fn header<T: Message>() -> (u32, u32) {
    (T::VERSION, T::expected_size())
}

/// A force/torque sample (`<sensor>/wrench`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::ForceSample")]
pub struct ForceSampleMsg {
    /// Layout version (2).
    pub version: u32,
    /// `size_of::<ForceSampleMsg>()` (104).
    pub size: u32,
    /// The daemon cycle that published it.
    pub cycle: u64,
    /// When the sample was taken, ns on the cell clock.
    pub stamp_ns: u64,
    /// The sensor's sample counter.
    pub sequence: u64,
    /// `[fx, fy, fz, tx, ty, tz]`, N and N·m, sensor frame, bias removed.
    pub wrench: [f64; 6],
    /// 1 when a gauge saturated (the wrench is then a lower bound).
    pub saturated: u32,
    /// [`COMMAND_APPLIED`] or [`COMMAND_FAILED`]: the outcome of the tare
    /// `tare_sequence`.
    pub tare_error: u32,
    /// The sequence of the last tare request of the armed controller the
    /// daemon did (0: none yet); the sample that acknowledges it is the
    /// first taken after the tare.
    pub tare_sequence: u64,
    /// The controller that sent tare `tare_sequence` (0: none yet): a
    /// client takes the sample as its acknowledgement only when both match
    /// (as [`PanTiltStateMsg`]).
    pub tare_controller_id: u64,
}
message!(
    State ForceSampleMsg,
    2,
    "hotcell::ForceSample",
    "0 version: u32\n4 size: u32\n8 cycle: u64\n16 stamp_ns: u64\n24 sequence: u64\n32 wrench: [f64; 6]\n80 saturated: u32\n84 tare_error: u32\n88 tare_sequence: u64\n96 tare_controller_id: u64\n"
);

impl ForceSampleMsg {
    /// A message for `sample`, published at `cycle`.
    #[must_use]
    #[inline]
    pub fn new(cycle: u64, sample: &hotcell_hal::force::WrenchSample) -> Self {
        let (version, size) = header::<Self>();
        let v = sample.wrench.to_vector6();
        Self {
            version,
            size,
            cycle,
            stamp_ns: sample.stamp.as_nanos(),
            sequence: sample.sequence,
            wrench: [v[0], v[1], v[2], v[3], v[4], v[5]],
            saturated: u32::from(sample.saturated),
            tare_error: COMMAND_APPLIED,
            tare_sequence: 0,
            tare_controller_id: 0,
        }
    }

    /// The message acknowledging the tare `(controller_id, sequence)` =
    /// `tare` with `tare_error` ([`COMMAND_APPLIED`], [`COMMAND_FAILED`]).
    #[must_use]
    pub const fn with_tare(mut self, tare: (u64, u64), tare_error: u32) -> Self {
        (self.tare_controller_id, self.tare_sequence) = tare;
        self.tare_error = tare_error;
        self
    }
}

/// A controller's request to tare a force sensor (`<sensor>/tare`): the
/// daemon tares the device itself (the simulated sensor noiselessly, as in
/// process) in the cycle it receives the request, re-reads it and
/// publishes the tared sample of that cycle acknowledging the request
/// ([`ForceSampleMsg::tare_controller_id`] and
/// [`ForceSampleMsg::tare_sequence`] = its `controller_id` and `sequence`,
/// kept in every later sample; a tare the device failed is acknowledged
/// with [`ForceSampleMsg::tare_error`] = [`COMMAND_FAILED`] by the next
/// sample). Honoured from the armed controller only.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::ForceTare")]
pub struct ForceTareMsg {
    /// Layout version (1).
    pub version: u32,
    /// `size_of::<ForceTareMsg>()` (24).
    pub size: u32,
    /// The controller instance (as in its heartbeat).
    pub controller_id: u64,
    /// Increments per request.
    pub sequence: u64,
}
message!(
    Request ForceTareMsg,
    1,
    "hotcell::ForceTare",
    "0 version: u32\n4 size: u32\n8 controller_id: u64\n16 sequence: u64\n"
);

impl ForceTareMsg {
    /// Request `sequence` of `controller_id`.
    #[must_use]
    pub fn new(controller_id: u64, sequence: u64) -> Self {
        let (version, size) = header::<Self>();
        Self {
            version,
            size,
            controller_id,
            sequence,
        }
    }
}

/// Ground truth of an arm's tool pose in a simulated cell
/// (`<arm>/sim_tool_pose`, published every cycle by `hotcell run
/// --sim-control` only): what the simulator knows and no sensor measures,
/// for tests that score a run against the truth (the teleautonomy cut's
/// path figures) from another process.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::SimToolPose")]
pub struct SimToolPoseMsg {
    /// Layout version (1).
    pub version: u32,
    /// `size_of::<SimToolPoseMsg>()` (80).
    pub size: u32,
    /// The daemon cycle that published it.
    pub cycle: u64,
    /// The cell clock at the cycle's sensing, ns.
    pub stamp_ns: u64,
    /// `world_from_tool` translation, m.
    pub translation: [f64; 3],
    /// `world_from_tool` rotation, unit quaternion `[i, j, k, w]`.
    pub rotation: [f64; 4],
}
message!(
    State SimToolPoseMsg,
    1,
    "hotcell::SimToolPose",
    "0 version: u32\n4 size: u32\n8 cycle: u64\n16 stamp_ns: u64\n24 translation: [f64; 3]\n48 rotation: [f64; 4]\n"
);

impl SimToolPoseMsg {
    /// The pose `[x, y, z]`, `[i, j, k, w]` at `cycle`, cell clock
    /// `stamp_ns`.
    #[must_use]
    pub fn new(cycle: u64, stamp_ns: u64, translation: [f64; 3], rotation: [f64; 4]) -> Self {
        let (version, size) = header::<Self>();
        Self {
            version,
            size,
            cycle,
            stamp_ns,
            translation,
            rotation,
        }
    }
}

/// An arm's tool pose (`<arm>/tool_pose`), published with every joint
/// states message of a real or simulated cell: the forward kinematics of
/// the measured joint positions through the cell config's model
/// (`world_from_base`, DH chain, `flange_from_tool`) — what the daemon
/// measures, unlike [`SimToolPoseMsg`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::ToolPose")]
pub struct ToolPoseMsg {
    /// Layout version (1).
    pub version: u32,
    /// `size_of::<ToolPoseMsg>()` (80).
    pub size: u32,
    /// The daemon cycle that published it (that of its joint states).
    pub cycle: u64,
    /// When the joint states were measured, ns on the cell clock.
    pub stamp_ns: u64,
    /// `world_from_tool` translation, m.
    pub translation: [f64; 3],
    /// `world_from_tool` rotation, unit quaternion `[i, j, k, w]`.
    pub rotation: [f64; 4],
}
message!(
    State ToolPoseMsg,
    1,
    "hotcell::ToolPose",
    "0 version: u32\n4 size: u32\n8 cycle: u64\n16 stamp_ns: u64\n24 translation: [f64; 3]\n48 rotation: [f64; 4]\n"
);

impl ToolPoseMsg {
    /// The pose `[x, y, z]`, `[i, j, k, w]` at `cycle`, of joints
    /// measured at `stamp_ns`.
    #[must_use]
    pub fn new(cycle: u64, stamp_ns: u64, translation: [f64; 3], rotation: [f64; 4]) -> Self {
        let (version, size) = header::<Self>();
        Self {
            version,
            size,
            cycle,
            stamp_ns,
            translation,
            rotation,
        }
    }
}

/// An arm's joint states (`<arm>/joint_states`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::JointStates")]
pub struct JointStatesMsg {
    /// Layout version (1).
    pub version: u32,
    /// `size_of::<JointStatesMsg>()` (224).
    pub size: u32,
    /// The daemon cycle that published it.
    pub cycle: u64,
    /// When the states were measured, ns on the cell clock.
    pub stamp_ns: u64,
    /// Joints used (≤ [`MAX_JOINTS`]), from the base.
    pub count: u32,
    /// Zero.
    pub reserved: u32,
    /// Positions, rad or m.
    pub position: [f64; MAX_JOINTS],
    /// Velocities, rad/s or m/s.
    pub velocity: [f64; MAX_JOINTS],
    /// Efforts, N·m or N.
    pub effort: [f64; MAX_JOINTS],
}
message!(
    State JointStatesMsg,
    1,
    "hotcell::JointStates",
    "0 version: u32\n4 size: u32\n8 cycle: u64\n16 stamp_ns: u64\n24 count: u32\n28 reserved: u32\n32 position: [f64; 8]\n96 velocity: [f64; 8]\n160 effort: [f64; 8]\n"
);

impl JointStatesMsg {
    /// A message for `states` (the first [`MAX_JOINTS`]), published at
    /// `cycle`; the stamp is the first joint's.
    #[must_use]
    #[inline]
    pub fn new(cycle: u64, states: &[JointState]) -> Self {
        let (version, size) = header::<Self>();
        let mut m = Self {
            version,
            size,
            cycle,
            stamp_ns: states.first().map_or(0, |s| s.stamp.as_nanos()),
            count: 0,
            reserved: 0,
            position: [0.0; MAX_JOINTS],
            velocity: [0.0; MAX_JOINTS],
            effort: [0.0; MAX_JOINTS],
        };
        for (i, s) in states.iter().take(MAX_JOINTS).enumerate() {
            m.position[i] = s.position;
            m.velocity[i] = s.velocity;
            m.effort[i] = s.effort;
            m.count += 1;
        }
        m
    }

    /// The states back, into `out` (as many as both hold); returns how
    /// many were written.
    #[inline]
    pub fn write_states(&self, out: &mut [JointState]) -> usize {
        let n = (self.count as usize).min(MAX_JOINTS).min(out.len());
        let stamp = Timestamp::from_nanos(self.stamp_ns);
        for (i, o) in out.iter_mut().take(n).enumerate() {
            *o = JointState {
                stamp,
                position: self.position[i],
                velocity: self.velocity[i],
                effort: self.effort[i],
            };
        }
        n
    }
}

/// The cobot's wheel and cylinder states (`cobot/wheel_states`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::WheelStates")]
pub struct WheelStatesMsg {
    /// Layout version (1).
    pub version: u32,
    /// `size_of::<WheelStatesMsg>()` (144).
    pub size: u32,
    /// The daemon cycle that published it.
    pub cycle: u64,
    /// When measured, ns on the cell clock.
    pub stamp_ns: u64,
    /// Wheels used (≤ [`MAX_WHEELS`]).
    pub count: u32,
    /// Zero.
    pub reserved: u32,
    /// Steering angles φ, rad.
    pub angle: [f64; MAX_WHEELS],
    /// Steering rates, rad/s.
    pub rate: [f64; MAX_WHEELS],
    /// The cylinder's accumulated angle, rad.
    pub cylinder_angle: f64,
    /// The cylinder's angular velocity ω, rad/s.
    pub cylinder_velocity: f64,
}
message!(
    State WheelStatesMsg,
    1,
    "hotcell::WheelStates",
    "0 version: u32\n4 size: u32\n8 cycle: u64\n16 stamp_ns: u64\n24 count: u32\n28 reserved: u32\n32 angle: [f64; 6]\n80 rate: [f64; 6]\n128 cylinder_angle: f64\n136 cylinder_velocity: f64\n"
);

impl WheelStatesMsg {
    /// An empty message (no wheels) published at `cycle`.
    #[must_use]
    pub fn empty(cycle: u64) -> Self {
        let (version, size) = header::<Self>();
        Self {
            version,
            size,
            cycle,
            stamp_ns: 0,
            count: 0,
            reserved: 0,
            angle: [0.0; MAX_WHEELS],
            rate: [0.0; MAX_WHEELS],
            cylinder_angle: 0.0,
            cylinder_velocity: 0.0,
        }
    }
}

/// Arm command mode: no command (hold).
pub const ARM_MODE_NONE: u32 = 0;
/// Arm command mode: joint velocities, rad/s or m/s.
pub const ARM_MODE_VELOCITY: u32 = 1;
/// Arm command mode: joint positions, rad or m.
pub const ARM_MODE_POSITION: u32 = 2;

/// An arm command (`<arm>/command`), applied clamped to the configured
/// limits; ignored unless the cell is armed.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::ArmCommand")]
pub struct ArmCommandMsg {
    /// Layout version (1).
    pub version: u32,
    /// `size_of::<ArmCommandMsg>()` (96).
    pub size: u32,
    /// The controller instance sending it (as in its heartbeat).
    pub controller_id: u64,
    /// Increments per command.
    pub sequence: u64,
    /// [`ARM_MODE_NONE`], [`ARM_MODE_VELOCITY`] or [`ARM_MODE_POSITION`].
    pub mode: u32,
    /// Joints given (must equal the arm's).
    pub count: u32,
    /// Targets per joint, from the base.
    pub values: [f64; MAX_JOINTS],
}
message!(
    Request ArmCommandMsg,
    1,
    "hotcell::ArmCommand",
    "0 version: u32\n4 size: u32\n8 controller_id: u64\n16 sequence: u64\n24 mode: u32\n28 count: u32\n32 values: [f64; 8]\n"
);

impl ArmCommandMsg {
    /// A command of `mode` for `values` (the first [`MAX_JOINTS`]).
    #[must_use]
    #[inline]
    pub fn new(controller_id: u64, sequence: u64, mode: u32, values: &[f64]) -> Self {
        let (version, size) = header::<Self>();
        let mut v = [0.0; MAX_JOINTS];
        let n = values.len().min(MAX_JOINTS);
        v[..n].copy_from_slice(&values[..n]);
        Self {
            version,
            size,
            controller_id,
            sequence,
            mode,
            count: u32::try_from(n).unwrap_or(0),
            values: v,
        }
    }

    /// The targets given.
    #[must_use]
    #[inline]
    pub fn values(&self) -> &[f64] {
        &self.values[..(self.count as usize).min(MAX_JOINTS)]
    }
}

/// A cobot command (`cobot/command`): steering angles and cylinder speed.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::CobotCommand")]
pub struct CobotCommandMsg {
    /// Layout version (1).
    pub version: u32,
    /// `size_of::<CobotCommandMsg>()` (88).
    pub size: u32,
    /// The controller instance sending it.
    pub controller_id: u64,
    /// Increments per command.
    pub sequence: u64,
    /// Wheels given (must equal the cobot's).
    pub count: u32,
    /// Zero.
    pub reserved: u32,
    /// Steering angles φ, rad.
    pub angle: [f64; MAX_WHEELS],
    /// Cylinder angular velocity ω, rad/s.
    pub cylinder_velocity: f64,
}
message!(
    Request CobotCommandMsg,
    1,
    "hotcell::CobotCommand",
    "0 version: u32\n4 size: u32\n8 controller_id: u64\n16 sequence: u64\n24 count: u32\n28 reserved: u32\n32 angle: [f64; 6]\n80 cylinder_velocity: f64\n"
);

/// A controller's heartbeat (`controller/heartbeat`), every cycle.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::Heartbeat")]
pub struct HeartbeatMsg {
    /// Layout version (1).
    pub version: u32,
    /// `size_of::<HeartbeatMsg>()` (32).
    pub size: u32,
    /// The controller instance (unique per process start).
    pub controller_id: u64,
    /// Increments per heartbeat.
    pub sequence: u64,
    /// `0`, or the safe-state epoch (from the safety state) to arm from.
    pub arm_epoch: u32,
    /// Zero.
    pub reserved: u32,
}
message!(
    Request HeartbeatMsg,
    1,
    "hotcell::Heartbeat",
    "0 version: u32\n4 size: u32\n8 controller_id: u64\n16 sequence: u64\n24 arm_epoch: u32\n28 reserved: u32\n"
);

impl HeartbeatMsg {
    /// A heartbeat.
    #[must_use]
    pub fn new(controller_id: u64, sequence: u64, arm_epoch: u32) -> Self {
        let (version, size) = header::<Self>();
        Self {
            version,
            size,
            controller_id,
            sequence,
            arm_epoch,
            reserved: 0,
        }
    }
}

/// A controller's "done with cycle k" (`controller/cycle_done`), lockstep
/// mode only (`hotcell run --lockstep`): sent after the controller has read
/// the samples of `cycle` and published its commands for it. The daemon
/// steps the simulated cell past `cycle` only when the armed controller
/// has sent this (or the lockstep timeout passed).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::CycleDone")]
pub struct CycleDoneMsg {
    /// Layout version (1).
    pub version: u32,
    /// `size_of::<CycleDoneMsg>()` (24).
    pub size: u32,
    /// The controller instance (as in its heartbeat).
    pub controller_id: u64,
    /// The daemon cycle whose commands are all published.
    pub cycle: u64,
}
message!(
    Request CycleDoneMsg,
    1,
    "hotcell::CycleDone",
    "0 version: u32\n4 size: u32\n8 controller_id: u64\n16 cycle: u64\n"
);

impl CycleDoneMsg {
    /// Cycle `cycle` done by `controller_id`.
    #[must_use]
    pub fn new(controller_id: u64, cycle: u64) -> Self {
        let (version, size) = header::<Self>();
        Self {
            version,
            size,
            controller_id,
            cycle,
        }
    }
}

/// [`EStopMsg::op`]: engage the E-stop.
pub const ESTOP_ENGAGE: u32 = 1;
/// [`EStopMsg::op`]: release the E-stop (the controller must re-arm).
pub const ESTOP_RESET: u32 = 2;

/// An operator-console E-stop request (`daemon/estop`, `hotcell estop
/// [--reset]`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::EStop")]
pub struct EStopMsg {
    /// Layout version (1).
    pub version: u32,
    /// `size_of::<EStopMsg>()` (24).
    pub size: u32,
    /// Increments per request of the sender.
    pub sequence: u64,
    /// [`ESTOP_ENGAGE`] or [`ESTOP_RESET`].
    pub op: u32,
    /// Zero.
    pub reserved: u32,
}
message!(
    Request EStopMsg,
    1,
    "hotcell::EStop",
    "0 version: u32\n4 size: u32\n8 sequence: u64\n16 op: u32\n20 reserved: u32\n"
);

impl EStopMsg {
    /// A request.
    #[must_use]
    pub fn new(sequence: u64, op: u32) -> Self {
        let (version, size) = header::<Self>();
        Self {
            version,
            size,
            sequence,
            op,
            reserved: 0,
        }
    }
}

/// [`LoopStatsMsg::mode`]: the free-running loop (`hotcell run`): the
/// distribution is each tick's lateness behind its absolute deadline,
/// `misses` the ticks skipped because their deadline had passed.
pub const LOOP_FREE_RUNNING: u32 = 1;
/// [`LoopStatsMsg::mode`]: the lockstep loop (`hotcell run --lockstep`):
/// the cell clock waits for the controller, so nothing is late; the
/// distribution is, per cycle an armed controller was waited for, the wall
/// time from the cycle's go (its safety state published) to the
/// controller's `cycle_done`; `misses` the cycles it did not answer within
/// `--lockstep-timeout` (the loop then went on in real time).
pub const LOOP_LOCKSTEP: u32 = 2;

/// The daemon loop's statistics (`daemon/loop_stats`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::LoopStats")]
pub struct LoopStatsMsg {
    /// Layout version (2).
    pub version: u32,
    /// `size_of::<LoopStatsMsg>()` (80).
    pub size: u32,
    /// The cycle it was published at.
    pub cycle: u64,
    /// The loop period, ns.
    pub period_ns: u64,
    /// Ticks (cycles) recorded.
    pub samples: u64,
    /// Median, ns (lateness or controller wait, by `mode`).
    pub p50_ns: u64,
    /// 99th percentile, ns.
    pub p99_ns: u64,
    /// 99.9th percentile, ns.
    pub p999_ns: u64,
    /// Largest, ns.
    pub max_ns: u64,
    /// Ticks missed (free-running) or lockstep timeouts.
    pub misses: u64,
    /// [`LOOP_FREE_RUNNING`] or [`LOOP_LOCKSTEP`]: what the distribution
    /// measures.
    pub mode: u32,
    /// Zero.
    pub reserved: u32,
}
message!(
    State LoopStatsMsg,
    2,
    "hotcell::LoopStats",
    "0 version: u32\n4 size: u32\n8 cycle: u64\n16 period_ns: u64\n24 samples: u64\n32 p50_ns: u64\n40 p99_ns: u64\n48 p999_ns: u64\n56 max_ns: u64\n64 misses: u64\n72 mode: u32\n76 reserved: u32\n"
);

impl LoopStatsMsg {
    /// A message for `summary` of the free-running loop
    /// ([`LOOP_FREE_RUNNING`]).
    #[must_use]
    pub fn new(cycle: u64, period_ns: u64, s: &crate::stats::LatencySummary) -> Self {
        let (version, size) = header::<Self>();
        Self {
            version,
            size,
            cycle,
            period_ns,
            samples: s.samples,
            p50_ns: s.p50,
            p99_ns: s.p99,
            p999_ns: s.p999,
            max_ns: s.max,
            misses: s.misses,
            mode: LOOP_FREE_RUNNING,
            reserved: 0,
        }
    }

    /// The same, measuring what `mode` says ([`LOOP_LOCKSTEP`]: the
    /// controller's wait per cycle).
    #[must_use]
    pub const fn with_mode(mut self, mode: u32) -> Self {
        self.mode = mode;
        self
    }
}

/// [`DaemonInfoMsg::backends`]: some of the cell's devices are simulated.
pub const BACKENDS_SIM: u32 = 1;
/// [`DaemonInfoMsg::backends`]: some of the cell's devices are real.
pub const BACKENDS_REAL: u32 = 2;
/// [`DaemonInfoMsg::flags`]: the daemon honours `daemon/sim_control`
/// (`hotcell run --sim-control`).
pub const INFO_SIM_CONTROL: u32 = 1;

/// The daemon's run facts (`daemon/info`), published once at start: a
/// client joining later gets it as the service's history (the daemon
/// hands it to late subscribers as it does every stream's newest message).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::DaemonInfo")]
pub struct DaemonInfoMsg {
    /// Layout version (1).
    pub version: u32,
    /// `size_of::<DaemonInfoMsg>()` (40).
    pub size: u32,
    /// The simulated cell's seed the daemon runs with (the config's, or
    /// `hotcell run --seed`).
    pub seed: u64,
    /// The loop period, ns.
    pub period_ns: u64,
    /// [`LOOP_FREE_RUNNING`] or [`LOOP_LOCKSTEP`].
    pub mode: u32,
    /// [`BACKENDS_SIM`] and/or [`BACKENDS_REAL`] (a mixed cell has both).
    pub backends: u32,
    /// [`INFO_SIM_CONTROL`], or 0.
    pub flags: u32,
    /// The daemon's process id.
    pub pid: u32,
}
message!(
    State DaemonInfoMsg,
    1,
    "hotcell::DaemonInfo",
    "0 version: u32\n4 size: u32\n8 seed: u64\n16 period_ns: u64\n24 mode: u32\n28 backends: u32\n32 flags: u32\n36 pid: u32\n"
);

impl DaemonInfoMsg {
    /// The facts of a run: `seed`, `period_ns`, `mode`
    /// ([`LOOP_FREE_RUNNING`], [`LOOP_LOCKSTEP`]), `backends`
    /// ([`BACKENDS_SIM`] | [`BACKENDS_REAL`]), `flags`
    /// ([`INFO_SIM_CONTROL`]), this process's id.
    #[must_use]
    pub fn new(seed: u64, period_ns: u64, mode: u32, backends: u32, flags: u32) -> Self {
        let (version, size) = header::<Self>();
        Self {
            version,
            size,
            seed,
            period_ns,
            mode,
            backends,
            flags,
            pid: std::process::id(),
        }
    }

    /// Whether the daemon runs in lockstep with its controller.
    #[must_use]
    pub const fn lockstep(&self) -> bool {
        self.mode == LOOP_LOCKSTEP
    }

    /// The facts as one line: `seed 1, 1000 Hz (period 1000000 ns),
    /// lockstep, simulated backends, sim-control, pid 42, layout v1`.
    #[must_use]
    pub fn describe(&self) -> String {
        let backends = match (
            self.backends & BACKENDS_SIM != 0,
            self.backends & BACKENDS_REAL != 0,
        ) {
            (true, true) => "mixed (simulated and real) backends",
            (false, true) => "real backends",
            (true, false) => "simulated backends",
            (false, false) => "no backends",
        };
        format!(
            "seed {}, {:.0} Hz (period {} ns), {}, {backends}{}, pid {}, layout v{}",
            self.seed,
            1e9 / self.period_ns.max(1) as f64,
            self.period_ns,
            if self.lockstep() {
                "lockstep"
            } else {
                "free-running"
            },
            if self.flags & INFO_SIM_CONTROL != 0 {
                ", sim-control"
            } else {
                ""
            },
            self.pid,
            self.version
        )
    }
}

/// Safety state: safe.
pub const SAFETY_SAFE: u32 = 0;
/// Safety state: armed (a controller is in charge).
pub const SAFETY_ARMED: u32 = 1;
/// Safety state: arming: a controller armed the cell and its drives are
/// being enabled (nothing is commanded yet; [`SAFETY_ARMED`] follows once
/// every drive is enabled, the safe state if one fails).
pub const SAFETY_ARMING: u32 = 2;

/// The safety state (`daemon/safety`), every cycle.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::SafetyState")]
pub struct SafetyStateMsg {
    /// Layout version (2).
    pub version: u32,
    /// `size_of::<SafetyStateMsg>()` (400).
    pub size: u32,
    /// The cycle it was published at.
    pub cycle: u64,
    /// [`SAFETY_SAFE`], [`SAFETY_ARMING`] or [`SAFETY_ARMED`].
    pub state: u32,
    /// The latched reason's code ([`crate::supervisor::SafeReason`]), 0
    /// while armed.
    pub reason: u32,
    /// The cycle the safe state was entered (or the cell armed).
    pub since_cycle: u64,
    /// The epoch a controller echoes in its heartbeat to arm.
    pub epoch: u32,
    /// Zero.
    pub reserved: u32,
    /// The controller in charge (armed) or the last one seen (0: none).
    pub controller_id: u64,
    /// The reason's text, UTF-8, NUL-padded.
    pub text: [u8; SAFETY_TEXT_LEN],
    /// While safe: the text of the error(s) that tripped the cell (the
    /// devices' own, `` `device`: error ``, `; `-separated), UTF-8,
    /// NUL-padded, cut at [`SAFETY_ERROR_LEN`] bytes; empty for a trip
    /// without a device error (heartbeat, E-stop, shutdown) and while
    /// armed.
    pub error: [u8; SAFETY_ERROR_LEN],
}
message!(
    State SafetyStateMsg,
    2,
    "hotcell::SafetyState",
    "0 version: u32\n4 size: u32\n8 cycle: u64\n16 state: u32\n20 reason: u32\n24 since_cycle: u64\n32 epoch: u32\n36 reserved: u32\n40 controller_id: u64\n48 text: [u8; 160]\n208 error: [u8; 192]\n"
);

/// `src` into a NUL-padded field, cut at a character boundary to fit.
fn fixed_text<const N: usize>(src: &str) -> [u8; N] {
    let mut t = [0u8; N];
    let mut n = src.len().min(N);
    while !src.is_char_boundary(n) {
        n -= 1;
    }
    t[..n].copy_from_slice(&src.as_bytes()[..n]);
    t
}

/// A NUL-padded field's text, up to the first NUL (invalid UTF-8 is
/// replaced).
fn field_text(field: &[u8]) -> String {
    let end = field.iter().position(|b| *b == 0).unwrap_or(field.len());
    String::from_utf8_lossy(&field[..end]).into_owned()
}

impl SafetyStateMsg {
    /// A message; `text` is cut at a character boundary to fit.
    #[must_use]
    pub fn new(
        cycle: u64,
        state: u32,
        reason: u32,
        since_cycle: u64,
        epoch: u32,
        controller_id: u64,
        text: &str,
    ) -> Self {
        let (version, size) = header::<Self>();
        Self {
            version,
            size,
            cycle,
            state,
            reason,
            since_cycle,
            epoch,
            reserved: 0,
            controller_id,
            text: fixed_text(text),
            error: [0; SAFETY_ERROR_LEN],
        }
    }

    /// The same with the error text `error` (cut at a character boundary
    /// to fit [`SAFETY_ERROR_LEN`] bytes).
    #[must_use]
    pub fn with_error(mut self, error: &str) -> Self {
        self.error = fixed_text(error);
        self
    }

    /// The text, up to the first NUL (invalid UTF-8 is replaced).
    #[must_use]
    pub fn text(&self) -> String {
        field_text(&self.text)
    }

    /// The error text, up to the first NUL (invalid UTF-8 is replaced);
    /// empty when there is none.
    #[must_use]
    pub fn error(&self) -> String {
        field_text(&self.error)
    }
}

/// Sim-control operation: inject a fault into the named device.
pub const CONTROL_INJECT_FAULT: u32 = 1;
/// Sim-control operation: the simulated operator pushes the cobot handle
/// with `wrench` (base frame) until told otherwise.
pub const CONTROL_OPERATOR_PUSH: u32 = 2;
/// Sim-control operation: the simulated operator lets go of the handle.
pub const CONTROL_OPERATOR_IDLE: u32 = 3;
/// [`SimControlMsg::op`]: press the simulated E-stop input `device`
/// (`hotcell run --estop-input NAME`).
pub const CONTROL_ESTOP_PRESS: u32 = 4;
/// [`SimControlMsg::op`]: release the simulated E-stop input `device`.
pub const CONTROL_ESTOP_RELEASE: u32 = 5;
/// [`SimControlMsg::op`]: kill the driver task of `device` (its next job
/// panics on its thread).
pub const CONTROL_DRIVER_KILL: u32 = 6;
/// [`SimControlMsg::op`]: hang the driver task of `device` (its next job
/// never returns).
pub const CONTROL_DRIVER_HANG: u32 = 7;

/// Injected fault: the device vanishes (`ErrorKind::Disconnected`).
pub const FAULT_DISCONNECT: u32 = 1;
/// Injected fault: the device stops answering (`ErrorKind::Timeout`).
pub const FAULT_TIMEOUT: u32 = 2;
/// Injected fault: the reading or mechanism freezes.
pub const FAULT_STUCK: u32 = 3;
/// Injected fault: readings become NaN.
pub const FAULT_NAN: u32 = 4;
/// Injected fault: the device latches a fault with `code`.
pub const FAULT_DEVICE: u32 = 5;

/// Bytes of a device name in a control message (UTF-8, NUL-padded).
pub const DEVICE_NAME_LEN: usize = 64;

/// A simulation/test control request (`daemon/sim_control`), honoured only
/// by a daemon started with `--sim-control` on a simulated cell: injects a
/// fault from the simulator's fault table (a dead driver, a cut sensor
/// stream) or sets the simulated operator's push. Never on a real cell.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::SimControl")]
pub struct SimControlMsg {
    /// Layout version (1).
    pub version: u32,
    /// `size_of::<SimControlMsg>()` (144).
    pub size: u32,
    /// Increments per request.
    pub sequence: u64,
    /// [`CONTROL_INJECT_FAULT`], [`CONTROL_OPERATOR_PUSH`] or
    /// [`CONTROL_OPERATOR_IDLE`].
    pub op: u32,
    /// For [`CONTROL_INJECT_FAULT`]: [`FAULT_DISCONNECT`] …
    /// [`FAULT_DEVICE`].
    pub fault: u32,
    /// The device fault code for [`FAULT_DEVICE`].
    pub code: u32,
    /// Zero.
    pub reserved: u32,
    /// For [`CONTROL_OPERATOR_PUSH`]: `[fx, fy, fz, tx, ty, tz]`, N and
    /// N·m, base frame.
    pub wrench: [f64; 6],
    /// For [`CONTROL_INJECT_FAULT`]: the device's config name, UTF-8,
    /// NUL-padded.
    pub device: [u8; DEVICE_NAME_LEN],
}
message!(
    Request SimControlMsg,
    1,
    "hotcell::SimControl",
    "0 version: u32\n4 size: u32\n8 sequence: u64\n16 op: u32\n20 fault: u32\n24 code: u32\n28 reserved: u32\n32 wrench: [f64; 6]\n80 device: [u8; 64]\n"
);

impl SimControlMsg {
    /// A request; `device` is cut at a character boundary to fit.
    #[must_use]
    pub fn new(
        sequence: u64,
        op: u32,
        device: &str,
        fault: u32,
        code: u32,
        wrench: [f64; 6],
    ) -> Self {
        let (version, size) = header::<Self>();
        let mut d = [0u8; DEVICE_NAME_LEN];
        let mut n = device.len().min(DEVICE_NAME_LEN);
        while !device.is_char_boundary(n) {
            n -= 1;
        }
        d[..n].copy_from_slice(&device.as_bytes()[..n]);
        Self {
            version,
            size,
            sequence,
            op,
            fault,
            code,
            reserved: 0,
            wrench,
            device: d,
        }
    }

    /// The device name, up to the first NUL (invalid UTF-8 is replaced).
    #[must_use]
    pub fn device(&self) -> String {
        let end = self
            .device
            .iter()
            .position(|b| *b == 0)
            .unwrap_or(DEVICE_NAME_LEN);
        String::from_utf8_lossy(&self.device[..end]).into_owned()
    }
}

/// [`PanTiltCommandMsg::op`]: move to the absolute angles `pan`, `tilt`.
pub const PANTILT_MOVE_TO: u32 = 1;
/// [`PanTiltCommandMsg::op`]: move by `pan`, `tilt` from the current
/// target.
pub const PANTILT_MOVE_BY: u32 = 2;
/// [`PanTiltCommandMsg::op`]: stop both axes.
pub const PANTILT_HALT: u32 = 3;

/// [`PanTiltStateMsg::command_error`] and friends: the command was applied.
pub const COMMAND_APPLIED: u32 = 0;
/// The command was refused by the device (out of range, not finite) or
/// the device failed it.
pub const COMMAND_FAILED: u32 = 1;

/// A pan/tilt unit's state (`<unit>/state`), published every cycle and
/// again, at once, after the daemon applied a command of the armed
/// controller (then `command_sequence` is that command's).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::PanTiltState")]
pub struct PanTiltStateMsg {
    /// Layout version (2).
    pub version: u32,
    /// `size_of::<PanTiltStateMsg>()` (80).
    pub size: u32,
    /// The daemon cycle that published it.
    pub cycle: u64,
    /// When measured, ns on the cell clock.
    pub stamp_ns: u64,
    /// Pan angle, rad.
    pub pan: f64,
    /// Tilt angle, rad.
    pub tilt: f64,
    /// Pan rate, rad/s.
    pub pan_rate: f64,
    /// Tilt rate, rad/s.
    pub tilt_rate: f64,
    /// 1 when the unit has reached its last target and stopped.
    pub settled: u32,
    /// [`COMMAND_APPLIED`] or [`COMMAND_FAILED`]: the outcome of the
    /// command `command_sequence`.
    pub command_error: u32,
    /// The sequence of the last command of the armed controller the
    /// daemon took (0: none yet).
    pub command_sequence: u64,
    /// The controller that sent command `command_sequence` (0: none yet):
    /// a client takes the state as its acknowledgement only when both
    /// match (a restarted controller, a new id, never takes its
    /// predecessor's).
    pub command_controller_id: u64,
}
message!(
    State PanTiltStateMsg,
    2,
    "hotcell::PanTiltState",
    "0 version: u32\n4 size: u32\n8 cycle: u64\n16 stamp_ns: u64\n24 pan: f64\n32 tilt: f64\n40 pan_rate: f64\n48 tilt_rate: f64\n56 settled: u32\n60 command_error: u32\n64 command_sequence: u64\n72 command_controller_id: u64\n"
);

impl PanTiltStateMsg {
    /// A message for `state`, published at `cycle`, acknowledging the
    /// command `(controller_id, sequence)` = `command` with
    /// `command_error`.
    #[must_use]
    pub fn new(
        cycle: u64,
        state: &hotcell_hal::pantilt::PanTiltState,
        command: (u64, u64),
        command_error: u32,
    ) -> Self {
        let (command_controller_id, command_sequence) = command;
        let (version, size) = header::<Self>();
        Self {
            version,
            size,
            cycle,
            stamp_ns: state.stamp.as_nanos(),
            pan: state.position.pan,
            tilt: state.position.tilt,
            pan_rate: state.velocity.pan,
            tilt_rate: state.velocity.tilt,
            settled: u32::from(state.settled),
            command_error,
            command_sequence,
            command_controller_id,
        }
    }
}

/// A controller's pan/tilt command (`<unit>/command`): applied by the daemon
/// in the cycle it arrives (through the limit decorator), from the armed
/// controller only; the daemon then publishes the unit's state with
/// `command_sequence` = `sequence`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::PanTiltCommand")]
pub struct PanTiltCommandMsg {
    /// Layout version (1).
    pub version: u32,
    /// `size_of::<PanTiltCommandMsg>()` (48).
    pub size: u32,
    /// The controller instance (as in its heartbeat).
    pub controller_id: u64,
    /// Increments per command.
    pub sequence: u64,
    /// [`PANTILT_MOVE_TO`], [`PANTILT_MOVE_BY`] or [`PANTILT_HALT`].
    pub op: u32,
    /// Zero.
    pub reserved: u32,
    /// Pan target or delta, rad.
    pub pan: f64,
    /// Tilt target or delta, rad.
    pub tilt: f64,
}
message!(
    Request PanTiltCommandMsg,
    1,
    "hotcell::PanTiltCommand",
    "0 version: u32\n4 size: u32\n8 controller_id: u64\n16 sequence: u64\n24 op: u32\n28 reserved: u32\n32 pan: f64\n40 tilt: f64\n"
);

impl PanTiltCommandMsg {
    /// Command `sequence` of `controller_id`.
    #[must_use]
    pub fn new(controller_id: u64, sequence: u64, op: u32, pan: f64, tilt: f64) -> Self {
        let (version, size) = header::<Self>();
        Self {
            version,
            size,
            controller_id,
            sequence,
            op,
            reserved: 0,
            pan,
            tilt,
        }
    }
}

/// A projector's state (`<projector>/state`), published every cycle and
/// again after the daemon applied a command of the armed controller.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::ProjectorState")]
pub struct ProjectorStateMsg {
    /// Layout version (2).
    pub version: u32,
    /// `size_of::<ProjectorStateMsg>()` (48).
    pub size: u32,
    /// The daemon cycle that published it.
    pub cycle: u64,
    /// The cell clock at publishing, ns.
    pub stamp_ns: u64,
    /// 1 when the beam is on.
    pub enabled: u32,
    /// [`COMMAND_APPLIED`] or [`COMMAND_FAILED`] for `command_sequence`.
    pub command_error: u32,
    /// The sequence of the last command of the armed controller taken.
    pub command_sequence: u64,
    /// The controller that sent it (as [`PanTiltStateMsg`]).
    pub command_controller_id: u64,
}
message!(
    State ProjectorStateMsg,
    2,
    "hotcell::ProjectorState",
    "0 version: u32\n4 size: u32\n8 cycle: u64\n16 stamp_ns: u64\n24 enabled: u32\n28 command_error: u32\n32 command_sequence: u64\n40 command_controller_id: u64\n"
);

impl ProjectorStateMsg {
    /// The state at `cycle`, `stamp_ns`, acknowledging the command
    /// `(controller_id, sequence)` = `command` with `command_error`.
    #[must_use]
    pub fn new(
        cycle: u64,
        stamp_ns: u64,
        enabled: bool,
        command: (u64, u64),
        command_error: u32,
    ) -> Self {
        let (version, size) = header::<Self>();
        Self {
            version,
            size,
            cycle,
            stamp_ns,
            enabled: u32::from(enabled),
            command_error,
            command_sequence: command.1,
            command_controller_id: command.0,
        }
    }
}

/// A controller's projector command (`<projector>/command`): switches the
/// beam in the cycle it arrives, from the armed controller only (the safe
/// state switches it off).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::ProjectorCommand")]
pub struct ProjectorCommandMsg {
    /// Layout version (1).
    pub version: u32,
    /// `size_of::<ProjectorCommandMsg>()` (32).
    pub size: u32,
    /// The controller instance (as in its heartbeat).
    pub controller_id: u64,
    /// Increments per command.
    pub sequence: u64,
    /// 1: beam on, 0: off.
    pub enabled: u32,
    /// Zero.
    pub reserved: u32,
}
message!(
    Request ProjectorCommandMsg,
    1,
    "hotcell::ProjectorCommand",
    "0 version: u32\n4 size: u32\n8 controller_id: u64\n16 sequence: u64\n24 enabled: u32\n28 reserved: u32\n"
);

impl ProjectorCommandMsg {
    /// Command `sequence` of `controller_id`.
    #[must_use]
    pub fn new(controller_id: u64, sequence: u64, enabled: bool) -> Self {
        let (version, size) = header::<Self>();
        Self {
            version,
            size,
            controller_id,
            sequence,
            enabled: u32::from(enabled),
            reserved: 0,
        }
    }
}

/// A controller's request for one image (`<camera>/grab`): the daemon
/// captures a frame in the cycle it arrives (after that cycle's pan/tilt
/// and projector commands) and publishes it on `<camera>/image` with
/// `grab_sequence` = `sequence`. From the armed controller only.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("hotcell::CameraGrab")]
pub struct CameraGrabMsg {
    /// Layout version (1).
    pub version: u32,
    /// `size_of::<CameraGrabMsg>()` (24).
    pub size: u32,
    /// The controller instance (as in its heartbeat).
    pub controller_id: u64,
    /// Increments per request.
    pub sequence: u64,
}
message!(
    Request CameraGrabMsg,
    1,
    "hotcell::CameraGrab",
    "0 version: u32\n4 size: u32\n8 controller_id: u64\n16 sequence: u64\n"
);

impl CameraGrabMsg {
    /// Request `sequence` of `controller_id`.
    #[must_use]
    pub fn new(controller_id: u64, sequence: u64) -> Self {
        let (version, size) = header::<Self>();
        Self {
            version,
            size,
            controller_id,
            sequence,
        }
    }
}

/// Largest image payload, bytes: 1280 × 960 at 16 bit (the largest
/// configured camera, Mono16).
pub const IMAGE_CAPACITY: usize = 1280 * 960 * 2;
/// Image service setting: subscribers.
pub const IMAGE_MAX_SUBSCRIBERS: usize = 4;
/// Image service setting: samples a subscriber buffers.
pub const IMAGE_SUBSCRIBER_BUFFER: usize = 2;

/// The header of an image (`<camera>/image`): the iceoryx2 *user header*
/// of a `[u8]` sample of `data_len` (≤ [`IMAGE_CAPACITY`]) bytes, the
/// frame's rows, `stride` bytes apart. The daemon writes the frame into
/// the loaned shared-memory sample and sends it; subscribers read it in
/// place. A failed grab is published with `error` = [`COMMAND_FAILED`]
/// and no bytes.
#[repr(C)]
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[type_name("hotcell::ImageHeader")]
pub struct ImageHeaderMsg {
    /// Layout version (1).
    pub version: u32,
    /// `size_of::<ImageHeaderMsg>()` (80).
    pub size: u32,
    /// The daemon cycle that published it.
    pub cycle: u64,
    /// When the exposure ended, ns on the cell clock.
    pub stamp_ns: u64,
    /// The camera's frame sequence number.
    pub sequence: u64,
    /// The grab request answered ([`CameraGrabMsg::sequence`]).
    pub grab_sequence: u64,
    /// The controller that asked.
    pub controller_id: u64,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Bytes from one row to the next.
    pub stride: u32,
    /// The V4L2 FourCC of the pixel format (`GREY`: Mono8, `Y16 `:
    /// Mono16 little-endian).
    pub fourcc: [u8; 4],
    /// Exposure time, ns.
    pub exposure_ns: u64,
    /// Bytes of the frame (the sample's length).
    pub data_len: u32,
    /// [`COMMAND_APPLIED`], or [`COMMAND_FAILED`] when the grab failed.
    pub error: u32,
}
message!(
    State ImageHeaderMsg,
    1,
    "hotcell::ImageHeader",
    "0 version: u32\n4 size: u32\n8 cycle: u64\n16 stamp_ns: u64\n24 sequence: u64\n32 grab_sequence: u64\n40 controller_id: u64\n48 width: u32\n52 height: u32\n56 stride: u32\n60 fourcc: [u8; 4]\n64 exposure_ns: u64\n72 data_len: u32\n76 error: u32\n"
);

impl ImageHeaderMsg {
    /// The header of a frame `meta` of `data_len` bytes answering grab
    /// `grab_sequence` of `controller_id`, published at `cycle`.
    #[must_use]
    pub fn new(
        cycle: u64,
        meta: &hotcell_hal::camera::FrameMeta,
        data_len: u32,
        (controller_id, grab_sequence): (u64, u64),
    ) -> Self {
        let (version, size) = header::<Self>();
        Self {
            version,
            size,
            cycle,
            stamp_ns: meta.stamp.as_nanos(),
            sequence: meta.sequence,
            grab_sequence,
            controller_id,
            width: meta.format.width,
            height: meta.format.height,
            stride: meta.format.stride,
            fourcc: meta.format.pixel_format.fourcc(),
            exposure_ns: u64::try_from(meta.exposure.as_nanos()).unwrap_or(u64::MAX),
            data_len,
            error: COMMAND_APPLIED,
        }
    }

    /// The header of a failed grab.
    #[must_use]
    pub fn failed(cycle: u64, stamp_ns: u64, (controller_id, grab_sequence): (u64, u64)) -> Self {
        let (version, size) = header::<Self>();
        Self {
            version,
            size,
            cycle,
            stamp_ns,
            grab_sequence,
            controller_id,
            error: COMMAND_FAILED,
            ..Self::default()
        }
    }
}

/// An iceoryx2 node (one per thread: its ports are not `Send`).
#[derive(Debug)]
pub struct Ipc {
    node: Node<ipc::Service>,
}

impl Ipc {
    /// A node. With `handle_signals`, iceoryx2 catches SIGINT/SIGTERM (see
    /// [`termination_requested`]); otherwise signals keep their defaults.
    ///
    /// # Errors
    /// [`IpcError::Node`] when iceoryx2 cannot create it.
    pub fn new(handle_signals: bool) -> Result<Self, IpcError> {
        let mode = if handle_signals {
            SignalHandlingMode::HandleTerminationRequests
        } else {
            SignalHandlingMode::Disabled
        };
        // iceoryx2 warns on stderr when no config file exists (the
        // defaults are what hotcell uses): only errors are worth printing.
        iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
        let node = NodeBuilder::new()
            .signal_handling_mode(mode)
            .create::<ipc::Service>()
            .map_err(IpcError::Node)?;
        Ok(Self { node })
    }

    /// Opens (or creates) the service `name` for messages `T`.
    ///
    /// # Errors
    /// [`IpcError::Name`], [`IpcError::Service`].
    pub fn service<T: Message>(&self, name: &str) -> Result<Service<T>, IpcError> {
        Ok(Service {
            factory: open_service::<T>(&self.node, name)?,
            name: name.to_owned(),
        })
    }

    /// A publisher on `name`.
    ///
    /// # Errors
    /// As [`Ipc::service`], and [`IpcError::Publisher`].
    pub fn publisher<T: Message>(&self, name: &str) -> Result<Pub<T>, IpcError> {
        self.service::<T>(name)?.publisher()
    }

    /// A subscriber on `name`.
    ///
    /// # Errors
    /// As [`Ipc::service`], and [`IpcError::Subscriber`].
    pub fn subscriber<T: Message>(&self, name: &str) -> Result<Sub<T>, IpcError> {
        self.service::<T>(name)?.subscriber()
    }

    /// A newest-only subscriber on `name` ([`Service::newest_subscriber`]).
    ///
    /// # Errors
    /// As [`Ipc::service`], and [`IpcError::Subscriber`].
    pub fn newest<T: Message>(&self, name: &str) -> Result<Sub<T>, IpcError> {
        self.service::<T>(name)?.newest_subscriber()
    }
}

/// Whether SIGINT or SIGTERM arrived (for a node created with
/// `handle_signals`). Reading clears the flag.
#[must_use]
pub fn termination_requested() -> bool {
    iceoryx2_bb_posix::signal::SignalHandler::termination_requested()
}

/// Opens or creates `name` with the contract's settings: `T::FLOW`'s
/// [`Flow::max_publishers`], [`MAX_SUBSCRIBERS`], [`MAX_NODES`],
/// [`SUBSCRIBER_BUFFER`], `T::FLOW`'s [`Flow::history`], safe overflow.
///
/// # Errors
/// [`IpcError::Name`], [`IpcError::Service`].
pub fn open_service<T: Message>(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<PortFactory<ipc::Service, T, ()>, IpcError> {
    let sn = ServiceName::new(name).map_err(|source| IpcError::Name {
        name: name.to_owned(),
        source,
    })?;
    node.service_builder(&sn)
        .publish_subscribe::<T>()
        .max_publishers(T::FLOW.max_publishers())
        .max_subscribers(MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
        .history_size(T::FLOW.history())
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|source| IpcError::Service {
            name: name.to_owned(),
            source,
        })
}

/// Why a publisher on `name` (a service of `flow`) was not created: on a
/// [`Flow::State`] service, a publisher already there is another writer
/// ([`IpcError::SecondWriter`]).
fn publisher_error(name: &str, flow: Flow, source: PublisherCreateError) -> IpcError {
    match source {
        PublisherCreateError::ExceedsMaxSupportedPublishers if flow == Flow::State => {
            IpcError::SecondWriter {
                name: name.to_owned(),
            }
        }
        source => IpcError::Publisher {
            name: name.to_owned(),
            source,
        },
    }
}

/// An opened service.
#[derive(Debug)]
pub struct Service<T: Message> {
    factory: PortFactory<ipc::Service, T, ()>,
    name: String,
}

impl<T: Message> Service<T> {
    /// A publisher.
    ///
    /// # Errors
    /// [`IpcError::SecondWriter`] on a [`Flow::State`] service that has its
    /// writer; [`IpcError::Publisher`].
    pub fn publisher(&self) -> Result<Pub<T>, IpcError> {
        let port = self
            .factory
            .publisher_builder()
            .create()
            .map_err(|source| publisher_error(&self.name, T::FLOW, source))?;
        Ok(Pub {
            port,
            name: self.name.clone(),
        })
    }

    /// A subscriber buffering [`SUBSCRIBER_BUFFER`] messages: it sees
    /// every message ([`Sub::next`]) unless it falls that far behind.
    ///
    /// # Errors
    /// [`IpcError::Subscriber`].
    pub fn subscriber(&self) -> Result<Sub<T>, IpcError> {
        self.subscriber_buffering(SUBSCRIBER_BUFFER, false)
    }

    /// A newest-only subscriber: it buffers [`NEWEST_BUFFER`] message, so
    /// (on a [`Flow::State`] service, one writer, safe overflow) the
    /// message it holds is the newest and [`Sub::latest`] is one receive,
    /// not a drain. For readers of the newest state (the HAL backend's
    /// devices); a reader that must see every message uses
    /// [`Service::subscriber`].
    ///
    /// # Errors
    /// [`IpcError::Subscriber`].
    pub fn newest_subscriber(&self) -> Result<Sub<T>, IpcError> {
        self.subscriber_buffering(NEWEST_BUFFER, T::FLOW == Flow::State)
    }

    fn subscriber_buffering(&self, buffer: usize, newest_only: bool) -> Result<Sub<T>, IpcError> {
        let port = self
            .factory
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|source| IpcError::Subscriber {
                name: self.name.clone(),
                source,
            })?;
        Ok(Sub {
            port,
            name: self.name.clone(),
            newest_only,
        })
    }
}

/// A publisher of `T`.
#[derive(Debug)]
pub struct Pub<T: Message> {
    port: Publisher<ipc::Service, T, ()>,
    name: String,
}

impl<T: Message> Pub<T> {
    /// The service name.
    #[must_use]
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Writes `msg` into a loaned shared-memory sample and sends it.
    ///
    /// # Errors
    /// [`IpcError::Loan`], [`IpcError::Send`].
    pub fn publish(&self, msg: T) -> Result<(), IpcError> {
        let sample = self.port.loan_uninit().map_err(|source| IpcError::Loan {
            name: self.name.clone(),
            source,
        })?;
        sample
            .write_payload(msg)
            .send()
            .map(|_| ())
            .map_err(|source| IpcError::Send {
                name: self.name.clone(),
                source,
            })
    }

    /// Connects the subscribers that joined since the last publish and
    /// hands them the history (the newest message), as a publish would: a
    /// publisher idle for a while (the lockstep daemon holding a cycle)
    /// calls it so that a late subscriber still gets the newest message.
    /// Returns whether it succeeded.
    pub fn update_connections(&self) -> bool {
        use iceoryx2::port::update_connections::UpdateConnections as _;
        self.port.update_connections().is_ok()
    }
}

/// A subscriber of `T`.
#[derive(Debug)]
pub struct Sub<T: Message> {
    port: Subscriber<ipc::Service, T, ()>,
    name: String,
    /// One-deep on a one-writer service: what it holds is the newest.
    newest_only: bool,
}

impl<T: Message> Sub<T> {
    /// The service name.
    #[must_use]
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The next buffered message, checked against the contract.
    ///
    /// # Errors
    /// [`IpcError::Receive`], [`IpcError::Contract`].
    pub fn next(&self) -> Result<Option<T>, IpcError> {
        let sample = self.port.receive().map_err(|source| IpcError::Receive {
            name: self.name.clone(),
            source,
        })?;
        match sample {
            None => Ok(None),
            Some(s) => {
                let msg = *s.payload();
                msg.check(&self.name)?;
                Ok(Some(msg))
            }
        }
    }

    /// The newest message that arrived since the last call ("drain to
    /// newest"), or `None` when nothing arrived. A newest-only subscriber
    /// ([`Service::newest_subscriber`]) holds at most the newest message:
    /// one receive; another drains its buffer.
    ///
    /// # Errors
    /// As [`Sub::next`]; a message breaking the contract fails the call.
    pub fn latest(&self) -> Result<Option<T>, IpcError> {
        if self.newest_only {
            return self.next();
        }
        let mut newest = None;
        while let Some(m) = self.next()? {
            newest = Some(m);
        }
        Ok(newest)
    }
}

/// Opens or creates the image service `name`: `[u8]` samples with an
/// [`ImageHeaderMsg`] user header; [`STATE_MAX_PUBLISHERS`],
/// [`IMAGE_MAX_SUBSCRIBERS`], [`MAX_NODES`], [`IMAGE_SUBSCRIBER_BUFFER`],
/// [`STATE_HISTORY`], safe overflow (fewer buffered samples than the other
/// services: each publisher's shared memory holds every buffered frame).
///
/// # Errors
/// [`IpcError::Name`], [`IpcError::Service`].
pub fn open_image_service(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<PortFactory<ipc::Service, [u8], ImageHeaderMsg>, IpcError> {
    let sn = ServiceName::new(name).map_err(|source| IpcError::Name {
        name: name.to_owned(),
        source,
    })?;
    node.service_builder(&sn)
        .publish_subscribe::<[u8]>()
        .user_header::<ImageHeaderMsg>()
        .max_publishers(STATE_MAX_PUBLISHERS)
        .max_subscribers(IMAGE_MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .subscriber_max_buffer_size(IMAGE_SUBSCRIBER_BUFFER)
        .history_size(STATE_HISTORY)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|source| IpcError::Service {
            name: name.to_owned(),
            source,
        })
}

impl Ipc {
    /// A publisher of images on `name` (samples of up to
    /// [`IMAGE_CAPACITY`] bytes).
    ///
    /// # Errors
    /// As [`open_image_service`], [`IpcError::SecondWriter`] (the image
    /// service has one writer, as a [`Flow::State`] service) and
    /// [`IpcError::Publisher`].
    pub fn image_publisher(&self, name: &str) -> Result<ImagePub, IpcError> {
        let port = open_image_service(&self.node, name)?
            .publisher_builder()
            .initial_max_slice_len(IMAGE_CAPACITY)
            .create()
            .map_err(|source| publisher_error(name, Flow::State, source))?;
        Ok(ImagePub {
            port,
            name: name.to_owned(),
        })
    }

    /// A subscriber of images on `name`.
    ///
    /// # Errors
    /// As [`open_image_service`], and [`IpcError::Subscriber`].
    pub fn image_subscriber(&self, name: &str) -> Result<ImageSub, IpcError> {
        let port = open_image_service(&self.node, name)?
            .subscriber_builder()
            .create()
            .map_err(|source| IpcError::Subscriber {
                name: name.to_owned(),
                source,
            })?;
        Ok(ImageSub {
            port,
            name: name.to_owned(),
        })
    }
}

/// A publisher of images.
#[derive(Debug)]
pub struct ImagePub {
    port: Publisher<ipc::Service, [u8], ImageHeaderMsg>,
    name: String,
}

impl ImagePub {
    /// The service name.
    #[must_use]
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Loans a shared-memory sample of `data.len()` bytes, writes `data`
    /// and `header` (its `data_len` set to the length) into it and sends
    /// it.
    ///
    /// # Errors
    /// [`IpcError::TooLarge`] for more than [`IMAGE_CAPACITY`] bytes;
    /// [`IpcError::Loan`], [`IpcError::Send`].
    pub fn publish(&self, mut header: ImageHeaderMsg, data: &[u8]) -> Result<(), IpcError> {
        let len = u32::try_from(data.len())
            .ok()
            .filter(|_| data.len() <= IMAGE_CAPACITY)
            .ok_or_else(|| IpcError::TooLarge {
                name: self.name.clone(),
                len: data.len(),
                capacity: IMAGE_CAPACITY,
            })?;
        header.data_len = len;
        let mut sample =
            self.port
                .loan_slice_uninit(data.len())
                .map_err(|source| IpcError::Loan {
                    name: self.name.clone(),
                    source,
                })?;
        *sample.user_header_mut() = header;
        sample
            .write_from_slice(data)
            .send()
            .map(|_| ())
            .map_err(|source| IpcError::Send {
                name: self.name.clone(),
                source,
            })
    }

    /// As [`Pub::update_connections`].
    pub fn update_connections(&self) -> bool {
        use iceoryx2::port::update_connections::UpdateConnections as _;
        self.port.update_connections().is_ok()
    }
}

/// A received image, read in place in shared memory (held until dropped).
#[derive(Debug)]
pub struct Image {
    sample: Sample<ipc::Service, [u8], ImageHeaderMsg>,
}

impl Image {
    /// The header (checked against the contract on receipt).
    #[must_use]
    pub fn header(&self) -> &ImageHeaderMsg {
        self.sample.user_header()
    }

    /// The frame's bytes.
    #[must_use]
    pub fn data(&self) -> &[u8] {
        self.sample.payload()
    }
}

/// A subscriber of images.
#[derive(Debug)]
pub struct ImageSub {
    port: Subscriber<ipc::Service, [u8], ImageHeaderMsg>,
    name: String,
}

impl ImageSub {
    /// The service name.
    #[must_use]
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The next buffered image, its header checked against the contract
    /// and its length against the header's.
    ///
    /// # Errors
    /// [`IpcError::Receive`], [`IpcError::Contract`].
    pub fn next(&self) -> Result<Option<Image>, IpcError> {
        let sample = self.port.receive().map_err(|source| IpcError::Receive {
            name: self.name.clone(),
            source,
        })?;
        match sample {
            None => Ok(None),
            Some(s) => {
                let h = *s.user_header();
                h.check(&self.name)?;
                if h.data_len as usize != s.payload().len() {
                    return Err(IpcError::Contract {
                        name: self.name.clone(),
                        version: h.version,
                        size: h.size,
                        expected_version: ImageHeaderMsg::VERSION,
                        expected_size: ImageHeaderMsg::expected_size(),
                    });
                }
                Ok(Some(Image { sample: s }))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_state_service_has_one_writer_a_request_service_several() {
        let ipc = Ipc::new(false).unwrap();
        let cell = format!("ipc-writers-{}", std::process::id());
        let states = service_name(&cell, "writers", "joint_states").unwrap();
        let _daemon = ipc.publisher::<JointStatesMsg>(&states).unwrap();
        // A second daemon on the same cell name is refused.
        let e = ipc.publisher::<JointStatesMsg>(&states).unwrap_err();
        assert!(matches!(e, IpcError::SecondWriter { .. }), "{e}");
        assert!(e.to_string().contains("another daemon"), "{e}");
        let commands = service_name(&cell, "writers", "command").unwrap();
        let _a = ipc.publisher::<ArmCommandMsg>(&commands).unwrap();
        let _b = ipc.publisher::<ArmCommandMsg>(&commands).unwrap();
    }

    #[test]
    fn a_request_sent_before_the_daemon_subscribed_is_not_delivered() {
        let ipc = Ipc::new(false).unwrap();
        let cell = format!("ipc-history-{}", std::process::id());
        let commands = service_name(&cell, "history", "command").unwrap();
        let controller = ipc.publisher::<ArmCommandMsg>(&commands).unwrap();
        controller
            .publish(ArmCommandMsg::new(1, 1, ARM_MODE_VELOCITY, &[0.1]))
            .unwrap();
        let daemon = ipc.subscriber::<ArmCommandMsg>(&commands).unwrap();
        assert!(daemon.next().unwrap().is_none());
        controller
            .publish(ArmCommandMsg::new(1, 2, ARM_MODE_VELOCITY, &[0.1]))
            .unwrap();
        assert_eq!(daemon.next().unwrap().unwrap().sequence, 2);
        // A state is: a late reader gets the newest.
        let states = service_name(&cell, "history", "joint_states").unwrap();
        let publisher = ipc.publisher::<JointStatesMsg>(&states).unwrap();
        publisher.publish(JointStatesMsg::new(7, &[])).unwrap();
        let late = ipc.newest::<JointStatesMsg>(&states).unwrap();
        // (History is handed over when the publisher next connects.)
        assert!(publisher.update_connections());
        assert_eq!(late.latest().unwrap().unwrap().cycle, 7);
    }

    #[test]
    fn layouts_have_no_implicit_padding_and_documented_sizes() {
        // Sizes as documented in runtime/README.md (the Python contract).
        assert_eq!(size_of::<ForceSampleMsg>(), 104);
        assert_eq!(size_of::<JointStatesMsg>(), 224);
        assert_eq!(size_of::<WheelStatesMsg>(), 144);
        assert_eq!(size_of::<ArmCommandMsg>(), 96);
        assert_eq!(size_of::<CobotCommandMsg>(), 88);
        assert_eq!(size_of::<HeartbeatMsg>(), 32);
        assert_eq!(size_of::<LoopStatsMsg>(), 80);
        assert_eq!(size_of::<DaemonInfoMsg>(), 40);
        assert_eq!(size_of::<SafetyStateMsg>(), 400);
        assert_eq!(size_of::<SimControlMsg>(), 144);
        assert_eq!(size_of::<CycleDoneMsg>(), 24);
        assert_eq!(size_of::<EStopMsg>(), 24);
        assert_eq!(size_of::<ForceTareMsg>(), 24);
        assert_eq!(size_of::<SimToolPoseMsg>(), 80);
        assert_eq!(size_of::<ToolPoseMsg>(), 80);
        assert_eq!(size_of::<PanTiltStateMsg>(), 80);
        assert_eq!(size_of::<PanTiltCommandMsg>(), 48);
        assert_eq!(size_of::<ProjectorStateMsg>(), 48);
        assert_eq!(size_of::<ProjectorCommandMsg>(), 32);
        assert_eq!(size_of::<CameraGrabMsg>(), 24);
        assert_eq!(size_of::<ImageHeaderMsg>(), 80);
        assert_eq!(core::mem::offset_of!(ImageHeaderMsg, fourcc), 60);
        assert_eq!(core::mem::offset_of!(PanTiltStateMsg, command_sequence), 64);
        assert_eq!(core::mem::offset_of!(ForceSampleMsg, tare_error), 84);
        assert_eq!(
            core::mem::offset_of!(ForceSampleMsg, tare_controller_id),
            96
        );
        assert_eq!(core::mem::offset_of!(SimControlMsg, device), 80);
        assert_eq!(core::mem::offset_of!(SafetyStateMsg, text), 48);
        assert_eq!(core::mem::offset_of!(SafetyStateMsg, error), 208);
        assert_eq!(core::mem::offset_of!(LoopStatsMsg, mode), 72);
        assert_eq!(
            core::mem::offset_of!(PanTiltStateMsg, command_controller_id),
            72
        );
        assert_eq!(
            core::mem::offset_of!(ProjectorStateMsg, command_controller_id),
            40
        );
        assert_eq!(core::mem::offset_of!(JointStatesMsg, position), 32);
    }

    fn layout_end<T: Message>() -> usize {
        // The last line's offset plus its type's size is the struct's size.
        let last = T::LAYOUT.lines().last().unwrap();
        let (off, ty) = last.split_once(' ').unwrap();
        let ty = ty.split_once(": ").unwrap().1;
        let width = match ty {
            "u32" => 4,
            "u64" | "f64" => 8,
            t => {
                let (elem, n) = t.trim_matches(['[', ']']).split_once("; ").unwrap();
                let w = if elem == "u8" { 1 } else { 8 };
                w * n.parse::<usize>().unwrap()
            }
        };
        off.parse::<usize>().unwrap() + width
    }

    #[test]
    fn documented_layouts_cover_the_structs() {
        assert_eq!(layout_end::<ForceSampleMsg>(), size_of::<ForceSampleMsg>());
        assert_eq!(layout_end::<JointStatesMsg>(), size_of::<JointStatesMsg>());
        assert_eq!(layout_end::<WheelStatesMsg>(), size_of::<WheelStatesMsg>());
        assert_eq!(layout_end::<ArmCommandMsg>(), size_of::<ArmCommandMsg>());
        assert_eq!(
            layout_end::<CobotCommandMsg>(),
            size_of::<CobotCommandMsg>()
        );
        assert_eq!(layout_end::<HeartbeatMsg>(), size_of::<HeartbeatMsg>());
        assert_eq!(layout_end::<LoopStatsMsg>(), size_of::<LoopStatsMsg>());
        assert_eq!(layout_end::<DaemonInfoMsg>(), size_of::<DaemonInfoMsg>());
        assert_eq!(core::mem::offset_of!(DaemonInfoMsg, pid), 36);
        assert_eq!(layout_end::<SafetyStateMsg>(), size_of::<SafetyStateMsg>());
        assert_eq!(layout_end::<SimControlMsg>(), size_of::<SimControlMsg>());
        assert_eq!(layout_end::<CycleDoneMsg>(), size_of::<CycleDoneMsg>());
        assert_eq!(layout_end::<EStopMsg>(), size_of::<EStopMsg>());
        assert_eq!(layout_end::<ForceTareMsg>(), size_of::<ForceTareMsg>());
        assert_eq!(layout_end::<SimToolPoseMsg>(), size_of::<SimToolPoseMsg>());
        assert_eq!(layout_end::<ToolPoseMsg>(), size_of::<ToolPoseMsg>());
        assert_eq!(
            layout_end::<PanTiltStateMsg>(),
            size_of::<PanTiltStateMsg>()
        );
        assert_eq!(
            layout_end::<PanTiltCommandMsg>(),
            size_of::<PanTiltCommandMsg>()
        );
        assert_eq!(
            layout_end::<ProjectorStateMsg>(),
            size_of::<ProjectorStateMsg>()
        );
        assert_eq!(
            layout_end::<ProjectorCommandMsg>(),
            size_of::<ProjectorCommandMsg>()
        );
        assert_eq!(layout_end::<CameraGrabMsg>(), size_of::<CameraGrabMsg>());
        assert_eq!(layout_end::<ImageHeaderMsg>(), size_of::<ImageHeaderMsg>());
        let c = SimControlMsg::new(
            1,
            CONTROL_INJECT_FAULT,
            "handle-ft",
            FAULT_TIMEOUT,
            0,
            [0.0; 6],
        );
        assert_eq!(c.device(), "handle-ft");
        c.check("s").unwrap();
    }

    #[test]
    fn service_names_are_checked() {
        assert_eq!(
            service_name("sim-cell", "arm", "joint_states").unwrap(),
            "hotcell/sim-cell/arm/joint_states"
        );
        assert!(matches!(
            service_name("a/b", "arm", "x"),
            Err(IpcError::NamePart(p)) if p == "a/b"
        ));
        assert!(service_name("", "arm", "x").is_err());
    }

    #[test]
    fn contract_check_refuses_other_versions_and_sizes() {
        let hb = HeartbeatMsg::new(1, 2, 0);
        hb.check("s").unwrap();
        let old = HeartbeatMsg { version: 0, ..hb };
        let e = old.check("hotcell/c/controller/heartbeat").unwrap_err();
        assert!(e.to_string().contains("version 0"), "{e}");
        assert_eq!(hotcell_hal::Error::kind(&e), ErrorKind::Protocol);
        let bigger = HeartbeatMsg { size: 40, ..hb };
        assert!(bigger.check("s").is_err());
    }

    #[test]
    fn joint_states_round_trip_and_text_is_cut_on_a_char_boundary() {
        let st: Vec<JointState> = (0..6)
            .map(|i| JointState {
                stamp: Timestamp::from_nanos(5),
                position: f64::from(i),
                velocity: -f64::from(i),
                effort: 0.5,
            })
            .collect();
        let m = JointStatesMsg::new(3, &st);
        assert_eq!(m.count, 6);
        let mut back = [JointState {
            stamp: Timestamp::ZERO,
            position: 0.0,
            velocity: 0.0,
            effort: 0.0,
        }; 6];
        assert_eq!(m.write_states(&mut back), 6);
        assert_eq!(back.as_slice(), st.as_slice());
        let long = "é".repeat(200);
        let s = SafetyStateMsg::new(0, SAFETY_SAFE, 1, 0, 1, 0, &long);
        assert_eq!(s.text().chars().count(), SAFETY_TEXT_LEN / 2);
        assert_eq!(s.error(), "", "no error unless given");
        // The error text is cut at a character boundary: 'é' is 2 bytes,
        // the field holds 96 of them; a 1-byte prefix shifts the cut.
        let s = s.with_error(&format!("x{long}"));
        assert_eq!(s.error().len(), SAFETY_ERROR_LEN - 1);
        assert!(s.error().starts_with("xé"));
        assert_eq!(
            s.with_error("`arm`: disconnected").error(),
            "`arm`: disconnected"
        );
        s.check("s").unwrap();
        let c = ArmCommandMsg::new(1, 1, ARM_MODE_VELOCITY, &[0.1; 12]);
        assert_eq!(c.values().len(), MAX_JOINTS);
    }

    #[test]
    fn publish_and_receive_in_process() {
        let ipc = Ipc::new(false).unwrap();
        let name =
            service_name(&format!("unit-{}", std::process::id()), "ctl", "heartbeat").unwrap();
        let publisher = ipc.publisher::<HeartbeatMsg>(&name).unwrap();
        let sub = ipc.subscriber::<HeartbeatMsg>(&name).unwrap();
        assert_eq!(sub.latest().unwrap(), None);
        for seq in 1..=3 {
            publisher.publish(HeartbeatMsg::new(9, seq, 0)).unwrap();
        }
        assert_eq!(sub.latest().unwrap().map(|m| m.sequence), Some(3));
        assert_eq!(sub.next().unwrap(), None);
    }

    #[test]
    fn images_are_sent_in_loaned_samples_and_checked_on_receipt() {
        use hotcell_hal::camera::{FrameFormat, FrameMeta, PixelFormat};
        let ipc = Ipc::new(false).unwrap();
        let name = service_name(&format!("unit-{}", std::process::id()), "cam", "image").unwrap();
        let publisher = ipc.image_publisher(&name).unwrap();
        let sub = ipc.image_subscriber(&name).unwrap();
        assert!(sub.next().unwrap().is_none());
        let meta = FrameMeta {
            stamp: Timestamp::from_nanos(7),
            sequence: 3,
            format: FrameFormat::packed(PixelFormat::Grey16, 1280, 960),
            exposure: core::time::Duration::from_micros(500),
        };
        let data: Vec<u8> = (0..IMAGE_CAPACITY).map(|i| (i % 251) as u8).collect();
        publisher
            .publish(ImageHeaderMsg::new(9, &meta, 0, (4, 2)), &data)
            .unwrap();
        let img = sub.next().unwrap().unwrap();
        let h = *img.header();
        assert_eq!(
            (h.cycle, h.sequence, h.grab_sequence, h.controller_id),
            (9, 3, 2, 4)
        );
        assert_eq!((h.width, h.height, h.stride), (1280, 960, 2560));
        assert_eq!(&h.fourcc, b"Y16 ");
        assert_eq!(h.exposure_ns, 500_000);
        assert_eq!(h.data_len as usize, IMAGE_CAPACITY);
        assert_eq!(img.data(), data.as_slice());
        drop(img);
        let too_big = vec![0u8; IMAGE_CAPACITY + 1];
        let e = publisher
            .publish(ImageHeaderMsg::new(9, &meta, 0, (4, 3)), &too_big)
            .unwrap_err();
        assert_eq!(hotcell_hal::Error::kind(&e), ErrorKind::OutOfRange);
        let mut bad = ImageHeaderMsg::failed(10, 8, (4, 4));
        assert_eq!(bad.error, COMMAND_FAILED);
        bad.version = 0;
        publisher.publish(bad, &[]).unwrap();
        let e = sub.next().unwrap_err();
        assert_eq!(hotcell_hal::Error::kind(&e), ErrorKind::Protocol);
    }
}
