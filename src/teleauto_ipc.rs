//! The teleautonomy cut out of process: the same [`TeleautoController`]
//! as `hotcell demo`'s (built by [`crate::teleauto::run_cut_in`], the code
//! the in-process run uses), in a controller process of its own, on the
//! arm and its wrist force sensor of a `hotcell run --lockstep
//! --sim-control` daemon over iceoryx2 ([`IpcArm`], [`IpcForceSensor`]).
//!
//! The lockstep protocol (`runtime/README.md`) makes the daemon's cell
//! advance only when this controller has finished its cycle, so on the
//! same seed the cut sees what it sees in process: the figures
//! ([`CutMetrics`](crate::teleauto::CutMetrics)) come out bit for bit the
//! same. What the controller process does not get over the HAL:
//!
//! - **Ground truth**, for the figures only (the controller never sees
//!   it): the tool pose from the daemon's simulator-only service
//!   `<arm>/sim_tool_pose` (`--sim-control`), as the in-process run reads
//!   the simulator; the pipe from this process's own copy of the cell
//!   (the same config and seed: the scene is the config's).
//! - **The pipe's model** (inspection's output): measured by structured
//!   light ([`PerceivedPipe`], as configured) on this process's copy of
//!   the cell, the same seed's simulated measurement the in-process run
//!   makes; the perception does not run against the daemon's cameras and
//!   pan/tilt units (they have no services yet). The daemon's cell is then
//!   idled (cycles without commands) for the measurement's simulated
//!   duration, as the in-process cut's cell is stepped by its
//!   measurement, so the cut starts at the same instant.
//! - The simulated operator: teleautonomy only (the operator hands off;
//!   the master command is zero, as the idle simulated operator's); no
//!   fault injection.

use core::time::Duration;
use std::time::Instant;

use hotcell_controllers::teleauto::PipeModel;
use hotcell_hal::force::{ForceSensor, ForceSensorBias};
use hotcell_hal::servo::{Arm, JointState};
use hotcell_hal::{Error as _, Timestamp};
use hotcell_runtime::hal_backend::{IpcDeviceError, IpcForceSensor};
use hotcell_runtime::ipc::{
    self, CycleDoneMsg, HeartbeatMsg, Ipc, IpcError, Pub, SAFETY_ARMED, SAFETY_SAFE,
    SafetyStateMsg, SimToolPoseMsg, Sub,
};
use hotcell_sim::{FaultSpec, OperatorIntent};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector6};

#[cfg(doc)]
use hotcell_controllers::teleauto::TeleautoController;

use crate::cell::{SimCellHandle, build_sim};
use crate::config::CellConfig;
use crate::ipc_arm::IpcArm;
use crate::teleauto::{
    CutCell, CutParams, CutRun, Driver, PerceivedPipe, PipeSource, run_cut_in, world_pipe,
};
use crate::telecollab::TelecollabError;

/// A device over iceoryx2 failing during the cut: its error as the source,
/// its kind kept.
impl From<IpcDeviceError> for TelecollabError {
    fn from(e: IpcDeviceError) -> Self {
        Self::ArmDrives {
            kind: e.kind(),
            source: Box::new(e),
        }
    }
}

impl From<IpcError> for TelecollabError {
    fn from(e: IpcError) -> Self {
        IpcDeviceError::from(e).into()
    }
}

fn lost(reason: String) -> TelecollabError {
    TelecollabError::Invalid {
        what: "the daemon's cell",
        reason,
    }
}

/// The pipe measured on this process's copy of the cell.
struct Measured {
    /// `world_from_base` the model was expressed with.
    world_from_base: Isometry3<f64>,
    model: PipeModel,
    /// The copy's clock when the measurement ended.
    until: Timestamp,
}

/// The daemon's cell as the cut's [`CutCell`]: its clock and truth over
/// iceoryx2, one lockstep cycle at a time.
struct IpcCutCell {
    controller_id: u64,
    arm: String,
    period: Duration,
    wait: Duration,
    safety: Sub<SafetyStateMsg>,
    heartbeat: Pub<HeartbeatMsg>,
    done: Pub<CycleDoneMsg>,
    truth_sub: Sub<SimToolPoseMsg>,
    heartbeats: u64,
    /// The daemon cycle this controller is in.
    cycle: u64,
    /// The ground truth of the newest cycle seen.
    truth: Option<SimToolPoseMsg>,
    local: SimCellHandle,
    measured: Measured,
}

