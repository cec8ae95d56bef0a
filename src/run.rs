//! `hotcell run CONFIG`: the cell daemon, and `hotcell status`: what it
//! reports.
//!
//! The daemon hosts the configured cell — the simulated cell, stepped in
//! real time, or a cell with real backends (`hotcell::cell::real::open`,
//! below) — in an absolute-deadline loop at the config's `physics_step`
//! (1 kHz for the reference cell), and every cycle:
//! publishes every arm's joint states (and its tool pose), every force sample, the cobot's
//! wheel states, every pan/tilt unit's and projector's state; reads the
//! controller's heartbeat; runs the safety
//! supervisor; applies the armed controller's commands through the limit
//! decorators; publishes the safety state (and every 10 cycles the loop
//! statistics); takes the armed controller's tare, pan/tilt, projector and
//! grab requests and answers each at once, or in the cycle its driver has
//! done it (a grab's frame is written into a loaned image sample). At
//! start it publishes its run facts once (`daemon/info`: seed, period,
//! mode, backends; `hotcell status` prints them, `hotcell control` takes
//! the seed from them). The service names and message layouts are those of
//! `hotcell_runtime::ipc` (see `runtime/README.md`). Nothing in the loop
//! blocks on I/O: a grab is submitted to the camera's driver task and its
//! frame published in the cycle it is there (given up on after 1 s); only
//! in lockstep does the loop wait for it (up to the lockstep timeout, the
//! clock holding). The loop prints only on safety transitions.
//!
//! Every device's driver runs in its own task (thread,
//! `hotcell_runtime::driver_task`): the loop hands it the cycle's read or
//! command and waits for the reply up to half a period; a driver whose
//! thread ended is `driver-dead`, one that owes its reply for
//! `--driver-deadline` cycles is `driver-late`. The console E-stop
//! (`hotcell estop [--reset]`, `daemon/estop`) and the E-stop inputs
//! (`--estop-input`) are read every cycle. With `--lockstep` the cell's
//! clock advances one cycle per controller cycle instead of in real time
//! (the protocol is in `runtime/README.md`).
//!
//! It starts in the safe state, waiting for a controller; SIGTERM/SIGINT
//! put the cell in its safe state and exit 0.
//!
//! The ports take each class' device enum of the real assembly
//! (`ArmDevice`, `ForceSensorDevice`, `WheelDevice`, `CylinderDevice`,
//! `ProjectorDevice`): a simulated cell's devices are their `Sim` variants,
//! a real cell's are moved out of its `RealCell` (a mixed cell's simulated
//! ones are `Sim` too), so one loop hosts either. On a real cell:
//! - a device that did not open refuses the start (exit 1, each device and
//!   why printed): a cell is not armed with a drive or sensor missing;
//! - `--lockstep` and `--sim-control` are refused (exit 2): they need the
//!   simulator's clock and fault table;
//! - the cell clock is the drivers' `MonotonicClock` (a mixed cell's
//!   simulated part is stepped in wall time); the simulated tool pose
//!   (`<arm>/sim_tool_pose`) is not published — the measured one
//!   (`<arm>/tool_pose`, the forward kinematics of each joint states
//!   message) is, as on a simulated cell;
//! - a `can-buses` thread runs every CAN bus' cycle at its SYNC period and
//!   reports each network emergency (EMCY, lost heartbeat, reboot) as
//!   `driver-dead` of the node's device;
//! - the loop never waits on the drives' state machines: arming submits
//!   each arm's enable to its driver task and the cell is *arming*
//!   (`SAFETY_ARMING`, nothing commanded) until every enable has returned,
//!   then armed; an enable that fails trips the cell naming the arm, one
//!   not done within 2 × `SDO_TIMEOUT` is `driver-late`, and one under way
//!   when the cell trips quick-stops the drives as it returns. The safe
//!   state's orders are confirmed up to half a period and followed in the
//!   next cycles (reported when they fail, or are not confirmed within
//!   2 × `SDO_TIMEOUT`); a projector switch, a pan/tilt command or a tare
//!   its driver has not done within half a period is acknowledged in the
//!   cycle it is. The
//!   default `--driver-deadline` covers one SDO exchange (a drive's mode
//!   change) plus two cycles.
//!
//! On a trip the failing devices' error chains are printed on stderr.

use core::time::Duration;
use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;

use anyhow::Context as _;
use hotcell::cell::real::{
    self, ArmDevice, CameraDevice, CanBusHandle, CylinderDevice, ForceSensorDevice, PanTiltDevice,
    ProjectorDevice, RealCell, WheelDevice,
};
use hotcell::cell::{self, Inventory, SimCellHandle};
use hotcell::config;
use hotcell_hal::camera::{Camera as _, OwnedFrame};
use hotcell_hal::cylinder::{CylinderLimits, PowerCylinder};
use hotcell_hal::digital::DigitalInput;
use hotcell_hal::force::{ForceSensor, ForceSensorBias as _};
use hotcell_hal::limit::Clamped;
use hotcell_hal::pantilt::{PanTilt, PanTiltLimits, PanTiltPair, PanTiltState};
use hotcell_hal::projector::Projector;
use hotcell_hal::servo::{Arm, ArmPosition, ArmVelocity, JointLimits, JointState};
use hotcell_hal::wheel::{SteeredWheel, SteeringLimits};
use hotcell_hal::{Clock as _, ErrorKind, MonotonicClock, Timestamp};
use hotcell_kinematics::chain::SerialChain;
use hotcell_runtime::driver_task::{DriverTask, Poll};
use hotcell_runtime::ipc::{
    self, ARM_MODE_POSITION, ARM_MODE_VELOCITY, ArmCommandMsg, COMMAND_APPLIED, COMMAND_FAILED,
    CONTROL_DRIVER_HANG, CONTROL_DRIVER_KILL, CONTROL_ESTOP_PRESS, CONTROL_ESTOP_RELEASE,
    CONTROL_INJECT_FAULT, CONTROL_OPERATOR_IDLE, CONTROL_OPERATOR_PUSH, CameraGrabMsg,
    CobotCommandMsg, CycleDoneMsg, ESTOP_ENGAGE, ESTOP_RESET, EStopMsg, FAULT_DEVICE,
    FAULT_DISCONNECT, FAULT_NAN, FAULT_STUCK, FAULT_TIMEOUT, ForceSampleMsg, ForceTareMsg,
    HeartbeatMsg, ImageHeaderMsg, ImagePub, Ipc, JointStatesMsg, LOOP_FREE_RUNNING, LOOP_LOCKSTEP,
    LoopStatsMsg, MAX_WHEELS, Message, PANTILT_HALT, PANTILT_MOVE_BY, PANTILT_MOVE_TO,
    PanTiltCommandMsg, PanTiltStateMsg, ProjectorCommandMsg, ProjectorStateMsg, Pub, SAFETY_ARMED,
    SAFETY_ARMING, SAFETY_SAFE, SafetyStateMsg, SimControlMsg, SimToolPoseMsg, Sub, ToolPoseMsg,
    WheelStatesMsg,
};
use hotcell_runtime::periodic::{MonotonicLoopClock, Periodic};
use hotcell_runtime::record::{BackgroundRecorder, Recorder, Topic};
use hotcell_runtime::rt::{self, RtOutcome, RtRequest};
use hotcell_runtime::stats::LoopStats;
use hotcell_runtime::supervisor::{
    CycleInput, Fault, Heartbeat, SafeReason, SafetyState, Supervisor, SupervisorConfig, Transition,
};
use hotcell_sim::{FaultKind, FaultSpec, OperatorIntent, SimEStopInput};
use nalgebra::Isometry3;

/// Exit code for a config that does not load or assemble.
const BAD_CONFIG: u8 = 2;

/// Cycles between loop-statistics messages.
const STATS_EVERY: u64 = 10;

/// `hotcell run` arguments.
#[derive(Debug, clap::Args)]
pub(crate) struct RunArgs {
    /// The cell config (TOML).
    config: PathBuf,
    /// Use this cell name in service names instead of the config's.
    #[arg(long)]
    name: Option<String>,
    /// Cycles the controller's heartbeat may be missing before the cell
    /// goes to its safe state.
    #[arg(long, default_value_t = 10)]
    heartbeat_deadline: u64,
    /// SCHED_FIFO priority (1-99) for the loop thread and the driver
    /// threads, when permitted.
    #[arg(long)]
    rt_priority: Option<u8>,
    /// Lock the process's memory (mlockall), when permitted.
    #[arg(long)]
    lock_memory: bool,
    /// Stop (safe state, exit 0) after this many seconds.
    #[arg(long)]
    duration: Option<f64>,
    /// Record every device sample, command, control request and safety
    /// transition to this MCAP file (log time: the cell clock).
    #[arg(long, conflicts_with = "record_dir")]
    record: Option<PathBuf>,
    /// Record every run into this directory instead, one file per run
    /// named by the cell and its start time (UTC):
    /// `DIR/<cell>-YYYYmmddTHHMMSSZ.mcap` (default: the config's
    /// `[recording] directory`, when enabled there).
    #[arg(long, value_name = "DIR")]
    record_dir: Option<PathBuf>,
    /// With a recording directory: keep the newest N recordings of this
    /// cell there, deleting older ones when a run starts (0: keep all;
    /// default: the config's `[recording] keep`, else 50).
    #[arg(long, value_name = "N")]
    record_keep: Option<usize>,
    /// The recording's chunk compression: `zstd` or `none` (default: the
    /// config's `[recording] compression`, else `zstd`).
    #[arg(long, value_name = "C")]
    record_compression: Option<hotcell_runtime::record::Compression>,
    /// Do not record (overrides --record, --record-dir and the config's
    /// `[recording]`).
    #[arg(long)]
    no_record: bool,
    /// The simulated cell's seed (default: the config's).
    #[arg(long)]
    seed: Option<u64>,
    /// Honour `daemon/sim_control` requests (fault injection, the
    /// simulated operator's push): for tests of the simulated cell only.
    #[arg(long)]
    sim_control: bool,
    /// Lockstep with the controller (simulated cells): the cell's clock
    /// advances one cycle only when the armed controller has sent
    /// `controller/cycle_done` for it; until a controller first arms the
    /// cell it holds at its first cycle (see runtime/README.md).
    #[arg(long)]
    lockstep: bool,
    /// Lockstep: seconds to wait for the armed controller's cycle before
    /// going on in real time (its heartbeat deadline then trips the cell).
    #[arg(long, default_value_t = 1.0, value_name = "SECONDS")]
    lockstep_timeout: f64,
    /// A simulated E-stop input (the E-stop loop on the I/O node's digital
    /// input) named NAME, pressed and released through `daemon/sim_control`.
    #[arg(long = "estop-input", value_name = "NAME")]
    estop_inputs: Vec<String>,
    /// Cycles a device's driver task may owe its reply before the cell
    /// goes to its safe state (driver-late): a driver that stops answering
    /// in cycle k trips the cell in cycle k + CYCLES. Default: 2 on a
    /// simulated cell; on a cell with real devices the cycles of one SDO
    /// exchange (`SDO_TIMEOUT`, a drive's mode change) plus 2.
    #[arg(long, value_name = "CYCLES")]
    driver_deadline: Option<u64>,
}

/// `hotcell estop` arguments.
#[derive(Debug, clap::Args)]
pub(crate) struct EStopArgs {
    /// The cell config (TOML): gives the cell name.
    #[arg(default_value = "/etc/hotcell/cell.toml")]
    config: PathBuf,
    /// The cell name (instead of reading the config).
    #[arg(long)]
    name: Option<String>,
    /// Release the console E-stop (the controller must then re-arm).
    #[arg(long)]
    reset: bool,
    /// Seconds to wait for the daemon to confirm.
    #[arg(long, default_value_t = 2.0)]
    timeout: f64,
}

/// `hotcell status` arguments.
#[derive(Debug, clap::Args)]
pub(crate) struct StatusArgs {
    /// The cell config (TOML): gives the cell name.
    #[arg(default_value = "/etc/hotcell/cell.toml")]
    config: PathBuf,
    /// The cell name (instead of reading the config).
    #[arg(long)]
    name: Option<String>,
    /// Seconds to wait for the daemon's messages.
    #[arg(long, default_value_t = 2.0)]
    timeout: f64,
}

/// What a driver task answers: the device's reading, or the failure's
/// kind and text.
type Outcome = Result<Reply, (ErrorKind, String)>;

/// A driver task's successful reply.
enum Reply {
    Done,
    Joints(Vec<JointState>),
    Wrench(hotcell_hal::force::WrenchSample),
    Wheel(hotcell_hal::wheel::SteeringState),
    Cylinder(hotcell_hal::cylinder::CylinderState),
    PanTilt(PanTiltState),
    Enabled(bool),
    Frame(OwnedFrame),
    /// A command was applied (or refused by the device); the state after.
    Commanded(bool, Option<PanTiltState>),
    /// A projector was switched (or refused); whether it is on.
    Switched(bool, bool),
}

fn fail<E: hotcell_hal::Error + 'static>(e: &E) -> (ErrorKind, String) {
    (e.kind(), real::error_chain(e))
}

// The device types are the real assembly's per-class enums
// (`hotcell::cell::real`): a simulated cell's devices are their `Sim`
// variants, a real cell's their drivers, so one loop hosts either.
type ArmTask = DriverTask<Clamped<ArmDevice, Vec<JointLimits>>, Outcome>;
type ForceTask = DriverTask<ForceSensorDevice, Outcome>;
type WheelTask = DriverTask<Clamped<WheelDevice, SteeringLimits>, Outcome>;
type CylinderTask = DriverTask<Clamped<CylinderDevice, CylinderLimits>, Outcome>;
type ProjectorTask = DriverTask<ProjectorDevice, Outcome>;
type PanTiltTask = DriverTask<Clamped<PanTiltDevice, PanTiltLimits>, Outcome>;
type CameraTask = DriverTask<CameraDevice, Outcome>;

/// A pan/tilt unit: `<unit>/state` every cycle, `<unit>/command` applied
/// when it arrives (the state then republished acknowledging it).
struct PanTiltPort {
    task: PanTiltTask,
    state_pub: Pub<PanTiltStateMsg>,
    command_sub: Sub<PanTiltCommandMsg>,
    /// The last command taken: (controller id, sequence) and outcome.
    acked: ((u64, u64), u32),
    /// A command its driver was too busy to take (taken next cycle).
    held: Option<PanTiltCommandMsg>,
    name: usize,
    topics: Option<(Topic, Topic)>,
    /// A command its driver had not done within the reply wait (a serial
    /// unit's exchange): its reply is taken in a later cycle, and
    /// acknowledged then.
    in_flight: Option<(PanTiltCommandMsg, Instant)>,
}

impl PanTiltPort {
    /// Acknowledges `cmd` with its driver's reply: the state after it is
    /// published (`command_sequence`, `command_error`); a failed driver is
    /// marked.
    fn answer(&mut self, cmd: &PanTiltCommandMsg, reply: Poll<Outcome>, o: SwitchOut<'_>) {
        match reply {
            Poll::Ready(Ok(Reply::Commanded(applied, st))) => {
                if !applied {
                    *o.refused += 1;
                }
                self.acked = (
                    (cmd.controller_id, cmd.sequence),
                    if applied {
                        COMMAND_APPLIED
                    } else {
                        COMMAND_FAILED
                    },
                );
                if let Some(st) = st {
                    let m = PanTiltStateMsg::new(o.cycle, &st, self.acked.0, self.acked.1);
                    rec(o.rec, self.topics.map(|t| t.0), o.now_ns, &m);
                    if self.state_pub.publish(m).is_err() {
                        *o.ipc_errors += 1;
                    }
                }
            }
            Poll::Ready(Err((kind, e))) => mark(o.faults, o.details, kind, self.name, e),
            _ => {}
        }
    }
}

/// A projector's services (its task is in `Daemon::projectors`, same
/// index): `<projector>/state` every cycle, `<projector>/command`.
struct ProjectorIo {
    state_pub: Pub<ProjectorStateMsg>,
    command_sub: Sub<ProjectorCommandMsg>,
    acked: ((u64, u64), u32),
    held: Option<ProjectorCommandMsg>,
    topics: Option<(Topic, Topic)>,
    /// A switch its driver had not done within the reply wait (a CiA 401
    /// node's output written over the bus): its reply is taken in a later
    /// cycle, and acknowledged then.
    in_flight: Option<(ProjectorCommandMsg, Instant)>,
}

