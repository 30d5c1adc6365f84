//! The search space, and the one place where user units meet the unit cube.
//!
//! All modelling happens on [0, 1]^d ([`UnitPoint`]); users, the API and evaluators see
//! their own units ([`UserPoint`]). Mixing the two fails to compile. LINEAR doubles map
//! affinely, LOG doubles affinely in log space, and integers map their range
//! [min − 0.5, max + 0.5] onto the cube so that every integer owns an equal share of it;
//! rounding happens only on the way back to user units.
//!
//! A categorical parameter with k values is k axes of the cube, one-hot: value i is the
//! vertex with a 1 on its i-th axis. A GP on these axes learns how alike the values are (one
//! lengthscale per value) and imposes no order on them, which an index on one axis would.
//! A proposal anywhere in the block means the value of its largest coordinate (the
//! relaxation BoTorch and SMAC use); the acquisition is evaluated at that vertex
//! ([`SearchSpace::snap`]), so what is scored is what will run. In a [`UserPoint`] the
//! parameter's coordinate is the index of its value. So `d` below is the cube's dimension,
//! which exceeds the parameter count when a space has categoricals.

/// A point in the unit cube [0, 1]^d, where the GP, sigma points and MCMC live.
/// Coordinates may lie slightly outside the cube (sigma points are not clipped).
#[derive(Debug, Clone, PartialEq)]
pub struct UnitPoint(pub Vec<f64>);

/// A point in the study's own units, one coordinate per parameter in spec order.
#[derive(Debug, Clone, PartialEq)]
pub struct UserPoint(pub Vec<f64>);

/// How a double parameter maps to the unit interval.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scale {
    /// Uniform in [min, max].
    Linear,
    /// Uniform in [ln min, ln max]; needs min > 0.
    Log,
}

/// A parameter's type and bounds.
#[derive(Debug, Clone, PartialEq)]
pub enum ParameterKind {
    /// A continuous parameter in [min, max].
    Double {
        /// Lower bound.
        min: f64,
        /// Upper bound, > min.
        max: f64,
        /// Linear or log mapping.
        scale: Scale,
    },
    /// An integer parameter in [min, max], both included.
    Integer {
        /// Lower bound.
        min: i64,
        /// Upper bound, ≥ min.
        max: i64,
    },
    /// One of a few named values; one-hot on `values.len()` axes of the cube.
    Categorical {
        /// The values; a user point holds the index of one.
        values: Vec<String>,
    },
}

impl ParameterKind {
    /// The kind as robopt-rules checks it.
    fn view(&self) -> robopt_rules::KindView<'_> {
        match self {
            &ParameterKind::Double { min, max, scale } => {
                robopt_rules::KindView::Double { min, max, log: scale == Scale::Log }
            }
            // Engine bounds are i64; the rules see them as the doubles they travel as.
            &ParameterKind::Integer { min, max } => {
                robopt_rules::KindView::Integer { min: min as f64, max: max as f64 }
            }
            ParameterKind::Categorical { values } => robopt_rules::KindView::Categorical { values },
        }
    }

    /// How many axes of the unit cube the parameter spans.
    pub fn unit_axes(&self) -> usize {
        self.view().unit_axes()
    }
}

/// One named dimension of the search space.
#[derive(Debug, Clone, PartialEq)]
pub struct Parameter {
    /// Unique name within the study.
    pub name: String,
    /// Type and bounds.
    pub kind: ParameterKind,
}

/// One reason a proposed search space is invalid, naming the field to fix. The rules are
/// robopt-rules', shared with the server, the client and the evaluators.
pub use robopt_rules::FieldViolation as Violation;

/// A validated search space: at least one parameter, unique valid names, sane bounds.
/// Once built, the engine never re-checks it.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchSpace {
    parameters: Vec<Parameter>,
    /// The first unit-cube axis of each parameter (categoricals span several).
    offsets: Vec<usize>,
    /// The cube's dimension d: Σ of every parameter's axes.
    unit_dim: usize,
}

