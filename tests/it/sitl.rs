//! End-to-end SITL landings over real loopback sockets: the simulated autopilot (MAVLink
//! over UDP, nonlinear rigid-body drone), the boat daemon and the drone daemon, on the
//! shared simulated clock (`Clock::Sim`): results do not depend on the machine's load, so
//! these tests run in parallel. The stream's timing in real time is `tests/it/sitl_realtime.rs`.

use rendezvous_core::config::{Algorithm, Config};
use rendezvous_sitl::{self as sitl, Clock, Scenario, SitlSummary};

pub(crate) fn fly(algorithm: Algorithm, scenario: Scenario, clock: sitl::Clock) -> SitlSummary {
    let mut config = Config::default();
    config.mpc.algorithm = algorithm;
    sitl::fly(
        config,
        scenario,
        sitl::SitlOptions {
            clock,
            log_dir: None,
            peer_flood_hz: None,
            notify: None,
        },
    )
    .unwrap()
}

pub(crate) fn assert_good(s: &SitlSummary, what: &str) {
    eprintln!(
        "{what}: landed={} in {:?} s, violation {:.3} m (vertical {:.3}), touchdown {:?} m/s at {:?} m, \
         {} setpoints at {:.2} Hz, gap {:.1} ms, failures {}",
        s.landed,
        s.landing_time_s,
        s.max_safety_violation_m,
        s.max_vertical_violation_m,
        s.touchdown_speed_mps,
        s.touchdown_distance_m,
        s.setpoints_sent,
        s.setpoint_rate_hz,
        s.max_setpoint_gap_ms,
        s.solver_failures
    );
    assert!(
        s.landed,
        "{what}: did not land on the deck (phase {:?})",
        s.final_phase
    );
    assert!(
        s.max_safety_violation_m <= 0.05,
        "{what}: violation {}",
        s.max_safety_violation_m
    );
    assert!(
        s.touchdown_distance_m.unwrap() <= 1.0,
        "{what}: off the platform"
    );
    // The daemon's own verdict agrees, from the boat's latest estimate at contact.
    assert!(
        s.drone.landed,
        "{what}: the daemon did not call it a landing"
    );
    assert!(
        s.drone.contact_distance_m.is_some_and(|d| d <= 1.0),
        "{what}: contact {:?} m from the boat's estimate",
        s.drone.contact_distance_m
    );
    assert!(
        s.touchdown_speed_mps.unwrap() >= -0.5,
        "{what}: hard touchdown"
    );
    // The deck is met within the touchdown limit (uav.wmin_land_mps), measured at contact.
    let limit = rendezvous_core::config::Config::default().uav.wmin_land_mps;
    let contact = s.contact_speed_mps.expect("a contact speed when landed");
    assert!(
        contact >= limit,
        "{what}: deck contact at {contact:.3} m/s, limit {limit}"
    );
    // Real time on a shared machine: a solve can hit its wall-time limit now and then; each
    // such step follows the previous plan (tested in tests/it/control.rs). Rare, not zero.
    assert!(
        s.solver_failures * 100 <= s.drone.steps.max(1),
        "{what}: {} solver failures in {} steps",
        s.solver_failures,
        s.drone.steps
    );
    // The stream as the autopilot saw it.
    assert!(
        (s.setpoint_rate_hz - 20.0).abs() <= 1.0,
        "{what}: rate {}",
        s.setpoint_rate_hz
    );
    assert!(
        s.max_setpoint_gap_ms <= 100.0,
        "{what}: gap {} ms",
        s.max_setpoint_gap_ms
    );
    assert!(
        s.max_quaternion_norm_error < 1e-5,
        "{what}: quaternion norm"
    );
    assert!(
        s.min_thrust >= 0.0 && s.max_thrust <= 1.0,
        "{what}: thrust range"
    );
    assert_eq!(s.wrong_type_mask, 0, "{what}: type_mask");
    assert_eq!(
        s.drone.link.rejected() + s.boat.link.rejected(),
        0,
        "{what}: link rejections"
    );
}

pub(crate) fn scenario(name: &str) -> Scenario {
    Scenario::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("sitl")
            .join(name),
    )
    .unwrap()
}

#[test]
fn sitl_centralised_lands() {
    let s = fly(Algorithm::Centralised, Scenario::thesis(), Clock::Sim);
    assert_good(&s, "centralised, thesis scenario");
}

