//! libFuzzer target: arbitrary bytes as a model's two files (layout in `../exercise.rs`) must load
//! or fail with a `ModelError`, never panic, and accepted models must honour the `Model` contract.

#![no_main]

include!("../exercise.rs");

libfuzzer_sys::fuzz_target!(|data: &[u8]| exercise(data));
