//! Helpers shared by the integration tests: small scenarios and analytic ray distances.
#![allow(dead_code)]

use navsim::Scenario;

/// A scenario from TOML text (panics with the loader's message on error).
pub fn scenario(text: &str) -> Scenario {
    Scenario::from_toml_str(text, "test.toml").unwrap_or_else(|e| panic!("{e}"))
}

/// Distance along the unit ray (o, d) to the inner faces of a square arena [-h, h]^2.
pub fn ray_to_arena(o: (f64, f64), d: (f64, f64), h: f64) -> f64 {
    let mut t = f64::INFINITY;
    for (oc, dc) in [(o.0, d.0), (o.1, d.1)] {
        if dc > 1e-12 {
            t = t.min((h - oc) / dc);
        } else if dc < -1e-12 {
            t = t.min((-h - oc) / dc);
        }
    }
    t
}

/// Distance along the unit ray to a disc (None if missed or behind).
pub fn ray_to_circle(o: (f64, f64), d: (f64, f64), c: (f64, f64), r: f64) -> Option<f64> {
    let (mx, my) = (c.0 - o.0, c.1 - o.1);
    let b = mx * d.0 + my * d.1;
    let disc = b * b - (mx * mx + my * my - r * r);
    if disc < 0.0 {
        return None;
    }
    let t = b - disc.sqrt();
    (t >= 0.0).then_some(t)
}

/// Distance along the unit ray to an oriented box (slab method in the box frame).
pub fn ray_to_box(
    o: (f64, f64),
    d: (f64, f64),
    c: (f64, f64),
    half: (f64, f64),
    angle: f64,
) -> Option<f64> {
    let (s, co) = angle.sin_cos();
    let rot = |v: (f64, f64)| (co * v.0 + s * v.1, -s * v.0 + co * v.1);
    let lo = rot((o.0 - c.0, o.1 - c.1));
    let ld = rot(d);
    let (mut tmin, mut tmax) = (f64::NEG_INFINITY, f64::INFINITY);
    for (oc, dc, h) in [(lo.0, ld.0, half.0), (lo.1, ld.1, half.1)] {
        if dc.abs() < 1e-12 {
            if oc.abs() > h {
                return None;
            }
        } else {
            let (a, b) = ((-h - oc) / dc, (h - oc) / dc);
            tmin = tmin.max(a.min(b));
            tmax = tmax.min(a.max(b));
        }
    }
    (tmax >= tmin && tmin >= 0.0).then_some(tmin)
}

/// Beam i's world direction for a robot heading `theta`.
pub fn beam_dir(theta: f64, i: usize) -> (f64, f64) {
    let a = theta + i as f64 * std::f64::consts::TAU / 20.0;
    (a.cos(), a.sin())
}
