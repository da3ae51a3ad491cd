// The loader fuzz logic, shared by the libFuzzer target (`fuzz_targets/load.rs`) and the plain
// property test (`runtime/model/tests/model_fuzz.rs`) through `include!`, so both check the same thing.
//
// Input layout: a little-endian u32 `n`, then the manifest bytes (the first `n` bytes of the rest,
// or all of it if shorter), then the tensor-file bytes. Each input is loaded twice: as given, and
// with the manifest's checksum replaced by the tensor bytes' real SHA-256, so mutations reach the
// checks behind the checksum. Loading must never panic, and an accepted model must honour the
// `Model` contract (every spec'd tensor present with its shape and finite values) and round-trip.

use sha2::Digest as _;

/// Packs a model's two files into one fuzz input.
#[allow(dead_code)] // used by the property test and the seed writer, not by the fuzz target
pub fn encode(manifest: &[u8], tensors: &[u8]) -> Vec<u8> {
    let n = u32::try_from(manifest.len()).expect("manifest under 4 GiB");
    [&n.to_le_bytes()[..], manifest, tensors].concat()
}

/// Splits a fuzz input into (manifest, tensors).
pub fn split(data: &[u8]) -> (&[u8], &[u8]) {
    let Some((len, rest)) = data.split_first_chunk::<4>() else {
        return (data, &[]);
    };
    let n = (u32::from_le_bytes(*len) as usize).min(rest.len());
    rest.split_at(n)
}

/// Loads the input both ways and checks what is accepted.
pub fn exercise(data: &[u8]) {
    let (manifest, tensors) = split(data);
    check_accepted(spikedrive_model::Model::from_bytes(
        manifest, tensors,
    ));
    let Ok(serde_json::Value::Object(mut json)) =
        serde_json::from_slice::<serde_json::Value>(manifest)
    else {
        return;
    };
    let sha: String = sha2::Sha256::digest(tensors)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    json.insert("safetensors_sha256".into(), serde_json::Value::String(sha));
    let patched = serde_json::to_vec(&json).expect("a JSON map serialises");
    check_accepted(spikedrive_model::Model::from_bytes(
        &patched, tensors,
    ));
}

fn check_accepted(
    result: Result<spikedrive_model::Model, spikedrive_model::ModelError>,
) {
    let Ok(model) = result else { return };
    for spec in &model.manifest().tensors {
        let tensor = model
            .tensor(&spec.name)
            .expect("accepted model has every spec'd tensor");
        assert_eq!(tensor.shape, spec.shape, "{}", spec.name);
        assert_eq!(
            tensor.data.len(),
            spec.shape.iter().product::<usize>(),
            "{}",
            spec.name
        );
        assert!(tensor.data.iter().all(|v| v.is_finite()), "{}", spec.name);
    }
    assert_eq!(model.tensors().count(), model.manifest().tensors.len());
    let (manifest, tensors) = model.to_bytes().expect("accepted model serialises");
    let again =
        spikedrive_model::Model::from_bytes(&manifest, &tensors).expect("round trip");
    assert!(
        again.tensors().eq(model.tensors()),
        "tensors survive a round trip"
    );
    // The checksum may change: the input's header may order or pad differently from ours.
    let unsummed = |m: &spikedrive_model::Manifest| spikedrive_model::Manifest {
        safetensors_sha256: String::new(),
        ..m.clone()
    };
    assert_eq!(unsummed(again.manifest()), unsummed(model.manifest()));
}
