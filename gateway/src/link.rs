//! The Zenoh session between hosts: who listens, who connects, how a peer proves it belongs,
//! and the key expressions of a run.
//!
//! The learner host's gateway is a Zenoh peer listening on one endpoint; every actor host's
//! gateway is a Zenoh client of it, so no actor host ever talks to another and scouting is off
//! (nothing is multicast on the user's network). A client whose link drops keeps retrying the
//! endpoint in the background; the gateways above notice the silence and pause the actors.

use std::net::IpAddr;
use std::path::{Path, PathBuf};

use zenoh::Wait;

/// The Zenoh user name both sides use with a shared secret; the secret is the password, which
/// Zenoh's `usrpwd` authentication checks by HMAC over a fresh nonce (it never crosses the link
/// in clear).
const USER: &str = "mpcnav";

/// Why the link could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The endpoint is not `tcp/HOST:PORT` (another protocol, an empty host, or a port missing
    /// or not a number up to 65535): fix the address given to `--listen` / `--join`.
    #[error("endpoint {0:?} is not of the form tcp/HOST:PORT (e.g. tcp/127.0.0.1:7447)")]
    Endpoint(String),
    /// A listen endpoint that is not loopback was given without a secret: anyone who reaches
    /// the address could feed the learner. Holds the endpoint.
    #[error(
        "refusing to listen on {0} without a shared secret: anyone who reaches that address could feed the learner; pass --secret-file FILE (the same file on every host), or listen on 127.0.0.1"
    )]
    OpenWithoutSecret(String),
    /// The secret file could not be read, or its first line is not a usable secret (under 8
    /// characters, or holding `:`, `"` or `\`).
    #[error("cannot read the secret file {path}: {reason}")]
    Secret {
        /// The file that failed.
        path: PathBuf,
        /// Why, for the user.
        reason: String,
    },
    /// The learner host could not write Zenoh's password dictionary, `zenoh-users.txt` in its
    /// scratch directory (the run directory).
    #[error("cannot write Zenoh's password dictionary {}: {err}: the run directory must be writable", .path.display())]
    Dictionary {
        /// `<run dir>/zenoh-users.txt`.
        path: PathBuf,
        /// What the operating system reported.
        err: std::io::Error,
    },
    /// Zenoh refused an option or could not open the session. For an actor host this is also
    /// what a wrong secret looks like, since Zenoh cannot tell a refused secret from an absent
    /// listener.
    #[error("cannot {action}: {reason}")]
    Zenoh {
        /// What was being done ("listen on tcp/0.0.0.0:7447", "reach a learner host at ...").
        action: String,
        /// Zenoh's message, without the source location it appends.
        reason: String,
    },
}

/// How this host reaches the other.
#[derive(Debug, Clone)]
pub struct LinkConfig {
    /// `tcp/HOST:PORT`. (TLS would be Zenoh's `transport_tls` feature plus certificate flags:
    /// not built yet, README Limits.)
    pub endpoint: String,
    /// The shared secret, if one was given.
    pub secret: Option<String>,
}

impl LinkConfig {
    /// Reads the endpoint and the optional secret file (its first line, trimmed).
    pub fn new(endpoint: &str, secret_file: Option<&Path>) -> Result<Self, LinkError> {
        host_of(endpoint)?;
        let secret = match secret_file {
            None => None,
            Some(path) => Some(read_secret(path)?),
        };
        Ok(Self {
            endpoint: endpoint.to_string(),
            secret,
        })
    }

    /// Whether this host may listen on the endpoint: a non-loopback address needs a secret.
    pub fn check_listen(&self) -> Result<(), LinkError> {
        if !is_loopback(host_of(&self.endpoint)?) && self.secret.is_none() {
            return Err(LinkError::OpenWithoutSecret(self.endpoint.clone()));
        }
        Ok(())
    }

    /// The learner host's session: a peer that listens on the endpoint ([`Self::check_listen`]).
    pub fn listen(&self, scratch_dir: &Path) -> Result<zenoh::Session, LinkError> {
        self.check_listen()?;
        let mut config = base_config("peer")?;
        set(
            &mut config,
            "listen/endpoints",
            &format!("[{:?}]", self.endpoint),
        )?;
        if let Some(secret) = &self.secret {
            // Zenoh reads the accepted user:password pairs from a file; it is private to the
            // run (the run directory is the owner's only).
            let dictionary = scratch_dir.join("zenoh-users.txt");
            write_private(&dictionary, &format!("{USER}:{secret}\n")).map_err(|err| {
                LinkError::Dictionary {
                    path: dictionary.clone(),
                    err,
                }
            })?;
            set(
                &mut config,
                "transport/auth/usrpwd/dictionary_file",
                &format!("{:?}", dictionary.display().to_string()),
            )?;
        }
        open(config, &format!("listen on {}", self.endpoint))
    }

