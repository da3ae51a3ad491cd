//! `spikedrive publish`: the zero-copy sensor publisher. Runs the native highway-v0 simulator on the frame
//! clock (or replays a recording), renders each frame straight into a loaned iceoryx2 sample and applies
//! the daemon's decisions at the model's policy frequency.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use spikedrive_ipc::frame::SensorGeometry;
use spikedrive_ipc::services::{DEFAULT_PREFIX, ServiceNames};
use spikedrive_model::Model;

use super::daemon::{RealtimeArgs, print_memory};
use spikedrive_drive::recording::Replay;
use spikedrive_drive::sim::Simulation;
use spikedrive_drive::{DriveSummary, Publisher, PublisherConfig, Source, Status};

/// Frame rate of the on-board sensors [Hz] (paper §III: "around 10 Hz"; docs/architecture.md §2).
pub(crate) const DEFAULT_RATE: f64 = 10.0;
/// Longest wait for one decision in `--lockstep` mode.
const LOCKSTEP_TIMEOUT: Duration = Duration::from_secs(10);

/// Options shared by `publish` and `drive`.
#[derive(clap::Args, Clone)]
pub(crate) struct DriveArgs {
    /// Frames per second (wall clock).
    #[arg(long, default_value_t = DEFAULT_RATE, value_parser = positive_rate)]
    pub(crate) rate: f64,
    /// Stop after this many frames (default: until SIGINT/SIGTERM or the end of a replay).
    #[arg(long)]
    pub(crate) frames: Option<u64>,
    /// Seed of the first episode; episode e uses seed + e.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Number of other vehicles (highway-v0: 50).
    #[arg(long)]
    pub(crate) vehicles: Option<usize>,
    /// Wait for each frame's decision (up to 10 s) before sending the next (deterministic closed loop
    /// even when inference is slower than the frame period).
    #[arg(long)]
    pub(crate) lockstep: bool,
    /// Record every published frame to FILE (written atomically when the drive ends).
    #[arg(long, value_name = "FILE")]
    pub(crate) record: Option<PathBuf>,
    /// Replay a recorded drive instead of running the simulator (decisions are booked, not applied).
    #[arg(long, value_name = "FILE", conflicts_with_all = ["record", "seed", "vehicles"])]
    pub(crate) replay: Option<PathBuf>,
    /// Prefix of the iceoryx2 service names (`<prefix>/frames`, `<prefix>/decisions`).
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub(crate) service_prefix: String,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub(crate) json: bool,
    #[command(flatten)]
    pub(crate) realtime: RealtimeArgs,
}

fn positive_rate(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= 10_000.0 => Ok(v),
        _ => Err(format!("{s:?} is not a frame rate in (0, 10000] Hz")),
    }
}

/// Arguments of `spikedrive publish`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// Model being driven: its sensor geometry and policy frequency shape the frames (default: the
    /// shipped model in models/default).
    #[arg(long)]
    pub(crate) model: Option<PathBuf>,
    /// Seconds to wait for a daemon to subscribe before the first frame (0: do not wait).
    #[arg(long, default_value_t = 30.0)]
    pub(crate) wait_daemon: f64,
    /// Do not print the live status line.
    #[arg(long)]
    pub(crate) quiet: bool,
    #[command(flatten)]
    pub(crate) drive: DriveArgs,
}

/// Builds the publisher for a model's geometry and policy frequency.
pub(crate) fn build_publisher(
    model: &Model,
    args: &DriveArgs,
    wait_for_daemon: Duration,
) -> anyhow::Result<Publisher> {
    let geometry = SensorGeometry::of_model(&model.manifest().sensors)?;
    let source = match &args.replay {
        Some(path) => Source::Replay(Replay::open(path)?),
        None => {
            let mut config = spikedrive_scene::highway_config(model.manifest().policy_frequency)?;
            if let Some(n) = args.vehicles {
                config.vehicles_count = n;
            }
            Source::Sim(Box::new(Simulation::new(
                config,
                &model.manifest().sensors,
                args.rate,
                args.seed,
            )?))
        }
    };
    let config = PublisherConfig {
        names: ServiceNames::new(&args.service_prefix)?,
        node_name: "spikedrive-publisher".into(),
        rate: args.rate,
        frames: args.frames,
        lockstep: args.lockstep.then_some(LOCKSTEP_TIMEOUT),
        wait_for_daemon,
        record: args.record.clone(),
        realtime: args.realtime.realtime,
    };
    Publisher::new(config, source, geometry)
}

