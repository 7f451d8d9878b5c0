//! Exact planar geometry of the obstacles: where a (possibly moving) obstacle is at time t,
//! how fast it moves there, and the signed distance from a point to it.
//!
//! Everything is a closed-form function of the scenario and the world clock, so the
//! simulator, the validator, the expert view and the renderer agree without sharing state,
//! and the tests can check them against hand-computed values.

use serde::{Deserialize, Serialize};

/// The shape of an obstacle in its own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A disc (cylinder) of the given radius.
    Circle {
        /// Radius, metres (> 0 in a validated scenario).
        radius_m: f64,
    },
    /// A rectangle with these half extents along its local x and y axes.
    Rect {
        /// Half the side along the rectangle's own x axis, metres (> 0).
        half_x_m: f64,
        /// Half the side along the rectangle's own y axis, metres (> 0).
        half_y_m: f64,
    },
}

impl Shape {
    /// Radius of the smallest disc about the centre that contains the shape.
    pub fn bounding_radius_m(&self) -> f64 {
        match *self {
            Shape::Circle { radius_m } => radius_m,
            Shape::Rect { half_x_m, half_y_m } => half_x_m.hypot(half_y_m),
        }
    }
}

/// An obstacle's pose and velocity at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObstacleState {
    /// The obstacle's shape (the same at every instant).
    pub shape: Shape,
    /// x of the centre in the world frame, metres.
    pub x_m: f64,
    /// y of the centre in the world frame, metres.
    pub y_m: f64,
    /// Orientation of the shape's own x axis, radians counter-clockwise from the world x
    /// axis (not wrapped: a rotating obstacle's grows with time). Only a rectangle's matters.
    pub angle_rad: f64,
    /// x velocity of the centre in the world frame, m/s: tangential about the pivot for a
    /// rotating obstacle, along the lane (sign flipping at each end) for a shuttling one, 0
    /// for a static one.
    pub vx_mps: f64,
    /// y velocity of the centre in the world frame, m/s (see `vx_mps`).
    pub vy_mps: f64,
    /// Angular velocity of the body (non-zero for rotating obstacles, whose orientation
    /// turns with them like a rigid arm about the pivot).
    pub omega_radps: f64,
}

impl ObstacleState {
    /// Signed distance from point (px, py) to the obstacle's boundary: positive outside,
    /// zero on it, negative inside. A disc of radius r centred at p overlaps the obstacle
    /// exactly when this is <= r, which is the collision rule.
    pub fn signed_distance_m(&self, px: f64, py: f64) -> f64 {
        let dx = px - self.x_m;
        let dy = py - self.y_m;
        match self.shape {
            Shape::Circle { radius_m } => dx.hypot(dy) - radius_m,
            Shape::Rect { half_x_m, half_y_m } => {
                let (s, c) = self.angle_rad.sin_cos();
                // Point in the box frame (rotate by -angle).
                let lx = c * dx + s * dy;
                let ly = -s * dx + c * dy;
                let qx = lx.abs() - half_x_m;
                let qy = ly.abs() - half_y_m;
                let outside = qx.max(0.0).hypot(qy.max(0.0));
                let inside = qx.max(qy).min(0.0);
                outside + inside
            }
        }
    }

    /// The obstacle as the expert sees it: the same shape and motion as one rounded box.
    pub fn expert_view(&self) -> RoundedBox {
        let (half_x_m, half_y_m, radius_m, angle_rad, omega_radps) = match self.shape {
            // A disc's orientation is invisible, so it is left out.
            Shape::Circle { radius_m } => (0.0, 0.0, radius_m, 0.0, 0.0),
            Shape::Rect { half_x_m, half_y_m } => {
                (half_x_m, half_y_m, 0.0, self.angle_rad, self.omega_radps)
            }
        };
        RoundedBox {
            x_m: self.x_m,
            y_m: self.y_m,
            angle_rad,
            half_x_m,
            half_y_m,
            radius_m,
            vx_mps: self.vx_mps,
            vy_mps: self.vy_mps,
            omega_radps,
        }
    }

    /// Corners of a rectangle (counter-clockwise), or None for a disc.
    pub fn corners(&self) -> Option<[(f64, f64); 4]> {
        match self.shape {
            Shape::Circle { .. } => None,
            Shape::Rect { half_x_m, half_y_m } => {
                let (s, c) = self.angle_rad.sin_cos();
                let local = [
                    (-half_x_m, -half_y_m),
                    (half_x_m, -half_y_m),
                    (half_x_m, half_y_m),
                    (-half_x_m, half_y_m),
                ];
                Some(local.map(|(lx, ly)| (self.x_m + c * lx - s * ly, self.y_m + s * lx + c * ly)))
            }
        }
    }
}

