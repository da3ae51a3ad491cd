//! The simulator side of the publisher: the native highway-v0 env and a model's sensors, advanced on
//! the frame clock. Frame k of an episode is taken at sim time k / rate: before it is rendered, every
//! sub-step whose end time has come runs; at each policy boundary (every 1 / policy_frequency s of sim
//! time) the newest decision is applied as the next step's meta-action. The sensors render straight into
//! the caller's frame (a loaned shared-memory sample), never into an intermediate buffer.

use anyhow::bail;
use spikedrive_highway::{Action, Env, HighwayConfig};
use spikedrive_ipc::frame::{SensorFrame, SensorGeometry};
use spikedrive_scene::SensorRig;

/// What happened while advancing to a frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Advance {
    /// Reward of every policy step that ended (summed when several did).
    pub reward: Option<f64>,
    /// The episode ended (crash or time limit) and a new one was reset; its return.
    pub episode_return: Option<f64>,
    /// Policy boundaries at which the action came from a decision for an older frame than the newest
    /// one published, or from no decision of this episode at all.
    pub late_boundaries: u32,
    /// Policy boundaries passed.
    pub boundaries: u32,
}

/// The newest decision the publisher holds, as the simulator needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Latest {
    /// The meta-action the decision chose.
    pub action: Action,
    /// True when it answers the newest frame of this episode that was published.
    pub current: bool,
}

/// The env, its sensors and the sim-time bookkeeping of one drive.
pub struct Simulation {
    env: Env,
    sensors: SensorRig,
    geometry: SensorGeometry,
    seed: u64,
    episode: u32,
    rate: f64,
    /// Sub-steps run since the episode's reset.
    substeps: u64,
    /// Frame index within the episode of the next frame.
    episode_frame: u64,
    action: Action,
    episode_return: f64,
}

impl Simulation {
    /// A simulation of `config` rendering frames of a model's sensor geometry at `rate` Hz, episode e
    /// seeded with `seed + e`. `config` comes from [`spikedrive_scene::highway_config`].
    pub fn new(
        config: HighwayConfig,
        sensors: &spikedrive_model::SensorGeometry,
        rate: f64,
        seed: u64,
    ) -> anyhow::Result<Simulation> {
        if !(rate.is_finite() && rate > 0.0) {
            bail!("frame rate {rate} Hz must be positive");
        }
        let geometry = SensorGeometry::of_model(sensors)?;
        let sensors = SensorRig::new(sensors)?;
        let mut env = Env::new(config)?;
        env.reset(Some(seed));
        Ok(Simulation {
            env,
            sensors,
            geometry,
            seed,
            episode: 0,
            rate,
            substeps: 0,
            episode_frame: 0,
            action: Action::Idle,
            episode_return: 0.0,
        })
    }

    /// Current episode index (0-based).
    pub fn episode(&self) -> u32 {
        self.episode
    }

    /// Ego speed [m/s].
    pub fn speed(&self) -> f64 {
        self.env.ego().speed
    }

    /// The action the current policy step is driving with.
    pub fn action(&self) -> Action {
        self.action
    }

    /// Whether the next sub-step starts a policy step (so it needs a decision).
    fn at_boundary(&self) -> bool {
        self.substeps
            .is_multiple_of(self.env.substeps_per_step() as u64)
    }

    /// Runs every sub-step due before the episode's next frame; `latest` gives the newest decision at a
    /// policy boundary. Ends and resets the episode on a crash or the time limit (the next frame is then
    /// the new episode's first).
    pub fn advance(&mut self, mut latest: impl FnMut() -> Option<Latest>) -> Advance {
        let mut out = Advance::default();
        let sim_hz = f64::from(self.env.config().simulation_frequency);
        let due = self.episode_frame as f64 / self.rate;
        // A sub-step is due when its end time is not after the frame time (1e-9 s absorbs rounding).
        while (self.substeps + 1) as f64 / sim_hz <= due + 1e-9 {
            if self.at_boundary() {
                out.boundaries += 1;
                let chosen = latest();
                if !chosen.is_some_and(|l| l.current) {
                    out.late_boundaries += 1;
                }
                self.action = chosen.map_or(Action::Idle, |l| l.action);
                self.env.substep(Some(self.action));
            } else {
                self.env.substep(None);
            }
            self.substeps += 1;
            if self.at_boundary() {
                let outcome = self.env.finish_step(self.action);
                *out.reward.get_or_insert(0.0) += outcome.reward;
                self.episode_return += outcome.reward;
                if outcome.terminated || outcome.truncated {
                    out.episode_return = Some(self.episode_return);
                    self.start_episode();
                    return out;
                }
            }
        }
        self.episode_frame += 1;
        out
    }

    fn start_episode(&mut self) {
        self.episode += 1;
        self.env
            .reset(Some(self.seed.wrapping_add(u64::from(self.episode))));
        self.substeps = 0;
        self.episode_frame = 1;
        self.episode_return = 0.0;
        self.action = Action::Idle;
    }

