//! Rover trajectory planning (docs/design.md §5.9–5.10): a B-spline path through via-points,
//! scored by the line integral of a state cost along it.
//!
//! Three domains share [`Rover`]:
//! - `rover4`, the paper's: 2 via-points on BBS's hill map (obstacles and slopes), start and
//!   goal forced, quadratic interpolating spline; minimize the cost.
//! - `rover4default`: the same on BBS's 30 small trees with no slopes (RUN's `rover4`).
//! - `rover60`, the original EBO rover: 30 via-points in `[−0.1, 1.1]²`, 113 trees, the
//!   least-squares cubic, miss costs for start and goal; maximize the reward 5 − cost.
//!
//! The fit follows FITPACK ([`spline`]), the state cost the original's half-open boxes
//! ([`map`]), and the integral numpy's trapezoid with pairwise summation, so values match the
//! original code to rounding.
//!
//! **Degenerate inputs.** Two consecutive equal points give a zero chord, which FITPACK
//! refuses (`ier = 10`, scipy raises `ValueError`, and the authors' runner returned `None`).
//! It is not rare: the first Sobol point (0.5, 0.5, 0.5, 0.5) puts both rover4 via-points at
//! one spot. robopt defines the value instead:
//! - interpolating fits (rover4, rover4default) merge repeated consecutive points and fit the
//!   rest, with the degree lowered to `m − 1` if fewer than `k + 1` points remain;
//! - least-squares fits (rover60) keep the repeats as data (the least-squares cubic is well
//!   defined and is the limit of nearby inputs) and lower the degree only if fewer than 4
//!   distinct parameters remain; if all points coincide the path is that single point.

pub mod map;
pub mod spline;

use crate::evaluator::{check_point, finite_value, EvalError, Evaluator, Goal, Parameter};
use map::{CostMap, HalfOpenBox, PixelMap};
use rand_distr::{Distribution, Normal};
use spline::{chord_length_parameters, fit_coefficients, interpolation_knots, Point, Spline};

/// Number of trajectory samples for the line integral (`linspace(0, 1, 1000)`).
const N_SAMPLES: usize = 1000;
/// Standard deviation of the jitter the original adds to every raw parameter.
const JITTER_SIGMA: f64 = 1e-4;

/// How the spline is fitted to the via-points.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fit {
    /// `splprep(k, s = 0)`: interpolation, knots at midpoints for even k.
    Interpolate { degree: usize },
    /// `splprep(k = 3)` with scipy's default smoothing, which for rover60 is always the
    /// least-squares polynomial of degree `degree` (proof in docs/design.md §5.10).
    LeastSquaresPolynomial { degree: usize },
}

/// One rover domain: map, endpoints, fit and how raw parameters are formed.
#[derive(Debug)]
pub struct Rover {
    name: &'static str,
    description: &'static str,
    parameters: Vec<Parameter>,
    map: CostMap,
    start: Point,
    goal: Point,
    /// Start and goal are prepended/appended as data and overwrite the end coefficients;
    /// otherwise miss costs 10·‖·‖₁ are added.
    forced_endpoints: bool,
    fit: Fit,
    /// Raw parameter p = x·(high − low) + low.
    raw_low: f64,
    raw_high: f64,
    goal_direction: Goal,
}

/// Embedded hill map (decoded `hill_map.png`).
const HILL_MAP_GRID: &str = include_str!("../../data/hill_map_grid.txt");
/// Embedded tree centres of EBO `create_cost_large` (113 squares, half-size 0.025).
const LARGE_TREES: &str = include_str!("../../data/rover60_trees.json");
/// Embedded tree centres of `create_cost_small` (30 squares, half-size 0.05).
const SMALL_TREES: &str = include_str!("../../data/rover_small_trees.json");

/// The tree file format: centres and the half side of every square.
#[derive(serde::Deserialize)]
struct TreeFile {
    half_size: f64,
    centers: Vec<Point>,
}

/// Squares of a tree file.
fn tree_boxes(json: &str) -> Result<Vec<HalfOpenBox>, String> {
    let trees: TreeFile = serde_json::from_str(json).map_err(|e| e.to_string())?;
    Ok(trees.centers.into_iter().map(|centre| HalfOpenBox::square(centre, trees.half_size)).collect())
}

