//! `hotcell control CONFIG CONTROLLER`: a controller in its own process
//! against a running `hotcell run` daemon, over iceoryx2 (the HAL backends
//! of `hotcell_runtime::hal_backend` and `hotcell::ipc_arm`): the program
//! the deployed cell runs beside the daemon (`deploy/hotcell-control@.service`).
//!
//! - `teleauto-cut`: the demo's teleautonomy cut
//!   ([`hotcell::teleauto_ipc::run_cut_over_ipc`]) on the daemon's arm and
//!   wrist sensor. It needs `hotcell run --lockstep --sim-control` (the
//!   cut's figures are scored against the simulator's tool pose, and its
//!   control period spans whole lockstep cycles). Prints the cut's figures
//!   (and their exact bits); exit 0 when the cut completed, 1 when it did
//!   not, the daemon tripped (its safety text) or was lost, or on
//!   SIGINT/SIGTERM ("interrupted": checked every lockstep cycle, the arm
//!   then held at zero joint velocity, no further command, the tape
//!   finished).
//! - `cobot`: the cobot controller ([`CobotController`], built from the
//!   config's `[cobot]` as `hotcell demo` builds it, whatever its backend:
//!   simulated, or CiA 402 drives over CANopen with a Net F/T on the
//!   handle) on the daemon's cobot and handle
//!   sensor ([`hotcell_runtime::hal_backend::cobot`], [`IpcForceSensor`]):
//!   heartbeats every daemon cycle, arms the cell, tares the handle sensor
//!   hands-off, then ticks once per daemon cycle, free or guided
//!   (`--guidance saw-approach`: the virtual tunnel and cones to the
//!   configured pipe, as the demo's guided approach). Against a lockstep
//!   daemon it sends `cycle_done` after each cycle's commands. Runs until
//!   SIGINT/SIGTERM (exit 0), `--cycles N` (exit 0), the safe state or a
//!   lost daemon (exit 1, the reason printed); on the way out it commands
//!   the wheels to φ = 0 and the cylinder to rest, and its heartbeat
//!   stopping puts the cell in its safe state.
//!
//! Both take the simulated cell's seed from the daemon's run facts
//! (`daemon/info`, printed at the start): `teleauto-cut` refuses a
//! `--seed` that is not the daemon's (exit 2: its controller is seeded as
//! in process and its figures scored against the daemon's simulator, so
//! only the daemon's seed reproduces the in-process cut); the cobot
//! controller does not use the seed (its tape records it) and only warns.
//!
//! Both: `--record FILE.mcap` writes the controller's HAL tape (the format
//! of `hotcell demo --record`, `hotcell_runtime::replay`), which `hotcell
//! replay FILE.mcap` re-runs, comparing every command bit for bit; no
//! daemon answering within `--wait` is exit 1 with a message naming the
//! service; a bad config or arguments, exit 2.

use core::time::Duration;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context as _;
use hotcell::cell::real::error_chain;
use hotcell::config::{self, CellConfig, MeasuresConfig};
use hotcell::replay::{CobotTape, CutRecorder, RecordedGuidance};
use hotcell::teleauto::{CutMetrics, CutParams};
use hotcell::teleauto_ipc::{IpcCut, run_cut_over_ipc, stop_requested};
use hotcell::telecollab::{ApproachParams, ApproachSizes, CobotRig, approach_from_pipe};
use hotcell_controllers::cobot::fixtures::Fixture;
use hotcell_controllers::cobot::guidance::GuidanceConfig;
use hotcell_controllers::cobot::{CobotController, Guidance};
use hotcell_hal::Timestamp;
use hotcell_hal::cylinder::PowerCylinder as _;
use hotcell_hal::force::ForceSensorBias as _;
use hotcell_hal::wheel::SteeredWheel as _;
use hotcell_runtime::hal_backend::{self, IpcCobot, IpcForceSensor};
use hotcell_runtime::ipc::{
    self, CycleDoneMsg, DaemonInfoMsg, HeartbeatMsg, Ipc, LOOP_FREE_RUNNING, LoopStatsMsg, Pub,
    SAFETY_ARMED, SAFETY_SAFE, SafetyStateMsg, Sub,
};
use hotcell_runtime::replay::Tape;

/// Exit code for a bad config or arguments.
const BAD_CONFIG: u8 = 2;

