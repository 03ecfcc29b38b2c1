//! A clinic's fleet (`config/fleet.toml`): its units and where each runs, which therapists may
//! command which units, which stations watch all of them; and the router's access rules and
//! logins generated from it ([`Fleet::acl`], [`Fleet::identities`]).
//!
//! Zenoh 1.10's access control is static and scoped per key expression per subject, so the
//! fleet's rules are the shipped per-role rules (`config/zenoh/acl.json5`, the template)
//! written out once per unit: a unit's services log in as `<role>@<unit>` (with
//! `zenoh.security.unit_logins`) and get their role's rules on `bws/<unit>/...` only; a
//! therapist gets the therapist's rules on the units listed for them; a station gets the
//! read-only rules on every unit, and so does every unit's console (its list of the fleet's
//! units), which commands its own unit only.

use crate::ConfigError;
use serde::Deserialize;
use serde_json::{json, Value};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// `config/fleet.toml` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawFleet {
    pub fleet: RawFleetHead,
    #[serde(default)]
    pub unit: Vec<RawUnit>,
    #[serde(default)]
    pub therapist: Vec<RawTherapist>,
    #[serde(default)]
    pub station: Vec<RawStation>,
}

/// `[fleet]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawFleetHead {
    pub config: String,
}

/// `[[unit]]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawUnit {
    pub name: String,
    #[serde(default = "localhost")]
    pub host: String,
    #[serde(default)]
    pub console: Option<String>,
}

fn localhost() -> String {
    "localhost".into()
}

/// `[[therapist]]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawTherapist {
    pub name: String,
    pub units: Vec<String>,
}

/// `[[station]]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawStation {
    pub name: String,
}

/// One unit of the fleet.
#[derive(Debug, Clone, PartialEq)]
pub struct FleetUnit {
    /// Its name (`loop.unit` of its services, a Zenoh key chunk).
    pub name: String,
    /// The host its loop, supervisor and viewer run on.
    pub host: String,
    /// Where its console is (`http(s)://host:port`), for the consoles' unit list.
    pub console: Option<String>,
}

/// A therapist and the units they may command.
#[derive(Debug, Clone, PartialEq)]
pub struct FleetTherapist {
    /// Their Zenoh login.
    pub name: String,
    /// The units they may command.
    pub units: Vec<String>,
}

/// A validated fleet.
#[derive(Debug, Clone, PartialEq)]
pub struct Fleet {
    /// The configuration every unit's services run with (their `--unit` set per unit).
    pub config: PathBuf,
    /// The units.
    pub units: Vec<FleetUnit>,
    /// The therapists.
    pub therapists: Vec<FleetTherapist>,
    /// The stations (read-only, every unit).
    pub stations: Vec<String>,
}

/// The per-unit service roles of the template's subjects.
pub const UNIT_ROLES: [&str; 5] = ["control-loop", "supervisor", "viewer", "io-node", "console"];

/// The login of `role`'s process of `unit`.
pub fn unit_user(role: &str, unit: &str) -> String {
    format!("{role}@{unit}")
}

fn err(key: String, value: &str, message: String) -> ConfigError {
    crate::invalid(&key, value, &message)
}

/// A name usable as a Zenoh key chunk and a login (letters, digits, '-', '_').
fn check_name(key: String, name: &str) -> Result<(), ConfigError> {
    if name.is_empty()
        || !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(err(
            key,
            name,
            "must be non-empty ASCII letters, digits, '-' or '_'".into(),
        ));
    }
    Ok(())
}

