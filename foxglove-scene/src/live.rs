//! A training actor's episodes served live to the Foxglove app over its WebSocket protocol.
//!
//! Resources: one Foxglove [`Context`] and the SDK's WebSocket server on it (with its own
//! tokio runtime threads), bound to one address; stopped, its clients closed, when the
//! [`LiveScene`] drops. The channels are the recorded scene's ([`crate::topics`]; no MPC plan:
//! the expert's answers carry only the action) and `/progress`, the actor's figures after
//! every episode as JSON. Nothing is built or encoded while no client subscribes, so serving
//! costs the actor one check per step ([`LiveScene::watched`]); log times are the wall clock,
//! so the app's live view keeps pace.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};

use foxglove::messages::{Log, log};
use foxglove::{Channel, Context, WebSocketServerHandle};
use navsim::{Env, TraceStep};
use schemars::JsonSchema;
use serde::Serialize;

use crate::channels::Channels;
use crate::scene::timestamp;
use crate::topics;

/// The address `launcher --live` serves on unless given another: loopback only.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// An actor's figures after an episode, on [`topics::PROGRESS`].
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct Progress {
    /// The actor's id (0-based, its `--id`).
    pub actor_id: u32,
    /// Episodes this actor finished.
    pub episodes: u64,
    /// Env steps this actor took.
    pub env_steps: u64,
    /// Who drove the episode: `mpc` or `policy`.
    pub source: String,
    /// How it ended, a `shm_types::EpisodeEnd` name: `collision`, `stuck`, `truncated` or
    /// `interrupted`.
    pub end: String,
    /// Goals reached in the episode.
    pub goals: u32,
    /// The episode's return: the sum of its rewards (+100 per goal, -100 for a collision or
    /// being stuck by default; JSON key `return`, a Rust keyword).
    #[serde(rename = "return")]
    pub episode_return: f32,
    /// The MPC rate eps the episode's coin was drawn with.
    pub mpc_rate: f32,
    /// The policy version acting at the episode's end.
    pub policy_version: u64,
}

/// Why a live scene could not start.
#[derive(Debug, thiserror::Error)]
#[error("cannot serve Foxglove on {addr}: {reason}")]
pub struct LiveError {
    addr: String,
    reason: String,
}

/// Serves one actor's steps as they happen.
pub struct LiveScene {
    // Field order is drop order: channels, then the server, then the context.
    channels: Channels,
    progress: Channel<Progress>,
    server: Option<WebSocketServerHandle>,
    context: Arc<Context>,
}

impl LiveScene {
    /// Starts the server on `addr` (`HOST:PORT`; port 0 picks a free one).
    pub fn serve(addr: &str, name: &str) -> Result<Self, LiveError> {
        let err = |reason: String| LiveError {
            addr: addr.to_string(),
            reason,
        };
        let parsed: SocketAddr = addr
            .parse()
            .map_err(|e| err(format!("{e}: give HOST:PORT, e.g. {DEFAULT_ADDR}")))?;
        let context = Context::new();
        let channels = Channels::new(&context);
        let progress = context.channel_builder(topics::PROGRESS).build();
        let server = context
            .websocket_server()
            .name(name)
            .bind(parsed.ip().to_string(), parsed.port())
            .start_blocking()
            .map_err(|e| err(format!("{e}: is the port taken? give another address")))?;
        Ok(Self {
            channels,
            progress,
            server: Some(server),
            context,
        })
    }

    /// The port it listens on (the one picked, for port 0).
    pub fn port(&self) -> u16 {
        self.server.as_ref().map_or(0, WebSocketServerHandle::port)
    }

    /// Whether a client subscribes to any step channel: skip [`LiveScene::step`] otherwise.
    pub fn watched(&self) -> bool {
        self.channels.watched()
    }

    /// One step of the actor's env: `env` after it.
    pub fn step(&mut self, step: &TraceStep, env: &Env) {
        self.channels.step(&self.context, step, env, &[], now_ns());
    }

    /// A line on [`topics::OUTCOMES`] (a goal reached, how an episode ended).
    pub fn note(&mut self, message: String, warning: bool) {
        if !self.channels.outcomes.has_sinks() {
            return;
        }
        let t = now_ns();
        let level = if warning {
            log::Level::Warning
        } else {
            log::Level::Info
        };
        let line = Log {
            timestamp: timestamp(t),
            level: level as i32,
            message,
            name: "actor".to_string(),
            ..Log::default()
        };
        self.channels.outcomes.log_with_time(&line, t);
    }

    /// The actor's figures after an episode.
    pub fn progress(&mut self, figures: &Progress) {
        if self.progress.has_sinks() {
            self.progress.log_with_time(figures, now_ns());
        }
    }
}

impl Drop for LiveScene {
    fn drop(&mut self) {
        if let Some(server) = self.server.take() {
            server.stop().wait_blocking();
        }
    }
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}
