//! The fault campaign (`rendezvous bench faults`): every scenario in `sitl/faults/` flown in
//! the SITL on the simulated clock with each algorithm. No row may be unsafe, and each fault
//! must end the way its defined behaviour says (docs/reliability.md).

use rendezvous_bench::{self as bench, FaultOutcome, FaultRow};
use rendezvous_core::config::{Algorithm, Config};
use rendezvous_sitl::Scenario;

fn campaign() -> Vec<FaultRow> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sitl/faults");
    let scenarios = bench::fault_scenarios(&dir).unwrap();
    assert!(scenarios.len() >= 16, "{} fault scenarios", scenarios.len());
    bench::faults(&Config::default(), &scenarios, &Algorithm::ALL, &|| {})
        .unwrap()
        .rows
}

/// What each fault must come to, whatever the algorithm.
fn expected(scenario: &str) -> FaultOutcome {
    match scenario {
        // No boat data that can be trusted for long enough: climb to hs and hold.
        // (A 1 s delay is within the lost-link limits, 1.5 s: `link-delay-1s` lands.)
        "link-lost" => FaultOutcome::AbortedSafely,
        // The pilot took over: the daemon lets go at once (also during a telemetry stall).
        "pilot-leaves-mode" | "pilot-leaves-guided" | "pilot-takeover-during-stall" => {
            FaultOutcome::AbortedSafely
        }
        // The daemon stopped mid-descent: the autopilot's position hold, asked for and seen.
        "daemon-sigterm-mid-descent" | "mission-timeout" => FaultOutcome::AbortedSafely,
        // The MAVLink link closed mid-descent: opened again, the same hand-over.
        "mavlink-link-closed" => FaultOutcome::AbortedSafely,
        // Everything else is survivable: the landing completes.
        _ => FaultOutcome::Landed,
    }
}

#[test]
fn every_fault_ends_safely_and_as_defined() {
    let rows = campaign();
    assert_eq!(rows.len() % 3, 0);
    let mut wrong = Vec::new();
    for r in &rows {
        eprintln!(
            "{:<22} {:<12} {:?} {:?} s, violation {:.3} m, contact {:?} m/s, phase {}",
            r.scenario,
            r.algorithm.to_string(),
            r.outcome,
            r.landing_time_s,
            r.max_safety_violation_m,
            r.touchdown_speed_mps,
            r.final_phase
        );
        assert_ne!(r.outcome, FaultOutcome::Unsafe, "{r:?}");
        assert!(r.max_safety_violation_m <= bench::SAFE_VIOLATION_M, "{r:?}");
        if let Some(m) = r.touchdown_margin_mps {
            assert!(m >= 0.0, "touchdown faster than the limit: {r:?}");
        }
        if r.outcome != expected(&r.scenario) {
            wrong.push(format!("{} / {}: {:?}", r.scenario, r.algorithm, r.outcome));
        }
        // A landing is the daemon's too: it declared touchdown (on a boat estimate as old as
        // the link, not the boat plan's age) and handed over, rather than running into its
        // time limit on the deck.
        if r.outcome == FaultOutcome::Landed {
            assert_eq!(r.exit_cause.as_deref(), Some("landed"), "{r:?}");
        }
        if r.outcome == FaultOutcome::AbortedSafely && r.scenario.starts_with("pilot") {
            assert_eq!(r.final_phase, "released", "{r:?}");
            assert_eq!(r.exit_cause.as_deref(), Some("pilot_took_over"), "{r:?}");
        }
        // The boat daemon's restart is a new session on the drone's link, seen once; no
        // other fault makes one (a delay, a loss or an outage is not a restart).
        let restarts = u64::from(r.scenario == "boat-restart-mid-descent");
        assert_eq!(r.peer_restarts, restarts, "{r:?}");
        // Every row ends with the autopilot flying itself: landing, holding (the daemon's BRAKE),
        // or the pilot's.
        let final_mode = r.final_autopilot_mode.as_deref().unwrap_or("-");
        assert!(
            ["LAND", "LOITER", "BRAKE", "HOLD"].contains(&final_mode),
            "{} / {}: autopilot left in {final_mode}",
            r.scenario,
            r.algorithm
        );
        let cause = match r.scenario.as_str() {
            "daemon-sigterm-mid-descent" => Some("shutdown"),
            "mavlink-link-closed" => Some("mavlink_closed"),
            "mission-timeout" | "link-lost" => Some("mission_timeout"),
            _ => None,
        };
        if let Some(cause) = cause {
            assert_eq!(r.exit_cause.as_deref(), Some(cause), "{r:?}");
            assert_eq!(final_mode, "BRAKE", "{r:?}");
        }
    }
    assert!(wrong.is_empty(), "outcomes other than defined: {wrong:?}");
}

