//! The drone's companion daemon: MAVLink to the autopilot, UDP to the boat, the landing
//! controller at Ts between them.
//!
//! Phases (logged on every change):
//! `WaitingTelemetry` → `Streaming` (setpoints flow, the external mode is requested once the
//! stream is established — PX4 refuses OFFBOARD without one; on the ground the setpoints are
//! level with a descent demand, so nothing lifts off) → `Takeoff` (only from the ground, with
//! `--allow-arm`: external mode first, then arm, then a level climb to the take-off height
//! before the MPC commands anything) → `Active` (the autopilot is in the external mode and
//! the drone is airborne: the MPC flies) → `Touchdown` (at the landed height within the
//! landing radius of a fresh boat estimate) → `Handover` (contact: the autopilot's LAND
//! takes the last centimetres) → `Done`. The pilot leaving the external mode while `Active` → `Released`: the
//! daemon stops commanding at once and for good. Stale telemetry → no setpoints until it is
//! fresh again (the autopilot's own loss-of-offboard failsafe holds the vehicle).

use std::net::SocketAddr;
use std::time::Duration;

use mavlink::dialects::ardupilotmega::{MavLandedState, MavMessage, MavModeFlag, MavSeverity};
use serde::Serialize;
use tokio::net::UdpSocket;
use tokio_util::sync::CancellationToken;
use tracing::{debug, error, info, warn};

use super::flightlog::{self, DroneDecision, JsonLog};
use super::mavio::{Inbound, MavIo, UnixClock};
use super::peer::{Incoming, LinkStats, PeerSession};
use crate::config::Config;
use crate::control::uav::{UavCommand, UavController, UavMeasurement, UavMode};
use crate::control::{ControlParams, DriverOptions};
use crate::mav::{self, Autopilot, Frames, Mode, ThrustProfile};
use crate::mission::exit::{ExitAction, ExitCause, ExitHandover, ExitOutcome, VehicleAtExit};
use crate::mission::phase::{self, Decision, Facts, Limits};
use crate::mission::request::ExternalModeRequests;
use crate::mission::status::StatusTexts;
use crate::mission::telemetry::{self, TelemetryAction, TelemetryWatch, VehicleLock};
use crate::wire::{Key, Role};

/// Telemetry older than this stops the descent [s] (the slowest stream a fault scenario
/// flies is 5 Hz, 0.2 s).
pub const TELEMETRY_LATE_AFTER_S: f64 = 0.25;
/// Telemetry older than this stops the setpoint stream [s].
pub const TELEMETRY_STALE_AFTER_S: f64 = 0.5;
pub use crate::mission::phase::{CONTACT_HEIGHT_M, TAKEOFF_DONE_BELOW_M, TOUCHDOWN_TIMEOUT_S};
pub use crate::mission::telemetry::TELEMETRY_LOST_HANDOVER_S;
/// Setpoints streamed before the external mode is requested.
pub const SETPOINTS_BEFORE_MODE_REQUEST: u64 = 10;
/// How long the daemon waits for the autopilot's parameters before it takes control with
/// the profile's defaults for those not read [s].
pub const PARAMS_WAIT_S: f64 = 5.0;
/// Telemetry rate asked of the autopilot [Hz].
pub const TELEMETRY_RATE_HZ: f64 = 50.0;
/// EXTENDED_SYS_STATE (the autopilot's landed state) rate asked of the autopilot [Hz].
pub const LANDED_STATE_RATE_HZ: f64 = 5.0;
/// At or above this height above the deck [m] the drone counts as airborne: no landing can
/// be declared before it has been (a ground start would otherwise be "landed" at once).
pub const AIRBORNE_HEIGHT_M: f64 = 0.5;
/// Climb rate of the daemon's own take-off [m/s] (level, no tilt).
pub const TAKEOFF_CLIMB_MPS: f64 = 1.0;

/// How the daemon is run.
#[derive(Clone, Debug)]
pub struct DroneOptions {
    /// MAVLink connection string (`udpout:…`, `udpin:…`, `tcpout:…`, `serial:…`).
    pub mavlink: String,
    pub peer: SocketAddr,
    pub autopilot: Autopilot,
    pub config: Config,
    pub key: Key,
    /// Arm and take control without a pilot (SITL, or a field test that says so); from the
    /// ground the daemon then takes off itself.
    pub allow_arm: bool,
    /// Height above the deck [m] the daemon's own take-off climbs to (`None`: `safety.hs_m`).
    pub takeoff_height_m: Option<f64>,
    pub frames: Frames,
    /// Stop after this long even if not landed [s].
    pub timeout_s: f64,
    /// Give each QP a wall-time limit (off on a simulated clock, where solves take no time).
    pub solver_time_limit: bool,
    /// Run cascading outer solves in the driver loop instead of the blocking pool: on a
    /// simulated clock, where a solve takes no time, this keeps flights deterministic
    /// (tokio's paused clock does not wait for blocking tasks).
    pub inline_solves: bool,
    /// Flight folder for `drone.tlog` and `drone.decisions.jsonl`; `None`: no logs.
    pub log_dir: Option<std::path::PathBuf>,
    /// MAVLink 2 signing on the autopilot link; `None`: unsigned.
    pub signing: Option<crate::signing::LinkSigning>,
    /// Injected solver faults, windows [from, to) in s since start (SITL scenarios only).
    pub solver_faults: Vec<([f64; 2], crate::control::planner::SolverFault)>,
}

pub use crate::mission::phase::Phase;

