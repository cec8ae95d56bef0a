//! The runtime's figures in one run: iceoryx2 round trips and the 1 kHz
//! loop's lateness.
//!
//! `cargo bench -p hotcell --bench runtime` prints, then sums up in one
//! block at the end:
//!
//! 1. **Round trips between two threads** (each with its own iceoryx2
//!    node, busy-polling), in alternating blocks so that a change of the
//!    machine's load hits both alike:
//!    - raw iceoryx2: a `u64` ping-pong (`send_copy`, `receive`);
//!    - HAL over iceoryx2: the controller's path, through the HAL traits —
//!      [`ArmVelocity::command_velocities`] on an [`IpcArm`] (length and
//!      limit checks, an `ArmCommandMsg` published: the command service's
//!      one publisher), the daemon's side
//!      taking it contract-checked (`Sub::next`), applying the velocities
//!      to its `JointState`s and publishing them (`JointStatesMsg`), and
//!      [`Arm::joint_states`] on the `IpcArm` (the newest state: one
//!      receive from a one-deep subscriber on the one-writer service;
//!      staleness, contract check, decode) until the states answering the
//!      command are read;
//!    - for the breakdown: the same messages without the HAL layer (an
//!      `ArmCommandMsg` on `Pub::publish`, the answering `JointStatesMsg`
//!      on `Sub::next`: the contract's services and checks only), and raw
//!      iceoryx2 with the HAL path's message sizes (96 B → 224 B), reading
//!      the first `u64` only and then copying the whole messages out as
//!      `Sub::next` does.
//!
//!    Raw and HAL run back to back in each block, in alternating order.
//!    Median, p99, p99.9, max; the ratio HAL/raw at the median (target
//!    ≤ 1.2×), and its spread over the blocks (each block's HAL median over
//!    the adjacent raw block's).
//!
//!    Then (1b) each step's cost in one thread without a peer, ns per
//!    call: an empty `receive`, a send + receive pair on services with each
//!    of the contract's settings, a clock read, the HAL calls and the
//!    contract's calls they wrap.
//! 2. **A bare 1 kHz absolute-deadline loop** (clock_nanosleep,
//!    `TIMER_ABSTIME`) whose body publishes and drains like the daemon's,
//!    for `BARE_SECONDS`: the machine's own lateness, for reference (and
//!    again with SCHED_FIFO when permitted).
//! 3. **The daemon's 1 kHz loop with the controllers loaded**: `hotcell run
//!    config/sim-cell.toml` (free-running, real time: absolute deadlines at
//!    the cell's 1 ms) as a child process, the controllers in this process
//!    over iceoryx2 for `DAEMON_SECONDS` — the cobot controller (free
//!    mode, `CobotController` on `IpcWheel`s + `IpcCylinder` +
//!    `IpcForceSensor`, ticking every daemon cycle) and an arm jog (a joint
//!    velocity command on `IpcArm` every cycle, the wrist sensor read),
//!    heartbeating every cycle — and the daemon loop's lateness
//!    distribution (p50, p99, p99.9, max, misses) from its
//!    `daemon/loop_stats`: the whole run's, the few cycles before the
//!    controllers arm included (the count is printed). With the normal
//!    scheduler, then (when the bare loop got SCHED_FIFO) again with
//!    `--rt-priority 80`.
//!
//! Busy-polling threads on a shared 2-core machine get preempted: read the
//! distributions, not one number. Figures only; nothing asserted.

#![allow(missing_docs, clippy::unwrap_used, clippy::expect_used)]

use core::time::Duration;
use std::io::{BufRead as _, BufReader, Read as _};
use std::process::{Command, Stdio};
use std::time::Instant;

use hotcell::ipc_arm::IpcArm;
use hotcell_controllers::cobot::CobotController;
use hotcell_hal::Timestamp;
use hotcell_hal::force::{ForceSensor as _, ForceSensorBias as _, Wrench};
use hotcell_hal::servo::{Arm, ArmVelocity, JointState};
use hotcell_runtime::hal_backend::{self, IpcForceSensor};
use hotcell_runtime::ipc::{
    self as hc, ARM_MODE_VELOCITY, ArmCommandMsg, HeartbeatMsg, Ipc, JointStatesMsg, LoopStatsMsg,
    SAFETY_ARMED, SAFETY_SAFE, SafetyStateMsg,
};
use hotcell_runtime::periodic::{MonotonicLoopClock, Periodic};
use hotcell_runtime::rt::{self, RtOutcome, RtRequest};
use hotcell_runtime::stats::{LatencySummary, LoopStats};
use iceoryx2::prelude::{Node, NodeBuilder, ServiceName, SignalHandlingMode, ipc as iox};

