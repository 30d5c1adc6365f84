//! The algorithm settings of a study, resolved: every option has its paper default filled
//! in, so the rest of the engine never asks "was this set?".

/// How the next trials are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StrategyKind {
    /// Unscented BO with Boltzmann selection (p ∝ UEI). The default.
    UboBoltz,
    /// Unscented BO with greedy UEI maximization.
    Ubo,
    /// Plain BO: greedy EI, best observed as the answer.
    Bo,
    /// The unscrambled Sobol sequence.
    Sobol,
    /// Independent uniform draws.
    Random,
}

impl StrategyKind {
    /// The name users see (matches the proto enum).
    pub fn name(self) -> &'static str {
        match self {
            Self::UboBoltz => "UBO_BOLTZ",
            Self::Ubo => "UBO",
            Self::Bo => "BO",
            Self::Sobol => "SOBOL",
            Self::Random => "RANDOM",
        }
    }
}

/// GP covariance function.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KernelKind {
    /// One global and one local Matérn-5/2 ARD kernel with a learned local centre.
    Spartan,
    /// A single Matérn-5/2 ARD kernel.
    Matern52Ard,
    /// A single squared-exponential ARD kernel: the one whose integral over Gaussian input
    /// noise is closed-form ([`UnscentedVariant::Exact`]).
    SquaredExponentialArd,
}

/// How kernel hyperparameters are estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HyperparameterMethod {
    /// Slice sampling, 10 samples averaged.
    Mcmc,
    /// Maximum a posteriori point estimate.
    Map,
}

/// Which sigma-point rule the scaled unscented transform uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UnscentedVariant {
    /// d + γ = α²(2d + κ) (the paper).
    Paper,
    /// d + γ = α²(d + κ) (van der Merwe; the authors' code).
    VanDerMerwe,
    /// Not a scaled unscented rule: Stroud's degree-5 cubature for a Gaussian, 2d² + 1 points
    /// (the centre, ±√(d+2)·σ_i e_i, and ±√((d+2)/2)·(σ_i e_i ± σ_j e_j)). Exact for every
    /// polynomial of degree ≤ 5, and it looks along the diagonals, where the 2d + 1 axis
    /// points are blind. α and κ do not apply.
    Cubature5,
    /// No sigma points: g(x) = E f(x + ε) and its posterior variance in closed form, which
    /// exists for the squared-exponential kernel only (Girard et al. 2003). UEI becomes the
    /// EI of G ~ N(ĝ, s_g²), and the quadrature error is 0. α and κ do not apply.
    Exact,
}

/// How the greedy search (BO, UBO, and the Boltzmann sampler's start) polishes the best
/// points of its global batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AcquisitionPolish {
    /// Bounded Nelder–Mead from the 3 best distinct batch points (the default).
    NelderMead,
    /// L-BFGS on the logit of each coordinate with central finite-difference gradients of
    /// ln A, from the 10 best distinct batch points: the multi-start gradient search a
    /// BoTorch user gets (`optimize_acqf`), for comparison.
    Lbfgs,
}

/// Which family of defaults a study starts from. Explicit settings override either.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// robopt's robust defaults (the product default): learned observation noise, the
    /// recommendation ĝ + κ·s_g, Boltzmann selection with an ESS-set temperature and draws
    /// kept out of each other's noise ball. Chosen by measurement (docs/quality.md).
    Robust,
    /// The RA-L 2021 paper exactly: fixed nugget 1e-4, p ∝ UEI (β = 1) drawn by the
    /// Metropolis–Hastings chain, mean-only unscented incumbent.
    Paper,
}

impl Preset {
    /// The name users see (matches the proto enum).
    pub fn name(self) -> &'static str {
        match self {
            Self::Robust => "ROBUST",
            Self::Paper => "PAPER",
        }
    }
}

/// Which sampler draws the Boltzmann proposals of UBO_BOLTZ.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoltzmannSampler {
    /// The paper's Metropolis–Hastings chain, 1000·d steps per draw from the greedy maximizer.
    MetropolisHastings,
    /// Importance resampling over a per-fit candidate set plus a few kernel steps per draw;
    /// shown to sample the same density in `selection::boltzmann`'s tests, ~10× cheaper.
    ImportanceResampling,
}

