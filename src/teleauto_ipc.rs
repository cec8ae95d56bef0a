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
//! same.
//!
//! - **The pipe's model** (inspection's output): measured by structured
//!   light ([`PerceivedPipe`], as configured) through the daemon: the same
//!   measurement as in process ([`crate::measure::measure_pipe_with`],
//!   [`Scanner`](hotcell_controllers::perception::scan::Scanner)) on the
//!   daemon's pan/tilt units, projectors and cameras over iceoryx2
//!   ([`IpcPanTilt`], [`IpcProjector`], [`IpcCamera`]; limits, patterns and
//!   intrinsics from the config), its waits paced by the daemon's lockstep
//!   cycles (a [`Pacer`] that advances by whole cycles): the daemon's
//!   simulator renders the images, at the instants the in-process
//!   measurement captures them. A world-mounted sensor's mount is the
//!   config's; an arm-mounted one's comes from the arm's joint states
//!   (`<arm>/joint_states`) through the config's chain.
//! - **Ground truth**, for the figures only (the controller never sees
//!   it): the tool pose from the daemon's simulator-only service
//!   `<arm>/sim_tool_pose` (`--sim-control`), as the in-process run reads
//!   the simulator; the pipe from the config's scene (the scene the
//!   daemon's simulator is built from). No simulator runs in this process.
//! - The simulated operator: teleautonomy only (the operator hands off;
//!   the master command is zero, as the idle simulated operator's); no
//!   fault injection.

use core::time::Duration;
use std::collections::BTreeMap;
use std::time::Instant;

use hotcell_controllers::pacer::Pacer;
use hotcell_controllers::teleauto::PipeModel;
use hotcell_hal::camera::{FrameFormat, PixelFormat};
use hotcell_hal::force::Wrench;
use hotcell_hal::{Error as _, Timestamp};
use hotcell_runtime::hal_backend::{
    IpcCamera, IpcDeviceError, IpcForceSensor, IpcPanTilt, IpcProjector, Newest,
};
use hotcell_runtime::ipc::{
    self, CycleDoneMsg, HeartbeatMsg, Ipc, IpcError, JointStatesMsg, Pub, SAFETY_ARMED,
    SAFETY_SAFE, SafetyStateMsg, SimToolPoseMsg, Sub,
};
use hotcell_sim::{FaultSpec, OperatorIntent};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3, Vector6};

#[cfg(doc)]
use hotcell_controllers::teleauto::TeleautoController;

use crate::config::{CellConfig, ForceBackend};
use crate::ipc_arm::IpcArm;
use crate::measure::{MeasureRig, SensorDevices};
use crate::teleauto::{CutCell, CutParams, CutRun, Driver, PerceivedPipe, run_cut_in, scene_pipe};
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

/// Whether SIGINT/SIGTERM arrived (when the process's [`Ipc`] handles
/// them), latched: [`ipc::termination_requested`] clears on reading. The
/// cut checks it every lockstep cycle.
#[must_use]
pub fn stop_requested() -> bool {
    static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
    if ipc::termination_requested() {
        STOP.store(true, std::sync::atomic::Ordering::Relaxed);
    }
    STOP.load(std::sync::atomic::Ordering::Relaxed)
}

/// The cut stopped by SIGINT/SIGTERM ([`stop_requested`]).
fn interrupted() -> TelecollabError {
    TelecollabError::Invalid {
        what: "the cut",
        reason: "interrupted (SIGINT/SIGTERM)".to_owned(),
    }
}

fn bad_config(what: &'static str, e: impl core::fmt::Display) -> TelecollabError {
    TelecollabError::Invalid {
        what,
        reason: e.to_string(),
    }
}

/// The lockstep protocol from the controller's side: heartbeats, cycle
/// done, the next cycle's safety state and ground truth. As a [`Pacer`]
/// (the measurement's waits) it advances by whole daemon cycles; a failure
/// there is kept (`failed`) and reported after the measurement.
struct Lockstep {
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
    /// The first failure of a wait.
    failed: Option<TelecollabError>,
}

