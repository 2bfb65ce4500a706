//! Typed configuration: parsing, layering over the built-in defaults, and validation.
//!
//! A [`Config`] only comes out of [`Config::from_toml_str`] (a file's text, read by the
//! daemons: `rendezvous_daemon::files`) or [`Config::default`], both of which validate; code that edits fields afterwards (CLI
//! overrides) calls [`Config::validate`] again. The control core never sees an unchecked number.

use std::fmt;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::heave::Heave;

/// The built-in defaults, also shipped as `config/default.toml`.
pub const DEFAULT_TOML: &str = include_str!("../../../../config/default.toml");

/// Errors from reading or checking a configuration.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file could not be read (by the program that read it: the core reads no files).
    #[error("cannot read config file {path}: {source}")]
    Io {
        /// The file that was asked for.
        path: String,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The text is not valid TOML.
    #[error("config {origin} is not valid TOML: {message}")]
    Syntax {
        /// Where the text came from.
        origin: String,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A key is unknown, missing, or has the wrong type.
    #[error("config {origin}: {message}")]
    Schema {
        /// Where the text came from.
        origin: String,
        /// The deserialiser's message, naming the key.
        message: String,
    },
    /// A value has the right type but is out of range or inconsistent with another.
    #[error("config key `{key}` = {value}: {reason}")]
    Invalid {
        /// Dotted path of the key, e.g. `safety.dl_m`.
        key: String,
        /// The offending value as written.
        value: String,
        /// What it must be instead.
        reason: String,
    },
}

/// The fastest turn [rad/s] a vessel that does not cooperate may be simulated with, and its
/// tracker estimates (`vessel::MAX_TURN_RPS`): ≈ 11 °/s; ships turn at a few °/s.
pub const VESSEL_MAX_TURN_RPS: f64 = 0.2;

/// Which landing algorithm runs (thesis chapter 4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Algorithm {
    /// Algorithm 1: the drone solves for both vehicles.
    Centralised,
    /// Algorithms 2 and 3: each vehicle solves its own problem, they exchange plans.
    Distributed,
    /// Algorithms 4 and 5: long-horizon MPC in parallel, inner feedback tracking its plan.
    Cascading,
}

impl Algorithm {
    /// All three, in thesis order.
    pub const ALL: [Algorithm; 3] = [Self::Centralised, Self::Distributed, Self::Cascading];

    /// The name used in config files, flags and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::Centralised => "centralised",
            Self::Distributed => "distributed",
            Self::Cascading => "cascading",
        }
    }
}

impl fmt::Display for Algorithm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Algorithm {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "centralised" | "centralized" => Ok(Self::Centralised),
            "distributed" => Ok(Self::Distributed),
            "cascading" => Ok(Self::Cascading),
            other => Err(format!(
                "unknown algorithm `{other}` (expected centralised, distributed or cascading)"
            )),
        }
    }
}

/// Which autopilot the drone daemon talks to; decides thrust semantics and mode numbers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Autopilot {
    /// ArduCopter: GUIDED_NOGPS, thrust read as a climb rate around 0.5.
    Ardupilot,
    /// PX4: OFFBOARD, thrust read as normalised collective thrust.
    Px4,
}

impl Autopilot {
    /// The name used in flags, config files and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::Ardupilot => "ardupilot",
            Self::Px4 => "px4",
        }
    }
}

impl std::str::FromStr for Autopilot {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "ardupilot" => Ok(Self::Ardupilot),
            "px4" => Ok(Self::Px4),
            other => Err(format!(
                "unknown autopilot `{other}` (expected px4 or ardupilot)"
            )),
        }
    }
}

/// Which solver the landing problems use (`mpc.solver`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolverKind {
    /// The structure-exploiting interior-point solver (`qp::riccati`): O(N) per iteration.
    #[default]
    Riccati,
    /// clarabel on the sparse problem: the reference. Also used for hard state constraints.
    Clarabel,
}

impl std::str::FromStr for SolverKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "riccati" => Ok(Self::Riccati),
            "clarabel" => Ok(Self::Clarabel),
            other => Err(format!(
                "unknown solver `{other}` (expected riccati or clarabel)"
            )),
        }
    }
}

