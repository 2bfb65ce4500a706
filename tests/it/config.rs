//! Configuration: every bad value is refused with an error naming the key and the value.

use rendezvous_core::config::{Algorithm, Config, ConfigError};

fn err(text: &str) -> ConfigError {
    match Config::from_toml_str(text, "test.toml") {
        Ok(_) => panic!("config was accepted:\n{text}"),
        Err(e) => e,
    }
}

fn assert_invalid(text: &str, key: &str, value_part: &str) {
    match err(text) {
        ConfigError::Invalid {
            key: k,
            value,
            reason,
        } => {
            assert_eq!(k, key, "wrong key for:\n{text}\n(reason: {reason})");
            assert!(
                value.contains(value_part),
                "value `{value}` does not show `{value_part}`"
            );
            let msg = ConfigError::Invalid {
                key: k,
                value,
                reason,
            }
            .to_string();
            assert!(msg.contains(key), "message does not name the key: {msg}");
        }
        other => panic!("expected an Invalid error for {key}, got {other}"),
    }
}

#[test]
fn shipped_file_equals_built_in_defaults() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/default.toml");
    let from_file = rendezvous_daemon::files::load_config(&path).unwrap();
    assert_eq!(from_file, Config::default());
}

#[test]
fn a_file_only_needs_the_keys_it_changes() {
    let c = Config::from_toml_str(
        "[mpc]\nalgorithm = \"distributed\"\n[mpc.horizon]\ndistributed = 40\n",
        "test",
    )
    .unwrap();
    assert_eq!(c.mpc.algorithm, Algorithm::Distributed);
    assert_eq!(c.horizon(), 40);
    assert_eq!(
        c.mpc.horizon.centralised, 68,
        "untouched keys keep their defaults"
    );
    assert_eq!(c.safety.hs_m, 5.0);
}

#[test]
fn unknown_keys_are_rejected_by_name() {
    let e = err("[safety]\nhs = 5.0\n").to_string();
    assert!(e.contains("hs"), "{e}");
    let e = err("[nonsense]\nx = 1\n").to_string();
    assert!(e.contains("nonsense"), "{e}");
}

#[test]
fn wrong_types_are_rejected() {
    let e = err("[mpc.horizon]\ncentralised = \"long\"\n");
    assert!(matches!(e, ConfigError::Schema { .. }), "{e}");
    let e = err("[mpc]\nalgorithm = \"telepathic\"\n").to_string();
    assert!(e.contains("telepathic"), "{e}");
}

#[test]
fn syntax_errors_name_the_origin() {
    let e = err("[safety\nhs_m = 1");
    assert!(matches!(e, ConfigError::Syntax { .. }));
    assert!(e.to_string().contains("test.toml"), "{e}");
}

#[test]
fn negative_time_constant() {
    assert_invalid("[uav]\ntau_w_s = -0.4\n", "uav.tau_w_s", "-0.4");
}

#[test]
fn zero_or_negative_sampling_time() {
    assert_invalid("[timing]\nts_s = 0.0\n", "timing.ts_s", "0");
    assert_invalid("[timing]\nts_s = -0.05\n", "timing.ts_s", "-0.05");
}

#[test]
fn nan_and_infinity() {
    assert_invalid("[timing]\nts_s = nan\n", "timing.ts_s", "NaN");
    assert_invalid("[safety]\nhs_m = inf\n", "safety.hs_m", "inf");
    assert_invalid(
        "[scenario]\nusv_position_m = [30.0, nan]\n",
        "scenario.usv_position_m[1]",
        "NaN",
    );
    assert_invalid(
        "[weights]\nrh = [[0.1, 0.0], [0.0, nan]]\n",
        "weights.rh[1][1]",
        "NaN",
    );
}

#[test]
fn landing_radius_must_be_inside_the_landing_distance() {
    assert_invalid("[safety]\ndl_m = 2.0\n", "safety.dl_m", "2");
    assert_invalid("[safety]\ndl_m = 3.0\n", "safety.dl_m", "3");
}

