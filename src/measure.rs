//! `hotcell measure [CONFIG] [--sensor NAME] [--aim] [--json] [--out DIR]`:
//! one structured-light measurement of the pipe on the configured cell,
//! reported in the robot base frame: on the simulator ([`SimRig`]), or, for
//! a config with real backends, on the cell's drivers opened by the real
//! assembly ([`RealRig`], in wall time; a mixed cell's simulated part
//! stepped as time passes). The measurement is one piece of code over
//! where its devices come from ([`MeasureRig`]); the out-of-process cut
//! runs it on the daemon's devices over iceoryx2 (`crate::teleauto_ipc`).
//!
//! 1. **Sensor.** A structured-light sensor is a pan/tilt unit carrying one
//!    camera and one projector; it is named after the unit without its
//!    `-pt` suffix (`sl-base` for `sl-base-pt`). `--sensor` picks one.
//! 2. **Locating the pipe: inspection (default).** The pipe's pose is not
//!    used: the sensor scans its pan/tilt range from its current direction
//!    (`hotcell_controllers::perception::scan`: a spiral of overlapping
//!    views, at each the depth searched over a ladder of unambiguous
//!    windows) until it sees a cylinder of plausible radius, re-centres on
//!    it and measures it again (the find verified against the
//!    re-measurement, otherwise the scan resumes), then measures it from
//!    more views along its axis and fuses their models with their
//!    covariances. Without `--sensor` (or `[inspection] sensor`),
//!    the sensors are tried in turn, the world-mounted ones first. The
//!    search region and radius range are [`scan_config`]'s (the config's
//!    `[inspection]`).
//! 3. **`--aim`: aiming at the nominal pipe.** Every sensor is aimed at the
//!    config's nominal pipe pose (the planner's prior) and the one chosen is
//!    the one whose predicted pipe surface fits its unambiguous range best:
//!    the smallest ratio of the surface's disparity spread
//!    `b·(1/z_near − 1/z_far)` to 0.9 of a grid pitch (ties: the most dots
//!    on the pipe). The unit is turned so that its head's x axis points at
//!    the pipe's axis point nearest the head (within the pipe's extent),
//!    clamped to its travel. The correspondence gate's depth window (the
//!    sensor's unambiguous range, `CorrespondenceConfig::unambiguous_range`)
//!    is centred in inverse depth on the predicted visible surface.
//! 4. **Chain.** `base_from_cam = base_from_mount · mount_from_pantilt(pan,
//!    tilt) · pantilt_from_cam` with the unit's *measured* (encoder)
//!    angles, the config's mounts and head height; the paper's B1toC1.
//!    The encoders quantise: the reported angles are within half a count
//!    of the actual ones, σ = resolution/√12 per axis (the sim backend's
//!    `resolution`), carried through the head's kinematics into the
//!    measurement's covariance (`SensorGeometry::chain_covariance`). The
//!    mounts are taken as exact.
//! 5. **Output.** The pipe's radius, axis point and direction with their
//!    standard deviations, the views scanned and the simulated time spent;
//!    `DIR/grid.png` (the frame with every detection marked red and every
//!    correspondence used by the fit green), `DIR/range.png` (the range
//!    map, depth colour-coded at each point's pixel) and `DIR/range.csv`
//!    (every triangulated point, camera frame). On a real cell there is no
//!    ground truth: the chain's error against the simulator is left out
//!    (`chain_error_m`/`_rad` null in the JSON), and the time is wall time.
//!    A real pan/tilt unit's head (height, encoder resolution) is the
//!    reference unit's, as its simulated stand-in's.

use core::time::Duration;
use std::collections::BTreeMap;
use std::collections::btree_map::Entry;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use crate::cell::SimCellHandle;
use crate::config::{self, CellConfig, MountConfig, PanTiltBackend, ShapeKind};
use crate::selftest::SimPacer;
use anyhow::{Context as _, bail};
use hotcell_controllers::pacer::Pacer;
use hotcell_controllers::perception::correspond::CorrespondenceConfig;
use hotcell_controllers::perception::detect::Detector;
use hotcell_controllers::perception::scan::{
    InspectionConfig, InspectionError, Scanner, SensorGeometry, ViewRecord,
};
use hotcell_controllers::perception::{CylinderMeasurement, Perception, PerceptionConfig};
use hotcell_hal::ErrorType;
use hotcell_hal::Timestamp;
use hotcell_hal::camera::{
    Camera, CameraCalibration, CameraIntrinsics, FrameFormat, OwnedFrame, PixelFormat,
};
use hotcell_hal::pantilt::{PanTilt, PanTiltPair};
use hotcell_hal::projector::{BeamPattern, Projector};
use hotcell_hal::servo::{Arm as _, JointState};
use hotcell_sim::{SimCamera, SimPanTilt, SimProjector};

use crate::cell::real::{self, CameraDevice, PanTiltDevice, ProjectorDevice, RealCell, RealPacer};
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};

/// `hotcell measure` arguments.
#[derive(Debug, clap::Args)]
pub struct MeasureArgs {
    /// The cell config (TOML).
    #[arg(default_value = crate::demo::DEFAULT_CONFIG)]
    config: PathBuf,
    /// The structured-light sensor (pan/tilt unit name without `-pt`);
    /// default: the one whose range fits the pipe best.
    #[arg(long)]
    sensor: Option<String>,
    /// Aim at the config's nominal pipe pose instead of scanning for the
    /// pipe (inspection, the default).
    #[arg(long)]
    aim: bool,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
    /// Where to write grid.png, range.png and range.csv.
    #[arg(long, default_value = "target/hotcell-measure")]
    out: PathBuf,
}

/// The nominal pipe (the config's first cylinder, `pipe` preferred).
struct Pipe {
    name: String,
    world_from_pipe: Isometry3<f64>,
    radius: f64,
    half_length: f64,
}

/// One structured-light sensor of the config.
struct Sensor {
    name: String,
    unit: String,
    camera: String,
    projector: String,
    /// The unit's base mount (`world`, `arm-flange`, `arm-tool` + pose).
    mount: MountConfig,
    head_height: f64,
    head_from_cam: Isometry3<f64>,
    head_from_projector: Isometry3<f64>,
    /// The σ of the unit's reported angles, per axis, rad: its encoder's
    /// quantisation (uniform within ± half a count: count/√12).
    angle_sigma: PanTiltPair,
}

impl Sensor {
    /// The sensor's geometry on its mount at `base_from_mount`.
    const fn geometry(&self, base_from_mount: Isometry3<f64>) -> SensorGeometry {
        SensorGeometry {
            base_from_mount,
            head_height: self.head_height,
            head_from_cam: self.head_from_cam,
            head_from_projector: self.head_from_projector,
            angle_sigma: self.angle_sigma,
        }
    }
}

