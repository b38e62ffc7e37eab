//! Lazily classified square cells over an area of the map (drivable or
//! walkable), so that most point queries of scoring are one array read.
//!
//! A cell is [`Cell::Inside`] when every point of it is in the area,
//! [`Cell::Outside`] when none is, and [`Cell::Check`] when the area's
//! outline may cross it: only those points need the exact query. Cells come
//! in tiles of [`TILE_CELLS`] x [`TILE_CELLS`], each classified the first
//! time a point falls in it (thread-safe, once).

use std::sync::OnceLock;

use parry2d_f64::bounding_volume::Aabb;
use parry2d_f64::math::Point;

/// A cell's side, metres.
pub(super) const CELL_M: f64 = 0.5;
/// Cells per tile side.
pub(super) const TILE_CELLS: usize = 32;
/// Cells are classified as if this much larger on every side: a point that
/// rounding places in a neighbouring cell is still covered, and an inside
/// cell's points are all at least this far from the outline.
const CELL_MARGIN_M: f64 = 1e-6;
/// Beyond this many tiles (~16 km x 16 km) a map is not divided into cells
/// and every query is exact.
const MAX_TILES: usize = 1 << 20;

/// What a cell is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Cell {
    Outside,
    Inside,
    /// The outline may cross the cell: ask the exact query.
    Check,
}

/// One tile's place, for the classifier.
#[derive(Debug, Clone, Copy)]
pub(super) struct Tile {
    /// The tile's lower-left corner, metres.
    min: [f64; 2],
}

impl Tile {
    /// The whole tile, with the margin.
    pub fn aabb(&self) -> Aabb {
        let side_m = CELL_M * TILE_CELLS as f64;
        Aabb::new(
            Point::new(self.min[0] - CELL_MARGIN_M, self.min[1] - CELL_MARGIN_M),
            Point::new(
                self.min[0] + side_m + CELL_MARGIN_M,
                self.min[1] + side_m + CELL_MARGIN_M,
            ),
        )
    }

    /// Cell `(i, j)` (column, row) of the tile, with the margin.
    pub fn cell_aabb(&self, i: usize, j: usize) -> Aabb {
        let x0 = self.min[0] + CELL_M * i as f64;
        let y0 = self.min[1] + CELL_M * j as f64;
        Aabb::new(
            Point::new(x0 - CELL_MARGIN_M, y0 - CELL_MARGIN_M),
            Point::new(x0 + CELL_M + CELL_MARGIN_M, y0 + CELL_M + CELL_MARGIN_M),
        )
    }
}

/// The cells over the box of an area. `Sync`: tiles are built once, by
/// whichever thread asks first.
pub(super) struct AreaCells {
    origin: [f64; 2],
    tiles_x: usize,
    tiles_y: usize,
    /// `[tiles_y * tiles_x]`, row-major; `None` inside: no shape near the tile.
    tiles: Vec<OnceLock<Option<Box<[Cell]>>>>,
}

impl AreaCells {
    /// Cells over `bounds` (the union of the area's shapes' boxes; `None`
    /// for an empty area, whose every point is outside).
    pub fn new(bounds: Option<Aabb>) -> Self {
        let empty = Self {
            origin: [0.0, 0.0],
            tiles_x: 0,
            tiles_y: 0,
            tiles: Vec::new(),
        };
        let Some(b) = bounds else {
            return empty;
        };
        let side_m = CELL_M * TILE_CELLS as f64;
        let count = |extent_m: f64| (extent_m / side_m).floor() + 1.0;
        let (nx, ny) = (count(b.maxs.x - b.mins.x), count(b.maxs.y - b.mins.y));
        if !(nx.is_finite() && ny.is_finite()) || nx * ny > MAX_TILES as f64 {
            return Self {
                tiles_x: usize::MAX,
                ..empty
            };
        }
        let (tiles_x, tiles_y) = (nx as usize, ny as usize);
        Self {
            origin: [b.mins.x, b.mins.y],
            tiles_x,
            tiles_y,
            tiles: (0..tiles_x * tiles_y).map(|_| OnceLock::new()).collect(),
        }
    }

    /// The cell holding `p`; `classify` builds a tile's cells the first time
    /// (`[TILE_CELLS * TILE_CELLS]`, row-major, `None` when none is inside or
    /// crossed).
    pub fn cell(
        &self,
        p: [f64; 2],
        classify: impl FnOnce(Tile) -> Option<Box<[Cell]>>,
    ) -> Cell {
        if self.tiles_x == usize::MAX {
            return Cell::Check; // too large a map for cells
        }
        let fx = (p[0] - self.origin[0]) / CELL_M;
        let fy = (p[1] - self.origin[1]) / CELL_M;
        let (wx, wy) = (
            (self.tiles_x * TILE_CELLS) as f64,
            (self.tiles_y * TILE_CELLS) as f64,
        );
        // Beyond the grid (or NaN) is beyond every shape of the area.
        if !(fx >= 0.0 && fx < wx && fy >= 0.0 && fy < wy) {
            return Cell::Outside;
        }
        let (cx, cy) = (fx as usize, fy as usize);
        let (tx, ty) = (cx / TILE_CELLS, cy / TILE_CELLS);
        let Some(slot) = self.tiles.get(ty * self.tiles_x + tx) else {
            return Cell::Check;
        };
        let side_m = CELL_M * TILE_CELLS as f64;
        let tile = Tile {
            min: [
                self.origin[0] + side_m * tx as f64,
                self.origin[1] + side_m * ty as f64,
            ],
        };
        match slot.get_or_init(|| classify(tile)) {
            None => Cell::Outside,
            Some(cells) => cells
                .get((cy % TILE_CELLS) * TILE_CELLS + cx % TILE_CELLS)
                .copied()
                .unwrap_or(Cell::Check),
        }
    }
}

