//! Engine benchmark at the paper preset: the event-driven engine vs the dense reference of the
//! same maths (`runtime/engine/tests/engine_dense`, every neuron and connection every step) on the same
//! core, on BEV and pseudo-image frames rendered by the native highway-v0 simulator. Prints the
//! measured firing rates, per-frame latency percentiles, frames/s and the speed ratio.
//!
//! Weights: `Model::random_with_gain` with the smallest gain of [`GAINS`] whose trunk-to-head
//! firing rate reaches [`TARGET_RATE`] (random weights at gain 1 leave deep layers nearly silent).
//! `cargo bench --bench engine`; `SPIKEDRIVE_BENCH_FRAMES` sets the number of frames (default 40),
//! `SPIKEDRIVE_BENCH_GAIN` a gain instead of the calibration (e.g. 4: about 18 % firing, the busy
//! end of the realistic range).
//!
//! Instruction counts (robust to a loaded machine, unlike times; hardware counters are often
//! unavailable in VMs, so they are not read here): run the built bench under
//! `SPIKEDRIVE_BENCH_FRAMES=4 valgrind --tool=callgrind --toggle-collect='*Engine::infer*'`,
//! which counts only the engine's frames (calibration included; the same frames every run).

#[path = "common/bench.rs"]
mod bench;
#[path = "../runtime/engine/tests/engine_dense/mod.rs"]
mod engine_dense;

use std::hint::black_box;
use std::time::Duration;

use bench::{calibrated_model, env_setting, network_rate, percentile, simulator_frames, timed};
use spikedrive_engine::{Engine, FrameInput, Inference};
use spikedrive_model::{Model, Preset, Variant};

/// Timed passes over the frame set for the engine.
const ENGINE_PASSES: usize = 5;

fn main() -> anyhow::Result<()> {
    let n = env_setting("SPIKEDRIVE_BENCH_FRAMES")?.unwrap_or(40);
    let preset = Preset::by_name("paper")?;
    let frames = simulator_frames(preset.policy_frequency, &preset.sensors, n)?;
    let (gain, model) = match env_setting::<f32>("SPIKEDRIVE_BENCH_GAIN")? {
        Some(gain) => (
            gain,
            Model::random_with_gain(Variant::Fuzzy, &preset, 1, gain)?,
        ),
        None => calibrated_model(&preset, &frames)?,
    };
    let mut engine = Engine::new(&model)?;
    let (mut wall, mut cpu) = (
        Vec::with_capacity(n * ENGINE_PASSES),
        Vec::with_capacity(n * ENGINE_PASSES),
    );
    for _ in 0..ENGINE_PASSES {
        for (bev, pseudo, seed) in &frames {
            let (result, w, c) = timed(|| {
                engine
                    .infer(&FrameInput {
                        bev,
                        pseudo,
                        seed: *seed,
                    })
                    .map(|inf| inf.q[0])
            });
            black_box(result?);
            wall.push(w);
            cpu.push(c);
        }
    }
    let sample = engine
        .infer(&FrameInput {
            bev: &frames[0].0,
            pseudo: &frames[0].1,
            seed: frames[0].2,
        })?
        .clone();
    let mut dense = engine_dense::DenseNet::new(&model, false);
    let (_, dense_wall, dense_cpu) = timed(|| {
        for (bev, pseudo, seed) in &frames {
            black_box(dense.run(bev, pseudo, *seed).q);
        }
    });
    report(
        gain,
        &sample,
        &mut wall,
        &mut cpu,
        (dense_wall / n as u32, dense_cpu / n as u32),
    );
    Ok(())
}

fn report(
    gain: f32,
    inf: &Inference,
    wall: &mut [Duration],
    cpu: &mut [Duration],
    dense: (Duration, Duration),
) {
    println!(
        "engine benchmark: paper preset, fuzzy variant, random weights gain {gain}, one thread"
    );
    println!(
        "{:<14} {:>9} {:>12} {:>9}",
        "layer", "rate %", "syn ops", "MACs"
    );
    for l in &inf.layers {
        println!(
            "{:<14} {:>9.2} {:>12} {:>9}",
            l.name,
            100.0 * l.firing_rate,
            l.counts.synaptic_ops,
            l.counts.macs
        );
    }
    println!(
        "network firing rate (conv..head LIF layers): {:.2}%",
        100.0 * network_rate(inf)
    );
    println!(
        "synaptic ops/frame {}  MACs/frame {}  dense-ANN MACs {}  energy {:.1} nJ vs ANN {:.1} nJ (fp32)",
        inf.total.synaptic_ops,
        inf.total.macs,
        inf.dense_macs,
        inf.energy.fp32_pj / 1e3,
        inf.energy.ann_fp32_pj / 1e3
    );
    let mut best = best_per_frame(cpu, cpu.len() / ENGINE_PASSES);
    for (clock, times, dense) in [("thread CPU", cpu, dense.1), ("wall", wall, dense.0)] {
        times.sort();
        let mean = times.iter().sum::<Duration>() / times.len() as u32;
        println!(
            "{clock:>10}: event-driven p50 {:?} p99 {:?} max {:?} mean {:?} ({:.0} frames/s); dense {:?} ({:.1} frames/s); ratio {:.1}x",
            percentile(times, 0.5),
            percentile(times, 0.99),
            times[times.len() - 1],
            mean,
            1.0 / mean.as_secs_f64(),
            dense,
            1.0 / dense.as_secs_f64(),
            dense.as_secs_f64() / mean.as_secs_f64()
        );
    }
    best.sort();
    println!(
        "each frame's best of {ENGINE_PASSES} passes (thread CPU; the frames' own costs, without \
         other tenants' bursts): p50 {:?} p99 {:?} max {:?}",
        percentile(&best, 0.5),
        percentile(&best, 0.99),
        best[best.len() - 1]
    );
}

/// The shortest of each frame's times, `times` holding the passes one after the other.
fn best_per_frame(times: &[Duration], frames: usize) -> Vec<Duration> {
    (0..frames)
        .map(|f| {
            let passes = times.iter().skip(f).step_by(frames);
            *passes.min().expect("at least one pass")
        })
        .collect()
}
