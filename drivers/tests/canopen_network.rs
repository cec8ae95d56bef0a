//! Several CiA 402 drives on one CAN interface through
//! `hotcell_drivers::canopen::network`: frames demultiplexed per node, one
//! SYNC producer, an EMCY (or heartbeat loss) of one drive quick-stopping
//! the others, and no drive waiting on another's SDO transfer. Three
//! emulated drives (`hotcell_sim::emulate::cia402`) on one virtual bus,
//! their motors three simulated joints of one arm.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use core::time::Duration;

use hotcell_can::CanBus as _;
use hotcell_can::canopen::NodeId;
use hotcell_can::cia402::Mode;
use hotcell_can::cia402::State;
use hotcell_drivers::can::{VirtualBus, VirtualBusConfig, VirtualEndpoint};
use hotcell_drivers::canopen::network::{CanNetwork, EmergencyCause, NetworkConfig, NodeOptions};
use hotcell_drivers::canopen::{SdoClient, SdoError};
use hotcell_drivers::cia402::{Cia402Config, Cia402Error, Cia402Servo, PositionMode, VelocityMode};
use hotcell_hal::conformance::{Harness, servo};
use hotcell_hal::servo::{Servo, ServoPosition, ServoVelocity};
use hotcell_hal::{Device, Error, ErrorKind, FaultCode, Health, ManualClock, Timestamp};
use hotcell_sim::emulate::cia402::Cia402Emulator;
use hotcell_sim::{FaultKind, FaultSpec, SimCell, SimServo};
use support::{CYCLE, HB_TIMEOUT};

type Net = CanNetwork<VirtualEndpoint>;
type Drive = Cia402Servo<hotcell_drivers::canopen::network::NodePort<VirtualEndpoint>, ManualClock>;

const NODES: [u8; 3] = [11, 12, 13];

struct Rig {
    cell: SimCell,
    emus: Vec<Cia402Emulator<SimServo>>,
    net: Net,
    bus: VirtualBus,
}

impl Harness for Rig {
    fn advance(&mut self, dt: Duration) {
        // The first emulator steps the plant; the others refresh from it.
        for e in &mut self.emus {
            e.advance(dt);
        }
        // Then the bus cycle: the set-points staged during the tick, one
        // SYNC, the TPDOs. (Unplugged, the cycle fails; the drivers learn
        // it from the network.)
        let _ = self.net.cycle();
    }
    fn disconnect(&mut self) {
        self.emus[0].disconnect();
    }
    fn now(&self) -> Timestamp {
        self.cell.now()
    }
}

fn node(i: usize) -> NodeId {
    NodeId::try_new(NODES[i]).unwrap()
}

fn config(i: usize) -> Cia402Config {
    support::servo_config(&format!("j{i}"), node(i), &support::OnVirtual)
}

fn setup() -> (Vec<Drive>, Rig) {
    let cell = support::arm_cell(|i| 0.1 * (i as f64 + 1.0));
    let bus = VirtualBus::new(cell.clock(), VirtualBusConfig::default());
    let net = CanNetwork::new(bus.endpoint(), cell.clock(), NetworkConfig::default());
    let emus = (0..NODES.len())
        .map(|i| {
            let stepper = cell.clone();
            let first = i == 0;
            Cia402Emulator::new(
                &bus,
                cell.servo(&format!("j{i}")).unwrap(),
                move |dt| {
                    if first {
                        stepper.step(dt);
                    }
                },
                support::servo_emu_config(node(i)),
            )
        })
        .collect();
    let drives = (0..NODES.len())
        .map(|i| Cia402Servo::open_on_network(&net, config(i), cell.clock()).unwrap())
        .collect();
    (
        drives,
        Rig {
            cell,
            emus,
            net,
            bus,
        },
    )
}

fn tol() -> servo::Tolerance {
    support::servo_tol()
}

/// One cycle of the cell's fixed-rate loop: every drive read once.
fn read_all(drives: &mut [Drive]) -> Vec<Result<f64, Cia402Error>> {
    drives
        .iter_mut()
        .map(|d| d.state().map(|s| s.position))
        .collect()
}