/// `hotcell control` arguments.
#[derive(Debug, clap::Args)]
pub(crate) struct ControlArgs {
    /// The cell config (TOML): the devices, their limits and the
    /// controllers' parameters (the daemon's config).
    config: PathBuf,
    /// The controller to run.
    #[command(subcommand)]
    controller: Controller,
    /// The daemon's cell name (`hotcell run --name`; default: the config's).
    #[arg(long, global = true, value_name = "NAME")]
    cell: Option<String>,
    /// The simulated cell's seed (default: the daemon's, from its
    /// `daemon/info`). `teleauto-cut` refuses one that is not the
    /// daemon's (exit 2); the cobot controller does not use it (only its
    /// tape records it) and warns.
    #[arg(long, global = true)]
    seed: Option<u64>,
    /// Record the controller at the HAL boundary into this MCAP file
    /// (`hotcell replay FILE.mcap` re-runs it).
    #[arg(long, global = true, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    /// Seconds to wait for the daemon: its first message, each lockstep
    /// cycle, a tare's confirmation; also the age at which a device's
    /// newest message is stale.
    #[arg(long, global = true, default_value_t = 5.0, value_name = "SECONDS")]
    wait: f64,
}

#[derive(Debug, clap::Subcommand)]
enum Controller {
    /// The demo's teleautonomy cut on the daemon's arm and wrist sensor
    /// (`hotcell run --lockstep --sim-control`); prints its figures.
    /// SIGINT/SIGTERM stop it at its next cycle, the arm held (exit 1).
    TeleautoCut,
    /// The cobot controller on the daemon's cobot and handle sensor, until
    /// SIGINT/SIGTERM or the safe state.
    Cobot(CobotArgs),
}

