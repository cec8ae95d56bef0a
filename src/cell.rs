//! Assembling a cell's devices from its [`CellConfig`].
//!
//! [`build_sim`] builds the simulated cell ([`hotcell_sim::SimCell`]) a
//! config describes and returns it with an [`Inventory`]: every device's
//! name by class, with the backend that drives it, so callers (the CLI, the
//! self-test) can fetch device handles by name (`cell.sim().pan_tilt(name)`)
//! without knowing the config.
//!
//! [`build_sim`] refuses a config with real backends. Such a cell (real
//! devices only, or mixed with simulated ones) is assembled by
//! [`real::open`]: every device opened with its driver and the config's
//! parameters, the CAN devices of one bus on one shared network, the
//! `sim` devices from the simulator, each handed out by name as its
//! class' device enum ([`real::PanTiltDevice`], …) implementing the HAL
//! traits; a device that did not open is handed out as its typed
//! [`real::OpenError`]. The inventory's [`BackendKind`] tells callers
//! which device is which.
//!
//! ```
//! let config = hotcell::config::parse(r#"
//! [cell]
//! name = "bench"
//!
//! [[pan_tilt]]
//! name = "pt"
//! mount = { world = { xyz = [0.0, 0.0, 1.0], rpy = [0.0, 0.0, 0.0] } }
//! limits = { pan = [-2.7, 2.7], tilt = [-0.8, 0.5], max_speed = [1.0, 1.0], max_acceleration = [4.0, 4.0] }
//! backend = { kind = "sim" }
//! "#, "bench.toml")?;
//! let cell = hotcell::cell::build_sim(&config)?;
//! assert_eq!(cell.inventory().len(), 1);
//! let pt = cell.sim().pan_tilt("pt")?;
//! # drop(pt);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::collections::BTreeMap;

use hotcell_hal::monitor::{Monitored, StaleDetector};
use hotcell_hal::{Device, DeviceClass, Health, ManualClock};
use hotcell_sim::{
    ArmSpec, CobotSpec, ForceMount, JointSpec, Mount, SimCell, SimError, SimForceSensor,
};

pub use crate::config::BackendKind;
use crate::config::{
    ArmBackend, CameraBackend, CellConfig, CobotBackend, ConfigError, ConfigErrorKind,
    ForceBackend, MeasuresConfig, MountConfig, OperatorInputBackend, PanTiltBackend,
    ProjectorBackend, ValueError,
};

/// One device of the inventory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeviceEntry {
    /// The device's name in the cell config.
    pub name: String,
    /// The backend that drives it.
    pub backend: BackendKind,
}

/// Every device of a cell by class, in config order.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Inventory {
    /// The arms.
    pub arms: Vec<DeviceEntry>,
    /// The arms' joint drives.
    pub servos: Vec<DeviceEntry>,
    /// The pan/tilt units.
    pub pan_tilts: Vec<DeviceEntry>,
    /// The structured-light projectors.
    pub projectors: Vec<DeviceEntry>,
    /// The cameras.
    pub cameras: Vec<DeviceEntry>,
    /// The force/torque sensors.
    pub force_sensors: Vec<DeviceEntry>,
    /// The cobot's steered wheels.
    pub wheels: Vec<DeviceEntry>,
    /// The cobot's power cylinders (zero or one).
    pub cylinders: Vec<DeviceEntry>,
    /// The operator input (master) devices.
    pub operator_inputs: Vec<DeviceEntry>,
}

impl Inventory {
    /// The inventory of the devices `config` declares.
    #[must_use]
    pub fn from_config(config: &CellConfig) -> Self {
        let mut inv = Self::default();
        for d in config.devices() {
            let entry = DeviceEntry {
                name: d.name.get_ref().clone(),
                backend: d.backend,
            };
            if let Some(list) = inv.list_mut(d.class) {
                list.push(entry);
            }
        }
        inv
    }

    fn list_mut(&mut self, class: DeviceClass) -> Option<&mut Vec<DeviceEntry>> {
        Some(match class {
            DeviceClass::Arm => &mut self.arms,
            DeviceClass::Servo => &mut self.servos,
            DeviceClass::PanTilt => &mut self.pan_tilts,
            DeviceClass::Projector => &mut self.projectors,
            DeviceClass::Camera => &mut self.cameras,
            DeviceClass::ForceSensor => &mut self.force_sensors,
            DeviceClass::SteeredWheel => &mut self.wheels,
            DeviceClass::PowerCylinder => &mut self.cylinders,
            DeviceClass::OperatorInput => &mut self.operator_inputs,
            _ => return None,
        })
    }

