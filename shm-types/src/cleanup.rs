//! Removal of a run's shared-memory files.
//!
//! iceoryx2 leaves files behind after a crash (its dead-node cleanup reclaims them later), and
//! even a clean exit leaves a small global-management segment per prefix. A run owns its
//! prefix, so at its end everything carrying the prefix can go. A run that could not clean up
//! (its launcher was killed) is found later by its prefix: [`RunNamespace::unique`] names the
//! creating process, and once that process is gone so is the run ([`remove_dead_runs`]).
//!
//! [`RunNamespace::unique`]: crate::RunNamespace::unique

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Removes every entry whose file name starts with `prefix` from `/dev/shm` and, recursively,
/// from the iceoryx2 root `root`. Returns how many entries were removed. Missing directories are
/// not an error (nothing to clean).
pub fn remove_prefix_files(prefix: &str, root: &Path) -> std::io::Result<usize> {
    if prefix.is_empty() {
        // An empty prefix would match every file: refuse rather than wipe /dev/shm.
        return Ok(0);
    }
    let mut removed = remove_in(Path::new("/dev/shm"), prefix, false)?;
    removed += remove_in(root, prefix, true)?;
    Ok(removed)
}

/// Lists the entries under `/dev/shm` and `root` that still carry `prefix` (for tests and the
/// launcher's final check).
pub fn leftover_files(prefix: &str, root: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    collect(Path::new("/dev/shm"), prefix, false, &mut found);
    collect(root, prefix, true, &mut found);
    found
}

/// The prefix of a file name made by [`crate::RunNamespace::unique`]
/// (`mpcnav_<tag>_<pid>_<hex>_`) and the id of the process that created it; `None` for any
/// other name.
pub fn unique_prefix_owner(name: &str) -> Option<(String, u32)> {
    let rest = name.strip_prefix("mpcnav_")?;
    let mut parts = rest.splitn(4, '_');
    let (tag, pid, stamp) = (parts.next()?, parts.next()?, parts.next()?);
    parts.next()?;
    let tag_ok = tag.len() <= 8 && tag.bytes().all(|b| b.is_ascii_alphanumeric());
    let stamp_ok = !stamp.is_empty() && stamp.bytes().all(|b| b.is_ascii_hexdigit());
    let pid: u32 = pid.parse().ok().filter(|_| tag_ok && stamp_ok)?;
    Some((format!("mpcnav_{tag}_{pid}_{stamp}_"), pid))
}

/// Whether process `pid` exists on this machine (Linux: its `/proc` entry).
pub fn process_alive(pid: u32) -> bool {
    Path::new("/proc").join(pid.to_string()).exists()
}

/// Removes the files of every run whose creating process is gone, from `/dev/shm` and the
/// iceoryx2 root `root`. Returns the files removed per dead run's prefix. Runs of live
/// processes (this one's included) and files of prefixes chosen by hand are never touched.
pub fn remove_dead_runs(root: &Path) -> std::io::Result<BTreeMap<String, usize>> {
    remove_dead_runs_in(Path::new("/dev/shm"), root, process_alive)
}

/// [`remove_dead_runs`] over explicit directories and liveness test (for tests).
pub fn remove_dead_runs_in(
    shm: &Path,
    root: &Path,
    alive: impl Fn(u32) -> bool,
) -> std::io::Result<BTreeMap<String, usize>> {
    let mut dead = BTreeMap::new();
    for (dir, recurse) in [(shm, false), (root, true)] {
        let mut names = Vec::new();
        collect_names(dir, recurse, &mut names);
        for name in names {
            if let Some((prefix, pid)) = unique_prefix_owner(&name)
                && !alive(pid)
            {
                dead.insert(prefix, 0usize);
            }
        }
    }
    for (prefix, removed) in dead.iter_mut() {
        *removed = remove_in(shm, prefix, false)? + remove_in(root, prefix, true)?;
    }
    Ok(dead)
}

