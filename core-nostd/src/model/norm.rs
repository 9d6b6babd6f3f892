//! Input/output standardisation statistics, fitted on the (meta-)training data and stored in the image.
//!
//! The networks see `z = (x − input_mean) / input_std` and produce `u`; the model's prediction in data units
//! is `output_mean + output_std · u` (for delta-state models that is the predicted change of the state).

use serde::{Deserialize, Serialize};

use crate::model::arch::MAX_DIM;

/// A fixed-capacity vector of at most [`MAX_DIM`] values.
pub type DimVec = heapless::Vec<f32, MAX_DIM>;

/// Per-dimension mean and standard deviation of the inputs and of the outputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NormStats {
    /// Mean of each input dimension.
    pub input_mean: DimVec,
    /// Standard deviation of each input dimension (finite, > 0).
    pub input_std: DimVec,
    /// Mean of each output dimension.
    pub output_mean: DimVec,
    /// Standard deviation of each output dimension (finite, > 0).
    pub output_std: DimVec,
}

/// Why normalisation statistics are not usable.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum NormError {
    /// More values than [`MAX_DIM`], or lengths that differ from the architecture's dimensions.
    Length,
    /// A mean or std that is NaN or infinite.
    NonFinite,
    /// A standard deviation that is zero or negative.
    NonPositiveStd,
}

impl core::fmt::Display for NormError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            NormError::Length => "lengths do not match the input/output dimensions",
            NormError::NonFinite => "a mean or std is NaN or infinite",
            NormError::NonPositiveStd => "a std is zero or negative",
        })
    }
}

impl NormStats {
    /// Identity standardisation (mean 0, std 1) for the given dimensions (clamped to [`MAX_DIM`]).
    pub fn identity(input_dim: usize, output_dim: usize) -> Self {
        let fill =
            |n: usize, v: f32| -> DimVec { core::iter::repeat_n(v, n.min(MAX_DIM)).collect() };
        Self {
            input_mean: fill(input_dim, 0.0),
            input_std: fill(input_dim, 1.0),
            output_mean: fill(output_dim, 0.0),
            output_std: fill(output_dim, 1.0),
        }
    }

    /// Builds statistics from slices.
    pub fn from_slices(
        input_mean: &[f32],
        input_std: &[f32],
        output_mean: &[f32],
        output_std: &[f32],
    ) -> Result<Self, NormError> {
        let v = |s: &[f32]| DimVec::from_slice(s).map_err(|_| NormError::Length);
        Ok(Self {
            input_mean: v(input_mean)?,
            input_std: v(input_std)?,
            output_mean: v(output_mean)?,
            output_std: v(output_std)?,
        })
    }

    /// Checks lengths against the dimensions, finiteness, and positive standard deviations.
    pub fn validate(&self, input_dim: usize, output_dim: usize) -> Result<(), NormError> {
        if self.input_mean.len() != input_dim
            || self.input_std.len() != input_dim
            || self.output_mean.len() != output_dim
            || self.output_std.len() != output_dim
        {
            return Err(NormError::Length);
        }
        let all = || {
            self.input_mean
                .iter()
                .chain(&self.input_std)
                .chain(&self.output_mean)
                .chain(&self.output_std)
        };
        if !all().all(|v| v.is_finite()) {
            return Err(NormError::NonFinite);
        }
        if !self
            .input_std
            .iter()
            .chain(&self.output_std)
            .all(|&s| s > 0.0)
        {
            return Err(NormError::NonPositiveStd);
        }
        Ok(())
    }
}

/// The statistics copied into fixed arrays for a firmware built for `IN → OUT`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Normalizer<const IN: usize, const OUT: usize> {
    input_mean: [f32; IN],
    input_std: [f32; IN],
    output_mean: [f32; OUT],
    output_std: [f32; OUT],
}

impl<const IN: usize, const OUT: usize> Normalizer<IN, OUT> {
    /// Copies validated statistics; `None` if the lengths are not `IN` and `OUT`.
    pub fn new(stats: &NormStats) -> Option<Self> {
        Some(Self {
            input_mean: stats.input_mean.as_slice().try_into().ok()?,
            input_std: stats.input_std.as_slice().try_into().ok()?,
            output_mean: stats.output_mean.as_slice().try_into().ok()?,
            output_std: stats.output_std.as_slice().try_into().ok()?,
        })
    }

    /// `z = (x − mean) / std` for the inputs.
    pub fn normalize_input(&self, x: &[f32; IN], z: &mut [f32; IN]) {
        for ((z, x), (m, s)) in z
            .iter_mut()
            .zip(x)
            .zip(self.input_mean.iter().zip(&self.input_std))
        {
            *z = (x - m) / s;
        }
    }

    /// `u = (y − mean) / std` for the outputs (a target in the network's units).
    pub fn normalize_output(&self, y: &[f32; OUT], u: &mut [f32; OUT]) {
        for ((u, y), (m, s)) in u
            .iter_mut()
            .zip(y)
            .zip(self.output_mean.iter().zip(&self.output_std))
        {
            *u = (y - m) / s;
        }
    }

    /// `y = mean + std · u` for the outputs, in place.
    pub fn denormalize_output(&self, y: &mut [f32; OUT]) {
        for (y, (m, s)) in y
            .iter_mut()
            .zip(self.output_mean.iter().zip(&self.output_std))
        {
            *y = m + s * *y;
        }
    }

    /// Output standard deviations (to scale a normalised std back to data units).
    pub fn output_std(&self) -> &[f32; OUT] {
        &self.output_std
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_validation() {
        let st = NormStats::from_slices(&[1.0, -2.0], &[2.0, 0.5], &[10.0], &[4.0]).unwrap();
        assert_eq!(st.validate(2, 1), Ok(()));
        assert_eq!(st.validate(3, 1), Err(NormError::Length));
        let n = Normalizer::<2, 1>::new(&st).unwrap();
        let mut z = [0.0; 2];
        n.normalize_input(&[3.0, -1.0], &mut z);
        assert_eq!(z, [1.0, 2.0]);
        let mut y = [0.5];
        n.denormalize_output(&mut y);
        assert_eq!(y, [12.0]);
        let mut bad = st.clone();
        bad.input_std[1] = 0.0;
        assert_eq!(bad.validate(2, 1), Err(NormError::NonPositiveStd));
        bad.input_std[1] = f32::NAN;
        assert_eq!(bad.validate(2, 1), Err(NormError::NonFinite));
        assert!(Normalizer::<3, 1>::new(&st).is_none());
        assert_eq!(
            NormStats::from_slices(&[0.0; MAX_DIM + 1], &[], &[], &[]),
            Err(NormError::Length)
        );
    }
}
