//! Box2D's `b2Math.h`: [`Vec2`], [`Rot`], [`Transform`], [`Mat22`] and the free functions the
//! solver uses, in `f32`.
//!
//! Every operation is written in the same order as Box2D's inline C++ so that each intermediate
//! rounds to the same `f32` (Rust never fuses `a * b + c` into one FMA on its own). The
//! comparison helpers [`min`], [`max`], [`clamp`] and [`abs`] copy Box2D's ternaries on purpose:
//! `f32::min` and friends treat NaN and signed zeros differently.

use std::ops::{Add, AddAssign, Mul, MulAssign, Neg, Sub, SubAssign};

use super::settings::EPSILON;

/// A 2-D column vector (`b2Vec2`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Vec2 {
    /// First coordinate.
    pub x: f32,
    /// Second coordinate.
    pub y: f32,
}

impl Vec2 {
    /// The zero vector (`b2Vec2_zero`).
    pub const ZERO: Vec2 = Vec2 { x: 0.0, y: 0.0 };

    /// Builds a vector from its coordinates.
    pub const fn new(x: f32, y: f32) -> Self {
        Vec2 { x, y }
    }

    /// Euclidean norm, `sqrt(x*x + y*y)` (`b2Vec2::Length`).
    pub fn length(self) -> f32 {
        (self.x * self.x + self.y * self.y).sqrt()
    }

    /// Squared norm, `x*x + y*y` (`b2Vec2::LengthSquared`).
    pub fn length_squared(self) -> f32 {
        self.x * self.x + self.y * self.y
    }

    /// Scales the vector to unit length and returns the old length (`b2Vec2::Normalize`).
    ///
    /// Box2D multiplies by `1/length` rather than dividing each coordinate, and leaves a vector
    /// shorter than `f32::EPSILON` unchanged (returning 0); both are kept.
    pub fn normalize(&mut self) -> f32 {
        let length = self.length();
        if length < EPSILON {
            return 0.0;
        }
        let inv_length = 1.0 / length;
        self.x *= inv_length;
        self.y *= inv_length;
        length
    }
}

impl Add for Vec2 {
    type Output = Vec2;
    fn add(self, other: Vec2) -> Vec2 {
        Vec2::new(self.x + other.x, self.y + other.y)
    }
}

impl Sub for Vec2 {
    type Output = Vec2;
    fn sub(self, other: Vec2) -> Vec2 {
        Vec2::new(self.x - other.x, self.y - other.y)
    }
}

impl Neg for Vec2 {
    type Output = Vec2;
    fn neg(self) -> Vec2 {
        Vec2::new(-self.x, -self.y)
    }
}

/// `s * v`, Box2D's `operator * (float32 s, const b2Vec2& a)`.
impl Mul<Vec2> for f32 {
    type Output = Vec2;
    fn mul(self, v: Vec2) -> Vec2 {
        Vec2::new(self * v.x, self * v.y)
    }
}

impl AddAssign for Vec2 {
    fn add_assign(&mut self, other: Vec2) {
        self.x += other.x;
        self.y += other.y;
    }
}

impl SubAssign for Vec2 {
    fn sub_assign(&mut self, other: Vec2) {
        self.x -= other.x;
        self.y -= other.y;
    }
}

impl MulAssign<f32> for Vec2 {
    fn mul_assign(&mut self, s: f32) {
        self.x *= s;
        self.y *= s;
    }
}

/// Dot product `a.x*b.x + a.y*b.y` (`b2Dot`).
pub fn dot(a: Vec2, b: Vec2) -> f32 {
    a.x * b.x + a.y * b.y
}

/// 2-D cross product of two vectors, the scalar `a.x*b.y - a.y*b.x` (`b2Cross(v, v)`).
pub fn cross(a: Vec2, b: Vec2) -> f32 {
    a.x * b.y - a.y * b.x
}

/// Cross product of a vector and a scalar, `(s*a.y, -s*a.x)` (`b2Cross(v, s)`).
pub fn cross_vs(a: Vec2, s: f32) -> Vec2 {
    Vec2::new(s * a.y, -s * a.x)
}

/// Cross product of a scalar and a vector, `(-s*a.y, s*a.x)` (`b2Cross(s, v)`).
pub fn cross_sv(s: f32, a: Vec2) -> Vec2 {
    Vec2::new(-s * a.y, s * a.x)
}

/// Squared distance between two points (`b2DistanceSquared`).
pub fn distance_squared(a: Vec2, b: Vec2) -> f32 {
    let c = a - b;
    dot(c, c)
}

/// `a < b ? a : b` (`b2Min`): returns `b` when either is NaN, unlike `f32::min`.
pub fn min(a: f32, b: f32) -> f32 {
    if a < b {
        a
    } else {
        b
    }
}

/// `a > b ? a : b` (`b2Max`): returns `b` when either is NaN, unlike `f32::max`.
pub fn max(a: f32, b: f32) -> f32 {
    if a > b {
        a
    } else {
        b
    }
}

/// `max(low, min(a, high))` (`b2Clamp`).
pub fn clamp(a: f32, low: f32, high: f32) -> f32 {
    max(low, min(a, high))
}

/// `a > 0 ? a : -a` (`b2Abs`).
pub fn abs(a: f32) -> f32 {
    if a > 0.0 {
        a
    } else {
        -a
    }
}

/// A rotation stored as its sine and cosine (`b2Rot`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rot {
    /// Sine of the angle.
    pub s: f32,
    /// Cosine of the angle.
    pub c: f32,
}

