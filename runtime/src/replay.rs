//! Recording a controller at the HAL boundary, and replaying it.
//!
//! A controller sees its devices only through the HAL traits, so what it
//! does is a function of what those calls returned. The recording
//! decorators ([`RecordingForceSensor`], [`RecordingWheel`],
//! [`RecordingCylinder`]; the arm's is `hotcell::replay`, as the arm's model
//! type is `hotcell-kinematics`') wrap the devices a controller is handed
//! and write every call it made into a [`Tape`]: every value it read
//! (samples, states, errors as error-kind codes), every command it wrote
//! (the exact f64 bits) with the result it got, and inputs that are not
//! devices ([`TapeRun::input`], e.g. the operator's master command), with
//! the tick boundaries ([`TapeRun::tick`]) and a metadata record of the
//! parameters needed to rebuild the controller ([`Tape::run`]).
//!
//! The replay devices ([`ReplayForceSensor`], [`ReplayWheel`],
//! [`ReplayCylinder`]) implement the same traits on a [`Replay`] of one
//! recorded run: each call must be the next recorded call of that device in
//! that tick; a read returns the recorded value or error kind, a command is
//! compared bit for bit with the recorded one (`f64::to_bits`) and gets the
//! recorded result. The first difference is latched as a [`Divergence`]
//! (run, tick, device, recorded vs replayed); from then on every call
//! fails, so a diverged controller stops quickly.
//!
//! # Format
//!
//! The tape is ordinary MCAP written by [`Recorder`]. Per run `R` (a name
//! of `[A-Za-z0-9._-]`) and device `D`:
//!
//! - topic `hotcell/tape/R/D`, schema [`CALL_TYPE`] (message encoding
//!   [`CALL_ENCODING`]): one message per call, in call order;
//! - topic `hotcell/tape/R/tick`, schema [`TICK_TYPE`]: one message per
//!   tick boundary;
//! - a metadata record `hotcell-tape/R` with `kind` (what controller),
//!   `index` (runs replay in this order) and the controller's parameters.
//!
//! Log time = publish time = the cell clock at the tick's start, ns. Calls
//! made before the first tick (tick 0) describe the devices (their limits).

use std::collections::{BTreeMap, VecDeque};
use std::fmt;
use std::path::Path;
use std::sync::{Arc, Mutex, MutexGuard};

use hotcell_hal::cylinder::{CylinderLimits, CylinderState, PowerCylinder};
use hotcell_hal::force::{ForceSensor, ForceSensorBias, Wrench, WrenchSample};
use hotcell_hal::wheel::{SteeredWheel, SteeringLimits, SteeringState};
use hotcell_hal::{Bounds, DeviceError, Error as _, ErrorKind, ErrorType, FaultCode, Timestamp};
use nalgebra::Vector3;

use crate::record::{RecordError, Recorder, Recording, Schema};

/// The schema name of a HAL call.
pub const CALL_TYPE: &str = "hotcell::HalCall";
/// The schema name of a tick boundary.
pub const TICK_TYPE: &str = "hotcell::Tick";
/// The message encoding of the tape's channels.
pub const CALL_ENCODING: &str = "hotcell/hal-call";
/// The schema encoding of the tape's schemas (the layout text).
pub const TAPE_SCHEMA_ENCODING: &str = "hotcell/c-layout";
/// Every tape topic starts with this.
pub const TOPIC_PREFIX: &str = "hotcell/tape/";
/// Every run's metadata record's name starts with this.
pub const RUN_PREFIX: &str = "hotcell-tape/";
/// The layout version of [`CALL_TYPE`] and [`TICK_TYPE`].
pub const TAPE_VERSION: u32 = 1;

const CALL_SCHEMA: Schema = Schema {
    name: CALL_TYPE,
    encoding: TAPE_SCHEMA_ENCODING,
    layout: "0 version: u32\n4 size: u32 (32 + 8 count)\n8 tick: u64\n16 op: u32\n\
             20 result: u32 (0 ok, else the error kind)\n24 fault_code: u32\n28 count: u32\n\
             32 words: u64 x count (f64 as its bits)\n",
    message_encoding: CALL_ENCODING,
};

const TICK_SCHEMA: Schema = Schema {
    name: TICK_TYPE,
    encoding: TAPE_SCHEMA_ENCODING,
    layout: "0 version: u32\n4 size: u32 (24)\n8 tick: u64\n16 stamp_ns: u64\n",
    message_encoding: CALL_ENCODING,
};

/// A tape failure.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TapeError {
    /// Reading or writing the MCAP file failed.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// A tape message or metadata record does not decode.
    #[error("tape `{topic}`: {reason}")]
    Malformed {
        /// The topic or metadata record.
        topic: String,
        /// Why.
        reason: String,
    },
    /// A replay needs something the tape does not have.
    #[error("run `{run}`: no {what} recorded")]
    Missing {
        /// The run.
        run: String,
        /// What.
        what: String,
    },
    /// A run or device name cannot be a topic part.
    #[error("`{0}` is not a tape name (use A-Z a-z 0-9 . _ -)")]
    Name(String),
}

impl hotcell_hal::Error for TapeError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Record(e) => e.kind(),
            Self::Malformed { .. } | Self::Missing { .. } => ErrorKind::InvalidData,
            Self::Name(_) => ErrorKind::InvalidCommand,
        }
    }
}

fn malformed(topic: &str, reason: impl Into<String>) -> TapeError {
    TapeError::Malformed {
        topic: topic.to_owned(),
        reason: reason.into(),
    }
}

/// Checks that `name` can be a run or device name (a topic part:
/// `[A-Za-z0-9._-]`, not empty).
///
/// # Errors
/// [`TapeError::Name`] otherwise.
pub fn check_name(name: &str) -> Result<(), TapeError> {
    if !name.is_empty()
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
    {
        Ok(())
    } else {
        Err(TapeError::Name(name.to_owned()))
    }
}

/// What a call was.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[non_exhaustive]
pub enum Op {
    /// `Arm::joint_states`: per joint stamp (ns), position, velocity, effort.
    ArmJointStates,
    /// `Arm::enable`.
    ArmEnable,
    /// `Arm::disable`.
    ArmDisable,
    /// `Arm::reset_faults`.
    ArmResetFaults,
    /// `Arm::quick_stop`.
    ArmQuickStop,
    /// `ArmVelocity::command_velocities` (a command).
    ArmCommandVelocities,
    /// `ArmPosition::command_positions` (a command).
    ArmCommandPositions,
    /// `ForceSensor::read`: stamp, sequence, fx fy fz tx ty tz, saturated.
    ForceRead,
    /// `ForceSensorBias::tare`.
    ForceTare,
    /// `SteeredWheel::state`: stamp, angle, rate.
    WheelState,
    /// `SteeredWheel::command_angle` (a command).
    WheelCommandAngle,
    /// `PowerCylinder::state`: stamp, angle, velocity.
    CylinderState,
    /// `PowerCylinder::command_velocity` (a command).
    CylinderCommandVelocity,
    /// An input that is not a device (f64s).
    Input,
    /// A device's description (its limits), before the first tick.
    Describe,
    /// The controller's tick outcome (ok, or its error's kind).
    Outcome,
}

