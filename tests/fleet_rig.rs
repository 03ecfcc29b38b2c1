//! A fleet on this machine for the multi-process tests and the fleet benchmark: the fleet
//! description written, the logins' certificates made as on a second host (from `bws fleet acl
//! --identities` and `make-certs.sh --names`), `bws fleet up` started and waited on, and
//! sessions under any of the fleet's logins.

use crate::{Service, TestConfig};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A running `bws fleet up`, security on.
pub struct Fleet {
    /// The base configuration (security on: QUIC, mutual TLS, logins, access rules).
    pub base: TestConfig,
    /// The fleet description.
    pub file: PathBuf,
    /// `bws fleet up --dir`: derived configurations, audit logs, recordings, `certs/`.
    pub dir: PathBuf,
    /// The unit names, in the description's order.
    pub units: Vec<String>,
    /// The launcher (its ready line has `pids` per unit and `router_pid`); dropped, it stops.
    pub up: Service,
}

/// The description: `units`, `therapists` as (name, units), `stations`, all on `base`.
pub fn description(
    base: &Path,
    units: &[String],
    therapists: &[(&str, Vec<String>)],
    stations: &[&str],
) -> String {
    let mut text = format!("[fleet]\nconfig = \"{}\"\n", base.display());
    for u in units {
        text.push_str(&format!("[[unit]]\nname = \"{u}\"\n"));
    }
    for (name, us) in therapists {
        let list: Vec<String> = us.iter().map(|u| format!("\"{u}\"")).collect();
        text.push_str(&format!(
            "[[therapist]]\nname = \"{name}\"\nunits = [{}]\n",
            list.join(", ")
        ));
    }
    for s in stations {
        text.push_str(&format!("[[station]]\nname = \"{s}\"\n"));
    }
    text
}

/// Makes the certificates and passwords of every login of `file` in `certs`, the router's
/// naming `hosts` too (the addresses it is dialled at).
pub fn make_certs(file: &Path, certs: &Path, hosts: &[&str]) {
    let parent = certs.parent().expect("certs has a parent");
    std::fs::create_dir_all(parent).expect("dir");
    let ids = parent.join("identities.txt");
    let r = crate::bws(&[
        "fleet",
        "--fleet",
        file.to_str().expect("utf-8 path"),
        "acl",
        "--identities",
        ids.to_str().expect("utf-8 path"),
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let out = std::process::Command::new("bash")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/zenoh/make-certs.sh"
        ))
        .arg("--names")
        .arg(&ids)
        .arg(certs)
        .args(hosts)
        .output()
        .expect("make-certs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Writes the description in `dir` (a fresh `base` configuration when `base` is None), makes
/// the certificates in `<run>/certs` unless `certs` names a folder made before (then linked),
/// and starts `bws fleet up --dir <run>` (waiting up to 240 s for its ready line).
pub fn start(
    dir: &Path,
    name: &str,
    units: Vec<String>,
    therapists: &[(&str, Vec<String>)],
    stations: &[&str],
    base: Option<&TestConfig>,
    certs: Option<&Path>,
) -> Fleet {
    let base = match base {
        Some(b) => b.clone_with_certs(b.certs.as_deref().expect("a secure config")),
        None => TestConfig::write_secure(dir, &crate::unique_unit(name)),
    };
    let file = dir.join(format!("{name}.toml"));
    std::fs::write(&file, description(&base.path, &units, therapists, stations))
        .expect("fleet description");
    let run = dir.join(name);
    std::fs::create_dir_all(&run).expect("dir");
    match certs {
        Some(c) => std::os::unix::fs::symlink(c, run.join("certs")).expect("link certs"),
        None => make_certs(&file, &run.join("certs"), &[]),
    }
    let args: Vec<String> = vec![
        "fleet".into(),
        "--fleet".into(),
        file.display().to_string(),
        "up".into(),
        "--dir".into(),
        run.display().to_string(),
        "--quiet".into(),
    ];
    let up = Service::start("bws", &args, Duration::from_secs(240));
    Fleet {
        base,
        file,
        dir: run,
        units,
        up,
    }
}

/// Starts a session on `unit` as `client` would: ramp 200 N/s, 75 kg, `force_n`, start; every
/// reply must accept.
pub async fn start_session(client: &bws_client::Client, unit: &str, force_n: f64) {
    use bws_messages::command::Command;
    for cmd in [
        Command::SetRamp {
            rate_n_per_s: 200.0,
        },
        Command::SetPatient { mass_kg: 75.0 },
        Command::SetSupport {
            force_n: Some(force_n),
            percent_bw: None,
        },
        Command::Start {},
    ] {
        let r = client.send(cmd).await.expect("reply");
        assert!(r.accepted, "{unit}: {r:?}");
    }
}

/// Waits (up to `secs`) until `f` holds; panics naming `what` if it never does.
pub async fn until(what: &str, secs: u64, f: impl Fn() -> bool) {
    let t0 = std::time::Instant::now();
    while !f() {
        assert!(
            t0.elapsed() < Duration::from_secs(secs),
            "timed out: {what}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

impl Fleet {
    /// A client session as the fleet's login `name` (TLS and password).
    pub async fn session_as(&self, name: &str) -> zenoh::Session {
        self.base
            .clone_with_certs(&self.dir.join("certs"))
            .session_as(name, true, true)
            .await
            .unwrap_or_else(|e| panic!("session as {name}: {e}"))
    }

    /// The pid of `role` (supervisor, control-loop, viewer) of `unit`, from the ready line.
    pub fn pid(&self, unit: &str, role: &str) -> u32 {
        self.up.ready["pids"][unit][role]
            .as_u64()
            .unwrap_or_else(|| panic!("no pid of {unit}'s {role}: {}", self.up.ready))
            as u32
    }

    /// The router's pid.
    pub fn router_pid(&self) -> u32 {
        self.up.ready["router_pid"].as_u64().expect("router pid") as u32
    }
}
