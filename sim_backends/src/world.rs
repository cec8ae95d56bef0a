//! The simulated cell: one world of plants stepped in lockstep on an
//! injected clock, and the builder that assembles it.

use core::time::Duration;
use std::sync::{Arc, Mutex, MutexGuard};

use hotcell_hal::{Clock, DeviceClass, ManualClock, Timestamp};
use nalgebra::Isometry3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::arm::ArmPlant;
use crate::camera::CameraPlant;
use crate::cobot::CobotPlant;
use crate::error::SimError;
use crate::fault::{FaultSpec, Faults};
use crate::force::ForcePlant;
use crate::operator::Operator;
use crate::pantilt::PanTiltPlant;
use crate::projector::ProjectorPlant;
use crate::scene::Scene;

/// Where a device is attached.
#[derive(Debug, Clone, PartialEq)]
pub enum Mount {
    /// Fixed in the cell: `world_from_device`.
    World(Isometry3<f64>),
    /// On an arm's flange: `flange_from_device`.
    ArmFlange {
        /// The arm's name.
        arm: String,
        /// The device's pose on the flange.
        flange_from_device: Isometry3<f64>,
    },
    /// On an arm's tool: `tool_from_device`.
    ArmTool {
        /// The arm's name.
        arm: String,
        /// The device's pose in the tool frame.
        tool_from_device: Isometry3<f64>,
    },
    /// On a pan/tilt unit's head: `head_from_device`.
    PanTiltHead {
        /// The pan/tilt unit's name.
        unit: String,
        /// The device's pose on the head.
        head_from_device: Isometry3<f64>,
    },
}

/// A mount with names resolved to indices.
#[derive(Debug, Clone, Copy)]
pub(crate) enum ResolvedMount {
    World(Isometry3<f64>),
    ArmFlange(usize, Isometry3<f64>),
    ArmTool(usize, Isometry3<f64>),
    PanTiltHead(usize, Isometry3<f64>),
}

/// Every plant of the cell.
#[derive(Debug)]
pub(crate) struct World {
    pub(crate) now: Timestamp,
    pub(crate) scene: Scene,
    pub(crate) pantilts: Vec<PanTiltPlant>,
    pub(crate) projectors: Vec<ProjectorPlant>,
    pub(crate) cameras: Vec<CameraPlant>,
    pub(crate) arms: Vec<ArmPlant>,
    pub(crate) forces: Vec<ForcePlant>,
    pub(crate) cobot: Option<CobotPlant>,
    pub(crate) operator: Operator,
    pub(crate) operator_inputs: Vec<crate::operator_input::OperatorInputPlant>,
}

impl World {
    /// `world_from_mount` for a resolved mount, following pan/tilt heads and
    /// arms (mount chains are acyclic by construction).
    pub(crate) fn world_from(&self, m: &ResolvedMount) -> Isometry3<f64> {
        self.world_from_depth(m, 0)
    }

    fn world_from_depth(&self, m: &ResolvedMount, depth: u32) -> Isometry3<f64> {
        if depth > 8 {
            return Isometry3::identity();
        }
        match m {
            ResolvedMount::World(p) => *p,
            ResolvedMount::ArmFlange(a, p) => self.arms[*a].world_from_flange() * p,
            ResolvedMount::ArmTool(a, p) => self.arms[*a].world_from_tool() * p,
            ResolvedMount::PanTiltHead(u, p) => {
                let unit = &self.pantilts[*u];
                self.world_from_depth(&unit.mount, depth + 1) * unit.base_from_head() * p
            }
        }
    }

    fn step(&mut self, dt: f64) {
        let t = self.now;
        self.operator.step(dt);
        for p in &mut self.pantilts {
            p.step(t, dt);
        }
        for a in &mut self.arms {
            a.step(t, dt);
        }
        if let Some(c) = &mut self.cobot {
            c.step(t, dt, &self.operator);
        }
        for f in &mut self.forces {
            f.step(dt);
        }
    }
}