    /// Renders the current scene into `frame` (already zeroed or previously used): header geometry,
    /// episode and sub-step, kinematics, BEV, LiDAR and pseudo-image, each straight into its array.
    pub fn render(&self, frame: &mut SensorFrame) -> anyhow::Result<()> {
        frame.start(self.geometry);
        frame.header.episode = self.episode;
        frame.header.sim_substep = self.substeps;
        let ego = self.env.ego();
        let [vx, vy] = ego.velocity();
        let k = &mut frame.kinematics;
        [k.x, k.y, k.vx, k.vy, k.heading, k.speed] = [
            ego.position[0],
            ego.position[1],
            vx,
            vy,
            ego.heading,
            ego.speed,
        ]
        .map(|v| v as f32);
        let g = self.geometry;
        self.sensors.render(
            &self.env,
            &mut frame.bev[..g.bev_len()],
            frame.lidar[..g.lidar_len()].as_flattened_mut(),
            &mut frame.pseudo[..g.pseudo_len()],
        )?;
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The `tiny` preset's sensors: a small geometry for unit tests (also the publisher's).
    pub(crate) fn sensors() -> spikedrive_model::SensorGeometry {
        spikedrive_model::Preset::by_name("tiny").unwrap().sensors
    }

    /// The frame geometry of [`sensors`].
    pub(crate) fn geometry() -> SensorGeometry {
        SensorGeometry::of_model(&sensors()).unwrap()
    }

    /// highway-v0 deciding at 1 Hz with `vehicles` other vehicles.
    fn config(vehicles: usize) -> HighwayConfig {
        HighwayConfig {
            vehicles_count: vehicles,
            ..spikedrive_scene::highway_config(1.0).unwrap()
        }
    }

    fn idle() -> Option<Latest> {
        Some(Latest {
            action: Action::Idle,
            current: true,
        })
    }

    #[test]
    fn first_frame_runs_no_substep_and_later_frames_follow_sim_time() {
        let config = config(3);
        let mut sim = Simulation::new(config, &sensors(), 10.0, 0).unwrap();
        let a = sim.advance(idle);
        assert_eq!((sim.substeps, a.boundaries), (0, 0));
        // Frame 1 at 0.1 s: sub-step 0 (ends at 1/15 s) only; it starts the first policy step.
        let a = sim.advance(idle);
        assert_eq!((sim.substeps, a.boundaries, a.late_boundaries), (1, 1, 0));
        // Frames 2..=10 reach 1.0 s = 15 sub-steps: the first step ends with a reward.
        let mut reward = None;
        for _ in 2..=10 {
            reward = reward.or(sim.advance(idle).reward);
        }
        assert_eq!(sim.substeps, 15);
        assert!(reward.is_some_and(|r| (0.0..=1.0).contains(&r)));
    }

    #[test]
    fn missing_or_stale_decisions_count_as_late_and_drive_idle() {
        let config = config(3);
        let mut sim = Simulation::new(config, &sensors(), 10.0, 0).unwrap();
        sim.advance(|| None);
        let a = sim.advance(|| None);
        assert_eq!((a.late_boundaries, sim.action()), (1, Action::Idle));
        let stale = || {
            Some(Latest {
                action: Action::Faster,
                current: false,
            })
        };
        for _ in 0..9 {
            sim.advance(stale);
        }
        let a = sim.advance(stale);
        assert_eq!(
            (a.boundaries, a.late_boundaries, sim.action()),
            (1, 1, Action::Faster)
        );
    }

    #[test]
    fn episode_ends_at_the_time_limit_and_resets() {
        let mut config = config(0);
        config.duration = 2.0;
        let mut sim = Simulation::new(config, &sensors(), 10.0, 0).unwrap();
        let mut ended = None;
        for _ in 0..=20 {
            ended = ended.or(sim.advance(idle).episode_return);
        }
        assert!(
            ended.is_some_and(|r| r > 0.0),
            "an empty road never crashes: {ended:?}"
        );
        assert_eq!(sim.episode(), 1);
    }

    #[test]
    fn render_fills_the_geometry_prefix() {
        let config = config(5);
        let sim = Simulation::new(config, &sensors(), 10.0, 0).unwrap();
        let mut frame = SensorFrame::boxed_zeroed();
        sim.render(&mut frame).unwrap();
        let g = geometry();
        spikedrive_ipc::frame::validate_frame(&frame, &g).unwrap();
        assert!(
            frame.bev().iter().any(|&p| p != 0),
            "the BEV shows the road"
        );
        assert!(frame.bev[g.bev_len()..].iter().all(|&p| p == 0));
        assert_eq!(
            frame.kinematics.speed, 25.0,
            "ego initial speed (`highway_env/envs/highway_env.py`, `HighwayEnv._create_vehicles`: 25 m/s)"
        );
    }
}
