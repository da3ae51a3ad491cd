//! `spikedrive sim`: runs the native highway-v0 simulator from the command line — a scripted action
//! list printed step by step, fixed-policy statistics over many seeds, and (with the sensors) frame
//! recordings, a scene picture and the multimodal throughput benchmark.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::ValueEnum;
use serde_json::json;
use spikedrive_highway::{Action, Env, FixedPolicy, HighwayConfig, StepOutcome, run_episode};

/// Arguments of `spikedrive sim`.
#[derive(clap::Args, Debug)]
#[command(
    about = "Run the native highway-v0 simulator (HighwayEnv 1.12.1 dynamics)",
    long_about = "Run the native highway-v0 simulator (a re-implementation of HighwayEnv 1.12.1's dynamics, \
bit-compatible seeding).\n\n\
Modes:\n  \
--actions LIST        play a scripted action list on --seed, one line per step\n  \
--policy P            run --episodes episodes of a fixed policy on seeds --seed, --seed+1, ... and print\n                        \
mean return, mean length and crash count\n  \
--record DIR, --png FILE, --bench   sensor recordings, a scene picture, the throughput benchmark\n\n\
Actions are indices or names: 0 LANE_LEFT, 1 IDLE, 2 LANE_RIGHT, 3 FASTER, 4 SLOWER.\n\
The random policy draws numpy.random.default_rng(1000 + seed).integers(5) per step, exactly like the \
Python baseline script, so its returns are comparable seed by seed."
)]
pub struct Args {
    /// Episode seed (the first one with --policy).
    #[arg(long, default_value_t = 0)]
    seed: u64,

    /// Comma-separated actions to play, e.g. `1,3,3,0` or `IDLE,FASTER`. Steps continue past the end of
    /// the episode, as HighwayEnv allows.
    #[arg(long, value_delimiter = ',', value_parser = parse_action, conflicts_with = "policy", num_args = 1..)]
    actions: Option<Vec<Action>>,

    /// Fixed policy to evaluate.
    #[arg(long, value_enum)]
    policy: Option<PolicyArg>,

    /// Number of episodes of --policy (seeds --seed, --seed + 1, ...).
    #[arg(long, default_value_t = 1, requires = "policy", value_parser = clap::value_parser!(u64).range(1..))]
    episodes: u64,

    /// Print JSON (one object per step for --actions, one summary object for --policy).
    #[arg(long)]
    json: bool,

