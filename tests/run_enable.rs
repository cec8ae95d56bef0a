//! `hotcell run` arming a cell whose CiA 402 drive refuses to enable: the
//! arm's drives (emulated nodes on an in-process virtual bus behind an
//! emulated slcan adapter on a pty, as in `run_real`) are brought through
//! the disable/enable handshake on the arm's driver task when a controller
//! arms the cell; joint 1's drive will not enter operation enabled
//! ([`Cia402Emulator::set_refuse_enable`]), so the enable fails and the
//! cell goes safe as `driver-dead`, the drive's error (`enabling failed:
//! …`) in the safety state and in `hotcell status`, nothing panicking. Once
//! the drive accepts again, a fresh arm request arms the cell.
//!
//! [`Cia402Emulator::set_refuse_enable`]: hotcell_sim::emulate::cia402::Cia402Emulator::set_refuse_enable

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use core::time::Duration;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use hotcell_can::cia402::State;
use hotcell_runtime::ipc::{self, HeartbeatMsg, Ipc, SAFETY_ARMED, SAFETY_SAFE, SafetyStateMsg};
use hotcell_runtime::supervisor::SafeReason;

#[path = "support/daemon.rs"]
mod daemon;
#[path = "support/lines.rs"]
mod lines;
#[path = "support/real_cell.rs"]
mod real_cell;
#[path = "support/wait.rs"]
mod wait;

use daemon::{start_daemon, status, stop_daemon};
use wait::wait_for;

use real_cell::CanRig;

/// The loop period (the config's `physics_step`), s.
const PERIOD: f64 = 0.001;

/// The arm's drives on the emulated bus; `refuse` makes joint 1's drive
/// refuse to enable; `states` are the drives' power states, as of the
/// rig's last step.
struct ArmRig {
    can: CanRig,
    refuse: Arc<AtomicBool>,
    states: Arc<Mutex<Vec<State>>>,
}

