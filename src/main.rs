//! `spikedrive`: one binary, one subcommand per job. Each subcommand lives in `cli/<name>.rs` and only
//! wires arguments to the library crates.

mod cli;
mod publisher;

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
    /// Compare trained models by variant on the same held-out seeds: table, JSON, CSV and SVG.
    ///
    /// Evaluates every model folder through the runtime on the same held-out highway-v0 seeds,
    /// groups the models by the variant in their manifests and reports, per variant, the mean and
    /// standard error across models (one per training seed) of the mean return and the crash
    /// rate. Example: spikedrive compare runs/*-s*/best --seed 100 --episodes 50 --svg compare.svg
    Compare(cli::compare::Args),
    /// A study of training runs from one TOML file: plan, run here (N at a time), status, Slurm array.
    Sweep(cli::sweep::Args),
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Sim(args) => cli::sim::run(args),
        Command::Infer(args) => cli::infer::run(args),
        Command::InitModel(args) => cli::init_model::run(args),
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
