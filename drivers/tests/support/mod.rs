//! Shared rigs of the CAN-backed device tests: the simulated cells, the
//! emulated drives' and I/O node's configurations, the drivers'
//! configurations and tolerances, and the rigs that put the emulated
//! devices on a virtual bus and reach them from the driver over one of the
//! transports ([`Transport`]): the virtual bus itself (lockstep), slcan on
//! a pseudo-terminal pair through the emulated USB-CAN adapter, or
//! SocketCAN on a `vcan` interface through a [`Bridge`].
//!
//! Each test file includes it with `mod support;` and uses part of it.

#![allow(dead_code, unreachable_pub, clippy::unwrap_used, clippy::expect_used)]

use core::time::Duration;

use hotcell_can::canopen::NodeId;
use hotcell_can::slcan::Dialect;
use hotcell_drivers::can::socketcan::SocketCan;
use hotcell_drivers::can::{
    Bridge, BridgeStats, CanBus, Slcan, SlcanConfig, VirtualBus, VirtualBusConfig, VirtualEndpoint,
};
use hotcell_drivers::canopen::network::{CanNetwork, NetworkConfig, NodeOptions, NodePort};
use hotcell_drivers::cia401::{Cia401Config, Cia401Node, Cia401Projector, LaserWiring};
use hotcell_drivers::cia402::{
    Cia402Config, Cia402Cylinder, Cia402Servo, Cia402Wheel, PositionMode, VelocityMode,
};
use hotcell_drivers::scale::Scale;
use hotcell_hal::camera::CameraIntrinsics;
use hotcell_hal::conformance::{Harness, Outcome, cobot, projector, servo};
use hotcell_hal::cylinder::{CylinderLimits, PowerCylinder};
use hotcell_hal::projector::{BeamPattern, Projector, ProjectorIntensity};
use hotcell_hal::servo::JointLimits;
use hotcell_hal::wheel::{SteeredWheel, SteeringLimits};
use hotcell_hal::{Bounds, Device, DeviceClass, Health, ManualClock, Timestamp};
use hotcell_kinematics::chain::SerialChain;
use hotcell_kinematics::platform::{PlatformGeometry, home_pose};
use hotcell_sim::emulate::cia401::{Cia401Emulator, Cia401EmulatorConfig};
use hotcell_sim::emulate::cia402::{Cia402Emulator, Cia402EmulatorConfig};
use hotcell_sim::emulate::motor::{CylinderMotor, WheelMotor};
use hotcell_sim::emulate::slcan::{SlcanAdapter, SlcanAdapterConfig, SlcanAdapterHandle};
use hotcell_sim::{
    ArmSpec, CobotSpec, JointSpec, Mount, SimCell, SimCobotParams, SimJointParams, SimProjector,
    SimServo,
};
use nalgebra::Isometry3;
use serialport::TTYPort;
use socketcan::CanInterface;

/// Panics with the conformance failure, if any.
pub fn run(r: Outcome) {
    if let Err(f) = r {
        panic!("{f}");
    }
}

// ----- transports -----------------------------------------------------------

/// slcan's wall-time waits: only reached when something is wrong.
pub const SLCAN_WAIT: Duration = Duration::from_millis(500);
/// SocketCAN's wall-time waits: only reached when something is wrong.
pub const VCAN_WAIT: Duration = Duration::from_secs(2);
/// The VM marker of the SocketCAN tests.
pub const IGNORE: &str = "needs kernel vcan: scripts/vm/test.sh runs it";

/// The `vcan` interface: `vcan0` unless `HOTCELL_VCAN` names another.
pub fn iface() -> String {
    std::env::var("HOTCELL_VCAN").unwrap_or_else(|_| "vcan0".into())
}

/// Sets the interface up (a test before may have left it down).
pub fn up() {
    let i = iface();
    let nl =
        CanInterface::open(&i).unwrap_or_else(|e| panic!("{i}: no such interface ({e}); {IGNORE}"));
    nl.bring_up()
        .unwrap_or_else(|e| panic!("{i}: cannot set up: {e}"));
}

/// Sets the interface down, as when a cable is pulled at the adapter.
pub fn down() {
    CanInterface::open(&iface()).unwrap().bring_down().unwrap();
}

/// The driver's slcan link settings.
pub fn slcan_link_config(dialect: Dialect) -> SlcanConfig {
    SlcanConfig {
        bitrate: 1_000_000,
        dialect,
        reply_timeout: SLCAN_WAIT,
        status_interval: Duration::ZERO,
        ..SlcanConfig::default()
    }
}

