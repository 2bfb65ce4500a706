//! What every drone algorithm shares ([`DroneCore`]): the boat's data as received, the plan
//! followed and its exchange bookkeeping, the commands on their way through the autopilot's
//! delays (the Smith predictors), and the laws every algorithm falls back on — the inner
//! tracking of a plan, the descent guard, hover and brake, the lost-link climb.

use std::collections::VecDeque;

use super::{
    BoatReport, DESCENT_GUARD_HORIZON_S, GUARD_ESCAPE_S, UavCommand, UavMeasurement, UavMode,
    UavReport, command_from_plan, planned_state,
};
use crate::control::exchange::PlanBook;
use crate::control::gusts::ClimbDisturbance;
use crate::control::laws::{brake, planned_at, track};
use crate::control::planner::{BoatKnowledge, DronePlanning, PlanError, UavPlan, UavPlanInput};
use crate::control::{ControlParams, PeerMessage};
use crate::heave::{DeckMotion, DeckPoint};
use crate::plan::{PlanarState, TimedPlan, VerticalState, age_steps};
use crate::vessel::VesselEstimate;

/// How many standard errors of a vessel's predicted position the touchdown decision allows
/// for (as the heave prediction's `heave::MARGIN_SIGMAS`).
pub const VESSEL_MARGIN_SIGMAS: f64 = crate::heave::MARGIN_SIGMAS;

/// The state every drone algorithm keeps, and the laws they share.
#[derive(Debug)]
pub(crate) struct DroneCore {
    pub(super) p: ControlParams,
    /// `None` while lent to a cascading job.
    pub(super) planner: Option<Box<dyn DronePlanning>>,
    pub(super) plan: Option<UavPlan>,
    pub(super) boat_state: Option<BoatReport>,
    pub(super) boat_plan: Option<TimedPlan>,
    pub(super) k: u64,
    pub(super) outbox: VecDeque<PeerMessage>,
    /// Solves that failed, counted over the controller's life.
    pub(super) failures: u64,
    /// The climb commands of the last `climb_delay_steps` steps, oldest first: still on
    /// their way through the autopilot's delay.
    pub(super) climb_in_flight: VecDeque<f64>,
    /// The acceleration commands of the last `attitude_delay_steps` steps, oldest first:
    /// still on their way through the autopilot's attitude response.
    pub(super) accel_in_flight: VecDeque<[f64; 2]>,
    /// The last measurement a step was given, and its open-loop continuation through a
    /// telemetry hold (`UavController::telemetry_hold`).
    pub(super) last_measured: Option<UavMeasurement>,
    pub(super) last_measured_at: Option<f64>,
    pub(super) dead_reckoned: Option<UavMeasurement>,
    /// The plan exchange's numbers, promise and link delay.
    pub(super) book: PlanBook,
    /// When a boat message last arrived (at step granularity).
    pub(super) last_heard_s: Option<f64>,
    /// The boat's link session was replaced (its daemon restarted) and nothing has come in
    /// the new one yet: the link counts as lost.
    pub(super) awaiting_restarted_peer: bool,
    /// The boat's newest deck-motion estimate (`None`: a flat deck at nominal height).
    pub(super) deck: Option<DeckMotion>,
    /// A vessel that does not cooperate: its newest estimate, and how many have come (the
    /// revision of the course plan made from each).
    pub(super) vessel: Option<VesselEstimate>,
    pub(super) vessel_revision: u32,
    /// The configured delays [steps] (attitude, climb), before the link's round trip is
    /// added (`set_link_delay_steps`).
    base_delay_steps: (usize, usize),
    /// How much of the climb rate the vertical model does not explain (`control::gusts`).
    pub(super) gusts: ClimbDisturbance,
}

impl DroneCore {
    pub(super) fn new(p: ControlParams, planner: Box<dyn DronePlanning>) -> Self {
        Self {
            base_delay_steps: (p.attitude_delay_steps, p.climb_delay_steps),
            p,
            planner: Some(planner),
            plan: None,
            boat_state: None,
            boat_plan: None,
            k: 0,
            outbox: VecDeque::new(),
            failures: 0,
            climb_in_flight: VecDeque::new(),
            accel_in_flight: VecDeque::new(),
            last_measured: None,
            last_measured_at: None,
            dead_reckoned: None,
            book: PlanBook::new(),
            last_heard_s: None,
            awaiting_restarted_peer: false,
            deck: None,
            vessel: None,
            vessel_revision: 0,
            gusts: ClimbDisturbance::default(),
        }
    }

