//! `HighwayConfig`: the highway-v0 configuration with HighwayEnv's key names and defaults
//! (`HighwayEnv.default_config`; docs/highway-v0.md §1), and its validation into a typed
//! [`ConfigError`] naming the key and the reason.

use serde::{Deserialize, Serialize};

/// A configuration value that the simulator cannot run with.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid highway config `{key}`: {reason}")]
pub struct ConfigError {
    /// The HighwayEnv key at fault.
    pub key: &'static str,
    /// Why the value is rejected.
    pub reason: String,
}

/// Largest supported lane count (a sanity bound, not a HighwayEnv limit).
pub const MAX_LANES: usize = 100;
/// Largest supported traffic size (a sanity bound: decisions and collisions cost O(n²) per sub-step).
pub const MAX_VEHICLES: usize = 10_000;

impl ConfigError {
    fn new(key: &'static str, reason: impl Into<String>) -> Self {
        Self {
            key,
            reason: reason.into(),
        }
    }
}

/// The highway-v0 scenario parameters. Every field has HighwayEnv's name and default
/// (`HighwayEnv.default_config`, `AbstractEnv.default_config`). Unknown keys are rejected when
/// deserialising. Only scenario keys live here; observation settings belong to the sensors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HighwayConfig {
    /// Number of parallel lanes; lane 0 is the left-most (smallest y).
    pub lanes_count: usize,
    /// Number of non-ego (IDM) vehicles.
    pub vehicles_count: usize,
    /// Number of controlled vehicles; only 1 is supported (as in highway-v0).
    pub controlled_vehicles: usize,
    /// Lane the ego starts in; `None` draws it from the RNG.
    pub initial_lane_id: Option<usize>,
    /// Episode length [s]; the episode is truncated once `time >= duration`.
    pub duration: f64,
    /// Integration frequency [Hz].
    pub simulation_frequency: u32,
    /// Decision frequency [Hz]; must divide `simulation_frequency`.
    pub policy_frequency: u32,
    /// Spawn spacing factor of the ego.
    pub ego_spacing: f64,
    /// Traffic density; other vehicles use spacing 1/density.
    pub vehicles_density: f64,
    /// Reward weight of a crash.
    pub collision_reward: f64,
    /// Reward weight of driving in the right-most lane.
    pub right_lane_reward: f64,
    /// Reward weight of driving fast (forward speed mapped from `reward_speed_range`).
    pub high_speed_reward: f64,
    /// Accepted for compatibility; `HighwayEnv._rewards` has no matching term, so it is never used.
    pub lane_change_reward: f64,
    /// Forward speeds [m/s] mapped linearly to a speed reward of 0 and 1.
    pub reward_speed_range: [f64; 2],
    /// Map the weighted reward to [0, 1] with `[collision_reward, high_speed_reward + right_lane_reward]`.
    pub normalize_reward: bool,
    /// Terminate the episode when the ego leaves the road.
    pub offroad_terminal: bool,
    /// The ego's discrete target speeds [m/s] (HighwayEnv's `action.target_speeds`), strictly increasing.
    pub target_speeds: Vec<f64>,
}

impl Default for HighwayConfig {
    fn default() -> Self {
        // `HighwayEnv.default_config` and `MDPVehicle.DEFAULT_TARGET_SPEEDS` (docs/highway-v0.md §1).
        Self {
            lanes_count: 4,
            vehicles_count: 50,
            controlled_vehicles: 1,
            initial_lane_id: None,
            duration: 40.0,
            simulation_frequency: 15,
            policy_frequency: 1,
            ego_spacing: 2.0,
            vehicles_density: 1.0,
            collision_reward: -1.0,
            right_lane_reward: 0.1,
            high_speed_reward: 0.4,
            lane_change_reward: 0.0,
            reward_speed_range: [20.0, 30.0],
            normalize_reward: true,
            offroad_terminal: false,
            target_speeds: vec![20.0, 25.0, 30.0],
        }
    }
}

