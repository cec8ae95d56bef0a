//! Recording the demo's controllers at the HAL boundary, and `hotcell
//! replay`.
//!
//! `hotcell demo --record FILE.mcap` wraps the devices each controller is
//! handed in the recording decorators of [`hotcell_runtime::replay`] (the
//! arm's, [`RecordingArm`], is here: the arm's model type is
//! `hotcell-kinematics`') and writes one tape run per controller run: the
//! controller's construction parameters (a metadata record), every value it
//! read and every command it wrote, tick by tick.
//!
//! `hotcell replay FILE.mcap` rebuilds every recorded controller from its
//! metadata alone (no simulator is built), ticks it against replay devices
//! serving the recorded reads, and compares every command with the recorded
//! one bit for bit. [`replay_file`] returns the per-run counts, or the first
//! [`Divergence`].
//!
//! Run kinds:
//! - `teleauto`: [`TeleautoController`] of [`crate::teleauto::DOF`] joints;
//!   devices `arm`, `wrist-ft`, the input `master` (the operator's master
//!   command); parameters `config.*` (every [`TeleautoConfig`] field),
//!   `chain.*` (the arm's DH chain), `pipe` (the model handed to
//!   `set_pipe`, teleautonomy only).
//! - `cobot`: [`CobotController`], free or guided; devices `wheel0`…
//!   `wheel5`, `cylinder`, `handle-ft`; parameters `cobot.config_text`,
//!   `cobot.config_file`, `cobot.seed` (the cell config the controller's
//!   [`hotcell_controllers::cobot::CobotConfig`] is derived from by
//!   [`crate::telecollab::cobot_controller`]), `dt_ns`, and the guidance
//!   ([`RecordedGuidance`]): `guidance` (`none` or `guided`),
//!   `guidance.config`, `guidance.sphere` + `guidance.lock` (the sphere
//!   exploration), `guidance.tunnel` + `guidance.cone` + `guidance.axle`
//!   (the saw's approach fixture).
//! - `teleop`: [`TeleopController`] of [`TELEOP_DOF`] joints driving the
//!   arm from a `cobot` run's controller (its parameters and devices, and
//!   the device `arm`); parameters `teleop.*` (the [`TeleopConfig`]: map,
//!   the arm's [`RateConfig`], position gain; the anchor handed to
//!   `set_anchor`), `dof`, `chain.*`.

use core::time::Duration;
use std::collections::BTreeMap;
use std::path::Path;

use hotcell_controllers::cobot::fixtures::{
    AlignmentCone, Fixture, SlerpConvention, VirtualTunnel,
};
use hotcell_controllers::cobot::guidance::{GuidanceConfig, TaskMetric};
use hotcell_controllers::cobot::surface::{RotationLock, Sphere, Stacked};
use hotcell_controllers::cobot::teleop::{
    Anchor, TeleopConfig, TeleopController, TeleopError, TeleopMap, TeleopReport,
};
use hotcell_controllers::cobot::{CobotController, CobotError, Guidance};
use hotcell_controllers::teleauto::{
    CutSpec, Mode, PipeModel, RateConfig, TeleautoConfig, TeleautoController, TeleautoError,
    TickReport,
};
use hotcell_hal::force::ForceSensor;
use hotcell_hal::servo::{Arm, ArmPosition, ArmVelocity, JointLimits, JointState};
use hotcell_hal::{Bounds, DeviceError, Error as _, ErrorKind, ErrorType, Timestamp};
use hotcell_kinematics::chain::{DhJoint, JointKind, SerialChain};
use hotcell_kinematics::platform::LEG_COUNT;
use hotcell_runtime::replay::{
    DeviceTape, Divergence, Op, RecordedRun, RecordedTape, RecordingCylinder, RecordingForceSensor,
    RecordingWheel, Replay, ReplayCylinder, ReplayForceSensor, ReplayWheel, Tape, TapeError,
    TapeRun, words_of,
};
use nalgebra::{
    Isometry3, Point3, Quaternion, Translation3, Unit, UnitQuaternion, Vector3, Vector6,
};

use crate::teleauto::DOF;
use crate::telecollab::SawApproachFixture;

/// Why a replay could not run (a divergence is not an error: see
/// [`ReplayOutcome`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReplayError {
    /// The tape did not read.
    #[error(transparent)]
    Tape(#[from] TapeError),
    /// A run's parameters do not rebuild its controller.
    #[error("run `{run}`: {what}")]
    Rebuild {
        /// The run.
        run: String,
        /// Why.
        what: String,
    },
    /// The tape has no runs.
    #[error("the recording has no controller runs (was it made with `hotcell demo --record`?)")]
    Empty,
}

impl ReplayError {
    /// The portable classification.
    #[must_use]
    pub fn kind(&self) -> ErrorKind {
        match self {
            Self::Tape(e) => e.kind(),
            Self::Rebuild { .. } | Self::Empty => ErrorKind::InvalidData,
        }
    }
}

fn rebuild(run: &RecordedRun, what: impl Into<String>) -> ReplayError {
    ReplayError::Rebuild {
        run: run.name.clone(),
        what: what.into(),
    }
}

// ---------------------------------------------------------------------------
// Parameters as text (Rust's f64 formatting round-trips every finite value,
// ±0 and ±inf exactly).
// ---------------------------------------------------------------------------

/// A run's parameters being written.
#[derive(Debug, Default)]
struct Params(BTreeMap<String, String>);

impl Params {
    fn f(&mut self, key: &str, v: f64) {
        self.0.insert(key.to_owned(), format!("{v:?}"));
    }
    fn fs(&mut self, key: &str, v: &[f64]) {
        let s: Vec<String> = v.iter().map(|x| format!("{x:?}")).collect();
        self.0.insert(key.to_owned(), s.join(","));
    }
    fn s(&mut self, key: &str, v: impl ToString) {
        self.0.insert(key.to_owned(), v.to_string());
    }
    fn pose(&mut self, key: &str, p: &Isometry3<f64>) {
        let t = p.translation.vector;
        let q = p.rotation.quaternion().coords; // i j k w
        self.fs(key, &[t.x, t.y, t.z, q[0], q[1], q[2], q[3]]);
    }
}

/// A run's parameters being read.
struct Read<'a>(&'a RecordedRun);

impl Read<'_> {
    fn text(&self, key: &str) -> Result<&str, ReplayError> {
        Ok(self.0.param(key)?)
    }
    fn f(&self, key: &str) -> Result<f64, ReplayError> {
        let t = self.text(key)?;
        t.parse()
            .map_err(|_| rebuild(self.0, format!("`{key}` = `{t}` is not a number")))
    }
    fn fs<const N: usize>(&self, key: &str) -> Result<[f64; N], ReplayError> {
        let t = self.text(key)?;
        let v: Vec<f64> = t
            .split(',')
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|_| rebuild(self.0, format!("`{key}` = `{t}` is not numbers")))?;
        v.try_into()
            .map_err(|_| rebuild(self.0, format!("`{key}` does not have {N} numbers")))
    }
    fn parse<T: core::str::FromStr>(&self, key: &str) -> Result<T, ReplayError> {
        let t = self.text(key)?;
        t.parse()
            .map_err(|_| rebuild(self.0, format!("`{key}` = `{t}` does not parse")))
    }
    fn pose(&self, key: &str) -> Result<Isometry3<f64>, ReplayError> {
        let [x, y, z, i, j, k, w] = self.fs::<7>(key)?;
        Ok(Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::new_unchecked(Quaternion::new(w, i, j, k)),
        ))
    }
}