impl IpcCutCell {
    /// Heartbeats (echoing the epoch while safe) until the daemon says
    /// this controller is armed; then in that cycle.
    fn arm(&mut self) -> Result<(), TelecollabError> {
        let started = Instant::now();
        loop {
            if let Some(s) = self.safety.latest()? {
                if s.state == SAFETY_ARMED && s.controller_id == self.controller_id {
                    self.cycle = s.cycle;
                    return self.fetch_truth();
                }
                let epoch = if s.state == SAFETY_SAFE { s.epoch } else { 0 };
                self.beat(epoch)?;
            }
            if started.elapsed() > self.wait {
                return Err(lost(format!(
                    "no daemon armed controller {:#x} within {:?}",
                    self.controller_id, self.wait
                )));
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    fn beat(&mut self, epoch: u32) -> Result<(), TelecollabError> {
        self.heartbeats += 1;
        self.heartbeat.publish(HeartbeatMsg::new(
            self.controller_id,
            self.heartbeats,
            epoch,
        ))?;
        Ok(())
    }

    /// The ground truth of this cycle (published before its safety state).
    fn fetch_truth(&mut self) -> Result<(), TelecollabError> {
        let started = Instant::now();
        loop {
            while let Some(m) = self.truth_sub.next()? {
                self.truth = Some(m);
            }
            if self.truth.is_some_and(|t| t.cycle == self.cycle) {
                return Ok(());
            }
            if started.elapsed() > self.wait {
                return Err(lost(format!(
                    "no `{}/sim_tool_pose` for cycle {} (is the daemon run with --sim-control?)",
                    self.arm, self.cycle
                )));
            }
            std::thread::sleep(Duration::from_micros(20));
        }
    }

    /// Done with this cycle: waits for the next one, heartbeats in it.
    fn next_cycle(&mut self) -> Result<(), TelecollabError> {
        self.done
            .publish(CycleDoneMsg::new(self.controller_id, self.cycle))?;
        let started = Instant::now();
        let s = loop {
            if let Some(s) = self.safety.latest()?
                && s.cycle > self.cycle
            {
                break s;
            }
            if started.elapsed() > self.wait {
                return Err(lost(format!(
                    "no cycle after {} within {:?}",
                    self.cycle, self.wait
                )));
            }
            std::thread::sleep(Duration::from_micros(20));
        };
        if s.state != SAFETY_ARMED || s.controller_id != self.controller_id {
            return Err(lost(format!(
                "safe state at cycle {}: {}",
                s.cycle,
                s.text()
            )));
        }
        if s.cycle != self.cycle + 1 {
            return Err(lost(format!(
                "lockstep lost: cycle {} followed {} (the lockstep timeout passed)",
                s.cycle, self.cycle
            )));
        }
        self.cycle = s.cycle;
        self.beat(0)?;
        self.fetch_truth()
    }
}

impl CutCell for IpcCutCell {
    fn now(&self) -> Timestamp {
        self.truth
            .map_or(Timestamp::ZERO, |t| Timestamp::from_nanos(t.stamp_ns))
    }

    fn tool_pose(&mut self, arm: &str) -> Result<Isometry3<f64>, TelecollabError> {
        let Some(truth) = self.truth.filter(|_| arm == self.arm) else {
            return Err(TelecollabError::Missing {
                what: "arm with a ground-truth service",
            });
        };
        let [x, y, z] = truth.translation;
        let [i, j, k, w] = truth.rotation;
        Ok(Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::new_unchecked(Quaternion::new(w, i, j, k)),
        ))
    }

    fn world_pipe(&mut self, name: &str) -> Result<PipeModel, TelecollabError> {
        world_pipe(&self.local, name)
    }

    fn pipe_model(
        &mut self,
        world_from_base: &Isometry3<f64>,
    ) -> Result<PipeModel, TelecollabError> {
        if *world_from_base != self.measured.world_from_base {
            return Err(lost(format!(
                "the arm's base is at {world_from_base} in the daemon's cell, at {} in this process's copy",
                self.measured.world_from_base
            )));
        }
        while self.now() < self.measured.until {
            self.next_cycle()?;
        }
        if self.now() != self.measured.until {
            return Err(lost(format!(
                "the measurement ended at {:?}, between two cycles ({:?})",
                self.measured.until, self.period
            )));
        }
        Ok(self.measured.model)
    }

    fn inject(&mut self, _device: &str, _fault: FaultSpec) -> Result<(), TelecollabError> {
        Err(TelecollabError::Invalid {
            what: "fault injection",
            reason: "not available to the cut out of process".to_owned(),
        })
    }

    fn set_operator_intent(&mut self, intent: OperatorIntent) -> Result<(), TelecollabError> {
        match intent {
            OperatorIntent::Idle => Ok(()),
            _ => Err(TelecollabError::Invalid {
                what: "the simulated operator",
                reason: "out of process it hands off (teleautonomy only)".to_owned(),
            }),
        }
    }

    fn operator_master_command(&mut self) -> Vector6<f64> {
        // The idle simulated operator's master command.
        Vector6::zeros()
    }

    fn step(&mut self, dt: Duration) -> Result<(), TelecollabError> {
        let p = self.period.as_nanos().max(1);
        let n = dt.as_nanos() / p;
        if n == 0 || n * p != dt.as_nanos() {
            return Err(lost(format!(
                "the control period {dt:?} is not a whole number of cycles ({:?})",
                self.period
            )));
        }
        for _ in 0..n {
            self.next_cycle()?;
        }
        Ok(())
    }
}

/// Where the out-of-process cut connects, and how long it waits.
#[derive(Debug, Clone)]
pub struct IpcCut {
    /// The daemon's cell name (`hotcell run --name`, or the config's).
    pub cell: String,
    /// This controller's id (unique per process start, as in its
    /// heartbeat).
    pub controller_id: u64,
    /// Wall time the controller waits for the daemon's next cycle (and a
    /// tare's confirmation) before giving up; also the devices'
    /// staleness limit (the lockstep daemon publishes every cycle).
    pub wait: Duration,
}

/// Runs the teleautonomy cut of `params` out of process against the
/// `hotcell run --lockstep --sim-control` daemon of `config`'s cell
/// (module docs): measures the pipe on this process's copy of the cell,
/// arms the daemon's cell and runs the cut to the end on its arm and wrist
/// sensor over iceoryx2.
///
/// # Errors
/// [`TelecollabError`]: the config's arm or sensor missing, the
/// measurement failing, the daemon not answering or tripping (its safety
/// text), a device over iceoryx2 failing, the controller refusing.
pub fn run_cut_over_ipc(
    config: &CellConfig,
    ipc: &Ipc,
    at: &IpcCut,
    params: &CutParams,
) -> Result<CutRun, TelecollabError> {
    // This process's copy of the cell, brought to where the in-process
    // cut measures (wrist sensor tared, arm enabled, the same reads).
    let local = build_sim(config)?;
    let sim = local.sim().clone();
    let mut local_sensor = local.monitored_force_sensor(&params.wrist_sensor)?;
    local_sensor.tare().map_err(|e| TelecollabError::Invalid {
        what: "wrist sensor tare",
        reason: e.to_string(),
    })?;
    let range = local_sensor.range();
    let mut local_arm = sim.arm(&params.arm)?;
    let chain = local_arm.model().clone();
    let limits = local_arm.joint_limits();
    local_arm.enable()?;
    let mut js = vec![
        JointState {
            stamp: Timestamp::ZERO,
            position: 0.0,
            velocity: 0.0,
            effort: 0.0,
        };
        limits.len()
    ];
    local_arm.joint_states(&mut js)?;
    let q: Vec<f64> = js.iter().map(|s| s.position).collect();
    let base_from_tool0 = chain.forward(&q).map_err(|e| TelecollabError::Invalid {
        what: "arm model",
        reason: e.to_string(),
    })?;
    let world_from_base = sim.arm_tool_pose(&params.arm)? * base_from_tool0.inverse();
    let source = PerceivedPipe {
        config: config.clone(),
        sensor: None,
    };
    let model = source.pipe_model(&local, &world_from_base)?;
    let measured = Measured {
        world_from_base,
        model,
        until: sim.now(),
    };

    let svc = |device: &str, stream: &str| ipc::service_name(&at.cell, device, stream);
    let period = config
        .physics_step()
        .map_err(|e| TelecollabError::Invalid {
            what: "physics step",
            reason: e.to_string(),
        })?;
    let mut arm = IpcArm::open(
        ipc,
        &at.cell,
        &params.arm,
        at.controller_id,
        chain,
        limits,
        at.wait,
    )?;
    let mut sensor = IpcForceSensor::open(
        ipc,
        &at.cell,
        &params.wrist_sensor,
        at.controller_id,
        range,
        at.wait,
    )?;
    let mut cell = IpcCutCell {
        controller_id: at.controller_id,
        arm: params.arm.clone(),
        period,
        wait: at.wait,
        safety: ipc.subscriber(&svc("daemon", "safety")?)?,
        heartbeat: ipc.publisher(&svc("controller", "heartbeat")?)?,
        done: ipc.publisher(&svc("controller", "cycle_done")?)?,
        truth_sub: ipc.subscriber(&svc(&params.arm, "sim_tool_pose")?)?,
        heartbeats: 0,
        cycle: 0,
        truth: None,
        local,
        measured,
    };
    cell.arm()?;
    let params = CutParams {
        record: None,
        ..params.clone()
    };
    let run = run_cut_in(
        config,
        &mut cell,
        Driver::Teleautonomy,
        &params,
        &mut arm,
        &mut sensor,
    )?;
    // Done with the last cycle; the daemon goes on without this
    // controller (its heartbeat deadline puts the cell in its safe state).
    cell.done
        .publish(CycleDoneMsg::new(cell.controller_id, cell.cycle))?;
    Ok(run)
}
