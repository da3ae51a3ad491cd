//! `spikedrive init-model`: writes a model folder with seeded random weights (for tests,
//! benchmarks and the daemon before a trained model exists).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use spikedrive_model::{MANIFEST_FILE, Model, Preset, Variant, default_gain};

/// Arguments of `spikedrive init-model`.
#[derive(clap::Args)]
#[command(
    after_help = "The folder gets manifest.json and model.safetensors (format: runtime/model/FORMAT.md).\n\
    Same variant, preset, seed and gain give bit-identical files."
)]
pub(crate) struct Args {
    /// Network variant: ann, rate, fuzzy, fuzzy-nodec, analog-in or gauss.
    #[arg(long)]
    variant: Variant,
    /// Shipped preset name (paper, tiny, ...) or path to a preset .toml file.
    #[arg(long, default_value = "paper")]
    preset: String,
    /// Seed of the weight initialisation.
    #[arg(long)]
    seed: u64,
    /// Scale of the weight bounds (uniform in +-gain*sqrt(3/fan_in)) [default: 4 for spiking
    /// variants, sqrt(2) for ann]; raise it for busier spiking layers.
    #[arg(long, allow_negative_numbers = true)]
    gain: Option<f32>,
    /// Replace an existing model folder.
    #[arg(long)]
    force: bool,
    /// Model folder to write.
    dir: PathBuf,
}

pub(crate) fn run(args: Args) -> anyhow::Result<()> {
    let preset = preset(&args.preset)?;
    if args.dir.join(MANIFEST_FILE).exists() && !args.force {
        bail!(
            "{} already holds a model; pass --force to replace it",
            args.dir.display()
        );
    }
    let gain = args.gain.unwrap_or_else(|| default_gain(args.variant));
    let model = Model::random_with_gain(args.variant, &preset, args.seed, gain)?;
    model
        .save(&args.dir)
        .with_context(|| format!("writing the model to {}", args.dir.display()))?;
    let g = model.geometry();
    println!(
        "wrote {} model (preset {}, seed {}, gain {}) to {}: {} tensors, {} parameters, \
         {} BEV + {} LiDAR tokens, {} head outputs",
        args.variant,
        preset.name,
        args.seed,
        gain,
        args.dir.display(),
        model.tensors().count(),
        model.parameter_count(),
        g.bev.tokens,
        g.lidar.tokens,
        g.head_outputs,
    );
    Ok(())
}

/// A shipped preset by name, or a preset file if the argument looks like a path.
fn preset(arg: &str) -> anyhow::Result<Preset> {
    let path = Path::new(arg);
    let is_path = path.extension().is_some_and(|e| e == "toml") || path.components().count() > 1;
    if is_path {
        Ok(Preset::load(path)?)
    } else {
        Ok(Preset::by_name(arg)?)
    }
}
