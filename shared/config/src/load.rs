//! Where a configuration comes from: a text, a file (its relative paths taken from its own
//! folder), `--config` or `$BWS_CONFIG`, or the built-in default.

use crate::*;
use std::path::Path;

/// Parses and validates a configuration text; `origin` names it in errors.
pub fn parse(text: &str, origin: &str) -> Result<Config, ConfigError> {
    let raw: RawConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
        origin: origin.into(),
        message: e.to_string(),
    })?;
    raw.validate()
}

/// Reads, parses and validates a configuration file; its relative paths
/// ([`Config::resolve_paths`]) are taken from the file's own folder, wherever the process runs.
pub fn load_file(path: &Path) -> Result<Config, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    let mut c = parse(&text, &path.display().to_string())?;
    let folder = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    c.resolve_paths(&folder);
    Ok(c)
}

/// `a/b/../c` as `a/c`, without touching the file system (a `..` that climbs above the start
/// is kept).
fn lexical(p: &Path) -> std::path::PathBuf {
    use std::path::Component;
    let mut out: Vec<Component> = Vec::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir if matches!(out.last(), Some(Component::Normal(_))) => {
                out.pop();
            }
            c => out.push(c),
        }
    }
    if out.is_empty() {
        return std::path::PathBuf::from(".");
    }
    out.iter().collect()
}

/// Where the built-in configuration's relative paths are taken from: `config/` under the
/// working directory, as if it were read from the checkout's `config/default.toml`.
pub const BUILT_IN_FOLDER: &str = "config";

impl Config {
    /// The Zenoh login of this unit's process of `role`: `<role>@<loop.unit>` in a fleet
    /// (`zenoh.security.unit_logins`), else `role` itself.
    pub fn login_of(&self, role: &str) -> String {
        if self.zenoh.security.unit_logins {
            crate::fleet::unit_user(role, &self.loop_.unit)
        } else {
            role.to_string()
        }
    }

    /// Makes the relative paths of the configuration (`zenoh.security.certs_dir`,
    /// `zenoh.security.acl_file`, `supervisor.audit_path`, `viewer.recordings_dir`,
    /// `plot.font_path`, `console.users_file`, `console.tls`) relative to `folder` (absolute paths stay as they are).
    pub fn resolve_paths(&mut self, folder: &Path) {
        let at = |p: &Path| -> std::path::PathBuf {
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                lexical(&folder.join(p))
            }
        };
        let sec = &mut self.zenoh.security;
        sec.certs_dir = at(&sec.certs_dir);
        sec.acl_file = sec.acl_file.as_deref().map(at);
        let text = |s: &str| at(Path::new(s)).display().to_string();
        self.supervisor.audit_path = self.supervisor.audit_path.as_deref().map(text);
        self.viewer.recordings_dir = text(&self.viewer.recordings_dir);
        self.font_path = text(&self.font_path);
        self.console.users_file = self.console.users_file.as_deref().map(at);
        if let Some(t) = &mut self.console.tls {
            t.cert = at(&t.cert);
            t.key = at(&t.key);
        }
    }
}

/// The configuration every binary starts from: `flag` (`--config FILE`), else the file named
/// by `$BWS_CONFIG`, else the built-in `config/default.toml`.
pub fn load(flag: Option<&Path>) -> Result<Config, ConfigError> {
    match flag
        .map(Path::to_path_buf)
        .or_else(|| std::env::var_os("BWS_CONFIG").map(std::path::PathBuf::from))
    {
        Some(p) => load_file(&p),
        None => default_config(),
    }
}

/// The built-in default configuration, its relative paths taken from [`BUILT_IN_FOLDER`].
pub fn default_config() -> Result<Config, ConfigError> {
    let mut c = parse(DEFAULT_TOML, "built-in config/default.toml")?;
    c.resolve_paths(Path::new(BUILT_IN_FOLDER));
    Ok(c)
}