/// The emulated USB-CAN adapter on `bus`, served on a pty.
pub fn slcan_adapter(
    bus: &VirtualBus,
    dialect: Dialect,
    pacing: Option<u32>,
) -> (TTYPort, SlcanAdapterHandle) {
    SlcanAdapter::new(
        bus,
        SlcanAdapterConfig {
            dialect,
            pacing,
            ..SlcanAdapterConfig::default()
        },
    )
    .spawn_on_pty()
    .unwrap()
}

/// What lies between the driver and the emulated devices' virtual bus.
pub enum Wire {
    /// The driver is an endpoint of the same virtual bus (lockstep).
    Virtual,
    /// The emulated USB-CAN adapter on a pty.
    Slcan(SlcanAdapterHandle),
    /// A bridge from `vcan` to the virtual bus (taken when stopped).
    Vcan(Option<Bridge>),
}

impl Wire {
    /// Waits until what the emulated devices sent has crossed to the
    /// driver's side (simulated time jumps; the wire has no time of its
    /// own). After a disconnect there is nothing to wait for.
    pub fn settle(&self) {
        match self {
            Self::Virtual | Self::Vcan(None) => {}
            Self::Slcan(a) => {
                let _ = a.sync(SLCAN_WAIT);
            }
            Self::Vcan(Some(b)) => {
                let _ = b.flush(VCAN_WAIT);
            }
        }
    }

    /// Unplugs the driver's side: the serial line hangs up, the interface
    /// goes down. Returns whether the emulated device must also leave the
    /// virtual bus (it must on the virtual bus and on vcan).
    pub fn unplug(&mut self) -> bool {
        match self {
            Self::Virtual => true,
            Self::Slcan(a) => {
                a.disconnect().unwrap();
                false
            }
            Self::Vcan(_) => {
                down();
                true
            }
        }
    }

    /// The emulated slcan adapter.
    pub fn adapter(&self) -> &SlcanAdapterHandle {
        match self {
            Self::Slcan(a) => a,
            _ => panic!("not an slcan wire"),
        }
    }

    /// The running bridge's counters.
    pub fn bridge_stats(&self) -> BridgeStats {
        match self {
            Self::Vcan(Some(b)) => b.stats(),
            _ => panic!("no running bridge"),
        }
    }

    /// Takes the bridge (to stop it and see why it stopped).
    pub fn take_bridge(&mut self) -> Bridge {
        match self {
            Self::Vcan(b) => b.take().expect("a running bridge"),
            _ => panic!("not a vcan wire"),
        }
    }
}

impl Drop for Wire {
    fn drop(&mut self) {
        if let Self::Vcan(b) = self
            && let Some(b) = b.take()
        {
            let _ = b.stop();
        }
    }
}

/// How the driver reaches the emulated devices' virtual bus.
pub trait Transport {
    /// The driver's CAN interface.
    type Bus: CanBus + Send + 'static;
    /// The driver's end of the wire to `bus`, stamping on `clock`.
    fn connect(&self, bus: &VirtualBus, clock: &ManualClock) -> (Self::Bus, Wire);
    /// The driver's SDO timeout on this transport.
    fn sdo_timeout(&self) -> Duration;
    /// The driver's wait for the TPDOs after SYNC on this transport.
    fn pdo_timeout(&self) -> Duration;
}

/// The driver on the virtual bus: the devices answer inside its `send`.
pub struct OnVirtual;

impl Transport for OnVirtual {
    type Bus = VirtualEndpoint;
    fn connect(&self, bus: &VirtualBus, _clock: &ManualClock) -> (VirtualEndpoint, Wire) {
        (bus.endpoint(), Wire::Virtual)
    }
    fn sdo_timeout(&self) -> Duration {
        Duration::from_millis(200)
    }
    fn pdo_timeout(&self) -> Duration {
        Duration::from_millis(5)
    }
}

/// The driver on slcan over a pty to the emulated USB-CAN adapter; the
/// devices' answers arrive asynchronously through the adapter's thread.
pub struct OnSlcan {
    /// The firmware the adapter speaks.
    pub dialect: Dialect,
    /// A UART's baud rate pacing the adapter's bytes, or none.
    pub pacing: Option<u32>,
}

impl OnSlcan {
    /// A Lawicel adapter, unpaced.
    pub const LAWICEL: Self = Self {
        dialect: Dialect::Lawicel,
        pacing: None,
    };
}

impl Transport for OnSlcan {
    type Bus = Slcan<TTYPort, ManualClock>;
    fn connect(&self, bus: &VirtualBus, clock: &ManualClock) -> (Self::Bus, Wire) {
        let (port, adapter) = slcan_adapter(bus, self.dialect, self.pacing);
        let link = Slcan::with_clock(port, slcan_link_config(self.dialect), clock.clone()).unwrap();
        (link, Wire::Slcan(adapter))
    }
    fn sdo_timeout(&self) -> Duration {
        SLCAN_WAIT
    }
    fn pdo_timeout(&self) -> Duration {
        SLCAN_WAIT
    }
}