    /// An actor host's session: a client of the learner host, tried for up to `patience`
    /// (an actor host may start before its learner host, or while that one restarts). Zenoh
    /// cannot tell a refused secret from an absent listener, so both wait it out.
    pub fn connect(&self, patience: std::time::Duration) -> Result<zenoh::Session, LinkError> {
        let mut config = base_config("client")?;
        let endpoints = format!("[{:?}]", self.endpoint);
        set(&mut config, "connect/endpoints", &endpoints)?;
        if let Some(secret) = &self.secret {
            set(
                &mut config,
                "transport/auth/usrpwd/user",
                &format!("{USER:?}"),
            )?;
            set(
                &mut config,
                "transport/auth/usrpwd/password",
                &format!("{secret:?}"),
            )?;
        }
        let action = format!(
            "reach a learner host at {} within {patience:?}: refused or unreachable (is `launcher --listen` running there, with the same --secret-file?)",
            self.endpoint
        );
        let deadline = std::time::Instant::now() + patience;
        loop {
            match open(config.clone(), &action) {
                Ok(session) => return Ok(session),
                Err(e) if std::time::Instant::now() >= deadline => return Err(e),
                Err(_) => std::thread::sleep(std::time::Duration::from_millis(250)),
            }
        }
    }
}

/// The key expressions of run `run` (the learner host's run prefix).
#[derive(Debug, Clone)]
pub struct Keys {
    run: String,
}

/// How often the learner host's gateway says it is there.
pub const HEARTBEAT_EVERY: std::time::Duration = std::time::Duration::from_millis(100);

/// Where joining hosts ask to join: the one key outside every run, so a peer of another run
/// or schema gets a refusal instead of silence.
pub const JOIN_KEY: &str = "mpcnav/join";

impl Keys {
    /// The keys of run `run`, the learner host's run prefix (an actor host takes it from the
    /// welcome), so that no key of one run matches another run's.
    pub fn new(run: &str) -> Self {
        Self {
            run: run.to_string(),
        }
    }
    /// Batches of actor host `host`.
    pub fn batches(&self, host: u32) -> String {
        format!("mpcnav/{}/batch/{host}", self.run)
    }
    /// Every actor host's batches (a wildcard over [`Self::batches`]): what the learner
    /// host's gateway subscribes to; the host id is the last chunk of each sample's key.
    pub fn all_batches(&self) -> String {
        format!("mpcnav/{}/batch/*", self.run)
    }
    /// The learner host's acknowledgements to host `host`.
    pub fn acks(&self, host: u32) -> String {
        format!("mpcnav/{}/ack/{host}", self.run)
    }
    /// The learner host's gateway is alive (every [`HEARTBEAT_EVERY`]), whatever its learner
    /// does: a learner busy with a checkpoint is silent for a second or two, a link is not.
    pub fn heartbeat(&self) -> String {
        format!("mpcnav/{}/heartbeat", self.run)
    }
    /// The learner's status, forwarded by the learner host's gateway each time the learner
    /// publishes one ([`crate::wire::encode_status`]); every actor host hears it.
    pub fn status(&self) -> String {
        format!("mpcnav/{}/status", self.run)
    }
    /// Each new weights version of the policy, from the learner host to every actor host
    /// ([`crate::wire::encode_weights`]); the newest one is put again whenever a host joins, so
    /// the newcomer has a policy at once (the others ignore a version they already have).
    pub fn weights(&self) -> String {
        format!("mpcnav/{}/weights", self.run)
    }
    /// The run is over: every actor host stops.
    pub fn stop(&self) -> String {
        format!("mpcnav/{}/stop", self.run)
    }
}

fn base_config(mode: &str) -> Result<zenoh::Config, LinkError> {
    let mut config = zenoh::Config::default();
    set(&mut config, "mode", &format!("{mode:?}"))?;
    // No discovery on the user's network: the endpoint is the only way in.
    set(&mut config, "scouting/multicast/enabled", "false")?;
    set(&mut config, "scouting/gossip/enabled", "false")?;
    // No admin space or timestamps: nothing but our keys crosses the link.
    set(&mut config, "adminspace/enabled", "false")?;
    Ok(config)
}

fn set(config: &mut zenoh::Config, key: &str, json5: &str) -> Result<(), LinkError> {
    config
        .insert_json5(key, json5)
        .map_err(|e| LinkError::Zenoh {
            action: format!("set zenoh option {key} = {json5}"),
            reason: e.to_string(),
        })
}

