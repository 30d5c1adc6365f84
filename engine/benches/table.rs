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
//! ROBOPT_BENCH_EXACT=1 …                                        # UBO on SE + the EXACT integral
//! ROBOPT_BENCH_ROBUST_DIMS=4,12,60 …                            # dimensions of the robust cases
//! ROBOPT_BENCH_ADDITIVE=0 …                                     # robust cases without the additive mix
//! ROBOPT_BENCH_ANSWER_CHECKS=1 …                                # robust cases keep their answer checks
//! ```
//!
//! Each cell is "median wall time (median thread CPU time)" in ms; on a shared machine the CPU
//! time is the number to compare. "Suggest" is `propose(count = 1)` on a model just conditioned on the data, so it includes
//! the work the first Suggest after a refit does (the unscented incumbent and, for
//! UBO_BOLTZ, the sampler's candidate set); later Suggests of the same fit are cheaper.
//! "BACKGROUND Suggest after a report" is what a BACKGROUND study's Suggest costs right after
//! a report: the prepared fit at n − 1 conditioned on the data at n, and its first proposal
//! (which computes the incumbent; for UBO_BOLTZ with importance resampling, a re-scoring of
//! the fit's candidate set). "Recommendation" is GetRecommendation's extra work on that
//! model once the proposal has computed the incumbent: the robust preset's untried-point
//! search and quadrature error, which no Suggest waits for (the server computes it once per
//! fit, off the request path). "Cold fit" is a fit on the same data with no warm start:
//! what a study's first fit costs (and, before fits kept their warm start in the store, its
//! first fit after every restart); "refit" starts from the fit at n − 1.

mod common;

use common::{fresh, prepare, refit, suggest, Case};
use robopt_engine::config::{HyperparameterMethod, Preset, StrategyKind};
use robopt_engine::strategy::BoltzmannSampler;
use std::time::{Duration, Instant};

/// Wall and thread-CPU time of one call of `f`.
fn timed<T>(f: impl FnOnce() -> T) -> (Duration, Duration) {
    let (wall, cpu) = (Instant::now(), common::thread_cpu_time());
    std::hint::black_box(f());
    (wall.elapsed(), common::thread_cpu_time().saturating_sub(cpu))
}

/// Wall and CPU samples of one measured operation.
#[derive(Default)]
struct Samples {
    wall: Vec<Duration>,
    cpu: Vec<Duration>,
}

impl Samples {
    fn push(&mut self, (wall, cpu): (Duration, Duration)) {
        self.wall.push(wall);
        self.cpu.push(cpu);
    }

    /// "wall (cpu)" medians in milliseconds, or "–" when nothing was timed.
    fn cell(mut self) -> String {
        if self.wall.is_empty() {
            return "–".into();
        }
        self.wall.sort();
        self.cpu.sort();
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        format!("{:.1} ({:.1})", ms(self.wall[self.wall.len() / 2]), ms(self.cpu[self.cpu.len() / 2]))
    }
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
        "| strategy | hyperparameters | n | d | Suggest p50 ms wall (CPU) | later Suggest | refit | cold fit | BACKGROUND Suggest after a report | recommendation |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let mut cases = Vec::new();
    for kind in [StrategyKind::Bo, StrategyKind::Ubo, StrategyKind::UboBoltz] {
        for method in [HyperparameterMethod::Map, HyperparameterMethod::Mcmc] {
            for &dim in &dims {
                for &n in &ns {
                    let case = Case {
                        kind,
                        method,
                        n,
                        dim,
                        sampler: BoltzmannSampler::ImportanceResampling,
                        preset: Preset::Paper,
                    };
                    cases.push(case);
                }
            }
        }
    }
    // robopt's default (robust preset) beside the paper's settings, UBO_BOLTZ/MCMC at d = 4
    // unless ROBOPT_BENCH_ROBUST_DIMS lists others.
    let robust_dims: Vec<usize> = std::env::var("ROBOPT_BENCH_ROBUST_DIMS")
        .ok()
        .map(|list| {
            list.split(',').filter_map(|dim| dim.trim().parse().ok()).filter(|&dim| dim > 0).collect()
        })
        .filter(|dims: &Vec<usize>| !dims.is_empty())
        .unwrap_or_else(|| vec![4]);
    for &dim in &robust_dims {
        cases.extend(ns.iter().map(|&n| Case::robust_default(n, dim)));
    }
    // The paper's Metropolis–Hastings sampler, for comparison, at the targets' point only.
    for method in [HyperparameterMethod::Map, HyperparameterMethod::Mcmc] {
        cases.push(Case {
            kind: StrategyKind::UboBoltz,
            method,
            n: 100,
            dim: 4,
            sampler: BoltzmannSampler::MetropolisHastings,
            preset: Preset::Paper,
        });
    }
    for case in cases {
        let n = case.n;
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
        let (mut first, mut later) = (Samples::default(), Samples::default());
        let (mut refits, mut cold) = (Samples::default(), Samples::default());
        let (mut background, mut recommendation) = (Samples::default(), Samples::default());
        for rep in 0..reps {
            // A BACKGROUND server's Suggest right after a report: the prepared fit at n − 1
            // conditioned on the data at n, then its first proposal.
            let mut child = None;
            let conditioning =
                timed(|| child = Some(prepared.previous.condition_on(&prepared.data).expect("condition")));
            let child = child.expect("conditioned");
            let proposing = timed(|| suggest(child.as_ref(), n, 200 + rep as u64).expect("suggest"));
            background.push((conditioning.0 + proposing.0, conditioning.1 + proposing.1));
            recommendation.push(timed(|| child.recommend()));
            let model = fresh(&prepared).expect("condition");
            first.push(timed(|| suggest(model.as_ref(), n, rep as u64).expect("suggest")));
            later.push(timed(|| suggest(model.as_ref(), n, 100 + rep as u64).expect("suggest")));
            if !skip_refit {
                refits.push(timed(|| {
                    refit(&prepared.strategy, &prepared.data, prepared.warm.as_ref()).expect("refit")
                }));
                cold.push(timed(|| refit(&prepared.strategy, &prepared.data, None).expect("cold fit")));
            }
        }
        let method_name = if case.method == HyperparameterMethod::Mcmc { "MCMC" } else { "MAP" };
        println!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            case.label().split('/').next().unwrap_or_default(),
            method_name,
            n,
            case.dim,
            first.cell(),
            later.cell(),
            refits.cell(),
            cold.cell(),
            background.cell(),
            recommendation.cell()
        );
    }
}
