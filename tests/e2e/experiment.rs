//! `robopt experiment` end to end: the binary with its embedded server and in-process
//! workers, small enough for CI (issue 5's tests): every output file with the expected shape,
//! an experiment killed mid-way resuming (in two shards) to exactly the results of an
//! uninterrupted one, and `robopt demo`, the README's first command, on a small budget.

use crate::support::bin;
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const METHODS: [&str; 4] = ["bo", "ubo", "ubo-boltz", "ubo-boltz-x4"];

/// `robopt experiment ARGS… --out OUT` with an embedded server whose data dir goes under
/// `tmp` (so a killed run leaves nothing in the system's temp dir).
fn experiment(args: &[&str], out: &Path, tmp: &Path) -> Command {
    let mut command = Command::new(bin("robopt"));
    command.arg("experiment").args(args).arg("--out").arg(out);
    command.env_remove("ROBOPT_SERVER").env("TMPDIR", tmp).stdin(Stdio::null());
    command
}

fn read_json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

#[test]
fn small_experiments_on_rkhs_and_rover4_write_every_output() {
    for (problem, initial) in [("rkhs", 5u64), ("rover4", 30)] {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("out");
        let output = experiment(
            &["--problem", problem, "--reps", "2", "--budget", "10", "--mc", "100"],
            &out,
            tmp.path(),
        )
        .output()
        .unwrap();
        let stdout = String::from_utf8_lossy(&output.stdout);
        assert!(output.status.success(), "{problem}: {}\n{stdout}", String::from_utf8_lossy(&output.stderr));

        let settings = read_json(&out.join("experiment.json"));
        assert_eq!(settings["problem"], problem);
        assert_eq!(settings["initial"], initial);
        assert_eq!(settings["sigma"], 0.02);
        for method in METHODS {
            for rep in 1..=2 {
                let run = read_json(&out.join(format!("runs/{method}-rep00{rep}.json")));
                let checkpoints = run["checkpoints"].as_array().unwrap();
                let evaluations: Vec<u64> =
                    checkpoints.iter().map(|c| c["evaluations"].as_u64().unwrap()).collect();
                assert_eq!(evaluations, (0..=10).collect::<Vec<_>>(), "{problem} {method} {rep}");
                // Exactly the budget: the workers share one max_trials, even four of them.
                assert_eq!(
                    run["values"].as_array().unwrap().len() as u64,
                    initial + 10,
                    "{problem} {method}"
                );
                for checkpoint in checkpoints {
                    let (k, completed) = (
                        checkpoint["evaluations"].as_u64().unwrap(),
                        checkpoint["completed"].as_u64().unwrap(),
                    );
                    if method.ends_with("-x4") {
                        assert!(completed >= initial + k && completed <= initial + 10, "{checkpoint}");
                    } else {
                        assert_eq!(completed, initial + k, "{checkpoint}");
                    }
                    assert!(checkpoint["g"].as_f64().unwrap().is_finite(), "{checkpoint}");
                    let expected_method =
                        if method == "bo" { "best_observed" } else { "unscented_incumbent" };
                    assert_eq!(checkpoint["method"], expected_method);
                    assert_eq!(
                        checkpoint["parameters"].as_array().unwrap().len(),
                        if problem == "rkhs" { 1 } else { 4 }
                    );
                }
                assert!(run["wall_seconds"].as_f64().unwrap() > 0.0);
            }
        }
        let curves = std::fs::read_to_string(out.join("curves.csv")).unwrap();
        assert_eq!(curves.lines().count(), 1 + 4 * 2 * 11, "{problem} curves.csv");
        let means = std::fs::read_to_string(out.join("curves_mean.csv")).unwrap();
        assert_eq!(means.lines().count(), 1 + 4 * 11, "{problem} curves_mean.csv");
        assert!(means.lines().skip(1).all(|line| line.split(',').nth(2) == Some("2")), "{means}");
        let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
        for method in METHODS {
            assert!(summary.contains(&format!("| {method} | 2 |")), "{summary}");
        }
        assert!(summary.contains("g @ 10") && stdout.contains("g @ 10"), "{summary}");
        let png = std::fs::read(out.join(format!("{problem}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        assert!(png.len() > 10_000, "a plot with curves is more than a blank image");
        let finals = std::fs::read(out.join(format!("{problem}-final.png"))).unwrap();
        assert!(finals.starts_with(b"\x89PNG") && finals.len() > 10_000, "{problem}-final.png");
    }
}

/// A run record without the timings, which are the only thing allowed to differ.
fn without_timings(mut run: Value) -> Value {
    let object = run.as_object_mut().unwrap();
    object.remove("wall_seconds");
    object.remove("metric_seconds");
    run
}

#[test]
fn an_interrupted_experiment_resumes_in_shards_to_the_same_results() {
    let tmp = tempfile::tempdir().unwrap();
    let args =
        ["--problem", "rkhs", "--methods", "bo,ubo-boltz", "--reps", "4", "--budget", "25", "--mc", "50"];
    let runs = 8;

    let whole = tmp.path().join("whole");
    let status =
        experiment(&args, &whole, tmp.path()).stdout(Stdio::null()).stderr(Stdio::null()).status().unwrap();
    assert!(status.success());

    let resumed = tmp.path().join("resumed");
    let mut child =
        experiment(&args, &resumed, tmp.path()).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    // Finished runs; a write cut off by the kill may leave a temporary file beside them.
    let count = || {
        std::fs::read_dir(resumed.join("runs"))
            .map(|dir| {
                dir.filter(|e| e.as_ref().is_ok_and(|e| e.path().extension() == Some("json".as_ref())))
                    .count()
            })
            .unwrap_or(0)
    };
    let deadline = Instant::now() + Duration::from_secs(120);
    while count() < 2 {
        assert!(Instant::now() < deadline, "no runs finished within 2 minutes");
        assert!(child.try_wait().unwrap().is_none(), "the experiment ended before it could be interrupted");
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let done_at_kill = count();
    assert!(done_at_kill < runs, "killed after {done_at_kill} of {runs} runs: not an interruption");

    // Resume as two concurrent shards of the repetitions sharing the directory, then once
    // unsharded, which finds every run done and only summarizes.
    let shards: Vec<_> = ["1/2", "2/2"]
        .iter()
        .map(|shard| {
            let sharded: Vec<&str> = args.iter().copied().chain(["--shard", shard]).collect();
            experiment(&sharded, &resumed, tmp.path())
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for shard in shards {
        let output = shard.wait_with_output().unwrap();
        assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    }
    assert_eq!(count(), runs, "the two shards together did not finish every run");
    let output = experiment(&args, &resumed, tmp.path()).output().unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let summary = std::fs::read_to_string(resumed.join("summary.md")).unwrap();
    assert!(summary.contains("| bo | 4 |") && summary.contains("| ubo-boltz | 4 |"), "{summary}");
    for method in ["bo", "ubo-boltz"] {
        for rep in 1..=4 {
            let name = format!("runs/{method}-rep00{rep}.json");
            assert_eq!(
                without_timings(read_json(&resumed.join(&name))),
                without_timings(read_json(&whole.join(&name))),
                "{name} differs after resuming"
            );
        }
    }
    // Flags that change the numbers are refused in a directory holding another experiment.
    let output = experiment(&["--problem", "rkhs", "--budget", "30"], &resumed, tmp.path()).output().unwrap();
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("budget: 25 there, 30 now") && stderr.contains("another --out"), "{stderr}");
}

#[test]
fn the_demo_compares_ubo_boltz_and_bo_and_writes_its_plot() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let output = Command::new(bin("robopt"))
        .args(["demo", "--budget", "5", "--out"])
        .arg(&out)
        .env_remove("ROBOPT_SERVER")
        .env("TMPDIR", tmp.path())
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{}\n{stdout}", String::from_utf8_lossy(&output.stderr));
    let rows: Vec<&str> =
        stdout.lines().filter(|line| line.starts_with("robust-x4 ") || line.starts_with("bo-x4 ")).collect();
    assert_eq!(rows.len(), 2, "one row per method:\n{stdout}");
    for row in rows {
        // 30 initial + 5 trials; a recommendation with four coordinates and g ± sd.
        assert!(row.split_whitespace().nth(1) == Some("35"), "{row}");
        assert!(row.matches(',').count() == 3 && row.contains(" ± "), "{row}");
    }
    let png = std::fs::read(out.join("rover4.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG"), "rover4.png is not a PNG");
    for method in ["robust-x4", "bo-x4"] {
        let run = read_json(&out.join(format!("runs/{method}-rep001.json")));
        assert_eq!(run["values"].as_array().unwrap().len(), 35, "{method}");
    }
    // The demo checks its flags like the experiment does.
    let output = Command::new(bin("robopt"))
        .args(["demo", "--sigma", "0.9", "--out"])
        .arg(&out)
        .env_remove("ROBOPT_SERVER")
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("--sigma 0.9 must be in [0, 0.5]"));
}
