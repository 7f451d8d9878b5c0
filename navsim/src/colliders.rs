//! The rapier2d side of the simulator: one collider per wall, obstacle and the robot, kept
//! at their poses for the current world time, and the lidar as ray casts through rapier's
//! query pipeline.
//!
//! No dynamics solver runs: the robot is kinematic (exact unicycle arcs) and the obstacles
//! follow closed-form paths, so the full physics pipeline would only add cost. The query
//! pipeline is built over our own BVH of the collider AABBs, refitted when colliders move.

use rapier2d::math::{Pose as RPose, Vector};
use rapier2d::parry::partitioning::{Bvh, BvhBuildStrategy, BvhWorkspace};
use rapier2d::parry::query::DefaultQueryDispatcher;
use rapier2d::prelude::{
    Collider, ColliderBuilder, ColliderHandle, ColliderSet, QueryFilter, QueryPipeline, Ray,
    RigidBodySet,
};

use crate::geometry::{Obstacle, ObstacleState, clearance_m};
use crate::scenario::Scenario;

pub(crate) struct Colliders {
    colliders: ColliderSet,
    bodies: RigidBodySet,
    bvh: Bvh,
    bvh_workspace: BvhWorkspace,
    models: Vec<Obstacle>,
    /// Current state of every obstacle, parallel to `models` and `obstacle_handles`.
    states: Vec<ObstacleState>,
    obstacle_handles: Vec<ColliderHandle>,
    moving: Vec<usize>,
    robot_handle: ColliderHandle,
    half_size_m: f64,
    time_s: f64,
}

fn leaf(h: ColliderHandle) -> u32 {
    h.into_raw_parts().0
}

fn rpose(x: f64, y: f64, angle: f64) -> RPose {
    RPose::new(Vector::new(x as f32, y as f32), angle as f32)
}

fn collider_for(st: &ObstacleState) -> Collider {
    let b = match st.shape {
        crate::geometry::Shape::Circle { radius_m } => ColliderBuilder::ball(radius_m as f32),
        crate::geometry::Shape::Rect { half_x_m, half_y_m } => {
            ColliderBuilder::cuboid(half_x_m as f32, half_y_m as f32)
        }
    };
    b.position(rpose(st.x_m, st.y_m, st.angle_rad)).build()
}

impl Colliders {
    pub(crate) fn new(s: &Scenario) -> Colliders {
        let mut colliders = ColliderSet::new();
        let half = s.arena.half_size_m;
        let t = s.arena.wall_thickness_m;
        // Four walls whose inner faces are the arena boundary; they overlap at the corners
        // so no ray escapes diagonally.
        for (cx, cy, hx, hy) in [
            (half + t / 2.0, 0.0, t / 2.0, half + t),
            (-half - t / 2.0, 0.0, t / 2.0, half + t),
            (0.0, half + t / 2.0, half + t, t / 2.0),
            (0.0, -half - t / 2.0, half + t, t / 2.0),
        ] {
            colliders.insert(
                ColliderBuilder::cuboid(hx as f32, hy as f32)
                    .position(rpose(cx, cy, 0.0))
                    .build(),
            );
        }
        let models = s.obstacle_models();
        let states: Vec<_> = models.iter().map(|m| m.state_at(0.0)).collect();
        let obstacle_handles = states
            .iter()
            .map(|st| colliders.insert(collider_for(st)))
            .collect();
        let st = s.robot.start;
        let robot_handle = colliders.insert(
            ColliderBuilder::ball(s.robot.radius_m as f32)
                .position(rpose(st.x_m, st.y_m, st.theta_rad))
                .build(),
        );
        let moving = (0..models.len())
            .filter(|&i| models[i].is_moving())
            .collect();
        let bvh = Bvh::from_iter(
            BvhBuildStrategy::default(),
            colliders
                .iter()
                .map(|(h, c)| (leaf(h) as usize, c.compute_aabb())),
        );
        Colliders {
            colliders,
            bodies: RigidBodySet::new(),
            bvh,
            bvh_workspace: BvhWorkspace::default(),
            models,
            states,
            obstacle_handles,
            moving,
            robot_handle,
            half_size_m: half,
            time_s: 0.0,
        }
    }

    /// Moves every moving obstacle (its model state and its collider) to world time `t_s`.
    pub(crate) fn set_time(&mut self, t_s: f64) {
        self.time_s = t_s;
        if self.moving.is_empty() {
            return;
        }
        for &i in &self.moving {
            let st = self.models[i].state_at(t_s);
            self.states[i] = st;
            let h = self.obstacle_handles[i];
            if let Some(c) = self.colliders.get_mut(h) {
                c.set_position(rpose(st.x_m, st.y_m, st.angle_rad));
                let aabb = c.compute_aabb();
                self.bvh.insert(aabb, leaf(h));
            }
        }
        // Leaf updates only ever grow the parents; refit keeps them tight.
        self.bvh.refit(&mut self.bvh_workspace);
    }

    /// Moves the robot's collider (only the lidar filter and external queries use it; the
    /// collision rule itself is the exact analytic overlap test below).
    pub(crate) fn set_robot(&mut self, x: f64, y: f64, theta: f64) {
        if let Some(c) = self.colliders.get_mut(self.robot_handle) {
            c.set_position(rpose(x, y, theta));
            let aabb = c.compute_aabb();
            self.bvh.insert(aabb, leaf(self.robot_handle));
        }
    }

    /// A query pipeline over every collider except the robot's own.
    pub(crate) fn query(&self) -> QueryPipeline<'_> {
        QueryPipeline {
            dispatcher: &DefaultQueryDispatcher,
            bvh: &self.bvh,
            bodies: &self.bodies,
            colliders: &self.colliders,
            filter: QueryFilter::default().exclude_collider(self.robot_handle),
        }
    }

    /// Fills `out` with the ranges of beams from (x, y) at `theta + i * 2 pi / n`.
    pub(crate) fn lidar(&self, x: f64, y: f64, theta: f64, max_range_m: f64, out: &mut [f64]) {
        let q = self.query();
        let origin = Vector::new(x as f32, y as f32);
        let n = out.len();
        for (i, r) in out.iter_mut().enumerate() {
            let a = theta + i as f64 * std::f64::consts::TAU / n as f64;
            let (s, c) = a.sin_cos();
            let ray = Ray::new(origin, Vector::new(c as f32, s as f32));
            // solid = true: a ray starting inside an obstacle reports 0 (it is touching).
            *r = q
                .cast_ray(&ray, max_range_m as f32, true)
                .map_or(max_range_m, |(_, toi)| toi as f64);
        }
    }

    /// Exact collision rule: the robot disk overlaps (or touches) a wall or an obstacle.
    pub(crate) fn robot_collides(&self, x: f64, y: f64, radius_m: f64) -> bool {
        clearance_m(self.half_size_m, &self.states, x, y) <= radius_m
    }

    pub(crate) fn states(&self) -> &[ObstacleState] {
        &self.states
    }

    pub(crate) fn time_s(&self) -> f64 {
        self.time_s
    }
}