/// Where the answer to a projector switch or a pan/tilt command goes.
struct SwitchOut<'a> {
    rec: &'a mut Option<BackgroundRecorder>,
    faults: &'a mut Vec<FaultMark>,
    details: &'a mut [Option<String>],
    refused: &'a mut u64,
    ipc_errors: &'a mut u64,
    cycle: u64,
    now_ns: u64,
}

impl ProjectorIo {
    /// Acknowledges `cmd` with its driver's reply: the state after it is
    /// published (`command_sequence`, `command_error`); a failed driver is
    /// marked.
    fn answer(
        &mut self,
        name: usize,
        cmd: &ProjectorCommandMsg,
        reply: Poll<Outcome>,
        o: SwitchOut<'_>,
    ) {
        match reply {
            Poll::Ready(Ok(Reply::Switched(applied, now))) => {
                if !applied {
                    *o.refused += 1;
                }
                self.acked = (
                    (cmd.controller_id, cmd.sequence),
                    if applied {
                        COMMAND_APPLIED
                    } else {
                        COMMAND_FAILED
                    },
                );
                let m = ProjectorStateMsg::new(o.cycle, o.now_ns, now, self.acked.0, self.acked.1);
                rec(o.rec, self.topics.map(|t| t.0), o.now_ns, &m);
                if self.state_pub.publish(m).is_err() {
                    *o.ipc_errors += 1;
                }
            }
            Poll::Ready(Err((kind, e))) => mark(o.faults, o.details, kind, name, e),
            _ => {}
        }
    }
}

/// A camera: grabbed on request (`<camera>/grab`), the frame published on
/// `<camera>/image`.
struct CameraPort {
    task: CameraTask,
    grab_sub: Sub<CameraGrabMsg>,
    image_pub: ImagePub,
    held: Option<CameraGrabMsg>,
    /// Free-running: the grab submitted and not yet answered (who asked,
    /// and since when).
    in_flight: Option<((u64, u64), Instant)>,
    name: usize,
    topics: Option<(Topic, Topic)>,
}

struct ArmPort {
    task: ArmTask,
    dof: usize,
    /// `<arm>/tool_pose`, from the measured joints.
    tool: ToolPose,
    states_pub: Pub<JointStatesMsg>,
    command_sub: Sub<ArmCommandMsg>,
    name: usize,
    topics: Option<(Topic, Topic)>,
    /// Its drives being enabled (the cell arming), off the loop.
    enabling: Option<Enabling>,
}

/// An arm's tool pose service: the forward kinematics of each joint states
/// message through the arm's model, published with it.
struct ToolPose {
    publisher: Pub<ToolPoseMsg>,
    /// The arm's chain (`base_from_tool`).
    model: SerialChain,
    /// Where the config places its base.
    world_from_base: Isometry3<f64>,
}

impl ToolPose {
    /// Publishes `world_from_tool` at the measured `states` (nothing for
    /// joints the model does not take: non-finite, or too few).
    fn publish(&self, cycle: u64, states: &[JointState]) -> bool {
        let q: Vec<f64> = states.iter().map(|s| s.position).collect();
        let Ok(base_from_tool) = self.model.forward(&q) else {
            return true;
        };
        let pose = self.world_from_base * base_from_tool;
        let t = pose.translation.vector;
        let r = pose.rotation.coords;
        let stamp = states.first().map_or(0, |s| s.stamp.as_nanos());
        self.publisher
            .publish(ToolPoseMsg::new(
                cycle,
                stamp,
                [t.x, t.y, t.z],
                [r.x, r.y, r.z, r.w],
            ))
            .is_ok()
    }
}

/// An arm's enable in progress: the job runs on the arm's driver task
/// (a CiA 402 drive's enable takes several bus cycles per joint) while
/// the loop keeps its period, taking the reply in the cycle it is there.
struct Enabling {
    /// When it was asked for: given up on (driver-late) after the
    /// transition wait.
    since: Instant,
    /// The cycle it was asked for.
    cycle: u64,
    /// The job was taken by the driver (a driver still busy with the
    /// cycle's read gets it in a later cycle).
    submitted: bool,
    /// Set when the cell went safe meanwhile: the job quick-stops the
    /// drives when its enable returns (and the loop quick-stops them again
    /// when it takes the reply).
    cancel: Arc<AtomicBool>,
    /// The enable failed: why (the cell goes safe for it).
    failed: Option<String>,
}

impl Enabling {
    fn cancelled(&self) -> bool {
        self.cancel.load(Ordering::Acquire)
    }
}

/// A device the safe state gives an order to (its index in its ports).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SafeTarget {
    /// Quick stop.
    Arm(usize),
    /// φ = 0.
    Wheel(usize),
    /// Stop.
    Cylinder,
    /// Off.
    Projector(usize),
    /// Halt.
    PanTilt(usize),
}

/// A safe-state order not confirmed yet.
#[derive(Debug, Clone, Copy)]
struct SafeOrder {
    /// The device's name index.
    name: usize,
    target: SafeTarget,
    /// Its driver took it (one busy with the cycle's read takes it in a
    /// later cycle).
    submitted: bool,
    since: Instant,
}

/// Reports the outcome of a safe-state order (nothing when it was done).
fn report_order(device: &str, reply: Poll<Outcome>, out: &mut impl std::io::Write) {
    match reply {
        Poll::Ready(Ok(_)) | Poll::Idle => {}
        Poll::Ready(Err((_, e))) => err(out, format_args!("safe state: `{device}`: {e}")),
        Poll::Dead | Poll::Pending => err(
            out,
            format_args!("safe state: the driver of `{device}` did not take the order"),
        ),
    }
}

/// Submits an arm's enable: a quick-stopped drive is brought back through
/// disable (it is at rest) and enable (holding where it is); when the
/// cell went safe meanwhile (`cancel`), the drives are quick-stopped once
/// the enable returns.
// The arm's error (its backend's, in the limit decorator's) is made only
// on failure; not worth boxing.
#[allow(clippy::result_large_err)]
fn submit_enable(task: &mut ArmTask, cycle: u64, cancel: &Arc<AtomicBool>) -> bool {
    let cancel = Arc::clone(cancel);
    task.submit(cycle, move |d| {
        let r = d.disable().and_then(|()| {
            if cancel.load(Ordering::Acquire) {
                Ok(())
            } else {
                d.enable()
            }
        });
        if cancel.load(Ordering::Acquire) {
            let _ = d.quick_stop();
        }
        r.map(|()| Reply::Done).map_err(|e| fail(&e))
    })
}

struct ForcePort {
    task: ForceTask,
    wrench_pub: Pub<ForceSampleMsg>,
    /// `<sensor>/tare`: the armed controller's tare requests.
    tare_sub: Sub<ForceTareMsg>,
    /// The last tare done, `(controller_id, sequence)`, and its outcome
    /// (acknowledged in every sample).
    tare_acked: ((u64, u64), u32),
    /// A tare asked for (`(controller_id, sequence)`) that its driver,
    /// still busy with the cycle's read, takes in the next cycle.
    tare_held: Option<(u64, u64)>,
    /// A tare its driver had not done within the reply wait, since when:
    /// taken (and its sample published) in a later cycle.
    tare_in_flight: Option<(Instant, (u64, u64))>,
    name: usize,
    topic: Option<Topic>,
    tare_topic: Option<Topic>,
}

struct CobotPort {
    wheels: Vec<(usize, WheelTask)>,
    cylinder: Option<(usize, CylinderTask)>,
    states_pub: Pub<WheelStatesMsg>,
    command_sub: Sub<CobotCommandMsg>,
    topics: Option<(Topic, Topic)>,
}

/// A device-level fault seen in a cycle (device name index).
#[derive(Debug, Clone, Copy)]
enum FaultMark {
    /// The device failed (fault, disconnect), or its driver task ended.
    Dead(usize),
    /// Its data is stale or timed out.
    Stale(usize),
    /// Its driver task has owed a reply for this many cycles.
    Late(usize, u64),
}

/// A driver task's standing: dead, or late by the deadline (cycles). In
/// the cycle a driver would become late it gets a last `reply_wait` to
/// answer (a driver thread the machine did not schedule for a while is
/// not hung).
fn task_fault<D: Send + 'static>(
    t: &mut DriverTask<D, Outcome>,
    name: usize,
    cycle: u64,
    (deadline, reply_wait): (u64, Duration),
    faults: &mut Vec<FaultMark>,
) {
    t.check();
    if t.dead().is_some() {
        faults.push(FaultMark::Dead(name));
    } else if let Some(since) = t.late_since() {
        let owed = cycle.saturating_sub(since);
        let answered = owed == deadline && t.wait_owed(Instant::now() + reply_wait);
        if t.dead().is_some() {
            faults.push(FaultMark::Dead(name));
        } else if owed >= deadline && !answered {
            faults.push(FaultMark::Late(name, owed));
        }
    }
}

/// Driver threads' panics are caught on their thread and reported as the
/// driver's death (`driver-dead`): the hook prints one line for them,
/// without the backtrace (which would keep the dying driver busy), and
/// leaves every other panic to the default hook.
fn quiet_driver_panics() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let thread = std::thread::current();
        match thread.name() {
            Some(name) if name.starts_with("driver:") => {
                let at = info
                    .location()
                    .map(|l| format!(" at {}:{}", l.file(), l.line()))
                    .unwrap_or_default();
                let _ = writeln!(
                    std::io::stderr(),
                    "hotcell run: {name} panicked{at}; the driver is dead"
                );
            }
            _ => default(info),
        }
    }));
}

/// Kills (the next job panics on the driver's thread) or hangs (the next
/// job never returns) a driver task: `daemon/sim_control` fault injection.
fn sabotage<D: Send + 'static>(t: &mut DriverTask<D, Outcome>, cycle: u64, kill: bool) -> bool {
    if kill {
        t.submit(cycle, |_| -> Outcome {
            panic!("driver killed by sim control")
        })
    } else {
        t.submit(cycle, |_| -> Outcome {
            loop {
                std::thread::park();
            }
        })
    }
}

/// Where the daemon's devices come from: the simulated cell, or a cell
/// with real backends (`hotcell::cell::real::open`; its simulated devices
/// are the `Sim` variants too).
enum Source<'a> {
    Sim(&'a SimCellHandle),
    Real(&'a mut RealCell),
}

impl Source<'_> {
    fn arm(&mut self, name: &str) -> anyhow::Result<ArmDevice> {
        Ok(match self {
            Self::Sim(c) => ArmDevice::Sim(c.sim().arm(name)?),
            Self::Real(c) => c.take_arm(name)?,
        })
    }

    fn force_sensor(&mut self, name: &str) -> anyhow::Result<ForceSensorDevice> {
        Ok(match self {
            Self::Sim(c) => ForceSensorDevice::Sim(c.monitored_force_sensor(name)?),
            Self::Real(c) => c.take_force_sensor(name)?,
        })
    }

    fn wheel(&mut self, name: &str) -> anyhow::Result<WheelDevice> {
        Ok(match self {
            Self::Sim(c) => WheelDevice::Sim(c.sim().wheel(name)?),
            Self::Real(c) => c.take_wheel(name)?,
        })
    }

    fn cylinder(&mut self, name: &str) -> anyhow::Result<CylinderDevice> {
        Ok(match self {
            Self::Sim(c) => CylinderDevice::Sim(c.sim().cylinder(name)?),
            Self::Real(c) => c.take_cylinder(name)?,
        })
    }

    fn pan_tilt(&mut self, name: &str) -> anyhow::Result<PanTiltDevice> {
        Ok(match self {
            Self::Sim(c) => PanTiltDevice::Sim(c.sim().pan_tilt(name)?),
            Self::Real(c) => c.take_pan_tilt(name)?,
        })
    }

    fn camera(&mut self, name: &str) -> anyhow::Result<CameraDevice> {
        Ok(match self {
            Self::Sim(c) => CameraDevice::Sim(c.sim().camera(name)?),
            Self::Real(c) => c.take_camera(name)?,
        })
    }

    fn projector(&mut self, name: &str) -> anyhow::Result<ProjectorDevice> {
        Ok(match self {
            Self::Sim(c) => ProjectorDevice::Sim(c.sim().projector(name)?),
            Self::Real(c) => c.take_projector(name)?,
        })
    }

    fn buses(&self) -> &[CanBusHandle] {
        match self {
            Self::Sim(_) => &[],
            Self::Real(c) => c.buses(),
        }
    }
}

/// The cell's time. A simulated cell: its injected clock, stepped by the
/// loop. A real (or mixed) cell: its drivers' monotonic clock, the
/// simulated part (if any) stepped in wall time by the loop.
struct Host {
    sim: Option<SimCellHandle>,
    real_clock: Option<MonotonicClock>,
}

impl Host {
    fn step(&self, dt: Duration) {
        if let Some(s) = &self.sim {
            s.sim().step(dt);
        }
    }

    fn now_ns(&self) -> u64 {
        match (&self.real_clock, &self.sim) {
            (Some(c), _) => c.now().as_nanos(),
            (None, Some(s)) => s.sim().now().as_nanos(),
            (None, None) => 0,
        }
    }
}

/// A CAN bus for the bus thread: its handle, the name index of the bus
/// and that of each node's device.
type BusSpec = (CanBusHandle, usize, Vec<(u8, usize)>);

/// The longest a CAN bus thread sleeps at once.
const BUS_SLICE: Duration = Duration::from_millis(1);

