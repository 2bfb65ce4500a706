//! Flights against a real autopilot's SITL (`rendezvous sitl --ardupilot DIR` or `--px4 DIR`),
//! flown as a user would run them, shared by `tests/it/ardupilot.rs` and `tests/it/px4.rs`.
//!
//! Each flight starts the vehicles as child processes (each its own SITL instance), the
//! drone on the ground: the drone daemon takes off itself (`--allow-arm`), flies the MPC and
//! lands on the boat. The flights run in parallel, a few at a time.
//!
//! Each landing case asserts what `rendezvous review` says of the flight folder
//! (`landed_safely`) and, from the summary scored on the simulator's truth: deck contact
//! within the touchdown limit, touchdown within the landing radius, no entry into the unsafe
//! region beyond 0.05 m, the stream at the autopilot 20 ± 1 Hz with no gap over 100 ms, the
//! drone disarmed at the end (in one of the modes the autopilot ends a landing in), and the
//! take-off level and done before the MPC flew.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

/// One flight: its name, the `rendezvous sitl` arguments, what must hold.
pub struct Case {
    pub name: &'static str,
    pub args: &'static [&'static str],
    pub expect: Expect,
}

#[derive(Clone, Copy, PartialEq)]
pub enum Expect {
    /// A fault row of the real-firmware campaign: the case's `--scenario` flown by
    /// `rendezvous bench faults <flag> DIR --dir <a folder with it alone>` with the case's
    /// `--algorithm`; the row is not unsafe and ends in one of its scenario's
    /// `faults.expect` outcomes (the bench scores it; `crates/bench/src/real_faults.rs`).
    FaultRow,
    /// Landed within the constraints, disarmed at the end in one of these modes.
    LandedSafely {
        final_modes: &'static [&'static str],
    },
    /// The pilot took over: released, the drone in this mode, still armed (flying).
    Released { mode: &'static str },
    /// The drone daemon was killed `kills` times: with one kill and no restart, the
    /// autopilot's own timeout levelled the drone; with two, the third daemon handed over
    /// (exit cause `crash_loop`). Either way it holds its height in this mode, armed, at
    /// least this high, without having touched down.
    HeldAfterKill {
        mode: &'static str,
        min_height_m: f64,
        kills: u64,
    },
    /// Landed safely on ArduPilot's ship (`--boat ship`), ending in one of these modes,
    /// disarmed; then carried by ArduPilot's physics for at least `carried_s` within the
    /// landing radius of the ship's centre (`carried_by_ship_s`, `distance_to_ship_m`), the
    /// boat daemon having commanded nothing.
    CarriedByShip {
        final_modes: &'static [&'static str],
        carried_s: f64,
    },
}

/// Which real autopilot, how the tests find it.
pub struct Autopilot {
    /// `sitl` flag that names the folder (`--ardupilot`, `--px4`).
    pub flag: &'static str,
    /// Environment variable that names the folder.
    pub env: &'static str,
    /// A file the folder must hold.
    pub binary: &'static str,
    /// Flights at once.
    pub parallel: usize,
    /// Seconds between the starts in a batch (the vehicles' first seconds are their busiest).
    pub stagger_ms: u64,
    /// Flights a failing case gets again before it fails (its sensors are simulated with
    /// noise: a second flight is a new draw). A pass on a later flight says so, with the
    /// first flight's failure, in the test's output.
    pub retries: usize,
}

