//! Discretisation: exact ZOH against the thesis author's published 20 Hz matrices, against
//! closed forms at other sampling times, and against a fine numerical integration.
#![allow(clippy::needless_range_loop)]

use rendezvous_core::config::Config;
use rendezvous_core::model::{AxisModel, Models};

fn assert_close(a: f64, b: f64, tol: f64, what: &str) {
    assert!((a - b).abs() <= tol, "{what}: {a} vs {b} (tol {tol})");
}

#[test]
fn matches_the_authors_published_20hz_matrices() {
    let m = Models::new(&Config::default());
    let (a, b) = m.uav_horizontal();
    let a_pub = [
        [1.0, 0.0, 0.0499, 0.0],
        [0.0, 1.0, 0.0, 0.0499],
        [0.0, 0.0, 0.9950, 0.0],
        [0.0, 0.0, 0.0, 0.9950],
    ];
    let b_pub = [[0.0012, 0.0], [0.0, 0.0012], [0.0499, 0.0], [0.0, 0.0499]];
    for i in 0..4 {
        for j in 0..4 {
            assert_close(a[(i, j)], a_pub[i][j], 5e-5, &format!("Ah[{i}][{j}]"));
        }
        for j in 0..2 {
            assert_close(b[(i, j)], b_pub[i][j], 5e-5, &format!("Bh[{i}][{j}]"));
        }
    }
    // Vertical: Av = [[1, 0.0470], [0, 0.8825]], Bv = [0.0030, 0.1175].
    assert_close(m.uav_v.a[(0, 0)], 1.0, 5e-5, "Av00");
    assert_close(m.uav_v.a[(0, 1)], 0.0470, 5e-5, "Av01");
    assert_close(m.uav_v.a[(1, 0)], 0.0, 5e-5, "Av10");
    assert_close(m.uav_v.a[(1, 1)], 0.8825, 5e-5, "Av11");
    assert_close(m.uav_v.b[0], 0.0030, 5e-5, "Bv0");
    assert_close(m.uav_v.b[1], 0.1175, 5e-5, "Bv1");
    // Boat: velocity diagonal 0.9753, Bb 0.0494.
    let (ab, bb) = m.usv_horizontal();
    assert_close(ab[(2, 2)], 0.9753, 5e-5, "Ab22");
    assert_close(ab[(3, 3)], 0.9753, 5e-5, "Ab33");
    assert_close(bb[(2, 0)], 0.0494, 5e-5, "Bb20");
    assert_close(bb[(3, 1)], 0.0494, 5e-5, "Bb31");
}

/// Closed form of the damped double integrator p' = v, v' = -k v + u under ZOH.
fn closed_form(k: f64, ts: f64) -> ([[f64; 2]; 2], [f64; 2]) {
    let e = (-k * ts).exp();
    let phi = (1.0 - e) / k;
    ([[1.0, phi], [0.0, e]], [(ts - phi) / k, phi])
}

#[test]
fn any_sampling_time_is_exact() {
    for &ts in &[0.001, 0.01, 0.05, 0.1, 0.37, 1.0] {
        for &k in &[0.1, 0.5, 2.5] {
            let m = AxisModel::damped(k, 1.0, ts);
            let (a, b) = closed_form(k, ts);
            for i in 0..2 {
                for j in 0..2 {
                    assert_close(
                        m.a[(i, j)],
                        a[i][j],
                        1e-13,
                        &format!("A[{i}][{j}] ts={ts} k={k}"),
                    );
                }
                assert_close(m.b[i], b[i], 1e-13, &format!("B[{i}] ts={ts} k={k}"));
            }
        }
    }
}

#[test]
fn config_sampling_time_changes_the_matrices() {
    let c = Config::from_toml_str("[timing]\nts_s = 0.1\n", "test").unwrap();
    let m = Models::new(&c);
    let (a, _) = closed_form(0.1, 0.1);
    assert_close(m.uav_x.a[(0, 1)], a[0][1], 1e-13, "Ah at 10 Hz");
    assert_eq!(m.ts, 0.1);
}

#[test]
fn zoh_step_equals_integrating_the_continuous_model() {
    // RK4 with 10 000 substeps over one sampling period, constant input.
    let (k, gain, ts) = (2.5, 2.5, 0.05); // the vertical model: kdz + 1/τw, kw/τw
    let m = AxisModel::damped(k, gain, ts);
    let (x0, u) = ([1.3, -0.4], 0.7);
    let f = |x: [f64; 2]| [x[1], -k * x[1] + gain * u];
    let mut x = x0;
    let n = 10_000;
    let h = ts / n as f64;
    for _ in 0..n {
        let k1 = f(x);
        let k2 = f([x[0] + h / 2.0 * k1[0], x[1] + h / 2.0 * k1[1]]);
        let k3 = f([x[0] + h / 2.0 * k2[0], x[1] + h / 2.0 * k2[1]]);
        let k4 = f([x[0] + h * k3[0], x[1] + h * k3[1]]);
        for i in 0..2 {
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
    }
    let zoh = m.step(x0, u);
    assert_close(zoh[0], x[0], 1e-12, "position");
    assert_close(zoh[1], x[1], 1e-12, "velocity");
}
