//! Turning run records into curves and tables: mean and 95% confidence interval of g per
//! method and checkpoint, the CSV files and the markdown summary (pure, unit-tested).

use std::collections::BTreeMap;
use std::fmt::Write;

use statrs::distribution::{ContinuousCDF, StudentsT};

use super::results::{RunRecord, Settings};

/// Mean and 95% confidence half-width (Student t, n − 1 degrees of freedom) of a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Sample size.
    pub n: usize,
    /// Sample mean.
    pub mean: f64,
    /// Half-width of the 95% confidence interval of the mean; NaN for fewer than 2 values.
    pub half_width: f64,
}

impl Estimate {
    /// The estimate from `values` (at least one).
    pub fn of(values: &[f64]) -> Estimate {
        let n = values.len();
        let mean = values.iter().sum::<f64>() / n as f64;
        if n < 2 {
            return Estimate { n, mean, half_width: f64::NAN };
        }
        let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let t = StudentsT::new(0.0, 1.0, (n - 1) as f64).map_or(f64::NAN, |t| t.inverse_cdf(0.975));
        Estimate { n, mean, half_width: t * (variance / n as f64).sqrt() }
    }

    /// `mean ± half-width`, or just the mean when there is no interval.
    pub fn display(&self) -> String {
        if self.half_width.is_finite() {
            format!("{} ± {}", significant(self.mean), significant(self.half_width))
        } else {
            significant(self.mean)
        }
    }
}

/// Four significant digits, without scientific notation for everyday magnitudes.
fn significant(value: f64) -> String {
    if value == 0.0 || !value.is_finite() {
        return format!("{value}");
    }
    let magnitude = value.abs().log10().floor() as i32;
    if !(-4..6).contains(&magnitude) {
        return format!("{value:.3e}");
    }
    let decimals = (3 - magnitude).max(0) as usize;
    format!("{value:.decimals$}")
}

/// One method's curve: the estimate of g at every checkpoint all its runs have.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    /// The method.
    pub method: String,
    /// (evaluations, estimate of g), in order.
    pub points: Vec<(u64, Estimate)>,
    /// Wall time per run.
    pub wall_seconds: Estimate,
}

/// The curves of `runs` grouped by method, in the order the methods are given.
pub fn curves(methods: &[String], runs: &[RunRecord]) -> Vec<Curve> {
    methods
        .iter()
        .filter_map(|method| {
            let own: Vec<&RunRecord> = runs.iter().filter(|run| &run.method == method).collect();
            if own.is_empty() {
                return None;
            }
            let mut by_checkpoint: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
            for run in &own {
                for checkpoint in &run.checkpoints {
                    by_checkpoint.entry(checkpoint.evaluations).or_default().push(checkpoint.g);
                }
            }
            let points = by_checkpoint
                .into_iter()
                .filter(|(_, values)| values.len() == own.len())
                .map(|(evaluations, values)| (evaluations, Estimate::of(&values)))
                .collect();
            let wall: Vec<f64> = own.iter().map(|run| run.wall_seconds).collect();
            Some(Curve { method: method.clone(), points, wall_seconds: Estimate::of(&wall) })
        })
        .collect()
}

/// `curves.csv`: one row per run and checkpoint, the raw material of every figure.
pub fn runs_csv(runs: &[RunRecord]) -> anyhow::Result<Vec<u8>> {
    let mut writer = csv::Writer::from_writer(Vec::new());
    writer.write_record([
        "method",
        "rep",
        "evaluations",
        "completed",
        "trial_id",
        "g",
        "g_std_dev",
        "robust_value",
        "observed_value",
        "parameters",
    ])?;
    for run in runs {
        for checkpoint in &run.checkpoints {
            let parameters: Vec<String> = checkpoint.parameters.iter().map(f64::to_string).collect();
            writer.write_record([
                run.method.clone(),
                run.rep.to_string(),
                checkpoint.evaluations.to_string(),
                checkpoint.completed.to_string(),
                checkpoint.trial_id.to_string(),
                checkpoint.g.to_string(),
                checkpoint.g_std_dev.to_string(),
                checkpoint.robust_value.map(|v| v.to_string()).unwrap_or_default(),
                checkpoint.observed_value.to_string(),
                parameters.join(" "),
            ])?;
        }
    }
    Ok(writer.into_inner()?)
}

