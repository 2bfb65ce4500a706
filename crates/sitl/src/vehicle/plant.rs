//! Physics of the simulated vehicles, written in the autopilot's own conventions (NED world,
//! FRD body) and independently of the controller's linear models, so that a sign or frame
//! error in the controller shows up as a failed landing instead of cancelling out.
//!
//! Drone: rigid-body attitude as a rotation matrix from aerospace angles, each angle a
//! second-order response to its command (SPEC §2.1), thrust along body −z, drag on the air
//! velocity (wind), ground/deck contact. Boat: thrust along its heading with second-order
//! heading dynamics (thesis §3.3) and drag. Pure: `step(dt, …)` advances the state.

use nalgebra::{Rotation3, Vector3};

use rendezvous_core::config::{AttitudeResponse, Config};

/// How the autopilot turns a SET_ATTITUDE_TARGET thrust field into specific thrust.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ThrustCommand {
    /// ArduPilot: a climb-rate target [m/s, up]; the autopilot's vertical loop tracks it.
    ClimbRate(f64),
    /// PX4: normalised collective thrust; `hover` of it holds a level vehicle.
    Normalised { thrust: f64, hover: f64 },
}

/// The drone's attitude command [rad] (aerospace, NED yaw) and thrust.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DroneCommand {
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
    pub thrust: ThrustCommand,
}

/// Parameters of the drone plant.
#[derive(Clone, Debug, PartialEq)]
pub struct DroneParams {
    pub g: f64,
    /// Drag [1/s] on the air-relative velocity, north, east, down.
    pub drag: [f64; 3],
    pub tau_w_s: f64,
    pub kw: f64,
    pub attitude: AttitudeResponse,
}

impl DroneParams {
    pub fn new(config: &Config) -> Self {
        let u = &config.uav;
        Self {
            g: u.g_mps2,
            // NED: north gets the controller's y drag, east its x drag.
            drag: [u.kdy_per_s, u.kdx_per_s, u.kdz_per_s],
            tau_w_s: u.tau_w_s,
            kw: u.kw,
            attitude: u.attitude.clone(),
        }
    }
}

/// The drone's true state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DroneState {
    /// Position NED [m].
    pub pos: Vector3<f64>,
    /// Velocity NED [m/s].
    pub vel: Vector3<f64>,
    /// Roll, pitch, yaw [rad] and their rates [rad/s].
    pub angles: Vector3<f64>,
    pub rates: Vector3<f64>,
    /// Resting on the deck (or the water): moves with the surface under it.
    pub on_surface: bool,
}

/// What the drone touches when it comes down.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Surface {
    /// The deck's centre, NED [m] (its down coordinate is minus the deck height).
    pub deck_ned: Vector3<f64>,
    /// The deck's velocity NED [m/s].
    pub deck_vel: Vector3<f64>,
    /// Deck radius [m].
    pub radius_m: f64,
}

impl Surface {
    /// A deck at rest at the local origin, `radius_m` across.
    pub fn at_origin(radius_m: f64) -> Self {
        Self {
            deck_ned: Vector3::zeros(),
            deck_vel: Vector3::zeros(),
            radius_m,
        }
    }
}

impl DroneState {
    pub fn at_rest(pos: Vector3<f64>, yaw: f64) -> Self {
        Self {
            pos,
            vel: Vector3::zeros(),
            angles: Vector3::new(0.0, 0.0, yaw),
            rates: Vector3::zeros(),
            on_surface: false,
        }
    }

    /// Body-to-NED rotation.
    pub fn rotation(&self) -> Rotation3<f64> {
        Rotation3::from_euler_angles(self.angles.x, self.angles.y, self.angles.z)
    }