const OPS: [(Op, u32, &str); 16] = [
    (Op::ArmJointStates, 1, "joint_states"),
    (Op::ArmEnable, 2, "enable"),
    (Op::ArmDisable, 3, "disable"),
    (Op::ArmResetFaults, 4, "reset_faults"),
    (Op::ArmQuickStop, 5, "quick_stop"),
    (Op::ArmCommandVelocities, 6, "command_velocities"),
    (Op::ArmCommandPositions, 7, "command_positions"),
    (Op::ForceRead, 10, "read"),
    (Op::ForceTare, 11, "tare"),
    (Op::WheelState, 20, "state"),
    (Op::WheelCommandAngle, 21, "command_angle"),
    (Op::CylinderState, 30, "state"),
    (Op::CylinderCommandVelocity, 31, "command_velocity"),
    (Op::Input, 40, "input"),
    (Op::Describe, 50, "describe"),
    (Op::Outcome, 60, "outcome"),
];

impl Op {
    /// The op's code on the tape.
    #[must_use]
    pub fn code(self) -> u32 {
        OPS.iter().find(|o| o.0 == self).map_or(0, |o| o.1)
    }

    /// The op of a code.
    #[must_use]
    pub fn from_code(code: u32) -> Option<Self> {
        OPS.iter().find(|o| o.1 == code).map(|o| o.0)
    }

    /// Whether the op is a command (its words are compared on replay).
    #[must_use]
    pub const fn is_command(self) -> bool {
        matches!(
            self,
            Self::ArmCommandVelocities
                | Self::ArmCommandPositions
                | Self::WheelCommandAngle
                | Self::CylinderCommandVelocity
        )
    }
}

impl fmt::Display for Op {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(OPS.iter().find(|o| o.0 == *self).map_or("?", |o| o.2))
    }
}

/// An error kind as the tape's `(result, fault_code)`.
#[must_use]
pub fn kind_code(kind: ErrorKind) -> (u32, u32) {
    match kind {
        ErrorKind::Timeout => (1, 0),
        ErrorKind::Disconnected => (2, 0),
        ErrorKind::DeviceFault(c) => (3, c.0),
        ErrorKind::OutOfRange => (4, 0),
        ErrorKind::InvalidCommand => (5, 0),
        ErrorKind::Protocol => (6, 0),
        ErrorKind::Busy => (7, 0),
        ErrorKind::InvalidData => (8, 0),
        ErrorKind::Stale => (9, 0),
        _ => (10, 0),
    }
}

/// The error kind of the tape's `(result, fault_code)`; `None` for 0 (ok)
/// or an unknown code.
#[must_use]
pub const fn kind_from_code(result: u32, fault_code: u32) -> Option<ErrorKind> {
    Some(match result {
        1 => ErrorKind::Timeout,
        2 => ErrorKind::Disconnected,
        3 => ErrorKind::DeviceFault(FaultCode(fault_code)),
        4 => ErrorKind::OutOfRange,
        5 => ErrorKind::InvalidCommand,
        6 => ErrorKind::Protocol,
        7 => ErrorKind::Busy,
        8 => ErrorKind::InvalidData,
        9 => ErrorKind::Stale,
        10 => ErrorKind::Other,
        _ => return None,
    })
}

/// One recorded call.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Call {
    /// The tick it was made in (0: before the first tick).
    pub tick: u64,
    /// What it was.
    pub op: Op,
    /// What it returned.
    pub result: Result<(), ErrorKind>,
    /// Its values (read or written), f64s as their bits.
    pub words: Vec<u64>,
}

impl Call {
    /// The message bytes (the [`CALL_TYPE`] layout).
    #[must_use]
    pub fn encode(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(32 + 8 * self.words.len());
        let size = u32::try_from(32 + 8 * self.words.len()).unwrap_or(u32::MAX);
        let (result, fault) = match self.result {
            Ok(()) => (0, 0),
            Err(k) => kind_code(k),
        };
        b.extend_from_slice(&TAPE_VERSION.to_le_bytes());
        b.extend_from_slice(&size.to_le_bytes());
        b.extend_from_slice(&self.tick.to_le_bytes());
        b.extend_from_slice(&self.op.code().to_le_bytes());
        b.extend_from_slice(&result.to_le_bytes());
        b.extend_from_slice(&fault.to_le_bytes());
        let count = u32::try_from(self.words.len()).unwrap_or(u32::MAX);
        b.extend_from_slice(&count.to_le_bytes());
        for w in &self.words {
            b.extend_from_slice(&w.to_le_bytes());
        }
        b
    }

    /// Decodes a message of `topic`.
    ///
    /// # Errors
    /// [`TapeError::Malformed`] for a wrong version, size, op or result.
    pub fn decode(topic: &str, data: &[u8]) -> Result<Self, TapeError> {
        let u32_at = |o: usize| -> Option<u32> {
            data.get(o..o + 4)
                .and_then(|s| s.try_into().ok())
                .map(u32::from_le_bytes)
        };
        let u64_at = |o: usize| -> Option<u64> {
            data.get(o..o + 8)
                .and_then(|s| s.try_into().ok())
                .map(u64::from_le_bytes)
        };
        let short = || malformed(topic, format!("a call of {} bytes", data.len()));
        let version = u32_at(0).ok_or_else(short)?;
        if version != TAPE_VERSION {
            return Err(malformed(topic, format!("call layout version {version}")));
        }
        let size = u32_at(4).ok_or_else(short)?;
        let count = u32_at(28).ok_or_else(short)? as usize;
        if size as usize != data.len() || data.len() != 32 + 8 * count {
            return Err(malformed(
                topic,
                format!(
                    "a call of {} bytes says {size} and {count} words",
                    data.len()
                ),
            ));
        }
        let tick = u64_at(8).ok_or_else(short)?;
        let code = u32_at(16).ok_or_else(short)?;
        let op = Op::from_code(code).ok_or_else(|| malformed(topic, format!("op {code}")))?;
        let result = u32_at(20).ok_or_else(short)?;
        let fault = u32_at(24).ok_or_else(short)?;
        let result = if result == 0 {
            Ok(())
        } else {
            Err(kind_from_code(result, fault)
                .ok_or_else(|| malformed(topic, format!("result {result}")))?)
        };
        let words = (0..count)
            .map(|i| u64_at(32 + 8 * i).ok_or_else(short))
            .collect::<Result<_, _>>()?;
        Ok(Self {
            tick,
            op,
            result,
            words,
        })
    }
}

fn tick_bytes(tick: u64, stamp_ns: u64) -> Vec<u8> {
    let mut b = Vec::with_capacity(24);
    b.extend_from_slice(&TAPE_VERSION.to_le_bytes());
    b.extend_from_slice(&24u32.to_le_bytes());
    b.extend_from_slice(&tick.to_le_bytes());
    b.extend_from_slice(&stamp_ns.to_le_bytes());
    b
}

fn decode_tick(topic: &str, data: &[u8]) -> Result<(u64, u64), TapeError> {
    let word = |o: usize| -> Option<u64> {
        data.get(o..o + 8)
            .and_then(|s| s.try_into().ok())
            .map(u64::from_le_bytes)
    };
    let head = word(0).ok_or_else(|| malformed(topic, "a short tick"))?;
    if data.len() != 24 || head != (u64::from(TAPE_VERSION) | (24 << 32)) {
        return Err(malformed(topic, "tick version or size"));
    }
    match (word(8), word(16)) {
        (Some(t), Some(s)) => Ok((t, s)),
        _ => Err(malformed(topic, "a short tick")),
    }
}

/// f64s as tape words.
#[must_use]
pub fn words_of(values: &[f64]) -> Vec<u64> {
    values.iter().map(|v| v.to_bits()).collect()
}