impl Lockstep {
    /// Heartbeats (echoing the epoch while safe) until the daemon says
    /// this controller is armed; then in that cycle.
    fn arm(&mut self) -> Result<(), TelecollabError> {
        let started = Instant::now();
        loop {
            if stop_requested() {
                return Err(interrupted());
            }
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
        if stop_requested() {
            return Err(interrupted());
        }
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

    /// `dt` as a whole number of cycles.
    fn cycles(&self, dt: Duration) -> Result<u128, TelecollabError> {
        let p = self.period.as_nanos().max(1);
        let n = dt.as_nanos() / p;
        if n * p == dt.as_nanos() {
            Ok(n)
        } else {
            Err(lost(format!(
                "{dt:?} is not a whole number of cycles ({:?})",
                self.period
            )))
        }
    }

    /// The cell clock: this cycle's instant.
    fn now(&self) -> Timestamp {
        self.truth
            .map_or(Timestamp::ZERO, |t| Timestamp::from_nanos(t.stamp_ns))
    }
}

impl Pacer for Lockstep {
    /// Advances the daemon's cell by `dt` in whole cycles (the in-process
    /// measurement steps its simulator by the same `dt`). After a failure
    /// (kept in `failed`) it returns at once: the devices' next calls time
    /// out, and the failure is reported when the measurement ends.
    fn wait(&mut self, dt: Duration) {
        if self.failed.is_some() {
            return;
        }
        let n = match self.cycles(dt) {
            Ok(n) => n,
            Err(e) => {
                self.failed = Some(e);
                return;
            }
        };
        for _ in 0..n {
            if let Err(e) = self.next_cycle() {
                self.failed = Some(e);
                return;
            }
        }
    }

    fn now(&self) -> Timestamp {
        Self::now(self)
    }
}

/// The daemon's structured-light devices and arm joint states, opened
/// from the config before the cell is armed (so that every state is here
/// when the measurement starts).
#[derive(Default)]
struct IpcSensors {
    pan_tilts: BTreeMap<String, IpcPanTilt>,
    cameras: BTreeMap<String, IpcCamera>,
    projectors: BTreeMap<String, IpcProjector>,
    joints: BTreeMap<String, Newest<JointStatesMsg>>,
}

impl IpcSensors {
    fn open(config: &CellConfig, ipc: &Ipc, at: &IpcCut) -> Result<Self, TelecollabError> {
        let mut s = Self::default();
        let id = at.controller_id;
        for p in &config.pan_tilt {
            let p = p.get_ref();
            let limits = p.limits().map_err(|e| bad_config("pan/tilt limits", e))?;
            s.pan_tilts.insert(
                p.name().to_owned(),
                IpcPanTilt::open(ipc, &at.cell, p.name(), id, limits, at.wait)?,
            );
        }
        for p in &config.projector {
            let p = p.get_ref();
            let pattern = p
                .pattern()
                .map_err(|e| bad_config("projector pattern", e))?;
            s.projectors.insert(
                p.name().to_owned(),
                IpcProjector::open(ipc, &at.cell, p.name(), id, pattern, at.wait)?,
            );
        }
        for c in &config.camera {
            let c = c.get_ref();
            let k = c
                .intrinsics()
                .map_err(|e| bad_config("camera intrinsics", e))?;
            // The format a camera starts in: GREY at its native size.
            let format = FrameFormat::packed(PixelFormat::Grey8, k.width, k.height);
            s.cameras.insert(
                c.name().to_owned(),
                IpcCamera::open(ipc, &at.cell, c.name(), id, (k, format), at.wait)?,
            );
        }
        for a in &config.arm {
            let name = a.get_ref().name();
            let sub = ipc.newest(&ipc::service_name(&at.cell, name, "joint_states")?)?;
            s.joints.insert(name.to_owned(), Newest::new(sub, at.wait));
        }
        Ok(s)
    }
}

/// The daemon's devices as the measurement's [`MeasureRig`], paced by the
/// lockstep cycles.
struct IpcRig<'a> {
    lockstep: &'a mut Lockstep,
    devices: &'a mut IpcSensors,
}

fn missing(what: &str, name: &str) -> anyhow::Error {
    anyhow::anyhow!("no {what} `{name}` in the config")
}

impl MeasureRig for IpcRig<'_> {
    type PanTilt = IpcPanTilt;
    type Camera = IpcCamera;
    type Projector = IpcProjector;
    type Pacer = Lockstep;

    fn sensor(
        &mut self,
        unit: &str,
        camera: &str,
        projector: &str,
    ) -> anyhow::Result<SensorDevices<'_, Self>> {
        let d = &mut *self.devices;
        Ok(SensorDevices {
            pan_tilt: d
                .pan_tilts
                .get_mut(unit)
                .ok_or_else(|| missing("pan/tilt unit", unit))?,
            camera: d
                .cameras
                .get_mut(camera)
                .ok_or_else(|| missing("camera", camera))?,
            projector: d
                .projectors
                .get_mut(projector)
                .ok_or_else(|| missing("projector", projector))?,
            pacer: &mut *self.lockstep,
        })
    }

    fn joint_positions(&mut self, arm: &str) -> anyhow::Result<Vec<f64>> {
        let m = self
            .devices
            .joints
            .get_mut(arm)
            .ok_or_else(|| missing("arm", arm))?
            .get()?;
        let n = (m.count as usize).min(m.position.len());
        Ok(m.position[..n].to_vec())
    }

    fn now(&self) -> Timestamp {
        self.lockstep.now()
    }

    fn world_from_optical(&self, _camera: &str) -> anyhow::Result<Option<Isometry3<f64>>> {
        // No ground truth of the cameras over iceoryx2.
        Ok(None)
    }
}

