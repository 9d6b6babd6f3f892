//! The mean squared error of one network on one batch, its gradient, and exact Hessian-vector products,
//! by hand over [`crate::numerics::matmul`]'s products: what second-order MAML (GrBAL) differentiates
//! through its inner step.
//!
//! The loss is `L(θ) = 1/(n·d) Σ_j ‖f_θ(x_j) − y_j‖²` (mean over the `n` points and the `d` outputs). The
//! Hessian-vector product `H(θ)·v` is Pearlmutter's R-operator ("Fast Exact Multiplication by the Hessian",
//! 1994): the directional derivative `R{·} = d/dε ·(θ + εv)|₀` pushed through the forward pass and then
//! through the backward pass. With `Z_l = W_l·A_{l−1} + b_l`, `A_l = σ(Z_l)` (hidden) and `F = Z_{L−1}`:
//!
//! ```text
//! forward    R{Z_l} = V_l·A_{l−1} + W_l·R{A_{l−1}} + v_b,l      R{A_l} = σ'(Z_l) ⊙ R{Z_l}       R{A_{−1}} = 0
//! backward   D_{L−1} = c·(F − Y), c = 2/(n·d)                     R{D_{L−1}} = c·R{F}
//!            ∇W_l = D_l·A_{l−1}ᵀ                                   R{∇W_l} = R{D_l}·A_{l−1}ᵀ + D_l·R{A_{l−1}}ᵀ
//!            ∇b_l = D_l·1                                          R{∇b_l} = R{D_l}·1
//!            G_{l−1} = W_lᵀ·D_l                                    R{G_{l−1}} = V_lᵀ·D_l + W_lᵀ·R{D_l}
//!            D_{l−1} = σ'(Z_{l−1}) ⊙ G_{l−1}                       R{D_{l−1}} = σ'(Z) ⊙ R{G} + σ''(Z) ⊙ R{Z} ⊙ G
//! ```
//!
//! For tanh `σ' = 1 − A²` and `σ''(Z) ⊙ R{Z} = −2A ⊙ R{A}`; for ReLU `σ' = [A > 0]` and `σ'' = 0` (almost
//! everywhere). A product `H·v` costs about two gradients.

use nalgebra::DMatrix;

use crate::numerics::matmul::{Strided, mm_nn};
use crate::numerics::net::{MlpShape, Tape, forward, resize, weights_t_times};
use pacoh_core::Activation;

/// Scratch and the kept quantities of one [`MseCurvature::gradient`] call, so that
/// [`MseCurvature::hvp`] at the same parameters and batch reuses its forward and backward passes.
#[derive(Clone, Debug, Default)]
pub struct MseCurvature {
    tape: Tape,
    /// `D_l = ∂L/∂Z_l`, one per layer.
    d: Vec<DMatrix<f32>>,
    /// `G_l = ∂L/∂A_l`, one per hidden layer.
    g: Vec<DMatrix<f32>>,
    /// `R{A_l}` per hidden layer, then `R{F}`.
    ra: Vec<DMatrix<f32>>,
    /// `R{D}` of the current layer and of the one below it.
    rd: DMatrix<f32>,
    rd_next: DMatrix<f32>,
    tmp: DMatrix<f32>,
    wt: Vec<f32>,
    /// The batch size of the last gradient (0: none yet).
    n: usize,
}

impl MseCurvature {
    /// The loss of the network `params` on the batch (`x`: `input_dim × n`, `y`: `output_dim × n`), and its
    /// gradient into `grad` (overwritten, training layout); the passes are kept for [`MseCurvature::hvp`].
    pub fn gradient(
        &mut self,
        shape: &MlpShape,
        params: &[f32],
        x: &DMatrix<f32>,
        y: &DMatrix<f32>,
        grad: &mut [f32],
    ) -> f64 {
        let n = x.ncols();
        let n_layers = shape.n_layers();
        assert_eq!(
            y.shape(),
            (shape.output_dim, n),
            "MseCurvature: target shape"
        );
        assert_eq!(
            grad.len(),
            shape.n_params(),
            "MseCurvature: gradient length"
        );
        forward(shape, params, x, &mut self.tape);
        self.n = n;
        self.d.resize_with(n_layers, DMatrix::default);
        self.g.resize_with(n_layers - 1, DMatrix::default);
        let denom = (n * shape.output_dim).max(1) as f64;
        let c = (2.0 / denom) as f32;
        let f = self.tape.output();
        let last = &mut self.d[n_layers - 1];
        resize(last, shape.output_dim, n);
        let mut loss = 0.0f64;
        for ((dv, &fv), &yv) in last.iter_mut().zip(f.iter()).zip(y.iter()) {
            let e = fv - yv;
            loss += f64::from(e) * f64::from(e);
            *dv = c * e;
        }
        let mut end = params.len();
        for l in (0..n_layers).rev() {
            let (fi, fo) = shape.layer(l);
            let o = end - (fi * fo + fo);
            end = o;
            let (gw, gb) = grad[o..o + fi * fo + fo].split_at_mut(fi * fo);
            let d = &self.d[l];
            row_sums(d, gb);
            let a = layer_input(&self.tape, x, l);
            mm_nn(
                fo,
                fi,
                n,
                d.as_slice(),
                Strided::transposed(a.as_slice(), fi),
                gw,
                false,
            );
            if l == 0 {
                break;
            }
            let (below, here) = self.d.split_at_mut(l);
            weights_t_times(
                &params[o..o + fi * fo],
                fi,
                fo,
                &here[0],
                &mut self.wt,
                &mut self.g[l - 1],
            );
            let (g, a) = (&self.g[l - 1], self.tape.layer_output(l - 1));
            let dz = &mut below[l - 1];
            resize(dz, fi, n);
            for ((dv, &gv), &av) in dz.iter_mut().zip(g.iter()).zip(a.iter()) {
                *dv = gv * slope(shape.activation, av);
            }
        }
        loss / denom
    }

