//! The actor host's batches on their way to the learner host: the one being filled, and the
//! sealed ones kept until the learner host acknowledges them, so a dropped link loses none.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::wire::{Ack, BatchWriter};

/// No acknowledgement for this long: send every unacknowledged batch again.
pub const RESEND_AFTER: Duration = Duration::from_millis(500);
/// A batch is sealed at this many transitions or after the actor host's batch window (1 ms),
/// whichever is first.
pub(crate) const BATCH_TRANSITIONS: usize = 512;

/// Batches on their way: the one being filled, and the sealed ones not yet acknowledged.
pub(crate) struct Outbox {
    pub(crate) epoch: u64,
    pub(crate) next_seq: u64,
    pub(crate) pending: BatchWriter,
    pub(crate) opened: Instant,
    /// (seq, encoded, transitions, sent yet)
    pub(crate) unacked: VecDeque<(u64, Vec<u8>, usize, bool)>,
    pub(crate) last_progress: Instant,
}

impl Outbox {
    pub(crate) fn new(epoch: u64) -> Self {
        Self {
            epoch,
            next_seq: 0,
            pending: BatchWriter::new(epoch, 0, BATCH_TRANSITIONS),
            opened: Instant::now(),
            unacked: VecDeque::new(),
            last_progress: Instant::now(),
        }
    }

    pub(crate) fn seal(&mut self) {
        let next = BatchWriter::new(self.epoch, self.next_seq + 1, BATCH_TRANSITIONS);
        let batch = std::mem::replace(&mut self.pending, next);
        if self.unacked.is_empty() {
            self.last_progress = Instant::now();
        }
        let transitions = batch.transitions();
        self.unacked
            .push_back((self.next_seq, batch.seal(), transitions, false));
        self.next_seq += 1;
        self.opened = Instant::now();
    }

    /// Sealed batches not sent yet, marked sent.
    pub(crate) fn unsent(&mut self) -> Vec<(Vec<u8>, usize)> {
        self.unacked
            .iter_mut()
            .filter(|b| !b.3)
            .map(|b| {
                b.3 = true;
                (b.1.clone(), b.2)
            })
            .collect()
    }

    pub(crate) fn acknowledge(&mut self, ack: Ack) {
        if ack.epoch != self.epoch {
            return;
        }
        let before = self.unacked.len();
        while self.unacked.front().is_some_and(|b| b.0 < ack.next_seq) {
            self.unacked.pop_front();
        }
        if self.unacked.len() < before {
            self.last_progress = Instant::now();
        }
    }

    pub(crate) fn due_for_resend(&self) -> bool {
        !self.unacked.is_empty() && self.last_progress.elapsed() > RESEND_AFTER
    }

    /// Every unacknowledged batch, oldest first; the silence timer starts over.
    pub(crate) fn resend(&mut self) -> Vec<Vec<u8>> {
        self.last_progress = Instant::now();
        self.unacked.iter().map(|b| b.1.clone()).collect()
    }

    pub(crate) fn unacked_transitions(&self) -> usize {
        self.unacked.iter().map(|b| b.2).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn filled(outbox: &mut Outbox, n: usize) {
        for _ in 0..n {
            outbox.pending.push_episode(Default::default());
            outbox.seal();
        }
    }

    #[test]
    fn batches_stay_until_acknowledged_and_are_sent_once_unless_resent() {
        let mut o = Outbox::new(7);
        filled(&mut o, 3);
        assert_eq!(o.unsent().len(), 3);
        assert!(o.unsent().is_empty(), "each batch goes out once by itself");
        o.acknowledge(Ack {
            epoch: 7,
            next_seq: 2,
        });
        assert_eq!(o.unacked.iter().map(|b| b.0).collect::<Vec<_>>(), vec![2]);
        // Another epoch's acknowledgement (an old gateway's) changes nothing.
        o.acknowledge(Ack {
            epoch: 8,
            next_seq: 3,
        });
        assert_eq!(o.unacked.len(), 1);
        assert_eq!(o.resend().len(), 1);
        o.acknowledge(Ack {
            epoch: 7,
            next_seq: 3,
        });
        assert!(o.unacked.is_empty() && !o.due_for_resend());
    }

    #[test]
    fn sealed_batches_are_numbered_in_order() {
        let mut o = Outbox::new(1);
        filled(&mut o, 4);
        let seqs: Vec<u64> = o.unacked.iter().map(|b| b.0).collect();
        assert_eq!(seqs, vec![0, 1, 2, 3]);
        let decoded: Vec<u64> = o
            .unsent()
            .iter()
            .map(|(bytes, _)| crate::wire::Batch::decode(bytes).unwrap().seq)
            .collect();
        assert_eq!(decoded, seqs);
    }
}
