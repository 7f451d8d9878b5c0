//! Where the robot is: a planar pose in the world frame.

use serde::{Deserialize, Serialize};

/// A planar pose: position and heading (counter-clockwise from the world x axis).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// x position in the world frame, metres (the arena's free area is [-h, h] with h =
    /// `arena.half_size_m`, 3 m by default).
    pub x_m: f64,
    /// y position in the world frame, metres (same range as `x_m`).
    pub y_m: f64,
    /// Heading, radians counter-clockwise from the world x axis. The simulator keeps the
    /// robot's heading wrapped to (-π, π] ([`wrap_angle_rad`](crate::wrap_angle_rad)); a pose
    /// from a scenario file may hold any finite angle.
    pub theta_rad: f64,
}
