//! How results look on stdout: aligned tables and `key: value` blocks for people, JSON for
//! scripts (`--json`, proto3 JSON names via `robopt_client::json`), CSV for spreadsheets
//! (`trials --csv`). Every function here is pure — data in, text out — so the formats are
//! pinned by unit tests.
//!
//! Tables round numbers to 6 significant digits to stay readable; JSON and CSV carry every
//! digit (Rust's shortest round-trip formatting), so nothing is lost when a script reads them.

use std::collections::{BTreeSet, HashMap};

use robopt_client::json::{self, ProtoMessage};
use robopt_client::pb::{self, parameter_spec};

/// Which of the three renderings to produce.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// Aligned columns for a terminal.
    Table,
    /// Pretty-printed proto3 JSON.
    Json,
    /// RFC 4180 CSV with a header row (trial lists only).
    Csv,
}

/// Columns of text, padded to the widest cell, two spaces apart; numeric columns are
/// right-aligned so decimal points line up more often than not.
pub struct Table {
    headers: Vec<String>,
    numeric: Vec<bool>,
    rows: Vec<Vec<String>>,
}

/// Cell `column` of `row`, blank past the row's end.
fn cell(row: &[String], column: usize) -> &str {
    row.get(column).map(String::as_str).unwrap_or("")
}

impl Table {
    /// A table with `columns` as `(header, is_numeric)`.
    pub fn new(columns: Vec<(String, bool)>) -> Table {
        let (headers, numeric) = columns.into_iter().unzip();
        Table { headers, numeric, rows: Vec::new() }
    }

    /// Appends a row; missing trailing cells are blank, extra cells are ignored.
    pub fn push(&mut self, row: Vec<String>) {
        self.rows.push(row);
    }

    /// The table as text, one line per row after the header, each ending in `\n`, with no
    /// trailing spaces.
    pub fn render(&self) -> String {
        let mut widths: Vec<usize> = self.headers.iter().map(|h| h.chars().count()).collect();
        for row in &self.rows {
            for (column, width) in widths.iter_mut().enumerate() {
                *width = (*width).max(cell(row, column).chars().count());
            }
        }
        let mut text = String::new();
        for row in std::iter::once(&self.headers).chain(&self.rows) {
            let mut line = String::new();
            for (column, (&width, &numeric)) in widths.iter().zip(&self.numeric).enumerate() {
                let value = cell(row, column);
                let padding = " ".repeat(width - value.chars().count());
                if column > 0 {
                    line.push_str("  ");
                }
                if numeric {
                    line.push_str(&padding);
                    line.push_str(value);
                } else {
                    line.push_str(value);
                    line.push_str(&padding);
                }
            }
            text.push_str(line.trim_end());
            text.push('\n');
        }
        text
    }
}

/// `key: value` lines with the values aligned.
pub fn key_values(pairs: &[(&str, String)]) -> String {
    let width = pairs.iter().map(|(key, _)| key.chars().count()).max().unwrap_or(0);
    pairs
        .iter()
        .map(|(key, value)| {
            format!("{:width$}  {value}\n", format!("{key}:"), width = width + 1).replace("  \n", "\n")
        })
        .collect()
}

/// A number for a table: integers as integers (`3`, not `3.0`), others to 6 significant
/// digits with trailing zeros dropped, scientific notation outside [1e-4, 1e15).
pub fn human_number(value: f64) -> String {
    if !value.is_finite() {
        return value.to_string();
    }
    if value.fract() == 0.0 && value.abs() < 1e15 {
        return format!("{value:.0}");
    }
    let magnitude = value.abs();
    if !(1e-4..1e15).contains(&magnitude) {
        let text = format!("{value:.5e}");
        let (mantissa, exponent) = text.split_once('e').unwrap_or((&text, "0"));
        return format!("{}e{exponent}", trim_zeros(mantissa));
    }
    let decimals = (5 - magnitude.log10().floor() as i32).max(0) as usize;
    trim_zeros(&format!("{value:.decimals$}")).to_string()
}

fn trim_zeros(text: &str) -> &str {
    if text.contains('.') {
        text.trim_end_matches('0').trim_end_matches('.')
    } else {
        text
    }
}

/// A timestamp in RFC 3339 UTC, to the second for tables (`full = false`) or with its
/// fraction for CSV; blank when unset.
pub fn timestamp(time: Option<&prost_types::Timestamp>, full: bool) -> String {
    match time {
        None => String::new(),
        Some(time) if full => time.to_string(),
        Some(time) => prost_types::Timestamp { seconds: time.seconds, nanos: 0 }.to_string(),
    }
}

