//! `robopt experiment`: the paper's experiments through the real service (docs/design.md §6).
//!
//! For every repetition and method it creates a study, lets real workers (the `robopt-worker`
//! library, over gRPC) optimize it with input noise on the executed parameters, asks for the
//! recommendation at every checkpoint and scores it by the integrated outcome g, then writes
//! the raw run, the CSV curves, the markdown table and the plot. Repetitions are the outer
//! loop, so a partial experiment already compares every method; finished runs are kept on
//! disk and skipped when the same command is run again, so an interrupted experiment resumes.
//!
//! - [`plan`]: methods, the paper's per-problem settings, seeds (common random numbers).
//! - [`runner`]: one run against the server.
//! - [`results`]: the files a run leaves, and resuming.
//! - [`summary`]: mean and 95% interval per checkpoint; CSV and markdown.
//! - [`plot`]: the PNG.

pub mod plan;
pub mod plot;
pub mod results;
pub mod runner;
pub mod summary;

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use clap::Args;
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use robopt_client::{Client, ConnectOptions};
use robopt_evaluators::{EvalError, Evaluator, EvaluatorChoice, Goal};

use crate::commands::embedded::EmbeddedServer;
use crate::failure::usage;
use crate::Cli;
use plan::{parse_methods, problem_defaults, Method, Repetitions};
use results::{OutputDir, RunRecord, Settings};
use runner::Runner;

/// `robopt experiment`.
#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// The objective: a built-in evaluator (`robopt evaluators`), or `socket` with --socket.
    #[arg(long, value_name = "NAME")]
    pub problem: String,
    /// Methods to compare: bo, ubo, ubo-boltz (also sobol, random), each optionally with -xK
    /// for K concurrent workers on one study.
    #[arg(long, default_value = "bo,ubo,ubo-boltz,ubo-boltz-x4", value_name = "LIST")]
    pub methods: String,
    /// Repetitions per method.
    #[arg(long, default_value_t = 20, value_name = "R")]
    pub reps: u32,
    /// Run only shard I of N of the repetitions (r with (r − 1) mod N = I − 1), so several
    /// processes or machines can share one experiment (the reports cover every finished run).
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// Evaluations after the initial design.
    #[arg(long, default_value_t = 100, value_name = "B")]
    pub budget: u64,
    /// Initial Sobol trials [default: the paper's for the problem, else max(5, 5·d)].
    #[arg(long, value_name = "N")]
    pub initial: Option<u32>,
    /// Input noise σ in unit-cube units [default: the paper's for the problem, else 0.02].
    #[arg(long, value_name = "SIGMA")]
    pub sigma: Option<f64>,
    /// Perturbations in the integrated outcome g (Monte Carlo samples).
    #[arg(long, default_value_t = 1000, value_name = "N")]
    pub mc: usize,
    /// Score the recommendation after every K evaluations (and after the last).
    #[arg(long, default_value_t = 1, value_name = "K")]
    pub metric_every: u64,
    /// Output directory [default: experiment-PROBLEM-sigmaSIGMA]; rerunning with the same
    /// flags resumes what is there.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Experiment seed: repetition r of every method uses the same seeds derived from it.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// host:port of the socket evaluator, for --problem socket.
    #[arg(long, value_name = "ADDR")]
    pub socket: Option<String>,
    /// Seconds to wait for a socket evaluator's reply.
    #[arg(long, default_value_t = 60.0, value_name = "SECONDS")]
    pub socket_timeout: f64,
    /// Run nothing: rewrite the reports from the finished runs of repetitions 1..=--reps in
    /// the output directory (e.g. after shards added runs). Reports always cover --methods
    /// first, then every other method with runs there.
    #[arg(long)]
    pub report_only: bool,
    /// AlgorithmConfig fields in proto3 JSON laid over every method's, for ablations, e.g.
    /// '{"recommendationKappa": 0}' (recorded in experiment.json; a resumed run must match).
    #[arg(long, value_name = "JSON")]
    pub algorithm: Option<String>,
}

/// Whether finished runs already in the output directory count.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExecuteMode {
    /// Keep them and run only what is missing (an interrupted experiment resumes).
    Resume,
    /// Start over: earlier runs and settings there are replaced (the demo).
    Fresh,
    /// Run nothing; report what is there.
    ReportOnly,
}

