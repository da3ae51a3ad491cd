//! Helpers shared by the end-to-end tests: scratch folders with unique service prefixes, a tiny model,
//! spawning the real binaries, bounded waits, and a decision-channel monitor.
#![allow(dead_code)] // each test binary uses a different subset

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;
use spikedrive_runtime::ipc::decision::Decision;
use spikedrive_runtime::ipc::services::{self, Receiver, ServiceNames};
use spikedrive_runtime::model::{Model, Preset, Variant};

/// Upper bound for any single wait in these tests (they finish in seconds when healthy).
pub const TIMEOUT: Duration = Duration::from_secs(90);

pub fn bin() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_spikedrive"));
    cmd.env("IOX2_LOG_LEVEL", "Error");
    cmd
}

/// A unique scratch folder and service prefix for one test.
pub struct Scratch {
    pub dir: PathBuf,
    pub prefix: String,
}

impl Scratch {
    pub fn new(test: &str) -> Scratch {
        // The test process is an iceoryx2 participant too; keep its "no config file" warning quiet.
        iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
        let tag = format!(
            "{test}-{}-{:x}",
            std::process::id(),
            spikedrive_runtime::ipc::monotonic_ns()
        );
        let dir = std::env::temp_dir().join(format!("spikedrive-it-{tag}"));
        std::fs::create_dir_all(&dir).unwrap();
        Scratch {
            dir,
            prefix: format!("spikedrive-it/{tag}"),
        }
    }

    /// A random `fuzzy` model at the tiny preset's sizes (milliseconds per frame even in debug builds),
    /// with the BEV at 1 px/m: the grayscale sensor renders 1..20/3 px/m, the tiny preset says 0.5.
    pub fn model(&self) -> PathBuf {
        let path = self.dir.join("model");
        let mut preset = Preset::by_name("tiny").unwrap();
        preset.sensors.bev.scaling = 1.0;
        let model = Model::random(Variant::Fuzzy, &preset, 11).unwrap();
        model.save(&path).unwrap();
        path
    }

    pub fn names(&self) -> ServiceNames {
        ServiceNames::new(&self.prefix).unwrap()
    }

    pub fn daemon(&self, model: &Path, extra: &[&str]) -> Child {
        bin()
            .args(["daemon", "--json", "--model"])
            .arg(model)
            .args(["--service-prefix", &self.prefix])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }

    /// A simulator publisher with a light traffic (8 vehicles).
    pub fn publisher(&self, model: &Path, extra: &[&str]) -> Child {
        let mut args = vec!["--vehicles", "8"];
        args.extend_from_slice(extra);
        self.publisher_raw(model, &args)
    }

    /// A publisher with exactly these extra arguments.
    pub fn publisher_raw(&self, model: &Path, extra: &[&str]) -> Child {
        bin()
            .args(["publish", "--json", "--model"])
            .arg(model)
            .args(["--service-prefix", &self.prefix])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Waits for `child` to exit (killing it after [`TIMEOUT`]) and returns its JSON summary; panics with
/// its stderr if it failed.
pub fn finish(mut child: Child, what: &str) -> Value {
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() > TIMEOUT {
            child.kill().unwrap();
            panic!("{what} did not exit within {TIMEOUT:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut out = String::new();
    let mut err = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(status.success(), "{what} failed ({status}):\n{err}");
    serde_json::from_str(out.trim())
        .unwrap_or_else(|e| panic!("{what} printed no JSON ({e}): {out:?}\n{err}"))
}

pub fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill {sig} failed");
}

/// The decision channel as a test participant sees it: a thread that collects every decision.
pub struct Monitor {
    pub seen: Arc<Mutex<Vec<Decision>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Monitor {
    /// Starts collecting; returns once the subscriber exists.
    pub fn new(names: &ServiceNames) -> Monitor {
        let seen = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (names, seen2, stop2) = (names.clone(), seen.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let node = services::create_node("it-monitor").unwrap();
            let decisions: Receiver<Decision> = services::decision_receiver(&node, &names).unwrap();
            ready_tx.send(()).unwrap();
            while !stop2.load(Ordering::Acquire) {
                decisions.wait(Duration::from_millis(20)).unwrap();
                while let Some(d) = decisions.subscriber.receive().unwrap() {
                    seen2.lock().unwrap().push(*d.payload());
                }
            }
        });
        ready_rx
            .recv_timeout(TIMEOUT)
            .expect("monitor did not start");
        Monitor {
            seen,
            stop,
            thread: Some(thread),
        }
    }

    /// Waits until `done` holds for the decisions seen so far (bounded by [`TIMEOUT`]).
    pub fn until(&self, what: &str, done: impl Fn(&[Decision]) -> bool) {
        let start = Instant::now();
        while !done(&self.seen.lock().unwrap()) {
            let n = self.seen.lock().unwrap().len();
            assert!(
                start.elapsed() < TIMEOUT,
                "timed out waiting for {what}; saw {n} decisions"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Stops collecting and returns everything seen.
    pub fn stop(mut self) -> Vec<Decision> {
        self.stop.store(true, Ordering::Release);
        self.thread.take().unwrap().join().unwrap();
        self.seen.lock().unwrap().clone()
    }
}

pub fn streams(seen: &[Decision]) -> Vec<u64> {
    let mut streams: Vec<u64> = seen.iter().map(|d| d.stream_id).collect();
    streams.dedup();
    streams
}

pub fn u(v: &Value, key: &str) -> u64 {
    v[key]
        .as_u64()
        .unwrap_or_else(|| panic!("no integer {key} in {v}"))
}
