//! One control step of the drone mission: whether the telemetry can be flown on, the
//! controller's step under the task the phase calls for, the setpoint, and the phase rules on
//! what is known after it.

use mavlink::dialects::ardupilotmega::MavSeverity;
use tracing::{debug, info, warn};

use super::*;
use crate::mission::lull::LullChange;
use crate::mission::phase::{self, Decision, Facts};
use crate::plan::PlanarState;

impl DroneMission {
    /// The control period has come round at `now_s`: one step of the mission.
    pub(super) fn handle_tick(&mut self, now_s: f64) {
        if self.exit.is_some() {
            return;
        }
        let t = now_s;
        self.step_started_s = self.stopwatch.map(Stopwatch::now_s);
        self.report.steps += 1;
        self.tell_operator(t);
        let Some(sys) = self.tel.system_id else {
            return;
        };
        // The pilot took over: stop at once, whatever the telemetry (the HEARTBEAT is all it
        // takes; a stall must not keep the daemon commanding, and then asking for a position
        // hold over the pilot's choice).
        if phase::released(self.phase, self.tel.mode) {
            warn!(mode = ?self.tel.mode, "autopilot left the external mode: releasing control");
            self.set_phase(Phase::Released, t);
            return self.handle_exit(t, ExitCause::PilotTookOver);
        }
        let (fresh, usable) = self.usable_measurement(t);
        self.watch_estimator(t);
        let bad_since = self.watch.bad_since();
        if self.watch_telemetry(t, sys, usable.is_some() && !self.position_suspect) {
            return;
        }
        if self.awaiting_heartbeat(t, bad_since, usable.is_some()) {
            return;
        }
        if self.position_suspect {
            // Nothing is flown on a doubted position: the watch's hold, then its hand-over.
            self.report.stale_telemetry_steps += 1;
            return;
        }
        if !fresh {
            return self.stale_step(t);
        }
        self.told.stale = false;
        let Some(m) = usable else {
            self.report.stale_telemetry_steps += 1;
            return;
        };
        let m = self.with_rangefinder(t, m);
        if self.phase == Phase::WaitingTelemetry {
            self.set_phase(Phase::Streaming, t);
        }
        // Airborne: armed, not reported on the ground, and up. A disarmed vehicle is on the
        // ground whatever its estimate says (PX4's EKF reads a metre of height in its first
        // second, before it converges).
        if !self.tel.armed && self.phase == Phase::Streaming {
            self.seen_disarmed = true;
        }
        if !self.airborne
            && self.tel.armed
            && !self.tel.on_ground
            && m.vertical.h >= AIRBORNE_HEIGHT_M
        {
            self.airborne = true;
        }
        match self.phase {
            Phase::Done => return self.handle_exit(t, ExitCause::Landed),
            Phase::Handover => return self.handover_step(t, sys, &m),
            _ => {}
        }
        self.control_step(t, sys, m);
    }

    /// Whether this step waits for a HEARTBEAT before commanding again: telemetry usable now
    /// after being unusable since `bad_since` while commanding, the last HEARTBEAT older than
    /// [`crate::mission::telemetry::HEARTBEAT_STALE_S`] (the mode may have changed unseen), and none since.
    /// Measured on the real ArduCopter: the companion link cut for 2 s, ArduCopter's GCS
    /// failsafe switched to RTL as it came back, and the daemon, knowing only the mode of the
    /// HEARTBEAT before the cut, sent 14 setpoints into RTL over the next 0.69 s.
    fn awaiting_heartbeat(&mut self, t: f64, bad_since: Option<f64>, usable: bool) -> bool {
        if let Some(since) = bad_since
            && usable
            && self.phase.commanding()
            && self.tel.heartbeat_stale(t)
        {
            self.resume_after_heartbeat = Some(since);
        }
        let Some(since) = self.resume_after_heartbeat else {
            return false;
        };
        if self.tel.heartbeat_at.is_some_and(|h| h > since) {
            info!("a HEARTBEAT after the telemetry gap: commanding again");
            self.resume_after_heartbeat = None;
            return false;
        }
        self.report.stale_telemetry_steps += 1;
        let n = self.report.stale_telemetry_steps;
        if n == 1 || n.is_multiple_of(20) {
            warn!(
                t_s = t,
                "telemetry is back, the mode not yet: waiting for a HEARTBEAT before commanding"
            );
        }
        true
    }

