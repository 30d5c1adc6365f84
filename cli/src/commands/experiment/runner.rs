//! One run of an experiment: a fresh study for a method and repetition, real workers pulling
//! its trials over gRPC with input noise on the executed parameters, the recommendation
//! asked for at every checkpoint, and each recommendation scored by its integrated outcome.
//!
//! With one worker the run is exact and reproducible: the worker stops at each checkpoint
//! (`max_trials` = initial design + checkpoint), the recommendation is taken on exactly that
//! data, and the worker resumes — a pause of one RPC, during which the next Suggest would
//! have waited for the same model fit anyway. With K workers the loops never pause (pausing
//! them would idle all but one at every checkpoint and hide the speed-up being measured):
//! the recommendation is asked for as soon as the checkpoint's count of reports arrives, so
//! it may also see the few reports that land while it is computed; `completed` records how
//! many there were when it was asked.
//!
//! Scoring (1000 evaluations of f per distinct recommendation) happens after the last report,
//! so it neither competes with the workers for the CPU nor counts in the wall time.

use std::collections::HashMap;
use std::future::pending;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{anyhow, bail, Context};
use indicatif::ProgressBar;
use robopt_client::{pb, Client};
use robopt_evaluators::integrated::{integrated_outcome, IntegratedOutcome, Perturbations};
use robopt_evaluators::worker::{self, Observer, WorkerConfig, WorkerEvent};
use robopt_evaluators::Evaluator;
use tokio::sync::watch;
use tonic::Code;

use super::plan::{checkpoints, Method, RepSeeds};
use super::results::{Checkpoint, RunRecord, Settings};
use crate::commands::study::adopt_evaluator_space;

/// What every run of an experiment shares.
pub struct Runner {
    /// Connection to the server (embedded or `--server`).
    pub client: Client,
    /// The objective.
    pub evaluator: Arc<dyn Evaluator>,
    /// The experiment's settings.
    pub settings: Settings,
    /// Short hash of the settings, in study names, so experiments sharing a server never
    /// touch each other's studies.
    pub tag: String,
}

/// Counts acknowledged reports for the progress bar and the checkpoint monitor.
struct RunObserver {
    bar: ProgressBar,
    completed: watch::Sender<u64>,
}

impl Observer for RunObserver {
    fn observe(&self, event: &WorkerEvent) {
        if let WorkerEvent::TrialCompleted { .. } = event {
            self.bar.inc(1);
            self.completed.send_modify(|count| *count += 1);
        }
    }
}

/// A recommendation taken at a checkpoint, not yet scored.
struct Taken {
    evaluations: u64,
    completed: u64,
    recommendation: pb::Recommendation,
}

impl Runner {
    /// The study name of a run.
    pub fn study_name(&self, method: &Method, rep: u32) -> String {
        format!("exp-{}-{}-r{rep}-{}", self.settings.problem, method, self.tag)
    }

    /// Runs `method` for repetition `rep`, advancing `bar` by one per report.
    pub async fn run(&self, method: &Method, rep: u32, bar: &ProgressBar) -> anyhow::Result<RunRecord> {
        let seeds = RepSeeds::new(self.settings.seed, rep);
        let name = self.study_name(method, rep);
        // A run cut off earlier left its study behind (on an external server): start over.
        match self.client.delete_study(&name).await {
            Ok(_) => {}
            Err(status) if status.code() == Code::NotFound => {}
            Err(status) => return Err(anyhow!(status).context(format!("deleting the leftover study {name}"))),
        }
        let started = Instant::now();
        let study =
            self.client.create_study(self.spec(&name, method, seeds)?).await.context("creating the study")?;
        let initial = u64::from(
            study
                .spec
                .as_ref()
                .and_then(|spec| spec.algorithm.as_ref())
                .and_then(|algorithm| algorithm.initial_trials)
                .ok_or_else(|| anyhow!("the server did not resolve the study's initial_trials"))?,
        );
        bar.set_length(initial + self.settings.budget);
        bar.set_position(0);
        let (completed, completed_watch) = watch::channel(0u64);
        let observer: Arc<dyn Observer> = Arc::new(RunObserver { bar: bar.clone(), completed });
        let config = WorkerConfig {
            concurrency: method.workers,
            input_noise: self.settings.sigma,
            seed: seeds.workers,
            worker_id_prefix: format!("experiment/{method}/r{rep}"),
            idle_wait: std::time::Duration::from_millis(50),
            ..WorkerConfig::new(&name)
        };
        let taken = if method.workers == 1 {
            self.run_stepwise(&name, initial, config, observer).await?
        } else {
            self.run_concurrently(&name, initial, config, observer, completed_watch).await?
        };
        let wall_seconds = started.elapsed().as_secs_f64();
        let values = self.values(&name).await?;

        let scoring = Instant::now();
        let checkpoints = self.score(taken, seeds).await?;
        Ok(RunRecord {
            method: method.to_string(),
            rep,
            study: name,
            study_seed: seeds.study,
            wall_seconds,
            metric_seconds: scoring.elapsed().as_secs_f64(),
            checkpoints,
            values,
            build: super::results::build_stamp(),
        })
    }

