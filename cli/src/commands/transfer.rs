//! Moving data in and out: `study export` (the spec and every trial as JSON lines),
//! `study import` (a study and its completed trials on another server), and
//! `trials add --csv` (results from elsewhere, e.g. earlier runs, as a warm start).
//!
//! The export's first line is a `CreateStudyRequest` (`{"spec": {...}}`, the body grpcurl
//! would send), each further line one `Trial`, all in proto3 JSON, so the file is readable
//! by any tool. Import re-creates the spec and adds the COMPLETED trials through AddTrials,
//! with their parameters, categories, executed parameters, values and notes; trial ids are
//! dense again on the new server, and FAILED, PENDING and STALE trials, which AddTrials does
//! not take, are counted and left out.

use std::collections::HashMap;

use robopt_client::pb;
use robopt_client::{json, Client};

use crate::failure::usage;

/// Trials per AddTrials call: far below the default 4 MiB message limit for any realistic
/// parameter count.
const ADD_BATCH: usize = 500;

/// The export of `spec` and its `trials`, one JSON document per line.
pub fn export_lines(spec: &pb::StudySpec, trials: &[pb::Trial]) -> anyhow::Result<String> {
    let header = pb::CreateStudyRequest { spec: Some(spec.clone()) };
    let mut out = serde_json::to_string(&json::to_value(&header)?)? + "\n";
    for trial in trials {
        out += &(serde_json::to_string(&json::to_value(trial)?)? + "\n");
    }
    Ok(out)
}

