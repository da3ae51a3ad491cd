//! Latency where it counts: the daemon at its frame rate against the hot loop, and the heaviest
//! frames.
//!
//! `cold`: the daemon's loop (`spikedrive_daemon::Daemon` on its own thread; frames over real
//! iceoryx2 from this thread on a fixed clock, 10 Hz by default) serves frames in blocks
//! that rotate through its levers against cold frames (none, spin, 2 warming decisions with
//! spinning, the same after a lead: 40 ms of polling, 20 and 40 ms of napping, 20 and 40 ms of
//! warming; the default, which naps through the period and warms for 4 ms, and the default with
//! exactly 2 warming decisions or as many as fit in 2 or 8 ms;
//! `runtime/daemon/src/anticipate.rs`), with a hot loop before and after every block: the same
//! frames back to back through the same `Policy::decide` call, after [`HOT_SETTLE`] on the warm-up
//! frames (a shorter hot loop measures a core just woken from idle), on the same CPU: the serving
//! thread is pinned to it (`--cpu N`, default the last CPU allowed; the last arm, the default not
//! pinned, leaves it to the scheduler), the frames are sent from the other CPUs. Every block
//! serves the same frames; a block's first two frames (before the daemon knows the period) are not
//! counted. For each arm: the policy's time per frame, thread-CPU and wall, p50/p99/max, and its
//! p50 over the hot loop's (the cold-frame penalty; goal 1.1x at most), pooled over the run and per
//! block against the two hot loops beside it: the speed of a shared host drifts within minutes
//! (docs/bench/README.md, "Cold frames"), and the per-block ratio compares times taken seconds
//! apart. The A/A row takes the same ratio for each hot loop against the next ones before and
//! after it: how far a block ratio strays on this host when nothing differs.
//!
//! The frames are those the drive's publisher renders at the benchmark's rate, the ego under IDLE
//! (`spikedrive_drive::sim::Simulation`: consecutive frames 0.1 s of simulated time apart at 10 Hz,
//! as on board); `--recording FILE` takes them from a recorded drive instead (`spikedrive report` writes `drive.rec`, `spikedrive drive --record`),
//! skipping `--skip N` frames first: the frames a model's own driving produces.
//!
//! `heavy`: frames by content (simulator frames, uniform noise per sensor and on both, all at the
//! maximum, a checkerboard, all zero) back to back through the engine, each frame's best of
//! three passes: synaptic ops, the firing rate of all layers and times, each over the simulator
//! frames' median (the multiple of the hot-loop median a user can plan with).
//!
//! Models: the shipped one (`models/default`, `cpu` preset) and a `paper`-preset `fuzzy` model with
//! the weights of `spikedrive init-model --variant fuzzy --preset paper --seed 4` (the default
//! gain; no trained paper model exists); with `--int8` both quantized to 8 bits as
//! `spikedrive quantize --bits 8` does (`models/default-int8` for the shipped one), a quarter of
//! the weights' footprint.
//!
//! Both run in real-time mode as on board (memory locked; the daemon's serving thread and this
//! thread, which sends the frames and runs the hot loop, SCHED_FIFO at priority 50;
//! `--no-realtime` keeps the normal scheduling).
//!
//! `cargo bench --bench latency [-- cold|heavy] [--shipped|--paper] [--rounds N] [--block N]
//! [--int8] [--rate HZ] [--no-realtime] [--recording FILE [--skip N]] [--arms I,J,..] [--cpu N]`
//! (`-- --help` explains each). Not part of CI.

#[path = "common/bench.rs"]
mod bench;
#[path = "../runtime/daemon/tests/common/exchange.rs"]
mod exchange;

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bench::{Frame, host, load_average, ms, quantiles, simulator_frames, timed};
use spikedrive_daemon::anticipate::AnticipationCounts;
use spikedrive_daemon::serve::{Policy, PolicyOutput};
use spikedrive_daemon::{Anticipation, Daemon, DaemonConfig, EnginePolicy, LeadBy};
use spikedrive_drive::recording::Replay;
use spikedrive_drive::sim::Simulation;
use spikedrive_engine::{Engine, EngineError, FrameInput};
use spikedrive_ipc::frame::{SensorFrame, SensorGeometry};
use spikedrive_ipc::host as cpu;
use spikedrive_ipc::services::{self, ServiceNames};
use spikedrive_model::{Granularity, Model, Preset, Variant};
use spikedrive_scene::highway_config;