/// Round trips per block, after `WARMUP` per block.
const BLOCK: usize = 5_000;
const WARMUP: usize = 500;
/// Blocks per path (alternating raw, HAL).
const BLOCKS: usize = 10;
/// Seconds of the bare loop (per scheduler).
const BARE_SECONDS: u64 = 2;
/// Seconds the controllers run against the daemon.
const DAEMON_SECONDS: u64 = 8;

/// A round-trip distribution, µs.
#[derive(Debug, Clone, Copy)]
struct RoundTrips {
    p50: f64,
    p99: f64,
    p999: f64,
    max: f64,
    n: usize,
}

fn round_trips(mut ns: Vec<u64>) -> RoundTrips {
    ns.sort_unstable();
    let n = ns.len();
    let at = |q: f64| ns[((q * n as f64).ceil() as usize).clamp(1, n) - 1] as f64 / 1e3;
    RoundTrips {
        p50: at(0.5),
        p99: at(0.99),
        p999: at(0.999),
        max: *ns.last().unwrap() as f64 / 1e3,
        n,
    }
}

fn rt_line(name: &str, r: &RoundTrips) -> String {
    format!(
        "{name:<36} median {:>7.2} µs   p99 {:>8.2} µs   p99.9 {:>9.2} µs   max {:>9.1} µs   ({} round trips)",
        r.p50, r.p99, r.p999, r.max, r.n
    )
}

fn loop_line(name: &str, s: &LatencySummary) -> String {
    format!(
        "{name:<36} p50 {:>7.1} µs   p99 {:>8.1} µs   p99.9 {:>8.1} µs   max {:>8.1} µs   misses {} of {} ticks",
        s.p50 as f64 / 1e3,
        s.p99 as f64 / 1e3,
        s.p999 as f64 / 1e3,
        s.max as f64 / 1e3,
        s.misses,
        s.samples,
    )
}

fn raw_service<const N: usize>(
    node: &Node<iox::Service>,
    name: &str,
) -> iceoryx2::service::port_factory::publish_subscribe::PortFactory<iox::Service, [u64; N], ()> {
    node.service_builder(&ServiceName::new(name).unwrap())
        .publish_subscribe::<[u64; N]>()
        .open_or_create()
        .unwrap()
}

/// The CPUs the two ends of a round trip run on: the measuring thread on
/// the first, its peer (echo, daemon side) on the second — the same two
/// for every block and path, so that a difference between blocks is not
/// where the scheduler happened to put a new thread (unpinned, the same
/// path's block medians differ by up to 2× on a 2-vCPU VM; pinned, by a
/// few per cent). `None` with fewer than two CPUs allowed.
fn round_trip_cpus() -> Option<(usize, usize)> {
    let allowed = rustix::thread::sched_getaffinity(None).ok()?;
    let mut cpus = (0..rustix::thread::CpuSet::MAX_CPU).filter(|&c| allowed.is_set(c));
    Some((cpus.next()?, cpus.next()?))
}

/// Pins the calling thread to `cpu` (the round trips only; a refusal is
/// printed once by `main`, and the thread runs unpinned).
fn pin(cpu: Option<usize>) {
    if let Some(cpu) = cpu {
        let mut set = rustix::thread::CpuSet::new();
        set.set(cpu);
        let _ = rustix::thread::sched_setaffinity(None, &set);
    }
}

/// The peer thread's CPU ([`round_trip_cpus`]).
fn peer_cpu() -> Option<usize> {
    PEER_CPU.get().copied().flatten()
}

static PEER_CPU: std::sync::OnceLock<Option<usize>> = std::sync::OnceLock::new();

fn node() -> Node<iox::Service> {
    NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<iox::Service>()
        .unwrap()
}

