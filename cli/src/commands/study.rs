//! `robopt study create|list|show|delete|export|import`.
//!
//! A spec is built in two layers: a base — a JSON file (`--spec`), a built-in evaluator's
//! search space and goal (`--from-evaluator`), or nothing — and then the flags, which
//! override the base field by field. So `--spec base.json --name run-2 --seed 2` gives a
//! sibling study without editing the file. The result is checked with
//! `robopt_client::spec::validate` before any connection is made.

use std::path::PathBuf;

use clap::{Args, Subcommand, ValueEnum};
use robopt_client::pb;
use robopt_client::spec;

use super::{connect, read_input, transfer};
use crate::failure::usage;
use crate::output::{self, Format};
use crate::Cli;

/// `robopt study …`.
#[derive(Debug, Subcommand)]
pub enum StudyCommand {
    /// Create a study (idempotent: the same spec again returns the existing study).
    ///
    /// From flags:
    ///   robopt study create --name arm --param kp=double:0.1:10:log --param steps=int:1:5 --goal maximize
    ///
    /// From a JSON StudySpec (proto3 JSON names; flags override its fields):
    ///   robopt study create --spec arm.json --seed 3
    ///
    /// From a built-in evaluator's search space and goal:
    ///   robopt study create --from-evaluator gm --name gm-1 --input-noise 0.02
    #[command(verbatim_doc_comment)]
    Create(CreateArgs),
    /// List all studies.
    List,
    /// Show one study: settings, parameters, trial counts.
    Show {
        /// Study name.
        name: String,
    },
    /// Delete a study and all its trials.
    Delete {
        /// Study name.
        name: String,
    },
    /// Print a study as JSON lines: its spec ({"spec": ...}), then every trial.
    ///
    ///   robopt study export arm > arm.jsonl
    #[command(verbatim_doc_comment)]
    Export {
        /// Study name.
        name: String,
    },
    /// Re-create an exported study here: its spec, then its completed trials (with their
    /// values, categories, executed parameters and notes; new dense ids).
    ///
    ///   robopt --server http://other:50051 study import arm.jsonl --name arm-copy
    #[command(verbatim_doc_comment)]
    Import {
        /// A file written by `study export`; "-" reads stdin.
        file: PathBuf,
        /// Name the study this instead of the exported name.
        #[arg(long)]
        name: Option<String>,
    },
}

/// Flags of `study create`.
#[derive(Debug, Args)]
pub struct CreateArgs {
    /// Study name; required unless --spec or --from-evaluator provides one.
    #[arg(long)]
    pub name: Option<String>,
    /// A parameter, repeatable: NAME=double:MIN:MAX[:log] or NAME=int:MIN:MAX.
    #[arg(long = "param", value_name = "NAME=KIND:MIN:MAX")]
    pub params: Vec<String>,
    /// Whether lower or higher values are better [default: minimize].
    #[arg(long, value_enum)]
    pub goal: Option<GoalArg>,
    /// How trials are chosen [default: ubo-boltz].
    #[arg(long, value_enum)]
    pub strategy: Option<StrategyArg>,
    /// The defaults of the optimizer's options [default: robust].
    #[arg(long, value_enum)]
    pub preset: Option<PresetArg>,
    /// When hyperparameters are re-sampled after new data [default: background].
    #[arg(long, value_enum)]
    pub refit: Option<RefitArg>,
    /// Input noise σ in unit-cube units: one value, or one per parameter (comma-separated).
    #[arg(long, value_delimiter = ',', value_name = "SIGMA")]
    pub input_noise: Vec<f64>,
    /// Sobol trials before the model is used [default: max(5, 5·d)].
    #[arg(long, value_name = "N")]
    pub initial_trials: Option<u32>,
    /// Random seed, recorded with the study [default: 0].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Seconds a suggested trial stays leased without a report or heartbeat [default: 3600].
    #[arg(long, value_name = "SECONDS")]
    pub lease_seconds: Option<u32>,
    /// A StudySpec in proto3 JSON, bare or as {"spec": {...}}; "-" reads stdin.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["params", "from_evaluator"])]
    pub spec: Option<PathBuf>,
    /// Use a built-in evaluator's parameters, bounds and goal (see `robopt evaluators`).
    #[arg(long, value_name = "NAME", conflicts_with = "params")]
    pub from_evaluator: Option<String>,
}

/// `--goal`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum GoalArg {
    /// Lower is better.
    Minimize,
    /// Higher is better.
    Maximize,
}

impl From<GoalArg> for pb::Goal {
    fn from(goal: GoalArg) -> pb::Goal {
        match goal {
            GoalArg::Minimize => pb::Goal::Minimize,
            GoalArg::Maximize => pb::Goal::Maximize,
        }
    }
}