    /// Takes a message from the boat. Older data than what is held is ignored (reordering).
    pub(super) fn handle_peer(&mut self, msg: PeerMessage) {
        match msg {
            PeerMessage::UsvState {
                t_s,
                state,
                applied,
                following_t0_s,
            } => {
                if state.is_finite()
                    && applied.iter().all(|a| a.is_finite())
                    && self.boat_state.is_none_or(|b| t_s > b.t_s)
                {
                    self.book.heard = true;
                    self.boat_state = Some(BoatReport {
                        t_s,
                        state,
                        applied,
                        following_t0_s: following_t0_s.filter(|t| t.is_finite()),
                    });
                }
            }
            // Beside a vessel the boat's plan is the vessel's predicted course, nothing else.
            PeerMessage::Plan(plan) if self.p.cooperative => {
                self.book.receive(&mut self.boat_plan, plan)
            }
            PeerMessage::Plan(_) => {}
            PeerMessage::Deck(deck) => {
                if deck.invalid_field().is_none() && self.deck.is_none_or(|d| deck.t_s > d.t_s) {
                    self.deck = Some(deck);
                }
            }
            PeerMessage::Vessel(v) => self.handle_vessel(v),
            // The drone never receives boat inputs; drop it.
            PeerMessage::UsvInputs { .. } => {}
        }
    }

    /// A vessel estimate becomes the boat's plan: the course it predicts from the estimate's
    /// time over the horizon, the delays and the longest link age the drone accepts, so
    /// that a plan aged by the link still covers the horizon without extrapolation.
    fn handle_vessel(&mut self, v: VesselEstimate) {
        // A boat that cooperates sends its plans, never a vessel's estimate.
        if self.p.cooperative
            || v.invalid_field().is_some()
            || self.vessel.is_some_and(|o| v.t_s <= o.t_s)
        {
            return;
        }
        let ts = self.p.ts;
        let aged = (self.p.max_link_delay_s.max(self.p.peer_lost_after_s) / ts).ceil() as usize;
        let n = self.p.horizon + 1 + aged + self.p.attitude_delay_steps + self.p.climb_delay_steps;
        self.vessel = Some(v);
        self.vessel_revision += 1;
        let mut course = TimedPlan::new(v.t_s, v.course(v.t_s, n, ts));
        course.revision = self.vessel_revision;
        self.book.receive(&mut self.boat_plan, course);
    }

    /// How much farther [m] than predicted the vessel may be at `t_s`: its estimate's
    /// spread there, [`VESSEL_MARGIN_SIGMAS`] standard errors, at most ds − dl (more would
    /// keep the drone above hs at any distance). 0 for a boat that cooperates.
    pub(super) fn vessel_margin_m(&self, t_s: f64) -> f64 {
        let g = &self.p.geometry;
        self.vessel.map_or(0.0, |v| {
            (VESSEL_MARGIN_SIGMAS * v.spread_m(t_s)).min(g.ds - g.dl)
        })
    }

    /// The boat's link session was replaced: its daemon restarted, so the plan numbers it
    /// answered belong to another process. What it sent before stays the best knowledge of
    /// where the boat is (the descent guard uses it), but the link counts as lost — the
    /// drone climbs to hs — until data of the new session arrive.
    pub(super) fn handle_peer_restart(&mut self) {
        self.awaiting_restarted_peer = true;
        self.book.answered = 0;
    }

    /// The deck predicted at `t_s` from the boat's newest estimate (`None`: none received;
    /// the deck is then flat at nominal height).
    pub(super) fn deck_at(&self, t_s: f64) -> Option<DeckPoint> {
        self.deck.map(|d| d.predict(t_s))
    }

    /// The boat's newest deck-motion estimate.
    pub(super) fn deck(&self) -> Option<&DeckMotion> {
        self.deck.as_ref()
    }

    /// How high [m] the deck can come, with its margin (0 without an estimate): away from
    /// the boat the drone keeps hs above that.
    pub(super) fn deck_crest(&self) -> f64 {
        self.deck.map_or(0.0, |d| d.crest_m().max(0.0))
    }

