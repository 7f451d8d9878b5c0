//! Line charts with a standard-error band per line, as PNG: the report's learning curves.
//!
//! Drawn with plotters' primitives and the simulator's built-in pixel font, so no system
//! font packages are needed (the same reason the episode pictures draw their own glyphs).

use std::path::Path;

use navsim::draw_text;
use plotters::prelude::*;

use super::stats::CurvePoint;
use launcher::error::{Error, Result};

const WIDTH_PX: u32 = 900;
const HEIGHT_PX: u32 = 560;
const LEFT_PX: i32 = 70;
const RIGHT_PX: i32 = 24;
const TOP_PX: i32 = 60;
const BOTTOM_PX: i32 = 56;

/// Colour-blind-safe palette (Okabe-Ito), one colour per line in order.
const PALETTE: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(120, 120, 120),
    RGBColor(0, 0, 0),
];

/// One line of a chart.
pub struct Series {
    /// The legend's text for the line, e.g. a cell's name.
    pub label: String,
    /// The line's points in env-step order; each point's standard error draws the band.
    pub points: Vec<CurvePoint>,
}

/// What a chart shows.
pub struct Chart<'a> {
    /// Drawn at the top left, e.g. `static: evaluation success`.
    pub title: &'a str,
    /// Written under the x axis (the x axis is always env steps).
    pub x_label: &'a str,
    /// Written above the y axis, with its unit, e.g. `success %`.
    pub y_label: &'a str,
    /// Fixed y range in displayed units, after `y_scale` (e.g. 0..100 for percentages), else
    /// the data's range.
    pub y_range: Option<(f64, f64)>,
    /// Multiplies every y value (100 for rates shown in percent).
    pub y_scale: f64,
}

struct Frame {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
}

impl Frame {
    fn px(&self, x: f64, y: f64) -> (i32, i32) {
        let w = (WIDTH_PX as i32 - LEFT_PX - RIGHT_PX) as f64;
        let h = (HEIGHT_PX as i32 - TOP_PX - BOTTOM_PX) as f64;
        (
            LEFT_PX + ((x - self.x0) / (self.x1 - self.x0) * w).round() as i32,
            TOP_PX + ((self.y1 - y) / (self.y1 - self.y0) * h).round() as i32,
        )
    }
}

/// "Nice" tick spacing for a range: 1, 2 or 5 times a power of ten, about `n` ticks.
fn tick_step(span: f64, n: f64) -> f64 {
    let raw = (span / n).max(f64::MIN_POSITIVE);
    let p = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * p)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * p)
}

fn tick_text(v: f64, step: f64) -> String {
    // Ticks are accumulated in steps: snap the rounding error (and -0) away.
    let v = (v / step).round() * step + 0.0;
    if v.abs() >= 1000.0 && step >= 1000.0 {
        format!("{}K", (v / 1000.0).round())
    } else if step >= 1.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.1}")
    }
}

