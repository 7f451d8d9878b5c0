//! `make run` and `make test` share one build of the dependency tree: the test build (which adds
//! the dev-dependencies) gives every crate the binaries' build also has exactly the features it
//! has there. A dev-dependency that asks one more feature of a shared crate (tungstenite's
//! `default`, bitflags' `std` through tempfile) makes cargo compile that crate and everything
//! above it a second time, Zenoh, iceoryx2 and rapier2d among them; this test names the crate.

use std::collections::BTreeSet;
use std::process::Command;

/// Every `(package version (path), enabled features)` of the whole workspace with the given
/// dependency kinds, on the host target (as cargo builds). A crate can appear twice: built for
/// a build script or proc-macro on the host, and for the target, each with its own features.
fn features(edges: &str) -> BTreeSet<(String, String)> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let host = format!("{}-unknown-linux-gnu", std::env::consts::ARCH);
    let out = Command::new(cargo)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["tree", "--workspace", "--offline", "--prefix", "none"])
        .args(["-e", edges, "-f", "{p}|{f}", "--target", &host])
        .output()
        .expect("run cargo tree");
    assert!(
        out.status.success(),
        "cargo tree -e {edges} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|line| {
            let (package, features) = line.trim_end_matches(" (*)").split_once('|')?;
            Some((package.to_string(), features.to_string()))
        })
        .collect()
}

#[test]
fn the_test_build_adds_no_feature_to_a_crate_the_binaries_build() {
    let binaries = features("normal,build");
    let tests = features("normal,build,dev");
    assert!(
        binaries.len() > 100,
        "cargo tree listed only {} crates",
        binaries.len()
    );
    let differ: Vec<String> = binaries
        .difference(&tests)
        .map(|(package, f)| {
            let in_tests: Vec<&str> = tests
                .iter()
                .filter(|(p, _)| p == package)
                .map(|(_, f)| f.as_str())
                .collect();
            format!("{package}: [{f}] in the binaries, {in_tests:?} in the tests")
        })
        .collect();
    assert!(
        differ.is_empty(),
        "a dev-dependency changes the features of crates the binaries use, so `make test` \
         compiles them again: {differ:?}; give the dev-dependency the binaries' features (or \
         the binaries' build the tests' ones)"
    );
}