/// SCHED_FIFO priority of the daemon's and this thread (the CLI's default).
const PRIORITY: i32 = 50;
/// Frames a block's daemon serves before the counted ones: the period is known from the second on.
const UNCOUNTED: u64 = 2;
/// How long the hot loop runs on the daemon's warm-up frames before its timed passes. The thread
/// slept through the daemon block before; on the host measured the engine runs slower after idling
/// until it has been busy for tens of milliseconds (docs/bench/README.md, "Cold frames"), and a hot
/// loop of 28 frames (14 ms at the cpu preset) measured that instead of the steady state.
const HOT_SETTLE: Duration = Duration::from_millis(300);
/// Passes over each content's frames in `heavy`; each frame's best counts.
const HEAVY_PASSES: usize = 3;
/// Noise frames per noisy content.
const NOISE_FRAMES: usize = 8;

/// Which parts of the benchmark run.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Part {
    /// The daemon at its frame rate against the hot loop, lever by lever.
    Cold,
    /// Frames by content back to back: the heaviest ones.
    Heavy,
}

/// Latency where it counts: the daemon at its frame rate against the hot loop on the same frames
/// and core (the cold-frame penalty), and the heaviest frames by content.
#[derive(clap::Parser)]
#[command(
    after_help = "Not part of CI. Example: cargo bench --bench latency -- cold --shipped --rounds 60 --block 20 --arms 6"
)]
struct Options {
    /// The parts to run, `cold` and/or `heavy` (default: both).
    #[arg(value_enum)]
    parts: Vec<Part>,
    /// The shipped model (`models/default`); with neither --shipped nor --paper, both models.
    #[arg(long)]
    shipped: bool,
    /// A paper-preset model (the weights of `init-model --variant fuzzy --preset paper --seed 4`).
    #[arg(long)]
    paper: bool,
    /// The models quantized to 8 bits (per-channel scales, as `spikedrive quantize --bits 8`)
    /// instead: a quarter of the weights' footprint.
    #[arg(long)]
    int8: bool,
    /// Rounds: each runs one block of every chosen arm, with a hot loop after each block.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..))]
    rounds: u64,
    /// Frames per block (the first two are not counted).
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u64).range(UNCOUNTED + 1..))]
    block: u64,
    /// Frames per second sent to the daemon.
    #[arg(long, default_value_t = 10.0, value_parser = bench::positive_f64)]
    rate: f64,
    /// Normal scheduling instead of SCHED_FIFO and locked memory.
    #[arg(long)]
    no_realtime: bool,
    /// Frames from a recorded drive (`spikedrive report` writes `drive.rec`) instead of the
    /// simulator's under IDLE.
    #[arg(long)]
    recording: Option<std::path::PathBuf>,
    /// Frames of the recording to skip first.
    #[arg(long, default_value_t = 0, requires = "recording")]
    skip: usize,
    /// The cold part's arms to run, as indexes from 0 into `ARMS` (benches/latency.rs; default:
    /// all), for more rounds of a few.
    #[arg(long, value_delimiter = ',', value_parser = arm_index)]
    arms: Vec<usize>,
    /// The CPU the daemon serves on and the hot loops run on (default: the last one this process
    /// may use); frames are sent from the others.
    #[arg(long)]
    cpu: Option<usize>,
    #[command(flatten)]
    cargo: bench::CargoBench,
}

/// The command line, its defaults resolved: no model named means both, no arm named all of them.
fn options() -> Options {
    let mut o = <Options as clap::Parser>::parse();
    if !o.shipped && !o.paper {
        (o.shipped, o.paper) = (true, true);
    }
    if o.arms.is_empty() {
        o.arms = (0..ARMS.len()).collect();
    }
    o
}

impl Options {
    /// Whether `part` runs: named, or no part named.
    fn runs(&self, part: Part) -> bool {
        self.parts.is_empty() || self.parts.contains(&part)
    }
}

