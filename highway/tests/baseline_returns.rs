//! Fixed-policy returns against the real HighwayEnv, default highway-v0: seeds 0..19 from
//! `tests/data/python_highway_baseline.txt` (IDLE, FASTER, random) and seeds 20..49 from
//! `tests/data/python_returns_seeds_20_49.json` (IDLE, random). At least 90 % of the per-seed returns
//! (18 of 20, 27 of 30) must agree within 1e-3; the seeds that differ are printed (see
//! `tests/data/README.md`).

mod common;

use common::{data_path, f, load_json};
use serde_json::Value;
use spikedrive_highway::{Env, FixedPolicy, HighwayConfig, run_episode};

/// The baseline stores returns rounded to 6 decimals; 1e-3 allows for that and ulp-level drift.
const RETURN_TOL: f64 = 1e-3;
/// Share of seeds that must match (18 of 20): dense traffic can amplify libm ulp differences
/// (docs/highway-v0.md §12).
const MIN_MATCHING_FRACTION: f64 = 0.9;

fn baseline_returns(policy: &str) -> Vec<f64> {
    let path = data_path("python_highway_baseline.txt");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let line = text
        .lines()
        .find(|l| l.contains("\"case\": \"reference_returns\""))
        .expect("the baseline holds a reference_returns line");
    let parsed: Value = serde_json::from_str(line).expect("valid JSON line");
    numbers(&parsed["results"][policy]["returns"])
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("an array of returns")
        .iter()
        .map(f)
        .collect()
}

/// Runs `policy` on seeds `first_seed..` and compares each return with `expected`.
fn check_returns(name: &str, policy: FixedPolicy, first_seed: u64, expected: &[f64]) {
    let mut env = Env::new(HighwayConfig::default()).expect("default config is valid");
    let mut differing = Vec::new();
    for (seed, want) in (first_seed..).zip(expected) {
        let got = run_episode(&mut env, seed, policy).total_reward;
        if (got - want).abs() > RETURN_TOL {
            differing.push((seed, got, *want));
        }
    }
    for (seed, got, want) in &differing {
        println!("{name}: seed {seed} returns {got:.6}, Python {want:.6}");
    }
    let matching = expected.len() - differing.len();
    let needed = (MIN_MATCHING_FRACTION * expected.len() as f64).ceil() as usize;
    assert!(
        matching >= needed,
        "{name}: only {matching}/{} seeds match (need {needed}): {differing:?}",
        expected.len()
    );
}

#[test]
fn idle_returns_match_python() {
    let expected = baseline_returns("idle");
    assert_eq!(expected.len(), 20);
    check_returns("idle", FixedPolicy::Idle, 0, &expected);
}

#[test]
fn faster_returns_match_python() {
    let expected = baseline_returns("faster");
    assert_eq!(expected.len(), 20);
    check_returns("faster", FixedPolicy::Faster, 0, &expected);
}

#[test]
fn random_returns_match_python() {
    let expected = baseline_returns("random");
    assert_eq!(expected.len(), 20);
    check_returns("random", FixedPolicy::Random, 0, &expected);
}

#[test]
fn returns_of_seeds_20_to_49_match_python() {
    let reference = load_json("python_returns_seeds_20_49.json");
    let first_seed = reference["first_seed"].as_u64().expect("first_seed");
    for (name, policy) in [("idle", FixedPolicy::Idle), ("random", FixedPolicy::Random)] {
        let expected = numbers(&reference[name]);
        assert_eq!(expected.len(), 30);
        check_returns(name, policy, first_seed, &expected);
    }
}
