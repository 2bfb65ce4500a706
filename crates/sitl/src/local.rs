//! The thesis's local setup: both vehicles on their exact linear models in one process,
//! a simulated link between their controllers, and the scoring of the true trajectory.
//!
//! This is a driver, not core: it owns the simulated clock, runs cascading outer solves on
//! worker threads and measures wall time per step. Results do not depend on wall time:
//! outer solves are delivered at exactly c steps after they start, and solver time limits
//! are off unless asked for.
//!
//! Order within step k (time k·Ts): finished outer solves due at k are delivered; the boat
//! takes the messages due at k and steps; then the drone does. A message sent at step k
//! with delay L is due at k + L, so with L = 0 the boat's message reaches the drone in the
//! same step and the drone's reaches the boat at the next step (the boat has already moved).

use std::collections::VecDeque;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use rendezvous_core::config::{Algorithm, Config};
use rendezvous_core::control::boat::{UsvController, UsvMode, UsvStep};
use rendezvous_core::control::drone::{UavController, UavMeasurement, UavMode, UavStep};
use rendezvous_core::control::planner::{UavJob, UavJobDone, UsvJob, UsvJobDone};
use rendezvous_core::control::{ControlError, ControlParams, DriverOptions, PeerMessage};
use rendezvous_core::link::link_time_us;
use rendezvous_core::plan::{PlanarState, VerticalState};
use rendezvous_core::safety::SafetyGeometry;
use rendezvous_core::score::{LandingScore, TruthSample};
use rendezvous_core::vessel::VesselReport;

/// How a simulation runs, beyond the vehicles' configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct SimOptions {
    /// Give up after this many steps.
    pub max_steps: usize,
    /// Extra one-way link delay [steps], both directions.
    pub delay_steps: usize,
    /// The delay one way only [steps], replacing `delay_steps` there: drone → boat.
    pub delay_to_boat_steps: Option<usize>,
    /// Boat → drone, likewise.
    pub delay_to_drone_steps: Option<usize>,
    /// Probability that a datagram is lost, each direction.
    pub loss: f64,
    /// Standard deviation of a white acceleration disturbance on both plants [m/s²].
    pub accel_noise_mps2: f64,
    pub seed: u64,
    /// Steps [from, to) during which every datagram, both ways, is lost (a link outage).
    pub dropout_steps: Option<(usize, usize)>,
    /// Apply the solvers' wall-time limits (off by default: results then depend on load).
    pub solver_time_limit: bool,
    /// The deck's heave (`None`: flat, the thesis).
    pub heave: Option<rendezvous_core::heave::Heave>,
    /// Whether the boat sends its deck estimate (false: the drone plans for a flat deck,
    /// the thesis's design, for comparison).
    pub heave_estimate: bool,
    /// The drone receives the boat's heave estimate with its frequency off by this fraction
    /// (0: as sent): how the heave-aware design stands a wrong ω (`bench heave
    /// --omega-error`).
    pub deck_omega_error: f64,
    /// The controllers' messages cross the link as the wire codes them (`link::session`:
    /// quantised, decimated tracks against acknowledged references, clock probes every
    /// 0.5 s), as between the daemons; false: handed over exactly (`simulate --ideal-link`).
    pub wire: bool,
    /// With `wire`: the two ends estimate each other's clock from their probes, as two
    /// daemons on two computers do (an asymmetric delay then biases the offset by half the
    /// asymmetry); false: they share the simulation's one clock.
    pub estimated_clock: bool,
}

impl SimOptions {
    /// The options of the configuration's `[scenario]`.
    pub fn from_config(config: &Config) -> Self {
        let s = &config.scenario;
        Self {
            max_steps: s.max_steps,
            delay_steps: s.delay_steps,
            delay_to_boat_steps: None,
            delay_to_drone_steps: None,
            loss: s.loss,
            accel_noise_mps2: s.accel_noise_mps2,
            seed: s.seed,
            dropout_steps: None,
            solver_time_limit: false,
            heave: s.heave(),
            heave_estimate: s.heave_estimate,
            deck_omega_error: 0.0,
            wire: true,
            estimated_clock: false,
        }
    }
}

