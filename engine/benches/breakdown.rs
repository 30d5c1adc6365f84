//! Where a refit's time goes, piece by piece, at the issue sizes (n = 100, d = 4): the
//! Cholesky factorization (ours against faer's), one log-posterior evaluation split into its
//! kernel, assembly, factorization and gradient steps, and whole GP fits (cold and warm MCMC,
//! MAP), predictions and conditioning. Thread CPU time, best of 5, so the figures stay
//! meaningful on a shared machine; nothing here asserts (correctness is the unit tests').
//!
//! ```text
//! cargo bench -p robopt-engine --bench breakdown
//! ROBOPT_BREAKDOWN_ONLY=cholesky cargo bench -p robopt-engine --bench breakdown
//! ROBOPT_BREAKDOWN_ONLY=fits ROBOPT_BREAKDOWN_FITS="additive mix" …   # the GP fits alone, those named so
//! ```

// A harness-free bench is a binary with an undocumented `main`.
#![allow(missing_docs)]

mod common;

use faer::linalg::cholesky::llt;
use faer::{Mat, Par};
use rand::{Rng, SeedableRng};
use robopt_engine::config::{AlgorithmSettings, HyperparameterMethod, KernelKind, Preset, StrategyKind};
use robopt_engine::gp::cholesky::cholesky_lower_in_place;
use robopt_engine::gp::{fit_ensemble, Factorization, ModelSettings};
use robopt_engine::hyper::{HyperLayout, HyperTarget, NoiseModel};
use robopt_engine::kernel::{KernelSpec, PointSet, SpartanSpec, TrainingKernel};
use robopt_engine::mcmc::CoordinateTarget;
use robopt_engine::posterior::Posterior;
use robopt_engine::rng::EngineRng;

/// The least thread-CPU seconds of `runs` calls of `f`, and the last result.
fn best_of<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..runs.max(1) {
        let start = common::thread_cpu_time();
        let value = f();
        best = best.min(common::thread_cpu_time().saturating_sub(start).as_secs_f64());
        last = Some(value);
    }
    (best, last.expect("at least one run"))
}

fn rng(seed: u64) -> EngineRng {
    EngineRng::seed_from_u64(seed)
}

/// A random SPD matrix (column-major, `stride` rows per column, zero padding) like a kernel
/// matrix: a 1-D squared exponential plus a small nugget.
fn kernel_like(n: usize, stride: usize, seed: u64) -> Vec<f64> {
    let mut rng = rng(seed);
    let xs: Vec<f64> = (0..n).map(|_| rng.random::<f64>()).collect();
    let mut a = vec![0.0; stride * n];
    for c in 0..n {
        for r in 0..n {
            let d = (xs[r] - xs[c]) / 0.3;
            a[c * stride + r] = (-0.5 * d * d).exp() + if r == c { 1e-4 } else { 0.0 };
        }
    }
    a
}

fn cholesky() {
    println!("## Cholesky factorization (copy of the matrix included in both)\n");
    println!("| n | robopt µs | faer µs |\n|---|---|---|");
    let reps = 1000;
    for n in [26_usize, 51, 76, 101, 151, 201, 301] {
        let stride = (n + 7).next_multiple_of(8);
        let a = kernel_like(n, stride, 1);
        let mut work = a.clone();
        let (ours, ()) = best_of(5, || {
            for _ in 0..reps {
                work.copy_from_slice(&a);
                cholesky_lower_in_place(&mut work, stride, n).expect("spd");
            }
        });
        let source = Mat::from_fn(n, n, |r, c| a[c * stride + r]);
        let mut theirs = source.clone();
        let mut buffer = faer::dyn_stack::MemBuffer::new(llt::factor::cholesky_in_place_scratch::<f64>(
            n,
            Par::Seq,
            Default::default(),
        ));
        let (faer_time, ()) = best_of(5, || {
            for _ in 0..reps {
                theirs.copy_from(&source);
                llt::factor::cholesky_in_place(
                    theirs.as_mut(),
                    Default::default(),
                    Par::Seq,
                    faer::dyn_stack::MemStack::new(&mut buffer),
                    Default::default(),
                )
                .expect("positive definite");
            }
        });
        println!("| {n} | {:.2} | {:.2} |", ours * 1e6 / reps as f64, faer_time * 1e6 / reps as f64);
    }
}

fn evaluation_breakdown() {
    println!("\n## One log-posterior evaluation, Spartan kernel, n = 100, d = 4\n");
    println!("| step | µs |\n|---|---|");
    let (n, dim) = (100, 4);
    let mut rng = rng(1);
    let rows: Vec<Vec<f64>> = (0..n).map(|_| (0..dim).map(|_| rng.random::<f64>()).collect()).collect();
    let points = PointSet::from_rows(dim, rows.iter().map(Vec::as_slice)).expect("rows");
    let residual: Vec<f64> = (0..n).map(|_| rng.random::<f64>() - 0.5).collect();
    let layout = HyperLayout {
        kernel: KernelSpec::Spartan(SpartanSpec::default()),
        dim,
        noise: NoiseModel::Fixed(1e-4),
    };
    let hyper = layout.prior().means;
    let mut kernel = TrainingKernel::new(layout.kernel.clone(), points.clone(), &hyper);
    let mut matrix = Mat::zeros(n, n);
    let reps = 500;
    let time = |label: &str, f: &mut dyn FnMut()| {
        let (seconds, ()) = best_of(5, || {
            for _ in 0..reps {
                f();
            }
        });
        println!("| {label} | {:.2} |", seconds * 1e6 / reps as f64);
    };
    time("stage a lengthscale (r² update + Matérn over 4950 pairs)", &mut || kernel.stage(5, 0.3));
    time("stage a centre coordinate (100 weights)", &mut || kernel.stage(1, 0.45));
    time("assemble K (2 components)", &mut || kernel.assemble_staged(1e-4, matrix.as_mut()));
    let mut factorization = Factorization::new(n);
    time("assemble + Cholesky (augmented with the residual)", &mut || {
        factorization.factor(1e-4, &residual, |m, add| kernel.assemble(add, m));
        factorization.log_marginal_likelihood();
    });
    let mut inverse = Mat::zeros(n, n);
    time("K⁻¹ from L", &mut || factorization.inverse_into(&mut inverse));
    let mut grad = vec![0.0; hyper.len()];
    time("gradient contraction (kernel part)", &mut || kernel.accumulate_gradient(&inverse, &mut grad));
    let mut target = HyperTarget::new(layout, points, residual, &hyper);
    time("full proposal (lengthscale)", &mut || {
        target.propose(5, 0.3);
    });
    time("full proposal (centre)", &mut || {
        target.propose(1, 0.45);
    });
    time("value and gradient", &mut || {
        target.value_and_gradient(&hyper, &mut grad);
    });
}