/// The name of an enum value as the proto writes it (`COMPLETED`), or its number if this
/// client does not know it (a newer server).
fn enum_name<E: TryFrom<i32>>(value: i32, name: impl Fn(&E) -> &'static str) -> String {
    E::try_from(value).map(|known| name(&known).to_string()).unwrap_or_else(|_| value.to_string())
}

/// The trial state as the proto writes it.
pub fn state_name(state: i32) -> String {
    enum_name(state, pb::TrialState::as_str_name)
}

/// Where the study's model placed a trial: `executed`, `intended`, or empty (not COMPLETED,
/// or no model).
pub fn model_input_name(trial: &pb::Trial) -> String {
    pb::ModelInput::label_of(trial.model_input).to_string()
}

/// Parameter columns in the study's order, then any other names found in `maps`, sorted
/// (a trial added by an older spec, or when the study could not be fetched).
pub fn parameter_order<'a>(
    spec: Option<&pb::StudySpec>,
    maps: impl IntoIterator<Item = &'a HashMap<String, f64>>,
) -> Vec<String> {
    let mut order: Vec<String> =
        spec.map(|spec| spec.parameters.iter().map(|p| p.name.clone()).collect()).unwrap_or_default();
    let extra: BTreeSet<&String> =
        maps.into_iter().flat_map(|map| map.keys()).filter(|name| !order.contains(name)).collect();
    order.extend(extra.into_iter().cloned());
    order
}

/// One message as pretty JSON.
pub fn json_one<M: ProtoMessage>(message: &M) -> anyhow::Result<String> {
    Ok(json::to_string_pretty(message)? + "\n")
}

/// A list of messages as a pretty JSON array.
pub fn json_list<M: ProtoMessage>(messages: &[M]) -> anyhow::Result<String> {
    Ok(json::list_to_string_pretty(messages)? + "\n")
}

/// `study list`: one row per study.
pub fn studies_table(studies: &[pb::Study]) -> String {
    let columns = [
        ("NAME", false),
        ("STRATEGY", false),
        ("GOAL", false),
        ("DIM", true),
        ("TRIALS", true),
        ("COMPLETED", true),
        ("CREATED", false),
    ];
    let mut table = Table::new(columns.iter().map(|&(h, n)| (h.to_string(), n)).collect());
    for study in studies {
        let spec = study.spec.clone().unwrap_or_default();
        let strategy = spec.algorithm.as_ref().map_or(0, |a| a.strategy);
        table.push(vec![
            study.name.clone(),
            enum_name(strategy, pb::Strategy::as_str_name),
            enum_name(spec.goal, pb::Goal::as_str_name),
            spec.parameters.len().to_string(),
            study.trial_count.to_string(),
            study.completed_count.to_string(),
            timestamp(study.create_time.as_ref(), false),
        ]);
    }
    table.render()
}

/// `study show` / `study create`: the study's settings, then its parameters as a table.
pub fn study_details(study: &pb::Study) -> String {
    let spec = study.spec.clone().unwrap_or_default();
    let algorithm = spec.algorithm.clone().unwrap_or_default();
    let noise = if algorithm.input_noise.is_empty() {
        "none".to_string()
    } else {
        algorithm.input_noise.iter().map(|sigma| human_number(*sigma)).collect::<Vec<_>>().join(", ")
    };
    let optional = |value: Option<String>| value.unwrap_or_else(|| "default".to_string());
    let mut text = key_values(&[
        ("name", study.name.clone()),
        ("state", enum_name(study.state, pb::StudyState::as_str_name)),
        ("goal", enum_name(spec.goal, pb::Goal::as_str_name)),
        ("strategy", enum_name(algorithm.strategy, pb::Strategy::as_str_name)),
        ("input noise", noise),
        ("initial trials", optional(algorithm.initial_trials.map(|n| n.to_string()))),
        ("seed", optional(algorithm.seed.map(|n| n.to_string()))),
        ("lease", optional(spec.lease_seconds.map(|n| format!("{n} s")))),
        ("trials", format!("{} ({} completed)", study.trial_count, study.completed_count)),
        ("created", timestamp(study.create_time.as_ref(), false)),
    ]);
    text.push('\n');
    let columns = [("PARAMETER", false), ("KIND", false), ("MIN", true), ("MAX", true), ("SCALE", false)];
    let mut table = Table::new(columns.iter().map(|&(h, n)| (h.to_string(), n)).collect());
    for parameter in &spec.parameters {
        let row = match &parameter.kind {
            Some(parameter_spec::Kind::Double(range)) => vec![
                "double".to_string(),
                human_number(range.min),
                human_number(range.max),
                enum_name(range.scale, pb::Scale::as_str_name),
            ],
            Some(parameter_spec::Kind::Integer(range)) => {
                vec!["int".to_string(), human_number(range.min), human_number(range.max), String::new()]
            }
            Some(parameter_spec::Kind::Categorical(categorical)) => {
                vec![
                    format!("cat:{}", categorical.values.join(",")),
                    String::new(),
                    String::new(),
                    String::new(),
                ]
            }
            None => vec!["?".to_string()],
        };
        table.push(std::iter::once(parameter.name.clone()).chain(row).collect());
    }
    text + &table.render()
}

