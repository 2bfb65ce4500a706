//! The boat daemon: its half of the landing control, over UDP to the drone daemon.
//!
//! Two plants:
//! - **Simulated hull** (default, as in the thesis, whose boat was simulated): the
//!   acceleration command drives [`HullState`], which turns toward it and thrusts along its
//!   heading. Its positions are in the shared frame directly.
//! - **A boat autopilot over MAVLink** (`--mavlink`, ArduRover): telemetry from
//!   LOCAL_POSITION_NED; the acceleration command a is sent in GUIDED as the velocity
//!   target `v + a·τ` (SET_POSITION_TARGET_LOCAL_NED, velocity only, acceleration masked
//!   out as Rover requires), τ = `boat_autopilot.velocity_tau_s`.
//!
//! The shared frame is the drone autopilot's local frame: the drone sends its origin
//! (GPS_GLOBAL_ORIGIN) over the link, and the boat adds the offset of its own autopilot's
//! origin from it to every position. Until both origins are known the boat does not take
//! part (it could not say where it is).
//!
//! Mode policy with `--mavlink`: the daemon arms and asks for GUIDED only with
//! `--allow-arm`; otherwise it waits for the pilot to do so. Once it has commanded, the pilot
//! leaving GUIDED releases the boat for good: no more targets, but the boat keeps sending
//! its state and plans so that the drone can still land on a boat steered by hand.
//! Telemetry older than 0.5 s: no targets (Rover stops by its guided timeout) and nothing
//! sent to the drone, whose lost-link failsafe then climbs and holds.

use std::net::SocketAddr;
use std::time::Duration;

use mavlink::dialects::ardupilotmega::{MavAutopilot, MavMessage, MavModeFlag};
use nalgebra::Vector3;
use serde::Serialize;
use tokio::net::UdpSocket;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;
use tracing::{debug, info, warn};

use super::flightlog::{self, BoatDecision, JsonLog};
use super::mavio::{Inbound, MavIo, UnixClock};
use super::peer::{Incoming, LinkStats, PeerSession};
use crate::config::Config;
use crate::control::usv::UsvController;
use crate::control::{ControlParams, DriverOptions};
use crate::mav::{self, GeoOrigin, enu_to_ned, ned_to_enu};
use crate::mission::exit::ExitCause;
use crate::plan::PlanarState;
use crate::sitl::plant::{HullParams, HullState, Surface};
use crate::wire::{Key, Role};

/// Boat telemetry older than this stops the velocity targets [s].
pub const TELEMETRY_STALE_AFTER_S: f64 = 0.5;
/// Telemetry rate asked of the boat autopilot [Hz].
pub const TELEMETRY_RATE_HZ: f64 = 20.0;

/// How the daemon is run.
#[derive(Clone, Debug)]
pub struct BoatOptions {
    pub peer: SocketAddr,
    pub config: Config,
    pub key: Key,
    /// Simulated hull's start: ENU position [m], velocity [m/s], heading (ENU yaw) [rad].
    pub position_m: [f64; 2],
    pub velocity_mps: [f64; 2],
    pub heading_enu_rad: f64,
    pub deck_height_m: f64,
    pub deck_radius_m: f64,
    pub timeout_s: f64,
    /// Give each QP a wall-time limit (off on a simulated clock, where solves take no time).
    pub solver_time_limit: bool,
    /// Run cascading outer solves in the driver loop instead of the blocking pool: on a
    /// simulated clock, where a solve takes no time, this keeps flights deterministic
    /// (tokio's paused clock does not wait for blocking tasks).
    pub inline_solves: bool,
    /// Flight folder for `boat.decisions.jsonl` (and `boat.tlog`); `None`: no logs.
    pub log_dir: Option<std::path::PathBuf>,
    /// A boat autopilot's MAVLink connection string instead of the simulated hull.
    pub mavlink: Option<String>,
    /// With `mavlink`: arm and switch to GUIDED without a pilot.
    pub allow_arm: bool,
    /// With `mavlink`: MAVLink 2 signing on the boat autopilot link; `None`: unsigned.
    pub signing: Option<crate::signing::LinkSigning>,
}

