//! Quality of a posterior's predictive distribution, computed as the reference does
//! (`GaussianLikelihood.calculate_eval_metrics`).
//!
//! The predictive distribution at a point is the equal-weight mixture of the particles' Gaussians (each
//! particle's mean and its learned likelihood std), in data units:
//!
//! - **RMSE** of the mixture mean (the mean over particles), `√(mean over points and outputs of e²)`;
//! - **NLL per point**: `−ln (1/P) Σ_p Π_d N(y_d; μ_{p,d}, σ_{p,d}²)`, averaged over points;
//! - **calibration error**: for the 20 evenly spaced levels `q = 0.05 … 0.95` (`tf.linspace(0.05, 0.95, 20)`, as the reference), the fraction of targets whose
//!   mixture CDF value is ≤ q, then the mean of `|fraction − q|`. For several outputs each output's marginal
//!   CDF is used and the errors are averaged over outputs (the reference handles one output only).

use serde::Serialize;

use crate::bayes::bnn::ParticlePredictions;

/// The three figures for one set of points.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Metrics {
    /// Root mean squared error of the predictive mean.
    pub rmse: f64,
    /// Negative log-likelihood per point under the predictive mixture.
    pub nll: f64,
    /// Calibration error (see the module docs).
    pub calibration: f64,
    /// The calibration curve: for each of the 20 levels `q = 0.05 … 0.95`, the fraction of targets whose
    /// predictive CDF value is ≤ q (averaged over outputs); a calibrated model has `coverage[i] ≈ q_i`.
    pub coverage: [f64; LEVELS],
}

/// Number of calibration levels (0.05 … 0.95).
pub const LEVELS: usize = 20;

/// The calibration levels: 20 evenly spaced values from 0.05 to 0.95.
pub fn levels() -> [f64; LEVELS] {
    std::array::from_fn(|i| 0.05 + 0.9 * i as f64 / (LEVELS - 1) as f64)
}

/// Standard normal CDF (via `erfc`, accurate in both tails).
pub fn normal_cdf(z: f64) -> f64 {
    0.5 * libm::erfc(-z / std::f64::consts::SQRT_2)
}

/// The metrics of predictions `pred` against targets `y` (`n × output_dim`, row-major).
pub fn evaluate(pred: &ParticlePredictions, y: &[f32]) -> Metrics {
    let mut acc = MetricsSum::default();
    acc.add(pred, y);
    acc.finish()
}

/// The sums behind [`Metrics`], added batch by batch of points (the same numbers as one [`evaluate`] of all
/// of them): evaluating a large file needs the predictions of one batch at a time, not of every point.
#[derive(Clone, Debug, Default)]
pub struct MetricsSum {
    sq: f64,
    nll: f64,
    /// Per output, per level: targets whose predictive CDF value is at most the level.
    below: Vec<[usize; LEVELS]>,
    n: usize,
}

impl MetricsSum {
    /// Adds the predictions `pred` of a batch of points and their targets `y` (`n × output_dim`).
    pub fn add(&mut self, pred: &ParticlePredictions, y: &[f32]) {
        let np = pred.means.len();
        let d = pred.means[0].nrows();
        let n = pred.means[0].ncols();
        assert_eq!(y.len(), n * d, "metrics: target count");
        if self.below.is_empty() {
            self.below = vec![[0; LEVELS]; d];
        }
        assert_eq!(self.below.len(), d, "metrics: output count");
        let levels = levels();
        let mut comp = vec![0.0f64; np];
        for i in 0..n {
            comp.fill(0.0);
            for dd in 0..d {
                let t = f64::from(y[i * d + dd]);
                let mut mean = 0.0;
                let mut cdf = 0.0;
                for (p, c) in comp.iter_mut().enumerate() {
                    let mu = f64::from(pred.means[p][(dd, i)]);
                    let sd = f64::from(pred.stds[p][dd]);
                    mean += mu;
                    let z = (t - mu) / sd;
                    cdf += normal_cdf(z);
                    *c += -0.5 * z * z - sd.ln() - crate::numerics::density::LN_SQRT_2PI;
                }
                mean /= np as f64;
                cdf /= np as f64;
                self.sq += (t - mean) * (t - mean);
                for (b, &q) in self.below[dd].iter_mut().zip(&levels) {
                    if cdf <= q {
                        *b += 1;
                    }
                }
            }
            let mx = comp.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let lse = mx + comp.iter().map(|c| (c - mx).exp()).sum::<f64>().ln();
            self.nll -= lse - (np as f64).ln();
        }
        self.n += n;
    }

    /// The metrics of every point added.
    pub fn finish(&self) -> Metrics {
        let (n, d) = (self.n, self.below.len());
        let levels = levels();
        let calibration = self
            .below
            .iter()
            .map(|b| {
                b.iter()
                    .zip(&levels)
                    .map(|(&c, &q)| (c as f64 / n as f64 - q).abs())
                    .sum::<f64>()
                    / levels.len() as f64
            })
            .sum::<f64>()
            / d as f64;
        let coverage: [f64; LEVELS] = std::array::from_fn(|i| {
            self.below
                .iter()
                .map(|b| b[i] as f64 / n as f64)
                .sum::<f64>()
                / d as f64
        });
        Metrics {
            coverage,
            rmse: (self.sq / (n * d) as f64).sqrt(),
            nll: self.nll / n as f64,
            calibration,
        }
    }
}

