//! The bird's-eye raster "camera": an ego-centric 3 × 64 × 64 RGB image,
//! 0.5 m per pixel, the car at row 48 / column 32 facing up (24 m visible
//! ahead, 8 m behind, 16 m to each side). It shows road, lane markings, curb
//! and sidewalk, buildings, other cars (red) and the ego (blue); where
//! lights run, a bar across each approach's lane at its stop line in the
//! light's colour (red, amber, green); where walkers run, the crosswalks
//! (white stripes) and the walkers (purple). Then it applies
//! the weather: colour table with brightness/contrast/tint, optional 3 × 3
//! blur, and uniform pixel noise from a counter-based hash (no allocation).

use super::geometry::Vec2;
use super::pedestrian::Pedestrian;
use super::town::{ground, LightState, Town, CROSSING_CURB, CROSSING_HALF_WIDTH};
use super::traffic::{Npc, CAR_LENGTH, CAR_WIDTH};
use super::vehicle::VehicleState;
use super::weather::WeatherEffect;
use crate::env::Image;

/// Image side in pixels.
pub const SIZE: usize = 64;
/// Metres per pixel.
pub const METERS_PER_PIXEL: f64 = 0.5;
/// Row of the ego's centre.
pub const EGO_ROW: f64 = 48.0;

const CLASSES: usize = 10;
const C_BUILDING: u8 = 0;
const C_SIDEWALK: u8 = 1;
const C_ROAD: u8 = 2;
const C_MARK: u8 = 3;
const C_CAR: u8 = 4;
const C_EGO: u8 = 5;
const C_WALKER: u8 = 6;
const C_LIGHT_RED: u8 = 7;
const C_LIGHT_AMBER: u8 = 8;
const C_LIGHT_GREEN: u8 = 9;
const BASE: [[f32; 3]; CLASSES] = [
    [55.0, 60.0, 50.0],
    [150.0, 145.0, 135.0],
    [85.0, 85.0, 90.0],
    [235.0, 235.0, 220.0],
    [210.0, 45.0, 40.0],
    [40.0, 90.0, 220.0],
    [185.0, 60.0, 215.0],
    [255.0, 20.0, 20.0],
    [250.0, 175.0, 0.0],
    [30.0, 215.0, 70.0],
];

/// What the camera draws beyond the ground and the cars.
#[derive(Debug, Clone, Copy, Default)]
pub struct CameraExtras<'a> {
    /// The walkers (drawn when on the street).
    pub walkers: &'a [Pedestrian],
    /// Draw the crosswalks (where walkers run).
    pub crosswalks: bool,
    /// The lights' clock (s); lights are drawn where the town has any.
    pub time_s: f64,
}

/// Reusable buffers for rendering.
#[derive(Debug, Clone)]
pub struct Camera {
    classes: Vec<u8>,
    scratch: Vec<u8>,
    /// Raster byte → camera class.
    class_of: [u8; 256],
}

