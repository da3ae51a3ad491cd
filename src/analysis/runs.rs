//! What the analysis reads: a training run's metric files (`run.json`, `eval.jsonl`, written by the
//! trainer, docs/training.md "What a run does") and held-out evaluations of its models through the
//! runtime, either made now or taken from an earlier `compare --json` output.

use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use serde::{Deserialize, Serialize};

/// `run.json`: what started a run.
#[derive(Clone, Debug, Deserialize, Serialize)]
pub(crate) struct RunSpec {
    /// Variant name (`fuzzy`, `rate`, ...).
    pub(crate) variant: String,
    /// Training seed.
    pub(crate) seed: u64,
    /// Preset name.
    pub(crate) preset_name: String,
    /// The commit of the binary that trained it.
    pub(crate) commit: String,
}

/// One training-time evaluation (a line of `eval.jsonl`).
#[derive(Clone, Debug, Deserialize, Serialize)]
pub(crate) struct EvalRow {
    /// Environment steps when it was taken.
    pub(crate) step: u64,
    /// Mean return over the test episodes.
    pub(crate) mean_return: f64,
    /// Mean ego speed [m/s].
    pub(crate) mean_speed: f64,
    /// Fraction of test episodes that crashed.
    pub(crate) crash_rate: f64,
    /// Environment steps per second since the previous evaluation (this evaluation included).
    pub(crate) env_steps_per_s: f64,
    /// Test episodes and the first test seed.
    pub(crate) episodes: u64,
    pub(crate) first_seed: u64,
}

/// A run folder's metric files.
#[derive(Clone, Debug)]
pub(crate) struct Run {
    /// The folder's name (e.g. `fuzzy-cpu-s2`), which names the run everywhere.
    pub(crate) name: String,
    /// The folder.
    pub(crate) dir: PathBuf,
    /// `run.json`.
    pub(crate) spec: RunSpec,
    /// `eval.jsonl`, in step order.
    pub(crate) evals: Vec<EvalRow>,
}

impl Run {
    /// Reads `dir/run.json` and `dir/eval.jsonl`.
    pub(crate) fn load(dir: &Path) -> Result<Run> {
        let spec_path = dir.join("run.json");
        let spec: RunSpec = serde_json::from_slice(
            &fs::read(&spec_path).with_context(|| format!("reading {}", spec_path.display()))?,
        )
        .with_context(|| format!("parsing {}", spec_path.display()))?;
        let evals_path = dir.join("eval.jsonl");
        let text = fs::read_to_string(&evals_path)
            .with_context(|| format!("reading {}", evals_path.display()))?;
        let mut evals = Vec::new();
        for (i, line) in text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
        {
            let row: EvalRow = serde_json::from_str(line)
                .with_context(|| format!("{} line {}", evals_path.display(), i + 1))?;
            evals.push(row);
        }
        ensure!(
            evals.windows(2).all(|w| w[0].step < w[1].step),
            "{}: evaluations are not in increasing step order",
            evals_path.display()
        );
        Ok(Run {
            name: folder_name(dir)?,
            dir: dir.to_owned(),
            spec,
            evals,
        })
    }

    /// The last evaluation.
    pub(crate) fn last(&self) -> Option<&EvalRow> {
        self.evals.last()
    }

    /// The evaluation `best/` was exported at: the first one with the highest mean return (the
    /// trainer exports `best/` only when the mean return strictly improves).
    pub(crate) fn selected(&self) -> Option<&EvalRow> {
        self.evals
            .iter()
            .fold(None, |best: Option<&EvalRow>, r| match best {
                Some(b) if b.mean_return >= r.mean_return => Some(b),
                _ => Some(r),
            })
    }

    /// The row of `checkpoint`.
    pub(crate) fn row(&self, checkpoint: Checkpoint) -> Option<&EvalRow> {
        match checkpoint {
            Checkpoint::Last => self.last(),
            Checkpoint::Selected => self.selected(),
        }
    }

    /// Training wall time [s]: per evaluation interval its steps over its measured rate (the
    /// trainer restarts that clock after every evaluation and on resumption, so this is the time
    /// spent training and evaluating, without pauses between a stop and its resumption).
    pub(crate) fn wall_seconds(&self) -> f64 {
        let mut previous = 0;
        let mut total = 0.0;
        for r in &self.evals {
            if r.env_steps_per_s > 0.0 {
                total += (r.step - previous) as f64 / r.env_steps_per_s;
            }
            previous = r.step;
        }
        total
    }
}

/// The two checkpoints the analysis compares.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum Checkpoint {
    /// The network at the end of training (`last/`).
    Last,
    /// The network model selection chose (`best/`).
    Selected,
}

impl Checkpoint {
    /// Both, in table order.
    pub(crate) const ALL: [Checkpoint; 2] = [Checkpoint::Last, Checkpoint::Selected];

    /// The model folder's name inside a run folder.
    pub(crate) fn folder(self) -> &'static str {
        match self {
            Checkpoint::Last => "last",
            Checkpoint::Selected => "best",
        }
    }

    /// The checkpoint a model folder's name stands for; `None` for other names.
    pub(crate) fn of_folder(name: &str) -> Option<Checkpoint> {
        Checkpoint::ALL.into_iter().find(|c| c.folder() == name)
    }

    /// Name in text.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Checkpoint::Last => "last",
            Checkpoint::Selected => "selected",
        }
    }
}

/// The number of actions (highway-v0's `Discrete(5)`).
pub(crate) const ACTIONS: usize = spikedrive_highway::Action::ALL.len();

