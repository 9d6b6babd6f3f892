//! The latent-variable sparse variational GP of ML-GP ("Meta Reinforcement Learning with Latent Variable
//! Gaussian Processes", Sæmundsson, Hofmann, Deisenroth, UAI 2018, §3), and its evidence lower bound.
//!
//! One GP per output dimension `d`, on inputs `(x, h_p)`: a point's own inputs `x` and the latent variable
//! `h_p` of the task `p` it comes from. Each GP has an ARD squared-exponential kernel, Gaussian noise
//! `σ_d²`, `M` inducing inputs `Z_d` and a whitened variational distribution `q(v_d) = N(m_d, S_d)`,
//! `S_d = L_d L_dᵀ`, of the inducing values `u_d = chol(K_zz) v_d`. Each task has `q(h_p) = N(n_p,
//! diag T_p)` under the prior `N(0, I)`. The bound on a batch `B` of the data (a share `|B|/N` of it) is
//!
//! ```text
//! ELBO = (N/|B|) Σ_{n∈B} Σ_d E_{q(f)}[ln N(y_nd; f_d(x_n, h_{p(n)}), σ_d²)] − Σ_d KL(q(v_d) ‖ N(0, I)) − Σ_p KL(q(h_p) ‖ N(0, I))
//! ```
//!
//! with one Monte-Carlo sample `h_p = n_p + √T_p ⊙ ε_p` per task (the reparameterisation, so that the
//! bound's gradient flows into `n_p` and `T_p`). With `A = L_zz⁻¹ K_zx`, the predictive of `f_d` at a point is
//! `N(aᵀ m, s² − aᵀa + aᵀ S a)`, and the expected log-likelihood is
//! `−½ ln 2πσ² − ((y − aᵀm)² + var) / 2σ²`. A latent dimension of zero is the model without `h` (SGP-ML,
//! or SGP-I on one task).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use std::fmt;

use super::chol::{self, NotPositiveDefinite};
use super::kernel::{ArdSe, ArdSeGrad};

/// One output dimension's GP: kernel, noise, inducing inputs and `q(v)`.
#[derive(Clone, Debug, PartialEq)]
pub struct OutputGp {
    /// The kernel over `(x, h)`.
    pub kernel: ArdSe,
    /// `ln σ²`, the log noise variance.
    pub log_noise: f64,
    /// Inducing inputs, one per column (`(input_dim + latent_dim) × M`).
    pub z: DMatrix<f64>,
    /// `q(v)`'s mean (`M`).
    pub m: DVector<f64>,
    /// `q(v)`'s covariance factor `L` (`M × M`, lower-triangular; the strict upper part is ignored).
    pub l: DMatrix<f64>,
}

/// A task's `q(h) = N(mean, diag exp(log_var))`.
#[derive(Clone, Debug, PartialEq)]
pub struct LatentTask {
    /// `n_p`.
    pub mean: Vec<f64>,
    /// `ln T_p` per latent coordinate.
    pub log_var: Vec<f64>,
}

/// The whole model: one [`OutputGp`] per output dimension and one [`LatentTask`] per task. The same type
/// holds the ELBO's gradient ([`Svgp::zeros_like`]). It is serde data as its [`SvgpState`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(into = "SvgpState", try_from = "SvgpState")]
pub struct Svgp {
    /// Coordinates of a point's own inputs `x` (state features and action).
    pub input_dim: usize,
    /// Coordinates of `h` (0: no latent variable).
    pub latent_dim: usize,
    /// The GPs, one per output dimension.
    pub outputs: Vec<OutputGp>,
    /// The tasks' latent distributions.
    pub tasks: Vec<LatentTask>,
}

/// An [`Svgp`] as plain data (how a model is saved): its shape and its free parameters in
/// [`Svgp::flat`]'s order. Every output has the same number of inducing points.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SvgpState {
    /// [`Svgp::input_dim`].
    pub input_dim: usize,
    /// [`Svgp::latent_dim`].
    pub latent_dim: usize,
    /// Output GPs.
    pub outputs: usize,
    /// Inducing points per output.
    pub inducing: usize,
    /// Latent task distributions.
    pub tasks: usize,
    /// The free parameters.
    pub params: Vec<f64>,
}

impl From<Svgp> for SvgpState {
    fn from(m: Svgp) -> Self {
        Self {
            input_dim: m.input_dim,
            latent_dim: m.latent_dim,
            outputs: m.outputs.len(),
            inducing: m.outputs.first().map_or(0, |o| o.z.ncols()),
            tasks: m.tasks.len(),
            params: m.flat(),
        }
    }
}

impl TryFrom<SvgpState> for Svgp {
    type Error = String;

