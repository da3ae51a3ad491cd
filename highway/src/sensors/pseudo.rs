//! The LiDAR pseudo-image (spikedrive's own sensor for the occupancy grid of paper §VI-A; the rule is
//! docs/highway-v0.md §10.4): a LiDAR scan and the ego's kinematics drawn into an ego-centred
//! occupancy grid of values in [0, 1].
//!
//! Geometry. The grid has `size = [rows, cols]` cells of `cell_size` metres, world-aligned like the BEV:
//! rows along the road's x axis, columns along y, index `row * cols + col`. Cell (i, j) covers the
//! offsets from the ego x ∈ [(i − rows/2)·c, (i − rows/2 + 1)·c) and y ∈ [(j − cols/2)·c, …), so its
//! centre is at ((i + ½ − rows/2)·c, (j + ½ − cols/2)·c). For the paper preset (150 × 150, 0.5 m) the
//! ego sits on the corner shared by cells (74, 74) and (75, 75), matching the BEV whose ego pixel covers
//! [0, 0.5) m.
//!
//! Rays. Ray i has the LiDAR's world direction i·2π/cells and starts at the ego. It passes through a
//! sequence of cells, each for a positive length (exact grid traversal, Amanatides–Woo; crossing a
//! corner exactly visits no cell in between), until it reaches the LiDAR range or leaves the grid (a ray
//! from the centre never re-enters it). A ray hits when its distance d is below the range (an empty ray
//! reads exactly the range; a hit at exactly the range is indistinguishable from one and drawn as
//! empty). The hit cell is the cell the ray is in just after distance max(d, 0) (negative distances
//! occur when vehicles overlap): it gets v = 0.1 + 0.9·clip((v_rel + 30)/60, 0, 1), v_rel being the ray's
//! relative radial velocity in m/s, and the k-th cell after it along the ray v·0.98^k (the occluded
//! shadow). Hits beyond the grid draw nothing. The cell sequences depend only on the geometry, so they
//! are traced once when the sensor is built.
//!
//! Ego. Cells whose centre lies in the ego's 5 m × 2 m footprint, rotated by its heading (closed
//! rectangle), get clip(speed/40, 0, 1). Every cell keeps the largest value written to it; free cells
//! are 0.

use serde::{Deserialize, Serialize};

use super::input::{SensorError, check_len, invalid_config};
use super::lidar::{LidarConfig, LidarSensor};
use crate::vehicle::{LENGTH, Vehicle, WIDTH};

const SENSOR: &str = "pseudo-image";

/// Base and span of a hit's value, and the velocity window it encodes (docs/highway-v0.md §10.4).
const HIT_BASE: f64 = 0.1;
const HIT_SPAN: f64 = 0.9;
const VELOCITY_OFFSET: f64 = 30.0;
const VELOCITY_WINDOW: f64 = 60.0;
/// Decay per cell behind the hit: the occluded shadow (docs/highway-v0.md §10.4).
const SHADOW_DECAY: f64 = 0.98;
/// The ego footprint's value is speed / this (`Vehicle.MAX_SPEED`; docs/highway-v0.md §10.4).
const EGO_SPEED_SCALE: f64 = 40.0;
/// Largest supported grid side (a sanity bound).
pub const MAX_SIDE: usize = 4096;
/// Largest supported rays × (rows + cols), the size bound of the traced ray table (about 200 MB).
pub const MAX_TRACED_CELLS: usize = 1 << 24;

/// Grid geometry of the pseudo-image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PseudoImageConfig {
    /// [rows (along x), cols (along y)], each 1..=MAX_SIDE.
    pub size: [usize; 2],
    /// Side of a cell (m) (finite, > 0).
    pub cell_size: f64,
}

impl PseudoImageConfig {
    /// The paper preset: 150 × 150 cells of 0.5 m, i.e. ±37.5 m (docs/highway-v0.md §10.4).
    pub fn paper() -> Self {
        Self {
            size: [150, 150],
            cell_size: 0.5,
        }
    }

