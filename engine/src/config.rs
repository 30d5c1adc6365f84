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
}

/// The Boltzmann policy's density.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BoltzmannForm {
    /// p ∝ exp(β log A) = A^β.
    Power {
        /// Inverse temperature β.
        beta: f64,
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
}

impl AlgorithmSettings {
    /// The paper's settings for a `dim`-dimensional study with the given strategy.
    pub fn paper_defaults(strategy: StrategyKind, dim: usize) -> Self {
        Self {
            strategy,
            input_noise: vec![0.0; dim],
            initial_trials: default_initial_trials(dim),
            seed: 0,
            kernel: KernelKind::Spartan,
            hyperparameters: HyperparameterMethod::Mcmc,
            unscented_alpha: 1.0,
            unscented_kappa: 0.0,
            unscented_variant: UnscentedVariant::Paper,
            boltzmann: BoltzmannForm::Power { beta: 1.0 },
            glie_schedule: false,
            output_scaling: OutputScaling::Standardize,
            learn_observation_noise: false,
            observation_noise: 1e-4,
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
