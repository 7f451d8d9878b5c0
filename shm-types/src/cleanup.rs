//! Removal of a run's shared-memory files.
//!
//! iceoryx2 leaves files behind after a crash (its dead-node cleanup reclaims them later), and
//! even a clean exit leaves a small global-management segment per prefix. A run owns its
//! prefix, so at its end everything carrying the prefix can go.

use std::path::Path;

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
pub fn leftover_files(prefix: &str, root: &Path) -> Vec<std::path::PathBuf> {
    let mut found = Vec::new();
    collect(Path::new("/dev/shm"), prefix, false, &mut found);
    collect(root, prefix, true, &mut found);
    found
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

fn collect(dir: &Path, prefix: &str, recurse: bool, out: &mut Vec<std::path::PathBuf>) {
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
    pub fn new(namespace: crate::RunNamespace) -> Self {
        Self { namespace }
    }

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
