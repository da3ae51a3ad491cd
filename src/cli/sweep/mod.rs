//! `spikedrive sweep`: a study of training runs (variants x seeds x an optional grid of overrides)
//! defined by one TOML file ([`spec`]), run on this machine ([`local`]) or as a Slurm job array
//! ([`slurm`]), watched through the run folders ([`state`]). Every run is a `spikedrive train` process
//! ([`launch`]), so sweeps inherit its exact resumption: a stopped, preempted or killed run continues
//! from its last checkpoint. Planning, status and the Slurm script need no libtorch; running needs a
//! binary built with `--features train`.

mod collect;
mod launch;
#[cfg(feature = "train")]
mod local;
mod slurm;
mod spec;
mod state;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use clap::Subcommand;

use spec::Sweep;
use state::State;

/// Arguments of `spikedrive sweep`.
#[derive(clap::Args, Debug)]
#[command(
    about = "Plan, run and watch a study of training runs (variants x seeds), here or on Slurm",
    long_about = "Plan, run and watch a study of training runs defined by a sweep file (TOML):\n\n\
name = \"study\"\npreset = \"cpu\"\nvariants = [\"fuzzy\", \"rate\"]\nseeds = [0, 1, 2]\n\
set = [\"train.steps=20000\"]     # optional --set overrides for every run\n\
output = \"runs/study\"          # relative to the sweep file\n\
[grid]                         # optional: a run per combination\n\"train.lr\" = [1e-4, 3e-4]\n\n\
Runs are named <variant>-<preset>-s<seed>[-<tag>] and train in <output>/<name>. Every run is a \
`spikedrive train` process: finished runs are skipped, interrupted ones resume exactly."
)]
pub(crate) struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// List the runs the sweep file defines: index (the Slurm array task), name, variant, seed,
    /// overrides (--json adds each run folder).
    Plan {
        /// The sweep file.
        file: PathBuf,
        /// One JSON object instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Train the sweep's runs on this machine, N at a time (libtorch threads split between them);
    /// finished runs are skipped, interrupted and failed ones resumed. SIGINT/SIGTERM stop every
    /// run with a checkpoint (exit status 75); the next `sweep run` continues them.
    Run {
        /// The sweep file.
        file: PathBuf,
        /// Runs trained at the same time.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
        jobs: u64,
        /// Training device of every run: cpu, cuda or cuda:N.
        #[arg(long, default_value = "cpu")]
        device: String,
    },
    /// Per run: state (pending, running, interrupted, finished, failed), steps, last and best
    /// evaluation.
    Status {
        /// The sweep file.
        file: PathBuf,
        /// One JSON object instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Copy every finished run's metric files and selected model (best/) into DIR/<run>/, a folder
    /// meant for git: no checkpoint (replay memory) and no last model. Unfinished runs are listed and
    /// left out; a run collected again replaces its earlier copy whole.
    Collect {
        /// The sweep file.
        file: PathBuf,
        /// Where the runs' copies go (e.g. docs/runs/<sweep name>).
        #[arg(long, value_name = "DIR")]
        into: PathBuf,
    },
    /// Write an sbatch script running the sweep as a job array (one task per run, requeued after
    /// preemption or the time limit, resuming its run) and, with --submit, submit it.
    Slurm(slurm::Args),
    /// Train run INDEX of the sweep (what each Slurm array task does): a new run, or --resume; the
    /// trainer replaces this process, so signals reach it directly.
    Task {
        /// The sweep file.
        file: PathBuf,
        /// The run's index in `sweep plan`.
        #[arg(long)]
        index: usize,
        /// libtorch threads (default: the trainer's).
        #[arg(long)]
        threads: Option<u64>,
        /// Training device: cpu, cuda or cuda:N.
        #[arg(long, default_value = "cpu")]
        device: String,
    },
}

/// Runs `spikedrive sweep`.
pub(crate) fn run(args: Args) -> Result<()> {
    match args.command {
        Command::Plan { file, json } => plan(&Sweep::load(&file)?, json),
        Command::Run { file, jobs, device } => run_here(&Sweep::load(&file)?, jobs, &device),
        Command::Status { file, json } => status(&Sweep::load(&file)?, json),
        Command::Collect { file, into } => collect_runs(&Sweep::load(&file)?, &into),
        Command::Slurm(args) => slurm::run(args),
        Command::Task {
            file,
            index,
            threads,
            device,
        } => launch::task(&Sweep::load(&file)?, index, threads, &device),
    }
}

#[cfg(feature = "train")]
fn run_here(sweep: &Sweep, jobs: u64, device: &str) -> Result<()> {
    local::run(sweep, jobs as usize, device)
}

#[cfg(not(feature = "train"))]
fn run_here(_: &Sweep, _: u64, _: &str) -> Result<()> {
    bail!("`sweep run` trains: it needs a binary built with `--features train`")
}

fn collect_runs(sweep: &Sweep, into: &Path) -> Result<()> {
    let done = collect::collect(sweep, into)?;
    let bytes: u64 = done.runs.iter().map(|(_, b)| b).sum();
    println!(
        "sweep {}: collected {} finished runs into {} ({:.1} MB)",
        sweep.name,
        done.runs.len(),
        into.display(),
        bytes as f64 / 1e6
    );
    for (name, st) in &done.skipped {
        println!("  left out {name}: {}", st.name());
    }
    Ok(())
}

fn plan(sweep: &Sweep, json: bool) -> Result<()> {
    if json {
        let runs: Vec<_> = sweep
            .runs
            .iter()
            .enumerate()
            .map(|(i, r)| {
                serde_json::json!({
                    "index": i, "name": r.name, "variant": r.variant, "preset": r.preset,
                    "seed": r.seed, "overrides": r.overrides, "dir": r.dir,
                })
            })
            .collect();
        let out = serde_json::json!({ "sweep": sweep.name, "output": sweep.output, "runs": runs });
        println!("{out}");
        return Ok(());
    }
    let mut s = format!(
        "sweep {}: {} runs in {}\n{:>5}  {:<32} {:<12} {:>5}  overrides\n",
        sweep.name,
        sweep.runs.len(),
        sweep.output.display(),
        "index",
        "run",
        "variant",
        "seed"
    );
    for (i, r) in sweep.runs.iter().enumerate() {
        let _ = writeln!(
            s,
            "{i:>5}  {:<32} {:<12} {:>5}  {}",
            r.name,
            r.variant.name(),
            r.seed,
            r.overrides.join(" ")
        );
    }
    print!("{s}");
    Ok(())
}

fn status(sweep: &Sweep, json: bool) -> Result<()> {
    let runs = sweep
        .runs
        .iter()
        .map(state::read)
        .collect::<Result<Vec<_>>>()?;
    let count = |st: State| runs.iter().filter(|r| r.state == st).count();
    let states = [
        State::Pending,
        State::Running,
        State::Interrupted,
        State::Finished,
        State::Failed,
    ];
    if json {
        let counts: serde_json::Map<String, serde_json::Value> = states
            .iter()
            .map(|&st| (st.name().to_owned(), count(st).into()))
            .collect();
        let out = serde_json::json!({ "sweep": sweep.name, "counts": counts, "runs": runs });
        println!("{out}");
        return Ok(());
    }
    let counts: Vec<String> = states
        .iter()
        .filter(|&&st| count(st) > 0)
        .map(|&st| format!("{} {}", count(st), st.name()))
        .collect();
    let mut s = format!(
        "sweep {}: {} runs ({})\n{:<32} {:<12} {:>15}  {:>22}  {:>22}\n",
        sweep.name,
        runs.len(),
        counts.join(", "),
        "run",
        "state",
        "steps",
        "last eval (step)",
        "best eval (step)"
    );
    let eval = |e: &Option<state::Eval>| {
        e.as_ref().map_or_else(
            || "-".to_owned(),
            |e| format!("{:.2} ({})", e.mean_return, e.step),
        )
    };
    for r in &runs {
        let steps = r
            .steps
            .map_or_else(|| r.step.to_string(), |n| format!("{}/{n}", r.step));
        let _ = writeln!(
            s,
            "{:<32} {:<12} {steps:>15}  {:>22}  {:>22}",
            r.name,
            r.state.name(),
            eval(&r.last),
            eval(&r.best)
        );
        if let Some(e) = &r.error {
            let _ = writeln!(s, "    error: {e}");
        }
    }
    print!("{s}");
    Ok(())
}

/// Whether `path` names a sweep file rather than a model folder (a `.toml` file).
fn is_sweep_file(path: &Path) -> bool {
    path.extension().is_some_and(|e| e == "toml") && path.is_file()
}

/// `spikedrive compare`'s arguments with every sweep file replaced by the folders of its runs, in plan
/// order; a run without a `best/` model yet is an error naming its state.
pub(crate) fn expand_runs(args: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut models = Vec::new();
    for arg in args {
        if !is_sweep_file(arg) {
            models.push(arg.clone());
            continue;
        }
        let sweep = Sweep::load(arg)?;
        for run in &sweep.runs {
            let best = run.dir.join("best");
            if !best.join("manifest.json").is_file() {
                let st = state::read(run)?;
                bail!(
                    "sweep {}: run {} has no best/ model yet ({}, step {})",
                    sweep.name,
                    run.name,
                    st.state.name(),
                    st.step
                );
            }
            models.push(run.dir.clone());
        }
    }
    Ok(models)
}
