//! `spikedrive sweep collect`: what the analysis of a finished run needs, copied into a folder meant
//! for git (e.g. docs/runs/cpu-study/): the run's metric files and its selected model (`best/`), without
//! the checkpoint (about 150 MB with its replay memory) or the last model. `spikedrive compare` on the
//! collected folders re-evaluates every selected model through the runtime; the last checkpoints'
//! held-out figures come from an earlier `compare --json` (`--reuse`).

use std::fs;
use std::path::Path;

use anyhow::{Context, Result, ensure};

use super::spec::{Run, Sweep};
use super::state::{self, State};
use spikedrive_files::{replace_dir, sibling, write_file};

/// Metric files every finished run has.
const REQUIRED: [&str; 3] = ["run.json", "status.json", "eval.jsonl"];

/// Metric files copied where present (held-out rows exist only with `heldout_episodes` > 0, the
/// curve only where the trainer could draw it).
const OPTIONAL: [&str; 5] = [
    "heldout.jsonl",
    "eval.csv",
    "train.jsonl",
    "curve.svg",
    "curve.png",
];

/// The selected model's folder in a run and the files of a model folder.
const SELECTED: &str = "best";
const MODEL_FILES: [&str; 2] = ["manifest.json", "model.safetensors"];

/// What one `collect` did.
#[derive(Debug, Default)]
pub(crate) struct Collected {
    /// Runs copied, with the bytes written for each.
    pub(crate) runs: Vec<(String, u64)>,
    /// Runs left out and their state.
    pub(crate) skipped: Vec<(String, State)>,
}

/// Copies every finished run of `sweep` into `into/<run name>/`, replacing an earlier copy whole.
pub(crate) fn collect(sweep: &Sweep, into: &Path) -> Result<Collected> {
    fs::create_dir_all(into).with_context(|| format!("creating {}", into.display()))?;
    let mut done = Collected::default();
    for run in &sweep.runs {
        let status = state::read(run)?;
        if status.state == State::Finished {
            let bytes = collect_run(run, &into.join(&run.name))?;
            done.runs.push((run.name.clone(), bytes));
        } else {
            done.skipped.push((run.name.clone(), status.state));
        }
    }
    Ok(done)
}

/// Copies one run's metric files and selected model into `dst` through a staged sibling folder,
/// after checking that the model loads; returns the bytes written.
fn collect_run(run: &Run, dst: &Path) -> Result<u64> {
    let model = run.dir.join(SELECTED);
    spikedrive_model::Model::load(&model)
        .with_context(|| format!("{}: the selected model does not load", run.name))?;
    let staged = sibling(dst, "collect")?;
    let result = stage(run, &model, &staged).and_then(|bytes| {
        replace_dir(&staged, dst)?;
        Ok(bytes)
    });
    if result.is_err() {
        let _ = fs::remove_dir_all(&staged);
    }
    result
}

/// Writes the copies into `staged`.
fn stage(run: &Run, model: &Path, staged: &Path) -> Result<u64> {
    let staged_model = staged.join(SELECTED);
    fs::create_dir_all(&staged_model)
        .with_context(|| format!("creating {}", staged_model.display()))?;
    let mut bytes = 0;
    for name in REQUIRED {
        let from = run.dir.join(name);
        ensure!(
            from.is_file(),
            "{}: finished but {} is missing",
            run.name,
            from.display()
        );
        bytes += copy(&from, &staged.join(name))?;
    }
    for name in OPTIONAL {
        let from = run.dir.join(name);
        if from.is_file() {
            bytes += copy(&from, &staged.join(name))?;
        }
    }
    for name in MODEL_FILES {
        bytes += copy(&model.join(name), &staged_model.join(name))?;
    }
    Ok(bytes)
}

/// Copies `from` to `to` atomically; returns its size.
fn copy(from: &Path, to: &Path) -> Result<u64> {
    let data = fs::read(from).with_context(|| format!("reading {}", from.display()))?;
    write_file(to, &data)?;
    Ok(data.len() as u64)
}