fn gp_fits() {
    println!("\n## GP fits at n = 100, d = 4 (paper settings, and the robust preset)\n");
    let data = common::dataset(100, 4);
    let mut variants = Vec::new();
    for kernel in [KernelKind::Spartan, KernelKind::Matern52Ard] {
        let mut algorithm = AlgorithmSettings::paper_defaults(StrategyKind::UboBoltz, 4);
        algorithm.kernel = kernel;
        variants.push((format!("{kernel:?}"), algorithm));
    }
    // The robust preset (learned noise, the additive mix) with and without the mix.
    for additive in [true, false] {
        let mut algorithm = AlgorithmSettings::defaults(Preset::Robust, StrategyKind::UboBoltz, 4);
        algorithm.input_noise = vec![0.02; 4];
        algorithm.additive_kernel = additive;
        let label = if additive { "robust (additive mix)" } else { "robust without the mix" };
        variants.push((label.to_string(), algorithm));
    }
    // ROBOPT_BREAKDOWN_FITS=text keeps the variants whose label contains it (for profiling one).
    let wanted = std::env::var("ROBOPT_BREAKDOWN_FITS").unwrap_or_default();
    for (kernel, algorithm) in variants.into_iter().filter(|(label, _)| label.contains(&wanted)) {
        let mcmc = ModelSettings::from_algorithm(&algorithm);
        let map = ModelSettings { hyperparameters: HyperparameterMethod::Map, ..mcmc.clone() };
        let first = fit_ensemble(&data, 4, &mcmc, None, &mut rng(1)).expect("fit");
        let (cold, _) = best_of(5, || fit_ensemble(&data, 4, &mcmc, None, &mut rng(1)).expect("fit"));
        let (warm_time, warm) = best_of(5, || {
            fit_ensemble(&data, 4, &mcmc, Some(&first.warm_start()), &mut rng(2)).expect("fit")
        });
        println!(
            "- {kernel} MCMC refit: cold {:.1} ms, warm {:.1} ms, {} log-posterior evaluations \
             ({} from the global-only cache; {:.1} µs each)",
            cold * 1e3,
            warm_time * 1e3,
            warm.evaluations(),
            warm.cached_evaluations(),
            warm_time * 1e6 / warm.evaluations() as f64
        );
        let (map_cold_time, map_cold) =
            best_of(5, || fit_ensemble(&data, 4, &map, None, &mut rng(3)).expect("map"));
        let (map_warm_time, map_warm) = best_of(5, || {
            fit_ensemble(&data, 4, &map, Some(&map_cold.warm_start()), &mut rng(4)).expect("map")
        });
        println!(
            "- {kernel} MAP fit: cold {:.1} ms ({} evaluations), warm {:.1} ms ({} evaluations)",
            map_cold_time * 1e3,
            map_cold.evaluations(),
            map_warm_time * 1e3,
            map_warm.evaluations()
        );
        let m = 1000;
        let mut query_rng = rng(5);
        let xs = Mat::from_fn(m, 4, |_, _| query_rng.random::<f64>());
        let (mut mean, mut variance) = (vec![0.0; m], vec![0.0; m]);
        let mut ws = warm.workspace();
        let (predict_time, ()) = best_of(5, || {
            for sample in 0..warm.n_samples() {
                warm.predict_sample_with(sample, xs.as_ref(), &mut mean, &mut variance, &mut ws);
            }
        });
        println!(
            "- {kernel} predict mean + variance: {:.2} µs per point per sample ({m} points × {} samples)",
            predict_time * 1e6 / (m * warm.n_samples()) as f64,
            warm.n_samples()
        );
        let (condition_time, _) = best_of(5, || warm.condition_on(&data).expect("condition"));
        println!("- {kernel} condition_on ({} samples): {:.2} ms", warm.n_samples(), condition_time * 1e3);
    }
}

fn main() {
    faer::set_global_parallelism(Par::Seq);
    // `cargo test --benches` runs bench binaries with `--bench` absent: keep that cheap.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    // ROBOPT_BREAKDOWN_ONLY=cholesky runs the first table alone, =fits the GP fits alone.
    let only = std::env::var("ROBOPT_BREAKDOWN_ONLY").unwrap_or_default();
    if only == "fits" {
        gp_fits();
        return;
    }
    cholesky();
    if only != "cholesky" {
        evaluation_breakdown();
        gp_fits();
    }
}
