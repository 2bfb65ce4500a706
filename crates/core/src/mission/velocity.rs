//! Whether the autopilot's horizontal velocity agrees with its own position, and the
//! velocity corrected where it does not ([`VelocityBias`]).
//!
//! The controller flies on LOCAL_POSITION_NED: a position and a velocity, both the
//! autopilot's estimate. They should agree (the position is the velocity's integral), and on
//! ArduCopter they do. On PX4 with SIH they did not: low over the deck, the reported velocity
//! ran up to 0.8 m/s ahead of what the position (and the simulator's truth) did, for
//! seconds (`docs/reliability.md`, the PX4 Monte Carlo). The MPC, told it was closing on
//! the deck faster than it was, braked, and fell 0.6 m behind a deck moving at 0.2 m/s by
//! its own estimate; at the contact it was 1.1–1.4 m from the centre by the truth.
//!
//! The mend is a second-order observer per horizontal axis with the reported velocity as
//! its input and the reported position as its measurement: it predicts the position from
//! the velocity less the estimated bias and corrects both from the position's innovation
//! (error dynamics s² + 2ωs + ω², critically damped). Where the two agree, the bias stays
//! near zero and the velocity is passed on as reported, with no lag added (a change of the
//! reported velocity passes straight through); where they disagree for longer than about
//! 2/ω the velocity is flown as the position says.
//!
//! The observer runs on the autopilot's own sample times (`time_boot_ms`), so the
//! arrival jitter of a UDP link does not enter it; a gap, a clock that goes back (a reboot)
//! or a position reset (the telemetry gate's `Reset`) starts the position afresh and keeps
//! the bias.

use tracing::info;

use crate::observer::BiasObserver;

/// The observer's bandwidth ω [rad/s]: the bias is followed within about 2/ω = 2 s.
const OMEGA_RAD_S: f64 = 1.0;
/// The largest bias removed per axis [m/s]: beyond it the velocity is suspect anyway, and
/// a cap keeps a wrong correction bounded.
pub const BIAS_LIMIT_MPS: f64 = 1.0;
/// Samples further apart than this [s] (by the autopilot's clock) start the observer's
/// position afresh.
const GAP_S: f64 = 0.5;
/// The observer per axis (`crate::observer`).
const OBSERVER: BiasObserver = BiasObserver {
    omega_rad_s: OMEGA_RAD_S,
    limit: BIAS_LIMIT_MPS,
};
/// A bias of this size [m/s] is told once in the log.
const TELL_MPS: f64 = 0.2;

/// The observer of the reported velocity's bias against the reported position (ENU,
/// horizontal).
#[derive(Clone, Debug, Default)]
pub struct VelocityBias {
    /// The last sample: the autopilot's time [ms], the predicted position, the reported
    /// velocity.
    last: Option<(u32, [f64; 2], [f64; 2])>,
    bias: [f64; 2],
    /// The largest bias magnitude estimated [m/s].
    pub worst_mps: f64,
    told: bool,
}

impl VelocityBias {
    /// Takes a new sample (`time_boot_ms`, position and reported velocity [m, m/s]); a
    /// sample with the same time as the last one (the same LOCAL_POSITION_NED, read again)
    /// changes nothing.
    pub fn on_sample(&mut self, time_boot_ms: u32, p: [f64; 2], v: [f64; 2]) {
        let Some((at, predicted, v_last)) = self.last else {
            self.last = Some((time_boot_ms, p, v));
            return;
        };
        if time_boot_ms == at {
            return;
        }
        let dt = f64::from(time_boot_ms.wrapping_sub(at)) * 1e-3;
        if time_boot_ms < at || dt > GAP_S {
            self.last = Some((time_boot_ms, p, v));
            return;
        }
        let mut next = predicted;
        for i in 0..2 {
            (next[i], self.bias[i]) =
                OBSERVER.step(predicted[i], (v_last[i], v[i]), self.bias[i], p[i], dt);
        }
        self.last = Some((time_boot_ms, next, v));
        let size = self.bias[0].hypot(self.bias[1]);
        self.worst_mps = self.worst_mps.max(size);
        if size >= TELL_MPS && !self.told {
            self.told = true;
            info!(
                bias_east_mps = self.bias[0],
                bias_north_mps = self.bias[1],
                "the autopilot's velocity disagrees with its position: flying the velocity the position shows"
            );
        }
    }

    /// The position jumped and the gate took it as the estimator's reset: the observer
    /// starts its position afresh there (the bias is the velocity's, and stays).
    pub fn reset_position(&mut self, time_boot_ms: u32, p: [f64; 2], v: [f64; 2]) {
        self.last = Some((time_boot_ms, p, v));
    }