/// Runs every CAN bus' cycle (the drives' staged set-points, one SYNC,
/// their TPDOs) at its SYNC period on a thread of its own (`can-buses`),
/// so the loop never waits on CAN I/O, and reports each new network
/// emergency (an EMCY, a lost heartbeat, a reboot) to the loop: the name
/// index of the node's device (or of the bus, for a node of no device).
struct BusCycler {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl BusCycler {
    /// Starts the thread cycling `buses`, under `SCHED_FIFO` at `fifo`
    /// when given (as the driver threads); returns what the system granted.
    fn spawn(
        buses: Vec<BusSpec>,
        emergencies: mpsc::Sender<usize>,
        fifo: Option<u8>,
    ) -> std::io::Result<(Self, RtOutcome)> {
        let stop = Arc::new(AtomicBool::new(false));
        let halt = Arc::clone(&stop);
        let (granted_tx, granted) = mpsc::sync_channel(1);
        let thread = std::thread::Builder::new()
            .name("can-buses".to_owned())
            .spawn(move || {
                let outcome = fifo.map_or(RtOutcome::NotRequested, rt::fifo_for_this_thread);
                if granted_tx.send(outcome).is_err() {
                    return;
                }
                let mut due = vec![Instant::now(); buses.len()];
                let mut seen = vec![0_usize; buses.len()];
                let mut failing = vec![false; buses.len()];
                while !halt.load(Ordering::Relaxed) {
                    for (i, (bus, bus_name, nodes)) in buses.iter().enumerate() {
                        let now = Instant::now();
                        if now < due[i] {
                            continue;
                        }
                        // Absolute deadlines; no burst of cycles to catch
                        // up after a stall.
                        due[i] = (due[i] + bus.period).max(now);
                        // A failed cycle reaches the drivers through their
                        // ports (their next read fails): printed once.
                        match bus.network.cycle() {
                            Ok(()) => failing[i] = false,
                            Err(e) if !failing[i] => {
                                failing[i] = true;
                                err(
                                    &mut std::io::stderr(),
                                    format_args!(
                                        "CAN bus {:?}: cycle failed: {}",
                                        bus.transport,
                                        real::error_chain(&e)
                                    ),
                                );
                            }
                            Err(_) => {}
                        }
                        let all = bus.network.emergencies();
                        for e in all.iter().skip(seen[i]) {
                            let device = nodes
                                .iter()
                                .find(|(n, _)| *n == e.node.get())
                                .map_or(*bus_name, |(_, d)| *d);
                            err(
                                &mut std::io::stderr(),
                                format_args!("CAN bus {:?}: emergency: {e}", bus.transport),
                            );
                            let _ = emergencies.send(device);
                        }
                        seen[i] = all.len();
                    }
                    let now = Instant::now();
                    let next = due.iter().min().copied().unwrap_or(now + BUS_SLICE);
                    std::thread::sleep(
                        next.saturating_duration_since(now)
                            .clamp(Duration::from_micros(50), BUS_SLICE),
                    );
                }
            })?;
        let outcome = granted.recv().unwrap_or_else(|_| {
            RtOutcome::Refused("the CAN bus thread ended before it started".to_owned())
        });
        let cycler = Self {
            stop,
            thread: Some(thread),
        };
        Ok((cycler, outcome))
    }
}

impl Drop for BusCycler {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Daemon {
    names: Vec<String>,
    arms: Vec<ArmPort>,
    forces: Vec<ForcePort>,
    cobot: Option<CobotPort>,
    projectors: Vec<(usize, ProjectorTask)>,
    /// Each projector's services (same order as `projectors`).
    projector_io: Vec<ProjectorIo>,
    pan_tilts: Vec<PanTiltPort>,
    cameras: Vec<CameraPort>,
    /// How long a phase of the loop waits for its driver tasks' replies.
    reply_wait: Duration,
    /// How long a camera grab may take before it is answered as failed
    /// (free-running, the loop goes on meanwhile; in lockstep it waits).
    grab_wait: Duration,
    /// How long the safe-state and arming phases wait for them: the
    /// reply wait on a simulated cell; on a real one the drives'
    /// state-machine transitions (a few bus cycles, or an SDO exchange).
    transition_wait: Duration,
    /// The CAN bus thread and the emergencies it reports (a real cell).
    buses: Option<(BusCycler, mpsc::Receiver<usize>)>,
    /// Per device (name index): the text of its last failure.
    details: Vec<Option<String>>,
    /// Cycles a driver task may owe a reply before it counts as late.
    driver_deadline: u64,
    heartbeat_sub: Sub<HeartbeatMsg>,
    safety_pub: Pub<SafetyStateMsg>,
    stats_pub: Pub<LoopStatsMsg>,
    /// `daemon/info`: the run's facts, published once at start (handed to
    /// late subscribers with the statistics).
    info_pub: Pub<ipc::DaemonInfoMsg>,
    /// Commands refused (NaN, wrong length, not from the armed controller).
    refused: u64,
    /// What the driver threads got of `--rt-priority` (a line for the
    /// start-up report).
    driver_rt: String,
    /// Messages that failed to publish or receive.
    ipc_errors: u64,
    last_controller: u64,
    /// The recording, when `--record` was given.
    rec: Option<BackgroundRecorder>,
    /// The cell clock at this cycle's sensing, ns (the log time).
    now_ns: u64,
    /// `daemon/sim_control`, when `--sim-control` was given.
    control_sub: Option<(Sub<SimControlMsg>, Option<Topic>)>,
    safety_topic: Option<Topic>,
    /// `daemon/estop`: the operator console's E-stop requests.
    estop_sub: Sub<EStopMsg>,
    estop_topic: Option<Topic>,
    /// The console's E-stop is engaged (latched until a reset request).
    console_estop: bool,
    /// The E-stop inputs (`--estop-input`).
    estop_inputs: Vec<(usize, SimEStopInput)>,
    /// `controller/cycle_done`, in lockstep mode.
    cycle_done_sub: Option<Sub<CycleDoneMsg>>,
    /// `<arm>/sim_tool_pose` per arm (ground truth), with `--sim-control`.
    tool_poses: Vec<(usize, Pub<SimToolPoseMsg>)>,
    /// The safe state's orders not confirmed yet.
    safe_orders: Vec<SafeOrder>,
}

/// Queues `msg` on `topic` when recording (never blocks).
fn rec<T: Message>(r: &mut Option<BackgroundRecorder>, topic: Option<Topic>, at: u64, msg: &T) {
    if let (Some(r), Some(t)) = (r.as_mut(), topic) {
        r.record(t, at, msg);
    }
}

/// Starts the daemon's driver tasks, each thread under `SCHED_FIFO` at
/// `fifo` when given, and keeps what the system granted (to each, and to
/// the CAN buses' thread).
struct DriverSpawner {
    fifo: Option<u8>,
    outcomes: Vec<RtOutcome>,
}

impl DriverSpawner {
    fn spawn<D: Send + 'static>(
        &mut self,
        name: &str,
        device: D,
    ) -> std::io::Result<DriverTask<D, Outcome>> {
        let (task, outcome) = DriverTask::spawn_with(name, device, self.fifo)?;
        self.outcomes.push(outcome);
        // A device's late error is kept for the loop, never dropped.
        Ok(task.keeping_late(Result::is_err))
    }

    /// One line: how many driver threads got `SCHED_FIFO`, and the first
    /// refusal's reason.
    fn report(&self) -> String {
        let Some(p) = self.fifo else {
            return "driver threads: normal scheduler".to_owned();
        };
        let granted = self
            .outcomes
            .iter()
            .filter(|o| **o == RtOutcome::Applied)
            .count();
        let refused = self.outcomes.iter().find_map(|o| match o {
            RtOutcome::Refused(why) => Some(why.as_str()),
            _ => None,
        });
        match refused {
            None => format!("driver threads: SCHED_FIFO {p} ({granted} threads)"),
            Some(why) => format!(
                "driver threads: SCHED_FIFO {p} for {granted} of {} threads, not applied ({why})",
                self.outcomes.len()
            ),
        }
    }
}

/// A controller's command: it names its controller.
trait Commanded: Message {
    /// The controller that sent it.
    fn controller_id(&self) -> u64;
}

impl Commanded for ArmCommandMsg {
    fn controller_id(&self) -> u64 {
        self.controller_id
    }
}

impl Commanded for CobotCommandMsg {
    fn controller_id(&self) -> u64 {
        self.controller_id
    }
}

/// Drains a command service, recording every command taken (on `topic`,
/// at `now_ns`), and returns the newest of the armed controller's
/// (`armed`). Every command of another controller is refused: one that is
/// not armed cannot hide the armed controller's command of the cycle (a
/// drain keeping only the newest would drop it when the other wrote last).
/// A receive error ends the drain, counted, with nothing applied. `out`:
/// the recorder, the refused and the IPC-error counts.
fn drain_armed<T: Commanded>(
    sub: &Sub<T>,
    armed: Option<u64>,
    topic: Option<Topic>,
    now_ns: u64,
    (recorder, refused, ipc_errors): (&mut Option<BackgroundRecorder>, &mut u64, &mut u64),
) -> Option<T> {
    let mut newest = None;
    loop {
        match sub.next() {
            Ok(Some(cmd)) => {
                rec(recorder, topic, now_ns, &cmd);
                if armed == Some(cmd.controller_id()) {
                    newest = Some(cmd);
                } else {
                    *refused += 1;
                }
            }
            Ok(None) => return newest,
            Err(_) => {
                *ipc_errors += 1;
                return None;
            }
        }
    }
}

/// Where the answer to a camera grab goes.
struct GrabOut<'a> {
    rec: &'a mut Option<BackgroundRecorder>,
    faults: &'a mut Vec<FaultMark>,
    details: &'a mut [Option<String>],
    names: &'a [String],
    ipc_errors: &'a mut u64,
    cycle: u64,
    now_ns: u64,
}

impl GrabOut<'_> {
    /// Publishes the answer to grab `who` of camera `c`: the frame, or a
    /// failed header (the driver's error, when it gave one, marked).
    fn answer(&mut self, c: &CameraPort, reply: Poll<Outcome>, who: (u64, u64)) {
        match reply {
            Poll::Ready(Ok(Reply::Frame(f))) => {
                let h = ImageHeaderMsg::new(self.cycle, &f.meta, 0, who);
                match c.image_pub.publish(h, &f.data) {
                    Ok(()) => {
                        let mut h = h;
                        h.data_len = u32::try_from(f.data.len()).unwrap_or(u32::MAX);
                        rec(self.rec, c.topics.map(|t| t.1), self.now_ns, &h);
                        return;
                    }
                    Err(e) => {
                        *self.ipc_errors += 1;
                        err(
                            &mut std::io::stderr(),
                            format_args!("`{}`: {e}", self.names[c.name]),
                        );
                    }
                }
            }
            Poll::Ready(Err((kind, e))) => {
                mark(self.faults, self.details, kind, c.name, e);
            }
            _ => {}
        }
        let header = ImageHeaderMsg::failed(self.cycle, self.now_ns, who);
        rec(self.rec, c.topics.map(|t| t.1), self.now_ns, &header);
        if c.image_pub.publish(header, &[]).is_err() {
            *self.ipc_errors += 1;
        }
    }
}

/// Marks a device's failure that requires the safe state, keeping its
/// text (printed when it trips the cell).
fn mark(
    faults: &mut Vec<FaultMark>,
    details: &mut [Option<String>],
    kind: ErrorKind,
    name: usize,
    text: String,
) {
    if kind.requires_safe_state() {
        if let Some(d) = details.get_mut(name) {
            *d = Some(text);
        }
        faults.push(if matches!(kind, ErrorKind::Stale | ErrorKind::Timeout) {
            FaultMark::Stale(name)
        } else {
            FaultMark::Dead(name)
        });
    }
}

/// The errors of the devices that failed in a tripping cycle, as
/// `` `device`: error `` joined by `; ` (the safety state's `error`, which
/// `hotcell status` prints).
fn trip_errors(faults: &[FaultMark], d: &Daemon) -> String {
    let mut out = String::new();
    let device = |m: &FaultMark| match *m {
        FaultMark::Dead(i) | FaultMark::Stale(i) => Some(i),
        FaultMark::Late(..) => None,
    };
    for (k, m) in faults.iter().enumerate() {
        let Some(i) = device(m) else {
            continue;
        };
        if faults[..k].iter().any(|p| device(p) == Some(i)) {
            continue;
        }
        if let (Some(name), Some(Some(text))) = (d.names.get(i), d.details.get(i)) {
            if !out.is_empty() {
                out.push_str("; ");
            }
            out.push_str(&format!("`{name}`: {text}"));
        }
    }
    out
}

/// What the loop statistics measure: lateness (free-running) or, in
/// lockstep, the controller's wait per cycle.
const fn loop_mode(d: &Daemon) -> u32 {
    if d.cycle_done_sub.is_some() {
        LOOP_LOCKSTEP
    } else {
        LOOP_FREE_RUNNING
    }
}

fn err(out: &mut impl std::io::Write, what: std::fmt::Arguments<'_>) {
    let _ = writeln!(out, "hotcell run: {what}");
}

impl Daemon {
    #[allow(clippy::too_many_arguments)]
    fn new(
        cell: &mut Source<'_>,
        inv: &Inventory,
        ipc: &Ipc,
        cell_name: &str,
        mut recorder: Option<BackgroundRecorder>,
        args: &RunArgs,
        (reply_wait, transition_wait, driver_deadline): (Duration, Duration, u64),
    ) -> anyhow::Result<Self> {
        let (sim_control, estop_inputs, lockstep) =
            (args.sim_control, &args.estop_inputs, args.lockstep);
        let mut topic = |name: &str| recorder.as_mut().map(|r| r.topic(name));
        let mut names = Vec::new();
        let mut name_of = |n: &str| match names.iter().position(|m| m == n) {
            Some(i) => i,
            None => {
                names.push(n.to_owned());
                names.len() - 1
            }
        };
        // Driver threads (and the CAN buses' thread) under SCHED_FIFO at
        // the loop's `--rt-priority`.
        let mut drivers = DriverSpawner {
            fifo: args.rt_priority,
            outcomes: Vec::new(),
        };
        // The CAN buses cycle from the start (the drives' heartbeats are
        // watched from their first one).
        let mut bus_specs = Vec::new();
        for b in cell.buses() {
            let bus_name = name_of(&format!("CAN bus {:?}", b.transport));
            let nodes = b.nodes.iter().map(|(n, d)| (*n, name_of(d))).collect();
            bus_specs.push((b.clone(), bus_name, nodes));
        }
        let buses = if bus_specs.is_empty() {
            None
        } else {
            let (tx, rx) = mpsc::channel();
            let (cycler, outcome) = BusCycler::spawn(bus_specs, tx, args.rt_priority)?;
            drivers.outcomes.push(outcome);
            Some((cycler, rx))
        };
        let svc = |device: &str, stream: &str| ipc::service_name(cell_name, device, stream);
        let mut arms = Vec::new();
        for e in &inv.arms {
            let raw = cell.arm(&e.name)?;
            let limits = raw.joint_limits();
            let dof = raw.dof();
            let model = raw.model().clone();
            let dev = Clamped::arm(raw, &limits)
                .with_context(|| format!("limits of arm `{}`", e.name))?;
            arms.push(ArmPort {
                task: drivers.spawn(&e.name, dev)?,
                dof,
                tool: ToolPose {
                    publisher: ipc.publisher(&svc(&e.name, "tool_pose")?)?,
                    model,
                    world_from_base: Isometry3::identity(),
                },
                states_pub: ipc.publisher(&svc(&e.name, "joint_states")?)?,
                command_sub: ipc.subscriber(&svc(&e.name, "command")?)?,
                name: name_of(&e.name),
                topics: topic(&svc(&e.name, "joint_states")?).zip(topic(&svc(&e.name, "command")?)),
                enabling: None,
            });
        }
        let mut forces = Vec::new();
        for e in &inv.force_sensors {
            forces.push(ForcePort {
                task: drivers.spawn(&e.name, cell.force_sensor(&e.name)?)?,
                wrench_pub: ipc.publisher(&svc(&e.name, "wrench")?)?,
                tare_sub: ipc.subscriber(&svc(&e.name, "tare")?)?,
                tare_acked: ((0, 0), COMMAND_APPLIED),
                tare_held: None,
                tare_in_flight: None,
                name: name_of(&e.name),
                topic: topic(&svc(&e.name, "wrench")?),
                tare_topic: topic(&svc(&e.name, "tare")?),
            });
        }
        let cobot = if inv.wheels.is_empty() && inv.cylinders.is_empty() {
            None
        } else {
            let mut wheels = Vec::new();
            for e in inv.wheels.iter().take(MAX_WHEELS) {
                let w = cell.wheel(&e.name)?;
                let l = w.limits();
                let dev = Clamped::steered_wheel(w, &l)?;
                wheels.push((name_of(&e.name), drivers.spawn(&e.name, dev)?));
            }
            let cylinder = match inv.cylinders.first() {
                Some(e) => {
                    let c = cell.cylinder(&e.name)?;
                    let l = c.limits();
                    let dev = Clamped::power_cylinder(c, &l)?;
                    Some((name_of(&e.name), drivers.spawn(&e.name, dev)?))
                }
                None => None,
            };
            Some(CobotPort {
                wheels,
                cylinder,
                states_pub: ipc.publisher(&svc("cobot", "wheel_states")?)?,
                command_sub: ipc.subscriber(&svc("cobot", "command")?)?,
                topics: topic(&svc("cobot", "wheel_states")?).zip(topic(&svc("cobot", "command")?)),
            })
        };
        let mut projectors = Vec::new();
        let mut projector_io = Vec::new();
        for e in &inv.projectors {
            let dev = cell.projector(&e.name)?;
            projectors.push((name_of(&e.name), drivers.spawn(&e.name, dev)?));
            projector_io.push(ProjectorIo {
                state_pub: ipc.publisher(&svc(&e.name, "state")?)?,
                command_sub: ipc.subscriber(&svc(&e.name, "command")?)?,
                acked: ((0, 0), COMMAND_APPLIED),
                held: None,
                topics: topic(&svc(&e.name, "state")?).zip(topic(&svc(&e.name, "command")?)),
                in_flight: None,
            });
        }
        let mut pan_tilts = Vec::new();
        for e in &inv.pan_tilts {
            let raw = cell.pan_tilt(&e.name)?;
            let limits = raw.limits();
            let dev = Clamped::pan_tilt(raw, &limits)
                .with_context(|| format!("limits of pan/tilt unit `{}`", e.name))?;
            pan_tilts.push(PanTiltPort {
                task: drivers.spawn(&e.name, dev)?,
                state_pub: ipc.publisher(&svc(&e.name, "state")?)?,
                command_sub: ipc.subscriber(&svc(&e.name, "command")?)?,
                acked: ((0, 0), COMMAND_APPLIED),
                held: None,
                name: name_of(&e.name),
                topics: topic(&svc(&e.name, "state")?).zip(topic(&svc(&e.name, "command")?)),
                in_flight: None,
            });
        }
        let mut cameras = Vec::new();
        for e in &inv.cameras {
            let dev = cell.camera(&e.name)?;
            cameras.push(CameraPort {
                task: drivers.spawn(&e.name, dev)?,
                grab_sub: ipc.subscriber(&svc(&e.name, "grab")?)?,
                image_pub: ipc.image_publisher(&svc(&e.name, "image")?)?,
                held: None,
                in_flight: None,
                name: name_of(&e.name),
                topics: topic(&svc(&e.name, "grab")?).zip(topic(&svc(&e.name, "image")?)),
            });
        }
        let mut inputs = Vec::new();
        for n in estop_inputs {
            inputs.push((name_of(n), SimEStopInput::new(n)));
        }
        let estop_name = svc("daemon", "estop")?;
        let mut tool_poses = Vec::new();
        if sim_control {
            for a in &arms {
                let service = svc(&names[a.name], "sim_tool_pose")?;
                tool_poses.push((a.name, ipc.publisher(&service)?));
            }
        }
        Ok(Self {
            driver_rt: drivers.report(),
            details: vec![None; names.len()],
            names,
            arms,
            forces,
            cobot,
            projectors,
            projector_io,
            pan_tilts,
            cameras,
            reply_wait,
            grab_wait: reply_wait.max(Duration::from_secs(1)),
            transition_wait,
            buses,
            driver_deadline: driver_deadline.max(1),
            heartbeat_sub: ipc.subscriber(&svc("controller", "heartbeat")?)?,
            safety_pub: ipc.publisher(&svc("daemon", "safety")?)?,
            stats_pub: ipc.publisher(&svc("daemon", "loop_stats")?)?,
            info_pub: ipc.publisher(&svc("daemon", "info")?)?,
            refused: 0,
            ipc_errors: 0,
            last_controller: 0,
            control_sub: if sim_control {
                let name = svc("daemon", "sim_control")?;
                Some((ipc.subscriber(&name)?, topic(&name)))
            } else {
                None
            },
            safety_topic: topic(&svc("daemon", "safety")?),
            estop_sub: ipc.subscriber(&estop_name)?,
            estop_topic: topic(&estop_name),
            console_estop: false,
            estop_inputs: inputs,
            cycle_done_sub: if lockstep {
                Some(ipc.subscriber(&svc("controller", "cycle_done")?)?)
            } else {
                None
            },
            tool_poses,
            safe_orders: Vec::new(),
            rec: recorder,
            now_ns: 0,
        })
    }

