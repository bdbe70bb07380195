//! The communication graph (paper §3.2.1, §4.2): UAVs i and j are linked iff their distance is at
//! most the comm range. Its connected components drive connectivity preservation (docs/scenario.md
//! §1.5) and the component-average group reward; its adjacency A and D^-1/2 A D^-1/2 feed the graph
//! aggregator.

use super::config::EnvConfig;
use super::grid::keep_within;
use super::{Grid, dist2};

/// The neighbour lists of many swarms' UAVs, one row per UAV, in compressed rows: row `r`'s
/// neighbours (ids within its swarm, without itself) are `nbrs[start[r]..start[r + 1]]`. The
/// sparse form of the adjacency (docs/scenario.md §1.6), whose size grows with the links, not
/// with `n^2`; [`CommGraph::append_lists`] appends one swarm's rows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Neighbors {
    /// Row offsets into `nbrs`: one more than the rows, starting at 0.
    pub start: Vec<u32>,
    /// Neighbour ids, row after row.
    pub nbrs: Vec<u32>,
}

impl Default for Neighbors {
    fn default() -> Self {
        Neighbors {
            start: vec![0],
            nbrs: Vec::new(),
        }
    }
}

impl Neighbors {
    /// Removes every row (keeps the capacity).
    pub fn clear(&mut self) {
        self.start.truncate(1);
        self.nbrs.clear();
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.start.len() - 1
    }

    /// Appends rows `rows` of `other`, in order.
    pub fn extend_rows(&mut self, other: &Neighbors, rows: std::ops::Range<usize>) {
        let (a, b) = (other.start[rows.start], other.start[rows.end]);
        let base = self.nbrs.len() as u32;
        self.nbrs
            .extend_from_slice(&other.nbrs[a as usize..b as usize]);
        self.start.extend(
            other.start[rows.start + 1..=rows.end]
                .iter()
                .map(|&s| s - a + base),
        );
    }
}

/// Neighbour lists of a swarm (compressed rows, without self loops, in a fixed order) and its
/// connected components, numbered in order of their lowest member id.
///
/// [`CommGraph::of`] builds the graph of any positions; a [`Scenario`](super::Scenario) keeps
/// one and rebuilds it in place after every move, allocating only when a neighbour list
/// outgrows its largest size so far.
#[derive(Debug, Clone)]
pub struct CommGraph {
    range2: f64,
    grid: Grid,
    nbr_start: Vec<u32>,
    /// The neighbour lists, row after row, up to `nbr_start[n]`; scratch beyond.
    nbrs: Vec<u32>,
    comp: Vec<u32>,
    comp_size: Vec<u32>,
    /// The UAVs grouped by component, in component order (the breadth-first queue).
    members: Vec<u32>,
    largest: u32,
}

impl CommGraph {
    /// An empty graph sized for the swarm of `cfg`; [`CommGraph::rebuild`] fills it.
    pub(super) fn new(cfg: &EnvConfig) -> Self {
        CommGraph::sized(cfg.n_uavs, cfg)
    }

    fn sized(n: usize, cfg: &EnvConfig) -> Self {
        CommGraph {
            range2: cfg.comm_range * cfg.comm_range,
            grid: Grid::new(cfg.map_size, cfg.comm_range),
            nbr_start: vec![0; n + 1],
            nbrs: Vec::with_capacity(8 * n),
            comp: vec![0; n],
            comp_size: Vec::with_capacity(n),
            members: vec![0; n],
            largest: 0,
        }
    }

    /// The graph of UAVs at `positions` (on the map of `cfg`) with links up to `cfg.comm_range`.
    pub fn of(cfg: &EnvConfig, positions: &[[f64; 2]]) -> Self {
        let mut g = CommGraph::sized(positions.len(), cfg);
        g.rebuild(positions);
        g
    }

    /// Rebuilds links and components for `pos` (one position per UAV of the graph).
    pub(super) fn rebuild(&mut self, pos: &[[f64; 2]]) {
        self.link(pos);
        self.find_components();
    }

    fn link(&mut self, pos: &[[f64; 2]]) {
        let n = self.comp.len();
        assert_eq!(pos.len(), n, "one position per UAV of the graph");
        self.grid.rebuild(pos);
        // `nbrs` is scratch past `nbr_start[n]` (see `keep_within`).
        let mut end = 0;
        for (i, &p) in pos.iter().enumerate() {
            self.nbr_start[i] = end as u32;
            let r2 = self.range2;
            end = keep_within(self.grid.near_rows(p), &mut self.nbrs, end, |j| {
                ((j != i) & (dist2(p, pos[j]) <= r2), j as u32)
            });
        }
        self.nbr_start[n] = end as u32;
    }