#[test]
fn sitl_distributed_lands() {
    let s = fly(Algorithm::Distributed, Scenario::thesis(), Clock::Sim);
    assert_good(&s, "distributed, thesis scenario");
}

#[test]
fn sitl_cascading_lands() {
    let s = fly(Algorithm::Cascading, Scenario::thesis(), Clock::Sim);
    assert_good(&s, "cascading, thesis scenario");
}

#[test]
fn sitl_px4_profile_lands() {
    let mut px4 = Scenario::thesis();
    px4.autopilot = rendezvous_core::mavlink::Autopilot::Px4;
    let s = fly(Algorithm::Centralised, px4, Clock::Sim);
    assert_good(&s, "centralised, PX4 profile (normalised thrust, OFFBOARD)");
}

#[test]
fn sitl_moving_boat_in_wind_lands() {
    let windy = scenario("moving-boat-wind.toml");
    assert_eq!(windy.boat.velocity_mps, [1.0, 0.0]);
    assert_eq!(
        windy.wind.steady_mps[0].hypot(windy.wind.steady_mps[1]),
        3.0
    );
    assert!(windy.wind.gust_std_mps > 0.0 && windy.noise.position_m > 0.0);
    for a in Algorithm::ALL {
        let s = fly(a, windy.clone(), Clock::Sim);
        assert_good(&s, &format!("{a}, boat at 1 m/s, 3 m/s wind"));
    }
}

#[test]
fn sitl_bad_link_lands_safely() {
    // 200 ms each way and 10 % loss: before the descent guard covered stale boat data, this
    // flight entered the unsafe region by up to 0.19 m.
    let troubled = scenario("link-delay-loss.toml");
    assert_eq!((troubled.link.delay_ms, troubled.link.loss), (200.0, 0.1));
    for a in Algorithm::ALL {
        let s = fly(a, troubled.clone(), Clock::Sim);
        assert_good(&s, &format!("{a}, link 200 ms each way and 10 % loss"));
    }
}

#[test]
fn sitl_boat_on_a_simulated_ardurover_lands() {
    // The boat daemon commands a simulated ArduRover in GUIDED (velocity targets) whose
    // frame origin is 47 m from the drone autopilot's: only the GPS_GLOBAL_ORIGIN exchange
    // puts the two in one frame.
    let rover = scenario("boat-autopilot.toml");
    assert!(rover.boat.autopilot);
    assert!(rover.boat.origin_offset_m[0].hypot(rover.boat.origin_offset_m[1]) > 40.0);
    for a in Algorithm::ALL {
        let s = fly(a, rover.clone(), Clock::Sim);
        assert_good(&s, &format!("{a}, boat on a simulated ArduRover"));
        let r = s.boat_autopilot.as_ref().expect("rover stats");
        assert_eq!(
            r.refused_targets, 0,
            "{a}: targets refused (acceleration not masked?)"
        );
        assert!(
            r.targets * 2 > s.drone.steps,
            "{a}: {} targets in {} steps",
            r.targets,
            s.drone.steps
        );
        assert!(
            r.max_target_gap_ms <= 100.0,
            "{a}: target gap {} ms",
            r.max_target_gap_ms
        );
        assert_eq!(
            r.targets + r.targets_outside_guided,
            s.boat.targets_sent,
            "{a}: every target arrived"
        );
        // Outside GUIDED only the exit's stop targets, in the moment before HOLD is shown.
        assert!(r.targets_outside_guided <= 25, "{a}: {r:?}");
        assert!(!s.boat.released);
    }
}

#[test]
fn sitl_boat_pilot_taking_over_releases_the_boat_and_the_drone_still_lands() {
    let mut rover = scenario("boat-autopilot.toml");
    rover.boat.pilot_hold_after_s = Some(6.0);
    let s = fly(Algorithm::Centralised, rover, Clock::Sim);
    assert_good(&s, "centralised, boat pilot switches to HOLD after 6 s");
    assert!(s.boat.released, "the boat daemon did not let go");
    let r = s.boat_autopilot.as_ref().unwrap();
    // Targets stop within about a heartbeat of the takeover: at most ~1 s of them (20) are
    // sent into HOLD and ignored.
    assert!(s.boat.targets_sent >= r.targets && s.boat.targets_sent - r.targets <= 25);
    assert!(r.targets < 6 * 20 + 5, "{} targets accepted", r.targets);
}

