//! The pure control core: frames and signs of the attitude conversion, inner feedback
//! poles, and the controllers' behaviour on bad input, failed solves and late messages.

use rendezvous_core::attitude::{AttitudeParams, command_angles};
use rendezvous_core::config::{Algorithm, Config};
use rendezvous_core::control::boat::{UsvController, UsvMode};
use rendezvous_core::control::drone::{UavController, UavMeasurement, UavMode};
use rendezvous_core::control::planner::{
    BoatKnowledge, DronePlanning, HorizontalPlan, PlanError, UavPlan, UavPlanInput,
};
use rendezvous_core::control::{ControlParams, DriverOptions, PeerMessage};
use rendezvous_core::feedback::{closed_loop_poles, place_poles};
use rendezvous_core::model::{Models, nonlinear_horizontal_acceleration};
use rendezvous_core::plan::{PlanarState, TimedPlan, VerticalState};

fn config(algorithm: Algorithm) -> Config {
    let mut c = Config::default();
    c.mpc.algorithm = algorithm;
    c
}

fn params(c: &Config) -> ControlParams {
    ControlParams::new(
        c,
        DriverOptions {
            solver_time_limit: false,
            stopwatch: None,
        },
    )
    .unwrap()
}

fn attitude() -> AttitudeParams {
    AttitudeParams::new(&Config::default())
}

// ---- frames and signs -------------------------------------------------------------

#[test]
fn positive_ax_pitches_nose_down_and_accelerates_east() {
    let p = attitude();
    let c = command_angles(1.0, 0.0, 0.0, 0.0, 0.0, &p);
    assert!(
        c.pitch_rad < 0.0,
        "nose down (FRD pitch negative), got {}",
        c.pitch_rad
    );
    assert!(c.roll_rad.abs() < 1e-12);
    let [ax, ay] =
        nonlinear_horizontal_acceleration(c.phi(), c.theta(), 0.0, c.specific_thrust_mps2);
    assert!(
        (ax - 1.0).abs() < 1e-12 && ay.abs() < 1e-12,
        "model gives ({ax}, {ay})"
    );
}

#[test]
fn positive_ay_at_heading_east_rolls_left_and_accelerates_north() {
    // Facing east, north is to the left: roll left side down (FRD roll negative).
    let p = attitude();
    let c = command_angles(0.0, 1.0, 0.0, 0.0, 0.0, &p);
    assert!(c.roll_rad < 0.0, "left side down, got {}", c.roll_rad);
    let [ax, ay] =
        nonlinear_horizontal_acceleration(c.phi(), c.theta(), 0.0, c.specific_thrust_mps2);
    assert!(ax.abs() < 1e-12 && (ay - 1.0).abs() < 1e-12);
}

#[test]
fn heading_north_turns_east_acceleration_into_a_right_roll() {
    let p = attitude();
    let psi = std::f64::consts::FRAC_PI_2;
    let c = command_angles(1.0, 0.0, 0.0, 0.0, psi, &p);
    assert!(c.roll_rad > 0.0, "east is to the right when facing north");
    assert!(c.pitch_rad.abs() < 1e-12);
}

#[test]
fn conversion_inverts_the_nonlinear_model_at_any_heading() {
    let p = attitude();
    for i in 0..36 {
        let psi = i as f64 * 10f64.to_radians() - 2.0;
        for (ax, ay, wd, w) in [
            (2.0, -1.0, 0.5, 0.0),
            (-3.0, 0.5, -1.0, -0.8),
            (0.3, 3.4, 0.0, 0.4),
        ] {
            let c = command_angles(ax, ay, wd, w, psi, &p);
            assert!(!c.tilt_limited);
            let [mx, my] =
                nonlinear_horizontal_acceleration(c.phi(), c.theta(), psi, c.specific_thrust_mps2);
            assert!(
                (mx - ax).abs() < 1e-9 && (my - ay).abs() < 1e-9,
                "ψ={psi}: ({mx},{my}) vs ({ax},{ay})"
            );
            // Specific thrust T = g + (kw·w_des − w)/τw.
            let t = p.g + (p.kw * wd - w) / p.tau_w;
            assert!((c.specific_thrust_mps2 - t).abs() < 1e-12);
        }
    }
}