/// The outcome of one simulated landing. Field names are a stable interface (`--json`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SimSummary {
    pub algorithm: Algorithm,
    pub horizon: usize,
    pub delay_steps: usize,
    pub landed: bool,
    /// Time [s] at which the drone first came within the landed height of the deck.
    pub landing_time_s: Option<f64>,
    pub steps: usize,
    /// Deepest entry [m] of the true trajectory into the unsafe region (0 if never): the
    /// largest Euclidean distance, in the (distance, height) plane, to the safe set.
    pub max_safety_violation_m: f64,
    /// The same measured straight down: how far below the lowest safe height (≥ the above).
    pub max_vertical_violation_m: f64,
    /// Smallest margin [m/s] of the climb rate over the touchdown limits (negative = violated).
    pub min_touchdown_speed_margin_mps: f64,
    /// Climb rate [m/s] relative to the deck and horizontal distance [m] to the boat at
    /// landing.
    pub touchdown_speed_mps: Option<f64>,
    pub touchdown_distance_m: Option<f64>,
    /// Climb rate [m/s] relative to the deck at contact: after the landed height the drone
    /// descends at `CONTACT_DESCENT_MPS` relative to the deck as it predicts it (the
    /// daemon's touchdown phase) until it meets the true deck.
    pub contact_speed_mps: Option<f64>,
    /// The drone's control step, wall time [ms] (for cascading: the inner step only).
    pub median_step_ms: f64,
    pub max_step_ms: f64,
    /// The boat's control step, wall time [ms].
    pub usv_median_step_ms: f64,
    pub usv_max_step_ms: f64,
    /// Cascading: longest outer solve [ms], and its budget c·Ts [ms].
    pub max_outer_solve_ms: Option<f64>,
    pub outer_budget_ms: Option<f64>,
    /// Solves that failed, both vehicles.
    pub solver_failures: u64,
    /// Drone steps that followed a previous plan or hovered after having had a plan.
    pub fallback_steps: u64,
    /// Drone steps in the lost-link failsafe (boat data older than `peer_lost_after_s`).
    pub peer_lost_steps: u64,
    pub datagrams_sent: u64,
    pub datagrams_lost: u64,
    pub seed: u64,
}

impl SimSummary {
    /// The `simulate` verdict (exit status 0): landed, no entry into the unsafe region over
    /// `safety::SAFE_VIOLATION_M`, and no solver failure.
    pub fn passes(&self) -> bool {
        self.landed
            && self.max_safety_violation_m <= rendezvous_core::safety::SAFE_VIOLATION_M
            && self.solver_failures == 0
    }
}

/// One row of the trace: both vehicles' states and inputs at step k.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TraceRow {
    pub k: usize,
    pub t_s: f64,
    pub uav_px: f64,
    pub uav_py: f64,
    pub uav_vx: f64,
    pub uav_vy: f64,
    pub uav_h: f64,
    pub uav_w: f64,
    pub usv_px: f64,
    pub usv_py: f64,
    pub usv_vx: f64,
    pub usv_vy: f64,
    pub ax: f64,
    pub ay: f64,
    pub w_des: f64,
    pub axb: f64,
    pub ayb: f64,
    pub roll_deg: f64,
    pub pitch_deg: f64,
    /// True horizontal distance [m] and the safe-height bound there [m].
    pub d_m: f64,
    pub min_safe_height_m: f64,
    /// Distance [m] inside the unsafe region (0 when safe), as `max_safety_violation_m`.
    pub safety_violation_m: f64,
    /// Stages of the drone's plan inside the landing zone (b = 1).
    pub b_stages: usize,
    pub plan_age_steps: Option<usize>,
    pub uav_mode: UavMode,
    pub usv_mode: UsvMode,
    /// Solver-reported time [ms] of this step's solves (cascading: of the delivered plan).
    pub uav_solve_ms: f64,
    pub usv_solve_ms: f64,
    /// Wall time [ms] of each vehicle's control step.
    pub uav_step_ms: f64,
    pub usv_step_ms: f64,
    /// The deck's true height above nominal [m] and its rate [m/s] (0 on a flat deck).
    pub deck_z_m: f64,
    pub deck_vz_mps: f64,
    /// Whether the drone's descent guard raised its climb command this step.
    pub uav_guarded: bool,
}

