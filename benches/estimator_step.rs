//! Criterion bench of the disturbance estimator's per-step cost on the UAV
//! (nx = 12, n_d = 4, N = 50): the filter update (prediction, innovation, correction)
//! and moving the QP to the disturbed equilibrium (the bound and λZ_s right-hand
//! sides, y_eq and the target term). Run: `cargo bench --bench estimator_step`.

#![allow(missing_docs)] // criterion's macros generate undocumented items

use std::hint::black_box;

use controller::design::Design;
use controller::estimator::{Estimator, FilterDesign};
use controller::problem::Problem;
use controller::testing;
use criterion::{Criterion, criterion_group, criterion_main};

fn bench(c: &mut Criterion) {
    let s = testing::load("uav_wind.toml");
    let design = Design::from_scenario(&s).expect("design");
    let f = FilterDesign::new(&s, &design).expect("filter design");
    let mut est = Estimator::new(&f, &design);
    let (nx, nu) = (design.nx, design.nu);
    let mut x = design.x_eq.as_slice().to_vec();
    let u = design.u_eq.as_slice().to_vec();
    est.update(&x);
    let mut k = 0u64;
    c.bench_function("estimator_filter_update_uav", |b| {
        b.iter(|| {
            k += 1;
            x[0] = 1e-3 * (k % 17) as f64;
            est.set_input(black_box(&u));
            est.update(black_box(&x));
            black_box(est.d_hat()[0])
        })
    });
    let mut pb = Problem::new(design, &s);
    pb.enable_disturbance().expect("shift");
    let target = s.controller.target.clone();
    let shift = f.shift.clone();
    let mut zs = vec![0.0; nx + nu];
    let mut ys = vec![0.0; pb.design.ny];
    c.bench_function("estimator_shift_qp_uav", |b| {
        b.iter(|| {
            k += 1;
            let dh = [0.5 + 1e-3 * (k % 13) as f64, 0.2, 0.0, 0.0];
            for (i, z) in zs.iter_mut().enumerate() {
                *z = (0..4).map(|j| shift[(i, j)] * dh[j]).sum();
            }
            for (o, y) in ys.iter_mut().enumerate() {
                *y = (0..nx).map(|j| pb.design.c[(o, j)] * zs[j]).sum();
            }
            pb.set_disturbance(black_box(&zs), &ys);
            pb.set_target(&target);
            black_box(pb.qp.b[0])
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
