//! Who may use the console: the therapists' logins (a users file of argon2 hashes), the
//! sessions a login opens (a random token in an HttpOnly, SameSite=Strict cookie), the limit on
//! failed logins per client address, and the same-origin check of every state-changing request.

use anyhow::{anyhow, bail, Context, Result};
use argon2::password_hash::rand_core::{OsRng, RngCore};
use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use argon2::Argon2;
use std::collections::{HashMap, VecDeque};
use std::net::IpAddr;
use std::path::Path;
use std::time::{Duration, Instant};

/// The session cookie's name.
pub const COOKIE: &str = "bws_session";

/// One therapist's login as written in the users file.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct RawUser {
    name: String,
    hash: String,
}

#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct RawUsers {
    #[serde(default)]
    user: Vec<RawUser>,
}

/// The therapists who may log in: name → argon2 PHC hash.
#[derive(Debug, Clone)]
pub struct Users {
    hashes: HashMap<String, String>,
}

impl Users {
    /// Reads and checks a users file: at least one user, names unique and made of letters,
    /// digits, `-`, `_` or `.`, every hash a valid PHC string.
    pub fn load(path: &Path) -> Result<Users> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the console's users file {}", path.display()))?;
        Users::parse(&text).with_context(|| format!("in {}", path.display()))
    }

    /// [`Users::load`] from text.
    pub fn parse(text: &str) -> Result<Users> {
        let raw: RawUsers = toml::from_str(text).map_err(|e| anyhow!("{e}"))?;
        if raw.user.is_empty() {
            bail!("no [[user]] entry: nobody could log in");
        }
        let mut hashes = HashMap::new();
        for (i, u) in raw.user.iter().enumerate() {
            let ok = !u.name.is_empty()
                && u.name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c));
            if !ok {
                bail!(
                    "user[{i}].name = {:?}: must be letters, digits, '-', '_' or '.'",
                    u.name
                );
            }
            PasswordHash::new(&u.hash).map_err(|e| {
                anyhow!(
                    "user[{i}].hash of {:?}: not a password hash ({e}); make one with `bws \
                     console hash-password`",
                    u.name
                )
            })?;
            if hashes.insert(u.name.clone(), u.hash.clone()).is_some() {
                bail!("user[{i}].name = {:?} appears twice", u.name);
            }
        }
        Ok(Users { hashes })
    }

    /// Whether `password` is `name`'s. Unknown names cost a hash too, so that timing does not
    /// tell which names exist.
    pub fn verify(&self, name: &str, password: &str) -> bool {
        const DECOY: &str =
            "$argon2id$v=19$m=19456,t=2,p=1$c29tZXNhbHRzb21lc2FsdA$t4iXH3RGvh5sxUNZwYzzX0z3sUFtJUTNzWFs9EAI1l0";
        let (hash, known) = match self.hashes.get(name) {
            Some(h) => (h.as_str(), true),
            None => (DECOY, false),
        };
        let ok = PasswordHash::new(hash)
            .map(|h| {
                Argon2::default()
                    .verify_password(password.as_bytes(), &h)
                    .is_ok()
            })
            .unwrap_or(false);
        ok && known
    }
}

/// An argon2id hash of `password` with a fresh salt, as a PHC string for the users file.
pub fn hash_password(password: &str) -> Result<String> {
    if password.chars().count() < 8 {
        bail!("a password must have at least 8 characters");
    }
    let salt = SaltString::generate(&mut OsRng);
    Argon2::default()
        .hash_password(password.as_bytes(), &salt)
        .map(|h| h.to_string())
        .map_err(|e| anyhow!("hashing: {e}"))
}

