//! The command line, one module per command: each parses its arguments (clap) and prints
//! what the library returns. Pass/fail policy lives in the library beside the summaries
//! (`SitlSummary::passes`, `SimSummary::passes`, `safety`), not here.

pub mod autopilot;
pub mod bench;
pub mod daemons;
pub mod flight;
pub mod review;

use std::path::PathBuf;

use anyhow::{Context, Result};

use rendezvous_core::config::{Algorithm, Config};

/// MAVLink 2 signing of the autopilot link; shared by `uav`, `usv` and `autopilot`.
#[derive(clap::Args, Debug)]
struct SigningArgs {
    /// Sign the MAVLink link with this key (64 hex digits or 32 raw bytes; the file must
    /// not be readable by others) and refuse unsigned input. The key the autopilot holds
    /// (e.g. MAVProxy `signing setup PASS`: the key is sha256 of PASS). Never logged.
    #[arg(long, value_name = "F")]
    mavlink_key: Option<PathBuf>,
    /// With --mavlink-key: still accept unsigned input (counted), e.g. while an autopilot
    /// is being moved to signing. Frames with a wrong signature are refused regardless.
    #[arg(long, requires = "mavlink_key")]
    mavlink_accept_unsigned: bool,
}

impl SigningArgs {
    fn load(&self) -> Result<Option<rendezvous_core::mavlink::signing::LinkSigning>> {
        link_signing(self.mavlink_key.as_deref(), self.mavlink_accept_unsigned)
    }
}

/// The autopilot link's signing with the key in `path` (`None`: unsigned), refusing unsigned
/// input unless `accept_unsigned`.
fn link_signing(
    path: Option<&std::path::Path>,
    accept_unsigned: bool,
) -> Result<Option<rendezvous_core::mavlink::signing::LinkSigning>> {
    let Some(path) = path else {
        return Ok(None);
    };
    Ok(Some(rendezvous_core::mavlink::signing::LinkSigning {
        key: rendezvous_daemon::keys::signing_key(path)?,
        link_id: 0,
        require: !accept_unsigned,
    }))
}

/// Where flight logs go; shared by `uav`, `usv` and `sitl`.
#[derive(clap::Args, Debug)]
struct LogArgs {
    /// Folder under which each flight gets its own folder (YYYYMMDD-HHMMSS-ROLE, UTC) with
    /// the .tlog, the decision log(s) and, for sitl, summary.json.
    #[arg(long, value_name = "DIR", default_value = "logs")]
    log_dir: PathBuf,
    /// Write no logs.
    #[arg(long)]
    no_log: bool,
}

impl LogArgs {
    /// The log root, unless logging is off.
    fn root(&self) -> Option<PathBuf> {
        (!self.no_log).then(|| self.log_dir.clone())
    }
}

/// Reads the pre-shared key, refusing files others can read.
fn read_key(path: &std::path::Path) -> Result<rendezvous_core::link::wire::Key> {
    Ok(rendezvous_daemon::keys::link_key(path)?)
}

/// The scenario file at `path`, or the built-in thesis scenario.
fn scenario_or_thesis(path: &Option<PathBuf>) -> Result<rendezvous_sitl::Scenario> {
    use rendezvous_sitl::Scenario;
    Ok(match path {
        Some(p) => Scenario::load(p)?,
        None => Scenario::thesis(),
    })
}

fn load_config(path: &Option<PathBuf>) -> Result<Config> {
    Ok(match path {
        Some(p) => rendezvous_daemon::files::load_config(p)?,
        None => Config::default(),
    })
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?)
}

/// Runs `work` until it ends or Ctrl-C/SIGTERM cancels `shutdown` (it then winds down).
async fn until_signal<T>(
    shutdown: tokio_util::sync::CancellationToken,
    work: impl std::future::Future<Output = T>,
) -> T {
    let stop = shutdown.clone();
    tokio::spawn(async move {
        let ctrl_c = tokio::signal::ctrl_c();
        #[cfg(unix)]
        {
            let mut term =
                match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                    Ok(t) => t,
                    Err(_) => {
                        let _ = ctrl_c.await;
                        stop.cancel();
                        return;
                    }
                };
            tokio::select! { _ = ctrl_c => {}, _ = term.recv() => {} }
        }
        #[cfg(not(unix))]
        let _ = ctrl_c.await;
        tracing::info!("signal received: shutting down");
        stop.cancel();
    });
    work.await
}

fn parse_height(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(h) => check_height(h),
        Err(e) => Err(format!("`{text}` is not a number: {e}")),
    }
}

/// A take-off height: in (0, 100] m.
fn check_height(h: f64) -> Result<f64, String> {
    if h.is_finite() && h > 0.0 && h <= 100.0 {
        Ok(h)
    } else {
        Err(format!("{h} is not a height in (0, 100] m"))
    }
}

/// The configuration flags `simulate` and `sitl` share.
#[derive(clap::Args, Debug)]
struct ControlArgs {
    /// Configuration file laid over the built-in defaults (see config/default.toml).
    #[arg(long, value_name = "F")]
    config: Option<PathBuf>,
    /// Landing algorithm [default: from the config, centralised].
    #[arg(long, value_name = "A", value_parser = parse_algorithm)]
    algorithm: Option<Algorithm>,
    /// Prediction horizon in steps [default: the algorithm's horizon in the config: 68, 79, 260].
    #[arg(long, value_name = "N")]
    horizon: Option<usize>,
}

impl ControlArgs {
    /// The configuration with these flags applied (not yet validated).
    fn config(&self) -> Result<Config> {
        let mut config = load_config(&self.config)?;
        if let Some(a) = self.algorithm {
            config.mpc.algorithm = a;
        }
        if let Some(n) = self.horizon {
            config.mpc.horizon.set(config.mpc.algorithm, n);
        }
        Ok(config)
    }
}

/// A parser for a library enum that takes one of `names` (listed in `--help` as clap lists a
/// value enum's) and parses it with its `FromStr`.
fn one_of<T>(names: &'static [&'static str]) -> impl clap::builder::TypedValueParser<Value = T>
where
    T: std::str::FromStr<Err = String> + Clone + Send + Sync + 'static,
{
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(names).try_map(|s| s.parse::<T>())
}

fn parse_algorithm(s: &str) -> Result<Algorithm, String> {
    s.parse()
}

/// Parses "A,B" into a pair.
fn parse_pair<T: std::str::FromStr>(s: &str) -> Result<(T, T), String>
where
    T::Err: std::fmt::Display,
{
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("expected two values as A,B, got `{s}`"))?;
    let one = |v: &str| v.trim().parse::<T>().map_err(|e| format!("`{v}`: {e}"));
    Ok((one(a)?, one(b)?))
}

fn progress_bar(len: u64, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} {elapsed}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message(what.to_string());
    bar
}
