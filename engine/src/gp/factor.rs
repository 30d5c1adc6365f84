//! The Cholesky factorization of K = k(X, X) + σ_n² I with a jitter fallback, and the
//! quantities every GP computation takes from it: log marginal likelihood, α = K⁻¹(y − m).
//!
//! The factorization is our blocked [`cholesky_lower_in_place`] or faer's `cholesky_in_place`,
//! whichever is faster for the matrix size on this CPU ([`faer_factorizes`]); both give the
//! same results to rounding (tested below). Either reports a non-positive pivot instead of
//! producing NaNs; we then
//! reassemble K with a jitter j·(1 + σ_n²) added to its diagonal for j = 1e−10, 1e−9, …,
//! 1e−2 (the diagonal of K is 1 + σ_n² for our unit-amplitude kernels) and record which one
//! worked. Duplicated inputs with σ_n² = 0, or a learned noise driven to 0, need this; with
//! the default σ_n² = 1e−4 it never triggers. All buffers are allocated once, in
//! [`Factorization::new`].
//!
//! The residual r rides along as an extra row: factorizing [[K, ·], [rᵀ, c]] (c huge) gives
//! L (the leading block) and, as its last row, (L⁻¹r)ᵀ, so the log marginal likelihood needs
//! no separate triangular solve: the hyperparameter samplers evaluate it ~10⁴ times per fit.
//!
//! Every matrix that faer's kernels work on (the solves, the inverse, the stored factor) is
//! made by [`zeroed_matrix`], never by `Mat::zeros` alone: see there for the 5× slowdown
//! that prevents. The augmented matrix lives in a plain zeroed `Vec` with ≥ 7 padding rows.

use super::cholesky::cholesky_lower_in_place;
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt;
use faer::linalg::triangular_solve::solve_upper_triangular_in_place;
use faer::{Mat, MatMut, MatRef, Par};

/// From this augmented size on, faer's Cholesky beats ours on a CPU without AVX-512.
/// Measured on a 2-core AMD EPYC with AVX2 only (`ROBOPT_BREAKDOWN_ONLY=cholesky cargo bench
/// -p robopt-engine --bench breakdown`, µs, ours / faer): n = 51 6.3 / 8.1, 76 16.6 / 13.7,
/// 101 36–50 / 27–29, 201 251 / 133, 301 824–859 / 410–432. Ours was tuned on AVX-512, where
/// it measured 15 against faer's 21 µs at n = 101, so there it stays at every size.
pub const FAER_CHOLESKY_FROM: usize = 64;

/// Whether an augmented matrix of `size` rows is factorized by faer rather than by our
/// [`cholesky_lower_in_place`] (see [`FAER_CHOLESKY_FROM`]).
pub fn faer_factorizes(size: usize) -> bool {
    size >= FAER_CHOLESKY_FROM && !has_avx512()
}

fn has_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Relative jitters tried, in order, after a plain factorization fails.
pub const JITTER_LADDER: [f64; 9] = [1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2];

/// ln(2π).
const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// The last diagonal entry of the augmented matrix: large enough that its pivot
/// c − ‖L⁻¹r‖² stays positive for any residual a GP can meet (|L⁻¹r| < 1e149).
const AUGMENTED_DIAGONAL: f64 = 1e300;

