//! What every sensor shares: the error it reports, the checks on its inputs (buffer lengths, a
//! scene whose first vehicle is a finite ego) and small helpers on vehicles.

use crate::vehicle::{Vehicle, VehicleKind};

/// Why a sensor could not be built or could not observe a scene.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SensorError {
    /// The configuration is outside what the sensor supports.
    #[error("{sensor}: invalid configuration: {reason}")]
    InvalidConfig {
        /// The sensor that refused it: "grayscale", "lidar", "kinematics" or "pseudo-image".
        sensor: &'static str,
        /// Which parameter is out of range, usually with its value and the accepted range.
        reason: String,
    },
    /// The output (or input) buffer does not have the length the sensor needs.
    #[error("{sensor}: buffer holds {actual} values, expected {expected}")]
    BufferLength {
        /// The sensor that was called.
        sensor: &'static str,
        /// The sensor's `len()`: the number of values one observation has.
        expected: usize,
        /// The length of the slice the caller passed.
        actual: usize,
    },
    /// The vehicle slice is empty or does not start with the ego.
    #[error("{sensor}: the scene must start with the ego vehicle (vehicles[0].kind == Ego)")]
    MissingEgo {
        /// The sensor that was called.
        sensor: &'static str,
    },
    /// The scene or an input observation holds a value the sensor cannot use (NaN, infinity).
    #[error("{sensor}: invalid input: {reason}")]
    InvalidInput {
        /// The sensor that was called.
        sensor: &'static str,
        /// Which value is not finite: a vehicle or a LiDAR reading (by index), or the ego state.
        reason: String,
    },
}

/// Fails with [`SensorError::BufferLength`] unless `actual == expected`.
pub(crate) fn check_len(
    sensor: &'static str,
    expected: usize,
    actual: usize,
) -> Result<(), SensorError> {
    if actual == expected {
        Ok(())
    } else {
        Err(SensorError::BufferLength {
            sensor,
            expected,
            actual,
        })
    }
}

/// The ego of a scene, after checking that `vehicles[0]` is the ego and that every vehicle's state is
/// finite (a NaN position would otherwise turn into silent garbage pixels or rays).
pub(crate) fn scene_ego<'a>(
    sensor: &'static str,
    vehicles: &'a [Vehicle],
) -> Result<&'a Vehicle, SensorError> {
    let ego = vehicles
        .first()
        .filter(|v| v.kind == VehicleKind::Ego)
        .ok_or(SensorError::MissingEgo { sensor })?;
    if let Some((i, _)) = vehicles.iter().enumerate().find(|(_, v)| !is_finite(v)) {
        return Err(SensorError::InvalidInput {
            sensor,
            reason: format!("vehicle {i} has a non-finite position, heading or speed"),
        });
    }
    Ok(ego)
}

fn is_finite(v: &Vehicle) -> bool {
    v.position[0].is_finite()
        && v.position[1].is_finite()
        && v.heading.is_finite()
        && v.speed.is_finite()
}

/// Velocity without slip, `speed · (cos h, sin h)` (`Vehicle.velocity`).
pub(crate) fn velocity(v: &Vehicle) -> [f64; 2] {
    [v.speed * v.heading.cos(), v.speed * v.heading.sin()]
}

/// Shorthand for an [`SensorError::InvalidConfig`].
pub(crate) fn invalid_config(sensor: &'static str, reason: impl Into<String>) -> SensorError {
    SensorError::InvalidConfig {
        sensor,
        reason: reason.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vehicle(kind: VehicleKind, x: f64) -> Vehicle {
        Vehicle {
            kind,
            position: [x, 0.0],
            heading: 0.0,
            speed: 20.0,
            crashed: false,
        }
    }

    #[test]
    fn empty_scene_has_no_ego() {
        assert_eq!(
            scene_ego("t", &[]),
            Err(SensorError::MissingEgo { sensor: "t" })
        );
    }

    #[test]
    fn first_vehicle_must_be_the_ego() {
        let scene = [
            vehicle(VehicleKind::Idm, 0.0),
            vehicle(VehicleKind::Ego, 1.0),
        ];
        assert_eq!(
            scene_ego("t", &scene),
            Err(SensorError::MissingEgo { sensor: "t" })
        );
    }

    #[test]
    fn non_finite_state_is_rejected() {
        let scene = [
            vehicle(VehicleKind::Ego, 0.0),
            vehicle(VehicleKind::Idm, f64::NAN),
        ];
        assert!(matches!(
            scene_ego("t", &scene),
            Err(SensorError::InvalidInput { .. })
        ));
    }

    #[test]
    fn valid_scene_returns_the_ego() {
        let scene = [
            vehicle(VehicleKind::Ego, 3.0),
            vehicle(VehicleKind::Idm, 1.0),
        ];
        assert_eq!(scene_ego("t", &scene).map(|v| v.position[0]), Ok(3.0));
    }

    #[test]
    fn buffer_length_mismatch_is_reported() {
        assert_eq!(check_len("t", 4, 4), Ok(()));
        assert_eq!(
            check_len("t", 4, 3),
            Err(SensorError::BufferLength {
                sensor: "t",
                expected: 4,
                actual: 3
            })
        );
    }
}
