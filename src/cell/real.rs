//! Assembling a cell with real backends: [`open`] opens every device of a
//! config with its driver, with the config's parameters, into one HAL
//! device per name; devices with `sim` backends in the same config come
//! from the simulator (a mixed cell).
//!
//! - Serial pan/tilt units: [`FlirPtu`] (`ptu-flir`) and [`PelcoD`]
//!   (`pelco-d`) on their `port` at `baud` (Pelco-D at its `address`, with
//!   the config's travel), both re-opening the port after a lost link.
//! - Force sensors: [`NetFt`] (`netft`) at its `address` with its counts
//!   and ranges, wrapped in the staleness monitor of its `monitor` table.
//! - Cameras: [`V4l2Camera`] (`v4l2`) negotiating the config's mode, and
//!   [`FileCamera`] (`file`) replaying a directory or recording.
//! - Operator inputs: [`EvdevInput`] (`evdev`).
//! - `canopen` devices: every device on one CAN interface (the same
//!   `interface` or `port`) shares one transport ([`CanLink`]: slcan or
//!   SocketCAN) and one [`CanNetwork`], the bus' only SYNC producer; arm
//!   joints and the cobot's drives are [`Cia402Servo`]s opened on it
//!   ([`Cia402Servo::open_on_network`], so an emergency of one node
//!   quick-stops the others), projectors [`Cia401Projector`]s. An arm is a
//!   [`ServoArm`] of its joints, which are also handed out one by one as
//!   servos ([`CanServo`] handles share a drive, as the simulator's
//!   handles share a plant). The network cycles (staged set-points, one
//!   SYNC, the drives' TPDOs) are run by whoever paces the cell:
//!   [`RealCell::cycle_buses`], or the self-test's [`RealPacer`].
//! - Every class has one device enum over its backends (e.g.
//!   [`PanTiltDevice`]) implementing the class' HAL traits by delegation,
//!   with one error enum ([`PanTiltDeviceError`]) that is the backend's
//!   error and maps to its [`ErrorKind`].
//!
//! A device that does not open is not fatal: [`RealCell`] keeps its
//! [`OpenError`] (naming the device and what failed: the port that does
//! not open, the node that does not answer its first SDO within
//! [`SDO_TIMEOUT`], …) and hands it out instead of the device. Simulated
//! devices mounted on a real one (a camera on a real pan/tilt unit, a
//! force sensor at a real arm's wrist) are placed on a simulated stand-in
//! of it, which does not follow the real device.
//!
//! Every driver stamps on one [`MonotonicClock`] (the cell's, see
//! [`RealCell::clock`]), so time stamps of different devices compare.

// Open errors are made once per device at start-up and kept; devices are
// held for the cell's life: neither is worth boxing.
#![allow(clippy::result_large_err, clippy::large_enum_variant)]

use core::fmt;
use core::time::Duration;
use std::collections::{BTreeMap, BTreeSet};
use std::io;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use hotcell_can::eds::{EdsError, ObjectDictionary};
use hotcell_controllers::pacer::Pacer;
use hotcell_drivers::arm::{ServoArm, ServoArmError};
use hotcell_drivers::can::{
    BusState, CanBus, CanFrame, ReceivedFrame, Slcan, SlcanConfig, SlcanError, SocketCan,
    SocketCanError,
};
use hotcell_drivers::canopen::BusIoError;
use hotcell_drivers::canopen::codec::NodeId;
use hotcell_drivers::canopen::network::{CanNetwork, NetworkConfig, NodeOptions, NodePort};
use hotcell_drivers::cia401::{
    Cia401Config, Cia401Error, Cia401Node, Cia401Projector, LaserWiring,
};
use hotcell_drivers::cia402::{
    Cia402Config, Cia402Cylinder, Cia402Error, Cia402Servo, Cia402Wheel, PositionMode, VelocityMode,
};
use hotcell_drivers::evdev::{EvdevError, EvdevInput};
use hotcell_drivers::netft::{NetFt, NetFtConfig, NetFtError};
use hotcell_drivers::pelco::{PelcoConfig, PelcoD, PelcoError};
use hotcell_drivers::ptu::{FlirPtu, FlirPtuConfig, PtuError};
use hotcell_drivers::scale::Scale;
use hotcell_drivers::v4l2::{CameraError, FileCamera, FileCameraConfig, V4l2Camera, V4l2Config};
use hotcell_hal::camera::{
    Camera, CameraFormats, FormatDescriptor, FormatRequest, Frame, FrameFormat,
};
use hotcell_hal::cylinder::{CylinderLimits, CylinderState, PowerCylinder};
use hotcell_hal::force::{ForceSensor, ForceSensorBias, Wrench, WrenchSample};
use hotcell_hal::monitor::{MonitorError, Monitored};
use hotcell_hal::operator::{MasterSample, OperatorInput};
use hotcell_hal::pantilt::{PanTilt, PanTiltLimits, PanTiltPair, PanTiltState};
use hotcell_hal::projector::{BeamPattern, Projector, ProjectorIntensity};
use hotcell_hal::servo::{
    Arm, ArmPosition, ArmTorque, ArmVelocity, JointLimits, JointState, Servo, ServoPosition,
    ServoTorque, ServoVelocity,
};
use hotcell_hal::wheel::{SteeredWheel, SteeringLimits, SteeringRateLimit, SteeringState};
use hotcell_hal::{
    Bounds, Clock, Device, DeviceClass, DeviceInfo, Error, ErrorKind, ErrorType, Health,
    ManualClock, MonotonicClock, Timestamp,
};
use hotcell_kinematics::chain::SerialChain;
use hotcell_sim::{
    SimArm, SimCamera, SimCell, SimCylinder, SimError, SimForceSensor, SimOperatorInput,
    SimPanTilt, SimProjector, SimServo, SimWheel,
};
use nalgebra::Vector3;
use serialport::TTYPort;

use super::{Inventory, SimCellHandle, build_sim};
use crate::config::{
    ArmBackend, CameraBackend, CanTransport, CellConfig, CobotBackend, ConfigError, ForceBackend,
    MeasuresConfig, NetftBackend, OperatorInputBackend, PanTiltBackend, ProjectorBackend,
    ValueError,
};

/// How long a CANopen driver waits for each SDO answer: a node that does
/// not answer its first one (the device type, 0x1000) within it did not
/// boot (or is not on the bus).
pub const SDO_TIMEOUT: Duration = Duration::from_millis(500);

/// The shortest wait for a drive's TPDOs after a SYNC (the wait is the
/// larger of this and five SYNC periods, at most the heartbeat timeout):
/// a USB adapter's round trip is a few milliseconds.
pub const MIN_PDO_TIMEOUT: Duration = Duration::from_millis(20);

// ----- the CAN transport -----------------------------------------------------

/// The transport of one CAN bus: an slcan adapter on a serial port, or a
/// SocketCAN interface.
#[derive(Debug)]
pub enum CanLink {
    /// An slcan (Lawicel) adapter.
    Slcan(Slcan<TTYPort, MonotonicClock>),
    /// A SocketCAN interface.
    SocketCan(SocketCan<MonotonicClock>),
}

/// An error of a [`CanLink`]: the transport's own.
#[derive(Debug, thiserror::Error)]
pub enum CanLinkError {
    /// The slcan adapter's.
    #[error(transparent)]
    Slcan(SlcanError),
    /// The SocketCAN interface's.
    #[error(transparent)]
    SocketCan(SocketCanError),
}

impl Error for CanLinkError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Slcan(e) => e.kind(),
            Self::SocketCan(e) => e.kind(),
        }
    }
}

impl CanBus for CanLink {
    type Error = CanLinkError;

    fn send(&mut self, frame: &CanFrame) -> Result<(), Self::Error> {
        match self {
            Self::Slcan(l) => l.send(frame).map_err(CanLinkError::Slcan),
            Self::SocketCan(l) => l.send(frame).map_err(CanLinkError::SocketCan),
        }
    }

    fn receive(&mut self, timeout: Duration) -> Result<Option<ReceivedFrame>, Self::Error> {
        match self {
            Self::Slcan(l) => l.receive(timeout).map_err(CanLinkError::Slcan),
            Self::SocketCan(l) => l.receive(timeout).map_err(CanLinkError::SocketCan),
        }
    }

    fn bus_state(&mut self) -> Result<BusState, Self::Error> {
        match self {
            Self::Slcan(l) => l.bus_state().map_err(CanLinkError::Slcan),
            Self::SocketCan(l) => l.bus_state().map_err(CanLinkError::SocketCan),
        }
    }
}

/// One CAN bus of the cell: its transport's network and SYNC period.
#[derive(Debug, Clone)]
pub struct CanBusHandle {
    /// The interface.
    pub transport: CanTransport,
    /// The network of every node on it.
    pub network: CanNetwork<CanLink>,
    /// The SYNC period: the shortest `sync_period` of its drives.
    pub period: Duration,
    /// The device (joint, wheel, cylinder or projector name) of each node
    /// id opened on it: names the device of a [`CanNetwork::emergencies`]
    /// entry.
    pub nodes: BTreeMap<u8, String>,
}

/// A CiA 402 drive on a cell's CAN network.
pub type CanDrive = Cia402Servo<NodePort<CanLink>, MonotonicClock>;

// ----- a shared CiA 402 servo -----------------------------------------------

/// A handle on one CiA 402 joint drive, shared by the arm it belongs to
/// and whoever fetched the joint as a servo (every clone is the same
/// drive; each call locks it).
#[derive(Clone)]
pub struct CanServo {
    drive: Arc<Mutex<CanDrive>>,
}

impl fmt::Debug for CanServo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_tuple("CanServo").field(&*self.lock()).finish()
    }
}

impl CanServo {
    /// Shares `drive`.
    #[must_use]
    pub fn new(drive: CanDrive) -> Self {
        Self {
            drive: Arc::new(Mutex::new(drive)),
        }
    }

