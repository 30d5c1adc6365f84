//! The scaled unscented transform (docs/design.md §4.6): 2d + 1 sigma points and weights that
//! integrate any polynomial of degree ≤ 3 exactly under the input-noise Gaussian
//! N(x̄, Σ), Σ = diag(σ²). UEI and the unscented outcome ĝ are weighted sums over them.
//!
//! X₀ = x̄ and X_{±i} = x̄ ± (√((d+γ)Σ))_i, the i-th column of the Cholesky factor, which for a
//! diagonal Σ is √(d+γ)·σ_i·e_i. Weights w₀ = γ/(d+γ), w_i = 1/(2(d+γ)). The variant fixes
//! d + γ: α²(2d + κ) for the paper, α²(d + κ) for van der Merwe (the authors' code), whose
//! w₀ = 0 at α = 1, κ = 0. Sigma points are deliberately not clipped to the cube: the GP is
//! defined everywhere, and clipping would bias ĝ toward the boundary.

use crate::config::{AlgorithmSettings, UnscentedVariant};
use crate::space::SearchSpace;
use crate::EngineError;

/// Sigma-point offsets and weights for one input-noise covariance. Built once per study; the
/// acquisitions add the offsets to every candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct UnscentedTransform {
    dim: usize,
    /// d + γ, the squared spread of the sigma points in units of σ.
    spread: f64,
    /// The canonical 2d + 1 points: offsets (`(2d+1) × d`, row-major; row 0 is x̄) and weights.
    offsets: Vec<f64>,
    weights: Vec<f64>,
    /// The same rule with coincident points merged and zero weights dropped: what the
    /// acquisitions evaluate. Equal to the canonical rule whenever every σ_i > 0 and w₀ ≠ 0.
    compact_offsets: Vec<f64>,
    compact_weights: Vec<f64>,
    /// Categorical blocks (one-hot axes) rounded to a vertex in every point written, so the
    /// acquisition scores the value a proposal will run with ([`crate::space`]).
    categorical_blocks: Vec<std::ops::Range<usize>>,
}

impl UnscentedTransform {
    /// The trivial rule (one point, weight 1) for studies without input noise, under which
    /// UEI is plain EI and ĝ the posterior mean.
    pub fn identity(dim: usize) -> Self {
        Self {
            dim,
            spread: dim as f64,
            offsets: vec![0.0; dim],
            weights: vec![1.0],
            compact_offsets: vec![0.0; dim],
            compact_weights: vec![1.0],
            categorical_blocks: Vec::new(),
        }
    }

    /// The rule for input-noise standard deviations `input_noise` (unit-cube units, one per
    /// dimension, 0 allowed) with spread α, κ and the given variant. Rejects non-finite or
    /// negative values and α, κ for which d + γ ≤ 0 (no real sigma points).
    pub fn new(
        input_noise: &[f64],
        alpha: f64,
        kappa: f64,
        variant: UnscentedVariant,
    ) -> Result<Self, EngineError> {
        let dim = input_noise.len();
        if dim == 0 {
            return Err(EngineError::InvalidSetting("the unscented transform needs d ≥ 1".into()));
        }
        if let Some(bad) = input_noise.iter().find(|s| !(s.is_finite() && **s >= 0.0)) {
            return Err(EngineError::InvalidSetting(format!(
                "input noise must be a finite standard deviation ≥ 0, got {bad}"
            )));
        }
        if !(alpha.is_finite() && alpha > 0.0 && kappa.is_finite()) {
            return Err(EngineError::InvalidSetting(format!(
                "unscented alpha must be finite and > 0 and kappa finite, got alpha = {alpha}, kappa = {kappa}"
            )));
        }
        let d = dim as f64;
        let spread = match variant {
            UnscentedVariant::Paper => alpha * alpha * (2.0 * d + kappa),
            UnscentedVariant::VanDerMerwe => alpha * alpha * (d + kappa),
            UnscentedVariant::Cubature5 => return Ok(Self::cubature5(input_noise)),
            // The model predicts g itself (`kernel::NoiseIntegral`): nothing left to integrate.
            UnscentedVariant::Exact => return Ok(Self::identity(dim)),
        };
        if !(spread > 0.0 && spread.is_finite()) {
            return Err(EngineError::InvalidSetting(format!(
                "unscented alpha = {alpha}, kappa = {kappa} give d + γ = {spread} ≤ 0 for d = {dim}"
            )));
        }
        let gamma = spread - d;
        let n_points = 2 * dim + 1;
        let mut offsets = vec![0.0; n_points * dim];
        let mut weights = vec![1.0 / (2.0 * spread); n_points];
        weights[0] = gamma / spread;
        for (axis, &sigma) in input_noise.iter().enumerate() {
            let step = spread.sqrt() * sigma;
            offsets[(1 + 2 * axis) * dim + axis] = step;
            offsets[(2 + 2 * axis) * dim + axis] = -step;
        }

        // Axes without noise put both their points on x̄: fold their weight into the centre.
        let mut centre_weight = weights[0];
        let mut compact_offsets = Vec::with_capacity(n_points * dim);
        let mut compact_weights = Vec::with_capacity(n_points);
        compact_offsets.extend(std::iter::repeat_n(0.0, dim));
        compact_weights.push(0.0);
        for (axis, &sigma) in input_noise.iter().enumerate() {
            for point in [1 + 2 * axis, 2 + 2 * axis] {
                if sigma > 0.0 {
                    compact_offsets.extend_from_slice(&offsets[point * dim..(point + 1) * dim]);
                    compact_weights.push(weights[point]);
                } else {
                    centre_weight += weights[point];
                }
            }
        }
        if centre_weight.abs() < 1e-15 {
            compact_offsets.drain(..dim);
            compact_weights.remove(0);
        } else {
            compact_weights[0] = centre_weight;
        }
        Ok(Self {
            dim,
            spread,
            offsets,
            weights,
            compact_offsets,
            compact_weights,
            categorical_blocks: Vec::new(),
        })
    }

