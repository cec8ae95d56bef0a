//! Several CANopen nodes on one CAN interface: [`CanNetwork`].
//!
//! A real cell puts the six steering drives and the cylinder drive on one
//! bus, reached through one interface (one slcan adapter, one SocketCAN
//! socket). The network owns that transport and hands out one
//! [`NodePort`] per node — a [`CanBus`] that sends through the shared
//! transport and receives only the frames *of its node*, demultiplexed by
//! COB-ID (EMCY 0x080 + n, TPDOs 0x180/0x280/0x380/0x480 + n, SDO
//! responses 0x580 + n, heartbeats 0x700 + n; error frames go to every
//! port). A driver written for a bus of its own (the CiA 402
//! [`crate::cia402::Cia402Servo`], the CiA 401 [`crate::cia401::Cia401Node`])
//! runs unchanged over a port.
//!
//! # Not blocking on another node
//! The transport is locked only to send a frame or to read what the
//! interface has (at most [`NetworkConfig::poll_slice`] of waiting per
//! read); a port waiting for its SDO response waits on its own queue,
//! not on the transport. A fixed-rate loop cycling one drive therefore
//! never waits for another node's SDO transfer to finish.
//!
//! # One SYNC producer, one SYNC per cycle
//! The network is the bus's only SYNC producer: a SYNC a driver sends
//! through its port is produced by the network (counted in
//! [`NetworkStats::syncs`]); drivers never put their own SYNC on the wire.
//!
//! The network keeps the bus's **process image**: each node's synchronous
//! RPDOs (staged by its driver through [`ProcessImage::stage`]) and the
//! TPDOs it expects after each SYNC ([`ProcessImage::expect`]).
//! [`CanNetwork::cycle`] is the bus cycle of a CANopen master: it sends
//! every node's staged RPDOs, then **one** SYNC, then waits (up to the
//! longest of the nodes' PDO timeouts) until every expected TPDO has
//! arrived and files them in the ports' queues. The drives take the
//! set-points received before the SYNC at the SYNC and answer with their
//! actual values sampled at it. A fixed-rate loop (or, in lockstep tests,
//! whoever steps the cell) calls [`CanNetwork::cycle`] once per tick; the
//! drivers' HAL calls in between only stage set-points and read the last
//! TPDOs. A node whose TPDOs were missing in a cycle is not waited for in
//! the next one (a lost node costs the loop one timeout, not one per
//! cycle) until it answers again.
//!
//! # Emergencies
//! The network watches every node: an EMCY with a non-zero error code, a
//! heartbeat lost for longer than the node's
//! [`NodeOptions::heartbeat_timeout`] (timed on the network's clock from
//! the node's first heartbeat) or a boot-up message from a node already
//! heard from raise a [`NetworkEmergency`]. [`CanNetwork::emergencies`]
//! lists them; each port's [`StopSignal`] yields those raised by *other*
//! nodes, which is how a CiA 402 driver on the network learns that it must
//! quick-stop (see [`crate::cia402::Cia402Servo::open_on_network`]).

use core::fmt;
use core::time::Duration;
use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError, TryLockError};
use std::time::Instant;

use hotcell_can::canopen::{Emcy, FunctionCode, NmtState, NodeId};
use hotcell_can::{BusState, CanBus, CanFrame, ReceivedFrame};
use hotcell_hal::{Clock, Error, ErrorKind, Timestamp};

use super::BusIoError;

/// How the network runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NetworkConfig {
    /// Frames each port's receive queue holds; the oldest is dropped (and
    /// counted) when a full queue receives another.
    pub queue_capacity: usize,
    /// Longest a port holds the transport waiting for a frame.
    pub poll_slice: Duration,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            queue_capacity: 512,
            poll_slice: Duration::from_micros(500),
        }
    }
}

/// How the network watches one node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NodeOptions {
    /// No heartbeat for longer than this (after the first one) raises a
    /// [`EmergencyCause::HeartbeatLost`]; none: not watched.
    pub heartbeat_timeout: Option<Duration>,
}

/// What raised an emergency.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum EmergencyCause {
    /// The node sent an EMCY with this (non-zero) error code.
    Emcy {
        /// The EMCY error code.
        code: u16,
        /// The error register (0x1001).
        register: u8,
    },
    /// The node's heartbeat stopped.
    HeartbeatLost {
        /// The consumer timeout that passed.
        timeout: Duration,
    },
    /// The node rebooted (boot-up message after heartbeats).
    Rebooted,
}

