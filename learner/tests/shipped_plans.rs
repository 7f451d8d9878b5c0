//! Every `[learner]` table of the shipped experiment plans (`experiments/*.toml`: the plan's
//! `[defaults.learner]` under the cell's `recipe` under each cell's `[cell.learner]`, with the
//! cell's `algo`) and of the shipped recipes (`experiments/recipes/*.toml`, for each algorithm
//! they apply to) is a configuration this learner accepts. The launcher forwards those tables unread, so a typo or
//! a key that does not apply to the cell's algorithm would otherwise show only when a run of
//! that cell starts, hours into a plan.

use learner::LearnerConfig;

fn merge(into: &mut toml::Table, from: &toml::Table) {
    for (key, value) in from {
        match (into.get_mut(key), value) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            _ => {
                into.insert(key.clone(), value.clone());
            }
        }
    }
}

fn learner_table(t: &toml::Value) -> toml::Table {
    t.get("learner")
        .and_then(toml::Value::as_table)
        .cloned()
        .unwrap_or_default()
}

fn read(path: &std::path::Path) -> toml::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    toml::Value::Table(text.parse().unwrap())
}

#[test]
fn every_shipped_plan_gives_its_learner_a_valid_configuration() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
    let mut checked = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let plan = read(&path);
        let defaults = learner_table(&plan["defaults"]);
        for cell in plan["cell"].as_array().unwrap() {
            let mut table = defaults.clone();
            if let Some(recipe) = cell.get("recipe").and_then(toml::Value::as_str) {
                merge(&mut table, &learner_table(&read(&dir.join(recipe))));
            }
            merge(&mut table, &learner_table(cell));
            table.insert("algo".into(), cell["algo"].clone());
            let name = format!("{}: cell {}", path.display(), cell["name"]);
            let cfg: LearnerConfig = table
                .try_into()
                .unwrap_or_else(|e| panic!("{name}: [learner] does not parse: {e}"));
            cfg.validate()
                .unwrap_or_else(|e| panic!("{name}: [learner] is refused: {e}"));
            checked += 1;
        }
    }
    // table2, quick, parity, paper, sb3-gap and efficiency hold more than 40 cells together.
    assert!(
        checked > 40,
        "only {checked} cells found under {}",
        dir.display()
    );
}

/// The recipes are for SAC and TD3 (the options they set refuse GPS, which has no critic).
#[test]
fn every_shipped_recipe_is_a_valid_learner_configuration_for_sac_and_td3() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/recipes");
    let mut checked = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let table = learner_table(&read(&path));
        assert!(!table.is_empty(), "{}: no [learner] table", path.display());
        for algo in ["sac", "td3"] {
            let mut table = table.clone();
            table.insert("algo".into(), algo.into());
            let cfg: LearnerConfig = table
                .try_into()
                .unwrap_or_else(|e| panic!("{} ({algo}): does not parse: {e}", path.display()));
            cfg.validate()
                .unwrap_or_else(|e| panic!("{} ({algo}): refused: {e}", path.display()));
        }
        checked += 1;
    }
    assert!(checked >= 1, "no recipe under {}", dir.display());
}
