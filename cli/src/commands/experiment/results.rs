//! What an experiment writes and reads back: its settings, and one JSON file per finished
//! run. A run's file appears only when the run is complete (written to a temporary name and
//! renamed), so an interrupted experiment resumes by skipping the runs whose file exists and
//! redoing the one that was cut off.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::plan::Method;
use crate::failure::usage;

/// Everything that fixes an experiment's numbers. A resumed experiment must match it;
/// methods and repetitions may be added (they only add runs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    /// Evaluator name (`socket` for a socket evaluator).
    pub problem: String,
    /// Its goal, `minimize` or `maximize` (how to read g).
    pub goal: String,
    /// Parameter names, in the evaluator's order (the order of `parameters` in checkpoints).
    pub parameters: Vec<String>,
    /// Input noise σ in unit-cube units, on the executed parameters and in the model.
    pub sigma: f64,
    /// Initial Sobol trials; `None` = the server's default.
    pub initial: Option<u32>,
    /// Evaluations after the initial design.
    pub budget: u64,
    /// Perturbations in the integrated outcome.
    pub mc: usize,
    /// Score the recommendation after every this many evaluations.
    pub metric_every: u64,
    /// Experiment seed.
    pub seed: u64,
    /// Proto3-JSON fields of `AlgorithmConfig` laid over every method's (`--algorithm`), for
    /// ablations; absent in the paper's protocol.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub algorithm: Option<serde_json::Value>,
}

impl Settings {
    /// Lists every setting that differs from `other`, for the "cannot resume" message.
    pub fn differences(&self, other: &Settings) -> Vec<String> {
        let mut differences = Vec::new();
        let mut compare = |name: &str, ours: String, theirs: String| {
            if ours != theirs {
                differences.push(format!("{name}: {theirs} there, {ours} now"));
            }
        };
        compare("problem", self.problem.clone(), other.problem.clone());
        compare("goal", self.goal.clone(), other.goal.clone());
        compare("parameters", self.parameters.join(","), other.parameters.join(","));
        compare("sigma", self.sigma.to_string(), other.sigma.to_string());
        compare("initial", format!("{:?}", self.initial), format!("{:?}", other.initial));
        compare("budget", self.budget.to_string(), other.budget.to_string());
        compare("mc", self.mc.to_string(), other.mc.to_string());
        compare("metric-every", self.metric_every.to_string(), other.metric_every.to_string());
        compare("seed", self.seed.to_string(), other.seed.to_string());
        let show = |v: &Option<serde_json::Value>| v.as_ref().map_or("none".to_string(), ToString::to_string);
        compare("algorithm", show(&self.algorithm), show(&other.algorithm));
        differences
    }
}

/// The recommendation at one checkpoint and its score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Evaluations after the initial design that the checkpoint stands for.
    pub evaluations: u64,
    /// COMPLETED trials the study had when the recommendation was asked for: the initial
    /// design plus `evaluations` with one worker; with several it can be a little more,
    /// because the other workers keep reporting while the recommendation is computed.
    pub completed: u64,
    /// The recommended trial.
    pub trial_id: u64,
    /// Its parameters in the evaluator's order and units.
    pub parameters: Vec<f64>,
    /// How the server chose it (`unscented_incumbent`, `best_observed`).
    pub method: String,
    /// The model's estimate ĝ, if it gave one.
    pub robust_value: Option<f64>,
    /// The model's standard deviation s_g of that estimate (absent in older runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robust_std_dev: Option<f64>,
    /// The value observed at the trial.
    pub observed_value: f64,
    /// The integrated outcome g(x) = mean of f(x + ε_j) over the repetition's perturbations.
    pub g: f64,
    /// Standard deviation of f(x + ε_j) over those perturbations.
    pub g_std_dev: f64,
}

