//! `manifest.json`: what a model is, self-contained (a model never needs its preset file to load).
//!
//! Everything in a manifest except the provenance, the checksum and the preset name is a function of
//! (variant, sensors, network sizes, spiking parameters). [`Manifest::from_json`] re-derives those
//! parts and rejects a manifest whose stored copy differs, naming the first differing field.

use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::error::ModelError;
use super::graph::{DecoderParams, Geometry, TensorSpec, tensor_specs};
use super::preset::{Preset, PresetError, validate_parts};
use super::quant::{Quantization, quant_tensor_specs};
use super::sizes::{NetworkSizes, NeuronParams, SensorGeometry};
use super::variant::{EncoderKind, Variant};

/// The newest format version, which this build reads and writes: version 2 added quantized models
/// (the `quantization` object, I8 and I32 tensors). Bump it on any change a reader of version
/// `FORMAT_VERSION` would misread; readers reject every version they do not know.
pub const FORMAT_VERSION: u32 = 2;
/// The version of f32 models: they are unchanged since version 1 and still written as version 1,
/// so readers of version 1 read them.
pub const FLOAT_FORMAT_VERSION: u32 = 1;

/// BEV pixels are uint8 0..=255 (docs/highway-v0.md §10.1); encoders see them divided by 255.
const BEV_INPUT_SCALE: f64 = 1.0 / 255.0;
/// Pseudo-image values are already in [0, 1] (docs/highway-v0.md §10.4).
const PSEUDO_INPUT_SCALE: f64 = 1.0;
/// Encoder IF neurons fire at 1.0 with subtractive reset (docs/architecture.md §3).
const ENCODER_THRESHOLD: f64 = 1.0;

/// Free-form record of where a model came from: trainer, commit, seed, steps, evaluation results.
pub type Provenance = serde_json::Map<String, Value>;

/// The parsed `manifest.json`. Field order is the file's order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// [`FLOAT_FORMAT_VERSION`] for f32 models, [`FORMAT_VERSION`] for quantized ones.
    pub format_version: u32,
    /// The network variant.
    pub variant: Variant,
    /// Name of the preset the sizes came from (informational; the sizes below are authoritative).
    pub preset: String,
    /// Decisions per second the policy was trained for, in Hz.
    pub policy_frequency: f64,
    /// Sensor geometry the inputs must have.
    pub sensors: SensorGeometry,
    /// Network sizes.
    pub network: NetworkSizes,
    /// Spiking dynamics; `None` exactly for `ann`.
    pub neuron: Option<NeuronParams>,
    /// Input encoding.
    pub encoder: EncoderParams,
    /// Population decoder; present exactly for the population variants (fuzzy, gauss).
    pub decoder: Option<DecoderParams>,
    /// The layer graph with every shape, derived from the sizes above.
    pub geometry: Geometry,
    /// The fixed-point scheme of a quantized model (format version 2); absent for f32 models.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quantization: Option<Quantization>,
    /// Where the weights came from.
    pub provenance: Provenance,
    /// Every tensor of `model.safetensors`, in [`tensor_specs`] order.
    pub tensors: Vec<TensorSpec>,
    /// SHA-256 of `model.safetensors`, 64 lowercase hex digits.
    pub safetensors_sha256: String,
}

/// How pixels become the first layer's input.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderParams {
    /// Encoding kind.
    pub kind: EncoderKind,
    /// Membership functions per channel (N), for triangular/gaussian.
    pub mf_count: Option<usize>,
    /// Threshold of the encoder's IF neurons, for triangular/gaussian.
    pub if_threshold: Option<f64>,
    /// Factor taking BEV pixel values to [0, 1] before encoding.
    pub bev_input_scale: f64,
    /// Factor taking pseudo-image values to [0, 1] before encoding.
    pub lidar_input_scale: f64,
}

