//! The CAN commissioning commands: `hotcell emulate cia402|cia401` (an
//! emulated CANopen node on a real wire) and `hotcell can …` (scan, SDO,
//! NMT, PDO, dump), in the style of lely's `coctl` and can-utils.
//!
//! `hotcell can` talks through the CANopen master of
//! `hotcell_drivers::canopen` (its [`SdoClient`] and [`send_nmt`]) on a
//! SocketCAN interface or an slcan adapter, and decodes with the codecs of
//! `hotcell_can`. Exit codes: 0 done; 1 the device said no (an SDO abort,
//! printed `abort 0xCODE: name` on stderr), nothing was found, or no answer
//! in time; 2 bad arguments, an EDS that does not read, or a transport that
//! could not be opened or failed.

mod dump;
mod value;

use core::time::Duration;
use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::Context as _;
use clap::{Args, Subcommand, ValueEnum};
use hotcell_can::canopen::pdo::{
    COB_ID_INVALID, PdoMapEntry, RPDO_COMM, RPDO_MAP, TPDO_COMM, TPDO_MAP,
};
use hotcell_can::canopen::{Message, NmtCommand, NmtState, NodeId, SdoAbortCode, classify};
use hotcell_can::eds::ObjectDictionary;
use hotcell_can::{BusState, CanBus, CanFrame, ReceivedFrame};
use hotcell_drivers::can::{AsyncCan, Slcan, SlcanConfig, SocketCan};
use hotcell_drivers::canopen::{BusIoError, SdoClient, SdoError, send_nmt};
use hotcell_hal::MonotonicClock;

use value::Ty;

/// Exit code: the device said no, nothing found, no answer in time.
const NO: u8 = 1;
/// Exit code: bad arguments, unreadable EDS, transport error.
const BAD: u8 = 2;

// ----- the transport -------------------------------------------------------

/// Which CAN interface (exactly one).
#[derive(Debug, Clone, Args)]
#[group(id = "interface", required = true, multiple = false)]
pub(crate) struct Interface {
    /// A SocketCAN interface (can0, vcan0).
    #[arg(long, value_name = "IFACE")]
    socketcan: Option<String>,
    /// An slcan (Lawicel) USB-CAN adapter's serial port (/dev/ttyACM0, or
    /// the pty of `hotcell emulate … --slcan`).
    #[arg(long, value_name = "PORT")]
    slcan: Option<String>,
}

/// An open CAN interface.
enum Link {
    Socket(SocketCan),
    Slcan(Box<Slcan<serialport::TTYPort, MonotonicClock>>),
}

impl CanBus for Link {
    type Error = BusIoError;

    fn send(&mut self, frame: &CanFrame) -> Result<(), BusIoError> {
        match self {
            Self::Socket(s) => s.send(frame).map_err(BusIoError::new),
            Self::Slcan(s) => s.send(frame).map_err(BusIoError::new),
        }
    }

    fn receive(&mut self, timeout: Duration) -> Result<Option<ReceivedFrame>, BusIoError> {
        match self {
            Self::Socket(s) => s.receive(timeout).map_err(BusIoError::new),
            Self::Slcan(s) => s.receive(timeout).map_err(BusIoError::new),
        }
    }

    fn bus_state(&mut self) -> Result<BusState, BusIoError> {
        match self {
            Self::Socket(s) => s.bus_state().map_err(BusIoError::new),
            Self::Slcan(s) => s.bus_state().map_err(BusIoError::new),
        }
    }
}

impl Link {
    fn open(iface: &Interface, bitrate: u32) -> Result<Self, String> {
        match (&iface.socketcan, &iface.slcan) {
            (Some(name), _) => SocketCan::open(name)
                .map(Self::Socket)
                .map_err(|e| format!("opening SocketCAN interface {name}: {}", chain(&e))),
            (None, Some(port)) => Slcan::open_port(
                port,
                SlcanConfig {
                    bitrate,
                    reply_timeout: Duration::from_millis(500),
                    ..SlcanConfig::default()
                },
            )
            .map(|s| Self::Slcan(Box::new(s)))
            .map_err(|e| format!("opening slcan adapter {port}: {}", chain(&e))),
            (None, None) => Err("give --socketcan IFACE or --slcan PORT".into()),
        }
    }

    /// Closes an slcan adapter's channel (so it stops forwarding to a line
    /// nobody reads).
    fn close(self) {
        if let Self::Slcan(s) = self {
            let _ = s.close();
        }
    }

    /// The link on the current tokio runtime, for the commands that listen.
    fn listen(&mut self) -> Result<Listener<'_>, String> {
        let reactor = |e: &dyn core::error::Error| format!("listening: {}", chain(e));
        Ok(match self {
            Self::Socket(s) => Listener::Socket(AsyncCan::new(s).map_err(|e| reactor(&e))?),
            Self::Slcan(s) => Listener::Slcan(AsyncCan::new(&mut **s).map_err(|e| reactor(&e))?),
        })
    }
}

/// A [`Link`] driven from tokio ([`AsyncCan`]): the same frames, stamps and
/// errors, awaited instead of polled.
enum Listener<'a> {
    Socket(AsyncCan<&'a mut SocketCan>),
    Slcan(AsyncCan<&'a mut Slcan<serialport::TTYPort, MonotonicClock>>),
}

impl Listener<'_> {
    /// The next frame, mapping a transport error.
    async fn recv(&mut self) -> Result<ReceivedFrame, String> {
        let r = match self {
            Self::Socket(a) => a.recv().await.map_err(|e| chain(&e)),
            Self::Slcan(a) => a.recv().await.map_err(|e| chain(&e)),
        };
        r.map_err(|e| format!("receiving: {e}"))
    }

    /// Sends `frame` (waiting for room, or the adapter's acknowledgement).
    async fn send(&mut self, frame: &CanFrame) -> Result<(), String> {
        match self {
            Self::Socket(a) => a.send(frame).await.map_err(|e| chain(&e)),
            Self::Slcan(a) => a.send(frame).await.map_err(|e| chain(&e)),
        }
    }

    /// Gives the link back to synchronous use (a SocketCAN socket blocking
    /// again).
    fn finish(self) -> Result<(), String> {
        if let Self::Socket(a) = self {
            a.into_inner()
                .set_nonblocking(false)
                .map_err(|e| format!("configuring the socket: {}", chain(&e)))?;
        }
        Ok(())
    }
}

