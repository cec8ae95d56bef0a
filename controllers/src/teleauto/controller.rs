//! The teleautonomy controller: behaviour assemblages of the motor schemas
//! coordinated by vector summation with gains, sequenced by the D&D state
//! machine (the paper's Fig. 5), supervised by the operator, and executed
//! by resolved-rate control of the arm.
//!
//! ```text
//! Inspection ──model──▶ MoveToGoal[gross_move_forward → mid_range_tracking
//!     ▲                  → close_range_docking] ──contact──▶ ApplyTool[plunge
//!     │ no contact               ▲ contact lost             → cut → retract] ──▶ Done
//!     └──────────────────────────┴────────────── jam ──▶ Escape ──▶ ApplyTool[plunge]
//! ```
//!
//! move_to_goal's free-space stages (gross_move_forward, mid_range_tracking)
//! sum avoid_obstacle over perception's obstacle points
//! ([`TeleautoController::set_obstacles`]) with their goal-directed
//! schemas, bending the trajectory around obstacles (the paper's
//! mid_range_tracking); with no obstacle point within its sphere of
//! influence it contributes nothing.
//!
//! Any state: `pause`/`resume`/`abort` from the operator, whose master
//! command biases the motion through the teleoperation schema at all times.
//! A stale, missing or non-finite joint or force reading holds the arm
//! still (zero joint rates) until the readings have been good again for
//! `resume_ticks` ticks; the state machine does not advance meanwhile.

use hotcell_hal::force::ForceSensor;
use hotcell_hal::servo::{ArmVelocity, JointState};
use hotcell_hal::{Error as _, ErrorKind, Timestamp};
use nalgebra::{Isometry3, Point3, Rotation3, UnitQuaternion, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::TeleautoError;
use super::path::{ArcPath, CutSpec, PipeModel, generate_tool_path};
use super::rate::{RateConfig, ResolvedRate};
use super::schemas::{
    AlignTool, AvoidObstacle, Escape, MoveForward, StayOnPath, Teleoperation, ToolOffset,
    align_tool, avoid_obstacle, escape, move_forward, stay_on_path, teleoperation, tool_offset,
};

/// Who drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Manual teleoperation: the teleoperation schema alone.
    Manual,
    /// Teleautonomy: the state machine's assemblages plus the operator's
    /// bias.
    Teleautonomy,
}

/// The stages of move_to_goal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MoveStage {
    /// Far from the goal: straight towards it.
    GrossMoveForward,
    /// Within range: towards the goal, aligning the tool to the work piece.
    MidRangeTracking,
    /// At the stand-off: slowly along the surface normal until contact.
    CloseRangeDocking,
}

/// The stages of apply_tool.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ToolStage {
    /// Into the cut to the desired offset, on the path.
    Plunge,
    /// Along the path.
    Cut,
    /// Out of the cut along the approach vector.
    Retract,
}

/// The D&D state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Manual mode: no state machine.
    Manual,
    /// Waiting for the work piece's model.
    Inspection,
    /// Transporting the tool to the work piece.
    MoveToGoal(MoveStage),
    /// Using the tool.
    ApplyTool(ToolStage),
    /// Backing out of a jam.
    Escape,
    /// The task is complete; holding still.
    Done,
    /// The operator aborted; holding still.
    Aborted,
}

/// Why the arm is being held still.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Hold {
    /// Not held.
    None,
    /// The operator paused.
    Paused,
    /// A sensor dropped out (stale, missing or non-finite data).
    Dropout,
    /// Recovering the arm's drives after a jam.
    Recovering,
}

/// Which schemas contributed this tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[allow(clippy::struct_excessive_bools)]
pub struct Active {
    /// Teleoperation (the operator's bias).
    pub teleoperation: bool,
    /// Move_forward.
    pub move_forward: bool,
    /// Stay_on_path.
    pub stay_on_path: bool,
    /// Align_tool.
    pub align_tool: bool,
    /// Tool_offset.
    pub tool_offset: bool,
    /// Escape.
    pub escape: bool,
    /// Avoid_obstacle (an obstacle point within its sphere of influence).
    pub avoid_obstacle: bool,
}

