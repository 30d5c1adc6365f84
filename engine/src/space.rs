//! The search space, and the one place where user units meet the unit cube.
//!
//! All modelling happens on [0, 1]^d ([`UnitPoint`]); users, the API and evaluators see
//! their own units ([`UserPoint`]). Mixing the two fails to compile. LINEAR doubles map
//! affinely, LOG doubles affinely in log space, and integers map their range
//! [min − 0.5, max + 0.5] onto the cube so that every integer owns an equal share of it;
//! rounding happens only on the way back to user units.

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
#[derive(Debug, Clone, Copy, PartialEq)]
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
}

/// One named dimension of the search space.
#[derive(Debug, Clone, PartialEq)]
pub struct Parameter {
    /// Unique name within the study.
    pub name: String,
    /// Type and bounds.
    pub kind: ParameterKind,
}

/// One reason a proposed search space is invalid, naming the field to fix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Violation {
    /// Path of the offending field, e.g. `parameters[2].double.min`.
    pub field: String,
    /// What is wrong and what would be accepted.
    pub message: String,
}

impl std::fmt::Display for Violation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.field, self.message)
    }
}

/// A validated search space: at least one parameter, unique valid names, sane bounds.
/// Once built, the engine never re-checks it.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchSpace {
    parameters: Vec<Parameter>,
}

/// Whether `name` matches `[A-Za-z_][A-Za-z0-9_.-]{0,63}`.
pub fn is_valid_parameter_name(name: &str) -> bool {
    let mut chars = name.chars();
    let Some(first) = chars.next() else { return false };
    name.len() <= 64
        && (first.is_ascii_alphabetic() || first == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '-'))
}

impl SearchSpace {
    /// Validates `parameters`, reporting every violation at once.
    pub fn new(parameters: Vec<Parameter>) -> Result<Self, Vec<Violation>> {
        let mut violations = Vec::new();
        if parameters.is_empty() {
            violations.push(Violation {
                field: "parameters".into(),
                message: "a study needs at least one parameter".into(),
            });
        }
        let mut seen = std::collections::HashSet::new();
        for (idx, parameter) in parameters.iter().enumerate() {
            let field = |suffix: &str| format!("parameters[{idx}]{suffix}");
            if !is_valid_parameter_name(&parameter.name) {
                violations.push(Violation {
                    field: field(".name"),
                    message: format!("name {:?} must match [A-Za-z_][A-Za-z0-9_.-]{{0,63}}", parameter.name),
                });
            } else if !seen.insert(parameter.name.as_str()) {
                violations.push(Violation {
                    field: field(".name"),
                    message: format!("duplicate parameter name {:?}", parameter.name),
                });
            }
            match parameter.kind {
                ParameterKind::Double { min, max, scale } => {
                    if !min.is_finite() || !max.is_finite() {
                        violations.push(Violation {
                            field: field(".double"),
                            message: format!("bounds must be finite, got [{min}, {max}]"),
                        });
                    } else if min >= max {
                        violations.push(Violation {
                            field: field(".double"),
                            message: format!("min must be less than max, got [{min}, {max}]"),
                        });
                    } else if scale == Scale::Log && min <= 0.0 {
                        violations.push(Violation {
                            field: field(".double.min"),
                            message: format!("LOG scale needs min > 0, got {min}"),
                        });
                    }
                }
                ParameterKind::Integer { min, max } => {
                    if min > max {
                        violations.push(Violation {
                            field: field(".integer"),
                            message: format!("min must not exceed max, got [{min}, {max}]"),
                        });
                    }
                }
            }
        }
        if violations.is_empty() {
            Ok(Self { parameters })
        } else {
            Err(violations)
        }
    }

    /// The parameters in spec order.
    pub fn parameters(&self) -> &[Parameter] {
        &self.parameters
    }

    /// Number of dimensions d.
    pub fn dim(&self) -> usize {
        self.parameters.len()
    }

    /// Maps user units to the unit cube. Values outside the bounds map outside [0, 1].
    pub fn to_unit(&self, x: &UserPoint) -> UnitPoint {
        UnitPoint(
            self.parameters
                .iter()
                .zip(&x.0)
                .map(|(parameter, &value)| match parameter.kind {
                    ParameterKind::Double { min, max, scale: Scale::Linear } => (value - min) / (max - min),
                    ParameterKind::Double { min, max, scale: Scale::Log } => {
                        (value.ln() - min.ln()) / (max.ln() - min.ln())
                    }
                    ParameterKind::Integer { min, max } => {
                        (value - (min as f64 - 0.5)) / ((max - min) as f64 + 1.0)
                    }
                })
                .collect(),
        )
    }

    /// Maps a unit-cube point to user units, clamping to the bounds and rounding integers.
    /// Use this for points the engine proposes: they are always inside the box.
    pub fn to_user(&self, x: &UnitPoint) -> UserPoint {
        UserPoint(
            self.parameters
                .iter()
                .zip(&x.0)
                .map(|(parameter, &u)| {
                    let u = u.clamp(0.0, 1.0);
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
                    }
                })
                .collect(),
        )
    }

    /// Maps a unit-cube point to user units without clamping or rounding, for executed
    /// parameters (a perturbed point may leave the box; that is what really happened).
    pub fn to_user_unclamped(&self, x: &UnitPoint) -> UserPoint {
        UserPoint(
            self.parameters
                .iter()
                .zip(&x.0)
                .map(|(parameter, &u)| match parameter.kind {
                    ParameterKind::Double { min, max, scale: Scale::Linear } => min + u * (max - min),
                    ParameterKind::Double { min, max, scale: Scale::Log } => {
                        (min.ln() + u * (max.ln() - min.ln())).exp()
                    }
                    ParameterKind::Integer { min, max } => min as f64 - 0.5 + u * ((max - min) as f64 + 1.0),
                })
                .collect(),
        )
    }

    /// Checks that `x` lies within the bounds (integers integral), naming the first
    /// offending parameter. Used for user-supplied trials (AddTrials).
    pub fn check_in_bounds(&self, x: &UserPoint) -> Result<(), String> {
        if x.0.len() != self.dim() {
            return Err(format!("expected {} values, got {}", self.dim(), x.0.len()));
        }
        for (parameter, &value) in self.parameters.iter().zip(&x.0) {
            let ok = match parameter.kind {
                ParameterKind::Double { min, max, .. } => value.is_finite() && (min..=max).contains(&value),
                ParameterKind::Integer { min, max } => {
                    value.is_finite() && value.fract() == 0.0 && (min as f64..=max as f64).contains(&value)
                }
            };
            if !ok {
                let range = match parameter.kind {
                    ParameterKind::Double { min, max, .. } => format!("a number in [{min}, {max}]"),
                    ParameterKind::Integer { min, max } => format!("an integer in [{min}, {max}]"),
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
