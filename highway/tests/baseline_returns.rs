//! Fixed-policy returns against the real HighwayEnv (`tests/data/python_highway_baseline.txt`, seeds
//! 0..19, default highway-v0). At least 18 of 20 per-seed returns must agree within 1e-3; the seeds that
//! differ are printed (see `tests/data/README.md` for the explanation of known ones).

mod common;

use common::{data_path, f};
use serde_json::Value;
use spikedrive_highway::{Env, FixedPolicy, HighwayConfig, run_episode};

/// Returns are stored rounded to 6 decimals; 1e-3 allows for that and ulp-level drift.
const RETURN_TOL: f64 = 1e-3;
const MIN_MATCHING_SEEDS: usize = 18;

fn reference_returns(policy: &str) -> Vec<f64> {
    let path = data_path("python_highway_baseline.txt");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let line = text
        .lines()
        .find(|l| l.contains("\"case\": \"reference_returns\""))
        .expect("the baseline holds a reference_returns line");
    let parsed: Value = serde_json::from_str(line).expect("valid JSON line");
    parsed["results"][policy]["returns"]
        .as_array()
        .expect("returns")
        .iter()
        .map(f)
        .collect()
}

fn check_policy(name: &str, policy: FixedPolicy) {
    let expected = reference_returns(name);
    assert_eq!(expected.len(), 20);
    let mut env = Env::new(HighwayConfig::default()).expect("default config is valid");
    let mut differing = Vec::new();
    for (seed, want) in expected.iter().enumerate() {
        let got = run_episode(&mut env, seed as u64, policy).total_reward;
        if (got - want).abs() > RETURN_TOL {
            differing.push((seed, got, *want));
        }
    }
    for (seed, got, want) in &differing {
        println!("{name}: seed {seed} returns {got:.6}, Python {want:.6}");
    }
    let matching = expected.len() - differing.len();
    assert!(
        matching >= MIN_MATCHING_SEEDS,
        "{name}: only {matching}/20 seeds match: {differing:?}"
    );
}

#[test]
fn idle_returns_match_python() {
    check_policy("idle", FixedPolicy::Idle);
}

#[test]
fn faster_returns_match_python() {
    check_policy("faster", FixedPolicy::Faster);
}

#[test]
fn random_returns_match_python() {
    check_policy("random", FixedPolicy::Random);
}
