//! The bias of a reported rate against a measured level ([`BiasObserver`]): a second-order
//! observer per axis that takes the reported rate (a velocity, a climb rate) as its input and
//! the measured level (a position, a range) as its measurement. It predicts the level from the
//! rate less the estimated bias and corrects both from the level's innovation, with error
//! dynamics s² + 2ωs + ω² (critically damped). Where rate and level agree the bias stays near
//! zero and the rate passes unchanged; where they disagree for longer than about 2/ω the rate
//! is flown as the level shows. Used for the autopilot's horizontal velocity against its
//! position (`mission::velocity`) and its climb rate against a downward rangefinder
//! (`rangefinder`).

/// The observer's bandwidth and the largest bias it removes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BiasObserver {
    /// ω [rad/s].
    pub omega_rad_s: f64,
    /// The bias is kept within ±this [the rate's unit].
    pub limit: f64,
}

impl BiasObserver {
    /// One sample, `dt` after the last: from the level `predicted` then, the rate reported
    /// then and now (`rates`; over the interval the mean of its ends) and the `bias`, the
    /// level predicted now corrected by the `measured` level's innovation, and the bias
    /// updated.
    pub fn step(
        &self,
        predicted: f64,
        rates: (f64, f64),
        bias: f64,
        measured: f64,
        dt: f64,
    ) -> (f64, f64) {
        let w = self.omega_rad_s;
        let mut next = predicted + (0.5 * (rates.0 + rates.1) - bias) * dt;
        let innovation = measured - next;
        next += 2.0 * w * dt * innovation;
        let bias = (bias - w * w * dt * innovation).clamp(-self.limit, self.limit);
        (next, bias)
    }
}
