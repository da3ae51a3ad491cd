//! What the engine benchmarks share: thread-CPU timing, highway-v0 frames from the native
//! simulator and percentiles.

#![allow(dead_code)] // each benchmark uses a different subset

use std::time::{Duration, Instant};

use spikedrive_highway::{Action, Env};
use spikedrive_model::Preset;
use spikedrive_scene::{SensorRig, highway_config};

/// Frames between episode resets when collecting frames.
const STEPS_PER_EPISODE: usize = 10;

/// One frame: BEV bytes, pseudo-image values and the rate encoder's seed.
pub(crate) type Frame = (Vec<u8>, Vec<f32>, u64);

/// CPU time of the calling thread: unlike wall time it does not count the time other processes
/// held the core (the build machine is shared).
pub(crate) fn thread_cpu_time() -> Duration {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_THREAD_CPUTIME_ID is always supported on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

/// Wall-clock and thread-CPU time of `f`.
pub(crate) fn timed<T>(f: impl FnOnce() -> T) -> (T, Duration, Duration) {
    let (wall, cpu) = (Instant::now(), thread_cpu_time());
    let out = f();
    (out, wall.elapsed(), thread_cpu_time() - cpu)
}

/// `n` frames from seeded highway-v0 episodes under the IDLE action.
pub(crate) fn simulator_frames(preset: &Preset, n: usize) -> anyhow::Result<Vec<Frame>> {
    let mut env = Env::new(highway_config(preset.policy_frequency)?)?;
    let rig = SensorRig::new(&preset.sensors)?;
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

/// The value at fraction `p` of `sorted`.
pub(crate) fn percentile(sorted: &[Duration], p: f64) -> Duration {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}
