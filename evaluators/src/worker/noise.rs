//! Simulated input noise, as the paper runs its experiments: the robot is told x but
//! executes x + ε, ε ~ N(0, σ²I) in unit-cube units of the evaluator's bounds, not clipped
//! (docs/design.md §5.1). The trial is reported for x, with x + ε as its `executed_parameters`.

use crate::evaluator::{EvalError, Parameter};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

/// The RNG of the worker: a named, portable algorithm, so a seeded run draws the same noise
/// on every platform.
pub type WorkerRng = rand_chacha::ChaCha8Rng;

/// The input-noise RNG of pull loop `slot` for run seed `seed`: one ChaCha stream per slot,
/// so loops draw independent noise and each is reproducible on its own.
pub fn slot_rng(seed: u64, slot: usize) -> WorkerRng {
    let mut rng = WorkerRng::seed_from_u64(seed);
    rng.set_stream(slot as u64);
    rng
}

/// `x + ε ⊙ (upper − lower)` with ε_i ~ N(0, σ²) drawn from `rng`, in original units and not
/// clipped to the bounds (the paper's simulated actuation noise). σ = 0 returns `x` and draws
/// nothing. σ must be finite and non-negative.
pub fn perturb<R: Rng + ?Sized>(
    x: &[f64],
    parameters: &[Parameter],
    sigma: f64,
    rng: &mut R,
) -> Result<Vec<f64>, EvalError> {
    if !(sigma.is_finite() && sigma >= 0.0) {
        return Err(EvalError::Config(format!("input noise σ = {sigma} must be finite and ≥ 0")));
    }
    if sigma == 0.0 {
        return Ok(x.to_vec());
    }
    let normal = Normal::new(0.0, sigma)
        .map_err(|_| EvalError::Config(format!("input noise σ = {sigma} must be finite and ≥ 0")))?;
    Ok(x.iter().zip(parameters).map(|(&xi, parameter)| xi + normal.sample(rng) * parameter.range()).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn noise_is_scaled_by_each_parameters_range_and_has_the_requested_spread() {
        let parameters = [Parameter::new("a", 0.0, 1.0), Parameter::new("b", 1.0, 30.0)];
        let mut rng = slot_rng(7, 0);
        let n = 20_000;
        let mut sums = [0.0; 2];
        let mut squares = [0.0; 2];
        for _ in 0..n {
            let executed = perturb(&[0.5, 10.0], &parameters, 0.02, &mut rng).unwrap();
            for axis in 0..2 {
                let offset = executed[axis] - [0.5, 10.0][axis];
                sums[axis] += offset;
                squares[axis] += offset * offset;
            }
        }
        for (axis, range) in [1.0, 29.0].into_iter().enumerate() {
            let mean = sums[axis] / n as f64;
            let std = (squares[axis] / n as f64 - mean * mean).sqrt();
            // Standard error of the std estimate is σ/√(2n) ≈ 0.5 %; allow 3 %.
            assert_relative_eq!(std, 0.02 * range, max_relative = 0.03);
            assert!(mean.abs() < 4.0 * 0.02 * range / (n as f64).sqrt(), "axis {axis} mean {mean}");
        }
    }

    #[test]
    fn noise_is_not_clipped_to_the_bounds() {
        let parameters = [Parameter::new("a", 0.0, 1.0)];
        let mut rng = slot_rng(1, 0);
        let outside = (0..1000).any(|_| perturb(&[0.0], &parameters, 0.1, &mut rng).unwrap()[0] < 0.0);
        assert!(outside, "about half the draws at the lower bound must leave the box");
    }

    #[test]
    fn zero_sigma_is_the_identity_and_bad_sigma_is_an_error() {
        let parameters = [Parameter::new("a", 0.0, 1.0)];
        let mut rng = slot_rng(1, 0);
        assert_eq!(perturb(&[0.3], &parameters, 0.0, &mut rng).unwrap(), vec![0.3]);
        assert!(perturb(&[0.3], &parameters, -0.1, &mut rng).is_err());
        assert!(perturb(&[0.3], &parameters, f64::NAN, &mut rng).is_err());
    }

    #[test]
    fn slots_draw_reproducible_and_distinct_streams() {
        let draw = |seed, slot| {
            let mut rng = slot_rng(seed, slot);
            (0..4).map(|_| rng.random::<u64>()).collect::<Vec<_>>()
        };
        assert_eq!(draw(42, 3), draw(42, 3));
        assert_ne!(draw(42, 3), draw(42, 4));
        assert_ne!(draw(42, 3), draw(43, 3));
    }
}
