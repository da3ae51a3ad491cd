//! The traffic's behaviour (`highway_env/vehicle/behavior.py`, `IDMVehicle`; `highway_env/road/road.py`,
//! `Road.neighbour_vehicles`; docs/highway-v0.md §5): the front/rear neighbour search with HighwayEnv's
//! list-order tie rules, the IDM longitudinal model, and the MOBIL lane-change policy with its abort
//! rule. Decisions are taken one vehicle at a time in list order, each seeing the targets set before it.

use crate::numeric::{clip, not_zero};
use crate::road::Road;
use crate::vehicle::{Control, Driver, Vehicle, steering_control};

/// IDM parameters (`IDMVehicle.ACC_MAX`, `COMFORT_ACC_MAX`, `COMFORT_ACC_MIN`, `TIME_WANTED`).
const ACC_MAX: f64 = 6.0;
const COMFORT_ACC_MAX: f64 = 3.0;
const COMFORT_ACC_MIN: f64 = -5.0;
/// Jam distance 5 m + LENGTH (`IDMVehicle.DISTANCE_WANTED`).
const DISTANCE_WANTED: f64 = 10.0;
const TIME_WANTED: f64 = 1.5;
/// MOBIL parameters (`IDMVehicle.LANE_CHANGE_*`). `IDMVehicle.POLITENESS` is 0, so the followers' own
/// gains drop out of the criterion.
const LANE_CHANGE_MIN_ACC_GAIN: f64 = 0.2;
const LANE_CHANGE_MAX_BRAKING_IMPOSED: f64 = 2.0;
const LANE_CHANGE_DELAY: f64 = 1.0;
/// Neighbour candidates may sit up to 1 m beyond a lane's half width (`Road.neighbour_vehicles`,
/// `on_lane(margin=1)`).
const NEIGHBOUR_LANE_MARGIN: f64 = 1.0;
/// Vehicles slower than this do not consider lane changes (`IDMVehicle.change_lane_policy`).
const MIN_LANE_CHANGE_SPEED: f64 = 1.0;

/// The neighbour candidates of every lane (`on_lane(margin=1)`), in list order. Positions do not change
/// while vehicles decide, so one O(n·lanes) pass per sub-step serves every search of that sub-step.
#[derive(Debug, Clone, Default)]
pub(crate) struct LaneMembers {
    lanes: Vec<Vec<usize>>,
}

impl LaneMembers {
    /// Recomputes the members from the current positions, reusing the buffers.
    pub(crate) fn rebuild(&mut self, road: &Road, vehicles: &[Vehicle]) {
        self.lanes.resize_with(road.lanes_count, Vec::new);
        for (lane, members) in self.lanes.iter_mut().enumerate() {
            members.clear();
            // Room for every vehicle, so the buffers never grow again (allocation-free sub-steps).
            members.reserve(vehicles.len());
            members.extend(
                (0..vehicles.len())
                    .filter(|&j| road.on_lane(lane, vehicles[j].position, NEIGHBOUR_LANE_MARGIN)),
            );
        }
    }

    /// Indices of the vehicles on `lane`, in list order.
    fn on(&self, lane: usize) -> &[usize] {
        &self.lanes[lane]
    }
}

/// A read-only view of the scene for one vehicle's decision.
#[derive(Clone, Copy)]
pub(crate) struct Scene<'a> {
    pub vehicles: &'a [Vehicle],
    pub controls: &'a [Control],
    pub road: &'a Road,
    /// Must be rebuilt from `vehicles`' current positions.
    pub members: &'a LaneMembers,
}

/// The preceding and following vehicle of `me` on `lane` (indices into the scene).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Neighbours {
    pub front: Option<usize>,
    pub rear: Option<usize>,
}