impl TraceRow {
    /// Column names, in field order, for CSV headers.
    pub const COLUMNS: &'static [&'static str] = &[
        "k",
        "t_s",
        "uav_px",
        "uav_py",
        "uav_vx",
        "uav_vy",
        "uav_h",
        "uav_w",
        "usv_px",
        "usv_py",
        "usv_vx",
        "usv_vy",
        "ax",
        "ay",
        "w_des",
        "axb",
        "ayb",
        "roll_deg",
        "pitch_deg",
        "d_m",
        "min_safe_height_m",
        "safety_violation_m",
        "b_stages",
        "plan_age_steps",
        "uav_mode",
        "usv_mode",
        "uav_solve_ms",
        "usv_solve_ms",
        "uav_step_ms",
        "usv_step_ms",
        "deck_z_m",
        "deck_vz_mps",
        "uav_guarded",
    ];

    /// The row as CSV fields, in [`TraceRow::COLUMNS`] order.
    pub fn csv_fields(&self) -> Vec<String> {
        let f = |v: f64| format!("{v:.6}");
        vec![
            self.k.to_string(),
            f(self.t_s),
            f(self.uav_px),
            f(self.uav_py),
            f(self.uav_vx),
            f(self.uav_vy),
            f(self.uav_h),
            f(self.uav_w),
            f(self.usv_px),
            f(self.usv_py),
            f(self.usv_vx),
            f(self.usv_vy),
            f(self.ax),
            f(self.ay),
            f(self.w_des),
            f(self.axb),
            f(self.ayb),
            f(self.roll_deg),
            f(self.pitch_deg),
            f(self.d_m),
            f(self.min_safe_height_m),
            f(self.safety_violation_m),
            self.b_stages.to_string(),
            self.plan_age_steps
                .map(|a| a.to_string())
                .unwrap_or_default(),
            self.uav_mode.name().to_string(),
            self.usv_mode.name().to_string(),
            f(self.uav_solve_ms),
            f(self.usv_solve_ms),
            f(self.uav_step_ms),
            f(self.usv_step_ms),
            f(self.deck_z_m),
            f(self.deck_vz_mps),
            u8::from(self.uav_guarded).to_string(),
        ]
    }
}

/// The touchdown phase's descent [m/s] relative to the deck (as the daemon's), and how long
/// [s] it may take.
pub const CONTACT_DESCENT_MPS: f64 = -0.15;
pub const CONTACT_TIMEOUT_S: f64 = 3.0;

/// How long [s] the boat's heave estimator has watched the deck when a simulation starts.
pub const HEAVE_WARM_UP_S: f64 = 30.0;

/// What crosses the simulated link: a controller's message handed over as it is, or a
/// datagram of the wire.
enum Payload {
    Message(PeerMessage),
    Datagram(Vec<u8>),
}

/// A datagram in flight.
struct InFlight {
    due: usize,
    msg: Payload,
}

/// One direction of the simulated link: fixed delay, random loss.
struct Link {
    queue: VecDeque<InFlight>,
    delay: usize,
    loss: f64,
    dropout: Option<(usize, usize)>,
    sent: u64,
    lost: u64,
}

impl Link {
    fn new(delay: usize, loss: f64, dropout: Option<(usize, usize)>) -> Self {
        Self {
            queue: VecDeque::new(),
            delay,
            loss,
            dropout,
            sent: 0,
            lost: 0,
        }
    }

    fn send(&mut self, k: usize, msg: Payload, rng: &mut ChaCha8Rng) {
        self.sent += 1;
        let out = self.dropout.is_some_and(|(a, b)| (a..b).contains(&k));
        if out || (self.loss > 0.0 && rng.random::<f64>() < self.loss) {
            self.lost += 1;
            return;
        }
        self.queue.push_back(InFlight {
            due: k + self.delay,
            msg,
        });
    }

    /// Messages due at or before step k, in sending order (the delay is constant).
    fn deliver(&mut self, k: usize) -> Vec<Payload> {
        let n = self.queue.iter().take_while(|m| m.due <= k).count();
        self.queue.drain(..n).map(|m| m.msg).collect()
    }
}

/// Both ends of the wire (`SimOptions::wire`): the drone's session and the boat's, their
/// handshake and first clock probe made at the start over an instant link.
struct Wire {
    drone: rendezvous_core::link::PeerSession,
    boat: rendezvous_core::link::PeerSession,
}

/// How often [s] the ends probe the clock, as the daemons' timers do.
const PROBE_EVERY_S: f64 = 0.5;

impl Wire {
    fn new(config: &Config, seed: u64, estimated_clock: bool) -> Option<Self> {
        use rendezvous_core::link::{Key, PeerSession, Role};
        let key = Key::new(b"the local simulation's link key.").ok()?;
        let rng = |n: u64| rand::rngs::StdRng::seed_from_u64(seed ^ n);
        let mut w = Self {
            drone: PeerSession::new(key.clone(), Role::Drone, config, rng(0xd)),
            boat: PeerSession::new(key, Role::Boat, config, rng(0xb)),
        };
        if !estimated_clock {
            w.drone.share_clock();
            w.boat.share_clock();
        }
        w.drone.handle_timer(0);
        w.boat.handle_timer(0);
        for _ in 0..4 {
            for d in w.drone.drain().collect::<Vec<_>>() {
                let _ = w.boat.handle_datagram(0, &d);
            }
            for d in w.boat.drain().collect::<Vec<_>>() {
                let _ = w.drone.handle_datagram(0, &d);
            }
        }
        (w.drone.ready() && w.boat.ready()).then_some(w)
    }
}

