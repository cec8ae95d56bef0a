//! The cell self-test: bring up each device, exercise it through the HAL
//! with small, safe motions, and report what worked.
//!
//! Each routine is generic over the HAL traits, so the same self-test runs
//! on simulated and real devices. Motions are small (a few degrees, a few
//! millimetres), stay inside the device's limits, and every routine leaves
//! its device in its safe state (projector off, arm disabled, wheels at
//! φ = 0, cylinder stopped).

use core::fmt;
use core::time::Duration;

use hotcell_hal::camera::Camera;
use hotcell_hal::cylinder::PowerCylinder;
use hotcell_hal::force::ForceSensorBias;
use hotcell_hal::operator::{MasterSample, OperatorInput};
use hotcell_hal::pantilt::{PanTilt, PanTiltPair};
use hotcell_hal::projector::{Projector, ProjectorIntensity};
use hotcell_hal::servo::{Arm, ArmPosition, JointState, Servo};
use hotcell_hal::wheel::SteeredWheel;
use hotcell_hal::{Device, DeviceClass, Error, ErrorKind, Health, Timestamp};

use crate::pacer::Pacer;

/// The outcome of one step of a device's self-test.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// What was exercised.
    pub what: &'static str,
    /// `Ok` with a short measurement, or why it failed.
    pub result: Result<String, StepFailure>,
}

/// Why a self-test step failed.
#[derive(Debug, Clone, PartialEq)]
pub struct StepFailure {
    /// The HAL error kind, when the device returned an error.
    pub kind: Option<ErrorKind>,
    /// What happened.
    pub message: String,
}

impl fmt::Display for StepFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.kind {
            Some(k) => write!(f, "{k}: {}", self.message),
            None => f.write_str(&self.message),
        }
    }
}

/// A device's self-test report.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceReport {
    /// The device's name.
    pub device: String,
    /// Its class.
    pub class: DeviceClass,
    /// Its health after the test.
    pub health: Health,
    /// The steps, in order; the test stops at the first failure.
    pub steps: Vec<Step>,
}

impl DeviceReport {
    /// Whether every step passed.
    #[must_use]
    pub fn passed(&self) -> bool {
        self.steps.iter().all(|s| s.result.is_ok()) && !self.steps.is_empty()
    }

    /// The first failure, if any.
    #[must_use]
    pub fn failure(&self) -> Option<(&'static str, &StepFailure)> {
        self.steps
            .iter()
            .find_map(|s| s.result.as_ref().err().map(|e| (s.what, e)))
    }

    /// A one-line summary of the passed steps' measurements.
    #[must_use]
    pub fn summary(&self) -> String {
        self.steps
            .iter()
            .filter_map(|s| s.result.as_ref().ok())
            .filter(|m| !m.is_empty())
            .cloned()
            .collect::<Vec<_>>()
            .join("; ")
    }
}

/// Records steps; stops recording after the first failure.
struct Recorder {
    steps: Vec<Step>,
}

impl Recorder {
    fn new() -> Self {
        Self { steps: Vec::new() }
    }

    fn failed(&self) -> bool {
        self.steps.iter().any(|s| s.result.is_err())
    }

    /// Runs `f` unless an earlier step failed.
    fn step(&mut self, what: &'static str, f: impl FnOnce() -> Result<String, StepFailure>) {
        if !self.failed() {
            self.steps.push(Step { what, result: f() });
        }
    }

    /// Runs `f` even after a failure (used to leave the device safe).
    fn always(&mut self, what: &'static str, f: impl FnOnce() -> Result<String, StepFailure>) {
        let result = f();
        if result.is_err() && !self.failed() {
            self.steps.push(Step { what, result });
        }
    }

    fn finish<D: Device>(self, dev: &mut D) -> DeviceReport {
        let info = dev.info();
        DeviceReport {
            device: info.name,
            class: info.class,
            health: dev.health(),
            steps: self.steps,
        }
    }
}

fn hal<T, E: Error>(r: Result<T, E>) -> Result<T, StepFailure> {
    r.map_err(|e| StepFailure {
        kind: Some(e.kind()),
        message: e.to_string(),
    })
}

fn check(ok: bool, message: impl FnOnce() -> String) -> Result<(), StepFailure> {
    if ok {
        Ok(())
    } else {
        Err(StepFailure {
            kind: None,
            message: message(),
        })
    }
}

