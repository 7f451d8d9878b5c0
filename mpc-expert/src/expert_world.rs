//! The world an expert plans in: the requesting actor's arena, robot radius, actuator limits
//! and control period ([`ExpertWorld`], carried by every request).
//!
//! Nothing of a world is configured in the expert itself, so one expert serves actors in
//! different worlds, and a mismatch between the world the robot is in and the world the expert
//! plans for cannot happen. This module checks a world against the expert's parameters and reads
//! and writes it in the JSON instance format of `mpc-expert solve`.

use navsim::Scenario;
use serde_json::Value;
pub use shm_types::ExpertWorld;

use crate::config::MpcParams;

/// Widest planner grid, in cells along one axis (a 2000 x 2000 grid is 4 M cells, tens of
/// milliseconds of Dijkstra per new goal).
pub const MAX_GRID_CELLS: f64 = 2000.0;

/// The built-in `static` world: what `mpc-expert solve` plans in when an instance names none.
pub fn static_world() -> ExpertWorld {
    Scenario::builtin("static")
        .expect("the built-in static world loads")
        .expert_world()
}

/// Checks `world` (every field, see [`ExpertWorld::validate`]) and that the expert's planner
/// can grid it at `params.planner_resolution_m`.
pub fn check(world: &ExpertWorld, params: &MpcParams) -> Result<(), String> {
    world.validate()?;
    let extent =
        (world.arena_x_m[1] - world.arena_x_m[0]).max(world.arena_y_m[1] - world.arena_y_m[0]);
    if (extent / params.planner_resolution_m).ceil() > MAX_GRID_CELLS {
        return Err(format!(
            "a {extent} m arena at params.planner_resolution_m = {} needs a grid over {MAX_GRID_CELLS} cells wide; use a coarser cell",
            params.planner_resolution_m
        ));
    }
    Ok(())
}

/// Parses a JSON `world` object over `base` (absent keys keep `base`'s value); errors name the
/// key. The keys are `ExpertWorld`'s fields.
pub fn from_json(v: &Value, base: ExpertWorld, field: &str) -> Result<ExpertWorld, String> {
    let Value::Object(mut merged) = to_json(&base) else {
        unreachable!("a world serialises to an object")
    };
    let keys = merged.keys().cloned().collect::<Vec<_>>().join(", ");
    let obj = v
        .as_object()
        .ok_or_else(|| format!("{field} must be an object ({keys})"))?;
    for (k, x) in obj {
        let expected = match merged.get(k) {
            None => return Err(format!("{field}.{k} is not a known key ({keys})")),
            Some(Value::Array(_)) => "[min, max]",
            Some(_) => "a number",
        };
        merged.insert(k.clone(), x.clone());
        // One key at a time, so a bad value is named by its key.
        serde_json::from_value::<ExpertWorld>(Value::Object(merged.clone()))
            .map_err(|_| format!("{field}.{k} must be {expected}, got {x}"))?;
    }
    serde_json::from_value(Value::Object(merged)).map_err(|e| format!("{field}: {e}"))
}

/// The JSON object [`from_json`] reads.
pub fn to_json(w: &ExpertWorld) -> Value {
    serde_json::to_value(w).expect("a world serialises")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_round_trips_and_overrides_key_by_key() {
        let w = static_world();
        assert_eq!(from_json(&to_json(&w), static_world(), "world"), Ok(w));
        let v: Value = serde_json::json!({"arena_x_m": [-4.0, 4.0], "robot_radius_m": 0.22});
        let big = from_json(&v, w, "world").unwrap();
        assert_eq!(big.arena_x_m, [-4.0, 4.0]);
        assert_eq!(big.robot_radius_m, 0.22);
        assert_eq!(big.arena_y_m, w.arena_y_m);
        let err = from_json(&serde_json::json!({"arena": 4}), w, "world").unwrap_err();
        assert!(err.contains("world.arena is not a known key"), "{err}");
        let err = from_json(&serde_json::json!({"arena_y_m": [1]}), w, "world").unwrap_err();
        assert!(err.contains("world.arena_y_m must be [min, max]"), "{err}");
    }

    #[test]
    fn a_world_too_large_for_the_grid_is_refused() {
        let p = MpcParams::default();
        assert_eq!(check(&static_world(), &p), Ok(()));
        let huge = ExpertWorld {
            arena_x_m: [-60.0, 60.0],
            ..static_world()
        };
        let err = check(&huge, &p).unwrap_err();
        assert!(err.contains("coarser cell"), "{err}");
        let bad = ExpertWorld {
            max_angular_radps: -1.0,
            ..static_world()
        };
        assert!(
            check(&bad, &p)
                .unwrap_err()
                .contains("world.max_angular_radps")
        );
    }
}