    /// The study of a run: the evaluator's box and goal, the method's strategy, the input
    /// noise, the initial design and the repetition's seed. One worker refits SYNCHRONOUSly,
    /// so a run replays bit for bit from its seed (and matches the runs recorded before
    /// background refits existed); several workers take the service's default, BACKGROUND,
    /// whose proposals depend on timing anyway.
    fn spec(&self, name: &str, method: &Method, seeds: RepSeeds) -> anyhow::Result<pb::StudySpec> {
        let mut spec = pb::StudySpec { name: name.to_string(), ..Default::default() };
        adopt_evaluator_space(&mut spec, self.evaluator.as_ref());
        spec.algorithm = Some(pb::AlgorithmConfig {
            strategy: method.strategy.proto() as i32,
            input_noise: vec![self.settings.sigma],
            initial_trials: self.settings.initial,
            seed: Some(seeds.study),
            glie_schedule: method.strategy.glie(),
            preset: method.strategy.preset() as i32,
            boltzmann_sampler: method.strategy.sampler() as i32,
            refit_mode: if method.workers == 1 {
                pb::RefitMode::Synchronous
            } else {
                pb::RefitMode::Background
            } as i32,
            ..Default::default()
        });
        if let (Some(overrides), Some(algorithm)) = (&self.settings.algorithm, spec.algorithm.as_mut()) {
            *algorithm = overlay(algorithm, overrides)?;
        }
        Ok(spec)
    }

    /// One worker, paused at every checkpoint for an exact recommendation.
    async fn run_stepwise(
        &self,
        study: &str,
        initial: u64,
        config: WorkerConfig,
        observer: Arc<dyn Observer>,
    ) -> anyhow::Result<Vec<Taken>> {
        let mut taken = Vec::new();
        for evaluations in checkpoints(self.settings.budget, self.settings.metric_every) {
            let target = initial + evaluations;
            // Each step is a new worker run, whose noise streams restart from its seed: give
            // every step its own seed so the noise does not repeat from step to step.
            let seed = config.seed.wrapping_add(target.wrapping_mul(0x9e37_79b9_7f4a_7c15));
            let step = WorkerConfig { max_trials: Some(target), seed, ..config.clone() };
            let summary = worker::run(
                self.client.clone(),
                Arc::clone(&self.evaluator),
                step,
                Arc::clone(&observer),
                pending(),
            )
            .await?;
            if let Some((slot, error)) = summary.errors.first() {
                bail!("worker loop {slot} stopped: {error}");
            }
            let recommendation = self.recommendation(study).await?;
            taken.push(Taken { evaluations, completed: target, recommendation });
        }
        Ok(taken)
    }

