//! The teleautonomy experiment on the simulated cell (the paper's §III.C):
//! a circumferential cut of the scene's pipe with the arm's circular saw,
//! run by manual teleoperation (the simulated operator's master commands
//! through the teleoperation schema alone) and by teleautonomy
//! ([`TeleautoController`]), on the same seed. Shared by `hotcell demo`
//! and the integration tests.
//!
//! The pipe's model comes from [`PipeSource`]: [`PerceivedPipe`] measures
//! it with structured light on the cut's cell (perception's cylinder fit,
//! the pipe's pose unknown to the controller until perceived);
//! [`GroundTruthPipe`] reads the scene's cylinder (**ground truth**, the
//! reference the perceived runs are compared with).
//!
//! The manual operator: looks at the tool through the cell's cameras
//! (ground truth seen with `vision_noise` and `reaction_delay`, refreshed at
//! `update_rate`), steers the master device like a proportional controller
//! towards the start of the cut, then along the path at the careful speed
//! `manual_speed`; the simulator adds its tremor and bias to the master
//! command.

use core::time::Duration;
use std::collections::VecDeque;

use hotcell_controllers::perception::agents;
use hotcell_controllers::teleauto::{
    ArcPath, CutSpec, Hold, Mode, PipeModel, State, TeleautoConfig, TeleautoController,
    TeleautoError, ToolStage, generate_tool_path,
};
use hotcell_drivers::arm::ServoArmError;
use hotcell_hal::force::ForceSensorBias;
use hotcell_hal::servo::ArmVelocity;
use hotcell_sim::scene::Shape;
use hotcell_sim::{FaultKind, FaultSpec, OperatorIntent, device_rng};
use nalgebra::{Isometry3, Unit, UnitQuaternion, Vector3, Vector6};

use crate::cell::{SimCellHandle, build_sim};
use crate::config::{CellConfig, ToolConfig};
use crate::telecollab::TelecollabError;

/// Six joints: the reference arm.
pub const DOF: usize = 6;

fn invalid(what: &'static str, reason: impl Into<String>) -> TelecollabError {
    TelecollabError::Invalid {
        what,
        reason: reason.into(),
    }
}

/// The controller's error as the experiment's, the controller's error kept
/// as the source ([`TelecollabError::Teleauto`]).
fn ctl_err(e: TeleautoError) -> TelecollabError {
    TelecollabError::Teleauto(e)
}

/// An arm of joint drives (CAN drives, say) failing during the cut: the
/// drives' error as the source ([`TelecollabError::ArmDrives`]), its whole
/// chain kept.
impl<E: hotcell_hal::Error + Send + Sync + 'static> From<ServoArmError<E>> for TelecollabError {
    fn from(e: ServoArmError<E>) -> Self {
        Self::ArmDrives {
            kind: hotcell_hal::Error::kind(&e),
            source: Box::new(e),
        }
    }
}

#[cfg(test)]
mod error_chain_tests {
    use core::error::Error as _;

    use hotcell_hal::ErrorKind;

    use super::*;

    fn chain(e: &dyn core::error::Error) -> Vec<String> {
        let mut out = vec![e.to_string()];
        let mut s = e.source();
        while let Some(x) = s {
            out.push(x.to_string());
            s = x.source();
        }
        out
    }

    #[derive(Debug)]
    struct Link(&'static str, Option<Box<Link>>);

    impl core::fmt::Display for Link {
        fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
            f.write_str(self.0)
        }
    }

