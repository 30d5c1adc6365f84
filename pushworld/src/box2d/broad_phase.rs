//! The broad phase (`b2BroadPhase` over `b2DynamicTree`), reduced to what decides contact
//! lifetimes: one fat bounding box per fixture, the move buffer, and pair finding for moved
//! proxies.
//!
//! Box2D keeps each fixture's box fattened by [`AABB_EXTENSION`] plus twice the last step's
//! displacement and re-fattens it only when the swept shape leaves it. A contact exists while
//! the fat boxes overlap; creating one wakes both bodies, and destroying a touching one does
//! too, which is why the port keeps these rules. The dynamic tree itself is replaced by a scan
//! of all proxies (the push world has three), and proxy ids are given in creation order
//! rather than as tree-node indices: that only changes the order in which several contacts
//! created in the same step are listed.

use super::collision::Aabb;
use super::contact::FixtureRef;
use super::math::Vec2;
use super::settings::{AABB_EXTENSION, AABB_MULTIPLIER};

/// Fat boxes of all fixtures and the proxies moved since the last pair update.
#[derive(Debug, Default)]
pub(crate) struct BroadPhase {
    fat_aabbs: Vec<Aabb>,
    owners: Vec<FixtureRef>,
    move_buffer: Vec<usize>,
    pair_buffer: Vec<(usize, usize)>,
}

impl BroadPhase {
    /// `b2BroadPhase::CreateProxy`: stores `aabb` fattened by the extension and marks it moved.
    pub fn create_proxy(&mut self, aabb: Aabb, owner: FixtureRef) -> usize {
        let r = Vec2::new(AABB_EXTENSION, AABB_EXTENSION);
        self.fat_aabbs.push(Aabb { lower: aabb.lower - r, upper: aabb.upper + r });
        self.owners.push(owner);
        let proxy = self.fat_aabbs.len() - 1;
        self.move_buffer.push(proxy);
        proxy
    }

    /// `b2BroadPhase::MoveProxy` / `b2DynamicTree::MoveProxy`: if `aabb` left the fat box,
    /// re-fatten it, stretched by twice `displacement` along its direction, and mark it moved.
    pub fn move_proxy(&mut self, proxy: usize, aabb: Aabb, displacement: Vec2) {
        if self.fat_aabbs[proxy].contains(&aabb) {
            return;
        }
        let r = Vec2::new(AABB_EXTENSION, AABB_EXTENSION);
        let mut fat = Aabb { lower: aabb.lower - r, upper: aabb.upper + r };
        let d = AABB_MULTIPLIER * displacement;
        if d.x < 0.0 {
            fat.lower.x += d.x;
        } else {
            fat.upper.x += d.x;
        }
        if d.y < 0.0 {
            fat.lower.y += d.y;
        } else {
            fat.upper.y += d.y;
        }
        self.fat_aabbs[proxy] = fat;
        self.move_buffer.push(proxy);
    }

    /// Whether two proxies' fat boxes overlap (`b2BroadPhase::TestOverlap`).
    pub fn test_overlap(&self, proxy_a: usize, proxy_b: usize) -> bool {
        self.fat_aabbs[proxy_a].overlaps(&self.fat_aabbs[proxy_b])
    }

    /// `b2BroadPhase::UpdatePairs`: every pair of a moved proxy with an overlapping proxy,
    /// sorted by proxy ids and without duplicates; the move buffer is emptied.
    pub fn update_pairs(&mut self) -> Vec<(FixtureRef, FixtureRef)> {
        self.pair_buffer.clear();
        for &query in &self.move_buffer {
            for other in 0..self.fat_aabbs.len() {
                if other != query && self.fat_aabbs[query].overlaps(&self.fat_aabbs[other]) {
                    self.pair_buffer.push((other.min(query), other.max(query)));
                }
            }
        }
        self.move_buffer.clear();
        self.pair_buffer.sort_unstable();
        self.pair_buffer.dedup();
        self.pair_buffer.iter().map(|&(a, b)| (self.owners[a], self.owners[b])).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_box_at(x: f32) -> Aabb {
        Aabb { lower: Vec2::new(x - 0.5, -0.5), upper: Vec2::new(x + 0.5, 0.5) }
    }

    #[test]
    fn pairs_form_within_the_fat_margin_and_once_each() {
        let mut broad_phase = BroadPhase::default();
        let first = FixtureRef { body: 0, fixture: 0 };
        let second = FixtureRef { body: 1, fixture: 0 };
        let far = FixtureRef { body: 2, fixture: 0 };
        broad_phase.create_proxy(unit_box_at(0.0), first);
        // 0.15 apart: the two 0.1 margins overlap.
        broad_phase.create_proxy(unit_box_at(1.15), second);
        broad_phase.create_proxy(unit_box_at(5.0), far);
        assert_eq!(broad_phase.update_pairs(), vec![(first, second)]);
        // Nothing moved: no pairs.
        assert!(broad_phase.update_pairs().is_empty());
    }

    #[test]
    fn moving_inside_the_fat_box_does_not_refatten() {
        let mut broad_phase = BroadPhase::default();
        let proxy = broad_phase.create_proxy(unit_box_at(0.0), FixtureRef { body: 0, fixture: 0 });
        broad_phase.update_pairs();
        broad_phase.move_proxy(proxy, unit_box_at(0.05), Vec2::new(0.05, 0.0));
        assert!(broad_phase.move_buffer.is_empty());
        // Leaving it re-fattens with the predicted displacement ahead (x) only.
        broad_phase.move_proxy(proxy, unit_box_at(0.2), Vec2::new(0.2, 0.0));
        assert_eq!(broad_phase.move_buffer, vec![proxy]);
        let fat = broad_phase.fat_aabbs[proxy];
        assert!((fat.lower.x - (-0.3 - 0.1)).abs() < 1e-6);
        assert!((fat.upper.x - (0.7 + 0.1 + 0.4)).abs() < 1e-6);
    }
}
