//! A small limited-memory BFGS minimizer (Nocedal & Wright 2006, Algorithm 7.4/7.5) with a
//! backtracking Armijo line search, for the MAP hyperparameters.
//!
//! Why not `argmin`: its executor times every run with a clock (the engine has none by
//! invariant), it would add a second `rand` major version to the engine, and its `&self` cost
//! functions fight the reused factorization buffers of [`super::HyperTarget`]. The problem
//! here is small (≤ a few dozen smooth parameters) and the tests below pin the behaviour on
//! the classic Rosenbrock and a quadratic with a known minimizer.
//!
//! Details: the search direction is the two-loop recursion with the usual initial scaling
//! γ = sᵀy / yᵀy; a pair (s, y) is stored only if sᵀy > 1e−10·‖s‖‖y‖ (so the implicit
//! Hessian stays positive definite without a Wolfe search); a non-descent direction resets
//! the memory to steepest descent. Non-finite function values are treated as +∞, so the
//! line search backs away from them.

/// Stopping rules and memory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LbfgsSettings {
    /// Number of (s, y) pairs kept.
    pub memory: usize,
    /// Maximum number of iterations (line searches).
    pub max_iterations: usize,
    /// Stop when ‖∇f‖_∞ falls below this.
    pub gradient_tolerance: f64,
    /// Stop when an iteration decreases f by less than this times (1 + |f|).
    pub relative_decrease_tolerance: f64,
}

impl Default for LbfgsSettings {
    fn default() -> Self {
        Self { memory: 8, max_iterations: 100, gradient_tolerance: 1e-6, relative_decrease_tolerance: 1e-10 }
    }
}

/// The outcome of a minimization.
#[derive(Debug, Clone, PartialEq)]
pub struct LbfgsResult {
    /// The best point found.
    pub x: Vec<f64>,
    /// f at `x`.
    pub value: f64,
    /// Iterations made.
    pub iterations: usize,
    /// Function (and gradient) evaluations made.
    pub evaluations: usize,
    /// Whether the gradient tolerance was met (otherwise a budget or the line search ended
    /// the run).
    pub converged: bool,
}