/// What the daemon did. Field names are a stable interface (`usv --json`).
#[derive(Clone, Debug, Default, Serialize)]
pub struct BoatReport {
    pub steps: u64,
    pub solver_failures: u64,
    pub finished: bool,
    /// With `--mavlink`: velocity targets sent, steps without fresh telemetry, whether the
    /// pilot took the boat back.
    pub targets_sent: u64,
    pub stale_telemetry_steps: u64,
    pub released: bool,
    pub mavlink_parse_errors: u64,
    /// With `--mavlink` and signing: what it signed, accepted and refused.
    pub mavlink_signing: Option<crate::signing::SigningStats>,
    pub link: LinkStats,
    /// Errors reading the peer socket (counted; the drone's staleness is the failsafe).
    pub peer_socket_errors: u64,
    /// Decision records (and with `--mavlink`, `.tlog` frames) dropped because a log's writer
    /// thread fell behind (`crate::logsink`).
    pub log_records_dropped: u64,
    /// Why the daemon stopped (`peer_finished`, `shutdown`, `mission_timeout`,
    /// `mavlink_closed`, `failure`); with `--mavlink`, a boat it was driving is left in HOLD.
    pub exit_cause: Option<ExitCause>,
}

/// What the boat autopilot told us.
#[derive(Default)]
struct BoatTelemetry {
    system_id: Option<u8>,
    position: Option<(f64, [f64; 4])>,
    origin: Option<GeoOrigin>,
    guided: bool,
    armed: bool,
}

/// The plant the commands go to.
enum Plant {
    Hull {
        hull: HullState,
        params: HullParams,
        deck: Option<watch::Sender<Surface>>,
        last_t: f64,
    },
    Autopilot {
        mav: Box<MavIo>,
        tel: BoatTelemetry,
        commanding: bool,
        released: bool,
        last_request: f64,
    },
}

