//! `spikedrive sim`: runs the native highway-v0 simulator from the command line — a scripted action
//! list printed step by step, fixed-policy statistics over many seeds, sensor recordings (`.npy`), a
//! scene picture (PNG) and the multimodal throughput benchmark.

mod bench;
mod npy;
mod record;

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::ValueEnum;
use serde_json::json;
use spikedrive_highway::{
    Action, Env, EpisodeSummary, FixedPolicy, HighwayConfig, SensorSuite, StepOutcome, run_episode,
    run_episode_observed,
};

/// Default number of timed steps per configuration of `--bench`.
const DEFAULT_BENCH_STEPS: usize = 2000;

/// Arguments of `spikedrive sim`.
#[derive(clap::Args, Debug)]
#[command(
    after_long_help = "The simulator re-implements HighwayEnv 1.12.1's highway-v0 (numpy-compatible seeding, same \
dynamics), so seeds and actions reproduce the Python environment's episodes.\n\n\
Modes (at least one):\n  \
--actions LIST   play a scripted action list on --seed, one line per step\n  \
--policy P       run --episodes episodes of a fixed policy on seeds --seed, --seed+1, ... and print mean\n                   \
return, mean length and crash count\n  \
--png FILE       write the scene (BEV | LiDAR pseudo-image) after the drive, or after reset alone\n  \
--bench          multimodal steps/s (env step + all four paper-preset sensors) on one core vs Python\n\n\
--record DIR writes, for the drive of --actions or of a one-episode --policy, grayscale_K.npy (uint8\n\
[stack, x, y], 128x128 at 2 px/m) and lidar_K.npy (float32 [800, 2], distance and radial velocity / 60 m)\n\
for K = 0 (after reset), 1, 2, ... (after each step).\n\n\
Actions are indices or names: 0 LANE_LEFT, 1 IDLE, 2 LANE_RIGHT, 3 FASTER, 4 SLOWER.\n\
The random policy draws numpy.random.default_rng(1000 + seed).integers(5) per step, exactly like the \
Python baseline script, so its returns are comparable seed by seed."
)]
#[command(group = clap::ArgGroup::new("mode").required(true).multiple(true).args(["actions", "policy", "png", "bench"]))]
pub(crate) struct Args {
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

    /// Folder for per-step sensor recordings (created if missing).
    #[arg(long, value_name = "DIR", conflicts_with = "bench")]
    record: Option<PathBuf>,

    /// Write the scene picture (grayscale BEV and pseudo-image side by side) to this PNG file.
    #[arg(long, value_name = "FILE", conflicts_with = "bench")]
    png: Option<PathBuf>,

    /// Benchmark full multimodal steps per second (one core) against Python's 1.72 lockstep steps/s.
    #[arg(long, conflicts_with_all = ["actions", "policy"])]
    bench: bool,

    /// Timed steps per configuration of --bench.
    #[arg(long, default_value_t = DEFAULT_BENCH_STEPS, requires = "bench", value_parser = parse_positive)]
    bench_steps: usize,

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

fn parse_positive(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if n > 0 => Ok(n),
        _ => Err(format!("`{s}` is not a positive integer")),
    }
}

pub(crate) fn run(args: Args) -> Result<()> {
    if args.bench {
        if args.config.is_some() {
            bail!("--bench measures the default highway-v0 config; drop --config");
        }
        return print_bench(&bench::run(args.bench_steps, args.seed)?, args.json);
    }
    let config = load_config(args.config.as_deref())?;
    let mut env = Env::new(config).context("invalid highway-v0 configuration")?;
    let mut outputs = Outputs::new(args.record.as_deref(), args.png.as_deref())?;
    match (&args.actions, args.policy) {
        (Some(actions), _) => play_actions(&mut env, args.seed, actions, args.json, &mut outputs)?,
        (None, Some(policy)) => evaluate_policy(
            &mut env,
            args.seed,
            args.episodes,
            policy,
            args.json,
            &mut outputs,
        )?,
        (None, None) => {
            if outputs.record.is_some() {
                bail!("--record needs a drive: give --actions LIST or --policy P");
            }
            env.reset(Some(args.seed));
            outputs.observe(&env, 0)?;
        }
    }
    outputs.finish()
}

