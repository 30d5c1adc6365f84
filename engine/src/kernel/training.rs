//! The kernel matrix of one training set under a changing θ, with the caches that make a
//! one-coordinate change cheap.
//!
//! Storage: every pairwise quantity is a packed strictly lower triangle (pairs a > b, column
//! by column), because K is symmetric, its diagonal is known (Σ_j λ_j(a)² = 1 plus noise),
//! and the column-by-column order is the order in which faer's column-major matrix is filled.
//!
//! Caches, for n points in d dimensions and C base kernels:
//! - `sq_diff`: (x_ai − x_bi)² per dimension (d packed triangles), fixed for the data set;
//! - per base kernel j: its inverse squared lengthscales, its scaled squared distances
//!   r_j² = Σ_i (x_ai − x_bi)²/ℓ_ji², and its matrix k_j(r_j) (Matérn-5/2);
//! - the weights λ_j(x_a) (C × n): Spartan windows, scaled by the additive share.
//!
//! A change of one log-lengthscale of kernel j updates r_j² by one multiply-add per pair and
//! recomputes k_j only; a change of one centre coordinate or of the additive share
//! recomputes the n·C weights only. The change is first *staged* (so the slice sampler can
//! evaluate a candidate) and either *committed* (the candidate was accepted) or simply
//! overwritten by the next stage.

use super::matern::multiversion;
use super::{column_offset, matern, n_pairs, CoordinateRole, KernelSpec, PointSet, SpartanSpec};
use faer::{Mat, MatMut};

/// Off-diagonal kernel-matrix entries below this are stored as 0 (see the assembly).
pub const NEGLIGIBLE_ENTRY: f64 = 1e-100;

/// k(X, X) for one training set, for any θ, with per-coordinate incremental updates.
#[derive(Debug, Clone)]
pub struct TrainingKernel {
    spec: KernelSpec,
    points: PointSet,
    n_pairs: usize,
    /// (x_ai − x_bi)², one packed triangle per dimension, dimension-major.
    sq_diff: Vec<f64>,
    /// The committed θ.
    theta: Vec<f64>,
    components: Vec<ComponentCache>,
    /// λ_j(x_a) at the committed θ, component-major (C × n). Empty for a single kernel.
    lambda: Vec<f64>,
    staged: Staged,
    /// Changes whenever K changes other than through the Spartan locals (see
    /// [`TrainingKernel::global_version`]).
    global_version: u64,
    staged_base: Vec<f64>,
    staged_lambda: Vec<f64>,
    /// Per-point scratch: one point, and its weights.
    point_buf: Vec<f64>,
    weight_buf: Vec<f64>,
    /// Gradient scratch: two packed triangles and one value per point.
    pair_buf: Vec<f64>,
    pair_buf_u: Vec<f64>,
    row_sums: Vec<f64>,
    /// n ones: the weights of the single Matérn component, for the gradient.
    unit_weights: Vec<f64>,
    /// The packed lower triangle of K under construction, for the additive mix (empty
    /// otherwise): see [`TrainingKernel::assemble_with`].
    assembly_buf: Vec<f64>,
}

/// The cached state of base kernel j at the committed θ.
#[derive(Debug, Clone)]
struct ComponentCache {
    /// 1/ℓ_ji² per dimension.
    inv_sq_len: Vec<f64>,
    /// r_j² per pair.
    scaled: Vec<f64>,
    /// k_j(r_j) per pair.
    base: Vec<f64>,
}

/// What the staged candidate changes relative to the committed θ.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Staged {
    Nothing,
    /// A coordinate that changes only the weights λ: a Spartan centre coordinate or the
    /// additive share.
    Weights {
        coord: usize,
        centre: bool,
        value: f64,
    },
    Lengthscale {
        component: usize,
        dim: usize,
        value: f64,
    },
}

impl TrainingKernel {
    /// Caches for `points` under the kernel `spec` at `theta` (length
    /// `spec.n_hyperparameters(points.dim())`).
    pub fn new(spec: KernelSpec, points: PointSet, theta: &[f64]) -> Self {
        let n = points.len();
        let dim = points.dim();
        let n_pairs = n_pairs(n);
        let mut sq_diff = vec![0.0; dim * n_pairs];
        for i in 0..dim {
            let coords = points.dimension(i);
            let block = &mut sq_diff[i * n_pairs..(i + 1) * n_pairs];
            let mut p = 0;
            for b in 0..n {
                for a in b + 1..n {
                    let diff = coords[a] - coords[b];
                    block[p] = diff * diff;
                    p += 1;
                }
            }
        }
        let n_components = spec.n_components(dim);
        let weighted = spec.has_weights();
        let components = (0..n_components)
            .map(|_| ComponentCache {
                inv_sq_len: vec![0.0; dim],
                scaled: vec![0.0; n_pairs],
                base: vec![0.0; n_pairs],
            })
            .collect();
        let mut kernel = Self {
            spec,
            points,
            n_pairs,
            sq_diff,
            theta: theta.to_vec(),
            components,
            lambda: if weighted { vec![0.0; n_components * n] } else { Vec::new() },
            staged: Staged::Nothing,
            global_version: 0,
            staged_base: vec![0.0; n_pairs],
            staged_lambda: if weighted { vec![0.0; n_components * n] } else { Vec::new() },
            point_buf: vec![0.0; dim],
            weight_buf: vec![0.0; n_components],
            pair_buf: vec![0.0; n_pairs],
            pair_buf_u: vec![0.0; n_pairs],
            row_sums: vec![0.0; n],
            unit_weights: vec![1.0; n],
            assembly_buf: Vec::new(),
        };
        kernel.set_theta(theta);
        kernel
    }

