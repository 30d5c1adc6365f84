//! The ported Box2D pieces through the public `World` API, against closed forms: mass data,
//! friction-joint deceleration, sleeping and waking, and contact between hand and object.

use robopt_pushworld::box2d::{
    BodyDef, BodyId, BodyType, CircleShape, FixtureDef, FrictionJointDef, PolygonShape, Shape, Vec2, World,
};

const H: f32 = 0.01;

/// A static table and one dynamic disc of radius 1 and density `density` at `position`,
/// tied to the table by a friction joint.
fn disc_on_table(density: f32, max_force: f32, max_torque: f32, position: Vec2) -> (World, BodyId) {
    let mut world = World::new(Vec2::ZERO);
    let table = world.create_body(&BodyDef::default());
    world.create_fixture(table, &FixtureDef::new(Shape::Polygon(PolygonShape::new_box(500.0, 500.0))));
    let disc = world.create_body(&BodyDef { body_type: BodyType::Dynamic, position, ..BodyDef::default() });
    world.create_fixture(
        disc,
        &FixtureDef { density, ..FixtureDef::new(Shape::Circle(CircleShape::new(1.0))) },
    );
    world.create_friction_joint(&FrictionJointDef::new(table, disc, max_force, max_torque));
    (world, disc)
}

#[test]
fn body_mass_comes_from_its_fixture_and_a_fixtureless_body_weighs_one() {
    let (world, disc) = disc_on_table(0.05, 5.0, 2.0, Vec2::ZERO);
    assert_eq!(world.mass(disc) as f64, 0.15707963705062866);
    assert_eq!(world.inertia(disc) as f64, 0.07853981852531433);
    let mut empty_world = World::new(Vec2::ZERO);
    let bare = empty_world.create_body(&BodyDef { body_type: BodyType::Dynamic, ..BodyDef::default() });
    assert_eq!(empty_world.mass(bare), 1.0);
}

#[test]
fn friction_joint_decelerates_at_max_force_over_mass_until_the_body_stops() {
    // Kick the disc to v0 = 2 m/s in one step (F = m·v0/h); the joint's friction is then
    // capped at 5 N, so it slows at a = 5/m ≈ 31.8 m/s² and stops within v0/a ≈ 0.063 s.
    let (mut world, disc) = disc_on_table(0.05, 5.0, 2.0, Vec2::ZERO);
    let mass = world.mass(disc);
    let v0 = 2.0_f32;
    let deceleration = 5.0 / mass;
    // Friction acts during the kick step too, so the disc leaves it at v0 − a·h.
    world.apply_force(disc, Vec2::new(mass * v0 / H, 0.0), Vec2::ZERO);
    world.step(H, 10, 10);
    let v1 = world.linear_velocity(disc).x;
    assert!((v1 - (v0 - deceleration * H)).abs() < 1e-4, "after the kick v = {v1}");
    for k in 1..5 {
        let before = world.linear_velocity(disc).x;
        world.step(H, 10, 10);
        let after = world.linear_velocity(disc).x;
        assert!((before - after - deceleration * H).abs() < 1e-4, "step {k}: Δv = {}", before - after);
    }
    for _ in 0..20 {
        world.step(H, 10, 10);
    }
    assert!(world.linear_velocity(disc).x.abs() < 1e-6);
    // Distance covered: semi-implicit Euler of v_k = v1 − (k−1)·a·h, about v1²/(2a).
    let distance = world.position(disc).x;
    let expected = v1 * v1 / (2.0 * deceleration);
    assert!((distance - expected).abs() < 0.01 * expected + H * v1, "slid {distance}, expected ≈ {expected}");
    assert_eq!(world.position(disc).y, 0.0);
}

#[test]
fn friction_joint_holds_a_body_against_a_force_below_its_cap() {
    let (mut world, disc) = disc_on_table(0.05, 5.0, 2.0, Vec2::ZERO);
    for _ in 0..50 {
        world.apply_force(disc, Vec2::new(4.9, 0.0), Vec2::ZERO);
        world.apply_torque(disc, 1.9);
        world.step(H, 10, 10);
    }
    assert!(world.position(disc).x.abs() < 1e-6);
    assert!(world.angle(disc).abs() < 1e-6);
}

#[test]
fn resting_body_falls_asleep_after_half_a_second_and_a_force_wakes_it() {
    let (mut world, disc) = disc_on_table(0.05, 5.0, 2.0, Vec2::ZERO);
    // Its rest timer reaches 0.5 s on the 50th step (0.01 added per step, in f32).
    let mut steps = 0;
    while world.is_awake(disc) && steps < 100 {
        world.step(H, 10, 10);
        steps += 1;
    }
    assert!(!world.is_awake(disc));
    assert!((49..=51).contains(&steps), "fell asleep after {steps} steps");
    world.apply_force(disc, Vec2::new(100.0, 0.0), Vec2::ZERO);
    assert!(world.is_awake(disc));
    world.step(H, 10, 10);
    assert!(world.position(disc).x > 0.0);
}

#[test]
fn sleep_zeroes_a_creeping_velocity_that_the_awake_world_keeps() {
    // A disc with almost no friction, nudged to 5 mm/s: below the sleep tolerance of 1 cm/s.
    let run = |allow_sleep: bool| {
        let (mut world, disc) = disc_on_table(0.05, 1e-6, 1e-6, Vec2::ZERO);
        world.set_allow_sleeping(allow_sleep);
        let mass = world.mass(disc);
        world.apply_force(disc, Vec2::new(mass * 0.005 / H, 0.0), Vec2::ZERO);
        for _ in 0..100 {
            world.step(H, 10, 10);
        }
        world.position(disc).x
    };
    let (asleep, awake) = (run(true), run(false));
    // Awake it creeps the full second (≈ 5 mm); asleep it stops after half a second.
    assert!((awake - 0.005).abs() < 2e-4, "awake creep {awake}");
    assert!((asleep - 0.0025).abs() < 2e-4, "asleep creep {asleep}");
}

#[test]
fn pushing_hand_touches_the_disc_and_drives_it_along_the_push() {
    let (mut world, disc) = disc_on_table(0.05, 5.0, 2.0, Vec2::ZERO);
    let hand = world.create_body(&BodyDef {
        body_type: BodyType::Dynamic,
        position: Vec2::new(-2.0, 0.0),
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
    assert!(!world.touching(hand, disc));
    let mut touched = false;
    for _ in 0..100 {
        let velocity = world.linear_velocity(hand);
        let mass = world.mass(hand);
        world.apply_force(
            hand,
            Vec2::new((5.0 - velocity.x) * mass * 30.0, -velocity.y * mass * 30.0),
            world.position(hand),
        );
        world.step(H, 10, 10);
        touched |= world.touching(hand, disc);
    }
    assert!(touched);
    let disc_position = world.position(disc);
    assert!(disc_position.x > 1.0, "disc only reached {disc_position:?}");
    // A head-on push of a centred disc stays on the axis.
    assert!(disc_position.y.abs() < 1e-5);
    // The hand's face stays in front of the disc: no interpenetration beyond the slop.
    let gap = world.position(disc).x - world.position(hand).x - 0.3 - 1.0;
    assert!(gap > -0.02, "hand sank {gap} into the disc");
}