    fn validate(&self) -> Result<(), SensorError> {
        let [r, c] = self.size;
        if !(1..=MAX_SIDE).contains(&r) || !(1..=MAX_SIDE).contains(&c) {
            return Err(invalid_config(
                SENSOR,
                format!("size {r}x{c} outside 1..={MAX_SIDE}"),
            ));
        }
        if !self.cell_size.is_finite() || self.cell_size <= 0.0 {
            return Err(invalid_config(
                SENSOR,
                format!("cell_size {} must be finite and > 0", self.cell_size),
            ));
        }
        Ok(())
    }
}

/// Draws pseudo-images from scans of one LiDAR configuration. `render` is allocation-free.
#[derive(Debug, Clone)]
pub struct PseudoImageSensor {
    config: PseudoImageConfig,
    lidar: LidarConfig,
    /// Empty-ray reading and the factor that turns readings into metres (m/s).
    empty: f32,
    scale: f64,
    rays: RayCells,
    /// 0.98^k for every shadow position k a ray can reach.
    decay: Vec<f64>,
}

impl PseudoImageSensor {
    /// Validates both configurations (`lidar` describes the scans `render` will receive) and traces
    /// every ray through the grid.
    pub fn new(config: PseudoImageConfig, lidar: LidarConfig) -> Result<Self, SensorError> {
        config.validate()?;
        let tracer = LidarSensor::new(lidar.clone())?;
        // A ray from the centre crosses at most rows + cols cells; bound the traced table's size.
        let bound = lidar.cells.saturating_mul(config.size[0] + config.size[1]);
        if bound > MAX_TRACED_CELLS {
            return Err(invalid_config(
                SENSOR,
                format!(
                    "{} rays over a {}x{} grid may trace {bound} cells, more than {MAX_TRACED_CELLS}",
                    lidar.cells, config.size[0], config.size[1]
                ),
            ));
        }
        let rays = RayCells::trace(&config, &tracer);
        let longest = rays.longest();
        let decay = std::iter::successors(Some(1.0), |v| Some(v * SHADOW_DECAY))
            .take(longest)
            .collect();
        let scale = if lidar.normalize {
            lidar.maximum_range
        } else {
            1.0
        };
        Ok(Self {
            empty: lidar.empty_value(),
            scale,
            config,
            lidar,
            rays,
            decay,
        })
    }

    /// The validated grid configuration.
    pub fn config(&self) -> &PseudoImageConfig {
        &self.config
    }

    /// The LiDAR configuration whose scans `render` expects.
    pub fn lidar_config(&self) -> &LidarConfig {
        &self.lidar
    }

    /// Output length: `rows · cols` floats, `[row][col]`.
    pub fn len(&self) -> usize {
        self.config.size[0] * self.config.size[1]
    }

    /// Always false: a valid configuration has at least one cell.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Draws the scan `lidar` (a [`LidarSensor`] output of the configured LiDAR, taken from `ego`)
    /// and the ego footprint into `out` (see the module doc).
    ///
    /// Errors: wrong `lidar` or `out` length, a non-finite value in `lidar`, or a non-finite ego state.
    pub fn render(&self, lidar: &[f32], ego: &Vehicle, out: &mut [f32]) -> Result<(), SensorError> {
        check_len(SENSOR, self.lidar.cells * 2, lidar.len())?;
        check_len(SENSOR, self.len(), out.len())?;
        if let Some(i) = lidar.iter().position(|v| !v.is_finite()) {
            return Err(SensorError::InvalidInput {
                sensor: SENSOR,
                reason: format!("lidar value {i} is not finite"),
            });
        }
        let ego_finite = ego.position.iter().all(|p| p.is_finite())
            && ego.heading.is_finite()
            && ego.speed.is_finite();
        if !ego_finite {
            return Err(SensorError::InvalidInput {
                sensor: SENSOR,
                reason: "non-finite ego state".into(),
            });
        }
        out.fill(0.0);
        for (i, reading) in lidar.chunks_exact(2).enumerate() {
            if reading[0] < self.empty {
                let distance = (f64::from(reading[0]) * self.scale).max(0.0);
                let value = hit_value(f64::from(reading[1]) * self.scale);
                self.shadow(out, i, distance, value);
            }
        }
        let mut grid = Grid {
            cells: out,
            rows: self.config.size[0],
            cols: self.config.size[1],
            cell: self.config.cell_size,
        };
        grid.footprint(ego);
        Ok(())
    }

