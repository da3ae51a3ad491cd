//! One network, four implementations, the same frames and core: the event-driven engine, the dense
//! reference of the same maths (`runtime/engine/tests/engine_dense`: every neuron and connection
//! every step, the oracle the engine's tests use) and libtorch's forward of the training crate's
//! network (`spikedrive_train::nets::QNet` holding the model's weights through
//! `spikedrive_train::import`; batch 1, one thread, no gradient, the input tensors built inside the
//! timed call as the training loop builds them), twice: as the training crate runs it (neuron
//! recurrences and the fuzzy encoder's first layer in host loops, `QNet::forward`) and with every
//! neuron update a tensor op, as a network written in PyTorch runs (`QNet::forward_per_op`).
//! Prints, per model, the ratios first, then p50/p99/max of each (thread-CPU and wall), and checks
//! that both libtorch forwards give the engine's Q-values.
//!
//! Models: the shipped one (`models/default`, `cpu` preset, trained); a `paper`-preset `fuzzy`
//! model with the weights of `spikedrive init-model --variant fuzzy --preset paper --seed 4` (the
//! default gain, no trained paper model exists); and a `paper`-preset model at the calibrated gain
//! of `benches/engine.rs` (the lower end of realistic firing rates).
//!
//! `eval "$(scripts/setup-libtorch.sh)"; cargo bench -p spikedrive-train --bench libtorch
//! [-- --frames N]` (default 30 simulator frames). Not part of CI.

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
use spikedrive_model::{Model, Preset, Variant};
use spikedrive_train::dqn;
use spikedrive_train::import::import;
use tch::{Device, Kind};

/// Timed passes of the engine over the frames, after one untimed pass (the dense reference and
/// libtorch, 20-100x slower, get one timed pass after one untimed frame).
const ENGINE_PASSES: usize = 3;

/// Thread-CPU and wall time of each frame.
type Times = Vec<(Duration, Duration)>;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let n = args
        .iter()
        .position(|a| a == "--frames")
        .and_then(|i| args.get(i + 1))
        .map_or(Ok(30), |v| v.parse())?;
    tch::set_num_threads(1);
    println!(
        "engine vs dense reference vs libtorch (1 thread, batch 1, no_grad); host {}; load average {}",
        host(),
        load_average()
    );
    let shipped =
        Model::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/default"))?;
    compare("shipped model (cpu preset, trained)", &shipped, n)?;
    let paper = Preset::by_name("paper")?;
    let seeded = Model::random(Variant::Fuzzy, &paper, 4)?;
    compare("paper preset, init-model --seed 4 (gain 4)", &seeded, n)?;
    let probe = simulator_frames(paper.policy_frequency, &paper.sensors, 4)?;
    let (gain, calibrated) = calibrated_model(&paper, &probe)?;
    compare(
        &format!("paper preset, calibrated gain {gain} (benches/engine.rs)"),
        &calibrated,
        n,
    )?;
    println!("load average at the end {}", load_average());
    Ok(())
}

