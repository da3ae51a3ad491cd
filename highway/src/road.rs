//! The straight multi-lane road of highway-v0 (`highway_env/road/road.py`,
//! `RoadNetwork.straight_road_network`; docs/highway-v0.md §2): lane geometry and the closest-lane rule.
//! Lane `i` runs from (0, 4·i) to (10000, 4·i), so its local coordinates are (s, r) = (x, y − 4·i).

use crate::numeric::wrap_to_pi;

/// Lane width (`highway_env/road/lane.py`, `AbstractLane.DEFAULT_WIDTH`).
pub const LANE_WIDTH: f64 = 4.0;
/// Length of every straight lane, starting at x = 0 (`RoadNetwork.straight_road_network`).
pub const LANE_LENGTH: f64 = 10_000.0;
/// Lane-end margin (`AbstractLane.VEHICLE_LENGTH`).
const LANE_END_MARGIN: f64 = 5.0;
/// Speed limit HighwayEnv gives every lane (`highway_env/envs/highway_env.py`,
/// `HighwayEnv._create_road`).
pub const SPEED_LIMIT: f64 = 30.0;

/// A straight road of `lanes_count` parallel lanes; lane `i` has its centre line at y = 4·i.
#[derive(Debug, Clone, PartialEq)]
pub struct Road {
    /// Number of lanes (`lanes_count` of the configuration); lane 0 is the leftmost, at y = 0.
    pub lanes_count: usize,
    /// Speed limit of every lane [m/s] (`AbstractLane.speed_limit`): it caps the IDM target speed
    /// and scales the traffic's spawn speeds.
    pub speed_limit: f64,
}

impl Road {
    /// The highway-v0 road with `lanes_count` lanes and the 30 m/s limit.
    pub fn new(lanes_count: usize) -> Self {
        Self {
            lanes_count,
            speed_limit: SPEED_LIMIT,
        }
    }

    /// y of lane `lane`'s centre line.
    pub fn lane_center_y(&self, lane: usize) -> f64 {
        LANE_WIDTH * lane as f64
    }

    /// `lane.local_coordinates(p)` = (s, r): s along the lane from its start, r lateral (towards +y).
    pub fn local_coordinates(&self, lane: usize, p: [f64; 2]) -> (f64, f64) {
        (p[0], p[1] - self.lane_center_y(lane))
    }

    /// `lane.on_lane(p, margin)`: |r| <= width/2 + margin and −5 <= s < length + 5.
    pub fn on_lane(&self, lane: usize, p: [f64; 2], margin: f64) -> bool {
        let (s, r) = self.local_coordinates(lane, p);
        r.abs() <= LANE_WIDTH / 2.0 + margin
            && (-LANE_END_MARGIN..LANE_LENGTH + LANE_END_MARGIN).contains(&s)
    }

    /// `lane.is_reachable_from(p)`: |r| <= 2·width and 0 <= s < length + 5 (no lane is forbidden).
    pub fn is_reachable_from(&self, lane: usize, p: [f64; 2]) -> bool {
        let (s, r) = self.local_coordinates(lane, p);
        r.abs() <= 2.0 * LANE_WIDTH && (0.0..LANE_LENGTH + LANE_END_MARGIN).contains(&s)
    }

    /// `get_closest_lane_index(p, heading)`: the first lane minimising
    /// `distance_with_heading`, evaluated term by term as HighwayEnv does so that float ties resolve
    /// the same way (the lowest id wins).
    pub fn closest_lane(&self, p: [f64; 2], heading: f64) -> usize {
        // Every lane has heading 0, so the angle term is shared; it still takes part in the sums.
        let angle = wrap_to_pi(heading).abs();
        let mut best = (0, f64::INFINITY);
        for lane in 0..self.lanes_count {
            let (s, r) = self.local_coordinates(lane, p);
            let d = r.abs() + (s - LANE_LENGTH).max(0.0) + (-s).max(0.0) + angle;
            if d < best.1 {
                best = (lane, d);
            }
        }
        best.0
    }

    /// `side_lanes(lane)` in HighwayEnv's order: the left neighbour (id − 1) first, then the right one.
    pub fn side_lanes(&self, lane: usize) -> impl Iterator<Item = usize> {
        let left = lane.checked_sub(1);
        let right = (lane + 1 < self.lanes_count).then_some(lane + 1);
        left.into_iter().chain(right)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn single_lane_road() {
        let road = Road::new(1);
        assert_eq!(road.closest_lane([100.0, 7.0], 0.0), 0);
        assert_eq!(road.side_lanes(0).count(), 0);
    }

    #[test]
    fn closest_lane_ties_go_to_lower_id() {
        let road = Road::new(4);
        assert_eq!(road.closest_lane([100.0, 2.0], 0.0), 0);
        assert_eq!(road.closest_lane([100.0, 2.0001], 0.3), 1);
        assert_eq!(road.closest_lane([100.0, 40.0], 0.0), 3);
        assert_eq!(road.closest_lane([100.0, -9.0], 0.0), 0);
    }

    #[test]
    fn on_lane_and_reachability_bounds() {
        let road = Road::new(4);
        assert!(road.on_lane(0, [-5.0, 2.0], 0.0));
        assert!(!road.on_lane(0, [10_005.0, 0.0], 0.0));
        assert!(!road.on_lane(0, [10.0, 2.1], 0.0));
        assert!(road.on_lane(0, [10.0, 2.9], 1.0));
        assert!(road.is_reachable_from(1, [0.0, 12.0]));
        assert!(!road.is_reachable_from(1, [-0.1, 4.0]));
        assert!(!road.is_reachable_from(0, [1.0, 8.01]));
    }

    #[test]
    fn side_lanes_left_first() {
        let road = Road::new(4);
        assert_eq!(road.side_lanes(0).collect::<Vec<_>>(), [1]);
        assert_eq!(road.side_lanes(2).collect::<Vec<_>>(), [1, 3]);
        assert_eq!(road.side_lanes(3).collect::<Vec<_>>(), [2]);
    }
}