/// The controller's parameters (SI units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TeleautoConfig {
    /// Control period, s.
    pub dt: f64,
    /// Who drives.
    pub mode: Mode,
    /// Teleoperation scales `k_v`, `k_Ω`.
    pub k_v: f64,
    /// Rotation scale `k_Ω`.
    pub k_omega: f64,
    /// Gain of the teleoperation schema in teleautonomy (the bias).
    pub gain_teleoperation: f64,
    /// The cut.
    pub cut: CutSpec,
    /// The saw's blade radius, m (contact happens at this distance).
    pub blade_radius: f64,
    /// Stand-off from contact of the docking start, m.
    pub standoff: f64,
    /// gross_move_forward speed, m/s.
    pub gross_speed: f64,
    /// Distance to the goal below which mid_range_tracking takes over, m.
    pub mid_range: f64,
    /// mid_range_tracking's sphere of influence `S` about the goal, m.
    pub mid_range_s: f64,
    /// close_range_docking speed along the approach vector, m/s.
    pub docking_speed: f64,
    /// Cutting speed `V_move_f`, m/s.
    pub cut_speed: f64,
    /// Look-ahead of `p_next` along the path, m.
    pub lookahead: f64,
    /// Stay_on_path `W_max` (m/s) and `S` (m).
    pub path_w_max: f64,
    /// Stay_on_path sphere of influence `S`, m.
    pub path_s: f64,
    /// Align_tool `W_max`, 1/s.
    pub align_w_max: f64,
    /// Align_tool `S` while approaching (far from the surface), m.
    pub align_s_far: f64,
    /// Align_tool `S` at the work piece, m.
    pub align_s_near: f64,
    /// Tool_offset `W_max`, m/s.
    pub offset_w_max: f64,
    /// Tool_offset `S`, m.
    pub offset_s: f64,
    /// Escape gains `V₁`, `V₂` (m/s), `W` (rad/s).
    pub escape_v1: f64,
    /// Escape backward gain `V₂`, m/s.
    pub escape_v2: f64,
    /// Escape rotation gain `W`, rad/s.
    pub escape_w: f64,
    /// How long an escape lasts, s.
    pub escape_time: f64,
    /// Force magnitude meaning contact, N.
    pub contact_force: f64,
    /// Force magnitude meaning the saw binds (a jam), N.
    pub jam_force: f64,
    /// Plunge/reacquire tolerance on the path, m.
    pub on_path_tolerance: f64,
    /// Alignment tolerance to start docking, rad.
    pub align_tolerance: f64,
    /// Contact lost for this long during the cut sends the tool back to
    /// move_to_goal, s.
    pub contact_lost_time: f64,
    /// Good readings needed after a dropout before moving again.
    pub resume_ticks: u32,
    /// Avoid_obstacle gain `G` at the safety radius, m/s (0: off).
    pub avoid_gain: f64,
    /// Avoid_obstacle sphere of influence `S` on the tool's clearance, m.
    pub avoid_s: f64,
    /// Avoid_obstacle safety radius `R` on the tool's clearance, m.
    pub avoid_r: f64,
    /// Avoid_obstacle saturation inside `R` (and cap of the sum), m/s.
    pub avoid_max: f64,
    /// How many of the nearest obstacle points avoid_obstacle sums (0:
    /// all).
    pub avoid_nearest: usize,
    /// The escape's random seed.
    pub seed: u64,
    /// Resolved-rate tuning.
    pub rate: RateConfig,
}

impl Default for TeleautoConfig {
    fn default() -> Self {
        Self {
            dt: 0.002,
            mode: Mode::Teleautonomy,
            k_v: 1.0,
            k_omega: 1.0,
            gain_teleoperation: 1.0,
            cut: CutSpec {
                station: 0.0,
                start_direction: Vector3::z(),
                sweep: 1.0,
                offset: 0.08,
                axle_along_axis: true,
            },
            blade_radius: 0.1,
            standoff: 0.01,
            gross_speed: 0.12,
            mid_range: 0.08,
            mid_range_s: 0.02,
            docking_speed: 0.01,
            cut_speed: 0.02,
            lookahead: 0.005,
            path_w_max: 0.03,
            path_s: 0.003,
            align_w_max: 3.0,
            align_s_far: 0.3,
            align_s_near: 0.15,
            offset_w_max: 0.02,
            offset_s: 0.01,
            escape_v1: 0.01,
            escape_v2: 0.02,
            escape_w: 0.02,
            escape_time: 0.4,
            contact_force: 4.0,
            jam_force: 250.0,
            on_path_tolerance: 2.0e-4,
            align_tolerance: 0.01,
            contact_lost_time: 0.5,
            resume_ticks: 10,
            avoid_gain: 0.1,
            avoid_s: 0.06,
            avoid_r: 0.015,
            avoid_max: 0.3,
            avoid_nearest: 4,
            seed: 1,
            rate: RateConfig::default(),
        }
    }
}

