//! `spikedrive daemon`: the on-board inference daemon. Loads a model, then serves frames from the
//! publisher until SIGINT/SIGTERM (or `--frames N`), printing a summary at the end. Also home of the
//! model-resolution rules the publisher and `drive` share.

use std::path::{Path, PathBuf};

use anyhow::Context;
use spikedrive_daemon::EnginePolicy;
use spikedrive_daemon::anticipate::{DEFAULT_LEAD_US, DEFAULT_WARM_FOR_US, DEFAULT_WARM_PASSES};
use spikedrive_daemon::{Anticipation, Daemon, DaemonConfig, DaemonSummary, LeadBy};
use spikedrive_ipc::host::{MEMORY_WARMUP_FRAMES, MemoryUse};
use spikedrive_ipc::services::{DEFAULT_PREFIX, ServiceNames};
use spikedrive_model::Model;

/// The shipped default model, `models/default/` (its README says how it was trained), embedded in the
/// binary so that it drives from anywhere.
const SHIPPED_MANIFEST: &[u8] = include_bytes!("../../models/default/manifest.json");
const SHIPPED_TENSORS: &[u8] = include_bytes!("../../models/default/model.safetensors");
/// How the embedded model is named in messages and summaries.
pub(crate) const SHIPPED_LABEL: &str = "models/default (embedded)";

/// Loads the model folder `dir`, or the embedded shipped model when `dir` is `None`; returns the model
/// and a label for messages (the folder, or [`SHIPPED_LABEL`]).
pub(crate) fn load_model(dir: Option<&Path>) -> anyhow::Result<(Model, String)> {
    match dir {
        Some(dir) => {
            let model = Model::load(dir).with_context(|| {
                format!(
                    "cannot load the model in {} (create one with `spikedrive init-model` or `spikedrive train`)",
                    dir.display()
                )
            })?;
            Ok((model, dir.display().to_string()))
        }
        None => {
            let model = Model::from_bytes(SHIPPED_MANIFEST, SHIPPED_TENSORS)
                .context("the embedded shipped model is invalid")?;
            Ok((model, SHIPPED_LABEL.to_string()))
        }
    }
}

/// Silences iceoryx2's per-process "no config file" warning unless IOX2_LOG_LEVEL asks for more.
pub(crate) fn quiet_iceoryx() {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
}

/// SCHED_FIFO priority `--realtime` without a value asks for: the middle of Linux's 1..=99 (where
/// threaded interrupt handlers run too), leaving room above for whatever must preempt the daemon.
const DEFAULT_PRIORITY: &str = "50";

/// The real-time option of `daemon`, `publish`, `drive` and `report`.
#[derive(clap::Args, Clone, Copy, Debug, Default)]
pub(crate) struct RealtimeArgs {
    /// Real-time mode, as on-board software runs: after warm-up, lock all memory in RAM
    /// (mlockall(MCL_CURRENT|MCL_FUTURE): no page faults while serving) and run the time-critical
    /// thread SCHED_FIFO at PRIO (1-99, default 50), so other work on the same cores cannot delay a
    /// frame. Needs root, CAP_SYS_NICE + CAP_IPC_LOCK, or `ulimit -r PRIO` and `ulimit -l unlimited`;
    /// when the OS refuses, a warning says what is missing and the run goes on at normal priority (the
    /// JSON summary's `realtime` says what was granted).
    #[arg(
        long,
        value_name = "PRIO",
        num_args = 0..=1,
        require_equals = true,
        default_missing_value = DEFAULT_PRIORITY,
        value_parser = clap::value_parser!(i32).range(1..=99),
    )]
    pub(crate) realtime: Option<i32>,
}

