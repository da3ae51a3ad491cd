//! Quantized models (format version 2): post-training quantization's rounding and saturation,
//! save and load round trips, the f32 view, version-1 models still loading, and the clear errors
//! of bad quantized files (wrong dtype, missing scale, bits out of range, weights beyond the bit
//! width, thresholds out of range, currents that could overflow).

mod model_common;

use model_common::{Scratch, edit_tensor, read_manifest, tiny, write_manifest};
use safetensors::Dtype as StDtype;
use serde_json::json;
use spikedrive_model::{
    FLOAT_FORMAT_VERSION, FORMAT_VERSION, Granularity, Leak, Model, ModelError, Variant,
};

fn quantized(variant: Variant, bits: u8, granularity: Granularity) -> (Model, Model) {
    let model = Model::random(variant, &tiny(), 5).unwrap();
    let q = model.quantize(bits, granularity).unwrap();
    (model, q)
}

/// A quantized tiny model saved in a fresh scratch folder.
fn saved_quantized() -> (Scratch, std::path::PathBuf) {
    let scratch = Scratch::new("quant");
    let dir = scratch.path("q");
    quantized(Variant::Fuzzy, 8, Granularity::Channel)
        .1
        .save(&dir)
        .unwrap();
    (scratch, dir)
}

fn load_err(dir: &std::path::Path) -> ModelError {
    Model::load(dir).expect_err("the model should be rejected")
}

#[test]
fn the_shipped_version_1_model_still_loads_and_quantizes() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/default");
    let model = Model::load(&dir).unwrap();
    assert_eq!(model.manifest().format_version, FLOAT_FORMAT_VERSION);
    assert!(model.quantized().is_none());
    let q = model.quantize(8, Granularity::Channel).unwrap();
    assert_eq!(q.manifest().format_version, FORMAT_VERSION);
    let params = q.quantized().unwrap().params();
    assert_eq!(params.leak, Leak::Shift(1), "tau_m 2 is a shift");
}

#[test]
fn weights_round_to_within_half_a_unit_and_saturate_at_qmax() {
    for bits in [4, 6, 8] {
        for granularity in [Granularity::Layer, Granularity::Channel] {
            let (model, q) = quantized(Variant::Fuzzy, bits, granularity);
            let store = q.quantized().unwrap();
            let qmax = (1i32 << (bits - 1)) - 1;
            for layer in ["bev.conv1", "attn.q", "ffn.2", "head.hidden", "head.out"] {
                let w = store.i8(&format!("{layer}.weight")).unwrap();
                let scale = store.f32(&format!("{layer}.scale")).unwrap();
                assert!(w.iter().all(|&v| i32::from(v).abs() <= qmax));
                // The largest weight of the layer maps to exactly ±qmax.
                assert!(w.iter().any(|&v| i32::from(v).abs() == qmax), "{layer}");
                if granularity == Granularity::Layer {
                    assert!(scale.iter().all(|&s| s == scale[0]));
                }
                let original = &model.tensor(&format!("{layer}.weight")).unwrap().data;
                let view = &q.tensor(&format!("{layer}.weight")).unwrap().data;
                let fan_in = original.len() / scale.len();
                for (i, (a, b)) in original.iter().zip(view).enumerate() {
                    let s = scale[i / fan_in];
                    assert!((a - b).abs() <= 0.5 * s * 1.0001, "{layer} {i}: {a} vs {b}");
                }
            }
        }
    }
}

