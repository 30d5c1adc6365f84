//! Shared set-up of the Suggest/refit benchmarks: a study state at n observations in d
//! dimensions, fitted the way the server fits it (warm-started from the fit at n − 1).

// Each bench binary uses a different subset of these helpers.
#![allow(dead_code)]

use robopt_engine::config::{
    AlgorithmSettings, HyperparameterMethod, KernelKind, Preset, StrategyKind, UnscentedVariant,
};
use robopt_engine::rng::{stage_rng, Stage};
use robopt_engine::space::UnitPoint;
use robopt_engine::strategy::{
    BoltzmannSampler, Dataset, FittedModel, ModelStrategy, Observation, ProposalContext, SelectionSettings,
    Strategy, WarmStart,
};
use robopt_engine::{sobol, EngineError};
use std::sync::Arc;
use std::time::Duration;

/// One benchmark configuration.
#[derive(Debug, Clone, Copy)]
pub struct Case {
    pub kind: StrategyKind,
    pub method: HyperparameterMethod,
    pub n: usize,
    pub dim: usize,
    /// The Boltzmann sampler (UBO_BOLTZ only).
    pub sampler: BoltzmannSampler,
    /// The preset the other settings come from.
    pub preset: Preset,
}

impl Case {
    /// robopt's default (robust preset, UBO_BOLTZ with MCMC) at n observations in `dim`
    /// dimensions: the case both benches set beside the paper's settings (at d = 4).
    pub fn robust_default(n: usize, dim: usize) -> Case {
        Case {
            kind: StrategyKind::UboBoltz,
            method: HyperparameterMethod::Mcmc,
            n,
            dim,
            sampler: BoltzmannSampler::ImportanceResampling,
            preset: Preset::Robust,
        }
    }

    pub fn label(&self) -> String {
        let method = match self.method {
            HyperparameterMethod::Mcmc => "MCMC",
            HyperparameterMethod::Map => "MAP",
        };
        let sampler = match (self.kind, self.sampler) {
            (StrategyKind::UboBoltz, BoltzmannSampler::MetropolisHastings) => "-paperMH",
            _ => "",
        };
        let preset = match self.preset {
            Preset::Robust => "-robust",
            Preset::Paper => "",
        };
        let exact = if exact_integral() && self.kind != StrategyKind::Bo { "-exact" } else { "" };
        let additive = if additive_off() && self.preset == Preset::Robust { "-noadditive" } else { "" };
        let checks = if answer_checks() && self.preset == Preset::Robust { "-checks" } else { "" };
        format!(
            "{}{sampler}{preset}{exact}{additive}{checks}/{}/n{}/d{}",
            self.kind.name(),
            method,
            self.n,
            self.dim
        )
    }

    /// The paper's settings for UBO strategies (Spartan, σ = 0.02); BO uses Matérn-5/2 ARD,
    /// the usual plain-BO model, and no input noise.
    pub fn settings(&self) -> AlgorithmSettings {
        let mut settings = AlgorithmSettings::defaults(self.preset, self.kind, self.dim);
        settings.hyperparameters = self.method;
        settings.boltzmann_sampler = self.sampler;
        settings.initial_trials = 5;
        // The Suggests timed here are acquisition proposals. An answer check (the robust
        // preset's every fifth trial, n = 100 among them) proposes the recommendation
        // instead, whose cost is the "recommendation" column; ROBOPT_BENCH_ANSWER_CHECKS=1
        // keeps the preset's checks, to time those Suggests.
        if !answer_checks() {
            settings.answer_check_every = 0;
        }
        if self.kind == StrategyKind::Bo {
            settings.kernel = KernelKind::Matern52Ard;
        } else {
            settings.input_noise = vec![0.02; self.dim];
            if exact_integral() {
                settings.kernel = KernelKind::SquaredExponentialArd;
                settings.unscented_variant = UnscentedVariant::Exact;
                settings.additive_kernel = false;
            }
        }
        if additive_off() {
            settings.additive_kernel = false;
        }
        settings
    }
}

/// `ROBOPT_BENCH_EXACT=1`: UBO cases use the squared-exponential kernel and the EXACT
/// integral instead of Spartan and sigma points, to time one against the other.
pub fn exact_integral() -> bool {
    std::env::var("ROBOPT_BENCH_EXACT").is_ok_and(|value| !value.is_empty() && value != "0")
}

