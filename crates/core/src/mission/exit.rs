//! Every way out of the drone daemon leaves the vehicle in a mode that flies itself.
//!
//! While the daemon commands the vehicle, the autopilot is in its external mode
//! (ArduCopter GUIDED_NOGPS, PX4 OFFBOARD) and follows the daemon's setpoints. If the daemon
//! stops sending, ArduCopter levels after GUID_TIMEOUT but holds no position (over water, it
//! drifts), and PX4 falls back after COM_OF_LOSS_T to whatever its failsafe says. So on every
//! exit — mission timeout, Ctrl-C/SIGTERM, telemetry lost, a failed task — the daemon asks for
//! the autopilot's own position hold (ArduCopter LOITER, PX4 Hold), or its landing when the
//! drone is already low over the deck, repeats the request until a HEARTBEAT shows the mode
//! or [`EXIT_DEADLINE_S`] passes, keeps sending level hold setpoints meanwhile, and reports
//! what happened ([`ExitReport`]).
//!
//! Never overridden: a mode the pilot chose (the daemon only acts while the autopilot is in
//! its external mode, and stops asking the moment a HEARTBEAT shows any other mode), and a
//! disarmed vehicle (nothing flies).

use serde::Serialize;

use crate::mavlink::Mode;
use crate::mavlink::VehicleProfile;

/// How long the daemon keeps asking for the exit mode [s]: ArduPilot sends HEARTBEAT at
/// 1 Hz, so this sees at least two of them after the first request.
pub const EXIT_DEADLINE_S: f64 = 3.0;

/// How often the exit mode is asked for until a HEARTBEAT shows it [s] (a request or its
/// COMMAND_ACK can be lost).
pub const EXIT_REQUEST_EVERY_S: f64 = 0.25;

/// A due time counts as reached this close before it [s]: a driver's timer (tokio's has 1 ms
/// resolution) may wake a little early, and must then find the action it woke for.
const DUE_SLACK_S: f64 = 1e-3;

/// Why the drone daemon stopped. Names are a stable interface (`--json`: `drone.exit.cause`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ExitCause {
    /// Deck contact confirmed and the autopilot's landing finished (disarmed or on ground).
    Landed,
    /// The autopilot left the external mode (the pilot, or its own failsafe): released.
    PilotTookOver,
    /// Telemetry stale for the hand-over time while commanding.
    TelemetryLost,
    /// The autopilot's parameters make the thrust mapping impossible: never took control.
    Refused,
    /// The mission's time limit (`--timeout`) ran out.
    MissionTimeout,
    /// Ctrl-C, SIGTERM, or the caller's shutdown.
    Shutdown,
    /// The MAVLink connection closed (a serial port gone, a TCP peer hung up): nothing can be
    /// asked of the autopilot any more.
    MavlinkClosed,
    /// An internal failure (a solve task died).
    Failure,
    /// The boat daemon: the drone said it had finished.
    PeerFinished,
    /// The drone daemon was started again into a landing after crashing twice in it (its
    /// state directory's record): it does not resume, and hands over.
    CrashLoop,
    /// The autopilot's own estimator doubted its position while the daemon commanded (an
    /// innovation test ratio over `telemetry::POSITION_SUSPECT_RATIO`: a GPS glitch being
    /// taken in): the daemon held, climbing, and handed over to the position hold, never the
    /// landing (where the deck is, is then not known).
    PositionSuspect,
}

impl ExitCause {
    pub fn name(self) -> &'static str {
        match self {
            Self::Landed => "landed",
            Self::PilotTookOver => "pilot_took_over",
            Self::TelemetryLost => "telemetry_lost",
            Self::Refused => "refused",
            Self::MissionTimeout => "mission_timeout",
            Self::Shutdown => "shutdown",
            Self::MavlinkClosed => "mavlink_closed",
            Self::Failure => "failure",
            Self::PeerFinished => "peer_finished",
            Self::CrashLoop => "crash_loop",
            Self::PositionSuspect => "position_suspect",
        }
    }

    pub const ALL: [ExitCause; 11] = [
        Self::Landed,
        Self::PilotTookOver,
        Self::TelemetryLost,
        Self::Refused,
        Self::MissionTimeout,
        Self::Shutdown,
        Self::MavlinkClosed,
        Self::Failure,
        Self::PeerFinished,
        Self::CrashLoop,
        Self::PositionSuspect,
    ];
}