/// An `nrows × ncols` matrix of zeros whose whole allocation is zero, including the rows faer
/// adds below each column to align it (it rounds the column stride up to 64 bytes, e.g. 104
/// for 101 rows) and leaves uninitialized.
///
/// faer's Cholesky computes on those padding rows with full-width SIMD and discards the
/// result, so whatever the heap left there is multiplied thousands of times per fit. When
/// it is subnormal numbers (freed buffers of an earlier Suggest hold plenty: EI tails,
/// far-away kernel values), every such operation takes a microcode assist and a whole
/// slice-sampling refit ran 4.7–5.5× slower (1.37 s instead of 0.29 s at n = 100, d = 4),
/// depending only on what ran before it in the process. Zero padding keeps the kernels on
/// the fast path and makes timings independent of heap history. The values computed are
/// the same either way (the padding never reaches a result).
pub fn zeroed_matrix(nrows: usize, ncols: usize) -> Mat<f64> {
    // The column stride faer picks for `nrows` rows; a multiple of it gets no more padding.
    let stride = Mat::<f64>::zeros(nrows, 1).col_stride().unsigned_abs().max(nrows);
    let mut matrix = Mat::zeros(stride, ncols);
    // Truncation keeps the allocation (and its zeros); only the logical row count shrinks.
    matrix.truncate(nrows, ncols);
    debug_assert!(nrows == 0 || matrix.col_stride().unsigned_abs() == stride);
    matrix
}

/// A scratch buffer for faer with every byte zeroed (faer carves padded temporary matrices
/// out of it; see [`zeroed_matrix`] for why uninitialized bytes are a hazard).
fn zeroed_scratch(req: StackReq) -> MemBuffer {
    let mut buffer = MemBuffer::new(req);
    buffer.iter_mut().for_each(|byte| {
        byte.write(0);
    });
    buffer
}

/// Reusable storage for factorizing an n × n kernel matrix and solving with it.
pub struct Factorization {
    /// The augmented (n + 1) × (n + 1) matrix [[K, ·], [rᵀ, c]], column-major with column
    /// stride [`Self::stride`], then its Cholesky factor in the lower triangle: L in the
    /// leading block, (L⁻¹r)ᵀ in the last row. The strict upper triangle is scratch, never
    /// read. At least 7 zero rows pad every column, so that the factorization
    /// ([`cholesky_lower_in_place`]) works in whole vectors; they stay zero.
    storage: Vec<f64>,
    /// Column stride of `storage`: n + 1 + 7 rounded up to a multiple of 8.
    stride: usize,
    /// n.
    n: usize,
    /// One right-hand side, for α.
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
    /// Buffers for n × n kernel matrices.
    pub fn new(n: usize) -> Self {
        let req = StackReq::any_of(&[
            llt::inverse::inverse_scratch::<f64>(n, Par::Seq),
            llt::factor::cholesky_in_place_scratch::<f64>(n + 1, Par::Seq, Default::default()),
        ]);
        let stride = (n + 1 + 7).next_multiple_of(8);
        Self {
            storage: vec![0.0; stride * (n + 1)],
            stride,
            n,
            rhs: zeroed_matrix(n, 1),
            stack: zeroed_scratch(req),
            jitter: 0.0,
        }
    }