    /// Stroud's degree-5 rule for N(x̄, diag σ²) (see [`UnscentedVariant::Cubature5`]):
    /// weights 2/(d+2) at the centre, (4 − d)/(2(d+2)²) on the 2d axis points at distance
    /// √(d+2)·σ_i, and 1/(d+2)² on the 2d(d − 1) points ±√((d+2)/2)·(σ_i e_i ± σ_j e_j).
    /// At d = 4 the axis weights vanish (25 points are evaluated); above it they are negative.
    /// `input_noise` must already be validated.
    fn cubature5(input_noise: &[f64]) -> Self {
        let dim = input_noise.len();
        let d = dim as f64;
        let axis = (d + 2.0).sqrt();
        let pair = ((d + 2.0) / 2.0).sqrt();
        let mut offsets = vec![0.0; dim];
        let mut weights = vec![2.0 / (d + 2.0)];
        for (i, &sigma) in input_noise.iter().enumerate() {
            for sign in [1.0, -1.0] {
                let mut point = vec![0.0; dim];
                point[i] = sign * axis * sigma;
                offsets.extend_from_slice(&point);
                weights.push((4.0 - d) / (2.0 * (d + 2.0) * (d + 2.0)));
            }
        }
        for i in 0..dim {
            for j in i + 1..dim {
                for (si, sj) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                    let mut point = vec![0.0; dim];
                    point[i] = si * pair * input_noise[i];
                    point[j] = sj * pair * input_noise[j];
                    offsets.extend_from_slice(&point);
                    weights.push(1.0 / ((d + 2.0) * (d + 2.0)));
                }
            }
        }
        // Merge coincident points (axes without noise) and drop zero weights.
        let mut compact_offsets: Vec<f64> = Vec::new();
        let mut compact_weights: Vec<f64> = Vec::new();
        for (point, &weight) in offsets.chunks_exact(dim).zip(&weights) {
            match compact_offsets.chunks_exact(dim).position(|q| q == point) {
                Some(k) => compact_weights[k] += weight,
                None => {
                    compact_offsets.extend_from_slice(point);
                    compact_weights.push(weight);
                }
            }
        }
        let mut k = 0;
        while k < compact_weights.len() {
            if compact_weights[k].abs() < 1e-15 {
                compact_weights.remove(k);
                compact_offsets.drain(k * dim..(k + 1) * dim);
            } else {
                k += 1;
            }
        }
        Self {
            dim,
            spread: d + 2.0,
            offsets,
            weights,
            compact_offsets,
            compact_weights,
            categorical_blocks: Vec::new(),
        }
    }

    /// The rule a study's settings ask for: [`Self::identity`] without input noise, else
    /// [`Self::new`] with its σ, α, κ and variant.
    pub fn from_settings(settings: &AlgorithmSettings) -> Result<Self, EngineError> {
        let rule = if settings.has_input_noise() {
            Self::new(
                &settings.input_noise,
                settings.unscented_alpha,
                settings.unscented_kappa,
                settings.unscented_variant,
            )?
        } else {
            Self::identity(settings.input_noise.len())
        };
        Ok(rule.with_categorical_blocks(settings.categorical_blocks.clone()))
    }

    /// Input dimension d.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// d + γ: sigma points sit at √(d+γ)·σ_i from x̄.
    pub fn spread(&self) -> f64 {
        self.spread
    }

    /// The canonical 2d + 1 weights (w₀ first, then +e₁, −e₁, +e₂, …); they sum to 1.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// Offset of canonical sigma point `point` from x̄ (length d).
    pub fn offset(&self, point: usize) -> &[f64] {
        &self.offsets[point * self.dim..(point + 1) * self.dim]
    }

    /// Number of points the acquisitions actually evaluate (coincident points merged,
    /// zero weights dropped).
    pub fn n_points(&self) -> usize {
        self.compact_weights.len()
    }

    /// Weights of the evaluated points, in the order of [`Self::write_points`].
    pub fn point_weights(&self) -> &[f64] {
        &self.compact_weights
    }

    /// Whether some weight is negative (α < 1/√2 for the paper rule): sums over the points
    /// then cannot be taken in log space.
    pub fn has_negative_weights(&self) -> bool {
        self.compact_weights.iter().any(|&w| w < 0.0)
    }

    /// Writes the evaluated sigma points of `centre` (length d) into `out`
    /// (`n_points() × d`, row-major).
    pub fn write_points(&self, centre: &[f64], out: &mut [f64]) {
        for (row, offset) in out.chunks_exact_mut(self.dim).zip(self.compact_offsets.chunks_exact(self.dim)) {
            for ((slot, &c), &o) in row.iter_mut().zip(centre).zip(offset) {
                *slot = c + o;
            }
        }
        SearchSpace::snap(&self.categorical_blocks, self.dim, &mut out[..self.n_points() * self.dim]);
    }

    /// The same rule, with the categorical blocks of every point it writes rounded to their
    /// one-hot vertex. The blocks' axes must carry no input noise.
    pub fn with_categorical_blocks(mut self, blocks: Vec<std::ops::Range<usize>>) -> Self {
        self.categorical_blocks = blocks;
        self
    }

    /// Σ_k w_k f(X_k) for a scalar function, over the evaluated points. For tests and for
    /// callers with a one-off function; the acquisitions use the batched path.
    pub fn integrate(&self, centre: &[f64], mut f: impl FnMut(&[f64]) -> f64) -> f64 {
        let mut point = vec![0.0; self.dim];
        let mut total = 0.0;
        for (offset, &weight) in self.compact_offsets.chunks_exact(self.dim).zip(&self.compact_weights) {
            for ((slot, &c), &o) in point.iter_mut().zip(centre).zip(offset) {
                *slot = c + o;
            }
            SearchSpace::snap(&self.categorical_blocks, self.dim, &mut point);
            total += weight * f(&point);
        }
        total
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use rand::{Rng, SeedableRng};

    #[test]
    fn weights_and_offsets_match_the_spec_for_d_2() {
        // docs/design.md §8: σ = 0.02, α = 1, κ = 0.
        let paper = UnscentedTransform::new(&[0.02, 0.02], 1.0, 0.0, UnscentedVariant::Paper).unwrap();
        assert_relative_eq!(paper.weights()[0], 0.5);
        for &w in &paper.weights()[1..] {
            assert_relative_eq!(w, 0.125);
        }
        assert_relative_eq!(paper.offset(1)[0], 0.04, epsilon = 1e-15);
        assert_relative_eq!(paper.offset(2)[0], -0.04, epsilon = 1e-15);
        assert_relative_eq!(paper.offset(3)[1], 0.04, epsilon = 1e-15);
        assert_eq!(paper.offset(3)[0], 0.0);
        assert_eq!(paper.n_points(), 5);

        let code = UnscentedTransform::new(&[0.02, 0.02], 1.0, 0.0, UnscentedVariant::VanDerMerwe).unwrap();
        assert_eq!(code.weights()[0], 0.0);
        for &w in &code.weights()[1..] {
            assert_relative_eq!(w, 0.25);
        }
        assert_relative_eq!(code.offset(4)[1], -0.028_284_271, epsilon = 1e-9);
        // The zero-weight centre is not evaluated.
        assert_eq!(code.n_points(), 4);
        assert_relative_eq!(code.point_weights().iter().sum::<f64>(), 1.0);
    }

    #[test]
    fn axes_without_noise_fold_into_the_centre() {
        let ut = UnscentedTransform::new(&[0.0, 0.03, 0.0], 1.0, 0.0, UnscentedVariant::Paper).unwrap();
        assert_eq!(ut.n_points(), 3);
        assert_relative_eq!(ut.point_weights()[0], 0.5 + 4.0 / 12.0);
        assert_relative_eq!(ut.integrate(&[0.2, 0.4, 0.6], |x| x[1] * x[1]), 0.16 + 0.0009, epsilon = 1e-15);
    }

    #[test]
    fn invalid_settings_are_rejected() {
        assert!(UnscentedTransform::new(&[0.02], 1.0, -2.0, UnscentedVariant::Paper).is_err());
        assert!(UnscentedTransform::new(&[0.02], 0.0, 0.0, UnscentedVariant::Paper).is_err());
        assert!(UnscentedTransform::new(&[f64::NAN], 1.0, 0.0, UnscentedVariant::Paper).is_err());
        assert!(UnscentedTransform::new(&[-0.1], 1.0, 0.0, UnscentedVariant::Paper).is_err());
        assert!(UnscentedTransform::new(&[], 1.0, 0.0, UnscentedVariant::Paper).is_err());
    }

    /// E[Π_i x_i^{a_i}] under N(mean, diag σ²), from the closed-form moments of a standard
    /// normal, E[z^k] = (k − 1)!! for even k and 0 for odd k, and the binomial expansion of
    /// (mean_i + σ_i z)^{a_i}. Independent of the sigma-point construction.
    fn gaussian_monomial_moment(exponents: &[u32], mean: &[f64], sigma: &[f64]) -> f64 {
        exponents
            .iter()
            .zip(mean.iter().zip(sigma))
            .map(|(&a, (&m, &s))| {
                (0..=a)
                    .map(|k| {
                        let standard_moment =
                            if k % 2 == 1 { 0.0 } else { (1..k).step_by(2).product::<u32>() as f64 };
                        binomial(a, k) * m.powi((a - k) as i32) * s.powi(k as i32) * standard_moment
                    })
                    .sum::<f64>()
            })
            .product()
    }

    fn binomial(n: u32, k: u32) -> f64 {
        (0..k).fold(1.0, |acc, i| acc * f64::from(n - i) / f64::from(i + 1))
    }

    /// Every exponent vector of total degree ≤ `max_degree` in `dim` variables.
    fn monomials(dim: usize, max_degree: u32) -> Vec<Vec<u32>> {
        let mut all = vec![vec![]];
        for _ in 0..dim {
            all = all
                .into_iter()
                .flat_map(|prefix: Vec<u32>| {
                    let used: u32 = prefix.iter().sum();
                    (0..=max_degree - used).map(move |a| {
                        let mut next = prefix.clone();
                        next.push(a);
                        next
                    })
                })
                .collect();
        }
        all
    }

    /// A random polynomial of total degree ≤ `degree` in `dim` variables and a random
    /// Gaussian N(mean, diag σ²) to integrate it under.
    struct RandomCase {
        terms: Vec<Vec<u32>>,
        coefficients: Vec<f64>,
        mean: Vec<f64>,
        sigma: Vec<f64>,
    }

    impl RandomCase {
        fn draw(rng: &mut rand_chacha::ChaCha8Rng, dim: usize, degree: u32) -> RandomCase {
            let terms = monomials(dim, degree);
            let coefficients = terms.iter().map(|_| rng.random_range(-2.0..2.0)).collect();
            let mean = (0..dim).map(|_| rng.random_range(0.0..1.0)).collect();
            let sigma = (0..dim).map(|_| rng.random_range(0.0..0.2)).collect();
            RandomCase { terms, coefficients, mean, sigma }
        }

        /// Asserts that `rule` integrates the polynomial exactly (against the closed-form
        /// Gaussian moments).
        fn assert_exact(&self, rule: &UnscentedTransform) {
            let polynomial = |x: &[f64]| {
                self.terms
                    .iter()
                    .zip(&self.coefficients)
                    .map(|(a, c)| c * a.iter().zip(x).map(|(&p, &v)| v.powi(p as i32)).product::<f64>())
                    .sum::<f64>()
            };
            let exact: f64 = self
                .terms
                .iter()
                .zip(&self.coefficients)
                .map(|(a, c)| c * gaussian_monomial_moment(a, &self.mean, &self.sigma))
                .sum();
            assert_relative_eq!(
                rule.integrate(&self.mean, polynomial),
                exact,
                epsilon = 1e-12,
                max_relative = 1e-12
            );
        }
    }

    #[test]
    fn sigma_points_integrate_random_cubic_polynomials_exactly() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for variant in [UnscentedVariant::Paper, UnscentedVariant::VanDerMerwe] {
            for dim in [1, 2, 3, 5] {
                for _ in 0..5 {
                    let case = RandomCase::draw(&mut rng, dim, 3);
                    let alpha = rng.random_range(0.8..1.5);
                    let kappa = rng.random_range(0.0..2.0);
                    case.assert_exact(&UnscentedTransform::new(&case.sigma, alpha, kappa, variant).unwrap());
                }
            }
        }
    }

    #[test]
    fn the_degree_5_cubature_integrates_random_quintic_polynomials_exactly() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
        for dim in [1, 2, 3, 4, 5] {
            for _ in 0..4 {
                let case = RandomCase::draw(&mut rng, dim, 5);
                let rule =
                    UnscentedTransform::new(&case.sigma, 1.0, 0.0, UnscentedVariant::Cubature5).unwrap();
                assert_eq!(rule.weights().len(), 2 * dim * dim + 1);
                case.assert_exact(&rule);
            }
        }
        // At d = 4 the axis points carry no weight: 1 + 24 points are evaluated.
        let four = UnscentedTransform::new(&[0.02; 4], 1.0, 0.0, UnscentedVariant::Cubature5).unwrap();
        assert_eq!(four.n_points(), 25);
        assert!(!four.has_negative_weights());
        // Above it they are negative, and sums fall back to linear space.
        let six = UnscentedTransform::new(&[0.02; 6], 1.0, 0.0, UnscentedVariant::Cubature5).unwrap();
        assert!(six.has_negative_weights());
    }

    #[test]
    fn the_cubature_is_exact_where_the_axis_rule_is_not() {
        // E[x⁴] = 3σ⁴ and E[x²y²] = σ⁴ under N(0, σ²I): the degree-5 rule gets both, the
        // paper's axis rule neither (it has no point off the axes).
        let sigma = [0.1, 0.1];
        let cubature = UnscentedTransform::new(&sigma, 1.0, 0.0, UnscentedVariant::Cubature5).unwrap();
        let axis = UnscentedTransform::new(&sigma, 1.0, 0.0, UnscentedVariant::Paper).unwrap();
        assert_relative_eq!(cubature.integrate(&[0.0, 0.0], |x| x[0].powi(4)), 3e-4, epsilon = 1e-16);
        assert_relative_eq!(
            cubature.integrate(&[0.0, 0.0], |x| x[0] * x[0] * x[1] * x[1]),
            1e-4,
            epsilon = 1e-16
        );
        assert_eq!(axis.integrate(&[0.0, 0.0], |x| x[0] * x[0] * x[1] * x[1]), 0.0);
        // A noiseless axis folds its points into the ones that remain.
        let folded = UnscentedTransform::new(&[0.1, 0.0], 1.0, 0.0, UnscentedVariant::Cubature5).unwrap();
        assert_relative_eq!(folded.point_weights().iter().sum::<f64>(), 1.0, epsilon = 1e-15);
        assert_relative_eq!(
            folded.integrate(&[0.0, 0.5], |x| x[0].powi(4) + x[1]),
            3e-4 + 0.5,
            epsilon = 1e-15
        );
    }

    #[test]
    fn sigma_points_do_not_integrate_quartics_exactly() {
        // The check above must be able to fail: E[x⁴] under N(0, σ²) is 3σ⁴, but the
        // paper rule at d = 1 gives 2·(1/4)·(√2σ)⁴ = 2σ⁴.
        let ut = UnscentedTransform::new(&[0.1], 1.0, 0.0, UnscentedVariant::Paper).unwrap();
        assert_relative_eq!(ut.integrate(&[0.0], |x| x[0].powi(4)), 2e-4, epsilon = 1e-15);
        assert_relative_eq!(gaussian_monomial_moment(&[4], &[0.0], &[0.1]), 3e-4, epsilon = 1e-15);
    }
}
