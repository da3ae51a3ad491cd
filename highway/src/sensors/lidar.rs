//! HighwayEnv's `LidarObservation` (`highway_env/envs/common/observation.py`, `LidarObservation.trace`;
//! docs/highway-v0.md §10.2): `cells` world-frame rays from the ego, each reporting (distance,
//! relative radial velocity) of the nearest vehicle, both divided by the range when normalised; a ray
//! that hits nothing reads (range, range).
//!
//! Ray i points at angle i·α (α = 2π/cells) from +x towards +y. Each vehicle within range first writes
//! its centre ray (centre distance − WIDTH/2), then every ray of the angular sector its corners span is
//! intersected with its rectangle (slab method); a ray keeps the nearest value (ties go to the later
//! vehicle). The grid is float32 like HighwayEnv's, and comparisons promote it to f64 as numpy does, so
//! results agree with the reference to float32 precision.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use super::input::{SensorError, check_len, invalid_config, scene_ego, velocity};
use crate::vehicle::{LENGTH, Vehicle, WIDTH};

const SENSOR: &str = "lidar";

/// Largest supported number of rays (a sanity bound, not a HighwayEnv limit).
pub const MAX_CELLS: usize = 1 << 20;

/// Number of rays, range and normalisation (HighwayEnv's `LidarObservation` keys and defaults:
/// 16 cells, 60 m, normalised; `LidarObservation.__init__`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LidarConfig {
    /// Number of rays over the full circle (1..=MAX_CELLS).
    pub cells: usize,
    /// Ray length (m) (finite, > 0).
    pub maximum_range: f64,
    /// Divide both columns by `maximum_range`.
    pub normalize: bool,
}

impl Default for LidarConfig {
    fn default() -> Self {
        Self {
            cells: 16,
            maximum_range: 60.0,
            normalize: true,
        }
    }
}

impl LidarConfig {
    /// The paper preset: 800 rays, 60 m, normalised (docs/highway-v0.md §10.2).
    pub fn paper() -> Self {
        Self {
            cells: 800,
            ..Self::default()
        }
    }

    /// Checks the ranges documented on the fields.
    pub fn validate(&self) -> Result<(), SensorError> {
        if !(1..=MAX_CELLS).contains(&self.cells) {
            return Err(invalid_config(
                SENSOR,
                format!("cells {} outside 1..={MAX_CELLS}", self.cells),
            ));
        }
        if !self.maximum_range.is_finite() || self.maximum_range <= 0.0 {
            return Err(invalid_config(
                SENSOR,
                format!(
                    "maximum_range {} must be finite and > 0",
                    self.maximum_range
                ),
            ));
        }
        Ok(())
    }

    /// Angular width of one ray's sector, 2π/cells (rad).
    pub fn angle(&self) -> f64 {
        2.0 * PI / self.cells as f64
    }

    /// What an empty ray reads in either column: the range, or (range / range in float32) exactly 1.0
    /// when normalised.
    pub fn empty_value(&self) -> f32 {
        if self.normalize {
            1.0
        } else {
            self.maximum_range as f32
        }
    }
}

/// Traces HighwayEnv LiDAR scans. Built once per configuration; `observe` is allocation-free.
#[derive(Debug, Clone)]
pub struct LidarSensor {
    config: LidarConfig,
    angle: f64,
    /// (cos, sin) of ray i's angle i·α (`index_to_direction`).
    directions: Vec<[f64; 2]>,
}

impl LidarSensor {
    /// Validates `config` and precomputes the ray directions.
    pub fn new(config: LidarConfig) -> Result<Self, SensorError> {
        config.validate()?;
        let angle = config.angle();
        let directions = (0..config.cells)
            .map(|i| {
                let a = i as f64 * angle;
                [a.cos(), a.sin()]
            })
            .collect();
        Ok(Self {
            config,
            angle,
            directions,
        })
    }

    /// The validated configuration.
    pub fn config(&self) -> &LidarConfig {
        &self.config
    }

    /// Output length: `cells · 2` floats, row-major `[ray][distance, velocity]`.
    pub fn len(&self) -> usize {
        self.config.cells * 2
    }

