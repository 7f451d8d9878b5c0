//! Joining a run: an actor host asks, the learner host answers with a welcome or one line
//! saying why not.
//!
//! The welcome carries everything the actor host must not decide for itself, so one run has
//! one definition of each fact: the run's identity, the actor ids the host's actors take (ids
//! are the learner's key for fairness and validation, so they are unique across hosts), how
//! many actors the MPC-rate schedule spreads over, and the actor and expert configs of the
//! run, verbatim.

use crate::wire::{Reader, SCHEMA, WireError, Writer};

/// An actor host's request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Hello {
    /// The wire schema the actor host speaks ([`SCHEMA`] when made by [`Hello::new`]); encoded
    /// first, so a learner host of any version can read it and refuse a mismatch in one line.
    pub schema: u32,
    /// The run this host belonged to before (a restarted gateway); empty on a first join.
    pub expect_run: String,
    /// Stable across the host's gateway restarts, so a restart gets the same actor ids.
    pub host_token: u64,
    /// For the learner host's log.
    pub host_name: String,
    /// How many actors the host runs: the number of consecutive actor ids it asks for (at
    /// least 1; a host that joined before must ask for the same number).
    pub actors: u32,
}

/// The learner host's yes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Welcome {
    /// The learner host's run prefix: the run in every key expression of the link
    /// ([`Keys`](crate::link::Keys)), and what a restarted gateway names in
    /// [`Hello::expect_run`].
    pub run: String,
    /// The host's number in key expressions.
    pub host_id: u32,
    /// The host's actors are ids `first_actor_id..first_actor_id + actors`.
    pub first_actor_id: u32,
    /// Actors the run's MPC-rate schedule counts (every host's, as of this join).
    pub run_actors: u32,
    /// The run's `[actor]` table, TOML.
    pub actor_config: String,
    /// The run's `[expert]` table as the launcher writes it for its experts, JSON (empty: the
    /// expert's defaults); the actor host saves it as `expert.json`.
    pub expert_config: String,
}

/// The learner host's answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Answer {
    /// Joined: the host's identity in the run and the run's configs.
    Welcome(Welcome),
    /// Not joined, with one line for the user saying why and what to do (another run, another
    /// schema, no room for the actors, a changed actor count, an unreadable request).
    Refused(String),
}

impl Hello {
    /// A request in this build's [`SCHEMA`]; `expect_run` is empty on a first join.
    pub fn new(expect_run: &str, host_token: u64, host_name: &str, actors: u32) -> Self {
        Self {
            schema: SCHEMA,
            expect_run: expect_run.to_string(),
            host_token,
            host_name: host_name.to_string(),
            actors,
        }
    }

    /// The request's bytes (the payload of the query on [`JOIN_KEY`](crate::link::JOIN_KEY)):
    /// schema `u32`, `expect_run` text, `host_token` `u64`, `host_name` text, `actors` `u32`,
    /// little-endian, text as a `u32` byte length and UTF-8.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::default();
        // The schema first: a peer of any other version still reads this far.
        w.u32(self.schema);
        w.text(&self.expect_run);
        w.u64(self.host_token);
        w.text(&self.host_name);
        w.u32(self.actors);
        w.into_bytes()
    }

    /// Reads a hello; a peer of another schema yields just its schema number (`Err(n)`), so
    /// the answer can say which versions met.
    pub fn decode(bytes: &[u8]) -> Result<Result<Self, u32>, WireError> {
        let mut r = Reader::new(bytes, "join request");
        let schema = r.u32()?;
        if schema != SCHEMA {
            return Ok(Err(schema));
        }
        let hello = Self {
            schema,
            expect_run: r.text()?,
            host_token: r.u64()?,
            host_name: r.text()?,
            actors: r.u32()?,
        };
        r.finish()?;
        Ok(Ok(hello))
    }
}

impl Answer {
    /// The answer's bytes (the reply to the join query): a tag `u8`, then for `0` (refused)
    /// the reason text, for `1` (welcome) `run` text, `host_id`, `first_actor_id` and
    /// `run_actors` as `u32`, `actor_config` and `expert_config` texts.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::default();
        match self {
            Answer::Refused(reason) => {
                w.u8(0);
                w.text(reason);
            }
            Answer::Welcome(x) => {
                w.u8(1);
                w.text(&x.run);
                w.u32(x.host_id);
                w.u32(x.first_actor_id);
                w.u32(x.run_actors);
                w.text(&x.actor_config);
                w.text(&x.expert_config);
            }
        }
        w.into_bytes()
    }

    /// Reads what [`Answer::encode`] wrote; an unknown tag, a short message or trailing bytes
    /// is an error (the actor host turns it into a refusal: "unreadable answer").
    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        let mut r = Reader::new(bytes, "join answer");
        let answer = match r.u8()? {
            0 => Answer::Refused(r.text()?),
            1 => Answer::Welcome(Welcome {
                run: r.text()?,
                host_id: r.u32()?,
                first_actor_id: r.u32()?,
                run_actors: r.u32()?,
                actor_config: r.text()?,
                expert_config: r.text()?,
            }),
            tag => {
                return Err(WireError::Tag {
                    what: "join answer",
                    tag,
                });
            }
        };
        r.finish()?;
        Ok(answer)
    }
}