impl fmt::Display for EmergencyCause {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Emcy { code, register } => {
                let class = Emcy {
                    code: *code,
                    register: *register,
                    manufacturer: [0; 5],
                }
                .class();
                write!(
                    f,
                    "EMCY {code:#06X} ({class}), error register {register:#04X}"
                )
            }
            Self::HeartbeatLost { timeout } => {
                write!(f, "heartbeat lost for more than {timeout:?}")
            }
            Self::Rebooted => f.write_str("node rebooted"),
        }
    }
}

/// An emergency raised by one node of the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NetworkEmergency {
    /// The node that raised it.
    pub node: NodeId,
    /// Why.
    pub cause: EmergencyCause,
    /// When the network saw it (network clock).
    pub stamp: Timestamp,
}

impl fmt::Display for NetworkEmergency {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "node {}: {} at {}",
            self.node.get(),
            self.cause,
            self.stamp
        )
    }
}

/// Counters of a network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NetworkStats {
    /// Frames read from the transport.
    pub received: u64,
    /// Frames sent (SYNCs included).
    pub sent: u64,
    /// SYNCs produced.
    pub syncs: u64,
    /// Frames of no registered node (other masters' traffic, unknown
    /// nodes, extended frames).
    pub unclaimed: u64,
    /// Frames dropped from full port queues.
    pub overflows: u64,
    /// Bus cycles run ([`CanNetwork::cycle`]).
    pub cycles: u64,
    /// Cycles after which some node's expected TPDOs were missing.
    pub incomplete_cycles: u64,
}

/// An error of a [`NodePort`].
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NetworkError {
    /// The shared transport failed.
    #[error("CAN network, node {node}: transport error")]
    Bus {
        /// The port's node.
        node: u8,
        /// The transport's error.
        #[source]
        source: BusIoError,
    },
}

impl Error for NetworkError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Bus { source, .. } => source.kind(),
        }
    }
}

/// Whether a node id is already taken on the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("CAN network: node {0} already has a port")]
pub struct NodeTaken(pub u8);

impl Error for NodeTaken {
    fn kind(&self) -> ErrorKind {
        ErrorKind::InvalidCommand
    }
}

#[derive(Debug, Default)]
struct Slot {
    queue: VecDeque<ReceivedFrame>,
    options: NodeOptions,
    last_heartbeat: Option<Timestamp>,
    lost: bool,
    /// The node's synchronous RPDOs, sent at every cycle.
    rpdos: Vec<CanFrame>,
    /// The TPDO COB-IDs the node sends after each SYNC.
    expect: Vec<u16>,
    /// How long a cycle waits for them.
    pdo_timeout: Duration,
    /// Those of the current cycle not seen yet.
    waiting: Vec<u16>,
    /// Whether the current cycle waits for them.
    waited: bool,
    /// Whether they were complete after the last finished cycle (what a
    /// driver reading during a cycle of another thread sees).
    was_complete: bool,
}

#[derive(Default)]
struct Routes {
    slots: BTreeMap<u8, Slot>,
    emergencies: Vec<NetworkEmergency>,
    stats: NetworkStats,
    /// When the last cycle's SYNC went out.
    cycle_stamp: Timestamp,
    /// Why the last cycle failed, if it did.
    cycle_error: Option<CycleError>,
    /// A cycle is running (on some thread): drivers reading meanwhile see
    /// the last finished one.
    in_cycle: bool,
    /// When the running cycle's SYNC went out.
    running_stamp: Timestamp,
}

/// Why a [`CanNetwork::cycle`] failed, as the nodes' drivers learn it
/// ([`ProcessImage::cycle_error`]): the transport error's kind and text.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("CAN network cycle failed: {detail}")]
pub struct CycleError {
    /// The transport error's kind.
    pub kind: ErrorKind,
    /// The transport error, as text (with its sources).
    pub detail: String,
}

impl Error for CycleError {
    fn kind(&self) -> ErrorKind {
        self.kind
    }
}

fn error_chain(e: &dyn core::error::Error) -> String {
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(c) = src {
        s.push_str(": ");
        s.push_str(&c.to_string());
        src = c.source();
    }
    s
}