/// The spec and trials of an export; errors name the line.
pub fn parse_export(text: &str) -> anyhow::Result<(pb::StudySpec, Vec<pb::Trial>)> {
    let mut lines = text.lines().enumerate().filter(|(_, line)| !line.trim().is_empty());
    let (_, first) = lines.next().ok_or_else(|| usage("the export is empty"))?;
    let header: pb::CreateStudyRequest = json::from_str(first)
        .map_err(|error| usage(format!("line 1 is not an export header ({{\"spec\": ...}}): {error}")))?;
    let spec = header.spec.ok_or_else(|| usage("line 1 has no spec"))?;
    let trials = lines
        .map(|(index, line)| {
            json::from_str::<pb::Trial>(line)
                .map_err(|error| usage(format!("line {} is not a Trial: {error}", index + 1)))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok((spec, trials))
}

/// What AddTrials takes of `trials`: the COMPLETED ones, and how many others were left out.
pub fn completed_trials(trials: &[pb::Trial]) -> (Vec<pb::CompletedTrial>, usize) {
    let completed: Vec<pb::CompletedTrial> = trials
        .iter()
        .filter(|t| t.state == pb::TrialState::Completed as i32)
        .filter_map(|t| {
            Some(pb::CompletedTrial {
                parameters: t.parameters.clone(),
                categories: t.categories.clone(),
                value: t.value?,
                metadata: t.metadata.clone(),
                executed_parameters: t.executed_parameters.clone(),
            })
        })
        .collect();
    let skipped = trials.len() - completed.len();
    (completed, skipped)
}

/// Columns `trials --csv` writes that describe a trial rather than its point: accepted and
/// ignored, so its output can be added back.
const BOOKKEEPING_COLUMNS: [&str; 7] =
    ["id", "failure_reason", "worker_id", "create_time", "complete_time", "lease_expire_time", "model_input"];

/// The trials of a CSV for a study with `spec`: a header row naming `value`, every
/// parameter (numbers, or a categorical's value by name), optionally `executed.NAME`
/// columns and a `state` column (rows not COMPLETED are skipped and counted); the
/// bookkeeping columns of `trials --csv` are ignored, so its output reads back. Errors name
/// the row and column.
pub fn csv_trials(text: &str, spec: &pb::StudySpec) -> anyhow::Result<(Vec<pb::CompletedTrial>, usize)> {
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let header: Vec<String> = reader.headers()?.iter().map(|h| h.trim().to_string()).collect();
    let categorical: HashMap<&str, bool> = spec
        .parameters
        .iter()
        .map(|p| (p.name.as_str(), matches!(p.kind, Some(pb::parameter_spec::Kind::Categorical(_)))))
        .collect();
    let column = |name: &str| header.iter().position(|h| h == name);
    let value_column = column("value").ok_or_else(|| usage("the CSV needs a `value` column"))?;
    let missing: Vec<&str> = categorical.keys().copied().filter(|name| column(name).is_none()).collect();
    if !missing.is_empty() {
        return Err(usage(format!("the CSV has no column for parameter(s) {missing:?}")));
    }
    let unknown: Vec<&str> = header
        .iter()
        .map(String::as_str)
        .filter(|h| {
            !(*h == "value"
                || *h == "state"
                || BOOKKEEPING_COLUMNS.contains(h)
                || categorical.contains_key(h)
                || h.strip_prefix("executed.").is_some_and(|name| categorical.get(name) == Some(&false)))
        })
        .collect();
    if !unknown.is_empty() {
        return Err(usage(format!(
            "the CSV has column(s) {unknown:?} that are not value, state, a parameter of the study or executed.NAME"
        )));
    }
    let state_column = column("state");
    let (mut trials, mut skipped) = (Vec::new(), 0);
    for (index, record) in reader.records().enumerate() {
        let record = record?;
        let row = index + 2;
        if state_column.is_some_and(|c| record.get(c).is_some_and(|s| s.trim() != "COMPLETED")) {
            skipped += 1;
            continue;
        }
        let number = |c: usize, what: &str| -> anyhow::Result<f64> {
            let text = record.get(c).unwrap_or_default().trim();
            let value: f64 =
                text.parse().map_err(|_| usage(format!("row {row}: {what} {text:?} is not a number")))?;
            if value.is_finite() {
                Ok(value)
            } else {
                Err(usage(format!("row {row}: {what} must be finite, got {text}")))
            }
        };
        let mut trial = pb::CompletedTrial { value: number(value_column, "value")?, ..Default::default() };
        for (c, name) in header.iter().enumerate() {
            match categorical.get(name.as_str()) {
                Some(true) => {
                    trial
                        .categories
                        .insert(name.clone(), record.get(c).unwrap_or_default().trim().to_string());
                }
                Some(false) => {
                    trial.parameters.insert(name.clone(), number(c, name)?);
                }
                None => {
                    if let Some(executed) = name.strip_prefix("executed.") {
                        if !record.get(c).unwrap_or_default().trim().is_empty() {
                            trial.executed_parameters.insert(executed.to_string(), number(c, name)?);
                        }
                    }
                }
            }
        }
        trials.push(trial);
    }
    Ok((trials, skipped))
}

/// Adds `trials` to `study` in batches; returns how many the server stored.
pub async fn add_in_batches(
    client: &Client,
    study: &str,
    trials: Vec<pb::CompletedTrial>,
) -> anyhow::Result<usize> {
    let mut added = 0;
    for batch in trials.chunks(ADD_BATCH) {
        added += client.add_trials(study, batch.to_vec()).await?.len();
    }
    Ok(added)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> pb::StudySpec {
        pb::StudySpec {
            name: "s".into(),
            parameters: vec![
                pb::ParameterSpec {
                    name: "x".into(),
                    kind: Some(pb::parameter_spec::Kind::Double(pb::DoubleRange {
                        min: 0.0,
                        max: 1.0,
                        scale: 1,
                    })),
                },
                pb::ParameterSpec {
                    name: "gait".into(),
                    kind: Some(pb::parameter_spec::Kind::Categorical(pb::CategoricalSpec {
                        values: vec!["walk".into(), "trot".into()],
                    })),
                },
            ],
            ..Default::default()
        }
    }

    fn trial(id: u64, state: pb::TrialState, value: Option<f64>) -> pb::Trial {
        pb::Trial {
            id,
            study: "s".into(),
            state: state as i32,
            parameters: HashMap::from([("x".into(), 0.25 * id as f64)]),
            categories: HashMap::from([("gait".into(), "trot".into())]),
            executed_parameters: HashMap::from([("x".into(), 0.26)]),
            metadata: HashMap::from([("robot".into(), "r1".into())]),
            value,
            ..Default::default()
        }
    }

    #[test]
    fn an_export_parses_back_to_the_same_spec_and_trials() {
        let trials =
            vec![trial(1, pb::TrialState::Completed, Some(1.5)), trial(2, pb::TrialState::Failed, None)];
        let text = export_lines(&spec(), &trials).unwrap();
        assert_eq!(text.lines().count(), 3);
        assert!(text.starts_with("{\"spec\":"), "{text}");
        let (back_spec, back_trials) = parse_export(&text).unwrap();
        assert_eq!(back_spec, spec());
        assert_eq!(back_trials, trials);
        let (completed, skipped) = completed_trials(&back_trials);
        assert_eq!((completed.len(), skipped), (1, 1));
        assert_eq!(completed[0].executed_parameters["x"], 0.26);
        assert_eq!(completed[0].categories["gait"], "trot");
        assert!(parse_export("").is_err());
        let broken = format!("{}\nnot json\n", text.lines().next().unwrap());
        assert!(parse_export(&broken).unwrap_err().to_string().contains("line 2"));
    }

    #[test]
    fn csv_rows_become_completed_trials_and_the_trials_csv_output_reads_back() {
        let minimal = "x,gait,value\n0.5,walk,1.25\n0.75,trot,-2\n";
        let (trials, skipped) = csv_trials(minimal, &spec()).unwrap();
        assert_eq!((trials.len(), skipped), (2, 0));
        assert_eq!(trials[1].parameters["x"], 0.75);
        assert_eq!(trials[1].categories["gait"], "trot");
        assert_eq!(trials[1].value, -2.0);
        let exported = "id,state,value,failure_reason,worker_id,create_time,complete_time,lease_expire_time,model_input,x,gait,executed.x\n\
                        1,COMPLETED,0.5,,w1,,,,executed,0.1,walk,0.11\n\
                        2,FAILED,,boom,w1,,,,,0.2,trot,\n";
        let (trials, skipped) = csv_trials(exported, &spec()).unwrap();
        assert_eq!((trials.len(), skipped), (1, 1));
        assert_eq!(trials[0].executed_parameters["x"], 0.11);
    }

    #[test]
    fn bad_csvs_say_what_to_fix() {
        let message = |text: &str| csv_trials(text, &spec()).unwrap_err().to_string();
        assert!(message("x,gait\n0.5,walk\n").contains("`value` column"));
        assert!(message("x,value\n0.5,1\n").contains("\"gait\""));
        assert!(message("x,gait,value,speed\n0.5,walk,1,3\n").contains("\"speed\""));
        assert!(message("x,gait,value,executed.gait\n0.5,walk,1,0\n").contains("executed.gait"));
        assert!(message("x,gait,value\nabc,walk,1\n").contains("row 2: x \"abc\" is not a number"));
        assert!(message("x,gait,value\n0.5,walk,NaN\n").contains("finite"));
    }
}