    fn try_from(s: SvgpState) -> Result<Self, String> {
        let q = s.input_dim + s.latent_dim;
        let mm = s.inducing;
        let per_output = 1 + q + 1 + q * mm + mm + mm * (mm + 1) / 2;
        let want = s.outputs * per_output + s.tasks * 2 * s.latent_dim;
        if s.params.len() != want {
            return Err(format!(
                "a sparse GP of {} outputs, {mm} inducing points, {q} inputs and {} tasks has {want} \
                 parameters, not {}",
                s.outputs,
                s.tasks,
                s.params.len()
            ));
        }
        let mut m = Self::new(
            s.input_dim,
            s.latent_dim,
            s.outputs,
            s.tasks,
            DMatrix::zeros(q, mm),
            1.0,
        );
        m.set_flat(&s.params);
        Ok(m)
    }
}

/// A batch of transitions: inputs `x` (`input_dim × n`), targets `y` (`outputs × n`), each point's task,
/// and `scale = N / n` (the whole dataset's points over the batch's).
#[derive(Clone, Copy, Debug)]
pub struct Batch<'a> {
    /// Inputs, one point per column.
    pub x: &'a DMatrix<f64>,
    /// Targets, one point per column.
    pub y: &'a DMatrix<f64>,
    /// The task of every point (an index into [`Svgp::tasks`]).
    pub task: &'a [usize],
    /// The expected log-likelihood's weight.
    pub scale: f64,
}

/// The bound and its parts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Elbo {
    /// The evidence lower bound.
    pub value: f64,
    /// The scaled expected log-likelihood.
    pub expected_log_lik: f64,
    /// `Σ_d KL(q(v_d) ‖ p(v_d))`.
    pub kl_inducing: f64,
    /// `Σ_p KL(q(h_p) ‖ p(h_p))`.
    pub kl_latent: f64,
}

/// Why a bound could not be computed.
#[derive(Clone, Debug, PartialEq)]
pub enum GpError {
    /// An output's `K_zz` stayed non-positive-definite through the jitter schedule.
    NotPositiveDefinite {
        /// The output dimension.
        output: usize,
        /// What the factorisation reported.
        source: NotPositiveDefinite,
    },
    /// The bound came out NaN or infinite (the parameters diverged).
    NonFinite,
}

impl fmt::Display for GpError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NotPositiveDefinite { output, source } => {
                write!(f, "output dimension {output}: {source}")
            }
            Self::NonFinite => write!(f, "the evidence lower bound is not finite"),
        }
    }
}

impl std::error::Error for GpError {}

/// The relative jitter of `K_zz`'s first factorisation (see [`chol::jittered`]).
pub const BASE_JITTER: f64 = 1e-8;

pub(super) const LN_2PI: f64 = 1.837_877_066_409_345_3;

impl Svgp {
    /// A model of `outputs` GPs on `input_dim + latent_dim` inputs with the `M` inducing inputs `z`
    /// (shared as the start of every output), unit kernels, noise variance `noise`, `q(v) = N(0, I)`,
    /// and `tasks` latent distributions `N(0, 0.1 I)` (the reference's start; draw the means with
    /// [`Svgp::tasks`] if a random start is wanted).
    pub fn new(
        input_dim: usize,
        latent_dim: usize,
        outputs: usize,
        tasks: usize,
        z: DMatrix<f64>,
        noise: f64,
    ) -> Self {
        let q = input_dim + latent_dim;
        assert_eq!(z.nrows(), q, "svgp: inducing inputs of the wrong dimension");
        let mm = z.ncols();
        Self {
            input_dim,
            latent_dim,
            outputs: (0..outputs)
                .map(|_| OutputGp {
                    kernel: ArdSe::isotropic(q, 1.0, 1.0),
                    log_noise: noise.ln(),
                    z: z.clone(),
                    m: DVector::zeros(mm),
                    l: DMatrix::identity(mm, mm),
                })
                .collect(),
            tasks: (0..tasks)
                .map(|_| LatentTask {
                    mean: vec![0.0; latent_dim],
                    log_var: vec![0.1f64.ln(); latent_dim],
                })
                .collect(),
        }
    }

    /// A model of the same shape with every parameter zero (a gradient's container).
    pub fn zeros_like(&self) -> Self {
        let mut g = self.clone();
        g.visit_mut(|_, v| *v = 0.0);
        g
    }