    /// Reads every device (each through its driver task) and publishes
    /// its sample; marks failures, dead and late drivers.
    fn sense(&mut self, cycle: u64, faults: &mut Vec<FaultMark>) {
        self.safe_orders(cycle);
        self.enabling(cycle, faults);
        let busy = self.busy();
        let deadline = Instant::now() + self.reply_wait;
        for a in self.arms.iter_mut().filter(|a| !busy[a.name]) {
            let dof = a.dof;
            a.task.submit(cycle, move |d| {
                let mut st = vec![
                    JointState {
                        stamp: Timestamp::ZERO,
                        position: 0.0,
                        velocity: 0.0,
                        effort: 0.0,
                    };
                    dof
                ];
                d.joint_states(&mut st)
                    .map(|()| Reply::Joints(st))
                    .map_err(|e| fail(&e))
            });
        }
        for f in self.forces.iter_mut().filter(|f| !busy[f.name]) {
            f.task
                .submit(cycle, |d| d.read().map(Reply::Wrench).map_err(|e| fail(&e)));
        }
        if let Some(c) = &mut self.cobot {
            for (_, w) in c.wheels.iter_mut().filter(|(n, _)| !busy[*n]) {
                w.submit(cycle, |d| d.state().map(Reply::Wheel).map_err(|e| fail(&e)));
            }
            if let Some((_, cyl)) = c.cylinder.as_mut().filter(|(n, _)| !busy[*n]) {
                cyl.submit(cycle, |d| {
                    d.state().map(Reply::Cylinder).map_err(|e| fail(&e))
                });
            }
        }
        for p in self.pan_tilts.iter_mut().filter(|p| !busy[p.name]) {
            p.task.submit(cycle, |d| {
                d.state().map(Reply::PanTilt).map_err(|e| fail(&e))
            });
        }
        for (_, p) in self.projectors.iter_mut().filter(|(n, _)| !busy[*n]) {
            p.submit(cycle, |d| {
                d.is_enabled().map(Reply::Enabled).map_err(|e| fail(&e))
            });
        }
        for a in self.arms.iter_mut().filter(|a| !busy[a.name]) {
            match a.task.wait(deadline) {
                Poll::Ready(Ok(Reply::Joints(states))) => {
                    let m = JointStatesMsg::new(cycle, &states);
                    rec(&mut self.rec, a.topics.map(|t| t.0), self.now_ns, &m);
                    if a.states_pub.publish(m).is_err() {
                        self.ipc_errors += 1;
                    }
                    if !a.tool.publish(cycle, &states) {
                        self.ipc_errors += 1;
                    }
                }
                Poll::Ready(Err((kind, e))) => mark(faults, &mut self.details, kind, a.name, e),
                _ => {}
            }
        }
        for f in self.forces.iter_mut().filter(|f| !busy[f.name]) {
            match f.task.wait(deadline) {
                Poll::Ready(Ok(Reply::Wrench(s))) => {
                    let (tare, error) = f.tare_acked;
                    let m = ForceSampleMsg::new(cycle, &s).with_tare(tare, error);
                    rec(&mut self.rec, f.topic, self.now_ns, &m);
                    if f.wrench_pub.publish(m).is_err() {
                        self.ipc_errors += 1;
                    }
                }
                Poll::Ready(Err((kind, e))) => mark(faults, &mut self.details, kind, f.name, e),
                _ => {}
            }
        }
        if let Some(c) = &mut self.cobot {
            let mut m = WheelStatesMsg::empty(cycle);
            let mut complete = true;
            for (i, (name, w)) in c.wheels.iter_mut().enumerate() {
                if busy[*name] {
                    complete = false;
                    continue;
                }
                match w.wait(deadline) {
                    Poll::Ready(Ok(Reply::Wheel(s))) => {
                        m.angle[i] = s.angle;
                        m.rate[i] = s.rate;
                        m.stamp_ns = s.stamp.as_nanos();
                        m.count += 1;
                    }
                    Poll::Ready(Err((kind, e))) => mark(faults, &mut self.details, kind, *name, e),
                    _ => complete = false,
                }
            }
            if let Some((name, cyl)) = c.cylinder.as_mut().filter(|(n, _)| !busy[*n]) {
                match cyl.wait(deadline) {
                    Poll::Ready(Ok(Reply::Cylinder(s))) => {
                        m.cylinder_angle = s.angle;
                        m.cylinder_velocity = s.velocity;
                    }
                    Poll::Ready(Err((kind, e))) => mark(faults, &mut self.details, kind, *name, e),
                    _ => complete = false,
                }
            }
            // A wheel whose driver did not answer leaves no hole in the
            // message: the message of this cycle is not sent.
            if complete {
                rec(&mut self.rec, c.topics.map(|t| t.0), self.now_ns, &m);
                if c.states_pub.publish(m).is_err() {
                    self.ipc_errors += 1;
                }
            }
        }
        for p in self.pan_tilts.iter_mut().filter(|p| !busy[p.name]) {
            match p.task.wait(deadline) {
                Poll::Ready(Ok(Reply::PanTilt(st))) => {
                    let m = PanTiltStateMsg::new(cycle, &st, p.acked.0, p.acked.1);
                    rec(&mut self.rec, p.topics.map(|t| t.0), self.now_ns, &m);
                    if p.state_pub.publish(m).is_err() {
                        self.ipc_errors += 1;
                    }
                }
                Poll::Ready(Err((kind, e))) => mark(faults, &mut self.details, kind, p.name, e),
                _ => {}
            }
        }
        for ((name, p), io) in self.projectors.iter_mut().zip(&self.projector_io) {
            if busy[*name] {
                continue;
            }
            match p.wait(deadline) {
                Poll::Ready(Ok(Reply::Enabled(on))) => {
                    let m = ProjectorStateMsg::new(cycle, self.now_ns, on, io.acked.0, io.acked.1);
                    rec(&mut self.rec, io.topics.map(|t| t.0), self.now_ns, &m);
                    if io.state_pub.publish(m).is_err() {
                        self.ipc_errors += 1;
                    }
                }
                Poll::Ready(Err((kind, e))) => mark(faults, &mut self.details, kind, *name, e),
                _ => {}
            }
        }
        self.driver_faults(cycle, faults);
        if let Some((_, rx)) = &self.buses {
            while let Ok(device) = rx.try_recv() {
                faults.push(FaultMark::Dead(device));
            }
        }
    }

    /// Takes the tare requests (`<sensor>/tare`): a sensor the armed
    /// controller asked to tare is tared through its driver task, re-read
    /// and the cycle's sample published again, tared, acknowledging the
    /// request (its controller id and sequence, kept in every later
    /// sample; a failed tare is acknowledged as failed by the next
    /// sample); requests from anyone else are refused.
    fn tares(&mut self, cycle: u64, armed: Option<u64>, faults: &mut Vec<FaultMark>) {
        let deadline = Instant::now() + self.reply_wait;
        for f in &mut self.forces {
            let mut asked = f.tare_held.take();
            loop {
                match f.tare_sub.next() {
                    Ok(Some(m)) => {
                        rec(&mut self.rec, f.tare_topic, self.now_ns, &m);
                        if armed == Some(m.controller_id) {
                            // One tare answers them all: the newest's.
                            asked = Some((m.controller_id, m.sequence));
                        } else {
                            self.refused += 1;
                        }
                    }
                    Ok(None) => break,
                    Err(_) => {
                        self.ipc_errors += 1;
                        break;
                    }
                }
            }
            // A tare on its way: taken when it is there (one asked for
            // meanwhile waits for it); given up on after the transition
            // wait.
            let (reply, who) = if let Some((since, who)) = f.tare_in_flight {
                match f.task.try_take() {
                    Poll::Pending if since.elapsed() < self.transition_wait => {
                        f.tare_held = asked;
                        continue;
                    }
                    reply => {
                        f.tare_in_flight = None;
                        f.tare_held = asked;
                        (reply, who)
                    }
                }
            } else {
                let Some(who) = asked else {
                    continue;
                };
                // This cycle's read may still be owed (its reply is
                // dropped); a driver still busy gets the tare next cycle.
                if !f.task.wait_owed(deadline) {
                    f.tare_held = Some(who);
                    continue;
                }
                if !f.task.submit(cycle, |d| {
                    d.tare()
                        .map_err(|e| fail(&e))
                        .and_then(|()| d.read().map(Reply::Wrench).map_err(|e| fail(&e)))
                }) {
                    continue;
                }
                let reply = f.task.wait(deadline);
                if matches!(reply, Poll::Pending) {
                    f.tare_in_flight = Some((Instant::now(), who));
                    continue;
                }
                (reply, who)
            };
            match reply {
                Poll::Ready(Ok(Reply::Wrench(s))) => {
                    f.tare_acked = (who, COMMAND_APPLIED);
                    let m = ForceSampleMsg::new(cycle, &s).with_tare(who, COMMAND_APPLIED);
                    rec(&mut self.rec, f.topic, self.now_ns, &m);
                    if f.wrench_pub.publish(m).is_err() {
                        self.ipc_errors += 1;
                    }
                }
                Poll::Ready(Err((kind, e))) => {
                    // Acknowledged as failed by the next sample.
                    f.tare_acked = (who, COMMAND_FAILED);
                    mark(faults, &mut self.details, kind, f.name, e);
                }
                _ => {}
            }
        }
    }

    /// Takes the armed controller's pan/tilt and projector commands and
    /// camera grabs, in that order, and applies each through its driver
    /// task at once (as a device call in process): after a command the
    /// device's state is published again acknowledging it
    /// (`command_sequence`, `command_error`); a grab's frame is written
    /// into a loaned image sample and sent (a failed grab: a header with
    /// `error` set). Requests from anyone else are refused.
    fn requests(&mut self, cycle: u64, armed: Option<u64>, faults: &mut Vec<FaultMark>) {
        let deadline = Instant::now() + self.reply_wait;
        for p in &mut self.pan_tilts {
            // A command on its way: taken when it is there (the next
            // commands wait for it); given up on after the transition wait.
            if let Some((cmd, since)) = p.in_flight {
                let reply = match p.task.try_take() {
                    Poll::Pending if since.elapsed() < self.transition_wait => continue,
                    other => other,
                };
                p.in_flight = None;
                let out = SwitchOut {
                    rec: &mut self.rec,
                    faults,
                    details: &mut self.details,
                    refused: &mut self.refused,
                    ipc_errors: &mut self.ipc_errors,
                    cycle,
                    now_ns: self.now_ns,
                };
                p.answer(&cmd, reply, out);
            }
            loop {
                // A request held back (its driver was busy) goes first.
                let cmd = match p.held.take() {
                    Some(m) => m,
                    None => match p.command_sub.next() {
                        Ok(Some(m)) => {
                            rec(&mut self.rec, p.topics.map(|t| t.1), self.now_ns, &m);
                            m
                        }
                        Ok(None) => break,
                        Err(_) => {
                            self.ipc_errors += 1;
                            break;
                        }
                    },
                };
                if armed != Some(cmd.controller_id) {
                    self.refused += 1;
                    continue;
                }
                // This cycle's read may still be owed (its reply is
                // dropped); a driver still busy gets the request next time.
                if !p.task.wait_owed(deadline) {
                    p.held = Some(cmd);
                    break;
                }
                let pair = PanTiltPair::new(cmd.pan, cmd.tilt);
                let op = cmd.op;
                if !p.task.submit(cycle, move |d| {
                    let r = match op {
                        PANTILT_MOVE_TO => d.move_to(pair),
                        PANTILT_MOVE_BY => d.move_by(pair),
                        PANTILT_HALT => d.halt(),
                        _ => return Ok(Reply::Commanded(false, None)),
                    };
                    let applied = r.is_ok();
                    d.state()
                        .map(|st| Reply::Commanded(applied, Some(st)))
                        .map_err(|e| fail(&e))
                }) {
                    continue;
                }
                let reply = p.task.wait(deadline);
                if matches!(reply, Poll::Pending) {
                    p.in_flight = Some((cmd, Instant::now()));
                    break;
                }
                let out = SwitchOut {
                    rec: &mut self.rec,
                    faults,
                    details: &mut self.details,
                    refused: &mut self.refused,
                    ipc_errors: &mut self.ipc_errors,
                    cycle,
                    now_ns: self.now_ns,
                };
                p.answer(&cmd, reply, out);
            }
        }
        for ((name, p), io) in self.projectors.iter_mut().zip(&mut self.projector_io) {
            // A switch on its way: taken when it is there (the next
            // commands wait for it); given up on after the transition wait.
            if let Some((cmd, since)) = io.in_flight {
                let reply = match p.try_take() {
                    Poll::Pending if since.elapsed() < self.transition_wait => continue,
                    other => other,
                };
                io.in_flight = None;
                let out = SwitchOut {
                    rec: &mut self.rec,
                    faults,
                    details: &mut self.details,
                    refused: &mut self.refused,
                    ipc_errors: &mut self.ipc_errors,
                    cycle,
                    now_ns: self.now_ns,
                };
                io.answer(*name, &cmd, reply, out);
            }
            loop {
                // A request held back (its driver was busy) goes first.
                let cmd = match io.held.take() {
                    Some(m) => m,
                    None => match io.command_sub.next() {
                        Ok(Some(m)) => {
                            rec(&mut self.rec, io.topics.map(|t| t.1), self.now_ns, &m);
                            m
                        }
                        Ok(None) => break,
                        Err(_) => {
                            self.ipc_errors += 1;
                            break;
                        }
                    },
                };
                if armed != Some(cmd.controller_id) {
                    self.refused += 1;
                    continue;
                }
                // This cycle's read may still be owed (its reply is
                // dropped); a driver still busy gets the request next time.
                if !p.wait_owed(deadline) {
                    io.held = Some(cmd);
                    break;
                }
                let on = cmd.enabled != 0;
                if !p.submit(cycle, move |d| {
                    let applied = d.set_enabled(on).is_ok();
                    d.is_enabled()
                        .map(|now| Reply::Switched(applied, now))
                        .map_err(|e| fail(&e))
                }) {
                    continue;
                }
                let reply = p.wait(deadline);
                if matches!(reply, Poll::Pending) {
                    io.in_flight = Some((cmd, Instant::now()));
                    break;
                }
                let out = SwitchOut {
                    rec: &mut self.rec,
                    faults,
                    details: &mut self.details,
                    refused: &mut self.refused,
                    ipc_errors: &mut self.ipc_errors,
                    cycle,
                    now_ns: self.now_ns,
                };
                io.answer(*name, &cmd, reply, out);
            }
        }
        let grab_deadline = Instant::now() + self.grab_wait;
        // In lockstep the loop waits for a grab (the clock holds anyway);
        // free-running it submits the grab and takes the frame in a later
        // cycle, so a grab never stalls the loop.
        let lockstep = self.cycle_done_sub.is_some();
        for c in &mut self.cameras {
            if let Some((who, since)) = c.in_flight {
                let reply = match c.task.try_take() {
                    Poll::Pending if since.elapsed() < self.grab_wait => continue,
                    // Given up on: answered as failed; the driver stays
                    // busy until it answers.
                    Poll::Pending => Poll::Idle,
                    other => other,
                };
                c.in_flight = None;
                let mut out = GrabOut {
                    rec: &mut self.rec,
                    faults,
                    details: &mut self.details,
                    names: &self.names,
                    ipc_errors: &mut self.ipc_errors,
                    cycle,
                    now_ns: self.now_ns,
                };
                out.answer(c, reply, who);
            }
            loop {
                // A request held back (its driver was busy) goes first.
                let g = match c.held.take() {
                    Some(m) => m,
                    None => match c.grab_sub.next() {
                        Ok(Some(m)) => {
                            rec(&mut self.rec, c.topics.map(|t| t.0), self.now_ns, &m);
                            m
                        }
                        Ok(None) => break,
                        Err(_) => {
                            self.ipc_errors += 1;
                            break;
                        }
                    },
                };
                if armed != Some(g.controller_id) {
                    self.refused += 1;
                    continue;
                }
                // This cycle's read may still be owed (its reply is
                // dropped); a driver still busy gets the request next time.
                if !c.task.wait_owed(deadline) {
                    c.held = Some(g);
                    break;
                }
                let who = (g.controller_id, g.sequence);
                let submitted = c.task.submit(cycle, |d| {
                    d.capture()
                        .map(|f| Reply::Frame(f.to_owned_frame()))
                        .map_err(|e| fail(&e))
                });
                if submitted && !lockstep {
                    c.in_flight = Some((who, Instant::now()));
                    break;
                }
                let reply = if submitted {
                    c.task.wait(grab_deadline)
                } else {
                    Poll::Idle
                };
                let mut out = GrabOut {
                    rec: &mut self.rec,
                    faults,
                    details: &mut self.details,
                    names: &self.names,
                    ipc_errors: &mut self.ipc_errors,
                    cycle,
                    now_ns: self.now_ns,
                };
                out.answer(c, reply, who);
            }
        }
    }

