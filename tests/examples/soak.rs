//! Soak: `clients` concurrent worker loops (own connection each) on one BACKGROUND UBO_BOLTZ
//! rkhs study (σ = 0.02 input noise declared, the executed point reported), against a real
//! `robopt-server` process over loopback, for `seconds`. Then every trial is accounted for:
//! each acknowledged report is COMPLETED once, at most one PENDING trial per loop is left,
//! nothing FAILED or STALE, and the recommendation is finite. Prints progress every 30 s and
//! Suggest/Report latency percentiles. The CI version is the e2e test
//! `workers::sixty_four_loops_on_one_background_ubo_boltz_study_lose_nothing`.
//!
//! ```text
//! cargo build --release --workspace --bins
//! cargo run --release -p robopt-tests --example soak -- [clients=64] [seconds=600] [server=PATH]
//! ```

mod common;

use common::{percentile, start_server};
use robopt_evaluators::synthetic::Rkhs;
use robopt_proto::v1 as pb;
use robopt_proto::v1::optimizer_client::OptimizerClient;
use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

const STUDY: &str = "soak";
const SIGMA: f64 = 0.02;

/// What one loop saw.
#[derive(Default)]
struct LoopLog {
    suggest_ms: Vec<f64>,
    report_ms: Vec<f64>,
    acknowledged: Vec<u64>,
    errors: BTreeMap<String, u64>,
}

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let options = common::options()?;
    let get = |key: &str, default: u64| options.get(key).map_or(Ok(default), |v| v.parse::<u64>());
    let (clients, seconds) = (get("clients", 64)?, get("seconds", 600)?);
    let data = tempfile::tempdir()?;
    let (mut server, url) = start_server(&common::server_binary(&options)?, data.path())?;
    let mut admin = OptimizerClient::connect(url.clone()).await?;
    let spec = pb::StudySpec {
        name: STUDY.into(),
        parameters: vec![pb::ParameterSpec {
            name: "x".into(),
            kind: Some(pb::parameter_spec::Kind::Double(pb::DoubleRange { min: 0.0, max: 1.0, scale: 1 })),
        }],
        goal: pb::Goal::Maximize as i32,
        algorithm: Some(pb::AlgorithmConfig {
            strategy: pb::Strategy::UboBoltz as i32,
            input_noise: vec![SIGMA],
            refit_mode: pb::RefitMode::Background as i32,
            ..Default::default()
        }),
        ..Default::default()
    };
    admin.create_study(pb::CreateStudyRequest { spec: Some(spec) }).await?;

    let start = Instant::now();
    let deadline = start + Duration::from_secs(seconds);
    let reports = Arc::new(AtomicU64::new(0));
    let mut tasks = Vec::new();
    for c in 0..clients {
        let (url, reports) = (url.clone(), Arc::clone(&reports));
        tasks.push(tokio::spawn(async move {
            let mut log = LoopLog::default();
            let mut client = match OptimizerClient::connect(url).await {
                Ok(client) => client,
                Err(err) => {
                    *log.errors.entry(format!("connect: {err}")).or_default() += 1;
                    return log;
                }
            };
            // A cheap deterministic noise stream per loop (the executed point).
            let mut noise_state = 0x9E37_79B9_7F4A_7C15u64 ^ c;
            while Instant::now() < deadline {
                let begin = Instant::now();
                let request =
                    pb::SuggestRequest { study: STUDY.into(), worker_id: format!("soak/{c}"), count: 1 };
                let trial = match client.suggest(request).await {
                    Ok(reply) => reply.into_inner().trials.remove(0),
                    Err(status) => {
                        *log.errors.entry(format!("Suggest {:?}", status.code())).or_default() += 1;
                        continue;
                    }
                };
                log.suggest_ms.push(begin.elapsed().as_secs_f64() * 1e3);
                let x = trial.parameters.get("x").copied().unwrap_or(f64::NAN);
                noise_state = noise_state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let uniform = (noise_state >> 11) as f64 / (1u64 << 53) as f64;
                let executed = (x + SIGMA * (2.0 * uniform - 1.0) * 3f64.sqrt()).clamp(-1.0, 2.0);
                let report = pb::ReportRequest {
                    study: STUDY.into(),
                    trial_id: trial.id,
                    outcome: Some(pb::report_request::Outcome::Value(Rkhs::value(executed))),
                    executed_parameters: HashMap::from([("x".to_string(), executed)]),
                    ..Default::default()
                };
                let begin = Instant::now();
                // Report is idempotent: retry until it lands, as robopt-worker does.
                loop {
                    match client.report(report.clone()).await {
                        Ok(_) => break,
                        Err(status) => {
                            *log.errors.entry(format!("Report {:?}", status.code())).or_default() += 1;
                            tokio::time::sleep(Duration::from_millis(100)).await;
                        }
                    }
                }
                log.report_ms.push(begin.elapsed().as_secs_f64() * 1e3);
                log.acknowledged.push(trial.id);
                reports.fetch_add(1, Ordering::Relaxed);
            }
            log
        }));
    }
    let progress = {
        let reports = Arc::clone(&reports);
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(Duration::from_secs(30)).await;
                eprintln!(
                    "soak: {:.0} s of {seconds}, {} reports",
                    start.elapsed().as_secs_f64(),
                    reports.load(Ordering::Relaxed)
                );
            }
        })
    };
    let mut all = LoopLog::default();
    for task in tasks {
        let log = task.await?;
        all.suggest_ms.extend(log.suggest_ms);
        all.report_ms.extend(log.report_ms);
        all.acknowledged.extend(log.acknowledged);
        for (kind, count) in log.errors {
            *all.errors.entry(kind).or_default() += count;
        }
    }
    progress.abort();
    let elapsed = start.elapsed().as_secs_f64();

    // Accounting: every trial, by state, against what the loops were told.
    let mut trials = Vec::new();
    let mut page_token = String::new();
    loop {
        let page = admin
            .list_trials(pb::ListTrialsRequest {
                study: STUDY.into(),
                page_size: 1000,
                page_token,
                states: vec![],
            })
            .await?
            .into_inner();
        trials.extend(page.trials);
        if page.next_page_token.is_empty() {
            break;
        }
        page_token = page.next_page_token;
    }
    let mut by_state: BTreeMap<&str, u64> = BTreeMap::new();
    for trial in &trials {
        let name = pb::TrialState::try_from(trial.state).map_or("UNKNOWN", |s| s.as_str_name());
        *by_state.entry(name).or_default() += 1;
    }
    let mut completed: Vec<u64> =
        trials.iter().filter(|t| t.state == pb::TrialState::Completed as i32).map(|t| t.id).collect();
    completed.sort_unstable();
    let mut acknowledged = all.acknowledged.clone();
    acknowledged.sort_unstable();
    let pending = by_state.get("PENDING").copied().unwrap_or(0);
    let accounted = completed == acknowledged
        && pending <= clients
        && !by_state.contains_key("FAILED")
        && !by_state.contains_key("STALE");
    let recommendation =
        admin.get_recommendation(pb::GetRecommendationRequest { study: STUDY.into() }).await?.into_inner();

    all.suggest_ms.sort_by(f64::total_cmp);
    all.report_ms.sort_by(f64::total_cmp);
    let errors: u64 = all.errors.values().sum();
    println!(
        "{clients} loops, one BACKGROUND UBO_BOLTZ rkhs study, {elapsed:.0} s: {} reports ({:.1}/s), {errors} errors {:?}",
        acknowledged.len(),
        acknowledged.len() as f64 / elapsed,
        all.errors
    );
    println!(
        "Suggest p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms · Report p50 {:.1} ms, p99 {:.1} ms",
        percentile(&all.suggest_ms, 0.5),
        percentile(&all.suggest_ms, 0.99),
        all.suggest_ms.last().copied().unwrap_or(f64::NAN),
        percentile(&all.report_ms, 0.5),
        percentile(&all.report_ms, 0.99),
    );
    println!(
        "trials by state {by_state:?}; every acknowledged report COMPLETED once and nothing else: {}; recommendation x = {:?}, ĝ = {:?}",
        if accounted { "yes" } else { "NO" },
        recommendation.parameters.get("x"),
        recommendation.robust_value
    );
    server.kill()?;
    let _ = server.wait();
    if !accounted || errors > 0 {
        return Err("the soak lost or refused work (see above)".into());
    }
    Ok(())
}