    /// Number of training points n.
    pub fn n(&self) -> usize {
        self.points.len()
    }

    /// Input dimension d.
    pub fn dim(&self) -> usize {
        self.points.dim()
    }

    /// The kernel structure.
    pub fn spec(&self) -> &KernelSpec {
        &self.spec
    }

    /// The training points.
    pub fn points(&self) -> &PointSet {
        &self.points
    }

    /// The committed θ.
    pub fn theta(&self) -> &[f64] {
        &self.theta
    }

    /// Recomputes every cache for a new θ (any number of coordinates changed). Discards a
    /// staged change.
    pub fn set_theta(&mut self, theta: &[f64]) {
        self.theta.copy_from_slice(theta);
        self.staged = Staged::Nothing;
        self.global_version += 1;
        for component in 0..self.components.len() {
            self.refresh_component(component);
        }
        if !self.lambda.is_empty() {
            let theta = std::mem::take(&mut self.theta);
            let mut lambda = std::mem::take(&mut self.lambda);
            self.compute_weights(&theta, &mut lambda);
            self.theta = theta;
            self.lambda = lambda;
        }
    }

    /// Stages the candidate "committed θ with coordinate `coord` set to `value`", replacing
    /// any earlier staged candidate. [`assemble_staged`](Self::assemble_staged) then builds
    /// its matrix; [`commit_staged`](Self::commit_staged) makes it the committed θ.
    pub fn stage(&mut self, coord: usize, value: f64) {
        let dim = self.dim();
        match self.spec.role(dim, coord) {
            role @ (CoordinateRole::Centre { .. } | CoordinateRole::AdditiveShare) => {
                let mut theta = std::mem::take(&mut self.theta);
                let old = theta[coord];
                theta[coord] = value;
                let mut staged_lambda = std::mem::take(&mut self.staged_lambda);
                self.compute_weights(&theta, &mut staged_lambda);
                theta[coord] = old;
                self.theta = theta;
                self.staged_lambda = staged_lambda;
                let centre = matches!(role, CoordinateRole::Centre { .. });
                self.staged = Staged::Weights { coord, centre, value };
            }
            CoordinateRole::LogLengthscale { component, dim: length_dim } => {
                let cache = &self.components[component];
                let delta = (-2.0 * value).exp() - cache.inv_sq_len[length_dim];
                let diffs = &self.sq_diff[length_dim * self.n_pairs..(length_dim + 1) * self.n_pairs];
                self.spec.base().update_batch(&cache.scaled, diffs, delta, &mut self.staged_base);
                self.staged = Staged::Lengthscale { component, dim: length_dim, value };
            }
        }
    }

    /// Whether the staged candidate moves the Spartan centre so far from every training
    /// point that all local weights vanish (are flushed to 0). Then K is the global kernel's
    /// matrix alone, whatever the centre, so its likelihood can be cached: the slice
    /// sampler's step-out brackets for θ_p (width 6 against a prior sd of 0.2) land there
    /// often.
    pub fn staged_locals_vanish(&self) -> bool {
        let n_local = self.n_local();
        n_local > 0
            && matches!(self.staged, Staged::Weights { centre: true, .. })
            && self.staged_lambda[..n_local * self.n()].iter().all(|&weight| weight == 0.0)
    }

    /// A counter that changes whenever the committed kernel changes in anything but the
    /// Spartan locals (their lengthscales and centre), so that a cache of K with every local
    /// weight 0 that is keyed on it is invalidated.
    pub fn global_version(&self) -> u64 {
        self.global_version
    }

    /// Makes the staged candidate the committed θ. Does nothing if nothing is staged.
    pub fn commit_staged(&mut self) {
        let dim = self.dim();
        match self.staged {
            Staged::Nothing => {}
            Staged::Weights { coord, centre, value } => {
                self.theta[coord] = value;
                std::mem::swap(&mut self.lambda, &mut self.staged_lambda);
                if !centre {
                    self.global_version += 1;
                }
            }
            Staged::Lengthscale { component, dim: length_dim, value } => {
                let index = self
                    .spec
                    .lengthscale_index(dim, component, length_dim)
                    .expect("a staged lengthscale is one of the component's own");
                self.theta[index] = value;
                if component >= self.n_local() {
                    self.global_version += 1;
                }
                let cache = &mut self.components[component];
                std::mem::swap(&mut cache.base, &mut self.staged_base);
                cache.inv_sq_len[length_dim] = (-2.0 * value).exp();
                // Recompute r² from scratch rather than keeping the incremental update, so
                // that rounding never accumulates over thousands of commits. The staged k_j
                // differs from k_j(exact r²) by at most one rounding of one update.
                Self::scaled_distances(&self.sq_diff, self.n_pairs, &cache.inv_sq_len, &mut cache.scaled);
            }
        }
        self.staged = Staged::Nothing;
    }

    /// Writes the lower triangle and diagonal of k(X, X) + `diag_add`·I at the committed θ
    /// into `out` (n × n). The strict upper triangle is left untouched.
    pub fn assemble(&mut self, diag_add: f64, out: MatMut<'_, f64>) {
        let mut buf = std::mem::take(&mut self.assembly_buf);
        self.assemble_with(&self.lambda, None, diag_add, out, &mut buf);
        self.assembly_buf = buf;
    }

