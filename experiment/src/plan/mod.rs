//! An experiment plan: a matrix of trainings (cells x seeds) described in one TOML file.
//!
//! ```toml
//! [plan]
//! name = "quick"
//! description = "Table II on one 2-core machine"
//!
//! [defaults]                      # applies to every cell
//! seeds = [1, 2, 3]
//! env_steps = 100000
//! eval_every_env_steps = 10000
//! [defaults.learner]              # any run-file table: launcher, actor, learner, expert
//! broadcast_every_updates = 1000
//!
//! [[cell]]
//! name = "static-mpc_sac"         # directory name of the cell's results
//! group = ["table2-static", "eps0"] # cells of a group share a table and pictures
//! algo = "sac"
//! eps0 = 0.25
//! world = "static"                # or ["train1", "train2"] / "train1,train2"
//! eval_world = "static"           # optional (default: the training worlds)
//! paper = { success = 97.2, collision = 0.0, timeout = 2.8 }   # optional, percent
//! seeds = [1]                     # optional: the cell's own seeds, budget and marks
//! env_steps = 300000
//! eval_every_env_steps = 20000
//! recipe = "recipes/x.toml"       # optional: a run file (path beside the plan) under the cell's tables
//! [cell.learner]                  # optional overrides, any run-file table
//! broadcast_every_updates = 100
//!
//! [[comparison]]                  # optional: held against a reference in the report
//! reference = "static-sac"
//! cells = ["static-mpc_sac"]
//! margin_points = 5.0             # optional: ask "the same within +-5 points?" instead
//! ```
//!
//! A cell's effective run file is: the run-file defaults, then `[defaults]`'s tables and
//! budget, then the cell's `recipe` (a run file of its own, usable as `launcher --config`, so a
//! recipe a plan measured and the file a user trains with are one file), then the cell's
//! tables, then the cell's `algo`, `eps0`, `world`, `eval_world`, budget and the seed. It is
//! validated exactly as `launcher --config` validates a run file.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use actor::Algorithm;
use navsim::Worlds;
use serde::Deserialize;

use launcher::config::RunConfig;
use launcher::error::{Error, Result};

/// The paper's figures for a cell (Table II), in percent.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperRow {
    /// The paper's success rate for the cell, percent (0-100).
    pub success: f64,
    /// The paper's collision rate, percent.
    pub collision: f64,
    /// The paper's timeout rate, percent.
    pub timeout: f64,
}

/// Run-file tables a plan may set, in `[defaults]` or a cell.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunTables {
    #[serde(default)]
    launcher: Option<toml::Table>,
    #[serde(default)]
    actor: Option<toml::Table>,
    #[serde(default)]
    learner: Option<toml::Table>,
    #[serde(default)]
    expert: Option<toml::Table>,
}

impl RunTables {
    fn merge_into(&self, into: &mut toml::Table) {
        for (name, table) in [
            ("launcher", &self.launcher),
            ("actor", &self.actor),
            ("learner", &self.learner),
            ("expert", &self.expert),
        ] {
            if let Some(table) = table {
                let slot = into
                    .entry(name)
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()));
                if let toml::Value::Table(slot) = slot {
                    deep_merge(slot, table);
                }
            }
        }
    }
}

