//! What the benchmarks share (those of `benches/` and `train/benches/`): simulator frames,
//! thread-CPU timing and percentiles, and the pieces of their command lines.

#![allow(dead_code)] // each benchmark uses its own part

use std::time::{Duration, Instant};

use spikedrive_engine::{Engine, FrameInput, Inference};
use spikedrive_highway::{Action, Env};
use spikedrive_model::{Model, Preset, SensorGeometry, Variant};
use spikedrive_scene::{SensorRig, highway_config};

/// Frames between episode resets when collecting frames.
const STEPS_PER_EPISODE: usize = 10;
/// Initialisation gains tried, smallest first.
const GAINS: [f32; 7] = [1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0];
/// Lower end of the realistic range of firing rates (brief: 5-20%).
const TARGET_RATE: f64 = 0.05;

/// One frame as the engine reads it: BEV bytes, pseudo-image, rate-encoder seed.
pub(crate) type Frame = (Vec<u8>, Vec<f32>, u64);

/// `n` frames of `sensors` from seeded highway-v0 episodes under the IDLE action (a reset every
/// ten frames, episode k seeded with its first frame's index).
pub(crate) fn simulator_frames(
    policy_frequency: f64,
    sensors: &SensorGeometry,
    n: usize,
) -> anyhow::Result<Vec<Frame>> {
    let mut env = Env::new(highway_config(policy_frequency)?)?;
    let rig = SensorRig::new(sensors)?;
    let mut obs = rig.observation();
    let mut frames = Vec::with_capacity(n);
    for k in 0..n {
        if k % STEPS_PER_EPISODE == 0 {
            env.reset(Some(k as u64));
        } else {
            env.step(Action::Idle);
        }
        rig.observe(&env, &mut obs)?;
        frames.push((obs.bev.clone(), obs.pseudo.clone(), k as u64));
    }
    Ok(frames)
}

/// CPU time of the calling thread: unlike wall time it does not count the time other processes
/// held the core (the build machine is shared).
pub(crate) fn thread_cpu_time() -> Duration {
    clock_time(libc::CLOCK_THREAD_CPUTIME_ID)
}

/// CPU time of the whole process, every thread.
pub(crate) fn process_cpu_time() -> Duration {
    clock_time(libc::CLOCK_PROCESS_CPUTIME_ID)
}

fn clock_time(clock: libc::clockid_t) -> Duration {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the CPU-time clocks are always supported on Linux.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

/// Wall-clock and thread-CPU time of `f`.
pub(crate) fn timed<T>(f: impl FnOnce() -> T) -> (T, Duration, Duration) {
    let (wall, cpu) = (Instant::now(), thread_cpu_time());
    let out = f();
    (out, wall.elapsed(), thread_cpu_time() - cpu)
}

/// The `p` quantile (0..=1) of sorted times, nearest rank.
pub(crate) fn percentile(sorted: &[Duration], p: f64) -> Duration {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// p50, p99 and max of `times` (sorted in place).
pub(crate) fn quantiles(times: &mut [Duration]) -> [Duration; 3] {
    times.sort();
    [
        percentile(times, 0.5),
        percentile(times, 0.99),
        times[times.len() - 1],
    ]
}

/// Milliseconds with three decimals, for tables.
pub(crate) fn ms(d: Duration) -> String {
    format!("{:.3}", d.as_secs_f64() * 1e3)
}

/// The CPU's model name (`/proc/cpuinfo`) and the number of CPUs this process may use.
pub(crate) fn host() -> String {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = cpuinfo
        .lines()
        .find_map(|l| l.strip_prefix("model name"))
        .and_then(|l| l.split(':').nth(1))
        .map_or("unknown CPU", str::trim)
        .to_string();
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    let avx512 = cpuinfo.contains(" avx512f");
    format!(
        "{model}, {cpus} CPUs, {}",
        if avx512 { "AVX-512" } else { "no AVX-512" }
    )
}

/// The 1, 5 and 15 minute load averages.
pub(crate) fn load_average() -> String {
    let text = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    text.split_whitespace()
        .take(3)
        .collect::<Vec<_>>()
        .join(" ")
}

/// Spikes / (neurons x T) over the conv, embedding, attention-projection, feed-forward and head
/// LIF layers (encoders and score neurons excluded).
pub(crate) fn network_rate(inf: &Inference) -> f64 {
    let hidden = inf
        .layers
        .iter()
        .filter(|l| l.neurons > 0 && !l.name.starts_with("enc.") && l.name != "attn.score");
    let (spikes, slots) = hidden.fold((0u64, 0u64), |(s, n), l| {
        (s + l.counts.spikes, n + l.neurons)
    });
    spikes as f64 / (slots as f64 * inf.time_steps as f64)
}

/// A `fuzzy` model of `preset` with random weights (seed 1) at the smallest gain of [`GAINS`] whose
/// trunk-to-head firing rate on the first frames reaches [`TARGET_RATE`]; returns the gain too.
pub(crate) fn calibrated_model(preset: &Preset, frames: &[Frame]) -> anyhow::Result<(f32, Model)> {
    let probe = &frames[..frames.len().min(4)];
    for gain in GAINS {
        let model = Model::random_with_gain(Variant::Fuzzy, preset, 1, gain)?;
        let mut engine = Engine::new(&model)?;
        let mut rate = 0.0;
        for (bev, pseudo, seed) in probe {
            rate += network_rate(engine.infer(&FrameInput {
                bev,
                pseudo,
                seed: *seed,
            })?) / probe.len() as f64;
        }
        if rate >= TARGET_RATE || gain == GAINS[GAINS.len() - 1] {
            return Ok((gain, model));
        }
    }
    unreachable!("the last gain always returns")
}

/// What `cargo bench` passes to a benchmark without a harness (`--bench`), accepted and ignored
/// by a benchmark's command line (`#[command(flatten)]`).
#[derive(clap::Args)]
pub(crate) struct CargoBench {
    #[arg(long, hide = true)]
    bench: bool,
}

/// A command-line value that must be a positive, finite number (a rate, a duration).
pub(crate) fn positive_f64(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err("a positive number".to_owned()),
    }
}

/// The value of the environment variable `name` (a benchmark's setting): `None` where it is not
/// set, an error naming it where it is set but does not parse.
pub(crate) fn env_setting<T: std::str::FromStr>(name: &str) -> anyhow::Result<Option<T>>
where
    T::Err: std::fmt::Display,
{
    match std::env::var(name) {
        Err(_) => Ok(None),
        Ok(v) => v
            .parse()
            .map(Some)
            .map_err(|e| anyhow::anyhow!("{name}={v:?}: {e}")),
    }
}
