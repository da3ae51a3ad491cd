//! The ego's discrete meta-actions (`highway_env/envs/common/action.py`,
//! `DiscreteMetaAction.ACTIONS_ALL`; docs/highway-v0.md §4).

use std::fmt;

/// A meta-action of the ego, with HighwayEnv's indices.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Action {
    /// `LANE_LEFT`: target the next lane towards lane 0 (smaller y), if it exists and is reachable;
    /// on the leftmost lane the target lane stays.
    LaneLeft = 0,
    /// `IDLE`: keep the current target lane and target speed.
    Idle = 1,
    /// `LANE_RIGHT`: target the next lane towards the last lane (larger y), if it exists and is
    /// reachable.
    LaneRight = 2,
    /// `FASTER`: the target speed becomes the configured target speed one index above the current
    /// speed's index (`MDPVehicle.act`, `MDPVehicle.speed_to_index`), clipped to the last.
    Faster = 3,
    /// `SLOWER`: as `Faster`, one index below, clipped to the first.
    Slower = 4,
}

impl Action {
    /// All actions in index order.
    pub const ALL: [Action; 5] = [
        Action::LaneLeft,
        Action::Idle,
        Action::LaneRight,
        Action::Faster,
        Action::Slower,
    ];

    /// The action's index in `Discrete(5)`.
    pub fn index(self) -> usize {
        self as usize
    }

    /// HighwayEnv's name of the action ("LANE_LEFT", "IDLE", …).
    pub fn name(self) -> &'static str {
        match self {
            Action::LaneLeft => "LANE_LEFT",
            Action::Idle => "IDLE",
            Action::LaneRight => "LANE_RIGHT",
            Action::Faster => "FASTER",
            Action::Slower => "SLOWER",
        }
    }
}

impl fmt::Display for Action {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An action index outside `0..5`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "action index {0} is out of range: highway-v0 has 5 actions (0 LANE_LEFT, 1 IDLE, 2 LANE_RIGHT, 3 FASTER, 4 SLOWER)"
)]
pub struct InvalidAction(pub usize);

impl TryFrom<usize> for Action {
    type Error = InvalidAction;

    fn try_from(index: usize) -> Result<Self, Self::Error> {
        Action::ALL.get(index).copied().ok_or(InvalidAction(index))
    }
}

impl TryFrom<u8> for Action {
    type Error = InvalidAction;

    fn try_from(index: u8) -> Result<Self, Self::Error> {
        Action::try_from(usize::from(index))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_of_range_is_an_error() {
        assert_eq!(Action::try_from(5usize), Err(InvalidAction(5)));
        assert_eq!(Action::try_from(255u8), Err(InvalidAction(255)));
        assert!(InvalidAction(7).to_string().contains("7"));
    }

    #[test]
    fn indices_round_trip() {
        for (i, a) in Action::ALL.into_iter().enumerate() {
            assert_eq!(a.index(), i);
            assert_eq!(Action::try_from(i), Ok(a));
        }
        assert_eq!(Action::try_from(3u8), Ok(Action::Faster));
        assert_eq!(Action::LaneLeft.to_string(), "LANE_LEFT");
    }
}
