//! The drone daemon's mission phases and the rules that move between them, as pure
//! functions of what the daemon knows at a control step. The mission (`mission::drone`)
//! gathers the facts, asks [`decide`] (and [`released`] before anything else), and does what
//! the decision says: logs, STATUSTEXT, the LAND request, the boat's "finished".
//!
//! The phases (`docs/design.md` has the chart):
//! `waiting_telemetry → streaming → (takeoff →) active → touchdown → handover → done`, and
//! `released` from any commanding phase.

use serde::Serialize;

use crate::mavlink::Mode;

/// The mission phase. Names are a stable interface (`--json`: `phase`, `final_phase`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    #[default]
    WaitingTelemetry,
    Streaming,
    /// From the ground: a level climb to the take-off height, before the MPC flies.
    Takeoff,
    Active,
    /// At the landed height (the landing counts from here), still commanding until the deck
    /// is touched, so that the touchdown speed is the controller's (within the touchdown
    /// limit) and not the autopilot's landing speed.
    Touchdown,
    Handover,
    Released,
    Done,
}

impl Phase {
    pub const ALL: [Phase; 8] = [
        Phase::WaitingTelemetry,
        Phase::Streaming,
        Phase::Takeoff,
        Phase::Active,
        Phase::Touchdown,
        Phase::Handover,
        Phase::Released,
        Phase::Done,
    ];

    /// The snake_case name, as in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::WaitingTelemetry => "waiting_telemetry",
            Self::Streaming => "streaming",
            Self::Takeoff => "takeoff",
            Self::Active => "active",
            Self::Touchdown => "touchdown",
            Self::Handover => "handover",
            Self::Released => "released",
            Self::Done => "done",
        }
    }

    /// The phases in which the daemon's setpoints fly the vehicle.
    pub fn commanding(self) -> bool {
        matches!(self, Self::Takeoff | Self::Active | Self::Touchdown)
    }
}

/// Below this height above the deck [m], and no longer descending, the drone is on it.
pub const CONTACT_HEIGHT_M: f64 = 0.03;
/// Climb rate above which the drone counts as no longer descending at the deck [m/s].
pub const STOPPED_CLIMB_MPS: f64 = -0.05;
/// The touchdown phase lasts at most this long [s] (from the landed height at 0.15 m/s the
/// deck is two thirds of a second away).
pub const TOUCHDOWN_TIMEOUT_S: f64 = 3.0;
/// The take-off ends this far below its target height [m] (the climb's own lag covers it).
pub const TAKEOFF_DONE_BELOW_M: f64 = 0.2;

/// The limits the rules use (from the configuration).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// `safety.landed_height_m`.
    pub landed_height_m: f64,
    /// `safety.dl_m`: the landing radius.
    pub landing_radius_m: f64,
    /// The daemon's take-off height above the deck.
    pub takeoff_height_m: f64,
}

/// What the daemon knows at a control step with usable telemetry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Facts {
    /// The autopilot's mode from the last HEARTBEAT.
    pub mode: Option<Mode>,
    pub armed: bool,
    /// EXTENDED_SYS_STATE says on the ground.
    pub on_ground: bool,
    /// The drone has been airborne under this daemon (armed, not on ground, up 0.5 m).
    pub airborne: bool,
    /// The daemon saw the vehicle disarmed: it was on the ground, so it takes off first.
    pub seen_disarmed: bool,
    /// Height above the deck [m] and climb rate [m/s].
    pub h_m: f64,
    pub w_mps: f64,
    /// Distance to the boat's latest estimate [m], with that estimate's age [s], if the
    /// estimate is fresh (no older than the lost-link limit).
    pub boat: Option<(f64, f64)>,
    /// Time in the touchdown phase so far [s].
    pub touchdown_for_s: f64,
    /// The boat reports a heaving deck: the height above it is a prediction, not a
    /// measurement, so only the autopilot's landed state (or the timeout) is contact.
    pub deck_heaves: bool,
}

/// What the rules decide at a step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Decision {
    Stay,
    /// External mode and armed, from the ground: the level climb first.
    TakeOff,
    /// External mode and armed in the air (or the take-off height reached): the MPC flies.
    Activate,
    /// At the landed height within the landing radius of a fresh boat estimate.
    Touchdown {
        distance_m: f64,
        boat_age_s: f64,
    },
    /// Deck contact, with what showed it, and whether it was within the landing radius of
    /// the boat's latest estimate (else the landing does not count).
    Contact {
        evidence: &'static str,
        on_deck: bool,
        distance_m: Option<f64>,
    },
    /// The autopilot's landing is over (on ground or disarmed).
    Done,
}

