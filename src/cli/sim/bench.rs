//! `spikedrive sim --bench`: full multimodal env steps per second on one core (env step + the four
//! paper-preset sensors), next to the env step alone, and the ratio to the Python lockstep figure.

use std::num::NonZeroU32;
use std::time::{Duration, Instant};

use anyhow::Result;
use serde::Serialize;
use spikedrive_highway::rng::Generator;
use spikedrive_highway::{Action, Env, HighwayConfig, SensorSuite};

/// Python HighwayEnv lockstep grayscale + lidar + kinematics (3 envs), median steps/s, offscreen
/// rendering, 2-core x86-64 VM (docs/highway-v0.md §11).
pub(crate) const PYTHON_LOCKSTEP_STEPS_PER_S: f64 = 1.72;
/// `Discrete(5)`.
const ACTIONS: NonZeroU32 = NonZeroU32::new(Action::ALL.len() as u32).unwrap();

/// Throughput of one measured configuration.
#[derive(Debug, Clone, Copy, Serialize)]
pub(crate) struct Throughput {
    /// 1 / median per-step time (the statistic the Python baseline reports).
    pub(crate) median_steps_per_s: f64,
    /// Steps / total step time.
    pub(crate) mean_steps_per_s: f64,
}

/// The benchmark's result.
#[derive(Debug, Clone, Copy, Serialize)]
pub(crate) struct Report {
    pub(crate) steps: usize,
    /// Env step + grayscale + LiDAR + kinematics/IMU + pseudo-image.
    pub(crate) multimodal: Throughput,
    /// Env step alone.
    pub(crate) step_only: Throughput,
    pub(crate) python_lockstep_steps_per_s: f64,
    /// multimodal median / Python lockstep median.
    pub(crate) speedup_vs_python: f64,
}

/// Runs `steps` timed steps of uniformly random actions (seeded by `seed`) in each configuration;
/// finished episodes are reset on the next seed, outside the timed region (as the Python script does).
pub(crate) fn run(steps: usize, seed: u64) -> Result<Report> {
    let mut suite = SensorSuite::paper()?;
    let multimodal = measure(steps, seed, |env| Ok(suite.observe(env)?))?;
    let step_only = measure(steps, seed, |_| Ok(()))?;
    Ok(Report {
        steps,
        multimodal,
        step_only,
        python_lockstep_steps_per_s: PYTHON_LOCKSTEP_STEPS_PER_S,
        speedup_vs_python: multimodal.median_steps_per_s / PYTHON_LOCKSTEP_STEPS_PER_S,
    })
}

fn measure(
    steps: usize,
    seed: u64,
    mut observe: impl FnMut(&Env) -> Result<()>,
) -> Result<Throughput> {
    let mut env = Env::new(HighwayConfig::default())?;
    let mut actions = Generator::from_seed(seed);
    let mut episode_seed = seed;
    env.reset(Some(episode_seed));
    let mut times = Vec::with_capacity(steps);
    while times.len() < steps {
        let action = Action::ALL[actions.choice(ACTIONS) as usize];
        let start = Instant::now();
        let out = env.step(action);
        observe(&env)?;
        times.push(start.elapsed());
        if out.terminated || out.truncated {
            episode_seed = episode_seed.wrapping_add(1);
            env.reset(Some(episode_seed));
        }
    }
    let total: Duration = times.iter().sum();
    times.sort_unstable();
    let median = times[times.len() / 2];
    Ok(Throughput {
        median_steps_per_s: 1.0 / median.as_secs_f64(),
        mean_steps_per_s: steps as f64 / total.as_secs_f64(),
    })
}