/// What the daemon knows of the vehicle when it stops.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehicleAtExit {
    /// The mode of the last HEARTBEAT (`None`: never heard).
    pub mode: Option<Mode>,
    pub armed: bool,
    /// Within the landing radius of a fresh boat estimate at the last step.
    pub over_deck: bool,
    /// Height above the deck at the last usable measurement [m].
    pub height_m: Option<f64>,
}

/// The mode to leave the autopilot in, or `None` when it is not the daemon's to change: the
/// autopilot is not in the external mode (the pilot's choice, its own landing, never heard)
/// or the vehicle is disarmed. Low over the deck (at most `land_below_m`) that is the
/// autopilot's landing, anywhere else its position hold.
pub fn exit_mode(v: &VehicleAtExit, land_below_m: f64) -> Option<Mode> {
    if v.mode != Some(Mode::External) || !v.armed {
        return None;
    }
    let low_over_deck = v.over_deck && v.height_m.is_some_and(|h| h <= land_below_m);
    Some(if low_over_deck {
        Mode::Land
    } else {
        Mode::Hold
    })
}

/// How the exit hand-over ended. Names are a stable interface (`drone.exit.outcome`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ExitOutcome {
    /// Nothing to ask: the autopilot was not in the external mode, or disarmed.
    NotCommanding,
    /// A HEARTBEAT showed the requested mode.
    Confirmed,
    /// A HEARTBEAT showed another mode than the external one or the requested one (the
    /// pilot chose): the daemon stopped asking.
    PilotChose,
    /// The deadline passed without a HEARTBEAT showing the mode.
    Unconfirmed,
    /// The MAVLink link was closed: nothing could be asked.
    LinkClosed,
}

/// What the exit hand-over asks of the driver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ExitAction {
    /// Send MAV_CMD_DO_SET_MODE for this mode.
    RequestMode(Mode),
    /// Send a level hold setpoint (the autopilot is still in the external mode and would fly
    /// on with the last one).
    HoldSetpoint,
}

/// The hand-over on exit: asks for the exit mode every [`EXIT_REQUEST_EVERY_S`], with a level
/// hold setpoint every control period while the external mode lasts, until a HEARTBEAT shows
/// the mode, the pilot chooses another, or [`EXIT_DEADLINE_S`] passes.
#[derive(Clone, Debug)]
pub struct ExitHandover {
    cause: ExitCause,
    target: Option<Mode>,
    started_s: f64,
    period_s: f64,
    next_request_s: f64,
    next_setpoint_s: f64,
    requests: u32,
    mode: Option<Mode>,
    outcome: Option<(ExitOutcome, f64)>,
    link_open: bool,
}

impl ExitHandover {
    /// Starts the hand-over at `now_s` for `cause` with what is known of the vehicle;
    /// `period_s` is the control period (the hold setpoints' spacing), `link_open` whether
    /// MAVLink can still be written.
    pub fn new(
        cause: ExitCause,
        vehicle: &VehicleAtExit,
        land_below_m: f64,
        period_s: f64,
        link_open: bool,
        now_s: f64,
    ) -> Self {
        let target = exit_mode(vehicle, land_below_m);
        let outcome = match (target, link_open) {
            (None, _) => Some((ExitOutcome::NotCommanding, now_s)),
            (Some(_), false) => Some((ExitOutcome::LinkClosed, now_s)),
            (Some(_), true) => None,
        };
        Self {
            cause,
            target,
            started_s: now_s,
            period_s,
            next_request_s: now_s,
            next_setpoint_s: now_s,
            requests: 0,
            mode: vehicle.mode,
            outcome,
            link_open,
        }
    }

