//! The parametric B-spline machinery of scipy's `splprep`/`splev` as the rover uses it,
//! following FITPACK (Dierckx) step by step so the sampled trajectory agrees with the
//! original to rounding (docs/design.md §5.9–5.10):
//!
//! - [`chord_length_parameters`]: FITPACK `parcur` with `ipar = 0`;
//! - [`interpolation_knots`]: `fppara`'s knots for `s = 0` (midpoints for even degree);
//! - [`fit_coefficients`]: `fppara`'s least-squares solve for fixed knots by Givens rotations
//!   (`fpgivs`, `fprota`) and back substitution (`fpback`); with `n = m + k + 1` knots this is
//!   the interpolating spline, with the Bézier knots the least-squares polynomial;
//! - [`Spline::evaluate`]: `splev` (knot search, `fpbspl` Cox–de Boor, `sp += c·h`).
//!
//! Points are 2-D; all arithmetic is f64 in FITPACK's operation order.

/// A 2-D point of a rover trajectory.
pub type Point = [f64; 2];

/// Why no spline exists for some data: FITPACK's `ier = 10` cases.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SplineError {
    /// The chord-length parameters are not strictly increasing (repeated consecutive points).
    RepeatedPoints,
    /// The least-squares system is singular (fewer distinct parameters than coefficients).
    Singular,
}

/// Chord-length parameters u₀ = 0, u_i = u_{i−1} + ‖P_i − P_{i−1}‖₂, divided by the total,
/// with u_{m−1} = 1 exactly (FITPACK `parcur`, `ipar = 0`). Returns `None` when the total
/// length is zero (every point equal).
pub fn chord_length_parameters(points: &[Point]) -> Option<Vec<f64>> {
    let mut parameters = Vec::with_capacity(points.len());
    parameters.push(0.0);
    for pair in points.windows(2) {
        // dist = Σ_j (x(i2) − x(i1))², in coordinate order, then sqrt.
        let mut squared = 0.0;
        for (previous, next) in pair[0].iter().zip(&pair[1]) {
            squared += (next - previous).powi(2);
        }
        let previous = parameters[parameters.len() - 1];
        parameters.push(previous + squared.sqrt());
    }
    let total = *parameters.last()?;
    if total <= 0.0 || points.len() < 2 {
        return None;
    }
    let last = parameters.len() - 1;
    for parameter in &mut parameters[1..last] {
        *parameter /= total;
    }
    parameters[last] = 1.0;
    Some(parameters)
}

/// True when `parameters` is strictly increasing, the condition FITPACK checks before a fit.
pub fn strictly_increasing(parameters: &[f64]) -> bool {
    parameters.windows(2).all(|pair| pair[0] < pair[1])
}

/// Knots of the interpolating spline of degree `degree` through data at `parameters` on
/// `[0, 1]` (FITPACK `fppara` with `s = 0`): `degree + 1` boundary knots at each end and
/// `m − degree − 1` interior knots, at the data for odd degree and at midpoints
/// `(u_j + u_{j−1})·½` for even degree.
#[allow(clippy::needless_range_loop)] // The indices are FITPACK's, shifted to 0-based.
pub fn interpolation_knots(parameters: &[f64], degree: usize) -> Vec<f64> {
    let m = parameters.len();
    let n = m + degree + 1;
    let mut knots = vec![0.0; n];
    for knot in &mut knots[n - degree - 1..] {
        *knot = 1.0;
    }
    // FITPACK (1-based) fills t(k+2), t(k+3), … from u(k/2 + 2), u(k/2 + 3), …; 0-based,
    // interior knot i = k+1 .. n−k−2 takes data index j = i − k + k/2.
    let half = degree / 2;
    for i in degree + 1..n - degree - 1 {
        let j = i + half - degree;
        knots[i] = if degree % 2 == 1 { parameters[j] } else { (parameters[j] + parameters[j - 1]) * 0.5 };
    }
    knots
}

/// A parametric 2-D B-spline: knots, degree and one coefficient per basis function.
#[derive(Debug, Clone, PartialEq)]
pub struct Spline {
    /// Knot vector, `coefficients.len() + degree + 1` values, nondecreasing.
    pub knots: Vec<f64>,
    /// Spline degree k.
    pub degree: usize,
    /// Control points, one per basis function.
    pub coefficients: Vec<Point>,
}

/// The k + 1 B-splines of degree `degree` that are nonzero at `x` in the knot interval
/// `knots[l] ≤ x < knots[l + 1]` (FITPACK `fpbspl`, 0-based `l`), written into `h[..=degree]`.
fn nonzero_basis(knots: &[f64], degree: usize, x: f64, l: usize, h: &mut [f64; 4]) {
    let mut previous = [0.0; 4];
    h[0] = 1.0;
    for j in 1..=degree {
        previous[..j].copy_from_slice(&h[..j]);
        h[0] = 0.0;
        for i in 1..=j {
            // FITPACK 1-based: li = l + i, lj = li − j with l the 1-based interval.
            let li = l + i;
            let lj = li - j;
            if knots[li] == knots[lj] {
                h[i] = 0.0;
                continue;
            }
            let f = previous[i - 1] / (knots[li] - knots[lj]);
            h[i - 1] += f * (knots[li] - x);
            h[i] = f * (x - knots[lj]);
        }
    }
}