    /// Publishes every arm's ground-truth tool pose (`<arm>/sim_tool_pose`,
    /// with `--sim-control` only) at this cycle's sensing instant.
    fn tool_poses(&mut self, cell: &SimCellHandle, cycle: u64) {
        for (name, p) in &self.tool_poses {
            let Ok(pose) = cell.sim().arm_tool_pose(&self.names[*name]) else {
                self.ipc_errors += 1;
                continue;
            };
            let t = pose.translation.vector;
            let q = pose.rotation.coords;
            let m = SimToolPoseMsg::new(cycle, self.now_ns, [t.x, t.y, t.z], [q.x, q.y, q.z, q.w]);
            if p.publish(m).is_err() {
                self.ipc_errors += 1;
            }
        }
    }

    /// Marks every dead driver task, and every one late by the deadline.
    fn driver_faults(&mut self, cycle: u64, faults: &mut Vec<FaultMark>) {
        let dl = (self.driver_deadline, self.reply_wait);
        // A driver busy with an enable or a safe-state order is watched by
        // `enabling` or `safe_orders` (its reply is taken there, and its
        // bound is the transition wait).
        let busy = self.busy();
        for a in self.arms.iter_mut().filter(|a| !busy[a.name]) {
            task_fault(&mut a.task, a.name, cycle, dl, faults);
        }
        for f in self.forces.iter_mut().filter(|f| !busy[f.name]) {
            task_fault(&mut f.task, f.name, cycle, dl, faults);
        }
        if let Some(c) = &mut self.cobot {
            for (name, w) in c.wheels.iter_mut().filter(|(n, _)| !busy[*n]) {
                task_fault(w, *name, cycle, dl, faults);
            }
            if let Some((name, cyl)) = c.cylinder.as_mut().filter(|(n, _)| !busy[*n]) {
                task_fault(cyl, *name, cycle, dl, faults);
            }
        }
        for (name, p) in self.projectors.iter_mut().filter(|(n, _)| !busy[*n]) {
            task_fault(p, *name, cycle, dl, faults);
        }
        for p in self.pan_tilts.iter_mut().filter(|p| !busy[p.name]) {
            task_fault(&mut p.task, p.name, cycle, dl, faults);
        }
        // A camera is only asked on a grab: its driver is checked for its
        // death only (with a grab in flight, by taking its answer, which
        // `check` would drop).
        for c in &mut self.cameras {
            if c.in_flight.is_none() {
                c.task.check();
            }
            if c.task.dead().is_some() {
                faults.push(FaultMark::Dead(c.name));
            }
        }
    }

    /// The newest fresh heartbeat, if any.
    fn heartbeat(&mut self) -> Option<Heartbeat> {
        match self.heartbeat_sub.latest() {
            Ok(m) => m.map(|m| {
                self.last_controller = m.controller_id;
                Heartbeat {
                    controller_id: m.controller_id,
                    sequence: m.sequence,
                    arm_epoch: m.arm_epoch,
                }
            }),
            Err(_) => {
                self.ipc_errors += 1;
                None
            }
        }
    }

    /// The engaged E-stop's source, if any: the console's latched request
    /// (`daemon/estop`), else the first active E-stop input. An input that
    /// cannot be read counts as engaged.
    fn estop(&mut self) -> Option<String> {
        loop {
            match self.estop_sub.next() {
                Ok(Some(m)) => {
                    rec(&mut self.rec, self.estop_topic, self.now_ns, &m);
                    match m.op {
                        ESTOP_ENGAGE => self.console_estop = true,
                        ESTOP_RESET => self.console_estop = false,
                        _ => self.refused += 1,
                    }
                }
                Ok(None) => break,
                Err(_) => {
                    self.ipc_errors += 1;
                    break;
                }
            }
        }
        if self.console_estop {
            return Some("console".to_owned());
        }
        for (name, input) in &mut self.estop_inputs {
            if input.is_active().unwrap_or(true) {
                return Some(format!("input {}", self.names[*name]));
            }
        }
        None
    }

    /// Lockstep: whether `controller` has sent `cycle_done` for `cycle`
    /// (or later); drains the service.
    fn cycle_done(&mut self, controller: u64, cycle: u64) -> bool {
        let Some(sub) = &self.cycle_done_sub else {
            return false;
        };
        let mut done = false;
        loop {
            match sub.next() {
                Ok(Some(m)) => done |= m.controller_id == controller && m.cycle >= cycle,
                Ok(None) => return done,
                Err(_) => {
                    self.ipc_errors += 1;
                    return done;
                }
            }
        }
    }

    /// Hands the newest sample of every stream to subscribers that joined
    /// since it was published (the lockstep loop holding a cycle).
    fn refresh_connections(&mut self) {
        let mut ok = self.safety_pub.update_connections() & self.stats_pub.update_connections();
        ok &= self.info_pub.update_connections();
        for a in &self.arms {
            ok &= a.states_pub.update_connections() & a.tool.publisher.update_connections();
        }
        for f in &self.forces {
            ok &= f.wrench_pub.update_connections();
        }
        if let Some(c) = &self.cobot {
            ok &= c.states_pub.update_connections();
        }
        for (_, p) in &self.tool_poses {
            ok &= p.update_connections();
        }
        for p in &self.pan_tilts {
            ok &= p.state_pub.update_connections();
        }
        for p in &self.projector_io {
            ok &= p.state_pub.update_connections();
        }
        for c in &self.cameras {
            ok &= c.image_pub.update_connections();
        }
        if !ok {
            self.ipc_errors += 1;
        }
    }

    /// Drives stopped, wheels φ = 0, cylinder stopped, projectors off.
    /// Every device is asked even when one fails; failures (and drivers
    /// that cannot take the order: dead or hung) are reported. The orders
    /// are confirmed up to `wait`: in the loop the reply wait (a real
    /// drive's quick stop takes a bus cycle, a projector's switch an
    /// exchange with its node), the rest followed by [`Self::safe_orders`]
    /// in the next cycles (a driver still busy with the cycle's read takes
    /// its order then); at start and stop the transition wait.
    fn apply_safe_state(&mut self, cycle: u64, wait: Duration) {
        let mut out = std::io::stderr();
        let mut targets = Vec::new();
        for (i, a) in self.arms.iter_mut().enumerate() {
            // An enable on its way: the job quick-stops the drives when it
            // returns (and `enabling` again when it takes the reply).
            if let Some(e) = &a.enabling
                && e.submitted
                && e.failed.is_none()
            {
                e.cancel.store(true, Ordering::Release);
                err(
                    &mut out,
                    format_args!(
                        "safe state: `{}` is being enabled: quick-stopped when its enable returns",
                        self.names[a.name]
                    ),
                );
                continue;
            }
            a.enabling = None;
            targets.push((a.name, SafeTarget::Arm(i)));
        }
        if let Some(c) = &self.cobot {
            for (i, (name, _)) in c.wheels.iter().enumerate() {
                targets.push((*name, SafeTarget::Wheel(i)));
            }
            if let Some((name, _)) = &c.cylinder {
                targets.push((*name, SafeTarget::Cylinder));
            }
        }
        for (i, (name, _)) in self.projectors.iter().enumerate() {
            targets.push((*name, SafeTarget::Projector(i)));
        }
        for (i, p) in self.pan_tilts.iter().enumerate() {
            targets.push((p.name, SafeTarget::PanTilt(i)));
        }
        // Orders of an earlier entry still owed are replaced (a driver
        // still busy with one takes the new one when it answers).
        self.safe_orders.clear();
        let now = Instant::now();
        for (name, target) in targets {
            let submitted = self.submit_order(target, cycle);
            self.safe_orders.push(SafeOrder {
                name,
                target,
                submitted,
                since: now,
            });
        }
        let deadline = Instant::now() + wait;
        let mut orders = core::mem::take(&mut self.safe_orders);
        orders.retain(|o| {
            if !o.submitted {
                return true;
            }
            match self.take_order(o.target, Some(deadline)) {
                Poll::Pending => true,
                reply => {
                    report_order(&self.names[o.name], reply, &mut out);
                    false
                }
            }
        });
        if wait >= self.transition_wait {
            for o in orders.drain(..) {
                report_order(&self.names[o.name], Poll::Pending, &mut out);
            }
        }
        self.safe_orders = orders;
    }

    /// Follows the safe state's orders not confirmed yet (every cycle,
    /// before the reads; never blocks): submits one its driver was too
    /// busy to take, takes a reply that is there; reports failures, and
    /// orders not taken or confirmed within the transition wait.
    fn safe_orders(&mut self, cycle: u64) {
        if self.safe_orders.is_empty() {
            return;
        }
        let mut out = std::io::stderr();
        let mut orders = core::mem::take(&mut self.safe_orders);
        orders.retain_mut(|o| {
            if !o.submitted {
                o.submitted = self.submit_order(o.target, cycle);
            }
            let reply = if o.submitted {
                self.take_order(o.target, None)
            } else {
                Poll::Pending
            };
            match reply {
                Poll::Pending if o.since.elapsed() <= self.transition_wait => true,
                reply => {
                    report_order(&self.names[o.name], reply, &mut out);
                    false
                }
            }
        });
        self.safe_orders = orders;
    }

    /// Per device (name index): its driver is busy with an arm's enable
    /// or a safe-state order, whose reply is taken by `enabling` or
    /// `safe_orders`: not read (nor checked) meanwhile.
    fn busy(&self) -> Vec<bool> {
        let mut busy = vec![false; self.names.len()];
        for o in &self.safe_orders {
            busy[o.name] = true;
        }
        for a in self.arms.iter().filter(|a| a.enabling.is_some()) {
            busy[a.name] = true;
        }
        for ((name, _), io) in self.projectors.iter().zip(&self.projector_io) {
            busy[*name] |= io.in_flight.is_some();
        }
        for p in self.pan_tilts.iter().filter(|p| p.in_flight.is_some()) {
            busy[p.name] = true;
        }
        for f in self.forces.iter().filter(|f| f.tare_in_flight.is_some()) {
            busy[f.name] = true;
        }
        busy
    }

    /// Submits the safe state's order to `target`'s driver.
    fn submit_order(&mut self, target: SafeTarget, cycle: u64) -> bool {
        match target {
            SafeTarget::Arm(i) => self.arms.get_mut(i).is_some_and(|a| {
                a.task.submit(cycle, |d| {
                    d.quick_stop().map(|()| Reply::Done).map_err(|e| fail(&e))
                })
            }),
            SafeTarget::Wheel(i) => self
                .cobot
                .as_mut()
                .and_then(|c| c.wheels.get_mut(i))
                .is_some_and(|(_, w)| {
                    w.submit(cycle, |d| {
                        d.command_angle(0.0)
                            .map(|()| Reply::Done)
                            .map_err(|e| fail(&e))
                    })
                }),
            SafeTarget::Cylinder => self
                .cobot
                .as_mut()
                .and_then(|c| c.cylinder.as_mut())
                .is_some_and(|(_, cyl)| {
                    cyl.submit(cycle, |d| {
                        d.command_velocity(0.0)
                            .map(|()| Reply::Done)
                            .map_err(|e| fail(&e))
                    })
                }),
            SafeTarget::Projector(i) => self.projectors.get_mut(i).is_some_and(|(_, p)| {
                p.submit(cycle, |d| {
                    d.set_enabled(false)
                        .map(|()| Reply::Done)
                        .map_err(|e| fail(&e))
                })
            }),
            SafeTarget::PanTilt(i) => self.pan_tilts.get_mut(i).is_some_and(|p| {
                p.task.submit(cycle, |d| {
                    d.halt().map(|()| Reply::Done).map_err(|e| fail(&e))
                })
            }),
        }
    }