#[test]
fn each_drive_gets_its_own_frames() {
    let (mut drives, r) = setup();
    for (i, d) in drives.iter_mut().enumerate() {
        let s = d.state().unwrap();
        assert!(
            (s.position - 0.1 * (i as f64 + 1.0)).abs() < 1e-6,
            "drive {i}: {s:?}"
        );
        assert_eq!(d.health(), Health::Ok);
    }
    for e in &r.emus {
        assert_eq!(e.nmt_state(), hotcell_can::canopen::NmtState::Operational);
    }
    // Reading every drive (and commanding them) puts no SYNC on the bus:
    // the network's cycle is the bus' one SYNC per cycle, seen by every
    // (operational) drive.
    let before = r.net.stats();
    let seen: Vec<u64> = r.emus.iter().map(|e| e.stats().syncs).collect();
    for res in read_all(&mut drives) {
        res.unwrap();
    }
    assert_eq!(r.net.stats().syncs, before.syncs);
    for _ in 0..5 {
        r.net.cycle().unwrap();
        for res in read_all(&mut drives) {
            res.unwrap();
        }
    }
    let stats = r.net.stats();
    assert_eq!(stats.syncs, before.syncs + 5);
    assert_eq!(stats.cycles, before.cycles + 5);
    // Each cycle: the two RPDOs of each of the three drives, one SYNC.
    assert_eq!(stats.sent, before.sent + 5 * (3 * 2 + 1));
    assert_eq!(stats.incomplete_cycles, 0);
    for (e, s) in r.emus.iter().zip(seen) {
        assert_eq!(e.stats().syncs, s + 5);
    }
    assert_eq!(stats.overflows, 0);
    // (The boot-up messages of nodes opened later arrived unclaimed.)
    assert_eq!(stats.unclaimed, before.unclaimed);
    // The same node cannot be opened twice.
    let e = Cia402Servo::open_on_network(&r.net, config(1), r.cell.clock()).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::InvalidCommand, "{e}");
    assert!(r.net.port(node(2), NodeOptions::default()).is_err());
}

#[test]
fn position_conformance_on_a_shared_bus() {
    let (mut drives, mut h) = setup();
    let tol = tol();
    // Drive j0 through the suite while the other two are cycled too.
    servo::position(&mut drives[0], &mut h, &tol).unwrap();
    servo::velocity(&mut drives[0], &mut h, &tol).unwrap();
    for d in &mut drives[1..] {
        d.state().unwrap();
    }
    assert!(h.net.emergencies().is_empty());
}

#[test]
fn cyclic_sync_position_and_velocity_conform_on_a_shared_bus() {
    let (drives, mut h) = setup();
    drop(drives);
    let csp = |i: usize| Cia402Config {
        position_mode: PositionMode::CyclicSync,
        velocity_mode: VelocityMode::CyclicSync,
        ..config(i)
    };
    let mut drives: Vec<Drive> = (0..NODES.len())
        .map(|i| Cia402Servo::open_on_network(&h.net, csp(i), h.cell.clock()).unwrap())
        .collect();
    let tol = tol();
    servo::position(&mut drives[0], &mut h, &tol).unwrap();
    assert_eq!(drives[0].mode(), Some(Mode::CyclicSyncPosition));
    servo::velocity(&mut drives[0], &mut h, &tol).unwrap();
    assert_eq!(drives[0].mode(), Some(Mode::CyclicSyncVelocity));
    // Steady state: a set-point and a read per drive per tick, one SYNC.
    for d in &mut drives {
        d.enable().unwrap();
    }
    let before = h.net.stats();
    for k in 0..50 {
        h.advance(CYCLE);
        for d in &mut drives {
            d.state().unwrap();
            d.command_velocity(0.01 * f64::from(k % 5)).unwrap();
        }
    }
    let after = h.net.stats();
    assert_eq!(after.syncs - before.syncs, 50);
    assert_eq!(after.incomplete_cycles, before.incomplete_cycles);
    // The CSP set-point stream is rate-limited by the master.
    drives[1].set_position_rate_limit(0.2).unwrap();
    assert_eq!(
        drives[1].set_position_rate_limit(10.0).unwrap_err().kind(),
        ErrorKind::OutOfRange
    );
    let start = drives[1].state().unwrap().position;
    drives[1].command_position(start + 0.5).unwrap();
    let mut peak: f64 = 0.0;
    for _ in 0..500 {
        h.advance(CYCLE);
        peak = peak.max(drives[1].state().unwrap().velocity.abs());
    }
    // 0.2 rad/s for 1 s: 0.2 rad of the 0.5 rad move.
    let moved = drives[1].state().unwrap().position - start;
    assert!((moved - 0.2).abs() < 0.01, "{moved}");
    assert!(peak <= 0.2 * 1.05, "{peak}");
    assert!(h.net.emergencies().is_empty());
}

