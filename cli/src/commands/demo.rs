//! `robopt demo`: the README's first command. On an embedded server it optimizes the paper's
//! 4-D rover path (rover4) under input noise σ = 0.02 twice, with robopt's default
//! (UBO-Boltz under the robust preset) and with plain BO, four concurrent workers each, then prints both recommendations side by side with
//! their integrated outcomes and writes the plot of g against evaluations. It is an
//! experiment of one repetition ([`crate::commands::experiment`]), so what it shows is what
//! the full experiments measure.

use std::fmt::Write;
use std::path::PathBuf;

use clap::Args;

use crate::commands::experiment::results::{RunRecord, Settings};
use crate::commands::experiment::{execute, ExecuteMode, ExperimentArgs, Plan};
use crate::Cli;

/// The demo's objective.
const PROBLEM: &str = "rover4";

/// `robopt demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Evaluations per method after the 30-trial initial design.
    #[arg(long, default_value_t = 100, value_name = "B")]
    pub budget: u64,
    /// Input noise σ in unit-cube units.
    #[arg(long, default_value_t = 0.02, value_name = "SIGMA")]
    pub sigma: f64,
    /// Seed of the studies, the workers' noise and the scoring perturbations.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Where the plot, tables and raw runs go (replaced on every demo).
    #[arg(long, default_value = "robopt-demo", value_name = "DIR")]
    pub out: PathBuf,
}

/// Runs the demo and returns the side-by-side comparison to print.
pub async fn run(cli: &Cli, args: &DemoArgs) -> anyhow::Result<String> {
    let experiment = ExperimentArgs {
        problem: PROBLEM.to_string(),
        methods: "robust-x4,bo-x4".to_string(),
        reps: 1,
        shard: None,
        budget: args.budget,
        initial: None,
        sigma: Some(args.sigma),
        mc: 1000,
        metric_every: 5,
        out: Some(args.out.clone()),
        seed: args.seed,
        socket: None,
        socket_timeout: 60.0,
        algorithm: None,
        report_only: false,
    };
    let Plan { evaluator, methods, settings, reps, out } = Plan::from_args(&experiment)?;
    let outcome = execute(cli, evaluator, settings, &methods, reps, &out, ExecuteMode::Fresh).await?;
    let mut text = comparison(&outcome.settings, &outcome.runs);
    text.push('\n');
    for file in &outcome.files {
        let _ = writeln!(text, "wrote {}", file.display());
    }
    Ok(text)
}

/// The two recommendations side by side: parameters, what was observed there, the model's
/// robust estimate, and the integrated outcome the rover really gets under the noise.
fn comparison(settings: &Settings, runs: &[RunRecord]) -> String {
    let mut text = String::new();
    let total = |run: &RunRecord| run.checkpoints.last().map_or(0, |c| c.completed);
    let _ = writeln!(
        text,
        "\n{} (cost, lower is better), input noise σ = {}, 4 workers per study:\n",
        settings.problem, settings.sigma
    );
    let _ = writeln!(
        text,
        "{:<14} {:>7} {:>9}  {:<34} {:>10} {:>10} {:>22}",
        "method", "trials", "wall (s)", "recommended x̃", "f observed", "ĝ (model)", "g = E f(x̃+ε) ± sd"
    );
    for run in runs {
        let Some(last) = run.checkpoints.last() else { continue };
        let point: Vec<String> = last.parameters.iter().map(|v| format!("{v:.3}")).collect();
        let model = last.robust_value.map_or("—".to_string(), |v| format!("{v:.4}"));
        let _ = writeln!(
            text,
            "{:<14} {:>7} {:>9.1}  {:<34} {:>10.4} {:>10} {:>22}",
            run.method,
            total(run),
            run.wall_seconds,
            format!("({})", point.join(", ")),
            last.observed_value,
            model,
            format!("{:.4} ± {:.4}", last.g, last.g_std_dev)
        );
    }
    let _ = writeln!(
        text,
        "\ng is the mean cost over 1000 perturbations of the recommendation, the same for both methods;\n\
         robopt's default (robust) answers with the point of least ĝ + s (its robust estimate plus its uncertainty)\n\
         among its trials and their noise balls (f observed is then that trial's), BO with its best observed trial."
    );
    text
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::commands::experiment::results::Checkpoint;

    #[test]
    fn the_comparison_lists_each_method_with_its_recommendation_and_scores() {
        let settings = Settings {
            problem: "rover4".into(),
            goal: "minimize".into(),
            parameters: vec!["a".into(), "b".into()],
            sigma: 0.02,
            initial: Some(30),
            budget: 30,
            mc: 1000,
            metric_every: 5,
            seed: 1,
            algorithm: None,
        };
        let run = RunRecord {
            method: "robust-x4".into(),
            rep: 1,
            study: "s".into(),
            study_seed: 1,
            wall_seconds: 12.34,
            metric_seconds: 0.5,
            checkpoints: vec![Checkpoint {
                evaluations: 30,
                completed: 61,
                trial_id: 40,
                parameters: vec![0.1234, 0.9],
                method: "unscented_incumbent".into(),
                robust_value: Some(1.5),
                robust_std_dev: None,
                observed_value: 1.25,
                g: 1.75,
                g_std_dev: 0.5,
            }],
            values: vec![],
            build: String::new(),
        };
        let text = comparison(&settings, &[run]);
        let row = text.lines().find(|line| line.starts_with("robust-x4")).unwrap();
        for expected in ["61", "12.3", "(0.123, 0.900)", "1.2500", "1.5000", "1.7500 ± 0.5000"] {
            assert!(row.contains(expected), "{expected} missing from {row:?}");
        }
    }
}
