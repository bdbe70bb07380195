//! Flat parameter and gradient buffers, the named tensor table that describes them, and the
//! global-norm clipping over a set of owners (docs/scenario.md §3).

use std::fmt;
use std::ops::{Deref, DerefMut};

use serde::{Deserialize, Serialize};

use super::kernels::{LANES, sum_lanes, sum_squares};
use super::scalar::Scalar;

/// Which loss branch a parameter belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Owner {
    /// Only the actor loss reaches it (actor encoder / aggregator, actor head).
    Actor,
    /// Only the critic loss reaches it (critic encoder, critic head).
    Critic,
    /// The shared backbone of `mlp-shared` / `gcn-shared`: both losses reach it.
    Shared,
}

impl fmt::Display for Owner {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Owner::Actor => "actor",
            Owner::Critic => "critic",
            Owner::Shared => "shared",
        })
    }
}

/// How a tensor is initialised (docs/scenario.md §2.1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum TensorInit {
    /// Orthogonal (PyTorch's `orthogonal_`), times `gain`.
    Orthogonal {
        /// The gain: sqrt 2 for hidden layers, 0.01 for the actor output, 1 for the critic output.
        gain: f64,
    },
    /// All zeros (biases).
    Zeros,
}

/// One named tensor inside the flat buffers: a `rows x cols` column-major matrix at `offset`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TensorInfo {
    /// A dotted name, e.g. `actor.enc.0.weight` or `shared.agg.enc.1.bias`.
    pub name: String,
    /// Rows (a Linear weight is `out x in`; a bias is `out x 1`).
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// Start of the tensor in the flat buffer.
    pub offset: usize,
    /// The branch it belongs to.
    pub owner: Owner,
    /// How it is initialised.
    pub init: TensorInit,
}

impl TensorInfo {
    /// `rows * cols`.
    pub fn len(&self) -> usize {
        self.rows * self.cols
    }
    /// Whether the tensor has no entries.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The index range of the tensor in the flat buffer.
    pub fn range(&self) -> std::ops::Range<usize> {
        self.offset..self.offset + self.len()
    }
}

/// The table of every tensor of a model, in buffer order (offsets increasing, no gaps).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ParamLayout {
    tensors: Vec<TensorInfo>,
    len: usize,
}

impl ParamLayout {
    /// An empty layout.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends a tensor and returns its index in [`ParamLayout::tensors`].
    ///
    /// # Panics
    /// If the name is already taken.
    pub fn push(
        &mut self,
        name: impl Into<String>,
        rows: usize,
        cols: usize,
        owner: Owner,
        init: TensorInit,
    ) -> usize {
        let name = name.into();
        assert!(
            self.find(&name).is_none(),
            "nn: duplicate tensor name {name}"
        );
        let offset = self.len;
        self.len += rows * cols;
        self.tensors.push(TensorInfo {
            name,
            rows,
            cols,
            offset,
            owner,
            init,
        });
        self.tensors.len() - 1
    }

    /// All tensors, in buffer order.
    pub fn tensors(&self) -> &[TensorInfo] {
        &self.tensors
    }

    /// Total number of scalars.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether there are no parameters.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The tensor called `name`.
    pub fn find(&self, name: &str) -> Option<&TensorInfo> {
        self.tensors.iter().find(|t| t.name == name)
    }

    /// Number of scalars owned by `owner`.
    pub fn count(&self, owner: Owner) -> usize {
        self.tensors
            .iter()
            .filter(|t| t.owner == owner)
            .map(TensorInfo::len)
            .sum()
    }

    /// Whether any tensor is [`Owner::Shared`].
    pub fn has_shared(&self) -> bool {
        self.tensors.iter().any(|t| t.owner == Owner::Shared)
    }

    /// A zero gradient buffer of this layout.
    pub fn zero_grads<T: Scalar>(&self) -> Grads<T> {
        Grads {
            values: vec![T::ZERO; self.len],
        }
    }
}

/// The flat parameter buffer of a model (the layout lives in the [`super::Model`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(bound = "T: Scalar")]
pub struct Params<T> {
    /// Every parameter, in [`ParamLayout`] order.
    pub values: Vec<T>,
}

