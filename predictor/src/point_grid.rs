//! [`PointGrid`]: a uniform grid over points for radius queries, so that
//! finding the lane vectors near each agent costs a few cells' worth of
//! points instead of a scan of the whole scene (city scenes hold thousands).

use std::collections::HashMap;

/// Points bucketed into square cells of side `cell_m`.
#[derive(Debug, Clone)]
pub struct PointGrid {
    cell_m: f64,
    /// Cell -> indices of its points, ascending.
    cells: HashMap<(i64, i64), Vec<usize>, foldhash::fast::FixedState>,
}

impl PointGrid {
    /// A grid over `points` (`[P, 2]`, metres) with cells of `cell_m` (the
    /// usual query radius; at least 1 m). Points with a non-finite
    /// coordinate are left out (no radius query can reach them).
    pub fn new(points: impl IntoIterator<Item = [f64; 2]>, cell_m: f64) -> Self {
        let cell_m = if cell_m.is_finite() {
            cell_m.max(1.0)
        } else {
            1.0
        };
        let mut cells: HashMap<(i64, i64), Vec<usize>, foldhash::fast::FixedState> =
            HashMap::default();
        for (i, p) in points.into_iter().enumerate() {
            if p[0].is_finite() && p[1].is_finite() {
                cells.entry(Self::cell_of(cell_m, p)).or_default().push(i);
            }
        }
        PointGrid { cell_m, cells }
    }

    fn cell_of(cell_m: f64, p: [f64; 2]) -> (i64, i64) {
        // `as` saturates: far-away points share the outermost cells.
        (
            (p[0] / cell_m).floor() as i64,
            (p[1] / cell_m).floor() as i64,
        )
    }

    /// Indices of every point that may lie within `radius_m` of `p` (a
    /// superset: the points of the cells the disc touches), in no particular
    /// order; empty for a non-finite `p` or a NaN radius, every point for
    /// an infinite one.
    pub fn candidates(&self, p: [f64; 2], radius_m: f64) -> Vec<usize> {
        let mut out = Vec::new();
        self.for_each_candidate(p, radius_m, |i| out.push(i));
        out
    }

    /// [`Self::candidates`] handed to `f` one by one, without collecting.
    pub fn for_each_candidate(&self, p: [f64; 2], radius_m: f64, mut f: impl FnMut(usize)) {
        if !(p[0].is_finite() && p[1].is_finite()) || radius_m.is_nan() {
            return;
        }
        let mut all = || self.cells.values().flatten().for_each(|&i| f(i));
        if radius_m.is_infinite() {
            return all();
        }
        let r = radius_m.max(0.0);
        let (x0, y0) = Self::cell_of(self.cell_m, [p[0] - r, p[1] - r]);
        let (x1, y1) = Self::cell_of(self.cell_m, [p[0] + r, p[1] + r]);
        // A radius far above the cell size would visit many empty cells:
        // then every point is a candidate.
        let span = (x1.saturating_sub(x0) as i128 + 1) * (y1.saturating_sub(y0) as i128 + 1);
        if span > 9 && span > 4 * self.cells.len() as i128 {
            return all();
        }
        for x in x0..=x1 {
            for y in y0..=y1 {
                if let Some(ids) = self.cells.get(&(x, y)) {
                    ids.iter().for_each(|&i| f(i));
                }
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn brute(points: &[[f64; 2]], p: [f64; 2], r: f64) -> Vec<usize> {
        (0..points.len())
            .filter(|&i| {
                let d = [points[i][0] - p[0], points[i][1] - p[1]];
                d[0] * d[0] + d[1] * d[1] <= r * r
            })
            .collect()
    }

    proptest! {
        #[test]
        fn candidates_hold_every_point_within_the_radius(
            points in prop::collection::vec((-300.0f64..300.0, -300.0f64..300.0), 0..200),
            q in (-350.0f64..350.0, -350.0f64..350.0),
            r in 0.0f64..120.0,
            cell in 1.0f64..80.0,
        ) {
            let points: Vec<[f64; 2]> = points.into_iter().map(|(x, y)| [x, y]).collect();
            let grid = PointGrid::new(points.iter().copied(), cell);
            let mut got: Vec<usize> = grid
                .candidates([q.0, q.1], r)
                .into_iter()
                .filter(|&i| brute(&points, [q.0, q.1], r).contains(&i))
                .collect();
            got.sort_unstable();
            prop_assert_eq!(got, brute(&points, [q.0, q.1], r));
        }
    }

    #[test]
    fn far_cells_are_not_candidates_and_bad_queries_are_empty() {
        let grid = PointGrid::new([[0.0, 0.0], [500.0, 0.0], [f64::NAN, 1.0]], 50.0);
        assert_eq!(grid.candidates([10.0, 0.0], 50.0), vec![0]);
        assert!(grid.candidates([f64::NAN, 0.0], 50.0).is_empty());
        assert!(grid.candidates([0.0, 0.0], f64::NAN).is_empty());
        assert_eq!(grid.candidates([0.0, 0.0], f64::INFINITY).len(), 2);
        let mut all = grid.candidates([0.0, 0.0], 1e6);
        all.sort_unstable();
        assert_eq!(all, vec![0, 1]);
    }
}
