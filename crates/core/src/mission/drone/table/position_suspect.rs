//! The drone daemon when what it knows of the vehicle is in doubt: the autopilot's estimator
//! doubting the drone's position (a GPS glitch being taken in), and the mode after a gap in
//! the telemetry. The scripted flights of the table tests.

use super::*;
use crate::mission::telemetry::HEARTBEAT_STALE_S;

/// The autopilot's estimator doubting its position (EKF_STATUS_REPORT's horizontal test
/// ratio over `POSITION_SUSPECT_RATIO`, as a GPS glitch being taken in does) while the daemon
/// commands: nothing descends from then on, not even when the ratio falls back (the estimate
/// may have walked to the false fix), and after the hold the daemon hands over to the
/// position hold (`position_suspect`), never the landing, even low over the deck. A healthy
/// ratio changes nothing.
#[test]
fn a_doubted_position_is_not_flown_on_and_ends_in_the_position_hold() {
    use mavlink::dialects::ardupilotmega::{EKF_STATUS_REPORT_DATA, EkfStatusFlags};
    let report = |ratio: f32| {
        MavMessage::EKF_STATUS_REPORT(EKF_STATUS_REPORT_DATA {
            velocity_variance: 0.01,
            pos_horiz_variance: ratio,
            pos_vert_variance: 0.01,
            compass_variance: 0.01,
            terrain_alt_variance: 0.0,
            flags: EkfStatusFlags::from_bits_truncate(831),
            ..Default::default()
        })
    };
    // Healthy: flown on.
    let mut f = reach(Phase::Active);
    for _ in 0..40 {
        f.pending.push(report(0.05));
        f.tick();
    }
    assert!(!f.m.exiting(), "a healthy estimator ended the landing");
    for phase in [Phase::Active, Phase::Touchdown] {
        let mut f = reach(phase);
        let from = f.sent.len();
        let doubted_at = f.t;
        f.pending.push(report(0.48));
        // The ratio falls back as the EKF takes the false fix in.
        for k in 0..20 {
            f.tick();
            f.pending.push(report(if k < 3 { 0.3 } else { 0.01 }));
        }
        f.fly_until("the hand-over", 5.0, |f| f.m.exiting());
        let handed_over_after = f.t - doubted_at;
        assert!(
            (TELEMETRY_LOST_HANDOVER_S..TELEMETRY_LOST_HANDOVER_S + 3.0 * TS)
                .contains(&handed_over_after),
            "{phase:?}: handed over after {handed_over_after:.2} s"
        );
        f.finish();
        for s in &f.sent[from..] {
            if let Some(thrust) = is_setpoint(&s.action) {
                assert!(
                    thrust >= 0.5 - 1e-6,
                    "{phase:?}: thrust {thrust} at {:.2} s on a doubted position",
                    s.t
                );
            }
        }
        let asked: Vec<Mode> = f.sent[from..]
            .iter()
            .filter_map(|s| is_mode_request(&s.action))
            .collect();
        assert_eq!(asked, vec![Mode::Hold], "{phase:?}");
        let report = f.m.into_report();
        let exit = report.exit.expect("exit");
        assert_eq!(exit.cause, ExitCause::PositionSuspect, "{phase:?}");
        assert_eq!(exit.outcome, ExitOutcome::Confirmed, "{phase:?}");
        let doubted = report.position_suspect_at_s.expect("doubted");
        assert!(
            (doubted - doubted_at).abs() <= 2.0 * TS,
            "{phase:?}: {doubted}"
        );
        assert_eq!(report.estimator_worst_ratio, Some(0.48));
    }
}

