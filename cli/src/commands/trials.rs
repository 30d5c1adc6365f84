//! `robopt suggest`, `report`, `trials`, `best`: a worker loop by hand (or from a shell
//! script), and the analyst's view of a study.
//!
//! Table output fetches the study first so parameter columns follow the spec's order; JSON
//! and CSV are for scripts and skip nothing.

use clap::{ArgGroup, Args, ValueEnum};
use robopt_client::pb;
use robopt_client::spec::parse_assignments;
use robopt_client::Client;

use super::connect;
use crate::failure::usage;
use crate::output::{self, Format};
use crate::Cli;

/// Flags of `suggest`.
#[derive(Debug, Args)]
pub struct SuggestArgs {
    /// Study name.
    #[arg(long)]
    pub study: String,
    /// Who asks: a worker that still holds unexpired trials gets those back first.
    #[arg(long, value_name = "WORKER_ID")]
    pub worker: String,
    /// How many trials to lease.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub count: u32,
}

/// Flags of `report`.
#[derive(Debug, Args)]
#[command(group(ArgGroup::new("outcome").required(true).args(["value", "failure"])))]
pub struct ReportArgs {
    /// Study name.
    #[arg(long)]
    pub study: String,
    /// Trial id (from `suggest`).
    #[arg(long, value_name = "ID")]
    pub trial: u64,
    /// The objective's value (finite).
    #[arg(long, allow_hyphen_values = true)]
    pub value: Option<f64>,
    /// The evaluation failed, for this reason.
    #[arg(long, value_name = "REASON")]
    pub failure: Option<String>,
    /// Parameters the robot really executed, as NAME=VALUE,NAME=VALUE (user units).
    #[arg(long, value_name = "NAME=VALUE,...", allow_hyphen_values = true)]
    pub executed: Option<String>,
}

/// Flags of `trials`.
#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct TrialsArgs {
    /// Add trials evaluated elsewhere instead of listing.
    #[command(subcommand)]
    pub action: Option<TrialsAction>,
    /// Study name.
    #[arg(long)]
    pub study: Option<String>,
    /// Only trials in these states (comma-separated or repeated) [default: all].
    #[arg(long, value_enum, value_delimiter = ',')]
    pub state: Vec<StateArg>,
    /// Print CSV (a header row, then one row per trial, full precision).
    #[arg(long)]
    pub csv: bool,
}

/// `trials add`.
#[derive(Debug, clap::Subcommand)]
pub enum TrialsAction {
    /// Add completed trials from a CSV (warm start): a `value` column, one column per
    /// parameter (categoricals by value name), optionally `executed.NAME` and `state`
    /// columns; the output of `trials --csv` reads back as is (only COMPLETED rows).
    ///
    ///   robopt trials add --study arm --csv earlier.csv
    #[command(verbatim_doc_comment)]
    Add {
        /// Study name.
        #[arg(long)]
        study: String,
        /// The CSV file; "-" reads stdin.
        #[arg(long, value_name = "FILE")]
        csv: std::path::PathBuf,
    },
}

/// Flags of `best`.
#[derive(Debug, Args)]
pub struct BestArgs {
    /// Study name.
    #[arg(long)]
    pub study: String,
    /// The recommendation after every model fit instead, oldest first: how the answer and its
    /// robust value moved as trials completed.
    #[arg(long)]
    pub history: bool,
}

/// `--state`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum StateArg {
    /// Leased to a worker, waiting for its report.
    Pending,
    /// Reported with a value.
    Completed,
    /// Reported as a failure.
    Failed,
    /// Lease expired without a report.
    Stale,
}

impl From<StateArg> for pb::TrialState {
    fn from(state: StateArg) -> pb::TrialState {
        match state {
            StateArg::Pending => pb::TrialState::Pending,
            StateArg::Completed => pb::TrialState::Completed,
            StateArg::Failed => pb::TrialState::Failed,
            StateArg::Stale => pb::TrialState::Stale,
        }
    }
}