/// One method's repetition: the raw record of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    /// The method, as in `--methods`.
    pub method: String,
    /// Repetition, 1-based.
    pub rep: u32,
    /// The study the run used.
    pub study: String,
    /// The study's seed.
    pub study_seed: u64,
    /// Seconds from creating the study to the last report, recommendations included but not
    /// the scoring of them (which runs after, so it does not slow the workers down).
    pub wall_seconds: f64,
    /// Seconds spent computing g for the checkpoints.
    pub metric_seconds: f64,
    /// The checkpoints, in order.
    pub checkpoints: Vec<Checkpoint>,
    /// Every reported value in trial-id order (the objective's units), for other analyses.
    pub values: Vec<f64>,
    /// Which build ran it: version and git commit (`-dirty` if built with uncommitted
    /// changes); empty in records written before this was kept.
    #[serde(default)]
    pub build: String,
}

/// The build stamp of this binary, for [`RunRecord::build`].
pub fn build_stamp() -> String {
    format!("robopt {} ({})", env!("CARGO_PKG_VERSION"), env!("ROBOPT_BUILD_COMMIT"))
}

/// The output directory's layout.
#[derive(Debug, Clone)]
pub struct OutputDir {
    root: PathBuf,
}

impl OutputDir {
    /// Creates `root` (and `runs/`) if needed, and removes the temporary files of writes
    /// that a killed process left behind.
    pub fn create(root: &Path) -> anyhow::Result<OutputDir> {
        std::fs::create_dir_all(root.join("runs"))
            .map_err(|error| usage(format!("cannot create output directory {}: {error}", root.display())))?;
        for dir in [root.to_path_buf(), root.join("runs")] {
            remove_stale_temporaries(&dir)?;
        }
        Ok(OutputDir { root: root.to_path_buf() })
    }

    /// Removes the settings and every run record (only the files this module writes), so
    /// the directory can hold a new experiment.
    pub fn clear(&self) -> anyhow::Result<()> {
        let runs = self.root.join("runs");
        for entry in std::fs::read_dir(&runs).with_context(|| format!("listing {}", runs.display()))? {
            let path = entry?.path();
            if path.extension().is_some_and(|extension| extension == "json") {
                std::fs::remove_file(&path).with_context(|| format!("removing {}", path.display()))?;
            }
        }
        match std::fs::remove_file(self.settings_path()) {
            Err(error) if error.kind() != std::io::ErrorKind::NotFound => {
                Err(anyhow::Error::new(error).context(format!("removing {}", self.settings_path().display())))
            }
            _ => Ok(()),
        }
    }

    /// The directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    fn settings_path(&self) -> PathBuf {
        self.root.join("experiment.json")
    }

    /// The raw JSON of one run.
    pub fn run_path(&self, method: &Method, rep: u32) -> PathBuf {
        self.root.join("runs").join(format!("{method}-rep{rep:03}.json"))
    }

    /// The methods with at least one run record on disk, in `Method` order: a later
    /// `--methods` list that names only some of them must not drop the others from the
    /// reports (the settings check makes every record there comparable).
    pub fn methods_on_disk(&self) -> anyhow::Result<Vec<Method>> {
        let runs = self.root.join("runs");
        let mut methods = std::collections::BTreeSet::new();
        for entry in std::fs::read_dir(&runs).with_context(|| format!("listing {}", runs.display()))? {
            let name = entry?.file_name();
            let Some(stem) = name.to_str().and_then(|n| n.strip_suffix(".json")) else { continue };
            let Some((method, rep)) = stem.rsplit_once("-rep") else { continue };
            if rep.is_empty() || !rep.chars().all(|c| c.is_ascii_digit()) {
                continue;
            }
            if let Ok(method) = method.parse::<Method>() {
                methods.insert(method);
            }
        }
        Ok(methods.into_iter().collect())
    }

    /// Records `settings`, or checks them against those already there (resume).
    pub fn adopt_settings(&self, settings: &Settings) -> anyhow::Result<()> {
        let path = self.settings_path();
        match std::fs::read_to_string(&path) {
            Ok(text) => {
                let existing: Settings = serde_json::from_str(&text)
                    .with_context(|| format!("{} is not an experiment settings file", path.display()))?;
                let differences = settings.differences(&existing);
                if !differences.is_empty() {
                    return Err(usage(format!(
                        "{} holds an experiment with other settings ({}); give the same flags to resume it, or another --out",
                        self.root.display(),
                        differences.join("; ")
                    )));
                }
                Ok(())
            }
            Err(error) if error.kind() == std::io::ErrorKind::NotFound => {
                write_atomically(&path, &serde_json::to_vec_pretty(settings)?)
            }
            Err(error) => Err(anyhow::Error::new(error).context(format!("reading {}", path.display()))),
        }
    }

    /// The finished run of `method` and `rep`, if there is one.
    pub fn load_run(&self, method: &Method, rep: u32) -> anyhow::Result<Option<RunRecord>> {
        let path = self.run_path(method, rep);
        match std::fs::read_to_string(&path) {
            Ok(text) => Ok(Some(
                serde_json::from_str(&text)
                    .with_context(|| format!("{} is not a run record", path.display()))?,
            )),
            Err(error) if error.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(error) => Err(anyhow::Error::new(error).context(format!("reading {}", path.display()))),
        }
    }

    /// Saves a finished run (compact JSON: a full protocol is 80 runs per problem, and the
    /// results are committed).
    pub fn save_run(&self, method: &Method, record: &RunRecord) -> anyhow::Result<()> {
        write_atomically(&self.run_path(method, record.rep), &serde_json::to_vec(record)?)
    }

    /// Writes a report file (CSV, markdown, PNG) under the root.
    pub fn write(&self, name: &str, contents: &[u8]) -> anyhow::Result<PathBuf> {
        let path = self.root.join(name);
        write_atomically(&path, contents)?;
        Ok(path)
    }
}