/// A current-thread tokio runtime for a command that listens: I/O (the
/// link's descriptor, signals) and timers, on this thread.
fn runtime() -> Result<tokio::runtime::Runtime, String> {
    tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .enable_time()
        .build()
        .map_err(|e| format!("starting the I/O runtime: {e}"))
}

/// SIGINT (ctrl-c) and SIGTERM, once registered.
struct Stop {
    int: tokio::signal::unix::Signal,
    term: tokio::signal::unix::Signal,
}

impl Stop {
    /// Takes SIGINT and SIGTERM over from their default (ending the
    /// process) for the rest of the run.
    fn new() -> Result<Self, String> {
        use tokio::signal::unix::{SignalKind, signal};
        let reg = |k| signal(k).map_err(|e| format!("handling signals: {e}"));
        Ok(Self {
            int: reg(SignalKind::interrupt())?,
            term: reg(SignalKind::terminate())?,
        })
    }

    /// Until either arrives (cancel-safe).
    async fn requested(&mut self) {
        tokio::select! {
            _ = self.int.recv() => {}
            _ = self.term.recv() => {}
        }
    }
}

/// The next tick of `t`; never without one.
async fn tick(t: &mut Option<tokio::time::Interval>) {
    match t {
        Some(t) => {
            t.tick().await;
        }
        None => std::future::pending().await,
    }
}

fn chain(e: &dyn core::error::Error) -> String {
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(c) = src {
        s.push_str(": ");
        s.push_str(&c.to_string());
        src = c.source();
    }
    s
}

fn fail(code: u8, message: &str) -> ExitCode {
    let _ = writeln!(std::io::stderr(), "error: {message}");
    ExitCode::from(code)
}

// ----- arguments -------------------------------------------------------------

/// `hotcell can`.
#[derive(Debug, Args)]
pub(crate) struct CanArgs {
    #[command(flatten)]
    interface: Interface,
    /// CAN bitrate of an slcan adapter, bit/s (SocketCAN interfaces have
    /// theirs set by `ip link`).
    #[arg(long, default_value_t = 500_000, global = true)]
    bitrate: u32,
    /// Wall time to wait for each SDO response, s.
    #[arg(long, default_value_t = 1.0, value_name = "S", global = true)]
    sdo_timeout: f64,
    #[command(subcommand)]
    command: CanCommand,
}

/// What `hotcell can` does.
#[derive(Debug, Subcommand)]
enum CanCommand {
    /// List the nodes heard (boot-up, heartbeat; SDO probing with --probe),
    /// each with its device type (0x1000) and identity (0x1018:01..04).
    /// Exit 0 when a node was found, 1 when none, 2 for a transport error.
    Scan {
        /// How long to listen, s.
        #[arg(long, default_value_t = 2.0, value_name = "S")]
        timeout: f64,
        /// Also read 0x1000 of every node 1..=127 not heard from.
        #[arg(long)]
        probe: bool,
    },
    /// Read or write an object by SDO. Exit 0 done; 1 an SDO abort
    /// (`abort 0xCODE: name` on stderr) or no answer; 2 bad arguments or a
    /// transport error.
    #[command(subcommand)]
    Sdo(SdoCommand),
    /// Send an NMT command to a node or to all. Exit 0 sent; 2 transport
    /// error.
    Nmt {
        /// The command.
        command: NmtArg,
        /// The node, 1..=127, or `all`.
        target: String,
    },
    /// Show a node's PDOs (communication and mapping parameters, by SDO).
    #[command(subcommand)]
    Pdo(PdoCommand),
    /// Print the traffic decoded as CANopen, one line per frame with a
    /// timestamp (s since the interface opened). Exit 0; 1 when --count
    /// frames did not come within --timeout; 2 transport error.
    Dump {
        /// Stop after this many frames.
        #[arg(long, value_name = "N")]
        count: Option<u64>,
        /// Stop after this long, s (default: until --count or SIGINT).
        #[arg(long, value_name = "S")]
        timeout: Option<f64>,
        /// Decode node NODE's PDOs with the default mapping of this EDS
        /// (repeatable).
        #[arg(long, value_name = "NODE=FILE")]
        eds: Vec<String>,
        /// Read node NODE's PDO mappings by SDO before dumping
        /// (repeatable).
        #[arg(long, value_name = "NODE")]
        read_mappings: Vec<String>,
        /// Also produce SYNC every S seconds (synchronous TPDOs answer it;
        /// the SYNCs sent are not printed).
        #[arg(long, value_name = "S")]
        sync: Option<f64>,
    },
}

/// `hotcell can sdo`.
#[derive(Debug, Subcommand)]
enum SdoCommand {
    /// Print the value of INDEX:SUB.
    Read {
        #[command(flatten)]
        object: ObjectArgs,
    },
    /// Write VALUE to INDEX:SUB.
    Write {
        #[command(flatten)]
        object: ObjectArgs,
        /// The value (decimal or 0x hex for integers; hex bytes for
        /// domains and untyped objects).
        #[arg(allow_hyphen_values = true)]
        value: String,
    },
}