// ---------------------------------------------------------------------------
// Recording.
// ---------------------------------------------------------------------------

#[derive(Debug)]
struct TapeInner {
    recorder: Option<Recorder>,
    error: Option<RecordError>,
    runs: usize,
    calls: u64,
    ticks: u64,
}

/// A recording in progress, shared by every run and decorator writing to
/// it (clones share it). Writing never fails the device call it records:
/// the first write error is latched and returned by [`Tape::finish`].
#[derive(Debug, Clone)]
pub struct Tape {
    inner: Arc<Mutex<TapeInner>>,
}

/// What [`Tape::finish`] wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TapeSummary {
    /// Runs.
    pub runs: usize,
    /// Ticks, every run.
    pub ticks: u64,
    /// Calls, every run.
    pub calls: u64,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A poisoned tape still holds what was recorded before the panic.
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl Tape {
    /// A tape into a new MCAP file at `path`.
    ///
    /// # Errors
    /// As [`Recorder::create`].
    pub fn create(path: impl AsRef<Path>) -> Result<Self, RecordError> {
        Ok(Self::new(Recorder::create(path)?))
    }

    /// A tape into `recorder`.
    #[must_use]
    pub fn new(recorder: Recorder) -> Self {
        Self {
            inner: Arc::new(Mutex::new(TapeInner {
                recorder: Some(recorder),
                error: None,
                runs: 0,
                calls: 0,
                ticks: 0,
            })),
        }
    }

    fn write(&self, topic: &str, schema: &Schema, stamp_ns: u64, data: &[u8]) {
        let mut g = lock(&self.inner);
        let r = match g.recorder.as_mut() {
            Some(r) => r.record_with_schema(topic, schema, stamp_ns, data),
            None => return,
        };
        if let Err(e) = r {
            g.error.get_or_insert(e);
        }
    }

    /// Starts run `name`: a controller of `kind`, rebuilt on replay from
    /// `params` (written as the run's metadata record with `kind` and
    /// `index`).
    ///
    /// # Errors
    /// [`TapeError::Name`] for a name that cannot be a topic part.
    pub fn run(
        &self,
        name: &str,
        kind: &str,
        mut params: BTreeMap<String, String>,
    ) -> Result<TapeRun, TapeError> {
        check_name(name)?;
        let mut g = lock(&self.inner);
        params.insert("kind".to_owned(), kind.to_owned());
        params.insert("index".to_owned(), g.runs.to_string());
        g.runs += 1;
        let r = match g.recorder.as_mut() {
            Some(r) => r.metadata(&format!("{RUN_PREFIX}{name}"), params),
            None => Ok(()),
        };
        if let Err(e) = r {
            g.error.get_or_insert(e);
        }
        drop(g);
        Ok(TapeRun {
            tape: self.clone(),
            name: name.to_owned(),
            state: Arc::new(Mutex::new(RunState { tick: 0, stamp: 0 })),
        })
    }

    /// Writes the summary and closes the file (later calls are not
    /// recorded).
    ///
    /// # Errors
    /// The first write error, or the summary's.
    pub fn finish(&self) -> Result<TapeSummary, RecordError> {
        let mut g = lock(&self.inner);
        let summary = TapeSummary {
            runs: g.runs,
            ticks: g.ticks,
            calls: g.calls,
        };
        let finished = g.recorder.take().map_or(Ok(()), Recorder::finish);
        if let Some(e) = g.error.take() {
            return Err(e);
        }
        finished.map(|()| summary)
    }
}

#[derive(Debug)]
struct RunState {
    tick: u64,
    stamp: u64,
}

/// One run on a [`Tape`] (clones share it).
#[derive(Debug, Clone)]
pub struct TapeRun {
    tape: Tape,
    name: String,
    state: Arc<Mutex<RunState>>,
}

impl PartialEq for Tape {
    /// The same tape.
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.inner, &other.inner)
    }
}

impl PartialEq for TapeRun {
    /// The same run of the same tape.
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.state, &other.state)
    }
}

impl TapeRun {
    /// The run's name.
    #[must_use]
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The current tick (0 before the first).
    #[must_use]
    pub fn current_tick(&self) -> u64 {
        lock(&self.state).tick
    }

    /// A tick boundary: the calls from here on belong to the next tick,
    /// which starts at `stamp` on the cell clock.
    pub fn tick(&self, stamp: Timestamp) {
        let tick = {
            let mut s = lock(&self.state);
            s.tick += 1;
            s.stamp = stamp.as_nanos();
            s.tick
        };
        lock(&self.tape.inner).ticks += 1;
        self.tape.write(
            &format!("{TOPIC_PREFIX}{}/tick", self.name),
            &TICK_SCHEMA,
            stamp.as_nanos(),
            &tick_bytes(tick, stamp.as_nanos()),
        );
    }

    /// The recorder of the device (or input) named `device`.
    ///
    /// # Errors
    /// [`TapeError::Name`] for a name that cannot be a topic part, or
    /// `tick` (the tick boundaries' topic).
    pub fn device(&self, device: &str) -> Result<DeviceTape, TapeError> {
        check_name(device)?;
        if device == "tick" {
            return Err(TapeError::Name(device.to_owned()));
        }
        Ok(DeviceTape {
            run: self.clone(),
            topic: format!("{TOPIC_PREFIX}{}/{device}", self.name),
        })
    }

    /// Records the controller's outcome of this tick (device
    /// `controller`, [`Op::Outcome`]).
    ///
    /// # Errors
    /// As [`Self::device`] (never, for this name).
    pub fn outcome(&self, result: Result<(), ErrorKind>) -> Result<(), TapeError> {
        self.device("controller")?.call(Op::Outcome, result, &[]);
        Ok(())
    }

    /// Records an input that is not a device (the operator's master
    /// command…) and returns it.
    pub fn input<const N: usize>(&self, device: &DeviceTape, values: [f64; N]) -> [f64; N] {
        device.call(Op::Input, Ok(()), &words_of(&values));
        values
    }

    /// `inner` recorded as `device`; its range is described now.
    ///
    /// # Errors
    /// As [`Self::device`].
    pub fn force_sensor<F: ForceSensor>(
        &self,
        device: &str,
        inner: F,
    ) -> Result<RecordingForceSensor<F>, TapeError> {
        let tape = self.device(device)?;
        let r = inner.range();
        tape.call(
            Op::Describe,
            Ok(()),
            &words_of(&[
                r.force.x, r.force.y, r.force.z, r.torque.x, r.torque.y, r.torque.z,
            ]),
        );
        Ok(RecordingForceSensor { inner, tape })
    }

    /// `inner` recorded as `device`; its limits are described now.
    ///
    /// # Errors
    /// As [`Self::device`].
    pub fn wheel<W: SteeredWheel>(
        &self,
        device: &str,
        inner: W,
    ) -> Result<RecordingWheel<W>, TapeError> {
        let tape = self.device(device)?;
        let l = inner.limits();
        tape.call(
            Op::Describe,
            Ok(()),
            &words_of(&[l.angle.min(), l.angle.max(), l.max_rate]),
        );
        Ok(RecordingWheel { inner, tape })
    }

    /// `inner` recorded as `device`; its limits are described now.
    ///
    /// # Errors
    /// As [`Self::device`].
    pub fn cylinder<C: PowerCylinder>(
        &self,
        device: &str,
        inner: C,
    ) -> Result<RecordingCylinder<C>, TapeError> {
        let tape = self.device(device)?;
        let l = inner.limits();
        tape.call(
            Op::Describe,
            Ok(()),
            &words_of(&[l.max_velocity, l.max_acceleration]),
        );
        Ok(RecordingCylinder { inner, tape })
    }
}

