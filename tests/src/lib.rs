#![doc = include_str!("../README.md")]

use std::path::PathBuf;

pub mod calibration;

/// The path of a file in the repository's `config/` directory.
#[must_use]
pub fn config_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("config")
        .join(name)
}

/// Asserts the cobot's slip heuristic on one successful tick of a run (no
/// commanded wheel lateral force above the limit, see
/// `hotcell_controllers::cobot::steering::SlipReport`), recording it in the
/// run's tally.
///
/// # Panics
/// When the tick's commanded ratio exceeds 1 or the tick has no slip report.
pub fn check_slip(
    tally: &mut hotcell::telecollab::SlipTally,
    report: &hotcell_controllers::cobot::TickReport,
) {
    tally.record(report);
    if let Err(e) = tally.check() {
        panic!("{e}: {tally:?}");
    }
}

/// Prints a run's slip figures against `controller`'s configured limit.
pub fn print_slip(
    tally: &hotcell::telecollab::SlipTally,
    controller: &hotcell_controllers::cobot::CobotController,
) {
    println!(
        "slip: {} ticks, commanded wheel lateral force ≤ {:.4} of the {} N limit \
         (locked-wheel ratio ≤ {:.4}, {} forced ticks)",
        tally.ticks,
        tally.max_commanded_ratio(),
        controller
            .solver()
            .config()
            .slip
            .map_or(f64::NAN, |l| l.max_lateral_force),
        tally.max_locked_force_ratio,
        tally.forced_ticks
    );
}
