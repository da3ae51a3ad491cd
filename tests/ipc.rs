//! End-to-end tests of the deployment with real processes: `spikedrive daemon` and `spikedrive publish`
//! talk over iceoryx2 while the test watches the decision channel as a third participant (and, for the
//! malformed-frame test, is the sender). Every test uses its own service prefix, so they run in parallel,
//! and every wait is bounded.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;
use spikedrive_runtime::ipc::decision::{Decision, DecisionStatus};
use spikedrive_runtime::ipc::frame::{SensorFrame, SensorGeometry};
use spikedrive_runtime::ipc::services::{self, Receiver, ServiceNames};
use spikedrive_runtime::model::{Model, Preset, Variant};

/// Upper bound for any single wait in these tests (they finish in seconds when healthy).
const TIMEOUT: Duration = Duration::from_secs(90);

fn bin() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_spikedrive"));
    cmd.env("IOX2_LOG_LEVEL", "Error");
    cmd
}

/// A unique scratch folder and service prefix for one test.
struct Scratch {
    dir: PathBuf,
    prefix: String,
}

impl Scratch {
    fn new(test: &str) -> Scratch {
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
    fn model(&self) -> PathBuf {
        let path = self.dir.join("model");
        let mut preset = Preset::by_name("tiny").unwrap();
        preset.sensors.bev.scaling = 1.0;
        let model = Model::random(Variant::Fuzzy, &preset, 11).unwrap();
        model.save(&path).unwrap();
        path
    }

    fn names(&self) -> ServiceNames {
        ServiceNames::new(&self.prefix).unwrap()
    }

    fn daemon(&self, model: &Path, extra: &[&str]) -> Child {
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

    fn publisher(&self, model: &Path, extra: &[&str]) -> Child {
        bin()
            .args(["publish", "--json", "--vehicles", "8", "--model"])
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
fn finish(mut child: Child, what: &str) -> Value {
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

fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill {sig} failed");
}

/// The decision channel as a test participant sees it: a thread that collects every decision.
struct Monitor {
    seen: Arc<Mutex<Vec<Decision>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Monitor {
    /// Starts collecting; returns once the subscriber exists.
    fn new(names: &ServiceNames) -> Monitor {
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
    fn until(&self, what: &str, done: impl Fn(&[Decision]) -> bool) {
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
    fn stop(mut self) -> Vec<Decision> {
        self.stop.store(true, Ordering::Release);
        self.thread.take().unwrap().join().unwrap();
        self.seen.lock().unwrap().clone()
    }
}

fn streams(seen: &[Decision]) -> Vec<u64> {
    let mut streams: Vec<u64> = seen.iter().map(|d| d.stream_id).collect();
    streams.dedup();
    streams
}

fn u(v: &Value, key: &str) -> u64 {
    v[key]
        .as_u64()
        .unwrap_or_else(|| panic!("no integer {key} in {v}"))
}

#[test]
fn hundred_frames_are_answered_once_in_order() {
    let s = Scratch::new("hundred");
    let model = s.model();
    let monitor = Monitor::new(&s.names());
    let daemon = s.daemon(&model, &["--frames", "100"]);
    let publisher = s.publisher(&model, &["--frames", "100", "--rate", "50", "--lockstep"]);
    let p = finish(publisher, "publisher");
    let d = finish(daemon, "daemon");
    monitor.until("100 decisions", |seen| seen.len() >= 100);
    let seen = monitor.stop();
    let ids: Vec<u64> = seen.iter().map(|d| d.frame_id).collect();
    assert_eq!(ids, (0..100).collect::<Vec<_>>());
    assert!(
        seen.iter()
            .all(|d| d.decoded_status() == Some(DecisionStatus::Ok))
    );
    assert_eq!(streams(&seen).len(), 1);
    assert_eq!(
        (
            u(&p, "frames"),
            u(&p, "decisions"),
            u(&p, "rejected"),
            u(&p, "skipped")
        ),
        (100, 100, 0, 0)
    );
    assert_eq!(
        (
            u(&d, "frames"),
            u(&d, "decisions"),
            u(&d, "rejected"),
            u(&d, "skipped")
        ),
        (100, 100, 0, 0)
    );
    assert_eq!(d["stopped_by"], "frame_limit");
    assert!(p["sops_per_frame"].as_f64().unwrap() > 0.0);
    assert_eq!(p["latency_us"]["count"], 100);
}

/// The kinds of frames the malformed-frame test sends, in a fixed rotation.
#[derive(Clone, Copy, Debug)]
enum Kind {
    Good,
    BadMagic,
    BadVersion,
    OtherGeometry,
    NanLidar,
    InfPseudo,
}

#[test]
fn malformed_frames_are_rejected_and_counted_while_good_frames_flow() {
    let s = Scratch::new("malformed");
    let model = s.model();
    let geometry =
        SensorGeometry::of_model(&Model::load(&model).unwrap().manifest().sensors).unwrap();
    let monitor = Monitor::new(&s.names());
    let daemon = s.daemon(&model, &[]);
    let node = services::create_node("it-sender").unwrap();
    let frames = services::frame_sender(&node, &s.names()).unwrap();
    let start = Instant::now();
    while frames.subscribers() == 0 {
        assert!(start.elapsed() < TIMEOUT, "the daemon never subscribed");
        std::thread::sleep(Duration::from_millis(10));
    }
    use Kind::*;
    let rotation = [
        Good,
        BadMagic,
        Good,
        BadVersion,
        OtherGeometry,
        Good,
        NanLidar,
        InfPseudo,
        Good,
    ];
    let kinds: Vec<Kind> = rotation.iter().cycle().take(27).copied().collect();
    for (id, kind) in kinds.iter().enumerate() {
        let mut sample = frames.publisher.loan_uninit().unwrap();
        let frame = SensorFrame::zeroed_in_place(sample.payload_mut());
        frame.start(geometry);
        frame.header.stream_id = 77;
        frame.header.frame_id = id as u64;
        match kind {
            Good => {}
            BadMagic => frame.header.magic ^= 1,
            BadVersion => frame.header.version += 1,
            OtherGeometry => frame.header.geometry.lidar_cells += 1,
            NanLidar => frame.lidar[1][0] = f32::NAN,
            InfPseudo => frame.pseudo[0] = f32::INFINITY,
        }
        // SAFETY: zeroed_in_place initialised the whole payload.
        unsafe { sample.assume_init() }.send().unwrap();
        frames.notify().unwrap();
        monitor.until("the answer to the last frame", |seen| seen.len() > id);
    }
    signal(&daemon, "-TERM");
    let d = finish(daemon, "daemon");
    let seen = monitor.stop();
    let ids: Vec<u64> = seen.iter().map(|d| d.frame_id).collect();
    assert_eq!(ids, (0..kinds.len() as u64).collect::<Vec<_>>());
    for (kind, decision) in kinds.iter().zip(&seen) {
        let want = match kind {
            Good => (DecisionStatus::Ok, 0),
            BadMagic => (DecisionStatus::Rejected, 0),
            BadVersion => (DecisionStatus::Rejected, 1),
            OtherGeometry => (DecisionStatus::Rejected, 2),
            NanLidar | InfPseudo => (DecisionStatus::Rejected, 4),
        };
        assert_eq!(
            (decision.decoded_status(), decision.reject_reason),
            (Some(want.0), want.1),
            "{kind:?}"
        );
    }
    assert_eq!(
        (u(&d, "decisions"), u(&d, "rejected"), u(&d, "skipped")),
        (12, 15, 0)
    );
    let by_reason: Vec<(String, u64)> =
        serde_json::from_value(d["rejected_by_reason"].clone()).unwrap();
    let count = |name: &str| by_reason.iter().find(|(n, _)| n == name).unwrap().1;
    assert_eq!(
        [
            count("bad_magic"),
            count("bad_version"),
            count("geometry_mismatch"),
            count("non_finite")
        ],
        [3, 3, 3, 6]
    );
    assert_eq!(d["stopped_by"], "signal");
}

#[test]
fn daemon_recovers_when_the_publisher_is_killed_and_restarted() {
    let s = Scratch::new("pubkill");
    let model = s.model();
    let monitor = Monitor::new(&s.names());
    let daemon = s.daemon(&model, &[]);
    let mut first = s.publisher(&model, &["--rate", "40"]);
    monitor.until("10 decisions from the first publisher", |seen| {
        seen.len() >= 10
    });
    first.kill().unwrap(); // SIGKILL: no cleanup at all
    first.wait().unwrap();
    let second = s.publisher(&model, &["--rate", "40", "--frames", "30", "--lockstep"]);
    let p = finish(second, "restarted publisher");
    assert_eq!(
        (u(&p, "frames"), u(&p, "decisions"), u(&p, "rejected")),
        (30, 30, 0)
    );
    signal(&daemon, "-INT");
    let d = finish(daemon, "daemon");
    let seen = monitor.stop();
    let streams = streams(&seen);
    assert_eq!(streams.len(), 2, "one stream per publisher run");
    let restarted: Vec<u64> = seen
        .iter()
        .filter(|d| d.stream_id == streams[1])
        .map(|d| d.frame_id)
        .collect();
    assert_eq!(restarted, (0..30).collect::<Vec<_>>());
    assert_eq!(u(&d, "streams"), 2);
    assert!(u(&d, "decisions") >= 40);
    assert_eq!(d["stopped_by"], "signal");
}

#[test]
fn publisher_keeps_driving_across_a_daemon_restart() {
    let s = Scratch::new("daemonkill");
    let model = s.model();
    let monitor = Monitor::new(&s.names());
    let mut first = s.daemon(&model, &[]);
    let publisher = s.publisher(&model, &["--rate", "40", "--frames", "200"]);
    monitor.until("20 decisions from the first daemon", |seen| {
        seen.len() >= 20
    });
    first.kill().unwrap();
    first.wait().unwrap();
    let before = monitor
        .seen
        .lock()
        .unwrap()
        .iter()
        .map(|d| d.frame_id)
        .max()
        .unwrap();
    let second = s.daemon(&model, &[]);
    let p = finish(publisher, "publisher");
    signal(&second, "-TERM");
    let d = finish(second, "restarted daemon");
    let seen = monitor.stop();
    assert!(
        u(&d, "decisions") > 0,
        "the restarted daemon answered nothing: {d}"
    );
    assert!(
        seen.iter().any(|d| d.frame_id > before + 1),
        "no decision after the restart"
    );
    assert!(
        seen.iter().any(|d| d.frame_id == 199),
        "the last frame was not answered"
    );
    assert_eq!(streams(&seen).len(), 1, "the publisher kept its stream");
    assert_eq!(u(&p, "frames"), 200);
    assert!(u(&p, "decisions") >= 20 + u(&d, "decisions") - 1);
}