/// The recorder of one device of a [`TapeRun`].
#[derive(Debug, Clone)]
pub struct DeviceTape {
    run: TapeRun,
    topic: String,
}

impl DeviceTape {
    /// Records a call in the run's current tick.
    pub fn call(&self, op: Op, result: Result<(), ErrorKind>, words: &[u64]) {
        let (tick, stamp) = {
            let s = lock(&self.run.state);
            (s.tick, s.stamp)
        };
        let call = Call {
            tick,
            op,
            result,
            words: words.to_vec(),
        };
        lock(&self.run.tape.inner).calls += 1;
        self.run
            .tape
            .write(&self.topic, &CALL_SCHEMA, stamp, &call.encode());
    }

    /// Records `result` of `op` with `words` and returns the result.
    ///
    /// # Errors
    /// `result`'s.
    pub fn result<T, E: hotcell_hal::Error>(
        &self,
        op: Op,
        result: Result<T, E>,
        words: impl FnOnce(&T) -> Vec<u64>,
    ) -> Result<T, E> {
        match &result {
            Ok(v) => self.call(op, Ok(()), &words(v)),
            Err(e) => self.call(op, Err(e.kind()), &[]),
        }
        result
    }

    /// Records a command (`words`) and its result, and returns the result.
    ///
    /// # Errors
    /// `result`'s.
    pub fn command<E: hotcell_hal::Error>(
        &self,
        op: Op,
        words: &[u64],
        result: Result<(), E>,
    ) -> Result<(), E> {
        self.call(op, result.as_ref().map(|_| ()).map_err(E::kind), words);
        result
    }
}

fn force_words(s: &WrenchSample) -> Vec<u64> {
    let w = &s.wrench;
    vec![
        s.stamp.as_nanos(),
        s.sequence,
        w.force.x.to_bits(),
        w.force.y.to_bits(),
        w.force.z.to_bits(),
        w.torque.x.to_bits(),
        w.torque.y.to_bits(),
        w.torque.z.to_bits(),
        u64::from(s.saturated),
    ]
}

/// A force sensor whose calls are recorded.
#[derive(Debug)]
pub struct RecordingForceSensor<F> {
    inner: F,
    tape: DeviceTape,
}

impl<F> RecordingForceSensor<F> {
    /// `inner` recorded on `tape` (not described: see [`TapeRun`]).
    pub const fn new(inner: F, tape: DeviceTape) -> Self {
        Self { inner, tape }
    }

    /// The wrapped sensor.
    pub fn into_inner(self) -> F {
        self.inner
    }
}

impl<F: ErrorType> ErrorType for RecordingForceSensor<F> {
    type Error = F::Error;
}

impl<F: ForceSensor> ForceSensor for RecordingForceSensor<F> {
    fn range(&self) -> Wrench {
        self.inner.range()
    }
    fn read(&mut self) -> Result<WrenchSample, Self::Error> {
        self.tape
            .result(Op::ForceRead, self.inner.read(), force_words)
    }
}

impl<F: ForceSensorBias> ForceSensorBias for RecordingForceSensor<F> {
    fn tare(&mut self) -> Result<(), Self::Error> {
        self.tape.command(Op::ForceTare, &[], self.inner.tare())
    }
}

/// A steered wheel whose calls are recorded.
#[derive(Debug)]
pub struct RecordingWheel<W> {
    inner: W,
    tape: DeviceTape,
}

impl<W> RecordingWheel<W> {
    /// `inner` recorded on `tape` (not described: see [`TapeRun`]).
    pub const fn new(inner: W, tape: DeviceTape) -> Self {
        Self { inner, tape }
    }

    /// The wrapped wheel.
    pub fn into_inner(self) -> W {
        self.inner
    }
}

impl<W: ErrorType> ErrorType for RecordingWheel<W> {
    type Error = W::Error;
}

impl<W: SteeredWheel> SteeredWheel for RecordingWheel<W> {
    fn limits(&self) -> SteeringLimits {
        self.inner.limits()
    }
    fn command_angle(&mut self, angle: f64) -> Result<(), Self::Error> {
        let r = self.inner.command_angle(angle);
        self.tape
            .command(Op::WheelCommandAngle, &[angle.to_bits()], r)
    }
    fn state(&mut self) -> Result<SteeringState, Self::Error> {
        self.tape.result(Op::WheelState, self.inner.state(), |s| {
            vec![s.stamp.as_nanos(), s.angle.to_bits(), s.rate.to_bits()]
        })
    }
}

/// A power cylinder whose calls are recorded.
#[derive(Debug)]
pub struct RecordingCylinder<C> {
    inner: C,
    tape: DeviceTape,
}

impl<C> RecordingCylinder<C> {
    /// `inner` recorded on `tape` (not described: see [`TapeRun`]).
    pub const fn new(inner: C, tape: DeviceTape) -> Self {
        Self { inner, tape }
    }

    /// The wrapped cylinder.
    pub fn into_inner(self) -> C {
        self.inner
    }
}

impl<C: ErrorType> ErrorType for RecordingCylinder<C> {
    type Error = C::Error;
}

impl<C: PowerCylinder> PowerCylinder for RecordingCylinder<C> {
    fn limits(&self) -> CylinderLimits {
        self.inner.limits()
    }
    fn command_velocity(&mut self, velocity: f64) -> Result<(), Self::Error> {
        let r = self.inner.command_velocity(velocity);
        self.tape
            .command(Op::CylinderCommandVelocity, &[velocity.to_bits()], r)
    }
    fn state(&mut self) -> Result<CylinderState, Self::Error> {
        self.tape
            .result(Op::CylinderState, self.inner.state(), |s| {
                vec![s.stamp.as_nanos(), s.angle.to_bits(), s.velocity.to_bits()]
            })
    }
}

// ---------------------------------------------------------------------------
// Reading a tape back.
// ---------------------------------------------------------------------------

/// One recorded run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedRun {
    /// The run's name.
    pub name: String,
    /// The controller's kind.
    pub kind: String,
    /// Its metadata record (parameters, `kind`, `index`).
    pub params: BTreeMap<String, String>,
    /// The ticks: index (from 1) and start stamp, ns.
    pub ticks: Vec<(u64, u64)>,
    /// Per device, its calls in order.
    pub devices: BTreeMap<String, Vec<Call>>,
}

impl RecordedRun {
    /// The parameter `key`.
    ///
    /// # Errors
    /// [`TapeError::Missing`].
    pub fn param(&self, key: &str) -> Result<&str, TapeError> {
        self.params
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| TapeError::Missing {
                run: self.name.clone(),
                what: format!("parameter `{key}`"),
            })
    }

    /// The device's description (its first call, [`Op::Describe`]).
    ///
    /// # Errors
    /// [`TapeError::Missing`].
    pub fn describe(&self, device: &str) -> Result<&[u64], TapeError> {
        self.devices
            .get(device)
            .and_then(|c| c.first())
            .filter(|c| c.op == Op::Describe)
            .map(|c| c.words.as_slice())
            .ok_or_else(|| TapeError::Missing {
                run: self.name.clone(),
                what: format!("description of `{device}`"),
            })
    }

    /// The number of recorded commands.
    #[must_use]
    pub fn commands(&self) -> usize {
        self.devices
            .values()
            .flatten()
            .filter(|c| c.op.is_command())
            .count()
    }
}

