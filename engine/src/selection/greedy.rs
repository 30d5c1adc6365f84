//! Greedy selection: global maximization of a log target on [0, 1]^d (docs/design.md §4.8).
//!
//! The authors run DIRECT-L for 90 % of a 1200·d budget and BOBYQA for the rest. The design
//! allows any solid global search plus local refinement; robopt uses, within the same kind
//! of budget ([`GreedySettings::evaluations_per_dim`] · d evaluations):
//! 1. a global batch: a Sobol point set with a random Cranley–Patterson shift (space-filling
//!    like DIRECT's early levels, but evaluated as one matrix batch), plus Gaussian
//!    neighbourhoods (σ = 0.05 and 0.01) of the anchor points the caller passes — the best
//!    observed points and the incumbent, where EI maxima usually sit next to;
//! 2. bounded Nelder–Mead from the best few distinct batch points (our stand-in for BOBYQA;
//!    see `nelder_mead`), with the remaining budget split between them; or, with
//!    [`AcquisitionPolish::Lbfgs`], L-BFGS with finite-difference gradients from ten of them
//!    (the multi-start gradient search of BoTorch's `optimize_acqf`, for comparison).
//!
//! The batch step is where the work is vectorized; the polish runs point by point.

use super::{in_unit_cube, nelder_mead, LogTarget};
use crate::config::AcquisitionPolish;
use crate::hyper::lbfgs::{self, LbfgsSettings};
use crate::rng::EngineRng;
use crate::sobol;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

/// Minimum max-norm distance between two local starts.
const START_SEPARATION: f64 = 0.05;

/// The budget and shape of a greedy maximization.
#[derive(Debug, Clone, PartialEq)]
pub struct GreedySettings {
    /// Total target evaluations per input dimension (the authors use 1200).
    pub evaluations_per_dim: usize,
    /// Share of the budget spent on the local polish.
    pub local_share: f64,
    /// Number of distinct batch points polished.
    pub local_starts: usize,
    /// Batch points placed around each anchor.
    pub points_per_anchor: usize,
    /// At most this many anchors get a neighbourhood.
    pub max_anchors: usize,
    /// How the best batch points are polished.
    pub polish: AcquisitionPolish,
}

impl Default for GreedySettings {
    /// The paper's budget, 1200·d evaluations, a fifth of it on three local polishes.
    fn default() -> Self {
        Self {
            evaluations_per_dim: 1200,
            local_share: 0.2,
            local_starts: 3,
            points_per_anchor: 32,
            max_anchors: 5,
            polish: AcquisitionPolish::NelderMead,
        }
    }
}

/// The best point found and its ln p.
#[derive(Debug, Clone, PartialEq)]
pub struct Maximum {
    /// Unit-cube coordinates.
    pub point: Vec<f64>,
    /// The target's log value there.
    pub log_value: f64,
}

/// Maximizes `target` over [0, 1]^d. `anchors` are points (length d each, best first) around
/// which the global batch also looks. Returns `None` only when the target is −∞ at every point
/// tried, in which case the caller should fall back to a space-filling point.
pub fn maximize(
    target: &mut dyn LogTarget,
    anchors: &[Vec<f64>],
    settings: &GreedySettings,
    rng: &mut EngineRng,
) -> Option<Maximum> {
    let dim = target.dim();
    let budget = settings.evaluations_per_dim.max(1) * dim;
    let local_budget = ((budget as f64) * settings.local_share.clamp(0.0, 1.0)) as usize;
    let global_budget = (budget - local_budget).max(1);

    let candidates = global_candidates(dim, anchors, global_budget, settings, rng);
    let n_candidates = candidates.len() / dim;
    let mut log_values = vec![0.0; n_candidates];
    target.log_values(&candidates, &mut log_values);

    let starts = best_distinct(&candidates, &log_values, dim, settings.local_starts.max(1));
    let mut best: Option<Maximum> = None;
    let per_start = if starts.is_empty() { 0 } else { local_budget / starts.len() };
    for &idx in &starts {
        let start = &candidates[idx * dim..(idx + 1) * dim];
        let polished = if per_start > dim + 2 {
            match settings.polish {
                AcquisitionPolish::NelderMead => {
                    let result = nelder_mead::maximize(target, start, log_values[idx], 0.02, per_start);
                    Maximum { point: result.point, log_value: result.log_value }
                }
                AcquisitionPolish::Lbfgs => lbfgs_polish(target, start, log_values[idx], per_start),
            }
        } else {
            Maximum { point: start.to_vec(), log_value: log_values[idx] }
        };
        if best.as_ref().is_none_or(|b| polished.log_value > b.log_value) {
            best = Some(polished);
        }
    }
    best.filter(|m| m.log_value > f64::NEG_INFINITY)
}

