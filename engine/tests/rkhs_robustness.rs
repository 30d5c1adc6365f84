//! Behaviour test: on the 1-D RKHS function with input noise, the recommendations of UBO and
//! UBO_BOLTZ land in the safe (broad) basin more often than plain BO's, which is drawn to the
//! narrow global peak (docs/design.md §5.3; the paper's Fig. on RKHS).
//!
//! Protocol as docs/design.md §4.12: 5 Sobol points, then 40 model-based evaluations, the noise
//! ε ~ N(0, 0.02²) applied to the *executed* point while the data are stored at the intended
//! point; a refit (paper settings: Spartan kernel, slice sampling with 100 burn-in sweeps and
//! 10 samples, warm-started) before every proposal; the greedy search and `force_jump` at
//! their defaults. Eight seeds; the noise stream is shared by all methods for a seed
//! (common random numbers). Release-only: about 35 s on this machine.
//!
//! The safe basin is where the robust value g(x) = E f(x + ε) beats the best g reachable
//! near the narrow peak; the test also checks that their mean g is higher than BO's.

use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use robopt_engine::config::{AlgorithmSettings, StrategyKind};
use robopt_engine::rng::{stage_rng, EngineRng, Stage};
use robopt_engine::space::UnitPoint;
use robopt_engine::space::{Parameter, ParameterKind, Scale, SearchSpace};
use robopt_engine::strategy::{build_strategy, Dataset, Observation, ProposalContext, Recommendation};

/// The RKHS function of Assael, Wang & de Freitas (2014), copied from docs/design.md §5.3
/// (the authors' `python/rkhs.py`); maximized.
fn rkhs(x: f64) -> f64 {
    const S: [f64; 5] = [0.1, 0.15, 0.08, 0.3, 0.4];
    const A: [f64; 5] = [4.0, -1.0, 2.0, -2.0, 1.0];
    const T: [f64; 14] = [0.8, 0.85, 0.9, 0.95, 0.92, 0.74, 0.91, 0.89, 0.79, 0.88, 0.86, 0.96, 0.99, 0.82];
    const B: [f64; 14] = [3.0, 4.0, 2.0, 1.0, -1.0, 2.0, 2.0, 3.0, 3.0, 2.0, -1.0, -2.0, 4.0, -3.0];
    let broad: f64 =
        S.iter().zip(A).map(|(s, a)| a * (-(x - s).powi(2) / (2.0 * 0.1f64.powi(2))).exp()).sum();
    let narrow: f64 =
        T.iter().zip(B).map(|(t, b)| b * (-(x - t).powi(2) / (2.0 * 0.01f64.powi(2))).exp()).sum();
    broad + narrow
}

const INPUT_NOISE: f64 = 0.02;
const INITIAL: usize = 5;
const EVALUATIONS: usize = 40;

/// The integrated (robust) outcome g(x) = E[f(x + ε)], by a fixed 1000-point quadrature of
/// the noise (midpoints of the normal quantiles).
fn integrated(x: f64) -> f64 {
    let n = 1000;
    (0..n)
        .map(|i| {
            let p = (i as f64 + 0.5) / n as f64;
            rkhs(x + INPUT_NOISE * standard_normal_quantile(p))
        })
        .sum::<f64>()
        / n as f64
}

