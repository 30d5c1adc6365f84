//! Per-step solver state (`b2TimeStep.h`): the [`TimeStep`] parameters and the island's
//! [`Position`] / [`Velocity`] buffers that joints and contacts read and write by island index.

use super::math::Vec2;

/// Parameters of one `World::step` (`b2TimeStep`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimeStep {
    /// Time step h in seconds.
    pub dt: f32,
    /// 1/h, or 0 when h = 0.
    pub inv_dt: f32,
    /// h / h_previous (`inv_dt0 * dt`), 0 on the first step; rescales warm-start impulses.
    pub dt_ratio: f32,
    /// Sequential-impulse iterations on velocities.
    pub velocity_iterations: usize,
    /// Upper bound on the (early-exit) position iterations.
    pub position_iterations: usize,
    /// Whether last step's impulses warm-start this one (always on in Box2D's default world).
    pub warm_starting: bool,
}

/// Centre of mass and angle of an island body during the solve (`b2Position`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Position {
    /// World centre of mass.
    pub c: Vec2,
    /// Angle in radians.
    pub a: f32,
}

/// Linear and angular velocity of an island body during the solve (`b2Velocity`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Velocity {
    /// Linear velocity of the centre of mass.
    pub v: Vec2,
    /// Angular velocity in rad/s.
    pub w: f32,
}

/// What a joint sees during the solve (`b2SolverData`).
pub struct SolverData<'a> {
    /// The step being solved.
    pub step: TimeStep,
    /// Island positions, indexed by island index.
    pub positions: &'a mut [Position],
    /// Island velocities, indexed by island index.
    pub velocities: &'a mut [Velocity],
}
