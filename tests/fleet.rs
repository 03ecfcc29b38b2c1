//! A clinic's fleet: `bws fleet up` with four units behind one router, security on, per-unit
//! logins and the rules `bws fleet acl` generates. A therapist commands their unit and is not
//! answered on another; a station sees all four and commands none; a unit's supervisor login
//! cannot move another unit's setpoint; a unit that dies is seen lost by the station while the
//! others keep supporting, and a station started after it died gets its last status from the
//! router's store; a router restart keeps every patient held and the station and
//! therapist come back.

use bws_client::Client;
use bws_messages::command::Command;
use bws_messages::{keys, SampleBatch, SessionState, Status};
use bws_system_tests::{bws_in, console_rig, fleet_rig, unique_unit, Service, TempDir};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

type Seen = Arc<Mutex<BTreeMap<String, (Status, Instant)>>>;

/// Every unit's newest status, as a station's subscription gets them.
async fn watch(s: &zenoh::Session) -> (Seen, zenoh::pubsub::Subscriber<()>) {
    let seen: Seen = Arc::default();
    let s2 = seen.clone();
    let sub = s
        .declare_subscriber("bws/*/supervisor/status")
        .callback(move |m| {
            if let Ok(st) = bws_messages::decode::<Status>(&m.payload().to_bytes()) {
                if let Ok(mut g) = s2.lock() {
                    g.insert(st.unit.clone(), (st, Instant::now()));
                }
            }
        })
        .await
        .expect("subscribe");
    (seen, sub)
}

fn live(seen: &Seen, unit: &str, within: Duration) -> Option<Status> {
    seen.lock()
        .ok()?
        .get(unit)
        .filter(|(_, at)| at.elapsed() < within)
        .map(|(s, _)| s.clone())
}

