//! Two wards, two routers: Zenoh's router-to-router topology, in two network namespaces joined
//! by a veth pair (10.77.k.1 and 10.77.k.2, nothing else on them), security on. Ward A runs
//! unit `ua` and its router; ward B runs unit `ub` and its router, which dials A's
//! (`zenoh.router_connect`). Each unit's services reach only their own ward's router. From ward
//! B a therapist commands ward A's unit through both routers, the station of ward B sees both
//! units, a therapist in ward A is still refused on ward B's unit (not theirs), and a station
//! started after ward A's unit died gets its last status from ward B's router's store.
//!
//! Needs root (network namespaces) and `ip`; `tests/run.sh` runs as root on this machine.

use bws_system_tests::{binary, fleet_rig, Service, TempDir, TestConfig};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// Two namespaces and the veth pair between them; deleted on drop.
struct Wards {
    a: String,
    b: String,
    ip_a: String,
    ip_b: String,
}

fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().expect("run ip");
    assert!(
        out.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

impl Wards {
    fn new() -> Wards {
        let id = std::process::id();
        let (a, b) = (format!("bwsmesh{id}a"), format!("bwsmesh{id}b"));
        let k = 1 + id % 250;
        let (ip_a, ip_b) = (format!("10.77.{k}.1"), format!("10.77.{k}.2"));
        ip(&["netns", "add", &a]);
        ip(&["netns", "add", &b]);
        let w = Wards { a, b, ip_a, ip_b };
        let (va, vb) = (format!("bv{id}a"), format!("bv{id}b"));
        ip(&[
            "link", "add", &va, "netns", &w.a, "type", "veth", "peer", "name", &vb, "netns", &w.b,
        ]);
        for (ns, dev, addr) in [(&w.a, &va, &w.ip_a), (&w.b, &vb, &w.ip_b)] {
            ip(&["-n", ns, "addr", "add", &format!("{addr}/24"), "dev", dev]);
            ip(&["-n", ns, "link", "set", dev, "up"]);
            ip(&["-n", ns, "link", "set", "lo", "up"]);
        }
        w
    }
}

impl Drop for Wards {
    fn drop(&mut self) {
        for ns in [&self.a, &self.b] {
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

/// `bws args` inside namespace `ns`, waited for (up to `timeout`): exit code and stdout.
fn bws_in_ns(ns: &str, args: &[&str], timeout: Duration) -> (Option<i32>, String, String) {
    let mut child = Command::new("ip")
        .args(["netns", "exec", ns])
        .arg(binary("bws"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn");
    let t0 = Instant::now();
    loop {
        if let Some(st) = child.try_wait().expect("wait") {
            let out = child.wait_with_output().expect("output");
            return (
                st.code(),
                String::from_utf8_lossy(&out.stdout).into(),
                String::from_utf8_lossy(&out.stderr).into(),
            );
        }
        if t0.elapsed() > timeout {
            let _ = child.kill();
            let out = child.wait_with_output().expect("output");
            return (
                None,
                String::from_utf8_lossy(&out.stdout).into(),
                String::from_utf8_lossy(&out.stderr).into(),
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// `bws fleet up` of one ward, in its namespace.
fn ward_up(ns: &str, fleet: &Path, host: &str, dir: &Path) -> Service {
    let args: Vec<String> = vec![
        "netns".into(),
        "exec".into(),
        ns.into(),
        binary("bws").display().to_string(),
        "fleet".into(),
        "--fleet".into(),
        fleet.display().to_string(),
        "up".into(),
        "--host".into(),
        host.into(),
        "--dir".into(),
        dir.display().to_string(),
    ];
    Service::start_program(
        Path::new("ip"),
        &format!("fleet up {host}"),
        &args,
        Duration::from_secs(240),
    )
}

/// The ward's base configuration: the shipped secure one, its units dialling `router`, its
/// router listening there and dialling `peers`.
fn ward_config(dir: &Path, name: &str, router: &str, peers: &[String]) -> PathBuf {
    let d = dir.join(name);
    std::fs::create_dir_all(&d).expect("dir");
    let c = TestConfig::write_secure(&d, name);
    let text = std::fs::read_to_string(&c.path).expect("config");
    let old = format!("routers = [\"{}\"]", c.router.as_deref().expect("router"));
    assert!(text.contains(&old), "the test config has no {old}");
    let list: Vec<String> = peers.iter().map(|p| format!("\"{p}\"")).collect();
    let text = text
        .replacen(&old, &format!("routers = [\"{router}\"]"), 1)
        .replacen(
            "router_connect = []",
            &format!("router_connect = [{}]", list.join(", ")),
            1,
        );
    std::fs::write(&c.path, text).expect("write");
    c.path
}

#[test]
fn two_wards_two_routers_one_fleet() {
    let dir = TempDir::new("mesh");
    let w = Wards::new();
    let router_a = format!("quic/{}:7447", w.ip_a);
    let router_b = format!("quic/{}:7447", w.ip_b);
    let cfg_a = ward_config(&dir.0, "ward-a", &router_a, &[]);
    let cfg_b = ward_config(&dir.0, "ward-b", &router_b, std::slice::from_ref(&router_a));
    let fleet = |cfg: &Path| {
        format!(
            "[fleet]\nconfig = \"{}\"\n\
             [[unit]]\nname = \"ua\"\nhost = \"ward-a\"\n\
             [[unit]]\nname = \"ub\"\nhost = \"ward-b\"\n\
             [[therapist]]\nname = \"t1\"\nunits = [\"ua\"]\n\
             [[therapist]]\nname = \"t2\"\nunits = [\"ub\"]\n\
             [[station]]\nname = \"desk\"\n",
            cfg.display()
        )
    };
    let (fa, fb) = (dir.0.join("fleet-a.toml"), dir.0.join("fleet-b.toml"));
    std::fs::write(&fa, fleet(&cfg_a)).expect("fleet a");
    std::fs::write(&fb, fleet(&cfg_b)).expect("fleet b");
    // One set of logins for both wards: the router's certificate names both addresses.
    let certs = dir.0.join("certs");
    fleet_rig::make_certs(&fa, &certs, &[&w.ip_a, &w.ip_b]);
    let (run_a, run_b) = (dir.0.join("run-a"), dir.0.join("run-b"));
    for r in [&run_a, &run_b] {
        std::fs::create_dir_all(r).expect("dir");
        std::os::unix::fs::symlink(&certs, r.join("certs")).expect("link");
    }
    let mut up_a = ward_up(&w.a, &fa, "ward-a", &run_a);
    let up_b = ward_up(&w.b, &fb, "ward-b", &run_b);
    let conf = |run: &Path, who: &str| run.join(format!("{who}.toml")).display().to_string();
    let quick = Duration::from_secs(30);
    // Ward B's therapist t1 commands ward A's unit through both routers.
    let t1_b = conf(&run_b, "t1");
    let t0 = Instant::now();
    loop {
        let (code, out, err) = bws_in_ns(
            &w.b,
            &["--config", &t1_b, "ctl", "--unit", "ua", "patient", "70kg"],
            quick,
        );
        if code == Some(0) {
            eprintln!(
                "MESH t1 in ward B commanded ua in ward A in {:?}: {out}",
                t0.elapsed()
            );
            break;
        }
        // Two wards starting at once on two cores can overrun a loop into a fault (its
        // supervisor says so and holds): the therapist resets it, across the link too.
        if out.contains("state fault") {
            eprintln!("MESH ua started in a fault, reset from ward B: {out}");
            let _ = bws_in_ns(
                &w.b,
                &["--config", &t1_b, "ctl", "--unit", "ua", "reset"],
                quick,
            );
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "t1 in ward B never reached ua: {out}\n{err}\nward A:\n{}\nward B:\n{}",
            up_a.stderr_text(),
            up_b.stderr_text()
        );
    }
    // ... and from ward A is refused on ward B's unit, which is not theirs: the link carries
    // only what each router already allowed its own clients.
    let (code, out, _) = bws_in_ns(
        &w.a,
        &[
            "--config",
            &conf(&run_a, "t1"),
            "ctl",
            "--unit",
            "ub",
            "patient",
            "70kg",
        ],
        quick,
    );
    assert_ne!(
        code,
        Some(0),
        "t1 must not command ub across the link: {out}"
    );
    // Ward A's t2 reaches ub in ward B the other way round.
    let (code, out, err) = bws_in_ns(
        &w.a,
        &[
            "--config",
            &conf(&run_a, "t2"),
            "ctl",
            "--unit",
            "ub",
            "status",
        ],
        quick,
    );
    assert_eq!(code, Some(0), "t2 in ward A to ub: {out}\n{err}");
    // Ward B's station sees both units.
    let desk_b = conf(&run_b, "desk");
    let fb_s = fb.display().to_string();
    let table = |ns: &str| {
        let (code, out, err) = bws_in_ns(
            ns,
            &[
                "--config", &desk_b, "fleet", "--fleet", &fb_s, "status", "--count", "4", "--json",
            ],
            Duration::from_secs(60),
        );
        assert_eq!(code, Some(0), "{err}");
        serde_json::from_str::<serde_json::Value>(out.lines().last().expect("a table"))
            .expect("json")
    };
    let last = table(&w.b);
    let links: Vec<&str> = last["units"]
        .as_array()
        .expect("units")
        .iter()
        .map(|u| u["link"].as_str().unwrap_or(""))
        .collect();
    assert_eq!(links, ["live", "live"], "{last}");
    assert_eq!(last["units"][0]["patient_mass_kg"], 70.0, "{last}");
    // Ward A's unit and router stop; a station started in ward B afterwards still has ua's
    // last status, from ward B's router's own store.
    up_a.signal(libc::SIGTERM);
    assert!(
        up_a.wait_exit(Duration::from_secs(60)).is_some(),
        "ward A stops"
    );
    let last = table(&w.b);
    assert_eq!(last["units"][0]["link"], "lost", "{last}");
    assert_eq!(last["units"][0]["patient_mass_kg"], 70.0, "{last}");
    assert_eq!(last["units"][1]["link"], "live", "{last}");
}
