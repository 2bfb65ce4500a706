//! `bench delay`: landing and safety against link delay (0–1 s, both ways or one), loss
//! (0–50 %) and a dropout, for each algorithm (distributed with both exchanges).

use std::fmt;

use rayon::prelude::*;
use serde::Serialize;

use rendezvous_core::config::{Algorithm, Config, Exchange};
use rendezvous_sitl::local::{self as sim, SimError, SimOptions, SimSummary};

/// One link condition's landing.
#[derive(Clone, Debug, Serialize)]
pub struct DelayRow {
    pub algorithm: Algorithm,
    /// Distributed: how the vehicles take turns (`token` or `every_step`); `null` otherwise.
    pub exchange: Option<Exchange>,
    /// One-way delay [s]; `direction` says which way.
    pub delay_s: f64,
    /// `both`, `to_boat` (drone → boat only) or `to_drone` (boat → drone only).
    pub direction: Direction,
    pub loss: f64,
    /// Steps [from, to) of a total outage, if any.
    pub dropout: Option<(usize, usize)>,
    pub landed: bool,
    pub landing_time_s: Option<f64>,
    pub max_safety_violation_m: f64,
    /// Smallest margin [m/s] of the climb rate over the touchdown limits (≥ 0: within).
    pub min_touchdown_speed_margin_mps: f64,
    pub touchdown_speed_mps: Option<f64>,
    pub touchdown_distance_m: Option<f64>,
    pub peer_lost_steps: u64,
    pub fallback_steps: u64,
}

/// Which way a delay applies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    Both,
    ToBoat,
    ToDrone,
}

impl Direction {
    pub fn name(self) -> &'static str {
        match self {
            Self::Both => "both",
            Self::ToBoat => "to boat",
            Self::ToDrone => "to drone",
        }
    }
}

/// One link condition: one-way delay [s] and its direction, loss probability, outage steps
/// [from, to).
pub type LinkCondition = (f64, Direction, f64, Option<(usize, usize)>);

/// The link conditions of `rendezvous bench delay`.
pub fn delay_conditions() -> Vec<LinkCondition> {
    let mut v: Vec<_> = [0.0, 0.05, 0.1, 0.2, 0.5, 0.75, 1.0]
        .into_iter()
        .map(|d| (d, Direction::Both, 0.0, None))
        .collect();
    for d in [0.5, 0.75, 1.0] {
        v.push((d, Direction::ToBoat, 0.0, None));
        v.push((d, Direction::ToDrone, 0.0, None));
    }
    v.extend(
        [0.1, 0.25, 0.5]
            .into_iter()
            .map(|l| (0.0, Direction::Both, l, None)),
    );
    v.push((0.2, Direction::Both, 0.1, None));
    v.push((0.0, Direction::Both, 0.0, Some((80, 130))));
    v
}

/// Every algorithm under every condition, over the cores (3 seeds where loss is random:
/// the worst is kept). Distributed is flown with both exchanges.
pub fn delay(
    config: &Config,
    algorithms: &[Algorithm],
    progress: &(dyn Fn() + Sync),
) -> Result<DelayReport, SimError> {
    let ts = config.ts();
    let variants: Vec<(Algorithm, Option<Exchange>)> = algorithms
        .iter()
        .flat_map(|&a| match a {
            Algorithm::Distributed => {
                vec![(a, Some(Exchange::Token)), (a, Some(Exchange::EveryStep))]
            }
            _ => vec![(a, None)],
        })
        .collect();
    let cases: Vec<((Algorithm, Option<Exchange>), LinkCondition)> = variants
        .iter()
        .flat_map(|&v| delay_conditions().into_iter().map(move |c| (v, c)))
        .collect();
    cases
        .into_par_iter()
        .map(|((a, exchange), (delay_s, direction, loss, dropout))| {
            let seeds: &[u64] = if loss > 0.0 { &[0, 1, 2] } else { &[0] };
            let mut worst: Option<SimSummary> = None;
            let steps = (delay_s / ts).round() as usize;
            for &seed in seeds {
                let mut c = config.clone();
                c.mpc.algorithm = a;
                if let Some(e) = exchange {
                    c.distributed.exchange = e;
                }
                c.scenario.delay_steps = if direction == Direction::Both {
                    steps
                } else {
                    0
                };
                c.scenario.loss = loss;
                c.scenario.seed = seed;
                let mut o = SimOptions::from_config(&c);
                match direction {
                    Direction::Both => {}
                    Direction::ToBoat => o.delay_to_boat_steps = Some(steps),
                    Direction::ToDrone => o.delay_to_drone_steps = Some(steps),
                }
                o.dropout_steps = dropout;
                o.solver_time_limit = false;
                let s = sim::run(&c, &o, |_| {})?;
                let worse = worst.as_ref().is_none_or(|w| {
                    (!s.landed && w.landed)
                        || s.max_safety_violation_m > w.max_safety_violation_m
                        || s.landing_time_s.unwrap_or(f64::INFINITY)
                            > w.landing_time_s.unwrap_or(f64::INFINITY)
                });
                if worse {
                    worst = Some(s);
                }
            }
            progress();
            let s = worst.expect("at least one seed");
            Ok(DelayRow {
                algorithm: a,
                exchange,
                delay_s,
                direction,
                loss,
                dropout,
                landed: s.landed,
                landing_time_s: s.landing_time_s,
                max_safety_violation_m: s.max_safety_violation_m,
                min_touchdown_speed_margin_mps: s.min_touchdown_speed_margin_mps,
                touchdown_speed_mps: s.touchdown_speed_mps,
                touchdown_distance_m: s.touchdown_distance_m,
                peer_lost_steps: s.peer_lost_steps,
                fallback_steps: s.fallback_steps,
            })
        })
        .collect::<Result<Vec<_>, SimError>>()
        .map(|rows| DelayReport { rows })
}

/// `bench delay`'s rows (as JSON: `{"rows": […]}`).
#[derive(Clone, Debug, Serialize)]
pub struct DelayReport {
    pub rows: Vec<DelayRow>,
}

impl fmt::Display for DelayReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "algorithm    exchange    delay   direction  loss   dropout   landed  time      violation  touchdown  margin     lost-link steps"
        )?;
        for r in &self.rows {
            let exchange = r.exchange.map_or("-", |e| e.name());
            write!(
                f,
                "\n{:<12} {:<11} {:>4.2} s {:<10} {:>4.0} %  {:<9} {:<7} {:<9} {:>7.3} m  {:<10} {:>+6.3}     {}",
                r.algorithm.to_string(),
                exchange,
                r.delay_s,
                r.direction.name(),
                100.0 * r.loss,
                r.dropout.map_or("-".into(), |(a, b)| format!("{a}-{b}")),
                r.landed,
                r.landing_time_s.map_or("-".into(), |t| format!("{t:.2} s")),
                r.max_safety_violation_m,
                r.touchdown_speed_mps
                    .map_or("-".into(), |w| format!("{w:+.2} m/s")),
                r.min_touchdown_speed_margin_mps,
                r.peer_lost_steps
            )?;
        }
        Ok(())
    }
}
