//! Vehicle models of SPEC §2 and their exact zero-order-hold discretisation.
//!
//! The MPC only ever sees the per-axis 2-state models built here ([`AxisModel`]): each
//! horizontal axis of the drone, the drone's vertical motion, and each axis of the boat.
//! Nothing here is hard-coded for 20 Hz; every matrix is computed from the configuration.

use nalgebra::{DMatrix, Matrix2, Matrix4, Matrix4x2, Vector2};

use crate::config::Config;

/// A discrete single-input, two-state model `x[k+1] = a x[k] + b u[k]` on `[position, velocity]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisModel {
    pub a: Matrix2<f64>,
    pub b: Vector2<f64>,
}

impl AxisModel {
    /// ZOH discretisation of `p' = v, v' = -damping·v + gain·u` over `ts`.
    pub fn damped(damping_per_s: f64, gain: f64, ts: f64) -> Self {
        let a = Matrix2::new(0.0, 1.0, 0.0, -damping_per_s);
        let b = Vector2::new(0.0, gain);
        let (ad, bd) = zoh(
            &DMatrix::from_column_slice(2, 2, a.as_slice()),
            &DMatrix::from_column_slice(2, 1, b.as_slice()),
            ts,
        );
        Self {
            a: Matrix2::from_column_slice(ad.as_slice()),
            b: Vector2::from_column_slice(bd.as_slice()),
        }
    }

    /// One step of the model.
    pub fn step(&self, x: [f64; 2], u: f64) -> [f64; 2] {
        let next = self.a * Vector2::new(x[0], x[1]) + self.b * u;
        [next[0], next[1]]
    }
}

/// Exact ZOH: `[Ad Bd; 0 I] = expm([A B; 0 0]·ts)` (SPEC §2.4).
pub fn zoh(a: &DMatrix<f64>, b: &DMatrix<f64>, ts: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = a.nrows();
    let m = b.ncols();
    let mut aug = DMatrix::<f64>::zeros(n + m, n + m);
    aug.view_mut((0, 0), (n, n)).copy_from(&(a * ts));
    aug.view_mut((0, n), (n, m)).copy_from(&(b * ts));
    let e = aug.exp();
    (
        e.view((0, 0), (n, n)).into_owned(),
        e.view((0, n), (n, m)).into_owned(),
    )
}

/// All discrete models the controllers use, for one sampling time.
#[derive(Clone, Debug, PartialEq)]
pub struct Models {
    /// Sampling time [s].
    pub ts: f64,
    /// Drone, east axis: `[px, u]`, input ax.
    pub uav_x: AxisModel,
    /// Drone, north axis: `[py, v]`, input ay.
    pub uav_y: AxisModel,
    /// Drone, vertical: `[h, w]`, input w_des.
    pub uav_v: AxisModel,
    /// Boat, either axis: `[p, v]`, input a.
    pub usv: AxisModel,
}

impl Models {
    /// Discretises the models of SPEC §2.2–2.3 at the configured sampling time.
    pub fn new(config: &Config) -> Self {
        let ts = config.ts();
        let u = &config.uav;
        Self {
            ts,
            uav_x: AxisModel::damped(u.kdx_per_s, 1.0, ts),
            uav_y: AxisModel::damped(u.kdy_per_s, 1.0, ts),
            uav_v: AxisModel::damped(u.kdz_per_s + 1.0 / u.tau_w_s, u.kw / u.tau_w_s, ts),
            usv: AxisModel::damped(config.usv.kdb_per_s, 1.0, ts),
        }
    }

    /// The drone's horizontal model in the thesis's 4-state order `[px, py, u, v]`,
    /// input `[ax, ay]`, assembled from the two axes.
    pub fn uav_horizontal(&self) -> (Matrix4<f64>, Matrix4x2<f64>) {
        interleave(&self.uav_x, &self.uav_y)
    }

    /// The boat's model in the order `[pxb, pyb, ub, vb]`, input `[axb, ayb]`.
    pub fn usv_horizontal(&self) -> (Matrix4<f64>, Matrix4x2<f64>) {
        interleave(&self.usv, &self.usv)
    }
}

fn interleave(x: &AxisModel, y: &AxisModel) -> (Matrix4<f64>, Matrix4x2<f64>) {
    let mut a = Matrix4::zeros();
    let mut b = Matrix4x2::zeros();
    for (axis, m) in [(0usize, x), (1usize, y)] {
        let idx = [axis, axis + 2];
        for (r, &i) in idx.iter().enumerate() {
            for (c, &j) in idx.iter().enumerate() {
                a[(i, j)] = m.a[(r, c)];
            }
            b[(i, axis)] = m.b[r];
        }
    }
    (a, b)
}

/// Horizontal acceleration of the nonlinear drone model (SPEC §2.1) in ENU, from the
/// thesis's angles (φ tilts toward -y and θ toward +x at ψ = 0), yaw ψ from east, and the
/// specific thrust `t` [m/s²]. Used to check the command-angle conversion, not by the MPC.
pub fn nonlinear_horizontal_acceleration(phi: f64, theta: f64, psi: f64, t: f64) -> [f64; 2] {
    let ax = (psi.cos() * theta.tan() + psi.sin() * phi.tan() / theta.cos()) * t;
    let ay = (psi.sin() * theta.tan() - psi.cos() * phi.tan() / theta.cos()) * t;
    [ax, ay]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zoh_of_double_integrator_is_exact() {
        let m = AxisModel::damped(0.0, 1.0, 0.1);
        assert!((m.a[(0, 1)] - 0.1).abs() < 1e-15);
        assert!((m.b[0] - 0.005).abs() < 1e-15);
        assert!((m.b[1] - 0.1).abs() < 1e-15);
    }
}