/// The Boltzmann policy's density.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BoltzmannForm {
    /// p ∝ exp(β log A) = A^β.
    Power {
        /// Inverse temperature β.
        beta: f64,
    },
    /// p ∝ A^β with β set per fit: the smallest β ≥ `min_beta` at which the effective sample
    /// size of p over a uniform candidate set is at most `ess_share_per_axis`^d of the set. A
    /// fixed β grows more exploratory with d (A is large over most of an unexplored 4-D
    /// cube); this keeps the policy on a region of a fixed share *per axis* instead, the
    /// same concentration in every dimension.
    Adaptive {
        /// Floor of β (1: never more exploratory than the paper's p ∝ A).
        min_beta: f64,
        /// Target effective sample size per axis, in (0, 1]: the share is this to the d.
        ess_share_per_axis: f64,
    },
    /// p ∝ exp(A / (T·(y_max − y_min))).
    Tempered {
        /// Temperature T as a fraction of the observed range.
        temperature: f64,
    },
}

/// How outputs are scaled before the GP sees them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputScaling {
    /// Mean 0, standard deviation 1.
    Standardize,
    /// Raw values with prior mean 1 and signal variance 1 (the paper exactly).
    None,
}

/// Every option of a study's optimizer, with defaults resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct AlgorithmSettings {
    /// Which strategy proposes trials.
    pub strategy: StrategyKind,
    /// Input-noise standard deviation per dimension, unit-cube units (0 = none).
    pub input_noise: Vec<f64>,
    /// Number of Sobol trials before the model is used.
    pub initial_trials: u32,
    /// The study seed.
    pub seed: u64,
    /// GP kernel.
    pub kernel: KernelKind,
    /// Whether the kernel is mixed with a first-order additive kernel, with the share learned
    /// ([`crate::kernel::KernelSpec::Additive`]): a model that can carry what it learned along
    /// one axis to combinations of the others it has not tried, when f is close to a sum of
    /// one-dimensional terms.
    pub additive_kernel: bool,
    /// Hyperparameter estimation.
    pub hyperparameters: HyperparameterMethod,
    /// Unscented spread α.
    pub unscented_alpha: f64,
    /// Unscented κ.
    pub unscented_kappa: f64,
    /// Sigma-point rule.
    pub unscented_variant: UnscentedVariant,
    /// Boltzmann density.
    pub boltzmann: BoltzmannForm,
    /// Whether β grows as β·log(t + 1) (GLIE).
    pub glie_schedule: bool,
    /// Output scaling.
    pub output_scaling: OutputScaling,
    /// Whether the GP learns its observation noise.
    pub learn_observation_noise: bool,
    /// Fixed observation-noise variance relative to the signal.
    pub observation_noise: f64,
    /// The preset the defaults came from (reported with each recommendation).
    pub preset: Preset,
    /// The Boltzmann sampler.
    pub boltzmann_sampler: BoltzmannSampler,
    /// κ of the recommendation argmin ĝ + κ·s_g over observed points (0 = mean only).
    pub recommendation_kappa: f64,
    /// Whether the recommendation may be an untried point: the minimizer of ĝ + κ·s_g that
    /// a local search finds from the best trial, when it beats every trial by that rule.
    /// Needs κ > 0 (the pessimism is what keeps the answer where the model has support) and
    /// a space without categorical parameters.
    pub recommend_model_optimum: bool,
    /// Whether the recommendation's s_g includes the sigma-point rule's quadrature error,
    /// estimated by the gap to the degree-5 cubature ([`crate::acquisition::quadrature_gap`]):
    /// the rule becomes ĝ + κ·√(s_g² + e_q²), so a point whose ĝ the rule cannot resolve
    /// (f curving sharply at the scale of the noise) does not win on an optimistic ĝ.
    pub recommendation_quadrature_error: bool,
    /// Whether the recommendation's s includes the support error e_s at each trial: how far
    /// ĝ there moves without the trial's own observation
    /// ([`crate::acquisition::support_gap`]). A trial whose low ĝ rests on its single lucky
    /// (or cliff-edge) evaluation then does not win on it.
    pub recommendation_support_error: bool,
    /// Every m-th trial (trial index divisible by m; 0 = never) re-evaluates the current
    /// recommendation while fewer than [`ANSWER_CHECK_SUPPORT`] of the study's trials were
    /// meant within its noise ball (±σ per axis). Each repeat runs at a new perturbation,
    /// so the answer's ĝ comes to rest on several samples of its own noise ball instead of
    /// one evaluation that may have been lucky, or beside a cliff the kernel smooths over.
    pub answer_check_every: u32,
    /// How the greedy search polishes its best batch points.
    pub acquisition_polish: AcquisitionPolish,
    /// Whether Boltzmann draws of one call, and draws near pending trials, are redrawn when
    /// they land within the input-noise ball of each other.
    pub separate_draws: bool,
    /// Whether the GP is fitted at the executed parameters workers report (a model of f,
    /// integrated over the noise) rather than at the intended ones (a noisy model of g).
    pub use_executed_parameters: bool,
    /// Slice-sampling sweeps a refit burns in when it starts from the previous fit's last
    /// sample (a fit with none always burns in 100).
    pub warm_burn_in_sweeps: usize,
    /// Slice-sampling sweeps per kept hyperparameter sample (1: consecutive sweeps).
    pub mcmc_thinning: usize,
    /// A warm refit's slice bracket per coordinate, in standard deviations of the previous
    /// fit's samples (0: the authors' fixed width 6 for every coordinate).
    pub slice_width_sds: f64,
    /// The unit-cube axes of each categorical parameter (see `space`), whose proposals are
    /// evaluated at one-hot vertices. Set from the search space by
    /// [`crate::strategy::build_strategy`]; empty for all-numeric spaces.
    pub categorical_blocks: Vec<std::ops::Range<usize>>,
}