/// `curves_mean.csv`: per method and checkpoint, n, mean and the 95% interval of g.
pub fn curves_csv(curves: &[Curve]) -> anyhow::Result<Vec<u8>> {
    let mut writer = csv::Writer::from_writer(Vec::new());
    writer.write_record(["method", "evaluations", "n", "mean_g", "ci95_low", "ci95_high"])?;
    for curve in curves {
        for (evaluations, estimate) in &curve.points {
            writer.write_record([
                curve.method.clone(),
                evaluations.to_string(),
                estimate.n.to_string(),
                estimate.mean.to_string(),
                (estimate.mean - estimate.half_width).to_string(),
                (estimate.mean + estimate.half_width).to_string(),
            ])?;
        }
    }
    Ok(writer.into_inner()?)
}

/// The evaluation counts the summary table shows: 25, 50, 75, 100 (those within the budget)
/// and the budget itself, each only if the curves were scored there.
fn table_columns(settings: &Settings, curves: &[Curve]) -> Vec<u64> {
    let mut columns: Vec<u64> = [25, 50, 75, 100].into_iter().filter(|&c| c < settings.budget).collect();
    columns.push(settings.budget);
    columns.retain(|column| curves.iter().any(|curve| curve.points.iter().any(|(e, _)| e == column)));
    columns
}

/// `summary.md`: g at 25/50/75/100 evaluations and wall time per method, mean ± 95% CI.
pub fn markdown(settings: &Settings, curves: &[Curve]) -> String {
    let columns = table_columns(settings, curves);
    let mut text = String::new();
    let initial = settings.initial.map_or("the server's default".to_string(), |n| n.to_string());
    let _ = writeln!(
        text,
        "### {} — σ = {}, {} initial Sobol trials, budget {}, g over {} perturbations\n",
        settings.problem, settings.sigma, initial, settings.budget, settings.mc
    );
    let better = if settings.goal == "maximize" { "higher" } else { "lower" };
    let _ = writeln!(
        text,
        "Integrated outcome g(x̃) of the recommendation after N evaluations ({better} is better), \
         mean ± 95% confidence half-width over repetitions; wall time per run.\n"
    );
    let mut header = "| method | reps |".to_string();
    let mut rule = "|---|---|".to_string();
    for column in &columns {
        let _ = write!(header, " g @ {column} |");
        rule.push_str("---|");
    }
    header.push_str(" wall time per run (s) |");
    rule.push_str("---|");
    let _ = writeln!(text, "{header}\n{rule}");
    for curve in curves {
        let _ = write!(text, "| {} | {} |", curve.method, curve.wall_seconds.n);
        for column in &columns {
            let cell = curve
                .points
                .iter()
                .find(|(e, _)| e == column)
                .map_or("—".to_string(), |(_, g)| g.display());
            let _ = write!(text, " {cell} |");
        }
        let _ = writeln!(text, " {} |", curve.wall_seconds.display());
    }
    text
}

/// The paper's claims as method pairs (first, second): UBO beats BO, UBO-Boltz beats UBO,
/// and four workers match one at equal evaluations in less time; then the comparison a user
/// choosing a method wants, UBO-Boltz against plain BO; and the GLIE variant against both
/// (pairs whose methods did not run are left out); then robopt's robust default against
/// plain BO, the paper's UBO-Boltz, and with four workers against one.
pub const CLAIMS: [(&str, &str); 9] = [
    ("ubo", "bo"),
    ("ubo-boltz", "ubo"),
    ("ubo-boltz-x4", "ubo-boltz"),
    ("ubo-boltz", "bo"),
    ("ubo-boltz-glie", "ubo-boltz"),
    ("ubo-boltz-glie", "bo"),
    ("robust", "bo"),
    ("robust", "ubo-boltz"),
    ("robust-x4", "robust"),
];

/// A paired comparison of two methods over the repetitions both finished.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// The method claimed to be better (or as good, for `-x4`).
    pub first: String,
    /// The method it is compared with.
    pub second: String,
    /// Evaluations after the initial design at which g is compared (the last checkpoint).
    pub evaluations: u64,
    /// Improvement of `first` over `second` in g, per repetition (positive = `first` better),
    /// averaged: paired differences, which common random numbers make far tighter than
    /// comparing the two means.
    pub improvement: Estimate,
    /// Wall time of `first` divided by that of `second`, per repetition, averaged.
    pub wall_ratio: Estimate,
}