    impl core::error::Error for Link {
        fn source(&self) -> Option<&(dyn core::error::Error + 'static)> {
            self.1
                .as_deref()
                .map(|s| s as &(dyn core::error::Error + 'static))
        }
    }

    #[test]
    fn controller_errors_keep_kind_and_source_chain() {
        let inner = Link(
            "drive 3: following error",
            Some(Box::new(Link("bus off", None))),
        );
        let e = TeleautoError::Device {
            device: "arm",
            kind: ErrorKind::Disconnected,
            source: Box::new(inner),
        };
        let t = ctl_err(e);
        assert_eq!(t.kind(), ErrorKind::Disconnected);
        assert!(matches!(t, TelecollabError::Teleauto(_)));
        let c = chain(&t);
        assert_eq!(
            c,
            [
                "teleautonomy controller",
                "arm: disconnected",
                "drive 3: following error",
                "bus off"
            ]
            .map(str::to_owned)
            .to_vec(),
            "{c:?}"
        );
        let e = TeleautoError::InvalidParameter {
            what: "cut speed",
            reason: "must be > 0".into(),
        };
        let t = ctl_err(e);
        assert_eq!(t.kind(), ErrorKind::InvalidCommand);
        assert_eq!(
            t.source().map(ToString::to_string).as_deref(),
            Some("cut speed: must be > 0")
        );
    }
}

/// Where the controller's model of the pipe comes from (inspection's
/// output): perception's cylinder fit, or ground truth for reference.
pub trait PipeSource {
    /// The pipe in the arm's base frame, given `world_from_base`.
    ///
    /// # Errors
    /// [`TelecollabError::Missing`] when there is no such pipe.
    fn pipe_model(
        &self,
        handle: &SimCellHandle,
        world_from_base: &Isometry3<f64>,
    ) -> Result<PipeModel, TelecollabError>;
}

/// The scene's cylinder named `name`, read from the simulator (ground
/// truth).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GroundTruthPipe {
    /// The scene primitive.
    pub name: String,
}

/// The pipe `name` in the world frame (ground truth).
///
/// # Errors
/// [`TelecollabError::Missing`] when the scene has no such cylinder.
pub fn world_pipe(handle: &SimCellHandle, name: &str) -> Result<PipeModel, TelecollabError> {
    handle.sim().with_scene(|s| scene_pipe(s, name))
}

/// The cylinder `name` of `scene` (a simulator's, or the config's
/// `scene_geometry`), world frame.
///
/// # Errors
/// [`TelecollabError::Missing`] when the scene has no such cylinder.
pub fn scene_pipe(
    scene: &hotcell_sim::scene::Scene,
    name: &str,
) -> Result<PipeModel, TelecollabError> {
    let (world_from_pipe, radius) = scene
        .primitive(name)
        .and_then(|p| match p.shape {
            Shape::Cylinder { radius, .. } => Some((p.world_from_shape, radius)),
            _ => None,
        })
        .ok_or(TelecollabError::Missing {
            what: "pipe (a cylinder of the scene)",
        })?;
    PipeModel::try_new(
        world_from_pipe.translation.vector,
        Unit::new_normalize(world_from_pipe.rotation * Vector3::z()),
        radius,
    )
    .map_err(ctl_err)
}

impl PipeSource for GroundTruthPipe {
    fn pipe_model(
        &self,
        handle: &SimCellHandle,
        world_from_base: &Isometry3<f64>,
    ) -> Result<PipeModel, TelecollabError> {
        let w = world_pipe(handle, &self.name)?;
        let base_from_world = world_from_base.inverse();
        PipeModel::try_new(
            base_from_world * w.axis_point,
            Unit::new_normalize(base_from_world.rotation * w.axis.into_inner()),
            w.radius,
        )
        .map_err(ctl_err)
    }
}

/// The pipe as perceived: the structured-light measurement `hotcell
/// measure` makes on the cut's own cell, the cylinder fitted through the
/// base-frame chain and handed to the controller by the perceptual agent
/// [`agents::pipe_model`]. By default ([`crate::measure::measure_pipe`])
/// inspection: the sensor's pan/tilt scan from its current direction until
/// a cylinder of plausible radius is seen, re-centred and measured —
/// nothing of the scene's ground truth nor of the config's pipe pose
/// reaches the model. With `[inspection] perceived_pipe = "aim"`
/// ([`crate::measure::aim_and_measure_pipe`]) the sensor is aimed at the
/// config's nominal pipe pose instead.
#[derive(Debug, Clone)]
pub struct PerceivedPipe {
    /// The cell's config (sensors and their mounts).
    pub config: CellConfig,
    /// The structured-light sensor; `None`: the one that fits best.
    pub sensor: Option<String>,
}

impl PipeSource for PerceivedPipe {
    fn pipe_model(
        &self,
        handle: &SimCellHandle,
        world_from_base: &Isometry3<f64>,
    ) -> Result<PipeModel, TelecollabError> {
        self.measure_with(&mut crate::measure::SimRig::new(handle), world_from_base)
    }
}

impl PerceivedPipe {
    /// The pipe measured on the devices of `rig` (the simulator's in
    /// process, the daemon's over iceoryx2 out of process), in the arm's
    /// base frame given `world_from_base`.
    ///
    /// # Errors
    /// The measurement failed, or its cylinder is no usable pipe model.
    pub fn measure_with<R: crate::measure::MeasureRig + ?Sized>(
        &self,
        rig: &mut R,
        world_from_base: &Isometry3<f64>,
    ) -> Result<PipeModel, TelecollabError> {
        let aim = self
            .config
            .inspection
            .as_ref()
            .and_then(|i| i.get_ref().perceived_pipe)
            == Some(crate::config::PerceivedPipeLocate::Aim);
        let r = if aim {
            crate::measure::aim_and_measure_pipe_with(&self.config, rig, self.sensor.as_deref())
        } else {
            crate::measure::measure_pipe_with(&self.config, rig, self.sensor.as_deref())
        }
        .map_err(|e| invalid("perceived pipe", format!("{e:#}")))?;
        let m = agents::pipe_model(&r.measurement).map_err(ctl_err)?;
        // The measurement's base frame (the config's first arm) into the
        // cut's.
        let to_cut = world_from_base.inverse() * r.world_from_base;
        PipeModel::try_new(
            to_cut * m.axis_point,
            Unit::new_normalize(to_cut.rotation * m.axis.into_inner()),
            m.radius,
        )
        .map_err(ctl_err)
    }
}

/// Who cuts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Driver {
    /// The simulated operator through the teleoperation schema alone.
    Manual,
    /// Teleautonomy, the operator hands off (supervising).
    Teleautonomy,
}

