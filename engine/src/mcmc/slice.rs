//! Univariate slice sampling with step-out and shrinkage (Neal 2003, §4; docs/design.md §4.4).
//!
//! One sweep visits every coordinate once, in a fresh uniformly random order. For coordinate
//! i at state x with log density f(x):
//! 1. slice level z = f(x) + ln u, u ~ U(0, 1];
//! 2. a bracket of width w placed at random around x_i: [x_i − v·w, x_i + (1 − v)·w],
//!    v ~ U(0, 1);
//! 3. step-out: while the left end is on the slice (f > z) and fewer than `max_steps_out`
//!    steps were taken, move it left by w; the same, independently, on the right (a chain
//!    with [`Brackets::from_samples`] sized near the posterior's own width skips it);
//! 4. shrinkage: draw x′_i uniformly in the bracket; if f(x′) > z accept it, otherwise move
//!    the bracket end on x′_i's side of x_i to x′_i and draw again.
//!
//! Non-finite log densities (NaN, ±∞ from a failed factorization) are read as −∞: such
//! points are never on the slice, so they are rejected rather than allowed to panic or to
//! poison the chain. Should the shrinkage ever fail to find a point (possible only when the
//! current point itself is off its own slice through rounding), the coordinate stays put
//! after `max_shrinks` draws.

use crate::rng::EngineRng;
use rand::seq::SliceRandom;
use rand::Rng;

/// A log density the slice sampler changes one coordinate at a time.
///
/// Protocol: the target holds a *committed* state. [`propose`](Self::propose) evaluates the
/// committed state with one coordinate replaced, and [`accept`](Self::accept) makes the most
/// recent proposal the committed state. The sampler only ever accepts its last proposal.
pub trait CoordinateTarget {
    /// Number of coordinates.
    fn dim(&self) -> usize;

    /// The committed state.
    fn state(&self) -> &[f64];

    /// Log density at the committed state (may be −∞).
    fn log_density(&self) -> f64;

    /// Log density at the committed state with coordinate `coord` set to `value`.
    fn propose(&mut self, coord: usize, value: f64) -> f64;

    /// Commits the most recent proposal.
    fn accept(&mut self);
}

/// The tuning constants of the sampler; the defaults are the authors' (docs/design.md §4.4).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SliceSettings {
    /// Initial bracket width w, in the units of every coordinate.
    pub width: f64,
    /// At most this many steps of w on each side during step-out.
    pub max_steps_out: usize,
    /// At most this many shrinkage draws before a coordinate is left unchanged.
    pub max_shrinks: usize,
    /// Sweeps per kept sample (thinning): 1 keeps consecutive sweeps, as the authors do.
    pub sweeps_per_sample: usize,
    /// When set, a chain that continues a previous fit sizes each coordinate's bracket as
    /// this many standard deviations of that fit's samples, with no stepping out
    /// ([`Brackets::from_samples`]), instead of using `width` for all (the authors'). Off by
    /// default.
    pub adaptive_width_per_sd: Option<f64>,
}

impl Default for SliceSettings {
    /// w = 6, at most 10 step-out steps per side (the authors' `mSigma`, `n_limit`).
    fn default() -> Self {
        Self {
            width: 6.0,
            max_steps_out: 10,
            max_shrinks: 200,
            sweeps_per_sample: 1,
            adaptive_width_per_sd: None,
        }
    }
}

/// The narrowest adaptive bracket: a floor for coordinates whose previous samples barely
/// moved (ten nearly equal draws). A chain of 50 sweeps random-walks several widths, so a
/// bracket that was too narrow widens at the next refit.
pub const MIN_ADAPTIVE_WIDTH: f64 = 0.1;

/// The bracket of every coordinate for one chain: its initial width and how far step-out
/// may extend it. Fixed for the whole chain.
#[derive(Debug, Clone, PartialEq)]
pub struct Brackets {
    /// Initial bracket width of coordinate i.
    pub widths: Vec<f64>,
    /// At most this many steps of the width on each side during step-out.
    pub max_steps_out: usize,
}