    /// Whether the autopilot's estimator doubts the position while the daemon commands: once
    /// it does, the position is not flown on again in this landing (the estimate may already
    /// have walked toward a false fix, and look healthy again once it has).
    fn watch_estimator(&mut self, t: f64) {
        if self.position_suspect || !self.phase.commanding() || !self.tel.estimator.doubts() {
            return;
        }
        let ratio = self.tel.estimator.last.map_or(f32::NAN, |(_, r)| r);
        warn!(
            ratio,
            "the autopilot's estimator doubts the drone's position: holding, climbing, then handing over"
        );
        self.position_suspect = true;
        self.report.position_suspect_at_s = Some(t);
        self.status.say(
            MavSeverity::MAV_SEVERITY_WARNING,
            "position suspect: holding, climbing",
        );
    }

    /// The telemetry watch's verdict on this step: a hold that climbs while telemetry is
    /// unusable, and after [`crate::mission::telemetry::TELEMETRY_LOST_HANDOVER_S`] the
    /// hand-over. Whether the step ends here (handed over).
    fn watch_telemetry(&mut self, t: f64, sys: u8, usable: bool) -> bool {
        // Telemetry fault while commanding: the autopilot would fly on with the last setpoint
        // (ArduPilot for GUID_TIMEOUT, 3 s; PX4 for COM_OF_LOSS_T), which may be a descent.
        // Hold instead: level, the last heading, climbing at
        // failsafe.telemetry_lost_climb_mps; after TELEMETRY_LOST_HANDOVER_S ask for the
        // autopilot's own position hold.
        let watched = self
            .watch
            .on_step(t, self.phase, usable, self.tel.mode, self.tel.armed);
        match watched {
            TelemetryAction::Fly | TelemetryAction::Wait => {}
            TelemetryAction::HandOver => {
                let cause = if self.position_suspect {
                    ExitCause::PositionSuspect
                } else {
                    ExitCause::TelemetryLost
                };
                warn!(
                    stale_s = self.watch.stale_for_s(t),
                    cause = cause.name(),
                    "handing over to the autopilot's position hold"
                );
                self.set_phase(Phase::Released, t);
                self.handle_exit(t, cause);
                return true;
            }
            // With the HEARTBEAT stale too the link is down, or the mode unknown: a hold
            // would reach the autopilot, if at all, as the link comes back, maybe in a mode
            // its own failsafe chose. GUID_TIMEOUT (0.3 s, docs/deploy.md) levels it.
            TelemetryAction::Hold if self.tel.heartbeat_stale(t) => {}
            TelemetryAction::Hold => {
                let climb = self.telemetry_lost_climb_mps;
                if let Some(hold) = self.uav.telemetry_hold(t, climb, self.position_suspect) {
                    let setpoint = mav::attitude_target(&hold, &self.thrust, sys, ms(t));
                    self.push(Action::Setpoint(setpoint));
                    self.report.setpoints_sent += 1;
                    self.report.hover_setpoints += 1;
                }
            }
        }
        false
    }

    /// A step without fresh telemetry (after the first): logged, counted, told once.
    fn stale_step(&mut self, t: f64) {
        if self.phase != Phase::WaitingTelemetry {
            self.log(|me| DroneDecision {
                k: me.report.steps,
                t_s: t,
                phase: me.phase.name().into(),
                mode: "telemetry_stale".into(),
                ..DroneDecision::default()
            });
            self.report.stale_telemetry_steps += 1;
            let n = self.report.stale_telemetry_steps;
            if n == 1 || n.is_multiple_of(20) {
                warn!("telemetry stale: holding level, climbing slowly");
            }
            if !self.told.stale {
                self.told.stale = true;
                self.status.say(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "telemetry stale: holding, climbing",
                );
            }
        }
    }

