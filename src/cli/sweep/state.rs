//! Where each run of a sweep stands, read from its folder without libtorch: `run.json` (written when
//! the run starts) and `status.json`, which the trainer rewrites at its start, after every checkpoint
//! and at its end (the schema is `spikedrive_train::run::RunStatus`; only the fields read here are
//! named).

use std::path::Path;

use anyhow::{Context, Result, ensure};
use serde::{Deserialize, Serialize};

use super::spec::Run;

/// A run's state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum State {
    /// Not started.
    Pending,
    /// A trainer is working on it.
    Running,
    /// Stopped before its budget with a checkpoint, or its trainer died; resumable.
    Interrupted,
    /// Trained to its budget.
    Finished,
    /// Its trainer reported an error.
    Failed,
}

impl State {
    /// The lowercase name.
    pub(crate) fn name(self) -> &'static str {
        match self {
            State::Pending => "pending",
            State::Running => "running",
            State::Interrupted => "interrupted",
            State::Finished => "finished",
            State::Failed => "failed",
        }
    }
}

/// One evaluation, as much of it as a status line shows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Eval {
    /// Environment steps when it was taken.
    pub(crate) step: u64,
    /// Mean return on the test seeds.
    pub(crate) mean_return: f64,
    /// Fraction of test episodes that crashed.
    pub(crate) crash_rate: f64,
}

/// The part of `status.json` read here.
#[derive(Deserialize)]
struct StatusFile {
    state: State,
    step: u64,
    steps: u64,
    pid: u32,
    host: String,
    last: Option<Eval>,
    best: Option<Eval>,
    error: Option<String>,
}

/// The part of `run.json` checked against the sweep.
#[derive(Deserialize)]
struct RunFile {
    variant: String,
    seed: u64,
}

/// Where one run stands.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct RunStatus {
    /// Run name.
    pub(crate) name: String,
    /// State.
    pub(crate) state: State,
    /// Environment steps done.
    pub(crate) step: u64,
    /// Budget in environment steps, once the trainer has read it.
    pub(crate) steps: Option<u64>,
    /// Latest evaluation.
    pub(crate) last: Option<Eval>,
    /// Best evaluation (by mean return).
    pub(crate) best: Option<Eval>,
    /// Host of the trainer that last worked on it.
    pub(crate) host: Option<String>,
    /// The trainer's error, for a failed run.
    pub(crate) error: Option<String>,
}

/// Reads the state of `run` from its folder. A folder holding another run (variant or seed differ
/// from the sweep's) is an error.
pub(crate) fn read(run: &Run) -> Result<RunStatus> {
    let mut status = RunStatus {
        name: run.name.clone(),
        state: State::Pending,
        step: 0,
        steps: None,
        last: None,
        best: None,
        host: None,
        error: None,
    };
    let Some(recorded) = read_json::<RunFile>(&run.dir.join("run.json"))? else {
        return Ok(status);
    };
    ensure!(
        recorded.variant == run.variant.name() && recorded.seed == run.seed,
        "{} holds a run of {} seed {}, the sweep defines {} seed {} there",
        run.dir.display(),
        recorded.variant,
        recorded.seed,
        run.variant,
        run.seed
    );
    // Started; until the trainer writes its first status it counts as interrupted (resumable).
    status.state = State::Interrupted;
    let Some(file) = read_json::<StatusFile>(&run.dir.join("status.json"))? else {
        return Ok(status);
    };
    let dead =
        file.state == State::Running && file.host == spikedrive_host() && !trainer_alive(file.pid);
    status.state = if dead { State::Interrupted } else { file.state };
    status.step = file.step;
    status.steps = (file.steps > 0).then_some(file.steps);
    status.last = file.last;
    status.best = file.best;
    status.host = Some(file.host);
    status.error = file.error;
    Ok(status)
}

/// Parses the JSON file at `path`; `None` when it does not exist.
fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Option<T>> {
    match std::fs::read(path) {
        Ok(bytes) => serde_json::from_slice(&bytes)
            .map(Some)
            .with_context(|| format!("parsing {}", path.display())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e).with_context(|| format!("reading {}", path.display())),
    }
}

/// This machine's host name as the trainer records it.
fn spikedrive_host() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map_or_else(|_| String::new(), |h| h.trim().to_owned())
}

/// Whether process `pid` on this machine is a `spikedrive` process (a recycled pid is not).
fn trainer_alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/comm"))
        .is_ok_and(|comm| comm.trim_end().starts_with("spikedrive"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::sweep::spec::Sweep;

    fn run_in(dir: &Path) -> Run {
        let text =
            "name = \"s\"\npreset = \"tiny\"\nvariants = [\"rate\"]\nseeds = [2]\noutput = \"o\"\n";
        let mut run = Sweep::parse(text, &dir.join("s.toml"))
            .unwrap()
            .runs
            .remove(0);
        run.dir = dir.to_owned();
        run
    }

    fn status_json(state: &str, pid: u32, host: &str) -> String {
        format!(
            r#"{{"state": "{state}", "step": 40, "steps": 100, "pid": {pid}, "host": "{host}",
               "last": {{"step": 40, "mean_return": 3.5, "crash_rate": 0.5, "gradient_steps": 1}},
               "best": null, "error": null}}"#
        )
    }

    #[test]
    fn states_follow_the_files_and_a_dead_trainer_means_interrupted() {
        let dir =
            std::env::temp_dir().join(format!("spikedrive-sweep-state-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let run = run_in(&dir);
        assert_eq!(read(&run).unwrap().state, State::Pending);

        std::fs::write(dir.join("run.json"), r#"{"variant": "rate", "seed": 2}"#).unwrap();
        assert_eq!(read(&run).unwrap().state, State::Interrupted);

        let host = spikedrive_host();
        // pid 1 is not a spikedrive process: the recorded trainer is gone.
        std::fs::write(dir.join("status.json"), status_json("running", 1, &host)).unwrap();
        let s = read(&run).unwrap();
        assert_eq!(
            (s.state, s.step, s.steps),
            (State::Interrupted, 40, Some(100))
        );
        assert_eq!(s.last.unwrap().mean_return, 3.5);
        // On another host it cannot be checked and is taken as running.
        std::fs::write(
            dir.join("status.json"),
            status_json("running", 1, "elsewhere"),
        )
        .unwrap();
        assert_eq!(read(&run).unwrap().state, State::Running);
        std::fs::write(dir.join("status.json"), status_json("finished", 1, &host)).unwrap();
        assert_eq!(read(&run).unwrap().state, State::Finished);

        std::fs::write(dir.join("run.json"), r#"{"variant": "fuzzy", "seed": 2}"#).unwrap();
        let e = read(&run).unwrap_err().to_string();
        assert!(e.contains("holds a run of fuzzy"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
