//! A simple reactive go-to-goal controller working from the observation alone: attraction
//! to the goal plus repulsion from close lidar returns, backing off when something is right
//! ahead. It is a baseline and a driver for demos and smoke tests, not a good navigator.

use std::f64::consts::PI;

use crate::eval::Controller;
use crate::observation::Observation;
use crate::sim::EnvView;
use shm_types::LIDAR_RAYS;

/// Parameters of the reactive controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoToGoal {
    /// Returns closer than this repel (m).
    pub influence_m: f64,
    /// Back off when the nearest return within +-45 deg ahead is closer than this (m).
    pub back_off_m: f64,
    /// Proportional heading gain (normalised angular action per radian of error).
    pub heading_gain: f64,
}

impl Default for GoToGoal {
    fn default() -> Self {
        GoToGoal {
            influence_m: 0.75,
            back_off_m: 0.3,
            heading_gain: 1.5,
        }
    }
}

impl Controller for GoToGoal {
    fn act(&mut self, obs: &Observation, view: &EnvView<'_>) -> [f32; 2] {
        let max = view.scenario().lidar.max_range_m;
        let bearing = obs.goal_bearing() as f64 * PI;
        let goal_m = obs.goal_distance() as f64 * view.scenario().task.goal_distance_scale_m;
        // Attraction: unit vector to the goal, in the robot frame.
        let (mut fx, mut fy) = (bearing.cos(), bearing.sin());
        let mut front_min = f64::INFINITY;
        for (i, &r) in obs.ranges().iter().enumerate() {
            let r = r as f64 * max;
            let a = i as f64 * 2.0 * PI / LIDAR_RAYS as f64;
            let rel = a.sin().atan2(a.cos());
            if rel.abs() <= PI / 4.0 {
                front_min = front_min.min(r);
            }
            // Returns beyond the goal do not matter (e.g. the wall behind a goal near it).
            if r < self.influence_m && r < goal_m {
                let push = 2.0 * (self.influence_m - r) / self.influence_m;
                fx -= push * a.cos();
                fy -= push * a.sin();
            }
        }
        let heading_err = fy.atan2(fx);
        let w = (self.heading_gain * heading_err).clamp(-1.0, 1.0);
        let v = if front_min < self.back_off_m {
            -0.5
        } else {
            // Slow down when turning hard or near something, stop when facing away.
            heading_err.cos().max(0.0) * (front_min / (2.0 * self.influence_m)).min(1.0)
        };
        [v as f32, w as f32]
    }
}