    /// `m` with its height and climb rate corrected by a downward rangefinder over the deck.
    fn with_rangefinder(&mut self, t: f64, mut m: UavMeasurement) -> UavMeasurement {
        // Over the deck, a downward rangefinder corrects the autopilot's height.
        let (roll, pitch) = self
            .tel
            .attitude
            .as_ref()
            .map_or((0.0, 0.0), |(_, a)| (a.roll.into(), a.pitch.into()));
        // The rangefinder measures the height above the deck where it is now: the
        // correction works on the height and climb rate relative to the predicted deck.
        let (deck_z, deck_vz) = self
            .uav
            .deck_at(t)
            .map_or((0.0, 0.0), |d| (d.z_m, d.vz_mps));
        let c = self.tel.deck_height.correct(
            t,
            m.vertical.h - deck_z,
            m.vertical.w - deck_vz,
            roll,
            pitch,
            self.over_deck,
        );
        m.vertical.h = deck_z + c.height_m;
        m.vertical.w = deck_vz + c.climb_mps;
        self.last_height_m = Some(m.vertical.h);
        m
    }

    /// Position and attitude both fresh (an old attitude is stale telemetry too, and a
    /// missing one is no heading), and then the measurement if it is finite and plausible.
    fn usable_measurement(&mut self, t: f64) -> (bool, Option<UavMeasurement>) {
        let fresh_within = |at: f64| t - at <= TELEMETRY_STALE_AFTER_S;
        let (Some((pos_at, pos)), Some((att_at, att))) = (&self.tel.position, &self.tel.attitude)
        else {
            return (false, None);
        };
        if !fresh_within(*pos_at) || !fresh_within(*att_at) {
            return (false, None);
        }
        let Some(raw) = mav::measurement(pos, att, &self.opts.frames) else {
            return (true, None);
        };
        let age_s = t - pos_at;
        let m = dead_reckoned(raw, age_s);
        let p = [raw.planar.px, raw.planar.py];
        let v = [raw.planar.vx, raw.planar.vy];
        match self.gate.check(t, m) {
            GateVerdict::Plausible => self.velocity_bias.on_sample(pos.time_boot_ms, p, v),
            GateVerdict::Reset => {
                warn!(
                    h = m.vertical.h,
                    px = m.planar.px,
                    py = m.planar.py,
                    "telemetry jumped and stayed there: accepting it as a position reset"
                );
                self.velocity_bias.reset_position(pos.time_boot_ms, p, v);
            }
            GateVerdict::Implausible => {
                self.report.implausible_telemetry += 1;
                let n = self.report.implausible_telemetry;
                if n == 1 || n.is_multiple_of(20) {
                    warn!(
                        h = m.vertical.h,
                        px = m.planar.px,
                        py = m.planar.py,
                        "implausible telemetry (a jump no vehicle can make): holding"
                    );
                }
                return (true, None);
            }
        }
        // The velocity the position shows (`mission::velocity`), then moved on by its age.
        let [vx, vy] = self.velocity_bias.corrected(v);
        let corrected = UavMeasurement {
            planar: PlanarState {
                vx,
                vy,
                ..raw.planar
            },
            ..raw
        };
        (true, Some(dead_reckoned(corrected, age_s)))
    }

