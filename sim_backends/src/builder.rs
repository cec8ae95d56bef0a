//! Assembling a [`SimCell`]: devices, mounts, the scene and faults.

use core::time::Duration;
use std::collections::BTreeSet;

use hotcell_hal::camera::CameraIntrinsics;
use hotcell_hal::cylinder::CylinderLimits;
use hotcell_hal::pantilt::{PanTiltLimits, PanTiltPair};
use hotcell_hal::projector::BeamPattern;
use hotcell_hal::servo::JointLimits;
use hotcell_hal::wheel::SteeringLimits;
use hotcell_hal::{DeviceClass, ManualClock, Timestamp};
use hotcell_kinematics::chain::SerialChain;
use hotcell_kinematics::platform::PlatformGeometry;
use nalgebra::Isometry3;

use crate::arm::{ArmPlant, SawParams, SimArm, SimJointParams, SimServo};
use crate::camera::{CameraPlant, SimCamera, SimCameraParams};
use crate::cobot::{CobotPlant, SimCobotParams, SimCylinder, SimWheel};
use crate::error::SimError;
use crate::fault::FaultSpec;
use crate::force::{ForcePlant, ForceSource, SimForceParams, SimForceSensor};
use crate::operator::{Operator, OperatorParams};
use crate::pantilt::{PanTiltPlant, SimPanTilt, SimPanTiltParams};
use crate::projector::{ProjectorPlant, SimProjector};
use crate::scene::Scene;
use crate::world::{Mount, ResolvedMount, SimCell, World, device_rng, lock};

/// One joint of an arm to simulate.
#[derive(Debug, Clone, PartialEq)]
pub struct JointSpec {
    /// The joint drive's device name.
    pub name: String,
    /// Its limits.
    pub limits: JointLimits,
    /// Its simulation parameters.
    pub params: SimJointParams,
    /// Its position at start, rad or m.
    pub initial: f64,
}

/// An arm to simulate.
#[derive(Debug, Clone)]
pub struct ArmSpec {
    /// The arm's device name.
    pub name: String,
    /// Its kinematic model (base frame to tool frame).
    pub chain: SerialChain,
    /// Where its base stands in the cell.
    pub world_from_base: Isometry3<f64>,
    /// Its joints, from the base.
    pub joints: Vec<JointSpec>,
    /// The circular saw it carries, if any.
    pub saw: Option<SawParams>,
}

/// The cobotic hand controller to simulate.
#[derive(Debug, Clone)]
pub struct CobotSpec {
    /// Simulation parameters.
    pub params: SimCobotParams,
    /// Platform geometry.
    pub geometry: PlatformGeometry,
    /// Platform pose at start.
    pub initial_pose: Isometry3<f64>,
    /// Device names of the six steered wheels, leg order.
    pub wheel_names: [String; 6],
    /// Device name of the power cylinder.
    pub cylinder_name: String,
    /// Steering limits (every wheel).
    pub steering_limits: SteeringLimits,
    /// Cylinder limits.
    pub cylinder_limits: CylinderLimits,
}

/// What a force sensor measures.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ForceMount {
    /// Nothing (a spare sensor).
    Unloaded,
    /// The cobot's handle (the operator's hand).
    CobotHandle,
    /// The wrist of the named arm (its tool's contact).
    ArmWrist(String),
}

/// Describes a simulated cell; [`SimCellBuilder::build`] checks and
/// assembles it.
#[derive(Debug, Clone)]
pub struct SimCellBuilder {
    seed: u64,
    physics_dt: Duration,
    scene: Scene,
    operator: OperatorParams,
    pantilts: Vec<(String, Mount, PanTiltLimits, SimPanTiltParams, PanTiltPair)>,
    projectors: Vec<(String, Mount, BeamPattern)>,
    cameras: Vec<(String, Mount, CameraIntrinsics, SimCameraParams)>,
    arms: Vec<ArmSpec>,
    forces: Vec<(String, ForceMount, SimForceParams)>,
    cobot: Option<CobotSpec>,
    operator_inputs: Vec<(String, crate::SimOperatorInputParams)>,
    faults: Vec<(String, FaultSpec)>,
}

