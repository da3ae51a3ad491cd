//! Vehicle-vehicle collisions (`highway_env/vehicle/objects.py`, `RoadObject.handle_collisions` and
//! `_is_colliding`; `utils.are_polygons_intersecting`; docs/highway-v0.md §8): HighwayEnv's spherical
//! pre-check, then the separating-axis test with its velocity-projected `will_intersect` and the
//! minimum translation.

use crate::vehicle::{LENGTH, Vehicle, WIDTH};

/// Result of a collision check between two vehicles that are close enough to test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Contact {
    /// The bodies overlap (or touch) now: both become crashed.
    pub intersecting: bool,
    /// They will overlap within dt at constant velocity: impacts of ±translation/2 are due.
    pub will_intersect: bool,
    /// Minimum translation of `a` out of `b` (meaningful when `will_intersect`).
    pub translation: [f64; 2],
}

/// Candidate pairs per vehicle the sweep's buffer is sized for beyond small scenes.
const MAX_PAIRS_PER_VEHICLE: usize = 64;

/// HighwayEnv's pre-check radius seen from a vehicle of `speed`: (diag + diag)/2 + speed·dt.
fn reach(speed: f64, dt: f64) -> f64 {
    let diagonal = (LENGTH * LENGTH + WIDTH * WIDTH).sqrt();
    (diagonal + diagonal) / 2.0 + speed * dt
}

/// Finds the pairs that can pass the pre-check with a sweep along x, instead of testing all n²/2
/// pairs. Buffers are reused between sub-steps.
#[derive(Debug, Clone, Default)]
pub(crate) struct Sweep {
    order: Vec<usize>,
    pairs: Vec<(usize, usize)>,
}

impl Sweep {
    /// Every pair (i, j), i < j, whose |dx| is within the largest pre-check radius, in the (i, j)
    /// lexicographic order of HighwayEnv's double loop. Pairs left out fail `check`'s pre-check
    /// anyway, because |dx| above a vehicle's radius puts the centre distance above it too.
    pub(crate) fn candidate_pairs(&mut self, vehicles: &[Vehicle], dt: f64) -> &[(usize, usize)] {
        let max_speed = vehicles
            .iter()
            .map(|v| v.speed)
            .fold(f64::NEG_INFINITY, f64::max);
        let radius = reach(max_speed, dt);
        let x = |i: usize| vehicles[i].position[0];
        self.order.clear();
        self.order.extend(0..vehicles.len());
        self.order.sort_unstable_by(|&a, &b| x(a).total_cmp(&x(b)));
        self.pairs.clear();
        // Room for every pair of highway-v0-sized scenes (or 64 per vehicle in larger ones), so the
        // buffer does not grow during episodes (allocation-free sub-steps).
        let n = vehicles.len();
        self.pairs
            .reserve(n * n.saturating_sub(1).min(2 * MAX_PAIRS_PER_VEHICLE) / 2);
        for (k, &i) in self.order.iter().enumerate() {
            for &j in self.order[k + 1..]
                .iter()
                .take_while(|&&j| x(j) - x(i) <= radius)
            {
                self.pairs.push((i.min(j), i.max(j)));
            }
        }
        self.pairs.sort_unstable();
        &self.pairs
    }
}

/// `RoadObject._is_colliding(b, dt)` seen from `a`. `None` when they neither intersect nor will.
pub(crate) fn check(a: &Vehicle, b: &Vehicle, dt: f64) -> Option<Contact> {
    // Pre-check on the centre distance; only `a`'s speed widens it (HighwayEnv's rule).
    let reach = reach(a.speed, dt);
    let (dx, dy) = (b.position[0] - a.position[0], b.position[1] - a.position[1]);
    // |dx| > reach implies the Euclidean norm exceeds it too: skip the square root for far pairs.
    if dx.abs() > reach || (dx * dx + dy * dy).sqrt() > reach {
        return None;
    }
    separating_axes(a, b, dt)
}

/// `utils.are_polygons_intersecting` on the two bodies with displacements velocity·dt.
fn separating_axes(a: &Vehicle, b: &Vehicle, dt: f64) -> Option<Contact> {
    let (pa, pb) = (a.corners(), b.corners());
    let (va, vb) = (a.velocity(), b.velocity());
    let relative = [va[0] * dt - vb[0] * dt, va[1] * dt - vb[1] * dt];
    let (mut intersecting, mut will_intersect) = (true, true);
    let mut min_distance = f64::INFINITY;
    let mut axis = [0.0; 2];
    for polygon in [&pa, &pb] {
        for k in 0..4 {
            let (p1, p2) = (polygon[k], polygon[(k + 1) % 4]);
            let mut normal = [-p2[1] + p1[1], p2[0] - p1[0]];
            let norm = (normal[0] * normal[0] + normal[1] * normal[1]).sqrt();
            normal = [normal[0] / norm, normal[1] / norm];
            let (mut min_a, mut max_a) = project(&pa, normal);
            let (min_b, max_b) = project(&pb, normal);
            if interval_distance(min_a, max_a, min_b, max_b) > 0.0 {
                intersecting = false;
            }
            let projection = normal[0] * relative[0] + normal[1] * relative[1];
            if projection < 0.0 {
                min_a += projection;
            } else {
                max_a += projection;
            }
            let distance = interval_distance(min_a, max_a, min_b, max_b);
            if distance > 0.0 {
                will_intersect = false;
            }
            if !intersecting && !will_intersect {
                return None;
            }
            if distance.abs() < min_distance {
                min_distance = distance.abs();
                let d = sub(centre(&pa), centre(&pb));
                axis = if d[0] * normal[0] + d[1] * normal[1] > 0.0 {
                    normal
                } else {
                    [-normal[0], -normal[1]]
                };
            }
        }
    }
    let translation = if will_intersect {
        [min_distance * axis[0], min_distance * axis[1]]
    } else {
        [0.0; 2]
    };
    Some(Contact {
        intersecting,
        will_intersect,
        translation,
    })
}

