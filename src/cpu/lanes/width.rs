//! The lane width, chosen at run time.
//!
//! The lane code is portable Rust over `[T; W]` arrays, every lane doing the
//! scalar twin's f32 operations in the twin's order; LLVM vectorises those
//! loops for whatever target features the function it is inlined into was
//! compiled with. So a width is a trampoline: a `#[target_feature]` function
//! that calls the generic code with that W, picked once per call by
//! `std::arch` feature detection. We chose this over `pulp` or `wide` because
//! their vector types would have us re-express every integer op of the env
//! (variable shifts, gathers from the map, CORDIC) through their API, and over
//! `multiversion` because the trampoline it generates is these twenty lines:
//! no new dependency for them. The bits do not depend on the width: Rust never
//! contracts `a * b + c` into an FMA and never reassociates, and where the
//! twin fuses it says so with `f32::mul_add`, which every width computes as
//! one correctly rounded operation, so a vectorised lane computes exactly
//! what the scalar twin computes. The AVX widths are compiled with FMA (every
//! CPU with AVX2 and FMA3 qualifies); the portable width has it on aarch64
//! (NEON) and calls the C library's `fmaf` on baseline x86-64.
//!
//! The release binary targets baseline x86-64 (SSE2) or aarch64 (NEON), so
//! it runs anywhere; AVX2 and AVX-512 are used only where detected.

/// A lane width and the instruction set its code is compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Width {
    /// 16 lanes, AVX-512 (F, BW, DQ, VL).
    Avx512,
    /// 8 lanes, AVX2 and FMA.
    Avx2,
    /// 8 lanes in the target's baseline: SSE2 on x86-64, NEON on aarch64.
    Portable,
}

impl Width {
    /// The widest this CPU runs.
    pub fn detected() -> Width {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            if has!("avx512f")
                && has!("avx512bw")
                && has!("avx512dq")
                && has!("avx512vl")
                && has!("fma")
            {
                return Width::Avx512;
            }
            if has!("avx2") && has!("fma") {
                return Width::Avx2;
            }
        }
        Width::Portable
    }

    /// Every width this CPU runs, widest first (the tests run them all).
    pub fn available() -> Vec<Width> {
        match Width::detected() {
            Width::Avx512 => vec![Width::Avx512, Width::Avx2, Width::Portable],
            Width::Avx2 => vec![Width::Avx2, Width::Portable],
            Width::Portable => vec![Width::Portable],
        }
    }

    pub fn lanes(self) -> usize {
        match self {
            Width::Avx512 => 16,
            Width::Avx2 | Width::Portable => 8,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Width::Avx512 => "avx512 x16",
            Width::Avx2 => "avx2 x8",
            Width::Portable => "portable x8",
        }
    }
}

/// Code generic over the lane count, run by [`run`] at one width.
pub trait LaneFn {
    type Out;
    /// Must be `#[inline(always)]`, as everything it calls, so that it is
    /// compiled inside the trampoline with the trampoline's features.
    fn call<const W: usize>(self) -> Self::Out;
}

/// Runs `f` at `width`, which must be one of [`Width::available`] (anything
/// wider than the CPU runs falls back to [`Width::Portable`]).
pub fn run<F: LaneFn>(width: Width, f: F) -> F::Out {
    #[cfg(target_arch = "x86_64")]
    {
        let detected = Width::detected();
        if width == Width::Avx512 && detected == Width::Avx512 {
            // SAFETY: the CPU has the features the function is compiled for.
            return unsafe { avx512(f) };
        }
        if width == Width::Avx2 && detected != Width::Portable {
            // SAFETY: as above (AVX-512 CPUs have AVX2).
            return unsafe { avx2(f) };
        }
    }
    f.call::<8>()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,avx2,fma")]
unsafe fn avx512<F: LaneFn>(f: F) -> F::Out {
    f.call::<16>()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn avx2<F: LaneFn>(f: F) -> F::Out {
    f.call::<8>()
}
