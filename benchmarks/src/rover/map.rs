//! State cost c(p) of the rover domains (docs/design.md §5.9, §5.10): obstacles and
//! out-of-bounds cost 20 (once, as a union), every point costs 0.05, and the hill map's slopes
//! add 1. Boxes are half-open, `l ≤ p < h`, with bounds computed in f64 exactly as the
//! original code computes them, because the cost is discontinuous at their edges.

use super::spline::Point;

/// Cost of a point inside an obstacle or outside `[0, 1)²`.
const OBSTACLE_COST: f64 = 20.0;
/// Cost every point pays.
const CONSTANT_COST: f64 = 0.05;
/// Extra cost of a point on a slope of the hill map.
const HILL_COST: f64 = 1.0;

/// An axis-aligned half-open box `[low, high)` in both coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HalfOpenBox {
    /// Lower corner (included).
    pub low: Point,
    /// Upper corner (excluded).
    pub high: Point,
}

impl HalfOpenBox {
    /// The square `[c − half, c + half)²` computed as `l = c − half`, `h = c + half`.
    pub fn square(center: Point, half_size: f64) -> HalfOpenBox {
        HalfOpenBox {
            low: [center[0] - half_size, center[1] - half_size],
            high: [center[0] + half_size, center[1] + half_size],
        }
    }

    /// `low ≤ p < high` in both coordinates.
    pub fn contains(&self, p: Point) -> bool {
        self.low[0] <= p[0] && p[0] < self.high[0] && self.low[1] <= p[1] && p[1] < self.high[1]
    }
}

/// What a pixel of the hill map holds, by its grey level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Terrain {
    /// White: free.
    Free,
    /// Grey: a slope, cost +1.
    Hill,
    /// Black: an obstacle, cost 20.
    Obstacle,
}

/// The 50×50 pixel map of BBS's `hill_map.png`: pixel (i_x, i_y) covers
/// `[centre − ps/2, centre + ps/2)` per axis with centre = i·ps + ps/2 and ps = 1/49, so the
/// map spans `[0, 50/49)²` (row 0 and column 49 lie out of bounds; their slope cost still
/// adds).
#[derive(Debug, Clone)]
pub struct PixelMap {
    /// `terrain[i_y][i_x]`.
    terrain: Vec<[Terrain; PIXELS]>,
    /// Lower edge of pixel i along either axis.
    low: [f64; PIXELS],
    /// Upper edge (excluded) of pixel i along either axis.
    high: [f64; PIXELS],
}

/// Pixels per side of the hill map.
const PIXELS: usize = 50;

/// Why an embedded map text could not be read (a build-time data bug; tests catch it).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MapParseError(pub String);

impl PixelMap {
    /// Reads the decoded grid text (`hill_map_grid.txt`: 50 lines of 50 characters, row 0 at
    /// the top, `.` free, `+` slope, `#` obstacle).
    pub fn parse(grid: &str) -> Result<PixelMap, MapParseError> {
        let rows: Vec<&str> = grid.lines().filter(|line| !line.is_empty()).collect();
        if rows.len() != PIXELS {
            return Err(MapParseError(format!("{} rows, expected {PIXELS}", rows.len())));
        }
        let mut terrain = vec![[Terrain::Free; PIXELS]; PIXELS];
        for (row_index, row) in rows.iter().enumerate() {
            let cells: Vec<char> = row.chars().collect();
            if cells.len() != PIXELS {
                return Err(MapParseError(format!("row {row_index} has {} cells", cells.len())));
            }
            // Text row r, column c is pixel (i_x, i_y) = (c, 49 − r).
            let i_y = PIXELS - 1 - row_index;
            for (i_x, cell) in cells.into_iter().enumerate() {
                terrain[i_y][i_x] = match cell {
                    '.' => Terrain::Free,
                    '+' => Terrain::Hill,
                    '#' => Terrain::Obstacle,
                    other => return Err(MapParseError(format!("unknown cell {other:?} in row {row_index}"))),
                };
            }
        }
        let pixel_size = 1.0 / (PIXELS as f64 - 1.0);
        let mut low = [0.0; PIXELS];
        let mut high = [0.0; PIXELS];
        for i in 0..PIXELS {
            let centre = i as f64 * pixel_size + pixel_size / 2.0;
            low[i] = centre - pixel_size / 2.0;
            high[i] = centre + pixel_size / 2.0;
        }
        Ok(PixelMap { terrain, low, high })
    }

    /// Pixels along one axis whose half-open interval may hold `coordinate`: the pixel
    /// ⌊49·coordinate⌋ and its neighbours (the exact edges differ from i/49 by rounding only).
    fn candidates(&self, coordinate: f64) -> std::ops::Range<usize> {
        let estimate = (coordinate * (PIXELS as f64 - 1.0)).floor();
        if !(estimate >= -1.0 && estimate <= PIXELS as f64) {
            return 0..0;
        }
        let estimate = estimate as i64;
        let first = (estimate - 1).max(0) as usize;
        let last = ((estimate + 1).min(PIXELS as i64 - 1) + 1).max(0) as usize;
        first..last.max(first)
    }

