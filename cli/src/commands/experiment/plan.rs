//! What an experiment runs: the methods, the paper's settings per problem, and the seeds that
//! make repetitions reproducible and methods comparable (pure, unit-tested).

use std::fmt;
use std::str::FromStr;

use robopt_client::pb;

/// One column of the paper's figures: a strategy and how many workers share its study.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Method {
    /// The study's strategy.
    pub strategy: StrategyName,
    /// Concurrent pull loops on the one study (`-x4` = 4).
    pub workers: usize,
}

/// The strategies an experiment compares (the model-free ones are baselines of no figure).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum StrategyName {
    /// Plain BO: EI, greedy, best observed as the answer.
    Bo,
    /// Unscented BO: UEI, greedy, the unscented incumbent as the answer.
    Ubo,
    /// Unscented BO with Boltzmann selection (the paper's method).
    UboBoltz,
    /// UBO-Boltz with the GLIE schedule (β grows as log(t + 1), greedy in the limit): not in
    /// the paper's figures, but the variant to try where the sampler explores too long.
    UboBoltzGlie,
    /// robopt's default: UBO_BOLTZ under the robust preset (learned observation noise,
    /// ĝ + κ·s_g recommendation, adaptive Boltzmann temperature, separated draws).
    Robust,
    /// The Sobol sequence (a model-free baseline).
    Sobol,
    /// Uniform random (a model-free baseline).
    Random,
}

impl StrategyName {
    const ALL: [(StrategyName, &'static str); 7] = [
        (StrategyName::Bo, "bo"),
        (StrategyName::Ubo, "ubo"),
        (StrategyName::UboBoltz, "ubo-boltz"),
        (StrategyName::UboBoltzGlie, "ubo-boltz-glie"),
        (StrategyName::Robust, "robust"),
        (StrategyName::Sobol, "sobol"),
        (StrategyName::Random, "random"),
    ];

    /// The word used in `--methods` and file names.
    pub fn word(self) -> &'static str {
        Self::ALL.iter().find(|(strategy, _)| *strategy == self).map_or("?", |(_, word)| word)
    }

    /// Whether the study asks for the GLIE schedule of the Boltzmann policy.
    pub fn glie(self) -> bool {
        self == StrategyName::UboBoltzGlie
    }

    /// The preset of the study: the paper's for the paper's methods (so their runs stay the
    /// reproduction of docs/results.md), robopt's robust defaults for `robust`.
    pub fn preset(self) -> pb::Preset {
        match self {
            StrategyName::Robust => pb::Preset::Robust,
            _ => pb::Preset::Paper,
        }
    }

    /// The Boltzmann sampler the method asks for: the paper's methods keep the
    /// importance-resampling sampler their recorded runs used (it samples the paper's
    /// density, ~10× faster than its Metropolis–Hastings chain); `robust` takes its preset's.
    pub fn sampler(self) -> pb::BoltzmannSampler {
        match self {
            StrategyName::Robust => pb::BoltzmannSampler::Unspecified,
            _ => pb::BoltzmannSampler::ImportanceResampling,
        }
    }

    /// The wire enum.
    pub fn proto(self) -> pb::Strategy {
        match self {
            StrategyName::Bo => pb::Strategy::Bo,
            StrategyName::Ubo => pb::Strategy::Ubo,
            StrategyName::UboBoltz | StrategyName::UboBoltzGlie | StrategyName::Robust => {
                pb::Strategy::UboBoltz
            }
            StrategyName::Sobol => pb::Strategy::Sobol,
            StrategyName::Random => pb::Strategy::Random,
        }
    }
}

/// Most workers a method may ask for: more loops than this on one 2-core machine only queue.
pub const MAX_WORKERS: usize = 64;

impl FromStr for Method {
    type Err = String;

    /// `bo`, `ubo`, `ubo-boltz`, `sobol`, `random`, each optionally with `-xK` (K workers).
    fn from_str(text: &str) -> Result<Method, String> {
        let (base, workers) = match text.rsplit_once("-x") {
            Some((base, count)) if !count.is_empty() && count.chars().all(|c| c.is_ascii_digit()) => {
                let workers: usize =
                    count.parse().map_err(|_| format!("method {text:?}: bad worker count"))?;
                (base, workers)
            }
            _ => (text, 1),
        };
        if !(1..=MAX_WORKERS).contains(&workers) {
            return Err(format!("method {text:?}: the worker count must be 1 to {MAX_WORKERS}"));
        }
        let strategy =
            StrategyName::ALL.iter().find(|(_, word)| *word == base).map(|(s, _)| *s).ok_or_else(|| {
                let known: Vec<&str> = StrategyName::ALL.iter().map(|(_, word)| *word).collect();
                format!(
                    "unknown method {text:?}: use one of {} with an optional -xK suffix (K workers)",
                    known.join(", ")
                )
            })?;
        Ok(Method { strategy, workers })
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.workers == 1 {
            f.write_str(self.strategy.word())
        } else {
            write!(f, "{}-x{}", self.strategy.word(), self.workers)
        }
    }
}