impl ArmRig {
    fn start() -> Self {
        let text = format!(
            "[cell]\nname = \"rig\"\nseed = 5\nphysics_step = {PERIOD}\n{}",
            real_cell::arm(r#"{ kind = "sim" }"#)
        );
        let (sim, bus) = real_cell::sim_bus(&text);
        let mut drives = real_cell::arm_drives(&bus, &sim);
        let refuse = Arc::new(AtomicBool::new(false));
        let states = Arc::new(Mutex::new(Vec::new()));
        let (refusing, seen) = (Arc::clone(&refuse), Arc::clone(&states));
        let can = CanRig::start(&bus, sim, move || {
            drives[0].set_refuse_enable(refusing.load(Ordering::Relaxed));
            for d in &mut drives {
                d.advance(Duration::ZERO);
            }
            *seen.lock().unwrap() = drives.iter().map(|d| d.state()).collect();
        });
        Self {
            can,
            refuse,
            states,
        }
    }

    fn states(&self) -> Vec<State> {
        self.states.lock().unwrap().clone()
    }
}

/// The controller: heartbeats every millisecond, asking to arm from the
/// epoch in `epoch` (0: not asking).
fn spawn_controller(
    cell: &str,
    id: u64,
    epoch: &Arc<AtomicU32>,
    stop: &Arc<AtomicBool>,
) -> JoinHandle<()> {
    let (cell, epoch, stop) = (cell.to_owned(), Arc::clone(epoch), Arc::clone(stop));
    std::thread::spawn(move || {
        let ipc = Ipc::new(false).unwrap();
        let hb = ipc
            .publisher::<HeartbeatMsg>(
                &ipc::service_name(&cell, "controller", "heartbeat").unwrap(),
            )
            .unwrap();
        let mut seq = 0;
        while !stop.load(Ordering::Relaxed) {
            seq += 1;
            hb.publish(HeartbeatMsg::new(id, seq, epoch.load(Ordering::Relaxed)))
                .unwrap();
            std::thread::sleep(Duration::from_millis(1));
        }
    })
}

#[test]
fn a_drive_that_refuses_to_enable_puts_the_cell_safe_as_driver_dead_with_its_error() {
    let rig = ArmRig::start();
    let cell = format!("real-run-enable-{}", std::process::id());
    let dir = real_cell::temp_dir("run-enable", "refuse");
    let config = dir.join("cell.toml");
    std::fs::write(
        &config,
        format!(
            "[cell]\nname = \"{cell}\"\nseed = 5\nphysics_step = {PERIOD}\n{}",
            real_cell::arm(&real_cell::canopen_arm_backend(&rig.can.path, "[1, 2]"))
        ),
    )
    .unwrap();
    let stderr_path = dir.join("stderr.txt");
    let (daemon, mut out) = start_daemon(&config, &cell, &stderr_path, &[]);

    let ipc = Ipc::new(false).unwrap();
    let safety = ipc
        .subscriber::<SafetyStateMsg>(&ipc::service_name(&cell, "daemon", "safety").unwrap())
        .unwrap();
    let first = wait_for("the first safety state", || safety.latest().unwrap());
    assert_eq!(first.state, SAFETY_SAFE);
    assert_eq!(first.reason, SafeReason::Startup.code());

    // Joint 1's drive refuses to enable; the controller asks to arm.
    rig.refuse.store(true, Ordering::Relaxed);
    let (epoch, stop) = (
        Arc::new(AtomicU32::new(0)),
        Arc::new(AtomicBool::new(false)),
    );
    let id = (u64::from(std::process::id()) << 24) ^ 0x00e1_0001;
    let controller = spawn_controller(&cell, id, &epoch, &stop);
    epoch.store(first.epoch, Ordering::Relaxed);
    // The daemon accepts the request and enables the drives (arming: the
    // daemon's stderr, checked at the end, tells), and the enable fails:
    // safe, for the arm's driver, its error told.
    let tripped = wait_for("the safe state after the failed enable", || {
        safety
            .latest()
            .unwrap()
            .filter(|m| m.state == SAFETY_SAFE && m.reason != SafeReason::Startup.code())
    });
    // The epoch asked for is spent: no more arm requests meanwhile.
    epoch.store(0, Ordering::Relaxed);
    assert_eq!(
        SafeReason::from_code(tripped.reason),
        Some(SafeReason::DriverDead),
        "{}",
        tripped.text()
    );
    assert!(tripped.text().contains("`arm`"), "{}", tripped.text());
    let error = tripped.error();
    assert!(
        error.starts_with("`arm`: enabling failed: ") && error.contains("operation enabled"),
        "{error}"
    );
    assert!(tripped.epoch > first.epoch, "a new epoch");
    let s = status(&cell);
    assert!(
        s.contains("safety: SAFE") && s.contains("driver-dead") && s.contains("`arm`"),
        "{s}"
    );
    assert!(s.contains("\nerror: `arm`: enabling failed: "), "{s}");
    // Nothing was left enabled: joint 1's drive never got there, and the
    // safe state's quick stop takes joint 2's out of operation.
    let states = wait_for("the drives to be out of operation", || {
        let st = rig.states();
        (st.len() == 2 && st.iter().all(|s| *s != State::OperationEnabled)).then_some(st)
    });
    assert_ne!(states[0], State::OperationEnabled);

    // The drive accepts again: a fresh request (the new epoch) arms.
    rig.refuse.store(false, Ordering::Relaxed);
    epoch.store(tripped.epoch, Ordering::Relaxed);
    let armed = wait_for("the cell to arm", || {
        safety.latest().unwrap().filter(|m| m.state == SAFETY_ARMED)
    });
    assert_eq!(armed.controller_id, id, "{}", armed.text());
    wait_for("the drives to be enabled", || {
        rig.states()
            .iter()
            .all(|s| *s == State::OperationEnabled)
            .then_some(())
    });
    assert!(status(&cell).contains("safety: ARMED"));

    stop.store(true, Ordering::Relaxed);
    controller.join().unwrap();
    let errors = stop_daemon(daemon, &mut out, &stderr_path);
    let arming = format!("arming for controller {id:#x}: enabling the drives");
    let (at_arming, at_failure) = (
        errors.find(&arming).expect(&errors),
        errors.find("enabling failed").expect(&errors),
    );
    assert!(at_arming < at_failure, "{errors}");
    eprintln!("{errors}");
}