/// Retries `f` while it reports [`ErrorKind::Busy`], waiting `dt` between
/// tries, at most `tries` times.
fn retry_busy<T, E: Error>(
    pacer: &mut impl Pacer,
    dt: Duration,
    tries: u32,
    mut f: impl FnMut() -> Result<T, E>,
) -> Result<T, E> {
    let mut n = 0;
    loop {
        match f() {
            Err(e) if e.kind() == ErrorKind::Busy && n < tries => {
                n += 1;
                pacer.wait(dt);
            }
            r => return r,
        }
    }
}

const TICK: Duration = Duration::from_millis(10);

/// Waits until `done` holds or `timeout` passes.
fn wait_for(
    pacer: &mut impl Pacer,
    timeout: Duration,
    mut done: impl FnMut() -> Result<bool, StepFailure>,
) -> Result<bool, StepFailure> {
    let start = pacer.now();
    loop {
        if done()? {
            return Ok(true);
        }
        if pacer.now().saturating_since(start) > timeout {
            return Ok(false);
        }
        pacer.wait(TICK);
    }
}

/// Projector: switch on, set intensity, read both back, switch off.
pub fn projector<D: ProjectorIntensity + Device>(
    dev: &mut D,
    pacer: &mut impl Pacer,
) -> DeviceReport {
    let mut r = Recorder::new();
    r.step("pattern", || {
        let p = dev.pattern();
        check(!p.dots().is_empty(), || "empty beam pattern".into())?;
        Ok(format!("{}x{} dots", p.rows(), p.cols()))
    });
    r.step("switch on", || {
        hal(dev.set_enabled(true))?;
        pacer.wait(TICK);
        check(hal(dev.is_enabled())?, || {
            "reads back off after switching on".into()
        })?;
        Ok(String::new())
    });
    r.step("intensity", || {
        hal(dev.set_intensity(0.5))?;
        let i = hal(dev.intensity())?;
        check((i - 0.5).abs() < 0.01, || {
            format!("intensity reads {i} after setting 0.5")
        })?;
        hal(dev.set_intensity(1.0))?;
        Ok("intensity 0.5 ok".into())
    });
    r.always("switch off", || {
        hal(dev.set_enabled(false))?;
        Ok(String::new())
    });
    r.finish(dev)
}

/// Pan/tilt unit: read the position, move a few degrees towards mid-travel
/// and back, checking each move settles on target.
pub fn pan_tilt<D: PanTilt + Device>(dev: &mut D, pacer: &mut impl Pacer) -> DeviceReport {
    let mut r = Recorder::new();
    let lim = dev.limits();
    let mut start = PanTiltPair::default();
    r.step("read position", || {
        let s = hal(dev.state())?;
        check(s.position.is_finite(), || "non-finite position".into())?;
        start = s.position;
        Ok(format!(
            "at pan {:.3} tilt {:.3} rad",
            s.position.pan, s.position.tilt
        ))
    });
    let step_rad = 0.05;
    let towards = |v: f64, mid: f64| if v < mid { v + step_rad } else { v - step_rad };
    let target = PanTiltPair::new(
        towards(start.pan, lim.pan.mid()),
        towards(start.tilt, lim.tilt.mid()),
    );
    let mut moved = |what: &'static str, to: PanTiltPair, r: &mut Recorder| {
        r.step(what, || {
            let t0 = pacer.now();
            hal(dev.move_to(to))?;
            let mut last = None;
            let ok = wait_for(pacer, Duration::from_secs(5), || {
                let s = hal(dev.state())?;
                last = Some(s.position);
                Ok(s.settled
                    && (s.position.pan - to.pan).abs() < 0.005
                    && (s.position.tilt - to.tilt).abs() < 0.005)
            })?;
            check(ok, || format!("did not settle at {to:?}; last {last:?}"))?;
            Ok(format!(
                "{what} in {:.2} s",
                pacer.now().saturating_since(t0).as_secs_f64()
            ))
        });
    };
    moved("move", target, &mut r);
    moved("return", start, &mut r);
    if r.failed() {
        r.always("halt", || {
            hal(dev.halt())?;
            Ok(String::new())
        });
    }
    r.finish(dev)
}