    /// `H·v` into `out` (overwritten, training layout), the Hessian of the loss at the parameters and batch
    /// of the last [`MseCurvature::gradient`] call, which must have been made with these `params` and `x`.
    pub fn hvp(
        &mut self,
        shape: &MlpShape,
        params: &[f32],
        x: &DMatrix<f32>,
        v: &[f32],
        out: &mut [f32],
    ) {
        let n = x.ncols();
        let n_layers = shape.n_layers();
        assert!(
            self.n == n && self.d.len() == n_layers,
            "MseCurvature::hvp: call gradient on this batch first"
        );
        assert_eq!(
            v.len(),
            shape.n_params(),
            "MseCurvature::hvp: direction length"
        );
        assert_eq!(
            out.len(),
            shape.n_params(),
            "MseCurvature::hvp: output length"
        );
        // R-forward
        self.ra.resize_with(n_layers, DMatrix::default);
        let mut off = 0;
        for l in 0..n_layers {
            let (fi, fo) = shape.layer(l);
            let (vw, vb) = v[off..off + fi * fo + fo].split_at(fi * fo);
            let w = &params[off..off + fi * fo];
            off += fi * fo + fo;
            let (done, rest) = self.ra.split_at_mut(l);
            let rz = &mut rest[0];
            resize(rz, fo, n);
            for col in rz.as_mut_slice().chunks_exact_mut(fo) {
                col.copy_from_slice(vb);
            }
            let a = layer_input(&self.tape, x, l);
            mm_nn(
                fo,
                n,
                fi,
                vw,
                Strided::col_major(a.as_slice(), fi),
                rz.as_mut_slice(),
                true,
            );
            if l > 0 {
                mm_nn(
                    fo,
                    n,
                    fi,
                    w,
                    Strided::col_major(done[l - 1].as_slice(), fi),
                    rz.as_mut_slice(),
                    true,
                );
            }
            if l + 1 < n_layers {
                let a = self.tape.layer_output(l);
                for (r, &av) in rz.iter_mut().zip(a.iter()) {
                    *r *= slope(shape.activation, av);
                }
            }
        }
        // R-backward
        let c = (2.0 / (n * shape.output_dim).max(1) as f64) as f32;
        resize(&mut self.rd, shape.output_dim, n);
        for (r, &rf) in self.rd.iter_mut().zip(self.ra[n_layers - 1].iter()) {
            *r = c * rf;
        }
        let mut end = params.len();
        for l in (0..n_layers).rev() {
            let (fi, fo) = shape.layer(l);
            let o = end - (fi * fo + fo);
            end = o;
            let (ow, ob) = out[o..o + fi * fo + fo].split_at_mut(fi * fo);
            row_sums(&self.rd, ob);
            let a = layer_input(&self.tape, x, l);
            mm_nn(
                fo,
                fi,
                n,
                self.rd.as_slice(),
                Strided::transposed(a.as_slice(), fi),
                ow,
                false,
            );
            if l == 0 {
                break;
            }
            let d = &self.d[l];
            mm_nn(
                fo,
                fi,
                n,
                d.as_slice(),
                Strided::transposed(self.ra[l - 1].as_slice(), fi),
                ow,
                true,
            );
            // R{G} = Vᵀ·D + Wᵀ·R{D}
            let vw = &v[o..o + fi * fo];
            let w = &params[o..o + fi * fo];
            weights_t_times(vw, fi, fo, d, &mut self.wt, &mut self.tmp);
            weights_t_times(w, fi, fo, &self.rd, &mut self.wt, &mut self.rd_next);
            let (a, ra, g) = (
                self.tape.layer_output(l - 1),
                &self.ra[l - 1],
                &self.g[l - 1],
            );
            for ((((r, &t), &av), &rav), &gv) in self
                .rd_next
                .iter_mut()
                .zip(self.tmp.iter())
                .zip(a.iter())
                .zip(ra.iter())
                .zip(g.iter())
            {
                let rg = *r + t;
                *r = match shape.activation {
                    Activation::Relu => slope(Activation::Relu, av) * rg,
                    Activation::Tanh => (1.0 - av * av) * rg - 2.0 * av * rav * gv,
                };
            }
            std::mem::swap(&mut self.rd, &mut self.rd_next);
        }
    }
}

