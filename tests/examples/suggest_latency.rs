//! Suggest latency of a model-based study through gRPC, right after a Report: the number
//! the service issue's targets are about. A real `robopt-server` process on loopback; a 4-D
//! UBO_BOLTZ study (paper preset with the importance-resampling sampler, i.e. the paper's
//! density) seeded with n completed trials by AddTrials; then `rounds` times: Report the
//! last trial, time the next Suggest.
//!
//! ```text
//! cargo build --release --workspace --bins
//! cargo run --release -p robopt-tests --example suggest_latency -- [n=100,200] [rounds=20] \
//!     [mode=background|synchronous|both] [server=PATH-to-robopt-server] [preset=paper|robust] \
//!     [dim=4]
//! ```
//! `server=` runs another build side by side (e.g. an older commit's binary; its mode option
//! is ignored if it predates it). `restart=1` then stops the server (SIGTERM), starts it again
//! on the same data and times each study's first Suggest after one more Report: the fit a
//! restart costs (cold before fits kept their warm start in the store); then, once that
//! Report's fit is in the store, stops and starts it again and times a new worker's first
//! Suggest with no report between (a stored fit of the current data to rebuild).

mod common;

use common::{halton, objective, parameters, percentile, start_server, unit_cube};
use robopt_proto::v1 as pb;
use robopt_proto::v1::optimizer_client::OptimizerClient;
use std::time::Instant;

