//! The robot-pushing episodes `push3` and `push4` (docs/design.md §5.6–5.8), as the original
//! `push_world.py` with `generate_simudata3.py` / `generate_simudata4.py` runs them on
//! pybox2d, including where that code rounds through `f32` and where it computes in `f64`.
//!
//! A rectangular hand starts at (r_x, r_y) and is servoed at a constant commanded velocity
//! towards the origin, where a circular object rests, for n = ⌊10·t_r⌋ steps of 1/100 s; then
//! both coast for 100 steps under their friction joints to the table. The episode reports
//! where the object ends up.

use crate::box2d::{
    BodyDef, BodyId, BodyType, CircleShape, FixtureDef, FrictionJointDef, PolygonShape, Shape, Vec2, World,
};

/// The goal the RA-L experiments push towards, (4.0, 1.5) (docs/design.md §5.7).
pub const GOAL: [f64; 2] = [4.0, 1.5];

/// Box2D step length: the original's `1.0 / TARGET_FPS` with 100 frames per second, as `f32`.
const TIME_STEP: f32 = (1.0_f64 / 100.0) as f32;
/// Velocity iterations per step (`VEL_ITERS`).
const VELOCITY_ITERATIONS: usize = 10;
/// Position iterations per step (`POS_ITERS`).
const POSITION_ITERATIONS: usize = 10;
/// Steps the bodies coast after the push.
const COAST_STEPS: i64 = 100;
/// Gain of the velocity servo (`forceunit` for a rectangular hand).
const FORCE_UNIT: f32 = 30.0;
/// Commanded speed of push3 (`generate_simudata3.py`).
const PUSH3_SPEED: f32 = 5.0;
/// Commanded speed of push4 (`generate_simudata4.py`).
const PUSH4_SPEED: f64 = 10.0;
/// Largest pushing duration simulated; longer ones are clamped (10⁴ push steps, ≈ 30 ms).
pub const MAX_PUSH_DURATION: f64 = 1000.0;
/// Smallest pushing duration distinguished: at t_r ≤ −10 the original runs no step at all.
const MIN_PUSH_DURATION: f64 = -10.0;

/// The outcome of one push episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Episode {
    /// Final position of the object (`thing.position`), the quantity the benchmark scores.
    pub obj_final: [f64; 2],
    /// Final position and angle of the hand, (x, y, θ), for diagnostics and tests.
    pub hand_final: [f64; 3],
    /// Number of steps in which the servo pushed: ⌊10·t_r⌋ inside the domain.
    pub n_steps: usize,
}

impl Episode {
    /// The benchmark's cost ‖goal − obj_final‖₂ (RUN multiplies it by 5 before minimising).
    /// NaN when the episode is NaN; RUN's policy replaces a NaN position by (0, 0) first.
    pub fn distance_to(&self, goal: [f64; 2]) -> f64 {
        let dx = goal[0] - self.obj_final[0];
        let dy = goal[1] - self.obj_final[1];
        (dx * dx + dy * dy).sqrt()
    }

    /// The episode of an input the simulation cannot run (see [`push3`]).
    fn undefined() -> Self {
        Episode { obj_final: [f64::NAN; 2], hand_final: [f64::NAN; 3], n_steps: 0 }
    }
}

