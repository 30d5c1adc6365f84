//! Rigid bodies (`b2Body`) and their fixtures (`b2Fixture`): definitions, mass data and the
//! transform kept in sync with the centre-of-mass sweep.

use super::math::{cross_sv, dot, mul_rot, mul_transform, Rot, Transform, Vec2};
use super::shapes::Shape;

/// A fixture as the world stores it: its definition and its broad-phase proxy.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Fixture {
    pub def: FixtureDef,
    pub proxy: usize,
}

/// How a body moves (`b2BodyType`). Kinematic bodies are not ported.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BodyType {
    /// Infinite mass, never moves (`b2_staticBody`).
    Static,
    /// Moved by forces, joints and contacts (`b2_dynamicBody`).
    Dynamic,
}

/// Everything needed to create a body (`b2BodyDef`, the fields the port uses).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyDef {
    /// Static or dynamic (Box2D's default is static).
    pub body_type: BodyType,
    /// World position of the body origin.
    pub position: Vec2,
    /// World angle in radians.
    pub angle: f32,
    /// Linear damping coefficient (0 by default).
    pub linear_damping: f32,
    /// Angular damping coefficient (0 by default).
    pub angular_damping: f32,
    /// Multiplier of the world gravity (1 by default).
    pub gravity_scale: f32,
    /// Whether the body may fall asleep when it rests (true by default).
    pub allow_sleep: bool,
}

impl Default for BodyDef {
    fn default() -> Self {
        BodyDef {
            body_type: BodyType::Static,
            position: Vec2::ZERO,
            angle: 0.0,
            linear_damping: 0.0,
            angular_damping: 0.0,
            gravity_scale: 1.0,
            allow_sleep: true,
        }
    }
}

/// Everything needed to attach a shape to a body (`b2FixtureDef`; no filter groups or sensors).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FixtureDef {
    /// The shape in body coordinates.
    pub shape: Shape,
    /// Density in kg/m² (0 by default).
    pub density: f32,
    /// Coulomb friction coefficient (0.2 by default).
    pub friction: f32,
    /// Restitution (0 by default).
    pub restitution: f32,
}

impl FixtureDef {
    /// A fixture of `shape` with Box2D's defaults: density 0, friction 0.2, restitution 0.
    pub fn new(shape: Shape) -> Self {
        FixtureDef { shape, density: 0.0, friction: 0.2, restitution: 0.0 }
    }
}

/// Centre-of-mass motion over a step (`b2Sweep`); only the parts the discrete solver uses.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct Sweep {
    /// Centre of mass in the body frame.
    pub local_center: Vec2,
    /// World centre of mass at the start of the step (kept for fidelity; TOI is not ported).
    pub c0: Vec2,
    /// World centre of mass now.
    pub c: Vec2,
    /// Angle at the start of the step.
    pub a0: f32,
    /// Angle now.
    pub a: f32,
}

/// A rigid body and its fixtures (`b2Body`).
#[derive(Clone, Debug)]
pub(crate) struct Body {
    pub body_type: BodyType,
    /// Body-origin transform, refreshed from the sweep after each solve.
    pub xf: Transform,
    pub sweep: Sweep,
    pub linear_velocity: Vec2,
    pub angular_velocity: f32,
    /// Force accumulated since the last step (cleared after each step).
    pub force: Vec2,
    /// Torque accumulated since the last step (cleared after each step).
    pub torque: f32,
    pub mass: f32,
    pub inv_mass: f32,
    /// Rotational inertia about the centre of mass.
    pub inertia: f32,
    pub inv_inertia: f32,
    pub linear_damping: f32,
    pub angular_damping: f32,
    pub gravity_scale: f32,
    /// Fixtures in creation order (Box2D's list is newest first; loops that care run backwards).
    pub fixtures: Vec<Fixture>,
    /// `e_awakeFlag`: simulated this step. Bodies start awake.
    pub awake: bool,
    /// `e_autoSleepFlag`: may fall asleep.
    pub auto_sleep: bool,
    /// How long the body has been resting (`m_sleepTime`).
    pub sleep_time: f32,
    /// Index in the island being solved.
    pub island_index: usize,
    /// `e_islandFlag`: already placed in an island this step.
    pub in_island: bool,
}

