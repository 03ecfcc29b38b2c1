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
    Ok(ViewerConfig {
        save,
        live,
        recordings_dir: v.recordings_dir.clone(),
        live_url: v.live_url.clone(),
    })
}