/// Every run of a tape, in recording order.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RecordedTape {
    /// The runs.
    pub runs: Vec<RecordedRun>,
}

impl RecordedTape {
    /// Reads the tape of the MCAP file at `path`.
    ///
    /// # Errors
    /// [`TapeError::Record`] for an unreadable or corrupt file,
    /// [`TapeError::Malformed`] for tape messages that do not decode.
    pub fn read(path: impl AsRef<Path>) -> Result<Self, TapeError> {
        Self::from_recording(&Recording::read(path)?)
    }

    /// The tape of a recording read back (other topics are ignored).
    ///
    /// # Errors
    /// As [`Self::read`].
    pub fn from_recording(rec: &Recording) -> Result<Self, TapeError> {
        let mut runs: Vec<(usize, RecordedRun)> = Vec::new();
        for (name, md) in &rec.metadata {
            let Some(run) = name.strip_prefix(RUN_PREFIX) else {
                continue;
            };
            let index = md
                .get("index")
                .and_then(|i| i.parse::<usize>().ok())
                .ok_or_else(|| malformed(name, "no run index"))?;
            runs.push((
                index,
                RecordedRun {
                    name: run.to_owned(),
                    kind: md.get("kind").cloned().unwrap_or_default(),
                    params: md.clone(),
                    ticks: Vec::new(),
                    devices: BTreeMap::new(),
                },
            ));
        }
        runs.sort_by_key(|r| r.0);
        let mut runs: Vec<RecordedRun> = runs.into_iter().map(|r| r.1).collect();
        for m in &rec.messages {
            let Some(rest) = m.topic.strip_prefix(TOPIC_PREFIX) else {
                continue;
            };
            let Some((run, device)) = rest.split_once('/') else {
                return Err(malformed(&m.topic, "no run/device"));
            };
            let r = runs
                .iter_mut()
                .find(|r| r.name == run)
                .ok_or_else(|| malformed(&m.topic, "a run without its metadata record"))?;
            if device == "tick" {
                if m.type_name != TICK_TYPE {
                    return Err(malformed(&m.topic, format!("a `{}`", m.type_name)));
                }
                r.ticks.push(decode_tick(&m.topic, &m.data)?);
            } else {
                if m.type_name != CALL_TYPE {
                    return Err(malformed(&m.topic, format!("a `{}`", m.type_name)));
                }
                r.devices
                    .entry(device.to_owned())
                    .or_default()
                    .push(Call::decode(&m.topic, &m.data)?);
            }
        }
        for r in &runs {
            for (i, t) in r.ticks.iter().enumerate() {
                if t.0 != i as u64 + 1 {
                    return Err(malformed(
                        &format!("{TOPIC_PREFIX}{}/tick", r.name),
                        format!("tick {} where {} was due", t.0, i + 1),
                    ));
                }
            }
        }
        Ok(Self { runs })
    }
}

impl RecordedTape {
    /// Records these runs again onto `tape` (an edited tape, a copy): the
    /// same metadata, ticks and calls, tick by tick.
    ///
    /// # Errors
    /// [`TapeError::Name`] for a run or device name that cannot be a topic
    /// part.
    pub fn record(&self, tape: &Tape) -> Result<(), TapeError> {
        for r in &self.runs {
            let mut params = r.params.clone();
            params.remove("kind");
            params.remove("index");
            let run = tape.run(&r.name, &r.kind, params)?;
            let devices = r
                .devices
                .iter()
                .map(|(d, calls)| Ok((run.device(d)?, calls)))
                .collect::<Result<Vec<_>, TapeError>>()?;
            let mut next = vec![0usize; devices.len()];
            let mut write_tick = |tick: u64| {
                for ((d, calls), i) in devices.iter().zip(next.iter_mut()) {
                    while let Some(c) = calls.get(*i).filter(|c| c.tick <= tick) {
                        d.call(c.op, c.result, &c.words);
                        *i += 1;
                    }
                }
            };
            write_tick(0);
            for (tick, stamp) in &r.ticks {
                run.tick(Timestamp::from_nanos(*stamp));
                write_tick(*tick);
            }
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------
// Replaying.
// ---------------------------------------------------------------------------

/// How a replay differs from its recording.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum Mismatch {
    /// The controller made a call the recording does not have next.
    Call {
        /// The recorded next call of the device in this tick, if any.
        recorded: Option<Op>,
        /// The call made.
        replayed: Op,
    },
    /// A command's value differs.
    Value {
        /// The call.
        op: Op,
        /// The value's index in the command.
        index: usize,
        /// The recorded bits.
        recorded: u64,
        /// The replayed bits.
        replayed: u64,
    },
    /// A command has another number of values.
    Count {
        /// The call.
        op: Op,
        /// Recorded.
        recorded: usize,
        /// Replayed.
        replayed: usize,
    },
    /// A recorded call of this tick was not made.
    NotMade {
        /// The call.
        op: Op,
    },
    /// A recorded value does not fit the call (a corrupt tape).
    BadRecord {
        /// The call.
        op: Op,
    },
    /// The controller failed where the recording did not, or the other way.
    Outcome {
        /// The recorded outcome.
        recorded: String,
        /// The replayed outcome.
        replayed: String,
    },
}

/// The first difference of a replay.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Divergence {
    /// The run.
    pub run: String,
    /// The tick (from 1).
    pub tick: u64,
    /// The device (channel).
    pub device: String,
    /// What differs.
    pub mismatch: Mismatch,
}

impl fmt::Display for Divergence {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "run {}, tick {}, {}: ", self.run, self.tick, self.device)?;
        match &self.mismatch {
            Mismatch::Call { recorded, replayed } => match recorded {
                Some(r) => write!(f, "recorded call {r}, replayed call {replayed}"),
                None => write!(f, "no recorded call, replayed call {replayed}"),
            },
            Mismatch::Value {
                op,
                index,
                recorded,
                replayed,
            } => write!(
                f,
                "{op}[{index}] recorded {:e} (0x{recorded:016x}), replayed {:e} (0x{replayed:016x})",
                f64::from_bits(*recorded),
                f64::from_bits(*replayed)
            ),
            Mismatch::Count {
                op,
                recorded,
                replayed,
            } => write!(f, "{op} of {recorded} values recorded, {replayed} replayed"),
            Mismatch::NotMade { op } => write!(f, "recorded call {op} not made"),
            Mismatch::BadRecord { op } => write!(f, "recorded {op} does not decode"),
            Mismatch::Outcome { recorded, replayed } => {
                write!(f, "tick recorded {recorded}, replayed {replayed}")
            }
        }
    }
}

#[derive(Debug)]
struct ReplayState {
    run: String,
    tick: u64,
    queues: BTreeMap<String, VecDeque<Call>>,
    divergence: Option<Divergence>,
    compared: u64,
}

impl ReplayState {
    fn diverge(&mut self, device: &str, mismatch: Mismatch) {
        if self.divergence.is_none() {
            self.divergence = Some(Divergence {
                run: self.run.clone(),
                tick: self.tick,
                device: device.to_owned(),
                mismatch,
            });
        }
    }
}

/// The replay of one [`RecordedRun`], shared by its replay devices (clones
/// share it).
#[derive(Debug, Clone)]
pub struct Replay {
    state: Arc<Mutex<ReplayState>>,
}

fn diverged(device: &str) -> DeviceError {
    DeviceError::new(ErrorKind::Other, device, "the replay diverged")
}

