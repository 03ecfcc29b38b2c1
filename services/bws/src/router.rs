//! `bws router`: a Zenoh router for deployments across machines (client mode). The services
//! and clients connect to it instead of to each other; with `[zenoh.security]` on it is also
//! where security is enforced: mutual TLS with the deployment's CA, user/password logins per
//! role, and the access-control rules of `zenoh.security.acl_file`. zenohd 1.10 with the same
//! settings (docs/deployment.md: "Deploying across machines") does the same job.
//!
//! It also keeps the last status of every unit (`bws/*/supervisor/status`): Zenoh's storage
//! manager runs in it as a static plugin with the in-memory volume, so a station that joins
//! late, or asks after a unit died, gets each unit's last status with the router's timestamp
//! (`bws fleet status`). A store in the router, not a cache in each publisher (zenoh-ext's
//! advanced publisher), because the unit whose last words matter most is the one that is gone.

use anyhow::{anyhow, bail, Result};
use bws_bus::Topology;
use clap::Args;

/// `bws router` options.
#[derive(Debug, Clone, Args)]
pub struct RouterArgs {
    /// Endpoint to listen on (repeatable; default zenoh.router_listen, else zenoh.routers).
    #[arg(long)]
    pub listen: Vec<String>,
    #[command(flatten)]
    pub log: bws_service::LogArgs,
}

/// Runs the router until SIGINT/SIGTERM.
pub async fn run(cfg: bws_config::Config, a: &RouterArgs) -> Result<i32> {
    bws_service::init_logging(&a.log)?;
    let listen = if a.listen.is_empty() {
        cfg.zenoh.router_endpoints()
    } else {
        a.listen.clone()
    };
    if listen.is_empty() {
        bail!(
            "no endpoint to listen on: set zenoh.routers or zenoh.router_listen, or pass --listen"
        );
    }
    for ep in &listen {
        bws_config::service::check_endpoint("--listen", ep)?;
    }
    let sec = &cfg.zenoh.security;
    let zc = bws_bus::router_config(&cfg.zenoh, &listen)?;
    let runtime = start_runtime(zc)
        .await
        .map_err(|e| anyhow!("cannot start the router on {}: {e}", listen.join(", ")))?;
    let acl = sec.acl_file.as_ref().map(|p| p.display().to_string());
    // Signal handlers first: a SIGTERM right after the ready line must still stop cleanly.
    let mut signals = bws_service::Signals::install()?;
    bws_service::announce(&bws_messages::ServiceLine::new(
        bws_messages::Lifecycle::Ready,
        "router",
        None,
        serde_json::json!({"listen": listen, "connect": cfg.zenoh.router_connect, "tls": sec.tls, "auth": sec.auth, "acl": acl}),
    ));
    tracing::info!(
        "bws router: listening on {}{} · TLS {} · logins {} · access control {}",
        listen.join(", "),
        if cfg.zenoh.router_connect.is_empty() {
            String::new()
        } else {
            format!(" · dialling {}", cfg.zenoh.router_connect.join(", "))
        },
        if sec.tls { "mutual" } else { "off" },
        if sec.auth { "required" } else { "off" },
        acl.as_deref().unwrap_or("off")
    );
    let sig = signals.recv().await;
    tracing::info!("bws router: {sig}, closing");
    runtime.close().await.map_err(|e| anyhow!("{e}"))?;
    bws_service::announce(&bws_messages::ServiceLine::new(
        bws_messages::Lifecycle::Stopped,
        "router",
        None,
        serde_json::json!({"listen": listen}),
    ));
    Ok(0)
}

/// The router's runtime with the storage manager declared as a static plugin (zenohd's own
/// way): no plugin is loaded from disk. The storages come from the configuration's
/// `plugins/storage_manager` ([`bws_bus::router_config`]).
async fn start_runtime(zc: zenoh::Config) -> zenoh::Result<zenoh::internal::runtime::Runtime> {
    use zenoh::internal::plugins::PluginsManager;
    let mut plugins = PluginsManager::static_plugins_only();
    plugins.declare_static_plugin::<zenoh_plugin_storage_manager::StoragesPlugin, &str>(
        "storage_manager",
        true,
    );
    for p in plugins.declared_plugins_iter_mut() {
        p.load()?;
    }
    let mut runtime = zenoh::internal::runtime::RuntimeBuilder::new(zc)
        .plugins_manager(plugins)
        .build()
        .await?;
    runtime.start().await?;
    Ok(runtime)
}
