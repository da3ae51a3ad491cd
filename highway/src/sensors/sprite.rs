//! Vehicle sprites as HighwayEnv's `VehicleGraphics` draws them, and pygame-ce's `transform.rotate` +
//! `blit_rotate` that put them on the frame (`highway_env/vehicle/graphics.py`; docs/highway-v0.md
//! §10.1), in grey levels.
//!
//! A sprite is a square of grey levels indexed `[x][y]` where 0 marks a transparent pixel (no palette
//! grey is 0). Rotation is not materialised: each destination pixel of the rotated surface is mapped back
//! to its source pixel with pygame-ce's fixed-point nearest-neighbour rule and written straight into the
//! frame, which gives exactly the pixels `rotate` followed by `blit` would.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use crate::vehicle::{LENGTH, WIDTH};

/// Grey of the 1-px body outline, RGB (60,60,60) (`VehicleGraphics.BLACK`; docs/highway-v0.md §10.1).
const OUTLINE_GREY: u8 = 60;
/// Tyre length that pads the sprite on both ends (m) (`VehicleGraphics.display`, `tire_length`).
const TIRE_LENGTH: f64 = 1.0;
/// Headlight size (m) (`VehicleGraphics.display`, `headlight_length` / `headlight_width`).
const HEADLIGHT_LENGTH: f64 = 0.72;
const HEADLIGHT_WIDTH: f64 = 0.6;
/// pygame-ce `VECTOR_EPSILON`, the tolerance of `Vector2.rotate`'s quarter-turn special case.
const VECTOR_EPSILON: f64 = 1e-6;
/// The degrees-to-radians literal of pygame-ce `transform.rotate` (it is not the closest double to
/// π/180, so it is kept verbatim).
#[allow(clippy::approx_constant)]
const ROTATE_DEG_TO_RAD: f64 = 0.01745329251994329;

/// `WorldSurface.pix`: metres to pixels, truncated toward zero.
pub(crate) fn pix(length: f64, scaling: f64) -> i64 {
    (length * scaling) as i64
}

/// One vehicle picture, `size × size` grey levels indexed `[x * size + y]`, 0 = transparent.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Sprite {
    size: usize,
    pixels: Vec<u8>,
}

impl Sprite {
    /// The sprite of a vehicle with the given body and headlight greys at `scaling` px/m: body rect,
    /// two headlights, then the outline drawn over them (`VehicleGraphics.display`). No tyres, no roof.
    pub(crate) fn vehicle(body: u8, headlight: u8, scaling: f64) -> Sprite {
        let sprite_length = LENGTH + 2.0 * TIRE_LENGTH;
        let size = pix(sprite_length, scaling).max(0) as usize;
        let mut sprite = Sprite {
            size,
            pixels: vec![0; size * size],
        };
        let p = |l: f64| pix(l, scaling);
        let body_rect = [
            p(TIRE_LENGTH),
            p(sprite_length / 2.0 - WIDTH / 2.0),
            p(LENGTH),
            p(WIDTH),
        ];
        let light_x = p(TIRE_LENGTH + LENGTH - HEADLIGHT_LENGTH);
        let (light_w, light_h) = (p(HEADLIGHT_LENGTH), p(HEADLIGHT_WIDTH));
        let left = [
            light_x,
            p(sprite_length / 2.0 - (1.4 * WIDTH) / 3.0),
            light_w,
            light_h,
        ];
        let right = [
            light_x,
            p(sprite_length / 2.0 + (0.6 * WIDTH) / 5.0),
            light_w,
            light_h,
        ];
        sprite.fill_rect(body_rect, body);
        sprite.fill_rect(left, headlight);
        sprite.fill_rect(right, headlight);
        sprite.outline_rect(body_rect, OUTLINE_GREY);
        sprite
    }

    /// Side length in pixels.
    pub(crate) fn size(&self) -> usize {
        self.size
    }