/// How a received plan is continued past its last state (SPEC §4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Extrapolation {
    /// Positions advance with the last velocity; consistent with drag-free motion.
    ConstantVelocity,
    /// The thesis's choice: the last state is repeated.
    Hold,
}

/// The whole configuration. Field units are in their names.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub timing: Timing,
    pub uav: UavParams,
    pub usv: UsvParams,
    pub safety: Safety,
    pub weights: Weights,
    pub mpc: Mpc,
    pub cascading: Cascading,
    pub distributed: Distributed,
    pub failsafe: Failsafe,
    pub boat_autopilot: BoatAutopilot,
    /// The controller's model of each autopilot's responses, used in place of the `[uav]`
    /// keys of the same names when flying that autopilot (`uav`, `sitl`).
    pub profile: Profiles,
    pub scenario: Scenario,
}

/// The autopilot response models, one per profile.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profiles {
    pub ardupilot: ResponseModel,
    pub px4: ResponseModel,
}

/// How an autopilot's climb rate answers the daemon's climb-rate command.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResponseModel {
    /// First-order time constant [s] (replaces `uav.tau_w_s`).
    pub tau_w_s: f64,
    /// Pure delay before the climb rate starts to answer [s] (replaces `uav.climb_delay_s`).
    pub climb_delay_s: f64,
    /// Lag of the attitude response, as a delay [s] (replaces `uav.attitude_delay_s`).
    #[serde(default)]
    pub attitude_delay_s: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Timing {
    /// Sampling time [s], > 0.
    pub ts_s: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UavParams {
    pub g_mps2: f64,
    pub kdx_per_s: f64,
    pub kdy_per_s: f64,
    pub kdz_per_s: f64,
    pub tau_w_s: f64,
    /// Delay of the climb-rate response [s]: the controller predicts its own vertical state
    /// this far ahead with the commands already sent (rounded to whole steps).
    pub climb_delay_s: f64,
    /// Lag of the attitude response (delay + time constant) [s]: the controller predicts its
    /// horizontal state this far ahead with the acceleration commands already sent.
    #[serde(default)]
    pub attitude_delay_s: f64,
    pub kw: f64,
    pub vmax_mps: f64,
    pub amax_mps2: f64,
    pub wmin_mps: f64,
    pub wmax_mps: f64,
    pub wmin_land_mps: f64,
    pub k1_per_s: f64,
    pub tilt_limit_deg: f64,
    pub attitude: AttitudeResponse,
}

/// Second-order attitude response of the simulated plant (SPEC §2.1); unused by the MPC.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttitudeResponse {
    pub k_roll: f64,
    pub omega_roll_radps: f64,
    pub xi_roll: f64,
    pub k_pitch: f64,
    pub omega_pitch_radps: f64,
    pub xi_pitch: f64,
    pub k_yaw: f64,
    pub tau_yaw_s: f64,
    pub omega_yaw_radps: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UsvParams {
    pub kdb_per_s: f64,
    pub vmax_mps: f64,
    pub amax_mps2: f64,
    /// The boat's own mission while it helps the landing: keep this velocity (ENU [m/s]) with
    /// weight `course_weight` [s²/m²] on the squared error at every stage (0: off, the thesis).
    pub course_mps: [f64; 2],
    pub course_weight: f64,
    /// Whether the boat takes part in the landing (true: it runs its half of the algorithm).
    /// False: a vessel that keeps its own course; the boat daemon commands nothing, tracks the
    /// vessel and sends its estimate, and the drone lands on it alone (`crate::vessel`).
    pub cooperative: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Safety {
    pub hs_m: f64,
    pub ds_m: f64,
    pub dl_m: f64,
    pub landed_height_m: f64,
    pub plan_margin_m: f64,
}

/// Row-major weight matrices as written in the file.
pub type Mat4 = [[f64; 4]; 4];
/// Row-major 2×2 matrix.
pub type Mat2 = [[f64; 2]; 2];

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Weights {
    pub q: Mat4,
    pub p: Mat4,
    pub rh: Mat2,
    pub rb: Mat2,
    pub qv: Mat2,
    pub pv: Mat2,
    pub rv: f64,
    /// Δu weights: the change of the first input from the previous solve's, per axis for
    /// the drone's and the boat's accelerations [s⁴/m²], and for the climb command [s²/m²].
    /// 0 turns the cost off (the thesis's problems).
    #[serde(default)]
    pub rdh: f64,
    #[serde(default)]
    pub rdb: f64,
    #[serde(default)]
    pub rdv: f64,
    pub distributed: DistributedWeights,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DistributedWeights {
    pub q_uav: Mat4,
    pub p_uav: Mat4,
    pub r_uav: Mat2,
    pub q_usv: Mat4,
    pub p_usv: Mat4,
    pub r_usv: Mat2,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mpc {
    pub algorithm: Algorithm,
    /// QP solver: the structured interior-point solver or clarabel.
    pub solver: SolverKind,
    /// Riccati: start each solve from the previous solution shifted one stage.
    pub warm_start: bool,
    pub extrapolation: Extrapolation,
    pub soft_penalty: f64,
    pub solver_max_iterations: u32,
    pub solver_time_fraction: f64,
    pub horizon: Horizons,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Horizons {
    pub centralised: usize,
    pub distributed: usize,
    pub cascading: usize,
}

impl Horizons {
    /// The horizon configured for `algorithm`.
    pub fn of(&self, algorithm: Algorithm) -> usize {
        match algorithm {
            Algorithm::Centralised => self.centralised,
            Algorithm::Distributed => self.distributed,
            Algorithm::Cascading => self.cascading,
        }
    }

    /// Sets the horizon of `algorithm`.
    pub fn set(&mut self, algorithm: Algorithm, n: usize) {
        match algorithm {
            Algorithm::Centralised => self.centralised = n,
            Algorithm::Distributed => self.distributed = n,
            Algorithm::Cascading => self.cascading = n,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cascading {
    pub c: usize,
    pub inner_poles: [f64; 2],
    pub feedforward: bool,
    /// Drone: boat data that took longer than this [s] to arrive count as a lost link
    /// (cascading's own; the tighter of the two applies).
    pub max_link_delay_s: f64,
    /// Boat: the least weight [s²/m²] on its course error (`usv.course_weight`) in its outer
    /// problem.
    pub boat_course_weight: f64,
}

/// How the distributed algorithm's two vehicles take turns (docs/design.md, "The plan
/// exchange").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Exchange {
    /// Each vehicle re-plans only on a plan of the other's that answers its own latest one,
    /// keeps the inputs it has published over the link's delay (the frozen prefix), and
    /// between turns tracks its committed plan; the drone re-plans its descent every step.
    Token,
    /// The thesis's Algorithms 2 and 3: both re-plan every step on the other's latest plan.
    EveryStep,
}

impl Exchange {
    /// The snake_case name, as in configuration files and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::Token => "token",
            Self::EveryStep => "every_step",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Distributed {
    pub exchange: Exchange,
    /// Longest frozen prefix [s]: a re-plan keeps the published inputs for the measured
    /// one-way delay of the link, at most this long.
    pub frozen_prefix_max_s: f64,
    /// A vehicle farther than this [m] from its committed plan re-plans out of turn (from
    /// where it is, against the other's committed plan): the plant does not follow its model.
    pub replan_error_m: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Failsafe {
    pub boat_input_hold_s: f64,
    pub peer_lost_after_s: f64,
    /// Drone: boat data that took longer than this to arrive [s] count as a lost link too.
    pub max_link_delay_s: f64,
    /// Drone: climb rate [m/s] commanded (level) while its telemetry is stale or unusable.
    pub telemetry_lost_climb_mps: f64,
    /// Drone: the boat's assumed deviation from its last plan, as an acceleration [m/s²].
    pub boat_stray_accel_mps2: f64,
    /// Drone: on exit while commanding, at most this high over the deck [m] the autopilot is
    /// asked to land instead of holding position (`mission::exit`).
    pub exit_land_below_m: f64,
    /// Drone: keep asking for the external mode after the autopilot refused it or the pilot
    /// chose another mode (always so with `--allow-arm`).
    pub keep_requesting_external_mode: bool,
    /// Both daemons: peer times more than this [s] in the future are refused.
    pub peer_time_margin_s: f64,
    /// Drone: refuse to take control when the autopilot's loss-of-setpoint timeout
    /// (GUID_TIMEOUT, COM_OF_LOSS_T) is longer than the largest a crash can be allowed
    /// (`safety::CrashBound`); off: warn (STATUSTEXT and `--json`) and fly.
    #[serde(default)]
    pub refuse_unsafe_setpoint_timeout: bool,
}

/// How the boat daemon commands a boat autopilot (`usv --mavlink`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoatAutopilot {
    /// Time constant of the autopilot's velocity loop [s]: an acceleration command a is sent
    /// as the velocity setpoint v + a·τ.
    pub velocity_tau_s: f64,
    /// Estimate the deck's heave from the boat autopilot's LOCAL_POSITION_NED height and
    /// send it to the drone. Off by default: an EKF altitude is a poor heave sensor (on
    /// land it wanders by centimetres, which the estimator would take for a heave).
    pub heave_from_telemetry: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub uav_position_m: [f64; 2],
    pub uav_velocity_mps: [f64; 2],
    pub uav_height_m: f64,
    pub uav_climb_mps: f64,
    pub usv_position_m: [f64; 2],
    pub usv_velocity_mps: [f64; 2],
    pub max_steps: usize,
    pub delay_steps: usize,
    pub loss: f64,
    pub accel_noise_mps2: f64,
    pub seed: u64,
    /// The deck's heave: amplitude [m] (0: a flat deck), period [s], phase at t = 0 [rad].
    pub heave_amplitude_m: f64,
    pub heave_period_s: f64,
    pub heave_phase_rad: f64,
    /// Whether the boat sends its deck estimate (false: the drone plans for a flat deck).
    pub heave_estimate: bool,
    /// With `usv.cooperative = false`: the vessel's turn rate [°/s], counter-clockwise (its
    /// speed and course are `usv_velocity_mps`'s), and its reports' rate [Hz] and noise
    /// (standard deviations of the position [m] and velocity [m/s] reported).
    pub vessel_turn_rate_deg_s: f64,
    pub vessel_report_hz: f64,
    pub vessel_position_noise_m: f64,
    pub vessel_velocity_noise_mps: f64,
}

impl Scenario {
    /// The deck's heave, `None` for a flat deck.
    pub fn heave(&self) -> Option<Heave> {
        (self.heave_amplitude_m > 0.0).then_some(Heave {
            amplitude_m: self.heave_amplitude_m,
            period_s: self.heave_period_s,
            phase_rad: self.heave_phase_rad,
        })
    }
}

impl Default for Config {
    /// The built-in defaults (`config/default.toml`).
    fn default() -> Self {
        // Invariant: the embedded defaults parse and validate; `tests` in this module and
        // every test run check it, so this cannot fail in a released binary.
        Self::from_toml_str(DEFAULT_TOML, "built-in defaults")
            .expect("built-in default configuration is valid")
    }
}

impl Config {
    /// Parses `text`, lays it over the built-in defaults and validates the result.
    /// `origin` names the text in error messages.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let syntax = |e: toml::de::Error, origin: &str| ConfigError::Syntax {
            origin: origin.to_string(),
            message: e.to_string(),
        };
        // The defaults parsed once per process (every `Config::default()` and every file
        // laid over them starts from this table).
        static DEFAULTS: std::sync::OnceLock<Result<toml::Table, String>> =
            std::sync::OnceLock::new();
        let mut base: toml::Table = DEFAULTS
            .get_or_init(|| {
                toml::from_str(DEFAULT_TOML).map_err(|e: toml::de::Error| e.to_string())
            })
            .clone()
            .map_err(|message| ConfigError::Syntax {
                origin: "built-in defaults".to_string(),
                message,
            })?;
        let overlay: toml::Table = toml::from_str(text).map_err(|e| syntax(e, origin))?;
        merge(&mut base, overlay);
        let config: Config = from_table(base, origin)?;
        config.validate()?;
        Ok(config)
    }

    /// [`Config::from_toml_str`] for a table already parsed (a daemon's file, whose
    /// `[daemon]` table the daemon took out first).
    pub fn from_toml_table(overlay: toml::Table, origin: &str) -> Result<Self, ConfigError> {
        let text = toml::to_string(&overlay).map_err(|e| ConfigError::Syntax {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text, origin)
    }

    /// This configuration with the controller's model of `autopilot`'s responses
    /// (`[profile.*]`) in place of the `[uav]` keys they replace.
    pub fn for_autopilot(&self, autopilot: Autopilot) -> Config {
        let r = match autopilot {
            Autopilot::Ardupilot => &self.profile.ardupilot,
            Autopilot::Px4 => &self.profile.px4,
        };
        let mut c = self.clone();
        c.uav.tau_w_s = r.tau_w_s;
        c.uav.climb_delay_s = r.climb_delay_s;
        c.uav.attitude_delay_s = r.attitude_delay_s;
        c
    }

    /// The attitude lag in whole control steps.
    pub fn attitude_delay_steps(&self) -> usize {
        (self.uav.attitude_delay_s / self.ts()).round() as usize
    }

    /// The climb-rate delay in whole control steps.
    pub fn climb_delay_steps(&self) -> usize {
        (self.uav.climb_delay_s / self.ts()).round() as usize
    }

    /// The sampling time [s].
    pub fn ts(&self) -> f64 {
        self.timing.ts_s
    }

    /// The prediction horizon of the configured algorithm.
    pub fn horizon(&self) -> usize {
        self.mpc.horizon.of(self.mpc.algorithm)
    }
}

/// Largest horizon accepted; far beyond what any solver here runs at 20 Hz.
pub const MAX_HORIZON: usize = 100_000;

/// Deserialises `T` from a parsed TOML table; a value of the wrong type, a missing or an
/// unknown key is a [`ConfigError::Schema`] whose message names the dotted key.
pub fn from_table<T: serde::de::DeserializeOwned>(
    table: toml::Table,
    origin: &str,
) -> Result<T, ConfigError> {
    serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(
        |e: serde_path_to_error::Error<toml::de::Error>| {
            let path = e.path().to_string();
            let inner = e.into_inner();
            ConfigError::Schema {
                origin: origin.to_string(),
                message: if path.is_empty() || path == "." {
                    inner.message().to_string()
                } else {
                    format!("key `{path}`: {}", inner.message())
                },
            }
        },
    )
}

/// Deep-merges `overlay` into `base`: tables merge key by key, any other value replaces.
fn merge(base: &mut toml::Table, overlay: toml::Table) {
    for (key, value) in overlay {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(key, v);
            }
        }
    }
}

/// Splits a horizontal weight into its x-axis and y-axis 2×2 blocks on [position, velocity].
pub fn axis_blocks(m: &Mat4) -> [Mat2; 2] {
    [
        [[m[0][0], m[0][2]], [m[2][0], m[2][2]]],
        [[m[1][1], m[1][3]], [m[3][1], m[3][3]]],
    ]
}

mod validate;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_defaults_validate() {
        let c = Config::default();
        assert_eq!(c.timing.ts_s, 0.05);
        assert_eq!(c.mpc.horizon.of(Algorithm::Cascading), 260);
    }

    #[test]
    fn axis_blocks_pick_position_and_velocity() {
        let mut m = [[0.0; 4]; 4];
        m[0][0] = 1.0;
        m[2][2] = 2.0;
        m[0][2] = 0.5;
        m[2][0] = 0.5;
        m[1][1] = 3.0;
        m[3][3] = 4.0;
        let [x, y] = axis_blocks(&m);
        assert_eq!(x, [[1.0, 0.5], [0.5, 2.0]]);
        assert_eq!(y, [[3.0, 0.0], [0.0, 4.0]]);
    }
}