/// Names of temporary files start with this and end in [`TEMPORARY_SUFFIX`].
const TEMPORARY_PREFIX: &str = ".robopt-";
/// See [`TEMPORARY_PREFIX`].
const TEMPORARY_SUFFIX: &str = ".tmp";
/// A temporary file older than this belongs to a dead process: a write takes milliseconds.
/// (Younger ones may be another process's write in progress, when processes share a directory.)
const STALE_AFTER: std::time::Duration = std::time::Duration::from_secs(600);

/// Removes the temporary files in `dir` older than [`STALE_AFTER`].
fn remove_stale_temporaries(dir: &Path) -> anyhow::Result<()> {
    for entry in std::fs::read_dir(dir).with_context(|| format!("listing {}", dir.display()))? {
        let entry = entry?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with(TEMPORARY_PREFIX) && name.ends_with(TEMPORARY_SUFFIX)) {
            continue;
        }
        let age = entry.metadata().and_then(|meta| meta.modified()).ok().and_then(|time| time.elapsed().ok());
        if age.is_some_and(|age| age > STALE_AFTER) {
            let path = entry.path();
            match std::fs::remove_file(&path) {
                Err(error) if error.kind() != std::io::ErrorKind::NotFound => {
                    return Err(anyhow::Error::new(error).context(format!("removing {}", path.display())));
                }
                _ => {}
            }
        }
    }
    Ok(())
}

