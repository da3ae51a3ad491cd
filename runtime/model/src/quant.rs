//! The fixed-point scheme of quantized models (format version 2; `runtime/model/FORMAT.md`,
//! "Quantized models"; docs/quantization.md): the manifest's `quantization` object, derived from
//! the bit width, the scale granularity and the spiking parameters, and the tensor list of a
//! quantized model.
//!
//! Units. Each synaptic layer has a real scale `s_c` per output channel (one for the whole layer
//! at [`Granularity::Layer`]): weight `w` is stored as `round(w / s_c)` in `bits` bits. The
//! membranes and currents of channel c are integers in units of `s_c / 2^membrane_shift`, so a
//! spike adds `w_int << membrane_shift` and biases, positional terms, thresholds and residual
//! counts are stored in those units. Inputs, membership parameters and degrees are integers in
//! units of `2^-input_fraction_bits`; attention scores and coincidence counts (already integers)
//! enter their neurons shifted left by `membrane_shift`.

use serde::{Deserialize, Serialize};

use super::graph::{Dtype, Geometry, TensorSpec, tensor_specs};
use super::sizes::NeuronParams;
use super::variant::Variant;

/// Narrowest weight width `spikedrive quantize` writes.
pub const MIN_BITS: u8 = 4;
/// Widest weight width: weights are stored as I8.
pub const MAX_BITS: u8 = 8;
/// Fraction bits of a membrane below one weight unit.
pub const MEMBRANE_SHIFT: u32 = 8;
/// Fraction bits of inputs, membership parameters, degrees and the encoder's IF neurons.
pub const INPUT_FRACTION_BITS: u32 = 16;
/// Fraction bits of the general leak multiplier ([`Leak::Multiplier`]).
pub const LEAK_FRACTION_BITS: u32 = 16;
/// Bound on every threshold (at most this) and on the worst-case current of every layer (below
/// this): then membranes stay below it too, and no sum, difference, leak or reset leaves i32 (the
/// loader rejects a model that could exceed it).
pub const CURRENT_LIMIT: i64 = 1 << 30;

/// Whether a layer has one weight scale or one per output channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Granularity {
    /// One scale for all weights of a layer.
    Layer,
    /// One scale per output channel (conv output channel, linear output feature).
    Channel,
}

impl Granularity {
    /// Parses `layer` or `channel`.
    pub fn by_name(name: &str) -> Option<Granularity> {
        match name {
            "layer" => Some(Granularity::Layer),
            "channel" => Some(Granularity::Channel),
            _ => None,
        }
    }
}

/// The integer LIF leak `v <- v + (x - v) / tau_m`, rounded toward minus infinity.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Leak {
    /// `tau_m = 2^k`: `v <- v + ((x - v) >> k)` (arithmetic shift).
    Shift(u32),
    /// Any other `tau_m`: `v <- v + (((x - v) * m) >> 16)` in 64 bits, m = round(2^16 / tau_m).
    Multiplier(u32),
}

impl Leak {
    /// The leak of time constant `tau_m` (>= 1).
    pub fn of_tau(tau_m: f64) -> Result<Leak, String> {
        if !(tau_m.is_finite() && tau_m >= 1.0) {
            return Err(format!("tau_m {tau_m} must be finite and >= 1"));
        }
        let k = tau_m.log2();
        if k.fract() == 0.0 && k <= f64::from(LEAK_FRACTION_BITS) {
            return Ok(Leak::Shift(k as u32));
        }
        let m = (f64::from(1u32 << LEAK_FRACTION_BITS) / tau_m).round();
        if m < 1.0 {
            return Err(format!(
                "tau_m {tau_m} is too long for a 16-bit leak multiplier"
            ));
        }
        Ok(Leak::Multiplier(m as u32))
    }

    /// One leak step from membrane `v` toward input `x`. The result lies between `v` and `x`, so it
    /// never leaves i32.
    #[inline(always)]
    pub fn apply(self, v: i32, x: i32) -> i32 {
        let d = i64::from(x) - i64::from(v);
        let step = match self {
            Leak::Shift(k) => d >> k,
            Leak::Multiplier(m) => (d * i64::from(m)) >> LEAK_FRACTION_BITS,
        };
        // |step| <= |d| with the sign of d: v + step is between v and x.
        (i64::from(v) + step) as i32
    }
}

