//! Output scaling: the GP works in "model units", the rest of the engine in the dataset's.
//!
//! `Standardize` (the default) maps y → (y − ȳ)/s_y with the sample standard deviation s_y
//! (s_y = 1 when it is 0 or undefined, i.e. one observation or all values equal), uses prior
//! mean 0 and signal variance 1 in those units, and maps predictions back: μ → ȳ + s_y μ,
//! σ² → s_y² σ². `None` uses the raw values with the paper's constant prior mean 1 and
//! signal variance 1 (docs/design.md §4.1).

use crate::config::OutputScaling;

/// The affine map between dataset units and model units, and the prior mean in model units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutputTransform {
    /// Subtracted from observed values.
    pub offset: f64,
    /// Observed values are divided by this (> 0).
    pub scale: f64,
    /// Constant GP prior mean, in model units.
    pub prior_mean: f64,
}

impl OutputTransform {
    /// The transform `scaling` prescribes for the observed values `ys`.
    pub fn fit(scaling: OutputScaling, ys: &[f64]) -> Self {
        match scaling {
            OutputScaling::None => Self { offset: 0.0, scale: 1.0, prior_mean: 1.0 },
            OutputScaling::Standardize => {
                let n = ys.len();
                if n == 0 {
                    return Self { offset: 0.0, scale: 1.0, prior_mean: 0.0 };
                }
                let mean = ys.iter().sum::<f64>() / n as f64;
                let std = if n > 1 {
                    (ys.iter().map(|y| (y - mean) * (y - mean)).sum::<f64>() / (n - 1) as f64).sqrt()
                } else {
                    0.0
                };
                let scale = if std.is_finite() && std > 0.0 { std } else { 1.0 };
                Self { offset: mean, scale, prior_mean: 0.0 }
            }
        }
    }

    /// A dataset value in model units.
    pub fn to_model(&self, y: f64) -> f64 {
        (y - self.offset) / self.scale
    }

    /// A model-unit mean in dataset units.
    pub fn mean_to_data(&self, mean: f64) -> f64 {
        self.offset + self.scale * mean
    }

    /// A model-unit variance in dataset units.
    pub fn variance_to_data(&self, variance: f64) -> f64 {
        self.scale * self.scale * variance
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn standardizing_round_trips_and_gives_zero_mean_unit_variance() {
        let ys = [3.0, -1.0, 2.5, 10.0, 0.5];
        let t = OutputTransform::fit(OutputScaling::Standardize, &ys);
        let model: Vec<f64> = ys.iter().map(|&y| t.to_model(y)).collect();
        let mean = model.iter().sum::<f64>() / 5.0;
        let var = model.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / 4.0;
        assert_relative_eq!(mean, 0.0, epsilon = 1e-14);
        assert_relative_eq!(var, 1.0, epsilon = 1e-14);
        for (&y, &m) in ys.iter().zip(&model) {
            assert_relative_eq!(t.mean_to_data(m), y, epsilon = 1e-13);
        }
        assert_relative_eq!(t.variance_to_data(1.0), t.scale * t.scale);
        assert_eq!(t.prior_mean, 0.0);
    }

    #[test]
    fn constant_or_single_values_keep_unit_scale() {
        let t = OutputTransform::fit(OutputScaling::Standardize, &[4.0, 4.0, 4.0]);
        assert_eq!((t.offset, t.scale), (4.0, 1.0));
        let t = OutputTransform::fit(OutputScaling::Standardize, &[-2.0]);
        assert_eq!((t.offset, t.scale), (-2.0, 1.0));
        let t = OutputTransform::fit(OutputScaling::None, &[5.0, 7.0]);
        assert_eq!((t.offset, t.scale, t.prior_mean), (0.0, 1.0, 1.0));
    }
}