/// Per-axis ESS share of the robust preset's adaptive Boltzmann density, 10^(−1/2): β is
/// raised until 10^(−d/2) of a uniform candidate set carries the weight — 1% at d = 4 (one
/// or two of 128 candidates), 32% at d = 1, where the paper's β = 1 floor usually already
/// holds. Measured (docs/quality.md): an absolute 5% explored too long in 4-D, an absolute
/// 1% made the 1-D search greedy (rkhs stuck on the sharp peak); per axis, one constant
/// serves both. `10^(-1/2)`⁴ is exactly 0.01 in f64 (`config::tests`). The share is of the
/// temperature set, sized like the sampler's uniform stage, so the two are one setting: at
/// d = 4 an 8× larger stage (an ESS of ten candidates) and a share of 10^(−3/4) per axis (an
/// ESS floored at one) both measured worse on michalewicz4 (docs/quality.md, session 17).
pub const ROBUST_ESS_SHARE_PER_AXIS: f64 = 0.316_227_766_016_837_94;

/// β of the POWER density, and the floor of the ADAPTIVE one, when the spec gives none:
/// p ∝ A, as the authors ran it.
pub const DEFAULT_BOLTZMANN_BETA: f64 = 1.0;

/// T of the TEMPERED density when the spec gives none.
pub const DEFAULT_TEMPERATURE: f64 = 0.4;

/// The paper's fixed observation-noise variance (a nugget, in standardized units), also the
/// level used whenever the noise is not learned and the spec gives none.
pub const PAPER_OBSERVATION_NOISE: f64 = 1e-4;

/// The share of candidates the adaptive density's ESS is held to in `dim` dimensions.
pub fn adaptive_ess_share(per_axis: f64, dim: usize) -> f64 {
    per_axis.powi(i32::try_from(dim).unwrap_or(i32::MAX))
}

/// The paper's burn-in of every refit, 100 slice-sampling sweeps (docs/design.md §4.4).
pub const PAPER_BURN_IN_SWEEPS: usize = 100;

