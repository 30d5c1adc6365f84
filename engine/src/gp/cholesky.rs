//! A Cholesky factorization for the small dense matrices of the hyperparameter samplers
//! (n ≈ 25–200), 1.2–1.7× as fast there as faer's `cholesky_in_place` on an AVX-512 CPU
//! (n = 101: ≈ 15 µs against ≈ 21 µs, `cargo bench -p robopt-engine --bench breakdown`). On
//! an AVX2-only CPU faer is faster from n ≈ 64 on, so `gp::factor` uses faer there
//! (`factor::FAER_CHOLESKY_FROM`).
//!
//! Why our own: a slice-sampling refit evaluates the log marginal likelihood ~9 000 times,
//! and at n = 100 faer's factorization of the (n + 1) × (n + 1) augmented matrix was
//! 18–20 µs of each 27–33 µs evaluation. faer's scalar Cholesky kernels are compiled for
//! AVX2 only (its AVX-512 paths need the `nightly` feature), and at this size its recursion
//! and dispatch overheads weigh as much as the arithmetic. This one is the textbook
//! right-looking blocked algorithm (Golub & Van Loan, Algorithm 4.2.4 in panel form):
//!
//! for each panel of [`PANEL`] columns k₀ … k₀ + b − 1:
//! 1. factor the panel, in blocks of four columns: each block column by column
//!    (A[j:, j] −= Σ_{p in block, p < j} L[j:, p]·L[j, p], then L[j, j] = √A[j, j] and
//!    L[j+1:, j] = A[j+1:, j] / L[j, j]), then the panel's later columns from that block;
//! 2. update every later column c: A[c:, c] −= Σ_p L[c:, p]·L[c, p] over the panel.
//!
//! Step 2 is almost all the work (n³/6 multiply-adds), done by [`rank_update4`]: four
//! columns × 16 rows at a time in registers (eight independent accumulator vectors), every
//! panel column applied before the result is stored, compiled for AVX-512 and AVX2 + FMA
//! and picked at run time like the kernel loops.
//!
//! It reads only the lower triangle (with the diagonal) of the leading n × n block of a
//! column-major slice and overwrites it with L. With at least 7 zero padding rows below
//! every column it works in whole vectors (the padding stays zero) and four columns share
//! one start row, which writes into a few strict-upper-triangle entries next to the
//! diagonal (reset to zero afterwards, so reused buffers stay bounded); without padding it falls back to single columns with scalar tails and
//! never writes the upper triangle. Results agree with faer's to rounding (tested); the
//! order of the multiply-adds differs, so they are not bit-identical.

use crate::kernel::matern::{fma, multiversion};

/// Columns per panel: the trailing update applies this many columns per load and store of
/// the destination.
pub const PANEL: usize = 16;

/// Factorizes the symmetric positive-definite matrix whose lower triangle is stored
/// column-major in `a` (column j at `a[j * stride..j * stride + n]`, `stride ≥ n`) into
/// L·Lᵀ, overwriting that lower triangle with L. On a pivot that is not positive and finite
/// (the matrix is not numerically positive definite, or holds NaN) returns its index, as
/// faer's `LltError::NonPositivePivot` does; the matrix is then partly overwritten.
pub fn cholesky_lower_in_place(a: &mut [f64], stride: usize, n: usize) -> Result<(), usize> {
    assert!(stride >= n && a.len() >= stride * n.saturating_sub(1) + n, "matrix storage too short");
    // With 7 zero rows of padding below every column, each column segment is processed in
    // whole vectors: the extra rows compute 0 − c·0 and stay 0.
    let layout = Layout { stride, n, padded: stride >= n + 7 && a.len() >= stride * n };
    let mut panel_start = 0;
    while panel_start < n {
        let panel_end = (panel_start + PANEL).min(n);
        // The panel itself in blocks of four columns: each block column by column, then the
        // rest of the panel from the block (so single-column updates span ≤ 3 columns).
        let mut block_start = panel_start;
        while block_start < panel_end {
            let block_end = (block_start + 4).min(panel_end);
            for j in block_start..block_end {
                let (left, right) = a.split_at_mut(j * stride);
                if j > block_start {
                    // The block's earlier columns, from row j: their row j holds the
                    // coefficients.
                    let panel = &left[block_start * stride + j..];
                    rank_update(&mut right[j..layout.end_of(j)], panel, stride, j - block_start);
                }
                let pivot = right[j];
                if !(pivot > 0.0 && pivot.is_finite()) {
                    return Err(j);
                }
                let diagonal = pivot.sqrt();
                right[j] = diagonal;
                scale(&mut right[j + 1..n], 1.0 / diagonal);
            }
            update_columns(a, &layout, block_start..block_end, block_end..panel_end);
            block_start = block_end;
        }
        update_columns(a, &layout, panel_start..panel_end, panel_end..n);
        panel_start = panel_end;
    }
    Ok(())
}

