//! GrBAL, "Learning to Adapt in Dynamic, Real-World Environments through Meta-Reinforcement Learning"
//! (A. Nagabandi, I. Clavera, S. Liu, R. Fearing, P. Abbeel, S. Levine, C. Finn, ICLR 2019): one dynamics
//! network whose initial weights θ are meta-learned with MAML so that a single plain gradient step on the
//! last M transitions, θ' = θ − α∇L(θ; last M), adapts it to the dynamics at hand.
//!
//! The loss is the mean squared error of the normalised state change, averaged over points and output
//! dimensions, `L(θ; D) = 1/(|D|·d) Σ_{(x,y)∈D} ‖f_θ(x) − y‖²`, the original GrBAL's loss: the planner uses
//! only the network's mean (GrBAL has no epistemic σ), the network keeps exactly the shape of the other
//! agents' particles, and the car's adaptation step needs no likelihood head.
//!
//! - [`GrbalModel`]: the meta-learned network with its step size and window, what an agent adapts from;
//! - [`train`]: meta-training (second or first order) and the per-step adaptation.

pub mod train;

use pacoh_core::NormStats;
use serde::{Deserialize, Serialize};

use crate::numerics::net::MlpShape;

/// A meta-learned GrBAL dynamics model: the network's initial weights θ in normalised units (training
/// layout of [`crate::numerics::net`]), the normalisation of its inputs and outputs, and the inner step it
/// was meta-learned for. The network predicts the normalised state change: `next = state + out_mean +
/// out_std ⊙ f_θ'((input − in_mean) / in_std)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GrbalModel {
    /// The network's shape (`state + action → state`).
    pub shape: MlpShape,
    /// Input/output standardisation (the network works in normalised units).
    pub norm: NormStats,
    /// The meta-learned initial weights θ, `shape.n_params()` values.
    pub params: Vec<f32>,
    /// Step size α of the inner (adaptation) step.
    pub inner_lr: f32,
    /// Adaptation window M: the inner step uses the last M transitions (fewer at an episode's start).
    pub window: usize,
}

/// The buffers of the run-time adaptation step, kept from step to step.
#[derive(Clone, Debug, Default)]
pub struct Adaptation {
    curv: crate::numerics::curvature::MseCurvature,
    grad: Vec<f32>,
    /// The window in normalised units, one column per transition.
    x: nalgebra::DMatrix<f32>,
    y: nalgebra::DMatrix<f32>,
}

impl GrbalModel {
    /// One inner step on the transitions `inputs` (`n × (state + action)` row-major, data units) with state
    /// changes `deltas` (`n × state`): `adapted = θ − α∇L(θ; window)` (training layout, `θ`'s length). With
    /// no transition, `θ' = θ`.
    pub fn adapt(
        &self,
        inputs: &[f32],
        deltas: &[f32],
        work: &mut Adaptation,
        adapted: &mut [f32],
    ) {
        let (di, d_o) = (self.shape.input_dim, self.shape.output_dim);
        let n = inputs.len() / di.max(1);
        assert_eq!(
            deltas.len(),
            n * d_o,
            "GrbalModel::adapt: deltas for every input"
        );
        adapted.copy_from_slice(&self.params);
        if n == 0 {
            return;
        }
        let norm = &self.norm;
        let fill = |m: &mut nalgebra::DMatrix<f32>, rows: &[f32], mean: &[f32], std: &[f32]| {
            let d = mean.len();
            if m.shape() != (d, n) {
                *m = nalgebra::DMatrix::zeros(d, n);
            }
            // row-major transitions are the column-major columns
            for ((v, &r), k) in m.as_mut_slice().iter_mut().zip(rows).zip((0..d).cycle()) {
                *v = (r - mean[k]) / std[k];
            }
        };
        fill(&mut work.x, inputs, &norm.input_mean, &norm.input_std);
        fill(&mut work.y, deltas, &norm.output_mean, &norm.output_std);
        work.grad.resize(self.params.len(), 0.0);
        let Adaptation { curv, grad, x, y } = work;
        curv.gradient(&self.shape, &self.params, x, y, grad);
        for (p, &g) in adapted.iter_mut().zip(&work.grad) {
            *p -= self.inner_lr * g;
        }
    }

    /// The network `params` (θ or an adapted θ') as a one-particle posterior: what the planners take. Its
    /// spread is zero and its likelihood std is 1 in normalised units (unused when planning on the mean).
    /// The network's weights are the first `shape.n_params()` values of its only particle, where
    /// [`GrbalModel::adapt`] can write θ' in place.
    pub fn posterior(&self, params: &[f32]) -> crate::bayes::bnn::Posterior {
        let mut particle = params.to_vec();
        particle.resize(params.len() + self.shape.output_dim, 0.0);
        crate::bayes::bnn::Posterior {
            shape: self.shape.clone(),
            norm: self.norm.clone(),
            target: pacoh_core::Target::Delta,
            particles: vec![particle],
        }
    }
}

impl GrbalModel {
    /// Checks a model read from a file: a usable shape and normalisation, one weight per parameter, every
    /// number finite, α > 0 and a window of at least one transition.
    pub fn validate(&self) -> anyhow::Result<()> {
        crate::bayes::bnn::check_shape_and_norm(&self.shape, &self.norm)?;
        if self.params.len() != self.shape.n_params() {
            anyhow::bail!(
                "the GrBAL network has {} weights, its shape needs {}",
                self.params.len(),
                self.shape.n_params()
            );
        }
        if !self.params.iter().all(|v| v.is_finite()) {
            anyhow::bail!("the GrBAL network has a non-finite weight");
        }
        if !(self.inner_lr.is_finite() && self.inner_lr > 0.0) {
            anyhow::bail!("GrBAL's inner step size must be > 0, got {}", self.inner_lr);
        }
        if self.window == 0 {
            anyhow::bail!("GrBAL's adaptation window must hold at least one transition");
        }
        Ok(())
    }
}