    /// Whether any pixel of `kind` contains `p` (pixels overlap or gap by rounding, so each
    /// candidate's exact interval is tested, as the original's box list does).
    fn touches(&self, p: Point, kind: Terrain) -> bool {
        self.candidates(p[1]).any(|i_y| {
            self.low[i_y] <= p[1]
                && p[1] < self.high[i_y]
                && self.candidates(p[0]).any(|i_x| {
                    self.terrain[i_y][i_x] == kind && self.low[i_x] <= p[0] && p[0] < self.high[i_x]
                })
        })
    }

    /// Number of pixels of each kind (free, hill, obstacle), to check the decoded map.
    #[cfg(test)]
    fn census(&self) -> [usize; 3] {
        let mut counts = [0; 3];
        for row in &self.terrain {
            for cell in row {
                counts[*cell as usize] += 1;
            }
        }
        counts
    }
}

/// Cells per side of [`BoxIndex`]'s grid over `[0, 1)²`.
const INDEX_CELLS: usize = 20;

/// Obstacle boxes bucketed by a uniform grid over `[0, 1)²`, so a point is tested against the
/// few boxes of its cell instead of all of them. Only a speed-up: membership is still the exact
/// half-open test of each box. A box is filed under every cell from ⌊20·l⌋ to ⌊20·h⌋ per
/// axis, and since rounding of `20·v` and `floor` are monotone, any point `l ≤ p < h` falls in
/// one of those cells. Points outside `[0, 1)²` are out of bounds anyway and never looked up.
#[derive(Debug, Clone)]
struct BoxIndex {
    boxes: Vec<HalfOpenBox>,
    /// Indices into `boxes`, per cell `[i_y * INDEX_CELLS + i_x]`.
    cells: Vec<Vec<u32>>,
}

impl BoxIndex {
    /// Files every box under the cells it may cover.
    fn new(boxes: Vec<HalfOpenBox>) -> BoxIndex {
        let mut cells = vec![Vec::new(); INDEX_CELLS * INDEX_CELLS];
        for (box_index, obstacle) in boxes.iter().enumerate() {
            let [x_cells, y_cells] = [0, 1].map(|axis| cell(obstacle.low[axis])..=cell(obstacle.high[axis]));
            for i_y in y_cells {
                for i_x in x_cells.clone() {
                    cells[i_y * INDEX_CELLS + i_x].push(box_index as u32);
                }
            }
        }
        BoxIndex { boxes, cells }
    }

    /// Whether any box contains `p`, a point of `[0, 1)²`.
    fn any_contains(&self, p: Point) -> bool {
        self.cells[cell(p[1]) * INDEX_CELLS + cell(p[0])].iter().any(|&i| self.boxes[i as usize].contains(p))
    }
}

/// The grid cell of a coordinate, clamped to the grid (so edges of boxes that stick out of
/// `[0, 1)` land in the border cells).
fn cell(coordinate: f64) -> usize {
    let scaled = (coordinate * INDEX_CELLS as f64).floor();
    if scaled >= 0.0 {
        (scaled as usize).min(INDEX_CELLS - 1)
    } else {
        0
    }
}

/// Where the obstacles of a domain come from.
#[derive(Debug, Clone)]
enum Obstacles {
    /// EBO/BBS tree squares (`create_cost_large`, `create_cost_small`).
    Boxes(BoxIndex),
    /// The hill map's black pixels, with its grey pixels as slopes.
    Map(Box<PixelMap>),
}

/// The state cost of one rover domain.
#[derive(Debug, Clone)]
pub struct CostMap {
    obstacles: Obstacles,
}

impl CostMap {
    /// Obstacle squares only (rover60, rover4default).
    pub fn with_boxes(boxes: Vec<HalfOpenBox>) -> CostMap {
        CostMap { obstacles: Obstacles::Boxes(BoxIndex::new(boxes)) }
    }

    /// The hill map: black pixels are obstacles, grey pixels slopes (rover4).
    pub fn with_pixel_map(map: PixelMap) -> CostMap {
        CostMap { obstacles: Obstacles::Map(Box::new(map)) }
    }

    /// c(p) = (20·[p ∈ obstacles ∪ OOB] + 0.05) + 1·[p on a slope], summed in that order.
    pub fn state_cost(&self, p: Point) -> f64 {
        // OOB is the complement of the half-open [0, 1)².
        let out_of_bounds = !(0.0 <= p[0] && p[0] < 1.0 && 0.0 <= p[1] && p[1] < 1.0);
        match &self.obstacles {
            Obstacles::Boxes(index) => {
                let blocked = out_of_bounds || index.any_contains(p);
                indicator(blocked) * OBSTACLE_COST + CONSTANT_COST
            }
            Obstacles::Map(map) => {
                let blocked = out_of_bounds || map.touches(p, Terrain::Obstacle);
                indicator(blocked) * OBSTACLE_COST
                    + CONSTANT_COST
                    + indicator(map.touches(p, Terrain::Hill)) * HILL_COST
            }
        }
    }
}

