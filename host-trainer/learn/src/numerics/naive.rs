//! Naive f64 references of the batched network code, point by point, for the tests of the numerics and
//! of the learners built on them (compiled for tests only).

use nalgebra::DMatrix;
use pacoh_core::Activation;

use crate::numerics::net::MlpShape;

/// The network's output at one point, in f64 (the naive reference).
pub(crate) fn naive_forward(s: &MlpShape, p: &[f64], x: &[f64]) -> Vec<Vec<f64>> {
    let mut acts = vec![x.to_vec()];
    let mut off = 0;
    for l in 0..s.n_layers() {
        let (fi, fo) = s.layer(l);
        let h = &acts[l];
        let z: Vec<f64> = (0..fo)
            .map(|r| {
                let mut z = p[off + fi * fo + r];
                for (c, hc) in h.iter().enumerate() {
                    z += p[off + c * fo + r] * hc;
                }
                if l + 1 < s.n_layers() {
                    match s.activation {
                        Activation::Relu => z.max(0.0),
                        Activation::Tanh => z.tanh(),
                    }
                } else {
                    z
                }
            })
            .collect();
        off += fi * fo + fo;
        acts.push(z);
    }
    acts
}

pub(crate) fn naive_loss(s: &MlpShape, p: &[f64], x: &DMatrix<f32>, y: &DMatrix<f32>) -> f64 {
    let n = x.ncols();
    let mut sum = 0.0;
    for j in 0..n {
        let xj: Vec<f64> = x.column(j).iter().map(|&v| f64::from(v)).collect();
        let out = naive_forward(s, p, &xj);
        for (o, &t) in out[s.n_layers()].iter().zip(y.column(j).iter()) {
            sum += (o - f64::from(t)).powi(2);
        }
    }
    sum / (n * s.output_dim) as f64
}

/// The naive per-point gradient in f64 (backpropagation point by point).
pub(crate) fn naive_grad(s: &MlpShape, p: &[f64], x: &DMatrix<f32>, y: &DMatrix<f32>) -> Vec<f64> {
    let n = x.ncols();
    let c = 2.0 / (n * s.output_dim) as f64;
    let mut g = vec![0.0; p.len()];
    let offs: Vec<usize> = (0..s.n_layers())
        .scan(0, |o, l| {
            let (fi, fo) = s.layer(l);
            let here = *o;
            *o += fi * fo + fo;
            Some(here)
        })
        .collect();
    for j in 0..n {
        let xj: Vec<f64> = x.column(j).iter().map(|&v| f64::from(v)).collect();
        let acts = naive_forward(s, p, &xj);
        let mut d: Vec<f64> = acts[s.n_layers()]
            .iter()
            .zip(y.column(j).iter())
            .map(|(o, &t)| c * (o - f64::from(t)))
            .collect();
        for l in (0..s.n_layers()).rev() {
            let (fi, fo) = s.layer(l);
            let o = offs[l];
            for r in 0..fo {
                g[o + fi * fo + r] += d[r];
                for k in 0..fi {
                    g[o + k * fo + r] += d[r] * acts[l][k];
                }
            }
            if l == 0 {
                break;
            }
            d = (0..fi)
                .map(|k| {
                    let gk: f64 = (0..fo).map(|r| p[o + k * fo + r] * d[r]).sum();
                    let a = acts[l][k];
                    gk * match s.activation {
                        Activation::Relu => f64::from(u8::from(a > 0.0)),
                        Activation::Tanh => 1.0 - a * a,
                    }
                })
                .collect();
        }
    }
    g
}