impl Brackets {
    /// The authors' brackets: `settings.width` for every coordinate, with step-out.
    pub fn fixed(dim: usize, settings: &SliceSettings) -> Self {
        Self { widths: vec![settings.width; dim], max_steps_out: settings.max_steps_out }
    }

    /// Brackets for a chain that continues a fit whose kept samples are `samples` (each of
    /// length `dim`): [`SliceSettings::adaptive_width_per_sd`] × each coordinate's standard
    /// deviation over them, within [[`MIN_ADAPTIVE_WIDTH`], `settings.width`], placed at
    /// random around the current value with no stepping out. Fewer than three usable
    /// samples, or adaptive widths off, give [`Self::fixed`].
    ///
    /// Why it is exact: slice sampling leaves its target invariant for any fixed bracket
    /// width, and a bracket of width w placed uniformly at random around the current point
    /// with no step-out is Neal's (2003, §4) interval procedure with m = 1; these widths
    /// are chosen before the chain starts, from an earlier fit, and stay fixed for all its
    /// sweeps. They change what an update costs, not the distribution sampled. With the
    /// authors' w = 6 (and step-out) on log hyperparameters whose posterior standard
    /// deviations are 0.1–0.5, an update costs about six log-density evaluations, two of them
    /// the bracket's ends and most of the rest shrinkage; a bracket of a few posterior
    /// standard deviations costs about 1.5 (measured: docs/performance.md, "Slice brackets
    /// from the previous fit").
    pub fn from_samples(samples: &[Vec<f64>], dim: usize, settings: &SliceSettings) -> Self {
        let usable: Vec<&Vec<f64>> =
            samples.iter().filter(|s| s.len() == dim && s.iter().all(|v| v.is_finite())).collect();
        let Some(per_sd) = settings.adaptive_width_per_sd.filter(|k| k.is_finite() && *k > 0.0) else {
            return Self::fixed(dim, settings);
        };
        if usable.len() < 3 {
            return Self::fixed(dim, settings);
        }
        let count = usable.len() as f64;
        let widths = (0..dim)
            .map(|c| {
                let mean = usable.iter().map(|s| s[c]).sum::<f64>() / count;
                let variance = usable.iter().map(|s| (s[c] - mean).powi(2)).sum::<f64>() / (count - 1.0);
                (per_sd * variance.sqrt()).clamp(MIN_ADAPTIVE_WIDTH.min(settings.width), settings.width)
            })
            .collect();
        Self { widths, max_steps_out: 0 }
    }
}

/// Non-finite values become −∞ (never on a slice).
fn sanitize(log_density: f64) -> f64 {
    if log_density.is_nan() || log_density == f64::INFINITY {
        f64::NEG_INFINITY
    } else {
        log_density
    }
}

/// One sweep: every coordinate once, in a fresh random order, each within its bracket.
/// `order` is a reusable buffer.
pub fn sweep<T: CoordinateTarget + ?Sized>(
    target: &mut T,
    settings: &SliceSettings,
    brackets: &Brackets,
    order: &mut Vec<usize>,
    rng: &mut EngineRng,
) {
    order.clear();
    order.extend(0..target.dim());
    order.shuffle(rng);
    for &coord in order.iter() {
        let width = brackets.widths.get(coord).copied().unwrap_or(settings.width);
        update_coordinate(target, coord, width, brackets.max_steps_out, settings, rng);
    }
}

