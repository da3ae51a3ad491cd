//! Vehicles of highway-v0: the body every observer reads ([`Vehicle`]), the control state the dynamics
//! keep next to it ([`Control`]), the kinematic bicycle step (`highway_env/vehicle/kinematics.py`,
//! `Vehicle.step`), the `ControlledVehicle` steering/speed controllers and the ego's `MDPVehicle`
//! meta-actions (`highway_env/vehicle/controller.py`); docs/highway-v0.md §3 and §4.

use std::f64::consts::PI;

use crate::numeric::{clip, not_zero, wrap_to_pi};
use crate::road::Road;

/// Body length [m], along the heading (`Vehicle.LENGTH`).
pub const LENGTH: f64 = 5.0;
/// Body width [m], across the heading (`Vehicle.WIDTH`).
pub const WIDTH: f64 = 2.0;
/// Speed bounds of `clip_actions` (`Vehicle.MAX_SPEED` / `MIN_SPEED`).
const MAX_SPEED: f64 = 40.0;
const MIN_SPEED: f64 = -40.0;
/// Controller time constants (`ControlledVehicle.TAU_ACC`, `TAU_HEADING`, `TAU_LATERAL`).
const TAU_ACC: f64 = 0.6;
const TAU_HEADING: f64 = 0.2;
const TAU_LATERAL: f64 = 0.6;
/// Steering limit (`ControlledVehicle.MAX_STEERING_ANGLE`).
pub(crate) const MAX_STEERING_ANGLE: f64 = PI / 3.0;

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
    /// Whether this is the ego or a traffic vehicle.
    pub kind: VehicleKind,
    /// Centre position [m], world frame (x along the road, y towards the right-hand lanes).
    pub position: [f64; 2],
    /// Heading [rad], not wrapped.
    pub heading: f64,
    /// Speed [m/s].
    pub speed: f64,
    /// Set by a collision (`Vehicle.crashed`) and never cleared: a crashed vehicle brakes to a stop
    /// with zero steering (`Vehicle.clip_actions`).
    pub crashed: bool,
}

impl Vehicle {
    /// `direction` = (cos h, sin h).
    pub fn direction(&self) -> [f64; 2] {
        let (s, c) = self.heading.sin_cos();
        [c, s]
    }

    /// `velocity` = speed · direction (no slip angle, as `RoadObject.velocity`).
    pub fn velocity(&self) -> [f64; 2] {
        let [c, s] = self.direction();
        [self.speed * c, self.speed * s]
    }

    /// The body rectangle's corners (−L/2,−W/2), (−L/2,+W/2), (+L/2,+W/2), (+L/2,−W/2), rotated by the
    /// heading and translated to the position (`RoadObject.polygon` without the repeated first corner).
    pub fn corners(&self) -> [[f64; 2]; 4] {
        let [c, s] = self.direction();
        let (l, w) = (LENGTH / 2.0, WIDTH / 2.0);
        [[-l, -w], [-l, w], [l, w], [l, -w]].map(|[px, py]| {
            [
                c * px + -s * py + self.position[0],
                s * px + c * py + self.position[1],
            ]
        })
    }
}

/// A low-level command (`Vehicle.action`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    /// Front-wheel angle [rad].
    pub steering: f64,
    /// Longitudinal acceleration [m/s²].
    pub acceleration: f64,
}

/// What differs between the ego and the traffic.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Driver {
    /// `MDPVehicle`: index into the configured target speeds.
    Mdp {
        /// Index into the env's `target_speeds` of the speed the ego aims at
        /// (`MDPVehicle.speed_index`).
        speed_index: usize,
    },
    /// `IDMVehicle`: lane-change timer [s] and the randomised IDM exponent DELTA.
    Idm {
        /// Time since the last lane-change decision [s] (`IDMVehicle.timer`); the vehicle
        /// considers a lane change once it exceeds `LANE_CHANGE_DELAY` (1 s).
        timer: f64,
        /// The IDM acceleration exponent, drawn per vehicle from [3.5, 4.5] at spawn
        /// (`IDMVehicle.randomize_behavior`).
        delta: f64,
    },
}