/// Index `l` (0-based) of the knot interval holding `x`, as `splev` and `fppara` search it:
/// `knots[l] ≤ x < knots[l+1]` clamped to `[degree, n − degree − 2]`, so the right end of the
/// domain falls in the last interval.
fn knot_interval(knots: &[f64], degree: usize, x: f64) -> usize {
    let first = degree;
    let last = knots.len() - degree - 2;
    let mut l = first;
    while l < last && x >= knots[l + 1] {
        l += 1;
    }
    l
}

/// Least-squares coefficients of the spline with the given `knots` and `degree` through
/// `points` at `parameters`, unit weights (FITPACK `fppara`'s fixed-knot solve: each data row
/// rotated into an upper-triangular band by Givens rotations, then back substitution).
///
/// With `n = m + k + 1` knots from [`interpolation_knots`] this interpolates; with the Bézier
/// knots `{0,…,0,1,…,1}` it is the least-squares polynomial. Duplicate parameters are allowed
/// as data; a rank-deficient system is [`SplineError::Singular`].
pub fn fit_coefficients(
    parameters: &[f64],
    points: &[Point],
    knots: &[f64],
    degree: usize,
) -> Result<Vec<Point>, SplineError> {
    let n_coefficients = knots.len() - degree - 1;
    let band = degree + 1;
    // a(j, 1..=band): row j of the triangle, a[j][0] its diagonal; z: rotated right-hand sides.
    let mut triangle = vec![[0.0f64; 4]; n_coefficients];
    let mut rhs = vec![[0.0f64; 2]; n_coefficients];
    let mut h = [0.0; 4];
    for (&u, point) in parameters.iter().zip(points) {
        let l = knot_interval(knots, degree, u);
        nonzero_basis(knots, degree, u, l, &mut h);
        let mut xi = *point;
        // Rotate the row (h at columns l−k .. l) into the triangle.
        for i in 0..band {
            let j = l - degree + i;
            let pivot = h[i];
            if pivot == 0.0 {
                continue;
            }
            let (cos, sin) = givens(pivot, &mut triangle[j][0]);
            for axis in 0..2 {
                rotate(cos, sin, &mut xi[axis], &mut rhs[j][axis]);
            }
            if i + 1 == band {
                break;
            }
            for (offset, i1) in (i + 1..band).enumerate() {
                rotate(cos, sin, &mut h[i1], &mut triangle[j][offset + 1]);
            }
        }
    }
    back_substitute(&triangle, &rhs, band)
}

/// FITPACK `fpgivs`: the rotation that zeroes `pivot` against the diagonal `ww`, which
/// becomes the new diagonal dd = √(pivot² + ww²) computed without overflow.
fn givens(pivot: f64, ww: &mut f64) -> (f64, f64) {
    let store = pivot.abs();
    let dd = if store >= *ww {
        store * (1.0 + (*ww / pivot).powi(2)).sqrt()
    } else {
        *ww * (1.0 + (pivot / *ww).powi(2)).sqrt()
    };
    let cos = *ww / dd;
    let sin = pivot / dd;
    *ww = dd;
    (cos, sin)
}

/// FITPACK `fprota`: applies the rotation to the pair (a, b).
fn rotate(cos: f64, sin: f64, a: &mut f64, b: &mut f64) {
    let stor1 = *a;
    let stor2 = *b;
    *b = cos * stor2 + sin * stor1;
    *a = cos * stor1 - sin * stor2;
}

/// FITPACK `fpback`: solves the banded upper-triangular system `a·c = z` (bandwidth `band`).
fn back_substitute(triangle: &[[f64; 4]], rhs: &[[f64; 2]], band: usize) -> Result<Vec<Point>, SplineError> {
    let n = triangle.len();
    // A rank-deficient system leaves a diagonal at zero, or at rounding level when duplicate
    // rows were rotated in; dividing by it would give NaN or garbage instead of a curve.
    let largest = triangle.iter().map(|row| row[0]).fold(0.0, f64::max);
    if !largest.is_finite() || triangle.iter().any(|row| row[0].is_nan() || row[0] <= 1e-12 * largest) {
        return Err(SplineError::Singular);
    }
    let mut coefficients = vec![[0.0; 2]; n];
    for axis in 0..2 {
        coefficients[n - 1][axis] = rhs[n - 1][axis] / triangle[n - 1][0];
        for i in (0..n - 1).rev() {
            let mut store = rhs[i][axis];
            let reach = (band - 1).min(n - 1 - i);
            for l in 1..=reach {
                store -= coefficients[i + l][axis] * triangle[i][l];
            }
            coefficients[i][axis] = store / triangle[i][0];
        }
    }
    Ok(coefficients)
}

