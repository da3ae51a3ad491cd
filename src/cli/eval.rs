//! `spikedrive eval`: evaluates an exported model through the runtime (the event-driven engine, no
//! training framework): greedy episodes on test seeds, reporting the paper's metrics (mean return,
//! mean ego speed, crash frequency) as the training crate's evaluation does.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde_json::json;
use spikedrive_engine::{Engine, FrameInput, Inference, episode_frame_seed};
use spikedrive_highway::{Action, Env};
use spikedrive_model::{Model, Variant};
use spikedrive_scene::{SensorRig, highway_config};

use crate::analysis::runs::ACTIONS;

/// Arguments of `spikedrive eval`.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Each episode is independent of the others: the rate encoder's seed for decision t of \
    the episode on seed s is s * 0x100000001B3 + t (the training crate's held-out evaluation and \
    tools/highway_bridge.py seed frames the same way), so `--seed 103 --episodes 1` drives the same \
    episode as the fourth of `--seed 100 --episodes 4`."
)]
pub(crate) struct Args {
    /// Model folder (manifest.json + model.safetensors), e.g. RUN/best.
    #[arg(long, value_name = "DIR")]
    model: PathBuf,

    /// Test episodes, on seeds --seed, --seed + 1, ...
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..))]
    episodes: u64,

    /// First test seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,

    /// Print one JSON object instead of text: the means, the firing rate of every layer over all
    /// frames, and per episode (in seed order) the return, mean speed, length, crash, the count of
    /// each action (in `actions_order`) and the action of every step.
    #[arg(long)]
    json: bool,

    /// Also print the firing rate of every layer over all frames (spikes / (neurons x T x frames)).
    #[arg(long)]
    rates: bool,
}

/// The outcome of greedy test episodes of one model.
pub(crate) struct Evaluation {
    /// The model's variant (manifest).
    pub(crate) variant: Variant,
    /// Per episode: return, mean ego speed [m/s], steps, whether it ended in a collision, and the
    /// action (index into [`Action::ALL`]) of every step.
    pub(crate) returns: Vec<f64>,
    pub(crate) speeds: Vec<f64>,
    pub(crate) lengths: Vec<u64>,
    pub(crate) crashed: Vec<bool>,
    pub(crate) actions: Vec<Vec<u8>>,
    /// Episodes that ended in a collision.
    pub(crate) crashes: u64,
    /// Per layer (dataflow order): name and firing rate over all frames.
    pub(crate) firing_rates: Vec<(String, f64)>,
}

impl Evaluation {
    /// Mean episode return.
    pub(crate) fn mean_return(&self) -> f64 {
        mean(&self.returns)
    }

    /// Fraction of episodes that ended in a collision.
    pub(crate) fn crash_rate(&self) -> f64 {
        self.crashes as f64 / self.returns.len() as f64
    }

    /// Per episode, how often each action was taken (in [`Action::ALL`] order).
    pub(crate) fn action_counts(&self) -> Vec<[u64; ACTIONS]> {
        self.actions
            .iter()
            .map(|episode| {
                let mut counts = [0; ACTIONS];
                episode.iter().for_each(|&a| counts[usize::from(a)] += 1);
                counts
            })
            .collect()
    }
}

