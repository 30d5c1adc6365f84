//! Reproducible randomness: one named RNG algorithm, one stream per stage of a Suggest.
//!
//! `rand` documents `StdRng` as non-portable across versions, so the engine names its
//! algorithm. The server derives every RNG from the study seed and the number of trials the
//! study had when the call began, so the same seed and history give the same proposals.

use rand::SeedableRng;

/// The engine's RNG: ChaCha8, portable and fast.
pub type EngineRng = rand_chacha::ChaCha8Rng;

/// The stages of a call that draw random numbers, each on its own stream so that changing
/// how many draws one stage makes never shifts another stage's numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Stage {
    /// Hyperparameter fitting (MCMC or MAP restarts).
    Fit = 1,
    /// Proposing points (random designs, acquisition search, Boltzmann draws).
    Propose = 2,
}

/// The RNG for `stage` of a call made when the study held `n_trials` trials, with `salt`
/// distinguishing concurrent calls that must draw differently (e.g. a per-call counter).
pub fn stage_rng(study_seed: u64, n_trials: u64, stage: Stage, salt: u64) -> EngineRng {
    let mut rng = EngineRng::seed_from_u64(study_seed ^ salt.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    rng.set_stream((n_trials << 8) | stage as u64);
    rng
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn same_inputs_give_the_same_stream_and_stages_differ() {
        let a: u64 = stage_rng(7, 3, Stage::Fit, 0).random();
        let b: u64 = stage_rng(7, 3, Stage::Fit, 0).random();
        let c: u64 = stage_rng(7, 3, Stage::Propose, 0).random();
        let d: u64 = stage_rng(7, 4, Stage::Fit, 0).random();
        let e: u64 = stage_rng(7, 3, Stage::Fit, 1).random();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(a, d);
        assert_ne!(a, e);
    }
}