impl Spline {
    /// s(x) (FITPACK `splev`, no extrapolation needed: x ∈ [0, 1]).
    pub fn evaluate(&self, x: f64) -> Point {
        let l = knot_interval(&self.knots, self.degree, x);
        let mut h = [0.0; 4];
        nonzero_basis(&self.knots, self.degree, x, l, &mut h);
        let mut value = [0.0; 2];
        for (axis, coordinate) in value.iter_mut().enumerate() {
            let mut sp = 0.0;
            for (j, basis) in h.iter().enumerate().take(self.degree + 1) {
                sp += self.coefficients[l - self.degree + j][axis] * basis;
            }
            *coordinate = sp;
        }
        value
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn chord_length_parameters_are_normalized_cumulative_distances() {
        let u = chord_length_parameters(&[[0.0, 0.0], [3.0, 4.0], [3.0, 4.0 + 5.0]]).unwrap();
        assert_eq!(u, vec![0.0, 0.5, 1.0]);
        assert_eq!(chord_length_parameters(&[[0.2, 0.2], [0.2, 0.2]]), None);
        assert!(!strictly_increasing(
            &chord_length_parameters(&[[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]]).unwrap()
        ));
    }

    #[test]
    fn quadratic_interpolation_knots_sit_at_midpoints() {
        let knots = interpolation_knots(&[0.0, 0.2, 0.6, 1.0], 2);
        assert_eq!(knots, vec![0.0, 0.0, 0.0, 0.4, 1.0, 1.0, 1.0]);
        // Cubic, odd degree: interior knots at the data (FITPACK t(i) = u(i − k2)).
        let knots = interpolation_knots(&[0.0, 0.1, 0.3, 0.6, 1.0], 3);
        assert_eq!(knots, vec![0.0, 0.0, 0.0, 0.0, 0.3, 1.0, 1.0, 1.0, 1.0]);
    }

    #[test]
    fn interpolating_spline_passes_through_its_data() {
        let points = [[0.05, 0.05], [0.3, 0.8], [0.7, 0.2], [0.6, 0.9]];
        let u = chord_length_parameters(&points).unwrap();
        let knots = interpolation_knots(&u, 2);
        let spline =
            Spline { coefficients: fit_coefficients(&u, &points, &knots, 2).unwrap(), knots, degree: 2 };
        for (&ui, point) in u.iter().zip(&points) {
            let value = spline.evaluate(ui);
            assert_relative_eq!(value[0], point[0], epsilon = 1e-14);
            assert_relative_eq!(value[1], point[1], epsilon = 1e-14);
        }
    }

    #[test]
    fn bezier_least_squares_reproduces_a_cubic_exactly_and_matches_normal_equations() {
        // Data on an exact cubic curve: the least-squares cubic is that curve.
        let curve = |u: f64| [1.0 + 2.0 * u - 3.0 * u * u + 0.5 * u.powi(3), -u + u.powi(3)];
        let parameters: Vec<f64> = (0..9).map(|i| (i as f64 / 8.0).powf(1.3)).collect();
        let points: Vec<Point> = parameters.iter().map(|&u| curve(u)).collect();
        let knots = vec![0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0];
        let spline = Spline {
            coefficients: fit_coefficients(&parameters, &points, &knots, 3).unwrap(),
            knots,
            degree: 3,
        };
        for x in [0.0, 0.17, 0.5, 0.93, 1.0] {
            let (value, expected) = (spline.evaluate(x), curve(x));
            assert_relative_eq!(value[0], expected[0], epsilon = 1e-12);
            assert_relative_eq!(value[1], expected[1], epsilon = 1e-12);
        }
    }

    #[test]
    fn least_squares_with_too_few_distinct_parameters_is_singular_not_nan() {
        let parameters = [0.0, 0.0, 1.0, 1.0];
        let points = [[0.0, 0.0], [0.0, 0.0], [1.0, 1.0], [1.0, 1.0]];
        let knots = [0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0];
        assert_eq!(fit_coefficients(&parameters, &points, &knots, 3), Err(SplineError::Singular));
    }

    #[test]
    fn basis_functions_form_a_partition_of_unity() {
        let knots = [0.0, 0.0, 0.0, 0.37, 1.0, 1.0, 1.0];
        for x in [0.0, 0.2, 0.37, 0.8, 1.0] {
            let l = knot_interval(&knots, 2, x);
            let mut h = [0.0; 4];
            nonzero_basis(&knots, 2, x, l, &mut h);
            assert_relative_eq!(h[..3].iter().sum::<f64>(), 1.0, epsilon = 1e-15);
            assert!(h[..3].iter().all(|&b| b >= 0.0));
        }
        assert_eq!(knot_interval(&knots, 2, 1.0), 3, "right end belongs to the last interval");
        assert_eq!(knot_interval(&knots, 2, 0.37), 3);
        assert_eq!(knot_interval(&knots, 2, 0.3699), 2);
    }
}