    /// K workers that never pause; recommendations taken as the checkpoints' counts arrive.
    async fn run_concurrently(
        &self,
        study: &str,
        initial: u64,
        config: WorkerConfig,
        observer: Arc<dyn Observer>,
        mut completed: watch::Receiver<u64>,
    ) -> anyhow::Result<Vec<Taken>> {
        let config = WorkerConfig { max_trials: Some(initial + self.settings.budget), ..config };
        let workers = tokio::spawn(worker::run(
            self.client.clone(),
            Arc::clone(&self.evaluator),
            config,
            observer,
            pending(),
        ));
        let mut remaining =
            checkpoints(self.settings.budget, self.settings.metric_every).into_iter().peekable();
        let mut taken = Vec::new();
        loop {
            let count = *completed.borrow_and_update();
            while let Some(&evaluations) = remaining.peek() {
                if count < initial + evaluations {
                    break;
                }
                let recommendation = self.recommendation(study).await?;
                taken.push(Taken { evaluations, completed: *completed.borrow(), recommendation });
                remaining.next();
            }
            // The sender goes when the last loop (which holds the observer) ends.
            if remaining.peek().is_none() || completed.changed().await.is_err() {
                break;
            }
        }
        let summary = workers.await.context("the worker task panicked")??;
        if let Some((slot, error)) = summary.errors.first() {
            bail!("worker loop {slot} stopped: {error}");
        }
        if let Some(evaluations) = remaining.next() {
            bail!(
                "the workers stopped after {} reports, before checkpoint {evaluations} (+{initial} initial)",
                *completed.borrow()
            );
        }
        Ok(taken)
    }

    async fn recommendation(&self, study: &str) -> anyhow::Result<pb::Recommendation> {
        self.client.get_recommendation(study).await.with_context(|| format!("GetRecommendation of {study}"))
    }

    /// Every reported value, in trial-id order.
    async fn values(&self, study: &str) -> anyhow::Result<Vec<f64>> {
        let mut trials = self.client.list_trials(study, &[pb::TrialState::Completed]).await?;
        trials.sort_by_key(|trial| trial.id);
        Ok(trials.iter().filter_map(|trial| trial.value).collect())
    }

    /// Scores each recommendation by g over the repetition's perturbations (identical
    /// recommendations are scored once: the incumbent often stays put for many checkpoints).
    async fn score(&self, taken: Vec<Taken>, seeds: RepSeeds) -> anyhow::Result<Vec<Checkpoint>> {
        let evaluator = Arc::clone(&self.evaluator);
        let (sigma, mc) = (self.settings.sigma, self.settings.mc);
        tokio::task::spawn_blocking(move || {
            let perturbations = Perturbations::draw(evaluator.dimension(), sigma, mc, seeds.metric)?;
            let mut scored: HashMap<Vec<u64>, IntegratedOutcome> = HashMap::new();
            taken
                .into_iter()
                .map(|Taken { evaluations, completed, recommendation }| {
                    let parameters =
                        evaluator
                            .parameters()
                            .iter()
                            .map(|p| {
                                recommendation.parameters.get(&p.name).copied().ok_or_else(|| {
                                    anyhow!("the recommendation has no parameter {:?}", p.name)
                                })
                            })
                            .collect::<anyhow::Result<Vec<f64>>>()?;
                    let key: Vec<u64> = parameters.iter().map(|v| v.to_bits()).collect();
                    let outcome = match scored.get(&key) {
                        Some(outcome) => *outcome,
                        None => {
                            let outcome =
                                integrated_outcome(evaluator.as_ref(), &parameters, &perturbations)?;
                            scored.insert(key, outcome);
                            outcome
                        }
                    };
                    Ok(Checkpoint {
                        evaluations,
                        completed,
                        trial_id: recommendation.trial_id,
                        parameters,
                        method: recommendation.method,
                        robust_value: recommendation.robust_value,
                        robust_std_dev: recommendation.robust_std_dev,
                        observed_value: recommendation.observed_value,
                        g: outcome.mean,
                        g_std_dev: outcome.std_dev,
                    })
                })
                .collect()
        })
        .await
        .context("the scoring task panicked")?
    }
}

/// `base` with the fields of the JSON object `overrides` replacing its own (proto3 JSON).
fn overlay(base: &pb::AlgorithmConfig, overrides: &serde_json::Value) -> anyhow::Result<pb::AlgorithmConfig> {
    let mut value = robopt_client::json::to_value(base).context("encoding the algorithm")?;
    if let (Some(target), Some(fields)) = (value.as_object_mut(), overrides.as_object()) {
        for (key, field) in fields {
            target.insert(key.clone(), field.clone());
        }
    }
    robopt_client::json::from_value(value).context("--algorithm")
}