fn recorded_error(device: &str, kind: ErrorKind) -> DeviceError {
    DeviceError::new(kind, device, "recorded error")
}

impl Replay {
    /// A replay of `run` before its first tick (its descriptions skipped).
    #[must_use]
    pub fn new(run: &RecordedRun) -> Self {
        let queues = run
            .devices
            .iter()
            .map(|(d, calls)| {
                let q: VecDeque<Call> = calls
                    .iter()
                    .filter(|c| c.op != Op::Describe)
                    .cloned()
                    .collect();
                (d.clone(), q)
            })
            .collect();
        Self {
            state: Arc::new(Mutex::new(ReplayState {
                run: run.name.clone(),
                tick: 0,
                queues,
                divergence: None,
                compared: 0,
            })),
        }
    }

    /// Starts tick `tick`.
    pub fn begin_tick(&self, tick: u64) {
        lock(&self.state).tick = tick;
    }

    /// Ends the current tick: a recorded call of it that was not made is a
    /// divergence.
    ///
    /// # Errors
    /// The first [`Divergence`] so far.
    pub fn end_tick(&self) -> Result<(), Divergence> {
        let mut g = lock(&self.state);
        let tick = g.tick;
        let missed = g.queues.iter().find_map(|(d, q)| {
            q.front()
                .filter(|c| c.tick <= tick)
                .map(|c| (d.clone(), c.op))
        });
        if let Some((d, op)) = missed {
            g.diverge(&d, Mismatch::NotMade { op });
        }
        g.divergence.clone().map_or(Ok(()), Err)
    }

    /// Records a divergence of the controller's outcome for the tick.
    pub fn outcome_differs(&self, recorded: &str, replayed: &str) {
        lock(&self.state).diverge(
            "controller",
            Mismatch::Outcome {
                recorded: recorded.to_owned(),
                replayed: replayed.to_owned(),
            },
        );
    }

    /// The first divergence so far.
    #[must_use]
    pub fn divergence(&self) -> Option<Divergence> {
        lock(&self.state).divergence.clone()
    }

    /// Commands compared equal so far.
    #[must_use]
    pub fn compared(&self) -> u64 {
        lock(&self.state).compared
    }

    /// The next recorded call of `device`, which must be `op` in this
    /// tick: its result and words.
    ///
    /// # Errors
    /// The recorded error kind, or [`ErrorKind::Other`] once diverged.
    pub fn read(&self, device: &str, op: Op) -> Result<Vec<u64>, DeviceError> {
        let mut g = lock(&self.state);
        if g.divergence.is_some() {
            return Err(diverged(device));
        }
        let tick = g.tick;
        let next = g
            .queues
            .get_mut(device)
            .and_then(|q| q.front().filter(|c| c.tick == tick).map(|c| c.op));
        if next != Some(op) {
            g.diverge(
                device,
                Mismatch::Call {
                    recorded: next,
                    replayed: op,
                },
            );
            return Err(diverged(device));
        }
        let Some(call) = g.queues.get_mut(device).and_then(VecDeque::pop_front) else {
            return Err(diverged(device));
        };
        match call.result {
            Ok(()) => Ok(call.words),
            Err(k) => Err(recorded_error(device, k)),
        }
    }

    /// The next recorded call of `device`, which must be the command `op`
    /// of `words` (bit for bit): its recorded result.
    ///
    /// # Errors
    /// The recorded error kind, or [`ErrorKind::Other`] on a divergence.
    pub fn command(&self, device: &str, op: Op, words: &[u64]) -> Result<(), DeviceError> {
        let recorded = {
            let mut g = lock(&self.state);
            if g.divergence.is_some() {
                return Err(diverged(device));
            }
            let tick = g.tick;
            let next = g
                .queues
                .get_mut(device)
                .and_then(|q| q.front().filter(|c| c.tick == tick).map(|c| c.op));
            if next != Some(op) {
                g.diverge(
                    device,
                    Mismatch::Call {
                        recorded: next,
                        replayed: op,
                    },
                );
                return Err(diverged(device));
            }
            let Some(call) = g.queues.get_mut(device).and_then(VecDeque::pop_front) else {
                return Err(diverged(device));
            };
            if call.words.len() != words.len() {
                g.diverge(
                    device,
                    Mismatch::Count {
                        op,
                        recorded: call.words.len(),
                        replayed: words.len(),
                    },
                );
                return Err(diverged(device));
            }
            if let Some((index, (r, w))) = call
                .words
                .iter()
                .zip(words)
                .enumerate()
                .find(|(_, (r, w))| r != w)
            {
                g.diverge(
                    device,
                    Mismatch::Value {
                        op,
                        index,
                        recorded: *r,
                        replayed: *w,
                    },
                );
                return Err(diverged(device));
            }
            if op.is_command() {
                g.compared += 1;
            }
            call.result
        };
        recorded.map_err(|k| recorded_error(device, k))
    }

    /// The next recorded input of `device` (zeros on a divergence, which
    /// is then latched).
    #[must_use]
    pub fn input<const N: usize>(&self, device: &str) -> [f64; N] {
        let mut out = [0.0; N];
        match self.read(device, Op::Input) {
            Ok(w) if w.len() == N => {
                for (o, w) in out.iter_mut().zip(w) {
                    *o = f64::from_bits(w);
                }
            }
            Ok(_) => self.bad_record(device, Op::Input),
            Err(_) => {}
        }
        out
    }

    /// Compares the controller's tick outcome with the recorded one
    /// (device `controller`, [`Op::Outcome`]).
    ///
    /// # Errors
    /// The first [`Divergence`] so far.
    pub fn outcome(&self, replayed: Result<(), ErrorKind>) -> Result<(), Divergence> {
        let recorded = self.read("controller", Op::Outcome);
        let recorded = match recorded {
            Ok(_) => Ok(()),
            Err(e) if self.divergence().is_none() => Err(e.kind()),
            Err(_) => return self.end_tick(),
        };
        if recorded != replayed {
            let show = |r: Result<(), ErrorKind>| match r {
                Ok(()) => "ok".to_owned(),
                Err(k) => format!("error ({k})"),
            };
            self.outcome_differs(&show(recorded), &show(replayed));
        }
        self.end_tick()
    }

    /// Latches a divergence for a recorded value that does not fit.
    pub fn bad_record(&self, device: &str, op: Op) {
        lock(&self.state).diverge(device, Mismatch::BadRecord { op });
    }

    /// The replay force sensor `device` of `run`.
    ///
    /// # Errors
    /// [`TapeError::Missing`]/[`TapeError::Malformed`] without its
    /// description.
    pub fn force_sensor(
        &self,
        run: &RecordedRun,
        device: &str,
    ) -> Result<ReplayForceSensor, TapeError> {
        let d = describe_f64::<6>(run, device)?;
        Ok(ReplayForceSensor {
            replay: self.clone(),
            device: device.to_owned(),
            range: Wrench::from_parts(
                Vector3::new(d[0], d[1], d[2]),
                Vector3::new(d[3], d[4], d[5]),
            ),
        })
    }

    /// The replay steered wheel `device` of `run`.
    ///
    /// # Errors
    /// As [`Self::force_sensor`].
    pub fn wheel(&self, run: &RecordedRun, device: &str) -> Result<ReplayWheel, TapeError> {
        let d = describe_f64::<3>(run, device)?;
        let angle = Bounds::try_new(d[0], d[1])
            .map_err(|_| malformed(device, "steering bounds out of order"))?;
        Ok(ReplayWheel {
            replay: self.clone(),
            device: device.to_owned(),
            limits: SteeringLimits {
                angle,
                max_rate: d[2],
            },
        })
    }