/// Sensor outputs of a drive: the paper sensor suite, built only when something needs it.
struct Outputs {
    suite: Option<SensorSuite>,
    record: Option<PathBuf>,
    png: Option<PathBuf>,
}

impl Outputs {
    fn new(record: Option<&Path>, png: Option<&Path>) -> Result<Self> {
        if let Some(dir) = record {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let suite = if record.is_some() || png.is_some() {
            Some(SensorSuite::paper().context("paper sensor suite")?)
        } else {
            None
        };
        Ok(Self {
            suite,
            record: record.map(Path::to_path_buf),
            png: png.map(Path::to_path_buf),
        })
    }

    fn active(&self) -> bool {
        self.suite.is_some()
    }

    /// Observes the scene after reset (k = 0) or after step k, and records it with --record.
    fn observe(&mut self, env: &Env, k: usize) -> Result<()> {
        let Some(suite) = self.suite.as_mut() else {
            return Ok(());
        };
        if k == 0 {
            suite.reset();
        }
        suite.observe(env).context("observing the scene")?;
        match &self.record {
            Some(dir) => record::record(suite, dir, k)
                .with_context(|| format!("recording step {k} in {}", dir.display())),
            None => Ok(()),
        }
    }

    /// Writes the picture of the last observed scene with --png.
    fn finish(&self) -> Result<()> {
        match (&self.suite, &self.png) {
            (Some(suite), Some(path)) => record::write_png(suite, path)
                .with_context(|| format!("writing {}", path.display())),
            _ => Ok(()),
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
fn play_actions(
    env: &mut Env,
    seed: u64,
    actions: &[Action],
    as_json: bool,
    outputs: &mut Outputs,
) -> Result<()> {
    env.reset(Some(seed));
    outputs.observe(env, 0)?;
    let mut out = std::io::stdout().lock();
    if !as_json {
        writeln!(
            out,
            "step action      x          y        heading   speed    reward   term  trunc crashed"
        )?;
    }
    for (k, &action) in actions.iter().enumerate() {
        let outcome = env.step(action);
        outputs.observe(env, k + 1)?;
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
    outputs: &mut Outputs,
) -> Result<()> {
    if outputs.active() && episodes != 1 {
        bail!("--record and --png follow a single drive: use --episodes 1 with --policy");
    }
    let mut returns = Vec::new();
    let mut lengths = Vec::new();
    let mut crashes = 0u64;
    for k in 0..episodes {
        let seed = first_seed
            .checked_add(k)
            .context("seed range overflows u64")?;
        let s: EpisodeSummary = if outputs.active() {
            run_episode_observed(env, seed, policy.into(), |env, k| outputs.observe(env, k))?
        } else {
            run_episode(env, seed, policy.into())
        };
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

fn print_bench(r: &bench::Report, as_json: bool) -> Result<()> {
    let mut out = std::io::stdout().lock();
    if as_json {
        writeln!(out, "{}", serde_json::to_string(r)?)?;
    } else {
        writeln!(
            out,
            "highway-v0, one core, {} steps each:\n  \
             env step + grayscale 128x128 + LiDAR 800/60 m + kinematics/IMU + pseudo-image 150x150: \
             median {:.0} steps/s (mean {:.0})\n  \
             env step alone: median {:.0} steps/s (mean {:.0})\n  \
             vs Python lockstep {:.2} steps/s: {:.0}x",
            r.steps,
            r.multimodal.median_steps_per_s,
            r.multimodal.mean_steps_per_s,
            r.step_only.median_steps_per_s,
            r.step_only.mean_steps_per_s,
            r.python_lockstep_steps_per_s,
            r.speedup_vs_python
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
