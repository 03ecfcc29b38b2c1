//! `bws fleet up`: the router and the fleet's units on this machine, security on.
//!
//! Into `--dir` (default `out/fleet`) it writes, from the fleet description and the fleet's
//! configuration:
//! - `acl.json5`, the router's access rules (`bws fleet acl`), and `identities.txt`;
//! - `certs/`: a CA, a certificate and a password per login (`make-certs.sh --names`), made
//!   once and kept (delete the folder to make new ones);
//! - `<unit>/bws.toml`: the configuration of one unit's services: the fleet's, with
//!   `loop.unit`, per-unit logins (`zenoh.security.unit_logins`), the generated rules and
//!   certificates, and the unit's own audit log and recordings under `<unit>/`;
//! - `<name>.toml` for each therapist and station: the same with `client_user = <name>`, for
//!   `bws --config out/fleet/<name>.toml ctl --unit <unit> ...` or `fleet status`.
//!
//! Then it starts the router and each unit (loop, supervisor, viewer, each waited for as `bws
//! up` does). A unit whose service dies is reported and the others go on. Ctrl-C stops every
//! unit (supervisor first: the loop holds the patient, then stops the motor, the winch
//! holding the cable) and the router last; unload the patients first (`bws ctl stop`).

use crate::launch::{bin_dir, Proc, Stack, StartArgs, UpArgs};
use anyhow::{anyhow, bail, Context, Result};
use bws_config::fleet::Fleet;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// `bws fleet up`.
#[derive(Debug, Clone, clap::Args)]
pub struct FleetUpArgs {
    /// Where the generated files, certificates, audit logs and recordings go.
    #[arg(long, default_value = "out/fleet")]
    pub dir: PathBuf,
    /// Start only the units whose `host` is this (several hosts: run `fleet up --host H` on
    /// each, and `--no-router` on all but the router's).
    #[arg(long)]
    pub host: Option<String>,
    /// Start no router (it runs on another host).
    #[arg(long)]
    pub no_router: bool,
    /// Where the binaries are, how long each may take, what is echoed.
    #[command(flatten)]
    pub start: StartArgs,
}

fn absolute(p: &Path) -> Result<PathBuf> {
    Ok(if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir()?.join(p)
    })
}

/// Sets `path` (dotted) in a TOML table, creating tables on the way.
fn set(t: &mut toml::Table, path: &str, v: toml::Value) {
    let mut keys: Vec<&str> = path.split('.').collect();
    let last = keys.pop().unwrap_or(path);
    let mut cur = t;
    for k in keys {
        cur = cur
            .entry(k)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .expect("a table on the way");
    }
    cur.insert(last.to_string(), v);
}

fn get<'a>(t: &'a toml::Table, path: &str) -> Option<&'a toml::Value> {
    let mut keys = path.split('.');
    let mut v = t.get(keys.next()?)?;
    for k in keys {
        v = v.as_table()?.get(k)?;
    }
    Some(v)
}

/// The fleet's configuration as a table, its relative paths made absolute (from its folder),
/// with the fleet's rules and certificates.
fn base_table(fleet: &Fleet, dir: &Path) -> Result<toml::Table> {
    let text = std::fs::read_to_string(&fleet.config)
        .with_context(|| format!("reading {}", fleet.config.display()))?;
    let mut t: toml::Table = text
        .parse()
        .map_err(|e| anyhow!("{}: {e}", fleet.config.display()))?;
    let folder = absolute(fleet.config.parent().unwrap_or(Path::new(".")))?;
    for key in [
        "plot.font_path",
        "console.users_file",
        "console.tls.cert",
        "console.tls.key",
    ] {
        if let Some(s) = get(&t, key).and_then(toml::Value::as_str) {
            if !s.is_empty() && Path::new(s).is_relative() {
                let abs = folder.join(s).display().to_string();
                set(&mut t, key, toml::Value::String(abs));
            }
        }
    }
    let s = |p: PathBuf| toml::Value::String(p.display().to_string());
    set(&mut t, "zenoh.security.certs_dir", s(dir.join("certs")));
    set(&mut t, "zenoh.security.acl_file", s(dir.join("acl.json5")));
    set(
        &mut t,
        "zenoh.security.unit_logins",
        toml::Value::Boolean(true),
    );
    set(&mut t, "zenoh.launch_router", toml::Value::Boolean(false));
    Ok(t)
}

