//! Settings that more than one process reads, defined once: the launcher, the actors and the
//! learner each parse them from their flags and run files with these very types.

use serde::{Deserialize, Serialize};

/// Which learning algorithm a run trains. The learner updates with it; the actors explore with
/// it (and, for GPS, let the MPC drive every episode).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    /// Soft Actor-Critic (Haarnoja et al. 2018), the paper's agent: the actors sample the
    /// squashed Gaussian policy.
    #[default]
    Sac,
    /// TD3 (Fujimoto et al. 2018), the paper's second agent: a deterministic policy plus
    /// clipped Gaussian action noise.
    Td3,
    /// Guided Policy Search baseline as the paper runs it: the MPC drives every episode, told
    /// the policy's action and penalised for deviating from it; the policy learns by regression
    /// on the MPC's actions. The MPC-rate schedule does not apply (eps = 1).
    Gps,
}

impl Algorithm {
    /// Lower-case name, as in flags, run files, logs and recordings.
    pub fn name(self) -> &'static str {
        match self {
            Self::Sac => "sac",
            Self::Td3 => "td3",
            Self::Gps => "gps",
        }
    }
}

impl std::str::FromStr for Algorithm {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "sac" => Ok(Self::Sac),
            "td3" => Ok(Self::Td3),
            "gps" => Ok(Self::Gps),
            other => Err(format!("unknown algorithm {other:?}: use sac, td3 or gps")),
        }
    }
}

impl std::fmt::Display for Algorithm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_back_in_any_case_and_in_serde() {
        for a in [Algorithm::Sac, Algorithm::Td3, Algorithm::Gps] {
            assert_eq!(a.name().parse::<Algorithm>(), Ok(a));
            assert_eq!(a.name().to_uppercase().parse::<Algorithm>(), Ok(a));
            let de = serde::de::value::StrDeserializer::<serde::de::value::Error>::new(a.name());
            assert_eq!(Algorithm::deserialize(de), Ok(a));
        }
        assert!("ppo".parse::<Algorithm>().is_err());
    }
}
