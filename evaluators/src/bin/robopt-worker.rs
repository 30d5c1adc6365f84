//! `robopt-worker`: evaluates robopt trials with the native benchmark evaluators or a socket
//! evaluator. `list` shows the evaluators, `eval` scores points read from stdin, and `run`
//! pulls trials from a robopt server (the library's [`robopt_evaluators::worker::run`] does
//! the work; this file parses flags, wires signals and draws progress).
//!
//! Exit codes: 0 success; 1 `eval` met bad lines (the good ones still printed); 2 an error
//! (bad flags, unreachable server, a pull loop stopped on an error).

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use robopt_client::{Client, ConnectOptions};
use robopt_evaluators::socket::SocketSpace;
use robopt_evaluators::worker::{self, identity, Observer, TracingObserver, WorkerConfig, WorkerEvent};
use robopt_evaluators::{Evaluator, EvaluatorChoice, Goal};
use std::io::{self, BufRead, IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Evaluate robopt trials with the paper's benchmarks or an objective served over TCP.
#[derive(Parser)]
#[command(name = "robopt-worker", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Log format on stderr.
    #[arg(long, global = true, value_enum, default_value_t = LogFormat::Text)]
    log_format: LogFormat,
}

/// Log line format.
#[derive(Clone, Copy, ValueEnum)]
enum LogFormat {
    /// Human-readable lines.
    Text,
    /// One JSON object per line.
    Json,
}