#[test]
fn thresholds_biases_and_residual_are_in_membrane_units() {
    let (model, q) = quantized(Variant::Fuzzy, 8, Granularity::Channel);
    let store = q.quantized().unwrap();
    let unit = 256.0; // 2^membrane_shift
    let scale = store.f32("ffn.2.scale").unwrap();
    let residual = store.i32("ffn.2.residual").unwrap();
    let threshold = store.i32("ffn.2.threshold").unwrap();
    let bias = store.i32("ffn.2.bias").unwrap();
    let float_bias = &model.tensor("ffn.2.bias").unwrap().data;
    for c in 0..scale.len() {
        let s = f64::from(scale[c]);
        assert_eq!(residual[c], (unit / s).round() as i32);
        assert_eq!(threshold[c], (unit / s).round() as i32, "threshold 1");
        assert_eq!(
            bias[c],
            (f64::from(float_bias[c]) * unit / s).round() as i32
        );
    }
    let neg = store.i32("attn.q.threshold_neg").unwrap();
    let qs = store.f32("attn.q.scale").unwrap();
    for (t, s) in neg.iter().zip(qs) {
        assert_eq!(*t, (-4.0 * unit / f64::from(*s)).round() as i32);
    }
    let params = store.params();
    assert_eq!(
        (
            params.score_threshold,
            params.value_threshold,
            params.if_threshold
        ),
        (512, 256, 65536)
    );
    let mf = store.i32("enc.bev.mf").unwrap();
    let float_mf = &model.tensor("enc.bev.mf").unwrap().data;
    for (a, b) in mf.iter().zip(float_mf) {
        assert_eq!(*a, (f64::from(*b) * 65536.0).round() as i32);
    }
}

#[test]
fn quantized_models_round_trip_through_files() {
    let (_s, dir) = saved_quantized();
    let loaded = Model::load(&dir).unwrap();
    let (_, q) = quantized(Variant::Fuzzy, 8, Granularity::Channel);
    assert_eq!(loaded, q);
    let manifest = read_manifest(&dir);
    assert_eq!(manifest["format_version"], 2);
    assert_eq!(manifest["quantization"]["bits"], 8);
    assert_eq!(manifest["quantization"]["leak"], json!({"shift": 1}));
    let specs = manifest["tensors"].as_array().unwrap();
    let dtype = |name: &str| {
        specs.iter().find(|s| s["name"] == name).unwrap()["dtype"]
            .as_str()
            .unwrap()
            .to_owned()
    };
    assert_eq!(dtype("bev.conv1.weight"), "I8");
    assert_eq!(dtype("bev.conv1.bias"), "I32");
    assert_eq!(dtype("bev.conv1.scale"), "F32");
    assert_eq!(dtype("embed.bev.pos"), "I32");
    assert_eq!(dtype("decoder.1.weight"), "F32");
    // The tensor file holds I8 weights: one byte each.
    let tensors = model_common::read_tensors(&dir);
    let (_, head) = tensors
        .iter()
        .find(|(n, _)| n == "head.hidden.weight")
        .unwrap();
    assert_eq!(head.dtype, StDtype::I8);
    assert_eq!(head.bytes.len(), head.shape.iter().product::<usize>());
}

#[test]
fn variants_and_bit_widths_outside_the_scheme_are_refused() {
    let model = Model::random(Variant::Gauss, &tiny(), 1).unwrap();
    let err = model.quantize(8, Granularity::Layer).unwrap_err();
    assert!(err.to_string().contains("cannot be quantized"), "{err}");
    let model = Model::random(Variant::Fuzzy, &tiny(), 1).unwrap();
    for bits in [0, 3, 9, 16] {
        let err = model.quantize(bits, Granularity::Layer).unwrap_err();
        assert!(err.to_string().contains("outside 4..=8"), "{err}");
    }
    let q = model.quantize(6, Granularity::Layer).unwrap();
    let err = q.quantize(4, Granularity::Layer).unwrap_err();
    assert!(err.to_string().contains("already quantized"), "{err}");
}

#[test]
fn bits_out_of_range_in_a_file_are_rejected() {
    let (_s, dir) = saved_quantized();
    let mut manifest = read_manifest(&dir);
    manifest["quantization"]["bits"] = json!(12);
    write_manifest(&dir, &manifest);
    let err = load_err(&dir);
    assert!(
        matches!(&err, ModelError::Inconsistent { reason, .. } if reason.contains("outside 4..=8")),
        "{err}"
    );
}

