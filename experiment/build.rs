//! Records the commit the `launcher` command is built from (this crate is compiled into it), so an experiment's results name the code
//! that produced them (not whatever the working directory holds when it runs).

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git")
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .ok()
        .filter(|o| o.status.success())?;
    Some(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let commit = match git(&["rev-parse", "HEAD"]) {
        Some(head) => {
            // Without optional locks `git status` does not write the refreshed index back: a
            // written index would rerun this script, and rebuild the launcher, at every build.
            let dirty = git(&[
                "--no-optional-locks",
                "status",
                "--porcelain",
                "--untracked-files=no",
            ])
            .is_some_and(|s| !s.is_empty());
            if dirty { format!("{head}-dirty") } else { head }
        }
        None => "unknown (built outside a git checkout)".into(),
    };
    println!("cargo:rustc-env=MPCNAV_BUILD_COMMIT={commit}");
    // Where the commit was read. Cargo keys a build script's output by the package's path
    // relative to its workspace, so a target directory shared or copied between two checkouts
    // can compile this crate from the second checkout's sources while keeping the commit this
    // script read in the first (its rerun-if-changed paths are the first checkout's). The
    // crate compares this with its own CARGO_MANIFEST_DIR and refuses to record such a commit.
    let here = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default();
    println!("cargo:rustc-env=MPCNAV_BUILD_COMMIT_READ_IN={here}");
    // A new commit, a staged change, or an edit to any source of a binary the run executes
    // (every workspace file in their dep-info files, which `launcher::binaries` compares
    // against: `tests/tests/one_build.rs` holds this list to them).
    if let Some(dir) = git(&["rev-parse", "--absolute-git-dir"]) {
        println!("cargo:rerun-if-changed={dir}/HEAD");
        println!("cargo:rerun-if-changed={dir}/index");
    }
    for path in [
        "src",
        "../launcher/src",
        "../launcher-cli/src",
        "../actor/src",
        "../learner/src",
        "../learner/build.rs",
        "../learner/cpp",
        "../mpc-expert/src",
        "../gateway/src",
        "../navsim/src",
        "../foxglove-scene/src",
        "../tensorboard-events/src",
        "../shm-types/src",
        "../transition-log/src",
        "../worlds",
    ] {
        println!("cargo:rerun-if-changed={path}");
    }
}