#[test]
fn sitl_on_the_simulated_clock_is_deterministic() {
    let windy = scenario("moving-boat-wind.toml");
    let a = fly(Algorithm::Distributed, windy.clone(), Clock::Sim);
    let b = fly(Algorithm::Distributed, windy, Clock::Sim);
    assert_eq!(a.landing_time_s, b.landing_time_s);
    assert_eq!(a.touchdown_distance_m, b.touchdown_distance_m);
    assert_eq!(a.max_safety_violation_m, b.max_safety_violation_m);
    assert_eq!(a.setpoints_sent, b.setpoints_sent);
}

#[test]
fn sitl_heaving_deck_is_met_within_the_touchdown_limit_in_every_phase() {
    // The deck rises and falls 0.5 m every 8 s; the boat estimates it from its own height
    // and the drone lands on the predicted deck, from 8 heave phases (`bench heave
    // --scenario`). Without the estimate (the thesis's flat deck) it breaks the limit.
    let config = Config::default();
    let limit = config.uav.wmin_land_mps;
    for (file, what) in [
        ("heaving-deck.toml", "heaving deck"),
        (
            "heaving-deck-moving-boat.toml",
            "heaving deck, boat under way, wind, 0.2 s link",
        ),
    ] {
        let sea = scenario(file);
        assert_eq!(
            (sea.boat.heave_amplitude_m, sea.boat.heave_period_s),
            (0.5, 8.0)
        );
        let rows = rendezvous_bench::heave_sitl(&config, &sea, &Algorithm::ALL, 8, &|| {}).unwrap();
        for r in &rows {
            let what = format!(
                "{what}: {} {:?} phase {:.2}",
                r.algorithm, r.design, r.phase_rad
            );
            eprintln!(
                "{what}: {:?} s, contact {:?} m/s, violation {:.3} m",
                r.landing_time_s, r.contact_speed_mps, r.max_safety_violation_m
            );
            if r.design == rendezvous_bench::DeckDesign::HeaveAware {
                assert!(r.landed, "{what}: did not land");
                assert!(
                    r.max_safety_violation_m <= 0.05,
                    "{what}: violation {}",
                    r.max_safety_violation_m
                );
                let w = r.contact_speed_mps.expect("a contact");
                assert!(
                    (limit..=0.0).contains(&w),
                    "{what}: met the deck at {w:+.3} m/s relative"
                );
                assert!(
                    r.touchdown_distance_m.is_some_and(|d| d <= 1.0),
                    "{what}: off the platform"
                );
            }
        }
        for a in Algorithm::ALL {
            let broken = rows
                .iter()
                .filter(|r| r.algorithm == a && r.design == rendezvous_bench::DeckDesign::FlatDeck)
                .filter(|r| !r.within_limits)
                .count();
            assert!(
                broken >= 5,
                "{what}, {a}: the flat-deck design broke the limit in only {broken} of 8 phases"
            );
        }
    }
}