/// A run's last checkpoint: where it ended, its g and the run's wall time.
struct Final {
    evaluations: u64,
    g: f64,
    wall: f64,
}

/// Paired comparisons for every claim whose two methods were both run.
pub fn comparisons(settings: &Settings, runs: &[RunRecord]) -> Vec<Comparison> {
    let sign = if settings.goal == "maximize" { 1.0 } else { -1.0 };
    CLAIMS
        .iter()
        .filter_map(|&(first, second)| {
            let last = |method: &str, rep: u32| {
                runs.iter().find(|run| run.method == method && run.rep == rep).and_then(|run| {
                    run.checkpoints.last().map(|c| Final {
                        evaluations: c.evaluations,
                        g: c.g,
                        wall: run.wall_seconds,
                    })
                })
            };
            let pairs: Vec<(Final, Final)> = runs
                .iter()
                .filter(|run| run.method == first)
                .filter_map(|run| Some((last(first, run.rep)?, last(second, run.rep)?)))
                .filter(|(a, b)| a.evaluations == b.evaluations)
                .collect();
            let evaluations = pairs.first()?.0.evaluations;
            let improvements: Vec<f64> = pairs.iter().map(|(a, b)| sign * (a.g - b.g)).collect();
            let ratios: Vec<f64> = pairs.iter().map(|(a, b)| a.wall / b.wall).collect();
            Some(Comparison {
                first: first.to_string(),
                second: second.to_string(),
                evaluations,
                improvement: Estimate::of(&improvements),
                wall_ratio: Estimate::of(&ratios),
            })
        })
        .collect()
}

impl Comparison {
    /// What the interval says: better, worse, or no difference resolved at 95%.
    pub fn verdict(&self) -> &'static str {
        let Estimate { mean, half_width, .. } = self.improvement;
        if !half_width.is_finite() {
            "too few repetitions to tell"
        } else if mean - half_width > 0.0 {
            "better (95% CI above 0)"
        } else if mean + half_width < 0.0 {
            "worse (95% CI below 0)"
        } else {
            "no significant difference (95% CI contains 0)"
        }
    }
}

