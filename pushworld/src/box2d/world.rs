//! The world (`b2World` with its `b2ContactManager`): bodies, friction joints and contacts,
//! and [`World::step`], which runs `Collide` (contact lifetimes and manifolds), then `Solve`
//! (island search, [`Island::solve`], broad-phase update and new contacts).

use super::body::{Body, BodyDef, BodyType, Fixture, FixtureDef};
use super::broad_phase::BroadPhase;
use super::collision::Aabb;
use super::contact::{registered_pair, Contact, FixtureRef};
use super::friction_joint::{FrictionJoint, FrictionJointDef};
use super::island::Island;
use super::math::{cross, Vec2};
use super::time_step::TimeStep;
use super::BodyId;

/// A Box2D world restricted to the pieces the push task needs (see the module doc of
/// [`super`] for what is and is not ported).
#[derive(Debug)]
pub struct World {
    gravity: Vec2,
    allow_sleep: bool,
    bodies: Vec<Body>,
    joints: Vec<FrictionJoint>,
    /// Contacts in creation order; Box2D's lists run newest first, so loops that care about
    /// order run backwards.
    contacts: Vec<Contact>,
    broad_phase: BroadPhase,
    /// `e_newFixture`: look for new contacts at the start of the next step.
    new_fixture: bool,
    /// 1/h of the previous step (`m_inv_dt0`), 0 before the first step.
    inv_dt0: f32,
    island: Island,
    stack: Vec<usize>,
}

impl World {
    /// An empty world with the given gravity; bodies may sleep, as in `b2World::b2World`.
    pub fn new(gravity: Vec2) -> Self {
        World {
            gravity,
            allow_sleep: true,
            bodies: Vec::new(),
            joints: Vec::new(),
            contacts: Vec::new(),
            broad_phase: BroadPhase::default(),
            new_fixture: false,
            inv_dt0: 0.0,
            island: Island::default(),
            stack: Vec::new(),
        }
    }

    /// `b2World::SetAllowSleeping`: turning sleep off wakes every body.
    pub fn set_allow_sleeping(&mut self, allow_sleep: bool) {
        if allow_sleep == self.allow_sleep {
            return;
        }
        self.allow_sleep = allow_sleep;
        if !allow_sleep {
            for body in &mut self.bodies {
                body.set_awake(true);
            }
        }
    }

    /// Adds a body without fixtures (`b2World::CreateBody`).
    pub fn create_body(&mut self, def: &BodyDef) -> BodyId {
        self.bodies.push(Body::new(def));
        BodyId(self.bodies.len() - 1)
    }

    /// Attaches a fixture (`b2Body::CreateFixture`): registers its box with the broad phase
    /// and, for a positive density, resets the body's mass data.
    pub fn create_fixture(&mut self, body: BodyId, def: &FixtureDef) {
        let target = &mut self.bodies[body.0];
        let owner = FixtureRef { body: body.0, fixture: target.fixtures.len() };
        let proxy = self.broad_phase.create_proxy(def.shape.compute_aabb(target.xf), owner);
        target.fixtures.push(Fixture { def: *def, proxy });
        if def.density > 0.0 {
            target.reset_mass_data();
        }
        self.new_fixture = true;
    }

    /// Adds a friction joint (`b2World::CreateJoint`). Unless `collide_connected` is set, the
    /// two bodies stop colliding with each other. Like Box2D, this does not wake them.
    pub fn create_friction_joint(&mut self, def: &FrictionJointDef) {
        self.joints.push(FrictionJoint::new(def));
        // Box2D flags the pair's contacts for filtering, and the next `Collide` destroys them
        // (waking both bodies if they touched); nothing reads contacts in between.
        let (a, b) = (def.body_a.0, def.body_b.0);
        if !def.collide_connected {
            let bodies = &mut self.bodies;
            self.contacts.retain(|contact| {
                let pair = (contact.fixture_a.body, contact.fixture_b.body);
                let filtered = pair == (a, b) || pair == (b, a);
                if filtered && contact.manifold.point_count > 0 {
                    bodies[a].set_awake(true);
                    bodies[b].set_awake(true);
                }
                !filtered
            });
        }
    }

    /// Accumulates a force applied at a world `point` until the end of the next step, waking
    /// the body (`b2Body::ApplyForce` with `wake = true`; static bodies ignore it). An
    /// off-centre point adds a torque.
    pub fn apply_force(&mut self, body: BodyId, force: Vec2, point: Vec2) {
        let target = &mut self.bodies[body.0];
        if target.body_type != BodyType::Dynamic {
            return;
        }
        target.set_awake(true);
        target.force += force;
        target.torque += cross(point - target.sweep.c, force);
    }

