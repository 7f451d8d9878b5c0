//! The run's binaries: where they are, and that they were built from one state of the code.
//!
//! A run records the commit its `launcher` was built from (`result.json`, `run.toml`), but the
//! learner, the experts and the actors are other binaries. `cargo build -p learner` after an
//! edit, or `cargo run -p launcher-cli` (which builds only the launcher), leaves binaries of two
//! states of the code side by side, and the run would record a commit that is not what ran.
//! Cargo writes, beside each binary, a dep-info file (`target/release/learner.d`) listing the
//! workspace sources it was compiled from. A source whose last change falls between a child's
//! build and the launcher's (in either order) is one that the two were built on different
//! sides of: that is refused before anything starts. Sources changed after every build are
//! fine (the binaries agree; they just predate the edit), and a binary without a dep-info file
//! (installed, copied) is not checked.

use std::path::{Path, PathBuf};
use std::time::SystemTime;

use crate::error::{Error, Result};

/// The learner binary's name (the `learner` crate).
pub const LEARNER: &str = "learner";
/// The expert binary's name (the `mpc-expert` crate).
pub const MPC_EXPERT: &str = "mpc-expert";
/// The actor binary's name (the `actor` crate).
pub const ACTOR: &str = "actor";
/// The gateway binary's name (the `gateway` crate).
pub const GATEWAY: &str = "gateway";

/// Where the run's binaries are: beside the launcher unless `MPCNAV_BIN_DIR` says otherwise.
pub fn bin_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("MPCNAV_BIN_DIR") {
        return PathBuf::from(dir);
    }
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."))
}

/// Refuses to go on when one of `children` (names of binaries in `bins`) and the running
/// launcher were built on different sides of a change to one of the child's sources.
pub fn check_built_together(bins: &Path, children: &[&str]) -> Result<()> {
    let Some(launcher_built) = std::env::current_exe().ok().and_then(|exe| modified(&exe)) else {
        return Ok(());
    };
    for name in children {
        let binary = bins.join(name);
        if let Some(change) = change_between_builds(&binary, launcher_built)? {
            return Err(Error::Build(change.message(name, &binary)));
        }
    }
    Ok(())
}

/// A source that changed between a child's build and the launcher's.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChangeBetweenBuilds {
    /// The source file, as its dep-info file names it.
    pub source: PathBuf,
    /// True when the child is the older build (built before the change, the launcher after).
    pub child_is_older: bool,
}

impl ChangeBetweenBuilds {
    fn message(&self, name: &str, binary: &Path) -> String {
        let child = format!("the {name} binary");
        let (before, after) = if self.child_is_older {
            (child.as_str(), "the launcher")
        } else {
            ("the launcher", child.as_str())
        };
        format!(
            "the {name} binary ({}) and the launcher were built from different code: {} changed \
             after {before} was built and before {after} was, so the run would not execute the \
             commit it records; rebuild every binary with `cargo build --release --workspace \
             --bins` (or `make build`)",
            binary.display(),
            self.source.display()
        )
    }
}

/// The newest source of `binary` (from its dep-info file) whose last change lies strictly
/// between the binary's build and `launcher_built`; `None` when there is none, or when the
/// binary or its dep-info file is missing. Directories, files inside `.git` and files under
/// the binary's target directory (build-script outputs, written during the same build) are
/// not sources for this purpose.
pub fn change_between_builds(
    binary: &Path,
    launcher_built: SystemTime,
) -> Result<Option<ChangeBetweenBuilds>> {
    let Some(child_built) = modified(binary) else {
        return Ok(None);
    };
    let dep_info = binary.with_extension("d");
    let text = match std::fs::read_to_string(&dep_info) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(Error::file("read", &dep_info)(e)),
    };
    // `<target>/<profile>/<binary>`, as written and with links resolved.
    let target_of = |b: &Path| b.parent()?.parent().map(Path::to_path_buf);
    let target_dirs: Vec<PathBuf> = [
        Some(binary.to_path_buf()),
        std::fs::canonicalize(binary).ok(),
    ]
    .into_iter()
    .flatten()
    .filter_map(|b| target_of(&b))
    .collect();
    let (early, late) = if child_built < launcher_built {
        (child_built, launcher_built)
    } else {
        (launcher_built, child_built)
    };
    let mut newest: Option<(SystemTime, PathBuf)> = None;
    for source in dep_info_sources(&text) {
        let in_target = target_dirs.iter().any(|t| source.starts_with(t));
        let in_git = source.components().any(|c| c.as_os_str() == ".git");
        if in_target || in_git {
            continue;
        }
        let Ok(meta) = std::fs::metadata(&source) else {
            continue;
        };
        let Ok(changed) = meta.modified() else {
            continue;
        };
        if meta.is_file()
            && early < changed
            && changed < late
            && newest.as_ref().is_none_or(|(t, _)| changed > *t)
        {
            newest = Some((changed, source));
        }
    }
    Ok(newest.map(|(_, source)| ChangeBetweenBuilds {
        source,
        child_is_older: child_built < launcher_built,
    }))
}

