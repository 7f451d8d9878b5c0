//! Bird's-eye PNG of an episode, in the style of the paper's Fig. 3: arena, obstacles
//! (moving ones drawn at a few instants, older ones fainter), goals, the path coloured by
//! forward / backward motion, heading arrows and step numbers.
//!
//! Text uses a built-in 3x5 pixel font (see `font.rs`) so that no system font libraries
//! (fontconfig, freetype) are needed: the crate builds on a fresh machine with cargo alone.

use std::path::Path;

use plotters::prelude::*;

use crate::font::draw_text;
use crate::geometry::{ObstacleState, Shape};
use crate::scenario::Scenario;
use crate::trace::EpisodeTrace;

/// Why a picture could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot render `{path}`: {reason}")]
pub struct RenderError {
    /// The file the picture was to be written to, or `(in memory)` for [`render_rgb`].
    pub path: String,
    /// What went wrong, as the drawing backend reports it (e.g. a directory that does not
    /// exist).
    pub reason: String,
}

const SIZE_PX: u32 = 640;
const MARGIN_PX: f64 = 28.0;
const FORWARD: RGBColor = RGBColor(25, 90, 210);
const BACKWARD: RGBColor = RGBColor(225, 70, 20);
const STATIC_OBS: RGBColor = RGBColor(95, 95, 105);
const MOVING_OBS: RGBColor = RGBColor(130, 60, 170);
const GOAL: RGBColor = RGBColor(20, 150, 60);
/// Instants at which moving obstacles are drawn.
const MOVING_SNAPSHOTS: usize = 4;

/// World-to-pixel mapping (y up in the world, down in the image).
struct View {
    h_m: f64,
    px_per_m: f64,
}

impl View {
    /// The mapping that fits the arena and its walls into the picture, inside the margin.
    fn of_arena(s: &Scenario) -> View {
        let h_m = s.arena.half_size_m + s.arena.wall_thickness_m;
        View {
            h_m,
            px_per_m: (SIZE_PX as f64 - 2.0 * MARGIN_PX) / (2.0 * h_m),
        }
    }
    fn p(&self, x: f64, y: f64) -> (i32, i32) {
        (
            (MARGIN_PX + (x + self.h_m) * self.px_per_m).round() as i32,
            (MARGIN_PX + (self.h_m - y) * self.px_per_m).round() as i32,
        )
    }
    fn len(&self, m: f64) -> i32 {
        (m * self.px_per_m).round().max(1.0) as i32
    }
}

/// Renders `trace` (recorded in `scenario`) to a PNG at `path`.
pub fn render_episode(
    trace: &EpisodeTrace,
    scenario: &Scenario,
    path: impl AsRef<Path>,
) -> Result<(), RenderError> {
    let path = path.as_ref();
    let err = |e: &dyn std::fmt::Display| RenderError {
        path: path.display().to_string(),
        reason: e.to_string(),
    };
    let root = BitMapBackend::new(path, (SIZE_PX, SIZE_PX)).into_drawing_area();
    draw(&root, trace, scenario).map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// Side of a picture in pixels (pictures are square).
pub const PICTURE_SIZE_PX: u32 = SIZE_PX;

/// Renders `trace` (recorded in `scenario`) into memory: `PICTURE_SIZE_PX` rows of
/// `PICTURE_SIZE_PX` RGB pixels, row-major, top row first (the picture `render_episode` writes).
pub fn render_rgb(trace: &EpisodeTrace, scenario: &Scenario) -> Result<Vec<u8>, RenderError> {
    let mut rgb = vec![0u8; (SIZE_PX * SIZE_PX * 3) as usize];
    let err = |e: &dyn std::fmt::Display| RenderError {
        path: "(in memory)".to_string(),
        reason: e.to_string(),
    };
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (SIZE_PX, SIZE_PX)).into_drawing_area();
        draw(&root, trace, scenario).map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    Ok(rgb)
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;
type DrawResult<'a> =
    Result<(), DrawingAreaErrorKind<<BitMapBackend<'a> as DrawingBackend>::ErrorType>>;

/// Draws the whole picture of `trace` in `s`, back to front: each phase paints over the
/// ones before it.
fn draw<'a>(root: &Area<'a>, trace: &EpisodeTrace, s: &Scenario) -> DrawResult<'a> {
    let v = View::of_arena(s);
    // The goals reached, one entry per reaching step: filled circles and the title's count.
    let reached: Vec<(f64, f64)> = trace
        .steps
        .iter()
        .filter(|st| st.goal_reached)
        .map(|st| st.goal)
        .collect();
    draw_arena(root, &v, s)?;
    draw_obstacles(root, &v, trace, s)?;
    draw_goals(root, &v, trace, s, &reached)?;
    draw_path(root, &v, trace)?;
    draw_step_marks(root, &v, trace, s)?;
    draw_start_and_end(root, &v, trace, s)?;
    draw_title_and_legend(root, trace, reached.len())
}

