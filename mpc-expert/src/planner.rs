//! Global reference for the NMPC: Dijkstra on an occupancy grid of the known obstacles, and the
//! look-ahead point on the resulting shortest path.
//!
//! Tracking the bare goal deadlocks behind obstacles (tracking and obstacle terms balance and
//! the robot stops; docs/architecture.md, Calibration), so the expert tracks a point
//! `lookahead_m` ahead on a grid path instead. The grid is a cost map, not a hard mask: cells
//! closer than the robot radius to an obstacle or wall are very expensive (so a robot or goal
//! that sits inside the inflated region still gets a path out), and a band of
//! `planner_margin_m` beyond costs a little extra so paths keep some distance. Dijkstra runs
//! from the goal, so one field serves every start position; fields are cached per (world, goal,
//! obstacles).

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use shm_types::ExpertWorld;

use crate::config::MpcParams;
use crate::obstacle::Obstacle;

/// Cost factor of cells that the robot cannot occupy.
const LETHAL_FACTOR: f32 = 1000.0;
/// Extra cost factor at the inner edge of the margin band, falling linearly to 0 at its
/// outer edge.
const BAND_GAIN: f32 = 3.0;
/// Fields kept for different (goal, obstacles) keys: several actors share one expert.
const CACHE_SIZE: usize = 8;

/// Distance-to-goal field on the grid.
#[derive(Clone, Debug)]
pub struct GoalField {
    key: Vec<u64>,
    nx: usize,
    ny: usize,
    origin: [f64; 2],
    res: f64,
    goal: [f64; 2],
    goal_cell: usize,
    cost: Vec<f32>,
    dist: Vec<f32>,
}

#[derive(PartialEq)]
struct Entry(f32, usize);
impl Eq for Entry {}
impl Ord for Entry {
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.total_cmp(&self.0).then_with(|| o.1.cmp(&self.1))
    }
}
impl PartialOrd for Entry {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

const NEIGHBOURS: [(i64, i64, f32); 8] = [
    (1, 0, 1.0),
    (-1, 0, 1.0),
    (0, 1, 1.0),
    (0, -1, 1.0),
    (1, 1, std::f32::consts::SQRT_2),
    (1, -1, std::f32::consts::SQRT_2),
    (-1, 1, std::f32::consts::SQRT_2),
    (-1, -1, std::f32::consts::SQRT_2),
];

fn cache_key(world: &ExpertWorld, goal: [f64; 2], obstacles: &[Obstacle]) -> Vec<u64> {
    let w = world;
    let mut k: Vec<u64> = [
        w.arena_x_m[0],
        w.arena_x_m[1],
        w.arena_y_m[0],
        w.arena_y_m[1],
    ]
    .into_iter()
    .chain([w.robot_radius_m, goal[0], goal[1]])
    .map(f64::to_bits)
    .collect();
    for o in obstacles {
        k.extend([o.x, o.y, o.r, o.half_x, o.half_y, o.angle].map(f64::to_bits));
    }
    k
}

impl GoalField {
    /// Builds the cost map and runs Dijkstra from the goal's cell.
    pub fn build(p: &MpcParams, w: &ExpertWorld, goal: [f64; 2], obstacles: &[Obstacle]) -> Self {
        let res = p.planner_resolution_m;
        let origin = [w.arena_x_m[0], w.arena_y_m[0]];
        let nx = ((w.arena_x_m[1] - origin[0]) / res).ceil().max(1.0) as usize;
        let ny = ((w.arena_y_m[1] - origin[1]) / res).ceil().max(1.0) as usize;
        let mut cost = vec![1.0f32; nx * ny];
        for iy in 0..ny {
            for ix in 0..nx {
                let c = [
                    origin[0] + (ix as f64 + 0.5) * res,
                    origin[1] + (iy as f64 + 0.5) * res,
                ];
                let mut clear = (c[0] - w.arena_x_m[0])
                    .min(w.arena_x_m[1] - c[0])
                    .min(c[1] - w.arena_y_m[0])
                    .min(w.arena_y_m[1] - c[1]);
                for o in obstacles {
                    clear = clear.min(o.surface_distance(c, 0.0));
                }
                clear -= w.robot_radius_m;
                cost[iy * nx + ix] = if clear < 0.0 {
                    LETHAL_FACTOR
                } else if clear < p.planner_margin_m {
                    1.0 + BAND_GAIN * (1.0 - (clear / p.planner_margin_m) as f32)
                } else {
                    1.0
                };
            }
        }
        let mut f = Self {
            key: cache_key(w, goal, obstacles),
            nx,
            ny,
            origin,
            res,
            goal,
            goal_cell: 0,
            cost,
            dist: vec![f32::INFINITY; nx * ny],
        };
        f.goal_cell = f.cell_of(goal);
        f.dijkstra();
        f
    }

