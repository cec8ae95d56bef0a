//! The typed cell config: every device of a cell, its limits, where it is
//! mounted and which backend drives it, read from one TOML file.
//!
//! [`load`] reads a file and [`parse`] a string; both check the whole cell
//! (limits, names, references) and report any problem as a [`ConfigError`]
//! that names the file, the line and the column of the offending value and
//! what was expected:
//!
//! ```text
//! config/bad.toml:12:8: unknown backend kind `canopen-x` for pan_tilt `pt-base`, expected one of: sim
//! ```
//!
//! # Format
//!
//! Units are SI throughout (m, rad, s, N, N·m); angles are always radians.
//! A pose is `{ xyz = [x, y, z], rpy = [roll, pitch, yaw] }` with
//! `R = Rz(yaw)·Ry(pitch)·Rx(roll)`, and is named for its frames
//! (`world_from_base` places the base frame in the world frame).
//!
//! | table | what |
//! |---|---|
//! | `[cell]` | `name`, `seed` (the simulator's noise seed, default 0), `physics_step` (s, default 0.001) |
//! | `[[arm]]` | a serial arm: standard DH `joints`, `world_from_base`, `flange_from_tool`, an optional `tool` |
//! | `[[pan_tilt]]` | a pan/tilt unit: `mount`, travel/speed/acceleration `limits`, `initial` |
//! | `[[projector]]` | a structured-light projector: `mount`, dot-grid `pattern` |
//! | `[[camera]]` | a camera: `mount`, `intrinsics` |
//! | `[[force_sensor]]` | a 6-axis F/T sensor: what it `measures`, its staleness `monitor` |
//! | `[cobot]` | the cobotic hand controller: platform `geometry`, six `wheels`, the power `cylinder` |
//! | `[[scene]]` | simulated geometry: planes, boxes, cylinders, spheres |
//! | `[operator]` | the simulated operator |
//! | `[inspection]` | the structured-light scan that finds the work piece: `sensor`, `radius`, `depth`, `pan`, `tilt` ranges, `overlap` |
//! | `[[fault]]` | faults to inject into simulated devices |
//! | `[[operator_input]]` | a master input device (the operator's `[v_m; Ω_m]`): `kind = "sim"` (the simulated operator's hand), `kind = "evdev"` (a SpaceMouse or joystick through Linux evdev) or `kind = "cobot"` (the `[cobot]` in free mode, its handle's velocity) |
//! | `[recording]` | how `hotcell run` records every run: `directory`, `keep`, `compression`, `enabled` ([`RecordingSection`]) |
//!
//! Every device has a `name` unique in the whole cell (arm joints, cobot
//! wheels and the cylinder included) and a `backend` table chosen by its
//! `kind`: every class has `kind = "sim"` (the simulator, whose parameters
//! follow `kind`, all optional); pan/tilt units also have `kind =
//! "ptu-flir"` (a FLIR PTU on a serial port) and `kind = "pelco-d"` (a
//! Pelco-D unit on a serial port) and force sensors `kind = "netft"` (an
//! ATI Net F/T over UDP) and cameras `kind = "v4l2"` (a V4L2 camera) and
//! `kind = "file"` (recorded images). More real backends (`canopen`, …) will be
//! further kinds of the same table. A config
//! with real backends checks like any other, but only the simulator can be
//! assembled today ([`crate::cell::build_sim`] refuses real backends).
//!
//! ## Mounts
//!
//! Pan/tilt units, projectors and cameras have a `mount`, a table with
//! exactly one of these keys:
//!
//! ```toml
//! mount = { world = { xyz = [0.0, 0.5, 0.9], rpy = [0.0, 0.0, 0.0] } }         # world_from_device
//! mount = { arm-flange = "arm", pose = { xyz = [0, 0.1, 0], rpy = [0, -1.5707963267948966, 0] } }  # flange_from_device
//! mount = { arm-tool = "arm", pose = { xyz = [0, 0.12, 0], rpy = [0, 0, 0] } }  # tool_from_device
//! mount = { pan-tilt = "sl-base-pt", pose = { xyz = [0, 0.06, 0], rpy = [-1.5707963267948966, 0, -1.5707963267948966] } }  # head_from_device
//! ```
//!
//! A pan/tilt head frame has x forward, z up at pan = tilt = 0; cameras and
//! projectors use the optical convention (z along the optical axis, x
//! right, y down), so `rpy = [-π/2, 0, -π/2]` points a device's optical
//! axis along the head's x axis.
//!
//! ## A small cell
//!
//! ```toml
//! [cell]
//! name = "bench"
//! seed = 7
//!
//! [[pan_tilt]]
//! name = "pt"
//! mount = { world = { xyz = [0.0, 0.0, 1.0], rpy = [0.0, 0.0, 0.0] } }
//! limits = { pan = [-2.7, 2.7], tilt = [-0.8, 0.5], max_speed = [1.0, 1.0], max_acceleration = [4.0, 4.0] }
//! initial = [0.0, 0.0]
//! backend = { kind = "sim" }
//!
//! [[camera]]
//! name = "cam"
//! mount = { pan-tilt = "pt", pose = { xyz = [0.0, 0.06, 0.0], rpy = [-1.5707963267948966, 0.0, -1.5707963267948966] } }
//! intrinsics = { width = 640, height = 480, fx = 550.0, fy = 550.0, cx = 319.5, cy = 239.5 }
//! backend = { kind = "sim", frame_rate = 30.0 }
//!
//! [[force_sensor]]
//! name = "spare-ft"
//! measures = "unloaded"            # or "cobot-handle", or { arm-wrist = "arm" }
//! monitor = { max_age = 0.01, max_repeats = 50 }
//! backend = { kind = "sim" }
//!
//! [[fault]]
//! device = "cam"
//! kind = "latency"                 # disconnect, timeout, latency, stuck, noise-burst, nan, device-fault
//! delay = 0.2                      # latency: delay (s); noise-burst: sigma; device-fault: code
//! at = 5.0
//! duration = 1.0
//! ```
//!
//! `config/README.md` in the repository describes every key.

mod canopen;
mod context;
mod error;
mod validate;

#[cfg(test)]
mod tests;

use core::fmt;
use core::ops::Range;
use core::time::Duration;
use std::path::Path;

use hotcell_hal::DeviceClass;
use hotcell_hal::monitor::StaleDetector;
use hotcell_kinematics::chain::JointKind;
use hotcell_sim::{
    OperatorParams, SawParams, SimCameraParams, SimCobotParams, SimForceParams, SimJointParams,
    SimOperatorInputParams, SimPanTiltParams,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use serde::Deserialize;
use toml::Spanned;

pub use canopen::{
    CANOPEN_BITRATES, CanTransport, CanopenArmBackend, CanopenCobotBackend, CanopenProjectorBackend,
};
pub use error::{ConfigError, ConfigErrorKind, Location, ValueError};

use error::Source;

/// Reads and checks the cell config at `path`.
///
/// # Errors
/// [`ConfigError::Io`] when the file cannot be read, a
/// [`ConfigErrorKind::Syntax`] error at the first byte that is not UTF-8,
/// otherwise as [`parse`].
pub fn load(path: impl AsRef<Path>) -> Result<CellConfig, ConfigError> {
    let path = path.as_ref();
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| ConfigError::Io {
        file: file.clone(),
        source,
    })?;
    let text = String::from_utf8(bytes).map_err(|e| {
        let valid = e.utf8_error().valid_up_to();
        let prefix = String::from_utf8_lossy(&e.as_bytes()[..valid]);
        Source::new(&file, &prefix).error(
            ConfigErrorKind::Syntax,
            &(valid..valid),
            "invalid TOML: the file is not UTF-8 text",
        )
    })?;
    parse(&text, &file)
}

