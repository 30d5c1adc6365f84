//! Bounded Nelder–Mead: the local polish of greedy maximization.
//!
//! Derivative-free, because the acquisition's gradient would have to pass through the
//! posterior, which the [`Posterior`](crate::posterior::Posterior) seam does not expose.
//! Bounds are handled by clamping every trial vertex to [0, 1]^d (the maximizer of EI is
//! often on the boundary, and a clamped simplex can still slide along a face). Standard
//! coefficients: reflection 1, expansion 2, contraction ½, shrink ½.

use super::LogTarget;

/// Where a polish ended: the best vertex and its ln p.
pub(crate) struct Polished {
    pub point: Vec<f64>,
    pub log_value: f64,
}

/// Maximizes `target` from `start` (whose ln p is `start_log_value`) with an initial simplex
/// of edge `step`, using at most `max_evaluations` target evaluations.
pub(crate) fn maximize(
    target: &mut dyn LogTarget,
    start: &[f64],
    start_log_value: f64,
    step: f64,
    max_evaluations: usize,
) -> Polished {
    let dim = start.len();
    // Internally minimize cost = −ln p; −∞ log values become +∞ costs and simply lose.
    let mut vertices: Vec<Vec<f64>> = Vec::with_capacity(dim + 1);
    let mut costs: Vec<f64> = Vec::with_capacity(dim + 1);
    vertices.push(start.to_vec());
    costs.push(-start_log_value);
    let mut batch = Vec::with_capacity(dim * dim);
    for axis in 0..dim {
        let mut vertex = start.to_vec();
        vertex[axis] += if vertex[axis] + step <= 1.0 { step } else { -step };
        batch.extend_from_slice(&vertex);
        vertices.push(vertex);
    }
    let mut values = vec![0.0; dim];
    target.log_values(&batch, &mut values);
    costs.extend(values.iter().map(|v| -v));
    let mut evaluations = dim;

    let evaluate = |target: &mut dyn LogTarget, point: &[f64], evaluations: &mut usize| {
        let mut out = [0.0];
        target.log_values(point, &mut out);
        *evaluations += 1;
        -out[0]
    };
    let mut centroid = vec![0.0; dim];
    let mut trial = vec![0.0; dim];
    let mut second = vec![0.0; dim];
    while evaluations + 2 <= max_evaluations {
        let mut order: Vec<usize> = (0..=dim).collect();
        order.sort_by(|&a, &b| costs[a].total_cmp(&costs[b]));
        let (best, worst, second_worst) = (order[0], order[dim], order[dim.saturating_sub(1)]);
        if converged(&vertices, &costs, best) {
            break;
        }
        centroid.fill(0.0);
        for &idx in &order[..dim] {
            for (c, v) in centroid.iter_mut().zip(&vertices[idx]) {
                *c += v / dim as f64;
            }
        }
        along(&centroid, &vertices[worst], -1.0, &mut trial);
        let reflected_cost = evaluate(target, &trial, &mut evaluations);
        if reflected_cost < costs[best] {
            along(&centroid, &vertices[worst], -2.0, &mut second);
            let expanded_cost = evaluate(target, &second, &mut evaluations);
            if expanded_cost < reflected_cost {
                vertices[worst].copy_from_slice(&second);
                costs[worst] = expanded_cost;
            } else {
                vertices[worst].copy_from_slice(&trial);
                costs[worst] = reflected_cost;
            }
            continue;
        }
        if reflected_cost < costs[second_worst] {
            vertices[worst].copy_from_slice(&trial);
            costs[worst] = reflected_cost;
            continue;
        }
        // Contract: outside if the reflection beat the worst vertex, inside otherwise.
        let outside = reflected_cost < costs[worst];
        let fraction = if outside { -0.5 } else { 0.5 };
        along(&centroid, &vertices[worst], fraction, &mut second);
        let contracted_cost = evaluate(target, &second, &mut evaluations);
        if contracted_cost < reflected_cost.min(costs[worst]) {
            vertices[worst].copy_from_slice(&second);
            costs[worst] = contracted_cost;
            continue;
        }
        if evaluations + dim > max_evaluations {
            break;
        }
        // Shrink every vertex halfway toward the best one, evaluated as one batch.
        let anchor = vertices[best].clone();
        batch.clear();
        let others: Vec<usize> = (0..=dim).filter(|&idx| idx != best).collect();
        for &idx in &others {
            for (v, a) in vertices[idx].iter_mut().zip(&anchor) {
                *v = a + 0.5 * (*v - a);
            }
            batch.extend_from_slice(&vertices[idx]);
        }
        target.log_values(&batch, &mut values);
        evaluations += dim;
        for (&idx, value) in others.iter().zip(&values) {
            costs[idx] = -value;
        }
    }
    let best = (0..=dim).min_by(|&a, &b| costs[a].total_cmp(&costs[b])).unwrap_or(0);
    Polished { point: vertices.swap_remove(best), log_value: -costs[best] }
}

/// `out = centroid + t·(vertex − centroid)`, clamped to the cube (t = −1 reflects).
fn along(centroid: &[f64], vertex: &[f64], t: f64, out: &mut [f64]) {
    for ((o, c), v) in out.iter_mut().zip(centroid).zip(vertex) {
        *o = (c + t * (v - c)).clamp(0.0, 1.0);
    }
}

/// Simplex collapsed (diameter < 1e-9) or flat (costs within 1e-12 relative of the best).
fn converged(vertices: &[Vec<f64>], costs: &[f64], best: usize) -> bool {
    let spread = vertices
        .iter()
        .map(|v| v.iter().zip(&vertices[best]).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max))
        .fold(0.0, f64::max);
    let flat = costs.iter().all(|c| (c - costs[best]).abs() <= 1e-12 * (1.0 + costs[best].abs()));
    spread < 1e-9 || (flat && costs[best].is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::selection::FnTarget;

    #[test]
    fn polishes_a_smooth_peak_to_high_accuracy() {
        let peak = [0.31, 0.72, 0.55];
        let mut target = FnTarget::new(3, |x: &[f64]| {
            -x.iter().zip(&peak).enumerate().map(|(i, (a, b))| (i + 1) as f64 * (a - b).powi(2)).sum::<f64>()
        });
        let start = [0.5, 0.5, 0.5];
        let start_value = {
            let mut out = [0.0];
            target.log_values(&start, &mut out);
            out[0]
        };
        let result = maximize(&mut target, &start, start_value, 0.1, 2000);
        for (got, want) in result.point.iter().zip(&peak) {
            assert!((got - want).abs() < 1e-5, "{:?}", result.point);
        }
    }

    #[test]
    fn a_maximum_beyond_the_bounds_ends_on_the_face() {
        let mut target = FnTarget::new(2, |x: &[f64]| -(x[0] - 1.4).powi(2) - (x[1] - 0.3).powi(2));
        let result = maximize(&mut target, &[0.5, 0.5], -(0.81 + 0.04), 0.1, 1000);
        assert!(
            (result.point[0] - 1.0).abs() < 1e-6 && (result.point[1] - 0.3).abs() < 1e-4,
            "{:?}",
            result.point
        );
    }

    #[test]
    fn the_evaluation_budget_is_respected() {
        let mut count = 0;
        let mut target = FnTarget::new(4, |x: &[f64]| {
            count += 1;
            -x.iter().map(|v| (v - 0.2).powi(2)).sum::<f64>()
        });
        let _ = maximize(&mut target, &[0.9; 4], -2.0, 0.05, 60);
        assert!(count <= 60, "{count} evaluations");
    }
}