/// Flies `cases` (those whose name contains `${env}_CASES`, if set) against the autopilot in
/// the folder `${env}` names, and fails with every failing case's account. Without `${env}`
/// it prints one line saying the flights were not run, and why.
pub fn fly_all(autopilot: &Autopilot, cases: &'static [Case]) {
    let Some(dir) = std::env::var_os(autopilot.env).map(PathBuf::from) else {
        // Written to the terminal directly: the test harness captures print! of a passing
        // test, and a skipped flight must not pass silently.
        use std::io::Write;
        let _ = writeln!(
            std::io::stderr(),
            "real {} flights: NOT RUN: {} is not set (point it at a folder like ../shared/{}/ holding {})",
            &autopilot.flag[2..],
            autopilot.env,
            &autopilot.flag[2..],
            autopilot.binary,
        );
        return;
    };
    assert!(
        dir.join(autopilot.binary).is_file(),
        "{}={} has no {}",
        autopilot.env,
        dir.display(),
        autopilot.binary
    );
    let only = std::env::var(format!("{}_CASES", autopilot.env)).ok();
    let cases: Vec<&'static Case> = cases
        .iter()
        .filter(|c| only.as_deref().is_none_or(|o| c.name.contains(o)))
        .collect();
    // One folder per call: two tests of one autopilot (the ship's cases fly apart) must not
    // remove each other's flights.
    static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let logs = std::env::temp_dir().join(format!(
        "rendezvous-{}-tests-{}-{call}",
        &autopilot.flag[2..],
        std::process::id()
    ));
    std::fs::create_dir_all(&logs).unwrap();
    let started = std::time::Instant::now();
    let mut failures = Vec::new();
    for batch in cases.chunks(autopilot.parallel) {
        let handles: Vec<_> = batch
            .iter()
            .enumerate()
            .map(|(i, case)| {
                let (dir, logs) = (
                    dir.clone(),
                    logs.join(case.name.replace([' ', ',', '/', '.', '%', ':'], "_")),
                );
                std::thread::sleep(std::time::Duration::from_millis(
                    autopilot.stagger_ms * i as u64,
                ));
                let case: &'static Case = case;
                let (flag, retries) = (autopilot.flag, autopilot.retries);
                std::thread::spawn(move || {
                    let mut failed = Vec::new();
                    for attempt in 0..=retries {
                        match fly(flag, &dir, &logs.join(format!("flight-{attempt}")), case) {
                            Ok(line) if failed.is_empty() => return Ok(line),
                            Ok(line) => {
                                return Ok(format!(
                                    "{line} (flight {} of {}; before: {})",
                                    attempt + 1,
                                    retries + 1,
                                    failed.join(" | ")
                                ));
                            }
                            Err(why) => failed.push(why),
                        }
                    }
                    Err(failed.join(" | "))
                })
            })
            .collect();
        for (case, h) in batch.iter().zip(handles) {
            match h.join() {
                Ok(Ok(line)) => println!("ok   {}: {line}", case.name),
                Ok(Err(why)) => {
                    println!("FAIL {}: {why}", case.name);
                    failures.push(format!("{}: {why}", case.name));
                }
                Err(_) => failures.push(format!("{}: the flight thread panicked", case.name)),
            }
        }
    }
    println!(
        "{} real {} flights in {:.0} s",
        cases.len(),
        &autopilot.flag[2..],
        started.elapsed().as_secs_f64()
    );
    assert!(
        failures.is_empty(),
        "{} of {} failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
    let _ = std::fs::remove_dir_all(&logs);
}

/// Flies one case; a one-line account, or why it failed.
fn fly(flag: &str, dir: &Path, logs: &Path, case: &Case) -> Result<String, String> {
    std::fs::create_dir_all(logs).map_err(|e| e.to_string())?;
    if case.expect == Expect::FaultRow {
        return fault_row(flag, dir, logs, case);
    }
    let out = Command::new(env!("CARGO_BIN_EXE_rendezvous"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .arg("sitl")
        .arg(flag)
        .arg(dir)
        .args(case.args)
        .arg("--log-dir")
        .arg(logs)
        .arg("--json")
        .output()
        .map_err(|e| format!("cannot run rendezvous: {e}"))?;
    let stderr_tail = || {
        let e = String::from_utf8_lossy(&out.stderr);
        e.lines()
            .rev()
            .take(8)
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect::<Vec<_>>()
            .join("\n")
    };
    let s: Value = serde_json::from_slice(&out.stdout).map_err(|e| {
        format!(
            "no JSON summary ({e}); exit {:?}; stderr:\n{}",
            out.status.code(),
            stderr_tail()
        )
    })?;
    let f = |k: &str| s[k].as_f64();
    let real = &s["real_autopilot"];
    let mode = real["final_mode"].as_str().unwrap_or("-").to_string();
    let armed = real["final_armed"].as_bool().unwrap_or(true);
    let line = format!(
        "landing {:?} s, contact {:?} m/s, touchdown {:?} m/s at {:?} m, violation {:?} m, stream {:.2} Hz gap {:.1} ms, take-off {:?} s, final {mode} armed={armed}, phase {}",
        f("landing_time_s").map(|v| (v * 100.0).round() / 100.0),
        f("contact_speed_mps").map(|v| (v * 1000.0).round() / 1000.0),
        f("touchdown_speed_mps").map(|v| (v * 1000.0).round() / 1000.0),
        f("touchdown_distance_m").map(|v| (v * 1000.0).round() / 1000.0),
        f("max_safety_violation_m").map(|v| (v * 1000.0).round() / 1000.0),
        f("setpoint_rate_hz").unwrap_or(0.0),
        f("max_setpoint_gap_ms").unwrap_or(0.0),
        real["takeoff_s"]
            .as_f64()
            .map(|v| (v * 100.0).round() / 100.0),
        s["final_phase"],
    );
    let line = match (f("carried_by_ship_s"), f("distance_to_ship_m")) {
        (Some(c), Some(d)) => format!("{line}, carried by the ship {c:.1} s within {d:.2} m"),
        _ => line,
    };
    let mut problems = Vec::new();
    // A killed daemon's stream stops until its restart (0.5 s) and the new daemon's first
    // setpoint; with no restart, what flies after the kill is the autopilot's own hold, not
    // the daemon's command, so the cone is not the daemon's to keep.
    let killed = real["daemon_kills"].as_u64().unwrap_or(0) > 0;
    let held = matches!(case.expect, Expect::HeldAfterKill { .. });
    let violation = f("max_safety_violation_m").unwrap_or(f64::INFINITY);
    if violation > 0.05 && !held {
        problems.push(format!("unsafe entry {violation:.3} m"));
    }
    let rate = f("setpoint_rate_hz").unwrap_or(0.0);
    if (rate - 20.0).abs() > 1.0 && !killed {
        problems.push(format!("stream {rate:.2} Hz"));
    }
    let gap = f("max_setpoint_gap_ms").unwrap_or(f64::INFINITY);
    let gap_limit = if killed { 1500.0 } else { 100.0 };
    if gap > gap_limit {
        problems.push(format!("gap {gap:.1} ms (limit {gap_limit} ms)"));
    }
    if real["takeoff_s"].as_f64().is_none() {
        problems.push("no take-off seen in the truth".into());
    }
    // The operator sees the daemon: ArduPilot and PX4 both route the companion's STATUSTEXT
    // on to their ground-station link, which is the truth link here.
    let seen = real["statustext"].as_array().is_some_and(|texts| {
        texts
            .iter()
            .any(|t| t["text"].as_str() == Some("RDV phase active"))
    });
    if !seen {
        problems.push(format!(
            "the ground station ({flag}) never saw the daemon's \"RDV phase active\""
        ));
    }
    // A boat autopilot the boat daemon drove (ArduRover) is left in HOLD, shown by its own
    // HEARTBEAT.
    let boat = &s["boat"];
    if boat["targets_sent"].as_u64().unwrap_or(0) > 0 {
        let exit = &boat["exit"];
        if exit["mode_requested"] != "HOLD" || exit["outcome"] != "confirmed" {
            problems.push(format!("the boat autopilot was not left in HOLD: {exit}"));
        }
    }
    expected(case.expect, &s, &mut problems)?;
    if problems.is_empty() {
        Ok(line)
    } else {
        Err(format!("{}; {line}", problems.join("; ")))
    }
}

/// What the case expects of the flight's summary `s`, pushed onto `problems`; an error when
/// the flight's review cannot be run.
fn expected(expect: Expect, s: &Value, problems: &mut Vec<String>) -> Result<(), String> {
    let f = |k: &str| s[k].as_f64();
    let real = &s["real_autopilot"];
    let mode = real["final_mode"].as_str().unwrap_or("-").to_string();
    let armed = real["final_armed"].as_bool().unwrap_or(true);
    match expect {
        Expect::FaultRow => unreachable!("fault rows are flown by `fault_row`"),
        Expect::CarriedByShip {
            final_modes,
            carried_s,
        } => {
            expected(Expect::LandedSafely { final_modes }, s, problems)?;
            let carried = f("carried_by_ship_s").unwrap_or(0.0);
            let off = f("distance_to_ship_m").unwrap_or(f64::INFINITY);
            if carried < carried_s || off > 1.0 {
                problems.push(format!(
                    "carried by the ship {carried:.1} s (at least {carried_s} s), at most {off:.2} m from its centre (dl 1 m)"
                ));
            }
            let boat = &s["boat"];
            if boat["targets_sent"].as_u64() != Some(0)
                || boat["vessel_reports"].as_u64().unwrap_or(0) < 25
            {
                problems.push(format!(
                    "the boat daemon sent {} targets and took {} ship reports",
                    boat["targets_sent"], boat["vessel_reports"]
                ));
            }
        }
        Expect::LandedSafely { final_modes } => {
            if s["landed"] != Value::Bool(true) {
                problems.push("did not land on the deck".into());
            }
            let contact = f("contact_speed_mps").unwrap_or(f64::NEG_INFINITY);
            if contact < -0.3 {
                problems.push(format!("deck contact at {contact:.3} m/s (limit -0.3)"));
            }
            let d = f("touchdown_distance_m").unwrap_or(f64::INFINITY);
            if d > 1.0 {
                problems.push(format!("touchdown {d:.2} m from the deck centre"));
            }
            if !final_modes.contains(&mode.as_str()) || armed {
                problems.push(format!(
                    "drone ends in {mode}, armed={armed} (expected {final_modes:?}, disarmed)"
                ));
            }
            let flight = s["flight_dir"].as_str().ok_or("no flight folder")?;
            let review = Command::new(env!("CARGO_BIN_EXE_rendezvous"))
                .args(["review", flight, "--json"])
                .output()
                .map_err(|e| format!("cannot run review: {e}"))?;
            let r: Value = serde_json::from_slice(&review.stdout)
                .map_err(|e| format!("review printed no JSON: {e}"))?;
            if r["verdict"] != "landed_safely" {
                problems.push(format!(
                    "review verdict {} ({})",
                    r["verdict"], r["problems"]
                ));
            }
        }
        Expect::Released { mode: expected } => {
            if let Some(td) = f("touchdown_speed_mps") {
                problems.push(format!(
                    "the drone came down in {expected} ({td:.2} m/s): the pilot's hold did not hold"
                ));
            }
            if s["final_phase"] != "released" {
                problems.push(format!(
                    "final phase {} (expected released)",
                    s["final_phase"]
                ));
            }
            if mode != expected || !armed {
                problems.push(format!(
                    "drone ends in {mode}, armed={armed} (expected {expected}, armed)"
                ));
            }
        }
        Expect::HeldAfterKill {
            mode: expected,
            min_height_m,
            kills,
        } => {
            if let Some(td) = f("touchdown_speed_mps") {
                problems.push(format!("the drone came down after the kill ({td:.2} m/s)"));
            }
            if s["real_autopilot"]["daemon_kills"].as_u64() != Some(kills) {
                problems.push(format!("kills: {}", s["real_autopilot"]["daemon_kills"]));
            }
            if kills >= 2 && s["drone"]["exit"]["cause"] != "crash_loop" {
                problems.push(format!("the third daemon's exit: {}", s["drone"]["exit"]));
            }
            let height = s["real_autopilot"]["final_height_m"]
                .as_f64()
                .unwrap_or(0.0);
            if mode != expected || !armed || height < min_height_m {
                problems.push(format!(
                    "drone ends in {mode}, armed={armed}, {height:.2} m up (expected {expected}, armed, at least {min_height_m} m)"
                ));
            }
        }
    }
    Ok(())
}

/// Flies one fault row through `rendezvous bench faults` (see [`Expect::FaultRow`]).
fn fault_row(flag: &str, dir: &Path, logs: &Path, case: &Case) -> Result<String, String> {
    let arg = |name: &str| {
        case.args
            .iter()
            .position(|a| *a == name)
            .and_then(|i| case.args.get(i + 1))
            .copied()
            .ok_or(format!("a fault row needs {name}"))
    };
    let (scenario, algorithm) = (arg("--scenario")?, arg("--algorithm")?);
    let one = logs.join("scenario");
    std::fs::create_dir_all(&one).map_err(|e| e.to_string())?;
    let from = Path::new(env!("CARGO_MANIFEST_DIR")).join(scenario);
    let name = from.file_name().ok_or("no file name")?;
    std::fs::copy(&from, one.join(name)).map_err(|e| format!("{}: {e}", from.display()))?;
    let out = Command::new(env!("CARGO_BIN_EXE_rendezvous"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["bench", "faults", flag])
        .arg(dir)
        .arg("--dir")
        .arg(&one)
        .args(["--algorithm", algorithm, "--json", "--log-dir"])
        .arg(logs)
        .output()
        .map_err(|e| format!("cannot run rendezvous: {e}"))?;
    let report: Value = serde_json::from_slice(&out.stdout).map_err(|e| {
        format!(
            "no JSON report ({e}); exit {:?}; stderr: {}",
            out.status.code(),
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .rev()
                .take(6)
                .collect::<Vec<_>>()
                .join(" / ")
        )
    })?;
    let row = &report["rows"][0];
    let line = format!(
        "{} ({}): {}, violation {:.3} m, contact {:?} m/s, released to {} after {:?} s (last setpoint {:?} s after), final {} armed={}, exit {}, injected {}",
        row["scenario"],
        row["algorithm"],
        row["outcome"],
        row["max_safety_violation_m"].as_f64().unwrap_or(f64::NAN),
        row["contact_speed_mps"].as_f64(),
        row["released_to"],
        row["released_after_s"].as_f64(),
        row["last_setpoint_after_release_s"].as_f64(),
        row["final_mode"],
        row["final_armed"],
        row["exit_cause"],
        row["injected"],
    );
    let passed = out.status.success()
        && report["rows"].as_array().is_some_and(|r| r.len() == 1)
        && row["as_expected"] == Value::Bool(true);
    if passed {
        Ok(line)
    } else {
        Err(format!(
            "{line}; expected {}; unsafe because {}; not flown {}",
            row["expected"], row["unsafe_because"], report["failed"]
        ))
    }
}