/// What the daemon did.
#[derive(Clone, Debug, Serialize)]
pub struct DroneReport {
    pub phase: Phase,
    pub landed: bool,
    /// Time [s] since start at which the controller saw the drone at the landed height.
    pub landing_time_s: Option<f64>,
    /// Time [s] since start at which the MPC took control (the autopilot in the external
    /// mode, the drone airborne: after the take-off when there was one).
    pub active_since_s: Option<f64>,
    /// Time [s] since start at which the daemon's own take-off began, if it took off.
    pub takeoff_since_s: Option<f64>,
    /// What decided the landing: the drone at the landed height within the landing radius
    /// of a fresh boat estimate (`landed_distance_m` from it, `landed_boat_age_s` old).
    pub landed_distance_m: Option<f64>,
    pub landed_boat_age_s: Option<f64>,
    /// What confirmed contact with the deck: `autopilot_landed_state` (EXTENDED_SYS_STATE
    /// on ground), `stopped_at_deck` (own height ≤ contact height, no longer descending) or
    /// `timeout` (the touchdown phase ran out).
    pub contact_evidence: Option<&'static str>,
    /// Distance [m] from the boat's latest estimate at contact: `landed` also needs it within
    /// the landing radius.
    pub contact_distance_m: Option<f64>,
    pub setpoints_sent: u64,
    /// From each control tick's scheduled instant to its setpoint handed to the MAVLink
    /// socket [ms] (wake-up, solves and all the step does): p50, p99, max.
    pub setpoint_latency_ms: crate::review::Percentiles,
    pub steps: u64,
    pub solver_failures: u64,
    pub fallback_steps: u64,
    pub stale_telemetry_steps: u64,
    /// Level hover setpoints sent while telemetry was stale or unusable.
    pub hover_setpoints: u64,
    /// Telemetry samples refused as implausible (a jump no vehicle can make).
    pub implausible_telemetry: u64,
    pub mavlink_parse_errors: u64,
    /// What MAVLink signing signed, accepted and refused (`null` without signing).
    pub mavlink_signing: Option<crate::signing::SigningStats>,
    /// The autopilot parameters read at start (`mav::required_params`), as used.
    pub autopilot_params: std::collections::BTreeMap<String, f32>,
    /// Errors reading the peer socket (counted; the link's staleness is the failsafe).
    pub peer_socket_errors: u64,
    /// How the daemon ended and what it left the autopilot in (`mission::exit`).
    pub exit: Option<crate::mission::exit::ExitReport>,
    /// The autopilot locked onto and the MAVLink frames dropped as not its
    /// (`mission::telemetry`).
    pub vehicle_lock: crate::mission::telemetry::LockStats,
    /// STATUSTEXT sent to the autopilot for the operator, and dropped by the rate limit.
    pub statustext: crate::mission::status::StatusStats,
    /// Parameters the daemon flew with although the controller's model was identified at
    /// other values (`AutopilotParams::model_warnings`), one line each.
    pub autopilot_param_warnings: Vec<String>,
    /// Why the daemon refused to take control (a parameter the mapping cannot work with).
    pub refused: Option<String>,
    /// Why the daemon stopped asking for the external mode: the autopilot refused it or
    /// the pilot chose another mode (`mission::request`).
    pub external_mode_refused: Option<crate::mission::request::StopReason>,
    /// The downward rangefinder's correction of the height over the deck
    /// ([`crate::rangefinder`]); `null` when no reading was used.
    pub rangefinder: Option<crate::rangefinder::RangefinderReport>,
    /// Log records (`.tlog` frames, decision records) dropped because a log's writer thread
    /// fell behind (`crate::logsink`): the control loop never waits for a disk.
    pub log_records_dropped: u64,
    /// MAVLink frames written to the `.tlog` (0 without logs).
    pub tlog_frames: u64,
    pub link: LinkStats,
}

#[derive(Default)]
struct Telemetry {
    position: Option<(
        f64,
        mavlink::dialects::ardupilotmega::LOCAL_POSITION_NED_DATA,
    )>,
    /// The last ATTITUDE and when it came: stale like the position after
    /// [`TELEMETRY_STALE_AFTER_S`].
    attitude: Option<(f64, mavlink::dialects::ardupilotmega::ATTITUDE_DATA)>,
    mode: Option<Mode>,
    armed: bool,
    on_ground: bool,
    system_id: Option<u8>,
    /// The autopilot's local-frame origin, sent to the boat as the shared frame's.
    origin: Option<crate::mav::GeoOrigin>,
    params: mav::AutopilotParams,
    /// The downward rangefinder's correction of the height estimate, if there is one.
    deck_height: crate::rangefinder::DeckHeight,
}