impl Rot {
    /// The rotation by `angle` radians: `s = sinf(angle)`, `c = cosf(angle)` (`b2Rot::Set`).
    ///
    /// On linux-gnu Rust's `f32::sin`/`f32::cos` call glibc's `sinf`/`cosf`, the functions
    /// Box2D calls, so the bits agree with the reference build.
    pub fn from_angle(angle: f32) -> Self {
        Rot { s: angle.sin(), c: angle.cos() }
    }
}

/// Rotates `v` by `q` (`b2Mul(b2Rot, b2Vec2)`).
pub fn mul_rot(q: Rot, v: Vec2) -> Vec2 {
    Vec2::new(q.c * v.x - q.s * v.y, q.s * v.x + q.c * v.y)
}

/// Rotates `v` by the inverse of `q` (`b2MulT(b2Rot, b2Vec2)`).
pub fn mul_t_rot(q: Rot, v: Vec2) -> Vec2 {
    Vec2::new(q.c * v.x + q.s * v.y, -q.s * v.x + q.c * v.y)
}

/// A rigid transform: rotation `q` then translation `p` (`b2Transform`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transform {
    /// Translation (the body origin in world coordinates).
    pub p: Vec2,
    /// Rotation.
    pub q: Rot,
}

/// Maps a local point to world coordinates, `q·v + p` (`b2Mul(b2Transform, b2Vec2)`).
pub fn mul_transform(t: Transform, v: Vec2) -> Vec2 {
    let x = (t.q.c * v.x - t.q.s * v.y) + t.p.x;
    let y = (t.q.s * v.x + t.q.c * v.y) + t.p.y;
    Vec2::new(x, y)
}

/// Maps a world point to local coordinates, `qᵀ·(v − p)` (`b2MulT(b2Transform, b2Vec2)`).
pub fn mul_t_transform(t: Transform, v: Vec2) -> Vec2 {
    let px = v.x - t.p.x;
    let py = v.y - t.p.y;
    let x = t.q.c * px + t.q.s * py;
    let y = -t.q.s * px + t.q.c * py;
    Vec2::new(x, y)
}

/// A 2×2 matrix stored by columns `ex`, `ey` (`b2Mat22`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Mat22 {
    /// First column.
    pub ex: Vec2,
    /// Second column.
    pub ey: Vec2,
}

impl Mat22 {
    /// The inverse through the explicit 2×2 formula, or the zero matrix when the determinant is
    /// exactly 0 (`b2Mat22::GetInverse`).
    pub fn inverse(&self) -> Mat22 {
        let (a, b, c, d) = (self.ex.x, self.ey.x, self.ex.y, self.ey.y);
        let mut det = a * d - b * c;
        if det != 0.0 {
            det = 1.0 / det;
        }
        Mat22 { ex: Vec2::new(det * d, -det * c), ey: Vec2::new(-det * b, det * a) }
    }
}

/// Matrix–vector product `A·v` (`b2Mul(b2Mat22, b2Vec2)`).
pub fn mul_mat(a: Mat22, v: Vec2) -> Vec2 {
    Vec2::new(a.ex.x * v.x + a.ey.x * v.y, a.ex.y * v.x + a.ey.y * v.y)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalize_leaves_tiny_vectors_alone_and_returns_the_length() {
        let mut tiny = Vec2::new(1e-8, 0.0);
        assert_eq!(tiny.normalize(), 0.0);
        assert_eq!(tiny, Vec2::new(1e-8, 0.0));
        let mut v = Vec2::new(3.0, 4.0);
        assert_eq!(v.normalize(), 5.0);
        assert_eq!(v, Vec2::new(3.0 * (1.0 / 5.0), 4.0 * (1.0 / 5.0)));
    }

    #[test]
    fn transform_and_inverse_transform_round_trip() {
        let t = Transform { p: Vec2::new(1.5, -2.0), q: Rot::from_angle(0.7) };
        let local = Vec2::new(0.3, 1.0);
        let back = mul_t_transform(t, mul_transform(t, local));
        assert!((back.x - local.x).abs() < 1e-6 && (back.y - local.y).abs() < 1e-6);
    }

    #[test]
    fn inverse_of_singular_matrix_is_zero_and_of_regular_matrix_inverts() {
        let singular = Mat22 { ex: Vec2::new(1.0, 2.0), ey: Vec2::new(2.0, 4.0) };
        assert_eq!(singular.inverse(), Mat22::default());
        let m = Mat22 { ex: Vec2::new(2.0, 0.0), ey: Vec2::new(0.0, 4.0) };
        let x = mul_mat(m.inverse(), mul_mat(m, Vec2::new(3.0, -5.0)));
        assert_eq!(x, Vec2::new(3.0, -5.0));
    }

    #[test]
    fn comparison_helpers_follow_box2d_ternaries_not_ieee_min_max() {
        // b2Min(NaN, 1) = 1 and b2Min(1, NaN) = NaN: the second operand wins on NaN.
        assert_eq!(min(f32::NAN, 1.0), 1.0);
        assert!(min(1.0, f32::NAN).is_nan());
        assert_eq!(max(f32::NAN, 1.0), 1.0);
        assert_eq!(clamp(5.0, -1.0, 1.0), 1.0);
        assert_eq!(clamp(-5.0, -1.0, 1.0), -1.0);
        assert_eq!(abs(-2.5), 2.5);
    }
}