#[test]
fn tilt_limit_caps_magnitude_and_keeps_direction() {
    let p = attitude();
    let c = command_angles(30.0, 40.0, 0.0, 0.0, 0.3, &p);
    assert!(c.tilt_limited);
    assert!(
        (c.tilt_rad() - p.tilt_limit_rad).abs() < 1e-9,
        "tilt {}",
        c.tilt_rad().to_degrees()
    );
    let [mx, my] =
        nonlinear_horizontal_acceleration(c.phi(), c.theta(), 0.3, c.specific_thrust_mps2);
    assert!((my / mx - 40.0 / 30.0).abs() < 1e-9, "direction kept");
}

#[test]
fn non_finite_inputs_give_a_level_attitude() {
    let p = attitude();
    for bad in [f64::NAN, f64::INFINITY] {
        let c = command_angles(bad, 0.0, 0.0, 0.0, 0.0, &p);
        assert_eq!((c.roll_rad, c.pitch_rad, c.climb_rate_mps), (0.0, 0.0, 0.0));
        let c = command_angles(0.0, 0.0, 0.0, bad, 0.0, &p);
        assert_eq!((c.roll_rad, c.pitch_rad), (0.0, 0.0));
    }
}

// ---- inner feedback ---------------------------------------------------------------

#[test]
fn pole_placement_puts_every_subsystem_at_the_thesis_poles() {
    for ts in [0.05, 0.1] {
        let mut c = Config::default();
        c.timing.ts_s = ts;
        let m = Models::new(&c);
        for (name, model) in [
            ("uav x", m.uav_x),
            ("uav y", m.uav_y),
            ("uav v", m.uav_v),
            ("usv", m.usv),
        ] {
            let k = place_poles(&model, [0.5, -0.5]).unwrap();
            let mut poles = closed_loop_poles(&model, &k);
            poles.sort_by(|a, b| a.0.total_cmp(&b.0));
            assert!(
                (poles[0].0 + 0.5).abs() < 1e-9 && poles[0].1 == 0.0,
                "{name} at {ts}: {poles:?}"
            );
            assert!(
                (poles[1].0 - 0.5).abs() < 1e-9 && poles[1].1 == 0.0,
                "{name} at {ts}: {poles:?}"
            );
        }
    }
}

#[test]
fn an_uncontrollable_subsystem_is_an_error() {
    let mut m = Models::new(&Config::default()).uav_x;
    m.b = nalgebra::Vector2::zeros();
    assert!(place_poles(&m, [0.5, -0.5]).is_err());
}

// ---- controllers ------------------------------------------------------------------

fn start_measurement() -> UavMeasurement {
    UavMeasurement {
        planar: PlanarState::default(),
        vertical: VerticalState { h: 7.0, w: 0.0 },
        heading_enu_rad: 0.0,
    }
}

#[test]
fn drone_brakes_and_holds_altitude_until_the_boat_is_heard() {
    for a in Algorithm::ALL {
        let c = config(a);
        let mut uav = UavController::new(params(&c)).unwrap();
        let mut m = start_measurement();
        m.planar.vx = 2.0;
        let s = uav.step(0.0, &m);
        assert_eq!(s.report.mode, UavMode::WaitingForPeer, "{a}");
        assert!(
            s.command.ax < 0.0 && s.command.ay == 0.0 && s.command.w_des == 0.0,
            "{a}: {:?}",
            s.command
        );
        assert!(uav.poll_transmit().is_none() && uav.poll_job().is_none());
    }
}