/// Mean and population std of each metric over tasks.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// Means over tasks.
    pub mean: Metrics,
    /// Standard deviations over tasks.
    pub std: Metrics,
}

/// Mean and population standard deviation of `values` (0 and 0 for none).
pub fn mean_std(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let v: Vec<f64> = values.collect();
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    (
        m,
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt(),
    )
}

/// Averages per-task metrics (each task counts once, as in the reference's per-task `meta_eval`).
pub fn summarize(per_task: &[Metrics]) -> Summary {
    let stat = |f: &dyn Fn(&Metrics) -> f64| mean_std(per_task.iter().map(f));
    let (r, rs) = stat(&|m| m.rmse);
    let (l, ls) = stat(&|m| m.nll);
    let (c, cs) = stat(&|m| m.calibration);
    let cov: [(f64, f64); LEVELS] = std::array::from_fn(|i| stat(&|t| t.coverage[i]));
    Summary {
        mean: Metrics {
            rmse: r,
            nll: l,
            calibration: c,
            coverage: cov.map(|v| v.0),
        },
        std: Metrics {
            rmse: rs,
            nll: ls,
            calibration: cs,
            coverage: cov.map(|v| v.1),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn cdf_matches_known_values() {
        assert!((normal_cdf(0.0) - 0.5).abs() < 1e-15);
        assert!((normal_cdf(1.959_963_984_540_054) - 0.975).abs() < 1e-12);
        assert!((normal_cdf(-8.0) - 6.220_960_574_271_78e-16).abs() < 1e-25);
    }

    /// One particle N(0, 1) and targets drawn from N(0, 1): RMSE → 1, NLL → ½ ln 2π + ½, calibrated.
    #[test]
    fn a_correct_gaussian_has_closed_form_metrics() {
        let n = 20_000;
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let y: Vec<f32> = (0..n)
            .map(|_| Normal::new(0.0, 1.0).unwrap().sample(&mut rng))
            .collect();
        let pred = ParticlePredictions {
            means: vec![DMatrix::zeros(1, n)],
            stds: vec![vec![1.0]],
        };
        let m = evaluate(&pred, &y);
        assert!((m.rmse - 1.0).abs() < 0.02, "{m:?}");
        assert!(
            (m.nll - (0.5 * (2.0 * std::f64::consts::PI).ln() + 0.5)).abs() < 0.02,
            "{m:?}"
        );
        assert!(m.calibration < 0.01, "{m:?}");
        for (c, q) in m.coverage.iter().zip(levels()) {
            assert!((c - q).abs() < 0.02, "coverage {c} at level {q}");
        }
        // an over-confident predictor (std 0.2) is badly calibrated
        let bad = ParticlePredictions {
            means: vec![DMatrix::zeros(1, n)],
            stds: vec![vec![0.2]],
        };
        assert!(evaluate(&bad, &y).calibration > 0.15);
    }

    /// Two particles at ±1 with std 0.5: the mixture density, by hand.
    #[test]
    fn nll_is_that_of_the_equal_weight_mixture() {
        let pred = ParticlePredictions {
            means: vec![
                DMatrix::from_element(1, 1, -1.0),
                DMatrix::from_element(1, 1, 1.0),
            ],
            stds: vec![vec![0.5], vec![0.5]],
        };
        let pdf = |x: f64, m: f64| {
            (-(x - m).powi(2) / (2.0 * 0.25)).exp() / (0.5 * (2.0 * std::f64::consts::PI).sqrt())
        };
        let want = -(0.5 * pdf(0.3, -1.0) + 0.5 * pdf(0.3, 1.0)).ln();
        let m = evaluate(&pred, &[0.3]);
        assert!((m.nll - want).abs() < 1e-6, "{} vs {want}", m.nll);
        assert!((m.rmse - 0.3).abs() < 1e-6);
    }

    #[test]
    fn metrics_summed_batch_by_batch_equal_those_of_all_points_at_once() {
        use nalgebra::DMatrix;
        let (np, d, n) = (3, 2, 37);
        let mut rng = 7u64;
        let mut u = || {
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (rng >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        };
        let means: Vec<DMatrix<f32>> = (0..np)
            .map(|_| DMatrix::from_fn(d, n, |_, _| u()))
            .collect();
        let stds: Vec<Vec<f32>> = (0..np)
            .map(|_| (0..d).map(|_| 0.3 + u().abs()).collect())
            .collect();
        let y: Vec<f32> = (0..n * d).map(|_| u()).collect();
        let all = ParticlePredictions {
            means: means.clone(),
            stds: stds.clone(),
        };
        let whole = evaluate(&all, &y);
        let mut sums = MetricsSum::default();
        for (start, len) in [(0, 10), (10, 1), (11, 26)] {
            let part = ParticlePredictions {
                means: means
                    .iter()
                    .map(|m| m.columns(start, len).into_owned())
                    .collect(),
                stds: stds.clone(),
            };
            sums.add(&part, &y[start * d..(start + len) * d]);
        }
        assert_eq!(sums.finish(), whole);
    }
}
