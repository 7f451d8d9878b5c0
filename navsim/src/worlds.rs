//! The world (or worlds) a run trains in. Worlds of one run may differ in anything, arena and
//! robot included: every expert request carries its actor's world.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::scenario::Scenario;

/// One world or several, each a built-in name (`static`, `train1`, ...) or a scenario TOML
/// path. In a run file: a string (`"static"`, or `"train1,train2"`) or an array of strings;
/// on the command line: a comma-separated list.
///
/// With several worlds every actor takes them in rounds: each round visits every world once,
/// in an order shuffled by the actor's own seeded stream. Every actor sees every world, its
/// data is balanced over them at any time, and the mix does not depend on the number of
/// actors.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Worlds(Vec<String>);

/// Worlds one run may draw from (an episode summary carries the index in one byte).
pub const MAX_WORLDS: usize = 64;

impl Worlds {
    /// A list of worlds; errors on an empty list, an empty name or more than
    /// [`MAX_WORLDS`] names. Names are trimmed but not checked against the built-in worlds or
    /// the file system ([`Worlds::load`] does that).
    pub fn new(names: Vec<String>) -> Result<Self, String> {
        if names.is_empty() {
            return Err("world: name at least one world".into());
        }
        if names.len() > MAX_WORLDS {
            return Err(format!("world: at most {MAX_WORLDS} worlds per run"));
        }
        if let Some(bad) = names.iter().find(|n| n.trim().is_empty()) {
            return Err(format!("world: empty world name in {bad:?}"));
        }
        Ok(Self(
            names.into_iter().map(|n| n.trim().to_string()).collect(),
        ))
    }

    /// The worlds in the order given, names trimmed: built-in names or scenario file paths
    /// (at least one, at most [`MAX_WORLDS`]).
    pub fn names(&self) -> &[String] {
        &self.0
    }

    /// The first world: the one a single-world run trains in.
    pub fn first(&self) -> &str {
        &self.0[0]
    }

    /// A short label for directory names: the world's file stem, or `first+N` for several.
    pub fn label(&self) -> String {
        let stem = |w: &str| {
            std::path::Path::new(w)
                .file_stem()
                .map(|s| s.to_string_lossy().to_string())
                .unwrap_or_else(|| "world".into())
        };
        match self.0.len() {
            1 => stem(&self.0[0]),
            n => format!("{}+{}", stem(&self.0[0]), n - 1),
        }
    }

    /// Loads every scenario.
    pub fn load(&self) -> Result<Vec<Scenario>, String> {
        self.0
            .iter()
            .map(|w| Scenario::by_name_or_path(w).map_err(|e| e.to_string()))
            .collect()
    }
}

impl Default for Worlds {
    fn default() -> Self {
        Self(vec!["static".into()])
    }
}

impl std::fmt::Display for Worlds {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0.join(","))
    }
}

impl std::str::FromStr for Worlds {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::new(s.split(',').map(str::to_string).collect())
    }
}

impl Serialize for Worlds {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self.0.as_slice() {
            [one] => s.serialize_str(one),
            many => many.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for Worlds {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum OneOrMany {
            One(String),
            Many(Vec<String>),
        }
        let names = match OneOrMany::deserialize(d)? {
            OneOrMany::One(s) => s.split(',').map(str::to_string).collect(),
            OneOrMany::Many(v) => v,
        };
        Worlds::new(names).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_a_string_a_list_or_an_array() {
        #[derive(Deserialize, Serialize)]
        struct T {
            world: Worlds,
        }
        let one: T = toml::from_str("world = \"static\"").unwrap();
        assert_eq!(one.world.names(), ["static"]);
        let listed: T = toml::from_str("world = \"train1, train2\"").unwrap();
        assert_eq!(listed.world.names(), ["train1", "train2"]);
        let array: T = toml::from_str("world = [\"train1\", \"unseen\"]").unwrap();
        assert_eq!(array.world.names(), ["train1", "unseen"]);
        assert!(toml::from_str::<T>("world = []").is_err());
        assert!(toml::from_str::<T>("world = \"a,,b\"").is_err());
        // One world round-trips as a plain string, several as an array.
        assert_eq!(toml::to_string(&one).unwrap().trim(), "world = \"static\"");
        let back: T = toml::from_str(&toml::to_string(&array).unwrap()).unwrap();
        assert_eq!(back.world, array.world);
        assert_eq!(array.world.label(), "train1+1");
    }
}
