//! The daemon's 1 kHz loop lateness with the controllers loaded.
//!
//! `cargo bench -p hotcell --bench daemon_lateness` starts `hotcell run
//! config/sim-cell.toml` (free-running, real time: absolute deadlines at
//! the cell's 1 ms) as a child process and runs the controllers in this,
//! another, process over iceoryx2 for `SECONDS`: the cobot controller
//! (free mode, `CobotController` on `IpcWheel`s + `IpcCylinder` +
//! `IpcForceSensor`, ticking every daemon cycle) and an arm jog (a joint
//! velocity command on `IpcArm` every cycle, with the wrist sensor read),
//! heartbeating every cycle. It then prints the daemon loop's lateness
//! distribution (p50, p99, p99.9, max, misses) from its `daemon/loop_stats`
//! — the whole run's, the few cycles before the controllers arm included
//! (the count is printed) — and the daemon's own closing line.
//!
//! The runtime's `ipc` bench (`cargo bench -p hotcell-runtime --bench
//! ipc`) prints the raw and HAL round trips and the lateness of a bare
//! 1 kHz loop; this one is the daemon's, loaded. On a shared 2-core
//! machine read the distribution, not one number. Figures only; nothing
//! asserted.

#![allow(missing_docs, clippy::unwrap_used, clippy::expect_used)]

use core::time::Duration;
use std::io::{BufRead as _, BufReader, Read as _};
use std::process::{Command, Stdio};
use std::time::Instant;

use hotcell_controllers::cobot::CobotController;
use hotcell_hal::force::{ForceSensor as _, ForceSensorBias as _, Wrench};
use hotcell_hal::servo::{Arm as _, ArmVelocity as _};
use hotcell_runtime::hal_backend::{self, IpcForceSensor};
use hotcell_runtime::ipc::{
    self, HeartbeatMsg, Ipc, LoopStatsMsg, SAFETY_ARMED, SAFETY_SAFE, SafetyStateMsg,
};
use nalgebra::Vector3;

/// Seconds the controllers run.
const SECONDS: u64 = 10;

fn micros(ns: u64) -> f64 {
    ns as f64 / 1e3
}