/// Runs the drone daemon until landed, released, timed out or `shutdown`.
pub async fn run(
    opts: DroneOptions,
    peer_socket: UdpSocket,
    shutdown: CancellationToken,
) -> anyhow::Result<DroneReport> {
    // The controller's model of this autopilot's climb response ([profile.*]).
    let config = &opts.config.for_autopilot(opts.autopilot);
    info!(
        autopilot = ?opts.autopilot,
        tau_w_s = config.uav.tau_w_s,
        climb_delay_s = config.uav.climb_delay_s,
        "climb response model"
    );
    let params = ControlParams::new(
        config,
        DriverOptions {
            solver_time_limit: opts.solver_time_limit,
        },
    )?;
    let ts = params.ts;
    let mut uav = UavController::new(params)?;
    uav.warm_up();
    // The profile's defaults until the autopilot's own values are read (see `params_ready`).
    let mut thrust = ThrustProfile::new(opts.autopilot, config.uav.g_mps2);
    let clock = UnixClock::new();
    let tlog = flightlog::open_tlog(opts.log_dir.as_deref(), flightlog::DRONE_TLOG)?;
    let mut decisions = JsonLog::open(opts.log_dir.as_deref(), flightlog::DRONE_DECISIONS)?;
    let mut mav = MavIo::connect(
        &opts.mavlink,
        1,
        mav::ONBOARD_COMPUTER_COMPONENT,
        tlog,
        clock,
        opts.signing.as_ref().map(|s| s.signer()),
    )
    .await?;
    let start = tokio::time::Instant::now();
    let now_s = move || start.elapsed().as_secs_f64();
    let now_us = move || start.elapsed().as_micros() as i64;
    let geometry = crate::safety::SafetyGeometry::new(config);

    let unix_us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0);
    // The link agrees on the shared configuration, not on the drone's model of its autopilot.
    let mut link = PeerSession::new(opts.key.clone(), Role::Drone, &opts.config, unix_us);
    let mut tel = Telemetry::default();
    let mut phase = Phase::WaitingTelemetry;
    let mut report = DroneReport {
        phase,
        landed: false,
        landing_time_s: None,
        active_since_s: None,
        takeoff_since_s: None,
        landed_distance_m: None,
        landed_boat_age_s: None,
        contact_evidence: None,
        contact_distance_m: None,
        setpoints_sent: 0,
        setpoint_latency_ms: Default::default(),
        steps: 0,
        solver_failures: 0,
        fallback_steps: 0,
        stale_telemetry_steps: 0,
        hover_setpoints: 0,
        implausible_telemetry: 0,
        mavlink_parse_errors: 0,
        mavlink_signing: None,
        autopilot_params: Default::default(),
        autopilot_param_warnings: Vec::new(),
        peer_socket_errors: 0,
        exit: None,
        vehicle_lock: Default::default(),
        statustext: Default::default(),
        refused: None,
        external_mode_refused: None,
        rangefinder: None,
        tlog_frames: 0,
        log_records_dropped: 0,
        link: LinkStats::default(),
    };
    let mut control = tokio::time::interval(Duration::from_secs_f64(ts));
    control.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut slow = tokio::time::interval(Duration::from_millis(500));
    let mut last_heartbeat = -1.0;
    let mut last_mode_request = -1.0;
    // The stale-telemetry timer (mission::telemetry::TelemetryWatch).
    let mut watch = TelemetryWatch::default();
    let mut gate = TelemetryGate::default();
    let mut rate_requests = 0u32;
    // When the autopilot was first heard, and whether its parameters have been taken in.
    let mut first_heard_s: Option<f64> = None;
    let mut last_arm_notice = f64::NEG_INFINITY;
    let mut params_taken = false;
    let touchdown_attitude = crate::attitude::AttitudeParams::new(config);
    let mut buf = vec![0u8; 65_536];
    let takeoff_height = opts.takeoff_height_m.unwrap_or(config.safety.hs_m);
    let limits = Limits {
        landed_height_m: config.safety.landed_height_m,
        landing_radius_m: config.safety.dl_m,
        takeoff_height_m: takeoff_height,
    };
    // Whether the drone has been airborne under this daemon (or was when it first saw it).
    let mut airborne = false;
    // Whether the daemon has seen the vehicle disarmed: then it was on the ground, and once
    // armed it takes off before the MPC flies, whatever the height estimate says (PX4's
    // EKF can read a metre, climbing, in the second after boot: a CI run armed then, counted
    // the drone airborne and let the MPC fly it from the ground).
    let mut seen_disarmed = false;
    // Within the landing radius of the boat estimate at the last step (a downward
    // rangefinder then sees the deck).
    let mut over_deck = false;
    let mut latencies_ms: Vec<f64> = Vec::new();

    macro_rules! send_mav {
        ($msg:expr) => {{
            mav.send(&$msg).await;
        }};
    }

    let mut job: Option<tokio::task::JoinHandle<crate::control::planner::UavJobDone>> = None;
    // Why the loop ended (every `break` sets it), and the last usable height for the exit.
    let exit_cause: ExitCause;
    let mut lock = VehicleLock::new(opts.autopilot);
    let mut status = StatusTexts::default();
    let mut requests =
        ExternalModeRequests::new(opts.allow_arm || config.failsafe.keep_requesting_external_mode);
    // Failsafe episodes already told to the operator (one STATUSTEXT at each start).
    let (mut told_stale, mut told_peer_lost, mut told_fallback) = (false, false, false);
    let mut last_height: Option<f64> = None;
    loop {
        tokio::select! {
            biased;
            _ = shutdown.cancelled() => {
                info!("shutdown requested");
                exit_cause = ExitCause::Shutdown;
                break;
            }
            tick_at = control.tick() => {
                let t = now_s();
                report.steps += 1;
                while let Some((severity, text)) = status.poll(t) {
                    send_mav!(mav::statustext(severity, &text));
                }
                if !opts.solver_faults.is_empty() {
                    let fault = opts
                        .solver_faults
                        .iter()
                        .find(|([a, b], _)| t >= *a && t < *b)
                        .map(|(_, f)| *f);
                    uav.inject_solver_fault(fault);
                }
                let Some(sys) = tel.system_id else { continue };
                // The pilot took over: stop at once, whatever the telemetry (the HEARTBEAT
                // is all it takes; a stall must not keep the daemon commanding, and then
                // asking for a position hold over the pilot's choice).
                if phase::released(phase, tel.mode) {
                    warn!(mode = ?tel.mode, "autopilot left the external mode: releasing control");
                    set_phase(&mut phase, Phase::Released, t, &mut status);
                    exit_cause = ExitCause::PilotTookOver;
                    break;
                }
                // Position and attitude both fresh: an old attitude is stale telemetry too,
                // and a missing one is no heading.
                let fresh_attitude = tel.attitude.as_ref().filter(|(at, _)| t - at <= TELEMETRY_STALE_AFTER_S);
                let fresh = tel
                    .position
                    .as_ref()
                    .filter(|(at, _)| t - at <= TELEMETRY_STALE_AFTER_S)
                    .zip(fresh_attitude);
                let usable = fresh
                    .and_then(|((at, pos), (_, att))| {
                        mav::measurement(pos, att, &opts.frames)
                            .map(|m| dead_reckoned(m, t - at))
                    })
                    .and_then(|m| match gate.check(t, m) {
                        Verdict::Plausible => Some(m),
                        Verdict::Reset => {
                            warn!(h = m.vertical.h, px = m.planar.px, py = m.planar.py, "telemetry jumped and stayed there: accepting it as a position reset");
                            Some(m)
                        }
                        Verdict::Implausible => {
                            report.implausible_telemetry += 1;
                            if report.implausible_telemetry == 1 || report.implausible_telemetry.is_multiple_of(20) {
                                warn!(h = m.vertical.h, px = m.planar.px, py = m.planar.py, "implausible telemetry (a jump no vehicle can make): holding");
                            }
                            None
                        }
                    });
                // Telemetry fault while commanding: the autopilot would fly on with the last
                // setpoint (ArduPilot for GUID_TIMEOUT, 3 s; PX4 for COM_OF_LOSS_T), which may
                // be a descent. Hold instead: level, the last heading, climbing at
                // failsafe.telemetry_lost_climb_mps; after TELEMETRY_LOST_HANDOVER_S ask for the
                // autopilot's own position hold.
                match watch.on_step(t, phase, usable.is_some(), tel.mode, tel.armed) {
                    TelemetryAction::Fly | TelemetryAction::Wait => {}
                    TelemetryAction::HandOver => {
                        warn!(
                            stale_s = watch.stale_for_s(t),
                            "telemetry lost: handing over to the autopilot's position hold"
                        );
                        exit_cause = ExitCause::TelemetryLost;
                        set_phase(&mut phase, Phase::Released, t, &mut status);
                        break;
                    }
                    TelemetryAction::Hold => {
                        if let Some(hold) = uav.telemetry_hold(t, config.failsafe.telemetry_lost_climb_mps) {
                            send_mav!(mav::attitude_target(&hold, &thrust, sys, (t * 1e3) as u32));
                            latencies_ms.push(tick_at.elapsed().as_secs_f64() * 1e3);
                            report.setpoints_sent += 1;
                            report.hover_setpoints += 1;
                        }
                    }
                }
                if fresh.is_none() {
                    if phase != Phase::WaitingTelemetry {
                        if let Some(d) = decisions.as_mut() {
                            d.write(&DroneDecision {
                                k: report.steps,
                                t_s: t,
                                phase: phase.name().into(),
                                mode: "telemetry_stale".into(),
                                ..DroneDecision::default()
                            });
                        }
                        report.stale_telemetry_steps += 1;
                        if report.stale_telemetry_steps == 1 || report.stale_telemetry_steps.is_multiple_of(20) {
                            warn!("telemetry stale: holding level, climbing slowly");
                        }
                        if !told_stale {
                            told_stale = true;
                            status.say(MavSeverity::MAV_SEVERITY_WARNING, "telemetry stale: holding, climbing");
                        }
                    }
                    continue;
                }
                told_stale = false;
                let Some(mut m) = usable else {
                    report.stale_telemetry_steps += 1;
                    continue;
                };
                // Over the deck, a downward rangefinder corrects the autopilot's height.
                let (roll, pitch) = tel.attitude.as_ref().map_or((0.0, 0.0), |(_, a)| (a.roll.into(), a.pitch.into()));
                m.vertical.h = tel.deck_height.correct(t, m.vertical.h, roll, pitch, over_deck);
                last_height = Some(m.vertical.h);
                if phase == Phase::WaitingTelemetry {
                    set_phase(&mut phase, Phase::Streaming, t, &mut status);
                }
                // Airborne: armed, not reported on the ground, and up. A disarmed vehicle is on
                // the ground whatever its estimate says (PX4's EKF reads a metre of height
                // in its first second, before it converges).
                if !tel.armed && phase == Phase::Streaming {
                    seen_disarmed = true;
                }
                if !airborne && tel.armed && !tel.on_ground && m.vertical.h >= AIRBORNE_HEIGHT_M {
                    airborne = true;
                }
                match phase {
                    Phase::Done => {
                        exit_cause = ExitCause::Landed;
                        break;
                    }
                    Phase::Handover => {
                        if tel.mode != Some(Mode::Land) && t - last_mode_request > 1.0 {
                            last_mode_request = t;
                            send_mav!(Mode::Land.request(opts.autopilot, sys));
                        }
                        let landing_over = facts(&tel, &m, airborne, seen_disarmed);
                        if phase::decide(phase, &landing_over, &limits) == Decision::Done {
                            info!("autopilot reports the vehicle on the deck");
                            if tel.armed && opts.allow_arm {
                                send_mav!(mav::arm(sys, false));
                            }
                            set_phase(&mut phase, Phase::Done, t, &mut status);
                        }
                        continue;
                    }
                    _ => {}
                }
                let step_started = std::time::Instant::now();
                let mut step = uav.step(t, &m);
                // Telemetry late (a stall beginning; it is dead-reckoned until stale): stop
                // descending now, not once it is stale — a real ArduCopter needs a second
                // or more to turn a descent into a climb.
                let telemetry_age = tel.position.as_ref().map_or(0.0, |(at, _)| t - at);
                if telemetry_age > TELEMETRY_LATE_AFTER_S && step.command.w_des < 0.0 {
                    let c = UavCommand { w_des: 0.0, ..step.command };
                    replace_command(&mut step, &mut uav, c, &m, &touchdown_attitude);
                }
                // The last decimetre: the controller's horizontal commands, and a constant
                // gentle descent (half the touchdown limit) that no guard holds up, so the
                // deck is met well within the touchdown limit.
                if phase == Phase::Touchdown {
                    let c = UavCommand { w_des: 0.5 * config.uav.wmin_land_mps, ..step.command };
                    replace_command(&mut step, &mut uav, c, &m, &touchdown_attitude);
                }
                // On the ground before the take-off: level, asking to descend (nothing lifts
                // off); during the take-off: level, climbing. The MPC's commands wait until
                // the drone is up.
                // In the air before the thrust mapping's parameters are read (the autopilot
                // not yet in the external mode): level, holding height — a climb demand under
                // an unknown mapping could mean anything.
                let grounded = phase == Phase::Streaming && !airborne;
                let unmapped = phase == Phase::Streaming && !params_taken;
                if grounded || unmapped || phase == Phase::Takeoff {
                    let w_des = if grounded {
                        config.uav.wmin_mps
                    } else if unmapped {
                        0.0
                    } else {
                        TAKEOFF_CLIMB_MPS
                    };
                    let c = UavCommand { ax: 0.0, ay: 0.0, w_des };
                    replace_command(&mut step, &mut uav, c, &m, &touchdown_attitude);
                }
                for msg in std::iter::from_fn(|| uav.poll_transmit()) {
                    link.send(&msg);
                }
                if let Some(j) = uav.poll_job() {
                    if opts.inline_solves {
                        uav.handle_job_result(j.run());
                        for msg in std::iter::from_fn(|| uav.poll_transmit()) {
                            link.send(&msg);
                        }
                    } else {
                        job = Some(tokio::task::spawn_blocking(move || j.run()));
                    }
                }
                link.flush(&peer_socket, opts.peer).await;
                if report.steps.is_multiple_of(20) {
                    debug!(
                        t_s = t,
                        h = m.vertical.h,
                        w = m.vertical.w,
                        px = m.planar.px,
                        py = m.planar.py,
                        mode = ?step.report.mode,
                        plan_index = ?step.report.plan_index,
                        peer_age = ?step.report.peer_age_steps,
                        in_zone = step.report.stages_in_zone,
                        "control"
                    );
                }
                if let Some(why) = &step.report.failure {
                    warn!(t_s = t, mode = ?step.report.mode, reason = %why, "solve failed");
                }
                let fallback = matches!(step.report.mode, UavMode::Fallback);
                if fallback {
                    report.fallback_steps += 1;
                }
                if fallback && !told_fallback {
                    status.say(MavSeverity::MAV_SEVERITY_WARNING, "solve failed: following the last plan");
                }
                told_fallback = fallback;
                if step.report.peer_lost && !told_peer_lost {
                    status.say(MavSeverity::MAV_SEVERITY_WARNING, "boat link lost: climbing to safe height");
                }
                told_peer_lost = step.report.peer_lost;
                let setpoint = mav::attitude_target(&step.attitude, &thrust, sys, (t * 1e3) as u32);
                send_mav!(setpoint);
                latencies_ms.push(tick_at.elapsed().as_secs_f64() * 1e3);
                report.setpoints_sent += 1;
                if let Some(d) = decisions.as_mut() {
                    let own = flightlog::DroneState {
                        px: m.planar.px,
                        py: m.planar.py,
                        vx: m.planar.vx,
                        vy: m.planar.vy,
                        h: m.vertical.h,
                        w: m.vertical.w,
                    };
                    let distance = step.report.boat_estimate.map(|b| b.distance(&m.planar));
                    let a = &step.attitude;
                    d.write(&DroneDecision {
                        k: report.steps,
                        t_s: t,
                        phase: phase.name().into(),
                        own: Some(own),
                        setpoint: Some(flightlog::Setpoint {
                            roll_rad: a.roll_rad,
                            pitch_rad: a.pitch_rad,
                            heading_enu_rad: a.heading_enu_rad,
                            thrust: thrust.thrust(a),
                            tilt_limited: a.tilt_limited,
                        }),
                        distance_m: distance,
                        safety_margin_m: distance.map(|d| m.vertical.h - geometry.min_height(d)),
                        step_ms: step_started.elapsed().as_secs_f64() * 1e3,
                        ..DroneDecision::default()
                    }
                    .with_step(&step));
                }

                // The phase rules (mission::phase) on what is known now.
                let boat_fresh = step
                    .report
                    .peer_age_steps
                    .map(|l| l as f64 * ts)
                    .filter(|age| *age <= config.failsafe.peer_lost_after_s);
                let boat_distance = step.report.boat_estimate.map(|b| b.distance(&m.planar));
                over_deck = boat_distance.is_some_and(|d| d <= config.safety.dl_m);
                let now_known = Facts {
                    boat: boat_distance.zip(boat_fresh),
                    touchdown_for_s: report.landing_time_s.map_or(0.0, |since| t - since),
                    ..facts(&tel, &m, airborne, seen_disarmed)
                };
                let decision = phase::decide(phase, &now_known, &limits);
                if phase == Phase::Streaming && decision == Decision::Stay {
                    // External mode first, then arm (a disarmed vehicle can change mode;
                    // an armed one on the ground must not wait long for a climb demand).
                    if !params_taken {
                        // The thrust mapping depends on the autopilot's parameters: read
                        // them before taking control; without an answer, the defaults.
                        let waited = first_heard_s.is_some_and(|f| t - f >= PARAMS_WAIT_S);
                        let missing = tel.params.missing(opts.autopilot);
                        if missing.is_empty() || waited {
                            params_taken = true;
                            tel.params.apply(&mut thrust);
                            report.autopilot_params = tel.params.values.clone();
                            info!(params = ?tel.params.values, speed_up_mps = thrust.speed_up_mps, speed_dn_mps = thrust.speed_dn_mps, hover_thrust = thrust.hover_thrust, "autopilot parameters");
                            if !missing.is_empty() {
                                warn!(?missing, "autopilot parameters not read: flying with the profile's defaults for them");
                            }
                            for why in tel.params.model_warnings(opts.autopilot) {
                                warn!("autopilot parameter: {why}");
                                report.autopilot_param_warnings.push(why);
                            }
                            if let Some(why) = tel.params.refusal(opts.autopilot, config.timing.ts_s) {
                                warn!("refusing to take control: {why}");
                                status.say(MavSeverity::MAV_SEVERITY_CRITICAL, &format!("refused: {why}"));
                                report.refused = Some(why);
                                exit_cause = ExitCause::Refused;
                                break;
                            }
                        }
                    } else if report.setpoints_sent >= SETPOINTS_BEFORE_MODE_REQUEST {
                        if requests.due(t, tel.mode) {
                            send_mav!(Mode::External.request(opts.autopilot, sys));
                        } else if tel.mode == Some(Mode::External) && t - last_mode_request > 1.0 {
                            last_mode_request = t;
                            if opts.allow_arm {
                                send_mav!(mav::arm(sys, true));
                            } else if t - last_arm_notice >= 5.0 {
                                last_arm_notice = t;
                                info!("in the external mode, disarmed: waiting for the pilot to arm");
                            }
                        }
                        if let Some(why) = requests.stopped()
                            && report.external_mode_refused.is_none()
                        {
                            warn!(reason = ?why, "the pilot or the autopilot said no to the external mode: no more requests");
                            status.say(MavSeverity::MAV_SEVERITY_WARNING, "external mode refused: not asking again");
                            report.external_mode_refused = Some(why.clone());
                        }
                    }
                }
                match decision {
                    Decision::Stay | Decision::Done => {}
                    Decision::TakeOff => {
                        info!(target_m = takeoff_height, "taking off: level climb before the MPC flies");
                        report.takeoff_since_s = Some(t);
                        set_phase(&mut phase, Phase::Takeoff, t, &mut status);
                    }
                    Decision::Activate => {
                        report.active_since_s = Some(t);
                        set_phase(&mut phase, Phase::Active, t, &mut status);
                    }
                    // Landed: at the landed height, having been airborne, within the landing
                    // radius of a boat estimate that is not older than the lost-link limit.
                    Decision::Touchdown { distance_m: d, boat_age_s: age } => {
                        report.landed = true;
                        report.landing_time_s = Some(t);
                        report.landed_distance_m = Some(d);
                        report.landed_boat_age_s = Some(age);
                        info!(distance_m = d, boat_age_s = age, "at the landed height on the deck");
                        status.say(MavSeverity::MAV_SEVERITY_NOTICE, &format!("on deck {d:.2} m off centre"));
                        set_phase(&mut phase, Phase::Touchdown, t, &mut status);
                    }
                    // Contact: the autopilot says so, or the drone is at the deck and no
                    // longer descending; or the touchdown takes too long. Then the
                    // autopilot's own landing finishes (disarm). On the deck means within
                    // the landing radius of the boat's latest estimate at contact too.
                    Decision::Contact { evidence, on_deck, distance_m } => {
                        report.contact_distance_m = distance_m;
                        if on_deck {
                            info!(evidence, distance_m = ?distance_m, "deck contact");
                            status.say(MavSeverity::MAV_SEVERITY_NOTICE, &format!("contact ({evidence}): LAND"));
                        } else {
                            report.landed = false;
                            warn!(evidence, distance_m = ?distance_m, "contact off the deck: not landed");
                            status.say(MavSeverity::MAV_SEVERITY_CRITICAL, "contact off the deck: LAND");
                        }
                        report.contact_evidence = Some(evidence);
                        // The boat holds its course until now: the drone's last steps need
                        // fresh boat data.
                        link.send_finished(true);
                        link.flush(&peer_socket, opts.peer).await;
                        last_mode_request = t;
                        send_mav!(Mode::Land.request(opts.autopilot, sys));
                        set_phase(&mut phase, Phase::Handover, t, &mut status);
                    }
                }
            }
            _ = slow.tick() => {
                if let Some(d) = decisions.as_mut() {
                    d.flush();
                }
                link.handle_timer(now_us());
                if let Some(o) = tel.origin {
                    link.send_origin(o);
                }
                link.flush(&peer_socket, opts.peer).await;
                let t = now_s();
                if t - last_heartbeat >= 1.0 {
                    last_heartbeat = t;
                    send_mav!(mav::onboard_heartbeat());
                    if let Some(sys) = tel.system_id {
                        first_heard_s.get_or_insert(t);
                        if !params_taken {
                            for name in tel.params.missing(opts.autopilot) {
                                send_mav!(mav::param_request_read(sys, name));
                            }
                        }
                        if tel.origin.is_none() {
                            send_mav!(mav::request_message(sys, mav::GPS_GLOBAL_ORIGIN_ID));
                        }
                        // Ask in the first seconds whatever comes (a stream at the right rate
                        // may be someone else's request), then again each second while the
                        // rates are wrong: a request can be lost, an autopilot can restart.
                        rate_requests += 1;
                        if rate_requests <= 3 || tel.position.as_ref().is_none_or(|(at, _)| t - at > 2.0 / TELEMETRY_RATE_HZ) {
                            send_mav!(mav::set_message_interval(sys, 32, TELEMETRY_RATE_HZ));
                            send_mav!(mav::set_message_interval(sys, 30, TELEMETRY_RATE_HZ));
                            send_mav!(mav::set_message_interval(sys, mav::EXTENDED_SYS_STATE_ID, LANDED_STATE_RATE_HZ));
                        }
                    }
                }
                if t > opts.timeout_s {
                    warn!("mission timeout after {t:.1} s");
                    exit_cause = ExitCause::MissionTimeout;
                    break;
                }
            }
            // Cascading: an outer solve finished on the blocking pool.
            done = async { job.as_mut().expect("guarded by the condition").await }, if job.is_some() => {
                job = None;
                let done = match done {
                    Ok(done) => done,
                    Err(e) => {
                        error!(error = %e, "the outer solve's task failed");
                        exit_cause = ExitCause::Failure;
                        break;
                    }
                };
                uav.handle_job_result(done);
                for msg in std::iter::from_fn(|| uav.poll_transmit()) {
                    link.send(&msg);
                }
                link.flush(&peer_socket, opts.peer).await;
            }
            item = mav.recv() => {
                match item {
                    Some(Inbound::Message { system_id, component_id, message }) => {
                        if take_in(&mut lock, system_id, component_id, &message, &mut mav) {
                            // Before control, the answers to the external-mode requests.
                            let streaming = phase == Phase::Streaming;
                            if let (true, MavMessage::COMMAND_ACK(a)) = (streaming, &message)
                                && a.command == mavlink::dialects::ardupilotmega::MavCmd::MAV_CMD_DO_SET_MODE
                            {
                                requests.handle_ack(a.result);
                            }
                            let heartbeat = matches!(message, MavMessage::HEARTBEAT(_));
                            on_mavlink(system_id, message, now_s(), &mut tel, opts.autopilot);
                            if streaming && heartbeat {
                                requests.handle_mode(tel.mode);
                            }
                        }
                    }
                    Some(Inbound::Error(e)) => {
                        report.mavlink_parse_errors += 1;
                        debug!(error = %e, "MAVLink read error");
                    }
                    Some(Inbound::Rejected { system_id, message_id, reason }) => {
                        mav.log_rejected(system_id, message_id, reason);
                    }
                    None => {
                        error!("MAVLink connection closed");
                        exit_cause = ExitCause::MavlinkClosed;
                        break;
                    }
                }
            }
            r = peer_socket.recv_from(&mut buf) => {
                let n = match r {
                    Ok((n, _)) => n,
                    Err(e) => {
                        super::note_peer_socket_error(&mut report.peer_socket_errors, &e);
                        continue;
                    }
                };
                match link.handle_datagram(now_us(), &buf[..n]) {
                    Ok(Incoming::Control(m)) => uav.handle_peer(m),
                    Ok(_) => {}
                    Err(e) => debug!(error = %e, "peer datagram rejected"),
                }
                link.flush(&peer_socket, opts.peer).await;
            }
        }
    }
    // Every way out: leave the autopilot in a mode that flies itself (mission::exit).
    let vehicle = VehicleAtExit {
        mode: tel.mode,
        armed: tel.armed,
        over_deck,
        height_m: last_height,
    };
    let mut exit = ExitHandover::new(
        exit_cause,
        &vehicle,
        config.failsafe.exit_land_below_m,
        ts,
        exit_cause != ExitCause::MavlinkClosed,
        now_s(),
    );
    if let (Some(sys), false) = (tel.system_id, exit.is_done()) {
        warn!(
            cause = exit_cause.name(),
            "leaving the vehicle to the autopilot"
        );
        let asked = exit
            .report(opts.autopilot)
            .mode_requested
            .unwrap_or_default();
        status.say(
            MavSeverity::MAV_SEVERITY_WARNING,
            &format!("exit {}: {asked}", exit_cause.name()),
        );
        loop {
            let t = now_s();
            while let Some((severity, text)) = status.poll(t) {
                send_mav!(mav::statustext(severity, &text));
            }
            while let Some(action) = exit.poll_action(t) {
                match action {
                    ExitAction::RequestMode(m) => send_mav!(m.request(opts.autopilot, sys)),
                    ExitAction::HoldSetpoint => {
                        if let Some(hold) = uav.telemetry_hold(t, 0.0) {
                            send_mav!(mav::attitude_target(&hold, &thrust, sys, (t * 1e3) as u32));
                            report.setpoints_sent += 1;
                            report.hover_setpoints += 1;
                        }
                    }
                }
            }
            let Some(next) = exit.poll_timeout() else {
                break;
            };
            let wake = start + Duration::from_secs_f64(next.max(t));
            tokio::select! {
                biased;
                _ = tokio::time::sleep_until(wake) => {}
                item = mav.recv() => match item {
                    Some(Inbound::Message { system_id, component_id, message }) => {
                        if take_in(&mut lock, system_id, component_id, &message, &mut mav) {
                            let heartbeat = matches!(message, MavMessage::HEARTBEAT(_));
                            on_mavlink(system_id, message, now_s(), &mut tel, opts.autopilot);
                            if heartbeat {
                                exit.handle_heartbeat(now_s(), tel.mode);
                            }
                        }
                    }
                    Some(_) => {}
                    None => break,
                },
            }
        }
    }
    // What is still queued for the operator (a refusal, the last phase) goes out on every
    // exit, commanding or not, while the link is there.
    if exit_cause != ExitCause::MavlinkClosed {
        while let Some((severity, text)) = status.poll(now_s()) {
            send_mav!(mav::statustext(severity, &text));
        }
    }
    let exit = exit.report(opts.autopilot);
    match exit.outcome {
        ExitOutcome::Confirmed => {
            info!(cause = exit.cause.name(), mode = ?exit.mode_requested, after_s = ?exit.after_s, "the autopilot took over")
        }
        ExitOutcome::NotCommanding => info!(
            cause = exit.cause.name(),
            "exit: the vehicle was not under the daemon's control"
        ),
        ExitOutcome::PilotChose => {
            info!(cause = exit.cause.name(), mode = ?tel.mode, "exit: the pilot chose a mode")
        }
        ExitOutcome::Unconfirmed | ExitOutcome::LinkClosed => {
            error!(cause = exit.cause.name(), mode = ?exit.mode_requested, outcome = ?exit.outcome, "exit: the autopilot's hand-over mode was not confirmed")
        }
    }
    report.exit = Some(exit);
    report.statustext = status.stats().clone();
    report.vehicle_lock = lock.stats().clone();
    report.setpoint_latency_ms = crate::review::Percentiles::of(&latencies_ms);
    report.tlog_frames = mav.logged_frames();
    report.log_records_dropped = mav.dropped_log_frames();
    report.rangefinder = tel.deck_height.report();
    report.mavlink_signing = mav.signing_stats();
    mav.close().await;
    if let Some(d) = decisions.take() {
        report.log_records_dropped += close_log(d).await;
    }
    report.phase = phase;
    report.solver_failures = uav.failures();
    report.link = link.stats.clone();
    Ok(report)
}