#[derive(Debug, clap::Args)]
struct CobotArgs {
    /// `free` (the admittance alone) or `saw-approach` (the virtual tunnel
    /// and cones to the pipe, as the demo's guided approach).
    #[arg(long, value_enum, default_value_t = GuidanceChoice::Free)]
    guidance: GuidanceChoice,
    /// The pipe (scene cylinder) of `saw-approach`.
    #[arg(long, default_value = "pipe")]
    pipe: String,
    /// The arm whose saw `saw-approach` guides.
    #[arg(long, default_value = "arm")]
    arm: String,
    /// Stop (exit 0) after this many control cycles.
    #[arg(long)]
    cycles: Option<u64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum GuidanceChoice {
    /// Free mode.
    Free,
    /// The saw's approach fixture.
    SawApproach,
}

/// `hotcell control`.
pub(crate) fn run(args: &ControlArgs) -> anyhow::Result<ExitCode> {
    let mut config = match config::load(&args.config) {
        Ok(c) => c,
        Err(e) => return Ok(bad(&e.to_string())),
    };
    if !(args.wait.is_finite() && args.wait > 0.0) {
        return Ok(bad(&format!(
            "--wait {}: not a positive number of seconds",
            args.wait
        )));
    }
    let wait = Duration::from_secs_f64(args.wait);
    let cell = args
        .cell
        .clone()
        .unwrap_or_else(|| config.name().to_owned());
    let controller_id = (u64::from(std::process::id()) << 24)
        ^ match args.controller {
            Controller::TeleautoCut => 0x007e_1ea0,
            Controller::Cobot(_) => 0x00c0_0b07,
        };
    // SIGINT/SIGTERM are handled: the cobot's loop and the cut's every
    // lockstep cycle poll them.
    let ipc = Ipc::new(true).context("starting iceoryx2")?;
    let safety: Sub<SafetyStateMsg> =
        ipc.subscriber(&ipc::service_name(&cell, "daemon", "safety")?)?;
    let info: Sub<DaemonInfoMsg> = ipc.subscriber(&ipc::service_name(&cell, "daemon", "info")?)?;
    let Some(first) = first_contact(&safety, wait)? else {
        if stop_requested() {
            let _ = writeln!(std::io::stderr(), "error: interrupted by SIGINT/SIGTERM");
            return Ok(ExitCode::FAILURE);
        }
        let _ = writeln!(
            std::io::stderr(),
            "error: no daemon answers on `{}` within {:.1} s: is `hotcell run` running for cell `{cell}`?",
            ipc::service_name(&cell, "daemon", "safety")?,
            wait.as_secs_f64()
        );
        return Ok(ExitCode::FAILURE);
    };
    // The daemon's run facts: its seed is the cell's.
    let info = daemon_info(&info, wait)?;
    let cut = matches!(args.controller, Controller::TeleautoCut);
    match choose_seed(args.seed, info.map(|i| i.seed), config.seed(), cut) {
        Ok((seed, note)) => {
            let mut o = std::io::stdout().lock();
            match &info {
                Some(i) => writeln!(o, "hotcell control: daemon: {}", i.describe())?,
                None => writeln!(o, "hotcell control: daemon: no run facts on daemon/info")?,
            }
            writeln!(o, "hotcell control: seed {seed}")?;
            if let Some(n) = note {
                let _ = writeln!(std::io::stderr(), "warning: {n}");
            }
            config.cell.get_mut().seed = seed;
        }
        Err(e) => return Ok(bad(&e)),
    }
    let tape = match &args.record {
        Some(p) => Some(
            Tape::create(p).with_context(|| format!("creating the recording {}", p.display()))?,
        ),
        None => None,
    };
    let at = IpcCut {
        cell,
        controller_id,
        wait,
    };
    let code = match &args.controller {
        Controller::TeleautoCut => {
            drop(safety);
            if free_running(&ipc, &at.cell, wait)? {
                let _ = writeln!(
                    std::io::stderr(),
                    "error: the teleauto cut needs a lockstep daemon (`hotcell run --lockstep --sim-control`): cell `{}` is free-running",
                    at.cell
                );
                return Ok(ExitCode::FAILURE);
            }
            teleauto_cut(&config, &ipc, &at, tape.as_ref())?
        }
        Controller::Cobot(c) => {
            let setup = match CobotSetup::new(&config, &args.config, c) {
                Ok(s) => s,
                Err(e) => return Ok(bad(&e)),
            };
            let mut run = CobotRun::open(&ipc, &at, setup, safety, first)?;
            run.run(tape.as_ref(), c.cycles)?
        }
    };
    if let (Some(t), Some(p)) = (&tape, &args.record) {
        match t.finish() {
            Ok(s) => writeln!(
                std::io::stdout(),
                "recording: {} ({} runs, {} ticks, {} calls)",
                p.display(),
                s.runs,
                s.ticks,
                s.calls
            )?,
            Err(e) => {
                let _ = writeln!(
                    std::io::stderr(),
                    "error: recording {}: {}",
                    p.display(),
                    error_chain(&e)
                );
                return Ok(ExitCode::FAILURE);
            }
        }
    }
    Ok(code)
}

fn bad(msg: &str) -> ExitCode {
    let _ = writeln!(std::io::stderr(), "error: {msg}");
    ExitCode::from(BAD_CONFIG)
}

/// The daemon's run facts (`daemon/info`, its history), within `wait`
/// and at most a second; none from a daemon that does not publish them.
fn daemon_info(info: &Sub<DaemonInfoMsg>, wait: Duration) -> anyhow::Result<Option<DaemonInfoMsg>> {
    let started = Instant::now();
    while started.elapsed() < wait.min(Duration::from_secs(1)) && !stop_requested() {
        if let Some(m) = info.latest()? {
            return Ok(Some(m));
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    Ok(None)
}

/// The seed the controller runs with, and a warning to print: the
/// daemon's (`daemon`) unless `--seed` (`given`) says otherwise; the
/// config's when the daemon published none. `cut`: the teleauto cut,
/// whose controller is seeded as in process and whose figures are scored
/// against the daemon's simulator, refuses a `--seed` that is not the
/// daemon's (the message); the cobot controller does not use the seed
/// (its tape records it), so another is only warned about.
fn choose_seed(
    given: Option<u64>,
    daemon: Option<u64>,
    config: u64,
    cut: bool,
) -> Result<(u64, Option<String>), String> {
    match (given, daemon) {
        (None, Some(d)) => Ok((d, None)),
        (Some(g), Some(d)) if g == d => Ok((g, None)),
        (Some(g), Some(d)) if cut => Err(format!(
            "--seed {g} is not the daemon's seed {d} (`hotcell run --seed`): the teleauto cut needs the daemon's (its controller is seeded as in process, its figures scored against the daemon's simulator); leave --seed out to take the daemon's"
        )),
        (Some(g), Some(d)) => Ok((
            g,
            Some(format!(
                "--seed {g} is not the daemon's seed {d}: the cobot controller does not use it; its tape records {g}"
            )),
        )),
        (Some(g), None) => Ok((
            g,
            Some(format!(
                "the daemon publishes no run facts (daemon/info): --seed {g} not checked against its seed"
            )),
        )),
        (None, None) => Ok((
            config,
            Some(format!(
                "the daemon publishes no run facts (daemon/info): the config's seed {config}, which must be the daemon's"
            )),
        )),
    }
}

/// The daemon's first safety message within `wait`, if any.
fn first_contact(
    safety: &Sub<SafetyStateMsg>,
    wait: Duration,
) -> anyhow::Result<Option<SafetyStateMsg>> {
    let started = Instant::now();
    loop {
        if let Some(s) = safety.latest()? {
            return Ok(Some(s));
        }
        if started.elapsed() > wait || stop_requested() {
            return Ok(None);
        }
        std::thread::sleep(Duration::from_micros(200));
    }
}

// ---------------------------------------------------------------------------
// The teleautonomy cut.
// ---------------------------------------------------------------------------

/// Whether the daemon's loop statistics (`daemon/loop_stats`, within
/// `wait` and at most half a second) say its loop is free-running; no
/// statistics: not known to be.
fn free_running(ipc: &Ipc, cell: &str, wait: Duration) -> anyhow::Result<bool> {
    let stats: Sub<LoopStatsMsg> =
        ipc.subscriber(&ipc::service_name(cell, "daemon", "loop_stats")?)?;
    let started = Instant::now();
    while started.elapsed() < wait.min(Duration::from_millis(500)) {
        if let Some(m) = stats.latest()? {
            return Ok(m.mode == LOOP_FREE_RUNNING);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(false)
}

/// The tape run of `hotcell control … teleauto-cut --record`.
pub(crate) const CUT_RUN: &str = "control.teleauto-cut";
/// The tape run of `hotcell control … cobot --record`.
pub(crate) const COBOT_RUN: &str = "control.cobot";

/// The figures of a cut as exact bits, named (`bits` line).
fn metric_bits(m: &CutMetrics) -> [(&'static str, u64); 11] {
    [
        ("path_rms_mm", m.path_rms_mm.to_bits()),
        ("path_max_mm", m.path_max_mm.to_bits()),
        ("orientation_err_deg", m.orientation_err_deg.to_bits()),
        ("orientation_max_deg", m.orientation_max_deg.to_bits()),
        ("depth_err_mm", m.depth_err_mm.to_bits()),
        ("duration_s", m.duration_s.to_bits()),
        ("jams", u64::from(m.jams)),
        ("recoveries", u64::from(m.recoveries)),
        ("completed", u64::from(m.completed)),
        ("dropout_hold_s", m.dropout_hold_s.to_bits()),
        ("dropout_motion_mm", m.dropout_motion_mm.to_bits()),
    ]
}

fn teleauto_cut(
    config: &CellConfig,
    ipc: &Ipc,
    at: &IpcCut,
    tape: Option<&Tape>,
) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    let params = CutParams {
        record: tape.map(|t| CutRecorder {
            tape: t.clone(),
            run: CUT_RUN.to_owned(),
        }),
        ..CutParams::default()
    };
    let run = match run_cut_over_ipc(config, ipc, at, &params) {
        Ok(r) => r,
        Err(e) => {
            // Interrupted: the cut held the arm and stopped commanding; the
            // tape is finished by the caller.
            let _ = writeln!(
                std::io::stderr(),
                "error: teleauto cut on cell `{}`: {}",
                at.cell,
                if stop_requested() {
                    "interrupted by SIGINT/SIGTERM: the arm held, the cut stopped".to_owned()
                } else {
                    error_chain(&e)
                }
            );
            return Ok(ExitCode::FAILURE);
        }
    };
    let m = run.metrics;
    let mut o = std::io::stdout().lock();
    writeln!(
        o,
        "teleauto cut on cell `{}`: {} after {:.3} s simulated ({:.1} s wall time)",
        at.cell,
        if m.completed {
            "completed"
        } else {
            "NOT completed"
        },
        run.simulated_seconds,
        started.elapsed().as_secs_f64()
    )?;
    writeln!(
        o,
        "path rms {:.4} mm (max {:.4}), orientation rms {:.4}° (max {:.4}), depth error {:.4} mm, duration {:.3} s, jams {}, recoveries {}",
        m.path_rms_mm,
        m.path_max_mm,
        m.orientation_err_deg,
        m.orientation_max_deg,
        m.depth_err_mm,
        m.duration_s,
        m.jams,
        m.recoveries
    )?;
    let bits: Vec<String> = metric_bits(&m)
        .iter()
        .map(|(k, v)| format!("{k}={v:x}"))
        .collect();
    writeln!(o, "bits {}", bits.join(" "))?;
    Ok(if m.completed {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

// ---------------------------------------------------------------------------
// The cobot.
// ---------------------------------------------------------------------------

/// What the cobot controller is built from, read from the config.
struct CobotSetup {
    ctl: CobotController,
    home: nalgebra::Isometry3<f64>,
    /// `(text, file name, seed)` of the config, for the tape.
    config: (String, String, u64),
    sensor: String,
    range: hotcell_hal::force::Wrench,
    steering: hotcell_hal::wheel::SteeringLimits,
    cylinder: hotcell_hal::cylinder::CylinderLimits,
    period: Duration,
    /// The saw-approach fixture, when guided.
    fixture: Option<hotcell::telecollab::SawApproachFixture>,
}

impl CobotSetup {
    /// The controller of `config` as `hotcell demo` builds it
    /// ([`hotcell::telecollab::cobot_controller`], as `hotcell replay`
    /// rebuilds it), and what its devices need.
    fn new(config: &CellConfig, path: &Path, args: &CobotArgs) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let (cfg, home) =
            hotcell::telecollab::cobot_controller(config).map_err(|e| error_chain(&e))?;
        let ctl = CobotController::new(cfg, home).map_err(|e| error_chain(&e))?;
        let cobot = config
            .cobot
            .as_ref()
            .ok_or_else(|| "the config has no [cobot]".to_owned())?
            .get_ref();
        let loc = |e| config.locate(e).to_string();
        let steering = cobot.steering_limits().map_err(loc)?;
        let cylinder = cobot.cylinder_limits().map_err(loc)?;
        let period = config.physics_step().map_err(loc)?;
        let handle = config
            .force_sensor
            .iter()
            .map(|s| s.get_ref())
            .find(|s| *s.measures.get_ref() == MeasuresConfig::CobotHandle)
            .ok_or_else(|| "the config has no cobot-handle force sensor".to_owned())?;
        let sensor = handle.name.get_ref().clone();
        // The sensor's full scale, as the daemon's device (simulated or a
        // Net F/T) reports it.
        let range = handle.backend.get_ref().range();
        let fixture = match args.guidance {
            GuidanceChoice::Free => None,
            GuidanceChoice::SawApproach => {
                let rig = CobotRig::new(config).map_err(|e| error_chain(&e))?;
                let spec =
                    approach_from_pipe(&rig, &args.pipe, &args.arm, &ApproachSizes::default())
                        .map_err(|e| error_chain(&e))?;
                Some(spec.fixture)
            }
        };
        Ok(Self {
            ctl,
            home,
            config: (text, path.display().to_string(), config.seed()),
            sensor,
            range,
            steering,
            cylinder,
            period,
            fixture,
        })
    }
}

/// Why the cobot's loop ended.
enum Ended {
    /// SIGINT/SIGTERM.
    Signal,
    /// `--cycles` reached.
    Cycles,
    /// The daemon put the cell in its safe state (its text).
    Safe(String),
    /// The daemon stopped answering.
    Lost(String),
    /// The controller failed.
    Controller(String),
}

/// The cobot controller on the daemon's devices.
struct CobotRun {
    setup: CobotSetup,
    at: IpcCut,
    safety: Sub<SafetyStateMsg>,
    first: SafetyStateMsg,
    heartbeat: Pub<HeartbeatMsg>,
    done: Pub<CycleDoneMsg>,
    dev: IpcCobot,
    sensor: IpcForceSensor,
    beats: u64,
}

impl CobotRun {
    fn open(
        ipc: &Ipc,
        at: &IpcCut,
        setup: CobotSetup,
        safety: Sub<SafetyStateMsg>,
        first: SafetyStateMsg,
    ) -> anyhow::Result<Self> {
        let svc = |d: &str, s: &str| ipc::service_name(&at.cell, d, s);
        let sensor = IpcForceSensor::open(
            ipc,
            &at.cell,
            &setup.sensor,
            at.controller_id,
            setup.range,
            at.wait,
        )?;
        let dev = hal_backend::cobot(
            ipc,
            &at.cell,
            at.controller_id,
            [setup.steering; 6],
            setup.cylinder,
            at.wait,
        )?;
        Ok(Self {
            heartbeat: ipc.publisher(&svc("controller", "heartbeat")?)?,
            done: ipc.publisher(&svc("controller", "cycle_done")?)?,
            setup,
            at: at.clone(),
            safety,
            first,
            dev,
            sensor,
            beats: 0,
        })
    }

    fn beat(&mut self, s: &SafetyStateMsg) -> anyhow::Result<()> {
        self.beats += 1;
        let epoch = if s.state == SAFETY_SAFE { s.epoch } else { 0 };
        self.heartbeat
            .publish(HeartbeatMsg::new(self.at.controller_id, self.beats, epoch))?;
        Ok(())
    }

    /// Wheels to φ = 0 (every actuator locked), the cylinder to rest.
    fn stop_motion(&mut self) {
        for w in &mut self.dev.wheels {
            let _ = w.command_angle(0.0);
        }
        let _ = self.dev.cylinder.command_velocity(0.0);
    }

    /// Heartbeats, arms, tares, then ticks once per daemon cycle until a
    /// signal, `cycles`, the safe state or a lost daemon.
    fn run(&mut self, tape: Option<&Tape>, cycles: Option<u64>) -> anyhow::Result<ExitCode> {
        let period = self.setup.period;
        let fixture = self.setup.fixture;
        let fixtures_storage: Vec<&dyn Fixture> = match &fixture {
            Some(f) => vec![f as &dyn Fixture],
            None => Vec::new(),
        };
        let guidance_config = GuidanceConfig {
            wall_margin: ApproachParams::default().wall_margin,
            ..GuidanceConfig::default()
        };
        let recorded = fixture.map(|f| RecordedGuidance {
            sphere: None,
            saw: Some(f),
            config: guidance_config,
        });
        let mut last = self.first;
        let mut last_at = Instant::now();
        let mut advancing = false;
        let mut armed_at: Option<u64> = None;
        let mut ticks = 0u64;
        let mut cobot_tape: Option<CobotTape> = None;
        let mut report = None;
        let mut pending = Some(self.first);
        let mut last_beat = Instant::now();
        let mut o = std::io::stdout();
        writeln!(
            o,
            "hotcell control: cobot on cell `{}` ({} mode), controller {:#x}: waiting to be armed",
            self.at.cell,
            if fixture.is_some() {
                "saw-approach guided"
            } else {
                "free"
            },
            self.at.controller_id
        )?;
        o.flush()?;
        let ended = loop {
            if stop_requested() {
                break Ended::Signal;
            }
            let s = match pending.take() {
                Some(s) => s,
                None => match self.safety.latest()? {
                    Some(s) => s,
                    None => {
                        // Armed, or seen free-running: a silent daemon is
                        // lost. (A lockstep daemon holds its first cycle,
                        // silent, until a controller arms it.)
                        if (armed_at.is_some() || advancing) && last_at.elapsed() > self.at.wait {
                            break Ended::Lost(format!(
                                "no cycle after {} within {:.1} s",
                                last.cycle,
                                self.at.wait.as_secs_f64()
                            ));
                        }
                        if armed_at.is_none() && last_beat.elapsed() >= period {
                            self.beat(&last)?;
                            last_beat = Instant::now();
                        }
                        std::thread::sleep(Duration::from_micros(50));
                        continue;
                    }
                },
            };
            if s.cycle != last.cycle {
                advancing = true;
            }
            last = s;
            last_at = Instant::now();
            self.beat(&s)?;
            last_beat = Instant::now();
            let armed = s.state == SAFETY_ARMED && s.controller_id == self.at.controller_id;
            if !armed {
                if armed_at.is_some() {
                    break Ended::Safe(format!("at cycle {}: {}", s.cycle, s.text()));
                }
                continue;
            }
            if armed_at.is_none() {
                armed_at = Some(s.cycle);
                // Hands off: the handle sensor's bias.
                if let Err(e) = self.sensor.tare() {
                    break Ended::Controller(format!("handle sensor tare: {}", error_chain(&e)));
                }
                if let Some(t) = tape {
                    cobot_tape = Some(
                        CobotTape::begin(
                            t,
                            COBOT_RUN,
                            (
                                &self.setup.config.0,
                                &self.setup.config.1,
                                self.setup.config.2,
                            ),
                            period,
                            recorded.as_ref(),
                            &self.dev.wheels,
                            &self.dev.cylinder,
                            &self.sensor,
                        )
                        .context("recording")?,
                    );
                }
                writeln!(o, "hotcell control: cobot: armed at cycle {}", s.cycle)?;
                o.flush()?;
            }
            let guidance = Guidance {
                surface: None,
                fixtures: &fixtures_storage,
                config: guidance_config,
            };
            let g = fixture.is_some().then_some(&guidance);
            let now = Timestamp::from_nanos(
                u64::try_from(period.as_nanos())
                    .unwrap_or(u64::MAX)
                    .saturating_mul(s.cycle),
            );
            let r = match &cobot_tape {
                Some(t) => t.tick(
                    &mut self.setup.ctl,
                    &mut self.dev.wheels,
                    &mut self.dev.cylinder,
                    &mut self.sensor,
                    period,
                    g,
                    now,
                ),
                None => match g {
                    Some(g) => self.setup.ctl.tick_guided(
                        &mut self.dev.wheels,
                        &mut self.dev.cylinder,
                        &mut self.sensor,
                        period,
                        g,
                    ),
                    None => self.setup.ctl.tick(
                        &mut self.dev.wheels,
                        &mut self.dev.cylinder,
                        &mut self.sensor,
                        period,
                    ),
                },
            };
            match r {
                Ok(r) => report = Some(r),
                Err(e) => break Ended::Controller(error_chain(&e)),
            }
            ticks += 1;
            // Lockstep: done with this cycle (a free-running daemon does
            // not listen).
            self.done
                .publish(CycleDoneMsg::new(self.at.controller_id, s.cycle))?;
            if cycles.is_some_and(|n| ticks >= n) {
                break Ended::Cycles;
            }
        };
        self.stop_motion();
        let mut o = std::io::stdout().lock();
        if let Some(r) = &report {
            let d = (r.base_from_platform.translation.vector - self.setup.home.translation.vector)
                * 1e3;
            writeln!(
                o,
                "hotcell control: cobot: {ticks} cycles; platform displacement (estimated) {:.6} {:.6} {:.6} mm",
                d.x, d.y, d.z
            )?;
        } else {
            writeln!(o, "hotcell control: cobot: {ticks} cycles")?;
        }
        let why = match &ended {
            Ended::Signal => "stopped: SIGINT/SIGTERM".to_owned(),
            Ended::Cycles => format!("stopped after {ticks} cycles"),
            Ended::Safe(t) => format!("the daemon put the cell in its safe state {t}"),
            Ended::Lost(t) => format!("lost the daemon: {t}"),
            Ended::Controller(t) => format!("the controller stopped: {t}"),
        };
        match ended {
            Ended::Signal | Ended::Cycles => {
                writeln!(o, "hotcell control: cobot: {why}")?;
                Ok(ExitCode::SUCCESS)
            }
            _ => {
                drop(o);
                let _ = writeln!(
                    std::io::stderr(),
                    "error: cobot on cell `{}`: {why}",
                    self.at.cell
                );
                Ok(ExitCode::FAILURE)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::choose_seed;

    #[test]
    fn the_seed_is_the_daemons_and_the_cut_refuses_another() {
        // No --seed: the daemon's, whatever the config says.
        assert_eq!(choose_seed(None, Some(11), 1, true), Ok((11, None)));
        assert_eq!(choose_seed(None, Some(11), 1, false), Ok((11, None)));
        // The daemon's, given: no complaint.
        assert_eq!(choose_seed(Some(11), Some(11), 1, true), Ok((11, None)));
        // Another: the cut refuses, naming both; the cobot warns.
        let e = choose_seed(Some(12), Some(11), 1, true).unwrap_err();
        assert!(
            e.starts_with("--seed 12 is not the daemon's seed 11"),
            "{e}"
        );
        let (seed, note) = choose_seed(Some(12), Some(11), 1, false).unwrap();
        assert_eq!(seed, 12);
        assert!(note.is_some_and(|n| n.contains("does not use it")));
        // A daemon without daemon/info: as given, else the config's.
        assert_eq!(choose_seed(Some(5), None, 1, true).map(|r| r.0), Ok(5));
        assert_eq!(choose_seed(None, None, 1, true).map(|r| r.0), Ok(1));
    }
}