/// A structured-light sensor's devices and the pacer its measurement
/// advances time with, borrowed together from a [`MeasureRig`].
pub struct SensorDevices<'a, R: MeasureRig + ?Sized> {
    /// The pan/tilt unit.
    pub pan_tilt: &'a mut R::PanTilt,
    /// The camera on its head.
    pub camera: &'a mut R::Camera,
    /// The projector on its head.
    pub projector: &'a mut R::Projector,
    /// Time: stepping the simulator, sleeping, or the lockstep daemon's
    /// cycles.
    pub pacer: &'a mut R::Pacer,
}

/// Where a measurement's devices come from: the simulator ([`SimRig`],
/// `hotcell measure` and the demo), a real cell's drivers
/// ([`RealRig`]), or another process's cell over iceoryx2
/// (`crate::teleauto_ipc`). The measurement itself ([`measure_pipe_with`],
/// [`aim_and_measure_pipe_with`]) is the same code on each; the sensors,
/// their mounts and head geometry are the config's.
pub trait MeasureRig {
    /// Pan/tilt units.
    type PanTilt: PanTilt<Error: Send + Sync + 'static> + 'static;
    /// Cameras.
    type Camera: CameraCalibration<Error: Send + Sync + 'static> + 'static;
    /// Projectors.
    type Projector: Projector<Error: Send + Sync + 'static> + 'static;
    /// The clock and the waits.
    type Pacer: Pacer;

    /// The devices of the sensor of `unit`, `camera` and `projector`, and
    /// the pacer.
    ///
    /// # Errors
    /// A device that does not open.
    fn sensor(
        &mut self,
        unit: &str,
        camera: &str,
        projector: &str,
    ) -> anyhow::Result<SensorDevices<'_, Self>>;

    /// The measured joint positions of `arm` now, rad (for a sensor
    /// riding on it).
    ///
    /// # Errors
    /// The arm is unknown or its joints cannot be read.
    fn joint_positions(&mut self, arm: &str) -> anyhow::Result<Vec<f64>>;

    /// The cell clock.
    fn now(&self) -> Timestamp;

    /// Ground truth `world_from_optical` of `camera` when the cell is
    /// simulated (the chain's error is reported against it); `None` on a
    /// real cell.
    ///
    /// # Errors
    /// The camera is unknown to the simulator.
    fn world_from_optical(&self, camera: &str) -> anyhow::Result<Option<Isometry3<f64>>>;
}

/// `map[name]`, opened by `open` the first time.
fn cached<'m, D>(
    map: &'m mut BTreeMap<String, D>,
    name: &str,
    open: impl FnOnce(&str) -> anyhow::Result<D>,
) -> anyhow::Result<&'m mut D> {
    Ok(match map.entry(name.to_owned()) {
        Entry::Occupied(e) => e.into_mut(),
        Entry::Vacant(v) => v.insert(open(name)?),
    })
}

/// The simulated cell as a [`MeasureRig`]: its devices, stepped in lockstep
/// by the measurement ([`SimPacer`]).
pub struct SimRig<'a> {
    cell: &'a SimCellHandle,
    pacer: SimPacer,
    pan_tilts: BTreeMap<String, SimPanTilt>,
    cameras: BTreeMap<String, SimCamera>,
    projectors: BTreeMap<String, SimProjector>,
}

impl<'a> SimRig<'a> {
    /// The devices of `cell`.
    #[must_use]
    pub fn new(cell: &'a SimCellHandle) -> Self {
        Self {
            cell,
            pacer: SimPacer::new(cell.sim()),
            pan_tilts: BTreeMap::new(),
            cameras: BTreeMap::new(),
            projectors: BTreeMap::new(),
        }
    }
}

impl MeasureRig for SimRig<'_> {
    type PanTilt = SimPanTilt;
    type Camera = SimCamera;
    type Projector = SimProjector;
    type Pacer = SimPacer;

    fn sensor(
        &mut self,
        unit: &str,
        camera: &str,
        projector: &str,
    ) -> anyhow::Result<SensorDevices<'_, Self>> {
        let sim = self.cell.sim();
        Ok(SensorDevices {
            pan_tilt: cached(&mut self.pan_tilts, unit, |n| Ok(sim.pan_tilt(n)?))?,
            camera: cached(&mut self.cameras, camera, |n| Ok(sim.camera(n)?))?,
            projector: cached(&mut self.projectors, projector, |n| Ok(sim.projector(n)?))?,
            pacer: &mut self.pacer,
        })
    }

    fn joint_positions(&mut self, arm: &str) -> anyhow::Result<Vec<f64>> {
        let mut a = self.cell.sim().arm(arm)?;
        let mut js = vec![
            JointState {
                stamp: Timestamp::ZERO,
                position: 0.0,
                velocity: 0.0,
                effort: 0.0,
            };
            a.dof()
        ];
        a.joint_states(&mut js)?;
        Ok(js.iter().map(|j| j.position).collect())
    }

    fn now(&self) -> Timestamp {
        self.cell.sim().now()
    }

    fn world_from_optical(&self, camera: &str) -> anyhow::Result<Option<Isometry3<f64>>> {
        Ok(Some(self.cell.sim().optical_pose(camera)?))
    }
}

/// A camera with the config's intrinsics: a real camera's driver (V4L2,
/// recorded images) knows no calibration, the cell config does.
#[derive(Debug)]
pub struct Calibrated<C> {
    camera: C,
    intrinsics: CameraIntrinsics,
}

impl<C: Camera> Calibrated<C> {
    /// `camera` calibrated with `intrinsics`.
    #[must_use]
    pub const fn new(camera: C, intrinsics: CameraIntrinsics) -> Self {
        Self { camera, intrinsics }
    }
}

impl<C: Camera> ErrorType for Calibrated<C> {
    type Error = C::Error;
}

impl<C: Camera> Camera for Calibrated<C> {
    fn format(&mut self) -> Result<FrameFormat, C::Error> {
        self.camera.format()
    }

    fn capture(&mut self) -> Result<hotcell_hal::camera::Frame<'_>, C::Error> {
        self.camera.capture()
    }
}

impl<C: Camera> CameraCalibration for Calibrated<C> {
    fn intrinsics(&self) -> CameraIntrinsics {
        self.intrinsics
    }
}

/// A cell with real backends as a [`MeasureRig`] ([`real::open`], the
/// assembly `hotcell selftest` and `hotcell run` use): its drivers, in
/// wall time ([`RealPacer`]: sleeps, runs the CAN buses' cycles and steps
/// a mixed cell's simulated part). Cameras are calibrated with the
/// config's intrinsics; there is no ground truth.
pub struct RealRig<'c> {
    config: &'c CellConfig,
    cell: RealCell,
    pacer: RealPacer,
    pan_tilts: BTreeMap<String, PanTiltDevice>,
    cameras: BTreeMap<String, Calibrated<CameraDevice>>,
    projectors: BTreeMap<String, ProjectorDevice>,
}

impl<'c> RealRig<'c> {
    /// The devices of `cell`, opened from `config`.
    #[must_use]
    pub fn new(config: &'c CellConfig, cell: RealCell) -> Self {
        let pacer = cell.pacer();
        Self {
            config,
            cell,
            pacer,
            pan_tilts: BTreeMap::new(),
            cameras: BTreeMap::new(),
            projectors: BTreeMap::new(),
        }
    }
}

