//! Files that dead runs left behind in shared memory. A launcher that is killed (`kill -9`, a
//! crash, a power cut of the VM) cannot remove its run's files; its children and attached
//! experts exit on their own, and the files go at the next launcher start or with
//! `launcher clean`. A run is dead when the process that named it is gone (see
//! `shm_types::cleanup`), so live runs, other users' tests and hand-chosen prefixes stay.

use crate::error::{Error, Result};
use shm_types::RunNamespace;
use shm_types::cleanup::remove_dead_runs;

/// What a sweep removed.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Swept {
    /// Prefixes of the dead runs whose files were removed.
    pub prefixes: Vec<String>,
    /// Files and directories removed, all runs together.
    pub files: usize,
}

/// Removes the files of every dead run from `/dev/shm` and the iceoryx2 root.
pub fn sweep_dead_runs() -> Result<Swept> {
    let root = RunNamespace::default_root_dir();
    let removed = remove_dead_runs(&root).map_err(|e| {
        Error::Run(format!(
            "cannot remove the files of dead runs under /dev/shm or {}: {e}",
            root.display()
        ))
    })?;
    Ok(Swept {
        files: removed.values().sum(),
        prefixes: removed.into_keys().collect(),
    })
}

impl std::fmt::Display for Swept {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.prefixes.is_empty() {
            return write!(f, "no files of dead runs");
        }
        write!(
            f,
            "removed {} files of {} dead run(s): {}",
            self.files,
            self.prefixes.len(),
            self.prefixes.join(", ")
        )
    }
}
