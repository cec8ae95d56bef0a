//! `hotcell`: the cell program.
//!
//! - `hotcell check CONFIG` reads and checks a cell config (and, for a
//!   simulated cell, assembles it); prints `ok: <cell>: N devices` and exits
//!   0, or prints the error (`file:line:column: message`) and exits 2.
//!   For a cell with CAN buses it prints each bus's cyclic load (SYNC,
//!   PDOs, heartbeats, worst-case stuffing) and refuses (exit 2) a bus whose
//!   cyclic traffic exceeds its bitrate; above 70 % it warns.
//! - `hotcell devices CONFIG` lists every device with its class, backend
//!   and health; exits 0 when every device is usable, 1 when one is not,
//!   2 for a bad config.
//! - `hotcell devices --probe CONFIG` matches the config's real backends to
//!   the CAN interfaces, serial ports and V4L2 capture devices present on
//!   this machine and says what is missing; exits 0 when nothing is, 1 when
//!   something is, 2 for a bad config.
//! - `hotcell selftest CONFIG` brings up and exercises every device through
//!   the HAL and prints a table; exits 0 when every device passed, 1 when
//!   one failed (the table says which and why), 2 for a bad config.
//! - `hotcell emulate ptu-flir [--port PATH] [--baud N]` serves an emulated
//!   FLIR PTU, driven by a simulated pan/tilt unit in real time, on a new
//!   pseudo-terminal (prints `pty: <path>`) or on the serial port `PATH`.
//! - `hotcell emulate pelco-d [--port PATH] [--baud N] [--address N]`
//!   serves an emulated Pelco-D unit (answering only frames for its
//!   address, default 1), driven by a simulated pan/tilt unit in real time,
//!   on a new pseudo-terminal (prints `pty: <path>`) or on `PATH`.
//! - `hotcell emulate netft --bind ADDR:PORT` serves an emulated ATI Net
//!   F/T (RDT over UDP), driven by a simulated force sensor in real time,
//!   and prints `netft: <address>`.
//! - `hotcell emulate cia402|cia401 (--socketcan IFACE | --slcan [PORT])
//!   --node N [--eds FILE] [--heartbeat-ms MS]` puts an emulated CANopen
//!   node on a bus — the CiA 402 drive (its motor a simulated joint, in
//!   real time) or the CiA 401 I/O node (switching a simulated projector) —
//!   its object dictionary from `FILE` (default: the shipped
//!   `can/eds/hotcell-cia402-drive.eds` / `hotcell-cia401-io.eds`).
//!   `--socketcan` bridges its virtual bus to the interface and prints
//!   `socketcan: IFACE, …`; `--slcan` serves an emulated slcan USB-CAN
//!   adapter with the node behind it, on a new pseudo-terminal (prints
//!   `pty: <path>`) or on the serial port `PORT`. Runs until SIGINT or
//!   SIGTERM (exit 0); 2 when the interface or the EDS cannot be opened
//!   (`can_cli.rs`).
//! - `hotcell can (--socketcan IFACE | --slcan PORT) [--bitrate B]
//!   [--sdo-timeout S] SUB` commissions a CANopen bus: `scan [--timeout S]
//!   [--probe]` (nodes heard by boot-up/heartbeat, or found by SDO, with
//!   device type and identity), `sdo read NODE INDEX SUB` / `sdo write
//!   NODE INDEX SUB VALUE` (typed by `--eds FILE` or `--type T`, else hex
//!   bytes), `nmt start|stop|preop|reset|reset-comm NODE|all`, `pdo show
//!   NODE [--eds FILE]`, `dump [--count N] [--timeout S] [--eds NODE=FILE]
//!   [--read-mappings NODE] [--sync S]` (traffic decoded as CANopen, PDOs
//!   with their mapped values; `--sync` produces SYNC). Exit 0 done; 1
//!   the device said no (an SDO abort prints `abort 0xCODE: name` on
//!   stderr), nothing found or no answer in time; 2 bad arguments or an
//!   interface that cannot be opened.
//! - `hotcell demo [CONFIG] [--seed N] [--out DIR]` runs the demo phases
//!   on the simulated cell of `CONFIG` (default `config/sim-cell.toml`) on
//!   its injected clock, faster than real time and deterministic from the
//!   seed (default: the config's): today the telecollaboration phase (the
//!   paper's Fig. 12 sphere exploration and the cobot's approach to the
//!   pipe along the virtual tunnel and cone, guided and in free mode).
//!   Writes `DIR/metrics.json`, `DIR/report.md` and its SVG figures (DIR
//!   defaults to `target/hotcell-demo`), prints a summary and the paths;
//!   exits 0, 2 for a bad config, 1 when a phase fails. `--record
//!   FILE.mcap` records the controllers at the HAL boundary;
//!   `hotcell replay FILE.mcap` rebuilds them from the recording (no
//!   simulator), re-runs them against the recorded reads and compares
//!   every command bit for bit (exit 0; 1 and the first divergence; 2 for
//!   a file that does not read) (`replay.rs`).
//!
//! - `hotcell run CONFIG [--name CELL] [--heartbeat-deadline N]
//!   [--rt-priority P] [--lock-memory] [--duration S] [--record FILE.mcap
//!   | --record-dir DIR [--record-keep N]] [--record-compression C]
//!   [--no-record] [--seed N] [--sim-control]` runs the cell daemon
//!   (`run.rs`; `--record` writes an MCAP recording, `--record-dir` one
//!   per run named by the start time, zstd-compressed by default;
//!   `--sim-control` accepts test fault injection). A
//!   config with real backends is opened with its drivers
//!   (`hotcell::cell::real`); a device that does not open refuses the start
//!   (exit 1, the reasons printed), and `--lockstep`/`--sim-control` are
//!   refused on it (exit 2);
//!   `hotcell status [CONFIG] [--name CELL]` prints its loop lateness and
//!   safety state (exit 1 when no daemon answers).
//! - `hotcell control CONFIG teleauto-cut|cobot [--cell NAME] [--seed N]
//!   [--record FILE.mcap] [--wait S]` runs a controller in its own process
//!   against the running daemon (`control.rs`): the demo's teleautonomy
//!   cut (lockstep, `--sim-control`; prints its figures, exit 0 when it
//!   completed) or the cobot controller (`--guidance free|saw-approach`,
//!   until SIGINT/SIGTERM or `--cycles N`, exit 0); exit 1 on the safe
//!   state, a lost or absent daemon (the reason printed), 2 for a bad
//!   config. `--record` writes its HAL tape for `hotcell replay`.
//! - `hotcell measure [CONFIG] [--sensor NAME] [--json] [--out DIR]` runs
//!   one structured-light measurement of the pipe on the simulated cell and
//!   prints its radius, axis point and direction with their σ in the robot
//!   base frame (`--json`: one object); writes `DIR/grid.png`,
//!   `DIR/range.png`, `DIR/range.csv` (`measure.rs`).
//! - `hotcell camera list` lists the V4L2 capture devices with their
//!   formats, sizes and intervals (exit 1 when there are none);
//!   `hotcell camera grab DEVICE OUT.png [--format F --width W --height H]`
//!   writes one frame (exit 1 when the device is missing or fails).
//!
//! A config with real backends (`ptu-flir`, `pelco-d`, `netft`, `v4l2`,
//! `file`, `canopen`, `evdev`) checks, and `devices` lists it with every
//! device not opened (exit 0: it opens nothing). `selftest` opens every
//! device (`hotcell::cell::real`: the drivers with the config's
//! parameters, one network per CAN bus; `sim` devices of the same config
//! from the simulator) and runs the self-test in wall time: exit 1 when a
//! device does not open (its row says which port, address or node, and
//! why) or fails a step, 2 for a bad config.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

