//! The drone daemon killed in flight over a real autopilot (scenario faults
//! `daemon_kill_at_m`, `daemon_restart_after_s`, `daemon_kills`): what the autopilot does
//! with a dead daemon's last command, and whether a daemon started again saves the landing.
//!
//! The kill is SIGKILL's: the daemon's runtime, tasks and sockets are dropped at once, with
//! no hand-over and nothing more sent (`tasks::spawn_killable_drone`). The restart is
//! systemd's: after `daemon_restart_after_s`, a new daemon with the same options, on the same
//! ports, its landing record (`rendezvous_daemon::state::Guard`, in the flight's scratch
//! folder) counting the starts, so that the third start into one landing hands over
//! instead of resuming, as the binary does.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use tokio::net::UdpSocket;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;
use tracing::warn;

use super::ardupilot::VehicleTruth;
use crate::SitlError;
use crate::tasks::{Clock, spawn_killable_drone};
use rendezvous_daemon::drone::{DroneOptions, DroneReport};
use rendezvous_daemon::state::Guard;

/// How long the flight is watched after a kill with no restart [s]: the autopilot's
/// timeout, its descent or hold, and its landing.
pub const WATCH_AFTER_KILL_S: f64 = 15.0;
/// A kill after the first comes this long after the restart before it [s].
pub const KILL_AGAIN_AFTER_S: f64 = 2.0;

/// When and how often the daemon dies, and whether it is started again.
#[derive(Clone, Copy, Debug)]
pub struct KillPlan {
    /// Descending through this height above the ground (the deck) [m].
    pub at_m: f64,
    pub restart_after_s: Option<f64>,
    pub kills: u32,
}

/// The drone daemon under `plan`: its report (the last daemon's), or an empty report when
/// the last was killed and none started again. `truth`: the copter's, for its height above
/// `ground_alt_mm`; `killed`: the kills so far.
pub async fn supervise(
    opts: DroneOptions,
    socket: UdpSocket,
    (truth, ground_alt_mm): (watch::Receiver<VehicleTruth>, i32),
    plan: KillPlan,
    state_dir: PathBuf,
    killed: std::sync::Arc<std::sync::atomic::AtomicU32>,
    shutdown: CancellationToken,
) -> Result<DroneReport, SitlError> {
    let addr = socket.local_addr()?;
    let mut socket = Some(socket);
    let mut kills = 0;
    loop {
        let guard = Guard::enter_now(&state_dir, opts.timeout_s)?;
        let mut o = opts.clone();
        o.crash_loop = guard.crash_loop();
        let sock = match socket.take() {
            Some(s) => s,
            None => bind_again(addr).await?,
        };
        let kill = CancellationToken::new();
        let daemon = spawn_killable_drone(
            Clock::Wall,
            o,
            Vec::new(),
            sock,
            shutdown.clone(),
            kill.clone(),
        )?;
        tokio::pin!(daemon);
        let due = kills < plan.kills;
        let first = kills == 0;
        let mut truth = truth.clone();
        let trigger = async {
            if first {
                descending_through(&mut truth, ground_alt_mm, plan.at_m).await;
            } else {
                tokio::time::sleep(Duration::from_secs_f64(KILL_AGAIN_AFTER_S)).await;
            }
        };
        tokio::select! {
            r = &mut daemon => {
                guard.finish();
                return r;
            }
            _ = trigger, if due => {
                kill.cancel();
                let _ = daemon.await;
                kills += 1;
                killed.store(kills, std::sync::atomic::Ordering::Relaxed);
                let height = height_m(&truth.borrow(), ground_alt_mm);
                warn!(kill = kills, ?height, "fault: the drone daemon is killed (SIGKILL)");
                if let Some(dir) = &opts.log_dir {
                    keep_killed_logs(dir, kills);
                }
            }
        }
        // Killed: its record stays, as a crash leaves it.
        match plan.restart_after_s {
            Some(after) => tokio::time::sleep(Duration::from_secs_f64(after)).await,
            None => {
                tokio::time::sleep(Duration::from_secs_f64(WATCH_AFTER_KILL_S)).await;
                return Ok(DroneReport::default());
            }
        }
    }
}

/// The killed daemon's logs renamed `drone-killed-N.*` in the flight folder, so that the
/// next daemon's (which the binary would give a folder of its own) do not overwrite them.
fn keep_killed_logs(dir: &std::path::Path, kill: u32) {
    for name in ["drone.decisions.jsonl", "drone.tlog"] {
        let from = dir.join(name);
        if from.exists() {
            let to = dir.join(name.replacen("drone", &format!("drone-killed-{kill}"), 1));
            if let Err(e) = std::fs::rename(&from, &to) {
                warn!(error = %e, from = %from.display(), "cannot keep the killed daemon's log");
            }
        }
    }
}

/// Height above the ground [m], by the truth.
fn height_m(t: &VehicleTruth, ground_alt_mm: i32) -> Option<f64> {
    t.position
        .map(|p| f64::from(p.alt_mm - ground_alt_mm) * 1e-3)
}

/// Until the copter, having been a metre above `at_m`, comes down through it.
async fn descending_through(
    truth: &mut watch::Receiver<VehicleTruth>,
    ground_alt_mm: i32,
    at_m: f64,
) {
    let mut above = false;
    loop {
        if let Some(h) = height_m(&truth.borrow_and_update(), ground_alt_mm) {
            above |= h > at_m + 1.0;
            if above && h <= at_m {
                return;
            }
        }
        if truth.changed().await.is_err() {
            return std::future::pending().await;
        }
    }
}

/// The killed daemon's port, bound again once its socket is gone.
async fn bind_again(addr: SocketAddr) -> std::io::Result<UdpSocket> {
    let mut last = None;
    for _ in 0..100 {
        match UdpSocket::bind(addr).await {
            Ok(s) => return Ok(s),
            Err(e) => last = Some(e),
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    Err(last.unwrap_or_else(|| std::io::Error::other("port not free")))
}
