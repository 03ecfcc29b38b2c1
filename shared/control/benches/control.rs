//! Benchmarks of the control core: design (plant to discrete controller), one controller
//! step, and a 10 s chirp simulation at 1 kHz. Run with `cargo bench -p bws-control`.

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

criterion_group!(control, benches, parts);
criterion_main!(control);
