//! Seeded random initialisation ([`Model::random`]) for tests, benchmarks and the daemon before a
//! trained model exists.
//!
//! Rules, per tensor (every tensor draws from its own stream, seeded from the model seed and the
//! tensor's name, so adding a tensor to a variant leaves the others' values unchanged):
//! - weights (`*.weight` of conv/linear layers): uniform in ±gain·sqrt(3 / fan_in), i.e. variance
//!   gain² / fan_in (fan_in = in_channels·k·k for conv, in for linear). The decoder MLP of the
//!   population variants is a dense ReLU net and always uses Kaiming's gain sqrt(2);
//! - biases: 0 (a bias is a constant current; zero keeps silent inputs silent);
//! - positional terms `embed.*.pos`: uniform with the bound of that embedding's weights;
//! - LayerNorm (`norm.*`): weight 1, bias 0;
//! - membership functions `enc.*.mf`: the N functions evenly spread over [0, 1]: centres
//!   b_i = i / (N - 1) (0.5 for N = 1), triangles (b_i - w, b_i, b_i + w) with w = 1 / (N - 1)
//!   (1 for N = 1), so neighbours cross at 0.5 and the degrees sum to 1 on [0, 1];
//!   Gaussians (b_i, w / 2, 0).
//!
//! Default gains ([`default_gain`]): `ann` uses Kaiming's sqrt(2) for ReLU nets (He et al. 2015).
//! The spiking variants use 4: spiking inputs are sparse and a LIF neuron needs its current to
//! reach the threshold 1, so unit-variance currents go silent after the first layer; at gain 4
//! every layer fires sparsely and the Q-values depend on the frame (the firing rates per layer at
//! both gains are in docs/bench/README.md). At s_att 0.25 the attention score neurons (threshold
//! 1 / s_att = 4 coincidences) stay silent at any gain that keeps the other layers sparse.

use std::collections::BTreeMap;

use serde_json::json;

use super::error::ModelError;
use super::graph::{TensorSpec, tensor_specs};
use super::manifest::{Manifest, Provenance};
use super::model::{Model, Tensor};
use super::preset::Preset;
use super::variant::{EncoderKind, Variant};

/// Kaiming's gain for ReLU layers (He et al. 2015).
const RELU_GAIN: f32 = std::f32::consts::SQRT_2;
/// Gain that keeps random spiking layers firing at realistic rates (measurement in the module docs).
const SPIKING_GAIN: f32 = 4.0;

/// The gain [`Model::random`] uses for `variant`: sqrt(2) for `ann`, 4 for the spiking variants.
pub fn default_gain(variant: Variant) -> f32 {
    if variant.is_spiking() {
        SPIKING_GAIN
    } else {
        RELU_GAIN
    }
}

impl Model {
    /// A `variant` model at `preset`'s sizes with deterministic random weights from `seed`
    /// (same seed, same bits on every platform) and [`default_gain`]. See the module docs for
    /// the rules.
    pub fn random(variant: Variant, preset: &Preset, seed: u64) -> Result<Model, ModelError> {
        Self::random_with_gain(variant, preset, seed, default_gain(variant))
    }

    /// As [`Model::random`] with every weight bound but the decoder's scaled by `gain` (> 0 and
    /// finite; raise it if randomly initialised spiking layers fire too little).
    pub fn random_with_gain(
        variant: Variant,
        preset: &Preset,
        seed: u64,
        gain: f32,
    ) -> Result<Model, ModelError> {
        if !(gain.is_finite() && gain > 0.0) {
            return Err(ModelError::InvalidGain(gain));
        }
        let manifest = Manifest::new(variant, preset, Provenance::new())?;
        let specs = tensor_specs(variant, &manifest.geometry);
        let bounds = weight_bounds(&specs, gain);
        let tensors: BTreeMap<String, Tensor> = specs
            .iter()
            .map(|spec| {
                (
                    spec.name.clone(),
                    init_tensor(spec, variant.encoder(), &bounds, seed),
                )
            })
            .collect();
        let mut provenance = Provenance::new();
        provenance.insert(
            "trainer".into(),
            json!("random initialisation (spikedrive-model Model::random)"),
        );
        provenance.insert("seed".into(), json!(seed));
        provenance.insert("gain".into(), json!(gain));
        provenance.insert("runtime_version".into(), json!(env!("CARGO_PKG_VERSION")));
        Model::from_tensors(variant, preset, provenance, tensors)
    }
}