/// One model's greedy episodes on the held-out seeds, through the runtime. Also the `models` rows
/// of `compare --json`, which `--reuse` reads back (earlier outputs without the per-episode fields
/// are read too: those fields are then empty).
#[derive(Clone, Debug, Deserialize, Serialize)]
pub(crate) struct HeldOut {
    /// The model folder.
    pub(crate) model: PathBuf,
    /// Variant name from the model's manifest.
    pub(crate) variant: String,
    /// Mean return, crash rate and mean speed over the episodes.
    pub(crate) mean_return: f64,
    pub(crate) crash_rate: f64,
    pub(crate) mean_speed: f64,
    /// Per episode: return, mean speed, and how often each action (in `Action::ALL` order) was
    /// taken.
    #[serde(default)]
    pub(crate) returns: Vec<f64>,
    #[serde(default)]
    pub(crate) speeds: Vec<f64>,
    #[serde(default)]
    pub(crate) actions: Vec<[u64; ACTIONS]>,
}

impl HeldOut {
    /// The run folder's name and the checkpoint of this model, from its path (`RUN/best`,
    /// `RUN/last`); `None` for a model outside a run folder.
    pub(crate) fn run_checkpoint(&self) -> Option<(String, Checkpoint)> {
        let checkpoint = Checkpoint::of_folder(self.model.file_name()?.to_str()?)?;
        let run = self.model.parent()?.file_name()?.to_str()?;
        Some((run.to_owned(), checkpoint))
    }
}

/// An earlier `compare --json` output: its held-out settings and model rows.
#[derive(Debug, Deserialize)]
pub(crate) struct Reused {
    /// Episodes per model and the first held-out seed.
    pub(crate) episodes: u64,
    pub(crate) first_seed: u64,
    /// One row per evaluated model.
    pub(crate) models: Vec<HeldOut>,
}

impl Reused {
    /// Reads `path` and checks that it used the same held-out seeds.
    pub(crate) fn load(path: &Path, first_seed: u64, episodes: u64) -> Result<Reused> {
        let text = fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let reused: Reused = serde_json::from_slice(&text).with_context(|| {
            format!(
                "{}: not a `spikedrive compare --json` output",
                path.display()
            )
        })?;
        if (reused.first_seed, reused.episodes) != (first_seed, episodes) {
            bail!(
                "{} holds evaluations on seeds {}..{} ({} episodes), not the requested {}..{}; pass --seed {} --episodes {}",
                path.display(),
                reused.first_seed,
                reused.first_seed + reused.episodes - 1,
                reused.episodes,
                first_seed,
                first_seed + episodes - 1,
                reused.first_seed,
                reused.episodes
            );
        }
        Ok(reused)
    }

    /// The row of run `run`'s `checkpoint`.
    pub(crate) fn find(&self, run: &str, checkpoint: Checkpoint) -> Option<&HeldOut> {
        self.models.iter().find(|m| {
            m.run_checkpoint()
                .is_some_and(|(r, c)| r == run && c == checkpoint)
        })
    }
}

/// The last component of `dir` as text.
pub(crate) fn folder_name(dir: &Path) -> Result<String> {
    let name = match dir.file_name() {
        Some(name) => name.to_owned(),
        None => dir
            .canonicalize()
            .ok()
            .and_then(|d| d.file_name().map(ToOwned::to_owned))
            .with_context(|| format!("{} has no folder name", dir.display()))?,
    };
    Ok(name.to_string_lossy().into_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(step: u64, mean_return: f64, rate: f64) -> EvalRow {
        EvalRow {
            step,
            mean_return,
            mean_speed: 25.0,
            crash_rate: 0.5,
            env_steps_per_s: rate,
            episodes: 20,
            first_seed: 0,
        }
    }

    fn run(evals: Vec<EvalRow>) -> Run {
        Run {
            name: "r".into(),
            dir: "r".into(),
            spec: RunSpec {
                variant: "fuzzy".into(),
                seed: 0,
                preset_name: "cpu".into(),
                commit: "x".into(),
            },
            evals,
        }
    }

    #[test]
    fn selection_is_the_first_highest_return_and_wall_time_sums_the_intervals() {
        let r = run(vec![
            row(100, 3.0, 10.0),
            row(200, 5.0, 20.0),
            row(300, 5.0, 50.0),
        ]);
        assert_eq!(r.selected().unwrap().step, 200);
        assert_eq!(r.last().unwrap().step, 300);
        assert_eq!(r.wall_seconds(), 10.0 + 5.0 + 2.0);
        assert!(run(vec![]).selected().is_none());
    }

    #[test]
    fn committed_runs_read_back() {
        let r = Run::load(Path::new("docs/runs/fuzzy-cpu-s2")).unwrap();
        assert_eq!(
            (r.name.as_str(), r.spec.variant.as_str(), r.spec.seed),
            ("fuzzy-cpu-s2", "fuzzy", 2)
        );
        assert_eq!(r.evals.len(), 6);
        assert_eq!(r.selected().unwrap().step, 12500);
        // docs/training.md: the run took 39 minutes.
        assert!(
            (r.wall_seconds() / 60.0 - 38.9).abs() < 0.1,
            "{}",
            r.wall_seconds()
        );
    }

    #[test]
    fn earlier_compare_outputs_are_matched_by_run_and_checkpoint() {
        let reused = Reused::load(Path::new("docs/runs/compare.json"), 100, 50).unwrap();
        let m = reused.find("rate-cpu-s3", Checkpoint::Selected).unwrap();
        assert_eq!(m.variant, "rate");
        assert!(m.returns.is_empty());
        assert!(reused.find("rate-cpu-s3", Checkpoint::Last).is_none());
        let err = Reused::load(Path::new("docs/runs/compare.json"), 0, 50).unwrap_err();
        assert!(
            err.to_string().contains("--seed 100 --episodes 50"),
            "{err}"
        );
    }
}
