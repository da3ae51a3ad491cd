//! Post-training quantization of an f32 model into the fixed-point scheme of [`super::quant`]:
//! symmetric weight scales per layer or per output channel (`s = max |w| / qmax`), round to
//! nearest (ties away from zero) and saturation to the representable range; and the way back to
//! an f32 model of the rounded values.

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::json;

use super::error::ModelError;
use super::load::sha256_hex;
use super::model::{Model, TENSORS_FILE};
use super::quant::{CURRENT_LIMIT, Granularity, Quantization, layer_neurons};
use super::quant_tensors::{QuantTensor, TensorData};

impl Model {
    /// This f32 model quantized to `bits` (4..=8) bit weights with scales per `granularity`: a
    /// format-version-2 model holding I8 weights, I32 biases, positional terms, thresholds,
    /// residual units and membership parameters, F32 scales and the F32 decoder. Its provenance
    /// is this model's plus a `quantization` record (source checksum, bits, granularity).
    pub fn quantize(&self, bits: u8, granularity: Granularity) -> Result<Model, ModelError> {
        if self.quant.is_some() {
            return Err(ModelError::Quantize(
                "the model is already quantized".into(),
            ));
        }
        let m = &self.manifest;
        let params = Quantization::derive(
            m.variant,
            bits,
            granularity,
            m.neuron.as_ref(),
            m.encoder.if_threshold,
        )
        .map_err(ModelError::Quantize)?;
        let neuron = m
            .neuron
            .as_ref()
            .expect("derive checked the neuron parameters");
        let mut manifest = m.quantized(params.clone()).map_err(ModelError::Quantize)?;
        manifest.provenance.insert(
            "quantization".into(),
            json!({
                "method": "post-training, symmetric, round to nearest",
                "source_safetensors_sha256": m.safetensors_sha256,
                "bits": bits,
                "granularity": granularity,
            }),
        );
        let quantizer = Quantizer {
            params: &params,
            thresholds: (neuron.threshold, neuron.threshold_neg),
        };
        let mut stored = BTreeMap::new();
        for (name, tensor) in &self.tensors {
            let stored_as = |data| QuantTensor {
                shape: tensor.shape.clone(),
                data,
            };
            if name.starts_with("decoder.") {
                stored.insert(
                    name.clone(),
                    stored_as(TensorData::F32(tensor.data.clone())),
                );
            } else if name.ends_with(".mf") {
                let mf = quantizer.membership(name, &tensor.data)?;
                stored.insert(name.clone(), stored_as(TensorData::I32(mf)));
            } else if let Some(layer) = name.strip_suffix(".weight") {
                quantizer.layer(self, layer, &mut stored)?;
            }
        }
        let mut model = Model::assemble(manifest, stored, Path::new(TENSORS_FILE))?;
        model.manifest.safetensors_sha256 = sha256_hex(&model.safetensors_bytes()?);
        Ok(model)
    }
}

impl Model {
    /// The f32 model of this quantized model's values: every stored value times its unit (the
    /// tensors [`Model::tensor`] already shows), as a format-version-1 model that the f32 engine
    /// runs. It separates the cost of rounding the weights from that of integer arithmetic
    /// (docs/quantization.md §3). Its provenance records the scheme it came from.
    pub fn dequantized(&self) -> Result<Model, ModelError> {
        let q = self
            .quant
            .as_ref()
            .ok_or_else(|| ModelError::Quantize("the model is not quantized".into()))?;
        let mut manifest = self.manifest.rederive(None).map_err(ModelError::Quantize)?;
        manifest.provenance = self.manifest.provenance.clone();
        manifest.provenance.insert(
            "dequantized_from".into(),
            json!({
                "safetensors_sha256": self.manifest.safetensors_sha256,
                "quantization": q.params(),
            }),
        );
        let mut model = Model {
            manifest,
            tensors: self.tensors.clone(),
            quant: None,
        };
        model.manifest.safetensors_sha256 = sha256_hex(&model.safetensors_bytes()?);
        Ok(model)
    }
}

/// The rounding rules of one quantization run.
struct Quantizer<'a> {
    params: &'a Quantization,
    /// The neurons' (threshold, threshold_neg).
    thresholds: (f64, f64),
}

