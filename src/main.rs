//! `spikedrive`: one binary, one subcommand per job. Each subcommand lives in `cli/<name>.rs` and only
//! wires arguments to the library crates.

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
    /// Write a model folder with seeded random weights (before a trained model exists).
    InitModel(cli::init_model::Args),
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Sim(args) => cli::sim::run(args),
        Command::InitModel(args) => cli::init_model::run(args),
    }
}