impl Scene<'_> {
    /// `Road.neighbour_vehicles(me, lane)`: one scan of the lane's candidates in list order. Front: the
    /// smallest s_v >= s, later vehicles winning ties; rear: the largest s_v < s, earlier ones winning.
    pub(crate) fn neighbours(&self, me: usize, lane: usize) -> Neighbours {
        let s = self.vehicles[me].position[0];
        let mut front: Option<(usize, f64)> = None;
        let mut rear: Option<(usize, f64)> = None;
        for &j in self.members.on(lane) {
            if j == me {
                continue;
            }
            let s_v = self.vehicles[j].position[0];
            if s <= s_v && front.is_none_or(|(_, s_front)| s_v <= s_front) {
                front = Some((j, s_v));
            }
            if s_v < s && rear.is_none_or(|(_, s_rear)| s_v > s_rear) {
                rear = Some((j, s_v));
            }
        }
        Neighbours {
            front: front.map(|f| f.0),
            rear: rear.map(|r| r.0),
        }
    }

    /// `IDMVehicle.desired_gap(ego, front)`: d0 + v·T + v·Δv / (2·sqrt(a·b)), with Δv the closing speed
    /// projected on the ego's direction.
    pub(crate) fn desired_gap(&self, ego: usize, front: usize) -> f64 {
        let (e, f) = (&self.vehicles[ego], &self.vehicles[front]);
        let (ve, vf, dir) = (e.velocity(), f.velocity(), e.direction());
        let dv = (ve[0] - vf[0]) * dir[0] + (ve[1] - vf[1]) * dir[1];
        let ab = -COMFORT_ACC_MAX * COMFORT_ACC_MIN;
        DISTANCE_WANTED + e.speed * TIME_WANTED + e.speed * dv / (2.0 * ab.sqrt())
    }

    /// `IDMVehicle.acceleration(ego, front)` with the calling vehicle's exponent `delta`; 0 without an ego.
    pub(crate) fn idm(&self, delta: f64, ego: Option<usize>, front: Option<usize>) -> f64 {
        let Some(e) = ego else { return 0.0 };
        let v = &self.vehicles[e];
        let target = clip(self.controls[e].target_speed, 0.0, self.road.speed_limit);
        let mut a =
            COMFORT_ACC_MAX * (1.0 - (v.speed.max(0.0) / not_zero(target).abs()).powf(delta));
        if let Some(f) = front {
            let d = self.vehicles[f].position[0] - v.position[0];
            let ratio = self.desired_gap(e, f) / not_zero(d);
            a -= COMFORT_ACC_MAX * (ratio * ratio);
        }
        a
    }

    /// `IDMVehicle.mobil(lane)` for `me` (no route, POLITENESS 0): the new follower must not brake
    /// harder than 2 m/s², and `me` must gain at least 0.2 m/s².
    fn mobil(&self, me: usize, delta: f64, lane: usize) -> bool {
        let new = self.neighbours(me, lane);
        let new_following_pred_a = self.idm(delta, new.rear, Some(me));
        if new_following_pred_a < -LANE_CHANGE_MAX_BRAKING_IMPOSED {
            return false;
        }
        let old = self.neighbours(me, self.controls[me].lane);
        let self_pred_a = self.idm(delta, Some(me), new.front);
        let self_a = self.idm(delta, Some(me), old.front);
        self_pred_a - self_a >= LANE_CHANGE_MIN_ACC_GAIN
    }

    /// Abort rule of a lane change in progress: another controlled vehicle heading into the same
    /// target lane from elsewhere, less than the desired gap ahead, makes `me` return to its lane.
    fn lane_change_aborted(&self, me: usize, target_lane: usize) -> bool {
        let x = self.vehicles[me].position[0];
        self.controls.iter().enumerate().any(|(j, c)| {
            if j == me || c.lane == target_lane || c.target_lane != target_lane {
                return false;
            }
            let d = self.vehicles[j].position[0] - x;
            0.0 < d && d < self.desired_gap(me, j)
        })
    }

    /// `change_lane_policy` for `me`: returns the new (target lane, timer).
    fn change_lane_policy(&self, me: usize, delta: f64, timer: f64) -> (usize, f64) {
        let c = &self.controls[me];
        if c.lane != c.target_lane {
            let target = if self.lane_change_aborted(me, c.target_lane) {
                c.lane
            } else {
                c.target_lane
            };
            return (target, timer);
        }
        // `do_every(delay, timer)` is `delay < timer`; the timer is a finite sum of time steps.
        if timer <= LANE_CHANGE_DELAY {
            return (c.target_lane, timer);
        }
        let v = &self.vehicles[me];
        let mut target = c.target_lane;
        for lane in self.road.side_lanes(c.lane) {
            if !self.road.is_reachable_from(lane, v.position)
                || v.speed.abs() < MIN_LANE_CHANGE_SPEED
            {
                continue;
            }
            // Both sides are evaluated; the right one, evaluated last, wins when both pass.
            if self.mobil(me, delta, lane) {
                target = lane;
            }
        }
        (target, 0.0)
    }

    /// `IDMVehicle.act()` for `me` (docs/highway-v0.md §5): the updated control, or `None` when `me`
    /// is crashed (its stored command then stays and `clip_actions` overrides it).
    pub(crate) fn idm_decision(&self, me: usize, timer: f64, delta: f64) -> Option<Control> {
        if self.vehicles[me].crashed {
            return None;
        }
        let (target_lane, timer) = self.change_lane_policy(me, delta, timer);
        let mut c = self.controls[me];
        c.target_lane = target_lane;
        c.driver = Driver::Idm { timer, delta };
        c.command.steering = steering_control(&self.vehicles[me], target_lane, self.road);
        let mut acceleration = self.idm(delta, Some(me), self.neighbours(me, c.lane).front);
        if c.lane != target_lane {
            let toward = self.idm(delta, Some(me), self.neighbours(me, target_lane).front);
            acceleration = acceleration.min(toward);
        }
        c.command.acceleration = clip(acceleration, -ACC_MAX, ACC_MAX);
        Some(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::VehicleKind;

    fn idm_vehicle(x: f64, y: f64, speed: f64) -> Vehicle {
        Vehicle {
            kind: VehicleKind::Idm,
            position: [x, y],
            heading: 0.0,
            speed,
            crashed: false,
        }
    }

    fn controls_for(road: &Road, vehicles: &[Vehicle]) -> Vec<Control> {
        vehicles
            .iter()
            .map(|v| {
                let lane = road.closest_lane(v.position, v.heading);
                Control::new(
                    lane,
                    v.speed,
                    Driver::Idm {
                        timer: 0.0,
                        delta: 4.0,
                    },
                )
            })
            .collect()
    }

    fn members_for(road: &Road, vehicles: &[Vehicle]) -> LaneMembers {
        let mut members = LaneMembers::default();
        members.rebuild(road, vehicles);
        members
    }

    /// A road with `lanes` lanes and `vehicles` on it, IDM-driven, each in its closest lane (the
    /// caller may retarget `controls` before taking the [`Scene`]).
    struct Fixture<const N: usize> {
        road: Road,
        vehicles: [Vehicle; N],
        controls: Vec<Control>,
        members: LaneMembers,
    }

    impl<const N: usize> Fixture<N> {
        fn new(lanes: usize, vehicles: [Vehicle; N]) -> Self {
            let road = Road::new(lanes);
            let controls = controls_for(&road, &vehicles);
            let members = members_for(&road, &vehicles);
            Fixture {
                road,
                vehicles,
                controls,
                members,
            }
        }

        fn scene(&self) -> Scene<'_> {
            Scene {
                vehicles: &self.vehicles,
                controls: &self.controls,
                road: &self.road,
                members: &self.members,
            }
        }
    }

    #[test]
    fn alone_on_the_road() {
        let fx = Fixture::new(2, [idm_vehicle(0.0, 0.0, 20.0)]);
        let scene = fx.scene();
        assert_eq!(
            scene.neighbours(0, 0),
            Neighbours {
                front: None,
                rear: None
            }
        );
        // At its target speed and alone, IDM asks for no acceleration.
        assert_eq!(scene.idm(4.0, Some(0), None), 0.0);
        assert_eq!(scene.idm(4.0, None, Some(0)), 0.0);
    }

    #[test]
    fn neighbour_ties_follow_list_order() {
        // 1 and 2 tie ahead (later wins); 3 and 4 tie behind (earlier wins); 5 is in the other lane.
        let fx = Fixture::new(
            2,
            [
                idm_vehicle(50.0, 0.0, 20.0),
                idm_vehicle(60.0, 0.5, 20.0),
                idm_vehicle(60.0, -0.5, 20.0),
                idm_vehicle(40.0, 0.0, 20.0),
                idm_vehicle(40.0, 0.9, 20.0),
                idm_vehicle(55.0, 4.0, 20.0),
            ],
        );
        let scene = fx.scene();
        assert_eq!(
            scene.neighbours(0, 0),
            Neighbours {
                front: Some(2),
                rear: Some(3)
            }
        );
        assert_eq!(
            scene.neighbours(0, 1),
            Neighbours {
                front: Some(5),
                rear: None
            }
        );
    }

    #[test]
    fn neighbour_at_same_s_is_in_front() {
        let fx = Fixture::new(
            2,
            [idm_vehicle(50.0, 0.0, 20.0), idm_vehicle(50.0, 4.0, 20.0)],
        );
        let scene = fx.scene();
        assert_eq!(
            scene.neighbours(0, 1),
            Neighbours {
                front: Some(1),
                rear: None
            }
        );
    }

    #[test]
    fn close_leader_brakes_and_gap_grows_with_closing_speed() {
        let fx = Fixture::new(
            1,
            [idm_vehicle(0.0, 0.0, 20.0), idm_vehicle(15.0, 0.0, 10.0)],
        );
        let scene = fx.scene();
        // d* = 10 + 20·1.5 + 20·10/(2·sqrt(15)).
        let expected_gap = 10.0 + 30.0 + 200.0 / (2.0 * 15f64.sqrt());
        assert!((scene.desired_gap(0, 1) - expected_gap).abs() < 1e-12);
        let a = scene.idm(4.0, Some(0), Some(1));
        assert!((a - (-3.0 * (expected_gap / 15.0).powi(2))).abs() < 1e-12);
        let decided = scene.idm_decision(0, 0.0, 4.0).expect("not crashed");
        assert_eq!(decided.command.acceleration, -ACC_MAX);
    }

    #[test]
    fn blocked_vehicle_changes_to_free_lane_after_delay() {
        let fx = Fixture::new(
            2,
            [idm_vehicle(0.0, 0.0, 20.0), idm_vehicle(20.0, 0.0, 10.0)],
        );
        let scene = fx.scene();
        let early = scene.idm_decision(0, 0.5, 4.0).expect("not crashed");
        assert_eq!(early.target_lane, 0);
        let late = scene.idm_decision(0, 1.01, 4.0).expect("not crashed");
        assert_eq!(late.target_lane, 1);
        assert_eq!(
            late.driver,
            Driver::Idm {
                timer: 0.0,
                delta: 4.0
            }
        );
    }

    #[test]
    fn crashed_vehicle_takes_no_decision() {
        let mut fx = Fixture::new(1, [idm_vehicle(0.0, 0.0, 20.0)]);
        fx.vehicles[0].crashed = true;
        let scene = fx.scene();
        assert_eq!(scene.idm_decision(0, 2.0, 4.0), None);
    }

    #[test]
    fn lane_change_aborts_for_vehicle_merging_ahead() {
        // 0 changes from lane 0 to 1; 1, 10 m ahead, merges from lane 2 into lane 1 too.
        let mut fx = Fixture::new(
            3,
            [idm_vehicle(0.0, 0.0, 20.0), idm_vehicle(10.0, 8.0, 20.0)],
        );
        fx.controls[0].target_lane = 1;
        fx.controls[1].target_lane = 1;
        let scene = fx.scene();
        let decided = scene.idm_decision(0, 0.3, 4.0).expect("not crashed");
        assert_eq!(decided.target_lane, 0);
        assert_eq!(
            decided.driver,
            Driver::Idm {
                timer: 0.3,
                delta: 4.0
            }
        );
    }
}