    /// Components by breadth-first search from the lowest unvisited id, and the largest one.
    fn find_components(&mut self) {
        let n = self.comp.len();
        self.comp_size.clear();
        // Local slices, so that the loop keeps their addresses in registers rather than
        // reloading them from `self` after every store.
        let (comp, members) = (&mut self.comp[..], &mut self.members[..]);
        let (nbr_start, nbrs) = (&self.nbr_start[..], &self.nbrs[..]);
        comp.fill(u32::MAX);
        let mut filled = 0;
        for root in 0..n {
            if comp[root] != u32::MAX {
                continue;
            }
            let c = self.comp_size.len() as u32;
            let first = filled;
            comp[root] = c;
            members[filled] = root as u32;
            filled += 1;
            let mut next = first;
            while next < filled {
                let i = members[next] as usize;
                next += 1;
                for &j in &nbrs[nbr_start[i] as usize..nbr_start[i + 1] as usize] {
                    if comp[j as usize] == u32::MAX {
                        comp[j as usize] = c;
                        members[filled] = j;
                        filled += 1;
                    }
                }
            }
            self.comp_size.push((filled - first) as u32);
        }
        // Ties go to the lowest component number, i.e. the component of the lowest id.
        let mut best = 0;
        for (c, &s) in self.comp_size.iter().enumerate() {
            if s > self.comp_size[best] {
                best = c;
            }
        }
        self.largest = best as u32;
    }

    /// UAVs linked to UAV `i` (excluding itself), in a fixed order.
    pub fn neighbors(&self, i: usize) -> &[u32] {
        &self.nbrs[self.nbr_start[i] as usize..self.nbr_start[i + 1] as usize]
    }

    /// Appends the swarm's neighbour lists to `out`, one row per UAV by id.
    pub fn append_lists(&self, out: &mut Neighbors) {
        let base = out.nbrs.len() as u32;
        let n = self.comp.len();
        out.nbrs
            .extend_from_slice(&self.nbrs[..self.nbr_start[n] as usize]);
        out.start
            .extend(self.nbr_start[1..].iter().map(|&s| s + base));
    }

    /// Every link once, as `(i, j)` with `i < j`, by increasing `i`.
    pub fn links(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        (0..self.comp.len()).flat_map(move |i| {
            self.neighbors(i)
                .iter()
                .map(|&j| j as usize)
                .filter(move |&j| j > i)
                .map(move |j| (i, j))
        })
    }

    /// Connected component of each UAV, numbered in order of their lowest member id.
    pub fn components(&self) -> &[u32] {
        &self.comp
    }

    /// Size of each component, by component number.
    pub(super) fn component_sizes(&self) -> &[u32] {
        &self.comp_size
    }

    /// The UAVs grouped by component, in component order (sizes from
    /// [`CommGraph::component_sizes`]).
    pub(super) fn members_by_component(&self) -> &[u32] {
        &self.members
    }

    /// Whether UAV `i` belongs to the largest component (ties: the component of the lowest id).
    pub(super) fn in_largest(&self, i: usize) -> bool {
        self.comp[i] == self.largest
    }

    /// Whether a UAV of another component than `c` lies within comm range of `p`, the graph's
    /// UAVs being at `pos` (the positions it was last built from).
    pub(super) fn links_other_component(&self, pos: &[[f64; 2]], p: [f64; 2], c: u32) -> bool {
        let mut found = false;
        self.grid.for_each_near(p, |j| {
            found |= self.comp[j] != c && dist2(p, pos[j]) <= self.range2;
        });
        found
    }

    /// Whether the graph is connected.
    pub fn is_connected(&self) -> bool {
        self.comp_size.len() == 1
    }

    /// Writes the adjacency matrix A (n x n, row-major): A_ij = 1 iff distance <= comm range,
    /// A_ii = 1 (§3.2.1).
    pub fn write_adjacency(&self, out: &mut [f32]) {
        let n = self.comp.len();
        assert_eq!(out.len(), n * n, "adjacency buffer must hold n * n values");
        out.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..n {
            out[i * n + i] = 1.0;
            for &j in self.neighbors(i) {
                out[i * n + j as usize] = 1.0;
            }
        }
    }

    /// Writes D^-1/2 A D^-1/2 (n x n, row-major), D_ii = sum_j A_ij with the self loop (§3.2.1).
    pub fn write_normalized_adjacency(&self, out: &mut [f64]) {
        let n = self.comp.len();
        assert_eq!(out.len(), n * n, "adjacency buffer must hold n * n values");
        let inv_sqrt_deg = |i: usize| 1.0 / ((self.neighbors(i).len() + 1) as f64).sqrt();
        out.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..n {
            let di = inv_sqrt_deg(i);
            out[i * n + i] = di * di;
            for &j in self.neighbors(i) {
                out[i * n + j as usize] = di * inv_sqrt_deg(j as usize);
            }
        }
    }
}
