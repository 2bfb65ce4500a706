//! The drone's setpoint tasks: what it flies besides the landing, chosen by the mission
//! phase (as PX4's FlightTasks are chosen by its modes). Every task runs on the landing
//! controller's step — the algorithm keeps planning and exchanging plans whatever flies —
//! and replaces what that step would send by its own law, before the command goes on its
//! way through the autopilot's delays (so the controller's predictions know what was sent).

use super::drone::{UavCommand, UavController, UavMeasurement, UavStep};
use crate::attitude::command_angles;
use crate::heave::DeckMotion;

/// Climb rate of the daemon's own take-off [m/s] (level, no tilt).
pub const TAKEOFF_CLIMB_MPS: f64 = 1.0;

/// On a heaving deck, the touchdown descent closes the predicted height above the deck with
/// this gain [1/s] besides its constant rate.
pub const TOUCHDOWN_GAIN_PER_S: f64 = 1.0;

/// While it waits for a lull, the drone closes its height on the hold height with this gain
/// [1/s], climbing at most [`TAKEOFF_CLIMB_MPS`] and descending at most [`LULL_DESCENT_MPS`].
pub const LULL_HOLD_GAIN_PER_S: f64 = 1.0;
/// The fastest descent toward the hold height while waiting for a lull [m/s].
pub const LULL_DESCENT_MPS: f64 = 0.3;

/// What the drone flies this step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Task {
    /// The landing: the algorithm's command.
    Land,
    /// The last decimetre: the landing's horizontal commands and a gentle descent relative
    /// to the deck at half the touchdown limit, that no guard holds up, so the deck is met
    /// well within the limit (a heaving deck is followed, not handed to the autopilot's
    /// LAND, which descends at its own speed).
    Touchdown,
    /// On the ground before the take-off: level, asking to descend, so nothing lifts off
    /// while the external mode and arming are asked for.
    Grounded,
    /// In the air before the thrust mapping is known (the autopilot's parameters not read):
    /// level, holding height — a climb demand under an unknown mapping could mean anything.
    Level,
    /// The daemon's own take-off: a level climb at [`TAKEOFF_CLIMB_MPS`].
    TakeOff,
    /// Gusts beyond the touchdown's margin low over the deck (`control::gusts`): the
    /// landing's horizontal commands, and the height held at `hold_m` above the deck (or
    /// the landing's climb, where it asks for more), until the air calms.
    AwaitLull { hold_m: f64 },
}

impl UavController {
    /// One control period at `now_s` flying `task`, with the drone's measured state;
    /// `telemetry_late`: the measurement is older than the mission's late limit, so nothing
    /// descends (a real ArduCopter needs a second or more to turn a descent round).
    pub fn step_task(
        &mut self,
        now_s: f64,
        measured: &UavMeasurement,
        task: Task,
        telemetry_late: bool,
    ) -> UavStep {
        let mut step = self.decide(now_s, measured);
        let mut command = step.command;
        let mut replaced = false;
        if telemetry_late && command.w_des < 0.0 {
            command.w_des = 0.0;
            replaced = true;
        }
        let level = |w_des| UavCommand {
            ax: 0.0,
            ay: 0.0,
            w_des,
        };
        match task {
            Task::Land => {}
            Task::Touchdown => {
                command.w_des = self.touchdown_climb(now_s, measured);
                replaced = true;
            }
            Task::Grounded => {
                command = level(self.params().wmin);
                replaced = true;
            }
            Task::Level => {
                command = level(0.0);
                replaced = true;
            }
            Task::TakeOff => {
                command = level(TAKEOFF_CLIMB_MPS);
                replaced = true;
            }
            Task::AwaitLull { hold_m } => {
                let deck_z = self.deck_at(now_s).map_or(0.0, |d| d.z_m);
                let above = measured.vertical.h - deck_z;
                let floor = if telemetry_late {
                    0.0
                } else {
                    -LULL_DESCENT_MPS
                };
                let hold =
                    (LULL_HOLD_GAIN_PER_S * (hold_m - above)).clamp(floor, TAKEOFF_CLIMB_MPS);
                // Never below what the landing asks: where it climbs (the drone drifting out
                // into the cone, the descent guard), that climb is flown.
                command.w_des = command.w_des.max(hold);
                replaced = true;
            }
        }
        if replaced {
            // The attitude for the task's command at the step's heading, from the measured
            // climb rate.
            step.attitude = command_angles(
                command.ax,
                command.ay,
                command.w_des,
                measured.vertical.w,
                step.attitude.heading_enu_rad,
                &self.params().attitude,
            );
            step.command = command;
        }
        self.note_command(&step.command);
        self.observe_climb(now_s, measured.vertical.w, step.command.w_des);
        step
    }

    /// The touchdown's climb command [m/s]: half the touchdown limit relative to the deck.
    /// On a heaving deck, the deck's rate when the command acts (the climb delay ahead;
    /// adding the identified time constant as well, which the jerk-shaped ArduCopter loop
    /// does not show on small demands, met the deck at up to −0.68 m/s in the heave SITL
    /// scenarios, −0.15…−0.25 m/s without), and the height above it then closed at
    /// [`TOUCHDOWN_GAIN_PER_S`], until the autopilot says it is down.
    fn touchdown_climb(&self, now_s: f64, m: &UavMeasurement) -> f64 {
        let p = self.params();
        let half_limit = 0.5 * p.geometry.wmin_land;
        let lead_s = p.climb_delay_steps as f64 * p.ts;
        match (self.deck_at(now_s), self.deck_at(now_s + lead_s)) {
            (Some(now), Some(ahead)) if self.deck().is_some_and(DeckMotion::heaves) => {
                // The height above the deck when the command acts, at today's relative
                // climb rate.
                let h_rel = m.vertical.h - now.z_m + (m.vertical.w - now.vz_mps) * lead_s;
                ahead.vz_mps + half_limit - TOUCHDOWN_GAIN_PER_S * h_rel.max(0.0)
            }
            _ => half_limit,
        }
    }
}