/// The dynamics state HighwayEnv keeps on a vehicle besides its body: lanes, targets, the stored
/// command and a pending collision impact.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Control {
    /// Closest lane, recomputed after every step (`lane_index`).
    pub lane: usize,
    /// Lane the steering controller follows (`target_lane_index`).
    pub target_lane: usize,
    /// Speed the speed controller (or IDM) aims at [m/s].
    pub target_speed: f64,
    /// The command applied by the next step.
    pub command: Command,
    /// Displacement to apply at the next step, set by a predicted collision (docs/highway-v0.md §8).
    pub impact: Option<[f64; 2]>,
    /// The ego's or the traffic's own decision state.
    pub driver: Driver,
}

impl Control {
    /// A vehicle at rest in its lane: target lane = current lane, zero command, no impact.
    pub fn new(lane: usize, target_speed: f64, driver: Driver) -> Self {
        Self {
            lane,
            target_lane: lane,
            target_speed,
            command: Command::default(),
            impact: None,
            driver,
        }
    }
}

/// `Vehicle.clip_actions`: a crashed vehicle brakes to a stop with straight wheels; the acceleration
/// may not push the speed beyond ±40 m/s. The clipped command is stored back, as in HighwayEnv.
fn clip_command(v: &Vehicle, command: &mut Command) {
    if v.crashed {
        command.steering = 0.0;
        command.acceleration = -v.speed;
    }
    if v.speed > MAX_SPEED {
        command.acceleration = command.acceleration.min(1.0 * (MAX_SPEED - v.speed));
    } else if v.speed < MIN_SPEED {
        command.acceleration = command.acceleration.max(1.0 * (MIN_SPEED - v.speed));
    }
}

/// `Vehicle.step(dt)` (docs/highway-v0.md §3), including `IDMVehicle`'s timer and the closest-lane
/// update.
pub fn step(v: &mut Vehicle, c: &mut Control, road: &Road, dt: f64) {
    if let Driver::Idm { timer, .. } = &mut c.driver {
        *timer += dt;
    }
    clip_command(v, &mut c.command);
    let beta = (0.5 * c.command.steering.tan()).atan();
    let (sin_hb, cos_hb) = (v.heading + beta).sin_cos();
    v.position[0] += v.speed * cos_hb * dt;
    v.position[1] += v.speed * sin_hb * dt;
    if let Some(impact) = c.impact.take() {
        v.position[0] += impact[0];
        v.position[1] += impact[1];
        v.crashed = true;
    }
    v.heading += v.speed * beta.sin() / (LENGTH / 2.0) * dt;
    v.speed += c.command.acceleration * dt;
    c.lane = road.closest_lane(v.position, v.heading);
}

/// `ControlledVehicle.steering_control(target_lane)` (docs/highway-v0.md §3): lateral P → heading
/// reference → heading P → slip angle → steering, clipped to ±π/3.
pub fn steering_control(v: &Vehicle, target_lane: usize, road: &Road) -> f64 {
    let kp_lateral = 1.0 / TAU_LATERAL;
    let kp_heading = 1.0 / TAU_HEADING;
    let (_, r) = road.local_coordinates(target_lane, v.position);
    // Straight lanes: the heading at the pursuit point (s + speed·TAU_PURSUIT) is 0.
    let lane_future_heading = 0.0;
    let lateral_speed_command = -kp_lateral * r;
    let heading_command = clip(lateral_speed_command / not_zero(v.speed), -1.0, 1.0).asin();
    let heading_ref = lane_future_heading + clip(heading_command, -PI / 4.0, PI / 4.0);
    let heading_rate_command = kp_heading * wrap_to_pi(heading_ref - v.heading);
    let slip_angle = clip(
        LENGTH / 2.0 / not_zero(v.speed) * heading_rate_command,
        -1.0,
        1.0,
    )
    .asin();
    let steering = (2.0 * slip_angle.tan()).atan();
    clip(steering, -MAX_STEERING_ANGLE, MAX_STEERING_ANGLE)
}

