//! Numerics: the building blocks every learner runs on.
//!
//! - [`matmul`]: packing-free register-blocked products at the small shapes of these networks;
//! - [`panel`]: the planner's dense layers, weights packed once, points as vector lanes, bias and
//!   activation fused;
//! - [`net`]: the batched MLP (shape, forward, hand-written backward over [`matmul`]);
//! - [`curvature`]: the mean squared error's gradient and exact Hessian-vector products (second-order MAML);
//! - [`optim`]: the Adam optimiser;
//! - [`density`]: Gaussian log-densities and the learned-std likelihood;
//! - [`exp`]: a vectorisable `eˣ` over f64 slices (the Gaussian processes' moment matching);
//! - [`normal`]: fast standard-normal `f32` draws.

pub mod curvature;
pub mod density;
pub mod exp;
pub mod matmul;
#[cfg(test)]
pub(crate) mod naive;
pub mod net;
pub mod normal;
pub mod optim;
pub mod panel;