/// Mean of a non-empty slice.
pub(crate) fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Runs `episodes` (> 0) greedy episodes of the model in `dir` through the runtime, on seeds
/// `first_seed`, `first_seed + 1`, ...
pub(crate) fn evaluate(dir: &Path, first_seed: u64, episodes: u64) -> Result<Evaluation> {
    let model = Model::load(dir).with_context(|| format!("loading {}", dir.display()))?;
    let manifest = model.manifest();
    let mut engine = Engine::new(&model).context("building the engine")?;
    let sensors = SensorRig::new(&manifest.sensors)?;
    let mut obs = sensors.observation();
    let mut env = Env::new(highway_config(manifest.policy_frequency)?)?;
    let mut eval = Evaluation {
        variant: manifest.variant,
        returns: vec![],
        speeds: vec![],
        lengths: vec![],
        crashed: vec![],
        actions: vec![],
        crashes: 0,
        firing_rates: vec![],
    };
    let mut rates = LayerRates::default();
    for seed in first_seed..first_seed + episodes {
        env.reset(Some(seed));
        let (mut ret, mut speed, mut len) = (0.0, 0.0, 0u64);
        let mut actions = Vec::new();
        let crashed = loop {
            sensors.observe(&env, &mut obs)?;
            let input = FrameInput {
                bev: &obs.bev,
                pseudo: &obs.pseudo,
                seed: episode_frame_seed(seed, len),
            };
            let inference = engine.infer(&input)?;
            rates.add(inference);
            let action = inference.action;
            actions.push(u8::try_from(action).context("action index beyond u8")?);
            let out = env.step(Action::ALL[action]);
            ret += out.reward;
            speed += out.info.speed;
            len += 1;
            if out.terminated || out.truncated {
                break out.info.crashed;
            }
        };
        eval.crashes += u64::from(crashed);
        eval.crashed.push(crashed);
        eval.actions.push(actions);
        eval.returns.push(ret);
        eval.speeds.push(speed / len as f64);
        eval.lengths.push(len);
    }
    eval.firing_rates = rates.rates();
    Ok(eval)
}

/// Spikes and neuron-steps per layer summed over frames.
#[derive(Default)]
struct LayerRates {
    layers: Vec<(String, u64, u64)>,
}

impl LayerRates {
    fn add(&mut self, inference: &Inference) {
        if self.layers.is_empty() {
            self.layers = (inference.layers.iter())
                .map(|l| (l.name.clone(), 0, 0))
                .collect();
        }
        let t = inference.time_steps as u64;
        for ((_, spikes, steps), layer) in self.layers.iter_mut().zip(&inference.layers) {
            *spikes += layer.counts.spikes;
            *steps += layer.neurons * t;
        }
    }

    /// Firing rate per layer with neurons.
    fn rates(&self) -> Vec<(String, f64)> {
        (self.layers.iter())
            .filter(|(_, _, steps)| *steps > 0)
            .map(|(name, spikes, steps)| (name.clone(), *spikes as f64 / *steps as f64))
            .collect()
    }
}

/// Runs `spikedrive eval`.
pub(crate) fn run(args: Args) -> Result<()> {
    let eval = evaluate(&args.model, args.seed, args.episodes)?;
    let n = args.episodes as f64;
    let summary = json!({
        "model": args.model, "variant": eval.variant, "episodes": args.episodes, "first_seed": args.seed,
        "mean_return": eval.mean_return(), "mean_speed": mean(&eval.speeds), "crash_rate": eval.crash_rate(),
        "mean_length": eval.lengths.iter().sum::<u64>() as f64 / n,
        "actions_order": Action::ALL.map(Action::name), "returns": eval.returns,
        "speeds": eval.speeds, "lengths": eval.lengths, "crashed": eval.crashed,
        "action_counts": eval.action_counts(), "actions": eval.actions,
        "firing_rates": eval.firing_rates.iter().map(|(n, r)| (n.clone(), json!(r))).collect::<serde_json::Map<_, _>>(),
    });
    if args.json {
        println!("{summary}");
    } else {
        println!(
            "{} ({}) over {} episodes from seed {}: mean return {:.3}, mean speed {:.2} m/s, crashes {}/{}",
            args.model.display(),
            eval.variant.name(),
            args.episodes,
            args.seed,
            eval.mean_return(),
            mean(&eval.speeds),
            eval.crashes,
            args.episodes
        );
        if args.rates {
            for (name, rate) in &eval.firing_rates {
                println!("  {name:<14} firing rate {:.4}", rate);
            }
        }
    }
    Ok(())
}
