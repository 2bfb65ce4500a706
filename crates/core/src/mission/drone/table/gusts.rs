//! Gusts low over the deck: the drone holds over it for a lull (`mission::lull`), on the
//! measure of its climb rate that its model does not explain (`control::gusts`). The
//! scripted flights of the table tests, with a plant that answers the climb commands as the
//! profile's model does (ArduPilot: τ 0.91 s after 0.36 s) and air that adds to it.

use super::*;

/// Flies `steps` from where `f` is, the climb rate the model's answer to the commands sent
/// (through the climb delay) plus `air(k)`; the decisions logged.
fn fly(f: &mut Flight, steps: usize, air: impl Fn(usize) -> f64) -> Vec<DroneDecision> {
    let p = crate::control::ControlParams::new(&config(), DriverOptions::default()).unwrap();
    let (delay, tau) = (p.climb_delay_steps, config().uav.tau_w_s);
    let a = (-TS / tau).exp();
    let mut sent = vec![0.0; delay];
    let mut model_w = f.w;
    let mut logged = Vec::new();
    for k in 0..steps {
        let seen = f.sent.len();
        f.tick();
        // The operator's texts go when their rate limit allows, on the mission's timer.
        while f.m.poll_timeout().is_some_and(|due| due <= f.t) {
            f.m.handle_timeout(f.t);
            f.collect();
        }
        let command = f.sent[seen..].iter().find_map(|s| match &s.action {
            Action::Log(d) => d.command.map(|c| c[2]),
            _ => None,
        });
        logged.extend(f.sent[seen..].iter().filter_map(|s| match &s.action {
            Action::Log(d) => Some((**d).clone()),
            _ => None,
        }));
        sent.push(command.unwrap_or(0.0));
        model_w = a * model_w + (1.0 - a) * sent[sent.len() - 1 - delay];
        f.w = model_w + air(k);
    }
    logged
}

fn told(f: &Flight, words: &str) -> bool {
    f.sent.iter().any(|s| {
        matches!(&s.action, Action::Mavlink(MavMessage::STATUSTEXT(t)) if mav::statustext_text(t).contains(words))
    })
}

/// Turbulence on the climb rate (±0.4 m/s at 0.8 Hz) at 1.2 m over the deck: the drone stops
/// descending, climbs to the hold height and holds, says so; once the air is calm it goes on
/// down. In calm air the same descent never waits.
#[test]
fn gusts_low_over_the_deck_hold_the_drone_until_a_lull() {
    let gust = |k: usize| 0.4 * (2.0 * std::f64::consts::PI * 0.8 * k as f64 * TS).sin();
    let mut f = reach(Phase::Active);
    f.h = 1.2;
    let gusty = fly(&mut f, 160, gust);
    let start = gusty
        .iter()
        .position(|d| d.awaiting_lull)
        .expect("a wait in the gusts");
    assert!(told(&f, "m/s: holding for a lull"));
    let hold = crate::mission::lull::HOLD_HEIGHT_M;
    for d in &gusty[start..] {
        let (own, c) = (d.own.unwrap(), d.command.unwrap());
        assert!(d.awaiting_lull, "the wait went on at {:.2} s", d.t_s);
        assert!(
            c[2] >= -crate::control::tasks::LULL_DESCENT_MPS - 1e-9,
            "{:.2} s: descending at {} while waiting",
            d.t_s,
            c[2]
        );
        if own.h < hold - 0.2 {
            assert!(
                c[2] > 0.0,
                "{:.2} s: at {:.2} m not climbing to the hold",
                d.t_s,
                own.h
            );
        }
    }
    assert!(f.h > hold - 0.35, "held at {:.2} m", f.h);
    assert_eq!(f.m.phase(), Phase::Active);
    // Calm: the wait ends within the window, and the landing descends again.
    let calm = fly(&mut f, 120, |_| 0.0);
    let end = calm.iter().position(|d| !d.awaiting_lull).expect("a lull");
    assert!(
        calm[end].t_s - calm[0].t_s < 3.0,
        "waited {:.2} s into the calm",
        calm[end].t_s - calm[0].t_s
    );
    assert!(told(&f, "lull after"));
    assert!(
        calm[end..].iter().any(|d| d.command.unwrap()[2] < -0.3),
        "no descent after the lull"
    );
    let r = f.m.into_report();
    assert_eq!(r.lull_waits, 1);
    assert!(
        r.lull_wait_s > 4.0 && r.lull_wait_s < 12.0,
        "{}",
        r.lull_wait_s
    );
    assert!(r.climb_disturbance_worst_mps > crate::mission::lull::LIMIT_MPS);

    let mut f = reach(Phase::Active);
    f.h = 1.2;
    let calm = fly(&mut f, 200, |_| 0.0);
    assert!(calm.iter().all(|d| !d.awaiting_lull));
    // The measure stays well under the limit (the scripted plant's timing is a step or so
    // off the daemon's model: 0.05 m/s at most).
    let worst = calm
        .iter()
        .filter(|d| d.phase == "active")
        .filter_map(|d| d.climb_disturbance_mps)
        .fold(None, |w: Option<f64>, m| Some(w.map_or(m, |w| w.max(m))))
        .expect("measured");
    assert!(worst < 0.5 * crate::mission::lull::LIMIT_MPS, "{worst}");
    assert_eq!(f.m.into_report().lull_waits, 0);
}
