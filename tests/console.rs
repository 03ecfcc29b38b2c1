//! The therapist's console (`bws console`) against the real services, over plain HTTP on
//! loopback: login (a wrong password and a cross-origin POST refused, guessing limited), live
//! status over Server-Sent Events, commands under the therapist's name in the audit, bad input
//! refused with a sentence and nothing sent.

use bws_messages::SessionState;
use bws_system_tests::rig::system;
use bws_system_tests::{free_port, Service, TempDir};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// One HTTP/1.1 request on a fresh connection; the status code, the headers and the body (for
/// an event stream: what arrived within `read_for`).
async fn http(
    addr: &str,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &str,
    read_for: Duration,
) -> (u16, String, String) {
    let mut s = tokio::net::TcpStream::connect(addr).await.expect("connect");
    let mut req = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    req.push_str(&format!("Content-Length: {}\r\n\r\n{body}", body.len()));
    s.write_all(req.as_bytes()).await.expect("write");
    let mut buf = Vec::new();
    let _ = tokio::time::timeout(read_for, s.read_to_end(&mut buf)).await;
    let text = String::from_utf8_lossy(&buf).to_string();
    let (head, rest) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let code = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (code, head.to_string(), rest.to_string())
}

fn header<'a>(head: &'a str, name: &str) -> Option<&'a str> {
    head.lines().find_map(|l| {
        let (k, v) = l.split_once(':')?;
        k.trim().eq_ignore_ascii_case(name).then(|| v.trim())
    })
}

/// The console of `sys` on a free port, with one therapist "t1" whose hash the console made
/// itself (`--hash-password`, the password on stdin); its address.
async fn console_of(sys: &bws_system_tests::rig::System, dir: &TempDir) -> (Service, String) {
    let hash = {
        use std::io::Write;
        let mut p = std::process::Command::new(bws_system_tests::binary("bws"))
            .args(["console", "--hash-password"])
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .spawn()
            .expect("bws");
        p.stdin
            .take()
            .expect("stdin")
            .write_all(format!("{PASSWORD}\n").as_bytes())
            .expect("write");
        let out = p.wait_with_output().expect("hash");
        assert!(out.status.success());
        String::from_utf8(out.stdout)
            .expect("utf8")
            .trim()
            .to_string()
    };
    assert!(hash.starts_with("$argon2id$"), "{hash}");
    let users = dir.0.join("users.toml");
    std::fs::write(
        &users,
        format!("[[user]]\nname = \"t1\"\nhash = \"{hash}\"\n"),
    )
    .expect("users");
    let addr = format!("127.0.0.1:{}", free_port());
    let mut args: Vec<String> = vec!["console".into(), "--unit".into(), sys.unit.clone()];
    for e in &sys.endpoints {
        args.extend(["--connect".into(), e.clone()]);
    }
    args.extend([
        "--http".into(),
        addr.clone(),
        "--users".into(),
        users.display().to_string(),
    ]);
    let console =
        tokio::task::spawn_blocking(move || Service::start("bws", &args, Duration::from_secs(60)))
            .await
            .expect("console");
    assert_eq!(
        console.ready["url"].as_str(),
        Some(format!("http://{addr}/unit/{}/", sys.unit).as_str())
    );
    (console, addr)
}