/// Parses and checks a cell config; `file_name` is used in error messages.
///
/// # Errors
/// A [`ConfigError::Invalid`] naming `file_name`, the line and the column:
/// [`ConfigErrorKind::Syntax`] for text that is not TOML, the schema kinds
/// (unknown field or variant, missing field, invalid type) for a document
/// that does not follow the format, and the semantic kinds (invalid value,
/// duplicate name, unknown reference) for a cell that does not make sense.
pub fn parse(text: &str, file_name: &str) -> Result<CellConfig, ConfigError> {
    let source = Source::new(file_name, text);
    if let Err(e) = toml::de::DeTable::parse(text) {
        return Err(context::syntax_error(&source, &e));
    }
    let doc: Document = toml::from_str(text).map_err(|e| context::de_error(&source, &e))?;
    let config = doc.into_config(source);
    config.validate().map_err(|e| config.locate(e))?;
    Ok(config)
}

/// A whole cell, as read from its config file.
///
/// Only [`parse`] and [`load`] make one, so a `CellConfig` has always been
/// checked; the conversions to HAL types on its parts
/// ([`PanTiltConfig::limits`], …) then succeed, but still return a
/// [`ValueError`] rather than panic (the fields are public and may have
/// been changed since).
#[derive(Debug, Clone)]
pub struct CellConfig {
    /// `[cell]`: the cell itself.
    pub cell: Spanned<CellSection>,
    /// `[[arm]]`: the arms.
    pub arm: Vec<Spanned<ArmConfig>>,
    /// `[[pan_tilt]]`: the pan/tilt units.
    pub pan_tilt: Vec<Spanned<PanTiltConfig>>,
    /// `[[projector]]`: the structured-light projectors.
    pub projector: Vec<Spanned<ProjectorConfig>>,
    /// `[[camera]]`: the cameras.
    pub camera: Vec<Spanned<CameraConfig>>,
    /// `[[force_sensor]]`: the force/torque sensors.
    pub force_sensor: Vec<Spanned<ForceSensorConfig>>,
    /// `[cobot]`: the cobotic hand controller, if the cell has one.
    pub cobot: Option<Spanned<CobotConfig>>,
    /// `[[scene]]`: the simulated geometry.
    pub scene: Vec<Spanned<ScenePrimitiveConfig>>,
    /// `[operator]`: the simulated operator (defaults when absent).
    pub operator: Option<Spanned<OperatorParams>>,
    /// `[inspection]`: where the structured-light scan searches for the
    /// work piece (defaults when absent).
    pub inspection: Option<Spanned<InspectionSection>>,
    /// `[[fault]]`: faults to inject into simulated devices.
    pub fault: Vec<Spanned<FaultConfig>>,
    /// `[[operator_input]]`: the master input devices.
    pub operator_input: Vec<Spanned<OperatorInputConfig>>,
    /// `[recording]`: how the daemon records its runs (absent: it records
    /// only when asked on its command line).
    pub recording: Option<Spanned<RecordingSection>>,
    source: Source,
}

/// The file as serde reads it, before it is checked and becomes a
/// [`CellConfig`] (which has no `Deserialize`, so it cannot be made
/// unchecked).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Document {
    cell: Spanned<CellSection>,
    #[serde(default)]
    arm: Vec<Spanned<ArmConfig>>,
    #[serde(default)]
    pan_tilt: Vec<Spanned<PanTiltConfig>>,
    #[serde(default)]
    projector: Vec<Spanned<ProjectorConfig>>,
    #[serde(default)]
    camera: Vec<Spanned<CameraConfig>>,
    #[serde(default)]
    force_sensor: Vec<Spanned<ForceSensorConfig>>,
    #[serde(default)]
    cobot: Option<Spanned<CobotConfig>>,
    #[serde(default)]
    scene: Vec<Spanned<ScenePrimitiveConfig>>,
    #[serde(default)]
    operator: Option<Spanned<OperatorParams>>,
    #[serde(default)]
    inspection: Option<Spanned<InspectionSection>>,
    #[serde(default)]
    fault: Vec<Spanned<FaultConfig>>,
    #[serde(default)]
    operator_input: Vec<Spanned<OperatorInputConfig>>,
    #[serde(default)]
    recording: Option<Spanned<RecordingSection>>,
}

impl Document {
    fn into_config(self, source: Source) -> CellConfig {
        CellConfig {
            cell: self.cell,
            arm: self.arm,
            pan_tilt: self.pan_tilt,
            projector: self.projector,
            camera: self.camera,
            force_sensor: self.force_sensor,
            cobot: self.cobot,
            scene: self.scene,
            operator: self.operator,
            inspection: self.inspection,
            fault: self.fault,
            operator_input: self.operator_input,
            recording: self.recording,
            source,
        }
    }
}

/// One device a config declares.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceDecl<'a> {
    /// Its name, with its span in the file.
    pub name: &'a Spanned<String>,
    /// Its class.
    pub class: DeviceClass,
    /// The backend that drives it.
    pub backend: BackendKind,
}

impl CellConfig {
    /// The cell's name.
    #[must_use]
    pub fn name(&self) -> &str {
        &self.cell.get_ref().name
    }

    /// The file the config was read from (as given to [`parse`]).
    #[must_use]
    pub fn file(&self) -> &str {
        self.source.file()
    }

    /// The 1-based line and column of byte `offset` of the file.
    #[must_use]
    pub fn location(&self, offset: usize) -> Location {
        self.source.location(offset)
    }

    /// A [`ValueError`] of this config as a [`ConfigError`] naming the file,
    /// line and column.
    #[must_use]
    pub fn locate(&self, e: ValueError) -> ConfigError {
        self.source.value_error(e)
    }

    /// An error of `kind` at the start of `span`.
    #[must_use]
    pub fn error_at(
        &self,
        kind: ConfigErrorKind,
        span: &Range<usize>,
        message: impl Into<String>,
    ) -> ConfigError {
        self.source.error(kind, span, message)
    }

