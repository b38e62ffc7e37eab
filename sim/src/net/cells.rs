//! Lazily classified square cells over an area of the map (drivable or
//! walkable), so that most point queries of scoring are one array read.
//!
//! A cell is [`Cell::Inside`] when every point of it is in the area,
//! [`Cell::Outside`] when none is, and [`Cell::Check`] when the area's
//! outline may cross it: only those points need the exact query. A cell is
//! classified the first time a point falls in it, and remembered: predicted
//! and realized paths come back to the same cells step after step. The
//! shapes near a cell are looked up once per block of [`BLOCK_CELLS`] x
//! [`BLOCK_CELLS`] cells and kept for the block's other cells. Cells are
//! kept in tiles of [`TILE_CELLS`] x [`TILE_CELLS`], allocated when first
//! touched.

use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::OnceLock;

use parry2d_f64::bounding_volume::Aabb;
use parry2d_f64::math::Point;

/// A cell's side, metres.
const CELL_M: f64 = 0.5;
/// Cells per tile side.
const TILE_CELLS: usize = 32;
/// Cells per block side (a divisor of [`TILE_CELLS`]): the shapes near a
/// block are looked up once for all of its cells.
const BLOCK_CELLS: usize = 4;
/// Blocks per tile side.
const TILE_BLOCKS: usize = TILE_CELLS / BLOCK_CELLS;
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
    Outside = 1,
    Inside = 2,
    /// The outline may cross the cell: ask the exact query.
    Check = 3,
}

impl Cell {
    /// The stored byte back (0: not classified yet).
    fn from_byte(b: u8) -> Option<Cell> {
        match b {
            1 => Some(Cell::Outside),
            2 => Some(Cell::Inside),
            3 => Some(Cell::Check),
            _ => None,
        }
    }
}

/// What a cell answers for a point in it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Verdict<'a> {
    /// The point is in the area (`true`) or not.
    Known(bool),
    /// The outline may cross the cell: ask the exact query, among these
    /// shapes only (those near the cell's block).
    Among(&'a [u32]),
    /// No cell holds the point: ask the exact query over the whole area.
    Exact,
}

/// One tile of cells.
struct Tile {
    /// `[TILE_CELLS^2]` cells, row-major (0 = not classified yet).
    cells: Box<[AtomicU8]>,
    /// `[TILE_BLOCKS^2]` blocks, row-major: the shapes whose boxes meet the
    /// block (`candidates` of [`AreaCells::cell`]), once looked up.
    blocks: Box<[OnceLock<Box<[u32]>>]>,
}

impl Tile {
    fn new() -> Tile {
        Tile {
            cells: (0..TILE_CELLS * TILE_CELLS)
                .map(|_| AtomicU8::new(0))
                .collect(),
            blocks: (0..TILE_BLOCKS * TILE_BLOCKS)
                .map(|_| OnceLock::new())
                .collect(),
        }
    }
}

/// The cells over the box of an area. `Sync`: a cell classified by two
/// threads at once gets the same class from both.
pub(super) struct AreaCells {
    origin: [f64; 2],
    tiles_x: usize,
    tiles_y: usize,
    /// The grid's width and height in cells (`tiles_x * TILE_CELLS`, ...).
    extent_cells: [f64; 2],
    /// `[tiles_y * tiles_x]` tiles, row-major.
    tiles: Vec<OnceLock<Tile>>,
    /// The map is too large for cells: every query is exact.
    disabled: bool,
}