fn open(config: zenoh::Config, action: &str) -> Result<zenoh::Session, LinkError> {
    zenoh::open(config).wait().map_err(|e| LinkError::Zenoh {
        action: action.to_string(),
        // Zenoh appends the source location of its error: not the user's business.
        reason: e
            .to_string()
            .split("  at ")
            .next()
            .unwrap_or("")
            .trim()
            .to_string(),
    })
}

/// The host part of `tcp/HOST:PORT`.
fn host_of(endpoint: &str) -> Result<&str, LinkError> {
    let bad = || LinkError::Endpoint(endpoint.to_string());
    let (proto, address) = endpoint.split_once('/').ok_or_else(bad)?;
    if proto != "tcp" {
        return Err(bad());
    }
    let address = address.split('#').next().unwrap_or(address);
    let (host, port) = address.rsplit_once(':').ok_or_else(bad)?;
    port.parse::<u16>().map_err(|_| bad())?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() {
        return Err(bad());
    }
    Ok(host)
}

fn is_loopback(host: &str) -> bool {
    host == "localhost" || host.parse::<IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

fn read_secret(path: &Path) -> Result<String, LinkError> {
    let err = |reason: String| LinkError::Secret {
        path: path.to_path_buf(),
        reason,
    };
    let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
    let secret = text.lines().next().unwrap_or("").trim().to_string();
    if secret.len() < 8 {
        return Err(err(
            "the secret (its first line) must be at least 8 characters".into(),
        ));
    }
    if secret.contains(':') || secret.contains('"') || secret.contains('\\') {
        return Err(err("the secret may not contain ':', '\"' or '\\'".into()));
    }
    Ok(secret)
}

fn write_private(path: &Path, text: &str) -> std::io::Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(path)?;
    file.write_all(text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_parse_and_loopback_is_recognised() {
        assert_eq!(host_of("tcp/127.0.0.1:7447").unwrap(), "127.0.0.1");
        assert_eq!(host_of("tcp/[::1]:7447").unwrap(), "::1");
        assert_eq!(host_of("tcp/learner.lab:7447").unwrap(), "learner.lab");
        for bad in [
            "127.0.0.1:7447",
            "tls/learner.lab:7447",
            "udp/1.2.3.4:1",
            "tcp/1.2.3.4",
            "tcp/:7447",
            "tcp/h:99999",
        ] {
            assert!(host_of(bad).is_err(), "{bad}");
        }
        assert!(is_loopback("127.0.0.1") && is_loopback("::1") && is_loopback("localhost"));
        assert!(!is_loopback("0.0.0.0") && !is_loopback("10.0.0.5") && !is_loopback("learner"));
    }

    #[test]
    fn an_open_address_needs_a_secret() {
        let dir = std::env::temp_dir();
        let link = LinkConfig::new("tcp/0.0.0.0:7447", None).unwrap();
        let Err(err) = link.listen(&dir) else {
            panic!("listening on 0.0.0.0 without a secret was allowed")
        };
        assert!(matches!(err, LinkError::OpenWithoutSecret(_)), "{err}");
        assert!(err.to_string().contains("--secret-file"));
    }

    #[test]
    fn a_short_or_unreadable_secret_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let short = dir.path().join("short");
        std::fs::write(&short, "abc\n").unwrap();
        assert!(LinkConfig::new("tcp/127.0.0.1:1", Some(&short)).is_err());
        assert!(LinkConfig::new("tcp/127.0.0.1:1", Some(&dir.path().join("none"))).is_err());
        let good = dir.path().join("good");
        std::fs::write(&good, "  correct horse battery  \nignored").unwrap();
        let link = LinkConfig::new("tcp/127.0.0.1:1", Some(&good)).unwrap();
        assert_eq!(link.secret.as_deref(), Some("correct horse battery"));
    }

    #[test]
    fn an_unwritable_run_directory_is_named_as_such_not_as_the_secret_file() {
        let dir = tempfile::tempdir().unwrap();
        let secret = dir.path().join("secret");
        std::fs::write(&secret, "correct horse battery\n").unwrap();
        let link = LinkConfig::new("tcp/127.0.0.1:1", Some(&secret)).unwrap();
        let Err(err) = link.listen(&dir.path().join("missing")) else {
            panic!("listened without writing the password dictionary")
        };
        assert!(matches!(err, LinkError::Dictionary { .. }), "{err}");
        let text = err.to_string();
        assert!(
            text.contains("zenoh-users.txt") && text.contains("must be writable"),
            "{text}"
        );
    }
}
