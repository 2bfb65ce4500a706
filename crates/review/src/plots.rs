//! The review's figures, as PNG and SVG (plotters): each with a title, axis labels with
//! units and a legend.
//!
//! | file | shows |
//! |---|---|
//! | `altitude` | height above the deck vs time, with the safe height hs and the lowest safe height h_min(d) at the current distance (the cone); over a heaving deck, the deck's predicted height beside the drone's, and the cone above the deck |
//! | `top_view` | both tracks seen from above (east/north), start and end marked |
//! | `setpoints` | tilt and thrust of every SET_ATTITUDE_TARGET vs time |
//! | `distance_age` | horizontal distance to the boat, and the age of the boat data used |
//! | `solve_time` | histogram of the drone's control-step times |

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use mavlink::dialects::ardupilotmega::MavMessage;

use crate::review::FlightLogs;
use rendezvous_core::config::Config;
use rendezvous_core::mission::record::DroneDecision;
use rendezvous_core::safety::SafetyGeometry;

const WIDE: (u32, u32) = (1100, 620);
const SQUARE: (u32, u32) = (820, 820);
/// The figures' font family: the font shipped in `crates/review/fonts/` (DejaVu Sans, cut
/// to the characters the figures use), drawn by plotters' pure-Rust `ab_glyph` renderer, so
/// that neither fontconfig nor FreeType is linked and no system font is needed.
const FONT: &str = "sans-serif";
static FONT_BYTES: &[u8] = include_bytes!("../fonts/DejaVuSans-subset.ttf");

/// Registers [`FONT`] once per process: whether it could be (`false`: the bytes are not a
/// font, and no text can be drawn).
fn font_registered() -> bool {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *REGISTERED
        .get_or_init(|| plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES).is_ok())
}

#[derive(Clone, Copy)]
enum Style {
    Line,
    Dashed,
    Dots,
}

struct Series {
    name: String,
    points: Vec<(f64, f64)>,
    color: RGBColor,
    style: Style,
}

struct Panel {
    title: String,
    x_label: &'static str,
    y_label: &'static str,
    series: Vec<Series>,
    /// Same scale on both axes (maps).
    equal: bool,
}

enum Figure {
    Panels {
        stem: &'static str,
        title: String,
        size: (u32, u32),
        panels: Vec<Panel>,
    },
    Histogram {
        stem: &'static str,
        title: String,
        x_label: &'static str,
        values: Vec<f64>,
    },
}

fn series(name: &str, points: Vec<(f64, f64)>, color: RGBColor, style: Style) -> Series {
    Series {
        name: name.into(),
        points: points
            .into_iter()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .collect(),
        color,
        style,
    }
}

const DRONE: RGBColor = RGBColor(31, 119, 180);
const BOAT: RGBColor = RGBColor(214, 39, 40);
const LIMIT: RGBColor = RGBColor(90, 90, 90);
const ACCENT: RGBColor = RGBColor(255, 127, 14);

/// What the figures are drawn from: the decision records (with the drone's own state where
/// it had one), the `.tlog`'s frames and its clock.
struct Sources<'a> {
    logs: &'a FlightLogs,
    config: &'a Config,
    geometry: SafetyGeometry,
    with_own: Vec<(
        &'a DroneDecision,
        rendezvous_core::mission::record::DroneState,
    )>,
    records: &'a [crate::tlog::TlogRecord],
    t0_us: u64,
}

impl<'a> Sources<'a> {
    fn new(logs: &'a FlightLogs, config: &'a Config) -> Self {
        let records = logs.tlog.as_ref().map_or(&[][..], |t| &t.records[..]);
        Self {
            logs,
            config,
            geometry: SafetyGeometry::new(config),
            with_own: logs
                .drone
                .iter()
                .filter_map(|d| d.own.map(|o| (d, o)))
                .collect(),
            records,
            t0_us: records.first().map_or(0, |r| r.unix_us),
        }
    }

    /// A `.tlog` time as seconds since its first frame.
    fn secs(&self, us: u64) -> f64 {
        us.saturating_sub(self.t0_us) as f64 * 1e-6
    }
}

/// Builds the figures the logs allow.
fn figures(logs: &FlightLogs, config: &Config) -> Vec<Figure> {
    let src = Sources::new(logs, config);
    [
        altitude(&src),
        top_view(&src),
        setpoints(&src),
        distance_age(&src),
        step_times(&src),
    ]
    .into_iter()
    .flatten()
    .collect()
}