/// Names `p1_x, p1_y, p2_x, …` for `n_points` via-points on `[0, 1]`.
fn via_point_parameters(n_points: usize, width: usize) -> Vec<Parameter> {
    (0..n_points)
        .flat_map(|i| {
            ["x", "y"]
                .map(|axis| Parameter::new(format!("p{:0width$}_{axis}", i + 1, width = width), 0.0, 1.0))
        })
        .collect()
}

impl Rover {
    /// The paper's 4-D rover on the hill map (BBS `RoverProblem(2, k=2, s=0.0,
    /// extra_domain=0.0, img_map=hill_map.png)`); cost to minimize.
    pub fn rover4() -> Result<Rover, EvalError> {
        let map =
            PixelMap::parse(HILL_MAP_GRID).map_err(|e| EvalError::Config(format!("hill map: {}", e.0)))?;
        Ok(Rover {
            name: "rover4",
            description: "rover path cost on the hill map (20 obstacle/OOB, +1 slope, 0.05 per unit length), 2 via-points; minimize; best known 0.069 (narrow), 0.239 (safe)",
            map: CostMap::with_pixel_map(map),
            ..Rover::four_dimensional()
        })
    }

    /// RUN's `rover4`: the 4-D rover on BBS's 30 small trees, no slopes; cost to minimize.
    pub fn rover4default() -> Result<Rover, EvalError> {
        let boxes = tree_boxes(SMALL_TREES).map_err(|e| EvalError::Config(format!("small trees: {e}")))?;
        Ok(Rover {
            name: "rover4default",
            description: "rover path cost among 30 small trees (20 obstacle/OOB, 0.05 per unit length), 2 via-points; minimize",
            map: CostMap::with_boxes(boxes),
            ..Rover::four_dimensional()
        })
    }

    /// The original 60-D EBO rover (`create_large_domain`, `main()`): reward 5 − cost to
    /// maximize.
    pub fn rover60() -> Result<Rover, EvalError> {
        let boxes = tree_boxes(LARGE_TREES).map_err(|e| EvalError::Config(format!("large trees: {e}")))?;
        Ok(Rover {
            name: "rover60",
            description: "EBO 60-D rover reward 5 - cost (113 trees, least-squares cubic, L1 miss costs); maximize; reward <= 5",
            parameters: via_point_parameters(30, 2),
            map: CostMap::with_boxes(boxes),
            start: [0.05, 0.05],
            goal: [0.95, 0.95],
            forced_endpoints: false,
            fit: Fit::LeastSquaresPolynomial { degree: 3 },
            raw_low: -0.1,
            raw_high: 1.1,
            goal_direction: Goal::Maximize,
        })
    }

    /// Shared settings of rover4 and rover4default (map filled in by the caller).
    fn four_dimensional() -> Rover {
        Rover {
            name: "",
            description: "",
            parameters: via_point_parameters(2, 1),
            map: CostMap::with_boxes(Vec::new()),
            start: [0.05, 0.05],
            goal: [0.6, 0.9],
            forced_endpoints: true,
            fit: Fit::Interpolate { degree: 2 },
            raw_low: 0.0,
            raw_high: 1.0,
            goal_direction: Goal::Minimize,
        }
    }

    /// The value with the original's jitter given explicitly (one draw per raw parameter),
    /// for checking against the reference `f_jitter`. `evaluate` is this with zero jitter.
    pub fn evaluate_with_jitter(&self, x: &[f64], jitter: &[f64]) -> Result<f64, EvalError> {
        check_point(self.name, self.parameters.len(), x)?;
        check_point(self.name, self.parameters.len(), jitter)?;
        // NormalizedInputFn: p = x·(high − low) + low; then set_params adds the jitter.
        let raw: Vec<f64> = x
            .iter()
            .zip(jitter)
            .map(|(&xi, &ji)| xi * (self.raw_high - self.raw_low) + self.raw_low + ji)
            .collect();
        let via_points: Vec<Point> = raw.chunks_exact(2).map(|pair| [pair[0], pair[1]]).collect();
        let cost = self.path_cost(&via_points);
        let value = match self.goal_direction {
            Goal::Minimize => cost,
            Goal::Maximize => -cost + 5.0,
        };
        finite_value(self.name, value)
    }