    /// Advances by `dt` [s] under `cmd`, air moving at `wind` (NED [m/s]), above `surface`.
    pub fn step(
        &mut self,
        p: &DroneParams,
        cmd: &DroneCommand,
        wind: Vector3<f64>,
        surface: &Surface,
        dt: f64,
    ) {
        let a = &p.attitude;
        let second_order = |x: f64, xd: f64, k: f64, w: f64, xi: f64, target: f64| {
            -w * w * x - 2.0 * w * xi * xd + k * w * w * target
        };
        let acc_ang = Vector3::new(
            second_order(
                self.angles.x,
                self.rates.x,
                a.k_roll,
                a.omega_roll_radps,
                a.xi_roll,
                cmd.roll,
            ),
            second_order(
                self.angles.y,
                self.rates.y,
                a.k_pitch,
                a.omega_pitch_radps,
                a.xi_pitch,
                cmd.pitch,
            ),
            {
                // Yaw holds the commanded heading: a rate target k·err/τψ reached four times
                // faster than τψ. (SPEC §2.1's form with ωψ = 0 would integrate a constant
                // command into a turn; an autopilot in attitude mode holds heading.)
                let err = wrap(cmd.yaw - self.angles.z);
                let rate_target = a.k_yaw * err / a.tau_yaw_s;
                (rate_target - self.rates.z) / (a.tau_yaw_s / 4.0)
            },
        );
        self.rates += acc_ang * dt;
        self.angles += self.rates * dt;
        self.angles.z = wrap(self.angles.z);

        let r = self.rotation();
        let up_body = r * Vector3::new(0.0, 0.0, -1.0); // thrust direction in NED
        let climb = -self.vel.z;
        let specific_thrust = match cmd.thrust {
            ThrustCommand::ClimbRate(w_des) => {
                // The autopilot's own climb-rate loop: the vertical response of SPEC §2.1,
                // tilt-compensated like a real vertical controller.
                let a_up = (p.kw * w_des - climb) / p.tau_w_s;
                let cos_tilt = -up_body.z;
                (p.g + a_up) / cos_tilt.max(0.5)
            }
            ThrustCommand::Normalised { thrust, hover } => p.g * thrust / hover.max(1e-3),
        }
        .clamp(0.0, 3.0 * p.g);
        let air = self.vel - wind;
        let drag = Vector3::new(p.drag[0] * air.x, p.drag[1] * air.y, p.drag[2] * air.z);
        let acc = up_body * specific_thrust + Vector3::new(0.0, 0.0, p.g) - drag;

        if self.on_surface {
            // Stays down unless thrust lifts it off.
            if acc.z < -0.5 {
                self.on_surface = false;
            } else {
                self.vel = surface.deck_vel;
                self.pos += self.vel * dt;
                return;
            }
        }
        self.vel += acc * dt;
        self.pos += self.vel * dt;
        let over_deck = (self.pos.xy() - surface.deck_ned.xy()).norm() <= surface.radius_m;
        let floor = if over_deck { surface.deck_ned.z } else { 0.0 };
        if self.pos.z >= floor {
            self.pos.z = floor;
            self.vel = if over_deck {
                surface.deck_vel
            } else {
                Vector3::zeros()
            };
            self.on_surface = true;
        }
    }
}

fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let r = a.rem_euclid(t);
    if r > std::f64::consts::PI { r - t } else { r }
}

/// Parameters of the boat hull.
#[derive(Clone, Debug, PartialEq)]
pub struct HullParams {
    /// Drag [1/s].
    pub drag: f64,
    /// Largest forward thrust acceleration [m/s²].
    pub max_accel: f64,
    /// Heading response: natural frequency [rad/s] and damping.
    pub omega: f64,
    pub xi: f64,
}

impl HullParams {
    pub fn new(config: &Config) -> Self {
        Self {
            drag: config.usv.kdb_per_s,
            max_accel: config.usv.amax_mps2,
            omega: 2.0,
            xi: 0.8,
        }
    }
}

/// The boat's true state: NED position and velocity, heading (NED yaw) and its rate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HullState {
    pub pos: Vector3<f64>,
    pub vel: Vector3<f64>,
    pub heading: f64,
    pub heading_rate: f64,
}