impl SimCellBuilder {
    pub(crate) fn new(seed: u64) -> Self {
        Self {
            seed,
            physics_dt: Duration::from_millis(1),
            scene: Scene::default(),
            operator: OperatorParams::default(),
            pantilts: Vec::new(),
            projectors: Vec::new(),
            cameras: Vec::new(),
            arms: Vec::new(),
            forces: Vec::new(),
            cobot: None,
            operator_inputs: Vec::new(),
            faults: Vec::new(),
        }
    }

    /// The physics step (default 1 ms).
    #[must_use]
    pub fn physics_step(mut self, dt: Duration) -> Self {
        self.physics_dt = dt;
        self
    }

    /// The scene the devices see and touch.
    #[must_use]
    pub fn scene(mut self, scene: Scene) -> Self {
        self.scene = scene;
        self
    }

    /// The simulated operator's behaviour.
    #[must_use]
    pub fn operator(mut self, params: OperatorParams) -> Self {
        self.operator = params;
        self
    }

    /// Adds a pan/tilt unit.
    #[must_use]
    pub fn pan_tilt(
        mut self,
        name: impl Into<String>,
        mount: Mount,
        limits: PanTiltLimits,
        params: SimPanTiltParams,
        initial: PanTiltPair,
    ) -> Self {
        self.pantilts
            .push((name.into(), mount, limits, params, initial));
        self
    }

    /// Adds a structured-light projector.
    #[must_use]
    pub fn projector(
        mut self,
        name: impl Into<String>,
        mount: Mount,
        pattern: BeamPattern,
    ) -> Self {
        self.projectors.push((name.into(), mount, pattern));
        self
    }

    /// Adds a camera with its native (full-resolution) intrinsics.
    #[must_use]
    pub fn camera(
        mut self,
        name: impl Into<String>,
        mount: Mount,
        intrinsics: CameraIntrinsics,
        params: SimCameraParams,
    ) -> Self {
        self.cameras.push((name.into(), mount, intrinsics, params));
        self
    }

    /// Adds an arm.
    #[must_use]
    pub fn arm(mut self, arm: ArmSpec) -> Self {
        self.arms.push(arm);
        self
    }

    /// Adds a force/torque sensor.
    #[must_use]
    pub fn force_sensor(
        mut self,
        name: impl Into<String>,
        mount: ForceMount,
        params: SimForceParams,
    ) -> Self {
        self.forces.push((name.into(), mount, params));
        self
    }

    /// Sets the cobotic hand controller.
    #[must_use]
    pub fn cobot(mut self, cobot: CobotSpec) -> Self {
        self.cobot = Some(cobot);
        self
    }

    /// Adds a master input device held by the simulated operator
    /// ([`crate::SimOperatorInput`]; faults apply to it by name).
    #[must_use]
    pub fn operator_input(
        mut self,
        name: impl Into<String>,
        params: crate::SimOperatorInputParams,
    ) -> Self {
        self.operator_inputs.push((name.into(), params));
        self
    }

    /// Schedules a fault on a device.
    #[must_use]
    pub fn fault(mut self, device: impl Into<String>, fault: FaultSpec) -> Self {
        self.faults.push((device.into(), fault));
        self
    }

