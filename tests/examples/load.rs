//! Durable throughput: `clients` concurrent clients (own connection each) doing Suggest +
//! Report pairs on SOBOL studies against a real `robopt-server` process over loopback, for
//! `seconds`. Every reply waits for its write to be durable (fsync), so this measures the
//! store's group commit as much as the service.
//!
//! With `database=URL` the servers keep their studies in that PostgreSQL database (emptied
//! of robopt's tables first: give it a scratch database), and `replicas=N` starts N servers
//! on it, client `c` talking to replica `c mod N`.
//!
//! ```text
//! cargo build --release --workspace --bins
//! cargo run --release -p robopt-tests --example load -- [clients=64] [studies=8] [seconds=10] \
//!     [database=postgres://…] [replicas=1] [server=PATH] [metrics=1]
//! ```

mod common;

use common::{percentile, unit_cube};
use robopt_proto::v1 as pb;
use robopt_proto::v1::optimizer_client::OptimizerClient;
use std::time::{Duration, Instant};

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let options = common::options()?;
    let get = |key: &str, default: u64| options.get(key).map_or(Ok(default), |v| v.parse::<u64>());
    let (clients, studies, seconds) = (get("clients", 64)?, get("studies", 8)?.max(1), get("seconds", 10)?);
    let data = tempfile::tempdir()?;
    // `metrics=1` serves Prometheus metrics too, to measure what the metrics layer costs.
    let metrics: &[&str] = if options.get("metrics").is_some_and(|v| v == "1") {
        &["--metrics-listen", "127.0.0.1:0"]
    } else {
        &[]
    };
    let mut servers = common::start_replicas(&options, data.path(), metrics).await?;
    let replicas = servers.len() as u64;
    let urls: Vec<String> = servers.iter().map(|(_, url, _)| url.clone()).collect();
    let mut admin = OptimizerClient::connect(urls[0].clone()).await?;
    for s in 0..studies {
        let spec = pb::StudySpec {
            name: format!("load-{s}"),
            parameters: unit_cube(4),
            algorithm: Some(pb::AlgorithmConfig {
                strategy: pb::Strategy::Sobol as i32,
                ..Default::default()
            }),
            ..Default::default()
        };
        admin.create_study(pb::CreateStudyRequest { spec: Some(spec) }).await?;
    }
    let server_cpu_before =
        servers.iter().map(|(server, _, _)| common::cpu_seconds(server.id())).sum::<Result<f64, _>>()?;
    let load_cpu_before = common::cpu_seconds(std::process::id())?;
    let deadline = Instant::now() + Duration::from_secs(seconds);
    let mut tasks = Vec::new();
    for c in 0..clients {
        let url = urls[(c % replicas) as usize].clone();
        tasks.push(tokio::spawn(async move {
            let mut client = OptimizerClient::connect(url).await?;
            let study = format!("load-{}", c % studies);
            let mut pairs = Vec::new();
            while Instant::now() < deadline {
                let start = Instant::now();
                let request =
                    pb::SuggestRequest { study: study.clone(), worker_id: format!("load/{c}"), count: 1 };
                let trial = client.suggest(request).await?.into_inner().trials.remove(0);
                let value: f64 = trial.parameters.values().sum();
                client
                    .report(pb::ReportRequest {
                        study: study.clone(),
                        trial_id: trial.id,
                        outcome: Some(pb::report_request::Outcome::Value(value)),
                        ..Default::default()
                    })
                    .await?;
                pairs.push(start.elapsed().as_secs_f64() * 1e3);
            }
            Ok::<_, Box<dyn std::error::Error + Send + Sync>>(pairs)
        }));
    }
    let started = Instant::now();
    let mut latencies = Vec::new();
    for task in tasks {
        latencies.extend(task.await?.map_err(|e| e.to_string())?);
    }
    let elapsed = started.elapsed().as_secs_f64();
    let server_cpu =
        servers.iter().map(|(server, _, _)| common::cpu_seconds(server.id())).sum::<Result<f64, _>>()?
            - server_cpu_before;
    let load_cpu = common::cpu_seconds(std::process::id())? - load_cpu_before;
    for (server, _, _) in &mut servers {
        let _ = server.kill();
    }
    latencies.sort_by(f64::total_cmp);
    let pct = |p: f64| percentile(&latencies, p);
    println!(
        "{clients} clients on {studies} SOBOL studies, {} on {replicas} server(s), {elapsed:.1} s: {} durable Suggest+Report pairs, {:.0} pairs/s; pair latency p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms; CPU per pair: servers {:.0} µs, these clients {:.0} µs",
        if options.contains_key("database") { "PostgreSQL" } else { "sled" },
        latencies.len(),
        latencies.len() as f64 / elapsed,
        pct(0.5),
        pct(0.99),
        pct(1.0),
        server_cpu / latencies.len() as f64 * 1e6,
        load_cpu / latencies.len() as f64 * 1e6
    );
    Ok(())
}
