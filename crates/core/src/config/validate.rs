//! [`Config::validate`]: every value checked, section by section; the error names the
//! first bad key and its value.

use nalgebra::{DMatrix, SymmetricEigen};

use super::*;

impl Config {
    /// Checks every value; the error names the first bad key and its value.
    pub fn validate(&self) -> Result<(), ConfigError> {
        uav(self)?;
        usv(self)?;
        safety(self)?;
        weights(self)?;
        mpc(self)?;
        cascading(self)?;
        failsafe(self)?;
        scenario(self)?;
        Ok(())
    }
}

/// The timing, the drone's model and limits, and each autopilot's response model.
fn uav(c: &Config) -> Result<(), ConfigError> {
    positive("timing.ts_s", c.timing.ts_s)?;
    let u = &c.uav;
    positive("uav.g_mps2", u.g_mps2)?;
    non_negative("uav.kdx_per_s", u.kdx_per_s)?;
    non_negative("uav.kdy_per_s", u.kdy_per_s)?;
    non_negative("uav.kdz_per_s", u.kdz_per_s)?;
    positive("uav.tau_w_s", u.tau_w_s)?;
    delay("uav.climb_delay_s", u.climb_delay_s)?;
    delay("uav.attitude_delay_s", u.attitude_delay_s)?;
    for (name, r) in [("ardupilot", &c.profile.ardupilot), ("px4", &c.profile.px4)] {
        positive(&format!("profile.{name}.tau_w_s"), r.tau_w_s)?;
        delay(&format!("profile.{name}.climb_delay_s"), r.climb_delay_s)?;
        delay(
            &format!("profile.{name}.attitude_delay_s"),
            r.attitude_delay_s,
        )?;
    }
    positive("uav.kw", u.kw)?;
    positive("uav.vmax_mps", u.vmax_mps)?;
    positive("uav.amax_mps2", u.amax_mps2)?;
    negative("uav.wmin_mps", u.wmin_mps)?;
    positive("uav.wmax_mps", u.wmax_mps)?;
    negative("uav.wmin_land_mps", u.wmin_land_mps)?;
    if u.wmin_land_mps < u.wmin_mps {
        return invalid(
            "uav.wmin_land_mps",
            u.wmin_land_mps,
            format!(
                "must not be below uav.wmin_mps ({}): touchdown must be no faster than cruise descent",
                u.wmin_mps
            ),
        );
    }
    positive("uav.k1_per_s", u.k1_per_s)?;
    positive("uav.tilt_limit_deg", u.tilt_limit_deg)?;
    if u.tilt_limit_deg >= 90.0 {
        return invalid("uav.tilt_limit_deg", u.tilt_limit_deg, "must be below 90");
    }
    let a = &u.attitude;
    positive("uav.attitude.k_roll", a.k_roll)?;
    positive("uav.attitude.omega_roll_radps", a.omega_roll_radps)?;
    positive("uav.attitude.xi_roll", a.xi_roll)?;
    positive("uav.attitude.k_pitch", a.k_pitch)?;
    positive("uav.attitude.omega_pitch_radps", a.omega_pitch_radps)?;
    positive("uav.attitude.xi_pitch", a.xi_pitch)?;
    positive("uav.attitude.k_yaw", a.k_yaw)?;
    positive("uav.attitude.tau_yaw_s", a.tau_yaw_s)?;
    non_negative("uav.attitude.omega_yaw_radps", a.omega_yaw_radps)?;
    Ok(())
}

/// The boat's model, limits and course.
fn usv(c: &Config) -> Result<(), ConfigError> {
    non_negative("usv.kdb_per_s", c.usv.kdb_per_s)?;
    positive("usv.vmax_mps", c.usv.vmax_mps)?;
    positive("usv.amax_mps2", c.usv.amax_mps2)?;
    non_negative("usv.course_weight", c.usv.course_weight)?;
    for (i, v) in c.usv.course_mps.iter().enumerate() {
        finite(&format!("usv.course_mps[{i}]"), *v)?;
    }
    let box_mps = c.usv.vmax_mps / std::f64::consts::SQRT_2;
    if c.usv.course_mps.iter().any(|v| v.abs() > box_mps) {
        return invalid(
            "usv.course_mps",
            format!("{:?}", c.usv.course_mps),
            "each component must be within the boat's per-axis speed box, usv.vmax_mps/√2",
        );
    }
    Ok(())
}

