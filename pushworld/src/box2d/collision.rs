//! Collision geometry: axis-aligned boxes ([`Aabb`], `b2AABB`) for the broad phase, the
//! contact [`Manifold`] (`b2Manifold`), Box2D's `b2CollidePolygonAndCircle`
//! ([`collide_polygon_and_circle`]) and the world-space view of a manifold ([`WorldManifold`],
//! `b2WorldManifold::Initialize`).
//!
//! Every manifold the ported collider produces is Box2D's `e_faceA` type: the normal and the
//! plane point are stored in polygon A's frame and the single contact point in circle B's
//! frame. Only that type is represented.

use super::math::{
    distance_squared, dot, max, min, mul_rot, mul_t_transform, mul_transform, Transform, Vec2,
};
use super::settings::{EPSILON, MAX_FLOAT, MAX_MANIFOLD_POINTS};
use super::shapes::{CircleShape, PolygonShape};

/// An axis-aligned bounding box (`b2AABB`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Aabb {
    /// Lower-left corner.
    pub lower: Vec2,
    /// Upper-right corner.
    pub upper: Vec2,
}

impl Aabb {
    /// The smallest box holding both boxes (`b2AABB::Combine`).
    pub fn combine(a: Aabb, b: Aabb) -> Aabb {
        Aabb {
            lower: Vec2::new(min(a.lower.x, b.lower.x), min(a.lower.y, b.lower.y)),
            upper: Vec2::new(max(a.upper.x, b.upper.x), max(a.upper.y, b.upper.y)),
        }
    }

    /// Whether `other` lies inside this box, boundary included (`b2AABB::Contains`).
    pub fn contains(&self, other: &Aabb) -> bool {
        self.lower.x <= other.lower.x
            && self.lower.y <= other.lower.y
            && other.upper.x <= self.upper.x
            && other.upper.y <= self.upper.y
    }

    /// Whether the two boxes overlap, touching included (`b2TestOverlap(b2AABB, b2AABB)`).
    pub fn overlaps(&self, other: &Aabb) -> bool {
        let d1 = other.lower - self.upper;
        let d2 = self.lower - other.upper;
        !(d1.x > 0.0 || d1.y > 0.0 || d2.x > 0.0 || d2.y > 0.0)
    }
}

/// One contact point with the impulses that warm-start the next step (`b2ManifoldPoint`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ManifoldPoint {
    /// The point in body B's frame (for `e_faceA`, the circle centre).
    pub local_point: Vec2,
    /// Accumulated normal impulse from the last solve.
    pub normal_impulse: f32,
    /// Accumulated friction impulse from the last solve.
    pub tangent_impulse: f32,
    /// Feature key used to match points across steps (`b2ContactID::key`).
    pub id: u32,
}

/// The contact manifold of one shape pair, `e_faceA` type (`b2Manifold`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Manifold {
    /// Contact points; only the first `point_count` are valid.
    pub points: [ManifoldPoint; MAX_MANIFOLD_POINTS],
    /// Face normal in A's frame.
    pub local_normal: Vec2,
    /// A point on the reference face, in A's frame.
    pub local_point: Vec2,
    /// Number of valid points: 0 means the shapes do not touch.
    pub point_count: usize,
}

/// `b2CollidePolygonAndCircle`: the manifold between polygon A (at `xf_a`) and circle B (at
/// `xf_b`), with the total radius `r_A + r_B` (the polygon's skin plus the circle).
///
/// It finds the face of least penetration; if the centre is inside the polygon that face is
/// the normal, otherwise it picks the face region or one of its two vertex regions. The
/// single point always has id 0, so warm starting survives any change of region.
pub fn collide_polygon_and_circle(
    manifold: &mut Manifold,
    polygon_a: &PolygonShape,
    xf_a: Transform,
    circle_b: &CircleShape,
    xf_b: Transform,
) {
    manifold.point_count = 0;

    // Circle position in the frame of the polygon.
    let c = mul_transform(xf_b, circle_b.position);
    let c_local = mul_t_transform(xf_a, c);

    // Find the min separating edge.
    let mut normal_index = 0;
    let mut separation = -MAX_FLOAT;
    let radius = polygon_a.radius + circle_b.radius;
    let vertex_count = polygon_a.vertices.len();
    let vertices = &polygon_a.vertices;
    let normals = &polygon_a.normals;

    for i in 0..vertex_count {
        let s = dot(normals[i], c_local - vertices[i]);
        if s > radius {
            // Early out.
            return;
        }
        if s > separation {
            separation = s;
            normal_index = i;
        }
    }

    // Vertices that subtend the incident face.
    let vert_index1 = normal_index;
    let vert_index2 = if vert_index1 + 1 < vertex_count { vert_index1 + 1 } else { 0 };
    let v1 = vertices[vert_index1];
    let v2 = vertices[vert_index2];

    let mut set_point = |local_normal: Vec2, local_point: Vec2| {
        manifold.point_count = 1;
        manifold.local_normal = local_normal;
        manifold.local_point = local_point;
        manifold.points[0].local_point = circle_b.position;
        manifold.points[0].id = 0;
    };

    // If the centre is inside the polygon ...
    if separation < EPSILON {
        set_point(normals[normal_index], 0.5 * (v1 + v2));
        return;
    }

    // Compute barycentric coordinates.
    let u1 = dot(c_local - v1, v2 - v1);
    let u2 = dot(c_local - v2, v1 - v2);
    if u1 <= 0.0 {
        if distance_squared(c_local, v1) > radius * radius {
            return;
        }
        let mut local_normal = c_local - v1;
        local_normal.normalize();
        set_point(local_normal, v1);
    } else if u2 <= 0.0 {
        if distance_squared(c_local, v2) > radius * radius {
            return;
        }
        let mut local_normal = c_local - v2;
        local_normal.normalize();
        set_point(local_normal, v2);
    } else {
        let face_center = 0.5 * (v1 + v2);
        let face_separation = dot(c_local - face_center, normals[vert_index1]);
        if face_separation > radius {
            return;
        }
        set_point(normals[vert_index1], face_center);
    }
}