impl HighwayConfig {
    /// Checks every value; the first problem found is returned.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_road()?;
        self.validate_timing()?;
        self.validate_spawn()?;
        self.validate_rewards()?;
        validate_target_speeds(&self.target_speeds)
    }

    /// Sub-steps per env step: `simulation_frequency / policy_frequency` (valid configs only).
    pub fn substeps_per_step(&self) -> usize {
        (self.simulation_frequency / self.policy_frequency) as usize
    }

    fn validate_road(&self) -> Result<(), ConfigError> {
        if self.lanes_count == 0 {
            return Err(ConfigError::new(
                "lanes_count",
                "the road needs at least one lane",
            ));
        }
        if self.lanes_count > MAX_LANES {
            return Err(ConfigError::new(
                "lanes_count",
                format!("{} exceeds the supported {MAX_LANES}", self.lanes_count),
            ));
        }
        if self.vehicles_count > MAX_VEHICLES {
            return Err(ConfigError::new(
                "vehicles_count",
                format!(
                    "{} exceeds the supported {MAX_VEHICLES}",
                    self.vehicles_count
                ),
            ));
        }
        if self.controlled_vehicles != 1 {
            return Err(ConfigError::new(
                "controlled_vehicles",
                format!(
                    "only 1 controlled vehicle is supported, got {}",
                    self.controlled_vehicles
                ),
            ));
        }
        if let Some(id) = self.initial_lane_id
            && id >= self.lanes_count
        {
            return Err(ConfigError::new(
                "initial_lane_id",
                format!(
                    "lane {id} does not exist on a road of {} lanes",
                    self.lanes_count
                ),
            ));
        }
        Ok(())
    }

    fn validate_timing(&self) -> Result<(), ConfigError> {
        if self.simulation_frequency == 0 {
            return Err(ConfigError::new(
                "simulation_frequency",
                "must be at least 1 Hz",
            ));
        }
        if self.policy_frequency == 0 {
            return Err(ConfigError::new(
                "policy_frequency",
                "must be at least 1 Hz",
            ));
        }
        if self.policy_frequency > self.simulation_frequency {
            return Err(ConfigError::new(
                "policy_frequency",
                format!(
                    "{} Hz exceeds simulation_frequency {} Hz",
                    self.policy_frequency, self.simulation_frequency
                ),
            ));
        }
        if !self
            .simulation_frequency
            .is_multiple_of(self.policy_frequency)
        {
            return Err(ConfigError::new(
                "policy_frequency",
                format!(
                    "{} Hz does not divide simulation_frequency {} Hz",
                    self.policy_frequency, self.simulation_frequency
                ),
            ));
        }
        positive_finite("duration", self.duration)
    }

    fn validate_spawn(&self) -> Result<(), ConfigError> {
        positive_finite("ego_spacing", self.ego_spacing)?;
        positive_finite("vehicles_density", self.vehicles_density)
    }

    fn validate_rewards(&self) -> Result<(), ConfigError> {
        finite("collision_reward", self.collision_reward)?;
        finite("right_lane_reward", self.right_lane_reward)?;
        finite("high_speed_reward", self.high_speed_reward)?;
        finite("lane_change_reward", self.lane_change_reward)?;
        let [lo, hi] = self.reward_speed_range;
        finite("reward_speed_range", lo)?;
        finite("reward_speed_range", hi)?;
        if lo >= hi {
            return Err(ConfigError::new(
                "reward_speed_range",
                format!("[{lo}, {hi}] is empty or reversed"),
            ));
        }
        if self.normalize_reward
            && self.collision_reward == self.high_speed_reward + self.right_lane_reward
        {
            return Err(ConfigError::new(
                "normalize_reward",
                "collision_reward equals high_speed_reward + right_lane_reward, so the normalisation range is empty",
            ));
        }
        Ok(())
    }
}

fn validate_target_speeds(speeds: &[f64]) -> Result<(), ConfigError> {
    if speeds.len() < 2 {
        return Err(ConfigError::new(
            "target_speeds",
            "needs at least two speeds",
        ));
    }
    if let Some(v) = speeds.iter().find(|v| !v.is_finite()) {
        return Err(ConfigError::new(
            "target_speeds",
            format!("{v} is not finite"),
        ));
    }
    if speeds.windows(2).any(|w| w[0] >= w[1]) {
        return Err(ConfigError::new(
            "target_speeds",
            "must be strictly increasing",
        ));
    }
    Ok(())
}

