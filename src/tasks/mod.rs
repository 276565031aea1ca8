//! Bundled tasks built on the traits: environments with their experts.
//!
//! A task lives apart from the trait modules ([`env`](crate::env),
//! [`expert`](crate::expert)) so that those stay at the bottom of the module
//! graph. [`PointLane`] is the small one-dimensional lane-keeping task the
//! tests and examples use; the driving simulator is [`drive`](crate::drive).

mod point_lane;

pub use point_lane::{PointLane, PointLaneConfig, PointLaneExpert};
