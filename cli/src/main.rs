//! `robopt`: the command line for people and scripts.
//!
//! It only parses flags and prints: every RPC goes through the typed client in
//! `robopt-client`, and every spec rule lives there too. Results go to stdout —
//! an aligned table by default, JSON with `--json`, CSV for `trials --csv` — and errors go to
//! stderr as one line, `robopt: CODE: message`, with exit code 2.
//!
//! # Layout
//! - this file: global flags, the subcommand tree, exit codes.
//! - [`commands`]: one module per command group, each `async fn` taking a connection and an
//!   output sink.
//! - [`output`]: table, JSON and CSV rendering (pure functions, unit-tested).
//! - [`failure`]: turning any error into the one-line message and its gRPC code.

mod commands;
mod failure;
mod output;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use commands::study::StudyCommand;
use commands::trials::{BestArgs, ReportArgs, SuggestArgs, TrialsArgs};

/// Exit code for every error, as ripgrep does (clap's usage errors exit with 2 as well).
const EXIT_ERROR: u8 = 2;

/// robopt: robust Bayesian optimization as a service. Create a study, let workers pull
/// suggestions and report outcomes, read the recommendation.
#[derive(Debug, Parser)]
#[command(name = "robopt", version, about, long_about = None)]
pub struct Cli {
    /// Server URL (http://host:port, or https://host:port with --tls-ca), or several
    /// comma-separated for replicas of one database [default: http://127.0.0.1:50051;
    /// `experiment` and `demo` start an embedded server instead].
    #[arg(long, global = true, help_heading = "Global options", env = "ROBOPT_SERVER", value_name = "URL")]
    server: Option<String>,
    /// File holding the bearer token the server was started with (--auth-token-file).
    #[arg(
        long,
        global = true,
        help_heading = "Global options",
        env = "ROBOPT_TOKEN_FILE",
        value_name = "FILE"
    )]
    token_file: Option<PathBuf>,
    /// PEM file of the CA that signed the server's TLS certificate (for https:// URLs).
    #[arg(long, global = true, help_heading = "Global options", env = "ROBOPT_TLS_CA", value_name = "FILE")]
    tls_ca: Option<PathBuf>,
    /// Name to check the server's certificate against, if not the URL's host.
    #[arg(long, global = true, help_heading = "Global options", value_name = "NAME")]
    tls_domain: Option<String>,
    /// How many times to re-dial a server that is not up yet, with backoff.
    #[arg(long, global = true, help_heading = "Global options", default_value_t = 3, value_name = "N")]
    connect_retries: u32,
    /// Print JSON (proto3 JSON names, as grpcurl) instead of a table.
    #[arg(long, global = true, help_heading = "Global options")]
    json: bool,
    #[command(subcommand)]
    command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
enum Command {
    /// Create, list, show or delete studies.
    #[command(subcommand)]
    Study(StudyCommand),
    /// Lease trials to a worker: prints the parameters to evaluate.
    Suggest(SuggestArgs),
    /// Report a trial's outcome: a value, or a failure.
    Report(ReportArgs),
    /// List a study's trials.
    Trials(TrialsArgs),
    /// Show the study's current recommendation.
    Best(BestArgs),
    /// List the built-in evaluators (benchmark objectives) for `study create --from-evaluator`.
    Evaluators,
    /// Run the paper's experiments: methods × repetitions of real studies with real workers,
    /// scored by the integrated outcome; writes JSON, CSV, a markdown table and a plot.
    #[cfg(feature = "lab")]
    Experiment(commands::experiment::ExperimentArgs),
    /// UBO-Boltz against BO on the rover under input noise, 4 workers each, on an embedded
    /// server: prints both recommendations and their integrated outcomes, writes the plot.
    #[cfg(feature = "lab")]
    Demo(commands::demo::DemoArgs),
    /// The paper's experiments (needs the `lab` build: `cargo install --path cli --features lab`).
    #[cfg(not(feature = "lab"))]
    #[command(disable_help_flag = true)]
    Experiment(commands::LabOnlyArgs),
    /// The rover demo (needs the `lab` build: `cargo install --path cli --features lab`).
    #[cfg(not(feature = "lab"))]
    #[command(disable_help_flag = true)]
    Demo(commands::LabOnlyArgs),
}