/// The manifest's `quantization` object. Everything but `bits` and `granularity` is derived
/// ([`Quantization::derive`]); a reader rejects a stored copy that differs.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Quantization {
    /// Weight width, [`MIN_BITS`]..=[`MAX_BITS`]; weights lie in ±(2^(bits-1) - 1).
    pub bits: u8,
    /// Scale granularity of the synaptic layers.
    pub granularity: Granularity,
    /// [`MEMBRANE_SHIFT`].
    pub membrane_shift: u32,
    /// [`INPUT_FRACTION_BITS`].
    pub input_fraction_bits: u32,
    /// The LIF leak of `neuron.tau_m`.
    pub leak: Leak,
    /// Threshold of the encoder's IF neurons: round(if_threshold * 2^input_fraction_bits).
    pub if_threshold: i32,
    /// Threshold of the attention score neurons: round(2^membrane_shift * threshold / s_att).
    pub score_threshold: i32,
    /// Threshold of the attention output neurons O: round(2^membrane_shift * threshold).
    pub value_threshold: i32,
}

impl Quantization {
    /// The scheme at `bits` and `granularity` for a `variant` model with these spiking parameters
    /// and encoder IF threshold; fails, saying why, for unsupported variants or out-of-range values.
    pub fn derive(
        variant: Variant,
        bits: u8,
        granularity: Granularity,
        neuron: Option<&NeuronParams>,
        if_threshold: Option<f64>,
    ) -> Result<Quantization, String> {
        if !supports(variant) {
            return Err(format!(
                "variant {variant} cannot be quantized (supported: fuzzy and fuzzy-nodec, the \
                 triangular membership encoders)"
            ));
        }
        if !(MIN_BITS..=MAX_BITS).contains(&bits) {
            return Err(format!(
                "quantization.bits {bits} is outside {MIN_BITS}..={MAX_BITS}"
            ));
        }
        let neuron = neuron.ok_or("a quantized model needs neuron parameters")?;
        let if_threshold = if_threshold.ok_or("a quantized model needs encoder.if_threshold")?;
        let unit = f64::from(1u32 << MEMBRANE_SHIFT);
        Ok(Quantization {
            bits,
            granularity,
            membrane_shift: MEMBRANE_SHIFT,
            input_fraction_bits: INPUT_FRACTION_BITS,
            leak: Leak::of_tau(neuron.tau_m)?,
            if_threshold: threshold(
                "encoder.if_threshold",
                if_threshold * f64::from(1u32 << INPUT_FRACTION_BITS),
            )?,
            score_threshold: threshold(
                "score threshold",
                unit * neuron.threshold / neuron.attention_scale,
            )?,
            value_threshold: threshold("neuron.threshold", unit * neuron.threshold)?,
        })
    }

    /// Largest stored weight magnitude, 2^(bits-1) - 1.
    pub fn qmax(&self) -> i32 {
        (1 << (self.bits - 1)) - 1
    }
}

/// `value` rounded, if it is a usable positive threshold (1 ..= [`CURRENT_LIMIT`]).
fn threshold(what: &str, value: f64) -> Result<i32, String> {
    let r = value.round();
    if r.is_finite() && r >= 1.0 && r <= CURRENT_LIMIT as f64 {
        Ok(r as i32)
    } else {
        Err(format!(
            "{what} gives the fixed-point threshold {value}, outside 1..=2^30"
        ))
    }
}

/// Whether `variant` has a fixed-point form: the spiking variants with triangular membership
/// encoders (rate, analog and Gaussian encoders are not quantized).
pub fn supports(variant: Variant) -> bool {
    matches!(variant, Variant::Fuzzy | Variant::FuzzyNodec)
}

/// Whether the synaptic layer `layer` (tensor prefix) ends in LIF neurons, and whether they are
/// ternary: every conv and linear layer but `head.out` (and the f32 decoder); Q and K are ternary.
pub fn layer_neurons(layer: &str) -> Option<bool> {
    match layer {
        "head.out" => None,
        "attn.q" | "attn.k" => Some(true),
        l if l.starts_with("decoder.") => None,
        _ => Some(false),
    }
}

