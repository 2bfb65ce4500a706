//! `rendezvous identify`: fits the autopilot's responses to the daemon's commands from a
//! flight log, as the thesis identified its drone's model from flight data.
//!
//! Each response — the climb rate to the climb-rate demand (ArduPilot's thrust field), roll
//! and pitch to their commands — is fitted as a first-order lag with a pure delay,
//! `τ·ẏ(t) = k·u(t − d) − y(t)`, by output error: the model is simulated from each
//! segment's first measured value with the logged commands (held between setpoints), and
//! τ, d (grid search) and k (least squares for each τ, d) minimise the RMS difference to the
//! measurement. Pure: takes decoded records, never opens a file.

use mavlink::dialects::ardupilotmega::MavMessage;
use serde::Serialize;

use crate::tlog::TlogRecord;
use rendezvous_core::mavlink::{self as mav, Autopilot, Mode, ThrustMapping};

/// Integration step of the simulated model [s].
const SIM_DT_S: f64 = 0.005;
/// Delays tried [s]: 0 to this, in steps of `DELAY_STEP_S`.
const MAX_DELAY_S: f64 = 0.8;
const DELAY_STEP_S: f64 = 0.01;
/// Time constants tried [s]: a geometric grid between these.
const TAU_RANGE_S: (f64, f64) = (0.02, 4.0);
const TAU_STEPS: usize = 240;
/// Samples in the external mode, armed and at least this high [m] above the autopilot's
/// origin are used (on the ground the response is the ground's).
const MIN_HEIGHT_M: f64 = 0.5;
/// A gap in the telemetry longer than this [s] starts a new segment.
const SEGMENT_GAP_S: f64 = 0.5;
/// A fit needs at least this many samples.
const MIN_SAMPLES: usize = 100;

/// One input–output series: commands `(t, u)` (held until the next) and measurements
/// `(t, y)`, in segments fitted from their own first measurement.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Series {
    pub commands: Vec<(f64, f64)>,
    pub segments: Vec<Vec<(f64, f64)>>,
}

/// A fitted first-order-plus-delay response.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Fit {
    /// Time constant τ [s].
    pub tau_s: f64,
    /// Pure delay d [s].
    pub delay_s: f64,
    /// Steady-state gain k [-].
    pub gain: f64,
    /// RMS of measurement − model (output error), in the response's unit.
    pub residual_rms: f64,
    /// RMS of the measurement about its mean, for scale.
    pub signal_rms: f64,
    /// Measurements used, and the time they span [s].
    pub samples: usize,
    pub span_s: f64,
}

/// What `identify` found in one log.
#[derive(Clone, Debug, Serialize)]
pub struct Identification {
    pub autopilot: Autopilot,
    /// Climb rate [m/s] to the climb-rate demand (ArduPilot profile).
    pub vertical: Option<Fit>,
    /// Roll and pitch [rad] to their commands.
    pub roll: Option<Fit>,
    pub pitch: Option<Fit>,
    /// WPNAV_SPEED_UP / WPNAV_SPEED_DN used to read thrust as a climb rate [m/s], and
    /// whether they came from the log (PARAM_VALUE) or the defaults.
    pub speed_up_mps: f64,
    pub speed_dn_mps: f64,
    pub speeds_from_log: bool,
    /// Why a response could not be fitted.
    pub notes: Vec<String>,
}

impl Identification {
    /// The configuration lines that put the fitted model into the controller.
    pub fn config_lines(&self) -> String {
        let profile = match self.autopilot {
            Autopilot::Ardupilot => "ardupilot",
            Autopilot::Px4 => "px4",
        };
        let mut out = format!("[profile.{profile}]\n");
        if let Some(v) = self.vertical {
            out += &format!(
                "tau_w_s = {:.2}           # [s] identified climb-rate time constant\nclimb_delay_s = {:.2}     # [s] identified climb-rate delay\n",
                v.tau_s, v.delay_s
            );
        }
        let delays: Vec<f64> = [self.roll, self.pitch]
            .iter()
            .flatten()
            .map(|f| f.delay_s + f.tau_s)
            .collect();
        if !delays.is_empty() {
            let mean = delays.iter().sum::<f64>() / delays.len() as f64;
            out += &format!(
                "attitude_delay_s = {mean:.2}  # [s] roll/pitch lag (delay + time constant), as a delay\n"
            );
        }
        out
    }
}