/// `trials`, `suggest`, `report`: one row per trial with a column per parameter (in
/// `order`). The lease column appears when a trial is PENDING, the failure column when one
/// FAILED, and where the model placed each trial (MODELLED_AT) when one reported executed
/// parameters, so a plain listing of finished trials stays narrow.
pub fn trials_table(trials: &[pb::Trial], order: &[String]) -> String {
    let any_pending = trials.iter().any(|t| t.state == pb::TrialState::Pending as i32);
    let any_failed = trials.iter().any(|t| !t.failure_reason.is_empty());
    let any_executed = trials.iter().any(|t| !t.executed_parameters.is_empty());
    let mut columns =
        vec![("ID".to_string(), true), ("STATE".to_string(), false), ("VALUE".to_string(), true)];
    columns.extend(order.iter().map(|name| (name.clone(), true)));
    columns.push(("WORKER".to_string(), false));
    if any_pending {
        columns.push(("LEASE_EXPIRES".to_string(), false));
    }
    if any_executed {
        columns.push(("MODELLED_AT".to_string(), false));
    }
    if any_failed {
        columns.push(("FAILURE".to_string(), false));
    }
    let mut table = Table::new(columns);
    for trial in trials {
        let mut row = vec![
            trial.id.to_string(),
            state_name(trial.state),
            trial.value.map(human_number).unwrap_or_default(),
        ];
        row.extend(
            order.iter().map(|name| parameter_cell(&trial.parameters, &trial.categories, name, human_number)),
        );
        row.push(trial.worker_id.clone());
        if any_pending {
            let pending = trial.state == pb::TrialState::Pending as i32;
            row.push(if pending {
                timestamp(trial.lease_expire_time.as_ref(), false)
            } else {
                String::new()
            });
        }
        if any_executed {
            row.push(model_input_name(trial));
        }
        if any_failed {
            row.push(trial.failure_reason.clone());
        }
        table.push(row);
    }
    table.render()
}

/// `trials --csv`: every field a spreadsheet needs, full precision. Parameters are columns
/// named after them; executed parameters, when any trial has them, are `executed.NAME`.
pub fn trials_csv(trials: &[pb::Trial], order: &[String]) -> anyhow::Result<String> {
    let executed_order = parameter_order(None, trials.iter().map(|t| &t.executed_parameters));
    let mut writer = csv::Writer::from_writer(Vec::new());
    let mut header: Vec<String> = [
        "id",
        "state",
        "value",
        "failure_reason",
        "worker_id",
        "create_time",
        "complete_time",
        "lease_expire_time",
        "model_input",
    ]
    .map(String::from)
    .to_vec();
    header.extend(order.iter().cloned());
    header.extend(executed_order.iter().map(|name| format!("executed.{name}")));
    writer.write_record(&header)?;
    for trial in trials {
        let mut record = vec![
            trial.id.to_string(),
            state_name(trial.state),
            trial.value.map(|v| v.to_string()).unwrap_or_default(),
            trial.failure_reason.clone(),
            trial.worker_id.clone(),
            timestamp(trial.create_time.as_ref(), true),
            timestamp(trial.complete_time.as_ref(), true),
            timestamp(trial.lease_expire_time.as_ref(), true),
            model_input_name(trial),
        ];
        record.extend(
            order
                .iter()
                .map(|name| parameter_cell(&trial.parameters, &trial.categories, name, |v| v.to_string())),
        );
        record.extend(
            executed_order
                .iter()
                .map(|name| trial.executed_parameters.get(name).map(f64::to_string).unwrap_or_default()),
        );
        writer.write_record(&record)?;
    }
    Ok(String::from_utf8(writer.into_inner()?)?)
}