fn project(polygon: &[[f64; 2]; 4], axis: [f64; 2]) -> (f64, f64) {
    polygon
        .iter()
        .map(|p| p[0] * axis[0] + p[1] * axis[1])
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
            (if x < lo { x } else { lo }, if x > hi { x } else { hi })
        })
}

/// Distance between [min_a, max_a] and [min_b, max_b]; negative when they overlap.
fn interval_distance(min_a: f64, max_a: f64, min_b: f64, max_b: f64) -> f64 {
    if min_a < min_b {
        min_b - max_a
    } else {
        min_a - max_b
    }
}

/// Mean of the four corners, summed in order as numpy's `mean(axis=0)` does.
fn centre(p: &[[f64; 2]; 4]) -> [f64; 2] {
    [
        (p[0][0] + p[1][0] + p[2][0] + p[3][0]) / 4.0,
        (p[0][1] + p[1][1] + p[2][1] + p[3][1]) / 4.0,
    ]
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::VehicleKind;

    fn car(x: f64, y: f64, heading: f64, speed: f64) -> Vehicle {
        Vehicle {
            kind: VehicleKind::Idm,
            position: [x, y],
            heading,
            speed,
            crashed: false,
        }
    }

    #[test]
    fn sweep_keeps_every_pair_that_passes_the_pre_check() {
        let cars: Vec<Vehicle> = (0..40)
            .map(|k| {
                car(
                    ((k * 37) % 23) as f64 * 2.9,
                    ((k * 11) % 4) as f64 * 4.0,
                    0.0,
                    20.0 + (k % 7) as f64,
                )
            })
            .collect();
        let mut sweep = Sweep::default();
        let pairs = sweep.candidate_pairs(&cars, 1.0 / 15.0).to_vec();
        assert!(
            pairs.windows(2).all(|w| w[0] < w[1]),
            "lexicographic and unique"
        );
        for i in 0..cars.len() {
            for j in i + 1..cars.len() {
                if check(&cars[i], &cars[j], 1.0 / 15.0).is_some() {
                    assert!(pairs.contains(&(i, j)), "pair ({i}, {j}) missing");
                }
            }
        }
        assert!(
            pairs.len() < cars.len() * (cars.len() - 1) / 2,
            "the sweep prunes far pairs"
        );
    }

    #[test]
    fn sweep_of_empty_scene() {
        assert!(Sweep::default().candidate_pairs(&[], 0.1).is_empty());
    }

    #[test]
    fn far_apart_is_none() {
        assert_eq!(
            check(&car(0.0, 0.0, 0.0, 20.0), &car(50.0, 0.0, 0.0, 20.0), 0.1),
            None
        );
        assert_eq!(
            check(&car(0.0, 0.0, 0.0, 20.0), &car(0.0, 4.0, 0.0, 20.0), 0.1),
            None
        );
    }

    #[test]
    fn touching_counts_as_intersecting() {
        let c = check(&car(0.0, 0.0, 0.0, 0.0), &car(5.0, 0.0, 0.0, 0.0), 0.1).expect("touching");
        assert!(c.intersecting && c.will_intersect);
        assert_eq!(c.translation, [0.0, 0.0]);
    }

    #[test]
    fn predicted_collision_pushes_apart() {
        // 0.5 m gap, closing at 10 m/s: within dt = 0.1 s they overlap by 0.5 m.
        let c =
            check(&car(0.0, 0.0, 0.0, 20.0), &car(5.5, 0.0, 0.0, 10.0), 0.1).expect("predicted");
        assert!(!c.intersecting && c.will_intersect);
        assert!(
            (c.translation[0] + 0.5).abs() < 1e-12 && c.translation[1].abs() < 1e-12,
            "{:?}",
            c.translation
        );
    }

    #[test]
    fn overlap_translation_points_out_of_other() {
        let c = check(&car(0.0, 1.5, 0.0, 0.0), &car(0.0, 0.0, 0.0, 0.0), 0.1).expect("overlap");
        assert!(c.intersecting);
        assert!(
            (c.translation[1] - 0.5).abs() < 1e-12 && c.translation[0].abs() < 1e-12,
            "{:?}",
            c.translation
        );
    }

    #[test]
    fn rotated_bodies_use_their_own_axes() {
        // Side by side 2.2 m apart: clear when straight, overlapping when one is turned 90°.
        assert_eq!(
            check(&car(0.0, 0.0, 0.0, 0.0), &car(0.0, 2.2, 0.0, 0.0), 0.1),
            None
        );
        let c = check(
            &car(0.0, 0.0, 0.0, 0.0),
            &car(0.0, 2.2, std::f64::consts::FRAC_PI_2, 0.0),
            0.1,
        );
        assert!(c.is_some_and(|c| c.intersecting));
    }
}
