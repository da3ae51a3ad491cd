//! Helpers shared by the end-to-end tests: scratch folders with unique service prefixes and a tiny
//! model, on top of the process helpers in `process.rs` (spawning the real binaries, their JSON
//! summaries, a decision-channel monitor) with one bounded wait for every test.
#![allow(dead_code)] // each test binary uses a different subset

mod process;
pub(crate) mod sweep;

use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::Duration;

#[allow(unused_imports)] // each test binary uses a different subset
pub(crate) use process::{Monitor, bin, finish_within, signal, succeeded};
use serde_json::Value;
use spikedrive_ipc::decision::Decision;
use spikedrive_ipc::services::ServiceNames;
use spikedrive_model::{Model, Preset, Variant};

/// Upper bound for any single wait in these tests (they finish in seconds when healthy).
pub(crate) const TIMEOUT: Duration = Duration::from_secs(90);

/// A unique scratch folder and service prefix for one test.
pub(crate) struct Scratch {
    pub(crate) dir: PathBuf,
    pub(crate) prefix: String,
}

impl Scratch {
    pub(crate) fn new(test: &str) -> Scratch {
        process::quiet_iceoryx();
        let tag = format!(
            "{test}-{}-{:x}",
            std::process::id(),
            spikedrive_ipc::monotonic_ns()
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
    pub(crate) fn model(&self) -> PathBuf {
        let path = self.dir.join("model");
        let mut preset = Preset::by_name("tiny").unwrap();
        preset.sensors.bev.scaling = 1.0;
        let model = Model::random(Variant::Fuzzy, &preset, 11).unwrap();
        model.save(&path).unwrap();
        path
    }

    pub(crate) fn names(&self) -> ServiceNames {
        ServiceNames::new(&self.prefix).unwrap()
    }

    pub(crate) fn daemon(&self, model: &Path, extra: &[&str]) -> Child {
        process::spawn("daemon", Some(model), &self.prefix, extra)
    }

    /// A simulator publisher with a light traffic (8 vehicles).
    pub(crate) fn publisher(&self, model: &Path, extra: &[&str]) -> Child {
        let mut args = vec!["--vehicles", "8"];
        args.extend_from_slice(extra);
        self.publisher_raw(model, &args)
    }

    /// A publisher with exactly these extra arguments.
    pub(crate) fn publisher_raw(&self, model: &Path, extra: &[&str]) -> Child {
        process::spawn("publish", Some(model), &self.prefix, extra)
    }

    /// A monitor of this test's decision channel.
    pub(crate) fn monitor(&self) -> Monitor {
        Monitor::new(&self.names(), TIMEOUT)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Waits for `child` to exit (killing it after [`TIMEOUT`]) and returns its JSON summary; panics with
/// its stderr if it failed.
pub(crate) fn finish(child: Child, what: &str) -> Value {
    process::finish_within(child, what, TIMEOUT)
}

pub(crate) fn streams(seen: &[Decision]) -> Vec<u64> {
    let mut streams: Vec<u64> = seen.iter().map(|d| d.stream_id).collect();
    streams.dedup();
    streams
}

pub(crate) fn u(v: &Value, key: &str) -> u64 {
    v[key]
        .as_u64()
        .unwrap_or_else(|| panic!("no integer {key} in {v}"))
}