/// The input of layer `l` in the forward pass on `x` that `tape` holds: `x` for the first layer, the
/// previous layer's output otherwise.
fn layer_input<'s>(tape: &'s Tape, x: &'s DMatrix<f32>, l: usize) -> &'s DMatrix<f32> {
    if l == 0 { x } else { tape.layer_output(l - 1) }
}

/// `σ'` of a hidden unit from its output `a = σ(z)`.
#[inline(always)]
fn slope(act: Activation, a: f32) -> f32 {
    match act {
        Activation::Relu => {
            if a <= 0.0 {
                0.0
            } else {
                1.0
            }
        }
        Activation::Tanh => 1.0 - a * a,
    }
}

/// The row sums of `m` into `out` (overwritten).
fn row_sums(m: &DMatrix<f32>, out: &mut [f32]) {
    out.fill(0.0);
    for col in m.as_slice().chunks_exact(m.nrows().max(1)) {
        for (o, &v) in out.iter_mut().zip(col) {
            *o += v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::naive::{naive_grad, naive_loss};
    use crate::numerics::net::backward;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn setup(
        act: Activation,
        hidden: &[usize],
        n: usize,
        seed: u64,
    ) -> (MlpShape, Vec<f32>, DMatrix<f32>, DMatrix<f32>, Vec<f32>) {
        let s = MlpShape {
            input_dim: 4,
            hidden: hidden.to_vec(),
            output_dim: 3,
            activation: act,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut p = vec![0.0; s.n_params()];
        s.glorot_init(&mut rng, &mut p);
        for b in p.iter_mut() {
            *b += rng.random_range(-0.3f32..0.3);
        }
        let x = DMatrix::from_fn(4, n, |_, _| rng.random_range(-1.5f32..1.5));
        let y = DMatrix::from_fn(3, n, |_, _| rng.random_range(-1.0f32..1.0));
        let v: Vec<f32> = (0..s.n_params())
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        (s, p, x, y, v)
    }

    fn to64(v: &[f32]) -> Vec<f64> {
        v.iter().map(|&a| f64::from(a)).collect()
    }

    #[test]
    fn the_gradient_is_the_backward_pass_and_the_naive_loop() {
        for act in [Activation::Tanh, Activation::Relu] {
            for (hidden, n) in [(vec![9, 7], 11), (vec![33], 5), (vec![8, 8, 8], 1)] {
                let (s, p, x, y, _) = setup(act, &hidden, n, 1);
                let mut c = MseCurvature::default();
                let mut g = vec![0.0; s.n_params()];
                let loss = c.gradient(&s, &p, &x, &y, &mut g);
                assert!((loss - naive_loss(&s, &to64(&p), &x, &y)).abs() < 1e-5);
                // the same products as `net::backward` with ∂L/∂f = c·(f − y): bit for bit
                let mut t = Tape::default();
                forward(&s, &p, &x, &mut t);
                let cc = 2.0 / (n * 3) as f32;
                let d_out = (t.output() - &y) * cc;
                let mut g_net = vec![0.0; s.n_params()];
                backward(&s, &p, &x, &mut t, &d_out, &mut g_net);
                assert_eq!(g, g_net, "{act:?} {hidden:?}");
                let g_naive = naive_grad(&s, &to64(&p), &x, &y);
                for (a, b) in g.iter().zip(&g_naive) {
                    assert!(
                        (f64::from(*a) - b).abs() < 1e-5 * (1.0 + b.abs()),
                        "{a} vs {b}"
                    );
                }
            }
        }
    }

    #[test]
    fn hessian_vector_products_match_central_differences_of_the_gradient() {
        // H·v ≈ (∇L(θ + hv) − ∇L(θ − hv)) / 2h, the gradients in f64 by the naive loop
        for act in [Activation::Tanh, Activation::Relu] {
            for (hidden, n, seed) in [(vec![9, 7], 11, 2), (vec![33], 5, 3), (vec![8, 8, 8], 4, 4)]
            {
                let (s, p, x, y, v) = setup(act, &hidden, n, seed);
                let mut c = MseCurvature::default();
                let mut g = vec![0.0; s.n_params()];
                c.gradient(&s, &p, &x, &y, &mut g);
                let mut hv = vec![0.0; s.n_params()];
                c.hvp(&s, &p, &x, &v, &mut hv);
                let h = 1e-4;
                let (p64, v64) = (to64(&p), to64(&v));
                let shifted = |sign: f64| -> Vec<f64> {
                    let q: Vec<f64> = p64
                        .iter()
                        .zip(&v64)
                        .map(|(a, b)| a + sign * h * b)
                        .collect();
                    naive_grad(&s, &q, &x, &y)
                };
                let (up, dn) = (shifted(1.0), shifted(-1.0));
                let scale = hv.iter().fold(0.0f64, |m, &a| m.max(f64::from(a).abs()));
                assert!(scale > 1e-3, "a trivial H·v proves nothing");
                for (k, (&a, (u, d))) in hv.iter().zip(up.iter().zip(&dn)).enumerate() {
                    let fd = (u - d) / (2.0 * h);
                    assert!(
                        (f64::from(a) - fd).abs() < 2e-3 * (1.0 + fd.abs()),
                        "{act:?} {hidden:?} coordinate {k}: H·v {a} vs differences {fd}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_batch_is_the_weighted_sum_of_its_points() {
        // the batched products against one point at a time: L of n points is the mean of the points' L
        for act in [Activation::Tanh, Activation::Relu] {
            let (s, p, x, y, v) = setup(act, &[10, 9], 7, 7);
            let mut c = MseCurvature::default();
            let mut g = vec![0.0; s.n_params()];
            c.gradient(&s, &p, &x, &y, &mut g);
            let mut hv = vec![0.0; s.n_params()];
            c.hvp(&s, &p, &x, &v, &mut hv);
            let (mut g_sum, mut hv_sum) = (vec![0.0f64; g.len()], vec![0.0f64; g.len()]);
            let (mut g1, mut hv1) = (vec![0.0; g.len()], vec![0.0; g.len()]);
            let mut one = MseCurvature::default();
            for j in 0..x.ncols() {
                let (xj, yj) = (x.columns(j, 1).into_owned(), y.columns(j, 1).into_owned());
                one.gradient(&s, &p, &xj, &yj, &mut g1);
                one.hvp(&s, &p, &xj, &v, &mut hv1);
                for k in 0..g.len() {
                    g_sum[k] += f64::from(g1[k]) / x.ncols() as f64;
                    hv_sum[k] += f64::from(hv1[k]) / x.ncols() as f64;
                }
            }
            for k in 0..g.len() {
                assert!((f64::from(g[k]) - g_sum[k]).abs() < 1e-5 * (1.0 + g_sum[k].abs()));
                assert!((f64::from(hv[k]) - hv_sum[k]).abs() < 1e-4 * (1.0 + hv_sum[k].abs()));
            }
        }
    }

    #[test]
    fn hessian_vector_products_are_linear_and_symmetric() {
        // uᵀ(H·v) = vᵀ(H·u): the R-operator gives a symmetric H
        for act in [Activation::Tanh, Activation::Relu] {
            let (s, p, x, y, v) = setup(act, &[16, 12], 9, 5);
            let mut rng = ChaCha8Rng::seed_from_u64(6);
            let u: Vec<f32> = (0..v.len())
                .map(|_| rng.random_range(-1.0f32..1.0))
                .collect();
            let mut c = MseCurvature::default();
            let mut g = vec![0.0; s.n_params()];
            c.gradient(&s, &p, &x, &y, &mut g);
            let (mut hv, mut hu) = (vec![0.0; v.len()], vec![0.0; v.len()]);
            c.hvp(&s, &p, &x, &v, &mut hv);
            c.hvp(&s, &p, &x, &u, &mut hu);
            let dot = |a: &[f32], b: &[f32]| -> f64 {
                a.iter()
                    .zip(b)
                    .map(|(&x, &y)| f64::from(x) * f64::from(y))
                    .sum()
            };
            // H·(a·u + b·v) = a·H·u + b·H·v
            let (ca, cb) = (0.7f32, -1.9f32);
            let w: Vec<f32> = u.iter().zip(&v).map(|(&x, &y)| ca * x + cb * y).collect();
            let mut hw = vec![0.0; w.len()];
            c.hvp(&s, &p, &x, &w, &mut hw);
            for ((&a, &b), &h) in hu.iter().zip(&hv).zip(&hw) {
                let want = ca * a + cb * b;
                assert!(
                    (h - want).abs() < 1e-4 * (1.0 + want.abs()),
                    "{h} vs {want}"
                );
            }
            let (uhv, vhu) = (dot(&u, &hv), dot(&v, &hu));
            assert!(
                (uhv - vhu).abs() < 1e-4 * (1.0 + uhv.abs()),
                "{uhv} vs {vhu}"
            );
        }
    }
}