/// One joined host, as the learner host keeps it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct JoinedHost {
    /// The host's [`Hello::host_token`]: a request with the same token is this host again and
    /// gets the same ids.
    pub token: u64,
    /// The host's [`Hello::host_name`], for the log.
    pub name: String,
    /// The host's number in key expressions, in order of joining from 0.
    pub host_id: u32,
    /// The host's actors are ids `first_actor_id..first_actor_id + actors`.
    pub first_actor_id: u32,
    /// How many actors the host runs (fixed at its first join).
    pub actors: u32,
}

impl JoinedHost {
    /// Whether actor `id` is one of this host's.
    pub fn owns_actor(&self, id: u32) -> bool {
        (self.first_actor_id..self.first_actor_id + self.actors).contains(&id)
    }
}

/// The learner host's side: who has joined, and the actor ids still free.
///
/// Kept in a file of the run directory as well ([`Roster::save`]): a restarted gateway must
/// know the hosts its predecessor admitted, whose gateways reconnect by themselves and go on
/// sending under the ids they were given.
#[derive(Debug, Clone)]
pub struct Roster {
    run: String,
    /// Ids below this are the learner host's own actors or taken by a joined host.
    next_actor_id: u32,
    max_actors: u32,
    actor_config: String,
    expert_config: String,
    hosts: Vec<JoinedHost>,
}

impl Roster {
    /// A roster for run `run` whose own host runs `local_actors` actors (ids `0..local_actors`)
    /// and whose learner takes ids below `max_actors`.
    pub fn new(
        run: &str,
        local_actors: u32,
        max_actors: u32,
        actor_config: String,
        expert_config: String,
    ) -> Self {
        Self {
            run: run.to_string(),
            next_actor_id: local_actors,
            max_actors,
            actor_config,
            expert_config,
            hosts: Vec::new(),
        }
    }

    /// Takes over the hosts a previous gateway of the same run admitted, if `path` holds them
    /// (another run's file is ignored: its hosts belong to that run).
    pub fn restore(&mut self, path: &std::path::Path) -> Result<usize, String> {
        let text = match std::fs::read_to_string(path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
            Err(e) => return Err(format!("cannot read {}: {e}", path.display())),
        };
        let saved: SavedRoster =
            toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        if saved.run != self.run {
            return Ok(0);
        }
        self.next_actor_id = self.next_actor_id.max(saved.next_actor_id);
        self.hosts = saved.hosts;
        Ok(self.hosts.len())
    }

    /// Writes the admitted hosts to `path` (whole or not at all: written beside, then renamed).
    pub fn save(&self, path: &std::path::Path) -> std::io::Result<()> {
        let saved = SavedRoster {
            run: self.run.clone(),
            next_actor_id: self.next_actor_id,
            hosts: self.hosts.clone(),
        };
        let text = toml::to_string(&saved).map_err(std::io::Error::other)?;
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, text)?;
        std::fs::rename(&tmp, path)
    }

    /// Every admitted host, in order of joining (restored ones included).
    pub fn hosts(&self) -> &[JoinedHost] {
        &self.hosts
    }

    /// The admitted host with number `host_id`; `None` for an id nobody was given (a batch
    /// under it is a stranger's and is dropped).
    pub fn host(&self, host_id: u32) -> Option<&JoinedHost> {
        self.hosts.iter().find(|h| h.host_id == host_id)
    }

    /// Answers a join request (the raw bytes of one).
    pub fn answer(&mut self, request: &[u8]) -> Answer {
        let hello = match Hello::decode(request) {
            Ok(Ok(hello)) => hello,
            Ok(Err(schema)) => {
                return Answer::Refused(format!(
                    "the learner host speaks mpcnav wire schema {SCHEMA}, this actor host {schema}: run the same mpcnav version on both"
                ));
            }
            Err(e) => return Answer::Refused(format!("unreadable join request: {e}")),
        };
        if !hello.expect_run.is_empty() && hello.expect_run != self.run {
            return Answer::Refused(format!(
                "this actor host belongs to run {}, the learner host now runs {}: restart the actor host's launcher to join the new run",
                hello.expect_run, self.run
            ));
        }
        let host = match self.hosts.iter().find(|h| h.token == hello.host_token) {
            Some(host) if host.actors == hello.actors => host.clone(),
            Some(host) => {
                return Answer::Refused(format!(
                    "host {} joined with {} actors and now asks for {}: restart its launcher to change the count",
                    host.name, host.actors, hello.actors
                ));
            }
            None => {
                if hello.actors == 0 {
                    return Answer::Refused("an actor host needs at least 1 actor".into());
                }
                let free = self.max_actors.saturating_sub(self.next_actor_id);
                if hello.actors > free {
                    return Answer::Refused(format!(
                        "the run has room for {free} more actors (learner max_actors {}), the host asks for {}",
                        self.max_actors, hello.actors
                    ));
                }
                let host = JoinedHost {
                    token: hello.host_token,
                    name: hello.host_name.clone(),
                    host_id: self.hosts.len() as u32,
                    first_actor_id: self.next_actor_id,
                    actors: hello.actors,
                };
                self.next_actor_id += hello.actors;
                self.hosts.push(host.clone());
                host
            }
        };
        Answer::Welcome(Welcome {
            run: self.run.clone(),
            host_id: host.host_id,
            first_actor_id: host.first_actor_id,
            run_actors: self.next_actor_id,
            actor_config: self.actor_config.clone(),
            expert_config: self.expert_config.clone(),
        })
    }
}

