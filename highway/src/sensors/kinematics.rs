//! HighwayEnv's `KinematicObservation` (`highway_env/envs/common/observation.py`; docs/highway-v0.md
//! §10.3) and the ego "IMU" reading the networks use.
//!
//! The kinematics table has `vehicles_count` rows of the configured features: the ego first (always
//! absolute), then the nearest other vehicles by |longitudinal distance| on the ego's lane (ties keep
//! `road.vehicles` order) within 200 m and, unless `see_behind`, not more than 10 m behind. Other rows
//! are relative to the ego unless `absolute`. With `normalize`, x, y, vx and vy are mapped linearly from
//! their feature ranges to [−1, 1] (then clipped if `clip`); presence, heading and cos/sin are left as
//! they are. Missing rows are zeros. Values are computed in f64 and stored as f32, like the pandas →
//! float32 path of HighwayEnv.

use std::cmp::Ordering;
use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use super::input::{SensorError, check_len, invalid_config, scene_ego, velocity};
use crate::road::{LANE_WIDTH, Road};
use crate::vehicle::{LENGTH, Vehicle};

const SENSOR: &str = "kinematics";

/// `Vehicle.MAX_SPEED` (m/s); the feature ranges are multiples of it.
const MAX_SPEED: f64 = 40.0;
/// `AbstractEnv.PERCEPTION_DISTANCE` = 5 · MAX_SPEED (m) (`highway_env/envs/common/abstract.py`).
const PERCEPTION_DISTANCE: f64 = 5.0 * MAX_SPEED;
/// Largest supported table (a sanity bound, not a HighwayEnv limit).
pub const MAX_VEHICLES: usize = 1024;

/// One column of the kinematics table (HighwayEnv feature names). HighwayEnv's route and lane-offset
/// features (cos_d, sin_d, long_off, lat_off, ang_off) are not modelled and fail to deserialise.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Feature {
    /// 1 for an observed vehicle (0 in a missing row).
    Presence,
    /// Position (m) (normalised by ±200 m).
    X,
    /// Lateral position (m) (normalised by ±4·lanes_count m).
    Y,
    /// Velocity speed·cos(heading) (m/s) (normalised by ±80 m/s).
    Vx,
    /// Velocity speed·sin(heading) (m/s) (normalised by ±80 m/s).
    Vy,
    /// Heading (rad), raw (not wrapped, not normalised).
    Heading,
    /// cos(heading).
    CosH,
    /// sin(heading).
    SinH,
}

impl Feature {
    /// The normalisation range of `KinematicObservation.normalize_obs`, if the feature has one.
    fn range(self, road: &Road) -> Option<[f64; 2]> {
        let lateral = LANE_WIDTH * road.lanes_count as f64;
        match self {
            Feature::X => Some([-PERCEPTION_DISTANCE, PERCEPTION_DISTANCE]),
            Feature::Y => Some([-lateral, lateral]),
            Feature::Vx | Feature::Vy => Some([-2.0 * MAX_SPEED, 2.0 * MAX_SPEED]),
            Feature::Presence | Feature::Heading | Feature::CosH | Feature::SinH => None,
        }
    }
}

/// HighwayEnv's `Kinematics` observation keys, with the defaults of `KinematicObservation.__init__`:
/// features [presence, x, y, vx, vy], 5 vehicles, relative, normalised, clipped, not seeing behind.
/// Only `order: "sorted"` exists here (the shuffled order draws from an RNG).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KinematicsConfig {
    /// Columns, in order (non-empty, no repeats).
    pub features: Vec<Feature>,
    /// Rows: the ego plus up to `vehicles_count − 1` others (2..=MAX_VEHICLES).
    pub vehicles_count: usize,
    /// Report other vehicles in world coordinates instead of relative to the ego.
    pub absolute: bool,
    /// Map x, y, vx, vy to [−1, 1].
    pub normalize: bool,
    /// Clip normalised values to [−1, 1].
    pub clip: bool,
    /// Also observe vehicles more than 2·LENGTH behind the ego.
    pub see_behind: bool,
}