impl EncoderParams {
    fn derive(variant: Variant, network: &NetworkSizes) -> EncoderParams {
        let kind = variant.encoder();
        let mf = kind.has_membership();
        EncoderParams {
            kind,
            mf_count: mf.then_some(network.mf_count),
            if_threshold: mf.then_some(ENCODER_THRESHOLD),
            bev_input_scale: BEV_INPUT_SCALE,
            lidar_input_scale: PSEUDO_INPUT_SCALE,
        }
    }
}

impl Manifest {
    /// The manifest of a `variant` model at `preset`'s sizes. `safetensors_sha256` is left empty: the
    /// writer fills it in from the bytes it writes.
    pub fn new(
        variant: Variant,
        preset: &Preset,
        provenance: Provenance,
    ) -> Result<Manifest, ModelError> {
        preset.validate()?;
        let neuron = variant.is_spiking().then(|| preset.spiking.clone());
        Self::derive(
            variant,
            &preset.name,
            preset.policy_frequency,
            &preset.sensors,
            &preset.network,
            neuron,
            None,
        )
        .map(|m| Manifest { provenance, ..m })
        .map_err(|reason| {
            PresetError::Invalid {
                name: preset.name.clone(),
                reason,
            }
            .into()
        })
    }

    /// Parses and checks `manifest.json` bytes (`path` names the file in errors): the version first
    /// (so a future format is reported as such), then the fields, then self-consistency.
    pub fn from_json(bytes: &[u8], path: &Path) -> Result<Manifest, ModelError> {
        let syntax = |source| ModelError::ManifestSyntax {
            path: path.to_owned(),
            source,
        };
        let value: Value = serde_json::from_slice(bytes).map_err(syntax)?;
        check_version(&value, path)?;
        let manifest: Manifest = serde_json::from_value(value).map_err(syntax)?;
        manifest.check_version_content(path)?;
        manifest.check(path)?;
        Ok(manifest)
    }

    /// Checks that the stored derived parts equal those re-derived from the sizes, that the sizes
    /// are valid, and that the checksum is well formed.
    pub fn check(&self, path: &Path) -> Result<(), ModelError> {
        let inconsistent = |reason: String| ModelError::Inconsistent {
            path: path.to_owned(),
            reason,
        };
        validate_parts(
            self.policy_frequency,
            &self.sensors,
            &self.network,
            self.neuron.as_ref(),
        )
        .map_err(inconsistent)?;
        if self.variant.is_spiking() != self.neuron.is_some() {
            let want = if self.variant.is_spiking() {
                "needs"
            } else {
                "must not have"
            };
            return Err(inconsistent(format!(
                "variant {} {want} `neuron` parameters",
                self.variant
            )));
        }
        let quantization = match &self.quantization {
            Some(q) => Some(
                Quantization::derive(
                    self.variant,
                    q.bits,
                    q.granularity,
                    self.neuron.as_ref(),
                    self.encoder.if_threshold,
                )
                .map_err(inconsistent)?,
            ),
            None => None,
        };
        let derived = self.rederive(quantization).map_err(inconsistent)?;
        let derived = Manifest {
            provenance: self.provenance.clone(),
            safetensors_sha256: self.safetensors_sha256.clone(),
            ..derived
        };
        if let Some(field) = first_difference(&to_value(self), &to_value(&derived), String::new()) {
            return Err(inconsistent(format!(
                "`{field}` does not match what the variant and sizes give"
            )));
        }
        let hex = &self.safetensors_sha256;
        if hex.len() != 64
            || !hex
                .bytes()
                .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
        {
            return Err(inconsistent(format!(
                "safetensors_sha256 `{hex}` is not 64 lowercase hex digits"
            )));
        }
        Ok(())
    }

    /// The quantized form of this f32 manifest with the scheme `quantization` (derived by the
    /// caller): format version 2, the quantized tensor list, the same provenance.
    pub(crate) fn quantized(&self, quantization: Quantization) -> Result<Manifest, String> {
        self.rederive(Some(quantization)).map(|m| Manifest {
            provenance: self.provenance.clone(),
            ..m
        })
    }