/// The safety geometry.
fn safety(c: &Config) -> Result<(), ConfigError> {
    let s = &c.safety;
    positive("safety.hs_m", s.hs_m)?;
    positive("safety.ds_m", s.ds_m)?;
    positive("safety.dl_m", s.dl_m)?;
    if s.dl_m >= s.ds_m {
        return invalid(
            "safety.dl_m",
            s.dl_m,
            format!("must be less than safety.ds_m ({})", s.ds_m),
        );
    }
    positive("safety.landed_height_m", s.landed_height_m)?;
    non_negative("safety.plan_margin_m", s.plan_margin_m)?;
    if s.plan_margin_m >= s.hs_m {
        return invalid(
            "safety.plan_margin_m",
            s.plan_margin_m,
            format!("must be below safety.hs_m ({})", s.hs_m),
        );
    }
    if s.landed_height_m >= s.hs_m {
        return invalid(
            "safety.landed_height_m",
            s.landed_height_m,
            format!("must be below safety.hs_m ({})", s.hs_m),
        );
    }
    Ok(())
}

/// The MPC weights: positive (semi)definite, and per axis where the problem is.
fn weights(c: &Config) -> Result<(), ConfigError> {
    let w = &c.weights;
    horizontal_weight("weights.q", &w.q, false)?;
    horizontal_weight("weights.p", &w.p, false)?;
    input_weight("weights.rh", &w.rh)?;
    input_weight("weights.rb", &w.rb)?;
    psd2("weights.qv", &w.qv, false)?;
    psd2("weights.pv", &w.pv, false)?;
    positive("weights.rv", w.rv)?;
    non_negative("weights.rdh", w.rdh)?;
    non_negative("weights.rdb", w.rdb)?;
    non_negative("weights.rdv", w.rdv)?;
    let d = &w.distributed;
    horizontal_weight("weights.distributed.q_uav", &d.q_uav, false)?;
    horizontal_weight("weights.distributed.p_uav", &d.p_uav, false)?;
    input_weight("weights.distributed.r_uav", &d.r_uav)?;
    horizontal_weight("weights.distributed.q_usv", &d.q_usv, false)?;
    horizontal_weight("weights.distributed.p_usv", &d.p_usv, false)?;
    input_weight("weights.distributed.r_usv", &d.r_usv)?;
    Ok(())
}

/// The solver and the horizons.
fn mpc(c: &Config) -> Result<(), ConfigError> {
    let m = &c.mpc;
    positive("mpc.soft_penalty", m.soft_penalty)?;
    if m.solver_max_iterations == 0 {
        return invalid("mpc.solver_max_iterations", 0, "must be at least 1");
    }
    positive("mpc.solver_time_fraction", m.solver_time_fraction)?;
    for (key, n) in [
        ("mpc.horizon.centralised", m.horizon.centralised),
        ("mpc.horizon.distributed", m.horizon.distributed),
        ("mpc.horizon.cascading", m.horizon.cascading),
    ] {
        if n == 0 {
            return invalid(key, n, "must be at least 1 step");
        }
        if n > MAX_HORIZON {
            return invalid(key, n, format!("must be at most {MAX_HORIZON} steps"));
        }
    }
    Ok(())
}

/// Cascading's outer period and inner poles.
fn cascading(c: &Config) -> Result<(), ConfigError> {
    let m = &c.mpc;
    let k = &c.cascading;
    if k.c == 0 {
        return invalid("cascading.c", 0, "must be at least 1 step");
    }
    if k.c > m.horizon.cascading {
        return invalid(
            "cascading.c",
            k.c,
            format!(
                "must not exceed mpc.horizon.cascading ({}): a plan must outlast the next solve",
                m.horizon.cascading
            ),
        );
    }
    for (i, p) in k.inner_poles.iter().enumerate() {
        if !p.is_finite() || p.abs() >= 1.0 {
            return invalid(
                &format!("cascading.inner_poles[{i}]"),
                p,
                "must be a real number strictly inside the unit circle (|p| < 1)",
            );
        }
    }
    Ok(())
}

