//! The evaluation protocol: fixed goal sequence, outcome accounting, respawn, pictures.

use navsim::{
    Controller, EnvView, EpisodeTrace, GoToGoal, Observation, Outcome, Pose, Scenario, eval_goals,
    evaluate, evaluate_recorded, evaluate_with, render_episode,
};

#[test]
fn the_goal_sequence_is_fixed_by_the_seed_and_valid() {
    let s = Scenario::builtin("static").unwrap();
    let a = eval_goals(&s, 2023);
    assert_eq!(a.len(), 70);
    assert_eq!(a, eval_goals(&s, 2023));
    assert_ne!(a, eval_goals(&s, 2024));
    let env = navsim::Env::new(&s, 0);
    let start = (s.robot.start.x_m, s.robot.start.y_m);
    let mut prev = start;
    for g in &a {
        assert!(env.clearance_at_m(g.0, g.1) >= 0.2, "{g:?}");
        assert!((g.0 - prev.0).hypot(g.1 - prev.1) >= 1.0);
        assert!((g.0 - start.0).hypot(g.1 - start.1) >= 1.0);
        prev = *g;
    }
}

#[test]
fn a_robot_that_never_moves_times_out_on_every_goal() {
    let mut s = Scenario::builtin("static").unwrap();
    s.eval.goals = 10; // keep the debug-build test quick; the rule is per goal
    let r = evaluate(&s, 1, &mut |_obs: &Observation| [0.0, 0.0]);
    assert_eq!(r.goals.len(), 10);
    assert!(
        r.goals
            .iter()
            .all(|g| g.outcome == Outcome::Timeout && g.steps == 500)
    );
    assert_eq!(
        (r.success_rate, r.collision_rate, r.timeout_rate),
        (0.0, 0.0, 1.0)
    );
}

/// Drives straight at the goal using privileged pose and goal (fine in an empty arena),
/// and records where each goal started.
struct Homing {
    starts: Vec<Pose>,
    pending: bool,
}

impl Controller for Homing {
    fn act(&mut self, _obs: &Observation, view: &EnvView<'_>) -> [f32; 2] {
        let p = view.pose();
        if self.pending {
            self.starts.push(p);
            self.pending = false;
        }
        let (gx, gy) = view.goal();
        let err = navsim::wrap_angle_rad((gy - p.y_m).atan2(gx - p.x_m) - p.theta_rad);
        let w = (2.0 * err).clamp(-1.0, 1.0);
        let v = if err.abs() < 0.3 { 1.0 } else { 0.0 };
        [v as f32, w as f32]
    }
    fn reset(&mut self) {
        self.pending = true;
    }
}

#[test]
fn a_homing_controller_reaches_every_goal_in_an_empty_arena() {
    let s =
        Scenario::from_toml_str("name = \"empty\"\n[eval]\ngoals = 20\n", "empty.toml").unwrap();
    let mut c = Homing {
        starts: vec![],
        pending: false,
    };
    let r = evaluate_with(&s, 3, &mut c);
    assert_eq!(r.success_rate, 1.0, "{r}");
    assert_eq!(c.starts.len(), 20, "reset() is called once per goal");
    // Each goal starts where the previous one was reached.
    let goals = eval_goals(&s, 3);
    for k in 1..20 {
        let p = c.starts[k];
        assert!((p.x_m - goals[k - 1].0).hypot(p.y_m - goals[k - 1].1) <= 0.2 + 1e-9);
    }
}

/// Drives forward at full speed: hits a wall (or obstacle) for every goal.
struct Rammer {
    starts: Vec<Pose>,
    pending: bool,
}

impl Controller for Rammer {
    fn act(&mut self, _obs: &Observation, view: &EnvView<'_>) -> [f32; 2] {
        if self.pending {
            self.starts.push(view.pose());
            self.pending = false;
        }
        [1.0, 0.0]
    }
    fn reset(&mut self) {
        self.pending = true;
    }
}

#[test]
fn collisions_count_and_respawn_the_robot_at_the_start() {
    let mut s = Scenario::builtin("static").unwrap();
    s.eval.goals = 8;
    let mut c = Rammer {
        starts: vec![],
        pending: false,
    };
    let (r, trace) = evaluate_recorded(&s, 9, &mut c);
    assert_eq!(r.collision_rate, 1.0, "{r}");
    assert!(
        c.starts.iter().all(|p| *p == s.robot.start),
        "every goal after a collision starts at the start pose"
    );
    assert_eq!(trace.steps.iter().filter(|st| st.collided).count(), 8);
    assert_eq!(trace.goals.len(), 8);
}

#[test]
fn reports_add_up_and_the_heuristic_does_something() {
    let mut s = Scenario::builtin("static").unwrap();
    s.eval.goals = 12;
    let r = evaluate_with(&s, 5, &mut GoToGoal::default());
    let sum = r.success_rate + r.collision_rate + r.timeout_rate;
    assert!((sum - 1.0).abs() < 1e-12);
    assert!(r.success_rate > 0.0, "{r}");
    let again = evaluate_with(&s, 5, &mut GoToGoal::default());
    assert_eq!(r, again, "evaluation is deterministic");
}

#[test]
fn an_episode_renders_to_a_png() {
    let s = Scenario::builtin("dynamic").unwrap();
    let mut env = navsim::Env::new(&s, 1);
    let trace = EpisodeTrace::run(&mut env, &mut GoToGoal::default(), 150);
    assert!(!trace.steps.is_empty());
    let path = std::env::temp_dir().join(format!("actor-render-{}.png", std::process::id()));
    render_episode(&trace, &s, &path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    assert!(bytes.len() > 1000);
    let e = render_episode(&trace, &s, "/nonexistent-dir/x.png")
        .unwrap_err()
        .to_string();
    assert!(e.contains("/nonexistent-dir/x.png"), "{e}");
}
