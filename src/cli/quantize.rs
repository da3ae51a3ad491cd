//! `spikedrive quantize`: post-training quantization of an f32 model into the fixed-point format
//! (format version 2, runtime/model/FORMAT.md "Quantized models"; docs/quantization.md), which
//! every command that takes a model runs on the integer engine.

use std::path::PathBuf;

use anyhow::{Context, bail};
use spikedrive_model::{Granularity, MANIFEST_FILE, MAX_BITS, MIN_BITS, Model, TENSORS_FILE};

/// Arguments of `spikedrive quantize`.
#[derive(clap::Args)]
#[command(
    after_help = "Weights: symmetric scale per output channel (or per layer), \
    round to nearest, saturated to +-(2^(B-1) - 1), stored as I8. Biases, positional terms, \
    thresholds and residual units: I32 in each channel's membrane units (1/256 of a weight unit); \
    membership functions in units of 2^-16; the leak at tau_m = 2 is a shift. The decoder MLP \
    stays f32. Details and measured returns per bit width: docs/quantization.md."
)]
pub(crate) struct Args {
    /// Weight width in bits.
    #[arg(long, value_parser = clap::value_parser!(u8).range(i64::from(MIN_BITS)..=i64::from(MAX_BITS)))]
    bits: u8,
    /// Scale granularity: `channel` (one scale per output channel) or `layer`.
    #[arg(long, default_value = "channel", value_parser = parse_granularity)]
    granularity: Granularity,
    /// Replace an existing model folder OUT.
    #[arg(long)]
    force: bool,
    /// Write instead the f32 model of the quantized values (each weight, bias, positional term
    /// and membership parameter rounded, then times its unit), which the f32 engine runs: it
    /// separates what rounding the weights costs from what integer arithmetic costs.
    #[arg(long)]
    dequantized: bool,
    /// The f32 model folder to quantize.
    input: PathBuf,
    /// The quantized model folder to write.
    output: PathBuf,
}

fn parse_granularity(s: &str) -> Result<Granularity, String> {
    Granularity::by_name(s).ok_or_else(|| format!("`{s}` is neither `channel` nor `layer`"))
}

pub(crate) fn run(args: Args) -> anyhow::Result<()> {
    if args.output.join(MANIFEST_FILE).exists() && !args.force {
        bail!(
            "{} already holds a model; pass --force to replace it",
            args.output.display()
        );
    }
    let model =
        Model::load(&args.input).with_context(|| format!("loading {}", args.input.display()))?;
    let quantized = model
        .quantize(args.bits, args.granularity)
        .with_context(|| format!("quantizing {}", args.input.display()))?;
    let written = if args.dequantized {
        quantized.dequantized()?
    } else {
        quantized
    };
    written
        .save(&args.output)
        .with_context(|| format!("writing {}", args.output.display()))?;
    let size = |dir: &PathBuf| std::fs::metadata(dir.join(TENSORS_FILE)).map_or(0, |m| m.len());
    println!(
        "wrote the {}{}-bit ({} scales) {} model to {}: tensor file {} KiB (f32: {} KiB)",
        if args.dequantized {
            "f32 form of the "
        } else {
            ""
        },
        args.bits,
        match args.granularity {
            Granularity::Channel => "per-channel",
            Granularity::Layer => "per-layer",
        },
        written.variant(),
        args.output.display(),
        size(&args.output) / 1024,
        size(&args.input) / 1024,
    );
    Ok(())
}
