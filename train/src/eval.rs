//! Evaluation during training: the greedy online network drives one episode per test seed, all
//! episodes stepped in lockstep so that each decision is one batched forward pass. Reports the paper's
//! three metrics (paper §VI-D): mean return, mean ego speed, crash frequency; and, for the held-out
//! seeds, every episode's seed, return, mean speed, crash, length and the count of each action taken.

use serde::{Deserialize, Serialize};
use spikedrive_engine::episode_frame_seed;
use spikedrive_highway::{Action, Env, HighwayConfig};

use crate::dqn::Dqn;
use crate::error::RunError;
use crate::observe::Observer;

/// Results of one evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    /// Test episodes driven.
    pub episodes: u64,
    /// First test seed (episode i uses `first_seed + i`).
    pub first_seed: u64,
    /// Mean undiscounted return.
    pub mean_return: f64,
    /// Mean over episodes of the episode's mean ego speed [m/s].
    pub mean_speed: f64,
    /// Fraction of episodes that ended in a crash.
    pub crash_rate: f64,
    /// Mean episode length in decisions.
    pub mean_length: f64,
    /// Return of each episode.
    pub returns: Vec<f64>,
}

/// Per-episode totals, folded into an [`EvalResult`].
#[derive(Clone, Debug, Default)]
pub struct EpisodeStats {
    /// Sum of rewards.
    pub ret: f64,
    /// Sum of ego speeds after each step.
    pub speed_sum: f64,
    /// Decisions taken.
    pub length: u64,
    /// Whether it ended in a crash.
    pub crashed: bool,
    /// How often each action was taken, in [`Action::ALL`] order.
    pub action_counts: [u64; ACTIONS],
}

/// highway-v0's number of actions.
pub const ACTIONS: usize = Action::ALL.len();

impl EpisodeStats {
    /// Mean ego speed over the episode's steps.
    pub fn mean_speed(&self) -> f64 {
        self.speed_sum / self.length.max(1) as f64
    }
}

/// Every episode of one evaluation, as parallel arrays in seed order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeTable {
    /// Episode seeds.
    pub seeds: Vec<u64>,
    /// Mean ego speed of each episode [m/s].
    pub speeds: Vec<f64>,
    /// Whether each episode ended in a crash.
    pub crashed: Vec<bool>,
    /// Decisions of each episode.
    pub lengths: Vec<u64>,
    /// Per episode, how often each action was taken, in `actions_order`.
    pub action_counts: Vec<[u64; ACTIONS]>,
    /// HighwayEnv's action names in index order.
    pub actions_order: Vec<String>,
}

impl EpisodeTable {
    /// The table of finished episodes on seeds `first_seed`, `first_seed + 1`, ...
    pub fn from_episodes(first_seed: u64, eps: &[EpisodeStats]) -> EpisodeTable {
        EpisodeTable {
            seeds: (first_seed..).take(eps.len()).collect(),
            speeds: eps.iter().map(EpisodeStats::mean_speed).collect(),
            crashed: eps.iter().map(|e| e.crashed).collect(),
            lengths: eps.iter().map(|e| e.length).collect(),
            action_counts: eps.iter().map(|e| e.action_counts).collect(),
            actions_order: Action::ALL.iter().map(|a| a.name().to_owned()).collect(),
        }
    }
}

impl EvalResult {
    /// Aggregates finished episodes (at least one).
    pub fn from_episodes(first_seed: u64, eps: &[EpisodeStats]) -> EvalResult {
        let n = eps.len().max(1) as f64;
        let mean = |f: &dyn Fn(&EpisodeStats) -> f64| eps.iter().map(f).sum::<f64>() / n;
        EvalResult {
            episodes: eps.len() as u64,
            first_seed,
            mean_return: mean(&|e| e.ret),
            mean_speed: mean(&|e| e.mean_speed()),
            crash_rate: mean(&|e| f64::from(u8::from(e.crashed))),
            mean_length: mean(&|e| e.length as f64),
            returns: eps.iter().map(|e| e.ret).collect(),
        }
    }
}

