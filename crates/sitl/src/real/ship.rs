//! ArduPilot's own ship (`sitl --ardupilot DIR --boat ship`): SIM_SHIP in the ArduCopter SITL
//! is the vessel that does not cooperate, and ArduPilot's physics say whether the drone
//! landed on it — a copter on the ground within SIM_SHIP_DSIZE of the ship is carried along.
//!
//! The ship is a TCP *client* of 127.0.0.1:[`SHIP_PORT`], a port that does not move with the
//! SITL's instance (`../shared/ardupilot/README.md`). The flights here run the copter at an
//! instance ≥ 1, so that port is nobody's: [`ShipLink`] listens there, takes the ship's
//! reports as the scoring's truth and relays every frame to the boat daemon over UDP, which
//! reads system [`SHIP_SYSTEM_ID`] as the vessel (`usv --vessel-sysid 17`). One ship per host:
//! **ship flights run one at a time** ([`SitlError::ShipPortTaken`] otherwise).

use mavlink::AsyncMavConnection as _;
use mavlink::dialects::ardupilotmega::MavMessage;
use rendezvous_core::mavlink::GeoOrigin;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;
use tracing::{info, warn};

use crate::SitlError;
use crate::scenario::Scenario;

/// Where ArduPilot's ship sends its MAVLink (SIM_Ship.cpp: a TCP client to 127.0.0.1:5762).
pub const SHIP_PORT: u16 = 5762;
/// The ship's MAVLink system id (SIM_SHIP_SYSID's default) and component.
pub const SHIP_SYSTEM_ID: u8 = 17;

/// The ship's newest report: where it is and how it moves, and when it came.
#[derive(Clone, Copy, Debug, Default)]
pub struct ShipTruth {
    pub at: Option<tokio::time::Instant>,
    pub position: Option<GeoOrigin>,
    /// Velocity north, east [m/s].
    pub velocity_ne_mps: [f64; 2],
}

impl ShipTruth {
    /// The ship's position in the shared frame (ENU [m] from `origin`) carried on by its
    /// velocity to `now` (its reports come at 5 Hz: 0.6 m apart at 3 m/s).
    pub fn enu_at(&self, origin: &GeoOrigin, now: tokio::time::Instant) -> Option<[f64; 2]> {
        let p = origin.enu_of(&self.position?);
        let age = now.saturating_duration_since(self.at?).as_secs_f64();
        let [vn, ve] = self.velocity_ne_mps;
        Some([p[0] + ve * age, p[1] + vn * age])
    }
}

/// The copter's SIM_SHIP parameters for `scenario`, set at start with the ship disabled: its
/// start offset (north, east from home: the scenario's boat), its speed (the scenario boat's),
/// and the deck's radius for the carry (the landing radius dl). SIM_SHIP_ENABLE = 1 comes
/// when the landing starts ([`enable`]).
pub fn params(scenario: &Scenario, boat_m: [f64; 2], dl_m: f64) -> Vec<(String, f64)> {
    let v = scenario.boat.velocity_mps;
    vec![
        ("SIM_SHIP_ENABLE".into(), 0.0),
        ("SIM_SHIP_OFS_X".into(), boat_m[1]),
        ("SIM_SHIP_OFS_Y".into(), boat_m[0]),
        ("SIM_SHIP_SPEED".into(), v[0].hypot(v[1])),
        ("SIM_SHIP_DSIZE".into(), dl_m),
        ("SIM_SHIP_SYSID".into(), f64::from(SHIP_SYSTEM_ID)),
    ]
}

/// The parameter that sets the ship off.
pub fn enable() -> super::ardupilot::TruthCommand {
    super::ardupilot::TruthCommand::Param("SIM_SHIP_ENABLE".into(), 1.0)
}

/// The ship's link: its truth, and the boat daemon's MAVLink connection string.
pub struct ShipLink {
    pub truth: watch::Receiver<ShipTruth>,
    /// Where the boat daemon listens for the relayed frames.
    pub daemon_mavlink: String,
    pub task: tokio::task::JoinHandle<u64>,
}

impl ShipLink {
    /// Listens on [`SHIP_PORT`] (refused if it is taken) and relays what the ship sends to a
    /// free UDP port for the boat daemon, until `shutdown`. The task returns the frames
    /// relayed.
    pub fn start(shutdown: CancellationToken) -> Result<Self, SitlError> {
        // Taken now means another ship flight (or an instance 0): say so rather than wait.
        drop(
            std::net::TcpListener::bind(("127.0.0.1", SHIP_PORT))
                .map_err(|_| SitlError::ShipPortTaken { port: SHIP_PORT })?,
        );
        let daemon_port = super::ardupilot::free_udp_port()?;
        let (tx, rx) = watch::channel(ShipTruth::default());
        let task = tokio::spawn(relay(daemon_port, tx, shutdown));
        Ok(Self {
            truth: rx,
            daemon_mavlink: format!("udpin:127.0.0.1:{daemon_port}"),
            task,
        })
    }
}

