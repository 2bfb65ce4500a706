//! How much of the drone's climb rate its model does not explain ([`ClimbDisturbance`]):
//! the measure by which a landing in gusts waits over the deck for a lull.
//!
//! The touchdown is open loop in effect: from the landed height (0.1 m) at half the
//! touchdown limit the deck is 0.67 s away, less than the autopilot's climb delay and time
//! constant (ArduCopter: 0.36 s and 0.91 s), so nothing the daemon commands on the way down
//! changes the contact speed. What decides it is what the air does to the climb rate in
//! those 0.67 s. On the real ArduCopter in 8 m/s of wind with 4 m/s of turbulence
//! (`bench faults --ardupilot`, row `gusts-8mps`) the climb rate swung ±0.2 m/s about the
//! −0.15 m/s commanded, and two of three landings met the deck at −0.31 and −0.39 m/s.
//!
//! The measure: every control step, the climb rate predicted [`HORIZON_S`] ago by the
//! vertical model from the rate measured then and the climb commands sent since (through the
//! climb delay, as the Smith predictor has them), against the rate measured now. Its
//! downward part (a drone pushed down faster than commanded; a gust that holds it up harms
//! nothing) is taken as an RMS over the last [`WINDOW_S`]. The model's own mismatch enters
//! too, and sets the floor: on calm real flights the measure stayed at or under 0.07 m/s
//! (ArduCopter, 9 landings; PX4 SIH, 6: 0.00–0.02, its drone descends slower than its model),
//! in the gusts a median of 0.137 m/s over the last 2.5 m (tenth percentile 0.086), peaking
//! at 0.23–0.32 (`docs/reliability.md`).

use std::collections::VecDeque;

use crate::model::AxisModel;

/// How far ahead the climb rate is predicted [s]: the time the touchdown takes (landed height
/// 0.1 m at 0.15 m/s).
pub const HORIZON_S: f64 = 0.7;
/// The window of the RMS [s].
pub const WINDOW_S: f64 = 2.0;
/// Steps further apart than this [s] start the measure afresh (a telemetry hold sent
/// commands the history does not have). A late control tick does not: on a loaded machine
/// real-time ticks come up to tens of milliseconds late.
const GAP_S: f64 = 0.25;

/// The unexplained climb rate's measure, fed one control step at a time.
#[derive(Clone, Debug, Default)]
pub struct ClimbDisturbance {
    /// The measured climb rate and the climb command sent, per step, oldest first.
    history: VecDeque<(f64, f64)>,
    /// The downward prediction errors' squares over the window, oldest first.
    errors: VecDeque<f64>,
    /// When the last step came [s].
    last_s: Option<f64>,
    /// The window's length [steps].
    window: usize,
}

impl ClimbDisturbance {
    /// One control step at `now_s` with period `ts`: the climb rate measured `w` and the
    /// climb command sent `w_sent` [m/s], through the vertical `model` and the climb delay
    /// [steps]. A gap of more than [`GAP_S`] (no measurement, a telemetry hold), a clock that
    /// goes back or a value that is not finite starts the history afresh.
    pub fn on_step(
        &mut self,
        now_s: f64,
        ts: f64,
        w: f64,
        w_sent: f64,
        model: &AxisModel,
        delay_steps: usize,
    ) {
        let missed = self
            .last_s
            .is_some_and(|last| now_s - last > GAP_S || now_s < last);
        let finite = w.is_finite() && w_sent.is_finite();
        if missed || !finite {
            self.history.clear();
            self.errors.clear();
        }
        self.last_s = Some(now_s);
        if !finite {
            return;
        }
        let horizon = (HORIZON_S / ts).round() as usize;
        self.history.push_back((w, w_sent));
        while self.history.len() > horizon + delay_steps + 1 {
            self.history.pop_front();
        }
        let n = self.history.len();
        if n < horizon + delay_steps + 1 {
            return;
        }
        // From the rate `horizon` steps ago, each step's acting command is the one sent
        // `delay_steps` before it.
        let from = n - 1 - horizon;
        let mut x = [0.0, self.history[from].0];
        for j in from..n - 1 {
            x = model.step(x, self.history[j - delay_steps].1);
        }
        let downward = (w - x[1]).min(0.0);
        self.errors.push_back(downward * downward);
        self.window = (WINDOW_S / ts).round() as usize;
        while self.errors.len() > self.window {
            self.errors.pop_front();
        }
    }