    /// As [`assemble`](Self::assemble), at the staged candidate (the committed θ if nothing
    /// is staged).
    pub fn assemble_staged(&mut self, diag_add: f64, out: MatMut<'_, f64>) {
        let mut buf = std::mem::take(&mut self.assembly_buf);
        match self.staged {
            Staged::Nothing => self.assemble_with(&self.lambda, None, diag_add, out, &mut buf),
            Staged::Weights { .. } => self.assemble_with(&self.staged_lambda, None, diag_add, out, &mut buf),
            Staged::Lengthscale { component, .. } => self.assemble_with(
                &self.lambda,
                Some((component, &self.staged_base)),
                diag_add,
                out,
                &mut buf,
            ),
        }
        self.assembly_buf = buf;
    }

    /// K = Σ_j λ_j λ_jᵀ ⊙ K_j + diag_add·I, with base kernel `replaced.0` taken from
    /// `replaced.1` instead of its cache. Every off-diagonal entry is the sum over the
    /// components in their order, flushed once ([`weighted_product`]).
    fn assemble_with(
        &self,
        lambda: &[f64],
        replaced: Option<(usize, &[f64])>,
        diag_add: f64,
        out: MatMut<'_, f64>,
        buf: &mut Vec<f64>,
    ) {
        let base_of = |component: usize| match replaced {
            Some((replaced_component, base)) if replaced_component == component => base,
            _ => self.components[component].base.as_slice(),
        };
        match &self.spec {
            KernelSpec::Additive(inner) => {
                self.assemble_additive(inner.n_components(self.dim()), lambda, base_of, diag_add, out, buf)
            }
            _ => self.assemble_per_column(lambda, base_of, diag_add, out),
        }
    }

