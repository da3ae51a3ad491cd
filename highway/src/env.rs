//! The highway-v0 environment (`AbstractEnv.reset`, `AbstractEnv.step`, `HighwayEnv._rewards`;
//! docs/highway-v0.md §6, §7, §9): `reset(seed)` spawns the scene with numpy's RNG stream in
//! HighwayEnv's exact draw order; `step` runs one policy period of sub-steps (meta-action on the first,
//! then IDM/MOBIL decisions, kinematics and pairwise collisions) and returns reward, flags and info.

use std::f64::consts::PI;
use std::num::NonZeroU32;

use crate::action::Action;
use crate::collision;
use crate::config::{ConfigError, HighwayConfig};
use crate::numeric::{clip, lmap};
use crate::rng::{Generator, Pcg64State};
use crate::road::Road;
use crate::traffic::{LaneMembers, Scene};
use crate::vehicle::{self, Control, Driver, LaneShift, Vehicle, VehicleKind};

/// The ego's initial speed [m/s] (`highway_env/envs/highway_env.py`, `HighwayEnv._create_vehicles`).
const EGO_INITIAL_SPEED: f64 = 25.0;
/// Spawn spacing = 12 m + 1 s · speed (`highway_env/vehicle/kinematics.py`, `Vehicle.create_random`).
const SPAWN_BASE_SPACING: f64 = 12.0;
const SPAWN_TIME_SPACING: f64 = 1.0;
/// Spawn density factor exp(SPAWN_DENSITY_RATE · lanes) (`Vehicle.create_random`).
const SPAWN_DENSITY_RATE: f64 = -5.0 / 40.0;
/// First vehicle's distance from the road start, in offsets (`Vehicle.create_random`).
const SPAWN_FIRST_OFFSETS: f64 = 3.0;
/// Spacing jitter U(0.9, 1.1) (`Vehicle.create_random`).
const SPAWN_JITTER: [f64; 2] = [0.9, 1.1];
/// Random initial speed U(0.7·limit, 0.8·limit) (`Vehicle.create_random`).
const SPAWN_SPEED_FRACTIONS: [f64; 2] = [0.7, 0.8];
/// IDM exponent range (`highway_env/vehicle/behavior.py`, `IDMVehicle.DELTA_RANGE`).
const DELTA_RANGE: [f64; 2] = [3.5, 4.5];
/// Lane-change timer period used to seed the IDM timers (`IDMVehicle.LANE_CHANGE_DELAY`).
const TIMER_PERIOD: f64 = 1.0;

/// The four reward terms of `HighwayEnv._rewards` (docs/highway-v0.md §9).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rewards {
    /// 1 when the ego has crashed.
    pub collision_reward: f64,
    /// The ego's target lane id / (lanes − 1).
    pub right_lane_reward: f64,
    /// Forward speed mapped from `reward_speed_range` to [0, 1] and clipped.
    pub high_speed_reward: f64,
    /// 1 when the ego is on the road (it multiplies the reward).
    pub on_road_reward: f64,
}

/// `info` of a step (`AbstractEnv._info`, docs/highway-v0.md §9).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Info {
    /// Ego speed [m/s] (not the forward speed).
    pub speed: f64,
    /// The ego has collided with another vehicle (`Vehicle.crashed`); it stays set until the next
    /// reset.
    pub crashed: bool,
    /// The action passed to the step.
    pub action: Action,
    /// The unweighted reward terms the step's reward is built from (`HighwayEnv._rewards`).
    pub rewards: Rewards,
}

/// What a policy step returns (gymnasium's reward, terminated, truncated, info).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// The scalar reward (`HighwayEnv._reward`): the configured weights times [`Rewards`], mapped
    /// to [0, 1] when `normalize_reward` is set, and 0 while the ego is off the road.
    pub reward: f64,
    /// The ego crashed (or left the road with `offroad_terminal`).
    pub terminated: bool,
    /// `time >= duration`.
    pub truncated: bool,
    /// Diagnostics of the step (gymnasium's `info` dict).
    pub info: Info,
}

/// A highway-v0 environment. A scene always exists: `new` spawns one from an entropy-seeded RNG, as
/// HighwayEnv's constructor does; `reset(Some(seed))` makes everything reproducible.
#[derive(Debug, Clone)]
pub struct Env {
    config: HighwayConfig,
    road: Road,
    rng: Generator,
    vehicles: Vec<Vehicle>,
    controls: Vec<Control>,
    /// Per-sub-step neighbour candidates (a reused buffer).
    members: LaneMembers,
    /// Per-sub-step collision candidates (a reused buffer).
    sweep: collision::Sweep,
    time: f64,
    dt: f64,
}