/// Closes a decision log off the runtime's threads (the writer is joined): records dropped.
pub(crate) async fn close_log(log: JsonLog) -> u64 {
    let stats = tokio::task::spawn_blocking(move || log.close()).await;
    match stats {
        Ok(s) => {
            if let Some(e) = &s.error {
                warn!(error = %e, "a decision log could not be written in full");
            }
            s.dropped
        }
        Err(_) => 0,
    }
}

/// Whether a frame is the locked vehicle's (`mission::telemetry`): locks on the first
/// acceptable HEARTBEAT (and points the link at it), names a refused one now and then.
fn take_in(
    lock: &mut VehicleLock,
    system_id: u32,
    component_id: u8,
    message: &MavMessage,
    mav: &mut MavIo,
) -> bool {
    match lock.check(system_id, component_id, message) {
        telemetry::Verdict::Take => true,
        telemetry::Verdict::Locked(id) => {
            info!(system_id = id, "locked onto the autopilot");
            mav.set_system_id(id);
            true
        }
        telemetry::Verdict::Foreign => false,
        telemetry::Verdict::Refused(why) => {
            let n = lock.stats().refused_heartbeats;
            if n == 1 || n.is_multiple_of(30) {
                warn!(system_id, reason = ?why, count = n, "HEARTBEAT from an autopilot this profile cannot fly: ignored (check --autopilot)");
            }
            false
        }
    }
}