fn compare(name: &str, model: &Model, n: usize) -> anyhow::Result<()> {
    let m = model.manifest();
    let frames = simulator_frames(m.policy_frequency, &m.sensors, n)?;
    let (engine, engine_q, rate, sops) = run_engine(model, &frames)?;
    let dense = run_dense(model, &frames);
    let (torch, torch_q, process) = run_libtorch(model, &frames, Forward::Training)?;
    let (per_op, per_op_q, _) = run_libtorch(model, &frames, Forward::PerOp)?;
    let torch_thread_cpu: Duration = torch.iter().map(|t| t.0).sum();
    let rows = [
        ("event-driven engine", engine),
        ("dense reference", dense),
        ("libtorch forward", torch),
        ("libtorch per-op", per_op),
    ]
    .map(|(label, t)| {
        let (mut cpu, mut wall): (Vec<_>, Vec<_>) = t.into_iter().unzip();
        (label, quantiles(&mut cpu), quantiles(&mut wall))
    });
    let p50 = |i: usize| rows[i].1[0].as_secs_f64();
    println!(
        "\n{name}: {n} simulator frames, network firing rate {:.1} %, {sops:.0} synaptic ops/frame",
        100.0 * rate
    );
    println!(
        "  ratios of thread-CPU p50: libtorch / engine {:.1}x, libtorch per-op / engine {:.1}x, dense reference / engine {:.1}x, libtorch / dense {:.2}x",
        p50(2) / p50(0),
        p50(3) / p50(0),
        p50(1) / p50(0),
        p50(2) / p50(1)
    );
    println!(
        "  {:<20} {:>9} {:>9} {:>9} | {:>9} {:>9} {:>9}  [ms]",
        "", "cpu p50", "cpu p99", "cpu max", "wall p50", "wall p99", "wall max"
    );
    for (label, cpu, wall) in &rows {
        println!(
            "  {label:<20} {:>9} {:>9} {:>9} | {:>9} {:>9} {:>9}",
            ms(cpu[0]),
            ms(cpu[1]),
            ms(cpu[2]),
            ms(wall[0]),
            ms(wall[1]),
            ms(wall[2])
        );
    }
    for (label, q) in [("libtorch", &torch_q), ("libtorch per-op", &per_op_q)] {
        let (worst, agree) = agreement(&engine_q, q);
        println!(
            "  {label} vs engine: max |dQ| {worst:.2e}, greedy actions agree on {agree} of {n} frames"
        );
        anyhow::ensure!(
            worst <= 1e-3 && agree == n,
            "{label} and the engine disagree: this is not the same network"
        );
    }
    println!(
        "  libtorch's process CPU over its thread CPU {:.2} (1: no work on other threads)",
        process.as_secs_f64() / torch_thread_cpu.as_secs_f64()
    );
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

/// Which libtorch forward of the training network to time.
#[derive(Clone, Copy)]
enum Forward {
    /// `QNet::forward`, as training and acting run it.
    Training,
    /// `QNet::forward_per_op`, as a network written in PyTorch runs.
    PerOp,
}

/// The engine's times, Q-values, mean network firing rate and synaptic ops per frame.
fn run_engine(model: &Model, frames: &[Frame]) -> anyhow::Result<(Times, Vec<Vec<f32>>, f64, f64)> {
    let mut engine = Engine::new(model)?;
    let (mut times, mut qs) = (Times::new(), vec![]);
    let (mut rate, mut sops) = (0.0, 0.0);
    for pass in 0..=ENGINE_PASSES {
        for (bev, pseudo, seed) in frames {
            let input = FrameInput {
                bev,
                pseudo,
                seed: *seed,
            };
            let (inf, wall, cpu) = timed(|| engine.infer(&input).map(|i| i.q[0]));
            black_box(inf?);
            if pass > 0 {
                times.push((cpu, wall));
                continue;
            }
            let inf = engine.infer(&input)?;
            qs.push(inf.q.to_vec());
            rate += network_rate(inf) / frames.len() as f64;
            sops += inf.total.synaptic_ops as f64 / frames.len() as f64;
        }
    }
    Ok((times, qs, rate, sops))
}

fn run_dense(model: &Model, frames: &[Frame]) -> Times {
    let mut dense = engine_dense::DenseNet::new(model, false);
    let (bev, pseudo, seed) = &frames[0];
    black_box(dense.run(bev, pseudo, *seed).q);
    frames
        .iter()
        .map(|(bev, pseudo, seed)| {
            let (q, wall, cpu) = timed(|| dense.run(bev, pseudo, *seed).q);
            black_box(q);
            (cpu, wall)
        })
        .collect()
}

/// libtorch's times and Q-values, and the process's CPU time over the timed pass (every thread).
fn run_libtorch(
    model: &Model,
    frames: &[Frame],
    which: Forward,
) -> anyhow::Result<(Times, Vec<Vec<f32>>, Duration)> {
    let (_vs, net) = import(model, Device::Cpu)?;
    let spec = net.spec().clone();
    let forward = |(bev, pseudo, seed): &Frame| -> Vec<f32> {
        tch::no_grad(|| {
            let bev = dqn::frames(bev, 1, spec.bev_input, Device::Cpu);
            let pseudo = dqn::images(pseudo, 1, spec.lidar_input, Device::Cpu);
            let q = match which {
                Forward::Training => net.forward(&bev, &pseudo, &[*seed]),
                Forward::PerOp => net.forward_per_op(&bev, &pseudo, &[*seed]),
            };
            Vec::<f32>::try_from(q.to_kind(Kind::Float).flatten(0, -1))
                .expect("Q-values convert to f32")
        })
    };
    black_box(forward(&frames[0]));
    let (mut times, mut qs) = (Times::new(), vec![]);
    let process = process_cpu_time();
    for f in frames {
        let (q, wall, cpu) = timed(|| forward(f));
        times.push((cpu, wall));
        qs.push(q);
    }
    Ok((times, qs, process_cpu_time() - process))
}