    /// Every device, in build order: each arm followed by its joint drives,
    /// then pan/tilt units, projectors, cameras, force sensors, the cobot's
    /// wheels and its power cylinder, the operator input devices.
    #[must_use]
    pub fn devices(&self) -> Vec<DeviceDecl<'_>> {
        let mut out = Vec::new();
        let decl = |name, class, backend| DeviceDecl {
            name,
            class,
            backend,
        };
        for a in &self.arm {
            let a = a.get_ref();
            let b = a.backend.get_ref().kind();
            out.push(decl(&a.name, DeviceClass::Arm, b));
            out.extend(
                a.joints
                    .get_ref()
                    .iter()
                    .map(|j| decl(&j.get_ref().name, DeviceClass::Servo, b)),
            );
        }
        for p in &self.pan_tilt {
            let p = p.get_ref();
            out.push(decl(
                &p.name,
                DeviceClass::PanTilt,
                p.backend.get_ref().kind(),
            ));
        }
        for p in &self.projector {
            let p = p.get_ref();
            out.push(decl(
                &p.name,
                DeviceClass::Projector,
                p.backend.get_ref().kind(),
            ));
        }
        for c in &self.camera {
            let c = c.get_ref();
            out.push(decl(
                &c.name,
                DeviceClass::Camera,
                c.backend.get_ref().kind(),
            ));
        }
        for f in &self.force_sensor {
            let f = f.get_ref();
            out.push(decl(
                &f.name,
                DeviceClass::ForceSensor,
                f.backend.get_ref().kind(),
            ));
        }
        if let Some(c) = &self.cobot {
            let c = c.get_ref();
            let b = c.backend.get_ref().kind();
            out.extend(
                c.wheels
                    .get_ref()
                    .iter()
                    .map(|w| decl(w, DeviceClass::SteeredWheel, b)),
            );
            out.push(decl(&c.cylinder, DeviceClass::PowerCylinder, b));
        }
        for o in &self.operator_input {
            let o = o.get_ref();
            let backend = match (o.backend.get_ref(), &self.cobot) {
                (OperatorInputBackend::Cobot(_), Some(c)) => c.get_ref().backend.get_ref().kind(),
                (b, _) => b.kind(),
            };
            out.push(decl(&o.name, DeviceClass::OperatorInput, backend));
        }
        out
    }

    /// Whether any device has a real (not simulated) backend.
    #[must_use]
    pub fn has_real_backends(&self) -> bool {
        self.devices().iter().any(|d| d.backend.is_real())
    }

    /// The device named `name`.
    #[must_use]
    pub fn device(&self, name: &str) -> Option<DeviceDecl<'_>> {
        self.devices()
            .into_iter()
            .find(|d| d.name.get_ref() == name)
    }

    /// The simulator's noise seed.
    #[must_use]
    pub fn seed(&self) -> u64 {
        self.cell.get_ref().seed
    }

    /// The simulator's physics step.
    ///
    /// # Errors
    /// [`ValueError`] when the step is not in (0, 0.1] s.
    pub fn physics_step(&self) -> Result<Duration, ValueError> {
        let step = &self.cell.get_ref().physics_step;
        let v = *step.get_ref();
        if !(v.is_finite() && v > 0.0 && v <= 0.1) {
            return Err(ValueError::invalid(
                step.span(),
                format!("physics_step {v} s must be in (0, 0.1]"),
            ));
        }
        Ok(Duration::from_secs_f64(v))
    }

    /// The simulated operator's parameters (defaults when `[operator]` is
    /// absent).
    #[must_use]
    pub fn operator_params(&self) -> OperatorParams {
        self.operator
            .as_ref()
            .map(|o| *o.get_ref())
            .unwrap_or_default()
    }
}

/// `[cell]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellSection {
    /// The cell's name.
    pub name: String,
    /// The simulator's noise seed.
    #[serde(default)]
    pub seed: u64,
    /// The simulator's physics step, s.
    #[serde(default = "default_physics_step")]
    pub physics_step: Spanned<f64>,
}

fn default_physics_step() -> Spanned<f64> {
    Spanned::new(0..0, 0.001)
}

/// Which backend drives a device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum BackendKind {
    /// The simulator ([`hotcell_sim`]).
    Sim,
    /// A FLIR (Directed Perception) PTU on a serial port
    /// ([`hotcell_drivers::ptu::FlirPtu`]).
    PtuFlir,
    /// A Pelco-D pan/tilt unit on a serial port
    /// ([`hotcell_drivers::pelco::PelcoD`]).
    PelcoD,
    /// An ATI Net F/T over UDP ([`hotcell_drivers::netft::NetFt`]).
    Netft,
    /// A V4L2 camera through OpenCV ([`hotcell_drivers::v4l2::V4l2Camera`]).
    V4l2,
    /// A replay of recorded images ([`hotcell_drivers::v4l2::FileCamera`]).
    File,
    /// CANopen nodes: CiA 402 drives ([`hotcell_drivers::cia402`]), CiA 401
    /// I/O nodes ([`hotcell_drivers::cia401`]).
    Canopen,
    /// A Linux evdev input device: a SpaceMouse or a joystick
    /// ([`hotcell_drivers::evdev::EvdevInput`]).
    Evdev,
}

impl BackendKind {
    /// The backend's `kind` as the config spells it.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Sim => "sim",
            Self::PtuFlir => "ptu-flir",
            Self::PelcoD => "pelco-d",
            Self::Netft => "netft",
            Self::V4l2 => "v4l2",
            Self::File => "file",
            Self::Canopen => "canopen",
            Self::Evdev => "evdev",
        }
    }

    /// Whether this is real hardware (not the simulator).
    #[must_use]
    pub const fn is_real(self) -> bool {
        !matches!(self, Self::Sim)
    }
}

impl fmt::Display for BackendKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A rigid transform `{ xyz = [x, y, z], rpy = [roll, pitch, yaw] }`: a
/// translation in m and roll–pitch–yaw angles in rad, applied as
/// `R = Rz(yaw)·Ry(pitch)·Rx(roll)`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// Translation, m.
    pub xyz: [f64; 3],
    /// Roll, pitch, yaw, rad.
    pub rpy: [f64; 3],
}

impl Pose {
    /// The identity.
    pub const IDENTITY: Self = Self {
        xyz: [0.0; 3],
        rpy: [0.0; 3],
    };

    /// Whether every number is finite.
    #[must_use]
    pub fn is_finite(&self) -> bool {
        self.xyz.iter().chain(&self.rpy).all(|v| v.is_finite())
    }

    /// The transform (non-finite for a non-finite pose).
    #[must_use]
    pub fn to_isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.xyz;
        let [roll, pitch, yaw] = self.rpy;
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(roll, pitch, yaw),
        )
    }
}

/// Where a pan/tilt unit, projector or camera is attached: a table with
/// exactly one of `world`, `arm-flange`, `arm-tool`, `pan-tilt` (see the
/// [module docs](self#mounts)).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(try_from = "MountTable")]
pub enum MountConfig {
    /// `{ world = <pose> }`: fixed in the cell, `world_from_device`.
    World(Spanned<Pose>),
    /// `{ arm-flange = "arm", pose = <pose> }`: `flange_from_device`.
    ArmFlange {
        /// The arm.
        arm: Spanned<String>,
        /// `flange_from_device`.
        pose: Spanned<Pose>,
    },
    /// `{ arm-tool = "arm", pose = <pose> }`: `tool_from_device`.
    ArmTool {
        /// The arm.
        arm: Spanned<String>,
        /// `tool_from_device`.
        pose: Spanned<Pose>,
    },
    /// `{ pan-tilt = "unit", pose = <pose> }`: `head_from_device`.
    PanTilt {
        /// The pan/tilt unit.
        unit: Spanned<String>,
        /// `head_from_device`.
        pose: Spanned<Pose>,
    },
}

impl MountConfig {
    /// The pose part of the mount.
    #[must_use]
    pub fn pose(&self) -> &Spanned<Pose> {
        match self {
            Self::World(pose)
            | Self::ArmFlange { pose, .. }
            | Self::ArmTool { pose, .. }
            | Self::PanTilt { pose, .. } => pose,
        }
    }