    /// [`assemble_with`](Self::assemble_with) for the additive mix. Its one-axis components
    /// (from `n_inner` on) have the same weight λ at every point, so λ_b·λ_a·k is (λ·λ)·k and
    /// each adds its terms in one long pass over the whole packed triangle in `buf`, not one
    /// short pass per column: at n = 100, d = 4, 4 calls instead of 400. The operations on
    /// every entry and their order are those of [`assemble_per_column`](Self::assemble_per_column),
    /// so the bits are too.
    fn assemble_additive<'a>(
        &self,
        n_inner: usize,
        lambda: &[f64],
        base_of: impl Fn(usize) -> &'a [f64],
        diag_add: f64,
        mut out: MatMut<'_, f64>,
        buf: &mut Vec<f64>,
    ) {
        let n = self.n();
        let n_components = self.components.len();
        buf.resize(self.n_pairs + n, 0.0);
        let (packed, diag) = buf.split_at_mut(self.n_pairs);
        diag.fill(0.0);
        for (b, diag_b) in diag.iter_mut().enumerate() {
            let offset = column_offset(n, b);
            let pairs = offset..offset + (n - 1 - b);
            let column = &mut packed[pairs.clone()];
            let weights_of = |component: usize| &lambda[component * n..(component + 1) * n];
            for component in 0..n_inner {
                *diag_b += weights_of(component)[b] * weights_of(component)[b];
            }
            if n_inner == 2 {
                let (first, second) = (weights_of(0), weights_of(1));
                weighted_pair(
                    column,
                    [&first[b + 1..], &second[b + 1..]],
                    [&base_of(0)[pairs.clone()], &base_of(1)[pairs]],
                    [first[b], second[b]],
                    false,
                );
            } else {
                for component in 0..n_inner {
                    let weights = weights_of(component);
                    let base = &base_of(component)[pairs.clone()];
                    weighted_product(column, &weights[b + 1..], base, weights[b], component > 0, false);
                }
            }
        }
        for component in n_inner..n_components {
            let weight = lambda[component * n];
            diag.iter_mut().for_each(|value| *value += weight * weight);
            uniform_weighted_sum(packed, base_of(component), weight * weight, component + 1 == n_components);
        }
        for (b, &diag_b) in diag.iter().enumerate() {
            let column =
                &mut out.as_mut().col_mut(b).try_as_col_major_mut().expect("column-major").as_slice_mut()
                    [b..n];
            let offset = column_offset(n, b);
            column[0] = diag_b + diag_add;
            column[1..].copy_from_slice(&packed[offset..offset + (n - 1 - b)]);
        }
    }

    /// [`assemble_with`](Self::assemble_with) one column at a time, every component a pass
    /// over the column (both at once for two).
    fn assemble_per_column<'a>(
        &self,
        lambda: &[f64],
        base_of: impl Fn(usize) -> &'a [f64],
        diag_add: f64,
        mut out: MatMut<'_, f64>,
    ) {
        let n = self.n();
        for b in 0..n {
            let column =
                &mut out.as_mut().col_mut(b).try_as_col_major_mut().expect("column-major").as_slice_mut()
                    [b..n];
            let offset = column_offset(n, b);
            let pairs = offset..offset + (n - 1 - b);
            if lambda.is_empty() {
                column[0] = 1.0 + diag_add;
                column[1..].copy_from_slice(&base_of(0)[pairs]);
                continue;
            }
            let n_components = self.components.len();
            if n_components == 2 {
                // The default Spartan kernel (one local, one global): both components in one
                // pass, with the same operations in the same order as the loop below.
                let (local, global) = (&lambda[..n], &lambda[n..2 * n]);
                weighted_pair(
                    &mut column[1..],
                    [&local[b + 1..], &global[b + 1..]],
                    [&base_of(0)[pairs.clone()], &base_of(1)[pairs]],
                    [local[b], global[b]],
                    true,
                );
                column[0] = (0.0 + local[b] * local[b]) + global[b] * global[b] + diag_add;
                continue;
            }
            let mut diag = 0.0;
            for component in 0..n_components {
                let weights = &lambda[component * n..(component + 1) * n];
                let weight_b = weights[b];
                diag += weight_b * weight_b;
                weighted_product(
                    &mut column[1..],
                    &weights[b + 1..],
                    &base_of(component)[pairs.clone()],
                    weight_b,
                    component > 0,
                    component + 1 == n_components,
                );
            }
            column[0] = diag + diag_add;
        }
    }

    /// Adds ½·tr(W ∂K/∂θ_k) to `grad[k]` for every kernel hyperparameter k, where `w` holds
    /// the lower triangle (with diagonal) of the symmetric W (n × n), at the committed θ.
    /// With W = ααᵀ − K⁻¹ this is the gradient of the log marginal likelihood.
    ///
    /// Formulas, for θ = log ℓ_ji: ∂K_ab = λ_j(a)λ_j(b)·k_j′(r²)·(−2 (x_ai − x_bi)²/ℓ_ji²);
    /// for the centre c_i: ∂K_ab = Σ_j λ_j(a)λ_j(b)k_j(ab)·½(h_j(a) + h_j(b)) with
    /// h_j(x) = ∂ log λ_j²(x)/∂c_i = g_j(x) − Σ_p λ_p(x)² g_p(x), g_j = ∂ log ω_j/∂c_i.
    /// With an additive share w = σ(u) (λ² scaled by 1 − w for the inner components, w/d for
    /// the additive ones), h_j uses the inner weights normalized by 1 − w, and
    /// ∂K_ab/∂u = −w·Σ_inner λλk + (1 − w)·Σ_additive λλk.
    /// Diagonal entries do not depend on θ (k_j(x, x) = 1 and Σ_j λ_j² = 1).
    pub fn accumulate_gradient(&mut self, w: &Mat<f64>, grad: &mut [f64]) {
        let n = self.n();
        let dim = self.dim();
        let n_pairs = self.n_pairs;
        let share = self.spec.additive_share(dim, &self.theta);
        let n_inner = match &self.spec {
            KernelSpec::Additive(inner) => inner.n_components(dim),
            _ => self.components.len(),
        };
        for component in 0..self.components.len() {
            let cache = &self.components[component];
            // pair_buf[p] = W_ab λ_j(a)λ_j(b) k_j′(r²), pair_buf_u[p] = W_ab λλ k_j, and
            // row_sums[a] = Σ_{b≠a} W_ab λλ k_j (U is symmetric: column b's entries below the
            // diagonal are row b's entries right of it).
            self.row_sums.iter_mut().for_each(|sum| *sum = 0.0);
            let weights = if self.lambda.is_empty() {
                &self.unit_weights[..]
            } else {
                &self.lambda[component * n..(component + 1) * n]
            };
            let squared_exponential = self.spec.base() == super::BaseFunction::SquaredExponential;
            for b in 0..n.saturating_sub(1) {
                let pairs = column_offset(n, b)..column_offset(n, b) + (n - 1 - b);
                let (w_b, weights_a) = (&w.col_as_slice(b)[b + 1..n], &weights[b + 1..]);
                let base = &cache.base[pairs.clone()];
                let (t, u) = (&mut self.pair_buf[pairs.clone()], &mut self.pair_buf_u[pairs.clone()]);
                if squared_exponential {
                    gradient_terms_squared_exponential(w_b, weights_a, weights[b], base, t, u);
                } else {
                    gradient_terms(w_b, weights_a, weights[b], &cache.scaled[pairs.clone()], base, t, u);
                }
                let u = &self.pair_buf_u[pairs];
                self.row_sums[b] += sum(u);
                add_assign(&mut self.row_sums[b + 1..], u);
            }
            for i in self.spec.component_axes(dim, component) {
                let index = self.spec.lengthscale_index(dim, component, i).expect("the component's own axis");
                let diffs = &self.sq_diff[i * n_pairs..(i + 1) * n_pairs];
                let dot = dot(&self.pair_buf, diffs);
                grad[index] += -2.0 * cache.inv_sq_len[i] * dot;
            }
            if let Some(share) = share {
                let coefficient = if component < n_inner { -share } else { 1.0 - share };
                grad[self.theta.len() - 1] += 0.5 * coefficient * sum(&self.row_sums);
            }
            if let Some(spartan) = self.spec.spartan().filter(|_| component < n_inner) {
                // ½ Σ_a h_ji(a)·row_sums[a] for every centre coordinate i.
                for a in 0..n {
                    self.points.point_into(a, &mut self.point_buf);
                    // Σ_{p inner} λ_p(a)²: 1 − w under an additive share (1 without one, where
                    // the division is skipped so the pure Spartan gradient keeps its bits).
                    let inner_total = if share.is_some() {
                        (0..n_inner).map(|p| self.lambda[p * n + a].powi(2)).sum()
                    } else {
                        1.0
                    };
                    if inner_total == 0.0 {
                        continue;
                    }
                    for (i, (g, &x_i)) in grad.iter_mut().zip(&self.point_buf).enumerate() {
                        let c_i = self.theta[i];
                        let mean_slope: f64 = (0..n_inner)
                            .map(|p| {
                                let l = self.lambda[p * n + a];
                                l * l * spartan.log_weight_centre_slope(p, x_i, c_i)
                            })
                            .sum::<f64>()
                            / inner_total;
                        let h = spartan.log_weight_centre_slope(component, x_i, c_i) - mean_slope;
                        *g += 0.5 * h * self.row_sums[a];
                    }
                }
            }
        }
    }

    /// Recomputes r_j² and k_j of base kernel `component` from the committed θ.
    fn refresh_component(&mut self, component: usize) {
        let dim = self.dim();
        let cache = &mut self.components[component];
        for (i, inv) in cache.inv_sq_len.iter_mut().enumerate() {
            *inv =
                self.spec.lengthscale_index(dim, component, i).map_or(0.0, |k| (-2.0 * self.theta[k]).exp());
        }
        Self::scaled_distances(&self.sq_diff, self.n_pairs, &cache.inv_sq_len, &mut cache.scaled);
        self.spec.base().batch(&cache.scaled, &mut cache.base);
    }

    /// r² = Σ_i inv_sq_len[i]·sq_diff_i per pair.
    fn scaled_distances(sq_diff: &[f64], n_pairs: usize, inv_sq_len: &[f64], out: &mut [f64]) {
        out.iter_mut().for_each(|value| *value = 0.0);
        for (i, &inv) in inv_sq_len.iter().enumerate() {
            let diffs = &sq_diff[i * n_pairs..(i + 1) * n_pairs];
            for (value, &diff) in out.iter_mut().zip(diffs) {
                *value += inv * diff;
            }
        }
    }

    /// Number of Spartan local kernels (0 for a kernel without them).
    fn n_local(&self) -> usize {
        self.spec.spartan().map_or(0, SpartanSpec::n_local)
    }

    /// λ_j(x_a) for every point under `theta`, component-major into `out`.
    fn compute_weights(&mut self, theta: &[f64], out: &mut [f64]) {
        let n = self.n();
        for a in 0..n {
            self.points.point_into(a, &mut self.point_buf);
            self.spec.weights(theta, &self.point_buf, &mut self.weight_buf);
            for (component, &weight) in self.weight_buf.iter().enumerate() {
                out[component * n + a] = weight;
            }
        }
    }
}