fn kill(pid: &serde_json::Value) {
    let pid = pid.as_u64().expect("pid").to_string();
    let st = std::process::Command::new("kill")
        .args(["-KILL", &pid])
        .status()
        .expect("kill");
    assert!(st.success());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn four_units_behind_one_router_each_login_held_to_its_own() {
    let dir = TempDir::new("fleet");
    let tag = unique_unit("f");
    let units: Vec<String> = (1..=4).map(|i| format!("{tag}-u{i}")).collect();
    let therapists = vec![("t1", vec![units[0].clone()]), ("t2", units[1..].to_vec())];
    let d = dir.0.clone();
    let us = units.clone();
    let fleet = tokio::task::spawn_blocking(move || {
        fleet_rig::start(&d, "fleet", us, &therapists, &["desk"], None, None)
    })
    .await
    .expect("fleet up");
    let fdir = fleet.dir.clone();
    let fleet_s = fleet.file.display().to_string();
    let up = &fleet.up;
    let as_login = |name: &str| {
        let name = name.to_string();
        let f = &fleet;
        async move { f.session_as(&name).await }
    };
    let t1 = as_login("t1").await;
    let t2 = as_login("t2").await;
    let desk = as_login("desk").await;
    let (seen, _sub) = watch(&desk).await;
    // The station sees all four units.
    fleet_rig::until("the station sees four units", 20, || {
        units
            .iter()
            .all(|u| live(&seen, u, Duration::from_secs(1)).is_some())
    })
    .await;
    // t1 runs a session on unit 1; t2 on units 2 and 3.
    let client = |s: &zenoh::Session, unit: &str, name: &str| {
        Client::on_session(s.clone(), unit, name, Duration::from_secs(3))
    };
    for (s, unit, name) in [
        (&t1, &units[0], "t1"),
        (&t2, &units[1], "t2"),
        (&t2, &units[2], "t2"),
    ] {
        fleet_rig::start_session(&client(s, unit, name), unit, 100.0).await;
    }
    for u in &units[..3] {
        fleet_rig::until(&format!("{u} supporting"), 30, || {
            live(&seen, u, Duration::from_secs(1))
                .is_some_and(|s| s.state == SessionState::Supporting)
        })
        .await;
    }
    // t1 on unit 2, the station on unit 1: no answer, nothing changes.
    let before = live(&seen, &units[1], Duration::from_secs(1)).expect("u2");
    let r = client(&t1, &units[1], "t1").send(Command::Stop {}).await;
    assert!(r.is_err(), "t1 must not reach unit 2: {r:?}");
    let r = client(&desk, &units[0], "desk")
        .send(Command::Estop {})
        .await;
    assert!(r.is_err(), "the station must not command: {r:?}");
    tokio::time::sleep(Duration::from_millis(300)).await;
    let after = live(&seen, &units[1], Duration::from_secs(1)).expect("u2");
    assert_eq!(
        (before.state, after.state),
        (SessionState::Supporting, SessionState::Supporting)
    );
    assert_eq!(
        live(&seen, &units[0], Duration::from_secs(1))
            .expect("u1")
            .state,
        SessionState::Supporting
    );
    // Unit 1's supervisor login cannot set unit 2's setpoint: unit 2's loop never sees 150 N.
    let rogue = as_login(&format!("supervisor@{}", units[0])).await;
    let refs: Arc<Mutex<Vec<f64>>> = Arc::default();
    let r2 = refs.clone();
    let _samples = desk
        .declare_subscriber(keys::samples(&units[1]))
        .callback(move |m| {
            if let Ok(b) = bws_messages::decode::<SampleBatch>(&m.payload().to_bytes()) {
                if let Ok(mut g) = r2.lock() {
                    g.extend(b.samples.iter().map(|s| s.reference_n));
                }
            }
        })
        .await
        .expect("samples");
    let sp = bws_messages::Setpoint {
        version: bws_messages::PROTOCOL_VERSION,
        force_n: 150.0,
        seq: 1_000_000,
        epoch: 1,
    };
    for _ in 0..20 {
        rogue
            .put(keys::setpoint(&units[1]), bws_messages::encode(&sp))
            .await
            .expect("put");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    fleet_rig::until("unit 2's samples", 10, || {
        refs.lock().expect("l").len() > 500
    })
    .await;
    let worst = refs
        .lock()
        .expect("l")
        .iter()
        .fold(0.0f64, |m, r| m.max((r - 100.0).abs()));
    assert!(worst < 1.0, "unit 2's reference moved by {worst} N");
    // Unit 3 dies: the station sees it lost within about a second; units 1 and 2 go on.
    let pids = up.ready["pids"][&units[2]].clone();
    for p in ["supervisor", "control-loop", "viewer"] {
        kill(&pids[p]);
    }
    let t_kill = Instant::now();
    fleet_rig::until("unit 3 lost", 5, || {
        live(&seen, &units[2], Duration::from_secs(1)).is_none()
    })
    .await;
    eprintln!(
        "FLEET unit 3 seen lost {} ms after its processes were killed",
        t_kill.elapsed().as_millis()
    );
    for u in &units[..2] {
        let s = live(&seen, u, Duration::from_secs(1)).expect("live");
        let f = s.force_n.expect("force");
        assert!(
            s.state == SessionState::Supporting && (f - 100.0).abs() < 5.0,
            "{u}: {s:?}"
        );
    }
    // The station's own table says the same.
    let desk_cfg = fdir.join("desk.toml").display().to_string();
    let d = dir.0.clone();
    let fs2 = fleet_s.clone();
    let r = tokio::task::spawn_blocking(move || {
        bws_in(
            &d,
            &[
                "--config", &desk_cfg, "fleet", "--fleet", &fs2, "status", "--count", "4", "--json",
            ],
            Duration::from_secs(60),
        )
    })
    .await
    .expect("status");
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let last: serde_json::Value =
        serde_json::from_str(r.stdout.lines().last().expect("a table")).expect("json");
    let links: Vec<&str> = last["units"]
        .as_array()
        .expect("units")
        .iter()
        .map(|u| u["link"].as_str().unwrap_or(""))
        .collect();
    // Unit 3 died before this station started: its last status comes from the router's
    // store, aged by the router's timestamp, so it is lost with what it last said. (The
    // station asks the store at once and every 2 s while a unit is missing: a first query
    // that raced its session's start is answered by the second, so four tables, not two.)
    assert_eq!(links, vec!["live", "live", "lost", "live"], "{last}");
    let u3 = &last["units"][2];
    assert_eq!(u3["state"], "supporting", "{u3}");
    assert!(
        u3["last_seen_ms"].as_u64().expect("age") >= 1000,
        "the stored status is aged from when it was published: {u3}"
    );
    assert!(
        (u3["force_n"].as_f64().expect("force") - 100.0).abs() < 5.0,
        "{u3}"
    );
    // Unit 1's console, started now, lists the fleet: unit 3 lost (the store's last status),
    // the others live; its own unit links to its page, and it commands only that one.
    let unit1_cfg = fdir.join(&units[0]).join("bws.toml").display().to_string();
    let (_console, addr) = console_rig::console_with(
        &dir,
        &["--config".into(), unit1_cfg],
        &["--fleet".into(), fleet_s.clone()],
        "http",
        &units[0],
    )
    .await;
    let (code, head, _) =
        console_rig::http(&addr, "GET", "/units", &[], "", Duration::from_secs(5)).await;
    assert_eq!(
        (code, console_rig::header(&head, "location")),
        (303, Some("/login")),
        "nobody logged in: {head}"
    );
    let cookie = console_rig::login(&addr, "t1").await;
    let list = {
        let t0 = Instant::now();
        loop {
            let (code, _, body) = console_rig::http(
                &addr,
                "GET",
                "/units.json",
                &[("Cookie", &cookie)],
                "",
                Duration::from_secs(5),
            )
            .await;
            assert_eq!(code, 200, "{body}");
            let v: serde_json::Value = serde_json::from_str(&body).expect("json");
            let links: Vec<String> = v["units"]
                .as_array()
                .expect("units")
                .iter()
                .map(|u| u["link"].as_str().unwrap_or("").to_string())
                .collect();
            if links == ["live", "live", "lost", "live"] {
                break v;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "the console's list: {v}"
            );
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    };
    assert_eq!(list["units"][0]["page"], format!("/unit/{}/", units[0]));
    assert_eq!(list["units"][2]["state"], "supporting", "{list}");
    let (code, _, body) = console_rig::http(
        &addr,
        "POST",
        &format!("/unit/{}/command", units[1]),
        &[
            ("Origin", &format!("http://{addr}")),
            ("Cookie", &cookie),
            ("Content-Type", "application/json"),
        ],
        r#"{"command":"stop"}"#,
        Duration::from_secs(5),
    )
    .await;
    assert_eq!(
        code, 404,
        "another unit's command through unit 1's console: {body}"
    );
    // The router restarts: the patients stay held; the station and the therapist come back.
    kill(&up.ready["router_pid"]);
    let router_cfg = fdir.join("router.toml").display().to_string();
    let args: Vec<String> = vec!["--config".into(), router_cfg, "router".into()];
    tokio::time::sleep(Duration::from_millis(500)).await;
    let _router =
        tokio::task::spawn_blocking(move || Service::start("bws", &args, Duration::from_secs(60)))
            .await
            .expect("router");
    fleet_rig::until("the station sees units 1, 2 and 4 again", 60, || {
        [0, 1, 3]
            .iter()
            .all(|&i| live(&seen, &units[i], Duration::from_secs(1)).is_some())
    })
    .await;
    for u in &units[..2] {
        let s = live(&seen, u, Duration::from_secs(1)).expect("live");
        let f = s.force_n.expect("force");
        assert!(
            (f - 100.0).abs() < 5.0,
            "{u} after the router's restart: {s:?}"
        );
    }
    let r = client(&t1, &units[0], "t1")
        .send(Command::Status {})
        .await
        .expect("t1 back");
    eprintln!(
        "FLEET after the router's restart, unit 1: {:?} at {:?} N",
        r.status.state, r.status.force_n
    );
    drop(fleet);
}
