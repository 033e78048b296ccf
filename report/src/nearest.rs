//! Exact nearest distance from a point to a fixed planar point set (the sampled plate
//! boundary), through a uniform grid: the cells are searched ring by ring outwards and
//! the search stops once no unsearched cell can hold a closer point. The result is the
//! same `f64` as a scan of every point (same candidates, same arithmetic), at a cost
//! that does not grow with the number of points near the query.

/// A planar point set bucketed in a uniform grid.
#[derive(Debug, Clone)]
pub struct PointGrid {
    points: Vec<[f64; 2]>,
    origin: [f64; 2],
    cell: f64,
    dims: [usize; 2],
    /// Cell c holds `points[start[c]..start[c + 1]]` (points sorted by cell).
    start: Vec<usize>,
}

impl PointGrid {
    /// Buckets `points` (non-finite ones are dropped) in about `points.len() / 16` cells.
    pub fn new(points: &[[f64; 2]]) -> PointGrid {
        let pts: Vec<[f64; 2]> = points
            .iter()
            .copied()
            .filter(|p| p[0].is_finite() && p[1].is_finite())
            .collect();
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in &pts {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if pts.is_empty() {
            return PointGrid {
                points: pts,
                origin: [0.0; 2],
                cell: 1.0,
                dims: [1, 1],
                start: vec![0, 0],
            };
        }
        let extent = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-9);
        let per_side = ((pts.len() as f64 / 16.0).sqrt().ceil() as usize).clamp(1, 1024);
        let cell = extent / per_side as f64;
        let dims = [0, 1].map(|k| (((hi[k] - lo[k]) / cell).floor() as usize + 1).max(1));
        let mut grid = PointGrid {
            points: Vec::new(),
            origin: lo,
            cell,
            dims,
            start: Vec::new(),
        };
        let mut keyed: Vec<(usize, [f64; 2])> = pts.iter().map(|p| (grid.index(*p), *p)).collect();
        keyed.sort_by_key(|(c, _)| *c);
        let n_cells = dims[0] * dims[1];
        let mut start = vec![0usize; n_cells + 1];
        for (c, _) in &keyed {
            start[c + 1] += 1;
        }
        for c in 0..n_cells {
            start[c + 1] += start[c];
        }
        grid.points = keyed.into_iter().map(|(_, p)| p).collect();
        grid.start = start;
        grid
    }

    /// The points (sorted by cell).
    pub fn points(&self) -> &[[f64; 2]] {
        &self.points
    }

    fn coord(&self, p: [f64; 2], k: usize) -> usize {
        let c = ((p[k] - self.origin[k]) / self.cell).floor();
        if c.is_finite() && c > 0.0 {
            (c as usize).min(self.dims[k] - 1)
        } else {
            0
        }
    }

    fn index(&self, p: [f64; 2]) -> usize {
        self.coord(p, 1) * self.dims[0] + self.coord(p, 0)
    }

    fn scan_cell(&self, cx: usize, cy: usize, p: [f64; 2], best: &mut f64) {
        let c = cy * self.dims[0] + cx;
        for b in &self.points[self.start[c]..self.start[c + 1]] {
            *best = best.min(((b[0] - p[0]).powi(2) + (b[1] - p[1]).powi(2)).sqrt());
        }
    }

    /// Distance from `p` to the nearest point (infinite for an empty set or a
    /// non-finite `p`).
    pub fn nearest_distance(&self, p: [f64; 2]) -> f64 {
        if self.points.is_empty() || !(p[0].is_finite() && p[1].is_finite()) {
            return f64::INFINITY;
        }
        let inside = (0..2).all(|k| {
            p[k] >= self.origin[k] && p[k] <= self.origin[k] + self.dims[k] as f64 * self.cell
        });
        let mut best = f64::INFINITY;
        if !inside {
            // Off the grid (far off the plate): a plain scan, exact and rare.
            for b in &self.points {
                best = best.min(((b[0] - p[0]).powi(2) + (b[1] - p[1]).powi(2)).sqrt());
            }
            return best;
        }
        let (px, py) = (self.coord(p, 0) as isize, self.coord(p, 1) as isize);
        let max_ring = self.dims[0].max(self.dims[1]) as isize;
        for r in 0..=max_ring {
            // Every point not yet scanned (ring r and beyond) is at least (r − 1)·cell away
            // from p; one more cell of slack keeps rounding at cell edges on the safe side.
            if best < (r - 2) as f64 * self.cell {
                break;
            }
            for cy in (py - r)..=(py + r) {
                for cx in (px - r)..=(px + r) {
                    let on_ring = (cy - py).abs() == r || (cx - px).abs() == r;
                    if !on_ring
                        || cx < 0
                        || cy < 0
                        || cx as usize >= self.dims[0]
                        || cy as usize >= self.dims[1]
                    {
                        continue;
                    }
                    self.scan_cell(cx as usize, cy as usize, p, &mut best);
                }
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_distance_equals_the_full_scan() {
        let pts: Vec<[f64; 2]> = (0..5000)
            .map(|k| {
                let a = k as f64 * 0.00125 * std::f64::consts::PI;
                [1.7 * a.cos(), 0.4 * a.sin()]
            })
            .collect();
        let g = PointGrid::new(&pts);
        for q in [
            [0.0, 0.0],
            [1.69, 0.01],
            [-0.3, 0.39],
            [3.0, -2.0],
            [100.0, 50.0],
            [-1.7, 0.0],
        ] {
            let brute = pts
                .iter()
                .map(|b| ((b[0] - q[0]).powi(2) + (b[1] - q[1]).powi(2)).sqrt())
                .fold(f64::INFINITY, f64::min);
            assert_eq!(g.nearest_distance(q), brute, "{q:?}");
        }
        assert_eq!(
            PointGrid::new(&[]).nearest_distance([0.0, 0.0]),
            f64::INFINITY
        );
    }
}
