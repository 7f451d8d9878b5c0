//! The plan file's parsing, merging and refusals.

use super::*;

const PLAN: &str = r#"
    [plan]
    name = "t"
    [defaults]
    seeds = [1, 2]
    env_steps = 5000
    eval_every_env_steps = 1000
    [defaults.learner]
    broadcast_every_updates = 500
    [[cell]]
    name = "a"
    group = "g"
    algo = "sac"
    eps0 = 0.0
    world = "static"
    [[cell]]
    name = "b"
    group = ["g", "h"]
    algo = "gps"
    eps0 = 1.0
    world = "train1,train2"
    eval_world = "unseen"
    seeds = [7]
    paper = { success = 88.5, collision = 0.0, timeout = 11.5 }
    [cell.learner]
    broadcast_every_updates = 100
"#;

#[test]
fn a_cells_budget_and_marks_override_the_defaults_in_either_form() {
    let plan = format!(
        "{PLAN}
    [[cell]]
    name = \"keys\"
    algo = \"sac\"
    eps0 = 0.25
    world = \"static\"
    env_steps = 9000
    eval_every_env_steps = 3000
    [[cell]]
    name = \"table\"
    algo = \"sac\"
    eps0 = 0.25
    world = \"static\"
    [cell.launcher]
    env_steps = 8000
    eval_every_env_steps = 2000
    "
    );
    let plan = Plan::from_toml_str(&plan, Path::new("t.toml")).unwrap();
    let budget = |i: usize| {
        let c = &plan.cells[i];
        let l = c.config(1).launcher;
        assert_eq!(
            (c.env_steps, c.eval_every_env_steps),
            (l.env_steps, l.eval_every_env_steps)
        );
        (l.env_steps, l.eval_every_env_steps)
    };
    assert_eq!(budget(0), (5000, 1000));
    assert_eq!(budget(2), (9000, 3000));
    assert_eq!(budget(3), (8000, 2000));
}

#[test]
fn eval_world_comes_from_the_cell_key_or_else_from_the_launcher_tables() {
    let plan = format!(
        "{PLAN}
    [[cell]]
    name = \"table\"
    algo = \"sac\"
    eps0 = 0.25
    world = \"static\"
    [cell.launcher]
    eval_world = \"dynamic\"
    "
    );
    let plan = Plan::from_toml_str(&plan, Path::new("t.toml")).unwrap();
    let evals = |i: usize| plan.cells[i].eval_world.names().to_vec();
    assert_eq!(evals(0), ["static"]); // nothing set: the training world
    assert_eq!(evals(1), ["unseen"]); // the cell's key
    assert_eq!(evals(2), ["dynamic"]); // the cell's [launcher] table
    let defaults = PLAN.replace(
        "[defaults.learner]",
        "[defaults.launcher]\neval_world = \"train3\"\n[defaults.learner]",
    );
    let plan = Plan::from_toml_str(&defaults, Path::new("t.toml")).unwrap();
    assert_eq!(plan.cells[0].eval_world.names(), ["train3"]);
    assert_eq!(plan.cells[1].eval_world.names(), ["unseen"]);
    let run = plan.cells[0].config(1);
    assert_eq!(run.eval_worlds().names(), ["train3"]);
}

#[test]
fn cells_merge_defaults_overrides_and_the_seed() {
    let plan = Plan::from_toml_str(PLAN, Path::new("t.toml")).unwrap();
    assert_eq!(plan.cells.len(), 2);
    let a = plan.cells[0].config(2);
    assert_eq!(a.actor.seed, 2);
    assert_eq!(a.launcher.env_steps, 5000);
    assert_eq!(a.launcher.eval_every_env_steps, 1000);
    assert_eq!(a.learner["broadcast_every_updates"].as_integer(), Some(500));
    assert_eq!(plan.cells[0].label, "SAC");
    let b = &plan.cells[1];
    assert_eq!(b.seeds, [7]);
    assert_eq!(b.label, "GPS");
    assert_eq!(b.config(7).actor.eps_decay, 1.0);
    assert_eq!(
        b.config(7).learner["broadcast_every_updates"].as_integer(),
        Some(100)
    );
    assert_eq!(b.eval_world.names(), ["unseen"]);
    assert_eq!(plan.groups(), ["g", "h"]);
}

