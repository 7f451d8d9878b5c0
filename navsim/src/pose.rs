//! Where the robot is: a planar pose in the world frame.

use serde::{Deserialize, Serialize};

/// A planar pose: position and heading (counter-clockwise from the world x axis).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    pub x_m: f64,
    pub y_m: f64,
    pub theta_rad: f64,
}