/// Logs fitted together are laid this far apart in time [s], so no segment or command of
/// one reaches into another.
const LOG_SPACING_S: f64 = 1.0e5;

/// Identifies the responses in one drone daemon's `.tlog` (records in file order).
pub fn identify(records: &[TlogRecord], autopilot: Autopilot) -> Identification {
    identify_many(&[records], autopilot)
}

/// Identifies the responses from several logs at once (one model fitted to all of them).
pub fn identify_many(logs: &[&[TlogRecord]], autopilot: Autopilot) -> Identification {
    let mut profile = ThrustMapping::new(autopilot, 9.8);
    let (mut up, mut dn) = (None, None);
    for r in logs.iter().flat_map(|l| l.iter()) {
        if let MavMessage::PARAM_VALUE(p) = &r.message {
            let id = String::from_utf8_lossy(&p.param_id.to_vec())
                .trim_end_matches('\0')
                .to_string();
            match id.as_str() {
                "WPNAV_SPEED_UP" => up = Some(f64::from(p.param_value) / 100.0),
                "WPNAV_SPEED_DN" => dn = Some(f64::from(p.param_value) / 100.0),
                _ => {}
            }
        }
    }
    let speeds_from_log = up.is_some() && dn.is_some();
    if let Some(u) = up.filter(|u| *u > 0.0) {
        profile.speed_up_mps = u;
    }
    if let Some(d) = dn.filter(|d| *d > 0.0) {
        profile.speed_dn_mps = d;
    }
    let mut series: [Series; 3] = Default::default();
    for (i, log) in logs.iter().enumerate() {
        let offset = i as f64 * LOG_SPACING_S;
        for (all, one) in series.iter_mut().zip(extract(log, autopilot, &profile)) {
            all.commands
                .extend(one.commands.iter().map(|&(t, u)| (t + offset, u)));
            all.segments.extend(
                one.segments
                    .into_iter()
                    .map(|seg| seg.into_iter().map(|(t, y)| (t + offset, y)).collect()),
            );
        }
    }
    let mut notes = Vec::new();
    let mut fit_named = |name: &str, s: &Series| {
        let f = fit(s);
        if f.is_none() {
            let n: usize = s.segments.iter().map(Vec::len).sum();
            notes.push(format!(
                "{name}: not enough data in the external mode, airborne ({n} samples, {} commands; need {MIN_SAMPLES})",
                s.commands.len()
            ));
        }
        f
    };
    let vertical = match autopilot {
        Autopilot::Ardupilot => fit_named("vertical", &series[0]),
        Autopilot::Px4 => None,
    };
    let roll = fit_named("roll", &series[1]);
    let pitch = fit_named("pitch", &series[2]);
    if autopilot == Autopilot::Px4 {
        notes.push(
            "vertical: PX4's thrust field is a thrust, not a climb-rate demand; the climb \
             response is the daemon's own (tau_w_s)"
                .into(),
        );
    }
    Identification {
        autopilot,
        vertical,
        roll,
        pitch,
        speed_up_mps: profile.speed_up_mps,
        speed_dn_mps: profile.speed_dn_mps,
        speeds_from_log,
        notes,
    }
}

