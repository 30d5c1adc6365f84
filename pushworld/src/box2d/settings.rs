//! Box2D 2.3.0's tuning constants (`b2Settings.h`) that the ported code reads.
//!
//! They are `f32` constants evaluated in `f32`, as the C++ `#define`s are, so derived values
//! such as [`MAX_ROTATION_SQUARED`] carry the same rounding.

/// `b2_epsilon` (`FLT_EPSILON`).
pub const EPSILON: f32 = f32::EPSILON;

/// `b2_maxFloat` (`FLT_MAX`).
pub const MAX_FLOAT: f32 = f32::MAX;

/// `b2_pi`, written as Box2D writes it. It rounds to the same `f32` as `std::f32::consts::PI`
/// (see the test), but the literal documents where the value comes from.
#[allow(clippy::approx_constant, clippy::excessive_precision)]
pub const PI: f32 = 3.14159265359;

/// Margin by which the broad phase fattens every bounding box (`b2_aabbExtension`).
pub const AABB_EXTENSION: f32 = 0.1;

/// How many steps of displacement the broad phase adds to a moving box (`b2_aabbMultiplier`).
pub const AABB_MULTIPLIER: f32 = 2.0;

/// Collision and constraint tolerance in metres (`b2_linearSlop`).
pub const LINEAR_SLOP: f32 = 0.005;

/// The skin radius of every polygon (`b2_polygonRadius = 2 * b2_linearSlop`).
pub const POLYGON_RADIUS: f32 = 2.0 * LINEAR_SLOP;

/// Relative normal speed below which collisions are inelastic (`b2_velocityThreshold`).
pub const VELOCITY_THRESHOLD: f32 = 1.0;

/// Largest position correction per contact per iteration (`b2_maxLinearCorrection`).
pub const MAX_LINEAR_CORRECTION: f32 = 0.2;

/// Largest translation of a body in one step (`b2_maxTranslation`).
pub const MAX_TRANSLATION: f32 = 2.0;

/// `b2_maxTranslationSquared`.
pub const MAX_TRANSLATION_SQUARED: f32 = MAX_TRANSLATION * MAX_TRANSLATION;

/// Largest rotation of a body in one step (`b2_maxRotation = 0.5 * b2_pi`).
pub const MAX_ROTATION: f32 = 0.5 * PI;

/// `b2_maxRotationSquared`.
pub const MAX_ROTATION_SQUARED: f32 = MAX_ROTATION * MAX_ROTATION;

/// Fraction of the overlap removed per position iteration (`b2_baumgarte`).
pub const BAUMGARTE: f32 = 0.2;

/// Time a body must rest before it may sleep (`b2_timeToSleep`).
pub const TIME_TO_SLEEP: f32 = 0.5;

/// Speed below which a body counts as resting (`b2_linearSleepTolerance`).
pub const LINEAR_SLEEP_TOLERANCE: f32 = 0.01;

/// Angular speed below which a body counts as resting (`b2_angularSleepTolerance`).
pub const ANGULAR_SLEEP_TOLERANCE: f32 = 2.0 / 180.0 * PI;

/// Box2D's `b2_maxManifoldPoints` is 2. The shape pairs this port registers (polygon–circle)
/// produce at most one point, so the manifold stores one and the two-point block solver is
/// not ported.
pub const MAX_MANIFOLD_POINTS: usize = 1;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box2d_pi_literal_is_the_nearest_f32_to_pi() {
        assert_eq!(PI, std::f32::consts::PI);
        assert_eq!(POLYGON_RADIUS, 0.01_f32);
    }
}