/// An outer solve running on a worker thread, due back at a fixed step.
struct Running<T> {
    due: usize,
    handle: JoinHandle<(T, Duration)>,
}

fn spawn<J: Send + 'static, T: Send + 'static>(job: J, run: fn(J) -> T, due: usize) -> Running<T> {
    Running {
        due,
        handle: std::thread::spawn(move || {
            let start = Instant::now();
            let out = run(job);
            (out, start.elapsed())
        }),
    }
}

/// Errors that stop a simulation.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Control(#[from] ControlError),
    /// A worker thread running an outer solve panicked.
    #[error("an outer solve's worker thread panicked")]
    Worker,
    /// The two ends of the simulated wire did not complete their handshake.
    #[error("the simulated link's handshake did not complete")]
    Handshake,
}

/// A standard normal draw.
pub fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    // Box–Muller; 1 − u keeps the logarithm finite.
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn median_and_max(mut v: Vec<f64>) -> (f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0);
    }
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[v.len() - 1])
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Flies one landing. `on_step` sees every trace row as it is made.
pub fn run(
    config: &Config,
    options: &SimOptions,
    mut on_step: impl FnMut(&TraceRow),
) -> Result<SimSummary, SimError> {
    let mut flight = Flight::new(config, options)?;
    for k in 0..options.max_steps {
        let row = flight.step(k)?;
        on_step(&row);
        flight.advance_plants(&row);
        flight.steps = k + 1;
        let t = flight.steps as f64 * flight.ts;
        flight.score_at(t);
        if flight.score.touchdown().is_some() {
            break;
        }
    }
    flight.touchdown_phase();
    flight.finish()
}

/// One local landing under way: both controllers, their plants and link, the scorer.
struct Flight<'a> {
    options: &'a SimOptions,
    models: rendezvous_core::model::Models,
    geometry: SafetyGeometry,
    algorithm: Algorithm,
    ts: f64,
    c: usize,
    horizon: usize,
    uav: UavController,
    usv: UsvController,
    drone: PlanarState,
    vertical: VerticalState,
    boat: PlanarState,
    rng: ChaCha8Rng,
    to_usv: Link,
    to_uav: Link,
    uav_job: Option<Running<UavJobDone>>,
    usv_job: Option<Running<UsvJobDone>>,
    uav_times: Vec<f64>,
    usv_times: Vec<f64>,
    outer_max: Option<f64>,
    score: LandingScore,
    fallback_steps: u64,
    peer_lost_steps: u64,
    steps: usize,
    wire: Option<Wire>,
    /// A vessel that does not cooperate (`usv.cooperative = false`): its own course, its
    /// reports; its noise draws from its own generator, so the link's and the plants' draws
    /// are those of the same seed's cooperative flight.
    vessel: Option<LocalVessel>,
}

/// The local simulation's vessel: it holds its speed and turns at a constant rate, and
/// reports at its own rate with noise.
struct LocalVessel {
    motion: crate::scenario::VesselMotion,
    report_every_steps: usize,
    rng: ChaCha8Rng,
}

impl LocalVessel {
    fn new(config: &Config, seed: u64) -> Option<Self> {
        let s = &config.scenario;
        let ts = config.ts();
        let motion = crate::scenario::VesselMotion {
            turn_rps: s.vessel_turn_rate_deg_s.to_radians(),
            report_hz: s.vessel_report_hz,
            position_noise_m: s.vessel_position_noise_m,
            velocity_noise_mps: s.vessel_velocity_noise_mps,
            seed: seed ^ 0x7e55e1,
        };
        (!config.usv.cooperative).then(|| Self {
            report_every_steps: (1.0 / (motion.report_hz * ts)).round().max(1.0) as usize,
            rng: ChaCha8Rng::seed_from_u64(motion.seed),
            motion,
        })
    }