/// `ControlledVehicle.speed_control(v*)` = KP_A·(v* − speed), not clipped.
pub fn speed_control(v: &Vehicle, target_speed: f64) -> f64 {
    (1.0 / TAU_ACC) * (target_speed - v.speed)
}

/// `ControlledVehicle.act(None)`: both controllers toward the current targets, stored as the command.
pub fn follow_targets(v: &Vehicle, c: &mut Control, road: &Road) {
    c.command = Command {
        steering: steering_control(v, c.target_lane, road),
        acceleration: speed_control(v, c.target_speed),
    };
}

/// `MDPVehicle.speed_to_index(v)`: clip(round_half_even((v − v₀)/(v_last − v₀)·(n − 1)), 0, n − 1).
pub fn speed_to_index(target_speeds: &[f64], speed: f64) -> usize {
    let (first, last) = (target_speeds[0], target_speeds[target_speeds.len() - 1]);
    let top = (target_speeds.len() - 1) as f64;
    let x = (speed - first) / (last - first);
    // numpy rounds half to even (`MDPVehicle.speed_to_index`); a NaN speed maps to the lowest index.
    clip((x * top).round_ties_even(), 0.0, top) as usize
}

/// A meta-action's lateral intent, resolved against the road.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum LaneShift {
    Left,
    Right,
}

/// `ControlledVehicle.act(LANE_LEFT/LANE_RIGHT)`: shift the **target** lane by one, clipped to the
/// road, if the candidate is reachable from the current position; then run the controllers.
pub(crate) fn shift_target_lane(v: &Vehicle, c: &mut Control, road: &Road, shift: LaneShift) {
    let last = road.lanes_count - 1;
    let candidate = match shift {
        LaneShift::Left => c.target_lane.saturating_sub(1),
        LaneShift::Right => (c.target_lane + 1).min(last),
    };
    if road.is_reachable_from(candidate, v.position) {
        c.target_lane = candidate;
    }
    follow_targets(v, c, road);
}

/// `MDPVehicle.act(FASTER/SLOWER)`: the speed index moves by one from the index of the **current**
/// speed, clipped; the target speed follows; then the controllers run.
pub(crate) fn shift_speed(
    v: &Vehicle,
    c: &mut Control,
    road: &Road,
    target_speeds: &[f64],
    faster: bool,
) {
    let current = speed_to_index(target_speeds, v.speed);
    let index = if faster {
        (current + 1).min(target_speeds.len() - 1)
    } else {
        current.saturating_sub(1)
    };
    c.driver = Driver::Mdp { speed_index: index };
    c.target_speed = target_speeds[index];
    follow_targets(v, c, road);
}

#[cfg(test)]
mod tests {
    use super::*;

    const SPEEDS: [f64; 3] = [20.0, 25.0, 30.0];

    fn ego(position: [f64; 2], speed: f64) -> Vehicle {
        Vehicle {
            kind: VehicleKind::Ego,
            position,
            heading: 0.0,
            speed,
            crashed: false,
        }
    }

    #[test]
    fn speed_to_index_rounds_half_to_even() {
        assert_eq!(speed_to_index(&SPEEDS, 22.5), 0);
        assert_eq!(speed_to_index(&SPEEDS, 27.5), 2);
        assert_eq!(speed_to_index(&SPEEDS, 22.6), 1);
        assert_eq!(speed_to_index(&SPEEDS, -100.0), 0);
        assert_eq!(speed_to_index(&SPEEDS, 100.0), 2);
        assert_eq!(speed_to_index(&SPEEDS, 25.0), 1);
    }