#[derive(Subcommand)]
enum Command {
    /// List the native evaluators with their dimension, bounds and goal.
    List {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Evaluate points from stdin: one JSON array per line (original units), one JSON value per
    /// line on stdout (`null` for a bad line, whose error goes to stderr).
    Eval {
        #[command(flatten)]
        source: EvaluatorArgs,
        /// Use the objective's own randomness (e.g. push's velocity noise), seeded by --seed.
        #[arg(long)]
        original_noise: bool,
        /// Seed of --original-noise.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Integrated outcome g(x) = mean of f(x + ε_j) over fixed perturbations ε_j ~ N(0, σ²I)
    /// (unit-cube units, not clipped): one JSON array per stdin line (original units), one
    /// `{"mean": …, "std_dev": …}` per stdout line. The metric of the paper's experiments.
    Integrate {
        #[command(flatten)]
        source: EvaluatorArgs,
        /// Input-noise σ in unit-cube units.
        #[arg(long)]
        sigma: f64,
        /// Number of Monte Carlo perturbations.
        #[arg(long, default_value_t = 1000)]
        samples: usize,
        /// Seed of the perturbations (the same seed gives common random numbers).
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Pull trials from a robopt server and report their values: K concurrent loops of
    /// Suggest → evaluate → Report. SIGINT/SIGTERM finish and report the running evaluations;
    /// a second signal exits at once.
    Run(RunArgs),
}

/// Which evaluator, and how to reach it if it is a socket.
#[derive(Args)]
struct EvaluatorArgs {
    /// Evaluator name (see `list`), or `socket` with --socket.
    #[arg(long)]
    evaluator: String,
    /// host:port of a socket evaluator (newline-delimited JSON over TCP).
    #[arg(long)]
    socket: Option<String>,
    /// JSON file with the socket objective's space (`{"name", "dim", "lower", "upper", "names",
    /// "goal"}`), for servers without `describe`; by default the worker asks the server.
    #[arg(long, requires = "socket")]
    socket_spec: Option<PathBuf>,
    /// Seconds to wait for a socket evaluator's reply.
    #[arg(long, default_value_t = 60.0)]
    socket_timeout: f64,
}

#[derive(Args)]
struct RunArgs {
    /// robopt server URL; several, comma-separated, for replicas sharing one database (calls
    /// are balanced over them and go on through the others while one is down).
    #[arg(long, env = "ROBOPT_SERVER", default_value = "http://127.0.0.1:50051")]
    server: String,
    /// Study to work on; its parameters must match the evaluator's (by name, or by position).
    #[arg(long)]
    study: String,
    #[command(flatten)]
    source: EvaluatorArgs,
    /// Number of concurrent pull loops, each with its own worker id.
    #[arg(long, default_value_t = 1)]
    concurrency: usize,
    /// Stop when the study has this many COMPLETED trials.
    #[arg(long)]
    max_trials: Option<u64>,
    /// Simulated input noise σ in unit-cube units: evaluate at x + ε, report for x with x + ε
    /// as executed_parameters.
    #[arg(long, default_value_t = 0.0)]
    input_noise: f64,
    /// Use the objective's own randomness (e.g. push's velocity noise).
    #[arg(long)]
    original_noise: bool,
    /// Seed of all noise draws (default: random, logged so the run can be repeated).
    #[arg(long)]
    seed: Option<u64>,
    /// File holding the server's bearer token.
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// PEM file of the CA that signed the server's TLS certificate (for https:// URLs).
    #[arg(long)]
    tls_ca: Option<PathBuf>,
    /// Worker ids are PREFIX/slot (default host/slot, stable across restarts so a restarted
    /// worker gets its leased trials back). Give each worker process on one host its own.
    #[arg(long, visible_alias = "worker-id")]
    worker_id_prefix: Option<String>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let progress = ProgressBar::hidden();
    init_tracing(cli.log_format, progress.clone());
    let outcome = match cli.command {
        Command::List { json } => list(json).map(|()| ExitCode::SUCCESS),
        Command::Eval { source, original_noise, seed } => eval(&source, original_noise, seed),
        Command::Integrate { source, sigma, samples, seed } => integrate(&source, sigma, samples, seed),
        Command::Run(args) => run(args, progress),
    };
    match outcome {
        Ok(code) => code,
        Err(error) => {
            eprintln!("robopt-worker: {error:#}");
            ExitCode::from(2)
        }
    }
}

/// Logs go to stderr through the progress bar (if one is drawn), so lines do not tear it.
fn init_tracing(format: LogFormat, progress: ProgressBar) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let writer = move || BarWriter(progress.clone());
    // Colour only for a person watching; files and pipes get plain text.
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(io::stderr().is_terminal())
        .with_writer(writer);
    match format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().init(),
    }
}

/// Writes a log record to stderr with the progress bar lifted out of the way.
struct BarWriter(ProgressBar);

impl Write for BarWriter {
    fn write(&mut self, buffer: &[u8]) -> io::Result<usize> {
        self.0.suspend(|| io::stderr().write_all(buffer))?;
        Ok(buffer.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        io::stderr().flush()
    }
}

/// `list`: a table (or JSON) of the registry, the same as `robopt evaluators` prints.
fn list(json: bool) -> Result<()> {
    let infos = robopt_evaluators::EvaluatorInfo::all();
    let text = if json {
        robopt_evaluators::info::to_json(&infos)
    } else {
        robopt_evaluators::info::to_table(&infos)
    };
    io::stdout().lock().write_all(text.as_bytes())?;
    Ok(())
}

/// The evaluator named on the command line: a native one, or a socket client.
fn resolve_evaluator(args: &EvaluatorArgs) -> Result<Arc<dyn Evaluator>> {
    let socket_space = match (&args.socket_spec, args.evaluator.as_str()) {
        (Some(path), "socket") => {
            let text =
                std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            Some(SocketSpace::from_json(&text).with_context(|| format!("in {}", path.display()))?)
        }
        _ => None,
    };
    Ok(robopt_evaluators::resolve(EvaluatorChoice {
        flag: "--evaluator",
        name: &args.evaluator,
        socket: args.socket.as_deref(),
        socket_timeout: args.socket_timeout,
        socket_space,
    })?)
}

/// `eval`: one JSON array per stdin line → one JSON value per stdout line.
fn eval(args: &EvaluatorArgs, original_noise: bool, seed: u64) -> Result<ExitCode> {
    let evaluator = resolve_evaluator(args)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    map_stdin_points("evaluated", |x| {
        let value =
            if original_noise { evaluator.evaluate_noisy(&x, &mut rng) } else { evaluator.evaluate(&x) };
        value.map(serde_json::Value::from).map_err(|e| e.to_string())
    })
}

/// `integrate`: g(x) for each stdin line, over one perturbation set shared by all lines.
fn integrate(args: &EvaluatorArgs, sigma: f64, samples: usize, seed: u64) -> Result<ExitCode> {
    let evaluator = resolve_evaluator(args)?;
    let perturbations =
        robopt_evaluators::integrated::Perturbations::draw(evaluator.dimension(), sigma, samples, seed)?;
    map_stdin_points("integrated", |x| {
        robopt_evaluators::integrated::integrated_outcome(evaluator.as_ref(), &x, &perturbations)
            .map(|g| serde_json::json!({ "mean": g.mean, "std_dev": g.std_dev }))
            .map_err(|e| e.to_string())
    })
}

/// Reads one JSON array of numbers per stdin line, writes `point_to_json`'s answer per line
/// (`null` for a bad line, whose error goes to stderr, so output lines stay aligned with
/// input lines). Exits 1 at the end if any line was bad; a closed stdout pipe is success.
fn map_stdin_points(
    verb: &str,
    mut point_to_json: impl FnMut(Vec<f64>) -> Result<serde_json::Value, String>,
) -> Result<ExitCode> {
    let mut out = io::stdout().lock();
    let mut bad_lines = 0usize;
    for (index, line) in io::stdin().lock().lines().enumerate() {
        let line = line.context("reading stdin")?;
        if line.trim().is_empty() {
            continue;
        }
        let result = serde_json::from_str::<Vec<f64>>(&line)
            .map_err(|e| format!("not a JSON array of numbers ({e})"))
            .and_then(&mut point_to_json);
        let printed = match result {
            Ok(value) => writeln!(out, "{value}"),
            Err(reason) => {
                bad_lines += 1;
                eprintln!("robopt-worker: line {}: {reason}", index + 1);
                writeln!(out, "null")
            }
        };
        match printed.and_then(|()| out.flush()) {
            Ok(()) => {}
            // A closed pipe (`| head`) means the reader has what it wanted.
            Err(error) if error.kind() == io::ErrorKind::BrokenPipe => return Ok(ExitCode::SUCCESS),
            Err(error) => return Err(error).context("writing stdout"),
        }
    }
    if bad_lines > 0 {
        eprintln!("robopt-worker: {bad_lines} line(s) could not be {verb}");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

/// `run`: connect, resolve the evaluator, run the pull loops until done or signalled.
fn run(args: RunArgs, progress: ProgressBar) -> Result<ExitCode> {
    let runtime =
        tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting tokio")?;
    runtime.block_on(run_async(args, progress))
}

async fn run_async(args: RunArgs, progress: ProgressBar) -> Result<ExitCode> {
    let token = match &args.token_file {
        Some(path) => Some(
            std::fs::read_to_string(path)
                .with_context(|| format!("reading token file {}", path.display()))?
                .trim()
                .to_string(),
        ),
        None => None,
    };
    let options =
        ConnectOptions { token, tls_ca: args.tls_ca.clone(), ..ConnectOptions::new(args.server.clone()) };
    let client = Client::connect(options).await.with_context(|| format!("connecting to {}", args.server))?;
    let source = args.source;
    // A socket evaluator dials and asks `describe` with blocking I/O.
    let evaluator = tokio::task::spawn_blocking(move || resolve_evaluator(&source)).await??;
    let seed = args.seed.unwrap_or_else(rand::random);
    let prefix = args.worker_id_prefix.clone().unwrap_or_else(identity::default_prefix);
    tracing::info!(
        study = args.study.as_str(),
        evaluator = evaluator.name(),
        concurrency = args.concurrency,
        seed,
        worker_ids = format!("{prefix}/0..{}", args.concurrency.saturating_sub(1)),
        "starting pull loops (use --seed {seed} to repeat this run's noise)"
    );
    let config = WorkerConfig {
        concurrency: args.concurrency,
        max_trials: args.max_trials,
        input_noise: args.input_noise,
        original_noise: args.original_noise,
        seed,
        worker_id_prefix: prefix,
        ..WorkerConfig::new(args.study.clone())
    };
    let on_terminal = io::stderr().is_terminal();
    let observer: Arc<dyn Observer> = if on_terminal {
        Arc::new(BarObserver::new(progress.clone(), args.max_trials, evaluator.goal()))
    } else {
        Arc::new(TracingObserver)
    };
    let summary = worker::run(client, evaluator, config, observer, shutdown_signal()).await?;
    if on_terminal {
        progress.finish_and_clear();
    }
    tracing::info!(
        completed = summary.completed,
        failed = summary.failed,
        rejected_reports = summary.rejected_reports,
        "worker finished"
    );
    if summary.errors.is_empty() {
        return Ok(ExitCode::SUCCESS);
    }
    for (slot, error) in &summary.errors {
        eprintln!("robopt-worker: loop {slot}: {error}");
    }
    Ok(ExitCode::from(2))
}

/// Completes on the first SIGINT or SIGTERM; a second one exits the process at once (the
/// running trials' leases then expire on the server, which is safe, just slower).
async fn shutdown_signal() {
    robopt_process::shutdown_signal("worker").await;
    tracing::warn!("stopping: finishing and reporting running evaluations (signal again to exit now)");
    tokio::spawn(async {
        robopt_process::shutdown_signal("worker").await;
        eprintln!("robopt-worker: second signal; exiting without reporting");
        std::process::exit(130);
    });
}

/// Draws progress on a terminal: completed trials (of --max-trials, if given), failures, and
/// the best value so far.
struct BarObserver {
    bar: ProgressBar,
    goal: Goal,
    state: Mutex<BarState>,
}

/// What the bar's message shows.
#[derive(Default)]
struct BarState {
    best: Option<f64>,
    failed: u64,
}

impl BarObserver {
    fn new(bar: ProgressBar, max_trials: Option<u64>, goal: Goal) -> BarObserver {
        bar.set_draw_target(indicatif::ProgressDrawTarget::stderr());
        let template = match max_trials {
            Some(total) => {
                bar.set_length(total);
                "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} trials  {msg}"
            }
            None => "{spinner} [{elapsed_precise}] {pos} trials  {msg}",
        };
        if let Ok(style) = ProgressStyle::with_template(template) {
            bar.set_style(style);
        }
        bar.enable_steady_tick(Duration::from_millis(200));
        BarObserver { bar, goal, state: Mutex::new(BarState::default()) }
    }
}

impl Observer for BarObserver {
    fn observe(&self, event: &WorkerEvent) {
        let mut state = self.state.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        match event {
            WorkerEvent::TrialCompleted { value, .. } => {
                let better = match (state.best, self.goal) {
                    (None, _) => true,
                    (Some(best), Goal::Minimize) => *value < best,
                    (Some(best), Goal::Maximize) => *value > best,
                };
                if better {
                    state.best = Some(*value);
                }
                self.bar.inc(1);
            }
            WorkerEvent::TrialFailed { .. } => state.failed += 1,
            WorkerEvent::TrialStarted { .. } | WorkerEvent::LoopStopped { .. } => {}
            // Problems are worth a log line even with the bar drawn.
            other => TracingObserver.observe(other),
        }
        let best = state.best.map_or_else(|| "-".to_string(), |best| format!("{best:.6}"));
        self.bar.set_message(format!("best {best}  failed {}", state.failed));
    }
}