/// An object of a node, and how to type it.
#[derive(Debug, Args)]
struct ObjectArgs {
    /// The node, 1..=127.
    node: String,
    /// The index (0x6041 or decimal).
    index: String,
    /// The sub-index (0x01 or decimal).
    sub: String,
    /// Type the value by this EDS's entry.
    #[arg(long, value_name = "FILE")]
    eds: Option<PathBuf>,
    /// Type the value as this type (bool, u8 … u64, i8 … i64, real32,
    /// real64, visible_string, domain); default: the EDS's type, else raw
    /// hex bytes.
    #[arg(long = "type", value_name = "T")]
    ty: Option<String>,
}

/// `hotcell can pdo`.
#[derive(Debug, Subcommand)]
enum PdoCommand {
    /// The node's RPDOs and TPDOs: COB-ID, valid, transmission type,
    /// mapped entries (index:sub:bits, named from --eds). Exit 0; 1 when
    /// the node does not answer or has no PDO; 2 transport error.
    Show {
        /// The node, 1..=127.
        node: String,
        /// Name the mapped entries from this EDS.
        #[arg(long, value_name = "FILE")]
        eds: Option<PathBuf>,
    },
}

/// The NMT commands.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum NmtArg {
    /// Start remote node (→ operational).
    Start,
    /// Stop remote node (→ stopped).
    Stop,
    /// Enter pre-operational.
    Preop,
    /// Reset node.
    Reset,
    /// Reset communication.
    ResetComm,
}

fn parse_node(s: &str) -> Result<NodeId, String> {
    value::parse_integer(s)
        .and_then(|v| u8::try_from(v).ok())
        .and_then(|v| NodeId::try_new(v).ok())
        .ok_or_else(|| format!("node `{s}` is not 1..=127"))
}

fn parse_u16(s: &str, what: &str) -> Result<u16, String> {
    value::parse_integer(s)
        .and_then(|v| u16::try_from(v).ok())
        .ok_or_else(|| format!("{what} `{s}` is not 0..=0xFFFF"))
}

fn parse_u8(s: &str, what: &str) -> Result<u8, String> {
    value::parse_integer(s)
        .and_then(|v| u8::try_from(v).ok())
        .ok_or_else(|| format!("{what} `{s}` is not 0..=0xFF"))
}

fn load_eds(path: &Path, node: Option<NodeId>) -> Result<ObjectDictionary, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
    ObjectDictionary::parse_bytes(&bytes, node).map_err(|e| format!("{}: {e}", path.display()))
}

fn seconds(s: f64, what: &str) -> Result<Duration, String> {
    if (0.0..1e9).contains(&s) {
        Ok(Duration::from_secs_f64(s))
    } else {
        Err(format!("{what} {s} is not a time in seconds"))
    }
}

// ----- hotcell can -----------------------------------------------------------

/// `hotcell can …`.
pub(crate) fn run(args: &CanArgs) -> ExitCode {
    let sdo_timeout = match seconds(args.sdo_timeout, "--sdo-timeout") {
        Ok(t) => t,
        Err(e) => return fail(BAD, &e),
    };
    // Check what can be checked before touching the bus.
    let plan = match Plan::new(&args.command) {
        Ok(p) => p,
        Err(e) => return fail(BAD, &e),
    };
    let mut link = match Link::open(&args.interface, args.bitrate) {
        Ok(l) => l,
        Err(e) => return fail(BAD, &e),
    };
    let code = plan.execute(&mut link, sdo_timeout);
    link.close();
    code
}

/// A command with its arguments parsed and checked.
enum Plan {
    Scan {
        listen: Duration,
        probe: bool,
    },
    Read {
        node: NodeId,
        index: u16,
        sub: u8,
        ty: Option<Ty>,
    },
    Write {
        node: NodeId,
        index: u16,
        sub: u8,
        data: Vec<u8>,
    },
    Nmt {
        command: NmtCommand,
        target: Option<NodeId>,
    },
    PdoShow {
        node: NodeId,
        eds: Option<Box<ObjectDictionary>>,
    },
    Dump {
        count: Option<u64>,
        timeout: Option<Duration>,
        mappings: dump::Mappings,
        read: Vec<(NodeId, Option<ObjectDictionary>)>,
        sync: Option<Duration>,
    },
}

/// The type of an object: `--type`, else the EDS entry's, else none.
fn object_type(o: &ObjectArgs, node: NodeId, index: u16, sub: u8) -> Result<Option<Ty>, String> {
    if let Some(t) = &o.ty {
        return Ty::from_name(t)
            .map(Some)
            .ok_or_else(|| format!("unknown --type `{t}` (one of {})", value::TYPE_NAMES));
    }
    let Some(path) = &o.eds else {
        return Ok(None);
    };
    let eds = load_eds(path, Some(node))?;
    match eds.data_type(index, sub) {
        Some(t) => Ok(Some(Ty::from_data_type(t))),
        None => Err(format!(
            "{} has no object {index:04X}:{sub:02X} (give --type to use it anyway)",
            path.display()
        )),
    }
}

