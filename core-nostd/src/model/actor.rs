//! The SAC actor at deployment: the deterministic action `mid + half·tanh(μ(z))` of a model image's actor
//! section (the PACOH-RL paper, Bhardwaj et al., 2024, §IV "Model-based control": the policy trained on the learned model runs on the car instead
//! of the planner).
//!
//! `z` is the observation standardised by the state part of the image's input normalisation
//! (`z = (obs − input_mean) / input_std`, the first `S` inputs of the dynamics model), `μ` the actor network
//! (the mean head of SAC's Gaussian policy; the log-std head is not needed at deployment and is not exported),
//! and `mid = (high + low)/2`, `half = (high − low)/2` the action bounds of the section. `tanh` is
//! [`crate::model::math::tanh`] (plain `f32` arithmetic), so the host's and the Cortex-M's actions agree bit for bit.

use serde::{Deserialize, Serialize};

use crate::model::arch::Activation;
use crate::model::mlp::{LayoutError, MlpParams, MlpScratch};
use crate::model::norm::NormStats;
use crate::model::weights::F32Slice;

/// The actor's architecture (what a version-2 image header declares): `state_dim → width (×depth hidden layers) → action_dim`, the
/// activation after every hidden layer, the squashing `tanh` after the output layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ActorArch {
    /// Inputs: the observation (the dynamics model's state).
    pub state_dim: u16,
    /// Outputs: the action (the dynamics model's remaining inputs).
    pub action_dim: u16,
    /// Width of every hidden layer.
    pub width: u16,
    /// Number of hidden layers (at least 1).
    pub depth: u8,
    /// Activation after each hidden layer.
    pub activation: Activation,
}

impl ActorArch {
    /// Number of network parameters (bounds not included).
    pub fn params(&self) -> usize {
        crate::model::mlp::mlp_params(
            self.state_dim.into(),
            self.width.into(),
            self.depth.into(),
            self.action_dim.into(),
        )
    }

    /// The same actor with another hidden width.
    pub const fn with_width(self, width: u16) -> Self {
        Self { width, ..self }
    }
}

impl core::fmt::Display for ActorArch {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "{} → {}×{} {} → {} (tanh)",
            self.state_dim,
            self.depth,
            self.width,
            self.activation.name(),
            self.action_dim
        )
    }
}

/// A deterministic actor `S → H (×D) → A`, weights read in place (from an image: `Actor::from_image`).
#[derive(Clone, Copy, Debug)]
pub struct Actor<'a, const S: usize, const H: usize, const D: usize, const A: usize> {
    net: MlpParams<'a, S, H, D, A>,
    activation: Activation,
    in_mean: [f32; S],
    in_std: [f32; S],
    mid: [f32; A],
    half: [f32; A],
}

impl<'a, const S: usize, const H: usize, const D: usize, const A: usize> Actor<'a, S, H, D, A> {
    /// The actor architecture this type is compiled for, with the given activation.
    pub const fn arch(activation: Activation) -> ActorArch {
        ActorArch {
            state_dim: S as u16,
            action_dim: A as u16,
            width: H as u16,
            depth: D as u8,
            activation,
        }
    }

    /// An actor over `weights` (the network's parameters, layout of [`crate::model::mlp`]) that reads its
    /// observation standardised by the first `S` input statistics of `norm` and squashes into
    /// `[low, high]` (`A` bounds each). [`LayoutError`] if a length is not the compiled one.
    pub fn new(
        weights: F32Slice<'a>,
        activation: Activation,
        norm: &NormStats,
        low: F32Slice<'a>,
        high: F32Slice<'a>,
    ) -> Result<Self, LayoutError> {
        let net = MlpParams::new(weights)?;
        let first = |v: &[f32]| v.get(..S).and_then(|v| <[f32; S]>::try_from(v).ok());
        let (Some(in_mean), Some(in_std)) = (first(&norm.input_mean), first(&norm.input_std))
        else {
            return Err(LayoutError::Stats {
                expected: S,
                found: norm.input_mean.len().min(norm.input_std.len()),
            });
        };
        if low.len() != A || high.len() != A {
            return Err(LayoutError::Bounds {
                expected: A,
                found: low.len().min(high.len()),
            });
        }
        let mut mid = [0.0f32; A];
        let mut half = [0.0f32; A];
        for ((m, h), (l, u)) in mid
            .iter_mut()
            .zip(half.iter_mut())
            .zip(low.iter().zip(high.iter()))
        {
            (*m, *h) = bounds_to_mid_half(l, u);
        }
        Ok(Self {
            net,
            activation,
            in_mean,
            in_std,
            mid,
            half,
        })
    }

    /// The deterministic action for observation `obs` (data units) into `action`.
    pub fn act(&self, obs: &[f32; S], scratch: &mut ActorScratch<S, H, A>, action: &mut [f32; A]) {
        for (((z, &x), &m), &s) in scratch
            .z
            .iter_mut()
            .zip(obs)
            .zip(&self.in_mean)
            .zip(&self.in_std)
        {
            *z = (x - m) / s;
        }
        self.net.forward(
            self.activation,
            &scratch.z,
            &mut scratch.mlp,
            &mut scratch.u,
        );
        for (((a, &u), &m), &h) in action
            .iter_mut()
            .zip(&scratch.u)
            .zip(&self.mid)
            .zip(&self.half)
        {
            *a = squash(u, m, h);
        }
    }
}

/// `(mid, half)` of the bounds `[low, high]` (shared with the host, which computes the same action).
pub fn bounds_to_mid_half(low: f32, high: f32) -> (f32, f32) {
    (0.5 * (high + low), 0.5 * (high - low))
}

/// The squashed action `mid + half·tanh(u)` (shared with the host).
#[inline]
pub fn squash(u: f32, mid: f32, half: f32) -> f32 {
    mid + half * crate::model::math::tanh(u)
}

/// Caller-provided working memory of [`Actor::act`].
#[derive(Clone, Debug)]
pub struct ActorScratch<const S: usize, const H: usize, const A: usize> {
    z: [f32; S],
    u: [f32; A],
    mlp: MlpScratch<H>,
}

impl<const S: usize, const H: usize, const A: usize> Default for ActorScratch<S, H, A> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const S: usize, const H: usize, const A: usize> ActorScratch<S, H, A> {
    /// Zeroed buffers.
    pub const fn new() -> Self {
        Self {
            z: [0.0; S],
            u: [0.0; A],
            mlp: MlpScratch::new(),
        }
    }
}
