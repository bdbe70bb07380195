//! Coverage (paper §3.1.3): a UAV covers the terminals within the coverage radius (inclusive).
//! Per terminal the number of covering UAVs, per UAV the terminals it covers; from them the
//! counts `n_i` of the reward, the distinct total, and the distinct total per component.

use super::comm_graph::CommGraph;
use super::config::EnvConfig;
use super::grid::{candidates, make_room};
use super::observation::key;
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
    /// The squared sensing radius (docs/scenario.md §1.6), or `None` when not recorded.
    sense2: Option<f64>,
    /// Per UAV, the [`key`]s of the terminals within the sensing radius, for the observation
    /// (compressed rows; `sensed` is scratch past `sensed_start[n]`). Recorded here because
    /// the sensing and the coverage test the same candidates of the same grid block from the
    /// same positions: one pass and one distance per candidate serve both.
    sensed_start: Vec<u32>,
    sensed: Vec<u128>,
}

impl Coverage {
    /// Empty coverage sized for `n` UAVs over `m` terminals.
    fn sized(n: usize, m: usize, cfg: &EnvConfig, sense: bool) -> Self {
        Coverage {
            sense2: sense.then_some(cfg.sensing_radius * cfg.sensing_radius),
            sensed_start: vec![0; n + 1],
            sensed: Vec::new(),
            radius2: cfg.coverage_radius * cfg.coverage_radius,
            counts: vec![0; m],
            start: vec![0; n + 1],
            list: Vec::with_capacity(8 * n),
            covered: 0,
            comp_total: Vec::with_capacity(n),
            stamp: vec![u32::MAX; m],
        }
    }

    /// Empty coverage for the scenario of `cfg`, recording the sensed terminals too (the
    /// grid of [`Coverage::update`] must then have cells at least the sensing radius wide);
    /// [`Coverage::update`] fills it.
    pub(super) fn new(cfg: &EnvConfig) -> Self {
        Coverage::sized(cfg.n_uavs, cfg.n_terminals, cfg, true)
    }

    /// The coverage of `terminals` by UAVs at `positions`, with `cfg.coverage_radius` (all
    /// points on the map of `cfg`).
    pub fn of(cfg: &EnvConfig, terminals: &[[f64; 2]], positions: &[[f64; 2]]) -> Self {
        let mut grid = Grid::new(cfg.map_size, cfg.coverage_radius);
        grid.rebuild(terminals);
        let mut c = Coverage::sized(positions.len(), terminals.len(), cfg, false);
        c.update(terminals, &grid, positions);
        c
    }

    /// Recounts the coverage of `terminals` (indexed by `grid`, whose cells are at least the
    /// coverage radius wide, and the sensing radius if this coverage records the sensed
    /// terminals) by UAVs at `positions`; returns the distinct terminals covered.
    pub(super) fn update(
        &mut self,
        terminals: &[[f64; 2]],
        grid: &Grid,
        positions: &[[f64; 2]],
    ) -> usize {
        let n = self.start.len() - 1;
        assert_eq!(positions.len(), n, "one position per UAV of the coverage");
        self.counts.iter_mut().for_each(|c| *c = 0);
        // Without a sensing radius, -1: no squared distance is within it.
        let (r2, s2) = (self.radius2, self.sense2.unwrap_or(-1.0));
        let (mut total, mut end, mut sensed_end) = (0, 0, 0);
        for (i, &p) in positions.iter().enumerate() {
            self.start[i] = end as u32;
            self.sensed_start[i] = sensed_end as u32;
            let rows = grid.near_rows(p);
            let c = candidates(rows);
            make_room(&mut self.list, end + c);
            make_room(&mut self.sensed, sensed_end + c);
            let (counts, list, sensed) = (
                &mut self.counts[..],
                &mut self.list[..],
                &mut self.sensed[..],
            );
            // Branch-free (see `keep_within`): every candidate is written, the ends advance by
            // the tests, and the count of a terminal outside the radius grows by 0.
            for row in rows {
                for &k in row {
                    let k = k as usize;
                    let d2 = dist2(p, terminals[k]);
                    let (covers, senses) = (d2 <= r2, d2 <= s2);
                    total += usize::from(covers & (counts[k] == 0));
                    counts[k] += u32::from(covers);
                    list[end] = k as u32;
                    end += usize::from(covers);
                    sensed[sensed_end] = key(d2, k);
                    sensed_end += usize::from(senses);
                }
            }
        }
        self.start[n] = end as u32;
        self.sensed_start[n] = sensed_end as u32;
        self.covered = total;
        total
    }

    /// The [`key`]s of the terminals within the sensing radius of UAV `i` (recorded by a
    /// scenario's coverage only), in grid order.
    pub(super) fn sensed_by(&self, i: usize) -> &[u128] {
        &self.sensed[self.sensed_start[i] as usize..self.sensed_start[i + 1] as usize]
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
