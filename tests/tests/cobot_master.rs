//! The cobotic hand controller in free mode as the master input device
//! (`hotcell_controllers::cobot::master`, `kind = "cobot"`) on the
//! simulated cell of `config/sim-cell.toml`: the simulated operator pushes
//! the handle and the master command is the handle's velocity over full
//! scale, along the push; zero inside the deadband and once released (the
//! cobot back at φ = 0); a NaN or stale handle sensor fails the read with
//! a kind that stops motion, and the cobot locks.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use core::time::Duration;

use hotcell::cell::{SimCellHandle, build_sim};
use hotcell::cobot_master::{SimCobotMaster, sim_cobot_master};
use hotcell::config::{self, CellConfig};
use hotcell_controllers::cobot::master::CobotMasterError;
use hotcell_hal::force::Wrench;
use hotcell_hal::operator::{MasterSample, OperatorInput};
use hotcell_hal::wheel::SteeredWheel;
use hotcell_hal::{Device, ErrorKind, Health};
use hotcell_sim::{FaultKind, FaultSpec, OperatorIntent};
use hotcell_tests::config_path;
use nalgebra::{Isometry3, Vector3, Vector6};

/// The read (and cobot tick) period: the handle sensor's 1 kHz.
const DT: Duration = Duration::from_millis(1);

/// The reference cell with a cobot master named `hand` of `backend`.
fn config(backend: &str) -> CellConfig {
    let path = config_path("sim-cell.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let text = format!("{text}\n[[operator_input]]\nname = \"hand\"\nbackend = {backend}\n");
    config::parse(&text, "sim-cell+cobot-master.toml").unwrap()
}

struct Rig {
    handle: SimCellHandle,
    master: SimCobotMaster,
    config: CellConfig,
}

impl Rig {
    fn new(backend: &str) -> Self {
        let config = config(backend);
        let handle = build_sim(&config).unwrap();
        let master = sim_cobot_master(&config, &handle, "hand").unwrap();
        Self {
            handle,
            master,
            config,
        }
    }

    /// `n` periods: read the master (one cobot tick), step the cell.
    fn run(&mut self, n: usize) -> Vec<Result<MasterSample, CobotMasterError>> {
        (0..n)
            .map(|_| {
                let r = self.master.read();
                self.handle.sim().step(DT);
                r
            })
            .collect()
    }

    /// `n` periods, every read succeeding: the commands and the true
    /// platform poses after each step.
    fn run_ok(&mut self, n: usize) -> (Vec<Vector6<f64>>, Vec<Isometry3<f64>>) {
        let mut cmds = Vec::with_capacity(n);
        let mut poses = Vec::with_capacity(n);
        for k in 0..n {
            let s = self
                .master
                .read()
                .unwrap_or_else(|e| panic!("read {k}: {e}"));
            self.handle.sim().step(DT);
            cmds.push(s.command.to_vector6());
            poses.push(self.handle.sim().cobot_truth().unwrap().base_from_platform);
        }
        (cmds, poses)
    }

    fn push(&self, force: Vector3<f64>, torque: Vector3<f64>) {
        self.handle
            .sim()
            .set_operator_intent(OperatorIntent::Push(Wrench::from_parts(force, torque)));
    }

    fn release(&self) {
        self.handle.sim().set_operator_intent(OperatorIntent::Idle);
    }

    /// Every wheel of the cobot reads φ = 0.
    fn wheels_locked(&self) -> bool {
        let cobot = self.config.cobot.as_ref().unwrap().get_ref();
        cobot.wheel_names().unwrap().iter().all(|n| {
            let mut w = self.handle.sim().wheel(n).unwrap();
            w.state().unwrap().angle == 0.0
        })
    }

    fn legs(&self) -> Vector6<f64> {
        self.handle.sim().cobot_truth().unwrap().legs
    }
}