    /// The replay power cylinder `device` of `run`.
    ///
    /// # Errors
    /// As [`Self::force_sensor`].
    pub fn cylinder(&self, run: &RecordedRun, device: &str) -> Result<ReplayCylinder, TapeError> {
        let d = describe_f64::<2>(run, device)?;
        Ok(ReplayCylinder {
            replay: self.clone(),
            device: device.to_owned(),
            limits: CylinderLimits {
                max_velocity: d[0],
                max_acceleration: d[1],
            },
        })
    }
}

fn describe_f64<const N: usize>(run: &RecordedRun, device: &str) -> Result<[f64; N], TapeError> {
    let w = run.describe(device)?;
    let a: [u64; N] = w
        .try_into()
        .map_err(|_| malformed(device, format!("a description of {} values", w.len())))?;
    Ok(a.map(f64::from_bits))
}

fn f64_at(w: &[u64], i: usize) -> Option<f64> {
    w.get(i).copied().map(f64::from_bits)
}

/// A force sensor serving a [`Replay`]'s recorded reads.
#[derive(Debug, Clone)]
pub struct ReplayForceSensor {
    replay: Replay,
    device: String,
    range: Wrench,
}

impl ErrorType for ReplayForceSensor {
    type Error = DeviceError;
}

impl ForceSensor for ReplayForceSensor {
    fn range(&self) -> Wrench {
        self.range
    }
    fn read(&mut self) -> Result<WrenchSample, DeviceError> {
        let w = self.replay.read(&self.device, Op::ForceRead)?;
        let sample = (w.len() == 9).then(|| WrenchSample {
            stamp: Timestamp::from_nanos(w[0]),
            sequence: w[1],
            wrench: Wrench::from_parts(
                Vector3::new(
                    f64::from_bits(w[2]),
                    f64::from_bits(w[3]),
                    f64::from_bits(w[4]),
                ),
                Vector3::new(
                    f64::from_bits(w[5]),
                    f64::from_bits(w[6]),
                    f64::from_bits(w[7]),
                ),
            ),
            saturated: w[8] != 0,
        });
        sample.ok_or_else(|| {
            self.replay.bad_record(&self.device, Op::ForceRead);
            diverged(&self.device)
        })
    }
}

impl ForceSensorBias for ReplayForceSensor {
    fn tare(&mut self) -> Result<(), DeviceError> {
        self.replay.command(&self.device, Op::ForceTare, &[])
    }
}

/// A steered wheel serving a [`Replay`]'s recorded reads and checking its
/// commands.
#[derive(Debug, Clone)]
pub struct ReplayWheel {
    replay: Replay,
    device: String,
    limits: SteeringLimits,
}

impl ErrorType for ReplayWheel {
    type Error = DeviceError;
}

impl SteeredWheel for ReplayWheel {
    fn limits(&self) -> SteeringLimits {
        self.limits
    }
    fn command_angle(&mut self, angle: f64) -> Result<(), DeviceError> {
        self.replay
            .command(&self.device, Op::WheelCommandAngle, &[angle.to_bits()])
    }
    fn state(&mut self) -> Result<SteeringState, DeviceError> {
        let w = self.replay.read(&self.device, Op::WheelState)?;
        match (w.first(), f64_at(&w, 1), f64_at(&w, 2), w.len()) {
            (Some(&stamp), Some(angle), Some(rate), 3) => Ok(SteeringState {
                stamp: Timestamp::from_nanos(stamp),
                angle,
                rate,
            }),
            _ => {
                self.replay.bad_record(&self.device, Op::WheelState);
                Err(diverged(&self.device))
            }
        }
    }
}

/// A power cylinder serving a [`Replay`]'s recorded reads and checking its
/// commands.
#[derive(Debug, Clone)]
pub struct ReplayCylinder {
    replay: Replay,
    device: String,
    limits: CylinderLimits,
}

impl ErrorType for ReplayCylinder {
    type Error = DeviceError;
}

