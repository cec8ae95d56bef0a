//! Assembling a `kind = "cobot"` `[[operator_input]]` on the simulated
//! cell: the [`CobotMaster`] of [`hotcell_controllers::cobot::master`]
//! over the `[cobot]`'s simulated wheels and cylinder, its handle force
//! sensor (tared, behind its configured staleness monitor) and the cell's
//! clock, with the `[cobot]`'s controller (geometry, transmission limits,
//! admittance) at rest at its initial pose.

use hotcell_controllers::cobot::CobotController;
use hotcell_controllers::cobot::master::CobotMaster;
use hotcell_hal::ManualClock;
use hotcell_hal::force::ForceSensorBias;
use hotcell_hal::monitor::Monitored;
use hotcell_kinematics::platform::LEG_COUNT;
use hotcell_sim::{SimCylinder, SimForceSensor, SimWheel};

use crate::cell::SimCellHandle;
use crate::config::{CellConfig, MeasuresConfig, OperatorInputBackend, ValueError};
use crate::telecollab::{TelecollabError, cobot_controller};

/// The cobot master on the simulated cell.
pub type SimCobotMaster =
    CobotMaster<SimWheel, SimCylinder, Monitored<SimForceSensor, ManualClock>, ManualClock>;

/// Whether the operator input `name` of `config` is a `kind = "cobot"` one.
#[must_use]
pub fn is_cobot_master(config: &CellConfig, name: &str) -> bool {
    config.operator_input.iter().any(|o| {
        let o = o.get_ref();
        o.name() == name && matches!(o.backend.get_ref(), OperatorInputBackend::Cobot(_))
    })
}

/// The `kind = "cobot"` operator input `name` of `config`, on the
/// simulated cell `handle` built from it. The handle sensor is tared
/// (hands off) here.
///
/// # Errors
/// [`TelecollabError::Missing`] when `name` is not a cobot operator input
/// or the cell lacks a simulated `[cobot]` or its handle sensor; the
/// config's, the simulator's and the controller's errors; the sensor's
/// tare failing as [`TelecollabError::Invalid`].
pub fn sim_cobot_master(
    config: &CellConfig,
    handle: &SimCellHandle,
    name: &str,
) -> Result<SimCobotMaster, TelecollabError> {
    let loc = |e: ValueError| config.locate(e);
    let input = config
        .operator_input
        .iter()
        .map(|o| o.get_ref())
        .find(|o| o.name() == name)
        .ok_or(TelecollabError::Missing {
            what: "such operator input",
        })?;
    let master_config =
        input
            .cobot_master_config()
            .map_err(loc)?
            .ok_or(TelecollabError::Missing {
                what: "cobot operator input of that name",
            })?;
    let cobot = config
        .cobot
        .as_ref()
        .ok_or(TelecollabError::Missing { what: "[cobot]" })?
        .get_ref();
    let (ctl_config, home) = cobot_controller(config)?;
    let ctl = CobotController::new(ctl_config, home)?;
    let sim = handle.sim();
    let names = cobot.wheel_names().map_err(loc)?;
    let mut wheels = Vec::with_capacity(LEG_COUNT);
    for n in &names {
        wheels.push(sim.wheel(n)?);
    }
    let wheels: [SimWheel; LEG_COUNT] = wheels
        .try_into()
        .map_err(|_| TelecollabError::Missing { what: "six wheels" })?;
    let cylinder = sim.cylinder(cobot.cylinder.get_ref())?;
    let sensor_name = config
        .force_sensor
        .iter()
        .map(|s| s.get_ref())
        .find(|s| *s.measures.get_ref() == MeasuresConfig::CobotHandle)
        .ok_or(TelecollabError::Missing {
            what: "handle force sensor",
        })?
        .name();
    let mut sensor = handle.monitored_force_sensor(sensor_name)?;
    sensor.tare().map_err(|e| TelecollabError::Invalid {
        what: "handle sensor tare",
        reason: e.to_string(),
    })?;
    CobotMaster::new(
        name,
        master_config,
        ctl,
        wheels,
        cylinder,
        sensor,
        handle.clock(),
    )
    .map_err(|e| TelecollabError::Invalid {
        what: "cobot master",
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use hotcell_hal::operator::OperatorInput;

    use super::*;
    use crate::cell::build_sim;

    const CELL: &str = include_str!("../config/sim-cell.toml");

    fn with_cobot_master(extra: &str) -> CellConfig {
        let text = format!(
            "{CELL}\n[[operator_input]]\nname = \"hand\"\nbackend = {{ kind = \"cobot\"{extra} }}\n"
        );
        crate::config::parse(&text, "sim-cell+cobot.toml").unwrap()
    }

    #[test]
    fn builds_from_the_config_and_reads_at_rest() {
        let config = with_cobot_master(", deadband = 0.1");
        assert!(is_cobot_master(&config, "hand"));
        assert!(!is_cobot_master(&config, "master"));
        let handle = build_sim(&config).unwrap();
        let mut m = sim_cobot_master(&config, &handle, "hand").unwrap();
        assert!((m.config().deadband - 0.1).abs() < 1e-15);
        for _ in 0..20 {
            handle.sim().step(core::time::Duration::from_millis(1));
            assert!(m.read().unwrap().command.is_at_rest());
        }
        assert!(matches!(
            sim_cobot_master(&config, &handle, "master"),
            Err(TelecollabError::Missing { .. })
        ));
        assert!(matches!(
            sim_cobot_master(&config, &handle, "nope"),
            Err(TelecollabError::Missing { .. })
        ));
    }
}