/// `--arms`: an index into [`ARMS`].
fn arm_index(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(i) if i < ARMS.len() => Ok(i),
        _ => Err(format!("an index of an arm, 0 to {}", ARMS.len() - 1)),
    }
}

fn models(o: &Options) -> anyhow::Result<Vec<(String, Model)>> {
    let mut out = vec![];
    if o.shipped {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default");
        out.push(("shipped model (cpu preset)".into(), Model::load(&dir)?));
    }
    if o.paper {
        let preset = Preset::by_name("paper")?;
        out.push((
            "paper preset, init-model --seed 4".into(),
            Model::random(Variant::Fuzzy, &preset, 4)?,
        ));
    }
    if o.int8 {
        out = out
            .into_iter()
            .map(|(name, m)| {
                Ok((
                    format!("{name}, int8"),
                    m.quantize(8, Granularity::Channel)?,
                ))
            })
            .collect::<anyhow::Result<_>>()?;
    }
    Ok(out)
}

/// Where the threads run: the daemon's serving thread and the hot loops on `serving`, so a block
/// and the hot loops beside it run on the same core (before, the hot loop ran wherever this thread
/// was and the scheduler put the daemon on the other CPU); the frames are sent from `others`.
struct Cpus {
    serving: usize,
    others: Vec<usize>,
    all: Vec<usize>,
}

impl Cpus {
    /// `asked`, or the last CPU allowed, for serving; the rest (all, on a 1-CPU host) for sending.
    fn new(asked: Option<usize>) -> anyhow::Result<Cpus> {
        let all = cpu::allowed_cpus()?;
        let serving = match asked {
            Some(c) => cpu::check_cpu(c).map(|()| c)?,
            None => *all
                .last()
                .ok_or_else(|| anyhow::anyhow!("no CPU allowed"))?,
        };
        let mut others: Vec<usize> = all.iter().copied().filter(|&c| c != serving).collect();
        if others.is_empty() {
            others.clone_from(&all);
        }
        Ok(Cpus {
            serving,
            others,
            all,
        })
    }
}

fn main() -> anyhow::Result<()> {
    let o = options();
    println!(
        "latency benchmark; host {}; load average {}",
        host(),
        load_average()
    );
    let cpus = Cpus::new(o.cpu)?;
    cpu::set_thread_cpus(&cpus.others)?;
    println!(
        "daemon and hot loops on CPU {}, frames sent from CPU {:?}",
        cpus.serving, cpus.others
    );
    spikedrive_daemon_quiet();
    if !o.no_realtime {
        let r = spikedrive_ipc::host::enter_realtime("latency benchmark", PRIORITY);
        println!(
            "real-time mode: SCHED_FIFO {PRIORITY} {}, memory {}",
            if r.fifo { "granted" } else { "REFUSED" },
            if r.memory_locked {
                "locked"
            } else {
                "NOT locked"
            }
        );
    } else {
        println!("normal scheduling (--no-realtime)");
    }
    for (name, model) in models(&o)? {
        let m = model.manifest();
        if o.runs(Part::Cold) {
            cold(&name, &model, &o, &cpus)?;
        }
        if o.runs(Part::Heavy) {
            let frames = simulator_frames(m.policy_frequency, &m.sensors, o.block as usize)?;
            heavy(&name, &model, &frames)?;
        }
    }
    println!("load average at the end {}", load_average());
    Ok(())
}

/// iceoryx2 warns once per process that it has no config file; the benchmark's output is a table.
fn spikedrive_daemon_quiet() {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
}

/// Thread-CPU and wall time of each call.
type Times = Vec<(Duration, Duration)>;

/// The engine policy, timing its first decision on each frame id above [`UNCOUNTED`]: the
/// daemon's warm-up frames have id 0, and its warming decisions repeat the last id.
struct TimedPolicy {
    inner: EnginePolicy,
    last_id: u64,
    times: Arc<Mutex<Times>>,
}

impl Policy for TimedPolicy {
    type Error = EngineError;

    fn geometry(&self) -> SensorGeometry {
        self.inner.geometry()
    }

