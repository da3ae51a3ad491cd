//! Fixed reference policies and whole-episode rollouts, exactly as the Python baseline figures of
//! `tests/data/python_highway_baseline.txt` were recorded (docs/highway-v0.md §11): one episode per
//! seed, `reset(seed=s)`, then steps until terminated or truncated; the random policy draws
//! `default_rng(1000 + s).integers(5)`.

use std::convert::Infallible;

use crate::action::Action;
use crate::env::Env;
use crate::rng::Generator;

/// Offset of the random policy's own RNG seed from the episode seed (docs/highway-v0.md §11).
pub const RANDOM_POLICY_SEED_OFFSET: u64 = 1000;
/// `Discrete(5)`: the number of meta-actions the random policy draws from.
const ACTION_COUNT: std::num::NonZeroU32 =
    std::num::NonZeroU32::new(Action::ALL.len() as u32).unwrap();

/// A policy that needs no observation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FixedPolicy {
    /// Always IDLE (1).
    Idle,
    /// Always FASTER (3).
    Faster,
    /// Uniform over the 5 actions from `numpy.random.default_rng(1000 + seed)`, independent of the env's RNG.
    Random,
}

/// Outcome of one episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeSummary {
    /// Sum of the step rewards.
    pub total_reward: f64,
    /// Number of policy steps.
    pub length: usize,
    /// The ego had crashed when the episode ended.
    pub crashed: bool,
}

/// The action stream of a [`FixedPolicy`] for one episode seed.
#[derive(Debug, Clone)]
pub struct PolicyDriver {
    policy: FixedPolicy,
    rng: Generator,
}

impl PolicyDriver {
    /// The driver for the episode on `seed` (the random policy seeds its own RNG with 1000 + seed).
    pub fn new(policy: FixedPolicy, seed: u64) -> Self {
        Self {
            policy,
            rng: Generator::from_seed(seed.wrapping_add(RANDOM_POLICY_SEED_OFFSET)),
        }
    }

    /// The next action; the random policy makes one `integers(5)` draw per call.
    pub fn next_action(&mut self) -> Action {
        match self.policy {
            FixedPolicy::Idle => Action::Idle,
            FixedPolicy::Faster => Action::Faster,
            // `Generator.integers(5)` is the same buffered Lemire draw as `choice(5)`.
            FixedPolicy::Random => Action::ALL[self.rng.choice(ACTION_COUNT) as usize],
        }
    }
}

/// Runs one episode of `policy` on `reset(Some(seed))` until terminated or truncated.
pub fn run_episode(env: &mut Env, seed: u64, policy: FixedPolicy) -> EpisodeSummary {
    let Ok(summary) = run_episode_observed(env, seed, policy, |_, _| Ok::<(), Infallible>(()));
    summary
}

/// [`run_episode`] that calls `observe(env, k)` after the reset (k = 0) and after each step k = 1, 2, …;
/// the first error of `observe` ends the episode and is returned.
pub fn run_episode_observed<E>(
    env: &mut Env,
    seed: u64,
    policy: FixedPolicy,
    mut observe: impl FnMut(&Env, usize) -> Result<(), E>,
) -> Result<EpisodeSummary, E> {
    env.reset(Some(seed));
    observe(env, 0)?;
    let mut driver = PolicyDriver::new(policy, seed);
    let mut summary = EpisodeSummary {
        total_reward: 0.0,
        length: 0,
        crashed: false,
    };
    loop {
        let out = env.step(driver.next_action());
        summary.total_reward += out.reward;
        summary.length += 1;
        observe(env, summary.length)?;
        if out.terminated || out.truncated {
            summary.crashed = out.info.crashed;
            return Ok(summary);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::HighwayConfig;

    #[test]
    fn empty_road_idle_episode_runs_to_duration() {
        let config = HighwayConfig {
            vehicles_count: 0,
            duration: 3.0,
            ..Default::default()
        };
        let mut env = Env::new(config).expect("valid");
        let s = run_episode(&mut env, 5, FixedPolicy::Idle);
        assert_eq!(s.length, 3);
        assert!(!s.crashed);
        // Alone at 25 m/s in its spawn lane: each reward is (0.1·lane/3 + 0.4·0.5 + 1) / 1.5.
        let lane = env.controls()[0].target_lane as f64;
        let per_step = (0.1 * lane / 3.0 + 0.2 + 1.0) / 1.5;
        assert!(
            (s.total_reward - 3.0 * per_step).abs() < 1e-12,
            "{}",
            s.total_reward
        );
    }

    #[test]
    fn observer_sees_reset_and_every_step_and_can_stop() {
        let config = HighwayConfig {
            vehicles_count: 0,
            duration: 4.0,
            ..Default::default()
        };
        let mut env = Env::new(config).expect("valid");
        let mut seen = Vec::new();
        let s = run_episode_observed(&mut env, 1, FixedPolicy::Faster, |env, k| {
            seen.push((k, env.time()));
            Ok::<(), ()>(())
        })
        .expect("observer never fails");
        assert_eq!(s.length, 4);
        assert_eq!(seen, [(0, 0.0), (1, 1.0), (2, 2.0), (3, 3.0), (4, 4.0)]);
        let stopped = run_episode_observed(&mut env, 1, FixedPolicy::Idle, |_, k| {
            if k == 2 { Err(k) } else { Ok(()) }
        });
        assert_eq!(stopped, Err(2));
    }

    #[test]
    fn random_policy_is_reproducible() {
        let config = HighwayConfig {
            vehicles_count: 5,
            duration: 5.0,
            ..Default::default()
        };
        let mut env = Env::new(config).expect("valid");
        let a = run_episode(&mut env, 2, FixedPolicy::Random);
        let b = run_episode(&mut env, 2, FixedPolicy::Random);
        assert_eq!(a, b);
    }
}
