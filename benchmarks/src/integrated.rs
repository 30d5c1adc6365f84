//! The integrated outcome g(x) = E_ε[f(x + ε)], the metric of the paper's experiments
//! (docs/design.md §6.3): the value a robot commanded to x really gets on average when it
//! executes x + ε, ε ~ N(0, σ²I) in unit-cube units.
//!
//! It is estimated by Monte Carlo over a [`Perturbations`] set drawn once per repetition and
//! shared by every method (common random numbers), so that methods are compared on the same
//! noise and the comparison's variance is the methods', not the estimator's. Perturbed points
//! are not clipped to the box: the robot really does leave it.

use crate::evaluator::{EvalError, Evaluator};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// Fixed input perturbations ε_j in unit-cube units (one row per sample).
#[derive(Debug, Clone, PartialEq)]
pub struct Perturbations {
    offsets: Vec<Vec<f64>>,
}

impl Perturbations {
    /// Draws `n_samples` perturbations ε ~ N(0, σ²I) of dimension `dim` from `seed`
    /// (ChaCha8, portable), so a repetition's metric is reproducible.
    pub fn draw(dim: usize, sigma: f64, n_samples: usize, seed: u64) -> Result<Self, EvalError> {
        if !(sigma.is_finite() && sigma >= 0.0) {
            return Err(EvalError::Config(format!("input noise σ = {sigma} must be finite and ≥ 0")));
        }
        if n_samples == 0 {
            return Err(EvalError::Config("the integrated outcome needs at least one sample".into()));
        }
        let normal = Normal::new(0.0, sigma)
            .map_err(|err| EvalError::Config(format!("input noise σ = {sigma}: {err}")))?;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let offsets = (0..n_samples).map(|_| (0..dim).map(|_| normal.sample(&mut rng)).collect()).collect();
        Ok(Self { offsets })
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.offsets.len()
    }

    /// Whether there are no samples (never, for a drawn set).
    pub fn is_empty(&self) -> bool {
        self.offsets.is_empty()
    }
}

/// A Monte Carlo estimate of g(x).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IntegratedOutcome {
    /// Sample mean of f(x + ε_j): the estimate of g(x), in the evaluator's units and goal.
    pub mean: f64,
    /// Sample standard deviation of f(x + ε_j): how much the outcome varies under the noise.
    pub std_dev: f64,
}