/// A smooth multimodal 4-D objective (minimized).
#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let options = common::options()?;
    let sizes: Vec<u64> = options
        .get("n")
        .map_or("100,200", String::as_str)
        .split(',')
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    let rounds: usize = options.get("rounds").map_or(Ok(20), |v| v.parse())?;
    let modes: Vec<&str> = match options.get("mode").map_or("both", String::as_str) {
        "both" => vec!["background", "synchronous"],
        "background" => vec!["background"],
        "synchronous" => vec!["synchronous"],
        other => return Err(format!("mode must be background, synchronous or both, got {other:?}").into()),
    };
    let preset = match options.get("preset").map_or("paper", String::as_str) {
        "paper" => pb::Preset::Paper,
        "robust" => pb::Preset::Robust,
        other => return Err(format!("preset must be paper or robust, got {other:?}").into()),
    };
    let restart = options.get("restart").is_some_and(|v| v == "1");
    let dim: usize = options.get("dim").map_or(Ok(4), |v| v.parse())?;
    if !(1..=common::HALTON_BASES.len()).contains(&dim) {
        return Err(format!("dim must be 1 to {}, got {dim}", common::HALTON_BASES.len()).into());
    }
    let binary = common::server_binary(&options)?;
    let data = tempfile::tempdir()?;
    let (mut server, url) = start_server(&binary, data.path())?;
    let mut client = OptimizerClient::connect(url).await?;
    println!(
        "server {} · {rounds} Suggests after a Report per cell · preset {preset:?} · d = {dim}",
        binary.display()
    );
    println!("| mode | n | Suggest p50 ms | p90 | max | first Suggest ms |");
    println!("|---|---|---|---|---|---|");
    let mut left_pending = Vec::new();
    for mode in &modes {
        for &n in &sizes {
            let name = format!("latency-{mode}-{n}");
            let refit_mode =
                if *mode == "synchronous" { pb::RefitMode::Synchronous } else { pb::RefitMode::Background };
            let spec = pb::StudySpec {
                name: name.clone(),
                parameters: unit_cube(dim),
                algorithm: Some(pb::AlgorithmConfig {
                    strategy: pb::Strategy::UboBoltz as i32,
                    preset: preset as i32,
                    boltzmann_sampler: pb::BoltzmannSampler::ImportanceResampling as i32,
                    input_noise: vec![0.02; dim],
                    refit_mode: refit_mode as i32,
                    ..Default::default()
                }),
                ..Default::default()
            };
            client.create_study(pb::CreateStudyRequest { spec: Some(spec) }).await?;
            let trials = (0..n)
                .map(|i| {
                    let x = halton(i, dim);
                    pb::CompletedTrial {
                        value: objective(&x),
                        parameters: parameters(&x),
                        ..Default::default()
                    }
                })
                .collect();
            client.add_trials(pb::AddTrialsRequest { study: name.clone(), trials }).await?;
            let suggest = |client: &mut OptimizerClient<tonic::transport::Channel>| {
                let request =
                    pb::SuggestRequest { study: name.clone(), worker_id: "bench/0".into(), count: 1 };
                let mut client = client.clone();
                async move { client.suggest(request).await.map(|r| r.into_inner().trials) }
            };
            let start = Instant::now();
            let mut trial = suggest(&mut client).await?.remove(0);
            let first = start.elapsed().as_secs_f64() * 1e3;
            let mut timings = Vec::with_capacity(rounds);
            for _ in 0..rounds {
                report(&mut client, &name, &trial, dim).await?;
                let start = Instant::now();
                trial = suggest(&mut client).await?.remove(0);
                timings.push(start.elapsed().as_secs_f64() * 1e3);
            }
            timings.sort_by(f64::total_cmp);
            println!(
                "| {mode} | {n} | {:.1} | {:.1} | {:.1} | {first:.0} |",
                percentile(&timings, 0.5),
                percentile(&timings, 0.9),
                percentile(&timings, 1.0)
            );
            left_pending.push((mode, n, name, trial));
        }
    }
    if restart {
        // A graceful stop, as a deploy does: the server flushes the store on its way out.
        std::process::Command::new("kill").arg("-TERM").arg(server.id().to_string()).status()?;
        server.wait()?;
        let (restarted, url) = start_server(&binary, data.path())?;
        server = restarted;
        let mut client = OptimizerClient::connect(url).await?;
        let mut after_report = Vec::new();
        for (_, n, name, trial) in &left_pending {
            report(&mut client, name, trial, dim).await?;
            let request = pb::SuggestRequest { study: name.clone(), worker_id: "bench/0".into(), count: 1 };
            let start = Instant::now();
            client.suggest(request).await?;
            after_report.push(start.elapsed().as_secs_f64() * 1e3);
            // The fit of this data, and its warm start, are in the store once its history
            // entry is (the entry is written last).
            let completed = n + rounds as u64 + 1;
            while last_snapshot(&mut client, name).await? < completed {
                tokio::time::sleep(std::time::Duration::from_millis(50)).await;
            }
        }
        // A second stop, right after each study's fit of its current data: a new worker's
        // Suggest then needs a model of data the stored fit already read.
        std::process::Command::new("kill").arg("-TERM").arg(server.id().to_string()).status()?;
        server.wait()?;
        let (restarted, url) = start_server(&binary, data.path())?;
        server = restarted;
        let mut client = OptimizerClient::connect(url).await?;
        println!();
        println!("| mode | n | first Suggest after a restart and a Report, ms | first Suggest after a restart right after a fit, ms |");
        println!("|---|---|---|---|");
        for ((mode, n, name, _), after_report) in left_pending.iter().zip(after_report) {
            let request = pb::SuggestRequest { study: name.clone(), worker_id: "bench/1".into(), count: 1 };
            let start = Instant::now();
            client.suggest(request).await?;
            println!("| {mode} | {n} | {after_report:.0} | {:.0} |", start.elapsed().as_secs_f64() * 1e3);
        }
    }
    let _ = server.kill();
    Ok(())
}

/// COMPLETED trials of the newest entry of `study`'s recommendation history (0: none yet).
async fn last_snapshot(
    client: &mut OptimizerClient<tonic::transport::Channel>,
    study: &str,
) -> Result<u64, tonic::Status> {
    let mut newest = 0;
    let mut page_token = String::new();
    loop {
        let request = pb::ListRecommendationsRequest { study: study.into(), page_size: 1000, page_token };
        let page = client.list_recommendations(request).await?.into_inner();
        newest = page.snapshots.last().map_or(newest, |s| s.completed_trials);
        if page.next_page_token.is_empty() {
            return Ok(newest);
        }
        page_token = page.next_page_token;
    }
}

/// Reports the objective at `trial`'s parameters.
async fn report(
    client: &mut OptimizerClient<tonic::transport::Channel>,
    study: &str,
    trial: &pb::Trial,
    dim: usize,
) -> Result<(), tonic::Status> {
    let x: Vec<f64> = (0..dim).map(|i| trial.parameters[&format!("x{i}")]).collect();
    let request = pb::ReportRequest {
        study: study.into(),
        trial_id: trial.id,
        outcome: Some(pb::report_request::Outcome::Value(objective(&x))),
        ..Default::default()
    };
    client.report(request).await.map(drop)
}