    /// The RMS [m/s] of the climb rate's downward prediction error over the window, once the
    /// window is full.
    pub fn downward_rms_mps(&self) -> Option<f64> {
        if self.window == 0 || self.errors.len() < self.window {
            return None;
        }
        Some((self.errors.iter().sum::<f64>() / self.window as f64).sqrt())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TS: f64 = 0.05;
    const TAU: f64 = 0.91;
    const DELAY: usize = 7;

    fn model() -> AxisModel {
        AxisModel::damped(1.0 / TAU, 1.0 / TAU, TS)
    }

    /// Flies `steps` of a plant that is the model, through the delay, with `command(k)` and
    /// an added climb rate `air(k)` [m/s]; the measure after each step.
    fn fly(
        d: &mut ClimbDisturbance,
        steps: usize,
        command: impl Fn(usize) -> f64,
        air: impl Fn(usize) -> f64,
    ) -> Vec<Option<f64>> {
        let m = model();
        let mut x = [3.0, 0.0];
        let mut sent = vec![0.0; DELAY];
        let mut out = Vec::new();
        for k in 0..steps {
            let c = command(k);
            d.on_step(k as f64 * TS, TS, x[1] + air(k), c, &m, DELAY);
            out.push(d.downward_rms_mps());
            sent.push(c);
            x = m.step(x, sent[sent.len() - 1 - DELAY]);
        }
        out
    }

    #[test]
    fn what_the_model_explains_is_not_counted() {
        let mut d = ClimbDisturbance::default();
        // A descent whose commands swing between -1 and +0.5 m/s: all of it the model's.
        let out = fly(
            &mut d,
            400,
            |k| if (k / 20) % 2 == 0 { -1.0 } else { 0.5 },
            |_| 0.0,
        );
        // Nothing before the window is full (0.7 s + the delay, then 2 s).
        assert!(out[..(14 + DELAY + 39)].iter().all(Option::is_none));
        let last = out.last().unwrap().unwrap();
        assert!(last < 1e-9, "{last}");
    }

    #[test]
    fn air_that_pushes_down_is_measured_and_air_that_holds_up_is_not() {
        // Turbulence of 0.2 m/s amplitude at 1 Hz on the climb rate, a steady descent.
        let gust = |k: usize| 0.2 * (2.0 * std::f64::consts::PI * k as f64 * TS).sin();
        let mut d = ClimbDisturbance::default();
        let out = fly(&mut d, 400, |_| -0.15, gust);
        let rms = out.last().unwrap().unwrap();
        // Over the wait's limit (`mission::lull::LIMIT_MPS`, 0.12 m/s).
        assert!(rms > 0.12, "{rms}");
        // An updraught that builds and stays: nothing counted.
        let mut d = ClimbDisturbance::default();
        let out = fly(
            &mut d,
            400,
            |_| -0.15,
            |k| 0.3 * (k as f64 / 100.0).min(1.0),
        );
        let up = out.last().unwrap().unwrap();
        assert!(up < 1e-3, "{up}");
    }

    #[test]
    fn a_missed_step_starts_the_measure_afresh() {
        let mut d = ClimbDisturbance::default();
        let gust = |k: usize| 0.3 * (k as f64 * 0.7).sin();
        fly(&mut d, 200, |_| -0.15, gust);
        assert!(d.downward_rms_mps().is_some());
        // A step 0.1 s late is a late tick, not a gap.
        d.on_step(200.0 * TS + 0.1, TS, -0.15, -0.15, &model(), DELAY);
        assert!(d.downward_rms_mps().is_some());
        // One 0.3 s late: the window is empty again.
        d.on_step(200.0 * TS + 0.4, TS, -0.15, -0.15, &model(), DELAY);
        assert_eq!(d.downward_rms_mps(), None);
        // A clock that goes back (the flight below starts at 0 s), and a NaN measurement.
        fly(&mut d, 100, |_| -0.15, gust);
        assert!(d.downward_rms_mps().is_some());
        d.on_step(100.0 * TS, TS, f64::NAN, -0.15, &model(), DELAY);
        assert_eq!(d.downward_rms_mps(), None);
    }
}
