//! The drone daemon's record that a landing is under way, in its state directory, so that a
//! crash loop cannot keep a vehicle flying its last command.
//!
//! A daemon writes `uav-landing.json` as it starts (`starts`: how many daemons have started
//! into this landing) and removes it when it ends by any way of its own (landed, released,
//! refused, timed out, stopped). A crash — SIGKILL, a panic, a power cut of the computer —
//! leaves it behind, and the next start finds it:
//!
//! | `starts` | what the new daemon does |
//! |---|---|
//! | 1 | a fresh landing |
//! | 2 | a restart after one crash: it resumes (holds level, reads the parameters, takes control again with fresh telemetry and boat link) |
//! | 3 or more | a crash loop: a bug that comes back at the same point would bring it down again, so it holds level for a second and hands over by the exit policy (LOITER / PX4 Hold, or LAND low over the deck), exit cause `crash_loop` |
//!
//! A record older than the daemon's own timeout plus a minute is a landing long over and is
//! not counted. The file is written whole and renamed into place, so a crash mid-write
//! leaves the old record or the new, never half of one. Where: `--state-dir`
//! (`daemon.state_dir`), else `$STATE_DIRECTORY` (systemd's `StateDirectory=`), else
//! `$XDG_STATE_HOME/rendezvous`, else `~/.local/state/rendezvous` — the same command line
//! started again by hand finds the record, as systemd's restart does.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tracing::{info, warn};

/// The record's file name in the state directory.
pub const RECORD: &str = "uav-landing.json";

/// A record this much older than the daemon's timeout is not counted [s].
pub const STALE_MARGIN_S: f64 = 60.0;

/// From this start on, the daemon does not resume.
pub const CRASH_LOOP_STARTS: u32 = 3;

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
struct LandingRecord {
    /// When the first daemon of this landing started [Unix s].
    started_unix_s: u64,
    /// When the latest started [Unix s].
    latest_unix_s: u64,
    starts: u32,
}

/// The state directory: `explicit`, else systemd's, else the user's.
pub fn state_dir(explicit: Option<&Path>) -> PathBuf {
    if let Some(dir) = explicit {
        return dir.to_path_buf();
    }
    let env = |k: &str| {
        std::env::var_os(k)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    // systemd may list several, separated by ':'; the first is this unit's.
    if let Some(dirs) = env("STATE_DIRECTORY") {
        let first = dirs
            .to_string_lossy()
            .split(':')
            .next()
            .unwrap_or_default()
            .to_string();
        return PathBuf::from(first);
    }
    if let Some(xdg) = env("XDG_STATE_HOME") {
        return xdg.join("rendezvous");
    }
    match env("HOME") {
        Some(home) => home.join(".local/state/rendezvous"),
        None => PathBuf::from("state"),
    }
}

/// This daemon's entry in the record; [`Guard::finish`] removes it on a clean end.
#[derive(Debug)]
pub struct Guard {
    path: PathBuf,
    /// How many daemons have started into this landing, this one included.
    pub starts: u32,
}

impl Guard {
    /// Reads the record in `dir` (a fresh landing when there is none, or it is older than
    /// `stale_after_s`) and writes it back with this start counted.
    pub fn enter(dir: &Path, now_unix_s: u64, stale_after_s: f64) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let path = dir.join(RECORD);
        let previous = match std::fs::read(&path) {
            Ok(bytes) => match serde_json::from_slice::<LandingRecord>(&bytes) {
                Ok(r) => Some(r),
                Err(e) => {
                    warn!(path = %path.display(), error = %e, "unreadable landing record: counted as none");
                    None
                }
            },
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => return Err(e),
        };
        let live = previous
            .filter(|r| (now_unix_s.saturating_sub(r.latest_unix_s) as f64) <= stale_after_s);
        let record = match live {
            Some(r) => LandingRecord {
                latest_unix_s: now_unix_s,
                starts: r.starts + 1,
                ..r
            },
            None => LandingRecord {
                started_unix_s: now_unix_s,
                latest_unix_s: now_unix_s,
                starts: 1,
            },
        };
        let tmp = dir.join(format!("{RECORD}.tmp"));
        std::fs::write(
            &tmp,
            serde_json::to_vec(&record).map_err(std::io::Error::other)?,
        )?;
        std::fs::rename(&tmp, &path)?;
        if record.starts > 1 {
            warn!(
                starts = record.starts,
                since_unix_s = record.started_unix_s,
                path = %path.display(),
                "started again into a landing under way (the last daemon did not end it)"
            );
        } else {
            info!(path = %path.display(), "landing record written");
        }
        Ok(Self {
            path,
            starts: record.starts,
        })
    }

    /// [`Guard::enter`] now, by the system clock, for a daemon with `timeout_s`: a record
    /// older than that plus [`STALE_MARGIN_S`] is a landing long over.
    pub fn enter_now(dir: &Path, timeout_s: f64) -> std::io::Result<Self> {
        Self::enter(
            dir,
            crate::logs::tlog::unix_now_us() / 1_000_000,
            timeout_s + STALE_MARGIN_S,
        )
    }

    /// Whether this start is one too many: hand over, do not resume.
    pub fn crash_loop(&self) -> bool {
        self.starts >= CRASH_LOOP_STARTS
    }

    /// The daemon ended by a way of its own: the landing is not under way any more.
    pub fn finish(self) {
        if let Err(e) = std::fs::remove_file(&self.path) {
            warn!(path = %self.path.display(), error = %e, "the landing record could not be removed");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_are_counted_until_a_clean_end_and_a_stale_record_is_none() {
        let dir = std::env::temp_dir().join(format!("rdv-state-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let first = Guard::enter(&dir, 1_000, 60.0).unwrap();
        assert_eq!((first.starts, first.crash_loop()), (1, false));
        // Crashed: no finish. The restart resumes, the one after does not.
        let second = Guard::enter(&dir, 1_010, 60.0).unwrap();
        assert_eq!((second.starts, second.crash_loop()), (2, false));
        let third = Guard::enter(&dir, 1_020, 60.0).unwrap();
        assert_eq!((third.starts, third.crash_loop()), (3, true));
        third.finish();
        assert!(!dir.join(RECORD).exists());
        assert_eq!(Guard::enter(&dir, 1_030, 60.0).unwrap().starts, 1);
        // Left behind, then found long after: a new landing.
        assert_eq!(Guard::enter(&dir, 1_030 + 61, 60.0).unwrap().starts, 1);
        // A record that cannot be read is none, and is replaced.
        std::fs::write(dir.join(RECORD), b"{half").unwrap();
        assert_eq!(Guard::enter(&dir, 2_000, 60.0).unwrap().starts, 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_state_directory_is_the_flag_then_systemds() {
        assert_eq!(state_dir(Some(Path::new("/x"))), PathBuf::from("/x"));
    }
}