/// Faults injected during the cut, at fractions of its progress.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CutFaults {
    /// The saw binds (the arm's mechanism sticks for `jam_duration`) when
    /// this fraction of the cut is done.
    pub jam_at: Option<f64>,
    /// How long the saw binds, s.
    pub jam_duration: f64,
    /// The wrist force sensor returns NaN for `dropout_duration` when this
    /// fraction is done.
    pub dropout_at: Option<f64>,
    /// How long the dropout lasts, s.
    pub dropout_duration: f64,
}

/// The experiment's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct CutParams {
    /// The arm.
    pub arm: String,
    /// The arm's wrist force sensor.
    pub wrist_sensor: String,
    /// The pipe (scene cylinder).
    pub pipe: String,
    /// Cut station along the pipe's axis from its centre, m.
    pub station: f64,
    /// Where the cut starts: this angle from the top of the pipe towards
    /// the arm, rad.
    pub start_angle: f64,
    /// The angle the cut sweeps from there, further towards the arm and
    /// down, rad.
    pub sweep: f64,
    /// Cut depth, m: the blade's centre runs at pipe radius + blade radius
    /// − depth from the axis.
    pub depth: f64,
    /// Teleautonomy's cutting speed, m/s.
    pub cut_speed: f64,
    /// The manual operator's careful cutting speed, m/s.
    pub manual_speed: f64,
    /// The manual operator's proportional gain on what they see, 1/s.
    pub manual_gain: f64,
    /// The manual operator's rotation gain, 1/s.
    pub manual_rot_gain: f64,
    /// The manual operator's approach speed, m/s.
    pub manual_approach_speed: f64,
    /// Noise of the operator's view of the tool position, m (1σ).
    pub vision_noise: f64,
    /// Noise of the operator's view of the tool orientation, rad (1σ).
    pub vision_rot_noise: f64,
    /// The operator's reaction delay, s.
    pub reaction_delay: f64,
    /// How often the operator updates the command, Hz.
    pub update_rate: f64,
    /// Give up after, s.
    pub max_seconds: f64,
    /// Faults.
    pub faults: CutFaults,
    /// Obstacle points (world frame) handed to teleautonomy's
    /// avoid_obstacle (perception's obstacle agent's output); empty: none.
    pub obstacles: Vec<nalgebra::Point3<f64>>,
    /// Record the controller's run at the HAL boundary (`hotcell demo
    /// --record`; [`crate::replay`]).
    pub record: Option<crate::replay::CutRecorder>,
}

impl Default for CutParams {
    fn default() -> Self {
        Self {
            arm: "arm".to_owned(),
            wrist_sensor: "arm-wrist-ft".to_owned(),
            pipe: "pipe".to_owned(),
            station: 0.0,
            start_angle: 0.8,
            sweep: 1.2,
            depth: 0.02,
            cut_speed: 0.02,
            manual_speed: 0.01,
            manual_gain: 1.5,
            manual_rot_gain: 1.5,
            manual_approach_speed: 0.05,
            vision_noise: 1.0e-3,
            vision_rot_noise: 0.01,
            reaction_delay: 0.2,
            update_rate: 10.0,
            max_seconds: 120.0,
            faults: CutFaults::default(),
            obstacles: Vec::new(),
            record: None,
        }
    }
}

