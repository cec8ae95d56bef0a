//! `hotcell selftest`: every device of a cell brought up and exercised
//! through the HAL by the generic routines of
//! [`hotcell_controllers::selftest`], in an order that keeps the cell safe
//! (the steered wheels are locked at φ = 0 before the power cylinder
//! turns): [`run_sim`] on the simulated cell, [`run_real`] on a cell with
//! real backends ([`crate::cell::real`]), in wall time.

use core::fmt::Write as _;
use core::time::Duration;

use hotcell_controllers::pacer::Pacer;
use hotcell_controllers::selftest::{self, DeviceReport, Step, StepFailure};
use hotcell_hal::{DeviceClass, Health, Timestamp};
use hotcell_sim::{SimCell, SimError};

use crate::cell::SimCellHandle;
use crate::cell::real::{RealCell, Unavailable, error_chain};
use crate::cobot_master::{is_cobot_master, sim_cobot_master};
use crate::config::CellConfig;

/// Paces controllers on the simulated cell: waiting steps the simulation.
#[derive(Debug, Clone)]
pub struct SimPacer {
    cell: SimCell,
}

impl SimPacer {
    /// A pacer stepping `cell`.
    #[must_use]
    pub fn new(cell: &SimCell) -> Self {
        Self { cell: cell.clone() }
    }
}

impl Pacer for SimPacer {
    fn wait(&mut self, dt: Duration) {
        self.cell.step(dt);
    }

    fn now(&self) -> Timestamp {
        self.cell.now()
    }
}

/// The order classes are tested in.
const ORDER: [DeviceClass; 8] = [
    DeviceClass::Projector,
    DeviceClass::PanTilt,
    DeviceClass::Camera,
    DeviceClass::ForceSensor,
    DeviceClass::Servo,
    DeviceClass::Arm,
    DeviceClass::SteeredWheel,
    DeviceClass::PowerCylinder,
];

fn unavailable(name: &str, class: DeviceClass, e: &SimError) -> DeviceReport {
    DeviceReport {
        device: name.to_owned(),
        class,
        health: Health::Disconnected,
        steps: vec![Step {
            what: "open",
            result: Err(StepFailure {
                kind: Some(hotcell_hal::Error::kind(e)),
                message: e.to_string(),
            }),
        }],
    }
}

/// Runs the self-test of every device of the simulated cell. A
/// `kind = "cobot"` operator input needs the cell's config
/// ([`run_sim_with`]); here it fails its `open` step.
#[must_use]
pub fn run_sim(handle: &SimCellHandle) -> Vec<DeviceReport> {
    run_sim_config(handle, None)
}

/// [`run_sim`] with the cell's config, so that `kind = "cobot"` operator
/// inputs are assembled from the cobot ([`crate::cobot_master`]) and
/// tested too (last, after the wheels and the cylinder; locked after).
#[must_use]
pub fn run_sim_with(config: &CellConfig, handle: &SimCellHandle) -> Vec<DeviceReport> {
    run_sim_config(handle, Some(config))
}