    /// Checks the description and assembles the cell at time zero.
    ///
    /// # Errors
    /// [`SimError::Build`] for duplicate names, mounts naming unknown or
    /// circular devices, invalid parameters or an unreachable cobot pose.
    pub fn build(self) -> Result<SimCell, SimError> {
        let bad = |m: String| Err(SimError::Build(m));
        if self.physics_dt.is_zero() || self.physics_dt > Duration::from_millis(100) {
            return bad(format!(
                "physics step {:?} must be in (0, 100 ms]",
                self.physics_dt
            ));
        }
        // Names, in build order, with their classes.
        let mut devices: Vec<(String, DeviceClass)> = Vec::new();
        for a in &self.arms {
            devices.push((a.name.clone(), DeviceClass::Arm));
            devices.extend(
                a.joints
                    .iter()
                    .map(|j| (j.name.clone(), DeviceClass::Servo)),
            );
        }
        devices.extend(
            self.pantilts
                .iter()
                .map(|p| (p.0.clone(), DeviceClass::PanTilt)),
        );
        devices.extend(
            self.projectors
                .iter()
                .map(|p| (p.0.clone(), DeviceClass::Projector)),
        );
        devices.extend(
            self.cameras
                .iter()
                .map(|c| (c.0.clone(), DeviceClass::Camera)),
        );
        devices.extend(
            self.forces
                .iter()
                .map(|f| (f.0.clone(), DeviceClass::ForceSensor)),
        );
        if let Some(c) = &self.cobot {
            devices.extend(
                c.wheel_names
                    .iter()
                    .map(|n| (n.clone(), DeviceClass::SteeredWheel)),
            );
            devices.push((c.cylinder_name.clone(), DeviceClass::PowerCylinder));
        }
        devices.extend(
            self.operator_inputs
                .iter()
                .map(|o| (o.0.clone(), DeviceClass::OperatorInput)),
        );
        let mut seen = BTreeSet::new();
        for (n, _) in &devices {
            if n.is_empty() {
                return bad("a device has an empty name".into());
            }
            if !seen.insert(n.as_str()) {
                return bad(format!("two devices are named `{n}`"));
            }
        }

        let arm_idx = |n: &str| self.arms.iter().position(|a| a.name == n);
        let pt_idx = |n: &str| self.pantilts.iter().position(|p| p.0 == n);
        let resolve = |owner: &str, m: &Mount| -> Result<ResolvedMount, SimError> {
            let unknown = |what: &str, n: &str| {
                SimError::Build(format!("`{owner}` is mounted on unknown {what} `{n}`"))
            };
            Ok(match m {
                Mount::World(p) => ResolvedMount::World(*p),
                Mount::ArmFlange {
                    arm,
                    flange_from_device,
                } => ResolvedMount::ArmFlange(
                    arm_idx(arm).ok_or_else(|| unknown("arm", arm))?,
                    *flange_from_device,
                ),
                Mount::ArmTool {
                    arm,
                    tool_from_device,
                } => ResolvedMount::ArmTool(
                    arm_idx(arm).ok_or_else(|| unknown("arm", arm))?,
                    *tool_from_device,
                ),
                Mount::PanTiltHead {
                    unit,
                    head_from_device,
                } => ResolvedMount::PanTiltHead(
                    pt_idx(unit).ok_or_else(|| unknown("pan/tilt unit", unit))?,
                    *head_from_device,
                ),
            })
        };
        // Pan/tilt units on pan/tilt heads must not form a loop.
        for (i, p) in self.pantilts.iter().enumerate() {
            let mut cur = &p.1;
            let mut hops = 0;
            while let Mount::PanTiltHead { unit, .. } = cur {
                hops += 1;
                let j = pt_idx(unit).ok_or_else(|| {
                    SimError::Build(format!(
                        "`{}` is mounted on unknown pan/tilt unit `{unit}`",
                        p.0
                    ))
                })?;
                if j == i || hops > self.pantilts.len() {
                    return bad(format!(
                        "pan/tilt unit `{}` is mounted on itself through a loop",
                        p.0
                    ));
                }
                cur = &self.pantilts[j].1;
            }
        }

        let mut pantilts = Vec::new();
        for (name, mount, limits, params, initial) in &self.pantilts {
            if !(params.resolution.is_finite() && params.resolution > 0.0) {
                return bad(format!("`{name}`: encoder resolution must be > 0"));
            }
            check_timeout(name, params.timeout)?;
            for (what, v) in [
                ("max pan speed", limits.max_speed.pan),
                ("max tilt speed", limits.max_speed.tilt),
                ("max pan acceleration", limits.max_acceleration.pan),
                ("max tilt acceleration", limits.max_acceleration.tilt),
            ] {
                if !(v.is_finite() && v > 0.0) {
                    return bad(format!("`{name}`: {what} must be > 0"));
                }
            }
            if !limits.contains(initial) {
                return bad(format!(
                    "`{name}`: initial position {initial:?} outside the travel limits"
                ));
            }
            pantilts.push(PanTiltPlant::new(
                name.clone(),
                resolve(name, mount)?,
                *limits,
                *params,
                *initial,
            ));
        }
        let mut projectors = Vec::new();
        for (name, mount, pattern) in &self.projectors {
            projectors.push(ProjectorPlant::new(
                name.clone(),
                resolve(name, mount)?,
                pattern.clone(),
            ));
        }
        let mut cameras = Vec::new();
        for (name, mount, k, params) in &self.cameras {
            if !(params.frame_rate > 0.0 && params.frame_rate <= 1000.0) {
                return bad(format!(
                    "`{name}`: frame rate {} must be in (0, 1000] Hz",
                    params.frame_rate
                ));
            }
            check_timeout(name, params.timeout)?;
            crate::camera::check_start_settings(name, params)?;
            cameras.push(CameraPlant::new(
                name.clone(),
                resolve(name, mount)?,
                *k,
                *params,
                device_rng(self.seed, name),
            ));
        }
        let mut arms = Vec::new();
        for a in &self.arms {
            if a.joints.len() != a.chain.dof() {
                return bad(format!(
                    "arm `{}`: {} joints configured for a {}-joint model",
                    a.name,
                    a.joints.len(),
                    a.chain.dof()
                ));
            }
            for j in &a.joints {
                let l = &j.limits;
                for (what, v) in [
                    ("max velocity", l.max_velocity),
                    ("max acceleration", l.max_acceleration),
                    ("max effort", l.max_effort),
                    ("inertia", j.params.inertia),
                ] {
                    if !(v.is_finite() && v > 0.0) {
                        return bad(format!("joint `{}`: {what} must be > 0", j.name));
                    }
                }
                check_timeout(&j.name, j.params.timeout)?;
                if !(j.params.resolution.is_finite()
                    && j.params.resolution > 0.0
                    && j.params.damping.is_finite()
                    && j.params.damping >= 0.0)
                {
                    return bad(format!(
                        "joint `{}`: resolution must be > 0 and damping >= 0",
                        j.name
                    ));
                }
                if !l.position.contains(j.initial) {
                    return bad(format!(
                        "joint `{}`: initial position {} outside {}",
                        j.name, j.initial, l.position
                    ));
                }
            }
            arms.push(ArmPlant::new(
                a.name.clone(),
                a.chain.clone(),
                a.world_from_base,
                a.joints
                    .iter()
                    .map(|j| (j.name.clone(), j.limits, j.params, j.initial))
                    .collect(),
                a.saw,
            ));
        }
        let mut forces = Vec::new();
        for (name, mount, params) in &self.forces {
            let source = match mount {
                ForceMount::Unloaded => ForceSource::Unloaded,
                ForceMount::CobotHandle => {
                    if self.cobot.is_none() {
                        return bad(format!(
                            "`{name}` is on the cobot's handle, but the cell has no cobot"
                        ));
                    }
                    ForceSource::CobotHandle
                }
                ForceMount::ArmWrist(arm) => {
                    ForceSource::ArmWrist(arm_idx(arm).ok_or_else(|| {
                        SimError::Build(format!("`{name}` is on the wrist of unknown arm `{arm}`"))
                    })?)
                }
            };
            if !(params.rate > 0.0 && params.rate <= 1e5) {
                return bad(format!("`{name}`: sample rate must be in (0, 100 kHz]"));
            }
            check_timeout(name, params.timeout)?;
            forces.push(ForcePlant::new(
                name.clone(),
                source,
                *params,
                device_rng(self.seed, name),
            ));
        }
        let cobot = match &self.cobot {
            Some(c) => {
                let pos = |v: f64| v.is_finite() && v > 0.0;
                let p = &c.params;
                for (what, v) in [
                    ("cylinder radius", p.cylinder_radius),
                    ("cylinder inertia", p.cylinder_inertia),
                    ("motor peak torque", p.motor_max_torque),
                    ("steering time constant", p.steering_time_constant),
                    ("steering rate limit", c.steering_limits.max_rate),
                    ("cylinder max velocity", c.cylinder_limits.max_velocity),
                    (
                        "cylinder max acceleration",
                        c.cylinder_limits.max_acceleration,
                    ),
                ] {
                    if !pos(v) {
                        return bad(format!("cobot: {what} must be finite and > 0, got {v}"));
                    }
                }
                for (what, v) in [
                    ("cylinder damping", p.cylinder_damping),
                    ("cylinder friction", p.cylinder_friction),
                    ("velocity kp", p.velocity_kp),
                    ("velocity ki", p.velocity_ki),
                ] {
                    if !(v.is_finite() && v >= 0.0) {
                        return bad(format!("cobot: {what} must be finite and >= 0, got {v}"));
                    }
                }
                check_timeout("cobot", p.timeout)?;
                let a = c.steering_limits.angle;
                if a.min() <= -core::f64::consts::FRAC_PI_2
                    || a.max() >= core::f64::consts::FRAC_PI_2
                    || !a.contains(0.0)
                {
                    return bad(format!(
                        "cobot: steering range {a} must contain 0 and lie inside ±π/2"
                    ));
                }
                Some(CobotPlant::new(
                    c.params,
                    c.geometry.clone(),
                    c.initial_pose,
                    c.wheel_names.clone(),
                    c.cylinder_name.clone(),
                    c.steering_limits,
                    c.cylinder_limits,
                )?)
            }
            None => None,
        };
        let mut operator_inputs = Vec::new();
        for (name, params) in &self.operator_inputs {
            operator_inputs.push(crate::operator_input::OperatorInputPlant::new(
                name, *params,
            )?);
        }
        let world = World {
            operator_inputs,
            now: Timestamp::ZERO,
            scene: self.scene,
            pantilts,
            projectors,
            cameras,
            arms,
            forces,
            cobot,
            operator: Operator::new(self.operator, device_rng(self.seed, "operator")),
        };
        let cell = SimCell::from_parts(
            world,
            ManualClock::new(),
            self.physics_dt,
            self.seed,
            devices,
        );
        for (dev, f) in self.faults {
            cell.inject(&dev, f)?;
        }
        Ok(cell)
    }
}