/// Writes `contents` to a temporary file beside `path`, syncs it and renames it over `path`, so
/// readers (and a resumed experiment) see the old file or the whole new one, never a part.
fn write_atomically(path: &Path, contents: &[u8]) -> anyhow::Result<()> {
    use std::io::Write;
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut file = tempfile::Builder::new()
        .prefix(TEMPORARY_PREFIX)
        .suffix(TEMPORARY_SUFFIX)
        .tempfile_in(dir)
        .with_context(|| format!("writing {}", path.display()))?;
    file.write_all(contents).with_context(|| format!("writing {}", path.display()))?;
    // Temporary files are private (0600); results are ordinary files for everyone to read.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        file.as_file()
            .set_permissions(std::fs::Permissions::from_mode(0o644))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    file.as_file().sync_all().with_context(|| format!("writing {}", path.display()))?;
    file.persist(path)
        .map_err(|error| anyhow::Error::new(error.error).context(format!("writing {}", path.display())))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> Settings {
        Settings {
            problem: "rkhs".into(),
            goal: "maximize".into(),
            parameters: vec!["x".into()],
            sigma: 0.02,
            initial: Some(5),
            budget: 10,
            mc: 100,
            metric_every: 1,
            seed: 1,
            algorithm: None,
        }
    }

    #[test]
    fn settings_are_recorded_once_and_a_mismatch_names_each_difference() {
        let dir = tempfile::tempdir().unwrap();
        let out = OutputDir::create(dir.path()).unwrap();
        out.adopt_settings(&settings()).unwrap();
        out.adopt_settings(&settings()).unwrap();
        let other = Settings { budget: 20, seed: 2, ..settings() };
        let error = out.adopt_settings(&other).unwrap_err().to_string();
        assert!(
            error.contains("budget: 10 there, 20 now") && error.contains("seed: 1 there, 2 now"),
            "{error}"
        );
    }

    #[test]
    fn runs_round_trip_and_missing_runs_are_none() {
        let dir = tempfile::tempdir().unwrap();
        let out = OutputDir::create(dir.path()).unwrap();
        let method: Method = "ubo-boltz-x4".parse().unwrap();
        assert_eq!(out.load_run(&method, 1).unwrap(), None);
        let record = RunRecord {
            method: method.to_string(),
            rep: 1,
            study: "s".into(),
            study_seed: 7,
            wall_seconds: 1.5,
            metric_seconds: 0.1,
            checkpoints: vec![Checkpoint {
                evaluations: 0,
                completed: 5,
                trial_id: 3,
                parameters: vec![0.25],
                method: "unscented_incumbent".into(),
                robust_value: None,
                robust_std_dev: None,
                observed_value: 1.0,
                g: 0.9,
                g_std_dev: 0.1,
            }],
            values: vec![1.0, 2.0],
            build: build_stamp(),
        };
        out.save_run(&method, &record).unwrap();
        assert_eq!(out.load_run(&method, 1).unwrap(), Some(record));
        assert!(out.run_path(&method, 1).ends_with("runs/ubo-boltz-x4-rep001.json"));
    }

    #[test]
    fn methods_on_disk_are_read_from_the_run_records_names_only() {
        let dir = tempfile::tempdir().unwrap();
        let out = OutputDir::create(dir.path()).unwrap();
        assert!(out.methods_on_disk().unwrap().is_empty());
        for name in [
            "robust-rep002.json",
            "bo-rep001.json",
            "ubo-boltz-x4-rep010.json",
            "robust-rep001.json",
            "notes.json",
            "bo-repx.json",
            "sideways-rep001.json",
            "bo-rep003.txt",
        ] {
            std::fs::write(dir.path().join("runs").join(name), b"{}").unwrap();
        }
        let mut expected: Vec<Method> =
            ["robust", "bo", "ubo-boltz-x4"].iter().map(|m| m.parse().unwrap()).collect();
        expected.sort();
        assert_eq!(out.methods_on_disk().unwrap(), expected);
    }

    #[test]
    fn only_stale_temporary_files_are_removed_on_opening() {
        let dir = tempfile::tempdir().unwrap();
        let runs = dir.path().join("runs");
        std::fs::create_dir_all(&runs).unwrap();
        let old = std::time::SystemTime::now() - STALE_AFTER - std::time::Duration::from_secs(60);
        let touch = |name: &str, modified: Option<std::time::SystemTime>| {
            let path = runs.join(name);
            let file = std::fs::File::create(&path).unwrap();
            if let Some(time) = modified {
                file.set_modified(time).unwrap();
            }
            path
        };
        let stale = touch(".robopt-abc123.tmp", Some(old));
        let in_progress = touch(".robopt-def456.tmp", None);
        let old_record = touch("bo-rep001.json", Some(old));
        OutputDir::create(dir.path()).unwrap();
        assert!(!stale.exists(), "a dead process's temporary file was kept");
        assert!(in_progress.exists(), "another process's write in progress was removed");
        assert!(old_record.exists(), "a run record was removed");
    }
}