/// Height above the deck with the safety envelope (or, without decision records, the
/// `.tlog`'s altitude).
fn altitude(src: &Sources<'_>) -> Option<Figure> {
    if src.with_own.is_empty() {
        return tlog_altitude(src);
    }
    let (config, geometry) = (src.config, &src.geometry);
    let h: Vec<_> = src.with_own.iter().map(|(d, o)| (d.t_s, o.h)).collect();
    // A heaving deck: the heights are above its mean, the cone rides on the deck.
    let deck: Vec<_> = src
        .with_own
        .iter()
        .filter_map(|(d, _)| d.deck_z_m.map(|z| (d.t_s, z)))
        .collect();
    let heaves = deck.iter().any(|(_, z)| z.abs() > 1e-3);
    let envelope: Vec<_> = src
        .with_own
        .iter()
        .filter_map(|(d, _)| {
            d.distance_m.map(|dist| {
                let cone = geometry.min_height(dist).max(0.0);
                (d.t_s, cone + d.deck_z_m.unwrap_or(0.0))
            })
        })
        .collect();
    let t_end = h.last().map_or(0.0, |p| p.0);
    let t_start = h.first().map_or(0.0, |p| p.0);
    let hs = config.safety.hs_m;
    let mut lines = vec![
        series("drone height h", h, DRONE, Style::Line),
        series(
            "lowest safe height h_min(d) at the current distance",
            envelope,
            BOAT,
            Style::Dashed,
        ),
        series(
            "safe height hs",
            vec![(t_start, hs), (t_end, hs)],
            LIMIT,
            Style::Dashed,
        ),
    ];
    if heaves {
        lines.push(series(
            "deck height (the boat's heave estimate, predicted)",
            deck,
            ACCENT,
            Style::Line,
        ));
    }
    Some(Figure::Panels {
        stem: "altitude",
        title: "Height above the deck".into(),
        size: WIDE,
        panels: vec![Panel {
            title: String::new(),
            x_label: "time [s]",
            y_label: if heaves {
                "height above the deck's mean [m]"
            } else {
                "height above deck [m]"
            },
            series: lines,
            equal: false,
        }],
    })
}

/// The altitude of the `.tlog`'s LOCAL_POSITION_NED, when there are no decision records.
fn tlog_altitude(src: &Sources<'_>) -> Option<Figure> {
    let alt: Vec<_> = src
        .records
        .iter()
        .filter_map(|r| match &r.message {
            MavMessage::LOCAL_POSITION_NED(p) => Some((src.secs(r.unix_us), -f64::from(p.z))),
            _ => None,
        })
        .collect();
    if alt.is_empty() {
        return None;
    }
    Some(Figure::Panels {
        stem: "altitude",
        title: "Altitude (LOCAL_POSITION_NED, above the EKF origin)".into(),
        size: WIDE,
        panels: vec![Panel {
            title: String::new(),
            x_label: "time [s]",
            y_label: "altitude [m]",
            series: vec![series("drone −z", alt, DRONE, Style::Line)],
            equal: false,
        }],
    })
}

/// Both tracks from above.
fn top_view(src: &Sources<'_>) -> Option<Figure> {
    let drone = &src.logs.drone;
    let drone_track: Vec<_> = if src.with_own.is_empty() {
        src.records
            .iter()
            .filter_map(|r| match &r.message {
                MavMessage::LOCAL_POSITION_NED(p) => Some((f64::from(p.y), f64::from(p.x))),
                _ => None,
            })
            .collect()
    } else {
        src.with_own.iter().map(|(_, o)| (o.px, o.py)).collect()
    };
    let boat_track: Vec<_> = if src.logs.boat.is_empty() {
        drone
            .iter()
            .filter_map(|d| d.boat.map(|b| (b.px, b.py)))
            .collect()
    } else {
        // Up to the drone's last step (the boat runs on until the drone says it is done).
        let end = drone.last().map_or(f64::INFINITY, |d| d.t_s);
        src.logs
            .boat
            .iter()
            .filter(|b| b.t_s <= end)
            .map(|b| (b.own.px, b.own.py))
            .collect()
    };
    let (&first, &last) = (drone_track.first()?, drone_track.last()?);
    let mut s = vec![series("drone", drone_track, DRONE, Style::Line)];
    let mut ends = vec![first, last];
    if let (Some(a), Some(b)) = (boat_track.first(), boat_track.last()) {
        ends.extend([*a, *b]);
    }
    if !boat_track.is_empty() {
        s.push(series("boat", boat_track, BOAT, Style::Line));
    }
    s.push(series("start and end points", ends, LIMIT, Style::Dots));
    Some(Figure::Panels {
        stem: "top_view",
        title: "Tracks seen from above".into(),
        size: SQUARE,
        panels: vec![Panel {
            title: String::new(),
            x_label: "east [m]",
            y_label: "north [m]",
            series: s,
            equal: true,
        }],
    })
}

