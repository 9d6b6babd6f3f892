//! One gradient step's losses and their hand-written gradients: TD targets, critics, actor through the
//! critics, temperature; Polyak averaging; the imagined next states of the model rollouts.

use nalgebra::DMatrix;
use pacoh_core::control::rng::SplitMix64;

use crate::numerics::net::{self, MlpShape, Tape};
use crate::numerics::optim::Adam;

use super::{config::*, policy::*};

/// Outputs of a critic network: Q is the first; the others are never read and get zero gradients (so Adam
/// never moves them). Six outputs go through one 8-wide padded block of
/// [`crate::numerics::matmul::mm_nn`]; the count is part of every SAC result (changing it changes the
/// random initialisation), so it stays.
pub(super) const CRITIC_OUTPUTS: usize = 6;

/// Scratch of one critic's pass.
#[derive(Clone, Debug, Default)]
pub(super) struct CriticWork {
    pub(super) tape: Tape,
    pub(super) d_out: DMatrix<f32>,
    pub(super) grad: Vec<f32>,
    pub(super) d_x: DMatrix<f32>,
}

/// Scratch of the actor's pass; `eps` holds the noise `ε` (m × n) on entry.
#[derive(Clone, Debug, Default)]
pub(super) struct ActorWork {
    pub(super) tape: Tape,
    pub(super) eps: Vec<f32>,
    pub(super) act: Vec<f32>,
    pub(super) logp: Vec<f32>,
    pub(super) q_in: DMatrix<f32>,
    pub(super) dq_da: Vec<f32>,
    pub(super) d_out: DMatrix<f32>,
    pub(super) grad: Vec<f32>,
}

/// Scratch of a gradient step, kept between steps so that a step allocates nothing.
#[derive(Clone, Debug, Default)]
pub(super) struct Work {
    pub(super) obs: DMatrix<f32>,
    pub(super) next: DMatrix<f32>,
    pub(super) q_in: DMatrix<f32>,
    pub(super) q_next_in: DMatrix<f32>,
    pub(super) rew: Vec<f32>,
    pub(super) done: Vec<f32>,
    pub(super) y: Vec<f32>,
    pub(super) next_tape: Tape,
    pub(super) next_eps: Vec<f32>,
    pub(super) next_act: Vec<f32>,
    pub(super) next_logp: Vec<f32>,
    pub(super) target_tapes: [Tape; 2],
    pub(super) actor: ActorWork,
    pub(super) critics: [CriticWork; 2],
}

pub(super) fn resize(m: &mut DMatrix<f32>, r: usize, c: usize) {
    if m.shape() != (r, c) {
        *m = DMatrix::zeros(r, c);
    }
}

/// The squashed-Gaussian sample and its log-probability from the actor's outputs `out` (2m × n: means, then
/// raw log-stds) and the noise `eps` (m × n): `act` (m × n) = tanh(μ + e^ℓ·ε), `logp` (n).
pub(super) fn squash(
    out: &DMatrix<f32>,
    eps: &[f32],
    m: usize,
    act: &mut Vec<f32>,
    logp: &mut Vec<f32>,
) {
    let n = out.ncols();
    act.resize(m * n, 0.0);
    logp.resize(n, 0.0);
    for b in 0..n {
        let col = &out.as_slice()[b * 2 * m..(b + 1) * 2 * m];
        let mut lp = 0.0f32;
        for j in 0..m {
            let e = eps[b * m + j];
            let ls = col[m + j].clamp(LOG_STD_MIN, LOG_STD_MAX);
            let a = pacoh_core::model::math::tanh(col[j] + libm::expf(ls) * e);
            act[b * m + j] = a;
            lp += -0.5 * e * e - ls - HALF_LN_TAU - libm::logf(1.0 - a * a + SQUASH_EPS);
        }
        logp[b] = lp;
    }
}

/// ∂L/∂(actor outputs) (2m × n, into `d_out`) of `L = mean_b [α·log π_b − min Q_b]`, given the actor outputs
/// `out`, the noise `eps` and `dq_da` = ∂ min Q_b/∂a (m × n).
pub(super) fn actor_output_grad(
    out: &DMatrix<f32>,
    eps: &[f32],
    dq_da: &[f32],
    alpha: f32,
    m: usize,
    d_out: &mut DMatrix<f32>,
) {
    let n = out.ncols();
    resize(d_out, 2 * m, n);
    let inv_n = 1.0 / n as f32;
    for b in 0..n {
        let col = &out.as_slice()[b * 2 * m..(b + 1) * 2 * m];
        let d = &mut d_out.as_mut_slice()[b * 2 * m..(b + 1) * 2 * m];
        for j in 0..m {
            let e = eps[b * m + j];
            let raw = col[m + j];
            let sigma = libm::expf(raw.clamp(LOG_STD_MIN, LOG_STD_MAX));
            let a = pacoh_core::model::math::tanh(col[j] + sigma * e);
            let one_m_a2 = 1.0 - a * a;
            // d/du of −ln(1 − tanh²u + ε) is 2a(1 − a²)/(1 − a² + ε); d tanh/du = 1 − a².
            let g_u = inv_n
                * (alpha * 2.0 * a * one_m_a2 / (one_m_a2 + SQUASH_EPS)
                    - dq_da[b * m + j] * one_m_a2);
            d[j] = g_u;
            // u = μ + e^ℓ·ε and the −ℓ of the Gaussian density; the clamp passes no gradient outside.
            d[m + j] = if (LOG_STD_MIN..=LOG_STD_MAX).contains(&raw) {
                g_u * sigma * e - alpha * inv_n
            } else {
                0.0
            };
        }
    }
}