/// The index of the largest of `block` (the first on ties): the value a one-hot block means.
fn argmax(block: &[f64]) -> usize {
    let mut best = 0;
    for (i, &v) in block.iter().enumerate() {
        if v > block[best] {
            best = i;
        }
    }
    best
}

impl SearchSpace {
    /// Validates `parameters` by robopt-rules, reporting every violation at once.
    pub fn new(parameters: Vec<Parameter>) -> Result<Self, Vec<Violation>> {
        let violations = robopt_rules::parameters(parameters.iter().map(|parameter| {
            robopt_rules::ParameterView { name: &parameter.name, kind: Some(parameter.kind.view()) }
        }));
        if !violations.is_empty() {
            return Err(violations);
        }
        let mut offsets = Vec::with_capacity(parameters.len());
        let mut unit_dim = 0;
        for parameter in &parameters {
            offsets.push(unit_dim);
            unit_dim += parameter.kind.unit_axes();
        }
        Ok(Self { parameters, offsets, unit_dim })
    }

    /// The parameters in spec order.
    pub fn parameters(&self) -> &[Parameter] {
        &self.parameters
    }

    /// Dimension d of the unit cube the model works in: the number of parameters, plus
    /// k − 1 for each categorical of k values.
    pub fn dim(&self) -> usize {
        self.unit_dim
    }

    /// The unit-cube axes of each categorical parameter, as ranges: the blocks
    /// [`Self::snap`] rounds to a vertex.
    pub fn categorical_blocks(&self) -> Vec<std::ops::Range<usize>> {
        self.parameters
            .iter()
            .zip(&self.offsets)
            .filter(|(p, _)| matches!(p.kind, ParameterKind::Categorical { .. }))
            .map(|(p, &offset)| offset..offset + p.kind.unit_axes())
            .collect()
    }

    /// Input noise per unit-cube axis from one value per parameter: a categorical's axes get
    /// 0, since noise in how a policy is executed never changes which value it has.
    pub fn unit_noise(&self, per_parameter: &[f64]) -> Vec<f64> {
        let mut noise = Vec::with_capacity(self.unit_dim);
        for (parameter, &sigma) in self.parameters.iter().zip(per_parameter) {
            match parameter.kind {
                ParameterKind::Categorical { .. } => {
                    noise.extend(std::iter::repeat_n(0.0, parameter.kind.unit_axes()))
                }
                _ => noise.push(sigma),
            }
        }
        noise
    }

    /// Maps user units to the unit cube. Values outside the bounds map outside [0, 1]; a
    /// categorical index maps to its one-hot vertex (an index that is no value's, to none).
    pub fn to_unit(&self, x: &UserPoint) -> UnitPoint {
        let mut unit = Vec::with_capacity(self.unit_dim);
        for (index, (parameter, &value)) in self.parameters.iter().zip(&x.0).enumerate() {
            match &parameter.kind {
                ParameterKind::Categorical { values } => {
                    unit.extend((0..values.len()).map(|i| if value == i as f64 { 1.0 } else { 0.0 }))
                }
                _ => unit.extend(self.to_unit_axis(index, value)),
            }
        }
        UnitPoint(unit)
    }

    /// The unit-cube coordinate of `value` of numeric parameter `index` (its one axis), as
    /// [`Self::to_unit`] maps it; `None` for a categorical parameter.
    pub fn to_unit_axis(&self, index: usize, value: f64) -> Option<f64> {
        let parameter = self.parameters.get(index)?;
        match parameter.kind {
            ParameterKind::Double { min, max, scale: Scale::Linear } => Some((value - min) / (max - min)),
            ParameterKind::Double { min, max, scale: Scale::Log } => {
                Some((value.ln() - min.ln()) / (max.ln() - min.ln()))
            }
            ParameterKind::Integer { min, max } => {
                Some((value - (min as f64 - 0.5)) / ((max - min) as f64 + 1.0))
            }
            ParameterKind::Categorical { .. } => None,
        }
    }