/// The roster file.
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct SavedRoster {
    run: String,
    next_actor_id: u32,
    hosts: Vec<JoinedHost>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn roster() -> Roster {
        Roster::new("run_a_", 2, 8, "seed = 3\n".into(), String::new())
    }

    fn welcome(answer: Answer) -> Welcome {
        match answer {
            Answer::Welcome(w) => w,
            Answer::Refused(why) => panic!("refused: {why}"),
        }
    }

    #[test]
    fn hosts_get_disjoint_actor_ids_and_a_restart_keeps_its_own() {
        let mut r = roster();
        let a = welcome(r.answer(&Hello::new("", 11, "a", 3).encode()));
        let b = welcome(r.answer(&Hello::new("", 22, "b", 2).encode()));
        assert_eq!((a.host_id, a.first_actor_id, a.run_actors), (0, 2, 5));
        assert_eq!((b.host_id, b.first_actor_id, b.run_actors), (1, 5, 7));
        assert_eq!(a.actor_config, "seed = 3\n");
        // A restarted gateway of host a, now knowing its run.
        let again = welcome(r.answer(&Hello::new("run_a_", 11, "a", 3).encode()));
        assert_eq!((again.host_id, again.first_actor_id), (0, 2));
        assert_eq!(r.hosts().len(), 2);
        assert!(r.host(0).unwrap().owns_actor(4) && !r.host(0).unwrap().owns_actor(5));
    }

    #[test]
    fn another_run_another_schema_or_too_many_actors_is_refused_in_one_line() {
        let mut r = roster();
        let refused = |a: Answer| match a {
            Answer::Refused(why) => {
                assert!(!why.contains('\n'), "{why}");
                why
            }
            Answer::Welcome(w) => panic!("welcomed: {w:?}"),
        };
        assert!(refused(r.answer(&Hello::new("run_b_", 1, "x", 1).encode())).contains("run_b_"));
        let mut other_schema = Hello::new("", 1, "x", 1);
        other_schema.schema = SCHEMA + 1;
        assert!(refused(r.answer(&other_schema.encode())).contains("schema"));
        assert!(refused(r.answer(&Hello::new("", 1, "x", 7).encode())).contains("room for 6"));
        assert!(refused(r.answer(&[1, 2])).contains("unreadable"));
        assert!(r.hosts().is_empty());
    }

    #[test]
    fn a_restarted_gateway_knows_the_hosts_its_predecessor_admitted() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("hosts.toml");
        let mut first = roster();
        welcome(first.answer(&Hello::new("", 11, "a", 3).encode()));
        first.save(&path).unwrap();
        let mut second = roster();
        assert_eq!(second.restore(&path), Ok(1));
        assert_eq!(second.host(0), first.host(0));
        // A new host gets the next ids, not the restored host's.
        let b = welcome(second.answer(&Hello::new("", 22, "b", 1).encode()));
        assert_eq!(b.first_actor_id, 5);
        // Another run's file is not this run's roster.
        let mut other = Roster::new("run_b_", 0, 8, String::new(), String::new());
        assert_eq!(other.restore(&path), Ok(0));
        assert!(other.hosts().is_empty());
    }

    #[test]
    fn answers_read_back() {
        let w = Answer::Welcome(Welcome {
            run: "r".into(),
            host_id: 1,
            first_actor_id: 4,
            run_actors: 9,
            actor_config: "a = 1".into(),
            expert_config: "b = 2".into(),
        });
        assert_eq!(Answer::decode(&w.encode()).unwrap(), w);
        let no = Answer::Refused("why".into());
        assert_eq!(Answer::decode(&no.encode()).unwrap(), no);
        assert!(Answer::decode(&[7]).is_err());
    }
}
