//! Loading a scenario: the built-in worlds, a TOML file, or either by a name-or-path argument;
//! every loader parses and validates (`validate.rs`), so a shipped world and a user's file go
//! through the same checks.

use std::path::Path;

use crate::scenario::Scenario;
use crate::validate::{self, ScenarioError};

/// Built-in worlds: (name, TOML text). The files in `worlds/` are the source of truth, so
/// the shipped worlds exercise the same parser and validator as a user's file.
const BUILTIN: &[(&str, &str)] = &[
    ("static", include_str!("../../worlds/static.toml")),
    ("dynamic", include_str!("../../worlds/dynamic.toml")),
    ("train1", include_str!("../../worlds/train1.toml")),
    ("train2", include_str!("../../worlds/train2.toml")),
    ("train3", include_str!("../../worlds/train3.toml")),
    ("train4", include_str!("../../worlds/train4.toml")),
    ("train5", include_str!("../../worlds/train5.toml")),
    ("unseen", include_str!("../../worlds/unseen.toml")),
    ("office", include_str!("../../worlds/office.toml")),
];

impl Scenario {
    /// Names of the built-in worlds.
    pub fn builtin_names() -> impl Iterator<Item = &'static str> {
        BUILTIN.iter().map(|(n, _)| *n)
    }

    /// A built-in world by name (`static`, `dynamic`, `train1`..`train5`, `unseen`,
    /// `office`).
    pub fn builtin(name: &str) -> Result<Scenario, ScenarioError> {
        let (n, text) = BUILTIN.iter().find(|(n, _)| *n == name).ok_or_else(|| {
            ScenarioError::UnknownWorld {
                name: name.to_string(),
                builtins: Self::builtin_names().collect::<Vec<_>>().join(", "),
            }
        })?;
        Self::from_toml_str(text, &format!("worlds/{n}.toml (built in)"))
    }

    /// Loads and validates a TOML scenario file.
    pub fn load(path: impl AsRef<Path>) -> Result<Scenario, ScenarioError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ScenarioError::Io {
            file: file.clone(),
            reason: e.to_string(),
        })?;
        Self::from_toml_str(&text, &file)
    }

    /// A built-in name, or else a path to a TOML file.
    pub fn by_name_or_path(s: &str) -> Result<Scenario, ScenarioError> {
        if BUILTIN.iter().any(|(n, _)| *n == s) {
            return Self::builtin(s);
        }
        if Path::new(s).exists() {
            return Self::load(s);
        }
        Err(ScenarioError::UnknownWorld {
            name: s.to_string(),
            builtins: Self::builtin_names().collect::<Vec<_>>().join(", "),
        })
    }

    /// Parses and validates TOML text; `file` names the source in error messages.
    pub fn from_toml_str(text: &str, file: &str) -> Result<Scenario, ScenarioError> {
        let scenario: Scenario = toml::from_str(text).map_err(|e| {
            let line = e.span().map(|s| {
                text.as_bytes()[..s.start.min(text.len())]
                    .iter()
                    .filter(|&&b| b == b'\n')
                    .count()
                    + 1
            });
            ScenarioError::Parse {
                file: file.to_string(),
                line,
                message: e.message().trim().replace('\n', " "),
            }
        })?;
        validate::validate(&scenario, file)?;
        Ok(scenario)
    }

    /// Checks a scenario built in code (the loaders already do this).
    pub fn validate(&self) -> Result<(), ScenarioError> {
        validate::validate(self, &format!("scenario `{}`", self.name))
    }
}