/// The daemon's cell as the cut's [`CutCell`]: its clock and truth over
/// iceoryx2, one lockstep cycle at a time; the pipe measured through its
/// devices.
struct IpcCutCell {
    lockstep: Lockstep,
    sensors: IpcSensors,
    source: PerceivedPipe,
    scene: hotcell_sim::scene::Scene,
}

impl CutCell for IpcCutCell {
    fn now(&self) -> Timestamp {
        self.lockstep.now()
    }

    fn tool_pose(&mut self, arm: &str) -> Result<Isometry3<f64>, TelecollabError> {
        let l = &self.lockstep;
        let Some(truth) = l.truth.filter(|_| arm == l.arm) else {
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
        scene_pipe(&self.scene, name)
    }

    fn pipe_model(
        &mut self,
        world_from_base: &Isometry3<f64>,
    ) -> Result<PipeModel, TelecollabError> {
        let mut rig = IpcRig {
            lockstep: &mut self.lockstep,
            devices: &mut self.sensors,
        };
        let model = self.source.measure_with(&mut rig, world_from_base);
        // A lost cycle explains whatever the measurement then reported.
        match self.lockstep.failed.take() {
            Some(e) => Err(e),
            None => model,
        }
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
        let n = self.lockstep.cycles(dt).map_err(|_| {
            lost(format!(
                "the control period {dt:?} is not a whole number of cycles ({:?})",
                self.lockstep.period
            ))
        })?;
        for _ in 0..n {
            self.lockstep.next_cycle()?;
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
    /// tare's confirmation, a command's acknowledgement, a grab's image)
    /// before giving up; also the devices' staleness limit (the lockstep
    /// daemon publishes every cycle).
    pub wait: Duration,
}

/// Runs the teleautonomy cut of `params` out of process against the
/// `hotcell run --lockstep --sim-control` daemon of `config`'s cell
/// (module docs): arms the daemon's cell, measures the pipe through its
/// structured-light devices and runs the cut to the end on its arm and
/// wrist sensor, all over iceoryx2.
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
    // The arm's model and limits, the wrist sensor's range and the scene:
    // the config's (the daemon's simulator is built from the same).
    let arm_config = config
        .arm
        .iter()
        .map(|a| a.get_ref())
        .find(|a| a.name() == params.arm)
        .ok_or(TelecollabError::Missing { what: "arm" })?;
    let chain = arm_config
        .chain()
        .map_err(|e| bad_config("arm model", config.locate(e)))?;
    let limits = arm_config
        .joints
        .get_ref()
        .iter()
        .map(|j| j.get_ref().limits())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| bad_config("joint limits", config.locate(e)))?;
    let range = config
        .force_sensor
        .iter()
        .map(|f| f.get_ref())
        .find(|f| f.name() == params.wrist_sensor)
        .and_then(|f| match f.backend.get_ref() {
            ForceBackend::Sim(p) => Some(Wrench::from_parts(
                Vector3::repeat(p.force_range),
                Vector3::repeat(p.torque_range),
            )),
            _ => None,
        })
        .ok_or(TelecollabError::Missing {
            what: "simulated wrist sensor",
        })?;
    let scene = config
        .scene_geometry()
        .map_err(|e| bad_config("scene", config.locate(e)))?;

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
    let sensors = IpcSensors::open(config, ipc, at)?;
    let mut cell = IpcCutCell {
        lockstep: Lockstep {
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
            failed: None,
        },
        sensors,
        source: PerceivedPipe {
            config: config.clone(),
            sensor: None,
        },
        scene,
    };
    cell.lockstep.arm()?;
    let params = CutParams {
        record: params.record.clone(),
        ..params.clone()
    };
    let run = run_cut_in(
        config,
        &mut cell,
        Driver::Teleautonomy,
        &params,
        &mut arm,
        &mut sensor,
    );
    if run.is_err() && stop_requested() {
        // Interrupted: the arm held (zero joint velocity) in the cycle the
        // daemon runs next, then no more commands.
        let l = &cell.lockstep;
        let _ = hotcell_hal::servo::Arm::quick_stop(&mut arm);
        let _ = l.done.publish(CycleDoneMsg::new(l.controller_id, l.cycle));
        return Err(interrupted());
    }
    let run = run?;
    // Done with the last cycle; the daemon goes on without this
    // controller (its heartbeat deadline puts the cell in its safe state).
    let l = &cell.lockstep;
    l.done
        .publish(CycleDoneMsg::new(l.controller_id, l.cycle))?;
    Ok(run)
}
