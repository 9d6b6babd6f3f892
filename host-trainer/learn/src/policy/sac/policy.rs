//! The trained actor: the squashed-Gaussian policy, its deterministic action and the network the car runs.

use anyhow::{Result, bail};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::numerics::net::{self, MlpShape, Tape};

use super::{config::*, losses::*};

/// Lower clamp of the actor's log-std (SB3's `LOG_STD_MIN`).
pub const LOG_STD_MIN: f32 = -20.0;
/// Upper clamp of the actor's log-std (SB3's `LOG_STD_MAX`).
pub const LOG_STD_MAX: f32 = 2.0;
/// Added inside the logarithm of the tanh correction, `ln(1 − tanh(u)² + ε)` (SB3's `epsilon`).
pub const SQUASH_EPS: f32 = 1e-6;
/// `ln(2π)/2`.
pub(super) const HALF_LN_TAU: f32 = 0.918_938_5;

/// A trained SAC policy: the actor and what it needs to map an observation to an action (a file format:
/// serde).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Policy {
    /// The actor: `state_dim → hidden → 2·m` (means, then log-stds).
    pub shape: MlpShape,
    /// The actor's parameters (training layout of [`crate::numerics::net`]).
    pub params: Vec<f32>,
    /// Observation standardisation: mean.
    pub obs_mean: Vec<f32>,
    /// Observation standardisation: std.
    pub obs_std: Vec<f32>,
    /// Lower bounds of the true actions.
    pub low: Vec<f32>,
    /// Upper bounds of the true actions.
    pub high: Vec<f32>,
    /// Number of true action dimensions `d_a`.
    pub action_dim: usize,
    /// Observation dimension `d_s`.
    pub state_dim: usize,
    /// The exploration mode it was trained with (optimistic: `m = d_a + d_s`).
    pub mode: SacMode,
}

impl Policy {
    /// Checks that the parts agree (for a policy read from a file).
    pub fn check(&self) -> Result<()> {
        let (ds, da) = (self.state_dim, self.action_dim);
        let m = self.mode.policy_dim(da, ds);
        if self.shape.input_dim != ds || self.shape.output_dim != 2 * m {
            bail!(
                "policy actor is {} → {}, expected {ds} → {} for {da} actions",
                self.shape.input_dim,
                self.shape.output_dim,
                2 * m
            );
        }
        if self.shape.hidden.is_empty() {
            bail!("policy actor has no hidden layer");
        }
        if self.params.len() != self.shape.n_params() {
            bail!(
                "policy has {} parameters, its shape needs {}",
                self.params.len(),
                self.shape.n_params()
            );
        }
        if let Some(i) = self.params.iter().position(|v| !v.is_finite()) {
            bail!("policy parameter {i} is not finite");
        }
        if self.obs_mean.len() != ds || self.obs_std.len() != ds {
            bail!("policy normalisation does not have {ds} components");
        }
        check_norm(&self.obs_mean, &self.obs_std)?;
        if self.low.len() != da || self.high.len() != da {
            bail!("policy action bounds do not have {da} components");
        }
        check_bounds(&self.low, &self.high)
    }

    /// The same policy reading observations standardised with `(mean, std)` instead of its own: the first
    /// layer absorbs the change (up to rounding), so the actions stay the same. What the car needs when the
    /// image's normalisation (the model's) is not the one the policy was trained with.
    pub fn renormalized(&self, mean: &[f32], std: &[f32]) -> Result<Policy> {
        if mean.len() != self.state_dim || std.len() != self.state_dim {
            bail!(
                "observation normalisation needs {} components, got {} and {}",
                self.state_dim,
                mean.len(),
                std.len()
            );
        }
        check_norm(mean, std)?;
        let mut p = self.clone();
        renormalize_first_layer(
            &self.shape,
            &mut p.params,
            (&self.obs_mean, &self.obs_std),
            (mean, std),
        );
        p.obs_mean = mean.to_vec();
        p.obs_std = std.to_vec();
        Ok(p)
    }

    /// The standardised observation `(obs − mean)/std` the actor reads.
    pub fn normalize(&self, obs: &[f32]) -> Vec<f32> {
        obs.iter()
            .zip(self.obs_mean.iter().zip(&self.obs_std))
            .map(|(&o, (&m, &s))| (o - m) / s)
            .collect()
    }

    /// The affine map of `a ∈ [−1, 1]^{d_a}` to the bounds: `(high+low)/2 + a·(high−low)/2` (the identity
    /// for [−1, 1]).
    pub fn to_bounds(&self, a: &[f32]) -> Vec<f32> {
        a.iter()
            .zip(self.low.iter().zip(&self.high))
            .map(|(&a, (&lo, &hi))| to_bound(a, lo, hi))
            .collect()
    }

    /// The deterministic action for `obs`: `tanh` of the actor's means of the true action dimensions, mapped
    /// to the bounds. Panics if `obs` does not have `state_dim` components (check dimensions on loading).
    pub fn act(&self, obs: &[f32]) -> Vec<f32> {
        assert_eq!(obs.len(), self.state_dim, "Policy::act: observation length");
        let x = DMatrix::from_vec(self.state_dim, 1, self.normalize(obs));
        let mut tape = Tape::default();
        net::forward(&self.shape, &self.params, &x, &mut tape);
        let a: Vec<f32> = tape.output().as_slice()[..self.action_dim]
            .iter()
            .map(|&u| pacoh_core::model::math::tanh(u))
            .collect();
        self.to_bounds(&a)
    }

    /// The network the car runs: the actor with the same hidden layers whose outputs are only the pre-tanh
    /// means of the `d_a` true action dimensions (the last layer's first `d_a` rows), in the training layout,
    /// so that `to_bounds(tanh(forward(normalize(obs))))` is [`Policy::act`].
    pub fn deploy_network(&self) -> (MlpShape, Vec<f32>) {
        let da = self.action_dim;
        let shape = MlpShape {
            output_dim: da,
            ..self.shape.clone()
        };
        let layers = self.shape.layers();
        let mut params = Vec::with_capacity(shape.n_params());
        let mut off = 0;
        for (l, &(fi, fo)) in layers.iter().enumerate() {
            let (w, b) = self.params[off..off + fi * fo + fo].split_at(fi * fo);
            off += fi * fo + fo;
            if l + 1 < layers.len() {
                params.extend_from_slice(w);
                params.extend_from_slice(b);
            } else {
                for col in w.chunks_exact(fo) {
                    params.extend_from_slice(&col[..da]);
                }
                params.extend_from_slice(&b[..da]);
            }
        }
        (shape, params)
    }
}

/// `a ∈ [−1, 1]` mapped to `[lo, hi]` exactly as the car does (`pacoh_core::model::actor`).
pub(super) fn to_bound(a: f32, lo: f32, hi: f32) -> f32 {
    let (mid, half) = pacoh_core::model::actor::bounds_to_mid_half(lo, hi);
    mid + half * a
}