/// Estimates g(x) for `x` in the evaluator's original units: the mean of
/// f(x + ε_j ⊙ (upper − lower)) over `perturbations`.
pub fn integrated_outcome(
    evaluator: &dyn Evaluator,
    x: &[f64],
    perturbations: &Perturbations,
) -> Result<IntegratedOutcome, EvalError> {
    let parameters = evaluator.parameters();
    if x.len() != parameters.len() {
        return Err(EvalError::Config(format!(
            "{} takes {} parameters, got {}",
            evaluator.name(),
            parameters.len(),
            x.len()
        )));
    }
    let points: Vec<Vec<f64>> = perturbations
        .offsets
        .iter()
        .map(|eps| {
            x.iter()
                .zip(eps)
                .zip(parameters)
                .map(|((&xi, &ei), parameter)| xi + ei * parameter.range())
                .collect()
        })
        .collect();
    let values = evaluator.evaluate_batch(&points).into_iter().collect::<Result<Vec<f64>, EvalError>>()?;
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let variance = if values.len() > 1 {
        values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    Ok(IntegratedOutcome { mean, std_dev: variance.sqrt() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::evaluator::{Goal, Parameter};

    /// f(z) = Σ_i a_i (z_i − c_i)²: under z = x + σ·r_i·ε_i its expectation is exactly
    /// f(x) + Σ_i a_i (σ r_i)².
    struct Quadratic {
        parameters: Vec<Parameter>,
        centre: Vec<f64>,
        weights: Vec<f64>,
    }

    impl Evaluator for Quadratic {
        fn name(&self) -> &str {
            "quadratic"
        }
        fn description(&self) -> &str {
            "test quadratic"
        }
        fn parameters(&self) -> &[Parameter] {
            &self.parameters
        }
        fn goal(&self) -> Goal {
            Goal::Minimize
        }
        fn evaluate(&self, z: &[f64]) -> Result<f64, EvalError> {
            Ok(z.iter().zip(&self.centre).zip(&self.weights).map(|((z, c), a)| a * (z - c) * (z - c)).sum())
        }
    }

    fn quadratic() -> Quadratic {
        Quadratic {
            parameters: vec![
                Parameter::new("a", 0.0, 1.0),
                Parameter::new("b", -5.0, 5.0),
                Parameter::new("c", 1.0, 30.0),
            ],
            centre: vec![0.3, 1.0, 10.0],
            weights: vec![2.0, 0.5, 0.01],
        }
    }

    #[test]
    fn the_estimate_matches_the_closed_form_expectation_of_a_quadratic() {
        let f = quadratic();
        let x = [0.6, -2.0, 20.0];
        let sigma = 0.05;
        let exact = f.evaluate(&x).expect("value")
            + f.parameters.iter().zip(&f.weights).map(|(p, a)| a * (sigma * p.range()).powi(2)).sum::<f64>();
        let perturbations = Perturbations::draw(3, sigma, 20_000, 11).expect("draw");
        let estimate = integrated_outcome(&f, &x, &perturbations).expect("estimate");
        let standard_error = estimate.std_dev / (perturbations.len() as f64).sqrt();
        assert!(
            (estimate.mean - exact).abs() < 4.0 * standard_error,
            "estimate {} vs exact {exact} (SE {standard_error})",
            estimate.mean
        );
        // The noise really moved the outcome: the estimate is far from f(x) itself.
        assert!((estimate.mean - f.evaluate(&x).expect("value")).abs() > 10.0 * standard_error);
    }

    #[test]
    fn common_random_numbers_make_the_metric_reproducible_and_zero_noise_is_exact() {
        let f = quadratic();
        let x = [0.1, 0.0, 5.0];
        let a = integrated_outcome(&f, &x, &Perturbations::draw(3, 0.02, 100, 5).expect("draw")).expect("g");
        let b = integrated_outcome(&f, &x, &Perturbations::draw(3, 0.02, 100, 5).expect("draw")).expect("g");
        let c = integrated_outcome(&f, &x, &Perturbations::draw(3, 0.02, 100, 6).expect("draw")).expect("g");
        assert_eq!(a, b);
        assert_ne!(a, c);
        let exact =
            integrated_outcome(&f, &x, &Perturbations::draw(3, 0.0, 10, 5).expect("draw")).expect("g");
        approx::assert_relative_eq!(exact.mean, f.evaluate(&x).expect("value"), max_relative = 1e-12);
        approx::assert_abs_diff_eq!(exact.std_dev, 0.0, epsilon = 1e-12);
    }

    #[test]
    fn rkhs_integrated_optima_match_the_spec_values() {
        // docs/design.md §5.3: at σ = 0.02 the safe optimum x ≈ 0.077 has g ≈ 4.853 while
        // the global maximum 0.89236 has g ≈ 3.52; at σ = 0.015, x ≈ 0.0775 has g ≈ 4.902.
        let rkhs = crate::get("rkhs").expect("registered");
        for (x, sigma, expected, rounding) in
            [(0.077, 0.02, 4.853, 0.0005), (0.89236, 0.02, 3.52, 0.005), (0.0775, 0.015, 4.902, 0.0005)]
        {
            let perturbations = Perturbations::draw(1, sigma, 40_000, 3).expect("draw");
            let g = integrated_outcome(rkhs.as_ref(), &[x], &perturbations).expect("g");
            let tolerance = 4.0 * g.std_dev / (perturbations.len() as f64).sqrt() + rounding;
            assert!((g.mean - expected).abs() < tolerance, "g({x}) = {} vs {expected} ± {tolerance}", g.mean);
        }
    }

    #[test]
    fn bad_arguments_are_errors_not_panics() {
        let f = quadratic();
        assert!(Perturbations::draw(3, f64::NAN, 10, 0).is_err());
        assert!(Perturbations::draw(3, 0.1, 0, 0).is_err());
        let p = Perturbations::draw(3, 0.1, 10, 0).expect("draw");
        assert!(integrated_outcome(&f, &[0.0, 0.0], &p).is_err());
    }
}