struct Hub {
    routes: Mutex<Routes>,
    cond: Condvar,
    clock: Box<dyn Clock + Send + Sync>,
    config: NetworkConfig,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Hub {
    fn raise(&self, r: &mut Routes, node: u8, cause: EmergencyCause) {
        if let Ok(node) = NodeId::try_new(node) {
            r.emergencies.push(NetworkEmergency {
                node,
                cause,
                stamp: self.clock.now(),
            });
        }
    }

    /// Files a frame read from the transport.
    fn route(&self, r: &mut Routes, rf: ReceivedFrame) {
        r.stats.received += 1;
        let cap = self.config.queue_capacity.max(1);
        let push = |slot: &mut Slot, overflows: &mut u64| {
            if slot.queue.len() >= cap {
                slot.queue.pop_front();
                *overflows += 1;
            }
            slot.queue.push_back(rf);
        };
        let Some(id) = rf.frame.id() else {
            // Error frames concern every node's driver.
            let Routes { slots, stats, .. } = r;
            for slot in slots.values_mut() {
                push(slot, &mut stats.overflows);
            }
            return;
        };
        let owner = if id.is_extended() {
            None
        } else {
            match FunctionCode::split(id.as_raw() as u16) {
                Ok((
                    f @ (FunctionCode::Emcy
                    | FunctionCode::Tpdo(_)
                    | FunctionCode::SdoTx
                    | FunctionCode::Heartbeat),
                    Some(n),
                )) => Some((f, n.get())),
                _ => None,
            }
        };
        let Some((function, node)) = owner.filter(|(_, n)| r.slots.contains_key(n)) else {
            r.stats.unclaimed += 1;
            return;
        };
        let now = self.clock.now();
        let mut cause = None;
        let Routes { slots, stats, .. } = r;
        if let Some(slot) = slots.get_mut(&node) {
            match function {
                FunctionCode::Emcy => {
                    if let Ok(e) = Emcy::decode(rf.frame.data())
                        && e.code != 0
                    {
                        cause = Some(EmergencyCause::Emcy {
                            code: e.code,
                            register: e.register,
                        });
                    }
                }
                FunctionCode::Tpdo(_) => {
                    let cob = id.as_raw() as u16;
                    slot.waiting.retain(|c| *c != cob);
                }
                FunctionCode::Heartbeat => match NmtState::decode(rf.frame.data()) {
                    Ok(NmtState::BootUp) => {
                        if slot.last_heartbeat.take().is_some() && !slot.lost {
                            cause = Some(EmergencyCause::Rebooted);
                        }
                        slot.lost = false;
                    }
                    Ok(_) => {
                        slot.last_heartbeat = Some(now);
                        slot.lost = false;
                    }
                    Err(_) => {}
                },
                _ => {}
            }
            push(slot, &mut stats.overflows);
        }
        if let Some(c) = cause {
            self.raise(r, node, c);
        }
    }

    /// Raises heartbeat losses due at the network clock's time.
    fn check_heartbeats(&self, r: &mut Routes) {
        let now = self.clock.now();
        let mut lost = Vec::new();
        for (node, slot) in &mut r.slots {
            if let (Some(t), Some(last)) = (slot.options.heartbeat_timeout, slot.last_heartbeat)
                && !slot.lost
                && now.saturating_since(last) > t
            {
                slot.lost = true;
                lost.push((*node, t));
            }
        }
        for (node, timeout) in lost {
            self.raise(r, node, EmergencyCause::HeartbeatLost { timeout });
        }
    }
}

struct Shared<B> {
    bus: Mutex<B>,
    hub: Arc<Hub>,
}

/// One CAN interface shared by several CANopen nodes; cheap to clone
/// (every clone is the same network).
pub struct CanNetwork<B> {
    shared: Arc<Shared<B>>,
}

impl<B> Clone for CanNetwork<B> {
    fn clone(&self) -> Self {
        Self {
            shared: Arc::clone(&self.shared),
        }
    }
}

impl<B> fmt::Debug for CanNetwork<B> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let r = lock(&self.shared.hub.routes);
        f.debug_struct("CanNetwork")
            .field("nodes", &r.slots.keys().collect::<Vec<_>>())
            .field("stats", &r.stats)
            .finish_non_exhaustive()
    }
}

impl<B: CanBus> CanNetwork<B> {
    /// A network on `bus`, timing heartbeats and stamping emergencies with
    /// `clock`.
    #[must_use]
    pub fn new(bus: B, clock: impl Clock + Send + Sync + 'static, config: NetworkConfig) -> Self {
        Self {
            shared: Arc::new(Shared {
                bus: Mutex::new(bus),
                hub: Arc::new(Hub {
                    routes: Mutex::new(Routes::default()),
                    cond: Condvar::new(),
                    clock: Box::new(clock),
                    config,
                }),
            }),
        }
    }

