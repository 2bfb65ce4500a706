//! The key files of both links: the drone–boat link's pre-shared key and the MAVLink signing
//! key. A key file must be its owner's alone (mode 0600 or 0400): anything looser is refused,
//! naming the file and its mode. Keys are never logged; their `Debug` forms are redacted.

use std::path::{Path, PathBuf};

use rendezvous_core::link::wire::{Key, WireError};
use rendezvous_core::mavlink::signing::SigningKey;

/// A key file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum KeyFileError {
    /// The file could not be read.
    #[error("cannot read key file {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Its group or others may read or write it.
    #[error("key file {path} can be read by others (mode {mode:o}); chmod 600 it")]
    Permissions { path: PathBuf, mode: u32 },
    /// Its contents are not a key.
    #[error("key file {path}: {reason}")]
    Format { path: PathBuf, reason: String },
}

/// Reads a secret file, refusing one that its group or others may read or write.
pub fn read_secret_file(path: &Path) -> Result<Vec<u8>, KeyFileError> {
    let io = |source| KeyFileError::Io {
        path: path.to_path_buf(),
        source,
    };
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(path).map_err(io)?.permissions().mode();
        if mode & 0o077 != 0 {
            return Err(KeyFileError::Permissions {
                path: path.to_path_buf(),
                mode: mode & 0o777,
            });
        }
    }
    std::fs::read(path).map_err(io)
}

/// Loads a MAVLink signing key file: 64 hexadecimal digits or 32 raw bytes.
pub fn signing_key(path: &Path) -> Result<SigningKey, KeyFileError> {
    let contents = read_secret_file(path)?;
    SigningKey::parse(&contents).map_err(|reason| KeyFileError::Format {
        path: path.to_path_buf(),
        reason,
    })
}

/// Loads the drone–boat link's pre-shared key (at least 16 bytes; one trailing newline is
/// not part of it).
pub fn link_key(path: &Path) -> Result<Key, KeyFileError> {
    let bytes = read_secret_file(path)?;
    let trimmed = bytes.strip_suffix(b"\n").unwrap_or(&bytes);
    Key::new(trimmed).map_err(|e: WireError| KeyFileError::Format {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_files_are_their_owners_and_read_as_keys() {
        let hex = "00112233445566778899aabbccddeeff00112233445566778899AABBCCDDEEFF\n";
        let k = SigningKey::parse(hex.as_bytes()).unwrap();
        let dir = std::env::temp_dir().join(format!("rendezvous-keys-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("mavlink.key");
        std::fs::write(&path, hex).unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
            let e = signing_key(&path).unwrap_err();
            assert!(
                matches!(e, KeyFileError::Permissions { mode: 0o644, .. }),
                "{e}"
            );
            assert!(e.to_string().contains("chmod 600"));
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        }
        assert_eq!(signing_key(&path).unwrap(), k);
        assert!(link_key(&path).is_ok(), "64 bytes is a link key too");
        let missing = signing_key(&dir.join("none")).unwrap_err();
        assert!(matches!(missing, KeyFileError::Io { .. }));
        let short = dir.join("short.key");
        std::fs::write(&short, "tiny\n").unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&short, std::fs::Permissions::from_mode(0o600)).unwrap();
        }
        let e = link_key(&short).unwrap_err();
        assert!(matches!(e, KeyFileError::Format { .. }), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
