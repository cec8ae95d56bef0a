//! The CAN stack on the in-process virtual bus against emulated CiA 402
//! drives, and the bus-load budget of the real cell (issue 3, done-when 5).
//!
//! `cargo bench -p hotcell-drivers --bench can` prints:
//! - the PDO cycle of the cobot's seven drives (six steering motors and the
//!   cylinder, nodes 1–7): per cycle the master sends each drive one RPDO
//!   (controlword + target position, 6 bytes) and a SYNC, and waits for
//!   each drive's TPDO (statusword + position + mode, 7 bytes). Cycles per
//!   second and the per-cycle wall time (p50, p99, max) against the 1 kHz
//!   target; the plant is not stepped (the simulator's own cost is the
//!   `realtime` bench's), so this is the CAN stack's cost: codecs, the bus,
//!   the emulated drives' PDO handling. The bus clock advances 1 ms a cycle,
//!   and the virtual bus's bit-time model reports the load this traffic
//!   would put on a 1 Mbit/s bus;
//! - the same seven drives behind the real driver stack: seven
//!   `Cia402Servo`s on one `CanNetwork` (six in cyclic synchronous
//!   position, the cylinder in cyclic synchronous velocity), each cycle
//!   every driver read and commanded through the process image, then one
//!   `CanNetwork::cycle` (their RPDO1 + RPDO2, one SYNC, their TPDO1 +
//!   TPDO2): cycles per second, per-cycle wall time and SYNCs per cycle;
//! - SDO: expedited uploads and downloads per second, segmented download and
//!   upload throughput (bytes/s, a 4 KiB domain);
//! - bus load of the buses planned in `config/example-real-cell.toml` (the
//!   commented `kind = "canopen"` backends: node ids, SYNC period,
//!   heartbeat), with the PDOs the CiA 402 driver configures (RPDO 6 + 6
//!   bytes, TPDO 7 + 6 bytes per SYNC), computed by
//!   `hotcell_can::timing::{canopen_sync_frames, periodic_load}` — the
//!   functions a bus-load check in `hotcell check` is to call. The config
//!   has no bitrate key yet: 1 Mbit/s (CANopen's highest) is assumed.

#![allow(missing_docs, clippy::unwrap_used, clippy::expect_used)]

use core::time::Duration;
use std::collections::BTreeMap;
use std::time::Instant;

use hotcell_can::canopen::pdo::COB_ID_INVALID;
use hotcell_can::canopen::{FunctionCode, Message, NmtCommand, NodeId, classify};
use hotcell_can::timing::{Stuffing, SyncNodeTraffic, canopen_sync_frames, periodic_load};
use hotcell_can::{CanBus, CanFrame};
use hotcell_drivers::can::{VirtualBus, VirtualBusConfig};
use hotcell_drivers::canopen::network::{CanNetwork, NetworkConfig};
use hotcell_drivers::canopen::{SdoClient, send_nmt, sync_frame};
use hotcell_drivers::cia402::{Cia402Config, Cia402Servo, PositionMode, VelocityMode};
use hotcell_drivers::scale::Scale;
use hotcell_hal::servo::{JointLimits, Servo, ServoPosition, ServoVelocity};
use hotcell_hal::{Bounds, ManualClock};
use hotcell_kinematics::chain::SerialChain;
use hotcell_sim::emulate::cia402::{Cia402Emulator, Cia402EmulatorConfig};
use hotcell_sim::{ArmSpec, JointSpec, SimCell, SimJointParams, SimServo};
use nalgebra::Isometry3;

const DRIVES: u8 = 7;
const BITRATE: u32 = 1_000_000;