/// A gradient buffer of the same layout as the [`Params`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(bound = "T: Scalar")]
pub struct Grads<T> {
    /// One gradient per parameter, in [`ParamLayout`] order.
    pub values: Vec<T>,
}

macro_rules! flat_buffer {
    ($ty:ident) => {
        impl<T: Scalar> $ty<T> {
            /// Wraps a flat vector.
            pub fn from_vec(values: Vec<T>) -> Self {
                Self { values }
            }
            /// Converts every entry to another scalar type (f32 <-> f64, for tests).
            pub fn cast<U: Scalar>(&self) -> $ty<U> {
                $ty {
                    values: cast_slice(&self.values),
                }
            }
            /// Sets every entry to zero.
            pub fn zero(&mut self) {
                self.values.fill(T::ZERO);
            }
            /// `self += other`, entry by entry (e.g. summing the two threads' buffers in a
            /// fixed order).
            ///
            /// # Panics
            /// If the lengths differ.
            pub fn add_assign(&mut self, other: &Self) {
                assert_eq!(
                    self.values.len(),
                    other.values.len(),
                    "nn: buffer lengths differ"
                );
                for (a, b) in self.values.iter_mut().zip(&other.values) {
                    *a += *b;
                }
            }
        }
        impl<T> Deref for $ty<T> {
            type Target = [T];
            fn deref(&self) -> &[T] {
                &self.values
            }
        }
        impl<T> DerefMut for $ty<T> {
            fn deref_mut(&mut self) -> &mut [T] {
                &mut self.values
            }
        }
    };
}
flat_buffer!(Params);
flat_buffer!(Grads);

/// Converts a slice to another scalar type (f32 <-> f64).
pub fn cast_slice<T: Scalar, U: Scalar>(xs: &[T]) -> Vec<U> {
    xs.iter().map(|x| U::from_f64(x.to_f64())).collect()
}

/// The global L2 norm of `grads` over the tensors whose owner is in `owners`, accumulated in
/// f64 in 32 lanes: entry `i` of each tensor (in buffer order) is added to lane `i % 32` in
/// turn, and the lanes are summed pairwise at the end. A fixed order, so the result does not
/// depend on the machine's vector width; the lanes are what lets it use that width (one
/// sequential sum waits on every add).
pub fn grad_norm<T: Scalar>(layout: &ParamLayout, grads: &[T], owners: &[Owner]) -> f64 {
    assert_eq!(
        grads.len(),
        layout.len(),
        "nn: gradient buffer does not match the layout"
    );
    let mut acc = [0.0f64; LANES];
    for t in layout
        .tensors()
        .iter()
        .filter(|t| owners.contains(&t.owner))
    {
        sum_squares(&grads[t.range()], &mut acc);
    }
    sum_lanes(acc).sqrt()
}

/// The factor [`clip_grad_norm`] scales by for a gradient of norm `norm`: `max_norm / (norm +
/// 1e-6)` where that is below 1, `None` where the clip does not bind.
pub fn clip_factor(norm: f64, max_norm: f64) -> Option<f64> {
    let coef = max_norm / (norm + 1e-6);
    (coef < 1.0).then_some(coef)
}

/// Clips `grads` over the tensors of `owners` to global norm `max_norm`, as PyTorch's
/// `clip_grad_norm_` does: with `n` the norm, the tensors are scaled by `max_norm / (n + 1e-6)`
/// when that factor is below 1. Returns the norm before clipping. Entries of other owners are
/// left as they are.
pub fn clip_grad_norm<T: Scalar>(
    layout: &ParamLayout,
    grads: &mut [T],
    owners: &[Owner],
    max_norm: f64,
) -> f64 {
    let norm = grad_norm(layout, grads, owners);
    if let Some(coef) = clip_factor(norm, max_norm) {
        let c = T::from_f64(coef);
        for t in layout
            .tensors()
            .iter()
            .filter(|t| owners.contains(&t.owner))
        {
            for g in &mut grads[t.range()] {
                *g *= c;
            }
        }
    }
    norm
}