fn write_teleauto_config(p: &mut Params, c: &TeleautoConfig) {
    // Exhaustive: a new field must be recorded too.
    let TeleautoConfig {
        dt,
        mode,
        k_v,
        k_omega,
        gain_teleoperation,
        cut:
            CutSpec {
                station,
                start_direction,
                sweep,
                offset,
                axle_along_axis,
            },
        blade_radius,
        standoff,
        gross_speed,
        mid_range,
        mid_range_s,
        docking_speed,
        cut_speed,
        lookahead,
        path_w_max,
        path_s,
        align_w_max,
        align_s_far,
        align_s_near,
        offset_w_max,
        offset_s,
        escape_v1,
        escape_v2,
        escape_w,
        escape_time,
        contact_force,
        jam_force,
        on_path_tolerance,
        align_tolerance,
        contact_lost_time,
        resume_ticks,
        avoid_gain,
        avoid_s,
        avoid_r,
        avoid_max,
        avoid_nearest,
        seed,
        rate:
            RateConfig {
                max_linear,
                max_angular,
                lambda_max,
                manipulability_threshold,
                position_margin,
            },
    } = *c;
    p.s(
        "config.mode",
        match mode {
            Mode::Manual => "manual",
            Mode::Teleautonomy => "teleautonomy",
        },
    );
    p.s("config.axle_along_axis", axle_along_axis);
    p.s("config.resume_ticks", resume_ticks);
    p.s("config.avoid_nearest", avoid_nearest);
    p.s("config.seed", seed);
    p.fs(
        "config.start_direction",
        &[start_direction.x, start_direction.y, start_direction.z],
    );
    for (k, v) in [
        ("dt", dt),
        ("k_v", k_v),
        ("k_omega", k_omega),
        ("gain_teleoperation", gain_teleoperation),
        ("station", station),
        ("sweep", sweep),
        ("offset", offset),
        ("blade_radius", blade_radius),
        ("standoff", standoff),
        ("gross_speed", gross_speed),
        ("mid_range", mid_range),
        ("mid_range_s", mid_range_s),
        ("docking_speed", docking_speed),
        ("cut_speed", cut_speed),
        ("lookahead", lookahead),
        ("path_w_max", path_w_max),
        ("path_s", path_s),
        ("align_w_max", align_w_max),
        ("align_s_far", align_s_far),
        ("align_s_near", align_s_near),
        ("offset_w_max", offset_w_max),
        ("offset_s", offset_s),
        ("escape_v1", escape_v1),
        ("escape_v2", escape_v2),
        ("escape_w", escape_w),
        ("escape_time", escape_time),
        ("contact_force", contact_force),
        ("jam_force", jam_force),
        ("on_path_tolerance", on_path_tolerance),
        ("align_tolerance", align_tolerance),
        ("contact_lost_time", contact_lost_time),
        ("avoid_gain", avoid_gain),
        ("avoid_s", avoid_s),
        ("avoid_r", avoid_r),
        ("avoid_max", avoid_max),
        ("rate.max_linear", max_linear),
        ("rate.max_angular", max_angular),
        ("rate.lambda_max", lambda_max),
        ("rate.manipulability_threshold", manipulability_threshold),
        ("rate.position_margin", position_margin),
    ] {
        p.f(&format!("config.{k}"), v);
    }
}

fn read_teleauto_config(r: &Read<'_>) -> Result<TeleautoConfig, ReplayError> {
    let f = |k: &str| r.f(&format!("config.{k}"));
    let [sx, sy, sz] = r.fs::<3>("config.start_direction")?;
    Ok(TeleautoConfig {
        dt: f("dt")?,
        mode: match r.text("config.mode")? {
            "manual" => Mode::Manual,
            "teleautonomy" => Mode::Teleautonomy,
            m => return Err(rebuild(r.0, format!("mode `{m}`"))),
        },
        k_v: f("k_v")?,
        k_omega: f("k_omega")?,
        gain_teleoperation: f("gain_teleoperation")?,
        cut: CutSpec {
            station: f("station")?,
            start_direction: Vector3::new(sx, sy, sz),
            sweep: f("sweep")?,
            offset: f("offset")?,
            axle_along_axis: r.parse("config.axle_along_axis")?,
        },
        blade_radius: f("blade_radius")?,
        standoff: f("standoff")?,
        gross_speed: f("gross_speed")?,
        mid_range: f("mid_range")?,
        mid_range_s: f("mid_range_s")?,
        docking_speed: f("docking_speed")?,
        cut_speed: f("cut_speed")?,
        lookahead: f("lookahead")?,
        path_w_max: f("path_w_max")?,
        path_s: f("path_s")?,
        align_w_max: f("align_w_max")?,
        align_s_far: f("align_s_far")?,
        align_s_near: f("align_s_near")?,
        offset_w_max: f("offset_w_max")?,
        offset_s: f("offset_s")?,
        escape_v1: f("escape_v1")?,
        escape_v2: f("escape_v2")?,
        escape_w: f("escape_w")?,
        escape_time: f("escape_time")?,
        contact_force: f("contact_force")?,
        jam_force: f("jam_force")?,
        on_path_tolerance: f("on_path_tolerance")?,
        align_tolerance: f("align_tolerance")?,
        contact_lost_time: f("contact_lost_time")?,
        resume_ticks: r.parse("config.resume_ticks")?,
        avoid_gain: f("avoid_gain")?,
        avoid_s: f("avoid_s")?,
        avoid_r: f("avoid_r")?,
        avoid_max: f("avoid_max")?,
        avoid_nearest: r.parse("config.avoid_nearest")?,
        seed: r.parse("config.seed")?,
        rate: RateConfig {
            max_linear: f("rate.max_linear")?,
            max_angular: f("rate.max_angular")?,
            lambda_max: f("rate.lambda_max")?,
            manipulability_threshold: f("rate.manipulability_threshold")?,
            position_margin: f("rate.position_margin")?,
        },
    })
}

fn write_chain(p: &mut Params, chain: &SerialChain) {
    p.s("chain.joints", chain.joints().len());
    for (i, j) in chain.joints().iter().enumerate() {
        let kind = match j.kind {
            JointKind::Revolute => 0.0,
            JointKind::Prismatic => 1.0,
        };
        p.fs(
            &format!("chain.joint{i}"),
            &[j.a, j.alpha, j.d, j.theta_offset, kind],
        );
    }
    p.pose("chain.base_from_chain0", chain.base_from_chain0());
    p.pose("chain.flange_from_tool", chain.flange_from_tool());
}

fn read_chain(r: &Read<'_>) -> Result<SerialChain, ReplayError> {
    let n: usize = r.parse("chain.joints")?;
    let joints = (0..n.min(64))
        .map(|i| {
            let [a, alpha, d, theta, kind] = r.fs::<5>(&format!("chain.joint{i}"))?;
            Ok(if kind == 0.0 {
                DhJoint::revolute(a, alpha, d, theta)
            } else {
                DhJoint::prismatic(a, alpha, d, theta)
            })
        })
        .collect::<Result<Vec<_>, ReplayError>>()?;
    SerialChain::try_new(
        joints,
        r.pose("chain.base_from_chain0")?,
        r.pose("chain.flange_from_tool")?,
    )
    .map_err(|e| rebuild(r.0, format!("arm chain: {e}")))
}

fn limits_words(limits: &[JointLimits]) -> Vec<u64> {
    let v: Vec<f64> = limits
        .iter()
        .flat_map(|l| {
            [
                l.position.min(),
                l.position.max(),
                l.max_velocity,
                l.max_acceleration,
                l.max_effort,
            ]
        })
        .collect();
    words_of(&v)
}