    /// Kernel matrix size n.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The augmented matrix, (n + 1) × (n + 1).
    fn matrix(&self) -> MatRef<'_, f64> {
        MatRef::from_column_major_slice_with_stride(&self.storage, self.n + 1, self.n + 1, self.stride)
    }

    /// Entry (row, col) of the augmented matrix.
    fn at(&self, row: usize, col: usize) -> f64 {
        self.storage[col * self.stride + row]
    }

    /// Assembles K with `assemble(matrix, diag_add)`, which must write the lower triangle and
    /// diagonal of k(X, X) + diag_add·I into the leading n × n block of `matrix` (an
    /// (n + 1) × (n + 1) matrix; row and column n are this type's), and factorizes it together
    /// with the residual `residual` (n values), retrying with the jitter ladder. `noise` is
    /// the σ_n² the caller adds itself; it only scales the jitter. Returns the jitter used,
    /// or `None` if even the largest failed (NaN entries, for instance).
    pub fn factor(
        &mut self,
        noise: f64,
        residual: &[f64],
        mut assemble: impl FnMut(MatMut<'_, f64>, f64),
    ) -> Option<f64> {
        let (n, stride) = (self.n, self.stride);
        let diag_scale = 1.0 + noise;
        for jitter in std::iter::once(0.0).chain(JITTER_LADDER.iter().map(|j| j * diag_scale)) {
            assemble(
                MatMut::from_column_major_slice_with_stride_mut(&mut self.storage, n + 1, n + 1, stride),
                noise + jitter,
            );
            for (b, &value) in residual.iter().enumerate().take(n) {
                self.storage[b * stride + n] = value;
            }
            self.storage[n * stride + n] = AUGMENTED_DIAGONAL;
            let factored = if faer_factorizes(n + 1) {
                let matrix =
                    MatMut::from_column_major_slice_with_stride_mut(&mut self.storage, n + 1, n + 1, stride);
                llt::factor::cholesky_in_place(
                    matrix,
                    Default::default(),
                    Par::Seq,
                    MemStack::new(&mut self.stack),
                    Default::default(),
                )
                .map(drop)
                .map_err(|llt::factor::LltError::NonPositivePivot { index }| index)
            } else {
                cholesky_lower_in_place(&mut self.storage, stride, n + 1)
            };
            match factored {
                Ok(()) => {
                    self.jitter = jitter;
                    return Some(jitter);
                }
                // Only the residual's own pivot failed: K is fine, r is absurd (|r| ~ 1e150).
                Err(index) if index == n => return None,
                Err(_) => {}
            }
        }
        None
    }

    /// Jitter of the last successful factorization.
    pub fn jitter(&self) -> f64 {
        self.jitter
    }

    /// The Cholesky factor L of K (n × n; lower triangle only is meaningful).
    pub fn chol(&self) -> MatRef<'_, f64> {
        let n = self.n();
        self.matrix().submatrix(0, 0, n, n)
    }

    /// log N(y; m, K) = −½ rᵀK⁻¹r − ½ ln|K| − (n/2) ln 2π for the residual r = y − m passed
    /// to the last successful [`factor`](Self::factor).
    pub fn log_marginal_likelihood(&self) -> f64 {
        let n = self.n();
        let quad: f64 = (0..n).map(|b| self.at(n, b) * self.at(n, b)).sum();
        // ln Π L_ii, one logarithm per 16 pivots rather than per pivot (this runs ~10⁴ times
        // per fit). Pivots of our unit-diagonal matrices are rarely outside [1e−8, 1e3], so a
        // product of 16 is normal; if one is not, that block falls back to a sum of logs.
        let mut half_log_det = 0.0;
        let mut i = 0;
        while i < n {
            let end = (i + 16).min(n);
            let product: f64 = (i..end).map(|j| self.at(j, j)).product();
            half_log_det +=
                if product.is_normal() { product.ln() } else { (i..end).map(|j| self.at(j, j).ln()).sum() };
            i = end;
        }
        -0.5 * quad - half_log_det - 0.5 * n as f64 * LN_2PI
    }

    /// α = K⁻¹r = L⁻ᵀ(L⁻¹r), after a successful [`factor`](Self::factor).
    pub fn alpha_into(&mut self, out: &mut [f64]) {
        let n = self.n();
        for (b, slot) in self.rhs.col_as_slice_mut(0).iter_mut().enumerate() {
            *slot = self.storage[b * self.stride + n];
        }
        let chol = MatRef::from_column_major_slice_with_stride(&self.storage, n, n, self.stride);
        solve_upper_triangular_in_place(chol.transpose(), self.rhs.as_mut(), Par::Seq);
        out.copy_from_slice(self.rhs.col_as_slice(0));
    }

    /// Writes the lower triangle (with diagonal) of K⁻¹ = L⁻ᵀL⁻¹ into `out` (n × n).
    pub fn inverse_into(&mut self, out: &mut Mat<f64>) {
        let n = self.n();
        let stack = MemStack::new(&mut self.stack);
        let chol = MatRef::from_column_major_slice_with_stride(&self.storage, n, n, self.stride);
        llt::inverse::inverse(out.as_mut(), chol, Par::Seq, stack);
    }

    /// A copy of L (n × n), for a fitted GP that keeps it.
    pub fn chol_to_owned(&self) -> Mat<f64> {
        let n = self.n();
        let mut chol = zeroed_matrix(n, n);
        chol.copy_from(self.chol());
        chol
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    /// A = [[4, 2, 0.6], [2, 3, 0.4], [0.6, 0.4, 2]] (positive definite).
    fn write_example(mut matrix: MatMut<'_, f64>, diag_add: f64) {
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
        let residual = [1.0, -0.5, 0.25];
        assert_eq!(fact.factor(0.0, &residual, write_example), Some(0.0));
        let lml = fact.log_marginal_likelihood();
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
        let jitter = fact.factor(0.0, &[0.3, 0.2], |mut m, add| {
            m[(0, 0)] = 1.0 + add;
            m[(1, 0)] = 1.0;
            m[(1, 1)] = 1.0 + add;
        });
        assert!(jitter.is_some_and(|j| j > 0.0 && j <= 1e-2), "jitter {jitter:?}");
        assert!(fact.log_marginal_likelihood().is_finite());
        // NaN never factorizes, and neither does an absurd residual.
        assert_eq!(fact.factor(0.0, &[0.3, 0.2], |mut m, _| m.fill(f64::NAN)), None);
        let identity = |mut m: MatMut<'_, f64>, add: f64| {
            m[(0, 0)] = 1.0 + add;
            m[(1, 0)] = 0.0;
            m[(1, 1)] = 1.0 + add;
        };
        assert_eq!(fact.factor(0.0, &[1e160, 0.0], identity), None);
        assert_eq!(fact.factor(0.0, &[1e140, 0.0], identity), Some(0.0));
    }

    #[test]
    fn issue_3_matrices_for_faer_have_zero_padding_below_every_column() {
        /// The rows faer adds below each column of `matrix` (column stride − nrows).
        fn padding(matrix: &Mat<f64>) -> Vec<f64> {
            let (nrows, ncols) = (matrix.nrows(), matrix.ncols());
            let stride = matrix.col_stride().unsigned_abs();
            assert!(stride >= nrows);
            // SAFETY: faer allocates `stride` values per column, contiguously; the callers'
            // matrices come from `zeroed_matrix`, which initialized all of them.
            let storage = unsafe { std::slice::from_raw_parts(matrix.as_ptr(), stride * ncols) };
            storage.chunks_exact(stride).flat_map(|column| column[nrows..].iter().copied()).collect()
        }
        // Fill the heap with subnormal garbage first, so that an allocation that skipped the
        // padding would very likely find some there.
        drop((0..64).map(|_| vec![f64::from_bits(1); 4096]).collect::<Vec<_>>());
        for (nrows, ncols) in [(1, 1), (3, 2), (100, 1), (100, 256), (101, 101), (104, 3)] {
            let matrix = zeroed_matrix(nrows, ncols);
            assert_eq!((matrix.nrows(), matrix.ncols()), (nrows, ncols));
            assert!(matrix.col_iter().all(|column| column.iter().all(|&v| v == 0.0)));
            assert!(padding(&matrix).iter().all(|&v| v.to_bits() == 0), "{nrows}×{ncols}");
        }
        let mut fact = Factorization::new(5);
        let padding_of_storage = |fact: &Factorization| -> Vec<f64> {
            fact.storage.chunks_exact(fact.stride).flat_map(|column| column[6..].iter().copied()).collect()
        };
        assert!(fact.stride >= 6 + 7);
        let identity = |mut m: MatMut<'_, f64>, add: f64| (0..5).for_each(|i| m[(i, i)] = 1.0 + add);
        assert_eq!(fact.factor(0.0, &[0.1; 5], identity), Some(0.0));
        // Factorizing keeps the padding zero, and so does the copy a fitted GP keeps.
        assert!(padding_of_storage(&fact).iter().all(|&v| v.to_bits() == 0));
        assert!(padding(&fact.chol_to_owned()).iter().all(|&v| v.to_bits() == 0));
    }

    /// The jitter ladder and the absurd-residual refusal at a size that faer factorizes on a
    /// CPU without AVX-512 (and ours with it): both report the failing pivot's index alike.
    #[test]
    fn large_matrices_get_the_same_jitter_ladder_and_refusals_from_either_factorization() {
        let n = 80;
        assert!(!faer_factorizes(FAER_CHOLESKY_FROM - 1));
        assert_eq!(faer_factorizes(n + 1), !has_avx512());
        let mut fact = Factorization::new(n);
        // All ones: rank one, singular without jitter.
        let ones = |mut m: MatMut<'_, f64>, add: f64| {
            for b in 0..n {
                for a in b..n {
                    m[(a, b)] = 1.0 + if a == b { add } else { 0.0 };
                }
            }
        };
        let residual: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
        let jitter = fact.factor(0.0, &residual, ones);
        assert!(jitter.is_some_and(|j| j > 0.0 && j <= 1e-2), "jitter {jitter:?}");
        assert!(fact.log_marginal_likelihood().is_finite());
        let identity = |mut m: MatMut<'_, f64>, add: f64| {
            for b in 0..n {
                for a in b..n {
                    m[(a, b)] = if a == b { 1.0 + add } else { 0.0 };
                }
            }
        };
        let mut absurd = vec![0.0; n];
        absurd[0] = 1e160;
        assert_eq!(fact.factor(0.0, &absurd, identity), None, "only the residual's pivot fails");
        absurd[0] = 1e140;
        assert_eq!(fact.factor(0.0, &absurd, identity), Some(0.0));
        assert_eq!(fact.factor(0.0, &residual, |mut m, _| m.fill(f64::NAN)), None);
    }

    #[test]
    fn the_blocked_factorization_gives_faers_likelihood_and_alpha_at_kernel_sizes() {
        use rand::{Rng, SeedableRng};
        for n in [1, 5, 24, 100, 150] {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(n as u64);
            let xs: Vec<[f64; 2]> = (0..n).map(|_| [rng.random(), rng.random()]).collect();
            let residual: Vec<f64> = (0..n).map(|_| rng.random::<f64>() - 0.5).collect();
            let kernel = |a: usize, b: usize| {
                let r = ((xs[a][0] - xs[b][0]).powi(2) / 0.04 + (xs[a][1] - xs[b][1]).powi(2) / 0.09).sqrt();
                crate::kernel::matern::matern52(r)
            };
            let noise = 1e-4;
            let mut fact = Factorization::new(n);
            let assemble = |mut m: MatMut<'_, f64>, add: f64| {
                for b in 0..n {
                    for a in b..n {
                        m[(a, b)] = kernel(a, b) + if a == b { add } else { 0.0 };
                    }
                }
            };
            assert_eq!(fact.factor(noise, &residual, assemble), Some(0.0));
            // The same quantities from faer's Cholesky and triangular solves.
            let k = Mat::from_fn(n, n, |a, b| kernel(a, b) + if a == b { noise } else { 0.0 });
            let llt = k.llt(faer::Side::Lower).expect("positive definite");
            let alpha_faer =
                faer::linalg::solvers::Solve::solve(&llt, Mat::from_fn(n, 1, |a, _| residual[a]));
            let quad: f64 = (0..n).map(|a| residual[a] * alpha_faer[(a, 0)]).sum();
            let log_det: f64 = (0..n).map(|a| llt.L()[(a, a)].ln()).sum::<f64>() * 2.0;
            let lml_faer = -0.5 * quad - 0.5 * log_det - 0.5 * n as f64 * LN_2PI;
            let lml = fact.log_marginal_likelihood();
            assert!(
                (lml - lml_faer).abs() <= 1e-10 * lml_faer.abs().max(1.0),
                "n = {n}: {lml} vs {lml_faer}"
            );
            let mut alpha = vec![0.0; n];
            fact.alpha_into(&mut alpha);
            for a in 0..n {
                let want = alpha_faer[(a, 0)];
                assert!((alpha[a] - want).abs() <= 1e-8 * (1.0 + want.abs()), "n = {n}: α[{a}]");
            }
        }
    }
}