/// Minimizes `f` from `x0`. `f(x, grad)` returns f(x) and writes ∇f(x) into `grad`.
pub fn minimize(
    mut f: impl FnMut(&[f64], &mut [f64]) -> f64,
    x0: &[f64],
    settings: &LbfgsSettings,
) -> LbfgsResult {
    let dim = x0.len();
    let sanitize = |value: f64| if value.is_finite() { value } else { f64::INFINITY };
    let mut x = x0.to_vec();
    let mut grad = vec![0.0; dim];
    let mut value = sanitize(f(&x, &mut grad));
    let mut evaluations = 1;
    let mut history_s: Vec<Vec<f64>> = Vec::with_capacity(settings.memory);
    let mut history_y: Vec<Vec<f64>> = Vec::with_capacity(settings.memory);
    let mut direction = vec![0.0; dim];
    let mut alphas = vec![0.0; settings.memory];
    let mut trial = vec![0.0; dim];
    let mut trial_grad = vec![0.0; dim];
    let mut converged = false;
    let mut iterations = 0;
    if !value.is_finite() {
        return LbfgsResult { x, value, iterations, evaluations, converged };
    }
    while iterations < settings.max_iterations {
        if grad.iter().all(|g| g.abs() <= settings.gradient_tolerance) {
            converged = true;
            break;
        }
        iterations += 1;
        // Two-loop recursion: direction = −H∇f.
        direction.iter_mut().zip(&grad).for_each(|(d, g)| *d = -g);
        for (k, (s, y)) in history_s.iter().zip(&history_y).enumerate().rev() {
            let rho = 1.0 / dot(y, s);
            alphas[k] = rho * dot(s, &direction);
            direction.iter_mut().zip(y).for_each(|(d, yi)| *d -= alphas[k] * yi);
        }
        if let (Some(s), Some(y)) = (history_s.last(), history_y.last()) {
            let gamma = dot(s, y) / dot(y, y);
            direction.iter_mut().for_each(|d| *d *= gamma);
        }
        for (k, (s, y)) in history_s.iter().zip(&history_y).enumerate() {
            let rho = 1.0 / dot(y, s);
            let beta = rho * dot(y, &direction);
            direction.iter_mut().zip(s).for_each(|(d, si)| *d += (alphas[k] - beta) * si);
        }
        let mut slope = dot(&grad, &direction);
        if slope.is_nan() || slope >= 0.0 {
            history_s.clear();
            history_y.clear();
            direction.iter_mut().zip(&grad).for_each(|(d, g)| *d = -g);
            slope = dot(&grad, &direction);
        }
        // First step without curvature information: a unit step along −∇f/‖∇f‖_∞·0.1 keeps
        // the first trial within 0.1 of x in every coordinate.
        let mut step = if history_s.is_empty() {
            0.1 / grad.iter().fold(0.0_f64, |m, g| m.max(g.abs())).max(1e-300)
        } else {
            1.0
        };
        const ARMIJO: f64 = 1e-4;
        let mut accepted = None;
        for _ in 0..40 {
            trial.iter_mut().zip(x.iter().zip(&direction)).for_each(|(t, (xi, di))| *t = xi + step * di);
            let trial_value = sanitize(f(&trial, &mut trial_grad));
            evaluations += 1;
            if trial_value <= value + ARMIJO * step * slope {
                accepted = Some(trial_value);
                break;
            }
            step *= if trial_value.is_finite() {
                // Minimizer of the quadratic through f(0), f′(0) and f(step), kept in
                // [0.1, 0.5]·step.
                let quadratic = -slope * step / (2.0 * (trial_value - value - slope * step));
                (quadratic / step).clamp(0.1, 0.5)
            } else {
                0.1
            };
        }
        let Some(new_value) = accepted else { break };
        let s: Vec<f64> = trial.iter().zip(&x).map(|(t, xi)| t - xi).collect();
        let y: Vec<f64> = trial_grad.iter().zip(&grad).map(|(tg, g)| tg - g).collect();
        let sy = dot(&s, &y);
        if sy > 1e-10 * norm(&s) * norm(&y) {
            if history_s.len() == settings.memory {
                history_s.remove(0);
                history_y.remove(0);
            }
            history_s.push(s);
            history_y.push(y);
        }
        let decrease = value - new_value;
        x.copy_from_slice(&trial);
        grad.copy_from_slice(&trial_grad);
        value = new_value;
        if decrease <= settings.relative_decrease_tolerance * (1.0 + value.abs()) {
            converged = grad.iter().all(|g| g.abs() <= settings.gradient_tolerance);
            break;
        }
    }
    LbfgsResult { x, value, iterations, evaluations, converged }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_rosenbrock_minimum() {
        let rosenbrock = |x: &[f64], grad: &mut [f64]| {
            let (a, b) = (x[0], x[1]);
            grad[0] = -2.0 * (1.0 - a) - 400.0 * a * (b - a * a);
            grad[1] = 200.0 * (b - a * a);
            (1.0 - a).powi(2) + 100.0 * (b - a * a).powi(2)
        };
        let settings = LbfgsSettings { max_iterations: 500, ..LbfgsSettings::default() };
        let result = minimize(rosenbrock, &[-1.2, 1.0], &settings);
        assert!((result.x[0] - 1.0).abs() < 1e-5 && (result.x[1] - 1.0).abs() < 1e-5, "{result:?}");
        assert!(result.converged);
    }

    #[test]
    fn minimizes_an_ill_conditioned_quadratic_and_backs_away_from_nan() {
        // f = Σ c_i (x_i − i)², NaN for x_0 > 50 (the first step must not land there).
        let f = |x: &[f64], grad: &mut [f64]| {
            if x[0] > 50.0 {
                return f64::NAN;
            }
            let mut total = 0.0;
            for (i, (xi, g)) in x.iter().zip(grad.iter_mut()).enumerate() {
                let c = 10f64.powi(i as i32 - 2);
                *g = 2.0 * c * (xi - i as f64);
                total += c * (xi - i as f64).powi(2);
            }
            total
        };
        let result =
            minimize(f, &[0.0; 5], &LbfgsSettings { max_iterations: 200, ..LbfgsSettings::default() });
        for (i, xi) in result.x.iter().enumerate() {
            assert!((xi - i as f64).abs() < 1e-4, "{result:?}");
        }
    }
}
