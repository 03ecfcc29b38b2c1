//! Benchmarks of the control core: design (plant to discrete controller), one controller
//! step, a 10 s chirp simulation at 1 kHz, and identification of `G(s)` from a 30 s, 1 kHz
//! closed-loop record by output error (goal: at most 1 s) against the refined IV on the same
//! record (the baseline of the same run). Run with `cargo bench -p bws-control`.

use bws_control::{design, simulate, Discretization, Reference, SeaParams, SimSpec, Weights};
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;

fn benches(c: &mut Criterion) {
    let plant = SeaParams::default().plant().expect("plant");
    let w = Weights::new(3.0, 10.0, 2.0).expect("weights");
    c.bench_function(
        "design: plant -> discrete 2-DOF controller (Tustin, 1 kHz)",
        |b| {
            b.iter(|| {
                let d = design(black_box(&plant), black_box(w)).expect("design");
                let ctl = d.controller().expect("controller");
                ctl.discretize(1e-3, Discretization::TUSTIN)
                    .expect("discretize")
                    .realize(-10.0, 10.0)
                    .expect("realize")
            })
        },
    );
    let rt = design(&plant, w)
        .expect("design")
        .controller()
        .expect("controller")
        .discretize(1e-3, Discretization::TUSTIN)
        .expect("discretize")
        .realize(-10.0, 10.0)
        .expect("realize");
    let mut st = bws_control::ControllerState::default();
    let mut k = 0u64;
    c.bench_function("controller step (order 4, saturation + anti-windup)", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            let y = (k % 1000) as f64 * 0.01;
            rt.step(black_box(&mut st), black_box(10.0), black_box(y))
        })
    });
    let ctl = design(&plant, w)
        .expect("design")
        .controller()
        .expect("controller");
    let chirp = Reference::Chirp {
        offset: 0.0,
        amplitude: 10.0,
        f0_hz: 0.0,
        f1_hz: 2.0,
        sweep_s: 10.0,
    };
    let spec = SimSpec {
        duration_s: 10.0,
        dt_s: 1e-3,
        ..SimSpec::default()
    };
    c.bench_function("simulate 10 s chirp at 1 kHz (2-DOF, Tustin)", |b| {
        b.iter(|| {
            simulate(
                black_box(&plant),
                black_box(&ctl),
                black_box(&chirp),
                black_box(&spec),
            )
            .expect("sim")
        })
    });
    let mut trace = bws_control::SimTrace::default();
    c.bench_function(
        "simulate 10 s chirp at 1 kHz, reusing the trace buffers",
        |b| {
            b.iter(|| {
                bws_control::simulate_into(
                    black_box(&plant),
                    black_box(&ctl),
                    black_box(&chirp),
                    black_box(&spec),
                    &mut trace,
                )
                .expect("sim");
                trace.y_n.len()
            })
        },
    );
    let noisy = SimSpec {
        sigma_d_v: 0.05,
        sigma_n_n: 0.5,
        ..spec
    };
    c.bench_function(
        "simulate 10 s chirp at 1 kHz with disturbance and sensor noise, reusing the buffers",
        |b| {
            let mut seed = 0;
            b.iter(|| {
                seed += 1;
                bws_control::simulate_into(
                    black_box(&plant),
                    black_box(&ctl),
                    black_box(&chirp),
                    &SimSpec { seed, ..noisy },
                    &mut trace,
                )
                .expect("sim");
                trace.y_n.len()
            })
        },
    );
}

fn parts(c: &mut Criterion) {
    let plant = SeaParams::default().plant().expect("plant");
    let ctl = design(&plant, Weights::new(3.0, 10.0, 2.0).expect("w"))
        .expect("design")
        .controller()
        .expect("controller");
    let spec = SimSpec {
        duration_s: 10.0,
        dt_s: 1e-3,
        ..SimSpec::default()
    };
    let constant = Reference::Constant { value: 10.0 };
    c.bench_function("part: simulate 10 s constant reference", |b| {
        b.iter(|| {
            simulate(
                black_box(&plant),
                black_box(&ctl),
                black_box(&constant),
                black_box(&spec),
            )
            .expect("sim")
        })
    });
    let short = SimSpec {
        duration_s: 1e-3,
        ..spec
    };
    c.bench_function("part: simulation set-up (1 sample)", |b| {
        b.iter(|| {
            simulate(
                black_box(&plant),
                black_box(&ctl),
                black_box(&constant),
                black_box(&short),
            )
            .expect("sim")
        })
    });
}

/// A 30 s, 1 kHz record of a unit whose motor is not the configured one (52000/(s²+55s+1300))
/// under the 2-DOF controller designed for it: a 0.2-15 Hz chirp of ±15 N around 100 N, 0.05 N
/// of sensor noise; both estimators start from the paper's motor.
fn identification(c: &mut Criterion) {
    use bws_control::ident::{identify, identify_oe, IdentOptions, OeOptions, OeStart};
    let unit = SeaParams {
        motor_num: vec![52000.0],
        motor_den: vec![1.0, 55.0, 1300.0],
        ..SeaParams::default()
    };
    let plant = unit.plant().expect("plant");
    let ctl = design(&plant, Weights::new(3.0, 10.0, 2.0).expect("w"))
        .expect("design")
        .controller()
        .expect("controller");
    let rt = ctl
        .discretize(1e-3, Discretization::TUSTIN)
        .expect("discretize")
        .realize(f64::NEG_INFINITY, f64::INFINITY)
        .expect("realize");
    let chirp = Reference::Chirp {
        offset: 100.0,
        amplitude: 15.0,
        f0_hz: 0.2,
        f1_hz: 15.0,
        sweep_s: 30.0,
    };
    let spec = SimSpec {
        duration_s: 30.0,
        sigma_n_n: 0.05,
        seed: 3,
        ..SimSpec::default()
    };
    let tr = simulate(&plant, &ctl, &chirp, &spec).expect("sim");
    let k = unit.force_per_motor_rad();
    let start = [OeStart {
        label: "the paper's motor".into(),
        b0: 69788.0,
        den: vec![1.0, 39.2, 840.0],
    }];
    let mut g = c.benchmark_group("identify G(s), 30 s at 1 kHz");
    g.sample_size(10);
    g.bench_function(
        "output error (Levenberg-Marquardt, 3 delays x 3 starts)",
        |b| {
            b.iter(|| {
                identify_oe(
                    1e-3,
                    black_box(&tr.y_n),
                    black_box(&tr.u_v),
                    &[],
                    k,
                    &start,
                    &OeOptions::default(),
                )
                .expect("oe")
            })
        },
    );
    g.bench_function("refined IV (baseline)", |b| {
        b.iter(|| {
            identify(
                1e-3,
                black_box(&tr.r_n),
                black_box(&tr.y_n),
                black_box(&tr.u_v),
                k,
                &rt,
                &IdentOptions::default(),
            )
            .expect("riv")
        })
    });
    g.finish();
}

criterion_group!(control, benches, parts, identification);
criterion_main!(control);