impl Quantizer<'_> {
    /// Membership parameters in units of 2^-input_fraction_bits; fails if rounding breaks a < b < c.
    fn membership(&self, name: &str, data: &[f32]) -> Result<Vec<i32>, ModelError> {
        let unit = f64::from(1u32 << self.params.input_fraction_bits);
        let fixed: Vec<i32> = data
            .iter()
            .map(|&v| saturate(f64::from(v) * unit))
            .collect();
        if let Some(i) = fixed
            .chunks_exact(3)
            .position(|p| !(p[0] < p[1] && p[1] < p[2]))
        {
            return Err(ModelError::Quantize(format!(
                "{name}: function {i} collapses at {} fraction bits",
                self.params.input_fraction_bits
            )));
        }
        Ok(fixed)
    }

    /// The synaptic layer `layer`: weight, bias, scale, thresholds, positional term and residual
    /// unit, into `out`.
    fn layer(
        &self,
        model: &Model,
        layer: &str,
        out: &mut BTreeMap<String, QuantTensor>,
    ) -> Result<(), ModelError> {
        let get = |kind: &str| model.tensor(&format!("{layer}.{kind}"));
        let (weight, bias) = (get("weight")?, get("bias")?);
        let channels = bias.data.len();
        let scales = self.scales(&weight.data, channels);
        let unit = f64::from(1u32 << self.params.membrane_shift);
        let qmax = f64::from(self.params.qmax());
        let fan_in = weight.data.len() / channels;
        let weights = (weight.data.iter().enumerate())
            .map(|(i, &w)| {
                let s = f64::from(scales[i / fan_in]);
                (f64::from(w) / s).round().clamp(-qmax, qmax) as i8
            })
            .collect();
        // A value in channel c's membrane units.
        let fixed = |c: usize, v: f64| saturate(v * unit / f64::from(scales[c]));
        let per_channel = |v: f64| (0..channels).map(|c| fixed(c, v)).collect::<Vec<_>>();
        let mut put = |kind: &str, shape: Vec<usize>, data| {
            out.insert(format!("{layer}.{kind}"), QuantTensor { shape, data });
        };
        put("weight", weight.shape.clone(), TensorData::I8(weights));
        let biases = (0..channels)
            .map(|c| fixed(c, f64::from(bias.data[c])))
            .collect();
        put("bias", vec![channels], TensorData::I32(biases));
        put("scale", vec![channels], TensorData::F32(scales.clone()));
        if let Some(ternary) = layer_neurons(layer) {
            let (pos, neg) = self.thresholds;
            let positive = per_channel(pos).into_iter().map(|t| t.max(1)).collect();
            put("threshold", vec![channels], TensorData::I32(positive));
            if ternary {
                let negative = per_channel(neg).into_iter().map(|t| t.min(-1)).collect();
                put("threshold_neg", vec![channels], TensorData::I32(negative));
            }
        }
        if layer == "ffn.2" {
            put(
                "residual",
                vec![channels],
                TensorData::I32(per_channel(1.0)),
            );
        }
        if let Ok(pos) = get("pos") {
            let fixed_pos = (pos.data.iter().enumerate())
                .map(|(i, &p)| fixed(i % channels, f64::from(p)))
                .collect();
            put("pos", pos.shape.clone(), TensorData::I32(fixed_pos));
        }
        Ok(())
    }

    /// Symmetric scales, one per output channel (`max |w| / qmax` of its row, or of the whole
    /// layer at layer granularity); an all-zero row gets 1 / qmax.
    fn scales(&self, weights: &[f32], channels: usize) -> Vec<f32> {
        let qmax = self.params.qmax() as f32;
        let row_max: Vec<f32> = weights
            .chunks_exact(weights.len() / channels)
            .map(|row| row.iter().fold(0.0f32, |m, w| m.max(w.abs())))
            .collect();
        let layer_max = row_max.iter().fold(0.0f32, |m, &w| m.max(w));
        row_max
            .into_iter()
            .map(|m| {
                let m = match self.params.granularity {
                    Granularity::Layer => layer_max,
                    Granularity::Channel => m,
                };
                if m > 0.0 { m / qmax } else { 1.0 / qmax }
            })
            .collect()
    }
}

/// `v` rounded to nearest and saturated to ±2^30.
fn saturate(v: f64) -> i32 {
    let limit = CURRENT_LIMIT as f64;
    v.round().clamp(-limit, limit) as i32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_round_half_away_from_zero_and_saturate_at_2_pow_30() {
        assert_eq!(saturate(2.5), 3);
        assert_eq!(saturate(-2.5), -3);
        assert_eq!(saturate(-0.4), 0);
        assert_eq!(saturate(1e12), 1 << 30);
        assert_eq!(saturate(-1e12), -(1 << 30));
        assert_eq!(saturate(f64::from(i32::MAX)), 1 << 30);
    }
}