    /// Makes `plan` the one followed and published, with the next revision number; it
    /// answers the boat's plan number `answers`.
    pub(super) fn commit(&mut self, plan: UavPlan, answers: u32) {
        self.book.commit(answers);
        self.plan = Some(plan);
    }

    /// The number of the boat's newest plan (0: none yet).
    pub(super) fn boat_revision(&self) -> u32 {
        self.boat_plan.as_ref().map_or(0, |b| b.revision)
    }

    /// How many steps a plan made at `now_s` keeps of the committed one (`PlanBook`).
    pub(super) fn frozen_steps(&self, now_s: f64) -> usize {
        self.book
            .frozen_steps(now_s, self.p.ts, self.p.max_frozen_steps)
    }

    /// The companion link's round trip [steps] joins the autopilot's own delays: the Smith
    /// predictors and the plans' leads cover both (`mission::latency`). Horizontally only
    /// where the profile predicts the attitude lag at all: PX4's does not (its SIH flights
    /// went unsafe with it, `docs/autopilots.md`: the horizontal model has no drag, and SIH
    /// has 1 N per m/s of it), and over a 0.3 s round trip the accelerations in flight
    /// predicted a velocity the drone never reached, chasing a boat it never caught.
    pub(super) fn set_link_delay_steps(&mut self, steps: usize) {
        let (attitude, climb) = self.base_delay_steps;
        if attitude > 0 {
            self.p.attitude_delay_steps = attitude + steps;
        }
        self.p.climb_delay_steps = climb + steps;
    }

    /// The round trip [steps] the predictors cover beyond the configured delays (the climb
    /// delay always carries it).
    pub(super) fn link_delay_steps(&self) -> usize {
        self.p.climb_delay_steps - self.base_delay_steps.1
    }

    /// A command sent now (by a step, or by the driver without one: a hold while telemetry
    /// is bad): on its way through the delays like the others.
    pub(super) fn note_command(&mut self, c: &UavCommand) {
        if self.p.climb_delay_steps > 0 && c.w_des.is_finite() {
            self.climb_in_flight.push_back(c.w_des);
            while self.climb_in_flight.len() > self.p.climb_delay_steps {
                self.climb_in_flight.pop_front();
            }
        }
        if self.p.attitude_delay_steps > 0 && c.ax.is_finite() && c.ay.is_finite() {
            self.accel_in_flight.push_back([c.ax, c.ay]);
            while self.accel_in_flight.len() > self.p.attitude_delay_steps {
                self.accel_in_flight.pop_front();
            }
        }
    }

    /// `m` with its vertical state moved on over the climb delay by the vertical model and
    /// the climb commands already sent, and its horizontal state over the attitude lag by
    /// the horizontal models and the accelerations already sent (Smith predictors: the
    /// command decided now acts only then, so the plans start there). Unchanged without
    /// delays.
    pub(super) fn predicted(&self, m: &UavMeasurement) -> UavMeasurement {
        let mut p = *m;
        let models = &self.p.models;
        let mut x = [m.vertical.h, m.vertical.w];
        for &w in &self.climb_in_flight {
            x = models.uav_v.step(x, w);
        }
        p.vertical = VerticalState { h: x[0], w: x[1] };
        let (mut ex, mut ny) = (m.planar.axis(0), m.planar.axis(1));
        for &[ax, ay] in &self.accel_in_flight {
            ex = models.uav_x.step(ex, ax);
            ny = models.uav_y.step(ny, ay);
        }
        p.planar = PlanarState::from_axes(ex, ny);
        p
    }

