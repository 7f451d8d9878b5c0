//! `make run` and `make test` share one build of the dependency tree: the test build (which adds
//! the dev-dependencies) gives every crate the binaries' build also has exactly the features it
//! has there. A dev-dependency that asks one more feature of a shared crate (tungstenite's
//! `default`, bitflags' `std` through tempfile) makes cargo compile that crate and everything
//! above it a second time, Zenoh, iceoryx2 and rapier2d among them; this test names the crate.
//!
//! And a run's binaries are one build: the launcher refuses children built on the other side
//! of a change to one of their sources, and the launcher is rebuilt (its recorded commit
//! refreshed) whenever any of those sources changes, so a full build never trips that check.

use std::collections::BTreeSet;
use std::path::{Component, Path, PathBuf};
use std::process::Command;
use std::time::{Duration, SystemTime};

use tests::{Scratch, bin_dir};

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

/// The prerequisites a cargo dep-info file lists (`target: a b c`), lexically normalised
/// (`x/../y` is `y`). Written here, apart from the launcher's parser, as a second reading.
fn dep_info(path: &Path) -> Vec<PathBuf> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (cargo writes it beside the binary)",
            path.display()
        )
    });
    let (_, prerequisites) = text
        .split_once(": ")
        .unwrap_or_else(|| panic!("{}: no `target: ...` line", path.display()));
    prerequisites
        .replace("\\ ", "\u{0}")
        .split_whitespace()
        .map(|p| {
            let mut normal = PathBuf::new();
            for c in Path::new(&p.replace('\u{0}', " ")).components() {
                match c {
                    Component::ParentDir => {
                        normal.pop();
                    }
                    Component::CurDir => {}
                    other => normal.push(other),
                }
            }
            normal
        })
        .collect()
}

#[test]
fn every_source_of_a_child_binary_refreshes_the_launchers_recorded_commit() {
    let bins = bin_dir();
    let target = bins.parent().unwrap().canonicalize().unwrap();
    // The launcher's dep-info names its own sources and the build script's
    // `rerun-if-changed` paths (files and directories): those rebuild it.
    let watched = dep_info(&bins.join("launcher.d"));
    let mut checked = 0;
    for child in ["learner", "mpc-expert", "actor", "gateway"] {
        for source in dep_info(&bins.join(format!("{child}.d"))) {
            if source.starts_with(&target) {
                continue;
            }
            checked += 1;
            assert!(
                watched.iter().any(|w| source.starts_with(w)),
                "{child} is compiled from {} but a change to it does not rebuild the launcher: \
                 add it to the `rerun-if-changed` paths of experiment/build.rs",
                source.display()
            );
        }
    }
    assert!(
        checked > 100,
        "only {checked} sources in the children's dep-info files"
    );
}

#[test]
fn a_launcher_refuses_a_child_built_before_a_change_it_was_built_after() {
    let bins = bin_dir();
    let scratch = Scratch::new("stale-child");
    // Laid out as cargo does: binaries in <target>/release, sources outside <target>.
    let dir = scratch.0.join("target/release");
    std::fs::create_dir_all(&dir).unwrap();
    for child in ["mpc-expert", "actor", "gateway"] {
        std::os::unix::fs::symlink(bins.join(child), dir.join(child)).unwrap();
    }
    // A learner built 200 s before this launcher, from a source changed 100 s before it.
    let launcher_built = std::fs::metadata(bins.join("launcher"))
        .and_then(|m| m.modified())
        .unwrap();
    let learner = dir.join("learner");
    std::fs::copy(bins.join("learner"), &learner).unwrap();
    let source = scratch.0.join("ws/learner/src/update.rs");
    std::fs::create_dir_all(source.parent().unwrap()).unwrap();
    std::fs::write(&source, "// changed\n").unwrap();
    let set = |path: &Path, when: SystemTime| {
        std::fs::File::options()
            .write(true)
            .open(path)
            .unwrap()
            .set_modified(when)
            .unwrap()
    };
    set(&learner, launcher_built - Duration::from_secs(200));
    set(&source, launcher_built - Duration::from_secs(100));
    std::fs::write(
        dir.join("learner.d"),
        format!("{}: {}\n", learner.display(), source.display()),
    )
    .unwrap();

    let runs = scratch.0.join("runs");
    let plan = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/quick.toml");
    let out = scratch.0.join("plan-out");
    for args in [
        vec!["--steps", "100", "--runs-root", runs.to_str().unwrap()],
        vec![
            "experiment",
            plan.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
    ] {
        let output = Command::new(bins.join("launcher"))
            .args(&args)
            .env("MPCNAV_BIN_DIR", &dir)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{args:?}: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
        assert!(
            stderr.contains(
                "update.rs changed after the learner binary was built and before the launcher"
            ) && stderr.contains("cargo build --release --workspace --bins"),
            "{stderr}"
        );
        assert!(
            !runs.exists() && !out.exists(),
            "{args:?} created files before the check"
        );
    }
}