    /// A HEARTBEAT's mode at `now_s`.
    pub fn handle_heartbeat(&mut self, now_s: f64, mode: Option<Mode>) {
        self.mode = mode;
        if self.outcome.is_some() {
            return;
        }
        match mode {
            m if m == self.target => self.outcome = Some((ExitOutcome::Confirmed, now_s)),
            Some(Mode::External) | None => {}
            Some(_) => self.outcome = Some((ExitOutcome::PilotChose, now_s)),
        }
    }

    /// What to send now, one action a call (call until `None`).
    pub fn poll_action(&mut self, now_s: f64) -> Option<ExitAction> {
        self.expire(now_s);
        if self.outcome.is_some() {
            return None;
        }
        let target = self.target?;
        if now_s + DUE_SLACK_S >= self.next_request_s {
            self.next_request_s = now_s + EXIT_REQUEST_EVERY_S;
            self.requests += 1;
            return Some(ExitAction::RequestMode(target));
        }
        if self.holds() && now_s + DUE_SLACK_S >= self.next_setpoint_s {
            self.next_setpoint_s = now_s + self.period_s;
            return Some(ExitAction::HoldSetpoint);
        }
        None
    }

    /// The next instant at which `poll_action` has something to do, or `None` once ended.
    pub fn poll_timeout(&self) -> Option<f64> {
        if self.outcome.is_some() {
            return None;
        }
        let mut next = self.next_request_s.min(self.started_s + EXIT_DEADLINE_S);
        if self.holds() {
            next = next.min(self.next_setpoint_s);
        }
        Some(next)
    }

    /// Whether level-hold setpoints go out while the mode is asked for: while the external
    /// mode still shows, except after a landing (on the deck, contact confirmed, the
    /// autopilot's LAND already asked for: a hold setpoint would only keep the motors up
    /// and delay its disarm — and a HEARTBEAT that has not yet shown LAND says nothing
    /// against that).
    fn holds(&self) -> bool {
        self.mode == Some(Mode::External) && self.cause != ExitCause::Landed
    }

    fn expire(&mut self, now_s: f64) {
        if self.outcome.is_none() && now_s + DUE_SLACK_S >= self.started_s + EXIT_DEADLINE_S {
            self.outcome = Some((ExitOutcome::Unconfirmed, now_s));
        }
    }

    /// Why the daemon is leaving.
    pub fn cause(&self) -> ExitCause {
        self.cause
    }

    /// Whether the autopilot can still be written to.
    pub fn link_open(&self) -> bool {
        self.link_open
    }

    /// Whether the hand-over has ended (the driver may stop).
    pub fn is_done(&self) -> bool {
        self.outcome.is_some()
    }

    /// What the report says of it.
    /// What the report says of it, with `profile`'s names for the modes.
    pub fn report(&self, profile: &VehicleProfile) -> ExitReport {
        let (outcome, at) = self.outcome.unwrap_or((ExitOutcome::Unconfirmed, f64::NAN));
        ExitReport {
            cause: self.cause,
            mode_requested: self.target.map(|m| profile.name_of(m).to_string()),
            requests: self.requests,
            outcome,
            after_s: (outcome == ExitOutcome::Confirmed).then_some(at - self.started_s),
        }
    }
}