/// Parses `--methods a,b,c` (no duplicates, at least one).
pub fn parse_methods(text: &str) -> Result<Vec<Method>, String> {
    let mut methods = Vec::new();
    for word in text.split(',').map(str::trim).filter(|w| !w.is_empty()) {
        let method: Method = word.parse()?;
        if methods.contains(&method) {
            return Err(format!("method {method} is listed twice in --methods"));
        }
        methods.push(method);
    }
    if methods.is_empty() {
        return Err("--methods needs at least one method, e.g. bo,ubo,ubo-boltz,ubo-boltz-x4".into());
    }
    Ok(methods)
}

/// The paper's settings for a problem (docs/design.md §6.1): input noise σ and initial Sobol
/// trials.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProblemDefaults {
    /// σ of the input noise, unit-cube units.
    pub sigma: f64,
    /// Initial Sobol design; `None` = the server's default max(5, 5·d).
    pub initial: Option<u32>,
}

/// The docs/design.md §6.1 table; problems outside it get σ = 0.02 and the server's initial
/// design.
/// rover4 is run at σ = 0.015 and 0.02 in the paper; 0.02 is its default here.
pub fn problem_defaults(problem: &str) -> ProblemDefaults {
    let (sigma, initial) = match problem {
        "rkhs" => (0.02, Some(5)),
        "gm" | "gm-a" => (0.02, Some(20)),
        "michalewicz4" => (0.02, Some(30)),
        "push3" => (0.02, Some(10)),
        "push4" => (0.01, Some(10)),
        "rover4" | "rover4default" => (0.02, Some(30)),
        _ => (0.02, None),
    };
    ProblemDefaults { sigma, initial }
}

/// The evaluation counts (after the initial design) at which the recommendation is scored:
/// 0, K, 2K, … and always `budget` itself.
pub fn checkpoints(budget: u64, every: u64) -> Vec<u64> {
    let every = every.max(1);
    let mut points: Vec<u64> = (0..=budget).step_by(every as usize).collect();
    if points.last() != Some(&budget) {
        points.push(budget);
    }
    points
}

/// SplitMix64: one well-mixed 64-bit value per input, so nearby seeds give unrelated streams.
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The seeds of one repetition. They depend on the experiment seed and the repetition only,
/// never on the method: every method of a repetition starts from the same study seed, gets
/// the same input-noise stream and is scored on the same perturbations (common random
/// numbers), so differences between methods are the methods'.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RepSeeds {
    /// The study's `algorithm.seed`.
    pub study: u64,
    /// The workers' seed (input noise on the executed parameters).
    pub workers: u64,
    /// The perturbations of the integrated outcome g.
    pub metric: u64,
}

impl RepSeeds {
    /// The seeds of repetition `rep` (1-based) of an experiment seeded with `seed`.
    pub fn new(seed: u64, rep: u32) -> RepSeeds {
        let base = splitmix64(seed ^ splitmix64(u64::from(rep)));
        // The study seed travels as a proto uint64 but JSON tools read it as a double:
        // keep it below 2^53 so it survives a round trip through them.
        RepSeeds {
            study: splitmix64(base ^ 1) >> 11,
            workers: splitmix64(base ^ 2),
            metric: splitmix64(base ^ 3),
        }
    }
}

/// The repetitions one process runs: all of them, or a shard `I/N` — the repetitions r with
/// (r − 1) mod N = I − 1. Shards let several processes (or machines) share one experiment:
/// a repetition's seeds depend only on r, so the runs are the same whoever does them, and
/// processes on different shards of one output directory never run the same run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Repetitions {
    /// Repetitions of the whole experiment (1..=count).
    pub count: u32,
    /// This process's shard, 1-based.
    pub shard: u32,
    /// Number of shards.
    pub shards: u32,
}

impl Repetitions {
    /// All `count` repetitions in one process.
    pub fn all(count: u32) -> Repetitions {
        Repetitions { count, shard: 1, shards: 1 }
    }