/// Camera: capture frames, check their layout, sequence and timestamps.
pub fn camera<D: Camera + Device>(dev: &mut D, pacer: &mut impl Pacer) -> DeviceReport {
    let mut r = Recorder::new();
    let mut last: Option<(u64, Timestamp)> = None;
    for what in ["capture", "second capture"] {
        r.step(what, || {
            let fmt = hal(dev.format())?;
            let f = hal(retry_busy(pacer, TICK, 20, || {
                dev.capture().map(|f| (f.meta, f.data.len(), mean(f.data)))
            }))?;
            let (meta, len, m) = f;
            if let Some(need) = fmt.frame_len() {
                check(len >= need, || {
                    format!("frame of {len} bytes, {fmt} needs {need}")
                })?;
            }
            if let Some((seq, stamp)) = last {
                check(meta.sequence > seq && meta.stamp >= stamp, || {
                    "frame sequence or timestamp did not advance".into()
                })?;
            }
            last = Some((meta.sequence, meta.stamp));
            check(m < 250.0, || {
                format!("frame saturated (mean level {m:.1}): exposure or gain too high")
            })?;
            Ok(format!("{fmt}, mean level {m:.1}"))
        });
    }
    r.finish(dev)
}

fn mean(d: &[u8]) -> f64 {
    if d.is_empty() {
        0.0
    } else {
        d.iter().map(|v| f64::from(*v)).sum::<f64>() / d.len() as f64
    }
}

/// Force sensor: read a burst of samples, check they are fresh, finite and
/// not saturated, then tare.
pub fn force_sensor<D: ForceSensorBias + Device>(
    dev: &mut D,
    pacer: &mut impl Pacer,
) -> DeviceReport {
    let mut r = Recorder::new();
    r.step("stream", || {
        let mut last = None;
        let mut max_f: f64 = 0.0;
        for _ in 0..20 {
            pacer.wait(Duration::from_millis(2));
            let s = hal(dev.read())?;
            check(s.wrench.is_finite(), || "non-finite wrench".into())?;
            check(!s.saturated, || format!("saturated: {:?}", s.wrench))?;
            if let Some(l) = last {
                check(s.sequence > l, || {
                    format!("sequence {} after {l}: stream not advancing", s.sequence)
                })?;
            }
            last = Some(s.sequence);
            max_f = max_f.max(s.wrench.force.norm());
        }
        Ok(format!("20 samples, |F| <= {max_f:.2} N"))
    });
    r.step("tare", || {
        hal(dev.tare())?;
        pacer.wait(Duration::from_millis(2));
        let s = hal(dev.read())?;
        Ok(format!("|F| {:.2} N after tare", s.wrench.force.norm()))
    });
    r.finish(dev)
}

/// Arm: enable, move every joint by a small step towards mid-travel and
/// back, disable.
pub fn arm<D: ArmPosition + Device>(dev: &mut D, pacer: &mut impl Pacer) -> DeviceReport {
    let mut r = Recorder::new();
    let n = dev.dof();
    let lims = dev.joint_limits();
    let mut states = vec![
        JointState {
            stamp: Timestamp::ZERO,
            position: 0.0,
            velocity: 0.0,
            effort: 0.0
        };
        n
    ];
    r.step("enable", || {
        // No fault reset here: a latched drive fault needs the operator's
        // acknowledgement, and the self-test reports it instead.
        hal(dev.enable())?;
        hal(dev.joint_states(&mut states))?;
        check(states.iter().all(|s| s.position.is_finite()), || {
            "non-finite joint position".into()
        })?;
        Ok(format!("{n} joints"))
    });
    let start: Vec<f64> = states.iter().map(|s| s.position).collect();
    let target: Vec<f64> = start
        .iter()
        .zip(&lims)
        .map(|(q, l)| {
            if *q < l.position.mid() {
                q + 0.02
            } else {
                q - 0.02
            }
        })
        .collect();
    for (what, to) in [("move joints", &target), ("return", &start)] {
        r.step(what, || {
            hal(dev.command_positions(to))?;
            let mut worst = f64::INFINITY;
            let ok = wait_for(pacer, Duration::from_secs(5), || {
                hal(dev.joint_states(&mut states))?;
                worst = states
                    .iter()
                    .zip(to)
                    .map(|(s, t)| (s.position - t).abs())
                    .fold(0.0, f64::max);
                Ok(worst < 1e-3)
            })?;
            check(ok, || format!("joints off target by {worst:.4} after 5 s"))?;
            Ok(String::new())
        });
    }
    r.always("disable", || {
        if let Err(e) = dev.disable() {
            // Still stop what can be stopped.
            let _ = dev.quick_stop();
            return hal(Err(e));
        }
        Ok(String::new())
    });
    r.finish(dev)
}

