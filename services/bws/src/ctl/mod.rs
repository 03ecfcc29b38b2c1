//! `bws ctl`: the therapist's command-line client. Each action sends one command to the
//! supervisor and prints its reply; a rejection exits 1 with the reason, an unreachable
//! supervisor exits 3 after the timeout (never hangs). `watch` prints force and state live;
//! `identify` runs an identification experiment and records its samples for `bws identify`.

pub mod identify;

use crate::client::{self, Client, ClientError};
use anyhow::{anyhow, Result};
use bws_messages::command::{Command, ProfileShape};
use bws_messages::{keys, CommandReply, SampleBatch, Status};
use clap::{Args, Subcommand};

use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Exit code of a rejected command.
pub const EXIT_REJECTED: i32 = 1;
/// Exit code when no supervisor answered.
pub const EXIT_UNREACHABLE: i32 = 3;

/// `bws ctl` arguments.
#[derive(Debug, Clone, Args)]
pub struct CtlArgs {
    #[command(flatten)]
    pub common: bws_bus::CommonArgs,
    /// Name recorded in the supervisor's audit log for this client.
    #[arg(long, default_value = "bws-ctl", global = true)]
    pub client: String,
    /// Give up after this many seconds without an answer.
    #[arg(long, default_value_t = 3.0, global = true)]
    pub timeout_s: f64,
    /// Print the supervisor's reply as JSON (one line) instead of text.
    #[arg(long, global = true)]
    pub json: bool,
    #[command(subcommand)]
    pub action: Action,
}

/// What to do.
#[derive(Debug, Clone, Subcommand)]
pub enum Action {
    /// Start a session: pretension, then ramp to the support target.
    Start,
    /// End the session: ramp down to the pretension.
    Stop,
    /// Emergency stop: the motor stops, the winch holds the cable.
    Estop,
    /// Clear a fault or emergency stop (resumes from the held force).
    Reset,
    /// Print the supervisor's status.
    Status,
    /// Set the support target: `250N` or `30%` of body weight.
    Set {
        /// `250N`, `250` or `30%`.
        value: String,
    },
    /// Set the setpoint rate: `50N/s`.
    Ramp {
        /// `50N/s` or `50`.
        rate: String,
    },
    /// Set the patient's body mass (between sessions): `75kg`.
    Patient {
        /// `75kg` or `75`.
        mass: String,
    },
    /// Set the fall limit: how far below the standing height the harness may go before the
    /// loop holds it (`7cm`, `0.07m` or `0.07`; with a support above the pretension).
    FallLimit {
        /// `7cm`, `0.07m` or `0.07` (m).
        limit: String,
    },
    /// Let the patient sit down: the fall limit off (falls are still caught) until
    /// `fall-limit` or the next session.
    AllowSit,
    /// Run a sine on the setpoint around the target (while supporting).
    Sine {
        /// Amplitude, `20N`.
        amplitude: String,
        /// Frequency, Hz.
        #[arg(long, default_value_t = 0.5)]
        hz: f64,
        /// Duration, s.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
    },
    /// Run a linear chirp on the setpoint around the target (while supporting).
    Chirp {
        /// Amplitude, `2N`.
        amplitude: String,
        /// Start frequency, Hz.
        #[arg(long, default_value_t = 0.0)]
        from_hz: f64,
        /// End frequency, Hz.
        #[arg(long, default_value_t = 2.0)]
        to_hz: f64,
        /// Duration, s.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
    },
    /// Identification experiment: a multisine on the setpoint (while supporting, around the
    /// target; or idle, around the pretension the loop holds after a session), the closed
    /// loop and its monitors running; its samples are written to `--out` (t_s,r_n,y_n,u_v) for
    /// `bws identify`. Ctrl-C stops it (stop_profile) and keeps what was recorded.
    Identify {
        /// Peak of the excitation, `3N` (at most supervisor.max_excitation_n).
        #[arg(long, default_value = "3N")]
        amplitude: String,
        /// Lowest line and line spacing, Hz (the multisine repeats every 1/from_hz s).
        #[arg(long, default_value_t = 0.1)]
        from_hz: f64,
        /// Highest line, Hz (above the motor's poles: the paper's are at 4.6 Hz).
        #[arg(long, default_value_t = 8.0)]
        to_hz: f64,
        /// Duration, s (at least one period, 1/from_hz; 1 s fade in and out).
        #[arg(long, default_value_t = 40.0)]
        seconds: f64,
        /// The CSV file to write.
        #[arg(long)]
        out: std::path::PathBuf,
    },
    /// Stop a running sine, chirp or identification excitation (the setpoint glides back).
    StopProfile,
    /// After a fall: lower the caught patient to the floor at `--rate` (m/s, `5cm/s` or 0.05).
    Lower {
        /// Lowering speed: `5cm/s`, `0.05m/s` or `0.05` (m/s).
        #[arg(long, default_value = "5cm/s")]
        rate: String,
    },
    /// After a fall, the patient standing again: back to the support target.
    Resume,
    /// Print force and state live until Ctrl-C (or for --seconds).
    Watch {
        /// Stop after this many seconds.
        #[arg(long)]
        seconds: Option<f64>,
        /// Lines per second.
        #[arg(long, default_value_t = 5.0)]
        hz: f64,
    },
}

