//! How fast the slice sampler of the GP hyperparameters mixes, and how many burn-in sweeps a
//! warm-started refit needs: the evidence behind the robust preset's
//! `warm_burn_in_sweeps` (docs/performance.md, "The refit").
//!
//! `cargo run --release -p robopt-engine --example hyper_mixing [-- reps=8] [variants=10:5,10:5:4]`
//! (each variant: burn-in sweeps B, sweeps per kept sample k, and optionally a warm refit's
//! slice bracket in standard deviations of the previous fit's samples, with no step-out —
//! the authors' w = 6 with step-out otherwise)
//!
//! 1. **Autocorrelation.** Long chains (robust preset: Spartan kernel, learned noise) on a
//!    fixed n = 100, d = 4 dataset; the integrated autocorrelation time τ of every
//!    hyperparameter, in sweeps (Sokal's adaptive window).
//! 2. **Tracking.** A study's sequence of refits, n = 60 → 100 one report at a time, each
//!    warm-started from the previous fit with B burn-in sweeps and 10 kept (every k-th sweep);
//!    the kept samples of the final fit, pooled over independent repetitions, against a long reference chain
//!    on the final data: per hyperparameter, the difference of means in reference standard
//!    deviations and the two-sample Kolmogorov–Smirnov distance, for each B and k.

use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use robopt_engine::config::{AlgorithmSettings, StrategyKind};
use robopt_engine::gp::{fit_ensemble, ModelSettings};
use robopt_engine::rng::EngineRng;
use robopt_engine::sobol;
use robopt_engine::strategy::{Dataset, Observation, WarmStart};
use std::time::Instant;

// The benches' thread-CPU clock, so refit costs stay comparable on a loaded machine.
#[path = "../benches/common/mod.rs"]
mod common;

fn thread_cpu_seconds() -> f64 {
    common::thread_cpu_time().as_secs_f64()
}

const DIM: usize = 4;
const N_FINAL: usize = 100;
const N_START: usize = 60;

fn objective(x: &[f64]) -> f64 {
    x.iter()
        .enumerate()
        .map(|(i, &v)| (3.0 * std::f64::consts::PI * v + i as f64).sin() * 0.5 + (v - 0.3).powi(2))
        .sum()
}

/// Sobol points with outputs observed through input noise σ = 0.02 (y = f(x + ε) at the
/// intended x, as a worker without executed parameters reports), so the learned noise matters.
fn dataset(n: usize) -> Dataset {
    let mut rng = EngineRng::seed_from_u64(7);
    let noise = Normal::new(0.0, 0.02).expect("sd > 0");
    let observations = sobol::points(DIM, 0, n)
        .into_iter()
        .map(|p| {
            let executed: Vec<f64> =
                p.0.iter().map(|v| (v + noise.sample(&mut rng)).clamp(0.0, 1.0)).collect();
            Observation { y: objective(&executed), x: p, executed: None }
        })
        .collect::<Vec<_>>();
    Dataset { observations }
}

fn model() -> ModelSettings {
    ModelSettings::from_algorithm(&AlgorithmSettings::robust_defaults(StrategyKind::UboBoltz, DIM))
}

/// Integrated autocorrelation time with Sokal's window (M ≥ 5τ).
fn autocorrelation_time(series: &[f64]) -> f64 {
    let n = series.len();
    let mean = series.iter().sum::<f64>() / n as f64;
    let var = series.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
    if var <= 0.0 {
        return f64::NAN;
    }
    let mut tau = 1.0;
    for lag in 1..n / 2 {
        let rho =
            series[..n - lag].iter().zip(&series[lag..]).map(|(a, b)| (a - mean) * (b - mean)).sum::<f64>()
                / ((n - lag) as f64 * var);
        tau += 2.0 * rho;
        if lag as f64 >= 5.0 * tau {
            break;
        }
    }
    tau
}

fn sorted(mut values: Vec<f64>) -> Vec<f64> {
    values.sort_by(f64::total_cmp);
    values
}

/// The `p` quantile of sorted values (nearest rank).
fn quantile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn ks_distance(a: &[f64], b: &[f64]) -> f64 {
    let mut a = a.to_vec();
    let mut b = b.to_vec();
    a.sort_by(f64::total_cmp);
    b.sort_by(f64::total_cmp);
    let (mut i, mut j, mut worst) = (0, 0, 0.0f64);
    while i < a.len() && j < b.len() {
        if a[i] <= b[j] {
            i += 1;
        } else {
            j += 1;
        }
        worst = worst.max((i as f64 / a.len() as f64 - j as f64 / b.len() as f64).abs());
    }
    worst
}