fn limits_of(run: &RecordedRun, device: &str) -> Result<Vec<JointLimits>, ReplayError> {
    let w = run.describe(device)?;
    if w.len() % 5 != 0 {
        return Err(rebuild(
            run,
            format!("`{device}` limits of {} values", w.len()),
        ));
    }
    w.chunks(5)
        .map(|c| {
            let f = |i: usize| f64::from_bits(c[i]);
            Ok(JointLimits {
                position: Bounds::try_new(f(0), f(1))
                    .map_err(|_| rebuild(run, "joint travel out of order"))?,
                max_velocity: f(2),
                max_acceleration: f(3),
                max_effort: f(4),
            })
        })
        .collect()
}

// ---------------------------------------------------------------------------
// The arm: recording decorator and replay device.
// ---------------------------------------------------------------------------

/// An arm whose calls are recorded (the arm counterpart of
/// [`hotcell_runtime::replay::RecordingForceSensor`]).
#[derive(Debug)]
pub struct RecordingArm<A> {
    inner: A,
    tape: DeviceTape,
}

impl<A: Arm> RecordingArm<A> {
    /// `inner` recorded on `tape` (described by [`describe_arm`]).
    pub const fn new(inner: A, tape: DeviceTape) -> Self {
        Self { inner, tape }
    }
}

/// Records `arm`'s joint limits as its description.
pub fn describe_arm<A: Arm>(tape: &DeviceTape, arm: &A) {
    tape.call(Op::Describe, Ok(()), &limits_words(&arm.joint_limits()));
}

fn joint_words(out: &[JointState]) -> Vec<u64> {
    out.iter()
        .flat_map(|s| {
            [
                s.stamp.as_nanos(),
                s.position.to_bits(),
                s.velocity.to_bits(),
                s.effort.to_bits(),
            ]
        })
        .collect()
}

impl<A: ErrorType> ErrorType for RecordingArm<A> {
    type Error = A::Error;
}

impl<A: Arm> Arm for RecordingArm<A> {
    fn dof(&self) -> usize {
        self.inner.dof()
    }
    fn model(&self) -> &SerialChain {
        self.inner.model()
    }
    fn joint_limits(&self) -> Vec<JointLimits> {
        self.inner.joint_limits()
    }
    fn enable(&mut self) -> Result<(), Self::Error> {
        let r = self.inner.enable();
        self.tape.command(Op::ArmEnable, &[], r)
    }
    fn disable(&mut self) -> Result<(), Self::Error> {
        let r = self.inner.disable();
        self.tape.command(Op::ArmDisable, &[], r)
    }
    fn reset_faults(&mut self) -> Result<(), Self::Error> {
        let r = self.inner.reset_faults();
        self.tape.command(Op::ArmResetFaults, &[], r)
    }
    fn quick_stop(&mut self) -> Result<(), Self::Error> {
        let r = self.inner.quick_stop();
        self.tape.command(Op::ArmQuickStop, &[], r)
    }
    fn joint_states(&mut self, out: &mut [JointState]) -> Result<(), Self::Error> {
        let r = self.inner.joint_states(out);
        let words = joint_words(out);
        self.tape.result(Op::ArmJointStates, r, |()| words)
    }
}

impl<A: ArmVelocity> ArmVelocity for RecordingArm<A> {
    fn command_velocities(&mut self, velocities: &[f64]) -> Result<(), Self::Error> {
        let r = self.inner.command_velocities(velocities);
        self.tape
            .command(Op::ArmCommandVelocities, &words_of(velocities), r)
    }
}

impl<A: ArmPosition> ArmPosition for RecordingArm<A> {
    fn command_positions(&mut self, positions: &[f64]) -> Result<(), Self::Error> {
        let r = self.inner.command_positions(positions);
        self.tape
            .command(Op::ArmCommandPositions, &words_of(positions), r)
    }
}

/// An arm serving a [`Replay`]'s recorded reads and checking its commands.
#[derive(Debug, Clone)]
pub struct ReplayArm {
    replay: Replay,
    device: String,
    chain: SerialChain,
    limits: Vec<JointLimits>,
}

impl ReplayArm {
    /// The replay arm `device` of `run`, of model `chain`.
    ///
    /// # Errors
    /// [`ReplayError`] without the arm's description or when its joint
    /// count is not the chain's.
    pub fn new(
        replay: &Replay,
        run: &RecordedRun,
        device: &str,
        chain: SerialChain,
    ) -> Result<Self, ReplayError> {
        let limits = limits_of(run, device)?;
        if limits.len() != chain.dof() {
            return Err(rebuild(
                run,
                format!("{} joint limits for {} joints", limits.len(), chain.dof()),
            ));
        }
        Ok(Self {
            replay: replay.clone(),
            device: device.to_owned(),
            chain,
            limits,
        })
    }
}

impl ErrorType for ReplayArm {
    type Error = DeviceError;
}

impl Arm for ReplayArm {
    fn dof(&self) -> usize {
        self.limits.len()
    }
    fn model(&self) -> &SerialChain {
        &self.chain
    }
    fn joint_limits(&self) -> Vec<JointLimits> {
        self.limits.clone()
    }
    fn enable(&mut self) -> Result<(), DeviceError> {
        self.replay.command(&self.device, Op::ArmEnable, &[])
    }
    fn disable(&mut self) -> Result<(), DeviceError> {
        self.replay.command(&self.device, Op::ArmDisable, &[])
    }
    fn reset_faults(&mut self) -> Result<(), DeviceError> {
        self.replay.command(&self.device, Op::ArmResetFaults, &[])
    }
    fn quick_stop(&mut self) -> Result<(), DeviceError> {
        self.replay.command(&self.device, Op::ArmQuickStop, &[])
    }
    fn joint_states(&mut self, out: &mut [JointState]) -> Result<(), DeviceError> {
        let w = self.replay.read(&self.device, Op::ArmJointStates)?;
        if w.len() != 4 * out.len() {
            self.replay.bad_record(&self.device, Op::ArmJointStates);
            return Err(DeviceError::new(
                ErrorKind::Other,
                &self.device,
                "the replay diverged",
            ));
        }
        for (s, c) in out.iter_mut().zip(w.chunks(4)) {
            *s = JointState {
                stamp: Timestamp::from_nanos(c[0]),
                position: f64::from_bits(c[1]),
                velocity: f64::from_bits(c[2]),
                effort: f64::from_bits(c[3]),
            };
        }
        Ok(())
    }
}

impl ArmVelocity for ReplayArm {
    fn command_velocities(&mut self, velocities: &[f64]) -> Result<(), DeviceError> {
        self.replay.command(
            &self.device,
            Op::ArmCommandVelocities,
            &words_of(velocities),
        )
    }
}

impl ArmPosition for ReplayArm {
    fn command_positions(&mut self, positions: &[f64]) -> Result<(), DeviceError> {
        self.replay
            .command(&self.device, Op::ArmCommandPositions, &words_of(positions))
    }
}

// ---------------------------------------------------------------------------
// The teleautonomy cut.
// ---------------------------------------------------------------------------

/// Where a cut is recorded: a tape and the run's name
/// ([`crate::teleauto::CutParams::record`]).
#[derive(Debug, Clone, PartialEq)]
pub struct CutRecorder {
    /// The tape.
    pub tape: Tape,
    /// The run's name.
    pub run: String,
}

/// A cut being recorded.
#[derive(Debug)]
pub struct CutTape {
    run: TapeRun,
    arm: DeviceTape,
    force: DeviceTape,
    master: DeviceTape,
}