/// One joint drive: read its state and power stage without moving it (the
/// arm test moves the joints).
pub fn servo<D: Servo + Device>(dev: &mut D, _pacer: &mut impl Pacer) -> DeviceReport {
    let mut r = Recorder::new();
    r.step("read state", || {
        let s = hal(dev.state())?;
        check(s.position.is_finite() && s.velocity.is_finite(), || {
            "non-finite state".into()
        })?;
        let l = dev.limits();
        check(l.position.contains(s.position), || {
            format!("position {} outside travel {}", s.position, l.position)
        })?;
        let on = hal(dev.is_enabled())?;
        Ok(format!(
            "at {:.4}, {}",
            s.position,
            if on { "enabled" } else { "disabled" }
        ))
    });
    r.finish(dev)
}

/// How close to φ = 0 a wheel must read to count as locked, rad (a
/// steering encoder count).
pub const LOCK_TOLERANCE: f64 = 1e-6;

/// A steered wheel: steer a little, check it arrives, return to φ = 0
/// (lock) to within [`LOCK_TOLERANCE`].
pub fn steered_wheel<D: SteeredWheel + Device>(
    dev: &mut D,
    pacer: &mut impl Pacer,
) -> DeviceReport {
    let mut r = Recorder::new();
    let l = dev.limits();
    let a = 0.1_f64.min(0.5 * l.angle.max());
    for (what, to, tol) in [("steer", a, 1e-3), ("lock", 0.0, LOCK_TOLERANCE)] {
        r.step(what, || {
            let t0 = pacer.now();
            hal(dev.command_angle(to))?;
            let mut got = f64::NAN;
            let ok = wait_for(pacer, Duration::from_secs(2), || {
                got = hal(dev.state())?.angle;
                Ok((got - to).abs() <= tol)
            })?;
            check(ok, || format!("did not reach φ = {to} (at {got})"))?;
            Ok(format!(
                "{what} to {to:.3} rad in {:.3} s",
                pacer.now().saturating_since(t0).as_secs_f64()
            ))
        });
    }
    r.always("leave locked", || {
        hal(dev.command_angle(0.0))?;
        Ok(String::new())
    });
    r.finish(dev)
}

/// The power cylinder: spin up slowly, check the speed, stop. Run it with
/// every wheel locked (φ = 0), so the platform cannot move.
pub fn power_cylinder<D: PowerCylinder + Device>(
    dev: &mut D,
    pacer: &mut impl Pacer,
) -> DeviceReport {
    let mut r = Recorder::new();
    let w = 1.0_f64.min(0.2 * dev.limits().max_velocity);
    r.step("spin", || {
        hal(dev.command_velocity(w))?;
        let mut got = 0.0;
        let ok = wait_for(pacer, Duration::from_secs(3), || {
            got = hal(dev.state())?.velocity;
            Ok((got - w).abs() < 0.05 * w + 0.01)
        })?;
        check(ok, || format!("speed {got:.3} rad/s, commanded {w}"))?;
        Ok(format!("{w} rad/s reached"))
    });
    r.always("stop", || {
        hal(dev.command_velocity(0.0))?;
        Ok(String::new())
    });
    r.finish(dev)
}

/// How many reads [`operator_input`] makes, 2 ms apart.
pub const OPERATOR_INPUT_READS: usize = 20;

