//! The state directory: one daemon at a time (an exclusive `flock` on `iard.lock`,
//! which holds the holder's PID), and the calibration that survives restarts, written
//! atomically (temporary file, fsync, rename, fsync of the directory) and validated
//! like configuration on load and before every save.
//!
//! **Invariant:** a `StateStore` exists only while its process holds the lock; the
//! daemon never runs with, nor writes, a calibration that `PersistedState::validate`
//! refuses.

use crate::das::DasProfile;
use crate::engine::Compensation;
use std::io::{Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PersistedState {
    pub compensation: Compensation,
    pub method: String,
    pub rate_hz: f64,
}

/// `compensation.scale_factor` (dimensionless, 1 = nominal): a QA2000 is within a few
/// per cent of its nominal 1.25 mA/G; a factor outside 0.5–2 is a failed calibration
/// (0 froze the position at 0, "at rest").
pub const SCALE_FACTOR: (f64, f64) = (0.5, 2.0);
/// `compensation.bias_g`: beyond ±1 G the sensor is not on a horizontal table (or the
/// converter is saturated).
pub const BIAS_G: f64 = 1.0;
/// `compensation.bias_rate_g_per_s`: |B1| above 0.01 G/s is 0.6 G a minute of drift.
pub const BIAS_RATE_G_PER_S: f64 = 0.01;

/// A state-directory or state-file problem: iard exits 2 (the operator's to fix).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}: {key}: {message}", crate::shown_path(path))]
pub struct StateError {
    pub path: PathBuf,
    /// The key in the file (`compensation.scale_factor`), or `state_dir`.
    pub key: String,
    pub message: String,
}

impl PersistedState {
    /// The checks `load` applies; `profile` decides which rates the DAS can do.
    /// Returns the offending key and why.
    pub fn validate(&self, profile: DasProfile) -> Result<(), (&'static str, String)> {
        let c = &self.compensation;
        let (lo, hi) = SCALE_FACTOR;
        if !(c.scale_factor.is_finite() && (lo..=hi).contains(&c.scale_factor)) {
            return Err((
                "compensation.scale_factor",
                format!("{}: must be {lo} to {hi}", c.scale_factor),
            ));
        }
        if !(c.bias_g.is_finite() && c.bias_g.abs() <= BIAS_G) {
            return Err((
                "compensation.bias_g",
                format!("{}: must be finite, within ±{BIAS_G} G", c.bias_g),
            ));
        }
        if !(c.bias_rate_g_per_s.is_finite() && c.bias_rate_g_per_s.abs() <= BIAS_RATE_G_PER_S) {
            return Err((
                "compensation.bias_rate_g_per_s",
                format!(
                    "{}: must be finite, within ±{BIAS_RATE_G_PER_S} G/s",
                    c.bias_rate_g_per_s
                ),
            ));
        }
        if crate::dsp::Method::from_name(&self.method).is_none() {
            let m: String = self.method.chars().take(40).collect();
            return Err(("method", format!("{m:?} is not an integrator")));
        }
        let rate = match profile {
            DasProfile::Modern => crate::das::modern::check_rate(self.rate_hz),
            DasProfile::Ad1170 => crate::das::ad1170::driver::check_rate(self.rate_hz),
        };
        rate.map_err(|e| ("rate_hz", format!("{} (profile {profile:?})", e.message)))
    }
}

/// The exclusive lock on a state directory, held for the life of the value (the
/// kernel releases it when the process ends, however it ends). It is taken on the
/// directory itself, which a user does not delete by accident while it holds the
/// state (deleting `iard.lock` under a running daemon let a second one start on the
/// same directory), and on `iard.lock`, which holds the PID for the message.
#[derive(Debug)]
pub struct DirLock {
    _dir: std::fs::File,
    _file: std::fs::File,
    path: PathBuf,
}

impl DirLock {
    /// Takes the lock on `dir/iard.lock` (creating both) and writes this PID into it;
    /// held elsewhere, the error names the directory and the holder's PID.
    pub fn acquire(dir: &Path) -> Result<Self, StateError> {
        let path = dir.join("iard.lock");
        let fail = |message: String| StateError {
            path: dir.to_path_buf(),
            key: "state_dir".into(),
            message,
        };
        std::fs::create_dir_all(dir).map_err(|e| fail(format!("cannot create: {e}")))?;
        let d = std::fs::File::open(dir).map_err(|e| fail(format!("cannot open: {e}")))?;
        let holder = |path: &Path| {
            std::fs::read_to_string(path)
                .ok()
                .and_then(|t| t.trim().parse::<u32>().ok())
                .map_or_else(
                    || "an unknown process".to_string(),
                    |pid| format!("PID {pid}"),
                )
        };
        // SAFETY: flock on a descriptor this function owns.
        if unsafe { libc::flock(d.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let e = std::io::Error::last_os_error();
            if e.raw_os_error() != Some(libc::EWOULDBLOCK) {
                return Err(fail(format!("locking the directory: {e}")));
            }
            return Err(fail(format!(
                "in use by another iard ({} holds the directory's lock)",
                holder(&path)
            )));
        }
        let mut f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| fail(format!("{}: {e}", crate::shown_path(&path))))?;
        // SAFETY: flock on a descriptor this function owns.
        if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let e = std::io::Error::last_os_error();
            if e.raw_os_error() != Some(libc::EWOULDBLOCK) {
                return Err(fail(format!("locking {}: {e}", crate::shown_path(&path))));
            }
            let mut text = String::new();
            let _ = f.read_to_string(&mut text);
            let holder = text.trim().parse::<u32>().map_or_else(
                |_| "an unknown process".to_string(),
                |pid| format!("PID {pid}"),
            );
            return Err(fail(format!(
                "in use by another iard ({holder} holds {})",
                crate::shown_path(&path)
            )));
        }
        // The PID is for the message only: the locks are what exclude. A disk too
        // full to take it (issue 19 item 7) is said once, not a reason to stop.
        let pid = std::process::id();
        if let Err(e) = f
            .set_len(0)
            .and_then(|_| f.rewind())
            .and_then(|_| writeln!(f, "{pid}"))
            .and_then(|_| f.sync_all())
        {
            tracing::warn!(
                file = %crate::shown_path(&path),
                "the state directory is locked, but its PID could not be written: {e}"
            );
        }
        Ok(Self {
            _dir: d,
            _file: f,
            path,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

pub struct StateStore {
    path: PathBuf,
    profile: DasProfile,
    /// The last save's I/O failure, cleared by the next save that succeeds.
    write_failure: std::sync::Mutex<Option<String>>,
    _lock: DirLock,
}

impl StateStore {
    /// Locks `dir` for this process (see `DirLock`); the calibration is
    /// `dir/calibration.json`, validated for `profile`'s rates.
    /// A temporary file a save left (killed between write and rename) is removed:
    /// only this process writes here now.
    pub fn open(dir: &Path, profile: DasProfile) -> Result<Self, StateError> {
        let lock = DirLock::acquire(dir)?;
        let path = dir.join("calibration.json");
        let tmp = path.with_extension("json.tmp");
        match std::fs::remove_file(&tmp) {
            Ok(()) => tracing::warn!(
                file = %tmp.display(),
                "removed a calibration write left unfinished by an earlier daemon"
            ),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => {
                return Err(StateError {
                    path: tmp,
                    key: "state_dir".into(),
                    message: format!("cannot remove an unfinished write: {e}"),
                });
            }
        }
        Ok(Self {
            _lock: lock,
            path,
            profile,
            write_failure: std::sync::Mutex::new(None),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn error(&self, key: &str, message: impl Into<String>) -> StateError {
        StateError {
            path: self.path.clone(),
            key: key.into(),
            message: message.into(),
        }
    }

    /// `Ok(None)` when nothing was saved yet; a damaged file, or a value out of
    /// range, is an error naming the file and the key.
    pub fn load(&self) -> Result<Option<PersistedState>, StateError> {
        let text = match std::fs::read_to_string(&self.path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(self.error("(file)", e.to_string())),
        };
        let mut de = serde_json::Deserializer::from_str(&text);
        let s: PersistedState = serde_path_to_error::deserialize(&mut de).map_err(|e| {
            let key = e.path().to_string();
            self.error(&key, e.into_inner().to_string())
        })?;
        s.validate(self.profile)
            .map_err(|(key, message)| self.error(key, message))?;
        Ok(Some(s))
    }

    /// Why the file cannot be written now (its last save failed, naming the file
    /// and the error); None once a save succeeded (or none was tried).
    pub fn write_problem(&self) -> Option<String> {
        self.write_failure
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// Refuses what `load` would refuse, so a restart never finds a bad file. An
    /// I/O failure (disk full) is kept for [`StateStore::write_problem`]; whatever
    /// a failed save left in the temporary file is removed.
    pub fn save(&self, s: &PersistedState) -> Result<(), String> {
        s.validate(self.profile)
            .map_err(|(key, message)| format!("not saved: {key} = {message}"))?;
        let r = self.write(s);
        if r.is_err() {
            let _ = std::fs::remove_file(self.path.with_extension("json.tmp"));
        }
        *self.write_failure.lock().unwrap_or_else(|e| e.into_inner()) = r.clone().err();
        r
    }

    fn write(&self, s: &PersistedState) -> Result<(), String> {
        let dir = self.path.parent().unwrap_or(Path::new("."));
        let e = |e: std::io::Error| format!("{}: {e}", crate::shown_path(&self.path));
        std::fs::create_dir_all(dir).map_err(e)?;
        let tmp = self.path.with_extension("json.tmp");
        let mut f = std::fs::File::create(&tmp).map_err(e)?;
        f.write_all(
            serde_json::to_string_pretty(s)
                .map_err(|x| x.to_string())?
                .as_bytes(),
        )
        .map_err(e)?;
        f.sync_all().map_err(e)?;
        std::fs::rename(&tmp, &self.path).map_err(e)?;
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good() -> PersistedState {
        PersistedState {
            compensation: Compensation::default(),
            method: "trapezoidal".into(),
            rate_hz: 300.0,
        }
    }

    #[test]
    fn a_second_lock_on_one_directory_names_the_holder() {
        let dir = tempfile::tempdir().unwrap();
        let held = DirLock::acquire(dir.path()).unwrap();
        // flock locks belong to the open file: a second open in this process conflicts
        // as another process would.
        let e = DirLock::acquire(dir.path()).unwrap_err();
        assert_eq!(e.key, "state_dir");
        assert!(
            e.message.contains(&format!("PID {}", std::process::id())),
            "{e}"
        );
        assert!(e.to_string().contains(&dir.path().display().to_string()));
        drop(held);
        DirLock::acquire(dir.path()).unwrap();
    }

    /// Issue 19, item 7: with `iard.lock` deleted under a running daemon, a second
    /// one took a fresh lock file and started on the same directory. The directory's
    /// own lock still refuses it, naming the directory.
    #[test]
    fn a_deleted_lock_file_does_not_let_a_second_daemon_in() {
        let dir = tempfile::tempdir().unwrap();
        let held = DirLock::acquire(dir.path()).unwrap();
        std::fs::remove_file(dir.path().join("iard.lock")).unwrap();
        let e = DirLock::acquire(dir.path()).unwrap_err();
        assert_eq!(e.key, "state_dir");
        assert!(e.message.contains("in use by another iard"), "{e}");
        assert!(e.to_string().contains(&dir.path().display().to_string()));
        drop(held);
        DirLock::acquire(dir.path()).unwrap();
    }

    /// A save killed between its write and its rename left `calibration.json.tmp`
    /// behind (3 of 5 in the probe): removed when the next daemon opens the store;
    /// the calibration itself is the last one renamed into place.
    #[test]
    fn an_unfinished_write_is_removed_at_open() {
        let dir = tempfile::tempdir().unwrap();
        let store = StateStore::open(dir.path(), DasProfile::Ad1170).unwrap();
        store.save(&good()).unwrap();
        drop(store);
        let tmp = dir.path().join("calibration.json.tmp");
        std::fs::write(&tmp, "{\"compensation\": {\"scale").unwrap();
        let store = StateStore::open(dir.path(), DasProfile::Ad1170).unwrap();
        assert!(!tmp.exists());
        assert_eq!(store.load().unwrap(), Some(good()));
    }

    #[test]
    fn bad_calibration_values_are_refused_with_file_and_key() {
        let dir = tempfile::tempdir().unwrap();
        let store = StateStore::open(dir.path(), DasProfile::Ad1170).unwrap();
        store.save(&good()).unwrap();
        assert_eq!(store.load().unwrap(), Some(good()));
        // Each line breaks one value; the key is the one named in the file.
        for (edit, key) in [
            (r#""scale_factor": 0.0"#, "compensation.scale_factor"),
            (r#""scale_factor": -1.0"#, "compensation.scale_factor"),
            (r#""scale_factor": 1e300"#, "compensation.scale_factor"),
            (r#""scale_factor": "x""#, "compensation.scale_factor"),
            (r#""bias_g": 1e999"#, "compensation.bias_g"),
            (r#""bias_g": 2.0"#, "compensation.bias_g"),
            (
                r#""bias_rate_g_per_s": 0.5"#,
                "compensation.bias_rate_g_per_s",
            ),
            (r#""method": "euler""#, "method"),
            (r#""rate_hz": 10.0"#, "rate_hz"),
            (r#""rate_hz": 5000.0"#, "rate_hz"),
        ] {
            let field = edit.split(':').next().unwrap();
            let text = serde_json::to_string_pretty(&good()).unwrap();
            let line = text.lines().find(|l| l.trim().starts_with(field)).unwrap();
            let comma = if line.trim_end().ends_with(',') {
                ","
            } else {
                ""
            };
            let broken = text.replace(line, &format!("{edit}{comma}"));
            std::fs::write(store.path(), &broken).unwrap();
            let e = store.load().unwrap_err();
            assert_eq!(e.key, key, "{edit}: {e}");
            assert_eq!(e.path, store.path(), "{edit}");
        }
        // NaN cannot be written as JSON: the engine's own bad values are refused on save.
        let mut nan = good();
        nan.compensation.scale_factor = f64::NAN;
        assert!(store.save(&nan).unwrap_err().contains("scale_factor"));
        // 5000 Hz is the modern profile's maximum (20 kHz raw, 4:1).
        let modern = {
            drop(store);
            StateStore::open(dir.path(), DasProfile::Modern).unwrap()
        };
        let mut fast = good();
        fast.rate_hz = 5000.0;
        modern.save(&fast).unwrap();
        assert_eq!(modern.load().unwrap(), Some(fast));
    }
}
