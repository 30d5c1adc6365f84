//! Model fits under many studies, on one server or on replicas of one PostgreSQL database:
//! `studies` UBO_BOLTZ studies (4-D, the robust preset, BACKGROUND refits), each started from
//! `trials` completed trials, with `clients` Suggest + Report loops per study for `seconds`.
//! Every Report makes the study's model old, so each server refits continually; this counts
//! the fits the servers finish (their `robopt_fits_total`) and the CPU seconds the server
//! processes use, all work included, per fit. A study's clients all talk to one replica
//! (study `s` on replica `s mod N`): a replica fits only the studies it serves.
//!
//! On one machine replicas share its cores, so fits/s cannot grow with them; CPU seconds per
//! fit is what each added machine would bring.
//!
//! ```text
//! cargo build --release --workspace --bins
//! cargo run --release -p robopt-tests --example fits -- [studies=8] [trials=60] [clients=2] \
//!     [seconds=30] [database=postgres://…] [replicas=1] [server=PATH]
//! ```

mod common;

use common::{cpu_seconds, halton, metric_total, objective, parameters, scrape, unit_cube};
use robopt_proto::v1 as pb;
use robopt_proto::v1::optimizer_client::OptimizerClient;
use std::time::{Duration, Instant};

const DIM: usize = 4;

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let options = common::options()?;
    let get = |key: &str, default: u64| options.get(key).map_or(Ok(default), |v| v.parse::<u64>());
    let (studies, trials, clients, seconds) =
        (get("studies", 8)?.max(1), get("trials", 60)?, get("clients", 2)?.max(1), get("seconds", 30)?);
    let data = tempfile::tempdir()?;
    let mut servers =
        common::start_replicas(&options, data.path(), &["--metrics-listen", "127.0.0.1:0"]).await?;
    let replicas = servers.len();
    let urls: Vec<String> = servers.iter().map(|(_, url, _)| url.clone()).collect();
    let mut admin = OptimizerClient::connect(urls[0].clone()).await?;
    for s in 0..studies {
        let name = format!("fits-{s}");
        let spec = pb::StudySpec {
            name: name.clone(),
            parameters: unit_cube(DIM),
            algorithm: Some(pb::AlgorithmConfig {
                strategy: pb::Strategy::UboBoltz as i32,
                ..Default::default()
            }),
            ..Default::default()
        };
        admin.create_study(pb::CreateStudyRequest { spec: Some(spec) }).await?;
        let initial = (0..trials)
            .map(|i| {
                let x = halton(i + s * 1000, DIM);
                pb::CompletedTrial { value: objective(&x), parameters: parameters(&x), ..Default::default() }
            })
            .collect();
        admin.add_trials(pb::AddTrialsRequest { study: name, trials: initial }).await?;
    }
    // Totals before the clients start (the first Suggests' fits count: they are fits).
    let totals = |servers: &[common::Server]| -> Result<(f64, f64), Box<dyn std::error::Error>> {
        let mut fits = 0.0;
        let mut cpu = 0.0;
        for (child, _, metrics) in servers {
            fits +=
                metric_total(&scrape(metrics.as_deref().ok_or("no metrics address")?)?, "robopt_fits_total");
            cpu += cpu_seconds(child.id())?;
        }
        Ok((fits, cpu))
    };
    let (fits_before, cpu_before) = totals(&servers)?;
    let deadline = Instant::now() + Duration::from_secs(seconds);
    let mut tasks = Vec::new();
    for s in 0..studies {
        for c in 0..clients {
            let url = urls[s as usize % replicas].clone();
            tasks.push(tokio::spawn(async move {
                let mut client = OptimizerClient::connect(url).await?;
                let study = format!("fits-{s}");
                let mut pairs = 0u64;
                while Instant::now() < deadline {
                    let request =
                        pb::SuggestRequest { study: study.clone(), worker_id: format!("fits/{c}"), count: 1 };
                    let trial = client.suggest(request).await?.into_inner().trials.remove(0);
                    let x: Vec<f64> = (0..DIM).map(|i| trial.parameters[&format!("x{i}")]).collect();
                    let outcome = Some(pb::report_request::Outcome::Value(objective(&x)));
                    client
                        .report(pb::ReportRequest {
                            study: study.clone(),
                            trial_id: trial.id,
                            outcome,
                            ..Default::default()
                        })
                        .await?;
                    pairs += 1;
                }
                Ok::<_, Box<dyn std::error::Error + Send + Sync>>(pairs)
            }));
        }
    }
    let started = Instant::now();
    let mut pairs = 0;
    for task in tasks {
        pairs += task.await?.map_err(|e| e.to_string())?;
    }
    let elapsed = started.elapsed().as_secs_f64();
    let (fits_after, cpu_after) = totals(&servers)?;
    for (child, _, _) in &mut servers {
        let _ = child.kill();
    }
    let fits = fits_after - fits_before;
    let cpu = cpu_after - cpu_before;
    println!(
        "{studies} UBO_BOLTZ studies from n = {trials}, {clients} client(s) each, {} on {replicas} server(s), {elapsed:.1} s: \
         {pairs} Suggest+Report pairs ({:.1}/s), {fits} fits ({:.2} fits/s), {cpu:.1} server CPU s ({:.3} CPU s per fit)",
        if options.contains_key("database") { "PostgreSQL" } else { "sled" },
        pairs as f64 / elapsed,
        fits / elapsed,
        cpu / fits.max(1.0),
    );
    Ok(())
}