    fn lock(&self) -> MutexGuard<'_, CanDrive> {
        self.drive.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

impl ErrorType for CanServo {
    type Error = Cia402Error;
}

impl Device for CanServo {
    fn info(&self) -> DeviceInfo {
        self.lock().info()
    }
    fn health(&mut self) -> Health {
        self.lock().health()
    }
}

impl Servo for CanServo {
    fn limits(&self) -> JointLimits {
        Servo::limits(&*self.lock())
    }
    fn enable(&mut self) -> Result<(), Self::Error> {
        self.lock().enable()
    }
    fn disable(&mut self) -> Result<(), Self::Error> {
        self.lock().disable()
    }
    fn is_enabled(&mut self) -> Result<bool, Self::Error> {
        self.lock().is_enabled()
    }
    fn reset_fault(&mut self) -> Result<(), Self::Error> {
        self.lock().reset_fault()
    }
    fn quick_stop(&mut self) -> Result<(), Self::Error> {
        self.lock().quick_stop()
    }
    fn state(&mut self) -> Result<JointState, Self::Error> {
        Servo::state(&mut *self.lock())
    }
}

impl ServoPosition for CanServo {
    fn command_position(&mut self, position: f64) -> Result<(), Self::Error> {
        self.lock().command_position(position)
    }
}

impl ServoVelocity for CanServo {
    fn command_velocity(&mut self, velocity: f64) -> Result<(), Self::Error> {
        ServoVelocity::command_velocity(&mut *self.lock(), velocity)
    }
}

impl ServoTorque for CanServo {
    fn command_effort(&mut self, effort: f64) -> Result<(), Self::Error> {
        self.lock().command_effort(effort)
    }
}

// ----- an arm of CiA 402 drives, of any supported size -------------------------

/// The most joints a CANopen arm may have.
pub const MAX_CANOPEN_JOINTS: usize = 7;

/// A [`ServoArm`] of [`CanServo`]s; the variant is its number of joints.
#[derive(Debug)]
#[allow(missing_docs)]
pub enum CanopenArm {
    Dof1(ServoArm<CanServo, 1>),
    Dof2(ServoArm<CanServo, 2>),
    Dof3(ServoArm<CanServo, 3>),
    Dof4(ServoArm<CanServo, 4>),
    Dof5(ServoArm<CanServo, 5>),
    Dof6(ServoArm<CanServo, 6>),
    Dof7(ServoArm<CanServo, 7>),
}

macro_rules! by_dof {
    ($s:expr, $a:ident => $e:expr) => {
        match $s {
            CanopenArm::Dof1($a) => $e,
            CanopenArm::Dof2($a) => $e,
            CanopenArm::Dof3($a) => $e,
            CanopenArm::Dof4($a) => $e,
            CanopenArm::Dof5($a) => $e,
            CanopenArm::Dof6($a) => $e,
            CanopenArm::Dof7($a) => $e,
        }
    };
}

fn servo_arm<const N: usize>(
    name: &str,
    chain: SerialChain,
    joints: Vec<CanServo>,
) -> Result<ServoArm<CanServo, N>, OpenError> {
    let got = joints.len();
    let joints: [CanServo; N] = joints.try_into().map_err(|_| OpenError::Joints {
        device: name.to_owned(),
        joints: got,
    })?;
    ServoArm::try_new(name, chain, joints).map_err(|source| OpenError::Arm {
        device: name.to_owned(),
        source,
    })
}

impl CanopenArm {
    /// The arm `name` of `joints` (from the base) moving `chain`.
    ///
    /// # Errors
    /// [`OpenError::Joints`] for no joint or more than
    /// [`MAX_CANOPEN_JOINTS`]; [`OpenError::Arm`] when the model has
    /// another number of joints.
    pub fn try_new(
        name: &str,
        chain: SerialChain,
        joints: Vec<CanServo>,
    ) -> Result<Self, OpenError> {
        Ok(match joints.len() {
            1 => Self::Dof1(servo_arm(name, chain, joints)?),
            2 => Self::Dof2(servo_arm(name, chain, joints)?),
            3 => Self::Dof3(servo_arm(name, chain, joints)?),
            4 => Self::Dof4(servo_arm(name, chain, joints)?),
            5 => Self::Dof5(servo_arm(name, chain, joints)?),
            6 => Self::Dof6(servo_arm(name, chain, joints)?),
            7 => Self::Dof7(servo_arm(name, chain, joints)?),
            n => {
                return Err(OpenError::Joints {
                    device: name.to_owned(),
                    joints: n,
                });
            }
        })
    }
}

impl ErrorType for CanopenArm {
    type Error = ServoArmError<Cia402Error>;
}

impl Device for CanopenArm {
    fn info(&self) -> DeviceInfo {
        by_dof!(self, a => a.info())
    }
    fn health(&mut self) -> Health {
        by_dof!(self, a => a.health())
    }
}

impl Arm for CanopenArm {
    fn dof(&self) -> usize {
        by_dof!(self, a => a.dof())
    }
    fn model(&self) -> &SerialChain {
        by_dof!(self, a => a.model())
    }
    fn joint_limits(&self) -> Vec<JointLimits> {
        by_dof!(self, a => a.joint_limits())
    }
    fn enable(&mut self) -> Result<(), Self::Error> {
        by_dof!(self, a => a.enable())
    }
    fn disable(&mut self) -> Result<(), Self::Error> {
        by_dof!(self, a => a.disable())
    }
    fn reset_faults(&mut self) -> Result<(), Self::Error> {
        by_dof!(self, a => a.reset_faults())
    }
    fn quick_stop(&mut self) -> Result<(), Self::Error> {
        by_dof!(self, a => a.quick_stop())
    }
    fn joint_states(&mut self, out: &mut [JointState]) -> Result<(), Self::Error> {
        by_dof!(self, a => a.joint_states(out))
    }
}

impl ArmPosition for CanopenArm {
    fn command_positions(&mut self, positions: &[f64]) -> Result<(), Self::Error> {
        by_dof!(self, a => a.command_positions(positions))
    }
}

impl ArmVelocity for CanopenArm {
    fn command_velocities(&mut self, velocities: &[f64]) -> Result<(), Self::Error> {
        by_dof!(self, a => a.command_velocities(velocities))
    }
}

impl ArmTorque for CanopenArm {
    fn command_efforts(&mut self, efforts: &[f64]) -> Result<(), Self::Error> {
        by_dof!(self, a => a.command_efforts(efforts))
    }
}

// ----- one device enum per class ----------------------------------------------

/// Declares a class' device enum, its error enum, `ErrorType`, `Device`
/// and the error's kind, by delegation to the variants.
macro_rules! device_enum {
    (
        $(#[$m:meta])* $name:ident;
        $(#[$em:meta])* $err:ident;
        $( $(#[$vm:meta])* $v:ident($t:ty, $e:ty) ),+ $(,)?
    ) => {
        $(#[$m])*
        #[derive(Debug)]
        pub enum $name {
            $( $(#[$vm])* $v($t), )+
        }

        $(#[$em])*
        #[derive(Debug, thiserror::Error)]
        pub enum $err {
            $( $(#[$vm])* #[error(transparent)] $v($e), )+
        }

        impl Error for $err {
            fn kind(&self) -> ErrorKind {
                match self {
                    $( Self::$v(e) => e.kind(), )+
                }
            }
        }

        impl ErrorType for $name {
            type Error = $err;
        }

        impl Device for $name {
            fn info(&self) -> DeviceInfo {
                match self {
                    $( Self::$v(d) => d.info(), )+
                }
            }
            fn health(&mut self) -> Health {
                match self {
                    $( Self::$v(d) => d.health(), )+
                }
            }
        }
    };
}

/// A fallible call on every variant, its error wrapped in the class'.
macro_rules! each {
    ($s:expr, $err:ident, $d:ident => $call:expr; $($v:ident),+) => {
        match $s {
            $( Self::$v($d) => $call.map_err($err::$v), )+
        }
    };
}

/// An infallible call on every variant.
macro_rules! each_ref {
    ($s:expr, $d:ident => $call:expr; $($v:ident),+) => {
        match $s {
            $( Self::$v($d) => $call, )+
        }
    };
}

device_enum! {
    /// A pan/tilt unit of the cell.
    PanTiltDevice;
    /// An error of a [`PanTiltDevice`]: its backend's.
    PanTiltDeviceError;
    /// Simulated.
    Sim(SimPanTilt, SimError),
    /// A FLIR PTU on a serial port.
    Flir(FlirPtu<TTYPort, MonotonicClock>, PtuError),
    /// A Pelco-D unit on a serial port.
    Pelco(PelcoD<TTYPort, MonotonicClock>, PelcoError),
}

impl PanTilt for PanTiltDevice {
    fn limits(&self) -> PanTiltLimits {
        each_ref!(self, d => d.limits(); Sim, Flir, Pelco)
    }
    fn move_to(&mut self, target: PanTiltPair) -> Result<(), Self::Error> {
        each!(self, PanTiltDeviceError, d => d.move_to(target); Sim, Flir, Pelco)
    }
    fn move_by(&mut self, delta: PanTiltPair) -> Result<(), Self::Error> {
        each!(self, PanTiltDeviceError, d => d.move_by(delta); Sim, Flir, Pelco)
    }
    fn halt(&mut self) -> Result<(), Self::Error> {
        each!(self, PanTiltDeviceError, d => d.halt(); Sim, Flir, Pelco)
    }
    fn state(&mut self) -> Result<PanTiltState, Self::Error> {
        each!(self, PanTiltDeviceError, d => d.state(); Sim, Flir, Pelco)
    }
}

/// A CiA 401 laser driver on a cell's CAN network.
pub type CanProjector = Cia401Projector<NodePort<CanLink>, MonotonicClock>;

device_enum! {
    /// A structured-light projector of the cell.
    ProjectorDevice;
    /// An error of a [`ProjectorDevice`]: its backend's.
    ProjectorDeviceError;
    /// Simulated.
    Sim(SimProjector, SimError),
    /// A CiA 401 laser driver.
    Canopen(CanProjector, Cia401Error),
}

impl Projector for ProjectorDevice {
    fn set_enabled(&mut self, on: bool) -> Result<(), Self::Error> {
        each!(self, ProjectorDeviceError, d => d.set_enabled(on); Sim, Canopen)
    }
    fn is_enabled(&mut self) -> Result<bool, Self::Error> {
        each!(self, ProjectorDeviceError, d => d.is_enabled(); Sim, Canopen)
    }
    fn pattern(&self) -> &BeamPattern {
        each_ref!(self, d => d.pattern(); Sim, Canopen)
    }
}

impl ProjectorIntensity for ProjectorDevice {
    fn set_intensity(&mut self, intensity: f64) -> Result<(), Self::Error> {
        each!(self, ProjectorDeviceError, d => d.set_intensity(intensity); Sim, Canopen)
    }
    fn intensity(&mut self) -> Result<f64, Self::Error> {
        each!(self, ProjectorDeviceError, d => d.intensity(); Sim, Canopen)
    }
}

device_enum! {
    /// A camera of the cell.
    CameraDevice;
    /// An error of a [`CameraDevice`]: its backend's.
    CameraDeviceError;
    /// Simulated.
    Sim(SimCamera, SimError),
    /// A V4L2 camera.
    V4l2(V4l2Camera<MonotonicClock>, CameraError),
    /// Recorded images.
    File(FileCamera<MonotonicClock>, CameraError),
}

impl Camera for CameraDevice {
    fn format(&mut self) -> Result<FrameFormat, Self::Error> {
        each!(self, CameraDeviceError, d => d.format(); Sim, V4l2, File)
    }
    fn capture(&mut self) -> Result<Frame<'_>, Self::Error> {
        each!(self, CameraDeviceError, d => d.capture(); Sim, V4l2, File)
    }
}

impl CameraFormats for CameraDevice {
    fn supported_formats(&mut self) -> Result<Vec<FormatDescriptor>, Self::Error> {
        each!(self, CameraDeviceError, d => d.supported_formats(); Sim, V4l2, File)
    }
    fn negotiate(&mut self, request: &FormatRequest) -> Result<(FrameFormat, f64), Self::Error> {
        each!(self, CameraDeviceError, d => d.negotiate(request); Sim, V4l2, File)
    }
}

device_enum! {
    /// A force/torque sensor of the cell, behind the staleness monitor of
    /// its config (on its backend's clock).
    ForceSensorDevice;
    /// An error of a [`ForceSensorDevice`]: its backend's, or stale data.
    ForceSensorDeviceError;
    /// Simulated.
    Sim(Monitored<SimForceSensor, ManualClock>, MonitorError<SimError>),
    /// An ATI Net F/T.
    Netft(Monitored<NetFt<MonotonicClock>, MonotonicClock>, MonitorError<NetFtError>),
}

impl ForceSensor for ForceSensorDevice {
    fn range(&self) -> Wrench {
        each_ref!(self, d => d.range(); Sim, Netft)
    }
    fn read(&mut self) -> Result<WrenchSample, Self::Error> {
        each!(self, ForceSensorDeviceError, d => d.read(); Sim, Netft)
    }
}

impl ForceSensorBias for ForceSensorDevice {
    fn tare(&mut self) -> Result<(), Self::Error> {
        each!(self, ForceSensorDeviceError, d => d.tare(); Sim, Netft)
    }
}

device_enum! {
    /// An arm joint drive of the cell.
    ServoDevice;
    /// An error of a [`ServoDevice`]: its backend's.
    ServoDeviceError;
    /// Simulated.
    Sim(SimServo, SimError),
    /// A CiA 402 drive (shared with its arm).
    Canopen(CanServo, Cia402Error),
}

impl Servo for ServoDevice {
    fn limits(&self) -> JointLimits {
        each_ref!(self, d => Servo::limits(d); Sim, Canopen)
    }
    fn enable(&mut self) -> Result<(), Self::Error> {
        each!(self, ServoDeviceError, d => d.enable(); Sim, Canopen)
    }
    fn disable(&mut self) -> Result<(), Self::Error> {
        each!(self, ServoDeviceError, d => d.disable(); Sim, Canopen)
    }
    fn is_enabled(&mut self) -> Result<bool, Self::Error> {
        each!(self, ServoDeviceError, d => d.is_enabled(); Sim, Canopen)
    }
    fn reset_fault(&mut self) -> Result<(), Self::Error> {
        each!(self, ServoDeviceError, d => d.reset_fault(); Sim, Canopen)
    }
    fn quick_stop(&mut self) -> Result<(), Self::Error> {
        each!(self, ServoDeviceError, d => d.quick_stop(); Sim, Canopen)
    }
    fn state(&mut self) -> Result<JointState, Self::Error> {
        each!(self, ServoDeviceError, d => Servo::state(d); Sim, Canopen)
    }
}

impl ServoPosition for ServoDevice {
    fn command_position(&mut self, position: f64) -> Result<(), Self::Error> {
        each!(self, ServoDeviceError, d => d.command_position(position); Sim, Canopen)
    }
}

impl ServoVelocity for ServoDevice {
    fn command_velocity(&mut self, velocity: f64) -> Result<(), Self::Error> {
        each!(self, ServoDeviceError, d => ServoVelocity::command_velocity(d, velocity); Sim, Canopen)
    }
}

impl ServoTorque for ServoDevice {
    fn command_effort(&mut self, effort: f64) -> Result<(), Self::Error> {
        each!(self, ServoDeviceError, d => d.command_effort(effort); Sim, Canopen)
    }
}

device_enum! {
    /// An arm of the cell.
    ArmDevice;
    /// An error of an [`ArmDevice`]: its backend's.
    ArmDeviceError;
    /// Simulated.
    Sim(SimArm, SimError),
    /// CiA 402 joint drives.
    Canopen(CanopenArm, ServoArmError<Cia402Error>),
}

impl Arm for ArmDevice {
    fn dof(&self) -> usize {
        each_ref!(self, d => d.dof(); Sim, Canopen)
    }
    fn model(&self) -> &SerialChain {
        each_ref!(self, d => d.model(); Sim, Canopen)
    }
    fn joint_limits(&self) -> Vec<JointLimits> {
        each_ref!(self, d => d.joint_limits(); Sim, Canopen)
    }
    fn enable(&mut self) -> Result<(), Self::Error> {
        each!(self, ArmDeviceError, d => d.enable(); Sim, Canopen)
    }
    fn disable(&mut self) -> Result<(), Self::Error> {
        each!(self, ArmDeviceError, d => d.disable(); Sim, Canopen)
    }
    fn reset_faults(&mut self) -> Result<(), Self::Error> {
        each!(self, ArmDeviceError, d => d.reset_faults(); Sim, Canopen)
    }
    fn quick_stop(&mut self) -> Result<(), Self::Error> {
        each!(self, ArmDeviceError, d => d.quick_stop(); Sim, Canopen)
    }
    fn joint_states(&mut self, out: &mut [JointState]) -> Result<(), Self::Error> {
        each!(self, ArmDeviceError, d => d.joint_states(out); Sim, Canopen)
    }
}

impl ArmPosition for ArmDevice {
    fn command_positions(&mut self, positions: &[f64]) -> Result<(), Self::Error> {
        each!(self, ArmDeviceError, d => d.command_positions(positions); Sim, Canopen)
    }
}

impl ArmVelocity for ArmDevice {
    fn command_velocities(&mut self, velocities: &[f64]) -> Result<(), Self::Error> {
        each!(self, ArmDeviceError, d => d.command_velocities(velocities); Sim, Canopen)
    }
}

impl ArmTorque for ArmDevice {
    fn command_efforts(&mut self, efforts: &[f64]) -> Result<(), Self::Error> {
        each!(self, ArmDeviceError, d => d.command_efforts(efforts); Sim, Canopen)
    }
}

/// A steering drive on a cell's CAN network.
pub type CanWheel = Cia402Wheel<NodePort<CanLink>, MonotonicClock>;
/// The power cylinder's drive on a cell's CAN network.
pub type CanCylinder = Cia402Cylinder<NodePort<CanLink>, MonotonicClock>;

device_enum! {
    /// A steered wheel of the cobot.
    WheelDevice;
    /// An error of a [`WheelDevice`]: its backend's.
    WheelDeviceError;
    /// Simulated.
    Sim(SimWheel, SimError),
    /// A CiA 402 steering drive.
    Canopen(CanWheel, Cia402Error),
}

impl SteeredWheel for WheelDevice {
    fn limits(&self) -> SteeringLimits {
        each_ref!(self, d => d.limits(); Sim, Canopen)
    }
    fn command_angle(&mut self, angle: f64) -> Result<(), Self::Error> {
        each!(self, WheelDeviceError, d => d.command_angle(angle); Sim, Canopen)
    }
    fn state(&mut self) -> Result<SteeringState, Self::Error> {
        each!(self, WheelDeviceError, d => d.state(); Sim, Canopen)
    }
}

impl SteeringRateLimit for WheelDevice {
    fn set_rate_limit(&mut self, rate: f64) -> Result<(), Self::Error> {
        each!(self, WheelDeviceError, d => d.set_rate_limit(rate); Sim, Canopen)
    }
    fn rate_limit(&self) -> f64 {
        each_ref!(self, d => d.rate_limit(); Sim, Canopen)
    }
}

device_enum! {
    /// The cobot's power cylinder.
    CylinderDevice;
    /// An error of a [`CylinderDevice`]: its backend's.
    CylinderDeviceError;
    /// Simulated.
    Sim(SimCylinder, SimError),
    /// A CiA 402 drive in velocity mode.
    Canopen(CanCylinder, Cia402Error),
}

impl PowerCylinder for CylinderDevice {
    fn limits(&self) -> CylinderLimits {
        each_ref!(self, d => d.limits(); Sim, Canopen)
    }
    fn command_velocity(&mut self, velocity: f64) -> Result<(), Self::Error> {
        each!(self, CylinderDeviceError, d => d.command_velocity(velocity); Sim, Canopen)
    }
    fn state(&mut self) -> Result<CylinderState, Self::Error> {
        each!(self, CylinderDeviceError, d => d.state(); Sim, Canopen)
    }
}

device_enum! {
    /// An operator input (master) device.
    OperatorInputDevice;
    /// An error of an [`OperatorInputDevice`]: its backend's.
    OperatorInputDeviceError;
    /// Simulated.
    Sim(SimOperatorInput, SimError),
    /// A Linux evdev device.
    Evdev(EvdevInput<MonotonicClock>, EvdevError),
}

impl OperatorInput for OperatorInputDevice {
    fn read(&mut self) -> Result<MasterSample, Self::Error> {
        each!(self, OperatorInputDeviceError, d => d.read(); Sim, Evdev)
    }
}

// ----- open errors ------------------------------------------------------------

/// Why a device of a real cell did not open.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum OpenError {
    /// The serial port does not open (missing, busy, no permission).
    #[error("{device}: serial port `{port}` does not open")]
    SerialPort {
        /// The device.
        device: String,
        /// The port.
        port: String,
        /// The port's error.
        #[source]
        source: serialport::Error,
    },
    /// The FLIR PTU did not answer its open sequence.
    #[error("{device}: FLIR PTU on `{port}` did not open")]
    FlirPtu {
        /// The device.
        device: String,
        /// The port.
        port: String,
        /// The driver's error.
        #[source]
        source: PtuError,
    },
    /// The Pelco-D unit did not answer its open sequence.
    #[error("{device}: Pelco-D unit on `{port}` did not open")]
    PelcoD {
        /// The device.
        device: String,
        /// The port.
        port: String,
        /// The driver's error.
        #[source]
        source: PelcoError,
    },
    /// The Net F/T did not open or stream.
    #[error("{device}: Net F/T at {address} did not open")]
    NetFt {
        /// The device.
        device: String,
        /// The box's address.
        address: std::net::SocketAddr,
        /// The driver's error.
        #[source]
        source: NetFtError,
    },
    /// The camera did not open.
    #[error("{device}: camera `{path}` did not open")]
    Camera {
        /// The device.
        device: String,
        /// Its device node or recording.
        path: String,
        /// The driver's error.
        #[source]
        source: CameraError,
    },
    /// The evdev device did not open.
    #[error("{device}: evdev input did not open")]
    Evdev {
        /// The device.
        device: String,
        /// The driver's error.
        #[source]
        source: EvdevError,
    },
    /// The device's CAN bus did not open (shared by every device on it).
    #[error("{device}: CAN bus {transport} does not open")]
    CanBus {
        /// The device.
        device: String,
        /// The bus.
        transport: CanTransport,
        /// The transport's error.
        #[source]
        source: Arc<CanLinkError>,
    },
    /// A CiA 402 drive did not open (a node that never answers: its first
    /// SDO times out).
    #[error("{device}: CiA 402 drive, node {node} on {transport}, did not open")]
    Drive {
        /// The device.
        device: String,
        /// Its node id.
        node: u8,
        /// The bus.
        transport: CanTransport,
        /// The driver's error.
        #[source]
        source: Cia402Error,
    },
    /// A CiA 401 I/O node did not open.
    #[error("{device}: CiA 401 I/O node {node} on {transport} did not open")]
    IoNode {
        /// The device.
        device: String,
        /// Its node id.
        node: u8,
        /// The bus.
        transport: CanTransport,
        /// The driver's error.
        #[source]
        source: Cia401Error,
    },
    /// An arm with a number of joints no CANopen arm has.
    #[error("{device}: {joints} joints; a canopen arm has 1 to {MAX_CANOPEN_JOINTS}")]
    Joints {
        /// The arm.
        device: String,
        /// Its joints.
        joints: usize,
    },
    /// The arm's model and drives disagree.
    #[error("{device}: the arm does not assemble")]
    Arm {
        /// The arm.
        device: String,
        /// The error.
        #[source]
        source: ServoArmError<Cia402Error>,
    },
    /// A joint of the arm did not open.
    #[error("{device}: joint `{joint}` did not open")]
    Joint {
        /// The arm.
        device: String,
        /// The joint.
        joint: String,
        /// The joint's error.
        #[source]
        source: Arc<OpenError>,
    },
    /// The node's EDS (its backend's `eds`) cannot be read.
    #[error("{device}: EDS `{}` cannot be read", path.display())]
    EdsUnreadable {
        /// The device.
        device: String,
        /// The file.
        path: PathBuf,
        /// The read's error.
        #[source]
        source: io::Error,
    },
    /// The node's EDS does not parse (the error names line and section).
    #[error("{device}: EDS `{}` does not parse", path.display())]
    Eds {
        /// The device.
        device: String,
        /// The file.
        path: PathBuf,
        /// The parser's error.
        #[source]
        source: EdsError,
    },
    /// The simulator has no such device (a sim device of a mixed cell).
    #[error("{device}: the simulator did not hand it out")]
    Sim {
        /// The device.
        device: String,
        /// The simulator's error.
        #[source]
        source: SimError,
    },
}

impl Error for OpenError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::SerialPort { .. } => ErrorKind::Disconnected,
            Self::FlirPtu { source, .. } => source.kind(),
            Self::PelcoD { source, .. } => source.kind(),
            Self::NetFt { source, .. } => source.kind(),
            Self::Camera { source, .. } => source.kind(),
            Self::Evdev { source, .. } => source.kind(),
            Self::CanBus { source, .. } => source.kind(),
            Self::Drive { source, .. } => source.kind(),
            Self::IoNode { source, .. } => source.kind(),
            Self::Joints { .. } => ErrorKind::InvalidData,
            Self::Arm { source, .. } => source.kind(),
            Self::Joint { source, .. } => source.kind(),
            Self::Sim { source, .. } => source.kind(),
            Self::EdsUnreadable { .. } => ErrorKind::Other,
            Self::Eds { source, .. } => source.kind(),
        }
    }
}

/// Why [`RealCell`] cannot hand out a device.
#[derive(Debug, Clone, thiserror::Error)]
#[non_exhaustive]
pub enum Unavailable {
    /// It did not open.
    #[error(transparent)]
    NotOpened(Arc<OpenError>),
    /// The cell has no such device of that class.
    #[error("no {class} named `{name}`")]
    NoSuchDevice {
        /// The class asked for.
        class: DeviceClass,
        /// The name asked for.
        name: String,
    },
}

impl Error for Unavailable {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::NotOpened(e) => e.kind(),
            Self::NoSuchDevice { .. } => ErrorKind::InvalidCommand,
        }
    }
}

/// `e` and its sources, `: `-separated (the form the self-test prints).
#[must_use]
pub fn error_chain(e: &dyn core::error::Error) -> String {
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(c) = src {
        let t = c.to_string();
        if !s.ends_with(&t) {
            s.push_str(": ");
            s.push_str(&t);
        }
        src = c.source();
    }
    s
}

// ----- the cell ---------------------------------------------------------------

/// The opened devices of a cell with real backends, by class and name.
#[derive(Debug)]
pub struct RealCell {
    inventory: Inventory,
    clock: MonotonicClock,
    sim: Option<SimCellHandle>,
    buses: Vec<CanBusHandle>,
    pan_tilts: BTreeMap<String, PanTiltDevice>,
    projectors: BTreeMap<String, ProjectorDevice>,
    cameras: BTreeMap<String, CameraDevice>,
    force_sensors: BTreeMap<String, ForceSensorDevice>,
    servos: BTreeMap<String, ServoDevice>,
    arms: BTreeMap<String, ArmDevice>,
    wheels: BTreeMap<String, WheelDevice>,
    cylinders: BTreeMap<String, CylinderDevice>,
    operator_inputs: BTreeMap<String, OperatorInputDevice>,
    failed: BTreeMap<String, Arc<OpenError>>,
}

fn get<'a, T>(
    map: &'a mut BTreeMap<String, T>,
    failed: &BTreeMap<String, Arc<OpenError>>,
    class: DeviceClass,
    name: &str,
) -> Result<&'a mut T, Unavailable> {
    if let Some(e) = failed.get(name) {
        return Err(Unavailable::NotOpened(Arc::clone(e)));
    }
    map.get_mut(name).ok_or_else(|| Unavailable::NoSuchDevice {
        class,
        name: name.to_owned(),
    })
}

fn take<T>(
    map: &mut BTreeMap<String, T>,
    failed: &BTreeMap<String, Arc<OpenError>>,
    class: DeviceClass,
    name: &str,
) -> Result<T, Unavailable> {
    if let Some(e) = failed.get(name) {
        return Err(Unavailable::NotOpened(Arc::clone(e)));
    }
    map.remove(name).ok_or_else(|| Unavailable::NoSuchDevice {
        class,
        name: name.to_owned(),
    })
}

impl RealCell {
    /// The devices by class (every device of the config, opened or not).
    #[must_use]
    pub const fn inventory(&self) -> &Inventory {
        &self.inventory
    }

    /// The clock every real driver stamps on (its epoch: when the cell was
    /// opened).
    #[must_use]
    pub fn clock(&self) -> MonotonicClock {
        self.clock
    }

    /// The simulated part of a mixed cell (none when every device is
    /// real): step it as time passes.
    #[must_use]
    pub fn sim(&self) -> Option<&SimCell> {
        self.sim.as_ref().map(SimCellHandle::sim)
    }

    /// The simulated part of a mixed cell with its inventory and the sim
    /// force sensors' monitors (none when every device is real).
    #[must_use]
    pub const fn sim_handle(&self) -> Option<&SimCellHandle> {
        self.sim.as_ref()
    }

    /// The CAN buses.
    #[must_use]
    pub fn buses(&self) -> &[CanBusHandle] {
        &self.buses
    }

    /// Runs one bus cycle on every CAN bus (the drives' staged set-points,
    /// one SYNC, their actual values): a fixed-rate loop calls it once per
    /// SYNC period. Returns the buses whose cycle failed, with the error
    /// (the drivers also learn of it).
    #[must_use]
    pub fn cycle_buses(&self) -> Vec<(CanTransport, BusIoError)> {
        self.buses
            .iter()
            .filter_map(|b| b.network.cycle().err().map(|e| (b.transport.clone(), e)))
            .collect()
    }

    /// A pacer over this cell: waiting sleeps, cycles the CAN buses at
    /// their SYNC periods and steps the simulated part.
    #[must_use]
    pub fn pacer(&self) -> RealPacer {
        RealPacer {
            clock: self.clock,
            sim: self.sim().cloned(),
            buses: self
                .buses
                .iter()
                .map(|b| (b.network.clone(), b.period, Timestamp::ZERO))
                .collect(),
        }
    }

    /// The devices that did not open, with why.
    pub fn failures(&self) -> impl Iterator<Item = (&str, &OpenError)> + '_ {
        self.failed.iter().map(|(n, e)| (n.as_str(), &**e))
    }

    /// Why the device `name` did not open, if it did not.
    #[must_use]
    pub fn failure(&self, name: &str) -> Option<Arc<OpenError>> {
        self.failed.get(name).cloned()
    }

    /// The pan/tilt unit `name`.
    ///
    /// # Errors
    /// [`Unavailable`] when it did not open or there is none.
    pub fn pan_tilt(&mut self, name: &str) -> Result<&mut PanTiltDevice, Unavailable> {
        get(
            &mut self.pan_tilts,
            &self.failed,
            DeviceClass::PanTilt,
            name,
        )
    }

    /// The projector `name`.
    ///
    /// # Errors
    /// [`Unavailable`] when it did not open or there is none.
    pub fn projector(&mut self, name: &str) -> Result<&mut ProjectorDevice, Unavailable> {
        get(
            &mut self.projectors,
            &self.failed,
            DeviceClass::Projector,
            name,
        )
    }

    /// The camera `name`.
    ///
    /// # Errors
    /// [`Unavailable`] when it did not open or there is none.
    pub fn camera(&mut self, name: &str) -> Result<&mut CameraDevice, Unavailable> {
        get(&mut self.cameras, &self.failed, DeviceClass::Camera, name)
    }

    /// The force sensor `name`, behind its staleness monitor.
    ///
    /// # Errors
    /// [`Unavailable`] when it did not open or there is none.
    pub fn force_sensor(&mut self, name: &str) -> Result<&mut ForceSensorDevice, Unavailable> {
        get(
            &mut self.force_sensors,
            &self.failed,
            DeviceClass::ForceSensor,
            name,
        )
    }

    /// The joint drive `name` (shared with its arm).
    ///
    /// # Errors
    /// [`Unavailable`] when it did not open or there is none.
    pub fn servo(&mut self, name: &str) -> Result<&mut ServoDevice, Unavailable> {
        get(&mut self.servos, &self.failed, DeviceClass::Servo, name)
    }

    /// The arm `name`.
    ///
    /// # Errors
    /// [`Unavailable`] when it (or a joint) did not open or there is none.
    pub fn arm(&mut self, name: &str) -> Result<&mut ArmDevice, Unavailable> {
        get(&mut self.arms, &self.failed, DeviceClass::Arm, name)
    }

    /// The steered wheel `name`.
    ///
    /// # Errors
    /// [`Unavailable`] when it did not open or there is none.
    pub fn wheel(&mut self, name: &str) -> Result<&mut WheelDevice, Unavailable> {
        get(
            &mut self.wheels,
            &self.failed,
            DeviceClass::SteeredWheel,
            name,
        )
    }

    /// The power cylinder `name`.
    ///
    /// # Errors
    /// [`Unavailable`] when it did not open or there is none.
    pub fn cylinder(&mut self, name: &str) -> Result<&mut CylinderDevice, Unavailable> {
        get(
            &mut self.cylinders,
            &self.failed,
            DeviceClass::PowerCylinder,
            name,
        )
    }

    /// The operator input `name`.
    ///
    /// # Errors
    /// [`Unavailable`] when it did not open or there is none.
    pub fn operator_input(&mut self, name: &str) -> Result<&mut OperatorInputDevice, Unavailable> {
        get(
            &mut self.operator_inputs,
            &self.failed,
            DeviceClass::OperatorInput,
            name,
        )
    }

    /// Takes the pan/tilt unit `name` out of the cell (to move it to a
    /// driver thread, say); later calls for it report
    /// [`Unavailable::NoSuchDevice`].
    ///
    /// # Errors
    /// As [`RealCell::pan_tilt`].
    pub fn take_pan_tilt(&mut self, name: &str) -> Result<PanTiltDevice, Unavailable> {
        take(
            &mut self.pan_tilts,
            &self.failed,
            DeviceClass::PanTilt,
            name,
        )
    }

    /// Takes the projector `name` out of the cell.
    ///
    /// # Errors
    /// As [`RealCell::projector`].
    pub fn take_projector(&mut self, name: &str) -> Result<ProjectorDevice, Unavailable> {
        take(
            &mut self.projectors,
            &self.failed,
            DeviceClass::Projector,
            name,
        )
    }

    /// Takes the camera `name` out of the cell.
    ///
    /// # Errors
    /// As [`RealCell::camera`].
    pub fn take_camera(&mut self, name: &str) -> Result<CameraDevice, Unavailable> {
        take(&mut self.cameras, &self.failed, DeviceClass::Camera, name)
    }

    /// Takes the force sensor `name` (behind its monitor) out of the cell.
    ///
    /// # Errors
    /// As [`RealCell::force_sensor`].
    pub fn take_force_sensor(&mut self, name: &str) -> Result<ForceSensorDevice, Unavailable> {
        take(
            &mut self.force_sensors,
            &self.failed,
            DeviceClass::ForceSensor,
            name,
        )
    }

    /// Takes the joint drive `name` out of the cell (a CANopen joint stays
    /// shared with its arm).
    ///
    /// # Errors
    /// As [`RealCell::servo`].
    pub fn take_servo(&mut self, name: &str) -> Result<ServoDevice, Unavailable> {
        take(&mut self.servos, &self.failed, DeviceClass::Servo, name)
    }

    /// Takes the arm `name` out of the cell.
    ///
    /// # Errors
    /// As [`RealCell::arm`].
    pub fn take_arm(&mut self, name: &str) -> Result<ArmDevice, Unavailable> {
        take(&mut self.arms, &self.failed, DeviceClass::Arm, name)
    }

    /// Takes the steered wheel `name` out of the cell.
    ///
    /// # Errors
    /// As [`RealCell::wheel`].
    pub fn take_wheel(&mut self, name: &str) -> Result<WheelDevice, Unavailable> {
        take(
            &mut self.wheels,
            &self.failed,
            DeviceClass::SteeredWheel,
            name,
        )
    }

    /// Takes the power cylinder `name` out of the cell.
    ///
    /// # Errors
    /// As [`RealCell::cylinder`].
    pub fn take_cylinder(&mut self, name: &str) -> Result<CylinderDevice, Unavailable> {
        take(
            &mut self.cylinders,
            &self.failed,
            DeviceClass::PowerCylinder,
            name,
        )
    }

    /// Takes the operator input `name` out of the cell.
    ///
    /// # Errors
    /// As [`RealCell::operator_input`].
    pub fn take_operator_input(&mut self, name: &str) -> Result<OperatorInputDevice, Unavailable> {
        take(
            &mut self.operator_inputs,
            &self.failed,
            DeviceClass::OperatorInput,
            name,
        )
    }

    /// The health of the device `name` of `class`.
    ///
    /// # Errors
    /// [`Unavailable`] when it did not open or there is none.
    pub fn health(&mut self, class: DeviceClass, name: &str) -> Result<Health, Unavailable> {
        Ok(match class {
            DeviceClass::Arm => self.arm(name)?.health(),
            DeviceClass::Servo => self.servo(name)?.health(),
            DeviceClass::PanTilt => self.pan_tilt(name)?.health(),
            DeviceClass::Projector => self.projector(name)?.health(),
            DeviceClass::Camera => self.camera(name)?.health(),
            DeviceClass::ForceSensor => self.force_sensor(name)?.health(),
            DeviceClass::SteeredWheel => self.wheel(name)?.health(),
            DeviceClass::PowerCylinder => self.cylinder(name)?.health(),
            DeviceClass::OperatorInput => self.operator_input(name)?.health(),
            _ => {
                return Err(Unavailable::NoSuchDevice {
                    class,
                    name: name.to_owned(),
                });
            }
        })
    }
}

// ----- the pacer --------------------------------------------------------------

/// Paces controllers on a real (or mixed) cell: [`Pacer::wait`] sleeps in
/// wall time, runs each CAN bus' cycle once per its SYNC period meanwhile,
/// and steps the simulated part by the time that passed.
#[derive(Debug, Clone)]
pub struct RealPacer {
    clock: MonotonicClock,
    sim: Option<SimCell>,
    /// Each bus' network, SYNC period and when it is next due.
    buses: Vec<(CanNetwork<CanLink>, Duration, Timestamp)>,
}

/// The longest a [`RealPacer`] sleeps at once.
const PACER_SLICE: Duration = Duration::from_millis(1);

impl Pacer for RealPacer {
    fn wait(&mut self, dt: Duration) {
        let start = self.clock.now();
        let end = start + dt;
        let mut stepped = start;
        loop {
            let now = self.clock.now();
            for (network, period, due) in &mut self.buses {
                if now >= *due {
                    // A failed cycle reaches the drivers through their
                    // ports; the pacer goes on.
                    let _ = network.cycle();
                    *due = now + *period;
                }
            }
            let now = self.clock.now();
            if let Some(sim) = &self.sim {
                let step = now.saturating_since(stepped);
                if !step.is_zero() {
                    sim.step(step);
                    stepped = now;
                }
            }
            if now >= end {
                break;
            }
            let next_bus = self
                .buses
                .iter()
                .map(|(_, _, due)| *due)
                .min()
                .unwrap_or(end)
                .min(end);
            let nap = next_bus.saturating_since(now).min(PACER_SLICE);
            std::thread::sleep(nap.max(Duration::from_micros(50)));
        }
    }

