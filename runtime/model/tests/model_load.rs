//! Loader robustness: every way a model folder can be damaged gives its own typed error naming the
//! file, tensor and problem; a valid model round-trips bit for bit.

mod model_common;

use std::fs;

use model_common::{
    RawTensor, Scratch, edit_tensor, read_manifest, read_tensors, saved, tiny, write_manifest,
    write_tensors,
};
use safetensors::Dtype;
use serde_json::json;
use spikedrive_model::{MANIFEST_FILE, Model, ModelError, TENSORS_FILE, Variant};

fn load_err(dir: &std::path::Path) -> ModelError {
    Model::load(dir).expect_err("damaged model must not load")
}

#[test]
fn missing_folder_names_the_manifest() {
    let scratch = Scratch::new("missing");
    let err = load_err(&scratch.path("nothing-here"));
    assert!(
        matches!(&err, ModelError::Read { path, .. } if path.ends_with(MANIFEST_FILE)),
        "{err}"
    );
}

#[test]
fn missing_tensor_file_names_it() {
    let (_s, dir) = saved(Variant::Fuzzy);
    fs::remove_file(dir.join(TENSORS_FILE)).unwrap();
    let err = load_err(&dir);
    assert!(
        matches!(&err, ModelError::Read { path, .. } if path.ends_with(TENSORS_FILE)),
        "{err}"
    );
    assert!(err.to_string().contains(TENSORS_FILE));
}

#[test]
fn empty_tensor_file_is_reported_as_truncated() {
    let (_s, dir) = saved(Variant::Fuzzy);
    fs::write(dir.join(TENSORS_FILE), b"").unwrap();
    let err = load_err(&dir);
    assert!(
        matches!(&err, ModelError::Safetensors { reason, .. } if reason.contains("truncated")),
        "{err}"
    );
}

#[test]
fn truncated_tensor_file_is_reported_as_truncated() {
    let (_s, dir) = saved(Variant::Fuzzy);
    let bytes = fs::read(dir.join(TENSORS_FILE)).unwrap();
    for cut in [1, 4, bytes.len() / 2, bytes.len() - 9] {
        fs::write(dir.join(TENSORS_FILE), &bytes[..bytes.len() - cut]).unwrap();
        let err = load_err(&dir);
        assert!(
            matches!(&err, ModelError::Safetensors { reason, .. } if reason.contains("truncated")),
            "cut {cut}: {err}"
        );
    }
}

#[test]
fn truncated_manifest_is_a_syntax_error() {
    let (_s, dir) = saved(Variant::Rate);
    let bytes = fs::read(dir.join(MANIFEST_FILE)).unwrap();
    fs::write(dir.join(MANIFEST_FILE), &bytes[..bytes.len() / 2]).unwrap();
    let err = load_err(&dir);
    assert!(matches!(err, ModelError::ManifestSyntax { .. }), "{err}");
    assert!(err.to_string().contains(MANIFEST_FILE));
}

#[test]
fn flipped_data_byte_fails_the_checksum() {
    let (_s, dir) = saved(Variant::Fuzzy);
    let mut bytes = fs::read(dir.join(TENSORS_FILE)).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x40;
    fs::write(dir.join(TENSORS_FILE), &bytes).unwrap();
    let err = load_err(&dir);
    assert!(matches!(err, ModelError::Checksum { .. }), "{err}");
    assert!(err.to_string().contains("corrupted"));
}

#[test]
fn flipped_header_byte_is_an_error_not_a_panic() {
    let (_s, dir) = saved(Variant::Gauss);
    let original = fs::read(dir.join(TENSORS_FILE)).unwrap();
    let header_end = 8 + u64::from_le_bytes(original[..8].try_into().unwrap()) as usize;
    for at in (0..header_end).step_by(7) {
        let mut bytes = original.clone();
        bytes[at] ^= 0x20;
        fs::write(dir.join(TENSORS_FILE), &bytes).unwrap();
        let err = load_err(&dir);
        assert!(
            matches!(
                err,
                ModelError::Safetensors { .. } | ModelError::Checksum { .. }
            ),
            "byte {at}: {err}"
        );
    }
}

#[test]
fn wrong_shape_names_tensor_and_both_shapes() {
    let (_s, dir) = saved(Variant::Fuzzy);
    edit_tensor(&dir, "attn.q.weight", |t| {
        t.shape = vec![4, 16];
    });
    let err = load_err(&dir);
    match &err {
        ModelError::Shape {
            tensor,
            expected,
            found,
            ..
        } => {
            assert_eq!(tensor, "attn.q.weight");
            assert_eq!(expected, &[8, 8]);
            assert_eq!(found, &[4, 16]);
        }
        other => panic!("expected a shape error, got {other}"),
    }
    assert!(err.to_string().contains("attn.q.weight"));
}