impl MeasureRig for RealRig<'_> {
    type PanTilt = PanTiltDevice;
    type Camera = Calibrated<CameraDevice>;
    type Projector = ProjectorDevice;
    type Pacer = RealPacer;

    fn sensor(
        &mut self,
        unit: &str,
        camera: &str,
        projector: &str,
    ) -> anyhow::Result<SensorDevices<'_, Self>> {
        let Self {
            config,
            cell,
            pacer,
            pan_tilts,
            cameras,
            projectors,
        } = self;
        let intrinsics = config
            .camera
            .iter()
            .map(|c| c.get_ref())
            .find(|c| c.name() == camera)
            .with_context(|| format!("no camera `{camera}` in the config"))?
            .intrinsics()
            .map_err(|e| config.locate(e))?;
        Ok(SensorDevices {
            pan_tilt: cached(pan_tilts, unit, |n| Ok(cell.take_pan_tilt(n)?))?,
            camera: cached(cameras, camera, |n| {
                Ok(Calibrated::new(cell.take_camera(n)?, intrinsics))
            })?,
            projector: cached(projectors, projector, |n| Ok(cell.take_projector(n)?))?,
            pacer,
        })
    }

    fn joint_positions(&mut self, arm: &str) -> anyhow::Result<Vec<f64>> {
        let a = self.cell.arm(arm)?;
        let mut js = vec![
            JointState {
                stamp: Timestamp::ZERO,
                position: 0.0,
                velocity: 0.0,
                effort: 0.0,
            };
            a.dof()
        ];
        a.joint_states(&mut js)?;
        Ok(js.iter().map(|j| j.position).collect())
    }

    fn now(&self) -> Timestamp {
        self.pacer.now()
    }

    fn world_from_optical(&self, _camera: &str) -> anyhow::Result<Option<Isometry3<f64>>> {
        Ok(None)
    }
}

/// `base_from_cam` against the simulator's optical pose (m, rad), when the
/// rig knows it.
fn chain_error<R: MeasureRig + ?Sized>(
    rig: &R,
    world_from_base: &Isometry3<f64>,
    camera: &str,
    base_from_cam: &Isometry3<f64>,
) -> anyhow::Result<Option<(f64, f64)>> {
    Ok(rig.world_from_optical(camera)?.map(|w| {
        let truth = world_from_base.inverse() * w;
        let d = truth.inverse() * base_from_cam;
        (d.translation.vector.norm(), d.rotation.angle())
    }))
}

/// A sensor aimed at the pipe, with its predicted view.
struct Plan {
    aim: PanTiltPair,
    /// Predicted depth of the visible pipe surface, m.
    z: (f64, f64),
    /// The disparity spread over 0.9 pitch (≤ 1 fits).
    spread: f64,
    dots_on_pipe: usize,
    depth_range: (f64, f64),
}

fn find_pipe(config: &CellConfig) -> anyhow::Result<Pipe> {
    let cylinders: Vec<_> = config
        .scene
        .iter()
        .map(|s| s.get_ref())
        .filter(|s| *s.shape.get_ref() == ShapeKind::Cylinder)
        .collect();
    let s = cylinders
        .iter()
        .find(|s| s.name.get_ref() == "pipe")
        .or_else(|| cylinders.first())
        .context("the scene has no cylinder (pipe) to measure")?;
    Ok(Pipe {
        name: s.name.get_ref().clone(),
        world_from_pipe: s.pose.get_ref().to_isometry(),
        radius: s.radius.as_ref().map_or(0.0, |r| *r.get_ref()),
        half_length: s.half_length.as_ref().map_or(0.0, |r| *r.get_ref()),
    })
}

fn sensors(config: &CellConfig) -> Vec<Sensor> {
    let on_unit = |m: &MountConfig, unit: &str| match m {
        MountConfig::PanTilt { unit: u, pose } if u.get_ref() == unit => {
            Some(pose.get_ref().to_isometry())
        }
        _ => None,
    };
    let mut out = Vec::new();
    for pt in &config.pan_tilt {
        let pt = pt.get_ref();
        let unit = pt.name.get_ref();
        let cam = config.camera.iter().find_map(|c| {
            let c = c.get_ref();
            on_unit(c.mount.get_ref(), unit).map(|p| (c.name.get_ref().clone(), p))
        });
        let proj = config.projector.iter().find_map(|c| {
            let c = c.get_ref();
            on_unit(c.mount.get_ref(), unit).map(|p| (c.name.get_ref().clone(), p))
        });
        let (head_height, resolution) = match pt.backend.get_ref() {
            PanTiltBackend::Sim(p) => (p.head_height, p.resolution),
            // A real unit: the reference unit's head (its simulated
            // stand-in's, a FLIR PTU-D46: 185.1428″ per position, the tilt
            // axis 0.08 m above the base).
            _ => {
                let d = hotcell_sim::SimPanTiltParams::default();
                (d.head_height, d.resolution)
            }
        };
        let sigma = resolution.abs() / 12f64.sqrt();
        let angle_sigma = PanTiltPair::new(sigma, sigma);
        if let (Some((camera, head_from_cam)), Some((projector, head_from_projector))) = (cam, proj)
        {
            out.push(Sensor {
                name: unit.strip_suffix("-pt").unwrap_or(unit).to_owned(),
                unit: unit.clone(),
                camera,
                projector,
                mount: pt.mount.get_ref().clone(),
                head_height,
                head_from_cam,
                head_from_projector,
                angle_sigma,
            });
        }
    }
    out
}

/// `mount_from_pantilt(pan, tilt)`: the head on the unit's base (the
/// simulator's head kinematics, hotcell_sim::pantilt).
fn mount_from_head(height: f64, a: PanTiltPair) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.0, 0.0, height),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a.pan)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), a.tilt),
    )
}

/// The robot base frame: the first arm's (`world_from_base`), or the
/// world when the cell has no arm.
fn world_from_base(config: &CellConfig) -> (String, Isometry3<f64>) {
    config.arm.first().map_or_else(
        || ("world".to_owned(), Isometry3::identity()),
        |a| {
            let a = a.get_ref();
            (
                format!("base of arm `{}`", a.name.get_ref()),
                a.world_from_base.get_ref().to_isometry(),
            )
        },
    )
}