    /// The port of node `node`, watched as `options` says.
    ///
    /// # Errors
    /// [`NodeTaken`] when the node already has a port.
    pub fn port(&self, node: NodeId, options: NodeOptions) -> Result<NodePort<B>, NodeTaken> {
        let mut r = lock(&self.shared.hub.routes);
        if r.slots.contains_key(&node.get()) {
            return Err(NodeTaken(node.get()));
        }
        let seen = r.emergencies.len();
        r.slots.insert(
            node.get(),
            Slot {
                options,
                ..Slot::default()
            },
        );
        drop(r);
        Ok(NodePort {
            shared: Arc::clone(&self.shared),
            node,
            stop: StopSignal {
                hub: Arc::clone(&self.shared.hub),
                node,
                seen,
            },
        })
    }

    /// Produces one SYNC (nothing else: see [`CanNetwork::cycle`] for the
    /// bus cycle).
    ///
    /// # Errors
    /// The transport's error.
    pub fn sync(&self) -> Result<(), BusIoError> {
        produce_sync(&self.shared)
    }

    /// One bus cycle: every node's staged RPDOs, one SYNC, then the
    /// expected TPDOs (waited for up to the longest of the waited-for
    /// nodes' PDO timeouts, wall time) filed in the ports' queues.
    ///
    /// # Errors
    /// The transport's error (the cycle stops at the first).
    pub fn cycle(&self) -> Result<(), BusIoError> {
        run_cycle(&self.shared)
    }

    /// Every emergency raised so far, oldest first.
    #[must_use]
    pub fn emergencies(&self) -> Vec<NetworkEmergency> {
        lock(&self.shared.hub.routes).emergencies.clone()
    }

    /// The counters.
    #[must_use]
    pub fn stats(&self) -> NetworkStats {
        lock(&self.shared.hub.routes).stats
    }

    /// Reads what the transport has (without waiting) and files it; checks
    /// heartbeats. Ports do this whenever their driver receives; a
    /// supervisor that wants emergencies raised while no driver runs calls
    /// it.
    ///
    /// # Errors
    /// The transport's error.
    pub fn poll(&self) -> Result<(), BusIoError> {
        let mut bus = lock(&self.shared.bus);
        pump(&self.shared.hub, &mut *bus, Duration::ZERO)
    }
}

fn run_cycle<B: CanBus>(shared: &Shared<B>) -> Result<(), BusIoError> {
    // The transport is held for the whole cycle, and until the cycle is
    // marked finished (cycles of several threads do not interleave).
    let mut bus = lock(&shared.bus);
    let result = cycle_once(shared, &mut *bus);
    let mut r = lock(&shared.hub.routes);
    r.cycle_error = result.as_ref().err().map(|e| CycleError {
        kind: e.kind(),
        detail: error_chain(e),
    });
    r.in_cycle = false;
    r.cycle_stamp = r.running_stamp;
    drop(r);
    drop(bus);
    result
}

fn cycle_once<B: CanBus>(shared: &Shared<B>, bus: &mut B) -> Result<(), BusIoError> {
    let hub = &shared.hub;
    // What arrived since the last cycle (late TPDOs of nodes not waited
    // for, heartbeats) first.
    pump(hub, &mut *bus, Duration::ZERO)?;
    let (frames, wait) = {
        let mut r = lock(&hub.routes);
        let mut frames = Vec::new();
        let mut wait = Duration::ZERO;
        r.in_cycle = true;
        for slot in r.slots.values_mut() {
            slot.was_complete = slot.waiting.is_empty();
            frames.extend(slot.rpdos.iter().copied());
            slot.waited = slot.waiting.is_empty() && !slot.expect.is_empty();
            if slot.waited {
                wait = wait.max(slot.pdo_timeout);
            }
            slot.waiting.clone_from(&slot.expect);
        }
        r.stats.cycles += 1;
        (frames, wait)
    };
    let mut sent = 0;
    let result = (|| {
        for f in frames.iter().chain(core::iter::once(&super::sync_frame())) {
            bus.send(f).map_err(BusIoError::new)?;
            sent += 1;
        }
        Ok(())
    })();
    {
        let mut r = lock(&hub.routes);
        r.stats.sent += sent;
        if result.is_ok() {
            r.stats.syncs += 1;
            r.running_stamp = hub.clock.now();
        } else {
            // Nothing to wait for: the SYNC did not go out.
            for slot in r.slots.values_mut() {
                slot.waiting.clear();
            }
        }
    }
    result?;
    let deadline = Instant::now() + wait;
    loop {
        let pending = lock(&hub.routes)
            .slots
            .values()
            .any(|s| s.waited && !s.waiting.is_empty());
        let left = deadline.saturating_duration_since(Instant::now());
        if !pending || left.is_zero() {
            break;
        }
        pump(hub, &mut *bus, left)?;
    }
    {
        let mut r = lock(&hub.routes);
        if r.slots.values().any(|s| !s.waiting.is_empty()) {
            r.stats.incomplete_cycles += 1;
        }
    }
    hub.cond.notify_all();
    Ok(())
}