/// Largest |logit| a coordinate may take in [`lbfgs_polish`]: x within 1e-9 of a face. The
/// maximizer of EI is often on a face, which the logit reaches only in the limit.
const MAX_LOGIT: f64 = 20.7;

/// Finite-difference step in logit units.
const LOGIT_STEP: f64 = 1e-4;

/// Maximizes `target` from `start` by L-BFGS on z = logit(x), so the cube's bounds cannot be
/// crossed, with central-difference gradients of ln p (one batch of 2d + 1 points each),
/// within about `budget` target evaluations. Keeps the start if nothing better is found.
fn lbfgs_polish(target: &mut dyn LogTarget, start: &[f64], start_log_value: f64, budget: usize) -> Maximum {
    let dim = start.len();
    let to_x = |z: f64| 1.0 / (1.0 + (-z.clamp(-MAX_LOGIT, MAX_LOGIT)).exp());
    let z0: Vec<f64> = start
        .iter()
        .map(|&x| {
            let x = x.clamp(1e-9, 1.0 - 1e-9);
            (x / (1.0 - x)).ln()
        })
        .collect();
    let mut batch = vec![0.0; (2 * dim + 1) * dim];
    let mut values = vec![0.0; 2 * dim + 1];
    let mut best = Maximum { point: start.to_vec(), log_value: start_log_value };
    // Each call of the objective evaluates 2d + 1 points; the line search's calls count too.
    let max_iterations = (budget / (2 * dim + 1)).max(1) / 2;
    let settings = LbfgsSettings { max_iterations, gradient_tolerance: 1e-8, ..LbfgsSettings::default() };
    let mut calls = 0;
    let max_calls = (budget / (2 * dim + 1)).max(1);
    lbfgs::minimize(
        |z, grad| {
            calls += 1;
            if calls > max_calls {
                grad.fill(0.0);
                return f64::INFINITY;
            }
            for (row, chunk) in batch.chunks_exact_mut(dim).enumerate() {
                for (i, slot) in chunk.iter_mut().enumerate() {
                    let offset = match row {
                        0 => 0.0,
                        r if (r - 1) / 2 == i => {
                            if (r - 1) % 2 == 0 {
                                LOGIT_STEP
                            } else {
                                -LOGIT_STEP
                            }
                        }
                        _ => 0.0,
                    };
                    *slot = to_x(z[i] + offset);
                }
            }
            target.log_values(&batch, &mut values);
            if values[0] > best.log_value {
                best = Maximum { point: batch[..dim].to_vec(), log_value: values[0] };
            }
            for (i, g) in grad.iter_mut().enumerate() {
                let (up, down) = (values[1 + 2 * i], values[2 + 2 * i]);
                *g = if up.is_finite() && down.is_finite() { -(up - down) / (2.0 * LOGIT_STEP) } else { 0.0 };
            }
            -values[0]
        },
        &z0,
        &settings,
    );
    // The logit reaches a face only in the limit: try the coordinates that ended next to
    // one on it.
    let snapped: Vec<f64> = best
        .point
        .iter()
        .map(|&x| {
            if x < FACE_SNAP {
                0.0
            } else if x > 1.0 - FACE_SNAP {
                1.0
            } else {
                x
            }
        })
        .collect();
    if snapped != best.point {
        let mut value = [0.0];
        target.log_values(&snapped, &mut value);
        if value[0] > best.log_value {
            best = Maximum { point: snapped, log_value: value[0] };
        }
    }
    best
}