/// The background: white paper, the walls as a dark frame, the free area and a 1 m grid for
/// scale.
fn draw_arena<'a>(root: &Area<'a>, v: &View, s: &Scenario) -> DrawResult<'a> {
    let half = s.arena.half_size_m;
    let h_m = v.h_m;
    root.fill(&WHITE)?;
    root.draw(&Rectangle::new(
        [v.p(-h_m, h_m), v.p(h_m, -h_m)],
        RGBColor(60, 60, 60).filled(),
    ))?;
    root.draw(&Rectangle::new(
        [v.p(-half, half), v.p(half, -half)],
        RGBColor(248, 248, 244).filled(),
    ))?;
    // 1 m grid for scale.
    let grid = RGBColor(225, 225, 220);
    let mut g = (-half).ceil();
    while g <= half {
        root.draw(&PathElement::new(vec![v.p(g, -half), v.p(g, half)], grid))?;
        root.draw(&PathElement::new(vec![v.p(-half, g), v.p(half, g)], grid))?;
        g += 1.0;
    }
    Ok(())
}

/// The obstacles: static ones where they stand (grey), moving ones at
/// `MOVING_SNAPSHOTS` instants spread evenly over the trace's time span (purple, from faint
/// at the start to strong at the end).
fn draw_obstacles<'a>(
    root: &Area<'a>,
    v: &View,
    trace: &EpisodeTrace,
    s: &Scenario,
) -> DrawResult<'a> {
    let (t0, t1) = (trace.start_time_s, trace.end_time_s());
    for m in s.obstacle_models() {
        if m.is_moving() {
            for k in 0..MOVING_SNAPSHOTS {
                let f = k as f64 / (MOVING_SNAPSHOTS - 1) as f64;
                let alpha = 0.15 + 0.55 * f;
                draw_obstacle(
                    root,
                    v,
                    &m.state_at(t0 + f * (t1 - t0)),
                    MOVING_OBS.mix(alpha).filled(),
                )?;
            }
        } else {
            draw_obstacle(root, v, &m.state_at(t0), STATIC_OBS.filled())?;
        }
    }
    Ok(())
}

/// The goals in the order they were in force: each a circle of the goal tolerance (filled
/// once reached, i.e. when it is in `reached`), a centre dot and its number `G1`, `G2`, ...
fn draw_goals<'a>(
    root: &Area<'a>,
    v: &View,
    trace: &EpisodeTrace,
    s: &Scenario,
    reached: &[(f64, f64)],
) -> DrawResult<'a> {
    let tol = v.len(s.task.goal_tolerance_m);
    for (i, g) in trace.goals.iter().enumerate() {
        let c = v.p(g.0, g.1);
        if reached.contains(g) {
            root.draw(&Circle::new(c, tol, GOAL.mix(0.35).filled()))?;
        }
        root.draw(&Circle::new(c, tol, GOAL.stroke_width(2)))?;
        root.draw(&Circle::new(c, 2, GOAL.filled()))?;
        draw_text(
            root,
            &format!("G{}", i + 1),
            (c.0 + tol + 2, c.1 - 6),
            2,
            &GOAL,
        )?;
    }
    Ok(())
}

/// The path: one segment per step, from the pose before it to the pose after it, coloured
/// by the sign of the commanded linear speed (blue forward, orange backward). A respawn
/// draws no segment across the arena: each step starts at its own `from`.
fn draw_path<'a>(root: &Area<'a>, v: &View, trace: &EpisodeTrace) -> DrawResult<'a> {
    for st in &trace.steps {
        let col = if st.action[0] >= 0.0 {
            FORWARD
        } else {
            BACKWARD
        };
        root.draw(&PathElement::new(
            vec![v.p(st.from.x_m, st.from.y_m), v.p(st.pose.x_m, st.pose.y_m)],
            col.stroke_width(2),
        ))?;
    }
    Ok(())
}

/// Marks along the path, step by step: a heading arrow about every thirtieth of the trace,
/// a dot and the step number at round intervals (`pick_label_step`), and a red circled
/// cross at every collision.
fn draw_step_marks<'a>(
    root: &Area<'a>,
    v: &View,
    trace: &EpisodeTrace,
    s: &Scenario,
) -> DrawResult<'a> {
    let n = trace.steps.len().max(1);
    let arrow_every = (n / 30).max(1);
    let label_every = pick_label_step(n);
    for (i, st) in trace.steps.iter().enumerate() {
        let step = i + 1;
        if step % arrow_every == 0 {
            draw_arrow(
                root,
                v,
                st.pose.x_m,
                st.pose.y_m,
                st.pose.theta_rad,
                s.robot.radius_m,
            )?;
        }
        if step % label_every == 0 {
            let c = v.p(st.pose.x_m, st.pose.y_m);
            root.draw(&Circle::new(c, 3, BLACK.filled()))?;
            draw_text(root, &step.to_string(), (c.0 + 5, c.1 + 4), 2, &BLACK)?;
        }
        if st.collided {
            let c = v.p(st.pose.x_m, st.pose.y_m);
            let r = v.len(s.robot.radius_m);
            root.draw(&Circle::new(c, r, RED.stroke_width(2)))?;
            root.draw(&PathElement::new(
                vec![(c.0 - r, c.1 - r), (c.0 + r, c.1 + r)],
                RED.stroke_width(2),
            ))?;
            root.draw(&PathElement::new(
                vec![(c.0 - r, c.1 + r), (c.0 + r, c.1 - r)],
                RED.stroke_width(2),
            ))?;
        }
    }
    Ok(())
}