impl Plan {
    fn new(c: &CanCommand) -> Result<Self, String> {
        Ok(match c {
            CanCommand::Scan { timeout, probe } => Self::Scan {
                listen: seconds(*timeout, "--timeout")?,
                probe: *probe,
            },
            CanCommand::Sdo(SdoCommand::Read { object: o }) => {
                let node = parse_node(&o.node)?;
                let index = parse_u16(&o.index, "index")?;
                let sub = parse_u8(&o.sub, "sub-index")?;
                Self::Read {
                    node,
                    index,
                    sub,
                    ty: object_type(o, node, index, sub)?,
                }
            }
            CanCommand::Sdo(SdoCommand::Write { object: o, value }) => {
                let node = parse_node(&o.node)?;
                let index = parse_u16(&o.index, "index")?;
                let sub = parse_u8(&o.sub, "sub-index")?;
                let ty = object_type(o, node, index, sub)?.unwrap_or(Ty::Bytes);
                Self::Write {
                    node,
                    index,
                    sub,
                    data: value::encode(ty, value)?,
                }
            }
            CanCommand::Nmt { command, target } => Self::Nmt {
                command: match command {
                    NmtArg::Start => NmtCommand::Start,
                    NmtArg::Stop => NmtCommand::Stop,
                    NmtArg::Preop => NmtCommand::EnterPreOperational,
                    NmtArg::Reset => NmtCommand::ResetNode,
                    NmtArg::ResetComm => NmtCommand::ResetCommunication,
                },
                target: if target.eq_ignore_ascii_case("all") {
                    None
                } else {
                    Some(parse_node(target)?)
                },
            },
            CanCommand::Pdo(PdoCommand::Show { node, eds }) => {
                let node = parse_node(node)?;
                Self::PdoShow {
                    node,
                    eds: eds
                        .as_deref()
                        .map(|p| load_eds(p, Some(node)).map(Box::new))
                        .transpose()?,
                }
            }
            CanCommand::Dump {
                count,
                timeout,
                eds,
                read_mappings,
                sync,
            } => {
                let mut mappings = dump::Mappings::new();
                let mut named = BTreeMap::new();
                for e in eds {
                    let (n, file) = e
                        .split_once('=')
                        .ok_or_else(|| format!("--eds `{e}` is not NODE=FILE"))?;
                    let node = parse_node(n)?;
                    let od = load_eds(Path::new(file), Some(node))?;
                    mappings.extend(default_mappings(&od));
                    named.insert(node.get(), od);
                }
                let mut read = Vec::new();
                for n in read_mappings {
                    let node = parse_node(n)?;
                    read.push((node, named.get(&node.get()).cloned()));
                }
                Self::Dump {
                    count: *count,
                    timeout: timeout.map(|t| seconds(t, "--timeout")).transpose()?,
                    mappings,
                    read,
                    sync: match sync {
                        Some(s) if *s > 0.0 => Some(seconds(*s, "--sync")?),
                        Some(s) => return Err(format!("--sync {s} is not a period in seconds")),
                        None => None,
                    },
                }
            }
        })
    }

    fn execute(self, link: &mut Link, sdo_timeout: Duration) -> ExitCode {
        let client = |node| SdoClient {
            node,
            timeout: sdo_timeout,
        };
        let result = match self {
            Self::Scan { listen, probe } => scan(link, listen, probe, sdo_timeout),
            Self::Read {
                node,
                index,
                sub,
                ty,
            } => match client(node).upload(link, index, sub, &mut |_| {}) {
                Ok(data) => {
                    let text = match ty {
                        Some(t) => value::format(t, &data),
                        None => value::hex(&data),
                    };
                    let _ = writeln!(std::io::stdout(), "{text}");
                    Ok(ExitCode::SUCCESS)
                }
                Err(e) => Ok(sdo_failure(&e, node)),
            },
            Self::Write {
                node,
                index,
                sub,
                data,
            } => match client(node).download(link, index, sub, &data, &mut |_| {}) {
                Ok(()) => Ok(ExitCode::SUCCESS),
                Err(e) => Ok(sdo_failure(&e, node)),
            },
            Self::Nmt { command, target } => send_nmt(link, command, target)
                .map(|()| ExitCode::SUCCESS)
                .map_err(|e| format!("sending NMT: {}", chain(&e))),
            Self::PdoShow { node, eds } => pdo_show(link, &client(node), eds.as_deref()),
            Self::Dump {
                count,
                timeout,
                mut mappings,
                read,
                sync,
            } => {
                for (node, eds) in read {
                    match read_pdos(link, &client(node), eds.as_ref()) {
                        Ok(pdos) => {
                            for p in pdos.into_iter().filter(|p| p.valid) {
                                mappings.insert(p.cob_id, p.mapping);
                            }
                        }
                        Err(e) => return sdo_failure(&e, node),
                    }
                }
                dump(link, count, timeout, sync, &mappings)
            }
        };
        match result {
            Ok(c) => c,
            Err(e) => fail(BAD, &e),
        }
    }
}

/// Prints an SDO failure as scripts expect it and picks the exit code.
fn sdo_failure(e: &SdoError, node: NodeId) -> ExitCode {
    let mut err = std::io::stderr();
    match e {
        SdoError::Abort { index, sub, code } => {
            let _ = writeln!(
                err,
                "abort {:#010x}: {}",
                code.0,
                code.name().unwrap_or("unknown abort code")
            );
            let _ = writeln!(err, "(node {node}, object {index:04X}:{sub:02X})");
            ExitCode::from(NO)
        }
        SdoError::Timeout {
            index,
            sub,
            timeout,
        } => {
            let _ = writeln!(
                err,
                "timeout: node {node} did not answer SDO {index:04X}:{sub:02X} within {:.3} s",
                timeout.as_secs_f64()
            );
            ExitCode::from(NO)
        }
        SdoError::Bus { .. } => fail(BAD, &chain(e)),
        _ => fail(NO, &chain(e)),
    }
}

// ----- scan --------------------------------------------------------------------

#[derive(Debug, Default)]
struct Seen {
    state: Option<NmtState>,
    how: &'static str,
}

fn note(nodes: &mut BTreeMap<u8, Seen>, rf: &ReceivedFrame) {
    if let Ok(Message::Heartbeat { node, state }) = classify(&rf.frame) {
        let s = nodes.entry(node.get()).or_default();
        if state == NmtState::BootUp {
            s.how = "boot-up";
            s.state = Some(NmtState::PreOperational);
        } else {
            if s.how.is_empty() {
                s.how = "heartbeat";
            }
            s.state = Some(state);
        }
    }
}