#[test]
fn a_failed_solve_follows_the_previous_plan_shifted_then_hovers() {
    let c = config(Algorithm::Centralised);
    let p = params(&c);
    let ts = p.ts;
    let n = p.horizon;
    let mut uav = UavController::new(p).unwrap();
    let boat = PlanarState::new(30.0, 15.0, 0.0, 0.0);
    uav.handle_peer(PeerMessage::UsvState {
        t_s: 0.0,
        state: boat,
        applied: [0.0, 0.0],
        following_t0_s: None,
    });
    let good = uav.step(0.0, &start_measurement());
    assert_eq!(good.report.mode, UavMode::Planned);
    let plan = uav.plan().unwrap().clone();
    assert!(matches!(
        uav.poll_transmit(),
        Some(PeerMessage::UsvInputs { .. })
    ));

    // Telemetry turns to NaN: the solve is refused, the plan's input for now is used (open
    // loop: with a finite measurement the fallback tracks the plan's states instead).
    let mut bad = start_measurement();
    bad.vertical.h = f64::NAN;
    for j in 1..=n + 2 {
        // The boat keeps reporting: only the solver path is under test here.
        uav.handle_peer(PeerMessage::UsvState {
            t_s: j as f64 * ts,
            state: boat,
            applied: [0.0, 0.0],
            following_t0_s: None,
        });
        let s = uav.step(j as f64 * ts, &bad);
        assert!(s.report.failure.is_some());
        assert!(
            [s.command.ax, s.command.ay, s.command.w_des]
                .iter()
                .all(|v| v.is_finite())
        );
        assert!(s.attitude.roll_rad.is_finite() && s.attitude.pitch_rad.is_finite());
        if j < n {
            assert_eq!(s.report.mode, UavMode::Fallback, "step {j}");
            assert_eq!(s.report.plan_index, Some(j));
            assert_eq!([s.command.ax, s.command.ay], plan.horizontal.inputs[j]);
            assert_eq!(s.command.w_des, plan.vertical.inputs[j]);
        } else {
            assert_eq!(s.report.mode, UavMode::Hover, "step {j}: plan exhausted");
            assert_eq!(s.command.w_des, 0.0);
        }
        assert!(
            uav.poll_transmit().is_none(),
            "nothing new is sent on a failed solve"
        );
    }
    assert_eq!(uav.failures(), (n + 2) as u64);
}