    /// Calls `f` on every free parameter in a fixed order, with its group: the kernel, the noise, `Z`,
    /// `m`, `L` (its lower triangle), then the tasks' `q(h)`. The order is the flat vector's
    /// ([`Svgp::flat`]).
    pub fn visit_mut(&mut self, mut f: impl FnMut(Group, &mut f64)) {
        for o in &mut self.outputs {
            f(Group::Kernel, &mut o.kernel.log_var);
            o.kernel
                .log_len
                .iter_mut()
                .for_each(|v| f(Group::Kernel, v));
            f(Group::Noise, &mut o.log_noise);
            o.z.iter_mut().for_each(|v| f(Group::Inducing, v));
            o.m.iter_mut().for_each(|v| f(Group::Mean, v));
            let mm = o.l.nrows();
            for j in 0..mm {
                for i in j..mm {
                    f(Group::Covariance, &mut o.l[(i, j)]);
                }
            }
        }
        for t in &mut self.tasks {
            t.mean.iter_mut().for_each(|v| f(Group::Latent, v));
            t.log_var.iter_mut().for_each(|v| f(Group::Latent, v));
        }
    }

    /// Whether every output has the same kernel and the same inducing inputs (bit for bit): the
    /// reference's model, one kernel and one set of inducing inputs shared by all outputs, as
    /// [`GpConfig::shared_kernel`](super::train::GpConfig::shared_kernel) trains it. True for a fresh
    /// [`Svgp::new`] model and for a model of one output.
    pub fn shares_kernel(&self) -> bool {
        let Some(first) = self.outputs.first() else {
            return true;
        };
        self.outputs
            .iter()
            .all(|o| o.kernel == first.kernel && o.z == first.z)
    }

    /// Ties a gradient (a [`Svgp::zeros_like`] container) as if the kernel and the inducing inputs were
    /// one parameter set shared by every output: each output's kernel and `Z` entries become their sum
    /// over the outputs (the bound is a sum of per-output terms, so that sum is the gradient with
    /// respect to the shared parameters). An optimiser that moves every copy by the same update keeps a
    /// model that [`Svgp::shares_kernel`] sharing.
    pub fn tie_kernel_gradient(&mut self) {
        let Some((first, rest)) = self.outputs.split_first_mut() else {
            return;
        };
        for o in rest.iter() {
            first.kernel.log_var += o.kernel.log_var;
            for (a, b) in first.kernel.log_len.iter_mut().zip(&o.kernel.log_len) {
                *a += b;
            }
            first.z += &o.z;
        }
        for o in rest {
            o.kernel.clone_from(&first.kernel);
            o.z.copy_from(&first.z);
        }
    }

    /// The free parameters as one vector (in [`Svgp::visit_mut`]'s order).
    pub fn flat(&self) -> Vec<f64> {
        let mut out = Vec::new();
        self.clone().visit_mut(|_, v| out.push(*v));
        out
    }

    /// Sets the free parameters from a vector of [`Svgp::flat`]'s layout.
    pub fn set_flat(&mut self, values: &[f64]) {
        let mut it = values.iter();
        self.visit_mut(|_, v| *v = *it.next().expect("svgp: flat vector too short"));
        assert!(it.next().is_none(), "svgp: flat vector too long");
    }

    /// The tasks' latent samples `h_p = n_p + √T_p ⊙ ε_p` for standard-normal `eps` (one vector per task).
    pub fn latent_samples(&self, eps: &[Vec<f64>]) -> Vec<Vec<f64>> {
        assert_eq!(
            eps.len(),
            self.tasks.len(),
            "svgp: one noise vector per task"
        );
        self.tasks
            .iter()
            .zip(eps)
            .map(|(t, e)| {
                (0..self.latent_dim)
                    .map(|k| t.mean[k] + (0.5 * t.log_var[k]).exp() * e[k])
                    .collect()
            })
            .collect()
    }

    /// The batch's inputs extended by each point's task sample: `(input_dim + latent_dim) × n`.
    pub fn extended_inputs(
        &self,
        x: &DMatrix<f64>,
        task: &[usize],
        h: &[Vec<f64>],
    ) -> DMatrix<f64> {
        let (d0, n) = (self.input_dim, x.ncols());
        DMatrix::from_fn(d0 + self.latent_dim, n, |r, c| {
            if r < d0 {
                x[(r, c)]
            } else {
                h[task[c]][r - d0]
            }
        })
    }

    /// `Σ_p KL(q(h_p) ‖ N(0, I))`.
    pub fn kl_latent(&self) -> f64 {
        self.tasks
            .iter()
            .flat_map(|t| t.mean.iter().zip(&t.log_var))
            .map(|(&m, &lv)| 0.5 * (lv.exp() + m * m - 1.0 - lv))
            .sum()
    }

    /// The bound on `batch` with the latent noise `eps` (one standard-normal vector per task), and, when
    /// `grad` is given (a [`Svgp::zeros_like`] container), its gradient added into it.
    pub fn elbo(
        &self,
        batch: Batch<'_>,
        eps: &[Vec<f64>],
        grad: Option<&mut Svgp>,
    ) -> Result<Elbo, GpError> {
        self.bound(batch, eps, grad, false)
    }

