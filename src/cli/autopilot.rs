//! `rendezvous autopilot`: the built-in simulated autopilot (ArduCopter/PX4, or ArduRover
//! with `--vehicle boat`) on a UDP socket, for the daemons run by hand.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;

use rendezvous_core::config::Config;

use super::*;

#[derive(clap::Args, Debug)]
pub struct AutopilotArgs {
    /// Where to listen: a UDP address HOST:PORT (every address that sends it a valid
    /// MAVLink frame becomes a client with a telemetry stream of its own; replies go to the
    /// client that asked), or serial:PATH:BAUD, a serial device as the flight controller's
    /// TELEM port (a pseudo-terminal, or a UART): the autopilot streams on it from the
    /// start, at no more than BAUD/10 bytes a second, dropping what its 2 KiB transmit
    /// buffer cannot hold, as a flight controller does.
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:14580", value_parser = parse_listen)]
    listen: Listen,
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

/// Where the autopilot listens.
#[derive(Clone, Debug)]
enum Listen {
    Udp(std::net::SocketAddr),
    Serial { path: PathBuf, baud: u32 },
}

/// `HOST:PORT` (or `udp:HOST:PORT`), or `serial:PATH:BAUD`.
fn parse_listen(s: &str) -> Result<Listen, String> {
    if s.starts_with("serial:") {
        return match rendezvous_core::mavlink::budget::serial_device(s) {
            Some((path, baud)) if !path.is_empty() && baud > 0 => Ok(Listen::Serial {
                path: PathBuf::from(path),
                baud,
            }),
            _ => Err(format!(
                "{s}: expected serial:PATH:BAUD, a device path and a baud rate (a number above 0)"
            )),
        };
    }
    let addr = s.strip_prefix("udp:").unwrap_or(s);
    addr.parse().map(Listen::Udp).map_err(|e| {
        format!("{s}: not HOST:PORT (an IP address and a port) nor serial:PATH:BAUD ({e})")
    })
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
    let mut options = Standalone {
        scenario,
        signing: args.signing.load()?,
        outputs: args.out.clone(),
        on_ground: args.on_ground,
    };
    runtime()?.block_on(async {
        let shutdown = tokio_util::sync::CancellationToken::new();
        let (socket, serial) = match &args.listen {
            Listen::Udp(addr) => (tokio::net::UdpSocket::bind(addr).await?, None),
            Listen::Serial { path, baud } => {
                let socket = tokio::net::UdpSocket::bind("127.0.0.1:0").await?;
                let endpoint = rendezvous_sitl::vehicle::serial::start(
                    path,
                    *baud,
                    socket.local_addr()?,
                    shutdown.clone(),
                )?;
                options.outputs.push(endpoint.udp_addr);
                eprintln!("serial endpoint on {} at {baud} baud", path.display());
                (socket, Some(endpoint.stats))
            }
        };
        let stop = shutdown.clone();
        let timeout = args.timeout;
        tokio::spawn(async move {
            tokio::time::sleep(std::time::Duration::from_secs_f64(timeout)).await;
            stop.cancel();
        });
        if args.vehicle == SimulatedVehicle::Boat {
            eprintln!("simulated boat autopilot listening on {}", socket.local_addr()?);
            let run = standalone::boat(socket, &config, &options, shutdown.clone());
            let stats = until_signal(shutdown.clone(), run).await?;
            shutdown.cancel();
            report_serial(serial).await;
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
        let stats = until_signal(shutdown.clone(), run).await?;
        shutdown.cancel();
        report_serial(serial).await;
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

/// The serial endpoint's counts on stderr, once the autopilot has stopped.
async fn report_serial(
    serial: Option<tokio::task::JoinHandle<rendezvous_sitl::vehicle::serial::SerialEndpointStats>>,
) {
    if let Some(task) = serial
        && let Ok(s) = task.await
    {
        eprintln!(
            "serial line at {} baud: {} bytes to the daemon, {} from it, {} frames dropped (transmit buffer full)",
            s.baud, s.to_daemon_bytes, s.from_daemon_bytes, s.dropped_frames
        );
    }
}
