//! The run description stored in the recording's `mpcnav.run` MCAP Metadata record.
//!
//! MCAP metadata is a string-to-string map, so every value is written as text that any tool can
//! show (`mcap info`, Foxglove, Python `mcap`), and parsed back strictly.

use std::collections::BTreeMap;
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use crate::schema::{SCHEMA_NAME, SCHEMA_VERSION};

/// What produced a recording. Fields other than `extra` map to metadata keys of the same name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunMetadata {
    /// World name or path (`static`, `dynamic`, a TOML file).
    pub world: String,
    /// The run's master seed.
    pub seed: u64,
    /// `sac`, `td3`, `gps`, ...
    pub algorithm: String,
    /// Initial MPC rate epsilon_0.
    pub eps0: f64,
    /// Version of the mpcnav build that wrote the file.
    pub project_version: String,
    /// Version of the transition schema (always [`SCHEMA_VERSION`] when our writer writes).
    pub schema_version: u32,
    /// Creation time, nanoseconds since the Unix epoch (0 asks the writer to use "now").
    pub created_unix_ns: u64,
    /// Further key/value pairs (run prefix, config digest, ...); keys must not collide with the
    /// fixed ones.
    pub extra: BTreeMap<String, String>,
}

const FIXED_KEYS: [&str; 8] = [
    "world",
    "seed",
    "algorithm",
    "eps0",
    "project_version",
    "schema_version",
    "created_unix_ns",
    "created_utc",
];

impl RunMetadata {
    /// Metadata for a run of this build, created now.
    pub fn new(world: &str, seed: u64, algorithm: &str, eps0: f64) -> Self {
        Self {
            world: world.to_string(),
            seed,
            algorithm: algorithm.to_string(),
            eps0,
            project_version: env!("CARGO_PKG_VERSION").to_string(),
            schema_version: SCHEMA_VERSION,
            created_unix_ns: unix_now_ns(),
            extra: BTreeMap::new(),
        }
    }

    /// The metadata record's map. `created_utc` (RFC 3339) and `schema_name` are added for
    /// people reading the file with generic tools; they are derived, not parsed back.
    pub fn to_map(&self) -> BTreeMap<String, String> {
        let mut map = self.extra.clone();
        map.insert("world".into(), self.world.clone());
        map.insert("seed".into(), self.seed.to_string());
        map.insert("algorithm".into(), self.algorithm.clone());
        // `{:?}` prints the shortest text that parses back to the same f64.
        map.insert("eps0".into(), format!("{:?}", self.eps0));
        map.insert("project_version".into(), self.project_version.clone());
        map.insert("schema_version".into(), self.schema_version.to_string());
        map.insert("schema_name".into(), SCHEMA_NAME.into());
        map.insert("created_unix_ns".into(), self.created_unix_ns.to_string());
        map.insert("created_utc".into(), rfc3339_utc(self.created_unix_ns));
        map
    }

    /// Parses a metadata record's map; the error names the missing or malformed key.
    pub fn from_map(map: &BTreeMap<String, String>) -> Result<Self, String> {
        fn get<'a>(map: &'a BTreeMap<String, String>, key: &str) -> Result<&'a str, String> {
            map.get(key)
                .map(String::as_str)
                .ok_or_else(|| format!("metadata key {key:?} is missing"))
        }
        fn parse<T: std::str::FromStr>(
            map: &BTreeMap<String, String>,
            key: &str,
        ) -> Result<T, String> {
            let text = get(map, key)?;
            text.parse()
                .map_err(|_| format!("metadata key {key:?} has unparsable value {text:?}"))
        }
        let extra = map
            .iter()
            .filter(|(k, _)| !FIXED_KEYS.contains(&k.as_str()) && k.as_str() != "schema_name")
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        Ok(Self {
            world: get(map, "world")?.to_string(),
            seed: parse(map, "seed")?,
            algorithm: get(map, "algorithm")?.to_string(),
            eps0: parse(map, "eps0")?,
            project_version: get(map, "project_version")?.to_string(),
            schema_version: parse(map, "schema_version")?,
            created_unix_ns: parse(map, "created_unix_ns")?,
            extra,
        })
    }
}

/// Nanoseconds since the Unix epoch (0 if the clock is before 1970).
pub fn unix_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// `YYYY-MM-DDTHH:MM:SS.mmmZ` for a Unix time in nanoseconds (proleptic Gregorian calendar).
pub fn rfc3339_utc(unix_ns: u64) -> String {
    let secs = unix_ns / 1_000_000_000;
    let millis = (unix_ns / 1_000_000) % 1000;
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let (y, m, d) = civil_from_days(days);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{millis:03}Z",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60
    )
}

/// Howard Hinnant's days-to-civil algorithm: days since 1970-01-01 to (year, month, day).
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + if m <= 2 { 1 } else { 0 };
    (y, m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn map_round_trip_keeps_every_field() {
        let mut meta = RunMetadata::new("static", 42, "sac", 0.25);
        meta.eps0 = 0.1 + 0.2; // not exactly representable as a short decimal
        meta.extra.insert("run_prefix".into(), "mpcnav_x_".into());
        let map = meta.to_map();
        assert_eq!(map["schema_name"], SCHEMA_NAME);
        assert_eq!(RunMetadata::from_map(&map), Ok(meta));
    }

    #[test]
    fn missing_or_bad_keys_are_named() {
        let mut map = RunMetadata::new("static", 1, "sac", 0.25).to_map();
        map.insert("seed".into(), "forty-two".into());
        assert!(
            RunMetadata::from_map(&map)
                .unwrap_err()
                .contains("\"seed\"")
        );
        map.remove("world");
        assert!(
            RunMetadata::from_map(&map)
                .unwrap_err()
                .contains("\"world\"")
        );
    }

    #[test]
    fn utc_formatting_matches_known_dates() {
        // Values from `date -u -d @<secs>`.
        assert_eq!(rfc3339_utc(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(
            rfc3339_utc(951_782_400_123_000_000),
            "2000-02-29T00:00:00.123Z"
        );
        assert_eq!(
            rfc3339_utc(1_797_084_656_000_000_000),
            "2026-12-12T14:10:56.000Z"
        );
    }
}