/// How the daemon ended (`--json`: `drone.exit`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ExitReport {
    pub cause: ExitCause,
    /// The autopilot's mode asked for on the way out (its own name: LOITER, LAND, HOLD…), or
    /// `null` when the daemon was not commanding.
    pub mode_requested: Option<String>,
    /// MAV_CMD_DO_SET_MODE requests sent.
    pub requests: u32,
    pub outcome: ExitOutcome,
    /// From the exit to the HEARTBEAT that showed the mode [s] (`confirmed` only).
    pub after_s: Option<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mavlink::{ARDUCOPTER, PX4_MULTICOPTER};

    const LAND_BELOW_M: f64 = 1.0;
    const TS: f64 = 0.05;

    fn vehicle(mode: Option<Mode>, armed: bool, over_deck: bool, h: f64) -> VehicleAtExit {
        VehicleAtExit {
            mode,
            armed,
            over_deck,
            height_m: Some(h),
        }
    }

    /// Every cause × mode × armed × place: the mode asked for depends only on the vehicle,
    /// never overrides the pilot or a disarmed vehicle, and lands only low over the deck.
    #[test]
    fn the_exit_mode_for_every_cause_mode_and_place() {
        let modes = [
            None,
            Some(Mode::External),
            Some(Mode::Hold),
            Some(Mode::Land),
            Some(Mode::Other(0)),
        ];
        let places = [(false, 7.0), (false, 0.5), (true, 7.0), (true, 0.5)];
        for cause in ExitCause::ALL {
            for mode in modes {
                for armed in [false, true] {
                    for (over_deck, h) in places {
                        let v = vehicle(mode, armed, over_deck, h);
                        let got = exit_mode(&v, LAND_BELOW_M);
                        let want = match (mode, armed) {
                            (Some(Mode::External), true) if over_deck && h <= 1.0 => {
                                Some(Mode::Land)
                            }
                            (Some(Mode::External), true) => Some(Mode::Hold),
                            _ => None,
                        };
                        assert_eq!(got, want, "{cause:?}, {mode:?}, armed {armed}, {v:?}");
                        let mut e = ExitHandover::new(cause, &v, LAND_BELOW_M, TS, true, 10.0);
                        match want {
                            None => {
                                assert_eq!(e.poll_action(10.0), None, "{cause:?} {v:?}");
                                assert_eq!(
                                    e.report(&ARDUCOPTER).outcome,
                                    ExitOutcome::NotCommanding
                                );
                            }
                            Some(m) => {
                                assert_eq!(e.poll_action(10.0), Some(ExitAction::RequestMode(m)));
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn an_unknown_height_over_the_deck_holds_rather_than_lands() {
        let v = VehicleAtExit {
            mode: Some(Mode::External),
            armed: true,
            over_deck: true,
            height_m: None,
        };
        assert_eq!(exit_mode(&v, LAND_BELOW_M), Some(Mode::Hold));
    }

    /// Requests repeat every EXIT_REQUEST_EVERY_S with hold setpoints every period between
    /// them, until the HEARTBEAT shows the mode; then nothing more.
    #[test]
    fn requests_repeat_with_hold_setpoints_until_the_heartbeat_confirms() {
        let v = vehicle(Some(Mode::External), true, false, 7.0);
        let mut e = ExitHandover::new(ExitCause::Shutdown, &v, LAND_BELOW_M, TS, true, 0.0);
        let mut requests = 0;
        let mut setpoints = 0;
        let mut t = 0.0;
        while t < 0.6 {
            while let Some(a) = e.poll_action(t) {
                match a {
                    ExitAction::RequestMode(m) => {
                        assert_eq!(m, Mode::Hold);
                        requests += 1;
                    }
                    ExitAction::HoldSetpoint => setpoints += 1,
                }
            }
            assert!(e.poll_timeout().unwrap() > t);
            t += 0.01;
        }
        assert_eq!(requests, 3, "at 0, 0.25 and 0.5 s");
        assert!(
            (10..=13).contains(&setpoints),
            "{setpoints} hold setpoints in 0.6 s"
        );
        e.handle_heartbeat(0.61, Some(Mode::Hold));
        assert!(e.is_done());
        assert_eq!(e.poll_action(0.7), None);
        assert_eq!(e.poll_timeout(), None);
        let r = e.report(&ARDUCOPTER);
        assert_eq!(r.outcome, ExitOutcome::Confirmed);
        assert_eq!(r.mode_requested.as_deref(), Some("BRAKE"));
        assert_eq!(r.requests, 3);
        assert!((r.after_s.unwrap() - 0.61).abs() < 1e-9);
        assert_eq!(r.cause, ExitCause::Shutdown);
    }

    /// Once the autopilot has left the external mode, no more setpoints (they would mean
    /// nothing to it) though the request goes on until confirmed.
    #[test]
    fn no_hold_setpoints_once_out_of_the_external_mode() {
        let v = vehicle(Some(Mode::External), true, true, 0.5);
        let mut e = ExitHandover::new(ExitCause::MissionTimeout, &v, LAND_BELOW_M, TS, true, 0.0);
        assert_eq!(
            e.poll_action(0.0),
            Some(ExitAction::RequestMode(Mode::Land))
        );
        e.handle_heartbeat(0.02, None);
        assert_eq!(e.poll_action(0.05), None, "mode unknown: no setpoint");
        assert_eq!(
            e.poll_action(0.25),
            Some(ExitAction::RequestMode(Mode::Land))
        );
        e.handle_heartbeat(0.3, Some(Mode::Land));
        assert_eq!(
            e.report(&PX4_MULTICOPTER).mode_requested.as_deref(),
            Some("LAND")
        );
    }

    #[test]
    fn the_pilots_mode_during_the_exit_stops_the_requests() {
        let v = vehicle(Some(Mode::External), true, false, 7.0);
        let mut e = ExitHandover::new(ExitCause::Failure, &v, LAND_BELOW_M, TS, true, 0.0);
        assert!(matches!(
            e.poll_action(0.0),
            Some(ExitAction::RequestMode(_))
        ));
        e.handle_heartbeat(0.1, Some(Mode::Other(2))); // ALT_HOLD
        assert_eq!(e.poll_action(0.3), None);
        assert_eq!(e.report(&ARDUCOPTER).outcome, ExitOutcome::PilotChose);
    }

    #[test]
    fn the_deadline_ends_an_unanswered_handover() {
        let v = vehicle(Some(Mode::External), true, false, 7.0);
        let mut e = ExitHandover::new(ExitCause::Shutdown, &v, LAND_BELOW_M, TS, true, 5.0);
        let mut requests = 0;
        let mut t = 5.0;
        while let Some(next) = e.poll_timeout() {
            t = next;
            while let Some(a) = e.poll_action(t) {
                if matches!(a, ExitAction::RequestMode(_)) {
                    requests += 1;
                }
            }
        }
        assert!((t - 5.0 - EXIT_DEADLINE_S).abs() < 1e-9, "ended at {t}");
        assert_eq!(requests, 12, "every 0.25 s for 3 s");
        let r = e.report(&ARDUCOPTER);
        assert_eq!((r.outcome, r.after_s), (ExitOutcome::Unconfirmed, None));
    }

    /// A driver whose timer wakes up to 1 ms early still finds the action it woke for: every
    /// wake-up at `poll_timeout() − 0.9 ms` yields an action or ends the hand-over (no spin).
    #[test]
    fn an_early_timer_finds_its_action() {
        let v = vehicle(Some(Mode::External), true, false, 7.0);
        let mut e = ExitHandover::new(
            ExitCause::MissionTimeout,
            &v,
            LAND_BELOW_M,
            TS,
            true,
            9.5003,
        );
        let mut wakes = 0;
        while let Some(next) = e.poll_timeout() {
            let t = next - 0.0009;
            let mut acted = false;
            while e.poll_action(t).is_some() {
                acted = true;
            }
            assert!(acted || e.is_done(), "woke at {t} for nothing");
            wakes += 1;
            assert!(wakes < 1000);
        }
    }

    #[test]
    fn a_closed_link_is_reported_not_waited_for() {
        let v = vehicle(Some(Mode::External), true, false, 7.0);
        let mut e = ExitHandover::new(ExitCause::MavlinkClosed, &v, LAND_BELOW_M, TS, false, 1.0);
        assert!(e.is_done());
        assert_eq!(e.poll_action(1.0), None);
        let r = e.report(&ARDUCOPTER);
        assert_eq!(r.outcome, ExitOutcome::LinkClosed);
        assert_eq!(r.mode_requested.as_deref(), Some("BRAKE"));
    }
}