    fn cell_of(&self, p: [f64; 2]) -> usize {
        let ix = ((p[0] - self.origin[0]) / self.res)
            .floor()
            .clamp(0.0, (self.nx - 1) as f64) as usize;
        let iy = ((p[1] - self.origin[1]) / self.res)
            .floor()
            .clamp(0.0, (self.ny - 1) as f64) as usize;
        iy * self.nx + ix
    }

    fn centre(&self, cell: usize) -> [f64; 2] {
        let (ix, iy) = (cell % self.nx, cell / self.nx);
        [
            self.origin[0] + (ix as f64 + 0.5) * self.res,
            self.origin[1] + (iy as f64 + 0.5) * self.res,
        ]
    }

    fn neighbours(&self, cell: usize) -> impl Iterator<Item = (usize, f32)> + '_ {
        let (ix, iy) = ((cell % self.nx) as i64, (cell / self.nx) as i64);
        NEIGHBOURS.iter().filter_map(move |&(dx, dy, len)| {
            let (jx, jy) = (ix + dx, iy + dy);
            if jx < 0 || jy < 0 || jx >= self.nx as i64 || jy >= self.ny as i64 {
                return None;
            }
            let j = jy as usize * self.nx + jx as usize;
            Some((j, len * 0.5 * (self.cost[cell] + self.cost[j])))
        })
    }

    fn dijkstra(&mut self) {
        let mut heap = BinaryHeap::with_capacity(self.nx * 4);
        self.dist[self.goal_cell] = 0.0;
        heap.push(Entry(0.0, self.goal_cell));
        while let Some(Entry(d, c)) = heap.pop() {
            if d > self.dist[c] {
                continue;
            }
            let nbs: [(usize, f32); 8] = {
                let mut a = [(usize::MAX, 0.0f32); 8];
                for (slot, nb) in a.iter_mut().zip(self.neighbours(c)) {
                    *slot = nb;
                }
                a
            };
            for (j, w) in nbs {
                if j == usize::MAX {
                    continue;
                }
                let nd = d + w;
                if nd < self.dist[j] {
                    self.dist[j] = nd;
                    heap.push(Entry(nd, j));
                }
            }
        }
    }

    /// Grid path cost from `p` to the goal, in metres weighted by the cost map.
    pub fn cost_to_go(&self, p: [f64; 2]) -> f64 {
        self.dist[self.cell_of(p)] as f64 * self.res
    }

    /// The point `lookahead` metres of arc along the grid path from `start`, or the goal
    /// itself when the path is shorter.
    pub fn lookahead(&self, start: [f64; 2], lookahead: f64) -> [f64; 2] {
        let mut cell = self.cell_of(start);
        let mut prev = start;
        let mut arc = 0.0;
        // Steepest descent on an exact Dijkstra field ends at the goal; the step cap only
        // guards against a corrupt field.
        for _ in 0..(self.nx * self.ny) {
            if cell == self.goal_cell {
                break;
            }
            let next = self
                .neighbours(cell)
                .min_by(|a, b| (self.dist[a.0] + a.1).total_cmp(&(self.dist[b.0] + b.1)))
                .map(|(j, _)| j);
            let Some(next) = next else { break };
            if self.dist[next] >= self.dist[cell] {
                break;
            }
            let c = self.centre(next);
            let seg = (c[0] - prev[0]).hypot(c[1] - prev[1]);
            if arc + seg >= lookahead {
                let t = (lookahead - arc) / seg.max(1e-12);
                return [
                    prev[0] + t * (c[0] - prev[0]),
                    prev[1] + t * (c[1] - prev[1]),
                ];
            }
            arc += seg;
            prev = c;
            cell = next;
        }
        self.goal
    }

    /// The path from `start` to the goal as cell centres (for inspection and tests).
    pub fn path(&self, start: [f64; 2]) -> Vec<[f64; 2]> {
        let mut out = vec![start];
        let mut cell = self.cell_of(start);
        for _ in 0..(self.nx * self.ny) {
            if cell == self.goal_cell {
                break;
            }
            let Some((next, _)) = self
                .neighbours(cell)
                .min_by(|a, b| (self.dist[a.0] + a.1).total_cmp(&(self.dist[b.0] + b.1)))
            else {
                break;
            };
            if self.dist[next] >= self.dist[cell] {
                break;
            }
            out.push(self.centre(next));
            cell = next;
        }
        out.push(self.goal);
        out
    }
}

