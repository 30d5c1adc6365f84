//! The performance table of docs/performance.md: median (p50) wall time of one Suggest after
//! one new observation and of one refit, over a grid of strategies, hyperparameter methods,
//! n and d. Plain timing (no criterion) so the whole grid runs in minutes:
//!
//! ```text
//! cargo bench -p robopt-engine --bench table                  # the default grid
//! ROBOPT_BENCH_GRID=quick cargo bench -p robopt-engine --bench table   # n = 100, d = 4 only
//! ROBOPT_BENCH_REPS=5 …                                        # repetitions per cell
//! ROBOPT_BENCH_ONLY=UBO_BOLTZ/MCMC …                            # cells whose label contains this
//! ROBOPT_BENCH_SKIP_REFIT=1 …                                   # time Suggests only (profiling)
//! ```
//!
//! "Suggest" is `propose(count = 1)` on a model just conditioned on the data, so it includes
//! the work the first Suggest after a refit does (the unscented incumbent and, for
//! UBO_BOLTZ, the sampler's candidate set); later Suggests of the same fit are cheaper.

mod common;

use common::{fresh, prepare, refit, suggest, Case};
use robopt_engine::config::{HyperparameterMethod, StrategyKind};
use std::time::{Duration, Instant};

fn median(mut samples: Vec<Duration>) -> Duration {
    samples.sort();
    samples[samples.len() / 2]
}

fn millis(d: Duration) -> String {
    format!("{:.1}", d.as_secs_f64() * 1e3)
}

fn main() {
    faer::set_global_parallelism(faer::Par::Seq);
    let grid = std::env::var("ROBOPT_BENCH_GRID").unwrap_or_default();
    let reps: usize =
        std::env::var("ROBOPT_BENCH_REPS").ok().and_then(|v| v.parse().ok()).unwrap_or(3).max(1);
    // For profiling the Suggest path alone.
    let skip_refit = std::env::var("ROBOPT_BENCH_SKIP_REFIT").is_ok();
    let only = std::env::var("ROBOPT_BENCH_ONLY").unwrap_or_default();
    let (ns, dims): (Vec<usize>, Vec<usize>) =
        if grid == "quick" { (vec![100], vec![4]) } else { (vec![25, 50, 100, 200], vec![1, 2, 4]) };
    println!(
        "| strategy | hyperparameters | n | d | Suggest p50 (ms) | Later Suggest p50 (ms) | refit p50 (ms) |"
    );
    println!("|---|---|---|---|---|---|---|");
    for kind in [StrategyKind::Bo, StrategyKind::Ubo, StrategyKind::UboBoltz] {
        for method in [HyperparameterMethod::Map, HyperparameterMethod::Mcmc] {
            for &dim in &dims {
                for &n in &ns {
                    let case = Case { kind, method, n, dim };
                    if !case.label().contains(&only) {
                        continue;
                    }
                    let prepared = match prepare(case) {
                        Ok(p) => p,
                        Err(e) => {
                            eprintln!("{}: {e}", case.label());
                            continue;
                        }
                    };
                    let mut first = Vec::with_capacity(reps);
                    let mut later = Vec::with_capacity(reps);
                    let mut refits = Vec::with_capacity(reps);
                    for rep in 0..reps {
                        let model = fresh(&prepared).expect("condition");
                        let start = Instant::now();
                        suggest(model.as_ref(), n, rep as u64).expect("suggest");
                        first.push(start.elapsed());
                        let start = Instant::now();
                        suggest(model.as_ref(), n, 100 + rep as u64).expect("suggest");
                        later.push(start.elapsed());
                        if skip_refit {
                            refits.push(Duration::ZERO);
                            continue;
                        }
                        let start = Instant::now();
                        refit(&prepared.strategy, &prepared.data, prepared.warm.as_ref()).expect("refit");
                        refits.push(start.elapsed());
                    }
                    let method_name = if method == HyperparameterMethod::Mcmc { "MCMC" } else { "MAP" };
                    println!(
                        "| {} | {} | {} | {} | {} | {} | {} |",
                        prepared.case.kind.name(),
                        method_name,
                        n,
                        dim,
                        millis(median(first)),
                        millis(median(later)),
                        millis(median(refits))
                    );
                }
            }
        }
    }
}
