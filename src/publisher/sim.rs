//! The simulator side of the publisher: the native highway-v0 env and the four sensors, advanced on the
//! frame clock. Frame k of an episode is taken at sim time k / rate: before it is rendered, every
//! sub-step whose end time has come runs; at each policy boundary (every 1 / policy_frequency s of sim
//! time) the newest decision is applied as the next step's meta-action. The sensors render straight into
//! the caller's frame (a loaned shared-memory sample), never into an intermediate buffer.

use anyhow::{Context, bail};
use spikedrive_highway::sensors::{
    GrayscaleConfig, GrayscaleSensor, LidarConfig, LidarSensor, PseudoImageConfig,
    PseudoImageSensor,
};
use spikedrive_highway::{Action, Env, HighwayConfig};
use spikedrive_runtime::ipc::frame::{SensorFrame, SensorGeometry};

/// highway-v0's simulation frequency [Hz] (spec §1), used whenever the policy frequency divides it.
const HIGHWAY_SIMULATION_FREQUENCY: u32 = 15;
/// Ego position in the BEV as a fraction of (W, H): centred (spec §9.1, GrayscaleObservation config).
const BEV_CENTERING: [f64; 2] = [0.5, 0.5];

/// The env configuration for driving a model that decides at `policy_frequency` Hz: highway-v0's
/// defaults, with the simulation frequency kept at 15 Hz when the policy frequency divides it and
/// otherwise raised to the smallest multiple of the policy frequency above 15 Hz (a 10 Hz policy gets a
/// 20 Hz simulation), because a policy step must be a whole number of sub-steps.
pub fn highway_config(
    policy_frequency: f64,
    vehicles: Option<usize>,
) -> anyhow::Result<HighwayConfig> {
    if !(policy_frequency >= 1.0 && policy_frequency.fract() == 0.0 && policy_frequency <= 1000.0) {
        bail!("policy frequency {policy_frequency} Hz is not a whole number of Hz in 1..=1000");
    }
    let pf = policy_frequency as u32;
    let simulation_frequency = HIGHWAY_SIMULATION_FREQUENCY.div_ceil(pf) * pf;
    let mut config = HighwayConfig {
        simulation_frequency,
        policy_frequency: pf,
        ..HighwayConfig::default()
    };
    if let Some(n) = vehicles {
        config.vehicles_count = n;
    }
    config
        .validate()
        .context("invalid highway-v0 configuration")?;
    Ok(config)
}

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
    pub action: Action,
    /// True when it answers the newest frame of this episode that was published.
    pub current: bool,
}

/// The env, its sensors and the sim-time bookkeeping of one drive.
pub struct Simulation {
    env: Env,
    grayscale: GrayscaleSensor,
    lidar: LidarSensor,
    pseudo: PseudoImageSensor,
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
    /// A simulation rendering frames of `geometry` at `rate` Hz, episode e seeded with `seed + e`.
    pub fn new(
        config: HighwayConfig,
        geometry: SensorGeometry,
        rate: f64,
        seed: u64,
    ) -> anyhow::Result<Simulation> {
        if !(rate.is_finite() && rate > 0.0) {
            bail!("frame rate {rate} Hz must be positive");
        }
        let grayscale = GrayscaleSensor::new(GrayscaleConfig {
            observation_shape: [geometry.bev_width as usize, geometry.bev_height as usize],
            scaling: f64::from(geometry.bev_scaling),
            centering_position: BEV_CENTERING,
            stack_size: 1,
        })?;
        let lidar_config = LidarConfig {
            cells: geometry.lidar_cells as usize,
            maximum_range: f64::from(geometry.lidar_range),
            normalize: true,
        };
        let lidar = LidarSensor::new(lidar_config.clone())?;
        let pseudo = PseudoImageSensor::new(
            PseudoImageConfig {
                size: [
                    geometry.pseudo_width as usize,
                    geometry.pseudo_height as usize,
                ],
                cell_size: f64::from(geometry.pseudo_cell),
            },
            lidar_config,
        )?;
        let mut env = Env::new(config)?;
        env.reset(Some(seed));
        Ok(Simulation {
            env,
            grayscale,
            lidar,
            pseudo,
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
        let vehicles = self.env.vehicles();
        self.grayscale
            .render(self.env.road(), vehicles, &mut frame.bev[..g.bev_len()])?;
        let lidar = frame.lidar[..g.lidar_len()].as_flattened_mut();
        self.lidar.observe(vehicles, lidar)?;
        self.pseudo
            .render(lidar, ego, &mut frame.pseudo[..g.pseudo_len()])?;
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A small geometry for unit tests (also the publisher's).
    pub(crate) fn geometry() -> SensorGeometry {
        SensorGeometry {
            bev_width: 24,
            bev_height: 21,
            pseudo_width: 27,
            pseudo_height: 25,
            lidar_cells: 16,
            bev_scaling: 1.0,
            pseudo_cell: 4.0,
            lidar_range: 60.0,
        }
    }

    fn idle() -> Option<Latest> {
        Some(Latest {
            action: Action::Idle,
            current: true,
        })
    }

    #[test]
    fn fractional_or_zero_policy_frequency_is_rejected() {
        assert!(highway_config(0.0, None).is_err());
        assert!(highway_config(2.5, None).is_err());
        assert!(highway_config(f64::NAN, None).is_err());
    }

    #[test]
    fn simulation_frequency_is_a_multiple_of_the_policy_frequency() {
        let freq = |pf| {
            let c = highway_config(pf, None).unwrap();
            (c.simulation_frequency, c.policy_frequency)
        };
        assert_eq!(freq(1.0), (15, 1));
        assert_eq!(freq(5.0), (15, 5));
        assert_eq!(freq(10.0), (20, 10));
        assert_eq!(freq(15.0), (15, 15));
        assert_eq!(freq(20.0), (20, 20));
    }

    #[test]
    fn first_frame_runs_no_substep_and_later_frames_follow_sim_time() {
        let config = highway_config(1.0, Some(3)).unwrap();
        let mut sim = Simulation::new(config, geometry(), 10.0, 0).unwrap();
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
        let config = highway_config(1.0, Some(3)).unwrap();
        let mut sim = Simulation::new(config, geometry(), 10.0, 0).unwrap();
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
        let mut config = highway_config(1.0, Some(0)).unwrap();
        config.duration = 2.0;
        let mut sim = Simulation::new(config, geometry(), 10.0, 0).unwrap();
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
        let config = highway_config(1.0, Some(5)).unwrap();
        let sim = Simulation::new(config, geometry(), 10.0, 0).unwrap();
        let mut frame = SensorFrame::boxed_zeroed();
        sim.render(&mut frame).unwrap();
        let g = geometry();
        spikedrive_runtime::ipc::frame::validate_frame(&frame, &g).unwrap();
        assert!(
            frame.bev().iter().any(|&p| p != 0),
            "the BEV shows the road"
        );
        assert!(frame.bev[g.bev_len()..].iter().all(|&p| p == 0));
        assert_eq!(frame.kinematics.speed, 25.0, "ego initial speed (spec §2)");
    }
}