/// The robot at the start of the trace (a black outline of its disk and a heading arrow)
/// and, if the trace has a step, where it is when the trace stops (a blue outline and a
/// heading arrow: the live frame of a Gymnasium env).
fn draw_start_and_end<'a>(
    root: &Area<'a>,
    v: &View,
    trace: &EpisodeTrace,
    s: &Scenario,
) -> DrawResult<'a> {
    // Start pose: the robot disk and its heading.
    let sp = trace.start;
    root.draw(&Circle::new(
        v.p(sp.x_m, sp.y_m),
        v.len(s.robot.radius_m),
        BLACK.stroke_width(2),
    ))?;
    draw_arrow(
        root,
        v,
        sp.x_m,
        sp.y_m,
        sp.theta_rad,
        s.robot.radius_m * 1.6,
    )?;

    // End pose: where the robot is when the trace stops (the live frame of a Gymnasium env).
    if let Some(end) = trace.steps.last().map(|st| st.pose) {
        root.draw(&Circle::new(
            v.p(end.x_m, end.y_m),
            v.len(s.robot.radius_m),
            FORWARD.mix(0.8).stroke_width(2),
        ))?;
        draw_arrow(
            root,
            v,
            end.x_m,
            end.y_m,
            end.theta_rad,
            s.robot.radius_m * 1.6,
        )?;
    }
    Ok(())
}

/// The top margin: the title (world, steps, goals reached of goals set; `goals_hit` counts
/// the reaching steps) and the legend of the path colours.
fn draw_title_and_legend<'a>(
    root: &Area<'a>,
    trace: &EpisodeTrace,
    goals_hit: usize,
) -> DrawResult<'a> {
    let title = format!(
        "{}  STEPS {}  GOALS {}/{}",
        trace.scenario_name.to_uppercase(),
        trace.steps.len(),
        goals_hit,
        trace.goals.len()
    );
    draw_text(root, &title, (MARGIN_PX as i32, 8), 3, &BLACK)?;
    let lx = SIZE_PX as i32 - 190;
    root.draw(&PathElement::new(
        vec![(lx, 14), (lx + 22, 14)],
        FORWARD.stroke_width(3),
    ))?;
    draw_text(root, "FWD", (lx + 26, 9), 2, &FORWARD)?;
    root.draw(&PathElement::new(
        vec![(lx + 62, 14), (lx + 84, 14)],
        BACKWARD.stroke_width(3),
    ))?;
    draw_text(root, "BACK", (lx + 88, 9), 2, &BACKWARD)?;
    Ok(())
}

/// Label spacing giving roughly ten step numbers, at a round number of steps.
fn pick_label_step(n: usize) -> usize {
    [5, 10, 20, 25, 50, 100, 200, 250, 500, 1000, 2000, 5000]
        .into_iter()
        .find(|k| n / k <= 12)
        .unwrap_or(10_000)
}

/// One obstacle at one instant, filled with `style`: a disc or the rectangle's corners.
fn draw_obstacle<'a>(
    root: &Area<'a>,
    v: &View,
    st: &ObstacleState,
    style: ShapeStyle,
) -> DrawResult<'a> {
    match (st.shape, st.corners()) {
        (Shape::Circle { radius_m }, _) => {
            root.draw(&Circle::new(v.p(st.x_m, st.y_m), v.len(radius_m), style))
        }
        (_, Some(cs)) => root.draw(&Polygon::new(
            cs.iter().map(|&(x, y)| v.p(x, y)).collect::<Vec<_>>(),
            style,
        )),
        (Shape::Rect { .. }, None) => Ok(()),
    }
}

/// A heading arrow of length `len_m` from (x, y) (world frame, metres) at heading `th`
/// (radians counter-clockwise from the world x axis), with a two-stroke head.
fn draw_arrow<'a>(
    root: &Area<'a>,
    v: &View,
    x: f64,
    y: f64,
    th: f64,
    len_m: f64,
) -> DrawResult<'a> {
    let tip = (x + len_m * th.cos(), y + len_m * th.sin());
    let head = 0.4 * len_m;
    let wing = |a: f64| (tip.0 - head * (th + a).cos(), tip.1 - head * (th + a).sin());
    let style = BLACK.mix(0.8).stroke_width(1);
    root.draw(&PathElement::new(vec![v.p(x, y), v.p(tip.0, tip.1)], style))?;
    let (l, r) = (wing(0.5), wing(-0.5));
    root.draw(&PathElement::new(
        vec![v.p(l.0, l.1), v.p(tip.0, tip.1), v.p(r.0, r.1)],
        style,
    ))
}
