//! Obstacles as the expert plans around them: rounded rectangles with a rigid-body
//! constant-velocity prediction, and the one distance every part of the OCP uses.
//!
//! A rounded rectangle (every point within `r` of a rectangle, its *core*) covers the shapes of
//! indoor worlds with one entry each: a pillar is a core of zero extent, a wall or a box a core
//! with `r = 0`. What the cost, the clearance constraint and the planner grid need from a shape
//! is the offset from the nearest point of its core ([`Obstacle::proximity`]): its length minus
//! `r` is the signed distance to the surface, its direction the outward normal. Because the core
//! is convex, the half-space through the nearest core point with that normal is a supporting
//! half-space, so the linearised clearance constraint is conservative for boxes as for discs.

/// An obstacle at the request time with its prediction `centre + v t`, `angle + omega t`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    /// Centre x at the request time, metres.
    pub x: f64,
    /// Centre y at the request time, metres.
    pub y: f64,
    /// Rounding radius around the core, metres (a disc's radius; 0 for a box).
    pub r: f64,
    /// Velocity x of the centre, m/s (0 for static obstacles).
    #[serde(default)]
    pub vx: f64,
    /// Velocity y of the centre, m/s.
    #[serde(default)]
    pub vy: f64,
    /// Half extent of the core along its own x axis, metres (0 for a disc).
    #[serde(default)]
    pub half_x: f64,
    /// Half extent of the core along its own y axis, metres (0 for a disc).
    #[serde(default)]
    pub half_y: f64,
    /// Orientation of the core's x axis at the request time, radians counter-clockwise.
    #[serde(default)]
    pub angle: f64,
    /// Turn rate of the orientation, rad/s.
    #[serde(default)]
    pub omega: f64,
}

impl From<&shm_types::ExpertObstacle> for Obstacle {
    /// An obstacle as an actor's request carries it (single precision on the wire).
    fn from(o: &shm_types::ExpertObstacle) -> Self {
        Self {
            x: o.x_m.into(),
            y: o.y_m.into(),
            r: o.radius_m.into(),
            vx: o.vx_mps.into(),
            vy: o.vy_mps.into(),
            half_x: o.half_x_m.into(),
            half_y: o.half_y_m.into(),
            angle: o.angle_rad.into(),
            omega: o.omega_radps.into(),
        }
    }
}

impl From<&navsim::RoundedBox> for Obstacle {
    /// An obstacle as the simulator shows it to an expert (`mpc-expert eval`, double precision).
    fn from(o: &navsim::RoundedBox) -> Self {
        Self {
            x: o.x_m,
            y: o.y_m,
            r: o.radius_m,
            vx: o.vx_mps,
            vy: o.vy_mps,
            half_x: o.half_x_m,
            half_y: o.half_y_m,
            angle: o.angle_rad,
            omega: o.omega_radps,
        }
    }
}

/// Where a point is relative to an obstacle's core.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Proximity {
    /// From the nearest point of the core's boundary to the point, metres; the point minus the
    /// centre for a disc.
    pub offset: [f64; 2],
    /// Signed length of `offset`: positive outside the core, negative inside. The distance to
    /// the obstacle's surface is `dist - r`, and `offset / dist` is the outward normal.
    pub dist: f64,
}

impl Proximity {
    /// The outward unit normal, or `fallback` where it is undefined (at a disc's centre).
    pub fn normal_or(&self, fallback: [f64; 2]) -> [f64; 2] {
        if self.dist.abs() > 1e-9 {
            [self.offset[0] / self.dist, self.offset[1] / self.dist]
        } else {
            fallback
        }
    }
}

impl Obstacle {
    /// A static disc.
    pub fn fixed(x: f64, y: f64, r: f64) -> Self {
        Self {
            x,
            y,
            r,
            vx: 0.0,
            vy: 0.0,
            half_x: 0.0,
            half_y: 0.0,
            angle: 0.0,
            omega: 0.0,
        }
    }

