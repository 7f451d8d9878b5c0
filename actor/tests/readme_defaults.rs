//! The actor's defaults as the run-file example in launcher/README.md shows them (its `[actor]` table)
//! are the ones `ActorConfig::default()` has.

#[path = "../../tests/support/readme_defaults.rs"]
mod readme_defaults;

use actor::ActorConfig;
use readme_defaults::{check, shown_defaults};

#[test]
fn readme_examples_show_the_defaults() {
    let shown = shown_defaults(
        include_str!("../../launcher/README.md"),
        "launcher/README.md",
        "actor",
    );
    let wrong = check::<ActorConfig>(&shown, &[]);
    assert!(
        wrong.is_empty(),
        "README defaults differ:\n{}",
        wrong.join("\n")
    );
}