impl Cli {
    /// The server to talk to: `--server`, `ROBOPT_SERVER`, or the local default.
    fn server_url(&self) -> &str {
        self.server.as_deref().unwrap_or(robopt_client::DEFAULT_URL)
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let server = cli.server_url().to_string();
    // Multi-threaded: `experiment` and `demo` run an embedded server and the workers in this
    // process, and the server's engine work needs its blocking pool beside the reactor.
    let runtime = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
        Ok(runtime) => runtime,
        Err(error) => {
            eprintln!("robopt: INTERNAL: cannot start the async runtime: {error}");
            return ExitCode::from(EXIT_ERROR);
        }
    };
    match runtime.block_on(commands::run(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        // A closed pipe (`robopt trials … | head`) means the reader has what it wanted.
        Err(error) if failure::is_broken_pipe(&error) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("robopt: {}", failure::one_line(&error, &server));
            ExitCode::from(EXIT_ERROR)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn the_command_tree_is_consistent() {
        Cli::command().debug_assert();
    }

    /// Splits a shell command line into words (single and double quotes, no expansion),
    /// stopping at an unquoted `|`, `>`, `;`, `&` or `#`.
    fn shell_words(line: &str) -> Vec<String> {
        let (mut words, mut word, mut quote, mut in_word) = (Vec::new(), String::new(), None, false);
        for c in line.chars() {
            match (quote, c) {
                (Some(q), c) if c == q => quote = None,
                (Some(_), c) => word.push(c),
                (None, '\'' | '"') => (quote, in_word) = (Some(c), true),
                (None, '|' | '>' | ';' | '&' | '#') => break,
                (None, c) if c.is_whitespace() => {
                    if in_word {
                        words.push(std::mem::take(&mut word));
                    }
                    in_word = false;
                }
                (None, c) => (word, in_word) = (word + &c.to_string(), true),
            }
        }
        if in_word {
            words.push(word);
        }
        words
    }

    #[test]
    fn every_robopt_command_in_the_usage_doc_parses() {
        let usage = include_str!("../../docs/usage.md");
        let mut in_code_block = false;
        let code_lines: Vec<&str> = usage
            .lines()
            .filter(|line| {
                if line.starts_with("```") {
                    in_code_block = !in_code_block;
                    return false;
                }
                in_code_block
            })
            .collect();
        let commands: Vec<Vec<String>> = code_lines
            .into_iter()
            .map(|line| line.strip_prefix("$ ").unwrap_or(line))
            .filter(|line| line.starts_with("robopt ") && !line.contains("robopt: "))
            .map(shell_words)
            .collect();
        assert!(commands.len() >= 15, "only {} robopt commands found in docs/usage.md", commands.len());
        for words in &commands {
            if let Err(error) = Cli::try_parse_from(words) {
                // `--help` exits through clap's "error" path on purpose.
                if error.kind() != clap::error::ErrorKind::DisplayHelp {
                    panic!("docs/usage.md: `{}` does not parse:\n{error}", words.join(" "));
                }
            }
        }
    }

    #[test]
    fn shell_words_handles_quotes_and_stops_at_redirections() {
        assert_eq!(
            shell_words(r#"robopt report --failure "robot fell over" --x 'a b' > out # c"#),
            ["robopt", "report", "--failure", "robot fell over", "--x", "a b"]
        );
    }

    #[test]
    fn global_flags_work_after_the_subcommand() {
        let cli =
            Cli::try_parse_from(["robopt", "study", "list", "--json", "--server", "http://h:1"]).unwrap();
        assert!(cli.json);
        assert_eq!(cli.server_url(), "http://h:1");
    }
}
