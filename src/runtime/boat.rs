//! The boat daemon: its half of the landing control, over UDP to the drone daemon.
//!
//! The plant is a simulated hull by default (as in the thesis, whose boat was simulated):
//! the boat's acceleration command drives [`HullState`], which turns toward it and thrusts
//! along its heading. (Commanding a real boat autopilot over MAVLink is not built yet.)

use std::net::SocketAddr;
use std::time::Duration;

use nalgebra::Vector3;
use serde::Serialize;
use tokio::net::UdpSocket;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;
use tracing::{debug, info};

use super::flightlog::{self, BoatDecision, JsonLog};
use super::peer::{Incoming, LinkStats, PeerSession};
use crate::config::Config;
use crate::control::usv::UsvController;
use crate::control::{ControlParams, DriverOptions};
use crate::mav::{enu_to_ned, ned_to_enu};
use crate::plan::PlanarState;
use crate::sitl::plant::{HullParams, HullState, Surface};
use crate::wire::{Key, Role};

/// How the daemon is run.
#[derive(Clone, Debug)]
pub struct BoatOptions {
    pub peer: SocketAddr,
    pub config: Config,
    pub key: Key,
    /// Initial hull state: ENU position [m], velocity [m/s], heading (ENU yaw) [rad].
    pub position_m: [f64; 2],
    pub velocity_mps: [f64; 2],
    pub heading_enu_rad: f64,
    pub deck_height_m: f64,
    pub deck_radius_m: f64,
    pub timeout_s: f64,
    /// Give each QP a wall-time limit (off on a simulated clock, where solves take no time).
    pub solver_time_limit: bool,
    /// Flight folder for `boat.decisions.jsonl`; `None`: no logs.
    pub log_dir: Option<std::path::PathBuf>,
}

/// What the daemon did.
#[derive(Clone, Debug, Serialize)]
pub struct BoatReport {
    pub steps: u64,
    pub solver_failures: u64,
    pub finished: bool,
    pub link: LinkStats,
}

/// Runs until the drone says it is finished, timeout or `shutdown`. `deck` (if given)
/// publishes the deck's true state for a simulator.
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
    let mut usv = UsvController::new(params)?;
    usv.warm_up();
    let hull_params = HullParams::new(config);
    let pos = enu_to_ned([opts.position_m[0], opts.position_m[1], 0.0]);
    let vel = enu_to_ned([opts.velocity_mps[0], opts.velocity_mps[1], 0.0]);
    let mut hull = HullState {
        pos: Vector3::from(pos),
        vel: Vector3::from(vel),
        heading: crate::mav::yaw_ned_enu(opts.heading_enu_rad),
        heading_rate: 0.0,
    };
    let mut decisions = JsonLog::open(opts.log_dir.as_deref(), flightlog::BOAT_DECISIONS)?;
    let start = tokio::time::Instant::now();
    let now_s = move || start.elapsed().as_secs_f64();
    let now_us = move || start.elapsed().as_micros() as i64;
    let unix_us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0);
    let mut link = PeerSession::new(opts.key.clone(), Role::Boat, config, unix_us);
    let mut report = BoatReport {
        steps: 0,
        solver_failures: 0,
        finished: false,
        link: LinkStats::default(),
    };
    let mut control = tokio::time::interval(Duration::from_secs_f64(ts));
    control.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut slow = tokio::time::interval(Duration::from_millis(500));
    let mut buf = vec![0u8; 65_536];
    let mut command = [0.0f64; 2];
    let mut last_t = 0.0;
    let publish = |hull: &HullState| {
        if let Some(tx) = &deck {
            tx.send_replace(Surface {
                deck_ned: Vector3::new(hull.pos.x, hull.pos.y, -opts.deck_height_m),
                deck_vel: hull.vel,
                radius_m: opts.deck_radius_m,
            });
        }
    };
    publish(&hull);

    let mut job: Option<tokio::task::JoinHandle<crate::control::planner::UsvJobDone>> = None;
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            // Cascading: an outer solve finished on the blocking pool.
            done = async { job.as_mut().expect("guarded by the condition").await }, if job.is_some() => {
                job = None;
                usv.handle_job_result(done?);
                for msg in std::iter::from_fn(|| usv.poll_transmit()) {
                    link.send(&msg);
                }
                link.flush(&socket, opts.peer).await;
            }
            r = socket.recv_from(&mut buf) => {
                let (n, _) = r?;
                match link.handle_datagram(now_us(), &buf[..n]) {
                    Ok(Incoming::Control(m)) => usv.handle_peer(m),
                    Ok(Incoming::Finished { landed }) => {
                        info!(landed, "drone finished");
                        report.finished = true;
                        break;
                    }
                    Ok(Incoming::Internal) => {}
                    Err(e) => debug!(error = %e, "peer datagram rejected"),
                }
                link.flush(&socket, opts.peer).await;
            }
            _ = slow.tick() => {
                if let Some(d) = decisions.as_mut() {
                    d.flush();
                }
                link.handle_timer(now_us());
                link.flush(&socket, opts.peer).await;
                if now_s() > opts.timeout_s {
                    break;
                }
            }
            _ = control.tick() => {
                let t = now_s();
                // The simulated hull runs at 1 ms between control steps.
                let mut left = t - last_t;
                last_t = t;
                let a_ned = enu_to_ned([command[0], command[1], 0.0]);
                while left > 0.0 {
                    let dt = left.min(1e-3);
                    hull.step(&hull_params, [a_ned[0], a_ned[1]], dt);
                    left -= dt;
                }
                publish(&hull);
                report.steps += 1;
                if !link.ready() {
                    continue;
                }
                let p = ned_to_enu([hull.pos.x, hull.pos.y, 0.0]);
                let v = ned_to_enu([hull.vel.x, hull.vel.y, 0.0]);
                let own = PlanarState::new(p[0], p[1], v[0], v[1]);
                let step_started = std::time::Instant::now();
                let step = usv.step(t, &own);
                command = step.command;
                if let Some(d) = decisions.as_mut() {
                    d.write(&BoatDecision::of(t, own, &step, step_started.elapsed().as_secs_f64() * 1e3));
                }
                if let Some(why) = &step.report.failure {
                    tracing::warn!(t_s = t, mode = ?step.report.mode, reason = %why, "boat solve failed");
                }
                if report.steps.is_multiple_of(20) {
                    debug!(t_s = t, px = p[0], py = p[1], vx = v[0], vy = v[1], heading = hull.heading,
                        ax = command[0], ay = command[1], mode = ?step.report.mode, "boat control");
                }
                for msg in std::iter::from_fn(|| usv.poll_transmit()) {
                    link.send(&msg);
                }
                if let Some(j) = usv.poll_job() {
                    job = Some(tokio::task::spawn_blocking(move || j.run()));
                }
                link.flush(&socket, opts.peer).await;
            }
        }
    }
    if let Some(d) = decisions.as_mut() {
        d.flush();
    }
    report.solver_failures = usv.failures();
    report.link = link.stats.clone();
    Ok(report)
}