/// A manifold in world coordinates (`b2WorldManifold`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WorldManifold {
    /// World normal pointing from A to B.
    pub normal: Vec2,
    /// World contact points, midway between the two surfaces.
    pub points: [Vec2; MAX_MANIFOLD_POINTS],
}

impl WorldManifold {
    /// `b2WorldManifold::Initialize` for an `e_faceA` manifold with the bodies at `xf_a`,
    /// `xf_b` and shape radii `radius_a`, `radius_b`.
    pub fn new(manifold: &Manifold, xf_a: Transform, radius_a: f32, xf_b: Transform, radius_b: f32) -> Self {
        let mut world = WorldManifold::default();
        if manifold.point_count == 0 {
            return world;
        }
        world.normal = mul_rot(xf_a.q, manifold.local_normal);
        let plane_point = mul_transform(xf_a, manifold.local_point);
        for i in 0..manifold.point_count {
            let clip_point = mul_transform(xf_b, manifold.points[i].local_point);
            let c_a = clip_point + (radius_a - dot(clip_point - plane_point, world.normal)) * world.normal;
            let c_b = clip_point - radius_b * world.normal;
            world.points[i] = 0.5 * (c_a + c_b);
        }
        world
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::box2d::math::Rot;

    fn at(x: f32, y: f32, angle: f32) -> Transform {
        Transform { p: Vec2::new(x, y), q: Rot::from_angle(angle) }
    }

    fn hand_and_object(hand: Transform, object: Transform) -> Manifold {
        let mut manifold = Manifold::default();
        collide_polygon_and_circle(
            &mut manifold,
            &PolygonShape::new_box(0.3, 1.0),
            hand,
            &CircleShape::new(1.0),
            object,
        );
        manifold
    }

    #[test]
    fn circle_facing_the_right_face_touches_within_the_skin() {
        // Right face at x = 0.3, skin 0.01, circle radius 1: touching while the centre is
        // within 1.31 of the box centre, on the face region.
        let touching = hand_and_object(at(0.0, 0.0, 0.0), at(1.305, 0.2, 0.0));
        assert_eq!(touching.point_count, 1);
        assert_eq!(touching.local_normal, Vec2::new(1.0, 0.0));
        assert_eq!(touching.local_point, Vec2::new(0.3, 0.0));
        assert_eq!(touching.points[0].local_point, Vec2::ZERO);
        assert_eq!(touching.points[0].id, 0);
        let apart = hand_and_object(at(0.0, 0.0, 0.0), at(1.315, 0.2, 0.0));
        assert_eq!(apart.point_count, 0);
    }

    #[test]
    fn circle_beyond_a_corner_uses_the_vertex_normal() {
        // Centre 1.0 (< 1 + 0.01) from the corner (0.3, 1) along the diagonal: the normal is
        // (1, 1)/√2 and the plane point is the corner.
        let d = 1.0_f32 / 2.0_f32.sqrt();
        let manifold = hand_and_object(at(0.0, 0.0, 0.0), at(0.3 + d, 1.0 + d, 0.0));
        assert_eq!(manifold.point_count, 1);
        assert_eq!(manifold.local_point, Vec2::new(0.3, 1.0));
        assert!((manifold.local_normal.x - 0.5_f32.sqrt()).abs() < 1e-6);
        assert!((manifold.local_normal.y - 0.5_f32.sqrt()).abs() < 1e-6);
        // 0.8·√2 ≈ 1.13 > 1.01 from the corner, though each face distance (0.8) is < 1.01.
        let far = hand_and_object(at(0.0, 0.0, 0.0), at(0.3 + 0.8, 1.0 + 0.8, 0.0));
        assert_eq!(far.point_count, 0);
    }

    #[test]
    fn circle_centre_inside_the_box_uses_the_least_penetrated_face() {
        let manifold = hand_and_object(at(0.0, 0.0, 0.0), at(0.0, 0.9, 0.0));
        assert_eq!(manifold.point_count, 1);
        assert_eq!(manifold.local_normal, Vec2::new(0.0, 1.0));
        assert_eq!(manifold.local_point, Vec2::new(0.0, 1.0));
    }

    #[test]
    fn rotated_hand_manifold_lives_in_the_hand_frame_and_world_manifold_maps_it_back() {
        // Hand at (2, 0) turned by 90°: its local +x face points along world +y.
        let hand = at(2.0, 0.0, std::f32::consts::FRAC_PI_2);
        let object = at(2.0, 1.3, 0.0);
        let manifold = hand_and_object(hand, object);
        assert_eq!(manifold.point_count, 1);
        assert_eq!(manifold.local_normal, Vec2::new(1.0, 0.0));
        let world = WorldManifold::new(&manifold, hand, 0.01, object, 1.0);
        assert!((world.normal.x).abs() < 1e-6 && (world.normal.y - 1.0).abs() < 1e-6);
        // Surfaces at y = 0.31 (hand skin) and y = 0.3 (circle bottom): the midpoint is 0.305.
        assert!((world.points[0].x - 2.0).abs() < 1e-6);
        assert!((world.points[0].y - 0.305).abs() < 1e-6);
    }
}
