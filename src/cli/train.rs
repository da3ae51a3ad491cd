//! `spikedrive train`: starts or resumes a DQN training run (crate `spikedrive-train`); needs the
//! `train` cargo feature and libtorch (scripts/setup-libtorch.sh).

use std::path::PathBuf;

use anyhow::{Context, Result};
use spikedrive_model::Variant;
use spikedrive_train::config::resolve_preset;
use spikedrive_train::run::{self, RunOptions, RunSpec, parse_device};

/// Arguments of `spikedrive train`.
#[derive(clap::Args, Debug)]
#[command(
    about = "Train a Q-network of the MM-DSQN family with DQN on the native highway-v0",
    long_about = "Train a Q-network of the MM-DSQN family with DQN on the native highway-v0 simulator.\n\n\
A run folder gets run.json, eval.jsonl/eval.csv (one row per evaluation), heldout.jsonl (per \
evaluation, every episode on the held-out seeds that selection never sees), train.jsonl (one row per \
episode), checkpoint/ (replaced atomically after every evaluation) and the runtime models last/ and \
best/. `--resume RUN` continues a run from its last checkpoint exactly as if it had not stopped.\n\n\
SIGINT, SIGTERM and SIGUSR1 make it finish the current step, checkpoint and exit with status 75 \
(interrupted, resumable; a batch job requeues itself on it).\n\n\
Every preset value can be overridden: --set train.steps=20000 --set train.lr=3e-4 \
--set spiking.time_steps=3 (keys as in models/presets/*.toml; [train] keys in docs/training.md)."
)]
pub(crate) struct Args {
    /// Run folder to create.
    #[arg(
        long,
        value_name = "DIR",
        required_unless_present = "resume",
        conflicts_with = "resume"
    )]
    run: Option<PathBuf>,

    /// Continue the run in this folder from its last checkpoint.
    #[arg(long, value_name = "RUN")]
    resume: Option<PathBuf>,

    /// Network variant: ann, rate, fuzzy, fuzzy-nodec, analog-in, gauss.
    #[arg(long, default_value = "fuzzy", conflicts_with = "resume")]
    variant: Variant,

    /// Preset name (cpu, paper, tiny) or path to a preset TOML file.
    #[arg(long, default_value = "cpu", conflicts_with = "resume")]
    preset: String,

    /// Seed of initialisation, exploration and training episodes.
    #[arg(long, default_value_t = 0, conflicts_with = "resume")]
    seed: u64,

    /// Override a preset value, KEY=VALUE with a dotted key (repeatable). With --resume it changes
    /// the recorded preset, e.g. --set train.steps=40000 extends the budget.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,

    /// Training device: cpu, or cuda (an NVIDIA GPU, device 0) / cuda:N.
    #[arg(long, default_value = "cpu")]
    device: String,

    /// No progress bar (evaluation lines are still printed).
    #[arg(long)]
    no_progress: bool,

    /// Checkpoint and stop after this many environment steps in this invocation.
    #[arg(long, value_name = "STEPS")]
    stop_after: Option<u64>,

    /// libtorch threads (default: one per core but one, which the simulator uses).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    threads: Option<u64>,
}

/// Runs `spikedrive train`.
pub(crate) fn run(args: Args) -> Result<()> {
    let opts = RunOptions {
        device: parse_device(&args.device)?,
        progress: !args.no_progress,
        stop_after: args.stop_after,
        handle_signals: true,
        threads: args.threads.map(|n| n as usize),
    };
    let summary = if let Some(dir) = &args.resume {
        run::resume(dir, &args.overrides, &opts)
            .with_context(|| format!("resuming {}", dir.display()))?
    } else {
        let dir = args.run.as_ref().context("--run DIR is required")?;
        let preset = resolve_preset(&args.preset, &args.overrides)?;
        let spec = RunSpec::new(args.variant, args.seed, &preset, super::commit());
        run::start(dir, spec, &opts).with_context(|| format!("training into {}", dir.display()))?
    };
    println!("{}", serde_json::to_string_pretty(&summary)?);
    if summary.interrupted {
        std::process::exit(super::EXIT_INTERRUPTED);
    }
    Ok(())
}