impl CutRecorder {
    /// Starts the cut's run: the controller's parameters (`config`, the
    /// arm's `chain`, the `pipe` handed to `set_pipe`), the arm's limits
    /// and the wrist sensor's range.
    ///
    /// # Errors
    /// [`TapeError::Name`] for a run name that cannot be a topic part.
    pub fn begin<A: Arm, F: ForceSensor>(
        &self,
        config: &TeleautoConfig,
        chain: &SerialChain,
        pipe: Option<&PipeModel>,
        arm: &A,
        sensor: &F,
    ) -> Result<CutTape, TapeError> {
        let mut p = Params::default();
        p.s("dof", DOF);
        write_teleauto_config(&mut p, config);
        write_chain(&mut p, chain);
        if let Some(m) = pipe {
            let (a, k) = (m.axis_point, m.axis.into_inner());
            p.fs("pipe", &[a.x, a.y, a.z, k.x, k.y, k.z, m.radius]);
        }
        let run = self.tape.run(&self.run, "teleauto", p.0)?;
        let arm_tape = run.device("arm")?;
        describe_arm(&arm_tape, arm);
        let force = run.device("wrist-ft")?;
        let r = sensor.range();
        force.call(
            Op::Describe,
            Ok(()),
            &words_of(&[
                r.force.x, r.force.y, r.force.z, r.torque.x, r.torque.y, r.torque.z,
            ]),
        );
        Ok(CutTape {
            master: run.device("master")?,
            arm: arm_tape,
            force,
            run,
        })
    }
}

impl CutTape {
    /// One recorded tick of `ctl` at `now` (the cell clock).
    ///
    /// # Errors
    /// The controller's.
    pub fn tick<A, F>(
        &self,
        ctl: &mut TeleautoController<DOF>,
        arm: &mut A,
        sensor: &mut F,
        master: &Vector6<f64>,
        now: Timestamp,
    ) -> Result<TickReport<DOF>, TeleautoError>
    where
        A: ArmVelocity,
        A::Error: Send + Sync + 'static,
        F: ForceSensor,
        F::Error: Send + Sync + 'static,
    {
        self.run.tick(now);
        let m = self.run.input(&self.master, (*master).into());
        let mut arm = RecordingArm::new(arm, self.arm.clone());
        let mut sensor = RecordingForceSensor::new(sensor, self.force.clone());
        let r = ctl.tick(&mut arm, &mut sensor, &Vector6::from(m));
        self.outcome(r.as_ref().map(|_| ()).map_err(TeleautoError::kind));
        r
    }

    fn outcome(&self, r: Result<(), ErrorKind>) {
        // Never fails: "controller" is a valid device name.
        let _ = self.run.outcome(r);
    }
}

/// One run's replay figures.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunSummary {
    /// The run.
    pub run: String,
    /// Its kind.
    pub kind: String,
    /// Ticks replayed.
    pub ticks: usize,
    /// Commands compared bit for bit.
    pub commands: u64,
}

/// What a replay found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ReplayOutcome {
    /// Every command of every run reproduced.
    Same(Vec<RunSummary>),
    /// The first difference (the runs before it reproduced).
    Diverged {
        /// The runs that reproduced.
        before: Vec<RunSummary>,
        /// Where.
        divergence: Divergence,
    },
}

fn replay_teleauto(run: &RecordedRun) -> Result<Result<RunSummary, Divergence>, ReplayError> {
    let r = Read(run);
    let dof: usize = r.parse("dof")?;
    if dof != DOF {
        return Err(rebuild(
            run,
            format!("{dof} joints (this build replays {DOF})"),
        ));
    }
    let config = read_teleauto_config(&r)?;
    let chain = read_chain(&r)?;
    let replay = Replay::new(run);
    let mut arm = ReplayArm::new(&replay, run, "arm", chain.clone())?;
    let mut sensor = replay.force_sensor(run, "wrist-ft")?;
    let mut ctl = TeleautoController::<DOF>::try_new(config, &chain, &arm.joint_limits())
        .map_err(|e| rebuild(run, format!("controller: {e}")))?;
    if run.params.contains_key("pipe") {
        let [x, y, z, i, j, k, radius] = r.fs::<7>("pipe")?;
        let pipe = PipeModel {
            axis_point: Vector3::new(x, y, z),
            axis: Unit::new_unchecked(Vector3::new(i, j, k)),
            radius,
        };
        ctl.set_pipe(&pipe)
            .map_err(|e| rebuild(run, format!("pipe: {e}")))?;
    }
    for (tick, _) in &run.ticks {
        replay.begin_tick(*tick);
        let master: [f64; 6] = replay.input("master");
        let res = ctl.tick(&mut arm, &mut sensor, &Vector6::from(master));
        if let Err(d) = replay.outcome(res.map(|_| ()).map_err(|e| e.kind())) {
            return Ok(Err(d));
        }
    }
    Ok(Ok(RunSummary {
        run: run.name.clone(),
        kind: run.kind.clone(),
        ticks: run.ticks.len(),
        commands: replay.compared(),
    }))
}

// ---------------------------------------------------------------------------
// The cobot (free or guided) and the cobot teleoperating the arm.
// ---------------------------------------------------------------------------

/// A run's guidance as owned values: what the tape records of a guided
/// run and what `hotcell replay` rebuilds (the sphere and its rotation
/// lock, or the saw's tunnel and cones, and the guidance tuning).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordedGuidance {
    /// The surface: a sphere with the rotation locked.
    pub sphere: Option<Stacked<Sphere, RotationLock>>,
    /// The fixture: the saw's tunnel and cones.
    pub saw: Option<SawApproachFixture>,
    /// The tuning.
    pub config: GuidanceConfig,
}

impl RecordedGuidance {
    /// Calls `f` with the [`Guidance`] borrowing these values.
    pub fn with<R>(&self, f: impl FnOnce(&Guidance<'_>) -> R) -> R {
        let one: [&dyn Fixture; 1];
        let fixtures: &[&dyn Fixture] = match &self.saw {
            Some(s) => {
                one = [s];
                &one
            }
            None => &[],
        };
        f(&Guidance {
            surface: self
                .sphere
                .as_ref()
                .map(|s| s as &dyn hotcell_controllers::cobot::surface::VirtualSurface),
            fixtures,
            config: self.config,
        })
    }
}

/// `f` with the guidance of `g` (`None`: free mode).
fn with_guidance<R>(g: Option<&RecordedGuidance>, f: impl FnOnce(Option<&Guidance<'_>>) -> R) -> R {
    match g {
        Some(g) => g.with(|g| f(Some(g))),
        None => f(None),
    }
}

fn point(p: &Point3<f64>) -> [f64; 3] {
    [p.x, p.y, p.z]
}

fn quat(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let c = q.quaternion().coords; // i j k w
    [c[0], c[1], c[2], c[3]]
}

fn quat_of(c: &[f64]) -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(c[3], c[0], c[1], c[2]))
}

fn write_cone(p: &mut Params, key: &str, c: &AlignmentCone) {
    let AlignmentCone {
        q_s,
        q_f,
        alpha,
        tool_axis,
        convention,
    } = *c;
    let mut v = Vec::with_capacity(13);
    v.extend(quat(&q_s));
    v.extend(quat(&q_f));
    v.push(alpha);
    v.extend([tool_axis.x, tool_axis.y, tool_axis.z]);
    v.push(match convention {
        SlerpConvention::Paper => 0.0,
        SlerpConvention::HalfAngle => 1.0,
    });
    p.fs(key, &v);
}

fn read_cone(r: &Read<'_>, key: &str) -> Result<AlignmentCone, ReplayError> {
    let v = r.fs::<13>(key)?;
    Ok(AlignmentCone {
        q_s: quat_of(&v[0..4]),
        q_f: quat_of(&v[4..8]),
        alpha: v[8],
        tool_axis: Unit::new_unchecked(Vector3::new(v[9], v[10], v[11])),
        convention: if v[12] == 0.0 {
            SlerpConvention::Paper
        } else {
            SlerpConvention::HalfAngle
        },
    })
}