    fn set(&mut self, x: i64, y: i64, grey: u8) {
        let n = self.size as i64;
        if (0..n).contains(&x) && (0..n).contains(&y) {
            self.pixels[(x * n + y) as usize] = grey;
        }
    }

    /// `pygame.draw.rect(surface, colour, (x, y, w, h), 0)`: columns x..x+w-1, rows y..y+h-1.
    fn fill_rect(&mut self, [x, y, w, h]: [i64; 4], grey: u8) {
        for i in x..x + w {
            for j in y..y + h {
                self.set(i, j, grey);
            }
        }
    }

    /// `pygame.draw.rect(surface, colour, rect, 1)`: the 1-px border of the same pixel range.
    /// An empty rect (no width or no height) draws nothing, as in pygame.
    fn outline_rect(&mut self, [x, y, w, h]: [i64; 4], grey: u8) {
        if w <= 0 || h <= 0 {
            return;
        }
        let (x1, y1) = (x + w - 1, y + h - 1);
        for i in x..=x1 {
            self.set(i, y, grey);
            self.set(i, y1, grey);
        }
        for j in y..=y1 {
            self.set(x, j, grey);
            self.set(x1, j, grey);
        }
    }

    /// The grey at source pixel (x, y), 0 (transparent) outside.
    fn at(&self, x: i64, y: i64) -> u8 {
        let n = self.size as i64;
        if (0..n).contains(&x) && (0..n).contains(&y) {
            self.pixels[(x * n + y) as usize]
        } else {
            0
        }
    }
}

/// A frame being drawn: `width × height` greys indexed `[x * height + y]`.
pub(crate) struct Canvas<'a> {
    pub(crate) pixels: &'a mut [u8],
    pub(crate) width: usize,
    pub(crate) height: usize,
}

impl Canvas<'_> {
    fn put(&mut self, x: i64, y: i64, grey: u8) {
        if grey != 0 && (0..self.width as i64).contains(&x) && (0..self.height as i64).contains(&y)
        {
            self.pixels[x as usize * self.height + y as usize] = grey;
        }
    }
}

/// How the rotated surface's pixel (x, y) maps back to the sprite (pygame-ce `transform.rotate`).
enum Mapping {
    /// `rotate90` by this many counter-clockwise quarter turns (0..=3).
    Quarter(u32),
    /// The fixed-point inverse mapping of pygame-ce's `rotate()` (`src_c/transform.c`;
    /// docs/highway-v0.md §10.1).
    General {
        isin: i32,
        icos: i32,
        ax: i32,
        ay: i32,
        xd: i32,
        yd: i32,
        cy: i32,
    },
}

/// The rotated surface: its size and its inverse mapping.
struct Rotated {
    width: i64,
    height: i64,
    mapping: Mapping,
}

impl Rotated {
    /// `pygame.transform.rotate(sprite, angle)`; the angle arrives as a C float, as pygame parses it.
    fn new(size: usize, angle_deg: f32) -> Rotated {
        let angle = f64::from(angle_deg);
        let n = size as i64;
        if angle % 90.0 == 0.0 {
            let turns = ((angle_deg as i32 / 90) % 4 + 4) % 4;
            return Rotated {
                width: n,
                height: n,
                mapping: Mapping::Quarter(turns as u32),
            };
        }
        let rad = angle * ROTATE_DEG_TO_RAD;
        let (sa, ca) = (rad.sin(), rad.cos());
        // The sprite is square: w = h.
        let (w, h) = (size as f64, size as f64);
        let (cx, cy, sx, sy) = (ca * w, ca * h, sa * w, sa * h);
        let width = max4(
            (cx + sy).abs(),
            (cx - sy).abs(),
            (-cx + sy).abs(),
            (-cx - sy).abs(),
        ) as i32;
        let height = max4(
            (sx + cy).abs(),
            (sx - cy).abs(),
            (-sx + cy).abs(),
            (-sx - cy).abs(),
        ) as i32;
        let src = size as i32;
        let mapping = Mapping::General {
            isin: (sa * 65536.0) as i32,
            icos: (ca * 65536.0) as i32,
            ax: (width << 15).wrapping_sub((ca * f64::from((width - 1) << 15)) as i32),
            // pygame-ce uses the destination *width* here as well (docs/highway-v0.md §10.1).
            ay: (height << 15).wrapping_sub((sa * f64::from((width - 1) << 15)) as i32),
            xd: (src - width) << 15,
            yd: (src - height) << 15,
            cy: height / 2,
        };
        Rotated {
            width: i64::from(width),
            height: i64::from(height),
            mapping,
        }
    }

