//! Box2D-faithful 2-D rigid-body simulation of the robot-pushing benchmarks `push3` and
//! `push4` (Wang & Jegelka, ICML 2017; used by UBO-Boltz, RA-L 2021).
//!
//! * [`push3`] and [`push4`] run one episode and return an [`Episode`]; the cost the paper
//!   minimises is [`Episode::distance_to`]`(`[`GOAL`]`)`.
//! * [`box2d`] is the physics underneath: a minimal `f32` port of Box2D 2.3.0 by Erin Catto
//!   (<https://box2d.org>, zlib licence), which the original benchmark ran through pybox2d.
//!   It keeps Box2D's algorithms and operation order, so on linux-gnu the episodes reproduce
//!   the original's object positions bit for bit (see `tests/reference.rs`).
//!
//! Box2D's licence asks that the origin of the software not be misrepresented and that
//! altered versions be marked as such: this crate is an altered, partial Rust port, written
//! from Box2D 2.3.0's sources, and is not the original software.

pub mod box2d;
mod task;

pub use task::{push3, push4, Episode, GOAL, MAX_PUSH_DURATION};
