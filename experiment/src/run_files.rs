//! What a finished run of a plan leaves in its job's results folder: the files the report
//! reads, where its CPU went, its TensorBoard series and its launcher log.

use std::path::Path;

use launcher::error::{Error, Result};

/// Copies what the report reads (CSVs, final evaluation, log), where the run's CPU went and
/// its TensorBoard series (`tb/`: `tensorboard --logdir` on the results shows every cell and
/// seed) from the scratch run into the job's results folder `kept` (`<cell>/seed-<s>`).
pub(super) fn keep(kept: &Path, run_dir: &Path, log_path: &Path) -> Result<()> {
    std::fs::create_dir_all(kept).map_err(Error::file("create", kept))?;
    for name in [
        "evals.csv",
        "episodes.csv",
        "learner.csv",
        "eval.json",
        launcher::cpu_time::CPU_FILE,
    ] {
        let from = run_dir.join(name);
        if from.is_file() {
            std::fs::copy(&from, kept.join(name)).map_err(Error::file("copy", &from))?;
        }
    }
    let tb = run_dir.join(launcher::metrics::board::TB_DIR);
    if tb.is_dir() {
        let to = kept.join(launcher::metrics::board::TB_DIR);
        // A rerun of the cell replaces the series of the run it replaces.
        if to.exists() {
            std::fs::remove_dir_all(&to).map_err(Error::file("clear", &to))?;
        }
        std::fs::create_dir_all(&to).map_err(Error::file("create", &to))?;
        for entry in std::fs::read_dir(&tb).map_err(Error::file("read", &tb))? {
            let from = entry.map_err(Error::file("read", &tb))?.path();
            if from.is_file()
                && let Some(name) = from.file_name()
            {
                std::fs::copy(&from, to.join(name)).map_err(Error::file("copy", &from))?;
            }
        }
    }
    std::fs::copy(log_path, kept.join("launcher.log")).map_err(Error::file("copy", log_path))?;
    Ok(())
}