    /// The fitted trajectory through `via_points`, given in raw coordinates (for rover60
    /// p = x·1.2 − 0.1), with start and goal added if forced.
    pub fn trajectory(&self, via_points: &[Point]) -> Spline {
        let mut points = Vec::with_capacity(via_points.len() + 2);
        if self.forced_endpoints {
            points.push(self.start);
        }
        points.extend_from_slice(via_points);
        if self.forced_endpoints {
            points.push(self.goal);
        }
        let mut spline = match self.fit {
            Fit::Interpolate { degree } => interpolate(&points, degree),
            Fit::LeastSquaresPolynomial { degree } => least_squares_polynomial(&points, degree),
        };
        if self.forced_endpoints {
            let last = spline.coefficients.len() - 1;
            spline.coefficients[0] = self.start;
            spline.coefficients[last] = self.goal;
        }
        spline
    }

    /// Trapezoid line integral of the state cost along 1000 samples of the trajectory, plus
    /// the miss costs when the endpoints are not forced (EBO `estimate_cost`).
    fn path_cost(&self, via_points: &[Point]) -> f64 {
        let spline = self.trajectory(via_points);
        // numpy linspace(0, 1, 1000): j·step, and the last sample exactly 1.
        let step = 1.0 / (N_SAMPLES as f64 - 1.0);
        let samples: Vec<Point> = (0..N_SAMPLES)
            .map(|j| spline.evaluate(if j == N_SAMPLES - 1 { 1.0 } else { j as f64 * step }))
            .collect();
        let costs: Vec<f64> = samples.iter().map(|&p| self.map.state_cost(p)).collect();
        let segment_costs: Vec<f64> = (0..N_SAMPLES - 1)
            .map(|j| {
                let average = 0.5 * (costs[j] + costs[j + 1]);
                let dx = samples[j + 1][0] - samples[j][0];
                let dy = samples[j + 1][1] - samples[j][1];
                (dx * dx + dy * dy).sqrt() * average
            })
            .collect();
        let mut total = pairwise_sum(&segment_costs);
        if !self.forced_endpoints {
            total += l1_miss_cost(samples[0], self.start);
            total += l1_miss_cost(samples[N_SAMPLES - 1], self.goal);
        }
        total
    }
}

/// EBO's `l2cost` (despite its name an L1 distance): 10·‖p − target‖₁.
fn l1_miss_cost(p: Point, target: Point) -> f64 {
    10.0 * ((p[0] - target[0]).abs() + (p[1] - target[1]).abs())
}

/// numpy's pairwise summation of a contiguous float64 array (`pairwise_sum_DOUBLE`): blocks
/// of at most 128 summed with 8 accumulators, larger arrays split in halves rounded to a
/// multiple of 8. Used so the integral rounds like the original's `np.sum`.
pub fn pairwise_sum(values: &[f64]) -> f64 {
    let n = values.len();
    if n < 8 {
        let mut sum = 0.0;
        for &value in values {
            sum += value;
        }
        sum
    } else if n <= 128 {
        let mut accumulators = [0.0; 8];
        accumulators.copy_from_slice(&values[..8]);
        let unrolled_end = n - n % 8;
        for block in values[8..unrolled_end].chunks_exact(8) {
            for (accumulator, &value) in accumulators.iter_mut().zip(block) {
                *accumulator += value;
            }
        }
        let r = accumulators;
        let mut sum = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for &value in &values[unrolled_end..] {
            sum += value;
        }
        sum
    } else {
        let mut half = n / 2;
        half -= half % 8;
        pairwise_sum(&values[..half]) + pairwise_sum(&values[half..])
    }
}

/// The constant "spline" at one point, for a path whose points all coincide.
fn constant_path(point: Point) -> Spline {
    Spline { knots: vec![0.0, 1.0], degree: 0, coefficients: vec![point] }
}