/// The robust preset's burn-in of a refit warm-started from the previous fit's last sample.
/// Measured (`cargo run --release -p robopt-engine --example hyper_mixing`, docs/performance.md
/// "The refit"): at n = 100, d = 4 the hyperparameters' integrated autocorrelation times are
/// 1–8 sweeps, and after a study's 40 warm refits the kept samples match a long reference
/// chain as well with 10 or 20 burn-in sweeps as with the paper's 100. Per report since the
/// warm fit ([`crate::gp::warm_burn_in`]): a BACKGROUND refit after a burst of k
/// reports burns in 10·k, at most 100.
pub const ROBUST_WARM_BURN_IN_SWEEPS: usize = 10;

/// The robust preset's sweeps per kept hyperparameter sample. The paper keeps 10 consecutive
/// sweeps, which at autocorrelation times of up to 8 sweeps are a few independent draws from
/// one corner of the posterior; every fifth sweep spreads the 10 samples over 50, so the
/// ensemble's spread (and with it s_g) sees more of the posterior. With the 10-sweep burn-in
/// a refit costs 60 sweeps instead of 110 (0.56× the CPU); on the full protocol the quality
/// did not move (paired against the paper's sampler budget: michalewicz4 +0.05 ± 0.27, push4
/// +0.03 ± 0.16, docs/quality.md).
pub const ROBUST_MCMC_THINNING: usize = 5;

/// The robust preset's slice bracket for a warm refit: this many standard deviations of
/// each hyperparameter over the previous fit's samples, with no stepping out
/// ([`crate::mcmc::Brackets::from_samples`]). The authors' w = 6 with step-out suits a cold
/// start from the prior; on a posterior whose standard deviations are 0.1–0.5 it costs about
/// six log-density evaluations per update, against 1.6 here. Any fixed bracket samples the
/// same posterior. Measured (`hyper_mixing`, docs/performance.md "Slice brackets from the
/// previous fit"): 3.8× fewer evaluations per refit at n = 100, d = 4, with the final
/// samples as close to a long reference chain as under the authors' brackets.
pub const ROBUST_SLICE_WIDTH_SDS: f64 = 4.0;

/// κ of the robust preset's recommendation ĝ + κ·s_g: one posterior standard deviation of
/// pessimism, so a point the model has seen once, and luckily, does not win on its mean.
pub const ROBUST_RECOMMENDATION_KAPPA: f64 = 1.0;

/// Trials meant within the recommendation's noise ball (its own trial included) after which
/// `answer_check_every` stops re-evaluating it: the trial and two repeats at independent
/// perturbations, enough to expose an answer whose ĝ rested on one lucky draw.
pub const ANSWER_CHECK_SUPPORT: usize = 3;

/// The robust preset's `answer_check_every`: every fifth trial re-evaluates the answer until
/// [`ANSWER_CHECK_SUPPORT`] trials sit in its noise ball, about 13 of 100 evaluations.
/// Measured on the full protocol (docs/quality.md, "An additive kernel", session 18): over the
/// additive mix it is level on all seven settings and meets every mean target there. push4
/// goes from 0.473 to 0.415 and beats BO resolved. It costs rover4 σ 0.015 one search tail
/// (2.38; mean 0.405, 19 of 20 runs below 0.6). Over the Spartan kernel alone (session 16) it
/// cost michalewicz4 and the rover more; the mix's model no longer needs those evaluations for
/// the search.
pub const ROBUST_ANSWER_CHECK_EVERY: u32 = 5;