    /// The device the mount refers to, if any.
    #[must_use]
    pub fn reference(&self) -> Option<&Spanned<String>> {
        match self {
            Self::World(_) => None,
            Self::ArmFlange { arm, .. } | Self::ArmTool { arm, .. } => Some(arm),
            Self::PanTilt { unit, .. } => Some(unit),
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct MountTable {
    world: Option<Spanned<Pose>>,
    arm_flange: Option<Spanned<String>>,
    arm_tool: Option<Spanned<String>>,
    pan_tilt: Option<Spanned<String>>,
    pose: Option<Spanned<Pose>>,
}

impl TryFrom<MountTable> for MountConfig {
    type Error = String;

    fn try_from(t: MountTable) -> Result<Self, String> {
        const ONE_OF: &str =
            "a mount needs exactly one of `world`, `arm-flange`, `arm-tool`, `pan-tilt`";
        let need_pose = |pose: Option<Spanned<Pose>>, key: &str| {
            pose.ok_or_else(|| {
                format!("a `{key}` mount needs a `pose` (the device's pose in that frame)")
            })
        };
        match (t.world, t.arm_flange, t.arm_tool, t.pan_tilt) {
            (Some(world), None, None, None) => match t.pose {
                None => Ok(Self::World(world)),
                Some(_) => Err("a `world` mount is its own pose; remove `pose`".to_owned()),
            },
            (None, Some(arm), None, None) => Ok(Self::ArmFlange {
                arm,
                pose: need_pose(t.pose, "arm-flange")?,
            }),
            (None, None, Some(arm), None) => Ok(Self::ArmTool {
                arm,
                pose: need_pose(t.pose, "arm-tool")?,
            }),
            (None, None, None, Some(unit)) => Ok(Self::PanTilt {
                unit,
                pose: need_pose(t.pose, "pan-tilt")?,
            }),
            _ => Err(ONE_OF.to_owned()),
        }
    }
}

/// `[[arm]]`: a serial arm with standard DH joints.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    /// The arm's device name.
    pub name: Spanned<String>,
    /// Where the arm's base stands in the cell.
    pub world_from_base: Spanned<Pose>,
    /// The tool frame on the flange (the last DH frame).
    pub flange_from_tool: Spanned<Pose>,
    /// The joints, from the base.
    pub joints: Spanned<Vec<Spanned<JointConfig>>>,
    /// The tool the arm carries.
    #[serde(default)]
    pub tool: Option<Spanned<ToolConfig>>,
    /// The backend of the arm and its joint drives.
    pub backend: Spanned<ArmBackend>,
}

/// A joint's kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum JointKindConfig {
    /// Rotation about the previous DH frame's z axis (rad).
    Revolute,
    /// Translation along the previous DH frame's z axis (m).
    Prismatic,
}

impl From<JointKindConfig> for JointKind {
    fn from(k: JointKindConfig) -> Self {
        match k {
            JointKindConfig::Revolute => Self::Revolute,
            JointKindConfig::Prismatic => Self::Prismatic,
        }
    }
}

/// One joint of an arm: its drive's name, standard DH parameters and
/// limits.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointConfig {
    /// The joint drive's device name.
    pub name: Spanned<String>,
    /// Revolute or prismatic.
    pub kind: JointKindConfig,
    /// Link length along x_i, m.
    pub a: f64,
    /// Link twist about x_i, rad.
    pub alpha: f64,
    /// Link offset along z_(i−1), m.
    pub d: f64,
    /// Joint angle offset about z_(i−1), rad.
    #[serde(default)]
    pub theta_offset: f64,
    /// The joint's limits.
    pub limits: Spanned<JointLimitsConfig>,
    /// Position at start, rad or m (default 0).
    #[serde(default)]
    pub initial: Option<Spanned<f64>>,
}

/// A joint's limits, in rad (m) and their rates.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimitsConfig {
    /// Travel `[lo, hi]`.
    pub position: Spanned<[f64; 2]>,
    /// Highest speed magnitude, rad/s or m/s.
    pub max_velocity: Spanned<f64>,
    /// Highest acceleration magnitude, rad/s² or m/s².
    pub max_acceleration: Spanned<f64>,
    /// Highest effort magnitude, N·m or N.
    pub max_effort: Spanned<f64>,
}

/// An arm's tool, chosen by `kind`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
#[non_exhaustive]
pub enum ToolConfig {
    /// `kind = "circular-saw"`: a blade of `blade_radius` (m) centred on the
    /// tool frame, in its x–z plane; `stiffness` (N/m) and `rim_points` are
    /// the simulator's contact model.
    CircularSaw(SawParams),
}

/// The backend of an arm and its joints, chosen by `kind`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
#[non_exhaustive]
pub enum ArmBackend {
    /// `kind = "sim"`: simulated joint drives, every one with the `joint`
    /// parameters (`inertia`, `damping`, `timeout`, `resolution`).
    Sim {
        /// Simulation parameters of every joint drive.
        #[serde(default)]
        joint: SimJointParams,
    },
    /// `kind = "canopen"`: CiA 402 drives ([`CanopenArmBackend`]).
    Canopen(CanopenArmBackend),
}

impl ArmBackend {
    /// Which backend this is.
    #[must_use]
    pub const fn kind(&self) -> BackendKind {
        match self {
            Self::Sim { .. } => BackendKind::Sim,
            Self::Canopen(_) => BackendKind::Canopen,
        }
    }
}

/// `[[pan_tilt]]`: a pan/tilt unit.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PanTiltConfig {
    /// The unit's device name.
    pub name: Spanned<String>,
    /// Where the unit's base is attached.
    pub mount: Spanned<MountConfig>,
    /// Travel, speed and acceleration limits.
    pub limits: Spanned<PanTiltLimitsConfig>,
    /// `[pan, tilt]` at start, rad (default `[0, 0]`).
    #[serde(default)]
    pub initial: Option<Spanned<[f64; 2]>>,
    /// The unit's backend.
    pub backend: Spanned<PanTiltBackend>,
}

/// A pan/tilt unit's limits, rad and rad/s(²).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PanTiltLimitsConfig {
    /// Pan travel `[lo, hi]`.
    pub pan: Spanned<[f64; 2]>,
    /// Tilt travel `[lo, hi]`.
    pub tilt: Spanned<[f64; 2]>,
    /// Highest speed `[pan, tilt]`.
    pub max_speed: Spanned<[f64; 2]>,
    /// Highest acceleration `[pan, tilt]`.
    pub max_acceleration: Spanned<[f64; 2]>,
}

/// A pan/tilt unit's backend, chosen by `kind`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
#[non_exhaustive]
pub enum PanTiltBackend {
    /// `kind = "sim"` with [`SimPanTiltParams`] (`resolution`,
    /// `head_height`, `timeout`).
    Sim(SimPanTiltParams),
    /// `kind = "ptu-flir"`: a FLIR PTU ([`PtuFlirBackend`]).
    PtuFlir(PtuFlirBackend),
    /// `kind = "pelco-d"`: a Pelco-D unit ([`PelcoDBackend`]).
    PelcoD(PelcoDBackend),
}

impl PanTiltBackend {
    /// Which backend this is.
    #[must_use]
    pub const fn kind(&self) -> BackendKind {
        match self {
            Self::Sim(_) => BackendKind::Sim,
            Self::PtuFlir(_) => BackendKind::PtuFlir,
            Self::PelcoD(_) => BackendKind::PelcoD,
        }
    }
}

/// `kind = "ptu-flir"`: a FLIR (Directed Perception) PTU on a serial port
/// (8N1).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PtuFlirBackend {
    /// The serial device, e.g. `/dev/ttyUSB0`.
    pub port: String,
    /// Baud rate (default 9600, the unit's factory setting).
    #[serde(default = "default_ptu_baud")]
    pub baud: u32,
    /// How long to wait for a reply line, s (default 0.5).
    #[serde(default = "default_ptu_reply_timeout")]
    pub reply_timeout: f64,
}

const fn default_ptu_baud() -> u32 {
    9600
}

const fn default_ptu_reply_timeout() -> f64 {
    0.5
}

