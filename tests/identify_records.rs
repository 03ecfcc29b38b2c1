//! `bws identify --csv` on records bws did not make: closed-loop runs of the textbook SEA model
//! written by independent Python (`tests/python/closed_loop_record.py`, standard library
//! only): a PRBS on the command under P control, reference steps under PID, a chirp under the
//! 2-DOF controller; two motors that are not the configured one (the issue's 52000/(s²+31s+610)
//! and 85000/(s²+52s+1250): gains -18 % and +2 %, pole magnitudes -15 % and +22 %), with
//! sensor noise. Goal: the DC gain and the pole magnitudes within 2 %, and standard deviations
//! that hold the truth within 3 sigma in at least 95 % of seeds.

use bws_system_tests::{bws, python, TempDir};

/// A motor `b0/(s² + a1 s + a0)`.
#[derive(Clone, Copy, Debug)]
struct Motor {
    b0: f64,
    a1: f64,
    a0: f64,
}

const ISSUE: Motor = Motor {
    b0: 52000.0,
    a1: 31.0,
    a0: 610.0,
};
const FAST: Motor = Motor {
    b0: 85000.0,
    a1: 52.0,
    a0: 1250.0,
};

/// Writes the record of `kind` for `m` (seconds, seed) into `dir`; its path.
fn record(dir: &TempDir, kind: &str, m: Motor, secs: f64, seed: u64) -> String {
    let out = dir.0.join(format!("{kind}-{}-{seed}.csv", m.b0));
    let twodof = dir.0.join("twodof.json");
    if kind == "chirp" && !twodof.exists() {
        let r = bws(&["design", "--json"]);
        assert_eq!(r.code, Some(0), "{}", r.stderr);
        std::fs::write(&twodof, r.stdout).expect("write");
    }
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/python/closed_loop_record.py");
    let st = std::process::Command::new(python())
        .args([
            script,
            "--kind",
            kind,
            "--b0",
            &m.b0.to_string(),
            "--a1",
            &m.a1.to_string(),
            "--a0",
            &m.a0.to_string(),
            "--seconds",
            &secs.to_string(),
            "--seed",
            &seed.to_string(),
            "--twodof",
            &twodof.display().to_string(),
            "--out",
            &out.display().to_string(),
        ])
        .status()
        .expect("python");
    assert!(st.success(), "the record generator failed");
    out.display().to_string()
}

/// `bws identify --csv FILE --json [extra]`: the parsed answer, or the error text.
fn identify(csv: &str, extra: &[&str]) -> Result<serde_json::Value, String> {
    let mut args = vec!["identify", "--csv", csv, "--json"];
    args.extend_from_slice(extra);
    let r = bws(&args);
    if r.code == Some(0) {
        Ok(serde_json::from_str(&r.stdout).expect("json"))
    } else {
        Err(r.stderr)
    }
}

/// Relative errors of the DC gain and the pole magnitudes, and how many sigma each is off.
fn errors(j: &serde_json::Value, m: Motor) -> Vec<(f64, f64)> {
    let dc = j["dc_gain"].as_f64().expect("dc");
    let dc_sd = j["dc_gain_std"].as_f64().expect("sd");
    let truth_dc = m.b0 / m.a0;
    let mut out = vec![(
        (dc - truth_dc).abs() / truth_dc,
        (dc - truth_dc).abs() / dc_sd,
    )];
    // The truth's poles: both of magnitude sqrt(a0) when complex, else the two real roots.
    let disc = m.a1 * m.a1 - 4.0 * m.a0;
    let mut truth: Vec<f64> = if disc < 0.0 {
        vec![m.a0.sqrt(); 2]
    } else {
        vec![(m.a1 - disc.sqrt()) / 2.0, (m.a1 + disc.sqrt()) / 2.0]
    };
    truth.sort_by(f64::total_cmp);
    let mut got: Vec<(f64, f64)> = j["poles"]
        .as_array()
        .expect("poles")
        .iter()
        .map(|p| {
            (
                p["magnitude"].as_f64().expect("m"),
                p["magnitude_std"].as_f64().expect("s"),
            )
        })
        .collect();
    got.sort_by(|a, b| a.0.total_cmp(&b.0));
    for ((g, s), t) in got.iter().zip(&truth) {
        out.push(((g - t).abs() / t, (g - t).abs() / s));
    }
    out
}