    /// After contact: the autopilot's LAND finishes; done once it says the vehicle is down.
    /// No setpoint; the decision log still gets the step (mode `autopilot_land`), so that it
    /// runs to the end of the flight.
    fn handover_step(&mut self, t: f64, sys: u8, m: &UavMeasurement) {
        let holding = self
            .deck_hold_until_s
            .is_some_and(|until| t < until && self.tel.mode == Some(Mode::External));
        self.log(|me| DroneDecision {
            k: me.report.steps,
            t_s: t,
            phase: me.phase.name().into(),
            mode: if holding {
                "deck_hold"
            } else {
                "autopilot_land"
            }
            .into(),
            own: Some(drone_state(m)),
            ..DroneDecision::default()
        });
        if holding {
            let setpoint = mav::attitude_target(&self.uav.deck_hold(m), &self.thrust, sys, ms(t));
            self.push(Action::Setpoint(setpoint));
            self.report.setpoints_sent += 1;
            if self.tel.armed
                && self.opts.allow_arm
                && t - self.last_mode_request_s > COMMAND_REPEAT_S
            {
                // Refused until the autopilot's land detector has seen the landing.
                self.last_mode_request_s = t;
                self.mavlink(mav::arm(sys, false));
            }
        } else if self.deck_hold_until_s.take().is_some() {
            warn!("the moving deck's hold ended without a landing seen: LAND");
            self.last_mode_request_s = f64::NEG_INFINITY;
        }
        if !holding
            && self.tel.mode != Some(Mode::Land)
            && t - self.last_mode_request_s > COMMAND_REPEAT_S
        {
            self.last_mode_request_s = t;
            self.request_mode(Mode::Land, sys);
        }
        let landing_over = self.facts(t, m);
        if phase::decide(self.phase, &landing_over, &self.limits) == Decision::Done {
            info!("autopilot reports the vehicle on the deck");
            if self.tel.armed && self.opts.allow_arm {
                self.mavlink(mav::arm(sys, false));
            }
            self.set_phase(Phase::Done, t);
        }
    }

    /// Streaming, taking off, active, touching down: the controller's step, the driver's
    /// overrides, the setpoint, and the phase rules on what is known now.
    fn control_step(&mut self, t: f64, sys: u8, m: UavMeasurement) {
        // Telemetry late (a stall beginning; it is dead-reckoned until stale): stop
        // descending now, not once it is stale — a real ArduCopter needs a second or more to
        // turn a descent into a climb.
        let telemetry_age = self.tel.position.as_ref().map_or(0.0, |(at, _)| t - at);
        let late = telemetry_age > TELEMETRY_LATE_AFTER_S;
        let above_deck_m = m.vertical.h - self.uav.deck_at(t).map_or(0.0, |d| d.z_m);
        self.watch_gusts(t, above_deck_m);
        let step = self.uav.step_task(t, &m, self.task(above_deck_m), late);
        self.transmit();
        if let Some(j) = self.uav.poll_job() {
            self.push(Action::Solve(j));
        }
        if self.report.steps.is_multiple_of(20) {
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
            self.report.fallback_steps += 1;
        }
        if fallback && !self.told.fallback {
            self.status.say(
                MavSeverity::MAV_SEVERITY_WARNING,
                "solve failed: following the last plan",
            );
        }
        self.told.fallback = fallback;
        if step.report.peer_lost && !self.told.peer_lost {
            self.status.say(
                MavSeverity::MAV_SEVERITY_WARNING,
                "boat link lost: climbing to safe height",
            );
        }
        self.told.peer_lost = step.report.peer_lost;
        let setpoint = mav::attitude_target(&step.attitude, &self.thrust, sys, ms(t));
        self.push(Action::Setpoint(setpoint));
        self.report.setpoints_sent += 1;
        self.log_step(t, &m, &step);
        self.advance(t, sys, &m, &step);
        self.ask_for_heartbeat(sys);
    }

    /// PX4 refuses a HEARTBEAT interval (MAV_RESULT_FAILED) and sends it at 1 Hz: while the
    /// daemon commands off a serial line, it asks for one every
    /// 1/[`HEARTBEAT_RATE_HZ`] s (MAV_CMD_REQUEST_MESSAGE), so that PX4's own mode change is
    /// seen as soon as on ArduPilot, which takes the interval.
    fn ask_for_heartbeat(&mut self, sys: u8) {
        let every = (1.0 / (HEARTBEAT_RATE_HZ * self.ts_s)).round().max(1.0) as u64;
        if self.profile.autopilot == crate::mavlink::Autopilot::Px4
            && self.opts.line_baud.is_none()
            && self.phase.commanding()
            && self.report.steps.is_multiple_of(every)
        {
            self.mavlink(mav::request_message(sys, mav::HEARTBEAT_ID));
        }
    }