    /// highway-v0 configuration file (JSON with HighwayEnv's keys, e.g. {"lanes_count": 3}).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

/// `--policy` values.
#[derive(Clone, Copy, Debug, ValueEnum)]
enum PolicyArg {
    /// Always IDLE (1).
    Idle,
    /// Always FASTER (3).
    Faster,
    /// Uniform over the 5 actions from default_rng(1000 + seed).
    Random,
}

impl From<PolicyArg> for FixedPolicy {
    fn from(p: PolicyArg) -> Self {
        match p {
            PolicyArg::Idle => FixedPolicy::Idle,
            PolicyArg::Faster => FixedPolicy::Faster,
            PolicyArg::Random => FixedPolicy::Random,
        }
    }
}

/// Parses one action: an index 0..=4 or a HighwayEnv name (case-insensitive).
fn parse_action(s: &str) -> Result<Action, String> {
    let s = s.trim();
    if let Ok(index) = s.parse::<usize>() {
        return Action::try_from(index).map_err(|e| e.to_string());
    }
    Action::ALL.into_iter().find(|a| a.name().eq_ignore_ascii_case(s)).ok_or_else(|| {
        format!("`{s}` is not an action: use 0-4 or one of LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER")
    })
}

pub fn run(args: Args) -> Result<()> {
    let config = load_config(args.config.as_deref())?;
    let mut env = Env::new(config).context("invalid highway-v0 configuration")?;
    match (&args.actions, args.policy) {
        (Some(actions), _) => play_actions(&mut env, args.seed, actions, args.json),
        (None, Some(policy)) => {
            evaluate_policy(&mut env, args.seed, args.episodes, policy, args.json)
        }
        (None, None) => {
            bail!("nothing to do: give --actions LIST or --policy P (see `spikedrive sim --help`)")
        }
    }
}

fn load_config(path: Option<&std::path::Path>) -> Result<HighwayConfig> {
    let Some(path) = path else {
        return Ok(HighwayConfig::default());
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("parsing highway-v0 config {}", path.display()))
}

/// Plays `actions` after `reset(seed)`, printing the ego state and the step outcome per step.
fn play_actions(env: &mut Env, seed: u64, actions: &[Action], as_json: bool) -> Result<()> {
    env.reset(Some(seed));
    let mut out = std::io::stdout().lock();
    if !as_json {
        writeln!(
            out,
            "step action      x          y        heading   speed    reward   term  trunc crashed"
        )?;
    }
    for (k, &action) in actions.iter().enumerate() {
        let outcome = env.step(action);
        write_step(&mut out, env, k + 1, action, &outcome, as_json)?;
    }
    Ok(())
}

fn write_step(
    out: &mut impl Write,
    env: &Env,
    step: usize,
    action: Action,
    o: &StepOutcome,
    as_json: bool,
) -> Result<()> {
    let ego = env.ego();
    if as_json {
        let line = json!({
            "step": step, "action": action.index(),
            "x": ego.position[0], "y": ego.position[1], "heading": ego.heading, "speed": ego.speed,
            "reward": o.reward, "terminated": o.terminated, "truncated": o.truncated, "crashed": ego.crashed,
        });
        writeln!(out, "{line}")?;
    } else {
        writeln!(
            out,
            "{step:>4} {:<10} {:>10.4} {:>8.4} {:>9.5} {:>8.4} {:>8.5} {:>5} {:>5} {:>5}",
            action.name(),
            ego.position[0],
            ego.position[1],
            ego.heading,
            ego.speed,
            o.reward,
            o.terminated,
            o.truncated,
            ego.crashed
        )?;
    }
    Ok(())
}

/// Runs `episodes` episodes of `policy` on consecutive seeds and prints the statistics.
fn evaluate_policy(
    env: &mut Env,
    first_seed: u64,
    episodes: u64,
    policy: PolicyArg,
    as_json: bool,
) -> Result<()> {
    let mut returns = Vec::new();
    let mut lengths = Vec::new();
    let mut crashes = 0u64;
    for k in 0..episodes {
        let seed = first_seed
            .checked_add(k)
            .context("seed range overflows u64")?;
        let s = run_episode(env, seed, policy.into());
        returns.push(s.total_reward);
        lengths.push(s.length);
        crashes += u64::from(s.crashed);
    }
    let n = episodes as f64;
    let mean_return = returns.iter().sum::<f64>() / n;
    let std_return = (returns
        .iter()
        .map(|r| (r - mean_return).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    let mean_length = lengths.iter().sum::<usize>() as f64 / n;
    let name = policy
        .to_possible_value()
        .map(|v| v.get_name().to_owned())
        .unwrap_or_default();
    let mut out = std::io::stdout().lock();
    if as_json {
        let summary = json!({
            "policy": name, "first_seed": first_seed, "episodes": episodes,
            "mean_return": mean_return, "std_return": std_return, "mean_length": mean_length,
            "crashes": crashes, "returns": returns, "lengths": lengths,
        });
        writeln!(out, "{summary}")?;
    } else {
        writeln!(
            out,
            "policy {name}, seeds {first_seed}..{}: mean return {mean_return:.3} (std {std_return:.3}), \
             mean length {mean_length:.2}, crashes {crashes}/{episodes}",
            first_seed + episodes - 1
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn action_parser_accepts_indices_and_names() {
        assert_eq!(parse_action("0"), Ok(Action::LaneLeft));
        assert_eq!(parse_action(" faster "), Ok(Action::Faster));
        assert_eq!(parse_action("LANE_RIGHT"), Ok(Action::LaneRight));
        assert!(parse_action("5").unwrap_err().contains("out of range"));
        assert!(parse_action("jump").unwrap_err().contains("not an action"));
    }
}