mod camera_cli;
mod can_cli;
mod control;
mod run;

use hotcell::measure;

use clap::{Parser, Subcommand};
use hotcell::cell::{self, SimCellHandle};
use hotcell::config::{self, CellConfig};

/// Driver stack and control system for remote-manipulation cells.
#[derive(Debug, Parser)]
#[command(name = "hotcell", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Check a cell config: prints `ok: <cell>: N devices`, or the error and exits 2.
    Check {
        /// The cell config (TOML).
        config: PathBuf,
    },
    /// List the devices of a cell: name, class, backend, health.
    Devices {
        /// The cell config (TOML).
        config: PathBuf,
        /// Match the config's real backends to the CAN interfaces, serial
        /// ports and V4L2 devices present on this machine, saying what is
        /// missing (exit 1 when something is).
        #[arg(long)]
        probe: bool,
    },
    /// Run the cell self-test.
    Selftest {
        /// The cell config (TOML).
        config: PathBuf,
    },
    /// Serve an emulated device driven by the simulator in real time.
    #[command(subcommand)]
    Emulate(Emulated),
    /// CANopen commissioning on a SocketCAN interface or an slcan adapter:
    /// scan, sdo read|write, nmt, pdo show, dump. Exit 0 ok; 1 the device
    /// said no (SDO abort), nothing found or timeout; 2 bad arguments or
    /// the interface could not be opened.
    Can(can_cli::CanArgs),
    /// V4L2 cameras: list them, or grab one frame to an image file.
    #[command(subcommand)]
    Camera(camera_cli::CameraCommand),
    /// Run the cell daemon: fixed-rate loop, iceoryx2 services, safety supervisor.
    Run(run::RunArgs),
    /// Run a controller in this process against a running daemon
    /// (`teleauto-cut`, `cobot`) over iceoryx2.
    Control(control::ControlArgs),
    /// Print the running daemon's loop lateness and safety state.
    Status(run::StatusArgs),
    /// Engage (or with --reset release) the operator console's E-stop of a running cell.
    Estop(run::EStopArgs),
    /// One structured-light measurement of the pipe, in the robot base frame.
    Measure(measure::MeasureArgs),
    /// Run the demo phases on the simulated cell; write metrics.json and report.md.
    Demo {
        /// The cell config (TOML).
        #[arg(default_value = hotcell::demo::DEFAULT_CONFIG)]
        config: PathBuf,
        /// Simulator seed (default: the config's).
        #[arg(long)]
        seed: Option<u64>,
        /// Output directory.
        #[arg(long, default_value = hotcell::demo::DEFAULT_OUT)]
        out: PathBuf,
        /// Record the controllers at the HAL boundary into this MCAP file.
        #[arg(long, value_name = "FILE.mcap")]
        record: Option<PathBuf>,
    },
    /// Re-run the recorded controllers of `demo --record` and compare their commands bit for bit.
    Replay {
        /// The recording.
        file: PathBuf,
    },
}