/// The shape of the matrix being factorized.
struct Layout {
    stride: usize,
    n: usize,
    /// Whether ≥ 7 zero rows pad every column (segments may then run to whole vectors).
    padded: bool,
}

impl Layout {
    /// Where a column segment starting at row `row` ends.
    fn end_of(&self, row: usize) -> usize {
        if self.padded {
            row + vectors(self.n - row)
        } else {
            self.n
        }
    }
}

/// A[c:, c] −= Σ_{p ∈ sources} L[c:, p]·L[c, p] for every column c in `targets` (all after
/// `sources`, whose columns are final). Four columns at a time, all from the group's first
/// row: their eight accumulators are independent chains, and each source load serves four
/// columns. Rows c..c + k of column c + k are strict upper triangle: written by the shared
/// start row, then reset to zero.
fn update_columns(
    a: &mut [f64],
    layout: &Layout,
    sources: std::ops::Range<usize>,
    targets: std::ops::Range<usize>,
) {
    let stride = layout.stride;
    let mut c = targets.start;
    while c < targets.end {
        let group = 4.min(targets.end - c);
        let (left, right) = a.split_at_mut(c * stride);
        // The sources from row c: rows c..c + 4 hold the four columns' coefficients.
        let panel = &left[sources.start * stride + c..];
        if group == 4 && layout.padded {
            let end = layout.end_of(c);
            let len = end - c;
            let (first, rest) = right.split_at_mut(stride);
            let (second, rest) = rest.split_at_mut(stride);
            let (third, fourth) = rest.split_at_mut(stride);
            let dst = [
                &mut first[c..end],
                &mut second[c..c + len],
                &mut third[c..c + len],
                &mut fourth[c..c + len],
            ];
            rank_update4(dst, panel, stride, sources.len());
            // The group's shared start row left results in the strict upper triangle
            // (rows c..c + k of column c + k). Nothing reads them, but a buffer reused for
            // thousands of factorizations would accumulate them without bound: zero them.
            for k in 1..4 {
                right[k * stride + c..k * stride + c + k].fill(0.0);
            }
        } else {
            for k in 0..group {
                let column = &mut right[k * stride..];
                rank_update(&mut column[c + k..layout.end_of(c + k)], &panel[k..], stride, sources.len());
            }
        }
        c += group;
    }
}

multiversion! {
    /// `values[i] *= factor` for every i.
    fn scale / scale_portable(values: &mut [f64], factor: f64) {
        for value in values.iter_mut() {
            *value *= factor;
        }
    }
}

multiversion! {
    /// `dst[i] −= Σ_{p < panel_len} panel[p·stride]·panel[p·stride + i]` for every
    /// i < dst.len(): a rank-`panel_len` update of one column segment by the panel columns
    /// that start at `panel[p·stride]`, whose first entries are the coefficients (L[c, p] for
    /// the segment of column c from row c).
    fn rank_update / rank_update_portable(dst: &mut [f64], panel: &[f64], stride: usize, panel_len: usize) {
        let len = dst.len();
        // Whole blocks of 64, 32, then 8 rows, so that a block's 8, 4 or 1 vector
        // accumulators are independent chains of multiply-adds that overlap in the pipeline.
        let mut start = update_rows::<64, FUSED>(dst, panel, stride, panel_len, 0);
        start = update_rows::<32, FUSED>(dst, panel, stride, panel_len, start);
        start = update_rows::<8, FUSED>(dst, panel, stride, panel_len, start);
        for i in start..len {
            let mut value = dst[i];
            for p in 0..panel_len {
                value = fma::<FUSED>(-panel[p * stride], panel[p * stride + i], value);
            }
            dst[i] = value;
        }
    }
}

multiversion! {
    /// [`rank_update`] of four column segments of equal length (a multiple of 8) that start
    /// on the same row: `dst[k][i] −= Σ_{p < panel_len} panel[p·stride + k]·panel[p·stride + i]`.
    fn rank_update4 / rank_update4_portable(dst: [&mut [f64]; 4], panel: &[f64], stride: usize, panel_len: usize) {
        let mut dst = dst;
        let len = dst[0].len();
        let start = update4_rows::<16, FUSED>(&mut dst, panel, stride, panel_len, 0);
        let start = update4_rows::<8, FUSED>(&mut dst, panel, stride, panel_len, start);
        debug_assert_eq!(start, len, "segments are whole vectors");
    }
}

