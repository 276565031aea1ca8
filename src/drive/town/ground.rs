//! Ground types of the town raster. Road lanes store their direction so
//! that the opposite-lane test can compare it with the car's heading.

/// Buildings and everything beyond the sidewalk.
pub const BUILDING: u8 = 0;
/// Curb and sidewalk.
pub const SIDEWALK: u8 = 1;
/// Junction area (drivable, no lane direction).
pub const JUNCTION: u8 = 2;
/// Road lane driving towards direction `d` is `LANE + d`.
pub const LANE: u8 = 3;
/// Flag bit: a painted lane marking.
pub const MARK: u8 = 0x80;
/// Mask that removes the marking bit.
pub const KIND: u8 = 0x7f;