    /// The previous plan followed with the inner feedback (cascading's, on the error to its
    /// states: open loop, its inputs alone drifted the drone 1.3 m off the plan and 0.1 m
    /// into the unsafe region over 1.5 s of solver time-outs), or hover when it has run out.
    /// The planned states are moved by where the boat is now against where the plan
    /// expected it (`boat_now`, the latest knowledge): what the plan keeps is the drone's
    /// place relative to the deck, not a place on the sea (tracking the old plan's absolute
    /// states drifted the drone 1.6 m away from a boat that re-planned, and 0.5 m into the
    /// unsafe region, over 1.5 s of solver time-outs with ArduCopter's climb lag).
    pub(super) fn follow_previous(
        &self,
        now_s: f64,
        m: &UavMeasurement,
        boat_now: Option<PlanarState>,
        report: &mut UavReport,
    ) -> UavCommand {
        if let Some(plan) = &self.plan {
            let j = age_steps(plan.t0_s, now_s, self.p.ts);
            // Feedback needs a measurement: without a finite one, the plan's inputs alone.
            let finite =
                m.planar.is_finite() && m.vertical.h.is_finite() && m.vertical.w.is_finite();
            let c = if finite && j < plan.horizontal.inputs.len() {
                let shift = boat_now
                    .filter(PlanarState::is_finite)
                    .zip(plan.boat.get(j))
                    .map(|(now, then)| now.minus(then));
                self.track_plan(plan, j, m, shift)
            } else {
                command_from_plan(plan, j)
            };
            if let Some(c) = c {
                report.mode = UavMode::Fallback;
                report.plan_index = Some(j);
                report.stages_in_zone = plan.stages_in_zone;
                return c;
            }
        }
        report.mode = UavMode::Hover;
        self.hover(m)
    }

    /// The inputs of a plan made for `t0_s` from `m` (its states predicted over the attitude
    /// and climb delays) against `boat`.
    pub(super) fn plan_input(
        &self,
        t0_s: f64,
        m: &UavMeasurement,
        boat: BoatKnowledge,
    ) -> UavPlanInput {
        UavPlanInput {
            t0_s,
            planar: m.planar,
            horizontal_lead_steps: self.p.attitude_delay_steps,
            vertical: m.vertical,
            vertical_lead_steps: self.p.climb_delay_steps,
            boat,
            deck: self.deck,
            boat_margin_m: match self.vessel {
                Some(_) => (0..=self.p.horizon)
                    .map(|i| {
                        let lead = (self.p.attitude_delay_steps + i) as f64 * self.p.ts;
                        self.vessel_margin_m(t0_s + lead)
                    })
                    .collect(),
                None => Vec::new(),
            },
        }
    }

    /// `m` moved on `steps` steps by the models under the inner feedback on `plan` from its
    /// step `j`: where the drone will be when a plan solved now takes over.
    pub(super) fn predicted_under_plan(
        &self,
        plan: &UavPlan,
        j: usize,
        m: &UavMeasurement,
        steps: usize,
    ) -> UavMeasurement {
        let models = &self.p.models;
        let mut x = *m;
        for i in 0..steps {
            let Some(c) = self.track_plan(plan, j + i, &x, None) else {
                break;
            };
            let ex = models.uav_x.step(x.planar.axis(0), c.ax);
            let ny = models.uav_y.step(x.planar.axis(1), c.ay);
            x.planar = PlanarState::from_axes(ex, ny);
            let v = models.uav_v.step(x.vertical.as_array(), c.w_des);
            x.vertical = VerticalState { h: v[0], w: v[1] };
        }
        x
    }

    /// The inner feedback on `plan` at its step `j`: the planned inputs as feedforward (if
    /// configured) plus gains on the error to the planned states (moved by `shift`, when
    /// given), horizontal and vertical; `None` for an empty plan.
    pub(super) fn track_plan(
        &self,
        plan: &UavPlan,
        j: usize,
        m: &UavMeasurement,
        shift: Option<PlanarState>,
    ) -> Option<UavCommand> {
        let ts = self.p.ts;
        let cp = &self.p.cascading;
        let (x_plan, ff) = planned_at(&plan.horizontal, j, ts, self.p.extrapolation)?;
        let x_plan = shift.map_or(x_plan, |s| x_plan.plus(&s));
        let ff = if cp.feedforward { ff } else { [0.0, 0.0] };
        let [ax, ay] = track(ff, &x_plan, &m.planar, &cp.uav_gains, &self.p.uav);
        // Vertical: past the plan's end hold its last state with no feedforward.
        let last = plan.vertical.states.len().saturating_sub(1);
        let v_plan = plan
            .vertical
            .states
            .get(j.min(last))
            .copied()
            .unwrap_or(m.vertical);
        let w_ff = if cp.feedforward {
            plan.vertical.inputs.get(j).copied().unwrap_or(0.0)
        } else {
            0.0
        };
        let g = cp.uav_vertical_gain;
        let w_des = w_ff + g[0] * (v_plan.h - m.vertical.h) + g[1] * (v_plan.w - m.vertical.w);
        Some(UavCommand {
            ax,
            ay,
            w_des: w_des.clamp(self.p.wmin, self.p.wmax),
        })
    }

