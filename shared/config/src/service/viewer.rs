//! `[viewer]`: recordings and live streaming.

use crate::{invalid, ConfigError};
use serde::Deserialize;

/// `[viewer]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawViewer {
    pub mode: String,
    pub recordings_dir: String,
    pub live_url: String,
    #[serde(default = "default_rotate_minutes")]
    pub rotate_minutes: f64,
    #[serde(default)]
    pub file_index: bool,
}

fn default_rotate_minutes() -> f64 {
    15.0
}

/// Validated `[viewer]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewerConfig {
    /// Save a recording file.
    pub save: bool,
    /// Stream to a live viewer.
    pub live: bool,
    /// Folder for recordings.
    pub recordings_dir: String,
    /// gRPC proxy URL of the live viewer.
    pub live_url: String,
    /// A recording named by time continues in a new file after this long, min (0: never).
    pub rotate_minutes: f64,
    /// Each file ends with Rerun's chunk index (its footer), built in memory while it is open.
    pub file_index: bool,
}

pub(crate) fn validate_viewer(v: &RawViewer) -> Result<ViewerConfig, ConfigError> {
    let (save, live) = match v.mode.as_str() {
        "save" => (true, false),
        "live" => (false, true),
        "both" => (true, true),
        other => {
            return Err(invalid(
                "viewer.mode",
                other,
                "must be \"save\", \"live\" or \"both\"",
            ))
        }
    };
    if v.recordings_dir.is_empty() {
        return Err(invalid(
            "viewer.recordings_dir",
            "\"\"",
            "must name a folder",
        ));
    }
    if !(v.live_url.starts_with("rerun+http://") || v.live_url.starts_with("rerun+https://")) {
        return Err(invalid(
            "viewer.live_url",
            &v.live_url,
            "must look like rerun+http://127.0.0.1:9876/proxy",
        ));
    }
    if !(v.rotate_minutes.is_finite() && v.rotate_minutes >= 0.0) {
        return Err(invalid(
            "viewer.rotate_minutes",
            v.rotate_minutes,
            "must be >= 0 minutes (0: one file for the viewer's whole run)",
        ));
    }
    Ok(ViewerConfig {
        rotate_minutes: v.rotate_minutes,
        file_index: v.file_index,
        save,
        live,
        recordings_dir: v.recordings_dir.clone(),
        live_url: v.live_url.clone(),
    })
}