fn main() {
    let reps: usize = std::env::args()
        .filter_map(|a| a.strip_prefix("reps=").map(str::to_owned))
        .next()
        .map_or(8, |v| v.parse().expect("reps=N"));
    let full = dataset(N_FINAL);
    let model = model();

    // 1. Reference chains on the final data.
    let chains: usize = 4;
    let kept = 500;
    let mut reference: Vec<Vec<f64>> = Vec::new();
    let mut taus: Vec<Vec<f64>> = Vec::new();
    for chain in 0..chains {
        let started = Instant::now();
        let settings = ModelSettings { burn_in_sweeps: 100, n_samples: kept, ..model.clone() };
        let fit =
            fit_ensemble(&full, DIM, &settings, None, &mut EngineRng::seed_from_u64(100 + chain as u64))
                .expect("reference fit");
        let samples = fit.hyperparameter_samples();
        let n_coords = samples[0].len();
        taus.push(
            (0..n_coords)
                .map(|c| autocorrelation_time(&samples.iter().map(|s| s[c]).collect::<Vec<_>>()))
                .collect(),
        );
        reference.extend(samples.iter().cloned());
        eprintln!(
            "reference chain {}/{chains}: {} sweeps in {:.1} s",
            chain + 1,
            100 + kept,
            started.elapsed().as_secs_f64()
        );
    }
    let n_coords = reference[0].len();
    println!("## Integrated autocorrelation time (sweeps), {chains} chains × {kept} sweeps, n = {N_FINAL}, d = {DIM}\n");
    println!(
        "| hyperparameter | {} |",
        (0..chains).map(|c| format!("chain {}", c + 1)).collect::<Vec<_>>().join(" | ")
    );
    println!("|---|{}", "---|".repeat(chains));
    for c in 0..n_coords {
        println!("| {c} | {} |", taus.iter().map(|t| format!("{:.1}", t[c])).collect::<Vec<_>>().join(" | "));
    }
    let column = |set: &[Vec<f64>], c: usize| set.iter().map(|s| s[c]).collect::<Vec<f64>>();
    let moments = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (m, (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt())
    };

    // 2. Sequential warm-started refits.
    println!("\n## Final-fit samples after warm-started refits n = {N_START} → {N_FINAL}, {reps} repetitions × 10 kept\n");
    println!(
        "| burn-in sweeps B, sweeps per kept sample, bracket width | CPU ms per refit | log-posterior evaluations per refit | max \\|Δ median\\| / sd | max KS distance | max share outside the reference's 99% range (expected 1%) | KS / share outside, per hyperparameter |"
    );
    println!("|---|---|---|---|---|---|---|");
    let variants: Vec<(usize, usize, Option<f64>)> = std::env::args()
        .filter_map(|a| a.strip_prefix("variants=").map(str::to_owned))
        .next()
        .map(|list| {
            list.split(',')
                .map(|v| {
                    let mut parts = v.split(':');
                    let mut next = || parts.next().unwrap_or("");
                    let burn_in = next().parse().expect("variants=B:K[:W],... (W: bracket in sds)");
                    let thinning = next().parse().expect("variants=B:K[:W],...");
                    (burn_in, thinning, next().parse().ok())
                })
                .collect()
        })
        .unwrap_or_else(|| vec![(100, 1, None), (10, 5, None), (10, 5, Some(4.0)), (10, 5, Some(3.0))]);
    for (burn_in, thinning, per_sd) in variants {
        let mut settings = ModelSettings {
            burn_in_sweeps: 100,
            warm_burn_in_sweeps: burn_in,
            n_samples: 10,
            ..model.clone()
        };
        settings.slice.sweeps_per_sample = thinning;
        settings.slice.adaptive_width_per_sd = per_sd;
        let mut evaluations = 0usize;
        let mut pooled: Vec<Vec<f64>> = Vec::new();
        let mut seconds = 0.0;
        let mut refits = 0usize;
        for rep in 0..reps {
            let mut rng = EngineRng::seed_from_u64(1_000 + rep as u64);
            let first = Dataset { observations: full.observations[..N_START].to_vec() };
            let mut warm: WarmStart =
                fit_ensemble(&first, DIM, &settings, None, &mut rng).expect("fit").warm_start();
            for n in N_START + 1..=N_FINAL {
                let data = Dataset { observations: full.observations[..n].to_vec() };
                let started = thread_cpu_seconds();
                let fit = fit_ensemble(&data, DIM, &settings, Some(&warm), &mut rng).expect("fit");
                seconds += thread_cpu_seconds() - started;
                refits += 1;
                evaluations += fit.evaluations();
                warm = fit.warm_start();
                if n == N_FINAL {
                    pooled.extend(fit.hyperparameter_samples().iter().cloned());
                }
            }
            eprintln!("B = {burn_in}, thinning {thinning}: repetition {}/{reps}", rep + 1);
        }
        let mut worst_shift = 0.0f64;
        let mut worst_ks = 0.0f64;
        let mut worst_outside = 0.0f64;
        let mut per = Vec::new();
        for c in 0..n_coords {
            let (_, ref_sd) = moments(&column(&reference, c));
            let (ref_sorted, sorted) = (sorted(column(&reference, c)), sorted(column(&pooled, c)));
            let shift = quantile(&sorted, 0.5) - quantile(&ref_sorted, 0.5);
            worst_shift = worst_shift.max(shift.abs() / ref_sd.max(1e-12));
            let (low, high) = (quantile(&ref_sorted, 0.005), quantile(&ref_sorted, 0.995));
            let outside =
                sorted.iter().filter(|v| **v < low || **v > high).count() as f64 / sorted.len() as f64;
            worst_outside = worst_outside.max(outside);
            let ks = ks_distance(&column(&reference, c), &column(&pooled, c));
            worst_ks = worst_ks.max(ks);
            per.push(format!("{ks:.2}/{:.0}%", outside * 100.0));
        }
        println!(
            "| {burn_in}, {thinning}, {} | {:.1} | {:.0} | {worst_shift:.2} | {worst_ks:.2} | {:.0}% | {} |",
            per_sd.map_or("6, step-out".to_owned(), |k| format!("{k} sd, no step-out")),
            seconds * 1e3 / refits as f64,
            evaluations as f64 / refits as f64,
            worst_outside * 100.0,
            per.join(" ")
        );
    }
    let m = (chains * kept) as f64;
    let n = (reps * 10) as f64;
    println!(
        "\nKS distance two independent samples of these sizes exceed with probability 5%: {:.2}",
        1.358 * ((m + n) / (m * n)).sqrt()
    );
}