#[test]
fn scenario_files_parse_and_bad_values_are_named() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sitl");
    for f in std::fs::read_dir(&dir).unwrap() {
        let p = f.unwrap().path();
        if p.extension().is_some_and(|e| e == "toml") {
            Scenario::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        }
    }
    let bad = rendezvous_sitl::THESIS_SCENARIO.replace("timeout_s = 60.0", "timeout_s = -1.0");
    let e = Scenario::from_toml_str(&bad, "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("timeout_s"), "{e}");
    let e = Scenario::from_toml_str("autopilot = \"betaflight\"", "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("betaflight") || e.contains("autopilot"), "{e}");
    let heave = rendezvous_sitl::THESIS_SCENARIO.replace(
        "heading_deg = 0.0           # [deg] ENU yaw of the hull",
        "heading_deg = 0.0\nheave_period_s = -8.0",
    );
    let e = Scenario::from_toml_str(&heave, "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("boat.heave_period_s"), "{e}");
    let rover = rendezvous_sitl::THESIS_SCENARIO.replace(
        "heading_deg = 0.0           # [deg] ENU yaw of the hull",
        "heading_deg = 0.0\nautopilot = true\nheave_amplitude_m = 0.5",
    );
    let e = Scenario::from_toml_str(&rover, "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("built-in hull"), "{e}");
}

/// The built-in SITL's ArduCopter-like climb response catches what only the real ArduCopter
/// showed before: the thesis's model of the response (τw 0.4 s, no delay) meets the landed
/// height faster than the touchdown limit; the identified model ([profile.ardupilot]) lands
/// within it, with every algorithm.
#[test]
fn the_arducopter_climb_response_needs_the_identified_model() {
    let scenario = Scenario::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/sitl/arducopter-climb.toml"
    )))
    .unwrap();
    let limit = Config::default().uav.wmin_land_mps;
    let mut thesis = Config::default();
    thesis.mpc.algorithm = Algorithm::Centralised;
    thesis.profile.ardupilot.tau_w_s = thesis.uav.tau_w_s;
    thesis.profile.ardupilot.climb_delay_s = 0.0;
    let s = sitl::fly(
        thesis,
        scenario.clone(),
        sitl::SitlOptions {
            clock: Clock::Sim,
            log_dir: None,
            peer_flood_hz: None,
            notify: None,
        },
    )
    .unwrap();
    // The thesis model either meets the landed height faster than the limit, or (the climb
    // it does not explain taken for gusts, `mission::lull`) holds over the deck and never
    // lands: either way it does not land within the limit.
    match s.touchdown_speed_mps {
        Some(fast) => {
            eprintln!("thesis model on the ArduCopter response: touchdown {fast:.3} m/s");
            assert!(
                fast < limit,
                "the thesis model should break the touchdown limit here ({fast:.3} m/s)"
            );
        }
        None => {
            eprintln!(
                "thesis model on the ArduCopter response: held for a lull {:.1} s (measure {:.3} m/s)",
                s.drone.lull_wait_s, s.drone.climb_disturbance_worst_mps
            );
            assert!(s.drone.lull_waits > 0, "neither a touchdown nor a wait");
        }
    }
    for algorithm in [
        Algorithm::Centralised,
        Algorithm::Distributed,
        Algorithm::Cascading,
    ] {
        let s = fly(algorithm, scenario.clone(), Clock::Sim);
        assert_good(&s, &format!("{algorithm:?}, ArduCopter climb response"));
        let td = s.touchdown_speed_mps.unwrap();
        assert!(
            td >= limit,
            "{algorithm:?}: touchdown {td:.3} m/s at the landed height"
        );
    }
}

/// The daemon reads the autopilot's parameters before taking control and uses them: the
/// simulated ArduCopter answers from its own table, here with climb speeds twice the
/// defaults the daemon would otherwise assume; the landing stays within the touchdown limit
/// only because the daemon scales its climb demand by what it read.
#[test]
fn the_autopilots_climb_speeds_are_read_and_used() {
    let mut scenario = Scenario::thesis();
    scenario
        .autopilot_params
        .insert("WPNAV_SPEED_UP".into(), 500.0);
    scenario
        .autopilot_params
        .insert("WPNAV_SPEED_DN".into(), 300.0);
    let s = fly(Algorithm::Centralised, scenario, Clock::Sim);
    assert_eq!(s.drone.autopilot_params.get("WPNAV_SPEED_UP"), Some(&500.0));
    assert_eq!(s.drone.autopilot_params.get("WPNAV_SPEED_DN"), Some(&300.0));
    assert_eq!(s.drone.autopilot_params.get("GUID_OPTIONS"), Some(&0.0));
    assert_good(&s, "WPNAV_SPEED_UP/DN 5/3 m/s");
    // The thrust field now spans ±5 / ±3 m/s: a 1 m/s climb is 0.6, a 1 m/s descent 0.333.
    assert!(
        s.max_thrust <= 0.6 + 1e-3 && s.min_thrust >= 1.0 / 3.0 - 1e-3,
        "thrust {}..{}",
        s.min_thrust,
        s.max_thrust
    );
}

