//! Time per evaluation of every native evaluator, averaged over 32 fixed points drawn
//! uniformly in its bounds (push's cost grows with t_r, the rover's with the path's shape).
//! Run with `cargo bench -p robopt-benchmarks`.

// `criterion_main!` defines an undocumented `main`.
#![allow(missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion};
use rand::{Rng, SeedableRng};
use std::hint::black_box;

fn evaluate_every_native_evaluator(c: &mut Criterion) {
    let mut group = c.benchmark_group("evaluate");
    for evaluator in robopt_benchmarks::registry() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2021);
        let points: Vec<Vec<f64>> = (0..32)
            .map(|_| evaluator.parameters().iter().map(|p| rng.random_range(p.lower..p.upper)).collect())
            .collect();
        group.bench_function(evaluator.name(), |bencher| {
            let mut index = 0;
            bencher.iter(|| {
                index = (index + 1) % points.len();
                black_box(evaluator.evaluate(black_box(&points[index])))
            })
        });
    }
    group.finish();
}

criterion_group!(benches, evaluate_every_native_evaluator);
criterion_main!(benches);
