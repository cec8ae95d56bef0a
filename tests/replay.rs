//! `hotcell demo --record` then `hotcell replay` (issue 8, done-when 4):
//! all eight of the demo's controller runs (teleautonomy cuts, the cobot
//! free and guided by the sphere or the saw's tunnel and cones, and the
//! cobot teleoperating the arm), rebuilt from the recording alone,
//! reproduce every command bit for bit; a recording with one command bit
//! (also in a guided run), one sample bit or the guidance changed reports
//! the divergence (exit 1); a truncated or
//! corrupt file is an error (exit 2), not a panic.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use hotcell_runtime::replay::{Op, RecordedTape, Tape};

fn hotcell(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_hotcell"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("hotcell runs")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn replay(file: &Path) -> Output {
    hotcell(&["replay", file.to_str().unwrap()])
}

/// The tape at `from` with `edit` applied, written to `to`.
fn edited(from: &Path, to: &Path, edit: impl FnOnce(&mut RecordedTape)) {
    let mut tape = RecordedTape::read(from).unwrap();
    edit(&mut tape);
    let out = Tape::create(to).unwrap();
    tape.record(&out).unwrap();
    out.finish().unwrap();
}

/// The `n`th call of `op` on `device` of `run`.
fn nth_call<'a>(
    tape: &'a mut RecordedTape,
    run: &str,
    device: &str,
    op: Op,
    n: usize,
) -> &'a mut hotcell_runtime::replay::Call {
    let r = tape.runs.iter_mut().find(|r| r.name == run).unwrap();
    r.devices
        .get_mut(device)
        .unwrap()
        .iter_mut()
        .filter(|c| c.op == op)
        .nth(n)
        .unwrap()
}