fn collect_names(dir: &Path, recurse: bool, out: &mut Vec<String>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        out.push(entry.file_name().to_string_lossy().into_owned());
        if recurse && entry.file_type().map(|t| t.is_dir()).unwrap_or(false) {
            collect_names(&entry.path(), recurse, out);
        }
    }
}

fn remove_in(dir: &Path, prefix: &str, recurse: bool) -> std::io::Result<usize> {
    let mut matches = Vec::new();
    collect(dir, prefix, recurse, &mut matches);
    let mut removed = 0;
    for path in matches {
        let result = if path.is_dir() {
            std::fs::remove_dir_all(&path)
        } else {
            std::fs::remove_file(&path)
        };
        match result {
            Ok(()) => removed += 1,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
    }
    Ok(removed)
}

fn collect(dir: &Path, prefix: &str, recurse: bool, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name();
        if name.to_string_lossy().starts_with(prefix) {
            out.push(path);
        } else if recurse && entry.file_type().map(|t| t.is_dir()).unwrap_or(false) {
            collect(&path, prefix, recurse, out);
        }
    }
}

/// Removes a run's files when dropped, also when a test panics half-way.
#[derive(Debug)]
pub struct RunFilesGuard {
    namespace: crate::RunNamespace,
}

impl RunFilesGuard {
    /// Takes charge of `namespace`'s files: dropping the guard calls
    /// [`RunNamespace::remove_files`](crate::RunNamespace::remove_files) and only warns on
    /// stderr if that fails. Drop it after every process and node of the run is gone.
    pub fn new(namespace: crate::RunNamespace) -> Self {
        Self { namespace }
    }

    /// The run whose files this guard removes, to open nodes and endpoints on.
    pub fn namespace(&self) -> &crate::RunNamespace {
        &self.namespace
    }
}

impl Drop for RunFilesGuard {
    fn drop(&mut self) {
        if let Err(e) = self.namespace.remove_files() {
            eprintln!(
                "warning: could not remove files of run {}: {e}",
                self.namespace.prefix()
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unique_prefixes_name_their_creator() {
        let ns = crate::RunNamespace::unique("run");
        let file = format!("{}iceoryx2_node_x", ns.prefix());
        assert_eq!(
            unique_prefix_owner(&file),
            Some((ns.prefix().to_string(), std::process::id()))
        );
        for other in [
            "mpcnav_run_12x_ab_f",
            "mpcnav_run_12_zz_f",
            "myrun_1_2_3_",
            "mpcnav_run_12_ab",
        ] {
            assert_eq!(unique_prefix_owner(other), None, "{other}");
        }
    }

    #[test]
    fn only_the_files_of_dead_runs_go() {
        let base = std::env::temp_dir().join(format!("mpcnav-sweep-{}", std::process::id()));
        let (shm, root) = (base.join("shm"), base.join("root"));
        std::fs::create_dir_all(shm.join("x")).unwrap();
        std::fs::create_dir_all(root.join("nodes")).unwrap();
        let (dead, live, manual) = ("mpcnav_run_7_a1_", "mpcnav_run_8_b2_", "mine_");
        for p in [dead, live, manual] {
            std::fs::write(shm.join(format!("{p}data")), b"").unwrap();
            std::fs::create_dir_all(root.join("nodes").join(format!("{p}node"))).unwrap();
            std::fs::write(root.join(format!("{p}service")), b"").unwrap();
        }
        let removed = remove_dead_runs_in(&shm, &root, |pid| pid == 8).unwrap();
        assert_eq!(
            removed.into_iter().collect::<Vec<_>>(),
            [(dead.to_string(), 3)]
        );
        let mut left = Vec::new();
        collect_names(&shm, false, &mut left);
        collect_names(&root, true, &mut left);
        assert!(left.iter().all(|n| !n.starts_with(dead)), "{left:?}");
        for p in [live, manual] {
            assert_eq!(
                left.iter().filter(|n| n.starts_with(p)).count(),
                3,
                "{p}: {left:?}"
            );
        }
        std::fs::remove_dir_all(&base).unwrap();
    }
}
