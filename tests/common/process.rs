//! The real `spikedrive` processes as the end-to-end tests and the daemon benchmark run them: spawning
//! `daemon` and `publish` on a service prefix, signalling them, collecting their one-line JSON summary
//! with a bounded wait, and watching the decision channel as a third participant. Dev-only: included by
//! `tests/common/mod.rs` and, through `#[path]`, by `benches/daemon.rs`.
#![allow(dead_code)] // each includer uses a different subset

use std::io::Read;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;
use spikedrive_ipc::decision::Decision;
use spikedrive_ipc::services::{self, Receiver, ServiceNames};

/// Keeps this process's iceoryx2 "no config file" warning quiet (it is a participant too).
pub(crate) fn quiet_iceoryx() {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
}

/// The binary under test, with iceoryx2's "no config file" warning silenced.
pub(crate) fn bin() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_spikedrive"));
    cmd.env("IOX2_LOG_LEVEL", "Error");
    cmd
}

/// The standard output of a finished command, as text; panics with `what` and its stderr if the
/// command failed.
pub(crate) fn succeeded(out: &std::process::Output, what: &str) -> String {
    assert!(
        out.status.success(),
        "{what} failed ({}): {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Starts `spikedrive <subcommand> --json` on `prefix` with `model` (`None`: the shipped model) and
/// `extra` arguments, stdout and stderr captured for [`finish_within`].
pub(crate) fn spawn(subcommand: &str, model: Option<&Path>, prefix: &str, extra: &[&str]) -> Child {
    let mut cmd = bin();
    cmd.args([subcommand, "--json", "--service-prefix", prefix]);
    if let Some(model) = model {
        cmd.arg("--model").arg(model);
    }
    cmd.args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start spikedrive {subcommand}: {e}"))
}

/// Waits for `child` to exit (killing it after `timeout`) and returns its JSON summary; panics with its
/// stderr if it failed or printed no JSON.
pub(crate) fn finish_within(mut child: Child, what: &str, timeout: Duration) -> Value {
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() > timeout {
            child.kill().unwrap();
            panic!("{what} did not exit within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let out = read_all(child.stdout.take().expect("stdout is captured"));
    let err = read_all(child.stderr.take().expect("stderr is captured"));
    assert!(status.success(), "{what} failed ({status}):\n{err}");
    serde_json::from_str(out.trim())
        .unwrap_or_else(|e| panic!("{what} printed no JSON ({e}): {out:?}\n{err}"))
}

fn read_all(mut pipe: impl Read) -> String {
    let mut text = String::new();
    pipe.read_to_string(&mut text).unwrap();
    text
}

/// Sends `sig` (e.g. `-TERM`, `-9`) to `child`.
pub(crate) fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill {sig} failed");
}

/// The decision channel as a third participant sees it: a thread that collects every decision with the
/// CLOCK_MONOTONIC time it arrived.
pub(crate) struct Monitor {
    seen: Arc<Mutex<Watched>>,
    stop: Arc<AtomicBool>,
    timeout: Duration,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// What a [`Monitor`] collected, in arrival order.
#[derive(Default)]
pub(crate) struct Watched {
    pub(crate) decisions: Vec<Decision>,
    /// Arrival time of each decision at the monitor [CLOCK_MONOTONIC ns].
    pub(crate) arrived_ns: Vec<u64>,
}

impl Monitor {
    /// Starts collecting; returns once the subscriber exists. Every wait of the monitor, this one
    /// included, panics after `timeout`.
    pub(crate) fn new(names: &ServiceNames, timeout: Duration) -> Monitor {
        quiet_iceoryx();
        let seen = Arc::new(Mutex::new(Watched::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (names, seen2, stop2) = (names.clone(), seen.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let node = services::create_node("spikedrive-monitor").unwrap();
            let decisions: Receiver<Decision> = services::decision_receiver(&node, &names).unwrap();
            ready_tx.send(()).unwrap();
            while !stop2.load(Ordering::Acquire) {
                decisions.wait(Duration::from_millis(20)).unwrap();
                while let Some(d) = decisions.subscriber.receive().unwrap() {
                    let now = spikedrive_ipc::monotonic_ns();
                    let mut seen = seen2.lock().unwrap();
                    seen.decisions.push(*d.payload());
                    seen.arrived_ns.push(now);
                }
            }
        });
        ready_rx
            .recv_timeout(timeout)
            .expect("monitor did not start");
        Monitor {
            seen,
            stop,
            timeout,
            thread: Some(thread),
        }
    }

    /// The decisions seen so far.
    pub(crate) fn decisions(&self) -> Vec<Decision> {
        self.seen.lock().unwrap().decisions.clone()
    }

    /// Waits until `done` holds for the decisions seen so far.
    pub(crate) fn until(&self, what: &str, done: impl Fn(&[Decision]) -> bool) {
        let start = Instant::now();
        while !done(&self.seen.lock().unwrap().decisions) {
            let n = self.seen.lock().unwrap().decisions.len();
            assert!(
                start.elapsed() < self.timeout,
                "timed out waiting for {what}; saw {n} decisions"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Stops collecting and returns everything seen.
    pub(crate) fn stop(mut self) -> Watched {
        self.stop.store(true, Ordering::Release);
        self.thread.take().unwrap().join().unwrap();
        core::mem::take(&mut *self.seen.lock().unwrap())
    }
}