/// `base_from_mount`: where the unit's base is: a world mount from the
/// config, an arm mount from the arm's measured joints (`rig`) through the
/// config's kinematic chain.
fn base_from_mount<R: MeasureRig + ?Sized>(
    config: &CellConfig,
    rig: &mut R,
    mount: &MountConfig,
) -> anyhow::Result<Isometry3<f64>> {
    let (_, world_from_base) = world_from_base(config);
    let mut arm_pose = |arm: &str, flange: bool| -> anyhow::Result<Isometry3<f64>> {
        let c = config
            .arm
            .iter()
            .map(|c| c.get_ref())
            .find(|c| c.name.get_ref() == arm)
            .with_context(|| format!("no arm `{arm}` to mount the sensor on"))?;
        let model = c.chain().map_err(|e| config.locate(e))?;
        let q = rig.joint_positions(arm)?;
        let base_from_tool = model.forward(&q)?;
        // The arm's own base may differ from the robot base frame.
        let world_from_arm = c.world_from_base.get_ref().to_isometry();
        let tool = world_from_base.inverse() * world_from_arm * base_from_tool;
        Ok(if flange {
            tool * model.flange_from_tool().inverse()
        } else {
            tool
        })
    };
    Ok(match mount {
        MountConfig::World(p) => world_from_base.inverse() * p.get_ref().to_isometry(),
        MountConfig::ArmFlange { arm, pose } => {
            arm_pose(arm.get_ref(), true)? * pose.get_ref().to_isometry()
        }
        MountConfig::ArmTool { arm, pose } => {
            arm_pose(arm.get_ref(), false)? * pose.get_ref().to_isometry()
        }
        MountConfig::PanTilt { .. } => bail!("a pan/tilt unit mounted on another is not supported"),
    })
}

/// The angle between neighbouring dots at the grid's centre, rad.
fn pitch(pattern: &BeamPattern) -> f64 {
    let (r, c) = (pattern.rows() / 2, pattern.cols() / 2);
    match (
        pattern.dot(r, c),
        pattern.dot(r, c + 1).or(pattern.dot(r, c - 1)),
    ) {
        (Some(a), Some(b)) => a.ray.angle(&b.ray),
        _ => 0.0,
    }
}

/// Aims `sensor` at `pipe` and predicts what it sees.
fn plan(
    sensor: &Sensor,
    base_from_mount: &Isometry3<f64>,
    base_from_pipe: &Isometry3<f64>,
    pipe: &Pipe,
    pattern: &BeamPattern,
    limits: &hotcell_hal::pantilt::PanTiltLimits,
) -> Plan {
    let mount_from_pipe = base_from_mount.inverse() * base_from_pipe;
    let head = Point3::new(0.0, 0.0, sensor.head_height);
    let pipe_from_mount = mount_from_pipe.inverse();
    let h = (pipe_from_mount * head)
        .z
        .clamp(-pipe.half_length, pipe.half_length);
    let target = mount_from_pipe * Point3::new(0.0, 0.0, h);
    let d = target - head;
    let aim = PanTiltPair::new(
        limits.pan.clamp(d.y.atan2(d.x)).unwrap_or(0.0),
        limits
            .tilt
            .clamp((-d.z).atan2(d.x.hypot(d.y)))
            .unwrap_or(0.0),
    );
    let mount_from_cam = mount_from_head(sensor.head_height, aim) * sensor.head_from_cam;
    let cam_from_pipe = mount_from_cam.inverse() * mount_from_pipe;
    let cam_from_projector = sensor.head_from_cam.inverse() * sensor.head_from_projector;
    let cam_centre = cam_from_pipe.inverse() * Point3::origin();
    // The dots on the nominal pipe: each projector ray against the
    // cylinder, the near hit, kept when it faces the camera.
    let (mut zmin, mut zmax, mut n) = (f64::INFINITY, 0.0f64, 0);
    let pipe_from_cam = cam_from_pipe.inverse();
    let o = pipe_from_cam * (cam_from_projector * Point3::origin());
    for dot in pattern.dots() {
        let dir = pipe_from_cam * (cam_from_projector * dot.ray.into_inner());
        let (a, b, c) = (
            dir.x * dir.x + dir.y * dir.y,
            2.0 * (o.x * dir.x + o.y * dir.y),
            o.x * o.x + o.y * o.y - pipe.radius * pipe.radius,
        );
        let disc = b * b - 4.0 * a * c;
        if a <= 0.0 || disc <= 0.0 {
            continue;
        }
        let s = (-b - disc.sqrt()) / (2.0 * a);
        let p = o + dir * s;
        if s <= 0.0 || p.z.abs() > pipe.half_length {
            continue;
        }
        let normal = Vector3::new(p.x, p.y, 0.0);
        if normal.dot(&(cam_centre - p)) <= 0.0 {
            continue;
        }
        let z = (cam_from_pipe * p).z;
        zmin = zmin.min(z);
        zmax = zmax.max(z);
        n += 1;
    }
    let b = cam_from_projector.translation.vector.norm();
    let pitch = pitch(pattern);
    let budget = 0.9 * pitch;
    if n == 0 || !(b > 0.0 && pitch > 0.0) {
        return Plan {
            aim,
            z: (f64::NAN, f64::NAN),
            spread: f64::INFINITY,
            dots_on_pipe: 0,
            depth_range: (f64::NAN, f64::NAN),
        };
    }
    let spread = b * (1.0 / zmin - 1.0 / zmax) / budget;
    // Centred in inverse depth when it fits; from the front surface back
    // when it does not (the far edge is then lost, not aliased).
    let inv_mid = if spread <= 1.0 {
        0.5 * (1.0 / zmin + 1.0 / zmax)
    } else {
        1.0 / zmin - 0.5 * budget / b
    };
    let depth_range = CorrespondenceConfig::unambiguous_range(1.0 / inv_mid, b, pitch, 0.9);
    Plan {
        aim,
        z: (zmin, zmax),
        spread,
        dots_on_pipe: n,
        depth_range,
    }
}

