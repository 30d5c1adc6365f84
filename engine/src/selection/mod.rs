//! Choosing points from an acquisition: greedy maximization (BO, UBO) and Boltzmann draws
//! (UBO_BOLTZ), both on the unit cube.
//!
//! Everything here works on a [`LogTarget`], an unnormalized log density (or log objective)
//! evaluated in batches, so the same code runs on a UEI over a GP ensemble and on the
//! closed-form densities of the tests.
//! - [`greedy`]: global maximization (randomly shifted Sobol batch plus neighbourhoods of
//!   anchor points, then bounded Nelder–Mead polish from the best few).
//! - [`boltzmann`]: the paper's Metropolis–Hastings sampler and the faster
//!   sampling–importance–resampling sampler that targets the same density.
//! - [`AcquisitionTarget`] and [`BoltzmannDensity`]: the bridge from an [`EiAcquisition`]
//!   to a log target, for greedy search (ln A) and for the Boltzmann forms p ∝ A^β and
//!   p ∝ exp(A/(T·(y_max − y_min))).

pub mod boltzmann;
pub mod greedy;
mod nelder_mead;
pub mod recommendation;

use crate::acquisition::{AcquisitionWorkspace, EiAcquisition};
use crate::config::BoltzmannForm;
use crate::EngineError;

/// An unnormalized log density (or log objective) on [0, 1]^d, evaluated in batches.
/// `&mut self` so that implementations can own their evaluation buffers.
pub trait LogTarget {
    /// Input dimension d.
    fn dim(&self) -> usize;

    /// ln p at each row of `points` (`m × d`, row-major) into `out` (length m). −∞ where p is 0;
    /// never NaN.
    fn log_values(&mut self, points: &[f64], out: &mut [f64]);
}

/// A log target from a closure over one point, for tests and one-off densities.
pub struct FnTarget<F> {
    dim: usize,
    log_density: F,
}

impl<F: FnMut(&[f64]) -> f64> FnTarget<F> {
    /// The target whose ln p at x is `log_density(x)` (NaN is read as −∞).
    pub fn new(dim: usize, log_density: F) -> Self {
        Self { dim, log_density }
    }
}

impl<F: FnMut(&[f64]) -> f64> LogTarget for FnTarget<F> {
    fn dim(&self) -> usize {
        self.dim
    }

    fn log_values(&mut self, points: &[f64], out: &mut [f64]) {
        for (point, slot) in points.chunks_exact(self.dim).zip(out.iter_mut()) {
            let value = (self.log_density)(point);
            *slot = if value.is_nan() { f64::NEG_INFINITY } else { value };
        }
    }
}

/// How a Boltzmann policy turns the acquisition A into a log density.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BoltzmannDensity {
    /// ln p = β·ln A, i.e. p ∝ A^β (β = 1: p ∝ A, as the authors ran it).
    Power {
        /// Effective inverse temperature (after any GLIE schedule).
        beta: f64,
    },
    /// ln p = A·scale with scale = 1/(T·(y_max − y_min)) (the authors' `cEIexp`).
    Tempered {
        /// Effective 1/(T·range) (after any GLIE schedule).
        scale: f64,
    },
}

impl BoltzmannDensity {
    /// The density a study's Boltzmann settings ask for after `n_observations` observations
    /// whose values span `value_range` = y_max − y_min.
    ///
    /// GLIE schedule (**inferred**, the paper leaves β_t unspecified): the inverse
    /// temperature is multiplied by ln(t + 1), t = number of observations, for both forms.
    /// A zero range (all observations equal) is read as a range of 1 so the tempered form
    /// stays finite.
    pub fn from_settings(
        form: BoltzmannForm,
        glie_schedule: bool,
        n_observations: usize,
        value_range: f64,
    ) -> Result<Self, EngineError> {
        let schedule = if glie_schedule { ((n_observations + 1) as f64).ln() } else { 1.0 };
        match form {
            BoltzmannForm::Power { beta } => {
                if !(beta.is_finite() && beta > 0.0) {
                    return Err(EngineError::InvalidSetting(format!(
                        "Boltzmann beta must be > 0, got {beta}"
                    )));
                }
                Ok(Self::Power { beta: beta * schedule })
            }
            // The adaptive form starts from its floor; the strategy raises β per fit
            // (`boltzmann::adaptive_beta`). The schedule, if asked for, scales the floor.
            BoltzmannForm::Adaptive { min_beta, ess_share_per_axis: ess_share } => {
                if !(min_beta.is_finite() && min_beta > 0.0) {
                    return Err(EngineError::InvalidSetting(format!(
                        "Boltzmann beta must be > 0, got {min_beta}"
                    )));
                }
                if !(ess_share.is_finite() && ess_share > 0.0 && ess_share <= 1.0) {
                    return Err(EngineError::InvalidSetting(format!(
                        "the Boltzmann ESS share must be in (0, 1], got {ess_share}"
                    )));
                }
                Ok(Self::Power { beta: min_beta * schedule })
            }
            BoltzmannForm::Tempered { temperature } => {
                if !(temperature.is_finite() && temperature > 0.0) {
                    return Err(EngineError::InvalidSetting(format!(
                        "Boltzmann temperature must be > 0, got {temperature}"
                    )));
                }
                let range = if value_range.is_finite() && value_range > 0.0 { value_range } else { 1.0 };
                Ok(Self::Tempered { scale: schedule / (temperature * range) })
            }
        }
    }

    /// ln p from ln A.
    pub fn log_density(self, log_acquisition: f64) -> f64 {
        match self {
            Self::Power { beta } => {
                if log_acquisition == f64::NEG_INFINITY {
                    f64::NEG_INFINITY
                } else {
                    beta * log_acquisition
                }
            }
            Self::Tempered { scale } => scale * log_acquisition.exp(),
        }
    }
}