/// Raw iceoryx2 (default service settings, `send_copy`, `receive`): one
/// block of ping-pong, busy-polling; the ping is `P` u64s, the pong `Q`
/// (its first the ping's first). With `COPY` each side copies the whole
/// message out of the sample, as the HAL path's `Sub::next` does (without,
/// it reads the first u64 only).
fn raw_block<const P: usize, const Q: usize, const COPY: bool>(tag: &str, out: &mut Vec<u64>) {
    let ping = format!("hotcell-bench/{tag}/raw/ping");
    let pong = format!("hotcell-bench/{tag}/raw/pong");
    let (ping2, pong2) = (ping.clone(), pong.clone());
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let echo = std::thread::spawn(move || {
        pin(peer_cpu());
        let node = node();
        let sub = raw_service::<P>(&node, &ping2)
            .subscriber_builder()
            .create()
            .unwrap();
        let publ = raw_service::<Q>(&node, &pong2)
            .publisher_builder()
            .create()
            .unwrap();
        ready_tx.send(()).unwrap();
        let mut answer = [0u64; Q];
        loop {
            if let Some(s) = sub.receive().unwrap() {
                let v = if COPY {
                    std::hint::black_box(*s.payload())[0]
                } else {
                    s.payload()[0]
                };
                drop(s);
                answer[0] = v;
                publ.send_copy(answer).unwrap();
                if v == u64::MAX {
                    return;
                }
            }
        }
    });
    let node = node();
    let publ = raw_service::<P>(&node, &ping)
        .publisher_builder()
        .create()
        .unwrap();
    let sub = raw_service::<Q>(&node, &pong)
        .subscriber_builder()
        .create()
        .unwrap();
    ready_rx.recv().unwrap();
    let mut request = [0u64; P];
    for i in 0..(WARMUP + BLOCK) as u64 {
        let t = Instant::now();
        request[0] = i;
        publ.send_copy(request).unwrap();
        loop {
            if let Some(s) = sub.receive().unwrap() {
                let got = if COPY {
                    std::hint::black_box(*s.payload())[0]
                } else {
                    s.payload()[0]
                };
                assert_eq!(got, i);
                break;
            }
        }
        if i as usize >= WARMUP {
            out.push(u64::try_from(t.elapsed().as_nanos()).unwrap());
        }
    }
    request[0] = u64::MAX;
    publ.send_copy(request).unwrap();
    echo.join().unwrap();
}

fn joints<const N: usize>() -> [JointState; N] {
    [JointState {
        stamp: Timestamp::ZERO,
        position: 0.0,
        velocity: 0.0,
        effort: 0.0,
    }; N]
}

/// The HAL path: one block of `ArmVelocity::command_velocities` →
/// daemon → `Arm::joint_states` answering it, through `IpcArm`, whose
/// publisher is the command service's only one (a cell with one
/// controller; every other publisher would add a connection the daemon's
/// receive walks, as in the raw and message paths, which have one too).
fn hal_block(tag: &str, arm: &dyn Fn(&Ipc, &str) -> IpcArm, out: &mut Vec<u64>) {
    let cmd = hc::service_name(tag, "arm", "command").unwrap();
    let states = hc::service_name(tag, "arm", "joint_states").unwrap();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let daemon = std::thread::spawn(move || {
        pin(peer_cpu());
        let ipc = Ipc::new(false).unwrap();
        let sub = ipc.subscriber::<ArmCommandMsg>(&cmd).unwrap();
        let publ = ipc.publisher::<JointStatesMsg>(&states).unwrap();
        let mut joints = joints::<6>();
        ready_tx.send(()).unwrap();
        // The arm's commands are its only ones (one publisher, as a cell
        // with one controller): it answers as many as the block sends.
        let mut answered = 0;
        while answered < WARMUP + BLOCK {
            if let Some(c) = sub.next().unwrap() {
                for (j, v) in joints.iter_mut().zip(c.values()) {
                    j.velocity = *v;
                    j.stamp = Timestamp::from_nanos(c.sequence);
                }
                publ.publish(JointStatesMsg::new(c.sequence, &joints))
                    .unwrap();
                answered += 1;
            }
        }
    });
    let ipc = Ipc::new(false).unwrap();
    ready_rx.recv().unwrap();
    let mut arm = arm(&ipc, tag);
    let mut back = joints::<6>();
    let velocities = [0.1, -0.2, 0.3, -0.4, 0.5, -0.6];
    for i in 1..=(WARMUP + BLOCK) as u64 {
        let t = Instant::now();
        // IpcArm numbers its commands 1, 2, …: command i is answered by
        // states stamped i.
        arm.command_velocities(&velocities).unwrap();
        // (Before the first answer the arm has no data: an error.)
        while arm.joint_states(&mut back).is_err() || back[0].stamp != Timestamp::from_nanos(i) {}
        if i as usize > WARMUP {
            out.push(u64::try_from(t.elapsed().as_nanos()).unwrap());
        }
    }
    daemon.join().unwrap();
}