/// The study's spec, for column order; `None` if it cannot be read (the main call will
/// then report the real problem, or the table falls back to sorted names).
async fn spec_of(client: &Client, study: &str) -> Option<pb::StudySpec> {
    client.get_study(study).await.ok().and_then(|study| study.spec)
}

async fn render_trials(
    client: &Client,
    study: &str,
    trials: &[pb::Trial],
    format: Format,
) -> anyhow::Result<String> {
    if format == Format::Json {
        return output::json_list(trials);
    }
    let spec = spec_of(client, study).await;
    let order = output::parameter_order(spec.as_ref(), trials.iter().map(|t| &t.parameters));
    match format {
        Format::Csv => output::trials_csv(trials, &order),
        _ => Ok(output::trials_table(trials, &order)),
    }
}

/// `suggest`: leases trials and prints them.
pub async fn suggest(client: &Client, args: &SuggestArgs, format: Format) -> anyhow::Result<String> {
    let trials = client.suggest(&args.study, &args.worker, args.count).await?;
    render_trials(client, &args.study, &trials, format).await
}

/// `report`: sends a value or a failure, prints the stored trial.
pub async fn report(cli: &Cli, args: &ReportArgs, format: Format) -> anyhow::Result<String> {
    let request = report_request(args)?;
    let client = connect(cli).await?;
    let trial = client.report(request).await?;
    render_trials(&client, &args.study, &[trial], format).await
}

/// The request `report` sends, checked before connecting: a finite value, a well-formed
/// `--executed` list.
fn report_request(args: &ReportArgs) -> anyhow::Result<pb::ReportRequest> {
    let outcome = match (args.value, &args.failure) {
        (Some(value), None) if value.is_finite() => pb::report_request::Outcome::Value(value),
        (Some(value), None) => return Err(usage(format!("--value must be a finite number (got {value})"))),
        (None, Some(reason)) => pb::report_request::Outcome::Failure(pb::Failure { reason: reason.clone() }),
        // clap's "outcome" group makes exactly one of the two present.
        _ => return Err(usage("give exactly one of --value or --failure")),
    };
    let executed_parameters =
        args.executed.as_deref().map(parse_assignments).transpose()?.unwrap_or_default();
    Ok(pb::ReportRequest {
        study: args.study.clone(),
        trial_id: args.trial,
        outcome: Some(outcome),
        executed_parameters,
        metadata: Default::default(),
    })
}

/// `trials`: lists trials, optionally filtered by state, as a table, JSON or CSV; `trials
/// add` adds completed ones from a CSV.
pub async fn list(cli: &Cli, args: &TrialsArgs, format: Format) -> anyhow::Result<String> {
    if let Some(TrialsAction::Add { study, csv }) = &args.action {
        let text = super::read_input(csv)?;
        let client = connect(cli).await?;
        let spec = client.get_study(study).await?.spec.unwrap_or_default();
        let (trials, skipped) = super::transfer::csv_trials(&text, &spec)?;
        let added = super::transfer::add_in_batches(&client, study, trials).await?;
        return Ok(format!(
            "added {added} completed trial(s) to {study}; skipped {skipped} row(s) not COMPLETED\n"
        ));
    }
    let Some(study) = args.study.as_deref() else { return Err(usage("give --study NAME")) };
    if args.csv && format == Format::Json {
        return Err(usage("--csv and --json exclude each other"));
    }
    let format = if args.csv { Format::Csv } else { format };
    let states: Vec<pb::TrialState> = args.state.iter().map(|&state| state.into()).collect();
    let client = connect(cli).await?;
    let trials = client.list_trials(study, &states).await?;
    render_trials(&client, study, &trials, format).await
}