multiversion! {
    /// One column b of the gradient terms: for each a > b (slices start at a = b + 1),
    /// `t = W_ab λ_a λ_b k′(r²)` and `u = W_ab λ_a λ_b k` for the Matérn-5/2 kernel.
    fn gradient_terms / gradient_terms_portable(
        w: &[f64],
        weights_a: &[f64],
        weight_b: f64,
        scaled: &[f64],
        base: &[f64],
        t_out: &mut [f64],
        u_out: &mut [f64],
    ) {
        let inputs = w.iter().zip(weights_a).zip(scaled).zip(base);
        for ((t, u), (((&w_ab, &weight_a), &r_sq), &k)) in t_out.iter_mut().zip(u_out.iter_mut()).zip(inputs) {
            let weighted = w_ab * weight_a * weight_b;
            *t = weighted * matern::matern52_dk_dsq_from_value(r_sq, k);
            *u = weighted * k;
        }
    }
}

multiversion! {
    /// [`gradient_terms`] for the squared-exponential kernel, whose k′(r²) = −k/2 needs no r².
    fn gradient_terms_squared_exponential / gradient_terms_squared_exponential_portable(
        w: &[f64],
        weights_a: &[f64],
        weight_b: f64,
        base: &[f64],
        t_out: &mut [f64],
        u_out: &mut [f64],
    ) {
        let inputs = w.iter().zip(weights_a).zip(base);
        for ((t, u), ((&w_ab, &weight_a), &k)) in t_out.iter_mut().zip(u_out.iter_mut()).zip(inputs) {
            let weighted = w_ab * weight_a * weight_b;
            *t = weighted * super::squared_exponential::squared_exponential_dk_dsq_from_value(k);
            *u = weighted * k;
        }
    }
}

multiversion! {
    /// Σ values, with eight independent accumulators so that it vectorizes.
    fn sum / sum_portable(values: &[f64]) -> f64 {
        let mut acc = [0.0_f64; 8];
        let mut chunks = values.chunks_exact(8);
        for chunk in &mut chunks {
            for (slot, &value) in acc.iter_mut().zip(chunk) {
                *slot += value;
            }
        }
        acc.iter().sum::<f64>() + chunks.remainder().iter().sum::<f64>()
    }
}

multiversion! {
    /// Σ a_i b_i, with eight independent accumulators so that it vectorizes.
    fn dot / dot_portable(a: &[f64], b: &[f64]) -> f64 {
        let mut acc = [0.0_f64; 8];
        let mut chunks_a = a.chunks_exact(8);
        let mut chunks_b = b.chunks_exact(8);
        for (chunk_a, chunk_b) in (&mut chunks_a).zip(&mut chunks_b) {
            for ((slot, &x), &y) in acc.iter_mut().zip(chunk_a).zip(chunk_b) {
                *slot += x * y;
            }
        }
        let tail: f64 = chunks_a.remainder().iter().zip(chunks_b.remainder()).map(|(x, y)| x * y).sum();
        acc.iter().sum::<f64>() + tail
    }
}

multiversion! {
    /// `target[i] += values[i]`.
    fn add_assign / add_assign_portable(target: &mut [f64], values: &[f64]) {
        for (slot, &value) in target.iter_mut().zip(values) {
            *slot += value;
        }
    }
}

multiversion! {
    /// `out[i] (+)= factor·weights[i]·base[i]` (added when `accumulate`), then, when `flush`,
    /// entries below [`NEGLIGIBLE_ENTRY`] set to 0: such entries are 0 to any factorization
    /// of a unit-diagonal matrix, but the products elimination forms from them would be
    /// subnormal numbers, on which x86 arithmetic is ~100× slower.
    fn weighted_product / weighted_product_portable(out: &mut [f64], weights: &[f64], base: &[f64], factor: f64, accumulate: bool, flush: bool) {
        let flush_value = |value: f64| if flush && value < NEGLIGIBLE_ENTRY { 0.0 } else { value };
        if accumulate {
            for ((slot, &k), &weight) in out.iter_mut().zip(base).zip(weights) {
                *slot = flush_value(*slot + factor * weight * k);
            }
        } else {
            for ((slot, &k), &weight) in out.iter_mut().zip(base).zip(weights) {
                *slot = flush_value(factor * weight * k);
            }
        }
    }
}

