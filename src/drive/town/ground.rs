//! Ground types of the town raster. Road lanes store their direction of
//! travel (one of [`DIRECTIONS`] heading bins) so that the opposite-lane
//! test can compare it with the car's heading.

use crate::drive::geometry::Vec2;

/// Buildings and everything beyond the sidewalk.
pub const BUILDING: u8 = 0;
/// Curb and sidewalk.
pub const SIDEWALK: u8 = 1;
/// Junction area (drivable, no lane direction).
pub const JUNCTION: u8 = 2;
/// Road lane driving towards heading bin `d` is `LANE + d`.
pub const LANE: u8 = 3;
/// Flag bit: a painted lane marking.
pub const MARK: u8 = 0x80;
/// Mask that removes the marking bit.
pub const KIND: u8 = 0x7f;
/// Number of heading bins of lane codes (5.625° each, counter-clockwise
/// from east; the axis directions east, north, west, south are bins 0, 16,
/// 32, 48).
pub const DIRECTIONS: usize = 64;

/// The heading bin nearest to `heading` (radians).
pub fn bin(heading: f64) -> u8 {
    let k = (heading / std::f64::consts::TAU * DIRECTIONS as f64).round() as i64;
    k.rem_euclid(DIRECTIONS as i64) as u8
}

/// The unit vector of heading bin `b` (exact for the four axis bins).
///
/// A table lookup: the off-road and opposite-lane test asks this for every
/// sample of the ego's footprint on every frame.
#[inline]
pub fn direction(b: u8) -> Vec2 {
    static TABLE: std::sync::LazyLock<[Vec2; 256]> =
        std::sync::LazyLock::new(|| std::array::from_fn(|b| direction_of(b as u8)));
    TABLE[usize::from(b)]
}

/// What [`direction`] looks up.
fn direction_of(b: u8) -> Vec2 {
    let q = DIRECTIONS as u8 / 4;
    match b {
        0 => Vec2::new(1.0, 0.0),
        _ if b == q => Vec2::new(0.0, 1.0),
        _ if b == 2 * q => Vec2::new(-1.0, 0.0),
        _ if b == 3 * q => Vec2::new(0.0, -1.0),
        _ => Vec2::from_heading(f64::from(b) / DIRECTIONS as f64 * std::f64::consts::TAU),
    }
}

/// The lane code for travel at `heading`.
pub fn lane_code(heading: f64) -> u8 {
    LANE + bin(heading)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_direction_table_is_the_computed_direction_bit_for_bit() {
        for b in 0..=u8::MAX {
            let (t, c) = (direction(b), direction_of(b));
            assert_eq!(
                (t.x.to_bits(), t.y.to_bits()),
                (c.x.to_bits(), c.y.to_bits()),
                "bin {b}"
            );
        }
    }

    #[test]
    fn bins_round_trip_and_axes_are_exact() {
        for b in 0..DIRECTIONS as u8 {
            let d = direction(b);
            assert_eq!(bin(d.y.atan2(d.x)), b);
        }
        assert_eq!(
            direction(bin(std::f64::consts::FRAC_PI_2)),
            Vec2::new(0.0, 1.0)
        );
        assert_eq!(bin(-std::f64::consts::PI), 32);
        assert!(LANE as usize + DIRECTIONS <= KIND as usize);
    }
}