    /// The vessel `ts` later: the velocity turned at its rate, integrated in 10 substeps.
    fn course(&self, s: &PlanarState, ts: f64) -> PlanarState {
        const SUBSTEPS: usize = 10;
        let dt = ts / SUBSTEPS as f64;
        let (sin, cos) = (self.motion.turn_rps * dt).sin_cos();
        let mut out = *s;
        for _ in 0..SUBSTEPS {
            let (vx, vy) = (out.vx, out.vy);
            out.vx = cos * vx - sin * vy;
            out.vy = sin * vx + cos * vy;
            out.px += 0.5 * (vx + out.vx) * dt;
            out.py += 0.5 * (vy + out.vy) * dt;
        }
        out
    }

    /// Its report at step `k` (time `t_s`), when one is due.
    fn report(&mut self, k: usize, t_s: f64, s: &PlanarState) -> Option<VesselReport> {
        if !k.is_multiple_of(self.report_every_steps) {
            return None;
        }
        let rng = &mut self.rng;
        Some(self.motion.report(|| gaussian(rng), t_s, s))
    }
}

impl<'a> Flight<'a> {
    /// The scenario's start; a heaving deck's boat has watched [`HEAVE_WARM_UP_S`] of it.
    fn new(config: &Config, options: &'a SimOptions) -> Result<Self, SimError> {
        let driver = DriverOptions {
            solver_time_limit: options.solver_time_limit,
            stopwatch: Some(rendezvous_daemon::clock::STOPWATCH),
        };
        let params = ControlParams::new(config, driver)?;
        let sc = &config.scenario;
        let to_boat = options.delay_to_boat_steps.unwrap_or(options.delay_steps);
        let to_drone = options.delay_to_drone_steps.unwrap_or(options.delay_steps);
        let mut flight = Self {
            options,
            models: params.models.clone(),
            geometry: SafetyGeometry::new(config),
            algorithm: params.algorithm,
            ts: params.ts,
            c: params.cascading.c,
            horizon: params.horizon,
            uav: UavController::new(params.clone())?,
            usv: UsvController::new(params)?,
            drone: PlanarState::new(
                sc.uav_position_m[0],
                sc.uav_position_m[1],
                sc.uav_velocity_mps[0],
                sc.uav_velocity_mps[1],
            ),
            vertical: VerticalState {
                h: sc.uav_height_m,
                w: sc.uav_climb_mps,
            },
            boat: PlanarState::new(
                sc.usv_position_m[0],
                sc.usv_position_m[1],
                sc.usv_velocity_mps[0],
                sc.usv_velocity_mps[1],
            ),
            rng: ChaCha8Rng::seed_from_u64(options.seed),
            to_usv: Link::new(to_boat, options.loss, options.dropout_steps),
            to_uav: Link::new(to_drone, options.loss, options.dropout_steps),
            uav_job: None,
            usv_job: None,
            uav_times: Vec::with_capacity(options.max_steps),
            usv_times: Vec::with_capacity(options.max_steps),
            outer_max: None,
            score: LandingScore::new(config),
            fallback_steps: 0,
            peer_lost_steps: 0,
            steps: 0,
            wire: match options.wire {
                true => Some(
                    Wire::new(config, options.seed, options.estimated_clock)
                        .ok_or(SimError::Handshake)?,
                ),
                false => None,
            },
            vessel: LocalVessel::new(config, options.seed),
        };
        if options.heave.is_some() && options.heave_estimate {
            let warm = (HEAVE_WARM_UP_S / flight.ts).round() as usize;
            for i in (1..=warm).rev() {
                let t = -(i as f64) * flight.ts;
                let (z, v) = flight.deck_at(t);
                flight.usv.observe_deck(t, z, v);
            }
            while flight.usv.poll_transmit().is_some() {}
        }
        flight.score_at(0.0);
        Ok(flight)
    }

    /// The deck's heave at `t`: displacement [m] and rate [m/s].
    fn deck_at(&self, t: f64) -> (f64, f64) {
        self.options.heave.map_or((0.0, 0.0), |h| h.at(t))
    }

    /// The truth at `t` for the scorer: relative to the deck, in contact at or below it.
    fn score_at(&mut self, t: f64) {
        let (z, vz) = self.deck_at(t);
        let (h, w) = (self.vertical.h - z, self.vertical.w - vz);
        self.score.sample(&TruthSample {
            t_s: t,
            distance_m: Some(self.drone.distance(&self.boat)),
            height_m: h,
            climb_mps: w,
            absolute_climb_mps: self.vertical.w,
            in_contact: h <= 0.0,
        });
    }

