//! Which kernels run: the explicit SIMD kernels (AVX-512F, AVX2 + FMA) where the CPU has them,
//! or the portable fallback loops.
//!
//! The default is the best path the CPU supports ([`KernelPath::Auto`]). It can be capped
//!
//! - for the whole process, by [`set_kernel_path`] or by setting the environment variable
//!   `PCM_NUM_FORCE_FALLBACK` to anything but `0` or the empty string (read once, at the first
//!   kernel call that does not follow a [`set_kernel_path`]);
//! - for the calling thread only, inside [`with_kernel_path`] (takes precedence over the
//!   process-wide setting; what the tests use, so that tests running in parallel threads do
//!   not see each other's setting).
//!
//! [`kernel_path`] reports the path the f32 kernels of the calling thread take. The `f64`
//! kernels are always the exact portable loops, whatever the setting.

use std::cell::Cell;
use std::sync::atomic::{AtomicU8, Ordering};

/// The widest instruction set the f32 kernels may use (a cap: a path the CPU does not support
/// falls back to the next narrower one the CPU has).
///
/// What each kernel runs:
///
/// | kernel | `Auto` on AVX-512F | `Avx2` (or `Auto` on AVX2 + FMA) | `Fallback` |
/// |---|---|---|---|
/// | [`crate::gemm_rows`] (f32) | AVX-512 row kernel | AVX2 + FMA row kernel | faer's product |
/// | [`crate::lstm_cell`] (f32) | AVX-512 cell kernel | portable loop built for AVX2 + FMA | portable loop |
/// | [`crate::sigmoid_inplace`], [`crate::tanh_inplace`] (f32) | loop built for AVX-512F | loop built for AVX2 + FMA | portable loop |
/// | [`crate::Adam::step`], [`crate::Adam::step_par`], [`crate::Adam::step_team`] (f32 and f64) | loop built for AVX-512F | loop built for AVX2 + FMA | portable loop |
///
/// A loop built for AVX-512F or AVX2 and its portable loop are the same source code and give
/// the same bits; the AVX-512 row and cell kernels use their own polynomial and summation order (see the functions' docs for the
/// accuracy). The two row kernels give the same bits as each other (one FMA per term in
/// increasing k), not those of faer's product. [`crate::gemm()`] always runs faer's product, which does its own run-time
/// dispatch and is not affected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum KernelPath {
    /// The widest instruction set the CPU supports (the default).
    #[default]
    Auto,
    /// At most AVX2 + FMA: never the AVX-512 kernels.
    Avx2,
    /// Only the portable loops (and faer's product for [`crate::gemm_rows`]).
    Fallback,
}

impl KernelPath {
    fn to_u8(self) -> u8 {
        match self {
            KernelPath::Auto => AUTO,
            KernelPath::Avx2 => AVX2,
            KernelPath::Fallback => FALLBACK,
        }
    }
}

/// No setting (thread-local: use the process-wide one; process-wide: not read from the
/// environment yet).
const UNSET: u8 = 0;
const AUTO: u8 = 1;
const AVX2: u8 = 2;
const FALLBACK: u8 = 3;

/// The process-wide setting ([`set_kernel_path`], or `PCM_NUM_FORCE_FALLBACK`).
static GLOBAL: AtomicU8 = AtomicU8::new(UNSET);

thread_local! {
    /// The override of the calling thread ([`with_kernel_path`]); `UNSET` outside one.
    static LOCAL: Cell<u8> = const { Cell::new(UNSET) };
}

/// Caps the kernels of the whole process (every thread without a [`with_kernel_path`] of its
/// own) at `path`, from the next kernel call on. Overrides `PCM_NUM_FORCE_FALLBACK`.
///
/// ```
/// pcm_num::set_kernel_path(pcm_num::KernelPath::Fallback);
/// assert_eq!(pcm_num::kernel_path(), "fallback");
/// pcm_num::set_kernel_path(pcm_num::KernelPath::Auto);
/// ```
pub fn set_kernel_path(path: KernelPath) {
    GLOBAL.store(path.to_u8(), Ordering::Relaxed);
}