    /// The sprite grey shown at the rotated surface's pixel (x, y).
    fn sample(&self, sprite: &Sprite, x: i64, y: i64) -> u8 {
        let last = sprite.size() as i64 - 1;
        match self.mapping {
            Mapping::Quarter(turns) => {
                let (mut sx, mut sy) = (x, y);
                // Each counter-clockwise turn shows old[last - y][x] at new[x][y]; undo them in turn.
                for _ in 0..turns {
                    (sx, sy) = (last - sy, sx);
                }
                sprite.at(sx, sy)
            }
            Mapping::General {
                isin,
                icos,
                ax,
                ay,
                xd,
                yd,
                cy,
            } => {
                let (x, row) = (x as i32, cy - y as i32);
                let dx = ax.wrapping_add(isin.wrapping_mul(row)).wrapping_add(xd);
                let dy = ay.wrapping_sub(icos.wrapping_mul(row)).wrapping_add(yd);
                let dx = dx.wrapping_add(icos.wrapping_mul(x));
                let dy = dy.wrapping_add(isin.wrapping_mul(x));
                let (xmax, ymax) = (((last as i32 + 1) << 16) - 1, ((last as i32 + 1) << 16) - 1);
                if dx < 0 || dy < 0 || dx > xmax || dy > ymax {
                    0
                } else {
                    sprite.at(i64::from(dx >> 16), i64::from(dy >> 16))
                }
            }
        }
    }
}

fn max4(a: f64, b: f64, c: f64, d: f64) -> f64 {
    // C's MAX(MAX(MAX(a, b), c), d) on non-NaN values.
    a.max(b).max(c).max(d)
}

/// pygame-ce `Vector2.rotate(angle_deg)` of the point (x, y): radians first, quarter turns exact.
fn vector2_rotate([x, y]: [f64; 2], angle_deg: f64) -> [f64; 2] {
    let mut a = (angle_deg * (PI / 180.0)) % TAU;
    if a < 0.0 {
        a += TAU;
    }
    if (a + VECTOR_EPSILON) % FRAC_PI_2 < 2.0 * VECTOR_EPSILON {
        return match ((a + VECTOR_EPSILON) / FRAC_PI_2) as i32 {
            1 => [-y, x],
            2 => [-x, -y],
            3 => [y, -x],
            _ => [x, y], // 0 or 4 turns
        };
    }
    let (s, c) = (a.sin(), a.cos());
    [c * x - s * y, s * x + c * y]
}

/// `VehicleGraphics.blit_rotate` origin (top-left of the rotated surface) for a sprite of side `size`
/// centred at pixel `pos`, before `Surface.blit` truncates it (docs/highway-v0.md §10.1).
fn blit_origin(pos: [i64; 2], size: usize, angle_deg: f64) -> [f64; 2] {
    let (w, h) = (size as f64, size as f64);
    let corners = [[0.0, 0.0], [w, 0.0], [w, -h], [0.0, -h]].map(|p| vector2_rotate(p, angle_deg));
    let min_x = corners.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min);
    let max_y = corners
        .iter()
        .map(|p| p[1])
        .fold(f64::NEG_INFINITY, f64::max);
    let (ox, oy) = (w / 2.0, h / 2.0);
    let pivot = vector2_rotate([ox, -oy], angle_deg);
    let moved = [pivot[0] - ox, pivot[1] - (-oy)];
    [
        pos[0] as f64 - ox + min_x - moved[0],
        pos[1] as f64 - oy - max_y + moved[1],
    ]
}