impl Default for Camera {
    fn default() -> Self {
        let mut class_of = [C_BUILDING; 256];
        for (g, c) in class_of.iter_mut().enumerate() {
            let g = g as u8;
            *c = if g & ground::MARK != 0 {
                C_MARK
            } else {
                match g & ground::KIND {
                    ground::BUILDING => C_BUILDING,
                    ground::SIDEWALK => C_SIDEWALK,
                    _ => C_ROAD,
                }
            };
        }
        Camera {
            classes: vec![0; SIZE * SIZE],
            scratch: vec![0; 3 * SIZE * SIZE],
            class_of,
        }
    }
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Camera {
    /// Renders into `image` (reshaped to 3 × 64 × 64 if needed).
    /// `noise_key` selects the pixel noise (episode seed and frame).
    #[allow(clippy::too_many_arguments)]
    pub fn render(
        &mut self,
        town: &Town,
        ego: &VehicleState,
        cars: &[Npc],
        extras: &CameraExtras<'_>,
        weather: &WeatherEffect,
        noise_key: u64,
        image: &mut Image,
    ) {
        if image.channels != 3 || image.height != SIZE || image.width != SIZE {
            *image = Image::zeros(3, SIZE, SIZE);
        }
        let f = ego.forward();
        let l = f.perp();
        let r = &town.raster;
        let inv = 1.0 / r.resolution;
        // Pixel (row, col) centre in world = ego + f*(EGO_ROW - row - 0.5)*m + l*(SIZE/2 - col - 0.5)*m.
        let m = METERS_PER_PIXEL;
        let top_left = ego.pos + f * ((EGO_ROW - 0.5) * m) + l * ((SIZE as f64 / 2.0 - 0.5) * m);
        let dcol = l * (-m * inv);
        let drow = f * (-m * inv);
        // Fixed-point (16.16) stepping through the raster: integer adds and
        // one unsigned compare per pixel (negative coordinates wrap high).
        const ONE: f64 = 65536.0;
        let start = (top_left - r.origin) * inv;
        let (mut rx, mut ry) = ((start.x * ONE) as i64, (start.y * ONE) as i64);
        let (cx_step, cy_step) = ((dcol.x * ONE) as i64, (dcol.y * ONE) as i64);
        let (rx_step, ry_step) = ((drow.x * ONE) as i64, (drow.y * ONE) as i64);
        let (wmax, hmax) = ((r.width as u64) << 16, (r.height as u64) << 16);
        let lut = &self.class_of;
        for row in 0..SIZE {
            let (mut px, mut py) = (rx, ry);
            let out = &mut self.classes[row * SIZE..(row + 1) * SIZE];
            for c in out.iter_mut() {
                *c = if (px as u64) < wmax && (py as u64) < hmax {
                    lut[r.cells[(py >> 16) as usize * r.width + (px >> 16) as usize] as usize]
                } else {
                    C_BUILDING
                };
                px += cx_step;
                py += cy_step;
            }
            rx += rx_step;
            ry += ry_step;
        }
        const VIEW2: f64 = 35.0 * 35.0;
        if extras.crosswalks {
            let w = town.lane_width;
            for c in town.crossings.iter().filter(|c| c.crosswalk) {
                let mid = (c.a + c.b) * 0.5;
                if (mid - ego.pos).norm2() < VIEW2 {
                    let d = c.b - c.a;
                    let heading = d.y.atan2(d.x);
                    // Stripes 1 m wide, 1 m apart, across the two lanes.
                    let half = 0.5 * c.length() - CROSSING_CURB;
                    let mut t = -half + 0.5;
                    while t < half {
                        let at = mid + d * (t / d.norm());
                        self.draw_rect(ego, at, heading, 0.5, CROSSING_HALF_WIDTH, C_MARK);
                        t += 2.0;
                    }
                    debug_assert!(half <= w + 0.01);
                }
            }
        }
        if !town.lights.is_empty() {
            let half_w = 0.5 * town.lane_width;
            for line in &town.stop_lines {
                if (line.pos - ego.pos).norm2() < VIEW2 {
                    let class = match town.lights[line.light].state(line.road, extras.time_s).0 {
                        LightState::Red => C_LIGHT_RED,
                        LightState::Amber => C_LIGHT_AMBER,
                        LightState::Green => C_LIGHT_GREEN,
                    };
                    self.draw_rect(ego, line.pos, line.heading, 0.5, half_w, class);
                }
            }
        }
        for car in cars {
            let d = car.pos - ego.pos;
            if d.norm2() < VIEW2 {
                self.draw_car(ego, car.pos, car.heading, C_CAR);
            }
        }
        for w in extras.walkers {
            if w.present() && (w.pos - ego.pos).norm2() < VIEW2 {
                self.draw_rect(ego, w.pos, 0.0, 0.5, 0.5, C_WALKER);
            }
        }
        self.draw_car(ego, ego.pos, ego.heading, C_EGO);
        // Colour table with the weather's brightness, contrast and tint.
        let mut lut = [[0u8; 3]; CLASSES];
        for (k, entry) in lut.iter_mut().enumerate() {
            for ch in 0..3 {
                let v = (BASE[k][ch] * weather.tint[ch] - 128.0) * weather.contrast
                    + 128.0
                    + weather.brightness;
                entry[ch] = v.clamp(0.0, 255.0) as u8;
            }
        }
        let n = SIZE * SIZE;
        let px = &mut image.pixels;
        for (i, &c) in self.classes.iter().enumerate() {
            let rgb = lut[c as usize];
            px[i] = rgb[0];
            px[n + i] = rgb[1];
            px[2 * n + i] = rgb[2];
        }
        if weather.blur {
            box_blur(px, &mut self.scratch);
        }
        if weather.pixel_noise > 0.0 {
            let amp = weather.pixel_noise;
            let key = splitmix(noise_key);
            for (block, chunk) in px.chunks_mut(8).enumerate() {
                let bits = splitmix(key ^ block as u64);
                for (j, v) in chunk.iter_mut().enumerate() {
                    let u = ((bits >> (8 * j)) & 0xff) as f32 / 127.5 - 1.0;
                    *v = (f32::from(*v) + u * amp).clamp(0.0, 255.0) as u8;
                }
            }
        }
    }

    fn draw_car(&mut self, ego: &VehicleState, pos: Vec2, heading: f64, class: u8) {
        self.draw_rect(ego, pos, heading, 0.5 * CAR_LENGTH, 0.5 * CAR_WIDTH, class);
    }

    /// Fills the pixels whose centres lie in the rectangle of half length
    /// `hl` (along `heading`) and half width `hw` centred at `pos`.
    fn draw_rect(
        &mut self,
        ego: &VehicleState,
        pos: Vec2,
        heading: f64,
        hl: f64,
        hw: f64,
        class: u8,
    ) {
        let f = ego.forward();
        let l = f.perp();
        let d = pos - ego.pos;
        // Car centre in pixel coordinates.
        let cr = EGO_ROW - d.dot(f) / METERS_PER_PIXEL;
        let cc = SIZE as f64 / 2.0 - d.dot(l) / METERS_PER_PIXEL;
        let reach = hl.hypot(hw) / METERS_PER_PIXEL + 1.0;
        let r0 = (cr - reach).floor().max(0.0) as usize;
        let r1 = ((cr + reach).ceil().max(0.0) as usize).min(SIZE);
        let c0 = (cc - reach).floor().max(0.0) as usize;
        let c1 = ((cc + reach).ceil().max(0.0) as usize).min(SIZE);
        let cf = Vec2::from_heading(heading);
        let cl = cf.perp();
        for row in r0..r1 {
            for col in c0..c1 {
                let q = f * ((cr - row as f64 - 0.5) * METERS_PER_PIXEL)
                    + l * ((cc - col as f64 - 0.5) * METERS_PER_PIXEL);
                // q is the pixel centre relative to the car centre.
                if q.dot(cf).abs() <= hl && q.dot(cl).abs() <= hw {
                    self.classes[row * SIZE + col] = class;
                }
            }
        }
    }
}

/// 3 × 3 box blur per channel, in place (borders use the valid neighbours).
fn box_blur(px: &mut [u8], scratch: &mut [u8]) {
    let n = SIZE;
    for ch in 0..3 {
        let img = &mut px[ch * n * n..(ch + 1) * n * n];
        let tmp = &mut scratch[ch * n * n..(ch + 1) * n * n];
        for r in 0..n {
            for c in 0..n {
                let lo = c.saturating_sub(1);
                let hi = (c + 1).min(n - 1);
                let sum: u32 = (lo..=hi).map(|k| u32::from(img[r * n + k])).sum();
                tmp[r * n + c] = (sum / (hi - lo + 1) as u32) as u8;
            }
        }
        for r in 0..n {
            let lo = r.saturating_sub(1);
            let hi = (r + 1).min(n - 1);
            for c in 0..n {
                let sum: u32 = (lo..=hi).map(|k| u32::from(tmp[k * n + c])).sum();
                img[r * n + c] = (sum / (hi - lo + 1) as u32) as u8;
            }
        }
    }
}
