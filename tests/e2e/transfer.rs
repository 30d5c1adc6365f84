//! Moving a study between servers with the CLI: `study export` on one, `study import` on
//! another gives the same completed trials (parameters, categories, executed parameters,
//! values, notes) with dense ids; `trials --csv` output added back with `trials add --csv`
//! gives the same points and values.

use crate::support::*;
use robopt_proto::v1 as pb;
use std::collections::HashMap;
use std::path::Path;
use std::process::Command;

/// Runs the CLI against `server`; panics with its stderr unless it succeeds.
fn robopt(server: &InProcessServer, args: &[&str], stdin_file: Option<&Path>) -> String {
    let mut command = Command::new(bin("robopt"));
    command.arg("--server").arg(server.url()).args(args);
    if let Some(path) = stdin_file {
        command.stdin(std::fs::File::open(path).expect("open input"));
    }
    let output = command.output().expect("run robopt");
    assert!(output.status.success(), "robopt {args:?} failed: {}", String::from_utf8_lossy(&output.stderr));
    String::from_utf8_lossy(&output.stdout).into_owned()
}

/// A map's entries in order, doubles by their bits.
type Entries<T> = Vec<(String, T)>;

/// What must survive a move: everything but ids, times and workers.
type Essence = (Entries<u64>, Entries<String>, Entries<u64>, Option<u64>, Entries<String>);

/// Creates the study the test moves, `name`, through the CLI.
fn create_study(server: &InProcessServer, name: &str) {
    let mut args = vec!["study", "create", "--name", name, "--param", "kp=double:0.1:10:log"];
    args.extend(["--param", "gait=cat:walk,trot", "--strategy", "sobol", "--input-noise", "0.02"]);
    robopt(server, &args, None);
}

fn essence(trial: &pb::Trial) -> Essence {
    let bits = |map: &HashMap<String, f64>| {
        let mut v: Vec<(String, u64)> = map.iter().map(|(k, x)| (k.clone(), x.to_bits())).collect();
        v.sort();
        v
    };
    let strings = |map: &HashMap<String, String>| {
        let mut v: Vec<(String, String)> = map.iter().map(|(k, x)| (k.clone(), x.clone())).collect();
        v.sort();
        v
    };
    (
        bits(&trial.parameters),
        strings(&trial.categories),
        bits(&trial.executed_parameters),
        trial.value.map(f64::to_bits),
        strings(&trial.metadata),
    )
}

#[tokio::test]
async fn a_study_exported_from_one_server_imports_into_another_and_its_csv_adds_back() {
    let (source, _source_dir) = start_server(&[]);
    create_study(&source, "arm");
    let mut client = source.client().await;
    for i in 0..12 {
        let trial = suggest(&mut client, "arm", "w1", 1).await.remove(0);
        let outcome = if i == 5 {
            pb::report_request::Outcome::Failure(pb::Failure { reason: "fell over".into() })
        } else {
            pb::report_request::Outcome::Value(trial.parameters["kp"].ln() + f64::from(i) / 7.0)
        };
        client
            .report(pb::ReportRequest {
                study: "arm".into(),
                trial_id: trial.id,
                outcome: Some(outcome),
                executed_parameters: HashMap::from([("kp".into(), trial.parameters["kp"] * 1.01)]),
                metadata: HashMap::from([("robot".into(), format!("r{i}"))]),
            })
            .await
            .expect("report");
    }
    suggest(&mut client, "arm", "w1", 1).await; // one left PENDING
    let dir = tempfile::tempdir().expect("tempdir");
    let export = dir.path().join("arm.jsonl");
    std::fs::write(&export, robopt(&source, &["study", "export", "arm"], None)).expect("write export");
    assert_eq!(std::fs::read_to_string(&export).expect("read").lines().count(), 14, "header + 13 trials");

    let (target, _target_dir) = start_server(&[]);
    let message = robopt(&target, &["study", "import", export.to_str().expect("utf-8")], None);
    assert!(message.contains("11 completed trial(s); 2 other"), "{message}");
    let source_trials = all_trials(&mut client, "arm", &[pb::TrialState::Completed]).await;
    let mut target_client = target.client().await;
    let imported = all_trials(&mut target_client, "arm", &[]).await;
    assert_eq!(imported.iter().map(|t| t.id).collect::<Vec<_>>(), (1..=11).collect::<Vec<_>>());
    assert_eq!(
        imported.iter().map(essence).collect::<Vec<_>>(),
        source_trials.iter().map(essence).collect::<Vec<_>>()
    );
    let spec = |study: pb::Study| study.spec.expect("spec");
    let source_spec =
        spec(client.get_study(pb::GetStudyRequest { name: "arm".into() }).await.expect("get").into_inner());
    let target_spec = spec(
        target_client.get_study(pb::GetStudyRequest { name: "arm".into() }).await.expect("get").into_inner(),
    );
    assert_eq!(source_spec, target_spec, "the resolved spec moves unchanged");
    // Importing into an existing non-empty study is refused, not doubled.
    let again = Command::new(bin("robopt"))
        .args(["--server", &target.url(), "study", "import", export.to_str().expect("utf-8")])
        .output()
        .expect("run robopt");
    assert!(!again.status.success() && String::from_utf8_lossy(&again.stderr).contains("already exists"));

    // The CSV path: the source's `trials --csv`, added to a fresh study with the same spec.
    let csv = dir.path().join("arm.csv");
    std::fs::write(&csv, robopt(&source, &["trials", "--study", "arm", "--csv"], None)).expect("write csv");
    create_study(&target, "arm-csv");
    let message = robopt(&target, &["trials", "add", "--study", "arm-csv", "--csv", "-"], Some(&csv));
    assert!(message.contains("added 11 completed trial(s)") && message.contains("skipped 2"), "{message}");
    let from_csv = all_trials(&mut target_client, "arm-csv", &[]).await;
    let points = |trials: &[pb::Trial]| -> Vec<_> {
        trials
            .iter()
            .map(|t| {
                let (parameters, categories, executed, value, _) = essence(t);
                (parameters, categories, executed, value)
            })
            .collect()
    };
    assert_eq!(points(&from_csv), points(&source_trials), "CSV keeps every digit");
}