    /// [`Svgp::elbo`] of a model whose outputs share their kernel and inducing inputs
    /// ([`Svgp::shares_kernel`]; panics otherwise), with the gradient tied
    /// ([`Svgp::tie_kernel_gradient`]) and added into `grad`: the kernel matrices, their Cholesky
    /// factor and the backward pass through them are computed once for all outputs.
    pub fn elbo_tied(
        &self,
        batch: Batch<'_>,
        eps: &[Vec<f64>],
        grad: Option<&mut Svgp>,
    ) -> Result<Elbo, GpError> {
        assert!(
            self.shares_kernel() && !self.outputs.is_empty(),
            "svgp: a tied bound of outputs that do not share their kernel"
        );
        self.bound(batch, eps, grad, true)
    }

    /// The bound, by one kernel part for all outputs when `tied` (the caller checked that they share).
    fn bound(
        &self,
        batch: Batch<'_>,
        eps: &[Vec<f64>],
        mut grad: Option<&mut Svgp>,
        tied: bool,
    ) -> Result<Elbo, GpError> {
        let n = batch.x.ncols();
        assert_eq!(batch.x.nrows(), self.input_dim, "svgp: input dimension");
        assert_eq!(
            batch.y.shape(),
            (self.outputs.len(), n),
            "svgp: target shape"
        );
        assert_eq!(batch.task.len(), n, "svgp: one task per point");
        assert!(
            batch.task.iter().all(|&t| t < self.tasks.len()),
            "svgp: a point of an unknown task"
        );
        let h = self.latent_samples(eps);
        let xin = self.extended_inputs(batch.x, batch.task, &h);
        let mut gx = grad
            .as_ref()
            .map(|_| DMatrix::zeros(xin.nrows(), xin.ncols()));
        let (mut ell, mut kl_u) = (0.0, 0.0);
        if tied {
            // one kernel part for every output; the adjoints of A add up before one backward pass
            let part = KernelPart::new(&self.outputs[0], &xin)
                .map_err(|source| GpError::NotPositiveDefinite { output: 0, source })?;
            let (mut abar_sum, mut direct_sum): (Option<DMatrix<f64>>, f64) = (None, 0.0);
            for (d, o) in self.outputs.iter().enumerate() {
                let y = batch.y.row(d).transpose();
                let og = grad.as_deref_mut().map(|g| &mut g.outputs[d]);
                let (e, k, adjoint) = output_terms(o, &part, &y, batch.scale, og);
                ell += e;
                kl_u += k;
                if let Some((abar, direct)) = adjoint {
                    direct_sum += direct;
                    match abar_sum.as_mut() {
                        Some(sum) => *sum += abar,
                        None => abar_sum = Some(abar),
                    }
                }
            }
            if let (Some(g), Some(abar)) = (grad.as_deref_mut(), abar_sum) {
                // the shared parameters' gradient, into every output's copy: the one backward pass
                // and every output's direct kernel-variance term
                let (mut kg, gz) = part.backward(&self.outputs[0], &xin, &abar, gx.as_mut());
                kg.log_var += direct_sum;
                for o in &mut g.outputs {
                    add_kernel_gradient(o, &kg, &gz);
                }
            }
        } else {
            for (d, o) in self.outputs.iter().enumerate() {
                let y = batch.y.row(d).transpose();
                let og = grad.as_deref_mut().map(|g| &mut g.outputs[d]);
                let (e, k) = output_bound(o, &xin, &y, batch.scale, og, gx.as_mut())
                    .map_err(|source| GpError::NotPositiveDefinite { output: d, source })?;
                ell += e;
                kl_u += k;
            }
        }
        let kl_h = self.kl_latent();
        if let (Some(g), Some(gx)) = (grad, gx) {
            let d0 = self.input_dim;
            for (c, &p) in batch.task.iter().enumerate() {
                for k in 0..self.latent_dim {
                    // ∂h/∂n = 1, ∂h/∂ln T = ½ √T ε
                    let hb = gx[(d0 + k, c)];
                    g.tasks[p].mean[k] += hb;
                    g.tasks[p].log_var[k] +=
                        hb * 0.5 * (0.5 * self.tasks[p].log_var[k]).exp() * eps[p][k];
                }
            }
            for (gt, t) in g.tasks.iter_mut().zip(&self.tasks) {
                for k in 0..self.latent_dim {
                    gt.mean[k] -= t.mean[k];
                    gt.log_var[k] -= 0.5 * (t.log_var[k].exp() - 1.0);
                }
            }
        }
        let value = ell - kl_u - kl_h;
        if !value.is_finite() {
            return Err(GpError::NonFinite);
        }
        Ok(Elbo {
            value,
            expected_log_lik: ell,
            kl_inducing: kl_u,
            kl_latent: kl_h,
        })
    }
}