/// `kind = "pelco-d"`: a Pelco-D pan/tilt unit on a serial port (RS-485 or
/// RS-232, 8N1). Pelco-D has no limit query: the travel is the device's
/// `limits` table (at most one turn per axis), and the unit moves to
/// positions at its own speed.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PelcoDBackend {
    /// The serial device, e.g. `/dev/ttyUSB0`.
    pub port: String,
    /// Baud rate: 2400 (the Pelco default) or 9600 (default 9600).
    #[serde(default = "default_ptu_baud")]
    pub baud: u32,
    /// The unit's address, 1–255 (default 1).
    #[serde(default = "default_pelco_address")]
    pub address: u8,
    /// How long to wait for the answer to a position query, s (default
    /// 0.5).
    #[serde(default = "default_ptu_reply_timeout")]
    pub reply_timeout: f64,
}

const fn default_pelco_address() -> u8 {
    1
}

/// Pinhole intrinsics with Brown–Conrady distortion, pixels.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntrinsicsConfig {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// `[k1, k2, p1, p2, k3]` (OpenCV order; default none).
    #[serde(default)]
    pub distortion: [f64; 5],
}

/// `[[projector]]`: a structured-light projector.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProjectorConfig {
    /// The projector's device name.
    pub name: Spanned<String>,
    /// Where it is attached (`*_from_projector`, optical convention).
    pub mount: Spanned<MountConfig>,
    /// The projected dot grid.
    pub pattern: Spanned<PatternConfig>,
    /// The projector's backend.
    pub backend: Spanned<ProjectorBackend>,
}

/// A projected dot grid: `rows × cols` dots `pitch_px` apart, centred on
/// the principal point of the projector's virtual image.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatternConfig {
    /// Grid rows.
    pub rows: u16,
    /// Grid columns.
    pub cols: u16,
    /// Dot pitch in the virtual image, pixels.
    pub pitch_px: f64,
    /// The projector as an inverse camera.
    pub intrinsics: IntrinsicsConfig,
}

/// A projector's backend, chosen by `kind`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
#[non_exhaustive]
pub enum ProjectorBackend {
    /// `kind = "sim"` (no parameters).
    Sim {},
    /// `kind = "canopen"`: a CiA 401 laser driver ([`CanopenProjectorBackend`]).
    Canopen(CanopenProjectorBackend),
}

impl ProjectorBackend {
    /// Which backend this is.
    #[must_use]
    pub const fn kind(&self) -> BackendKind {
        match self {
            Self::Sim {} => BackendKind::Sim,
            Self::Canopen(_) => BackendKind::Canopen,
        }
    }
}

/// `[[camera]]`: a camera.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// The camera's device name.
    pub name: Spanned<String>,
    /// Where it is attached (`*_from_camera`, optical convention).
    pub mount: Spanned<MountConfig>,
    /// Native (full-resolution) intrinsics.
    pub intrinsics: Spanned<IntrinsicsConfig>,
    /// The camera's backend.
    pub backend: Spanned<CameraBackend>,
}

/// A camera's backend, chosen by `kind`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
#[non_exhaustive]
pub enum CameraBackend {
    /// `kind = "sim"` with [`SimCameraParams`] (`frame_rate`, `exposure`,
    /// `gain`, `spot_sigma_px`, `reference_distance`, `peak_signal`,
    /// `ambient`, `read_noise`, `shot_noise`, `noise`, `timeout`).
    Sim(SimCameraParams),
    /// `kind = "v4l2"`: a V4L2 camera ([`V4l2Backend`]).
    V4l2(V4l2Backend),
    /// `kind = "file"`: recorded images replayed ([`FileBackend`]).
    File(FileBackend),
}

impl CameraBackend {
    /// Which backend this is.
    #[must_use]
    pub const fn kind(&self) -> BackendKind {
        match self {
            Self::Sim(_) => BackendKind::Sim,
            Self::V4l2(_) => BackendKind::V4l2,
            Self::File(_) => BackendKind::File,
        }
    }
}

/// `kind = "v4l2"`: a V4L2 camera captured through OpenCV, opened by node
/// or udev name, in the closest mode it offers to the one given.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct V4l2Backend {
    /// The device node or udev symlink, e.g. `/dev/hotcell/camera-left`.
    pub device: String,
    /// The pixel format's FourCC: `GREY`, `Y16`, `YUYV`, `RGB3` or `MJPG`.
    pub format: String,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Frame rate, Hz.
    pub fps: f64,
    /// Exposure time to set at open, s (default: leave the device's).
    #[serde(default)]
    pub exposure: Option<f64>,
    /// Gain to set at open, dB (needs `gain_db_per_step`).
    #[serde(default)]
    pub gain: Option<f64>,
    /// dB per step of the device's `gain` control (its data sheet's).
    #[serde(default)]
    pub gain_db_per_step: Option<f64>,
}

impl V4l2Backend {
    /// The pixel format `format` names.
    ///
    /// # Errors
    /// A message listing the accepted names when `format` is none of them.
    pub fn pixel_format(&self) -> Result<hotcell_hal::camera::PixelFormat, String> {
        let mut code = [b' '; 4];
        let f = self.format.trim().as_bytes();
        if f.is_empty() || f.len() > 4 {
            return Err(self.bad_format());
        }
        code[..f.len()].copy_from_slice(f);
        hotcell_hal::camera::PixelFormat::from_fourcc(code).ok_or_else(|| self.bad_format())
    }

    fn bad_format(&self) -> String {
        format!(
            "format `{}` is not one of GREY, Y16, YUYV, RGB3, MJPG",
            self.format
        )
    }
}

/// `kind = "file"`: a directory of PNG/PGM images, or a recording with a
/// `frames.csv` index, replayed in a loop.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileBackend {
    /// The directory (or index file).
    pub path: String,
    /// Replay rate without an index, Hz.
    pub fps: f64,
}

/// `[[force_sensor]]`: a 6-axis force/torque sensor.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForceSensorConfig {
    /// The sensor's device name.
    pub name: Spanned<String>,
    /// What it measures.
    pub measures: Spanned<MeasuresConfig>,
    /// Staleness/frozen-value monitoring of its samples.
    pub monitor: Spanned<MonitorConfig>,
    /// The sensor's backend.
    pub backend: Spanned<ForceBackend>,
}

/// What a force sensor measures: `"unloaded"`, `"cobot-handle"` or
/// `{ arm-wrist = "arm" }`.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MeasuresConfig {
    /// Nothing (a spare sensor).
    Unloaded,
    /// The cobot's handle (the operator's hand).
    CobotHandle,
    /// The wrist of the named arm (its tool's contact).
    ArmWrist(String),
}

/// How a sensor's samples are monitored ([`hotcell_hal::monitor::Monitored`]).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MonitorConfig {
    /// Oldest acceptable sample, s.
    pub max_age: Spanned<f64>,
    /// Most bit-identical consecutive samples before the value counts as
    /// frozen (0 disables the check).
    pub max_repeats: u32,
}

impl MonitorConfig {
    /// The detector to wrap the sensor with.
    ///
    /// # Errors
    /// [`ValueError`] when `max_age` is not finite and positive.
    pub fn detector(&self) -> Result<StaleDetector, ValueError> {
        let age = *self.max_age.get_ref();
        if !(age.is_finite() && age > 0.0 && age <= 3600.0) {
            return Err(ValueError::invalid(
                self.max_age.span(),
                format!("monitor max_age {age} s must be in (0, 3600]"),
            ));
        }
        Ok(StaleDetector::new(
            Duration::from_secs_f64(age),
            self.max_repeats,
        ))
    }
}