/// The climb, roll and pitch series of a log: commands sent by the daemon (component 191),
/// measurements from the autopilot while it is armed in the external mode and airborne.
fn extract(records: &[TlogRecord], autopilot: Autopilot, profile: &ThrustMapping) -> [Series; 3] {
    let mut out: [Series; 3] = Default::default();
    let Some(t0) = records.first().map(|r| r.unix_us) else {
        return out;
    };
    let time = |r: &TlogRecord| (r.unix_us.saturating_sub(t0)) as f64 * 1e-6;
    let mut flying = false;
    let mut height = 0.0;
    let mut last_t: [Option<f64>; 3] = [None; 3];
    for r in records {
        let t = time(r);
        match &r.message {
            MavMessage::HEARTBEAT(h) if r.component_id == mav::AUTOPILOT_COMPONENT => {
                let armed = h.base_mode.contains(
                    mavlink::dialects::ardupilotmega::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
                );
                flying = armed && autopilot.copter().mode(h.custom_mode) == Mode::External;
            }
            MavMessage::SET_ATTITUDE_TARGET(sp)
                if r.component_id == mav::ONBOARD_COMPUTER_COMPONENT =>
            {
                let (roll, pitch, _) = mav::euler_of(sp.q);
                out[0].commands.push((t, profile.climb_rate_of(sp.thrust)));
                out[1].commands.push((t, roll));
                out[2].commands.push((t, pitch));
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                // Above the autopilot's origin (the take-off point, or the deck level).
                height = -f64::from(p.z);
                if flying && height >= MIN_HEIGHT_M {
                    push(&mut out[0], &mut last_t[0], t, -f64::from(p.vz));
                }
            }
            MavMessage::ATTITUDE(a) if flying && height >= MIN_HEIGHT_M => {
                push(&mut out[1], &mut last_t[1], t, a.roll.into());
                push(&mut out[2], &mut last_t[2], t, a.pitch.into());
            }
            _ => {}
        }
    }
    out
}

fn push(s: &mut Series, last: &mut Option<f64>, t: f64, y: f64) {
    if !y.is_finite() {
        return;
    }
    if last.is_none_or(|l| t - l > SEGMENT_GAP_S) || s.segments.is_empty() {
        s.segments.push(Vec::new());
    }
    *last = Some(t);
    if let Some(seg) = s.segments.last_mut() {
        seg.push((t, y));
    }
}

/// The best first-order-plus-delay fit of a series, or `None` with too little data.
pub fn fit(s: &Series) -> Option<Fit> {
    let segments: Vec<&Vec<(f64, f64)>> = s.segments.iter().filter(|g| g.len() >= 2).collect();
    let samples: usize = segments.iter().map(|g| g.len()).sum();
    if samples < MIN_SAMPLES || s.commands.is_empty() {
        return None;
    }
    let all: Vec<f64> = segments
        .iter()
        .flat_map(|g| g.iter().map(|p| p.1))
        .collect();
    let mean = all.iter().sum::<f64>() / all.len() as f64;
    let signal_rms =
        (all.iter().map(|y| (y - mean).powi(2)).sum::<f64>() / all.len() as f64).sqrt();
    let span_s = segments.iter().map(|g| g[g.len() - 1].0 - g[0].0).sum();
    let mut best: Option<Fit> = None;
    let delays = (MAX_DELAY_S / DELAY_STEP_S).round() as usize;
    let ratio = (TAU_RANGE_S.1 / TAU_RANGE_S.0).powf(1.0 / (TAU_STEPS - 1) as f64);
    for di in 0..=delays {
        let delay = di as f64 * DELAY_STEP_S;
        for ti in 0..TAU_STEPS {
            let tau = TAU_RANGE_S.0 * ratio.powi(ti as i32);
            if let Some((gain, rms)) = error_of(s, &segments, tau, delay)
                && best.is_none_or(|b| rms < b.residual_rms)
            {
                best = Some(Fit {
                    tau_s: tau,
                    delay_s: delay,
                    gain,
                    residual_rms: rms,
                    signal_rms,
                    samples,
                    span_s,
                });
            }
        }
    }
    best
}