    /// Cascading's inner loop follows a plan made up to c steps ago; when the drone lags its
    /// plan horizontally, the planned descent no longer matches the true distance. The guard
    /// bounds the climb command from below by the measured margin to the unsafe region,
    /// `w_des ≥ −(h − h_min(d)) / (τw + DESCENT_GUARD_HORIZON_S)`, so the drone never
    /// descends faster than it can stop before the boundary. The boat is taken to be
    /// farther than its estimate by how far it can have strayed from it since the data were
    /// fresh, `½·a_max·age²` (at most ds): an estimate extrapolated over a lossy link can be
    /// a metre off after a second; a vessel by its estimate's spread then
    /// ([`Self::vessel_margin_m`]). Returns whether it acted.
    pub(super) fn guard_descent(
        &self,
        c: &mut UavCommand,
        m: &UavMeasurement,
        boat: &PlanarState,
        age_s: f64,
        path: Option<&[PlanarState]>,
    ) -> bool {
        let horizon = self.guard_horizon_s();
        let g = &self.p.geometry;
        // A vessel's tracker measures how far it strays from its prediction: its spread
        // over the age and the horizon replaces the assumed stray.
        let margin_d = match self.vessel {
            Some(v) => self.vessel_margin_m(v.t_s + age_s + horizon),
            None => (0.5 * self.p.boat_stray_accel_mps2 * age_s * age_s).min(g.ds),
        };
        let bound_now = g.min_height(m.planar.distance(boat) + margin_d);
        // The bound the drone must not be under: the one now while it follows a plan (the
        // path rule looks ahead itself); else the tighter of the bounds now and where both
        // are heading within the horizon.
        let bound = match path {
            Some(_) => bound_now,
            None => bound_now.max(
                g.min_height(m.planar.coast(horizon).distance(&boat.coast(horizon)) + margin_d),
            ),
        };
        let margin = m.vertical.h - bound;
        let floor = match path {
            // Inside the region already: out of it within GUARD_ESCAPE_S, not the horizon.
            _ if margin < 0.0 => -margin / GUARD_ESCAPE_S,
            Some(path) => self.path_floor(m, boat, path, margin_d),
            None => -margin / horizon,
        }
        .clamp(self.p.wmin, self.p.wmax);
        if c.w_des < floor {
            c.w_des = floor;
            true
        } else {
            false
        }
    }