    fn decide(&mut self, frame: &SensorFrame) -> Result<PolicyOutput, EngineError> {
        let (out, wall, cpu) = timed(|| self.inner.decide(frame));
        let id = frame.header.frame_id;
        if id > self.last_id {
            self.last_id = id;
            if id > UNCOUNTED {
                self.times.lock().unwrap().push((cpu, wall));
            }
        }
        out
    }
}

/// `o.block` frames as the drive's publisher renders them at the benchmark's rate (at 10 Hz 0.1 s
/// of simulated time apart; the ego under IDLE, since no decision goes back), ids 1, 2, ...
fn driven_frames(model: &Model, o: &Options) -> anyhow::Result<Vec<Box<SensorFrame>>> {
    let m = model.manifest();
    let config = highway_config(m.policy_frequency)?;
    let mut sim = Simulation::new(config, &m.sensors, o.rate, 0)?;
    (0..o.block)
        .map(|k| {
            sim.advance(|| None);
            let mut f = SensorFrame::boxed_zeroed();
            sim.render(&mut f)?;
            f.header.stream_id = 0x1a7e;
            f.header.frame_id = k + 1;
            Ok(f)
        })
        .collect()
}

/// What the daemon's blocks of one arm gave.
#[derive(Clone, Default)]
struct Arm {
    /// The policy's time per counted frame.
    times: Times,
    /// Send to decision of each counted frame.
    latency: Vec<Duration>,
    counts: AnticipationCounts,
    /// CPU time of the serving threads [µs] and their wall time serving [µs].
    cpu_us: u64,
    serving_us: f64,
    /// Each block's thread-CPU p50 over the mean of the hot loops' p50 just before and after it.
    block_ratios: Vec<f64>,
}

/// One block: a fresh daemon as `spec` says serves `frames` at the benchmark's rate; adds what it
/// gave to `arm`.
fn daemon_block(
    model: &Model,
    frames: &[Box<SensorFrame>],
    spec: ArmSpec,
    (o, cpus): (&Options, &Cpus),
    tag: &str,
    arm: &mut Arm,
) -> anyhow::Result<()> {
    let times = Arc::new(Mutex::new(Vec::new()));
    let policy = TimedPolicy {
        inner: EnginePolicy::new(model)?,
        last_id: 0,
        times: times.clone(),
    };
    let names = ServiceNames::new(&format!("spikedrive-latency/{}-{tag}", std::process::id()))?;
    let config = DaemonConfig {
        names: names.clone(),
        node_name: format!("latency-daemon-{tag}"),
        max_frames: Some(frames.len() as u64),
        log: false,
        shutdown: None,
        realtime: (!o.no_realtime).then_some(PRIORITY),
        anticipation: spec.levers,
        cpu: spec.pinned.then_some(cpus.serving),
    };
    let node = services::create_node(&format!("latency-publisher-{tag}"))?;
    let decisions = services::decision_receiver(&node, &names)?;
    let sender = services::frame_sender(&node, &names)?;
    // A thread starts with its creator's CPUs: an unpinned daemon may run on any.
    let daemon = cpu::with_thread_cpus(&cpus.all, || {
        std::thread::spawn(move || Daemon::new(policy, config).run())
    })?;
    while sender.subscribers() == 0 {
        std::thread::sleep(Duration::from_millis(5));
    }
    let period = Duration::from_secs_f64(1.0 / o.rate);
    let start = Instant::now();
    for (k, frame) in frames.iter().enumerate() {
        std::thread::sleep((start + period * k as u32).saturating_duration_since(Instant::now()));
        let d = exchange::exchange(&sender, &decisions, frame);
        if d.frame_id > UNCOUNTED {
            arm.latency.push(Duration::from_nanos(
                d.decide_ns.saturating_sub(d.capture_ns),
            ));
        }
    }
    let summary = daemon
        .join()
        .map_err(|_| anyhow::anyhow!("the daemon thread panicked"))??;
    arm.times.append(&mut times.lock().unwrap());
    let (a, c) = (summary.anticipated, &mut arm.counts);
    c.warms += a.warms;
    c.caught_spinning += a.caught_spinning;
    c.caught_warming += a.caught_warming;
    arm.cpu_us += summary.thread_usage.cpu_us;
    arm.serving_us += summary.serving_us;
    Ok(())
}