#[test]
fn weights_must_be_psd_and_inputs_pd() {
    assert_invalid(
        "[weights]\nq = [[1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]\n",
        "weights.q",
        "-1",
    );
    assert_invalid(
        "[weights]\nqv = [[1.0, 2.0], [2.0, 1.0]]\n",
        "weights.qv",
        "2",
    );
    assert_invalid(
        "[weights]\nrh = [[0.1, 0.0], [0.0, 0.0]]\n",
        "weights.rh",
        "0",
    );
    assert_invalid("[weights]\nrv = 0.0\n", "weights.rv", "0");
    assert_invalid(
        "[weights]\npv = [[1.0, 0.5], [0.0, 1.0]]\n",
        "weights.pv",
        "0.5",
    );
}

#[test]
fn weights_must_not_couple_the_axes() {
    assert_invalid(
        "[weights]\nq = [[1.0, 0.5, 0.0, 0.0], [0.5, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]\n",
        "weights.q",
        "0.5",
    );
    // Position-velocity cross terms on one axis are fine.
    Config::from_toml_str(
        "[weights]\nq = [[1.0, 0.0, 0.1, 0.0], [0.0, 1.0, 0.0, 0.1], [0.1, 0.0, 0.5, 0.0], [0.0, 0.1, 0.0, 0.5]]\n",
        "test",
    )
    .unwrap();
}

#[test]
fn horizons_and_cascading_period() {
    assert_invalid(
        "[mpc.horizon]\ncentralised = 0\n",
        "mpc.horizon.centralised",
        "0",
    );
    assert_invalid("[mpc.horizon]\ncascading = 4\n", "cascading.c", "5");
    assert_invalid("[cascading]\nc = 0\n", "cascading.c", "0");
    assert_invalid(
        "[cascading]\ninner_poles = [1.0, 0.5]\n",
        "cascading.inner_poles[0]",
        "1",
    );
}

#[test]
fn vertical_limits_and_scenario() {
    assert_invalid("[uav]\nwmin_mps = 0.5\n", "uav.wmin_mps", "0.5");
    assert_invalid("[uav]\nwmin_land_mps = -2.0\n", "uav.wmin_land_mps", "-2");
    assert_invalid("[uav]\ntilt_limit_deg = 95.0\n", "uav.tilt_limit_deg", "95");
    assert_invalid("[scenario]\nloss = 1.0\n", "scenario.loss", "1");
    assert_invalid(
        "[scenario]\nuav_height_m = -1.0\n",
        "scenario.uav_height_m",
        "-1",
    );
    assert_invalid(
        "[safety]\nlanded_height_m = 6.0\n",
        "safety.landed_height_m",
        "6",
    );
}

#[test]
fn a_missing_file_is_an_io_error_naming_it() {
    let e =
        rendezvous_daemon::files::load_config(std::path::Path::new("/nonexistent/rendezvous.toml"))
            .unwrap_err();
    assert!(matches!(e, ConfigError::Io { .. }));
    assert!(e.to_string().contains("/nonexistent/rendezvous.toml"));
}

/// The commented files the Debian package installs in /etc/rendezvous/ load for their role,
/// and say what a field installation needs.
#[test]
fn the_shipped_daemon_files_load_for_their_roles() {
    use rendezvous_daemon::files::{DaemonRole, load_daemon_config};
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/daemon");
    let (config, uav) = load_daemon_config(&dir.join("uav.toml"), DaemonRole::Drone).unwrap();
    assert_eq!(config, Config::default());
    assert!(
        uav.mavlink
            .as_deref()
            .is_some_and(|m| m.starts_with("serial:"))
    );
    assert_eq!(
        uav.key_file.as_deref(),
        Some(std::path::Path::new("/etc/rendezvous/link.key"))
    );
    assert_eq!(
        uav.log_dir.as_deref(),
        Some(std::path::Path::new("/var/log/rendezvous/uav"))
    );
    assert_eq!(uav.allow_arm, Some(false));
    let (_, usv) = load_daemon_config(&dir.join("usv.toml"), DaemonRole::Boat).unwrap();
    assert_eq!(usv.peer.map(|p| p.port()), Some(14601));
    assert_eq!(uav.peer.map(|p| p.port()), Some(14600));
    // Each is refused for the other role where it holds the other's keys.
    assert!(load_daemon_config(&dir.join("uav.toml"), DaemonRole::Boat).is_err());
}
