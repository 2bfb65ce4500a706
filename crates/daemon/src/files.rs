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