/// Uniform bound of every layer's weights, by layer prefix (`bev.conv1`).
fn weight_bounds(specs: &[TensorSpec], gain: f32) -> BTreeMap<&str, f32> {
    specs
        .iter()
        .filter_map(|s| {
            let layer = s.name.strip_suffix(".weight")?;
            // Weights are [out, in, ...]: fan-in is the product of all axes but the first.
            let fan_in: usize = s.shape[1..].iter().product();
            let gain = if layer.starts_with("decoder.") {
                RELU_GAIN
            } else {
                gain
            };
            Some((layer, gain * (3.0 / fan_in as f32).sqrt()))
        })
        .collect()
}

fn init_tensor(
    spec: &TensorSpec,
    encoder: EncoderKind,
    bounds: &BTreeMap<&str, f32>,
    seed: u64,
) -> Tensor {
    let len = spec.shape.iter().product();
    let name = spec.name.as_str();
    let mut rng = SplitMix64::new(seed ^ fnv1a(name.as_bytes()));
    let (layer, kind) = name.rsplit_once('.').unwrap_or(("", name));
    let data = match kind {
        "mf" => membership(spec.shape[0], spec.shape[1], encoder),
        "weight" if layer.starts_with("norm.") => vec![1.0; len],
        "weight" | "pos" => {
            let bound = bounds.get(layer).copied().unwrap_or(0.0);
            (0..len).map(|_| bound * rng.symmetric()).collect()
        }
        _ => vec![0.0; len],
    };
    Tensor {
        shape: spec.shape.clone(),
        data,
    }
}

/// `channels` copies of N membership functions evenly spread over [0, 1], as (a, b, c) triangles
/// or (mean, sigma, 0) Gaussians; [channels, n, 3] row-major.
fn membership(channels: usize, n: usize, encoder: EncoderKind) -> Vec<f32> {
    let width = if n > 1 { 1.0 / (n - 1) as f32 } else { 1.0 };
    let centre = |i: usize| if n > 1 { i as f32 * width } else { 0.5 };
    let one: Vec<f32> = (0..n)
        .flat_map(|i| match encoder {
            EncoderKind::Gaussian => [centre(i), width / 2.0, 0.0],
            _ => [centre(i) - width, centre(i), centre(i) + width],
        })
        .collect();
    one.repeat(channels)
}

/// FNV-1a 64-bit hash: a stable, platform-independent stream id from a tensor name.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// SplitMix64 (Steele, Lea, Flood 2014): tiny, fast, and good enough for weight initialisation.
struct SplitMix64(u64);

impl SplitMix64 {
    fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [-1, 1) with 24 bits of resolution.
    fn symmetric(&mut self) -> f32 {
        let unit = (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
        2.0 * unit - 1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_membership_function_covers_the_unit_interval() {
        assert_eq!(membership(1, 1, EncoderKind::Triangular), [-0.5, 0.5, 1.5]);
    }

    #[test]
    fn three_triangles_partition_the_unit_interval() {
        let mf = membership(2, 3, EncoderKind::Triangular);
        assert_eq!(&mf[..9], [-0.5, 0.0, 0.5, 0.0, 0.5, 1.0, 0.5, 1.0, 1.5]);
        assert_eq!(mf[..9], mf[9..]);
    }

    #[test]
    fn gaussians_have_positive_sigma_and_zero_third_slot() {
        assert_eq!(
            membership(1, 3, EncoderKind::Gaussian),
            [0.0, 0.25, 0.0, 0.5, 0.25, 0.0, 1.0, 0.25, 0.0]
        );
    }

    #[test]
    fn symmetric_draws_stay_in_range_and_are_seeded() {
        let mut a = SplitMix64::new(3);
        let draws: Vec<f32> = (0..10_000).map(|_| a.symmetric()).collect();
        assert!(draws.iter().all(|v| (-1.0..1.0).contains(v)));
        let mean = draws.iter().sum::<f32>() / draws.len() as f32;
        assert!(mean.abs() < 0.05, "mean {mean}");
        let mut b = SplitMix64::new(3);
        assert_eq!(b.symmetric(), draws[0]);
    }

    #[test]
    fn fan_in_sets_the_bound() {
        let spec = |name: &str, shape: Vec<usize>| TensorSpec {
            name: name.into(),
            dtype: super::super::Dtype::F32,
            shape,
        };
        let specs = [
            spec("bev.conv1.weight", vec![8, 3, 5, 5]),
            spec("head.out.weight", vec![5, 12]),
        ];
        let bounds = weight_bounds(&specs, 2.0);
        assert_eq!(bounds["bev.conv1"], 2.0 * (3.0f32 / 75.0).sqrt());
        assert_eq!(bounds["head.out"], 1.0);
    }
}