#[test]
fn a_recorded_demo_replays_bit_for_bit_and_tampering_diverges() {
    let dir: PathBuf =
        std::env::temp_dir().join(format!("hotcell-replay-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("demo.mcap");
    let o = hotcell(&[
        "demo",
        "--out",
        dir.join("out").to_str().unwrap(),
        "--seed",
        "1",
        "--record",
        file.to_str().unwrap(),
    ]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("recording: "), "{t}");
    // Recording changes nothing the demo measures.
    let o = hotcell(&[
        "demo",
        "--out",
        dir.join("plain").to_str().unwrap(),
        "--seed",
        "1",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let metrics = |d: &str| std::fs::read(dir.join(d).join("metrics.json")).unwrap();
    assert!(
        metrics("out") == metrics("plain"),
        "metrics.json differs with --record"
    );

    // Every run reproduces; every one of the demo's eight controller runs
    // was recorded and every command it recorded was compared.
    let o = replay(&file);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(0), "{t}");
    let tape = RecordedTape::read(&file).unwrap();
    let runs = [
        ("telecollaboration.sphere", "cobot"),
        ("telecollaboration.approach-guided", "cobot"),
        ("telecollaboration.approach-free", "cobot"),
        ("telecollaboration.arm-teleop-guided", "teleop"),
        ("telecollaboration.arm-teleop-free", "teleop"),
        ("teleautonomy.manual", "teleauto"),
        ("teleautonomy.auto", "teleauto"),
        ("teleautonomy.faults", "teleauto"),
    ];
    assert_eq!(tape.runs.len(), runs.len(), "{t}");
    for (run, kind) in runs {
        let prefix = format!("{run}: {kind}: ");
        let line = t
            .lines()
            .find(|l| l.starts_with(&prefix))
            .unwrap_or_else(|| panic!("{run} missing: {t}"));
        let compared: usize = line
            .split(", ")
            .nth(1)
            .and_then(|p| p.split_once(" commands identical"))
            .and_then(|(n, _)| n.parse().ok())
            .unwrap_or_else(|| panic!("no command count in {line}"));
        let recorded = tape
            .runs
            .iter()
            .find(|r| r.name == run)
            .unwrap_or_else(|| panic!("{run} not on the tape"))
            .commands();
        assert!(recorded > 0, "{line}");
        assert_eq!(compared, recorded, "{line}");
    }
    let summary = t.lines().find(|l| l.starts_with("replay: ")).unwrap();
    let commands: u64 = summary
        .split(", ")
        .find_map(|p| p.split_once(" commands reproduced"))
        .and_then(|(n, _)| n.parse().ok())
        .unwrap_or_else(|| panic!("no command count in {summary}"));
    // Every recorded command was compared (a replay that skipped one
    // diverges with "not made").
    let recorded: usize = tape.runs.iter().map(|r| r.commands()).sum();
    assert!(commands > 10_000, "{summary}");
    assert_eq!(commands, recorded as u64, "{summary}");

    // A guided run: one wheel command bit flipped in the guided approach,
    // and one arm command bit in the guided teleoperation.
    for (run, device, op, n) in [
        (
            "telecollaboration.approach-guided",
            "wheel3",
            Op::WheelCommandAngle,
            2500,
        ),
        (
            "telecollaboration.arm-teleop-guided",
            "arm",
            Op::ArmCommandVelocities,
            2500,
        ),
    ] {
        let flipped = dir.join("guided-bit.mcap");
        let mut tick = 0;
        edited(&file, &flipped, |t| {
            let c = nth_call(t, run, device, op, n);
            c.words[0] ^= 1;
            tick = c.tick;
        });
        let o = replay(&flipped);
        let t = text(&o);
        assert_eq!(o.status.code(), Some(1), "{t}");
        let want = format!("divergence: run {run}, tick {tick}, {device}: {op}[0]");
        assert!(t.contains(&want), "{want} not in {t}");
    }
    // The guidance is rebuilt from the tape: a sphere 1 mm larger is
    // another controller, which diverges.
    let bigger = dir.join("guidance.mcap");
    edited(&file, &bigger, |t| {
        let r = t
            .runs
            .iter_mut()
            .find(|r| r.name == "telecollaboration.sphere")
            .unwrap();
        let s = r.params.get_mut("guidance.sphere").unwrap();
        let mut v: Vec<f64> = s.split(',').map(|x| x.parse().unwrap()).collect();
        v[3] += 1e-3;
        let v: Vec<String> = v.iter().map(|x| format!("{x:?}")).collect();
        *s = v.join(",");
    });
    let o = replay(&bigger);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(
        t.contains("divergence: run telecollaboration.sphere, tick "),
        "{t}"
    );

    // One command bit flipped: the replay names run, tick, device, values.
    let flipped = dir.join("command-bit.mcap");
    let mut tick = 0;
    edited(&file, &flipped, |t| {
        let c = nth_call(
            t,
            "teleautonomy.auto",
            "arm",
            Op::ArmCommandVelocities,
            5000,
        );
        c.words[2] ^= 1;
        tick = c.tick;
    });
    let o = replay(&flipped);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    let want =
        format!("divergence: run teleautonomy.auto, tick {tick}, arm: command_velocities[2]");
    assert!(t.contains(&want), "{want} not in {t}");
    assert!(t.contains("recorded") && t.contains("replayed"), "{t}");
    // The runs before it reproduced.
    assert!(t.contains("teleautonomy.manual: teleauto:"), "{t}");

    // One sample changed (the wrist force along z to 1 MN, a jam): the
    // controller's commands differ, at that tick or after.
    let sample = dir.join("sample.mcap");
    let mut at = 0;
    edited(&file, &sample, |t| {
        let c = nth_call(t, "teleautonomy.auto", "wrist-ft", Op::ForceRead, 8000);
        c.words[4] = 1.0e6f64.to_bits();
        at = c.tick;
    });
    let o = replay(&sample);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    let line = t.lines().find(|l| l.starts_with("divergence: ")).unwrap();
    let tick: u64 = line
        .split("tick ")
        .nth(1)
        .and_then(|s| s.split(',').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no tick in {line}"));
    assert!(
        line.contains("run teleautonomy.auto") && tick >= at,
        "{line} (sample at {at})"
    );

    // Truncated and corrupt files: an error naming the file, exit 2.
    let bytes = std::fs::read(&file).unwrap();
    let cut = dir.join("truncated.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"\x89MCAP0\r\nnot really").unwrap();
    for f in [&cut, &junk, &dir.join("missing.mcap")] {
        let o = replay(f);
        let t = text(&o);
        assert_eq!(o.status.code(), Some(2), "{t}");
        assert!(t.contains("error: ") && !t.contains("panicked"), "{t}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
