//! `bws console`: the therapist's console, a web page served from this binary for one unit at
//! `/unit/<unit>/`, on `console.listen` (loopback by default).
//!
//! - **Live data** over Server-Sent Events (`/unit/<unit>/events`): the supervisor's status as it
//!   arrives (10 Hz and on change) with its age, and the force trace (target and measured,
//!   `console.trace_hz` min/max points a second, [`live`]); a page that connects gets the last
//!   30 s at once.
//! - **Commands** (`POST /unit/<unit>/command`, a `bws_messages::command::Command` as JSON) go
//!   through `bws-client` (request ids, resends, the e-stop's confirm-or-refuse) with the
//!   logged-in therapist's name as `client`, so the audit names them and the console adds no
//!   second protocol. The answer is the supervisor's `CommandReply`; a body that is not a
//!   command gets 400 and a sentence naming what is wrong, and nothing is sent.
//! - **Who** ([`auth`]): therapists log in with a name and password checked against
//!   `console.users_file` (argon2 hashes; no default password); a login is a random token in an
//!   HttpOnly, SameSite=Strict cookie that lasts `console.session_minutes` without use; every
//!   POST must carry the console's own `Origin`; failed logins per address are limited to
//!   `console.login_attempts_per_minute`.
//! - **HTTPS** ([`tls`]) when `[console.tls]` names a certificate and key; the cookie is then
//!   `Secure` and the Origin must be `https://`.
//! - **Zenoh**: with security on, the console's own session logs in as `console.zenoh_user`
//!   (certificate and password from `zenoh.security.certs_dir`), so the router's access rules
//!   for that user decide what reaches the unit, whichever therapist is logged in to the page.
//!
//! - **The units** ([`units`], `/units`): every unit the console's login may read, live, with
//!   the router's stored last status of units gone; the fleet's units with `--fleet`.
//!
//! The page ([`PAGE`]) sends no command by itself: not on load, not on reconnect.

pub mod auth;
pub mod live;
pub mod tls;
pub mod units;