/// The therapist's password in these tests.
const PASSWORD: &str = "correct horse battery";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_therapist_logs_in_sees_the_unit_and_commands_it_under_their_name() {
    let sys = system().await;
    let dir = TempDir::new(&sys.unit);
    let (console, addr) = console_of(&sys, &dir).await;
    let origin = format!("http://{addr}");
    let form = "application/x-www-form-urlencoded";
    let quick = Duration::from_secs(5);
    // Nobody logged in: the page sends the browser to the login, the API refuses.
    let page = format!("/unit/{}/", sys.unit);
    let (code, head, _) = http(&addr, "GET", &page, &[], "", quick).await;
    assert_eq!(
        (code, header(&head, "location")),
        (303, Some("/login")),
        "{head}"
    );
    let cmd_path = format!("/unit/{}/command", sys.unit);
    let (code, _, _) = http(
        &addr,
        "POST",
        &cmd_path,
        &[("Origin", &origin)],
        "{}",
        quick,
    )
    .await;
    assert_eq!(code, 401);
    // A wrong password is refused; so is a login from another origin.
    let wrong = "name=t1&password=guess";
    let (code, _, body) = http(
        &addr,
        "POST",
        "/login",
        &[("Origin", &origin), ("Content-Type", form)],
        wrong,
        quick,
    )
    .await;
    assert_eq!(code, 401, "{body}");
    assert!(body.contains("wrong name or password"));
    let right = "name=t1&password=correct+horse+battery";
    let (code, _, _) = http(
        &addr,
        "POST",
        "/login",
        &[("Origin", "http://evil.example"), ("Content-Type", form)],
        right,
        quick,
    )
    .await;
    assert_eq!(code, 403);
    // The right one opens a session: an HttpOnly, SameSite=Strict cookie.
    let (code, head, _) = http(
        &addr,
        "POST",
        "/login",
        &[("Origin", &origin), ("Content-Type", form)],
        right,
        quick,
    )
    .await;
    assert_eq!(code, 303, "{head}");
    let set = header(&head, "set-cookie").expect("cookie").to_string();
    assert!(
        set.contains("HttpOnly") && set.contains("SameSite=Strict"),
        "{set}"
    );
    let cookie = set.split(';').next().expect("kv").to_string();
    let (code, _, body) = http(&addr, "GET", &page, &[("Cookie", &cookie)], "", quick).await;
    assert_eq!(code, 200);
    assert!(body.contains("EMERGENCY STOP") && body.contains("t1"));
    // Live data: the supervisor's status within half a second.
    let events = format!("/unit/{}/events", sys.unit);
    let (code, _, stream) = http(
        &addr,
        "GET",
        &events,
        &[("Cookie", &cookie)],
        "",
        Duration::from_millis(1500),
    )
    .await;
    assert_eq!(code, 200);
    let first = stream
        .lines()
        .filter_map(|l| l.strip_prefix("data:"))
        .filter_map(|d| serde_json::from_str::<serde_json::Value>(d.trim()).ok())
        .find(|d| !d["status"].is_null())
        .expect("a status event");
    assert_eq!(first["status"]["state"], "idle");
    assert!(
        first["status_age_ms"].as_u64().expect("age") < 500,
        "{first}"
    );
    // A command, under the therapist's name; bad input changes nothing and says why.
    let post = |body: &'static str| {
        let (addr, path, origin, cookie) = (
            addr.clone(),
            cmd_path.clone(),
            origin.clone(),
            cookie.clone(),
        );
        async move {
            http(
                &addr,
                "POST",
                &path,
                &[
                    ("Origin", &origin),
                    ("Cookie", &cookie),
                    ("Content-Type", "application/json"),
                ],
                body,
                quick,
            )
            .await
        }
    };
    let (code, _, body) = post(r#"{"command":"set_patient","mass_kg":82}"#).await;
    assert_eq!(code, 200, "{body}");
    let reply: bws_messages::CommandReply = serde_json::from_str(&body).expect("reply");
    assert!(reply.accepted, "{reply:?}");
    assert_eq!(reply.status.patient_mass_kg, Some(82.0));
    let (code, _, body) = post(r#"{"command":"set_patient","kg":82}"#).await;
    assert_eq!(code, 400);
    assert!(
        body.contains("nothing was sent") && body.contains("kg"),
        "{body}"
    );
    let audit = std::fs::read_to_string(&sys.audit).expect("audit");
    assert!(
        audit.contains("\"client\":\"t1\"") && audit.contains("set_patient"),
        "{audit}"
    );
    assert_eq!(
        audit.matches("set_patient").count(),
        1,
        "the bad one was not sent"
    );
    // A cross-origin POST with the therapist's cookie is refused.
    let (code, _, _) = http(
        &addr,
        "POST",
        &cmd_path,
        &[
            ("Origin", "http://evil.example"),
            ("Cookie", &cookie),
            ("Content-Type", "application/json"),
        ],
        r#"{"command":"start"}"#,
        quick,
    )
    .await;
    assert_eq!(code, 403);
    assert_eq!(sys.state(), Some(SessionState::Idle));
    // Guessing: after console.login_attempts_per_minute failures (5) the address waits.
    let mut codes = vec![];
    for _ in 0..6 {
        let (c, _, _) = http(
            &addr,
            "POST",
            "/login",
            &[("Origin", &origin), ("Content-Type", form)],
            wrong,
            quick,
        )
        .await;
        codes.push(c);
    }
    // (One failure above already counted.)
    assert_eq!(codes, vec![401, 401, 401, 401, 429, 429], "{codes:?}");
    drop(console);
}

/// `node tests/browser/console.mjs <step>` against the console at `addr`: its JSON lines, as
/// they come, on a channel (the driver runs on a thread of its own).
fn browser(
    sys: &bws_system_tests::rig::System,
    addr: &str,
    step: &str,
    shot: &std::path::Path,
) -> std::sync::mpsc::Receiver<serde_json::Value> {
    use std::io::BufRead;
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/browser/console.mjs");
    let mut child = std::process::Command::new("node")
        .arg(script)
        .arg(step)
        .env("BWS_URL", format!("http://{addr}"))
        .env("BWS_UNIT", &sys.unit)
        .env("BWS_USER", "t1")
        .env("BWS_PASSWORD", PASSWORD)
        .env("BWS_SHOT", shot)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("node (tests/run.sh installs it and the driver's playwright-core)");
    let out = child.stdout.take().expect("stdout");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) {
                if tx.send(v).is_err() {
                    break;
                }
            }
        }
        let _ = child.wait();
    });
    rx
}