    fn now(&self) -> Timestamp {
        self.clock.now()
    }
}

// ----- assembly -----------------------------------------------------------------

/// The `canopen` transport of a backend's `interface`/`port`.
fn transport(interface: Option<&String>, port: Option<&String>) -> Option<CanTransport> {
    match (interface, port) {
        (Some(i), _) => Some(CanTransport::SocketCan(i.trim().to_owned())),
        (None, Some(p)) => Some(CanTransport::Slcan(p.trim().to_owned())),
        (None, None) => None,
    }
}

/// The CAN buses, opened on first use.
struct Buses {
    clock: MonotonicClock,
    open: BTreeMap<CanTransport, Result<CanBusHandle, Arc<CanLinkError>>>,
}

impl Buses {
    /// The network of `t` (opened at `bitrate` the first time), its SYNC
    /// period lowered to `period`.
    fn network(
        &mut self,
        device: &str,
        t: &CanTransport,
        bitrate: u32,
        period: Option<Duration>,
    ) -> Result<CanNetwork<CanLink>, OpenError> {
        let clock = self.clock;
        let entry = self.open.entry(t.clone()).or_insert_with(|| {
            open_link(t, bitrate, &clock)
                .map_err(Arc::new)
                .map(|link| CanBusHandle {
                    transport: t.clone(),
                    network: CanNetwork::new(link, clock, NetworkConfig::default()),
                    period: Duration::from_secs(1),
                    nodes: BTreeMap::new(),
                })
        });
        match entry {
            Ok(h) => {
                if let Some(p) = period {
                    h.period = h.period.min(p);
                }
                Ok(h.network.clone())
            }
            Err(e) => Err(OpenError::CanBus {
                device: device.to_owned(),
                transport: t.clone(),
                source: Arc::clone(e),
            }),
        }
    }
}

impl Buses {
    /// Records that node `node` of `t`'s bus is the device `name`.
    fn name_node(&mut self, t: &CanTransport, node: NodeId, name: &str) {
        if let Some(Ok(h)) = self.open.get_mut(t) {
            h.nodes.insert(node.get(), name.to_owned());
        }
    }
}

fn open_link(
    t: &CanTransport,
    bitrate: u32,
    clock: &MonotonicClock,
) -> Result<CanLink, CanLinkError> {
    match t {
        CanTransport::Slcan(path) => {
            let config = SlcanConfig {
                bitrate,
                ..SlcanConfig::default()
            };
            let port = serialport::new(path, config.serial_baud)
                .timeout(config.reply_timeout)
                .open_native()
                .map_err(|e| {
                    CanLinkError::Slcan(SlcanError::Disconnected {
                        what: "opening the serial port",
                        source: Some(io::Error::from(e)),
                    })
                })?;
            Slcan::with_clock(port, config, *clock)
                .map(CanLink::Slcan)
                .map_err(CanLinkError::Slcan)
        }
        CanTransport::SocketCan(iface) => SocketCan::open_with_clock(iface, *clock)
            .map(CanLink::SocketCan)
            .map_err(CanLinkError::SocketCan),
    }
}

/// A serial port as the serial drivers want it (8N1 at `baud`, read
/// timeout `timeout`).
fn open_serial(path: &str, baud: u32, timeout: Duration) -> Result<TTYPort, serialport::Error> {
    serialport::new(path, baud).timeout(timeout).open_native()
}

fn secs(s: f64) -> Duration {
    Duration::try_from_secs_f64(s).unwrap_or(Duration::ZERO)
}

fn scale(counts: f64) -> Result<Scale, String> {
    Scale::try_new(counts, 0).map_err(|e| e.to_string())
}

/// How long a node's TPDOs are waited for after a SYNC.
fn pdo_timeout(sync: Duration, heartbeat: Duration) -> Duration {
    (sync * 5)
        .max(MIN_PDO_TIMEOUT)
        .min(heartbeat.max(MIN_PDO_TIMEOUT))
}

/// What a CiA 402 drive of the cell is configured with.
struct DriveSpec {
    name: String,
    node: NodeId,
    position_counts: f64,
    velocity_counts: f64,
    rated_torque: f64,
    limits: JointLimits,
    heartbeat: Duration,
    sync: Duration,
    position_mode: PositionMode,
}

impl DriveSpec {
    fn config(&self) -> Result<Cia402Config, String> {
        Ok(Cia402Config {
            name: self.name.clone(),
            node_id: self.node,
            position: scale(self.position_counts)?,
            velocity: scale(self.velocity_counts)?,
            torque: scale(1000.0 / self.rated_torque)?,
            limits: self.limits,
            heartbeat_timeout: self.heartbeat,
            sdo_timeout: SDO_TIMEOUT,
            pdo_timeout: pdo_timeout(self.sync, self.heartbeat),
            position_mode: self.position_mode,
            velocity_mode: VelocityMode::CyclicSync,
            cycle: self.sync,
        })
    }
}

fn node(v: i64) -> Option<NodeId> {
    u8::try_from(v).ok().and_then(|n| NodeId::try_new(n).ok())
}

/// The object dictionary of `device`'s node `node` from the EDS or DCF at
/// `path` (none: no EDS configured).
fn load_eds(
    device: &str,
    path: Option<&Path>,
    node: NodeId,
) -> Result<Option<ObjectDictionary>, OpenError> {
    let Some(path) = path else { return Ok(None) };
    let bytes = std::fs::read(path).map_err(|source| OpenError::EdsUnreadable {
        device: device.to_owned(),
        path: path.to_owned(),
        source,
    })?;
    ObjectDictionary::parse_bytes(&bytes, Some(node))
        .map(Some)
        .map_err(|source| OpenError::Eds {
            device: device.to_owned(),
            path: path.to_owned(),
            source,
        })
}

/// Opens drive `spec` on `t`'s network, checked against the EDS at `eds`
/// when one is configured.
fn open_drive(
    buses: &mut Buses,
    t: &CanTransport,
    bitrate: u32,
    spec: &DriveSpec,
    eds: Option<&Path>,
) -> Result<CanDrive, OpenError> {
    let network = buses.network(&spec.name, t, bitrate, Some(spec.sync))?;
    let eds = load_eds(&spec.name, eds, spec.node)?;
    let drive_err = drive_error(&spec.name, spec.node, t);
    let config = spec.config().map_err(|detail| {
        drive_err(Cia402Error::InvalidConfig {
            device: spec.name.clone(),
            detail,
        })
    })?;
    let drive = Cia402Servo::open_on_network_with_eds(&network, config, buses.clock, eds.as_ref())
        .map_err(&drive_err)?;
    buses.name_node(t, spec.node, &spec.name);
    Ok(drive)
}

/// The config with its real devices left out, except those a simulated
/// device is mounted on (or measures), which become simulated stand-ins.
fn sim_part(config: &CellConfig) -> (CellConfig, bool) {
    let mut c = config.clone();
    // The real devices simulated ones refer to, to a fixed point (a
    // stand-in pan/tilt unit on a real arm needs the arm too).
    let mut needed: BTreeSet<String> = BTreeSet::new();
    loop {
        let before = needed.len();
        let keep = |name: &str, real: bool| !real || needed.contains(name);
        let mut refs = Vec::new();
        for p in &c.pan_tilt {
            let p = p.get_ref();
            if keep(p.name(), p.backend.get_ref().kind().is_real()) {
                refs.extend(p.mount.get_ref().reference().map(|r| r.get_ref().clone()));
            }
        }
        for p in &c.projector {
            let p = p.get_ref();
            if keep(p.name(), p.backend.get_ref().kind().is_real()) {
                refs.extend(p.mount.get_ref().reference().map(|r| r.get_ref().clone()));
            }
        }
        for p in &c.camera {
            let p = p.get_ref();
            if keep(p.name(), p.backend.get_ref().kind().is_real()) {
                refs.extend(p.mount.get_ref().reference().map(|r| r.get_ref().clone()));
            }
        }
        for f in &c.force_sensor {
            let f = f.get_ref();
            if !f.backend.get_ref().kind().is_real() {
                match f.measures.get_ref() {
                    MeasuresConfig::ArmWrist(arm) => refs.push(arm.clone()),
                    MeasuresConfig::CobotHandle => {
                        if let Some(cobot) = &c.cobot {
                            refs.push(cobot.get_ref().cylinder.get_ref().clone());
                        }
                    }
                    MeasuresConfig::Unloaded => {}
                }
            }
        }
        needed.extend(refs);
        if needed.len() == before {
            break;
        }
    }
    let mut any_sim = false;
    c.arm.retain_mut(|a| {
        let a = a.get_mut();
        if a.backend.get_ref().kind().is_real() {
            if !needed.contains(a.name()) {
                return false;
            }
            *a.backend.get_mut() = ArmBackend::Sim {
                joint: hotcell_sim::SimJointParams::default(),
            };
        } else {
            any_sim = true;
        }
        true
    });
    c.pan_tilt.retain_mut(|p| {
        let p = p.get_mut();
        if p.backend.get_ref().kind().is_real() {
            if !needed.contains(p.name()) {
                return false;
            }
            *p.backend.get_mut() = PanTiltBackend::Sim(hotcell_sim::SimPanTiltParams::default());
        } else {
            any_sim = true;
        }
        true
    });
    c.projector
        .retain(|p| !p.get_ref().backend.get_ref().kind().is_real());
    c.camera
        .retain(|p| !p.get_ref().backend.get_ref().kind().is_real());
    c.force_sensor
        .retain(|p| !p.get_ref().backend.get_ref().kind().is_real());
    c.operator_input
        .retain(|p| !p.get_ref().backend.get_ref().kind().is_real());
    any_sim |= !(c.projector.is_empty()
        && c.camera.is_empty()
        && c.force_sensor.is_empty()
        && c.operator_input.is_empty());
    if let Some(cobot) = &mut c.cobot {
        let cb = cobot.get_mut();
        if cb.backend.get_ref().kind().is_real() {
            if needed.contains(cb.cylinder.get_ref()) {
                *cb.backend.get_mut() = CobotBackend::Sim(hotcell_sim::SimCobotParams::default());
            } else {
                c.cobot = None;
            }
        } else {
            any_sim = true;
        }
    }
    (c, any_sim)
}

fn netft_config(name: &str, b: &NetftBackend) -> Result<NetFtConfig, String> {
    let address = b.socket_addr()?;
    // Without a range: what the wire's 32-bit counts can express.
    let wire = f64::from(i32::MAX);
    let f = b.force_range.unwrap_or(wire / b.counts_per_force);
    let t = b.torque_range.unwrap_or(wire / b.counts_per_torque);
    Ok(NetFtConfig {
        name: name.to_owned(),
        address,
        counts_per_force: b.counts_per_force,
        counts_per_torque: b.counts_per_torque,
        range: Wrench::from_parts(Vector3::repeat(f), Vector3::repeat(t)),
        rate: b.rate,
        timeout: secs(b.timeout),
        ..NetFtConfig::default()
    })
}

/// The [`OpenError::Drive`] of `device`, node `node` on `t`'s bus, for
/// the drive's error.
fn drive_error(
    device: &str,
    node: NodeId,
    t: &CanTransport,
) -> impl Fn(Cia402Error) -> OpenError + use<> {
    let (device, transport) = (device.to_owned(), t.clone());
    move |source| OpenError::Drive {
        device: device.clone(),
        node: node.get(),
        transport: transport.clone(),
        source,
    }
}

/// The [`OpenError::Camera`] of `device` at `path`, for the driver's error.
fn camera_error(device: &str, path: &str) -> impl FnOnce(CameraError) -> OpenError + use<> {
    let (device, path) = (device.to_owned(), path.to_owned());
    move |source| OpenError::Camera {
        device,
        path,
        source,
    }
}

/// A serial device's port: its path (trimmed), baud rate and read timeout.
struct SerialSpec {
    path: String,
    baud: u32,
    timeout: Duration,
}

impl SerialSpec {
    fn new(path: &str, baud: u32, timeout: Duration) -> Self {
        Self {
            path: path.trim().to_owned(),
            baud,
            timeout,
        }
    }