use anyhow::{anyhow, Context, Result};
use auth::{LoginRefused, Sessions, Users};
use axum::extract::{ConnectInfo, Path, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{Html, IntoResponse, Redirect, Response};
use axum::routing::{get, post};
use axum::serve::ListenerExt;
use axum::{Form, Router};
use bws_bus::Topology;
use bws_client::Client;
use bws_messages::command::Command;
use bws_messages::{keys, SampleBatch, Status};
use live::Live;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The page, served from the binary.
pub const PAGE: &str = include_str!("page.html");

/// `bws console`.
#[derive(Debug, Clone, clap::Args)]
pub struct ConsoleArgs {
    /// The Zenoh flags (`--unit`, `--connect`, ...), as for `bws ctl`.
    #[command(flatten)]
    pub common: bws_bus::CommonArgs,
    /// Serve HTTP here instead of `console.listen` (`--listen` is Zenoh's).
    #[arg(long, value_name = "ADDR:PORT")]
    pub http: Option<SocketAddr>,
    /// The users file instead of `console.users_file`.
    #[arg(long)]
    pub users: Option<std::path::PathBuf>,
    /// Print a password hash for the users file (the password is read from stdin) and exit.
    #[arg(long)]
    pub hash_password: bool,
    /// The fleet description (config/fleet.toml): the unit list (`/units`) shows its units in
    /// its order, never seen ones too, with links to their consoles (`[[unit]] console`).
    #[arg(long)]
    pub fleet: Option<std::path::PathBuf>,
}

/// What every request handler shares.
struct Shared {
    unit: String,
    /// The page with this unit's name and limits filled in (the user's name per request).
    page: String,
    users: Users,
    sessions: Mutex<Sessions>,
    live: Arc<Mutex<Live>>,
    session: zenoh::Session,
    clients: Mutex<std::collections::HashMap<String, Arc<Client>>>,
    secure: bool,
    /// The list of units (`/units`).
    units: units::UnitList,
    /// The list's page with this unit's name filled in (the user's name per request).
    units_page: String,
}

type App = Arc<Shared>;

/// Runs `bws console` until Ctrl-C; returns the exit code.
pub async fn run(mut cfg: bws_config::Config, a: &ConsoleArgs) -> Result<i32> {
    if a.hash_password {
        let mut line = String::new();
        std::io::stdin()
            .read_line(&mut line)
            .context("reading the password from stdin")?;
        println!(
            "{}",
            auth::hash_password(line.trim_end_matches(['\r', '\n']))?
        );
        return Ok(0);
    }
    let mut z = a.common.apply_client(&mut cfg)?;
    let c = cfg.console.clone();
    // Not the command-line tools' "therapist": the console's own login, its own ACL subject.
    // In a fleet (`zenoh.security.unit_logins`) it is the unit's: console@<unit>.
    let user = cfg.login_of(&c.zenoh_user);
    z.identity = cfg.zenoh.identity(&user);
    let acceptor = c.tls.as_ref().map(tls::acceptor).transpose()?;
    let users_file = a.users.clone().or(c.users_file.clone()).ok_or_else(|| {
        anyhow!(
            "console.users_file is empty: nobody could log in (write one with entries from \
             `bws console --hash-password`, and name it in the configuration or with --users)"
        )
    })?;
    let users = Users::load(&users_file)?;
    let fleet = a
        .fleet
        .as_ref()
        .map(|p| bws_config::fleet::load_fleet(p).map_err(|e| anyhow!("--fleet: {e}")))
        .transpose()?;
    let listen = a.http.unwrap_or(c.listen);
    let unit = cfg.loop_.unit.clone();
    let session = bws_bus::open(&z)
        .await
        .map_err(|e| anyhow!("opening the zenoh session: {e}"))?;
    let live = Arc::new(Mutex::new(Live::new(c.trace_hz)));
    let l = live.clone();
    let _status = bws_bus::subscribe(
        &session,
        keys::status(&unit),
        move |m: Result<Status, _>| {
            if let (Ok(st), Ok(mut g)) = (m, l.lock()) {
                g.on_status(st, Instant::now());
            }
        },
    )
    .await?;
    let l = live.clone();
    let _samples = bws_bus::subscribe(
        &session,
        keys::samples(&unit),
        move |m: Result<SampleBatch, _>| {
            if let (Ok(b), Ok(mut g)) = (m, l.lock()) {
                for s in &b.samples {
                    g.on_sample(s);
                }
            }
        },
    )
    .await?;
    let unit_list = units::UnitList::start(&session, &unit, fleet.as_ref()).await?;
    let sup = &cfg.supervisor;
    let page = PAGE
        .replace("{{UNIT}}", &html_escape(&unit))
        .replace("{{MAX_N}}", &format!("{}", sup.max_support_n))
        .replace("{{MAX_PCT}}", &format!("{}", sup.max_support_pct_bw))
        .replace(
            "{{LIMIT_MIN_CM}}",
            &format!("{}", 100.0 * sup.min_fall_limit_m),
        )
        .replace(
            "{{LIMIT_MAX_CM}}",
            &format!("{}", 100.0 * sup.max_fall_limit_m),
        );
    let app: App = Arc::new(Shared {
        unit: unit.clone(),
        page,
        users,
        sessions: Mutex::new(Sessions::new(
            Duration::from_secs_f64(c.session_s),
            c.login_attempts_per_minute,
        )),
        live,
        session,
        clients: Mutex::new(Default::default()),
        secure: acceptor.is_some(),
        units: unit_list,
        units_page: units::UNITS_PAGE.replace("{{UNIT}}", &html_escape(&unit)),
    });
    let router = routes(app);
    let listener = tokio::net::TcpListener::bind(listen)
        .await
        .with_context(|| format!("binding console.listen = {listen}"))?;
    let bound = listener.local_addr()?;
    let scheme = if acceptor.is_some() { "https" } else { "http" };
    let mut signals = bws_service::Signals::install()?;
    let stop = async move {
        let _ = signals.recv().await;
    };
    let app = router.into_make_service_with_connect_info::<SocketAddr>();
    let served = match acceptor {
        // (`tap_io`: the connect-info of any listener whose address is a SocketAddr.)
        Some(acc) => {
            let l = tls::TlsListener::new(listener, acc)?.tap_io(|_| {});
            announce_ready(&unit, scheme, bound, &user, &z);
            axum::serve(l, app).with_graceful_shutdown(stop).await
        }
        None => {
            // The event stream's small writes go out at once (no Nagle delay).
            let l = listener.tap_io(|s| {
                let _ = s.set_nodelay(true);
            });
            announce_ready(&unit, scheme, bound, &user, &z);
            axum::serve(l, app).with_graceful_shutdown(stop).await
        }
    };
    served.context("serving the console")?;
    Ok(0)
}

/// The ready line: where the page is and who the console is on the bus.
fn announce_ready(
    unit: &str,
    scheme: &str,
    bound: SocketAddr,
    zenoh_user: &str,
    z: &bws_bus::ZenohConfig,
) {
    bws_service::announce(&bws_messages::ServiceLine::new(
        bws_messages::Lifecycle::Ready,
        "console",
        Some(unit),
        serde_json::json!({
            "url": format!("{scheme}://{bound}/unit/{unit}/"),
            "listen": bound,
            "zenoh_user": z.identity.as_ref().map(|_| zenoh_user),
        }),
    ));
}

fn routes(app: App) -> Router {
    Router::new()
        .route("/", get(root))
        .route("/login", get(login_page).post(login))
        .route("/logout", post(logout))
        .route("/units", get(units_page))
        .route("/units.json", get(units_json))
        .route("/unit/{unit}/", get(page))
        .route("/unit/{unit}/events", get(events))
        .route("/unit/{unit}/command", post(command))
        .with_state(app)
}

/// A plain-text error response.
fn refuse(code: StatusCode, why: impl Into<String>) -> Response {
    (
        code,
        [(header::CONTENT_TYPE, "text/plain; charset=utf-8")],
        why.into(),
    )
        .into_response()
}

/// The logged-in therapist of a request, or the response that refuses it.
fn user(app: &App, headers: &HeaderMap) -> Result<String, Response> {
    let cookie = headers.get(header::COOKIE).and_then(|v| v.to_str().ok());
    let token = auth::cookie_token(cookie);
    let mut s = app
        .sessions
        .lock()
        .map_err(|_| refuse(StatusCode::INTERNAL_SERVER_ERROR, "session table poisoned"))?;
    token
        .and_then(|t| s.user(&t, Instant::now()))
        .ok_or_else(|| refuse(StatusCode::UNAUTHORIZED, "log in first"))
}

/// Refuses a state-changing request from another origin (CSRF).
fn check_origin(app: &App, headers: &HeaderMap) -> Result<(), Response> {
    let get = |h| {
        headers
            .get(h)
            .and_then(|v: &header::HeaderValue| v.to_str().ok())
    };
    if auth::same_origin(get(header::ORIGIN), get(header::HOST), app.secure) {
        Ok(())
    } else {
        Err(refuse(
            StatusCode::FORBIDDEN,
            "refused: this request did not come from the console's own page (Origin)",
        ))
    }
}

fn unit_ok(app: &App, unit: &str) -> Result<(), Response> {
    if unit == app.unit {
        Ok(())
    } else {
        Err(refuse(
            StatusCode::NOT_FOUND,
            format!("no unit {unit:?} here: this console serves {:?}", app.unit),
        ))
    }
}

async fn root(State(app): State<App>) -> Redirect {
    Redirect::to(&format!("/unit/{}/", app.unit))
}

async fn login_page(State(app): State<App>) -> Html<String> {
    Html(login_html(&app.unit, None))
}

fn login_html(unit: &str, error: Option<&str>) -> String {
    let err = error
        .map(|e| format!("<p class=\"error\" role=\"alert\">{}</p>", html_escape(e)))
        .unwrap_or_default();
    format!(
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\"><meta name=\"viewport\" \
         content=\"width=device-width, initial-scale=1\"><title>bws {unit}: log in</title>\
         <style>body{{font:20px system-ui;margin:2em}}input,button{{font:inherit;min-height:48px;\
         margin:.3em 0;width:20em;max-width:100%}}.error{{color:#b00}}</style></head><body>\
         <h1>bws unit {unit}</h1>{err}<form method=\"post\" action=\"/login\">\
         <label>Name<br><input name=\"name\" autocomplete=\"username\" required></label><br>\
         <label>Password<br><input name=\"password\" type=\"password\" \
         autocomplete=\"current-password\" required></label><br>\
         <button type=\"submit\">Log in</button></form></body></html>",
        unit = html_escape(unit)
    )
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

#[derive(serde::Deserialize)]
struct LoginForm {
    name: String,
    password: String,
}

async fn login(
    State(app): State<App>,
    ConnectInfo(from): ConnectInfo<SocketAddr>,
    headers: HeaderMap,
    Form(f): Form<LoginForm>,
) -> Response {
    if let Err(r) = check_origin(&app, &headers) {
        return r;
    }
    // The hash is slow on purpose: off the async workers.
    let app2 = app.clone();
    let result = tokio::task::spawn_blocking(move || {
        let mut s = app2.sessions.lock().map_err(|_| LoginRefused::Wrong)?;
        s.login(&app2.users, from.ip(), &f.name, &f.password, Instant::now())
    })
    .await
    .unwrap_or(Err(LoginRefused::Wrong));
    match result {
        Ok(token) => (
            StatusCode::SEE_OTHER,
            [
                (header::SET_COOKIE, auth::set_cookie(&token, app.secure)),
                (header::LOCATION, format!("/unit/{}/", app.unit)),
            ],
        )
            .into_response(),
        Err(LoginRefused::Wrong) => (
            StatusCode::UNAUTHORIZED,
            Html(login_html(&app.unit, Some("wrong name or password"))),
        )
            .into_response(),
        Err(LoginRefused::TooMany(wait)) => (
            StatusCode::TOO_MANY_REQUESTS,
            Html(login_html(
                &app.unit,
                Some(&format!(
                    "too many failed logins from this address: wait {} s",
                    wait.as_secs().max(1)
                )),
            )),
        )
            .into_response(),
    }
}

async fn logout(State(app): State<App>, headers: HeaderMap) -> Response {
    if let Err(r) = check_origin(&app, &headers) {
        return r;
    }
    let cookie = headers.get(header::COOKIE).and_then(|v| v.to_str().ok());
    if let (Some(t), Ok(mut s)) = (auth::cookie_token(cookie), app.sessions.lock()) {
        s.logout(&t);
    }
    Redirect::to("/login").into_response()
}

async fn page(State(app): State<App>, Path(unit): Path<String>, headers: HeaderMap) -> Response {
    if let Err(r) = unit_ok(&app, &unit) {
        return r;
    }
    match user(&app, &headers) {
        Ok(name) => Html(app.page.replace("{{USER}}", &html_escape(&name))).into_response(),
        Err(_) => Redirect::to("/login").into_response(),
    }
}

async fn units_page(State(app): State<App>, headers: HeaderMap) -> Response {
    match user(&app, &headers) {
        Ok(name) => Html(app.units_page.replace("{{USER}}", &html_escape(&name))).into_response(),
        Err(_) => Redirect::to("/login").into_response(),
    }
}

async fn units_json(State(app): State<App>, headers: HeaderMap) -> Response {
    if let Err(r) = user(&app, &headers) {
        return r;
    }
    axum::Json(app.units.json()).into_response()
}

async fn events(State(app): State<App>, Path(unit): Path<String>, headers: HeaderMap) -> Response {
    if let Err(r) = unit_ok(&app, &unit) {
        return r;
    }
    if let Err(r) = user(&app, &headers) {
        return r;
    }
    let live = app.live.clone();
    let stream = async_stream(live);
    Sse::new(stream)
        .keep_alive(KeepAlive::default())
        .into_response()
}

/// Every 50 ms: the newest status (with its age, so the page can tell a silent supervisor from
/// a slow network) when it changed or 100 ms passed, and the trace points since the last.
fn async_stream(
    live: Arc<Mutex<Live>>,
) -> impl futures_util::Stream<Item = Result<Event, std::convert::Infallible>> {
    futures_util::stream::unfold(
        (live, 0u64, None::<Instant>),
        |(live, after, sent)| async move {
            tokio::time::sleep(Duration::from_millis(50)).await;
            let (status, trace, newest) = {
                let g = live.lock().ok();
                let st = g.as_ref().and_then(|g| g.status.clone());
                let tr = g.as_ref().map(|g| g.trace_after(after)).unwrap_or_default();
                let newest = tr.last().map_or(after, |p| p.n);
                (st, tr, newest)
            };
            let status = status.filter(|(_, at)| sent.is_none_or(|s| *at > s));
            let data = serde_json::json!({
                "status": status.as_ref().map(|(st, _)| st),
                "status_age_ms": status.as_ref().map(|(_, at)| at.elapsed().as_millis() as u64),
                "trace": trace,
            });
            let next_sent = status.map(|(_, at)| at).or(sent);
            Some((
                Ok(Event::default().data(data.to_string())),
                (live, newest, next_sent),
            ))
        },
    )
}

async fn command(
    State(app): State<App>,
    Path(unit): Path<String>,
    headers: HeaderMap,
    body: axum::body::Bytes,
) -> Response {
    if let Err(r) = unit_ok(&app, &unit) {
        return r;
    }
    if let Err(r) = check_origin(&app, &headers) {
        return r;
    }
    let name = match user(&app, &headers) {
        Ok(n) => n,
        Err(r) => return r,
    };
    let cmd: Command = match serde_json::from_slice(&body) {
        Ok(c) => c,
        Err(e) => {
            return refuse(
                StatusCode::BAD_REQUEST,
                format!("not a command, nothing was sent: {e}"),
            )
        }
    };
    let client = {
        let mut g = match app.clients.lock() {
            Ok(g) => g,
            Err(_) => return refuse(StatusCode::INTERNAL_SERVER_ERROR, "client table poisoned"),
        };
        g.entry(name.clone())
            .or_insert_with(|| {
                Arc::new(Client::on_session(
                    app.session.clone(),
                    &app.unit,
                    &name,
                    Duration::from_secs(3),
                ))
            })
            .clone()
    };
    match client.send(cmd).await {
        Ok(reply) => (
            StatusCode::OK,
            [(header::CONTENT_TYPE, "application/json")],
            serde_json::to_string(&reply).unwrap_or_default(),
        )
            .into_response(),
        Err(e) => refuse(
            StatusCode::GATEWAY_TIMEOUT,
            format!("the supervisor did not answer: {e}"),
        ),
    }
}