/// The actor loss `mean [α·log π(ã|s) − min_i Q_i(s, ã)]` on the standardised observations `obs` (ds × n)
/// with the noise in `aw.eps`; its gradient goes into `aw.grad`, the samples' `log π` into `aw.logp`.
#[allow(clippy::too_many_arguments)]
pub(super) fn actor_loss_grad(
    actor_shape: &MlpShape,
    actor: &[f32],
    critic_shape: &MlpShape,
    critics: [&[f32]; 2],
    obs: &DMatrix<f32>,
    alpha: f32,
    aw: &mut ActorWork,
    cw: &mut [CriticWork; 2],
) -> f32 {
    let (ds, n) = (obs.nrows(), obs.ncols());
    let m = actor_shape.output_dim / 2;
    net::forward(actor_shape, actor, obs, &mut aw.tape);
    squash(aw.tape.output(), &aw.eps, m, &mut aw.act, &mut aw.logp);
    resize(&mut aw.q_in, ds + m, n);
    fill_critic_input(&mut aw.q_in, obs, &aw.act);
    let q_in = &aw.q_in;
    let [c0, c1] = cw;
    rayon::join(
        || net::forward(critic_shape, critics[0], q_in, &mut c0.tape),
        || net::forward(critic_shape, critics[1], q_in, &mut c1.tape),
    );
    resize(&mut c0.d_out, CRITIC_OUTPUTS, n);
    c0.d_out.fill(0.0);
    resize(&mut c1.d_out, CRITIC_OUTPUTS, n);
    c1.d_out.fill(0.0);
    let mut loss = 0.0f64;
    for b in 0..n {
        let (q0, q1) = (c0.tape.output()[(0, b)], c1.tape.output()[(0, b)]);
        // the min's gradient flows through the smaller critic (the first on a tie, as torch.min)
        let first = q0 <= q1;
        c0.d_out[(0, b)] = if first { 1.0 } else { 0.0 };
        c1.d_out[(0, b)] = if first { 0.0 } else { 1.0 };
        loss += f64::from(alpha * aw.logp[b] - q0.min(q1));
    }
    rayon::join(
        || {
            net::backward_input(
                critic_shape,
                critics[0],
                &mut c0.tape,
                &c0.d_out,
                &mut c0.d_x,
            )
        },
        || {
            net::backward_input(
                critic_shape,
                critics[1],
                &mut c1.tape,
                &c1.d_out,
                &mut c1.d_x,
            )
        },
    );
    aw.dq_da.resize(m * n, 0.0);
    for b in 0..n {
        for j in 0..m {
            aw.dq_da[b * m + j] = c0.d_x[(ds + j, b)] + c1.d_x[(ds + j, b)];
        }
    }
    actor_output_grad(
        aw.tape.output(),
        &aw.eps,
        &aw.dq_da,
        alpha,
        m,
        &mut aw.d_out,
    );
    aw.grad.resize(actor_shape.n_params(), 0.0);
    net::backward(
        actor_shape,
        actor,
        obs,
        &mut aw.tape,
        &aw.d_out,
        &mut aw.grad,
    );
    (loss / n as f64) as f32
}

/// Writes `[obs; act]` into `q_in` ((ds + m) × n; `act` is m × n).
pub(super) fn fill_critic_input(q_in: &mut DMatrix<f32>, obs: &DMatrix<f32>, act: &[f32]) {
    let ds = obs.nrows();
    let rows = q_in.nrows();
    let m = rows - ds;
    for (b, col) in q_in.as_mut_slice().chunks_exact_mut(rows).enumerate() {
        col[..ds].copy_from_slice(&obs.as_slice()[b * ds..(b + 1) * ds]);
        col[ds..].copy_from_slice(&act[b * m..(b + 1) * m]);
    }
}

