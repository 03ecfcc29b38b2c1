//! Tests of the `bws` command line: each runs the real binary and checks its output.

use bws_system_tests::{bws, TempDir};
use serde_json::Value;

fn desc(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

/// Product of two polynomials in descending coefficients (independent of the library).
fn mul(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut c = vec![0.0; a.len() + b.len() - 1];
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            c[i + j] += x * y;
        }
    }
    c
}

fn add(a: &[f64], b: &[f64]) -> Vec<f64> {
    let n = a.len().max(b.len());
    let get = |v: &[f64], i: usize| {
        if i + v.len() >= n {
            v[i + v.len() - n]
        } else {
            0.0
        }
    };
    (0..n).map(|i| get(a, i) + get(b, i)).collect()
}

#[test]
fn design_json_satisfies_the_identities() {
    for args in [
        vec!["design", "--json"],
        vec![
            "design",
            "--json",
            "--rho",
            "0.091",
            "--lambda",
            "0.53",
            "--kappa",
            "0.1715",
            "--discretization",
            "zoh",
        ],
    ] {
        let r = bws(&args);
        assert_eq!(r.code, Some(0), "{}", r.stderr);
        let j = r.json();
        let a = desc(&j["plant"]["den"]);
        let b = desc(&j["plant"]["num"]);
        let lhs = add(&mul(&a, &desc(&j["p"])), &mul(&b, &desc(&j["q"])));
        let rhs = mul(&desc(&j["d_rho"]), &desc(&j["d_lambda_kappa"]));
        let scale = rhs.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
        let lhs = &lhs[lhs.len() - rhs.len()..];
        for (x, y) in lhs.iter().zip(&rhs) {
            assert!((x - y).abs() <= 1e-9 * scale, "{x} vs {y}");
        }
        // p(0) = 0: type 1
        assert_eq!(*desc(&j["p"]).last().expect("p"), 0.0);
        for pole in j["closed_loop_poles"].as_array().expect("poles") {
            assert!(pole[0].as_f64().expect("re") < 0.0);
        }
        for pole in j["discrete"]["closed_loop_poles"]
            .as_array()
            .expect("poles")
        {
            let (re, im) = (pole[0].as_f64().expect("re"), pole[1].as_f64().expect("im"));
            assert!(re * re + im * im < 1.0);
        }
        for key in [
            "gain_margin_db",
            "phase_margin_deg",
            "crossover_rad_s",
            "peak_sensitivity",
        ] {
            assert!(j["margins"].get(key).is_some(), "margins.{key} missing");
        }
        assert!(j["margins"]["peak_sensitivity"].as_f64().expect("ms") >= 1.0);
    }
}

#[test]
fn design_text_names_every_polynomial() {
    let r = bws(&["design"]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    for word in [
        "d_rho",
        "d_lambda_kappa",
        "p ",
        "q ",
        "C1",
        "C2",
        "closed-loop poles",
        "margins",
        "discrete",
    ] {
        assert!(r.stdout.contains(word), "missing {word}:\n{}", r.stdout);
    }
}

#[test]
fn bad_input_is_a_clear_error() {
    for (args, needle) in [
        (vec!["design", "--rho", "-1"], "rho"),
        (vec!["design", "--kappa", "0"], "kappa"),
        (vec!["design", "--lambda", "nan"], "lambda"),
        (vec!["design", "--dt", "0.5"], "sample time"),
        (vec!["design", "--dt", "0"], "dt_s"),
        (vec!["simulate", "--kp", "-3", "--controller", "pid"], "kp"),
        (
            vec!["simulate", "--dt", "0.05", "--controller", "pid"],
            "sample time",
        ),
        (
            vec![
                "simulate",
                "--discretization",
                "continuous",
                "--u-max",
                "10",
            ],
            "saturation",
        ),
        (
            vec!["tune", "--target-time-to-90", "1e-9"],
            "faster than any rho",
        ),
        (
            vec![
                "tune",
                "--target-time-to-90",
                "0.05",
                "--target-overshoot-pct",
                "0",
            ],
            "overshoots",
        ),
        (
            vec!["tune", "--target-time-to-90", "-1"],
            "target_time_to_90_s",
        ),
    ] {
        let r = bws(&args);
        assert_ne!(r.code, Some(0), "{args:?} should fail");
        assert!(
            r.stderr.contains(needle),
            "{args:?}: stderr lacks {needle:?}: {}",
            r.stderr
        );
        assert!(
            !r.stderr.contains("panicked"),
            "{args:?} panicked: {}",
            r.stderr
        );
    }
}

#[test]
fn config_errors_name_the_key() {
    let dir = TempDir::new("cfg");
    let text = bws_config_default().replace("rho = 10.0", "rho = -2.0");
    let path = dir.0.join("bad.toml");
    std::fs::write(&path, text).expect("write");
    let r = bws(&["--config", path.to_str().expect("utf8"), "design"]);
    assert_ne!(r.code, Some(0));
    assert!(r.stderr.contains("controller.twodof.rho"), "{}", r.stderr);
    let r = bws(&["--config", "/nonexistent/bws.toml", "design"]);
    assert!(r.stderr.contains("/nonexistent/bws.toml"), "{}", r.stderr);
}

fn bws_config_default() -> String {
    std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/default.toml"
    ))
    .expect("config/default.toml")
}

