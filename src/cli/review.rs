//! `rendezvous review` and `rendezvous identify`: what a flight's logs say afterwards.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};

use super::*;

#[derive(clap::Args, Debug)]
pub struct ReviewArgs {
    /// A .tlog file or a flight folder.
    #[arg(value_name = "PATH")]
    path: PathBuf,
    /// Write the figures (PNG and SVG) into this folder.
    #[arg(long, value_name = "DIR")]
    plot: Option<PathBuf>,
    /// Configuration the flight used, for its limits (tilt, touchdown, safety geometry)
    /// [default: built-in defaults].
    #[arg(long, value_name = "F")]
    config: Option<PathBuf>,
    /// Print exactly one JSON object on stdout instead of the report.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args, Debug)]
pub struct IdentifyArgs {
    /// .tlog files or flight folders holding drone.tlog; several are fitted together.
    #[arg(value_name = "FLIGHT_DIR|TLOG", required = true)]
    paths: Vec<PathBuf>,
    /// Autopilot profile the log was flown with: ardupilot or px4 [default: ardupilot].
    #[arg(long, value_name = "P", default_value = "ardupilot")]
    autopilot: rendezvous_core::mavlink::Autopilot,
    /// Print one JSON object on stdout instead of the text report.
    #[arg(long)]
    json: bool,
}

pub fn identify(args: IdentifyArgs) -> Result<ExitCode> {
    let mut logs = Vec::new();
    for p in &args.paths {
        let path = if p.is_dir() {
            p.join(rendezvous_daemon::logs::DRONE_TLOG)
        } else {
            p.clone()
        };
        let log = rendezvous_review::tlog::read_tlog_file(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        logs.push((path, log));
    }
    let records: Vec<&[rendezvous_review::tlog::TlogRecord]> =
        logs.iter().map(|(_, l)| l.records.as_slice()).collect();
    let id = rendezvous_review::identify::identify_many(&records, args.autopilot);
    if args.json {
        println!("{}", serde_json::to_string(&id)?);
    } else {
        for (path, log) in &logs {
            println!("{}: {} records", path.display(), log.records.len());
        }
        let show = |name: &str, unit: &str, f: &Option<rendezvous_review::identify::Fit>| {
            if let Some(f) = f {
                println!(
                    "{name}: tau {:.3} s, delay {:.3} s, gain {:.3}; residual RMS {:.4} {unit} (signal RMS {:.4}), {} samples over {:.1} s",
                    f.tau_s, f.delay_s, f.gain, f.residual_rms, f.signal_rms, f.samples, f.span_s
                );
            }
        };
        show("vertical (climb rate to demand)", "m/s", &id.vertical);
        show("roll", "rad", &id.roll);
        show("pitch", "rad", &id.pitch);
        if args.autopilot == rendezvous_core::mavlink::Autopilot::Ardupilot {
            println!(
                "thrust read as climb rate with WPNAV_SPEED_UP {:.2} m/s, WPNAV_SPEED_DN {:.2} m/s ({})",
                id.speed_up_mps,
                id.speed_dn_mps,
                if id.speeds_from_log {
                    "from the log"
                } else {
                    "ArduCopter's defaults: not in the log"
                }
            );
        }
        for n in &id.notes {
            println!("note: {n}");
        }
        println!("\nconfig keys:\n{}", id.config_lines());
    }
    let any = id.vertical.is_some() || id.roll.is_some() || id.pitch.is_some();
    Ok(if any {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    })
}

pub fn review(args: ReviewArgs) -> Result<ExitCode> {
    use rendezvous_review as review;
    let config = load_config(&args.config)?;
    let logs = review::load(&args.path)?;
    let mut report = review::review(&args.path, &logs, &config);
    let mut plots = Vec::new();
    if let Some(dir) = &args.plot {
        let (written, failed) = review::plots::write_plots(&logs, &config, dir);
        plots = written;
        for f in failed {
            report.problems.push(format!("plot not written: {f}"));
        }
    }
    if args.json {
        let mut v = serde_json::to_value(&report)?;
        v["plots"] = serde_json::to_value(&plots)?;
        println!("{v}");
    } else {
        for p in &plots {
            eprintln!("wrote {}", p.display());
        }
        print!("{}", review::render_text(&report));
    }
    Ok(if report.verdict == review::Verdict::LandedSafely {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    })
}
