//! `spikedrive eval`: evaluates an exported model through the runtime (the event-driven engine, no
//! training framework): greedy episodes on test seeds, reporting the paper's metrics (mean return,
//! mean ego speed, crash frequency) as the training crate's evaluation does.

use std::path::PathBuf;

use anyhow::{Context, Result};
use serde_json::json;
use spikedrive_highway::sensors::{
    GrayscaleConfig, GrayscaleSensor, LidarConfig, LidarSensor, PseudoImageConfig,
    PseudoImageSensor,
};
use spikedrive_highway::{Action, Env, HighwayConfig};
use spikedrive_runtime::engine::{Engine, FrameInput};
use spikedrive_runtime::model::{Model, SensorGeometry};

/// Ego-centred BEV (DESIGN.md "The sensors"), as the model was trained.
const BEV_CENTRE: [f64; 2] = [0.5, 0.5];

/// Arguments of `spikedrive eval`.
#[derive(clap::Args, Debug)]
#[command(about = "Evaluate an exported model through the runtime on held-out highway-v0 seeds")]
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

/// Runs `spikedrive eval`.
pub fn run(args: Args) -> Result<()> {
    let model =
        Model::load(&args.model).with_context(|| format!("loading {}", args.model.display()))?;
    let manifest = model.manifest();
    let mut engine = Engine::new(&model).context("building the engine")?;
    let mut sensors = Sensors::new(&manifest.sensors).context("sensors of the model's geometry")?;
    let cfg = HighwayConfig {
        policy_frequency: manifest.policy_frequency.round() as u32,
        ..HighwayConfig::default()
    };
    let mut env = Env::new(cfg).context("simulator configuration")?;
    let (mut returns, mut speeds, mut crashes, mut lengths) = (vec![], vec![], 0u64, vec![]);
    let mut frame = 0u64;
    for seed in args.seed..args.seed + args.episodes {
        env.reset(Some(seed));
        let (mut ret, mut speed, mut len) = (0.0, 0.0, 0u64);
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
            ret += out.reward;
            speed += out.info.speed;
            len += 1;
            if out.terminated || out.truncated {
                crashes += u64::from(out.info.crashed);
                break;
            }
        }
        returns.push(ret);
        speeds.push(speed / len as f64);
        lengths.push(len);
    }
    let n = args.episodes as f64;
    let mean = |v: &[f64]| v.iter().sum::<f64>() / n;
    let summary = json!({
        "model": args.model, "variant": manifest.variant, "episodes": args.episodes, "first_seed": args.seed,
        "mean_return": mean(&returns), "mean_speed": mean(&speeds), "crash_rate": crashes as f64 / n,
        "mean_length": lengths.iter().sum::<u64>() as f64 / n, "returns": returns,
    });
    if args.json {
        println!("{summary}");
    } else {
        println!(
            "{} ({}) over {} episodes from seed {}: mean return {:.3}, mean speed {:.2} m/s, crashes {}/{}",
            args.model.display(),
            manifest.variant.name(),
            args.episodes,
            args.seed,
            summary["mean_return"].as_f64().unwrap_or(f64::NAN),
            summary["mean_speed"].as_f64().unwrap_or(f64::NAN),
            crashes,
            args.episodes
        );
    }
    Ok(())
}