#[test]
fn simulate_step_json_csv_and_plot() {
    let dir = TempDir::new("sim");
    let csv = dir.0.join("trace.csv");
    let png = dir.0.join("trace.png");
    let r = bws(&[
        "simulate",
        "--json",
        "--csv",
        csv.to_str().expect("p"),
        "--plot",
        png.to_str().expect("p"),
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let j = r.json();
    for key in [
        "rise_time_10_90_s",
        "time_to_90_s",
        "settling_time_2pct_s",
        "overshoot_n",
        "overshoot_pct",
        "steady_state_n",
        "steady_state_error_n",
        "rms_error_n",
        "rms_u_v",
        "energy_u_v2s",
        "max_abs_u_v",
    ] {
        assert!(j.get(key).is_some(), "missing {key}");
    }
    assert!((j["steady_state_n"].as_f64().expect("ss") - 10.0).abs() < 1e-3);
    assert_eq!(j["samples"], 5001);
    let rows = std::fs::read_to_string(&csv).expect("csv");
    assert_eq!(rows.lines().count(), 5002);
    assert!(rows.starts_with("t_s,r_n,y_n,u_v"));
    let bytes = std::fs::read(&png).expect("png");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    assert!(
        bytes.len() > 20_000,
        "plot too small to hold curves: {} bytes",
        bytes.len()
    );
}

#[test]
fn continuous_and_discrete_agree() {
    let get = |mode: &str, dt: &str| {
        let r = bws(&[
            "simulate",
            "--json",
            "--discretization",
            mode,
            "--dt",
            dt,
            "--duration",
            "1",
        ]);
        assert_eq!(r.code, Some(0), "{}", r.stderr);
        r.json()
    };
    let c = get("continuous", "0.0001");
    let d = get("tustin", "0.0001");
    let tc = c["time_to_90_s"].as_f64().expect("t90");
    let td = d["time_to_90_s"].as_f64().expect("t90");
    assert!((tc - td).abs() < 1e-3, "{tc} vs {td}");
    assert!(
        (c["overshoot_pct"].as_f64().expect("os") - d["overshoot_pct"].as_f64().expect("os")).abs()
            < 0.2
    );
}

#[test]
fn saturation_limits_the_command() {
    let r = bws(&[
        "simulate", "--json", "--rho", "0.091", "--lambda", "0.53", "--kappa", "0.1715", "--u-max",
        "10",
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let j = r.json();
    assert!(j["max_abs_u_v"].as_f64().expect("u") <= 10.0);
    assert!(j["saturated_samples"].as_u64().expect("n") > 0);
    assert!(
        j["settling_time_2pct_s"].as_f64().is_some(),
        "saturated loop must settle: {j}"
    );
    assert!(j["steady_state_error_n"].as_f64().expect("e").abs() < 0.01);
}

#[test]
fn scenarios_run() {
    for s in ["sine", "chirp", "noise", "constant"] {
        let r = bws(&[
            "simulate",
            "--json",
            "--scenario",
            s,
            "--controller",
            "pid",
            "--duration",
            "2",
            "--offset",
            "20",
        ]);
        assert_eq!(r.code, Some(0), "{s}: {}", r.stderr);
        let j = r.json();
        assert!(j["rms_error_n"].as_f64().expect("rms").is_finite());
        if s == "noise" {
            assert!(j["overshoot_n"].as_f64().is_some());
        }
    }
}

#[test]
fn reproduce_compares_every_table_figure() {
    let dir = TempDir::new("repro");
    let r = bws(&["reproduce", "--json", "--plots", dir.0.to_str().expect("p")]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let j = r.json();
    assert_eq!(j["table2_compared"], 24);
    assert_eq!(j["simulation1"].as_array().expect("groups").len(), 2);
    for g in j["simulation1"].as_array().expect("groups") {
        assert_eq!(g["rows"].as_array().expect("rows").len(), 6);
        // steady state is exactly reachable: both controllers have integral action on a type-1 plant
        assert!((g["twodof"]["steady_state_n"].as_f64().expect("ss") - 10.0).abs() < 1e-3);
    }
    for name in [
        "sim1_group_A.png",
        "sim1_group_B.png",
        "sim2_noise.png",
        "sim3_chirp.png",
        "exp_sine.png",
        "exp_chirp.png",
    ] {
        assert!(dir.0.join(name).exists(), "{name} missing");
    }
    let text = bws(&["reproduce"]);
    // The steady state is the model's own (unit tracking gain: it matches); the printed
    // Table I weights do not give Table II's transient (the copy error the report explains).
    let line = |name: &str| {
        text.stdout
            .lines()
            .find(|l| l.starts_with(name))
            .unwrap_or_else(|| panic!("no {name} row:\n{}", text.stdout))
            .to_string()
    };
    assert!(line("steady-state force (N)").contains("matches"));
    assert!(line("rise time 10-90 % (s)").contains("DIFFERS"));
    assert!(text
        .stdout
        .contains("Table I's 2-DOF parameters repeat Table II"));
}

#[test]
fn tune_meets_its_targets() {
    let r = bws(&[
        "tune",
        "--json",
        "--target-time-to-90",
        "0.1",
        "--max-u",
        "10",
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let j = r.json();
    assert!(j["continuous"]["time_to_90_s"].as_f64().expect("t90") <= 0.1);
    assert!(j["continuous"]["max_abs_u_v"].as_f64().expect("u") <= 10.0 + 1e-9);
    // the sampled check agrees with the exact response
    let ts = j["sampled"]["time_to_90_s"].as_f64().expect("t90");
    assert!((ts - 0.1).abs() < 0.005, "{ts}");
}

#[test]
fn help_for_every_subcommand() {
    for sub in ["design", "simulate", "reproduce", "tune"] {
        let r = bws(&[sub, "--help"]);
        assert_eq!(r.code, Some(0));
        assert!(r.stdout.contains("--json"), "{sub} --help lacks --json");
    }
    // The console's help says how to start it: a hash, a users file, the URL.
    let r = bws(&["console", "--help"]);
    assert_eq!(r.code, Some(0));
    for want in [
        "--hash-password",
        "--users",
        "--http",
        "[[user]]",
        "http://127.0.0.1:8480/",
    ] {
        assert!(
            r.stdout.contains(want),
            "console --help lacks {want}:\n{}",
            r.stdout
        );
    }
}

#[test]
fn identify_recovers_a_non_default_motor_and_writes_a_configuration_design_takes() {
    // A unit whose motor is not the paper's (gain, damping, natural frequency), a recorded
    // closed-loop chirp with sensor noise (`bws simulate --csv`), identified from the record.
    let dir = TempDir::new("ident");
    let unit = dir.0.join("unit.toml");
    std::fs::write(
        &unit,
        bws_config_default()
            .replace("motor_num = [69788.0]", "motor_num = [52000.0]")
            .replace(
                "motor_den = [1.0, 39.2, 840.0]",
                "motor_den = [1.0, 55.0, 1300.0]",
            ),
    )
    .expect("unit config");
    let (unit_s, csv, out) = (
        unit.to_str().expect("p").to_string(),
        dir.0.join("run.csv"),
        dir.0.join("identified.toml"),
    );
    let r = bws(&[
        "--config",
        &unit_s,
        "simulate",
        "--scenario",
        "chirp",
        "--offset",
        "100",
        "--amplitude",
        "15",
        "--f0",
        "0.2",
        "--f1",
        "15",
        "--sweep",
        "20",
        "--duration",
        "20",
        "--sigma-n",
        "0.1",
        "--csv",
        csv.to_str().expect("p"),
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let png = dir.0.join("identified.png");
    let r = bws(&[
        "--config",
        &unit_s,
        "identify",
        "--csv",
        csv.to_str().expect("p"),
        "--json",
        "--write-config",
        out.to_str().expect("p"),
        "--plot",
        png.to_str().expect("p"),
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let j = r.json();
    let rel = |a: f64, b: f64| ((a - b) / b).abs();
    let gain = j["dc_gain"].as_f64().expect("gain");
    assert!(rel(gain, 40.0) < 0.03, "DC gain {gain} vs 40");
    // both poles at |p| = sqrt(1300)
    for p in j["poles"].as_array().expect("poles") {
        let m = p["magnitude"].as_f64().expect("m");
        assert!(rel(m, 1300f64.sqrt()) < 0.03, "pole magnitude {m}");
    }
    assert!(j["fit_percent"].as_f64().expect("fit") > 90.0, "{j}");
    let bytes = std::fs::read(&png).expect("png");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    assert!(
        bytes.len() > 20_000,
        "plot too small: {} bytes",
        bytes.len()
    );
    // The written configuration loads, and the design for it has the true model's margins.
    let margins = |cfg: &str| {
        let d = bws(&["--config", cfg, "design", "--json"]);
        assert_eq!(d.code, Some(0), "{}", d.stderr);
        d.json()["discrete"]["margins"].clone()
    };
    let (truth, found) = (margins(&unit_s), margins(out.to_str().expect("p")));
    for key in ["gain_margin_db", "phase_margin_deg", "peak_sensitivity"] {
        let (a, b) = (
            found[key].as_f64().expect("found"),
            truth[key].as_f64().expect("truth"),
        );
        assert!(rel(a, b) < 0.10, "{key}: {a} vs {b} for the true model");
    }
    // Bad records are refused with what is wrong.
    let bad = dir.0.join("bad.csv");
    std::fs::write(&bad, "t_s,r_n,y_n\n0,1,2\n").expect("bad");
    let r = bws(&["identify", "--csv", bad.to_str().expect("p")]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("no column \"u_v\""), "{}", r.stderr);
}

#[test]
fn the_shipped_fleets_access_rules_are_what_bws_fleet_acl_makes() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let fleet = format!("{root}/config/fleet.toml");
    let r = bws(&["fleet", "--fleet", &fleet, "acl"]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let committed = std::fs::read_to_string(format!("{root}/config/zenoh/fleet-acl.json5"))
        .expect("config/zenoh/fleet-acl.json5");
    assert!(
        r.stdout == committed,
        "config/zenoh/fleet-acl.json5 is stale: run `bws fleet acl --out config/zenoh/fleet-acl.json5`"
    );
    // A description with a mistake is refused, naming the entry.
    let dir = TempDir::new("fleetbad");
    let bad = dir.0.join("fleet.toml");
    let text = std::fs::read_to_string(&fleet)
        .expect("fleet")
        .replace(
            "config = \"secure.toml\"",
            &format!("config = \"{root}/config/secure.toml\""),
        )
        .replace(
            "units = [\"bws-3\", \"bws-4\"]",
            "units = [\"bws-3\", \"bws-9\"]",
        );
    std::fs::write(&bad, text).expect("write");
    let r = bws(&["fleet", "--fleet", bad.to_str().expect("p"), "acl"]);
    assert_ne!(r.code, Some(0));
    assert!(
        r.stderr.contains("therapist[1].units") && r.stderr.contains("bws-9"),
        "{}",
        r.stderr
    );
}
