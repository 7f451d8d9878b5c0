//! A behaviour-cloning term for the actor on the MPC's rows of a batch, kept only where the
//! critic prefers the MPC's action (Nair et al., "Overcoming Exploration in Reinforcement
//! Learning with Demonstrations", ICRA 2018: the Q-filter).
//!
//! The term is `weight * sum_i m_i f_i |a_pi,i - a_i|^2 / B` over the batch of `B` rows, with
//! `m_i` 1 on the MPC's rows, `a_i` the MPC's (executed) action, `a_pi,i` the policy's action
//! (SAC: the reparameterised sample the actor's loss is taken at, or with `bc_action = "mean"`
//! its mean action `tanh(mean)`; TD3: the deterministic action), and
//! `f_i = [Q(s_i, a_i) > Q(s_i, a_pi,i)]` (or 1 without the filter). Dividing by `B`, not
//! by the number of MPC rows, keeps `weight` the same trade against the Q term whatever the
//! batch's MPC share. Why the filter: the MPC's action is a good teacher while the policy is
//! worse, and a constraint on the policy once it is better; the critic decides which, per row.
//! `f` carries no gradient.

use tch::{Kind, Tensor};

use crate::config::{BcAction, DemonstrationConfig};

/// The term's settings; `None` from [`Self::from_config`] when it is off.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BehaviourCloning {
    /// `[demonstrations] bc_weight`: the term's weight against the actor's Q term; always > 0 here
    /// (0 turns the term off).
    pub weight: f64,
    /// `[demonstrations] q_filter`: keep a row only where the critic rates the MPC's action above
    /// the policy's (`f_i` above); false clones every MPC row.
    pub q_filter: bool,
    /// `[demonstrations] bc_action`: which of SAC's actions is the policy's `a_pi`.
    pub action: BcAction,
}

/// The rows the term applies to in one batch.
#[derive(Debug)]
pub struct ClonedRows {
    /// Indices of the batch's MPC rows, `[k]` (int64).
    pub index: Tensor,
    /// `f_i` on those rows, `[k, 1]`: 1.0 where the term is kept.
    pub kept: Tensor,
    /// The batch's row count `B`.
    pub batch_rows: i64,
}

/// The term in one update, as scalar tensors (read back only when the update's statistics are
/// asked for).
#[derive(Debug)]
pub struct ClonedTerm {
    /// The term's value, [`BehaviourCloning::loss`].
    pub loss: Tensor,
    /// Of the batch's MPC rows, the share the term was kept on ([`ClonedRows::kept_share`]).
    pub kept_share: Tensor,
}

impl ClonedRows {
    /// The share of the MPC rows the term is kept on: the Q-filter's pass rate (1 without it).
    pub fn kept_share(&self) -> Tensor {
        self.kept.mean(Kind::Float)
    }
}

impl BehaviourCloning {
    /// The term as `[demonstrations]` configures it; `None` when `bc_weight` is 0.
    pub fn from_config(d: &DemonstrationConfig) -> Option<Self> {
        (d.bc_weight > 0.0).then_some(Self {
            weight: d.bc_weight,
            q_filter: d.q_filter,
            action: d.bc_action,
        })
    }

    /// The MPC rows of a batch (`mpc` `[B, 1]`) and their filter. `q_expert(index)` and
    /// `q_policy(index)` give the critic's values (`[k, 1]`) of the MPC's and of the policy's
    /// actions on those rows (`index`, `[k]`); neither is called without the filter. `None`
    /// when the batch has no MPC row.
    pub fn rows(
        &self,
        mpc: &Tensor,
        q_expert: impl FnOnce(&Tensor) -> Tensor,
        q_policy: impl FnOnce(&Tensor) -> Tensor,
    ) -> Option<ClonedRows> {
        let index = mpc.view([-1]).nonzero().view([-1]);
        let k = index.size()[0];
        if k == 0 {
            return None;
        }
        let kept = if self.q_filter {
            let q_pi = q_policy(&index).detach();
            q_expert(&index)
                .detach()
                .gt_tensor(&q_pi)
                .to_kind(Kind::Float)
        } else {
            Tensor::ones([k, 1], (Kind::Float, mpc.device()))
        };
        Some(ClonedRows {
            index,
            kept,
            batch_rows: mpc.size()[0],
        })
    }