/// An obstacle as the scenario describes it: shape, initial pose and motion law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obstacle {
    /// The obstacle's shape, in its own frame.
    pub shape: Shape,
    /// x of the centre at world time t = 0, world frame, metres (a shuttle's one end, a
    /// rotation's starting point).
    pub x0_m: f64,
    /// y of the centre at t = 0, world frame, metres.
    pub y0_m: f64,
    /// Orientation at t = 0, radians counter-clockwise from the world x axis (0 for a disc).
    pub angle0_rad: f64,
    /// How it moves from there ([`Obstacle::state_at`] gives its pose at any time).
    pub motion: Motion,
}

/// Motion law of an obstacle (see the scenario format in the crate README).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// Never moves: the pose at t = 0 holds at all times.
    Static,
    /// Rigid rotation about a pivot at a constant angular speed (positive counter-clockwise).
    Rotate {
        /// x of the pivot, world frame, metres.
        pivot_x_m: f64,
        /// y of the pivot, world frame, metres.
        pivot_y_m: f64,
        /// Angular speed, rad/s, positive counter-clockwise; the orientation turns with the
        /// arm. 0 makes the obstacle static ([`Obstacle::is_moving`]).
        omega_radps: f64,
    },
    /// Back and forth between the initial centre and (to_x, to_y) at a constant speed,
    /// `phase_s` seconds into the cycle at t = 0.
    Shuttle {
        /// x of the lane's far end, world frame, metres (the near end is the initial centre).
        to_x_m: f64,
        /// y of the lane's far end, world frame, metres.
        to_y_m: f64,
        /// Speed along the lane, m/s (>= 0), reversing at each end; the orientation stays
        /// fixed. 0, or a far end equal to the initial centre, makes the obstacle static.
        speed_mps: f64,
        /// Seconds into the cycle at t = 0: the obstacle is at time t where one of phase 0
        /// is at t + `phase_s` (the cycle lasts 2 x lane length / `speed_mps`).
        phase_s: f64,
    },
}

impl Obstacle {
    /// Whether the obstacle ever moves.
    pub fn is_moving(&self) -> bool {
        match self.motion {
            Motion::Static => false,
            Motion::Rotate { omega_radps, .. } => omega_radps != 0.0,
            Motion::Shuttle {
                to_x_m,
                to_y_m,
                speed_mps,
                ..
            } => speed_mps > 0.0 && (to_x_m != self.x0_m || to_y_m != self.y0_m),
        }
    }

    /// Pose and velocity at world time `t_s`.
    pub fn state_at(&self, t_s: f64) -> ObstacleState {
        let mut st = ObstacleState {
            shape: self.shape,
            x_m: self.x0_m,
            y_m: self.y0_m,
            angle_rad: self.angle0_rad,
            vx_mps: 0.0,
            vy_mps: 0.0,
            omega_radps: 0.0,
        };
        match self.motion {
            Motion::Static => {}
            Motion::Rotate {
                pivot_x_m,
                pivot_y_m,
                omega_radps,
            } => {
                let (s, c) = (omega_radps * t_s).sin_cos();
                let rx = self.x0_m - pivot_x_m;
                let ry = self.y0_m - pivot_y_m;
                let (qx, qy) = (c * rx - s * ry, s * rx + c * ry);
                st.x_m = pivot_x_m + qx;
                st.y_m = pivot_y_m + qy;
                st.angle_rad = self.angle0_rad + omega_radps * t_s;
                st.vx_mps = -omega_radps * qy;
                st.vy_mps = omega_radps * qx;
                st.omega_radps = omega_radps;
            }
            Motion::Shuttle { .. } if !self.is_moving() => {}
            Motion::Shuttle {
                to_x_m,
                to_y_m,
                speed_mps,
                phase_s,
            } => {
                let (dx, dy) = (to_x_m - self.x0_m, to_y_m - self.y0_m);
                let len = dx.hypot(dy);
                let (ux, uy) = (dx / len, dy / len);
                let period = 2.0 * len / speed_mps;
                let s = (t_s + phase_s).rem_euclid(period) * speed_mps;
                let (along, sign) = if s <= len {
                    (s, 1.0)
                } else {
                    (2.0 * len - s, -1.0)
                };
                st.x_m = self.x0_m + ux * along;
                st.y_m = self.y0_m + uy * along;
                st.vx_mps = sign * ux * speed_mps;
                st.vy_mps = sign * uy * speed_mps;
            }
        }
        st
    }

    /// A lower bound on the distance from (px, py) to the obstacle over all time (exact for
    /// discs). Used to check that the start pose is clear of every obstacle's swept region,
    /// so respawning the robot there is safe at any world time.
    pub fn swept_clearance_m(&self, px: f64, py: f64) -> f64 {
        let rb = self.shape.bounding_radius_m();
        match self.motion {
            _ if !self.is_moving() => self.state_at(0.0).signed_distance_m(px, py),
            Motion::Rotate {
                pivot_x_m,
                pivot_y_m,
                ..
            } => {
                let rho = (self.x0_m - pivot_x_m).hypot(self.y0_m - pivot_y_m);
                let d = (px - pivot_x_m).hypot(py - pivot_y_m);
                (d - rho).abs() - rb
            }
            Motion::Shuttle { to_x_m, to_y_m, .. } => {
                point_segment_distance_m(px, py, (self.x0_m, self.y0_m), (to_x_m, to_y_m)) - rb
            }
            Motion::Static => unreachable!("handled by the first arm"),
        }
    }