/// One slice-sampling update of coordinate `coord` with initial bracket width `width`,
/// stepped out at most `max_steps_out` times per side.
fn update_coordinate<T: CoordinateTarget + ?Sized>(
    target: &mut T,
    coord: usize,
    width: f64,
    max_steps_out: usize,
    settings: &SliceSettings,
    rng: &mut EngineRng,
) {
    let x0 = target.state()[coord];
    let current = sanitize(target.log_density());
    // u in (0, 1], so ln u is finite.
    let level = current + (1.0 - rng.random::<f64>()).ln();
    let offset: f64 = rng.random();
    let mut left = x0 - offset * width;
    let mut right = left + width;
    let mut steps = 0;
    while steps < max_steps_out && sanitize(target.propose(coord, left)) > level {
        left -= width;
        steps += 1;
    }
    steps = 0;
    while steps < max_steps_out && sanitize(target.propose(coord, right)) > level {
        right += width;
        steps += 1;
    }
    // Which bracket ends are themselves rejected candidates. Once the bracket has shrunk to
    // adjacent floats every draw rounds to one of its ends, and a proposal is a function of
    // the value alone (the committed state does not move until one is accepted), so an end
    // already rejected is rejected again without a density evaluation. The random draw is
    // still made: the chain is the same, bit for bit. It matters where the density cannot
    // be evaluated to within the slice's depth (a kernel matrix close to singular): then
    // no point near the current one is on the slice, and every draw of `max_shrinks` would
    // otherwise pay a factorization (measured: docs/performance.md, "Shrinkage that cannot
    // succeed").
    let (mut left_rejected, mut right_rejected) = (false, false);
    for _ in 0..settings.max_shrinks {
        let candidate = left + rng.random::<f64>() * (right - left);
        let known = (left_rejected && candidate == left) || (right_rejected && candidate == right);
        if !known && sanitize(target.propose(coord, candidate)) > level {
            target.accept();
            return;
        }
        if candidate < x0 {
            left = candidate;
            left_rejected = true;
        } else {
            right = candidate;
            right_rejected = true;
        }
    }
}

/// Runs `burn_in` sweeps, then keeps the state after every
/// [`SliceSettings::sweeps_per_sample`]-th of `n_samples` × that many further sweeps (1:
/// consecutive sweeps, no thinning), starting from the target's committed state. Returns the
/// kept states in order, last sample last. Brackets are the authors' ([`Brackets::fixed`]).
pub fn run_chain<T: CoordinateTarget + ?Sized>(
    target: &mut T,
    settings: &SliceSettings,
    burn_in: usize,
    n_samples: usize,
    rng: &mut EngineRng,
) -> Vec<Vec<f64>> {
    let brackets = Brackets::fixed(target.dim(), settings);
    run_chain_within(target, settings, &brackets, burn_in, n_samples, rng)
}

/// [`run_chain`] within given brackets (e.g. [`Brackets::from_samples`]), fixed for the
/// whole chain.
pub fn run_chain_within<T: CoordinateTarget + ?Sized>(
    target: &mut T,
    settings: &SliceSettings,
    brackets: &Brackets,
    burn_in: usize,
    n_samples: usize,
    rng: &mut EngineRng,
) -> Vec<Vec<f64>> {
    let mut order = Vec::with_capacity(target.dim());
    for _ in 0..burn_in {
        sweep(target, settings, brackets, &mut order, rng);
    }
    (0..n_samples)
        .map(|_| {
            for _ in 0..settings.sweeps_per_sample.max(1) {
                sweep(target, settings, brackets, &mut order, rng);
            }
            target.state().to_vec()
        })
        .collect()
}

/// A [`CoordinateTarget`] for any log density given as a closure over the full state, for
/// targets with no cheap one-coordinate update (and for tests).
pub struct FnTarget<F> {
    log_density_fn: F,
    state: Vec<f64>,
    state_log_density: f64,
    proposal: Vec<f64>,
    proposal_log_density: f64,
}

impl<F: FnMut(&[f64]) -> f64> FnTarget<F> {
    /// The target `log_density_fn`, committed at `initial`.
    pub fn new(mut log_density_fn: F, initial: &[f64]) -> Self {
        let state_log_density = log_density_fn(initial);
        Self {
            log_density_fn,
            state: initial.to_vec(),
            state_log_density,
            proposal: initial.to_vec(),
            proposal_log_density: state_log_density,
        }
    }
}

impl<F: FnMut(&[f64]) -> f64> CoordinateTarget for FnTarget<F> {
    fn dim(&self) -> usize {
        self.state.len()
    }

    fn state(&self) -> &[f64] {
        &self.state
    }

    fn log_density(&self) -> f64 {
        self.state_log_density
    }

    fn propose(&mut self, coord: usize, value: f64) -> f64 {
        self.proposal.copy_from_slice(&self.state);
        self.proposal[coord] = value;
        self.proposal_log_density = (self.log_density_fn)(&self.proposal);
        self.proposal_log_density
    }