/// The driver on SocketCAN on `vcan`, bridged to the devices' virtual bus;
/// the devices answer from the bridge thread.
pub struct OnVcan;

impl Transport for OnVcan {
    type Bus = SocketCan<ManualClock>;
    fn connect(&self, bus: &VirtualBus, clock: &ManualClock) -> (Self::Bus, Wire) {
        up();
        // The devices booted alone on their virtual bus (their boot-up
        // messages went nowhere); the bridge now joins it to vcan.
        let bridge = Bridge::spawn(
            SocketCan::open(&iface()).unwrap(),
            bus.endpoint(),
            Duration::from_millis(1),
        )
        .unwrap();
        let master = SocketCan::open_with_clock(&iface(), clock.clone()).unwrap();
        (master, Wire::Vcan(Some(bridge)))
    }
    fn sdo_timeout(&self) -> Duration {
        Duration::from_secs(1)
    }
    fn pdo_timeout(&self) -> Duration {
        Duration::from_millis(500)
    }
}

// ----- the arm's CiA 402 servo ----------------------------------------------

/// The servo's cycle.
pub const CYCLE: Duration = Duration::from_millis(2);
/// Encoder counts per radian (and per rad/s).
pub const COUNTS: f64 = 1e6;
/// The emulated drive's rated torque, N·m.
pub const RATED: f64 = 100.0;
/// The servo's heartbeat consumer timeout.
pub const HB_TIMEOUT: Duration = Duration::from_millis(50);

/// The arm joints' limits.
pub fn limits() -> JointLimits {
    JointLimits {
        position: Bounds::try_new(-3.0, 3.0).unwrap(),
        max_velocity: 1.5,
        max_acceleration: 6.0,
        max_effort: 50.0,
    }
}

/// A simulated cell with the reference 6-DOF arm, joint `i` starting at
/// `initial(i)`.
pub fn arm_cell(initial: impl Fn(usize) -> f64) -> SimCell {
    let chain = SerialChain::reference_6dof();
    let joints = (0..chain.dof())
        .map(|i| JointSpec {
            name: format!("j{i}"),
            limits: limits(),
            params: SimJointParams::default(),
            initial: initial(i),
        })
        .collect();
    SimCell::builder(7)
        .arm(ArmSpec {
            name: "arm".into(),
            chain,
            world_from_base: Isometry3::identity(),
            joints,
            saw: None,
        })
        .build()
        .unwrap()
}

/// The servo driver's configuration for `name` at `node`.
pub fn servo_config(name: &str, node: NodeId, t: &impl Transport) -> Cia402Config {
    Cia402Config {
        name: name.into(),
        node_id: node,
        position: Scale::try_new(COUNTS, 0).unwrap(),
        velocity: Scale::try_new(COUNTS, 0).unwrap(),
        torque: Scale::try_new(1000.0 / RATED, 0).unwrap(),
        limits: limits(),
        heartbeat_timeout: HB_TIMEOUT,
        sdo_timeout: t.sdo_timeout(),
        pdo_timeout: t.pdo_timeout(),
        position_mode: PositionMode::Profile,
        velocity_mode: VelocityMode::Profile,
        cycle: CYCLE,
    }
}

/// The emulated arm drive at `node`.
pub fn servo_emu_config(node: NodeId) -> Cia402EmulatorConfig {
    Cia402EmulatorConfig {
        node,
        position_counts_per_unit: COUNTS,
        velocity_counts_per_unit: COUNTS,
        rated_torque: RATED,
        ..Cia402EmulatorConfig::default()
    }
}

/// The servo conformance tolerances.
pub fn servo_tol() -> servo::Tolerance {
    servo::Tolerance {
        position: 1e-4,
        velocity: 1e-3,
        // One per-mille count of the rated torque.
        effort: RATED / 1000.0 + 1e-9,
        cycle: CYCLE,
    }
}

/// One emulated drive, its motor joint `j0` of the arm cell, reached over
/// a transport.
pub struct ServoRig {
    /// The simulated cell.
    pub cell: SimCell,
    /// The emulated drive.
    pub emu: Cia402Emulator<SimServo>,
    /// The drive's virtual bus.
    pub bus: VirtualBus,
    /// Between the driver and that bus.
    pub wire: Wire,
}

impl Harness for ServoRig {
    fn advance(&mut self, dt: Duration) {
        // The emulator steps the plant (and with it the cell clock).
        self.emu.advance(dt);
        self.wire.settle();
    }

    fn disconnect(&mut self) {
        if self.wire.unplug() {
            self.emu.disconnect();
        }
    }

    fn now(&self) -> Timestamp {
        self.cell.now()
    }
}