/// What an experiment produced.
pub struct Outcome {
    /// Its settings.
    pub settings: Settings,
    /// Every finished run in the directory (also other shards'), repetition-major.
    pub runs: Vec<RunRecord>,
    /// The curves, in method order.
    pub curves: Vec<summary::Curve>,
    /// The files written.
    pub files: Vec<PathBuf>,
}

/// An experiment resolved from its flags and checked: what `execute` needs. The demo builds
/// its flags and goes through here too, so both check and default the same way.
pub struct Plan {
    /// The objective.
    pub evaluator: Arc<dyn Evaluator>,
    /// The methods, in the order given.
    pub methods: Vec<Method>,
    /// The settings that fix the numbers.
    pub settings: Settings,
    /// The repetitions this process runs.
    pub reps: Repetitions,
    /// The output directory.
    pub out: PathBuf,
}

impl Plan {
    /// Resolves the evaluator, parses the methods and checks the settings; a bad flag is a
    /// usage error naming it.
    pub fn from_args(args: &ExperimentArgs) -> anyhow::Result<Plan> {
        let evaluator = resolve_evaluator(args)?;
        let methods = parse_methods(&args.methods).map_err(usage)?;
        let settings = settings_for(args, evaluator.as_ref())?;
        let reps = match &args.shard {
            Some(text) => Repetitions::shard(args.reps, text).map_err(usage)?,
            None => Repetitions::all(args.reps),
        };
        if reps.is_empty() && args.reps > 0 {
            return Err(usage(format!(
                "--shard {} of --reps {} selects no repetitions; use fewer shards",
                args.shard.as_deref().unwrap_or_default(),
                args.reps
            )));
        }
        let out = args
            .out
            .clone()
            .unwrap_or_else(|| PathBuf::from(format!("experiment-{}-sigma{}", args.problem, settings.sigma)));
        Ok(Plan { evaluator, methods, settings, reps, out })
    }
}

/// Runs `robopt experiment` and returns the summary to print.
pub async fn run(cli: &Cli, args: &ExperimentArgs) -> anyhow::Result<String> {
    let Plan { evaluator, methods, settings, reps, out } = Plan::from_args(args)?;
    let mode = if args.report_only { ExecuteMode::ReportOnly } else { ExecuteMode::Resume };
    let outcome = execute(cli, evaluator, settings, &methods, reps, &out, mode).await?;
    let mut text = summary::markdown(&outcome.settings, &outcome.curves);
    text.push_str(&summary::comparisons_markdown(&summary::comparisons(&outcome.settings, &outcome.runs)));
    text.push('\n');
    for file in &outcome.files {
        text.push_str(&format!("wrote {}\n", file.display()));
    }
    Ok(text)
}

/// The problem's evaluator: a native one, or a client of a socket evaluator. Wrong flags
/// are usage errors; a socket evaluator that does not answer is not.
fn resolve_evaluator(args: &ExperimentArgs) -> anyhow::Result<Arc<dyn Evaluator>> {
    robopt_evaluators::resolve(EvaluatorChoice {
        flag: "--problem",
        name: &args.problem,
        socket: args.socket.as_deref(),
        socket_timeout: args.socket_timeout,
        socket_space: None,
    })
    .map_err(|error| match error {
        EvalError::Config(_) | EvalError::UnknownEvaluator { .. } => usage(error.to_string()),
        other => other.into(),
    })
}

/// The settings from the flags and the problem's defaults, checked.
fn settings_for(args: &ExperimentArgs, evaluator: &dyn Evaluator) -> anyhow::Result<Settings> {
    let defaults = problem_defaults(&args.problem);
    let sigma = args.sigma.unwrap_or(defaults.sigma);
    let mut problems = Vec::new();
    if !(sigma.is_finite() && (0.0..=0.5).contains(&sigma)) {
        problems.push(format!("--sigma {sigma} must be in [0, 0.5] (unit-cube units)"));
    }
    if args.reps == 0 {
        problems.push("--reps must be at least 1".to_string());
    }
    if args.budget == 0 {
        problems.push("--budget must be at least 1".to_string());
    }
    if args.mc == 0 {
        problems.push("--mc must be at least 1".to_string());
    }
    if args.metric_every == 0 {
        problems.push("--metric-every must be at least 1".to_string());
    }
    if args.initial == Some(0) {
        problems.push("--initial must be at least 1".to_string());
    }
    let algorithm = match &args.algorithm {
        None => None,
        Some(text) => match serde_json::from_str::<serde_json::Value>(text) {
            Ok(value @ serde_json::Value::Object(_)) => {
                // Check it now: every field must be an AlgorithmConfig field of the right type.
                if let Err(error) =
                    robopt_client::json::from_value::<robopt_client::pb::AlgorithmConfig>(value.clone())
                {
                    problems.push(format!("--algorithm is not an AlgorithmConfig: {error}"));
                }
                Some(value)
            }
            _ => {
                problems.push("--algorithm must be a JSON object of AlgorithmConfig fields".to_string());
                None
            }
        },
    };
    if !problems.is_empty() {
        return Err(usage(problems.join("; ")));
    }
    Ok(Settings {
        problem: args.problem.clone(),
        goal: evaluator.goal().as_str().to_string(),
        parameters: evaluator.parameters().iter().map(|p| p.name.clone()).collect(),
        sigma,
        initial: args.initial.or(defaults.initial),
        budget: args.budget,
        mc: args.mc,
        metric_every: args.metric_every,
        seed: args.seed,
        algorithm,
    })
}