fn produce_sync<B: CanBus>(shared: &Shared<B>) -> Result<(), BusIoError> {
    let f = super::sync_frame();
    lock(&shared.bus).send(&f).map_err(BusIoError::new)?;
    let mut r = lock(&shared.hub.routes);
    r.stats.syncs += 1;
    r.stats.sent += 1;
    Ok(())
}

/// Reads frames from `bus` (waiting up to `wait` for the first) and files
/// them, then checks heartbeats.
fn pump<B: CanBus>(hub: &Hub, bus: &mut B, wait: Duration) -> Result<(), BusIoError> {
    let mut wait = wait;
    let mut any = false;
    let result = loop {
        match bus.receive(wait) {
            Ok(Some(rf)) => {
                let mut r = lock(&hub.routes);
                hub.route(&mut r, rf);
                any = true;
                wait = Duration::ZERO;
            }
            Ok(None) => break Ok(()),
            Err(e) => break Err(BusIoError::new(e)),
        }
    };
    {
        let mut r = lock(&hub.routes);
        hub.check_heartbeats(&mut r);
    }
    if any {
        hub.cond.notify_all();
    }
    result
}

/// One node's share of its network's process image: the synchronous RPDOs
/// its driver stages for the next [`CanNetwork::cycle`], the TPDOs it
/// expects after each SYNC, and the network's cycle, without the bus type
/// (so a driver generic over its [`CanBus`] can hold it). Cheap to clone.
#[derive(Clone)]
pub struct ProcessImage {
    hub: Arc<Hub>,
    node: NodeId,
    run: Arc<dyn Fn() -> Result<(), BusIoError> + Send + Sync>,
}

impl fmt::Debug for ProcessImage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ProcessImage")
            .field("node", &self.node)
            .finish_non_exhaustive()
    }
}

impl ProcessImage {
    fn with_slot<T>(&self, f: impl FnOnce(&mut Slot) -> T) -> Option<T> {
        lock(&self.hub.routes)
            .slots
            .get_mut(&self.node.get())
            .map(f)
    }

    /// The node.
    #[must_use]
    pub const fn node(&self) -> NodeId {
        self.node
    }

    /// Replaces the node's synchronous RPDOs: sent at every cycle from the
    /// next one on, until staged again.
    pub fn stage(&self, rpdos: &[CanFrame]) {
        self.with_slot(|s| {
            s.rpdos.clear();
            s.rpdos.extend_from_slice(rpdos);
        });
    }

    /// The TPDO COB-IDs the node sends after each SYNC, and how long (wall
    /// time) a cycle waits for them.
    pub fn expect(&self, tpdos: &[u16], timeout: Duration) {
        self.with_slot(|s| {
            s.expect = tpdos.to_vec();
            s.pdo_timeout = timeout;
            s.waiting.clear();
        });
    }

    /// Cycles the network has finished so far (a cycle running on
    /// another thread is not counted until it ends).
    #[must_use]
    pub fn cycles(&self) -> u64 {
        let r = lock(&self.hub.routes);
        r.stats.cycles - u64::from(r.in_cycle)
    }

    /// Whether every TPDO the node is expected to send after the last
    /// cycle's SYNC has arrived (true before the first cycle); during a
    /// cycle running on another thread, whether they had after the last
    /// finished one.
    #[must_use]
    pub fn tpdos_complete(&self) -> bool {
        let mut r = lock(&self.hub.routes);
        let in_cycle = r.in_cycle;
        r.slots.get_mut(&self.node.get()).is_some_and(|s| {
            if in_cycle {
                s.was_complete
            } else {
                s.waiting.is_empty()
            }
        })
    }

    /// When the last cycle's SYNC went out (network clock): the instant the
    /// drives sampled the values of their TPDOs.
    #[must_use]
    pub fn cycle_stamp(&self) -> Timestamp {
        lock(&self.hub.routes).cycle_stamp
    }

    /// Why the network's last cycle failed, if it did (cleared by the
    /// next cycle that succeeds).
    #[must_use]
    pub fn cycle_error(&self) -> Option<CycleError> {
        lock(&self.hub.routes).cycle_error.clone()
    }