/// `hotcell measure`: loads `args.config`, measures the pipe on a fresh
/// simulated cell ([`measure_pipe`]), writes the images and prints the
/// result.
///
/// # Errors
/// A measurement that fails, an output that cannot be written.
pub fn run(args: &MeasureArgs) -> anyhow::Result<ExitCode> {
    let config = match config::load(&args.config) {
        Ok(c) => c,
        Err(e) => {
            let _ = writeln!(std::io::stderr(), "error: {e}");
            return Ok(ExitCode::from(2));
        }
    };
    let real_cell = config.has_real_backends();
    let sensor_name = args.sensor.as_deref();
    let r = if real_cell {
        let cell = match real::open(&config) {
            Ok(c) => c,
            Err(e) => {
                let _ = writeln!(std::io::stderr(), "error: {e}");
                return Ok(ExitCode::from(2));
            }
        };
        let mut rig = RealRig::new(&config, cell);
        if args.aim {
            aim_and_measure_pipe_with(&config, &mut rig, sensor_name)?
        } else {
            measure_pipe_with(&config, &mut rig, sensor_name)?
        }
    } else {
        let cell = match crate::cell::build_sim(&config) {
            Ok(c) => c,
            Err(e) => {
                let _ = writeln!(std::io::stderr(), "error: {e}");
                return Ok(ExitCode::from(2));
            }
        };
        if args.aim {
            aim_and_measure_pipe(&config, &cell, sensor_name)?
        } else {
            measure_pipe(&config, &cell, sensor_name)?
        }
    };
    let PipeMeasurement {
        measurement: m,
        frame_name,
        sensor,
        camera,
        projector,
        pan_tilt,
        depth_range,
        predicted_depth,
        chain_error,
        frame,
        intrinsics: k,
        perception: pc,
        configured,
        located_by,
        views_scanned,
        locate_seconds,
        frame_points,
        ..
    } = r;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut detector = Detector::new(pc.detect);
    let detections: Vec<Point2<f64>> = detector
        .detect(&frame.as_frame(), &k)?
        .iter()
        .map(|d| d.centroid)
        .collect();
    let grid_path = args.out.join("grid.png");
    let range_path = args.out.join("range.png");
    let csv_path = args.out.join("range.csv");
    write_grid(&frame, &detections, &m, frame_points, &grid_path)?;
    write_range(&frame, &m, &k, depth_range, &range_path)?;
    write_csv(&m, &csv_path)?;

    let axis_point_sigma = m.axis_point_covariance.trace().sqrt();
    let axis_dir_sigma = m.axis_dir_covariance.trace().sqrt();
    let configured_json = configured.as_ref().map(|c| {
        let axis = c.base_from_pipe.rotation * Vector3::z();
        let point = c.base_from_pipe * Point3::origin();
        serde_json::json!({
            "name": c.name,
            "radius_m": c.radius,
            "axis_point_m": [point.x, point.y, point.z],
            "axis_dir": [axis.x, axis.y, axis.z],
        })
    });
    let mut o = std::io::stdout().lock();
    if args.json {
        let v = serde_json::json!({
            "sensor": sensor,
            "camera": camera,
            "projector": projector,
            "frame": frame_name,
            "pan_tilt_rad": [pan_tilt.pan, pan_tilt.tilt],
            "depth_range_m": [depth_range.0, depth_range.1],
            "predicted_depth_m": [predicted_depth.0, predicted_depth.1],
            "radius_m": m.radius,
            "radius_sigma_m": m.radius_sigma,
            "axis_point_m": [m.axis_point.x, m.axis_point.y, m.axis_point.z],
            "axis_point_sigma_m": axis_point_sigma,
            "axis_dir": [m.axis_dir.x, m.axis_dir.y, m.axis_dir.z],
            "axis_dir_sigma_rad": axis_dir_sigma,
            "extent_m": m.extent,
            "points_used": m.points_used,
            "points_triangulated": m.points.len(),
            "detections": detections.len(),
            "normalized_rms": m.diagnostics.normalized_rms,
            "chain_error_m": chain_error.map(|c| c.0),
            "chain_error_rad": chain_error.map(|c| c.1),
            "configured": configured_json,
            "located_by": located_by.as_str(),
            "views_scanned": views_scanned,
            "views_fused": m.views,
            "locate_time_s": locate_seconds,
            "grid_image": grid_path.display().to_string(),
            "range_image": range_path.display().to_string(),
            "range_csv": csv_path.display().to_string(),
        });
        writeln!(o, "{v}")?;
    } else {
        writeln!(
            o,
            "{}: pipe measured by `{}` (pan {:.4} rad, tilt {:.4} rad; working range {:.3}–{:.3} m, predicted surface {:.3}–{:.3} m)",
            config.name(),
            sensor,
            pan_tilt.pan,
            pan_tilt.tilt,
            depth_range.0,
            depth_range.1,
            predicted_depth.0,
            predicted_depth.1
        )?;
        writeln!(o, "frame: {frame_name}")?;
        writeln!(
            o,
            "located by  {}: {} view(s), {:.3} s {}; model from {} view(s)",
            located_by.as_str(),
            views_scanned,
            locate_seconds,
            if real_cell { "wall time" } else { "simulated" },
            m.views
        )?;
        writeln!(o, "radius      {:.5} m ± {:.5} m", m.radius, m.radius_sigma)?;
        writeln!(
            o,
            "axis point  [{:.5}, {:.5}, {:.5}] m ± {:.5} m across the axis",
            m.axis_point.x, m.axis_point.y, m.axis_point.z, axis_point_sigma
        )?;
        writeln!(
            o,
            "axis dir    [{:.5}, {:.5}, {:.5}] ± {:.5} rad",
            m.axis_dir.x, m.axis_dir.y, m.axis_dir.z, axis_dir_sigma,
        )?;
        if let Some(c) = &configured {
            let axis = c.base_from_pipe.rotation * Vector3::z();
            let point = c.base_from_pipe * Point3::origin();
            writeln!(
                o,
                "configured  `{}`: radius {:.5} m, axis point [{:.5}, {:.5}, {:.5}] m, dir [{:.5}, {:.5}, {:.5}]",
                c.name, c.radius, point.x, point.y, point.z, axis.x, axis.y, axis.z
            )?;
        }
        writeln!(
            o,
            "points      {} used of {} triangulated ({} detections), extent {:.3} m, normalised RMS {:.3}",
            m.points_used,
            m.points.len(),
            detections.len(),
            m.extent,
            m.diagnostics.normalized_rms
        )?;
        if let Some((m, rad)) = chain_error {
            writeln!(
                o,
                "chain       base_from_cam vs simulator: {m:.2e} m, {rad:.2e} rad (encoder quantisation)",
            )?;
        }
        writeln!(o, "grid image: {}", grid_path.display())?;
        writeln!(o, "range image: {}", range_path.display())?;
        writeln!(o, "range map: {}", csv_path.display())?;
    }
    Ok(ExitCode::SUCCESS)
}

/// One structured-light measurement of the pipe, its inputs and the
/// figures `hotcell measure` prints.
#[derive(Debug, Clone)]
pub struct PipeMeasurement {
    /// The cylinder measured, in the robot base frame (`frame_name`).
    pub measurement: CylinderMeasurement,
    /// What the robot base frame is (the base of the config's first arm, or
    /// the world).
    pub frame_name: String,
    /// `world_from_base` of that frame (the config's first arm).
    pub world_from_base: Isometry3<f64>,
    /// The B1toC1 chain the measurement used.
    pub base_from_cam: Isometry3<f64>,
    /// The sensor (pan/tilt unit without `-pt`).
    pub sensor: String,
    /// Its camera.
    pub camera: String,
    /// Its projector.
    pub projector: String,
    /// The unit's measured angles at the capture, rad.
    pub pan_tilt: PanTiltPair,
    /// The correspondence gate's depth window, m.
    pub depth_range: (f64, f64),
    /// The predicted depth of the visible nominal pipe surface, m.
    pub predicted_depth: (f64, f64),
    /// `base_from_cam` against the simulator's optical pose: (m, rad);
    /// `None` on a real cell (no ground truth).
    pub chain_error: Option<(f64, f64)>,
    /// The frame measured.
    pub frame: OwnedFrame,
    /// The camera's intrinsics.
    pub intrinsics: CameraIntrinsics,
    /// The chain's configuration.
    pub perception: PerceptionConfig,
    /// The config's nominal pipe, when its scene has one (reported beside
    /// the measurement; a scan does not use it).
    pub configured: Option<ConfiguredPipe>,
    /// How the pipe was located.
    pub located_by: Locate,
    /// Views taken to locate it: the scan's views over every sensor tried
    /// (the re-centred view not counted); 1 when aimed.
    pub views_scanned: usize,
    /// Simulated time spent locating and measuring it, s.
    pub locate_seconds: f64,
    /// The scan's views with the sensor that found it (empty when aimed).
    pub scan_views: Vec<ViewRecord>,
    /// How many of the range points come from `frame` (the first ones;
    /// a scan fits several frames of its final view together).
    pub frame_points: usize,
}