/// Whether the pilot (or the autopilot) has taken the vehicle back: in a commanding phase,
/// the HEARTBEAT shows another mode than the external one. Checked before anything else,
/// telemetry or not.
pub fn released(phase: Phase, mode: Option<Mode>) -> bool {
    phase.commanding() && mode != Some(Mode::External)
}

/// The rules at a step with usable telemetry (after [`released`]).
pub fn decide(phase: Phase, f: &Facts, l: &Limits) -> Decision {
    match phase {
        Phase::Streaming if f.mode == Some(Mode::External) && f.armed => {
            if f.airborne && !f.seen_disarmed {
                Decision::Activate
            } else {
                Decision::TakeOff
            }
        }
        Phase::Takeoff if f.h_m >= l.takeoff_height_m - TAKEOFF_DONE_BELOW_M => Decision::Activate,
        Phase::Active if f.airborne && f.h_m <= l.landed_height_m => match f.boat {
            Some((d, age)) if d <= l.landing_radius_m => Decision::Touchdown {
                distance_m: d,
                boat_age_s: age,
            },
            _ => Decision::Stay,
        },
        Phase::Touchdown => {
            let evidence = if f.on_ground {
                Some("autopilot_landed_state")
            } else if !f.deck_heaves && f.h_m <= CONTACT_HEIGHT_M && f.w_mps > STOPPED_CLIMB_MPS {
                Some("stopped_at_deck")
            } else if f.touchdown_for_s > TOUCHDOWN_TIMEOUT_S {
                Some("timeout")
            } else {
                None
            };
            match evidence {
                Some(evidence) => Decision::Contact {
                    evidence,
                    on_deck: f.boat.is_some_and(|(d, _)| d <= l.landing_radius_m),
                    distance_m: f.boat.map(|(d, _)| d),
                },
                None => Decision::Stay,
            }
        }
        Phase::Handover if f.on_ground || !f.armed => Decision::Done,
        _ => Decision::Stay,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: Limits = Limits {
        landed_height_m: 0.1,
        landing_radius_m: 1.0,
        takeoff_height_m: 5.0,
    };

    fn facts() -> Facts {
        Facts {
            mode: Some(Mode::External),
            armed: true,
            on_ground: false,
            airborne: true,
            seen_disarmed: false,
            h_m: 7.0,
            w_mps: 0.0,
            boat: Some((20.0, 0.05)),
            touchdown_for_s: 0.0,
            deck_heaves: false,
        }
    }

    /// Every phase × mode × armed × airborne × seen_disarmed × on_ground × height × boat:
    /// the invariants hold whatever the combination.
    #[test]
    fn the_rules_hold_over_every_combination() {
        let modes = [
            None,
            Some(Mode::External),
            Some(Mode::Hold),
            Some(Mode::Land),
        ];
        let heights = [(7.0, 0.0), (4.9, 0.8), (0.08, -0.15), (0.02, 0.0)];
        let boats = [None, Some((0.4, 0.05)), Some((3.0, 0.05))];
        let mut cases = 0;
        for phase in Phase::ALL {
            for mode in modes {
                for armed in [false, true] {
                    for airborne in [false, true] {
                        for seen_disarmed in [false, true] {
                            for on_ground in [false, true] {
                                for (h_m, w_mps) in heights {
                                    for boat in boats {
                                        let f = Facts {
                                            mode,
                                            armed,
                                            on_ground,
                                            airborne,
                                            seen_disarmed,
                                            h_m,
                                            w_mps,
                                            boat,
                                            touchdown_for_s: 0.0,
                                            deck_heaves: false,
                                        };
                                        check(phase, &f);
                                        cases += 1;
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
        assert_eq!(cases, 8 * 4 * 2 * 2 * 2 * 2 * 4 * 3);
    }

    fn check(phase: Phase, f: &Facts) {
        let d = decide(phase, f, &LIMITS);
        let case = format!("{phase:?} {f:?} -> {d:?}");
        // The pilot's mode releases every commanding phase, and nothing else.
        assert_eq!(
            released(phase, f.mode),
            phase.commanding() && f.mode != Some(Mode::External),
            "{case}"
        );
        match d {
            Decision::Stay => {}
            Decision::TakeOff => {
                assert!(
                    phase == Phase::Streaming && f.mode == Some(Mode::External) && f.armed,
                    "{case}"
                );
                assert!(
                    !f.airborne || f.seen_disarmed,
                    "{case}: a flying drone skips the take-off"
                );
            }
            Decision::Activate => {
                assert!(matches!(phase, Phase::Streaming | Phase::Takeoff), "{case}");
                if phase == Phase::Streaming {
                    assert!(f.airborne && !f.seen_disarmed && f.armed, "{case}");
                } else {
                    assert!(
                        f.h_m >= LIMITS.takeoff_height_m - TAKEOFF_DONE_BELOW_M,
                        "{case}"
                    );
                }
            }
            Decision::Touchdown { distance_m, .. } => {
                // No landing before the drone has flown, nor away from a fresh boat estimate.
                assert!(phase == Phase::Active && f.airborne, "{case}");
                assert!(
                    f.h_m <= LIMITS.landed_height_m && distance_m <= 1.0,
                    "{case}"
                );
            }
            Decision::Contact { on_deck, .. } => {
                assert_eq!(phase, Phase::Touchdown, "{case}");
                assert_eq!(on_deck, f.boat.is_some_and(|(d, _)| d <= 1.0), "{case}");
            }
            Decision::Done => {
                assert_eq!(phase, Phase::Handover, "{case}");
                assert!(f.on_ground || !f.armed, "{case}");
            }
        }
        // Terminal and waiting phases never move by these rules.
        if matches!(
            phase,
            Phase::WaitingTelemetry | Phase::Released | Phase::Done
        ) {
            assert_eq!(d, Decision::Stay, "{case}");
        }
    }

    #[test]
    fn named_cases() {
        let s = |phase, f: Facts| decide(phase, &f, &LIMITS);
        // A ground start: the EKF may read a metre up, but the vehicle was seen disarmed.
        let ground = Facts {
            airborne: true,
            seen_disarmed: true,
            h_m: 0.9,
            ..facts()
        };
        assert_eq!(s(Phase::Streaming, ground), Decision::TakeOff);
        assert_eq!(s(Phase::Streaming, facts()), Decision::Activate);
        // 33 m from the boat at deck height: no landing (the first flight's defect).
        let far = Facts {
            h_m: 0.05,
            boat: Some((33.0, 0.05)),
            ..facts()
        };
        assert_eq!(s(Phase::Active, far), Decision::Stay);
        let stale = Facts {
            h_m: 0.05,
            boat: None,
            ..facts()
        };
        assert_eq!(s(Phase::Active, stale), Decision::Stay);
        let near = Facts {
            h_m: 0.05,
            boat: Some((0.3, 0.1)),
            ..facts()
        };
        assert_eq!(
            s(Phase::Active, near),
            Decision::Touchdown {
                distance_m: 0.3,
                boat_age_s: 0.1
            }
        );
        // Contact evidence, in order of trust.
        let landed_state = Facts {
            on_ground: true,
            ..near
        };
        assert!(matches!(
            s(Phase::Touchdown, landed_state),
            Decision::Contact {
                evidence: "autopilot_landed_state",
                on_deck: true,
                ..
            }
        ));
        let stopped = Facts {
            h_m: 0.02,
            w_mps: 0.0,
            ..near
        };
        assert!(matches!(
            s(Phase::Touchdown, stopped),
            Decision::Contact {
                evidence: "stopped_at_deck",
                ..
            }
        ));
        let still_descending = Facts {
            h_m: 0.02,
            w_mps: -0.2,
            ..near
        };
        assert_eq!(s(Phase::Touchdown, still_descending), Decision::Stay);
        let slow = Facts {
            touchdown_for_s: 3.1,
            ..still_descending
        };
        assert!(matches!(
            s(Phase::Touchdown, slow),
            Decision::Contact {
                evidence: "timeout",
                ..
            }
        ));
        // The boat moved off under the drone at contact: not a landing.
        let drifted = Facts {
            boat: Some((1.4, 0.05)),
            ..stopped
        };
        assert!(matches!(
            s(Phase::Touchdown, drifted),
            Decision::Contact { on_deck: false, .. }
        ));
        let disarmed = Facts {
            armed: false,
            ..facts()
        };
        assert_eq!(s(Phase::Handover, disarmed), Decision::Done);
        assert_eq!(s(Phase::Handover, facts()), Decision::Stay);
        assert!(released(Phase::Active, Some(Mode::Hold)));
        assert!(released(Phase::Takeoff, None));
        assert!(!released(Phase::Streaming, Some(Mode::Hold)));
        assert!(!released(Phase::Handover, Some(Mode::Land)));
    }
}