/// The simulated ArduCopter shapes the climb demand with its own WPNAV_ACCEL_Z; the daemon,
/// whose model was identified at 100 cm/s², names the difference in its report and still
/// lands; the default table gives no warning. A GUID_TIMEOUT shorter than four setpoint
/// periods is refused by name.
#[test]
fn climb_shaping_and_setpoint_timeout_are_checked_against_the_model() {
    let default = fly(Algorithm::Centralised, Scenario::thesis(), Clock::Sim);
    assert!(default.drone.autopilot_param_warnings.is_empty());
    // ArduCopter's default GUID_TIMEOUT of 3 s: a crash below 2.25 m would touch down at up
    // to 0.75 m/s; the largest safe timeout is 0.31 s (landed height 0.1 m on the cone).
    let crash = default.drone.crash_bound.as_ref().expect("crash bound");
    assert_eq!(crash.timeout_s, 3.0);
    assert!(
        (crash.unsafe_below_m - 2.25).abs() < 1e-9 && (crash.largest_safe_s - 0.3125).abs() < 1e-9
    );
    let warning = default.drone.crash_warning.as_deref().unwrap_or_default();
    assert!(
        warning.contains("GUID_TIMEOUT = 3.00 s") && warning.contains("below 2.25 m"),
        "{warning}"
    );
    // Set as the warning says, none.
    let mut safe = Scenario::thesis();
    safe.autopilot_params.insert("GUID_TIMEOUT".into(), 0.3);
    let safe = fly(Algorithm::Centralised, safe, Clock::Sim);
    assert_good(&safe, "GUID_TIMEOUT 0.3 s");
    assert!(
        safe.drone.crash_warning.is_none(),
        "{:?}",
        safe.drone.crash_warning
    );
    let mut scenario = Scenario::thesis();
    scenario.drone.climb_response = rendezvous_sitl::scenario::ClimbResponse::Arducopter;
    let mut fast = scenario.clone();
    fast.autopilot_params.insert("WPNAV_ACCEL_Z".into(), 250.0);
    let s = fly(Algorithm::Centralised, fast, Clock::Sim);
    assert_good(&s, "WPNAV_ACCEL_Z 2.5 m/s²");
    let w = &s.drone.autopilot_param_warnings;
    assert!(
        w.len() == 1 && w[0].starts_with("WPNAV_ACCEL_Z = 250"),
        "{w:?}"
    );
    // The plant used it: the same flight on the default shaping meets the deck slower.
    let slow = fly(Algorithm::Centralised, scenario.clone(), Clock::Sim);
    assert!(
        s.touchdown_speed_mps.unwrap() < slow.touchdown_speed_mps.unwrap() - 0.02,
        "touchdown {:?} vs {:?}",
        s.touchdown_speed_mps,
        slow.touchdown_speed_mps
    );
    let mut short = scenario;
    short.autopilot_params.insert("GUID_TIMEOUT".into(), 0.1);
    let s = fly(Algorithm::Centralised, short, Clock::Sim);
    let why = s.drone.refused.as_deref().expect("refused");
    assert!(why.contains("GUID_TIMEOUT = 0.1"), "{why}");
    assert!(!s.landed && s.drone.active_since_s.is_none());
}

/// A second vehicle joins the MAVLink link mid-flight (same autopilot, a quadrotor in LOITER,
/// 10 m away): the daemon stays locked onto its own autopilot, drops and counts every frame
/// of the other, and lands.
#[test]
fn a_second_vehicle_on_the_link_is_ignored() {
    let scenario = Scenario::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/sitl/faults/second-vehicle.toml"
    )))
    .unwrap();
    let s = fly(Algorithm::Centralised, scenario, Clock::Sim);
    assert_good(&s, "second vehicle on the link");
    assert!(s.second_vehicle_frames > 100, "{}", s.second_vehicle_frames);
    let lock = &s.drone.vehicle_lock;
    assert_eq!(lock.system_id, Some(1));
    // All of them but those sent in the 0.2 s after the daemon stopped listening.
    assert!(
        lock.foreign_frames + 60 >= s.second_vehicle_frames,
        "dropped {} of {}",
        lock.foreign_frames,
        s.second_vehicle_frames
    );
    assert_eq!(s.drone.exit.as_ref().unwrap().cause.name(), "landed");
}

