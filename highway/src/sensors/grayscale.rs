//! HighwayEnv's `GrayscaleObservation` (the bird's-eye view), pixel-exact to highway-env 1.12.1 with
//! pygame-ce 2.5.8 given the same state (`highway_env/envs/common/observation.py`,
//! `GrayscaleObservation`; docs/highway-v0.md §10.1).
//!
//! A frame is `W × H` grey levels in HighwayEnv's `[x, y]` layout: index `x * H + y`, the first axis
//! along the road, world +y (towards the right-hand lanes) down the picture, the ego centred at
//! `centering_position`. Drawing follows HighwayEnv exactly: fill with the road grey, the lane markings
//! of every lane (1-px lines, stripes 3 m every 4.33 m), then every vehicle in `road.vehicles` order as a
//! sprite (body, headlights, outline) rotated with pygame-ce's fixed-point rotation (headings under 2°
//! are drawn unrotated) and blitted at a truncated position. Greys come from the palette lookup of
//! docs/highway-v0.md §10.1 (the RGB → grey conversion of the reference numpy build, white → 254).

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use super::input::{SensorError, check_len, invalid_config, scene_ego};
use super::sprite::{Canvas, Sprite, blit_rotated, pix};
use crate::road::{LANE_LENGTH, LANE_WIDTH, Road};
use crate::vehicle::{Vehicle, VehicleKind};

const SENSOR: &str = "grayscale";

/// Pixels per metre when the observation config gives none: the env's `scaling`
/// (`AbstractEnv.default_config`).
pub const HIGHWAY_SCALING: f64 = 5.5;
/// Ego position on the picture when the observation config gives none: the env's
/// `centering_position` (`AbstractEnv.default_config`).
pub const HIGHWAY_CENTERING: [f64; 2] = [0.3, 0.5];
/// Largest supported picture side in pixels (a sanity bound, not a HighwayEnv limit).
pub const MAX_SIDE: usize = 4096;
/// Smallest supported scaling (px/m), the coarsest view checked against HighwayEnv (a sanity bound).
pub const MIN_SCALING: f64 = 0.1;
/// Largest supported frame stack (a sanity bound, not a HighwayEnv limit).
pub const MAX_STACK: usize = 64;

/// Road and off-road grey, RGB (100,100,100) (`WorldSurface.GREY`; palette of docs/highway-v0.md §10.1).
const ROAD_GREY: u8 = 100;
/// Lane-marking grey, RGB (255,255,255) → 254 (`WorldSurface.WHITE`; docs/highway-v0.md §10.1).
const MARKING_GREY: u8 = 254;
/// (body, headlight) greys: ego green (50,200,0)/(73,255,0), IDM blue (100,200,255)/(147,255,255),
/// crashed red (255,100,100)/(255,147,147) (`VehicleGraphics`, `lighten`; docs/highway-v0.md §10.1).
const EGO_GREYS: (u8, u8) = (132, 171);
const IDM_GREYS: (u8, u8) = (176, 222);
const CRASHED_GREYS: (u8, u8) = (146, 179);
/// `LaneGraphics.STRIPE_SPACING` / `STRIPE_LENGTH` / `STRIPE_WIDTH` (m) (`highway_env/road/graphics.py`).
const STRIPE_SPACING: f64 = 4.33;
const STRIPE_LENGTH: f64 = 3.0;
const STRIPE_WIDTH: f64 = 0.3;
/// `WorldSurface.is_visible` margin (px): vehicles further off-picture are skipped.
const VISIBILITY_MARGIN: i64 = 50;
/// Headings at most this large are drawn unrotated (`VehicleGraphics.display`, 2°).
const NO_ROTATION_HEADING: f64 = 2.0 * PI / 180.0;