fn scan(
    link: &mut Link,
    listen: Duration,
    probe: bool,
    sdo_timeout: Duration,
) -> Result<ExitCode, String> {
    let mut nodes: BTreeMap<u8, Seen> = BTreeMap::new();
    // Listen for boot-ups and heartbeats until --timeout. Signals keep
    // their default here (ctrl-c ends the scan at once, as during the SDO
    // reads that follow).
    runtime()?.block_on(async {
        let mut rx = link.listen()?;
        let until = tokio::time::sleep(listen);
        tokio::pin!(until);
        loop {
            tokio::select! {
                biased;
                () = &mut until => break,
                rf = rx.recv() => note(&mut nodes, &rf?),
            }
        }
        rx.finish()
    })?;
    let mut rows = vec![
        [
            "NODE",
            "STATE",
            "SEEN BY",
            "DEVICE TYPE",
            "VENDOR",
            "PRODUCT",
            "REVISION",
            "SERIAL",
        ]
        .map(str::to_owned),
    ];
    let mut found = Vec::new();
    // Probing asks for 0x1000; a node that answers is there.
    let mut probed = BTreeMap::new();
    if probe {
        for n in 1..=127u8 {
            if nodes.contains_key(&n) {
                continue;
            }
            let Ok(node) = NodeId::try_new(n) else {
                continue;
            };
            let c = SdoClient {
                node,
                timeout: sdo_timeout.min(Duration::from_millis(100)),
            };
            match c.upload(link, 0x1000, 0, &mut |rf| note(&mut nodes, rf)) {
                Ok(d) => {
                    probed.insert(n, Ok(d));
                }
                Err(e @ SdoError::Abort { .. }) => {
                    probed.insert(n, Err(e));
                }
                Err(SdoError::Bus { source, .. }) => {
                    return Err(format!("probing node {n}: {}", chain(&source)));
                }
                Err(_) => continue,
            }
            nodes.entry(n).or_default().how = "SDO";
        }
    }
    let heard: Vec<u8> = nodes.keys().copied().collect();
    for n in heard {
        let Ok(node) = NodeId::try_new(n) else {
            continue;
        };
        let c = SdoClient {
            node,
            timeout: sdo_timeout,
        };
        let read = |link: &mut Link, nodes: &mut BTreeMap<u8, Seen>, index, sub| {
            c.upload(link, index, sub, &mut |rf| note(nodes, rf))
        };
        let u32_text = |r: &Result<Vec<u8>, SdoError>| match r {
            Ok(d) if d.len() == 4 => format!("0x{:08X}", value::le_int(d, false)),
            Ok(d) => value::hex(d),
            Err(SdoError::Abort { code, .. }) => format!("abort {:#010x}", code.0),
            Err(SdoError::Timeout { .. }) => "no answer".into(),
            Err(_) => "error".into(),
        };
        let device = match probed.remove(&n) {
            Some(r) => r,
            None => read(link, &mut nodes, 0x1000, 0),
        };
        if let Err(SdoError::Bus { source, .. }) = &device {
            return Err(format!("reading node {n}: {}", chain(source)));
        }
        let answered = !matches!(device, Err(SdoError::Timeout { .. }));
        let mut row = vec![u32_text(&device)];
        for sub in 1..=4 {
            if answered {
                let r = read(link, &mut nodes, 0x1018, sub);
                if let Err(SdoError::Bus { source, .. }) = &r {
                    return Err(format!("reading node {n}: {}", chain(source)));
                }
                row.push(u32_text(&r));
            } else {
                row.push("-".into());
            }
        }
        let seen = nodes.get(&n);
        let state = seen
            .and_then(|s| s.state)
            .map_or_else(|| "-".to_owned(), |s| s.to_string());
        let how = seen.map_or("-", |s| s.how).to_owned();
        found.push(n);
        let mut full = vec![n.to_string(), state, how];
        full.extend(row);
        let mut a: [String; 8] = Default::default();
        for (slot, v) in a.iter_mut().zip(full) {
            *slot = v;
        }
        rows.push(a);
    }
    let mut out = std::io::stdout().lock();
    if found.is_empty() {
        let _ = writeln!(
            out,
            "no node heard in {:.1} s{}",
            listen.as_secs_f64(),
            if probe {
                " nor found by SDO probing"
            } else {
                ""
            }
        );
        return Ok(ExitCode::from(NO));
    }
    let _ = write!(out, "{}", table(&rows));
    let _ = writeln!(out, "{} node(s)", found.len());
    Ok(ExitCode::SUCCESS)
}

/// Rows as left-aligned columns two spaces apart.
fn table<const N: usize>(rows: &[[String; N]]) -> String {
    let mut widths = [0usize; N];
    for r in rows {
        for (w, c) in widths.iter_mut().zip(r) {
            *w = (*w).max(c.chars().count());
        }
    }
    let mut s = String::new();
    for r in rows {
        let mut line = String::new();
        for (i, (c, w)) in r.iter().zip(widths).enumerate() {
            if i + 1 == N {
                line.push_str(c);
            } else {
                line.push_str(&format!("{c:<w$}  "));
            }
        }
        s.push_str(line.trim_end());
        s.push('\n');
    }
    s
}

// ----- PDOs --------------------------------------------------------------------

/// One PDO as read from the node.
struct PdoInfo {
    label: String,
    cob_id: u16,
    valid: bool,
    transmission: Option<u8>,
    mapping: Vec<dump::Mapped>,
}