fn run_sim_config(handle: &SimCellHandle, config: Option<&CellConfig>) -> Vec<DeviceReport> {
    let sim = handle.sim();
    let mut pacer = SimPacer::new(sim);
    let inv = handle.inventory();
    let mut reports = Vec::new();
    for class in ORDER {
        for entry in inv.of_class(class) {
            let name = entry.name.as_str();
            let p = &mut pacer;
            let r = match class {
                DeviceClass::Projector => sim
                    .projector(name)
                    .map(|mut d| selftest::projector(&mut d, p)),
                DeviceClass::PanTilt => sim
                    .pan_tilt(name)
                    .map(|mut d| selftest::pan_tilt(&mut d, p)),
                DeviceClass::Camera => sim.camera(name).map(|mut d| selftest::camera(&mut d, p)),
                DeviceClass::ForceSensor => handle
                    .monitored_force_sensor(name)
                    .map(|mut d| selftest::force_sensor(&mut d, p)),
                DeviceClass::Servo => sim.servo(name).map(|mut d| selftest::servo(&mut d, p)),
                DeviceClass::Arm => sim.arm(name).map(|mut d| selftest::arm(&mut d, p)),
                DeviceClass::SteeredWheel => sim
                    .wheel(name)
                    .map(|mut d| selftest::steered_wheel(&mut d, p)),
                DeviceClass::PowerCylinder => match unlocked_wheel(handle, &reports) {
                    // Turning the cylinder with a wheel steered would move
                    // the platform: only with every wheel locked.
                    Some(why) => Ok(not_run(name, class, why)),
                    None => sim
                        .cylinder(name)
                        .map(|mut d| selftest::power_cylinder(&mut d, p)),
                },
                _ => continue,
            };
            reports.push(r.unwrap_or_else(|e| unavailable(name, class, &e)));
        }
    }
    // Operator inputs last: a cobot master moves the cobot's wheels.
    for entry in inv.of_class(DeviceClass::OperatorInput) {
        let name = entry.name.as_str();
        let p = &mut pacer;
        let r = match config {
            Some(c) if is_cobot_master(c, name) => match sim_cobot_master(c, handle, name) {
                Ok(mut m) => {
                    let r = selftest::operator_input(&mut m, p);
                    m.lock();
                    r
                }
                Err(e) => DeviceReport {
                    device: name.to_owned(),
                    class: DeviceClass::OperatorInput,
                    health: Health::Disconnected,
                    steps: vec![Step {
                        what: "open",
                        result: Err(StepFailure {
                            kind: Some(e.kind()),
                            message: e.to_string(),
                        }),
                    }],
                },
            },
            _ => sim
                .operator_input(name)
                .map(|mut d| selftest::operator_input(&mut d, p))
                .unwrap_or_else(|e| unavailable(name, DeviceClass::OperatorInput, &e)),
        };
        reports.push(r);
    }
    reports
}

/// Why the cobot's wheels are not known to be locked at φ = 0, if they are
/// not: a wheel whose self-test failed, or that does not read φ = 0 now.
fn unlocked_wheel(handle: &SimCellHandle, reports: &[DeviceReport]) -> Option<String> {
    use hotcell_hal::wheel::SteeredWheel;
    for entry in handle.inventory().of_class(DeviceClass::SteeredWheel) {
        let name = entry.name.as_str();
        if reports.iter().any(|r| r.device == name && !r.passed()) {
            return Some(format!(
                "wheel `{name}` failed its test, so it may not be locked"
            ));
        }
        let angle = handle
            .sim()
            .wheel(name)
            .map_err(|e| e.to_string())
            .and_then(|mut w| w.state().map(|s| s.angle).map_err(|e| e.to_string()));
        match angle {
            Ok(a) if a.abs() <= selftest::LOCK_TOLERANCE => {}
            Ok(a) => return Some(format!("wheel `{name}` reads φ = {a} rad, not locked")),
            Err(e) => return Some(format!("wheel `{name}` cannot be read: {e}")),
        }
    }
    None
}

fn not_opened(name: &str, class: DeviceClass, e: &Unavailable) -> DeviceReport {
    DeviceReport {
        device: name.to_owned(),
        class,
        health: Health::Disconnected,
        steps: vec![Step {
            what: "open",
            result: Err(StepFailure {
                kind: Some(hotcell_hal::Error::kind(e)),
                message: error_chain(e),
            }),
        }],
    }
}