/// push3: the hand starts at (r_x, r_y) = (`x[0]`, `x[1]`) facing arctan(r_y/r_x) and is pushed at
/// speed 5 towards the object for ⌊10·t_r⌋ steps, t_r = `x[2]` (domain [−5, 5]² × [1, 30]).
/// `velocity_noise` is added to the commanded velocity, as the original's N(0, 0.1²) draw;
/// pass `[0.0, 0.0]` for the noise-free benchmark.
///
/// Inputs outside the domain run as the original runs them, with these exceptions:
/// * a non-finite input, a pose or commanded velocity that overflows `f32`, or r = (0, 0)
///   (no direction to push in) returns an episode whose positions are NaN and `n_steps` is 0,
///   without simulating (the original raises or produces NaN there);
/// * r_x = 0 with r_y ≠ 0 uses IEEE division, θ = ±π/2 (the original raises
///   `ZeroDivisionError`);
/// * t_r is clamped to [−10, [`MAX_PUSH_DURATION`]].
///
/// Like the original, an n = ⌊10·t_r⌋ ≤ 0 never meets its stop condition, so the hand pushes
/// through all max(n + 100, 0) steps (t_r < 0.1 can only come from unclipped input noise).
pub fn push3(x: [f64; 3], velocity_noise: [f64; 2]) -> Episode {
    let [r_x, r_y, push_duration] = x;
    if !all_finite(&x) || !all_finite(&velocity_noise) {
        return Episode::undefined();
    }
    // `init_angle = np.arctan(ry/rx)`: the principal arctangent in f64, not atan2.
    let hand_angle = (r_y / r_x).atan();
    let Some(mut push_world) = PushWorld::new(r_x, r_y, hand_angle) else {
        return Episode::undefined();
    };

    // `desired_vel = thing.position - robot.hand.position` (f32), divided by its norm (taken
    // by NumPy in f64 and cast to f32 by pybox2d), times 5 (f32); the noise is added in f64.
    let offset = push_world.world.position(push_world.object) - push_world.world.position(push_world.hand);
    let norm = ((offset.x as f64) * (offset.x as f64) + (offset.y as f64) * (offset.y as f64)).sqrt() as f32;
    let direction = Vec2::new(offset.x / norm, offset.y / norm);
    let scaled = Vec2::new(direction.x * PUSH3_SPEED, direction.y * PUSH3_SPEED);
    let command =
        Vec2::new((scaled.x as f64 + velocity_noise[0]) as f32, (scaled.y as f64 + velocity_noise[1]) as f32);
    push_world.run(command, push_duration)
}

/// push4: as [`push3`], but the hand's initial angle is the free parameter θ = `x[3]` (domain
/// [0, 2π]) and the speed is 10. The motion still heads at the origin: θ only turns the hand.
/// Out-of-domain and degenerate inputs are handled as in [`push3`].
pub fn push4(x: [f64; 4], velocity_noise: [f64; 2]) -> Episode {
    let [r_x, r_y, push_duration, hand_angle] = x;
    if !all_finite(&x) || !all_finite(&velocity_noise) {
        return Episode::undefined();
    }
    let Some(mut push_world) = PushWorld::new(r_x, r_y, hand_angle) else {
        return Episode::undefined();
    };
    // `generate_simudata4.py` computes the command entirely in f64 from the inputs. NumPy's
    // norm is sqrt(x·x) through BLAS; a BLAS dot that fuses multiply-adds could differ in the
    // last f64 bit, which survives the cast to f32 about once in 10⁸ inputs.
    let (x_velocity, y_velocity) = (-r_x, -r_y);
    let norm = (x_velocity * x_velocity + y_velocity * y_velocity).sqrt();
    let command = Vec2::new(
        (x_velocity / norm * PUSH4_SPEED + velocity_noise[0]) as f32,
        (y_velocity / norm * PUSH4_SPEED + velocity_noise[1]) as f32,
    );
    push_world.run(command, push_duration)
}

fn all_finite(values: &[f64]) -> bool {
    values.iter().all(|value| value.is_finite())
}

/// The world of one episode: the table, the object and the hand.
struct PushWorld {
    world: World,
    object: BodyId,
    hand: BodyId,
}

