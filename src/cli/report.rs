//! `spikedrive report`: drives the model in the closed loop (daemon + publisher, recording the frames),
//! then runs the recorded frames through a fresh engine for per-layer op counts and writes
//! `report.json` (for tools) and `report.svg` + `report.png` (for people): latency percentiles, deadline misses, mean
//! per-layer synaptic ops / MACs / spikes / firing rates, and the 45 nm energy estimate next to the same
//! network run densely as an ANN. It also times the recorded frames back to back (the hot loop) and
//! prints the daemon's inference time at the drive's rate against it: the cold-frame penalty.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;
use spikedrive_daemon::serve::Policy;
use spikedrive_daemon::{DaemonSummary, EnginePolicy};
use spikedrive_engine::{Energy, Engine, FrameInput, OpCounts};
use spikedrive_ipc::frame::SensorFrame;
use spikedrive_ipc::host;
use spikedrive_ipc::monotonic_ns;
use spikedrive_ipc::stats::{Histogram, LatencySummary};
use spikedrive_model::Model;
use spikedrive_plot::{BarGroup, Bars, Figure, GREY, Panel, PanelKind, palette};

use super::publish::DriveArgs;
use spikedrive_drive::DriveSummary;
use spikedrive_drive::recording::Replay;
use spikedrive_files::write_file;

/// Arguments of `spikedrive report`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// Model folder (default: the shipped model, embedded in the binary).
    #[arg(long)]
    pub(crate) model: Option<PathBuf>,
    /// Folder for report.json, report.svg, report.png and the recorded drive (created if missing).
    #[arg(long, default_value = "report")]
    pub(crate) out: PathBuf,
    #[command(flatten)]
    pub(crate) drive: DriveArgs,
    #[command(flatten)]
    pub(crate) serve: super::daemon::ServeArgs,
}

/// Recorded frames the hot loop times (the first ones of the drive; ~110 KB each in memory).
const HOT_LOOP_FRAMES: usize = 500;
/// Timed passes of the hot loop over its frames, after one untimed pass.
const HOT_LOOP_PASSES: usize = 3;

/// One layer's mean counts per frame.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct LayerRow {
    pub(crate) name: String,
    pub(crate) input_events: f64,
    pub(crate) synaptic_ops: f64,
    pub(crate) macs: f64,
    pub(crate) neuron_updates: f64,
    pub(crate) spikes: f64,
    pub(crate) firing_rate: f64,
    pub(crate) dense_macs: u64,
}

/// What `report.json` holds.
#[derive(Serialize)]
pub(crate) struct Report<'a> {
    pub(crate) model: String,
    pub(crate) variant: String,
    pub(crate) drive: &'a DriveSummary,
    pub(crate) daemon: &'a DaemonSummary,
    /// Frames replayed through the engine for the op counts.
    pub(crate) frames_counted: u64,
    pub(crate) layers: Vec<LayerRow>,
    /// Mean per frame, all layers.
    pub(crate) synaptic_ops_per_frame: f64,
    pub(crate) macs_per_frame: f64,
    pub(crate) dense_macs_per_frame: u64,
    /// Mean energy per frame [pJ] and the dense-ANN / event-driven ratio at the constants of the
    /// model's arithmetic (`arithmetic`: fp32, or int8 for a quantized model).
    pub(crate) energy_pj: Energy,
    pub(crate) ann_to_snn_energy_ratio: f64,
    pub(crate) arithmetic: &'static str,
    /// The policy's time per frame on the recorded frames back to back [µs] (the daemon's
    /// `inference_us` measures the same call at the drive's rate).
    pub(crate) hot_loop_inference_us: LatencySummary,
    /// The CPU the hot loop ran on: the daemon's serving thread's (`None` where the OS did not
    /// say which that was).
    pub(crate) hot_loop_cpu: Option<usize>,
    /// The daemon's inference p50 and p99 over the hot loop's: the cold-frame penalty.
    pub(crate) cold_to_hot_p50: f64,
    pub(crate) cold_to_hot_p99: f64,
}

impl Report<'_> {
    /// (event-driven, dense ANN) energy per frame [pJ] at the constants of `arithmetic`.
    fn headline_pj(&self) -> (f64, f64) {
        let e = &self.energy_pj;
        if self.arithmetic == "int8" {
            (e.int8_pj, e.ann_int8_pj)
        } else {
            (e.fp32_pj, e.ann_fp32_pj)
        }
    }
}

