//! The simulated 6-axis force/torque sensor: the cobot's handle sensor (it
//! reads what the simulated operator pushes) or an arm's wrist sensor (it
//! reads the tool's contact with the scene), with noise, bias, drift and
//! saturation.
//!
//! A sample's noise is a property of the sample, not of its reading: it is
//! drawn from the sensor's own stream for that sample's sequence number
//! (ChaCha stream `sequence + 1` of the sensor's seed; stream 0 is the
//! bias and drift), so reading the sensor more often, less often or twice
//! (an in-process controller every 2 ms, `hotcell run` every cycle, a
//! re-read after a tare) gives every sample the same value.

use hotcell_hal::force::{
    ForceSensor, ForceSensorBias, ForceSensorClearBias, Wrench, WrenchSample,
};
use hotcell_hal::{Device, DeviceClass, DeviceInfo, ErrorType, Health, Timestamp};
use nalgebra::Vector3;
use rand::SeedableRng as _;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Deserialize;

use crate::error::SimError;
use crate::fault::Faults;
use crate::pantilt::health_of;
use crate::world::{Shared, World, lock};

/// Simulation parameters of a force/torque sensor.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimForceParams {
    /// Sample rate, Hz.
    pub rate: f64,
    /// Full-scale force per axis, N.
    pub force_range: f64,
    /// Full-scale torque per axis, N·m.
    pub torque_range: f64,
    /// Force noise, N (standard deviation per axis).
    pub force_noise: f64,
    /// Torque noise, N·m.
    pub torque_noise: f64,
    /// Standard deviation of the power-on bias, N (torque: ×0.05 m).
    pub bias: f64,
    /// Bias drift (random walk), N/√s.
    pub drift: f64,
    /// Response deadline (timeout fault), s.
    pub timeout: f64,
}

impl Default for SimForceParams {
    fn default() -> Self {
        // Roughly an ATI Mini45 at 1 kHz.
        Self {
            rate: 1000.0,
            force_range: 290.0,
            torque_range: 10.0,
            force_noise: 0.05,
            torque_noise: 0.002,
            bias: 2.0,
            drift: 0.01,
            timeout: 0.05,
        }
    }
}

/// What the sensor measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ForceSource {
    /// Nothing: an unloaded sensor.
    Unloaded,
    /// The cobot's handle.
    CobotHandle,
    /// An arm's wrist (tool contact).
    ArmWrist(usize),
}

#[derive(Debug)]
pub(crate) struct ForcePlant {
    pub(crate) name: String,
    pub(crate) source: ForceSource,
    pub(crate) params: SimForceParams,
    pub(crate) faults: Faults,
    rng: ChaCha8Rng,
    /// The sample noise's generator (stream 0; a sample's stream is set
    /// from its sequence number).
    noise: ChaCha8Rng,
    bias: Wrench,
    drift: Wrench,
    tare: Wrench,
    last: Option<WrenchSample>,
    frozen: Option<Wrench>,
}

fn normal3(rng: &mut ChaCha8Rng, s: f64) -> Vector3<f64> {
    Vector3::from_fn(|_, _| {
        let n: f64 = StandardNormal.sample(rng);
        n * s
    })
}

impl ForcePlant {
    pub(crate) fn new(
        name: String,
        source: ForceSource,
        params: SimForceParams,
        mut rng: ChaCha8Rng,
    ) -> Self {
        let noise = ChaCha8Rng::from_seed(rng.get_seed());
        let bias = Wrench::from_parts(
            normal3(&mut rng, params.bias),
            normal3(&mut rng, params.bias * 0.05),
        );
        Self {
            name,
            source,
            params,
            faults: Faults::default(),
            rng,
            noise,
            bias,
            drift: Wrench::default(),
            tare: Wrench::default(),
            last: None,
            frozen: None,
        }
    }

    pub(crate) fn step(&mut self, dt: f64) {
        let s = self.params.drift * dt.sqrt();
        let df = normal3(&mut self.rng, s);
        let dtq = normal3(&mut self.rng, s * 0.05);
        self.drift.force += df;
        self.drift.torque += dtq;
    }

    fn range(&self) -> Wrench {
        let p = &self.params;
        Wrench::from_parts(
            Vector3::repeat(p.force_range),
            Vector3::repeat(p.torque_range),
        )
    }

    /// The sample period in whole nanoseconds (sequence numbers count
    /// these exactly, with no floating-point drift).
    fn period_ns(&self) -> u64 {
        ((1e9 / self.params.rate).round() as u64).max(1)
    }
}