    /// The devices of `class`.
    #[must_use]
    pub fn of_class(&self, class: DeviceClass) -> &[DeviceEntry] {
        match class {
            DeviceClass::Arm => &self.arms,
            DeviceClass::Servo => &self.servos,
            DeviceClass::PanTilt => &self.pan_tilts,
            DeviceClass::Projector => &self.projectors,
            DeviceClass::Camera => &self.cameras,
            DeviceClass::ForceSensor => &self.force_sensors,
            DeviceClass::SteeredWheel => &self.wheels,
            DeviceClass::PowerCylinder => &self.cylinders,
            DeviceClass::OperatorInput => &self.operator_inputs,
            _ => &[],
        }
    }

    /// Every device with its class: arms, servos, pan/tilt units,
    /// projectors, cameras, force sensors, wheels, cylinders, operator
    /// inputs.
    pub fn iter(&self) -> impl Iterator<Item = (DeviceClass, &DeviceEntry)> + '_ {
        const CLASSES: [DeviceClass; 9] = [
            DeviceClass::Arm,
            DeviceClass::Servo,
            DeviceClass::PanTilt,
            DeviceClass::Projector,
            DeviceClass::Camera,
            DeviceClass::ForceSensor,
            DeviceClass::SteeredWheel,
            DeviceClass::PowerCylinder,
            DeviceClass::OperatorInput,
        ];
        CLASSES
            .into_iter()
            .flat_map(move |c| self.of_class(c).iter().map(move |e| (c, e)))
    }

    /// The number of devices.
    #[must_use]
    pub fn len(&self) -> usize {
        self.iter().count()
    }

    /// Whether the cell has no device.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The class and entry of the device named `name`.
    #[must_use]
    pub fn find(&self, name: &str) -> Option<(DeviceClass, &DeviceEntry)> {
        self.iter().find(|(_, e)| e.name == name)
    }
}

/// A simulated cell built from a config, with its inventory.
#[derive(Debug, Clone)]
pub struct SimCellHandle {
    sim: SimCell,
    inventory: Inventory,
    monitors: BTreeMap<String, StaleDetector>,
}

impl SimCellHandle {
    /// The simulated cell: step it, fetch device handles by name.
    #[must_use]
    pub const fn sim(&self) -> &SimCell {
        &self.sim
    }

    /// The devices by class.
    #[must_use]
    pub const fn inventory(&self) -> &Inventory {
        &self.inventory
    }

    /// The cell's clock.
    #[must_use]
    pub fn clock(&self) -> ManualClock {
        self.sim.clock()
    }

    /// The force sensor named `name`, wrapped in the staleness monitor its
    /// config's `monitor` table describes, on the cell's clock.
    ///
    /// # Errors
    /// [`SimError::NoSuchDevice`] when there is no such force sensor.
    pub fn monitored_force_sensor(
        &self,
        name: &str,
    ) -> Result<Monitored<SimForceSensor, ManualClock>, SimError> {
        let sensor = self.sim.force_sensor(name)?;
        let detector = self
            .monitors
            .get(name)
            .cloned()
            .ok_or_else(|| SimError::NoSuchDevice {
                class: "force sensor",
                name: name.to_owned(),
            })?;
        Ok(Monitored::new(sensor, self.sim.clock(), detector))
    }

