//! The Cholesky factorization of K = k(X, X) + σ_n² I with a jitter fallback, and the
//! quantities every GP computation takes from it: log marginal likelihood, α = K⁻¹(y − m).
//!
//! faer's `cholesky_in_place` reports a non-positive pivot instead of producing NaNs; we then
//! reassemble K with a jitter j·(1 + σ_n²) added to its diagonal for j = 1e−10, 1e−9, …,
//! 1e−2 (the diagonal of K is 1 + σ_n² for our unit-amplitude kernels) and record which one
//! worked. Duplicated inputs with σ_n² = 0, or a learned noise driven to 0, need this; with
//! the default σ_n² = 1e−4 it never triggers. All buffers are allocated once, in
//! [`Factorization::new`].

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt;
use faer::linalg::triangular_solve::{solve_lower_triangular_in_place, solve_upper_triangular_in_place};
use faer::{Mat, Par};

/// Relative jitters tried, in order, after a plain factorization fails.
pub const JITTER_LADDER: [f64; 9] = [1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2];

/// ln(2π).
const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Reusable storage for factorizing an n × n kernel matrix and solving with it.
pub struct Factorization {
    /// K, then its Cholesky factor L in the lower triangle (the strict upper triangle is
    /// garbage and never read).
    matrix: Mat<f64>,
    /// One right-hand side: L⁻¹(y − m), then α.
    rhs: Mat<f64>,
    stack: MemBuffer,
    /// Jitter (absolute) of the last successful factorization.
    jitter: f64,
}

impl std::fmt::Debug for Factorization {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Factorization")
            .field("n", &self.n())
            .field("jitter", &self.jitter)
            .finish_non_exhaustive()
    }
}

impl Factorization {
    /// Buffers for n × n matrices.
    pub fn new(n: usize) -> Self {
        let params = Default::default();
        let req = StackReq::any_of(&[
            llt::factor::cholesky_in_place_scratch::<f64>(n, Par::Seq, params),
            llt::inverse::inverse_scratch::<f64>(n, Par::Seq),
        ]);
        Self { matrix: Mat::zeros(n, n), rhs: Mat::zeros(n, 1), stack: MemBuffer::new(req), jitter: 0.0 }
    }

    /// Matrix size n.
    pub fn n(&self) -> usize {
        self.matrix.nrows()
    }

    /// Assembles K with `assemble(matrix, diag_add)` (which must write the lower triangle and
    /// diagonal of k(X, X) + diag_add·I) and factorizes it, retrying with the jitter ladder.
    /// `noise` is the σ_n² the caller adds itself; it only scales the jitter. Returns the
    /// jitter used, or `None` if even the largest failed (NaN entries, for instance).
    pub fn factor(&mut self, noise: f64, mut assemble: impl FnMut(&mut Mat<f64>, f64)) -> Option<f64> {
        let diag_scale = 1.0 + noise;
        for jitter in std::iter::once(0.0).chain(JITTER_LADDER.iter().map(|j| j * diag_scale)) {
            assemble(&mut self.matrix, noise + jitter);
            let stack = MemStack::new(&mut self.stack);
            let factored = llt::factor::cholesky_in_place(
                self.matrix.as_mut(),
                Default::default(),
                Par::Seq,
                stack,
                Default::default(),
            );
            if factored.is_ok() {
                self.jitter = jitter;
                return Some(jitter);
            }
        }
        None
    }

    /// Jitter of the last successful factorization.
    pub fn jitter(&self) -> f64 {
        self.jitter
    }

    /// The Cholesky factor L (lower triangle only is meaningful).
    pub fn chol(&self) -> &Mat<f64> {
        &self.matrix
    }

    /// log N(y; m, K) = −½ rᵀK⁻¹r − ½ ln|K| − (n/2) ln 2π for the residual r = y − m, after a
    /// successful [`factor`](Self::factor). Leaves L⁻¹r in the right-hand side buffer.
    pub fn log_marginal_likelihood(&mut self, residual: &[f64]) -> f64 {
        let n = self.n();
        let rhs = self.rhs.col_as_slice_mut(0);
        rhs.copy_from_slice(residual);
        solve_lower_triangular_in_place(self.matrix.as_ref(), self.rhs.as_mut(), Par::Seq);
        let quad: f64 = self.rhs.col_as_slice(0).iter().map(|v| v * v).sum();
        let half_log_det: f64 = (0..n).map(|i| self.matrix[(i, i)].ln()).sum();
        -0.5 * quad - half_log_det - 0.5 * n as f64 * LN_2PI
    }