/// Geometry of the grey picture (HighwayEnv's `GrayscaleObservation` config keys).
///
/// `observation_shape` is required, as in HighwayEnv; `scaling` and `centering_position` default to
/// the env's values (5.5 px/m, [0.3, 0.5]) exactly as HighwayEnv falls back to them, and `stack_size`
/// defaults to 1. The RGB weights are fixed at HighwayEnv's [0.299, 0.587, 0.114] (the palette lookup).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GrayscaleConfig {
    /// Picture size (W, H) in pixels: W along the road (first output axis), H across it.
    pub observation_shape: [usize; 2],
    /// Pixels per metre, in [MIN_SCALING, 20/3) (lane markings stay 1 px wide).
    #[serde(default = "default_scaling")]
    pub scaling: f64,
    /// Ego position as a fraction of (W, H).
    #[serde(default = "default_centering")]
    pub centering_position: [f64; 2],
    /// Number of stacked frames (oldest first).
    #[serde(default = "default_stack_size")]
    pub stack_size: usize,
}

fn default_scaling() -> f64 {
    HIGHWAY_SCALING
}

fn default_centering() -> [f64; 2] {
    HIGHWAY_CENTERING
}

fn default_stack_size() -> usize {
    1
}

impl GrayscaleConfig {
    /// The paper preset: 128 × 128 px, 2 px/m (a 64 m × 64 m view), ego centred, one frame
    /// (docs/highway-v0.md §10.1).
    pub fn paper() -> Self {
        Self {
            observation_shape: [128, 128],
            scaling: 2.0,
            centering_position: [0.5, 0.5],
            stack_size: 1,
        }
    }

    fn validate(&self) -> Result<(), SensorError> {
        let [w, h] = self.observation_shape;
        if !(1..=MAX_SIDE).contains(&w) || !(1..=MAX_SIDE).contains(&h) {
            return Err(invalid_config(
                SENSOR,
                format!("observation_shape {w}x{h} outside 1..={MAX_SIDE}"),
            ));
        }
        if !(1..=MAX_STACK).contains(&self.stack_size) {
            return Err(invalid_config(
                SENSOR,
                format!("stack_size {} outside 1..={MAX_STACK}", self.stack_size),
            ));
        }
        // From 20/3 px/m the lane markings become 2 px wide, whose pygame line rasterisation is not
        // reproduced here; below MIN_SCALING the stripe count explodes for no visible change.
        let s = self.scaling;
        if !s.is_finite() || s < MIN_SCALING || pix(STRIPE_WIDTH, s) > 1 {
            return Err(invalid_config(
                SENSOR,
                format!("scaling {s} outside [{MIN_SCALING}, 20/3) px/m"),
            ));
        }
        if !self.centering_position.iter().all(|c| c.is_finite()) {
            return Err(invalid_config(SENSOR, "centering_position must be finite"));
        }
        Ok(())
    }
}

/// Renders HighwayEnv grey frames. Built once per configuration; `render` is allocation-free.
#[derive(Debug, Clone)]
pub struct GrayscaleSensor {
    config: GrayscaleConfig,
    /// `LaneGraphics.display`: int(2·(W+H) / (STRIPE_SPACING·scaling)).
    stripes_count: i64,
    ego: Sprite,
    idm: Sprite,
    crashed: Sprite,
}

impl GrayscaleSensor {
    /// Validates `config` and precomputes the three vehicle sprites.
    pub fn new(config: GrayscaleConfig) -> Result<Self, SensorError> {
        config.validate()?;
        let [w, h] = config.observation_shape;
        let s = config.scaling;
        let sprite = |(body, light): (u8, u8)| Sprite::vehicle(body, light, s);
        Ok(Self {
            stripes_count: ((2 * (w + h)) as f64 / (STRIPE_SPACING * s)) as i64,
            ego: sprite(EGO_GREYS),
            idm: sprite(IDM_GREYS),
            crashed: sprite(CRASHED_GREYS),
            config,
        })
    }

    /// The validated configuration.
    pub fn config(&self) -> &GrayscaleConfig {
        &self.config
    }

    /// Length of the whole observation: `stack_size · W · H` bytes, `[k][x][y]` (oldest frame first).
    pub fn len(&self) -> usize {
        self.config.stack_size * self.frame_len()
    }

    /// Always false: a valid configuration has at least one pixel.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Length of one frame: `W · H` bytes, `[x][y]`.
    pub fn frame_len(&self) -> usize {
        self.config.observation_shape[0] * self.config.observation_shape[1]
    }

