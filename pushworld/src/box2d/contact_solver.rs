//! The sequential-impulse contact solver (`b2ContactSolver`) on its one-point path.
//!
//! Per contact it builds a velocity constraint (normal and tangent effective masses, the
//! restitution bias) and a position constraint (the manifold in local form). Each velocity
//! iteration solves friction first, clamped to ±μ·λₙ, then the non-penetration impulse,
//! clamped to λₙ ≥ 0. The position pass pushes overlapping shapes apart by
//! clamp(β·(C + slop), −maxCorrection, 0) per iteration.

use super::body::Body;
use super::collision::WorldManifold;
use super::contact::Contact;
use super::math::{
    clamp, cross, cross_sv, cross_vs, dot, max, min, mul_rot, mul_transform, Rot, Transform, Vec2,
};
use super::settings::{
    BAUMGARTE, LINEAR_SLOP, MAX_LINEAR_CORRECTION, MAX_MANIFOLD_POINTS, VELOCITY_THRESHOLD,
};
use super::time_step::{Position, TimeStep, Velocity};

/// Per-point velocity-solver state (`b2VelocityConstraintPoint`).
#[derive(Clone, Copy, Debug, Default)]
struct VelocityConstraintPoint {
    r_a: Vec2,
    r_b: Vec2,
    normal_impulse: f32,
    tangent_impulse: f32,
    normal_mass: f32,
    tangent_mass: f32,
    velocity_bias: f32,
}

/// Per-contact velocity-solver state (`b2ContactVelocityConstraint`).
#[derive(Clone, Copy, Debug, Default)]
struct VelocityConstraint {
    points: [VelocityConstraintPoint; MAX_MANIFOLD_POINTS],
    normal: Vec2,
    index_a: usize,
    index_b: usize,
    inv_mass_a: f32,
    inv_mass_b: f32,
    inv_i_a: f32,
    inv_i_b: f32,
    friction: f32,
    restitution: f32,
    tangent_speed: f32,
    point_count: usize,
    contact_index: usize,
}

/// Per-contact position-solver state (`b2ContactPositionConstraint`), `e_faceA` only.
#[derive(Clone, Copy, Debug, Default)]
struct PositionConstraint {
    local_points: [Vec2; MAX_MANIFOLD_POINTS],
    local_normal: Vec2,
    local_point: Vec2,
    index_a: usize,
    index_b: usize,
    inv_mass_a: f32,
    inv_mass_b: f32,
    local_center_a: Vec2,
    local_center_b: Vec2,
    inv_i_a: f32,
    inv_i_b: f32,
    radius_a: f32,
    radius_b: f32,
    point_count: usize,
}

/// The contact solver for one island. Its buffers are reused across steps, so a step
/// allocates nothing once the world has seen its largest island.
#[derive(Debug, Default)]
pub(crate) struct ContactSolver {
    step_dt_ratio: f32,
    warm_starting: bool,
    velocity_constraints: Vec<VelocityConstraint>,
    position_constraints: Vec<PositionConstraint>,
}