/// Tilt and thrust of the setpoints sent: from the `.tlog`, else from the decision records.
fn setpoints(src: &Sources<'_>) -> Option<Figure> {
    let mut tilt = Vec::new();
    let mut thrust = Vec::new();
    for r in src.records {
        if let MavMessage::SET_ATTITUDE_TARGET(s) = &r.message {
            let [w, x, y, z] = s.q.map(f64::from);
            let n2 = w * w + x * x + y * y + z * z;
            let c = if n2 > 0.0 {
                1.0 - 2.0 * (x * x + y * y) / n2
            } else {
                1.0
            };
            tilt.push((src.secs(r.unix_us), c.clamp(-1.0, 1.0).acos().to_degrees()));
            thrust.push((src.secs(r.unix_us), f64::from(s.thrust)));
        }
    }
    if tilt.is_empty() {
        for d in &src.logs.drone {
            if let Some(s) = d.setpoint {
                let c = (s.roll_rad.cos() * s.pitch_rad.cos()).clamp(-1.0, 1.0);
                tilt.push((d.t_s, c.acos().to_degrees()));
                thrust.push((d.t_s, f64::from(s.thrust)));
            }
        }
    }
    let (t0, t1) = (tilt.first()?.0, tilt.last()?.0);
    let limit = src.config.uav.tilt_limit_deg;
    Some(Figure::Panels {
        stem: "setpoints",
        title: "Attitude setpoints sent (SET_ATTITUDE_TARGET)".into(),
        size: (1100, 820),
        panels: vec![
            Panel {
                title: "tilt".into(),
                x_label: "time [s]",
                y_label: "tilt [deg]",
                series: vec![
                    series("tilt of the setpoint", tilt, DRONE, Style::Line),
                    series(
                        "tilt limit",
                        vec![(t0, limit), (t1, limit)],
                        LIMIT,
                        Style::Dashed,
                    ),
                ],
                equal: false,
            },
            Panel {
                title: "thrust".into(),
                x_label: "time [s]",
                y_label: "thrust [0..1]",
                series: vec![series("thrust field", thrust, ACCENT, Style::Line)],
                equal: false,
            },
        ],
    })
}

/// The distance to the boat and the age of its data.
fn distance_age(src: &Sources<'_>) -> Option<Figure> {
    let drone = &src.logs.drone;
    let distance: Vec<_> = drone
        .iter()
        .filter_map(|d| d.distance_m.map(|x| (d.t_s, x)))
        .collect();
    let age: Vec<_> = drone
        .iter()
        .filter_map(|d| d.peer_age_steps.map(|a| (d.t_s, a as f64)))
        .collect();
    if distance.is_empty() && age.is_empty() {
        return None;
    }
    let ds = src.config.safety.ds_m;
    let zone = drone
        .first()
        .zip(drone.last())
        .map(|(a, b)| vec![(a.t_s, ds), (b.t_s, ds)])
        .unwrap_or_default();
    Some(Figure::Panels {
        stem: "distance_age",
        title: "Distance to the boat and age of the boat's data".into(),
        size: (1100, 820),
        panels: vec![
            Panel {
                title: "horizontal distance".into(),
                x_label: "time [s]",
                y_label: "distance [m]",
                series: vec![
                    series("drone–boat distance d", distance, DRONE, Style::Line),
                    series("landing zone ds", zone, LIMIT, Style::Dashed),
                ],
                equal: false,
            },
            Panel {
                title: "boat data age".into(),
                x_label: "time [s]",
                y_label: "age l [steps]",
                series: vec![series(
                    "age of the boat plan/state used",
                    age,
                    BOAT,
                    Style::Dots,
                )],
                equal: false,
            },
        ],
    })
}

/// The histogram of the drone's control-step times.
fn step_times(src: &Sources<'_>) -> Option<Figure> {
    let steps: Vec<f64> = src
        .logs
        .drone
        .iter()
        .filter(|d| d.setpoint.is_some() && d.step_ms > 0.0)
        .map(|d| d.step_ms)
        .collect();
    if steps.is_empty() {
        return None;
    }
    let p = crate::review::Percentiles::of(&steps);
    Some(Figure::Histogram {
        stem: "solve_time",
        title: format!(
            "Drone control-step time (p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms)",
            p.p50, p.p99, p.max
        ),
        x_label: "step time [ms]",
        values: steps,
    })
}

