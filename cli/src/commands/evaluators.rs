//! `robopt evaluators`: the built-in benchmark objectives, so users can discover the names
//! that `study create --from-evaluator` and `robopt-worker --evaluator` accept. Needs no
//! server.

use robopt_benchmarks::{info, EvaluatorInfo};

use crate::output::Format;

/// The registry as a table (name, dimension, goal, bounds, description) or as JSON, in the
/// socket protocol's `describe` shape: the same `robopt-worker list` prints.
pub fn list(format: Format) -> anyhow::Result<String> {
    let infos = EvaluatorInfo::all();
    Ok(match format {
        Format::Json => info::to_json(&infos),
        _ => info::to_table(&infos),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_lists_every_registered_evaluator() {
        let text = list(Format::Table).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert!(lines[0].starts_with("name"));
        assert_eq!(lines.len(), robopt_benchmarks::registry().len() + 1);
        let gm = lines.iter().find(|line| line.starts_with("gm ")).expect("gm is listed");
        assert!(gm.contains("  2  maximize"), "{gm}");
    }

    #[test]
    fn json_gives_bounds_of_every_parameter() {
        let value: serde_json::Value = serde_json::from_str(&list(Format::Json).unwrap()).unwrap();
        let rover60 =
            value.as_array().unwrap().iter().find(|e| e["name"] == "rover60").expect("rover60 is listed");
        assert_eq!(rover60["dim"], 60);
        assert_eq!(rover60["lower"].as_array().unwrap().len(), 60);
    }
}
