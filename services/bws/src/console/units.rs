//! The console's list of units (`/units`, and `/units.json` for the page): every unit the
//! console's Zenoh login may read, live from `bws/*/supervisor/status`, with the router's
//! stored last status of units already gone (as `bws fleet status`). With the fleet
//! description (`bws console --fleet FILE`) the list is the fleet's units in its order, never
//! seen ones included, each with a link to its own console (`[[unit]] console`). It is a
//! view: it sends nothing; each unit is commanded from its own console's page.

use crate::fleet::status::{fill_from_store, rows, AbortOnDrop, Seen};
use anyhow::Result;
use bws_messages::Status;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// The page, served from the binary.
pub const UNITS_PAGE: &str = include_str!("units.html");

/// What the console knows of the units.
pub struct UnitList {
    seen: Arc<Mutex<BTreeMap<String, Seen>>>,
    /// The units listed first, in this order (the fleet's, or this console's own unit).
    order: Vec<String>,
    /// Each unit's page: this console's own, or the fleet description's console address.
    links: BTreeMap<String, String>,
    _sub: zenoh::pubsub::Subscriber<()>,
    _fill: AbortOnDrop,
}

impl UnitList {
    /// Subscribes to every unit's status and asks the router's store for the last ones.
    pub async fn start(
        session: &zenoh::Session,
        own: &str,
        fleet: Option<&bws_config::fleet::Fleet>,
    ) -> Result<UnitList> {
        let seen: Arc<Mutex<BTreeMap<String, Seen>>> = Arc::default();
        let s2 = seen.clone();
        let sub = bws_bus::subscribe(
            session,
            bws_messages::keys::status("*"),
            move |m: Result<Status, _>| {
                if let (Ok(st), Ok(mut g)) = (m, s2.lock()) {
                    let unit = st.unit.clone();
                    g.entry(unit).or_default().last = Some((st, Instant::now()));
                }
            },
        )
        .await?;
        let mut order = vec![own.to_string()];
        let mut links = BTreeMap::from([(own.to_string(), format!("/unit/{own}/"))]);
        if let Some(f) = fleet {
            order = f.units.iter().map(|u| u.name.clone()).collect();
            if !order.iter().any(|u| u == own) {
                order.insert(0, own.to_string());
            }
            for u in &f.units {
                if u.name != own {
                    if let Some(c) = &u.console {
                        links.insert(u.name.clone(), format!("{c}/unit/{}/", u.name));
                    }
                }
            }
        }
        // Without a store (a router without it, or peer mode) the list is the live units.
        let fill = fill_from_store(session.clone(), seen.clone(), order.clone());
        Ok(UnitList {
            seen,
            order,
            links,
            _sub: sub,
            _fill: fill,
        })
    }

    /// The rows of the list (as `bws fleet status --json`), each with its `page` when known.
    pub fn json(&self) -> serde_json::Value {
        let mut r = match self.seen.lock() {
            Ok(g) => rows(&self.order, &g, Instant::now()),
            Err(_) => Vec::new(),
        };
        for row in &mut r {
            let unit = row["unit"].as_str().unwrap_or_default().to_string();
            row["page"] = self
                .links
                .get(&unit)
                .map_or(serde_json::Value::Null, |l| l.clone().into());
        }
        serde_json::json!({ "units": r })
    }
}