impl HullState {
    /// Advances by `dt` toward a commanded horizontal acceleration (NED north, east).
    /// The hull steers toward the velocity the command leads to (its velocity plus one
    /// second of the command) and thrusts along its heading: ahead up to `max_accel`,
    /// astern up to half of it, so slowing down does not mean turning round.
    pub fn step(&mut self, p: &HullParams, accel_ne: [f64; 2], dt: f64) {
        const LOOKAHEAD_S: f64 = 1.0;
        const STEER_MIN_SPEED_MPS: f64 = 0.2;
        let target_vel = [
            self.vel.x + accel_ne[0] * LOOKAHEAD_S,
            self.vel.y + accel_ne[1] * LOOKAHEAD_S,
        ];
        let target = if target_vel[0].hypot(target_vel[1]) > STEER_MIN_SPEED_MPS {
            target_vel[1].atan2(target_vel[0])
        } else {
            self.heading
        };
        let err = wrap(target - self.heading);
        let acc = p.omega * p.omega * err - 2.0 * p.xi * p.omega * self.heading_rate;
        self.heading_rate += acc * dt;
        self.heading = wrap(self.heading + self.heading_rate * dt);
        let (s, c) = self.heading.sin_cos();
        let thrust = (accel_ne[0] * c + accel_ne[1] * s).clamp(-0.5 * p.max_accel, p.max_accel);
        let a = Vector3::new(c * thrust, s * thrust, 0.0) - self.vel * p.drag;
        self.vel += a * dt;
        self.pos += self.vel * dt;
    }
}

/// ArduCopter's handling of a climb-rate demand in GUIDED / GUIDED_NOGPS, which the thesis's
/// first-order model (and this plant's `tau_w_s`) leaves out: AC_PosControl shapes the
/// demanded climb rate into a target whose acceleration is limited by WPNAV_ACCEL_Z and
/// whose jerk by PSC_JERK_Z (`shape_vel_accel`, linear part). The real copter's dead time
/// (≈ 0.1 s to the first change, `sitl/ardupilot/step_response.py`) is the jerk-limited start
/// of the shaped target, so no pure delay is added. The constants are ArduCopter 4.6's
/// defaults, written here independently of the daemon's `[profile.ardupilot]`, so that a
/// controller whose model of the response is wrong fails in the built-in SITL too.
#[derive(Clone, Debug, PartialEq)]
pub struct ArducopterClimb {
    vel: f64,
    accel: f64,
    accel_max: f64,
    jerk_max: f64,
}

impl ArducopterClimb {
    /// WPNAV_ACCEL_Z's default: largest vertical acceleration of the shaped target [m/s²].
    pub const ACCEL_MAX_MPS2: f64 = 1.0;
    /// PSC_JERK_Z's default: largest jerk of the shaped target [m/s³].
    pub const JERK_MAX_MPS3: f64 = 5.0;
    /// Time constant of ArduCopter's vertical velocity loop (PSC_VELZ_P, PSC_ACCZ_*) on
    /// the shaped target [s]: the plant's `tau_w_s` in the ArduPilot profile.
    pub const VELOCITY_LOOP_TAU_S: f64 = 0.1;

    /// At rest, climbing at `climb_mps`, with ArduCopter's default limits.
    pub fn new(climb_mps: f64) -> Self {
        Self::with_limits(climb_mps, Self::ACCEL_MAX_MPS2, Self::JERK_MAX_MPS3)
    }

    /// Likewise with the vehicle's WPNAV_ACCEL_Z [m/s²] and PSC_JERK_Z [m/s³]; values that
    /// are not positive fall back to the defaults (ArduCopter constrains them likewise).
    pub fn with_limits(climb_mps: f64, accel_max_mps2: f64, jerk_max_mps3: f64) -> Self {
        let positive = |v: f64, default: f64| if v > 0.0 && v.is_finite() { v } else { default };
        Self {
            vel: climb_mps,
            accel: 0.0,
            accel_max: positive(accel_max_mps2, Self::ACCEL_MAX_MPS2),
            jerk_max: positive(jerk_max_mps3, Self::JERK_MAX_MPS3),
        }
    }

    /// New limits (a parameter changed), keeping the present climb and acceleration.
    pub fn set_limits(&mut self, accel_max_mps2: f64, jerk_max_mps3: f64) {
        let fresh = Self::with_limits(self.vel, accel_max_mps2, jerk_max_mps3);
        self.accel_max = fresh.accel_max;
        self.jerk_max = fresh.jerk_max;
    }

