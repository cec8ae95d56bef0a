//! The simulated master input device: the simulated operator's hand on a
//! 6-DOF input device. It reports the operator model's master command
//! (intent plus tremor and bias, see [`crate::OperatorIntent::Master`]) as
//! a normalised [`MasterCommand`], sampled at the device's report rate on
//! the cell's clock.
//!
//! Built by the cell ([`crate::SimCellBuilder::operator_input`], fetched
//! with [`SimCell::operator_input`]), the device takes the cell's faults
//! by name: `disconnect`, `timeout` and `device-fault` fail every read,
//! `nan` fails it with [`hotcell_hal::ErrorKind::InvalidData`], `latency`
//! stamps samples `delay` earlier, `stuck` freezes the command.

use hotcell_hal::operator::{Buttons, MasterCommand, MasterSample, OperatorInput};
use hotcell_hal::{Device, DeviceClass, DeviceInfo, ErrorType, Health, Timestamp};
use nalgebra::Vector6;
use serde::Deserialize;

use crate::error::SimError;
use crate::fault::Faults;
use crate::world::{Shared, SimCell, lock};

/// Parameters of the simulated master input device.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimOperatorInputParams {
    /// Report rate, Hz.
    pub rate: f64,
    /// The operator's linear master velocity that is full deflection,
    /// m/s: the model's `[v; ω]` is divided by it.
    pub linear_full_scale: f64,
    /// The angular master velocity that is full deflection, rad/s.
    pub angular_full_scale: f64,
    /// Deadband as a fraction of full deflection, `[0, 1)` (0: the
    /// operator's tremor and bias come through whole).
    pub deadband: f64,
}

impl Default for SimOperatorInputParams {
    fn default() -> Self {
        Self {
            rate: 125.0,
            linear_full_scale: 0.1,
            angular_full_scale: 0.5,
            deadband: 0.0,
        }
    }
}

impl SimOperatorInputParams {
    fn validate(&self, name: &str) -> Result<(), SimError> {
        let bad = |what: &str, v: f64, want: &str| {
            Err(SimError::Build(format!(
                "operator input `{name}`: {what} = {v} is not {want}"
            )))
        };
        for (what, v) in [
            ("rate", self.rate),
            ("linear_full_scale", self.linear_full_scale),
            ("angular_full_scale", self.angular_full_scale),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(what, v, "finite and > 0");
            }
        }
        if !(self.deadband.is_finite() && (0.0..1.0).contains(&self.deadband)) {
            return bad("deadband", self.deadband, "in [0, 1)");
        }
        Ok(())
    }

    fn period_ns(&self) -> u64 {
        ((1e9 / self.rate).round() as u64).max(1)
    }
}

/// Deflection with a rescaling deadband, clamped to `[-1, 1]`.
fn shape(n: f64, d: f64) -> f64 {
    if !n.is_finite() {
        return 0.0;
    }
    let m = n.abs();
    if m <= d {
        0.0
    } else {
        ((m - d) / (1.0 - d)).min(1.0).copysign(n)
    }
}

/// A master input device of the cell's world: its faults and its last
/// sample (what a `stuck` fault freezes).
#[derive(Debug)]
pub(crate) struct OperatorInputPlant {
    pub(crate) name: String,
    pub(crate) params: SimOperatorInputParams,
    pub(crate) faults: Faults,
    last: Option<MasterSample>,
}

impl OperatorInputPlant {
    pub(crate) fn new(name: &str, params: SimOperatorInputParams) -> Result<Self, SimError> {
        params.validate(name)?;
        Ok(Self {
            name: name.to_owned(),
            params,
            faults: Faults::default(),
            last: None,
        })
    }
}

/// How long a read waits before a `timeout` fault reports: four report
/// periods.
fn timeout_of(p: &SimOperatorInputParams) -> core::time::Duration {
    core::time::Duration::from_nanos(p.period_ns().saturating_mul(4))
}

/// A handle on the simulated master input device, implementing
/// [`OperatorInput`]. Its buttons are never pressed.
#[derive(Debug, Clone)]
pub struct SimOperatorInput {
    world: Shared,
    name: String,
    params: SimOperatorInputParams,
    /// The cell's plant (faults), when the cell built the device.
    plant: Option<usize>,
}

impl SimOperatorInput {
    /// A master input device named `name` held by `cell`'s simulated
    /// operator.
    ///
    /// # Errors
    /// [`SimError::Build`] for a non-positive rate or full scale or a
    /// deadband outside `[0, 1)`.
    pub fn new(
        cell: &SimCell,
        name: impl Into<String>,
        params: SimOperatorInputParams,
    ) -> Result<Self, SimError> {
        let name = name.into();
        params.validate(&name)?;
        Ok(Self {
            world: cell.shared(),
            name,
            params,
            plant: None,
        })
    }