/// Draws `series` into a PNG at `path`; lines with fewer than two seeds have no band.
pub fn line_chart(path: &Path, chart: &Chart<'_>, series: &[Series]) -> Result<()> {
    let err =
        |e: &dyn std::fmt::Display| Error::Run(format!("cannot draw {}: {e}", path.display()));
    let root = BitMapBackend::new(path, (WIDTH_PX, HEIGHT_PX)).into_drawing_area();
    draw(&root, chart, series).map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;
type DrawResult<'a> =
    Result<(), DrawingAreaErrorKind<<BitMapBackend<'a> as DrawingBackend>::ErrorType>>;

fn draw<'a>(root: &Area<'a>, chart: &Chart<'_>, series: &[Series]) -> DrawResult<'a> {
    root.fill(&WHITE)?;
    let all = series.iter().flat_map(|s| s.points.iter());
    let x1 = all.clone().map(|p| p.env_steps as f64).fold(1.0, f64::max);
    let (y0, y1) = chart.y_range.unwrap_or_else(|| {
        let ys = all.clone().flat_map(|p| {
            let se = p.value.se.unwrap_or(0.0);
            [p.value.mean - se, p.value.mean + se].map(|v| v * chart.y_scale)
        });
        let (lo, hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
        if lo.is_finite() && hi > lo {
            let pad = 0.05 * (hi - lo);
            (lo - pad, hi + pad)
        } else {
            (-1.0, 1.0)
        }
    });
    let f = Frame {
        x0: 0.0,
        x1,
        y0,
        y1,
    };
    let grey = RGBColor(200, 200, 200);
    let ink = RGBColor(40, 40, 40);

    // Grid and ticks.
    let ystep = tick_step(y1 - y0, 5.0);
    let mut y = (y0 / ystep).ceil() * ystep;
    while y <= y1 + 1e-9 {
        let (a, b) = (f.px(f.x0, y), f.px(f.x1, y));
        root.draw(&PathElement::new(vec![a, b], grey))?;
        let text = tick_text(y, ystep);
        draw_text(
            root,
            &text,
            (a.0 - 8 - 8 * text.len() as i32, a.1 - 5),
            2,
            &ink,
        )?;
        y += ystep;
    }
    let xstep = tick_step(x1, 6.0);
    let mut x = 0.0;
    while x <= x1 + 1e-9 {
        let (a, b) = (f.px(x, f.y0), f.px(x, f.y1));
        root.draw(&PathElement::new(vec![a, b], grey))?;
        let text = tick_text(x, xstep);
        draw_text(root, &text, (a.0 - 4 * text.len() as i32, a.1 + 8), 2, &ink)?;
        x += xstep;
    }
    let (bl, tr) = (f.px(f.x0, f.y0), f.px(f.x1, f.y1));
    root.draw(&Rectangle::new([(bl.0, tr.1), (tr.0, bl.1)], ink))?;

    // Bands first, then lines on top.
    for (i, s) in series.iter().enumerate() {
        let c = PALETTE[i % PALETTE.len()];
        let banded: Vec<&CurvePoint> = s.points.iter().filter(|p| p.value.se.is_some()).collect();
        if banded.len() >= 2 {
            let y = |p: &CurvePoint, sign: f64| {
                chart.y_scale * (p.value.mean + sign * p.value.se.unwrap_or(0.0))
            };
            let mut polygon: Vec<(i32, i32)> = banded
                .iter()
                .map(|p| f.px(p.env_steps as f64, y(p, 1.0)))
                .collect();
            polygon.extend(
                banded
                    .iter()
                    .rev()
                    .map(|p| f.px(p.env_steps as f64, y(p, -1.0))),
            );
            root.draw(&Polygon::new(polygon, c.mix(0.18).filled()))?;
        }
    }
    for (i, s) in series.iter().enumerate() {
        let c = PALETTE[i % PALETTE.len()];
        let line: Vec<(i32, i32)> = s
            .points
            .iter()
            .map(|p| f.px(p.env_steps as f64, chart.y_scale * p.value.mean))
            .collect();
        root.draw(&PathElement::new(line.clone(), c.stroke_width(3)))?;
        for p in line {
            root.draw(&Circle::new(p, 3, c.filled()))?;
        }
    }

    // Title, axis labels, legend.
    draw_text(root, chart.title, (LEFT_PX, 12), 3, &ink)?;
    let xl = (
        WIDTH_PX as i32 / 2 - 4 * chart.x_label.len() as i32,
        HEIGHT_PX as i32 - 22,
    );
    draw_text(root, chart.x_label, xl, 2, &ink)?;
    draw_text(root, chart.y_label, (6, TOP_PX - 24), 2, &ink)?;
    for (i, s) in series.iter().enumerate() {
        let c = PALETTE[i % PALETTE.len()];
        let at = (LEFT_PX + 14, TOP_PX + 12 + 18 * i as i32);
        root.draw(&Rectangle::new([at, (at.0 + 18, at.1 + 10)], c.filled()))?;
        draw_text(root, &s.label, (at.0 + 26, at.1), 2, &ink)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::MeanSe;

    #[test]
    fn ticks_are_one_two_or_five_times_a_power_of_ten() {
        assert_eq!(tick_step(100.0, 5.0), 20.0);
        assert_eq!(tick_step(100_000.0, 6.0), 20_000.0);
        assert_eq!(tick_step(0.9, 5.0), 0.2);
        assert_eq!(tick_text(40_000.0, 20_000.0), "40K");
        assert_eq!(tick_text(-1e-13, 500.0), "0");
    }

    #[test]
    fn a_chart_is_a_png_whose_pixels_show_each_line_colour() {
        let path = std::env::temp_dir().join(format!("mpcnav-chart-{}.png", std::process::id()));
        let pts = |v: [f64; 3]| {
            v.iter()
                .enumerate()
                .map(|(i, m)| CurvePoint {
                    env_steps: 1000 * (i as u64 + 1),
                    value: MeanSe {
                        mean: *m,
                        se: Some(0.05),
                        n: 3,
                    },
                })
                .collect()
        };
        let series = [
            Series {
                label: "MPC_SAC".into(),
                points: pts([0.2, 0.5, 0.8]),
            },
            Series {
                label: "SAC".into(),
                points: pts([0.0, 0.1, 0.1]),
            },
        ];
        let chart = Chart {
            title: "static",
            x_label: "env steps",
            y_label: "success %",
            y_range: Some((0.0, 100.0)),
            y_scale: 100.0,
        };
        line_chart(&path, &chart, &series).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        // The same chart in memory: the pixel at each data point has its line's colour.
        let mut rgb = vec![0u8; (WIDTH_PX * HEIGHT_PX * 3) as usize];
        {
            let root =
                BitMapBackend::with_buffer(&mut rgb, (WIDTH_PX, HEIGHT_PX)).into_drawing_area();
            draw(&root, &chart, &series).unwrap();
            root.present().unwrap();
        }
        let frame = Frame {
            x0: 0.0,
            x1: 3000.0,
            y0: 0.0,
            y1: 100.0,
        };
        let pixel = |x: f64, y: f64| {
            let (px, py) = frame.px(x, y);
            let i = ((py as u32 * WIDTH_PX + px as u32) * 3) as usize;
            RGBColor(rgb[i], rgb[i + 1], rgb[i + 2])
        };
        assert_eq!(pixel(2000.0, 50.0), PALETTE[0]);
        assert_eq!(pixel(3000.0 - 1.0, 80.0), PALETTE[0]);
        assert_eq!(pixel(2000.0, 10.0), PALETTE[1]);
        // Off the lines but inside the first band (mean 50 +- 5): a light tint, not white.
        let tint = pixel(2000.0, 53.0);
        assert!(tint != WHITE && tint != PALETTE[0], "{tint:?}");
        std::fs::remove_file(&path).unwrap();
    }
}
