//! One network, five implementations, the same frames and core: the event-driven engine, the
//! integer engine of the same model quantized to 8 bits (`Model::quantize`, what fixed-point
//! hardware runs; not the same network bit for bit, so its Q-values are compared, not required
//! to agree), the dense reference of the same maths (`runtime/engine/tests/engine_dense`: every
//! neuron and connection every step, the oracle the engine's tests use) and libtorch's forward of
//! the training crate's network (`spikedrive_train::nets::QNet` holding the model's weights through
//! `spikedrive_train::import`; batch 1, one thread, no gradient, the input tensors built inside the
//! timed call as the training loop builds them), twice: as the training crate runs it (neuron
//! recurrences and the fuzzy encoder's first layer in host loops, `QNet::forward`) and with every
//! neuron update a tensor op, as a network written in PyTorch runs (`QNet::forward_per_op`).
//!
//! The implementations take turns in rounds (each round: one block of each, seconds apart), and
//! each ratio is taken within a round, so a change of the shared host's speed between blocks moves
//! both sides of a ratio alike; the summary gives each ratio's median and range over the rounds.
//! Prints, per model, the ratios first, then p50/p99/max of each over all rounds (thread-CPU and
//! wall), and checks that both libtorch forwards give the engine's Q-values.
//!
//! Models: the shipped one (`models/default`, `cpu` preset, trained); a `paper`-preset `fuzzy`
//! model with the weights of `spikedrive init-model --variant fuzzy --preset paper --seed 4` (the
//! default gain, no trained paper model exists); and a `paper`-preset model at the calibrated gain
//! of `benches/engine.rs` (the lower end of realistic firing rates).
//!
//! `eval "$(scripts/setup-libtorch.sh)"; cargo bench -p spikedrive-train --bench libtorch
//! [-- --frames N --rounds R]` (default 30 simulator frames, 3 rounds). Not part of CI.

#[path = "../../benches/common/bench.rs"]
mod bench;
#[path = "../../runtime/engine/tests/engine_dense/mod.rs"]
mod engine_dense;

use std::hint::black_box;
use std::time::Duration;

use bench::{
    Frame, calibrated_model, host, load_average, ms, network_rate, process_cpu_time, quantiles,
    simulator_frames, timed,
};
use spikedrive_engine::{Engine, FrameInput};
use spikedrive_model::{Granularity, Model, Preset, Variant};
use spikedrive_train::dqn;
use spikedrive_train::import::import;
use tch::{Device, Kind};

/// Timed passes of each engine over the frames per round, after one untimed pass (the dense
/// reference and libtorch, 20-100x slower, get one timed pass after one untimed frame).
const ENGINE_PASSES: usize = 3;

/// Thread-CPU and wall time of each frame.
type Times = Vec<(Duration, Duration)>;

/// One implementation's Q-values for a frame.
type Forward<'a> = Box<dyn FnMut(&Frame) -> Vec<f32> + 'a>;

/// Which rows the ratios of the summary line compare, slowest first: (numerator, denominator).
const RATIOS: [(usize, usize); 5] = [
    (PER_OP, ENGINE),
    (TORCH, ENGINE),
    (DENSE, ENGINE),
    (PER_OP, INT8),
    (ENGINE, INT8),
];
const ENGINE: usize = 0;
const INT8: usize = 1;
const DENSE: usize = 2;
const TORCH: usize = 3;
const PER_OP: usize = 4;

/// One network, five implementations, the same frames and core: the event-driven engine, its int8
/// quantization, the dense reference and libtorch's forward of the training crate's network, as
/// the crate runs it and op by op.
#[derive(clap::Parser)]
#[command(
    after_help = "Not part of CI. Example: eval \"$(scripts/setup-libtorch.sh)\"; taskset -c 1 cargo bench -p spikedrive-train --bench libtorch -- --rounds 3"
)]
struct Args {
    /// Simulator frames per model.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u64).range(1..))]
    frames: u64,
    /// Rounds: each times one block of every implementation.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..))]
    rounds: u64,
    #[command(flatten)]
    cargo: bench::CargoBench,
}

fn main() -> anyhow::Result<()> {
    let args = <Args as clap::Parser>::parse();
    let (n, rounds) = (args.frames as usize, args.rounds as usize);
    tch::set_num_threads(1);
    println!(
        "engine vs int8 engine vs dense reference vs libtorch (1 thread, batch 1, no_grad); host {}; load average {}",
        host(),
        load_average()
    );
    let shipped =
        Model::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/default"))?;
    compare("shipped model (cpu preset, trained)", &shipped, n, rounds)?;
    let paper = Preset::by_name("paper")?;
    let seeded = Model::random(Variant::Fuzzy, &paper, 4)?;
    compare(
        "paper preset, init-model --seed 4 (gain 4)",
        &seeded,
        n,
        rounds,
    )?;
    let probe = simulator_frames(paper.policy_frequency, &paper.sensors, 4)?;
    let (gain, calibrated) = calibrated_model(&paper, &probe)?;
    compare(
        &format!("paper preset, calibrated gain {gain} (benches/engine.rs)"),
        &calibrated,
        n,
        rounds,
    )?;
    println!("load average at the end {}", load_average());
    Ok(())
}

