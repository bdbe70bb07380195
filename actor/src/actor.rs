//! The policy of a validated blob, acting for one UAV or for the whole swarm into buffers the
//! caller provides.

use core::fmt;
use core::ops::Range;

use crate::blob::{self, BlobError, Header, TRAILER};
use crate::kernel::Kernel;
use crate::math::{argmax, sqrt};

/// Degrees whose `1 / sqrt(d)` an [`Actor`] keeps precomputed; larger ones are computed when
/// needed (off x86-64 the square root is the portable one, which costs about as much as a
/// hundred multiply-adds).
const DEGREE_TABLE: usize = 65;

/// What a UAV hears from one neighbour in the second radio exchange of a step (graph
/// architectures): the neighbour's id, its degree (1 + the number of UAVs it is linked to), and
/// its encoding `h` ([`Actor::encode`] of its observation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbour<'h> {
    /// The neighbour's id, `0..n`.
    pub id: usize,
    /// Its degree with the self loop, `2..=n` (it is linked at least to the receiver).
    pub degree: usize,
    /// Its encoding, [`Header::hidden`] values.
    pub h: &'h [f32],
}

/// Why an [`Actor`] refused to act.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActError {
    /// A slice has the wrong length (for a scratch buffer: is too short).
    Length {
        /// Which argument.
        what: &'static str,
        /// Values needed.
        expected: usize,
        /// Values given.
        found: usize,
    },
    /// An adjacency entry is not 0 or 1, or a diagonal entry is not 1.
    Adjacency {
        /// Its row.
        row: usize,
        /// Its column.
        col: usize,
    },
    /// The acting UAV's id is not below `n`.
    Id {
        /// The id.
        id: usize,
    },
    /// A neighbour's id is not below `n`, is the receiver's own, or repeats; or its degree is
    /// outside `2..=n`.
    Neighbour {
        /// The id.
        id: usize,
    },
    /// The kernel asked for does not run on this CPU.
    KernelUnavailable,
}

impl fmt::Display for ActError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ActError::Length {
                what,
                expected,
                found,
            } => write!(f, "`{what}` holds {found} values, needs {expected}"),
            ActError::Adjacency { row, col } => write!(
                f,
                "adjacency entry ({row}, {col}) is not 0 or 1 (or a diagonal entry is not 1)"
            ),
            ActError::Id { id } => write!(f, "UAV id {id} is not below the agent count"),
            ActError::Neighbour { id } => write!(
                f,
                "neighbour {id}: id out of range, the receiver's own or repeated, or degree outside 2..=n"
            ),
            ActError::KernelUnavailable => write!(f, "this CPU cannot run the kernel asked for"),
        }
    }
}

impl core::error::Error for ActError {}

fn check_len(what: &'static str, found: usize, expected: usize) -> Result<(), ActError> {
    if found == expected {
        Ok(())
    } else {
        Err(ActError::Length {
            what,
            expected,
            found,
        })
    }
}

fn check_scratch(found: usize, expected: usize) -> Result<(), ActError> {
    if found >= expected {
        Ok(())
    } else {
        Err(ActError::Length {
            what: "scratch",
            expected,
            found,
        })
    }
}

/// A trained actor, borrowed from its blob: validated once by [`Actor::new`], then every call
/// reads only the blob and the caller's buffers, and allocates nothing.
///
/// On a CPU with FMA (where the training library's products are fused too) the logits of every
/// call equal the library's forward pass on the same inputs bit for bit, whichever [`Kernel`]
/// runs; see the crate documentation for why.
#[derive(Debug, Clone)]
pub struct Actor<'a> {
    header: Header,
    data: &'a [u8],
    inv_sqrt_degree: [f64; DEGREE_TABLE],
    kernel: Kernel,
}

impl<'a> Actor<'a> {
    /// Validates `blob` (framing, checksum, every header field, layer shapes and offsets, every
    /// value finite) and keeps a reference to it. The blob needs no particular alignment. The
    /// fastest [`Kernel`] this CPU runs is chosen.
    ///
    /// # Errors
    /// The first fault found, as a [`BlobError`].
    pub fn new(blob: &'a [u8]) -> Result<Self, BlobError> {
        let header = blob::parse(blob)?;
        let data = &blob[header.header_len..header.blob_len() - TRAILER];
        let mut inv_sqrt_degree = [0.0; DEGREE_TABLE];
        for (d, v) in inv_sqrt_degree.iter_mut().enumerate().skip(1) {
            *v = 1.0 / sqrt(d as f64);
        }
        Ok(Actor {
            header,
            data,
            inv_sqrt_degree,
            kernel: Kernel::detect(),
        })
    }

    /// What the blob describes.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// The kernel in use.
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// Switches to another kernel (both give the same bits; [`Kernel::Portable`] is slower).
    ///
    /// # Errors
    /// [`ActError::KernelUnavailable`] if this CPU cannot run it.
    pub fn set_kernel(&mut self, kernel: Kernel) -> Result<(), ActError> {
        if !kernel.is_available() {
            return Err(ActError::KernelUnavailable);
        }
        self.kernel = kernel;
        Ok(())
    }