impl AreaCells {
    /// Cells over `bounds` (the union of the area's shapes' boxes; `None`
    /// for an empty area, whose every point is outside).
    pub fn new(bounds: Option<Aabb>) -> Self {
        let mut cells = Self {
            origin: [0.0, 0.0],
            tiles_x: 0,
            tiles_y: 0,
            extent_cells: [0.0, 0.0],
            tiles: Vec::new(),
            disabled: false,
        };
        let Some(b) = bounds else {
            return cells;
        };
        let side_m = CELL_M * TILE_CELLS as f64;
        let count = |extent_m: f64| (extent_m / side_m).floor() + 1.0;
        let (nx, ny) = (count(b.maxs.x - b.mins.x), count(b.maxs.y - b.mins.y));
        if !(nx.is_finite() && ny.is_finite()) || nx * ny > MAX_TILES as f64 {
            cells.disabled = true;
            return cells;
        }
        cells.origin = [b.mins.x, b.mins.y];
        cells.tiles_x = nx as usize;
        cells.tiles_y = ny as usize;
        cells.extent_cells = [
            (cells.tiles_x * TILE_CELLS) as f64,
            (cells.tiles_y * TILE_CELLS) as f64,
        ];
        cells.tiles = (0..cells.tiles_x * cells.tiles_y)
            .map(|_| OnceLock::new())
            .collect();
        cells
    }