/// What one tick did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickReport<const N: usize> {
    /// The state after the tick.
    pub state: State,
    /// Why the arm is held, if it is.
    pub hold: Hold,
    /// The schemas that contributed.
    pub active: Active,
    /// The summed twist before the arm's limits.
    pub twist: Vector6<f64>,
    /// The joint rates commanded (zero while held).
    pub qdot: [f64; N],
    /// The tool pose from the joints (when they were readable).
    pub base_from_tool: Option<Isometry3<f64>>,
    /// The contact force magnitude (when readable), N.
    pub force: Option<f64>,
    /// The path parameter of the tool (when there is a path), m.
    pub s: Option<f64>,
}

/// The teleautonomy controller of an `N`-joint arm.
#[derive(Debug, Clone)]
pub struct TeleautoController<const N: usize> {
    config: TeleautoConfig,
    rate: ResolvedRate<N>,
    state: State,
    paused: bool,
    path: Option<ArcPath>,
    obstacles: Vec<Point3<f64>>,
    rng: ChaCha8Rng,
    e_random: Vector3<f64>,
    escape_left: f64,
    escape_dir: Vector3<f64>,
    recovering: bool,
    good_ticks: u32,
    dropout: bool,
    no_contact: f64,
    dock_start: Option<Vector3<f64>>,
    joints: [JointState; N],
    jams: u32,
    recoveries: u32,
    dropout_ticks: u64,
}

fn state0() -> JointState {
    JointState {
        stamp: Timestamp::from_nanos(0),
        position: 0.0,
        velocity: 0.0,
        effort: 0.0,
    }
}

fn is_dropout(kind: ErrorKind) -> bool {
    matches!(
        kind,
        ErrorKind::InvalidData | ErrorKind::Stale | ErrorKind::Timeout | ErrorKind::Busy
    )
}

