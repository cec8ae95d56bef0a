//! Teleautonomy with the arm's drives behind the CAN stack (issue 6,
//! done-when 3): the same controller and experiment code as
//! `teleauto_cut.rs` (`hotcell::teleauto::run_cut_on`), the arm a
//! `hotcell_drivers::arm::ServoArm` of six `Cia402Servo`s on one
//! `CanNetwork` over the in-process virtual bus, each talking to an
//! emulated CiA 402 drive (`hotcell_sim::emulate::cia402`) whose motor is
//! the simulated arm's joint.
//!
//! Time is lockstep: the emulated nodes answer inside the network's sends,
//! and after every control tick the first emulator steps the cell (the
//! others refresh from the plant and send their heartbeats), then the
//! network runs the tick's one bus cycle (the drives' staged set-points,
//! one SYNC, their TPDOs); the drivers' HAL calls in the tick put no SYNC
//! on the bus.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use core::time::Duration;

use hotcell::cell::build_sim;
use hotcell::config::{self, CellConfig};
use hotcell::teleauto::{
    CutFaults, CutMetrics, CutParams, DOF, Driver, GroundTruthPipe, run_cut, run_cut_on,
};
use hotcell_can::canopen::NodeId;
use hotcell_controllers::teleauto::State;
use hotcell_drivers::arm::ServoArm;
use hotcell_drivers::can::{VirtualBus, VirtualBusConfig, VirtualEndpoint};
use hotcell_drivers::canopen::network::{CanNetwork, NetworkConfig, NodePort};
use hotcell_drivers::cia402::{Cia402Config, Cia402Servo, PositionMode, VelocityMode};
use hotcell_drivers::scale::Scale;
use hotcell_hal::ManualClock;
use hotcell_hal::servo::Arm;
use hotcell_sim::SimServo;
use hotcell_sim::emulate::cia402::{Cia402Emulator, Cia402EmulatorConfig};

type Drive = Cia402Servo<NodePort<VirtualEndpoint>, ManualClock>;

/// Position counts per rad, velocity counts/s per rad/s.
const COUNTS: f64 = 1e6;
const HB_TIMEOUT: Duration = Duration::from_millis(50);
/// Node ids of the six joints, from the base.
const FIRST_NODE: u8 = 1;

fn cell() -> CellConfig {
    config::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/sim-cell.toml"
    ))
    .unwrap()
}

fn pipe() -> GroundTruthPipe {
    GroundTruthPipe {
        name: "pipe".to_owned(),
    }
}

struct CanRig {
    arm: ServoArm<Drive, DOF>,
    emus: Vec<Cia402Emulator<SimServo>>,
    net: CanNetwork<VirtualEndpoint>,
}