multiversion! {
    /// [`weighted_product`] of two components at once: `out[p] = flush(f₀·w₀[p]·k₀[p] +
    /// f₁·w₁[p]·k₁[p])` (flushed when `flush`), evaluated exactly as the write-then-accumulate
    /// pair of calls would.
    fn weighted_pair / weighted_pair_portable(out: &mut [f64], weights: [&[f64]; 2], base: [&[f64]; 2], factor: [f64; 2], flush: bool) {
        let inputs = weights[0].iter().zip(base[0]).zip(weights[1]).zip(base[1]);
        for (slot, (((&w0, &k0), &w1), &k1)) in out.iter_mut().zip(inputs) {
            let first = factor[0] * w0 * k0;
            let value = first + factor[1] * w1 * k1;
            *slot = if flush && value < NEGLIGIBLE_ENTRY { 0.0 } else { value };
        }
    }
}

multiversion! {
    /// `out[p] += squared_weight·base[p]`, then flushed as in [`weighted_product`] when
    /// `flush`: a component whose weight is the same at every point, where λ_b·λ_a·k is
    /// (λ·λ)·k, so the same bits as [`weighted_product`] with constant weights.
    fn uniform_weighted_sum / uniform_weighted_sum_portable(out: &mut [f64], base: &[f64], squared_weight: f64, flush: bool) {
        for (slot, &k) in out.iter_mut().zip(base) {
            let value = *slot + squared_weight * k;
            *slot = if flush && value < NEGLIGIBLE_ENTRY { 0.0 } else { value };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::SpartanSpec;
    use approx::assert_relative_eq;
    use rand::{Rng, SeedableRng};

    fn random_points(n: usize, dim: usize, seed: u64) -> PointSet {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let rows: Vec<Vec<f64>> = (0..n).map(|_| (0..dim).map(|_| rng.random::<f64>()).collect()).collect();
        PointSet::from_rows(dim, rows.iter().map(Vec::as_slice)).expect("rows have length dim")
    }

    fn funnel() -> KernelSpec {
        KernelSpec::Spartan(SpartanSpec { local_widths: vec![0.05, 0.3], ..SpartanSpec::default() })
    }

    fn theta_for(spec: &KernelSpec, dim: usize) -> Vec<f64> {
        (0..spec.n_hyperparameters(dim))
            .map(|k| match spec.role(dim, k) {
                CoordinateRole::Centre { dim } => 0.3 + 0.1 * dim as f64,
                CoordinateRole::LogLengthscale { component, dim } => {
                    -1.5 + 0.4 * component as f64 + 0.2 * dim as f64
                }
                CoordinateRole::AdditiveShare => -0.4,
            })
            .collect()
    }

    fn additive(inner: KernelSpec) -> KernelSpec {
        KernelSpec::Additive(Box::new(inner))
    }

    fn assert_matches_definition(kernel: &TrainingKernel, out: &Mat<f64>, diag_add: f64) {
        let n = kernel.n();
        for b in 0..n {
            for a in b..n {
                let expected =
                    kernel.spec().eval(kernel.theta(), &kernel.points().point(a), &kernel.points().point(b))
                        + if a == b { diag_add } else { 0.0 };
                assert_relative_eq!(out[(a, b)], expected, max_relative = 1e-12, epsilon = 1e-14);
            }
        }
    }

    #[test]
    fn assembled_matrix_matches_the_pointwise_definition() {
        for spec in [
            KernelSpec::Matern52Ard,
            KernelSpec::SquaredExponentialArd,
            KernelSpec::Spartan(SpartanSpec::default()),
            funnel(),
            additive(KernelSpec::Matern52Ard),
            additive(KernelSpec::SquaredExponentialArd),
            additive(KernelSpec::Spartan(SpartanSpec::default())),
            additive(funnel()),
        ] {
            let points = random_points(9, 3, 1);
            let theta = theta_for(&spec, 3);
            let mut kernel = TrainingKernel::new(spec, points, &theta);
            let mut out = Mat::zeros(9, 9);
            kernel.assemble(0.25, out.as_mut());
            assert_matches_definition(&kernel, &out, 0.25);
        }
    }

    #[test]
    fn staged_and_committed_updates_match_a_fresh_computation() {
        for spec in [
            KernelSpec::Matern52Ard,
            KernelSpec::SquaredExponentialArd,
            KernelSpec::Spartan(SpartanSpec::default()),
            funnel(),
            additive(KernelSpec::Matern52Ard),
            additive(KernelSpec::SquaredExponentialArd),
            additive(KernelSpec::Spartan(SpartanSpec::default())),
            additive(funnel()),
        ] {
            let dim = 2;
            let points = random_points(7, dim, 2);
            let theta = theta_for(&spec, dim);
            let mut kernel = TrainingKernel::new(spec.clone(), points.clone(), &theta);
            let mut staged = Mat::zeros(7, 7);
            let mut fresh = Mat::zeros(7, 7);
            let mut current = theta.clone();
            for (round, coord) in (0..theta.len()).chain(0..theta.len()).enumerate() {
                let value = current[coord] + 0.3 * if round % 2 == 0 { 1.0 } else { -0.7 };
                kernel.stage(coord, value);
                kernel.assemble_staged(0.0, staged.as_mut());
                let mut candidate = current.clone();
                candidate[coord] = value;
                TrainingKernel::new(spec.clone(), points.clone(), &candidate).assemble(0.0, fresh.as_mut());
                for b in 0..7 {
                    for a in b..7 {
                        assert_relative_eq!(
                            staged[(a, b)],
                            fresh[(a, b)],
                            max_relative = 1e-12,
                            epsilon = 1e-14
                        );
                    }
                }
                // Accept every other candidate; the rejected ones must leave no trace.
                if round % 2 == 0 {
                    kernel.commit_staged();
                    current = candidate;
                }
                assert_eq!(kernel.theta(), current.as_slice());
                kernel.assemble(0.0, staged.as_mut());
                TrainingKernel::new(spec.clone(), points.clone(), &current).assemble(0.0, fresh.as_mut());
                for b in 0..7 {
                    for a in b..7 {
                        assert_relative_eq!(
                            staged[(a, b)],
                            fresh[(a, b)],
                            max_relative = 1e-12,
                            epsilon = 1e-14
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn simd_helpers_match_their_baseline_versions() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let values: Vec<f64> = (0..203).map(|_| rng.random::<f64>() - 0.3).collect();
        let other: Vec<f64> = (0..203).map(|_| rng.random::<f64>()).collect();
        assert_relative_eq!(sum(&values), sum_portable(&values), max_relative = 1e-13);
        assert_relative_eq!(dot(&values, &other), dot_portable(&values, &other), max_relative = 1e-13);
        let (mut fast, mut slow) = (values.clone(), values.clone());
        add_assign(&mut fast, &other);
        add_assign_portable(&mut slow, &other);
        assert_eq!(fast, slow);
        for (accumulate, flush) in [(false, false), (true, true), (false, true)] {
            let (mut fast, mut slow) = (values.clone(), values.clone());
            weighted_product(&mut fast, &other, &values, 0.7, accumulate, flush);
            weighted_product_portable(&mut slow, &other, &values, 0.7, accumulate, flush);
            assert_eq!(fast, slow);
        }
        let (mut t_fast, mut u_fast, mut t_slow, mut u_slow) =
            (vec![0.0; 203], vec![0.0; 203], vec![0.0; 203], vec![0.0; 203]);
        let r_sq: Vec<f64> = other.iter().map(|v| v * 3.0).collect();
        let k: Vec<f64> = r_sq.iter().map(|&r| matern::matern52_from_sq(r)).collect();
        gradient_terms(&values, &other, 0.4, &r_sq, &k, &mut t_fast, &mut u_fast);
        gradient_terms_portable(&values, &other, 0.4, &r_sq, &k, &mut t_slow, &mut u_slow);
        for (a, b) in t_fast.iter().chain(&u_fast).zip(t_slow.iter().chain(&u_slow)) {
            assert_relative_eq!(*a, *b, max_relative = 1e-14, epsilon = 1e-300);
        }
        gradient_terms_squared_exponential(&values, &other, 0.4, &k, &mut t_fast, &mut u_fast);
        gradient_terms_squared_exponential_portable(&values, &other, 0.4, &k, &mut t_slow, &mut u_slow);
        for (a, b) in t_fast.iter().chain(&u_fast).zip(t_slow.iter().chain(&u_slow)) {
            assert_relative_eq!(*a, *b, max_relative = 1e-14, epsilon = 1e-300);
        }
    }

    #[test]
    fn gradient_contraction_matches_finite_differences() {
        // f(θ) = ½ Σ_ab W_ab K_ab(θ) for a fixed symmetric W; ∂f/∂θ_k = ½ tr(W ∂K/∂θ_k).
        for spec in [
            KernelSpec::Matern52Ard,
            KernelSpec::SquaredExponentialArd,
            KernelSpec::Spartan(SpartanSpec::default()),
            funnel(),
            additive(KernelSpec::Matern52Ard),
            additive(KernelSpec::SquaredExponentialArd),
            additive(KernelSpec::Spartan(SpartanSpec::default())),
            additive(funnel()),
        ] {
            let dim = 2;
            let n = 8;
            let points = random_points(n, dim, 3);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
            let mut w = Mat::<f64>::zeros(n, n);
            for b in 0..n {
                for a in b..n {
                    let value = rng.random::<f64>() - 0.5;
                    w[(a, b)] = value;
                    w[(b, a)] = value;
                }
            }
            let theta = theta_for(&spec, dim);
            let contraction = |theta: &[f64]| {
                let mut kernel = TrainingKernel::new(spec.clone(), points.clone(), theta);
                let mut k = Mat::zeros(n, n);
                kernel.assemble(0.0, k.as_mut());
                let mut total = 0.0;
                for b in 0..n {
                    for a in b..n {
                        let factor = if a == b { 0.5 } else { 1.0 };
                        total += factor * w[(a, b)] * k[(a, b)];
                    }
                }
                total
            };
            let mut kernel = TrainingKernel::new(spec.clone(), points.clone(), &theta);
            let mut grad = vec![0.0; theta.len()];
            kernel.accumulate_gradient(&w, &mut grad);
            for coord in 0..theta.len() {
                let h = 1e-6;
                let mut plus = theta.clone();
                plus[coord] += h;
                let mut minus = theta.clone();
                minus[coord] -= h;
                let numeric = (contraction(&plus) - contraction(&minus)) / (2.0 * h);
                assert_relative_eq!(grad[coord], numeric, max_relative = 1e-6, epsilon = 1e-8);
            }
        }
    }

    /// The additive mix's long passes give the bits of the column-by-column assembly, at the
    /// committed θ and at staged candidates of each kind, with entries small enough to flush.
    #[test]
    fn the_additive_assembly_equals_the_column_by_column_one_bit_for_bit() {
        let bits = |m: &Mat<f64>| {
            let n = m.nrows();
            (0..n)
                .flat_map(|b| (b..n).map(move |a| (a, b)))
                .map(|(a, b)| m[(a, b)].to_bits())
                .collect::<Vec<_>>()
        };
        for (spec, dim) in [
            (additive(KernelSpec::Spartan(SpartanSpec::default())), 4),
            (additive(funnel()), 3),
            (additive(KernelSpec::Matern52Ard), 3),
            (additive(KernelSpec::Matern52Ard), 1),
            (additive(KernelSpec::SquaredExponentialArd), 2),
        ] {
            // Short lengthscales, so that far pairs' entries fall below NEGLIGIBLE_ENTRY, and
            // five near-copies, so that some do not.
            let random = random_points(18, dim, 5);
            let rows: Vec<Vec<f64>> = (0..18)
                .map(|a| random.point(a))
                .chain((0..5).map(|a| random.point(a).iter().map(|x| x + 1e-5).collect()))
                .collect();
            let n = rows.len();
            let points =
                PointSet::from_rows(dim, rows.iter().map(Vec::as_slice)).expect("rows have length dim");
            let theta: Vec<f64> = theta_for(&spec, dim)
                .iter()
                .enumerate()
                .map(|(k, &v)| {
                    if matches!(spec.role(dim, k), CoordinateRole::LogLengthscale { .. }) {
                        v - 7.0
                    } else {
                        v
                    }
                })
                .collect();
            let mut kernel = TrainingKernel::new(spec.clone(), points, &theta);
            let last_additive_lengthscale = spec.lengthscale_index(dim, spec.n_components(dim) - 1, dim - 1);
            let stages = [
                None,
                Some((0, theta[0] - 0.5)),
                Some((theta.len() - 1, 0.7)),
                last_additive_lengthscale.map(|k| (k, -9.0)),
            ];
            for stage in stages {
                if let Some((coord, value)) = stage {
                    kernel.stage(coord, value);
                }
                let (mut fast, mut reference) = (Mat::zeros(n, n), Mat::zeros(n, n));
                kernel.assemble_staged(0.125, fast.as_mut());
                let (lambda, replaced) = match kernel.staged {
                    Staged::Nothing => (&kernel.lambda, None),
                    Staged::Weights { .. } => (&kernel.staged_lambda, None),
                    Staged::Lengthscale { component, .. } => {
                        (&kernel.lambda, Some((component, &kernel.staged_base)))
                    }
                };
                let base_of = |component: usize| match replaced {
                    Some((replaced_component, base)) if replaced_component == component => base.as_slice(),
                    _ => kernel.components[component].base.as_slice(),
                };
                kernel.assemble_per_column(lambda, base_of, 0.125, reference.as_mut());
                assert_eq!(bits(&fast), bits(&reference), "{spec:?} at d = {dim}, staged {stage:?}");
                let off_diagonal = || (0..n).flat_map(|b| (b + 1..n).map(move |a| (a, b)));
                assert!(
                    off_diagonal().any(|(a, b)| fast[(a, b)] == 0.0),
                    "some entries are flushed: min {:e}",
                    off_diagonal().map(|(a, b)| fast[(a, b)]).fold(f64::INFINITY, f64::min)
                );
                assert!(off_diagonal().any(|(a, b)| fast[(a, b)] > 1e-3), "some entries are not");
            }
        }
    }

    #[test]
    fn uniform_weights_in_one_long_pass_equal_the_weighted_product_bit_for_bit() {
        let len = 37;
        let weight = 0.3_f64.sqrt();
        let weights = vec![weight; len];
        let base: Vec<f64> =
            (0..len).map(|i| if i % 5 == 0 { 1e-101 } else { (-0.4 * i as f64).exp() }).collect();
        let start: Vec<f64> = (0..len).map(|i| 1e-3 * i as f64).collect();
        for flush in [false, true] {
            let mut expected = start.clone();
            weighted_product(&mut expected, &weights, &base, weight, true, flush);
            let (mut fast, mut portable) = (start.clone(), start.clone());
            uniform_weighted_sum(&mut fast, &base, weight * weight, flush);
            uniform_weighted_sum_portable(&mut portable, &base, weight * weight, flush);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&fast), bits(&expected), "flush {flush}");
            assert_eq!(bits(&portable), bits(&expected), "flush {flush}");
        }
    }

    #[test]
    fn the_fused_two_component_assembly_equals_the_two_passes_bit_for_bit() {
        let len = 45;
        let w0: Vec<f64> = (0..len).map(|i| if i % 9 == 0 { 0.0 } else { 1e-30 * i as f64 }).collect();
        let w1: Vec<f64> = (0..len).map(|i| 1.0 - 0.01 * i as f64).collect();
        let k0: Vec<f64> = (0..len).map(|i| 1.0 / (1.0 + i as f64)).collect();
        let k1: Vec<f64> =
            (0..len).map(|i| if i == 7 { f64::NAN } else { (-0.3 * i as f64).exp() }).collect();
        let mut two_passes = vec![0.0; len];
        weighted_product(&mut two_passes, &w0, &k0, 0.7, false, false);
        weighted_product(&mut two_passes, &w1, &k1, 0.9, true, true);
        let (mut fused, mut portable) = (vec![0.0; len], vec![0.0; len]);
        weighted_pair(&mut fused, [&w0, &w1], [&k0, &k1], [0.7, 0.9], true);
        weighted_pair_portable(&mut portable, [&w0, &w1], [&k0, &k1], [0.7, 0.9], true);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&fused), bits(&two_passes));
        assert_eq!(bits(&portable), bits(&two_passes));
    }
}