/// One control tick's record (ground truth, world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CutSample {
    /// Time, s.
    pub t: f64,
    /// The tool pose (ground truth).
    pub world_from_tool: Isometry3<f64>,
    /// The controller's state.
    pub state: State,
    /// Whether the arm was held, and why.
    pub hold: Hold,
    /// Active schemas as bits: teleoperation 1, move_forward 2,
    /// stay_on_path 4, align_tool 8, tool_offset 16, escape 32,
    /// avoid_obstacle 64.
    pub active: u8,
    /// Deviation from the ideal path, m.
    pub deviation: f64,
    /// Radial (depth) error, m.
    pub depth_error: f64,
    /// Orientation error from the ideal, rad.
    pub orientation_error: f64,
    /// Progress angle from the cut's start, rad.
    pub progress: f64,
    /// Whether the sample counts for the path figures.
    pub counted: bool,
}

/// A cut's figures.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct CutMetrics {
    /// RMS deviation from the ideal path while cutting, mm.
    pub path_rms_mm: f64,
    /// Largest deviation, mm.
    pub path_max_mm: f64,
    /// RMS tool orientation error, deg.
    pub orientation_err_deg: f64,
    /// Largest orientation error, deg.
    pub orientation_max_deg: f64,
    /// RMS depth (offset) error, mm.
    pub depth_err_mm: f64,
    /// Time to complete the cut from the start pose, s.
    pub duration_s: f64,
    /// Jams detected.
    pub jams: u32,
    /// Escapes after which the cut resumed.
    pub recoveries: u32,
    /// Whether the cut reached its end.
    pub completed: bool,
    /// Time held still for sensor dropouts, s.
    pub dropout_hold_s: f64,
    /// Largest tool motion while held for a dropout (after 20 ms of
    /// deceleration), mm.
    pub dropout_motion_mm: f64,
}

/// A cut.
#[derive(Debug, Clone)]
pub struct CutRun {
    /// Who cut.
    pub driver: Driver,
    /// The ideal path (world frame).
    pub ideal: ArcPath,
    /// Every tick.
    pub samples: Vec<CutSample>,
    /// The figures.
    pub metrics: CutMetrics,
    /// Simulated seconds.
    pub simulated_seconds: f64,
}

/// The control period: the arm's 500 Hz.
pub const DT: Duration = Duration::from_millis(2);

fn bits(a: &hotcell_controllers::teleauto::Active) -> u8 {
    u8::from(a.teleoperation)
        | u8::from(a.move_forward) << 1
        | u8::from(a.stay_on_path) << 2
        | u8::from(a.align_tool) << 3
        | u8::from(a.tool_offset) << 4
        | u8::from(a.escape) << 5
        | u8::from(a.avoid_obstacle) << 6
}

/// Runs the cut on a fresh cell of `config`, the controller commanding the
/// simulator's arm.
///
/// # Errors
/// [`TelecollabError`]: a missing arm, sensor or pipe, a simulator or
/// controller refusal.
pub fn run_cut(
    config: &CellConfig,
    driver: Driver,
    params: &CutParams,
    source: &dyn PipeSource,
) -> Result<CutRun, TelecollabError> {
    let handle = build_sim(config)?;
    let sim = handle.sim().clone();
    let mut arm = sim.arm(&params.arm)?;
    run_cut_on(
        config,
        &handle,
        driver,
        params,
        source,
        &mut arm,
        &mut |dt| {
            sim.step(dt);
        },
    )
}

/// What the cut needs of its cell besides the controller's own devices
/// (the arm and the wrist sensor): the cell clock, the ground truth the
/// figures are scored against (the tool pose, the pipe), the pipe's model
/// for the controller (inspection's output), the simulated operator and
/// faults, and the step to the next control period. In process it is the
/// simulator itself ([`run_cut_on`]); [`crate::teleauto_ipc`] gets it
/// from `hotcell run` over iceoryx2.
pub trait CutCell {
    /// The cell clock.
    fn now(&self) -> hotcell_hal::Timestamp;

    /// Ground truth `world_from_tool` of `arm` now.
    ///
    /// # Errors
    /// The arm is unknown or its truth is not available.
    fn tool_pose(&mut self, arm: &str) -> Result<Isometry3<f64>, TelecollabError>;