impl ContactSolver {
    /// `b2ContactSolver::b2ContactSolver`: the position-independent parts of the constraints
    /// for the island's `contact_indices` (all touching), with warm-start impulses scaled by
    /// dtRatio.
    pub fn reset(
        &mut self,
        step: &TimeStep,
        contacts: &[Contact],
        contact_indices: &[usize],
        bodies: &[Body],
    ) {
        self.step_dt_ratio = step.dt_ratio;
        self.warm_starting = step.warm_starting;
        self.velocity_constraints.clear();
        self.position_constraints.clear();

        for (i, &contact_index) in contact_indices.iter().enumerate() {
            let contact = &contacts[contact_index];
            let (radius_a, radius_b) = contact.radii(bodies);
            let body_a = &bodies[contact.fixture_a.body];
            let body_b = &bodies[contact.fixture_b.body];
            let manifold = &contact.manifold;
            let point_count = manifold.point_count;

            let mut vc = VelocityConstraint {
                friction: contact.friction,
                restitution: contact.restitution,
                tangent_speed: contact.tangent_speed,
                index_a: body_a.island_index,
                index_b: body_b.island_index,
                inv_mass_a: body_a.inv_mass,
                inv_mass_b: body_b.inv_mass,
                inv_i_a: body_a.inv_inertia,
                inv_i_b: body_b.inv_inertia,
                contact_index: i,
                point_count,
                ..VelocityConstraint::default()
            };
            let mut pc = PositionConstraint {
                index_a: body_a.island_index,
                index_b: body_b.island_index,
                inv_mass_a: body_a.inv_mass,
                inv_mass_b: body_b.inv_mass,
                local_center_a: body_a.sweep.local_center,
                local_center_b: body_b.sweep.local_center,
                inv_i_a: body_a.inv_inertia,
                inv_i_b: body_b.inv_inertia,
                local_normal: manifold.local_normal,
                local_point: manifold.local_point,
                point_count,
                radius_a,
                radius_b,
                ..PositionConstraint::default()
            };
            for j in 0..point_count {
                let cp = &manifold.points[j];
                let vcp = &mut vc.points[j];
                if self.warm_starting {
                    vcp.normal_impulse = self.step_dt_ratio * cp.normal_impulse;
                    vcp.tangent_impulse = self.step_dt_ratio * cp.tangent_impulse;
                } else {
                    vcp.normal_impulse = 0.0;
                    vcp.tangent_impulse = 0.0;
                }
                pc.local_points[j] = cp.local_point;
            }
            self.velocity_constraints.push(vc);
            self.position_constraints.push(pc);
        }
    }

    /// `InitializeVelocityConstraints`: world contact points, effective masses
    /// k = mA + mB + iA·(rA×n)² + iB·(rB×n)² for the normal and the tangent, and the
    /// restitution bias for approach speeds above the velocity threshold.
    pub fn initialize_velocity_constraints(
        &mut self,
        contacts: &[Contact],
        contact_indices: &[usize],
        positions: &[Position],
        velocities: &[Velocity],
    ) {
        for (vc, pc) in self.velocity_constraints.iter_mut().zip(&self.position_constraints) {
            let (radius_a, radius_b) = (pc.radius_a, pc.radius_b);
            let manifold = &contacts[contact_indices[vc.contact_index]].manifold;
            let (index_a, index_b) = (vc.index_a, vc.index_b);
            let (m_a, m_b) = (vc.inv_mass_a, vc.inv_mass_b);
            let (i_a, i_b) = (vc.inv_i_a, vc.inv_i_b);

            let c_a = positions[index_a].c;
            let a_a = positions[index_a].a;
            let v_a = velocities[index_a].v;
            let w_a = velocities[index_a].w;
            let c_b = positions[index_b].c;
            let a_b = positions[index_b].a;
            let v_b = velocities[index_b].v;
            let w_b = velocities[index_b].w;

            let xf_a = body_transform(c_a, a_a, pc.local_center_a);
            let xf_b = body_transform(c_b, a_b, pc.local_center_b);
            let world_manifold = WorldManifold::new(manifold, xf_a, radius_a, xf_b, radius_b);
            vc.normal = world_manifold.normal;

            for j in 0..vc.point_count {
                let vcp = &mut vc.points[j];
                vcp.r_a = world_manifold.points[j] - c_a;
                vcp.r_b = world_manifold.points[j] - c_b;

                let rn_a = cross(vcp.r_a, vc.normal);
                let rn_b = cross(vcp.r_b, vc.normal);
                let k_normal = m_a + m_b + i_a * rn_a * rn_a + i_b * rn_b * rn_b;
                vcp.normal_mass = if k_normal > 0.0 { 1.0 / k_normal } else { 0.0 };

                let tangent = cross_vs(vc.normal, 1.0);
                let rt_a = cross(vcp.r_a, tangent);
                let rt_b = cross(vcp.r_b, tangent);
                let k_tangent = m_a + m_b + i_a * rt_a * rt_a + i_b * rt_b * rt_b;
                vcp.tangent_mass = if k_tangent > 0.0 { 1.0 / k_tangent } else { 0.0 };

                // Velocity bias for restitution.
                vcp.velocity_bias = 0.0;
                let v_rel = dot(vc.normal, v_b + cross_sv(w_b, vcp.r_b) - v_a - cross_sv(w_a, vcp.r_a));
                if v_rel < -VELOCITY_THRESHOLD {
                    vcp.velocity_bias = -vc.restitution * v_rel;
                }
            }
        }
    }