    /// A static box (rectangle, no rounding) with these half extents, turned by `angle`.
    pub fn fixed_box(x: f64, y: f64, half_x: f64, half_y: f64, angle: f64) -> Self {
        Self {
            half_x,
            half_y,
            angle,
            ..Self::fixed(x, y, 0.0)
        }
    }

    /// Whether the core is a point (a disc, the form every dynamic obstacle of the paper has).
    pub fn is_disc(&self) -> bool {
        self.half_x == 0.0 && self.half_y == 0.0
    }

    /// Whether the prediction moves or turns the obstacle.
    pub fn is_moving(&self) -> bool {
        self.vx != 0.0 || self.vy != 0.0 || (self.omega != 0.0 && !self.is_disc())
    }

    /// Predicted centre `t` seconds after the request.
    pub fn centre_at(&self, t: f64) -> [f64; 2] {
        [self.x + self.vx * t, self.y + self.vy * t]
    }

    /// Where `p` is relative to the predicted core `t` seconds after the request.
    pub fn proximity(&self, p: [f64; 2], t: f64) -> Proximity {
        let c = self.centre_at(t);
        let (ex, ey) = (p[0] - c[0], p[1] - c[1]);
        if self.is_disc() {
            return Proximity {
                offset: [ex, ey],
                dist: ex.hypot(ey),
            };
        }
        let (s, co) = (self.angle + self.omega * t).sin_cos();
        // The point in the core's frame (rotated by -angle).
        let (lx, ly) = (co * ex + s * ey, -s * ex + co * ey);
        let (qx, qy) = (
            lx.clamp(-self.half_x, self.half_x),
            ly.clamp(-self.half_y, self.half_y),
        );
        let (mut dx, mut dy) = (lx - qx, ly - qy);
        let dist = if dx != 0.0 || dy != 0.0 {
            dx.hypot(dy)
        } else {
            // Inside: the nearest boundary point is on the nearest face; the offset from it
            // points inwards and the distance is negative, so offset / dist still points out.
            let (fx, fy) = (self.half_x - lx.abs(), self.half_y - ly.abs());
            if fx <= fy {
                dx = -fx.copysign(lx);
                -fx
            } else {
                dy = -fy.copysign(ly);
                -fy
            }
        };
        Proximity {
            offset: [co * dx - s * dy, s * dx + co * dy],
            dist,
        }
    }

    /// Signed distance from `p` to the predicted surface `t` seconds after the request, metres.
    pub fn surface_distance(&self, p: [f64; 2], t: f64) -> f64 {
        self.proximity(p, t).dist - self.r
    }