    /// Step `k` of both controllers, in the module's order: the outer solves due, the boat,
    /// then the drone. Its trace row.
    fn step(&mut self, k: usize) -> Result<TraceRow, SimError> {
        let now = k as f64 * self.ts;
        if let Some(done) = take_due(&mut self.uav_job, k)? {
            self.outer_max = Some(self.outer_max.unwrap_or(0.0).max(ms(done.1)));
            self.uav.handle_job_result(done.0);
        }
        if let Some(done) = take_due(&mut self.usv_job, k)? {
            self.outer_max = Some(self.outer_max.unwrap_or(0.0).max(ms(done.1)));
            self.usv.handle_job_result(done.0);
        }
        let probe = (PROBE_EVERY_S / self.ts).round().max(1.0) as usize;
        if k > 0 && k.is_multiple_of(probe) {
            for boat in [true, false] {
                if let Some(w) = &mut self.wire {
                    let end = if boat { &mut w.boat } else { &mut w.drone };
                    end.handle_timer(link_time_us(now));
                }
                self.flush(boat, k);
            }
        }
        let (boat_step, usv_ms) = self.boat_step(k, now);
        let (drone_step, uav_ms) = self.drone_step(k, now);
        Ok(self.row(k, now, &drone_step, &boat_step, (uav_ms, usv_ms)))
    }

    /// Sends the boat's (`from_boat`; else the drone's) message `msg` at step `k`: through
    /// its end of the wire when there is one.
    fn transmit(&mut self, from_boat: bool, k: usize, msg: PeerMessage) {
        match &mut self.wire {
            Some(w) => {
                let end = if from_boat { &mut w.boat } else { &mut w.drone };
                end.send(&msg);
                self.flush(from_boat, k);
            }
            None => {
                let link = if from_boat {
                    &mut self.to_uav
                } else {
                    &mut self.to_usv
                };
                link.send(k, Payload::Message(msg), &mut self.rng);
            }
        }
    }

    /// Puts the datagrams queued at the boat's (else the drone's) end of the wire on its link.
    fn flush(&mut self, from_boat: bool, k: usize) {
        let Self {
            wire,
            to_uav,
            to_usv,
            rng,
            ..
        } = self;
        let Some(w) = wire else { return };
        let (end, link) = if from_boat {
            (&mut w.boat, to_uav)
        } else {
            (&mut w.drone, to_usv)
        };
        while let Some(d) = end.poll_transmit() {
            link.send(k, Payload::Datagram(d), rng);
        }
    }

    /// The controller messages that reach the boat (`at_boat`; else the drone) at step `k`:
    /// datagrams pass its end of the wire, whose answers (clock probes) go back at once.
    fn receive(&mut self, at_boat: bool, k: usize, now: f64) -> Vec<PeerMessage> {
        let link = if at_boat {
            &mut self.to_usv
        } else {
            &mut self.to_uav
        };
        let mut out = Vec::new();
        for payload in link.deliver(k) {
            match (payload, &mut self.wire) {
                (Payload::Message(m), _) => out.push(m),
                (Payload::Datagram(d), Some(w)) => {
                    let end = if at_boat { &mut w.boat } else { &mut w.drone };
                    if let Ok(rendezvous_core::link::Incoming::Control(m)) =
                        end.handle_datagram(link_time_us(now), &d)
                    {
                        out.push(m);
                    }
                }
                (Payload::Datagram(_), None) => {}
            }
        }
        self.flush(at_boat, k);
        out
    }

    /// The boat's step at `now`: its messages due, its deck, its step and what it sends.
    fn boat_step(&mut self, k: usize, now: f64) -> (UsvStep, f64) {
        for msg in self.receive(true, k, now) {
            self.usv.handle_peer(msg);
        }
        let (deck_z, deck_vz) = self.deck_at(now);
        if self.options.heave.is_some() && self.options.heave_estimate {
            self.usv.observe_deck(now, deck_z, deck_vz);
        }
        if let Some(report) = self
            .vessel
            .as_mut()
            .and_then(|v| v.report(k, now, &self.boat))
        {
            self.usv.observe_vessel(report);
        }
        let t = Instant::now();
        let step = self.usv.step(now, &self.boat);
        let usv_ms = ms(t.elapsed());
        self.usv_times.push(usv_ms);
        while let Some(msg) = self.usv.poll_transmit() {
            self.transmit(true, k, msg);
        }
        if let Some(job) = self.usv.poll_job() {
            let blocking = job.blocking;
            let usv = &mut self.usv;
            self.usv_job = start(
                job,
                blocking,
                k + self.c,
                UsvJob::run,
                |done| usv.handle_job_result(done),
                &mut self.outer_max,
            );
            // A blocking job was delivered inline; its plan goes out now.
            while let Some(msg) = self.usv.poll_transmit() {
                self.transmit(true, k, msg);
            }
        }
        (step, usv_ms)
    }