/// The emulated drive at `node` (joints start at 0.3 rad) and the driver
/// opened with `cfg` over `t`.
pub fn servo_rig<T: Transport>(
    t: &T,
    node: NodeId,
    cfg: Cia402Config,
) -> (Cia402Servo<T::Bus, ManualClock>, ServoRig) {
    let cell = arm_cell(|_| 0.3);
    let bus = VirtualBus::new(cell.clock(), VirtualBusConfig::default());
    let stepper = cell.clone();
    let emu = Cia402Emulator::new(
        &bus,
        cell.servo("j0").unwrap(),
        move |dt| stepper.step(dt),
        servo_emu_config(node),
    );
    let (master, wire) = t.connect(&bus, &cell.clock());
    let drive = Cia402Servo::open_with_clock(master, cfg, cell.clock()).unwrap();
    (
        drive,
        ServoRig {
            cell,
            emu,
            bus,
            wire,
        },
    )
}

// ----- the cobot's wheel and cylinder ---------------------------------------

/// Steering encoder counts per radian (and cylinder counts per rad/s).
pub const COBOT_COUNTS: f64 = 1e5;
/// The wheel drive's node.
pub const WHEEL_NODE: u8 = 1;
/// The cylinder drive's node.
pub const CYLINDER_NODE: u8 = 7;

/// The steered wheels' limits.
pub fn steering() -> SteeringLimits {
    SteeringLimits {
        angle: Bounds::try_new(-1.2, 1.2).unwrap(),
        max_rate: 8.0,
    }
}

/// The power cylinder's limits.
pub fn cylinder_limits() -> CylinderLimits {
    CylinderLimits {
        max_velocity: 30.0,
        max_acceleration: 300.0,
    }
}

/// A simulated cell with the cobot (wheels `w0`…`w5`, cylinder `cyl`).
pub fn cobot_cell() -> SimCell {
    SimCell::builder(3)
        .cobot(CobotSpec {
            params: SimCobotParams::default(),
            geometry: PlatformGeometry::reference(),
            initial_pose: home_pose(),
            wheel_names: core::array::from_fn(|i| format!("w{i}")),
            cylinder_name: "cyl".into(),
            steering_limits: steering(),
            cylinder_limits: cylinder_limits(),
        })
        .build()
        .unwrap()
}

/// A cobot drive's configuration.
pub fn cobot_drive_config(
    name: &str,
    node: u8,
    limits: JointLimits,
    t: &impl Transport,
) -> Cia402Config {
    Cia402Config {
        name: name.into(),
        node_id: NodeId::try_new(node).unwrap(),
        position: Scale::try_new(COBOT_COUNTS, 0).unwrap(),
        velocity: Scale::try_new(COBOT_COUNTS, 0).unwrap(),
        torque: Scale::try_new(10.0, 0).unwrap(),
        limits,
        heartbeat_timeout: Duration::from_millis(100),
        sdo_timeout: t.sdo_timeout(),
        pdo_timeout: t.pdo_timeout(),
        // The wheel's angle and the cylinder's ω go out at every SYNC.
        position_mode: PositionMode::CyclicSync,
        velocity_mode: VelocityMode::CyclicSync,
        cycle: CYCLE,
    }
}

/// The steering drive's joint limits.
pub fn wheel_limits() -> JointLimits {
    let s = steering();
    JointLimits {
        position: s.angle,
        max_velocity: s.max_rate,
        max_acceleration: 1e3,
        max_effort: 1.0,
    }
}

/// The cylinder drive's joint limits.
pub fn cyl_limits() -> JointLimits {
    let c = cylinder_limits();
    JointLimits {
        position: Bounds::try_new(-1e4, 1e4).unwrap(),
        max_velocity: c.max_velocity,
        max_acceleration: c.max_acceleration,
        max_effort: 1.0,
    }
}

/// An emulated cobot drive at `node`.
pub fn cobot_emu_config(node: u8) -> Cia402EmulatorConfig {
    Cia402EmulatorConfig {
        node: NodeId::try_new(node).unwrap(),
        position_counts_per_unit: COBOT_COUNTS,
        velocity_counts_per_unit: COBOT_COUNTS,
        rated_torque: 100.0,
        ..Cia402EmulatorConfig::default()
    }
}

/// The cobot conformance tolerances.
pub fn cobot_tol() -> cobot::Tolerance {
    cobot::Tolerance {
        // Two counts of the steering encoder.
        angle: 2.0 / COBOT_COUNTS,
        velocity: 0.05,
        cycle: CYCLE,
    }
}

/// Which emulated cobot drives are on the bus, behind one CAN network.
pub struct CobotRig<B> {
    /// The simulated cell.
    pub cell: SimCell,
    /// The steering drive of `w0`, if on the bus.
    pub wheel: Option<Cia402Emulator<WheelMotor>>,
    /// The cylinder's drive, if on the bus.
    pub cylinder: Option<Cia402Emulator<CylinderMotor>>,
    /// The driver's network.
    pub net: CanNetwork<B>,
    /// What `disconnect` unplugs: the wheel drive (true) or the cylinder's.
    pub unplug_wheel: bool,
    /// Between the network and the drives' virtual bus.
    pub wire: Wire,
}