fn finite(key: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(ConfigError::new(key, format!("{v} is not finite")))
    }
}

fn positive_finite(key: &'static str, v: f64) -> Result<(), ConfigError> {
    finite(key, v)?;
    if v > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::new(key, format!("{v} must be positive")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key_of(c: &HighwayConfig) -> &'static str {
        c.validate().expect_err("config should be rejected").key
    }

    #[test]
    fn zero_lanes_rejected() {
        let c = HighwayConfig {
            lanes_count: 0,
            ..Default::default()
        };
        assert_eq!(key_of(&c), "lanes_count");
    }

    #[test]
    fn sizes_are_bounded() {
        let c = HighwayConfig {
            lanes_count: MAX_LANES + 1,
            ..Default::default()
        };
        assert_eq!(key_of(&c), "lanes_count");
        let c = HighwayConfig {
            vehicles_count: MAX_VEHICLES + 1,
            ..Default::default()
        };
        assert_eq!(key_of(&c), "vehicles_count");
        let c = HighwayConfig {
            vehicles_count: 0,
            ..Default::default()
        };
        assert_eq!(c.validate(), Ok(()));
    }

    #[test]
    fn default_is_valid_and_has_15_substeps() {
        let c = HighwayConfig::default();
        assert_eq!(c.validate(), Ok(()));
        assert_eq!(c.substeps_per_step(), 15);
    }

    #[test]
    fn frequencies_checked() {
        let c = HighwayConfig {
            policy_frequency: 2,
            ..Default::default()
        };
        assert_eq!(key_of(&c), "policy_frequency");
        let c = HighwayConfig {
            policy_frequency: 30,
            ..Default::default()
        };
        assert_eq!(key_of(&c), "policy_frequency");
        let c = HighwayConfig {
            policy_frequency: 0,
            ..Default::default()
        };
        assert_eq!(key_of(&c), "policy_frequency");
        let c = HighwayConfig {
            simulation_frequency: 0,
            ..Default::default()
        };
        assert_eq!(key_of(&c), "simulation_frequency");
        let c = HighwayConfig {
            policy_frequency: 5,
            ..Default::default()
        };
        assert_eq!(c.validate(), Ok(()));
        assert_eq!(c.substeps_per_step(), 3);
    }

    #[test]
    fn non_finite_numbers_rejected() {
        let c = HighwayConfig {
            duration: f64::NAN,
            ..Default::default()
        };
        assert_eq!(key_of(&c), "duration");
        let c = HighwayConfig {
            high_speed_reward: f64::INFINITY,
            ..Default::default()
        };
        assert_eq!(key_of(&c), "high_speed_reward");
        let c = HighwayConfig {
            vehicles_density: 0.0,
            ..Default::default()
        };
        assert_eq!(key_of(&c), "vehicles_density");
    }

    #[test]
    fn ranges_and_speeds_checked() {
        let c = HighwayConfig {
            reward_speed_range: [30.0, 30.0],
            ..Default::default()
        };
        assert_eq!(key_of(&c), "reward_speed_range");
        let c = HighwayConfig {
            target_speeds: vec![],
            ..Default::default()
        };
        assert_eq!(key_of(&c), "target_speeds");
        let c = HighwayConfig {
            target_speeds: vec![25.0, 20.0],
            ..Default::default()
        };
        assert_eq!(key_of(&c), "target_speeds");
        let c = HighwayConfig {
            collision_reward: 0.5,
            ..Default::default()
        };
        assert_eq!(key_of(&c), "normalize_reward");
    }

    #[test]
    fn initial_lane_must_exist() {
        let c = HighwayConfig {
            initial_lane_id: Some(4),
            ..Default::default()
        };
        let err = c.validate().expect_err("lane 4 of 4");
        assert_eq!(err.key, "initial_lane_id");
        assert!(err.to_string().contains("lane 4"), "{err}");
        let c = HighwayConfig {
            initial_lane_id: Some(3),
            ..Default::default()
        };
        assert_eq!(c.validate(), Ok(()));
    }
}