/// Writes `t` to `path` (checked by loading it as every service will).
fn write_config(t: &toml::Table, path: &Path) -> Result<()> {
    let text = format!(
        "# Written by `bws fleet up` from the fleet description: do not edit (it is written \
         again on every start).\n{}",
        toml::to_string(t)?
    );
    std::fs::write(path, &text).with_context(|| format!("writing {}", path.display()))?;
    bws_config::load_file(path).map_err(|e| anyhow!("the generated {}: {e}", path.display()))?;
    Ok(())
}

/// Makes the certificates and passwords of every login unless `certs` has them all.
fn certificates(fleet: &Fleet, dir: &Path, hosts: &[String]) -> Result<()> {
    let certs = dir.join("certs");
    let ids = fleet.identities();
    let missing: Vec<&String> = ids
        .iter()
        .filter(|n| !certs.join(format!("{n}.pem")).exists())
        .collect();
    if certs.join("ca.pem").exists() && missing.is_empty() {
        return Ok(());
    }
    let names = dir.join("identities.txt");
    // Beside the fleet's configuration (config/zenoh/), else the checkout's.
    let script = [
        absolute(fleet.config.parent().unwrap_or(Path::new(".")))?.join("zenoh/make-certs.sh"),
        absolute(Path::new("config/zenoh/make-certs.sh"))?,
    ]
    .into_iter()
    .find(|p| p.exists())
    .unwrap_or_else(|| PathBuf::from("config/zenoh/make-certs.sh"));
    if !script.exists() {
        bail!(
            "{} is missing: make the certificates of {} with it (or your PKI) into {}",
            script.display(),
            names.display(),
            certs.display()
        );
    }
    eprintln!(
        "bws fleet up: making certificates for {} logins in {}",
        ids.len(),
        certs.display()
    );
    let out = std::process::Command::new("bash")
        .arg(&script)
        .arg("--names")
        .arg(&names)
        .arg(&certs)
        .args(hosts)
        .output()
        .with_context(|| format!("running {}", script.display()))?;
    if !out.status.success() {
        bail!(
            "{} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(())
}

/// Runs `bws fleet up` until Ctrl-C/SIGTERM; the exit code.
pub async fn run(fleet_path: &Path, a: &FleetUpArgs) -> Result<i32> {
    let (fleet, cfg) = super::load(fleet_path)?;
    let z = &cfg.zenoh;
    if z.mode != "client" || !z.security.auth {
        bail!(
            "fleet.config = {}: a fleet runs with security on (zenoh.mode = \"client\", \
             zenoh.security.auth = true; see config/secure.toml): its rules are per login",
            fleet.config.display()
        );
    }
    let dir = absolute(&a.dir)?;
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let template = super::template_of(&cfg, None)?;
    std::fs::write(dir.join("acl.json5"), super::acl_text(&fleet, &template)?)?;
    std::fs::write(
        dir.join("identities.txt"),
        fleet.identities().join("\n") + "\n",
    )?;
    let hosts: Vec<String> = fleet
        .units
        .iter()
        .map(|u| u.host.clone())
        .filter(|h| h != "localhost" && h != "127.0.0.1")
        .collect();
    certificates(&fleet, &dir, &hosts)?;
    let base = base_table(&fleet, &dir)?;
    let router_cfg = dir.join("router.toml");
    write_config(&base, &router_cfg)?;
    for name in fleet
        .therapists
        .iter()
        .map(|t| t.name.clone())
        .chain(fleet.stations.iter().cloned())
    {
        let mut t = base.clone();
        set(
            &mut t,
            "zenoh.security.client_user",
            toml::Value::String(name.clone()),
        );
        write_config(&t, &dir.join(format!("{name}.toml")))?;
    }
    let here: Vec<&bws_config::fleet::FleetUnit> = fleet
        .units
        .iter()
        .filter(|u| a.host.as_ref().is_none_or(|h| &u.host == h))
        .collect();
    if here.is_empty() {
        bail!(
            "no unit of {} runs on host {:?}",
            fleet_path.display(),
            a.host.as_deref().unwrap_or("")
        );
    }
    let mut unit_cfgs = Vec::new();
    for u in &here {
        let udir = dir.join(&u.name);
        std::fs::create_dir_all(&udir)?;
        let mut t = base.clone();
        set(&mut t, "loop.unit", toml::Value::String(u.name.clone()));
        let s = |p: PathBuf| toml::Value::String(p.display().to_string());
        set(&mut t, "supervisor.audit_path", s(udir.join("audit.jsonl")));
        set(&mut t, "viewer.recordings_dir", s(udir.join("recordings")));
        let path = udir.join("bws.toml");
        write_config(&t, &path)?;
        unit_cfgs.push((u.name.clone(), path));
    }
    let up = UpArgs {
        unit: None,
        save: None,
        recordings_dir: None,
        live: None,
        start: a.start.clone(),
    };
    let timeout = Duration::from_secs_f64(a.start.ready_timeout_s);
    let mut router = if a.no_router {
        None
    } else {
        let exe = bin_dir(&a.start)?.join("bws");
        let args: Vec<String> = vec![
            "--config".into(),
            router_cfg.display().to_string(),
            "router".into(),
        ];
        Some(Proc::start("router", &exe, &args, timeout, a.start.quiet)?)
    };
    let mut stacks: Vec<Stack> = Vec::new();
    for (unit, path) in &unit_cfgs {
        let io_node = cfg.hardware.kind == bws_config::HardwareKind::IoNode;
        match Stack::start(Some(path), unit, &up, false, io_node) {
            Ok(s) => stacks.push(s),
            Err(e) => {
                for s in &mut stacks {
                    s.stop();
                }
                if let Some(r) = &mut router {
                    r.stop(Duration::from_secs(10));
                }
                return Err(e.context(format!("unit {unit}")));
            }
        }
    }
    bws_service::announce(&bws_messages::ServiceLine::new(
        bws_messages::Lifecycle::Ready,
        "bws-fleet",
        None,
        serde_json::json!({
            "units": unit_cfgs.iter().map(|(u, _)| u).collect::<Vec<_>>(),
            "pids": stacks.iter().map(|s| (s.unit.clone(), serde_json::Value::Object(s.procs.iter()
                .map(|p| (p.name.to_string(), p.ready["pid"].clone()))
                .collect())))
                .collect::<serde_json::Map<_, _>>(),
            "router": router.as_ref().map(|r| r.ready.clone()),
            "router_pid": router.as_ref().map(|r| r.ready["pid"].clone()),
            "dir": dir,
            "routers": z.routers,
        }),
    ));
    eprintln!(
        "bws fleet up: {} units ready ({}) behind {}; files in {}",
        stacks.len(),
        unit_cfgs
            .iter()
            .map(|(u, _)| u.as_str())
            .collect::<Vec<_>>()
            .join(", "),
        z.routers.join(", "),
        dir.display()
    );
    if let Some(t) = fleet.therapists.first() {
        eprintln!(
            "  therapist {}: bws --config {} ctl --unit {} status",
            t.name,
            dir.join(format!("{}.toml", t.name)).display(),
            t.units[0]
        );
    }
    if let Some(s) = fleet.stations.first() {
        eprintln!(
            "  station {s}: bws --config {} fleet --fleet {} status",
            dir.join(format!("{s}.toml")).display(),
            fleet_path.display()
        );
    }
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    let mut int = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
    let mut poll = tokio::time::interval(Duration::from_millis(200));
    let mut reported = vec![false; stacks.len()];
    loop {
        tokio::select! {
            _ = int.recv() => break,
            _ = term.recv() => break,
            _ = poll.tick() => {
                for (i, s) in stacks.iter_mut().enumerate() {
                    if !reported[i] {
                        if let Some(f) = s.failed() {
                            eprintln!("bws fleet up: unit {}: {f} (the other units go on)", s.unit);
                            reported[i] = true;
                        }
                    }
                }
                if let Some(r) = &mut router {
                    if let Some(f) = r.failed() {
                        eprintln!("bws fleet up: the router: {f}");
                    }
                }
            }
        }
    }
    let report = tokio::task::spawn_blocking(move || {
        let mut lines = Vec::new();
        for s in &mut stacks {
            let stopped = s.stop();
            lines.push(format!("{}: {stopped}", s.unit));
        }
        if let Some(r) = &mut router {
            lines.push(format!("router {}", r.stop(Duration::from_secs(10))));
        }
        lines
    })
    .await
    .map_err(|e| anyhow!("{e}"))?;
    for l in report {
        eprintln!("bws fleet up: {l}");
    }
    Ok(0)
}