/// `best`: the recommendation's trial, method and values, then its parameters.
pub fn recommendation_details(recommendation: &pb::Recommendation, order: &[String]) -> String {
    // An untried point names the trial it refines; the observed value is that trial's.
    let untried = recommendation.method == "robust_model_optimum";
    let trial = if untried {
        format!("{} (an untried point in its noise ball)", recommendation.trial_id)
    } else {
        recommendation.trial_id.to_string()
    };
    let mut pairs = vec![
        ("trial", trial),
        ("method", recommendation.method.clone()),
        (
            if untried { "observed value at the trial" } else { "observed value" },
            human_number(recommendation.observed_value),
        ),
        ("robust value", recommendation.robust_value.map(human_number).unwrap_or_else(|| "-".to_string())),
        (
            "robust std dev",
            recommendation.robust_std_dev.map(human_number).unwrap_or_else(|| "-".to_string()),
        ),
    ];
    for name in order {
        if recommendation.parameters.contains_key(name) || recommendation.categories.contains_key(name) {
            pairs.push((
                name.as_str(),
                parameter_cell(&recommendation.parameters, &recommendation.categories, name, human_number),
            ));
        }
    }
    key_values(&pairs)
}

/// `best --history`: one row per model fit, oldest first.
pub fn recommendation_history_table(snapshots: &[pb::RecommendationSnapshot]) -> String {
    let columns = [
        ("COMPLETED", true),
        ("TRIAL", true),
        ("ROBUST", true),
        ("STD_DEV", true),
        ("OBSERVED", true),
        ("METHOD", false),
        ("TIME", false),
    ];
    let mut table = Table::new(columns.iter().map(|&(h, n)| (h.to_string(), n)).collect());
    let or_dash = |v: Option<f64>| v.map(human_number).unwrap_or_else(|| "-".to_string());
    for snapshot in snapshots {
        let r = snapshot.recommendation.clone().unwrap_or_default();
        table.push(vec![
            snapshot.completed_trials.to_string(),
            r.trial_id.to_string(),
            or_dash(r.robust_value),
            or_dash(r.robust_std_dev),
            human_number(r.observed_value),
            r.method,
            timestamp(snapshot.time.as_ref(), false),
        ]);
    }
    table.render()
}