/// The four corners of `b`.
pub(super) fn corners(b: &Aabb) -> [Point<f64>; 4] {
    [
        b.mins,
        Point::new(b.maxs.x, b.mins.y),
        b.maxs,
        Point::new(b.mins.x, b.maxs.y),
    ]
}

/// Whether the segment `a`-`b` meets the closed box `bx` (Liang-Barsky).
pub(super) fn segment_meets_box(a: &Point<f64>, b: &Point<f64>, bx: &Aabb) -> bool {
    let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
    for axis in 0..2 {
        let (p, d) = (a[axis], b[axis] - a[axis]);
        let (lo, hi) = (bx.mins[axis], bx.maxs[axis]);
        if d == 0.0 {
            if p < lo || p > hi {
                return false;
            }
            continue;
        }
        let (mut ta, mut tb) = ((lo - p) / d, (hi - p) / d);
        if ta > tb {
            std::mem::swap(&mut ta, &mut tb);
        }
        t0 = t0.max(ta);
        t1 = t1.min(tb);
        if t0 > t1 {
            return false;
        }
    }
    true
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn unit_box() -> Aabb {
        Aabb::new(Point::new(0.0, 0.0), Point::new(1.0, 1.0))
    }

    #[test]
    fn segments_meet_boxes_when_they_cross_touch_or_lie_inside() {
        let b = unit_box();
        let p = |x, y| Point::new(x, y);
        assert!(segment_meets_box(&p(-1.0, 0.5), &p(2.0, 0.5), &b));
        assert!(segment_meets_box(&p(0.2, 0.2), &p(0.3, 0.4), &b));
        assert!(segment_meets_box(&p(-1.0, 1.0), &p(2.0, 1.0), &b)); // along the top
        assert!(!segment_meets_box(&p(-1.0, 0.0), &p(0.0, -1.0), &b));
        assert!(segment_meets_box(&p(-1.0, 1.0), &p(1.0, -1.0), &b)); // through the corner
        assert!(!segment_meets_box(&p(-1.0, 0.5), &p(-0.1, 0.5), &b));
        assert!(!segment_meets_box(&p(-1.0, 2.0), &p(2.0, 1.5), &b));
        assert!(!segment_meets_box(&p(1.5, -1.0), &p(3.0, 2.0), &b));
    }

    #[test]
    fn points_find_their_tile_once_and_beyond_the_grid_are_outside() {
        let cells = AreaCells::new(Some(Aabb::new(
            Point::new(10.0, 20.0),
            Point::new(50.0, 30.0),
        )));
        let built = std::sync::atomic::AtomicUsize::new(0);
        let classify = |tile: Tile| {
            built.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            let mut v = vec![Cell::Outside; TILE_CELLS * TILE_CELLS];
            // Inside: the tile's first column of cells.
            for j in 0..TILE_CELLS {
                v[j * TILE_CELLS] = Cell::Inside;
            }
            assert!(tile.aabb().mins.x < tile.min[0]);
            Some(v.into_boxed_slice())
        };
        assert_eq!(cells.cell([10.1, 20.1], classify), Cell::Inside);
        assert_eq!(cells.cell([10.6, 21.0], classify), Cell::Outside);
        assert_eq!(cells.cell([10.2, 29.0], classify), Cell::Inside);
        assert_eq!(built.load(std::sync::atomic::Ordering::SeqCst), 1);
        // The second tile along x starts 16 m on.
        assert_eq!(cells.cell([26.1, 20.1], classify), Cell::Inside);
        assert_eq!(built.load(std::sync::atomic::Ordering::SeqCst), 2);
        for p in [[9.9, 21.0], [10.5, 19.0], [1e9, 25.0], [f64::NAN, 25.0]] {
            assert_eq!(cells.cell(p, classify), Cell::Outside, "{p:?}");
        }
        assert_eq!(AreaCells::new(None).cell([0.0, 0.0], classify), Cell::Outside);
        let huge = AreaCells::new(Some(Aabb::new(
            Point::new(0.0, 0.0),
            Point::new(1e6, 1e6),
        )));
        assert_eq!(huge.cell([5.0, 5.0], classify), Cell::Check);
        assert_eq!(built.load(std::sync::atomic::Ordering::SeqCst), 2);
    }
}