/// The contract's messages without the HAL layer (for the breakdown): an
/// `ArmCommandMsg` published on `Pub`, the `JointStatesMsg` answering it
/// taken with `Sub::next`, both through the contract's services.
fn msg_block(tag: &str, out: &mut Vec<u64>) {
    let cmd = hc::service_name(tag, "arm", "command").unwrap();
    let states = hc::service_name(tag, "arm", "joint_states").unwrap();
    let (cmd2, states2) = (cmd.clone(), states.clone());
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let daemon = std::thread::spawn(move || {
        pin(peer_cpu());
        let ipc = Ipc::new(false).unwrap();
        let sub = ipc.subscriber::<ArmCommandMsg>(&cmd2).unwrap();
        let publ = ipc.publisher::<JointStatesMsg>(&states2).unwrap();
        let mut joints = joints::<6>();
        ready_tx.send(()).unwrap();
        loop {
            if let Some(c) = sub.next().unwrap() {
                if c.mode == u32::MAX {
                    return;
                }
                for (j, v) in joints.iter_mut().zip(c.values()) {
                    j.velocity = *v;
                    j.stamp = Timestamp::from_nanos(c.sequence);
                }
                publ.publish(JointStatesMsg::new(c.sequence, &joints))
                    .unwrap();
            }
        }
    });
    let ipc = Ipc::new(false).unwrap();
    let publ = ipc.publisher::<ArmCommandMsg>(&cmd).unwrap();
    let sub = ipc.subscriber::<JointStatesMsg>(&states).unwrap();
    ready_rx.recv().unwrap();
    let velocities = [0.1, -0.2, 0.3, -0.4, 0.5, -0.6];
    for i in 1..=(WARMUP + BLOCK) as u64 {
        let t = Instant::now();
        publ.publish(ArmCommandMsg::new(1, i, ARM_MODE_VELOCITY, &velocities))
            .unwrap();
        while sub.next().unwrap().is_none_or(|m| m.cycle != i) {}
        if i as usize > WARMUP {
            out.push(u64::try_from(t.elapsed().as_nanos()).unwrap());
        }
    }
    publ.publish(ArmCommandMsg::new(0, 0, u32::MAX, &[]))
        .unwrap();
    daemon.join().unwrap();
}

/// Calls per per-call cost.
const CALLS: u32 = 200_000;

/// ns per call of `f`, the best of 3 runs of [`CALLS`] calls.
fn per_call(mut f: impl FnMut()) -> f64 {
    (0..3)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..CALLS {
                f();
            }
            t.elapsed().as_nanos() as f64 / f64::from(CALLS)
        })
        .fold(f64::INFINITY, f64::min)
}