    /// What the drone flies in this phase: on the ground before the take-off, level and
    /// asking to descend (nothing lifts off); during the take-off, a level climb; in the air
    /// before the thrust mapping's parameters are read (the autopilot not yet in the
    /// external mode), level and holding height; over the deck, the touchdown; else the
    /// landing. The MPC's commands wait until the drone is up.
    fn task(&self, above_deck_m: f64) -> Task {
        match self.phase {
            Phase::Streaming if !self.airborne => Task::Grounded,
            Phase::Streaming if !self.params_taken => Task::Level,
            Phase::Takeoff => Task::TakeOff,
            Phase::Touchdown => Task::Touchdown,
            Phase::Active => self.lull.task(above_deck_m).unwrap_or(Task::Land),
            _ => Task::Land,
        }
    }

    /// Gusts low over the deck: the wait for a lull begins or ends (`mission::lull`), told
    /// to the operator.
    fn watch_gusts(&mut self, t: f64, above_deck_m: f64) {
        let measure = self.uav.climb_disturbance().downward_rms_mps();
        let active = self.phase == Phase::Active;
        match self.lull.on_step(t, active, above_deck_m, measure) {
            Some(LullChange::Waiting(m)) => self.status.say(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("gusts {m:.2} m/s: holding for a lull"),
            ),
            Some(LullChange::Resumed(s)) if active => self.status.say(
                MavSeverity::MAV_SEVERITY_NOTICE,
                &format!("lull after {s:.1} s: landing"),
            ),
            _ => {}
        }
    }

    /// The phase rules (mission::phase) on what is known after a control step, and what the
    /// decision leads to.
    fn advance(&mut self, t: f64, sys: u8, m: &UavMeasurement, step: &UavStep) {
        // How old the newest boat datagram is, unless the controller counts the link as
        // lost: a plan the boat still re-broadcasts is as fresh as the link, however long
        // ago it was made (the plan-exchanging algorithms keep plans for seconds), and a
        // report that took up to the delay limit to come is usable.
        let boat_fresh = step
            .report
            .link_age_steps
            .filter(|_| !step.report.peer_lost)
            .map(|l| l as f64 * self.ts_s);
        let boat_distance = step.report.boat_estimate.map(|b| b.distance(&m.planar));
        self.over_deck = boat_distance.is_some_and(|d| d <= self.limits.landing_radius_m);
        let now_known = Facts {
            boat: boat_distance.zip(boat_fresh),
            touchdown_for_s: self.report.landing_time_s.map_or(0.0, |since| t - since),
            ..self.facts(t, m)
        };
        let mut decision = phase::decide(self.phase, &now_known, &self.limits);
        // Nothing is flown before the parameters the thrust mapping depends on are read (or
        // waited for), even when the autopilot is already in the external mode and armed (a
        // daemon restarted in flight).
        if self.phase == Phase::Streaming && (decision == Decision::Stay || !self.params_taken) {
            self.take_control(t, sys);
            if self.exit.is_some() {
                return;
            }
            if !self.params_taken {
                decision = Decision::Stay;
            }
        }
        match decision {
            Decision::Stay | Decision::Done => {}
            Decision::TakeOff => {
                info!(
                    target_m = self.limits.takeoff_height_m,
                    "taking off: level climb before the MPC flies"
                );
                self.report.takeoff_since_s = Some(t);
                self.set_phase(Phase::Takeoff, t);
            }
            Decision::Activate => {
                self.report.active_since_s = Some(t);
                self.set_phase(Phase::Active, t);
            }
            // Landed: at the landed height, having been airborne, within the landing radius
            // of a boat estimate that is not older than the lost-link limit.
            Decision::Touchdown {
                distance_m: d,
                boat_age_s: age,
            } => {
                self.report.landed = true;
                self.report.landing_time_s = Some(t);
                self.report.landed_distance_m = Some(d);
                self.report.landed_boat_age_s = Some(age);
                info!(
                    distance_m = d,
                    boat_age_s = age,
                    "at the landed height on the deck"
                );
                self.status.say(
                    MavSeverity::MAV_SEVERITY_NOTICE,
                    &format!("on deck {d:.2} m off centre"),
                );
                self.set_phase(Phase::Touchdown, t);
            }
            // Contact: the autopilot says so, or the drone is at the deck and no longer
            // descending; or the touchdown takes too long. Then the autopilot's own landing
            // finishes (disarm). On the deck means within the landing radius of the boat's
            // latest estimate at contact too.
            Decision::Contact {
                evidence,
                on_deck,
                distance_m,
            } => {
                self.report.contact_distance_m = distance_m;
                if on_deck {
                    info!(evidence, distance_m = ?distance_m, "deck contact");
                    self.status.say(
                        MavSeverity::MAV_SEVERITY_NOTICE,
                        &format!("contact ({evidence}): LAND"),
                    );
                } else {
                    self.report.landed = false;
                    warn!(evidence, distance_m = ?distance_m, "contact off the deck: not landed");
                    self.status.say(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "contact off the deck: LAND",
                    );
                }
                self.report.contact_evidence = Some(evidence);
                // The boat holds its course until now: the drone's last steps need fresh
                // boat data.
                self.actions.push_back(Queued::Finished { landed: true });
                // On a vessel under way the deck carries the drone: LAND would hold the ground
                // position against it. Level and pressing down instead, until the autopilot
                // sees the landing (then disarm), for at most DECK_HOLD_S; then LAND.
                let moving = self
                    .uav
                    .vessel_speed_mps()
                    .is_some_and(|v| v > MOVING_DECK_MPS);
                if on_deck && moving {
                    info!("a moving deck: holding level on it for the land detector");
                    self.deck_hold_until_s = Some(t + DECK_HOLD_S);
                } else {
                    self.last_mode_request_s = t;
                    self.request_mode(Mode::Land, sys);
                }
                self.set_phase(Phase::Handover, t);
            }
        }
    }