/// Fuzzing entry for the MAVLink input path: frames parsed from `bytes` as the reader task
/// does (MAVLink 1 and 2, CRC-checked), each message folded into the daemon's telemetry, and
/// the telemetry turned into a measurement and passed through the gate, as a control step
/// would. Must never panic, whatever the bytes.
#[doc(hidden)]
pub fn fuzz_mavlink_input(bytes: &[u8]) {
    use mavlink::Message;
    let mut tel = Telemetry::default();
    let mut gate = TelemetryGate::default();
    let mut lock = VehicleLock::new(Autopilot::Ardupilot);
    let frames = Frames {
        origin_enu_m: [0.0; 3],
        deck_height_m: 0.0,
    };
    let mut reader = mavlink::MavlinkReader::new(bytes);
    // Signed frames go through the signature and replay checks (unsigned ones are let
    // through, as with --mavlink-accept-unsigned, so that parsing is reached too).
    let mut signer =
        crate::signing::Signer::new(crate::signing::SigningKey::from_bytes([0x5a; 32]), 0, false);
    let mut t = 0.0;
    for _ in 0..1000 {
        let raw = match reader.read_any_raw_message::<MavMessage>() {
            Ok(raw) => raw,
            Err(mavlink::error::MessageReadError::Io(_)) => break,
            Err(_) => continue,
        };
        if signer.check(&raw).is_err() {
            continue;
        }
        if let Ok(msg) = MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
            let verdict = lock.check(raw.system_id(), raw.component_id(), &msg);
            if matches!(
                verdict,
                telemetry::Verdict::Take | telemetry::Verdict::Locked(_)
            ) {
                on_mavlink(raw.system_id(), msg, t, &mut tel, Autopilot::Ardupilot);
            }
        }
        t += 0.05;
        if let Some((_, pos)) = &tel.position
            && let Some((_, att)) = &tel.attitude
            && let Some(m) = mav::measurement(pos, att, &frames)
        {
            let _ = gate.check(t, dead_reckoned(m, 0.01));
        }
    }
}

