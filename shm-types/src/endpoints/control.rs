//! What the launcher and the actors exchange outside the training data: launcher commands
//! (`control`) and finished episodes (`episodes`).

use std::cell::Cell;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use super::{PortError, clear, create_err, io_err, listener, notifier, notify};
use crate::services::{CONTROL, EPISODES};
use crate::{ControlCommand, ControlMessage, EpisodeSummary, RunNamespace};

/// The launcher's command publisher (tests use it to stop a learner). Numbers its messages, so
/// a receiver handed the same message twice (service history) acts on it once.
pub struct ControlPublisher {
    publisher: Publisher<ipc::Service, ControlMessage, ()>,
    wake: Notifier<ipc::Service>,
    sent: u64,
}

impl ControlPublisher {
    /// Opens the `control` service's publisher and the notifier of its wake event on `node`;
    /// the first message sent is number 1.
    pub fn open(ns: &RunNamespace, node: &Node<ipc::Service>) -> Result<Self, PortError> {
        let name = RunNamespace::service_name(CONTROL);
        let publisher = ns
            .control(node)?
            .publisher_builder()
            .create()
            .map_err(create_err(&name, "control publisher"))?;
        let wake = notifier(ns, node, CONTROL)?;
        Ok(Self {
            publisher,
            wake,
            sent: 0,
        })
    }

    /// Broadcasts `command` to every process of the run and wakes the ones that sleep on it.
    pub fn send(&mut self, command: ControlCommand) -> Result<(), PortError> {
        self.sent += 1;
        self.publisher
            .send_copy(ControlMessage::new(self.sent, command))
            .map_err(io_err(
                || RunNamespace::service_name(CONTROL),
                "sending a command",
            ))?;
        notify(&self.wake, CONTROL);
        Ok(())
    }
}

/// The commands that arrived since the last look.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ControlCommands {
    /// A `Stop` arrived: finish the current work, write what must be written and exit.
    pub stop: bool,
    /// A `Checkpoint` arrived: write one now and go on (the learner acts on it; actors and
    /// experts have nothing to write).
    pub checkpoint: bool,
    /// Codes this binary does not know (a newer launcher), to be logged and ignored.
    pub unknown: Vec<u32>,
}

/// A process's command receiver (learner, actors, experts).
pub struct ControlReceiver {
    subscriber: Subscriber<ipc::Service, ControlMessage, ()>,
    wake: Listener<ipc::Service>,
    /// A cell, so that the receiver can be read while a WaitSet holds its wake event.
    last_sequence: Cell<Option<u64>>,
}

impl ControlReceiver {
    /// Subscribes to the `control` service and opens the listener of its wake event on
    /// `node`. The service keeps its newest message as history, so a process that starts late
    /// can still be handed a command sent before it subscribed.
    pub fn open(ns: &RunNamespace, node: &Node<ipc::Service>) -> Result<Self, PortError> {
        let name = RunNamespace::service_name(CONTROL);
        let subscriber = ns
            .control(node)?
            .subscriber_builder()
            .create()
            .map_err(create_err(&name, "control subscriber"))?;
        let wake = listener(ns, node, CONTROL)?;
        Ok(Self {
            subscriber,
            wake,
            last_sequence: Cell::new(None),
        })
    }

    /// Every command that arrived since the last call; a repeat of the previous message is
    /// skipped.
    pub fn receive(&self) -> Result<ControlCommands, PortError> {
        let mut commands = ControlCommands::default();
        while let Some(message) = self.subscriber.receive().map_err(io_err(
            || RunNamespace::service_name(CONTROL),
            "receiving commands",
        ))? {
            if self.last_sequence.get() == Some(message.sequence) {
                continue;
            }
            self.last_sequence.set(Some(message.sequence));
            match message.control_command() {
                Some(ControlCommand::Stop) => commands.stop = true,
                Some(ControlCommand::Checkpoint) => commands.checkpoint = true,
                None => commands.unknown.push(message.command),
            }
        }
        Ok(commands)
    }

    /// Whether a `Stop` arrived since the last look; a receive error reads as no command (the
    /// process's other stop conditions still hold).
    pub fn stop_requested(&self) -> bool {
        self.receive().is_ok_and(|c| c.stop)
    }

    /// The wake event, to attach to a WaitSet.
    pub fn wake_event(&self) -> &Listener<ipc::Service> {
        &self.wake
    }

    /// Resets the wake event after a wake-up.
    pub fn clear_wake(&self) {
        clear(&self.wake);
    }
}

/// An actor's port for its finished episodes.
pub struct EpisodePublisher {
    publisher: Publisher<ipc::Service, EpisodeSummary, ()>,
}

impl EpisodePublisher {
    /// Opens a publisher on the `episodes` service on `node` (the service has no wake event).
    pub fn open(ns: &RunNamespace, node: &Node<ipc::Service>) -> Result<Self, PortError> {
        let publisher = ns
            .episodes(node)?
            .publisher_builder()
            .create()
            .map_err(create_err(
                &RunNamespace::service_name(EPISODES),
                "episodes publisher",
            ))?;
        Ok(Self { publisher })
    }

    /// Publishes one finished episode to the launcher, without waking it: it reads them on
    /// its supervision tick. Never blocks; a backlog the launcher's buffer cannot hold loses
    /// its oldest summaries.
    pub fn send(&self, episode: EpisodeSummary) -> Result<(), PortError> {
        self.publisher
            .send_copy(episode)
            .map(|_| ())
            .map_err(io_err(
                || RunNamespace::service_name(EPISODES),
                "sending an episode",
            ))
    }
}

/// The launcher's reader of finished episodes.
pub struct EpisodeReceiver {
    subscriber: Subscriber<ipc::Service, EpisodeSummary, ()>,
}

impl EpisodeReceiver {
    /// Subscribes to the `episodes` service on `node`; there is no wake event to sleep on,
    /// the launcher drains it with [`receive`](Self::receive) on its supervision tick.
    pub fn open(ns: &RunNamespace, node: &Node<ipc::Service>) -> Result<Self, PortError> {
        let subscriber = ns
            .episodes(node)?
            .subscriber_builder()
            .create()
            .map_err(create_err(
                &RunNamespace::service_name(EPISODES),
                "episodes subscriber",
            ))?;
        Ok(Self { subscriber })
    }

    /// The next finished episode, if one is waiting.
    pub fn receive(&self) -> Result<Option<EpisodeSummary>, PortError> {
        self.subscriber
            .receive()
            .map(|sample| sample.map(|s| *s))
            .map_err(io_err(
                || RunNamespace::service_name(EPISODES),
                "receiving episodes",
            ))
    }
}