impl Default for KinematicsConfig {
    fn default() -> Self {
        Self {
            features: vec![
                Feature::Presence,
                Feature::X,
                Feature::Y,
                Feature::Vx,
                Feature::Vy,
            ],
            vehicles_count: 5,
            absolute: false,
            normalize: true,
            clip: true,
            see_behind: false,
        }
    }
}

impl KinematicsConfig {
    /// The "heading" variant of the paper's sensor suite (docs/highway-v0.md §10.3): [presence, x, y,
    /// vx, vy, heading], the other keys at their defaults.
    pub fn with_heading() -> Self {
        let mut config = Self::default();
        config.features.push(Feature::Heading);
        config
    }

    fn validate(&self) -> Result<(), SensorError> {
        if self.features.is_empty() {
            return Err(invalid_config(SENSOR, "features must not be empty"));
        }
        if let Some((i, f)) = self
            .features
            .iter()
            .enumerate()
            .find(|(i, f)| self.features[..*i].contains(f))
        {
            return Err(invalid_config(
                SENSOR,
                format!("feature {f:?} repeated at position {i}"),
            ));
        }
        // With one row HighwayEnv's slicing `[-vehicles_count + 1:]` keeps every vehicle, so its own
        // output no longer has vehicles_count rows; that case is refused rather than imitated.
        if !(2..=MAX_VEHICLES).contains(&self.vehicles_count) {
            return Err(invalid_config(
                SENSOR,
                format!(
                    "vehicles_count {} outside 2..={MAX_VEHICLES}",
                    self.vehicles_count
                ),
            ));
        }
        Ok(())
    }
}

/// Builds HighwayEnv kinematics tables. `observe` is allocation-free.
#[derive(Debug, Clone)]
pub struct KinematicsObservation {
    config: KinematicsConfig,
}

impl KinematicsObservation {
    /// Validates `config`.
    pub fn new(config: KinematicsConfig) -> Result<Self, SensorError> {
        config.validate()?;
        Ok(Self { config })
    }

    /// The validated configuration.
    pub fn config(&self) -> &KinematicsConfig {
        &self.config
    }

    /// Output length: `vehicles_count · features.len()` floats, row-major `[vehicle][feature]`.
    pub fn len(&self) -> usize {
        self.config.vehicles_count * self.config.features.len()
    }

    /// Always false: a valid configuration has at least one cell.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// HighwayEnv's `observe()` for the ego `vehicles[0]` into `out` (see the module doc).
    ///
    /// Errors: `out.len() != len()`, no ego at `vehicles[0]`, or a non-finite vehicle state.
    pub fn observe(
        &self,
        road: &Road,
        vehicles: &[Vehicle],
        out: &mut [f32],
    ) -> Result<(), SensorError> {
        check_len(SENSOR, self.len(), out.len())?;
        let ego = scene_ego(SENSOR, vehicles)?;
        out.fill(0.0);
        let columns = self.config.features.len();
        let mut rows = out.chunks_exact_mut(columns);
        if let Some(row) = rows.next() {
            self.write_row(road, ego, None, row);
        }
        let origin = (!self.config.absolute).then_some(ego);
        let mut previous = None;
        for row in rows {
            let Some(next) = self.next_closest(vehicles, ego, previous) else {
                break;
            };
            self.write_row(road, &vehicles[next.1], origin, row);
            previous = Some(next);
        }
        Ok(())
    }

    /// The candidate after `previous` in the stable sort by |lane distance|: the smallest
    /// (|distance|, index) key greater than `previous`. Selecting rows this way needs no buffer.
    fn next_closest(
        &self,
        vehicles: &[Vehicle],
        ego: &Vehicle,
        previous: Option<(f64, usize)>,
    ) -> Option<(f64, usize)> {
        vehicles
            .iter()
            .enumerate()
            .skip(1)
            .filter(|(_, v)| self.is_candidate(ego, v))
            .map(|(i, v)| (lane_distance(ego, v).abs(), i))
            .filter(|&key| previous.is_none_or(|p| compare(key, p) == Ordering::Greater))
            .min_by(|&a, &b| compare(a, b))
    }