#[derive(Debug, Subcommand)]
enum Emulated {
    /// A FLIR PTU (ASCII protocol) on a new pty (prints its path) or a serial port.
    PtuFlir {
        /// Serve this serial port instead of a new pseudo-terminal.
        #[arg(long)]
        port: Option<String>,
        /// Baud rate of `--port`.
        #[arg(long, default_value_t = 9600)]
        baud: u32,
    },
    /// A Pelco-D pan/tilt unit on a new pty (prints its path) or a serial port.
    PelcoD {
        /// Serve this serial port instead of a new pseudo-terminal.
        #[arg(long)]
        port: Option<String>,
        /// Baud rate of `--port`.
        #[arg(long, default_value_t = 9600)]
        baud: u32,
        /// The unit's address (frames for other addresses are ignored).
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..))]
        address: u8,
    },
    /// A CANopen CiA 402 drive (its motor a simulated joint) on a SocketCAN
    /// interface or behind an emulated slcan adapter (a new pty without
    /// PORT: prints `pty: <path>`). Runs until SIGINT/SIGTERM (exit 0).
    Cia402(can_cli::EmulateArgs),
    /// A CANopen CiA 401 I/O node (switching a simulated projector), as
    /// `cia402`.
    Cia401(can_cli::EmulateArgs),
    /// An ATI Net F/T (RDT over UDP) on a UDP address.
    Netft {
        /// The address to serve, e.g. 127.0.0.1:49152 (port 0: any free port).
        #[arg(long)]
        bind: std::net::SocketAddr,
    },
}

