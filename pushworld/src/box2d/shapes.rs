//! Collision shapes and their mass properties: [`CircleShape`] (`b2CircleShape`) and
//! [`PolygonShape`] (`b2PolygonShape`, built with `SetAsBox`), joined in [`Shape`].
//!
//! [`MassData`] is what `ComputeMass` returns; [`super::World::create_fixture`] folds it into
//! the body as `b2Body::ResetMassData` does.

use super::collision::Aabb;
use super::math::{cross, dot, max, min, mul_rot, mul_transform, Transform, Vec2};
use super::settings::{PI, POLYGON_RADIUS};

/// Mass, centre of mass (local) and rotational inertia about the local origin (`b2MassData`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MassData {
    /// Mass in kg.
    pub mass: f32,
    /// Centre of mass in the shape's local frame.
    pub center: Vec2,
    /// Rotational inertia about the local origin (not about the centre).
    pub inertia: f32,
}

/// A solid circle (`b2CircleShape`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CircleShape {
    /// Radius (`m_radius`).
    pub radius: f32,
    /// Centre in the body frame (`m_p`).
    pub position: Vec2,
}

impl CircleShape {
    /// A circle of `radius` centred on the body origin.
    pub fn new(radius: f32) -> Self {
        CircleShape { radius, position: Vec2::ZERO }
    }

    /// The bounding box at `xf` (`b2CircleShape::ComputeAABB`).
    pub fn compute_aabb(&self, xf: Transform) -> Aabb {
        let p = xf.p + mul_rot(xf.q, self.position);
        Aabb {
            lower: Vec2::new(p.x - self.radius, p.y - self.radius),
            upper: Vec2::new(p.x + self.radius, p.y + self.radius),
        }
    }

    /// `b2CircleShape::ComputeMass`: m = ρπr², I = m(r²/2 + |p|²).
    pub fn compute_mass(&self, density: f32) -> MassData {
        let r = self.radius;
        let mass = density * PI * r * r;
        MassData {
            mass,
            center: self.position,
            inertia: mass * (0.5 * r * r + dot(self.position, self.position)),
        }
    }
}

/// A convex polygon with a skin of [`POLYGON_RADIUS`] (`b2PolygonShape`).
///
/// Only `SetAsBox(hx, hy)` is ported ([`PolygonShape::new_box`]); Box2D's general `Set`
/// (convex hull and vertex welding) is not, so every polygon here is a centred box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PolygonShape {
    /// Vertices in counter-clockwise order (`m_vertices`).
    pub vertices: [Vec2; 4],
    /// Outward unit normal of the edge from vertex i to vertex i+1 (`m_normals`).
    pub normals: [Vec2; 4],
    /// Centroid (`m_centroid`).
    pub centroid: Vec2,
    /// Skin radius (`m_radius`).
    pub radius: f32,
}

impl PolygonShape {
    /// `b2PolygonShape::SetAsBox(hx, hy)`: a box with half-widths `hx`, `hy` centred on the
    /// body origin, vertices from (−hx, −hy) counter-clockwise.
    pub fn new_box(hx: f32, hy: f32) -> Self {
        PolygonShape {
            vertices: [Vec2::new(-hx, -hy), Vec2::new(hx, -hy), Vec2::new(hx, hy), Vec2::new(-hx, hy)],
            normals: [Vec2::new(0.0, -1.0), Vec2::new(1.0, 0.0), Vec2::new(0.0, 1.0), Vec2::new(-1.0, 0.0)],
            centroid: Vec2::ZERO,
            radius: POLYGON_RADIUS,
        }
    }

    /// The bounding box of the vertices at `xf`, grown by the skin (`b2PolygonShape::ComputeAABB`).
    pub fn compute_aabb(&self, xf: Transform) -> Aabb {
        let mut lower = mul_transform(xf, self.vertices[0]);
        let mut upper = lower;
        for vertex in &self.vertices[1..] {
            let v = mul_transform(xf, *vertex);
            lower = Vec2::new(min(lower.x, v.x), min(lower.y, v.y));
            upper = Vec2::new(max(upper.x, v.x), max(upper.y, v.y));
        }
        let r = Vec2::new(self.radius, self.radius);
        Aabb { lower: lower - r, upper: upper + r }
    }