/// Every tensor of a quantized `variant` model at `geometry`: the f32 list of [`tensor_specs`]
/// with membership parameters, weights, biases and positional terms in integers (I32, I8, I32,
/// I32), and after each synaptic layer's bias its `scale` (F32 [out]), `threshold` (I32 [out]) if
/// it has neurons, `threshold_neg` (I32 [out]) if they are ternary, and for `ffn.2` the
/// `residual` (I32 [embed]: one residual count). The decoder stays F32.
pub fn quant_tensor_specs(variant: Variant, geometry: &Geometry) -> Vec<TensorSpec> {
    let mut out = Vec::new();
    for spec in tensor_specs(variant, geometry) {
        let (layer, kind) = spec.name.rsplit_once('.').unwrap_or(("", ""));
        let (layer, kind) = (layer.to_owned(), kind.to_owned());
        let float = layer.starts_with("decoder.");
        let dtype = match kind.as_str() {
            _ if float => Dtype::F32,
            "weight" => Dtype::I8,
            _ => Dtype::I32,
        };
        let channels = spec.shape[0];
        out.push(TensorSpec { dtype, ..spec });
        if kind != "bias" || float {
            continue;
        }
        let extra = |name: &str, dtype| TensorSpec {
            name: format!("{layer}.{name}"),
            dtype,
            shape: vec![channels],
        };
        out.push(extra("scale", Dtype::F32));
        if let Some(ternary) = layer_neurons(&layer) {
            out.push(extra("threshold", Dtype::I32));
            if ternary {
                out.push(extra("threshold_neg", Dtype::I32));
            }
        }
        if layer == "ffn.2" {
            out.push(extra("residual", Dtype::I32));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tau_two_is_a_shift_and_others_a_multiplier() {
        assert_eq!(Leak::of_tau(2.0), Ok(Leak::Shift(1)));
        assert_eq!(Leak::of_tau(1.0), Ok(Leak::Shift(0)));
        assert_eq!(Leak::of_tau(3.0), Ok(Leak::Multiplier(21845)));
        assert!(Leak::of_tau(0.5).is_err());
        assert!(Leak::of_tau(f64::NAN).is_err());
    }

    #[test]
    fn shift_leak_rounds_toward_minus_infinity() {
        let leak = Leak::Shift(1);
        // v + floor((x - v) / 2).
        assert_eq!(leak.apply(0, 3), 1);
        assert_eq!(leak.apply(0, -3), -2);
        assert_eq!(leak.apply(1, 0), 0);
        assert_eq!(leak.apply(-1, 0), -1);
        assert_eq!(leak.apply(5, 5), 5);
        // With no input a membrane halves, rounded down: v >> 1.
        for v in [-7, -6, -1, 0, 1, 6, 7, i32::MIN, i32::MAX] {
            assert_eq!(leak.apply(v, 0), v >> 1, "v = {v}");
        }
    }

    #[test]
    fn leak_stays_between_membrane_and_input_at_the_i32_edges() {
        for leak in [
            Leak::Shift(0),
            Leak::Shift(1),
            Leak::Shift(3),
            Leak::Multiplier(21845),
            Leak::Multiplier(65536),
        ] {
            for (v, x) in [
                (i32::MIN, i32::MAX),
                (i32::MAX, i32::MIN),
                (i32::MAX, i32::MAX),
                (i32::MIN, i32::MIN),
                (0, i32::MIN),
                (-1, i32::MAX),
            ] {
                let r = leak.apply(v, x);
                assert!(r >= v.min(x) && r <= v.max(x), "{leak:?} {v} {x} -> {r}");
            }
        }
        // The multiplier for tau 2 would be 32768: the same values as the shift.
        for (v, x) in [(0, 3), (0, -3), (7, -100), (-9, 4)] {
            assert_eq!(
                Leak::Multiplier(32768).apply(v, x),
                Leak::Shift(1).apply(v, x)
            );
        }
    }

    #[test]
    fn derive_checks_bits_and_variant() {
        let neuron = NeuronParams {
            time_steps: 5,
            tau_m: 2.0,
            threshold: 1.0,
            threshold_neg: -4.0,
            attention_scale: 0.5,
        };
        let q = Quantization::derive(
            Variant::Fuzzy,
            8,
            Granularity::Channel,
            Some(&neuron),
            Some(1.0),
        )
        .unwrap();
        assert_eq!(
            (
                q.qmax(),
                q.if_threshold,
                q.score_threshold,
                q.value_threshold
            ),
            (127, 65536, 512, 256)
        );
        for bits in [3, 9] {
            let err = Quantization::derive(
                Variant::Fuzzy,
                bits,
                Granularity::Layer,
                Some(&neuron),
                Some(1.0),
            )
            .unwrap_err();
            assert!(err.contains("outside 4..=8"), "{err}");
        }
        let err = Quantization::derive(
            Variant::Gauss,
            8,
            Granularity::Layer,
            Some(&neuron),
            Some(1.0),
        )
        .unwrap_err();
        assert!(err.contains("cannot be quantized"), "{err}");
    }
}