/// For one (τ, d): the least-squares gain and the RMS output error over every segment.
/// The model splits into the free response from the segment's first value and the forced
/// response to the commands, which is linear in the gain.
fn error_of(s: &Series, segments: &[&Vec<(f64, f64)>], tau: f64, delay: f64) -> Option<(f64, f64)> {
    let a = (-SIM_DT_S / tau).exp();
    // Pairs (free response, forced response for k = 1, measurement).
    let mut sxx = 0.0;
    let mut sxr = 0.0;
    let mut rows: Vec<(f64, f64, f64)> = Vec::new();
    for seg in segments {
        let (t_start, y0) = seg[0];
        let mut forced = 0.0;
        let mut free = y0;
        let mut t = t_start;
        let mut ci = s
            .commands
            .partition_point(|c| c.0 <= t_start - delay)
            .saturating_sub(1);
        for &(tm, ym) in seg.iter() {
            while t + SIM_DT_S <= tm {
                while ci + 1 < s.commands.len() && s.commands[ci + 1].0 <= t - delay {
                    ci += 1;
                }
                let u = if s.commands[ci].0 <= t - delay {
                    s.commands[ci].1
                } else {
                    0.0
                };
                forced = a * forced + (1.0 - a) * u;
                free *= a;
                t += SIM_DT_S;
            }
            rows.push((free, forced, ym));
            sxx += forced * forced;
            sxr += forced * (ym - free);
        }
    }
    if sxx <= 1e-12 {
        return None;
    }
    let gain = sxr / sxx;
    let sse: f64 = rows
        .iter()
        .map(|(f, x, y)| (y - f - gain * x).powi(2))
        .sum();
    Some((gain, (sse / rows.len() as f64).sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A known first-order-plus-delay response to a square wave, sampled at 50 Hz.
    fn synthetic(tau: f64, delay: f64, gain: f64, noise: f64) -> Series {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let command = |t: f64| {
            if (t / 2.0).floor() as i64 % 2 == 0 {
                0.8
            } else {
                -0.6
            }
        };
        let commands: Vec<(f64, f64)> = (0..400)
            .map(|k| (k as f64 * 0.05, command(k as f64 * 0.05)))
            .collect();
        let mut y = 0.0;
        let mut seg = Vec::new();
        let dt = 0.001;
        let mut t = 0.0;
        for k in 0..1000 {
            let tm = k as f64 * 0.02;
            while t < tm {
                let u = if t - delay >= 0.0 {
                    command(((t - delay) / 0.05).floor() * 0.05)
                } else {
                    0.0
                };
                y += dt * (gain * u - y) / tau;
                t += dt;
            }
            seg.push((tm, y + noise * (rng.random::<f64>() - 0.5)));
        }
        Series {
            commands,
            segments: vec![seg],
        }
    }

    #[test]
    fn a_known_lag_and_delay_are_found_again() {
        let f = fit(&synthetic(1.0, 0.25, 1.0, 0.0)).unwrap();
        assert!((f.tau_s - 1.0).abs() < 0.03, "{f:?}");
        assert!((f.delay_s - 0.25).abs() < 0.015, "{f:?}");
        assert!((f.gain - 1.0).abs() < 0.02, "{f:?}");
        assert!(f.residual_rms < 0.01 * f.signal_rms, "{f:?}");
        let g = fit(&synthetic(0.15, 0.05, 0.9, 0.02)).unwrap();
        assert!((g.tau_s - 0.15).abs() < 0.02, "{g:?}");
        assert!((g.delay_s - 0.05).abs() < 0.015, "{g:?}");
        assert!((g.gain - 0.9).abs() < 0.03, "{g:?}");
    }

    #[test]
    fn too_little_data_is_no_fit() {
        let mut s = synthetic(1.0, 0.2, 1.0, 0.0);
        s.segments[0].truncate(50);
        assert!(fit(&s).is_none());
        assert!(fit(&Series::default()).is_none());
    }
}
