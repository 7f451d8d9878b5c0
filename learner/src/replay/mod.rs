//! The learner's replay: the paper's one buffer of every accepted transition, and, when a run
//! asks for it, a second buffer that holds the MPC's transitions again and keeps them.
//!
//! Why a second buffer: in the paper's recipe the MPC's transitions are a shrinking share of
//! one uniform buffer (the MPC rate decays, the policy's own failures fill the ring), although
//! they carry most of the goal rewards a sparse-reward run ever sees. RLPD (Ball et al., ICML
//! 2023) draws half of each batch from the demonstrations instead; here the demonstrations keep
//! arriving, so they get a ring of their own that the policy's transitions never evict, and a
//! fixed number of every batch's rows (`demonstrations.batch_fraction` of it) comes from there.
//! With a fraction of 0 nothing changes: no second ring, the same draws from the same stream.

mod ring;

pub use ring::{Batch, ReplayBuffer, ReplayError};

use rand::Rng;
use shm_types::{ActionSource, Transition};

use crate::config::LearnerConfig;

/// Every accepted transition (`main`) and, when batches mix, the MPC's again (`expert`).
#[derive(Debug, Clone, PartialEq)]
pub struct Replay {
    /// The paper's buffer: every accepted transition, the oldest evicted when full.
    pub main: ReplayBuffer,
    /// The MPC's transitions only, kept apart (`None` when `batch_fraction` is 0).
    pub expert: Option<ReplayBuffer>,
    batch_fraction: f64,
}

impl Replay {
    /// The buffers `cfg` asks for, preallocated.
    pub fn for_config(cfg: &LearnerConfig) -> Self {
        let d = &cfg.demonstrations;
        let expert = (d.batch_fraction > 0.0).then(|| ReplayBuffer::new(d.capacity));
        Self::new(
            ReplayBuffer::new(cfg.replay_capacity),
            expert,
            d.batch_fraction,
        )
    }

    /// From existing buffers (a checkpoint's). `expert` must be given when `batch_fraction > 0`.
    pub fn new(main: ReplayBuffer, expert: Option<ReplayBuffer>, batch_fraction: f64) -> Self {
        assert_eq!(
            expert.is_some(),
            batch_fraction > 0.0,
            "an expert buffer exactly when batches draw from one"
        );
        Self {
            main,
            expert,
            batch_fraction,
        }
    }

    /// Transitions in the main buffer.
    pub fn len(&self) -> usize {
        self.main.len()
    }

    /// True until the first transition is stored; no batch can be drawn before.
    pub fn is_empty(&self) -> bool {
        self.main.is_empty()
    }

    /// MPC transitions in the main buffer.
    pub fn mpc_len(&self) -> usize {
        self.main.mpc_len()
    }

    /// Transitions the expert buffer holds (0 when batches draw from the main buffer only).
    pub fn expert_len(&self) -> usize {
        self.expert.as_ref().map_or(0, ReplayBuffer::len)
    }

    /// The main buffer's transition `i` (0 = oldest held).
    pub fn get(&self, i: usize) -> Option<Transition> {
        self.main.get(i)
    }

    /// Stores an accepted transition: in the main buffer, and in the expert buffer too when
    /// there is one and the MPC chose its action.
    pub fn push(&mut self, t: &Transition) {
        self.main.push(t);
        if let Some(expert) = self.expert.as_mut()
            && t.source == ActionSource::Mpc as u8
        {
            expert.push(t);
        }
    }

    /// Rows of a batch of `size` drawn from the expert buffer: `batch_fraction * size`
    /// rounded, or 0 while that buffer is empty (early on, or in a run without MPC episodes).
    pub fn expert_rows(&self, size: usize) -> usize {
        match &self.expert {
            Some(e) if !e.is_empty() => (self.batch_fraction * size as f64).round() as usize,
            _ => 0,
        }
    }

    /// Fills `batch` with `size` transitions: [`Self::expert_rows`] of them uniformly from the
    /// expert buffer first, the rest uniformly from the main buffer, all with replacement.
    /// Panics on an empty main buffer (callers check `len()` first).
    pub fn sample_into<R: Rng>(&self, rng: &mut R, size: usize, batch: &mut Batch) {
        let from_expert = self.expert_rows(size);
        batch.clear(size);
        if let Some(expert) = self.expert.as_ref().filter(|_| from_expert > 0) {
            expert.append_sample(rng, from_expert, batch);
        }
        self.main.append_sample(rng, size - from_expert, batch);
    }

    /// `size` MPC transitions of the main buffer, uniformly (the GPS baseline's regression
    /// data); `None` when it holds none.
    pub fn sample_mpc_into<R: Rng>(
        &self,
        rng: &mut R,
        size: usize,
        batch: &mut Batch,
    ) -> Option<()> {
        self.main.sample_mpc_into(rng, size, batch)
    }
}