    /// HighwayEnv's `observe()`: shifts the stack in `out` one frame towards the front (dropping the
    /// oldest) and renders the scene into the last frame. `out` is the stack itself: keep it between
    /// steps and zero it at reset, as HighwayEnv does. With `stack_size` 1 this is just a render.
    ///
    /// Errors: `out.len() != len()`, no ego at `vehicles[0]`, or a non-finite vehicle state.
    pub fn render(
        &self,
        road: &Road,
        vehicles: &[Vehicle],
        out: &mut [u8],
    ) -> Result<(), SensorError> {
        check_len(SENSOR, self.len(), out.len())?;
        let frame = self.frame_len();
        out.copy_within(frame.., 0);
        let last = out.len() - frame;
        self.render_frame(road, vehicles, &mut out[last..])
    }

    /// Renders one frame of the scene into `frame` (`W · H` bytes, `[x][y]`).
    ///
    /// Errors: `frame.len() != frame_len()`, no ego at `vehicles[0]`, or a non-finite vehicle state.
    pub fn render_frame(
        &self,
        road: &Road,
        vehicles: &[Vehicle],
        frame: &mut [u8],
    ) -> Result<(), SensorError> {
        check_len(SENSOR, self.frame_len(), frame.len())?;
        let ego = scene_ego(SENSOR, vehicles)?;
        frame.fill(ROAD_GREY);
        let [width, height] = self.config.observation_shape;
        let mut canvas = Canvas {
            pixels: frame,
            width,
            height,
        };
        let origin = self.camera_origin(ego);
        self.draw_lanes(&mut canvas, road, origin);
        for v in vehicles {
            self.draw_vehicle(&mut canvas, v, origin);
        }
        Ok(())
    }

    /// `WorldSurface.move_display_window_to(ego)`: world position of pixel (0, 0).
    fn camera_origin(&self, ego: &Vehicle) -> [f64; 2] {
        let [w, h] = self.config.observation_shape;
        let [cx, cy] = self.config.centering_position;
        let s = self.config.scaling;
        [
            ego.position[0] - cx * w as f64 / s,
            ego.position[1] - cy * h as f64 / s,
        ]
    }

    fn pos2pix(&self, origin: [f64; 2], x: f64, y: f64) -> [i64; 2] {
        let s = self.config.scaling;
        [pix(x - origin[0], s), pix(y - origin[1], s)]
    }

    /// `LaneGraphics.display` for every lane of `straight_road_network` (docs/highway-v0.md §2, §10.1).
    fn draw_lanes(&self, canvas: &mut Canvas<'_>, road: &Road, origin: [f64; 2]) {
        // The stripes start at a multiple of the spacing behind the camera; int() then Python's
        // float floor division, as LaneGraphics computes it.
        let s0 = (python_floor_div(origin[0].trunc(), STRIPE_SPACING)
            - (self.stripes_count / 2) as f64)
            * STRIPE_SPACING;
        for lane in 0..road.lanes_count {
            let centre = lane as f64 * LANE_WIDTH;
            for (side, line) in line_types(lane, road.lanes_count).into_iter().enumerate() {
                let y = centre + (side as f64 - 0.5) * LANE_WIDTH;
                let row = pix(y - origin[1], self.config.scaling);
                // A line off the picture draws nothing; skipping it keeps the cost independent of
                // the number of lanes.
                if !(0..canvas.height as i64).contains(&row) {
                    continue;
                }
                match line {
                    Line::None => {}
                    Line::Striped => {
                        for k in 0..self.stripes_count {
                            let start = s0 + k as f64 * STRIPE_SPACING;
                            self.draw_stripe(canvas, origin[0], start, start + STRIPE_LENGTH, row);
                        }
                    }
                    Line::Continuous => {
                        let end = s0 + self.stripes_count as f64 * STRIPE_SPACING + STRIPE_LENGTH;
                        self.draw_stripe(canvas, origin[0], s0, end, row);
                    }
                }
            }
        }
    }