    /// The guard's floor on the climb command while the drone follows a plan whose path
    /// over the guard horizon is `path` ([`Self::guard_path`]), the boat coasting: the
    /// lowest constant command `w_c` after which the drone could still stop above the
    /// region at every step `t` of the path. With the first-order climb response (τw) and
    /// its dead time δ, commanding `w_c` until t and 0 from then stops the drone at
    /// `h + w0·(δ + τw) + w_c·t` (the lag's travel does not depend on when it stops), so
    /// `w_c ≥ max_t (h_min(d(t)) − h − w0·(δ + τw)) / t`, with w0 counted only when
    /// descending. Against a boundary that stays where it is, the last step binds and this
    /// is the coasting rule's `−margin / horizon` with the drone's momentum added; where
    /// the drone's plan enters ds before the drone could reach hs, it lets the drone arrive
    /// at hs as the boundary falls away, which the rule on the distance now held back.
    /// The boat coasts, as in the other rule: taking its plan instead (the boat decelerating
    /// to meet the drone) let the SITL's cascading fault rows into the unsafe region once the
    /// boat's course weight was lowered (2 of 25 at weight 5, up to 0.197 m; 12 at 3), where
    /// its hull strays from its plans (docs/performance.md, "The guard, mended").
    fn path_floor(
        &self,
        m: &UavMeasurement,
        boat: &PlanarState,
        path: &[PlanarState],
        margin_d: f64,
    ) -> f64 {
        let ts = self.p.ts;
        let g = &self.p.geometry;
        let lag_s = self.p.climb_delay_steps as f64 * ts + self.p.attitude.tau_w;
        let stop_h = m.vertical.h + m.vertical.w.min(0.0) * lag_s;
        path.iter()
            .enumerate()
            .map(|(i, drone)| {
                let t = (i + 1) as f64 * ts;
                (g.min_height(drone.distance(&boat.coast(t)) + margin_d) - stop_h) / t
            })
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// How far ahead [s] the descent guard looks: the vertical response's time constant and
    /// a second to spare. (Adding the climb delay as well made cascading landings 12 %
    /// slower and kept none of the fault campaign's rows safer on the default SITL.)
    pub(super) fn guard_horizon_s(&self) -> f64 {
        self.p.attitude.tau_w + DESCENT_GUARD_HORIZON_S
    }

    /// Where the drone will be at each step of the guard horizon after `now_s` while it
    /// follows `plan`: the plan's states then, plus the drone's present error from the plan
    /// coasted (the inner loop closes the error; coasting it leaves it all). Coasting the
    /// drone instead took it to fly on past the boat while its plan braked over the deck,
    /// which held cascading's approach to hs back. `None` when the plan or the state is not
    /// finite.
    pub(super) fn guard_path(
        &self,
        plan: &UavPlan,
        now_s: f64,
        m: &PlanarState,
    ) -> Option<Vec<PlanarState>> {
        let ts = self.p.ts;
        let j = age_steps(plan.t0_s, now_s, ts);
        let steps = (self.guard_horizon_s() / ts).round().max(1.0) as usize;
        let now = planned_state(plan, j, &self.p)?;
        let (ex, ey) = (m.px - now.px, m.py - now.py);
        let (evx, evy) = (m.vx - now.vx, m.vy - now.vy);
        let path = (1..=steps)
            .map(|i| {
                let then = planned_state(plan, j + i, &self.p)?;
                let t = i as f64 * ts;
                Some(PlanarState::new(
                    then.px + ex + evx * t,
                    then.py + ey + evy * t,
                    then.vx + evx,
                    then.vy + evy,
                ))
            })
            .collect::<Option<Vec<_>>>()?;
        path.iter().all(PlanarState::is_finite).then_some(path)
    }

    /// Lost link: never descend; climb to the safe height hs (above the deck's crest when it
    /// heaves) with a 1 s time constant.
    pub(super) fn climb_to_safe_height(&self, m: &UavMeasurement) -> f64 {
        const CLIMB_TIME_S: f64 = 1.0;
        if !m.vertical.h.is_finite() {
            return 0.0;
        }
        let target = self.p.geometry.hs + self.deck_crest();
        ((target - m.vertical.h) / CLIMB_TIME_S).clamp(0.0, self.p.wmax)
    }

    /// Brake horizontally, hold altitude — or climb back to the plans' lowest height away
    /// from the boat (hs plus the plan margin) when below it: a hover may last, and riding
    /// the safe height's edge leaves noise and lag nothing to spare.
    pub(super) fn hover(&self, m: &UavMeasurement) -> UavCommand {
        const CLIMB_TIME_S: f64 = 1.0;
        let [ax, ay] = brake(&m.planar, &self.p.uav);
        let floor = self.p.geometry.hs + self.p.geometry.plan_margin + self.deck_crest();
        let w_des = if m.vertical.h.is_finite() && m.vertical.h < floor {
            ((floor - m.vertical.h) / CLIMB_TIME_S).clamp(0.0, self.p.wmax)
        } else {
            0.0
        };
        UavCommand { ax, ay, w_des }
    }

    /// Last line of defence: never a NaN or out-of-range command.
    pub(super) fn sanitise(&self, c: UavCommand, m: &UavMeasurement) -> UavCommand {
        if ![c.ax, c.ay, c.w_des].iter().all(|v| v.is_finite()) {
            let safe = PlanarState::default();
            let [ax, ay] = if m.planar.is_finite() {
                brake(&m.planar, &self.p.uav)
            } else {
                brake(&safe, &self.p.uav)
            };
            return UavCommand { ax, ay, w_des: 0.0 };
        }
        let [lx, ly] = [self.p.uav.axes[0].amax, self.p.uav.axes[1].amax];
        UavCommand {
            ax: c.ax.clamp(-lx, lx),
            ay: c.ay.clamp(-ly, ly),
            w_des: c.w_des.clamp(self.p.wmin, self.p.wmax),
        }
    }

    /// Queues the committed plan for the boat (sent again every step by the plan-exchanging
    /// algorithms, so that a lost datagram costs one step and the boat can tell the link's
    /// age); `now_s` is the sending time (`None`: the plan's own start), `pending_t0_s` when a
    /// plan waiting to take over starts (cascading).
    pub(super) fn publish(&mut self, now_s: Option<f64>, pending_t0_s: Option<f64>) {
        let Some(plan) = &self.plan else { return };
        if self
            .outbox
            .iter()
            .any(|m| matches!(m, PeerMessage::Plan(_)))
        {
            return;
        }
        let t0_s = plan.horizontal_t0_s(self.p.ts);
        let sent_s = now_s.unwrap_or(plan.t0_s);
        let states = plan.horizontal.states.clone();
        let message = self
            .book
            .message(&self.p, t0_s, states, sent_s, pending_t0_s);
        self.outbox.push_back(message);
    }

    /// What the drone knows of the boat at `now_s` from its newest plan (`None` before one),
    /// the plan-exchanging algorithms' knowledge.
    pub(super) fn plan_knowledge(
        &self,
        now_s: f64,
        report: &mut UavReport,
    ) -> Option<BoatKnowledge> {
        let ts = self.p.ts;
        let plan = self.boat_plan.as_ref()?;
        let l = plan.age_steps(now_s, ts);
        report.peer_age_steps = Some(l);
        plan.window(l, self.p.horizon + 1, ts, self.p.extrapolation)
            .map(BoatKnowledge::Plan)
    }

    /// Age [s] of the newest boat datagram by its sending time `sent_s` (`None` before any).
    pub(super) fn link_age_s(now_s: f64, sent_s: Option<f64>) -> Option<f64> {
        Some((now_s - sent_s?).max(0.0))
    }

    /// The lost-link rule: nothing heard from the boat for `peer_lost_after_s`, or what is
    /// heard took longer than `max_link_delay_s` to come (`link_age_s`; never before the
    /// first datagram: that is waiting, not a loss).
    pub(super) fn link_lost(&self, now_s: f64, link_age_s: Option<f64>) -> bool {
        let silent = self
            .last_heard_s
            .is_some_and(|t| now_s - t > self.p.peer_lost_after_s + 1e-9);
        let late = link_age_s.is_some_and(|a| a > self.p.max_link_delay_s + 1e-9);
        silent || late || self.awaiting_restarted_peer
    }

    /// Algorithms 1 and 2: solve every step, apply the first input. `pin`: the boat input
    /// the centralised problem holds its first stage at. Returns the command, and the new
    /// plan when there is one (its sending is the algorithm's).
    pub(super) fn receding_horizon(
        &mut self,
        now_s: f64,
        m: &UavMeasurement,
        boat: Option<BoatKnowledge>,
        pin: Option<[f64; 2]>,
        report: &mut UavReport,
    ) -> (UavCommand, bool) {
        let Some(boat) = boat else {
            report.mode = UavMode::WaitingForPeer;
            return (self.hover(m), false);
        };
        let boat_now = match &boat {
            BoatKnowledge::State(s) => Some(*s),
            BoatKnowledge::Plan(p) => p.first().copied(),
        };
        let input = self.plan_input(now_s, m, boat);
        if let Some(planner) = self.planner.as_mut() {
            planner.pin_boat_input(pin);
        }
        // Invariant: receding-horizon algorithms never lend the planner out.
        let result = match self.planner.as_mut() {
            Some(planner) => planner.plan(&input),
            None => Err(PlanError::NoReference),
        };
        match result {
            Ok(plan) => {
                report.mode = UavMode::Planned;
                report.plan_index = Some(0);
                report.horizontal = Some(plan.horizontal_info);
                report.vertical = Some(plan.vertical_info);
                report.stages_in_zone = plan.stages_in_zone;
                let command = command_from_plan(&plan, 0);
                self.commit(plan, self.boat_revision());
                (command.unwrap_or_else(|| self.hover(m)), true)
            }
            Err(e) => {
                self.failures += 1;
                report.failure = Some(e.to_string());
                (self.follow_previous(now_s, m, boat_now, report), false)
            }
        }
    }
}