    /// The estimated bias [m/s] (ENU east, north).
    pub fn bias(&self) -> [f64; 2] {
        self.bias
    }

    /// `v` with the estimated bias removed.
    pub fn corrected(&self, v: [f64; 2]) -> [f64; 2] {
        [v[0] - self.bias[0], v[1] - self.bias[1]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Flies `for_s` at 50 Hz: the true velocity `v_true`, reported with `bias` added.
    fn fly(
        o: &mut VelocityBias,
        from_ms: u32,
        for_s: f64,
        p0: [f64; 2],
        v_true: [f64; 2],
        bias: [f64; 2],
    ) -> (u32, [f64; 2]) {
        let steps = (for_s * 50.0) as u32;
        let mut p = p0;
        let mut t = from_ms;
        for _ in 0..steps {
            t += 20;
            p = [p[0] + v_true[0] * 0.02, p[1] + v_true[1] * 0.02];
            o.on_sample(t, p, [v_true[0] + bias[0], v_true[1] + bias[1]]);
        }
        (t, p)
    }

    #[test]
    fn a_consistent_velocity_passes_through_unchanged() {
        let mut o = VelocityBias::default();
        // Accelerating and turning: the velocity changes every sample, and agrees.
        let mut p = [0.0, 0.0];
        for k in 1..=500u32 {
            let s = f64::from(k) * 0.02;
            let v = [2.0 * (0.5 * s).sin(), 1.0 + 0.3 * s];
            p = [p[0] + v[0] * 0.02, p[1] + v[1] * 0.02];
            o.on_sample(k * 20, p, v);
        }
        let b = o.bias();
        assert!(b[0].abs() < 0.03 && b[1].abs() < 0.03, "{b:?}");
        assert!(o.worst_mps < 0.05, "{}", o.worst_mps);
    }

    #[test]
    fn a_biased_velocity_is_corrected_to_what_the_position_does() {
        let mut o = VelocityBias::default();
        // The deck's 0.2 m/s, reported 0.6 m/s faster east (PX4 SIH low over the deck).
        let (_, _) = fly(&mut o, 0, 6.0, [5.0, -3.0], [0.2, 0.0], [0.6, -0.1]);
        let v = o.corrected([0.8, -0.1]);
        assert!((v[0] - 0.2).abs() < 0.05 && v[1].abs() < 0.05, "{v:?}");
        // And the bias is bounded.
        let mut wild = VelocityBias::default();
        fly(&mut wild, 0, 10.0, [0.0, 0.0], [0.0, 0.0], [5.0, 0.0]);
        assert!((wild.bias()[0] - BIAS_LIMIT_MPS).abs() < 1e-9);
    }

    #[test]
    fn a_gap_or_a_reset_starts_the_position_afresh_and_keeps_the_bias() {
        let mut o = VelocityBias::default();
        let (t, _) = fly(&mut o, 0, 6.0, [0.0, 0.0], [0.0, 0.0], [0.5, 0.0]);
        let before = o.bias();
        // A position 3 m on after a 2 s gap: no bias from the jump.
        o.on_sample(t + 2000, [3.0, 0.0], [0.5, 0.0]);
        fly(&mut o, t + 2000, 0.5, [3.0, 0.0], [0.0, 0.0], [0.5, 0.0]);
        assert!(
            (o.bias()[0] - before[0]).abs() < 0.05,
            "{:?} {before:?}",
            o.bias()
        );
        // The same after a reset the gate accepted, and after a clock that went back.
        o.reset_position(t + 3000, [-4.0, 1.0], [0.5, 0.0]);
        fly(&mut o, t + 3000, 0.5, [-4.0, 1.0], [0.0, 0.0], [0.5, 0.0]);
        o.on_sample(100, [9.0, 9.0], [0.5, 0.0]);
        fly(&mut o, 100, 0.5, [9.0, 9.0], [0.0, 0.0], [0.5, 0.0]);
        assert!(
            (o.bias()[0] - before[0]).abs() < 0.05,
            "{:?} {before:?}",
            o.bias()
        );
        // The same sample read twice is taken once.
        let b = o.bias();
        o.on_sample(100 + 500, [9.0, 9.0], [0.5, 0.0]);
        o.on_sample(100 + 500, [9.0, 9.0], [0.5, 0.0]);
        assert_eq!(o.last.map(|l| l.0), Some(600));
        assert!((o.bias()[0] - b[0]).abs() < 0.01);
    }
}