    /// Accumulates a torque until the end of the next step, waking the body
    /// (`b2Body::ApplyTorque` with `wake = true`).
    pub fn apply_torque(&mut self, body: BodyId, torque: f32) {
        let target = &mut self.bodies[body.0];
        if target.body_type != BodyType::Dynamic {
            return;
        }
        target.set_awake(true);
        target.torque += torque;
    }

    /// World position of the body origin (`b2Body::GetPosition`).
    pub fn position(&self, body: BodyId) -> Vec2 {
        self.bodies[body.0].xf.p
    }

    /// Body angle in radians (`b2Body::GetAngle`).
    pub fn angle(&self, body: BodyId) -> f32 {
        self.bodies[body.0].sweep.a
    }

    /// Linear velocity of the centre of mass (`b2Body::GetLinearVelocity`).
    pub fn linear_velocity(&self, body: BodyId) -> Vec2 {
        self.bodies[body.0].linear_velocity
    }

    /// Angular velocity (`b2Body::GetAngularVelocity`).
    pub fn angular_velocity(&self, body: BodyId) -> f32 {
        self.bodies[body.0].angular_velocity
    }

    /// Mass in kg (`b2Body::GetMass`).
    pub fn mass(&self, body: BodyId) -> f32 {
        self.bodies[body.0].mass
    }

    /// Rotational inertia about the centre of mass (Box2D's `m_I`).
    pub fn inertia(&self, body: BodyId) -> f32 {
        self.bodies[body.0].inertia
    }

    /// Whether the body is awake (`b2Body::IsAwake`).
    pub fn is_awake(&self, body: BodyId) -> bool {
        self.bodies[body.0].awake
    }

    /// Whether the fixtures of two bodies currently touch (a contact with manifold points).
    pub fn touching(&self, first: BodyId, second: BodyId) -> bool {
        self.contacts.iter().any(|contact| {
            let pair = (contact.fixture_a.body, contact.fixture_b.body);
            contact.touching && (pair == (first.0, second.0) || pair == (second.0, first.0))
        })
    }

    /// Advances the world by `dt` seconds (`b2World::Step`): updates the contacts, solves the
    /// awake islands, then clears the accumulated forces. Continuous collision is not ported
    /// (see the module doc of [`super`]).
    pub fn step(&mut self, dt: f32, velocity_iterations: usize, position_iterations: usize) {
        if self.new_fixture {
            self.find_new_contacts();
            self.new_fixture = false;
        }
        let inv_dt = if dt > 0.0 { 1.0 / dt } else { 0.0 };
        let step = TimeStep {
            dt,
            inv_dt,
            dt_ratio: self.inv_dt0 * dt,
            velocity_iterations,
            position_iterations,
            warm_starting: true,
        };

        self.collide();
        if step.dt > 0.0 {
            self.solve(&step);
            self.inv_dt0 = step.inv_dt;
        }

        for body in &mut self.bodies {
            body.force = Vec2::ZERO;
            body.torque = 0.0;
        }
    }

    /// `b2ContactManager::Collide`: destroys contacts whose fat boxes no longer overlap and
    /// updates the manifolds of the others, skipping pairs where no body is awake.
    fn collide(&mut self) {
        for contact_index in (0..self.contacts.len()).rev() {
            let contact = &self.contacts[contact_index];
            let (body_a, body_b) = (contact.fixture_a.body, contact.fixture_b.body);
            let active = |body: &Body| body.awake && body.body_type != BodyType::Static;
            if !active(&self.bodies[body_a]) && !active(&self.bodies[body_b]) {
                continue;
            }
            let proxy_a = self.bodies[body_a].fixtures[contact.fixture_a.fixture].proxy;
            let proxy_b = self.bodies[body_b].fixtures[contact.fixture_b.fixture].proxy;
            if !self.broad_phase.test_overlap(proxy_a, proxy_b) {
                // `b2Contact::Destroy` wakes both bodies if the contact had points.
                if contact.manifold.point_count > 0 {
                    self.bodies[body_a].set_awake(true);
                    self.bodies[body_b].set_awake(true);
                }
                self.contacts.remove(contact_index);
                continue;
            }
            if self.contacts[contact_index].update(&self.bodies) {
                self.bodies[body_a].set_awake(true);
                self.bodies[body_b].set_awake(true);
            }
        }
    }