    /// Whether every field is a finite number and no size is negative.
    pub fn is_valid(&self) -> bool {
        [
            self.x,
            self.y,
            self.r,
            self.vx,
            self.vy,
            self.half_x,
            self.half_y,
            self.angle,
            self.omega,
        ]
        .iter()
        .all(|v| v.is_finite())
            && self.r >= 0.0
            && self.half_x >= 0.0
            && self.half_y >= 0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distance to a rectangle by brute force: the nearest of many points on its boundary
    /// (sign from an inside test), an implementation that shares nothing with `proximity`.
    fn sampled_distance(o: &Obstacle, p: [f64; 2], t: f64) -> f64 {
        let c = o.centre_at(t);
        let (s, co) = (o.angle + o.omega * t).sin_cos();
        let to_world = |lx: f64, ly: f64| [c[0] + co * lx - s * ly, c[1] + s * lx + co * ly];
        let n = 4000;
        let mut best = f64::INFINITY;
        for i in 0..=n {
            let u = -1.0 + 2.0 * i as f64 / n as f64;
            for q in [
                to_world(u * o.half_x, -o.half_y),
                to_world(u * o.half_x, o.half_y),
                to_world(-o.half_x, u * o.half_y),
                to_world(o.half_x, u * o.half_y),
            ] {
                best = best.min((p[0] - q[0]).hypot(p[1] - q[1]));
            }
        }
        let (ex, ey) = (p[0] - c[0], p[1] - c[1]);
        let (lx, ly) = (co * ex + s * ey, -s * ex + co * ey);
        let inside = lx.abs() < o.half_x && ly.abs() < o.half_y;
        if inside { -best } else { best }
    }

    fn boxes() -> Vec<Obstacle> {
        vec![
            Obstacle::fixed_box(0.3, -0.2, 1.3, 0.08, 0.0),
            Obstacle::fixed_box(-1.0, 0.5, 0.4, 0.9, 0.7),
            Obstacle {
                r: 0.1,
                vx: 0.2,
                vy: -0.3,
                omega: 0.5,
                ..Obstacle::fixed_box(0.0, 0.0, 0.6, 0.25, -2.0)
            },
        ]
    }

    fn points() -> Vec<[f64; 2]> {
        let mut out = Vec::new();
        for i in 0..15 {
            for j in 0..15 {
                out.push([-2.0 + 0.29 * i as f64, -2.0 + 0.27 * j as f64]);
            }
        }
        out
    }

    #[test]
    fn box_distance_matches_a_sampled_boundary() {
        for o in boxes() {
            for t in [0.0, 1.3] {
                for p in points() {
                    let got = o.proximity(p, t).dist;
                    let want = sampled_distance(&o, p, t);
                    assert!(
                        (got - want).abs() < 2e-3,
                        "{o:?} at {p:?}, t {t}: {got} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn normal_is_the_gradient_of_the_distance() {
        let h = 1e-6;
        for o in boxes() {
            for p in points() {
                let pr = o.proximity(p, 0.4);
                let n = pr.normal_or([f64::NAN; 2]);
                let d = |q: [f64; 2]| o.surface_distance(q, 0.4);
                let gx = (d([p[0] + h, p[1]]) - d([p[0] - h, p[1]])) / (2.0 * h);
                let gy = (d([p[0], p[1] + h]) - d([p[0], p[1] - h])) / (2.0 * h);
                // Skip the measure-zero ridges inside the core where two faces are equally near.
                if (gx.hypot(gy) - 1.0).abs() > 1e-4 {
                    continue;
                }
                assert!(
                    (n[0] - gx).abs() < 1e-5 && (n[1] - gy).abs() < 1e-5,
                    "{o:?} at {p:?}: normal {n:?} vs gradient [{gx}, {gy}]"
                );
            }
        }
    }

    #[test]
    fn tangent_half_space_never_admits_a_point_closer_than_it_claims() {
        // n . (q - p) + dist <= true distance of q, for every q: the linearisation is a lower
        // bound (the core is convex), so the clearance rows are conservative.
        for o in boxes() {
            for p in points() {
                let pr = o.proximity(p, 0.0);
                if pr.dist <= 0.0 {
                    continue;
                }
                let n = pr.normal_or([1.0, 0.0]);
                for q in points() {
                    let lin = pr.dist + n[0] * (q[0] - p[0]) + n[1] * (q[1] - p[1]);
                    assert!(
                        lin <= o.proximity(q, 0.0).dist + 1e-9,
                        "{o:?}: {p:?} -> {q:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_disc_is_the_special_case_with_its_centre_as_core() {
        let o = Obstacle {
            vx: 0.1,
            ..Obstacle::fixed(1.0, -0.5, 0.3)
        };
        let pr = o.proximity([2.0, 0.5], 2.0);
        assert_eq!(pr.offset, [2.0 - 1.2, 1.0]);
        assert_eq!(pr.dist, (0.8f64).hypot(1.0));
        assert!(!Obstacle::fixed(0.0, 0.0, 1.0).is_moving());
        assert!(o.is_moving());
        let turning = Obstacle {
            omega: 0.2,
            ..Obstacle::fixed_box(0.0, 0.0, 1.0, 0.1, 0.0)
        };
        assert!(turning.is_moving());
    }
}
