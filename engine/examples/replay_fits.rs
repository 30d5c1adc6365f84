//! Replays a study's sequence of hyperparameter refits on its recorded data, to see whether
//! warm-started chains get stuck in a low-density region of the hyperparameter posterior
//! (docs/performance.md, "The refit").
//!
//! `cargo run --release -p robopt-engine --example replay_fits -- FILE DIM N0 B1,B2,.. CHAINS`
//!
//! FILE has one observation per line, in trial order: `y x_1 .. x_d e_1 .. e_d` (intended and
//! executed unit-cube points; give x again when the executed point is unknown). From N0 to
//! the last observation, every chain refits after each new observation, warm-started from its
//! previous fit with B burn-in sweeps (robust preset otherwise). Every 5 observations it prints
//! the log posterior density of each chain's last kept sample next to the density at the MAP
//! (found from the prior means, as a cold start would), and each chain's learned log noise.

use rand::SeedableRng;
use robopt_engine::config::{AlgorithmSettings, OutputScaling, StrategyKind};
use robopt_engine::gp::{fit_ensemble, ModelSettings, OutputTransform};
use robopt_engine::hyper::{maximize_posterior, HyperTarget, MapSettings};
use robopt_engine::kernel::PointSet;
use robopt_engine::mcmc::CoordinateTarget;
use robopt_engine::rng::EngineRng;
use robopt_engine::space::UnitPoint;
use robopt_engine::strategy::{Dataset, Observation, WarmStart};

fn read(path: &str, dim: usize) -> Dataset {
    let text = std::fs::read_to_string(path).expect("FILE");
    let observations = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|line| {
            let v: Vec<f64> = line.split_whitespace().map(|t| t.parse().expect("number")).collect();
            assert_eq!(v.len(), 1 + 2 * dim, "each line is y, {dim} intended and {dim} executed coordinates");
            Observation {
                y: v[0],
                x: UnitPoint(v[1..=dim].to_vec()),
                executed: Some(UnitPoint(v[dim + 1..].to_vec())),
            }
        })
        .collect();
    Dataset { observations }
}

/// The hyperparameter target the fit samples, for the data as the model places it.
fn target(data: &Dataset, dim: usize, model: &ModelSettings, at: &[f64]) -> HyperTarget {
    let rows: Vec<Vec<f64>> = data.observations.iter().map(|o| o.model_point().0.clone()).collect();
    let points = PointSet::from_rows(dim, rows.iter().map(Vec::as_slice)).expect("points");
    let ys: Vec<f64> = data.observations.iter().map(|o| o.y).collect();
    let transform = OutputTransform::fit(OutputScaling::Standardize, &ys);
    let residual = ys.iter().map(|&y| transform.to_model(y) - transform.prior_mean).collect();
    HyperTarget::new(model.layout(dim), points, residual, at)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    assert!(args.len() == 6, "usage: replay_fits FILE DIM N0 B1,B2,.. CHAINS");
    let dim: usize = args[2].parse().expect("DIM");
    let n0: usize = args[3].parse().expect("N0");
    let burn_ins: Vec<usize> = args[4].split(',').map(|b| b.parse().expect("B")).collect();
    let chains: u64 = args[5].parse().expect("CHAINS");
    let data = read(&args[1], dim);
    let model =
        ModelSettings::from_algorithm(&AlgorithmSettings::robust_defaults(StrategyKind::UboBoltz, dim));
    let prefix = |n: usize| Dataset { observations: data.observations[..n].to_vec() };
    let noise_index = model.layout(dim).len() - 1;

    let mut warm: Vec<Vec<WarmStart>> = burn_ins
        .iter()
        .map(|_| {
            (0..chains)
                .map(|c| {
                    fit_ensemble(&prefix(n0), dim, &model, None, &mut EngineRng::seed_from_u64(c))
                        .expect("first fit")
                        .warm_start()
                })
                .collect()
        })
        .collect();
    let header: Vec<String> =
        burn_ins.iter().map(|b| format!("B = {b}: ln p − ln p(MAP) (ln σ_n²) per chain")).collect();
    println!("| n | ln p(MAP) | {} |", header.join(" | "));
    println!("|---|---|{}", "---|".repeat(burn_ins.len()));
    for n in n0 + 1..=data.observations.len() {
        let data_n = prefix(n);
        for (per_chain, &burn_in) in warm.iter_mut().zip(&burn_ins) {
            let settings = ModelSettings { warm_burn_in_sweeps: burn_in, ..model.clone() };
            for (c, chain) in per_chain.iter_mut().enumerate() {
                let mut rng = EngineRng::seed_from_u64(1_000 * n as u64 + c as u64);
                let fit = fit_ensemble(&data_n, dim, &settings, Some(chain), &mut rng).expect("refit");
                *chain = fit.warm_start();
            }
        }
        if n % 5 != 0 && n != data.observations.len() {
            continue;
        }
        let prior_means = model.layout(dim).prior().means;
        let mut map_target = target(&data_n, dim, &model, &prior_means);
        let map = maximize_posterior(
            &mut map_target,
            None,
            &MapSettings::default(),
            &mut EngineRng::seed_from_u64(9),
        );
        let map_log_p = target(&data_n, dim, &model, &map).log_density();
        let cells: Vec<String> = warm
            .iter()
            .map(|per_chain| {
                per_chain
                    .iter()
                    .map(|w| {
                        let last = w.hyperparameter_samples.last().expect("a sample");
                        let log_p = target(&data_n, dim, &model, last).log_density();
                        format!("{:.1} ({:.1})", log_p - map_log_p, last[noise_index])
                    })
                    .collect::<Vec<_>>()
                    .join(", ")
            })
            .collect();
        println!("| {n} | {map_log_p:.1} | {} |", cells.join(" | "));
    }
}