    /// Streaming, nothing else to decide: read the parameters the thrust mapping needs, then
    /// ask for the external mode, then arm (a disarmed vehicle can change mode; an armed one
    /// on the ground must not wait long for a climb demand).
    fn take_control(&mut self, t: f64, sys: u8) {
        if self.opts.crash_loop {
            if self
                .first_heard_s
                .is_some_and(|f| t - f >= super::CRASH_LOOP_WAIT_S)
            {
                warn!("not resuming: this daemon crashed twice in this landing; handing over");
                self.status.say(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "2 crashes in this landing: not resuming",
                );
                self.handle_exit(t, ExitCause::CrashLoop);
            }
            return;
        }
        if let Some(refusal) = self.budget_refusal.take() {
            return self.refuse(t, format!("link budget: {refusal}"));
        }
        if !self.params_taken {
            // Without an answer within PARAMS_WAIT_S, the profile's defaults.
            let waited = self.first_heard_s.is_some_and(|f| t - f >= PARAMS_WAIT_S);
            let missing = self.tel.params.missing(self.profile);
            if missing.is_empty() || waited {
                self.take_params(&missing);
                let refusal = self.tel.params.refusal(self.profile, self.ts_s);
                if let Some(why) = refusal.or_else(|| self.crash_refusal()) {
                    self.refuse(t, why);
                }
            }
            return;
        }
        if self.report.setpoints_sent < SETPOINTS_BEFORE_MODE_REQUEST {
            return;
        }
        if self.requests.due(t, self.tel.mode) {
            self.request_mode(Mode::External, sys);
        } else if self.tel.mode == Some(Mode::External)
            && t - self.last_mode_request_s > COMMAND_REPEAT_S
        {
            self.last_mode_request_s = t;
            if self.opts.allow_arm {
                self.mavlink(mav::arm(sys, true));
            } else if t - self.last_arm_notice_s >= ARM_NOTICE_EVERY_S {
                self.last_arm_notice_s = t;
                info!("in the external mode, disarmed: waiting for the pilot to arm");
            }
        }
        if let Some(why) = self.requests.stopped()
            && self.report.external_mode_refused.is_none()
        {
            warn!(reason = ?why, "the pilot or the autopilot said no to the external mode: no more requests");
            self.status.say(
                MavSeverity::MAV_SEVERITY_WARNING,
                "external mode refused: not asking again",
            );
            self.report.external_mode_refused = Some(why.clone());
        }
    }