fn device_error<E>(device: &'static str, e: E) -> TeleautoError
where
    E: hotcell_hal::Error + Send + Sync + 'static,
{
    TeleautoError::Device {
        device,
        kind: e.kind(),
        source: Box::new(e),
    }
}

fn rot_err(a: &Rotation3<f64>, b: &Rotation3<f64>) -> f64 {
    (b * a.inverse()).angle()
}

impl<const N: usize> TeleautoController<N> {
    /// A controller for an arm whose model is `chain` and limits `limits`.
    ///
    /// # Errors
    /// [`TeleautoError::InvalidParameter`] for a bad config or an arm of
    /// other than `N` joints.
    pub fn try_new(
        config: TeleautoConfig,
        chain: &hotcell_kinematics::chain::SerialChain,
        limits: &[hotcell_hal::servo::JointLimits],
    ) -> Result<Self, TeleautoError> {
        let pos = |x: f64| x.is_finite() && x > 0.0;
        if !(pos(config.dt)
            && pos(config.cut_speed)
            && pos(config.blade_radius)
            && pos(config.escape_time)
            && pos(config.contact_force)
            && config.jam_force > config.contact_force
            && config.k_v.is_finite()
            && config.k_omega.is_finite()
            && config.gain_teleoperation.is_finite())
        {
            return Err(TeleautoError::invalid(
                "teleautonomy config",
                "dt, speeds, blade radius, escape time, forces must be finite and > 0 (jam > contact)",
            ));
        }
        let nonneg = |x: f64| x.is_finite() && x >= 0.0;
        if !(nonneg(config.avoid_gain)
            && nonneg(config.avoid_r)
            && nonneg(config.avoid_max)
            && config.avoid_s.is_finite()
            && config.avoid_s > config.avoid_r)
        {
            return Err(TeleautoError::invalid(
                "teleautonomy config",
                "avoid_obstacle: G, R and the saturation must be finite and >= 0, S finite and > R",
            ));
        }
        let rate = ResolvedRate::try_new(chain, limits, config.rate)?;
        Ok(Self {
            config,
            rate,
            state: match config.mode {
                Mode::Manual => State::Manual,
                Mode::Teleautonomy => State::Inspection,
            },
            paused: false,
            path: None,
            obstacles: Vec::new(),
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            e_random: Vector3::x(),
            escape_left: 0.0,
            escape_dir: Vector3::zeros(),
            recovering: false,
            good_ticks: 0,
            dropout: false,
            no_contact: 0.0,
            dock_start: None,
            joints: [state0(); N],
            jams: 0,
            recoveries: 0,
            dropout_ticks: 0,
        })
    }

    /// The config.
    #[must_use]
    pub const fn config(&self) -> &TeleautoConfig {
        &self.config
    }

    /// The state.
    #[must_use]
    pub const fn state(&self) -> State {
        self.state
    }

    /// The tool path, once the work piece is modelled.
    #[must_use]
    pub const fn path(&self) -> Option<&ArcPath> {
        self.path.as_ref()
    }

    /// Jams detected.
    #[must_use]
    pub const fn jams(&self) -> u32 {
        self.jams
    }

    /// Escapes completed (the cut resumed).
    #[must_use]
    pub const fn recoveries(&self) -> u32 {
        self.recoveries
    }

    /// Ticks held still for a sensor dropout.
    #[must_use]
    pub const fn dropout_ticks(&self) -> u64 {
        self.dropout_ticks
    }

    /// The resolved-rate solver.
    #[must_use]
    pub const fn rate(&self) -> &ResolvedRate<N> {
        &self.rate
    }

    /// Perception's model of the work piece (inspection's output): plans
    /// the tool path; in inspection, starts move_to_goal.
    ///
    /// # Errors
    /// As [`generate_tool_path`].
    pub fn set_pipe(&mut self, pipe: &PipeModel) -> Result<(), TeleautoError> {
        self.path = Some(generate_tool_path(pipe, &self.config.cut)?);
        if self.state == State::Inspection {
            self.state = State::MoveToGoal(MoveStage::GrossMoveForward);
        }
        Ok(())
    }

    /// Perception's obstacle points (the obstacle agent's output: range
    /// points the work piece's model does not explain), base frame. They
    /// replace the previous set; non-finite points are dropped. During
    /// move_to_goal's free-space stages (gross_move_forward,
    /// mid_range_tracking) avoid_obstacle bends the tool's trajectory
    /// around them; the tool is taken as the sphere of the blade's radius
    /// about the blade's centre (the tool frame's origin), which encloses
    /// the blade disc.
    pub fn set_obstacles(&mut self, points: &[Point3<f64>]) {
        self.obstacles.clear();
        self.obstacles.extend(
            points
                .iter()
                .filter(|p| p.coords.iter().all(|c| c.is_finite())),
        );
    }

    /// The obstacle points in use, base frame.
    #[must_use]
    pub fn obstacles(&self) -> &[Point3<f64>] {
        &self.obstacles
    }

    /// Operator: hold still (the state is kept).
    pub fn pause(&mut self) {
        self.paused = true;
    }

    /// Operator: continue after [`Self::pause`].
    pub fn resume(&mut self) {
        self.paused = false;
    }

    /// Operator: abort the task (terminal; the arm is held still).
    pub fn abort(&mut self) {
        self.state = State::Aborted;
    }

    fn stop<A: ArmVelocity>(&mut self, arm: &mut A) {
        self.rate.reset();
        if arm.command_velocities(&[0.0; N]).is_err() {
            // Cannot command (faulted/lost): the drives' own safety logic
            // stops them; ask for a quick stop too.
            let _ = arm.quick_stop();
        }
    }

    fn report(
        &self,
        hold: Hold,
        tool: Option<Isometry3<f64>>,
        force: Option<f64>,
    ) -> TickReport<N> {
        TickReport {
            state: self.state,
            hold,
            active: Active::default(),
            twist: Vector6::zeros(),
            qdot: [0.0; N],
            base_from_tool: tool,
            force,
            s: tool.and_then(|t| self.path.map(|p| p.nearest(&t.translation.vector))),
        }
    }

    fn jam(&mut self, dir: Vector3<f64>) {
        // One jam per episode: binding again while escaping is the same jam.
        if self.state != State::Escape {
            self.jams += 1;
        }
        self.state = State::Escape;
        self.recovering = true;
        self.escape_dir = dir;
        self.escape_left = self.config.escape_time;
    }

    fn random_unit(&mut self) -> Vector3<f64> {
        loop {
            let v = Vector3::new(
                self.rng.random_range(-1.0..1.0),
                self.rng.random_range(-1.0..1.0),
                self.rng.random_range(-1.0..1.0),
            );
            let n = v.norm();
            if n > 1e-3 && n <= 1.0 {
                return v / n;
            }
        }
    }

    /// One control tick: reads the joints and the wrist force, runs the
    /// state machine and the active schemas, commands the joint rates.
    /// `master` is the operator's master command `[v_m; Ω_m]` (its bias in
    /// teleautonomy, the whole motion in manual mode).
    ///
    /// # Errors
    /// [`TeleautoError::Device`] for a device error the controller does not
    /// handle itself (a dropout holds, a jam escapes): a disconnected
    /// device, or a device fault outside the cut. The arm has been asked to
    /// stop.
    pub fn tick<A, F>(
        &mut self,
        arm: &mut A,
        force: &mut F,
        master: &Vector6<f64>,
    ) -> Result<TickReport<N>, TeleautoError>
    where
        A: ArmVelocity,
        A::Error: Send + Sync + 'static,
        F: ForceSensor,
        F::Error: Send + Sync + 'static,
    {
        let dt = self.config.dt;
        // --- Jam recovery: reset and re-enable the drives.
        if self.recovering {
            let ok = arm.reset_faults().is_ok() && arm.enable().is_ok();
            if !ok {
                return Ok(self.report(Hold::Recovering, None, None));
            }
            self.recovering = false;
            self.rate.reset();
            self.e_random = self.random_unit();
        }
        // --- Sensing.
        let joints = arm.joint_states(&mut self.joints);
        let wrench = force.read();
        let mut fault = None;
        let mut q = [0.0; N];
        let joints_ok = match joints {
            Ok(()) => {
                for (qi, s) in q.iter_mut().zip(&self.joints) {
                    *qi = s.position;
                }
                q.iter().all(|c| c.is_finite())
            }
            Err(e) => {
                let kind = e.kind();
                if !is_dropout(kind) {
                    fault = Some(device_error("arm", e));
                }
                false
            }
        };
        let force_mag = match wrench {
            Ok(w) if w.wrench.is_finite() => Some(w.wrench.force.norm()),
            Ok(_) => None,
            Err(e) => {
                if !is_dropout(e.kind()) && fault.is_none() {
                    fault = Some(device_error("force sensor", e));
                }
                None
            }
        };
        if let Some(f) = fault {
            let in_cut = matches!(self.state, State::ApplyTool(_) | State::Escape);
            if in_cut && matches!(f.kind(), ErrorKind::DeviceFault(_)) {
                // The saw binds: the drives latched a following error.
                let dir = self.backward_dir(None);
                self.jam(dir);
                return Ok(self.report(Hold::Recovering, None, None));
            }
            self.stop(arm);
            return Err(f);
        }
        let tool = if joints_ok {
            Some(self.rate.forward_jacobian(&q).0)
        } else {
            None
        };
        let (Some(tool_pose), Some(f)) = (tool, force_mag) else {
            self.dropout = true;
            self.good_ticks = 0;
            self.dropout_ticks += 1;
            self.stop(arm);
            return Ok(self.report(Hold::Dropout, tool, force_mag));
        };
        if self.dropout {
            self.good_ticks += 1;
            if self.good_ticks < self.config.resume_ticks {
                self.dropout_ticks += 1;
                self.stop(arm);
                return Ok(self.report(Hold::Dropout, tool, force_mag));
            }
            self.dropout = false;
        }
        if self.paused || matches!(self.state, State::Done | State::Aborted) {
            self.stop(arm);
            let hold = if self.paused {
                Hold::Paused
            } else {
                Hold::None
            };
            return Ok(self.report(hold, tool, force_mag));
        }
        // --- Behaviour: state machine and assemblage.
        let (mut sum, mut active) = self.assemblage(&tool_pose, f, dt);
        if self.config.mode == Mode::Manual || self.config.gain_teleoperation != 0.0 {
            let gain = if self.config.mode == Mode::Manual {
                1.0
            } else {
                self.config.gain_teleoperation
            };
            let t = teleoperation(&Teleoperation {
                master: *master,
                k_v: self.config.k_v,
                k_omega: self.config.k_omega,
            });
            if t != Vector6::zeros() {
                active.teleoperation = true;
                sum += t * gain;
            }
        }
        if self.state == State::Done || self.state == State::Escape && self.recovering {
            self.stop(arm);
            let mut r = self.report(Hold::None, tool, force_mag);
            r.active = active;
            return Ok(r);
        }
        let cmd = self.rate.solve(&q, &sum, dt);
        if let Err(e) = arm.command_velocities(&cmd.qdot) {
            let kind = e.kind();
            if matches!(self.state, State::ApplyTool(_) | State::Escape)
                && matches!(kind, ErrorKind::DeviceFault(_))
            {
                let dir = self.backward_dir(Some(&tool_pose));
                self.jam(dir);
                return Ok(self.report(Hold::Recovering, tool, force_mag));
            }
            if !is_dropout(kind) {
                self.stop(arm);
                return Err(device_error("arm", e));
            }
        }
        Ok(TickReport {
            state: self.state,
            hold: Hold::None,
            active,
            twist: sum,
            qdot: cmd.qdot,
            base_from_tool: tool,
            force: force_mag,
            s: self.path.map(|p| p.nearest(&tool_pose.translation.vector)),
        })
    }

    fn backward_dir(&self, tool: Option<&Isometry3<f64>>) -> Vector3<f64> {
        match (self.path, tool) {
            (Some(p), Some(t)) => p.tangent(p.nearest(&t.translation.vector)),
            _ => self.escape_dir,
        }
    }

    /// The goal of move_to_goal: the stand-off pose above the path's start.
    fn approach_goal(&self, path: &ArcPath) -> (Vector3<f64>, Rotation3<f64>) {
        let c = self.config;
        let r = path.pipe().radius + c.blade_radius + c.standoff;
        (path.centre() + path.radial(0.0) * r, path.orientation(0.0))
    }

    #[allow(clippy::too_many_lines)]
    fn assemblage(&mut self, tool: &Isometry3<f64>, f: f64, dt: f64) -> (Vector6<f64>, Active) {
        let c = self.config;
        let mut sum = Vector6::zeros();
        let mut active = Active::default();
        let Some(path) = self.path else {
            return (sum, active);
        };
        let p = tool.translation.vector;
        let rot = tool.rotation.to_rotation_matrix();
        let d_surface = path.pipe().surface_distance(&p);
        let a = rot * Vector3::z();
        let s_now = path.nearest(&p);
        let contact = f > c.contact_force;
        let align = |desired: &Rotation3<f64>, s: f64| {
            align_tool(&AlignTool {
                current: rot,
                desired: *desired,
                d: d_surface,
                w_max: c.align_w_max,
                s,
            })
        };
        let avoid = || {
            avoid_obstacle(&AvoidObstacle {
                p,
                tool_radius: c.blade_radius,
                obstacles: &self.obstacles,
                gain: c.avoid_gain,
                s: c.avoid_s,
                r: c.avoid_r,
                saturation: c.avoid_max,
                nearest: c.avoid_nearest,
            })
        };
        let on_path = |target: &Vector3<f64>| {
            stay_on_path(&StayOnPath {
                p,
                centre: *target,
                w_max: c.path_w_max,
                s: c.path_s,
            })
        };
        match self.state {
            State::Manual | State::Inspection | State::Done | State::Aborted => {}
            State::MoveToGoal(stage) => {
                let (goal, goal_rot) = self.approach_goal(&path);
                let dist = (goal - p).norm();
                match stage {
                    MoveStage::GrossMoveForward => {
                        if dist <= c.mid_range {
                            self.state = State::MoveToGoal(MoveStage::MidRangeTracking);
                        }
                        sum += move_forward(&MoveForward {
                            p,
                            p_next: goal,
                            delta: tool.rotation,
                            delta_next: tool.rotation,
                            speed: c.gross_speed,
                            turn_rate: 0.0,
                        });
                        active.move_forward = true;
                        sum += align(&goal_rot, c.align_s_far);
                        active.align_tool = true;
                        let v = avoid();
                        if v != Vector6::zeros() {
                            sum += v;
                            active.avoid_obstacle = true;
                        }
                    }
                    MoveStage::MidRangeTracking => {
                        sum += stay_on_path(&StayOnPath {
                            p,
                            centre: goal,
                            w_max: c.gross_speed,
                            s: c.mid_range_s,
                        });
                        active.stay_on_path = true;
                        sum += align(&goal_rot, c.align_s_far);
                        active.align_tool = true;
                        let v = avoid();
                        if v != Vector6::zeros() {
                            sum += v;
                            active.avoid_obstacle = true;
                        }
                        if dist < c.on_path_tolerance * 5.0
                            && rot_err(&rot, &goal_rot) < c.align_tolerance
                        {
                            self.state = State::MoveToGoal(MoveStage::CloseRangeDocking);
                            self.dock_start = Some(p);
                        }
                    }
                    MoveStage::CloseRangeDocking => {
                        // Slowly along the surface normal (the goal's
                        // approach vector), kept on the normal line.
                        let a_goal = goal_rot * Vector3::z();
                        let along = (p - goal).dot(&a_goal);
                        let line = goal + a_goal * along;
                        sum += on_path(&line);
                        active.stay_on_path = true;
                        sum += align(&goal_rot, c.align_s_far);
                        active.align_tool = true;
                        let v = a_goal * c.docking_speed;
                        sum += Vector6::new(v.x, v.y, v.z, 0.0, 0.0, 0.0);
                        active.move_forward = true;
                        if contact {
                            self.state = State::ApplyTool(ToolStage::Plunge);
                            self.no_contact = 0.0;
                        } else if along > c.standoff + 0.02 {
                            // Failure edge: no work piece where the model
                            // put it; inspect again.
                            self.state = State::Inspection;
                            self.path = None;
                        }
                    }
                }
            }
            State::ApplyTool(stage) => {
                let target = path.point(s_now);
                let desired = path.orientation(s_now);
                match stage {
                    ToolStage::Plunge | ToolStage::Cut => {
                        sum += on_path(&target);
                        active.stay_on_path = true;
                        sum += align(&desired, c.align_s_near);
                        active.align_tool = true;
                        sum += tool_offset(&ToolOffset {
                            a,
                            d: d_surface,
                            offset: path.offset(),
                            w_max: c.offset_w_max,
                            s: c.offset_s,
                        });
                        active.tool_offset = true;
                        if stage == ToolStage::Plunge {
                            if (target - p).norm() < c.on_path_tolerance
                                && rot_err(&rot, &desired) < c.align_tolerance
                            {
                                self.state = State::ApplyTool(ToolStage::Cut);
                            }
                        } else {
                            let s_next = (s_now + c.lookahead).min(path.length());
                            sum += move_forward(&MoveForward {
                                p,
                                p_next: path.point(s_next),
                                delta: tool.rotation,
                                delta_next: UnitQuaternion::from_rotation_matrix(
                                    &path.orientation(s_next),
                                ),
                                speed: c.cut_speed,
                                turn_rate: c.cut_speed / path.radius(),
                            });
                            active.move_forward = true;
                            if s_now >= path.length() - 1e-4 {
                                self.state = State::ApplyTool(ToolStage::Retract);
                            }
                        }
                        if f > c.jam_force {
                            let dir = path.tangent(s_now);
                            self.jam(dir);
                            return (Vector6::zeros(), Active::default());
                        }
                        if contact {
                            self.no_contact = 0.0;
                        } else {
                            self.no_contact += dt;
                            if self.no_contact > c.contact_lost_time {
                                // Failure edge: the work piece is not where
                                // the tool is; approach again.
                                self.state = State::MoveToGoal(MoveStage::MidRangeTracking);
                            }
                        }
                    }
                    ToolStage::Retract => {
                        let v = -a * c.docking_speed * 2.0;
                        sum += Vector6::new(v.x, v.y, v.z, 0.0, 0.0, 0.0);
                        active.move_forward = true;
                        if d_surface > c.blade_radius + c.standoff {
                            self.state = State::Done;
                        }
                    }
                }
            }
            State::Escape => {
                sum += escape(&Escape {
                    e_random: self.e_random,
                    v_path: self.escape_dir,
                    v1: c.escape_v1,
                    v2: c.escape_v2,
                    w: c.escape_w,
                });
                active.escape = true;
                self.escape_left -= dt;
                if self.escape_left <= 0.0 {
                    self.recoveries += 1;
                    self.state = State::ApplyTool(ToolStage::Plunge);
                    self.no_contact = 0.0;
                }
            }
        }
        (sum, active)
    }
}