    #[test]
    fn crashed_vehicle_brakes_exponentially() {
        let road = Road::new(4);
        let mut v = ego([0.0, 4.0], 10.0);
        v.crashed = true;
        let mut c = Control::new(1, 25.0, Driver::Mdp { speed_index: 1 });
        c.command = Command {
            steering: 0.3,
            acceleration: 5.0,
        };
        step(&mut v, &mut c, &road, 0.1);
        assert_eq!(
            c.command,
            Command {
                steering: 0.0,
                acceleration: -10.0
            }
        );
        assert_eq!(v.speed, 9.0);
        assert_eq!(v.position, [1.0, 4.0]);
        assert_eq!(v.heading, 0.0);
    }

    #[test]
    fn acceleration_is_capped_above_max_speed() {
        let road = Road::new(4);
        let mut v = ego([0.0, 0.0], 41.0);
        let mut c = Control::new(0, 25.0, Driver::Mdp { speed_index: 1 });
        c.command.acceleration = 3.0;
        step(&mut v, &mut c, &road, 1.0);
        assert_eq!(c.command.acceleration, -1.0);
    }

    #[test]
    fn impact_applies_once_and_crashes() {
        let road = Road::new(4);
        let mut v = ego([0.0, 0.0], 0.0);
        let mut c = Control::new(0, 0.0, Driver::Mdp { speed_index: 0 });
        c.impact = Some([0.5, -0.25]);
        step(&mut v, &mut c, &road, 0.1);
        assert_eq!(v.position, [0.5, -0.25]);
        assert!(v.crashed);
        assert_eq!(c.impact, None);
    }

    #[test]
    fn idm_timer_advances() {
        let road = Road::new(4);
        let mut v = ego([0.0, 0.0], 20.0);
        v.kind = VehicleKind::Idm;
        let mut c = Control::new(
            0,
            20.0,
            Driver::Idm {
                timer: 0.25,
                delta: 4.0,
            },
        );
        step(&mut v, &mut c, &road, 0.5);
        assert_eq!(
            c.driver,
            Driver::Idm {
                timer: 0.75,
                delta: 4.0
            }
        );
    }

    #[test]
    fn steering_points_toward_target_lane() {
        let road = Road::new(4);
        let v = ego([0.0, 12.0], 25.0);
        assert_eq!(steering_control(&v, 3, &road), 0.0);
        // Lane 2 is at smaller y: the vehicle steers to negative heading.
        assert!(steering_control(&v, 2, &road) < 0.0);
        assert!(steering_control(&v, 2, &road) >= -MAX_STEERING_ANGLE);
    }

    #[test]
    fn lane_shift_clips_at_road_edges() {
        let road = Road::new(4);
        let v = ego([100.0, 0.0], 25.0);
        let mut c = Control::new(0, 25.0, Driver::Mdp { speed_index: 1 });
        shift_target_lane(&v, &mut c, &road, LaneShift::Left);
        assert_eq!(c.target_lane, 0);
        shift_target_lane(&v, &mut c, &road, LaneShift::Right);
        shift_target_lane(&v, &mut c, &road, LaneShift::Right);
        assert_eq!(c.target_lane, 2);
        // Lane 3 (y = 12) is 12 m away: not reachable (limit 8 m).
        shift_target_lane(&v, &mut c, &road, LaneShift::Right);
        assert_eq!(c.target_lane, 2);
    }

    #[test]
    fn faster_uses_current_speed() {
        let road = Road::new(4);
        let v = ego([100.0, 0.0], 21.0);
        let mut c = Control::new(0, 30.0, Driver::Mdp { speed_index: 2 });
        shift_speed(&v, &mut c, &road, &SPEEDS, true);
        assert_eq!(c.driver, Driver::Mdp { speed_index: 1 });
        assert_eq!(c.target_speed, 25.0);
        shift_speed(&v, &mut c, &road, &SPEEDS, false);
        assert_eq!(c.target_speed, 20.0);
    }
}