/// Exit code for a config that does not load or assemble.
const BAD_CONFIG: u8 = 2;

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(u8::try_from(e.exit_code()).unwrap_or(BAD_CONFIG));
        }
    };
    let result = match cli.command {
        Command::Check { config } => check(&config),
        Command::Devices {
            config,
            probe: true,
        } => probe(&config),
        Command::Devices {
            config,
            probe: false,
        } => devices(&config),
        Command::Selftest { config } => selftest(&config),
        Command::Emulate(Emulated::PtuFlir { port, baud }) => emulate::ptu_flir(port, baud),
        Command::Emulate(Emulated::PelcoD {
            port,
            baud,
            address,
        }) => emulate::pelco_d(port, baud, address),
        Command::Emulate(Emulated::Netft { bind }) => emulate::netft(bind),
        Command::Emulate(Emulated::Cia402(a)) => can_cli::emulate(can_cli::Emulated::Cia402, &a),
        Command::Emulate(Emulated::Cia401(a)) => can_cli::emulate(can_cli::Emulated::Cia401, &a),
        Command::Can(a) => Ok(can_cli::run(&a)),
        Command::Camera(c) => camera_cli::run(c),
        Command::Run(a) => run::run(&a),
        Command::Control(a) => control::run(&a),
        Command::Status(a) => run::status(&a),
        Command::Estop(a) => run::estop(&a),
        Command::Demo {
            config,
            seed,
            out,
            record,
        } => demo(config, seed, out, record),
        Command::Replay { file } => replay(&file),
        Command::Measure(a) => measure::run(&a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            let _ = writeln!(std::io::stderr(), "error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Loads and assembles the cell, or reports why not.
fn assemble(path: &Path) -> Result<(CellConfig, SimCellHandle), config::ConfigError> {
    let config = config::load(path)?;
    let cell = cell::build_sim(&config)?;
    Ok((config, cell))
}

fn report_config_error(e: &config::ConfigError) -> ExitCode {
    let _ = writeln!(std::io::stderr(), "error: {e}");
    ExitCode::from(BAD_CONFIG)
}

fn check(path: &Path) -> anyhow::Result<ExitCode> {
    match config::load(path) {
        Ok(config) if config.has_real_backends() => {
            let n = config.devices().len();
            let real = config
                .devices()
                .iter()
                .filter(|d| d.backend.is_real())
                .count();
            // The CAN buses' cyclic load: refused when it cannot fit.
            let mut over = false;
            let mut lines = Vec::new();
            for bus in hotcell::busload::plan(&config) {
                let line = bus.describe();
                if bus.load.load > hotcell::busload::LOAD_ERROR {
                    over = true;
                    lines.push(format!("error: {line}: the cyclic traffic does not fit"));
                } else if bus.load.load > hotcell::busload::LOAD_WARNING {
                    lines.push(format!(
                        "warning: {line}: little room for SDO, EMCY and retransmissions"
                    ));
                } else {
                    lines.push(line);
                }
            }
            if over {
                for l in &lines {
                    eprintln!("{}: {l}", path.display());
                }
                return Ok(ExitCode::from(2));
            }
            writeln!(
                std::io::stdout(),
                "ok: {}: {n} devices ({real} with real backends: checked, not opened)",
                config.name()
            )?;
            for l in &lines {
                writeln!(std::io::stdout(), "{l}")?;
            }
            return Ok(ExitCode::SUCCESS);
        }
        Ok(_) => {}
        Err(e) => return Ok(report_config_error(&e)),
    }
    match assemble(path) {
        Ok((config, cell)) => {
            writeln!(
                std::io::stdout(),
                "ok: {}: {} devices",
                config.name(),
                cell.inventory().len()
            )?;
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => Ok(report_config_error(&e)),
    }
}

fn probe(path: &Path) -> anyhow::Result<ExitCode> {
    let config = match config::load(path) {
        Ok(c) => c,
        Err(e) => return Ok(report_config_error(&e)),
    };
    let (text, all) = hotcell::probe::render(&config, &hotcell::probe::Machine::probe());
    print!("{text}");
    Ok(if all {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn devices(path: &Path) -> anyhow::Result<ExitCode> {
    let config = match config::load(path) {
        Ok(c) => c,
        Err(e) => return Ok(report_config_error(&e)),
    };
    // Only the simulator can be assembled today: a cell with real backends
    // is listed with nothing opened.
    let cell = if config.has_real_backends() {
        None
    } else {
        match cell::build_sim(&config) {
            Ok(c) => Some(c),
            Err(e) => return Ok(report_config_error(&e)),
        }
    };
    let inventory = cell::Inventory::from_config(&config);
    let mut rows = vec![[
        "NAME".to_owned(),
        "CLASS".to_owned(),
        "BACKEND".to_owned(),
        "HEALTH".to_owned(),
    ]];
    let mut all_usable = true;
    for (class, entry) in inventory.iter() {
        let health = match cell.as_ref().map(|c| c.health(class, &entry.name)) {
            None => cell::health_note(entry.backend).to_owned(),
            Some(Ok(h)) => {
                all_usable &= h.is_usable();
                h.to_string()
            }
            Some(Err(e)) => {
                all_usable = false;
                format!("unavailable ({e})")
            }
        };
        rows.push([
            entry.name.clone(),
            class.to_string(),
            entry.backend.to_string(),
            health,
        ]);
    }
    let mut widths = [0usize; 3];
    for row in &rows {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let mut out = std::io::stdout().lock();
    writeln!(out, "{}: {} devices", config.name(), rows.len() - 1)?;
    for [name, class, backend, health] in &rows {
        writeln!(
            out,
            "{name:<w0$}  {class:<w1$}  {backend:<w2$}  {health}",
            w0 = widths[0],
            w1 = widths[1],
            w2 = widths[2]
        )?;
    }
    Ok(if all_usable {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

// The lead wires the self-test here.
fn selftest(path: &Path) -> anyhow::Result<ExitCode> {
    let config = match config::load(path) {
        Ok(c) => c,
        Err(e) => return Ok(report_config_error(&e)),
    };
    if config.has_real_backends() {
        return selftest_real(&config);
    }
    let cell = match cell::build_sim(&config) {
        Ok(c) => c,
        Err(e) => return Ok(report_config_error(&e)),
    };
    let started = std::time::Instant::now();
    let reports = hotcell::selftest::run_sim_with(&config, &cell);
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "{}: self-test of {} devices",
        config.name(),
        reports.len()
    )?;
    write!(out, "{}", hotcell::selftest::render(&reports))?;
    writeln!(
        out,
        "simulated {:.2} s in {:.2} s wall time",
        cell.sim().now().as_secs_f64(),
        started.elapsed().as_secs_f64()
    )?;
    Ok(if reports.iter().all(|r| r.passed()) {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// `hotcell selftest` on a cell with real backends: opens every device
/// (`hotcell::cell::real::open`), then runs the self-test in wall time.
fn selftest_real(config: &CellConfig) -> anyhow::Result<ExitCode> {
    let started = std::time::Instant::now();
    let mut cell = match cell::real::open(config) {
        Ok(c) => c,
        Err(e) => return Ok(report_config_error(&e)),
    };
    let opened = started.elapsed();
    let reports = hotcell::selftest::run_real(&mut cell);
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "{}: self-test of {} devices ({} real, {} CAN buses, opened in {:.2} s)",
        config.name(),
        reports.len(),
        config
            .devices()
            .iter()
            .filter(|d| d.backend.is_real())
            .count(),
        cell.buses().len(),
        opened.as_secs_f64()
    )?;
    write!(out, "{}", hotcell::selftest::render(&reports))?;
    writeln!(
        out,
        "ran {:.2} s wall time",
        started.elapsed().as_secs_f64()
    )?;
    Ok(if reports.iter().all(|r| r.passed()) {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn demo(
    config: PathBuf,
    seed: Option<u64>,
    out: PathBuf,
    record: Option<PathBuf>,
) -> anyhow::Result<ExitCode> {
    let started = std::time::Instant::now();
    let options = hotcell::demo::DemoOptions {
        config,
        seed,
        out,
        record,
    };
    let outcome = match hotcell::demo::run(&options) {
        Ok(o) => o,
        Err(hotcell::demo::DemoError::Config(e)) => return Ok(report_config_error(&e)),
        Err(e) => return Err(e.into()),
    };
    let mut o = std::io::stdout().lock();
    for line in &outcome.summary {
        writeln!(o, "{line}")?;
    }
    writeln!(
        o,
        "simulated {:.1} s in {:.1} s wall time",
        outcome.simulated_seconds,
        started.elapsed().as_secs_f64()
    )?;
    writeln!(o, "metrics: {}", outcome.metrics_path.display())?;
    writeln!(o, "timing: {}", outcome.timing_path.display())?;
    writeln!(o, "report: {}", outcome.report_path.display())?;
    for p in &outcome.figure_paths {
        writeln!(o, "figure: {}", p.display())?;
    }
    if let Some((p, s)) = &outcome.recording {
        writeln!(
            o,
            "recording: {} ({} runs, {} ticks, {} calls)",
            p.display(),
            s.runs,
            s.ticks,
            s.calls
        )?;
    }
    Ok(ExitCode::SUCCESS)
}

/// `hotcell replay FILE`: exit 0 when every command reproduced, 1 on a
/// divergence, 2 when the file does not read or rebuild.
fn replay(file: &Path) -> anyhow::Result<ExitCode> {
    use hotcell::replay::{ReplayOutcome, RunSummary};
    let started = std::time::Instant::now();
    let outcome = match hotcell::replay::replay_file(file) {
        Ok(o) => o,
        Err(e) => {
            let _ = writeln!(std::io::stderr(), "error: {}: {e}", file.display());
            return Ok(ExitCode::from(2));
        }
    };
    let mut o = std::io::stdout().lock();
    let show = |o: &mut std::io::StdoutLock<'_>, runs: &[RunSummary]| -> std::io::Result<()> {
        for r in runs {
            writeln!(
                o,
                "{}: {}: {} ticks, {} commands identical",
                r.run, r.kind, r.ticks, r.commands
            )?;
        }
        Ok(())
    };
    match outcome {
        ReplayOutcome::Same(runs) => {
            show(&mut o, &runs)?;
            writeln!(
                o,
                "replay: {} runs, {} ticks, {} commands reproduced bit for bit in {:.2} s",
                runs.len(),
                runs.iter().map(|r| r.ticks).sum::<usize>(),
                runs.iter().map(|r| r.commands).sum::<u64>(),
                started.elapsed().as_secs_f64()
            )?;
            Ok(ExitCode::SUCCESS)
        }
        ReplayOutcome::Diverged { before, divergence } => {
            show(&mut o, &before)?;
            writeln!(o, "divergence: {divergence}")?;
            Ok(ExitCode::FAILURE)
        }
    }
}

/// The `emulate` commands: emulated devices on real wires, driven by a
/// standalone simulated cell paced in real time.
mod emulate {
    use core::time::Duration;
    use std::io::Write as _;
    use std::process::ExitCode;
    use std::sync::atomic::AtomicBool;
    use std::time::Instant;

    use anyhow::Context as _;
    use hotcell_hal::Bounds;
    use hotcell_hal::pantilt::{PanTiltLimits, PanTiltPair};
    use hotcell_sim::emulate::netft::{NetFtEmulator, NetFtEmulatorConfig};
    use hotcell_sim::emulate::pelco::{PelcoEmulator, PelcoEmulatorConfig};
    use hotcell_sim::emulate::ptu_flir::{FlirPtuEmulator, FlirPtuEmulatorConfig};
    use hotcell_sim::{ForceMount, Mount, SimCell, SimForceParams, SimPanTiltParams};
    use nalgebra::Isometry3;

    /// The pacer's period.
    const TICK: Duration = Duration::from_millis(1);

    /// Steps `cell` with the wall time elapsed, every [`TICK`], forever.
    fn pace(mut step: impl FnMut(Duration) -> anyhow::Result<()>) -> anyhow::Result<ExitCode> {
        let start = Instant::now();
        let mut done = Duration::ZERO;
        loop {
            std::thread::sleep(TICK);
            let now = start.elapsed();
            step(now.saturating_sub(done))?;
            done = now;
        }
    }

    /// `hotcell emulate ptu-flir`.
    pub(super) fn ptu_flir(port: Option<String>, baud: u32) -> anyhow::Result<ExitCode> {
        // A PTU-D46-like unit: ±159° pan, 31° up / 47° down.
        let limits = PanTiltLimits {
            pan: Bounds::try_new(-2.775, 2.775)?,
            tilt: Bounds::try_new(-0.82, 0.54)?,
            max_speed: PanTiltPair::new(1.0, 1.0),
            max_acceleration: PanTiltPair::new(4.0, 4.0),
        };
        let cell = SimCell::builder(0)
            .pan_tilt(
                "ptu",
                Mount::World(Isometry3::identity()),
                limits,
                SimPanTiltParams::default(),
                PanTiltPair::default(),
            )
            .build()?;
        // The pacer moves time; `A` and `R` wait for it in real time.
        let emu = FlirPtuEmulator::new(
            cell.pan_tilt("ptu")?,
            std::thread::sleep,
            FlirPtuEmulatorConfig::default(),
        )?;
        let pacer = cell.clone();
        std::thread::Builder::new()
            .name("pacer".into())
            .spawn(move || {
                pace(|dt| {
                    pacer.step(dt);
                    Ok(())
                })
            })?;
        match port {
            Some(path) => {
                let mut p = serialport::new(&path, baud)
                    .timeout(Duration::from_millis(50))
                    .open_native()
                    .with_context(|| format!("opening {path}"))?;
                writeln!(std::io::stdout(), "ptu-flir: serving {path} at {baud} baud")?;
                let mut emu = emu;
                emu.serve(&mut p, &AtomicBool::new(false))?;
            }
            None => {
                let (slave, mut handle) = emu.spawn_on_pty()?;
                let path = serialport::SerialPort::name(&slave)
                    .context("the pseudo-terminal has no path")?;
                writeln!(std::io::stdout(), "pty: {path}")?;
                // Keep the slave end open: the emulator's end reads EIO
                // while no process has it open.
                while handle.is_running() {
                    std::thread::sleep(Duration::from_millis(50));
                }
                drop(slave);
                handle.disconnect()?;
            }
        }
        Ok(ExitCode::SUCCESS)
    }

    /// `hotcell emulate pelco-d`.
    pub(super) fn pelco_d(
        port: Option<String>,
        baud: u32,
        address: u8,
    ) -> anyhow::Result<ExitCode> {
        // A positioner with ±170° pan and 90° down / 30° up, at a hundredth
        // of a degree (the wire's resolution).
        let limits = PanTiltLimits {
            pan: Bounds::try_new(-2.967, 2.967)?,
            tilt: Bounds::try_new(-0.524, 1.571)?,
            max_speed: PanTiltPair::new(1.0, 1.0),
            max_acceleration: PanTiltPair::new(4.0, 4.0),
        };
        let params = SimPanTiltParams {
            resolution: hotcell_drivers::pelco::RAD_PER_POSITION,
            ..SimPanTiltParams::default()
        };
        let cell = SimCell::builder(0)
            .pan_tilt(
                "pelco",
                Mount::World(Isometry3::identity()),
                limits,
                params,
                PanTiltPair::default(),
            )
            .build()?;
        // The pacer moves time; no Pelco-D command waits for it.
        let emu = PelcoEmulator::new(
            cell.pan_tilt("pelco")?,
            |_| {},
            PelcoEmulatorConfig {
                address,
                ..PelcoEmulatorConfig::default()
            },
        )?;
        let pacer = cell.clone();
        std::thread::Builder::new()
            .name("pacer".into())
            .spawn(move || {
                pace(|dt| {
                    pacer.step(dt);
                    Ok(())
                })
            })?;
        match port {
            Some(path) => {
                let mut p = serialport::new(&path, baud)
                    .timeout(Duration::from_millis(50))
                    .open_native()
                    .with_context(|| format!("opening {path}"))?;
                writeln!(
                    std::io::stdout(),
                    "pelco-d: serving {path} at {baud} baud, address {address}"
                )?;
                let mut emu = emu;
                emu.serve(&mut p, &AtomicBool::new(false))?;
            }
            None => {
                let (slave, mut handle) = emu.spawn_on_pty()?;
                let path = serialport::SerialPort::name(&slave)
                    .context("the pseudo-terminal has no path")?;
                writeln!(std::io::stdout(), "pty: {path}")?;
                // Keep the slave end open (see `ptu_flir`).
                while handle.is_running() {
                    std::thread::sleep(Duration::from_millis(50));
                }
                drop(slave);
                handle.disconnect()?;
            }
        }
        Ok(ExitCode::SUCCESS)
    }

    /// `hotcell emulate netft`.
    pub(super) fn netft(bind: std::net::SocketAddr) -> anyhow::Result<ExitCode> {
        let cell = SimCell::builder(0)
            .force_sensor("netft", ForceMount::Unloaded, SimForceParams::default())
            .build()?;
        let stepper = cell.clone();
        let emu = NetFtEmulator::new(
            cell.force_sensor("netft")?,
            move |dt| stepper.step(dt),
            NetFtEmulatorConfig::default(),
            bind,
        )
        .with_context(|| format!("binding {bind}"))?;
        let handle = emu.spawn()?;
        writeln!(std::io::stdout(), "netft: {}", handle.local_addr())?;
        pace(|dt| {
            handle.advance(dt)?;
            Ok(())
        })
    }
}