fn deep_merge(into: &mut toml::Table, from: &toml::Table) {
    for (key, value) in from {
        match (into.get_mut(key), value) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => deep_merge(a, b),
            _ => {
                into.insert(key.clone(), value.clone());
            }
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct DefaultsFile {
    seeds: Vec<u64>,
    env_steps: u64,
    #[serde(default)]
    eval_every_env_steps: Option<u64>,
    #[serde(flatten)]
    tables: RunTables,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct CellFile {
    name: String,
    #[serde(default)]
    group: Option<OneOrMany>,
    algo: Algorithm,
    eps0: f64,
    world: Worlds,
    #[serde(default)]
    eval_world: Option<Worlds>,
    #[serde(default)]
    paper: Option<PaperRow>,
    #[serde(default)]
    seeds: Option<Vec<u64>>,
    #[serde(default)]
    env_steps: Option<u64>,
    #[serde(default)]
    eval_every_env_steps: Option<u64>,
    #[serde(default)]
    recipe: Option<PathBuf>,
    #[serde(flatten)]
    tables: RunTables,
}

impl RunTables {
    /// Reads a recipe: a run file (checked as `launcher --config` checks one) whose tables a
    /// cell takes under its own.
    fn load_recipe(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(Error::file("read recipe", path))?;
        let content = |e: toml::de::Error| Error::content(path)(e.message().trim());
        toml::from_str::<RunConfig>(&text).map_err(content)?;
        toml::from_str(&text).map_err(content)
    }
}

/// `v` as a TOML integer (which is an i64).
fn toml_u64(v: u64, cell: &str) -> Result<toml::Value> {
    i64::try_from(v)
        .map(toml::Value::Integer)
        .map_err(|_| Error::Config(format!("cell `{cell}`: {v} is too large")))
}

/// A string or an array of strings.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum OneOrMany {
    One(String),
    Many(Vec<String>),
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct PlanMeta {
    #[serde(default)]
    name: Option<String>,
    #[serde(default)]
    description: Option<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct PlanFile {
    #[serde(default)]
    plan: PlanMeta,
    defaults: DefaultsFile,
    cell: Vec<CellFile>,
    #[serde(default)]
    comparison: Vec<Comparison>,
}

/// Cells the report holds against a reference cell, seed by seed ([`super::compare`]).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Comparison {
    /// The name of the cell the others are held against; the differences are `cell -
    /// reference`.
    pub reference: String,
    /// The cells compared with the reference, each evaluated on at least one world the
    /// reference is evaluated on (checked when the plan loads); not empty, not the reference.
    pub cells: Vec<String>,
    /// An equivalence margin in percentage points of success: with it the report asks whether
    /// the cells are the same as the reference within it, without it whether they differ.
    #[serde(default)]
    pub margin_points: Option<f64>,
}

/// One cell of a plan, ready to run.
#[derive(Debug, Clone)]
pub struct Cell {
    /// Unique within the plan; letters, digits, `-`, `_` and `.` only, since it names the
    /// cell's results directory (`<out>/<name>/seed-<s>/`).
    pub name: String,
    /// The groups the cell belongs to (its own name when the plan gives none).
    pub groups: Vec<String>,
    /// The policy's name as the paper's tables write it (`MPC_SAC`, `SAC`, `GPS`, ...): the
    /// report's `policy` column and the pictures' legends.
    pub label: String,
    /// The cell's `algo`, as every process of its runs uses it.
    pub algo: Algorithm,
    /// The cell's initial MPC rate; 0 is pure RL, `gps` cells must give 1.
    pub eps0: f64,
    /// The training world(s); several are taken in shuffled rounds.
    pub world: Worlds,
    /// The worlds its runs are evaluated on: the cell's `eval_world`, else its training
    /// worlds. The report has a row per world.
    pub eval_world: Worlds,
    /// Each run's env-step budget: the cell's `env_steps`, else `[cell.launcher]`'s, else
    /// `[defaults]`'s.
    pub env_steps: u64,
    /// The evaluation interval of its runs in env steps, and so the spacing of the learning
    /// curve's marks: the cell's `eval_every_env_steps`, else `[cell.launcher]`'s, else
    /// `[defaults]`'s (then `[defaults.launcher]`'s), else the run-file default (10000).
    pub eval_every_env_steps: u64,
    /// The paper's Table II row for the cell, shown beside the results; `None`: the paper
    /// has no such cell.
    pub paper: Option<PaperRow>,
    /// The seeds to run, in order (the cell's own list, else `[defaults]`'s); never empty.
    pub seeds: Vec<u64>,
    /// The cell's run file before the seed is set.
    base: RunConfig,
}

impl Cell {
    /// The effective run file of this cell with `seed`.
    pub fn config(&self, seed: u64) -> RunConfig {
        let mut config = self.base.clone();
        config.actor.seed = seed;
        config
    }
}

/// A parsed, validated plan.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The plan file as given on the command line; the report and `result.json` quote it in
    /// the command that reproduces the runs.
    pub path: PathBuf,
    /// `[plan] name`, else the file's stem: the report's title and the default results
    /// directory's name.
    pub name: String,
    /// `[plan] description` (empty when absent), the report's first paragraph.
    pub description: String,
    /// The `[[cell]]`s in file order, each validated as a run file.
    pub cells: Vec<Cell>,
    /// The `[[comparison]]`s, checked against the cells; the report's "Comparisons" table.
    pub comparisons: Vec<Comparison>,
}

impl Plan {
    /// Reads and validates a plan: every cell's effective run file is checked as `launcher
    /// --config` would, and errors name the plan and the cell.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(Error::file("read plan", path))?;
        Self::from_toml_str(&text, path)
    }

    /// Where a plan's results go unless `--out` says otherwise: `results/<plan name>` beside
    /// the plan file, so `experiments/quick.toml` writes `experiments/results/quick/`.
    pub fn default_results_dir(&self, plan_path: &Path) -> PathBuf {
        plan_path
            .parent()
            .unwrap_or(Path::new("."))
            .join("results")
            .join(&self.name)
    }

    /// Parses and validates a plan's text as [`Plan::load`] does; `path` names the plan in
    /// errors, becomes [`Plan::path`] and gives the name when `[plan] name` is absent.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self> {
        let file: PlanFile = toml::from_str(text)
            .map_err(|e: toml::de::Error| Error::content(path)(e.message().trim()))?;
        let where_ = |cell: &str| format!("{}: cell {cell:?}", path.display());
        if file.cell.is_empty() {
            return Err(Error::content(path)("the plan has no [[cell]]"));
        }
        let mut names = BTreeSet::new();
        let mut cells = Vec::new();
        for c in &file.cell {
            if c.name.is_empty()
                || !c
                    .name
                    .chars()
                    .all(|ch| ch.is_ascii_alphanumeric() || "-_.".contains(ch))
            {
                return Err(Error::Config(format!(
                    "{}: use letters, digits, '-', '_' and '.' in cell names (it names a directory)",
                    where_(&c.name)
                )));
            }
            if !names.insert(c.name.clone()) {
                return Err(Error::Config(format!(
                    "{}: two cells have this name",
                    where_(&c.name)
                )));
            }
            let seeds = c
                .seeds
                .clone()
                .unwrap_or_else(|| file.defaults.seeds.clone());
            if seeds.is_empty() {
                return Err(Error::Config(format!("{}: no seeds", where_(&c.name))));
            }
            let mut table = toml::Table::new();
            file.defaults.tables.merge_into(&mut table);
            // The defaults' budget keys are `[launcher]` keys of every cell: set them where
            // `[defaults.launcher]` does, so that a cell's `[cell.launcher]` overrides them
            // as it overrides any default (set after it, they silently undid the cell's).
            let defaults_launcher = table
                .entry("launcher")
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            if let toml::Value::Table(t) = defaults_launcher {
                let d = &file.defaults;
                t.insert("env_steps".into(), toml_u64(d.env_steps, &c.name)?);
                if let Some(every) = d.eval_every_env_steps {
                    t.insert("eval_every_env_steps".into(), toml_u64(every, &c.name)?);
                }
            }
            if let Some(recipe) = &c.recipe {
                let recipe = path.parent().unwrap_or(Path::new(".")).join(recipe);
                RunTables::load_recipe(&recipe)
                    .map_err(|e| Error::Config(format!("{}: recipe: {e}", where_(&c.name))))?
                    .merge_into(&mut table);
            }
            c.tables.merge_into(&mut table);
            let mut base: RunConfig =
                toml::Value::Table(table)
                    .try_into()
                    .map_err(|e: toml::de::Error| {
                        Error::Config(format!("{}: {}", where_(&c.name), e.message().trim()))
                    })?;
            if let Some(steps) = c.env_steps {
                base.launcher.env_steps = steps;
            }
            if let Some(every) = c.eval_every_env_steps {
                base.launcher.eval_every_env_steps = every;
            }
            let env_steps = base.launcher.env_steps;
            base.actor.set_algorithm(c.algo);
            base.actor.eps0 = c.eps0;
            base.actor.world = c.world.clone();
            // The cell's key wins; without it a `[launcher] eval_world` of the defaults' or the
            // cell's tables stands (replacing it by None dropped it silently).
            if c.eval_world.is_some() {
                base.launcher.eval_world = c.eval_world.clone();
            }
            base.validate()
                .map_err(|e| Error::Config(format!("{}: {e}", where_(&c.name))))?;
            cells.push(Cell {
                name: c.name.clone(),
                groups: match &c.group {
                    None => vec![c.name.clone()],
                    Some(OneOrMany::One(g)) => vec![g.clone()],
                    Some(OneOrMany::Many(g)) => g.clone(),
                },
                label: base.policy_label(false),
                algo: c.algo,
                eps0: c.eps0,
                world: c.world.clone(),
                eval_world: base.eval_worlds(),
                env_steps,
                eval_every_env_steps: base.launcher.eval_every_env_steps,
                paper: c.paper,
                seeds,
                base,
            });
        }
        for c in &file.comparison {
            check_comparison(c, &cells).map_err(|e| {
                Error::Config(format!(
                    "{}: comparison with reference {:?}: {e}",
                    path.display(),
                    c.reference
                ))
            })?;
        }
        Ok(Plan {
            path: path.to_path_buf(),
            name: file.plan.name.unwrap_or_else(|| {
                path.file_stem()
                    .map(|s| s.to_string_lossy().to_string())
                    .unwrap_or_else(|| "plan".into())
            }),
            description: file.plan.description.unwrap_or_default(),
            cells,
            comparisons: file.comparison,
        })
    }

    /// Groups in the order of their first cell.
    pub fn groups(&self) -> Vec<String> {
        let mut seen = Vec::new();
        for g in self.cells.iter().flat_map(|c| c.groups.iter()) {
            if !seen.contains(g) {
                seen.push(g.clone());
            }
        }
        seen
    }
}

/// A comparison names cells of the plan, not the reference among its own cells, a positive
/// margin, and cells evaluated on a world the reference is evaluated on too.
fn check_comparison(c: &Comparison, cells: &[Cell]) -> std::result::Result<(), String> {
    let find = |name: &str| {
        cells.iter().find(|cell| cell.name == name).ok_or_else(|| {
            format!("no cell is named {name:?} (use the name of one of the plan's [[cell]]s)")
        })
    };
    let reference = find(&c.reference)?;
    if c.cells.is_empty() {
        return Err("`cells` is empty: name the cells to compare with the reference".into());
    }
    if let Some(m) = c.margin_points
        && !(m > 0.0 && m < 100.0)
    {
        return Err(format!(
            "margin_points = {m}: give a margin between 0 and 100 percentage points"
        ));
    }
    for name in &c.cells {
        let cell = find(name)?;
        if cell.name == reference.name {
            return Err(format!("{name:?} is the reference itself"));
        }
        let shared = cell
            .eval_world
            .names()
            .iter()
            .any(|w| reference.eval_world.names().contains(w));
        if !shared {
            return Err(format!(
                "{name:?} and the reference are evaluated on different worlds ({} against {}): nothing to compare",
                cell.eval_world, reference.eval_world
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests;