    /// `b2PolygonShape::ComputeMass`: a triangle fan around the vertex mean `s`, giving the
    /// area, the area-weighted centroid and ∫(x² + y²) dA, then shifted to the body origin.
    ///
    /// The skin radius is ignored, as in Box2D. The rounding of this fan is why a 0.6 × 2 box
    /// of density 0.1 weighs 0.12000000476837158 rather than the `f32` nearest to 0.12.
    pub fn compute_mass(&self, density: f32) -> MassData {
        let count = self.vertices.len();
        let mut center = Vec2::ZERO;
        let mut area = 0.0_f32;
        let mut inertia = 0.0_f32;

        // Reference point for the fan: the mean of the vertices.
        let mut s = Vec2::ZERO;
        for vertex in &self.vertices {
            s += *vertex;
        }
        s *= 1.0 / count as f32;

        let k_inv3 = 1.0_f32 / 3.0;
        for i in 0..count {
            let e1 = self.vertices[i] - s;
            let e2 = if i + 1 < count { self.vertices[i + 1] - s } else { self.vertices[0] - s };
            let d = cross(e1, e2);
            let triangle_area = 0.5 * d;
            area += triangle_area;
            center += (triangle_area * k_inv3) * (e1 + e2);
            let (ex1, ey1, ex2, ey2) = (e1.x, e1.y, e2.x, e2.y);
            let intx2 = ex1 * ex1 + ex2 * ex1 + ex2 * ex2;
            let inty2 = ey1 * ey1 + ey2 * ey1 + ey2 * ey2;
            inertia += (0.25 * k_inv3 * d) * (intx2 + inty2);
        }

        let mass = density * area;
        center *= 1.0 / area;
        let mass_center = center + s;
        // Inertia about s, shifted to the centre of mass and then to the body origin.
        let mut inertia_origin = density * inertia;
        inertia_origin += mass * (dot(mass_center, mass_center) - dot(center, center));
        MassData { mass, center: mass_center, inertia: inertia_origin }
    }
}

/// The shapes a fixture can carry (`b2Shape` with its type tag).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// A circle.
    Circle(CircleShape),
    /// A box polygon.
    Polygon(PolygonShape),
}

impl Shape {
    /// The collision radius (`m_radius`): the circle radius, or the polygon skin.
    pub fn radius(&self) -> f32 {
        match self {
            Shape::Circle(circle) => circle.radius,
            Shape::Polygon(polygon) => polygon.radius,
        }
    }

    /// The bounding box at `xf` (`b2Shape::ComputeAABB`).
    pub fn compute_aabb(&self, xf: Transform) -> Aabb {
        match self {
            Shape::Circle(circle) => circle.compute_aabb(xf),
            Shape::Polygon(polygon) => polygon.compute_aabb(xf),
        }
    }

    /// Mass data at `density` (`b2Shape::ComputeMass`).
    pub fn compute_mass(&self, density: f32) -> MassData {
        match self {
            Shape::Circle(circle) => circle.compute_mass(density),
            Shape::Polygon(polygon) => polygon.compute_mass(density),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_box_mass_data_matches_box2d_bits() {
        // docs/design.md §5.6, values read from pybox2d: m_h = 0.12000000476837158,
        // I_h = 0.04360000044107437, centred.
        let mass = PolygonShape::new_box(0.3, 1.0).compute_mass(0.1);
        assert_eq!(mass.mass as f64, 0.12000000476837158);
        assert_eq!(mass.inertia as f64, 0.04360000044107437);
        assert_eq!(mass.center, Vec2::ZERO);
        // Not the f32 nearest to 0.12: the fan's rounding matters.
        assert_ne!(mass.mass, 0.12_f32);
    }

    #[test]
    fn box_mass_data_is_close_to_the_closed_form() {
        // m = ρ·4·hx·hy, I = m(hx² + hy²)/3 for a centred box.
        let (hx, hy, density) = (0.7_f32, 0.2_f32, 2.5_f32);
        let mass = PolygonShape::new_box(hx, hy).compute_mass(density);
        let m = density * 4.0 * hx * hy;
        assert!((mass.mass - m).abs() < 1e-6);
        assert!((mass.inertia - m * (hx * hx + hy * hy) / 3.0).abs() < 1e-6);
    }

    #[test]
    fn object_circle_mass_data_matches_box2d_bits() {
        // docs/design.md §5.6: m_o = 0.15707963705062866, I_o = 0.07853981852531433.
        let mass = CircleShape::new(1.0).compute_mass(0.05);
        assert_eq!(mass.mass as f64, 0.15707963705062866);
        assert_eq!(mass.inertia as f64, 0.07853981852531433);
        // Closed form m = ρπr², I = m r²/2.
        let offset = CircleShape { radius: 2.0, position: Vec2::new(1.0, 0.0) }.compute_mass(1.0);
        assert!((offset.mass - 4.0 * std::f32::consts::PI).abs() < 1e-5);
        assert!((offset.inertia - offset.mass * (2.0 + 1.0)).abs() < 1e-4);
    }
}