    /// `WarmStart`: applies the carried-over impulses P = λₙ·n + λₜ·t.
    pub fn warm_start(&self, velocities: &mut [Velocity]) {
        for vc in &self.velocity_constraints {
            let (index_a, index_b) = (vc.index_a, vc.index_b);
            let (m_a, i_a, m_b, i_b) = (vc.inv_mass_a, vc.inv_i_a, vc.inv_mass_b, vc.inv_i_b);
            let mut v_a = velocities[index_a].v;
            let mut w_a = velocities[index_a].w;
            let mut v_b = velocities[index_b].v;
            let mut w_b = velocities[index_b].w;
            let normal = vc.normal;
            let tangent = cross_vs(normal, 1.0);
            for vcp in &vc.points[..vc.point_count] {
                let p = vcp.normal_impulse * normal + vcp.tangent_impulse * tangent;
                w_a -= i_a * cross(vcp.r_a, p);
                v_a -= m_a * p;
                w_b += i_b * cross(vcp.r_b, p);
                v_b += m_b * p;
            }
            velocities[index_a].v = v_a;
            velocities[index_a].w = w_a;
            velocities[index_b].v = v_b;
            velocities[index_b].w = w_b;
        }
    }

    /// `SolveVelocityConstraints`: friction first (non-penetration matters more, so it goes
    /// last), then the normal impulse, each clamped on its accumulated value.
    pub fn solve_velocity_constraints(&mut self, velocities: &mut [Velocity]) {
        for vc in &mut self.velocity_constraints {
            let (index_a, index_b) = (vc.index_a, vc.index_b);
            let (m_a, i_a, m_b, i_b) = (vc.inv_mass_a, vc.inv_i_a, vc.inv_mass_b, vc.inv_i_b);
            let mut v_a = velocities[index_a].v;
            let mut w_a = velocities[index_a].w;
            let mut v_b = velocities[index_b].v;
            let mut w_b = velocities[index_b].w;
            let normal = vc.normal;
            let tangent = cross_vs(normal, 1.0);
            let friction = vc.friction;

            for vcp in &mut vc.points[..vc.point_count] {
                // Relative velocity at the contact.
                let dv = v_b + cross_sv(w_b, vcp.r_b) - v_a - cross_sv(w_a, vcp.r_a);
                let vt = dot(dv, tangent) - vc.tangent_speed;
                let mut lambda = vcp.tangent_mass * (-vt);
                let max_friction = friction * vcp.normal_impulse;
                let new_impulse = clamp(vcp.tangent_impulse + lambda, -max_friction, max_friction);
                lambda = new_impulse - vcp.tangent_impulse;
                vcp.tangent_impulse = new_impulse;
                let p = lambda * tangent;
                v_a -= m_a * p;
                w_a -= i_a * cross(vcp.r_a, p);
                v_b += m_b * p;
                w_b += i_b * cross(vcp.r_b, p);
            }

            // Box2D solves two-point manifolds as a block LCP; every manifold here has one.
            if vc.point_count == 1 {
                let vcp = &mut vc.points[0];
                let dv = v_b + cross_sv(w_b, vcp.r_b) - v_a - cross_sv(w_a, vcp.r_a);
                let vn = dot(dv, normal);
                let mut lambda = -vcp.normal_mass * (vn - vcp.velocity_bias);
                let new_impulse = max(vcp.normal_impulse + lambda, 0.0);
                lambda = new_impulse - vcp.normal_impulse;
                vcp.normal_impulse = new_impulse;
                let p = lambda * normal;
                v_a -= m_a * p;
                w_a -= i_a * cross(vcp.r_a, p);
                v_b += m_b * p;
                w_b += i_b * cross(vcp.r_b, p);
            }

            velocities[index_a].v = v_a;
            velocities[index_a].w = w_a;
            velocities[index_b].v = v_b;
            velocities[index_b].w = w_b;
        }
    }

