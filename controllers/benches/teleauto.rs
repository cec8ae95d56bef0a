//! Teleautonomy's control-cycle budget.
//!
//! `cargo bench -p hotcell-controllers --bench teleauto` prints the compute
//! time of one `TeleautoController::tick` (all schemas of the cut's
//! assemblage, coordination, the state machine and the damped-least-squares
//! resolved-rate solve) on in-memory HAL devices (an arm integrating its
//! joint rates, a force sensor reading a steady cutting force), against the
//! arm's control period, the resolved-rate solve alone and avoid_obstacle
//! over a range map's worth of obstacle points. (How much faster
//! than real time the whole demo phase runs is printed by the root
//! package's `realtime` bench and by `hotcell demo`.)

#![allow(missing_docs)]

use core::convert::Infallible;
use std::hint::black_box;
use std::time::Instant;

use hotcell_controllers::teleauto::schemas::{AvoidObstacle, avoid_obstacle};
use hotcell_controllers::teleauto::{
    CutSpec, Mode, PipeModel, RateConfig, ResolvedRate, State, TeleautoConfig, TeleautoController,
    ToolStage,
};
use hotcell_hal::force::{ForceSensor, Wrench, WrenchSample};
use hotcell_hal::servo::{Arm, ArmVelocity, JointLimits, JointState};
use hotcell_hal::{Bounds, ErrorType, Timestamp};
use hotcell_kinematics::chain::SerialChain;
use nalgebra::{Point3, Vector3, Vector6};

struct MemArm {
    chain: SerialChain,
    q: [f64; 6],
    v: [f64; 6],
    t: u64,
}

impl ErrorType for MemArm {
    type Error = Infallible;
}

fn limits() -> Vec<JointLimits> {
    (0..6)
        .map(|_| JointLimits {
            position: Bounds::try_new(-6.0, 6.0).unwrap_or_else(|_| unreachable!()),
            max_velocity: 3.0,
            max_acceleration: 10.0,
            max_effort: 100.0,
        })
        .collect()
}

impl Arm for MemArm {
    fn dof(&self) -> usize {
        6
    }
    fn model(&self) -> &SerialChain {
        &self.chain
    }
    fn joint_limits(&self) -> Vec<JointLimits> {
        limits()
    }
    fn enable(&mut self) -> Result<(), Infallible> {
        Ok(())
    }
    fn disable(&mut self) -> Result<(), Infallible> {
        Ok(())
    }
    fn reset_faults(&mut self) -> Result<(), Infallible> {
        Ok(())
    }
    fn quick_stop(&mut self) -> Result<(), Infallible> {
        Ok(())
    }
    fn joint_states(&mut self, out: &mut [JointState]) -> Result<(), Infallible> {
        for (o, (q, v)) in out.iter_mut().zip(self.q.iter().zip(&self.v)) {
            *o = JointState {
                stamp: Timestamp::from_nanos(self.t),
                position: *q,
                velocity: *v,
                effort: 0.0,
            };
        }
        Ok(())
    }
}

impl ArmVelocity for MemArm {
    fn command_velocities(&mut self, v: &[f64]) -> Result<(), Infallible> {
        self.v.copy_from_slice(v);
        for (q, v) in self.q.iter_mut().zip(v) {
            *q += v * 0.002;
        }
        self.t += 2_000_000;
        Ok(())
    }
}

struct MemForce(u64);

impl ErrorType for MemForce {
    type Error = Infallible;
}

impl ForceSensor for MemForce {
    fn range(&self) -> Wrench {
        Wrench::from_parts(Vector3::repeat(290.0), Vector3::repeat(10.0))
    }
    fn read(&mut self) -> Result<WrenchSample, Infallible> {
        self.0 += 1;
        Ok(WrenchSample {
            stamp: Timestamp::from_nanos(self.0 * 2_000_000),
            sequence: self.0,
            wrench: Wrench::from_parts(Vector3::new(0.0, 0.0, 30.0), Vector3::zeros()),
            saturated: false,
        })
    }
}