/// The true twist between two poses `h` seconds apart.
fn twist(a: &Isometry3<f64>, b: &Isometry3<f64>, h: f64) -> Vector6<f64> {
    let v = (b.translation.vector - a.translation.vector) / h;
    let w = (b.rotation * a.rotation.inverse()).scaled_axis() / h;
    Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

fn mean(v: &[Vector6<f64>]) -> Vector6<f64> {
    v.iter().sum::<Vector6<f64>>() / v.len() as f64
}

#[test]
fn the_command_follows_the_push_at_the_handle_velocity_over_full_scale() {
    let mut rig = Rig::new(r#"{ kind = "cobot", deadband = 0.05 }"#);
    let c = *rig.master.config();
    let (cmds, _) = rig.run_ok(200);
    assert!(cmds.iter().all(|v| *v == Vector6::zeros()), "hands off");
    let d = c.deadband;
    for (force, torque, axis, label) in [
        (Vector3::new(0.5, 0.0, 0.0), Vector3::zeros(), 0, "+x"),
        (Vector3::new(0.0, -0.6, 0.0), Vector3::zeros(), 1, "-y"),
        (Vector3::new(0.0, 0.0, 0.5), Vector3::zeros(), 2, "+z"),
        (Vector3::zeros(), Vector3::new(0.0, 0.0, 0.15), 5, "+wz"),
    ] {
        rig.push(force, torque);
        let (cmds, poses) = rig.run_ok(600);
        // The last 200 ms (ten tremor periods): the command's mean against
        // the true handle velocity, normalised and deadbanded.
        let m = mean(&cmds[400..]);
        let truth = twist(&poses[399], &poses[599], 0.2);
        let fs = Vector6::from_fn(|i, _| {
            if i < 3 {
                c.linear_full_scale
            } else {
                c.angular_full_scale
            }
        });
        let n = truth.component_div(&fs);
        let part = |v: &Vector6<f64>| {
            if axis < 3 {
                v.fixed_rows::<3>(0).norm()
            } else {
                v.fixed_rows::<3>(3).norm()
            }
        };
        let want = n * ((part(&n) - d) / ((1.0 - d) * part(&n)));
        let sign = if label.starts_with('-') { -1.0 } else { 1.0 };
        println!(
            "push {label}: command (mean, last 200 ms) {:?}, from the true velocity {:?}",
            m.as_slice(),
            want.as_slice()
        );
        // Along the push, with its sign, and well out of the deadband.
        assert!(sign * m[axis] > 0.1, "{label}: {m}");
        // The handle's velocity over full scale, shaped (means over the
        // same window; 5 % of the pushed component on every component of
        // the pushed part).
        let r = if axis < 3 { 0..3 } else { 3..6 };
        let err = r.map(|i| (m[i] - want[i]).abs()).fold(0.0, f64::max);
        assert!(err < 0.05 * want[axis].abs(), "{label}: {m} vs {want}");
        // In the direction of the hand's force (push plus the operator's
        // 0.2 N, −0.1 N bias) or torque.
        let (cmd, hand) = if axis < 3 {
            (
                m.fixed_rows::<3>(0).into_owned(),
                force + Vector3::new(0.2, -0.1, 0.0),
            )
        } else {
            (m.fixed_rows::<3>(3).into_owned(), torque)
        };
        let cos = cmd.normalize().dot(&hand.normalize());
        println!("  cos(command, hand) = {cos:.4}");
        assert!(cos > 0.95, "{label}: {cos}");
        rig.release();
        rig.run_ok(3000);
    }
}

#[test]
fn zero_inside_the_deadband_and_when_released_with_the_cobot_locked() {
    let mut rig = Rig::new(r#"{ kind = "cobot", deadband = 0.6 }"#);
    rig.run_ok(100);
    // A light push (the operator adds a 0.2 N bias along x and a 0.3 N
    // tremor): the handle moves, slower than the deadband.
    rig.push(Vector3::new(0.0, 0.2, 0.0), Vector3::zeros());
    let legs0 = rig.legs();
    let (cmds, poses) = rig.run_ok(1000);
    let moved = (poses[999].translation.vector - poses[0].translation.vector).norm();
    let vmax = poses
        .windows(20)
        .map(|w| twist(&w[0], &w[19], 0.019).fixed_rows::<3>(0).norm())
        .fold(0.0, f64::max);
    println!("inside the deadband: moved {moved:.4} m, at most {vmax:.4} m/s");
    assert!(moved > 5e-3, "the handle moved: {moved}");
    assert!(vmax < 0.6 * 0.1, "{vmax}");
    assert!(cmds.iter().all(|v| *v == Vector6::zeros()));
    assert_ne!(rig.legs(), legs0);
    // A firm push: out of the deadband.
    rig.push(Vector3::new(0.0, 1.0, 0.0), Vector3::zeros());
    let (cmds, _) = rig.run_ok(500);
    assert!(cmds[499][1] > 0.3, "{}", cmds[499]);
    // Released: the command exactly zero, every wheel back at φ = 0, the
    // platform still.
    rig.release();
    let (cmds, _) = rig.run_ok(3000);
    let first_zero = cmds
        .iter()
        .rposition(|v| *v != Vector6::zeros())
        .map_or(0, |k| k + 1);
    println!("released: command zero from {first_zero} ms");
    assert!(first_zero < 600, "{first_zero}");
    assert!(rig.wheels_locked());
    let legs = rig.legs();
    rig.run_ok(200);
    assert_eq!(rig.legs(), legs, "locked: the actuators do not move");
}

#[test]
fn a_nan_or_stale_handle_sensor_stops_motion_not_a_command() {
    for (kind, want) in [
        (FaultKind::Nan, ErrorKind::InvalidData),
        (FaultKind::Stuck, ErrorKind::Stale),
    ] {
        let mut rig = Rig::new(r#"{ kind = "cobot" }"#);
        rig.push(Vector3::new(1.0, 0.0, 0.0), Vector3::zeros());
        let (cmds, _) = rig.run_ok(500);
        assert!(cmds[499][0] > 0.3);
        let at = rig.handle.sim().now().as_secs_f64();
        rig.handle
            .sim()
            .inject(
                "cobot-handle-ft",
                FaultSpec {
                    kind,
                    at,
                    duration: Some(0.5),
                },
            )
            .unwrap();
        let r = rig.run(300);
        let first = r.iter().position(Result::is_err).unwrap();
        let e = r[first].as_ref().unwrap_err();
        println!("{kind:?}: read {first} fails: {e} ({})", e.kind());
        // At once for NaN; a frozen value within the monitor's
        // `max_repeats = 10` samples. Never a command after.
        assert!(first <= 10, "{kind:?}: {first}");
        assert_eq!(e.kind(), want, "{kind:?}: {e}");
        assert!(e.kind().requires_safe_state());
        let bad_from = first;
        // The wheels were sent to φ = 0: the cobot locks while the fault
        // lasts (the servos slew at their rate), and every read during it
        // is refused.
        assert!(r[bad_from..].iter().all(Result::is_err), "{kind:?}");
        assert!(rig.wheels_locked(), "{kind:?}");
        assert!(!matches!(rig.master.health(), Health::Ok));
        let legs = rig.legs();
        rig.run(100);
        assert_eq!(rig.legs(), legs, "{kind:?}: the actuators do not move");
    }
}

#[test]
fn a_starved_reader_locks_and_latches() {
    let mut rig = Rig::new(r#"{ kind = "cobot", max_period = 0.01 }"#);
    rig.push(Vector3::new(1.0, 0.0, 0.0), Vector3::zeros());
    rig.run_ok(300);
    rig.handle.sim().step(Duration::from_millis(15));
    let e = rig.master.read().unwrap_err();
    assert!(matches!(e, CobotMasterError::Starved { .. }), "{e}");
    assert_eq!(e.kind(), ErrorKind::Stale);
    rig.run(300);
    assert!(rig.wheels_locked());
    assert_eq!(rig.master.latched(), Some(ErrorKind::Stale));
}

/// The cobot master as the master of the teleautonomy controller's
/// teleoperation schema (manual mode: the schema alone; in teleautonomy
/// the same command is the operator's bias): with `k_v`, `k_Ω` the
/// master's full scales, the saw follows the handle 1:1 (the hand
/// controller's base frame taken as the arm's), and stops when the
/// handle is released.
#[test]
fn the_cobot_master_drives_the_teleauto_controllers_teleoperation_schema() {
    use hotcell_controllers::teleauto::{Mode, TeleautoConfig, TeleautoController};
    use hotcell_hal::servo::Arm;

    const TICK: Duration = Duration::from_millis(2);
    let mut rig = Rig::new(r#"{ kind = "cobot" }"#);
    let c = *rig.master.config();
    let sim = rig.handle.sim().clone();
    let mut arm = sim.arm("arm").unwrap();
    let chain = arm.model().clone();
    let limits = arm.joint_limits();
    arm.enable().unwrap();
    let mut wrist = rig.handle.monitored_force_sensor("arm-wrist-ft").unwrap();
    let config = TeleautoConfig {
        dt: TICK.as_secs_f64(),
        mode: Mode::Manual,
        k_v: c.linear_full_scale,
        k_omega: c.angular_full_scale,
        ..TeleautoConfig::default()
    };
    let mut ctl = TeleautoController::<6>::try_new(config, &chain, &limits).unwrap();
    let mut run = |rig: &mut Rig, n: usize| {
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            let m = rig.master.read().unwrap().command.to_vector6();
            let r = ctl.tick(&mut arm, &mut wrist, &m).unwrap();
            sim.step(TICK);
            let tool = sim.arm_tool_pose("arm").unwrap().translation.vector;
            let handle = sim
                .cobot_truth()
                .unwrap()
                .base_from_platform
                .translation
                .vector;
            out.push((m, r.twist, tool, handle));
        }
        out
    };
    run(&mut rig, 100);
    rig.push(Vector3::new(0.0, 0.4, 0.3), Vector3::zeros());
    let pushed = run(&mut rig, 500);
    // The schema: v = k_v·v_m, Ω = k_Ω·Ω_m, on every tick.
    for (m, twist, _, _) in &pushed {
        let want = Vector6::from_fn(|i, _| m[i] * if i < 3 { config.k_v } else { config.k_omega });
        assert!((twist - want).amax() < 1e-12, "{twist} vs {want}");
    }
    // The last 0.5 s: the saw moved as the handle did (deadband aside).
    let (a, b) = (&pushed[250], &pushed[499]);
    let tool = b.2 - a.2;
    let handle = b.3 - a.3;
    let cos = tool.normalize().dot(&handle.normalize());
    let ratio = tool.norm() / handle.norm();
    println!(
        "teleoperation through the cobot: handle moved {:.4} m, saw {:.4} m (ratio {ratio:.3}, cos {cos:.4})",
        handle.norm(),
        tool.norm()
    );
    assert!(handle.norm() > 0.01, "{handle}");
    assert!(cos > 0.98, "{cos}");
    // 1:1 but for the deadband: the handle's speed `n` (of full scale)
    // gives `(n − d)/(1 − d)`.
    let window = 249.0 * TICK.as_secs_f64();
    let (d, n) = (c.deadband, handle.norm() / window / c.linear_full_scale);
    let want = (n - d) / ((1.0 - d) * n);
    assert!((ratio - want).abs() < 0.03 * want, "{ratio} vs {want}");
    // Released: the command comes to zero and the saw stops.
    rig.release();
    let released = run(&mut rig, 1500);
    assert!(
        released[1000..]
            .iter()
            .all(|(m, t, _, _)| *m == Vector6::zeros() && *t == Vector6::zeros())
    );
    let drift = (released[1499].2 - released[1100].2).norm();
    assert!(drift < 1e-4, "the saw still moves: {drift}");
}