pub(crate) type Shared = Arc<Mutex<World>>;

/// The identity every simulated device reports.
pub(crate) fn sim_info(
    name: &str,
    class: DeviceClass,
    model: impl Into<String>,
) -> hotcell_hal::DeviceInfo {
    hotcell_hal::DeviceInfo {
        name: name.to_owned(),
        class,
        vendor: "hotcell-sim".into(),
        model: model.into(),
        serial: None,
        firmware: None,
    }
}

pub(crate) fn lock(w: &Shared) -> MutexGuard<'_, World> {
    // A panic while holding the lock cannot leave the plain-data world in a
    // state worse than the panic itself; keep simulating.
    w.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// A per-device random stream: the cell seed mixed with the device's name,
/// so adding a device does not change any other device's noise.
#[must_use]
pub fn device_rng(seed: u64, name: &str) -> ChaCha8Rng {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    ChaCha8Rng::seed_from_u64(seed ^ h.rotate_left(17))
}

/// The simulated cell: the world, its clock and its step.
///
/// Devices are handles into the shared world (get them with the accessor
/// of their class); the controller reads and commands them between calls to
/// [`SimCell::step`], which advances physics and the clock together.
#[derive(Debug, Clone)]
pub struct SimCell {
    world: Shared,
    clock: ManualClock,
    physics_dt: Duration,
    seed: u64,
    devices: Arc<Vec<(String, DeviceClass)>>,
}

impl SimCell {
    /// Starts describing a cell whose noise derives from `seed`.
    #[must_use]
    pub fn builder(seed: u64) -> crate::builder::SimCellBuilder {
        crate::builder::SimCellBuilder::new(seed)
    }

    pub(crate) fn from_parts(
        world: World,
        clock: ManualClock,
        physics_dt: Duration,
        seed: u64,
        devices: Vec<(String, DeviceClass)>,
    ) -> Self {
        Self {
            world: Arc::new(Mutex::new(world)),
            clock,
            physics_dt,
            seed,
            devices: Arc::new(devices),
        }
    }

    pub(crate) fn shared(&self) -> Shared {
        Arc::clone(&self.world)
    }

    /// The cell's clock (shared by every simulated device).
    #[must_use]
    pub fn clock(&self) -> ManualClock {
        self.clock.clone()
    }

    /// The seed the cell was built from.
    #[must_use]
    pub const fn seed(&self) -> u64 {
        self.seed
    }

    /// The physics step.
    #[must_use]
    pub const fn physics_step(&self) -> Duration {
        self.physics_dt
    }

    /// Every device of the cell with its class, in build order.
    #[must_use]
    pub fn devices(&self) -> &[(String, DeviceClass)] {
        &self.devices
    }

    /// Advances simulated time by `dt`: whole physics steps, then any
    /// remainder shorter than a step as one shorter step, so the world and
    /// the clock always agree. Stepping in multiples of the physics step
    /// keeps every step the same length.
    pub fn step(&self, dt: Duration) {
        let mut w = lock(&self.world);
        let target = w.now + dt;
        let h = self.physics_dt;
        while w.now + h <= target {
            w.step(h.as_secs_f64());
            w.now = w.now + h;
            self.clock.advance_to(w.now);
        }
        if w.now < target {
            // Partial step: integrate the remainder exactly once.
            let rest = target - w.now;
            w.step(rest.as_secs_f64());
            w.now = target;
        }
        self.clock.advance_to(w.now);
    }

    /// The current simulated time.
    #[must_use]
    pub fn now(&self) -> Timestamp {
        self.clock.now()
    }

