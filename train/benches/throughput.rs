//! Training throughput per preset and variant: environment steps per second (simulate + render the
//! sensors + one greedy forward pass, as the DQN loop does per step) and gradient steps per second
//! (batch of the preset, online + target forward, backward, Adam).
//! `cargo bench -p spikedrive-train --bench throughput [-- PRESET...] [--variants V,V,...]
//! [--env-steps N] [--grad-steps N]`; presets default to `cpu paper`, variants to all six.

#[path = "../../benches/common/bench.rs"]
mod bench;

use std::str::FromStr;
use std::time::Instant;

use spikedrive_highway::{Action, Env};
use spikedrive_model::{Preset, Variant};
use spikedrive_train::config::{TrainConfig, resolve_preset};
use spikedrive_train::dqn::Dqn;
use spikedrive_train::export::initial_model;
use spikedrive_train::nets::NetSpec;
use spikedrive_train::observe::Observer;
use spikedrive_train::replay::{Batch, Replay};
use spikedrive_train::rng::Rng;
use spikedrive_train::run::{Device, env_config};

/// Training throughput per preset and variant: environment steps and gradient steps per second.
#[derive(clap::Parser)]
#[command(
    after_help = "Not part of CI. Example: cargo bench -p spikedrive-train --bench throughput -- cpu --variants fuzzy,ann"
)]
struct Args {
    /// Presets by name (default: cpu paper).
    presets: Vec<String>,
    /// Variants, comma-separated (default: all six).
    #[arg(long, value_delimiter = ',', value_parser = variant)]
    variants: Vec<Variant>,
    /// Environment steps timed per preset and variant.
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u64).range(1..))]
    env_steps: u64,
    /// Gradient steps timed per preset and variant.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..))]
    grad_steps: u64,
    #[command(flatten)]
    cargo: bench::CargoBench,
}

/// `--variants`: a variant by name.
fn variant(s: &str) -> Result<Variant, String> {
    Variant::from_str(s).map_err(|e| e.to_string())
}

fn main() -> anyhow::Result<()> {
    let args = <Args as clap::Parser>::parse();
    let (env_steps, grad_steps) = (args.env_steps, args.grad_steps);
    let variants = if args.variants.is_empty() {
        Variant::ALL.to_vec()
    } else {
        args.variants
    };
    let presets: Vec<&str> = if args.presets.is_empty() {
        vec!["cpu", "paper"]
    } else {
        args.presets.iter().map(String::as_str).collect()
    };
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .saturating_sub(1)
        .max(1);
    tch::set_num_threads(threads as i32);
    println!("libtorch threads: {threads}");
    for name in presets {
        let preset = resolve_preset(name, &[])?;
        let hp = TrainConfig::from_preset(&preset)?;
        for &variant in &variants {
            let (env_rate, grad_rate) = measure(&preset, &hp, variant, env_steps, grad_steps)?;
            println!(
                "{name:>6} {:>11}: {env_rate:8.2} env steps/s ({env_steps} steps), {grad_rate:8.3} gradient steps/s ({grad_steps} steps, batch {})",
                variant.name(),
                hp.batch
            );
        }
    }
    Ok(())
}

/// (env steps/s, gradient steps/s) of `variant` at `preset`.
fn measure(
    preset: &Preset,
    hp: &TrainConfig,
    variant: Variant,
    env_steps: u64,
    grad_steps: u64,
) -> anyhow::Result<(f64, f64)> {
    let init = initial_model(variant, preset, 0, hp.init_gain)?;
    let mut dqn = Dqn::new(NetSpec::new(preset, variant), &init, Device::Cpu, hp)?;
    let mut observer = Observer::new(&preset.sensors)?;
    let mut env = Env::new(env_config(preset)?)?;
    let mut replay = Replay::new(
        hp.replay.min(4096),
        observer.bev_len(),
        observer.pseudo_len(),
    );
    let (mut bev, mut pseudo) = (
        vec![0; observer.bev_len()],
        vec![0.0; observer.pseudo_len()],
    );
    let mut pseudo_q = vec![0; observer.pseudo_len()];
    let mut rng = Rng::new(1);
    env.reset(Some(1));
    observer.observe_quantised(&env, &mut bev, &mut pseudo, &mut pseudo_q)?;
    replay.push_start(&bev, &pseudo_q)?;
    let t0 = Instant::now();
    for _ in 0..env_steps {
        let greedy = dqn.greedy(&bev, &pseudo, &[rng.next_u64()])[0];
        let action = if rng.uniform() < 0.5 {
            rng.below(5) as usize
        } else {
            greedy as usize
        };
        let out = env.step(Action::ALL[action]);
        observer.observe_quantised(&env, &mut bev, &mut pseudo, &mut pseudo_q)?;
        replay.push_step(
            action as u8,
            out.reward as f32,
            out.terminated,
            &bev,
            &pseudo_q,
        )?;
        if out.terminated || out.truncated {
            replay.end_episode();
            env.reset(Some(rng.next_u64() % 100_000));
            observer.observe_quantised(&env, &mut bev, &mut pseudo, &mut pseudo_q)?;
            replay.push_start(&bev, &pseudo_q)?;
        }
    }
    let env_rate = env_steps as f64 / t0.elapsed().as_secs_f64();
    let mut batch = Batch::default();
    let t1 = Instant::now();
    for _ in 0..grad_steps {
        replay.sample(&mut rng, hp.batch, &mut batch)?;
        let seeds: Vec<u64> = (0..2 * hp.batch).map(|_| rng.next_u64()).collect();
        dqn.train_step(&batch, &seeds);
    }
    let grad_rate = grad_steps as f64 / t1.elapsed().as_secs_f64();
    Ok((env_rate, grad_rate))
}