    /// Runs one cycle of the whole network ([`CanNetwork::cycle`]): what a
    /// driver does when it needs the drive to act now (state transitions,
    /// set-point handshakes) rather than at the loop's next cycle.
    ///
    /// # Errors
    /// The transport's error.
    pub fn cycle(&self) -> Result<(), BusIoError> {
        (self.run)()
    }
}

/// Emergencies raised by the *other* nodes of a network since the last
/// [`StopSignal::take`].
#[derive(Clone)]
pub struct StopSignal {
    hub: Arc<Hub>,
    node: NodeId,
    seen: usize,
}

impl fmt::Debug for StopSignal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("StopSignal")
            .field("node", &self.node)
            .field("seen", &self.seen)
            .finish_non_exhaustive()
    }
}

impl StopSignal {
    /// The first emergency of another node raised since the last call
    /// (later ones are skipped: one is reason enough to stop).
    pub fn take(&mut self) -> Option<NetworkEmergency> {
        let r = lock(&self.hub.routes);
        let new = r.emergencies.get(self.seen..).unwrap_or(&[]);
        self.seen = r.emergencies.len();
        new.iter().find(|e| e.node != self.node).copied()
    }
}

/// One node's view of a [`CanNetwork`]: a [`CanBus`] that receives only
/// that node's frames (and error frames).
pub struct NodePort<B> {
    shared: Arc<Shared<B>>,
    node: NodeId,
    stop: StopSignal,
}

impl<B> fmt::Debug for NodePort<B> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("NodePort")
            .field("node", &self.node)
            .finish_non_exhaustive()
    }
}

impl<B> Drop for NodePort<B> {
    fn drop(&mut self) {
        lock(&self.shared.hub.routes).slots.remove(&self.node.get());
    }
}

impl<B: CanBus> NodePort<B> {
    /// The node.
    #[must_use]
    pub const fn node(&self) -> NodeId {
        self.node
    }

    /// The network.
    #[must_use]
    pub fn network(&self) -> CanNetwork<B> {
        CanNetwork {
            shared: Arc::clone(&self.shared),
        }
    }

    /// A signal of the other nodes' emergencies, starting now.
    #[must_use]
    pub fn stop_signal(&self) -> StopSignal {
        let mut s = self.stop.clone();
        s.seen = lock(&self.shared.hub.routes).emergencies.len();
        s
    }

    /// The node's share of the network's process image.
    #[must_use]
    pub fn process_image(&self) -> ProcessImage
    where
        B: Send + 'static,
    {
        let shared = Arc::clone(&self.shared);
        ProcessImage {
            hub: Arc::clone(&self.shared.hub),
            node: self.node,
            run: Arc::new(move || run_cycle(&shared)),
        }
    }

    fn pop(&self) -> Option<ReceivedFrame> {
        lock(&self.shared.hub.routes)
            .slots
            .get_mut(&self.node.get())
            .and_then(|s| s.queue.pop_front())
    }

    fn err(&self, source: BusIoError) -> NetworkError {
        NetworkError::Bus {
            node: self.node.get(),
            source,
        }
    }
}

fn is_sync(f: &CanFrame) -> bool {
    matches!(f, CanFrame::Data(d) if !d.id().is_extended() && d.id().as_raw() == 0x080 && d.data().len() <= 1)
}

impl<B: CanBus> CanBus for NodePort<B> {
    type Error = NetworkError;

    fn send(&mut self, frame: &CanFrame) -> Result<(), NetworkError> {
        if is_sync(frame) {
            return produce_sync(&self.shared).map_err(|e| self.err(e));
        }
        lock(&self.shared.bus)
            .send(frame)
            .map_err(|e| self.err(BusIoError::new(e)))?;
        lock(&self.shared.hub.routes).stats.sent += 1;
        Ok(())
    }