/// A small cache of goal fields, so repeated requests for one goal skip Dijkstra.
#[derive(Default)]
pub struct Planner {
    fields: Vec<GoalField>,
    builds: u64,
}

impl Planner {
    /// The field for this world, goal and obstacles (current positions), built if not cached.
    pub fn field(
        &mut self,
        p: &MpcParams,
        world: &ExpertWorld,
        goal: [f64; 2],
        obstacles: &[Obstacle],
    ) -> &GoalField {
        let key = cache_key(world, goal, obstacles);
        if let Some(i) = self.fields.iter().position(|f| f.key == key) {
            let f = self.fields.remove(i);
            self.fields.push(f);
        } else {
            if self.fields.len() >= CACHE_SIZE {
                self.fields.remove(0);
            }
            self.fields
                .push(GoalField::build(p, world, goal, obstacles));
            self.builds += 1;
        }
        self.fields.last().unwrap()
    }

    /// How many fields were built so far (cache misses).
    pub fn builds(&self) -> u64 {
        self.builds
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::expert_world::static_world;

    fn min_clearance(path: &[[f64; 2]], o: &Obstacle) -> f64 {
        path.iter()
            .map(|&q| o.surface_distance(q, 0.0))
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn free_space_path_is_nearly_straight() {
        let p = MpcParams::default();
        let w = static_world();
        let f = GoalField::build(&p, &w, [2.0, 0.0], &[]);
        // 8-connected grid distance over a straight line is exact along an axis.
        assert!(
            (f.cost_to_go([-2.0, 0.0]) - 4.0).abs() < 0.1,
            "{}",
            f.cost_to_go([-2.0, 0.0])
        );
        let la = f.lookahead([-2.0, 0.0], 1.2);
        assert!((la[0] + 0.8).abs() < 0.06 && la[1].abs() < 0.06, "{la:?}");
    }

    #[test]
    fn path_goes_around_an_obstacle_with_clearance() {
        let p = MpcParams::default();
        let w = static_world();
        let o = Obstacle::fixed(0.0, 0.0, 0.5);
        let f = GoalField::build(&p, &w, [2.0, 0.0], &[o]);
        let path = f.path([-2.0, 0.0]);
        assert!(
            min_clearance(&path, &o) >= w.robot_radius_m,
            "path clips the obstacle"
        );
        // Detour is longer than the straight line but not absurdly.
        let len: f64 = path
            .windows(2)
            .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
            .sum();
        assert!(len > 4.0 && len < 5.5, "{len}");
        let la = f.lookahead([-0.9, 0.0], 1.2);
        assert!(
            la[1].abs() > 0.5,
            "look-ahead should be beside the obstacle, got {la:?}"
        );
    }

    #[test]
    fn start_inside_an_inflated_obstacle_still_has_a_path() {
        let p = MpcParams::default();
        let w = static_world();
        let o = Obstacle::fixed(0.0, 0.0, 0.5);
        let f = GoalField::build(&p, &w, [2.0, 2.0], &[o]);
        let path = f.path([0.6, 0.0]);
        assert_eq!(*path.last().unwrap(), [2.0, 2.0]);
        assert!(f.cost_to_go([0.6, 0.0]).is_finite());
    }

    #[test]
    fn cache_reuses_fields() {
        let p = MpcParams::default();
        let w = static_world();
        let mut pl = Planner::default();
        let obs = [Obstacle::fixed(0.0, 0.0, 0.3)];
        pl.field(&p, &w, [1.0, 1.0], &obs);
        pl.field(&p, &w, [1.0, 1.0], &obs);
        assert_eq!(pl.builds(), 1);
        pl.field(&p, &w, [1.0, -1.0], &obs);
        assert_eq!(pl.builds(), 2);
        // Another actor's world with the same goal and obstacles is another field.
        let big = ExpertWorld {
            arena_x_m: [-4.0, 4.0],
            robot_radius_m: 0.22,
            ..w
        };
        let f = pl.field(&p, &big, [1.0, -1.0], &obs);
        assert_eq!(f.origin, [-4.0, -3.0]);
        assert_eq!(pl.builds(), 3);
    }
}
