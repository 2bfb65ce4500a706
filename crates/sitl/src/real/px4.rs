//! The real PX4 SITL with its SIH quadrotor (PX4's own rigid-body simulator, no Gazebo) as a
//! child process, for `rendezvous sitl --px4 DIR`: finding the binary and its ROMFS, giving
//! each vehicle its own instance, and the ports it talks on.
//!
//! PX4's start scripts call its modules through `px4-<module>` links beside the binary and
//! source `px4-alias.sh` from the `PATH`. `../shared/px4/bin/` holds those links flattened
//! into plain files, so every vehicle gets a folder of real links in its run folder, put
//! first on its `PATH`; a user's `build/px4_sitl_default` works the same way.
//!
//! Ports of instance I (PX4's `px4-rc.mavlink`): the onboard link sends to 14540+I and
//! listens on 14580+I (the daemon's link, through the relay that binds 14540+I); the
//! ground-station link listens on 18570+I and answers whoever speaks to it first from
//! localhost (the truth link). Above instance 9 PX4 folds the onboard ports together, so
//! instances are 1..=9.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicU16;

use thiserror::Error;

use super::ardupilot::claim_instance;
use rendezvous_core::mavlink::GeoOrigin;

/// The airframe PX4 starts (SIH quadrotor X).
const AUTOSTART: &str = "10040";
const SIM_MODEL: &str = "sihsim_quadx";
/// Instances handed out (PX4 shares the onboard port above 9; 0 is the user's own).
const INSTANCES: std::ops::RangeInclusive<u16> = 1..=9;
/// The onboard link sends here (+I); the relay listens.
const ONBOARD_REMOTE_BASE: u16 = 14540;
/// The ground-station link listens here (+I); the truth link speaks to it.
const GCS_LOCAL_BASE: u16 = 18570;
/// Every UDP port PX4 binds for instance I is one of these + I.
const LOCAL_BASES: [u16; 5] = [14580, 18570, 14280, 13030, 19450];

/// Errors starting a PX4 SITL vehicle.
#[derive(Debug, Error)]
pub enum Px4Error {
    #[error(
        "{dir}: no PX4 SITL {what} (expected bin/px4 and etc/init.d-posix/rcS, as in ../shared/px4/ or a PX4 build/px4_sitl_default)"
    )]
    Missing { dir: String, what: &'static str },
    #[error(
        "no free PX4 SITL instance among 1..=9: their UDP ports 14540+I, 14580+I, 18570+I are taken"
    )]
    NoInstance,
    #[error(
        "PX4 cannot run in {0}: it puts that folder on PATH, where the ':' in its name splits it (choose a --log-dir without ':')"
    )]
    ColonInPath(String),
    #[error("cannot start {binary}")]
    Spawn {
        binary: String,
        source: std::io::Error,
    },
}

/// A folder with a PX4 SITL build: `bin/px4` (with its `px4-*` module names beside it) and
/// `etc/` (the ROMFS with `init.d-posix/rcS`).
#[derive(Clone, Debug)]
pub struct Px4Dir {
    root: PathBuf,
}

impl Px4Dir {
    /// `root` made absolute (the vehicle runs in its own folder).
    pub fn new(root: &Path) -> Self {
        Self {
            root: std::fs::canonicalize(root).unwrap_or_else(|_| root.to_path_buf()),
        }
    }

    fn binary(&self) -> PathBuf {
        self.root.join("bin").join("px4")
    }

    fn etc(&self) -> PathBuf {
        self.root.join("etc")
    }

    /// Checks that the binary and the start script are there.
    pub fn check(&self) -> Result<(), Px4Error> {
        let missing = |what| Px4Error::Missing {
            dir: self.root.display().to_string(),
            what,
        };
        if !self.binary().is_file() {
            return Err(missing("binary bin/px4"));
        }
        if !self.etc().join("init.d-posix/rcS").is_file() {
            return Err(missing("start script etc/init.d-posix/rcS"));
        }
        Ok(())
    }

    /// Makes `into` a folder of `px4-<module>` links to the binary (one per `px4-*` name
    /// beside it), a link `px4`, and a copy of `px4-alias.sh`.
    fn link_folder(&self, into: &Path) -> std::io::Result<()> {
        std::fs::create_dir_all(into)?;
        let binary = self.binary();
        let link = |name: &str| {
            let at = into.join(name);
            let _ = std::fs::remove_file(&at);
            std::os::unix::fs::symlink(&binary, at)
        };
        link("px4")?;
        for entry in std::fs::read_dir(self.root.join("bin"))? {
            let name = entry?.file_name();
            let Some(name) = name.to_str() else { continue };
            if name == "px4-alias.sh" {
                std::fs::copy(self.root.join("bin").join(name), into.join(name))?;
            } else if name.starts_with("px4-") {
                link(name)?;
            }
        }
        Ok(())
    }
}

/// A running PX4; killed when dropped.
pub struct Px4Process {
    child: tokio::process::Child,
    _instance_lock: std::fs::File,
    pub instance: u16,
}

