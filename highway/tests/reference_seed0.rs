//! Conformance with the real HighwayEnv on seed 0 (`tests/data/highway_v0_seed0.json`): the spawn state
//! of all 51 vehicles and the RNG state after reset exactly; then 10 steps of the recorded actions with
//! the ego and every vehicle within 1e-6, and rewards, flags and info terms as recorded.

mod common;

use common::{f, lane_id, load_json};
use serde_json::Value;
use spikedrive_highway::vehicle::Driver;
use spikedrive_highway::{Action, Env, HighwayConfig};

/// Per-step state tolerance: numpy's transcendental functions may differ from Rust's in the last ulp.
const STATE_TOL: f64 = 1e-6;
/// Rewards match bit for bit (the states agree to ~1e-15 and the reward terms are simple arithmetic).
const REWARD_TOL: f64 = 0.0;

fn seeded_env() -> (Env, Value) {
    let reference = load_json("highway_v0_seed0.json");
    let mut env = Env::new(HighwayConfig::default()).expect("default config is valid");
    env.reset(Some(0));
    (env, reference)
}

fn close(what: &str, actual: f64, expected: f64, tol: f64) {
    assert!(
        (actual - expected).abs() <= tol,
        "{what}: {actual} vs reference {expected} (tol {tol})"
    );
}

/// Compares every vehicle of the env with a reference `all_vehicles` list.
fn check_vehicles(env: &Env, expected: &[Value], tol: f64, when: &str) {
    assert_eq!(
        env.vehicles().len(),
        expected.len(),
        "{when}: vehicle count"
    );
    for ((v, c), e) in env.vehicles().iter().zip(env.controls()).zip(expected) {
        let who = format!("{when}, vehicle {}", e["index"]);
        close(&format!("{who} x"), v.position[0], f(&e["x"]), tol);
        close(&format!("{who} y"), v.position[1], f(&e["y"]), tol);
        close(&format!("{who} heading"), v.heading, f(&e["heading"]), tol);
        close(&format!("{who} speed"), v.speed, f(&e["speed"]), tol);
        close(
            &format!("{who} target_speed"),
            c.target_speed,
            f(&e["target_speed"]),
            tol,
        );
        assert_eq!(
            v.crashed,
            e["crashed"].as_bool().expect("bool"),
            "{who} crashed"
        );
        assert_eq!(c.lane, lane_id(&e["lane_index"]), "{who} lane");
        assert_eq!(
            c.target_lane,
            lane_id(&e["target_lane_index"]),
            "{who} target lane"
        );
        if let Driver::Idm { timer, delta } = c.driver {
            close(&format!("{who} timer"), timer, f(&e["timer"]), tol);
            assert_eq!(delta, f(&e["idm"]["DELTA"]), "{who} DELTA");
        }
    }
}

#[test]
fn spawn_state_is_exact() {
    let (env, reference) = seeded_env();
    let expected = reference["initial"]["vehicles"]
        .as_array()
        .expect("vehicles");
    check_vehicles(&env, expected, 0.0, "after reset");
    let ego = &expected[0];
    assert_eq!(env.ego().position, [177.4665303125834, 12.0]);
    assert_eq!(
        env.controls()[0].driver,
        Driver::Mdp {
            speed_index: ego["speed_index"].as_u64().expect("u64") as usize
        }
    );
}

#[test]
fn rng_state_after_reset_matches_numpy() {
    let (env, reference) = seeded_env();
    let r = &reference["rng"]["env_rng_state_after_reset"];
    let parse = |k: &str| {
        r[k].as_str()
            .expect("decimal string")
            .parse::<u128>()
            .expect("u128")
    };
    let state = env.rng_state();
    assert_eq!(state.state, parse("state"));
    assert_eq!(state.inc, parse("inc"));
    let buffered =
        (r["has_uint32"].as_u64() == Some(1)).then(|| r["uinteger"].as_u64().expect("u32") as u32);
    assert_eq!(state.buffered_u32, buffered);
}

#[test]
fn ten_recorded_steps_match() {
    let (mut env, reference) = seeded_env();
    for step in reference["steps"].as_array().expect("steps") {
        let t = step["t"].as_u64().expect("t");
        let action = Action::try_from(step["action"].as_u64().expect("action") as usize)
            .expect("valid action");
        let out = env.step(action);
        let when = format!("step {t}");
        let ego = &step["ego"];
        close(
            &format!("{when} ego x"),
            env.ego().position[0],
            f(&ego["x"]),
            STATE_TOL,
        );
        close(
            &format!("{when} ego y"),
            env.ego().position[1],
            f(&ego["y"]),
            STATE_TOL,
        );
        close(
            &format!("{when} ego heading"),
            env.ego().heading,
            f(&ego["heading"]),
            STATE_TOL,
        );
        close(
            &format!("{when} ego speed"),
            env.ego().speed,
            f(&ego["speed"]),
            STATE_TOL,
        );
        check_vehicles(
            &env,
            step["all_vehicles"].as_array().expect("all_vehicles"),
            STATE_TOL,
            &when,
        );
        close(
            &format!("{when} reward"),
            out.reward,
            f(&step["reward"]),
            REWARD_TOL,
        );
        assert_eq!(
            out.terminated,
            step["terminated"].as_bool().expect("bool"),
            "{when} terminated"
        );
        assert_eq!(
            out.truncated,
            step["truncated"].as_bool().expect("bool"),
            "{when} truncated"
        );
        let info = &step["info"];
        assert_eq!(
            out.info.crashed,
            info["crashed"].as_bool().expect("bool"),
            "{when} info.crashed"
        );
        close(
            &format!("{when} info.speed"),
            out.info.speed,
            f(&info["speed"]),
            STATE_TOL,
        );
        let r = &info["rewards"];
        assert_eq!(
            out.info.rewards.collision_reward,
            f(&r["collision_reward"]),
            "{when} collision"
        );
        assert_eq!(
            out.info.rewards.right_lane_reward,
            f(&r["right_lane_reward"]),
            "{when} right lane"
        );
        assert_eq!(
            out.info.rewards.on_road_reward,
            f(&r["on_road_reward"]),
            "{when} on road"
        );
        close(
            &format!("{when} high speed"),
            out.info.rewards.high_speed_reward,
            f(&r["high_speed_reward"]),
            REWARD_TOL,
        );
    }
    // The ego crashes in step 8 (spec README); steps 9 and 10 continue the post-crash dynamics.
    assert!(env.ego().crashed);
}