    /// Writes ray `ray`'s hit at `distance` and its shadow, keeping the larger value in every cell.
    fn shadow(&self, out: &mut [f32], ray: usize, distance: f64, value: f64) {
        let (cells, entries, limit) = self.rays.ray(ray);
        if distance >= limit {
            return; // beyond the grid (or the range)
        }
        // The hit cell is the last one entered at or before `distance`; the first is entered at 0.
        let hit = entries
            .partition_point(|&e| e <= distance)
            .saturating_sub(1);
        for (&cell, &decay) in cells[hit..].iter().zip(&self.decay) {
            // Overlapping rays make `v > slot` unpredictable: a branch-free max.
            let slot = &mut out[cell as usize];
            *slot = slot.max((value * decay) as f32);
        }
    }
}

/// 0.1 + 0.9 · clip((v_rel + 30) / 60, 0, 1): every hit is nonzero, brighter when opening.
fn hit_value(v_rel: f64) -> f64 {
    HIT_BASE + HIT_SPAN * ((v_rel + VELOCITY_OFFSET) / VELOCITY_WINDOW).clamp(0.0, 1.0)
}

/// Every ray's cells from the ego outwards, in compressed rows: ray r owns `cells[offsets[r]..
/// offsets[r + 1]]` (grid indices), the distances at which it enters them, and the distance at which it
/// leaves the last one (the range, or where it leaves the grid).
#[derive(Debug, Clone)]
struct RayCells {
    offsets: Vec<usize>,
    cells: Vec<u32>,
    entries: Vec<f64>,
    limits: Vec<f64>,
}

impl RayCells {
    fn trace(config: &PseudoImageConfig, lidar: &LidarSensor) -> RayCells {
        let mut rays = RayCells {
            offsets: vec![0],
            cells: Vec::new(),
            entries: Vec::new(),
            limits: Vec::new(),
        };
        let range = lidar.config().maximum_range;
        for direction in (0..lidar.config().cells).filter_map(|i| lidar.direction(i)) {
            let limit = rays.trace_ray(config, direction, range);
            rays.limits.push(limit);
            rays.offsets.push(rays.cells.len());
        }
        rays
    }

    /// Appends one ray's cells (those it crosses for a positive length before `range`); returns the
    /// distance at which it leaves the last of them.
    fn trace_ray(&mut self, config: &PseudoImageConfig, direction: [f64; 2], range: f64) -> f64 {
        let [rows, cols] = config.size;
        let cell = config.cell_size;
        let g = [rows as f64 / 2.0, cols as f64 / 2.0];
        let (mut i, mut j) = (g[0].floor() as i64, g[1].floor() as i64);
        let x = Axis::new(g[0], i, direction[0], cell);
        let y = Axis::new(g[1], j, direction[1], cell);
        let (mut tx, mut ty) = (x.next_t, y.next_t);
        let mut entry = 0.0;
        while (0..rows as i64).contains(&i) && (0..cols as i64).contains(&j) {
            let exit = tx.min(ty).min(range);
            if exit > entry {
                self.cells.push((i as usize * cols + j as usize) as u32);
                self.entries.push(entry);
            }
            if tx.min(ty) >= range {
                return range;
            }
            // Cross the nearer boundary; on a corner the x neighbour comes first (for zero length).
            if tx <= ty {
                entry = tx;
                tx += x.delta_t;
                i += x.step;
            } else {
                entry = ty;
                ty += y.delta_t;
                j += y.step;
            }
        }
        entry
    }

    /// Ray `r`'s cells, their entry distances, and its exit distance.
    fn ray(&self, r: usize) -> (&[u32], &[f64], f64) {
        let span = self.offsets[r]..self.offsets[r + 1];
        (
            &self.cells[span.clone()],
            &self.entries[span],
            self.limits[r],
        )
    }

    /// The most cells any ray crosses.
    fn longest(&self) -> usize {
        self.offsets
            .windows(2)
            .map(|w| w[1] - w[0])
            .max()
            .unwrap_or(0)
    }
}

/// One axis of the grid traversal: the ray distance at which it next crosses a cell boundary.
struct Axis {
    next_t: f64,
    delta_t: f64,
    step: i64,
}