/// Times the policy's decision on the first [`HOT_LOOP_FRAMES`] recorded frames, back to back, as
/// the daemon times it (the same `Policy::decide` call on the same frames), over
/// [`HOT_LOOP_PASSES`] passes after one untimed pass. It runs on the calling thread, the
/// publisher's, so under `--realtime` it is SCHED_FIFO like the daemon's serving thread, pinned for
/// the while to `cpu`, the core the daemon served on: the two CPUs of a host need not be equally
/// fast, nor their caches equally shared.
fn hot_loop(model: &Model, recording: &Path, cpu: Option<usize>) -> anyhow::Result<LatencySummary> {
    let mut replay = Replay::open(recording)?;
    let mut frames = Vec::new();
    loop {
        let mut frame = SensorFrame::boxed_zeroed();
        if frames.len() == HOT_LOOP_FRAMES || !replay.next_into(&mut frame)? {
            break;
        }
        frames.push(frame);
    }
    let mut policy = EnginePolicy::new(model)?;
    let mut times = Histogram::default();
    let cpus = match cpu {
        Some(cpu) => {
            host::check_cpu(cpu).context("the hot loop on the daemon's CPU")?;
            vec![cpu]
        }
        None => host::allowed_cpus()?,
    };
    let passes = || -> anyhow::Result<()> {
        for pass in 0..=HOT_LOOP_PASSES {
            for frame in &frames {
                let start = monotonic_ns();
                std::hint::black_box(policy.decide(frame)?);
                if pass > 0 {
                    times.record(monotonic_ns() - start);
                }
            }
        }
        Ok(())
    };
    host::with_thread_cpus(&cpus, passes)??;
    Ok(times.summary_us())
}

/// Replays every frame of `recording` through an engine for `model`; mean per-layer counts.
fn count_layers(
    model: &Model,
    recording: &Path,
) -> anyhow::Result<(u64, Vec<LayerRow>, OpCounts, u64)> {
    let mut engine = Engine::new(model)?;
    let mut replay = Replay::open(recording)?;
    let mut frame = SensorFrame::boxed_zeroed();
    let mut sums: Vec<(String, [f64; 6], u64)> = Vec::new();
    let (mut n, mut total, mut dense) = (0u64, OpCounts::default(), 0u64);
    while replay.next_into(&mut frame)? {
        let input = FrameInput {
            bev: frame.bev(),
            pseudo: frame.pseudo(),
            seed: frame.header.frame_id,
        };
        let inference = engine.infer(&input)?;
        if sums.is_empty() {
            sums = inference
                .layers
                .iter()
                .map(|l| (l.name.clone(), [0.0; 6], l.dense_macs))
                .collect();
        }
        for (sum, layer) in sums.iter_mut().zip(&inference.layers) {
            let c = &layer.counts;
            let values = [
                c.input_events,
                c.synaptic_ops,
                c.macs,
                c.neuron_updates,
                c.spikes,
            ]
            .map(|v| v as f64);
            for (s, v) in sum
                .1
                .iter_mut()
                .zip(values.iter().chain([layer.firing_rate].iter()))
            {
                *s += v;
            }
        }
        total.add(&inference.total);
        dense = inference.dense_macs;
        n += 1;
    }
    anyhow::ensure!(n > 0, "the drive recorded no frames to count");
    let mean = |v: f64| v / n as f64;
    let rows = sums
        .into_iter()
        .map(|(name, s, dense_macs)| LayerRow {
            name,
            input_events: mean(s[0]),
            synaptic_ops: mean(s[1]),
            macs: mean(s[2]),
            neuron_updates: mean(s[3]),
            spikes: mean(s[4]),
            firing_rate: mean(s[5]),
            dense_macs,
        })
        .collect();
    Ok((n, rows, total, dense))
}

/// The picture: text lines (latency, misses, energy) over per-layer bars on a log scale of ops per
/// frame: synaptic ops (event-driven), MACs, and the dense-ANN MACs of the same layer.
pub(crate) fn figure(report: &Report) -> Figure {
    let d = report.drive;
    let notes = vec![
        format!(
            "frames {}  decisions {}  rejected {}  skipped {}  deadline misses {}",
            d.counts.frames,
            d.counts.decisions,
            d.counts.rejected,
            d.counts.skipped,
            d.counts.deadline_misses
        ),
        format!(
            "frame->decision p50 {:.0} us  p99 {:.0} us  max {:.0} us;  inference p50 {:.0} us  p99 {:.0} us",
            d.latency_us.p50,
            d.latency_us.p99,
            d.latency_us.max,
            report.daemon.inference_us.p50,
            report.daemon.inference_us.p99
        ),
        format!(
            "hot loop (same frames back to back) p50 {:.0} us  p99 {:.0} us;  daemon / hot loop: p50 {:.2}x  p99 {:.2}x",
            report.hot_loop_inference_us.p50,
            report.hot_loop_inference_us.p99,
            report.cold_to_hot_p50,
            report.cold_to_hot_p99
        ),
        format!(
            "per frame: {:.0} synaptic ops, {:.0} MACs (dense ANN {} MACs)",
            report.synaptic_ops_per_frame, report.macs_per_frame, report.dense_macs_per_frame
        ),
        format!(
            "energy per frame (45 nm {}): {:.1} nJ event-driven vs {:.1} nJ dense ANN = {:.1}x",
            report.arithmetic,
            report.headline_pj().0 / 1000.0,
            report.headline_pj().1 / 1000.0,
            report.ann_to_snn_energy_ratio
        ),
    ];
    let group = |label: &str, colour, value: fn(&LayerRow) -> f64| BarGroup {
        label: label.into(),
        colour,
        values: report.layers.iter().map(value).collect(),
        intervals: vec![],
        dots: vec![],
    };
    let bars = Bars {
        categories: report.layers.iter().map(|l| l.name.clone()).collect(),
        log: true,
        range: None,
        groups: vec![
            group("synaptic ops", palette(0), |l| l.synaptic_ops),
            group("MACs", palette(1), |l| l.macs),
            group("dense ANN MACs", GREY, |l| l.dense_macs as f64),
        ],
    };
    Figure {
        title: format!("spikedrive report: {} ({})", report.model, report.variant),
        notes,
        width: 900,
        panels: vec![Panel {
            height: 60 + 30 * report.layers.len() as u32,
            x_label: "mean per frame (log scale)".into(),
            y_label: "layer".into(),
            kind: PanelKind::Bars(bars),
        }],
    }
}