    /// Always false: a valid configuration has at least one ray.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// World-frame unit direction of ray `i`; `None` past the last ray.
    pub fn direction(&self, i: usize) -> Option<[f64; 2]> {
        self.directions.get(i).copied()
    }

    /// HighwayEnv's `observe()` from the ego `vehicles[0]` over every other vehicle, into `out`
    /// (`[ray][distance, velocity]`, see the module doc).
    ///
    /// Errors: `out.len() != len()`, no ego at `vehicles[0]`, or a non-finite vehicle state.
    pub fn observe(&self, vehicles: &[Vehicle], out: &mut [f32]) -> Result<(), SensorError> {
        check_len(SENSOR, self.len(), out.len())?;
        let ego = scene_ego(SENSOR, vehicles)?;
        let range = self.config.maximum_range;
        out.fill(range as f32);
        let origin = ego.position;
        let origin_velocity = velocity(ego);
        for obstacle in &vehicles[1..] {
            self.trace_obstacle(obstacle, origin, origin_velocity, out);
        }
        if self.config.normalize {
            let range = range as f32;
            out.iter_mut().for_each(|v| *v /= range);
        }
        Ok(())
    }

    /// Writes one obstacle into the grid: its centre ray, then the rays of its corner sector.
    fn trace_obstacle(
        &self,
        obstacle: &Vehicle,
        origin: [f64; 2],
        origin_velocity: [f64; 2],
        grid: &mut [f32],
    ) {
        let p = obstacle.position;
        let (dx, dy) = (p[0] - origin[0], p[1] - origin[1]);
        let center_distance = (dx * dx + dy * dy).sqrt();
        if center_distance > self.config.maximum_range {
            return;
        }
        let v = velocity(obstacle);
        let relative = [v[0] - origin_velocity[0], v[1] - origin_velocity[1]];
        let center = self.angle_to_index(self.position_to_angle(p, origin));
        self.offer(grid, center, center_distance - WIDTH / 2.0, relative);

        let corners = rect_corners(p, obstacle.heading);
        let angles = corners.map(|c| self.position_to_angle(c, origin));
        let (mut min, mut max) = (python_min(&angles), python_max(&angles));
        // Python's `min < -π/2 < π/2 < max`: the sector wraps around ±π.
        if min < -PI / 2.0 && PI / 2.0 < max {
            (min, max) = (max, min + 2.0 * PI);
        }
        let (start, end) = (self.angle_to_index(min), self.angle_to_index(max));
        let cells = self.config.cells;
        // start < end: start..=end; otherwise (wrap around 0, or a single sector) start..cells, 0..=end.
        let (first, second) = if start < end {
            (start..end + 1, 0..0)
        } else {
            (start..cells, 0..end + 1)
        };
        for index in first.chain(second) {
            let d = self.directions[index];
            let q = [
                origin[0] + self.config.maximum_range * d[0],
                origin[1] + self.config.maximum_range * d[1],
            ];
            let distance = distance_to_rect(origin, q, &corners);
            self.offer(grid, index, distance, relative);
        }
    }

    /// Stores (distance, relative·dir) in ray `index` if it is not farther than what the ray holds.
    fn offer(&self, grid: &mut [f32], index: usize, distance: f64, relative: [f64; 2]) {
        if distance <= f64::from(grid[2 * index]) {
            let d = self.directions[index];
            grid[2 * index] = distance as f32;
            grid[2 * index + 1] = (relative[0] * d[0] + relative[1] * d[1]) as f32;
        }
    }

    /// `position_to_angle`: atan2 of the offset plus half a sector.
    fn position_to_angle(&self, position: [f64; 2], origin: [f64; 2]) -> f64 {
        (position[1] - origin[1]).atan2(position[0] - origin[0]) + self.angle / 2.0
    }

    /// `angle_to_index`: int(floor(angle / α)) mod cells, Python's non-negative modulo.
    fn angle_to_index(&self, angle: f64) -> usize {
        ((angle / self.angle).floor() as i64).rem_euclid(self.config.cells as i64) as usize
    }
}