/// `ROBOPT_BENCH_ADDITIVE=0`: the robust preset without its additive kernel mix, to time the
/// mix's share of the work.
pub fn additive_off() -> bool {
    std::env::var("ROBOPT_BENCH_ADDITIVE").is_ok_and(|value| value == "0")
}

/// `ROBOPT_BENCH_ANSWER_CHECKS=1`: keep the robust preset's answer checks (off otherwise).
pub fn answer_checks() -> bool {
    std::env::var("ROBOPT_BENCH_ANSWER_CHECKS").is_ok_and(|value| value == "1")
}

/// A smooth multimodal test function on [0, 1]^d (minimized).
pub fn objective(x: &[f64]) -> f64 {
    x.iter()
        .enumerate()
        .map(|(i, &v)| (3.0 * std::f64::consts::PI * v + i as f64).sin() * 0.5 + (v - 0.3).powi(2))
        .sum()
}

/// `n` observations: Sobol points perturbed by a deterministic pseudo-random shift.
pub fn dataset(n: usize, dim: usize) -> Dataset {
    let observations = sobol::points(dim, 0, n)
        .into_iter()
        .enumerate()
        .map(|(i, p)| {
            let x: Vec<f64> =
                p.0.iter()
                    .enumerate()
                    .map(|(j, v)| (v + 0.013 * ((i * 7 + j * 3) % 11) as f64).fract())
                    .collect();
            Observation { y: objective(&x), x: UnitPoint(x), executed: None }
        })
        .collect();
    Dataset { observations }
}

/// The study state of `case`: its strategy, the data at n, and the warm start of the fit
/// at n − 1.
pub struct Prepared {
    pub case: Case,
    pub strategy: ModelStrategy,
    pub data: Dataset,
    pub warm: Option<WarmStart>,
    pub fitted: Arc<dyn FittedModel>,
    /// The fit at n − 1, prepared as a BACKGROUND server prepares its fits.
    pub previous: Arc<dyn FittedModel>,
}

pub fn prepare(case: Case) -> Result<Prepared, EngineError> {
    let strategy = ModelStrategy::with_selection(&case.settings(), case.dim, SelectionSettings::default())?;
    let data = dataset(case.n, case.dim);
    let previous = Dataset { observations: data.observations[..case.n - 1].to_vec() };
    let previous = strategy.fit(
        &previous,
        None,
        &mut stage_rng(1, previous.observations.len() as u64, Stage::Fit, 0),
    )?;
    previous.prepare();
    // The server records every fit's answer as it lands (its history), so a BACKGROUND
    // Suggest's parent has computed it.
    previous.recommend();
    let warm = previous.warm_start();
    let fitted = refit(&strategy, &data, warm.as_ref())?;
    Ok(Prepared { case, strategy, data, warm, fitted, previous })
}

/// One refit after a new observation (what the server does once per report).
pub fn refit(
    strategy: &ModelStrategy,
    data: &Dataset,
    warm: Option<&WarmStart>,
) -> Result<Arc<dyn FittedModel>, EngineError> {
    strategy.fit(data, warm, &mut stage_rng(1, data.observations.len() as u64, Stage::Fit, 0))
}

/// A freshly fitted model with none of its lazily shared state built yet, as the first
/// Suggest after a refit sees it (conditioning on the same data rebuilds the factors only).
pub fn fresh(prepared: &Prepared) -> Result<Arc<dyn FittedModel>, EngineError> {
    prepared.fitted.condition_on(&prepared.data)
}

/// One Suggest of one point after the initial design.
pub fn suggest(model: &dyn FittedModel, n: usize, salt: u64) -> Result<Vec<UnitPoint>, EngineError> {
    let ctx = ProposalContext { next_trial_index: n as u64, pending: &[] };
    model.propose(&ctx, 1, &mut stage_rng(1, n as u64, Stage::Propose, salt))
}

/// CPU time consumed by the calling thread (CLOCK_THREAD_CPUTIME_ID): on a machine shared
/// with other jobs, wall time includes waiting for a core, CPU time does not.
pub fn thread_cpu_time() -> Duration {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid out-pointer and the clock id a constant Linux supports.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return Duration::ZERO;
    }
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}