/// The longest device timeout accepted, s.
pub const MAX_TIMEOUT: f64 = 60.0;

fn check_timeout(device: &str, t: f64) -> Result<(), SimError> {
    if t.is_finite() && t > 0.0 && t <= MAX_TIMEOUT {
        Ok(())
    } else {
        Err(SimError::Build(format!(
            "`{device}`: timeout {t} s must be in (0, {MAX_TIMEOUT}] s"
        )))
    }
}

fn no_such(class: &'static str, name: &str) -> SimError {
    SimError::NoSuchDevice {
        class,
        name: name.to_owned(),
    }
}

impl SimCell {
    /// The pan/tilt unit named `name`.
    ///
    /// # Errors
    /// [`SimError::NoSuchDevice`].
    pub fn pan_tilt(&self, name: &str) -> Result<SimPanTilt, SimError> {
        let idx = lock(&self.shared())
            .pantilts
            .iter()
            .position(|p| p.name == name)
            .ok_or_else(|| no_such("pan/tilt unit", name))?;
        Ok(SimPanTilt {
            world: self.shared(),
            idx,
            name: name.to_owned(),
        })
    }

    /// The projector named `name`.
    ///
    /// # Errors
    /// [`SimError::NoSuchDevice`].
    pub fn projector(&self, name: &str) -> Result<SimProjector, SimError> {
        let w = self.shared();
        let g = lock(&w);
        let idx = g
            .projectors
            .iter()
            .position(|p| p.name == name)
            .ok_or_else(|| no_such("projector", name))?;
        let pattern = g.projectors[idx].pattern.clone();
        drop(g);
        Ok(SimProjector {
            world: w,
            idx,
            name: name.to_owned(),
            pattern,
        })
    }

