//! Helpers shared by the highway integration tests: locating and parsing the shipped reference data.
#![allow(dead_code, reason = "each test crate uses a subset of these helpers")]

use std::path::PathBuf;

use serde_json::Value;

/// Path of a file in `highway/tests/data/`.
pub(crate) fn data_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join("data")
        .join(name)
}

/// Parses a JSON file from `highway/tests/data/`.
pub(crate) fn load_json(name: &str) -> Value {
    let path = data_path(name);
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("parsing {}: {e}", path.display()))
}

/// A JSON number as f64.
pub(crate) fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// The lane id of a HighwayEnv lane index `["0", "1", id]`.
pub(crate) fn lane_id(v: &Value) -> usize {
    v[2].as_u64()
        .unwrap_or_else(|| panic!("not a lane index: {v}")) as usize
}