/// How close to a face a coordinate of [`lbfgs_polish`]'s result must be to be tried on it.
const FACE_SNAP: f64 = 1e-3;

/// The global batch: anchor neighbourhoods first, then a randomly shifted Sobol set filling
/// the rest of `count` (`count × d` row-major, every point inside the cube).
fn global_candidates(
    dim: usize,
    anchors: &[Vec<f64>],
    count: usize,
    settings: &GreedySettings,
    rng: &mut EngineRng,
) -> Vec<f64> {
    let mut points = Vec::with_capacity(count * dim);
    for anchor in anchors.iter().filter(|a| a.len() == dim).take(settings.max_anchors) {
        if points.len() / dim + settings.points_per_anchor + 1 > count / 2 {
            break;
        }
        let clamped: Vec<f64> = anchor.iter().map(|v| v.clamp(0.0, 1.0)).collect();
        points.extend_from_slice(&clamped);
        for draw in 0..settings.points_per_anchor {
            let scale = if draw % 2 == 0 { 0.05 } else { 0.01 };
            for &centre in &clamped {
                let noise: f64 = StandardNormal.sample(rng);
                points.push((centre + scale * noise).clamp(0.0, 1.0));
            }
        }
    }
    let n_sobol = count.saturating_sub(points.len() / dim).max(1);
    points.extend(shifted_sobol(dim, n_sobol, rng));
    debug_assert!(points.chunks_exact(dim).all(in_unit_cube));
    points
}

/// `count` Sobol points (row-major) shifted by one uniform vector modulo 1: a randomized
/// quasi-Monte-Carlo set, so repeated searches do not probe the same lattice.
pub(crate) fn shifted_sobol(dim: usize, count: usize, rng: &mut EngineRng) -> Vec<f64> {
    let shift: Vec<f64> = (0..dim).map(|_| rng.random::<f64>()).collect();
    let mut points = Vec::with_capacity(count * dim);
    for point in sobol::points(dim, 0, count) {
        points.extend(point.0.iter().zip(&shift).map(|(v, s)| (v + s).fract()));
    }
    points
}