/// Parses and validates a fleet description; `origin` names it in errors, `folder` is where
/// its relative `fleet.config` is taken from.
pub fn parse_fleet(text: &str, origin: &str, folder: &Path) -> Result<Fleet, ConfigError> {
    let raw: RawFleet = toml::from_str(text).map_err(|e| ConfigError::Parse {
        origin: origin.to_string(),
        message: e.to_string(),
    })?;
    if raw.fleet.config.is_empty() {
        return Err(err(
            "fleet.config".into(),
            "",
            "must name the configuration the units run with".into(),
        ));
    }
    if raw.unit.is_empty() {
        return Err(err(
            "unit".into(),
            "",
            "a fleet needs at least one [[unit]]".into(),
        ));
    }
    let mut seen: BTreeMap<String, String> = BTreeMap::new();
    let mut claim = |what: String, name: &str| -> Result<(), ConfigError> {
        if UNIT_ROLES.contains(&name) || name == "router" || name == "therapist" {
            return Err(err(
                format!("{what}.name"),
                name,
                "is the name of a role; choose another".into(),
            ));
        }
        match seen.insert(name.to_string(), what.clone()) {
            Some(before) => Err(err(
                format!("{what}.name"),
                name,
                format!("is already the name of {before}"),
            )),
            None => Ok(()),
        }
    };
    let mut units = Vec::new();
    for (i, u) in raw.unit.iter().enumerate() {
        let what = format!("unit[{i}]");
        check_name(format!("{what}.name"), &u.name)?;
        claim(what.clone(), &u.name)?;
        if u.host.is_empty() {
            return Err(err(format!("{what}.host"), "", "must name a host".into()));
        }
        if let Some(c) = &u.console {
            let rest = c
                .strip_prefix("https://")
                .or_else(|| c.strip_prefix("http://"))
                .unwrap_or("");
            if rest.is_empty() || rest.contains(|ch: char| ch.is_whitespace() || ch == '"') {
                return Err(err(
                    format!("{what}.console"),
                    c,
                    "must be the console's address, http://host:port or https://host:port".into(),
                ));
            }
        }
        units.push(FleetUnit {
            name: u.name.clone(),
            host: u.host.clone(),
            console: u
                .console
                .as_ref()
                .map(|c| c.trim_end_matches('/').to_string()),
        });
    }
    let known: BTreeSet<&str> = units.iter().map(|u| u.name.as_str()).collect();
    let mut therapists = Vec::new();
    for (i, t) in raw.therapist.iter().enumerate() {
        let what = format!("therapist[{i}]");
        check_name(format!("{what}.name"), &t.name)?;
        claim(what.clone(), &t.name)?;
        if t.units.is_empty() {
            return Err(err(
                format!("{what}.units"),
                "[]",
                format!(
                    "therapist {} may command no unit: list at least one",
                    t.name
                ),
            ));
        }
        for u in &t.units {
            if !known.contains(u.as_str()) {
                return Err(err(
                    format!("{what}.units"),
                    u,
                    format!(
                        "therapist {} is granted unit {u}, which is not in the fleet's [[unit]]s",
                        t.name
                    ),
                ));
            }
        }
        therapists.push(FleetTherapist {
            name: t.name.clone(),
            units: t.units.clone(),
        });
    }
    let mut stations = Vec::new();
    for (i, s) in raw.station.iter().enumerate() {
        let what = format!("station[{i}]");
        check_name(format!("{what}.name"), &s.name)?;
        claim(what, &s.name)?;
        stations.push(s.name.clone());
    }
    for u in &units {
        if !therapists.iter().any(|t| t.units.contains(&u.name)) {
            return Err(err(
                "therapist".into(),
                &u.name,
                format!(
                    "no therapist may command unit {}: list it in a [[therapist]]'s units",
                    u.name
                ),
            ));
        }
    }
    let config = PathBuf::from(&raw.fleet.config);
    let config = if config.is_absolute() {
        config
    } else {
        folder.join(config)
    };
    Ok(Fleet {
        config,
        units,
        therapists,
        stations,
    })
}

/// Reads and validates a fleet description file.
pub fn load_fleet(path: &Path) -> Result<Fleet, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    let folder = path.parent().unwrap_or(Path::new("."));
    parse_fleet(&text, &path.display().to_string(), folder)
}

