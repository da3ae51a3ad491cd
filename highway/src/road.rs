//! The straight multi-lane road of highway-v0 (spec §3): lane geometry and the closest-lane rule.

/// Lane width (highway-v0 spec §2, `AbstractLane.DEFAULT_WIDTH`).
pub const LANE_WIDTH: f64 = 4.0;
/// Length of every straight lane, starting at x = 0 (spec §2, `straight_road_network`).
pub const LANE_LENGTH: f64 = 10_000.0;

/// A straight road of `lanes_count` parallel lanes; lane `i` has its centre line at y = 4·i.
#[derive(Debug, Clone, PartialEq)]
pub struct Road {
    pub lanes_count: usize,
    pub speed_limit: f64,
}