/// The driver's own command in place of the step's (take-off, touchdown, a late sample):
/// the attitude recomputed for it at the step's heading, and the controller told what is
/// really on its way through the climb delay.
fn replace_command(
    step: &mut crate::control::uav::UavStep,
    uav: &mut UavController,
    command: UavCommand,
    m: &UavMeasurement,
    params: &crate::attitude::AttitudeParams,
) {
    step.command = command;
    uav.replace_command(&command);
    step.attitude = crate::attitude::command_angles(
        command.ax,
        command.ay,
        command.w_des,
        m.vertical.w,
        step.attitude.heading_enu_rad,
        params,
    );
}

/// `m` moved on by `age_s` (at most the stale limit) with its own velocity: telemetry is a
/// sample from the past, and at 5 Hz (or during a short stall) the difference matters.
fn dead_reckoned(m: UavMeasurement, age_s: f64) -> UavMeasurement {
    moved_on(m, age_s.clamp(0.0, TELEMETRY_STALE_AFTER_S))
}

/// `m` moved on by `dt` with its own velocity.
fn moved_on(mut m: UavMeasurement, dt: f64) -> UavMeasurement {
    m.planar.px += m.planar.vx * dt;
    m.planar.py += m.planar.vy * dt;
    m.vertical.h += m.vertical.w * dt;
    m
}