    /// The reply to `target`'s order: waited for until `deadline`, or
    /// (`None`) taken if it is there.
    fn take_order(&mut self, target: SafeTarget, deadline: Option<Instant>) -> Poll<Outcome> {
        fn take<D: Send + 'static>(
            t: &mut DriverTask<D, Outcome>,
            deadline: Option<Instant>,
        ) -> Poll<Outcome> {
            match deadline {
                Some(at) => t.wait(at),
                None => t.try_take(),
            }
        }
        let polled = match target {
            SafeTarget::Arm(i) => self.arms.get_mut(i).map(|a| take(&mut a.task, deadline)),
            SafeTarget::Wheel(i) => self
                .cobot
                .as_mut()
                .and_then(|c| c.wheels.get_mut(i))
                .map(|(_, w)| take(w, deadline)),
            SafeTarget::Cylinder => self
                .cobot
                .as_mut()
                .and_then(|c| c.cylinder.as_mut())
                .map(|(_, cyl)| take(cyl, deadline)),
            SafeTarget::Projector(i) => self.projectors.get_mut(i).map(|(_, p)| take(p, deadline)),
            SafeTarget::PanTilt(i) => self
                .pan_tilts
                .get_mut(i)
                .map(|p| take(&mut p.task, deadline)),
        };
        polled.unwrap_or(Poll::Idle)
    }

    /// Powers the arms for the controller: each re-enabled holding
    /// position on its driver task. The loop waits for the enables up to
    /// the reply wait (a simulated arm's enable is immediate); a real
    /// drive's takes several bus cycles per joint and is taken in a later
    /// cycle by [`Self::enabling`], the cell arming meanwhile.
    fn arm_drives(&mut self, cycle: u64) {
        let deadline = Instant::now() + self.reply_wait;
        for a in &mut self.arms {
            let cancel = Arc::new(AtomicBool::new(false));
            let submitted = submit_enable(&mut a.task, cycle, &cancel);
            a.enabling = Some(Enabling {
                since: Instant::now(),
                cycle,
                submitted,
                cancel,
                failed: None,
            });
        }
        for a in &mut self.arms {
            let Some(e) = &mut a.enabling else { continue };
            if !e.submitted {
                continue;
            }
            match a.task.wait(deadline) {
                Poll::Ready(Ok(_)) => a.enabling = None,
                Poll::Ready(Err((_, text))) => e.failed = Some(text),
                // Taken (or found dead) by `enabling` in a later cycle.
                _ => {}
            }
        }
    }

    /// Whether the cell is still arming: an arm's enable is owed, or
    /// failed (the cell goes safe for it in this cycle).
    fn arming(&self) -> bool {
        self.arms
            .iter()
            .any(|a| a.enabling.as_ref().is_some_and(|e| !e.cancelled()))
    }

    /// Follows the arms' enables (every cycle, before the reads; never
    /// blocks): submits one its driver was too busy to take, takes a reply
    /// that is there, and marks a failed enable (`driver-dead`), a dead
    /// driver, and an enable not done within the transition wait
    /// (`driver-late`). An enable cancelled by the safe state is followed
    /// until it returns, the drives then quick-stopped again.
    fn enabling(&mut self, cycle: u64, faults: &mut Vec<FaultMark>) {
        for a in &mut self.arms {
            let Some(e) = &mut a.enabling else { continue };
            let name = a.name;
            if let Some(text) = &e.failed {
                self.details[name] = Some(format!("enabling failed: {text}"));
                faults.push(FaultMark::Dead(name));
                continue;
            }
            if !e.submitted {
                if e.cancelled() {
                    a.enabling = None;
                    continue;
                }
                e.submitted = submit_enable(&mut a.task, cycle, &e.cancel);
            }
            let reply = if e.submitted {
                a.task.try_take()
            } else if a.task.dead().is_some() {
                Poll::Dead
            } else {
                Poll::Pending
            };
            match reply {
                Poll::Ready(r) => {
                    if e.cancelled() {
                        a.enabling = None;
                        a.task.submit(cycle, |d| {
                            d.quick_stop().map(|()| Reply::Done).map_err(|e| fail(&e))
                        });
                    } else if let Err((_, text)) = r {
                        self.details[name] = Some(format!("enabling failed: {text}"));
                        e.failed = Some(text);
                        faults.push(FaultMark::Dead(name));
                    } else {
                        a.enabling = None;
                    }
                }
                Poll::Dead => {
                    a.enabling = None;
                    faults.push(FaultMark::Dead(name));
                }
                Poll::Idle => a.enabling = None,
                Poll::Pending => {
                    let waited = e.since.elapsed();
                    let cycles = cycle.saturating_sub(e.cycle);
                    if !e.cancelled()
                        && waited > self.transition_wait
                        && cycles >= self.driver_deadline
                    {
                        self.details[name] = Some(format!(
                            "enabling has not finished in {:.0} ms",
                            waited.as_secs_f64() * 1e3
                        ));
                        faults.push(FaultMark::Late(name, cycles));
                    }
                }
            }
        }
    }

    /// Drains the command services; while armed applies the newest command
    /// of the armed controller (clamped by the limit decorators), each
    /// through its driver task, and waits for them to be taken.
    fn command(&mut self, cycle: u64, armed: Option<u64>, faults: &mut Vec<FaultMark>) {
        let deadline = Instant::now() + self.reply_wait;
        let mut sent = Vec::new();
        for (i, a) in self.arms.iter_mut().enumerate() {
            let out = (&mut self.rec, &mut self.refused, &mut self.ipc_errors);
            let topic = a.topics.map(|t| t.1);
            let Some(cmd) = drain_armed(&a.command_sub, armed, topic, self.now_ns, out) else {
                continue;
            };
            let values = cmd.values().to_vec();
            let mode = cmd.mode;
            if a.task.submit(cycle, move |d| {
                let r = match mode {
                    ARM_MODE_VELOCITY => d.command_velocities(&values),
                    ARM_MODE_POSITION => d.command_positions(&values),
                    _ => Ok(()),
                };
                r.map(|()| Reply::Done).map_err(|e| fail(&e))
            }) {
                sent.push(i);
            }
        }
        let mut cobot_sent = false;
        if let Some(c) = &mut self.cobot {
            let out = (&mut self.rec, &mut self.refused, &mut self.ipc_errors);
            let topic = c.topics.map(|t| t.1);
            match drain_armed(&c.command_sub, armed, topic, self.now_ns, out) {
                None => {}
                Some(cmd) => {
                    if cmd.count as usize != c.wheels.len() {
                        self.refused += 1;
                    } else {
                        for (i, (_, w)) in c.wheels.iter_mut().enumerate() {
                            let angle = cmd.angle[i];
                            w.submit(cycle, move |d| {
                                d.command_angle(angle)
                                    .map(|()| Reply::Done)
                                    .map_err(|e| fail(&e))
                            });
                        }
                        if let Some((_, cyl)) = &mut c.cylinder {
                            let v = cmd.cylinder_velocity;
                            cyl.submit(cycle, move |d| {
                                d.command_velocity(v)
                                    .map(|()| Reply::Done)
                                    .map_err(|e| fail(&e))
                            });
                        }
                        cobot_sent = true;
                    }
                }
            }
        }
        for i in sent {
            let a = &mut self.arms[i];
            if let Poll::Ready(Err((kind, e))) = a.task.wait(deadline) {
                self.refused += 1;
                mark(faults, &mut self.details, kind, a.name, e);
            }
        }
        if cobot_sent && let Some(c) = &mut self.cobot {
            for (name, w) in &mut c.wheels {
                if let Poll::Ready(Err((kind, e))) = w.wait(deadline) {
                    self.refused += 1;
                    mark(faults, &mut self.details, kind, *name, e);
                }
            }
            if let Some((name, cyl)) = &mut c.cylinder
                && let Poll::Ready(Err((kind, e))) = cyl.wait(deadline)
            {
                self.refused += 1;
                mark(faults, &mut self.details, kind, *name, e);
            }
        }
    }
}

impl Daemon {
    /// Kills or hangs the driver task of `device`; whether there was one
    /// (idle) to sabotage.
    fn sabotage(&mut self, device: &str, kill: bool, cycle: u64) -> bool {
        let names = &self.names;
        let is = |i: usize| names[i] == device;
        if let Some(a) = self.arms.iter_mut().find(|a| is(a.name)) {
            return sabotage(&mut a.task, cycle, kill);
        }
        if let Some(f) = self.forces.iter_mut().find(|f| is(f.name)) {
            return sabotage(&mut f.task, cycle, kill);
        }
        if let Some(c) = &mut self.cobot {
            if let Some((_, w)) = c.wheels.iter_mut().find(|(n, _)| is(*n)) {
                return sabotage(w, cycle, kill);
            }
            if let Some((_, cyl)) = c.cylinder.as_mut().filter(|(n, _)| is(*n)) {
                return sabotage(cyl, cycle, kill);
            }
        }
        if let Some((_, p)) = self.projectors.iter_mut().find(|(n, _)| is(*n)) {
            return sabotage(p, cycle, kill);
        }
        if let Some(p) = self.pan_tilts.iter_mut().find(|p| is(p.name)) {
            return sabotage(&mut p.task, cycle, kill);
        }
        if let Some(c) = self.cameras.iter_mut().find(|c| is(c.name)) {
            return sabotage(&mut c.task, cycle, kill);
        }
        false
    }

    /// Applies the pending `daemon/sim_control` requests (with
    /// `--sim-control` only): a fault injected now, or the operator's push.
    fn sim_control(&mut self, cell: &SimCellHandle, cycle: u64) {
        let Some((sub, topic)) = &self.control_sub else {
            return;
        };
        let topic = *topic;
        let mut sabotaged = Vec::new();
        let mut out = std::io::stderr();
        loop {
            let m = match sub.next() {
                Ok(Some(m)) => m,
                Ok(None) => break,
                Err(_) => {
                    self.ipc_errors += 1;
                    break;
                }
            };
            rec(&mut self.rec, topic, self.now_ns, &m);
            let sim = cell.sim();
            match m.op {
                CONTROL_INJECT_FAULT => {
                    let kind = match m.fault {
                        FAULT_DISCONNECT => FaultKind::Disconnect,
                        FAULT_TIMEOUT => FaultKind::Timeout,
                        FAULT_STUCK => FaultKind::Stuck,
                        FAULT_NAN => FaultKind::Nan,
                        FAULT_DEVICE => FaultKind::DeviceFault { code: m.code },
                        other => {
                            err(&mut out, format_args!("sim control: unknown fault {other}"));
                            continue;
                        }
                    };
                    let device = m.device();
                    let spec = FaultSpec {
                        kind,
                        at: sim.now().as_secs_f64(),
                        duration: None,
                    };
                    match sim.inject(&device, spec) {
                        Ok(()) => err(
                            &mut out,
                            format_args!("sim control: injected {kind:?} into `{device}`"),
                        ),
                        Err(e) => err(
                            &mut out,
                            format_args!("sim control: injecting into `{device}`: {e}"),
                        ),
                    }
                }
                CONTROL_OPERATOR_PUSH => {
                    let w = nalgebra::Vector6::from_column_slice(&m.wrench);
                    if w.iter().all(|x| x.is_finite()) {
                        sim.set_operator_intent(OperatorIntent::Push(
                            hotcell_hal::force::Wrench::from_vector6(&w),
                        ));
                    } else {
                        err(
                            &mut out,
                            format_args!("sim control: non-finite push refused"),
                        );
                    }
                }
                CONTROL_OPERATOR_IDLE => sim.set_operator_intent(OperatorIntent::Idle),
                CONTROL_DRIVER_KILL | CONTROL_DRIVER_HANG => {
                    sabotaged.push((m.device(), m.op == CONTROL_DRIVER_KILL));
                }
                CONTROL_ESTOP_PRESS | CONTROL_ESTOP_RELEASE => {
                    let device = m.device();
                    match self.estop_inputs.iter().find(|(_, i)| i.name() == device) {
                        Some((_, i)) if m.op == CONTROL_ESTOP_PRESS => i.press(),
                        Some((_, i)) => i.release(),
                        None => err(
                            &mut out,
                            format_args!("sim control: no E-stop input `{device}`"),
                        ),
                    }
                }
                other => err(&mut out, format_args!("sim control: unknown op {other}")),
            }
        }
        for (device, kill) in sabotaged {
            let what = if kill { "killed" } else { "hung" };
            if self.sabotage(&device, kill, cycle) {
                err(
                    &mut out,
                    format_args!("sim control: {what} the driver task of `{device}`"),
                );
            } else {
                err(
                    &mut out,
                    format_args!("sim control: no idle driver task `{device}`"),
                );
            }
        }
    }
}

fn safety_message(s: &Supervisor, cycle: u64, last_controller: u64) -> SafetyStateMsg {
    match s.state() {
        SafetyState::Safe { trip, epoch } => SafetyStateMsg::new(
            cycle,
            SAFETY_SAFE,
            trip.reason.code(),
            trip.cycle,
            *epoch,
            last_controller,
            &format!("{}: {}", trip.reason, trip.detail),
        ),
        SafetyState::Armed { controller, since } => SafetyStateMsg::new(
            cycle,
            SAFETY_ARMED,
            0,
            *since,
            s.epoch(),
            *controller,
            &format!("armed by controller {controller:#x}"),
        ),
    }
}

/// The safety state while the armed controller's drives are enabled
/// (`SAFETY_ARMING`).
fn arming_message(s: &Supervisor, cycle: u64) -> SafetyStateMsg {
    let (controller, since) = match s.state() {
        SafetyState::Armed { controller, since } => (*controller, *since),
        SafetyState::Safe { .. } => (0, cycle),
    };
    SafetyStateMsg::new(
        cycle,
        SAFETY_ARMING,
        0,
        since,
        s.epoch(),
        controller,
        &format!("arming for controller {controller:#x}: enabling the drives"),
    )
}

/// The loop's state shared by the free-running and lockstep loops.
struct Core {
    sup: Supervisor,
    /// Armed, the drives still being enabled: nothing is commanded.
    arming: bool,
    stats: LoopStats,
    /// Faults of this cycle; faults found while commanding (next cycle's).
    faults: Vec<FaultMark>,
    pending: Vec<FaultMark>,
    safety: SafetyStateMsg,
    /// The supervisor counts executed cycles: a tick skipped by an overrun
    /// is counted in the statistics (misses), not as a cycle.
    cycle: u64,
    period_ns: u64,
    started: Instant,
    stop_after: Option<Duration>,
}

impl Core {
    /// Starts a cycle: the faults found while commanding the last one.
    fn begin(&mut self) {
        self.cycle += 1;
        self.faults.clear();
        self.faults.append(&mut self.pending);
    }

    /// Runs the supervisor on what this cycle saw and applies the
    /// transition (safe state, or powering the arms), recording and
    /// reporting it.
    fn supervise(
        &mut self,
        d: &mut Daemon,
        heartbeat: Option<Heartbeat>,
        estop: Option<&str>,
    ) -> Transition {
        // A safe cell does not arm while a driver is busy with an enable,
        // a safe-state order or a request (the device is not read
        // meanwhile, so its faults would go unseen).
        if !self.sup.is_armed() {
            for (i, busy) in d.busy().into_iter().enumerate() {
                if busy {
                    self.faults.push(FaultMark::Late(i, 0));
                }
            }
        }
        let marks: Vec<Fault<'_>> = self
            .faults
            .iter()
            .map(|&m| match m {
                FaultMark::Dead(i) => Fault::DriverDead {
                    device: d.names[i].as_str(),
                },
                FaultMark::Stale(i) => Fault::Stale {
                    device: d.names[i].as_str(),
                },
                FaultMark::Late(i, cycles) => Fault::DriverLate {
                    device: d.names[i].as_str(),
                    cycles,
                },
            })
            .collect();
        let input = CycleInput {
            heartbeat,
            estop,
            faults: &marks,
        };
        let transition = self.sup.step(self.cycle, &input);
        drop(marks);
        match transition {
            Transition::EnteredSafe => d.apply_safe_state(self.cycle, d.reply_wait),
            Transition::Armed => d.arm_drives(self.cycle),
            Transition::None => {}
        }
        // Armed once every drive is enabled: until then the cell is
        // arming, and the loop goes on at its period meanwhile.
        let arming = self.sup.is_armed() && d.arming();
        let armed_now = self.arming && !arming && self.sup.is_armed();
        self.arming = arming;
        if transition != Transition::None || armed_now {
            self.safety = if arming {
                arming_message(&self.sup, self.cycle)
            } else {
                safety_message(&self.sup, self.cycle, d.last_controller)
            };
            if transition == Transition::EnteredSafe {
                self.safety = self.safety.with_error(&trip_errors(&self.faults, d));
            }
            rec(&mut d.rec, d.safety_topic, d.now_ns, &self.safety);
            let mut o = std::io::stderr().lock();
            let _ = writeln!(
                o,
                "hotcell run: cycle {}: {}",
                self.cycle,
                self.safety.text()
            );
            if transition == Transition::EnteredSafe {
                for m in &self.faults {
                    let (FaultMark::Dead(i) | FaultMark::Stale(i)) = *m else {
                        continue;
                    };
                    if let (Some(name), Some(Some(text))) = (d.names.get(i), d.details.get(i)) {
                        let _ = writeln!(o, "hotcell run:   `{name}`: {text}");
                    }
                }
            }
        }
        transition
    }

    /// The armed controller (none while arming).
    const fn armed(&self) -> Option<u64> {
        match self.sup.state() {
            SafetyState::Armed { .. } if self.arming => None,
            SafetyState::Armed { controller, .. } => Some(*controller),
            SafetyState::Safe { .. } => None,
        }
    }

    /// Publishes the safety state (and every `STATS_EVERY` cycles, or on
    /// the first, the loop statistics).
    fn publish(&mut self, d: &mut Daemon) {
        self.safety.cycle = self.cycle;
        if d.safety_pub.publish(self.safety).is_err() {
            d.ipc_errors += 1;
        }
        if (self.cycle == 1 || self.cycle.is_multiple_of(STATS_EVERY))
            && d.stats_pub
                .publish(
                    LoopStatsMsg::new(self.cycle, self.period_ns, &self.stats.summary())
                        .with_mode(loop_mode(d)),
                )
                .is_err()
        {
            d.ipc_errors += 1;
        }
        // The run's facts, to subscribers that joined since.
        if self.cycle.is_multiple_of(STATS_EVERY) && !d.info_pub.update_connections() {
            d.ipc_errors += 1;
        }
    }

    /// Whether `--duration` has elapsed.
    fn timed_out(&self) -> bool {
        self.stop_after.is_some_and(|s| self.started.elapsed() >= s)
    }

    /// On SIGTERM/SIGINT (`terminate`) or `--duration`: the final safe
    /// state (reason shutdown), published; returns whether to stop.
    fn stopping(&mut self, d: &mut Daemon, terminate: bool) -> bool {
        let timed_out = self.timed_out();
        if !terminate && !timed_out {
            return false;
        }
        let why = if timed_out {
            "--duration elapsed"
        } else {
            "SIGTERM/SIGINT"
        };
        self.sup.trip(
            self.cycle,
            SafeReason::Shutdown,
            format!("daemon stopping ({why})"),
        );
        d.apply_safe_state(self.cycle, d.transition_wait);
        self.safety = safety_message(&self.sup, self.cycle, d.last_controller);
        rec(&mut d.rec, d.safety_topic, d.now_ns, &self.safety);
        let _ = d.safety_pub.publish(self.safety);
        let _ = d.stats_pub.publish(
            LoopStatsMsg::new(self.cycle, self.period_ns, &self.stats.summary())
                .with_mode(loop_mode(d)),
        );
        true
    }
}