    /// The health of the device `name` of `class`, as its handle reports it
    /// ([`Device::health`]).
    ///
    /// # Errors
    /// [`SimError::NoSuchDevice`] when the cell has no such device.
    pub fn health(&self, class: DeviceClass, name: &str) -> Result<Health, SimError> {
        let s = &self.sim;
        Ok(match class {
            DeviceClass::Arm => s.arm(name)?.health(),
            DeviceClass::Servo => s.servo(name)?.health(),
            DeviceClass::PanTilt => s.pan_tilt(name)?.health(),
            DeviceClass::Projector => s.projector(name)?.health(),
            DeviceClass::Camera => s.camera(name)?.health(),
            DeviceClass::ForceSensor => s.force_sensor(name)?.health(),
            DeviceClass::SteeredWheel => s.wheel(name)?.health(),
            DeviceClass::PowerCylinder => s.cylinder(name)?.health(),
            DeviceClass::OperatorInput => match s.operator_input(name) {
                Ok(mut d) => d.health(),
                Err(e) => {
                    // Not a plant: a `kind = "cobot"` input, as healthy as
                    // the cobot it is read through.
                    if self.inventory.find(name).is_none() {
                        return Err(e);
                    }
                    let mut worst = Health::Ok;
                    for c in [DeviceClass::SteeredWheel, DeviceClass::PowerCylinder] {
                        for x in self.inventory.of_class(c) {
                            match self.health(c, &x.name)? {
                                Health::Ok => {}
                                h => worst = h,
                            }
                        }
                    }
                    worst
                }
            },
            _ => {
                return Err(SimError::NoSuchDevice {
                    class: "device",
                    name: name.to_owned(),
                });
            }
        })
    }
}

fn sim_mount(m: &MountConfig) -> Mount {
    match m {
        MountConfig::World(p) => Mount::World(p.get_ref().to_isometry()),
        MountConfig::ArmFlange { arm, pose } => Mount::ArmFlange {
            arm: arm.get_ref().clone(),
            flange_from_device: pose.get_ref().to_isometry(),
        },
        MountConfig::ArmTool { arm, pose } => Mount::ArmTool {
            arm: arm.get_ref().clone(),
            tool_from_device: pose.get_ref().to_isometry(),
        },
        MountConfig::PanTilt { unit, pose } => Mount::PanTiltHead {
            unit: unit.get_ref().clone(),
            head_from_device: pose.get_ref().to_isometry(),
        },
    }
}

/// A simulator error as a config error: at the first device the message
/// names, else at `[cell]`.
fn sim_error(config: &CellConfig, e: &SimError) -> ConfigError {
    let text = e.to_string();
    let named = text
        .split('`')
        .skip(1)
        .step_by(2)
        .find_map(|n| config.device(n).map(|d| d.name.span()));
    let span = named.unwrap_or_else(|| config.cell.span());
    config.error_at(
        ConfigErrorKind::Build,
        &span,
        format!("the simulator refused the cell: {text}"),
    )
}

/// What [`health_note`] says of a device that was not opened.
pub const REAL_BACKEND_NOTE: &str =
    "not opened (real backend: `hotcell selftest` and `hotcell run` open it)";

/// The message of [`build_sim`] for a device with a real backend.
fn real_backend(config: &CellConfig, name: &toml::Spanned<String>) -> ConfigError {
    let kind = config
        .device(name.get_ref())
        .map_or("real", |d| d.backend.as_str());
    config.error_at(
        ConfigErrorKind::Build,
        &name.span(),
        format!(
            "`{}` has the real backend `{kind}`: the simulator cannot build it; a cell with real backends is opened by `hotcell::cell::real::open` (`hotcell selftest`, `hotcell run`)",
            name.get_ref()
        ),
    )
}

/// The health column for a device that was not opened because the cell
/// has real backends: [`REAL_BACKEND_NOTE`] for a real device, and for a
/// simulated one a note that the simulator is not built for such a cell.
#[must_use]
pub const fn health_note(backend: BackendKind) -> &'static str {
    if backend.is_real() {
        REAL_BACKEND_NOTE
    } else {
        "not opened (the simulator is not built for a cell with real backends)"
    }
}