/// A force sensor's backend, chosen by `kind`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
#[non_exhaustive]
pub enum ForceBackend {
    /// `kind = "sim"` with [`SimForceParams`] (`rate`, `force_range`,
    /// `torque_range`, `force_noise`, `torque_noise`, `bias`, `drift`,
    /// `timeout`).
    Sim(SimForceParams),
    /// `kind = "netft"`: an ATI Net F/T ([`NetftBackend`]).
    Netft(NetftBackend),
}

impl ForceBackend {
    /// Which backend this is.
    #[must_use]
    pub const fn kind(&self) -> BackendKind {
        match self {
            Self::Sim(_) => BackendKind::Sim,
            Self::Netft(_) => BackendKind::Netft,
        }
    }

    /// The sensor's full scale per axis, as its device reports it
    /// (`ForceSensor::range`): a simulated sensor's `force_range` and
    /// `torque_range`; a Net F/T's, or without them what the wire's 32-bit
    /// counts can express.
    #[must_use]
    pub fn range(&self) -> hotcell_hal::force::Wrench {
        let (f, t) = match self {
            Self::Sim(p) => (p.force_range, p.torque_range),
            Self::Netft(b) => {
                let wire = f64::from(i32::MAX);
                (
                    b.force_range.unwrap_or(wire / b.counts_per_force),
                    b.torque_range.unwrap_or(wire / b.counts_per_torque),
                )
            }
        };
        hotcell_hal::force::Wrench::from_parts(
            nalgebra::Vector3::repeat(f),
            nalgebra::Vector3::repeat(t),
        )
    }
}

/// `kind = "netft"`: an ATI Net F/T streaming RDT records over UDP.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetftBackend {
    /// The box's address, `IP:PORT` or a bare IP (port 49152).
    pub address: String,
    /// Counts per N (the calibration's "counts per force").
    pub counts_per_force: f64,
    /// Counts per N·m ("counts per torque").
    pub counts_per_torque: f64,
    /// The box's RDT output rate, Hz (default 1000).
    #[serde(default = "default_netft_rate")]
    pub rate: f64,
    /// How long a read waits for a record, s (default 0.05).
    #[serde(default = "default_netft_timeout")]
    pub timeout: f64,
    /// Full-scale force per axis, N (default: what the wire's 32-bit counts
    /// can express); beyond it a sample is flagged saturated.
    #[serde(default)]
    pub force_range: Option<f64>,
    /// Full-scale torque per axis, N·m (default as `force_range`).
    #[serde(default)]
    pub torque_range: Option<f64>,
}

const fn default_netft_rate() -> f64 {
    1000.0
}

const fn default_netft_timeout() -> f64 {
    0.05
}

impl NetftBackend {
    /// The box's socket address (a bare IP gets port 49152).
    ///
    /// # Errors
    /// A message when `address` is neither `IP:PORT` nor an IP.
    pub fn socket_addr(&self) -> Result<std::net::SocketAddr, String> {
        let a = self.address.trim();
        if let Ok(s) = a.parse::<std::net::SocketAddr>() {
            return Ok(s);
        }
        a.parse::<std::net::IpAddr>()
            .map(|ip| std::net::SocketAddr::new(ip, hotcell_drivers::netft::RDT_PORT))
            .map_err(|_| format!("address `{a}` is not `IP:PORT` or an IP address"))
    }
}

/// `[cobot]`: the cobotic hand controller (a Merlet platform whose six
/// actuators are steered wheels on one power cylinder).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CobotConfig {
    /// The platform's geometry.
    pub geometry: Spanned<PlatformGeometryConfig>,
    /// `base_from_platform` at start.
    pub initial_pose: Spanned<Pose>,
    /// Device names of the six steered wheels, leg order.
    pub wheels: Spanned<Vec<Spanned<String>>>,
    /// Device name of the power cylinder.
    pub cylinder: Spanned<String>,
    /// Steering limits of every wheel.
    pub steering_limits: Spanned<SteeringLimitsConfig>,
    /// The power cylinder's limits.
    pub cylinder_limits: Spanned<CylinderLimitsConfig>,
    /// The backend of the wheels and the cylinder.
    pub backend: Spanned<CobotBackend>,
    /// The free-mode admittance (the simulated mass and damping the
    /// operator feels); absent: the controller's defaults.
    #[serde(default)]
    pub admittance: Option<Spanned<AdmittanceSection>>,
}

/// `[cobot] admittance = { mass, damping, inertia, angular_damping }`: the
/// virtual mass–damper of the hand controller, the same on every linear
/// axis (kg, N·s/m) and on every rotation (kg·m², N·m·s/rad); an absent
/// key keeps the controller's default.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdmittanceSection {
    /// Virtual mass per linear axis, kg.
    #[serde(default)]
    pub mass: Option<Spanned<f64>>,
    /// Virtual damping per linear axis, N·s/m.
    #[serde(default)]
    pub damping: Option<Spanned<f64>>,
    /// Virtual inertia per rotation, kg·m².
    #[serde(default)]
    pub inertia: Option<Spanned<f64>>,
    /// Virtual damping per rotation, N·m·s/rad.
    #[serde(default)]
    pub angular_damping: Option<Spanned<f64>>,
}

/// The platform's geometry, base frame, m (see
/// [`hotcell_kinematics::platform::PlatformGeometry::try_new`]).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlatformGeometryConfig {
    /// Six rails.
    pub rails: Spanned<Vec<RailConfig>>,
    /// Six attachment points, platform frame.
    pub platform_points: Spanned<Vec<[f64; 3]>>,
    /// Six distal link lengths.
    pub link_lengths: Spanned<Vec<f64>>,
    /// Six actuator strokes `[lo, hi]`.
    pub stroke: Spanned<Vec<[f64; 2]>>,
}

/// One actuator rail: where the actuator coordinate is zero and the
/// direction it grows in (normalised on use).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RailConfig {
    /// Origin, base frame, m.
    pub origin: [f64; 3],
    /// Direction, base frame.
    pub direction: [f64; 3],
}

/// Steering limits of the cobot's wheels.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SteeringLimitsConfig {
    /// Commandable steering angles `[lo, hi]`, rad, inside (−π/2, π/2),
    /// containing 0.
    pub angle: Spanned<[f64; 2]>,
    /// Highest steering rate, rad/s.
    pub max_rate: Spanned<f64>,
}

/// The power cylinder's limits.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CylinderLimitsConfig {
    /// Highest speed magnitude, rad/s.
    pub max_velocity: Spanned<f64>,
    /// Highest acceleration magnitude, rad/s².
    pub max_acceleration: Spanned<f64>,
}

/// The cobot's backend, chosen by `kind`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
#[non_exhaustive]
pub enum CobotBackend {
    /// `kind = "sim"` with [`SimCobotParams`].
    Sim(SimCobotParams),
    /// `kind = "canopen"`: CiA 402 drives ([`CanopenCobotBackend`]).
    Canopen(CanopenCobotBackend),
}

impl CobotBackend {
    /// Which backend this is.
    #[must_use]
    pub const fn kind(&self) -> BackendKind {
        match self {
            Self::Sim(_) => BackendKind::Sim,
            Self::Canopen(_) => BackendKind::Canopen,
        }
    }

    /// The power cylinder's radius, m (the wheels' transmission ratio), on
    /// any backend (validated finite and > 0).
    #[must_use]
    pub const fn cylinder_radius(&self) -> f64 {
        match self {
            Self::Sim(p) => p.cylinder_radius,
            Self::Canopen(b) => b.cylinder_radius,
        }
    }
}

