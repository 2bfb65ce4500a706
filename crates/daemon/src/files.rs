//! Configuration files, read here and parsed by the core (`Config::from_toml_str`).

use std::path::Path;

use rendezvous_core::config::{Config, ConfigError};

/// The text of a configuration or scenario file.
pub fn read_text(path: &Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Reads `path` and lays it over the built-in defaults.
pub fn load_config(path: &Path) -> Result<Config, ConfigError> {
    Config::from_toml_str(&read_text(path)?, &path.display().to_string())
}

/// A daemon's own settings, from the `[daemon]` table of its configuration file (the rest of
/// the file is the controller's [`Config`]). Every key is optional; a command-line flag
/// overrides the key of the same name (`--key-file` for `key_file`, and so on). Which keys a
/// role takes: [`DaemonSection::check_role`].
#[derive(Clone, Debug, Default, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaemonSection {
    /// The autopilot link: `serial:/dev/ttyAMA0:921600`, `udpin:…`, `udpout:…`, `tcpout:…`.
    pub mavlink: Option<String>,
    /// The other daemon's UDP address.
    pub peer: Option<std::net::SocketAddr>,
    /// Our UDP address for the boat link.
    pub listen: Option<std::net::SocketAddr>,
    /// `ardupilot` or `px4` (drone only).
    pub autopilot: Option<rendezvous_core::mavlink::Autopilot>,
    /// The link's pre-shared key file (mode 0600).
    pub key_file: Option<std::path::PathBuf>,
    /// The MAVLink 2 signing key file; absent: the autopilot link is unsigned.
    pub mavlink_key: Option<std::path::PathBuf>,
    pub mavlink_accept_unsigned: Option<bool>,
    /// Arm and take control without a pilot.
    pub allow_arm: Option<bool>,
    /// The drone's own take-off height above the deck [m] (drone only).
    pub takeoff_height_m: Option<f64>,
    /// The deck's height above the shared frame's zero [m] (drone only).
    pub deck_height_m: Option<f64>,
    /// Give up after this long [s].
    pub timeout_s: Option<f64>,
    /// Where the flight folders go.
    pub log_dir: Option<std::path::PathBuf>,
    /// Write no logs.
    pub no_log: Option<bool>,
    /// The most the flight folders under `log_dir` may hold together [MiB]; the oldest
    /// whole flights go first, never the current one.
    pub log_limit_mib: Option<f64>,
    /// Where the drone daemon keeps its landing record (drone only; `crate::state`).
    pub state_dir: Option<std::path::PathBuf>,
    /// The boat on the simulated hull instead of `mavlink` (boat only; tests).
    pub simulated_hull: Option<bool>,
    /// With `simulated_hull`: its start, east and north [m] (boat only).
    pub position_m: Option<[f64; 2]>,
    /// Beside a vessel that does not cooperate (`usv.cooperative = false`), with `mavlink`:
    /// the vessel's MAVLink system id (boat only; `usv --vessel-sysid`).
    pub vessel_sysid: Option<u8>,
}

/// Which daemon a [`DaemonSection`] is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DaemonRole {
    Drone,
    Boat,
}

impl DaemonSection {
    /// Refuses the keys the other role takes and the values out of range, naming them.
    pub fn check_role(&self, role: DaemonRole, origin: &str) -> Result<(), ConfigError> {
        let foreign: &[(&str, bool)] = match role {
            DaemonRole::Drone => &[
                ("simulated_hull", self.simulated_hull.is_some()),
                ("position_m", self.position_m.is_some()),
                ("vessel_sysid", self.vessel_sysid.is_some()),
            ],
            DaemonRole::Boat => &[
                ("autopilot", self.autopilot.is_some()),
                ("takeoff_height_m", self.takeoff_height_m.is_some()),
                ("deck_height_m", self.deck_height_m.is_some()),
                ("state_dir", self.state_dir.is_some()),
            ],
        };
        let (this, other) = match role {
            DaemonRole::Drone => ("the drone daemon (uav)", "the boat daemon's"),
            DaemonRole::Boat => ("the boat daemon (usv)", "the drone daemon's"),
        };
        if let Some((key, _)) = foreign.iter().find(|(_, set)| *set) {
            return Err(ConfigError::Schema {
                origin: origin.to_string(),
                message: format!("key `daemon.{key}` is {other}, not one for {this}"),
            });
        }
        let invalid = |key: &str, value: f64, reason: &str| ConfigError::Invalid {
            key: format!("daemon.{key}"),
            value: value.to_string(),
            reason: reason.to_string(),
        };
        if let Some(t) = self.timeout_s.filter(|t| !(t.is_finite() && *t > 0.0)) {
            return Err(invalid("timeout_s", t, "must be greater than 0"));
        }
        if let Some(m) = self.log_limit_mib.filter(|m| !(m.is_finite() && *m > 0.0)) {
            return Err(invalid("log_limit_mib", m, "must be greater than 0"));
        }
        if let Some(h) = self
            .takeoff_height_m
            .filter(|h| !(h.is_finite() && *h > 0.0))
        {
            return Err(invalid("takeoff_height_m", h, "must be greater than 0"));
        }
        if let Some(h) = self.deck_height_m.filter(|h| !h.is_finite()) {
            return Err(invalid("deck_height_m", h, "must be finite"));
        }
        if let Some(p) = self.position_m.filter(|p| !p.iter().all(|x| x.is_finite())) {
            return Err(invalid("position_m", p[0], "must be two finite numbers"));
        }
        Ok(())
    }
}

