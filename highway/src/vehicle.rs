//! Vehicle state shared by the dynamics and the sensors.

/// Body length and width (spec §2, `Vehicle.LENGTH` / `Vehicle.WIDTH`).
pub const LENGTH: f64 = 5.0;
pub const WIDTH: f64 = 2.0;

/// Which behaviour drives a vehicle; the renderer colours by it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VehicleKind {
    /// The controlled `MDPVehicle`.
    Ego,
    /// An `IDMVehicle` of the traffic.
    Idm,
}

/// The state every observer reads. `road.vehicles[0]` is always the ego.
#[derive(Debug, Clone, PartialEq)]
pub struct Vehicle {
    pub kind: VehicleKind,
    /// Centre position [m], world frame (x along the road, y towards the right-hand lanes).
    pub position: [f64; 2],
    /// Heading [rad], not wrapped.
    pub heading: f64,
    /// Speed [m/s].
    pub speed: f64,
    pub crashed: bool,
}