impl Env {
    /// Validates `config` and spawns a first scene from OS entropy.
    pub fn new(config: HighwayConfig) -> Result<Env, ConfigError> {
        config.validate()?;
        let n = config.vehicles_count + 1;
        let mut env = Env {
            road: Road::new(config.lanes_count),
            rng: Generator::from_seed(entropy_seed()),
            vehicles: Vec::with_capacity(n),
            controls: Vec::with_capacity(n),
            members: LaneMembers::default(),
            sweep: collision::Sweep::default(),
            time: 0.0,
            dt: 1.0 / f64::from(config.simulation_frequency),
            config,
        };
        env.reset(None);
        Ok(env)
    }

    /// Starts a new episode. `Some(seed)` reseeds like `reset(seed=seed)`; `None` continues the RNG
    /// stream, so episode k of a once-seeded run depends on every earlier reset (docs/highway-v0.md §6).
    pub fn reset(&mut self, seed: Option<u64>) {
        if let Some(seed) = seed {
            self.rng = Generator::from_seed(seed);
        }
        self.time = 0.0;
        self.vehicles.clear();
        self.controls.clear();
        self.spawn_ego();
        for _ in 0..self.config.vehicles_count {
            self.spawn_idm();
        }
    }

    /// One policy step: `substep(Some(action))`, then `substeps_per_step() − 1` × `substep(None)`, then
    /// `finish_step(action)`.
    pub fn step(&mut self, action: Action) -> StepOutcome {
        self.substep(Some(action));
        for _ in 1..self.substeps_per_step() {
            self.substep(None);
        }
        self.finish_step(action)
    }

    /// Sub-steps per policy step (`simulation_frequency / policy_frequency`).
    pub fn substeps_per_step(&self) -> usize {
        self.config.substeps_per_step()
    }

    /// One 1/simulation_frequency step: the ego's meta-action first when `Some` (frame 0 of a step),
    /// then every vehicle decides in list order, then all move and collisions are resolved.
    pub fn substep(&mut self, action: Option<Action>) {
        if let Some(action) = action {
            self.apply_meta_action(action);
        }
        self.act_all();
        self.move_all();
        self.resolve_collisions();
    }

    /// Ends a policy step: advances the clock by 1/policy_frequency and computes reward, flags, info.
    pub fn finish_step(&mut self, action: Action) -> StepOutcome {
        self.time += 1.0 / f64::from(self.config.policy_frequency);
        let rewards = self.rewards();
        let ego = self.ego();
        let off_road = rewards.on_road_reward == 0.0;
        StepOutcome {
            reward: self.reward(&rewards),
            terminated: ego.crashed || (self.config.offroad_terminal && off_road),
            truncated: self.time >= self.config.duration,
            info: Info {
                speed: ego.speed,
                crashed: ego.crashed,
                action,
                rewards,
            },
        }
    }

    /// All vehicles, ego first, in HighwayEnv's `road.vehicles` order.
    pub fn vehicles(&self) -> &[Vehicle] {
        &self.vehicles
    }

    /// The dynamics state of each vehicle (same order as [`Env::vehicles`]).
    pub fn controls(&self) -> &[Control] {
        &self.controls
    }

    /// The ego vehicle.
    pub fn ego(&self) -> &Vehicle {
        &self.vehicles[0]
    }

    /// The road the scene drives on (lane count and speed limit from the configuration).
    pub fn road(&self) -> &Road {
        &self.road
    }

    /// Simulated time since reset [s], advanced by `finish_step`.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// The configuration the environment was built with.
    pub fn config(&self) -> &HighwayConfig {
        &self.config
    }

    /// The RNG state (numpy's `env.np_random.bit_generator.state`).
    pub fn rng_state(&self) -> Pcg64State {
        self.rng.state()
    }

    fn lanes(&self) -> NonZeroU32 {
        // Validated: 1 ..= MAX_LANES lanes, so the count fits in 32 bits.
        NonZeroU32::new(self.config.lanes_count as u32).unwrap_or(NonZeroU32::MIN)
    }

    fn density_factor(&self) -> f64 {
        (SPAWN_DENSITY_RATE * self.config.lanes_count as f64).exp()
    }

    /// x of the front-most vehicle so far (`np.max` of their longitudinal coordinates).
    fn front_x(&self) -> Option<f64> {
        self.vehicles.iter().map(|v| v.position[0]).reduce(f64::max)
    }