impl PushWorld {
    /// Builds the world in the original's creation order (docs/design.md §5.6, §5.7): table and
    /// its fixture, object, object–table joint, hand, hand–table joint. `None` when the hand's
    /// pose does not fit in `f32`.
    fn new(r_x: f64, r_y: f64, hand_angle: f64) -> Option<Self> {
        let hand_position = Vec2::new(r_x as f32, r_y as f32);
        let hand_angle = hand_angle as f32;
        if !(hand_position.x.is_finite() && hand_position.y.is_finite() && hand_angle.is_finite()) {
            return None;
        }

        let mut world = World::new(Vec2::ZERO);
        // The table: a static 1000 × 1000 box that only anchors the friction joints.
        let table = world.create_body(&BodyDef::default());
        world.create_fixture(table, &FixtureDef::new(Shape::Polygon(PolygonShape::new_box(500.0, 500.0))));

        let object = world.create_body(&BodyDef { body_type: BodyType::Dynamic, ..BodyDef::default() });
        world.create_fixture(
            object,
            &FixtureDef {
                density: 0.05,
                friction: 0.01,
                ..FixtureDef::new(Shape::Circle(CircleShape::new(1.0)))
            },
        );
        world.create_friction_joint(&FrictionJointDef::new(table, object, 5.0, 2.0));

        let hand = world.create_body(&BodyDef {
            body_type: BodyType::Dynamic,
            position: hand_position,
            angle: hand_angle,
            ..BodyDef::default()
        });
        world.create_fixture(
            hand,
            &FixtureDef {
                density: 0.1,
                friction: 0.1,
                ..FixtureDef::new(Shape::Polygon(PolygonShape::new_box(0.3, 1.0)))
            },
        );
        world.create_friction_joint(&FrictionJointDef::new(table, hand, 2.0, 2.0));
        Some(PushWorld { world, object, hand })
    }

    /// `simu_push`: servo the hand at `command` for n = ⌊10·t_r⌋ steps, then coast for 100.
    fn run(&mut self, command: Vec2, push_duration: f64) -> Episode {
        if !(command.x.is_finite() && command.y.is_finite()) {
            return Episode::undefined();
        }
        // `int(t_r * 10)` truncates toward zero.
        let n_push = (push_duration.clamp(MIN_PUSH_DURATION, MAX_PUSH_DURATION) * 10.0) as i64;
        let mut pushing = true;
        let mut n_pushed = 0;
        for t in 0..(n_push + COAST_STEPS).max(0) {
            if pushing {
                self.apply_wrench(command);
                n_pushed += 1;
            }
            self.world.step(TIME_STEP, VELOCITY_ITERATIONS, POSITION_ITERATIONS);
            if t == n_push - 1 {
                pushing = false;
            }
        }
        let object = self.world.position(self.object);
        let hand = self.world.position(self.hand);
        Episode {
            obj_final: [object.x as f64, object.y as f64],
            hand_final: [hand.x as f64, hand.y as f64, self.world.angle(self.hand) as f64],
            n_steps: n_pushed,
        }
    }

