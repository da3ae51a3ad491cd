//! The sweep the sweep tests train (tests/sweep.rs here, tests/slurm.rs on a real Slurm): the tiny
//! preset, 2 variants x 2 seeds, 200 steps with an evaluation (and checkpoint) every 50.

use std::path::{Path, PathBuf};
use std::process::Output;

use serde_json::Value;

use super::{bin, succeeded};

/// Training budget of every run.
pub(crate) const STEPS: u64 = 200;
/// Steps between evaluations (each followed by a checkpoint).
pub(crate) const EVAL_EVERY: u64 = 50;

/// The overrides of every run: highway-v0's 1 Hz, a BEV the sensor renders, tiny budgets.
pub(crate) const OVERRIDES: [&str; 10] = [
    "policy_frequency=1",
    "sensors.bev.scaling=1",
    "train.steps=200",
    "train.learning_starts=20",
    "train.batch=8",
    "train.replay=200",
    "train.target_update=20",
    "train.epsilon_steps=100",
    "train.eval_every=50",
    "train.eval_episodes=2",
];

/// Writes the sweep file `<dir>/<name>.toml` (runs in `<dir>/<name>`) and returns its path.
pub(crate) fn write(dir: &Path, name: &str) -> PathBuf {
    let set: Vec<String> = OVERRIDES.iter().map(|o| format!("\"{o}\"")).collect();
    let text = format!(
        "name = \"{name}\"\npreset = \"tiny\"\nvariants = [\"fuzzy\", \"rate\"]\nseeds = [0, 1]\n\
         output = \"{name}\"\nset = [{}]\n",
        set.join(", ")
    );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

/// The stdout of a successful command as JSON; panics with its stderr otherwise.
pub(crate) fn json(out: &Output) -> Value {
    serde_json::from_str(&succeeded(out, "spikedrive")).unwrap()
}

/// `spikedrive sweep status FILE --json`.
pub(crate) fn status(file: &Path) -> Value {
    json(
        &bin()
            .args(["sweep", "status", "--json"])
            .arg(file)
            .output()
            .unwrap(),
    )
}

/// A run's evaluation rows without the wall-clock throughput.
pub(crate) fn evals(run: &Path) -> Vec<Value> {
    let text = std::fs::read_to_string(run.join("eval.jsonl"))
        .unwrap_or_else(|e| panic!("{}: {e}", run.display()));
    text.lines()
        .map(|l| {
            let mut row: Value = serde_json::from_str(l).unwrap();
            let o = row.as_object_mut().unwrap();
            o.retain(|k, _| !k.ends_with("_per_s"));
            row
        })
        .collect()
}

/// Trains run `name` of the test sweep (`<variant>-tiny-s<seed>`) uninterrupted into `dir`.
pub(crate) fn reference(dir: &Path, variant: &str, seed: u64) {
    let mut cmd = bin();
    cmd.arg("train").arg("--run").arg(dir);
    cmd.args([
        "--variant",
        variant,
        "--preset",
        "tiny",
        "--seed",
        &seed.to_string(),
    ]);
    for o in OVERRIDES {
        cmd.args(["--set", o]);
    }
    json(
        &cmd.args(["--no-progress", "--threads", "1"])
            .output()
            .unwrap(),
    );
}