#[test]
fn emcy_faults_the_drive_and_quick_stops_the_others() {
    let (mut drives, mut h) = setup();
    for d in &mut drives {
        d.enable().unwrap();
        d.command_velocity(0.5).unwrap();
    }
    for _ in 0..100 {
        h.advance(CYCLE);
        for r in read_all(&mut drives) {
            r.unwrap();
        }
    }
    for d in &mut drives {
        assert!((d.state().unwrap().velocity - 0.5).abs() < 1e-3);
    }
    let t = h.cell.now().as_secs_f64();
    h.cell
        .inject(
            "j1",
            FaultSpec {
                kind: FaultKind::DeviceFault { code: 0x2310 },
                at: t,
                duration: Some(0.1),
            },
        )
        .unwrap();
    h.advance(CYCLE);
    assert_eq!(h.emus[1].stats().emcys, 1);
    let results = read_all(&mut drives);
    // The quick stop the others' drivers staged goes out with the next
    // cycle's RPDOs.
    h.advance(CYCLE);
    // The faulted drive: Fault with the code.
    let want = ErrorKind::DeviceFault(FaultCode(0x2310));
    assert_eq!(results[1].as_ref().unwrap_err().kind(), want);
    assert_eq!(drives[1].health(), Health::Fault(FaultCode(0x2310)));
    // The others: quick stop sent on their next cycle.
    for i in [0, 2] {
        results[i].as_ref().unwrap();
        let e = drives[i].emergency().expect("emergency latched");
        assert_eq!(e.node, node(1));
        assert_eq!(
            e.cause,
            EmergencyCause::Emcy {
                code: 0x2310,
                register: 0x01
            }
        );
        assert!(matches!(drives[i].health(), Health::Degraded(_)));
        assert!(
            matches!(
                h.emus[i].state(),
                State::QuickStopActive | State::SwitchOnDisabled
            ),
            "{:?}",
            h.emus[i].state()
        );
    }
    let log = h.net.emergencies();
    assert_eq!(log.len(), 1, "{log:?}");
    // The quick stop ramps the others down and leaves them disabled.
    for _ in 0..500 {
        h.advance(CYCLE);
        let _ = read_all(&mut drives);
    }
    for i in [0, 2] {
        let s = drives[i].state().unwrap();
        assert!(s.velocity.abs() < 1e-6, "drive {i}: {s:?}");
        assert_eq!(h.emus[i].state(), State::SwitchOnDisabled);
        assert!(!drives[i].is_enabled().unwrap());
        // Latched until acknowledged: no re-enabling, no commands.
        let e = drives[i].enable().unwrap_err();
        assert!(matches!(e, Cia402Error::EmergencyStop { .. }), "{e}");
        assert_eq!(e.kind(), want);
        assert!(e.to_string().contains("node 12"), "{e}");
        assert_eq!(h.emus[i].state(), State::SwitchOnDisabled);
        assert_eq!(
            drives[i].command_velocity(0.2).unwrap_err().kind(),
            ErrorKind::InvalidCommand
        );
    }
    // Acknowledged, a drive enables and moves again.
    drives[0].reset_fault().unwrap();
    assert_eq!(drives[0].emergency(), None);
    assert_eq!(drives[0].health(), Health::Ok);
    drives[0].enable().unwrap();
    drives[0].command_velocity(-0.3).unwrap();
    for _ in 0..200 {
        h.advance(CYCLE);
        drives[0].state().unwrap();
    }
    assert!((drives[0].state().unwrap().velocity + 0.3).abs() < 1e-3);
    // Drive 2 still stands.
    assert!(drives[2].state().unwrap().velocity.abs() < 1e-6);
}