/// Runs until the drone says it is finished, timeout or `shutdown`. `deck` (if given)
/// publishes a simulated hull's true state for a simulator.
pub async fn run(
    opts: BoatOptions,
    socket: UdpSocket,
    deck: Option<watch::Sender<Surface>>,
    shutdown: CancellationToken,
) -> anyhow::Result<BoatReport> {
    let config = &opts.config;
    let params = ControlParams::new(
        config,
        DriverOptions {
            solver_time_limit: opts.solver_time_limit,
        },
    )?;
    let ts = params.ts;
    let drag = config.usv.kdb_per_s;
    let tau = config.boat_autopilot.velocity_tau_s;
    let vmax = config.usv.vmax_mps;
    let mut usv = UsvController::new(params)?;
    usv.warm_up();
    let clock = UnixClock::new();
    let mut plant = match &opts.mavlink {
        None => {
            let pos = enu_to_ned([opts.position_m[0], opts.position_m[1], 0.0]);
            let vel = enu_to_ned([opts.velocity_mps[0], opts.velocity_mps[1], 0.0]);
            Plant::Hull {
                hull: HullState {
                    pos: Vector3::from(pos),
                    vel: Vector3::from(vel),
                    heading: mav::yaw_ned_enu(opts.heading_enu_rad),
                    heading_rate: 0.0,
                },
                params: HullParams::new(config),
                deck,
                last_t: 0.0,
            }
        }
        Some(address) => {
            let tlog = flightlog::open_tlog(opts.log_dir.as_deref(), flightlog::BOAT_TLOG)?;
            let signer = opts.signing.as_ref().map(|s| s.signer());
            let mav = MavIo::connect(
                address,
                1,
                mav::ONBOARD_COMPUTER_COMPONENT,
                tlog,
                clock,
                signer,
            )
            .await?;
            Plant::Autopilot {
                mav: Box::new(mav),
                tel: BoatTelemetry::default(),
                commanding: false,
                released: false,
                last_request: -10.0,
            }
        }
    };
    let mut decisions = JsonLog::open(opts.log_dir.as_deref(), flightlog::BOAT_DECISIONS)?;
    let start = tokio::time::Instant::now();
    let now_s = move || start.elapsed().as_secs_f64();
    let now_us = move || start.elapsed().as_micros() as i64;
    let mut link = PeerSession::new(opts.key.clone(), Role::Boat, config, clock.now_us());
    let mut report = BoatReport::default();
    let mut control = tokio::time::interval(Duration::from_secs_f64(ts));
    control.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut slow = tokio::time::interval(Duration::from_millis(500));
    let mut buf = vec![0u8; 65_536];
    let mut command = [0.0f64; 2];
    // The shared frame's origin (the drone's), from the link.
    let mut shared_origin: Option<GeoOrigin> = None;
    let mut last_heartbeat = -1.0;
    if let Plant::Hull { hull, deck, .. } = &plant {
        publish(deck.as_ref(), hull, &opts);
    }

    let mut job: Option<tokio::task::JoinHandle<crate::control::planner::UsvJobDone>> = None;
    loop {
        tokio::select! {
            biased;
            _ = shutdown.cancelled() => {
                info!("shutdown requested");
                report.exit_cause = Some(ExitCause::Shutdown);
                break;
            }
            _ = control.tick() => {
                let t = now_s();
                report.steps += 1;
                // The boat's state in the shared frame, if it can be known.
                let own = match &mut plant {
                    Plant::Hull { hull, params, deck, last_t } => {
                        // The simulated hull runs at 1 ms between control steps.
                        let mut left = t - *last_t;
                        *last_t = t;
                        let a_ned = enu_to_ned([command[0], command[1], 0.0]);
                        while left > 0.0 {
                            let dt = left.min(1e-3);
                            hull.step(params, [a_ned[0], a_ned[1]], dt);
                            left -= dt;
                        }
                        publish(deck.as_ref(), hull, &opts);
                        let p = ned_to_enu([hull.pos.x, hull.pos.y, 0.0]);
                        let v = ned_to_enu([hull.vel.x, hull.vel.y, 0.0]);
                        Some(PlanarState::new(p[0], p[1], v[0], v[1]))
                    }
                    Plant::Autopilot { tel, .. } => {
                        let fresh = tel.position.filter(|(at, _)| t - at <= TELEMETRY_STALE_AFTER_S);
                        match (fresh, tel.origin, shared_origin) {
                            (Some((_, [px, py, vx, vy])), Some(own_origin), Some(shared)) => {
                                let off = shared.enu_of(&own_origin);
                                Some(PlanarState::new(px + off[0], py + off[1], vx, vy))
                            }
                            (None, ..) if tel.position.is_some() => {
                                report.stale_telemetry_steps += 1;
                                if report.stale_telemetry_steps == 1
                                    || report.stale_telemetry_steps.is_multiple_of(20)
                                {
                                    warn!("boat telemetry stale: not commanding, not reporting");
                                }
                                None
                            }
                            _ => None, // no telemetry yet, or an origin still unknown
                        }
                    }
                };
                let Some(own) = own.filter(|_| link.ready()) else { continue };
                let step_started = std::time::Instant::now();
                let step = usv.step(t, &own);
                command = step.command;
                if let Some(why) = &step.report.failure {
                    warn!(t_s = t, mode = ?step.report.mode, reason = %why, "boat solve failed");
                }
                let mut record = BoatDecision::of(t, own, &step, step_started.elapsed().as_secs_f64() * 1e3);
                if let Plant::Autopilot { mav, tel, commanding, released, last_request } = &mut plant
                    && let Some(sys) = tel.system_id
                {
                    if *commanding && !tel.guided && !*released {
                        warn!("boat autopilot left GUIDED: releasing the boat to its pilot");
                        *released = true;
                        report.released = true;
                    }
                    if tel.guided && tel.armed && !*released {
                        *commanding = true;
                        // The velocity the command leads to, through the autopilot's loop.
                        let mut v = [0, 1].map(|a| {
                            let vel = [own.vx, own.vy][a];
                            vel + (command[a] - drag * vel) * tau
                        });
                        let speed = v[0].hypot(v[1]);
                        if speed > vmax {
                            v = v.map(|x| x * vmax / speed);
                        }
                        mav.send(&mav::velocity_target(v, sys, (t * 1e3) as u32)).await;
                        report.targets_sent += 1;
                        record.velocity_setpoint = Some(v);
                    } else if !*released && opts.allow_arm && t - *last_request > 1.0 {
                        *last_request = t;
                        if !tel.armed {
                            mav.send(&mav::arm(sys, true)).await;
                        }
                        mav.send(&mav::ardupilot_mode_request(sys, mav::ROVER_GUIDED)).await;
                    }
                }
                if let Some(d) = decisions.as_mut() {
                    d.write(&record);
                }
                if report.steps.is_multiple_of(20) {
                    debug!(t_s = t, px = own.px, py = own.py, vx = own.vx, vy = own.vy,
                        ax = command[0], ay = command[1], mode = ?step.report.mode, "boat control");
                }
                for msg in std::iter::from_fn(|| usv.poll_transmit()) {
                    link.send(&msg);
                }
                if let Some(j) = usv.poll_job() {
                    if opts.inline_solves {
                        usv.handle_job_result(j.run());
                        for msg in std::iter::from_fn(|| usv.poll_transmit()) {
                            link.send(&msg);
                        }
                    } else {
                        job = Some(tokio::task::spawn_blocking(move || j.run()));
                    }
                }
                link.flush(&socket, opts.peer).await;
            }
            _ = slow.tick() => {
                if let Some(d) = decisions.as_mut() {
                    d.flush();
                }
                link.handle_timer(now_us());
                link.flush(&socket, opts.peer).await;
                let t = now_s();
                if let Plant::Autopilot { mav, tel, .. } = &mut plant
                    && t - last_heartbeat >= 1.0
                {
                    last_heartbeat = t;
                    mav.send(&mav::onboard_heartbeat()).await;
                    if let Some(sys) = tel.system_id {
                        if tel.position.as_ref().is_none_or(|(at, _)| t - at > 2.0 / TELEMETRY_RATE_HZ) {
                            mav.send(&mav::set_message_interval(sys, 32, TELEMETRY_RATE_HZ)).await;
                        }
                        if tel.origin.is_none() {
                            mav.send(&mav::request_message(sys, mav::GPS_GLOBAL_ORIGIN_ID)).await;
                        }
                    }
                }
                if t > opts.timeout_s {
                    warn!("mission timeout after {t:.1} s");
                    report.exit_cause = Some(ExitCause::MissionTimeout);
                    break;
                }
            }
            // Cascading: an outer solve finished on the blocking pool.
            done = async { job.as_mut().expect("guarded by the condition").await }, if job.is_some() => {
                job = None;
                let done = match done {
                    Ok(done) => done,
                    Err(e) => {
                        tracing::error!(error = %e, "the outer solve's task failed");
                        report.exit_cause = Some(ExitCause::Failure);
                        break;
                    }
                };
                usv.handle_job_result(done);
                for msg in std::iter::from_fn(|| usv.poll_transmit()) {
                    link.send(&msg);
                }
                link.flush(&socket, opts.peer).await;
            }
            item = async {
                match &mut plant {
                    Plant::Autopilot { mav, .. } => mav.recv().await,
                    Plant::Hull { .. } => std::future::pending().await,
                }
            } => {
                let Plant::Autopilot { tel, mav, .. } = &mut plant else { continue };
                match item {
                    Some(Inbound::Message { system_id, message, .. }) => {
                        on_mavlink(system_id, message, now_s(), tel);
                        if let Some(id) = tel.system_id {
                            mav.set_system_id(id);
                        }
                    }
                    Some(Inbound::Error(e)) => {
                        report.mavlink_parse_errors += 1;
                        debug!(error = %e, "boat MAVLink read error");
                    }
                    Some(Inbound::Rejected { system_id, message_id, reason }) => {
                        mav.log_rejected(system_id, message_id, reason);
                    }
                    None => {
                        tracing::error!("boat MAVLink connection closed");
                        report.exit_cause = Some(ExitCause::MavlinkClosed);
                        break;
                    }
                }
            }
            r = socket.recv_from(&mut buf) => {
                let n = match r {
                    Ok((n, _)) => n,
                    Err(e) => {
                        super::note_peer_socket_error(&mut report.peer_socket_errors, &e);
                        continue;
                    }
                };
                match link.handle_datagram(now_us(), &buf[..n]) {
                    Ok(Incoming::Control(m)) => usv.handle_peer(m),
                    Ok(Incoming::Finished { landed }) => {
                        info!(landed, "drone finished");
                        report.finished = true;
                        report.exit_cause = Some(ExitCause::PeerFinished);
                        break;
                    }
                    Ok(Incoming::Origin(o)) => {
                        if shared_origin != Some(o) {
                            info!(?o, "shared frame origin (the drone's)");
                        }
                        shared_origin = Some(o);
                    }
                    Ok(Incoming::Internal) => {}
                    Err(e) => debug!(error = %e, "peer datagram rejected"),
                }
                link.flush(&socket, opts.peer).await;
            }
        }
    }
    if let Plant::Autopilot {
        mav,
        tel,
        commanding,
        released,
        ..
    } = plant
    {
        let mut mav = mav;
        // Done: stop the boat where it is, if we were the ones driving it.
        if let Some(sys) = tel.system_id
            && commanding
            && !released
        {
            mav.send(&mav::ardupilot_mode_request(sys, mav::ROVER_HOLD))
                .await;
        }
        report.mavlink_signing = mav.signing_stats();
        report.log_records_dropped += mav.dropped_log_frames();
        mav.close().await;
    }
    if let Some(d) = decisions.take() {
        report.log_records_dropped += super::drone::close_log(d).await;
    }
    report.solver_failures = usv.failures();
    report.link = link.stats.clone();
    Ok(report)
}