/// While solves fail, the previous plan is kept relative to the boat, not to the sea: a boat
/// reported 0.1 m west of where the plan expected it pulls the fallback's command west by the
/// inner loop's position gain times 0.1 m, and leaves north alone.
/// A planner that times out once told to: the fallback is what is under test.
#[derive(Debug)]
struct TimesOut {
    inner: Box<dyn DronePlanning>,
    now: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl TimesOut {
    fn error() -> PlanError {
        PlanError::Horizontal(rendezvous_core::qp::QpError::Failed {
            status: rendezvous_core::qp::SolveStatus::MaxTime,
            iterations: 0,
        })
    }

    fn failing(&self) -> bool {
        self.now.load(std::sync::atomic::Ordering::Relaxed)
    }
}

impl DronePlanning for TimesOut {
    fn plan(&mut self, input: &UavPlanInput) -> Result<UavPlan, PlanError> {
        if self.failing() {
            return Err(Self::error());
        }
        self.inner.plan(input)
    }
    fn plan_horizontal(
        &mut self,
        planar: &PlanarState,
        boat: &BoatKnowledge,
    ) -> Result<HorizontalPlan, PlanError> {
        if self.failing() {
            return Err(Self::error());
        }
        self.inner.plan_horizontal(planar, boat)
    }
    fn plan_vertical(
        &mut self,
        vertical: VerticalState,
        distances: &[f64],
        deck: Option<rendezvous_core::qp::vertical::DeckProfile>,
    ) -> Result<rendezvous_core::qp::vertical::VerticalSolution, PlanError> {
        if self.failing() {
            return Err(Self::error());
        }
        self.inner.plan_vertical(vertical, distances, deck)
    }
    fn pin_boat_input(&mut self, pin: Option<[f64; 2]>) {
        self.inner.pin_boat_input(pin);
    }
}

#[test]
fn a_failed_solve_keeps_the_previous_plan_relative_to_the_boat() {
    let c = config(Algorithm::Centralised);
    let p = params(&c);
    let ts = p.ts;
    let gain = p.cascading.uav_gains[0][0];
    let amax = p.uav.axes[0].amax;
    let boat = PlanarState::new(1.0, 0.5, 0.0, 0.0);
    let fly = |boat_then: PlanarState| {
        let timeout = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let now = timeout.clone();
        let mut uav = UavController::with_planner(params(&c), |planner| {
            Box::new(TimesOut {
                inner: Box::new(planner),
                now,
            })
        })
        .unwrap();
        uav.handle_peer(PeerMessage::UsvState {
            t_s: 0.0,
            state: boat,
            applied: [0.0, 0.0],
            following_t0_s: None,
        });
        assert_eq!(
            uav.step(0.0, &start_measurement()).report.mode,
            UavMode::Planned
        );
        timeout.store(true, std::sync::atomic::Ordering::Relaxed);
        uav.handle_peer(PeerMessage::UsvState {
            t_s: ts,
            state: boat_then,
            applied: [0.0, 0.0],
            following_t0_s: None,
        });
        let s = uav.step(ts, &start_measurement());
        assert_eq!(s.report.mode, UavMode::Fallback);
        s.command
    };
    let stayed = fly(boat);
    let moved = fly(PlanarState::new(0.9, 0.5, 0.0, 0.0));
    let expected = stayed.ax - gain * 0.1;
    assert!(
        gain > 0.0 && expected.abs() < amax,
        "not saturated: {expected}"
    );
    assert!(
        (moved.ax - expected).abs() < 1e-9 && (moved.ay - stayed.ay).abs() < 1e-9,
        "east {:.3} -> {:.3} (expected {expected:.3}), north {:.3} -> {:.3}",
        stayed.ax,
        moved.ax,
        stayed.ay,
        moved.ay
    );
}

#[test]
fn solver_iteration_limit_leads_to_hover_not_nan() {
    let mut c = config(Algorithm::Distributed);
    c.mpc.solver_max_iterations = 1;
    let mut uav = UavController::new(params(&c)).unwrap();
    uav.handle_peer(PeerMessage::Plan(TimedPlan::new(
        0.0,
        vec![PlanarState::new(30.0, 15.0, 0.0, 0.0)],
    )));
    let s = uav.step(0.0, &start_measurement());
    assert_eq!(s.report.mode, UavMode::Hover);
    assert!(
        s.report
            .failure
            .as_deref()
            .unwrap()
            .contains("MaxIterations"),
        "{:?}",
        s.report.failure
    );
    assert_eq!(uav.failures(), 1);
}

#[test]
fn centralised_boat_applies_the_input_planned_for_now() {
    let c = config(Algorithm::Centralised);
    let p = params(&c);
    let ts = p.ts;
    let hold = p.boat_input_hold_s;
    let mut usv = UsvController::new(p).unwrap();
    let here = PlanarState::default();
    let s = usv.step(0.0, &here);
    assert_eq!(s.report.mode, UsvMode::WaitingForPeer);
    assert_eq!(s.command, [0.0, 0.0]);
    // It always reports its state and the input it applied.
    assert!(matches!(
        usv.poll_transmit(),
        Some(PeerMessage::UsvState {
            applied: [0.0, 0.0],
            ..
        })
    ));

    let inputs: Vec<[f64; 2]> = (0..4).map(|i| [0.1 * i as f64, -0.1 * i as f64]).collect();
    usv.handle_peer(PeerMessage::UsvInputs {
        t0_s: 1.0,
        inputs: inputs.clone(),
    });
    // Received two steps late: the third input is the one for now.
    let s = usv.step(1.0 + 2.0 * ts, &here);
    assert_eq!(s.report.mode, UsvMode::Following);
    assert_eq!(s.command, inputs[2]);
    assert_eq!(s.report.peer_age_steps, Some(2));
    // Past the end: hold the last input for `hold`, then coast.
    let s = usv.step(1.0 + 4.0 * ts, &here);
    assert_eq!((s.report.mode, s.command), (UsvMode::Holding, inputs[3]));
    let s = usv.step(1.0 + 4.0 * ts + hold + 2.0 * ts, &here);
    assert_eq!((s.report.mode, s.command), (UsvMode::Idle, [0.0, 0.0]));
    // An older plan arriving late (reordered) does not replace the newer one.
    usv.handle_peer(PeerMessage::UsvInputs {
        t0_s: 0.5,
        inputs: vec![[9.0, 9.0]; 100],
    });
    let s = usv.step(1.0 + 3.0 * ts, &here);
    assert_eq!(s.command, inputs[3]);
}

#[test]
fn non_finite_or_empty_peer_data_is_ignored() {
    let c = config(Algorithm::Distributed);
    let mut uav = UavController::new(params(&c)).unwrap();
    uav.handle_peer(PeerMessage::Plan(TimedPlan::new(0.0, vec![])));
    uav.handle_peer(PeerMessage::Plan(TimedPlan::new(
        0.0,
        vec![PlanarState::new(f64::NAN, 0.0, 0.0, 0.0)],
    )));
    let s = uav.step(0.0, &start_measurement());
    assert_eq!(s.report.mode, UavMode::WaitingForPeer);

    let mut usv = UsvController::new(params(&c)).unwrap();
    usv.handle_peer(PeerMessage::Plan(TimedPlan::new(
        0.0,
        vec![PlanarState::new(0.0, f64::INFINITY, 0.0, 0.0)],
    )));
    let s = usv.step(0.0, &PlanarState::default());
    assert_eq!(s.report.mode, UsvMode::WaitingForPeer);
    // Before any drone plan the boat announces its state so the drone can start.
    match usv.poll_transmit() {
        Some(PeerMessage::Plan(p)) => assert_eq!(p.states.len(), 1),
        other => panic!("expected a one-state plan, got {other:?}"),
    }
}

#[test]
fn distributed_drone_uses_the_boat_plan_shifted_by_its_age() {
    let c = config(Algorithm::Distributed);
    let p = params(&c);
    let ts = p.ts;
    let mut uav = UavController::new(p).unwrap();
    // A boat plan moving east at 1 m/s, computed 4 steps ago.
    let states: Vec<PlanarState> = (0..100)
        .map(|i| PlanarState::new(10.0 + i as f64 * ts, 0.0, 1.0, 0.0))
        .collect();
    uav.handle_peer(PeerMessage::Plan(TimedPlan::new(2.0, states)));
    let s = uav.step(2.0 + 4.0 * ts, &start_measurement());
    assert_eq!(s.report.mode, UavMode::Planned);
    assert_eq!(s.report.peer_age_steps, Some(4));
    let plan = uav.plan().unwrap().clone();
    assert!(
        (plan.boat[0].px - (10.0 + 4.0 * ts)).abs() < 1e-12,
        "window starts at index l"
    );
    match uav.poll_transmit() {
        Some(PeerMessage::Plan(sent)) => {
            assert_eq!(sent.t0_s, 2.0 + 4.0 * ts);
            assert_eq!(sent.states.len(), plan.horizontal.states.len());
        }
        other => panic!("expected the drone's plan, got {other:?}"),
    }
}

#[test]
fn cascading_solves_off_the_loop_every_c_steps() {
    let c = config(Algorithm::Cascading);
    let p = params(&c);
    let (ts, period) = (p.ts, p.cascading.c);
    let mut uav = UavController::new(p).unwrap();
    uav.handle_peer(PeerMessage::Plan(TimedPlan::new(
        0.0,
        vec![PlanarState::new(30.0, 15.0, 0.0, 0.0)],
    )));
    let m = start_measurement();
    let s = uav.step(0.0, &m);
    assert_eq!(s.report.mode, UavMode::Hover, "no plan yet");
    let job = uav.poll_job().expect("first outer solve");
    assert!(
        job.blocking,
        "the first solve blocks: there is nothing to track yet"
    );
    uav.handle_job_result(job.run());
    assert!(
        matches!(uav.poll_transmit(), Some(PeerMessage::Plan(_))),
        "a new plan is sent when ready"
    );
    let mut jobs_at = vec![];
    let mut plan_start = 0;
    let mut switch_at = None;
    for k in 1..=3 * period {
        if switch_at == Some(k) {
            plan_start = k;
        }
        let s = uav.step(k as f64 * ts, &m);
        assert_eq!(s.report.mode, UavMode::Tracking);
        // Indexed from the start of the plan being tracked: a plan solved at step k takes
        // over c steps later, from the state predicted then, and is stamped so.
        assert_eq!(s.report.plan_index, Some(k - plan_start), "step {k}");
        if let Some(job) = uav.poll_job() {
            assert!(!job.blocking);
            assert!((job.input.t0_s - (k + period) as f64 * ts).abs() < 1e-9);
            jobs_at.push(k);
            switch_at = Some(k + period);
            uav.handle_job_result(job.run());
        }
    }
    assert_eq!(jobs_at, vec![period, 2 * period, 3 * period]);
}

/// The boat's first cascading plan is stamped with its solve's start; no one-point
/// announcement may be as new, or the drone (strictly newer plans only) drops the real one —
/// whether the solve comes back in the same step (inline) or steps later (a worker thread).
#[test]
fn the_boats_first_cascading_plan_is_newer_than_its_announcements() {
    let c = config(Algorithm::Cascading);
    for delivered_after in [0, 3] {
        let p = params(&c);
        let ts = p.ts;
        let mut usv = UsvController::new(p.clone()).unwrap();
        let drone_plan = TimedPlan::new(0.0, vec![PlanarState::new(0.0, 0.0, 0.0, 0.0)]);
        usv.handle_peer(PeerMessage::Plan(drone_plan));
        let own = PlanarState::new(30.0, 15.0, 0.0, 0.0);
        let mut pending = None;
        let mut plans = Vec::new();
        for k in 0..10 {
            let t = k as f64 * ts;
            let _ = usv.step(t, &own);
            if let Some(job) = usv.poll_job() {
                pending = Some((k + delivered_after, job));
            }
            if pending.as_ref().is_some_and(|(at, _)| *at == k) {
                let (_, job) = pending.take().unwrap();
                usv.handle_job_result(job.run());
            }
            while let Some(msg) = usv.poll_transmit() {
                if let PeerMessage::Plan(p) = &msg {
                    plans.push((p.t0_s, p.states.len()));
                }
            }
        }
        // Plans are sent again every step: stamps never go back, and every one-point
        // announcement is strictly older than the first real plan.
        let t0s: Vec<f64> = plans.iter().map(|(t, _)| *t).collect();
        assert!(
            t0s.windows(2).all(|w| w[1] >= w[0]),
            "delivered after {delivered_after}: plan stamps {plans:?}"
        );
        let first_real = plans.iter().find(|(_, n)| *n > 1).map(|(t, _)| *t);
        assert!(
            plans
                .iter()
                .filter(|(_, n)| *n == 1)
                .all(|(t, _)| first_real.is_some_and(|r| *t < r)),
            "delivered after {delivered_after}: plan stamps {plans:?}"
        );
        assert!(plans.iter().any(|(_, n)| *n > 1), "no real plan: {plans:?}");
    }
}

#[test]
fn cascading_inner_law_tracks_with_and_without_feedforward() {
    for feedforward in [true, false] {
        let mut c = config(Algorithm::Cascading);
        c.cascading.feedforward = feedforward;
        let p = params(&c);
        let mut uav = UavController::new(p.clone()).unwrap();
        uav.handle_peer(PeerMessage::Plan(TimedPlan::new(
            0.0,
            vec![PlanarState::new(30.0, 15.0, 0.0, 0.0)],
        )));
        let m = start_measurement();
        let _ = uav.step(0.0, &m);
        let job = uav.poll_job().unwrap();
        uav.handle_job_result(job.run());
        let plan = uav.plan().unwrap().clone();
        // Exactly on the plan at step 1: the law returns the feedforward (or nothing).
        let on_plan = UavMeasurement {
            planar: plan.horizontal.states[1],
            vertical: plan.vertical.states[1],
            heading_enu_rad: 0.0,
        };
        let s = uav.step(p.ts, &on_plan);
        let expect = if feedforward {
            plan.horizontal.inputs[1]
        } else {
            [0.0, 0.0]
        };
        assert!((s.command.ax - expect[0]).abs() < 1e-9 && (s.command.ay - expect[1]).abs() < 1e-9);
        // Behind the plan (west of it): the feedback pushes east.
        let mut behind = on_plan;
        behind.planar.px -= 1.0;
        let s2 = uav.step(2.0 * p.ts, &behind);
        let ff2 = if feedforward {
            plan.horizontal.inputs[2][0]
        } else {
            0.0
        };
        assert!(s2.command.ax > ff2.min(p.uav.axes[0].amax - 1e-9) - 1e-9);
    }
}

#[test]
fn lost_boat_link_stops_the_descent_and_climbs_to_the_safe_height() {
    let c = config(Algorithm::Distributed);
    let p = params(&c);
    let (ts, hs, lost_after) = (p.ts, p.geometry.hs, p.peer_lost_after_s);
    let mut uav = UavController::new(p).unwrap();
    let boat = |t0: f64| {
        PeerMessage::Plan(TimedPlan::new(
            t0,
            vec![PlanarState::new(0.5, 0.0, 0.0, 0.0)],
        ))
    };
    uav.handle_peer(boat(0.0));
    // Low over the boat with a fresh plan: the MPC descends.
    let low = UavMeasurement {
        planar: PlanarState::default(),
        vertical: VerticalState { h: 3.0, w: 0.0 },
        heading_enu_rad: 0.0,
    };
    let s = uav.step(0.0, &low);
    assert!(!s.report.peer_lost);
    assert!(
        s.command.w_des < 0.0,
        "descending over the deck: {}",
        s.command.w_des
    );
    // Just inside the limit nothing changes; past it the drone climbs back toward hs.
    let t_ok = (lost_after / ts).floor() * ts;
    assert!(!uav.step(t_ok, &low).report.peer_lost);
    let s = uav.step(lost_after + 2.0 * ts, &low);
    assert!(s.report.peer_lost);
    assert!(s.command.w_des > 0.0, "climbs: {}", s.command.w_des);
    let high = UavMeasurement {
        vertical: VerticalState {
            h: hs + 1.0,
            w: 0.0,
        },
        ..low
    };
    let s = uav.step(lost_after + 3.0 * ts, &high);
    assert!(
        s.report.peer_lost && s.command.w_des == 0.0,
        "holds above hs, never descends"
    );
    // Horizontal control continues on the extrapolated plan.
    assert!(
        s.command.ax.is_finite() && matches!(s.report.mode, UavMode::Planned | UavMode::Tracking),
        "{:?}",
        s.report.mode
    );
    // The link returns: back to normal.
    let t = lost_after + 4.0 * ts;
    uav.handle_peer(boat(t));
    assert!(!uav.step(t, &low).report.peer_lost);
}

/// Issue 14 §3: centralised, the drone's plan gives the boat, at its first stage, the input the
/// boat really applies then — its previous plan's, since the new plan reaches the boat a step
/// later — instead of a free one the boat never applies.
#[test]
fn the_centralised_plan_pins_the_boat_input_already_being_applied() {
    let c = config(Algorithm::Centralised);
    let p = params(&c);
    let ts = p.ts;
    let mut uav = UavController::new(p.clone()).unwrap();
    let mut usv = UsvController::new(p).unwrap();
    // Near enough that no input saturates (far apart both plans push the box's corner).
    let boat = PlanarState::new(1.5, 0.8, 0.3, -0.2);
    let m = start_measurement();
    let mut to_boat: Vec<PeerMessage> = Vec::new();
    let mut checked = 0;
    for k in 0..6 {
        let now = k as f64 * ts;
        for msg in to_boat.drain(..) {
            usv.handle_peer(msg);
        }
        let applied = usv.step(now, &boat).command;
        while let Some(msg) = usv.poll_transmit() {
            uav.handle_peer(msg);
        }
        let _ = uav.step(now, &m);
        while let Some(msg) = uav.poll_transmit() {
            to_boat.push(msg);
        }
        if k >= 2 {
            let planned = uav.plan().unwrap().boat_inputs.as_ref().unwrap()[0];
            for a in 0..2 {
                assert!(
                    (planned[a] - applied[a]).abs() < 1e-3,
                    "step {k} axis {a}: planned {} applied {}",
                    planned[a],
                    applied[a]
                );
            }
            checked += 1;
        }
    }
    assert_eq!(checked, 4);
}