    /// `LaneGraphics.draw_stripes` for one stripe on picture row `row`: clipped to the lane, skipped
    /// when shorter than half a stripe, then a horizontal 1-px `pygame.draw.line` (both ends
    /// inclusive). `origin_x` is the camera origin's x.
    fn draw_stripe(&self, canvas: &mut Canvas<'_>, origin_x: f64, start: f64, end: f64, row: i64) {
        let (start, end) = (start.clamp(0.0, LANE_LENGTH), end.clamp(0.0, LANE_LENGTH));
        if (start - end).abs() <= 0.5 * STRIPE_LENGTH {
            return;
        }
        let s = self.config.scaling;
        let (xa, xb) = (pix(start - origin_x, s), pix(end - origin_x, s));
        let (w, h) = (canvas.width as i64, canvas.height as i64);
        let (lo, hi) = (xa.min(xb).max(0), xa.max(xb).min(w - 1));
        for x in lo..=hi {
            canvas.pixels[(x * h + row) as usize] = MARKING_GREY;
        }
    }

    /// `VehicleGraphics.display`: visibility test, colour, rotation and blit (docs/highway-v0.md §10.1).
    fn draw_vehicle(&self, canvas: &mut Canvas<'_>, v: &Vehicle, origin: [f64; 2]) {
        let [px, py] = self.pos2pix(origin, v.position[0], v.position[1]);
        let (w, h) = (canvas.width as i64, canvas.height as i64);
        let visible = -VISIBILITY_MARGIN < px
            && px < w + VISIBILITY_MARGIN
            && -VISIBILITY_MARGIN < py
            && py < h + VISIBILITY_MARGIN;
        if !visible {
            return;
        }
        let sprite = match (v.crashed, v.kind) {
            (true, _) => &self.crashed,
            (false, VehicleKind::Idm) => &self.idm,
            (false, VehicleKind::Ego) => &self.ego,
        };
        let heading = if v.heading.abs() > NO_ROTATION_HEADING {
            v.heading
        } else {
            0.0
        };
        // np.rad2deg(-h) = -h · (180/π).
        let angle = -heading * (180.0 / PI);
        blit_rotated(canvas, sprite, [px, py], angle);
    }
}

/// The line painted on each side (left = smaller y, right) of a lane of `straight_road_network`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Line {
    None,
    Striped,
    Continuous,
}

/// Line types of lane `lane` of `count` (`RoadNetwork.straight_road_network`): continuous outer edges,
/// striped between lanes.
fn line_types(lane: usize, count: usize) -> [Line; 2] {
    let left = if lane == 0 {
        Line::Continuous
    } else {
        Line::Striped
    };
    let right = if lane + 1 == count {
        Line::Continuous
    } else {
        Line::None
    };
    [left, right]
}

/// Python's `float // float` (CPython `_float_div_mod`): floor of the exact quotient, computed from
/// fmod so it can differ from `(a / b).floor()` in the last place.
fn python_floor_div(a: f64, b: f64) -> f64 {
    let m = a % b;
    let mut div = (a - m) / b;
    if m != 0.0 && ((b < 0.0) != (m < 0.0)) {
        div -= 1.0;
    }
    if div == 0.0 {
        return 0.0_f64.copysign(a / b);
    }
    let mut floor = div.floor();
    if div - floor > 0.5 {
        floor += 1.0;
    }
    floor
}

#[cfg(test)]
mod tests {
    use super::*;

    fn road() -> Road {
        Road {
            lanes_count: 4,
            speed_limit: 30.0,
        }
    }

    fn ego_at(x: f64, y: f64) -> Vehicle {
        Vehicle {
            kind: VehicleKind::Ego,
            position: [x, y],
            heading: 0.0,
            speed: 25.0,
            crashed: false,
        }
    }

    fn sensor() -> GrayscaleSensor {
        GrayscaleSensor::new(GrayscaleConfig::paper()).expect("paper preset is valid")
    }

    fn at(frame: &[u8], x: usize, y: usize) -> u8 {
        frame[x * 128 + y]
    }

    #[test]
    fn python_floor_div_matches_cpython() {
        assert_eq!(python_floor_div(145.0, 4.33), 33.0);
        assert_eq!(python_floor_div(-1.0, 4.33), -1.0);
        assert_eq!(python_floor_div(0.0, 4.33), 0.0);
        assert!(python_floor_div(-0.0, 4.33).is_sign_negative());
        assert_eq!(python_floor_div(8.66, 4.33), 2.0);
    }