/// The rows of [`rank_update4`] from `start` in blocks of `ROWS` (as many whole blocks as
/// fit); returns where it stopped.
#[inline(always)]
fn update4_rows<const ROWS: usize, const FUSED: bool>(
    dst: &mut [&mut [f64]; 4],
    panel: &[f64],
    stride: usize,
    panel_len: usize,
    mut start: usize,
) -> usize {
    while start + ROWS <= dst[0].len() {
        let mut acc = [[0.0; ROWS]; 4];
        for (column, segment) in acc.iter_mut().zip(dst.iter()) {
            column.copy_from_slice(&segment[start..start + ROWS]);
        }
        for p in 0..panel_len {
            let source = &panel[p * stride + start..p * stride + start + ROWS];
            for (k, column) in acc.iter_mut().enumerate() {
                let coefficient = panel[p * stride + k];
                for (slot, &value) in column.iter_mut().zip(source) {
                    *slot = fma::<FUSED>(-coefficient, value, *slot);
                }
            }
        }
        for (column, segment) in acc.iter().zip(dst.iter_mut()) {
            segment[start..start + ROWS].copy_from_slice(column);
        }
        start += ROWS;
    }
    start
}

/// The rows of [`rank_update`] from `start` in blocks of `ROWS` (as many whole blocks as
/// fit); returns where it stopped.
#[inline(always)]
fn update_rows<const ROWS: usize, const FUSED: bool>(
    dst: &mut [f64],
    panel: &[f64],
    stride: usize,
    panel_len: usize,
    mut start: usize,
) -> usize {
    while start + ROWS <= dst.len() {
        let mut acc = [0.0; ROWS];
        acc.copy_from_slice(&dst[start..start + ROWS]);
        for p in 0..panel_len {
            let coefficient = panel[p * stride];
            let source = &panel[p * stride + start..p * stride + start + ROWS];
            for (slot, &value) in acc.iter_mut().zip(source) {
                *slot = fma::<FUSED>(-coefficient, value, *slot);
            }
        }
        dst[start..start + ROWS].copy_from_slice(&acc);
        start += ROWS;
    }
    start
}