    fn accept(&mut self) {
        self.state.copy_from_slice(&self.proposal);
        self.state_log_density = self.proposal_log_density;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Gamma};

    fn rng(seed: u64) -> EngineRng {
        EngineRng::seed_from_u64(seed)
    }

    /// Mean and variance of the first coordinate of every sample.
    fn moments(samples: &[Vec<f64>], coord: usize) -> (f64, f64) {
        let n = samples.len() as f64;
        let mean = samples.iter().map(|s| s[coord]).sum::<f64>() / n;
        let var = samples.iter().map(|s| (s[coord] - mean).powi(2)).sum::<f64>() / (n - 1.0);
        (mean, var)
    }

    /// Kolmogorov–Smirnov statistic of `samples` against the CDF `cdf`.
    fn ks_statistic(samples: &mut [f64], cdf: impl Fn(f64) -> f64) -> f64 {
        samples.sort_by(f64::total_cmp);
        let n = samples.len() as f64;
        samples
            .iter()
            .enumerate()
            .map(|(i, &x)| {
                let f = cdf(x);
                (f - i as f64 / n).abs().max(((i + 1) as f64 / n - f).abs())
            })
            .fold(0.0, f64::max)
    }

    fn normal_cdf(x: f64) -> f64 {
        0.5 * libm::erfc(-x / std::f64::consts::SQRT_2)
    }

    // Tolerances: the chains below keep N = 20 000 draws. Slice sampling a 1-D Gaussian
    // with w = 6σ mixes almost perfectly (lag-1 autocorrelation ≈ 0.1 or less), so the
    // effective sample size is well above N/2. The standard error of the mean is then
    // < σ·√(2/N) ≈ 0.01σ and of the variance < σ²·√(4/N) ≈ 0.014σ²; the bounds used (0.04σ
    // and 0.06σ²) are about four standard errors, so a correct sampler fails them with
    // probability < 1e−4, while a sampler with the wrong stationary law (e.g. one that
    // accepts off-slice points, or forgets to shrink) misses them by far more.
    const N_DRAWS: usize = 20_000;

    #[test]
    fn a_shrinkage_that_cannot_succeed_stops_evaluating_once_the_bracket_is_two_floats() {
        // A density that is never again as high as where the chain stands: the case of a
        // kernel matrix too close to singular to evaluate to within the slice's depth.
        let mut calls = 0_usize;
        let density = |_: &[f64]| {
            calls += 1;
            if calls == 1 {
                0.0
            } else {
                f64::NEG_INFINITY
            }
        };
        let mut target = FnTarget::new(density, &[1.3]);
        let settings = SliceSettings::default();
        let mut chain = rng(4);
        sweep(&mut target, &settings, &Brackets::fixed(1, &settings), &mut Vec::new(), &mut chain);
        assert_eq!(target.state(), [1.3], "nothing was on the slice");
        drop(target);
        // Two bracket ends, then one evaluation per float the bracket shrinks through: about
        // 55 halvings from w = 6 down to adjacent floats near 1.3, not all 200 draws.
        assert!(calls - 1 < 100, "{} evaluations", calls - 1);
        // Every draw of `max_shrinks` was still made: the chain after it is the same.
        let mut reference = rng(4);
        for _ in 0..2 + settings.max_shrinks {
            let _: f64 = reference.random();
        }
        assert_eq!(chain.random::<u64>(), reference.random::<u64>());
    }

    #[test]
    fn samples_a_one_dimensional_gaussian_with_the_right_moments_and_distribution() {
        let (mu, sigma) = (1.5, 0.7);
        let mut target = FnTarget::new(|x: &[f64]| -0.5 * ((x[0] - mu) / sigma).powi(2), &[0.0]);
        let samples = run_chain(&mut target, &SliceSettings::default(), 100, N_DRAWS, &mut rng(1));
        let (mean, var) = moments(&samples, 0);
        assert!((mean - mu).abs() < 0.04 * sigma, "mean {mean}");
        assert!((var / (sigma * sigma) - 1.0).abs() < 0.06, "variance {var}");
        // KS: with effective sample size ≳ 10 000 the 99.9% critical value is
        // 1.95/√10 000 ≈ 0.02; thin by 2 to make the draws closer to independent.
        let mut thinned: Vec<f64> = samples.iter().step_by(2).map(|s| s[0]).collect();
        let statistic = ks_statistic(&mut thinned, |x| normal_cdf((x - mu) / sigma));
        assert!(statistic < 1.95 / (thinned.len() as f64).sqrt() * 1.3, "KS statistic {statistic}");
    }