/// A scene primitive's shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ShapeKind {
    /// The shape frame's z = 0 plane: unbounded (a floor, solid below), or
    /// a `half_size = [x, y]` rectangle.
    Plane,
    /// A box of `half_extents = [x, y, z]`.
    Box,
    /// A cylinder along the shape z axis: `radius`, `half_length`.
    Cylinder,
    /// A sphere of `radius`.
    Sphere,
}

/// `[[scene]]`: one primitive of the simulated geometry; sizes in m, the
/// keys a shape does not use must be absent.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenePrimitiveConfig {
    /// Unique name among the scene's primitives.
    pub name: Spanned<String>,
    /// The shape.
    pub shape: Spanned<ShapeKind>,
    /// Plane: half the rectangle's size `[x, y]` (absent: unbounded).
    #[serde(default)]
    pub half_size: Option<Spanned<[f64; 2]>>,
    /// Box: half its size `[x, y, z]`.
    #[serde(default)]
    pub half_extents: Option<Spanned<[f64; 3]>>,
    /// Cylinder, sphere: radius.
    #[serde(default)]
    pub radius: Option<Spanned<f64>>,
    /// Cylinder: half its length.
    #[serde(default)]
    pub half_length: Option<Spanned<f64>>,
    /// `world_from_shape`.
    pub pose: Spanned<Pose>,
    /// Diffuse reflectance in [0, 1] (default 0.5).
    #[serde(default)]
    pub reflectance: Option<Spanned<f64>>,
}

/// A fault's kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultName {
    /// The device vanishes.
    Disconnect,
    /// The device stops answering.
    Timeout,
    /// Data arrives `delay` s late.
    Latency,
    /// The reading or mechanism freezes.
    Stuck,
    /// Extra Gaussian noise of `sigma`.
    NoiseBurst,
    /// Readings become NaN.
    Nan,
    /// The device latches fault `code`.
    DeviceFault,
}

/// `[[fault]]`: a fault injected into a simulated device from `at` s of
/// simulated time, for `duration` s (forever when absent).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultConfig {
    /// The device.
    pub device: Spanned<String>,
    /// What goes wrong.
    pub kind: Spanned<FaultName>,
    /// Start, s (default 0).
    #[serde(default)]
    pub at: Option<Spanned<f64>>,
    /// Length, s (default: forever).
    #[serde(default)]
    pub duration: Option<Spanned<f64>>,
    /// `latency`: the delay, s.
    #[serde(default)]
    pub delay: Option<Spanned<f64>>,
    /// `noise-burst`: the noise's standard deviation in the reading's unit.
    #[serde(default)]
    pub sigma: Option<Spanned<f64>>,
    /// `device-fault`: the device's fault code (e.g. CiA 402 `0x2310`).
    #[serde(default)]
    pub code: Option<Spanned<u32>>,
}

/// `[[operator_input]]`: a master input device, the source of the
/// operator's command `[v_m; Ω_m]` for the teleoperation schema.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OperatorInputConfig {
    /// The device's name.
    pub name: Spanned<String>,
    /// The device's backend.
    pub backend: Spanned<OperatorInputBackend>,
}

impl OperatorInputConfig {
    /// The device's name.
    #[must_use]
    pub fn name(&self) -> &str {
        self.name.get_ref()
    }
}

/// An operator input device's backend, chosen by `kind`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
#[non_exhaustive]
pub enum OperatorInputBackend {
    /// `kind = "sim"`: the simulated operator's hand on a 6-DOF device,
    /// with [`SimOperatorInputParams`] (`rate`, `linear_full_scale`,
    /// `angular_full_scale`, `deadband`).
    Sim(SimOperatorInputParams),
    /// `kind = "evdev"`: a SpaceMouse or joystick through Linux evdev
    /// ([`EvdevInputBackend`]).
    Evdev(EvdevInputBackend),
    /// `kind = "cobot"`: the cell's cobotic hand controller (`[cobot]` and
    /// its `cobot-handle` force sensor) in free mode, the handle's velocity
    /// as the master command ([`CobotInputBackend`]).
    Cobot(CobotInputBackend),
}

impl OperatorInputBackend {
    /// Which backend this is. A `cobot` input has no backend of its own
    /// (it is built from the `[cobot]`'s devices): [`BackendKind::Sim`]
    /// here, and [`CellConfig::devices`] lists it with the `[cobot]`'s
    /// backend.
    #[must_use]
    pub const fn kind(&self) -> BackendKind {
        match self {
            Self::Sim(_) | Self::Cobot(_) => BackendKind::Sim,
            Self::Evdev(_) => BackendKind::Evdev,
        }
    }
}

/// `kind = "cobot"`: the cobotic hand controller in free mode as the
/// master ([`hotcell_controllers::cobot::master`]: velocity mapping, the
/// handle's twist over full scale, radial deadband). Every field is
/// optional; [`OperatorInputConfig::cobot_master_config`] checks them.
///
/// ```toml
/// backend = { kind = "cobot", linear_full_scale = 0.1, angular_full_scale = 0.5,
///             deadband = 0.05, max_period = 0.02 }
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CobotInputBackend {
    /// The handle speed that is full deflection, m/s (default 0.1).
    #[serde(default)]
    pub linear_full_scale: Option<f64>,
    /// The handle's angular speed that is full deflection, rad/s
    /// (default 0.5).
    #[serde(default)]
    pub angular_full_scale: Option<f64>,
    /// Radial deadband, fraction of full deflection in `[0, 1)` (default
    /// 0.05).
    #[serde(default)]
    pub deadband: Option<f64>,
    /// The longest gap between two reads, s (default 0.02): a longer one
    /// locks the cobot and latches the input.
    #[serde(default)]
    pub max_period: Option<f64>,
}

/// The axis layout an evdev device starts from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EvdevDeviceMap {
    /// A 3Dconnexion SpaceMouse: X…RZ feed vx…wz
    /// ([`hotcell_drivers::evdev::map::AxisMap::spacemouse`]); buttons
    /// `BTN_0`, `BTN_1`.
    #[default]
    Spacemouse,
    /// A three-axis joystick: X → vx, Y → vy, twist → wz
    /// ([`hotcell_drivers::evdev::map::AxisMap::joystick`]); buttons
    /// `BTN_TRIGGER`, `BTN_THUMB`.
    Joystick,
}

