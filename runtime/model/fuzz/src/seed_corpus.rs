//! Writes the seed corpus of the `load` target: one valid tiny model per variant, packed as a fuzz
//! input, into `corpus/load/` (run from `runtime/model/fuzz`: `cargo run --bin seed_corpus`).

include!("../exercise.rs");

use spikedrive_model::{Model, Preset, Variant};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::path::Path::new("corpus/load");
    std::fs::create_dir_all(dir)?;
    let preset = Preset::by_name("tiny")?;
    for variant in Variant::ALL {
        let (manifest, tensors) = Model::random(variant, &preset, 1)?.to_bytes()?;
        // Compact JSON keeps the inputs short, so mutations land in the tensors too.
        let manifest =
            serde_json::to_vec(&serde_json::from_slice::<serde_json::Value>(&manifest)?)?;
        let packed = encode(&manifest, &tensors);
        exercise(&packed);
        std::fs::write(dir.join(variant.name()), &packed)?;
    }
    Ok(())
}
