//! Inner state feedback of the cascading algorithm: pole placement on 2-state subsystems.
//!
//! For `x[k+1] = A x + B u` with one input, Ackermann's formula gives the row K that puts
//! the eigenvalues of `A − B·K` at the requested (real) poles. The cascading inner law
//! applies `u = u_ff + K (x_plan − x)`.

use nalgebra::{Matrix2, RowVector2};
use thiserror::Error;

use crate::model::AxisModel;

/// Why no gain could be placed.
#[derive(Debug, Error, PartialEq)]
pub enum FeedbackError {
    /// `[B, AB]` is singular: the input cannot move every state.
    #[error("subsystem is not controllable (det [B AB] = {0:.3e})")]
    Uncontrollable(f64),
}

/// The gain K placing the eigenvalues of `A − B·K` at `poles`.
pub fn place_poles(model: &AxisModel, poles: [f64; 2]) -> Result<RowVector2<f64>, FeedbackError> {
    let a = model.a;
    let b = model.b;
    let ab = a * b;
    let ctrb = Matrix2::new(b[0], ab[0], b[1], ab[1]);
    let det = ctrb.determinant();
    let scale = ctrb.amax().powi(2).max(f64::MIN_POSITIVE);
    if det.abs() <= 1e-12 * scale {
        return Err(FeedbackError::Uncontrollable(det));
    }
    // Invariant: det checked non-zero just above.
    let inv = ctrb
        .try_inverse()
        .ok_or(FeedbackError::Uncontrollable(det))?;
    let [p1, p2] = poles;
    let phi = a * a - a * (p1 + p2) + Matrix2::identity() * (p1 * p2);
    Ok(RowVector2::new(0.0, 1.0) * inv * phi)
}

/// Eigenvalues of `A − B·K`, as (re, im) pairs, for checks and logs.
pub fn closed_loop_poles(model: &AxisModel, k: &RowVector2<f64>) -> [(f64, f64); 2] {
    let m = model.a - model.b * k;
    let tr = m.trace();
    let det = m.determinant();
    let disc = tr * tr / 4.0 - det;
    if disc >= 0.0 {
        let r = disc.sqrt();
        [(tr / 2.0 + r, 0.0), (tr / 2.0 - r, 0.0)]
    } else {
        let r = (-disc).sqrt();
        [(tr / 2.0, r), (tr / 2.0, -r)]
    }
}