impl Body {
    /// `b2Body::b2Body`: transform and sweep from the definition, zero velocity, and the unit
    /// placeholder mass Box2D gives a dynamic body until a fixture with density arrives.
    pub fn new(def: &BodyDef) -> Self {
        let (mass, inv_mass) = match def.body_type {
            BodyType::Dynamic => (1.0, 1.0),
            BodyType::Static => (0.0, 0.0),
        };
        Body {
            body_type: def.body_type,
            xf: Transform { p: def.position, q: Rot::from_angle(def.angle) },
            sweep: Sweep {
                local_center: Vec2::ZERO,
                c0: def.position,
                c: def.position,
                a0: def.angle,
                a: def.angle,
            },
            linear_velocity: Vec2::ZERO,
            angular_velocity: 0.0,
            force: Vec2::ZERO,
            torque: 0.0,
            mass,
            inv_mass,
            inertia: 0.0,
            inv_inertia: 0.0,
            linear_damping: def.linear_damping,
            angular_damping: def.angular_damping,
            gravity_scale: def.gravity_scale,
            fixtures: Vec::new(),
            awake: true,
            auto_sleep: def.allow_sleep,
            sleep_time: 0.0,
            island_index: 0,
            in_island: false,
        }
    }

    /// `b2Body::ResetMassData`: sums the fixtures' mass data (newest fixture first, as Box2D's
    /// list runs), moves the centre of mass and centres the inertia on it.
    pub fn reset_mass_data(&mut self) {
        self.mass = 0.0;
        self.inv_mass = 0.0;
        self.inertia = 0.0;
        self.inv_inertia = 0.0;
        self.sweep.local_center = Vec2::ZERO;

        if self.body_type == BodyType::Static {
            self.sweep.c0 = self.xf.p;
            self.sweep.c = self.xf.p;
            self.sweep.a0 = self.sweep.a;
            return;
        }

        let mut local_center = Vec2::ZERO;
        for fixture in self.fixtures.iter().rev() {
            let fixture = &fixture.def;
            if fixture.density == 0.0 {
                continue;
            }
            let mass_data = fixture.shape.compute_mass(fixture.density);
            self.mass += mass_data.mass;
            local_center += mass_data.mass * mass_data.center;
            self.inertia += mass_data.inertia;
        }

        if self.mass > 0.0 {
            self.inv_mass = 1.0 / self.mass;
            local_center *= self.inv_mass;
        } else {
            // Box2D forces every dynamic body to have a positive mass.
            self.mass = 1.0;
            self.inv_mass = 1.0;
        }

        if self.inertia > 0.0 {
            self.inertia -= self.mass * dot(local_center, local_center);
            self.inv_inertia = 1.0 / self.inertia;
        } else {
            self.inertia = 0.0;
            self.inv_inertia = 0.0;
        }

        let old_center = self.sweep.c;
        self.sweep.local_center = local_center;
        self.sweep.c = mul_transform(self.xf, self.sweep.local_center);
        self.sweep.c0 = self.sweep.c;
        self.linear_velocity += cross_sv(self.angular_velocity, self.sweep.c - old_center);
    }

    /// `b2Body::SetAwake`: waking restarts the rest timer; putting to sleep also zeroes the
    /// velocities and the accumulated force and torque.
    pub fn set_awake(&mut self, awake: bool) {
        if awake {
            if !self.awake {
                self.awake = true;
                self.sleep_time = 0.0;
            }
        } else {
            self.awake = false;
            self.sleep_time = 0.0;
            self.linear_velocity = Vec2::ZERO;
            self.angular_velocity = 0.0;
            self.force = Vec2::ZERO;
            self.torque = 0.0;
        }
    }

    /// The transform at the start of the step, from `c0`, `a0` (as `SynchronizeFixtures`
    /// builds it).
    pub fn start_transform(&self) -> Transform {
        let q = Rot::from_angle(self.sweep.a0);
        Transform { q, p: self.sweep.c0 - mul_rot(q, self.sweep.local_center) }
    }

    /// `b2Body::SynchronizeTransform`: the body-origin transform from the sweep.
    pub fn synchronize_transform(&mut self) {
        self.xf.q = Rot::from_angle(self.sweep.a);
        self.xf.p = self.sweep.c - mul_rot(self.xf.q, self.sweep.local_center);
    }
}
