//! Spawn conformance for seeds 0..19: positions, lanes, speeds and IDM exponents exactly as
//! `tests/data/spawn_seeds_0_19.json` records them (a numpy replica of the spawn, checked bit-exact
//! against numpy and the real env; origin in `tests/data/README.md`).

mod common;

use common::{f, load_json};
use spikedrive_highway::vehicle::Driver;
use spikedrive_highway::{Env, HighwayConfig};

#[test]
fn seeds_0_to_19_spawn_exactly() {
    let reference = load_json("spawn_seeds_0_19.json");
    let mut env = Env::new(HighwayConfig::default()).expect("default config is valid");
    for seed in 0..20u64 {
        env.reset(Some(seed));
        let expected = reference["seeds"][seed.to_string()]
            .as_array()
            .expect("seed entry");
        assert_eq!(
            env.vehicles().len(),
            expected.len(),
            "seed {seed}: vehicle count"
        );
        for (k, ((v, c), e)) in env
            .vehicles()
            .iter()
            .zip(env.controls())
            .zip(expected)
            .enumerate()
        {
            assert_eq!(
                v.position,
                [f(&e[0]), f(&e[1])],
                "seed {seed} vehicle {k} position"
            );
            assert_eq!(
                c.lane,
                e[2].as_u64().expect("lane") as usize,
                "seed {seed} vehicle {k} lane"
            );
            assert_eq!(v.speed, f(&e[3]), "seed {seed} vehicle {k} speed");
            match c.driver {
                Driver::Idm { delta, .. } => {
                    assert_eq!(delta, f(&e[4]), "seed {seed} vehicle {k} DELTA")
                }
                Driver::Mdp { .. } => assert!(
                    k == 0 && e[4].is_null(),
                    "seed {seed}: only the ego is an MDPVehicle"
                ),
            }
        }
    }
}

#[test]
fn initial_lane_id_skips_the_lane_draw() {
    let config = HighwayConfig {
        initial_lane_id: Some(1),
        ..Default::default()
    };
    let mut env = Env::new(config).expect("valid");
    env.reset(Some(0));
    assert_eq!(env.ego().position[1], 4.0);
    // Without the lane draw the 32-bit buffer is not primed by the ego, so the traffic differs.
    let mut default = Env::new(HighwayConfig::default()).expect("valid");
    default.reset(Some(0));
    assert_ne!(env.vehicles()[1].position, default.vehicles()[1].position);
}

#[test]
fn unseeded_reset_continues_the_numpy_stream() {
    // highway-env 1.12.1: reset(seed=0), then reset() without a seed.
    let reference = load_json("reset_unseeded_after_seed0.json");
    let expected = reference["vehicles"].as_array().expect("vehicles");
    let mut env = Env::new(HighwayConfig::default()).expect("default config is valid");
    env.reset(Some(0));
    env.reset(None);
    assert_eq!(env.vehicles().len(), expected.len());
    for (k, ((v, c), e)) in env
        .vehicles()
        .iter()
        .zip(env.controls())
        .zip(expected)
        .enumerate()
    {
        assert_eq!(v.position, [f(&e[0]), f(&e[1])], "vehicle {k} position");
        assert_eq!(v.speed, f(&e[2]), "vehicle {k} speed");
        if let Driver::Idm { delta, .. } = c.driver {
            assert_eq!(delta, f(&e[3]), "vehicle {k} DELTA");
        }
    }
}