impl AlgorithmSettings {
    /// The paper's settings for a `dim`-dimensional study with the given strategy.
    pub fn paper_defaults(strategy: StrategyKind, dim: usize) -> Self {
        Self {
            strategy,
            input_noise: vec![0.0; dim],
            initial_trials: default_initial_trials(dim),
            seed: 0,
            kernel: KernelKind::Spartan,
            additive_kernel: false,
            hyperparameters: HyperparameterMethod::Mcmc,
            unscented_alpha: 1.0,
            unscented_kappa: 0.0,
            unscented_variant: UnscentedVariant::Paper,
            boltzmann: BoltzmannForm::Power { beta: DEFAULT_BOLTZMANN_BETA },
            glie_schedule: false,
            output_scaling: OutputScaling::Standardize,
            learn_observation_noise: false,
            observation_noise: PAPER_OBSERVATION_NOISE,
            preset: Preset::Paper,
            boltzmann_sampler: BoltzmannSampler::MetropolisHastings,
            recommendation_kappa: 0.0,
            recommend_model_optimum: false,
            recommendation_quadrature_error: false,
            recommendation_support_error: false,
            answer_check_every: 0,
            acquisition_polish: AcquisitionPolish::NelderMead,
            separate_draws: false,
            use_executed_parameters: false,
            warm_burn_in_sweeps: PAPER_BURN_IN_SWEEPS,
            mcmc_thinning: 1,
            slice_width_sds: 0.0,
            categorical_blocks: Vec::new(),
        }
    }

    /// robopt's robust defaults ([`Preset::Robust`]): the paper's model, mixed with an
    /// additive kernel from d = 2 on (at d = 1 the "additive" part is one more stationary
    /// kernel on the same axis, no structure of its own), and the paper's transform, with
    /// learned observation noise (y at x is a noisy sample of g(x), not a value to
    /// interpolate), the recommendation ĝ + κ·s_g with the rule's quadrature error in s and
    /// searched in the best trial's noise ball, re-evaluated every fifth trial until three
    /// trials sit in its noise ball, the adaptive Boltzmann density drawn by
    /// importance resampling, and draws kept apart.
    pub fn robust_defaults(strategy: StrategyKind, dim: usize) -> Self {
        Self {
            boltzmann: BoltzmannForm::Adaptive {
                min_beta: DEFAULT_BOLTZMANN_BETA,
                ess_share_per_axis: ROBUST_ESS_SHARE_PER_AXIS,
            },
            additive_kernel: dim >= 2,
            learn_observation_noise: true,
            preset: Preset::Robust,
            boltzmann_sampler: BoltzmannSampler::ImportanceResampling,
            recommendation_kappa: ROBUST_RECOMMENDATION_KAPPA,
            recommend_model_optimum: true,
            recommendation_quadrature_error: true,
            answer_check_every: ROBUST_ANSWER_CHECK_EVERY,
            separate_draws: true,
            use_executed_parameters: true,
            warm_burn_in_sweeps: ROBUST_WARM_BURN_IN_SWEEPS,
            mcmc_thinning: ROBUST_MCMC_THINNING,
            slice_width_sds: ROBUST_SLICE_WIDTH_SDS,
            ..Self::paper_defaults(strategy, dim)
        }
    }

    /// The defaults of `preset`.
    pub fn defaults(preset: Preset, strategy: StrategyKind, dim: usize) -> Self {
        match preset {
            Preset::Robust => Self::robust_defaults(strategy, dim),
            Preset::Paper => Self::paper_defaults(strategy, dim),
        }
    }

    /// Whether any dimension has input noise.
    pub fn has_input_noise(&self) -> bool {
        self.input_noise.iter().any(|&s| s > 0.0)
    }
}

/// The default initial design size, max(5, 5·d).
pub fn default_initial_trials(dim: usize) -> u32 {
    u32::try_from(5 * dim.max(1)).unwrap_or(u32::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_per_axis_share_is_exactly_one_percent_in_four_dimensions() {
        // The 4-D ablations and quick-suite runs were made with an absolute share of 0.01:
        // the per-axis form reproduces them bit for bit.
        assert_eq!(adaptive_ess_share(ROBUST_ESS_SHARE_PER_AXIS, 4), 0.01);
        assert!((adaptive_ess_share(ROBUST_ESS_SHARE_PER_AXIS, 2) - 0.1).abs() < 1e-16);
        assert_eq!(adaptive_ess_share(ROBUST_ESS_SHARE_PER_AXIS, 1), ROBUST_ESS_SHARE_PER_AXIS);
    }
}