/// The sim cell's arm `name` with its joints behind emulated drives on one
/// CAN network.
fn can_arm(config: &CellConfig, handle: &hotcell::cell::SimCellHandle, name: &str) -> CanRig {
    let sim = handle.sim();
    let sim_arm = sim.arm(name).unwrap();
    let chain = sim_arm.model().clone();
    let limits = sim_arm.joint_limits();
    let joints: Vec<String> = config
        .arm
        .iter()
        .map(|a| a.get_ref())
        .find(|a| *a.name.get_ref() == name)
        .unwrap()
        .joints
        .get_ref()
        .iter()
        .map(|j| j.get_ref().name.get_ref().clone())
        .collect();
    assert_eq!(joints.len(), DOF);
    let bus = VirtualBus::new(sim.clock(), VirtualBusConfig::default());
    let net = CanNetwork::new(bus.endpoint(), sim.clock(), NetworkConfig::default());
    let node = |i: usize| NodeId::try_new(FIRST_NODE + u8::try_from(i).unwrap()).unwrap();
    let emus = joints
        .iter()
        .enumerate()
        .map(|(i, j)| {
            let stepper = sim.clone();
            let first = i == 0;
            Cia402Emulator::new(
                &bus,
                sim.servo(j).unwrap(),
                move |dt| {
                    if first {
                        stepper.step(dt);
                    }
                },
                Cia402EmulatorConfig {
                    node: node(i),
                    position_counts_per_unit: COUNTS,
                    velocity_counts_per_unit: COUNTS,
                    rated_torque: limits[i].max_effort,
                    ..Cia402EmulatorConfig::default()
                },
            )
        })
        .collect();
    let drives: Vec<Drive> = joints
        .iter()
        .enumerate()
        .map(|(i, j)| {
            let cfg = Cia402Config {
                name: j.clone(),
                node_id: node(i),
                position: Scale::try_new(COUNTS, 0).unwrap(),
                velocity: Scale::try_new(COUNTS, 0).unwrap(),
                torque: Scale::try_new(1000.0 / limits[i].max_effort, 0).unwrap(),
                limits: limits[i],
                heartbeat_timeout: HB_TIMEOUT,
                sdo_timeout: Duration::from_millis(200),
                pdo_timeout: Duration::from_millis(5),
                // The controller's joint velocities go out at every SYNC.
                position_mode: PositionMode::CyclicSync,
                velocity_mode: VelocityMode::CyclicSync,
                cycle: hotcell::teleauto::DT,
            };
            Cia402Servo::open_on_network(&net, cfg, sim.clock()).unwrap()
        })
        .collect();
    let drives: [Drive; DOF] = drives.try_into().unwrap();
    CanRig {
        arm: ServoArm::try_new(name, chain, drives).unwrap(),
        emus,
        net,
    }
}

fn print(label: &str, m: &CutMetrics) {
    eprintln!(
        "{label:>12}: path RMS {:.4} mm, max {:.4} mm, orientation RMS {:.4}°, max {:.4}°, \
         depth RMS {:.4} mm, {:.3} s, completed {}",
        m.path_rms_mm,
        m.path_max_mm,
        m.orientation_err_deg,
        m.orientation_max_deg,
        m.depth_err_mm,
        m.duration_s,
        m.completed
    );
}