/// Runs the self-test of every device of a cell with real backends (and
/// the simulated devices of a mixed cell), in wall time: waiting sleeps,
/// cycles the CAN buses and steps the simulated part
/// ([`crate::cell::real::RealPacer`]). A device that did not open is one
/// failed `open` step naming why.
#[must_use]
pub fn run_real(cell: &mut RealCell) -> Vec<DeviceReport> {
    let mut pacer = cell.pacer();
    let inv = cell.inventory().clone();
    let mut reports = Vec::new();
    for class in ORDER {
        for entry in inv.of_class(class) {
            let name = entry.name.as_str();
            let p = &mut pacer;
            let r = match class {
                DeviceClass::Projector => cell.projector(name).map(|d| selftest::projector(d, p)),
                DeviceClass::PanTilt => cell.pan_tilt(name).map(|d| selftest::pan_tilt(d, p)),
                DeviceClass::Camera => cell.camera(name).map(|d| selftest::camera(d, p)),
                DeviceClass::ForceSensor => cell
                    .force_sensor(name)
                    .map(|d| selftest::force_sensor(d, p)),
                DeviceClass::Servo => cell.servo(name).map(|d| selftest::servo(d, p)),
                DeviceClass::Arm => cell.arm(name).map(|d| selftest::arm(d, p)),
                DeviceClass::SteeredWheel => {
                    cell.wheel(name).map(|d| selftest::steered_wheel(d, p))
                }
                DeviceClass::PowerCylinder => match unlocked_real_wheel(cell, &reports) {
                    // Not opened says more than not run.
                    Some(_) if cell.failure(name).is_some() => cell
                        .cylinder(name)
                        .map(|_| not_run(name, class, "its failure is reported".into())),
                    Some(why) => Ok(not_run(name, class, why)),
                    None => cell.cylinder(name).map(|d| selftest::power_cylinder(d, p)),
                },
                _ => continue,
            };
            reports.push(r.unwrap_or_else(|e| not_opened(name, class, &e)));
        }
    }
    // Operator inputs last, as on the simulated cell. A `cobot` master is
    // no device of its own (it is made of the cobot's devices, tested
    // above): the cell has none to hand out.
    for entry in inv.of_class(DeviceClass::OperatorInput) {
        let name = entry.name.as_str();
        match cell.operator_input(name) {
            Ok(d) => reports.push(selftest::operator_input(d, &mut pacer)),
            Err(Unavailable::NoSuchDevice { .. }) => {}
            Err(e) => reports.push(not_opened(name, DeviceClass::OperatorInput, &e)),
        }
    }
    reports
}

/// [`unlocked_wheel`] on a real cell.
fn unlocked_real_wheel(cell: &mut RealCell, reports: &[DeviceReport]) -> Option<String> {
    use hotcell_hal::wheel::SteeredWheel;
    let wheels = cell.inventory().wheels.clone();
    for entry in wheels {
        let name = entry.name.as_str();
        if reports.iter().any(|r| r.device == name && !r.passed()) {
            return Some(format!(
                "wheel `{name}` failed its test, so it may not be locked"
            ));
        }
        let angle = cell
            .wheel(name)
            .map_err(|e| error_chain(&e))
            .and_then(|w| w.state().map(|s| s.angle).map_err(|e| e.to_string()));
        match angle {
            Ok(a) if a.abs() <= selftest::LOCK_TOLERANCE => {}
            Ok(a) => return Some(format!("wheel `{name}` reads φ = {a} rad, not locked")),
            Err(e) => return Some(format!("wheel `{name}` cannot be read: {e}")),
        }
    }
    None
}

fn not_run(name: &str, class: DeviceClass, why: String) -> DeviceReport {
    DeviceReport {
        device: name.to_owned(),
        class,
        health: Health::Ok,
        steps: vec![Step {
            what: "not run",
            result: Err(StepFailure {
                kind: None,
                message: why,
            }),
        }],
    }
}

/// The reports as a table, one line per device, and a verdict line.
#[must_use]
pub fn render(reports: &[DeviceReport]) -> String {
    let w = reports
        .iter()
        .map(|r| r.device.len())
        .max()
        .unwrap_or(6)
        .max(6);
    let c = reports
        .iter()
        .map(|r| r.class.to_string().len())
        .max()
        .unwrap_or(5)
        .max(5);
    let mut out = String::new();
    let _ = writeln!(out, "{:<w$}  {:<c$}  RESULT  DETAIL", "DEVICE", "CLASS");
    for r in reports {
        let (verdict, detail) = match r.failure() {
            None => ("pass", r.summary()),
            Some((what, why)) => ("FAIL", format!("{what}: {why} (health: {})", r.health)),
        };
        let _ = writeln!(
            out,
            "{:<w$}  {:<c$}  {verdict:<6}  {detail}",
            r.device,
            r.class.to_string()
        );
    }
    let failed: Vec<&str> = reports
        .iter()
        .filter(|r| !r.passed())
        .map(|r| r.device.as_str())
        .collect();
    if failed.is_empty() {
        let _ = writeln!(out, "selftest: all {} devices passed", reports.len());
    } else {
        let _ = writeln!(
            out,
            "selftest: {} of {} devices FAILED: {}",
            failed.len(),
            reports.len(),
            failed.join(", ")
        );
    }
    out
}
