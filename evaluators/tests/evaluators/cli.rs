//! The `robopt-worker` binary's `list` and `eval` commands, run as a user would: output on
//! stdout, errors on stderr, exit codes 0 / 1 (bad input lines) / 2 (errors).

use std::io::Write;
use std::process::{Command, Output, Stdio};

/// Runs the worker binary with `args`, feeding `stdin`.
fn worker(args: &[&str], stdin: &str) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_robopt-worker"))
        .args(args)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(stdin.as_bytes()).unwrap();
    child.wait_with_output().unwrap()
}

#[test]
fn list_shows_every_registered_evaluator_with_dimension_and_goal() {
    let output = worker(&["list"], "");
    assert!(output.status.success());
    let table = String::from_utf8(output.stdout).unwrap();
    for evaluator in robopt_evaluators::registry() {
        let row = table.lines().find(|line| line.split_whitespace().next() == Some(evaluator.name()));
        let row = row.unwrap_or_else(|| panic!("no row for {}:\n{table}", evaluator.name()));
        let fields: Vec<&str> = row.split_whitespace().collect();
        assert_eq!(fields[1], evaluator.dimension().to_string());
        assert_eq!(fields[2], evaluator.goal().as_str());
    }
    let json = worker(&["list", "--json"], "");
    let entries: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    assert_eq!(entries.as_array().unwrap().len(), robopt_evaluators::registry().len());
    assert_eq!(entries[3]["upper"][0].as_f64().unwrap(), std::f64::consts::PI);
}

#[test]
fn eval_prints_one_value_per_line_and_null_with_an_error_for_bad_lines() {
    let output = worker(&["eval", "--evaluator", "rkhs"], "[0.5]\n[0.1, 0.2]\nnot json\n\n[0.077]\n");
    assert_eq!(output.status.code(), Some(1), "bad lines make the exit code 1");
    let stdout = String::from_utf8(output.stdout).unwrap();
    let values: Vec<serde_json::Value> =
        stdout.lines().map(|line| serde_json::from_str(line).unwrap()).collect();
    assert_eq!(values.len(), 4, "one output line per non-blank input line: {stdout}");
    assert!((values[0].as_f64().unwrap() - 0.335309949).abs() < 1e-9);
    assert!(values[1].is_null() && values[2].is_null());
    assert!((values[3].as_f64().unwrap() - 4.967609764).abs() < 1e-9);
    let stderr = String::from_utf8(output.stderr).unwrap();
    assert!(stderr.contains("line 2") && stderr.contains("takes 1"), "{stderr}");
    assert!(stderr.contains("line 3") && stderr.contains("not a JSON array"), "{stderr}");
}

#[test]
fn eval_of_good_lines_exits_zero_and_matches_the_library() {
    let output = worker(&["eval", "--evaluator", "rover4"], "[0.2652, 0.4407, 0.1450, 0.5485]\n");
    assert!(output.status.success());
    let value: f64 = String::from_utf8(output.stdout).unwrap().trim().parse().unwrap();
    let expected =
        robopt_evaluators::get("rover4").unwrap().evaluate(&[0.2652, 0.4407, 0.1450, 0.5485]).unwrap();
    assert_eq!(value, expected, "JSON output round-trips the f64 exactly");
}

#[test]
fn unknown_evaluator_and_socket_without_address_are_errors_with_exit_code_2() {
    let output = worker(&["eval", "--evaluator", "rover5"], "");
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8(output.stderr).unwrap().contains("rover4default"));
    let output = worker(&["eval", "--evaluator", "socket"], "");
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8(output.stderr).unwrap().contains("--socket"));
}