/// The config's nominal pipe, robot base frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfiguredPipe {
    /// Its name in the scene.
    pub name: String,
    /// Its radius, m.
    pub radius: f64,
    /// Its pose (z along the axis).
    pub base_from_pipe: Isometry3<f64>,
}

/// How `measure_pipe` located the pipe.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Locate {
    /// Inspection: a pan/tilt scan with structured light.
    Scan,
    /// Aimed at the config's nominal pipe pose.
    Aim,
}

impl Locate {
    /// `"scan"` or `"aim"`.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Scan => "scan",
            Self::Aim => "aim",
        }
    }
}

/// Runs the measurement `hotcell measure --aim` does on the simulated
/// `cell` built from `config` ([`aim_and_measure_pipe_with`] on its
/// [`SimRig`]).
///
/// # Errors
/// As [`aim_and_measure_pipe_with`].
pub fn aim_and_measure_pipe(
    config: &CellConfig,
    cell: &SimCellHandle,
    sensor_name: Option<&str>,
) -> anyhow::Result<PipeMeasurement> {
    aim_and_measure_pipe_with(config, &mut SimRig::new(cell), sensor_name)
}

/// The measurement `hotcell measure --aim` does, on the devices of `rig`:
/// chooses the sensor (`sensor_name`, or the one whose range fits the
/// config's nominal pipe best), aims its pan/tilt unit at the config's
/// nominal pipe (waiting until it settles), grabs a frame with the
/// projector on and measures the cylinder through the base-frame chain.
///
/// # Errors
/// No pipe or sensor in the config, no sensor seeing the pipe, a device
/// error, or the perception chain's refusal (with the plan's figures).
pub fn aim_and_measure_pipe_with<R: MeasureRig + ?Sized>(
    config: &CellConfig,
    rig: &mut R,
    sensor_name: Option<&str>,
) -> anyhow::Result<PipeMeasurement> {
    let pipe = find_pipe(config)?;
    let (_, world_from_base) = world_from_base(config);
    let configured = ConfiguredPipe {
        name: pipe.name.clone(),
        radius: pipe.radius,
        base_from_pipe: world_from_base.inverse() * pipe.world_from_pipe,
    };
    aim_and_measure(config, rig, sensor_name, pipe, Some(configured))
}

/// Aims a sensor at `pipe` (the config's nominal one, or the one a scan
/// located) and measures: the body of [`aim_and_measure_pipe_with`].
#[allow(clippy::too_many_lines)]
fn aim_and_measure<R: MeasureRig + ?Sized>(
    config: &CellConfig,
    rig: &mut R,
    sensor_name: Option<&str>,
    pipe: Pipe,
    configured: Option<ConfiguredPipe>,
) -> anyhow::Result<PipeMeasurement> {
    let started = rig.now();
    let (frame_name, world_from_base) = world_from_base(config);
    let base_from_pipe = world_from_base.inverse() * pipe.world_from_pipe;
    let all = sensors(config);
    if all.is_empty() {
        bail!(
            "the cell has no structured-light sensor (a pan/tilt unit carrying a camera and a projector)"
        );
    }
    let candidates: Vec<&Sensor> = match sensor_name {
        Some(name) => {
            let s = all
                .iter()
                .find(|s| s.name == name || s.unit == name)
                .with_context(|| {
                    let names: Vec<&str> = all.iter().map(|s| s.name.as_str()).collect();
                    format!("no sensor `{name}` (the cell has {})", names.join(", "))
                })?;
            vec![s]
        }
        None => all.iter().collect(),
    };
    let mut best: Option<(&Sensor, Plan, Isometry3<f64>)> = None;
    for s in candidates {
        let mount = base_from_mount(config, rig, &s.mount)?;
        let d = rig.sensor(&s.unit, &s.camera, &s.projector)?;
        let p = plan(
            s,
            &mount,
            &base_from_pipe,
            &pipe,
            d.projector.pattern(),
            &d.pan_tilt.limits(),
        );
        let better = best.as_ref().is_none_or(|(_, b, _)| {
            (p.spread.min(1.0), -(p.dots_on_pipe as f64))
                < (b.spread.min(1.0), -(b.dots_on_pipe as f64))
        });
        if p.dots_on_pipe > 0 && better {
            best = Some((s, p, mount));
        }
    }
    let Some((sensor, plan, base_from_mount)) = best else {
        bail!(
            "no sensor sees the pipe `{}` at its configured pose",
            pipe.name
        );
    };

    // Aim, wait for the unit, grab a frame with the projector on.
    let d = rig.sensor(&sensor.unit, &sensor.camera, &sensor.projector)?;
    d.pan_tilt.move_to(plan.aim)?;
    let mut state = d.pan_tilt.state()?;
    for _ in 0..500 {
        d.pacer.wait(Duration::from_millis(10));
        state = d.pan_tilt.state()?;
        let settled = (state.position.pan - plan.aim.pan).abs() < 2e-3
            && (state.position.tilt - plan.aim.tilt).abs() < 2e-3
            && state.velocity.pan.abs() + state.velocity.tilt.abs() < 1e-6;
        if settled {
            break;
        }
    }
    d.projector.set_enabled(true)?;
    let pattern = d.projector.pattern().clone();
    d.pacer.wait(Duration::from_millis(40));
    let k = d.camera.intrinsics();
    let frame = d.camera.capture().map(|f| f.to_owned_frame());
    let off = d.projector.set_enabled(false);
    let frame = frame?;
    off?;
    let state = d.pan_tilt.state().map_or(state, |s| s);

    // B1toC1 through the kinematic chain, from the measured angles, with
    // the encoders' quantisation as its uncertainty.
    let geometry = sensor.geometry(base_from_mount);
    let base_from_cam = geometry.base_from_cam(state.position);
    let chain = geometry.chain_covariance(state.position);
    let cam_from_projector = sensor.head_from_cam.inverse() * sensor.head_from_projector;
    let chain_error = chain_error(rig, &world_from_base, &sensor.camera, &base_from_cam)?;

    let mut pc = PerceptionConfig::default();
    pc.correspond.depth_range = plan.depth_range;
    let mut perception = Perception::new(pc);
    let m = perception
        .measure_in_chain(
            &frame.as_frame(),
            &k,
            &pattern,
            &cam_from_projector,
            &base_from_cam,
            &chain,
        )
        .with_context(|| {
            format!(
                "measuring the pipe with `{}` (predicted surface {:.3}–{:.3} m deep, {} dots; working range {:.3}–{:.3} m; disparity spread {:.2} of the unambiguous budget)",
                sensor.name,
                plan.z.0,
                plan.z.1,
                plan.dots_on_pipe,
                plan.depth_range.0,
                plan.depth_range.1,
                plan.spread
            )
        })?;

    Ok(PipeMeasurement {
        measurement: m,
        frame_name,
        world_from_base,
        base_from_cam,
        sensor: sensor.name.clone(),
        camera: sensor.camera.clone(),
        projector: sensor.projector.clone(),
        pan_tilt: state.position,
        depth_range: plan.depth_range,
        predicted_depth: plan.z,
        chain_error,
        frame,
        intrinsics: k,
        perception: pc,
        configured,
        located_by: Locate::Aim,
        views_scanned: 1,
        locate_seconds: rig.now().saturating_since(started).as_secs_f64(),
        scan_views: Vec::new(),
        frame_points: usize::MAX,
    })
}