    /// Opens the port for `device`, then the driver on it with `driver`.
    fn open<D>(
        &self,
        device: &str,
        driver: impl FnOnce(TTYPort) -> Result<D, OpenError>,
    ) -> Result<D, OpenError> {
        open_serial(&self.path, self.baud, self.timeout)
            .map_err(|source| OpenError::SerialPort {
                device: device.to_owned(),
                port: self.path.clone(),
                source,
            })
            .and_then(driver)
    }

    /// How the driver reopens the port after a loss.
    fn reopener(&self) -> impl FnMut() -> io::Result<TTYPort> + Send + 'static + use<> {
        let (path, baud, timeout) = (self.path.clone(), self.baud, self.timeout);
        move || open_serial(&path, baud, timeout).map_err(io::Error::from)
    }
}

/// Files a device's open outcome: the device under its `name` in
/// `devices`, or why it did not open under its `name` in `failed`.
fn record<D>(
    devices: &mut BTreeMap<String, D>,
    failed: &mut BTreeMap<String, Arc<OpenError>>,
    name: &str,
    opened: Result<D, OpenError>,
) {
    match opened {
        Ok(d) => {
            devices.insert(name.to_owned(), d);
        }
        Err(e) => {
            failed.insert(name.to_owned(), Arc::new(e));
        }
    }
}