    #[test]
    fn adaptive_widths_are_a_multiple_of_each_coordinates_spread_within_their_bounds() {
        // Coordinate 0 spreads with sample sd 0.2 ({−s, 0, s} has sample sd s), coordinate 1
        // not at all, coordinate 2 widely; the fourth sample is unusable.
        let spread = 0.2;
        let samples = vec![
            vec![1.0 - spread, 5.0, -40.0],
            vec![1.0, 5.0, 0.0],
            vec![1.0 + spread, 5.0, 40.0],
            vec![f64::NAN, 0.0, 0.0],
        ];
        let settings = SliceSettings { adaptive_width_per_sd: Some(3.0), ..SliceSettings::default() };
        let brackets = Brackets::from_samples(&samples, 3, &settings);
        // Sample sd of {−s, 0, s} is s, so 3·s; the constant coordinate gets the floor; the
        // wide one is capped at the fixed width. No stepping out.
        let widths = &brackets.widths;
        assert!((widths[0] - 3.0 * spread).abs() < 1e-12, "{widths:?}");
        assert_eq!(widths[1], MIN_ADAPTIVE_WIDTH);
        assert_eq!(widths[2], settings.width);
        assert_eq!(brackets.max_steps_out, 0);
        // Off, or fewer than three finite samples of the right length: the authors' brackets.
        let fixed = |dim| Brackets { widths: vec![6.0; dim], max_steps_out: 10 };
        assert_eq!(Brackets::from_samples(&samples, 3, &SliceSettings::default()), fixed(3));
        assert_eq!(Brackets::from_samples(&samples[..2], 3, &settings), fixed(3));
        assert_eq!(Brackets::from_samples(&samples, 2, &settings), fixed(2));
    }

    #[test]
    fn any_fixed_brackets_sample_the_same_gaussian_and_adaptive_ones_cost_fewer_evaluations() {
        // A 2-D Gaussian with sds 0.7 and 0.05: the same moments and KS bounds as the 1-D
        // test under the authors' brackets (w = 6, step-out), brackets of 4 sds with no
        // step-out (what `from_samples` gives), and brackets far too narrow with no step-out
        // (more sweeps: each update then moves at most a width) — and the 4-sd brackets need
        // fewer log-density evaluations than the authors'.
        let (mu, sigma) = ([1.5, -0.3], [0.7, 0.05]);
        let density = |x: &[f64]| -0.5 * (0..2).map(|i| ((x[i] - mu[i]) / sigma[i]).powi(2)).sum::<f64>();
        let mut evaluations = Vec::new();
        let cases = [
            ("fixed", Brackets { widths: vec![6.0, 6.0], max_steps_out: 10 }, 1),
            ("4 sds", Brackets { widths: vec![2.8, 0.2], max_steps_out: 0 }, 1),
            ("narrow", Brackets { widths: vec![0.35, 0.025], max_steps_out: 0 }, 10),
        ];
        for (label, brackets, sweeps_per_sample) in cases {
            let count = std::cell::Cell::new(0usize);
            let mut target = FnTarget::new(
                |x: &[f64]| {
                    count.set(count.get() + 1);
                    density(x)
                },
                &mu,
            );
            let settings = SliceSettings { sweeps_per_sample, ..SliceSettings::default() };
            let samples = run_chain_within(&mut target, &settings, &brackets, 100, N_DRAWS, &mut rng(11));
            for coord in 0..2 {
                let (mean, var) = moments(&samples, coord);
                let (m, sd) = (mu[coord], sigma[coord]);
                assert!((mean - m).abs() < 0.04 * sd, "{label} coordinate {coord}: mean {mean}");
                assert!((var / (sd * sd) - 1.0).abs() < 0.06, "{label} coordinate {coord}: variance {var}");
                let mut thinned: Vec<f64> = samples.iter().step_by(2).map(|s| s[coord]).collect();
                let statistic = ks_statistic(&mut thinned, |x| normal_cdf((x - m) / sd));
                assert!(statistic < 1.95 / (thinned.len() as f64).sqrt() * 1.3, "{label}: KS {statistic}");
            }
            evaluations.push(count.get());
        }
        assert!(2 * evaluations[1] < evaluations[0], "evaluations fixed / 4 sds / narrow: {evaluations:?}");
    }