impl<B: CanBus> Harness for CobotRig<B> {
    fn advance(&mut self, dt: Duration) {
        self.cell.step(dt);
        if let Some(w) = &mut self.wheel {
            w.advance(Duration::ZERO);
        }
        if let Some(c) = &mut self.cylinder {
            c.advance(Duration::ZERO);
        }
        self.wire.settle();
        // The bus cycle: staged set-points, one SYNC, the TPDOs. (Unplugged,
        // it fails; the drivers learn it from the network.)
        let _ = self.net.cycle();
    }
    fn disconnect(&mut self) {
        if !self.wire.unplug() {
            return;
        }
        if self.unplug_wheel {
            self.wheel.as_mut().map(Cia402Emulator::disconnect);
        } else {
            self.cylinder.as_mut().map(Cia402Emulator::disconnect);
        }
    }
    fn now(&self) -> Timestamp {
        self.cell.now()
    }
}

/// The cobot drives asked for, on a network over `t`.
pub fn cobot_rig<T: Transport>(t: &T, with_wheel: bool, with_cylinder: bool) -> CobotRig<T::Bus> {
    let cell = cobot_cell();
    let bus = VirtualBus::new(cell.clock(), VirtualBusConfig::default());
    let wheel = with_wheel.then(|| {
        Cia402Emulator::new(
            &bus,
            WheelMotor::new(cell.wheel("w0").unwrap()),
            |_| {},
            cobot_emu_config(WHEEL_NODE),
        )
    });
    let cylinder = with_cylinder.then(|| {
        Cia402Emulator::new(
            &bus,
            CylinderMotor::new(cell.cylinder("cyl").unwrap()),
            |_| {},
            cobot_emu_config(CYLINDER_NODE),
        )
    });
    let (master, wire) = t.connect(&bus, &cell.clock());
    let net = CanNetwork::new(master, cell.clock(), NetworkConfig::default());
    CobotRig {
        cell,
        wheel,
        cylinder,
        net,
        unplug_wheel: true,
        wire,
    }
}

/// The steering driver of `w0` on the rig's network.
pub fn open_wheel<B: CanBus + Send + 'static>(
    r: &CobotRig<B>,
    t: &impl Transport,
) -> Cia402Wheel<NodePort<B>, ManualClock> {
    let s = Cia402Servo::open_on_network(
        &r.net,
        cobot_drive_config("w0", WHEEL_NODE, wheel_limits(), t),
        r.cell.clock(),
    )
    .unwrap();
    Cia402Wheel::new(s).unwrap()
}

/// The cylinder driver on the rig's network.
pub fn open_cylinder<B: CanBus + Send + 'static>(
    r: &CobotRig<B>,
    t: &impl Transport,
) -> Cia402Cylinder<NodePort<B>, ManualClock> {
    let s = Cia402Servo::open_on_network(
        &r.net,
        cobot_drive_config("cyl", CYLINDER_NODE, cyl_limits(), t),
        r.cell.clock(),
    )
    .unwrap();
    Cia402Cylinder::new(s).unwrap()
}

/// The wheel and the cylinder on one network through the cobot
/// conformance suite, driving the simulated cobot.
pub fn wheel_and_cylinder_conform<T: Transport>(t: &T) {
    let mut r = cobot_rig(t, true, true);
    let mut wheel = open_wheel(&r, t);
    let mut cyl = open_cylinder(&r, t);
    assert_eq!(wheel.info().class, DeviceClass::SteeredWheel);
    assert_eq!(cyl.info().class, DeviceClass::PowerCylinder);
    assert_eq!(wheel.limits(), steering());
    assert_eq!(PowerCylinder::limits(&cyl), cylinder_limits());
    assert_eq!(
        r.wheel.as_ref().unwrap().state(),
        hotcell_can::cia402::State::OperationEnabled
    );
    let tol = cobot_tol();
    cobot::steering(&mut wheel, &mut r, &tol).unwrap();
    // The steering rate limit, master-side in the CSP set-point stream.
    cobot::rate_limit(&mut wheel, &mut r, &tol).unwrap();
    cobot::cylinder(&mut cyl, &mut r, &tol).unwrap();
    // The wheel held its angle while the cylinder ran.
    assert!(wheel.state().unwrap().angle.abs() <= tol.angle);
    // The drives drove the simulated cobot itself.
    let truth = r.cell.cobot_truth().unwrap();
    assert!(truth.cylinder_angle.abs() > 1.0, "{truth:?}");
    assert!(r.net.emergencies().is_empty());
}

