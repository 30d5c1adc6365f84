//! Durable throughput: `clients` concurrent clients (own connection each) doing Suggest +
//! Report pairs on SOBOL studies against a real `robopt-server` process over loopback, for
//! `seconds`. Every reply waits for its write to be durable (fsync), so this measures the
//! store's group commit as much as the service.
//!
//! ```text
//! cargo build --release --workspace --bins
//! cargo run --release -p robopt-tests --example load -- [clients=64] [studies=8] [seconds=10] [server=PATH]
//! ```

use robopt_proto::v1 as pb;
use robopt_proto::v1::optimizer_client::OptimizerClient;
use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut options: HashMap<String, String> = HashMap::new();
    for arg in std::env::args().skip(1) {
        let (key, value) = arg.split_once('=').ok_or(format!("expected key=value, got {arg:?}"))?;
        options.insert(key.to_string(), value.to_string());
    }
    let get = |key: &str, default: u64| options.get(key).map_or(Ok(default), |v| v.parse::<u64>());
    let (clients, studies, seconds) = (get("clients", 64)?, get("studies", 8)?.max(1), get("seconds", 10)?);
    let exe = std::env::current_exe()?;
    let bin_dir = exe.parent().and_then(|p| p.parent()).ok_or("no target dir")?;
    let data = tempfile::tempdir()?;
    let binary =
        options.get("server").map_or_else(|| bin_dir.join("robopt-server"), std::path::PathBuf::from);
    let mut server = Command::new(binary)
        .args(["--listen", "127.0.0.1:0", "--data-dir"])
        .arg(data.path())
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()?;
    let mut line = String::new();
    BufReader::new(server.stdout.take().ok_or("no stdout")?).read_line(&mut line)?;
    let url = format!("http://{}", line.trim().strip_prefix("listening on ").ok_or("bad first line")?);
    let mut admin = OptimizerClient::connect(url.clone()).await?;
    for s in 0..studies {
        let spec = pb::StudySpec {
            name: format!("load-{s}"),
            parameters: (0..4)
                .map(|i| pb::ParameterSpec {
                    name: format!("x{i}"),
                    kind: Some(pb::parameter_spec::Kind::Double(pb::DoubleRange {
                        min: 0.0,
                        max: 1.0,
                        scale: 1,
                    })),
                })
                .collect(),
            algorithm: Some(pb::AlgorithmConfig {
                strategy: pb::Strategy::Sobol as i32,
                ..Default::default()
            }),
            ..Default::default()
        };
        admin.create_study(pb::CreateStudyRequest { spec: Some(spec) }).await?;
    }
    let deadline = Instant::now() + Duration::from_secs(seconds);
    let mut tasks = Vec::new();
    for c in 0..clients {
        let url = url.clone();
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
    let _ = server.kill();
    latencies.sort_by(f64::total_cmp);
    let pct = |p: f64| latencies[((latencies.len() - 1) as f64 * p).round() as usize];
    println!(
        "{clients} clients on {studies} SOBOL studies, {elapsed:.1} s: {} durable Suggest+Report pairs, {:.0} pairs/s; pair latency p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
        latencies.len(),
        latencies.len() as f64 / elapsed,
        pct(0.5),
        pct(0.99),
        pct(1.0)
    );
    Ok(())
}