/// A short stable hash of the settings (FNV-1a of their JSON), for study names.
fn settings_tag(settings: &Settings) -> String {
    let json = serde_json::to_string(settings).unwrap_or_default();
    let hash =
        json.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3));
    format!("{:08x}", hash >> 32)
}

/// Runs every missing run of `methods` × this process's `reps` into `out`, against `--server` or an embedded
/// server, rewriting the reports after each run; returns what is on disk at the end.
pub async fn execute(
    cli: &Cli,
    evaluator: Arc<dyn Evaluator>,
    settings: Settings,
    methods: &[Method],
    reps: Repetitions,
    out: &std::path::Path,
    mode: ExecuteMode,
) -> anyhow::Result<Outcome> {
    let out = OutputDir::create(out)?;
    if mode == ExecuteMode::Fresh {
        out.clear()?;
    }
    out.adopt_settings(&settings)?;
    // The reports cover the methods given, then every other method with runs in the directory.
    let mut reported: Vec<Method> = methods.to_vec();
    for method in out.methods_on_disk()? {
        if !reported.contains(&method) {
            reported.push(method);
        }
    }
    let method_names: Vec<String> = reported.iter().map(ToString::to_string).collect();
    if mode == ExecuteMode::ReportOnly {
        let runs = finished_runs(&out, &reported, reps.count)?;
        let files = write_reports(&out, &settings, &method_names, &runs)?;
        let curves = summary::curves(&method_names, &runs);
        return Ok(Outcome { settings, runs, curves, files });
    }
    let (client, embedded) = match &cli.server {
        Some(_) => (crate::commands::connect(cli).await?, None),
        None => {
            let server = EmbeddedServer::start().await?;
            let client = Client::connect(ConnectOptions::new(server.url())).await?;
            (client, Some(server))
        }
    };
    let runner = Runner { client, evaluator, tag: settings_tag(&settings), settings: settings.clone() };
    let progress = Progress::new((methods.len() * reps.len()) as u64);
    if let Some(server) = &embedded {
        progress.line(&format!(
            "embedded robopt server on {} (data in {})",
            server.url(),
            server.data_dir().display()
        ));
    }
    let mut files = Vec::new();
    let work = async {
        for rep in reps.iter() {
            for method in methods {
                if out.load_run(method, rep)?.is_some() {
                    progress.overall.inc(1);
                    continue;
                }
                progress.start_run(&settings.problem, method, rep, reps.count);
                let record = runner
                    .run(method, rep, &progress.run)
                    .await
                    .with_context(|| format!("{} {method} rep {rep}", settings.problem))?;
                out.save_run(method, &record)?;
                progress.finish_run(&settings, &record);
                // Reports cover every finished run on disk, also those of other shards.
                let runs = finished_runs(&out, &reported, reps.count)?;
                files = write_reports(&out, &settings, &method_names, &runs)?;
            }
        }
        anyhow::Ok(())
    };
    let result = tokio::select! {
        result = work => result,
        _ = robopt_process::shutdown_signal("experiment") => Err(usage(format!(
            "interrupted; finished runs are kept in {} — run the same command again to resume",
            out.root().display()
        ))),
    };
    progress.clear();
    if let Some(server) = embedded {
        server.stop().await?;
    }
    result?;
    let runs = finished_runs(&out, &reported, reps.count)?;
    if files.is_empty() {
        files = write_reports(&out, &settings, &method_names, &runs)?;
    }
    let curves = summary::curves(&method_names, &runs);
    Ok(Outcome { settings, runs, curves, files })
}