#[test]
fn wrong_dtype_names_tensor_and_dtype() {
    let (_s, dir) = saved(Variant::Rate);
    edit_tensor(&dir, "head.out.bias", |t| {
        let values = t.values();
        t.dtype = Dtype::F64;
        t.bytes = values
            .iter()
            .flat_map(|v| f64::from(*v).to_le_bytes())
            .collect();
    });
    let err = load_err(&dir);
    assert!(
        matches!(&err, ModelError::Dtype { tensor, found, .. } if tensor == "head.out.bias" && found == "F64"),
        "{err}"
    );
}

#[test]
fn nan_weight_names_tensor_and_index() {
    let (_s, dir) = saved(Variant::Fuzzy);
    edit_tensor(&dir, "ffn.2.weight", |t| {
        let mut values = t.values();
        values[7] = f32::NAN;
        *t = RawTensor::f32(t.shape.clone(), &values);
    });
    let err = load_err(&dir);
    assert!(
        matches!(&err, ModelError::NonFinite { tensor, index: 7, .. } if tensor == "ffn.2.weight"),
        "{err}"
    );
}

#[test]
fn infinite_bias_is_rejected_too() {
    let (_s, dir) = saved(Variant::AnalogIn);
    edit_tensor(&dir, "bev.conv1.bias", |t| {
        *t = RawTensor::f32(t.shape.clone(), &[f32::INFINITY; 4])
    });
    let err = load_err(&dir);
    assert!(
        matches!(&err, ModelError::NonFinite { index: 0, .. }),
        "{err}"
    );
}

#[test]
fn missing_and_unexpected_tensors_are_both_listed() {
    let (_s, dir) = saved(Variant::Fuzzy);
    let mut tensors = read_tensors(&dir);
    tensors.retain(|(name, _)| name != "decoder.2.bias");
    tensors.push(("norm.q.weight".into(), RawTensor::f32(vec![8], &[1.0; 8])));
    write_tensors(&dir, &tensors);
    match load_err(&dir) {
        ModelError::TensorNames {
            missing,
            unexpected,
            ..
        } => {
            assert_eq!(missing, ["decoder.2.bias"]);
            assert_eq!(unexpected, ["norm.q.weight"]);
        }
        other => panic!("expected a names error, got {other}"),
    }
}

#[test]
fn unknown_format_version_is_reported_as_such() {
    let (_s, dir) = saved(Variant::Fuzzy);
    let mut manifest = read_manifest(&dir);
    manifest["format_version"] = json!(3);
    // A future version may also change fields: the version must be reported, not the fields.
    manifest["a_field_from_the_future"] = json!(true);
    write_manifest(&dir, &manifest);
    let err = load_err(&dir);
    assert!(
        matches!(&err, ModelError::UnsupportedVersion { found, supported: 2, .. } if found == "3"),
        "{err}"
    );
}

#[test]
fn missing_format_version_is_reported() {
    let (_s, dir) = saved(Variant::Fuzzy);
    let mut manifest = read_manifest(&dir);
    manifest.as_object_mut().unwrap().remove("format_version");
    write_manifest(&dir, &manifest);
    assert!(
        matches!(load_err(&dir), ModelError::UnsupportedVersion { found, .. } if found == "none")
    );
}

#[test]
fn unknown_manifest_field_is_rejected() {
    let (_s, dir) = saved(Variant::Fuzzy);
    let mut manifest = read_manifest(&dir);
    manifest["neuron"]["tau"] = json!(2.0);
    write_manifest(&dir, &manifest);
    let err = load_err(&dir);
    assert!(matches!(err, ModelError::ManifestSyntax { .. }), "{err}");
    assert!(err.to_string().contains("tau"), "{err}");
}

#[test]
fn edited_layer_graph_names_the_field() {
    let (_s, dir) = saved(Variant::Fuzzy);
    let mut manifest = read_manifest(&dir);
    manifest["geometry"]["bev"]["convs"][1]["output"] = json!([6, 4]);
    write_manifest(&dir, &manifest);
    let err = load_err(&dir);
    assert!(matches!(err, ModelError::Inconsistent { .. }), "{err}");
    assert!(
        err.to_string().contains("geometry.bev.convs[1].output"),
        "{err}"
    );
}

#[test]
fn manifest_tensor_list_must_match_the_variant() {
    let (_s, dir) = saved(Variant::Rate);
    let mut manifest = read_manifest(&dir);
    manifest["tensors"].as_array_mut().unwrap().pop();
    write_manifest(&dir, &manifest);
    let err = load_err(&dir);
    assert!(matches!(err, ModelError::Inconsistent { .. }), "{err}");
    assert!(err.to_string().contains("tensors"), "{err}");
}