/// `len` rounded up to a whole number of 8-lane vectors.
fn vectors(len: usize) -> usize {
    len.next_multiple_of(8)
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::linalg::cholesky::llt;
    use faer::{Mat, Par};
    use rand::{Rng, SeedableRng};

    fn faer_scratch(n: usize) -> faer::dyn_stack::MemBuffer {
        faer::dyn_stack::MemBuffer::new(llt::factor::cholesky_in_place_scratch::<f64>(
            n,
            Par::Seq,
            Default::default(),
        ))
    }

    /// faer's in-place Cholesky of `matrix` (lower triangle), the reference.
    fn faer_cholesky(matrix: &mut Mat<f64>, buffer: &mut faer::dyn_stack::MemBuffer) {
        llt::factor::cholesky_in_place(
            matrix.as_mut(),
            Default::default(),
            Par::Seq,
            faer::dyn_stack::MemStack::new(buffer),
            Default::default(),
        )
        .expect("positive definite");
    }

    /// A random SPD matrix (column-major, `stride` rows per column) like a kernel matrix:
    /// unit diagonal plus noise, off-diagonal correlations of a 1-D squared exponential.
    fn kernel_like(n: usize, stride: usize, seed: u64) -> Vec<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let xs: Vec<f64> = (0..n).map(|_| rng.random::<f64>()).collect();
        let mut a = vec![f64::NAN; stride * n];
        for c in 0..n {
            for r in 0..n {
                let d = (xs[r] - xs[c]) / 0.3;
                a[c * stride + r] = (-0.5 * d * d).exp() + if r == c { 1e-4 } else { 0.0 };
            }
        }
        a
    }

    #[test]
    fn matches_faer_to_rounding_at_every_size_around_the_panel_and_vector_widths() {
        for n in [1_usize, 2, 3, 4, 5, 7, 8, 9, 15, 16, 17, 20, 31, 32, 33, 40, 64, 100, 101, 130] {
            // Tight storage (scalar tails, the upper triangle untouched) and storage padded
            // with ≥ 7 zero rows (whole vectors; the upper triangle is scratch).
            for padded in [false, true] {
                let stride = if padded { (n + 7).next_multiple_of(8) } else { n + 3 };
                let mut a = kernel_like(n, stride, n as u64);
                for c in 0..n {
                    a[c * stride + n..(c + 1) * stride].fill(if padded { 0.0 } else { f64::NAN });
                }
                let mut ours = a.clone();
                // Poison the strict upper triangle: it must never reach L.
                for c in 0..n {
                    for r in 0..c {
                        ours[c * stride + r] = f64::NAN;
                    }
                }
                cholesky_lower_in_place(&mut ours, stride, n).expect("positive definite");
                let mut theirs = Mat::from_fn(n, n, |r, c| a[c * stride + r]);
                let mut buffer = faer_scratch(n);
                faer_cholesky(&mut theirs, &mut buffer);
                for c in 0..n {
                    if padded {
                        // Written entries are reset to zero, so a reused buffer stays bounded.
                        let untouched_or_zero = |v: f64| v.is_nan() || v == 0.0;
                        assert!(
                            (0..c).all(|r| untouched_or_zero(ours[c * stride + r])),
                            "n = {n}: upper left dirty"
                        );
                    } else {
                        assert!((0..c).all(|r| ours[c * stride + r].is_nan()), "n = {n}: upper written");
                    }
                    for r in c..n {
                        let (x, y) = (ours[c * stride + r], theirs[(r, c)]);
                        assert!((x - y).abs() <= 1e-9 * (1.0 + y.abs()), "n = {n}, L[{r},{c}]: {x} vs {y}");
                    }
                    let pad = &ours[c * stride + n..(c + 1) * stride];
                    if padded {
                        assert!(pad.iter().all(|v| v.to_bits() == 0), "n = {n}: padding changed");
                    } else {
                        assert!(pad.iter().all(|v| v.is_nan()), "n = {n}: padding written");
                    }
                }
            }
        }
    }

    #[test]
    fn reports_the_first_non_positive_pivot() {
        // [[1, 1, 0], [1, 1, 0], [0, 0, 1]]: the second pivot is 0.
        let mut a = vec![1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        assert_eq!(cholesky_lower_in_place(&mut a, 3, 3), Err(1));
        let mut nan = vec![f64::NAN; 4];
        assert_eq!(cholesky_lower_in_place(&mut nan, 2, 2), Err(0));
        let mut indefinite = vec![1.0, 2.0, 0.0, 1.0];
        assert_eq!(cholesky_lower_in_place(&mut indefinite, 2, 2), Err(1));
    }

    #[test]
    fn every_simd_version_of_the_updates_matches_the_baseline_version() {
        let stride = 77;
        let panel: Vec<f64> = (0..stride * PANEL).map(|i| ((i * 37) % 101) as f64 / 101.0 - 0.5).collect();
        // What the updates compute: dst[i] − Σ_p panel[p·stride + k]·panel[p·stride + i].
        let reference = |start: &[f64], k: usize, b: usize| -> Vec<f64> {
            (0..start.len())
                .map(|i| {
                    start[i] - (0..b).map(|p| panel[p * stride + k] * panel[p * stride + i]).sum::<f64>()
                })
                .collect()
        };
        let close = |x: &[f64], y: &[f64]| x.iter().zip(y).all(|(a, b)| (a - b).abs() < 1e-13);
        for len in [0, 1, 7, 8, 9, 16, 24, 31, 32, 33, 41, 64, 70] {
            let start: Vec<f64> = (0..len).map(|i| i as f64 * 0.01).collect();
            for b in [1, 5, PANEL] {
                let (mut fast, mut portable) = (start.clone(), start.clone());
                rank_update(&mut fast, &panel, stride, b);
                rank_update_portable(&mut portable, &panel, stride, b);
                assert!(
                    close(&fast, &portable) && close(&fast, &reference(&start, 0, b)),
                    "len {len}, b {b}"
                );
                if len % 8 == 0 {
                    let mut fast = vec![start.clone(); 4];
                    let mut portable = fast.clone();
                    let [f0, f1, f2, f3] = &mut fast[..] else { unreachable!() };
                    rank_update4([f0, f1, f2, f3], &panel, stride, b);
                    let [p0, p1, p2, p3] = &mut portable[..] else { unreachable!() };
                    rank_update4_portable([p0, p1, p2, p3], &panel, stride, b);
                    for k in 0..4 {
                        let want = reference(&start, k, b);
                        assert!(
                            close(&fast[k], &portable[k]) && close(&fast[k], &want),
                            "len {len}, b {b}, k {k}"
                        );
                    }
                }
            }
            let (mut fast, mut portable) = (start.clone(), start.clone());
            scale(&mut fast, -1.5);
            scale_portable(&mut portable, -1.5);
            assert_eq!(fast, portable);
        }
    }
}