/// Runs `f` with the kernels of the calling thread capped at `path` (other threads, including
/// threads `f` starts, keep theirs), then restores the previous setting of the thread, also
/// when `f` panics. Nests.
///
/// ```
/// use pcm_num::{kernel_path, with_kernel_path, KernelPath};
/// let mut x = [0.5f32, -3.0];
/// with_kernel_path(KernelPath::Fallback, || {
///     assert_eq!(kernel_path(), "fallback");
///     pcm_num::sigmoid_inplace(&mut x);
/// });
/// ```
pub fn with_kernel_path<R>(path: KernelPath, f: impl FnOnce() -> R) -> R {
    struct Restore(u8);
    impl Drop for Restore {
        fn drop(&mut self) {
            LOCAL.with(|l| l.set(self.0));
        }
    }
    let _restore = Restore(LOCAL.with(|l| l.replace(path.to_u8())));
    f()
}

/// The setting in force on the calling thread (one of `AUTO`, `AVX2`, `FALLBACK`).
#[inline]
fn setting() -> u8 {
    let local = LOCAL.with(Cell::get);
    if local != UNSET {
        return local;
    }
    match GLOBAL.load(Ordering::Relaxed) {
        UNSET => init_global(),
        g => g,
    }
}

/// Reads `PCM_NUM_FORCE_FALLBACK` into the process-wide setting unless [`set_kernel_path`] got
/// there first.
#[cold]
fn init_global() -> u8 {
    let from_env = match std::env::var_os("PCM_NUM_FORCE_FALLBACK") {
        Some(v) if !v.is_empty() && v != "0" => FALLBACK,
        _ => AUTO,
    };
    match GLOBAL.compare_exchange(UNSET, from_env, Ordering::Relaxed, Ordering::Relaxed) {
        Ok(_) => from_env,
        Err(set) => set,
    }
}

/// Whether the setting of the calling thread allows the AVX-512 kernels (the caller still
/// has to check that the CPU supports them).
#[inline]
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) fn allows_avx512() -> bool {
    setting() == AUTO
}

/// Whether the setting of the calling thread allows the AVX2 + FMA kernels (the caller still
/// has to check that the CPU supports them).
#[inline]
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) fn allows_avx2() -> bool {
    setting() != FALLBACK
}

/// The instruction set the f32 kernels of the calling thread use: `"avx512"` (AVX-512F
/// kernels for [`crate::gemm_rows`] and [`crate::lstm_cell`], AVX2 loops for the activations),
/// `"avx2"` (AVX2 + FMA row kernel for [`crate::gemm_rows`], AVX2 + FMA loops for the rest) or
/// `"fallback"` (portable loops and faer's product only). Depends on the CPU and on
/// the [`KernelPath`] setting in force ([`with_kernel_path`], else [`set_kernel_path`], else
/// `PCM_NUM_FORCE_FALLBACK`). The name of [`isa`].
///
/// ```
/// let p = pcm_num::kernel_path();
/// assert!(["avx512", "avx2", "fallback"].contains(&p));
/// ```
pub fn kernel_path() -> &'static str {
    isa().name()
}

/// An instruction set that code may be compiled for and dispatched to at run time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Isa {
    /// x86-64 with AVX-512F (`#[target_feature(enable = "avx512f")]`).
    Avx512,
    /// x86-64 with AVX2 and FMA (`#[target_feature(enable = "avx2,fma")]`).
    Avx2,
    /// The target's baseline (SSE2 on x86-64): the portable code as compiled.
    Fallback,
}

impl Isa {
    /// `"avx512"`, `"avx2"` or `"fallback"`, as [`kernel_path`] reports them.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Avx512 => "avx512",
            Isa::Avx2 => "avx2",
            Isa::Fallback => "fallback",
        }
    }
}

/// The widest instruction set that the CPU supports and that the [`KernelPath`] setting in
/// force on the calling thread allows: the one run-time dispatch of the workspace (the f32
/// kernels here, the batched twin, the FMA-peak benchmark). A caller that gets
/// [`Isa::Avx512`] or [`Isa::Avx2`] may call a function compiled with the matching
/// `target_feature` (the CPU has been checked).
///
/// ```
/// let isa = pcm_num::isa();
/// assert_eq!(isa.name(), pcm_num::kernel_path());
/// let capped = pcm_num::with_kernel_path(pcm_num::KernelPath::Fallback, pcm_num::isa);
/// assert_eq!(capped, pcm_num::Isa::Fallback);
/// ```
#[inline]
pub fn isa() -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        if allows_avx512() && x86::has_avx512() {
            return Isa::Avx512;
        }
        if allows_avx2() && x86::has_avx2() {
            return Isa::Avx2;
        }
    }
    Isa::Fallback
}