/// Writes every figure the logs allow into `dir` as PNG and SVG; returns the files written
/// and, for each figure that failed, why.
pub fn write_plots(logs: &FlightLogs, config: &Config, dir: &Path) -> (Vec<PathBuf>, Vec<String>) {
    let mut written = Vec::new();
    let mut failed = Vec::new();
    if let Err(e) = std::fs::create_dir_all(dir) {
        failed.push(format!("cannot create {}: {e}", dir.display()));
        return (written, failed);
    }
    if !font_registered() {
        failed.push("the plots' built-in font could not be loaded: no figure drawn".into());
        return (written, failed);
    }
    for fig in figures(logs, config) {
        let (stem, size) = match &fig {
            Figure::Panels { stem, size, .. } => (*stem, *size),
            Figure::Histogram { stem, .. } => (*stem, WIDE),
        };
        let png = dir.join(format!("{stem}.png"));
        let svg = dir.join(format!("{stem}.svg"));
        let r = draw(BitMapBackend::new(&png, size).into_drawing_area(), &fig);
        match r {
            Ok(()) => written.push(png),
            Err(e) => failed.push(format!("{}: {e}", png.display())),
        }
        match draw(SVGBackend::new(&svg, size).into_drawing_area(), &fig) {
            Ok(()) => written.push(svg),
            Err(e) => failed.push(format!("{}: {e}", svg.display())),
        }
    }
    (written, failed)
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, fig: &Figure) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(err)?;
    match fig {
        Figure::Panels { title, panels, .. } => {
            let body = root.titled(title, (FONT, 26).into_font()).map_err(err)?;
            let areas = body.split_evenly((panels.len(), 1));
            for (area, panel) in areas.iter().zip(panels) {
                draw_panel(area, panel).map_err(err)?;
            }
        }
        Figure::Histogram {
            title,
            x_label,
            values,
            ..
        } => draw_histogram(&root, title, x_label, values).map_err(err)?,
    }
    root.present().map_err(err)
}

fn bounds(points: impl Iterator<Item = (f64, f64)>) -> ((f64, f64), (f64, f64)) {
    let mut x = (f64::INFINITY, f64::NEG_INFINITY);
    let mut y = (f64::INFINITY, f64::NEG_INFINITY);
    for (a, b) in points {
        x = (x.0.min(a), x.1.max(a));
        y = (y.0.min(b), y.1.max(b));
    }
    let pad = |(lo, hi): (f64, f64)| {
        if !lo.is_finite() {
            return (0.0, 1.0);
        }
        let span = (hi - lo).max(1e-3);
        (lo - 0.05 * span, hi + 0.05 * span)
    };
    (pad(x), pad(y))
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (mut xr, mut yr) = bounds(panel.series.iter().flat_map(|s| s.points.iter().copied()));
    if panel.equal {
        let half = 0.5 * (xr.1 - xr.0).max(yr.1 - yr.0);
        let (cx, cy) = (0.5 * (xr.0 + xr.1), 0.5 * (yr.0 + yr.1));
        xr = (cx - half, cx + half);
        yr = (cy - half, cy + half);
    }
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, (FONT, 18))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)?;
    chart
        .configure_mesh()
        .x_desc(panel.x_label)
        .y_desc(panel.y_label)
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 16))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for s in &panel.series {
        let color = s.color;
        let drawn = match s.style {
            Style::Line => chart.draw_series(LineSeries::new(
                s.points.iter().copied(),
                color.stroke_width(2),
            ))?,
            Style::Dashed => chart.draw_series(DashedLineSeries::new(
                s.points.iter().copied(),
                8,
                5,
                color.stroke_width(2),
            ))?,
            Style::Dots => {
                chart.draw_series(s.points.iter().map(|&p| Circle::new(p, 3, color.filled())))?
            }
        };
        drawn.label(s.name.as_str()).legend(move |(x, y)| {
            PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(3))
        });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font((FONT, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

fn draw_histogram<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    x_label: &str,
    values: &[f64],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    const BINS: usize = 40;
    let lo = 0.0;
    let hi = values.iter().copied().fold(0.0, f64::max).max(1e-3) * 1.02;
    let width = (hi - lo) / BINS as f64;
    let mut counts = [0usize; BINS];
    for &v in values {
        let i = (((v - lo) / width) as usize).min(BINS - 1);
        counts[i] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1).max(1) as f64 * 1.1;
    let mut chart = ChartBuilder::on(root)
        .caption(title, (FONT, 22))
        .margin(14)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(lo..hi, 0.0..top)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc("control steps")
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 16))
        .draw()?;
    chart
        .draw_series(counts.iter().enumerate().map(|(i, &n)| {
            let x0 = lo + i as f64 * width;
            Rectangle::new([(x0, 0.0), (x0 + width * 0.92, n as f64)], DRONE.filled())
        }))?
        .label("steps per bin")
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], DRONE.filled()));
    chart
        .configure_series_labels()
        .label_font((FONT, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}