    #[test]
    fn line_types_follow_straight_road_network() {
        assert_eq!(line_types(0, 4), [Line::Continuous, Line::None]);
        assert_eq!(line_types(2, 4), [Line::Striped, Line::None]);
        assert_eq!(line_types(3, 4), [Line::Striped, Line::Continuous]);
        assert_eq!(line_types(0, 1), [Line::Continuous, Line::Continuous]);
    }

    #[test]
    fn bad_configs_are_rejected() {
        let bad = [
            GrayscaleConfig {
                observation_shape: [0, 128],
                ..GrayscaleConfig::paper()
            },
            GrayscaleConfig {
                observation_shape: [128, MAX_SIDE + 1],
                ..GrayscaleConfig::paper()
            },
            GrayscaleConfig {
                stack_size: 0,
                ..GrayscaleConfig::paper()
            },
            GrayscaleConfig {
                scaling: 0.05,
                ..GrayscaleConfig::paper()
            },
            GrayscaleConfig {
                scaling: 7.0,
                ..GrayscaleConfig::paper()
            },
            GrayscaleConfig {
                scaling: f64::NAN,
                ..GrayscaleConfig::paper()
            },
            GrayscaleConfig {
                centering_position: [f64::INFINITY, 0.5],
                ..GrayscaleConfig::paper()
            },
        ];
        for config in bad {
            let err = GrayscaleSensor::new(config.clone()).expect_err("invalid config accepted");
            assert!(
                matches!(err, SensorError::InvalidConfig { .. }),
                "{config:?}: {err}"
            );
        }
    }

    #[test]
    fn serde_defaults_follow_highway_env() {
        let config: GrayscaleConfig =
            serde_json::from_str(r#"{"observation_shape": [84, 84]}"#).expect("valid json");
        assert_eq!(config.scaling, HIGHWAY_SCALING);
        assert_eq!(config.centering_position, HIGHWAY_CENTERING);
        assert_eq!(config.stack_size, 1);
        assert!(
            serde_json::from_str::<GrayscaleConfig>(r#"{"observation_shape": [8, 8], "x": 1}"#)
                .is_err()
        );
    }

    #[test]
    fn wrong_buffer_length_is_an_error() {
        let mut out = vec![0; 100];
        let err = sensor().render(&road(), &[ego_at(100.0, 12.0)], &mut out);
        assert_eq!(
            err,
            Err(SensorError::BufferLength {
                sensor: SENSOR,
                expected: 16384,
                actual: 100
            })
        );
    }

    #[test]
    fn lone_ego_is_centred_with_its_headlight_and_lane_rows() {
        let s = sensor();
        let mut frame = vec![0; s.len()];
        s.render(&road(), &[ego_at(177.4665303125834, 12.0)], &mut frame)
            .expect("renders");
        // Unrotated body: columns 59..=68, rows 62..=65, outline ring, headlight at (67, 64).
        assert_eq!(at(&frame, 59, 62), 60);
        assert_eq!(at(&frame, 60, 63), 132);
        assert_eq!(at(&frame, 67, 64), 171);
        assert_eq!(at(&frame, 69, 63), 100);
        // Markings at y = -2, 2, 6, 10, 14 land on rows 36, 44, 52, 60, 68 (docs/highway-v0.md §10.1).
        for row in [36, 44, 52, 60, 68] {
            assert!(
                (0..128).any(|x| at(&frame, x, row) == MARKING_GREY),
                "row {row}"
            );
        }
        assert!((0..128).all(|x| at(&frame, x, 40) == ROAD_GREY));
    }

    #[test]
    fn stack_shifts_towards_the_front() {
        let config = GrayscaleConfig {
            stack_size: 2,
            ..GrayscaleConfig::paper()
        };
        let s = GrayscaleSensor::new(config).expect("valid");
        let mut out = vec![0; s.len()];
        s.render(&road(), &[ego_at(100.0, 12.0)], &mut out)
            .expect("renders");
        assert!(
            out[..s.frame_len()].iter().all(|&g| g == 0),
            "older frame stays zero after reset"
        );
        let newest = out[s.frame_len()..].to_vec();
        s.render(&road(), &[ego_at(100.0, 12.0)], &mut out)
            .expect("renders");
        assert_eq!(&out[..s.frame_len()], &newest[..]);
    }
}
