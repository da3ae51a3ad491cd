//! `spikedrive`: one binary, one subcommand per job. Each subcommand lives in `cli/<name>.rs` and only
//! wires arguments to the library crates.

mod analysis;
mod cli;

use clap::{Parser, Subcommand};

/// Neuromorphic deployment of spiking Q-networks for autonomous driving (HighwayEnv highway-v0).
#[derive(Parser)]
#[command(version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the native highway-v0 simulator: scripted or fixed policies, recordings, pictures, benchmark.
    Sim(cli::sim::Args),
    /// Run a model on recorded or random frames: Q-values, action, op counts and time per frame.
    Infer(cli::infer::Args),
    /// Write a model folder with seeded random weights (before a trained model exists).
    InitModel(cli::init_model::Args),
    /// Post-training quantization of a model to B-bit weights and integer neurons (4..=8 bits).
    Quantize(cli::quantize::Args),
    /// Sensor publisher: simulator (or a replayed recording) -> zero-copy frames at 10 Hz; applies decisions.
    Publish(cli::publish::Args),
    /// On-board inference daemon: waits for frames, validates, infers, publishes decisions; summary at exit.
    Daemon(cli::daemon::Args),
    /// Main job: publisher + daemon in a closed loop on the shipped model, live status and episode summary.
    Drive(cli::drive::Args),
    /// Latency percentiles, deadline misses, per-layer op counts and energy of a drive: JSON + SVG.
    Report(cli::report::Args),
    /// Train a Q-network with DQN (feature `train`, needs libtorch); `--resume RUN` continues a run.
    #[cfg(feature = "train")]
    Train(cli::train::Args),
    /// Evaluate an exported model through the runtime on held-out seeds (mean return, speed, crashes).
    Eval(cli::eval::Args),
    /// The variant study from run folders: intervals over seeds, tests, curves, actions, claims.
    ///
    /// Evaluates every model present (RUN/last, RUN/best, or model folders) through the runtime on
    /// the same held-out highway-v0 seeds and reads every run's eval.jsonl. Per variant and
    /// checkpoint (last, selected): mean and 95 % Student t interval over training seeds of return,
    /// crash rate and mean speed; Welch and exact permutation tests of fuzzy vs rate, fuzzy vs ann,
    /// rate vs ann and each ablation vs fuzzy; seed-averaged learning curves with 95 % bands; action
    /// histograms; the paper's claims beside ours. Text, --json, --csv, --out DIR (CSV, SVG + PNG)
    /// and --results docs/results.md. Example: spikedrive compare runs/*-s* --out docs/results
    /// --results docs/results.md; without the models: spikedrive compare docs/runs/*-cpu-s*
    /// --reuse docs/runs/compare.json --out docs/results --results docs/results.md
    Compare(cli::compare::Args),
    /// A study of training runs from one TOML file: plan, run here (N at a time), status, Slurm array.
    Sweep(cli::sweep::Args),
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Sim(args) => cli::sim::run(args),
        Command::Infer(args) => cli::infer::run(args),
        Command::InitModel(args) => cli::init_model::run(args),
        Command::Quantize(args) => cli::quantize::run(args),
        Command::Publish(args) => cli::publish::run(args),
        Command::Daemon(args) => cli::daemon::run(args),
        Command::Drive(args) => cli::drive::run(args),
        Command::Report(args) => cli::report::run(args),
        #[cfg(feature = "train")]
        Command::Train(args) => cli::train::run(args),
        Command::Eval(args) => cli::eval::run(args),
        Command::Compare(args) => cli::compare::run(args),
        Command::Sweep(args) => cli::sweep::run(args),
    }
}
