//! What the drone daemon makes of a slow companion link and of a velocity that disagrees
//! with the position: the round trip measured by TIMESYNC and added to the predicted dead
//! time (`mission::latency`), and the velocity's bias taken out (`mission::velocity`). The
//! scripted flights of the table tests.

use mavlink::dialects::ardupilotmega::TIMESYNC_DATA;

use super::*;

/// The autopilot answers each TIMESYNC request `delay_ticks` control periods later (the
/// round trip of a relay holding every frame 150 ms each way is 6 periods): the daemon
/// measures it within a tick, adds it to the controller's dead time in whole steps, and says
/// so in its report; an autopilot that never answers leaves the controller as configured.
#[test]
fn the_companion_round_trip_is_measured_and_added_to_the_dead_time() {
    let fly = |delay_ticks: Option<u64>| {
        let mut f = reach(Phase::Active);
        let mut answers: Vec<(u64, i64)> = Vec::new();
        let mut seen = 0;
        for _ in 0..120 {
            f.tick();
            for s in &f.sent[seen..] {
                if let Action::Mavlink(MavMessage::TIMESYNC(r)) = &s.action {
                    assert_eq!(r.tc1, 0, "a request");
                    if let Some(d) = delay_ticks {
                        answers.push((f.k + d, r.ts1));
                    }
                }
            }
            seen = f.sent.len();
            let k = f.k;
            for (_, ts1) in answers.iter().filter(|(due, _)| *due == k + 1) {
                f.pending.push(MavMessage::TIMESYNC(TIMESYNC_DATA {
                    tc1: 77,
                    ts1: *ts1,
                    target_system: 255,
                    target_component: 191,
                }));
            }
        }
        f.m.into_report()
    };
    let slow = fly(Some(6));
    let rtt = slow.autopilot_round_trip_s.expect("a round trip");
    assert!((rtt - 0.30).abs() < 0.5 * TS + 1e-9, "round trip {rtt}");
    assert_eq!(slow.link_delay_steps, 6);
    let fast = fly(Some(0));
    assert_eq!(
        fast.link_delay_steps, 0,
        "{:?}",
        fast.autopilot_round_trip_s
    );
    let silent = fly(None);
    assert_eq!(
        (silent.autopilot_round_trip_s, silent.link_delay_steps),
        (None, 0)
    );
}

/// The autopilot reports the drone moving east at 0.6 m/s while its position stays put (as
/// PX4 SIH's estimate did low over the deck): within a few seconds the daemon flies the
/// velocity the position shows, logs the bias, and reports its size. A velocity that agrees
/// with the position is flown as reported.
#[test]
fn a_velocity_that_disagrees_with_the_position_is_flown_as_the_position_shows() {
    let fly = |bias: f64| {
        let mut f = reach(Phase::Active);
        f.velocity_bias_e = bias;
        for _ in 0..120 {
            f.tick();
        }
        let last = f
            .sent
            .iter()
            .rev()
            .find_map(|s| match &s.action {
                Action::Log(d) if d.own.is_some() => Some((d.own.unwrap(), d.velocity_bias_mps)),
                _ => None,
            })
            .expect("a decision with the drone's state");
        (last, f.m.into_report().velocity_bias_worst_mps)
    };
    let ((own, logged), worst) = fly(0.6);
    assert!(own.vx.abs() < 0.05, "flown at {} m/s east", own.vx);
    let logged = logged.expect("the bias logged");
    assert!((logged[0] - 0.6).abs() < 0.05, "{logged:?}");
    assert!((worst - 0.6).abs() < 0.05, "{worst}");
    let ((own, _), worst) = fly(0.0);
    assert!(own.vx.abs() < 1e-9 && worst < 1e-9, "{} {worst}", own.vx);
}

/// The HEARTBEAT rate asked of the autopilot: a few hertz off a serial line (the mode is
/// known only from a HEARTBEAT), the autopilot's own 1 Hz on one (the line's budget).
#[test]
fn heartbeats_are_asked_for_at_a_few_hertz_off_a_serial_line() {
    let heartbeat_intervals = |line_baud: Option<u32>| {
        let mut f = Flight::on_line(true, line_baud);
        f.fly_until("3 s", 4.0, |f| f.t >= 3.0);
        let id = mav::HEARTBEAT_ID as f32;
        f.sent
            .iter()
            .filter_map(|s| match &s.action {
                Action::Mavlink(MavMessage::COMMAND_LONG(c))
                    if c.command
                        == mavlink::dialects::ardupilotmega::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
                        && c.param1 == id =>
                {
                    Some(c.param2)
                }
                _ => None,
            })
            .collect::<Vec<f32>>()
    };
    let udp = heartbeat_intervals(None);
    assert!(!udp.is_empty());
    let want = (1e6 / crate::mission::drone::HEARTBEAT_RATE_HZ) as f32;
    assert!(udp.iter().all(|us| (us - want).abs() < 1.0), "{udp:?}");
    assert!(heartbeat_intervals(Some(115_200)).is_empty());
}
