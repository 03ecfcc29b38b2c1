//! The append-only audit log: one JSON object per line, flushed as written, so that nothing
//! already recorded is lost if the process dies.

use bws_messages::AuditEvent;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::Path;

/// An open audit file (or none).
pub struct AuditLog {
    file: Option<File>,
    /// Write failures so far (reported in the log and status, never fatal).
    pub failures: u64,
}

impl AuditLog {
    /// Opens `path` for appending (creating it and its folder), or no file for `None`.
    pub fn open(path: Option<&Path>) -> std::io::Result<Self> {
        let file = match path {
            None => None,
            Some(p) => {
                if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir)?;
                }
                Some(OpenOptions::new().create(true).append(true).open(p)?)
            }
        };
        Ok(AuditLog { file, failures: 0 })
    }

    /// Appends one event.
    pub fn write(&mut self, e: &AuditEvent) {
        if let Some(f) = &mut self.file {
            let mut line = serde_json::to_vec(e).unwrap_or_default();
            line.push(b'\n');
            if f.write_all(&line).and_then(|_| f.flush()).is_err() {
                self.failures += 1;
            }
        }
    }
}
