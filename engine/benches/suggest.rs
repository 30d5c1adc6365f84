//! Criterion benchmarks of the two costs a report triggers: one refit (hyperparameters and
//! factors, warm-started from the previous fit) and one Suggest after it (`propose(count = 1)`
//! on a freshly fitted model, so it includes the unscented incumbent and, for UBO_BOLTZ, the
//! sampler's candidate set, which later Suggests of the same fit reuse).
//!
//! ```text
//! cargo bench -p robopt-engine --bench suggest                 # the trimmed grid below
//! cargo bench -p robopt-engine --bench suggest -- 'UBO_BOLTZ/MCMC/n100/d4'
//! ```
//!
//! The full n × d × strategy × method grid takes too long under criterion's sampling (a
//! UBO/MCMC cell at n = 200 costs seconds per iteration), so this bench covers every
//! strategy × method at n = 100, d = 4 (the targets' point), an n scan at d = 4 and a d scan
//! at n = 100 for UBO_BOLTZ/MCMC and BO/MAP; the `table` bench prints medians over the
//! whole grid.

// `criterion_main!` defines an undocumented `main`.
#![allow(missing_docs)]

mod common;

use common::{fresh, prepare, refit, suggest, Case, Prepared};
use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use robopt_engine::config::{HyperparameterMethod, Preset, StrategyKind};
use robopt_engine::strategy::BoltzmannSampler;
use std::time::Duration;

fn cases() -> Vec<Case> {
    let mut cases = Vec::new();
    for kind in [StrategyKind::Bo, StrategyKind::Ubo, StrategyKind::UboBoltz] {
        for method in [HyperparameterMethod::Map, HyperparameterMethod::Mcmc] {
            cases.push(Case {
                kind,
                method,
                n: 100,
                dim: 4,
                sampler: BoltzmannSampler::ImportanceResampling,
                preset: Preset::Paper,
            });
        }
    }
    for (kind, method) in
        [(StrategyKind::UboBoltz, HyperparameterMethod::Mcmc), (StrategyKind::Bo, HyperparameterMethod::Map)]
    {
        for n in [25, 50, 200] {
            cases.push(Case {
                kind,
                method,
                n,
                dim: 4,
                sampler: BoltzmannSampler::ImportanceResampling,
                preset: Preset::Paper,
            });
        }
        for dim in [1, 2] {
            cases.push(Case {
                kind,
                method,
                n: 100,
                dim,
                sampler: BoltzmannSampler::ImportanceResampling,
                preset: Preset::Paper,
            });
        }
    }
    // robopt's default beside the paper's settings at the latency target's point.
    cases.extend([100, 200].map(|n| Case::robust_default(n, 4)));
    cases
}

fn bench(c: &mut Criterion) {
    faer::set_global_parallelism(faer::Par::Seq);
    let prepared: Vec<Prepared> = cases().into_iter().filter_map(|case| prepare(case).ok()).collect();
    let mut group = c.benchmark_group("suggest");
    group.sample_size(10).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(3));
    for state in &prepared {
        let n = state.case.n;
        group.bench_function(state.case.label(), |b| {
            let mut salt = 0;
            b.iter_batched(
                || fresh(state).expect("condition"),
                |model| {
                    salt += 1;
                    suggest(model.as_ref(), n, salt).expect("suggest")
                },
                BatchSize::PerIteration,
            )
        });
    }
    group.finish();

    let mut group = c.benchmark_group("refit");
    group.sample_size(10).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(3));
    for state in &prepared {
        group.bench_function(state.case.label(), |b| {
            b.iter(|| refit(&state.strategy, &state.data, state.warm.as_ref()).expect("refit"))
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