/// The true wrench on the sensor (sensor frame), without bias and noise.
fn true_wrench(w: &World, src: ForceSource) -> Wrench {
    match src {
        ForceSource::Unloaded => Wrench::default(),
        ForceSource::CobotHandle => w
            .cobot
            .as_ref()
            .map(|c| c.handle_wrench_sensor(&w.operator, w.now.as_secs_f64()))
            .unwrap_or_default(),
        ForceSource::ArmWrist(a) => w.arms[a].wrist_wrench(&w.scene),
    }
}

/// A handle on a simulated force/torque sensor.
#[derive(Debug, Clone)]
pub struct SimForceSensor {
    pub(crate) world: Shared,
    pub(crate) idx: usize,
    pub(crate) name: String,
}

impl ErrorType for SimForceSensor {
    type Error = SimError;
}

impl Device for SimForceSensor {
    fn info(&self) -> DeviceInfo {
        crate::world::sim_info(&self.name, DeviceClass::ForceSensor, "sim 6-axis F/T")
    }
    fn health(&mut self) -> Health {
        let w = lock(&self.world);
        let p = &w.forces[self.idx];
        health_of(
            p.faults
                .gate(w.now, &p.name, crate::fault::secs(p.params.timeout)),
        )
    }
}

impl ForceSensor for SimForceSensor {
    fn range(&self) -> Wrench {
        lock(&self.world).forces[self.idx].range()
    }

    fn read(&mut self) -> Result<WrenchSample, SimError> {
        let mut guard = lock(&self.world);
        let w = &mut *guard;
        let t = w.now;
        let truth = {
            let src = w.forces[self.idx].source;
            true_wrench(w, src)
        };
        let p = &mut w.forces[self.idx];
        p.faults
            .gate(t, &p.name, crate::fault::secs(p.params.timeout))?;
        if p.faults.nan(t) {
            return Err(SimError::InvalidData {
                device: p.name.clone(),
                what: "wrench",
            });
        }
        let period_ns = p.period_ns();
        let seq = t.as_nanos() / period_ns;
        if let Some(last) = p.last
            && last.sequence == seq
        {
            return Ok(last);
        }
        let lat_ns = (p.faults.latency(t) * 1e9) as u64;
        let stamp = Timestamp::from_nanos((seq * period_ns).saturating_sub(lat_ns));
        let wrench = if p.faults.stuck(t) {
            *p.frozen
                .get_or_insert(p.last.map_or(Wrench::default(), |l| l.wrench))
        } else {
            p.frozen = None;
            let burst = p.faults.noise(t);
            let fs = (p.params.force_noise.powi(2) + burst * burst).sqrt();
            let ts = (p.params.torque_noise.powi(2) + (burst * 0.05).powi(2)).sqrt();
            let mut rng = p.noise.clone();
            rng.set_stream(seq.wrapping_add(1));
            let nf = normal3(&mut rng, fs);
            let nt = normal3(&mut rng, ts);
            let raw = Wrench::from_parts(
                truth.force + p.bias.force + p.drift.force + nf,
                truth.torque + p.bias.torque + p.drift.torque + nt,
            );
            raw - p.tare
        };
        let raw_mag =
            Wrench::from_parts(wrench.force + p.tare.force, wrench.torque + p.tare.torque);
        let sample = WrenchSample {
            stamp,
            sequence: seq,
            wrench,
            saturated: raw_mag.exceeds(&p.range()),
        };
        p.last = Some(sample);
        Ok(sample)
    }
}

impl ForceSensorBias for SimForceSensor {
    fn tare(&mut self) -> Result<(), SimError> {
        let mut guard = lock(&self.world);
        let w = &mut *guard;
        let t = w.now;
        let truth = {
            let src = w.forces[self.idx].source;
            true_wrench(w, src)
        };
        let p = &mut w.forces[self.idx];
        p.faults
            .gate(t, &p.name, crate::fault::secs(p.params.timeout))?;
        p.tare = Wrench::from_parts(
            truth.force + p.bias.force + p.drift.force,
            truth.torque + p.bias.torque + p.drift.torque,
        );
        p.last = None;
        Ok(())
    }
}

impl ForceSensorClearBias for SimForceSensor {
    fn clear_bias(&mut self) -> Result<(), SimError> {
        let mut w = lock(&self.world);
        let t = w.now;
        let p = &mut w.forces[self.idx];
        p.faults
            .gate(t, &p.name, crate::fault::secs(p.params.timeout))?;
        p.tare = Wrench::default();
        p.last = None;
        Ok(())
    }
}
