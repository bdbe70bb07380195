//! The two loops every forward pass is made of, in two implementations that give the same bits:
//! [`Kernel::Portable`] (any target, software fused multiply-add) and [`Kernel::X86Fma`]
//! (x86-64 with AVX2 and FMA, eight outputs per instruction, chosen at run time).
//!
//! Both compute every output as the training library's matrix product does for these sizes: a
//! chain of fused multiply-adds over the inputs in order, starting from zero,
//! `s = fma(W[o, i], x[i], s)` for `i = 0, 1, ...`, then `act(s + b[o])`. Vectorising over the
//! outputs (not over the inputs) keeps that order, so the SIMD kernel is exact, not merely close.

use crate::blob::Activation;
use crate::math::{fma, tanh};

/// Which implementation of the loops an [`crate::Actor`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// Plain Rust on any target: one software fused multiply-add ([`crate::math::fma`]) per
    /// weight.
    Portable,
    /// x86-64 AVX2 + FMA: eight hardware fused multiply-adds per instruction.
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
            Kernel::X86Fma => x86::available(),
        }
    }

    /// `y = act(W x + b)` with `W` (`y.len() x x.len()`, column-major) and `b` given as
    /// little-endian `f32` bytes. The caller guarantees the lengths (`w` holds `4 y.len()
    /// x.len()` bytes, `b` `4 y.len()`) and that the kernel is available.
    pub(crate) fn dense(self, w: &[u8], b: &[u8], x: &[f32], y: &mut [f32], act: Activation) {
        assert!(
            w.len() == 4 * x.len() * y.len() && b.len() == 4 * y.len(),
            "sbppo-actor: layer tensors do not match the layer shape"
        );
        match self {
            Kernel::Portable => dense_portable(w, x, y),
            Kernel::X86Fma => x86::dense(w, x, y),
        }
        for (v, b) in y.iter_mut().zip(b.as_chunks::<4>().0) {
            let z = *v + f32::from_le_bytes(*b);
            *v = match act {
                Activation::Identity => z,
                Activation::Tanh => tanh(z),
            };
        }
    }

    /// `y = fma(x, a, y)` element-wise (one step of the aggregator's sum over neighbours).
    pub(crate) fn axpy(self, y: &mut [f32], x: &[f32], a: f32) {
        assert_eq!(x.len(), y.len(), "sbppo-actor: axpy lengths differ");
        match self {
            Kernel::Portable => axpy_portable(y, x, a),
            Kernel::X86Fma => x86::axpy(y, x, a),
        }
    }
}

/// `y = W x` as fused multiply-add chains over the inputs in order.
fn dense_portable(w: &[u8], x: &[f32], y: &mut [f32]) {
    y.fill(0.0);
    for (col, &xk) in w.chunks_exact(4 * y.len().max(1)).zip(x) {
        for (v, wb) in y.iter_mut().zip(col.as_chunks::<4>().0) {
            *v = fma(f32::from_le_bytes(*wb), xk, *v);
        }
    }
}

fn axpy_portable(y: &mut [f32], x: &[f32], a: f32) {
    y.iter_mut().zip(x).for_each(|(y, &x)| *y = fma(x, a, *y));
}

#[cfg(target_arch = "x86_64")]
mod x86 {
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

    pub(super) fn dense(w: &[u8], x: &[f32], y: &mut [f32]) {
        // SAFETY: only reached through `Kernel::X86Fma`, which an `Actor` takes only after
        // `available()` said yes.
        unsafe { dense_fma(w, x, y) }
    }

    pub(super) fn axpy(y: &mut [f32], x: &[f32], a: f32) {
        // SAFETY: as for `dense`.
        unsafe { axpy_fma(y, x, a) }
    }

    /// Rows in blocks of 64 (eight accumulators, enough to hide the FMA latency), then 8, then
    /// one at a time; each block runs over all inputs in order.
    #[target_feature(enable = "avx2,fma")]
    fn dense_fma(w: &[u8], x: &[f32], y: &mut [f32]) {
        let (rows, cols) = (y.len(), x.len());
        // The loads below read `w` as `f32`s at indices `k rows + r + 8 v + 0..8` with
        // `k < cols`, `r + 8 v + 8 <= rows`: all inside `w`, checked here once.
        assert!(w.len() >= 4 * rows * cols);
        let wp = w.as_ptr().cast::<f32>();
        let mut r = 0;
        while r + 64 <= rows {
            let mut acc = [_mm256_setzero_ps(); 8];
            for (k, &xk) in x.iter().enumerate() {
                let xv = _mm256_set1_ps(xk);
                for (v, a) in acc.iter_mut().enumerate() {
                    // SAFETY: in bounds (see above); `loadu` has no alignment requirement, and
                    // x86-64 is little-endian, so the bytes are the stored `f32`s.
                    let wv = unsafe { _mm256_loadu_ps(wp.add(k * rows + r + 8 * v)) };
                    *a = _mm256_fmadd_ps(wv, xv, *a);
                }
            }
            for (v, a) in acc.iter().enumerate() {
                let out = &mut y[r + 8 * v..r + 8 * v + 8];
                // SAFETY: `out` holds eight floats.
                unsafe { _mm256_storeu_ps(out.as_mut_ptr(), *a) };
            }
            r += 64;
        }
        while r + 8 <= rows {
            let mut a = _mm256_setzero_ps();
            for (k, &xk) in x.iter().enumerate() {
                // SAFETY: in bounds (see above).
                let wv = unsafe { _mm256_loadu_ps(wp.add(k * rows + r)) };
                a = _mm256_fmadd_ps(wv, _mm256_set1_ps(xk), a);
            }
            let out = &mut y[r..r + 8];
            // SAFETY: `out` holds eight floats.
            unsafe { _mm256_storeu_ps(out.as_mut_ptr(), a) };
            r += 8;
        }
        while r < rows {
            let mut s = 0.0;
            for (k, &xk) in x.iter().enumerate() {
                let i = 4 * (k * rows + r);
                let wk = f32::from_le_bytes([w[i], w[i + 1], w[i + 2], w[i + 3]]);
                s = fma1(wk, xk, s);
            }
            y[r] = s;
            r += 1;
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

#[cfg(not(target_arch = "x86_64"))]
mod x86 {
    pub(super) fn available() -> bool {
        false
    }

    pub(super) fn dense(w: &[u8], x: &[f32], y: &mut [f32]) {
        // Never chosen off x86-64 (`available()` is false); stay correct regardless.
        super::dense_portable(w, x, y)
    }

    pub(super) fn axpy(y: &mut [f32], x: &[f32], a: f32) {
        super::axpy_portable(y, x, a)
    }
}