/// One implementation under test and what its blocks gave.
struct Contender<'a> {
    label: &'static str,
    forward: Forward<'a>,
    /// Timed passes per round, and whether a whole untimed pass (else one frame) precedes them.
    passes: usize,
    warm_pass: bool,
    times: Times,
    /// Each round's thread-CPU p50.
    round_p50: Vec<Duration>,
    /// Q-values of the first round's last pass.
    q: Vec<Vec<f32>>,
    /// CPU time of every thread of the process, and of the timing thread, over the timed passes.
    process: Duration,
    thread: Duration,
}

impl<'a> Contender<'a> {
    fn new(label: &'static str, forward: Forward<'a>, fast: bool) -> Self {
        Contender {
            label,
            forward,
            passes: if fast { ENGINE_PASSES } else { 1 },
            warm_pass: fast,
            times: Times::new(),
            round_p50: vec![],
            q: vec![],
            process: Duration::ZERO,
            thread: Duration::ZERO,
        }
    }

    /// One block: the warm-up, then the timed passes over `frames`.
    fn block(&mut self, frames: &[Frame]) {
        let warm = if self.warm_pass { frames } else { &frames[..1] };
        for f in warm {
            black_box((self.forward)(f));
        }
        let (from, process) = (self.times.len(), process_cpu_time());
        let first_round = self.round_p50.is_empty();
        for pass in 0..self.passes {
            for f in frames {
                let (q, wall, cpu) = timed(|| (self.forward)(f));
                self.times.push((cpu, wall));
                self.thread += cpu;
                if first_round && pass + 1 == self.passes {
                    self.q.push(q);
                }
            }
        }
        self.process += process_cpu_time() - process;
        let mut cpu: Vec<_> = self.times[from..].iter().map(|t| t.0).collect();
        self.round_p50.push(quantiles(&mut cpu)[0]);
    }
}

fn compare(name: &str, model: &Model, n: usize, rounds: usize) -> anyhow::Result<()> {
    let m = model.manifest();
    let frames = simulator_frames(m.policy_frequency, &m.sensors, n)?;
    let (rate, sops) = activity(model, &frames)?;
    let int8 = model.quantize(8, Granularity::Channel)?;
    let mut contenders = [
        Contender::new("event-driven engine", engine(model)?, true),
        Contender::new("int8 engine", engine(&int8)?, true),
        Contender::new("dense reference", dense(model), false),
        Contender::new(
            "libtorch forward",
            libtorch(model, Method::Training)?,
            false,
        ),
        Contender::new("libtorch per-op", libtorch(model, Method::PerOp)?, false),
    ];
    for _ in 0..rounds {
        for c in &mut contenders {
            c.block(&frames);
        }
    }
    println!(
        "\n{name}: {n} simulator frames, {rounds} rounds, network firing rate {:.1} %, {sops:.0} synaptic ops/frame",
        100.0 * rate
    );
    let ratios: Vec<String> = RATIOS
        .iter()
        .map(|&(a, b)| ratio_summary(&contenders[a], &contenders[b]))
        .collect();
    println!(
        "  ratios of thread-CPU p50 within a round, median [range] over the rounds:\n    {}",
        ratios.join("\n    ")
    );
    table(&mut contenders);
    agreement_lines(&contenders, n)
}

/// "a / b 12.3x [11.9-12.8]": the ratio of two implementations' p50 per round.
fn ratio_summary(a: &Contender, b: &Contender) -> String {
    let mut r: Vec<f64> = a
        .round_p50
        .iter()
        .zip(&b.round_p50)
        .map(|(x, y)| x.as_secs_f64() / y.as_secs_f64())
        .collect();
    r.sort_by(f64::total_cmp);
    let median = (r[(r.len() - 1) / 2] + r[r.len() / 2]) / 2.0;
    format!(
        "{} / {} {median:.1}x [{:.1}-{:.1}]",
        a.label,
        b.label,
        r[0],
        r[r.len() - 1]
    )
}

