//! [`EvaluatorInfo`]: the one description of an evaluator that `robopt evaluators` and
//! `robopt-worker list` both print, as JSON and as a table.
//!
//! The JSON is the socket protocol's `describe` reply (`{"name", "dim", "lower", "upper",
//! "names", "goal", "description"}`), so a listed evaluator's entry can serve as a
//! `--socket-spec` file as it is.

use crate::{Evaluator, Goal};
use serde::Serialize;

/// An evaluator's name, space and goal, in the socket protocol's `describe` shape.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvaluatorInfo {
    /// The name `--evaluator` and `study create --from-evaluator` take.
    pub name: String,
    /// Number of parameters.
    pub dim: usize,
    /// Lower bound of each parameter.
    pub lower: Vec<f64>,
    /// Upper bound of each parameter.
    pub upper: Vec<f64>,
    /// Each parameter's name.
    pub names: Vec<String>,
    /// `minimize` or `maximize`.
    pub goal: &'static str,
    /// One line on what it is.
    pub description: String,
}

impl EvaluatorInfo {
    /// The description of `evaluator`.
    pub fn of(evaluator: &dyn Evaluator) -> Self {
        let parameters = evaluator.parameters();
        Self {
            name: evaluator.name().to_string(),
            dim: evaluator.dimension(),
            lower: parameters.iter().map(|p| p.lower).collect(),
            upper: parameters.iter().map(|p| p.upper).collect(),
            names: parameters.iter().map(|p| p.name.clone()).collect(),
            goal: match evaluator.goal() {
                Goal::Minimize => "minimize",
                Goal::Maximize => "maximize",
            },
            description: evaluator.description().to_string(),
        }
    }

    /// Every registered evaluator's description, in registry order.
    pub fn all() -> Vec<Self> {
        crate::registry().iter().map(|evaluator| Self::of(evaluator.as_ref())).collect()
    }

    /// `name∈[lo, hi]` per parameter, or `[lo, hi]^d` when all share one range.
    pub fn bounds_summary(&self) -> String {
        let same = self.lower.windows(2).all(|w| w[0] == w[1]) && self.upper.windows(2).all(|w| w[0] == w[1]);
        if self.dim > 1 && same {
            return format!("[{}, {}]^{}", short(self.lower[0]), short(self.upper[0]), self.dim);
        }
        self.names
            .iter()
            .zip(self.lower.iter().zip(&self.upper))
            .map(|(name, (lo, hi))| format!("{name}∈[{}, {}]", short(*lo), short(*hi)))
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// `infos` as pretty JSON, an array.
pub fn to_json(infos: &[EvaluatorInfo]) -> String {
    serde_json::to_string_pretty(infos).unwrap_or_default() + "\n"
}

/// `infos` as an aligned table: name, dim, goal, bounds, description.
pub fn to_table(infos: &[EvaluatorInfo]) -> String {
    let bounds: Vec<String> = infos.iter().map(EvaluatorInfo::bounds_summary).collect();
    let width = bounds.iter().map(|b| b.chars().count()).max().unwrap_or(6).max(6);
    let mut out = format!("{:<14} {:>3}  {:<9} {:<width$}  description\n", "name", "dim", "goal", "bounds");
    for (info, bounds) in infos.iter().zip(&bounds) {
        out += &format!(
            "{:<14} {:>3}  {:<9} {:<width$}  {}\n",
            info.name, info.dim, info.goal, bounds, info.description
        );
    }
    out
}

/// A bound with at most 4 decimals (2π prints as 6.2832).
fn short(value: f64) -> String {
    let text = format!("{value:.4}");
    text.trim_end_matches('0').trim_end_matches('.').to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_evaluator_is_described_in_the_socket_describe_shape() {
        let infos = EvaluatorInfo::all();
        assert_eq!(infos.len(), crate::registry().len());
        let rover60 = infos.iter().find(|i| i.name == "rover60").expect("rover60");
        assert_eq!((rover60.dim, rover60.lower.len(), rover60.names.len()), (60, 60, 60));
        // The socket protocol's `describe` shape (robopt-evaluators reads an entry back as a
        // socket space).
        let value: serde_json::Value = serde_json::from_str(&to_json(&infos)).expect("json");
        let gm = value.as_array().expect("array").iter().find(|e| e["name"] == "gm").expect("gm");
        assert_eq!((gm["dim"].as_u64(), gm["goal"].as_str()), (Some(2), Some("maximize")));
    }

    #[test]
    fn the_table_has_a_row_per_evaluator_with_its_bounds() {
        let text = to_table(&EvaluatorInfo::all());
        let lines: Vec<&str> = text.lines().collect();
        assert!(lines[0].starts_with("name"));
        assert_eq!(lines.len(), crate::registry().len() + 1);
        let rover = lines.iter().find(|l| l.starts_with("rover60 ")).expect("rover60 row");
        assert!(rover.contains("^60"), "{rover}");
        assert_eq!(short(std::f64::consts::TAU), "6.2832");
    }
}