    /// Maps a unit-cube point to user units, clamping to the bounds, rounding integers and
    /// reading a categorical block as the index of its largest coordinate. Use this for
    /// points the engine proposes: they are always inside the box.
    pub fn to_user(&self, x: &UnitPoint) -> UserPoint {
        UserPoint(
            self.parameters
                .iter()
                .zip(&self.offsets)
                .map(|(parameter, &offset)| {
                    let u = x.0[offset].clamp(0.0, 1.0);
                    match parameter.kind {
                        ParameterKind::Double { min, max, scale: Scale::Linear } => {
                            (min + u * (max - min)).clamp(min, max)
                        }
                        // The endpoints map exactly: exp(ln min) need not equal min.
                        ParameterKind::Double { min, scale: Scale::Log, .. } if u == 0.0 => min,
                        ParameterKind::Double { max, scale: Scale::Log, .. } if u == 1.0 => max,
                        ParameterKind::Double { min, max, scale: Scale::Log } => {
                            (min.ln() + u * (max.ln() - min.ln())).exp().clamp(min, max)
                        }
                        ParameterKind::Integer { min, max } => {
                            let span = (max - min) as f64 + 1.0;
                            (min as f64 - 0.5 + u * span).round().clamp(min as f64, max as f64)
                        }
                        ParameterKind::Categorical { ref values } => {
                            argmax(&x.0[offset..offset + values.len()]) as f64
                        }
                    }
                })
                .collect(),
        )
    }

    /// Maps a unit-cube point to user units without clamping or rounding, for executed
    /// parameters (a perturbed point may leave the box; that is what really happened).
    /// Categoricals are never perturbed: their block reads as its value.
    pub fn to_user_unclamped(&self, x: &UnitPoint) -> UserPoint {
        UserPoint(
            self.parameters
                .iter()
                .zip(&self.offsets)
                .map(|(parameter, &offset)| {
                    let u = x.0[offset];
                    match parameter.kind {
                        ParameterKind::Double { min, max, scale: Scale::Linear } => min + u * (max - min),
                        ParameterKind::Double { min, max, scale: Scale::Log } => {
                            (min.ln() + u * (max.ln() - min.ln())).exp()
                        }
                        ParameterKind::Integer { min, max } => {
                            min as f64 - 0.5 + u * ((max - min) as f64 + 1.0)
                        }
                        ParameterKind::Categorical { ref values } => {
                            argmax(&x.0[offset..offset + values.len()]) as f64
                        }
                    }
                })
                .collect(),
        )
    }

    /// Rounds every categorical block of the row-major points `points` (`m × d`) to the
    /// one-hot vertex of its value, in place; other coordinates are untouched. The
    /// acquisition is evaluated at snapped points, so it scores what would run.
    pub fn snap(blocks: &[std::ops::Range<usize>], dim: usize, points: &mut [f64]) {
        if blocks.is_empty() || dim == 0 {
            return;
        }
        for point in points.chunks_exact_mut(dim) {
            for block in blocks {
                let slot = &mut point[block.clone()];
                let best = argmax(slot);
                for (i, v) in slot.iter_mut().enumerate() {
                    *v = if i == best { 1.0 } else { 0.0 };
                }
            }
        }
    }