fn write_guidance(p: &mut Params, g: Option<&RecordedGuidance>) {
    let Some(g) = g else {
        p.s("guidance", "none");
        return;
    };
    p.s("guidance", "guided");
    let GuidanceConfig {
        metric,
        drift_gain,
        max_correction_speed,
        fixture_gain,
        max_recovery_speed,
        wall_margin,
    } = g.config;
    p.fs(
        "guidance.config",
        &[
            metric.characteristic_length(),
            drift_gain,
            max_correction_speed,
            fixture_gain,
            max_recovery_speed,
            wall_margin,
        ],
    );
    if let Some(Stacked(s, l)) = &g.sphere {
        let mut v = point(&s.centre).to_vec();
        v.push(s.radius);
        v.extend(point(&s.tool_point));
        p.fs("guidance.sphere", &v);
        p.fs("guidance.lock", &quat(&l.rotation));
    }
    if let Some(f) = &g.saw {
        let t = &f.tunnel;
        let mut v = point(&t.p_s).to_vec();
        v.extend(point(&t.p_f));
        v.extend([t.eps_s, t.eps_f]);
        v.extend(point(&t.tool_point));
        p.fs("guidance.tunnel", &v);
        write_cone(p, "guidance.cone", &f.cone);
        write_cone(p, "guidance.axle", &f.axle);
    }
}

fn read_guidance(r: &Read<'_>) -> Result<Option<RecordedGuidance>, ReplayError> {
    match r.text("guidance")? {
        "none" => return Ok(None),
        "guided" => {}
        g => return Err(rebuild(r.0, format!("guidance `{g}`"))),
    }
    let [
        l,
        drift_gain,
        max_correction_speed,
        fixture_gain,
        max_recovery_speed,
        wall_margin,
    ] = r.fs::<6>("guidance.config")?;
    let config = GuidanceConfig {
        metric: TaskMetric::new(l).map_err(|e| rebuild(r.0, format!("guidance metric: {e}")))?,
        drift_gain,
        max_correction_speed,
        fixture_gain,
        max_recovery_speed,
        wall_margin,
    };
    let has = |k: &str| r.0.params.contains_key(k);
    let sphere = if has("guidance.sphere") {
        let v = r.fs::<7>("guidance.sphere")?;
        let q = r.fs::<4>("guidance.lock")?;
        Some(Stacked(
            Sphere {
                centre: Point3::new(v[0], v[1], v[2]),
                radius: v[3],
                tool_point: Point3::new(v[4], v[5], v[6]),
            },
            RotationLock {
                rotation: quat_of(&q),
            },
        ))
    } else {
        None
    };
    let saw = if has("guidance.tunnel") {
        let v = r.fs::<11>("guidance.tunnel")?;
        Some(SawApproachFixture {
            tunnel: VirtualTunnel {
                p_s: Point3::new(v[0], v[1], v[2]),
                p_f: Point3::new(v[3], v[4], v[5]),
                eps_s: v[6],
                eps_f: v[7],
                tool_point: Point3::new(v[8], v[9], v[10]),
            },
            cone: read_cone(r, "guidance.cone")?,
            axle: read_cone(r, "guidance.axle")?,
        })
    } else {
        None
    };
    Ok(Some(RecordedGuidance {
        sphere,
        saw,
        config,
    }))
}

fn write_rate(p: &mut Params, key: &str, c: &RateConfig) {
    let RateConfig {
        max_linear,
        max_angular,
        lambda_max,
        manipulability_threshold,
        position_margin,
    } = *c;
    p.fs(
        key,
        &[
            max_linear,
            max_angular,
            lambda_max,
            manipulability_threshold,
            position_margin,
        ],
    );
}

fn read_rate(r: &Read<'_>, key: &str) -> Result<RateConfig, ReplayError> {
    let [
        max_linear,
        max_angular,
        lambda_max,
        manipulability_threshold,
        position_margin,
    ] = r.fs::<5>(key)?;
    Ok(RateConfig {
        max_linear,
        max_angular,
        lambda_max,
        manipulability_threshold,
        position_margin,
    })
}

fn write_teleop(p: &mut Params, c: &TeleopConfig, anchor: &Anchor) {
    let TeleopConfig {
        map,
        rate,
        position_gain,
    } = *c;
    p.f("teleop.k_v", map.k_v());
    p.f("teleop.k_omega", map.k_omega());
    p.pose("teleop.arm_base_from_cobot", map.arm_base_from_cobot());
    write_rate(p, "teleop.rate", &rate);
    p.f("teleop.position_gain", position_gain);
    p.pose("teleop.anchor.cobot", &anchor.cobot);
    p.pose("teleop.anchor.arm", &anchor.arm);
}

fn read_teleop(r: &Read<'_>) -> Result<(TeleopConfig, Anchor), ReplayError> {
    let map = TeleopMap::try_new(
        r.f("teleop.k_v")?,
        r.f("teleop.k_omega")?,
        r.pose("teleop.arm_base_from_cobot")?,
    )
    .map_err(|e| rebuild(r.0, format!("teleop map: {e}")))?;
    Ok((
        TeleopConfig {
            map,
            rate: read_rate(r, "teleop.rate")?,
            position_gain: r.f("teleop.position_gain")?,
        },
        Anchor {
            cobot: r.pose("teleop.anchor.cobot")?,
            arm: r.pose("teleop.anchor.arm")?,
        },
    ))
}

/// Where a cobot rig is recorded ([`crate::telecollab::CobotRig::record`]):
/// its run, its devices (and the teleoperated arm's), and whether the run
/// is guided.
#[derive(Debug, Clone)]
pub struct CobotTape {
    run: TapeRun,
    wheels: [DeviceTape; LEG_COUNT],
    cylinder: DeviceTape,
    sensor: DeviceTape,
    arm: Option<DeviceTape>,
    guided: bool,
}

/// The wheels' device names on the tape.
pub const WHEEL_DEVICES: [&str; LEG_COUNT] =
    ["wheel0", "wheel1", "wheel2", "wheel3", "wheel4", "wheel5"];

/// The arm teleoperated by a recorded `teleop` run: its controller's
/// configuration, the anchor it was set, the arm's model and the arm.
#[derive(Debug, Clone, Copy)]
pub struct TeleopArm<'a, A> {
    /// The teleoperation loop's configuration.
    pub config: &'a TeleopConfig,
    /// The anchor handed to `set_anchor`.
    pub anchor: &'a Anchor,
    /// The arm's model.
    pub chain: &'a SerialChain,
    /// The arm (its limits are recorded).
    pub arm: &'a A,
}

impl CobotTape {
    /// Starts run `name` of a cobot controller built by
    /// [`crate::telecollab::cobot_controller`] from the cell config `text`
    /// (file name `file`) with seed `seed`, ticked every `dt`, guided by
    /// `guidance` (`None`: free mode); describes the devices.
    ///
    /// # Errors
    /// [`TapeError::Name`] for a name that cannot be a topic part.
    #[allow(clippy::too_many_arguments)]
    pub fn begin<W, C, F>(
        tape: &Tape,
        name: &str,
        config: (&str, &str, u64),
        dt: Duration,
        guidance: Option<&RecordedGuidance>,
        wheels: &[W; LEG_COUNT],
        cylinder: &C,
        sensor: &F,
    ) -> Result<Self, TapeError>
    where
        W: hotcell_hal::wheel::SteeredWheel,
        C: hotcell_hal::cylinder::PowerCylinder,
        F: ForceSensor,
    {
        Self::begin_kind(
            tape,
            name,
            "cobot",
            Params::default(),
            config,
            dt,
            guidance,
            wheels,
            cylinder,
            sensor,
        )
    }

