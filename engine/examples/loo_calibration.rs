//! Leave-one-out calibration of the GP under input noise, with the paper's fixed nugget and
//! with the robust preset's learned observation noise (issue 10's diagnosis, docs/quality.md).
//!
//! Each repetition draws a design like a BO run's: n/2 uniform points, then n/2 points around
//! the five best of those (N(best, 0.05²) per coordinate, clipped to the cube). Each point's
//! observation is y = f(x + ε), ε ~ N(0, σ²) in unit-cube units and not clipped, recorded at
//! the intended x, as when the worker does not report the executed point. Both models are
//! fitted to the same data (slice-sampled hyperparameters, cold) and scored per observation
//! by the closed-form leave-one-out predictive ([`FactorizedGp::leave_one_out`]), mixed over
//! the hyperparameter samples:
//! - `LPD`: mean log predictive density of y_i (nats, the objective's units; higher is better);
//! - `sd z`, `|z| > 2`: spread of the standardized residuals (1 and ≈ 4.6% when calibrated);
//! - `RMSE g`: of the held-out mean against g(x_i) = E f(x_i + ε) (Monte Carlo, 256 draws),
//!   i.e. how well the model predicts the robust objective where it has data;
//! - `noise`: the model's observation-noise variance against the mean true Var_ε f(x_i + ε).
//!
//! ```text
//! cargo run --release -p robopt-engine --example loo_calibration -- [reps=5] [n=100] [problems=rkhs,michalewicz4,push4,rover4]
//! ```

use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use robopt_benchmarks::{Evaluator, Goal};
use robopt_engine::config::{AlgorithmSettings, Preset, StrategyKind};
use robopt_engine::gp::{fit_ensemble, GpEnsemble, ModelSettings};
use robopt_engine::rng::EngineRng;
use robopt_engine::space::UnitPoint;
use robopt_engine::strategy::{Dataset, Observation};
use std::collections::HashMap;

/// The protocol's input noise per problem (docs/results.md's settings).
fn sigma(problem: &str) -> f64 {
    match problem {
        "push4" => 0.01,
        _ => 0.02,
    }
}

/// f at a unit-cube point, oriented for minimization.
fn value(evaluator: &dyn Evaluator, unit: &[f64]) -> f64 {
    let x: Vec<f64> =
        unit.iter().zip(evaluator.parameters()).map(|(u, p)| p.lower + u * (p.upper - p.lower)).collect();
    let f = evaluator.evaluate(&x).expect("the benchmark evaluates every point");
    match evaluator.goal() {
        Goal::Minimize => f,
        Goal::Maximize => -f,
    }
}

/// Scores of one model on one dataset.
struct Scores {
    lpd: f64,
    z_sd: f64,
    z_over_2: f64,
    rmse_g: f64,
    noise: f64,
}

