//! A minimal `f32` port of the parts of Box2D 2.3.0 that the robot-pushing task runs.
//!
//! Box2D is Erin Catto's 2-D physics engine (<https://box2d.org>, zlib licence, © 2006–2013
//! Erin Catto). This module follows its algorithms and operation order function by function
//! (the Box2D names are given in each doc comment); it is an altered, partial version of
//! Box2D, not the original software.
//!
//! # Layout
//! A [`World`] owns bodies (created from a [`BodyDef`], given shapes by a [`FixtureDef`]),
//! friction joints ([`FrictionJointDef`]) and the contacts between fixtures. [`World::step`]
//! destroys contacts whose broad-phase boxes separated and updates the others' manifolds
//! ([`collision`]), finds the islands of touching contacts and joints among the awake bodies,
//! and solves each island (`island.rs`): velocity integration, the joint and contact velocity
//! iterations with warm starting (`friction_joint.rs`, `contact_solver.rs`), position
//! integration, the position iterations and sleeping. It then moves the bodies' broad-phase
//! boxes and creates contacts for new overlaps (`broad_phase.rs`).
//!
//! # What is ported, and what is not
//! Ported: rigid bodies (static and dynamic), circle and box-polygon shapes with their mass
//! data and bounding boxes, friction joints, the polygon–circle manifold, the contact solver
//! on its one-point path, contact lifetimes from fat bounding boxes, the island search,
//! `b2Island::Solve` and sleeping (with every way Box2D wakes a body on this path), all in
//! `f32` with Box2D's operation order. Sleep matters: a slowly creeping body that falls asleep
//! has its velocity zeroed, which moves final positions by up to about 10⁻⁶.
//!
//! Not ported, because the push task never reaches them:
//! * **Continuous collision (TOI).** Box2D runs it only for bullets and for pairs with a
//!   static or kinematic body, and the push task's only static body collides with nothing
//!   (docs/design.md §5.8). A world with static–dynamic contacts would differ from Box2D here.
//! * **The dynamic tree.** Pairs are found by scanning all proxies, with the same fat boxes;
//!   only the order of several contacts created in one step can differ.
//! * **Other shape pairs.** Only polygon–circle has a collide function, so other pairs never
//!   collide (Box2D likewise leaves some pairs, such as edge–edge, unregistered). With it go
//!   the two-point manifold and the block solver, kinematic bodies, sensors, filters, listeners
//!   and every joint type other than the friction joint.
//!
//! Bit-exactness also needs glibc's `sinf`/`cosf` (LLVM may merge a pair into `sincosf`,
//! which glibc computes with the same kernel), which `f32::sin`/`f32::cos` reach on
//! linux-gnu; with another libm the last bits can differ. Rust never fuses multiply-adds on
//! its own, so no build flag is needed.

mod body;
mod broad_phase;
pub mod collision;
mod contact;
mod contact_solver;
mod friction_joint;
mod island;
pub mod math;
pub mod settings;
pub mod shapes;
mod time_step;
mod world;

pub use body::{BodyDef, BodyType, FixtureDef};
pub use friction_joint::FrictionJointDef;
pub use math::Vec2;
pub use shapes::{CircleShape, MassData, PolygonShape, Shape};
pub use world::World;

/// Handle of a body in its [`World`] (an index in creation order). Only the world that
/// created it knows it: another world's id addresses another body or panics.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct BodyId(pub(crate) usize);