/// `kind = "evdev"`: an operator input device on a Linux evdev node
/// ([`hotcell_drivers::evdev::EvdevConfig`]). Every field is optional;
/// [`OperatorInputConfig::evdev_config`] checks them.
///
/// ```toml
/// backend = { kind = "evdev", path = "/dev/hotcell/spacemouse", device = "spacemouse",
///             deadband = 0.05, scale = 1.0, axes = { wz = { code = 5, invert = false } } }
/// ```
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvdevInputBackend {
    /// The evdev node (`/dev/input/eventN`) or its udev link (default
    /// `/dev/hotcell/spacemouse`, the link `udev/99-hotcell.rules` makes).
    #[serde(default)]
    pub path: Option<String>,
    /// The axis layout: `"spacemouse"` (default) or `"joystick"`.
    #[serde(default)]
    pub device: EvdevDeviceMap,
    /// Deadband of every mapped axis, fraction of full deflection in
    /// `[0, 1)` (default 0.05).
    #[serde(default)]
    pub deadband: Option<f64>,
    /// Gain of every mapped axis after the deadband, `> 0` (default 1).
    #[serde(default)]
    pub scale: Option<f64>,
    /// Per-component bindings replacing the layout's (`vx`, `vy`, `vz`,
    /// `wx`, `wy`, `wz`).
    #[serde(default)]
    pub axes: std::collections::BTreeMap<String, EvdevAxisConfig>,
    /// Components always 0 (not mapped).
    #[serde(default)]
    pub unmapped: Vec<String>,
    /// Key codes of the buttons, in command-button order (at most 32;
    /// default the layout's).
    #[serde(default)]
    pub buttons: Option<Vec<u16>>,
    /// The raw value of full deflection on relative axes (default 350, a
    /// SpaceMouse's).
    #[serde(default)]
    pub rel_full_scale: Option<f64>,
    /// How long a relative axis keeps its last value without a report, s
    /// (default 0.05).
    #[serde(default)]
    pub rel_hold: Option<f64>,
    /// A deflected state older than this is stale, s (default 1; 0: only
    /// report the age).
    #[serde(default)]
    pub max_age: Option<f64>,
    /// After a disconnect, reopen at most this often, s (default 0.2).
    #[serde(default)]
    pub reopen_interval: Option<f64>,
    /// Take the device for exclusive use (default true).
    #[serde(default)]
    pub grab: Option<bool>,
}

/// One component's evdev axis.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvdevAxisConfig {
    /// The axis code (`ABS_*`/`REL_*`: X…RZ are 0…5).
    pub code: u16,
    /// Flip the sign (default false).
    #[serde(default)]
    pub invert: bool,
    /// Deadband, `[0, 1)` (default the backend's).
    #[serde(default)]
    pub deadband: Option<f64>,
    /// Gain, `> 0` (default the backend's).
    #[serde(default)]
    pub scale: Option<f64>,
}

/// `[inspection]`: the structured-light scan that finds the work piece
/// (`hotcell_controllers::perception::scan`). Nothing of the piece's pose:
/// only where to search and which radii to accept. Absent values keep the
/// scanner's defaults.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InspectionSection {
    /// The sensor that scans (pan/tilt unit name without `-pt`, or the
    /// unit's name); absent: each in turn, world-mounted first.
    #[serde(default)]
    pub sensor: Option<String>,
    /// Radii accepted as the target, m: `[min, max]`.
    #[serde(default)]
    pub radius: Option<[f64; 2]>,
    /// Depths searched (camera z), m: `[near, far]`.
    #[serde(default)]
    pub depth: Option<[f64; 2]>,
    /// Pan range scanned, rad (within the unit's travel).
    #[serde(default)]
    pub pan: Option<[f64; 2]>,
    /// Tilt range scanned, rad (within the unit's travel).
    #[serde(default)]
    pub tilt: Option<[f64; 2]>,
    /// Overlap of neighbouring views, a fraction of the grid's field of
    /// view in `[0, 0.9]`.
    #[serde(default)]
    pub overlap: Option<f64>,
    /// How the teleautonomy cut's perceived pipe is located: `"scan"`
    /// (inspection, the default) or `"aim"` (the sensor aimed at the
    /// scene's nominal pipe pose).
    #[serde(default)]
    pub perceived_pipe: Option<PerceivedPipeLocate>,
}

/// `[inspection] perceived_pipe`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PerceivedPipeLocate {
    /// Inspection: the pan/tilt scan.
    Scan,
    /// Aimed at the scene's nominal pipe pose.
    Aim,
}

impl InspectionSection {
    /// Checks the ranges: finite and ordered, radius and depth positive,
    /// the overlap in `[0, 0.9]`.
    ///
    /// # Errors
    /// A [`ValueError`] at `span` naming the value.
    pub fn check(&self, span: core::ops::Range<usize>) -> Result<(), ValueError> {
        let pair = |what: &str, v: Option<[f64; 2]>, positive: bool| match v {
            Some([a, b])
                if !(a.is_finite() && b.is_finite() && a < b && (!positive || a > 0.0)) =>
            {
                Err(ValueError::invalid(
                    span.clone(),
                    format!(
                        "[inspection]: `{what}` must be finite and ordered{} (got [{a}, {b}])",
                        if positive { ", and positive" } else { "" }
                    ),
                ))
            }
            _ => Ok(()),
        };
        pair("radius", self.radius, true)?;
        pair("depth", self.depth, true)?;
        pair("pan", self.pan, false)?;
        pair("tilt", self.tilt, false)?;
        match self.overlap {
            Some(o) if !(0.0..=0.9).contains(&o) => Err(ValueError::invalid(
                span,
                format!("[inspection]: `overlap` must be in [0, 0.9] (got {o})"),
            )),
            _ => Ok(()),
        }
    }
}

/// `[recording]`: how `hotcell run` records every run — one MCAP file per
/// run in `directory` (`<cell>-YYYYmmddTHHMMSSZ.mcap`), the cell's oldest
/// beyond `keep` deleted when a run starts. The daemon's command line
/// overrides each key (`--record-dir`, `--record-keep`,
/// `--record-compression`; `--record FILE` records to one file instead,
/// `--no-record` records nothing); without the section the daemon records
/// only when asked there.
///
/// ```toml
/// [recording]
/// directory = "/var/lib/hotcell/recordings"   # relative: to the daemon's working directory
/// keep = 50                                   # 0: keep all (default 50)
/// compression = "zstd"                        # or "none" (default "zstd")
/// enabled = true                              # false: record nothing unless asked (default true)
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordingSection {
    /// The directory the runs are recorded into (created when missing); a
    /// relative path is taken from the daemon's working directory.
    pub directory: Spanned<String>,
    /// How many of the cell's recordings to keep there (0: all).
    #[serde(default = "default_recording_keep")]
    pub keep: Spanned<usize>,
    /// The recordings' chunk compression.
    #[serde(default)]
    pub compression: RecordingCompression,
    /// Whether runs are recorded (`false` keeps the settings for
    /// `--record-dir` and records nothing otherwise).
    #[serde(default = "default_recording_enabled")]
    pub enabled: bool,
}

/// `[recording] keep` when absent: the daemon's default.
pub const DEFAULT_RECORDING_KEEP: usize = 50;

fn default_recording_keep() -> Spanned<usize> {
    Spanned::new(0..0, DEFAULT_RECORDING_KEEP)
}

const fn default_recording_enabled() -> bool {
    true
}

/// `[recording] compression`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RecordingCompression {
    /// `"none"`: uncompressed chunks.
    None,
    /// `"zstd"`: zstd chunks (the default).
    #[default]
    Zstd,
}

impl From<RecordingCompression> for hotcell_runtime::record::Compression {
    fn from(c: RecordingCompression) -> Self {
        match c {
            RecordingCompression::None => Self::None,
            RecordingCompression::Zstd => Self::Zstd,
        }
    }
}

impl RecordingSection {
    /// The recording directory.
    #[must_use]
    pub fn directory(&self) -> std::path::PathBuf {
        std::path::PathBuf::from(self.directory.get_ref())
    }

    /// Checks the directory: not empty, no NUL byte.
    ///
    /// # Errors
    /// A [`ValueError`] at the directory's value naming the key.
    pub fn check(&self) -> Result<(), ValueError> {
        let dir = self.directory.get_ref();
        if dir.trim().is_empty() || dir.contains('\0') {
            return Err(ValueError::invalid(
                self.directory.span(),
                format!("[recording]: `directory` {dir:?} must be a path (not empty, no NUL byte)"),
            ));
        }
        Ok(())
    }
}
