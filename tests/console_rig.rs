//! The therapist's console under test: `bws console` started with two therapists (t1, t2) on
//! a free port, plain HTTP and TLS requests on fresh connections, and the headless-Chromium
//! driver (`tests/browser/console.mjs`) run as a child that reports its steps as JSON lines.
//! Shared by `tests/console.rs` and the console benchmark.

use crate::{free_port, Service, TempDir};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// One HTTP/1.1 request on a fresh connection; the status code, the headers and the body (for
/// an event stream: what arrived within `read_for`).
pub async fn http(
    addr: &str,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &str,
    read_for: Duration,
) -> (u16, String, String) {
    let s = tokio::net::TcpStream::connect(addr).await.expect("connect");
    exchange(s, addr, method, path, headers, body, read_for).await
}

/// [`http`] on a connection already open (plain or TLS).
pub async fn exchange(
    mut s: impl tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin,
    addr: &str,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &str,
    read_for: Duration,
) -> (u16, String, String) {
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

/// Logs `user` (t1 or t2, [`PASSWORD`]) in to the plain-HTTP console at `addr`: the cookie
/// to send (`name=value`).
pub async fn login(addr: &str, user: &str) -> String {
    let (code, head, body) = http(
        addr,
        "POST",
        "/login",
        &[
            ("Origin", &format!("http://{addr}")),
            ("Content-Type", "application/x-www-form-urlencoded"),
        ],
        &format!("name={user}&password={}", PASSWORD.replace(' ', "+")),
        Duration::from_secs(5),
    )
    .await;
    assert_eq!(code, 303, "{head}\n{body}");
    header(&head, "set-cookie")
        .and_then(|c| c.split(';').next())
        .expect("a cookie")
        .to_string()
}

/// The value of header `name` in a response head.
pub fn header<'a>(head: &'a str, name: &str) -> Option<&'a str> {
    head.lines().find_map(|l| {
        let (k, v) = l.split_once(':')?;
        k.trim().eq_ignore_ascii_case(name).then(|| v.trim())
    })
}

/// A hash of [`PASSWORD`] made by the console itself (`--hash-password`, the password on
/// stdin).
pub fn password_hash() -> String {
    use std::io::Write;
    let mut p = std::process::Command::new(crate::binary("bws"))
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
    let hash = String::from_utf8(out.stdout)
        .expect("utf8")
        .trim()
        .to_string();
    assert!(hash.starts_with("$argon2id$"), "{hash}");
    hash
}

/// `bws <head> console --http <free port> --users <therapists t1 and t2>`: the console and
/// its address. `head` is what selects the deployment (`--config FILE`, or nothing and the
/// Zenoh flags in `tail`).
pub async fn console_with(
    dir: &TempDir,
    head: &[String],
    tail: &[String],
    scheme: &str,
    unit: &str,
) -> (Service, String) {
    let hash = password_hash();
    let users = dir.0.join("users.toml");
    std::fs::write(
        &users,
        format!("[[user]]\nname = \"t1\"\nhash = \"{hash}\"\n\n[[user]]\nname = \"t2\"\nhash = \"{hash}\"\n"),
    )
    .expect("users");
    let addr = format!("127.0.0.1:{}", free_port());
    let mut args: Vec<String> = head.to_vec();
    args.push("console".into());
    args.extend_from_slice(tail);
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
        Some(format!("{scheme}://{addr}/unit/{unit}/").as_str())
    );
    (console, addr)
}

/// The console of the peer-mode `sys` on a free port, plain HTTP.
pub async fn console_of(sys: &crate::rig::System, dir: &TempDir) -> (Service, String) {
    let mut tail: Vec<String> = vec!["--unit".into(), sys.unit.clone()];
    for e in &sys.endpoints {
        tail.extend(["--connect".into(), e.clone()]);
    }
    console_with(dir, &[], &tail, "http", &sys.unit).await
}

/// The therapist's password in these tests.
pub const PASSWORD: &str = "correct horse battery";

/// `node tests/browser/console.mjs <step>` against the console at `addr`: its JSON lines, as
/// they come, on a channel (the driver runs on a thread of its own), and its stdin (where the
/// driver waits for the test to have acted on the unit).
pub fn browser(
    unit: &str,
    addr: &str,
    step: &str,
    shot: &std::path::Path,
) -> (
    std::sync::mpsc::Receiver<serde_json::Value>,
    std::process::ChildStdin,
) {
    use std::io::BufRead;
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/browser/console.mjs");
    let mut child = std::process::Command::new("node")
        .arg(script)
        .arg(step)
        .env("BWS_URL", format!("http://{addr}"))
        .env("BWS_UNIT", unit)
        .env("BWS_USER", "t1")
        .env("BWS_USER2", "t2")
        .env("BWS_PASSWORD", PASSWORD)
        .env("BWS_SHOT", shot)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("node (tests/run.sh installs it and the driver's playwright-core)");
    let out = child.stdout.take().expect("stdout");
    let stdin = child.stdin.take().expect("stdin");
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
    (rx, stdin)
}

/// The driver's next line (it failing or going silent fails the test).
pub fn next(rx: &std::sync::mpsc::Receiver<serde_json::Value>, want: &str) -> serde_json::Value {
    let v = rx
        .recv_timeout(Duration::from_secs(90))
        .unwrap_or_else(|_| panic!("the browser driver said nothing of {want}"));
    assert!(v["error"].is_null(), "browser: {v}");
    assert_eq!(v["step"], want, "{v}");
    v
}

/// Tells the driver to go on.
pub fn go(stdin: &mut std::process::ChildStdin) {
    use std::io::Write;
    writeln!(stdin, "go").expect("the browser driver's stdin");
}

/// One request over TLS, the server's certificate checked against `ca` for 127.0.0.1.
pub async fn https(
    ca: &std::path::Path,
    addr: &str,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &str,
    read_for: Duration,
) -> (u16, String, String) {
    use rustls_pki_types::pem::PemObject;
    use tokio_rustls::rustls;
    let mut roots = rustls::RootCertStore::empty();
    for c in rustls_pki_types::CertificateDer::pem_file_iter(ca).expect("ca.pem") {
        roots.add(c.expect("a CA certificate")).expect("add");
    }
    let provider = std::sync::Arc::new(rustls::crypto::aws_lc_rs::default_provider());
    let config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .expect("versions")
        .with_root_certificates(roots)
        .with_no_client_auth();
    let tcp = tokio::net::TcpStream::connect(addr).await.expect("connect");
    let name = rustls_pki_types::ServerName::try_from("127.0.0.1").expect("name");
    let tls = tokio_rustls::TlsConnector::from(std::sync::Arc::new(config))
        .connect(name, tcp)
        .await
        .expect("the TLS handshake, the console's certificate checked against ca.pem");
    exchange(tls, addr, method, path, headers, body, read_for).await
}
