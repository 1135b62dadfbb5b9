//! Calibration state that survives restarts, written atomically (temporary file,
//! fsync, rename, fsync of the directory).

use crate::engine::Compensation;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PersistedState {
    pub compensation: Compensation,
    pub method: String,
    pub rate_hz: f64,
}

pub struct StateStore {
    path: PathBuf,
}

impl StateStore {
    pub fn new(dir: &Path) -> Self {
        Self {
            path: dir.join("calibration.json"),
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// `Ok(None)` when nothing was saved yet; a damaged file is an error naming it.
    pub fn load(&self) -> Result<Option<PersistedState>, String> {
        match std::fs::read_to_string(&self.path) {
            Ok(t) => serde_json::from_str(&t)
                .map(Some)
                .map_err(|e| format!("{}: {e}", self.path.display())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(format!("{}: {e}", self.path.display())),
        }
    }

    pub fn save(&self, s: &PersistedState) -> Result<(), String> {
        let dir = self.path.parent().unwrap_or(Path::new("."));
        let e = |e: std::io::Error| format!("{}: {e}", self.path.display());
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
