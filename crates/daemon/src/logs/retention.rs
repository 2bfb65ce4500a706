//! Logs that cannot fill the card: the flight folders under a log root are kept under a total
//! size by deleting the oldest whole flights first, never the one being written.
//!
//! Only folders named as [`super::create_flight_dir`] names them (`YYYYMMDD-HHMMSS-ROLE…`)
//! are counted or deleted; anything else under the root is left alone. Their names sort in
//! the order they were made (UTC stamps), so the oldest is the first by name. The daemons
//! prune once when their flight folder is made and then every [`PRUNE_PERIOD`] while they
//! fly, so a long flight pushes old ones out as it grows; each deletion is logged with what
//! it freed.

use std::path::{Path, PathBuf};
use std::time::Duration;

use tokio_util::sync::CancellationToken;
use tracing::{info, warn};

/// How often a flying daemon looks again.
pub const PRUNE_PERIOD: Duration = Duration::from_secs(10);

/// The default limit on the flight folders together [MiB] (2 GiB).
pub const DEFAULT_LIMIT_MIB: f64 = 2048.0;

/// What one pruning did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Pruned {
    /// The flight folders deleted, oldest first.
    pub deleted: Vec<PathBuf>,
    /// The flight folders' total before and after [bytes].
    pub before_bytes: u64,
    pub after_bytes: u64,
}

/// Whether `name` is a flight folder's (`YYYYMMDD-HHMMSS-` then a role).
fn is_flight_folder(name: &str) -> bool {
    let b = name.as_bytes();
    b.len() > 16
        && b[..8].iter().all(u8::is_ascii_digit)
        && b[8] == b'-'
        && b[9..15].iter().all(u8::is_ascii_digit)
        && b[15] == b'-'
}

/// Bytes under `path` (files only; a file that vanishes meanwhile counts 0).
fn size_of(path: &Path) -> u64 {
    let Ok(meta) = std::fs::symlink_metadata(path) else {
        return 0;
    };
    if !meta.is_dir() {
        return meta.len();
    }
    std::fs::read_dir(path)
        .map(|entries| entries.flatten().map(|e| size_of(&e.path())).sum())
        .unwrap_or(0)
}

/// Deletes the oldest flight folders under `root` until those left hold at most `limit_bytes`
/// together, never `current` (which may alone be over the limit).
pub fn prune(root: &Path, limit_bytes: u64, current: Option<&Path>) -> std::io::Result<Pruned> {
    let mut flights: Vec<(PathBuf, u64)> = std::fs::read_dir(root)?
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .filter(|e| e.file_name().to_str().is_some_and(is_flight_folder))
        .map(|e| {
            let path = e.path();
            let size = size_of(&path);
            (path, size)
        })
        .collect();
    flights.sort();
    let before: u64 = flights.iter().map(|(_, s)| s).sum();
    let mut pruned = Pruned {
        before_bytes: before,
        after_bytes: before,
        ..Pruned::default()
    };
    let is_current = |p: &Path| current.is_some_and(|c| same_folder(c, p));
    for (path, size) in &flights {
        if pruned.after_bytes <= limit_bytes {
            break;
        }
        if is_current(path) {
            continue;
        }
        std::fs::remove_dir_all(path)?;
        pruned.after_bytes -= size;
        pruned.deleted.push(path.clone());
    }
    Ok(pruned)
}

fn same_folder(a: &Path, b: &Path) -> bool {
    a == b || matches!((a.canonicalize(), b.canonicalize()), (Ok(x), Ok(y)) if x == y)
}

/// [`prune`], logged: each deleted folder, and a warning when the current flight alone is over.
pub fn prune_logged(root: &Path, limit_bytes: u64, current: Option<&Path>) {
    match prune(root, limit_bytes, current) {
        Ok(p) => {
            for d in &p.deleted {
                info!(folder = %d.display(), limit_mib = mib(limit_bytes), "deleted the oldest flight folder to keep the logs under their limit");
            }
            if !p.deleted.is_empty() {
                info!(
                    before_mib = mib(p.before_bytes),
                    after_mib = mib(p.after_bytes),
                    "flight logs pruned"
                );
            }
            if p.after_bytes > limit_bytes {
                warn!(
                    total_mib = mib(p.after_bytes),
                    limit_mib = mib(limit_bytes),
                    "the current flight's logs alone are over the limit (never deleted)"
                );
            }
        }
        Err(e) => warn!(error = %e, root = %root.display(), "flight logs could not be pruned"),
    }
}

fn mib(bytes: u64) -> f64 {
    (bytes as f64 / 1_048_576.0 * 10.0).round() / 10.0
}

/// Prunes now, and every [`PRUNE_PERIOD`] until `stop`, on the blocking pool.
pub fn spawn_pruner(
    root: PathBuf,
    limit_bytes: u64,
    current: Option<PathBuf>,
    stop: CancellationToken,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        loop {
            let (r, c) = (root.clone(), current.clone());
            let _ =
                tokio::task::spawn_blocking(move || prune_logged(&r, limit_bytes, c.as_deref()))
                    .await;
            tokio::select! {
                _ = stop.cancelled() => break,
                _ = tokio::time::sleep(PRUNE_PERIOD) => {}
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flight(root: &Path, name: &str, bytes: usize) -> PathBuf {
        let dir = root.join(name);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("drone.tlog"), vec![0u8; bytes]).unwrap();
        dir
    }

    #[test]
    fn the_oldest_whole_flights_go_first_and_never_the_current_one() {
        let root = std::env::temp_dir().join(format!("rdv-retention-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        let a = flight(&root, "20261201-100000-drone", 400_000);
        let b = flight(&root, "20261201-110000-drone", 400_000);
        let c = flight(&root, "20261202-090000-boat", 400_000);
        std::fs::write(root.join("notes.txt"), vec![1u8; 900_000]).unwrap();
        let other = root.join("keep-me");
        std::fs::create_dir_all(&other).unwrap();
        // The current flight is the newest and is written past the limit by itself.
        let now = flight(&root, "20261224-120000-drone", 1_500_000);
        let limit = 1_000_000;
        let written: u64 = 3 * 400_000 + 1_500_000;
        assert!(written > limit);

        let p = prune(&root, limit, Some(&now)).unwrap();
        assert_eq!(p.before_bytes, written);
        assert_eq!(p.deleted, vec![a.clone(), b.clone(), c.clone()]);
        assert!(!a.exists() && !b.exists() && !c.exists());
        assert!(now.exists() && other.exists() && root.join("notes.txt").exists());
        assert_eq!(p.after_bytes, 1_500_000);

        // Under the limit: nothing goes.
        let d = flight(&root, "20261224-130000-drone", 10);
        let p = prune(&root, 2_000_000, Some(&d)).unwrap();
        assert!(p.deleted.is_empty());
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn only_flight_folder_names_count() {
        assert!(is_flight_folder("20261224-120000-drone"));
        assert!(is_flight_folder("20261224-120000-sitl-2"));
        assert!(!is_flight_folder("2026122-120000-drone"));
        assert!(!is_flight_folder("plots"));
        assert!(!is_flight_folder("20261224-120000"));
    }
}