#[allow(clippy::too_many_lines)]
fn main() {
    let root = env!("CARGO_MANIFEST_DIR");
    let config = hotcell::config::load(format!("{root}/config/sim-cell.toml")).unwrap();
    let cell = format!("bench-lateness-{}", std::process::id());
    let mut daemon = Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args([
            "run",
            "config/sim-cell.toml",
            "--name",
            &cell,
            "--heartbeat-deadline",
            "50",
            "--driver-deadline",
            "20",
        ])
        .current_dir(root)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(daemon.stdout.take().unwrap());
    let mut line = String::new();
    while !line.contains("waiting for a controller") {
        line.clear();
        assert!(out.read_line(&mut line).unwrap() > 0, "the daemon ended");
    }

    // The controllers' devices over iceoryx2.
    let id = (u64::from(std::process::id()) << 24) ^ 0x00be_7c11;
    let ipc = Ipc::new(false).unwrap();
    let stale = Duration::from_millis(200);
    let (cobot_config, home) = hotcell::telecollab::cobot_controller(&config).unwrap();
    let cobot = config.cobot.as_ref().unwrap().get_ref();
    let steering = cobot.steering_limits().unwrap();
    let cylinder = cobot.cylinder_limits().unwrap();
    let mut ctl = CobotController::new(cobot_config, home).unwrap();
    let mut dev = hal_backend::cobot(&ipc, &cell, id, [steering; 6], cylinder, stale).unwrap();
    let range = Wrench::from_parts(Vector3::repeat(290.0), Vector3::repeat(10.0));
    let mut handle_ft =
        IpcForceSensor::open(&ipc, &cell, "cobot-handle-ft", id, range, stale).unwrap();
    let mut wrist_ft = IpcForceSensor::open(&ipc, &cell, "arm-wrist-ft", id, range, stale).unwrap();
    let sim = hotcell::cell::build_sim(&config).unwrap();
    let local_arm = sim.sim().arm("arm").unwrap();
    let mut arm = hotcell::ipc_arm::IpcArm::open(
        &ipc,
        &cell,
        "arm",
        id,
        local_arm.model().clone(),
        local_arm.joint_limits(),
        stale,
    )
    .unwrap();
    let hb = ipc
        .publisher::<HeartbeatMsg>(&ipc::service_name(&cell, "controller", "heartbeat").unwrap())
        .unwrap();
    let safety = ipc
        .subscriber::<SafetyStateMsg>(&ipc::service_name(&cell, "daemon", "safety").unwrap())
        .unwrap();
    let stats = ipc
        .subscriber::<LoopStatsMsg>(&ipc::service_name(&cell, "daemon", "loop_stats").unwrap())
        .unwrap();

    let (mut seq, mut ticks, mut errors, mut trips) = (0u64, 0u64, 0u64, 0u64);
    let (mut last_cycle, mut armed_at) = (0u64, None::<u64>);
    let mut tared = false;
    let mut was_armed = false;
    let mut started = None::<Instant>;
    let deadline = Instant::now() + Duration::from_secs(SECONDS + 30);
    loop {
        assert!(Instant::now() < deadline, "the controllers never armed");
        if started.is_some_and(|s: Instant| s.elapsed() >= Duration::from_secs(SECONDS)) {
            break;
        }
        let Some(s) = safety.latest().unwrap() else {
            std::thread::sleep(Duration::from_micros(100));
            continue;
        };
        if s.cycle == last_cycle {
            std::thread::sleep(Duration::from_micros(100));
            continue;
        }
        last_cycle = s.cycle;
        seq += 1;
        let armed = s.state == SAFETY_ARMED && s.controller_id == id;
        let epoch = if s.state == SAFETY_SAFE { s.epoch } else { 0 };
        hb.publish(HeartbeatMsg::new(id, seq, epoch)).unwrap();
        if was_armed && !armed {
            trips += 1;
        }
        was_armed = armed;
        if !armed {
            continue;
        }
        armed_at.get_or_insert(s.cycle);
        started.get_or_insert_with(Instant::now);
        if !tared {
            handle_ft.tare().unwrap();
            wrist_ft.tare().unwrap();
            tared = true;
        }
        if ctl
            .tick(
                &mut dev.wheels,
                &mut dev.cylinder,
                &mut handle_ft,
                Duration::from_millis(1),
            )
            .is_err()
        {
            errors += 1;
        }
        // The arm's jog: ±0.1 rad/s on the base joint, 0.5 Hz.
        let t = ticks as f64 * 1e-3;
        let v = 0.1 * (core::f64::consts::PI * t).sin();
        if arm
            .command_velocities(&[v, 0.0, 0.0, 0.0, 0.0, 0.0])
            .is_err()
            || wrist_ft.read().is_err()
        {
            errors += 1;
        }
        ticks += 1;
    }
    // The daemon publishes its statistics every 10 cycles.
    let first = last_cycle;
    let st = loop {
        if let Some(m) = stats.latest().unwrap()
            && m.cycle > first
        {
            break m;
        }
        seq += 1;
        hb.publish(HeartbeatMsg::new(id, seq, 0)).unwrap();
        std::thread::sleep(Duration::from_micros(200));
    };
    let _ = Command::new("kill")
        .args(["-TERM", &daemon.id().to_string()])
        .status();
    let _ = daemon.wait();
    let mut rest = String::new();
    let _ = out.read_to_string(&mut rest);
    println!(
        "hotcell run (free-running, 1 kHz) with the cobot controller + an arm jog out of process for {SECONDS} s \
         ({ticks} controller ticks, {errors} device errors, {trips} trips; armed at cycle {}):",
        armed_at.unwrap_or(0)
    );
    println!(
        "daemon loop lateness   p50 {:>7.1} µs   p99 {:>8.1} µs   p99.9 {:>8.1} µs   max {:>8.1} µs   misses {} of {} ticks",
        micros(st.p50_ns),
        micros(st.p99_ns),
        micros(st.p999_ns),
        micros(st.max_ns),
        st.misses,
        st.samples
    );
    for l in rest.lines().filter(|l| l.contains("stopped at cycle")) {
        println!("{l}");
    }
}
