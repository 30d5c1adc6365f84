//! Many workers at once on one study: no lost, duplicated or misnumbered trials.

use crate::support::*;
use robopt_proto::v1 as pb;
use std::collections::HashSet;

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn thirty_two_clients_times_twenty_trials_give_exactly_640_completed_trials() {
    let (server, _dir) = start_server(&[]);
    let mut client = server.client().await;
    create(&mut client, sobol_spec("crowd")).await;
    let url = server.url();
    let mut tasks = Vec::new();
    for worker in 0..32 {
        let url = url.clone();
        tasks.push(tokio::spawn(async move {
            let mut client = connect(&url).await;
            let mut reported = Vec::new();
            for _ in 0..20 {
                let trial = suggest(&mut client, "crowd", &format!("w{worker}"), 1).await.remove(0);
                let value = bowl(&trial);
                report(&mut client, "crowd", trial.id, value).await.expect("report");
                reported.push((trial.id, value));
            }
            reported
        }));
    }
    let mut reported = Vec::new();
    for task in tasks {
        reported.extend(task.await.expect("worker task"));
    }
    assert_eq!(reported.len(), 640);
    let ids: HashSet<u64> = reported.iter().map(|r| r.0).collect();
    assert_eq!(ids.len(), 640, "every report went to a distinct trial");
    let completed = all_trials(&mut client, "crowd", &[pb::TrialState::Completed]).await;
    assert_eq!(completed.len(), 640);
    let stored_ids: Vec<u64> = completed.iter().map(|t| t.id).collect();
    assert_eq!(stored_ids, (1..=640).collect::<Vec<u64>>(), "ids are dense, nothing lost");
    reported.sort_by_key(|r| r.0);
    for (trial, (id, value)) in completed.iter().zip(&reported) {
        assert_eq!((trial.id, trial.value), (*id, Some(*value)));
    }
    // Sobol points are handed out in sequence, so no two trials share parameters.
    let distinct: HashSet<Vec<u64>> = completed
        .iter()
        .map(|t| {
            let mut v: Vec<(String, f64)> = t.parameters.clone().into_iter().collect();
            v.sort_by(|a, b| a.0.cmp(&b.0));
            v.iter().map(|p| p.1.to_bits()).collect()
        })
        .collect();
    assert_eq!(distinct.len(), 640);
}
