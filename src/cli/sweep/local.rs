//! `spikedrive sweep run`: the sweep's runs on this machine, `jobs` trainer processes at a time, each
//! with its share of the cores as libtorch threads and its output in `<run>/train.log`. Finished runs
//! are skipped, started ones resumed. The progress shows one line per active run (steps from its
//! `status.json`) under a bar of finished runs. SIGINT/SIGTERM reach every trainer (each checkpoints
//! and exits); no new run starts and the command exits with status 75 once they have stopped.

use std::fs::OpenOptions;
use std::path::PathBuf;
use std::process::{Child, ExitStatus, Stdio};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};

use super::launch::{Launch, this_binary};
use super::spec::{Run, Sweep};
use super::state::{self, State};
use crate::cli::EXIT_INTERRUPTED;

/// A trainer process and its progress line.
struct Active<'a> {
    run: &'a Run,
    child: Child,
    bar: ProgressBar,
}

/// How the runs of this invocation ended.
#[derive(Default)]
struct Outcome {
    finished: usize,
    interrupted: Vec<String>,
    failed: Vec<String>,
}

/// Runs `spikedrive sweep run`.
pub(crate) fn run(sweep: &Sweep, jobs: usize, device: &str) -> Result<()> {
    let mut todo = Vec::new();
    let (mut done, mut elsewhere) = (0, 0);
    for run in &sweep.runs {
        match state::read(run)?.state {
            State::Finished => done += 1,
            State::Running => elsewhere += 1,
            st => todo.push((run, st != State::Pending)),
        }
    }
    eprintln!(
        "sweep {}: {} runs, {done} finished, {elsewhere} running elsewhere, {} to train ({jobs} at a time)",
        sweep.name,
        sweep.runs.len(),
        todo.len()
    );
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let bin = this_binary()?;
    let launch = Launch {
        bin: &bin,
        threads: Some((cores / jobs).max(1) as u64),
        device,
    };
    spikedrive_train::signal::install();
    let bars = MultiProgress::new();
    let overall = bars.add(ProgressBar::new(sweep.runs.len() as u64));
    overall.set_style(style(
        "{elapsed_precise} [{bar:30}] {pos}/{len} runs finished {msg}",
    ));
    overall.set_position(done as u64);
    let outcome = drive(&launch, todo, jobs, &bars, &overall)?;
    overall.finish_and_clear();
    report(sweep, &outcome)
}

/// Starts runs while fewer than `jobs` are active and no stop was requested; collects their ends.
fn drive(
    launch: &Launch,
    mut todo: Vec<(&Run, bool)>,
    jobs: usize,
    bars: &MultiProgress,
    overall: &ProgressBar,
) -> Result<Outcome> {
    todo.reverse();
    let mut active: Vec<Active> = Vec::new();
    let mut outcome = Outcome::default();
    let mut forwarded = false;
    while !todo.is_empty() || !active.is_empty() {
        let stop = spikedrive_train::signal::stop_requested();
        if stop && !forwarded {
            // SIGINT from a terminal reached the trainers already; a SIGTERM to this process did not.
            for a in &active {
                // SAFETY: signalling a child this process started and has not reaped.
                unsafe { libc::kill(a.child.id() as libc::pid_t, libc::SIGTERM) };
            }
            forwarded = true;
        }
        while !stop && active.len() < jobs {
            let Some((run, started)) = todo.pop() else {
                break;
            };
            active.push(start(launch, run, started, bars)?);
        }
        let mut i = 0;
        while i < active.len() {
            if let Some(exit) = active[i].child.try_wait()? {
                let a = active.swap_remove(i);
                a.bar.finish_and_clear();
                bars.remove(&a.bar);
                classify(a.run, exit, &mut outcome, overall, bars);
            } else {
                show(&active[i]);
                i += 1;
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    Ok(outcome)
}

fn style(template: &str) -> ProgressStyle {
    ProgressStyle::with_template(template)
        .expect("static template is valid")
        .progress_chars("=> ")
}

/// Starts the trainer of `run` (`--resume` if `started`), output appended to `<run>/train.log`.
fn start<'a>(
    launch: &Launch,
    run: &'a Run,
    started: bool,
    bars: &MultiProgress,
) -> Result<Active<'a>> {
    std::fs::create_dir_all(&run.dir).with_context(|| format!("creating {}", run.dir.display()))?;
    let log_path = log(run);
    let log = OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("opening {}", log_path.display()))?;
    let child = launch
        .command(run, started)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting the trainer of {}", run.name))?;
    let bar = bars.add(ProgressBar::new(0));
    bar.set_style(style("  {prefix:32} [{bar:20}] {pos}/{len} steps {msg}"));
    bar.set_prefix(run.name.clone());
    bar.set_message(if started { "resuming" } else { "starting" });
    Ok(Active { run, child, bar })
}

fn log(run: &Run) -> PathBuf {
    run.dir.join("train.log")
}

/// Updates a run's progress line from its `status.json`.
fn show(a: &Active) {
    let Ok(st) = state::read(a.run) else {
        return;
    };
    if let Some(steps) = st.steps {
        a.bar.set_length(steps);
        a.bar.set_position(st.step);
    }
    if let Some(e) = &st.last {
        a.bar.set_message(format!(
            "last eval return {:.2} at {}",
            e.mean_return, e.step
        ));
    }
}

/// Sorts an ended trainer by its exit status and says so above the bars.
fn classify(
    run: &Run,
    exit: ExitStatus,
    outcome: &mut Outcome,
    overall: &ProgressBar,
    bars: &MultiProgress,
) {
    let line = if exit.success() {
        outcome.finished += 1;
        overall.inc(1);
        format!("{}: finished", run.name)
    } else if exit.code() == Some(EXIT_INTERRUPTED) {
        outcome.interrupted.push(run.name.clone());
        format!("{}: interrupted with a checkpoint", run.name)
    } else {
        outcome.failed.push(run.name.clone());
        format!("{}: failed ({exit}), see {}", run.name, log(run).display())
    };
    bars.suspend(|| eprintln!("{line}"));
}

fn report(sweep: &Sweep, o: &Outcome) -> Result<()> {
    eprintln!(
        "sweep {}: {} runs trained to the end here, {} interrupted, {} failed",
        sweep.name,
        o.finished,
        o.interrupted.len(),
        o.failed.len()
    );
    if !o.failed.is_empty() {
        bail!(
            "runs failed: {} (their train.log says why)",
            o.failed.join(", ")
        );
    }
    if !o.interrupted.is_empty() {
        eprintln!(
            "interrupted runs resume with the same command: {}",
            o.interrupted.join(", ")
        );
        std::process::exit(EXIT_INTERRUPTED);
    }
    Ok(())
}