pub(crate) fn run(args: Args) -> anyhow::Result<()> {
    args.serve.check_cpu()?;
    super::daemon::quiet_iceoryx();
    let (model, dir) = super::daemon::load_model(args.model.as_deref())?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut drive = args.drive.clone();
    let recording = args.out.join("drive.rec");
    drive.record = Some(recording.clone());
    let (summary, daemon) = super::drive::closed_loop(
        &model,
        &dir,
        &drive,
        args.serve,
        super::publish::show_status,
    )?;
    super::publish::end_status();
    let (n, layers, total, dense) = count_layers(&model, &recording)?;
    let hot = hot_loop(&model, &recording, daemon.serving_cpu)?;
    let ratio = |daemon: f64, hot: f64| if hot > 0.0 { daemon / hot } else { 0.0 };
    let mean = |v: u64| v as f64 / n as f64;
    let per_frame = OpCounts {
        synaptic_ops: total.synaptic_ops / n,
        macs: total.macs / n,
        ..OpCounts::default()
    };
    let energy = Energy::estimate(&per_frame, dense);
    // A quantized model runs in integers: its estimate uses the int8 constants.
    let arithmetic = if model.quantized().is_some() {
        "int8"
    } else {
        "fp32"
    };
    let mut report = Report {
        model: dir.clone(),
        variant: format!("{:?}", model.variant()),
        drive: &summary,
        daemon: &daemon,
        frames_counted: n,
        layers,
        synaptic_ops_per_frame: mean(total.synaptic_ops),
        macs_per_frame: mean(total.macs),
        dense_macs_per_frame: dense,
        ann_to_snn_energy_ratio: 0.0,
        energy_pj: energy,
        arithmetic,
        cold_to_hot_p50: ratio(daemon.inference_us.p50, hot.p50),
        cold_to_hot_p99: ratio(daemon.inference_us.p99, hot.p99),
        hot_loop_inference_us: hot,
        hot_loop_cpu: daemon.serving_cpu,
    };
    let (snn, ann) = report.headline_pj();
    report.ann_to_snn_energy_ratio = if snn > 0.0 { ann / snn } else { 0.0 };
    let json = serde_json::to_string_pretty(&report)?;
    write_file(&args.out.join("report.json"), json.as_bytes())?;
    for (extension, bytes) in figure(&report).render()? {
        write_file(&args.out.join("report").with_extension(extension), &bytes)?;
    }
    if args.drive.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        super::publish::print_summary(&summary);
        println!(
            "report: {n} frames counted, {:.0} synaptic ops + {:.0} MACs per frame, energy {:.1}x below the dense ANN; wrote {}",
            report.synaptic_ops_per_frame,
            report.macs_per_frame,
            report.ann_to_snn_energy_ratio,
            args.out.join("report.{json,svg,png}").display()
        );
        let cpu = report
            .hot_loop_cpu
            .map_or("unknown".into(), |c| c.to_string());
        println!(
            "inference: daemon at {} Hz p50 {:.0} us p99 {:.0} us; hot loop on the same frames and CPU ({cpu}) p50 {:.0} us p99 {:.0} us; daemon / hot loop p50 {:.2}x p99 {:.2}x",
            args.drive.rate,
            report.daemon.inference_us.p50,
            report.daemon.inference_us.p99,
            report.hot_loop_inference_us.p50,
            report.hot_loop_inference_us.p99,
            report.cold_to_hot_p50,
            report.cold_to_hot_p99
        );
        let gap = &report.daemon.warm_to_frame_us;
        if gap.count > 0 {
            println!(
                "warming -> frame arrival (the caches cool in between): p50 {:.0} us p99 {:.0} us over {} frames",
                gap.p50, gap.p99, gap.count
            );
        }
        super::daemon::print_core_use(report.daemon);
    }
    Ok(())
}