    /// What the cell holding `p` says of it. The first time, `classify` is
    /// asked with the cell's box (margin included) and the shapes near it:
    /// what `candidates` gave for the box of the cell's block (margin
    /// included), asked once per block. A cell the outline may cross answers
    /// with those shapes, a superset of every shape whose box holds `p`.
    pub fn cell(
        &self,
        p: [f64; 2],
        candidates: impl FnOnce(&Aabb) -> Vec<u32>,
        classify: impl FnOnce(&Aabb, &[u32]) -> Cell,
    ) -> Verdict<'_> {
        if self.disabled {
            return Verdict::Exact;
        }
        let fx = (p[0] - self.origin[0]) * (1.0 / CELL_M);
        let fy = (p[1] - self.origin[1]) * (1.0 / CELL_M);
        // Beyond the grid (or NaN) is beyond every shape of the area.
        if !(fx >= 0.0 && fx < self.extent_cells[0] && fy >= 0.0 && fy < self.extent_cells[1]) {
            return Verdict::Known(false);
        }
        // In range for `u32` (at most `MAX_TILES * TILE_CELLS` a side), whose
        // conversion is cheaper than `usize`'s.
        let (cx, cy) = (fx as u32 as usize, fy as u32 as usize);
        let Some(tile) = self
            .tiles
            .get((cy / TILE_CELLS) * self.tiles_x + cx / TILE_CELLS)
        else {
            return Verdict::Exact;
        };
        let tile = tile.get_or_init(Tile::new);
        let (tx, ty) = (cx % TILE_CELLS, cy % TILE_CELLS);
        let (Some(slot), Some(block)) = (
            tile.cells.get(ty * TILE_CELLS + tx),
            tile.blocks
                .get((ty / BLOCK_CELLS) * TILE_BLOCKS + tx / BLOCK_CELLS),
        ) else {
            return Verdict::Exact;
        };
        let class = match Cell::from_byte(slot.load(Ordering::Relaxed)) {
            Some(known) => known,
            None => {
                let near = block.get_or_init(|| {
                    let (bx, by) = (cx - cx % BLOCK_CELLS, cy - cy % BLOCK_CELLS);
                    candidates(&self.cells_box(bx, by, BLOCK_CELLS)).into_boxed_slice()
                });
                let class = classify(&self.cells_box(cx, cy, 1), near);
                slot.store(class as u8, Ordering::Relaxed);
                class
            }
        };
        match class {
            Cell::Inside => Verdict::Known(true),
            Cell::Outside => Verdict::Known(false),
            // A classified cell's block has its shapes.
            Cell::Check => block
                .get()
                .map_or(Verdict::Exact, |near| Verdict::Among(near)),
        }
    }

    /// The box of the `n` x `n` cells from cell (`x`, `y`), margin included.
    fn cells_box(&self, x: usize, y: usize, n: usize) -> Aabb {
        let (x0, y0) = (
            self.origin[0] + CELL_M * x as f64,
            self.origin[1] + CELL_M * y as f64,
        );
        let side_m = CELL_M * n as f64;
        Aabb::new(
            Point::new(x0 - CELL_MARGIN_M, y0 - CELL_MARGIN_M),
            Point::new(x0 + side_m + CELL_MARGIN_M, y0 + side_m + CELL_MARGIN_M),
        )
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
    fn cells_are_classified_once_and_beyond_the_grid_are_outside() {
        let cells = AreaCells::new(Some(Aabb::new(
            Point::new(10.0, 20.0),
            Point::new(50.0, 30.0),
        )));
        let asked = std::sync::atomic::AtomicUsize::new(0);
        let looked_up = std::sync::atomic::AtomicUsize::new(0);
        // The candidates of a block: the integer part of its left edge.
        let candidates = |b: &Aabb| {
            looked_up.fetch_add(1, Ordering::SeqCst);
            let side_m = CELL_M * BLOCK_CELLS as f64;
            assert!((b.maxs.x - b.mins.x - side_m).abs() < 1e-5);
            vec![b.mins.x.round() as u32]
        };
        // Inside: cells whose box starts left of x = 11.
        let classify = |b: &Aabb, near: &[u32]| {
            asked.fetch_add(1, Ordering::SeqCst);
            assert!((b.maxs.x - b.mins.x - CELL_M).abs() < 1e-5);
            // The cell lies in the block that `near` was made for.
            assert_eq!(near.len(), 1);
            let left_m = f64::from(near[0]);
            assert!(b.mins.x >= left_m - 1e-5 && b.maxs.x <= left_m + 2.0 + 1e-5);
            if b.mins.x < 11.0 {
                Cell::Inside
            } else {
                Cell::Outside
            }
        };
        let count = |c: &std::sync::atomic::AtomicUsize| c.load(Ordering::SeqCst);
        assert_eq!(
            cells.cell([10.1, 20.1], candidates, classify),
            Verdict::Known(true)
        );
        assert_eq!(
            cells.cell([10.2, 20.2], candidates, classify),
            Verdict::Known(true)
        );
        // The same cell: classified once.
        assert_eq!((count(&asked), count(&looked_up)), (1, 1));
        // Cells of the same block (x from 10 to 12 m) share its lookup.
        assert_eq!(
            cells.cell([10.6, 20.1], candidates, classify),
            Verdict::Known(true)
        );
        assert_eq!(
            cells.cell([11.6, 21.9], candidates, classify),
            Verdict::Known(false)
        );
        assert_eq!((count(&asked), count(&looked_up)), (3, 1));
        assert_eq!(
            cells.cell([12.1, 20.1], candidates, classify),
            Verdict::Known(false)
        );
        assert_eq!(
            cells.cell([49.9, 29.9], candidates, classify),
            Verdict::Known(false)
        );
        assert_eq!((count(&asked), count(&looked_up)), (5, 3));
        for p in [[9.9, 21.0], [10.5, 19.0], [1e9, 25.0], [f64::NAN, 25.0]] {
            assert_eq!(
                cells.cell(p, candidates, classify),
                Verdict::Known(false),
                "{p:?}"
            );
        }
        assert_eq!(
            AreaCells::new(None).cell([0.0, 0.0], candidates, classify),
            Verdict::Known(false)
        );
        let huge = AreaCells::new(Some(Aabb::new(Point::new(0.0, 0.0), Point::new(1e6, 1e6))));
        assert_eq!(huge.cell([5.0, 5.0], candidates, classify), Verdict::Exact);
        assert_eq!((count(&asked), count(&looked_up)), (5, 3));
        // A cell the outline may cross answers with its block's shapes.
        let check = |_: &Aabb, _: &[u32]| Cell::Check;
        assert_eq!(
            cells.cell([30.1, 25.1], candidates, check),
            Verdict::Among(&[30])
        );
        assert_eq!(
            cells.cell([30.1, 25.1], candidates, classify),
            Verdict::Among(&[30])
        );
        assert_eq!(count(&looked_up), 4);
    }
}