/// Builds the simulated cell `config` describes.
///
/// # Errors
/// A [`ConfigErrorKind::Build`] error at the first device with a real
/// backend (only the simulator can be assembled today; see
/// [`CellConfig::has_real_backends`]); otherwise a [`ConfigError`] at the
/// offending value (a config from [`crate::config::parse`] has been
/// checked, so normally only [`ConfigErrorKind::Build`] errors for what the
/// simulator refuses beyond the config checks, located at the device the
/// simulator names).
pub fn build_sim(config: &CellConfig) -> Result<SimCellHandle, ConfigError> {
    if let Some(d) = config.devices().into_iter().find(|d| d.backend.is_real()) {
        return Err(real_backend(config, d.name));
    }
    let loc = |e: ValueError| config.locate(e);
    let mut b = SimCell::builder(config.seed())
        .physics_step(config.physics_step().map_err(loc)?)
        .scene(config.scene_geometry().map_err(loc)?)
        .operator(config.operator_params());
    for a in &config.arm {
        let a = a.get_ref();
        let ArmBackend::Sim { joint: params } = *a.backend.get_ref() else {
            return Err(real_backend(config, &a.name));
        };
        let mut joints = Vec::new();
        for j in a.joints.get_ref() {
            let j = j.get_ref();
            joints.push(JointSpec {
                name: j.name.get_ref().clone(),
                limits: j.limits().map_err(loc)?,
                params,
                initial: j.initial_position().map_err(loc)?,
            });
        }
        b = b.arm(ArmSpec {
            name: a.name().to_owned(),
            chain: a.chain().map_err(loc)?,
            world_from_base: a.world_from_base().map_err(loc)?,
            joints,
            saw: a.saw().map_err(loc)?,
        });
    }
    for p in &config.pan_tilt {
        let p = p.get_ref();
        let PanTiltBackend::Sim(params) = *p.backend.get_ref() else {
            return Err(real_backend(config, &p.name));
        };
        b = b.pan_tilt(
            p.name(),
            sim_mount(p.mount.get_ref()),
            p.limits().map_err(loc)?,
            params,
            p.initial().map_err(loc)?,
        );
    }
    for p in &config.projector {
        let p = p.get_ref();
        let ProjectorBackend::Sim {} = *p.backend.get_ref() else {
            return Err(real_backend(config, &p.name));
        };
        b = b.projector(
            p.name(),
            sim_mount(p.mount.get_ref()),
            p.pattern().map_err(loc)?,
        );
    }
    for c in &config.camera {
        let c = c.get_ref();
        let CameraBackend::Sim(params) = *c.backend.get_ref() else {
            return Err(real_backend(config, &c.name));
        };
        b = b.camera(
            c.name(),
            sim_mount(c.mount.get_ref()),
            c.intrinsics().map_err(loc)?,
            params,
        );
    }
    let mut monitors = BTreeMap::new();
    for f in &config.force_sensor {
        let f = f.get_ref();
        let ForceBackend::Sim(params) = *f.backend.get_ref() else {
            return Err(real_backend(config, &f.name));
        };
        let mount = match f.measures.get_ref() {
            MeasuresConfig::Unloaded => ForceMount::Unloaded,
            MeasuresConfig::CobotHandle => ForceMount::CobotHandle,
            MeasuresConfig::ArmWrist(arm) => ForceMount::ArmWrist(arm.clone()),
        };
        monitors.insert(
            f.name().to_owned(),
            f.monitor.get_ref().detector().map_err(loc)?,
        );
        b = b.force_sensor(f.name(), mount, params);
    }
    if let Some(c) = &config.cobot {
        let c = c.get_ref();
        let CobotBackend::Sim(params) = *c.backend.get_ref() else {
            return Err(real_backend(config, &c.cylinder));
        };
        b = b.cobot(CobotSpec {
            params,
            geometry: c.geometry().map_err(loc)?,
            initial_pose: c.initial_pose().map_err(loc)?,
            wheel_names: c.wheel_names().map_err(loc)?,
            cylinder_name: c.cylinder.get_ref().clone(),
            steering_limits: c.steering_limits().map_err(loc)?,
            cylinder_limits: c.cylinder_limits().map_err(loc)?,
        });
    }
    for o in &config.operator_input {
        let o = o.get_ref();
        let params = match *o.backend.get_ref() {
            OperatorInputBackend::Sim(params) => params,
            // Built from the cobot's devices, not a plant of its own.
            OperatorInputBackend::Cobot(_) => continue,
            _ => return Err(real_backend(config, &o.name)),
        };
        b = b.operator_input(o.name(), params);
    }
    for f in &config.fault {
        let f = f.get_ref();
        b = b.fault(f.device.get_ref().clone(), f.spec().map_err(loc)?);
    }
    let sim = b.build().map_err(|e| sim_error(config, &e))?;
    Ok(SimCellHandle {
        sim,
        inventory: Inventory::from_config(config),
        monitors,
    })
}

pub mod real;

#[cfg(test)]
mod tests;