/// The template's rules that only read (the station's): subscribe to every unit's telemetry,
/// status and events, and ask the router's store for each unit's last status.
const READ_RULES: [&str; 4] = ["read", "read-data", "read-last", "read-last-replies"];

impl Fleet {
    /// Every login of the fleet: the router, each unit's services (`<role>@<unit>`), the
    /// therapists and the stations (what `make-certs.sh --names` makes certificates and
    /// passwords for).
    pub fn identities(&self) -> Vec<String> {
        let mut v = vec!["router".to_string()];
        for u in &self.units {
            v.extend(UNIT_ROLES.iter().map(|r| unit_user(r, &u.name)));
        }
        v.extend(self.therapists.iter().map(|t| t.name.clone()));
        v.extend(self.stations.iter().cloned());
        v
    }

    /// The router's `access_control` for the fleet, from the shipped per-role `template`
    /// (config/zenoh/acl.json5 as JSON): each rule on `bws/*/...` is written once per unit
    /// that needs it, on `bws/<unit>/...`, with the id `<rule>@<unit>`. Errors name what in the
    /// template does not fit (a subject that is not a role) or a unit the result would leave
    /// uncommandable.
    pub fn acl(&self, template: &Value) -> Result<Value, ConfigError> {
        let tmpl_err = |m: String| err("acl template".into(), "", m);
        let rules: BTreeMap<String, Value> = template["rules"]
            .as_array()
            .ok_or_else(|| tmpl_err("has no rules".into()))?
            .iter()
            .map(|r| (r["id"].as_str().unwrap_or_default().to_string(), r.clone()))
            .collect();
        // role subject id -> its rule ids
        let mut by_role: BTreeMap<String, Vec<String>> = BTreeMap::new();
        let subjects: BTreeMap<String, String> = template["subjects"]
            .as_array()
            .ok_or_else(|| tmpl_err("has no subjects".into()))?
            .iter()
            .map(|s| {
                (
                    s["id"].as_str().unwrap_or_default().to_string(),
                    s["usernames"][0]
                        .as_str()
                        .or(s["cert_common_names"][0].as_str())
                        .unwrap_or_default()
                        .to_string(),
                )
            })
            .collect();
        for p in template["policies"]
            .as_array()
            .ok_or_else(|| tmpl_err("has no policies".into()))?
        {
            for s in p["subjects"].as_array().into_iter().flatten() {
                let role = subjects
                    .get(s.as_str().unwrap_or_default())
                    .cloned()
                    .ok_or_else(|| tmpl_err(format!("a policy names subject {s}, not listed")))?;
                for r in p["rules"].as_array().into_iter().flatten() {
                    let id = r.as_str().unwrap_or_default().to_string();
                    if !rules.contains_key(&id) {
                        return Err(tmpl_err(format!("a policy names rule {id}, not defined")));
                    }
                    by_role.entry(role.clone()).or_default().push(id);
                }
            }
        }
        for role in by_role.keys() {
            if role != "therapist" && role != "router" && !UNIT_ROLES.contains(&role.as_str()) {
                return Err(tmpl_err(format!(
                    "subject {role} is not a unit role ({}), the therapist nor the router",
                    UNIT_ROLES.join(", ")
                )));
            }
        }
        let mut out_rules: BTreeMap<String, Value> = BTreeMap::new();
        let mut out_subjects: Vec<Value> = Vec::new();
        let mut out_policies: Vec<Value> = Vec::new();
        let mut on_unit = |id: &str, unit: &str| -> String {
            let name = format!("{id}@{unit}");
            out_rules.entry(name.clone()).or_insert_with(|| {
                let mut r = rules[id].clone();
                r["id"] = json!(name);
                let keys: Vec<Value> = r["key_exprs"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .map(|k| {
                        json!(k.as_str().unwrap_or_default().replacen(
                            "bws/*/",
                            &format!("bws/{unit}/"),
                            1
                        ))
                    })
                    .collect();
                r["key_exprs"] = json!(keys);
                r
            });
            name
        };
        for u in &self.units {
            for role in UNIT_ROLES {
                let Some(ids) = by_role.get(role) else {
                    continue;
                };
                let user = unit_user(role, &u.name);
                let rs: Vec<String> = ids.iter().map(|id| on_unit(id, &u.name)).collect();
                out_subjects.push(json!({"id": user, "usernames": [user]}));
                out_policies.push(json!({"rules": rs, "subjects": [user]}));
            }
        }
        let therapist_rules = by_role.get("therapist").cloned().unwrap_or_default();
        for t in &self.therapists {
            let mut rs = Vec::new();
            for u in &t.units {
                rs.extend(therapist_rules.iter().map(|id| on_unit(id, u)));
            }
            out_subjects.push(json!({"id": t.name, "usernames": [t.name]}));
            out_policies.push(json!({"rules": rs, "subjects": [t.name]}));
        }
        // The stations' read rules: for the stations, and for every unit's console (its list
        // of the fleet's units; it still commands only its own unit).
        let consoles: Vec<String> = if by_role.contains_key("console") {
            self.units
                .iter()
                .map(|u| unit_user("console", &u.name))
                .collect()
        } else {
            Vec::new()
        };
        if !self.stations.is_empty() || !consoles.is_empty() {
            for id in READ_RULES {
                if !rules.contains_key(id) {
                    return Err(tmpl_err(format!("the stations' rule {id} is not defined")));
                }
                out_rules.insert(format!("{id}@stations"), {
                    let mut r = rules[id].clone();
                    r["id"] = json!(format!("{id}@stations"));
                    r
                });
            }
            for s in &self.stations {
                out_subjects.push(json!({"id": s, "usernames": [s]}));
            }
            let watchers: Vec<&String> = self.stations.iter().chain(&consoles).collect();
            out_policies.push(json!({
                "rules": READ_RULES.iter().map(|id| format!("{id}@stations")).collect::<Vec<_>>(),
                "subjects": watchers,
            }));
        }
        // The routers' link (router-to-router) carries every unit: its rules as they are.
        if let Some(ids) = by_role.get("router") {
            for id in ids {
                out_rules.insert(id.clone(), rules[id].clone());
            }
            out_subjects.push(json!({"id": "router", "cert_common_names": ["router"]}));
            out_policies.push(json!({"rules": ids, "subjects": ["router"]}));
        }
        let acl = json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": out_rules.into_values().collect::<Vec<_>>(),
            "subjects": out_subjects,
            "policies": out_policies,
        });
        self.check_commandable(&acl)?;
        Ok(acl)
    }

    /// Every unit's supervisor answers commands and some therapist may send them, in `acl`.
    fn check_commandable(&self, acl: &Value) -> Result<(), ConfigError> {
        let grants = |subject: &str, rule: &str| {
            acl["policies"].as_array().into_iter().flatten().any(|p| {
                p["subjects"]
                    .as_array()
                    .is_some_and(|s| s.iter().any(|x| x == subject))
                    && p["rules"]
                        .as_array()
                        .is_some_and(|r| r.iter().any(|x| x == rule))
            })
        };
        for u in &self.units {
            let answers = grants(
                &unit_user("supervisor", &u.name),
                &format!("supervisor-commands@{}", u.name),
            );
            let asked = self
                .therapists
                .iter()
                .any(|t| grants(&t.name, &format!("therapist-commands@{}", u.name)));
            if !(answers && asked) {
                return Err(err(
                    format!("unit {}", u.name),
                    &u.name,
                    "the generated rules would leave it uncommandable (the template lacks \
                     supervisor-commands or therapist-commands)"
                        .into(),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEMPLATE: &str = include_str!("../../../config/zenoh/acl.json5");

    fn template() -> Value {
        json5::from_str(TEMPLATE).expect("the shipped acl.json5")
    }

    fn fleet(text: &str) -> Result<Fleet, ConfigError> {
        parse_fleet(text, "test", Path::new("/etc/bws"))
    }

    const TWO: &str = r#"
[fleet]
config = "secure.toml"
[[unit]]
name = "u1"
[[unit]]
name = "u2"
host = "10.0.0.12"
[[therapist]]
name = "anna"
units = ["u1"]
[[therapist]]
name = "ben"
units = ["u2", "u1"]
[[station]]
name = "desk"
"#;

    #[test]
    fn a_fleet_parses_with_its_paths_and_identities() {
        let f = fleet(TWO).expect("fleet");
        assert_eq!(f.config, PathBuf::from("/etc/bws/secure.toml"));
        assert_eq!(f.units[1].host, "10.0.0.12");
        assert_eq!(f.units[0].host, "localhost");
        let ids = f.identities();
        assert!(ids.contains(&"supervisor@u2".to_string()) && ids.contains(&"desk".to_string()));
        assert_eq!(ids.len(), 1 + 2 * UNIT_ROLES.len() + 2 + 1);
    }

    #[test]
    fn mistakes_are_errors_naming_the_entry() {
        let cases = [
            (
                TWO.replace(
                    "units = [\"u1\"]\n[[therapist]]",
                    "units = [\"u9\"]\n[[therapist]]",
                ),
                "therapist[0].units",
                "u9",
            ),
            (
                TWO.replace("units = [\"u2\", \"u1\"]", "units = [\"u1\"]"),
                "therapist",
                "u2",
            ),
            (
                TWO.replace("name = \"ben\"", "name = \"anna\""),
                "therapist[1].name",
                "anna",
            ),
            (
                TWO.replace("name = \"desk\"", "name = \"u1\""),
                "station[0].name",
                "u1",
            ),
            (
                TWO.replace("name = \"u2\"", "name = \"u/2\""),
                "unit[1].name",
                "u/2",
            ),
            (
                TWO.replace("host = \"10.0.0.12\"", "console = \"10.0.0.12:8480\""),
                "unit[1].console",
                "10.0.0.12:8480",
            ),
            (
                TWO.replace("name = \"desk\"", "name = \"supervisor\""),
                "station[0].name",
                "role",
            ),
            (
                TWO.replace(
                    "units = [\"u1\"]\n[[therapist]]",
                    "units = []\n[[therapist]]",
                ),
                "therapist[0].units",
                "no unit",
            ),
        ];
        for (text, key, word) in cases {
            let e = fleet(&text).expect_err(key).to_string();
            assert!(e.starts_with(key) && e.contains(word), "{key}: {e}");
        }
        let e = fleet("[fleet]\nconfig = \"x.toml\"\n")
            .expect_err("no unit")
            .to_string();
        assert!(e.starts_with("unit"), "{e}");
        let e = fleet("[fleet]\nconfig = \"x\"\nbogus = 1\n")
            .expect_err("unknown")
            .to_string();
        assert!(e.contains("bogus"), "{e}");
    }

    /// The rules a subject is granted, by id.
    fn granted(acl: &Value, subject: &str) -> Vec<Value> {
        let ids: Vec<&Value> = acl["policies"]
            .as_array()
            .expect("p")
            .iter()
            .filter(|p| {
                p["subjects"]
                    .as_array()
                    .expect("s")
                    .iter()
                    .any(|s| s == subject)
            })
            .flat_map(|p| p["rules"].as_array().expect("r").iter())
            .collect();
        acl["rules"]
            .as_array()
            .expect("rules")
            .iter()
            .filter(|r| ids.contains(&&r["id"]))
            .cloned()
            .collect()
    }

    fn keys(rules: &[Value], message: &str, flow: &str) -> BTreeSet<String> {
        rules
            .iter()
            .filter(|r| {
                r["messages"]
                    .as_array()
                    .expect("m")
                    .iter()
                    .any(|m| m == message)
                    && r["flows"].as_array().expect("f").iter().any(|f| f == flow)
            })
            .flat_map(|r| r["key_exprs"].as_array().expect("k").iter())
            .map(|k| k.as_str().expect("k").to_string())
            .collect()
    }

    #[test]
    fn each_login_is_granted_its_own_units_only() {
        let f = fleet(TWO).expect("fleet");
        let acl = f.acl(&template()).expect("acl");
        // anna queries u1's commands (and u1's last status, from the router's store) only;
        // ben u1's and u2's.
        let anna = keys(&granted(&acl, "anna"), "query", "ingress");
        assert_eq!(
            anna,
            BTreeSet::from([
                "bws/u1/supervisor/command".to_string(),
                "bws/u1/supervisor/status".to_string()
            ])
        );
        let ben = keys(&granted(&acl, "ben"), "query", "ingress");
        assert_eq!(ben.len(), 4, "{ben:?}");
        // The routers' link: by the router's certificate, every unit both ways.
        let router = acl["subjects"]
            .as_array()
            .expect("s")
            .iter()
            .find(|s| s["id"] == "router")
            .expect("the router subject");
        assert_eq!(router["cert_common_names"], json!(["router"]));
        assert!(keys(&granted(&acl, "router"), "put", "egress").contains("bws/**"));
        // u1's supervisor publishes u1's setpoint, never u2's, and answers only u1's commands.
        let sup = granted(&acl, "supervisor@u1");
        let puts = keys(&sup, "put", "ingress");
        assert!(
            puts.contains("bws/u1/loop/setpoint") && puts.iter().all(|k| k.starts_with("bws/u1/")),
            "{puts:?}"
        );
        let q = keys(&sup, "declare_queryable", "ingress");
        assert_eq!(q, BTreeSet::from(["bws/u1/supervisor/command".to_string()]));
        // The station reads every unit and sends nothing.
        let desk = granted(&acl, "desk");
        assert!(keys(&desk, "put", "ingress").is_empty());
        // Its one query is for the units' last status (the router's store), never a command.
        assert_eq!(
            keys(&desk, "query", "ingress"),
            BTreeSet::from(["bws/*/supervisor/status".to_string()])
        );
        assert!(keys(&desk, "declare_subscriber", "ingress").contains("bws/*/supervisor/status"));
        // A unit's console lists every unit (the stations' read rules) but commands its own.
        let con = granted(&acl, "console@u1");
        assert!(keys(&con, "declare_subscriber", "ingress").contains("bws/*/supervisor/status"));
        assert_eq!(
            keys(&con, "query", "ingress"),
            BTreeSet::from([
                "bws/*/supervisor/status".to_string(),
                "bws/u1/supervisor/status".to_string(),
                "bws/u1/supervisor/command".to_string()
            ])
        );
        // Nothing of the template's wildcard is left for a unit login or a therapist.
        for r in acl["rules"].as_array().expect("r") {
            let id = r["id"].as_str().expect("id");
            if !id.ends_with("@stations") && id != "router-link" {
                assert!(
                    r["key_exprs"]
                        .as_array()
                        .expect("k")
                        .iter()
                        .all(|k| !k.as_str().expect("k").contains('*')),
                    "{r}"
                );
            }
        }
        // And the same JSON read back by json5 (what the router loads).
        let text = serde_json::to_string_pretty(&acl).expect("json");
        let back: Value = json5::from_str(&text).expect("json5");
        assert_eq!(back, acl);
    }

    #[test]
    fn a_template_without_the_command_rules_is_refused_naming_the_unit() {
        let f = fleet(TWO).expect("fleet");
        let mut t = template();
        for p in t["policies"].as_array_mut().expect("p") {
            if let Some(r) = p["rules"].as_array_mut() {
                r.retain(|x| x != "supervisor-commands");
            }
        }
        let e = f.acl(&t).expect_err("uncommandable").to_string();
        assert!(
            e.starts_with("unit u1") && e.contains("uncommandable"),
            "{e}"
        );
    }
}