    /// The camera named `name`.
    ///
    /// # Errors
    /// [`SimError::NoSuchDevice`].
    pub fn camera(&self, name: &str) -> Result<SimCamera, SimError> {
        let idx = lock(&self.shared())
            .cameras
            .iter()
            .position(|c| c.name == name)
            .ok_or_else(|| no_such("camera", name))?;
        Ok(SimCamera::new(self.shared(), idx, name.to_owned()))
    }

    /// The arm named `name`.
    ///
    /// # Errors
    /// [`SimError::NoSuchDevice`].
    pub fn arm(&self, name: &str) -> Result<SimArm, SimError> {
        let w = self.shared();
        let g = lock(&w);
        let idx = g
            .arms
            .iter()
            .position(|a| a.name == name)
            .ok_or_else(|| no_such("arm", name))?;
        let chain = g.arms[idx].chain.clone();
        drop(g);
        Ok(SimArm {
            world: w,
            idx,
            name: name.to_owned(),
            chain,
        })
    }

    /// The joint drive named `name` (of any arm).
    ///
    /// # Errors
    /// [`SimError::NoSuchDevice`].
    pub fn servo(&self, name: &str) -> Result<SimServo, SimError> {
        let w = self.shared();
        let g = lock(&w);
        for (a, arm) in g.arms.iter().enumerate() {
            if let Some(j) = arm.joints.iter().position(|j| j.name == name) {
                return Ok(SimServo {
                    world: self.shared(),
                    arm: a,
                    joint: j,
                    name: name.to_owned(),
                });
            }
        }
        Err(no_such("joint drive", name))
    }