/// The hold on a doubted position brakes to the boat's velocity (the deck under way), not to
/// rest: over a boat moving east at 2 m/s the drone, at rest, is tilted to accelerate after
/// it; over a boat at rest it holds level.
#[test]
fn the_hold_on_a_doubted_position_keeps_up_with_the_boat() {
    use mavlink::dialects::ardupilotmega::{EKF_STATUS_REPORT_DATA, EkfStatusFlags};
    let tilt = |boat_vx: f64| {
        let mut f = reach(Phase::Active);
        f.boat_vx = boat_vx;
        for _ in 0..5 {
            f.tick();
        }
        f.pending
            .push(MavMessage::EKF_STATUS_REPORT(EKF_STATUS_REPORT_DATA {
                pos_horiz_variance: 0.5,
                flags: EkfStatusFlags::from_bits_truncate(831),
                ..Default::default()
            }));
        let from = f.sent.len();
        for _ in 0..10 {
            f.tick();
        }
        assert!(f.m.report.position_suspect_at_s.is_some());
        f.sent[from + 4..]
            .iter()
            .filter_map(|s| match &s.action {
                Action::Setpoint(MavMessage::SET_ATTITUDE_TARGET(a)) => {
                    Some(a.q[1].abs().max(a.q[2].abs()))
                }
                _ => None,
            })
            .fold(0.0f32, f32::max)
    };
    let still = tilt(0.0);
    let under_way = tilt(2.0);
    assert!(still < 0.01, "tilted {still} over a boat at rest");
    assert!(
        under_way > 0.05,
        "level ({under_way}) over a boat under way"
    );
}

/// The companion link silent for 2 s while the daemon commands, ArduCopter's own failsafe
/// taking the copter (RTL) meanwhile, its HEARTBEAT once a second: when the telemetry comes
/// back the daemon does not command on the mode it knew before the gap; it waits for a
/// HEARTBEAT, and that one releases it. Not one setpoint reaches the autopilot in RTL.
#[test]
fn after_a_telemetry_gap_nothing_is_commanded_before_a_heartbeat() {
    let mut f = reach(Phase::Active);
    f.heartbeat_every = 20;
    f.fly_until("a heartbeat tick", 1.5, |f| f.k.is_multiple_of(20));
    let last_heartbeat = f.t;
    f.link_closed = true;
    let cut = f.sent.len();
    for _ in 0..41 {
        f.tick();
    }
    // Holds while the mode is still known, none once the HEARTBEAT is stale (they would
    // reach the autopilot, if at all, when the link comes back).
    let holds: Vec<f64> = f.sent[cut..]
        .iter()
        .filter(|s| is_setpoint(&s.action).is_some())
        .map(|s| s.t)
        .collect();
    assert!(!holds.is_empty(), "no hold while the mode was known");
    assert!(
        holds
            .iter()
            .all(|t| *t <= last_heartbeat + HEARTBEAT_STALE_S + 1e-9),
        "holds sent on a stale HEARTBEAT: {holds:?}"
    );
    // Back one period after a heartbeat was due (and lost): the next is 19 periods away.
    f.mode = Mode::Other(6);
    f.link_closed = false;
    let back = f.sent.len();
    f.fly_until("released", 2.0, |f| f.m.phase() == Phase::Released);
    let setpoints: Vec<f64> = f.sent[back..]
        .iter()
        .filter(|s| is_setpoint(&s.action).is_some())
        .map(|s| s.t)
        .collect();
    assert!(setpoints.is_empty(), "setpoints into RTL at {setpoints:?}");
    let report = f.m.into_report();
    assert_eq!(report.exit.map(|e| e.cause), Some(ExitCause::PilotTookOver));
    // And with the autopilot still in the external mode, the daemon flies on once the
    // HEARTBEAT says so.
    let mut f = reach(Phase::Active);
    f.heartbeat_every = 20;
    f.fly_until("a heartbeat tick", 1.5, |f| f.k.is_multiple_of(20));
    f.link_closed = true;
    for _ in 0..41 {
        f.tick();
    }
    f.link_closed = false;
    let back = f.sent.len();
    let heartbeat = ((f.k / 20 + 1) * 20) as f64 * TS;
    for _ in 0..30 {
        f.tick();
    }
    let first = f.sent[back..]
        .iter()
        .find(|s| is_setpoint(&s.action).is_some())
        .map(|s| s.t)
        .expect("commanding again");
    assert!(
        (first - heartbeat).abs() < 1e-9,
        "first setpoint at {first:.2} s, the HEARTBEAT at {heartbeat:.2} s"
    );
    assert!(!f.m.exiting());
}
