//! The commands: each module parses its own flags (clap `Args`) and turns them into client
//! calls and rendered output. Nothing here knows the wire format beyond the typed client.
//!
//! - [`study`]: `study create|list|show|delete`, including building a spec from flags, a
//!   JSON file or a built-in evaluator.
//! - [`trials`]: `suggest`, `report`, `trials`, `best` — the worker's and the analyst's view.
//! - [`evaluators`]: `evaluators`, the registry of built-in objectives (no server needed).
//!
//! With the `lab` feature (off by default, so that the plain build is a client only):
//! - [`experiment`]: `experiment`, the paper's experiments through the service
//!   (docs/design.md §6).
//! - [`demo`]: `demo`, a one-repetition experiment on rover4 (the README's first command).
//! - [`embedded`]: the in-process server those two start when no `--server` is given.

#[cfg(feature = "lab")]
pub mod demo;
#[cfg(feature = "lab")]
pub mod embedded;
pub mod evaluators;
#[cfg(feature = "lab")]
pub mod experiment;
pub mod study;
pub mod transfer;
pub mod trials;

use std::io::Write;
use std::path::Path;

use anyhow::Context;
use robopt_client::{Client, ConnectOptions};

use crate::failure::usage;
use crate::output::Format;
use crate::{Cli, Command};

/// Runs the parsed command line, writing results to stdout.
pub async fn run(cli: Cli) -> anyhow::Result<()> {
    let format = if cli.json { Format::Json } else { Format::Table };
    let text = match &cli.command {
        Command::Evaluators => evaluators::list(format)?,
        Command::Study(command) => study::run(&cli, command, format).await?,
        Command::Suggest(args) => trials::suggest(&connect(&cli).await?, args, format).await?,
        Command::Report(args) => trials::report(&cli, args, format).await?,
        Command::Trials(args) => trials::list(&cli, args, format).await?,
        Command::Best(args) => trials::best(&connect(&cli).await?, args, format).await?,
        #[cfg(feature = "lab")]
        Command::Experiment(args) => experiment::run(&cli, args).await?,
        #[cfg(feature = "lab")]
        Command::Demo(args) => demo::run(&cli, args).await?,
        #[cfg(not(feature = "lab"))]
        Command::Experiment(_) | Command::Demo(_) => return Err(usage(LAB_ONLY)),
    };
    let mut stdout = std::io::stdout().lock();
    stdout.write_all(text.as_bytes()).context("writing to stdout")?;
    stdout.flush().context("writing to stdout")?;
    Ok(())
}

/// What a build without the `lab` feature says to `robopt experiment` and `robopt demo`.
#[cfg(not(feature = "lab"))]
const LAB_ONLY: &str = "this robopt is the client-only build; `experiment` and `demo` embed a server: \
build with `cargo install --path cli --features lab` (or run ./scripts/demo.sh)";

/// The arguments of a command the client-only build does not have: taken as they come, so
/// that any invocation reaches the message that says how to get it.
#[cfg(not(feature = "lab"))]
#[derive(Debug, clap::Args)]
pub struct LabOnlyArgs {
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
    ignored: Vec<String>,
}

/// Connects with the global flags: URL, token file, TLS, retries.
pub async fn connect(cli: &Cli) -> anyhow::Result<Client> {
    let token = cli.token_file.as_deref().map(read_token).transpose()?;
    let options = ConnectOptions {
        token,
        tls_ca: cli.tls_ca.clone(),
        tls_domain: cli.tls_domain.clone(),
        retries: cli.connect_retries,
        ..ConnectOptions::new(cli.server_url())
    };
    Ok(Client::connect(options).await?)
}

/// The token in `path`, without the trailing newline editors and `echo` add.
fn read_token(path: &Path) -> anyhow::Result<String> {
    let text = std::fs::read_to_string(path)
        .map_err(|error| usage(format!("cannot read token file {}: {error}", path.display())))?;
    let token = text.trim();
    if token.is_empty() {
        return Err(usage(format!("token file {} is empty", path.display())));
    }
    Ok(token.to_string())
}

/// Reads a file given on the command line, `-` meaning stdin.
fn read_input(path: &Path) -> anyhow::Result<String> {
    if path == Path::new("-") {
        std::io::read_to_string(std::io::stdin())
            .map_err(|error| usage(format!("cannot read stdin: {error}")))
    } else {
        std::fs::read_to_string(path)
            .map_err(|error| usage(format!("cannot read {}: {error}", path.display())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_read_without_surrounding_whitespace() {
        let mut file = tempfile::NamedTempFile::new().unwrap();
        writeln!(file, "  s3cret  ").unwrap();
        assert_eq!(read_token(file.path()).unwrap(), "s3cret");
    }

    #[test]
    fn empty_or_missing_token_files_are_usage_errors() {
        let file = tempfile::NamedTempFile::new().unwrap();
        let error = read_token(file.path()).unwrap_err();
        assert!(error.to_string().contains("is empty"), "{error}");
        let error = read_token(Path::new("/nonexistent/token")).unwrap_err();
        assert!(error.to_string().contains("cannot read token file /nonexistent/token"), "{error}");
    }

    /// The client-only build still knows the lab's commands, whatever flags they come with,
    /// and answers them with how to get them.
    #[cfg(not(feature = "lab"))]
    #[tokio::test]
    async fn the_client_only_build_says_how_to_get_experiment_and_demo() {
        use clap::Parser;
        for args in
            [&["robopt", "experiment", "--problem", "rkhs", "--reps", "2"][..], &["robopt", "demo", "-h"]]
        {
            let cli = Cli::try_parse_from(args).expect("parses");
            let error = run(cli).await.expect_err("not in this build");
            assert!(error.to_string().contains("--features lab"), "{error}");
        }
    }
}