/// The prerequisites of a Makefile-style dep-info file (`target: dep dep ...`, spaces in
/// paths escaped as `\ `, lines continued with `\`).
pub fn dep_info_sources(text: &str) -> Vec<PathBuf> {
    let mut sources = Vec::new();
    for line in text.replace("\\\n", " ").lines() {
        let mut words = Vec::new();
        let mut word = String::new();
        let mut chars = line.chars().peekable();
        while let Some(c) = chars.next() {
            match c {
                '\\' if chars.peek().is_some_and(|n| *n == ' ' || *n == '\\') => {
                    word.push(chars.next().expect("peeked"));
                }
                ' ' | '\t' => {
                    if !word.is_empty() {
                        words.push(std::mem::take(&mut word));
                    }
                }
                _ => word.push(c),
            }
        }
        if !word.is_empty() {
            words.push(word);
        }
        // The target is the word that ends with ':' (or the word before a lone ':').
        let Some(colon) = words.iter().position(|w| w.ends_with(':')) else {
            continue;
        };
        sources.extend(words[colon + 1..].iter().map(PathBuf::from));
    }
    sources
}

fn modified(path: &Path) -> Option<SystemTime> {
    std::fs::metadata(path).and_then(|m| m.modified()).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn at(secs: u64) -> SystemTime {
        SystemTime::UNIX_EPOCH + Duration::from_secs(1_700_000_000 + secs)
    }

    fn touch(path: &Path, when: SystemTime) {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).unwrap();
        }
        if !path.exists() {
            std::fs::write(path, "x").unwrap();
        }
        std::fs::File::options()
            .write(true)
            .open(path)
            .unwrap()
            .set_modified(when)
            .unwrap();
    }

    /// A workspace with `target/release/learner` built at `built` from `src/a.rs` (changed
    /// at `a`) and `src/b.rs` (at `b`), its dep-info file listing both.
    fn workspace(built: u64, a: u64, b: u64) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        touch(&root.join("src/a.rs"), at(a));
        touch(&root.join("src with space/b.rs"), at(b));
        let binary = root.join("target/release/learner");
        std::fs::create_dir_all(binary.parent().unwrap()).unwrap();
        std::fs::write(
            binary.with_extension("d"),
            format!(
                "{}: {} {}\n",
                binary.display(),
                root.join("src/a.rs").display(),
                root.join("src\\ with\\ space/b.rs").display()
            ),
        )
        .unwrap();
        touch(&binary, at(built));
        (dir, binary)
    }

    #[test]
    fn binaries_built_after_every_change_agree() {
        let (_dir, learner) = workspace(100, 10, 20);
        assert_eq!(change_between_builds(&learner, at(90)).unwrap(), None);
        assert_eq!(change_between_builds(&learner, at(110)).unwrap(), None);
    }

    #[test]
    fn a_change_after_every_build_is_not_a_mismatch() {
        // The binaries agree with each other; they predate an edit nobody built yet.
        let (_dir, learner) = workspace(100, 10, 300);
        assert_eq!(change_between_builds(&learner, at(120)).unwrap(), None);
    }

    #[test]
    fn a_child_built_before_a_change_the_launcher_was_built_after_is_named() {
        let (dir, learner) = workspace(100, 150, 120);
        let change = change_between_builds(&learner, at(200)).unwrap().unwrap();
        // Both changed in between; the newest is named.
        assert_eq!(change.source, dir.path().join("src/a.rs"));
        assert!(change.child_is_older);
        let message = change.message(LEARNER, &learner);
        assert!(message.contains(
            "src/a.rs changed after the learner binary was built and before the launcher"
        ));
        assert!(message.contains("cargo build --release --workspace --bins"));
        assert!(!message.contains('\n'));
    }

    #[test]
    fn a_launcher_built_before_a_change_the_child_was_built_after_is_named() {
        let (dir, learner) = workspace(300, 10, 150);
        let change = change_between_builds(&learner, at(100)).unwrap().unwrap();
        assert_eq!(change.source, dir.path().join("src with space/b.rs"));
        assert!(!change.child_is_older);
    }

    #[test]
    fn build_outputs_git_files_and_directories_are_not_sources() {
        let (dir, learner) = workspace(100, 10, 20);
        let root = dir.path();
        let generated = root.join("target/release/build/learner-1/out/gen.rs");
        let index = root.join(".git/index");
        let folder = root.join("src");
        touch(&generated, at(150));
        touch(&index, at(150));
        std::fs::File::open(&folder)
            .unwrap()
            .set_modified(at(150))
            .unwrap();
        std::fs::write(
            learner.with_extension("d"),
            format!(
                "{}: {} {} {}\n",
                learner.display(),
                generated.display(),
                index.display(),
                folder.display()
            ),
        )
        .unwrap();
        touch(&learner, at(100));
        assert_eq!(change_between_builds(&learner, at(200)).unwrap(), None);
    }

    #[test]
    fn a_binary_without_dep_info_or_missing_is_not_checked() {
        let (dir, learner) = workspace(100, 150, 20);
        std::fs::remove_file(learner.with_extension("d")).unwrap();
        assert_eq!(change_between_builds(&learner, at(200)).unwrap(), None);
        let absent = dir.path().join("target/release/actor");
        assert_eq!(change_between_builds(&absent, at(200)).unwrap(), None);
    }

    #[test]
    fn dep_info_parsing_unescapes_spaces_and_joins_continued_lines() {
        let text = "/t/bin: /a/x.rs /a/my\\ file.rs \\\n  /a/y.rs\n\n/a/x.rs:\n";
        assert_eq!(
            dep_info_sources(text),
            ["/a/x.rs", "/a/my file.rs", "/a/y.rs"].map(PathBuf::from)
        );
    }
}