impl OutputGp {
    /// The predictive mean and variance of `f` (noise-free) at the points `xin` (columns, extended
    /// inputs): `aᵀm` and `s² − aᵀa + aᵀSa` with `a = L_zz⁻¹ k_z(x)`.
    pub fn predict(
        &self,
        xin: &DMatrix<f64>,
    ) -> Result<(DVector<f64>, DVector<f64>), NotPositiveDefinite> {
        let (lz, _) = chol::jittered(&self.kernel.matrix(&self.z, &self.z), BASE_JITTER)?;
        let a = lz
            .solve_lower_triangular(&self.kernel.matrix(&self.z, xin))
            .expect("svgp: a Cholesky factor is non-singular");
        let b = self.l.lower_triangle().tr_mul(&a);
        let s2 = self.kernel.variance();
        let var = DVector::from_fn(xin.ncols(), |c, _| {
            s2 - a.column(c).norm_squared() + b.column(c).norm_squared()
        });
        Ok((a.tr_mul(&self.m), var))
    }
}

/// A parameter's group (for reports and per-group checks).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Group {
    /// Kernel variance and length scales.
    Kernel,
    /// Noise variance.
    Noise,
    /// Inducing inputs `Z`.
    Inducing,
    /// `q(v)`'s mean `m`.
    Mean,
    /// `q(v)`'s covariance factor `L`.
    Covariance,
    /// The tasks' `q(h)`.
    Latent,
}

/// What one kernel and one set of inducing inputs give on a batch: `K_zz`, its Cholesky factor `L_z`,
/// `K_zx` and `A = L_z⁻¹ K_zx` (one per output, or one for all outputs that share them).
struct KernelPart {
    kzz: DMatrix<f64>,
    lz: DMatrix<f64>,
    kzx: DMatrix<f64>,
    a: DMatrix<f64>,
}

impl KernelPart {
    fn new(o: &OutputGp, xin: &DMatrix<f64>) -> Result<Self, NotPositiveDefinite> {
        let kzz = o.kernel.matrix(&o.z, &o.z);
        let (lz, _) = chol::jittered(&kzz, BASE_JITTER)?;
        let kzx = o.kernel.matrix(&o.z, xin);
        let a = lz
            .solve_lower_triangular(&kzx)
            .expect("svgp: a Cholesky factor is non-singular");
        Ok(Self { kzz, lz, kzx, a })
    }

    /// From `Ā` (the adjoint of `A`), the kernel's and `Z`'s gradients (added by
    /// [`add_kernel_gradient`]) and, added into `gx`, the inputs'.
    fn backward(
        &self,
        o: &OutputGp,
        xin: &DMatrix<f64>,
        abar: &DMatrix<f64>,
        gx: Option<&mut DMatrix<f64>>,
    ) -> (ArdSeGrad, DMatrix<f64>) {
        let mm = o.z.ncols();
        // A = L_z⁻¹ K_zx: K̄_zx = L_z⁻ᵀ Ā, L̄_z = −K̄_zx Aᵀ
        let kzx_bar = self
            .lz
            .tr_solve_lower_triangular(abar)
            .expect("svgp: a Cholesky factor is non-singular");
        let lz_bar = -(&kzx_bar * self.a.transpose());
        let kzz_bar = chol::backward(&self.lz, &lz_bar);
        let mut kg = ArdSeGrad::zeros(o.kernel.dim());
        let mut gz = DMatrix::zeros(o.z.nrows(), mm);
        o.kernel.backward(
            &o.z,
            &o.z,
            &self.kzz,
            &kzz_bar,
            &mut kg,
            Some(&mut gz),
            None,
        );
        // K_zz(Z, Z) depends on Z on both sides: the second side's gradient is the first's with the
        // adjoint transposed, and K̄_zz is symmetric, so the two sides give the same
        gz *= 2.0;
        o.kernel
            .backward(&o.z, xin, &self.kzx, &kzx_bar, &mut kg, Some(&mut gz), gx);
        (kg, gz)
    }
}

/// `g`'s kernel and `Z` entries plus a kernel gradient `kg` and a `Z` gradient `gz`.
fn add_kernel_gradient(g: &mut OutputGp, kg: &ArdSeGrad, gz: &DMatrix<f64>) {
    g.kernel.log_var += kg.log_var;
    for (a, b) in g.kernel.log_len.iter_mut().zip(&kg.log_len) {
        *a += b;
    }
    g.z += gz;
}