#[test]
fn bad_plans_name_the_cell_and_the_problem() {
    let dup = PLAN.replace("name = \"b\"", "name = \"a\"");
    let e = Plan::from_toml_str(&dup, Path::new("t.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("cell \"a\"") && e.contains("two cells"), "{e}");
    let bad_key = PLAN.replace(
        "broadcast_every_updates = 500",
        "broadcast_every_updates = 500\n[defaults.actor]\nepsilon = 3",
    );
    let e = Plan::from_toml_str(&bad_key, Path::new("t.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("epsilon"), "{e}");
    let bad_world = PLAN.replace("world = \"static\"", "world = \"nowhere\"");
    let e = Plan::from_toml_str(&bad_world, Path::new("t.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("cell \"a\"") && e.contains("nowhere"), "{e}");
    let gps_eps = PLAN.replace("eps0 = 1.0", "eps0 = 0.5");
    let e = Plan::from_toml_str(&gps_eps, Path::new("t.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("gps"), "{e}");
}

#[test]
fn comparisons_name_cells_of_the_plan() {
    let with = |c: &str| format!("{PLAN}\n[[comparison]]\n{c}");
    let plan = Plan::from_toml_str(
        &with("reference = \"a\"\ncells = [\"b\"]\nmargin_points = 5.0"),
        Path::new("t.toml"),
    );
    // b is evaluated on `unseen`, a on `static`: nothing in common.
    let e = plan.unwrap_err().to_string();
    assert!(e.contains("different worlds") && e.contains("\"a\""), "{e}");
    let same_world = PLAN.replace("eval_world = \"unseen\"", "eval_world = \"static\"");
    let ok = format!(
        "{same_world}\n[[comparison]]\nreference = \"a\"\ncells = [\"b\"]\nmargin_points = 5.0"
    );
    let plan = Plan::from_toml_str(&ok, Path::new("t.toml")).unwrap();
    assert_eq!(
        plan.comparisons,
        [Comparison {
            reference: "a".into(),
            cells: vec!["b".into()],
            margin_points: Some(5.0),
        }]
    );
    for (bad, says) in [
        (
            "reference = \"z\"\ncells = [\"b\"]",
            "no cell is named \"z\"",
        ),
        ("reference = \"a\"\ncells = [\"a\"]", "the reference itself"),
        ("reference = \"a\"\ncells = []", "`cells` is empty"),
        (
            "reference = \"a\"\ncells = [\"b\"]\nmargin_points = -1",
            "margin_points = -1",
        ),
        (
            "reference = \"a\"\ncells = [\"b\"]\nmargin = 5",
            "unknown field `margin`",
        ),
    ] {
        let text = format!("{same_world}\n[[comparison]]\n{bad}");
        let e = Plan::from_toml_str(&text, Path::new("t.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains(says), "{bad}: {e}");
    }
}

/// A cell's `recipe` is a run file beside the plan: its tables go under the cell's own (the
/// cell's keys win) and over `[defaults]`'s; a missing or bad recipe is refused by cell and file.
#[test]
fn a_recipe_sits_between_the_defaults_and_the_cells_tables() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("recipes")).unwrap();
    let recipe = dir.path().join("recipes/r.toml");
    std::fs::write(
        &recipe,
        "[learner]\nbroadcast_every_updates = 250\ncritic_layer_norm = true\n[actor]\neps_decay = 0.9\n",
    )
    .unwrap();
    let text = format!(
        "{PLAN}
    [[cell]]
    name = \"recipe-only\"
    algo = \"sac\"
    eps0 = 0.25
    world = \"static\"
    recipe = \"recipes/r.toml\"
    [[cell]]
    name = \"recipe-and-table\"
    algo = \"sac\"
    eps0 = 0.25
    world = \"static\"
    recipe = \"recipes/r.toml\"
    [cell.learner]
    critic_layer_norm = false
    "
    );
    let plan_path = dir.path().join("p.toml");
    let plan = Plan::from_toml_str(&text, &plan_path).unwrap();
    let only = plan.cells[2].config(1);
    assert_eq!(
        only.learner["broadcast_every_updates"].as_integer(),
        Some(250)
    );
    assert_eq!(only.learner["critic_layer_norm"].as_bool(), Some(true));
    assert_eq!(only.actor.eps_decay, 0.9);
    let both = plan.cells[3].config(1);
    assert_eq!(
        both.learner["broadcast_every_updates"].as_integer(),
        Some(250)
    );
    assert_eq!(both.learner["critic_layer_norm"].as_bool(), Some(false));
    // Without the recipe the defaults' value stands.
    assert_eq!(
        plan.cells[0].config(1).learner["broadcast_every_updates"].as_integer(),
        Some(500)
    );

    let missing = text.replace("recipes/r.toml", "recipes/none.toml");
    let e = Plan::from_toml_str(&missing, &plan_path)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("cell \"recipe-only\"") && e.contains("none.toml"),
        "{e}"
    );
    std::fs::write(&recipe, "[learner]\nx = 1\n[plan]\nname = \"no\"\n").unwrap();
    let e = Plan::from_toml_str(&text, &plan_path)
        .unwrap_err()
        .to_string();
    assert!(e.contains("r.toml") && e.contains("plan"), "{e}");
    std::fs::write(&recipe, "[actor]\nepsilon = 3\n").unwrap();
    let e = Plan::from_toml_str(&text, &plan_path)
        .unwrap_err()
        .to_string();
    assert!(e.contains("r.toml") && e.contains("epsilon"), "{e}");
}