/// One critic's loss `½ mean (Q(input) − y)²`, its gradient into `cw.grad`; returns the loss and mean Q.
pub(super) fn critic_loss_grad(
    shape: &MlpShape,
    params: &[f32],
    input: &DMatrix<f32>,
    y: &[f32],
    cw: &mut CriticWork,
) -> (f32, f32) {
    let n = input.ncols();
    net::forward(shape, params, input, &mut cw.tape);
    resize(&mut cw.d_out, CRITIC_OUTPUTS, n);
    cw.d_out.fill(0.0);
    let (mut loss, mut mean_q) = (0.0f64, 0.0f64);
    for (b, &yb) in y.iter().enumerate().take(n) {
        let q = cw.tape.output()[(0, b)];
        let r = q - yb;
        loss += 0.5 * f64::from(r * r);
        mean_q += f64::from(q);
        cw.d_out[(0, b)] = r / n as f32;
    }
    cw.grad.resize(shape.n_params(), 0.0);
    net::backward(shape, params, input, &mut cw.tape, &cw.d_out, &mut cw.grad);
    ((loss / n as f64) as f32, (mean_q / n as f64) as f32)
}

/// The TD targets `y = r + (1 − d)·γ·(min(q0, q1) − α·log π')` from the target critics' outputs (Q in
/// row 0).
pub(super) fn td_targets(
    rew: &[f32],
    done: &[f32],
    q_next: [&DMatrix<f32>; 2],
    logp_next: &[f32],
    alpha: f32,
    gamma: f32,
    y: &mut Vec<f32>,
) {
    y.clear();
    y.extend((0..rew.len()).map(|b| {
        let v = q_next[0][(0, b)].min(q_next[1][(0, b)]) - alpha * logp_next[b];
        rew[b] + (1.0 - done[b]) * gamma * v
    }));
}

/// ∂/∂log α of the temperature loss `−mean [log α · (log π + H̄)]`: `−mean (log π + H̄)`.
pub(super) fn temperature_grad(logp: &[f32], target_entropy: f32) -> f32 {
    let s: f64 = logp.iter().map(|&l| f64::from(l + target_entropy)).sum();
    -(s / logp.len() as f64) as f32
}

/// Polyak averaging `target ← (1 − τ)·target + τ·source` (SB3's `polyak_update`).
pub(super) fn polyak(target: &mut [f32], source: &[f32], tau: f32) {
    for (t, &s) in target.iter_mut().zip(source) {
        *t = *t * (1.0 - tau) + s * tau;
    }
}

pub(super) fn negate(g: &mut [f32]) {
    g.iter_mut().for_each(|v| *v = -*v);
}

/// One critic's gradient step; returns its loss and mean Q.
pub(super) fn critic_update(
    shape: &MlpShape,
    params: &mut [f32],
    adam: &mut Adam,
    input: &DMatrix<f32>,
    y: &[f32],
    cw: &mut CriticWork,
) -> (f32, f32) {
    let out = critic_loss_grad(shape, params, input, y, cw);
    negate(&mut cw.grad);
    adam.ascend(params, &cw.grad);
    out
}

/// Rewrites the first layer of a network whose first `mean_old.len()` inputs were standardised with
/// `(mean_old, std_old)` so that, fed inputs standardised with `(mean_new, std_new)`, it computes the same
/// function: `W x_old + b = W·diag(s_new/s_old)·x_new + W·(m_new − m_old)/s_old + b`.
pub(super) fn renormalize_first_layer(
    shape: &MlpShape,
    params: &mut [f32],
    old: (&[f32], &[f32]),
    new: (&[f32], &[f32]),
) {
    let (fi, fo) = shape.layers()[0];
    let (w, b) = params[..fi * fo + fo].split_at_mut(fi * fo);
    for (k, col) in w.chunks_exact_mut(fo).enumerate().take(old.0.len()) {
        let shift = (new.0[k] - old.0[k]) / old.1[k];
        let scale = new.1[k] / old.1[k];
        for (wv, bv) in col.iter_mut().zip(b.iter_mut()) {
            *bv += *wv * shift;
            *wv *= scale;
        }
    }
}

/// The next states of `k` points from the model's `mean` and `std` (k × ds) under `mode`, with the
/// hallucinated controls taken from SAC's actions `act` (k × m, after the `da` true ones).
#[allow(clippy::too_many_arguments)]
pub(super) fn form_next_states(
    mode: SacMode,
    mean: &[f32],
    std: &[f32],
    act: &[f32],
    k: usize,
    ds: usize,
    da: usize,
    rng: &mut SplitMix64,
    next: &mut Vec<f32>,
) {
    let m = mode.policy_dim(da, ds);
    let explore = mode.exploration();
    let optimistic = matches!(mode, SacMode::Optimistic { .. });
    next.clear();
    for c in 0..k {
        for r in 0..ds {
            let eta = if optimistic { act[c * m + da + r] } else { 0.0 };
            next.push(explore.next_state(mean[c * ds + r], std[c * ds + r], eta, rng));
        }
    }
}