/// What an [`AcquisitionTarget`] reports for each point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TargetScale {
    /// ln A itself: maximizing it maximizes A, and it has slope where A underflows.
    LogAcquisition,
    /// The Boltzmann log density.
    Boltzmann(BoltzmannDensity),
}

/// An [`EiAcquisition`] seen as a [`LogTarget`], with its own workspace.
pub struct AcquisitionTarget<'a, 'p> {
    acquisition: &'a EiAcquisition<'p>,
    scale: TargetScale,
    workspace: AcquisitionWorkspace,
}

impl<'a, 'p> AcquisitionTarget<'a, 'p> {
    /// `acquisition` reported on `scale`.
    pub fn new(acquisition: &'a EiAcquisition<'p>, scale: TargetScale) -> Self {
        Self { acquisition, scale, workspace: AcquisitionWorkspace::default() }
    }
}

impl LogTarget for AcquisitionTarget<'_, '_> {
    fn dim(&self) -> usize {
        self.acquisition.dim()
    }

    fn log_values(&mut self, points: &[f64], out: &mut [f64]) {
        self.acquisition.log_values(points, out, &mut self.workspace);
        if let TargetScale::Boltzmann(density) = self.scale {
            for value in out.iter_mut() {
                *value = density.log_density(*value);
            }
        }
        for value in out.iter_mut() {
            if value.is_nan() {
                *value = f64::NEG_INFINITY;
            }
        }
    }
}

/// A target with its value removed (−∞) within `radius` (max-norm) of given points: the
/// greedy strategies' safety net against handing out a pending point again, for when the
/// Kriging-believer fantasy alone leaves a sliver of EI right next to it.
pub struct Excluding<'t> {
    inner: &'t mut dyn LogTarget,
    /// Excluded centres, `k × d` row-major.
    centres: Vec<f64>,
    /// Half-widths of the excluded box per dimension.
    radii: Vec<f64>,
}

impl<'t> Excluding<'t> {
    /// `inner` without the max-norm balls of `radius` around `centres` (`k × d` row-major).
    pub fn new(inner: &'t mut dyn LogTarget, centres: Vec<f64>, radius: f64) -> Self {
        let radii = vec![radius; inner.dim()];
        Self { inner, centres, radii }
    }

    /// `inner` without the boxes of half-widths `radii` (one per dimension) around
    /// `centres`: the Boltzmann draws' exclusion of each other's input-noise ball.
    pub fn with_radii(inner: &'t mut dyn LogTarget, centres: Vec<f64>, radii: Vec<f64>) -> Self {
        Self { inner, centres, radii }
    }

    /// Whether `point` lies in an excluded box.
    pub fn excludes(&self, point: &[f64]) -> bool {
        excluded(&self.centres, &self.radii, point)
    }
}

/// Whether `point` lies within the box of half-widths `radii` of one of `centres` (`k × d`).
pub(crate) fn excluded(centres: &[f64], radii: &[f64], point: &[f64]) -> bool {
    let dim = point.len();
    dim > 0
        && centres
            .chunks_exact(dim)
            .any(|c| c.iter().zip(point).zip(radii).all(|((a, b), r)| (a - b).abs() < *r))
}

impl LogTarget for Excluding<'_> {
    fn dim(&self) -> usize {
        self.inner.dim()
    }

    fn log_values(&mut self, points: &[f64], out: &mut [f64]) {
        self.inner.log_values(points, out);
        let dim = self.inner.dim();
        for (point, value) in points.chunks_exact(dim).zip(out.iter_mut()) {
            if excluded(&self.centres, &self.radii, point) {
                *value = f64::NEG_INFINITY;
            }
        }
    }
}

/// Whether every coordinate lies in [0, 1].
pub(crate) fn in_unit_cube(point: &[f64]) -> bool {
    point.iter().all(|v| (0.0..=1.0).contains(v))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn boltzmann_forms_and_the_glie_schedule() {
        let power =
            BoltzmannDensity::from_settings(BoltzmannForm::Power { beta: 1.0 }, false, 9, 2.0).unwrap();
        assert_eq!(power, BoltzmannDensity::Power { beta: 1.0 });
        assert_relative_eq!(power.log_density(0.25f64.ln()), 0.25f64.ln());
        assert_eq!(power.log_density(f64::NEG_INFINITY), f64::NEG_INFINITY);

        let glie = BoltzmannDensity::from_settings(BoltzmannForm::Power { beta: 2.0 }, true, 9, 2.0).unwrap();
        assert_eq!(glie, BoltzmannDensity::Power { beta: 2.0 * 10f64.ln() });

        let tempered =
            BoltzmannDensity::from_settings(BoltzmannForm::Tempered { temperature: 0.4 }, false, 9, 2.0)
                .unwrap();
        assert_relative_eq!(tempered.log_density(0.5f64.ln()), 0.5 / 0.8);
        let flat =
            BoltzmannDensity::from_settings(BoltzmannForm::Tempered { temperature: 0.4 }, false, 9, 0.0)
                .unwrap();
        assert_eq!(flat, BoltzmannDensity::Tempered { scale: 2.5 });

        assert!(BoltzmannDensity::from_settings(BoltzmannForm::Power { beta: 0.0 }, false, 1, 1.0).is_err());
        assert!(BoltzmannDensity::from_settings(
            BoltzmannForm::Tempered { temperature: -1.0 },
            false,
            1,
            1.0
        )
        .is_err());
    }
}