    /// `Road.close_objects_to` filter: within the perception distance and, unless `see_behind`, not
    /// more than 2·LENGTH behind on the ego's lane.
    fn is_candidate(&self, ego: &Vehicle, v: &Vehicle) -> bool {
        let (dx, dy) = (
            v.position[0] - ego.position[0],
            v.position[1] - ego.position[1],
        );
        (dx * dx + dy * dy).sqrt() < PERCEPTION_DISTANCE
            && (self.config.see_behind || -2.0 * LENGTH < lane_distance(ego, v))
    }

    /// One row of `Vehicle.to_dict(origin)`, normalised as configured.
    fn write_row(&self, road: &Road, v: &Vehicle, origin: Option<&Vehicle>, row: &mut [f32]) {
        let vel = velocity(v);
        let (offset, offset_vel) = match origin {
            Some(o) => (o.position, velocity(o)),
            None => ([0.0; 2], [0.0; 2]),
        };
        for (&feature, slot) in self.config.features.iter().zip(row.iter_mut()) {
            let raw = match feature {
                Feature::Presence => 1.0,
                Feature::X => v.position[0] - offset[0],
                Feature::Y => v.position[1] - offset[1],
                Feature::Vx => vel[0] - offset_vel[0],
                Feature::Vy => vel[1] - offset_vel[1],
                Feature::Heading => v.heading,
                Feature::CosH => v.heading.cos(),
                Feature::SinH => v.heading.sin(),
            };
            *slot = self.normalised(feature, road, raw) as f32;
        }
    }

    fn normalised(&self, feature: Feature, road: &Road, value: f64) -> f64 {
        match feature.range(road) {
            Some([lo, hi]) if self.config.normalize => {
                // utils.lmap(v, [lo, hi], [-1, 1]) = y0 + (v - x0)·(y1 - y0)/(x1 - x0).
                let mapped = -1.0 + (value - lo) * (1.0 - -1.0) / (hi - lo);
                if self.config.clip {
                    mapped.clamp(-1.0, 1.0)
                } else {
                    mapped
                }
            }
            _ => value,
        }
    }
}

/// `Vehicle.lane_distance_to(v)` on the ego's lane: s_v − s_ego, which on a straight lane along +x is
/// the x difference (docs/highway-v0.md §2).
fn lane_distance(ego: &Vehicle, v: &Vehicle) -> f64 {
    v.position[0] - ego.position[0]
}

fn compare(a: (f64, usize), b: (f64, usize)) -> Ordering {
    a.0.total_cmp(&b.0).then(a.1.cmp(&b.1))
}

/// The ego "IMU": `[speed (m/s), heading (rad, wrapped to [−π, π))]` of `vehicles[0]`, the
/// kinematics input of the networks (paper §VI-A: "longitudinal velocity and heading angle").
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ImuSensor;

impl ImuSensor {
    /// Output length: speed and heading.
    pub const LEN: usize = 2;

    /// Output length, [`Self::LEN`].
    pub fn len(&self) -> usize {
        Self::LEN
    }

    /// Always false.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Writes `[speed, wrap_to_pi(heading)]` of the ego into `out`.
    ///
    /// Errors: `out.len() != 2`, no ego at `vehicles[0]`, or a non-finite vehicle state.
    pub fn observe(&self, vehicles: &[Vehicle], out: &mut [f32]) -> Result<(), SensorError> {
        check_len("imu", Self::LEN, out.len())?;
        let ego = scene_ego("imu", vehicles)?;
        out[0] = ego.speed as f32;
        out[1] = wrap_to_pi(ego.heading) as f32;
        Ok(())
    }
}