/// The daemon's levers against cold frames (runtime/daemon/src/anticipate.rs), for `daemon`, `drive`
/// and `report`.
#[derive(clap::Args, Clone, Copy, Debug, Default)]
pub(crate) struct AnticipationArgs {
    /// Decisions on a copy of the last frame shortly before the next frame is due, results
    /// discarded: warming changes no decision; it brings weights and state back into the caches.
    /// At least N (more with --warm-for-ms).
    #[arg(long, value_name = "N", default_value_t = DEFAULT_WARM_PASSES)]
    pub(crate) warm_passes: u32,
    /// Warm for about this long [ms] before each frame: decisions beyond --warm-passes while the
    /// warming, at the last inference's time per decision, stays within it (0: exactly
    /// --warm-passes). The default 4 ms gives the cpu preset 8-10 decisions, the paper preset its
    /// 2; with the naps of --lead-by nap it took the cpu preset's cold frames from 1.19x to 1.07x
    /// the back-to-back time on the host measured (docs/bench/README.md, "Cold frames").
    #[arg(long, value_name = "MS", default_value_t = f64::from(DEFAULT_WARM_FOR_US) / 1000.0, value_parser = warm_ms)]
    pub(crate) warm_for_ms: f64,
    /// No warming (`--warm-passes 0`).
    #[arg(long, conflicts_with = "warm_passes")]
    pub(crate) no_warm: bool,
    /// Do not poll the frame channel in a window of a few milliseconds around the next frame's due
    /// time (sleep in the WaitSet until it arrives instead).
    #[arg(long)]
    pub(crate) no_spin: bool,
    /// Keep the core from idling for this many milliseconds before the warming starts (see
    /// --lead-by; capped to the frame period when napping, to half of it otherwise; 0: none). On
    /// the AMD EPYC VM measured, napping through the period took cold frames from 1.14x to 1.04x
    /// the back-to-back time at the paper preset and from 1.21x to 1.13x at the cpu preset, for
    /// 1-4 % more of a core (docs/bench/README.md, "Cold frames"); the summary prints the serving
    /// thread's share of a core.
    #[arg(long, value_name = "MS", default_value_t = f64::from(DEFAULT_LEAD_US) / 1000.0, value_parser = lead_ms)]
    pub(crate) lead_ms: f64,
    /// What the lead does: `nap` polls the frame channel between sleeps of 200 us (the core never
    /// idles longer, for a fraction of polling's CPU time), `warm` decides on the last frame again
    /// and again (results discarded, as warming: no decision changes), `poll` polls the frame
    /// channel without a pause. Warming and polling hold the core: about 40 % of it for 40 ms.
    #[arg(long, value_name = "HOW", default_value = "nap")]
    pub(crate) lead_by: LeadArg,
}

/// How the daemon serves, for `daemon`, `drive` and `report`: its levers against cold frames and
/// its core.
#[derive(clap::Args, Clone, Copy, Debug, Default)]
pub(crate) struct ServeArgs {
    #[command(flatten)]
    pub(crate) anticipation: AnticipationArgs,
    /// Pin the daemon's serving thread to CPU N before its warm-up, so it never migrates and its
    /// caches stay on one core between frames; with the kernel's `isolcpus=N` or a cpuset, a core
    /// nothing else runs on. N must be in the process's affinity mask (`taskset -p $$` shows it).
    /// On the 2-vCPU VM measured the scheduler kept the thread on one CPU anyway: cold frames
    /// 1.12x the back-to-back time pinned, 1.14x not (docs/bench/README.md, "Cold frames").
    /// `report` runs its hot loop on the serving thread's CPU, pinned or not.
    #[arg(long, value_name = "N")]
    pub(crate) cpu: Option<usize>,
}

impl ServeArgs {
    /// Refuses a `--cpu` outside the affinity mask, with the CPUs allowed, before anything starts
    /// (the serving thread would refuse it only after the model is loaded and the publisher of
    /// `drive` started).
    pub(crate) fn check_cpu(&self) -> anyhow::Result<()> {
        match self.cpu {
            Some(cpu) => {
                spikedrive_ipc::host::check_cpu(cpu).map_err(|e| anyhow::anyhow!("--cpu: {e}"))
            }
            None => Ok(()),
        }
    }
}

/// `--lead-by` values.
#[derive(clap::ValueEnum, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) enum LeadArg {
    /// Polling the frame channel between naps of 200 us.
    #[default]
    Nap,
    /// Decisions on the last frame.
    Warm,
    /// Polling the frame channel.
    Poll,
}

/// A `--warm-for-ms` value: 0 to 50 ms (half the 10 Hz period).
fn warm_ms(s: &str) -> Result<f64, String> {
    millis(s, 50.0)
}

/// A `--lead-ms` value: 0 to 1000 ms.
fn lead_ms(s: &str) -> Result<f64, String> {
    millis(s, 1000.0)
}

/// A number of milliseconds in 0..=`max`.
fn millis(s: &str, max: f64) -> Result<f64, String> {
    let ms: f64 = s
        .parse()
        .map_err(|e| format!("{s:?} is not a number: {e}"))?;
    if (0.0..=max).contains(&ms) {
        Ok(ms)
    } else {
        Err(format!("{ms} ms is outside 0..={max}"))
    }
}

impl AnticipationArgs {
    /// The levers these options leave on.
    pub(crate) fn levers(self) -> Anticipation {
        Anticipation {
            warm: if self.no_warm { 0 } else { self.warm_passes },
            warm_for_us: (self.warm_for_ms * 1000.0).round() as u32,
            spin: !self.no_spin,
            lead_us: (self.lead_ms * 1000.0).round() as u32,
            lead_by: match self.lead_by {
                LeadArg::Warm => LeadBy::Warm,
                LeadArg::Poll => LeadBy::Poll,
                LeadArg::Nap => LeadBy::Nap,
            },
        }
    }
}