fn publish(deck: Option<&watch::Sender<Surface>>, hull: &HullState, opts: &BoatOptions) {
    if let Some(tx) = deck {
        tx.send_replace(Surface {
            deck_ned: Vector3::new(hull.pos.x, hull.pos.y, -opts.deck_height_m),
            deck_vel: hull.vel,
            radius_m: opts.deck_radius_m,
        });
    }
}

fn on_mavlink(sys: u32, msg: MavMessage, t: f64, tel: &mut BoatTelemetry) {
    match msg {
        MavMessage::HEARTBEAT(h) if h.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID => {
            let Ok(id) = u8::try_from(sys) else { return };
            if tel.system_id.is_none() {
                info!("boat autopilot heartbeat received");
            }
            tel.system_id = Some(id);
            tel.guided = h.custom_mode == mav::ROVER_GUIDED;
            tel.armed = h
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        }
        MavMessage::LOCAL_POSITION_NED(p) => {
            let pos = ned_to_enu([p.x.into(), p.y.into(), p.z.into()]);
            let vel = ned_to_enu([p.vx.into(), p.vy.into(), p.vz.into()]);
            let s = [pos[0], pos[1], vel[0], vel[1]];
            if s.iter().all(|v| v.is_finite()) {
                tel.position = Some((t, s));
            }
        }
        MavMessage::GPS_GLOBAL_ORIGIN(o) => {
            let origin = GeoOrigin {
                lat_e7: o.latitude,
                lon_e7: o.longitude,
                alt_mm: o.altitude,
            };
            if origin.is_valid() && tel.origin != Some(origin) {
                info!(?origin, "boat autopilot frame origin");
                tel.origin = Some(origin);
            }
        }
        _ => {}
    }
}
