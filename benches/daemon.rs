//! Deployment benchmark with real processes: `spikedrive daemon` on a paper-preset `fuzzy` model (random
//! weights at the init gain, so the sizes and sparsity are realistic) and `spikedrive publish` driving the
//! native highway-v0 at a fixed rate. Reports transport and frame-to-decision latency percentiles (daemon
//! and publisher views), deadline misses (goal: none at 10 Hz) and the resident memory of both processes
//! shortly after start and at the end (goal: no growth), with the ratios to their baselines (the frame
//! period, the start RSS).
//!
//! `cargo bench --bench daemon` runs the short benchmark (1000 frames at 50 Hz);
//! `cargo bench --bench daemon -- --long` runs the deployment one: 6000 frames at 10 Hz (10 minutes);
//! `-- --frames N --rate HZ` sets both explicitly. Not part of CI.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde_json::Value;
use spikedrive_runtime::model::{Model, Preset, Variant};

/// When the "start" memory sample is taken: after warm-up (model loaded, first frames served).
const WARMUP: Duration = Duration::from_secs(2);

struct Options {
    frames: u64,
    rate: f64,
}

fn options() -> Options {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut opts = Options {
        frames: 1000,
        rate: 50.0,
    };
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--long" => {
                opts = Options {
                    frames: 6000,
                    rate: 10.0,
                }
            }
            "--frames" => opts.frames = it.next().and_then(|v| v.parse().ok()).expect("--frames N"),
            "--rate" => opts.rate = it.next().and_then(|v| v.parse().ok()).expect("--rate HZ"),
            _ => {} // cargo bench passes --bench
        }
    }
    opts
}

/// Resident set size of a process [KiB], from /proc.
fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// Samples the RSS of `pid` every 100 ms: (first sample after WARMUP, last sample).
fn watch_rss(
    pid: u32,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<(Option<u64>, Option<u64>)> {
    std::thread::spawn(move || {
        let start = Instant::now();
        let (mut first, mut last) = (None, None);
        while !stop.load(Ordering::Acquire) {
            if let Some(kib) = rss_kib(pid) {
                if start.elapsed() >= WARMUP && first.is_none() {
                    first = Some(kib);
                }
                last = Some(kib);
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        (first, last)
    })
}

fn spawn(args: &[&str], model: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_spikedrive"))
        .args(args)
        .arg("--model")
        .arg(model)
        .env("IOX2_LOG_LEVEL", "Error")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cannot start spikedrive")
}

fn json_of(mut child: Child, what: &str) -> Value {
    let status = child.wait().unwrap();
    let (mut out, mut err) = (String::new(), String::new());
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
    assert!(status.success(), "{what} failed: {err}");
    serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{what}: no JSON ({e}): {out}"))
}

fn latency_row(name: &str, v: &Value, period_us: f64) {
    let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    println!(
        "  {name:<28} p50 {:>9.1}  p90 {:>9.1}  p99 {:>9.1}  max {:>9.1} us   p99/period {:.4}",
        f("p50"),
        f("p90"),
        f("p99"),
        f("max"),
        f("p99") / period_us
    );
}

fn mem_row(name: &str, rss: (Option<u64>, Option<u64>)) {
    match rss {
        (Some(a), Some(b)) => {
            println!(
                "  {name:<28} start {a:>8} KiB  end {b:>8} KiB   end/start {:.3}",
                b as f64 / a as f64
            )
        }
        _ => println!("  {name:<28} (run too short to sample after the {WARMUP:?} warm-up)"),
    }
}

fn main() {
    let opts = options();
    let dir: PathBuf =
        std::env::temp_dir().join(format!("spikedrive-bench-daemon-{}", std::process::id()));
    let model_dir = dir.join("model");
    let preset = Preset::by_name("paper").unwrap();
    Model::random(Variant::Fuzzy, &preset, 0)
        .unwrap()
        .save(&model_dir)
        .unwrap();
    let prefix = format!("spikedrive-bench/{}", std::process::id());
    println!(
        "daemon benchmark: {} frames at {} Hz, paper preset fuzzy model (random weights), native highway-v0",
        opts.frames, opts.rate
    );

    let daemon = spawn(
        &["daemon", "--json", "--quiet", "--service-prefix", &prefix],
        &model_dir,
    );
    let stop = Arc::new(AtomicBool::new(false));
    let daemon_rss = watch_rss(daemon.id(), stop.clone());
    let (frames, rate) = (opts.frames.to_string(), opts.rate.to_string());
    let publisher = spawn(
        &[
            "publish",
            "--json",
            "--service-prefix",
            &prefix,
            "--frames",
            &frames,
            "--rate",
            &rate,
        ],
        &model_dir,
    );
    let publisher_rss = watch_rss(publisher.id(), stop.clone());
    let started = Instant::now();
    let p = json_of(publisher, "publisher");
    let wall = started.elapsed();
    let kill = Command::new("kill")
        .args(["-TERM", &daemon.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    // Let the samplers see the final state before the daemon is gone.
    stop.store(true, Ordering::Release);
    let daemon_mem = daemon_rss.join().unwrap();
    let publisher_mem = publisher_rss.join().unwrap();
    let d = json_of(daemon, "daemon");
    let _ = std::fs::remove_dir_all(&dir);

    let period_us = 1e6 / opts.rate;
    println!(
        "  wall time {:.1} s, frame period {period_us:.0} us",
        wall.as_secs_f64()
    );
    println!(
        "  frames {} decisions {} rejected {} skipped (daemon) {} deadline misses {} late actions {}",
        p["frames"],
        p["decisions"],
        p["rejected"],
        d["skipped"],
        p["deadline_misses"],
        p["late_actions"]
    );
    latency_row("transport (daemon)", &d["transport_us"], period_us);
    latency_row(
        "frame->decision (daemon)",
        &d["frame_to_decision_us"],
        period_us,
    );
    latency_row("frame->decision (publisher)", &p["latency_us"], period_us);
    latency_row("inference", &d["inference_us"], period_us);
    println!(
        "  synaptic ops per frame {:.0}",
        d["sops_per_frame"].as_f64().unwrap_or(0.0)
    );
    mem_row("daemon RSS", daemon_mem);
    mem_row("publisher RSS", publisher_mem);
}