    /// The manifest this one's variant, preset name, sizes and neuron parameters give with
    /// `quantization` (empty provenance and checksum).
    pub(crate) fn rederive(&self, quantization: Option<Quantization>) -> Result<Manifest, String> {
        Self::derive(
            self.variant,
            &self.preset,
            self.policy_frequency,
            &self.sensors,
            &self.network,
            self.neuron.clone(),
            quantization,
        )
    }

    /// Version 2 is the quantized format and version 1 the f32 one: each needs (or must not have)
    /// the `quantization` object.
    fn check_version_content(&self, path: &Path) -> Result<(), ModelError> {
        let reason = match (self.format_version, &self.quantization) {
            (FORMAT_VERSION, None) => {
                "format_version 2 is the quantized format, but there is no `quantization` object                  (f32 models are version 1)"
            }
            (FLOAT_FORMAT_VERSION, Some(_)) => {
                "a `quantization` object needs format_version 2 (version 1 holds f32 models only)"
            }
            _ => return Ok(()),
        };
        Err(ModelError::Inconsistent {
            path: path.to_owned(),
            reason: reason.into(),
        })
    }

    fn derive(
        variant: Variant,
        preset: &str,
        policy_frequency: f64,
        sensors: &SensorGeometry,
        network: &NetworkSizes,
        neuron: Option<NeuronParams>,
        quantization: Option<Quantization>,
    ) -> Result<Manifest, String> {
        let geometry = Geometry::derive(variant, network, sensors)?;
        let (format_version, tensors) = match quantization {
            Some(_) => (FORMAT_VERSION, quant_tensor_specs(variant, &geometry)),
            None => (FLOAT_FORMAT_VERSION, tensor_specs(variant, &geometry)),
        };
        Ok(Manifest {
            format_version,
            variant,
            preset: preset.to_owned(),
            policy_frequency,
            sensors: sensors.clone(),
            network: network.clone(),
            neuron,
            encoder: EncoderParams::derive(variant, network),
            decoder: geometry.decoder,
            tensors,
            geometry,
            quantization,
            provenance: Provenance::new(),
            safetensors_sha256: String::new(),
        })
    }
}

/// Rejects a manifest whose `format_version` is missing or neither [`FLOAT_FORMAT_VERSION`] nor
/// [`FORMAT_VERSION`].
fn check_version(value: &Value, path: &Path) -> Result<(), ModelError> {
    let found = value.get("format_version");
    let known = [FLOAT_FORMAT_VERSION, FORMAT_VERSION].map(u64::from);
    if found
        .and_then(Value::as_u64)
        .is_some_and(|v| known.contains(&v))
    {
        return Ok(());
    }
    let found = found.map_or_else(|| "none".to_owned(), Value::to_string);
    Err(ModelError::UnsupportedVersion {
        path: path.to_owned(),
        found,
        supported: FORMAT_VERSION,
    })
}

fn to_value(manifest: &Manifest) -> Value {
    // A Manifest is plain data (no maps with non-string keys), so serialising cannot fail.
    serde_json::to_value(manifest).unwrap_or(Value::Null)
}

/// Dotted path of the first place `a` and `b` differ (`geometry.bev.convs[1].output`), if any.
fn first_difference(a: &Value, b: &Value, path: String) -> Option<String> {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let keys = x.keys().chain(y.keys().filter(|k| !x.contains_key(*k)));
            keys.into_iter().find_map(|k| match (x.get(k), y.get(k)) {
                (Some(u), Some(v)) => first_difference(u, v, join(&path, k)),
                _ => Some(join(&path, k)),
            })
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => x
            .iter()
            .zip(y)
            .enumerate()
            .find_map(|(i, (u, v))| first_difference(u, v, format!("{path}[{i}]"))),
        _ => (a != b).then_some(path),
    }
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_owned()
    } else {
        format!("{path}.{key}")
    }
}