#[test]
fn fault_files_parse_and_bad_fault_values_are_named() {
    let base = Scenario::thesis();
    let text = |extra: &str| {
        format!(
            "{}\n{extra}",
            include_str!("../../sitl/thesis.toml")
                .lines()
                .filter(|l| !l.starts_with("[link]")
                    && !l.starts_with("delay_ms")
                    && !l.starts_with("loss"))
                .collect::<Vec<_>>()
                .join("\n")
        )
    };
    assert_eq!(
        Scenario::from_toml_str(&text(""), "t").unwrap().faults,
        base.faults
    );
    for (extra, key) in [
        ("[link]\nduplicate = 1.5\n", "link.duplicate"),
        ("[link]\njitter_ms = -1.0\n", "link.jitter_ms"),
        ("[link]\noutages_s = [[5.0, 4.0]]\n", "link.outages_s"),
        (
            "[faults]\ntelemetry_stall_s = [3.0, 2.0]\n",
            "faults.telemetry_stall_s",
        ),
        (
            "[faults]\ntelemetry_rate_hz = 0.0\n",
            "faults.telemetry_rate_hz",
        ),
        ("[faults]\nreboot_at_s = -1.0\n", "faults.reboot_at_s"),
        (
            "[faults]\nmavlink_closed_at_s = -2.0\n",
            "faults.mavlink_closed_at_s",
        ),
    ] {
        let e = Scenario::from_toml_str(&text(extra), "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains(key), "{extra}: {e}");
    }
    let e = Scenario::from_toml_str(&text("[faults]\nmeteor = 1.0\n"), "t")
        .unwrap_err()
        .to_string();
    assert!(e.contains("meteor"), "{e}");
}

/// The real-firmware fault rows (`sitl/ardupilot/faults/`, `sitl/px4/faults/`) parse, each
/// injects something at a moment of the landing and says what it may end in; a bad
/// injection is named by its key; the built-in SITL refuses them (they set a real
/// simulator's parameters).
#[test]
fn real_fault_rows_parse_and_bad_injections_are_named() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    for (dir, at_least) in [("sitl/ardupilot/faults", 14), ("sitl/px4/faults", 6)] {
        let rows = bench::fault_scenarios(&root.join(dir)).unwrap();
        assert!(rows.len() >= at_least, "{dir}: {} rows", rows.len());
        for (name, s) in &rows {
            assert!(!s.faults.inject.is_empty(), "{dir}/{name}: injects nothing");
            assert!(!s.faults.expect.is_empty(), "{dir}/{name}: expects nothing");
            assert!(
                !s.faults
                    .expect
                    .contains(&rendezvous_sitl::injection::RealOutcome::Unsafe),
                "{dir}/{name}"
            );
        }
    }
    let with = |faults: &str| {
        let base = include_str!("../../sitl/ardupilot/faults/rc-loss-at-3m.toml");
        let cut = base.find("[faults]").unwrap();
        format!("{}{faults}", &base[..cut])
    };
    for (faults, key) in [
        (
            "[faults]\n[[faults.inject]]\nset = { SIM_RC_FAIL = 1 }\n",
            "faults.inject[0]",
        ),
        (
            "[faults]\n[[faults.inject]]\nat_m = -3.0\n",
            "faults.inject[0].at_m",
        ),
        (
            "[faults]\n[[faults.inject]]\nafter_s = 1.0\n[[faults.inject]]\nafter_s = 2.0\ncompanion_delay_s = 9.0\n",
            "faults.inject[1].companion_delay_s",
        ),
        (
            "[faults]\n[[faults.inject]]\nafter_s = 1.0\npx4_failure = { unit = \"gps\", type = \"broken\" }\n",
            "faults.inject[0].px4_failure.type",
        ),
        ("[faults]\nexpect = [\"crashed\"]\n", "crashed"),
    ] {
        let e = Scenario::from_toml_str(&with(faults), "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains(key), "{faults}: {e}");
    }
    let mut s = Scenario::load(&root.join("sitl/ardupilot/faults/rc-loss-at-3m.toml")).unwrap();
    s.autopilot_params.clear();
    let options = rendezvous_sitl::SitlOptions {
        clock: rendezvous_sitl::Clock::Sim,
        log_dir: None,
        peer_flood_hz: None,
        notify: None,
    };
    let e = rendezvous_sitl::fly(Config::default(), s, options)
        .unwrap_err()
        .to_string();
    assert!(e.contains("faults.inject"), "{e}");
}

/// The real-firmware Monte Carlo's runs are drawn from the seed and the index alone (the
/// same run on any machine, in any shard) within their ranges, and the merge of shards
/// counts each run once and reports the percentiles and the worst run.
#[test]
fn the_real_monte_carlo_draws_by_seed_and_merges_shards() {
    use bench::real_landing::{MonteCarloReport, RealRun, deployed_thesis, draw};
    use rendezvous_core::mavlink::Autopilot;
    let base = deployed_thesis(Autopilot::Ardupilot);
    assert_eq!(base.autopilot_params.get("GUID_TIMEOUT"), Some(&0.3));
    let (a, alg_a) = draw(&base, 7, 12, true);
    let (b, alg_b) = draw(&base, 7, 12, true);
    assert_eq!((a.clone(), alg_a), (b, alg_b));
    assert_ne!(draw(&base, 8, 12, true).0, a);
    for k in 0..200 {
        let (s, alg) = draw(&base, 3, k, k % 2 == 0);
        assert_eq!(alg, Algorithm::ALL[k % 3]);
        assert!((6.0..9.0).contains(&s.drone.height_m));
        let range = s.boat.position_m[0].hypot(s.boat.position_m[1]);
        assert!((20.0..40.0).contains(&range), "{range}");
        assert!(s.boat.velocity_mps[0].hypot(s.boat.velocity_mps[1]) < 1.0);
        let wind = s.wind.steady_mps[0].hypot(s.wind.steady_mps[1]);
        if k % 2 == 0 {
            assert!(wind < 4.0 && s.wind.gust_std_mps < 1.0);
        } else {
            assert_eq!((wind, s.wind.gust_std_mps), (0.0, 0.0));
        }
    }
    let run = |k: usize, outcome: &str, contact: f64, distance: f64| RealRun {
        run: k,
        seed: 1,
        autopilot: "ardupilot".into(),
        algorithm: Algorithm::ALL[k % 3],
        outcome: outcome.into(),
        unsafe_because: Vec::new(),
        landing_time_s: (outcome == "landed_safely").then_some(14.0 + k as f64),
        contact_speed_mps: (outcome == "landed_safely").then_some(contact),
        touchdown_distance_m: (outcome == "landed_safely").then_some(distance),
        max_safety_violation_m: Some(0.0),
        exit_cause: None,
        final_mode: None,
        height_m: 7.0,
        boat_offset_m: [30.0, 15.0],
        boat_velocity_mps: [0.0, 0.0],
        wind_mps: [0.0, 0.0],
        gust_std_mps: 0.0,
    };
    let mut runs: Vec<RealRun> = (0..19)
        .map(|k| run(k, "landed_safely", -0.10 - 0.01 * k as f64, 0.05 * k as f64))
        .collect();
    runs.push(run(19, "handed_over", 0.0, 0.0));
    let r = MonteCarloReport::of(&runs);
    assert_eq!(r.runs, 20);
    assert!((r.landed_share - 0.95).abs() < 1e-12);
    assert_eq!(r.outcomes.get("handed_over"), Some(&1));
    let contact = r.contact_speed_mps.expect("contacts");
    // Nearest rank of 19: p50 is the 10th (0.19 m/s), p95 the 19th (0.28), the max 0.28.
    assert!((contact.p50 - 0.19).abs() < 1e-9, "{contact:?}");
    assert!((contact.p95 - 0.28).abs() < 1e-9 && (contact.max - 0.28).abs() < 1e-9);
    assert_eq!(r.worst.as_ref().map(|w| w.run), Some(18));
    assert!(r.passed);
    runs.push(run(20, "unsafe", 0.0, 0.0));
    let r = MonteCarloReport::of(&runs);
    assert!(!r.passed);
    assert_eq!(r.worst.as_ref().map(|w| w.run), Some(20));
    // The lines round-trip through a file, and a bad one is named by its line.
    let dir = std::env::temp_dir().join(format!("rendezvous-mc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("shard.jsonl");
    let text: String = runs
        .iter()
        .map(|r| serde_json::to_string(r).unwrap() + "\n")
        .collect();
    std::fs::write(&file, &text).unwrap();
    assert_eq!(
        bench::real_landing::read_runs(&file).unwrap().len(),
        runs.len()
    );
    std::fs::write(&file, format!("{text}not json\n")).unwrap();
    let e = bench::real_landing::read_runs(&file)
        .unwrap_err()
        .to_string();
    assert!(e.contains(&format!(":{}:", runs.len() + 1)), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