/// The command of an action (None for `watch`).
pub fn command_of(action: &Action) -> Result<Option<Command>, String> {
    Ok(Some(match action {
        Action::Start => Command::Start {},
        Action::Stop => Command::Stop {},
        Action::Estop => Command::Estop {},
        Action::Reset => Command::Reset {},
        Action::Status => Command::Status {},
        Action::StopProfile => Command::StopProfile {},
        Action::Resume => Command::Resume {},
        Action::AllowSit => Command::AllowSit {},
        Action::Lower { rate } => Command::Lower {
            rate_m_per_s: parse_speed(rate)?,
        },
        Action::Set { value } => client::support_command(client::parse_support(value)?),
        Action::Ramp { rate } => Command::SetRamp {
            rate_n_per_s: client::parse_rate(rate)?,
        },
        Action::Patient { mass } => Command::SetPatient {
            mass_kg: client::parse_mass(mass)?,
        },
        Action::FallLimit { limit } => Command::SetFallLimit {
            limit_m: parse_length(limit)?,
        },
        Action::Sine {
            amplitude,
            hz,
            seconds,
        } => Command::StartProfile {
            shape: ProfileShape::Sine,
            amplitude_n: client::parse_force(amplitude)?,
            duration_s: *seconds,
            taper_s: None,
            frequency_hz: Some(*hz),
            f0_hz: None,
            f1_hz: None,
        },
        Action::Chirp {
            amplitude,
            from_hz,
            to_hz,
            seconds,
        } => band(ProfileShape::Chirp, amplitude, *from_hz, *to_hz, *seconds)?,
        Action::Identify {
            amplitude,
            from_hz,
            to_hz,
            seconds,
            ..
        } => band(
            ProfileShape::Multisine,
            amplitude,
            *from_hz,
            *to_hz,
            *seconds,
        )?,
        Action::Watch { .. } => return Ok(None),
    }))
}

/// A profile over a band of frequencies (a chirp or a multisine), with the default taper.
fn band(
    shape: ProfileShape,
    amplitude: &str,
    from_hz: f64,
    to_hz: f64,
    seconds: f64,
) -> Result<Command, String> {
    Ok(Command::StartProfile {
        shape,
        amplitude_n: client::parse_force(amplitude)?,
        duration_s: seconds,
        taper_s: None,
        frequency_hz: None,
        f0_hz: Some(from_hz),
        f1_hz: Some(to_hz),
    })
}

/// Prints a reply; returns the exit code (0 accepted, 1 rejected).
pub fn print_reply(r: &CommandReply, as_json: bool) -> i32 {
    if as_json {
        println!("{}", serde_json::to_string(r).unwrap_or_default());
    } else if r.accepted {
        println!("accepted: {}", r.message);
        println!("  {}", client::status_line(&r.status));
    } else {
        eprintln!(
            "rejected ({}): {}",
            r.reason.map_or("unknown", |x| x.as_str()),
            r.message
        );
        eprintln!("  {}", client::status_line(&r.status));
    }
    if r.accepted {
        0
    } else {
        EXIT_REJECTED
    }
}

