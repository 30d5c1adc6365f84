//! The unscrambled Sobol sequence with Joe–Kuo direction numbers (`new-joe-kuo-6`, from the
//! `sobol` crate), in Gray-code order, with the all-zero first point skipped — as the
//! authors' BayesOpt and scipy's unscrambled `Sobol` do. Dimensions 1–2 match the authors'
//! points exactly; dimensions ≥ 3 use Joe–Kuo rather than their Bratley–Fox numbers, which
//! docs/design.md §4.11 allows.

use crate::space::UnitPoint;
use std::sync::OnceLock;

/// The largest dimension the embedded direction numbers cover.
pub const MAX_DIM: usize = 1000;

// Every dimension a valid spec may have has direction numbers: checked at compile time.
const _: () = assert!(MAX_DIM >= robopt_rules::MAX_PARAMETERS);

fn params() -> &'static sobol::params::JoeKuoD6 {
    static PARAMS: OnceLock<sobol::params::JoeKuoD6> = OnceLock::new();
    PARAMS.get_or_init(sobol::params::JoeKuoD6::standard)
}

/// Bits of each coordinate (f64's significand), as the `sobol` crate's f64 sequence uses.
const RESOLUTION: usize = 53;

/// Points `start .. start + count` (0-based, after skipping the zero point) of the
/// `dim`-dimensional sequence. Point 0 is (0.5, …, 0.5).
///
/// Each point is computed directly from its index (Gray-code order: point k is the XOR of the
/// direction numbers at the set bits of k ⊕ (k ≫ 1)), so the cost is O(count·dim), whatever
/// `start` — a study's 10 000th Sobol trial costs what its first did. Iterating the crate's
/// sequence up to `start` would make a study's Suggests quadratic in its length.
///
/// Panics if `dim` is 0 or exceeds [`MAX_DIM`]; search spaces are validated long before.
pub fn points(dim: usize, start: u64, count: usize) -> Vec<UnitPoint> {
    assert!((1..=MAX_DIM).contains(&dim), "Sobol dimension {dim} outside 1..={MAX_DIM}");
    let directions = sobol::Sobol::<f64>::init_direction_vals(dim, RESOLUTION, params());
    // The crate's sequence ends before index 2^53 − 1; so does this one.
    let end = (1u64 << RESOLUTION) - 1;
    let first = start.saturating_add(1);
    (first..first.saturating_add(count as u64).min(end))
        .map(|index| {
            let gray = index ^ (index >> 1);
            let coordinates = directions
                .iter()
                .map(|numbers| {
                    let bits = (0..RESOLUTION)
                        .filter(|bit| gray >> bit & 1 == 1)
                        .fold(0u64, |value, bit| value ^ numbers[bit]);
                    bits as f64 / 18_446_744_073_709_551_616_f64
                })
                .collect();
            UnitPoint(coordinates)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_points_match_the_authors_sequence_in_the_first_two_dimensions() {
        // docs/design.md §4.11: BayesOpt's i8_sobol_generate with row 0 dropped.
        let expected = [
            [0.5, 0.5],
            [0.75, 0.25],
            [0.25, 0.75],
            [0.375, 0.375],
            [0.875, 0.875],
            [0.625, 0.125],
            [0.125, 0.625],
            [0.1875, 0.3125],
            [0.6875, 0.8125],
            [0.9375, 0.0625],
        ];
        let got = points(4, 0, expected.len());
        for (point, want) in got.iter().zip(expected) {
            assert_eq!(&point.0[..2], &want[..]);
        }
    }

    #[test]
    fn direct_indexing_matches_the_crates_iterated_sequence_bit_for_bit() {
        for dim in [1, 4, 60] {
            let iterated: Vec<Vec<f64>> =
                sobol::Sobol::<f64>::new(dim, params()).skip(1).take(1100).collect();
            let direct = points(dim, 0, 1100);
            for (k, (got, want)) in direct.iter().zip(&iterated).enumerate() {
                assert_eq!(got.0, *want, "dim {dim}, point {k}");
            }
            let window = points(dim, 1023, 5);
            assert_eq!(
                window.iter().map(|p| &p.0).collect::<Vec<_>>(),
                iterated[1023..1028].iter().collect::<Vec<_>>()
            );
        }
    }

    #[test]
    fn an_offset_window_equals_the_tail_of_a_longer_run() {
        let all = points(3, 0, 20);
        let tail = points(3, 12, 8);
        assert_eq!(&all[12..], &tail[..]);
    }

    #[test]
    fn sixty_dimensional_points_are_distinct_and_inside_the_cube() {
        let pts = points(60, 0, 64);
        for p in &pts {
            assert!(p.0.iter().all(|&v| (0.0..1.0).contains(&v)));
        }
        for i in 0..pts.len() {
            for j in 0..i {
                assert_ne!(pts[i], pts[j]);
            }
        }
    }
}