    fn receive(&mut self, timeout: Duration) -> Result<Option<ReceivedFrame>, NetworkError> {
        let hub = &self.shared.hub;
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(f) = self.pop() {
                return Ok(Some(f));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            let slice = left.min(hub.config.poll_slice);
            match self.shared.bus.try_lock() {
                Ok(mut bus) => pump(hub, &mut *bus, slice).map_err(|e| self.err(e))?,
                Err(TryLockError::Poisoned(p)) => {
                    pump(hub, &mut *p.into_inner(), slice).map_err(|e| self.err(e))?;
                }
                Err(TryLockError::WouldBlock) => {
                    // Another port is reading (or sending): wait for it to
                    // file frames, not for the transport.
                    let r = lock(&hub.routes);
                    let empty = r
                        .slots
                        .get(&self.node.get())
                        .is_none_or(|s| s.queue.is_empty());
                    if empty && !slice.is_zero() {
                        drop(
                            hub.cond
                                .wait_timeout(r, slice)
                                .unwrap_or_else(PoisonError::into_inner),
                        );
                    }
                }
            }
            if let Some(f) = self.pop() {
                return Ok(Some(f));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }

    fn bus_state(&mut self) -> Result<BusState, NetworkError> {
        lock(&self.shared.bus)
            .bus_state()
            .map_err(|e| self.err(BusIoError::new(e)))
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;
    use hotcell_can::{BusError, VirtualBus, VirtualBusConfig, VirtualEndpoint};
    use hotcell_hal::ManualClock;

    fn rig(
        cap: usize,
    ) -> (
        CanNetwork<VirtualEndpoint>,
        VirtualEndpoint,
        VirtualBus,
        ManualClock,
    ) {
        let clock = ManualClock::new();
        let bus = VirtualBus::new(clock.clone(), VirtualBusConfig::default());
        let net = CanNetwork::new(
            bus.endpoint(),
            clock.clone(),
            NetworkConfig {
                queue_capacity: cap,
                poll_slice: Duration::ZERO,
            },
        );
        let nodes = bus.endpoint();
        (net, nodes, bus, clock)
    }

    fn id(n: u8) -> NodeId {
        NodeId::try_new(n).unwrap()
    }

    fn f(cob: u16, data: &[u8]) -> CanFrame {
        CanFrame::standard(cob, data).unwrap()
    }

    fn ids(p: &mut NodePort<VirtualEndpoint>) -> Vec<u32> {
        core::iter::from_fn(|| p.receive(Duration::ZERO).unwrap())
            .map(|r| r.frame.id().map_or(0, |i| i.as_raw()))
            .collect()
    }

    #[test]
    fn frames_go_to_their_node_and_error_frames_to_all() {
        let (net, mut nodes, bus, _clock) = rig(16);
        let mut a = net.port(id(1), NodeOptions::default()).unwrap();
        let mut b = net.port(id(2), NodeOptions::default()).unwrap();
        for cob in [0x181, 0x282, 0x581, 0x702, 0x182, 0x0FF, 0x601, 0x183] {
            nodes.send(&f(cob, &[5])).unwrap();
        }
        bus.inject_error(BusError::BusError);
        // (The virtual bus orders frames of one instant by arbitration:
        // the error frame first.)
        assert_eq!(ids(&mut a), [0, 0x181, 0x581]);
        assert_eq!(ids(&mut b), [0, 0x182, 0x282, 0x702]);
        // 0x0FF (EMCY of 127), 0x601 (an SDO request), 0x183: nobody's.
        assert_eq!(net.stats().unclaimed, 3);
        assert_eq!(net.stats().received, 9);
    }

    #[test]
    fn a_full_queue_drops_the_oldest() {
        let (net, mut nodes, _bus, _clock) = rig(2);
        let mut a = net.port(id(1), NodeOptions::default()).unwrap();
        for i in 0..4u8 {
            nodes.send(&f(0x181, &[i])).unwrap();
        }
        let got: Vec<u8> = core::iter::from_fn(|| a.receive(Duration::ZERO).unwrap())
            .map(|r| r.frame.data()[0])
            .collect();
        assert_eq!(got, [2, 3]);
        assert_eq!(net.stats().overflows, 2);
    }

    #[test]
    fn syncs_are_produced_by_the_network() {
        let (net, mut nodes, _bus, _clock) = rig(8);
        let mut a = net.port(id(1), NodeOptions::default()).unwrap();
        a.send(&super::super::sync_frame()).unwrap();
        net.sync().unwrap();
        a.send(&f(0x201, &[1, 2])).unwrap();
        let seen: Vec<u32> = core::iter::from_fn(|| nodes.receive(Duration::ZERO).unwrap())
            .map(|r| r.frame.id().unwrap().as_raw())
            .collect();
        assert_eq!(seen, [0x080, 0x080, 0x201]);
        let s = net.stats();
        assert_eq!((s.syncs, s.sent), (2, 3));
        assert!(net.port(id(1), NodeOptions::default()).is_err());
        drop(a);
        // Dropping a port frees its node id.
        net.port(id(1), NodeOptions::default()).unwrap();
    }

    #[test]
    fn a_cycle_is_the_staged_rpdos_and_one_sync() {
        let (net, mut nodes, _bus, _clock) = rig(16);
        let a = net.port(id(1), NodeOptions::default()).unwrap();
        let b = net.port(id(2), NodeOptions::default()).unwrap();
        let (ia, ib) = (a.process_image(), b.process_image());
        ia.stage(&[f(0x201, &[1]), f(0x301, &[2])]);
        ib.stage(&[f(0x202, &[3])]);
        ia.expect(&[0x181], Duration::ZERO);
        assert!(ia.tpdos_complete());
        let seen = |nodes: &mut VirtualEndpoint| -> Vec<u32> {
            core::iter::from_fn(|| nodes.receive(Duration::ZERO).unwrap())
                .map(|r| r.frame.id().unwrap().as_raw())
                .collect()
        };
        net.cycle().unwrap();
        // (The virtual bus delivers one instant's frames by arbitration.)
        assert_eq!(seen(&mut nodes), [0x080, 0x201, 0x202, 0x301]);
        let s = net.stats();
        assert_eq!((s.cycles, s.syncs, s.sent), (1, 1, 4));
        // Node 1's TPDO did not come: the cycle is incomplete for it only.
        assert!(!ia.tpdos_complete());
        assert!(ib.tpdos_complete());
        assert_eq!(s.incomplete_cycles, 1);
        // A late TPDO completes it; staged RPDOs go out at every cycle.
        nodes.send(&f(0x181, &[9])).unwrap();
        net.poll().unwrap();
        assert!(ia.tpdos_complete());
        ib.stage(&[]);
        net.cycle().unwrap();
        assert_eq!(seen(&mut nodes), [0x080, 0x201, 0x301]);
        assert_eq!(ia.cycles(), 2);
        assert!(ia.cycle_error().is_none());
        // Syncs of a driver's own are still the network's.
        assert_eq!(net.stats().syncs, 2);
    }

    #[test]
    fn emergencies_emcy_heartbeat_loss_and_reboot() {
        let (net, mut nodes, _bus, clock) = rig(64);
        let hb = NodeOptions {
            heartbeat_timeout: Some(Duration::from_millis(10)),
        };
        let mut a = net.port(id(1), hb).unwrap();
        let mut b = net.port(id(2), hb).unwrap();
        let mut sig_a = a.stop_signal();
        let mut sig_b = b.stop_signal();
        // An EMCY with code 0 (error reset) is no emergency.
        nodes.send(&f(0x082, &[0; 8])).unwrap();
        net.poll().unwrap();
        assert!(net.emergencies().is_empty());
        nodes
            .send(&f(0x082, &[0x10, 0x23, 0x01, 0, 0, 0, 0, 0]))
            .unwrap();
        net.poll().unwrap();
        let e = sig_a.take().unwrap();
        assert_eq!(e.node, id(2));
        assert_eq!(
            e.cause,
            EmergencyCause::Emcy {
                code: 0x2310,
                register: 1
            }
        );
        assert!(e.to_string().contains("0x2310"), "{e}");
        assert!(sig_a.take().is_none());
        // Its own emergency is not a stop signal for node 2.
        assert!(sig_b.take().is_none());
        // Heartbeats: watched from the first one on.
        clock.advance(Duration::from_millis(50));
        net.poll().unwrap();
        assert!(sig_b.take().is_none());
        nodes.send(&f(0x701, &[0x05])).unwrap();
        // Timed from when the network files it.
        net.poll().unwrap();
        clock.advance(Duration::from_millis(10));
        net.poll().unwrap();
        assert!(sig_b.take().is_none());
        clock.advance(Duration::from_millis(1));
        net.poll().unwrap();
        let e = sig_b.take().unwrap();
        assert_eq!(
            (e.node, e.cause),
            (
                id(1),
                EmergencyCause::HeartbeatLost {
                    timeout: Duration::from_millis(10)
                }
            )
        );
        // Raised once per loss.
        clock.advance(Duration::from_millis(20));
        net.poll().unwrap();
        assert!(sig_b.take().is_none());
        // A node heard from that boots again rebooted.
        nodes.send(&f(0x702, &[0x05])).unwrap();
        nodes.send(&f(0x702, &[0x00])).unwrap();
        net.poll().unwrap();
        assert_eq!(sig_a.take().unwrap().cause, EmergencyCause::Rebooted);
        assert_eq!(net.emergencies().len(), 3);
        // The frames reached their ports as well.
        assert!(ids(&mut b).contains(&0x082));
        assert!(ids(&mut a).contains(&0x701));
    }
}
