//! Measures the Suggest + Report round trip of a SOBOL study over loopback against a real
//! `robopt-server` process (the number the service issue asks for).
//!
//! `cargo build --release --workspace --bins && cargo run --release -p robopt-tests --example latency [N]`

mod common;

use common::{percentile, start_server, unit_cube};
use robopt_proto::v1 as pb;
use robopt_proto::v1::optimizer_client::OptimizerClient;
use std::time::Instant;

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let n: usize = std::env::args().nth(1).map(|s| s.parse()).transpose()?.unwrap_or(1000);
    let data = tempfile::tempdir()?;
    let (mut server, url) =
        start_server(&common::server_binary(&std::collections::HashMap::new())?, data.path())?;
    let mut client = OptimizerClient::connect(url).await?;
    let spec = pb::StudySpec {
        name: "latency".into(),
        parameters: unit_cube(4),
        algorithm: Some(pb::AlgorithmConfig { strategy: pb::Strategy::Sobol as i32, ..Default::default() }),
        ..Default::default()
    };
    client.create_study(pb::CreateStudyRequest { spec: Some(spec) }).await?;
    let mut round_trips = Vec::with_capacity(n);
    for _ in 0..n {
        let start = Instant::now();
        let trial = client
            .suggest(pb::SuggestRequest { study: "latency".into(), worker_id: "bench".into(), count: 1 })
            .await?
            .into_inner()
            .trials
            .remove(0);
        let value: f64 = trial.parameters.values().sum();
        client
            .report(pb::ReportRequest {
                study: "latency".into(),
                trial_id: trial.id,
                outcome: Some(pb::report_request::Outcome::Value(value)),
                ..Default::default()
            })
            .await?;
        round_trips.push(start.elapsed().as_secs_f64() * 1e3);
    }
    let _ = server.kill();
    round_trips.sort_by(f64::total_cmp);
    let pct = |p: f64| percentile(&round_trips, p);
    println!(
        "Suggest+Report round trip, SOBOL 4-D, loopback, {n} sequential trials: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        pct(0.5),
        pct(0.99),
        pct(1.0)
    );
    Ok(())
}