    /// As [`Self::begin`], of a run (kind `teleop`) in which the cobot
    /// teleoperates `teleop`'s arm through a
    /// [`hotcell_controllers::cobot::teleop::TeleopController`].
    ///
    /// # Errors
    /// As [`Self::begin`].
    #[allow(clippy::too_many_arguments)]
    pub fn begin_teleop<W, C, F, A>(
        tape: &Tape,
        name: &str,
        config: (&str, &str, u64),
        dt: Duration,
        guidance: Option<&RecordedGuidance>,
        teleop: TeleopArm<'_, A>,
        wheels: &[W; LEG_COUNT],
        cylinder: &C,
        sensor: &F,
    ) -> Result<Self, TapeError>
    where
        W: hotcell_hal::wheel::SteeredWheel,
        C: hotcell_hal::cylinder::PowerCylinder,
        F: ForceSensor,
        A: Arm,
    {
        let mut p = Params::default();
        p.s("dof", teleop.chain.dof());
        write_teleop(&mut p, teleop.config, teleop.anchor);
        write_chain(&mut p, teleop.chain);
        let mut s = Self::begin_kind(
            tape, name, "teleop", p, config, dt, guidance, wheels, cylinder, sensor,
        )?;
        let d = s.run.device("arm")?;
        describe_arm(&d, teleop.arm);
        s.arm = Some(d);
        Ok(s)
    }

    #[allow(clippy::too_many_arguments)]
    fn begin_kind<W, C, F>(
        tape: &Tape,
        name: &str,
        kind: &str,
        mut p: Params,
        config: (&str, &str, u64),
        dt: Duration,
        guidance: Option<&RecordedGuidance>,
        wheels: &[W; LEG_COUNT],
        cylinder: &C,
        sensor: &F,
    ) -> Result<Self, TapeError>
    where
        W: hotcell_hal::wheel::SteeredWheel,
        C: hotcell_hal::cylinder::PowerCylinder,
        F: ForceSensor,
    {
        p.s("cobot.config_text", config.0);
        p.s("cobot.config_file", config.1);
        p.s("cobot.seed", config.2);
        p.s("dt_ns", dt.as_nanos());
        write_guidance(&mut p, guidance);
        let run = tape.run(name, kind, p.0)?;
        let mut devs = Vec::with_capacity(LEG_COUNT);
        for (w, n) in wheels.iter().zip(WHEEL_DEVICES) {
            let d = run.device(n)?;
            let l = w.limits();
            d.call(
                Op::Describe,
                Ok(()),
                &words_of(&[l.angle.min(), l.angle.max(), l.max_rate]),
            );
            devs.push(d);
        }
        let wheels: [DeviceTape; LEG_COUNT] = devs
            .try_into()
            .map_err(|_| TapeError::Name("wheels".to_owned()))?;
        let cyl = run.device("cylinder")?;
        let l = cylinder.limits();
        cyl.call(
            Op::Describe,
            Ok(()),
            &words_of(&[l.max_velocity, l.max_acceleration]),
        );
        let sens = run.device("handle-ft")?;
        let r = sensor.range();
        sens.call(
            Op::Describe,
            Ok(()),
            &words_of(&[
                r.force.x, r.force.y, r.force.z, r.torque.x, r.torque.y, r.torque.z,
            ]),
        );
        Ok(Self {
            run,
            wheels,
            cylinder: cyl,
            sensor: sens,
            arm: None,
            guided: guidance.is_some(),
        })
    }

    /// Whether the run was recorded guided (a tick with the other mode
    /// ends the recording: [`crate::telecollab::CobotRig::tick`]).
    #[must_use]
    pub const fn guided(&self) -> bool {
        self.guided
    }

    fn taped<'a, W>(
        &self,
        wheels: &'a mut [W; LEG_COUNT],
    ) -> [RecordingWheel<&'a mut W>; LEG_COUNT] {
        let mut i = 0;
        wheels.each_mut().map(|w| {
            let t = self.wheels[i % LEG_COUNT].clone();
            i += 1;
            RecordingWheel::new(w, t)
        })
    }

    /// One recorded tick of `ctl` at `now`, guided by `guidance` or free.
    ///
    /// # Errors
    /// The controller's.
    #[allow(clippy::too_many_arguments)]
    pub fn tick<W, C, F>(
        &self,
        ctl: &mut CobotController,
        wheels: &mut [W; LEG_COUNT],
        cylinder: &mut C,
        sensor: &mut F,
        dt: Duration,
        guidance: Option<&Guidance<'_>>,
        now: Timestamp,
    ) -> Result<hotcell_controllers::cobot::TickReport, CobotError>
    where
        W: hotcell_hal::wheel::SteeredWheel,
        C: hotcell_hal::cylinder::PowerCylinder,
        F: ForceSensor,
        W::Error: Send + Sync + 'static,
        C::Error: Send + Sync + 'static,
        F::Error: Send + Sync + 'static,
    {
        self.run.tick(now);
        let mut taped = self.taped(wheels);
        let mut cyl = RecordingCylinder::new(cylinder, self.cylinder.clone());
        let mut sens = RecordingForceSensor::new(sensor, self.sensor.clone());
        let r = match guidance {
            Some(g) => ctl.tick_guided(&mut taped, &mut cyl, &mut sens, dt, g),
            None => ctl.tick(&mut taped, &mut cyl, &mut sens, dt),
        };
        let _ = self
            .run
            .outcome(r.as_ref().map(|_| ()).map_err(CobotError::kind));
        r
    }

    /// One recorded teleoperation tick of `teleop` (the cobot `ctl`
    /// driving `arm`) at `now`, guided by `guidance` or free.
    ///
    /// # Errors
    /// The controller's; [`TeleopError::InvalidParameter`] when the run was
    /// not begun with [`Self::begin_teleop`].
    #[allow(clippy::too_many_arguments)]
    pub fn tick_teleop<W, C, F, A, const N: usize>(
        &self,
        teleop: &mut TeleopController<N>,
        ctl: &mut CobotController,
        wheels: &mut [W; LEG_COUNT],
        cylinder: &mut C,
        sensor: &mut F,
        arm: &mut A,
        dt: Duration,
        guidance: Option<&Guidance<'_>>,
        now: Timestamp,
    ) -> Result<TeleopReport<N>, TeleopError>
    where
        W: hotcell_hal::wheel::SteeredWheel,
        C: hotcell_hal::cylinder::PowerCylinder,
        F: ForceSensor,
        A: ArmVelocity,
        W::Error: Send + Sync + 'static,
        C::Error: Send + Sync + 'static,
        F::Error: Send + Sync + 'static,
        A::Error: Send + Sync + 'static,
    {
        let Some(arm_tape) = &self.arm else {
            return Err(TeleopError::InvalidParameter {
                what: "recording",
                reason: "not a teleoperation run",
            });
        };
        self.run.tick(now);
        let mut taped = self.taped(wheels);
        let mut cyl = RecordingCylinder::new(cylinder, self.cylinder.clone());
        let mut sens = RecordingForceSensor::new(sensor, self.sensor.clone());
        let mut arm = RecordingArm::new(arm, arm_tape.clone());
        let r = teleop.tick(ctl, &mut taped, &mut cyl, &mut sens, &mut arm, dt, guidance);
        let _ = self
            .run
            .outcome(r.as_ref().map(|_| ()).map_err(TeleopError::kind));
        r
    }
}