    /// The term's value for the policy's actions `a_pi` and the batch's actions `a` (both
    /// `[B, ACT_DIM]`); differentiable in `a_pi`.
    pub fn loss(&self, rows: &ClonedRows, a_pi: &Tensor, a: &Tensor) -> Tensor {
        let diff = a_pi.index_select(0, &rows.index) - a.index_select(0, &rows.index);
        (diff.square() * &rows.kept).sum(Kind::Float) * (self.weight / rows.batch_rows as f64)
    }

    /// Adds the term's gradient with respect to `a_pi`, `2 weight f_i (a_pi - a) / B` on the
    /// kept rows, into `d_action` `[B, ACT_DIM]`; returns the term's value (as [`Self::loss`],
    /// from the same differences).
    pub fn add_gradient(
        &self,
        rows: &ClonedRows,
        a_pi: &Tensor,
        a: &Tensor,
        d_action: &Tensor,
    ) -> Tensor {
        let kept_diff =
            (a_pi.index_select(0, &rows.index) - a.index_select(0, &rows.index)) * &rows.kept;
        let per_row = self.weight / rows.batch_rows as f64;
        let d = &kept_diff * (2.0 * per_row);
        let _ = d_action.shallow_clone().index_add_(0, &rows.index, &d);
        // kept is 0 or 1, so (kept * diff)^2 = kept * diff^2.
        kept_diff.square().sum(Kind::Float) * per_row
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    /// The gradient written by `add_gradient` equals autograd's of `loss`, and the filter keeps
    /// exactly the rows where the expert's value is the larger.
    #[test]
    fn gradient_equals_autograd_and_the_filter_keeps_the_preferred_rows() {
        let opts = (Kind::Float, Device::Cpu);
        let b = 6;
        let mpc = Tensor::from_slice(&[1.0f32, 0.0, 1.0, 1.0, 0.0, 1.0]).view([b, 1]);
        let q_policy = Tensor::from_slice(&[0.0f32, 9.0, 2.0, -1.0, 9.0, 5.0]).view([b, 1]);
        // Expert values of the MPC rows 0, 2, 3, 5: above, below, above, equal (not kept).
        let q_expert_all = Tensor::from_slice(&[1.0f32, 0.0, 1.0, 0.0, 0.0, 5.0]).view([b, 1]);
        let a = Tensor::rand([b, 2], opts) * 2.0 - 1.0;
        let a_pi = (Tensor::rand([b, 2], opts) * 2.0 - 1.0).set_requires_grad(true);
        let bc = BehaviourCloning {
            weight: 0.7,
            q_filter: true,
            action: BcAction::Sample,
        };
        let q_policy = |i: &Tensor| q_policy.index_select(0, i);
        let rows = bc
            .rows(&mpc, |i| q_expert_all.index_select(0, i), q_policy)
            .unwrap();
        assert_eq!(Vec::<i64>::try_from(&rows.index).unwrap(), vec![0, 2, 3, 5]);
        let kept: Vec<f32> = Vec::try_from(rows.kept.view([-1])).unwrap();
        assert_eq!(kept, vec![1.0, 0.0, 1.0, 0.0]);
        let loss = bc.loss(&rows, &a_pi, &a);
        let want = Tensor::run_backward(&[&loss], &[&a_pi], false, false).remove(0);
        let got = Tensor::zeros([b, 2], opts);
        let value = bc.add_gradient(&rows, &a_pi.detach(), &a, &got);
        assert!((&value - &loss).abs().double_value(&[]) < 1e-6);
        assert!(
            (&got - &want).abs().max().double_value(&[]) < 1e-6,
            "{got:?} vs {want:?}"
        );
        // Only rows 0 and 3 carry a gradient; by hand, 2 * 0.7 * (a_pi - a) / 6 there.
        let by_hand = (a_pi.detach() - &a) * (2.0 * 0.7 / 6.0);
        for r in 0..b {
            let g = got.get(r);
            if r == 0 || r == 3 {
                assert!((g - by_hand.get(r)).abs().max().double_value(&[]) < 1e-6);
            } else {
                assert_eq!(g.abs().max().double_value(&[]), 0.0, "row {r}");
            }
        }
        // Without the filter every MPC row is cloned and the critic is not asked.
        let unfiltered = BehaviourCloning {
            q_filter: false,
            ..bc
        };
        let rows = unfiltered
            .rows(
                &mpc,
                |_| panic!("no critic without the filter"),
                |_| panic!("no critic without the filter"),
            )
            .unwrap();
        assert_eq!(rows.kept.mean(Kind::Float).double_value(&[]), 1.0);
        // A batch without MPC rows has nothing to clone.
        assert!(
            bc.rows(&mpc.zeros_like(), |_| unreachable!(), q_policy)
                .is_none()
        );
    }
}
