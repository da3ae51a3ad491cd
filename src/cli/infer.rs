//! `spikedrive infer`: runs a model folder through the event-driven engine on recorded or random
//! frames and prints, per frame, the Q-values, the action, op counts and the time taken.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use spikedrive_engine::{Engine, FrameInput, Inference};
use spikedrive_model::Model;

/// Arguments of `spikedrive infer`.
#[derive(clap::Args)]
#[command(
    after_help = "A frames FILE is raw frames back to back: per frame the BEV bytes \
    ([first][second][channels], u8) then the pseudo-image ([first][second][channels], f32 \
    little-endian, values in [0, 1]), at the model's sensor sizes. Frame k uses rate-encoder seed k.\n\
    --random N draws N frames of uniform noise from --seed."
)]
pub(crate) struct Args {
    /// Model folder (manifest.json + model.safetensors).
    #[arg(long, value_name = "DIR")]
    model: PathBuf,
    /// Raw frames file (see below).
    #[arg(
        long,
        value_name = "FILE",
        conflicts_with = "random",
        required_unless_present = "random"
    )]
    frames: Option<PathBuf>,
    /// Number of random frames instead of a file.
    #[arg(long, value_name = "N")]
    random: Option<usize>,
    /// Seed of the random frames.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// One JSON object per frame (the full per-layer accounting) instead of text.
    #[arg(long)]
    json: bool,
}

/// One frame's input, owned.
struct Frame {
    bev: Vec<u8>,
    pseudo: Vec<f32>,
}

pub(crate) fn run(args: Args) -> anyhow::Result<()> {
    let model = Model::load(&args.model)
        .with_context(|| format!("loading the model in {}", args.model.display()))?;
    let mut engine = Engine::new(&model).context("building the engine")?;
    let lens = engine.input_lens();
    let frames = match (&args.frames, args.random) {
        (Some(path), _) => read_frames(path, lens)?,
        (None, Some(n)) => random_frames(n, lens, args.seed),
        (None, None) => bail!("give --frames FILE or --random N"),
    };
    let mut times = Vec::with_capacity(frames.len());
    for (k, frame) in frames.iter().enumerate() {
        let input = FrameInput {
            bev: &frame.bev,
            pseudo: &frame.pseudo,
            seed: k as u64,
        };
        let start = Instant::now();
        let inf = engine.infer(&input).with_context(|| format!("frame {k}"))?;
        let time = start.elapsed();
        times.push(time);
        if args.json {
            let line = serde_json::json!({ "frame": k, "time_us": time.as_secs_f64() * 1e6, "inference": inf });
            println!("{line}");
        } else {
            print_frame(k, inf, time);
        }
    }
    if !args.json {
        print_summary(model.variant().name(), &mut times);
    }
    Ok(())
}

fn read_frames(path: &PathBuf, (nb, np): (usize, usize)) -> anyhow::Result<Vec<Frame>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let size = nb + 4 * np;
    if bytes.is_empty() || bytes.len() % size != 0 {
        bail!(
            "{}: {} bytes is not a whole number of {size}-byte frames ({nb} BEV bytes + {np} f32)",
            path.display(),
            bytes.len()
        );
    }
    Ok(bytes
        .chunks_exact(size)
        .map(|f| Frame {
            bev: f[..nb].to_vec(),
            pseudo: f[nb..]
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
        })
        .collect())
}

/// Uniform noise frames from a xorshift64 stream seeded by `seed`.
fn random_frames(n: usize, (nb, np): (usize, usize), seed: u64) -> Vec<Frame> {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    (0..n)
        .map(|_| Frame {
            bev: (0..nb).map(|_| (next() >> 56) as u8).collect(),
            pseudo: (0..np)
                .map(|_| (next() >> 40) as f32 / (1u64 << 24) as f32)
                .collect(),
        })
        .collect()
}

fn print_frame(k: usize, inf: &Inference, time: Duration) {
    let q: Vec<String> = inf.q.iter().map(|v| format!("{v:.4}")).collect();
    // A quantized model runs in integers: its estimate uses the int8 constants.
    let (energy, arithmetic) = match inf.quantized_bits {
        Some(_) => ((inf.energy.int8_pj, inf.energy.ann_int8_pj), "int8"),
        None => ((inf.energy.fp32_pj, inf.energy.ann_fp32_pj), "fp32"),
    };
    println!(
        "frame {k}: action {} Q [{}]  syn ops {}  MACs {}  spikes {}  rate {:.2}%  energy ({arithmetic}) {:.1} nJ (ANN {:.1} nJ)  {:.0} us",
        inf.action,
        q.join(", "),
        inf.total.synaptic_ops,
        inf.total.macs,
        inf.total.spikes,
        100.0 * inf.firing_rate,
        energy.0 / 1e3,
        energy.1 / 1e3,
        time.as_secs_f64() * 1e6
    );
}

fn print_summary(variant: &str, times: &mut [Duration]) {
    if times.is_empty() {
        return;
    }
    times.sort();
    let pick = |p: f64| times[((times.len() - 1) as f64 * p).round() as usize].as_secs_f64() * 1e6;
    println!(
        "{variant}: {} frames, latency p50 {:.0} us, p99 {:.0} us, max {:.0} us",
        times.len(),
        pick(0.5),
        pick(0.99),
        pick(1.0)
    );
}
