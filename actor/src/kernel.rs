//! The two loops every forward pass is made of, in two implementations that give the same bits:
//! [`Kernel::Portable`] (any target, software fused multiply-add) and [`Kernel::X86Fma`]
//! (x86-64 with AVX2 and FMA, eight outputs per instruction, chosen at run time).
//!
//! Both compute every output as the training library's matrix product does for these sizes: a
//! chain of fused multiply-adds over the inputs in order, starting from zero,
//! `s = fma(W[o, i], x[i], s)` for `i = 0, 1, ...`, then `act(s + b[o])`. Vectorising over the
//! outputs and the samples (never over the inputs) keeps that order, so the SIMD kernel is
//! exact, not merely close.

use crate::blob::Activation;
use crate::math::{fma, tanh_by};

/// Which implementation of the loops an [`crate::Actor`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// Plain Rust on any target: one software fused multiply-add ([`crate::math::fma`]) per
    /// weight.
    Portable,
    /// x86-64 AVX2 + FMA: eight hardware fused multiply-adds per instruction, each weight load
    /// serving up to six samples.
    X86Fma,
}

impl Kernel {
    /// The fastest kernel this CPU runs.
    pub fn detect() -> Kernel {
        if Kernel::X86Fma.is_available() {
            Kernel::X86Fma
        } else {
            Kernel::Portable
        }
    }

    /// Whether this CPU (and operating system) can run the kernel.
    pub fn is_available(self) -> bool {
        match self {
            Kernel::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Kernel::X86Fma => x86::available(),
            #[cfg(not(target_arch = "x86_64"))]
            Kernel::X86Fma => false,
        }
    }

    /// `y = act(W x + b)` for every sample: `xs` holds the samples' inputs one after the other,
    /// `ys` their outputs, `W` (`outputs x inputs`, column-major) and `b` are little-endian `f32`
    /// bytes. The caller guarantees the kernel is available.
    pub(crate) fn dense(
        self,
        w: &[u8],
        b: &[u8],
        xs: &[f32],
        ys: &mut [f32],
        inputs: usize,
        act: Activation,
    ) {
        let outputs = b.len() / 4;
        assert!(
            w.len() == 4 * inputs * outputs
                && inputs > 0
                && outputs > 0
                && xs.len() / inputs == ys.len() / outputs
                && xs.len().is_multiple_of(inputs)
                && ys.len().is_multiple_of(outputs),
            "sbppo-actor: layer tensors or buffers do not match the layer shape"
        );
        match self {
            #[cfg(target_arch = "x86_64")]
            Kernel::X86Fma => x86::dense(w, b, xs, ys, inputs, outputs, act),
            // Off x86-64 `X86Fma` is never available, so never chosen.
            _ => {
                for (x, y) in xs.chunks_exact(inputs).zip(ys.chunks_exact_mut(outputs)) {
                    dense_portable(w, x, y);
                }
                bias_act(ys, b, act, fma);
            }
        }
    }

    /// `y = fma(x, a, y)` element-wise (one step of the aggregator's sum over neighbours).
    pub(crate) fn axpy(self, y: &mut [f32], x: &[f32], a: f32) {
        assert_eq!(x.len(), y.len(), "sbppo-actor: axpy lengths differ");
        match self {
            #[cfg(target_arch = "x86_64")]
            Kernel::X86Fma => x86::axpy(y, x, a),
            _ => y.iter_mut().zip(x).for_each(|(y, &x)| *y = fma(x, a, *y)),
        }
    }
}

/// `y = W x` for one sample, as fused multiply-add chains over the inputs in order.
fn dense_portable(w: &[u8], x: &[f32], y: &mut [f32]) {
    y.fill(0.0);
    for (col, &xk) in w.chunks_exact(4 * y.len()).zip(x) {
        for (v, wb) in y.iter_mut().zip(col.as_chunks::<4>().0) {
            *v = fma(f32::from_le_bytes(*wb), xk, *v);
        }
    }
}

