//! `rendezvous autopilot`: the built-in simulated autopilot (ArduCopter/PX4, or ArduRover
//! with `--vehicle boat`) on a UDP socket, for the daemons run by hand.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;

use rendezvous_core::config::Config;

use super::*;

#[derive(clap::Args, Debug)]
pub struct AutopilotArgs {
    /// UDP address to listen on. Every address that sends it a valid MAVLink frame becomes a
    /// client with a telemetry stream of its own; replies go to the client that asked.
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:14580")]
    listen: std::net::SocketAddr,
    /// Also send to udp:HOST:PORT from the start, before it says anything (as
    /// `sim_vehicle.py --out` and PX4's 14550 link do): how a ground station that listens, such
    /// as QGroundControl or MAVSDK on udpin://:14550, finds the vehicle. May be repeated.
    #[arg(long = "out", value_name = "udp:HOST:PORT", value_parser = parse_out)]
    out: Vec<std::net::SocketAddr>,
    /// Start on the ground at the scenario's start position, disarmed, instead of hovering
    /// armed at its start height (for a ground station's arm and take-off).
    #[arg(long)]
    on_ground: bool,
    /// Scenario file for the drone's start, wind and noise [default: built-in thesis scenario].
    #[arg(long, value_name = "F")]
    scenario: Option<PathBuf>,
    /// Autopilot profile, overriding the scenario's.
    #[arg(long, value_name = "P")]
    autopilot: Option<rendezvous_core::mavlink::Autopilot>,
    /// Stop after this long [s].
    #[arg(long, value_name = "S", default_value_t = 600.0)]
    timeout: f64,
    /// Which autopilot to be: `copter` (ArduCopter or PX4, per --autopilot) for `uav`, or
    /// `boat` (ArduRover, at the scenario's boat start) for `usv --mavlink`.
    #[arg(long, value_name = "V", default_value = "copter")]
    vehicle: SimulatedVehicle,
    /// Print one JSON object on stdout at the end: what the autopilot saw (setpoints or
    /// targets, signing; for the boat, every mode change with its time).
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    signing: SigningArgs,
}

/// `--out udp:HOST:PORT` (also `udpout:` or a bare `HOST:PORT`), resolved once.
fn parse_out(s: &str) -> Result<std::net::SocketAddr, String> {
    use std::net::ToSocketAddrs;
    let addr = s
        .strip_prefix("udp:")
        .or_else(|| s.strip_prefix("udpout:"))
        .unwrap_or(s);
    if addr.starts_with("tcp") || addr.starts_with("serial") {
        return Err(format!(
            "{s}: only UDP outputs are supported (udp:HOST:PORT)"
        ));
    }
    addr.to_socket_addrs()
        .map_err(|e| format!("{s}: not a UDP address HOST:PORT ({e})"))?
        .next()
        .ok_or_else(|| format!("{s}: {addr} resolves to no address"))
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum SimulatedVehicle {
    Copter,
    Boat,
}

pub fn autopilot(args: AutopilotArgs) -> Result<ExitCode> {
    use rendezvous_sitl::standalone::{self, Standalone};
    let mut scenario = scenario_or_thesis(&args.scenario)?;
    if let Some(a) = args.autopilot {
        scenario.autopilot = a;
    }
    let config = Config::default();
    let options = Standalone {
        scenario,
        signing: args.signing.load()?,
        outputs: args.out.clone(),
        on_ground: args.on_ground,
    };
    runtime()?.block_on(async {
        let socket = tokio::net::UdpSocket::bind(args.listen).await?;
        let shutdown = tokio_util::sync::CancellationToken::new();
        let stop = shutdown.clone();
        let timeout = args.timeout;
        tokio::spawn(async move {
            tokio::time::sleep(std::time::Duration::from_secs_f64(timeout)).await;
            stop.cancel();
        });
        if args.vehicle == SimulatedVehicle::Boat {
            eprintln!("simulated boat autopilot listening on {}", socket.local_addr()?);
            let run = standalone::boat(socket, &config, &options, shutdown.clone());
            let stats = until_signal(shutdown, run).await?;
            eprintln!(
                "{} velocity targets received; final mode {}",
                stats.targets, stats.final_mode
            );
            if args.json {
                println!("{}", serde_json::to_string(&stats)?);
            }
            return anyhow::Ok(());
        }
        eprintln!("simulated autopilot listening on {}", socket.local_addr()?);
        for out in &args.out {
            eprintln!("sending to {out}");
        }
        let run = standalone::copter(socket, &config, &options, shutdown.clone());
        let stats = until_signal(shutdown, run).await?;
        eprintln!(
            "{} setpoints received{}",
            stats.setpoints,
            stats.signing.map_or(String::new(), |s| format!(
                "; signing: {} signed sent, {} accepted, {} refused unsigned, {} refused bad signature, {} refused replayed",
                s.signed_sent, s.accepted_signed, s.rejected_unsigned, s.rejected_bad_signature, s.rejected_replay
            ))
        );
        if args.json {
            println!("{}", serde_json::to_string(&stats)?);
        }
        anyhow::Ok(())
    })?;
    Ok(ExitCode::SUCCESS)
}