/// Arguments of `spikedrive daemon`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// Model folder (manifest.json + model.safetensors); default: the shipped model in models/default.
    #[arg(long)]
    pub(crate) model: Option<PathBuf>,
    /// Prefix of the iceoryx2 service names (`<prefix>/frames`, `<prefix>/decisions`).
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub(crate) service_prefix: String,
    /// Exit after answering this many frames (default: run until SIGINT/SIGTERM).
    #[arg(long)]
    pub(crate) frames: Option<u64>,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub(crate) json: bool,
    /// Do not log rejected frames and new publisher streams to stderr.
    #[arg(long)]
    pub(crate) quiet: bool,
    #[command(flatten)]
    pub(crate) realtime: RealtimeArgs,
    #[command(flatten)]
    pub(crate) serve: ServeArgs,
}

/// Prints a daemon summary for people.
pub(crate) fn print_summary(s: &DaemonSummary) {
    println!(
        "daemon: {} frames, {} decisions, {} rejected, {} skipped, {} engine errors, {} publisher streams",
        s.frames, s.decisions, s.rejected, s.skipped, s.engine_errors, s.streams
    );
    for (reason, n) in s.rejected_by_reason.iter().filter(|(_, n)| *n > 0) {
        println!("  rejected {reason}: {n}");
    }
    for (what, l) in [
        ("transport", &s.transport_us),
        ("frame->decision", &s.frame_to_decision_us),
        ("inference", &s.inference_us),
        ("warming->frame", &s.warm_to_frame_us),
    ] {
        println!(
            "  {what:<16} p50 {:>9.1} us  p90 {:>9.1} us  p99 {:>9.1} us  max {:>9.1} us",
            l.p50, l.p90, l.p99, l.max
        );
    }
    println!("  synaptic ops per frame: {:.0}", s.sops_per_frame);
    let (levers, a) = (s.anticipation, s.anticipated);
    let budget = match levers.warm_for_us {
        0 => String::new(),
        us => format!(" and more to fill {:.1} ms", f64::from(us) / 1000.0),
    };
    println!(
        "  before each frame: warming, {} decisions{budget} ({:.1} on average, before {} frames, {} frames arrived while warming), spinning {} ({} windows, {} frames caught)",
        levers.warm,
        a.warm_decisions as f64 / a.warms.max(1) as f64,
        a.warms,
        a.caught_warming,
        if levers.spin { "on" } else { "off" },
        a.spins,
        a.caught_spinning
    );
    print_core_use(s);
    print_memory("daemon", &s.memory);
}

/// Prints the serving thread's CPU time over its time serving, its CPU, and what the lead did.
pub(crate) fn print_core_use(s: &DaemonSummary) {
    let (levers, a) = (s.anticipation, s.anticipated);
    let cpu = s.thread_usage.cpu_us as f64;
    let place = match (s.pinned_cpu, s.serving_cpu) {
        (Some(pinned), _) => format!(", pinned to CPU {pinned}"),
        (None, Some(last)) => format!(", last on CPU {last}"),
        (None, None) => String::new(),
    };
    if s.serving_us > 0.0 {
        println!(
            "  daemon serving thread: {:.2} s of CPU in {:.2} s ({:.1} % of a core){place}",
            cpu / 1e6,
            s.serving_us / 1e6,
            100.0 * cpu / s.serving_us
        );
    }
    if levers.lead_us > 0 {
        let how = match levers.lead_by {
            LeadBy::Warm => format!("warming ({} decisions)", a.lead_decisions),
            LeadBy::Poll => "polling".to_string(),
            LeadBy::Nap => "napping".to_string(),
        };
        println!(
            "  lead: {:.1} ms before the warming, {how}",
            f64::from(levers.lead_us) / 1e3
        );
    }
}

/// Prints a process's resident memory after warm-up and at the last sample, and their ratio.
pub(crate) fn print_memory(who: &str, m: &MemoryUse) {
    let (Some(warm), Some(last), Some(peak)) = (m.after_warmup_kib, m.last_kib, m.peak_kib) else {
        println!("  {who} resident memory: fewer than {MEMORY_WARMUP_FRAMES} frames, not sampled");
        return;
    };
    println!(
        "  {who} resident memory after {MEMORY_WARMUP_FRAMES} frames {warm} KiB, last {last} KiB (x{:.3}), peak {peak} KiB",
        last as f64 / warm.max(1) as f64
    );
}

pub(crate) fn run(args: Args) -> anyhow::Result<()> {
    quiet_iceoryx();
    args.serve.check_cpu()?;
    let (model, dir) = load_model(args.model.as_deref())?;
    let policy = EnginePolicy::new(&model)
        .with_context(|| format!("model {dir} cannot drive the daemon"))?;
    if !args.quiet {
        eprintln!(
            "daemon: serving {} ({:?}) on {}/frames",
            dir,
            model.variant(),
            args.service_prefix
        );
    }
    let config = DaemonConfig {
        names: ServiceNames::new(&args.service_prefix)?,
        node_name: "spikedrive-daemon".into(),
        max_frames: args.frames,
        log: !args.quiet,
        shutdown: None,
        realtime: args.realtime.realtime,
        anticipation: args.serve.anticipation.levers(),
        cpu: args.serve.cpu,
    };
    let summary = Daemon::new(policy, config).run()?;
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print_summary(&summary);
    }
    Ok(())
}