/// The hot loop on the serving CPU: [`hot_passes`] there.
fn hot_block(
    model: &Model,
    frames: &[Box<SensorFrame>],
    cpus: &Cpus,
) -> anyhow::Result<[Times; 2]> {
    cpu::with_thread_cpus(&[cpus.serving], || hot_passes(model, frames))?
}

/// A fresh policy, warmed up as the daemon's is for at least [`HOT_SETTLE`], on the counted frames
/// back to back, twice, on the calling thread; the times of the first pass (each frame seen for
/// the first time) and of the second (the same frames replayed, as `benches/engine.rs` replays its
/// frames).
fn hot_passes(model: &Model, frames: &[Box<SensorFrame>]) -> anyhow::Result<[Times; 2]> {
    let mut policy = EnginePolicy::new(model)?;
    let start = Instant::now();
    while start.elapsed() < HOT_SETTLE {
        policy.warm_up()?;
    }
    let counted = &frames[UNCOUNTED as usize..];
    let mut pass = || -> anyhow::Result<Times> {
        counted
            .iter()
            .map(|f| {
                let (out, wall, cpu) = timed(|| policy.decide(f));
                out.map(|_| (cpu, wall)).map_err(Into::into)
            })
            .collect()
    };
    Ok([pass()?, pass()?])
}

/// One configuration of the daemon: its levers, and whether its serving thread is pinned to the
/// serving CPU (else the scheduler places it, on any CPU).
#[derive(Clone, Copy)]
struct ArmSpec {
    label: &'static str,
    levers: Anticipation,
    pinned: bool,
}

/// A pinned daemon with `levers`.
const fn arm(label: &'static str, levers: Anticipation) -> ArmSpec {
    ArmSpec {
        label,
        levers,
        pinned: true,
    }
}

/// The daemon's configurations, in the order each round runs them.
const ARMS: [ArmSpec; 13] = [
    arm("daemon, no lever", Anticipation::OFF),
    arm("daemon, spin", levers(0, true, 0)),
    arm("daemon, warm 2 + spin", levers(2, true, 0)),
    arm("lead 40 ms polling", lead(40, LeadBy::Poll)),
    arm("lead 20 ms napping", lead(20, LeadBy::Nap)),
    arm("lead 40 ms napping", lead(40, LeadBy::Nap)),
    arm("default (nap, 4 ms warm)", Anticipation::ON),
    arm(
        "default, exactly 2 warms",
        Anticipation {
            warm_for_us: 0,
            ..Anticipation::ON
        },
    ),
    arm(
        "default, 2 ms warm",
        Anticipation {
            warm_for_us: 2_000,
            ..Anticipation::ON
        },
    ),
    arm(
        "default, 8 ms warm",
        Anticipation {
            warm_for_us: 8_000,
            ..Anticipation::ON
        },
    ),
    arm("lead 20 ms warming", lead(20, LeadBy::Warm)),
    arm("lead 40 ms warming", lead(40, LeadBy::Warm)),
    ArmSpec {
        label: "default, not pinned",
        levers: Anticipation::ON,
        pinned: false,
    },
];

/// Exactly `warm` warming decisions (no time budget).
const fn levers(warm: u32, spin: bool, lead_ms: u32) -> Anticipation {
    Anticipation {
        warm,
        warm_for_us: 0,
        spin,
        lead_us: lead_ms * 1000,
        lead_by: LeadBy::Warm,
    }
}

/// 2 warming decisions + spinning after a lead.
const fn lead(ms: u32, by: LeadBy) -> Anticipation {
    Anticipation {
        lead_by: by,
        ..levers(2, true, ms)
    }
}

/// The thread-CPU p50 of `times`.
fn cpu_p50(times: &[(Duration, Duration)]) -> Duration {
    split_quantiles(times)[0][0]
}

