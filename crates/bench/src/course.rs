//! `bench course`: the boat's own objective against the landing — each algorithm with the
//! boat under way on a course, weighting its course by each of several weights.

use std::fmt;

use rayon::prelude::*;
use serde::Serialize;

use rendezvous_core::config::{Algorithm, Config};
use rendezvous_sitl::local::{self as sim, SimError, SimOptions};

/// One landing with the boat keeping its own course (`[usv] course_*`).
#[derive(Clone, Debug, Serialize)]
pub struct CourseRow {
    pub algorithm: Algorithm,
    pub course_weight: f64,
    pub course_mps: [f64; 2],
    pub landed: bool,
    pub landing_time_s: Option<f64>,
    pub max_safety_violation_m: f64,
    pub touchdown_distance_m: Option<f64>,
    /// RMS of the boat's velocity error from its course over the flight [m/s].
    pub course_speed_error_rms_mps: f64,
    /// How far the boat is, when the flight ends, from where keeping its course from the
    /// start would have put it [m].
    pub course_position_error_m: f64,
}

/// The trade-off of the boat's own objective: each algorithm in the thesis scenario with the
/// boat under way at `course_mps` from the start and weighting its course by each of
/// `weights`, over the cores.
pub fn course(
    config: &Config,
    algorithms: &[Algorithm],
    weights: &[f64],
    course_mps: [f64; 2],
    progress: &(dyn Fn() + Sync),
) -> Result<CourseReport, SimError> {
    let cases: Vec<(Algorithm, f64)> = algorithms
        .iter()
        .flat_map(|&a| weights.iter().map(move |&w| (a, w)))
        .collect();
    cases
        .into_par_iter()
        .map(|(a, w)| {
            let mut c = config.clone();
            c.mpc.algorithm = a;
            c.usv.course_mps = course_mps;
            c.usv.course_weight = w;
            c.scenario.usv_velocity_mps = course_mps;
            let o = SimOptions::from_config(&c);
            let start = c.scenario.usv_position_m;
            let (mut sq, mut n, mut last) = (0.0, 0usize, None);
            let s = sim::run(&c, &o, |r| {
                sq += (r.usv_vx - course_mps[0]).powi(2) + (r.usv_vy - course_mps[1]).powi(2);
                n += 1;
                last = Some((r.t_s, r.usv_px, r.usv_py));
            })?;
            progress();
            let course_position_error_m = last.map_or(0.0, |(t, px, py)| {
                (px - (start[0] + course_mps[0] * t)).hypot(py - (start[1] + course_mps[1] * t))
            });
            Ok(CourseRow {
                algorithm: a,
                course_weight: w,
                course_mps,
                landed: s.landed,
                landing_time_s: s.landing_time_s,
                max_safety_violation_m: s.max_safety_violation_m,
                touchdown_distance_m: s.touchdown_distance_m,
                course_speed_error_rms_mps: (sq / n.max(1) as f64).sqrt(),
                course_position_error_m,
            })
        })
        .collect::<Result<Vec<_>, SimError>>()
        .map(|rows| CourseReport { rows })
}

/// `bench course`'s rows (as JSON: `{"rows": […]}`).
#[derive(Clone, Debug, Serialize)]
pub struct CourseReport {
    pub rows: Vec<CourseRow>,
}

impl fmt::Display for CourseReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "algorithm    weight   landed  time      violation  touchdown  boat speed error (rms)  off its course"
        )?;
        for r in &self.rows {
            write!(
                f,
                "\n{:<12} {:>6.2}   {:<7} {:<9} {:>7.3} m  {:<10} {:>6.3} m/s              {:>6.2} m",
                r.algorithm.to_string(),
                r.course_weight,
                r.landed,
                r.landing_time_s.map_or("-".into(), |t| format!("{t:.2} s")),
                r.max_safety_violation_m,
                r.touchdown_distance_m
                    .map_or("-".into(), |d| format!("{d:.3} m")),
                r.course_speed_error_rms_mps,
                r.course_position_error_m
            )?;
        }
        Ok(())
    }
}