    /// The master input device named `name`.
    ///
    /// # Errors
    /// [`SimError::NoSuchDevice`].
    pub fn operator_input(&self, name: &str) -> Result<crate::SimOperatorInput, SimError> {
        let world = self.shared();
        let w = lock(&world);
        let (idx, p) = w
            .operator_inputs
            .iter()
            .enumerate()
            .find(|(_, p)| p.name == name)
            .ok_or_else(|| no_such("operator input", name))?;
        let params = p.params;
        drop(w);
        Ok(crate::SimOperatorInput::of_cell(
            self.shared(),
            name,
            params,
            idx,
        ))
    }

    /// The force/torque sensor named `name`.
    ///
    /// # Errors
    /// [`SimError::NoSuchDevice`].
    pub fn force_sensor(&self, name: &str) -> Result<SimForceSensor, SimError> {
        let idx = lock(&self.shared())
            .forces
            .iter()
            .position(|f| f.name == name)
            .ok_or_else(|| no_such("force sensor", name))?;
        Ok(SimForceSensor {
            world: self.shared(),
            idx,
            name: name.to_owned(),
        })
    }

    /// The steered wheel named `name`.
    ///
    /// # Errors
    /// [`SimError::NoSuchDevice`].
    pub fn wheel(&self, name: &str) -> Result<SimWheel, SimError> {
        let idx = lock(&self.shared())
            .cobot
            .as_ref()
            .and_then(|c| c.wheel_index(name))
            .ok_or_else(|| no_such("steered wheel", name))?;
        Ok(SimWheel {
            world: self.shared(),
            idx,
            name: name.to_owned(),
        })
    }

    /// The power cylinder named `name`.
    ///
    /// # Errors
    /// [`SimError::NoSuchDevice`].
    pub fn cylinder(&self, name: &str) -> Result<SimCylinder, SimError> {
        let ok = lock(&self.shared())
            .cobot
            .as_ref()
            .is_some_and(|c| c.cylinder_name() == name);
        if ok {
            Ok(SimCylinder {
                world: self.shared(),
                name: name.to_owned(),
            })
        } else {
            Err(no_such("power cylinder", name))
        }
    }
}