    /// Checks that `x` lies within the bounds (integers integral, categoricals the index of
    /// a value), naming the first offending parameter. Used for user-supplied trials.
    pub fn check_in_bounds(&self, x: &UserPoint) -> Result<(), String> {
        if x.0.len() != self.parameters.len() {
            return Err(format!("expected {} values, got {}", self.parameters.len(), x.0.len()));
        }
        for (parameter, &value) in self.parameters.iter().zip(&x.0) {
            let ok = match parameter.kind {
                ParameterKind::Double { min, max, .. } => value.is_finite() && (min..=max).contains(&value),
                ParameterKind::Integer { min, max } => {
                    value.is_finite() && value.fract() == 0.0 && (min as f64..=max as f64).contains(&value)
                }
                ParameterKind::Categorical { ref values } => {
                    value.fract() == 0.0 && (0.0..values.len() as f64).contains(&value)
                }
            };
            if !ok {
                let range = match &parameter.kind {
                    ParameterKind::Double { min, max, .. } => format!("a number in [{min}, {max}]"),
                    ParameterKind::Integer { min, max } => format!("an integer in [{min}, {max}]"),
                    ParameterKind::Categorical { values } => format!("one of {values:?}"),
                };
                return Err(format!("parameter {:?} = {value} is not {range}", parameter.name));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn space() -> SearchSpace {
        SearchSpace::new(vec![
            Parameter {
                name: "gain".into(),
                kind: ParameterKind::Double { min: -2.0, max: 6.0, scale: Scale::Linear },
            },
            Parameter {
                name: "rate".into(),
                kind: ParameterKind::Double { min: 1e-3, max: 1e1, scale: Scale::Log },
            },
            Parameter { name: "steps".into(), kind: ParameterKind::Integer { min: 1, max: 4 } },
        ])
        .expect("valid space")
    }

    #[test]
    fn unit_and_user_units_round_trip() {
        let space = space();
        let x = UserPoint(vec![1.0, 0.1, 3.0]);
        let u = space.to_unit(&x);
        assert_relative_eq!(u.0[0], 0.375);
        assert_relative_eq!(u.0[1], 0.5, epsilon = 1e-12);
        assert_relative_eq!(u.0[2], 0.625);
        let back = space.to_user(&u);
        assert_relative_eq!(back.0[0], 1.0);
        assert_relative_eq!(back.0[1], 0.1, epsilon = 1e-12);
        assert_eq!(back.0[2], 3.0);
    }

    #[test]
    fn every_integer_owns_an_equal_share_of_the_unit_interval() {
        let space = space();
        let mut counts = [0usize; 4];
        for i in 0..4000 {
            let u = UnitPoint(vec![0.5, 0.5, (i as f64 + 0.5) / 4000.0]);
            counts[space.to_user(&u).0[2] as usize - 1] += 1;
        }
        assert_eq!(counts, [1000; 4]);
    }

    #[test]
    fn proposals_are_clamped_but_executed_points_are_not() {
        let space = space();
        let u = UnitPoint(vec![1.1, -0.1, 1.2]);
        assert_eq!(space.to_user(&u).0, vec![6.0, 1e-3, 4.0]);
        assert_relative_eq!(space.to_user_unclamped(&u).0[0], 6.8);
    }

    #[test]
    fn every_violation_is_reported_at_once() {
        let violations = SearchSpace::new(vec![
            Parameter {
                name: "9bad".into(),
                kind: ParameterKind::Double { min: 1.0, max: 1.0, scale: Scale::Linear },
            },
            Parameter {
                name: "a".into(),
                kind: ParameterKind::Double { min: 0.0, max: 1.0, scale: Scale::Log },
            },
            Parameter {
                name: "a".into(),
                kind: ParameterKind::Double { min: f64::NAN, max: 1.0, scale: Scale::Linear },
            },
            Parameter { name: "n".into(), kind: ParameterKind::Integer { min: 3, max: 2 } },
        ])
        .expect_err("invalid space");
        let fields: Vec<_> = violations.iter().map(|v| v.field.as_str()).collect();
        assert_eq!(
            fields,
            [
                "parameters[0].name",
                "parameters[0].double",
                "parameters[1].double.min",
                "parameters[2].name",
                "parameters[2].double",
                "parameters[3].integer"
            ]
        );
        assert!(SearchSpace::new(vec![]).is_err());
    }

    #[test]
    fn bounds_check_names_the_offending_parameter() {
        let space = space();
        assert!(space.check_in_bounds(&UserPoint(vec![0.0, 1.0, 2.0])).is_ok());
        let err = space.check_in_bounds(&UserPoint(vec![0.0, 1.0, 2.5])).expect_err("not integral");
        assert!(err.contains("steps"), "{err}");
        let err = space.check_in_bounds(&UserPoint(vec![7.0, 1.0, 2.0])).expect_err("out of range");
        assert!(err.contains("gain"), "{err}");
    }
}