/// The interpolating spline of degree `degree` through `points` (`splprep(k, s=0)`), with
/// repeated consecutive points merged (see the module docs).
fn interpolate(points: &[Point], degree: usize) -> Spline {
    let mut distinct: Vec<Point> = Vec::with_capacity(points.len());
    for &point in points {
        // A zero chord as FITPACK computes it (Σ squared differences, so also an underflow).
        let repeats_previous = distinct.last().is_some_and(|previous| {
            (point[0] - previous[0]).powi(2) + (point[1] - previous[1]).powi(2) == 0.0
        });
        if !repeats_previous {
            distinct.push(point);
        }
    }
    let Some(parameters) = chord_length_parameters(&distinct) else {
        return constant_path(points[0]);
    };
    let degree = degree.min(distinct.len() - 1);
    let knots = interpolation_knots(&parameters, degree);
    match fit_coefficients(&parameters, &distinct, &knots, degree) {
        Ok(coefficients) => Spline { knots, degree, coefficients },
        // Strictly increasing parameters make interpolation nonsingular (Schoenberg–Whitney);
        // only a near-overflow could land here, and a straight polyline is the fallback.
        Err(_) => Spline { knots: interpolation_knots(&parameters, 1), degree: 1, coefficients: distinct },
    }
}

/// The least-squares polynomial (Bézier knots) of degree `degree` through `points` at their
/// chord-length parameters, with the degree lowered while the system is singular.
fn least_squares_polynomial(points: &[Point], degree: usize) -> Spline {
    let Some(parameters) = chord_length_parameters(points) else {
        return constant_path(points[0]);
    };
    let n_distinct = 1 + parameters.windows(2).filter(|pair| pair[0] < pair[1]).count();
    let mut degree = degree.min(n_distinct - 1);
    loop {
        let knots: Vec<f64> =
            std::iter::repeat_n(0.0, degree + 1).chain(std::iter::repeat_n(1.0, degree + 1)).collect();
        match fit_coefficients(&parameters, points, &knots, degree) {
            Ok(coefficients) => return Spline { knots, degree, coefficients },
            Err(_) if degree > 0 => degree -= 1,
            // Degree 0 is the mean of the points; its system is never singular.
            Err(_) => return constant_path(points[0]),
        }
    }
}