    /// α = K⁻¹r, after [`log_marginal_likelihood`](Self::log_marginal_likelihood) left L⁻¹r
    /// in place.
    pub fn alpha_into(&mut self, out: &mut [f64]) {
        solve_upper_triangular_in_place(self.matrix.as_ref().transpose(), self.rhs.as_mut(), Par::Seq);
        out.copy_from_slice(self.rhs.col_as_slice(0));
    }

    /// Writes the lower triangle (with diagonal) of K⁻¹ = L⁻ᵀL⁻¹ into `out` (n × n).
    pub fn inverse_into(&mut self, out: &mut Mat<f64>) {
        let stack = MemStack::new(&mut self.stack);
        llt::inverse::inverse(out.as_mut(), self.matrix.as_ref(), Par::Seq, stack);
    }

    /// Moves the factor out (for a fitted GP that keeps it).
    pub fn into_chol(self) -> Mat<f64> {
        self.matrix
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    /// A = [[4, 2, 0.6], [2, 3, 0.4], [0.6, 0.4, 2]] (positive definite).
    fn write_example(matrix: &mut Mat<f64>, diag_add: f64) {
        let a = [[4.0, 2.0, 0.6], [2.0, 3.0, 0.4], [0.6, 0.4, 2.0]];
        for b in 0..3 {
            for r in 0..3 {
                // Garbage above the diagonal: the factorization must not read it.
                matrix[(r, b)] =
                    if r >= b { a[r][b] + if r == b { diag_add } else { 0.0 } } else { f64::NAN };
            }
        }
    }

    #[test]
    fn likelihood_alpha_and_inverse_match_a_direct_computation() {
        let mut fact = Factorization::new(3);
        assert_eq!(fact.factor(0.0, write_example), Some(0.0));
        let residual = [1.0, -0.5, 0.25];
        let lml = fact.log_marginal_likelihood(&residual);
        // Direct: det and inverse by cofactors.
        let a = [[4.0, 2.0, 0.6], [2.0, 3.0, 0.4], [0.6, 0.4, 2.0]];
        let det = a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
            - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
            + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
        let cof = |r: usize, c: usize| {
            let rows: Vec<usize> = (0..3).filter(|&i| i != r).collect();
            let cols: Vec<usize> = (0..3).filter(|&j| j != c).collect();
            let minor = a[rows[0]][cols[0]] * a[rows[1]][cols[1]] - a[rows[0]][cols[1]] * a[rows[1]][cols[0]];
            if (r + c).is_multiple_of(2) {
                minor
            } else {
                -minor
            }
        };
        let inv = |r: usize, c: usize| cof(c, r) / det;
        let quad: f64 = (0..3)
            .flat_map(|r| (0..3).map(move |c| (r, c)))
            .map(|(r, c)| residual[r] * inv(r, c) * residual[c])
            .sum();
        let expected = -0.5 * quad - 0.5 * det.ln() - 1.5 * LN_2PI;
        assert_relative_eq!(lml, expected, epsilon = 1e-12);
        let mut alpha = [0.0; 3];
        fact.alpha_into(&mut alpha);
        for (r, &alpha_r) in alpha.iter().enumerate() {
            let want: f64 = (0..3).map(|c| inv(r, c) * residual[c]).sum();
            assert_relative_eq!(alpha_r, want, epsilon = 1e-12);
        }
        let mut inverse = Mat::zeros(3, 3);
        fact.inverse_into(&mut inverse);
        for c in 0..3 {
            for r in c..3 {
                assert_relative_eq!(inverse[(r, c)], inv(r, c), epsilon = 1e-12);
            }
        }
    }

    #[test]
    fn a_singular_matrix_is_factorized_with_jitter_and_an_indefinite_one_fails_cleanly() {
        let mut fact = Factorization::new(2);
        // [[1, 1], [1, 1]] is singular: needs jitter.
        let jitter = fact.factor(0.0, |m, add| {
            m[(0, 0)] = 1.0 + add;
            m[(1, 0)] = 1.0;
            m[(1, 1)] = 1.0 + add;
        });
        assert!(jitter.is_some_and(|j| j > 0.0 && j <= 1e-2), "jitter {jitter:?}");
        assert!(fact.log_marginal_likelihood(&[0.3, 0.2]).is_finite());
        // NaN never factorizes.
        assert_eq!(fact.factor(0.0, |m, _| m.fill(f64::NAN)), None);
    }
}