/// The daemon told to stop mid-descent (as by SIGTERM): the simulated autopilot is in LOITER
/// within a second of the stop by its own state, the report names the exit, and the operator
/// saw it (STATUSTEXT).
#[test]
fn a_stop_mid_descent_leaves_the_autopilot_in_loiter_and_says_so() {
    let scenario = Scenario::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/sitl/faults/daemon-sigterm-mid-descent.toml"
    )))
    .unwrap();
    for algorithm in Algorithm::ALL {
        let s = fly(algorithm, scenario.clone(), Clock::Sim);
        assert!(
            !s.landed && s.max_safety_violation_m <= 0.05,
            "{algorithm:?}"
        );
        assert_eq!(s.autopilot_final_mode.as_deref(), Some("BRAKE"));
        let after = s.safe_mode_after_stop_s.expect("reached BRAKE");
        assert!(
            after < 1.0,
            "{algorithm:?}: BRAKE {after:.3} s after the stop"
        );
        let exit = s.drone.exit.as_ref().unwrap();
        assert_eq!(exit.cause.name(), "shutdown");
        assert_eq!(exit.mode_requested.as_deref(), Some("BRAKE"));
        assert!(
            s.autopilot_statustext
                .iter()
                .any(|t| t == "RDV exit shutdown: BRAKE"),
            "{:?}",
            s.autopilot_statustext
        );
    }
}

/// GUID_OPTIONS bit 3 makes ArduCopter read the thrust field as thrust: the daemon refuses to
/// take control, names the parameter and its value, and never asks for the external mode.
#[test]
fn a_raw_thrust_guided_option_is_refused_before_taking_control() {
    let mut scenario = Scenario::thesis();
    scenario.autopilot_params.insert("GUID_OPTIONS".into(), 8.0);
    let s = fly(Algorithm::Centralised, scenario, Clock::Sim);
    let why = s.drone.refused.as_deref().expect("refused");
    assert!(why.contains("GUID_OPTIONS = 8"), "{why}");
    assert!(!s.landed && s.drone.active_since_s.is_none());
    assert_eq!(s.final_phase, rendezvous_daemon::drone::Phase::Streaming);
    // The operator is told, through the autopilot.
    assert!(
        s.autopilot_statustext
            .iter()
            .any(|t| t.starts_with("RDV refused: GUID_OPTIONS = 8")),
        "{:?}",
        s.autopilot_statustext
    );
}

/// With `failsafe.refuse_unsafe_setpoint_timeout`, ArduCopter's default GUID_TIMEOUT of 3 s
/// is refused by name: the daemon never takes control and the copter stays in its hold.
#[test]
fn an_unsafe_setpoint_timeout_is_refused_when_the_config_says_so() {
    let mut config = Config::default();
    config.mpc.algorithm = Algorithm::Centralised;
    config.failsafe.refuse_unsafe_setpoint_timeout = true;
    let s = sitl::fly(
        config,
        Scenario::thesis(),
        sitl::SitlOptions {
            clock: sitl::Clock::Sim,
            log_dir: None,
            peer_flood_hz: None,
            notify: None,
        },
    )
    .unwrap();
    let why = s.drone.refused.as_deref().unwrap_or_default();
    assert!(
        why.contains("GUID_TIMEOUT = 3.00 s") && why.contains("0.31 s"),
        "{why}"
    );
    assert!(!s.landed);
    assert_eq!(
        s.drone.exit.as_ref().map(|e| e.cause),
        Some(rendezvous_core::mission::exit::ExitCause::Refused)
    );
}

/// On PX4, what follows COM_OF_LOSS_T decides a dead daemon's vehicle: a Land action
/// (COM_OBL_RC_ACT = 4) is named in the crash warning; the default Position mode (0) is not.
#[test]
fn px4s_action_after_offboard_loss_is_checked() {
    let mut scenario = Scenario::thesis();
    scenario.autopilot = rendezvous_core::mavlink::Autopilot::Px4;
    let default = fly(Algorithm::Centralised, scenario.clone(), Clock::Sim);
    assert_eq!(
        default.drone.autopilot_params.get("COM_OBL_RC_ACT"),
        Some(&0.0)
    );
    let w = default.drone.crash_warning.as_deref().unwrap_or_default();
    assert!(
        w.contains("COM_OF_LOSS_T = 1.00 s") && !w.contains("COM_OBL_RC_ACT"),
        "{w}"
    );
    assert_good(&default, "PX4, COM_OBL_RC_ACT 0");
    scenario
        .autopilot_params
        .insert("COM_OBL_RC_ACT".into(), 4.0);
    let land = fly(Algorithm::Centralised, scenario, Clock::Sim);
    let w = land.drone.crash_warning.as_deref().unwrap_or_default();
    assert!(
        w.contains("COM_OBL_RC_ACT = 4 (Land)"),
        "{w} {:?}",
        land.drone.autopilot_params
    );
    assert!(land.landed, "a warning, not a refusal");
}