/// The driver's next line (it failing or going silent fails the test).
fn next(rx: &std::sync::mpsc::Receiver<serde_json::Value>, want: &str) -> serde_json::Value {
    let v = rx
        .recv_timeout(Duration::from_secs(90))
        .unwrap_or_else(|_| panic!("the browser driver said nothing of {want}"));
    assert!(v["error"].is_null(), "browser: {v}");
    assert_eq!(v["step"], want, "{v}");
    v
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_runs_from_the_page_in_a_real_browser() {
    let mut sys = system().await;
    let dir = TempDir::new(&sys.unit);
    let (_console, addr) = console_of(&sys, &dir).await;
    let shot = std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../target"))
        .join("console.png");
    // A wrong password is refused in the browser too.
    let rx = browser(&sys, &addr, "wrong-password", &shot);
    let v = tokio::task::block_in_place(|| next(&rx, "wrong-password"));
    assert_eq!(v["refused"], true);
    let audit_before = std::fs::read_to_string(&sys.audit).unwrap_or_default();
    let rx = browser(&sys, &addr, "session", &shot);
    tokio::task::block_in_place(|| next(&rx, "logged-in"));
    // The page sent nothing by loading.
    let audit = std::fs::read_to_string(&sys.audit).unwrap_or_default();
    assert_eq!(
        audit.lines().count(),
        audit_before.lines().count(),
        "{audit}"
    );
    let v = tokio::task::block_in_place(|| next(&rx, "supporting"));
    let f: f64 = v["force"]
        .as_str()
        .expect("f")
        .trim_end_matches(" N")
        .parse()
        .expect("n");
    assert!((f - 147.1).abs() < 3.0, "{v}");
    let v = tokio::task::block_in_place(|| next(&rx, "estop-clicked"));
    let click_ms = v["unix_ms"].as_u64().expect("ms");
    let at = sys.sample_count().saturating_sub(200);
    sys.wait_sample("estop", at, Duration::from_secs(5), |x| {
        x.flags & bws_messages::flags::ESTOP != 0
    })
    .await;
    let seen_ms = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock")
        .as_millis() as u64;
    eprintln!(
        "CONSOLE e-stop: the loop's estop seen {} ms after the click",
        seen_ms.saturating_sub(click_ms)
    );
    assert!(
        seen_ms.saturating_sub(click_ms) < 100,
        "{} ms",
        seen_ms - click_ms
    );
    let v = tokio::task::block_in_place(|| next(&rx, "estop-shown"));
    assert!(v["banner"].as_str().unwrap_or("").contains("Reset"), "{v}");
    tokio::task::block_in_place(|| next(&rx, "ready-for-restart"));
    let lines = std::fs::read_to_string(&sys.audit)
        .unwrap_or_default()
        .lines()
        .count();
    sys.sup.signal(9);
    let _ = tokio::task::block_in_place(|| sys.sup.wait_exit(Duration::from_secs(5)));
    let v = tokio::task::block_in_place(|| next(&rx, "lost"));
    assert_eq!(v["estop_enabled"], true, "{v}");
    sys.restart_supervisor().await;
    let v = tokio::task::block_in_place(|| next(&rx, "back"));
    eprintln!("CONSOLE after the supervisor's restart: {v}");
    // Nothing was sent by the page while it was lost or when it came back.
    let audit = std::fs::read_to_string(&sys.audit).unwrap_or_default();
    let commands_after = audit
        .lines()
        .skip(lines)
        .filter(|l| l.contains("\"kind\":\"command\""))
        .count();
    assert_eq!(commands_after, 0, "{audit}");
    assert!(shot.exists(), "the screenshot");
}