    /// Shard `text` (`I/N`, 1 ≤ I ≤ N) of `count` repetitions.
    pub fn shard(count: u32, text: &str) -> Result<Repetitions, String> {
        let parsed = text
            .split_once('/')
            .and_then(|(i, n)| Some((i.trim().parse::<u32>().ok()?, n.trim().parse::<u32>().ok()?)));
        match parsed {
            Some((shard, shards)) if shard >= 1 && shard <= shards => {
                Ok(Repetitions { count, shard, shards })
            }
            _ => Err(format!("--shard {text:?} must be I/N with 1 ≤ I ≤ N, e.g. 1/2")),
        }
    }

    /// This process's repetitions, in increasing order.
    pub fn iter(&self) -> impl Iterator<Item = u32> + '_ {
        (1..=self.count).filter(|rep| (rep - 1) % self.shards == self.shard - 1)
    }

    /// How many repetitions this process runs.
    pub fn len(&self) -> usize {
        self.iter().count()
    }

    /// Whether this process runs none (a shard beyond the repetitions).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_split_the_repetitions_without_overlap_or_gaps() {
        let all: Vec<u32> = Repetitions::all(5).iter().collect();
        assert_eq!(all, [1, 2, 3, 4, 5]);
        let first: Vec<u32> = Repetitions::shard(5, "1/2").unwrap().iter().collect();
        let second: Vec<u32> = Repetitions::shard(5, " 2 / 2 ").unwrap().iter().collect();
        assert_eq!(first, [1, 3, 5]);
        assert_eq!(second, [2, 4]);
        assert!(Repetitions::shard(2, "3/3").unwrap().is_empty());
        for bad in ["0/2", "3/2", "1", "a/b", "1/0", ""] {
            let error = Repetitions::shard(5, bad).unwrap_err();
            assert!(error.contains("I/N"), "{bad}: {error}");
        }
    }

    #[test]
    fn methods_parse_with_and_without_worker_counts_and_print_back() {
        let methods = parse_methods("bo, ubo,ubo-boltz,ubo-boltz-x4").unwrap();
        let words: Vec<String> = methods.iter().map(ToString::to_string).collect();
        assert_eq!(words, ["bo", "ubo", "ubo-boltz", "ubo-boltz-x4"]);
        assert_eq!(methods[3], Method { strategy: StrategyName::UboBoltz, workers: 4 });
        assert_eq!("bo-x1".parse::<Method>().unwrap().to_string(), "bo");
        let glie: Method = "ubo-boltz-glie-x4".parse().unwrap();
        assert_eq!(glie, Method { strategy: StrategyName::UboBoltzGlie, workers: 4 });
        assert_eq!(glie.to_string(), "ubo-boltz-glie-x4");
        assert!(glie.strategy.glie() && !StrategyName::UboBoltz.glie());
        assert_eq!(glie.strategy.proto(), pb::Strategy::UboBoltz);
    }

    #[test]
    fn bad_methods_say_what_to_write() {
        let error = parse_methods("bo,boltz").unwrap_err();
        assert!(error.contains("unknown method \"boltz\"") && error.contains("ubo-boltz"), "{error}");
        assert!(parse_methods("bo,bo").unwrap_err().contains("twice"));
        assert!(parse_methods(" , ").unwrap_err().contains("at least one"));
        assert!(parse_methods("ubo-x0").unwrap_err().contains("1 to 64"));
        assert!(parse_methods("ubo-x999").unwrap_err().contains("1 to 64"));
    }

    #[test]
    fn problem_defaults_follow_the_design_table() {
        assert_eq!(problem_defaults("rkhs"), ProblemDefaults { sigma: 0.02, initial: Some(5) });
        assert_eq!(problem_defaults("push4"), ProblemDefaults { sigma: 0.01, initial: Some(10) });
        assert_eq!(problem_defaults("rover4").initial, Some(30));
        assert_eq!(problem_defaults("rover60").initial, None);
    }

    #[test]
    fn checkpoints_start_at_zero_and_always_end_at_the_budget() {
        assert_eq!(checkpoints(10, 5), [0, 5, 10]);
        assert_eq!(checkpoints(12, 5), [0, 5, 10, 12]);
        assert_eq!(checkpoints(3, 1), [0, 1, 2, 3]);
        assert_eq!(checkpoints(0, 1), [0]);
    }

    #[test]
    fn rep_seeds_differ_between_reps_and_streams_and_are_stable() {
        let (a, b) = (RepSeeds::new(1, 1), RepSeeds::new(1, 2));
        assert_ne!(a, b);
        assert_ne!(a, RepSeeds::new(2, 1));
        assert_eq!(a, RepSeeds::new(1, 1));
        assert!(a.study < 1 << 53 && a.study != a.workers && a.workers != a.metric);
    }
}