/// Runs `f` compiled for instruction set `isa` where the CPU supports it, else for the widest
/// narrower one it supports (so any `isa` is safe to pass; [`isa`] gives the widest the CPU
/// and the [`KernelPath`] setting allow). Safe code gets wider SIMD this way without `unsafe`
/// of its own: `f` and what it calls are compiled inside a `#[target_feature]` function only as
/// far as the compiler inlines them into it, so mark the closure itself and the hot code it
/// calls `#[inline(always)]` (`dispatch(isa, #[inline(always)] || hot(x))`): without that
/// attribute on the closure LLVM may tail-call the closure compiled for the baseline, and the
/// wider path does nothing (seen with `TwinBatch`'s group step). Passing `isa` explicitly lets
/// work spread over threads follow the caller's setting (rayon's workers do not see
/// [`with_kernel_path`]).
///
/// Enabling these features changes how the code is compiled, not what it computes: Rust does
/// not contract `a * b + c` into an FMA by itself, so plain IEEE arithmetic gives the same bits
/// on every path (only `mul_add` and the intrinsics differ).
///
/// ```
/// let v: Vec<f64> = (0..64).map(f64::from).collect();
/// let sum = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>();
/// let wide = pcm_num::dispatch(pcm_num::isa(), #[inline(always)] || sum(&v));
/// let base = pcm_num::dispatch(pcm_num::Isa::Fallback, || sum(&v));
/// assert_eq!(wide.to_bits(), base.to_bits());
/// ```
#[inline]
pub fn dispatch<R>(isa: Isa, f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    {
        if isa == Isa::Avx512 && x86::has_avx512() {
            // SAFETY: the CPU supports AVX-512F (detected just above).
            return unsafe { x86::run_avx512(f) };
        }
        if isa != Isa::Fallback && x86::has_avx2() {
            // SAFETY: the CPU supports AVX2 and FMA (detected just above).
            return unsafe { x86::run_avx2(f) };
        }
    }
    let _ = isa;
    f()
}

/// Run-time CPU feature detection (cached by `std`: one atomic load per call).
#[cfg(target_arch = "x86_64")]
pub(crate) mod x86 {
    /// The CPU supports AVX-512F.
    #[inline]
    pub(crate) fn has_avx512() -> bool {
        std::is_x86_feature_detected!("avx512f")
    }

    /// The CPU supports AVX2 and FMA.
    #[inline]
    pub(crate) fn has_avx2() -> bool {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }

    /// `f()` compiled with AVX-512F (and what it implies) enabled.
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub(crate) fn run_avx512<R>(f: impl FnOnce() -> R) -> R {
        f()
    }

    /// `f()` compiled with AVX2 and FMA enabled.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub(crate) fn run_avx2<R>(f: impl FnOnce() -> R) -> R {
        f()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thread_override_nests_restores_and_survives_panics() {
        // `ambient`: the process-wide setting (the default, or PCM_NUM_FORCE_FALLBACK).
        let (ambient, best) = (
            kernel_path(),
            with_kernel_path(KernelPath::Auto, kernel_path),
        );
        with_kernel_path(KernelPath::Fallback, || {
            assert_eq!(kernel_path(), "fallback");
            with_kernel_path(KernelPath::Auto, || assert_eq!(kernel_path(), best));
            assert_eq!(kernel_path(), "fallback");
            let r = std::panic::catch_unwind(|| {
                with_kernel_path(KernelPath::Auto, || panic!("inside"));
            });
            assert!(r.is_err());
            assert_eq!(kernel_path(), "fallback");
        });
        assert_eq!(kernel_path(), ambient);
        let capped = with_kernel_path(KernelPath::Avx2, kernel_path);
        assert!(capped == "avx2" || capped == "fallback", "{capped}");
        // Another thread does not see this thread's override.
        with_kernel_path(KernelPath::Auto, || {
            let other = std::thread::spawn(kernel_path).join().unwrap();
            assert_eq!(other, ambient);
        });
        with_kernel_path(KernelPath::Fallback, || {
            let other = std::thread::spawn(kernel_path).join().unwrap();
            assert_eq!(other, ambient);
        });
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn auto_is_the_best_the_cpu_has() {
        let want = if x86::has_avx512() {
            "avx512"
        } else if x86::has_avx2() {
            "avx2"
        } else {
            "fallback"
        };
        assert_eq!(with_kernel_path(KernelPath::Auto, kernel_path), want);
    }
}