/// `utils.wrap_to_pi`: ((x + π) mod 2π) − π with a floor modulo.
fn wrap_to_pi(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::VehicleKind;

    fn road() -> Road {
        Road {
            lanes_count: 4,
            speed_limit: 30.0,
        }
    }

    fn car(kind: VehicleKind, x: f64, y: f64, speed: f64) -> Vehicle {
        Vehicle {
            kind,
            position: [x, y],
            heading: 0.0,
            speed,
            crashed: false,
        }
    }

    fn observe(config: KinematicsConfig, scene: &[Vehicle]) -> Vec<f32> {
        let k = KinematicsObservation::new(config).expect("valid");
        let mut out = vec![f32::NAN; k.len()];
        k.observe(&road(), scene, &mut out).expect("observes");
        out
    }

    #[test]
    fn bad_configs_are_rejected() {
        for config in [
            KinematicsConfig {
                features: vec![],
                ..KinematicsConfig::default()
            },
            KinematicsConfig {
                features: vec![Feature::X, Feature::X],
                ..KinematicsConfig::default()
            },
            KinematicsConfig {
                vehicles_count: 1,
                ..KinematicsConfig::default()
            },
        ] {
            assert!(matches!(
                KinematicsObservation::new(config),
                Err(SensorError::InvalidConfig { .. })
            ));
        }
    }

    #[test]
    fn lone_ego_fills_missing_rows_with_zeros() {
        let out = observe(
            KinematicsConfig::default(),
            &[car(VehicleKind::Ego, 100.0, 8.0, 20.0)],
        );
        assert_eq!(&out[..5], &[1.0, 0.5, 0.5, 0.25, 0.0]);
        assert!(out[5..].iter().all(|&v| v == 0.0));
    }

    #[test]
    fn rows_are_sorted_by_lane_distance_and_skip_far_behind() {
        let scene = [
            car(VehicleKind::Ego, 100.0, 0.0, 20.0),
            car(VehicleKind::Idm, 130.0, 4.0, 20.0),
            car(VehicleKind::Idm, 89.0, 0.0, 20.0), // 11 m behind: not seen
            car(VehicleKind::Idm, 95.0, 8.0, 20.0), // 5 m behind: seen, nearest
            car(VehicleKind::Idm, 105.0, 12.0, 20.0), // ties with the previous one, later in order
            car(VehicleKind::Idm, 301.0, 0.0, 20.0), // beyond 200 m
        ];
        let raw = KinematicsConfig {
            normalize: false,
            features: vec![Feature::X],
            ..KinematicsConfig::default()
        };
        assert_eq!(
            observe(raw.clone(), &scene),
            vec![100.0, -5.0, 5.0, 30.0, 0.0]
        );
        let behind = KinematicsConfig {
            see_behind: true,
            ..raw
        };
        assert_eq!(observe(behind, &scene), vec![100.0, -5.0, 5.0, -11.0, 30.0]);
    }

    #[test]
    fn normalisation_clips_unless_disabled() {
        let scene = [car(VehicleKind::Ego, 300.0, 0.0, 20.0)];
        let x = vec![Feature::X];
        assert_eq!(
            observe(
                KinematicsConfig {
                    features: x.clone(),
                    ..KinematicsConfig::default()
                },
                &scene
            )[0],
            1.0
        );
        let unclipped = KinematicsConfig {
            features: x,
            clip: false,
            ..KinematicsConfig::default()
        };
        assert_eq!(observe(unclipped, &scene)[0], 1.5);
    }

    #[test]
    fn imu_reads_speed_and_wrapped_heading() {
        let mut ego = car(VehicleKind::Ego, 0.0, 0.0, 23.5);
        ego.heading = 2.0 * PI + 0.25;
        let mut out = [0.0; 2];
        ImuSensor.observe(&[ego], &mut out).expect("observes");
        assert_eq!(out[0], 23.5);
        assert!((out[1] - 0.25).abs() < 1e-6);
        assert!(matches!(
            ImuSensor.observe(&[], &mut out),
            Err(SensorError::MissingEgo { .. })
        ));
        assert!(matches!(
            ImuSensor.observe(&[], &mut [0.0; 3]),
            Err(SensorError::BufferLength { .. })
        ));
    }
}