#[test]
fn records_made_outside_bws_are_identified_within_2_percent() {
    let dir = TempDir::new("identrec");
    for (kind, m, seed) in [
        ("prbs", ISSUE, 1),
        ("prbs", FAST, 2),
        ("steps", ISSUE, 3),
        ("steps", FAST, 4),
        ("chirp", ISSUE, 5),
        ("chirp", FAST, 6),
    ] {
        let csv = record(&dir, kind, m, 30.0, seed);
        let j = identify(&csv, &[]).unwrap_or_else(|e| panic!("{kind} {m:?}: refused: {e}"));
        let e = errors(&j, m);
        eprintln!(
            "IDENTIFY {kind} {m:?}: dc gain off {:.3} %, poles off {:.3} % / {:.3} %, fit {:.1} %, \
             from the {} start, {} iterations",
            100.0 * e[0].0,
            100.0 * e[1].0,
            100.0 * e[2].0,
            j["fit_percent"].as_f64().unwrap_or(0.0),
            j["method"]["start"],
            j["method"]["iterations"]
        );
        for (rel, _) in &e {
            assert!(*rel < 0.02, "{kind} {m:?}: {e:?}\n{j}");
        }
        assert_eq!(j["method"]["delay_samples"], 0, "{kind} {m:?}");
    }
}

#[test]
fn the_issues_record_is_refused_by_the_refined_iv_and_identified_by_output_error() {
    // The record of the issue: the refined IV needs the controller that ran (it assumes the
    // configured 2-DOF; this record was made under P control) and fails; output error does not
    // need it.
    let dir = TempDir::new("identiss");
    let csv = record(&dir, "prbs", ISSUE, 30.0, 42);
    let riv = identify(&csv, &["--method", "riv"]);
    let riv_ok = riv
        .as_ref()
        .map(|j| errors(j, ISSUE).iter().all(|(rel, _)| *rel < 0.02))
        .unwrap_or(false);
    assert!(!riv_ok, "the refined IV got this record right: {riv:?}");
    eprintln!("IDENTIFY refined IV on the issue's record: {riv:?}");
    let j = identify(&csv, &[]).expect("output error");
    let coeffs = (
        j["motor_num"][0].as_f64().expect("b0"),
        j["motor_den"][1].as_f64().expect("a1"),
        j["motor_den"][2].as_f64().expect("a0"),
    );
    eprintln!("IDENTIFY output error on the issue's record: {coeffs:?}");
    for (got, want) in [(coeffs.0, 52000.0), (coeffs.1, 31.0), (coeffs.2, 610.0)] {
        assert!((got - want).abs() / want < 0.005, "{coeffs:?}");
    }
}

#[test]
fn the_standard_deviations_hold_the_truth_in_95_percent_of_seeds() {
    let dir = TempDir::new("identsd");
    let (mut inside, mut total, mut worst) = (0, 0, 0.0f64);
    for seed in 0..20 {
        let m = if seed % 2 == 0 { ISSUE } else { FAST };
        let csv = record(&dir, "prbs", m, 10.0, 100 + seed);
        let j = identify(&csv, &[]).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        for (_, sigmas) in errors(&j, m) {
            total += 1;
            inside += usize::from(sigmas < 3.0);
            worst = worst.max(sigmas);
        }
        let _ = std::fs::remove_file(&csv);
    }
    eprintln!("IDENTIFY 3-sigma coverage: {inside} of {total} (worst {worst:.2} sigma)");
    assert!(
        inside as f64 >= 0.95 * total as f64,
        "{inside} of {total} inside 3 sigma"
    );
}

#[test]
fn a_record_too_short_is_refused_naming_its_length() {
    // (Amplitude and bandwidth refusals: `bws_control::ident::oe`'s unit tests; in closed loop
    // the sensor noise through the controller excites every frequency a little.)
    let dir = TempDir::new("identshort");
    let csv = record(&dir, "prbs", ISSUE, 0.6, 7);
    let e = identify(&csv, &[]).expect_err("refused");
    assert!(e.contains("length") && e.contains("600 samples"), "{e}");
}