/// The cobot controller of a `cobot` or `teleop` run, its replay devices
/// and its guidance.
struct CobotReplay {
    ctl: CobotController,
    replay: Replay,
    wheels: [ReplayWheel; LEG_COUNT],
    cylinder: ReplayCylinder,
    sensor: ReplayForceSensor,
    guidance: Option<RecordedGuidance>,
    dt: Duration,
}

fn cobot_replay(run: &RecordedRun) -> Result<CobotReplay, ReplayError> {
    let r = Read(run);
    let text = r.text("cobot.config_text")?;
    let file = r.text("cobot.config_file")?;
    let mut config =
        crate::config::parse(text, file).map_err(|e| rebuild(run, format!("cell config: {e}")))?;
    config.cell.get_mut().seed = r.parse("cobot.seed")?;
    let dt = Duration::from_nanos(r.parse("dt_ns")?);
    let (cfg, home) = crate::telecollab::cobot_controller(&config)
        .map_err(|e| rebuild(run, format!("cobot controller: {e}")))?;
    let ctl = CobotController::new(cfg, home)
        .map_err(|e| rebuild(run, format!("cobot controller: {e}")))?;
    let replay = Replay::new(run);
    let mut wheels = Vec::with_capacity(LEG_COUNT);
    for n in WHEEL_DEVICES {
        wheels.push(replay.wheel(run, n)?);
    }
    let wheels: [_; LEG_COUNT] = wheels.try_into().map_err(|_| rebuild(run, "six wheels"))?;
    Ok(CobotReplay {
        ctl,
        wheels,
        cylinder: replay.cylinder(run, "cylinder")?,
        sensor: replay.force_sensor(run, "handle-ft")?,
        guidance: read_guidance(&r)?,
        dt,
        replay,
    })
}

fn replay_cobot(run: &RecordedRun) -> Result<Result<RunSummary, Divergence>, ReplayError> {
    let mut c = cobot_replay(run)?;
    let replay = c.replay.clone();
    let guidance = c.guidance;
    let diverged = with_guidance(guidance.as_ref(), |g| {
        for (tick, _) in &run.ticks {
            replay.begin_tick(*tick);
            let res = match g {
                Some(g) => {
                    c.ctl
                        .tick_guided(&mut c.wheels, &mut c.cylinder, &mut c.sensor, c.dt, g)
                }
                None => c
                    .ctl
                    .tick(&mut c.wheels, &mut c.cylinder, &mut c.sensor, c.dt),
            };
            if let Err(d) = replay.outcome(res.map(|_| ()).map_err(|e| e.kind())) {
                return Some(d);
            }
        }
        None
    });
    Ok(match diverged {
        Some(d) => Err(d),
        None => Ok(RunSummary {
            run: run.name.clone(),
            kind: run.kind.clone(),
            ticks: run.ticks.len(),
            commands: replay.compared(),
        }),
    })
}

/// The arm's joints a `teleop` run replays.
pub const TELEOP_DOF: usize = 6;

fn replay_teleop(run: &RecordedRun) -> Result<Result<RunSummary, Divergence>, ReplayError> {
    let r = Read(run);
    let dof: usize = r.parse("dof")?;
    if dof != TELEOP_DOF {
        return Err(rebuild(
            run,
            format!("{dof} joints (this build replays {TELEOP_DOF})"),
        ));
    }
    let (config, anchor) = read_teleop(&r)?;
    let chain = read_chain(&r)?;
    let mut c = cobot_replay(run)?;
    let replay = c.replay.clone();
    let mut arm = ReplayArm::new(&replay, run, "arm", chain.clone())?;
    let mut teleop = TeleopController::<TELEOP_DOF>::try_new(config, &chain, &arm.joint_limits())
        .map_err(|e| rebuild(run, format!("teleop controller: {e}")))?;
    teleop.set_anchor(anchor);
    let guidance = c.guidance;
    let diverged = with_guidance(guidance.as_ref(), |g| {
        for (tick, _) in &run.ticks {
            replay.begin_tick(*tick);
            let res = teleop.tick(
                &mut c.ctl,
                &mut c.wheels,
                &mut c.cylinder,
                &mut c.sensor,
                &mut arm,
                c.dt,
                g,
            );
            if let Err(d) = replay.outcome(res.map(|_| ()).map_err(|e| e.kind())) {
                return Some(d);
            }
        }
        None
    });
    Ok(match diverged {
        Some(d) => Err(d),
        None => Ok(RunSummary {
            run: run.name.clone(),
            kind: run.kind.clone(),
            ticks: run.ticks.len(),
            commands: replay.compared(),
        }),
    })
}

/// Replays every run of `tape`, in recording order, up to the first
/// divergence.
///
/// # Errors
/// [`ReplayError`] when a run's controller cannot be rebuilt, or an
/// unknown run kind.
pub fn replay_tape(tape: &RecordedTape) -> Result<ReplayOutcome, ReplayError> {
    if tape.runs.is_empty() {
        return Err(ReplayError::Empty);
    }
    let mut done = Vec::with_capacity(tape.runs.len());
    for run in &tape.runs {
        let r = match run.kind.as_str() {
            "teleauto" => replay_teleauto(run)?,
            "cobot" => replay_cobot(run)?,
            "teleop" => replay_teleop(run)?,
            k => return Err(rebuild(run, format!("unknown controller kind `{k}`"))),
        };
        match r {
            Ok(s) => done.push(s),
            Err(divergence) => {
                return Ok(ReplayOutcome::Diverged {
                    before: done,
                    divergence,
                });
            }
        }
    }
    Ok(ReplayOutcome::Same(done))
}

/// `hotcell replay FILE`: reads the recording and replays it.
///
/// # Errors
/// [`ReplayError::Tape`] for an unreadable, corrupt or truncated file; as
/// [`replay_tape`].
pub fn replay_file(path: impl AsRef<Path>) -> Result<ReplayOutcome, ReplayError> {
    replay_tape(&RecordedTape::read(path)?)
}

// ---------------------------------------------------------------------------
// `hotcell demo --record`.
// ---------------------------------------------------------------------------

/// The demo's recording: the tape and the cell config it was run on.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoRecord {
    /// The tape.
    pub tape: Tape,
    /// The cell config's text.
    pub config_text: String,
    /// The cell config's file name.
    pub config_file: String,
}

impl DemoRecord {
    /// A recording into `path` (none without one) of the demo on the
    /// config read from `config_path`.
    ///
    /// # Errors
    /// [`TapeError::Record`] when the config cannot be read or the file
    /// cannot be created.
    pub fn start(path: Option<&Path>, config_path: &Path) -> Result<Option<Self>, TapeError> {
        let Some(path) = path else {
            return Ok(None);
        };
        let config_text = std::fs::read_to_string(config_path).map_err(|source| {
            TapeError::Record(hotcell_runtime::record::RecordError::Io {
                path: config_path.to_owned(),
                source,
            })
        })?;
        let tape = Tape::create(path)?;
        Ok(Some(Self {
            tape,
            config_text,
            config_file: config_path.display().to_string(),
        }))
    }

    /// The recorder of the cut named `run`.
    #[must_use]
    pub fn cut(&self, run: &str) -> CutRecorder {
        CutRecorder {
            tape: self.tape.clone(),
            run: run.to_owned(),
        }
    }
}

/// Records `rig`'s controller as run `name` when the demo records (from
/// the experiment's first tick, with its guidance:
/// [`crate::telecollab::CobotRig::record`]).
///
/// # Errors
/// [`crate::telecollab::TelecollabError::Invalid`] for a bad run name.
pub fn record_rig(
    record: Option<&DemoRecord>,
    rig: &mut crate::telecollab::CobotRig,
    name: &str,
    config: &crate::config::CellConfig,
) -> Result<(), crate::telecollab::TelecollabError> {
    let Some(r) = record else {
        return Ok(());
    };
    rig.record(
        &r.tape,
        name,
        (&r.config_text, &r.config_file, config.seed()),
    )
    .map_err(|e| crate::telecollab::TelecollabError::Invalid {
        what: "recording",
        reason: e.to_string(),
    })
}