    /// The autopilot's parameters into the thrust mapping and the report.
    fn take_params(&mut self, missing: &[&str]) {
        self.params_taken = true;
        self.tel.params.apply(&mut self.thrust);
        self.report.autopilot_params = self.tel.params.values.clone();
        info!(
            params = ?self.tel.params.values,
            speed_up_mps = self.thrust.speed_up_mps,
            speed_dn_mps = self.thrust.speed_dn_mps,
            hover_thrust = self.thrust.hover_thrust,
            "autopilot parameters"
        );
        if !missing.is_empty() {
            warn!(
                ?missing,
                "autopilot parameters not read: flying with the profile's defaults for them"
            );
        }
        for why in self.tel.params.model_warnings(self.opts.autopilot) {
            warn!("autopilot parameter: {why}");
            self.report.autopilot_param_warnings.push(why);
        }
        self.bound_a_crash();
    }

    /// Never takes control, and says why (log, STATUSTEXT, `refused`).
    fn refuse(&mut self, t: f64, why: String) {
        warn!("refusing to take control: {why}");
        self.status.say(
            MavSeverity::MAV_SEVERITY_CRITICAL,
            &format!("refused: {why}"),
        );
        self.report.refused = Some(why);
        self.handle_exit(t, ExitCause::Refused);
    }

    /// What a crash would do with the autopilot's loss-of-setpoint timeout as read: warned
    /// (log, STATUSTEXT, report) when longer than the largest safe one.
    fn bound_a_crash(&mut self) {
        let timeout = self
            .profile
            .setpoint_timeout_param
            .and_then(|p| Some((p, *self.tel.params.values.get(p)?)));
        if let Some((param, timeout)) = timeout {
            self.bound_timeout(param, timeout);
        }
        if let Some(why) = self.offboard_loss_action_warning() {
            warn!("autopilot parameter: {why}");
            self.status.say(
                MavSeverity::MAV_SEVERITY_WARNING,
                "COM_OBL_RC_ACT: a crash won't hold; set 5",
            );
            self.report.crash_warning = Some(match self.report.crash_warning.take() {
                Some(w) => format!("{w}; {why}"),
                None => why,
            });
        }
    }

    /// The crash bound of the loss-of-setpoint timeout `param` = `timeout` [s].
    fn bound_timeout(&mut self, param: &str, timeout: f32) {
        let b = crate::safety::CrashBound::of(self.cone, f64::from(timeout));
        if b.unsafe_timeout() {
            let why = format!(
                "{param} = {:.2} s: a crash of this daemon below {:.2} m over the deck would touch down at up to {:.2} m/s; set {param} to at most {:.2} s",
                b.timeout_s, b.unsafe_below_m, -b.touchdown_up_to_mps, b.largest_safe_s
            );
            warn!("autopilot parameter: {why}");
            self.status.say(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!(
                    "{param} {:.1}s: crash <{:.1}m lands {:.2}m/s, set <={:.2}s",
                    b.timeout_s, b.unsafe_below_m, -b.touchdown_up_to_mps, b.largest_safe_s
                ),
            );
            self.report.crash_warning = Some(why);
        }
        self.report.crash_bound = Some(b);
    }

