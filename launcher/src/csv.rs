//! Reading back the CSVs the launcher writes (`episodes.csv`, `learner.csv`, `evals.csv`) by
//! column name: one reader for the resume and the experiment report, so both see the same
//! rows of a run that was killed mid-write.

use std::path::Path;

use crate::error::{Error, Result};

/// A CSV file with a header.
pub struct Csv {
    columns: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Csv {
    /// Reads `path`; a missing or empty file is an error.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(Error::file("read", path))?;
        Self::parse(&text).ok_or_else(|| Error::content(path)("the file is empty"))
    }

    /// Reads `path`; None if it does not exist (yet) or has no complete header line.
    pub fn read_if_exists(path: &Path) -> Result<Option<Self>> {
        match std::fs::read_to_string(path) {
            Ok(text) => Ok(Self::parse(&text)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(Error::file("read", path)(e)),
        }
    }

    fn parse(text: &str) -> Option<Self> {
        // A launcher killed mid-write can leave a cut-off last line (no newline yet): not a row.
        let complete = &text[..text.rfind('\n')?];
        let split = |l: &str| l.split(',').map(|c| c.trim().to_string()).collect();
        let mut lines = complete.lines().filter(|l| !l.trim().is_empty());
        let columns: Vec<String> = split(lines.next()?);
        let rows = lines.map(split).collect();
        Some(Self { columns, rows })
    }

    /// The index of column `name`; `path` is for the error.
    pub fn column(&self, name: &str, path: &Path) -> Result<usize> {
        self.columns
            .iter()
            .position(|c| c == name)
            .ok_or_else(|| Error::content(path)(format!("no column {name:?}")))
    }

    /// The rows with as many fields as the header.
    pub fn whole_rows(&self) -> impl Iterator<Item = &Vec<String>> {
        let n = self.columns.len();
        self.rows.iter().filter(move |r| r.len() == n)
    }
}