/// `--preset`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum PresetArg {
    /// robopt's defaults: learned observation noise, robust recommendation, adaptive Boltzmann.
    Robust,
    /// The RA-L 2021 paper's settings exactly (for reproductions).
    Paper,
}

impl From<PresetArg> for pb::Preset {
    fn from(preset: PresetArg) -> pb::Preset {
        match preset {
            PresetArg::Robust => pb::Preset::Robust,
            PresetArg::Paper => pb::Preset::Paper,
        }
    }
}

/// `--refit`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum RefitArg {
    /// Suggest never waits for MCMC: the newest fit conditioned on all data, refit behind.
    Background,
    /// Suggest waits for a refit on exactly its data: reproducible from seed and history.
    Synchronous,
}

impl From<RefitArg> for pb::RefitMode {
    fn from(refit: RefitArg) -> pb::RefitMode {
        match refit {
            RefitArg::Background => pb::RefitMode::Background,
            RefitArg::Synchronous => pb::RefitMode::Synchronous,
        }
    }
}

/// `--strategy`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum StrategyArg {
    /// Unscented BO with Boltzmann selection (robust to input noise; diverse parallel trials).
    UboBoltz,
    /// Unscented BO, greedy.
    Ubo,
    /// Plain BO with expected improvement, greedy.
    Bo,
    /// The Sobol sequence, no model.
    Sobol,
    /// Uniform random, no model.
    Random,
}

impl From<StrategyArg> for pb::Strategy {
    fn from(strategy: StrategyArg) -> pb::Strategy {
        match strategy {
            StrategyArg::UboBoltz => pb::Strategy::UboBoltz,
            StrategyArg::Ubo => pb::Strategy::Ubo,
            StrategyArg::Bo => pb::Strategy::Bo,
            StrategyArg::Sobol => pb::Strategy::Sobol,
            StrategyArg::Random => pb::Strategy::Random,
        }
    }
}

/// Runs a `study` subcommand and returns what to print.
pub async fn run(cli: &Cli, command: &StudyCommand, format: Format) -> anyhow::Result<String> {
    match command {
        StudyCommand::Create(args) => {
            let base = match &args.spec {
                Some(path) => spec::study_spec_from_json(&read_input(path)?)?,
                None => pb::StudySpec::default(),
            };
            let spec = build_spec(base, args)?;
            let study = connect(cli).await?.create_study(spec).await?;
            render_study(&study, format)
        }
        StudyCommand::List => {
            let studies = connect(cli).await?.list_studies().await?;
            match format {
                Format::Json => output::json_list(&studies),
                _ => Ok(output::studies_table(&studies)),
            }
        }
        StudyCommand::Show { name } => render_study(&connect(cli).await?.get_study(name).await?, format),
        StudyCommand::Delete { name } => {
            let deleted = connect(cli).await?.delete_study(name).await?;
            match format {
                Format::Json => output::json_one(&deleted),
                _ => Ok(format!("deleted study {name} and its {} trial(s)\n", deleted.deleted_trials)),
            }
        }
        StudyCommand::Export { name } => {
            let client = connect(cli).await?;
            let study = client.get_study(name).await?;
            let trials = client.list_trials(name, &[]).await?;
            transfer::export_lines(&study.spec.unwrap_or_default(), &trials)
        }
        StudyCommand::Import { file, name } => {
            let (mut spec, trials) = transfer::parse_export(&read_input(file)?)?;
            if let Some(name) = name {
                spec.name.clone_from(name);
            }
            spec::validate(&spec)?;
            let (completed, skipped) = transfer::completed_trials(&trials);
            let client = connect(cli).await?;
            let study = client.create_study(spec).await?;
            if study.trial_count > 0 {
                return Err(usage(format!(
                    "study {:?} already exists here with {} trial(s); import into a new name with --name",
                    study.name, study.trial_count
                )));
            }
            let added = transfer::add_in_batches(&client, &study.name, completed).await?;
            Ok(format!(
                "imported study {}: {added} completed trial(s); {skipped} other trial(s) (failed, pending or stale) are not importable\n",
                study.name
            ))
        }
    }
}

fn render_study(study: &pb::Study, format: Format) -> anyhow::Result<String> {
    match format {
        Format::Json => output::json_one(study),
        _ => Ok(output::study_details(study)),
    }
}