/// The comparisons as a markdown table.
pub fn comparisons_markdown(comparisons: &[Comparison]) -> String {
    if comparisons.is_empty() {
        return String::new();
    }
    let mut text = String::from(
        "\nPaired by repetition (same seeds and perturbations): improvement in final g of the first \
         method over the second (positive = first better), and the ratio of their wall times.\n\n\
         | claim | at | improvement in g | verdict | wall-time ratio |\n|---|---|---|---|---|\n",
    );
    for c in comparisons {
        let _ = writeln!(
            text,
            "| {} vs {} | {} | {} | {} | {} |",
            c.first,
            c.second,
            c.evaluations,
            c.improvement.display(),
            c.verdict(),
            c.wall_ratio.display()
        );
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::commands::experiment::results::Checkpoint;

    fn run(method: &str, rep: u32, gs: &[(u64, f64)], wall: f64) -> RunRecord {
        RunRecord {
            method: method.into(),
            rep,
            study: format!("{method}-{rep}"),
            study_seed: 1,
            wall_seconds: wall,
            metric_seconds: 0.0,
            checkpoints: gs
                .iter()
                .map(|&(evaluations, g)| Checkpoint {
                    evaluations,
                    completed: evaluations + 5,
                    trial_id: 1,
                    parameters: vec![0.5, 0.25],
                    method: "best_observed".into(),
                    robust_value: None,
                    robust_std_dev: None,
                    observed_value: g,
                    g,
                    g_std_dev: 0.0,
                })
                .collect(),
            values: vec![],
            build: String::new(),
        }
    }

    #[test]
    fn the_interval_is_student_t_on_the_sample_standard_error() {
        // n = 4, mean 2.5, s² = 5/3; t(3, 0.975) = 3.182446305284263.
        let estimate = Estimate::of(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(estimate.n, 4);
        assert!((estimate.mean - 2.5).abs() < 1e-12);
        let expected = 3.182446305284263 * (5.0f64 / 3.0 / 4.0).sqrt();
        assert!((estimate.half_width - expected).abs() < 1e-9, "{}", estimate.half_width);
        assert!(Estimate::of(&[3.0]).half_width.is_nan());
        assert_eq!(Estimate::of(&[3.0]).display(), "3.000");
    }

    #[test]
    fn curves_group_by_method_and_keep_only_checkpoints_every_run_has() {
        let runs = [
            run("bo", 1, &[(0, 1.0), (5, 2.0)], 10.0),
            run("bo", 2, &[(0, 3.0), (5, 4.0)], 12.0),
            run("ubo", 1, &[(0, 1.0), (5, 1.0), (10, 0.5)], 20.0),
            run("ubo", 2, &[(0, 1.0), (5, 1.0)], 20.0),
        ];
        let curves = curves(&["ubo".into(), "bo".into(), "absent".into()], &runs);
        assert_eq!(curves.len(), 2);
        assert_eq!(curves[0].method, "ubo");
        assert_eq!(curves[0].points.iter().map(|(e, _)| *e).collect::<Vec<_>>(), [0, 5]);
        assert_eq!(curves[1].points[1].1.mean, 3.0);
        assert_eq!(curves[1].wall_seconds.mean, 11.0);
    }

    #[test]
    fn the_csv_files_have_a_row_per_checkpoint() {
        let runs = [run("bo", 1, &[(0, 1.0), (5, 2.0)], 1.0), run("bo", 2, &[(0, 3.0), (5, 4.0)], 1.0)];
        let raw = String::from_utf8(runs_csv(&runs).unwrap()).unwrap();
        assert_eq!(raw.lines().count(), 1 + 4);
        assert!(raw.lines().nth(1).unwrap().starts_with("bo,1,0,5,1,1,0,,1,0.5 0.25"), "{raw}");
        let mean = String::from_utf8(curves_csv(&curves(&["bo".into()], &runs)).unwrap()).unwrap();
        assert_eq!(mean.lines().count(), 1 + 2);
        assert!(mean.lines().nth(2).unwrap().starts_with("bo,5,2,3,"), "{mean}");
    }

    #[test]
    fn comparisons_are_paired_by_rep_and_oriented_by_the_goal() {
        let mut settings = Settings {
            problem: "p".into(),
            goal: "minimize".into(),
            parameters: vec![],
            sigma: 0.02,
            initial: None,
            budget: 5,
            mc: 1,
            metric_every: 5,
            seed: 1,
            algorithm: None,
        };
        let runs = [
            run("bo", 1, &[(5, 10.0)], 10.0),
            run("bo", 2, &[(5, 20.0)], 10.0),
            run("bo", 3, &[(5, 30.0)], 10.0),
            run("ubo", 1, &[(5, 9.0)], 20.0),
            run("ubo", 2, &[(5, 18.9)], 20.0),
            run("ubo", 3, &[(5, 29.1)], 30.0),
        ];
        let found = comparisons(&settings, &runs);
        assert_eq!(found.len(), 1, "only ubo vs bo has both methods");
        let c = &found[0];
        assert_eq!((c.first.as_str(), c.second.as_str(), c.evaluations), ("ubo", "bo", 5));
        // Lower is better: improvements 1.0, 1.1, 0.9 — tight, although the means overlap.
        assert!((c.improvement.mean - 1.0).abs() < 1e-12);
        assert_eq!(c.verdict(), "better (95% CI above 0)");
        assert!((c.wall_ratio.mean - (2.0 + 2.0 + 3.0) / 3.0).abs() < 1e-12);
        settings.goal = "maximize".into();
        assert_eq!(comparisons(&settings, &runs)[0].verdict(), "worse (95% CI below 0)");
        assert!(comparisons_markdown(&found).contains("| ubo vs bo | 5 | 1.000 ± "));
    }

    #[test]
    fn the_markdown_table_shows_the_paper_columns_within_the_budget() {
        let settings = Settings {
            problem: "rkhs".into(),
            goal: "maximize".into(),
            parameters: vec!["x".into()],
            sigma: 0.02,
            initial: Some(5),
            budget: 50,
            mc: 100,
            metric_every: 25,
            seed: 1,
            algorithm: None,
        };
        let runs = [run("bo", 1, &[(0, 1.0), (25, 2.0), (50, 3.0)], 1.0)];
        let text = markdown(&settings, &curves(&["bo".into()], &runs));
        assert!(text.contains("| method | reps | g @ 25 | g @ 50 | wall time per run (s) |"), "{text}");
        assert!(text.contains("| bo | 1 | 2.000 | 3.000 | 1.000 |"), "{text}");
        assert!(text.contains("higher is better"));
    }
}