    /// The scene's pipe `name`, world frame (ground truth).
    ///
    /// # Errors
    /// [`TelecollabError::Missing`] when there is no such cylinder.
    fn world_pipe(&mut self, name: &str) -> Result<PipeModel, TelecollabError>;

    /// The controller's model of the pipe in the arm's base frame, given
    /// `world_from_base` (inspection: it may take the cell's time).
    ///
    /// # Errors
    /// The measurement failed.
    fn pipe_model(
        &mut self,
        world_from_base: &Isometry3<f64>,
    ) -> Result<PipeModel, TelecollabError>;

    /// Injects a fault into `device` now.
    ///
    /// # Errors
    /// The device is unknown, or the cell cannot inject.
    fn inject(&mut self, device: &str, fault: FaultSpec) -> Result<(), TelecollabError>;

    /// Sets what the simulated operator does.
    ///
    /// # Errors
    /// The cell cannot steer its operator.
    fn set_operator_intent(&mut self, intent: OperatorIntent) -> Result<(), TelecollabError>;

    /// The master command the simulated operator gives now.
    fn operator_master_command(&mut self) -> Vector6<f64>;

    /// Advances the cell by `dt` (one control period) after a tick.
    ///
    /// # Errors
    /// The cell could not step (another process's cell went safe, say).
    fn step(&mut self, dt: Duration) -> Result<(), TelecollabError>;
}

/// The simulator as the cut's cell (in process).
struct SimCut<'a> {
    handle: &'a SimCellHandle,
    source: &'a dyn PipeSource,
    step: &'a mut dyn FnMut(Duration),
}

impl CutCell for SimCut<'_> {
    fn now(&self) -> hotcell_hal::Timestamp {
        self.handle.sim().now()
    }

    fn tool_pose(&mut self, arm: &str) -> Result<Isometry3<f64>, TelecollabError> {
        Ok(self.handle.sim().arm_tool_pose(arm)?)
    }

    fn world_pipe(&mut self, name: &str) -> Result<PipeModel, TelecollabError> {
        world_pipe(self.handle, name)
    }

    fn pipe_model(
        &mut self,
        world_from_base: &Isometry3<f64>,
    ) -> Result<PipeModel, TelecollabError> {
        self.source.pipe_model(self.handle, world_from_base)
    }

    fn inject(&mut self, device: &str, fault: FaultSpec) -> Result<(), TelecollabError> {
        Ok(self.handle.sim().inject(device, fault)?)
    }

    fn set_operator_intent(&mut self, intent: OperatorIntent) -> Result<(), TelecollabError> {
        self.handle.sim().set_operator_intent(intent);
        Ok(())
    }

    fn operator_master_command(&mut self) -> Vector6<f64> {
        self.handle.sim().operator_master_command()
    }

    fn step(&mut self, dt: Duration) -> Result<(), TelecollabError> {
        (self.step)(dt);
        Ok(())
    }
}

/// Runs the cut on the cell `handle` built from `config`, the controller
/// commanding `arm` — the simulator's arm, or the same arm's joints
/// behind another backend (drives on a CAN network talking to emulated
/// drives) — and `step` advancing the cell by one control period after
/// every tick, in lockstep (normally `SimCell::step`; with emulated
/// drives, the emulators stepping the plant). The ground truth (tool pose,
/// pipe, faults) comes from `handle`.
///
/// # Errors
/// As [`run_cut`]; the arm's own errors converted by `From`.
pub fn run_cut_on<A>(
    config: &CellConfig,
    handle: &SimCellHandle,
    driver: Driver,
    params: &CutParams,
    source: &dyn PipeSource,
    arm: &mut A,
    step: &mut dyn FnMut(Duration),
) -> Result<CutRun, TelecollabError>
where
    A: ArmVelocity,
    A::Error: Send + Sync + 'static,
    TelecollabError: From<A::Error>,
{
    let mut sensor = handle.monitored_force_sensor(&params.wrist_sensor)?;
    let mut cell = SimCut {
        handle,
        source,
        step,
    };
    run_cut_in(config, &mut cell, driver, params, arm, &mut sensor)
}