    /// Places a new vehicle ahead of the front-most one (`Vehicle.create_random`,
    /// docs/highway-v0.md §6).
    fn spawn_x(&mut self, offset: f64) -> f64 {
        let x0 = self.front_x().unwrap_or(SPAWN_FIRST_OFFSETS * offset);
        x0 + offset * self.rng.uniform(SPAWN_JITTER[0], SPAWN_JITTER[1])
    }

    fn spawn_ego(&mut self) {
        // choice() over the single "0" and "1" graph keys draws nothing (docs/highway-v0.md §6).
        let lane = match self.config.initial_lane_id {
            Some(id) => id,
            None => self.rng.choice(self.lanes()) as usize,
        };
        let speed = EGO_INITIAL_SPEED;
        let offset = self.config.ego_spacing
            * (SPAWN_BASE_SPACING + SPAWN_TIME_SPACING * speed)
            * self.density_factor();
        let x0 = self.spawn_x(offset);
        let speeds = &self.config.target_speeds;
        let speed_index = vehicle::speed_to_index(speeds, speed);
        let target_speed = speeds[speed_index];
        self.vehicles.push(Vehicle {
            kind: VehicleKind::Ego,
            position: [x0, self.road.lane_center_y(lane)],
            heading: 0.0,
            speed,
            crashed: false,
        });
        self.controls.push(Control::new(
            lane,
            target_speed,
            Driver::Mdp { speed_index },
        ));
    }

    fn spawn_idm(&mut self) {
        let lane = self.rng.choice(self.lanes()) as usize;
        let limit = self.road.speed_limit;
        let speed = self.rng.uniform(
            SPAWN_SPEED_FRACTIONS[0] * limit,
            SPAWN_SPEED_FRACTIONS[1] * limit,
        );
        let spacing = 1.0 / self.config.vehicles_density;
        let offset =
            spacing * (SPAWN_BASE_SPACING + SPAWN_TIME_SPACING * speed) * self.density_factor();
        let x0 = self.spawn_x(offset);
        let position = [x0, self.road.lane_center_y(lane)];
        let timer = ((position[0] + position[1]) * PI).rem_euclid(TIMER_PERIOD);
        let delta = self.rng.uniform(DELTA_RANGE[0], DELTA_RANGE[1]);
        self.vehicles.push(Vehicle {
            kind: VehicleKind::Idm,
            position,
            heading: 0.0,
            speed,
            crashed: false,
        });
        self.controls
            .push(Control::new(lane, speed, Driver::Idm { timer, delta }));
    }

    /// `DiscreteMetaAction.act`: the ego's `MDPVehicle.act(meta_action)`.
    fn apply_meta_action(&mut self, action: Action) {
        let (v, c, road) = (&self.vehicles[0], &mut self.controls[0], &self.road);
        match action {
            Action::LaneLeft => vehicle::shift_target_lane(v, c, road, LaneShift::Left),
            Action::LaneRight => vehicle::shift_target_lane(v, c, road, LaneShift::Right),
            Action::Idle => vehicle::follow_targets(v, c, road),
            Action::Faster => vehicle::shift_speed(v, c, road, &self.config.target_speeds, true),
            Action::Slower => vehicle::shift_speed(v, c, road, &self.config.target_speeds, false),
        }
    }

    /// `road.act()`: each vehicle decides in list order, seeing the decisions taken before it.
    fn act_all(&mut self) {
        self.members.rebuild(&self.road, &self.vehicles);
        for i in 0..self.vehicles.len() {
            match self.controls[i].driver {
                Driver::Mdp { .. } => {
                    vehicle::follow_targets(&self.vehicles[i], &mut self.controls[i], &self.road)
                }
                Driver::Idm { timer, delta } => {
                    let scene = Scene {
                        vehicles: &self.vehicles,
                        controls: &self.controls,
                        road: &self.road,
                        members: &self.members,
                    };
                    if let Some(decided) = scene.idm_decision(i, timer, delta) {
                        self.controls[i] = decided;
                    }
                }
            }
        }
    }

    fn move_all(&mut self) {
        for (v, c) in self.vehicles.iter_mut().zip(&mut self.controls) {
            vehicle::step(v, c, &self.road, self.dt);
        }
    }