#[test]
fn variant_changed_in_manifest_is_inconsistent() {
    let (_s, dir) = saved(Variant::Fuzzy);
    let mut manifest = read_manifest(&dir);
    manifest["variant"] = json!("gauss");
    write_manifest(&dir, &manifest);
    assert!(matches!(load_err(&dir), ModelError::Inconsistent { .. }));
}

#[test]
fn ann_must_not_carry_neuron_parameters() {
    let (_s, dir) = saved(Variant::Ann);
    let mut manifest = read_manifest(&dir);
    manifest["neuron"] = read_manifest(&saved(Variant::Rate).1)["neuron"].clone();
    write_manifest(&dir, &manifest);
    let err = load_err(&dir);
    assert!(err.to_string().contains("must not have `neuron`"), "{err}");
}

#[test]
fn invalid_sizes_in_manifest_give_the_preset_reason() {
    let (_s, dir) = saved(Variant::Rate);
    let mut manifest = read_manifest(&dir);
    manifest["network"]["heads"] = json!(3);
    write_manifest(&dir, &manifest);
    let err = load_err(&dir);
    assert!(
        err.to_string().contains("not divisible by network.heads 3"),
        "{err}"
    );
}

#[test]
fn malformed_checksum_is_inconsistent() {
    let (_s, dir) = saved(Variant::Rate);
    let mut manifest = read_manifest(&dir);
    manifest["safetensors_sha256"] = json!("ABC");
    write_manifest(&dir, &manifest);
    assert!(
        matches!(load_err(&dir), ModelError::Inconsistent { reason, .. } if reason.contains("sha256"))
    );
}

#[test]
fn disordered_triangle_names_channel_and_function() {
    let (_s, dir) = saved(Variant::Fuzzy);
    edit_tensor(&dir, "enc.lidar.mf", |t| {
        let mut values = t.values();
        values.swap(3, 5); // function 1: (a, b, c) -> (c, b, a)
        *t = RawTensor::f32(t.shape.clone(), &values);
    });
    let err = load_err(&dir);
    assert!(
        matches!(&err, ModelError::Membership { tensor, reason, .. }
            if tensor == "enc.lidar.mf" && reason.contains("channel 0 function 1")),
        "{err}"
    );
}

#[test]
fn gaussian_needs_positive_sigma() {
    let (_s, dir) = saved(Variant::Gauss);
    edit_tensor(&dir, "enc.bev.mf", |t| {
        let mut values = t.values();
        values[1] = 0.0;
        *t = RawTensor::f32(t.shape.clone(), &values);
    });
    assert!(
        matches!(load_err(&dir), ModelError::Membership { reason, .. } if reason.contains("sigma > 0"))
    );
}

#[test]
fn every_variant_round_trips_exactly() {
    let scratch = Scratch::new("roundtrip");
    for variant in Variant::ALL {
        let model = Model::random(variant, &tiny(), 3).unwrap();
        let dir = scratch.path(variant.name());
        model.save(&dir).unwrap();
        let loaded = Model::load(&dir).unwrap();
        assert_eq!(loaded, model, "{variant}");
        let (manifest, tensors) = model.to_bytes().unwrap();
        assert_eq!(Model::from_bytes(&manifest, &tensors).unwrap(), model);
    }
}

#[test]
fn save_replaces_a_model_but_not_other_folders() {
    let scratch = Scratch::new("replace");
    let dir = scratch.path("m");
    Model::random(Variant::Rate, &tiny(), 1)
        .unwrap()
        .save(&dir)
        .unwrap();
    let second = Model::random(Variant::Fuzzy, &tiny(), 2).unwrap();
    second.save(&dir).unwrap();
    assert_eq!(Model::load(&dir).unwrap(), second);
    // Nothing is left beside the model: no staging or old folders.
    let names: Vec<_> = fs::read_dir(&scratch.0)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, ["m"]);

    fs::write(dir.join("notes.txt"), "keep me").unwrap();
    let err = second.save(&dir).unwrap_err();
    assert!(matches!(err, ModelError::Replace { .. }), "{err}");
    assert!(dir.join("notes.txt").exists());
}

#[test]
fn asking_for_an_absent_tensor_is_an_error() {
    let model = Model::random(Variant::Rate, &tiny(), 1).unwrap();
    assert!(
        matches!(model.tensor("decoder.1.weight"), Err(ModelError::UnknownTensor(name)) if name == "decoder.1.weight")
    );
}