    /// The drone's step at `now`: its messages due (the deck's frequency off by
    /// `deck_omega_error`), its step on the true state and what it sends.
    fn drone_step(&mut self, k: usize, now: f64) -> (UavStep, f64) {
        for msg in self.receive(false, k, now) {
            let msg = match msg {
                PeerMessage::Deck(mut d) if self.options.deck_omega_error != 0.0 => {
                    d.omega_rps *= 1.0 + self.options.deck_omega_error;
                    PeerMessage::Deck(d)
                }
                m => m,
            };
            self.uav.handle_peer(msg);
        }
        let meas = UavMeasurement {
            planar: self.drone,
            vertical: self.vertical,
            heading_enu_rad: 0.0,
        };
        let t = Instant::now();
        let step = self.uav.step(now, &meas);
        let uav_ms = ms(t.elapsed());
        self.uav_times.push(uav_ms);
        let report = &step.report;
        if matches!(report.mode, UavMode::Fallback)
            || (matches!(report.mode, UavMode::Hover) && self.uav.plan().is_some())
        {
            self.fallback_steps += 1;
        }
        self.peer_lost_steps += u64::from(report.peer_lost);
        while let Some(msg) = self.uav.poll_transmit() {
            self.transmit(false, k, msg);
        }
        if let Some(job) = self.uav.poll_job() {
            let blocking = job.blocking;
            let uav = &mut self.uav;
            self.uav_job = start(
                job,
                blocking,
                k + self.c,
                UavJob::run,
                |done| uav.handle_job_result(done),
                &mut self.outer_max,
            );
            while let Some(msg) = self.uav.poll_transmit() {
                self.transmit(false, k, msg);
            }
        }
        (step, uav_ms)
    }

    /// The trace row of step `k`: the states before the plants move, the commands.
    fn row(
        &self,
        k: usize,
        now: f64,
        d: &UavStep,
        b: &UsvStep,
        (uav_ms, usv_ms): (f64, f64),
    ) -> TraceRow {
        let (drone, boat, vertical) = (&self.drone, &self.boat, &self.vertical);
        let (deck_z, deck_vz) = self.deck_at(now);
        let (command, attitude, report) = (&d.command, &d.attitude, &d.report);
        TraceRow {
            k,
            t_s: now,
            uav_px: drone.px,
            uav_py: drone.py,
            uav_vx: drone.vx,
            uav_vy: drone.vy,
            uav_h: vertical.h,
            uav_w: vertical.w,
            usv_px: boat.px,
            usv_py: boat.py,
            usv_vx: boat.vx,
            usv_vy: boat.vy,
            ax: command.ax,
            ay: command.ay,
            w_des: command.w_des,
            axb: b.command[0],
            ayb: b.command[1],
            roll_deg: attitude.roll_rad.to_degrees(),
            pitch_deg: attitude.pitch_rad.to_degrees(),
            d_m: drone.distance(boat),
            min_safe_height_m: self.geometry.min_height(drone.distance(boat)) + deck_z,
            safety_violation_m: self
                .geometry
                .penetration(drone.distance(boat), vertical.h - deck_z),
            b_stages: report.stages_in_zone,
            plan_age_steps: report.peer_age_steps,
            uav_mode: report.mode,
            usv_mode: b.report.mode,
            uav_solve_ms: [report.horizontal, report.vertical]
                .iter()
                .flatten()
                .map(|i| i.solve_time_s * 1e3)
                .sum(),
            usv_solve_ms: b.report.info.map_or(0.0, |i| i.solve_time_s * 1e3),
            uav_step_ms: uav_ms,
            usv_step_ms: usv_ms,
            deck_z_m: deck_z,
            deck_vz_mps: deck_vz,
            uav_guarded: report.guarded,
        }
    }

