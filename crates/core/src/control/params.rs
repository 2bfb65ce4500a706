//! What the controllers derive from a configuration once ([`ControlParams`]): the models,
//! the vehicles' limits and weights per axis, the solver settings, the placed inner gains,
//! the failsafe limits, and the delays the drone predicts over.

use nalgebra::RowVector2;

use super::ControlError;
use crate::config::{Algorithm, Config, Exchange, Extrapolation, axis_blocks};
use crate::feedback::place_poles;
use crate::model::{AxisModel, Models};
use crate::qp::QpSettings;
use crate::qp::horizontal::{AxisVehicle, AxisWeights, PlanarVehicle, StateConstraints};
use crate::qp::vertical::VerticalWeights;
use crate::safety::SafetyGeometry;

/// Everything the controllers derive from a [`Config`] once.
#[derive(Clone, Debug)]
pub struct ControlParams {
    pub algorithm: Algorithm,
    pub ts: f64,
    pub horizon: usize,
    pub models: Models,
    pub geometry: SafetyGeometry,
    pub uav: PlanarVehicle,
    pub usv: PlanarVehicle,
    /// Vertical command bounds [m/s].
    pub wmin: f64,
    pub wmax: f64,
    pub centralised_weights: [AxisWeights; 2],
    pub uav_weights: [AxisWeights; 2],
    pub usv_weights: [AxisWeights; 2],
    pub vertical_weights: VerticalWeights,
    pub constraints: StateConstraints,
    pub extrapolation: Extrapolation,
    pub solver: QpSettings,
    pub attitude: crate::attitude::AttitudeParams,
    pub cascading: CascadingParams,
    /// Centralised boat: how long [s] to keep the last received input past its plan.
    pub boat_input_hold_s: f64,
    /// Drone: nothing heard from the boat for this long [s] counts as a lost link.
    pub peer_lost_after_s: f64,
    /// Drone: boat data that took longer than this [s] to arrive count as a lost link.
    pub max_link_delay_s: f64,
    /// Distributed: how the two vehicles take turns.
    pub exchange: Exchange,
    /// Distributed, token exchange: the longest frozen prefix [steps].
    pub max_frozen_steps: usize,
    /// Distributed, token exchange: re-plan out of turn this far [m] off the committed plan.
    pub replan_error_m: f64,
    /// Drone: steps before a climb command starts to act (`uav.climb_delay_s`); the
    /// controller plans from its vertical state predicted that far ahead.
    pub climb_delay_steps: usize,
    /// Drone: steps before an acceleration command starts to act (`uav.attitude_delay_s`):
    /// the horizontal plan starts from the state predicted this far ahead.
    pub attitude_delay_steps: usize,
    /// Drone: how fast the boat may be taken to stray from its last known plan [m/s²]
    /// (the descent guard's `½·a·age²`).
    pub boat_stray_accel_mps2: f64,
    /// Whether the boat takes part (`usv.cooperative`); false: a vessel the drone lands on
    /// alone, against the course the boat daemon predicts (`crate::vessel`).
    pub cooperative: bool,
}

/// Cascading-specific parameters and the placed inner gains.
#[derive(Clone, Debug)]
pub struct CascadingParams {
    pub c: usize,
    pub feedforward: bool,
    pub uav_gains: [RowVector2<f64>; 2],
    pub uav_vertical_gain: RowVector2<f64>,
    pub usv_gains: [RowVector2<f64>; 2],
}

/// Options the driver chooses, not the vehicle's configuration.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DriverOptions {
    /// Give each QP a wall-time limit derived from the step budget. A driver on a simulated
    /// clock turns this off so that results do not depend on the machine's load.
    pub solver_time_limit: bool,
    /// The driver's monotonic clock, lent to the solvers: it times the solves and applies
    /// the limit (none: solves untimed and unlimited).
    pub stopwatch: Option<crate::qp::Stopwatch>,
}

impl ControlParams {
    /// Derives the controller parameters from a validated configuration.
    pub fn new(config: &Config, options: DriverOptions) -> Result<Self, ControlError> {
        let algorithm = config.mpc.algorithm;
        let models = Models::new(config);
        let ts = config.ts();
        let w = &config.weights;
        let d = &w.distributed;
        let (uav, usv) = vehicles(config, &models);
        let weights = |q, p| {
            let (qb, pb) = (axis_blocks(q), axis_blocks(p));
            [0, 1].map(|a| AxisWeights { q: qb[a], p: pb[a] })
        };
        Ok(Self {
            algorithm,
            ts,
            horizon: config.horizon(),
            geometry: SafetyGeometry::new(config),
            uav,
            usv,
            wmin: config.uav.wmin_mps,
            wmax: config.uav.wmax_mps,
            centralised_weights: weights(&w.q, &w.p),
            uav_weights: weights(&d.q_uav, &d.p_uav),
            usv_weights: weights(&d.q_usv, &d.p_usv),
            vertical_weights: VerticalWeights {
                qv: w.qv,
                pv: w.pv,
                rv: w.rv,
                rdv: w.rdv,
            },
            constraints: StateConstraints::Soft(config.mpc.soft_penalty),
            extrapolation: config.mpc.extrapolation,
            solver: solver_settings(config, options),
            attitude: crate::attitude::AttitudeParams::new(config),
            cascading: cascading(config, &models)?,
            boat_input_hold_s: config.failsafe.boat_input_hold_s,
            peer_lost_after_s: config.failsafe.peer_lost_after_s,
            max_link_delay_s: match algorithm {
                Algorithm::Cascading => config
                    .failsafe
                    .max_link_delay_s
                    .min(config.cascading.max_link_delay_s),
                _ => config.failsafe.max_link_delay_s,
            },
            exchange: config.distributed.exchange,
            max_frozen_steps: (config.distributed.frozen_prefix_max_s / ts).round() as usize,
            replan_error_m: config.distributed.replan_error_m,
            climb_delay_steps: config.climb_delay_steps(),
            attitude_delay_steps: config.attitude_delay_steps(),
            boat_stray_accel_mps2: config.failsafe.boat_stray_accel_mps2,
            cooperative: config.usv.cooperative,
            models,
        })
    }
}