async fn relay(daemon_port: u16, tx: watch::Sender<ShipTruth>, shutdown: CancellationToken) -> u64 {
    let address = format!("tcpin:127.0.0.1:{SHIP_PORT}");
    let ship = tokio::select! {
        c = mavlink::connect_async::<MavMessage>(&address) => c,
        _ = shutdown.cancelled() => return 0,
    };
    let ship = match ship {
        Ok(c) => c,
        Err(e) => {
            warn!(%e, "the ship's TCP port");
            return 0;
        }
    };
    info!("ArduPilot's ship connected");
    let out = match mavlink::connect_async::<MavMessage>(&format!("udpout:127.0.0.1:{daemon_port}"))
        .await
    {
        Ok(c) => c,
        Err(e) => {
            warn!(%e, "the boat daemon's ship relay");
            return 0;
        }
    };
    let mut relayed = 0;
    loop {
        let item = tokio::select! {
            r = ship.recv() => r,
            _ = shutdown.cancelled() => break,
        };
        match item {
            Ok((header, msg)) => {
                if let (true, MavMessage::GLOBAL_POSITION_INT(p)) =
                    (header.system_id == u32::from(SHIP_SYSTEM_ID), &msg)
                {
                    tx.send_replace(ShipTruth {
                        at: Some(tokio::time::Instant::now()),
                        position: Some(GeoOrigin {
                            lat_e7: p.lat,
                            lon_e7: p.lon,
                            alt_mm: p.alt,
                        }),
                        velocity_ne_mps: [f64::from(p.vx) * 1e-2, f64::from(p.vy) * 1e-2],
                    });
                }
                if out.send(&header, &msg).await.is_ok() {
                    relayed += 1;
                }
            }
            Err(mavlink::error::MessageReadError::Io(e)) => {
                info!(%e, "the ship's link closed");
                break;
            }
            Err(_) => continue,
        }
    }
    relayed
}

/// How long after touchdown the carry is watched [s] (the 10 s, and some to spare).
pub const CARRY_OBSERVE_S: f64 = 15.0;
/// The copter counts as carried while its ground speed is the ship's within this [m/s].
pub const CARRY_SPEED_TOLERANCE_MPS: f64 = 0.2;

/// One sample of the copter beside the ship, both in the shared frame.
#[derive(Clone, Copy, Debug)]
struct CarrySample {
    /// The copter truth's time [s].
    t_s: f64,
    distance_m: f64,
    speed_error_mps: f64,
}

/// The copter's samples beside the ship, recorded from the copter's truth as it comes.
pub struct CarryRecorder {
    task: tokio::task::JoinHandle<Vec<CarrySample>>,
    stop: CancellationToken,
}

/// How the ship carried the landed copter: `carried_by_ship_s` from touchdown until it was
/// first farther than dl from the ship's centre or off its speed by more than
/// [`CARRY_SPEED_TOLERANCE_MPS`] (or the end of the watch), and the farthest it was meanwhile.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Carry {
    pub carried_by_ship_s: f64,
    pub distance_to_ship_m: f64,
}

impl CarryRecorder {
    pub fn start(
        copter: watch::Receiver<super::ardupilot::VehicleTruth>,
        ship: watch::Receiver<ShipTruth>,
    ) -> Self {
        let stop = CancellationToken::new();
        let task = tokio::spawn(record(copter, ship, stop.clone()));
        Self { task, stop }
    }

    /// Watches on until [`CARRY_OBSERVE_S`] after `touchdown_t_s` (truth time) — at most that
    /// long from now — then scores the carry against `dl_m`.
    pub async fn finish(
        self,
        copter: &watch::Receiver<super::ardupilot::VehicleTruth>,
        touchdown_t_s: Option<f64>,
        dl_m: f64,
    ) -> Option<Carry> {
        if let Some(t0) = touchdown_t_s {
            let left = (t0 + CARRY_OBSERVE_S - copter.borrow().t_s).clamp(0.0, CARRY_OBSERVE_S);
            tokio::time::sleep(std::time::Duration::from_secs_f64(left)).await;
        }
        self.stop.cancel();
        let samples = self.task.await.ok()?;
        score(&samples, touchdown_t_s?, dl_m)
    }
}

async fn record(
    mut copter: watch::Receiver<super::ardupilot::VehicleTruth>,
    ship: watch::Receiver<ShipTruth>,
    stop: CancellationToken,
) -> Vec<CarrySample> {
    let mut out = Vec::new();
    loop {
        tokio::select! {
            r = copter.changed() => if r.is_err() { break },
            _ = stop.cancelled() => break,
        }
        let c = *copter.borrow_and_update();
        let s = *ship.borrow();
        let (Some(origin), Some(p)) = (c.origin, c.position) else {
            continue;
        };
        let Some(ship_at) = s.enu_at(&origin, tokio::time::Instant::now()) else {
            continue;
        };
        let at = origin.enu_of(&p);
        let [vn, ve] = s.velocity_ne_mps;
        out.push(CarrySample {
            t_s: c.t_s,
            distance_m: (at[0] - ship_at[0]).hypot(at[1] - ship_at[1]),
            speed_error_mps: (c.velocity_ned_mps[0] - vn).hypot(c.velocity_ned_mps[1] - ve),
        });
    }
    out
}

fn score(samples: &[CarrySample], touchdown_t_s: f64, dl_m: f64) -> Option<Carry> {
    let after: Vec<&CarrySample> = samples.iter().filter(|s| s.t_s >= touchdown_t_s).collect();
    let first = after.first()?;
    let end = after
        .iter()
        .position(|s| s.distance_m > dl_m || s.speed_error_mps > CARRY_SPEED_TOLERANCE_MPS);
    let carried = &after[..end.unwrap_or(after.len())];
    let last = carried.last().map_or(first.t_s, |s| s.t_s);
    Some(Carry {
        carried_by_ship_s: last - touchdown_t_s,
        distance_to_ship_m: carried.iter().map(|s| s.distance_m).fold(0.0, f64::max),
    })
}