/// `utils.rect_corners(p, LENGTH, WIDTH, heading)`: body-frame corners (−l,−w), (−l,+w), (+l,+w),
/// (+l,−w) rotated by the heading and translated.
fn rect_corners(center: [f64; 2], heading: f64) -> [[f64; 2]; 4] {
    let (hl, hw) = (LENGTH / 2.0, WIDTH / 2.0);
    let (c, s) = (heading.cos(), heading.sin());
    [[-hl, -hw], [-hl, hw], [hl, hw], [hl, -hw]]
        .map(|[x, y]| [c * x + (-s) * y + center[0], s * x + c * y + center[1]])
}

/// Python's built-in `min` over floats (the first of equal values).
fn python_min(values: &[f64; 4]) -> f64 {
    values[1..]
        .iter()
        .fold(values[0], |m, &v| if v < m { v } else { m })
}

/// Python's built-in `max` over floats (the first of equal values).
fn python_max(values: &[f64; 4]) -> f64 {
    values[1..]
        .iter()
        .fold(values[0], |m, &v| if v > m { v } else { m })
}

/// `utils.interval_distance`: negative when [min_a, max_a] and [min_b, max_b] overlap.
fn interval_distance(min_a: f64, max_a: f64, min_b: f64, max_b: f64) -> f64 {
    if min_a < min_b {
        min_b - max_a
    } else {
        min_a - max_b
    }
}

fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn unit(a: [f64; 2]) -> [f64; 2] {
    let n = dot(a, a).sqrt();
    [a[0] / n, a[1] / n]
}