    /// Pairwise `handle_collisions(i, j)` for i < j in list order (later impacts overwrite earlier ones);
    /// the sweep only skips pairs that cannot pass the pre-check.
    fn resolve_collisions(&mut self) {
        for &(i, j) in self.sweep.candidate_pairs(&self.vehicles, self.dt) {
            let Some(contact) = collision::check(&self.vehicles[i], &self.vehicles[j], self.dt)
            else {
                continue;
            };
            if contact.will_intersect {
                let [tx, ty] = contact.translation;
                self.controls[i].impact = Some([tx / 2.0, ty / 2.0]);
                self.controls[j].impact = Some([-tx / 2.0, -ty / 2.0]);
            }
            if contact.intersecting {
                self.vehicles[i].crashed = true;
                self.vehicles[j].crashed = true;
            }
        }
    }

    fn rewards(&self) -> Rewards {
        let (ego, control) = (self.ego(), &self.controls[0]);
        let lanes = self.config.lanes_count;
        let forward_speed = ego.speed * ego.heading.cos();
        let scaled = lmap(forward_speed, self.config.reward_speed_range, [0.0, 1.0]);
        Rewards {
            collision_reward: f64::from(u8::from(ego.crashed)),
            right_lane_reward: control.target_lane as f64 / (lanes.saturating_sub(1).max(1)) as f64,
            high_speed_reward: clip(scaled, 0.0, 1.0),
            on_road_reward: f64::from(u8::from(self.road.on_lane(control.lane, ego.position, 0.0))),
        }
    }

    /// `HighwayEnv._reward`: the weighted sum (on_road has weight 0), optionally normalised to [0, 1],
    /// times the on-road indicator.
    fn reward(&self, r: &Rewards) -> f64 {
        let c = &self.config;
        let mut reward = c.collision_reward * r.collision_reward
            + c.right_lane_reward * r.right_lane_reward
            + c.high_speed_reward * r.high_speed_reward;
        if c.normalize_reward {
            reward = lmap(
                reward,
                [
                    c.collision_reward,
                    c.high_speed_reward + c.right_lane_reward,
                ],
                [0.0, 1.0],
            );
        }
        reward * r.on_road_reward
    }
}

/// A seed from the OS entropy std's hashers are keyed with, for environments never given a seed.
fn entropy_seed() -> u64 {
    use std::hash::{BuildHasher, RandomState};
    RandomState::new().hash_one(std::time::SystemTime::now())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> HighwayConfig {
        HighwayConfig {
            lanes_count: 2,
            vehicles_count: 3,
            duration: 3.0,
            ..Default::default()
        }
    }

    #[test]
    fn invalid_config_is_rejected() {
        let err = Env::new(HighwayConfig {
            lanes_count: 0,
            ..Default::default()
        })
        .expect_err("0 lanes");
        assert_eq!(err.key, "lanes_count");
    }

    #[test]
    fn no_traffic_episode_truncates_at_duration() {
        let mut env = Env::new(HighwayConfig {
            vehicles_count: 0,
            duration: 2.0,
            ..Default::default()
        })
        .expect("valid");
        env.reset(Some(1));
        assert_eq!(env.vehicles().len(), 1);
        let first = env.step(Action::Idle);
        assert!(!first.truncated && !first.terminated);
        let second = env.step(Action::Idle);
        assert!(second.truncated && !second.terminated);
        assert_eq!(env.time(), 2.0);
    }

    #[test]
    fn step_equals_substeps_plus_finish() {
        let mut a = Env::new(tiny()).expect("valid");
        a.reset(Some(7));
        let mut b = a.clone();
        let outcome_a = a.step(Action::Faster);
        b.substep(Some(Action::Faster));
        for _ in 1..b.substeps_per_step() {
            b.substep(None);
        }
        let outcome_b = b.finish_step(Action::Faster);
        assert_eq!(outcome_a, outcome_b);
        assert_eq!(a.vehicles(), b.vehicles());
    }

    #[test]
    fn reset_without_seed_continues_the_stream() {
        let mut a = Env::new(tiny()).expect("valid");
        a.reset(Some(3));
        let first: Vec<Vehicle> = a.vehicles().to_vec();
        a.reset(None);
        assert_ne!(a.vehicles(), &first[..]);
        let mut b = Env::new(tiny()).expect("valid");
        b.reset(Some(3));
        b.reset(None);
        assert_eq!(a.vehicles(), b.vehicles());
    }

    #[test]
    fn ego_spawns_behind_all_traffic() {
        let mut env = Env::new(tiny()).expect("valid");
        env.reset(Some(0));
        let ego_x = env.ego().position[0];
        assert!(env.vehicles()[1..].iter().all(|v| v.position[0] > ego_x));
        assert_eq!(env.ego().kind, VehicleKind::Ego);
    }
}
