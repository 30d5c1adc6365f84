//! Robot pushing, `push3` and `push4` (docs/design.md §5.6–5.8; Wang & Jegelka 2017, the RA-L
//! runner's goal (4.0, 1.5)): a rectangular hand is driven toward the origin for
//! ⌊10·t_r⌋ steps and pushes a round object; the cost is the object's final distance to the
//! goal, to minimize. The physics is `robopt-pushworld`'s Box2D-faithful simulation; this
//! module only wires it to the [`Evaluator`] interface.
//!
//! The original adds N(0, 0.1²) noise to each component of the commanded velocity, once per
//! episode; [`Evaluator::evaluate`] sets it to zero (the reference values' `f`) and
//! [`Evaluator::evaluate_noisy`] draws it (`f_noisy`). The runner's ×5 is left out.
//!
//! Like the authors' `RobotSim`, a NaN final object position (the hand starting exactly at
//! the origin, so the push direction is 0/0) is replaced by (0, 0): a defined value, not an
//! error. Pushing times outside the domain run as the original runs them, with t_r clamped
//! to [−10, [`robopt_pushworld::MAX_PUSH_DURATION`]] by the simulation, so no input can make an
//! evaluation run for long.

use crate::evaluator::{check_point, finite_value, EvalError, Evaluator, Goal, Parameter};
use rand_distr::{Distribution, Normal};
use robopt_pushworld::{Episode, GOAL};
use std::f64::consts::PI;

/// Standard deviation of the original's commanded-velocity noise, per component.
pub const VELOCITY_NOISE_SIGMA: f64 = 0.1;

/// Which of the two pushing tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Variant {
    /// (r_x, r_y, t_r), hand angle atan(r_y/r_x), speed 5.
    Three,
    /// (r_x, r_y, t_r, θ₀), speed 10.
    Four,
}

/// The push3 or push4 objective.
#[derive(Debug)]
pub struct Push {
    variant: Variant,
    parameters: Vec<Parameter>,
}

impl Push {
    /// push3: hand start (r_x, r_y) ∈ [−5, 5]², pushing time t_r ∈ [1, 30] s.
    pub fn push3() -> Push {
        Push { variant: Variant::Three, parameters: Push::common_parameters() }
    }

    /// push4: push3's inputs plus the hand orientation θ₀ ∈ [0, 2π].
    pub fn push4() -> Push {
        let mut parameters = Push::common_parameters();
        parameters.push(Parameter::new("theta", 0.0, 2.0 * PI));
        Push { variant: Variant::Four, parameters }
    }

    /// r_x, r_y, t_r with the bounds of `robot_pushing_3.m`.
    fn common_parameters() -> Vec<Parameter> {
        vec![
            Parameter::new("rx", -5.0, 5.0),
            Parameter::new("ry", -5.0, 5.0),
            Parameter::new("t_r", 1.0, 30.0),
        ]
    }

    /// Runs one episode with the given commanded-velocity noise (n_x, n_y) and returns it,
    /// for callers that want the final positions too.
    pub fn episode(&self, x: &[f64], velocity_noise: [f64; 2]) -> Result<Episode, EvalError> {
        check_point(self.name(), self.parameters.len(), x)?;
        check_point(self.name(), 2, &velocity_noise)?;
        Ok(match self.variant {
            Variant::Three => robopt_pushworld::push3([x[0], x[1], x[2]], velocity_noise),
            Variant::Four => robopt_pushworld::push4([x[0], x[1], x[2], x[3]], velocity_noise),
        })
    }

    /// f = ‖GOAL − p‖₂ for an episode with the given velocity noise (zero noise is
    /// [`Evaluator::evaluate`]).
    pub fn evaluate_with_velocity_noise(
        &self,
        x: &[f64],
        velocity_noise: [f64; 2],
    ) -> Result<f64, EvalError> {
        let episode = self.episode(x, velocity_noise)?;
        finite_value(self.name(), distance_to_goal(episode.obj_final))
    }
}

/// ‖GOAL − p‖₂ in f64, with a NaN position read as (0, 0) as the authors' `RobotSim` does.
fn distance_to_goal(object_final: [f64; 2]) -> f64 {
    let position = if object_final.iter().any(|c| c.is_nan()) { [0.0, 0.0] } else { object_final };
    let dx = GOAL[0] - position[0];
    let dy = GOAL[1] - position[1];
    (dx * dx + dy * dy).sqrt()
}

impl Evaluator for Push {
    fn name(&self) -> &str {
        match self.variant {
            Variant::Three => "push3",
            Variant::Four => "push4",
        }
    }
    fn description(&self) -> &str {
        match self.variant {
            Variant::Three => "robot pushing (Box2D-faithful): distance of the object to goal (4, 1.5) after the push; minimize; values in about [0, 10]",
            Variant::Four => "robot pushing with hand orientation (Box2D-faithful): distance of the object to goal (4, 1.5); minimize; values in about [0, 15]",
        }
    }
    fn parameters(&self) -> &[Parameter] {
        &self.parameters
    }
    fn goal(&self) -> Goal {
        Goal::Minimize
    }
    fn evaluate(&self, x: &[f64]) -> Result<f64, EvalError> {
        self.evaluate_with_velocity_noise(x, [0.0, 0.0])
    }
    fn is_stochastic(&self) -> bool {
        true
    }
    /// Draws (n_x, n_y) ~ N(0, 0.1²) each, as the original does once per episode.
    fn evaluate_noisy(&self, x: &[f64], rng: &mut dyn rand::RngCore) -> Result<f64, EvalError> {
        let normal = Normal::new(0.0, VELOCITY_NOISE_SIGMA).map_err(|e| EvalError::Config(e.to_string()))?;
        let noise = [normal.sample(rng), normal.sample(rng)];
        self.evaluate_with_velocity_noise(x, noise)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nan_object_position_counts_as_the_origin() {
        let origin_distance = (4.0f64 * 4.0 + 1.5 * 1.5).sqrt();
        assert_eq!(distance_to_goal([f64::NAN, 1.0]), origin_distance);
        assert_eq!(distance_to_goal([4.0, 1.5]), 0.0);
        assert_eq!(distance_to_goal([1.0, -2.5]), 5.0);
    }

    #[test]
    fn bad_points_are_errors_and_degenerate_starts_get_the_originals_value() {
        let push = Push::push3();
        assert!(matches!(push.evaluate(&[1.0, f64::NAN, 3.0]), Err(EvalError::NonFinite { .. })));
        assert!(matches!(Push::push4().evaluate(&[1.0, 1.0, 3.0]), Err(EvalError::DimensionMismatch { .. })));
        // The hand exactly at the object's centre has no push direction: NaN in the
        // original, scored as an object at the origin.
        let origin_distance = (4.0f64 * 4.0 + 1.5 * 1.5).sqrt();
        assert_eq!(push.evaluate(&[0.0, 0.0, 5.0]), Ok(origin_distance));
        assert_eq!(Push::push4().evaluate(&[0.0, 0.0, 5.0, 1.0]), Ok(origin_distance));
        // A push far longer than the domain is clamped by the simulation, not run for hours.
        assert!(push.evaluate(&[3.0, 1.0, 1e12]).unwrap().is_finite());
    }
}