    /// The shaped climb-rate target after `dt` [s] with `demand` [m/s] just arrived.
    pub fn step(&mut self, demand: f64, dt: f64) -> f64 {
        let kpa = self.jerk_max / self.accel_max;
        let accel_target = (kpa * (demand - self.vel)).clamp(-self.accel_max, self.accel_max);
        let jerk = (kpa * (accel_target - self.accel)).clamp(-self.jerk_max, self.jerk_max);
        self.accel += jerk * dt;
        self.vel += self.accel * dt;
        self.vel
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> DroneParams {
        DroneParams::new(&Config::default())
    }

    fn high_surface() -> Surface {
        Surface {
            deck_ned: Vector3::new(1000.0, 1000.0, 0.0),
            deck_vel: Vector3::zeros(),
            radius_m: 1.0,
        }
    }

    fn fly(cmd: DroneCommand, seconds: f64) -> DroneState {
        let p = params();
        let mut s = DroneState::at_rest(Vector3::new(0.0, 0.0, -10.0), 0.0);
        let dt = 0.001;
        for _ in 0..(seconds / dt) as usize {
            s.step(&p, &cmd, Vector3::zeros(), &high_surface(), dt);
        }
        s
    }

    #[test]
    fn hover_holds_altitude() {
        let s = fly(
            DroneCommand {
                roll: 0.0,
                pitch: 0.0,
                yaw: 0.0,
                thrust: ThrustCommand::ClimbRate(0.0),
            },
            3.0,
        );
        assert!((s.pos.z + 10.0).abs() < 1e-6 && s.vel.norm() < 1e-6);
    }

    #[test]
    fn nose_down_pitch_accelerates_forward() {
        // Facing north (yaw 0): negative pitch moves the drone north.
        let s = fly(
            DroneCommand {
                roll: 0.0,
                pitch: -0.1,
                yaw: 0.0,
                thrust: ThrustCommand::ClimbRate(0.0),
            },
            2.0,
        );
        assert!(s.vel.x > 0.5 && s.vel.y.abs() < 1e-6, "{:?}", s.vel);
    }

    #[test]
    fn right_roll_accelerates_to_the_right() {
        // Facing east (yaw π/2): right is south.
        let yaw = std::f64::consts::FRAC_PI_2;
        let p = params();
        let mut s = DroneState::at_rest(Vector3::new(0.0, 0.0, -10.0), yaw);
        for _ in 0..2000 {
            s.step(
                &p,
                &DroneCommand {
                    roll: 0.1,
                    pitch: 0.0,
                    yaw,
                    thrust: ThrustCommand::ClimbRate(0.0),
                },
                Vector3::zeros(),
                &high_surface(),
                0.001,
            );
        }
        assert!(s.vel.x < -0.5 && s.vel.y.abs() < 0.05, "{:?}", s.vel);
    }

    #[test]
    fn climb_rate_command_is_followed_with_the_vertical_time_constant() {
        let s = fly(
            DroneCommand {
                roll: 0.0,
                pitch: 0.0,
                yaw: 0.0,
                thrust: ThrustCommand::ClimbRate(1.0),
            },
            2.0,
        );
        assert!((-s.vel.z - 1.0).abs() < 0.01, "climb {}", -s.vel.z);
    }

    #[test]
    fn px4_hover_thrust_holds_altitude() {
        let s = fly(
            DroneCommand {
                roll: 0.0,
                pitch: 0.0,
                yaw: 0.0,
                thrust: ThrustCommand::Normalised {
                    thrust: 0.5,
                    hover: 0.5,
                },
            },
            2.0,
        );
        assert!(s.vel.norm() < 1e-9);
    }

    #[test]
    fn lands_on_the_deck_and_rides_with_it() {
        let p = params();
        let mut s = DroneState::at_rest(Vector3::new(0.0, 0.0, -2.0), 0.0);
        let deck = Surface {
            deck_ned: Vector3::new(0.0, 0.0, -0.5),
            deck_vel: Vector3::new(1.0, 0.0, 0.0),
            radius_m: 1.0,
        };
        for _ in 0..5000 {
            s.step(
                &p,
                &DroneCommand {
                    roll: 0.0,
                    pitch: 0.0,
                    yaw: 0.0,
                    thrust: ThrustCommand::ClimbRate(-0.5),
                },
                Vector3::zeros(),
                &deck,
                0.001,
            );
        }
        assert!(s.on_surface);
        assert!((s.pos.z + 0.5).abs() < 1e-9);
        assert_eq!(s.vel, deck.deck_vel);
    }

    #[test]
    fn hull_turns_then_thrusts_toward_the_command() {
        let p = HullParams::new(&Config::default());
        let mut h = HullState {
            pos: Vector3::zeros(),
            vel: Vector3::zeros(),
            heading: 0.0,
            heading_rate: 0.0,
        };
        for _ in 0..10_000 {
            h.step(&p, [0.0, 1.0], 0.001); // east
        }
        // Heading east, give or take the north drift that drag is still removing.
        assert!(
            (h.heading - std::f64::consts::FRAC_PI_2).abs() < 0.1,
            "{h:?}"
        );
        assert!(
            h.vel.y > 1.5 && h.vel.x.abs() < 0.3 && h.pos.y > 0.0,
            "{h:?}"
        );
        // Braking keeps the heading and reverses thrust.
        let heading = h.heading;
        let v0 = h.vel.y;
        for _ in 0..500 {
            h.step(&p, [0.0, -1.0], 0.001);
        }
        assert!(
            (h.heading - heading).abs() < 0.5,
            "it did not turn round: {h:?}"
        );
        assert!(h.vel.y < v0);
    }

    /// The real ArduCopter 4.6 SITL's climb rate answering climb-rate steps mid-air
    /// (`sitl/ardupilot/step_response.py`, pymavlink only): `(t, demand, climb)`.
    fn real_arducopter_steps() -> Vec<(f64, f64, f64)> {
        include_str!("../../../../tests/data/arducopter-climb-steps.csv")
            .lines()
            .skip(1)
            .map(|l| {
                let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
                (v[0], v[1], v[2])
            })
            .collect()
    }

    /// RMS [m/s] between the recorded climb and this plant replaying the recorded demands
    /// from the first recorded climb rate, with (`shaped`) or without ArduCopter's shaping.
    fn replay_rms(rows: &[(f64, f64, f64)], tau_w_s: f64, shaped: bool) -> f64 {
        let p = DroneParams {
            tau_w_s,
            ..params()
        };
        let mut s = DroneState::at_rest(Vector3::new(0.0, 0.0, -10.0), 0.0);
        s.vel.z = -rows[0].2;
        let mut shaper = ArducopterClimb::new(rows[0].2);
        let dt = 0.001;
        let mut t = rows[0].0;
        let mut sse = 0.0;
        let mut demand = rows[0].1;
        for &(tm, d, climb) in rows {
            while t < tm {
                let w = if shaped {
                    shaper.step(demand, dt)
                } else {
                    demand
                };
                let cmd = DroneCommand {
                    roll: 0.0,
                    pitch: 0.0,
                    yaw: 0.0,
                    thrust: ThrustCommand::ClimbRate(w),
                };
                s.step(&p, &cmd, Vector3::zeros(), &high_surface(), dt);
                t += dt;
            }
            demand = d;
            sse += (-s.vel.z - climb).powi(2);
        }
        (sse / rows.len() as f64).sqrt()
    }

    #[test]
    fn the_ardupilot_profile_climbs_like_the_real_arducopter() {
        // Measured on the real SITL, not derived from this code: the built-in ArduPilot
        // profile must answer the same demands as closely as a model of this size can, and
        // clearly closer than the thesis's first-order response without the shaping (which
        // hid the real copter's lag from the fast tests).
        let rows = real_arducopter_steps();
        assert!(
            rows.len() > 500 && rows.iter().any(|r| r.1 < -0.9) && rows.iter().any(|r| r.1 > 0.4)
        );
        let builtin = replay_rms(&rows, ArducopterClimb::VELOCITY_LOOP_TAU_S, true);
        let thesis = replay_rms(&rows, Config::default().uav.tau_w_s, false);
        eprintln!(
            "climb-rate RMS against the real ArduCopter: built-in {builtin:.4} m/s, thesis model {thesis:.4} m/s"
        );
        assert!(
            builtin < 0.08,
            "built-in ArduPilot profile off by {builtin:.4} m/s RMS"
        );
        assert!(
            builtin < 0.75 * thesis,
            "built-in {builtin:.4} vs thesis {thesis:.4}"
        );
    }
}