    #[test]
    fn brackets_sized_from_a_stuck_chain_widen_again_over_a_few_refits() {
        // The previous fit's samples barely moved (sd 1e-4) on a target with sd 1: the first
        // brackets are the floor, and each refit's chain random-walks several widths, so its
        // samples' spread, and the next brackets, grow until they match the target.
        let density = |x: &[f64]| -0.5 * (x[0] * x[0] + x[1] * x[1]);
        let settings = SliceSettings {
            adaptive_width_per_sd: Some(4.0),
            sweeps_per_sample: 5,
            ..SliceSettings::default()
        };
        let mut samples: Vec<Vec<f64>> = (0..10).map(|i| vec![1e-4 * i as f64, -1e-4 * i as f64]).collect();
        let mut history = Vec::new();
        let mut generator = rng(12);
        for _ in 0..5 {
            let brackets = Brackets::from_samples(&samples, 2, &settings);
            history.push(brackets.widths.clone());
            let start = samples.last().cloned().unwrap_or_default();
            samples = run_chain_within(
                &mut FnTarget::new(density, &start),
                &settings,
                &brackets,
                10,
                10,
                &mut generator,
            );
        }
        assert_eq!(history[0], vec![MIN_ADAPTIVE_WIDTH; 2]);
        let last = history.last().cloned().unwrap_or_default();
        assert!(last.iter().all(|w| *w > 1.5), "widths per refit: {history:?}");
    }

    #[test]
    fn samples_a_gamma_in_log_space() {
        // If g ~ Gamma(k, 1) then t = ln g has density ∝ exp(k t − e^t). With k = 3:
        // E[t] = ψ(3) = 1.5 − γ ≈ 0.922784, Var[t] = ψ′(3) = π²/6 − 1.25 ≈ 0.394934.
        let shape = 3.0;
        let mut target = FnTarget::new(|x: &[f64]| shape * x[0] - x[0].exp(), &[0.0]);
        let samples = run_chain(&mut target, &SliceSettings::default(), 100, N_DRAWS, &mut rng(2));
        let (mean, var) = moments(&samples, 0);
        let sd = 0.394_934_f64.sqrt();
        assert!((mean - 0.922_784).abs() < 0.04 * sd, "mean {mean}");
        assert!((var / 0.394_934 - 1.0).abs() < 0.06, "variance {var}");
        // And the exponentiated draws against independent Gamma draws' quantiles (a
        // two-sample check that does not need the Gamma CDF).
        let mut reference_rng = rng(3);
        let gamma = Gamma::new(shape, 1.0).expect("valid gamma");
        let mut reference: Vec<f64> = (0..N_DRAWS).map(|_| gamma.sample(&mut reference_rng)).collect();
        reference.sort_by(f64::total_cmp);
        let mut mine: Vec<f64> = samples.iter().map(|s| s[0].exp()).collect();
        mine.sort_by(f64::total_cmp);
        for q in [0.1, 0.25, 0.5, 0.75, 0.9] {
            let idx = (q * N_DRAWS as f64) as usize;
            assert!((mine[idx] / reference[idx] - 1.0).abs() < 0.05, "quantile {q}");
        }
    }

