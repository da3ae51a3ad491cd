//! Deployment benchmark with real processes: `spikedrive daemon` on the shipped model (or, with
//! `--paper`, a paper-preset `fuzzy` model with random weights at the init gain, so sizes and sparsity are
//! realistic) and `spikedrive publish` driving the native highway-v0 at a fixed rate, both in real-time
//! mode (`--realtime`: SCHED_FIFO and locked memory; `--no-realtime` runs them at normal priority), while
//! this process watches the decision channel. Reports transport and frame-to-decision latency
//! percentiles (daemon and publisher views), deadline misses (goal: none at 10 Hz) with the p99's ratio
//! to the frame period, where the slowest frames spent their time, the page faults and preemptions of
//! both time-critical threads, and each process's resident memory after its warm-up frames, at its last
//! sample and at its peak, with the last/warm-up ratio (goal: no growth). The load average and the
//! hypervisor's steal time are printed because the machine may be shared.
//!
//! `cargo bench --bench daemon` runs the short benchmark (1000 frames at 50 Hz);
//! `cargo bench --bench daemon -- --long` runs the deployment one: 6000 frames at 10 Hz (10 minutes);
//! `-- --frames N --rate HZ` sets both explicitly; `-- --no-levers` runs the daemon with `--no-warm
//! --no-spin` (runtime/daemon/src/anticipate.rs). Not part of CI.

#[path = "common/bench.rs"]
mod bench;
#[path = "../tests/common/process.rs"]
mod process;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use bench::load_average;
use process::{Monitor, Watched, finish_within, signal, spawn};
use serde_json::Value;
use spikedrive_ipc::decision::DecisionStatus;
use spikedrive_ipc::services::ServiceNames;
use spikedrive_model::{Model, Preset, Variant};

/// SCHED_FIFO priority both processes ask for (the CLI's default).
const PRIORITY: &str = "50";
/// How many of the slowest frames are broken down.
const SLOWEST: usize = 5;
/// Time a process may take beyond the drive itself to start and to report.
const GRACE: Duration = Duration::from_secs(120);

/// Deployment benchmark with real processes: `spikedrive daemon` and `spikedrive publish` at a
/// fixed frame rate, watched from the decision channel.
#[derive(clap::Parser)]
#[command(after_help = "Not part of CI. Example: cargo bench --bench daemon -- --long --paper")]
struct Args {
    /// The deployment run: 6000 frames at 10 Hz (10 minutes), unless --frames or --rate say
    /// otherwise (default: 1000 frames at 50 Hz).
    #[arg(long)]
    long: bool,
    /// Frames to drive.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    frames: Option<u64>,
    /// Frames per second.
    #[arg(long, value_parser = bench::positive_f64)]
    rate: Option<f64>,
    /// A paper-preset `fuzzy` model with random weights at the init gain instead of the shipped one.
    #[arg(long)]
    paper: bool,
    /// Both processes at normal priority instead of `--realtime`.
    #[arg(long)]
    no_realtime: bool,
    /// The daemon without its levers (`--no-warm --no-spin`).
    #[arg(long)]
    no_levers: bool,
    #[command(flatten)]
    cargo: bench::CargoBench,
}

struct Options {
    frames: u64,
    rate: f64,
    paper: bool,
    realtime: bool,
    levers: bool,
}

/// The command line with `--long`'s and the short run's defaults resolved.
fn options() -> Options {
    let a = <Args as clap::Parser>::parse();
    let (frames, rate) = if a.long { (6000, 10.0) } else { (1000, 50.0) };
    Options {
        frames: a.frames.unwrap_or(frames),
        rate: a.rate.unwrap_or(rate),
        paper: a.paper,
        realtime: !a.no_realtime,
        levers: !a.no_levers,
    }
}

/// Time the hypervisor ran something else on this VM's CPUs so far, summed over CPUs [ms]: the part
/// of a latency tail nothing inside the guest can prevent.
fn steal_ms() -> f64 {
    let text = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    // First line: "cpu user nice system idle iowait irq softirq steal ...", in clock ticks.
    let ticks: f64 = text
        .split_whitespace()
        .nth(8)
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0);
    // SAFETY: sysconf only reads a constant.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    ticks * 1000.0 / hz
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

fn realtime_row(name: &str, summary: &Value) {
    let r = &summary["realtime"];
    if r.is_null() {
        println!("  {name:<28} normal scheduling, memory not locked");
        return;
    }
    println!(
        "  {name:<28} SCHED_FIFO {} {}, memory {}{}",
        r["priority"],
        if r["fifo"] == true {
            "granted"
        } else {
            "REFUSED"
        },
        if r["memory_locked"] == true {
            "locked"
        } else {
            "NOT locked"
        },
        r["refused"]
            .as_array()
            .map(|v| v.iter().map(|e| format!("; {e}")).collect::<String>())
            .unwrap_or_default()
    );
}

fn usage_row(name: &str, summary: &Value) {
    let u = &summary["thread_usage"];
    println!(
        "  {name:<28} page faults {} minor + {} major, involuntary context switches {}",
        u["minor_faults"], u["major_faults"], u["involuntary_switches"]
    );
}

