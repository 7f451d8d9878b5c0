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

/// Where the learner's networks live. The launcher passes it on to the learner with `--device`;
/// the learner resolves `auto` against the libtorch it runs on. No `Default`: the learner alone
/// defaults to `cpu` and the launcher to `auto`, each in its own config.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Device {
    /// The CPU, always available (the learner's own default).
    Cpu,
    /// The first CUDA GPU; an error where libtorch sees none.
    Cuda,
    /// CUDA when a GPU is visible, else CPU.
    Auto,
}

impl Device {
    /// Lower-case name, as in flags, run files, configs and checkpoints.
    pub fn name(self) -> &'static str {
        match self {
            Self::Cpu => "cpu",
            Self::Cuda => "cuda",
            Self::Auto => "auto",
        }
    }
}

impl std::str::FromStr for Device {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda),
            "auto" => Ok(Self::Auto),
            other => Err(format!("unknown device {other:?}: use cpu, cuda or auto")),
        }
    }
}

impl std::fmt::Display for Device {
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

    #[test]
    fn device_names_parse_back_in_any_case_and_in_serde_and_clap() {
        use clap::ValueEnum;
        for d in [Device::Cpu, Device::Cuda, Device::Auto] {
            assert_eq!(d.name().parse::<Device>(), Ok(d));
            assert_eq!(d.name().to_uppercase().parse::<Device>(), Ok(d));
            assert_eq!(d.to_string(), d.name());
            let de = serde::de::value::StrDeserializer::<serde::de::value::Error>::new(d.name());
            assert_eq!(Device::deserialize(de), Ok(d));
            // `--device` spells the values as the configs do.
            assert_eq!(Device::from_str(d.name(), false), Ok(d));
        }
        assert!("gpu".parse::<Device>().is_err());
    }
}