/// The drone's and the boat's horizontal problems, per axis: models, per-axis limits (the
/// speed and acceleration boxes inscribed in the configured circles), input weights — the
/// centralised problem's, or the distributed problems' own — and the boat's course.
fn vehicles(config: &Config, models: &Models) -> (PlanarVehicle, PlanarVehicle) {
    let sqrt2 = std::f64::consts::SQRT_2;
    let w = &config.weights;
    let vehicle =
        |models: [&AxisModel; 2], vmax: f64, amax: f64, r: &[[f64; 2]; 2], rd: f64| PlanarVehicle {
            axes: [0, 1].map(|a| AxisVehicle {
                model: *models[a],
                vmax: vmax / sqrt2,
                amax: amax / sqrt2,
                r: r[a][a],
                rd,
                course_weight: 0.0,
                course_mps: 0.0,
            }),
        };
    let mut uav = vehicle(
        [&models.uav_x, &models.uav_y],
        config.uav.vmax_mps,
        config.uav.amax_mps2,
        &w.rh,
        w.rdh,
    );
    let mut usv = vehicle(
        [&models.usv, &models.usv],
        config.usv.vmax_mps,
        config.usv.amax_mps2,
        &w.rb,
        w.rdb,
    );
    // The boat's own objective, in every algorithm's boat problem.
    for (a, axis) in usv.axes.iter_mut().enumerate() {
        axis.course_weight = config.usv.course_weight;
        axis.course_mps = config.usv.course_mps[a];
    }
    let algorithm = config.mpc.algorithm;
    if algorithm == Algorithm::Centralised {
        return (uav, usv);
    }
    // Distributed problems carry their own input weights.
    let d = &w.distributed;
    for a in 0..2 {
        uav.axes[a].r = d.r_uav[a][a];
        usv.axes[a].r = d.r_usv[a][a];
        // Cascading: the boat keeps its course (at rest by default) with at least this
        // weight. A drift of both vehicles together costs neither one's relative cost,
        // and the two long outer plans carried the pair back to the boat's start after
        // they met, a turn at 2 m/s that a hull cannot fly as planned (issue 14).
        if algorithm == Algorithm::Cascading {
            usv.axes[a].course_weight = usv.axes[a]
                .course_weight
                .max(config.cascading.boat_course_weight);
        }
    }
    (uav, usv)
}

/// The solvers' limits: the time limit a share of the step's budget (Ts, or c·Ts for
/// cascading's outer solve), split over the drone's three QPs (two axes and the vertical).
fn solver_settings(config: &Config, options: DriverOptions) -> QpSettings {
    let budget_s = match config.mpc.algorithm {
        Algorithm::Cascading => config.ts() * config.cascading.c as f64,
        _ => config.ts(),
    };
    let time_limit_s = if options.solver_time_limit {
        config.mpc.solver_time_fraction * budget_s / 3.0
    } else {
        f64::INFINITY
    };
    QpSettings {
        max_iterations: config.mpc.solver_max_iterations,
        time_limit_s,
        stopwatch: options.stopwatch,
        kind: config.mpc.solver,
        tolerance: None,
        warm_start: config.mpc.warm_start,
    }
}

/// Cascading's period and its inner loops' gains, placed at `cascading.inner_poles`.
fn cascading(config: &Config, models: &Models) -> Result<CascadingParams, ControlError> {
    let poles = config.cascading.inner_poles;
    let gain = |m: &AxisModel, subsystem: &'static str| {
        place_poles(m, poles).map_err(|source| ControlError::Feedback { subsystem, source })
    };
    Ok(CascadingParams {
        c: config.cascading.c,
        feedforward: config.cascading.feedforward,
        uav_gains: [
            gain(&models.uav_x, "drone east axis")?,
            gain(&models.uav_y, "drone north axis")?,
        ],
        uav_vertical_gain: gain(&models.uav_v, "drone vertical axis")?,
        usv_gains: [
            gain(&models.usv, "boat axes")?,
            gain(&models.usv, "boat axes")?,
        ],
    })
}