#[test]
fn a_wrong_dtype_names_the_tensor_and_the_expected_dtype() {
    let (_s, dir) = saved_quantized();
    edit_tensor(&dir, "head.out.weight", |t| {
        t.dtype = StDtype::F32;
        t.bytes = t
            .bytes
            .iter()
            .flat_map(|&b| f32::from(b as i8).to_le_bytes())
            .collect();
    });
    let err = load_err(&dir);
    assert!(
        matches!(&err, ModelError::Dtype { tensor, found, expected, .. }
            if tensor == "head.out.weight" && found == "F32" && expected == "I8"),
        "{err}"
    );
}

#[test]
fn a_missing_scale_is_named() {
    let (_s, dir) = saved_quantized();
    let mut tensors = model_common::read_tensors(&dir);
    tensors.retain(|(name, _)| name != "attn.v.scale");
    model_common::write_tensors(&dir, &tensors);
    let err = load_err(&dir);
    assert!(
        matches!(&err, ModelError::TensorNames { missing, .. } if missing == &["attn.v.scale"]),
        "{err}"
    );
}

#[test]
fn weights_beyond_the_bit_width_and_bad_thresholds_are_rejected() {
    let (_s, dir) = saved_quantized();
    let mut manifest = read_manifest(&dir);
    manifest["quantization"]["bits"] = json!(4);
    manifest["quantization"]["granularity"] = json!("channel");
    write_manifest(&dir, &manifest);
    let err = load_err(&dir);
    assert!(
        matches!(&err, ModelError::Quantized { reason, .. } if reason.contains("outside ±7 of 4 bits")),
        "{err}"
    );

    let (_s, dir) = saved_quantized();
    edit_tensor(&dir, "ffn.1.threshold", |t| {
        t.bytes[..4].copy_from_slice(&0i32.to_le_bytes())
    });
    let err = load_err(&dir);
    assert!(
        matches!(&err, ModelError::Quantized { tensor, reason, .. }
            if tensor == "ffn.1" && reason.contains("threshold 0")),
        "{err}"
    );
}

#[test]
fn a_bias_that_could_overflow_the_accumulator_is_rejected() {
    let (_s, dir) = saved_quantized();
    edit_tensor(&dir, "head.hidden.bias", |t| {
        t.bytes[..4].copy_from_slice(&(1i32 << 30).to_le_bytes())
    });
    let err = load_err(&dir);
    assert!(
        matches!(&err, ModelError::Quantized { tensor, reason, .. }
            if tensor == "head.hidden" && reason.contains("not below 2^30")),
        "{err}"
    );
}

#[test]
fn versions_and_quantization_must_agree() {
    let (_s, dir) = saved_quantized();
    let mut manifest = read_manifest(&dir);
    manifest["format_version"] = json!(1);
    write_manifest(&dir, &manifest);
    assert!(
        load_err(&dir)
            .to_string()
            .contains("needs format_version 2")
    );

    let (_s, dir) = model_common::saved(Variant::Fuzzy);
    let mut manifest = read_manifest(&dir);
    manifest["format_version"] = json!(2);
    write_manifest(&dir, &manifest);
    assert!(
        load_err(&dir)
            .to_string()
            .contains("no `quantization` object")
    );
    manifest["format_version"] = json!(3);
    write_manifest(&dir, &manifest);
    assert!(matches!(
        load_err(&dir),
        ModelError::UnsupportedVersion { .. }
    ));
}

#[test]
fn the_dequantized_model_is_the_f32_view_as_a_version_1_model() {
    let (_, q) = quantized(Variant::Fuzzy, 6, Granularity::Channel);
    let f = q.dequantized().unwrap();
    assert_eq!(f.manifest().format_version, FLOAT_FORMAT_VERSION);
    assert!(f.quantized().is_none());
    for (name, tensor) in q.tensors() {
        assert_eq!(f.tensor(name).unwrap(), tensor, "{name}");
    }
    assert_eq!(
        f.manifest().provenance["dequantized_from"]["quantization"]["bits"],
        6
    );
    let scratch = Scratch::new("dequantized");
    f.save(&scratch.path("f")).unwrap();
    assert_eq!(Model::load(&scratch.path("f")).unwrap(), f);
    let err = f.dequantized().unwrap_err();
    assert!(err.to_string().contains("not quantized"), "{err}");
}
