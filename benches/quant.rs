//! The integer engine of a quantized model against the f32 engine of its source, on the same
//! highway-v0 frames and the same core, frame by frame alternately (the order swapped every
//! frame), so both see the same machine load: the shipped model (`models/default`, `cpu` preset)
//! and a `paper`-preset `fuzzy` model with random weights (gain `SPIKEDRIVE_BENCH_GAIN`, default
//! 3), each quantized to 8 bits with per-channel scales. Prints the host CPU, the speed ratios
//! first, then each engine's thread-CPU percentiles, the decisions on which both engines agree,
//! and the per-frame synaptic ops and energy (int8 constants for the integer engine).
//!
//! `cargo bench --bench quant`; `SPIKEDRIVE_BENCH_FRAMES` sets the frames (default 100); the
//! output of a run is kept in docs/bench/quant.txt. Not part of CI.

#[path = "common/bench.rs"]
mod bench;

use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

use bench::{Frame, percentile, simulator_frames, timed};
use spikedrive_engine::{Engine, FrameInput, Inference};
use spikedrive_model::{Granularity, Model, Preset, Variant};

/// Timed passes over the frame set.
const PASSES: usize = 5;

fn main() -> anyhow::Result<()> {
    let n = bench::env_setting("SPIKEDRIVE_BENCH_FRAMES")?.unwrap_or(100);
    let gain = bench::env_setting("SPIKEDRIVE_BENCH_GAIN")?.unwrap_or(3.0f32);
    println!("host: {}", bench::host());
    let shipped = Model::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default"))?;
    let paper = Model::random_with_gain(Variant::Fuzzy, &Preset::by_name("paper")?, 1, gain)?;
    for (name, model) in [
        ("shipped model (cpu preset)".to_owned(), shipped),
        (format!("paper preset, random weights gain {gain}"), paper),
    ] {
        let m = model.manifest();
        let frames = simulator_frames(m.policy_frequency, &m.sensors, n)?;
        let int8 = model.quantize(8, Granularity::Channel)?;
        compare(&name, &model, &int8, &frames)?;
    }
    Ok(())
}

/// Thread-CPU times of each engine per frame and pass, and both engines' last inference per frame.
struct Timings {
    f32: Vec<Duration>,
    int8: Vec<Duration>,
    agree: usize,
    /// Sums over the frames of the last pass: mean |Q_f32 - Q_int8| over actions, and the f32
    /// Q-values' spread (max - min).
    q_difference: f64,
    q_spread: f64,
    sample: (Inference, Inference),
}

fn compare(name: &str, model: &Model, int8: &Model, frames: &[Frame]) -> anyhow::Result<()> {
    let mut engines = [Engine::new(model)?, Engine::new(int8)?];
    let mut t = Timings {
        f32: Vec::new(),
        int8: Vec::new(),
        agree: 0,
        q_difference: 0.0,
        q_spread: 0.0,
        sample: (
            infer(&mut engines[0], &frames[0])?,
            infer(&mut engines[1], &frames[0])?,
        ),
    };
    for pass in 0..=PASSES {
        for (k, frame) in frames.iter().enumerate() {
            let order = if k % 2 == 0 { [0, 1] } else { [1, 0] };
            let mut results = [None, None];
            for e in order {
                let (inference, _, cpu) = timed(|| infer(&mut engines[e], frame));
                results[e] = Some(black_box(inference?));
                // Pass 0 warms the caches and is not counted.
                if pass > 0 {
                    [&mut t.f32, &mut t.int8][e].push(cpu);
                }
            }
            if let (true, [Some(f), Some(q)]) = (pass == PASSES, &results) {
                t.agree += usize::from(f.action == q.action);
                let diff = f.q.iter().zip(&q.q).map(|(a, b)| f64::from((a - b).abs()));
                t.q_difference += diff.sum::<f64>() / f.q.len() as f64;
                let (lo, hi) =
                    f.q.iter()
                        .fold((f32::MAX, f32::MIN), |(l, h), &v| (l.min(v), h.max(v)));
                t.q_spread += f64::from(hi - lo);
            }
        }
    }
    report(name, frames.len(), &mut t);
    Ok(())
}

fn infer(engine: &mut Engine, (bev, pseudo, seed): &Frame) -> anyhow::Result<Inference> {
    let input = FrameInput {
        bev,
        pseudo,
        seed: *seed,
    };
    Ok(engine.infer(&input)?.clone())
}

fn report(name: &str, frames: usize, t: &mut Timings) {
    t.f32.sort();
    t.int8.sort();
    let mean = |v: &[Duration]| v.iter().sum::<Duration>() / v.len() as u32;
    let ratio = |a: Duration, b: Duration| a.as_secs_f64() / b.as_secs_f64();
    println!("\n{name}: {frames} frames x {PASSES} passes, alternating, one thread (thread CPU)");
    println!(
        "  f32 / int8 time per frame: mean {:.2}x, p50 {:.2}x, p99 {:.2}x",
        ratio(mean(&t.f32), mean(&t.int8)),
        ratio(percentile(&t.f32, 0.5), percentile(&t.int8, 0.5)),
        ratio(percentile(&t.f32, 0.99), percentile(&t.int8, 0.99)),
    );
    for (engine, times) in [("f32 ", &t.f32), ("int8", &t.int8)] {
        println!(
            "  {engine}: p50 {:?} p99 {:?} mean {:?}",
            percentile(times, 0.5),
            percentile(times, 0.99),
            mean(times)
        );
    }
    println!(
        "  same greedy action: {}/{frames} frames; mean |Q_f32 - Q_int8| {:.4} against a mean f32 \
         spread (max - min over actions) of {:.4}",
        t.agree,
        t.q_difference / frames as f64,
        t.q_spread / frames as f64
    );
    let (f, q) = &t.sample;
    println!(
        "  frame 0: firing rate f32 {:.2}% int8 {:.2}%; synaptic ops f32 {} int8 {}; energy \
         f32 {:.1} nJ (fp32 constants), int8 {:.1} nJ (int8 constants)",
        100.0 * f.firing_rate,
        100.0 * q.firing_rate,
        f.total.synaptic_ops,
        q.total.synaptic_ops,
        f.energy.fp32_pj / 1e3,
        q.energy.int8_pj / 1e3
    );
}