/// Drives `episodes` greedy episodes on seeds `first_seed..first_seed + episodes`.
pub fn evaluate(
    dqn: &Dqn,
    env_cfg: &HighwayConfig,
    observer: &mut Observer,
    first_seed: u64,
    episodes: u64,
) -> Result<EvalResult, RunError> {
    let stats = drive(dqn, env_cfg, observer, first_seed, episodes)?;
    Ok(EvalResult::from_episodes(first_seed, &stats))
}

/// Drives `episodes` greedy episodes on seeds `first_seed..first_seed + episodes`; their totals.
pub fn drive(
    dqn: &Dqn,
    env_cfg: &HighwayConfig,
    observer: &mut Observer,
    first_seed: u64,
    episodes: u64,
) -> Result<Vec<EpisodeStats>, RunError> {
    let (bl, pl) = (observer.bev_len(), observer.pseudo_len());
    let mut envs = Vec::with_capacity(episodes as usize);
    for i in 0..episodes {
        let mut env = Env::new(env_cfg.clone())?;
        env.reset(Some(first_seed + i));
        envs.push(env);
    }
    let mut stats = vec![EpisodeStats::default(); envs.len()];
    let mut alive: Vec<usize> = (0..envs.len()).collect();
    let (mut bev, mut pseudo) = (vec![], vec![]);
    while !alive.is_empty() {
        bev.resize(alive.len() * bl, 0);
        pseudo.resize(alive.len() * pl, 0.0);
        for (j, &i) in alive.iter().enumerate() {
            observer.observe(
                &envs[i],
                &mut bev[j * bl..(j + 1) * bl],
                &mut pseudo[j * pl..(j + 1) * pl],
            )?;
        }
        let seeds: Vec<u64> = alive
            .iter()
            .map(|&i| episode_frame_seed(first_seed + i as u64, stats[i].length))
            .collect();
        let actions = dqn.greedy(&bev, &pseudo, &seeds);
        let mut still = Vec::with_capacity(alive.len());
        for (&i, &a) in alive.iter().zip(&actions) {
            let out = envs[i].step(Action::ALL[a as usize]);
            let s = &mut stats[i];
            s.ret += out.reward;
            s.speed_sum += out.info.speed;
            s.length += 1;
            s.crashed |= out.info.crashed;
            s.action_counts[a as usize] += 1;
            if !(out.terminated || out.truncated) {
                still.push(i);
            }
        }
        alive = still;
    }
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn aggregates_the_three_metrics() {
        let eps = [
            EpisodeStats {
                ret: 10.0,
                speed_sum: 50.0,
                length: 2,
                crashed: true,
                action_counts: [0, 1, 0, 1, 0],
            },
            EpisodeStats {
                ret: 20.0,
                speed_sum: 90.0,
                length: 3,
                crashed: false,
                action_counts: [0, 0, 0, 0, 3],
            },
        ];
        let r = EvalResult::from_episodes(7, &eps);
        assert_eq!(
            (r.episodes, r.first_seed, r.mean_return, r.mean_speed),
            (2, 7, 15.0, 27.5)
        );
        assert_eq!(
            (r.crash_rate, r.mean_length, r.returns),
            (0.5, 2.5, vec![10.0, 20.0])
        );
        let t = EpisodeTable::from_episodes(7, &eps);
        assert_eq!(
            (t.seeds, t.speeds, t.crashed, t.lengths),
            (vec![7, 8], vec![25.0, 30.0], vec![true, false], vec![2, 3])
        );
        assert_eq!(t.action_counts, vec![[0, 1, 0, 1, 0], [0, 0, 0, 0, 3]]);
        assert_eq!(t.actions_order[4], "SLOWER");
    }
}