/// The real-time loop: absolute deadlines at the cell's period; the
/// simulated cell (or a mixed cell's simulated part) follows real time
/// (every elapsed period, skipped or not).
fn free_running(
    core: &mut Core,
    d: &mut Daemon,
    host: &Host,
    period: Duration,
) -> anyhow::Result<()> {
    let mut lp = Periodic::new(MonotonicLoopClock, period)?;
    loop {
        let tick = lp.wait();
        core.stats.record(tick.lateness, tick.skipped);
        host.step(period.saturating_mul(u32::try_from(tick.periods()).unwrap_or(u32::MAX)));
        core.begin();
        d.now_ns = host.now_ns();
        if let Some(cell) = &host.sim {
            d.sim_control(cell, core.cycle);
        }
        let heartbeat = d.heartbeat();
        d.sense(core.cycle, &mut core.faults);
        if let Some(cell) = &host.sim {
            d.tool_poses(cell, core.cycle);
        }
        let estop = d.estop();
        core.supervise(d, heartbeat, estop.as_deref());
        d.command(core.cycle, core.armed(), &mut core.pending);
        d.tares(core.cycle, core.armed(), &mut core.pending);
        d.requests(core.cycle, core.armed(), &mut core.pending);
        core.publish(d);
        if core.stopping(d, ipc::termination_requested()) {
            return Ok(());
        }
    }
}

/// The lockstep loop (`--lockstep`). Cycle `k`: sense and publish every
/// sample of `k`, decide, publish the safety state of `k` (the controller's
/// go); wait for the armed controller's `cycle_done` of `k` (a controller
/// arming meanwhile is told at once, by the safety state of `k` again);
/// decide on the heartbeats seen; apply the commands; step the cell one
/// period. Until a controller first arms the cell it holds at cycle 1.
/// When the armed controller misses `timeout`, or the cell is safe after
/// having run, the loop goes on at about real time (one period per cycle)
/// until the controller catches up: a dead controller trips on its
/// heartbeat deadline, as in real-time mode.
fn lockstep(
    core: &mut Core,
    d: &mut Daemon,
    cell: &SimCellHandle,
    period: Duration,
    timeout: Duration,
) {
    let mut lagging = false;
    let mut ever_armed = false;
    loop {
        let cycle_start = Instant::now();
        core.begin();
        d.now_ns = cell.sim().now().as_nanos();
        d.sim_control(cell, core.cycle);
        d.sense(core.cycle, &mut core.faults);
        d.tool_poses(cell, core.cycle);
        let mut estop = d.estop();
        let mut heartbeat = d.heartbeat();
        if core.supervise(d, heartbeat.take(), estop.as_deref()) == Transition::Armed {
            ever_armed = true;
        }
        core.publish(d);
        // The controller's go: the loop statistics record, per cycle an
        // armed controller is waited for, the wall time from here to its
        // `cycle_done` (a wait that ends without it, a miss).
        let mut go = Instant::now();
        let mut deadline = match (core.armed().is_some(), lagging, ever_armed) {
            (true, false, _) => Some(cycle_start + timeout),
            (true, true, _) | (false, _, true) => Some(cycle_start + period),
            (false, _, false) => None,
        };
        let mut terminate = false;
        let mut refreshed = Instant::now();
        loop {
            if refreshed.elapsed() >= period {
                d.refresh_connections();
                refreshed = Instant::now();
            }
            d.tares(core.cycle, core.armed(), &mut core.pending);
            d.requests(core.cycle, core.armed(), &mut core.pending);
            if let Some(c) = core.armed()
                && d.cycle_done(c, core.cycle)
            {
                lagging = false;
                core.stats.record(go.elapsed(), 0);
                break;
            }
            // An E-stop while waiting ends the wait: the cycle's decision
            // trips the cell before any command is applied (and a cell
            // held safe does not arm).
            estop = d.estop();
            if estop.is_some() && core.armed().is_some() {
                break;
            }
            if let Some(h) = d.heartbeat() {
                if core.armed().is_none() {
                    if core.supervise(d, Some(h), estop.as_deref()) == Transition::Armed {
                        ever_armed = true;
                        lagging = false;
                        core.publish(d);
                        go = Instant::now();
                        deadline = Some(go + timeout);
                    }
                } else {
                    heartbeat = Some(h);
                }
            }
            if ipc::termination_requested() || core.timed_out() {
                terminate = true;
                break;
            }
            if deadline.is_some_and(|t| Instant::now() >= t) {
                lagging = core.armed().is_some();
                if lagging {
                    core.stats.record(go.elapsed(), 1);
                }
                break;
            }
            std::thread::sleep(Duration::from_micros(50));
        }
        core.supervise(d, heartbeat, estop.as_deref());
        d.command(core.cycle, core.armed(), &mut core.pending);
        if core.stopping(d, terminate) {
            return;
        }
        cell.sim().step(period);
    }
}

/// `hotcell run`.
pub(crate) fn run(args: &RunArgs) -> anyhow::Result<ExitCode> {
    let mut config = match config::load(&args.config) {
        Ok(c) => c,
        Err(e) => {
            let _ = writeln!(std::io::stderr(), "error: {e}");
            return Ok(ExitCode::from(BAD_CONFIG));
        }
    };
    if let Some(seed) = args.seed {
        config.cell.get_mut().seed = seed;
    }
    let period = match config.physics_step() {
        Ok(p) => p,
        Err(e) => {
            let _ = writeln!(std::io::stderr(), "error: {}", config.locate(e));
            return Ok(ExitCode::from(BAD_CONFIG));
        }
    };
    let real_cell = config.has_real_backends();
    if real_cell && (args.lockstep || args.sim_control) {
        let _ = writeln!(
            std::io::stderr(),
            "error: `{}` has real devices: --lockstep and --sim-control are for simulated cells only",
            config.name()
        );
        return Ok(ExitCode::from(BAD_CONFIG));
    }
    // A simulated cell, or every device opened with its driver (the
    // simulated ones from the simulator). A device that did not open
    // refuses the start: a cell is not armed without one of its drives.
    let (sim_cell, mut opened) = if real_cell {
        let opened = match real::open(&config) {
            Ok(c) => c,
            Err(e) => {
                let _ = writeln!(std::io::stderr(), "error: {e}");
                return Ok(ExitCode::from(BAD_CONFIG));
            }
        };
        let failed: Vec<_> = opened.failures().map(|(n, _)| n.to_owned()).collect();
        if !failed.is_empty() {
            let mut o = std::io::stderr().lock();
            for (name, e) in opened.failures() {
                err(
                    &mut o,
                    format_args!("`{name}` did not open: {}", real::error_chain(e)),
                );
            }
            err(
                &mut o,
                format_args!(
                    "refusing to start: {} of {} devices did not open ({}); `hotcell selftest` checks them",
                    failed.len(),
                    opened.inventory().len(),
                    failed.join(", ")
                ),
            );
            return Ok(ExitCode::FAILURE);
        }
        (opened.sim_handle().cloned(), Some(opened))
    } else {
        match cell::build_sim(&config) {
            Ok(c) => (Some(c), None),
            Err(e) => {
                let _ = writeln!(std::io::stderr(), "error: {e}");
                return Ok(ExitCode::from(BAD_CONFIG));
            }
        }
    };
    let inventory = match (&opened, &sim_cell) {
        (Some(r), _) => r.inventory().clone(),
        (None, Some(s)) => s.inventory().clone(),
        (None, None) => Inventory::default(),
    };
    let host = Host {
        sim: sim_cell,
        real_clock: opened.as_ref().map(RealCell::clock),
    };
    let cell_name = args
        .name
        .clone()
        .unwrap_or_else(|| config.name().to_owned());
    let ipc = Ipc::new(true).context("starting iceoryx2")?;
    // Installs the SIGINT/SIGTERM handler (reading clears nothing yet).
    let _ = ipc::termination_requested();
    let policy = recording::policy(args, config.recording.as_ref().map(|r| r.get_ref()));
    let record_path = recording::path(&policy, &cell_name)?;
    let recorder = match &record_path {
        Some(path) => {
            let mut r = Recorder::create_with(path, policy.compression)
                .with_context(|| format!("creating the recording {}", path.display()))?;
            if let Some(dir) = &policy.dir {
                recording::prune(dir, &cell_name, policy.keep, path);
            }
            writeln!(
                std::io::stdout(),
                "hotcell run: recording to {} ({} chunks)",
                path.display(),
                policy.compression
            )?;
            r.metadata(
                "hotcell-run",
                std::collections::BTreeMap::from([
                    ("cell".to_owned(), cell_name.clone()),
                    ("config".to_owned(), args.config.display().to_string()),
                    ("period_ns".to_owned(), period.as_nanos().to_string()),
                    ("seed".to_owned(), config.seed().to_string()),
                ]),
            )?;
            // A minute of messages at 1 kHz before one is dropped.
            Some(BackgroundRecorder::spawn(r, 1 << 18))
        }
        None => None,
    };
    let lockstep_timeout = if args.lockstep_timeout.is_finite() && args.lockstep_timeout > 0.0 {
        Duration::from_secs_f64(args.lockstep_timeout)
    } else {
        Duration::from_secs(1)
    };
    // Free-running, a phase waits up to half a period for its drivers;
    // in lockstep, up to the lockstep timeout (every command is applied
    // before the cell steps).
    let reply_wait = if args.lockstep {
        lockstep_timeout
    } else {
        period / 2
    };
    // A real cell's drives change state over a few bus cycles, and change
    // mode by an SDO exchange.
    let (transition_wait, driver_deadline) = if real_cell {
        let sdo_cycles = real::SDO_TIMEOUT.as_nanos() / period.as_nanos().max(1);
        (
            2 * real::SDO_TIMEOUT,
            args.driver_deadline.unwrap_or_else(|| {
                u64::try_from(sdo_cycles)
                    .unwrap_or(u64::MAX)
                    .saturating_add(2)
            }),
        )
    } else {
        (reply_wait, args.driver_deadline.unwrap_or(2))
    };
    quiet_driver_panics();
    let mut source = match (&mut opened, &host.sim) {
        (Some(r), _) => Source::Real(r),
        (None, Some(s)) => Source::Sim(s),
        (None, None) => anyhow::bail!("no cell was assembled"),
    };
    let mut d = Daemon::new(
        &mut source,
        &inventory,
        &ipc,
        &cell_name,
        recorder,
        args,
        (reply_wait, transition_wait, driver_deadline),
    )?;
    // The arms' tool poses are in the world frame of the config.
    for a in &config.arm {
        let a = a.get_ref();
        if let (Some(port), Ok(pose)) = (
            d.arms.iter_mut().find(|p| d.names[p.name] == a.name()),
            a.world_from_base(),
        ) {
            port.tool.world_from_base = pose;
        }
    }
    // The run's facts, once (the service's history for later clients).
    let info = ipc::DaemonInfoMsg::new(
        config.seed(),
        u64::try_from(period.as_nanos()).unwrap_or(u64::MAX),
        loop_mode(&d),
        if host.sim.is_some() {
            ipc::BACKENDS_SIM
        } else {
            0
        } | if real_cell { ipc::BACKENDS_REAL } else { 0 },
        if args.sim_control {
            ipc::INFO_SIM_CONTROL
        } else {
            0
        },
    );
    if d.info_pub.publish(info).is_err() {
        d.ipc_errors += 1;
    }
    let rt_report = rt::apply(RtRequest {
        fifo_priority: args.rt_priority,
        lock_memory: args.lock_memory,
    });
    // A device that faulted re-arms only once seen healthy for longer
    // than a late driver can hide its fault (the driver deadline).
    let sup = Supervisor::new(SupervisorConfig {
        heartbeat_deadline: args.heartbeat_deadline,
    })
    .with_fault_clearance(d.driver_deadline);
    d.apply_safe_state(0, d.transition_wait);
    {
        let mut o = std::io::stdout().lock();
        writeln!(
            o,
            "hotcell run: cell `{cell_name}`: {} devices{}, loop {:.0} Hz{}, heartbeat deadline {} cycles, driver deadline {} cycles",
            inventory.len(),
            match &opened {
                Some(r) => format!(" (real backends, {} CAN buses)", r.buses().len()),
                None => String::new(),
            },
            1.0 / period.as_secs_f64(),
            if args.lockstep {
                " (lockstep with the controller)"
            } else {
                ""
            },
            sup.config().heartbeat_deadline,
            d.driver_deadline
        )?;
        writeln!(o, "hotcell run: {rt_report}; {}", d.driver_rt)?;
        writeln!(o, "hotcell run: daemon/info: {}", info.describe())?;
        writeln!(
            o,
            "hotcell run: services hotcell/{cell_name}/<device>/<stream>; safe state, waiting for a controller"
        )?;
        o.flush()?;
    }
    let stop_after = args
        .duration
        .filter(|s| s.is_finite() && *s > 0.0)
        .map(Duration::from_secs_f64);
    let mut core = Core {
        safety: safety_message(&sup, 0, 0),
        sup,
        arming: false,
        stats: LoopStats::new(),
        faults: Vec::with_capacity(16),
        pending: Vec::with_capacity(16),
        cycle: 0,
        period_ns: u64::try_from(period.as_nanos()).unwrap_or(u64::MAX),
        started: Instant::now(),
        stop_after,
    };
    match &host.sim {
        Some(cell) if args.lockstep => lockstep(&mut core, &mut d, cell, period, lockstep_timeout),
        _ => free_running(&mut core, &mut d, &host, period)?,
    }
    let (cycle, stats) = (core.cycle, &core.stats);
    let s = stats.summary();
    if let Some(r) = d.rec.take() {
        let dropped = r.dropped();
        match r.finish() {
            Ok(n) => writeln!(
                std::io::stdout(),
                "hotcell run: recorded {n} messages ({dropped} dropped){}",
                record_path
                    .as_ref()
                    .and_then(|p| Some((p, std::fs::metadata(p).ok()?.len())))
                    .map(|(p, len)| format!(": {}, {:.1} MB", p.display(), len as f64 / 1e6))
                    .unwrap_or_default()
            )?,
            Err(e) => err(
                &mut std::io::stderr(),
                format_args!("recording: {}", anyhow::Error::from(e)),
            ),
        }
    }
    let (what, missed) = if loop_mode(&d) == LOOP_LOCKSTEP {
        ("controller wait per cycle", "lockstep timeouts")
    } else {
        ("lateness", "missed")
    };
    writeln!(
        std::io::stdout(),
        "hotcell run: stopped at cycle {cycle} in the safe state; {what} p50 {} p99 {} max {}, {} {missed}; {} commands refused, {} IPC errors",
        micros(s.p50),
        micros(s.p99),
        micros(s.max),
        s.misses,
        d.refused,
        d.ipc_errors
    )?;
    Ok(ExitCode::SUCCESS)
}

fn micros(ns: u64) -> String {
    format!("{:.1} µs", ns as f64 / 1e3)
}