/// Φ⁻¹(p) by bisection on the complementary error function (accurate to 1e-12; only used
/// for the reference integral).
fn standard_normal_quantile(p: f64) -> f64 {
    let (mut lo, mut hi) = (-10.0f64, 10.0f64);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        let cdf = 0.5 * libm::erfc(-mid / std::f64::consts::SQRT_2);
        if cdf < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Runs one study and returns the final recommendation's point.
fn run(kind: StrategyKind, seed: u64) -> f64 {
    let mut settings = AlgorithmSettings::paper_defaults(kind, 1);
    settings.input_noise = vec![INPUT_NOISE];
    settings.initial_trials = INITIAL as u32;
    settings.seed = seed;
    let space = SearchSpace::new(vec![Parameter {
        name: "x".into(),
        kind: ParameterKind::Double { min: 0.0, max: 1.0, scale: Scale::Linear },
    }])
    .expect("valid space");
    let strategy = build_strategy(&settings, &space).expect("strategy");
    // The execution noise has its own stream, shared by every method for this seed.
    let mut noise_rng = EngineRng::seed_from_u64(seed + 1000);
    let noise = Normal::new(0.0, INPUT_NOISE).expect("valid normal");
    let mut data = Dataset::default();
    let mut warm = None;
    for trial in 0..INITIAL + EVALUATIONS {
        let n = trial as u64;
        let model = strategy.fit(&data, warm.as_ref(), &mut stage_rng(seed, n, Stage::Fit, 0)).expect("fit");
        warm = model.warm_start();
        let ctx = ProposalContext { next_trial_index: n, pending: &[] };
        let x = model.propose(&ctx, 1, &mut stage_rng(seed, n, Stage::Propose, 0)).expect("propose")[0].0[0];
        let executed = x + noise.sample(&mut noise_rng);
        data.observations.push(Observation { x: UnitPoint(vec![x]), y: -rkhs(executed), executed: None });
    }
    let n = data.observations.len() as u64;
    let model = strategy.fit(&data, warm.as_ref(), &mut stage_rng(seed, n, Stage::Fit, 0)).expect("fit");
    let Recommendation { index, .. } = model.recommend().expect("a recommendation");
    data.observations[index].x.0[0]
}

#[test]
fn the_reference_function_matches_the_spec() {
    // docs/design.md §8 and §5.3.
    assert!((rkhs(0.5) - 0.335_309_949).abs() < 1e-8);
    assert!((rkhs(0.077) - 4.967_609_764).abs() < 1e-8);
    assert!((integrated(0.077) - 4.853).abs() < 5e-3, "g(0.077) = {}", integrated(0.077));
    assert!((integrated(0.89236) - 3.52).abs() < 0.05, "g(0.892) = {}", integrated(0.89236));
}

#[test]
#[cfg_attr(debug_assertions, ignore = "24 full optimization runs; run with --release")]
fn ubo_recommends_the_safe_basin_more_often_than_bo() {
    // The safe basin: the broad hill around x ≈ 0.077 where the robust value g beats the
    // best g anywhere near the narrow global peak (≈ 3.52 at σ = 0.02).
    let best_near_peak =
        (0..=3000).map(|i| integrated(0.7 + 0.3 * i as f64 / 3000.0)).fold(f64::MIN, f64::max);
    assert!((best_near_peak - 3.55).abs() < 0.1, "best g near the narrow peak {best_near_peak}");
    let in_safe_basin = |x: f64| x < 0.3 && integrated(x) > best_near_peak;
    let seeds = 0..8u64;
    let mut safe = [0usize; 3];
    let mut robust_value = [0.0f64; 3];
    for seed in seeds.clone() {
        for (slot, kind) in
            [StrategyKind::Ubo, StrategyKind::Bo, StrategyKind::UboBoltz].into_iter().enumerate()
        {
            let x = run(kind, seed);
            let g = integrated(x);
            eprintln!("seed {seed} {:>3}: recommends x = {x:.4}, g(x) = {g:.3}", kind.name());
            safe[slot] += usize::from(in_safe_basin(x));
            robust_value[slot] += g / seeds.clone().count() as f64;
        }
    }
    eprintln!(
        "safe-basin recommendations: UBO {} BO {} UBO_BOLTZ {}; mean g: UBO {:.3} BO {:.3} UBO_BOLTZ {:.3}",
        safe[0], safe[1], safe[2], robust_value[0], robust_value[1], robust_value[2]
    );
    // UBO_BOLTZ (the default strategy) is held to the same bar.
    assert!(safe[2] > safe[1], "UBO_BOLTZ {} vs BO {} recommendations in the safe basin", safe[2], safe[1]);
    assert!(
        robust_value[2] > robust_value[1],
        "mean robust value UBO_BOLTZ {} vs BO {}",
        robust_value[2],
        robust_value[1]
    );
    assert!(safe[0] > safe[1], "UBO {} vs BO {} recommendations in the safe basin", safe[0], safe[1]);
    assert!(
        robust_value[0] > robust_value[1],
        "mean robust value UBO {} vs BO {}",
        robust_value[0],
        robust_value[1]
    );
}
