//! The loader fuzz target (`runtime/model/fuzz/`) as a plain property test, for machines without nightly
//! and libFuzzer: valid tiny models of every variant, damaged by random truncation, byte flips,
//! splices and overwrites, must load or fail with an error, never panic; accepted ones must honour
//! the `Model` contract (see `runtime/model/fuzz/exercise.rs`, included below).

include!("../fuzz/exercise.rs");

use proptest::prelude::*;
use spikedrive_model::{Model, Preset, Variant};

/// A valid tiny model of `variant`, packed as one fuzz input.
fn seed(variant: Variant) -> Vec<u8> {
    let model = Model::random(variant, &Preset::by_name("tiny").unwrap(), 1).unwrap();
    let (manifest, tensors) = model.to_bytes().unwrap();
    encode(&manifest, &tensors)
}

/// One way of damaging an input.
#[derive(Clone, Debug)]
enum Damage {
    Truncate(usize),
    Flip { at: usize, bit: u8 },
    Overwrite { at: usize, bytes: Vec<u8> },
    Remove { at: usize, len: usize },
    Insert { at: usize, bytes: Vec<u8> },
}

fn damage() -> impl Strategy<Value = Damage> {
    prop_oneof![
        any::<usize>().prop_map(Damage::Truncate),
        (any::<usize>(), 0u8..8).prop_map(|(at, bit)| Damage::Flip { at, bit }),
        (
            any::<usize>(),
            proptest::collection::vec(any::<u8>(), 1..16)
        )
            .prop_map(|(at, bytes)| Damage::Overwrite { at, bytes }),
        (any::<usize>(), 1usize..64).prop_map(|(at, len)| Damage::Remove { at, len }),
        (
            any::<usize>(),
            proptest::collection::vec(any::<u8>(), 1..16)
        )
            .prop_map(|(at, bytes)| Damage::Insert { at, bytes }),
    ]
}

fn apply(mut data: Vec<u8>, damage: &Damage) -> Vec<u8> {
    let len = data.len();
    if len == 0 {
        // An earlier truncation left nothing to flip, overwrite or remove; only an insertion
        // changes an empty file.
        if let Damage::Insert { bytes, .. } = damage {
            data.extend_from_slice(bytes);
        }
        return data;
    }
    match damage {
        Damage::Truncate(n) => data.truncate(n % (len + 1)),
        Damage::Flip { at, bit } => data[at % len] ^= 1 << bit,
        Damage::Overwrite { at, bytes } => {
            let at = at % len;
            let end = (at + bytes.len()).min(len);
            data[at..end].copy_from_slice(&bytes[..end - at]);
        }
        Damage::Remove { at, len: n } => {
            let at = at % len;
            data.drain(at..(at + n).min(len));
        }
        Damage::Insert { at, bytes } => {
            let at = at % (len + 1);
            data.splice(at..at, bytes.iter().copied());
        }
    }
    data
}

#[test]
fn undamaged_seeds_load() {
    for variant in Variant::ALL {
        let data = seed(variant);
        let (manifest, tensors) = split(&data);
        Model::from_bytes(manifest, tensors).unwrap();
        exercise(&data);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn damaged_models_never_panic(variant in 0..Variant::ALL.len(), hits in proptest::collection::vec(damage(), 1..4)) {
        let data = hits.iter().fold(seed(Variant::ALL[variant]), apply);
        exercise(&data);
    }

    #[test]
    fn arbitrary_bytes_never_panic(data in proptest::collection::vec(any::<u8>(), 0..512)) {
        exercise(&data);
    }
}