    /// The cell's device `idx` (checked parameters).
    pub(crate) fn of_cell(
        world: Shared,
        name: &str,
        params: SimOperatorInputParams,
        idx: usize,
    ) -> Self {
        Self {
            world,
            name: name.to_owned(),
            params,
            plant: Some(idx),
        }
    }

    /// The parameters.
    #[must_use]
    pub fn params(&self) -> &SimOperatorInputParams {
        &self.params
    }
}

impl ErrorType for SimOperatorInput {
    type Error = SimError;
}

impl Device for SimOperatorInput {
    fn info(&self) -> DeviceInfo {
        crate::world::sim_info(&self.name, DeviceClass::OperatorInput, "sim 6-DOF master")
    }
    fn health(&mut self) -> Health {
        let Some(i) = self.plant else {
            return Health::Ok;
        };
        let w = lock(&self.world);
        let Some(p) = w.operator_inputs.get(i) else {
            return Health::Ok;
        };
        crate::pantilt::health_of(p.faults.gate(w.now, &p.name, timeout_of(&p.params)))
    }
}

impl OperatorInput for SimOperatorInput {
    fn read(&mut self) -> Result<MasterSample, SimError> {
        let mut w = lock(&self.world);
        let now = w.now;
        let period = self.params.period_ns();
        let sequence = now.as_nanos() / period;
        let mut stamp = Timestamp::from_nanos(sequence * period);
        if let Some(p) = self.plant.and_then(|i| w.operator_inputs.get(i)) {
            p.faults.gate(now, &p.name, timeout_of(&p.params))?;
            if p.faults.nan(now) {
                return Err(SimError::InvalidData {
                    device: p.name.clone(),
                    what: "master command",
                });
            }
            if p.faults.stuck(now)
                && let Some(last) = p.last
            {
                return Ok(MasterSample {
                    age: now.saturating_since(last.stamp),
                    ..last
                });
            }
            let lat_ns = (p.faults.latency(now) * 1e9) as u64;
            stamp = Timestamp::from_nanos((sequence * period).saturating_sub(lat_ns));
        }
        let v = w.operator.master_command(stamp.as_secs_f64());
        let p = &self.params;
        let d = p.deadband;
        let n = Vector6::from_fn(|i, _| {
            let fs = if i < 3 {
                p.linear_full_scale
            } else {
                p.angular_full_scale
            };
            shape(v[i] / fs, d)
        });
        let sample = MasterSample {
            stamp,
            age: now.saturating_since(stamp),
            sequence,
            command: MasterCommand::saturating_from_vector6(&n, Buttons::NONE),
        };
        if let Some(p) = self.plant.and_then(|i| w.operator_inputs.get_mut(i)) {
            p.last = Some(sample);
        }
        drop(w);
        Ok(sample)
    }
}

#[cfg(test)]
mod tests {
    use core::time::Duration;

    use approx::relative_eq;
    use nalgebra::Vector6;

    use super::*;
    use crate::OperatorIntent;

    fn cell() -> SimCell {
        SimCell::builder(7).build().unwrap()
    }

    #[test]
    fn idle_operator_rests() {
        let c = cell();
        let mut m = SimOperatorInput::new(&c, "master", SimOperatorInputParams::default()).unwrap();
        c.step(Duration::from_millis(20));
        let s = m.read().unwrap();
        assert!(s.command.is_at_rest());
        assert_eq!(m.info().class, DeviceClass::OperatorInput);
    }

    #[test]
    fn reports_the_operator_model_normalised_with_tremor_and_bias() {
        let c = cell();
        let p = SimOperatorInputParams::default();
        let mut m = SimOperatorInput::new(&c, "master", p).unwrap();
        let intent = Vector6::new(0.05, 0.0, -0.02, 0.0, 0.1, 0.0);
        c.set_operator_intent(OperatorIntent::Master(intent));
        let mut err = Vec::new();
        for k in 0..200 {
            c.step(Duration::from_millis(1));
            let s = m.read().unwrap();
            assert!(s.age < Duration::from_millis(8), "{:?}", s.age);
            // On a report boundary the sample is the model's command now.
            if c.now().as_nanos().is_multiple_of(p.period_ns()) {
                let truth = c.operator_master_command();
                let want = Vector6::from_fn(|i, _| {
                    truth[i]
                        / if i < 3 {
                            p.linear_full_scale
                        } else {
                            p.angular_full_scale
                        }
                });
                assert!(
                    relative_eq!(s.command.to_vector6(), want, epsilon = 1e-12),
                    "step {k}"
                );
            }
            err.push(s.command.to_vector6()[0] - 0.5);
        }
        // Tremor and bias: the command is near, but not at, the intent.
        let mean = err.iter().sum::<f64>() / err.len() as f64;
        let rms = (err.iter().map(|e| e * e).sum::<f64>() / err.len() as f64).sqrt();
        assert!(mean.abs() < 0.05 && rms > 1e-4 && rms < 0.2, "{mean} {rms}");
    }