#[test]
fn heartbeat_loss_of_one_drive_quick_stops_the_others() {
    let (mut drives, mut h) = setup();
    for d in &mut drives {
        d.enable().unwrap();
        d.command_velocity(0.4).unwrap();
    }
    for _ in 0..50 {
        h.advance(CYCLE);
        for r in read_all(&mut drives) {
            r.unwrap();
        }
    }
    // Node 13's application dies: it acknowledges frames but sends nothing.
    h.emus[2].set_silent(true);
    let silent_at = h.cell.now();
    let mut stopped_at = None;
    for _ in 0..100 {
        h.advance(CYCLE);
        let _ = drives[2].state();
        drives[0].state().unwrap();
        drives[1].state().unwrap();
        if drives[0].emergency().is_some() {
            stopped_at = Some(h.cell.now());
            break;
        }
    }
    let after = stopped_at.expect("quick stop").saturating_since(silent_at);
    assert!(after <= HB_TIMEOUT + 2 * CYCLE, "{after:?}");
    // The staged quick stops go out with the next cycle.
    h.advance(CYCLE);
    for i in [0, 1] {
        let e = drives[i].emergency().unwrap();
        assert_eq!(e.node, node(2));
        assert_eq!(
            e.cause,
            EmergencyCause::HeartbeatLost {
                timeout: HB_TIMEOUT
            }
        );
        assert!(matches!(
            h.emus[i].state(),
            State::QuickStopActive | State::SwitchOnDisabled
        ));
    }
    assert_eq!(drives[2].health(), Health::Disconnected);
    assert_eq!(
        drives[1].enable().unwrap_err().kind(),
        ErrorKind::Disconnected
    );
}

#[test]
fn a_drive_cycles_while_another_node_waits_for_its_sdo() {
    let (mut drives, h) = setup();
    // A tool's SDO to a node nobody emulates (the others acknowledge the
    // frames; nobody answers), on its own port of the same network.
    let mut port = h
        .net
        .port(NodeId::try_new(40).unwrap(), NodeOptions::default())
        .unwrap();
    let mut spy = h.bus.endpoint();
    let waiter = std::thread::spawn(move || {
        let sdo = SdoClient {
            node: NodeId::try_new(40).unwrap(),
            timeout: Duration::from_secs(3),
        };
        sdo.upload(&mut port, 0x1000, 0, &mut |_| {})
    });
    // Wait until the request is on the wire.
    loop {
        let f = spy
            .receive(Duration::from_secs(5))
            .unwrap()
            .expect("SDO request");
        if f.frame.id().map(|i| i.as_raw()) == Some(0x600 + 40) {
            break;
        }
    }
    for _ in 0..50 {
        h.net.cycle().unwrap();
        for r in read_all(&mut drives) {
            r.unwrap();
        }
    }
    assert!(!waiter.is_finished(), "the SDO finished before the cycles");
    let r = waiter.join().unwrap();
    assert!(matches!(r, Err(SdoError::Timeout { .. })), "{r:?}");
}

#[test]
fn emcy_quick_stops_the_others_on_the_shared_virtual_bus() {
    support::emcy_quick_stops_the_others(&support::OnVirtual);
}

#[test]
fn slcan_emcy_quick_stops_the_others() {
    support::emcy_quick_stops_the_others(&support::OnSlcan::LAWICEL);
}