    /// `StoreImpulses`: keeps the accumulated impulses in the manifolds for the next step.
    pub fn store_impulses(&self, contacts: &mut [Contact], contact_indices: &[usize]) {
        for vc in &self.velocity_constraints {
            let manifold = &mut contacts[contact_indices[vc.contact_index]].manifold;
            for j in 0..vc.point_count {
                manifold.points[j].normal_impulse = vc.points[j].normal_impulse;
                manifold.points[j].tangent_impulse = vc.points[j].tangent_impulse;
            }
        }
    }

    /// `SolvePositionConstraints`: one Gauss–Seidel pass of non-linear position correction.
    /// Returns whether the deepest overlap is within 3·linearSlop, so the island can stop
    /// iterating early.
    pub fn solve_position_constraints(&self, positions: &mut [Position]) -> bool {
        let mut min_separation = 0.0_f32;
        for pc in &self.position_constraints {
            let (index_a, index_b) = (pc.index_a, pc.index_b);
            let (m_a, i_a, m_b, i_b) = (pc.inv_mass_a, pc.inv_i_a, pc.inv_mass_b, pc.inv_i_b);
            let mut c_a = positions[index_a].c;
            let mut a_a = positions[index_a].a;
            let mut c_b = positions[index_b].c;
            let mut a_b = positions[index_b].a;

            for j in 0..pc.point_count {
                let xf_a = body_transform(c_a, a_a, pc.local_center_a);
                let xf_b = body_transform(c_b, a_b, pc.local_center_b);

                // b2PositionSolverManifold::Initialize, e_faceA.
                let normal = mul_rot(xf_a.q, pc.local_normal);
                let plane_point = mul_transform(xf_a, pc.local_point);
                let clip_point = mul_transform(xf_b, pc.local_points[j]);
                let separation = dot(clip_point - plane_point, normal) - pc.radius_a - pc.radius_b;
                let point = clip_point;

                let r_a = point - c_a;
                let r_b = point - c_b;
                min_separation = min(min_separation, separation);

                // Prevent large corrections and allow slop.
                let c = clamp(BAUMGARTE * (separation + LINEAR_SLOP), -MAX_LINEAR_CORRECTION, 0.0);
                let rn_a = cross(r_a, normal);
                let rn_b = cross(r_b, normal);
                let k = m_a + m_b + i_a * rn_a * rn_a + i_b * rn_b * rn_b;
                let impulse = if k > 0.0 { -c / k } else { 0.0 };
                let p = impulse * normal;
                c_a -= m_a * p;
                a_a -= i_a * cross(r_a, p);
                c_b += m_b * p;
                a_b += i_b * cross(r_b, p);
            }

            positions[index_a].c = c_a;
            positions[index_a].a = a_a;
            positions[index_b].c = c_b;
            positions[index_b].a = a_b;
        }
        // Box2D cannot expect separations ≥ −slop, since it never pushes above −slop.
        min_separation >= -3.0 * LINEAR_SLOP
    }
}

/// The body-origin transform of a body whose centre of mass is at `c` with angle `a`.
fn body_transform(c: Vec2, a: f32, local_center: Vec2) -> Transform {
    let q = Rot::from_angle(a);
    Transform { q, p: c - mul_rot(q, local_center) }
}
