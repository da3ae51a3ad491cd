//! `spikedrive eval`: evaluates an exported model through the runtime (the event-driven engine, no
//! training framework): greedy episodes on test seeds, reporting the paper's metrics (mean return,
//! mean ego speed, crash frequency) as the training crate's evaluation does.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde_json::json;
use spikedrive_highway::sensors::{
    GrayscaleConfig, GrayscaleSensor, LidarConfig, LidarSensor, PseudoImageConfig,
    PseudoImageSensor,
};
use spikedrive_highway::{Action, Env, HighwayConfig};
use spikedrive_runtime::engine::{Engine, FrameInput};
use spikedrive_runtime::model::{Model, SensorGeometry, Variant};

/// Ego-centred BEV (DESIGN.md "The sensors"), as the model was trained.
const BEV_CENTRE: [f64; 2] = [0.5, 0.5];

/// Arguments of `spikedrive eval`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Model folder (manifest.json + model.safetensors), e.g. RUN/best.
    #[arg(long, value_name = "DIR")]
    model: PathBuf,

    /// Test episodes, on seeds --seed, --seed + 1, ...
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..))]
    episodes: u64,

    /// First test seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,

    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// The sensors of a model's geometry and their buffers.
struct Sensors {
    bev: GrayscaleSensor,
    lidar: LidarSensor,
    pseudo: PseudoImageSensor,
    bev_buf: Vec<u8>,
    scan: Vec<f32>,
    image: Vec<f32>,
}

impl Sensors {
    fn new(g: &SensorGeometry) -> Result<Sensors> {
        let bev = GrayscaleSensor::new(GrayscaleConfig {
            observation_shape: g.bev.size,
            scaling: g.bev.scaling,
            centering_position: BEV_CENTRE,
            stack_size: g.bev.channels,
        })?;
        let lidar_cfg = LidarConfig {
            cells: g.lidar.cells,
            maximum_range: g.lidar.range,
            normalize: true,
        };
        let lidar = LidarSensor::new(lidar_cfg.clone())?;
        let pseudo = PseudoImageSensor::new(
            PseudoImageConfig {
                size: g.pseudo.size,
                cell_size: g.pseudo.cell,
            },
            lidar_cfg,
        )?;
        Ok(Sensors {
            bev_buf: vec![0; bev.len()],
            scan: vec![0.0; lidar.len()],
            image: vec![0.0; pseudo.len()],
            bev,
            lidar,
            pseudo,
        })
    }

    fn observe(&mut self, env: &Env) -> Result<()> {
        self.bev
            .render(env.road(), env.vehicles(), &mut self.bev_buf)?;
        self.lidar.observe(env.vehicles(), &mut self.scan)?;
        self.pseudo.render(&self.scan, env.ego(), &mut self.image)?;
        Ok(())
    }
}

/// The outcome of greedy test episodes of one model.
pub struct Evaluation {
    /// The model's variant (manifest).
    pub variant: Variant,
    /// Per episode: return, mean ego speed [m/s], steps.
    pub returns: Vec<f64>,
    pub speeds: Vec<f64>,
    pub lengths: Vec<u64>,
    /// Per episode: how often each action (in `Action::ALL` order) was taken.
    pub actions: Vec<[u64; Action::ALL.len()]>,
    /// Episodes that ended in a collision.
    pub crashes: u64,
}

impl Evaluation {
    /// Mean episode return.
    pub fn mean_return(&self) -> f64 {
        mean(&self.returns)
    }

    /// Fraction of episodes that ended in a collision.
    pub fn crash_rate(&self) -> f64 {
        self.crashes as f64 / self.returns.len() as f64
    }
}

/// Mean of a non-empty slice.
pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Runs `episodes` (> 0) greedy episodes of the model in `dir` through the runtime, on seeds
/// `first_seed`, `first_seed + 1`, ...
pub fn evaluate(dir: &Path, first_seed: u64, episodes: u64) -> Result<Evaluation> {
    let model = Model::load(dir).with_context(|| format!("loading {}", dir.display()))?;
    let manifest = model.manifest();
    let mut engine = Engine::new(&model).context("building the engine")?;
    let mut sensors = Sensors::new(&manifest.sensors).context("sensors of the model's geometry")?;
    let cfg = HighwayConfig {
        policy_frequency: manifest.policy_frequency.round() as u32,
        ..HighwayConfig::default()
    };
    let mut env = Env::new(cfg).context("simulator configuration")?;
    let mut eval = Evaluation {
        variant: manifest.variant,
        returns: vec![],
        speeds: vec![],
        lengths: vec![],
        actions: vec![],
        crashes: 0,
    };
    let mut frame = 0u64;
    for seed in first_seed..first_seed + episodes {
        env.reset(Some(seed));
        let (mut ret, mut speed, mut len) = (0.0, 0.0, 0u64);
        let mut counts = [0u64; Action::ALL.len()];
        loop {
            sensors.observe(&env)?;
            let input = FrameInput {
                bev: &sensors.bev_buf,
                pseudo: &sensors.image,
                seed: frame,
            };
            let action = engine.infer(&input)?.action;
            frame += 1;
            let out = env.step(Action::ALL[action]);
            counts[action] += 1;
            ret += out.reward;
            speed += out.info.speed;
            len += 1;
            if out.terminated || out.truncated {
                eval.crashes += u64::from(out.info.crashed);
                break;
            }
        }
        eval.returns.push(ret);
        eval.speeds.push(speed / len as f64);
        eval.lengths.push(len);
        eval.actions.push(counts);
    }
    Ok(eval)
}

/// Runs `spikedrive eval`.
pub fn run(args: Args) -> Result<()> {
    let eval = evaluate(&args.model, args.seed, args.episodes)?;
    let n = args.episodes as f64;
    let summary = json!({
        "model": args.model, "variant": eval.variant, "episodes": args.episodes, "first_seed": args.seed,
        "mean_return": eval.mean_return(), "mean_speed": mean(&eval.speeds), "crash_rate": eval.crash_rate(),
        "mean_length": eval.lengths.iter().sum::<u64>() as f64 / n, "returns": eval.returns,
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
    }
    Ok(())
}