impl Axis {
    /// `g`: the start's coordinate in cells (at ray distance 0), `cell_index` = floor(g), `d`: the
    /// direction component.
    fn new(g: f64, cell_index: i64, d: f64, cell: f64) -> Axis {
        if d > 0.0 {
            Axis {
                next_t: ((cell_index + 1) as f64 - g) * cell / d,
                delta_t: cell / d,
                step: 1,
            }
        } else if d < 0.0 {
            Axis {
                next_t: (cell_index as f64 - g) * cell / d,
                delta_t: -cell / d,
                step: -1,
            }
        } else {
            Axis {
                next_t: f64::INFINITY,
                delta_t: f64::INFINITY,
                step: 0,
            }
        }
    }
}

/// The output buffer seen as an ego-centred grid.
struct Grid<'a> {
    cells: &'a mut [f32],
    rows: usize,
    cols: usize,
    cell: f64,
}

impl Grid<'_> {
    /// Raises every cell whose centre lies in the ego's rotated footprint to clip(speed/40, 0, 1).
    fn footprint(&mut self, ego: &Vehicle) {
        let value = (ego.speed / EGO_SPEED_SCALE).clamp(0.0, 1.0) as f32;
        let (c, s) = (ego.heading.cos(), ego.heading.sin());
        let (hl, hw) = (LENGTH / 2.0, WIDTH / 2.0);
        // Only cells within the footprint's circumradius can hold a corner of it.
        let reach = (hl.hypot(hw) / self.cell).ceil() as i64 + 1;
        let (ci, cj) = ((self.rows / 2) as i64, (self.cols / 2) as i64);
        for i in (ci - reach).max(0)..(ci + reach + 1).min(self.rows as i64) {
            for j in (cj - reach).max(0)..(cj + reach + 1).min(self.cols as i64) {
                let x = (i as f64 + 0.5 - self.rows as f64 / 2.0) * self.cell;
                let y = (j as f64 + 0.5 - self.cols as f64 / 2.0) * self.cell;
                // Body frame: along the heading, and across it.
                let (along, across) = (c * x + s * y, -s * x + c * y);
                let slot = &mut self.cells[i as usize * self.cols + j as usize];
                if along.abs() <= hl && across.abs() <= hw && value > *slot {
                    *slot = value;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::VehicleKind;

    fn ego(speed: f64, heading: f64) -> Vehicle {
        Vehicle {
            kind: VehicleKind::Ego,
            position: [100.0, 4.0],
            heading,
            speed,
            crashed: false,
        }
    }

    /// 4 rays (0: +x, 1: +y, 2: −x, 3: −y), 20 m, raw units; a 10 × 10 grid of 1 m.
    fn sensor() -> PseudoImageSensor {
        let lidar = LidarConfig {
            cells: 4,
            maximum_range: 20.0,
            normalize: false,
        };
        PseudoImageSensor::new(
            PseudoImageConfig {
                size: [10, 10],
                cell_size: 1.0,
            },
            lidar,
        )
        .expect("valid")
    }

    fn empty_scan() -> Vec<f32> {
        vec![20.0; 8]
    }

    fn render(scan: &[f32], ego: &Vehicle) -> Vec<f32> {
        let s = sensor();
        let mut out = vec![f32::NAN; s.len()];
        s.render(scan, ego, &mut out).expect("renders");
        out
    }

    fn cell(out: &[f32], i: usize, j: usize) -> f32 {
        out[i * 10 + j]
    }

    #[test]
    fn bad_configs_and_buffers_are_rejected() {
        let lidar = LidarConfig::default();
        for config in [
            PseudoImageConfig {
                size: [0, 10],
                cell_size: 1.0,
            },
            PseudoImageConfig {
                size: [10, 10],
                cell_size: 0.0,
            },
            PseudoImageConfig {
                size: [10, 10],
                cell_size: f64::NAN,
            },
        ] {
            assert!(matches!(
                PseudoImageSensor::new(config, lidar.clone()),
                Err(SensorError::InvalidConfig { .. })
            ));
        }
        let huge = PseudoImageConfig {
            size: [MAX_SIDE, MAX_SIDE],
            cell_size: 0.01,
        };
        let many = LidarConfig {
            cells: 4096,
            ..LidarConfig::default()
        };
        assert!(matches!(
            PseudoImageSensor::new(huge, many),
            Err(SensorError::InvalidConfig { .. })
        ));
        let bad_lidar = LidarConfig {
            cells: 0,
            ..LidarConfig::default()
        };
        assert!(PseudoImageSensor::new(PseudoImageConfig::paper(), bad_lidar).is_err());
        let s = sensor();
        let mut out = vec![0.0; 100];
        assert!(matches!(
            s.render(&[20.0; 6], &ego(0.0, 0.0), &mut out),
            Err(SensorError::BufferLength { .. })
        ));
        assert!(matches!(
            s.render(&empty_scan(), &ego(0.0, 0.0), &mut out[..99]),
            Err(SensorError::BufferLength { .. })
        ));
        let mut nan_scan = empty_scan();
        nan_scan[3] = f32::NAN;
        assert!(matches!(
            s.render(&nan_scan, &ego(0.0, 0.0), &mut out),
            Err(SensorError::InvalidInput { .. })
        ));
    }

    #[test]
    fn stationary_ego_with_empty_scan_is_all_free() {
        assert!(
            render(&empty_scan(), &ego(0.0, 0.0))
                .iter()
                .all(|&v| v == 0.0)
        );
    }

    #[test]
    fn single_hit_straight_ahead_and_its_shadow() {
        // Ray 0 (+x) hits at 2.5 m with v_rel = 0: the point (2.5, 0) lies in row 5 + 2 = 7, column 5.
        let mut scan = empty_scan();
        scan[0] = 2.5;
        scan[1] = 0.0;
        let out = render(&scan, &ego(0.0, 0.0));
        let v = 0.1 + 0.9 * 0.5;
        assert_eq!(cell(&out, 7, 5), v as f32);
        assert_eq!(cell(&out, 8, 5), (v * 0.98) as f32);
        assert_eq!(cell(&out, 9, 5), (v * 0.98 * 0.98) as f32);
        assert_eq!(cell(&out, 6, 5), 0.0, "nothing in front of the hit");
        let lit = out.iter().filter(|&&v| v > 0.0).count();
        assert_eq!(lit, 3, "the shadow leaves the grid after row 9");
    }

    #[test]
    fn shadow_stops_at_the_lidar_range() {
        // A 60 × 60 grid of 1 m reaches 30 m, beyond the 20 m range.
        let lidar = LidarConfig {
            cells: 4,
            maximum_range: 20.0,
            normalize: false,
        };
        let s = PseudoImageSensor::new(
            PseudoImageConfig {
                size: [60, 60],
                cell_size: 1.0,
            },
            lidar,
        )
        .expect("valid");
        let mut scan = empty_scan();
        scan[0] = 17.5;
        scan[1] = 30.0;
        let mut out = vec![0.0; s.len()];
        s.render(&scan, &ego(0.0, 0.0), &mut out).expect("renders");
        // Hit cell row 30 + 17 = 47 (x ∈ [17, 18)); cells entered before 20 m: rows 48, 49; row 50 starts
        // at exactly 20 m and stays free.
        assert_eq!(out[47 * 60 + 30], 1.0);
        assert_eq!(out[49 * 60 + 30], (0.98f64 * 0.98) as f32);
        assert_eq!(out[50 * 60 + 30], 0.0);
    }

    #[test]
    fn velocity_encoding_saturates() {
        assert_eq!(hit_value(-30.0), 0.1);
        assert_eq!(hit_value(-100.0), 0.1);
        assert_eq!(hit_value(30.0), 1.0);
        assert_eq!(hit_value(100.0), 1.0);
    }

    #[test]
    fn overlapping_values_keep_the_maximum() {
        // Ray 1 (+y) hits at 1.5 m closing fast (dim), ray 0 misses; the ego footprint (speed 40 → 1.0)
        // covers rows 2..=7 of columns 4 and 5, brighter than the hit.
        let mut scan = empty_scan();
        scan[2] = 0.5;
        scan[3] = -30.0;
        let out = render(&scan, &ego(40.0, 0.0));
        assert_eq!(cell(&out, 5, 5), 1.0, "footprint wins over the dim hit");
        assert_eq!(cell(&out, 5, 6), (0.1f64 * 0.98) as f32);
    }

    #[test]
    fn ego_footprint_follows_the_heading() {
        // 5 × 2 m at 1 m cells, heading 0: row i has its centre at x = i − 4.5, so |x| ≤ 2.5 keeps rows
        // 2..=7 (the closed rectangle includes the centres on its ends); |y| ≤ 1 keeps columns 4, 5.
        let out = render(&empty_scan(), &ego(20.0, 0.0));
        let lit: Vec<(usize, usize)> = (0..10)
            .flat_map(|i| (0..10).map(move |j| (i, j)))
            .filter(|&(i, j)| cell(&out, i, j) > 0.0)
            .collect();
        let expected: Vec<(usize, usize)> = (2..=7).flat_map(|i| [(i, 4), (i, 5)]).collect();
        assert_eq!(lit, expected);
        assert!(lit.iter().all(|&(i, j)| cell(&out, i, j) == 0.5));
        // Turned by 90°, the footprint lies along y instead.
        let turned = render(&empty_scan(), &ego(20.0, std::f64::consts::FRAC_PI_2));
        let lit: Vec<(usize, usize)> = (0..10)
            .flat_map(|i| (0..10).map(move |j| (i, j)))
            .filter(|&(i, j)| cell(&turned, i, j) > 0.0)
            .collect();
        let expected: Vec<(usize, usize)> = [4, 5]
            .into_iter()
            .flat_map(|i| (2..=7).map(move |j| (i, j)))
            .collect();
        assert_eq!(lit, expected);
    }

    #[test]
    fn hit_on_a_cell_boundary_starts_in_the_cell_entered() {
        // Ray 0 at exactly 2 m: the ray enters row 7 at 2 m, so row 6 stays free.
        let mut scan = empty_scan();
        scan[0] = 2.0;
        scan[1] = 30.0;
        let out = render(&scan, &ego(0.0, 0.0));
        assert_eq!(cell(&out, 6, 5), 0.0);
        assert_eq!(cell(&out, 7, 5), 1.0);
    }

    #[test]
    fn overlapping_vehicle_hit_starts_at_the_ego_cell() {
        // A negative distance (overlapping bodies) is drawn from the ego's own cell outwards.
        let mut scan = empty_scan();
        scan[0] = -0.5;
        scan[1] = 30.0;
        let out = render(&scan, &ego(0.0, 0.0));
        assert_eq!(cell(&out, 4, 5), 0.0);
        assert_eq!(cell(&out, 5, 5), 1.0);
        assert_eq!(cell(&out, 6, 5), 0.98);
    }

    #[test]
    fn rays_from_the_centre_visit_each_cell_once_for_a_positive_length() {
        let lidar = LidarConfig {
            cells: 800,
            maximum_range: 60.0,
            normalize: true,
        };
        let tracer = LidarSensor::new(lidar).expect("valid");
        let rays = RayCells::trace(&PseudoImageConfig::paper(), &tracer);
        for r in 0..800 {
            let (cells, entries, limit) = rays.ray(r);
            assert_eq!(entries[0], 0.0, "ray {r} starts at the ego");
            assert!(
                entries.windows(2).all(|w| w[0] < w[1]),
                "ray {r}: strictly increasing entries"
            );
            assert!(
                entries.last().is_some_and(|&e| e < limit),
                "ray {r}: last cell has a length"
            );
            let mut seen = cells.to_vec();
            seen.sort_unstable();
            seen.dedup();
            assert_eq!(seen.len(), cells.len(), "ray {r} revisits a cell");
            // 37.5 m to the edge: at least 75 cells, at most 75 per axis.
            assert!(
                (75..=150).contains(&cells.len()),
                "ray {r}: {} cells",
                cells.len()
            );
        }
    }

    #[test]
    fn hits_outside_the_grid_draw_nothing() {
        let mut scan = empty_scan();
        scan[4] = 12.0; // ray 2 (−x) at 12 m, beyond the 5 m half-grid
        scan[5] = 0.0;
        assert!(render(&scan, &ego(0.0, 0.0)).iter().all(|&v| v == 0.0));
    }
}
