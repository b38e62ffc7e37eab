//! Plane geometry shared by the map sources: offsetting a centre line into a
//! lane boundary and testing a point against a polygon (on parry2d). The
//! simulator's lane outlines, the harvested map archives and the off-road
//! metrics all go through these two functions, so they agree.

use parry2d_f64::math::Point;
use parry2d_f64::utils::point_in_poly2d;

/// `line` (`[P, 2]`, metres) offset sideways by `offset_m` (positive: to the
/// left of the direction of travel). Each vertex moves along the left normal
/// of the sum of its two neighbouring segments' unit directions, so the two
/// boundaries of a lane are exactly its width apart at every vertex (and a
/// lane's width reads back exactly from them); degenerate segments borrow
/// their neighbour's direction.
pub fn offset_polyline(line: &[[f64; 2]], offset_m: f64) -> Vec<[f64; 2]> {
    let unit = |w: &[[f64; 2]]| {
        let d = [w[1][0] - w[0][0], w[1][1] - w[0][1]];
        let len = d[0].hypot(d[1]);
        (len > 1e-12).then(|| [d[0] / len, d[1] / len])
    };
    // Each segment's direction, degenerate ones borrowing a neighbour's.
    let mut dirs: Vec<Option<[f64; 2]>> = line.windows(2).map(unit).collect();
    for i in 1..dirs.len() {
        if dirs[i].is_none() {
            dirs[i] = dirs[i - 1];
        }
    }
    for i in (0..dirs.len().saturating_sub(1)).rev() {
        if dirs[i].is_none() {
            dirs[i] = dirs[i + 1];
        }
    }
    (0..line.len())
        .map(|i| {
            let before = i.checked_sub(1).and_then(|j| dirs[j]);
            let after = dirs.get(i).copied().flatten();
            let t = match (before, after) {
                (Some(a), Some(b)) => {
                    let sum = [a[0] + b[0], a[1] + b[1]];
                    let len = sum[0].hypot(sum[1]);
                    if len > 1e-12 {
                        [sum[0] / len, sum[1] / len]
                    } else {
                        b
                    }
                }
                (Some(a), None) | (None, Some(a)) => a,
                (None, None) => [0.0, 0.0],
            };
            // Left normal: the direction rotated by +90 degrees.
            let p = line[i];
            [p[0] - offset_m * t[1], p[1] + offset_m * t[0]]
        })
        .collect()
}

/// The polygon `[P, 2]` (not repeated at the end) as parry points.
pub fn polygon_points(polygon: &[[f64; 2]]) -> Vec<Point<f64>> {
    polygon.iter().map(|p| Point::new(p[0], p[1])).collect()
}

/// Whether `p` lies inside the simple polygon `polygon` (parry's
/// [`point_in_poly2d`]; see [`polygon_points`]).
pub fn point_in_polygon(p: [f64; 2], polygon: &[Point<f64>]) -> bool {
    point_in_poly2d(&Point::new(p[0], p[1]), polygon)
}

/// The point of `line` closest to `p`: `(point, along_m, length_m)`, with
/// how far along the line it lies and the line's whole length (metres);
/// `None` for a line of fewer than 2 points.
pub fn closest_on_polyline(p: [f64; 2], line: &[[f64; 2]]) -> Option<([f64; 2], f64, f64)> {
    use parry2d_f64::query::PointQuery;
    use parry2d_f64::shape::Segment;
    let q = Point::new(p[0], p[1]);
    let mut best: Option<(f64, [f64; 2], f64)> = None;
    let mut start_m = 0.0;
    for w in line.windows(2) {
        let (a, b) = (Point::new(w[0][0], w[0][1]), Point::new(w[1][0], w[1][1]));
        let proj = Segment::new(a, b).project_local_point(&q, true).point;
        let d = (proj - q).norm();
        if best.as_ref().is_none_or(|(bd, _, _)| d < *bd) {
            best = Some((d, [proj.x, proj.y], start_m + (proj - a).norm()));
        }
        start_m += (b - a).norm();
    }
    best.map(|(_, point, along_m)| (point, along_m, start_m))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 2], b: [f64; 2]) -> bool {
        (a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12
    }

    #[test]
    fn boundaries_of_a_bend_stay_one_width_apart() {
        let line = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]];
        let left = offset_polyline(&line, 1.0);
        let right = offset_polyline(&line, -1.0);
        assert!(close(left[0], [0.0, 1.0]));
        assert!(close(right[0], [0.0, -1.0]));
        assert!(close(left[2], [9.0, 10.0]));
        // At the corner both move along the bisector's normal, 1 m each way.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!(close(left[1], [10.0 - h, h]));
        assert!(close(right[1], [10.0 + h, -h]));
        for (l, r) in left.iter().zip(&right) {
            assert!(((l[0] - r[0]).hypot(l[1] - r[1]) - 2.0).abs() < 1e-12);
        }
    }

    #[test]
    fn degenerate_segments_borrow_a_neighbour() {
        let line = [[0.0, 0.0], [0.0, 0.0], [5.0, 0.0]];
        let left = offset_polyline(&line, 2.0);
        assert!(left.iter().all(|p| (p[1] - 2.0).abs() < 1e-12), "{left:?}");
        assert_eq!(offset_polyline(&[[1.0, 1.0]], 1.0), vec![[1.0, 1.0]]);
    }

    #[test]
    fn points_in_and_out_of_a_concave_polygon() {
        // An L shape.
        let l = polygon_points(&[
            [0.0, 0.0],
            [4.0, 0.0],
            [4.0, 1.0],
            [1.0, 1.0],
            [1.0, 4.0],
            [0.0, 4.0],
        ]);
        assert!(point_in_polygon([0.5, 3.0], &l));
        assert!(point_in_polygon([3.0, 0.5], &l));
        assert!(!point_in_polygon([3.0, 3.0], &l));
        assert!(!point_in_polygon([-1.0, 0.5], &l));
    }

    #[test]
    fn closest_point_along_a_bent_line() {
        let line = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]];
        let (p, along_m, length_m) = closest_on_polyline([12.0, 4.0], &line).unwrap();
        assert!((p[0] - 10.0).abs() < 1e-12 && (p[1] - 4.0).abs() < 1e-12);
        assert!((along_m - 14.0).abs() < 1e-12);
        assert!((length_m - 20.0).abs() < 1e-12);
        assert!(closest_on_polyline([0.0, 0.0], &line[..1]).is_none());
    }
}
