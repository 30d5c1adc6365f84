//! The seam between models and acquisitions: an acquisition only ever sees a [`Posterior`],
//! never a GP (as BoTorch's acquisitions see a `Posterior`). The GP ensemble of `gp`
//! implements it; tests of acquisitions and samplers use closed-form fakes.

use faer::MatRef;

/// Predictive distribution of the latent objective of a fitted model, possibly an ensemble of
/// several hyperparameter samples (MCMC) whose predictions are averaged by the caller.
///
/// Means and variances are in the units of the fitted dataset's values (minimization
/// oriented, *not* standardized): an EI computed from them compares directly with observed
/// values.
pub trait Posterior: Send + Sync {
    /// Input dimension d.
    fn dim(&self) -> usize;

    /// Number of hyperparameter samples in the ensemble (1 for MAP).
    fn n_samples(&self) -> usize;

    /// Latent mean and variance of sample `sample` at the rows of `xs` (`n × d`, one
    /// unit-cube point per row; points outside the cube are allowed). Writes `mean[..n]` and
    /// `variance[..n]`; variances are ≥ 0.
    fn predict_sample(&self, sample: usize, xs: MatRef<'_, f64>, mean: &mut [f64], variance: &mut [f64]);

    /// The mean of sample `sample` at the rows of `xs` had training observation `left_out`
    /// (the fitted dataset's order) not been observed, at the same hyperparameters, into
    /// `mean[..n]`: how much a prediction rests on one observation. `false` when the model
    /// cannot leave one out (the default) or the index is out of range.
    fn predict_mean_without(
        &self,
        sample: usize,
        xs: MatRef<'_, f64>,
        left_out: usize,
        mean: &mut [f64],
    ) -> bool {
        let _ = (sample, xs, left_out, mean);
        false
    }

    /// Joint latent mean and covariance of sample `sample` at the rows of `xs` (`m × d`,
    /// m ≤ 256): `mean[..m]`, `covariance[..m·m]` row-major. The default knows only the
    /// marginals and leaves the off-diagonal at 0; GPs override it.
    fn predict_sample_joint(
        &self,
        sample: usize,
        xs: MatRef<'_, f64>,
        mean: &mut [f64],
        covariance: &mut [f64],
    ) {
        let m = xs.nrows();
        let mut variance = vec![0.0; m];
        self.predict_sample(sample, xs, mean, &mut variance);
        covariance[..m * m].fill(0.0);
        for (i, v) in variance.iter().enumerate() {
            covariance[i * m + i] = *v;
        }
    }
}