    /// PX4's action once COM_OF_LOSS_T has run out: a hold keeps the height (Position 0,
    /// Altitude 1, Hold 5); Land descends at MPC_LAND_SPEED, RTL climbs away, Manual flies the
    /// sticks, Terminate and Disarm drop the vehicle.
    fn offboard_loss_action_warning(&self) -> Option<String> {
        let v = *self.tel.params.values.get("COM_OBL_RC_ACT")?;
        let name = match v as i32 {
            0 | 1 | 5 => return None,
            2 => "Manual",
            3 => "Return",
            4 => "Land",
            6 => "Terminate",
            7 => "Disarm",
            _ => "unknown",
        };
        Some(format!(
            "COM_OBL_RC_ACT = {v} ({name}): a dead daemon's vehicle does not hold its height; set 5 (Hold)"
        ))
    }

    /// The unsafe timeout as a refusal, when `failsafe.refuse_unsafe_setpoint_timeout` asks.
    fn crash_refusal(&self) -> Option<String> {
        let b = self.report.crash_bound.as_ref()?;
        let param = self.profile.setpoint_timeout_param?;
        (self.refuse_unsafe_timeout && b.unsafe_timeout()).then(|| {
            format!(
                "{param} = {:.2} s is longer than a crash allows ({:.2} s: failsafe.refuse_unsafe_setpoint_timeout)",
                b.timeout_s, b.largest_safe_s
            )
        })
    }

    /// What the phase rules need, from the telemetry and the measurement (no boat yet).
    /// Height and climb rate are relative to the deck (predicted from the boat's heave
    /// estimate when it heaves).
    fn facts(&self, t: f64, m: &UavMeasurement) -> Facts {
        let deck = self.uav.deck_at(t).unwrap_or_default();
        Facts {
            mode: self.tel.mode,
            armed: self.tel.armed,
            on_ground: self.tel.on_ground,
            airborne: self.airborne,
            seen_disarmed: self.seen_disarmed,
            h_m: m.vertical.h - deck.z_m,
            w_mps: m.vertical.w - deck.vz_mps,
            boat: None,
            touchdown_for_s: 0.0,
            deck_heaves: self.uav.deck().is_some_and(DeckMotion::heaves),
        }
    }

    /// The step's decision record; its `step_ms` from the driver's stopwatch (0 without one:
    /// the core reads no clock of its own).
    fn log_step(&mut self, t: f64, m: &UavMeasurement, step: &UavStep) {
        self.log(|me| {
            let distance = step.report.boat_estimate.map(|b| b.distance(&m.planar));
            let a = &step.attitude;
            let deck = me.uav.deck_at(t);
            DroneDecision {
                k: me.report.steps,
                t_s: t,
                phase: me.phase.name().into(),
                own: Some(drone_state(m)),
                setpoint: Some(flightlog::Setpoint {
                    roll_rad: a.roll_rad,
                    pitch_rad: a.pitch_rad,
                    heading_enu_rad: a.heading_enu_rad,
                    thrust: me.thrust.thrust(a),
                    tilt_limited: a.tilt_limited,
                }),
                distance_m: distance,
                safety_margin_m: distance.map(|d| {
                    m.vertical.h - deck.map_or(0.0, |p| p.z_m) - me.geometry.min_height(d)
                }),
                deck_z_m: deck.map(|p| p.z_m),
                deck_vz_mps: deck.map(|p| p.vz_mps),
                velocity_bias_mps: Some(me.velocity_bias.bias()),
                climb_disturbance_mps: me.uav.climb_disturbance().downward_rms_mps(),
                awaiting_lull: me.lull.waiting(),
                step_ms: me.step_ms(),
                ..DroneDecision::default()
            }
            .with_step(step)
        });
    }
}

/// The measured state as the decision log has it.
fn drone_state(m: &UavMeasurement) -> flightlog::DroneState {
    flightlog::DroneState {
        px: m.planar.px,
        py: m.planar.py,
        vx: m.planar.vx,
        vy: m.planar.vy,
        h: m.vertical.h,
        w: m.vertical.w,
    }
}

impl DroneMission {
    /// The wall time [ms] of the step under way so far, on the driver's stopwatch.
    fn step_ms(&self) -> f64 {
        match (self.stopwatch, self.step_started_s) {
            (Some(clock), Some(started)) => (clock.now_s() - started) * 1e3,
            _ => 0.0,
        }
    }
}