/// `utils.distance_to_rect`: distance from r to where segment r→q enters rectangle abcd (slab method
/// in the rectangle frame), or +∞ when it misses. Divisions by zero give ±∞/NaN as in numpy.
fn distance_to_rect(r: [f64; 2], q: [f64; 2], rect: &[[f64; 2]; 4]) -> f64 {
    let [a, b, _, d] = *rect;
    let u = unit(sub(b, a));
    let v = unit(sub(d, a));
    let rq = sub(q, r);
    let (rqu, rqv) = (dot(rq, u), dot(rq, v));
    let mut i1 = [dot(sub(a, r), u) / rqu, dot(sub(b, r), u) / rqu];
    let mut i2 = [dot(sub(a, r), v) / rqv, dot(sub(d, r), v) / rqv];
    // `interval if denominator >= 0 else reversed(interval)`: NaN denominators reverse too.
    if rqu.is_nan() || rqu < 0.0 {
        i1.reverse();
    }
    if rqv.is_nan() || rqv < 0.0 {
        i2.reverse();
    }
    let hits = interval_distance(i1[0], i1[1], i2[0], i2[1]) <= 0.0
        && interval_distance(0.0, 1.0, i1[0], i1[1]) <= 0.0
        && interval_distance(0.0, 1.0, i2[0], i2[1]) <= 0.0;
    if hits {
        // Python's max(a, b): b only when b > a.
        let entry = if i2[0] > i1[0] { i2[0] } else { i1[0] };
        entry * dot(rq, rq).sqrt()
    } else {
        f64::INFINITY
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::VehicleKind;

    fn vehicle(kind: VehicleKind, x: f64, y: f64, heading: f64, speed: f64) -> Vehicle {
        Vehicle {
            kind,
            position: [x, y],
            heading,
            speed,
            crashed: false,
        }
    }

    fn scan(config: LidarConfig, scene: &[Vehicle]) -> Vec<f32> {
        let s = LidarSensor::new(config).expect("valid config");
        let mut out = vec![0.0; s.len()];
        s.observe(scene, &mut out).expect("observes");
        out
    }

    #[test]
    fn bad_configs_are_rejected() {
        for config in [
            LidarConfig {
                cells: 0,
                ..LidarConfig::default()
            },
            LidarConfig {
                cells: MAX_CELLS + 1,
                ..LidarConfig::default()
            },
            LidarConfig {
                maximum_range: 0.0,
                ..LidarConfig::default()
            },
            LidarConfig {
                maximum_range: f64::INFINITY,
                ..LidarConfig::default()
            },
        ] {
            assert!(matches!(
                LidarSensor::new(config),
                Err(SensorError::InvalidConfig { .. })
            ));
        }
    }

    #[test]
    fn wrong_buffer_length_is_an_error() {
        let s = LidarSensor::new(LidarConfig::default()).expect("valid");
        let mut out = vec![0.0; 31];
        let scene = [vehicle(VehicleKind::Ego, 0.0, 0.0, 0.0, 20.0)];
        assert_eq!(
            s.observe(&scene, &mut out),
            Err(SensorError::BufferLength {
                sensor: SENSOR,
                expected: 32,
                actual: 31
            })
        );
    }

    #[test]
    fn empty_scene_reads_range_in_both_columns() {
        let out = scan(
            LidarConfig::default(),
            &[vehicle(VehicleKind::Ego, 5.0, 4.0, 0.0, 25.0)],
        );
        assert!(out.iter().all(|&v| v == 1.0));
        let raw = LidarConfig {
            normalize: false,
            ..LidarConfig::default()
        };
        assert!(
            scan(raw, &[vehicle(VehicleKind::Ego, 5.0, 4.0, 0.0, 25.0)])
                .iter()
                .all(|&v| v == 60.0)
        );
    }

    #[test]
    fn vehicle_straight_ahead_hits_its_rear_face() {
        // Ego at the origin at 25 m/s, a car 20 m ahead at 20 m/s: ray 0 enters at x = 17.5.
        let scene = [
            vehicle(VehicleKind::Ego, 0.0, 0.0, 0.0, 25.0),
            vehicle(VehicleKind::Idm, 20.0, 0.0, 0.0, 20.0),
        ];
        let raw = LidarConfig {
            normalize: false,
            ..LidarConfig::default()
        };
        let out = scan(raw, &scene);
        assert_eq!(out[0], 17.5);
        assert_eq!(out[1], -5.0);
        // Rays 1..15 point elsewhere (22.5° steps): nothing.
        assert!(out[2..].iter().all(|&v| v == 60.0));
    }

    #[test]
    fn vehicle_out_of_range_is_ignored() {
        let scene = [
            vehicle(VehicleKind::Ego, 0.0, 0.0, 0.0, 25.0),
            vehicle(VehicleKind::Idm, 60.5, 0.0, 0.0, 20.0),
        ];
        assert!(
            scan(LidarConfig::default(), &scene)
                .iter()
                .all(|&v| v == 1.0)
        );
    }

    #[test]
    fn sector_wrapping_behind_the_ego_is_traced() {
        // A car right behind: corner angles straddle ±π, the swap keeps the sector small.
        let scene = [
            vehicle(VehicleKind::Ego, 0.0, 0.0, 0.0, 25.0),
            vehicle(VehicleKind::Idm, -10.0, 0.0, 0.0, 30.0),
        ];
        let raw = LidarConfig {
            cells: 800,
            normalize: false,
            ..LidarConfig::default()
        };
        let out = scan(raw, &scene);
        assert!(
            (out[800] - 7.5).abs() < 1e-5,
            "ray 400 (−x) hits the front face: {}",
            out[800]
        );
        assert!(
            (out[801] - -5.0).abs() < 1e-5,
            "closing at 5 m/s along −x: {}",
            out[801]
        );
        assert_eq!(out[0], 60.0);
    }

    #[test]
    fn slab_distance_handles_parallel_rays() {
        let rect = rect_corners([10.0, 0.0], 0.0);
        // Along the car's length axis: rqv = 0 gives ±∞ bounds that still overlap.
        assert_eq!(distance_to_rect([0.0, 0.0], [60.0, 0.0], &rect), 7.5);
        // A parallel ray beside the car misses.
        assert_eq!(
            distance_to_rect([0.0, 3.0], [60.0, 3.0], &rect),
            f64::INFINITY
        );
        // Pointing away misses.
        assert_eq!(
            distance_to_rect([0.0, 0.0], [-60.0, 0.0], &rect),
            f64::INFINITY
        );
    }

    #[test]
    fn python_min_max_keep_the_first_of_ties() {
        assert_eq!(python_min(&[2.0, 1.0, 1.0, 3.0]), 1.0);
        assert_eq!(python_max(&[2.0, 3.0, 1.0, 3.0]), 3.0);
    }
}
