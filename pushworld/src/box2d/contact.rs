//! A potential contact between two fixtures (`b2Contact`): the mixed material, the manifold and
//! its per-step update with warm-start matching.
//!
//! Box2D registers a collide function per shape-type pair and simply creates no contact for an
//! unregistered pair (edge–edge, chain–chain, …). This port registers only polygon–circle,
//! with the polygon as fixture A as in Box2D's registry, so other pairs never collide.

use super::body::Body;
use super::collision::{collide_polygon_and_circle, Manifold};
use super::shapes::Shape;

/// One fixture of one body.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct FixtureRef {
    pub body: usize,
    pub fixture: usize,
}

/// A contact between fixture A (a polygon) and fixture B (a circle).
#[derive(Clone, Debug)]
pub(crate) struct Contact {
    pub fixture_a: FixtureRef,
    pub fixture_b: FixtureRef,
    pub manifold: Manifold,
    /// √(μA·μB) (`b2MixFriction`).
    pub friction: f32,
    /// max(eA, eB) (`b2MixRestitution`).
    pub restitution: f32,
    /// Conveyor-belt speed; 0 unless a listener sets it, which this port has no way to do.
    pub tangent_speed: f32,
    /// `e_touchingFlag`: the manifold has points.
    pub touching: bool,
    /// `e_islandFlag`: already placed in an island this step.
    pub in_island: bool,
}

/// Orders a fixture pair as Box2D's contact registry does, or `None` when the pair has no
/// registered collide function in this port.
pub(crate) fn registered_pair(
    bodies: &[Body],
    first: FixtureRef,
    second: FixtureRef,
) -> Option<(FixtureRef, FixtureRef)> {
    let shape = |f: FixtureRef| &bodies[f.body].fixtures[f.fixture].def.shape;
    match (shape(first), shape(second)) {
        (Shape::Polygon(_), Shape::Circle(_)) => Some((first, second)),
        (Shape::Circle(_), Shape::Polygon(_)) => Some((second, first)),
        _ => None,
    }
}

impl Contact {
    /// `b2Contact::b2Contact`: mixes the materials; the manifold starts empty.
    pub fn new(bodies: &[Body], fixture_a: FixtureRef, fixture_b: FixtureRef) -> Self {
        let def_a = &bodies[fixture_a.body].fixtures[fixture_a.fixture].def;
        let def_b = &bodies[fixture_b.body].fixtures[fixture_b.fixture].def;
        Contact {
            fixture_a,
            fixture_b,
            manifold: Manifold::default(),
            friction: (def_a.friction * def_b.friction).sqrt(),
            restitution: if def_a.restitution > def_b.restitution {
                def_a.restitution
            } else {
                def_b.restitution
            },
            tangent_speed: 0.0,
            touching: false,
            in_island: false,
        }
    }

    /// Radii of shape A and shape B (`m_radius`).
    pub fn radii(&self, bodies: &[Body]) -> (f32, f32) {
        let radius = |f: FixtureRef| bodies[f.body].fixtures[f.fixture].def.shape.radius();
        (radius(self.fixture_a), radius(self.fixture_b))
    }

    /// `b2Contact::Update`: re-evaluates the manifold at the bodies' current transforms and
    /// carries each point's impulses over when the new point has the same id as an old one.
    /// Returns whether the touching state changed (Box2D then wakes both bodies).
    pub fn update(&mut self, bodies: &[Body]) -> bool {
        let was_touching = self.touching;
        let old_manifold = self.manifold;
        let body_a = &bodies[self.fixture_a.body];
        let body_b = &bodies[self.fixture_b.body];
        let shape_a = &body_a.fixtures[self.fixture_a.fixture].def.shape;
        let shape_b = &body_b.fixtures[self.fixture_b.fixture].def.shape;

        match (shape_a, shape_b) {
            (Shape::Polygon(polygon), Shape::Circle(circle)) => {
                collide_polygon_and_circle(&mut self.manifold, polygon, body_a.xf, circle, body_b.xf)
            }
            // `registered_pair` only ever creates polygon–circle contacts.
            _ => self.manifold.point_count = 0,
        }

        for i in 0..self.manifold.point_count {
            let new_point = &mut self.manifold.points[i];
            new_point.normal_impulse = 0.0;
            new_point.tangent_impulse = 0.0;
            if let Some(old_point) =
                old_manifold.points[..old_manifold.point_count].iter().find(|old| old.id == new_point.id)
            {
                new_point.normal_impulse = old_point.normal_impulse;
                new_point.tangent_impulse = old_point.tangent_impulse;
            }
        }
        self.touching = self.manifold.point_count > 0;
        self.touching != was_touching
    }
}