    /// The acceleration vector `action` commands (see [`crate::obs::Accel::of`]).
    pub fn acceleration(&self, action: usize) -> Option<[f64; 2]> {
        self.header.accel.of(action)
    }

    /// `f32` values of scratch that [`Actor::encode`] and [`Actor::act`] need: one mixed
    /// encoding and two layer buffers.
    pub fn scratch_len(&self) -> usize {
        self.header.hidden() + 2 * self.header.max_width()
    }

    /// `f32` values of scratch that [`Actor::swarm_step`] needs: every agent's encoding and
    /// mixed encoding, two layer buffers per agent (the layers run on all agents at once, so
    /// that each weight is read once per group of agents, not once per agent), the degrees.
    pub fn swarm_scratch_len(&self) -> usize {
        let h = &self.header;
        h.n_agents() * (2 * h.hidden() + 2 * h.max_width() + 1)
    }

    /// Writes the encoding `h` of one observation (the first [`Header::encoder_layers`]
    /// layers): what a UAV broadcasts to its neighbours for the graph architectures.
    ///
    /// # Errors
    /// [`ActError::Length`] unless `obs` holds `obs_dim` values, `h` [`Header::hidden`] and
    /// `scratch` at least [`Actor::scratch_len`].
    pub fn encode(&self, obs: &[f32], h: &mut [f32], scratch: &mut [f32]) -> Result<(), ActError> {
        check_len("obs", obs.len(), self.header.obs_dim())?;
        check_len("h", h.len(), self.header.hidden())?;
        check_scratch(scratch.len(), self.scratch_len())?;
        self.run(0..self.header.encoder_layers, obs, h, scratch);
        Ok(())
    }