/// The failsafes, the link limits and the boat autopilot.
fn failsafe(c: &Config) -> Result<(), ConfigError> {
    non_negative("failsafe.boat_input_hold_s", c.failsafe.boat_input_hold_s)?;
    positive("failsafe.peer_lost_after_s", c.failsafe.peer_lost_after_s)?;
    positive("failsafe.max_link_delay_s", c.failsafe.max_link_delay_s)?;
    positive("failsafe.peer_time_margin_s", c.failsafe.peer_time_margin_s)?;
    positive("cascading.max_link_delay_s", c.cascading.max_link_delay_s)?;
    non_negative(
        "cascading.boat_course_weight",
        c.cascading.boat_course_weight,
    )?;
    non_negative(
        "distributed.frozen_prefix_max_s",
        c.distributed.frozen_prefix_max_s,
    )?;
    positive("distributed.replan_error_m", c.distributed.replan_error_m)?;
    non_negative(
        "failsafe.boat_stray_accel_mps2",
        c.failsafe.boat_stray_accel_mps2,
    )?;
    non_negative(
        "failsafe.telemetry_lost_climb_mps",
        c.failsafe.telemetry_lost_climb_mps,
    )?;
    non_negative("failsafe.exit_land_below_m", c.failsafe.exit_land_below_m)?;
    if c.failsafe.telemetry_lost_climb_mps > c.uav.wmax_mps {
        return invalid(
            "failsafe.telemetry_lost_climb_mps",
            c.failsafe.telemetry_lost_climb_mps,
            "must not exceed uav.wmax_mps",
        );
    }
    positive(
        "boat_autopilot.velocity_tau_s",
        c.boat_autopilot.velocity_tau_s,
    )?;
    Ok(())
}

/// The local simulation's scenario.
fn scenario(c: &Config) -> Result<(), ConfigError> {
    let sc = &c.scenario;
    for (key, v) in [
        ("scenario.uav_position_m", &sc.uav_position_m),
        ("scenario.uav_velocity_mps", &sc.uav_velocity_mps),
        ("scenario.usv_position_m", &sc.usv_position_m),
        ("scenario.usv_velocity_mps", &sc.usv_velocity_mps),
    ] {
        for (i, x) in v.iter().enumerate() {
            finite(&format!("{key}[{i}]"), *x)?;
        }
    }
    positive("scenario.uav_height_m", sc.uav_height_m)?;
    finite("scenario.uav_climb_mps", sc.uav_climb_mps)?;
    if sc.max_steps == 0 {
        return invalid("scenario.max_steps", 0, "must be at least 1");
    }
    if !(0.0..1.0).contains(&sc.loss) {
        return invalid("scenario.loss", sc.loss, "must be in [0, 1)");
    }
    non_negative("scenario.accel_noise_mps2", sc.accel_noise_mps2)?;
    non_negative("scenario.heave_amplitude_m", sc.heave_amplitude_m)?;
    positive("scenario.heave_period_s", sc.heave_period_s)?;
    finite("scenario.heave_phase_rad", sc.heave_phase_rad)?;
    let turn = sc.vessel_turn_rate_deg_s;
    if !(turn.is_finite() && turn.to_radians().abs() <= super::VESSEL_MAX_TURN_RPS) {
        return invalid(
            "scenario.vessel_turn_rate_deg_s",
            turn,
            format!(
                "must be within ±{:.1} °/s, the fastest turn the vessel tracker estimates",
                super::VESSEL_MAX_TURN_RPS.to_degrees()
            ),
        );
    }
    positive("scenario.vessel_report_hz", sc.vessel_report_hz)?;
    non_negative(
        "scenario.vessel_position_noise_m",
        sc.vessel_position_noise_m,
    )?;
    non_negative(
        "scenario.vessel_velocity_noise_mps",
        sc.vessel_velocity_noise_mps,
    )?;
    Ok(())
}