impl Px4Process {
    /// The vehicle's MAVLink system id (PX4's rcS: MAV_SYS_ID = I + 1).
    pub fn system_id(&self) -> u8 {
        u8::try_from(self.instance + 1).unwrap_or(u8::MAX)
    }

    /// The ground-station link's port (the truth link speaks to it).
    pub fn gcs_port(&self) -> u16 {
        GCS_LOCAL_BASE + self.instance
    }

    /// Stops the vehicle and waits for it.
    pub async fn stop(mut self) {
        let _ = self.child.start_kill();
        let _ = self.child.wait().await;
    }
}

static NEXT_INSTANCE: AtomicU16 = AtomicU16::new(*INSTANCES.start());

/// Starts PX4 with the SIH quadrotor at `home`, running in `rundir`, with `params` set over
/// the airframe's (PX4's rcS sets each `PX4_PARAM_<NAME>` of its environment after the
/// airframe, before the modules start). Returns the vehicle and the socket its onboard link
/// sends to (bound before the start, so nobody else takes it).
pub fn spawn(
    dir: &Px4Dir,
    home: GeoOrigin,
    params: &[(String, f64)],
    rundir: &Path,
) -> Result<(Px4Process, std::net::UdpSocket), Px4Error> {
    dir.check()?;
    let spawn_err = |source| Px4Error::Spawn {
        binary: dir.binary().display().to_string(),
        source,
    };
    std::fs::create_dir_all(rundir).map_err(spawn_err)?;
    // Absolute: PX4 runs in `rundir`, and its binary is a link in it.
    let rundir = &std::fs::canonicalize(rundir).map_err(spawn_err)?;
    // PX4 puts its run folder's `bin` and `etc/init.d-posix` on PATH, where a ':' would
    // split the name: its start script then finds none of its parts.
    if rundir.to_string_lossy().contains(':') {
        return Err(Px4Error::ColonInPath(rundir.display().to_string()));
    }
    let links = rundir.join("bin");
    dir.link_folder(&links).map_err(spawn_err)?;
    let mut onboard = None;
    let (instance, lock) = claim_instance("px4", INSTANCES, &NEXT_INSTANCE, |i| {
        let free = LOCAL_BASES
            .iter()
            .all(|b| std::net::UdpSocket::bind(("127.0.0.1", b + i)).is_ok());
        onboard = free
            .then(|| std::net::UdpSocket::bind(("127.0.0.1", ONBOARD_REMOTE_BASE + i)).ok())
            .flatten();
        onboard.is_some()
    })
    .ok_or(Px4Error::NoInstance)?;
    let onboard = onboard.ok_or(Px4Error::NoInstance)?;
    let path = match std::env::var_os("PATH") {
        Some(p) => {
            let mut all = vec![links.clone()];
            all.extend(std::env::split_paths(&p));
            std::env::join_paths(all).unwrap_or_else(|_| links.clone().into_os_string())
        }
        None => links.clone().into_os_string(),
    };
    let mut command = tokio::process::Command::new(links.join("px4"));
    command
        .current_dir(rundir)
        .arg("-i")
        .arg(instance.to_string())
        .arg("-d")
        .arg(dir.etc())
        .env("PATH", path)
        .env("PX4_SYS_AUTOSTART", AUTOSTART)
        .env("PX4_SIM_MODEL", SIM_MODEL)
        .env("PX4_SIMULATOR", "sihsim")
        .env(
            "PX4_HOME_LAT",
            format!("{:.7}", f64::from(home.lat_e7) * 1e-7),
        )
        .env(
            "PX4_HOME_LON",
            format!("{:.7}", f64::from(home.lon_e7) * 1e-7),
        )
        .env(
            "PX4_HOME_ALT",
            format!("{:.3}", f64::from(home.alt_mm) * 1e-3),
        );
    for (name, value) in params {
        command.env(format!("PX4_PARAM_{name}"), param_value(*value));
    }
    let child = super::ardupilot::spawn_logged(command, rundir).map_err(spawn_err)?;
    Ok((
        Px4Process {
            child,
            _instance_lock: lock,
            instance,
        },
        onboard,
    ))
}

/// A parameter's value as `param set` reads it: an integer without a decimal point (for an
/// INT32), else the shortest decimal of the float PX4 stores (0.3, not 0.30000001…).
fn param_value(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e9 {
        format!("{v:.0}")
    } else {
        #[allow(clippy::cast_possible_truncation)] // PX4's parameters are 32-bit floats
        let single = v as f32;
        format!("{single}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integer_parameters_are_written_without_a_decimal_point() {
        assert_eq!(param_value(5.0), "5");
        assert_eq!(param_value(-1.0), "-1");
        assert_eq!(param_value(0.3), "0.3");
        assert_eq!(param_value(f64::from(0.3_f32)), "0.3");
    }

    #[test]
    fn a_folder_without_px4_is_refused_by_name() {
        let e = Px4Dir::new(Path::new("/nonexistent/px4"))
            .check()
            .unwrap_err()
            .to_string();
        assert!(e.contains("bin/px4") && e.contains("/nonexistent"), "{e}");
    }
}