    /// `end_effector.apply_wrench`: a torque m·(0 − ω)·30 computed in f64, and a force
    /// ((v_cmd − v)·m)·30 in f32, applied at the hand's origin (its centre of mass).
    fn apply_wrench(&mut self, command: Vec2) {
        let (world, hand) = (&mut self.world, self.hand);
        let mass = world.mass(hand);
        let angular_velocity = world.angular_velocity(hand) as f64;
        let torque = mass as f64 * (0.0 - angular_velocity) * FORCE_UNIT as f64;
        world.apply_torque(hand, torque as f32);

        let velocity_error = command - world.linear_velocity(hand);
        let scaled = Vec2::new(velocity_error.x * mass, velocity_error.y * mass);
        let force = Vec2::new(scaled.x * FORCE_UNIT, scaled.y * FORCE_UNIT);
        let point = world.position(hand);
        world.apply_force(hand, force, point);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn is_undefined(episode: &Episode) -> bool {
        episode.obj_final.iter().chain(&episode.hand_final).all(|v| v.is_nan()) && episode.n_steps == 0
    }

    #[test]
    fn non_finite_inputs_give_an_undefined_episode_without_simulating() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert!(is_undefined(&push3([bad, 1.0, 5.0], [0.0, 0.0])));
            assert!(is_undefined(&push3([1.0, 1.0, bad], [0.0, 0.0])));
            assert!(is_undefined(&push3([1.0, 1.0, 5.0], [0.0, bad])));
            assert!(is_undefined(&push4([1.0, 1.0, 5.0, bad], [0.0, 0.0])));
            assert!(is_undefined(&push4([1.0, bad, 5.0, 0.0], [0.0, 0.0])));
        }
        // Finite in f64 but not in f32: the pose or the command cannot be represented.
        assert!(is_undefined(&push3([1e39, 1.0, 5.0], [0.0, 0.0])));
        assert!(is_undefined(&push4([1.0, 1.0, 5.0, 1e39], [0.0, 0.0])));
        assert!(is_undefined(&push4([1.0, 1.0, 5.0, 0.0], [1e300, 0.0])));
        assert!(push3([f64::NAN, 1.0, 5.0], [0.0, 0.0]).distance_to(GOAL).is_nan());
    }

    #[test]
    fn hand_starting_at_the_object_centre_has_no_push_direction() {
        assert!(is_undefined(&push3([0.0, 0.0, 5.0], [0.0, 0.0])));
        assert!(is_undefined(&push4([0.0, 0.0, 5.0, 1.0], [0.0, 0.0])));
    }

    #[test]
    fn zero_r_x_uses_ieee_division_for_the_push3_angle() {
        // arctan(3/0) = π/2: the hand stands across the push, which heads straight down.
        let episode = push3([0.0, 3.0, 10.0], [0.0, 0.0]);
        assert_eq!(episode.n_steps, 100);
        assert!(episode.obj_final[1] < -1.0, "object at {:?}", episode.obj_final);
        assert!(episode.obj_final[0].abs() < 1e-6);
        assert!((episode.hand_final[2] - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
    }

    #[test]
    fn push_count_is_the_truncated_tenfold_duration() {
        assert_eq!(push3([-4.0, 0.5, 1.0], [0.0, 0.0]).n_steps, 10);
        assert_eq!(push3([-4.0, 0.5, 1.09], [0.0, 0.0]).n_steps, 10);
        assert_eq!(push4([-4.0, 0.5, 17.65, 2.0], [0.0, 0.0]).n_steps, 176);
    }

    #[test]
    fn durations_under_a_tenth_push_through_every_step_as_the_original_does() {
        // n = 0: `t == n - 1` never holds, so the servo stays on for all 100 steps.
        assert_eq!(push3([-4.0, 0.5, 0.05], [0.0, 0.0]).n_steps, 100);
        // n = −50: 50 steps in all, every one pushing.
        assert_eq!(push3([-4.0, 0.5, -5.0], [0.0, 0.0]).n_steps, 50);
        // n ≤ −100: no step at all; nothing moves.
        let idle = push4([-4.0, 0.5, -20.0, 0.3], [0.0, 0.0]);
        assert_eq!(idle.n_steps, 0);
        assert_eq!(idle.obj_final, [0.0, 0.0]);
        assert_eq!(idle.hand_final, [-4.0, 0.5, 0.3_f32 as f64]);
    }

    #[test]
    fn very_long_durations_are_clamped() {
        let episode = push4([-4.0, 0.5, 1e12, 0.0], [0.0, 0.0]);
        assert_eq!(episode.n_steps, (MAX_PUSH_DURATION * 10.0) as usize);
        assert!(episode.obj_final.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn head_on_push_moves_the_object_away_from_the_hand() {
        // Hand at (−4, 0) pushing along +x at speed 5 for 2 s: the object ends on the +x axis.
        let episode = push3([-4.0, 0.0, 20.0], [0.0, 0.0]);
        assert!(episode.obj_final[0] > 2.0, "object at {:?}", episode.obj_final);
        assert!(episode.obj_final[1].abs() < 1e-6);
        // The hand stays behind the object.
        assert!(episode.hand_final[0] < episode.obj_final[0]);
        let goal_distance = episode.distance_to(GOAL);
        let dx = GOAL[0] - episode.obj_final[0];
        let dy = GOAL[1] - episode.obj_final[1];
        assert_eq!(goal_distance, (dx * dx + dy * dy).sqrt());
    }
}