/// Every finished run of `methods` × repetitions 1..=`count` in `out`, repetition-major.
fn finished_runs(out: &OutputDir, methods: &[Method], count: u32) -> anyhow::Result<Vec<RunRecord>> {
    let mut runs = Vec::new();
    for rep in 1..=count {
        for method in methods {
            runs.extend(out.load_run(method, rep)?);
        }
    }
    Ok(runs)
}

/// Writes the CSVs, the markdown table and the plot for the runs so far.
fn write_reports(
    out: &OutputDir,
    settings: &Settings,
    methods: &[String],
    runs: &[RunRecord],
) -> anyhow::Result<Vec<PathBuf>> {
    let curves = summary::curves(methods, runs);
    let mut files = vec![
        out.write("curves.csv", &summary::runs_csv(runs)?)?,
        out.write("curves_mean.csv", &summary::curves_csv(&curves)?)?,
        out.write(
            "summary.md",
            (summary::markdown(settings, &curves)
                + &summary::comparisons_markdown(&summary::comparisons(settings, runs)))
                .as_bytes(),
        )?,
    ];
    let png = out.root().join(format!("{}.png", settings.problem));
    let reps = curves.iter().map(|c| c.wall_seconds.n).max().unwrap_or(0);
    let title = format!(
        "{} — σ = {}, {} rep{}, mean ± 95% CI",
        settings.problem,
        settings.sigma,
        reps,
        if reps == 1 { "" } else { "s" }
    );
    let higher_is_better = settings.goal == Goal::Maximize.as_str();
    let better = if higher_is_better { "higher" } else { "lower" };
    plot::draw(
        &png,
        &title,
        &format!("integrated outcome g(x̃) ({better} is better)"),
        higher_is_better,
        &curves,
    )?;
    files.push(png);
    let finals: Vec<plot::Finals> = methods
        .iter()
        .map(|method| plot::Finals {
            method: method.clone(),
            values: runs
                .iter()
                .filter(|run| &run.method == method)
                .filter_map(|run| run.checkpoints.last().map(|c| c.g))
                .collect(),
        })
        .collect();
    let finals_png = out.root().join(format!("{}-final.png", settings.problem));
    plot::draw_finals(
        &finals_png,
        &format!(
            "{} — σ = {}, g after the last evaluation, every repetition",
            settings.problem, settings.sigma
        ),
        &format!("final integrated outcome g(x̃) ({better} is better)"),
        &finals,
    )?;
    files.push(finals_png);
    Ok(files)
}

/// The progress display: runs overall and the current run's evaluations on a terminal; one
/// line per finished run otherwise (logs, CI).
struct Progress {
    multi: MultiProgress,
    overall: ProgressBar,
    run: ProgressBar,
    terminal: bool,
}

impl Progress {
    fn new(total_runs: u64) -> Progress {
        let terminal = std::io::stderr().is_terminal();
        let target = if terminal { ProgressDrawTarget::stderr() } else { ProgressDrawTarget::hidden() };
        let multi = MultiProgress::with_draw_target(target);
        let bar_style = |template: &str| {
            ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar())
        };
        let overall = multi.add(ProgressBar::new(total_runs));
        overall.set_style(bar_style(
            "runs  [{bar:30.cyan/blue}] {pos}/{len} · {elapsed_precise} elapsed, ~{eta} left",
        ));
        let run = multi.add(ProgressBar::new(1));
        run.set_style(bar_style("{prefix:>28} [{bar:30.green/white}] {pos}/{len} evaluations · {per_sec}"));
        Progress { multi, overall, run, terminal }
    }

    fn line(&self, text: &str) {
        if self.terminal {
            let _ = self.multi.println(text);
        } else {
            eprintln!("{text}");
        }
    }

    fn start_run(&self, problem: &str, method: &Method, rep: u32, reps: u32) {
        self.run.set_prefix(format!("{problem} {method} rep {rep}/{reps}"));
        self.run.reset();
    }

    fn finish_run(&self, settings: &Settings, record: &RunRecord) {
        self.overall.inc(1);
        let last = record.checkpoints.last();
        self.line(&format!(
            "{} {} rep {}: g = {} after {} evaluations, {:.1} s",
            settings.problem,
            record.method,
            record.rep,
            last.map_or("?".to_string(), |c| format!("{:.4}", c.g)),
            last.map_or(0, |c| c.evaluations),
            record.wall_seconds
        ));
    }

    fn clear(&self) {
        let _ = self.multi.clear();
    }
}