/// Draws `sprite` rotated by `angle_deg` (HighwayEnv's `np.rad2deg(-heading)`) centred at pixel `pos`:
/// `blit_rotate` + `transform.rotate` + `Surface.blit`, opaque pixels replacing the frame's.
pub(crate) fn blit_rotated(
    canvas: &mut Canvas<'_>,
    sprite: &Sprite,
    pos: [i64; 2],
    angle_deg: f64,
) {
    let rotated = Rotated::new(sprite.size(), angle_deg as f32);
    let origin = blit_origin(pos, sprite.size(), angle_deg);
    // Surface.blit truncates a float position toward zero.
    let (bx, by) = (origin[0] as i64, origin[1] as i64);
    for x in 0..rotated.width {
        for y in 0..rotated.height {
            canvas.put(bx + x, by + y, rotated.sample(sprite, x, y));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper preset (2 px/m) ego sprite (its rectangles are in docs/highway-v0.md §10.1).
    fn ego_sprite() -> Sprite {
        Sprite::vehicle(132, 171, 2.0)
    }

    #[test]
    fn pix_truncates_toward_zero() {
        assert_eq!(pix(2.99, 1.0), 2);
        assert_eq!(pix(-2.99, 1.0), -2);
        assert_eq!(pix(3.5 - 1.0, 2.0), 5);
    }

    #[test]
    fn sprite_at_two_px_per_metre_matches_the_spec_rects() {
        let s = ego_sprite();
        assert_eq!(s.size(), 14);
        // Body (2, 5, 10, 4): outline ring, interior 132, the headlight at (10, 5) is covered by the
        // outline and only (10, 7) stays visible (docs/highway-v0.md §10.1).
        assert_eq!(s.at(2, 5), OUTLINE_GREY);
        assert_eq!(s.at(11, 8), OUTLINE_GREY);
        assert_eq!(s.at(3, 6), 132);
        assert_eq!(s.at(10, 7), 171);
        assert_eq!(s.at(10, 6), 132);
        assert_eq!(s.at(1, 6), 0);
        assert_eq!(s.at(12, 6), 0);
        let opaque = s.pixels.iter().filter(|&&g| g != 0).count();
        assert_eq!(opaque, 40);
    }

    #[test]
    fn vector2_rotate_quarter_turns_are_exact() {
        assert_eq!(vector2_rotate([14.0, -14.0], 90.0), [14.0, 14.0]);
        assert_eq!(vector2_rotate([14.0, -14.0], -90.0), [-14.0, -14.0]);
        assert_eq!(vector2_rotate([3.0, 4.0], 360.0), [3.0, 4.0]);
        assert_eq!(vector2_rotate([3.0, 4.0], -0.0), [3.0, 4.0]);
    }

    #[test]
    fn unrotated_blit_centres_the_sprite() {
        // 14-px sprite at (64, 64): origin (57, 57), so the body spans columns 59..=68.
        assert_eq!(blit_origin([64, 64], 14, 0.0), [57.0, 57.0]);
    }

    #[test]
    fn quarter_turn_matches_a_manual_counter_clockwise_rotation() {
        let s = ego_sprite();
        let r = Rotated::new(14, 90.0);
        for x in 0..14 {
            for y in 0..14 {
                // rotate90 counter-clockwise on screen: new[x][y] = old[13 - y][x].
                assert_eq!(r.sample(&s, x, y), s.at(13 - y, x));
            }
        }
    }

    #[test]
    fn rotated_surface_grows_with_the_angle() {
        let r = Rotated::new(14, -30.0);
        // |cos 30| * 14 + |sin 30| * 14 = 19.12 -> 19.
        assert_eq!((r.width, r.height), (19, 19));
    }
}
