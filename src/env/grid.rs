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
        // Positions lie in [0, map]; x = map falls into the last cell. Through u32, whose
        // saturating conversion is shorter than usize's on x86-64: the same cell for every x,
        // since the cell count is far below u32::MAX.
        ((x * self.inv_cell) as u32 as usize).min(self.cells_per_axis - 1)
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
        // The running sum in a register: each cell's start does not wait for the store of the
        // previous one.
        let mut sum = 0;
        for s in &mut self.start[1..] {
            sum += *s;
            *s = sum;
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
        for row in self.near_rows(p) {
            for &i in row {
                f(i as usize);
            }
        }
    }

    /// The points of [`Grid::for_each_near`] as up to three runs of consecutive cells, one per
    /// row of the 3 x 3 block, in the same order (rows past the map's edge are empty). Knowing
    /// the number of candidates up front lets a caller reserve room for all of them and keep
    /// those within the radius without a branch (see [`keep_within`]).
    #[inline(always)]
    pub fn near_rows(&self, p: [f64; 2]) -> [&[u32]; 3] {
        let m = self.cells_per_axis;
        let (cx, cy) = (self.axis_cell(p[0]), self.axis_cell(p[1]));
        let (x0, x1) = (cx.saturating_sub(1), (cx + 1).min(m - 1));
        let row = |y: usize| {
            let (a, b) = (self.start[y * m + x0], self.start[y * m + x1 + 1]);
            &self.items[a as usize..b as usize]
        };
        let mid = row(cy);
        [
            if cy > 0 { row(cy - 1) } else { &[] },
            mid,
            if cy + 1 < m { row(cy + 1) } else { &[] },
        ]
    }
}

/// The number of points in `rows`.
#[inline]
pub fn candidates(rows: [&[u32]; 3]) -> usize {
    rows.iter().map(|r| r.len()).sum()
}

/// Grows the scratch `out` (zero-filled) to at least `len` entries; never shrinks it.
#[inline]
pub fn make_room<T: Copy + Default>(out: &mut Vec<T>, len: usize) {
    if out.len() < len {
        out.resize(len, T::default());
    }
}

/// Writes to `out[at..]`, in order, the item of every candidate `i` of `rows` for which
/// `test(i)` returns `(true, item)`, and returns the end of what it wrote. The radius tests of
/// the step are coin flips to the branch predictor (most candidates of a 3 x 3 block lie
/// outside the disc, at paper size 70% of a terminal block's, in no predictable pattern), so instead of a branch per candidate every candidate is written to
/// the next free slot and the end advances by the test's outcome. `out` is scratch beyond the
/// returned end: it grows (zero-filled) only when a block holds more candidates than any
/// before, and is never shrunk, so that a step neither allocates nor clears it.
#[inline]
pub fn keep_within<T: Copy + Default>(
    rows: [&[u32]; 3],
    out: &mut Vec<T>,
    at: usize,
    mut test: impl FnMut(usize) -> (bool, T),
) -> usize {
    make_room(out, at + candidates(rows));
    let (slots, mut end) = (&mut out[..], at);
    for row in rows {
        for &i in row {
            let (kept, item) = test(i as usize);
            slots[end] = item;
            end += usize::from(kept);
        }
    }
    end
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