fn score(ensemble: &GpEnsemble, ys: &[f64], gs: &[f64]) -> Scores {
    let per_member: Vec<_> = ensemble.members().iter().map(|gp| gp.leave_one_out()).collect();
    let samples = per_member.len() as f64;
    let n = ys.len();
    let (mut lpd, mut zs, mut squared_g) = (0.0, Vec::with_capacity(n), 0.0);
    for i in 0..n {
        let means: Vec<f64> = per_member.iter().map(|loo| ys[i] - loo[i].residual).collect();
        let variances: Vec<f64> = per_member.iter().map(|loo| loo[i].variance).collect();
        let density: f64 = means
            .iter()
            .zip(&variances)
            .map(|(m, v)| (-(ys[i] - m).powi(2) / (2.0 * v)).exp() / (2.0 * std::f64::consts::PI * v).sqrt())
            .sum::<f64>()
            / samples;
        lpd += density.max(f64::MIN_POSITIVE).ln();
        let mean = means.iter().sum::<f64>() / samples;
        let second = means.iter().zip(&variances).map(|(m, v)| v + m * m).sum::<f64>() / samples;
        zs.push((ys[i] - mean) / (second - mean * mean).max(f64::MIN_POSITIVE).sqrt());
        squared_g += (mean - gs[i]).powi(2);
    }
    let z_mean = zs.iter().sum::<f64>() / n as f64;
    let scale = ensemble.transform().scale;
    let noise =
        ensemble.members().iter().map(|gp| gp.noise_variance()).sum::<f64>() / samples * scale * scale;
    Scores {
        lpd: lpd / n as f64,
        z_sd: (zs.iter().map(|z| (z - z_mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt(),
        z_over_2: zs.iter().filter(|z| z.abs() > 2.0).count() as f64 / n as f64,
        rmse_g: (squared_g / n as f64).sqrt(),
        noise,
    }
}

fn main() {
    let options: HashMap<String, String> = std::env::args()
        .skip(1)
        .filter_map(|a| a.split_once('=').map(|(k, v)| (k.into(), v.into())))
        .collect();
    let reps: u64 = options.get("reps").map_or(5, |v| v.parse().expect("reps"));
    let n: usize = options.get("n").map_or(100, |v| v.parse().expect("n"));
    let problems: Vec<String> = options
        .get("problems")
        .map_or("rkhs,michalewicz4,push4,rover4", String::as_str)
        .split(',')
        .map(str::to_owned)
        .collect();
    println!("| problem | σ | model | LPD | sd z | abs z > 2 | RMSE g | noise: model / true |");
    println!("|---|---|---|---|---|---|---|---|");
    for problem in &problems {
        let evaluator = robopt_benchmarks::get(problem).expect("a registered benchmark");
        let dim = evaluator.dimension();
        let sigma = sigma(problem);
        let noise = Normal::new(0.0, sigma).expect("σ > 0");
        let local = Normal::new(0.0, 0.05).expect("0.05 > 0");
        let mut totals: HashMap<&str, Vec<Scores>> = HashMap::new();
        let mut true_noise = 0.0;
        for rep in 0..reps {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1_000 + rep);
            let mut xs: Vec<Vec<f64>> =
                (0..n / 2).map(|_| (0..dim).map(|_| rng.random::<f64>()).collect()).collect();
            let mut first: Vec<(f64, usize)> =
                xs.iter().enumerate().map(|(i, x)| (value(&*evaluator, x), i)).collect();
            first.sort_by(|a, b| a.0.total_cmp(&b.0));
            let best: Vec<Vec<f64>> = first.iter().take(5).map(|&(_, i)| xs[i].clone()).collect();
            for k in 0..n - n / 2 {
                let centre = &best[k % best.len()];
                xs.push(centre.iter().map(|c| (c + local.sample(&mut rng)).clamp(0.0, 1.0)).collect());
            }
            let perturbed = |x: &[f64], rng: &mut rand_chacha::ChaCha8Rng| -> Vec<f64> {
                x.iter().map(|c| c + noise.sample(rng)).collect()
            };
            let ys: Vec<f64> = xs.iter().map(|x| value(&*evaluator, &perturbed(x, &mut rng))).collect();
            let (mut gs, mut spread) = (Vec::with_capacity(n), 0.0);
            for x in &xs {
                let draws: Vec<f64> = (0..256).map(|_| value(&*evaluator, &perturbed(x, &mut rng))).collect();
                let mean = draws.iter().sum::<f64>() / 256.0;
                spread += draws.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / 255.0;
                gs.push(mean);
            }
            true_noise += spread / n as f64;
            let data = Dataset {
                observations: xs
                    .iter()
                    .zip(&ys)
                    .map(|(x, &y)| Observation { x: UnitPoint(x.clone()), y, executed: None })
                    .collect(),
            };
            for (name, preset) in
                [("fixed nugget (paper)", Preset::Paper), ("learned noise (robust)", Preset::Robust)]
            {
                let mut settings = AlgorithmSettings::defaults(preset, StrategyKind::UboBoltz, dim);
                settings.input_noise = vec![sigma; dim];
                let model = ModelSettings::from_algorithm(&settings);
                let fit =
                    fit_ensemble(&data, dim, &model, None, &mut EngineRng::seed_from_u64(rep)).expect("fit");
                totals.entry(name).or_default().push(score(&fit, &ys, &gs));
            }
            eprintln!("{problem}: repetition {} of {reps} done", rep + 1);
        }
        for name in ["fixed nugget (paper)", "learned noise (robust)"] {
            let runs = &totals[name];
            let mean = |f: fn(&Scores) -> f64| runs.iter().map(f).sum::<f64>() / runs.len() as f64;
            println!(
                "| {problem} | {sigma} | {name} | {:.3} | {:.2} | {:.1}% | {:.4} | {:.2e} / {:.2e} |",
                mean(|s| s.lpd),
                mean(|s| s.z_sd),
                100.0 * mean(|s| s.z_over_2),
                mean(|s| s.rmse_g),
                mean(|s| s.noise),
                true_noise / reps as f64
            );
        }
    }
}