/// Runs `bws ctl`; returns the process exit code.
pub async fn run(mut cfg: bws_config::Config, a: &CtlArgs) -> Result<i32> {
    let z = a.common.apply_client(&mut cfg)?;
    if !(a.timeout_s > 0.0 && a.timeout_s.is_finite()) {
        return Err(anyhow!("--timeout-s {}: must be > 0", a.timeout_s));
    }
    let cmd = command_of(&a.action).map_err(|e| anyhow!(e))?;
    let timeout = Duration::from_secs_f64(a.timeout_s);
    let client = Client::connect(&z, &cfg.loop_.unit, &a.client, timeout).await?;
    let code = match (cmd, &a.action) {
        (Some(cmd), Action::Identify { out, seconds, .. }) => {
            identify::run(&client, cmd, out, *seconds, a.json).await?
        }
        (Some(cmd), _) => match client.send(cmd).await {
            Ok(r) => print_reply(&r, a.json),
            Err(e @ ClientError::Unreachable { .. }) => {
                eprintln!("error: {e}");
                EXIT_UNREACHABLE
            }
            Err(e) => return Err(e.into()),
        },
        (None, Action::Watch { seconds, hz }) => watch(&client, *seconds, *hz, timeout).await?,
        (None, _) => 0,
    };
    let _ = client.session().close().await;
    Ok(code)
}

/// The latest status and sample.
#[derive(Default)]
struct Latest {
    status: Option<Status>,
    sample: Option<bws_messages::Sample>,
    dropped: u64,
}

async fn watch(client: &Client, seconds: Option<f64>, hz: f64, timeout: Duration) -> Result<i32> {
    if !(hz > 0.0 && hz <= 100.0) {
        return Err(anyhow!("--hz {hz}: must be in (0, 100]"));
    }
    let latest = Arc::new(Mutex::new(Latest::default()));
    let _st = client
        .subscribe(
            keys::status(client.unit()),
            latest.clone(),
            |st: Status, g: &mut Latest| g.status = Some(st),
        )
        .await?;
    let _sm = client
        .subscribe(
            keys::samples(client.unit()),
            latest.clone(),
            |b: SampleBatch, g: &mut Latest| {
                g.dropped = b.dropped_total;
                if let Some(last) = b.samples.last() {
                    g.sample = Some(*last);
                }
            },
        )
        .await?;
    let start = tokio::time::Instant::now();
    let mut every = tokio::time::interval(Duration::from_secs_f64(1.0 / hz));
    let mut printed = 0u64;
    // Made once: a `ctrl_c()` made anew each turn misses a signal between two turns.
    let mut int = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
    loop {
        tokio::select! {
            _ = int.recv() => break,
            _ = every.tick() => {}
        }
        let elapsed = start.elapsed().as_secs_f64();
        if seconds.is_some_and(|s| elapsed >= s) {
            break;
        }
        // The first line waits (up to half a second) for both the status (10 Hz) and a
        // sample, so that it is not a line without the session's state; after that whatever
        // is there is printed (a supervisor that is down still leaves the loop's samples).
        let (line, seen) = {
            let g = latest.lock().map_err(|_| anyhow!("poisoned"))?;
            let both = g.status.is_some() && g.sample.is_some();
            let any = g.status.is_some() || g.sample.is_some();
            let waited = start.elapsed() > Duration::from_millis(500);
            (watch_line(&g), both || (any && (waited || printed > 0)))
        };
        if !seen {
            if start.elapsed() > timeout {
                eprintln!(
                    "error: no status or samples from unit {} within {:.1} s: are the services \
                     running and reachable?",
                    client.unit(),
                    timeout.as_secs_f64()
                );
                return Ok(EXIT_UNREACHABLE);
            }
            continue;
        }
        println!("{line}");
        printed += 1;
    }
    Ok(if printed > 0 { 0 } else { EXIT_UNREACHABLE })
}

