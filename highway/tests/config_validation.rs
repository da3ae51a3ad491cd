//! `HighwayConfig` from JSON with HighwayEnv's key names: defaults for missing keys, unknown keys
//! rejected, and `Env::new` refusing invalid values with an error that names the key.

use spikedrive_highway::{Env, HighwayConfig};

fn parse(json: &str) -> Result<HighwayConfig, serde_json::Error> {
    serde_json::from_str(json)
}

#[test]
fn empty_object_gives_the_highway_v0_defaults() {
    assert_eq!(parse("{}").expect("empty config"), HighwayConfig::default());
}

#[test]
fn unknown_key_is_rejected() {
    let err = parse(r#"{"lanes": 3}"#).expect_err("`lanes` is not a HighwayEnv key");
    assert!(err.to_string().contains("unknown field `lanes`"), "{err}");
}

#[test]
fn highway_fast_like_overrides_parse() {
    let c = parse(r#"{"simulation_frequency": 5, "lanes_count": 3, "vehicles_count": 20, "duration": 30, "ego_spacing": 1.5}"#)
        .expect("valid overrides");
    assert_eq!(
        (c.simulation_frequency, c.lanes_count, c.vehicles_count),
        (5, 3, 20)
    );
    assert_eq!((c.duration, c.ego_spacing), (30.0, 1.5));
    let env = Env::new(c).expect("valid config");
    assert_eq!(env.substeps_per_step(), 5);
    assert_eq!(env.vehicles().len(), 21);
}

#[test]
fn env_new_names_the_bad_key() {
    let cases = [
        (r#"{"lanes_count": 0}"#, "lanes_count"),
        (r#"{"policy_frequency": 4}"#, "policy_frequency"),
        (r#"{"policy_frequency": 16}"#, "policy_frequency"),
        (r#"{"initial_lane_id": 4}"#, "initial_lane_id"),
        (r#"{"reward_speed_range": [30, 20]}"#, "reward_speed_range"),
        (r#"{"target_speeds": [20]}"#, "target_speeds"),
        (r#"{"controlled_vehicles": 2}"#, "controlled_vehicles"),
        (r#"{"duration": -1}"#, "duration"),
    ];
    for (json, key) in cases {
        let err = Env::new(parse(json).expect("parses")).expect_err(json);
        assert_eq!(err.key, key, "{json}: {err}");
        assert!(err.to_string().contains(key), "{err}");
    }
}

#[test]
fn wrong_types_are_parse_errors() {
    assert!(parse(r#"{"lanes_count": -1}"#).is_err());
    assert!(parse(r#"{"normalize_reward": "yes"}"#).is_err());
    assert!(parse(r#"{"reward_speed_range": [20]}"#).is_err());
}