/// Indices of up to `count` best finite points, each at least [`START_SEPARATION`]
/// (max-norm) from the ones chosen before, so the polishes explore different basins.
fn best_distinct(points: &[f64], log_values: &[f64], dim: usize, count: usize) -> Vec<usize> {
    let mut order: Vec<usize> =
        (0..log_values.len()).filter(|&i| log_values[i] > f64::NEG_INFINITY).collect();
    order.sort_by(|&a, &b| log_values[b].total_cmp(&log_values[a]));
    let mut chosen: Vec<usize> = Vec::with_capacity(count);
    for idx in order {
        let point = &points[idx * dim..(idx + 1) * dim];
        let far = chosen.iter().all(|&c| {
            points[c * dim..(c + 1) * dim].iter().zip(point).any(|(a, b)| (a - b).abs() > START_SEPARATION)
        });
        if far {
            chosen.push(idx);
            if chosen.len() == count {
                break;
            }
        }
    }
    chosen
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::selection::FnTarget;
    use rand::SeedableRng;

    /// A narrow global peak next to a broad local one, as EI landscapes look.
    fn two_peaks(x: &[f64]) -> f64 {
        let narrow = (-x.iter().zip([0.81, 0.23]).map(|(a, b)| (a - b).powi(2)).sum::<f64>()
            / (2.0 * 0.02f64.powi(2)))
        .exp();
        let broad = 0.6
            * (-x.iter().zip([0.3, 0.6]).map(|(a, b)| (a - b).powi(2)).sum::<f64>()
                / (2.0 * 0.15f64.powi(2)))
            .exp();
        (narrow + broad + 1e-12).ln()
    }

    #[test]
    fn finds_a_narrow_global_peak() {
        let mut target = FnTarget::new(2, two_peaks);
        let mut rng = EngineRng::seed_from_u64(3);
        let found = maximize(&mut target, &[], &GreedySettings::default(), &mut rng).unwrap();
        assert!(
            (found.point[0] - 0.81).abs() < 1e-4 && (found.point[1] - 0.23).abs() < 1e-4,
            "{:?}",
            found.point
        );
    }

    #[test]
    fn the_gradient_polish_finds_the_same_peak_and_a_maximum_on_a_face() {
        let settings = GreedySettings {
            polish: AcquisitionPolish::Lbfgs,
            local_starts: 10,
            local_share: 0.5,
            ..GreedySettings::default()
        };
        let mut target = FnTarget::new(2, two_peaks);
        let found = maximize(&mut target, &[], &settings, &mut EngineRng::seed_from_u64(3)).unwrap();
        assert!(
            (found.point[0] - 0.81).abs() < 1e-4 && (found.point[1] - 0.23).abs() < 1e-4,
            "{:?}",
            found.point
        );
        // ln p = −(x − 1.2)² − (y − 0.4)²: the maximizer is on the face x = 1, at y = 0.4. The
        // logit flattens the objective next to a face (dx/dz = x(1 − x)); the final snap puts
        // x on it, and y is found to about 1e-4: ln p within 1e-7 of its maximum.
        let mut face = FnTarget::new(2, |x: &[f64]| -(x[0] - 1.2).powi(2) - (x[1] - 0.4).powi(2));
        let found = maximize(&mut face, &[], &settings, &mut EngineRng::seed_from_u64(5)).unwrap();
        assert!(found.point[0] > 1.0 - 1e-3 && (found.point[1] - 0.4).abs() < 1e-3, "{:?}", found.point);
        assert!(found.log_value > -0.04 - 1e-7, "{}", found.log_value);
    }

    #[test]
    fn an_anchor_next_to_a_needle_lets_the_search_find_it() {
        // A needle of width 0.002 that the space-filling batch alone misses.
        let needle = |x: &[f64]| -> f64 {
            let d2 = x.iter().zip([0.4321, 0.8765]).map(|(a, b)| (a - b).powi(2)).sum::<f64>();
            ((-d2 / (2.0 * 0.002f64.powi(2))).exp() + 1e-3 * (-(x[0] - 0.1).powi(2)).exp()).ln()
        };
        let settings = GreedySettings { evaluations_per_dim: 200, ..GreedySettings::default() };
        let mut without = FnTarget::new(2, needle);
        let blind = maximize(&mut without, &[], &settings, &mut EngineRng::seed_from_u64(5)).unwrap();
        assert!(blind.log_value < -1.0, "the needle should be missed without an anchor: {blind:?}");
        let mut with = FnTarget::new(2, needle);
        let anchored =
            maximize(&mut with, &[vec![0.44, 0.87]], &settings, &mut EngineRng::seed_from_u64(5)).unwrap();
        assert!(anchored.log_value > -0.1, "{anchored:?}");
    }

    #[test]
    fn everything_zero_gives_none() {
        let mut target = FnTarget::new(3, |_: &[f64]| f64::NEG_INFINITY);
        let settings = GreedySettings { evaluations_per_dim: 50, ..GreedySettings::default() };
        assert!(maximize(&mut target, &[], &settings, &mut EngineRng::seed_from_u64(0)).is_none());
    }

    #[test]
    fn the_search_is_deterministic_for_a_seed() {
        let settings = GreedySettings { evaluations_per_dim: 100, ..GreedySettings::default() };
        let run = |seed| {
            maximize(&mut FnTarget::new(2, two_peaks), &[], &settings, &mut EngineRng::seed_from_u64(seed))
                .unwrap()
        };
        assert_eq!(run(9), run(9));
    }
}