/// Each implementation's p50/p99/max over all rounds, and its process CPU over its thread CPU.
fn table(contenders: &mut [Contender]) {
    println!(
        "  {:<20} {:>9} {:>9} {:>9} | {:>9} {:>9} {:>9} | {:>7}  [ms]",
        "", "cpu p50", "cpu p99", "cpu max", "wall p50", "wall p99", "wall max", "proc/th"
    );
    for c in contenders {
        let (mut cpu, mut wall): (Vec<_>, Vec<_>) = c.times.iter().copied().unzip();
        let (cpu, wall) = (quantiles(&mut cpu), quantiles(&mut wall));
        println!(
            "  {:<20} {:>9} {:>9} {:>9} | {:>9} {:>9} {:>9} | {:>7.2}",
            c.label,
            ms(cpu[0]),
            ms(cpu[1]),
            ms(cpu[2]),
            ms(wall[0]),
            ms(wall[1]),
            ms(wall[2]),
            c.process.as_secs_f64() / c.thread.as_secs_f64()
        );
    }
    println!(
        "  proc/th: the process's CPU time over the timing thread's (1: no work on other threads)"
    );
}

/// The Q-values of libtorch's forwards against the engine's (required to agree: the same network)
/// and the int8 engine's (reported: a quantized copy).
fn agreement_lines(contenders: &[Contender], n: usize) -> anyhow::Result<()> {
    let engine = &contenders[ENGINE].q;
    for (i, required) in [(INT8, false), (TORCH, true), (PER_OP, true)] {
        let c = &contenders[i];
        let (worst, agree) = agreement(engine, &c.q);
        println!(
            "  {} vs engine: max |dQ| {worst:.2e}, greedy actions agree on {agree} of {n} frames",
            c.label
        );
        anyhow::ensure!(
            !required || (worst <= 1e-3 && agree == n),
            "{} and the engine disagree: this is not the same network",
            c.label
        );
    }
    Ok(())
}

/// The largest |dQ| between two runs' Q-values and on how many frames their greedy actions agree.
fn agreement(a: &[Vec<f32>], b: &[Vec<f32>]) -> (f32, usize) {
    let worst = a
        .iter()
        .flatten()
        .zip(b.iter().flatten())
        .map(|(x, y)| (x - y).abs())
        .fold(0f32, f32::max);
    let greedy = |q: &[f32]| (0..q.len()).fold(0, |b, i| if q[i] > q[b] { i } else { b });
    let agree = a
        .iter()
        .zip(b)
        .filter(|(x, y)| greedy(x) == greedy(y))
        .count();
    (worst, agree)
}

/// The engine's mean network firing rate and synaptic ops per frame on `frames`.
fn activity(model: &Model, frames: &[Frame]) -> anyhow::Result<(f64, f64)> {
    let mut engine = Engine::new(model)?;
    let (mut rate, mut sops) = (0.0, 0.0);
    for (bev, pseudo, seed) in frames {
        let input = FrameInput {
            bev,
            pseudo,
            seed: *seed,
        };
        let inf = engine.infer(&input)?;
        rate += network_rate(inf) / frames.len() as f64;
        sops += inf.total.synaptic_ops as f64 / frames.len() as f64;
    }
    Ok((rate, sops))
}

/// The event-driven engine of `model` (f32 or quantized) as a forward.
fn engine(model: &Model) -> anyhow::Result<Forward<'static>> {
    let mut engine = Engine::new(model)?;
    Ok(Box::new(move |(bev, pseudo, seed): &Frame| {
        let input = FrameInput {
            bev,
            pseudo,
            seed: *seed,
        };
        engine
            .infer(&input)
            .expect("the engine ran this frame before")
            .q
            .to_vec()
    }))
}

fn dense(model: &Model) -> Forward<'static> {
    let mut dense = engine_dense::DenseNet::new(model, false);
    Box::new(move |(bev, pseudo, seed): &Frame| dense.run(bev, pseudo, *seed).q)
}

/// Which libtorch forward of the training network to time.
#[derive(Clone, Copy)]
enum Method {
    /// `QNet::forward`, as training and acting run it.
    Training,
    /// `QNet::forward_per_op`, as a network written in PyTorch runs.
    PerOp,
}

/// libtorch's forward of the training network holding `model`'s weights.
fn libtorch(model: &Model, which: Method) -> anyhow::Result<Forward<'static>> {
    let (vs, net) = import(model, Device::Cpu)?;
    let spec = net.spec().clone();
    Ok(Box::new(move |(bev, pseudo, seed): &Frame| {
        let _weights = &vs; // the forward owns the weights' store, which the net's tensors use
        tch::no_grad(|| {
            let bev = dqn::frames(bev, 1, spec.bev_input, Device::Cpu);
            let pseudo = dqn::images(pseudo, 1, spec.lidar_input, Device::Cpu);
            let q = match which {
                Method::Training => net.forward(&bev, &pseudo, &[*seed]),
                Method::PerOp => net.forward_per_op(&bev, &pseudo, &[*seed]),
            };
            Vec::<f32>::try_from(q.to_kind(Kind::Float).flatten(0, -1))
                .expect("Q-values convert to f32")
        })
    }))
}
