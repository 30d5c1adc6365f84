//! The friction joint (`b2FrictionJoint`): "top-down" Coulomb friction between two bodies,
//! here a dynamic body and the static table.
//!
//! Each velocity iteration removes relative angular velocity with an impulse clamped to
//! ±maxTorque·h, then relative linear velocity at the anchors with the 2×2 effective mass,
//! the accumulated linear impulse clamped in norm to maxForce·h. There is no position
//! correction.

use super::body::Body;
use super::math::{clamp, cross, cross_sv, mul_mat, mul_rot, Mat22, Rot, Vec2};
use super::time_step::SolverData;
use super::BodyId;

/// Everything needed to create a friction joint (`b2FrictionJointDef`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrictionJointDef {
    /// First body (the table in the push task).
    pub body_a: BodyId,
    /// Second body.
    pub body_b: BodyId,
    /// Anchor in A's frame.
    pub local_anchor_a: Vec2,
    /// Anchor in B's frame.
    pub local_anchor_b: Vec2,
    /// Largest friction force in N.
    pub max_force: f32,
    /// Largest friction torque in N·m.
    pub max_torque: f32,
    /// Whether the two bodies may still collide with each other (false by default).
    pub collide_connected: bool,
}

impl FrictionJointDef {
    /// A joint between `body_a` and `body_b` with anchors at both origins and the given caps.
    pub fn new(body_a: BodyId, body_b: BodyId, max_force: f32, max_torque: f32) -> Self {
        FrictionJointDef {
            body_a,
            body_b,
            local_anchor_a: Vec2::ZERO,
            local_anchor_b: Vec2::ZERO,
            max_force,
            max_torque,
            collide_connected: false,
        }
    }
}

/// A friction joint and its solver temporaries (`b2FrictionJoint`).
#[derive(Clone, Debug)]
pub(crate) struct FrictionJoint {
    pub body_a: usize,
    pub body_b: usize,
    pub collide_connected: bool,
    /// `m_islandFlag`: already placed in an island this step.
    pub in_island: bool,
    local_anchor_a: Vec2,
    local_anchor_b: Vec2,
    linear_impulse: Vec2,
    angular_impulse: f32,
    max_force: f32,
    max_torque: f32,
    // Solver temporaries, set by `init_velocity_constraints`.
    index_a: usize,
    index_b: usize,
    r_a: Vec2,
    r_b: Vec2,
    inv_mass_a: f32,
    inv_mass_b: f32,
    inv_i_a: f32,
    inv_i_b: f32,
    linear_mass: Mat22,
    angular_mass: f32,
}

impl FrictionJoint {
    /// `b2FrictionJoint::b2FrictionJoint`: zero accumulated impulses.
    pub fn new(def: &FrictionJointDef) -> Self {
        FrictionJoint {
            body_a: def.body_a.0,
            body_b: def.body_b.0,
            collide_connected: def.collide_connected,
            in_island: false,
            local_anchor_a: def.local_anchor_a,
            local_anchor_b: def.local_anchor_b,
            linear_impulse: Vec2::ZERO,
            angular_impulse: 0.0,
            max_force: def.max_force,
            max_torque: def.max_torque,
            index_a: 0,
            index_b: 0,
            r_a: Vec2::ZERO,
            r_b: Vec2::ZERO,
            inv_mass_a: 0.0,
            inv_mass_b: 0.0,
            inv_i_a: 0.0,
            inv_i_b: 0.0,
            linear_mass: Mat22::default(),
            angular_mass: 0.0,
        }
    }