/// The frames of `o.recording` (after `o.skip`), at most one block, if a recording is given.
fn recorded_frames(
    o: &Options,
    geometry: SensorGeometry,
) -> anyhow::Result<Option<Vec<Box<SensorFrame>>>> {
    let Some(path) = &o.recording else {
        return Ok(None);
    };
    let mut replay = Replay::open(path)?;
    anyhow::ensure!(
        replay.geometry() == geometry,
        "{} was recorded for other sensors than this model's",
        path.display()
    );
    let mut frames = vec![];
    for k in 0.. {
        let mut f = SensorFrame::boxed_zeroed();
        if frames.len() as u64 == o.block || !replay.next_into(&mut f)? {
            break;
        }
        if k >= o.skip {
            f.header.frame_id = frames.len() as u64 + 1;
            frames.push(f);
        }
    }
    anyhow::ensure!(
        frames.len() as u64 > UNCOUNTED,
        "{} holds too few frames after --skip {}",
        path.display(),
        o.skip
    );
    Ok(Some(frames))
}

fn cold(name: &str, model: &Model, o: &Options, cpus: &Cpus) -> anyhow::Result<()> {
    let geometry = SensorGeometry::of_model(&model.manifest().sensors)?;
    let recorded = recorded_frames(o, geometry)?;
    let source = match &o.recording {
        Some(path) => format!(
            "{} frames of {} (after {})",
            o.block,
            path.display(),
            o.skip
        ),
        None => "driven frames under IDLE".to_owned(),
    };
    let frames = match recorded {
        Some(frames) => frames,
        None => driven_frames(model, o)?,
    };
    let (mut first, mut hot, mut hot_p50) = (Times::new(), Times::new(), vec![]);
    let chosen: Vec<_> = o.arms.iter().map(|&i| ARMS[i]).collect();
    let mut arms = vec![Arm::default(); chosen.len()];
    let mut hot_loop = || -> anyhow::Result<Duration> {
        let [a, b] = hot_block(model, &frames, cpus)?;
        let p50 = cpu_p50(&b);
        first.extend(a);
        hot.extend(b);
        hot_p50.push(p50);
        Ok(p50)
    };
    let mut hot_before = hot_loop()?;
    for round in 0..o.rounds {
        for (i, spec) in chosen.iter().enumerate() {
            let tag = format!("{round}-{i}");
            let arm = &mut arms[i];
            let from = arm.times.len();
            daemon_block(model, &frames, *spec, (o, cpus), &tag, arm)?;
            let hot_after = hot_loop()?;
            let beside = (hot_before + hot_after) / 2;
            arm.block_ratios
                .push(cpu_p50(&arm.times[from..]).as_secs_f64() / beside.as_secs_f64());
            hot_before = hot_after;
        }
    }
    println!(
        "\ncold frames: {name}; {source}; {} Hz, {} rounds of {} frames per arm ({} counted), arms alternating, {}; load average {}",
        o.rate,
        o.rounds,
        o.block,
        o.block - UNCOUNTED,
        if !o.no_realtime {
            "real-time"
        } else {
            "normal scheduling"
        },
        load_average()
    );
    println!(
        "  {:<22} {:>32} | {:>8} {:>8} | {:>9} {:>9} {:>9} | {:>9} {:>9} {:>9} | {:>8} {:>8} | {:>5} {:>5} {:>5} {:>6}",
        "policy time per frame",
        "blocks: median [range] (interval)",
        "cpu/hot",
        "wall/hot",
        "cpu p50",
        "cpu p99",
        "cpu max",
        "wall p50",
        "wall p99",
        "wall max",
        "s->d p50",
        "s->d p99",
        "warms",
        "spun",
        "cut",
        "core"
    );
    let hot_q = split_quantiles(&hot);
    row("hot loop, replayed", &hot_q, &hot_q, None);
    row(
        "hot loop, first sight",
        &split_quantiles(&first),
        &hot_q,
        None,
    );
    println!(
        "  {:<22} {:>32} |",
        "hot loop, A/A",
        median_range(&neighbour_ratios(&hot_p50))
    );
    for (spec, arm) in chosen.iter().zip(&arms) {
        row(spec.label, &split_quantiles(&arm.times), &hot_q, Some(arm));
    }
    println!(
        "  [ms]; blocks: each block's cpu p50 over the hot loops' just before and after it, median [range] (95 % interval of the median, from 6 blocks on); A/A: each hot loop's over the next hot loops before and after it, the spread of a block ratio where nothing differs; s->d: send to decision; warms: frames warmed for; spun: frames caught spinning; cut: frames that arrived during warming; core: the serving thread's CPU time over its time serving; lead: 2 warms + spin after it; default: napping the period, 4 ms of warming (at least 2 warms), spin; 2 or 8 ms warm: at least 2 warms, as many as fit in 2 or 8 ms; every daemon but the one not pinned is pinned to the hot loops' CPU"
    );
    Ok(())
}