#[test]
fn teleautonomy_cuts_with_the_arm_behind_can_drives() {
    let config = cell();
    let params = CutParams::default();
    // The sim-backend run, for the figures side by side.
    let sim_run = run_cut(&config, Driver::Teleautonomy, &params, &pipe()).unwrap();
    // The same experiment, the arm's joints behind the CAN stack.
    let handle = build_sim(&config).unwrap();
    let mut rig = can_arm(&config, &handle, &params.arm);
    let syncs_before = rig.net.stats().syncs;
    let emus = &mut rig.emus;
    let net = &rig.net;
    // SYNCs on the bus during each tick (the drivers' HAL calls and the
    // tick's network cycle).
    let mut per_tick = Vec::new();
    let mut last = net.stats().syncs;
    let can_run = run_cut_on(
        &config,
        &handle,
        Driver::Teleautonomy,
        &params,
        &pipe(),
        &mut rig.arm,
        &mut |dt| {
            for e in emus.iter_mut() {
                e.advance(dt);
            }
            // The tick's one bus cycle: the six drives' set-points, one
            // SYNC, their actual values for the next tick.
            net.cycle().unwrap();
            let now = net.stats().syncs;
            per_tick.push(now - last);
            last = now;
        },
    )
    .unwrap();
    let (s, c) = (sim_run.metrics, can_run.metrics);
    print("sim arm", &s);
    print("CAN drives", &c);
    eprintln!(
        "  difference: path RMS {:+.2e} mm, max {:+.2e} mm, orientation RMS {:+.2e}°, \
         duration {:+.3} s",
        c.path_rms_mm - s.path_rms_mm,
        c.path_max_mm - s.path_max_mm,
        c.orientation_err_deg - s.orientation_err_deg,
        c.duration_s - s.duration_s
    );
    // Tick by tick, how far the tool's trajectories differ.
    let traj_max = sim_run
        .samples
        .iter()
        .zip(&can_run.samples)
        .map(|(a, b)| {
            (a.world_from_tool.translation.vector - b.world_from_tool.translation.vector).norm()
        })
        .fold(0.0, f64::max);
    eprintln!(
        "  exact: path RMS {:.9} vs {:.9} mm; tool trajectories differ by at most {:.3} µm \
         over {} common ticks",
        s.path_rms_mm,
        c.path_rms_mm,
        traj_max * 1e6,
        sim_run.samples.len().min(can_run.samples.len())
    );
    let stats = rig.net.stats();
    let ticks = can_run.samples.len() as u64;
    eprintln!(
        "  {} ticks, {} SYNCs ({:.1} per tick), {} overflows, {} emergencies",
        ticks,
        stats.syncs - syncs_before,
        (stats.syncs - syncs_before) as f64 / ticks as f64,
        stats.overflows,
        rig.net.emergencies().len()
    );
    // The teleautonomy targets, over the CAN stack.
    assert!(c.completed, "{c:?}");
    assert!(c.path_rms_mm <= 1.0, "{}", c.path_rms_mm);
    assert!(
        c.orientation_err_deg <= 1.0 && c.orientation_max_deg <= 1.0,
        "{c:?}"
    );
    assert_eq!((c.jams, c.recoveries), (0, 0));
    // The drives carried the motion: every tick read and commanded all six
    // joints through the process image, with exactly one SYNC on the bus
    // per tick (the first tick also carries the enabling's cycles), and
    // nothing was lost.
    assert!(per_tick.len() as u64 >= ticks - 1, "{}", per_tick.len());
    let extra: Vec<(usize, u64)> = per_tick
        .iter()
        .copied()
        .enumerate()
        .skip(1)
        .filter(|&(_, n)| n != 1)
        .collect();
    assert!(
        extra.is_empty(),
        "ticks with other than one SYNC: {extra:?}"
    );
    assert_eq!(stats.incomplete_cycles, 0);
    assert_eq!(stats.overflows, 0);
    assert!(rig.net.emergencies().is_empty());
    for (i, e) in rig.emus.iter().enumerate() {
        assert!(e.stats().syncs >= ticks, "node {i}: {:?}", e.stats());
        assert_eq!(e.stats().emcys, 0);
    }
    // Same plant, same controller: the runs agree to well within the target.
    assert!((c.path_rms_mm - s.path_rms_mm).abs() <= 0.1, "{s:?}\n{c:?}");
    assert!((c.duration_s - s.duration_s).abs() <= 0.5, "{s:?}\n{c:?}");
}

#[test]
fn a_jam_over_can_triggers_escape_and_the_cut_completes() {
    let config = cell();
    let params = CutParams {
        faults: CutFaults {
            jam_at: Some(0.4),
            jam_duration: 0.3,
            ..CutFaults::default()
        },
        ..CutParams::default()
    };
    let handle = build_sim(&config).unwrap();
    let mut rig = can_arm(&config, &handle, &params.arm);
    let emus = &mut rig.emus;
    let net = &rig.net;
    let run = run_cut_on(
        &config,
        &handle,
        Driver::Teleautonomy,
        &params,
        &pipe(),
        &mut rig.arm,
        &mut |dt| {
            for e in emus.iter_mut() {
                e.advance(dt);
            }
            // A faulted drive fails nothing: the cycle goes on.
            net.cycle().unwrap();
        },
    )
    .unwrap();
    let m = run.metrics;
    print("CAN, jam", &m);
    eprintln!(
        "  jams {}, recoveries {}, EMCYs per node {:?}, network emergencies {}",
        m.jams,
        m.recoveries,
        rig.emus.iter().map(|e| e.stats().emcys).collect::<Vec<_>>(),
        rig.net.emergencies().len()
    );
    // The jam reached the controller as the drives' fault over the bus.
    assert!(rig.emus.iter().any(|e| e.stats().emcys > 0));
    assert_eq!(m.jams, 1);
    assert_eq!(m.recoveries, 1);
    assert!(run.samples.iter().any(|s| s.state == State::Escape));
    assert!(m.completed, "{m:?}");
    assert!(m.path_rms_mm <= 1.0, "{}", m.path_rms_mm);
}