/// The inspection parameters [`measure_pipe`] scans with: the config's
/// `[inspection]` ranges over the controllers' defaults
/// (`InspectionConfig::default()`: depths 0.4–2.0 m, radii 0.03–0.6 m,
/// the unit's whole travel from its current direction, 30 % overlap).
/// Nothing of the config's pipe is used.
#[must_use]
pub fn scan_config(config: &CellConfig) -> InspectionConfig {
    let mut c = InspectionConfig::default();
    let Some(s) = config.inspection.as_ref().map(|s| s.get_ref()) else {
        return c;
    };
    let bounds = |v: Option<[f64; 2]>| v.and_then(|[a, b]| hotcell_hal::Bounds::try_new(a, b).ok());
    if let Some([a, b]) = s.radius {
        c.radius_range = (a, b);
    }
    if let Some([a, b]) = s.depth {
        c.depth_range = (a, b);
    }
    c.pan = bounds(s.pan).or(c.pan);
    c.tilt = bounds(s.tilt).or(c.tilt);
    c.overlap = s.overlap.unwrap_or(c.overlap);
    c
}

/// Runs the measurement `hotcell measure` does on the simulated `cell`
/// built from `config` ([`measure_pipe_with`] on its [`SimRig`]: the
/// simulator stepped in lockstep by [`SimPacer`]).
///
/// # Errors
/// As [`measure_pipe_with`].
pub fn measure_pipe(
    config: &CellConfig,
    cell: &SimCellHandle,
    sensor_name: Option<&str>,
) -> anyhow::Result<PipeMeasurement> {
    measure_pipe_with(config, &mut SimRig::new(cell), sensor_name)
}

/// The measurement `hotcell measure` does, on the devices of `rig`,
/// without the config's pipe pose: inspection ([`Scanner::inspect`],
/// parameters from [`scan_config`]) with the sensor `sensor_name` (or
/// `[inspection] sensor`), or each sensor in turn (world-mounted first)
/// until one finds a cylinder of the scan's radius range; time advances
/// through the rig's pacer.
///
/// # Errors
/// No sensor in the config, an unknown sensor, no pipe found by any
/// sensor (the views scanned by each), a device error, or a refused
/// inspection configuration.
pub fn measure_pipe_with<R: MeasureRig + ?Sized>(
    config: &CellConfig,
    rig: &mut R,
    sensor_name: Option<&str>,
) -> anyhow::Result<PipeMeasurement> {
    let started = rig.now();
    let (frame_name, world_from_base) = world_from_base(config);
    let configured = find_pipe(config).ok().map(|p| ConfiguredPipe {
        name: p.name,
        radius: p.radius,
        base_from_pipe: world_from_base.inverse() * p.world_from_pipe,
    });
    let all = sensors(config);
    if all.is_empty() {
        bail!(
            "the cell has no structured-light sensor (a pan/tilt unit carrying a camera and a projector)"
        );
    }
    let configured_sensor = config
        .inspection
        .as_ref()
        .and_then(|s| s.get_ref().sensor.as_deref());
    let mut candidates: Vec<&Sensor> = match sensor_name.or(configured_sensor) {
        Some(name) => {
            let s = all
                .iter()
                .find(|s| s.name == name || s.unit == name)
                .with_context(|| {
                    let names: Vec<&str> = all.iter().map(|s| s.name.as_str()).collect();
                    format!("no sensor `{name}` (the cell has {})", names.join(", "))
                })?;
            vec![s]
        }
        None => all.iter().collect(),
    };
    candidates.sort_by_key(|s| !matches!(s.mount, MountConfig::World(_)));
    let inspection = scan_config(config);
    let mut views = 0;
    let mut misses = Vec::new();
    for sensor in candidates {
        let geometry = sensor.geometry(base_from_mount(config, rig, &sensor.mount)?);
        let d = rig.sensor(&sensor.unit, &sensor.camera, &sensor.projector)?;
        let mut scanner = Scanner::new(inspection)?;
        let i = match scanner.inspect(&geometry, d.pan_tilt, d.camera, d.projector, d.pacer) {
            Ok(i) => i,
            Err(InspectionError::NotFound { views: v, .. }) => {
                views += v;
                misses.push(format!("`{}`: {v} views", sensor.name));
                continue;
            }
            Err(e) => {
                return Err(e).with_context(|| format!("inspection with `{}`", sensor.name));
            }
        };
        views += i.views.len();
        let chain_error = chain_error(rig, &world_from_base, &sensor.camera, &i.base_from_cam)?;
        return Ok(PipeMeasurement {
            measurement: i.measurement,
            frame_name,
            world_from_base,
            base_from_cam: i.base_from_cam,
            sensor: sensor.name.clone(),
            camera: sensor.camera.clone(),
            projector: sensor.projector.clone(),
            pan_tilt: i.pan_tilt,
            depth_range: i.depth_range,
            predicted_depth: i.predicted_depth,
            chain_error,
            frame: i.frame,
            intrinsics: i.intrinsics,
            perception: i.perception,
            configured,
            located_by: Locate::Scan,
            views_scanned: views,
            locate_seconds: rig.now().saturating_since(started).as_secs_f64(),
            scan_views: i.views,
            frame_points: i.frame_points,
        });
    }
    bail!(
        "no cylinder of radius {:.3}–{:.3} m found by scanning ({})",
        inspection.radius_range.0,
        inspection.radius_range.1,
        misses.join(", ")
    )
}

/// An RGB copy of a grey frame.
fn rgb_of(frame: &OwnedFrame) -> anyhow::Result<(u32, u32, Vec<u8>)> {
    let f = frame.meta.format;
    if f.pixel_format != PixelFormat::Grey8 {
        bail!(
            "the camera gave a {} frame; measure draws on GREY",
            f.pixel_format
        );
    }
    let mut rgb = Vec::with_capacity(frame.data.len() * 3);
    for y in 0..f.height {
        for x in 0..f.width {
            let v = frame.as_frame().luma(x, y).unwrap_or(0);
            rgb.extend_from_slice(&[v, v, v]);
        }
    }
    Ok((f.width, f.height, rgb))
}

