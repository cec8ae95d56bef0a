//! The emulated CAN bus the real-backend suites (`run_real`,
//! `selftest_real`) open their drivers on: emulated nodes on an in-process
//! virtual bus behind an emulated slcan adapter on a pty, their plants a
//! simulated cell stepped in real time (`#[path = "support/real_cell.rs"]
//! mod real_cell;`).

use core::time::Duration;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Instant;

use hotcell::cell::build_sim;
use hotcell_can::canopen::NodeId;
use hotcell_can::{VirtualBus, VirtualBusConfig};
use hotcell_sim::emulate::cia402::{Cia402Emulator, Cia402EmulatorConfig};
use hotcell_sim::emulate::slcan::{SlcanAdapter, SlcanAdapterConfig, SlcanAdapterHandle};
use hotcell_sim::{SimCell, SimServo};

/// The arm joints' node ids.
pub(crate) const ARM_NODES: [u8; 2] = [1, 2];
/// The arm joints' encoder counts per rad (per rad/s).
pub(crate) const ARM_COUNTS: f64 = 1e6;
/// The drives' heartbeat (consumer timeout), s.
pub(crate) const HEARTBEAT: f64 = 0.5;

/// The arm; `@BACKEND@` is its backend.
const ARM: &str = r#"
[[arm]]
name = "arm"
world_from_base = { xyz = [0.0, 0.0, 0.0], rpy = [0.0, 0.0, 0.0] }
flange_from_tool = { xyz = [0.0, 0.0, 0.1], rpy = [0.0, 0.0, 0.0] }
backend = @BACKEND@

[[arm.joints]]
name = "arm-j1"
kind = "revolute"
a = 0.0
alpha = 1.5707963267948966
d = 0.1
limits = { position = [-3.0, 3.0], max_velocity = 1.5, max_acceleration = 6.0, max_effort = 50.0 }
initial = 0.3

[[arm.joints]]
name = "arm-j2"
kind = "revolute"
a = 0.3
alpha = 0.0
d = 0.0
limits = { position = [-3.0, 3.0], max_velocity = 1.5, max_acceleration = 6.0, max_effort = 50.0 }
initial = -0.2
"#;

/// The arm (two revolute joints) with `backend` (an inline table).
pub(crate) fn arm(backend: &str) -> String {
    ARM.replace("@BACKEND@", backend)
}

/// The arm's CANopen backend: its drives are nodes `nodes` (a TOML array)
/// behind the slcan adapter at `port`.
pub(crate) fn canopen_arm_backend(port: &str, nodes: &str) -> String {
    format!(
        r#"{{ kind = "canopen", port = "{port}", bitrate = 1000000, node_ids = {nodes}, sync_period = 0.005, heartbeat = {HEARTBEAT}, counts_per_unit = {ARM_COUNTS:?} }}"#
    )
}

/// The simulated cell of the config `text` (the plants) and a virtual bus
/// on its clock.
pub(crate) fn sim_bus(text: &str) -> (SimCell, VirtualBus) {
    let config = hotcell::config::parse(text, "rig.toml").unwrap();
    let handle = build_sim(&config).unwrap();
    let sim = handle.sim().clone();
    let bus = VirtualBus::new(sim.clock(), VirtualBusConfig::default());
    (sim, bus)
}

/// The arm's CiA 402 drives (nodes [`ARM_NODES`]) on `bus`, their plants
/// `sim`'s joints `arm-j1` and `arm-j2`.
pub(crate) fn arm_drives(bus: &VirtualBus, sim: &SimCell) -> Vec<Cia402Emulator<SimServo>> {
    ["arm-j1", "arm-j2"]
        .iter()
        .zip(ARM_NODES)
        .map(|(j, n)| {
            Cia402Emulator::new(
                bus,
                sim.servo(j).unwrap(),
                |_| {},
                Cia402EmulatorConfig {
                    node: NodeId::try_new(n).unwrap(),
                    position_counts_per_unit: ARM_COUNTS,
                    velocity_counts_per_unit: ARM_COUNTS,
                    rated_torque: 50.0,
                    ..Cia402EmulatorConfig::default()
                },
            )
        })
        .collect()
}

/// A virtual bus behind an emulated slcan adapter on a pty, a thread
/// stepping its plants in real time; stopped on drop.
pub(crate) struct CanRig {
    /// The adapter's pty.
    pub(crate) path: String,
    _slave: serialport::TTYPort,
    /// The adapter (its frame counts).
    pub(crate) adapter: SlcanAdapterHandle,
    stop: Arc<AtomicBool>,
    pacer: Option<JoinHandle<()>>,
}

impl CanRig {
    /// `bus` behind an adapter on a pty; every millisecond a thread steps
    /// `sim` to the wall time, then calls `advance` (the nodes send their
    /// PDOs and heartbeats).
    pub(crate) fn start(
        bus: &VirtualBus,
        sim: SimCell,
        mut advance: impl FnMut() + Send + 'static,
    ) -> Self {
        let (slave, adapter) = SlcanAdapter::new(bus, SlcanAdapterConfig::default())
            .spawn_on_pty()
            .unwrap();
        let path = serialport::SerialPort::name(&slave).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let halt = Arc::clone(&stop);
        let pacer = std::thread::spawn(move || {
            let start = Instant::now();
            let mut done = Duration::ZERO;
            while !halt.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(1));
                let now = start.elapsed();
                sim.step(now.saturating_sub(done));
                done = now;
                advance();
            }
        });
        Self {
            path,
            _slave: slave,
            adapter,
            stop,
            pacer: Some(pacer),
        }
    }
}

impl Drop for CanRig {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.pacer.take() {
            let _ = t.join();
        }
        let _ = self.adapter.disconnect();
    }
}

/// The directory `hotcell-SUITE-PID-WHAT` under the temp dir (made if absent).
pub(crate) fn temp_dir(suite: &str, what: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hotcell-{suite}-{}-{what}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}