/// Runs the cut on `cell` (of `config`), the controller commanding `arm`
/// and reading `sensor` (the arm's wrist sensor, tared first) — the
/// simulator's devices ([`run_cut_on`]), or the same devices of another
/// process's cell over iceoryx2 ([`crate::teleauto_ipc`]). The ground
/// truth, the pipe's model, the operator and the faults come from `cell`.
///
/// # Errors
/// As [`run_cut`]; the arm's own errors converted by `From`.
#[allow(clippy::too_many_lines)]
pub fn run_cut_in<A, S>(
    config: &CellConfig,
    cell: &mut dyn CutCell,
    driver: Driver,
    params: &CutParams,
    arm: &mut A,
    sensor: &mut S,
) -> Result<CutRun, TelecollabError>
where
    A: ArmVelocity,
    A::Error: Send + Sync + 'static,
    TelecollabError: From<A::Error>,
    S: hotcell_hal::force::ForceSensor + ForceSensorBias,
    S::Error: Send + Sync + 'static,
{
    sensor
        .tare()
        .map_err(|e| invalid("wrist sensor tare", e.to_string()))?;
    let blade_radius = config
        .arm
        .iter()
        .map(|a| a.get_ref())
        .find(|a| *a.name.get_ref() == params.arm)
        .and_then(|a| {
            a.tool.as_ref().map(|t| match *t.get_ref() {
                ToolConfig::CircularSaw(s) => s.blade_radius,
            })
        })
        .ok_or(TelecollabError::Missing {
            what: "circular saw on the arm",
        })?;
    let chain = arm.model().clone();
    let limits = arm.joint_limits();
    arm.enable()?;
    // world_from_base from the ground-truth tool pose and the joints.
    let mut js = [hotcell_hal::servo::JointState {
        stamp: hotcell_hal::Timestamp::from_nanos(0),
        position: 0.0,
        velocity: 0.0,
        effort: 0.0,
    }; DOF];
    arm.joint_states(&mut js)?;
    let q: Vec<f64> = js.iter().map(|s| s.position).collect();
    let base_from_tool0 = chain
        .forward(&q)
        .map_err(|e| invalid("arm model", e.to_string()))?;
    let world_from_tool0 = cell.tool_pose(&params.arm)?;
    let world_from_base = world_from_tool0 * base_from_tool0.inverse();
    // The cut, in the world (for the ideal) and in the base (for the
    // controller).
    let wp = cell.world_pipe(&params.pipe)?;
    let k = wp.axis.into_inner();
    let up = Vector3::z();
    let to_arm = {
        let r = world_from_base.translation.vector - wp.axis_point;
        let r = r - k * r.dot(&k) - up * r.dot(&up);
        r.try_normalize(1e-9)
            .ok_or_else(|| invalid("cut", "the arm stands on the pipe's axis"))?
    };
    let sweep = if k.cross(&up).dot(&to_arm) >= 0.0 {
        params.sweep
    } else {
        -params.sweep
    };
    let start_dir = up * params.start_angle.cos() + to_arm * params.start_angle.sin();
    let y0 = world_from_tool0.rotation * Vector3::y();
    let offset = blade_radius - params.depth;
    let spec_world = CutSpec {
        station: params.station,
        start_direction: start_dir,
        sweep,
        offset,
        axle_along_axis: y0.dot(&k) >= 0.0,
    };
    let ideal = generate_tool_path(&wp, &spec_world).map_err(ctl_err)?;
    let base_pipe = cell.pipe_model(&world_from_base)?;
    let base_from_world = world_from_base.inverse();
    let model_axis = world_from_base.rotation * base_pipe.axis.into_inner();
    let ctl_cfg = TeleautoConfig {
        dt: DT.as_secs_f64(),
        mode: match driver {
            Driver::Manual => Mode::Manual,
            Driver::Teleautonomy => Mode::Teleautonomy,
        },
        cut: CutSpec {
            start_direction: base_from_world.rotation * start_dir,
            // The same physical axle direction as the ideal's: the
            // model's axis is the pipe's or its opposite (well
            // conditioned), whereas re-deciding from the tool's y would
            // flip the saw when y is nearly square to the axis.
            axle_along_axis: spec_world.axle_along_axis == (model_axis.dot(&k) >= 0.0),
            // The cut is specified on the pipe (station from its centre,
            // sweep about `k`); the controller's model has its own axis
            // point and may have its axis the other way round (a fitted
            // cylinder's direction has no sign): re-expressed on the model.
            station: (wp.axis_point + k * params.station
                - world_from_base * nalgebra::Point3::from(base_pipe.axis_point).coords)
                .dot(&model_axis),
            sweep: if model_axis.dot(&k) >= 0.0 {
                sweep
            } else {
                -sweep
            },
            ..spec_world
        },
        blade_radius,
        cut_speed: params.cut_speed,
        seed: config.seed(),
        ..TeleautoConfig::default()
    };
    let mut ctl = TeleautoController::<DOF>::try_new(ctl_cfg, &chain, &limits).map_err(ctl_err)?;
    if driver == Driver::Teleautonomy {
        ctl.set_pipe(&base_pipe).map_err(ctl_err)?;
        let base_obstacles: Vec<nalgebra::Point3<f64>> = params
            .obstacles
            .iter()
            .map(|o| base_from_world * o)
            .collect();
        ctl.set_obstacles(&base_obstacles);
    }
    let tape = match &params.record {
        Some(r) => Some(
            r.begin(
                &ctl_cfg,
                &chain,
                (driver == Driver::Teleautonomy).then_some(&base_pipe),
                &*arm,
                &*sensor,
            )
            .map_err(|e| invalid("recording", e.to_string()))?,
        ),
        None => None,
    };
    let mut rng = device_rng(config.seed(), "manual-operator-vision");
    let mut seen: VecDeque<(f64, Isometry3<f64>)> = VecDeque::new();
    let mut next_update = 0.0;
    let mut manual_cutting = false;
    let update_period = 1.0 / params.update_rate.max(1e-3);
    let mut samples = Vec::new();
    let mut started = false;
    let mut completed_at = None;
    let mut jam_injected = false;
    let mut dropout_injected = false;
    let length = ideal.length();
    let total = sweep.abs();
    let t0 = cell.now().as_secs_f64();
    loop {
        let t = cell.now().as_secs_f64() - t0;
        let truth = cell.tool_pose(&params.arm)?;
        let p = truth.translation.vector;
        let progress = ideal.progress_angle(&p);
        let frac = progress / total;
        // Faults at fractions of the cut.
        if started && !jam_injected && params.faults.jam_at.is_some_and(|f| frac >= f) {
            jam_injected = true;
            let at = cell.now().as_secs_f64();
            cell.inject(
                &params.arm,
                FaultSpec {
                    kind: FaultKind::Stuck,
                    at,
                    duration: Some(params.faults.jam_duration),
                },
            )?;
        }
        if started && !dropout_injected && params.faults.dropout_at.is_some_and(|f| frac >= f) {
            dropout_injected = true;
            let at = cell.now().as_secs_f64();
            cell.inject(
                &params.wrist_sensor,
                FaultSpec {
                    kind: FaultKind::Nan,
                    at,
                    duration: Some(params.faults.dropout_duration),
                },
            )?;
        }
        // The manual operator.
        if driver == Driver::Manual && t + 1e-9 >= next_update {
            next_update += update_period;
            seen.push_back((t, truth));
            while seen.len() > 1
                && seen
                    .get(1)
                    .is_some_and(|s| s.0 <= t - params.reaction_delay)
            {
                seen.pop_front();
            }
            let view = seen.front().map_or(truth, |s| s.1);
            let noise = Vector3::from_fn(|_, _| normal(&mut rng) * params.vision_noise);
            let rnoise = Vector3::from_fn(|_, _| normal(&mut rng) * params.vision_rot_noise);
            let ps = view.translation.vector + noise;
            let rs = UnitQuaternion::from_scaled_axis(rnoise) * view.rotation;
            let cmd = if manual_cutting {
                let s = ideal.nearest(&ps);
                if s >= length - 1e-4 {
                    Vector6::zeros()
                } else {
                    let v = ideal.tangent(s) * params.manual_speed
                        + (ideal.point(s) - ps) * params.manual_gain;
                    let desired = UnitQuaternion::from_rotation_matrix(&ideal.orientation(s));
                    let w = (desired * rs.inverse()).scaled_axis() * params.manual_rot_gain
                        + k * (params.manual_speed / ideal.radius() * sweep.signum());
                    Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
                }
            } else {
                let e = ideal.point(0.0) - ps;
                let desired = UnitQuaternion::from_rotation_matrix(&ideal.orientation(0.0));
                let er = (desired * rs.inverse()).scaled_axis();
                if e.norm() < 3e-3 && er.norm() < 0.035 {
                    manual_cutting = true;
                }
                let mut v = e * params.manual_gain;
                if v.norm() > params.manual_approach_speed {
                    v *= params.manual_approach_speed / v.norm();
                }
                let w = er * params.manual_rot_gain;
                Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
            };
            // The master device is in the arm's base frame (k_v = k_Ω = 1).
            let lin = base_from_world.rotation * Vector3::new(cmd[0], cmd[1], cmd[2]);
            let ang = base_from_world.rotation * Vector3::new(cmd[3], cmd[4], cmd[5]);
            cell.set_operator_intent(OperatorIntent::Master(Vector6::new(
                lin.x, lin.y, lin.z, ang.x, ang.y, ang.z,
            )))?;
        }
        let master = cell.operator_master_command();
        let r = match &tape {
            Some(t) => t.tick(&mut ctl, &mut *arm, &mut *sensor, &master, cell.now()),
            None => ctl.tick(&mut *arm, &mut *sensor, &master),
        }
        .map_err(ctl_err)?;
        let s = ideal.nearest(&p);
        let desired = ideal.orientation(s);
        let rot = truth.rotation.to_rotation_matrix();
        if !started && progress > 0.0175 && progress < total && ideal.deviation(&p) < 0.01 {
            started = true;
        }
        let reacquiring = matches!(r.state, State::Escape | State::ApplyTool(ToolStage::Plunge))
            || r.hold == Hold::Recovering;
        let counted = started && completed_at.is_none() && !reacquiring;
        samples.push(CutSample {
            t,
            world_from_tool: truth,
            state: r.state,
            hold: r.hold,
            active: bits(&r.active),
            deviation: ideal.deviation(&p),
            depth_error: wp.surface_distance(&p) - offset,
            orientation_error: (desired * rot.inverse()).angle(),
            progress,
            counted,
        });
        if started && completed_at.is_none() && s >= length - 2e-4 {
            completed_at = Some(t);
        }
        let finished = match driver {
            Driver::Manual => completed_at.is_some(),
            Driver::Teleautonomy => matches!(r.state, State::Done | State::Aborted),
        };
        if finished || t >= params.max_seconds {
            break;
        }
        cell.step(DT)?;
    }
    let counted: Vec<&CutSample> = samples.iter().filter(|s| s.counted).collect();
    let n = counted.len().max(1) as f64;
    let rms = |f: &dyn Fn(&CutSample) -> f64| {
        (counted.iter().map(|s| f(s).powi(2)).sum::<f64>() / n).sqrt()
    };
    let max =
        |f: &dyn Fn(&CutSample) -> f64| counted.iter().map(|s| f(s).abs()).fold(0.0, f64::max);
    // Dropout: how far the tool moved while held (after 20 ms).
    let mut dropout_motion: f64 = 0.0;
    let mut hold_start: Option<(f64, Vector3<f64>)> = None;
    let mut dropout_ticks = 0usize;
    for smp in &samples {
        if smp.hold == Hold::Dropout {
            dropout_ticks += 1;
            let p = smp.world_from_tool.translation.vector;
            match hold_start {
                None => hold_start = Some((smp.t, p)),
                Some((t_h, p_h)) if smp.t - t_h >= 0.02 => {
                    dropout_motion = dropout_motion.max((p - p_h).norm());
                }
                Some((t_h, _)) => hold_start = Some((t_h, p)),
            }
        } else {
            hold_start = None;
        }
    }
    let metrics = CutMetrics {
        path_rms_mm: rms(&|s| s.deviation) * 1e3,
        path_max_mm: max(&|s| s.deviation) * 1e3,
        orientation_err_deg: rms(&|s| s.orientation_error).to_degrees(),
        orientation_max_deg: max(&|s| s.orientation_error).to_degrees(),
        depth_err_mm: rms(&|s| s.depth_error) * 1e3,
        duration_s: completed_at.unwrap_or(f64::NAN),
        jams: ctl.jams(),
        recoveries: ctl.recoveries(),
        completed: completed_at.is_some(),
        dropout_hold_s: dropout_ticks as f64 * DT.as_secs_f64(),
        dropout_motion_mm: dropout_motion * 1e3,
    };
    cell.set_operator_intent(OperatorIntent::Idle)?;
    Ok(CutRun {
        driver,
        ideal,
        samples,
        metrics,
        simulated_seconds: cell.now().as_secs_f64() - t0,
    })
}

fn normal(rng: &mut impl rand::Rng) -> f64 {
    rand_distr::Distribution::sample(&rand_distr::StandardNormal, rng)
}