#[cfg(test)]
mod tests {
    use super::ring::tests::numbered;
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn replay(main: usize, expert: usize, fraction: f64) -> Replay {
        Replay::new(
            ReplayBuffer::new(main),
            (fraction > 0.0).then(|| ReplayBuffer::new(expert)),
            fraction,
        )
    }

    /// Transition `k` is the MPC's when `k % 10 == 0` (10 % of the stream).
    fn fill(r: &mut Replay, n: u32) {
        for k in 0..n {
            let source = if k.is_multiple_of(10) {
                ActionSource::Mpc
            } else {
                ActionSource::Policy
            };
            r.push(&numbered(k, source));
        }
    }

    /// The expert ring keeps the MPC's transitions that the main ring has long evicted.
    #[test]
    fn the_expert_ring_keeps_what_the_main_ring_evicts() {
        let mut r = replay(50, 1000, 0.5);
        fill(&mut r, 1000);
        assert_eq!(r.len(), 50);
        assert_eq!(r.mpc_len(), 5);
        let expert = r.expert.as_ref().unwrap();
        assert_eq!(expert.len(), 100);
        assert_eq!(expert.mpc_len(), 100);
        assert_eq!(expert.get(0).unwrap(), numbered(0, ActionSource::Mpc));
    }

    /// The batch composition as a statistical test: a fraction f of B rows come from the
    /// expert ring, uniformly over it; the rest uniformly over the main ring (whose own MPC
    /// share is 10 %). Over many batches the MPC share of the rows is then
    /// f + (1 - f) * 0.1, and every slot of each ring is drawn about equally often
    /// (a chi-square test against the uniform counts).
    #[test]
    fn a_fraction_of_each_batch_comes_from_the_expert_ring_uniformly() {
        let mut r = replay(200, 1000, 0.25);
        fill(&mut r, 400); // main holds 200..400 (20 MPC), expert 0, 10, ..., 390 (40)
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut batch = Batch::default();
        let (batches, size) = (2000, 64);
        assert_eq!(r.expert_rows(size), 16);
        let mut expert_counts = vec![0u32; 40];
        let mut main_counts = vec![0u32; 200];
        let mut mpc_rows = 0u32;
        for _ in 0..batches {
            r.sample_into(&mut rng, size, &mut batch);
            assert_eq!(batch.reward.len(), size);
            for row in 0..size {
                let k = batch.reward[row] as usize;
                // Rows stay whole: every column from the same transition.
                assert_eq!(batch.observation[row * shm_types::OBS_DIM], k as f32);
                assert_eq!(batch.mpc[row], f32::from(k.is_multiple_of(10)));
                mpc_rows += batch.mpc[row] as u32;
                if row < 16 {
                    assert!(k.is_multiple_of(10), "an expert row that is not the MPC's");
                    expert_counts[k / 10] += 1;
                } else {
                    assert!((200..400).contains(&k), "a main row outside the main ring");
                    main_counts[k - 200] += 1;
                }
            }
        }
        // MPC share: expected 0.25 + 0.75 * 0.1 = 0.325 of 128,000 rows (sd ~ 0.0015).
        let share = f64::from(mpc_rows) / f64::from(batches as u32 * size as u32);
        assert!((share - 0.325).abs() < 0.006, "MPC share {share}");
        // Chi-square with 39 and 199 degrees of freedom: the 99.9th percentiles are ~72 and
        // ~268; a non-uniform draw (e.g. the newest half only) gives thousands.
        let chi2 = |counts: &[u32]| {
            let n: u32 = counts.iter().sum();
            let e = f64::from(n) / counts.len() as f64;
            counts
                .iter()
                .map(|&c| (f64::from(c) - e).powi(2) / e)
                .sum::<f64>()
        };
        assert!(chi2(&expert_counts) < 72.0, "{}", chi2(&expert_counts));
        assert!(chi2(&main_counts) < 268.0, "{}", chi2(&main_counts));
    }

    /// With fraction 0 the batches are those of the main ring alone, draw for draw; with an
    /// empty expert ring every row comes from the main ring.
    #[test]
    fn fraction_zero_is_the_paper_and_an_empty_expert_ring_gives_nothing() {
        let mut paper = replay(100, 0, 0.0);
        fill(&mut paper, 150);
        let (mut a, mut b) = (Batch::default(), Batch::default());
        let (mut r1, mut r2) = (ChaCha8Rng::seed_from_u64(3), ChaCha8Rng::seed_from_u64(3));
        paper.sample_into(&mut r1, 32, &mut a);
        paper.main.sample_into(&mut r2, 32, &mut b);
        assert_eq!(a, b);

        let mut no_mpc = replay(100, 100, 0.5);
        for k in 1..60 {
            no_mpc.push(&numbered(k * 10 + 1, ActionSource::Policy));
        }
        assert_eq!(no_mpc.expert_rows(32), 0);
        no_mpc.sample_into(&mut r1, 32, &mut a);
        assert!(a.mpc.iter().all(|&m| m == 0.0));
    }
}
