//! `robopt evaluators`: the built-in benchmark objectives, so users can discover the names
//! that `study create --from-evaluator` and `robopt-worker --evaluator` accept. Needs no
//! server.

use robopt_evaluators::Evaluator;

use crate::output::{Format, Table};

/// The registry as a table (name, dimension, goal, description) or as JSON (with bounds).
pub fn list(format: Format) -> anyhow::Result<String> {
    render(robopt_evaluators::registry().iter().map(|evaluator| evaluator.as_ref()), format)
}

fn render<'a>(evaluators: impl Iterator<Item = &'a dyn Evaluator>, format: Format) -> anyhow::Result<String> {
    match format {
        Format::Json => {
            let values: Vec<serde_json::Value> = evaluators
                .map(|evaluator| {
                    let parameters: Vec<serde_json::Value> = evaluator
                        .parameters()
                        .iter()
                        .map(|p| serde_json::json!({"name": p.name, "min": p.lower, "max": p.upper}))
                        .collect();
                    serde_json::json!({
                        "name": evaluator.name(),
                        "dimension": evaluator.dimension(),
                        "goal": evaluator.goal().as_str().to_ascii_uppercase(),
                        "description": evaluator.description(),
                        "parameters": parameters,
                    })
                })
                .collect();
            Ok(serde_json::to_string_pretty(&values)? + "\n")
        }
        _ => {
            let columns = [("NAME", false), ("DIM", true), ("GOAL", false), ("DESCRIPTION", false)];
            let mut table = Table::new(columns.iter().map(|&(h, n)| (h.to_string(), n)).collect());
            for evaluator in evaluators {
                table.push(vec![
                    evaluator.name().to_string(),
                    evaluator.dimension().to_string(),
                    evaluator.goal().as_str().to_ascii_uppercase(),
                    evaluator.description().to_string(),
                ]);
            }
            Ok(table.render())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_lists_every_registered_evaluator() {
        let text = list(Format::Table).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert!(lines[0].starts_with("NAME"));
        assert_eq!(lines.len(), robopt_evaluators::registry().len() + 1);
        let gm = lines.iter().find(|line| line.starts_with("gm ")).expect("gm is listed");
        assert!(gm.contains("  2  MAXIMIZE"), "{gm}");
    }

    #[test]
    fn json_gives_bounds_of_every_parameter() {
        let value: serde_json::Value = serde_json::from_str(&list(Format::Json).unwrap()).unwrap();
        let rover60 =
            value.as_array().unwrap().iter().find(|e| e["name"] == "rover60").expect("rover60 is listed");
        assert_eq!(rover60["dimension"], 60);
        assert_eq!(rover60["parameters"].as_array().unwrap().len(), 60);
    }
}