/// `best`: the current recommendation.
pub async fn best(client: &Client, args: &BestArgs, format: Format) -> anyhow::Result<String> {
    if args.history {
        let snapshots = client.list_recommendations(&args.study).await?;
        return match format {
            Format::Json => output::json_list(&snapshots),
            _ => Ok(output::recommendation_history_table(&snapshots)),
        };
    }
    let recommendation = client.get_recommendation(&args.study).await?;
    if format == Format::Json {
        return output::json_one(&recommendation);
    }
    let spec = spec_of(client, &args.study).await;
    let order = output::parameter_order(spec.as_ref(), [&recommendation.parameters]);
    Ok(output::recommendation_details(&recommendation, &order))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;
    use std::collections::HashMap;

    fn parse(args: &[&str]) -> Result<crate::Command, clap::Error> {
        Cli::try_parse_from(["robopt"].iter().chain(args)).map(|cli| cli.command)
    }

    fn report_args(args: &[&str]) -> ReportArgs {
        match parse(&[&["report", "--study", "s", "--trial", "4"], args].concat()).unwrap() {
            crate::Command::Report(args) => args,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn report_accepts_negative_values_and_executed_parameters() {
        let request =
            report_request(&report_args(&["--value", "-1.5e-3", "--executed", "x=-0.25,y=2"])).unwrap();
        assert_eq!(request.outcome, Some(pb::report_request::Outcome::Value(-1.5e-3)));
        assert_eq!(
            request.executed_parameters,
            HashMap::from([("x".to_string(), -0.25), ("y".to_string(), 2.0)])
        );
        assert_eq!((request.study.as_str(), request.trial_id), ("s", 4));
    }

    #[test]
    fn report_failure_carries_the_reason() {
        let request = report_request(&report_args(&["--failure", "simulator crashed"])).unwrap();
        assert_eq!(
            request.outcome,
            Some(pb::report_request::Outcome::Failure(pb::Failure { reason: "simulator crashed".into() }))
        );
    }

    #[test]
    fn report_needs_exactly_one_outcome() {
        let neither = parse(&["report", "--study", "s", "--trial", "1"]).unwrap_err();
        assert_eq!(neither.kind(), clap::error::ErrorKind::MissingRequiredArgument);
        let both =
            parse(&["report", "--study", "s", "--trial", "1", "--value", "1", "--failure", "x"]).unwrap_err();
        assert_eq!(both.kind(), clap::error::ErrorKind::ArgumentConflict);
    }

    #[test]
    fn report_rejects_non_finite_values_and_bad_executed_lists_before_connecting() {
        let error = report_request(&report_args(&["--value", "NaN"])).unwrap_err();
        assert_eq!(error.to_string(), "--value must be a finite number (got NaN)");
        let error = report_request(&report_args(&["--value", "1", "--executed", "x=oops"])).unwrap_err();
        assert!(error.to_string().contains("value \"oops\" of \"x\" is not a number"), "{error}");
    }

    #[test]
    fn suggest_count_must_be_positive() {
        let error = parse(&["suggest", "--study", "s", "--worker", "w", "--count", "0"]).unwrap_err();
        assert_eq!(error.kind(), clap::error::ErrorKind::ValueValidation);
        let crate::Command::Suggest(args) = parse(&["suggest", "--study", "s", "--worker", "w"]).unwrap()
        else {
            panic!()
        };
        assert_eq!(args.count, 1);
    }

    #[test]
    fn trial_states_parse_comma_separated_or_repeated() {
        let crate::Command::Trials(args) =
            parse(&["trials", "--study", "s", "--state", "pending,completed", "--state", "stale"]).unwrap()
        else {
            panic!()
        };
        let states: Vec<pb::TrialState> = args.state.iter().map(|&s| s.into()).collect();
        assert_eq!(states, [pb::TrialState::Pending, pb::TrialState::Completed, pb::TrialState::Stale]);
        assert!(parse(&["trials", "--study", "s", "--state", "done"]).is_err());
    }
}