fn put(rgb: &mut [u8], w: u32, h: u32, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && x < i64::from(w) && y < i64::from(h) {
        let i = ((y as usize) * (w as usize) + x as usize) * 3;
        rgb[i..i + 3].copy_from_slice(&c);
    }
}

fn save(
    name: &str,
    w: u32,
    h: u32,
    rgb: Vec<u8>,
    path: &Path,
    like: &OwnedFrame,
) -> anyhow::Result<()> {
    let img = OwnedFrame {
        meta: hotcell_hal::camera::FrameMeta {
            format: FrameFormat::packed(PixelFormat::Rgb8, w, h),
            ..like.meta
        },
        data: rgb,
    };
    hotcell_drivers::v4l2::write_image(name, &img.as_frame(), path)
        .with_context(|| format!("writing {}", path.display()))
}

/// The frame with detections (red crosses) and the fit's correspondences
/// in it (green rings: the inliers among its first `frame_points` range
/// points).
fn write_grid(
    frame: &OwnedFrame,
    detections: &[Point2<f64>],
    m: &CylinderMeasurement,
    frame_points: usize,
    path: &Path,
) -> anyhow::Result<()> {
    let (w, h, mut rgb) = rgb_of(frame)?;
    for d in detections {
        let (x, y) = (d.x.round() as i64, d.y.round() as i64);
        for k in -4..=4 {
            put(&mut rgb, w, h, x + k, y, [255, 40, 40]);
            put(&mut rgb, w, h, x, y + k, [255, 40, 40]);
        }
    }
    for &i in m.camera_fit.inliers.iter().filter(|&&i| i < frame_points) {
        let Some(d) = m.points.get(i).and_then(|p| detections.get(p.detection)) else {
            continue;
        };
        for s in 0..48 {
            let a = f64::from(s) * core::f64::consts::TAU / 48.0;
            let (x, y) = (d.x + 7.0 * a.cos(), d.y + 7.0 * a.sin());
            put(
                &mut rgb,
                w,
                h,
                x.round() as i64,
                y.round() as i64,
                [40, 255, 40],
            );
        }
    }
    save("grid", w, h, rgb, path, frame)
}

/// The range map: each point a disc at its pixel, coloured by depth
/// across the working range (near blue → far red), fit inliers bright.
fn write_range(
    frame: &OwnedFrame,
    m: &CylinderMeasurement,
    k: &hotcell_hal::camera::CameraIntrinsics,
    range: (f64, f64),
    path: &Path,
) -> anyhow::Result<()> {
    let (w, h) = (frame.meta.format.width, frame.meta.format.height);
    let mut rgb = vec![0u8; (w as usize) * (h as usize) * 3];
    let inliers: std::collections::BTreeSet<usize> = m.camera_fit.inliers.iter().copied().collect();
    for (i, p) in m.points.iter().enumerate() {
        let Some(px) = k.project(&p.point) else {
            continue;
        };
        let t = ((p.point.z - range.0) / (range.1 - range.0)).clamp(0.0, 1.0);
        let scale = if inliers.contains(&i) { 1.0 } else { 0.4 };
        let c = [
            (255.0 * t * scale) as u8,
            (255.0 * (1.0 - (2.0 * t - 1.0).abs()) * scale) as u8,
            (255.0 * (1.0 - t) * scale) as u8,
        ];
        let (x, y) = (px.x.round() as i64, px.y.round() as i64);
        for dy in -6i64..=6 {
            for dx in -6i64..=6 {
                if dx * dx + dy * dy <= 36 {
                    put(&mut rgb, w, h, x + dx, y + dy, c);
                }
            }
        }
    }
    save("range", w, h, rgb, path, frame)
}

fn write_csv(m: &CylinderMeasurement, path: &Path) -> anyhow::Result<()> {
    let inliers: std::collections::BTreeSet<usize> = m.camera_fit.inliers.iter().copied().collect();
    let mut s = String::from("x_m,y_m,z_m,sigma_m,dot,inlier\n");
    for (i, p) in m.points.iter().enumerate() {
        s.push_str(&format!(
            "{:.6},{:.6},{:.6},{:.3e},{},{}\n",
            p.point.x,
            p.point.y,
            p.point.z,
            p.covariance.trace().sqrt(),
            p.dot,
            u8::from(inliers.contains(&i))
        ));
    }
    std::fs::write(path, s).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;

    /// Every sensor's chain `base_from_cam` — a world mount from the config,
    /// an arm mount from the arm's measured joints through the config's
    /// chain (as over iceoryx2) — is the simulator's optical pose of its
    /// camera to within the encoders' quantisation, at the start pose and
    /// after the arm and the units moved.
    #[test]
    fn the_chain_of_every_sensor_matches_the_simulators_camera_pose() {
        let config =
            config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim-cell.toml")).unwrap();
        let cell = crate::cell::build_sim(&config).unwrap();
        let sim = cell.sim().clone();
        let (_, world_from_base) = world_from_base(&config);
        let all = sensors(&config);
        assert_eq!(all.len(), 3, "sl-base, sl-wrist, sl-tool");
        assert!(
            all.iter()
                .any(|s| matches!(s.mount, MountConfig::ArmFlange { .. }))
                && all
                    .iter()
                    .any(|s| matches!(s.mount, MountConfig::ArmTool { .. })),
            "arm-mounted sensors are checked too"
        );
        let mut rig = SimRig::new(&cell);
        let mut arm = sim.arm("arm").unwrap();
        arm.enable().unwrap();
        for pose in 0..2 {
            if pose == 1 {
                use hotcell_hal::servo::ArmPosition as _;
                arm.command_positions(&[0.2, -1.4, 1.2, -1.2, -1.4, 0.3])
                    .unwrap();
                for s in &all {
                    let d = rig.sensor(&s.unit, &s.camera, &s.projector).unwrap();
                    d.pan_tilt.move_to(PanTiltPair::new(0.3, -0.2)).unwrap();
                }
                sim.step(Duration::from_secs(3));
            }
            for s in &all {
                let mount = base_from_mount(&config, &mut rig, &s.mount).unwrap();
                let angles = rig
                    .sensor(&s.unit, &s.camera, &s.projector)
                    .unwrap()
                    .pan_tilt
                    .state()
                    .unwrap()
                    .position;
                let base_from_cam = s.geometry(mount).base_from_cam(angles);
                let (m, rad) = chain_error(&rig, &world_from_base, &s.camera, &base_from_cam)
                    .unwrap()
                    .unwrap();
                // Half a count on each axis, at most ~0.2 m from the axes.
                let count = s.angle_sigma.pan * 12f64.sqrt();
                assert!(
                    rad <= count && m <= 0.2 * count,
                    "{} at pose {pose}: {m:e} m, {rad:e} rad (a count is {count:e} rad)",
                    s.name
                );
            }
        }
    }
}