fn mapped(entry: PdoMapEntry, eds: Option<&ObjectDictionary>) -> dump::Mapped {
    let e = eds.and_then(|od| od.entry(entry.index, entry.sub));
    dump::Mapped {
        entry,
        name: e.map(|e| e.name.clone()),
        data_type: e.map(|e| e.data_type),
    }
}

/// The PDOs of `sdo.node` that exist (communication object present), read
/// by SDO.
fn read_pdos(
    link: &mut Link,
    sdo: &SdoClient,
    eds: Option<&ObjectDictionary>,
) -> Result<Vec<PdoInfo>, SdoError> {
    let le = |d: &[u8]| value::le_int(d, false) as u64;
    let mut out = Vec::new();
    for (kind, comm0, map0) in [("RPDO", RPDO_COMM, RPDO_MAP), ("TPDO", TPDO_COMM, TPDO_MAP)] {
        for k in 0..4u16 {
            let cob = match sdo.upload(link, comm0 + k, 1, &mut |_| {}) {
                Ok(d) => le(&d) as u32,
                Err(SdoError::Abort { code, .. })
                    if code == SdoAbortCode::NO_OBJECT || code == SdoAbortCode::NO_SUB_INDEX =>
                {
                    continue;
                }
                Err(e) => return Err(e),
            };
            let transmission = match sdo.upload(link, comm0 + k, 2, &mut |_| {}) {
                Ok(d) => d.first().copied(),
                Err(SdoError::Abort { .. }) => None,
                Err(e) => return Err(e),
            };
            let n = match sdo.upload(link, map0 + k, 0, &mut |_| {}) {
                Ok(d) => d.first().copied().unwrap_or(0),
                Err(SdoError::Abort { .. }) => 0,
                Err(e) => return Err(e),
            };
            let mut mapping = Vec::new();
            for s in 1..=n.min(64) {
                let raw = le(&sdo.upload(link, map0 + k, s, &mut |_| {})?) as u32;
                mapping.push(mapped(PdoMapEntry::from_raw(raw), eds));
            }
            out.push(PdoInfo {
                label: format!("{kind}{}", k + 1),
                cob_id: (cob & 0x7FF) as u16,
                valid: cob & COB_ID_INVALID == 0,
                transmission,
                mapping,
            });
        }
    }
    Ok(out)
}

/// The PDO mappings an EDS configures by default, by COB-ID (valid PDOs
/// only).
fn default_mappings(od: &ObjectDictionary) -> dump::Mappings {
    let mut out = dump::Mappings::new();
    for (comm0, map0) in [(RPDO_COMM, RPDO_MAP), (TPDO_COMM, TPDO_MAP)] {
        for k in 0..4u16 {
            let Some(cob) = od.entry(comm0 + k, 1).and_then(|e| e.value().cloned()) else {
                continue;
            };
            let hotcell_can::eds::Value::Unsigned(cob) = cob else {
                continue;
            };
            if cob & u64::from(COB_ID_INVALID) != 0 {
                continue;
            }
            let n = match od.entry(map0 + k, 0).and_then(|e| e.value()) {
                Some(hotcell_can::eds::Value::Unsigned(n)) => *n,
                _ => 0,
            };
            let mut mapping = Vec::new();
            for s in 1..=n.min(64) as u8 {
                if let Some(hotcell_can::eds::Value::Unsigned(raw)) =
                    od.entry(map0 + k, s).and_then(|e| e.value())
                {
                    mapping.push(mapped(PdoMapEntry::from_raw(*raw as u32), Some(od)));
                }
            }
            if !mapping.is_empty() {
                out.insert((cob & 0x7FF) as u16, mapping);
            }
        }
    }
    out
}

fn pdo_show(
    link: &mut Link,
    sdo: &SdoClient,
    eds: Option<&ObjectDictionary>,
) -> Result<ExitCode, String> {
    let pdos = match read_pdos(link, sdo, eds) {
        Ok(p) => p,
        Err(e) => return Ok(sdo_failure(&e, sdo.node)),
    };
    if pdos.is_empty() {
        let _ = writeln!(std::io::stdout(), "node {}: no PDO", sdo.node);
        return Ok(ExitCode::from(NO));
    }
    let mut rows = vec![["PDO", "COB-ID", "VALID", "TRANS", "MAPPING"].map(str::to_owned)];
    for p in &pdos {
        let map = if p.mapping.is_empty() {
            "-".to_owned()
        } else {
            p.mapping
                .iter()
                .map(|m| {
                    let e = m.entry;
                    let id = format!("{:04X}:{:02X}:{}", e.index, e.sub, e.bits);
                    match &m.name {
                        Some(n) => format!("{id} ({n})"),
                        None => id,
                    }
                })
                .collect::<Vec<_>>()
                .join(", ")
        };
        rows.push([
            p.label.clone(),
            format!("0x{:03X}", p.cob_id),
            if p.valid { "yes" } else { "no" }.to_owned(),
            p.transmission
                .map_or_else(|| "-".to_owned(), |t| t.to_string()),
            map,
        ]);
    }
    let _ = write!(std::io::stdout(), "{}", table(&rows));
    Ok(ExitCode::SUCCESS)
}

// ----- dump --------------------------------------------------------------------