    /// Schedules a fault on the device named `device`, from now or later.
    ///
    /// # Errors
    /// [`SimError::NoSuchDevice`] for an unknown name, [`SimError::Build`]
    /// for an invalid spec.
    pub fn inject(&self, device: &str, fault: FaultSpec) -> Result<(), SimError> {
        fault.validate()?;
        let class = self
            .devices
            .iter()
            .find(|(n, _)| n == device)
            .map(|(_, c)| *c)
            .ok_or_else(|| SimError::NoSuchDevice {
                class: "device",
                name: device.to_owned(),
            })?;
        if !crate::fault::applies(class, &fault.kind) {
            return Err(SimError::Build(format!(
                "a {} fault does not apply to {class} `{device}`",
                fault.kind.name()
            )));
        }
        let mut w = lock(&self.world);
        faults_of(&mut w, device)
            .map(|f| f.push(fault))
            .ok_or_else(|| SimError::NoSuchDevice {
                class: "device",
                name: device.to_owned(),
            })
    }

    /// Sets what the simulated operator is trying to do.
    pub fn set_operator_intent(&self, intent: crate::operator::OperatorIntent) {
        lock(&self.world).operator.intent = intent;
    }

    /// The simulated operator's master-device command now (`[v; ω]`, with
    /// tremor and bias).
    #[must_use]
    pub fn operator_master_command(&self) -> nalgebra::Vector6<f64> {
        let w = lock(&self.world);
        w.operator.master_command(w.now.as_secs_f64())
    }

    /// Runs `f` on the scene (to move a work piece, add an obstacle).
    pub fn with_scene<R>(&self, f: impl FnOnce(&mut Scene) -> R) -> R {
        f(&mut lock(&self.world).scene)
    }

    /// Ground truth of the cobot (for tests and recording), if the cell has
    /// one.
    #[must_use]
    pub fn cobot_truth(&self) -> Option<crate::cobot::CobotTruth> {
        lock(&self.world).cobot.as_ref().map(CobotPlant::truth)
    }

    /// Ground truth `world_from_tool` of an arm.
    ///
    /// # Errors
    /// [`SimError::NoSuchDevice`] for an unknown arm.
    pub fn arm_tool_pose(&self, arm: &str) -> Result<Isometry3<f64>, SimError> {
        let w = lock(&self.world);
        w.arms
            .iter()
            .find(|a| a.name == arm)
            .map(ArmPlant::world_from_tool)
            .ok_or_else(|| SimError::NoSuchDevice {
                class: "arm",
                name: arm.to_owned(),
            })
    }

    /// Ground truth `world_from_device` of a camera or projector.
    ///
    /// # Errors
    /// [`SimError::NoSuchDevice`] for an unknown name.
    pub fn optical_pose(&self, name: &str) -> Result<Isometry3<f64>, SimError> {
        let w = lock(&self.world);
        let m = w
            .cameras
            .iter()
            .find(|c| c.name == name)
            .map(|c| c.mount)
            .or_else(|| {
                w.projectors
                    .iter()
                    .find(|p| p.name == name)
                    .map(|p| p.mount)
            });
        m.map(|m| w.world_from(&m))
            .ok_or_else(|| SimError::NoSuchDevice {
                class: "camera or projector",
                name: name.to_owned(),
            })
    }
}

fn faults_of<'w>(w: &'w mut World, name: &str) -> Option<&'w mut Faults> {
    if let Some(p) = w.pantilts.iter_mut().find(|p| p.name == name) {
        return Some(&mut p.faults);
    }
    if let Some(p) = w.projectors.iter_mut().find(|p| p.name == name) {
        return Some(&mut p.faults);
    }
    if let Some(p) = w.cameras.iter_mut().find(|p| p.name == name) {
        return Some(&mut p.faults);
    }
    if let Some(p) = w.forces.iter_mut().find(|p| p.name == name) {
        return Some(&mut p.faults);
    }
    for a in &mut w.arms {
        if a.name == name {
            return Some(&mut a.faults);
        }
        if let Some(j) = a.joints.iter_mut().find(|j| j.name == name) {
            return Some(&mut j.faults);
        }
    }
    if let Some(p) = w.operator_inputs.iter_mut().find(|p| p.name == name) {
        return Some(&mut p.faults);
    }
    if let Some(c) = &mut w.cobot {
        return c.faults_of(name);
    }
    None
}