/// What the telemetry gate makes of a sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Verdict {
    Plausible,
    /// Implausible at first, but consistent with itself for [`RESET_AFTER_S`]: the
    /// estimator's origin moved (an EKF reset), and the controller must follow.
    Reset,
    Implausible,
}

/// Rejects telemetry that jumps further from the last accepted sample than the vehicle could
/// have flown (its velocity plus 10 m/s² either way, and 2 m of noise).
#[derive(Default)]
struct TelemetryGate {
    last: Option<(f64, UavMeasurement)>,
    /// Since when samples have been refused, and the first refused one.
    refusing: Option<(f64, UavMeasurement)>,
}

/// Refused samples that agree with one another this long are a reset [s].
const RESET_AFTER_S: f64 = 1.0;

impl TelemetryGate {
    fn consistent(a: (f64, UavMeasurement), t: f64, m: &UavMeasurement) -> bool {
        let (t0, p) = a;
        let dt = (t - t0).max(0.0);
        let predicted = moved_on(p, dt);
        let dp = ((m.planar.px - predicted.planar.px).powi(2)
            + (m.planar.py - predicted.planar.py).powi(2)
            + (m.vertical.h - predicted.vertical.h).powi(2))
        .sqrt();
        let dv = ((m.planar.vx - p.planar.vx).powi(2)
            + (m.planar.vy - p.planar.vy).powi(2)
            + (m.vertical.w - p.vertical.w).powi(2))
        .sqrt();
        dp <= 2.0 + 5.0 * dt * dt + 2.0 * dt && dv <= 2.0 + 10.0 * dt
    }