/// Where a round trip's time goes, one thread, no peer: each step of the
/// raw and the HAL paths alone (ns per call), the sender and the receiver
/// in the same thread.
fn call_costs(tag: &str, arm: &dyn Fn(&Ipc, &str) -> IpcArm) -> Vec<(&'static str, f64)> {
    let node = node();
    let raw_name = format!("hotcell-bench/{tag}/raw/costs");
    let raw_pub = raw_service::<1>(&node, &raw_name)
        .publisher_builder()
        .create()
        .unwrap();
    let raw_sub = raw_service::<1>(&node, &raw_name)
        .subscriber_builder()
        .create()
        .unwrap();
    let ipc = Ipc::new(false).unwrap();
    let mut arm = arm(&ipc, tag);
    let states_pub = ipc
        .publisher::<JointStatesMsg>(&hc::service_name(tag, "arm", "joint_states").unwrap())
        .unwrap();
    let cmd_sub = ipc
        .subscriber::<ArmCommandMsg>(&hc::service_name(tag, "arm", "command").unwrap())
        .unwrap();
    let cmd_pub = ipc
        .publisher::<ArmCommandMsg>(&hc::service_name(tag, "arm", "command").unwrap())
        .unwrap();
    let mut back = joints::<6>();
    let joints = joints::<6>();
    let velocities = [0.1, -0.2, 0.3, -0.4, 0.5, -0.6];
    let mut out = Vec::new();
    out.push((
        "raw: receive(), nothing there",
        per_call(|| assert!(raw_sub.receive().unwrap().is_none())),
    ));
    out.push((
        "raw: send_copy + receive",
        per_call(|| {
            raw_pub.send_copy([7u64]).unwrap();
            assert!(raw_sub.receive().unwrap().is_some());
        }),
    ));
    // The raw pair on services with one setting each (iceoryx2's
    // defaults: 2 publishers, 8 subscribers, buffer 2, history 0; the
    // subscriber's own buffer the service's), then the contract's two
    // kinds ([`hc::Flow`]), and the 16 subscribers of its first version.
    // (what, publishers, subscribers, buffer, history, the subscriber's
    // own buffer)
    type Setting = (&'static str, usize, usize, usize, usize, Option<usize>);
    let settings: [Setting; 9] = [
        ("raw, defaults spelled out", 2, 8, 2, 0, None),
        ("raw, 1 publisher", 1, 8, 2, 0, None),
        ("raw, 4 publishers", 4, 8, 2, 0, None),
        ("raw, 16 subscribers", 2, 16, 2, 0, None),
        ("raw, buffer 8", 2, 8, 8, 0, None),
        ("raw, buffer 8, subscriber's 1", 2, 8, 8, 0, Some(1)),
        ("raw, history 1", 2, 8, 2, 1, None),
        (
            "raw, the contract's state settings",
            hc::Flow::State.max_publishers(),
            hc::MAX_SUBSCRIBERS,
            hc::SUBSCRIBER_BUFFER,
            hc::Flow::State.history(),
            Some(hc::NEWEST_BUFFER),
        ),
        (
            "raw, the contract's request settings",
            hc::Flow::Request.max_publishers(),
            hc::MAX_SUBSCRIBERS,
            hc::SUBSCRIBER_BUFFER,
            hc::Flow::Request.history(),
            None,
        ),
    ];
    for (i, (what, publishers, subscribers, buffer, history, own)) in
        settings.into_iter().enumerate()
    {
        let name = ServiceName::new(&format!("hotcell-bench/{tag}/raw/settings{i}")).unwrap();
        let svc = node
            .service_builder(&name)
            .publish_subscribe::<[u64; 1]>()
            .max_publishers(publishers)
            .max_subscribers(subscribers)
            .max_nodes(hc::MAX_NODES)
            .subscriber_max_buffer_size(buffer)
            .history_size(history)
            .enable_safe_overflow(true)
            .open_or_create()
            .unwrap();
        let mut sub = svc.subscriber_builder();
        if let Some(own) = own {
            sub = sub.buffer_size(own);
        }
        let p = svc.publisher_builder().create().unwrap();
        let r = sub.create().unwrap();
        out.push((
            what,
            per_call(|| {
                p.send_copy([7u64]).unwrap();
                assert!(r.receive().unwrap().is_some());
            }),
        ));
    }
    out.push((
        "Instant::now()",
        per_call(|| {
            std::hint::black_box(Instant::now());
        }),
    ));
    out.push((
        "contract: Sub::latest, nothing there",
        per_call(|| assert!(cmd_sub.latest().unwrap().is_none())),
    ));
    states_pub.publish(JointStatesMsg::new(1, &joints)).unwrap();
    arm.joint_states(&mut back).unwrap();
    out.push((
        "HAL: joint_states, nothing new",
        per_call(|| arm.joint_states(&mut back).unwrap()),
    ));
    out.push((
        "contract: publish JointStatesMsg",
        per_call(|| {
            states_pub.publish(JointStatesMsg::new(1, &joints)).unwrap();
            // (Taken by the next one: safe overflow drops the oldest.)
        }),
    ));
    arm.joint_states(&mut back).unwrap();
    out.push((
        "publish JointStatesMsg + HAL joint_states",
        per_call(|| {
            states_pub.publish(JointStatesMsg::new(1, &joints)).unwrap();
            arm.joint_states(&mut back).unwrap();
        }),
    ));
    out.push((
        "HAL: command_velocities + Sub::next",
        per_call(|| {
            arm.command_velocities(&velocities).unwrap();
            assert!(cmd_sub.next().unwrap().is_some());
        }),
    ));
    out.push((
        "contract: publish ArmCommandMsg + Sub::next",
        per_call(|| {
            cmd_pub
                .publish(ArmCommandMsg::new(1, 1, ARM_MODE_VELOCITY, &velocities))
                .unwrap();
            assert!(cmd_sub.next().unwrap().is_some());
        }),
    ));
    out
}

/// A bare 1 kHz loop whose body publishes like the daemon's.
fn bare_loop(tag: &str, seconds: u64, fifo: Option<u8>) -> Result<LatencySummary, String> {
    let tag = tag.to_owned();
    std::thread::spawn(move || {
        let report = rt::apply(RtRequest {
            fifo_priority: fifo,
            lock_memory: false,
        });
        if let RtOutcome::Refused(why) = &report.fifo {
            return Err(why.to_string());
        }
        let ipc = Ipc::new(false).unwrap();
        let svc = |device: &str, what: &str| hc::service_name(&tag, device, what).unwrap();
        let joints_pub = ipc
            .publisher::<JointStatesMsg>(&svc("arm", "joint_states"))
            .unwrap();
        let safety = ipc
            .publisher::<SafetyStateMsg>(&svc("daemon", "safety"))
            .unwrap();
        let stats_pub = ipc
            .publisher::<LoopStatsMsg>(&svc("daemon", "loop_stats"))
            .unwrap();
        let hb = ipc
            .subscriber::<HeartbeatMsg>(&svc("controller", "heartbeat"))
            .unwrap();
        let states = joints::<6>();
        let msg = SafetyStateMsg::new(0, 0, 1, 0, 1, 0, "startup: waiting");
        let mut lp = Periodic::new(MonotonicLoopClock, Duration::from_millis(1)).unwrap();
        let mut stats = LoopStats::new();
        for cycle in 0..seconds * 1000 {
            let tick = lp.wait();
            stats.record(tick.lateness, tick.skipped);
            let _ = hb.latest().unwrap();
            joints_pub
                .publish(JointStatesMsg::new(cycle, &states))
                .unwrap();
            safety.publish(SafetyStateMsg { cycle, ..msg }).unwrap();
            if cycle % 10 == 0 {
                stats_pub
                    .publish(LoopStatsMsg::new(cycle, 1_000_000, &stats.summary()))
                    .unwrap();
            }
        }
        Ok(stats.summary())
    })
    .join()
    .unwrap()
}

/// What the loaded daemon run gave.
struct Loaded {
    stats: LoopStatsMsg,
    ticks: u64,
    errors: u64,
    trips: u64,
    armed_at: u64,
    closing: Vec<String>,
}

/// `hotcell run config/sim-cell.toml` with the controllers in this process.
#[allow(clippy::too_many_lines)]
fn loaded_daemon(root: &str, config: &hotcell::config::CellConfig, fifo: Option<u8>) -> Loaded {
    let cell = format!("bench-runtime-{}-{}", std::process::id(), fifo.unwrap_or(0));
    let mut args = vec![
        "run".to_owned(),
        "config/sim-cell.toml".to_owned(),
        "--name".to_owned(),
        cell.clone(),
        "--heartbeat-deadline".to_owned(),
        "50".to_owned(),
        "--driver-deadline".to_owned(),
        "20".to_owned(),
    ];
    if let Some(p) = fifo {
        args.extend(["--rt-priority".to_owned(), p.to_string()]);
    }
    let mut daemon = Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args(&args)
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
    let (cobot_config, home) = hotcell::telecollab::cobot_controller(config).unwrap();
    let cobot = config.cobot.as_ref().unwrap().get_ref();
    let steering = cobot.steering_limits().unwrap();
    let cylinder = cobot.cylinder_limits().unwrap();
    let mut ctl = CobotController::new(cobot_config, home).unwrap();
    let mut dev = hal_backend::cobot(&ipc, &cell, id, [steering; 6], cylinder, stale).unwrap();
    let range = Wrench::from_parts(
        nalgebra::Vector3::repeat(290.0),
        nalgebra::Vector3::repeat(10.0),
    );
    let mut handle_ft =
        IpcForceSensor::open(&ipc, &cell, "cobot-handle-ft", id, range, stale).unwrap();
    let mut wrist_ft = IpcForceSensor::open(&ipc, &cell, "arm-wrist-ft", id, range, stale).unwrap();
    let sim = hotcell::cell::build_sim(config).unwrap();
    let local_arm = sim.sim().arm("arm").unwrap();
    let mut arm = IpcArm::open(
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
        .publisher::<HeartbeatMsg>(&hc::service_name(&cell, "controller", "heartbeat").unwrap())
        .unwrap();
    let safety = ipc
        .subscriber::<SafetyStateMsg>(&hc::service_name(&cell, "daemon", "safety").unwrap())
        .unwrap();
    let stats = ipc
        .subscriber::<LoopStatsMsg>(&hc::service_name(&cell, "daemon", "loop_stats").unwrap())
        .unwrap();

    let (mut seq, mut ticks, mut errors, mut trips) = (0u64, 0u64, 0u64, 0u64);
    let (mut last_cycle, mut armed_at) = (0u64, None::<u64>);
    let mut tared = false;
    let mut was_armed = false;
    let mut started = None::<Instant>;
    let deadline = Instant::now() + Duration::from_secs(DAEMON_SECONDS + 30);
    loop {
        assert!(Instant::now() < deadline, "the controllers never armed");
        if started.is_some_and(|s: Instant| s.elapsed() >= Duration::from_secs(DAEMON_SECONDS)) {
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
    Loaded {
        stats: st,
        ticks,
        errors,
        trips,
        armed_at: armed_at.unwrap_or(0),
        closing: rest
            .lines()
            .filter(|l| l.contains("stopped at cycle"))
            .map(str::to_owned)
            .collect(),
    }
}

#[allow(clippy::too_many_lines)]
fn main() {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let started = Instant::now();
    let root = env!("CARGO_MANIFEST_DIR");
    let config = hotcell::config::load(format!("{root}/config/sim-cell.toml")).unwrap();
    let tag = format!("bench-{}", std::process::id());

    // 1. Round trips, alternating blocks.
    let (model, limits) = {
        let sim = hotcell::cell::build_sim(&config).unwrap();
        let a = sim.sim().arm("arm").unwrap();
        (a.model().clone(), a.joint_limits())
    };
    assert_eq!(limits.len(), 6, "the reference cell's arm has 6 joints");
    let open_arm = move |ipc: &Ipc, tag: &str| {
        IpcArm::open(
            ipc,
            tag,
            "arm",
            1,
            model.clone(),
            limits.clone(),
            Duration::from_secs(1),
        )
        .unwrap()
    };
    println!(
        "1. iceoryx2 round trips between two threads (busy-polling): {BLOCKS} alternating blocks \
         per path of {BLOCK} after {WARMUP} warm-up"
    );
    // Both ends pinned, each to its own CPU, for every block of every path.
    let affinity = rustix::thread::sched_getaffinity(None).ok();
    let cpus = round_trip_cpus();
    PEER_CPU.set(cpus.map(|c| c.1)).unwrap();
    match cpus {
        Some((me, peer)) => {
            pin(Some(me));
            println!("  (the measuring thread on CPU {me}, its peer on CPU {peer})");
        }
        None => println!("  (fewer than two CPUs allowed: the threads run unpinned)"),
    }
    let mut ns: [Vec<u64>; 5] = core::array::from_fn(|_| Vec::with_capacity(BLOCKS * BLOCK));
    // The HAL path's messages: a 96-byte command, 224-byte states.
    const CMD: usize = size_of::<ArmCommandMsg>() / 8;
    const STATES: usize = size_of::<JointStatesMsg>() / 8;
    // Per block, each path's median: the ratio HAL/raw of adjacent
    // blocks, whose spread says how much of a difference is load.
    let mut block_ratios = Vec::with_capacity(BLOCKS);
    for b in 0..BLOCKS {
        let from = ns.each_ref().map(Vec::len);
        // Raw and HAL back to back, in alternating order.
        if b % 2 == 0 {
            raw_block::<1, 1, false>(&format!("{tag}-raw{b}"), &mut ns[0]);
            hal_block(&format!("{tag}-hal{b}"), &open_arm, &mut ns[1]);
        } else {
            hal_block(&format!("{tag}-hal{b}"), &open_arm, &mut ns[1]);
            raw_block::<1, 1, false>(&format!("{tag}-raw{b}"), &mut ns[0]);
        }
        msg_block(&format!("{tag}-msg{b}"), &mut ns[2]);
        raw_block::<CMD, STATES, false>(&format!("{tag}-raw-sized{b}"), &mut ns[3]);
        raw_block::<CMD, STATES, true>(&format!("{tag}-raw-copied{b}"), &mut ns[4]);
        let raw_b = round_trips(ns[0][from[0]..].to_vec());
        let hal_b = round_trips(ns[1][from[1]..].to_vec());
        block_ratios.push(hal_b.p50 / raw_b.p50);
        println!(
            "  block {b}: median raw {:.2} µs, HAL {:.2} µs: {:.2}×",
            raw_b.p50,
            hal_b.p50,
            hal_b.p50 / raw_b.p50
        );
    }
    block_ratios.sort_unstable_by(f64::total_cmp);
    let spread = (
        block_ratios[0],
        block_ratios[BLOCKS / 2],
        block_ratios[BLOCKS - 1],
    );
    let [raw, hal, msg, raw_sized, raw_copied] = ns.map(round_trips);
    let raw_name = "raw iceoryx2 (u64 ping-pong)";
    let hal_name = "HAL over iceoryx2 (IpcArm)";
    let msg_name = "  contract messages, no HAL layer";
    let raw_sized_name = "  raw iceoryx2, 96 B → 224 B";
    let raw_copied_name = "  the same, whole messages copied out";
    println!("{}", rt_line(raw_name, &raw));
    println!("{}", rt_line(hal_name, &hal));
    println!("{}", rt_line(msg_name, &msg));
    println!("{}", rt_line(raw_sized_name, &raw_sized));
    println!("{}", rt_line(raw_copied_name, &raw_copied));
    let ratio = hal.p50 / raw.p50;
    // Unpinned again: the daemons of part 3 inherit this thread's CPUs.
    if let Some(a) = &affinity {
        let _ = rustix::thread::sched_setaffinity(None, a);
    }
    println!();
    println!("1b. per-call costs, one thread, no peer (ns per call, best of 3 × {CALLS})");
    let costs = call_costs(&format!("{tag}-costs"), &open_arm);
    for (what, ns) in &costs {
        println!("  {what:<44} {ns:>7.1} ns");
    }
    println!();

    // 2. The bare loop.
    println!(
        "2. bare 1 kHz absolute-deadline loop, {BARE_SECONDS} s (body: drain heartbeat, publish \
         joint states + safety, stats every 10)"
    );
    let bare = bare_loop(&format!("{tag}-loop"), BARE_SECONDS, None).unwrap();
    let bare_name = "bare loop, normal scheduler";
    println!("{}", loop_line(bare_name, &bare));
    let fifo_name = "bare loop, SCHED_FIFO 80";
    let fifo = bare_loop(&format!("{tag}-loop-rt"), BARE_SECONDS, Some(80));
    match &fifo {
        Ok(s) => println!("{}", loop_line(fifo_name, s)),
        Err(why) => println!("{fifo_name:<36} not run: SCHED_FIFO refused ({why})"),
    }
    println!();

    // 3. The daemon, loaded: with the normal scheduler, and with
    // SCHED_FIFO (`--rt-priority 80`) when the bare loop got it.
    let mut daemons = Vec::new();
    let runs: &[(Option<u8>, &str)] = if fifo.is_ok() {
        &[
            (None, "daemon loop, loaded, normal sched."),
            (Some(80), "daemon loop, loaded, SCHED_FIFO 80"),
        ]
    } else {
        &[(None, "daemon loop, loaded, normal sched.")]
    };
    for (i, &(rt, name)) in runs.iter().enumerate() {
        println!(
            "3.{}. hotcell run config/sim-cell.toml{} (free-running, 1 kHz) with the cobot \
             controller + an arm jog out of process for {DAEMON_SECONDS} s",
            i + 1,
            if rt.is_some() {
                " --rt-priority 80"
            } else {
                ""
            }
        );
        let l = loaded_daemon(root, &config, rt);
        let daemon = LatencySummary {
            samples: l.stats.samples,
            p50: l.stats.p50_ns,
            p99: l.stats.p99_ns,
            p999: l.stats.p999_ns,
            max: l.stats.max_ns,
            misses: l.stats.misses,
        };
        println!(
            "{} controller ticks, {} device errors, {} trips; armed at cycle {}",
            l.ticks, l.errors, l.trips, l.armed_at
        );
        println!("{}", loop_line(name, &daemon));
        for c in &l.closing {
            println!("{c}");
        }
        println!();
        daemons.push((name, daemon));
    }

    println!(
        "== summary (cargo bench -p hotcell --bench runtime, {:.0} s) ==",
        started.elapsed().as_secs_f64()
    );
    println!("round trip:");
    println!("  {}", rt_line(raw_name, &raw));
    println!("  {}", rt_line(hal_name, &hal));
    println!("  {}", rt_line(msg_name, &msg));
    println!("  {}", rt_line(raw_sized_name, &raw_sized));
    println!("  {}", rt_line(raw_copied_name, &raw_copied));
    println!(
        "  HAL / raw at the median: {ratio:.2}× (target ≤ 1.2×: {})",
        if ratio <= 1.2 { "met" } else { "NOT met" },
    );
    println!(
        "  HAL / raw per block (medians of adjacent blocks): min {:.2}×, median {:.2}×, \
         max {:.2}× over {BLOCKS} blocks",
        spread.0, spread.1, spread.2
    );
    println!(
        "  breakdown at the median, over raw u64: raw with the HAL path's message sizes {:.2}×, \
         whole messages copied out {:.2}×, the contract's services and checks {:.2}×, HAL layer \
         {:.2}×",
        raw_sized.p50 / raw.p50,
        raw_copied.p50 / raw.p50,
        msg.p50 / raw.p50,
        ratio
    );
    println!("1 kHz loop lateness:");
    for (name, d) in &daemons {
        println!("  {}", loop_line(name, d));
    }
    println!("  {}", loop_line(bare_name, &bare));
    if let Ok(s) = &fifo {
        println!("  {}", loop_line(fifo_name, s));
    }
}
