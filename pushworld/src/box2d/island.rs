//! One island of the constraint graph and its time step (`b2Island::Solve`).
//!
//! The stages run in Box2D's order: integrate velocities from forces (with damping), build the
//! contact constraints and warm-start them, initialise (and warm-start) the joints, run the
//! velocity iterations (all joints, then all contacts), store the contact impulses, integrate
//! positions with Box2D's per-step translation and rotation caps, run the position iterations
//! with early exit, write the results back to the bodies, and put the island to sleep once
//! every body in it has rested for [`TIME_TO_SLEEP`].

use super::body::{Body, BodyType};
use super::contact::Contact;
use super::contact_solver::ContactSolver;
use super::friction_joint::FrictionJoint;
use super::math::{abs, clamp, dot, min, Vec2};
use super::settings::{
    ANGULAR_SLEEP_TOLERANCE, LINEAR_SLEEP_TOLERANCE, MAX_FLOAT, MAX_ROTATION, MAX_ROTATION_SQUARED,
    MAX_TRANSLATION, MAX_TRANSLATION_SQUARED, TIME_TO_SLEEP,
};
use super::time_step::{Position, SolverData, TimeStep, Velocity};

/// The bodies, contacts and joints of one island, by index into the world's arrays, and the
/// solver buffers. Reused across islands and steps.
#[derive(Debug, Default)]
pub(crate) struct Island {
    pub bodies: Vec<usize>,
    pub contacts: Vec<usize>,
    pub joints: Vec<usize>,
    positions: Vec<Position>,
    velocities: Vec<Velocity>,
    contact_solver: ContactSolver,
}

impl Island {
    /// `b2Island::Clear`.
    pub fn clear(&mut self) {
        self.bodies.clear();
        self.contacts.clear();
        self.joints.clear();
    }

    /// `b2Island::Add(b2Body*)`: records the body's island index.
    pub fn add_body(&mut self, bodies: &mut [Body], body: usize) {
        bodies[body].island_index = self.bodies.len();
        self.bodies.push(body);
    }

    /// `b2Island::Solve`.
    pub fn solve(
        &mut self,
        step: &TimeStep,
        gravity: Vec2,
        allow_sleep: bool,
        bodies: &mut [Body],
        contacts: &mut [Contact],
        joints: &mut [FrictionJoint],
    ) {
        let h = step.dt;

        // Integrate velocities and apply damping; initialise the body state.
        self.positions.clear();
        self.velocities.clear();
        for &body_index in &self.bodies {
            let body = &mut bodies[body_index];
            let c = body.sweep.c;
            let a = body.sweep.a;
            let mut v = body.linear_velocity;
            let mut w = body.angular_velocity;
            body.sweep.c0 = body.sweep.c;
            body.sweep.a0 = body.sweep.a;
            if body.body_type == BodyType::Dynamic {
                v += h * (body.gravity_scale * gravity + body.inv_mass * body.force);
                w += h * body.inv_inertia * body.torque;
                // Taylor approximation of exp(−c·h), as Box2D 2.3.0 has it.
                v *= clamp(1.0 - h * body.linear_damping, 0.0, 1.0);
                w *= clamp(1.0 - h * body.angular_damping, 0.0, 1.0);
            }
            self.positions.push(Position { c, a });
            self.velocities.push(Velocity { v, w });
        }

        // Contact constraints first (with their warm start), then the joints.
        self.contact_solver.reset(step, contacts, &self.contacts, bodies);
        self.contact_solver.initialize_velocity_constraints(
            contacts,
            &self.contacts,
            &self.positions,
            &self.velocities,
        );
        if step.warm_starting {
            self.contact_solver.warm_start(&mut self.velocities);
        }
        {
            let mut data =
                SolverData { step: *step, positions: &mut self.positions, velocities: &mut self.velocities };
            for &joint in &self.joints {
                joints[joint].init_velocity_constraints(bodies, &mut data);
            }
        }

        // Velocity iterations.
        for _ in 0..step.velocity_iterations {
            let mut data =
                SolverData { step: *step, positions: &mut self.positions, velocities: &mut self.velocities };
            for &joint in &self.joints {
                joints[joint].solve_velocity_constraints(&mut data);
            }
            self.contact_solver.solve_velocity_constraints(data.velocities);
        }
        self.contact_solver.store_impulses(contacts, &self.contacts);

        // Integrate positions.
        for (position, velocity) in self.positions.iter_mut().zip(self.velocities.iter_mut()) {
            let mut c = position.c;
            let mut a = position.a;
            let mut v = velocity.v;
            let mut w = velocity.w;

            // Cap large velocities.
            let translation = h * v;
            if dot(translation, translation) > MAX_TRANSLATION_SQUARED {
                let ratio = MAX_TRANSLATION / translation.length();
                v *= ratio;
            }
            let rotation = h * w;
            if rotation * rotation > MAX_ROTATION_SQUARED {
                let ratio = MAX_ROTATION / abs(rotation);
                w *= ratio;
            }

            c += h * v;
            a += h * w;
            *position = Position { c, a };
            *velocity = Velocity { v, w };
        }

        // Position iterations, stopping once contacts and joints are within tolerance.
        let mut position_solved = false;
        for _ in 0..step.position_iterations {
            let contacts_okay = self.contact_solver.solve_position_constraints(&mut self.positions);
            let mut joints_okay = true;
            let mut data =
                SolverData { step: *step, positions: &mut self.positions, velocities: &mut self.velocities };
            for &joint in &self.joints {
                let joint_okay = joints[joint].solve_position_constraints(&mut data);
                joints_okay = joints_okay && joint_okay;
            }
            if contacts_okay && joints_okay {
                position_solved = true;
                break;
            }
        }

        // Copy the state back to the bodies.
        for (i, &body_index) in self.bodies.iter().enumerate() {
            let body = &mut bodies[body_index];
            body.sweep.c = self.positions[i].c;
            body.sweep.a = self.positions[i].a;
            body.linear_velocity = self.velocities[i].v;
            body.angular_velocity = self.velocities[i].w;
            body.synchronize_transform();
        }

        if allow_sleep {
            let mut min_sleep_time = MAX_FLOAT;
            let lin_tol_sqr = LINEAR_SLEEP_TOLERANCE * LINEAR_SLEEP_TOLERANCE;
            let ang_tol_sqr = ANGULAR_SLEEP_TOLERANCE * ANGULAR_SLEEP_TOLERANCE;
            for &body_index in &self.bodies {
                let body = &mut bodies[body_index];
                if body.body_type == BodyType::Static {
                    continue;
                }
                if !body.auto_sleep
                    || body.angular_velocity * body.angular_velocity > ang_tol_sqr
                    || dot(body.linear_velocity, body.linear_velocity) > lin_tol_sqr
                {
                    body.sleep_time = 0.0;
                    min_sleep_time = 0.0;
                } else {
                    body.sleep_time += h;
                    min_sleep_time = min(min_sleep_time, body.sleep_time);
                }
            }
            if min_sleep_time >= TIME_TO_SLEEP && position_solved {
                for &body_index in &self.bodies {
                    bodies[body_index].set_awake(false);
                }
            }
        }
    }
}