/// Gives `spec` the evaluator's search space (its parameters as LINEAR doubles) and goal, so
/// a study made for a benchmark optimizes exactly the benchmark's box.
pub fn adopt_evaluator_space(spec: &mut pb::StudySpec, evaluator: &dyn robopt_benchmarks::Evaluator) {
    spec.parameters = evaluator
        .parameters()
        .iter()
        .map(|parameter| pb::ParameterSpec {
            name: parameter.name.clone(),
            kind: Some(pb::parameter_spec::Kind::Double(pb::DoubleRange {
                min: parameter.lower,
                max: parameter.upper,
                scale: pb::Scale::Linear as i32,
            })),
        })
        .collect();
    spec.goal = match evaluator.goal() {
        robopt_benchmarks::Goal::Minimize => pb::Goal::Minimize,
        robopt_benchmarks::Goal::Maximize => pb::Goal::Maximize,
    } as i32;
}

/// The spec `study create` sends: `base` (from `--spec`, or empty) with the evaluator's
/// search space if `--from-evaluator` is given, then every flag that was given applied on
/// top, then validated.
pub fn build_spec(mut spec: pb::StudySpec, args: &CreateArgs) -> anyhow::Result<pb::StudySpec> {
    if let Some(name) = &args.from_evaluator {
        let evaluator = robopt_benchmarks::get(name).map_err(|error| usage(error.to_string()))?;
        spec.name = evaluator.name().to_string();
        adopt_evaluator_space(&mut spec, evaluator.as_ref());
    }
    if let Some(name) = &args.name {
        spec.name = name.clone();
    }
    if spec.name.is_empty() {
        return Err(usage("the study needs a name: give --name NAME"));
    }
    if !args.params.is_empty() {
        spec.parameters =
            args.params.iter().map(|text| spec::parse_parameter(text)).collect::<Result<_, _>>()?;
    }
    if spec.parameters.is_empty() {
        return Err(usage(format!(
            "the study needs at least one parameter: give --param {} (repeatable), --spec FILE or --from-evaluator NAME",
            spec::PARAMETER_SYNTAX
        )));
    }
    if let Some(goal) = args.goal {
        spec.goal = pb::Goal::from(goal) as i32;
    }
    if let Some(lease_seconds) = args.lease_seconds {
        spec.lease_seconds = Some(lease_seconds);
    }
    let has_algorithm_flags = args.strategy.is_some()
        || args.preset.is_some()
        || args.refit.is_some()
        || !args.input_noise.is_empty()
        || args.initial_trials.is_some()
        || args.seed.is_some();
    if has_algorithm_flags {
        let algorithm = spec.algorithm.get_or_insert_with(Default::default);
        if let Some(strategy) = args.strategy {
            algorithm.strategy = pb::Strategy::from(strategy) as i32;
        }
        if let Some(preset) = args.preset {
            algorithm.preset = pb::Preset::from(preset) as i32;
        }
        if let Some(refit) = args.refit {
            algorithm.refit_mode = pb::RefitMode::from(refit) as i32;
        }
        if !args.input_noise.is_empty() {
            algorithm.input_noise = args.input_noise.clone();
        }
        if let Some(initial_trials) = args.initial_trials {
            algorithm.initial_trials = Some(initial_trials);
        }
        if let Some(seed) = args.seed {
            algorithm.seed = Some(seed);
        }
    }
    spec::validate(&spec)?;
    Ok(spec)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    /// Parses `study create ARGS…` the way the binary does and builds the spec, with
    /// `file` standing in for the contents of `--spec`.
    fn create(args: &[&str], file: Option<&str>) -> anyhow::Result<pb::StudySpec> {
        let cli = Cli::try_parse_from(["robopt", "study", "create"].iter().chain(args))?;
        let crate::Command::Study(StudyCommand::Create(create_args)) = cli.command else { unreachable!() };
        let base = match file {
            Some(text) => spec::study_spec_from_json(text)?,
            None => pb::StudySpec::default(),
        };
        build_spec(base, &create_args)
    }

    fn double(name: &str, min: f64, max: f64, scale: pb::Scale) -> pb::ParameterSpec {
        pb::ParameterSpec {
            name: name.into(),
            kind: Some(pb::parameter_spec::Kind::Double(pb::DoubleRange { min, max, scale: scale as i32 })),
        }
    }

    #[test]
    fn flags_build_the_whole_spec() {
        let spec = create(
            &[
                "--name",
                "arm",
                "--param",
                "kp=double:0.1:10:log",
                "--param",
                "steps=int:1:5",
                "--goal",
                "maximize",
                "--strategy",
                "ubo-boltz",
                "--input-noise",
                "0.02,0.01",
                "--initial-trials",
                "8",
                "--seed",
                "3",
                "--lease-seconds",
                "60",
            ],
            None,
        )
        .unwrap();
        let expected = pb::StudySpec {
            name: "arm".into(),
            parameters: vec![
                double("kp", 0.1, 10.0, pb::Scale::Log),
                pb::ParameterSpec {
                    name: "steps".into(),
                    kind: Some(pb::parameter_spec::Kind::Integer(pb::IntegerRange { min: 1.0, max: 5.0 })),
                },
            ],
            goal: pb::Goal::Maximize as i32,
            algorithm: Some(pb::AlgorithmConfig {
                strategy: pb::Strategy::UboBoltz as i32,
                input_noise: vec![0.02, 0.01],
                initial_trials: Some(8),
                seed: Some(3),
                ..Default::default()
            }),
            lease_seconds: Some(60),
        };
        assert_eq!(spec, expected);
    }

    #[test]
    fn unset_flags_leave_server_defaults_in_place() {
        let spec = create(&["--name", "s", "--param", "x=double:0:1"], None).unwrap();
        assert_eq!(spec.goal, pb::Goal::Unspecified as i32);
        assert_eq!(spec.algorithm, None);
        assert_eq!(spec.lease_seconds, None);
    }

    #[test]
    fn flags_override_the_json_spec_field_by_field() {
        let file = r#"{"name": "base", "parameters": [{"name": "x", "double": {"min": 0, "max": 1}}],
                       "goal": "MAXIMIZE", "algorithm": {"strategy": "BO", "seed": 1}}"#;
        let spec = create(&["--spec", "base.json", "--name", "run-2", "--seed", "2"], Some(file)).unwrap();
        assert_eq!(spec.name, "run-2");
        assert_eq!(spec.goal, pb::Goal::Maximize as i32);
        let algorithm = spec.algorithm.unwrap();
        assert_eq!(algorithm.strategy, pb::Strategy::Bo as i32);
        assert_eq!(algorithm.seed, Some(2));
    }

    #[test]
    fn spec_and_param_flags_conflict() {
        let error = create(&["--spec", "f.json", "--param", "x=double:0:1"], None).unwrap_err();
        assert!(error.to_string().contains("cannot be used with"), "{error}");
    }

    #[test]
    fn a_name_and_a_parameter_are_required_with_a_hint() {
        let error = create(&["--param", "x=double:0:1"], None).unwrap_err();
        assert!(error.to_string().contains("give --name NAME"), "{error}");
        let error = create(&["--name", "s"], None).unwrap_err();
        assert!(error.to_string().contains("--param NAME=double:MIN:MAX[:log]"), "{error}");
    }

    #[test]
    fn bad_param_flags_report_the_flag_text() {
        let error = create(&["--name", "s", "--param", "x=double:1:0"], None).unwrap_err();
        assert_eq!(error.to_string(), "parameter \"x=double:1:0\": min must be less than max, got [1, 0]");
    }

    #[test]
    fn invalid_combinations_are_caught_before_connecting() {
        let error =
            create(&["--name", "s", "--param", "x=double:0:1", "--param", "x=int:0:3"], None).unwrap_err();
        assert!(error.to_string().contains("\"x\" is defined twice"), "{error}");
        let error = create(&["--name", "s", "--param", "x=double:0:1", "--input-noise", "0.1,0.1"], None)
            .unwrap_err();
        assert!(
            error
                .to_string()
                .contains("input_noise: give one value for every parameter or one per parameter (1), got 2"),
            "{error}"
        );
        let error =
            create(&["--name", "s", "--param", "x=double:0:1", "--strategy", "cma"], None).unwrap_err();
        assert!(error.to_string().contains("invalid value 'cma'"), "{error}");
    }

    #[test]
    fn from_evaluator_copies_names_bounds_and_goal() {
        let evaluator = robopt_benchmarks::get("gm").unwrap();
        let spec = create(&["--from-evaluator", "gm", "--input-noise", "0.02"], None).unwrap();
        assert_eq!(spec.name, "gm");
        assert_eq!(spec.goal, pb::Goal::Maximize as i32, "gm is a maximization benchmark");
        let expected: Vec<pb::ParameterSpec> = evaluator
            .parameters()
            .iter()
            .map(|p| double(&p.name, p.lower, p.upper, pb::Scale::Linear))
            .collect();
        assert_eq!(spec.parameters, expected);
        assert_eq!(spec.parameters.len(), 2);
        assert_eq!(spec.algorithm.unwrap().input_noise, [0.02]);
        let renamed = create(&["--from-evaluator", "michalewicz4", "--name", "m4-run"], None).unwrap();
        assert_eq!((renamed.name.as_str(), renamed.parameters.len()), ("m4-run", 4));
        assert_eq!(renamed.goal, pb::Goal::Minimize as i32);
    }

    #[test]
    fn unknown_evaluators_list_the_known_ones() {
        let error = create(&["--from-evaluator", "rover5"], None).unwrap_err();
        assert!(error.to_string().contains("rover4"), "{error}");
        assert_eq!(crate::failure::code_of(&error), tonic::Code::InvalidArgument);
    }
}
