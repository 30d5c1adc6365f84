//! The world (`b2World`): bodies, friction joints and contacts, and [`World::step`], which runs
//! `Collide` (every contact's manifold) and then `Solve` (island search and [`Island::solve`]).

use super::body::{Body, BodyDef, BodyType, FixtureDef};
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
    bodies: Vec<Body>,
    joints: Vec<FrictionJoint>,
    contacts: Vec<Contact>,
    /// `e_newFixture`, widened to "fixtures or joints changed": the contact list is rebuilt at
    /// the start of the next step.
    contacts_stale: bool,
    /// 1/h of the previous step (`m_inv_dt0`), 0 before the first step.
    inv_dt0: f32,
    island: Island,
    stack: Vec<usize>,
}

impl World {
    /// An empty world with the given gravity (`b2World::b2World`).
    pub fn new(gravity: Vec2) -> Self {
        World {
            gravity,
            bodies: Vec::new(),
            joints: Vec::new(),
            contacts: Vec::new(),
            contacts_stale: false,
            inv_dt0: 0.0,
            island: Island::default(),
            stack: Vec::new(),
        }
    }

    /// Adds a body without fixtures (`b2World::CreateBody`).
    pub fn create_body(&mut self, def: &BodyDef) -> BodyId {
        self.bodies.push(Body::new(def));
        BodyId(self.bodies.len() - 1)
    }

    /// Attaches a fixture (`b2Body::CreateFixture`); a fixture with positive density resets the
    /// body's mass data, as in Box2D.
    pub fn create_fixture(&mut self, body: BodyId, def: &FixtureDef) {
        let target = &mut self.bodies[body.0];
        target.fixtures.push(*def);
        if def.density > 0.0 {
            target.reset_mass_data();
        }
        self.contacts_stale = true;
    }

    /// Adds a friction joint (`b2World::CreateJoint`). Unless `collide_connected` is set, the
    /// two bodies stop colliding with each other.
    pub fn create_friction_joint(&mut self, def: &FrictionJointDef) {
        self.joints.push(FrictionJoint::new(def));
        self.contacts_stale = true;
    }

    /// Accumulates a force applied at a world `point` until the end of the next step
    /// (`b2Body::ApplyForce`; static bodies ignore it). An off-centre point adds a torque.
    pub fn apply_force(&mut self, body: BodyId, force: Vec2, point: Vec2) {
        let target = &mut self.bodies[body.0];
        if target.body_type != BodyType::Dynamic {
            return;
        }
        target.force += force;
        target.torque += cross(point - target.sweep.c, force);
    }

    /// Accumulates a torque until the end of the next step (`b2Body::ApplyTorque`).
    pub fn apply_torque(&mut self, body: BodyId, torque: f32) {
        let target = &mut self.bodies[body.0];
        if target.body_type != BodyType::Dynamic {
            return;
        }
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

    /// Rotational inertia about the centre of mass (`b2Body::GetInertia` less the
    /// parallel-axis term, i.e. Box2D's `m_I`).
    pub fn inertia(&self, body: BodyId) -> f32 {
        self.bodies[body.0].inertia
    }

    /// Whether the fixtures of two bodies currently touch (a contact with manifold points).
    pub fn touching(&self, first: BodyId, second: BodyId) -> bool {
        self.contacts.iter().any(|contact| {
            let pair = (contact.fixture_a.body, contact.fixture_b.body);
            contact.touching && (pair == (first.0, second.0) || pair == (second.0, first.0))
        })
    }

    /// Advances the world by `dt` seconds (`b2World::Step`): updates every contact, solves the
    /// islands, then clears the accumulated forces.
    pub fn step(&mut self, dt: f32, velocity_iterations: usize, position_iterations: usize) {
        if self.contacts_stale {
            self.find_contacts();
            self.contacts_stale = false;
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

        // Collide: Box2D updates only contacts whose fat AABBs overlap and re-creates the
        // others when they come close; every contact here is always updated, which gives the
        // same manifolds (an empty manifold also drops the warm-start impulses).
        for contact in &mut self.contacts {
            contact.update(&self.bodies);
        }

        if step.dt > 0.0 {
            self.solve(&step);
            self.inv_dt0 = step.inv_dt;
        }

        for body in &mut self.bodies {
            body.force = Vec2::ZERO;
            body.torque = 0.0;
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

    /// Stands in for the broad phase (`FindNewContacts` and the filtering in `Collide`): one
    /// contact per fixture pair of different bodies that may collide and has a registered
    /// collide function. Contacts that survive keep their manifold, so warm starting goes on.
    fn find_contacts(&mut self) {
        let mut contacts = Vec::new();
        for body_a in 0..self.bodies.len() {
            for body_b in body_a + 1..self.bodies.len() {
                if !self.should_collide(body_a, body_b) {
                    continue;
                }
                for fixture_a in 0..self.bodies[body_a].fixtures.len() {
                    for fixture_b in 0..self.bodies[body_b].fixtures.len() {
                        let first = FixtureRef { body: body_a, fixture: fixture_a };
                        let second = FixtureRef { body: body_b, fixture: fixture_b };
                        let Some((a, b)) = registered_pair(&self.bodies, first, second) else {
                            continue;
                        };
                        let existing = self.contacts.iter().find(|c| c.fixture_a == a && c.fixture_b == b);
                        contacts.push(match existing {
                            Some(contact) => contact.clone(),
                            None => Contact::new(&self.bodies, a, b),
                        });
                    }
                }
            }
        }
        self.contacts = contacts;
    }

    /// `b2World::Solve`: depth-first search for islands over touching contacts and joints,
    /// seeded from the bodies newest first and visiting each body's edges newest first, as
    /// Box2D's linked lists do. Static bodies join islands but do not connect them.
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
            if self.bodies[seed].in_island || self.bodies[seed].body_type == BodyType::Static {
                continue;
            }
            self.island.clear();
            self.stack.clear();
            self.stack.push(seed);
            self.bodies[seed].in_island = true;

            while let Some(body) = self.stack.pop() {
                self.island.add_body(&mut self.bodies, body);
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

            self.island.solve(step, self.gravity, &mut self.bodies, &mut self.contacts, &mut self.joints);

            // Static bodies may take part in other islands.
            for &body in &self.island.bodies {
                if self.bodies[body].body_type == BodyType::Static {
                    self.bodies[body].in_island = false;
                }
            }
        }
    }
}
