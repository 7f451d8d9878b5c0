//! Where and from what code a plan's runs were made: the commit, the machine and the command
//! that reproduces them, recorded in every run's `result.json`.

use std::path::Path;

use launcher::error::{Error, Result};

use super::plan::Plan;

/// Where and from what code a plan runs.
#[derive(Debug, Clone)]
pub(super) struct Provenance {
    pub commit: String,
    pub machine: String,
    pub command: String,
}

impl Provenance {
    /// Where and from what code `plan` runs now; refused when the learner, expert or actor
    /// binary and this launcher were built from different code (the commit would be wrong).
    pub fn here(plan: &Plan, out: &Path) -> Result<Self> {
        use launcher::binaries::{ACTOR, LEARNER, MPC_EXPERT};
        let children = [LEARNER, MPC_EXPERT, ACTOR];
        launcher::binaries::check_built_together(&launcher::binaries::bin_dir(), &children)?;
        if let Some(message) = commit_read_elsewhere(
            env!("MPCNAV_BUILD_COMMIT_READ_IN"),
            env!("CARGO_MANIFEST_DIR"),
        ) {
            return Err(Error::Build(message));
        }
        Ok(Self {
            commit: commit_id(),
            machine: machine_description(),
            command: format!(
                "launcher experiment {} --out {}",
                plan.path.display(),
                out.display()
            ),
        })
    }
}

/// The commit the launcher was built from (`-dirty`: with changes to tracked files).
pub fn commit_id() -> String {
    env!("MPCNAV_BUILD_COMMIT").to_string()
}

/// Why the recorded commit is not this build's, when the build script read it in another
/// checkout (`read_in`) than the one this crate was compiled from (`compiled_in`): a target
/// directory shared or copied between checkouts.
fn commit_read_elsewhere(read_in: &str, compiled_in: &str) -> Option<String> {
    (read_in != compiled_in).then(|| {
        format!(
            "this launcher was compiled from {compiled_in} but its commit ({}) was read in \
             {read_in} (a target directory shared or copied between checkouts keeps the build \
             script's output), so the run would record the wrong commit; run `touch \
             experiment/build.rs` and `cargo build --release --workspace --bins` in this checkout",
            commit_id()
        )
    })
}

/// CPU model, cores and memory, from /proc.
pub fn machine_description() -> String {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = cpuinfo
        .lines()
        .find_map(|l| {
            l.strip_prefix("model name")
                .and_then(|r| r.split(':').nth(1))
        })
        .map(str::trim)
        .unwrap_or("unknown CPU");
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let mem_gib = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|m| {
            m.lines()
                .find_map(|l| l.strip_prefix("MemTotal:"))
                .and_then(|r| r.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        })
        .map_or(0.0, |kib| kib / (1024.0 * 1024.0));
    // The learner's speed depends on these more than on the model name.
    let flags = cpuinfo
        .lines()
        .find_map(|l| l.strip_prefix("flags"))
        .unwrap_or_default();
    let has = |f: &str| flags.split_whitespace().any(|x| x == f);
    let isa = match (has("avx512f"), has("amx_bf16")) {
        (_, true) => "AVX-512 + AMX-BF16",
        (true, false) => "AVX-512, no AMX",
        (false, false) => "no AVX-512",
    };
    format!("{model} ({isa}), {cores} cores, {mem_gib:.0} GiB")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_commit_read_in_another_checkout_is_refused() {
        let message = commit_read_elsewhere("/work/a/experiment", "/work/b/experiment")
            .expect("two checkouts must be refused");
        assert!(message.contains("/work/a/experiment") && message.contains("/work/b/experiment"));
        assert!(message.contains("touch experiment/build.rs"));
        assert_eq!(
            commit_read_elsewhere("/work/a/experiment", "/work/a/experiment"),
            None
        );
    }

    #[test]
    fn this_build_read_its_commit_here() {
        // The test binary is compiled with the same build-script output as the launcher.
        assert_eq!(
            commit_read_elsewhere(
                env!("MPCNAV_BUILD_COMMIT_READ_IN"),
                env!("CARGO_MANIFEST_DIR")
            ),
            None
        );
    }
}