/// "1.23x [1.10-1.45] (1.15-1.30)": the median of `ratios`, their range and, from 6 values on,
/// a distribution-free interval of at least 95 % for the median (empty for none).
fn median_range(ratios: &[f64]) -> String {
    let mut r = ratios.to_vec();
    r.sort_by(f64::total_cmp);
    let (Some(lo), Some(hi)) = (r.first(), r.last()) else {
        return String::new();
    };
    let median = (r[(r.len() - 1) / 2] + r[r.len() / 2]) / 2.0;
    let interval = median_interval(r.len()).map_or(String::new(), |(a, b)| {
        format!(" ({:.2}-{:.2})", r[a], r[b])
    });
    format!("{median:.2}x [{lo:.2}-{hi:.2}]{interval}")
}

/// The ranks (0-based, into `n` sorted values) of the narrowest order-statistic interval that
/// holds the median with probability at least 95 %: values `k` and `n - 1 - k` for the largest `k`
/// with P(Binomial(n, 1/2) <= k) <= 2.5 %; `None` below 6 values, where no such interval exists.
fn median_interval(n: usize) -> Option<(usize, usize)> {
    let (mut below, mut term) = (0.0, 0.5f64.powi(i32::try_from(n).ok()?));
    let mut k = None;
    for j in 0..n / 2 {
        below += term;
        if below > 0.025 {
            break;
        }
        k = Some(j);
        term *= (n - j) as f64 / (j + 1) as f64;
    }
    k.map(|k| (k, n - 1 - k))
}

/// Each inner value over the mean of its neighbours.
fn neighbour_ratios(p50: &[Duration]) -> Vec<f64> {
    p50.windows(3)
        .map(|w| 2.0 * w[1].as_secs_f64() / (w[0] + w[2]).as_secs_f64())
        .collect()
}

/// Thread-CPU and wall p50/p99/max.
fn split_quantiles(times: &[(Duration, Duration)]) -> [[Duration; 3]; 2] {
    let (mut cpu, mut wall): (Vec<_>, Vec<_>) = times.iter().copied().unzip();
    [quantiles(&mut cpu), quantiles(&mut wall)]
}

fn row(label: &str, q: &[[Duration; 3]; 2], hot: &[[Duration; 3]; 2], arm: Option<&Arm>) {
    let over = |a: Duration, b: Duration| a.as_secs_f64() / b.as_secs_f64();
    let blocks = arm.map_or(String::new(), |a| median_range(&a.block_ratios));
    let counts = arm.map_or(String::new(), |a| {
        let [p50, p99, _] = quantiles(&mut a.latency.clone());
        let c = a.counts;
        format!(
            " | {:>8} {:>8} | {:>5} {:>5} {:>5} {:>5.1}%",
            ms(p50),
            ms(p99),
            c.warms,
            c.caught_spinning,
            c.caught_warming,
            100.0 * a.cpu_us as f64 / a.serving_us.max(1.0)
        )
    });
    println!(
        "  {label:<22} {blocks:>32} | {:>7.2}x {:>7.2}x | {:>9} {:>9} {:>9} | {:>9} {:>9} {:>9}{counts}",
        over(q[0][0], hot[0][0]),
        over(q[1][0], hot[1][0]),
        ms(q[0][0]),
        ms(q[0][1]),
        ms(q[0][2]),
        ms(q[1][0]),
        ms(q[1][1]),
        ms(q[1][2]),
    );
}

/// A small seeded generator for noise frames (xorshift64*).
struct Noise(u64);