    /// The plants over one step under the row's commands: exact discretisations of the
    /// linear models, plus the disturbance.
    fn advance_plants(&mut self, row: &TraceRow) {
        let sigma = self.options.accel_noise_mps2;
        let rng = &mut self.rng;
        let mut noise = || {
            if sigma > 0.0 {
                sigma * gaussian(rng)
            } else {
                0.0
            }
        };
        let (nx, ny, bx, by) = (noise(), noise(), noise(), noise());
        let m = &self.models;
        let x = m.uav_x.step(self.drone.axis(0), row.ax + nx);
        let y = m.uav_y.step(self.drone.axis(1), row.ay + ny);
        self.drone = PlanarState::from_axes(x, y);
        let v = m.uav_v.step(self.vertical.as_array(), row.w_des);
        self.vertical = VerticalState { h: v[0], w: v[1] };
        match &self.vessel {
            Some(v) => self.boat = v.course(&self.boat, self.ts),
            None => {
                let x = m.usv.step(self.boat.axis(0), row.axb + bx);
                let y = m.usv.step(self.boat.axis(1), row.ayb + by);
                self.boat = PlanarState::from_axes(x, y);
            }
        }
    }

    /// After the landed height: the last centimetres at a fixed descent relative to the deck
    /// as the drone predicts it, until the true deck is met.
    fn touchdown_phase(&mut self) {
        if self.score.touchdown().is_none() {
            return;
        }
        let mut t = self.steps as f64 * self.ts;
        for _ in 0..(CONTACT_TIMEOUT_S / self.ts) as usize {
            let deck = self.uav.deck_at(t).unwrap_or_default();
            let w_des = deck.vz_mps + CONTACT_DESCENT_MPS;
            let v = self.models.uav_v.step(self.vertical.as_array(), w_des);
            self.vertical = VerticalState { h: v[0], w: v[1] };
            t += self.ts;
            self.score_at(t);
            if self.score.contact_mps().is_some() {
                break;
            }
        }
    }

    /// Joins outer solves still running (no thread outlives the run): the summary.
    fn finish(mut self) -> Result<SimSummary, SimError> {
        if let Some(r) = self.uav_job.take() {
            r.handle.join().map_err(|_| SimError::Worker)?;
        }
        if let Some(r) = self.usv_job.take() {
            r.handle.join().map_err(|_| SimError::Worker)?;
        }
        let score = &self.score;
        let landing = score.touchdown();
        let (median, max) = median_and_max(self.uav_times);
        let (usv_median, usv_max) = median_and_max(self.usv_times);
        let (algorithm, c, ts) = (self.algorithm, self.c, self.ts);
        Ok(SimSummary {
            algorithm,
            horizon: self.horizon,
            delay_steps: self.options.delay_steps,
            landed: landing.is_some(),
            landing_time_s: landing.map(|l| l.t_s),
            steps: self.steps,
            max_safety_violation_m: score.max_violation_m(),
            max_vertical_violation_m: score.max_vertical_violation_m(),
            min_touchdown_speed_margin_mps: score.min_touchdown_margin_mps(),
            touchdown_speed_mps: landing.map(|l| l.climb_mps),
            touchdown_distance_m: landing.map(|l| l.distance_m),
            contact_speed_mps: score.contact_mps(),
            median_step_ms: median,
            max_step_ms: max,
            usv_median_step_ms: usv_median,
            usv_max_step_ms: usv_max,
            max_outer_solve_ms: self.outer_max,
            outer_budget_ms: (algorithm == Algorithm::Cascading).then_some(c as f64 * ts * 1e3),
            solver_failures: self.uav.failures() + self.usv.failures(),
            fallback_steps: self.fallback_steps,
            peer_lost_steps: self.peer_lost_steps,
            datagrams_sent: self.to_usv.sent + self.to_uav.sent,
            datagrams_lost: self.to_usv.lost + self.to_uav.lost,
            seed: self.options.seed,
        })
    }
}

fn take_due<T>(slot: &mut Option<Running<T>>, k: usize) -> Result<Option<(T, Duration)>, SimError> {
    match slot {
        Some(r) if r.due <= k => {
            // Invariant: the match arm just saw `Some`.
            let r = slot.take().ok_or(SimError::Worker)?;
            r.handle.join().map(Some).map_err(|_| SimError::Worker)
        }
        _ => Ok(None),
    }
}

/// Starts an outer solve on a worker thread, due back at step `due`. A blocking one (the
/// vehicle has no plan yet) runs here and is delivered at once, as Algorithm 4 solves before
/// its loop; then nothing is left running.
fn start<J: Send + 'static, T: Send + 'static>(
    job: J,
    blocking: bool,
    due: usize,
    run: fn(J) -> T,
    deliver: impl FnOnce(T),
    outer_max: &mut Option<f64>,
) -> Option<Running<T>> {
    if blocking {
        let t = Instant::now();
        let done = run(job);
        *outer_max = Some(outer_max.unwrap_or(0.0).max(ms(t.elapsed())));
        deliver(done);
        return None;
    }
    Some(spawn(job, run, due))
}