/// Frames between two status lines when stderr is not a terminal (10 s at 10 Hz).
const LOG_EVERY: u64 = 100;

/// Shows the live status of `publish`, `drive` and `report` on stderr: rewritten in place on a
/// terminal, one line every [`LOG_EVERY`] frames otherwise, so logs and pipes get whole lines.
pub(crate) fn show_status(s: &Status) {
    if std::io::stderr().is_terminal() {
        eprint!("\r{}", status_line(s));
    } else if s.frame.is_multiple_of(LOG_EVERY) {
        eprintln!("{}", status_line(s));
    }
}

/// Ends the status shown by [`show_status`] (the line a terminal was rewriting).
pub(crate) fn end_status() {
    if std::io::stderr().is_terminal() {
        eprintln!();
    }
}

/// One status line: frame, episode, action, speed, reward, latency, synaptic ops, misses.
fn status_line(s: &Status) -> String {
    let c = s.summary;
    let action = s.action.map_or("-", |a| a.name());
    let reward = s
        .reward
        .map_or("     -".to_string(), |r| format!("{r:6.3}"));
    format!(
        "frame {:>6} ep {:>3} action {:<10} speed {:5.1} m/s reward {reward} latency p50 {:>8.1} us p99 {:>8.1} us sops/frame {:>10.0} miss {}",
        s.frame,
        s.episode,
        action,
        s.speed,
        c.latency.quantile(0.5) as f64 / 1000.0,
        c.latency.quantile(0.99) as f64 / 1000.0,
        c.sops_per_frame(),
        c.counts.deadline_misses,
    )
}

/// Prints a drive summary for people.
pub(crate) fn print_summary(s: &DriveSummary) {
    let c = &s.counts;
    println!(
        "drive: {} frames, {} decisions, {} rejected, {} skipped, {} deadline misses, {} late actions",
        c.frames, c.decisions, c.rejected, c.skipped, c.deadline_misses, c.late_actions
    );
    let l = &s.latency_us;
    println!(
        "  frame->decision p50 {:.1} us  p99 {:.1} us  max {:.1} us",
        l.p50, l.p99, l.max
    );
    let t = &s.tick_to_send_us;
    println!(
        "  tick->send p50 {:.1} us  p99 {:.1} us  max {:.1} us (wake-up, simulator step, rendering)",
        t.p50, t.p99, t.max
    );
    println!("  synaptic ops per frame: {:.0}", s.sops_per_frame);
    match s.mean_return {
        Some(r) => println!("  episodes: {} completed, mean return {r:.3}", s.episodes),
        None => println!(
            "  episodes: none completed (running return {:.3})",
            s.running_return
        ),
    }
    if let Some(n) = s.recorded {
        println!("  recorded {n} frames");
    }
    print_memory("publisher", &s.memory);
}

pub(crate) fn run(args: Args) -> anyhow::Result<()> {
    super::daemon::quiet_iceoryx();
    let (model, dir) = super::daemon::load_model(args.model.as_deref())?;
    let wait = Duration::try_from_secs_f64(args.wait_daemon)
        .context("--wait-daemon must be >= 0 seconds")?;
    let publisher = build_publisher(&model, &args.drive, wait)
        .with_context(|| format!("cannot publish frames for the model {dir}"))?;
    let quiet = args.quiet || args.drive.json;
    let summary = publisher.run(|s| {
        if !quiet {
            show_status(s);
        }
    })?;
    if !quiet {
        end_status();
    }
    if args.drive.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print_summary(&summary);
    }
    Ok(())
}