    #[test]
    fn samples_a_correlated_two_dimensional_gaussian() {
        // N(0, Σ) with Σ = [[1, ρ], [ρ, 1]], ρ = 0.8: coordinate-wise sampling mixes more
        // slowly (autocorrelation ≈ ρ² per sweep, effective sample size ≈ N(1 − ρ²)/(1 + ρ²)
        // ≈ 0.22N ≈ 4 400), so the bounds are wider: 4 standard errors are ≈ 0.06 on the
        // means, ≈ 0.085 on the variances and ≈ 0.06 on the covariance.
        let rho: f64 = 0.8;
        let det = 1.0 - rho * rho;
        let mut target = FnTarget::new(
            |x: &[f64]| -0.5 * (x[0] * x[0] - 2.0 * rho * x[0] * x[1] + x[1] * x[1]) / det,
            &[2.0, -2.0],
        );
        let samples = run_chain(&mut target, &SliceSettings::default(), 200, N_DRAWS, &mut rng(4));
        let (mean0, var0) = moments(&samples, 0);
        let (mean1, var1) = moments(&samples, 1);
        let n = samples.len() as f64;
        let cov = samples.iter().map(|s| (s[0] - mean0) * (s[1] - mean1)).sum::<f64>() / (n - 1.0);
        assert!(mean0.abs() < 0.06 && mean1.abs() < 0.06, "means {mean0} {mean1}");
        assert!((var0 - 1.0).abs() < 0.085 && (var1 - 1.0).abs() < 0.085, "variances {var0} {var1}");
        assert!((cov - rho).abs() < 0.06, "covariance {cov}");
    }

    #[test]
    fn same_seed_gives_the_same_chain_and_another_seed_does_not() {
        let density = |x: &[f64]| -0.5 * (x[0] * x[0] + 4.0 * x[1] * x[1]);
        let run = |seed| {
            run_chain(
                &mut FnTarget::new(density, &[0.3, 0.3]),
                &SliceSettings::default(),
                5,
                20,
                &mut rng(seed),
            )
        };
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8));
    }

    #[test]
    fn non_finite_densities_are_rejected_without_panicking() {
        // A half-normal written with NaN and +∞ outside its support: the chain must stay in
        // x > 0 and still sample the half-normal (E = √(2/π) ≈ 0.798).
        let mut target = FnTarget::new(
            |x: &[f64]| {
                if x[0] <= 0.0 {
                    if x[0] < -1.0 {
                        f64::NAN
                    } else {
                        f64::INFINITY
                    }
                } else {
                    -0.5 * x[0] * x[0]
                }
            },
            &[1.0],
        );
        let samples = run_chain(&mut target, &SliceSettings::default(), 50, 5_000, &mut rng(5));
        assert!(samples.iter().all(|s| s[0] > 0.0));
        let (mean, _) = moments(&samples, 0);
        assert!((mean - (2.0 / std::f64::consts::PI).sqrt()).abs() < 0.05, "mean {mean}");
    }

    #[test]
    fn a_chain_started_where_the_density_is_minus_infinity_escapes() {
        let mut target = FnTarget::new(
            |x: &[f64]| if x[0] > 3.0 { f64::NEG_INFINITY } else { -0.5 * x[0] * x[0] },
            &[3.5],
        );
        let samples = run_chain(&mut target, &SliceSettings::default(), 10, 100, &mut rng(6));
        assert!(samples.iter().all(|s| s[0] <= 3.0));
    }

    #[test]
    fn a_thinned_chain_keeps_every_kth_state_of_the_same_chain() {
        let gaussian = |x: &[f64]| -0.5 * (x[0] * x[0] + 4.0 * x[1] * x[1]);
        let consecutive = run_chain(
            &mut FnTarget::new(gaussian, &[0.3, -0.2]),
            &SliceSettings::default(),
            5,
            12,
            &mut rng(7),
        );
        let thinned_settings = SliceSettings { sweeps_per_sample: 3, ..SliceSettings::default() };
        let thinned =
            run_chain(&mut FnTarget::new(gaussian, &[0.3, -0.2]), &thinned_settings, 5, 4, &mut rng(7));
        let every_third: Vec<Vec<f64>> = consecutive.into_iter().skip(2).step_by(3).collect();
        assert_eq!(thinned, every_third);
    }
}