/// The wheel alone on the network, unplugged.
pub fn wheel_reports_disconnect<T: Transport>(t: &T) {
    let mut r = cobot_rig(t, true, false);
    let mut wheel = open_wheel(&r, t);
    cobot::wheel_reports_disconnect(&mut wheel, &mut r, &cobot_tol()).unwrap();
}

/// The cylinder alone on the network, unplugged.
pub fn cylinder_reports_disconnect<T: Transport>(t: &T) {
    let mut r = cobot_rig(t, false, true);
    r.unplug_wheel = false;
    let mut cyl = open_cylinder(&r, t);
    cobot::cylinder_reports_disconnect(&mut cyl, &mut r, &cobot_tol()).unwrap();
}

// ----- the projector's CiA 401 I/O node -------------------------------------

/// The projector driver's cycle.
pub const PROJECTOR_CYCLE: Duration = Duration::from_millis(10);
/// The I/O node's id.
pub const IO_NODE: u8 = 20;
/// The I/O node's heartbeat consumer timeout.
pub const IO_HB_TIMEOUT: Duration = Duration::from_millis(100);

/// The projector's beam pattern.
pub fn pattern() -> BeamPattern {
    let k = CameraIntrinsics::try_new(800, 600, 900.0, 900.0, 400.0, 300.0).unwrap();
    BeamPattern::grid(5, 5, 40.0, k).unwrap()
}

/// The laser's lines on the I/O node.
pub fn wiring() -> LaserWiring {
    LaserWiring {
        enable_group: 1,
        enable_bit: 0,
        intensity_channel: 1,
        full_scale: i16::MAX,
    }
}

/// The emulated I/O node switching the simulated projector, behind one CAN
/// network.
pub struct ProjectorRig<B> {
    /// The simulated cell.
    pub cell: SimCell,
    /// The emulated I/O node.
    pub emu: Cia401Emulator<SimProjector>,
    /// The node's virtual bus.
    pub bus: VirtualBus,
    /// The driver's network.
    pub net: CanNetwork<B>,
    /// Between the network and the node's virtual bus.
    pub wire: Wire,
}

impl<B: CanBus> Harness for ProjectorRig<B> {
    fn advance(&mut self, dt: Duration) {
        self.cell.step(dt);
        self.emu.advance(dt);
        self.wire.settle();
    }
    fn disconnect(&mut self) {
        if self.wire.unplug() {
            self.emu.disconnect();
        }
    }
    fn now(&self) -> Timestamp {
        self.cell.now()
    }
}

/// The projector driver on a network over bus `B`.
pub type ProjectorOn<B> = Cia401Projector<NodePort<B>, ManualClock>;

/// The projector driver and its rig over `t`.
pub fn projector_rig<T: Transport>(t: &T) -> (ProjectorOn<T::Bus>, ProjectorRig<T::Bus>) {
    let cell = SimCell::builder(5)
        .projector("proj", Mount::World(Isometry3::identity()), pattern())
        .build()
        .unwrap();
    let bus = VirtualBus::new(cell.clock(), VirtualBusConfig::default());
    let emu = Cia401Emulator::new(
        &bus,
        cell.projector("proj").unwrap(),
        Cia401EmulatorConfig {
            node: NodeId::try_new(IO_NODE).unwrap(),
            ..Cia401EmulatorConfig::default()
        },
    )
    .unwrap();
    let (master, wire) = t.connect(&bus, &cell.clock());
    let net = CanNetwork::new(master, cell.clock(), NetworkConfig::default());
    let cfg = Cia401Config {
        name: "proj".into(),
        node_id: NodeId::try_new(IO_NODE).unwrap(),
        heartbeat_timeout: IO_HB_TIMEOUT,
        sdo_timeout: t.sdo_timeout(),
    };
    let port = net
        .port(
            cfg.node_id,
            NodeOptions {
                heartbeat_timeout: Some(IO_HB_TIMEOUT),
            },
        )
        .unwrap();
    let node = Cia401Node::open_with_clock(port, cfg, cell.clock()).unwrap();
    let p = Cia401Projector::new(node, wiring(), pattern()).unwrap();
    (
        p,
        ProjectorRig {
            cell,
            emu,
            bus,
            net,
            wire,
        },
    )
}