    /// `InitVelocityConstraints`: anchor arms, the effective masses
    /// K = [mA + mB + iA·rAy² + iB·rBy², −iA·rAx·rAy − iB·rBx·rBy; …] and the warm start
    /// with last step's impulses scaled by dtRatio.
    pub fn init_velocity_constraints(&mut self, bodies: &[Body], data: &mut SolverData) {
        let body_a = &bodies[self.body_a];
        let body_b = &bodies[self.body_b];
        self.index_a = body_a.island_index;
        self.index_b = body_b.island_index;
        let local_center_a = body_a.sweep.local_center;
        let local_center_b = body_b.sweep.local_center;
        self.inv_mass_a = body_a.inv_mass;
        self.inv_mass_b = body_b.inv_mass;
        self.inv_i_a = body_a.inv_inertia;
        self.inv_i_b = body_b.inv_inertia;

        let a_a = data.positions[self.index_a].a;
        let mut v_a = data.velocities[self.index_a].v;
        let mut w_a = data.velocities[self.index_a].w;
        let a_b = data.positions[self.index_b].a;
        let mut v_b = data.velocities[self.index_b].v;
        let mut w_b = data.velocities[self.index_b].w;

        let (q_a, q_b) = (Rot::from_angle(a_a), Rot::from_angle(a_b));
        self.r_a = mul_rot(q_a, self.local_anchor_a - local_center_a);
        self.r_b = mul_rot(q_b, self.local_anchor_b - local_center_b);

        let (m_a, m_b) = (self.inv_mass_a, self.inv_mass_b);
        let (i_a, i_b) = (self.inv_i_a, self.inv_i_b);
        let (r_a, r_b) = (self.r_a, self.r_b);

        let mut k = Mat22::default();
        k.ex.x = m_a + m_b + i_a * r_a.y * r_a.y + i_b * r_b.y * r_b.y;
        k.ex.y = -i_a * r_a.x * r_a.y - i_b * r_b.x * r_b.y;
        k.ey.x = k.ex.y;
        k.ey.y = m_a + m_b + i_a * r_a.x * r_a.x + i_b * r_b.x * r_b.x;
        self.linear_mass = k.inverse();

        self.angular_mass = i_a + i_b;
        if self.angular_mass > 0.0 {
            self.angular_mass = 1.0 / self.angular_mass;
        }

        if data.step.warm_starting {
            self.linear_impulse *= data.step.dt_ratio;
            self.angular_impulse *= data.step.dt_ratio;
            let p = self.linear_impulse;
            v_a -= m_a * p;
            w_a -= i_a * (cross(r_a, p) + self.angular_impulse);
            v_b += m_b * p;
            w_b += i_b * (cross(r_b, p) + self.angular_impulse);
        } else {
            self.linear_impulse = Vec2::ZERO;
            self.angular_impulse = 0.0;
        }

        data.velocities[self.index_a].v = v_a;
        data.velocities[self.index_a].w = w_a;
        data.velocities[self.index_b].v = v_b;
        data.velocities[self.index_b].w = w_b;
    }

    /// `SolveVelocityConstraints`: angular friction, then linear friction (see the module doc).
    pub fn solve_velocity_constraints(&mut self, data: &mut SolverData) {
        let mut v_a = data.velocities[self.index_a].v;
        let mut w_a = data.velocities[self.index_a].w;
        let mut v_b = data.velocities[self.index_b].v;
        let mut w_b = data.velocities[self.index_b].w;
        let (m_a, m_b) = (self.inv_mass_a, self.inv_mass_b);
        let (i_a, i_b) = (self.inv_i_a, self.inv_i_b);
        let h = data.step.dt;

        // Angular friction.
        {
            let c_dot = w_b - w_a;
            let mut impulse = -self.angular_mass * c_dot;
            let old_impulse = self.angular_impulse;
            let max_impulse = h * self.max_torque;
            self.angular_impulse = clamp(self.angular_impulse + impulse, -max_impulse, max_impulse);
            impulse = self.angular_impulse - old_impulse;
            w_a -= i_a * impulse;
            w_b += i_b * impulse;
        }

        // Linear friction.
        {
            let c_dot = v_b + cross_sv(w_b, self.r_b) - v_a - cross_sv(w_a, self.r_a);
            let mut impulse = -mul_mat(self.linear_mass, c_dot);
            let old_impulse = self.linear_impulse;
            self.linear_impulse += impulse;
            let max_impulse = h * self.max_force;
            if self.linear_impulse.length_squared() > max_impulse * max_impulse {
                self.linear_impulse.normalize();
                self.linear_impulse *= max_impulse;
            }
            impulse = self.linear_impulse - old_impulse;
            v_a -= m_a * impulse;
            w_a -= i_a * cross(self.r_a, impulse);
            v_b += m_b * impulse;
            w_b += i_b * cross(self.r_b, impulse);
        }

        data.velocities[self.index_a].v = v_a;
        data.velocities[self.index_a].w = w_a;
        data.velocities[self.index_b].v = v_b;
        data.velocities[self.index_b].w = w_b;
    }

    /// `SolvePositionConstraints`: a friction joint has no position error, so it is always
    /// solved.
    pub fn solve_position_constraints(&self, _data: &mut SolverData) -> bool {
        true
    }
}