/// `y = act(y + b)` for every sample in `ys`, the tanh's fused multiply-adds by `fma` (a
/// correctly rounded one: software or the CPU's). Plain IEEE arithmetic otherwise (Rust never
/// fuses it), so the bits are the same at any vector width the compiler picks.
#[inline(always)]
fn bias_act(ys: &mut [f32], b: &[u8], act: Activation, fma: impl Fn(f32, f32, f32) -> f32) {
    let bias = b.as_chunks::<4>().0;
    for y in ys.chunks_exact_mut(bias.len()) {
        for (v, b) in y.iter_mut().zip(bias) {
            let z = *v + f32::from_le_bytes(*b);
            *v = match act {
                Activation::Identity => z,
                Activation::Tanh => tanh_by(z, &fma),
            };
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use crate::blob::Activation;
    use core::arch::x86_64::*;

    /// AVX2 and FMA, with the OS saving the 256-bit registers: CPUID leaf 1 (FMA, OSXSAVE,
    /// AVX), XCR0 (SSE and AVX state enabled), leaf 7 (AVX2). `std`'s feature detection does
    /// the same; `core` has none.
    pub(super) fn available() -> bool {
        if cfg!(all(target_feature = "avx2", target_feature = "fma")) {
            return true;
        }
        let l1 = __cpuid(1);
        let (fma, osxsave, avx) = (1 << 12, 1 << 27, 1 << 28);
        if l1.ecx & (fma | osxsave | avx) != fma | osxsave | avx {
            return false;
        }
        // SAFETY: OSXSAVE is set, so XGETBV is enabled.
        if unsafe { xcr0() } & 0b110 != 0b110 || __cpuid(0).eax < 7 {
            return false;
        }
        __cpuid_count(7, 0).ebx & (1 << 5) != 0
    }

    #[target_feature(enable = "xsave")]
    unsafe fn xcr0() -> u64 {
        // SAFETY: the caller checked OSXSAVE.
        unsafe { _xgetbv(0) }
    }

    #[inline]
    #[target_feature(enable = "fma")]
    fn fma1(a: f32, b: f32, c: f32) -> f32 {
        _mm_cvtss_f32(_mm_fmadd_ss(_mm_set_ss(a), _mm_set_ss(b), _mm_set_ss(c)))
    }

    pub(super) fn dense(
        w: &[u8],
        b: &[u8],
        xs: &[f32],
        ys: &mut [f32],
        inputs: usize,
        outputs: usize,
        act: Activation,
    ) {
        // SAFETY: only reached through `Kernel::X86Fma`, which an `Actor` takes only after
        // `available()` said yes.
        unsafe {
            dense_fma(w, xs, ys, inputs, outputs);
            bias_act(ys, b, act);
        }
    }

    /// [`super::bias_act`] compiled for AVX2 (eight lanes), the tanh in FMA instructions.
    #[target_feature(enable = "avx2,fma")]
    fn bias_act(ys: &mut [f32], b: &[u8], act: Activation) {
        // A closure inside this function has its target features, FMA among them.
        super::bias_act(ys, b, act, |a, b, c| fma1(a, b, c))
    }

    pub(super) fn axpy(y: &mut [f32], x: &[f32], a: f32) {
        // SAFETY: as for `dense`.
        unsafe { axpy_fma(y, x, a) }
    }

    /// Samples in groups of up to six, each group through [`block`] with as many row vectors
    /// per tile as keep eight to twelve accumulators in flight (enough to hide the FMA
    /// latency, few enough for the 16 AVX registers).
    #[target_feature(enable = "avx2,fma")]
    fn dense_fma(w: &[u8], xs: &[f32], ys: &mut [f32], inputs: usize, outputs: usize) {
        // Every load reads `f32` index `k outputs + r + 0..8` of `w` with `k < inputs` and
        // `r + 8 <= outputs` (or fewer lanes, masked): inside `w`, checked here once.
        assert!(w.len() >= 4 * inputs * outputs);
        let wp = w.as_ptr().cast::<f32>();
        for (x, y) in xs.chunks(6 * inputs).zip(ys.chunks_mut(6 * outputs)) {
            match y.len() / outputs {
                6 => block::<6, 2>(wp, x, y, inputs, outputs),
                5 => block::<5, 2>(wp, x, y, inputs, outputs),
                4 => block::<4, 2>(wp, x, y, inputs, outputs),
                3 => block::<3, 4>(wp, x, y, inputs, outputs),
                2 => block::<2, 4>(wp, x, y, inputs, outputs),
                _ => block::<1, 8>(wp, x, y, inputs, outputs),
            }
        }
    }

    /// `S` samples at once: rows in tiles of `8 V`, then of 8, then a masked tile of the last
    /// 1..7 rows. Each weight load feeds `S` samples, which keeps the loop off the cache
    /// bandwidth.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn block<const S: usize, const V: usize>(
        wp: *const f32,
        xs: &[f32],
        ys: &mut [f32],
        inputs: usize,
        rows: usize,
    ) {
        let x: [&[f32]; S] = core::array::from_fn(|s| &xs[s * inputs..(s + 1) * inputs]);
        let mut r = 0;
        while r + 8 * V <= rows {
            tile::<S, V>(wp, &x, ys, r, rows, None);
            r += 8 * V;
        }
        while r + 8 <= rows {
            tile::<S, 1>(wp, &x, ys, r, rows, None);
            r += 8;
        }
        if r < rows {
            let live = _mm256_set1_epi32((rows - r) as i32);
            let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
            tile::<S, 1>(wp, &x, ys, r, rows, Some(_mm256_cmpgt_epi32(live, lanes)));
        }
    }

    /// Rows `r..r + 8 V` (or the lanes of `mask`, for `V = 1`) of the `S` samples: one
    /// accumulator per vector and sample, over all inputs in order.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn tile<const S: usize, const V: usize>(
        wp: *const f32,
        x: &[&[f32]; S],
        ys: &mut [f32],
        r: usize,
        rows: usize,
        mask: Option<__m256i>,
    ) {
        let mut acc = [[_mm256_setzero_ps(); V]; S];
        for k in 0..x[0].len() {
            let wv: [__m256; V] = core::array::from_fn(|v| {
                let p = wp.wrapping_add(k * rows + r + 8 * v);
                // SAFETY: in bounds of `w` (see `dense_fma`); masked lanes are not read;
                // neither load needs alignment, and x86-64 is little-endian, so the bytes are
                // the stored `f32`s.
                unsafe {
                    match mask {
                        Some(m) => _mm256_maskload_ps(p, m),
                        None => _mm256_loadu_ps(p),
                    }
                }
            });
            for (a, xs) in acc.iter_mut().zip(x) {
                let xv = _mm256_set1_ps(xs[k]);
                for (a, w) in a.iter_mut().zip(&wv) {
                    *a = _mm256_fmadd_ps(*w, xv, *a);
                }
            }
        }
        for (s, a) in acc.iter().enumerate() {
            let out = &mut ys[s * rows + r..(s + 1) * rows];
            for (v, a) in a.iter().enumerate() {
                // SAFETY: without a mask `out` holds at least `8 V` floats (`r + 8 V <= rows`);
                // with one, the unmasked lanes are its `rows - r` floats.
                unsafe {
                    let p = out.as_mut_ptr().add(8 * v);
                    match mask {
                        Some(m) => _mm256_maskstore_ps(p, m, *a),
                        None => _mm256_storeu_ps(p, *a),
                    }
                }
            }
        }
    }

    #[target_feature(enable = "avx2,fma")]
    fn axpy_fma(y: &mut [f32], x: &[f32], a: f32) {
        let av = _mm256_set1_ps(a);
        let (ys, yt) = y.as_chunks_mut::<8>();
        let (xs, xt) = x.as_chunks::<8>();
        for (yc, xc) in ys.iter_mut().zip(xs) {
            // SAFETY: both chunks hold eight floats.
            unsafe {
                let r = _mm256_fmadd_ps(
                    _mm256_loadu_ps(xc.as_ptr()),
                    av,
                    _mm256_loadu_ps(yc.as_ptr()),
                );
                _mm256_storeu_ps(yc.as_mut_ptr(), r);
            }
        }
        for (yv, &xv) in yt.iter_mut().zip(xt) {
            *yv = fma1(xv, a, *yv);
        }
    }
}