impl Noise {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    fn byte(&mut self) -> u8 {
        (self.next() >> 56) as u8
    }

    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// The frame contents `heavy` times, each with its frames.
fn contents(real: &[Frame]) -> Vec<(&'static str, Vec<Frame>)> {
    let (bev_len, pseudo_len) = (real[0].0.len(), real[0].1.len());
    let noisy = |bev: bool, pseudo: bool| -> Vec<Frame> {
        (0..NOISE_FRAMES as u64)
            .map(|k| {
                let mut n = Noise(0x9e37_79b9_7f4a_7c15 ^ (k + 1));
                let b = (0..bev_len)
                    .map(|_| if bev { n.byte() } else { 0 })
                    .collect();
                let p = (0..pseudo_len)
                    .map(|_| if pseudo { n.unit() } else { 0.0 })
                    .collect();
                (b, p, k)
            })
            .collect()
    };
    let checker = |i: usize| i.is_multiple_of(2);
    vec![
        ("simulator frames", real.to_vec()),
        ("uniform noise, both", noisy(true, true)),
        ("uniform noise, BEV only", noisy(true, false)),
        ("uniform noise, LiDAR only", noisy(false, true)),
        (
            "all at maximum",
            vec![(vec![255; bev_len], vec![1.0; pseudo_len], 0)],
        ),
        (
            "checkerboard 0/max",
            vec![(
                (0..bev_len)
                    .map(|i| if checker(i) { 255 } else { 0 })
                    .collect(),
                (0..pseudo_len)
                    .map(|i| if checker(i) { 1.0 } else { 0.0 })
                    .collect(),
                0,
            )],
        ),
        (
            "all zero",
            vec![(vec![0; bev_len], vec![0.0; pseudo_len], 0)],
        ),
    ]
}

fn heavy(name: &str, model: &Model, real: &[Frame]) -> anyhow::Result<()> {
    let mut engine = Engine::new(model)?;
    println!(
        "\nheaviest frames: {name}; each frame's best of {HEAVY_PASSES} passes back to back; load average {}",
        load_average()
    );
    println!(
        "  {:<26} {:>8} {:>8} | {:>9} {:>9} | {:>9} {:>9} | {:>12} {:>12} {:>7}",
        "content",
        "p50/sim",
        "max/sim",
        "cpu p50",
        "cpu max",
        "wall p50",
        "wall max",
        "syn ops p50",
        "syn ops max",
        "fire %"
    );
    let mut sim_p50 = None;
    for (content, frames) in contents(real) {
        let mut best = vec![(Duration::MAX, Duration::MAX); frames.len()];
        let mut ops = vec![0u64; frames.len()];
        let mut rate = 0.0;
        for pass in 0..=HEAVY_PASSES {
            for (k, (bev, pseudo, seed)) in frames.iter().enumerate() {
                let input = FrameInput {
                    bev,
                    pseudo,
                    seed: *seed,
                };
                let (counts, wall, cpu) = timed(|| {
                    engine
                        .infer(&input)
                        .map(|i| (i.total.synaptic_ops, i.firing_rate))
                });
                let (synaptic_ops, firing_rate) = counts?;
                if pass > 0 {
                    best[k] = (best[k].0.min(cpu), best[k].1.min(wall));
                } else {
                    ops[k] = synaptic_ops;
                    rate += firing_rate / frames.len() as f64;
                }
            }
        }
        let [[cpu50, _, cpu_max], [wall50, _, wall_max]] = split_quantiles(&best);
        let sim = *sim_p50.get_or_insert(cpu50);
        ops.sort();
        let over = |d: Duration| d.as_secs_f64() / sim.as_secs_f64();
        println!(
            "  {content:<26} {:>7.2}x {:>7.2}x | {:>9} {:>9} | {:>9} {:>9} | {:>12} {:>12} {:>7.2}",
            over(cpu50),
            over(cpu_max),
            ms(cpu50),
            ms(cpu_max),
            ms(wall50),
            ms(wall_max),
            ops[ops.len() / 2],
            ops[ops.len() - 1],
            100.0 * rate
        );
    }
    Ok(())
}