/// The projector's laser switches the simulated projector's, at the
/// intensity set.
pub fn projector_opens_and_switches<T: Transport>(t: &T) {
    let (mut p, r) = projector_rig(t);
    assert_eq!(
        r.emu.nmt_state(),
        hotcell_can::canopen::NmtState::Operational
    );
    let info = p.info();
    assert_eq!(info.class, DeviceClass::Projector);
    assert_eq!(info.model, "hotcell CiA 401 I/O node");
    let mut sim = r.cell.projector("proj").unwrap();
    let before = r.emu.stats();
    p.set_intensity(0.25).unwrap();
    p.set_enabled(true).unwrap();
    r.wire.settle();
    // PDOs are unconfirmed: over vcan they reach the node through the
    // bridge's socket a moment later.
    assert!(arrives(|| r.emu.stats().rpdos == before.rpdos + 2));
    assert!(sim.is_enabled().unwrap());
    assert!((sim.intensity().unwrap() - 0.25).abs() < 1e-4);
    assert_eq!(r.emu.analogue_output(1), 8192);
    assert!(p.is_enabled().unwrap());
    p.set_enabled(false).unwrap();
    r.wire.settle();
    assert!(arrives(|| r.emu.stats().rpdos == before.rpdos + 3));
    assert!(!sim.is_enabled().unwrap());
    // The intensity stayed as it was.
    assert!((sim.intensity().unwrap() - 0.25).abs() < 1e-4);
    assert_eq!(p.health(), Health::Ok);
    // Switching and intensity went by RPDO, not SDO (mapped at start-up).
    let after = r.emu.stats();
    assert_eq!(after.rpdos, before.rpdos + 3);
    assert_eq!(after.sdo_requests, before.sdo_requests);
}

/// Whether `done` holds within [`VCAN_WAIT`] (wall time; checked every
/// millisecond): for what crosses a wire asynchronously with no answer to
/// wait for (a PDO through the vcan bridge). Immediate on the lockstep
/// virtual bus.
pub fn arrives(mut done: impl FnMut() -> bool) -> bool {
    let deadline = std::time::Instant::now() + VCAN_WAIT;
    loop {
        if done() {
            return true;
        }
        if std::time::Instant::now() >= deadline {
            return false;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// The projector through the switching conformance check.
pub fn projector_switching<T: Transport>(t: &T) {
    let (mut p, mut h) = projector_rig(t);
    run(projector::switching(&mut p, &mut h, PROJECTOR_CYCLE));
}

/// The projector through the disconnect conformance check.
pub fn projector_reports_disconnect<T: Transport>(t: &T) {
    let (mut p, mut h) = projector_rig(t);
    run(projector::reports_disconnect(
        &mut p,
        &mut h,
        PROJECTOR_CYCLE,
    ));
    assert_eq!(p.health(), Health::Disconnected);
}

// ----- three arm drives on one network --------------------------------------

/// The three drives' node ids.
pub const TRIO: [u8; 3] = [11, 12, 13];

/// Three emulated arm drives (joints `j0`…`j2`) on one virtual bus, reached
/// through one CAN network over a transport.
pub struct TrioRig<B> {
    /// The simulated cell.
    pub cell: SimCell,
    /// The emulated drives (the first steps the cell).
    pub emus: Vec<Cia402Emulator<SimServo>>,
    /// The driver's network.
    pub net: CanNetwork<B>,
    /// Between the network and the drives' virtual bus.
    pub wire: Wire,
}

impl<B: CanBus> Harness for TrioRig<B> {
    fn advance(&mut self, dt: Duration) {
        for e in &mut self.emus {
            e.advance(dt);
        }
        self.wire.settle();
        // The tick's bus cycle.
        let _ = self.net.cycle();
    }
    fn disconnect(&mut self) {
        if self.wire.unplug() {
            self.emus[0].disconnect();
        }
    }
    fn now(&self) -> Timestamp {
        self.cell.now()
    }
}

/// A CiA 402 driver on a network over bus `B`.
pub type DriveOn<B> = Cia402Servo<NodePort<B>, ManualClock>;

/// The three drives and their drivers on a network over `t`.
pub fn trio_rig<T: Transport>(t: &T) -> (Vec<DriveOn<T::Bus>>, TrioRig<T::Bus>) {
    let cell = arm_cell(|i| 0.1 * (i as f64 + 1.0));
    let bus = VirtualBus::new(cell.clock(), VirtualBusConfig::default());
    let node = |i: usize| NodeId::try_new(TRIO[i]).unwrap();
    let emus = (0..TRIO.len())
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
                servo_emu_config(node(i)),
            )
        })
        .collect();
    let (master, wire) = t.connect(&bus, &cell.clock());
    let net = CanNetwork::new(master, cell.clock(), NetworkConfig::default());
    let drives = (0..TRIO.len())
        .map(|i| {
            let cfg = servo_config(&format!("j{i}"), node(i), t);
            Cia402Servo::open_on_network(&net, cfg, cell.clock()).unwrap()
        })
        .collect();
    (
        drives,
        TrioRig {
            cell,
            emus,
            net,
            wire,
        },
    )
}