fn dump(
    link: &mut Link,
    count: Option<u64>,
    timeout: Option<Duration>,
    sync: Option<Duration>,
    mappings: &dump::Mappings,
) -> Result<ExitCode, String> {
    // On a current-thread tokio runtime: frames, the --timeout, the SYNC
    // period and SIGINT/SIGTERM (which end the dump, exit 0), awaited
    // together.
    let seen = runtime()?.block_on(async {
        let mut stop = Stop::new()?;
        let mut rx = link.listen()?;
        let until = tokio::time::sleep(timeout.unwrap_or(Duration::ZERO));
        tokio::pin!(until);
        // The first SYNC goes out at once, then one per period.
        let mut syncs = sync.map(tokio::time::interval);
        let mut seen = 0u64;
        let mut out = std::io::stdout().lock();
        while count.is_none_or(|n| seen < n) {
            tokio::select! {
                biased;
                () = stop.requested() => break,
                () = &mut until, if timeout.is_some() => break,
                () = tick(&mut syncs) => {
                    rx.send(&hotcell_drivers::canopen::sync_frame())
                        .await
                        .map_err(|e| format!("sending SYNC: {e}"))?;
                }
                rf = rx.recv() => {
                    let rf = rf?;
                    seen += 1;
                    let line = format!(
                        "{:>12.6}  {}",
                        rf.stamp.as_secs_f64(),
                        dump::describe(&rf.frame, mappings)
                    );
                    if writeln!(out, "{}", line.trim_end()).is_err() {
                        // Nobody reads any more (`| head`): done.
                        return Ok(None);
                    }
                    let _ = out.flush();
                }
            }
        }
        Ok::<_, String>(Some(seen))
    })?;
    let Some(seen) = seen else {
        return Ok(ExitCode::SUCCESS);
    };
    Ok(match count {
        Some(n) if seen < n => {
            let _ = writeln!(
                std::io::stderr(),
                "dump: {seen} of {n} frames before the timeout"
            );
            ExitCode::from(NO)
        }
        _ => ExitCode::SUCCESS,
    })
}

// ----- hotcell emulate cia402|cia401 ----------------------------------------------

/// `hotcell emulate cia402|cia401`.
#[derive(Debug, Args)]
pub(crate) struct EmulateArgs {
    #[command(flatten)]
    interface: EmulatedInterface,
    /// The node id, 1..=127.
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=127))]
    node: u8,
    /// The node's object dictionary from this EDS (default: the shipped
    /// `can/eds/hotcell-cia402-drive.eds` or `hotcell-cia401-io.eds`).
    #[arg(long, value_name = "FILE")]
    eds: Option<PathBuf>,
    /// Producer heartbeat time at boot, ms (0: none).
    #[arg(long, default_value_t = 100)]
    heartbeat_ms: u16,
}

/// Where the emulated node sits (exactly one).
#[derive(Debug, Clone, Args)]
#[group(id = "emulated-interface", required = true, multiple = false)]
struct EmulatedInterface {
    /// Bridge the node's virtual bus to this SocketCAN interface (vcan0).
    #[arg(long, value_name = "IFACE")]
    socketcan: Option<String>,
    /// Serve an emulated slcan USB-CAN adapter, with the node behind it, on
    /// this serial port; without PORT on a new pseudo-terminal (prints
    /// `pty: <path>`).
    #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "")]
    slcan: Option<String>,
}

/// Which node `hotcell emulate` serves.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Emulated {
    /// The CiA 402 drive, its motor a simulated arm joint.
    Cia402,
    /// The CiA 401 I/O node, switching a simulated projector.
    Cia401,
}

/// Something `advance`d every tick.
type Advance = Box<dyn FnMut(Duration)>;

fn build_node(
    kind: Emulated,
    bus_for: impl FnOnce(&hotcell_sim::SimCell) -> hotcell_can::VirtualBus,
    node: NodeId,
    eds: Option<&str>,
    heartbeat_ms: u16,
) -> anyhow::Result<(hotcell_can::VirtualBus, Advance)> {
    use hotcell_hal::Bounds;
    use hotcell_hal::servo::JointLimits;
    use hotcell_sim::emulate::cia401::{Cia401Emulator, Cia401EmulatorConfig};
    use hotcell_sim::emulate::cia402::{Cia402Emulator, Cia402EmulatorConfig};
    use hotcell_sim::{ArmSpec, JointSpec, Mount, SimCell, SimJointParams};
    use nalgebra::Isometry3;

    match kind {
        Emulated::Cia402 => {
            let chain = hotcell_kinematics::chain::SerialChain::reference_6dof();
            let joints = (0..chain.dof())
                .map(|i| {
                    Ok(JointSpec {
                        name: format!("j{i}"),
                        limits: JointLimits {
                            position: Bounds::try_new(-3.0, 3.0)?,
                            max_velocity: 1.5,
                            max_acceleration: 6.0,
                            max_effort: 50.0,
                        },
                        params: SimJointParams::default(),
                        initial: 0.0,
                    })
                })
                .collect::<anyhow::Result<Vec<_>>>()?;
            let cell = SimCell::builder(0)
                .arm(ArmSpec {
                    name: "arm".into(),
                    chain,
                    world_from_base: Isometry3::identity(),
                    joints,
                    saw: None,
                })
                .build()?;
            let bus = bus_for(&cell);
            let stepper = cell.clone();
            let config = Cia402EmulatorConfig {
                node,
                heartbeat_ms,
                ..Cia402EmulatorConfig::default()
            };
            let servo = cell.servo("j0")?;
            let step = move |dt| stepper.step(dt);
            let mut emu = match eds {
                Some(text) => Cia402Emulator::with_eds(&bus, servo, step, config, text)?,
                None => Cia402Emulator::new(&bus, servo, step, config),
            };
            Ok((bus, Box::new(move |dt| emu.advance(dt))))
        }
        Emulated::Cia401 => {
            let k = hotcell_hal::camera::CameraIntrinsics::try_new(
                800, 600, 900.0, 900.0, 400.0, 300.0,
            )?;
            let pattern = hotcell_hal::projector::BeamPattern::grid(5, 5, 40.0, k)?;
            let cell = SimCell::builder(0)
                .projector("projector", Mount::World(Isometry3::identity()), pattern)
                .build()?;
            let bus = bus_for(&cell);
            let config = Cia401EmulatorConfig {
                node,
                heartbeat_ms,
                ..Cia401EmulatorConfig::default()
            };
            let projector = cell.projector("projector")?;
            let mut emu = match eds {
                Some(text) => Cia401Emulator::with_eds(&bus, projector, config, text)?,
                None => Cia401Emulator::new(&bus, projector, config)?,
            };
            Ok((
                bus,
                Box::new(move |dt| {
                    cell.step(dt);
                    emu.advance(dt);
                }),
            ))
        }
    }
}