    #[test]
    fn same_seed_same_samples_and_saturation() {
        let run = |seed| {
            let c = SimCell::builder(seed).build().unwrap();
            let mut m =
                SimOperatorInput::new(&c, "master", SimOperatorInputParams::default()).unwrap();
            c.set_operator_intent(OperatorIntent::Master(Vector6::repeat(10.0)));
            (0..50)
                .map(|_| {
                    c.step(Duration::from_millis(3));
                    m.read().unwrap().command.to_vector6()
                })
                .collect::<Vec<_>>()
        };
        let a = run(3);
        assert_eq!(a, run(3));
        assert!(a.iter().all(|v| v.iter().all(|c| *c == 1.0)), "saturated");
    }

    #[test]
    fn deadband_and_bad_params() {
        let c = cell();
        let p = SimOperatorInputParams {
            deadband: 0.5,
            ..SimOperatorInputParams::default()
        };
        let mut m = SimOperatorInput::new(&c, "master", p).unwrap();
        c.set_operator_intent(OperatorIntent::Master(Vector6::new(
            0.04, 0.0, 0.0, 0.0, 0.0, 0.0,
        )));
        c.step(Duration::from_millis(8));
        assert_eq!(m.read().unwrap().command.linear().x, 0.0);
        for bad in [
            SimOperatorInputParams { rate: 0.0, ..p },
            SimOperatorInputParams {
                linear_full_scale: f64::NAN,
                ..p
            },
            SimOperatorInputParams { deadband: 1.0, ..p },
        ] {
            let e = SimOperatorInput::new(&c, "m", bad).unwrap_err();
            assert!(matches!(e, SimError::Build(_)), "{e}");
        }
    }

    #[test]
    fn the_cell_builds_it_and_its_faults_apply() {
        use hotcell_hal::{Error as _, ErrorKind};

        use crate::{FaultKind, FaultSpec};
        let fault = |kind, at| FaultSpec {
            kind,
            at,
            duration: Some(0.02),
        };
        let c = SimCell::builder(5)
            .operator_input("master", SimOperatorInputParams::default())
            .fault("master", fault(FaultKind::Disconnect, 0.02))
            .fault("master", fault(FaultKind::Nan, 0.06))
            .fault("master", fault(FaultKind::Stuck, 0.1))
            .build()
            .unwrap();
        assert!(c.operator_input("nope").is_err());
        let mut m = c.operator_input("master").unwrap();
        assert_eq!(m.info().class, DeviceClass::OperatorInput);
        c.set_operator_intent(OperatorIntent::Master(Vector6::new(
            0.05, 0.0, 0.0, 0.0, 0.0, 0.0,
        )));
        let mut kinds = Vec::new();
        let mut frozen = Vec::new();
        for _ in 0..140 {
            c.step(Duration::from_millis(1));
            let t = c.now().as_secs_f64();
            match m.read() {
                Ok(s) if (0.1..0.12).contains(&t) => frozen.push(s),
                Ok(_) => {}
                Err(e) => kinds.push((t, e.kind())),
            }
            if (0.025..0.035).contains(&t) {
                assert_eq!(m.health(), Health::Disconnected);
            }
        }
        assert!(kinds.iter().all(|(t, k)| (0.02..0.04).contains(t)
            && *k == ErrorKind::Disconnected
            || (0.06..0.08).contains(t) && *k == ErrorKind::InvalidData));
        assert!(kinds.iter().any(|(_, k)| *k == ErrorKind::Disconnected));
        assert!(kinds.iter().any(|(_, k)| *k == ErrorKind::InvalidData));
        assert!(frozen.len() > 10);
        assert!(frozen.windows(2).all(|w| w[0].command == w[1].command));
        assert!(frozen.last().unwrap().age > Duration::from_millis(15));
        assert_eq!(m.health(), Health::Ok);
        // A fault that does not apply is refused.
        assert!(
            c.inject("master", fault(FaultKind::NoiseBurst { sigma: 1.0 }, 0.2))
                .is_err()
        );
    }
}