impl Evaluator for Rover {
    fn name(&self) -> &str {
        self.name
    }
    fn description(&self) -> &str {
        self.description
    }
    fn parameters(&self) -> &[Parameter] {
        &self.parameters
    }
    fn goal(&self) -> Goal {
        self.goal_direction
    }
    fn evaluate(&self, x: &[f64]) -> Result<f64, EvalError> {
        self.evaluate_with_jitter(x, &vec![0.0; x.len()])
    }
    /// The original adds N(0, (10⁻⁴)²) to every raw parameter before fitting
    /// (`RoverDomain.set_params`); the value jumps where that moves the path across an edge.
    fn is_stochastic(&self) -> bool {
        true
    }
    fn evaluate_noisy(&self, x: &[f64], rng: &mut dyn rand::RngCore) -> Result<f64, EvalError> {
        let normal = Normal::new(0.0, JITTER_SIGMA).map_err(|e| EvalError::Config(e.to_string()))?;
        let jitter: Vec<f64> = x.iter().map(|_| normal.sample(rng)).collect();
        self.evaluate_with_jitter(x, &jitter)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn pairwise_sum_equals_the_exact_sum_on_integers_and_splits_like_numpy() {
        let values: Vec<f64> = (1..=999).map(f64::from).collect();
        assert_eq!(pairwise_sum(&values), 999.0 * 1000.0 / 2.0);
        // 0.1 added 999 times: pairwise rounding differs from the naive loop's.
        let tenths = vec![0.1; 999];
        let naive: f64 = tenths.iter().fold(0.0, |sum, v| sum + v);
        assert_relative_eq!(pairwise_sum(&tenths), 99.9, max_relative = 1e-14);
        assert!((pairwise_sum(&tenths) - 99.9).abs() <= (naive - 99.9).abs());
    }

    #[test]
    fn bbs_main_example_costs_what_the_spec_quotes() {
        let rover = Rover::rover4().unwrap();
        let cost = rover.evaluate(&[0.2652, 0.4407, 0.1450, 0.5485]).unwrap();
        assert_relative_eq!(cost, 0.2392, epsilon = 5e-5);
        // The narrow route of docs/design.md §5.10 (cost 0.069 at its unrounded optimum) is so
        // unstable that its 3-decimal rounding costs 0.099; it still beats the safe route.
        let narrow = rover.evaluate(&[0.548, 0.219, 0.794, 0.654]).unwrap();
        assert!(narrow > 0.069 - 1e-3 && narrow < cost, "narrow route costs {narrow}");
    }

    #[test]
    fn forced_trajectory_starts_and_ends_at_start_and_goal() {
        let rover = Rover::rover4().unwrap();
        let spline = rover.trajectory(&[[0.3, 0.7], [0.8, 0.2]]);
        assert_eq!(spline.evaluate(0.0), [0.05, 0.05]);
        assert_eq!(spline.evaluate(1.0), [0.6, 0.9]);
        assert_eq!(spline.knots.len(), 7);
    }

    #[test]
    fn repeated_via_points_get_the_path_through_the_merged_point() {
        let rover = Rover::rover4().unwrap();
        // Both via-points at the first Sobol point: one via-point, a quadratic through 3 points.
        let merged = rover.evaluate(&[0.5, 0.5, 0.5, 0.5]).unwrap();
        let spline = rover.trajectory(&[[0.5, 0.5], [0.5, 0.5]]);
        assert_eq!(spline.degree, 2);
        assert_eq!(spline.knots, vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
        let u1 = 0.45_f64.hypot(0.45) / (0.45_f64.hypot(0.45) + 0.1_f64.hypot(0.4));
        let through = spline.evaluate(u1);
        assert_relative_eq!(through[0], 0.5, epsilon = 1e-12);
        assert_relative_eq!(through[1], 0.5, epsilon = 1e-12);
        assert!(merged.is_finite() && merged > 0.0);
        // A via-point on the start, and one on the goal: finite, and the path still ends right.
        for x in [[0.05, 0.05, 0.3, 0.3], [0.3, 0.3, 0.6, 0.9], [0.05, 0.05, 0.6, 0.9]] {
            let value = rover.evaluate(&x).unwrap();
            assert!(value.is_finite(), "{x:?} gave {value}");
        }
        let straight = rover.trajectory(&[[0.05, 0.05], [0.6, 0.9]]);
        assert_eq!(straight.degree, 1, "start, goal only: a straight line");
        let midpoint = straight.evaluate(0.5);
        assert_relative_eq!(midpoint[0], 0.325, epsilon = 1e-15);
        assert_relative_eq!(midpoint[1], 0.475, epsilon = 1e-15);
    }

    #[test]
    fn rover60_all_points_equal_is_a_single_point_paying_miss_costs() {
        let rover = Rover::rover60().unwrap();
        // x = 0.5 everywhere puts all 30 points at p = 0.5·1.2 − 0.1 = 0.5 (up to rounding).
        let value = rover.evaluate(&[0.5; 60]).unwrap();
        let p = 0.5 * (1.1 - (-0.1)) + (-0.1);
        let expected = 5.0 - (10.0 * 2.0 * (p - 0.05) + 10.0 * 2.0 * (0.95 - p));
        assert_relative_eq!(value, expected, epsilon = 1e-12);
        // Only two distinct locations: a straight least-squares line, still finite.
        let mut x = vec![0.25; 60];
        for xi in x.iter_mut().skip(30) {
            *xi = 0.75;
        }
        let spline = rover.trajectory(
            &x.chunks(2).map(|pair| [pair[0] * 1.2 - 0.1, pair[1] * 1.2 - 0.1]).collect::<Vec<_>>(),
        );
        assert_eq!(spline.degree, 1);
        assert!(rover.evaluate(&x).unwrap().is_finite());
    }

    #[test]
    fn rover_rejects_wrong_length_and_nan() {
        let rover = Rover::rover4().unwrap();
        assert!(matches!(rover.evaluate(&[0.1; 3]), Err(EvalError::DimensionMismatch { .. })));
        assert!(matches!(
            rover.evaluate(&[0.1, f64::NAN, 0.2, 0.3]),
            Err(EvalError::NonFinite { index: 1, .. })
        ));
        // Far out of the box is still a finite (large) cost, not a panic.
        let far = rover.evaluate(&[1e6, -1e6, 3.0, -7.0]).unwrap();
        assert!(far.is_finite() && far > 20.0);
    }
}