    /// Axis-aligned bounds of everything the obstacle ever covers, (min_x, min_y, max_x, max_y).
    pub fn swept_bounds_m(&self) -> (f64, f64, f64, f64) {
        let rb = self.shape.bounding_radius_m();
        match self.motion {
            _ if !self.is_moving() => state_bounds(&self.state_at(0.0)),
            Motion::Rotate {
                pivot_x_m,
                pivot_y_m,
                ..
            } => {
                let reach = (self.x0_m - pivot_x_m).hypot(self.y0_m - pivot_y_m) + rb;
                (
                    pivot_x_m - reach,
                    pivot_y_m - reach,
                    pivot_x_m + reach,
                    pivot_y_m + reach,
                )
            }
            Motion::Shuttle { to_x_m, to_y_m, .. } => {
                // The orientation is fixed, so the union of the two end poses' bounds
                // contains the whole (convex) sweep.
                let a = state_bounds(&self.state_at(0.0));
                let mut end = self.state_at(0.0);
                end.x_m = to_x_m;
                end.y_m = to_y_m;
                let b = state_bounds(&end);
                (a.0.min(b.0), a.1.min(b.1), a.2.max(b.2), a.3.max(b.3))
            }
            Motion::Static => unreachable!("handled by the first arm"),
        }
    }
}

fn state_bounds(st: &ObstacleState) -> (f64, f64, f64, f64) {
    match (st.shape, st.corners()) {
        (Shape::Circle { radius_m }, _) => (
            st.x_m - radius_m,
            st.y_m - radius_m,
            st.x_m + radius_m,
            st.y_m + radius_m,
        ),
        (_, Some(cs)) => cs.iter().fold(
            (
                f64::INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
            ),
            |b, &(x, y)| (b.0.min(x), b.1.min(y), b.2.max(x), b.3.max(y)),
        ),
        (Shape::Rect { .. }, None) => unreachable!("a rectangle always has corners"),
    }
}

/// Euclidean distance from a point to a segment.
pub fn point_segment_distance_m(px: f64, py: f64, a: (f64, f64), b: (f64, f64)) -> f64 {
    let (abx, aby) = (b.0 - a.0, b.1 - a.1);
    let len2 = abx * abx + aby * aby;
    let t = if len2 > 0.0 {
        (((px - a.0) * abx + (py - a.1) * aby) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (px - a.0 - t * abx).hypot(py - a.1 - t * aby)
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle_rad(a: f64) -> f64 {
    // Leave angles already in range untouched, bit for bit.
    if a > -std::f64::consts::PI && a <= std::f64::consts::PI {
        return a;
    }
    let w = (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI {
        w + std::f64::consts::TAU
    } else {
        w
    }
}

/// Distance from (x, y) to the nearest of the arena's walls and the given obstacles
/// (negative inside an obstacle or outside the arena).
pub fn clearance_m(half_size_m: f64, obstacles: &[ObstacleState], x: f64, y: f64) -> f64 {
    let wall = (half_size_m - x.abs()).min(half_size_m - y.abs());
    obstacles
        .iter()
        .map(|o| o.signed_distance_m(x, y))
        .fold(wall, f64::min)
}

/// An obstacle now as the NMPC expert consumes it: every point within `radius_m` of a
/// rectangle with half extents (`half_x_m`, `half_y_m`) about (`x_m`, `y_m`), turned by
/// `angle_rad` (a disc has extents 0, a box radius 0), moving as a rigid body with its centre's
/// velocity and turn rate `omega_radps`. One per obstacle of the scenario; arena walls are not
/// included (the expert has the arena as a constraint).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RoundedBox {
    /// x of the centre, world frame, metres.
    pub x_m: f64,
    /// y of the centre, world frame, metres.
    pub y_m: f64,
    /// Orientation of the rectangle, radians counter-clockwise from the world x axis (0 for
    /// a disc, whose orientation is invisible).
    pub angle_rad: f64,
    /// Half extent of the rectangle along its own x axis, metres (0 for a disc).
    pub half_x_m: f64,
    /// Half extent of the rectangle along its own y axis, metres (0 for a disc).
    pub half_y_m: f64,
    /// Rounding: the obstacle is every point within this distance of the rectangle, metres
    /// (a disc's radius; 0 for a box).
    pub radius_m: f64,
    /// x velocity of the centre, world frame, m/s.
    pub vx_mps: f64,
    /// y velocity of the centre, world frame, m/s.
    pub vy_mps: f64,
    /// Turn rate, rad/s counter-clockwise: a rotating box's; 0 for a disc (its rotation is
    /// invisible) and for static and shuttling obstacles.
    pub omega_radps: f64,
}