/// An EMCY from the middle drive faults it (with its code) and
/// quick-stops the other two at the network's next cycle; they stay
/// stopped until acknowledged. One SYNC per tick throughout.
pub fn emcy_quick_stops_the_others<T: Transport>(t: &T) {
    use hotcell_can::cia402::State;
    use hotcell_drivers::canopen::network::EmergencyCause;
    use hotcell_hal::servo::{Servo, ServoVelocity};
    use hotcell_hal::{Error, ErrorKind, FaultCode};
    use hotcell_sim::{FaultKind, FaultSpec};

    let (mut drives, mut h) = trio_rig(t);
    for d in &mut drives {
        d.enable().unwrap();
        d.command_velocity(0.5).unwrap();
    }
    let before = h.net.stats();
    for _ in 0..100 {
        h.advance(CYCLE);
        for d in &mut drives {
            d.state().unwrap();
        }
    }
    let s = h.net.stats();
    assert_eq!(
        (s.syncs - before.syncs, s.cycles - before.cycles),
        (100, 100)
    );
    assert_eq!(s.incomplete_cycles, before.incomplete_cycles);
    for d in &mut drives {
        assert!((d.state().unwrap().velocity - 0.5).abs() < 1e-3);
    }
    let at = h.cell.now().as_secs_f64();
    h.cell
        .inject(
            "j1",
            FaultSpec {
                kind: FaultKind::DeviceFault { code: 0x2310 },
                at,
                duration: Some(0.1),
            },
        )
        .unwrap();
    h.advance(CYCLE);
    assert_eq!(h.emus[1].stats().emcys, 1);
    let want = ErrorKind::DeviceFault(FaultCode(0x2310));
    assert_eq!(drives[1].state().unwrap_err().kind(), want);
    for i in [0, 2] {
        drives[i].state().unwrap();
        let e = drives[i].emergency().expect("emergency latched");
        assert_eq!(e.node.get(), TRIO[1]);
        assert_eq!(
            e.cause,
            EmergencyCause::Emcy {
                code: 0x2310,
                register: 0x01
            }
        );
    }
    // The quick stops go out with the next cycle's RPDOs.
    h.advance(CYCLE);
    for i in [0, 2] {
        assert!(
            matches!(
                h.emus[i].state(),
                State::QuickStopActive | State::SwitchOnDisabled
            ),
            "{:?}",
            h.emus[i].state()
        );
    }
    for _ in 0..300 {
        h.advance(CYCLE);
        for d in &mut drives {
            let _ = d.state();
        }
    }
    for i in [0, 2] {
        assert!(drives[i].state().unwrap().velocity.abs() < 1e-6);
        assert_eq!(h.emus[i].state(), State::SwitchOnDisabled);
        assert_eq!(drives[i].enable().unwrap_err().kind(), want);
    }
    assert_eq!(h.net.emergencies().len(), 1);
}

/// The slcan transport of the loopback tests: our driver on a pty to the
/// emulated adapter, on the injected clock.
pub type SlcanLink = Slcan<serialport::TTYPort, ManualClock>;

/// An slcan line: the driver's link through the emulated adapter to a
/// virtual bus, a peer endpoint on that bus, and the adapter's handle.
pub struct SlcanLine {
    /// The injected clock of the bus and the link.
    pub clock: ManualClock,
    /// Another endpoint on the adapter's bus.
    pub peer: VirtualEndpoint,
    /// The driver's link.
    pub link: SlcanLink,
    /// The emulated adapter.
    pub handle: hotcell_sim::emulate::slcan::SlcanAdapterHandle,
}

/// An [`SlcanLine`] in `dialect`, with or without adapter timestamps.
pub fn slcan_line(dialect: Dialect, timestamps: bool) -> SlcanLine {
    let clock = ManualClock::new();
    let bus = VirtualBus::new(clock.clone(), VirtualBusConfig::default());
    let peer = bus.endpoint();
    let (port, handle) = slcan_adapter(&bus, dialect, None);
    let link = Slcan::with_clock(
        port,
        SlcanConfig {
            timestamps,
            ..slcan_link_config(dialect)
        },
        clock.clone(),
    )
    .unwrap();
    SlcanLine {
        clock,
        peer,
        link,
        handle,
    }
}

/// Frames of every shape: standard and extended, data and remote, empty
/// and full.
pub fn sample_frames() -> Vec<hotcell_can::CanFrame> {
    use hotcell_can::{CanFrame, CanId};
    vec![
        CanFrame::standard(0x123, &[1, 2, 3]).unwrap(),
        CanFrame::standard(0x7FF, &[]).unwrap(),
        CanFrame::try_new(CanId::extended(0x1ABC_DEF0).unwrap(), &[0xFF; 8]).unwrap(),
        CanFrame::remote(CanId::standard(0x605).unwrap(), 8).unwrap(),
        CanFrame::remote(CanId::extended(0x42).unwrap(), 0).unwrap(),
    ]
}
