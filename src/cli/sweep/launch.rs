//! The `spikedrive train` command line of a sweep run (a new run, or `--resume` of a started one), and
//! `sweep task`, which becomes that trainer (what a Slurm array task runs).

use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::Command;

use anyhow::{Context, Result, bail};

use super::spec::{Run, Sweep};
use super::state::{self, State};

/// How a run's trainer is started.
pub(crate) struct Launch<'a> {
    /// The `spikedrive` binary (built with the `train` feature).
    pub(crate) bin: &'a Path,
    /// libtorch threads; `None` leaves the trainer's default.
    pub(crate) threads: Option<u64>,
    /// Training device.
    pub(crate) device: &'a str,
}

impl Launch<'_> {
    /// The trainer of `run`: a new run when none was started in its folder (`started` false), else
    /// `--resume`. The sweep's overrides are passed in both cases (on a resume they leave an unchanged
    /// sweep's recorded preset as it is, and carry an edited budget over).
    pub(crate) fn command(&self, run: &Run, started: bool) -> Command {
        let mut cmd = Command::new(self.bin);
        cmd.arg("train");
        if started {
            cmd.arg("--resume").arg(&run.dir);
        } else {
            cmd.arg("--run")
                .arg(&run.dir)
                .args(["--variant", run.variant.name(), "--preset", &run.preset])
                .args(["--seed", &run.seed.to_string()]);
        }
        for o in &run.overrides {
            cmd.args(["--set", o]);
        }
        cmd.args(["--device", self.device, "--no-progress"]);
        if let Some(n) = self.threads {
            cmd.args(["--threads", &n.to_string()]);
        }
        cmd
    }
}

/// The `spikedrive` binary running now: the trainer of every run.
pub(crate) fn this_binary() -> Result<std::path::PathBuf> {
    std::env::current_exe().context("locating the spikedrive binary")
}

/// `sweep task`: replaces this process by the trainer of run `index` (a finished run exits at once).
/// A run recorded as running is resumed all the same: Slurm runs one instance of an array task, and a
/// requeued task's earlier trainer may have died on another node.
pub(crate) fn task(sweep: &Sweep, index: usize, threads: Option<u64>, device: &str) -> Result<()> {
    if !cfg!(feature = "train") {
        bail!("`sweep task` trains: it needs a binary built with `--features train`");
    }
    let Some(run) = sweep.runs.get(index) else {
        bail!(
            "sweep {} has runs 0..{}, not {index}",
            sweep.name,
            sweep.runs.len()
        );
    };
    let st = state::read(run)?;
    if st.state == State::Finished {
        println!("run {} is finished ({} steps)", run.name, st.step);
        return Ok(());
    }
    std::fs::create_dir_all(&run.dir).with_context(|| format!("creating {}", run.dir.display()))?;
    let bin = this_binary()?;
    let launch = Launch {
        bin: &bin,
        threads,
        device,
    };
    let mut cmd = launch.command(run, st.state != State::Pending);
    println!("run {} ({}): {cmd:?}", run.name, st.state.name());
    Err(cmd.exec()).with_context(|| format!("starting the trainer {}", bin.display()))
}
