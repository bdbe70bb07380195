//! A uniform spatial grid over the map, so that radius queries cost O(points nearby) instead of
//! O(all points): the reason a 1,000-UAV swarm costs about as much per agent as ten.

/// Points bucketed into square cells whose side is at least the query radius, so that a radius
/// query only visits the 3 x 3 cells around its centre. Stored as compressed rows (counting sort),
/// points inside a cell in increasing index order.
#[derive(Debug, Clone)]
pub struct Grid {
    cells_per_axis: usize,
    inv_cell: f64,
    start: Vec<u32>,
    items: Vec<u32>,
    cell_of: Vec<u32>,
    /// Fill cursor per cell, kept between rebuilds so that a rebuild does not allocate.
    cursor: Vec<u32>,
}

/// Upper bound on cells per axis, so that a tiny radius on a big map cannot allocate without bound.
const MAX_CELLS_PER_AXIS: usize = 1_024;

impl Grid {
    /// A grid on a `map` x `map` square whose cells are at least `radius` wide.
    pub fn new(map: f64, radius: f64) -> Self {
        let m = ((map / radius).floor() as usize).clamp(1, MAX_CELLS_PER_AXIS);
        Grid {
            cells_per_axis: m,
            inv_cell: m as f64 / map,
            start: vec![0; m * m + 1],
            items: Vec::new(),
            cell_of: Vec::new(),
            cursor: vec![0; m * m],
        }
    }

    fn axis_cell(&self, x: f64) -> usize {
        // Positions lie in [0, map]; x = map falls into the last cell.
        ((x * self.inv_cell) as usize).min(self.cells_per_axis - 1)
    }

    /// Rebuilds the buckets for `points`; allocates only when the point count grows.
    pub fn rebuild(&mut self, points: &[[f64; 2]]) {
        let m = self.cells_per_axis;
        self.cell_of.clear();
        self.start.iter_mut().for_each(|s| *s = 0);
        for p in points {
            let c = self.axis_cell(p[1]) * m + self.axis_cell(p[0]);
            self.cell_of.push(c as u32);
            self.start[c + 1] += 1;
        }
        for c in 0..m * m {
            self.start[c + 1] += self.start[c];
        }
        self.items.resize(points.len(), 0);
        // Fill back to front with a decrementing cursor, so each cell ends up in index order.
        self.cursor.copy_from_slice(&self.start[1..]);
        for (i, &c) in self.cell_of.iter().enumerate().rev() {
            self.cursor[c as usize] -= 1;
            self.items[self.cursor[c as usize] as usize] = i as u32;
        }
    }

    /// Calls `f(index)` for every point in the 3 x 3 cells around `p` (a superset of the points
    /// within one cell width of `p`; callers test the exact distance).
    #[inline]
    pub fn for_each_near(&self, p: [f64; 2], mut f: impl FnMut(usize)) {
        let m = self.cells_per_axis;
        let (cx, cy) = (self.axis_cell(p[0]), self.axis_cell(p[1]));
        for y in cy.saturating_sub(1)..=(cy + 1).min(m - 1) {
            let row = y * m;
            let (lo, hi) = (row + cx.saturating_sub(1), row + (cx + 1).min(m - 1));
            let (a, b) = (self.start[lo] as usize, self.start[hi + 1] as usize);
            for &i in &self.items[a..b] {
                f(i as usize);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn query_finds_exactly_the_points_within_radius() {
        let pts: Vec<[f64; 2]> = (0..500)
            .map(|i| [(i * 37 % 200) as f64 + 0.5, (i * 91 % 200) as f64])
            .collect();
        let mut g = Grid::new(200.0, 19.0);
        g.rebuild(&pts);
        for q in [[0.0, 0.0], [200.0, 200.0], [100.3, 57.9], [18.9, 181.0]] {
            let mut got = Vec::new();
            g.for_each_near(q, |i| {
                let d2 = (pts[i][0] - q[0]).powi(2) + (pts[i][1] - q[1]).powi(2);
                if d2 <= 19.0 * 19.0 {
                    got.push(i);
                }
            });
            got.sort();
            let want: Vec<usize> = (0..pts.len())
                .filter(|&i| (pts[i][0] - q[0]).powi(2) + (pts[i][1] - q[1]).powi(2) <= 361.0)
                .collect();
            assert_eq!(got, want);
        }
    }
}
