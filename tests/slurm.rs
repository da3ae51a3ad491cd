//! The sweep as a job array on a real Slurm (no mock): scripts/setup-slurm.sh installs Debian's Slurm
//! and munge and starts a one-node cluster (root only); the tiny 2 x 2 sweep is submitted with
//! `sweep slurm --submit`; one task gets the warning Slurm sends before a time limit (USR1 to the
//! batch shell) and another is preempted (`scontrol requeue`) mid-run; every run must finish, and
//! each preempted run's evaluations must equal those of the same run trained without interruption.
//! The daemons the script started are stopped at the end, also when the test fails. Where Slurm cannot
//! be set up the test fails and says why.
#![cfg(feature = "train")]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::sweep::{self, EVAL_EVERY, STEPS};
use common::{Scratch, bin, succeeded};
use serde_json::Value;

/// Bound of each wait on the cluster (the whole array takes well under a minute when healthy).
const WAIT: Duration = Duration::from_secs(240);

/// The cluster scripts/setup-slurm.sh started; dropping it runs scripts/stop-slurm.sh.
struct Cluster {
    conf: String,
    dir: PathBuf,
}

impl Cluster {
    fn start() -> Cluster {
        let dir =
            std::env::temp_dir().join(format!("spikedrive-slurm-test-{}", std::process::id()));
        let out = Command::new(script("setup-slurm.sh"))
            .env("SPIKEDRIVE_SLURM_DIR", &dir)
            .output()
            .expect("cannot run scripts/setup-slurm.sh");
        let mut cluster = Cluster {
            conf: String::new(),
            dir,
        };
        assert!(
            out.status.success(),
            "Slurm could not be set up on this machine, so the job-array test cannot run \
             (scripts/setup-slurm.sh needs root and apt-get): {}\n{}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
        let stdout = String::from_utf8_lossy(&out.stdout);
        cluster.conf = stdout
            .trim()
            .strip_prefix("export SLURM_CONF=")
            .unwrap_or_else(|| panic!("setup-slurm.sh printed {stdout:?}"))
            .to_owned();
        cluster
    }

    /// A Slurm client command against this cluster.
    fn client(&self, name: &str) -> Command {
        let mut cmd = Command::new(name);
        cmd.env("SLURM_CONF", &self.conf);
        cmd
    }

    /// Runs a client command; panics with its output when it fails.
    fn ok(&self, name: &str, args: &[&str]) -> String {
        let out = self.client(name).args(args).output().unwrap();
        succeeded(&out, &format!("{name} {args:?}"))
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        if std::thread::panicking() {
            for log in ["slurmctld.log", "slurmd.log"] {
                let text =
                    std::fs::read_to_string(self.dir.join("log").join(log)).unwrap_or_default();
                let tail: Vec<&str> = text.lines().rev().take(30).collect();
                eprintln!("--- last lines of {log} ---");
                for line in tail.iter().rev() {
                    eprintln!("{line}");
                }
            }
        }
        // Cancel what is left so no job outlives the daemons.
        let _ = self
            .client("scancel")
            .args(["--full", "--user", "root"])
            .status();
        let stopped = Command::new(script("stop-slurm.sh"))
            .env("SPIKEDRIVE_SLURM_DIR", &self.dir)
            .status();
        if !stopped.as_ref().is_ok_and(|s| s.success()) && !std::thread::panicking() {
            panic!("scripts/stop-slurm.sh failed: {stopped:?}");
        }
    }
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scripts")
        .join(name)
}

fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < WAIT, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// What run `name` recorded in its `status.json` (the trainer's own record, which `sweep status`
/// reads too), if it wrote one.
fn run_status(runs: &Path, name: &str) -> Option<Value> {
    let bytes = std::fs::read(runs.join(name).join("status.json")).ok()?;
    serde_json::from_slice(&bytes).ok()
}

/// Waits until run `name` is running past its first checkpoint.
fn wait_mid_run(runs: &Path, name: &str) {
    wait_for(&format!("{name} to pass its first checkpoint"), || {
        run_status(runs, name).is_some_and(|v| {
            v["state"] == "running" && v["step"].as_u64().is_some_and(|s| s >= EVAL_EVERY)
        })
    });
}

#[test]
fn sweep_job_array_survives_preemption_on_a_real_slurm() {
    let cluster = Cluster::start();
    let s = Scratch::new("slurm");
    let file = sweep::write(&s.dir, "array");
    let out = bin()
        .env("SLURM_CONF", &cluster.conf)
        .args([
            "sweep",
            "slurm",
            "--cpus-per-task",
            "1",
            "--time",
            "10:00",
            "--submit",
        ])
        .arg(&file)
        .output()
        .unwrap();
    let job = succeeded(&out, "spikedrive sweep slurm --submit")
        .trim()
        .to_owned();
    assert!(
        job.parse::<u64>().is_ok(),
        "sweep slurm --submit printed {job:?}"
    );

    // Task 0: the warning before the time limit, to the batch shell as `--signal=B:USR1@...` sends it;
    // the script passes it on and requeues the task. scancel keeps retrying while Slurm answers "try
    // again later" (the task is being requeued) and would signal the requeued task again as it starts,
    // before its script can trap the signal (a real warning comes only near the time limit): so it is
    // stopped as soon as the run shows it was interrupted. Task 1: preempted by Slurm itself.
    let runs = s.dir.join("array");
    wait_mid_run(&runs, "fuzzy-tiny-s0");
    let mut warning = cluster
        .client("scancel")
        .args(["--batch", "--signal=USR1", &format!("{job}_0")])
        .spawn()
        .unwrap();
    wait_for("fuzzy-tiny-s0 to be interrupted by the warning", || {
        run_status(&runs, "fuzzy-tiny-s0").is_some_and(|v| v["state"] != "running")
    });
    let _ = warning.kill();
    let _ = warning.wait();
    wait_mid_run(&runs, "fuzzy-tiny-s1");
    cluster.ok("scontrol", &["requeue", &format!("{job}_1")]);

    // The same two runs without interruption, while the array goes on.
    let reference = s.dir.join("reference");
    let pairs = [("fuzzy", 0), ("fuzzy", 1)];
    for (variant, seed) in pairs {
        sweep::reference(
            &reference.join(format!("{variant}-tiny-s{seed}")),
            variant,
            seed,
        );
    }
    wait_for("the job array to end", || {
        cluster.ok("squeue", &["-h", "-j", &job]).trim().is_empty()
    });

    let status = sweep::status(&file);
    assert_eq!(status["counts"]["finished"], 4, "{status:#}");
    for (index, (variant, seed)) in pairs.into_iter().enumerate() {
        let name = format!("{variant}-tiny-s{seed}");
        let log = std::fs::read_to_string(runs.join("slurm").join(format!("{index}.out"))).unwrap();
        assert!(
            log.contains("stopped by a signal") && log.contains("restart 1,"),
            "task {index} was not stopped and requeued:\n{log}"
        );
        assert_eq!(
            sweep::evals(&runs.join(&name)),
            sweep::evals(&reference.join(&name)),
            "{name}: the preempted run must equal the uninterrupted one"
        );
    }
    let rows = sweep::evals(&runs.join("rate-tiny-s1"));
    assert_eq!(rows.len() as u64, STEPS / EVAL_EVERY);
}