impl PowerCylinder for ReplayCylinder {
    fn limits(&self) -> CylinderLimits {
        self.limits
    }
    fn command_velocity(&mut self, velocity: f64) -> Result<(), DeviceError> {
        self.replay.command(
            &self.device,
            Op::CylinderCommandVelocity,
            &[velocity.to_bits()],
        )
    }
    fn state(&mut self) -> Result<CylinderState, DeviceError> {
        let w = self.replay.read(&self.device, Op::CylinderState)?;
        match (w.first(), f64_at(&w, 1), f64_at(&w, 2), w.len()) {
            (Some(&stamp), Some(angle), Some(velocity), 3) => Ok(CylinderState {
                stamp: Timestamp::from_nanos(stamp),
                angle,
                velocity,
            }),
            _ => {
                self.replay.bad_record(&self.device, Op::CylinderState);
                Err(diverged(&self.device))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A wheel that follows its command, refusing |φ| > 1.
    #[derive(Debug, Default)]
    struct Wheel {
        angle: f64,
        t: u64,
    }

    impl ErrorType for Wheel {
        type Error = DeviceError;
    }

    impl SteeredWheel for Wheel {
        fn limits(&self) -> SteeringLimits {
            SteeringLimits {
                angle: Bounds::try_new(-1.0, 1.0).unwrap(),
                max_rate: 3.0,
            }
        }
        fn command_angle(&mut self, angle: f64) -> Result<(), DeviceError> {
            if angle.abs() > 1.0 {
                return Err(DeviceError::new(ErrorKind::OutOfRange, "w", "far"));
            }
            self.angle = angle;
            Ok(())
        }
        fn state(&mut self) -> Result<SteeringState, DeviceError> {
            self.t += 1;
            if self.t == 3 {
                return Err(DeviceError::new(ErrorKind::Stale, "w", "stale"));
            }
            Ok(SteeringState {
                stamp: Timestamp::from_nanos(self.t),
                angle: self.angle,
                rate: 0.0,
            })
        }
    }

    /// A toy controller: reads, commands `state + 0.3·input` (0.0 after an
    /// error).
    fn step<W: SteeredWheel>(w: &mut W, input: [f64; 1]) {
        let next = match w.state() {
            Ok(s) => s.angle + 0.3 * input[0],
            Err(_) => 0.0,
        };
        let _ = w.command_angle(next);
    }

    fn record(ticks: usize) -> Vec<u8> {
        let file = tempfile("record");
        let tape = Tape::create(&file).unwrap();
        let run = tape
            .run(
                "toy",
                "toy",
                BTreeMap::from([("gain".into(), "0.3".into())]),
            )
            .unwrap();
        let mut w = run.wheel("w0", Wheel::default()).unwrap();
        let input = run.device("operator").unwrap();
        for k in 0..ticks {
            run.tick(Timestamp::from_nanos(k as u64 * 1000));
            let u = run.input(&input, [0.1 + k as f64]);
            step(&mut w, u);
        }
        let s = tape.finish().unwrap();
        assert_eq!(s.ticks, ticks as u64);
        let bytes = std::fs::read(&file).unwrap();
        let _ = std::fs::remove_file(&file);
        bytes
    }

    fn tempfile(tag: &str) -> std::path::PathBuf {
        std::env::temp_dir().join(format!(
            "hotcell-tape-{tag}-{}-{:?}.mcap",
            std::process::id(),
            std::thread::current().id()
        ))
    }

    /// Replays the toy run with the controller's input scaled by `gain`.
    fn replay(bytes: &[u8], gain: f64) -> Result<u64, Divergence> {
        let rec = Recording::from_bytes(bytes, "mem").unwrap();
        let tape = RecordedTape::from_recording(&rec).unwrap();
        assert_eq!(tape.runs.len(), 1);
        let run = &tape.runs[0];
        assert_eq!(run.param("gain").unwrap(), "0.3");
        let r = Replay::new(run);
        let mut w = r.wheel(run, "w0").unwrap();
        assert_eq!(w.limits().max_rate, 3.0);
        for (tick, _) in &run.ticks {
            r.begin_tick(*tick);
            let u: [f64; 1] = r.input("operator");
            step(&mut w, [u[0] * gain]);
            r.end_tick()?;
        }
        Ok(r.compared())
    }

    #[test]
    fn a_replay_of_the_same_controller_matches_bit_for_bit() {
        let bytes = record(6);
        // Six commands, one refused (the recorded result is served back).
        assert_eq!(replay(&bytes, 1.0), Ok(6));
    }

    #[test]
    fn a_changed_controller_diverges_at_its_first_command() {
        let bytes = record(6);
        let d = replay(&bytes, 1.0 + 1e-15).unwrap_err();
        assert_eq!(
            (d.run.as_str(), d.tick, d.device.as_str()),
            ("toy", 1, "w0")
        );
        assert!(
            matches!(
                d.mismatch,
                Mismatch::Value {
                    op: Op::WheelCommandAngle,
                    index: 0,
                    ..
                }
            ),
            "{d}"
        );
        assert!(d.to_string().contains("command_angle[0] recorded"), "{d}");
    }

    #[test]
    fn a_re_recorded_tape_replays_and_a_flipped_sample_bit_diverges() {
        let bytes = record(6);
        let rec = Recording::from_bytes(&bytes, "mem").unwrap();
        let mut tape = RecordedTape::from_recording(&rec).unwrap();
        let copy = |t: &RecordedTape| {
            let file = tempfile("copy");
            let out = Tape::create(&file).unwrap();
            t.record(&out).unwrap();
            out.finish().unwrap();
            let b = std::fs::read(&file).unwrap();
            let _ = std::fs::remove_file(&file);
            b
        };
        let same = copy(&tape);
        let back = RecordedTape::from_recording(&Recording::from_bytes(&same, "copy").unwrap());
        assert_eq!(back.unwrap(), tape);
        assert_eq!(replay(&same, 1.0), Ok(6));
        // The wheel's state of tick 4 (describe, then state + command per
        // tick): its angle (0 after the stale tick) flipped to 2.
        let call = &mut tape.runs[0].devices.get_mut("w0").unwrap()[7];
        assert_eq!((call.op, call.tick), (Op::WheelState, 4));
        call.words[1] ^= 1 << 62;
        let d = replay(&copy(&tape), 1.0).unwrap_err();
        assert_eq!((d.tick, d.device.as_str()), (4, "w0"), "{d}");
    }

    #[test]
    fn a_missing_or_extra_call_diverges() {
        let bytes = record(3);
        let rec = Recording::from_bytes(&bytes, "mem").unwrap();
        let tape = RecordedTape::from_recording(&rec).unwrap();
        let run = &tape.runs[0];
        // Not commanding: the recorded command is not made.
        let r = Replay::new(run);
        let mut w = r.wheel(run, "w0").unwrap();
        r.begin_tick(1);
        let _: [f64; 1] = r.input("operator");
        let _ = w.state();
        let d = r.end_tick().unwrap_err();
        assert_eq!(
            d.mismatch,
            Mismatch::NotMade {
                op: Op::WheelCommandAngle
            }
        );
        // Reading twice: the second read is not the recorded next call.
        let r = Replay::new(run);
        let mut w = r.wheel(run, "w0").unwrap();
        r.begin_tick(1);
        let _ = w.state();
        let e = w.state().unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Other);
        let d = r.divergence().unwrap();
        assert_eq!(
            d.mismatch,
            Mismatch::Call {
                recorded: Some(Op::WheelCommandAngle),
                replayed: Op::WheelState
            }
        );
    }

    #[test]
    fn recorded_errors_come_back_with_their_kind() {
        let bytes = record(4);
        let rec = Recording::from_bytes(&bytes, "mem").unwrap();
        let tape = RecordedTape::from_recording(&rec).unwrap();
        let run = &tape.runs[0];
        let calls = &run.devices["w0"];
        // Describe, then per tick state + command.
        assert_eq!(calls[0].op, Op::Describe);
        assert_eq!(calls[5].result, Err(ErrorKind::Stale));
        let r = Replay::new(run);
        let mut w = r.wheel(run, "w0").unwrap();
        for t in 1..=3 {
            r.begin_tick(t);
            let _: [f64; 1] = r.input("operator");
            let s = w.state();
            if t == 3 {
                assert_eq!(s.as_ref().unwrap_err().kind(), ErrorKind::Stale);
            }
            let _ = w.command_angle(match s {
                Ok(s) => s.angle + 0.3 * (0.1 + (t - 1) as f64),
                Err(_) => 0.0,
            });
            r.end_tick().unwrap();
        }
    }

    #[test]
    fn calls_round_trip_and_bad_calls_are_refused() {
        for kind in [
            ErrorKind::Timeout,
            ErrorKind::DeviceFault(FaultCode(0x8611)),
            ErrorKind::Stale,
            ErrorKind::Other,
        ] {
            let c = Call {
                tick: 7,
                op: Op::ArmCommandVelocities,
                result: Err(kind),
                words: words_of(&[-0.0, f64::MIN_POSITIVE, 1e300]),
            };
            assert_eq!(Call::decode("t", &c.encode()).unwrap(), c);
        }
        let good = Call {
            tick: 1,
            op: Op::Input,
            result: Ok(()),
            words: vec![1, 2],
        }
        .encode();
        for n in 0..good.len() {
            assert!(Call::decode("t", &good[..n]).is_err(), "{n}");
        }
        let mut bad_op = good.clone();
        bad_op[16] = 99;
        assert!(
            Call::decode("t", &bad_op)
                .unwrap_err()
                .to_string()
                .contains("op 99")
        );
        let mut bad_result = good;
        bad_result[20] = 77;
        assert!(Call::decode("t", &bad_result).is_err());
    }

    #[test]
    fn a_truncated_tape_is_an_error_not_a_panic() {
        let bytes = record(5);
        for cut in [0, 8, bytes.len() / 3, bytes.len() / 2, bytes.len() - 9] {
            let r = Recording::from_bytes(&bytes[..cut], "cut")
                .map_err(TapeError::from)
                .and_then(|rec| RecordedTape::from_recording(&rec));
            let e = r.unwrap_err();
            assert_eq!(e.kind(), ErrorKind::InvalidData, "{cut}: {e}");
        }
    }

    #[test]
    fn names_must_be_topic_parts() {
        let tape = Tape::new(
            Recorder::new(
                std::io::BufWriter::new(std::fs::File::create(tempfile("names")).unwrap()),
                "names",
            )
            .unwrap(),
        );
        assert!(matches!(
            tape.run("a/b", "x", BTreeMap::new()),
            Err(TapeError::Name(_))
        ));
        let run = tape.run("ok", "x", BTreeMap::new()).unwrap();
        assert!(run.device("tick").is_err());
        assert!(run.device("").is_err());
        tape.finish().unwrap();
        let _ = std::fs::remove_file(tempfile("names"));
    }
}