fn cell() -> SimCell {
    let arm = |name: &str| {
        let chain = SerialChain::reference_6dof();
        let joints = (0..chain.dof())
            .map(|i| JointSpec {
                name: format!("{name}-j{i}"),
                limits: JointLimits {
                    position: Bounds::try_new(-3.0, 3.0).unwrap(),
                    max_velocity: 1.5,
                    max_acceleration: 6.0,
                    max_effort: 50.0,
                },
                params: SimJointParams::default(),
                initial: 0.0,
            })
            .collect();
        ArmSpec {
            name: name.into(),
            chain,
            world_from_base: Isometry3::identity(),
            joints,
            saw: None,
        }
    };
    SimCell::builder(5)
        .arm(arm("a"))
        .arm(arm("b"))
        .build()
        .unwrap()
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

fn us(d: Duration) -> f64 {
    d.as_secs_f64() * 1e6
}

fn pdo_cycle(cell: &SimCell) {
    let clock = ManualClock::new();
    let bus = VirtualBus::new(
        clock.clone(),
        VirtualBusConfig {
            queue_capacity: 4096,
            bitrate: Some(BITRATE),
        },
    );
    let mut master = bus.endpoint();
    let names: Vec<String> = ["a", "b"]
        .iter()
        .flat_map(|a| (0..6).map(move |j| format!("{a}-j{j}")))
        .collect();
    let _emus: Vec<Cia402Emulator<SimServo>> = (1..=DRIVES)
        .map(|n| {
            Cia402Emulator::new(
                &bus,
                cell.servo(&names[usize::from(n) - 1]).unwrap(),
                |_| {},
                Cia402EmulatorConfig {
                    node: NodeId::try_new(n).unwrap(),
                    ..Cia402EmulatorConfig::default()
                },
            )
        })
        .collect();
    // One RPDO and one TPDO per drive: disable PDO 2 both ways.
    for n in 1..=DRIVES {
        let node = NodeId::try_new(n).unwrap();
        let sdo = SdoClient {
            node,
            timeout: Duration::from_millis(100),
        };
        for (comm, base) in [(0x1401u16, 0x300u32), (0x1801, 0x280)] {
            let cob = (base + u32::from(n)) | COB_ID_INVALID;
            sdo.download(&mut master, comm, 1, &cob.to_le_bytes(), &mut |_| {})
                .unwrap();
        }
    }
    send_nmt(&mut master, NmtCommand::Start, None).unwrap();
    while master.receive(Duration::ZERO).unwrap().is_some() {}

    let cycles = 20_000usize;
    let mut times = Vec::with_capacity(cycles);
    let mut seen = 0u64;
    let start = Instant::now();
    bus.reset_load();
    for c in 0..cycles {
        let t = Instant::now();
        for n in 1..=DRIVES {
            let node = NodeId::try_new(n).unwrap();
            let mut p = [0u8; 6];
            p[..2].copy_from_slice(&0x000Fu16.to_le_bytes());
            p[2..].copy_from_slice(&(c as i32).to_le_bytes());
            let f = CanFrame::standard(FunctionCode::Rpdo(1).cob_id(node), &p).unwrap();
            master.send(&f).unwrap();
        }
        master.send(&sync_frame()).unwrap();
        let mut got = 0;
        while got < DRIVES {
            let Some(rf) = master.receive(Duration::from_millis(10)).unwrap() else {
                panic!("cycle {c}: {got} TPDOs of {DRIVES}");
            };
            if let Ok(Message::Pdo {
                function: FunctionCode::Tpdo(1),
                ..
            }) = classify(&rf.frame)
            {
                got += 1;
            }
        }
        seen += u64::from(got);
        times.push(t.elapsed());
        clock.advance(Duration::from_millis(1));
    }
    let total = start.elapsed();
    let load = bus.load().unwrap_or(f64::NAN);
    let stats = bus.stats();
    times.sort();
    let rate = cycles as f64 / total.as_secs_f64();
    println!(
        "PDO cycle, {DRIVES} drives (1 RPDO + 1 TPDO each per SYNC), {cycles} cycles: \
         {rate:.0} cycles/s ({:.1}× the 1 kHz target); per cycle p50 {:.1} µs, p99 {:.1} µs, \
         max {:.1} µs; {seen} TPDOs",
        rate / 1000.0,
        us(percentile(&times, 0.5)),
        us(percentile(&times, 0.99)),
        us(percentile(&times, 1.0)),
    );
    println!(
        "  modelled at 1 kHz on {} kbit/s: {:.0} frames/s, {:.1} % bus load (worst-case stuffing; \
         the virtual bus does not delay frames)",
        BITRATE / 1000,
        stats.frames as f64 / (cycles as f64 * 1e-3),
        load * 100.0
    );
}

fn driver_cycle(cell: &SimCell) {
    let clock = ManualClock::new();
    let bus = VirtualBus::new(
        clock.clone(),
        VirtualBusConfig {
            queue_capacity: 4096,
            bitrate: Some(BITRATE),
        },
    );
    let names: Vec<String> = ["a", "b"]
        .iter()
        .flat_map(|a| (0..6).map(move |j| format!("{a}-j{j}")))
        .collect();
    let _emus: Vec<Cia402Emulator<SimServo>> = (1..=DRIVES)
        .map(|n| {
            Cia402Emulator::new(
                &bus,
                cell.servo(&names[usize::from(n) - 1]).unwrap(),
                |_| {},
                Cia402EmulatorConfig {
                    node: NodeId::try_new(n).unwrap(),
                    rated_torque: 50.0,
                    ..Cia402EmulatorConfig::default()
                },
            )
        })
        .collect();
    let net = CanNetwork::new(bus.endpoint(), clock.clone(), NetworkConfig::default());
    let mut drives: Vec<_> = (1..=DRIVES)
        .map(|n| {
            let cfg = Cia402Config {
                name: format!("drive {n}"),
                node_id: NodeId::try_new(n).unwrap(),
                position: Scale::try_new(1e6, 0).unwrap(),
                velocity: Scale::try_new(1e6, 0).unwrap(),
                torque: Scale::try_new(1000.0 / 50.0, 0).unwrap(),
                limits: JointLimits {
                    position: Bounds::try_new(-3.0, 3.0).unwrap(),
                    max_velocity: 1.5,
                    max_acceleration: 6.0,
                    max_effort: 50.0,
                },
                heartbeat_timeout: Duration::ZERO,
                sdo_timeout: Duration::from_millis(100),
                pdo_timeout: Duration::from_millis(10),
                position_mode: PositionMode::CyclicSync,
                velocity_mode: VelocityMode::CyclicSync,
                cycle: Duration::from_millis(1),
            };
            let mut d = Cia402Servo::open_on_network(&net, cfg, clock.clone()).unwrap();
            d.enable().unwrap();
            d
        })
        .collect();
    let cycles = 20_000usize;
    let mut times = Vec::with_capacity(cycles);
    let before = net.stats();
    bus.reset_load();
    let start = Instant::now();
    for c in 0..cycles {
        let t = Instant::now();
        for (i, d) in drives.iter_mut().enumerate() {
            d.state().unwrap();
            if i + 1 < usize::from(DRIVES) {
                d.command_position(0.1 * (c as f64 * 1e-3).sin()).unwrap();
            } else {
                d.command_velocity(0.5).unwrap();
            }
        }
        net.cycle().unwrap();
        times.push(t.elapsed());
        clock.advance(Duration::from_millis(1));
    }
    let total = start.elapsed();
    let load = bus.load().unwrap_or(f64::NAN);
    let stats = net.stats();
    times.sort();
    let rate = cycles as f64 / total.as_secs_f64();
    let syncs = stats.syncs - before.syncs;
    assert_eq!(syncs, cycles as u64, "one SYNC per cycle");
    assert_eq!(stats.incomplete_cycles, before.incomplete_cycles);
    println!(
        "Driver stack, {DRIVES} Cia402Servo on one CanNetwork (CSP ×6 + CSV, 2 RPDO + 2 TPDO \
         each), {cycles} cycles: {rate:.0} cycles/s ({:.1}× the 1 kHz target); per cycle p50 \
         {:.1} µs, p99 {:.1} µs, max {:.1} µs; {:.2} SYNCs per cycle, {:.1} frames sent per cycle",
        rate / 1000.0,
        us(percentile(&times, 0.5)),
        us(percentile(&times, 0.99)),
        us(percentile(&times, 1.0)),
        syncs as f64 / cycles as f64,
        (stats.sent - before.sent) as f64 / cycles as f64,
    );
    println!(
        "  modelled at 1 kHz on {} kbit/s: {:.1} % bus load (worst-case stuffing)",
        BITRATE / 1000,
        load * 100.0
    );
}

fn sdo(cell: &SimCell) {
    let bus = VirtualBus::new(ManualClock::new(), VirtualBusConfig::default());
    let mut master = bus.endpoint();
    let node = NodeId::try_new(1).unwrap();
    let _emu = Cia402Emulator::new(
        &bus,
        cell.servo("a-j0").unwrap(),
        |_| {},
        Cia402EmulatorConfig {
            node,
            ..Cia402EmulatorConfig::default()
        },
    );
    let sdo = SdoClient {
        node,
        timeout: Duration::from_millis(100),
    };
    let n = 20_000u32;
    let t = Instant::now();
    for _ in 0..n {
        let v = sdo.upload(&mut master, 0x6041, 0, &mut |_| {}).unwrap();
        assert_eq!(v.len(), 2);
    }
    let up = f64::from(n) / t.elapsed().as_secs_f64();
    let t = Instant::now();
    for i in 0..n {
        sdo.download(
            &mut master,
            0x607A,
            0,
            &(i as i32).to_le_bytes(),
            &mut |_| {},
        )
        .unwrap();
    }
    let down = f64::from(n) / t.elapsed().as_secs_f64();
    println!("SDO expedited: {up:.0} uploads/s, {down:.0} downloads/s");

    let blob: Vec<u8> = (0..4096u32).map(|i| (i * 7) as u8).collect();
    let reps = 200u32;
    let t = Instant::now();
    for _ in 0..reps {
        sdo.download(&mut master, 0x2000, 0, &blob, &mut |_| {})
            .unwrap();
    }
    let down = f64::from(reps) * blob.len() as f64 / t.elapsed().as_secs_f64();
    let t = Instant::now();
    for _ in 0..reps {
        let back = sdo.upload(&mut master, 0x2000, 0, &mut |_| {}).unwrap();
        assert_eq!(back.len(), blob.len());
    }
    let up = f64::from(reps) * blob.len() as f64 / t.elapsed().as_secs_f64();
    println!(
        "SDO segmented ({} B domain, 7 B per segment): download {:.2} MB/s, upload {:.2} MB/s",
        blob.len(),
        down / 1e6,
        up / 1e6
    );
}

/// The `kind = "canopen"` backends planned (commented) in the config.
fn planned_buses(text: &str) -> BTreeMap<String, Vec<(String, toml::Table)>> {
    let mut buses: BTreeMap<String, Vec<(String, toml::Table)>> = BTreeMap::new();
    let mut device = String::new();
    for line in text.lines() {
        let l = line.trim();
        if let Some(table) = l.strip_prefix('[') {
            device = table.trim_matches(|c| c == '[' || c == ']').to_owned();
        }
        if let Some(name) = l.strip_prefix("name = ") {
            device = name.split('"').nth(1).unwrap_or_default().to_owned();
        }
        let Some(body) = l
            .strip_prefix("# backend = ")
            .or_else(|| l.strip_prefix("backend = "))
        else {
            continue;
        };
        if !body.contains("\"canopen\"") {
            continue;
        }
        let doc: toml::Table = format!("b = {body}").parse().unwrap();
        let b = doc["b"].as_table().unwrap().clone();
        let iface = b["interface"].as_str().unwrap().to_owned();
        buses.entry(iface).or_default().push((device.clone(), b));
    }
    buses
}

fn bus_load() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/example-real-cell.toml"
    );
    let text = std::fs::read_to_string(path).unwrap();
    let drive = |hb: Option<Duration>| SyncNodeTraffic {
        rpdo_lengths: vec![6, 6],
        tpdo_lengths: vec![7, 6],
        heartbeat_period: hb,
    };
    println!(
        "Bus load, config/example-real-cell.toml (planned canopen backends), {} kbit/s:",
        BITRATE / 1000
    );
    for (iface, devices) in planned_buses(&text) {
        let mut nodes = Vec::new();
        let mut sync = None::<Duration>;
        let mut what = Vec::new();
        for (name, b) in &devices {
            let ids = |k: &str| -> Vec<i64> {
                b.get(k)
                    .and_then(toml::Value::as_array)
                    .map(|a| a.iter().filter_map(toml::Value::as_integer).collect())
                    .unwrap_or_default()
            };
            // The driver has the drive produce its heartbeat at half the
            // consumer timeout.
            let hb = b
                .get("heartbeat")
                .and_then(toml::Value::as_float)
                .map(|t| Duration::from_secs_f64(t / 2.0));
            if let Some(p) = b.get("sync_period").and_then(toml::Value::as_float) {
                sync = Some(Duration::from_secs_f64(p));
            }
            let mut drives = ids("node_ids");
            drives.extend(ids("wheel_node_ids"));
            drives.extend(b.get("cylinder_node_id").and_then(toml::Value::as_integer));
            for _ in &drives {
                nodes.push(drive(hb));
            }
            if let Some(id) = b.get("node_id").and_then(toml::Value::as_integer) {
                // A CiA 401 node: event-driven PDOs, no cyclic traffic.
                what.push(format!("{name} (CiA 401 node {id}, event-driven)"));
            } else {
                what.push(format!("{name} (CiA 402 nodes {drives:?})"));
            }
        }
        let sync = sync.unwrap_or(Duration::from_millis(1));
        let frames = canopen_sync_frames(sync, &nodes);
        let worst = periodic_load(BITRATE, &frames, Stuffing::WorstCase);
        let best = periodic_load(BITRATE, &frames, Stuffing::None);
        println!(
            "  {iface}: {}; SYNC {:.1} ms: {:.0} frames/s, {:.2} Mbit/s = {:.1} % of the bitrate \
             (worst-case stuffing; {:.1} % without stuffing){}",
            what.join(", "),
            sync.as_secs_f64() * 1e3,
            worst.frames_per_second,
            worst.bits_per_second / 1e6,
            worst.load * 100.0,
            best.load * 100.0,
            if worst.load > 0.7 {
                " — ABOVE the 70 % limit"
            } else {
                ""
            }
        );
        // What fits: the largest SYNC rate under 70 %, heartbeats apart.
        let (hb, cyclic): (Vec<_>, Vec<_>) = canopen_sync_frames(Duration::from_secs(1), &nodes)
            .into_iter()
            .partition(|f| f.what == "heartbeat");
        let per_sync = periodic_load(BITRATE, &cyclic, Stuffing::WorstCase).bits_per_second;
        let hb = periodic_load(BITRATE, &hb, Stuffing::WorstCase).bits_per_second;
        println!(
            "    {per_sync:.0} bits per SYNC cycle: at most {:.0} Hz SYNC keeps {iface} under 70 %",
            (0.7 * f64::from(BITRATE) - hb) / per_sync
        );
    }
    // The cobot bus as the PDO-cycle figure above runs it (1 RPDO + 1 TPDO).
    let lean: Vec<SyncNodeTraffic> = (0..DRIVES)
        .map(|_| SyncNodeTraffic {
            rpdo_lengths: vec![6],
            tpdo_lengths: vec![7],
            heartbeat_period: None,
        })
        .collect();
    let l = periodic_load(
        BITRATE,
        &canopen_sync_frames(Duration::from_millis(1), &lean),
        Stuffing::WorstCase,
    );
    println!(
        "  cobot, 7 drives with 1 RPDO (6 B) + 1 TPDO (7 B) at 1 kHz: {:.0} frames/s, {:.1} % \
         (worst case)",
        l.frames_per_second,
        l.load * 100.0
    );
}

fn main() {
    let cell = cell();
    pdo_cycle(&cell);
    driver_cycle(&self::cell());
    sdo(&cell);
    bus_load();
}