/// A positive number with one of `units` (suffix, scale to SI), the first matching; a bare
/// number is SI. `Err` is `what` and the text, then `expected`.
fn parse_scaled(s: &str, units: &[(&str, f64)], what: &str, expected: &str) -> Result<f64, String> {
    let t = s.trim();
    let (num, scale) = units
        .iter()
        .find_map(|(u, k)| t.strip_suffix(u).map(|n| (n, *k)))
        .unwrap_or((t, 1.0));
    match num.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v * scale),
        _ => Err(format!("{what} {s:?}: {expected}")),
    }
}

/// Parses a lowering speed: `5cm/s`, `0.05m/s` or a bare number of m/s.
pub fn parse_speed(s: &str) -> Result<f64, String> {
    parse_scaled(
        s,
        &[("cm/s", 0.01), ("m/s", 1.0)],
        "rate",
        "expected a positive speed such as 5cm/s, 0.05m/s or 0.05",
    )
}

/// A length: `7cm`, `0.07m` or `0.07` (m), positive.
pub fn parse_length(s: &str) -> Result<f64, String> {
    parse_scaled(
        s,
        &[("cm", 0.01), ("m", 1.0)],
        "length",
        "expected a positive length such as 7cm, 0.07m or 0.07",
    )
}

fn watch_line(g: &Latest) -> String {
    let mut s = String::new();
    if let Some(x) = &g.sample {
        let fl = bws_messages::flags::names(x.flags);
        s.push_str(&format!(
            "t {:8.2} s  force {:7.1} N  reference {:7.1} N  error {:+6.2} N  command {:+6.2} V \
              loop {:?}  flags {}",
            x.t_s,
            x.force_n,
            x.reference_n,
            x.error_n,
            x.command_v,
            x.state,
            if fl.is_empty() {
                "-".to_string()
            } else {
                fl.join(",")
            }
        ));
        if let Some(z) = x.harness_est_m {
            s.push_str(&format!("  harness {:+6.1} cm", z * 100.0));
        }
        if g.dropped > 0 {
            s.push_str(&format!("  dropped {}", g.dropped));
        }
    }
    if let Some(st) = &g.status {
        if !s.is_empty() {
            s.push_str("  |  ");
        }
        s.push_str(&client::status_line(st));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn actions_make_the_documented_commands() {
        let wire =
            |a: &Action| command_of(a).map(|c| c.map(|c| serde_json::to_value(c).expect("json")));
        let set = |v: &str| wire(&Action::Set { value: v.into() });
        assert_eq!(
            set("250N"),
            Ok(Some(json!({"command": "set_support", "force_n": 250.0})))
        );
        assert_eq!(
            set("30%"),
            Ok(Some(json!({"command": "set_support", "percent_bw": 30.0})))
        );
        assert!(set("30 kg").is_err());
        assert_eq!(
            wire(&Action::Ramp {
                rate: "50N/s".into()
            }),
            Ok(Some(json!({"command": "set_ramp", "rate_n_per_s": 50.0})))
        );
        assert_eq!(
            wire(&Action::Chirp {
                amplitude: "2N".into(),
                from_hz: 0.0,
                to_hz: 2.0,
                seconds: 10.0
            }),
            Ok(Some(json!({"command": "start_profile", "shape": "chirp",
                "amplitude_n": 2.0, "f0_hz": 0.0, "f1_hz": 2.0, "duration_s": 10.0})))
        );
        assert_eq!(
            wire(&Action::Identify {
                amplitude: "3N".into(),
                from_hz: 0.1,
                to_hz: 8.0,
                seconds: 40.0,
                out: "run.csv".into(),
            }),
            Ok(Some(
                json!({"command": "start_profile", "shape": "multisine",
                "amplitude_n": 3.0, "f0_hz": 0.1, "f1_hz": 8.0, "duration_s": 40.0})
            ))
        );
        assert_eq!(
            wire(&Action::Watch {
                seconds: None,
                hz: 5.0
            }),
            Ok(None)
        );
    }
}