/// The simulated device `name`, taken by `get` from the simulated part
/// (none when the cell has none: the device is left out).
fn sim_device<D>(
    sim: Option<&SimCellHandle>,
    name: &str,
    get: impl FnOnce(&SimCellHandle) -> Result<D, SimError>,
) -> Option<Result<D, OpenError>> {
    sim.map(|s| {
        get(s).map_err(|source| OpenError::Sim {
            device: name.to_owned(),
            source,
        })
    })
}

/// Opens every device of `config`: the real ones with their drivers, the
/// simulated ones from the simulator (see the [module docs](self)).
///
/// # Errors
/// A [`ConfigError`] when the simulated part does not build or a value
/// does not convert (a config from [`crate::config::load`] has been
/// checked, so normally only what the simulator refuses). A device that
/// does not open is no error here: [`RealCell::failure`] says why.
#[allow(clippy::too_many_lines)]
pub fn open(config: &CellConfig) -> Result<RealCell, ConfigError> {
    let loc = |e: ValueError| config.locate(e);
    let clock = MonotonicClock::new();
    let (sim_config, any_sim) = sim_part(config);
    let sim = if any_sim {
        Some(build_sim(&sim_config)?)
    } else {
        None
    };
    let mut cell = RealCell {
        inventory: Inventory::from_config(config),
        clock,
        sim: None,
        buses: Vec::new(),
        pan_tilts: BTreeMap::new(),
        projectors: BTreeMap::new(),
        cameras: BTreeMap::new(),
        force_sensors: BTreeMap::new(),
        servos: BTreeMap::new(),
        arms: BTreeMap::new(),
        wheels: BTreeMap::new(),
        cylinders: BTreeMap::new(),
        operator_inputs: BTreeMap::new(),
        failed: BTreeMap::new(),
    };
    let mut failed: BTreeMap<String, Arc<OpenError>> = BTreeMap::new();
    let sim_err = |name: &str| {
        let name = name.to_owned();
        move |source: SimError| OpenError::Sim {
            device: name,
            source,
        }
    };
    let mut buses = Buses {
        clock,
        open: BTreeMap::new(),
    };

    // Pan/tilt units.
    for p in &config.pan_tilt {
        let p = p.get_ref();
        let name = p.name();
        let opened = match p.backend.get_ref() {
            PanTiltBackend::Sim(_) => sim_device(sim.as_ref(), name, |s| {
                s.sim().pan_tilt(name).map(PanTiltDevice::Sim)
            }),
            PanTiltBackend::PtuFlir(b) => {
                let limits = p.limits().map_err(loc)?;
                let cfg = FlirPtuConfig {
                    name: name.to_owned(),
                    reply_timeout: secs(b.reply_timeout),
                    max_acceleration: Some(limits.max_acceleration),
                    ..FlirPtuConfig::default()
                };
                let serial = SerialSpec::new(&b.port, b.baud, cfg.reply_timeout);
                Some(
                    serial
                        .open(name, |port| {
                            FlirPtu::open_with_clock(port, cfg, clock).map_err(|source| {
                                OpenError::FlirPtu {
                                    device: name.to_owned(),
                                    port: serial.path.clone(),
                                    source,
                                }
                            })
                        })
                        .map(|d| PanTiltDevice::Flir(d.reopen_with(serial.reopener()))),
                )
            }
            PanTiltBackend::PelcoD(b) => {
                let cfg = PelcoConfig {
                    name: name.to_owned(),
                    address: b.address,
                    limits: p.limits().map_err(loc)?,
                    reply_timeout: secs(b.reply_timeout),
                    ..PelcoConfig::default()
                };
                let serial = SerialSpec::new(&b.port, b.baud, cfg.reply_timeout);
                Some(
                    serial
                        .open(name, |port| {
                            PelcoD::open_with_clock(port, cfg, clock).map_err(|source| {
                                OpenError::PelcoD {
                                    device: name.to_owned(),
                                    port: serial.path.clone(),
                                    source,
                                }
                            })
                        })
                        .map(|d| PanTiltDevice::Pelco(d.reopen_with(serial.reopener()))),
                )
            }
        };
        let Some(opened) = opened else { continue };
        record(&mut cell.pan_tilts, &mut failed, name, opened);
    }

    // Cameras.
    for c in &config.camera {
        let c = c.get_ref();
        let name = c.name();
        let opened = match c.backend.get_ref() {
            CameraBackend::Sim(_) => sim_device(sim.as_ref(), name, |s| {
                s.sim().camera(name).map(CameraDevice::Sim)
            }),
            CameraBackend::V4l2(b) => {
                let pixel_format = b.pixel_format().map_err(|m| {
                    loc(ValueError::invalid(
                        c.backend.span(),
                        format!("camera `{name}`: {m}"),
                    ))
                })?;
                let cfg = V4l2Config {
                    name: name.to_owned(),
                    device: PathBuf::from(b.device.trim()),
                    request: Some(FormatRequest {
                        pixel_format,
                        width: b.width,
                        height: b.height,
                        frame_rate: b.fps,
                    }),
                    exposure: b.exposure.map(secs),
                    gain: b.gain,
                    gain_db_per_step: b.gain_db_per_step,
                    ..V4l2Config::default()
                };
                Some(
                    V4l2Camera::open_with_clock(cfg, clock)
                        .map(CameraDevice::V4l2)
                        .map_err(camera_error(name, &b.device)),
                )
            }
            CameraBackend::File(b) => {
                let cfg = FileCameraConfig {
                    name: name.to_owned(),
                    path: PathBuf::from(b.path.trim()),
                    fps: b.fps,
                };
                Some(
                    FileCamera::open_with_clock(cfg, clock)
                        .map(CameraDevice::File)
                        .map_err(camera_error(name, &b.path)),
                )
            }
        };
        let Some(opened) = opened else { continue };
        record(&mut cell.cameras, &mut failed, name, opened);
    }

    // Force sensors.
    for f in &config.force_sensor {
        let f = f.get_ref();
        let name = f.name();
        let opened = match f.backend.get_ref() {
            ForceBackend::Sim(_) => sim_device(sim.as_ref(), name, |s| {
                s.monitored_force_sensor(name).map(ForceSensorDevice::Sim)
            }),
            ForceBackend::Netft(b) => {
                let cfg = netft_config(name, b).map_err(|m| {
                    loc(ValueError::invalid(
                        f.backend.span(),
                        format!("force_sensor `{name}`: {m}"),
                    ))
                })?;
                let detector = f.monitor.get_ref().detector().map_err(loc)?;
                let address = cfg.address;
                Some(
                    NetFt::open_with_clock(cfg, clock)
                        .map(|d| ForceSensorDevice::Netft(Monitored::new(d, clock, detector)))
                        .map_err(|source| OpenError::NetFt {
                            device: name.to_owned(),
                            address,
                            source,
                        }),
                )
            }
        };
        let Some(opened) = opened else { continue };
        record(&mut cell.force_sensors, &mut failed, name, opened);
    }

    // Operator inputs.
    for o in &config.operator_input {
        let o = o.get_ref();
        let name = o.name();
        let opened = match o.backend.get_ref() {
            OperatorInputBackend::Sim(_) => sim_device(sim.as_ref(), name, |s| {
                s.sim().operator_input(name).map(OperatorInputDevice::Sim)
            }),
            OperatorInputBackend::Evdev(_) => o.evdev_config().map_err(loc)?.map(|cfg| {
                EvdevInput::open_with_clock(cfg, clock)
                    .map(OperatorInputDevice::Evdev)
                    .map_err(|source| OpenError::Evdev {
                        device: name.to_owned(),
                        source,
                    })
            }),
            // Not a device of its own: the cobot master is assembled from
            // the [cobot]'s wheels, cylinder and handle sensor.
            OperatorInputBackend::Cobot(_) => None,
        };
        let Some(opened) = opened else { continue };
        record(&mut cell.operator_inputs, &mut failed, name, opened);
    }

    // Arms and their joints.
    for a in &config.arm {
        let a = a.get_ref();
        let name = a.name();
        match a.backend.get_ref() {
            ArmBackend::Sim { .. } => {
                let Some(s) = &sim else { continue };
                for j in a.joints.get_ref() {
                    let j = j.get_ref().name.get_ref();
                    let opened = s.sim().servo(j).map(ServoDevice::Sim);
                    record(&mut cell.servos, &mut failed, j, opened.map_err(sim_err(j)));
                }
                let opened = s.sim().arm(name).map(ArmDevice::Sim);
                record(
                    &mut cell.arms,
                    &mut failed,
                    name,
                    opened.map_err(sim_err(name)),
                );
            }
            ArmBackend::Canopen(b) => {
                let t = transport(b.interface.as_ref(), b.port.as_ref());
                let eds = b.eds.as_deref().map(|p| config.eds_path(p));
                let mut joints = Vec::new();
                let mut first_failure = None;
                for (j, id) in a.joints.get_ref().iter().zip(&b.node_ids) {
                    let j = j.get_ref();
                    let jname = j.name.get_ref().clone();
                    let limits = j.limits().map_err(loc)?;
                    let (Some(t), Some(node)) = (&t, node(*id)) else {
                        continue;
                    };
                    let spec = DriveSpec {
                        name: jname.clone(),
                        node,
                        position_counts: b.counts_per_unit,
                        velocity_counts: b.velocity_counts_per_unit.unwrap_or(b.counts_per_unit),
                        rated_torque: b.rated_torque.unwrap_or(limits.max_effort),
                        limits,
                        heartbeat: secs(b.heartbeat),
                        sync: secs(b.sync_period),
                        position_mode: PositionMode::Profile,
                    };
                    match open_drive(&mut buses, t, b.bitrate, &spec, eds.as_deref()) {
                        Ok(d) => {
                            let s = CanServo::new(d);
                            joints.push(s.clone());
                            cell.servos.insert(jname, ServoDevice::Canopen(s));
                        }
                        Err(e) => {
                            let e = Arc::new(e);
                            first_failure.get_or_insert_with(|| (jname.clone(), Arc::clone(&e)));
                            failed.insert(jname, e);
                        }
                    }
                }
                let arm = match first_failure {
                    Some((joint, source)) => Err(OpenError::Joint {
                        device: name.to_owned(),
                        joint,
                        source,
                    }),
                    None => CanopenArm::try_new(name, a.chain().map_err(loc)?, joints),
                };
                record(
                    &mut cell.arms,
                    &mut failed,
                    name,
                    arm.map(ArmDevice::Canopen),
                );
            }
        }
    }

    // Projectors (after the drives: a laser driver's RPDOs are events).
    for p in &config.projector {
        let p = p.get_ref();
        let name = p.name();
        let opened = match p.backend.get_ref() {
            ProjectorBackend::Sim {} => sim_device(sim.as_ref(), name, |s| {
                s.sim().projector(name).map(ProjectorDevice::Sim)
            }),
            ProjectorBackend::Canopen(b) => {
                let (Some(t), Some(node)) = (
                    transport(b.interface.as_ref(), b.port.as_ref()),
                    node(b.node_id),
                ) else {
                    continue;
                };
                let pattern = p.pattern().map_err(loc)?;
                let heartbeat = secs(b.heartbeat);
                let io_err = |source: Cia401Error| OpenError::IoNode {
                    device: name.to_owned(),
                    node: node.get(),
                    transport: t.clone(),
                    source,
                };
                let opened = buses
                    .network(name, &t, b.bitrate, None)
                    .and_then(|network| {
                        let port = network
                            .port(
                                node,
                                NodeOptions {
                                    heartbeat_timeout: Some(heartbeat),
                                },
                            )
                            .map_err(|e| {
                                io_err(Cia401Error::InvalidConfig {
                                    device: name.to_owned(),
                                    detail: e.to_string(),
                                })
                            })?;
                        let cfg = Cia401Config {
                            name: name.to_owned(),
                            node_id: node,
                            heartbeat_timeout: heartbeat,
                            sdo_timeout: SDO_TIMEOUT,
                        };
                        let eds = b.eds.as_deref().map(|p| config.eds_path(p));
                        let eds = load_eds(name, eds.as_deref(), node)?;
                        let io = Cia401Node::open_with_eds(port, cfg, clock, eds.as_ref())
                            .map_err(io_err)?;
                        buses.name_node(&t, node, name);
                        let wiring = LaserWiring {
                            enable_group: b.enable_group,
                            enable_bit: b.enable_bit,
                            intensity_channel: b.intensity_channel,
                            full_scale: i16::try_from(b.full_scale).unwrap_or(i16::MAX),
                        };
                        Cia401Projector::new(io, wiring, pattern)
                            .map(ProjectorDevice::Canopen)
                            .map_err(io_err)
                    });
                Some(opened)
            }
        };
        let Some(opened) = opened else { continue };
        record(&mut cell.projectors, &mut failed, name, opened);
    }

    // The cobot.
    if let Some(c) = &config.cobot {
        let c = c.get_ref();
        let wheel_names = c.wheel_names().map_err(loc)?;
        let cyl = c.cylinder.get_ref().clone();
        match c.backend.get_ref() {
            CobotBackend::Sim(_) => {
                if let Some(s) = &sim {
                    for w in &wheel_names {
                        let opened = s.sim().wheel(w).map(WheelDevice::Sim);
                        record(&mut cell.wheels, &mut failed, w, opened.map_err(sim_err(w)));
                    }
                    let opened = s.sim().cylinder(&cyl).map(CylinderDevice::Sim);
                    record(
                        &mut cell.cylinders,
                        &mut failed,
                        &cyl,
                        opened.map_err(sim_err(&cyl)),
                    );
                }
            }
            CobotBackend::Canopen(b) => {
                let steering = c.steering_limits().map_err(loc)?;
                let cyl_limits = c.cylinder_limits().map_err(loc)?;
                let heartbeat = secs(b.heartbeat);
                let sync = secs(b.sync_period);
                let eds = b.eds.as_deref().map(|p| config.eds_path(p));
                if let Some(t) = transport(b.interface.as_ref(), b.port.as_ref()) {
                    for (w, id) in wheel_names.iter().zip(&b.wheel_node_ids) {
                        let Some(node) = node(*id) else { continue };
                        let spec = DriveSpec {
                            name: w.clone(),
                            node,
                            position_counts: b.steering_counts_per_rad,
                            velocity_counts: b.steering_counts_per_rad,
                            rated_torque: 1.0,
                            limits: JointLimits {
                                position: steering.angle,
                                max_velocity: steering.max_rate,
                                // The drive's own profile: the master's
                                // rate limit shapes the set-points.
                                max_acceleration: 1e3 * steering.max_rate,
                                max_effort: 1.0,
                            },
                            heartbeat,
                            sync,
                            position_mode: PositionMode::CyclicSync,
                        };
                        let drive = open_drive(&mut buses, &t, b.bitrate, &spec, eds.as_deref());
                        let opened = drive
                            .and_then(|d| Cia402Wheel::new(d).map_err(drive_error(w, node, &t)));
                        record(
                            &mut cell.wheels,
                            &mut failed,
                            w,
                            opened.map(WheelDevice::Canopen),
                        );
                    }
                    if let Some(node) = node(b.cylinder_node_id) {
                        // The cylinder turns without end: the travel is
                        // what 32-bit counts can express.
                        let turns = 0.99 * f64::from(i32::MAX) / b.cylinder_counts_per_rad;
                        let opened = Bounds::try_new(-turns, turns)
                            .map_err(|e| e.to_string())
                            .map(|position| DriveSpec {
                                name: cyl.clone(),
                                node,
                                position_counts: b.cylinder_counts_per_rad,
                                velocity_counts: b.cylinder_counts_per_rad,
                                rated_torque: 1.0,
                                limits: JointLimits {
                                    position,
                                    max_velocity: cyl_limits.max_velocity,
                                    max_acceleration: cyl_limits.max_acceleration,
                                    max_effort: 1.0,
                                },
                                heartbeat,
                                sync,
                                position_mode: PositionMode::CyclicSync,
                            })
                            .map_err(|detail| {
                                drive_error(&cyl, node, &t)(Cia402Error::InvalidConfig {
                                    device: cyl.clone(),
                                    detail,
                                })
                            })
                            .and_then(|spec| {
                                open_drive(&mut buses, &t, b.bitrate, &spec, eds.as_deref())
                            })
                            .and_then(|d| {
                                Cia402Cylinder::new(d).map_err(drive_error(&cyl, node, &t))
                            })
                            .map(CylinderDevice::Canopen);
                        record(&mut cell.cylinders, &mut failed, &cyl, opened);
                    }
                }
            }
        }
    }

    cell.buses = buses.open.into_values().filter_map(Result::ok).collect();
    cell.failed = failed;
    cell.sim = sim;
    Ok(cell)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;

    const REAL_CELL: &str = include_str!("../../config/example-real-cell.toml");

    #[test]
    fn the_sim_part_keeps_stand_ins_for_what_sim_devices_are_mounted_on() {
        let config = crate::config::parse(REAL_CELL, "example-real-cell.toml").unwrap();
        let (sim, any) = sim_part(&config);
        assert!(any);
        assert!(!sim.has_real_backends());
        // The sim wrist pan/tilt is on the real arm: the arm stays, simulated.
        assert_eq!(sim.arm.len(), 1);
        // sl-base-pt is a FLIR PTU carrying a sim camera: a stand-in.
        assert!(sim.device("sl-base-pt").is_some());
        // Real projectors, force sensors and the evdev input are left out.
        assert!(sim.projector.is_empty());
        assert!(sim.force_sensor.is_empty());
        assert!(sim.operator_input.is_empty());
        assert!(sim.cobot.is_none());
        build_sim(&sim).unwrap();
    }

    /// The daemon moves devices to driver threads and the pacer to its loop.
    #[test]
    fn devices_and_the_pacer_can_move_to_other_threads() {
        fn send<T: Send + 'static>() {}
        send::<PanTiltDevice>();
        send::<ProjectorDevice>();
        send::<CameraDevice>();
        send::<ForceSensorDevice>();
        send::<ServoDevice>();
        send::<ArmDevice>();
        send::<WheelDevice>();
        send::<CylinderDevice>();
        send::<OperatorInputDevice>();
        send::<RealPacer>();
        send::<CanBusHandle>();
    }

    #[test]
    fn devices_that_do_not_open_are_named_with_why() {
        let text = REAL_CELL
            .replace("/dev/ttyUSB0", "/nonexistent/hotcell-tty")
            .replace(
                "interface = \"can-arm\"",
                "port = \"/nonexistent/hotcell-slcan\"",
            );
        let config = crate::config::parse(&text, "example-real-cell.toml").unwrap();
        let mut cell = open(&config).unwrap();
        let e = cell.pan_tilt("sl-base-pt").unwrap_err();
        let text = error_chain(&e);
        assert!(
            text.contains("sl-base-pt: serial port `/nonexistent/hotcell-tty` does not open"),
            "{text}"
        );
        assert_eq!(e.kind(), ErrorKind::Disconnected);
        let e = error_chain(&cell.servo("arm-j3").unwrap_err());
        assert!(
            e.contains("arm-j3: CAN bus slcan port `/nonexistent/hotcell-slcan` does not open"),
            "{e}"
        );
        let e = error_chain(&cell.arm("arm").unwrap_err());
        assert!(e.starts_with("arm: joint `arm-j1` did not open"), "{e}");
        // The simulated devices are there.
        assert!(cell.pan_tilt("sl-wrist-pt").is_ok());
        assert!(cell.camera("sl-base-camera").is_ok());
        assert!(matches!(
            cell.camera("nope"),
            Err(Unavailable::NoSuchDevice { .. })
        ));
        // Taken out, a device is no longer the cell's; a failed one stays
        // its failure.
        assert!(cell.take_camera("sl-base-camera").is_ok());
        assert!(matches!(
            cell.camera("sl-base-camera"),
            Err(Unavailable::NoSuchDevice { .. })
        ));
        assert!(matches!(
            cell.take_arm("arm"),
            Err(Unavailable::NotOpened(_))
        ));
        assert!(cell.buses().is_empty());
    }
}
