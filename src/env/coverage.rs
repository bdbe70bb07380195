//! Coverage (paper §3.1.3): a UAV covers the terminals within the coverage radius (inclusive).
//! Per terminal the number of covering UAVs, per UAV the terminals it covers; from them the
//! counts `n_i` of the reward, the distinct total, and the distinct total per component.

use super::comm_graph::CommGraph;
use super::config::EnvConfig;
use super::grid::keep_within;
use super::{Grid, dist2};

/// Which UAVs cover which terminals, for one set of positions.
///
/// [`Coverage::of`] computes it for any positions; a [`Scenario`](super::Scenario) keeps one and
/// updates it in place after every move, allocating only when the per-UAV lists outgrow their
/// largest size so far.
#[derive(Debug, Clone)]
pub struct Coverage {
    radius2: f64,
    /// Per terminal, the number of UAVs covering it.
    counts: Vec<u32>,
    /// Per UAV, the terminals it covers (compressed rows; `list` is scratch past `start[n]`).
    start: Vec<u32>,
    list: Vec<u32>,
    covered: usize,
    /// Per component, the distinct terminals its UAVs cover; `stamp` marks each terminal with
    /// the last component that counted it.
    comp_total: Vec<u32>,
    stamp: Vec<u32>,
}

impl Coverage {
    /// Empty coverage sized for `n` UAVs over `m` terminals.
    fn sized(n: usize, m: usize, cfg: &EnvConfig) -> Self {
        Coverage {
            radius2: cfg.coverage_radius * cfg.coverage_radius,
            counts: vec![0; m],
            start: vec![0; n + 1],
            list: Vec::with_capacity(8 * n),
            covered: 0,
            comp_total: Vec::with_capacity(n),
            stamp: vec![u32::MAX; m],
        }
    }

    /// Empty coverage for the scenario of `cfg`; [`Coverage::update`] fills it.
    pub(super) fn new(cfg: &EnvConfig) -> Self {
        Coverage::sized(cfg.n_uavs, cfg.n_terminals, cfg)
    }

    /// The coverage of `terminals` by UAVs at `positions`, with `cfg.coverage_radius` (all
    /// points on the map of `cfg`).
    pub fn of(cfg: &EnvConfig, terminals: &[[f64; 2]], positions: &[[f64; 2]]) -> Self {
        let mut grid = Grid::new(cfg.map_size, cfg.coverage_radius);
        grid.rebuild(terminals);
        let mut c = Coverage::sized(positions.len(), terminals.len(), cfg);
        c.update(terminals, &grid, positions);
        c
    }

    /// Recounts the coverage of `terminals` (indexed by `grid`, whose cells are at least the
    /// coverage radius wide) by UAVs at `positions`; returns the distinct terminals covered.
    pub(super) fn update(
        &mut self,
        terminals: &[[f64; 2]],
        grid: &Grid,
        positions: &[[f64; 2]],
    ) -> usize {
        let n = self.start.len() - 1;
        assert_eq!(positions.len(), n, "one position per UAV of the coverage");
        self.counts.iter_mut().for_each(|c| *c = 0);
        let (mut total, mut end) = (0, 0);
        for (i, &p) in positions.iter().enumerate() {
            self.start[i] = end as u32;
            let (r2, counts) = (self.radius2, &mut self.counts);
            // Branch-free, like the list itself: the count of a terminal outside the radius
            // grows by 0.
            end = keep_within(grid.near_rows(p), &mut self.list, end, |k| {
                let inside = dist2(p, terminals[k]) <= r2;
                total += usize::from(inside & (counts[k] == 0));
                counts[k] += u32::from(inside);
                (inside, k as u32)
            });
        }
        self.start[n] = end as u32;
        self.covered = total;
        total
    }

    /// Per terminal, how many UAVs cover it.
    pub fn counts(&self) -> &[u32] {
        &self.counts
    }

    /// Distinct terminals covered by any UAV.
    pub fn covered(&self) -> usize {
        self.covered
    }

    /// The terminals UAV `i` covers.
    pub fn of_uav(&self, i: usize) -> &[u32] {
        &self.list[self.start[i] as usize..self.start[i + 1] as usize]
    }

    /// How many terminals UAV `i` covers that no other UAV covers.
    pub fn exclusive(&self, i: usize) -> usize {
        self.of_uav(i)
            .iter()
            .filter(|&&k| self.counts[k as usize] == 1)
            .count()
    }

    /// Counts the distinct terminals covered by each component of `graph`, for
    /// [`Coverage::component_total`].
    pub(super) fn count_by_component(&mut self, graph: &CommGraph) {
        self.comp_total.clear();
        self.stamp.iter_mut().for_each(|s| *s = u32::MAX);
        let mut at = 0;
        for (c, &size) in graph.component_sizes().iter().enumerate() {
            let mut t = 0;
            for &i in &graph.members_by_component()[at..at + size as usize] {
                let (start, end) = (self.start[i as usize], self.start[i as usize + 1]);
                for &k in &self.list[start as usize..end as usize] {
                    if self.stamp[k as usize] != c as u32 {
                        self.stamp[k as usize] = c as u32;
                        t += 1;
                    }
                }
            }
            self.comp_total.push(t);
            at += size as usize;
        }
    }

    /// Distinct terminals covered by component `c` at the last [`Coverage::count_by_component`].
    pub(super) fn component_total(&self, c: usize) -> u32 {
        self.comp_total[c]
    }
}