/// A parameter's cell: its number, formatted by `format`, or its categorical value; empty when
/// the trial has neither.
fn parameter_cell(
    parameters: &HashMap<String, f64>,
    categories: &HashMap<String, String>,
    name: &str,
    format: impl Fn(f64) -> String,
) -> String {
    parameters.get(name).map(|v| format(*v)).or_else(|| categories.get(name).cloned()).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ts(seconds: i64, nanos: i32) -> Option<prost_types::Timestamp> {
        Some(prost_types::Timestamp { seconds, nanos })
    }

    fn trials() -> Vec<pb::Trial> {
        vec![
            pb::Trial {
                id: 1,
                study: "demo".into(),
                state: pb::TrialState::Completed as i32,
                parameters: HashMap::from([("x".into(), 0.5), ("n".into(), 3.0)]),
                value: Some(-1.234_567_89),
                worker_id: "w1".into(),
                create_time: ts(1_700_000_000, 0),
                complete_time: ts(1_700_000_010, 250_000_000),
                executed_parameters: HashMap::from([("x".into(), 0.512_345_678_9)]),
                model_input: pb::ModelInput::Executed as i32,
                ..Default::default()
            },
            pb::Trial {
                id: 2,
                study: "demo".into(),
                state: pb::TrialState::Failed as i32,
                parameters: HashMap::from([("x".into(), 0.125), ("n".into(), 10.0)]),
                failure_reason: "robot fell over, twice".into(),
                worker_id: "w2".into(),
                ..Default::default()
            },
            pb::Trial {
                id: 10,
                study: "demo".into(),
                state: pb::TrialState::Pending as i32,
                parameters: HashMap::from([("x".into(), 1e-7), ("n".into(), 1.0)]),
                worker_id: "w1".into(),
                lease_expire_time: ts(1_700_003_600, 5),
                ..Default::default()
            },
        ]
    }

    fn order() -> Vec<String> {
        vec!["x".into(), "n".into()]
    }

    #[test]
    fn tables_align_text_left_and_numbers_right_without_trailing_spaces() {
        let mut table = Table::new(vec![("NAME".into(), false), ("N".into(), true), ("NOTE".into(), false)]);
        table.push(vec!["a".into(), "1".into(), "".into()]);
        table.push(vec!["longer".into(), "1234".into(), "x".into()]);
        table.push(vec!["short-row".into()]);
        assert_eq!(
            table.render(),
            "NAME          N  NOTE\n\
             a             1\n\
             longer     1234  x\n\
             short-row\n"
        );
    }

    #[test]
    fn human_numbers_are_short_and_keep_integers_integral() {
        assert_eq!(human_number(3.0), "3");
        assert_eq!(human_number(-42.0), "-42");
        assert_eq!(human_number(0.5), "0.5");
        assert_eq!(human_number(-1.234_567_89), "-1.23457");
        assert_eq!(human_number(123.456_789), "123.457");
        assert_eq!(human_number(0.000_123_456_7), "0.000123457");
        assert_eq!(human_number(1e-7), "1e-7");
        assert_eq!(human_number(-2.5e-9), "-2.5e-9");
        assert_eq!(human_number(1.5e20), "1.5e20");
        assert_eq!(human_number(f64::NAN), "NaN");
    }

    #[test]
    fn trials_table_has_a_column_per_parameter_and_shows_lease_and_failure_only_when_needed() {
        let expected = "\
ID  STATE         VALUE      x   n  WORKER  LEASE_EXPIRES         MODELLED_AT  FAILURE
 1  COMPLETED  -1.23457    0.5   3  w1                            executed
 2  FAILED               0.125  10  w2                                         robot fell over, twice
10  PENDING               1e-7   1  w1      2023-11-14T23:13:20Z
";
        assert_eq!(trials_table(&trials(), &order()), expected);
        let without_executed = trials_table(&trials()[1..2], &order());
        assert_eq!(
            without_executed,
            "ID  STATE   VALUE      x   n  WORKER  FAILURE\n 2  FAILED         0.125  10  w2      robot fell over, twice\n"
        );
    }

    #[test]
    fn trials_csv_has_full_precision_quoting_and_executed_columns() {
        let expected = "\
id,state,value,failure_reason,worker_id,create_time,complete_time,lease_expire_time,model_input,x,n,executed.x
1,COMPLETED,-1.23456789,,w1,2023-11-14T22:13:20Z,2023-11-14T22:13:30.250Z,,executed,0.5,3,0.5123456789
2,FAILED,,\"robot fell over, twice\",w2,,,,,0.125,10,
10,PENDING,,,w1,,,2023-11-14T23:13:20.000000005Z,,0.0000001,1,
";
        assert_eq!(trials_csv(&trials(), &order()).unwrap(), expected);
    }

    #[test]
    fn trials_csv_parses_back_to_the_same_values() {
        let text = trials_csv(&trials(), &order()).unwrap();
        let mut reader = csv::Reader::from_reader(text.as_bytes());
        let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), 3);
        assert_eq!(rows[0][2].parse::<f64>().unwrap(), -1.234_567_89);
        assert_eq!(rows[2][9].parse::<f64>().unwrap(), 1e-7);
        assert_eq!(&rows[1][3], "robot fell over, twice");
    }

    #[test]
    fn json_lists_are_arrays_of_proto3_json_objects() {
        let text = json_list(&trials()[1..2]).unwrap();
        let value: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(
            value,
            serde_json::json!([{
                "id": 2,
                "study": "demo",
                "state": "FAILED",
                "parameters": {"x": 0.125, "n": 10.0},
                "failureReason": "robot fell over, twice",
                "workerId": "w2",
                "categories": {},
                "executedParameters": {},
                "metadata": {},
                "modelInput": "MODEL_INPUT_UNSPECIFIED",
            }])
        );
        assert_eq!(json_list::<pb::Trial>(&[]).unwrap(), "[]\n");
    }

    #[test]
    fn parameter_order_follows_the_spec_then_sorts_extras() {
        let spec = pb::StudySpec {
            parameters: vec![
                pb::ParameterSpec { name: "y".into(), kind: None },
                pb::ParameterSpec { name: "a".into(), kind: None },
            ],
            ..Default::default()
        };
        let maps = [HashMap::from([("z".to_string(), 1.0), ("a".to_string(), 1.0), ("b".to_string(), 1.0)])];
        assert_eq!(parameter_order(Some(&spec), &maps), ["y", "a", "b", "z"]);
        assert_eq!(parameter_order(None, &maps), ["a", "b", "z"]);
    }

    fn study() -> pb::Study {
        pb::Study {
            name: "arm".into(),
            spec: Some(pb::StudySpec {
                name: "arm".into(),
                parameters: vec![
                    robopt_client::spec::parse_parameter("kp=double:0.01:10:log").unwrap(),
                    robopt_client::spec::parse_parameter("steps=int:1:5").unwrap(),
                ],
                goal: pb::Goal::Maximize as i32,
                algorithm: Some(pb::AlgorithmConfig {
                    strategy: pb::Strategy::UboBoltz as i32,
                    input_noise: vec![0.02],
                    seed: Some(7),
                    ..Default::default()
                }),
                lease_seconds: Some(600),
            }),
            state: pb::StudyState::Active as i32,
            trial_count: 12,
            completed_count: 10,
            create_time: ts(1_700_000_000, 999),
        }
    }

    #[test]
    fn study_details_list_settings_then_parameters() {
        let expected = "\
name:            arm
state:           ACTIVE
goal:            MAXIMIZE
strategy:        UBO_BOLTZ
input noise:     0.02
initial trials:  default
seed:            7
lease:           600 s
trials:          12 (10 completed)
created:         2023-11-14T22:13:20Z

PARAMETER  KIND     MIN  MAX  SCALE
kp         double  0.01   10  LOG
steps      int        1    5
";
        assert_eq!(study_details(&study()), expected);
    }

    #[test]
    fn studies_table_summarises_each_study() {
        let expected = "\
NAME  STRATEGY   GOAL      DIM  TRIALS  COMPLETED  CREATED
arm   UBO_BOLTZ  MAXIMIZE    2      12         10  2023-11-14T22:13:20Z
";
        assert_eq!(studies_table(&[study()]), expected);
    }

    #[test]
    fn recommendation_shows_values_and_parameters_in_order() {
        let recommendation = pb::Recommendation {
            trial_id: 7,
            parameters: HashMap::from([("x".into(), 0.3), ("n".into(), 2.0)]),
            robust_value: Some(0.123_456_7),
            observed_value: 0.1,
            method: "robust_incumbent".into(),
            robust_std_dev: Some(0.02),
            categories: HashMap::new(),
        };
        let expected = "\
trial:           7
method:          robust_incumbent
observed value:  0.1
robust value:    0.123457
robust std dev:  0.02
x:               0.3
n:               2
";
        assert_eq!(recommendation_details(&recommendation, &order()), expected);
        let untried = pb::Recommendation { method: "robust_model_optimum".into(), ..recommendation.clone() };
        let shown = recommendation_details(&untried, &order());
        assert!(shown.contains("7 (an untried point in its noise ball)\n"), "{shown}");
        assert!(shown.contains("observed value at the trial:  0.1\n"), "{shown}");
        let without_model = pb::Recommendation { robust_value: None, ..recommendation };
        assert!(recommendation_details(&without_model, &order()).contains("robust value:    -\n"));
    }

    #[test]
    fn the_recommendation_history_is_a_row_per_fit() {
        let snapshot = |completed, trial_id, robust_value| pb::RecommendationSnapshot {
            completed_trials: completed,
            time: Some(prost_types::Timestamp { seconds: 1_700_000_000, nanos: 0 }),
            recommendation: Some(pb::Recommendation {
                trial_id,
                robust_value,
                robust_std_dev: robust_value.map(|_| 0.05),
                observed_value: 0.25,
                method: if robust_value.is_some() { "robust_incumbent" } else { "best_observed" }.into(),
                ..Default::default()
            }),
        };
        let expected = "\
COMPLETED  TRIAL  ROBUST  STD_DEV  OBSERVED  METHOD            TIME
       10      3       -        -      0.25  best_observed     2023-11-14T22:13:20Z
       12     11   0.375     0.05      0.25  robust_incumbent  2023-11-14T22:13:20Z
";
        let table = recommendation_history_table(&[snapshot(10, 3, None), snapshot(12, 11, Some(0.375))]);
        assert_eq!(table, expected);
    }

    #[test]
    fn unknown_enum_numbers_print_as_numbers() {
        assert_eq!(state_name(99), "99");
        assert_eq!(state_name(2), "COMPLETED");
    }
}