    /// `b2Body::ShouldCollide`: at least one body is dynamic and no joint between them has
    /// `collide_connected == false`.
    fn should_collide(&self, first: usize, second: usize) -> bool {
        let dynamic = |index: usize| self.bodies[index].body_type == BodyType::Dynamic;
        if !dynamic(first) && !dynamic(second) {
            return false;
        }
        !self.joints.iter().any(|joint| {
            let connects = (joint.body_a == first && joint.body_b == second)
                || (joint.body_a == second && joint.body_b == first);
            connects && !joint.collide_connected
        })
    }

    /// `b2ContactManager::FindNewContacts` with `AddPair`: a contact for each new overlapping
    /// pair of fixtures on different bodies that may collide and has a registered collide
    /// function. A new contact wakes both bodies.
    fn find_new_contacts(&mut self) {
        for (first, second) in self.broad_phase.update_pairs() {
            if first.body == second.body {
                continue;
            }
            let exists = self.contacts.iter().any(|contact| {
                (contact.fixture_a == first && contact.fixture_b == second)
                    || (contact.fixture_a == second && contact.fixture_b == first)
            });
            if exists || !self.should_collide(first.body, second.body) {
                continue;
            }
            let Some((a, b)) = registered_pair(&self.bodies, first, second) else {
                continue;
            };
            self.contacts.push(Contact::new(&self.bodies, a, b));
            self.bodies[a.body].set_awake(true);
            self.bodies[b.body].set_awake(true);
        }
    }

    /// `b2World::Solve`: depth-first search for islands over touching contacts and joints,
    /// seeded from the awake bodies newest first and visiting each body's edges newest first,
    /// as Box2D's linked lists do (static bodies join islands but do not connect them); then
    /// the broad-phase update of every body that moved and the search for new contacts.
    fn solve(&mut self, step: &TimeStep) {
        for body in &mut self.bodies {
            body.in_island = false;
        }
        for contact in &mut self.contacts {
            contact.in_island = false;
        }
        for joint in &mut self.joints {
            joint.in_island = false;
        }

        for seed in (0..self.bodies.len()).rev() {
            let seed_body = &self.bodies[seed];
            if seed_body.in_island || !seed_body.awake || seed_body.body_type == BodyType::Static {
                continue;
            }
            self.island.clear();
            self.stack.clear();
            self.stack.push(seed);
            self.bodies[seed].in_island = true;

            while let Some(body) = self.stack.pop() {
                self.island.add_body(&mut self.bodies, body);
                self.bodies[body].set_awake(true);
                if self.bodies[body].body_type == BodyType::Static {
                    continue;
                }
                for contact_index in (0..self.contacts.len()).rev() {
                    let contact = &self.contacts[contact_index];
                    let other = if contact.fixture_a.body == body {
                        contact.fixture_b.body
                    } else if contact.fixture_b.body == body {
                        contact.fixture_a.body
                    } else {
                        continue;
                    };
                    if contact.in_island || !contact.touching {
                        continue;
                    }
                    self.island.contacts.push(contact_index);
                    self.contacts[contact_index].in_island = true;
                    if !self.bodies[other].in_island {
                        self.stack.push(other);
                        self.bodies[other].in_island = true;
                    }
                }
                for joint_index in (0..self.joints.len()).rev() {
                    let joint = &self.joints[joint_index];
                    let other = if joint.body_a == body {
                        joint.body_b
                    } else if joint.body_b == body {
                        joint.body_a
                    } else {
                        continue;
                    };
                    if joint.in_island {
                        continue;
                    }
                    self.island.joints.push(joint_index);
                    self.joints[joint_index].in_island = true;
                    if !self.bodies[other].in_island {
                        self.stack.push(other);
                        self.bodies[other].in_island = true;
                    }
                }
            }

            self.island.solve(
                step,
                self.gravity,
                self.allow_sleep,
                &mut self.bodies,
                &mut self.contacts,
                &mut self.joints,
            );

            // Static bodies may take part in other islands.
            for &body in &self.island.bodies {
                if self.bodies[body].body_type == BodyType::Static {
                    self.bodies[body].in_island = false;
                }
            }
        }

        // `b2Body::SynchronizeFixtures` for every body that was solved: the swept box from the
        // start-of-step transform to the current one.
        for body in self.bodies.iter().filter(|b| b.in_island && b.body_type != BodyType::Static) {
            let start = body.start_transform();
            for fixture in body.fixtures.iter().rev() {
                let swept = Aabb::combine(
                    fixture.def.shape.compute_aabb(start),
                    fixture.def.shape.compute_aabb(body.xf),
                );
                self.broad_phase.move_proxy(fixture.proxy, swept, body.xf.p - start.p);
            }
        }
        self.find_new_contacts();
    }
}