fn invalid<V: fmt::Display>(
    key: &str,
    value: V,
    reason: impl Into<String>,
) -> Result<(), ConfigError> {
    Err(ConfigError::Invalid {
        key: key.to_string(),
        value: value.to_string(),
        reason: reason.into(),
    })
}

fn finite(key: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() {
        Ok(())
    } else {
        invalid(key, v, "must be a finite number")
    }
}

fn positive(key: &str, v: f64) -> Result<(), ConfigError> {
    finite(key, v)?;
    if v > 0.0 {
        Ok(())
    } else {
        invalid(key, v, "must be greater than 0")
    }
}

fn negative(key: &str, v: f64) -> Result<(), ConfigError> {
    finite(key, v)?;
    if v < 0.0 {
        Ok(())
    } else {
        invalid(key, v, "must be less than 0")
    }
}

/// A response delay [s]: not negative, at most 2 s (a longer one is no autopilot the
/// controller can fly).
fn delay(key: &str, v: f64) -> Result<(), ConfigError> {
    non_negative(key, v)?;
    if v <= 2.0 {
        Ok(())
    } else {
        invalid(key, v, "must be at most 2 s")
    }
}

fn non_negative(key: &str, v: f64) -> Result<(), ConfigError> {
    finite(key, v)?;
    if v >= 0.0 {
        Ok(())
    } else {
        invalid(key, v, "must not be negative")
    }
}

fn show_matrix<const R: usize, const C: usize>(m: &[[f64; C]; R]) -> String {
    format!("{m:?}")
}

/// Checks a square row-major matrix: finite, symmetric, and PSD (or PD when `definite`).
fn check_symmetric(
    key: &str,
    rows: &[&[f64]],
    shown: &str,
    definite: bool,
) -> Result<(), ConfigError> {
    let n = rows.len();
    let mut m = DMatrix::<f64>::zeros(n, n);
    for (i, row) in rows.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            if !v.is_finite() {
                return invalid(&format!("{key}[{i}][{j}]"), v, "must be a finite number");
            }
            m[(i, j)] = *v;
        }
    }
    let scale = m.amax().max(1.0);
    for i in 0..n {
        for j in 0..i {
            if (m[(i, j)] - m[(j, i)]).abs() > 1e-12 * scale {
                return invalid(
                    key,
                    shown,
                    format!("must be symmetric ([{i}][{j}] ≠ [{j}][{i}])"),
                );
            }
        }
    }
    let eig = SymmetricEigen::new(m).eigenvalues;
    let min = eig.min();
    if definite && min <= 1e-12 * scale {
        return invalid(
            key,
            shown,
            format!("must be positive definite (smallest eigenvalue {min:.3e})"),
        );
    }
    if min < -1e-12 * scale {
        return invalid(
            key,
            shown,
            format!("must be positive semidefinite (smallest eigenvalue {min:.3e})"),
        );
    }
    Ok(())
}

fn psd2(key: &str, m: &Mat2, definite: bool) -> Result<(), ConfigError> {
    let rows: Vec<&[f64]> = m.iter().map(|r| r.as_slice()).collect();
    check_symmetric(key, &rows, &show_matrix(m), definite)
}

fn input_weight(key: &str, m: &Mat2) -> Result<(), ConfigError> {
    psd2(key, m, true)?;
    if m[0][1] != 0.0 {
        return invalid(
            key,
            show_matrix(m),
            "must be diagonal: the horizontal problem is solved per axis, so x and y inputs cannot be coupled",
        );
    }
    Ok(())
}

/// State order [px, py, u, v]: x-axis entries are 0 and 2, y-axis entries 1 and 3.
fn horizontal_weight(key: &str, m: &Mat4, definite: bool) -> Result<(), ConfigError> {
    let rows: Vec<&[f64]> = m.iter().map(|r| r.as_slice()).collect();
    check_symmetric(key, &rows, &show_matrix(m), definite)?;
    for (i, j) in [(0, 1), (0, 3), (2, 1), (2, 3)] {
        if m[i][j] != 0.0 {
            return invalid(
                key,
                show_matrix(m),
                format!(
                    "entry [{i}][{j}] couples the x and y axes; the horizontal problem is solved per axis and needs axis-separable weights"
                ),
            );
        }
    }
    Ok(())
}