fn main() {
    let chain = SerialChain::reference_6dof();
    let q0 = [3.0, -2.0, 2.0, -1.5, -1.5, 0.0];
    let mut arm = MemArm {
        chain: chain.clone(),
        q: q0,
        v: [0.0; 6],
        t: 0,
    };
    let start = chain
        .forward(&q0)
        .unwrap_or_else(|_| unreachable!("finite joints"));
    // A pipe whose cut starts right at the tool: the controller is put
    // straight into the cut (the most expensive assemblage).
    let radius = 0.15;
    let a = start.rotation * Vector3::z();
    let axis = start.rotation * Vector3::y();
    let centre = start.translation.vector + a * (radius + 0.08);
    let pipe = PipeModel::try_new(centre, nalgebra::Unit::new_normalize(axis), radius)
        .unwrap_or_else(|_| unreachable!());
    let config = TeleautoConfig {
        mode: Mode::Teleautonomy,
        cut: CutSpec {
            station: 0.0,
            start_direction: -a,
            sweep: -1.0,
            offset: 0.08,
            axle_along_axis: true,
        },
        ..TeleautoConfig::default()
    };
    let mut ctl = TeleautoController::<6>::try_new(config, &chain, &limits())
        .unwrap_or_else(|e| panic!("controller: {e}"));
    ctl.set_pipe(&pipe).unwrap_or_else(|e| panic!("pipe: {e}"));
    let mut force = MemForce(0);
    let master = Vector6::zeros();
    let n = 20_000;
    // Per-state compute time (the cut's assemblage is the most expensive).
    let mut ticks = [0u32; 3];
    let mut secs = [0.0f64; 3];
    for _ in 0..n {
        let t0 = Instant::now();
        let r = ctl
            .tick(&mut arm, &mut force, black_box(&master))
            .unwrap_or_else(|e| panic!("tick: {e}"));
        let dt = t0.elapsed().as_secs_f64();
        let k = match r.state {
            State::MoveToGoal(_) => 0,
            State::ApplyTool(ToolStage::Cut) => 1,
            _ => 2,
        };
        ticks[k] += 1;
        secs[k] += dt;
    }
    let dt = ctl.config().dt;
    let cut = secs[1] / f64::from(ticks[1].max(1));
    println!(
        "teleauto tick while cutting (move_forward + stay_on_path + align_tool + tool_offset + \
         teleoperation, coordination, state machine, DLS IK, 6 joints): {:.2} µs per cycle over \
         {} ticks; control period {:.1} ms ({:.0} Hz): {:.2}% of the period, {:.0}× faster than \
         real time",
        cut * 1e6,
        ticks[1],
        dt * 1e3,
        1.0 / dt,
        100.0 * cut / dt,
        dt / cut,
    );
    println!(
        "  move_to_goal ticks {:.2} µs ({}), other states {:.2} µs ({})",
        secs[0] / f64::from(ticks[0].max(1)) * 1e6,
        ticks[0],
        secs[2] / f64::from(ticks[2].max(1)) * 1e6,
        ticks[2]
    );
    let mut rate = ResolvedRate::<6>::try_new(&chain, &limits(), RateConfig::default())
        .unwrap_or_else(|e| panic!("rate: {e}"));
    let twist = Vector6::new(0.01, 0.0, -0.005, 0.0, 0.02, 0.0);
    let t0 = Instant::now();
    let mut acc = 0.0;
    for _ in 0..n {
        acc += rate.solve(black_box(&q0), black_box(&twist), 0.002).qdot[0];
    }
    black_box(acc);
    println!(
        "resolved-rate DLS solve alone: {:.2} µs",
        t0.elapsed().as_secs_f64() / f64::from(n) * 1e6
    );
    // avoid_obstacle over a perceived range map's obstacle points (the
    // obstacle suite's scene gives ≈ 12 000: the floor and a box), the
    // cost move_to_goal adds per tick.
    let points: Vec<Point3<f64>> = (0..12_000)
        .map(|i| {
            let f = f64::from(i);
            Point3::new(0.3 + (f * 0.618).fract(), (f * 0.377).fract() - 0.5, 0.05)
        })
        .collect();
    let p = start.translation.vector;
    let reps = 2_000u32;
    let t0 = Instant::now();
    let mut acc = 0.0;
    for _ in 0..reps {
        acc += avoid_obstacle(&AvoidObstacle {
            p: black_box(p),
            tool_radius: 0.1,
            obstacles: black_box(&points),
            gain: 0.1,
            s: 0.06,
            r: 0.015,
            saturation: 0.3,
            nearest: 4,
        })[0];
    }
    black_box(acc);
    println!(
        "avoid_obstacle over {} obstacle points: {:.2} µs",
        points.len(),
        t0.elapsed().as_secs_f64() / f64::from(reps) * 1e6
    );
}