/// `hotcell status`.
pub(crate) fn status(args: &StatusArgs) -> anyhow::Result<ExitCode> {
    let name = match &args.name {
        Some(n) => n.clone(),
        None => match config::load(&args.config) {
            Ok(c) => c.name().to_owned(),
            Err(e) => {
                let _ = writeln!(std::io::stderr(), "error: {e}");
                return Ok(ExitCode::from(BAD_CONFIG));
            }
        },
    };
    let ipc = Ipc::new(false).context("starting iceoryx2")?;
    let stats_sub =
        ipc.subscriber::<LoopStatsMsg>(&ipc::service_name(&name, "daemon", "loop_stats")?)?;
    let safety_sub =
        ipc.subscriber::<SafetyStateMsg>(&ipc::service_name(&name, "daemon", "safety")?)?;
    let info_sub =
        ipc.subscriber::<ipc::DaemonInfoMsg>(&ipc::service_name(&name, "daemon", "info")?)?;
    let timeout = Duration::from_secs_f64(if args.timeout.is_finite() && args.timeout > 0.0 {
        args.timeout
    } else {
        2.0
    });
    let started = Instant::now();
    let (mut stats, mut safety, mut info) = (None, None, None);
    let mut answered: Option<Instant> = None;
    while started.elapsed() < timeout {
        if let Some(m) = stats_sub.latest()? {
            stats = Some(m);
        }
        if let Some(m) = safety_sub.latest()? {
            safety = Some(m);
        }
        if let Some(m) = info_sub.latest()? {
            info = Some(m);
        }
        // The info comes with the statistics; a daemon without it (an
        // older build) is not waited for long.
        if stats.is_some() && safety.is_some() {
            let since = *answered.get_or_insert_with(Instant::now);
            if info.is_some() || since.elapsed() > Duration::from_millis(200) {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let mut o = std::io::stdout().lock();
    let (Some(st), Some(sf)) = (stats, safety) else {
        writeln!(
            o,
            "{name}: no daemon answered within {:.1} s (is `hotcell run` running?)",
            timeout.as_secs_f64()
        )?;
        return Ok(ExitCode::FAILURE);
    };
    let lockstep = st.mode == LOOP_LOCKSTEP;
    writeln!(
        o,
        "{name}: cycle {}, loop {:.0} Hz{}",
        sf.cycle.max(st.cycle),
        1e9 / st.period_ns.max(1) as f64,
        if lockstep {
            " of cell time, in lockstep with the controller"
        } else {
            ""
        }
    )?;
    match info {
        Some(i) => writeln!(o, "daemon: {}", i.describe())?,
        None => writeln!(o, "daemon: no run facts on daemon/info")?,
    }
    let (what, missed) = if lockstep {
        // No deadlines: the wall time each cycle waited for the armed
        // controller, and the waits it did not answer in time.
        (
            "controller wait per cycle",
            format!(
                "lockstep timeouts {} of {} cycles waited for",
                st.misses, st.samples
            ),
        )
    } else {
        (
            "lateness",
            format!("misses {} of {} ticks", st.misses, st.samples),
        )
    };
    writeln!(
        o,
        "{what}: p50 {}, p99 {}, p99.9 {}, max {}; {missed}",
        micros(st.p50_ns),
        micros(st.p99_ns),
        micros(st.p999_ns),
        micros(st.max_ns),
    )?;
    let state = match sf.state {
        SAFETY_ARMED => "ARMED",
        SAFETY_ARMING => "ARMING",
        _ => "SAFE",
    };
    let reason = SafeReason::from_code(sf.reason).map_or("-", SafeReason::as_str);
    writeln!(
        o,
        "safety: {state} (reason {reason}, since cycle {}, epoch {}): {}",
        sf.since_cycle,
        sf.epoch,
        sf.text()
    )?;
    let error = sf.error();
    if !error.is_empty() {
        writeln!(o, "error: {error}")?;
    }
    Ok(ExitCode::SUCCESS)
}

/// `hotcell estop [--reset]`: sends the console's E-stop request on
/// `daemon/estop` until the daemon has run two more cycles (the request is
/// idempotent), then prints the safety state.
pub(crate) fn estop(args: &EStopArgs) -> anyhow::Result<ExitCode> {
    let name = match &args.name {
        Some(n) => n.clone(),
        None => match config::load(&args.config) {
            Ok(c) => c.name().to_owned(),
            Err(e) => {
                let _ = writeln!(std::io::stderr(), "error: {e}");
                return Ok(ExitCode::from(BAD_CONFIG));
            }
        },
    };
    let ipc = Ipc::new(false).context("starting iceoryx2")?;
    let request = ipc.publisher::<EStopMsg>(&ipc::service_name(&name, "daemon", "estop")?)?;
    let safety_sub =
        ipc.subscriber::<SafetyStateMsg>(&ipc::service_name(&name, "daemon", "safety")?)?;
    let timeout = Duration::from_secs_f64(if args.timeout.is_finite() && args.timeout > 0.0 {
        args.timeout
    } else {
        2.0
    });
    let op = if args.reset {
        ESTOP_RESET
    } else {
        ESTOP_ENGAGE
    };
    let started = Instant::now();
    let (mut first, mut newest) = (None::<u64>, None::<SafetyStateMsg>);
    let mut sequence = 0;
    while started.elapsed() < timeout {
        sequence += 1;
        request.publish(EStopMsg::new(sequence, op))?;
        if let Some(m) = safety_sub.latest()? {
            first.get_or_insert(m.cycle);
            newest = Some(m);
        }
        if let (Some(f), Some(n)) = (first, newest)
            && n.cycle >= f + 2
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let what = if args.reset { "released" } else { "engaged" };
    let mut o = std::io::stdout().lock();
    match (first, newest) {
        (Some(f), Some(n)) if n.cycle >= f + 2 => {
            let state = match n.state {
                SAFETY_ARMED => "ARMED",
                SAFETY_ARMING => "ARMING",
                _ => "SAFE",
            };
            let reason = SafeReason::from_code(n.reason).map_or("-", SafeReason::as_str);
            writeln!(
                o,
                "{name}: console E-stop {what}; safety: {state} (reason {reason}, cycle {}): {}",
                n.cycle,
                n.text()
            )?;
            Ok(ExitCode::SUCCESS)
        }
        _ => {
            writeln!(
                o,
                "{name}: console E-stop request sent, but no daemon confirmed within {:.1} s (is `hotcell run` running?)",
                timeout.as_secs_f64()
            )?;
            Ok(ExitCode::FAILURE)
        }
    }
}

/// The recording policy of `hotcell run`: `--record FILE`, or one file
/// per run in a directory (`--record-dir DIR`, else the config's
/// `[recording] directory` when enabled) named by the cell and its start
/// time, the oldest pruned beyond `--record-keep` (else the config's
/// `keep`, else 50); `--no-record` wins.
mod recording {
    use std::path::{Path, PathBuf};
    use std::time::{SystemTime, UNIX_EPOCH};

    use anyhow::Context as _;
    use hotcell::config::{DEFAULT_RECORDING_KEEP, RecordingSection};
    use hotcell_runtime::record::Compression;

    use super::RunArgs;

    /// What a run records: the command line over the config.
    #[derive(Debug, Clone, PartialEq, Eq)]
    pub(super) struct Policy {
        /// `--record FILE`.
        pub(super) file: Option<PathBuf>,
        /// The directory of one file per run (none with `--record`).
        pub(super) dir: Option<PathBuf>,
        /// Recordings of the cell kept in `dir` (0: all).
        pub(super) keep: usize,
        /// The chunk compression.
        pub(super) compression: Compression,
    }

    /// The policy of `args` over the config's `[recording]` (`config`).
    pub(super) fn policy(args: &RunArgs, config: Option<&RecordingSection>) -> Policy {
        let file = args.record.clone().filter(|_| !args.no_record);
        let dir = match (&file, args.no_record) {
            (Some(_), _) | (None, true) => None,
            (None, false) => args.record_dir.clone().or_else(|| {
                config
                    .filter(|c| c.enabled)
                    .map(RecordingSection::directory)
            }),
        };
        Policy {
            file,
            dir,
            keep: args
                .record_keep
                .or_else(|| config.map(|c| *c.keep.get_ref()))
                .unwrap_or(DEFAULT_RECORDING_KEEP),
            compression: args
                .record_compression
                .or_else(|| config.map(|c| c.compression.into()))
                .unwrap_or_default(),
        }
    }

    /// Where this run records, if it does (the directory is created).
    pub(super) fn path(policy: &Policy, cell: &str) -> anyhow::Result<Option<PathBuf>> {
        if let Some(p) = &policy.file {
            return Ok(Some(p.clone()));
        }
        let Some(dir) = &policy.dir else {
            return Ok(None);
        };
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating the recording directory {}", dir.display()))?;
        let stem = format!("{cell}-{}", utc_stamp(SystemTime::now()));
        let mut p = dir.join(format!("{stem}.mcap"));
        let mut n = 1;
        while p.exists() {
            p = dir.join(format!("{stem}-{n}.mcap"));
            n += 1;
        }
        Ok(Some(p))
    }

    /// Deletes all but the newest `keep` recordings of `cell` in `dir`
    /// (`keep` 0: none deleted); `current` is never deleted. A file that
    /// cannot be deleted is reported and kept.
    pub(super) fn prune(dir: &Path, cell: &str, keep: usize, current: &Path) {
        if keep == 0 {
            return;
        }
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        let prefix = format!("{cell}-");
        let mut runs: Vec<((String, u64), PathBuf)> = entries
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter_map(|p| {
                let key = run_key(p.file_name()?.to_str()?, &prefix)?;
                Some((key, p))
            })
            .collect();
        // By start time, then by the same second's number.
        runs.sort();
        let excess = runs.len().saturating_sub(keep);
        for (_, old) in runs
            .iter()
            .take(excess)
            .filter(|(_, p)| p.as_path() != current)
        {
            if let Err(e) = std::fs::remove_file(old) {
                eprintln!(
                    "hotcell run: could not delete the old recording {}: {e}",
                    old.display()
                );
            }
        }
    }

    /// The start time and number of `<cell>-YYYYmmddTHHMMSSZ[-N].mcap`.
    fn run_key(name: &str, prefix: &str) -> Option<(String, u64)> {
        let rest = name.strip_prefix(prefix)?.strip_suffix(".mcap")?;
        let stamp = rest.get(..16)?;
        let b = stamp.as_bytes();
        let ok =
            b[8] == b'T' && b[15] == b'Z' && b[..8].iter().chain(&b[9..15]).all(u8::is_ascii_digit);
        if !ok {
            return None;
        }
        let n = match rest.get(16..)? {
            "" => 0,
            s => s.strip_prefix('-')?.parse().ok()?,
        };
        Some((stamp.to_owned(), n))
    }

    /// `YYYYmmddTHHMMSSZ` of `t`, UTC.
    pub(super) fn utc_stamp(t: SystemTime) -> String {
        let secs = t.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
        let (y, m, d) = civil_from_days(i64::try_from(secs / 86_400).unwrap_or(0));
        let r = secs % 86_400;
        format!(
            "{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z",
            r / 3600,
            r % 3600 / 60,
            r % 60
        )
    }

    /// The proleptic Gregorian date of `z` days after 1970-01-01 (H.
    /// Hinnant's `civil_from_days`).
    fn civil_from_days(z: i64) -> (i64, i64, i64) {
        let z = z + 719_468;
        let era = z.div_euclid(146_097);
        let doe = z.rem_euclid(146_097);
        let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
        let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
        let mp = (5 * doy + 2) / 153;
        let d = doy - (153 * mp + 2) / 5 + 1;
        let m = if mp < 10 { mp + 3 } else { mp - 9 };
        (yoe + era * 400 + i64::from(m <= 2), m, d)
    }

    #[cfg(test)]
    #[allow(clippy::unwrap_used)]
    mod tests {
        use super::*;
        use core::time::Duration;

        fn at(secs: u64) -> String {
            utc_stamp(UNIX_EPOCH + Duration::from_secs(secs))
        }

        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            run: RunArgs,
        }

        fn policy_of(flags: &[&str], config: Option<&str>) -> Policy {
            use clap::Parser as _;
            let args = Cli::parse_from(["run", "cell.toml"].iter().chain(flags)).run;
            let text = config.map(|c| format!("[cell]\nname = \"c\"\n[recording]\n{c}\n"));
            let cell = text.map(|t| hotcell::config::parse(&t, "cell.toml").unwrap());
            policy(
                &args,
                cell.as_ref()
                    .and_then(|c| c.recording.as_ref())
                    .map(|r| r.get_ref()),
            )
        }

        #[test]
        fn the_command_line_overrides_the_config_key_by_key() {
            let p = |dir: Option<&str>, keep, compression| Policy {
                file: None,
                dir: dir.map(PathBuf::from),
                keep,
                compression,
            };
            // Neither: no recording, the defaults.
            assert_eq!(policy_of(&[], None), p(None, 50, Compression::Zstd));
            let cfg = Some("directory = \"/r\"\nkeep = 3\ncompression = \"none\"");
            assert_eq!(policy_of(&[], cfg), p(Some("/r"), 3, Compression::None));
            assert_eq!(
                policy_of(&["--record-dir", "/x", "--record-keep", "7"], cfg),
                p(Some("/x"), 7, Compression::None)
            );
            assert_eq!(
                policy_of(&["--record-compression", "zstd"], cfg),
                p(Some("/r"), 3, Compression::Zstd)
            );
            assert_eq!(
                policy_of(&["--no-record"], cfg),
                p(None, 3, Compression::None)
            );
            let file = policy_of(&["--record", "/f.mcap"], cfg);
            assert_eq!(
                (file.file, file.dir),
                (Some(PathBuf::from("/f.mcap")), None)
            );
            // Disabled in the config: only the command line's directory.
            let off = Some("directory = \"/r\"\nenabled = false");
            assert_eq!(policy_of(&[], off), p(None, 50, Compression::Zstd));
            assert_eq!(
                policy_of(&["--record-dir", "/x"], off),
                p(Some("/x"), 50, Compression::Zstd)
            );
        }

        #[test]
        fn stamps_are_utc_calendar_times() {
            // `date -u -d @N +%Y%m%dT%H%M%SZ`.
            assert_eq!(at(0), "19700101T000000Z");
            assert_eq!(at(951_782_400), "20000229T000000Z");
            assert_eq!(at(951_868_799), "20000229T235959Z");
            assert_eq!(at(1_798_692_345), "20261231T044545Z");
            assert_eq!(at(4_107_542_400), "21000301T000000Z");
        }

        #[test]
        fn only_run_files_of_the_cell_are_pruned_oldest_first() {
            let dir = std::env::temp_dir().join(format!("hotcell-prune-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).unwrap();
            let names = [
                "c-20261214T010000Z.mcap",
                "c-20261214T020000Z.mcap",
                "c-20261214T020000Z-1.mcap",
                "c-20261214T030000Z.mcap",
                "other-20261214T000000Z.mcap",
                "c-notes.mcap",
                "c-20261214T000000Z.txt",
            ];
            for n in names {
                std::fs::write(dir.join(n), b"x").unwrap();
            }
            prune(&dir, "c", 2, &dir.join("c-20261214T030000Z.mcap"));
            let mut left: Vec<String> = std::fs::read_dir(&dir)
                .unwrap()
                .map(|e| e.unwrap().file_name().into_string().unwrap())
                .collect();
            left.sort();
            assert_eq!(
                left,
                [
                    "c-20261214T000000Z.txt",
                    "c-20261214T020000Z-1.mcap",
                    "c-20261214T030000Z.mcap",
                    "c-notes.mcap",
                    "other-20261214T000000Z.mcap",
                ]
            );
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod drain_tests {
    use super::*;

    /// A cell name of this test process's own.
    fn cell(what: &str) -> String {
        format!("drain-{what}-{}", std::process::id())
    }

    #[test]
    fn the_armed_controllers_command_is_taken_when_another_wrote_last() {
        let ipc = Ipc::new(false).unwrap();
        let name = ipc::service_name(&cell("armed"), "arm", "command").unwrap();
        let sub = ipc.subscriber::<ArmCommandMsg>(&name).unwrap();
        let armed = ipc.publisher::<ArmCommandMsg>(&name).unwrap();
        let other = ipc.publisher::<ArmCommandMsg>(&name).unwrap();
        let (mut rec, mut refused, mut ipc_errors) = (None, 0, 0);
        let mut drain = |sub: &Sub<ArmCommandMsg>| {
            drain_armed(
                sub,
                Some(7),
                None,
                0,
                (&mut rec, &mut refused, &mut ipc_errors),
            )
        };
        // Nothing sent: nothing applied.
        assert!(drain(&sub).is_none());
        armed
            .publish(ArmCommandMsg::new(7, 1, ARM_MODE_VELOCITY, &[0.1]))
            .unwrap();
        armed
            .publish(ArmCommandMsg::new(7, 2, ARM_MODE_VELOCITY, &[0.2]))
            .unwrap();
        // The unarmed controller writes last.
        other
            .publish(ArmCommandMsg::new(9, 1, ARM_MODE_VELOCITY, &[5.0]))
            .unwrap();
        let cmd = drain(&sub).unwrap();
        assert_eq!((cmd.controller_id, cmd.sequence), (7, 2));
        assert_eq!(cmd.values(), &[0.2]);
        // Only the other controller's command alone: refused, none applied.
        other
            .publish(ArmCommandMsg::new(9, 2, ARM_MODE_VELOCITY, &[5.0]))
            .unwrap();
        assert!(drain(&sub).is_none());
        assert_eq!((refused, ipc_errors), (2, 0));
    }
}