    fn check(&mut self, t: f64, m: UavMeasurement) -> Verdict {
        let Some(last) = self.last else {
            self.last = Some((t, m));
            return Verdict::Plausible;
        };
        if Self::consistent(last, t, &m) {
            self.last = Some((t, m));
            self.refusing = None;
            return Verdict::Plausible;
        }
        match self.refusing {
            Some(first) if Self::consistent(first, t, &m) => {
                if t - first.0 >= RESET_AFTER_S {
                    self.last = Some((t, m));
                    self.refusing = None;
                    Verdict::Reset
                } else {
                    Verdict::Implausible
                }
            }
            _ => {
                self.refusing = Some((t, m));
                Verdict::Implausible
            }
        }
    }
}

/// What the phase rules need, from the telemetry and the measurement (no boat yet).
fn facts(tel: &Telemetry, m: &UavMeasurement, airborne: bool, seen_disarmed: bool) -> Facts {
    Facts {
        mode: tel.mode,
        armed: tel.armed,
        on_ground: tel.on_ground,
        airborne,
        seen_disarmed,
        h_m: m.vertical.h,
        w_mps: m.vertical.w,
        boat: None,
        touchdown_for_s: 0.0,
    }
}

/// Moves to `next`, logged and told to the operator (STATUSTEXT).
fn set_phase(phase: &mut Phase, next: Phase, t: f64, status: &mut StatusTexts) {
    if *phase != next {
        info!(from = ?*phase, to = ?next, t_s = t, "phase");
        let severity = match next {
            Phase::Released => MavSeverity::MAV_SEVERITY_WARNING,
            Phase::WaitingTelemetry | Phase::Streaming => MavSeverity::MAV_SEVERITY_INFO,
            _ => MavSeverity::MAV_SEVERITY_NOTICE,
        };
        status.say(severity, &format!("phase {}", next.name()));
        *phase = next;
    }
}

fn on_mavlink(sys: u32, msg: MavMessage, t: f64, tel: &mut Telemetry, autopilot: Autopilot) {
    match msg {
        MavMessage::HEARTBEAT(h) => {
            // Only autopilots: our own kind (onboard controllers, GCS) carry no vehicle state.
            if h.autopilot == mavlink::dialects::ardupilotmega::MavAutopilot::MAV_AUTOPILOT_INVALID
            {
                return;
            }
            if tel.system_id.is_none() {
                info!("autopilot heartbeat received");
            }
            match u8::try_from(sys) {
                Ok(id) => tel.system_id = Some(id),
                Err(_) => return,
            }
            tel.mode = Some(Mode::of(autopilot, h.custom_mode));
            tel.armed = h
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        }
        MavMessage::LOCAL_POSITION_NED(p) => tel.position = Some((t, p)),
        MavMessage::ATTITUDE(a) => tel.attitude = Some((t, a)),
        MavMessage::GPS_GLOBAL_ORIGIN(o) => {
            let origin = crate::mav::GeoOrigin {
                lat_e7: o.latitude,
                lon_e7: o.longitude,
                alt_mm: o.altitude,
            };
            if origin.is_valid() && tel.origin != Some(origin) {
                info!(?origin, "autopilot frame origin");
                tel.origin = Some(origin);
            }
        }
        MavMessage::PARAM_VALUE(p) => {
            // Only what the daemon asked for (autopilots also send others unasked).
            let name = mav::param_name(&p.param_id.to_vec());
            if mav::required_params(autopilot).contains(&name.as_str()) {
                tel.params.record(name, p.param_value);
            }
        }
        MavMessage::EXTENDED_SYS_STATE(e) => {
            tel.on_ground = e.landed_state == MavLandedState::MAV_LANDED_STATE_ON_GROUND;
        }
        MavMessage::DISTANCE_SENSOR(d) => tel.deck_height.on_reading(
            t,
            d.current_distance,
            d.min_distance,
            d.max_distance,
            d.orientation == mavlink::dialects::ardupilotmega::MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
        ),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::{PlanarState, VerticalState};

    fn at(px: f64, vx: f64, h: f64, w: f64) -> UavMeasurement {
        UavMeasurement {
            planar: PlanarState::new(px, 0.0, vx, 0.0),
            vertical: VerticalState { h, w },
            heading_enu_rad: 0.0,
        }
    }

    #[test]
    fn telemetry_is_moved_on_by_its_age_but_no_further_than_the_stale_limit() {
        let m = dead_reckoned(at(10.0, 2.0, 5.0, -0.5), 0.1);
        assert!((m.planar.px - 10.2).abs() < 1e-12);
        assert!((m.vertical.h - 4.95).abs() < 1e-12);
        let far = dead_reckoned(at(10.0, 2.0, 5.0, -0.5), 60.0);
        assert!((far.planar.px - (10.0 + 2.0 * TELEMETRY_STALE_AFTER_S)).abs() < 1e-12);
        assert_eq!(
            dead_reckoned(at(1.0, 1.0, 1.0, 1.0), -1.0),
            at(1.0, 1.0, 1.0, 1.0)
        );
    }

    #[test]
    fn the_gate_passes_flight_refuses_jumps_and_follows_a_lasting_reset() {
        let mut g = TelemetryGate::default();
        // Flying east at 5 m/s, sampled at 20 Hz.
        for k in 0..40 {
            let t = k as f64 * 0.05;
            assert_eq!(
                g.check(t, at(5.0 * t, 5.0, 5.0, 0.0)),
                Verdict::Plausible,
                "k {k}"
            );
        }
        // A 10 km jump for half a second: refused, then the old track is accepted again.
        for k in 40..50 {
            let t = k as f64 * 0.05;
            assert_eq!(
                g.check(t, at(10_000.0, 5.0, 5.0, 0.0)),
                Verdict::Implausible
            );
        }
        assert_eq!(g.check(2.5, at(12.5, 5.0, 5.0, 0.0)), Verdict::Plausible);
        // A 30 m jump that stays (an estimator reset): refused for a second, then followed.
        let mut verdicts = Vec::new();
        for k in 51..90 {
            let t = k as f64 * 0.05;
            verdicts.push(g.check(t, at(30.0 + 5.0 * t, 5.0, 5.0, 0.0)));
        }
        assert_eq!(verdicts[0], Verdict::Implausible);
        assert_eq!(verdicts.iter().filter(|v| **v == Verdict::Reset).count(), 1);
        assert_eq!(*verdicts.last().unwrap(), Verdict::Plausible);
        let first_accepted = verdicts
            .iter()
            .position(|v| *v != Verdict::Implausible)
            .unwrap();
        assert_eq!(
            first_accepted, 20,
            "accepted after {first_accepted} samples"
        );
        // Velocity that jumps by 50 m/s is refused too.
        assert_eq!(
            g.check(4.55, at(30.0 + 5.0 * 4.55, 55.0, 5.0, 0.0)),
            Verdict::Implausible
        );
    }
}