fn memory_row(name: &str, summary: &Value) {
    let m = &summary["memory"];
    let kib = |k: &str| m[k].as_u64();
    match (kib("after_warmup_kib"), kib("last_kib"), kib("peak_kib")) {
        (Some(a), Some(b), Some(peak)) => println!(
            "  {name:<28} after warm-up {a:>8} KiB  last {b:>8} KiB  peak {peak:>8} KiB   last/warm-up {:.4}",
            b as f64 / a as f64
        ),
        _ => println!("  {name:<28} (too few frames for the after-warm-up sample): {m}"),
    }
}

/// The frames with the longest capture-to-decision time, and where that time went, from the stamps
/// every decision carries (all CLOCK_MONOTONIC, shared by the three processes).
fn slowest_frames(watched: &Watched) {
    let mut ok: Vec<_> = watched
        .decisions
        .iter()
        .zip(&watched.arrived_ns)
        .filter(|(d, _)| d.decoded_status() == Some(DecisionStatus::Ok))
        .collect();
    ok.sort_by_key(|(d, _)| std::cmp::Reverse(d.decide_ns.saturating_sub(d.capture_ns)));
    println!(
        "  slowest frames [us]: capture->decision = render + transport + wait + inference; then ->monitor"
    );
    let us = |ns: u64| ns as f64 / 1000.0;
    for (d, arrived) in ok.iter().take(SLOWEST) {
        let waited = d
            .decide_ns
            .saturating_sub(d.receive_ns)
            .saturating_sub(d.inference_ns);
        println!(
            "    frame {:>5}: {:>8.1} = {:>6.1} + {:>6.1} + {:>6.1} + {:>8.1}; +{:.1}",
            d.frame_id,
            us(d.decide_ns.saturating_sub(d.capture_ns)),
            us(d.publish_ns.saturating_sub(d.capture_ns)),
            us(d.receive_ns.saturating_sub(d.publish_ns)),
            us(waited),
            us(d.inference_ns),
            us(arrived.saturating_sub(d.decide_ns)),
        );
    }
}

fn main() {
    let opts = options();
    let dir: PathBuf =
        std::env::temp_dir().join(format!("spikedrive-bench-daemon-{}", std::process::id()));
    let model_dir = opts.paper.then(|| {
        let path = dir.join("model");
        let preset = Preset::by_name("paper").unwrap();
        let model = Model::random(Variant::Fuzzy, &preset, 0).unwrap();
        model.save(&path).unwrap();
        path
    });
    let model_label = if opts.paper {
        "paper preset fuzzy model (random weights)"
    } else {
        "shipped model (models/default)"
    };
    let realtime_flag = format!("--realtime={PRIORITY}");
    let mode: &[&str] = if opts.realtime {
        &[&realtime_flag]
    } else {
        &[]
    };
    println!(
        "daemon benchmark: {} frames at {} Hz, {model_label}, native highway-v0, {}, {}; load average {}",
        opts.frames,
        opts.rate,
        if opts.levers {
            "daemon levers on (default)"
        } else {
            "daemon levers off (--no-warm --no-spin)"
        },
        if opts.realtime {
            "real-time mode (--realtime: SCHED_FIFO + mlockall)"
        } else {
            "normal scheduling (--no-realtime)"
        },
        load_average()
    );

    let prefix = format!("spikedrive-bench/{}", std::process::id());
    let monitor = Monitor::new(&ServiceNames::new(&prefix).unwrap(), GRACE);
    let levers: &[&str] = if opts.levers {
        &[]
    } else {
        &["--no-warm", "--no-spin"]
    };
    let daemon = spawn(
        "daemon",
        model_dir.as_deref(),
        &prefix,
        &[&["--quiet"], mode, levers].concat(),
    );
    let (frames, rate) = (opts.frames.to_string(), opts.rate.to_string());
    let publisher = spawn(
        "publish",
        model_dir.as_deref(),
        &prefix,
        &[&["--frames", &frames, "--rate", &rate], mode].concat(),
    );
    let started = Instant::now();
    let steal_before = steal_ms();
    let drive = Duration::from_secs_f64(opts.frames as f64 / opts.rate);
    let p = finish_within(publisher, "publisher", drive + GRACE);
    let wall = started.elapsed();
    signal(&daemon, "-TERM");
    let d = finish_within(daemon, "daemon", GRACE);
    let watched = monitor.stop();
    let _ = std::fs::remove_dir_all(&dir);

    let period_us = 1e6 / opts.rate;
    println!(
        "  wall time {:.1} s, frame period {period_us:.0} us, load average at the end {}, vCPU steal {:.0} ms",
        wall.as_secs_f64(),
        load_average(),
        steal_ms() - steal_before
    );
    realtime_row("daemon", &d);
    realtime_row("publisher", &p);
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
        "  synaptic ops per frame {:.0}, daemon warm-up {:.0} us",
        d["sops_per_frame"].as_f64().unwrap_or(0.0),
        d["warm_up_us"].as_f64().unwrap_or(0.0)
    );
    slowest_frames(&watched);
    usage_row("daemon serving thread", &d);
    usage_row("publisher thread", &p);
    memory_row("daemon RSS", &d);
    memory_row("publisher RSS", &p);
}
