//! Asking for the external mode, and when to stop asking.
//!
//! While the daemon streams setpoints (before it has control), it asks the autopilot for its
//! external mode (ArduCopter GUIDED_NOGPS, PX4 OFFBOARD) once a second. A pilot who answers
//! by choosing another mode, or an autopilot that refuses the request (COMMAND_ACK denied,
//! failed, unsupported), has said no: the daemon stops asking and says so, rather than
//! fighting the pilot's switch every second. With `--allow-arm` (a SITL or a field test that
//! says the daemon flies alone) or `failsafe.keep_requesting_external_mode` it keeps asking.

use mavlink::dialects::ardupilotmega::MavResult;
use serde::Serialize;

use crate::mavlink::Mode;

/// How often the external mode is asked for while it is not shown [s].
pub const REQUEST_EVERY_S: f64 = 1.0;

/// Why the daemon stopped asking (`--json`: `drone.external_mode_refused`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The autopilot answered a request with this COMMAND_ACK result (`MAV_RESULT_…`).
    Refused(String),
    /// After a request, the HEARTBEAT showed the pilot choosing another mode than the one
    /// the vehicle was in (custom_mode).
    PilotChose(u32),
}

/// The request schedule and its stop.
#[derive(Clone, Debug)]
pub struct ExternalModeRequests {
    keep_asking: bool,
    last_request_s: Option<f64>,
    /// The mode at the first request: a change to another (non-external) one is the pilot's.
    mode_when_asked: Option<Mode>,
    stopped: Option<StopReason>,
}

impl ExternalModeRequests {
    /// `keep_asking`: never stop (`--allow-arm`, or the config says so).
    pub fn new(keep_asking: bool) -> Self {
        Self {
            keep_asking,
            last_request_s: None,
            mode_when_asked: None,
            stopped: None,
        }
    }

    /// Whether to send a request at `now_s` with the vehicle in `mode`: not in the external
    /// mode, not stopped, at most every [`REQUEST_EVERY_S`].
    pub fn due(&mut self, now_s: f64, mode: Option<Mode>) -> bool {
        if mode == Some(Mode::External) || self.stopped.is_some() {
            return false;
        }
        if self
            .last_request_s
            .is_some_and(|t| now_s - t < REQUEST_EVERY_S)
        {
            return false;
        }
        self.last_request_s = Some(now_s);
        if self.mode_when_asked.is_none() {
            self.mode_when_asked = mode;
        }
        true
    }

    /// A HEARTBEAT's mode. Once asked, a change to another mode than the external one is the
    /// pilot's choice.
    pub fn handle_mode(&mut self, mode: Option<Mode>) {
        if self.keep_asking || self.stopped.is_some() {
            return;
        }
        if let (Some(before), Some(now)) = (self.mode_when_asked, mode)
            && now != before
            && now != Mode::External
        {
            self.stopped = Some(StopReason::PilotChose(match now {
                Mode::Other(m) => m,
                _ => u32::MAX,
            }));
            self.mode_when_asked = Some(now);
        }
    }

    /// A COMMAND_ACK for MAV_CMD_DO_SET_MODE.
    pub fn handle_ack(&mut self, result: MavResult) {
        if self.keep_asking || self.stopped.is_some() || self.last_request_s.is_none() {
            return;
        }
        match result {
            MavResult::MAV_RESULT_ACCEPTED | MavResult::MAV_RESULT_IN_PROGRESS => {}
            // Temporarily rejected: PX4 before the stream is long enough. Try again.
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED => {}
            other => self.stopped = Some(StopReason::Refused(format!("{other:?}"))),
        }
    }

    /// Why the daemon stopped asking, if it did.
    pub fn stopped(&self) -> Option<&StopReason> {
        self.stopped.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HOLD: Mode = Mode::Hold;

    /// Every (keep asking) × (answer): a pilot's other mode or a refusal stops the requests,
    /// unless the daemon keeps asking; an accepted or temporarily rejected request does not.
    #[test]
    fn a_pilots_choice_or_a_refusal_stops_the_requests_unless_told_to_keep_asking() {
        enum Answer {
            PilotMode(Mode),
            Ack(MavResult),
        }
        let cases = [
            (Answer::PilotMode(Mode::Other(2)), true),
            (Answer::PilotMode(Mode::Land), true),
            (Answer::PilotMode(HOLD), false), // the mode it was in: no change
            (Answer::Ack(MavResult::MAV_RESULT_DENIED), true),
            (Answer::Ack(MavResult::MAV_RESULT_FAILED), true),
            (Answer::Ack(MavResult::MAV_RESULT_UNSUPPORTED), true),
            (Answer::Ack(MavResult::MAV_RESULT_ACCEPTED), false),
            (
                Answer::Ack(MavResult::MAV_RESULT_TEMPORARILY_REJECTED),
                false,
            ),
        ];
        for keep_asking in [false, true] {
            for (i, (answer, stops)) in cases.iter().enumerate() {
                let mut r = ExternalModeRequests::new(keep_asking);
                assert!(r.due(0.0, Some(HOLD)), "case {i}: first request");
                let mut mode = Some(HOLD);
                match answer {
                    Answer::PilotMode(m) => {
                        mode = Some(*m);
                        r.handle_mode(mode);
                    }
                    Answer::Ack(a) => r.handle_ack(*a),
                }
                let stopped = *stops && !keep_asking;
                assert_eq!(
                    r.stopped().is_some(),
                    stopped,
                    "case {i}, keep {keep_asking}"
                );
                assert_eq!(r.due(1.0, mode), !stopped, "case {i}, keep {keep_asking}");
            }
        }
    }

    #[test]
    fn requests_go_once_a_second_until_the_external_mode_shows() {
        let mut r = ExternalModeRequests::new(false);
        let sent: Vec<f64> = (0..60)
            .map(|i| i as f64 * 0.05)
            .filter(|&t| r.due(t, Some(HOLD)))
            .collect();
        assert_eq!(sent.len(), 3, "{sent:?}");
        assert!(!r.due(5.0, Some(Mode::External)));
        // The switch to the external mode is no pilot's choice.
        r.handle_mode(Some(Mode::External));
        assert!(r.stopped().is_none());
    }

    #[test]
    fn nothing_stops_before_the_first_request() {
        let mut r = ExternalModeRequests::new(false);
        r.handle_mode(Some(Mode::Other(3)));
        r.handle_ack(MavResult::MAV_RESULT_DENIED);
        assert!(r.stopped().is_none());
        assert!(r.due(0.0, Some(Mode::Other(3))));
    }
}