/// A fresh session token: 32 random bytes, hex.
fn token() -> String {
    let mut b = [0u8; 32];
    OsRng.fill_bytes(&mut b);
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Open logins and failed attempts.
#[derive(Debug)]
pub struct Sessions {
    lifetime: Duration,
    attempts_per_minute: usize,
    open: HashMap<String, (String, Instant)>,
    failures: HashMap<IpAddr, VecDeque<Instant>>,
}

/// Why a login was refused.
#[derive(Debug, Clone, PartialEq)]
pub enum LoginRefused {
    /// Wrong name or password.
    Wrong,
    /// Too many failures from this address: wait this long.
    TooMany(Duration),
}

impl Sessions {
    /// Logins lasting `lifetime` without use; `attempts_per_minute` failures per address.
    pub fn new(lifetime: Duration, attempts_per_minute: u32) -> Sessions {
        Sessions {
            lifetime,
            attempts_per_minute: attempts_per_minute.max(1) as usize,
            open: HashMap::new(),
            failures: HashMap::new(),
        }
    }

    /// Checks a login from `from` at `now`; on success opens a session and returns its token.
    pub fn login(
        &mut self,
        users: &Users,
        from: IpAddr,
        name: &str,
        password: &str,
        now: Instant,
    ) -> Result<String, LoginRefused> {
        let minute = Duration::from_secs(60);
        let f = self.failures.entry(from).or_default();
        while f.front().is_some_and(|t| now.duration_since(*t) >= minute) {
            f.pop_front();
        }
        if f.len() >= self.attempts_per_minute {
            let oldest = *f.front().unwrap_or(&now);
            return Err(LoginRefused::TooMany(
                minute.saturating_sub(now.duration_since(oldest)),
            ));
        }
        if !users.verify(name, password) {
            f.push_back(now);
            return Err(LoginRefused::Wrong);
        }
        let t = token();
        self.open.insert(t.clone(), (name.to_string(), now));
        Ok(t)
    }

    /// The user of session `token` at `now`, if it is open (its use extends it).
    pub fn user(&mut self, token: &str, now: Instant) -> Option<String> {
        let lifetime = self.lifetime;
        self.open
            .retain(|_, (_, t)| now.duration_since(*t) < lifetime);
        self.open.get_mut(token).map(|(u, t)| {
            *t = now;
            u.clone()
        })
    }

    /// Ends session `token`.
    pub fn logout(&mut self, token: &str) {
        self.open.remove(token);
    }
}

/// The session token in a `Cookie` header, if any.
pub fn cookie_token(header: Option<&str>) -> Option<String> {
    header?.split(';').find_map(|kv| {
        let (k, v) = kv.trim().split_once('=')?;
        (k == COOKIE && !v.is_empty()).then(|| v.to_string())
    })
}

/// The `Set-Cookie` value of session `token` (HttpOnly, SameSite=Strict; Secure over TLS).
pub fn set_cookie(token: &str, secure: bool) -> String {
    format!(
        "{COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/{}",
        if secure { "; Secure" } else { "" }
    )
}

/// A state-changing request must come from the console's own page: its `Origin` is the
/// scheme and `Host` it was served from. A missing origin is refused too (browsers send it
/// with every POST).
pub fn same_origin(origin: Option<&str>, host: Option<&str>, secure: bool) -> bool {
    match (origin, host) {
        (Some(o), Some(h)) => {
            let scheme = if secure { "https" } else { "http" };
            o == format!("{scheme}://{h}")
        }
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn users() -> Users {
        let h = hash_password("correct horse").expect("hash");
        Users::parse(&format!("[[user]]\nname = \"t1\"\nhash = \"{h}\"\n")).expect("users")
    }

    #[test]
    fn a_login_opens_a_session_a_wrong_one_does_not_and_guessing_waits() {
        let u = users();
        let mut s = Sessions::new(Duration::from_secs(60), 3);
        let ip: IpAddr = "127.0.0.1".parse().expect("ip");
        let t0 = Instant::now();
        let tok = s.login(&u, ip, "t1", "correct horse", t0).expect("login");
        assert_eq!(s.user(&tok, t0).as_deref(), Some("t1"));
        for _ in 0..3 {
            assert_eq!(s.login(&u, ip, "t1", "wrong", t0), Err(LoginRefused::Wrong));
        }
        assert!(matches!(
            s.login(&u, ip, "t1", "correct horse", t0),
            Err(LoginRefused::TooMany(_))
        ));
        // A minute later the address may try again.
        let later = t0 + Duration::from_secs(61);
        assert!(s.login(&u, ip, "t1", "correct horse", later).is_ok());
        // An unknown user is refused like a wrong password.
        assert_eq!(
            s.login(
                &u,
                "10.0.0.2".parse().expect("ip"),
                "nobody",
                "correct horse",
                later
            ),
            Err(LoginRefused::Wrong)
        );
        // Unused for the lifetime: closed.
        assert_eq!(s.user(&tok, later + Duration::from_secs(120)), None);
        let tok = s
            .login(&u, ip, "t1", "correct horse", later)
            .expect("again");
        s.logout(&tok);
        assert_eq!(s.user(&tok, later), None);
    }

    #[test]
    fn the_users_file_is_checked_by_name() {
        let e = Users::parse("").expect_err("empty");
        assert!(e.to_string().contains("nobody"), "{e}");
        let e = Users::parse("[[user]]\nname = \"t1\"\nhash = \"secret\"\n").expect_err("plain");
        assert!(format!("{e:#}").contains("hash-password"), "{e:#}");
        let h = hash_password("correct horse").expect("hash");
        let two = format!(
            "[[user]]\nname = \"a\"\nhash = \"{h}\"\n[[user]]\nname = \"a\"\nhash = \"{h}\"\n"
        );
        assert!(Users::parse(&two)
            .expect_err("twice")
            .to_string()
            .contains("twice"));
        assert!(hash_password("short").is_err());
    }

    #[test]
    fn cookies_and_origins() {
        assert_eq!(
            cookie_token(Some("a=1; bws_session=abc; b=2")).as_deref(),
            Some("abc")
        );
        assert_eq!(cookie_token(Some("a=1")), None);
        let c = set_cookie("abc", false);
        assert!(c.contains("HttpOnly") && c.contains("SameSite=Strict") && !c.contains("Secure"));
        assert!(same_origin(
            Some("http://127.0.0.1:8480"),
            Some("127.0.0.1:8480"),
            false
        ));
        assert!(!same_origin(
            Some("http://evil.example"),
            Some("127.0.0.1:8480"),
            false
        ));
        assert!(!same_origin(None, Some("127.0.0.1:8480"), false));
    }
}
