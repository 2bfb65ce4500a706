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