/// One output's scaled expected log-likelihood and `KL(q(v) ‖ N(0, I))`; with `g`, the gradient of
/// `ell − kl` added into `g` and, into `gx`, with respect to the inputs.
fn output_bound(
    o: &OutputGp,
    xin: &DMatrix<f64>,
    y: &DVector<f64>,
    scale: f64,
    g: Option<&mut OutputGp>,
    gx: Option<&mut DMatrix<f64>>,
) -> Result<(f64, f64), NotPositiveDefinite> {
    let part = KernelPart::new(o, xin)?;
    let Some(g) = g else {
        let (ell, kl, _) = output_terms(o, &part, y, scale, None);
        return Ok((ell, kl));
    };
    let (ell, kl, adjoint) = output_terms(o, &part, y, scale, Some(g));
    let (abar, direct) = adjoint.expect("output terms: the adjoint of A with a gradient");
    g.kernel.log_var += direct;
    let (kg, gz) = part.backward(o, xin, &abar, gx);
    add_kernel_gradient(g, &kg, &gz);
    Ok((ell, kl))
}

/// One output's scaled expected log-likelihood and KL on `part` (its kernel's); with `g`, the gradient
/// of `ell − kl` with respect to the noise, `m` and `L` added into `g`, and returned: `Ā`, what the
/// rest of the gradient flows back through ([`KernelPart::backward`]), and the kernel log-variance's
/// direct term (through the predictive's prior variance `s²`).
fn output_terms(
    o: &OutputGp,
    part: &KernelPart,
    y: &DVector<f64>,
    scale: f64,
    g: Option<&mut OutputGp>,
) -> (f64, f64, Option<(DMatrix<f64>, f64)>) {
    let a = &part.a;
    let mm = o.z.ncols();
    let n = a.ncols();
    let ls = o.l.lower_triangle();
    let mu = a.tr_mul(&o.m);
    let b = ls.tr_mul(a);
    let s2 = o.kernel.variance();
    let noise = o.log_noise.exp();
    let mut ell = 0.0;
    let mut var = DVector::zeros(n);
    for c in 0..n {
        let aa: f64 = a.column(c).norm_squared();
        let bb: f64 = b.column(c).norm_squared();
        var[c] = s2 - aa + bb;
        let r = y[c] - mu[c];
        ell += -0.5 * (LN_2PI + o.log_noise) - (r * r + var[c]) / (2.0 * noise);
    }
    ell *= scale;
    let diag_log: f64 = (0..mm).map(|i| ls[(i, i)].powi(2).ln()).sum();
    let kl = 0.5 * (ls.norm_squared() + o.m.norm_squared() - mm as f64 - diag_log);
    let Some(g) = g else {
        return (ell, kl, None);
    };
    // adjoints of μ and var, and the noise
    let mut mubar = DVector::zeros(n);
    let varbar = -scale / (2.0 * noise);
    let mut noise_bar = 0.0;
    for c in 0..n {
        let r = y[c] - mu[c];
        mubar[c] = scale * r / noise;
        noise_bar += scale * (-0.5 + (r * r + var[c]) / (2.0 * noise));
    }
    g.log_noise += noise_bar;
    // μ = Aᵀm: m̄ = A μ̄ (minus the KL's m), Ā = m μ̄ᵀ
    g.m += a * &mubar - &o.m;
    let mut abar = &o.m * mubar.transpose();
    // var = s² − colsum(A²) + colsum(B²), B = Lᵀ A: B̄ = 2 var̄ B, L̄ = A B̄ᵀ, Ā += L B̄ − 2 var̄ A
    let bbar = &b * (2.0 * varbar);
    abar += &ls * &bbar - a * (2.0 * varbar);
    let mut lbar = (a * bbar.transpose()).lower_triangle();
    // the KL's L: −L + diag(1/L_ii)
    lbar -= &ls;
    for i in 0..mm {
        lbar[(i, i)] += 1.0 / ls[(i, i)];
    }
    g.l += lbar;
    // s² directly (the predictive's prior variance): ∂/∂ln s² = s² Σ var̄
    (ell, kl, Some((abar, s2 * varbar * n as f64)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A model, inputs, targets, each point's task and the latent noise.
    type Setup = (Svgp, DMatrix<f64>, DMatrix<f64>, Vec<usize>, Vec<Vec<f64>>);

    /// A random model with `tasks` tasks, its data and latent noise.
    fn setup(latent: usize, tasks: usize, rng: &mut ChaCha8Rng) -> Setup {
        let (d0, m, n, outs) = (3, 6, 14, 2);
        let z = DMatrix::from_fn(d0 + latent, m, |_, _| rng.random_range(-1.0..1.0));
        let mut model = Svgp::new(d0, latent, outs, tasks, z, 0.3);
        for o in &mut model.outputs {
            o.kernel.log_var = rng.random_range(-0.5..0.5);
            o.kernel
                .log_len
                .iter_mut()
                .for_each(|v| *v = rng.random_range(-0.3..0.6));
            o.m.iter_mut()
                .for_each(|v| *v = rng.random_range(-1.0..1.0));
            for j in 0..m {
                for i in j..m {
                    o.l[(i, j)] = if i == j {
                        rng.random_range(0.3..1.2)
                    } else {
                        rng.random_range(-0.3..0.3)
                    };
                }
            }
        }
        for t in &mut model.tasks {
            t.mean
                .iter_mut()
                .for_each(|v| *v = rng.random_range(-1.0..1.0));
            t.log_var
                .iter_mut()
                .for_each(|v| *v = rng.random_range(-2.0..0.0));
        }
        let x = DMatrix::from_fn(d0, n, |_, _| rng.random_range(-1.0..1.0));
        let y = DMatrix::from_fn(outs, n, |_, _| rng.random_range(-1.0..1.0));
        let task = (0..n).map(|i| i % tasks).collect();
        let eps = (0..tasks)
            .map(|_| (0..latent).map(|_| rng.random_range(-1.5..1.5)).collect())
            .collect();
        (model, x, y, task, eps)
    }

    #[test]
    fn the_gradient_matches_central_differences_in_every_parameter_group() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for latent in [2, 0] {
            let (model, x, y, task, eps) = setup(latent, 3, &mut rng);
            let batch = Batch {
                x: &x,
                y: &y,
                task: &task,
                scale: 2.5,
            };
            let mut g = model.zeros_like();
            model.elbo(batch, &eps, Some(&mut g)).unwrap();
            let theta = model.flat();
            let grad = g.flat();
            let mut groups = Vec::new();
            model.clone().visit_mut(|grp, _| groups.push(grp));
            let f = |t: &[f64]| {
                let mut m = model.clone();
                m.set_flat(t);
                m.elbo(batch, &eps, None).unwrap().value
            };
            let h = 1e-5;
            let mut checked = std::collections::HashMap::new();
            for i in 0..theta.len() {
                let (mut tp, mut tm) = (theta.clone(), theta.clone());
                tp[i] += h;
                tm[i] -= h;
                let fd = (f(&tp) - f(&tm)) / (2.0 * h);
                assert!(
                    (fd - grad[i]).abs() < 1e-5 * (1.0 + fd.abs()),
                    "latent {latent}, parameter {i} ({:?}): {fd} vs {}",
                    groups[i],
                    grad[i]
                );
                *checked.entry(groups[i]).or_insert(0) += 1;
            }
            let want = if latent > 0 { 6 } else { 5 };
            assert_eq!(checked.len(), want, "groups checked: {checked:?}");
        }
    }

    #[test]
    fn the_tied_gradient_is_the_derivative_along_every_copy_of_a_shared_parameter() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let (mut model, x, y, task, eps) = setup(2, 3, &mut rng);
        // the reference's model: one kernel and one Z for both outputs
        let (kernel, z) = (model.outputs[0].kernel.clone(), model.outputs[0].z.clone());
        model.outputs[1].kernel = kernel;
        model.outputs[1].z = z;
        assert!(model.shares_kernel());
        let batch = Batch {
            x: &x,
            y: &y,
            task: &task,
            scale: 1.5,
        };
        let mut g = model.zeros_like();
        model.elbo(batch, &eps, Some(&mut g)).unwrap();
        let untied = g.clone();
        g.tie_kernel_gradient();
        assert!(g.shares_kernel(), "every copy holds the same tied gradient");
        // moving a shared parameter moves it in every output at once
        let f = |m: &Svgp| m.elbo(batch, &eps, None).unwrap().value;
        let h = 1e-5;
        let shared_entries = |m: &mut Svgp, k: usize, by: f64| {
            for o in &mut m.outputs {
                match k {
                    0 => o.kernel.log_var += by,
                    1..=5 => o.kernel.log_len[k - 1] += by,
                    _ => o.z[k - 6] += by,
                }
            }
        };
        for k in 0..(6 + model.outputs[0].z.len()) {
            let (mut mp, mut mm) = (model.clone(), model.clone());
            shared_entries(&mut mp, k, h);
            shared_entries(&mut mm, k, -h);
            let fd = (f(&mp) - f(&mm)) / (2.0 * h);
            let got = match k {
                0 => g.outputs[0].kernel.log_var,
                1..=5 => g.outputs[0].kernel.log_len[k - 1],
                _ => g.outputs[0].z[k - 6],
            };
            assert!(
                (fd - got).abs() < 1e-5 * (1.0 + fd.abs()),
                "shared parameter {k}: {fd} vs {got}"
            );
        }
        // the one-kernel-part path gives the same bound and tied gradient, added into what was there
        let mut fast = model.zeros_like();
        fast.visit_mut(|_, v| *v = 0.5);
        let bound = model.elbo_tied(batch, &eps, Some(&mut fast)).unwrap();
        assert!((bound.value - f(&model)).abs() < 1e-10 * (1.0 + bound.value.abs()));
        assert_eq!(
            model.elbo_tied(batch, &eps, None).unwrap().value,
            bound.value
        );
        for (a, b) in fast.flat().iter().zip(g.flat()) {
            assert!(
                (a - 0.5 - b).abs() < 1e-9 * (1.0 + b.abs()),
                "{a} - 0.5 vs {b}"
            );
        }
        // a model that does not share is refused
        let (own, ..) = setup(2, 3, &mut rng);
        let refused = std::panic::catch_unwind(|| own.elbo_tied(batch, &eps, None));
        assert!(refused.is_err());
        // the rest of the gradient is untouched
        assert_eq!(g.outputs[1].m, untied.outputs[1].m);
        assert_eq!(g.outputs[0].log_noise, untied.outputs[0].log_noise);
        assert_eq!(g.tasks, untied.tasks);
        assert_ne!(untied.outputs[0].z, g.outputs[0].z);
    }

    #[test]
    fn with_every_point_inducing_the_optimal_bound_is_the_exact_log_marginal_likelihood() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (d0, n) = (2, 9);
        let x: DMatrix<f64> = DMatrix::from_fn(d0, n, |_, _| rng.random_range(-2.0..2.0));
        let y = DMatrix::from_fn(1, n, |_, c| x[(0, c)].sin() + 0.1 * x[(1, c)]);
        let mut model = Svgp::new(d0, 0, 1, 1, x.clone(), 0.05);
        model.outputs[0].kernel = ArdSe {
            log_var: 0.2,
            log_len: vec![0.1, 0.4],
        };
        let o = &model.outputs[0];
        let noise = o.log_noise.exp();
        let kxx = o.kernel.matrix(&x, &x);
        let (lz, jitter) = chol::jittered(&kxx, BASE_JITTER).unwrap();
        // the exact marginal likelihood of the same (jittered) prior: y ~ N(0, K + jI + σ²I)
        let mut c = &lz * lz.transpose();
        for i in 0..n {
            c[(i, i)] += noise;
        }
        let cl = c.clone().cholesky().unwrap();
        let yv = y.row(0).transpose();
        let alpha = cl.solve(&yv);
        let exact = -0.5 * yv.dot(&alpha)
            - cl.l().diagonal().map(|v| v.ln()).sum()
            - 0.5 * n as f64 * LN_2PI;
        // the optimal whitened q(v): precision I + LᵀL/σ², mean Σ Lᵀ y / σ²
        let prec = DMatrix::identity(n, n) + lz.transpose() * &lz / noise;
        let cov = prec.clone().cholesky().unwrap().inverse();
        let mean: DVector<f64> = &cov * (lz.transpose() * &yv) / noise;
        model.outputs[0].m = mean;
        model.outputs[0].l = cov.cholesky().unwrap().unpack();
        let task = vec![0; n];
        let b = Batch {
            x: &x,
            y: &y,
            task: &task,
            scale: 1.0,
        };
        let got = model.elbo(b, &[vec![]], None).unwrap();
        // the predictive variance s² − aᵀa uses K without the jitter, a gap of j/2σ² per point: below
        // the tolerance at this jitter
        assert!(
            (got.value - exact).abs() < 1e-7 * exact.abs().max(1.0),
            "bound {} vs exact {exact} (jitter {jitter})",
            got.value
        );
        // any other q(v) is below
        let mut worse = model.clone();
        worse.outputs[0].m[0] += 0.3;
        assert!(worse.elbo(b, &[vec![]], None).unwrap().value < got.value);
    }

    #[test]
    fn a_non_positive_definite_kernel_names_the_output_and_nan_never_comes_out() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (mut model, x, y, task, eps) = setup(2, 2, &mut rng);
        let b = Batch {
            x: &x,
            y: &y,
            task: &task,
            scale: 1.0,
        };
        model.outputs[1].kernel.log_var = f64::NAN;
        let e = model.elbo(b, &eps, None).unwrap_err();
        assert!(
            matches!(e, GpError::NotPositiveDefinite { output: 1, .. }),
            "{e}"
        );
        assert!(e.to_string().starts_with("output dimension 1:"), "{e}");
        let (mut model, ..) = setup(2, 2, &mut rng);
        model.outputs[0].log_noise = f64::NEG_INFINITY;
        assert_eq!(model.elbo(b, &eps, None).unwrap_err(), GpError::NonFinite);
    }
}