/// Records `rig`'s teleoperation (the cobot and arm controllers) as run
/// `name` when the demo records
/// ([`crate::telecollab::TeleopRig::record`]).
///
/// # Errors
/// [`crate::telecollab::TelecollabError::Invalid`] for a bad run name.
pub fn record_teleop_rig(
    record: Option<&DemoRecord>,
    rig: &mut crate::telecollab::TeleopRig,
    name: &str,
    config: &crate::config::CellConfig,
) -> Result<(), crate::telecollab::TelecollabError> {
    let Some(r) = record else {
        return Ok(());
    };
    rig.record(
        &r.tape,
        name,
        (&r.config_text, &r.config_file, config.seed()),
    )
    .map_err(|e| crate::telecollab::TelecollabError::Invalid {
        what: "recording",
        reason: e.to_string(),
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn run_of(p: Params) -> RecordedRun {
        RecordedRun {
            name: "r".to_owned(),
            kind: "teleauto".to_owned(),
            params: p.0,
            ticks: Vec::new(),
            devices: BTreeMap::new(),
        }
    }

    #[test]
    fn parameters_round_trip_bit_for_bit() {
        let mut c = TeleautoConfig {
            mode: Mode::Manual,
            k_v: 0.1 + 0.2,
            standoff: -0.0,
            lookahead: 1e-300,
            seed: u64::MAX,
            resume_ticks: 7,
            ..TeleautoConfig::default()
        };
        c.cut.start_direction = Vector3::new(f64::MIN_POSITIVE, -1.0 / 3.0, 2.0f64.sqrt());
        c.cut.axle_along_axis = false;
        c.rate.position_margin = core::f64::consts::PI;
        let chain = SerialChain::try_new(
            vec![
                DhJoint::revolute(0.1 + 0.2, -core::f64::consts::FRAC_PI_2, 0.3, 1e-17),
                DhJoint::prismatic(0.0, 0.0, -0.0, 0.7),
            ],
            Isometry3::from_parts(
                Translation3::new(1.0 / 3.0, 0.0, -2.5),
                UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
            ),
            Isometry3::translation(0.0, 0.0, 0.123_456_789),
        )
        .unwrap();
        let mut p = Params::default();
        write_teleauto_config(&mut p, &c);
        write_chain(&mut p, &chain);
        let run = run_of(p);
        let back = read_teleauto_config(&Read(&run)).unwrap();
        assert_eq!(back, c);
        assert_eq!(back.standoff.to_bits(), (-0.0f64).to_bits());
        assert_eq!(back.k_v.to_bits(), (0.1f64 + 0.2).to_bits());
        let ch = read_chain(&Read(&run)).unwrap();
        assert_eq!(ch, chain);
        assert_eq!(
            ch.base_from_chain0().rotation.coords.map(f64::to_bits),
            chain.base_from_chain0().rotation.coords.map(f64::to_bits)
        );
        // A missing or unreadable parameter is a typed error naming it.
        let mut bad = run.clone();
        bad.params.insert("config.dt".to_owned(), "fast".to_owned());
        let e = read_teleauto_config(&Read(&bad)).unwrap_err();
        assert!(e.to_string().contains("config.dt"), "{e}");
        bad.params.remove("config.dt");
        let e = read_teleauto_config(&Read(&bad)).unwrap_err();
        assert!(e.to_string().contains("config.dt"), "{e}");
    }

    #[test]
    fn guidance_and_teleop_parameters_round_trip_bit_for_bit() {
        let q = UnitQuaternion::from_euler_angles(0.1 + 0.2, -1.0 / 3.0, 1e-17);
        let cone = AlignmentCone {
            q_s: q,
            q_f: UnitQuaternion::from_euler_angles(0.7, 0.0, -0.0),
            alpha: 5f64.to_radians(),
            tool_axis: Unit::new_normalize(Vector3::new(0.1, -0.2, 0.97)),
            convention: SlerpConvention::Paper,
        };
        let g = RecordedGuidance {
            sphere: Some(Stacked(
                Sphere {
                    centre: Point3::new(1.0 / 3.0, -0.0, 0.085),
                    radius: 0.085,
                    tool_point: Point3::new(0.0, 0.0, f64::MIN_POSITIVE),
                },
                RotationLock { rotation: q },
            )),
            saw: Some(SawApproachFixture {
                tunnel: VirtualTunnel {
                    p_s: Point3::new(0.1, 0.2, 0.3),
                    p_f: Point3::new(0.1 + 0.2, -0.06, 1e-300),
                    eps_s: 0.02,
                    eps_f: 0.001,
                    tool_point: Point3::origin(),
                },
                cone,
                axle: AlignmentCone {
                    tool_axis: Vector3::y_axis(),
                    convention: SlerpConvention::HalfAngle,
                    ..cone
                },
            }),
            config: GuidanceConfig {
                metric: TaskMetric::new(0.123_456_789).unwrap(),
                wall_margin: 1e-4,
                ..GuidanceConfig::default()
            },
        };
        let teleop = TeleopConfig {
            map: TeleopMap::try_new(
                7.5,
                1.0 + f64::EPSILON,
                Isometry3::from_parts(Translation3::new(-1.5, 0.25, 0.0), q),
            )
            .unwrap(),
            rate: RateConfig {
                max_linear: 0.6,
                ..RateConfig::default()
            },
            position_gain: 10.0,
        };
        let anchor = Anchor {
            cobot: Isometry3::translation(0.0, 0.0, 0.3),
            arm: Isometry3::from_parts(Translation3::new(0.5, -0.0, 0.7), q.inverse()),
        };
        let mut p = Params::default();
        write_guidance(&mut p, Some(&g));
        write_teleop(&mut p, &teleop, &anchor);
        let run = run_of(p);
        let back = read_guidance(&Read(&run)).unwrap().unwrap();
        assert_eq!(back, g);
        let saw = back.saw.unwrap();
        assert_eq!(
            saw.cone.q_s.coords.map(f64::to_bits),
            cone.q_s.coords.map(f64::to_bits)
        );
        assert_eq!(saw.tunnel.p_f.z.to_bits(), 1e-300f64.to_bits());
        let (t, a) = read_teleop(&Read(&run)).unwrap();
        assert_eq!((t, a), (teleop, anchor));
        // Free mode, and a guidance that is neither.
        let mut p = Params::default();
        write_guidance(&mut p, None);
        let mut run = run_of(p);
        assert_eq!(read_guidance(&Read(&run)).unwrap(), None);
        run.params.insert("guidance".to_owned(), "maybe".to_owned());
        let e = read_guidance(&Read(&run)).unwrap_err();
        assert!(e.to_string().contains("maybe"), "{e}");
        // A guided run without its tuning is refused, naming it.
        run.params
            .insert("guidance".to_owned(), "guided".to_owned());
        let e = read_guidance(&Read(&run)).unwrap_err();
        assert!(e.to_string().contains("guidance.config"), "{e}");
    }

    #[test]
    fn an_empty_tape_is_refused() {
        let e = replay_tape(&RecordedTape::default()).unwrap_err();
        assert!(matches!(e, ReplayError::Empty));
        let mut run = run_of(Params::default());
        run.kind = "unknown".to_owned();
        let e = replay_tape(&RecordedTape { runs: vec![run] }).unwrap_err();
        assert!(e.to_string().contains("unknown"), "{e}");
    }
}