/// Operator input: read the master command [`OPERATOR_INPUT_READS`] times,
/// checking that every read succeeds with a command that is finite and
/// within `[-1, 1]` per component, and that stamps and sequence numbers
/// never go back. It does not require rest: the operator may be holding
/// the device.
pub fn operator_input<D: OperatorInput + Device>(
    dev: &mut D,
    pacer: &mut impl Pacer,
) -> DeviceReport {
    let mut r = Recorder::new();
    r.step("read", || {
        let mut last: Option<MasterSample> = None;
        let (mut lin, mut ang) = (0.0_f64, 0.0_f64);
        let mut age = Duration::ZERO;
        for _ in 0..OPERATOR_INPUT_READS {
            pacer.wait(Duration::from_millis(2));
            let s = hal(dev.read())?;
            let v = s.command.to_vector6();
            check(v.iter().all(|c| c.is_finite() && c.abs() <= 1.0), || {
                format!("command outside [-1, 1]: {:?}", v.as_slice())
            })?;
            if let Some(l) = last {
                check(s.stamp >= l.stamp && s.sequence >= l.sequence, || {
                    format!(
                        "sample (stamp {:?}, sequence {}) after (stamp {:?}, sequence {})",
                        s.stamp, s.sequence, l.stamp, l.sequence
                    )
                })?;
            }
            lin = lin.max(s.command.linear().amax());
            ang = ang.max(s.command.angular().amax());
            age = age.max(s.age);
            last = Some(s);
        }
        Ok(format!(
            "{OPERATOR_INPUT_READS} reads, |v_m| <= {lin:.3}, |Ω_m| <= {ang:.3}, age <= {:.1} ms",
            age.as_secs_f64() * 1e3
        ))
    });
    r.finish(dev)
}

#[cfg(test)]
mod tests {
    use hotcell_hal::operator::{Buttons, MasterCommand};
    use hotcell_hal::{DeviceInfo, ErrorType};
    use nalgebra::Vector3;

    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("unplugged")]
    struct Unplugged;

    impl Error for Unplugged {
        fn kind(&self) -> ErrorKind {
            ErrorKind::Disconnected
        }
    }

    /// An input whose `k`-th read is `script(k)`.
    struct Input<S> {
        script: S,
        k: u64,
    }

    impl<S> ErrorType for Input<S> {
        type Error = Unplugged;
    }

    impl<S> Device for Input<S> {
        fn info(&self) -> DeviceInfo {
            DeviceInfo {
                name: "in".into(),
                class: DeviceClass::OperatorInput,
                vendor: "test".into(),
                model: "scripted".into(),
                serial: None,
                firmware: None,
            }
        }
        fn health(&mut self) -> Health {
            Health::Ok
        }
    }

    impl<S: FnMut(u64) -> Result<MasterSample, Unplugged>> OperatorInput for Input<S> {
        fn read(&mut self) -> Result<MasterSample, Unplugged> {
            self.k += 1;
            (self.script)(self.k)
        }
    }

    struct Clock(Timestamp);

    impl Pacer for Clock {
        fn wait(&mut self, dt: Duration) {
            self.0 = Timestamp::from_nanos(self.0.as_nanos() + dt.as_nanos() as u64);
        }
        fn now(&self) -> Timestamp {
            self.0
        }
    }

    fn sample(k: u64, x: f64) -> MasterSample {
        MasterSample {
            stamp: Timestamp::from_nanos(k * 2_000_000),
            age: Duration::from_millis(1),
            sequence: k,
            command: MasterCommand::saturating(
                Vector3::new(x, 0.0, 0.0),
                Vector3::new(0.0, 0.0, -x),
                Buttons::NONE,
            ),
        }
    }

    fn run<S: FnMut(u64) -> Result<MasterSample, Unplugged>>(script: S) -> DeviceReport {
        operator_input(&mut Input { script, k: 0 }, &mut Clock(Timestamp::ZERO))
    }

    #[test]
    fn a_fresh_input_in_range_passes() {
        let r = run(|k| Ok(sample(k, 0.25)));
        assert!(r.passed(), "{r:?}");
        assert_eq!(r.class, DeviceClass::OperatorInput);
        assert!(
            r.summary()
                .contains("20 reads, |v_m| <= 0.250, |Ω_m| <= 0.250"),
            "{}",
            r.summary()
        );
    }

    #[test]
    fn an_error_or_a_sample_going_back_fails() {
        let r = run(|k| {
            if k == 7 {
                Err(Unplugged)
            } else {
                Ok(sample(k, 0.0))
            }
        });
        let (what, why) = r.failure().unwrap();
        assert_eq!((what, why.kind), ("read", Some(ErrorKind::Disconnected)));
        let r = run(|k| Ok(sample(if k == 5 { 1 } else { k }, 0.0)));
        let (_, why) = r.failure().unwrap();
        assert_eq!(why.kind, None);
        assert!(why.message.contains("after"), "{why}");
    }
}