/// Something serving the bus to the outside.
trait Serving {
    fn running(&self) -> bool;
}

impl Serving for hotcell_sim::emulate::slcan::SlcanAdapterHandle {
    fn running(&self) -> bool {
        self.is_running()
    }
}

impl Serving for hotcell_drivers::can::Bridge {
    fn running(&self) -> bool {
        self.is_running()
    }
}

struct ServeThread(
    std::thread::JoinHandle<std::io::Result<()>>,
    Arc<AtomicBool>,
);

impl Serving for ServeThread {
    fn running(&self) -> bool {
        !self.0.is_finished()
    }
}

impl Drop for ServeThread {
    fn drop(&mut self) {
        self.1.store(true, Ordering::Release);
    }
}

/// `hotcell emulate cia402|cia401`: runs until SIGINT or SIGTERM (exit 0);
/// exit 2 when the interface cannot be opened or the EDS does not read, 1
/// when the interface fails while serving.
pub(crate) fn emulate(kind: Emulated, args: &EmulateArgs) -> anyhow::Result<ExitCode> {
    // Install the SIGINT/SIGTERM handler before anything runs.
    let _ = hotcell_runtime::ipc::termination_requested();
    let Ok(node) = NodeId::try_new(args.node) else {
        return Ok(fail(BAD, "the node id must be 1..=127"));
    };
    let eds = match &args.eds {
        Some(p) => match std::fs::read(p) {
            // Checked here so a bad file is exit 2 with its line.
            Ok(bytes) => match ObjectDictionary::parse_bytes(&bytes, Some(node)) {
                Ok(_) => Some(String::from_utf8_lossy(&bytes).into_owned()),
                Err(e) => return Ok(fail(BAD, &format!("{}: {e}", p.display()))),
            },
            Err(e) => return Ok(fail(BAD, &format!("reading {}: {e}", p.display()))),
        },
        None => None,
    };
    let bus_for = |cell: &hotcell_sim::SimCell| {
        hotcell_can::VirtualBus::new(cell.clock(), hotcell_can::VirtualBusConfig::default())
    };
    let (bus, mut advance) = build_node(kind, bus_for, node, eds.as_deref(), args.heartbeat_ms)
        .context("building the emulated node")?;
    let what = match kind {
        Emulated::Cia402 => "cia402",
        Emulated::Cia401 => "cia401",
    };
    // What keeps the far end open; dropped at exit.
    let mut keep: Vec<Box<dyn core::any::Any>> = Vec::new();
    let serving: Box<dyn Serving> = match (&args.interface.socketcan, &args.interface.slcan) {
        (Some(iface), _) => {
            let socket = match SocketCan::open(iface) {
                Ok(s) => s,
                Err(e) => {
                    return Ok(fail(BAD, &format!("opening {iface}: {}", chain(&e))));
                }
            };
            let bridge = hotcell_drivers::can::Bridge::spawn(
                socket,
                bus.endpoint(),
                Duration::from_millis(1),
            )?;
            writeln!(std::io::stdout(), "socketcan: {iface}, {what} node {node}")?;
            Box::new(bridge)
        }
        (None, Some(port)) => {
            use hotcell_sim::emulate::slcan::{SlcanAdapter, SlcanAdapterConfig};
            let adapter = SlcanAdapter::new(&bus, SlcanAdapterConfig::default());
            if port.is_empty() {
                let (slave, handle) = adapter.spawn_on_pty()?;
                let path = serialport::SerialPort::name(&slave)
                    .context("the pseudo-terminal has no path")?;
                writeln!(std::io::stdout(), "pty: {path}")?;
                // Keep the slave end open: the adapter's end reads EIO
                // while no process has it open.
                keep.push(Box::new(slave));
                Box::new(handle)
            } else {
                let mut p = match serialport::new(port, 115_200)
                    .timeout(Duration::from_millis(1))
                    .open_native()
                {
                    Ok(p) => p,
                    Err(e) => return Ok(fail(BAD, &format!("opening {port}: {e}"))),
                };
                writeln!(
                    std::io::stdout(),
                    "slcan: serving {port}, {what} node {node}"
                )?;
                let stop = Arc::new(AtomicBool::new(false));
                let flag = Arc::clone(&stop);
                let mut adapter = adapter;
                let t = std::thread::Builder::new()
                    .name("slcan-adapter".into())
                    .spawn(move || adapter.serve(&mut p, &flag))?;
                Box::new(ServeThread(t, stop))
            }
        }
        (None, None) => return Ok(fail(BAD, "give --socketcan IFACE or --slcan [PORT]")),
    };
    let _ = std::io::stdout().flush();
    // The simulator and the node's heartbeats, paced in real time.
    let tick = Duration::from_millis(1);
    let start = Instant::now();
    let mut done = Duration::ZERO;
    loop {
        std::thread::sleep(tick);
        if hotcell_runtime::ipc::termination_requested() {
            break;
        }
        if !serving.running() {
            drop(serving);
            drop(keep);
            return Ok(fail(NO, "the interface stopped serving (link lost)"));
        }
        let now = start.elapsed();
        advance(now.saturating_sub(done));
        done = now;
    }
    drop(serving);
    drop(keep);
    Ok(ExitCode::SUCCESS)
}
