//! Every plan shipped in `experiments/` loads and validates (each cell's run file checked as
//! `launcher --config` would), so a plan that a session starts hours later cannot fail on a
//! typo, and the parity plan's cells really differ in their matrix-product precision.

use std::path::Path;

use experiment::plan::Plan;

#[test]
fn every_shipped_plan_validates() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
    let mut plans = 0;
    for entry in std::fs::read_dir(&dir).expect("experiments/ exists") {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let plan = Plan::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert!(!plan.cells.is_empty(), "{}", path.display());
            plans += 1;
        }
    }
    assert!(plans >= 3, "found {plans} plans in {}", dir.display());
}

#[test]
fn the_parity_plan_compares_float32_with_bfloat16_products() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/parity.toml");
    let plan = Plan::load(&path).unwrap();
    let precisions: Vec<_> = plan
        .cells
        .iter()
        .map(|c| {
            c.config(1).learner["matmul_precision"]
                .as_str()
                .map(str::to_owned)
        })
        .collect();
    assert_eq!(
        precisions,
        ["highest", "medium", "medium-emulated"].map(|p| Some(p.to_owned()))
    );
    // Its question is sameness, so its comparison has a margin, against float32.
    let [comparison] = plan.comparisons.as_slice() else {
        panic!("one comparison: {:?}", plan.comparisons);
    };
    assert_eq!(comparison.reference, plan.cells[0].name);
    assert_eq!(comparison.cells.len(), 2);
    assert_eq!(comparison.margin_points, Some(5.0));
}

/// Editing a plan must not silently turn its committed results into runs to redo: every
/// finished run of these plans' results folders is still done under the plan as shipped (the
/// runner's own test: the stored `config.toml` holds the settings the plan gives now). The
/// efficiency plan's `...-all` cells took their keys from a recipe file after their runs had
/// finished; this says the recipe is what they ran.
#[test]
fn committed_results_are_done_under_the_shipped_plans() {
    let experiments = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
    for name in ["efficiency", "table2", "sb3-gap"] {
        let path = experiments.join(format!("{name}.toml"));
        let plan = Plan::load(&path).unwrap();
        let out = plan.default_results_dir(&path);
        let jobs = experiment::runner::jobs(&plan, &out).unwrap();
        let finished: Vec<_> = jobs
            .iter()
            .filter(|j| j.dir.join("result.json").is_file())
            .collect();
        assert!(
            !finished.is_empty(),
            "{name}: no finished runs in {}",
            out.display()
        );
        for job in finished {
            assert!(
                job.is_done(),
                "{name}: {} seed {} finished but is not done under the plan now",
                job.cell.name,
                job.seed
            );
        }
    }
}