/// A daemon's configuration file: the controller's [`Config`] (every table but `[daemon]`,
/// laid over the built-in defaults) and the daemon's own [`DaemonSection`], checked for `role`.
pub fn load_daemon_config(
    path: &Path,
    role: DaemonRole,
) -> Result<(Config, DaemonSection), ConfigError> {
    let origin = path.display().to_string();
    let text = read_text(path)?;
    let mut table: toml::Table = toml::from_str(&text).map_err(|e| ConfigError::Syntax {
        origin: origin.clone(),
        message: e.to_string(),
    })?;
    let daemon = match table.remove("daemon") {
        None => DaemonSection::default(),
        Some(section) => {
            #[derive(serde::Deserialize)]
            #[serde(deny_unknown_fields)]
            struct File {
                daemon: DaemonSection,
            }
            let file: File = rendezvous_core::config::from_table(
                toml::Table::from_iter([("daemon".to_string(), section)]),
                &origin,
            )?;
            file.daemon
        }
    };
    daemon.check_role(role, &origin)?;
    Ok((Config::from_toml_table(table, &origin)?, daemon))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(text: &str, role: DaemonRole) -> Result<(Config, DaemonSection), ConfigError> {
        let dir = std::env::temp_dir().join(format!("rdv-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(format!("{role:?}-{}.toml", text.len()));
        std::fs::write(&path, text).unwrap();
        let got = load_daemon_config(&path, role);
        std::fs::remove_file(&path).unwrap();
        got
    }

    #[test]
    fn the_daemon_table_and_the_controller_config_come_apart() {
        let (config, daemon) = load(
            "[daemon]\nmavlink = \"serial:/dev/ttyAMA0:921600\"\npeer = \"10.0.0.2:14600\"\n\
             autopilot = \"px4\"\nlog_limit_mib = 512\n\n[mpc]\nalgorithm = \"cascading\"\n",
            DaemonRole::Drone,
        )
        .unwrap();
        assert_eq!(
            daemon.mavlink.as_deref(),
            Some("serial:/dev/ttyAMA0:921600")
        );
        assert_eq!(daemon.peer, Some("10.0.0.2:14600".parse().unwrap()));
        assert_eq!(daemon.log_limit_mib, Some(512.0));
        assert_eq!(
            config.mpc.algorithm,
            rendezvous_core::config::Algorithm::Cascading
        );
        let (_, none) = load("[mpc]\nalgorithm = \"distributed\"\n", DaemonRole::Boat).unwrap();
        assert_eq!(none, DaemonSection::default());
    }

    #[test]
    fn bad_daemon_keys_are_named() {
        let err = |text: &str, role| load(text, role).unwrap_err().to_string();
        assert!(err("[daemon]\nmavlnk = \"x\"\n", DaemonRole::Drone).contains("mavlnk"));
        assert!(err("[daemon]\npeer = \"nowhere\"\n", DaemonRole::Drone).contains("daemon.peer"));
        let e = err("[daemon]\nautopilot = \"px4\"\n", DaemonRole::Boat);
        assert!(
            e.contains("daemon.autopilot") && e.contains("drone daemon's"),
            "{e}"
        );
        let e = err("[daemon]\nsimulated_hull = true\n", DaemonRole::Drone);
        assert!(e.contains("daemon.simulated_hull"), "{e}");
        assert!(err("[daemon]\ntimeout_s = -1.0\n", DaemonRole::Boat).contains("daemon.timeout_s"));
        assert!(err("[daemon]\nlog_limit_mib = 0\n", DaemonRole::Boat).contains("log_limit_mib"));
        // The controller's keys are still checked by the core.
        assert!(err("[safety]\ndl_m = -1.0\n", DaemonRole::Drone).contains("safety.dl_m"));
    }
}