    /// The logits and the greedy action of UAV `id` from its encoding `h` and the messages of
    /// its neighbours: the UAV's degree is `1 + neighbours.len()`, the messages may come in any
    /// order. For the `mlp-*` architectures the neighbours are not used (pass `&[]`).
    ///
    /// # Errors
    /// [`ActError::Id`], [`ActError::Neighbour`] for an invalid message, [`ActError::Length`]
    /// for a slice of the wrong length.
    pub fn act(
        &self,
        id: usize,
        h: &[f32],
        neighbours: &[Neighbour<'_>],
        scratch: &mut [f32],
        logits: &mut [f32],
    ) -> Result<usize, ActError> {
        let hd = &self.header;
        let n = hd.n_agents();
        if id >= n {
            return Err(ActError::Id { id });
        }
        check_len("h", h.len(), hd.hidden())?;
        check_len("logits", logits.len(), hd.n_actions())?;
        check_scratch(scratch.len(), self.scratch_len())?;
        let (m, rest) = scratch.split_at_mut(hd.hidden());
        if !hd.uses_graph() {
            return Ok(self.head(h, rest, logits));
        }
        for (k, nb) in neighbours.iter().enumerate() {
            if nb.id >= n
                || nb.id == id
                || !(2..=n).contains(&nb.degree)
                || neighbours[..k].iter().any(|o| o.id == nb.id)
            {
                return Err(ActError::Neighbour { id: nb.id });
            }
            check_len("neighbour h", nb.h.len(), hd.hidden())?;
        }
        let degree = neighbours.len() + 1;
        m.fill(0.0);
        // The library sums over the agents in id order, the receiver at its own place; the
        // messages are taken by repeated minimum, O(degree^2), so any arrival order works.
        let mut last: Option<usize> = None;
        loop {
            let next = neighbours
                .iter()
                .filter(|nb| last.is_none_or(|l| nb.id > l))
                .min_by_key(|nb| nb.id);
            let own_turn = last.is_none_or(|l| id > l) && next.is_none_or(|nb| id < nb.id);
            let (j, hj, dj) = match next {
                _ if own_turn => (id, h, degree),
                Some(nb) => (nb.id, nb.h, nb.degree),
                None => break,
            };
            self.kernel
                .axpy(m, hj, self.mix_weight(j == id, degree, dj));
            last = Some(j);
        }
        Ok(self.head(m, rest, logits))
    }

    /// One step of the whole swarm, as the training library's forward does it: `obs` holds the
    /// `n` observations one after the other, `adj` the `n x n` row-major adjacency (0/1, unit
    /// diagonal; ignored, and may be empty, for the `mlp-*` architectures). Writes `n_actions`
    /// logits per agent into `logits` and the greedy action of each into `actions`.
    ///
    /// # Errors
    /// [`ActError::Length`] for a slice of the wrong length, [`ActError::Adjacency`] for an
    /// entry that is not 0 or 1 or a diagonal that is not 1.
    pub fn swarm_step(
        &self,
        obs: &[f32],
        adj: &[f32],
        scratch: &mut [f32],
        logits: &mut [f32],
        actions: &mut [usize],
    ) -> Result<(), ActError> {
        let hd = &self.header;
        let (n, d, hid, k) = (hd.n_agents(), hd.obs_dim(), hd.hidden(), hd.n_actions());
        check_len("obs", obs.len(), n * d)?;
        check_len("logits", logits.len(), n * k)?;
        check_len("actions", actions.len(), n)?;
        check_scratch(scratch.len(), self.swarm_scratch_len())?;
        let graph = hd.uses_graph();
        if graph {
            check_len("adj", adj.len(), n * n)?;
        }
        let (hs, rest) = scratch.split_at_mut(n * hid);
        let (ms, rest) = rest.split_at_mut(n * hid);
        let (pp, rest) = rest.split_at_mut(2 * n * hd.max_width());
        let degrees = &mut rest[..n];
        if graph {
            for (i, (row, deg)) in adj.chunks_exact(n).zip(degrees.iter_mut()).enumerate() {
                for (j, &a) in row.iter().enumerate() {
                    if !(a == 1.0 || (a == 0.0 && i != j)) {
                        return Err(ActError::Adjacency { row: i, col: j });
                    }
                }
                // A count of at most 4096: exact in f32.
                *deg = row.iter().filter(|&&a| a == 1.0).count() as f32;
            }
        }
        self.run(0..hd.encoder_layers, obs, hs, pp);
        let head_in: &[f32] = if graph {
            for (i, m) in ms.chunks_exact_mut(hid).enumerate() {
                m.fill(0.0);
                let di = degrees[i] as usize;
                let row = &adj[i * n..(i + 1) * n];
                for (j, (hj, &a)) in hs.chunks_exact(hid).zip(row).enumerate() {
                    if a == 1.0 {
                        let w = self.mix_weight(i == j, di, degrees[j] as usize);
                        self.kernel.axpy(m, hj, w);
                    }
                }
            }
            ms
        } else {
            hs
        };
        self.run(hd.encoder_layers..hd.layers().len(), head_in, logits, pp);
        for (l, a) in logits.chunks_exact(k).zip(actions.iter_mut()) {
            *a = argmax(l);
        }
        Ok(())
    }

    /// `P_ij` of the aggregator for a linked pair (or `i == j`), computed as the library does:
    /// in `f64`, `diag + (1 - alpha) / sqrt(d_i) / sqrt(d_j)` as
    /// `diag + ((1 - alpha) inv_i) inv_j`, then rounded to `f32`.
    fn mix_weight(&self, same: bool, di: usize, dj: usize) -> f32 {
        let alpha = self.header.alpha;
        let diag = if same { alpha } else { 0.0 };
        (diag + (1.0 - alpha) * self.inv_sqrt(di) * self.inv_sqrt(dj)) as f32
    }

    fn inv_sqrt(&self, d: usize) -> f64 {
        match self.inv_sqrt_degree.get(d) {
            Some(&v) => v,
            None => 1.0 / sqrt(d as f64),
        }
    }

    /// The head layers on an encoding, then the greedy action.
    fn head(&self, h: &[f32], pp: &mut [f32], logits: &mut [f32]) -> usize {
        let layers = self.header.encoder_layers..self.header.layers().len();
        self.run(layers, h, logits, pp);
        argmax(logits)
    }

    /// Little-endian bytes of `len` values at `offset` (both in `f32` values) of the data.
    fn tensor(&self, offset: usize, len: usize) -> &'a [u8] {
        &self.data[4 * offset..4 * (offset + len)]
    }

    /// Layers `range` from the samples `xs` into `ys` (any number of samples, one after the
    /// other), the intermediate outputs alternating between the two halves of `pp` (each
    /// [`Header::max_width`] values per sample).
    fn run(&self, range: Range<usize>, xs: &[f32], ys: &mut [f32], pp: &mut [f32]) {
        let layers = &self.header.layers()[range];
        let (Some(first), Some(end)) = (layers.first(), layers.last()) else {
            return;
        };
        let samples = xs.len() / first.shape.inputs;
        let half = samples * self.header.max_width();
        let (ping, pong) = pp[..2 * half].split_at_mut(half);
        let last = layers.len() - 1;
        for (s, l) in layers.iter().enumerate() {
            let (i, o) = (l.shape.inputs, l.shape.outputs);
            let (src, dst): (&[f32], &mut [f32]) = if s == 0 {
                (xs, if s == last { &mut *ys } else { &mut *ping })
            } else {
                let (from, to) = if s % 2 == 1 {
                    (&*ping, &mut *pong)
                } else {
                    (&*pong, &mut *ping)
                };
                (from, if s == last { &mut *ys } else { to })
            };
            self.kernel.dense(
                self.tensor(l.weight, i * o),
                self.tensor(l.bias, o),
                &src[..samples * i],
                &mut dst[..samples * o],
                i,
                l.shape.activation,
            );
        }
        debug_assert_eq!(ys.len(), samples * end.shape.outputs);
    }
}