/// 1.0 for true, 0.0 for false, as numpy multiplies a cost by a boolean.
fn indicator(condition: bool) -> f64 {
    if condition {
        1.0
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HILL_GRID: &str = include_str!("../../data/hill_map_grid.txt");

    #[test]
    fn hill_map_has_the_pixel_counts_of_the_spec() {
        let map = PixelMap::parse(HILL_GRID).unwrap();
        assert_eq!(map.census(), [1174, 483, 843]);
    }

    #[test]
    fn pixel_lookup_agrees_with_a_scan_of_every_pixel() {
        let map = PixelMap::parse(HILL_GRID).unwrap();
        let brute_force = |p: Point, kind: Terrain| {
            (0..PIXELS).any(|i_y| {
                (0..PIXELS).any(|i_x| {
                    map.terrain[i_y][i_x] == kind
                        && map.low[i_x] <= p[0]
                        && p[0] < map.high[i_x]
                        && map.low[i_y] <= p[1]
                        && p[1] < map.high[i_y]
                })
            })
        };
        // A grid that hits pixel edges exactly (k/49) plus points inside, outside and beyond.
        let mut coordinates: Vec<f64> = (0..=51).map(|k| k as f64 / 49.0).collect();
        coordinates.extend((0..=120).map(|k| -0.05 + k as f64 * 0.009_1));
        coordinates.extend([-1e9, 1e9, 50.0 / 49.0, f64::MIN_POSITIVE]);
        for &x in &coordinates {
            for &y in &coordinates {
                for kind in [Terrain::Hill, Terrain::Obstacle, Terrain::Free] {
                    assert_eq!(map.touches([x, y], kind), brute_force([x, y], kind), "({x}, {y}) {kind:?}");
                }
            }
        }
    }

    #[test]
    fn box_index_agrees_with_testing_every_box() {
        let trees: serde_json::Value =
            serde_json::from_str(include_str!("../../data/rover60_trees.json")).unwrap();
        let boxes: Vec<HalfOpenBox> = trees["centers"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| HalfOpenBox::square([c[0].as_f64().unwrap(), c[1].as_f64().unwrap()], 0.025))
            .collect();
        let index = BoxIndex::new(boxes.clone());
        // A fine grid plus every box's exact edges and their neighbours one ulp away.
        let mut coordinates: Vec<f64> = (0..400).map(|k| k as f64 / 400.0 + 1e-4).collect();
        for b in &boxes {
            for edge in [b.low[0], b.high[0], b.low[1], b.high[1]] {
                coordinates.extend([
                    edge,
                    f64::from_bits(edge.to_bits() - 1),
                    f64::from_bits(edge.to_bits() + 1),
                ]);
            }
        }
        coordinates.retain(|c| (0.0..1.0).contains(c));
        let mut inside = 0;
        for &x in &coordinates {
            for &y in coordinates.iter().step_by(3) {
                let expected = boxes.iter().any(|b| b.contains([x, y]));
                assert_eq!(index.any_contains([x, y]), expected, "({x}, {y})");
                inside += usize::from(expected);
            }
        }
        assert!(inside > 1000, "the grid must hit many boxes, hit {inside}");
    }

    #[test]
    fn state_cost_counts_obstacle_and_bounds_once_and_adds_slopes() {
        let boxes = CostMap::with_boxes(vec![HalfOpenBox::square([0.5, 0.5], 0.1)]);
        assert_eq!(boxes.state_cost([0.2, 0.2]), 0.05);
        assert_eq!(boxes.state_cost([0.5, 0.5]), 20.05);
        assert_eq!(boxes.state_cost([0.4, 0.4]), 20.05, "lower edge is inside");
        assert_eq!(boxes.state_cost([0.6, 0.5]), 0.05, "upper edge is outside");
        assert_eq!(boxes.state_cost([1.0, 0.5]), 20.05, "x = 1 is out of bounds");
        assert_eq!(boxes.state_cost([-1e-300, 0.5]), 20.05);

        let hill = CostMap::with_pixel_map(PixelMap::parse(HILL_GRID).unwrap());
        // Text row 0 is the top (i_y = 49); its columns 4..9 are `#`, 15..21 `+`.
        let pixel_centre = |i: usize| i as f64 / 49.0 + 0.5 / 49.0;
        assert_eq!(
            hill.state_cost([pixel_centre(1), pixel_centre(45)]),
            0.05 + 1.0,
            "row 4 col 1 is a slope"
        );
        assert_eq!(hill.state_cost([pixel_centre(0), pixel_centre(49)]), 20.05, "top row is out of bounds");
        assert_eq!(hill.state_cost([pixel_centre(16), pixel_centre(49)]), 20.05 + 1.0, "OOB slope adds");
        assert_eq!(hill.state_cost([pixel_centre(5), pixel_centre(48)]), 20.05, "row 1 col 5 is an obstacle");
        assert_eq!(hill.state_cost([pixel_centre(0), pixel_centre(48)]), 0.05, "row 1 col 0 is free");
    }
}
