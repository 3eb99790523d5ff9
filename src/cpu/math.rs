//! `exp` and `ln` of the CPU backend: one implementation, shared by the scalar
//! twins and the lane engine, so that the CPU backend's bits depend on
//! neither the platform's libm nor the SIMD width.
//!
//! Both are Cephes' single-precision polynomials (about 1 ulp on their
//! ranges) written in plain f32 arithmetic and bit operations, with no
//! branches, so a loop over lanes vectorises to the same operations a scalar
//! call makes. Rust never contracts `a * b + c` into a fused multiply-add, so
//! the vectorised and scalar results are bit-identical on every target.
//! The GPU kernels keep WGSL's `exp`/`log`; the GPU-vs-twin tests compare them
//! within their tolerances (1e-5 and wider), far above these functions' error.

// The constants are Cephes' as published; each rounds to the f32 it names.
#![allow(clippy::excessive_precision)]

/// Rounds to the nearest integer (ties to even) for |x| < 2^22, by the
/// 1.5 * 2^23 trick: plain adds, which every vector unit has. Returns the
/// integer as a float and as an i32, the latter read off the bits of
/// x + 1.5 * 2^23 (whose ulp is 1), because `as i32` saturates and so
/// compiles to a scalar conversion per lane.
#[inline(always)]
fn round_small(x: f32) -> (f32, i32) {
    const MAGIC: f32 = 12_582_912.0;
    let t = x + MAGIC;
    (t - MAGIC, t.to_bits() as i32 - MAGIC.to_bits() as i32)
}

/// 2^n for n in -127..=127 (a normal float, or 2^-127 as a subnormal's bits never arise here).
#[inline(always)]
fn pow2i(n: i32) -> f32 {
    f32::from_bits(((n + 127) as u32) << 23)
}

/// e^x. Overflows to +inf above ~88.72, underflows through the subnormals to
/// 0 below ~-103.97, and returns NaN for NaN.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split so that n * C1 is exact for |n| <= 2^9.
    const C1: f32 = 0.693_359_375;
    const C2: f32 = -2.121_944_4e-4;
    // Outside this range the result is already inf or 0; clamping keeps n small.
    let xc = x.clamp(-104.0, 89.0);
    let (n, ni) = round_small(xc * LOG2E);
    let r = xc - n * C1 - n * C2;
    let z = r * r;
    let p = (((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2)
        * r
        + 1.666_666_5e-1)
        * r
        + 5.000_000_1e-1)
        * z
        + r
        + 1.0;
    // 2^n in two halves, each a normal float, so the product rounds once into
    // the subnormals (small x) or overflows to inf (large x) as libm's does.
    let half = ni >> 1;
    let y = p * pow2i(half) * pow2i(ni - half);
    if x.is_nan() {
        x
    } else {
        y
    }
}

/// Natural logarithm: -inf at 0, NaN below 0 and for NaN, +inf at +inf.
#[inline(always)]
pub fn ln(x: f32) -> f32 {
    const SQRT_HALF: f32 = std::f32::consts::FRAC_1_SQRT_2;
    const C1: f32 = 0.693_359_375;
    const C2: f32 = -2.121_944_4e-4;
    // Subnormals: scale into the normals first, and take the 23 back from e.
    let sub = x < f32::MIN_POSITIVE;
    let xs = if sub { x * 8_388_608.0 } else { x };
    let bits = xs.to_bits();
    let mut e = ((bits >> 23) & 0xff) as i32 - 126 - if sub { 23 } else { 0 };
    // Mantissa in [0.5, 1).
    let m0 = f32::from_bits((bits & 0x807f_ffff) | 0x3f00_0000);
    let low = m0 < SQRT_HALF;
    e -= low as i32;
    let m = if low { m0 + m0 - 1.0 } else { m0 - 1.0 };
    let fe = e as f32;
    let z = m * m;
    let mut y = ((((((((7.037_683_6e-2 * m - 1.151_461e-1) * m + 1.167_699_9e-1) * m
        - 1.242_014_1e-1)
        * m
        + 1.424_932_3e-1)
        * m
        - 1.666_805_8e-1)
        * m
        + 2.000_071_5e-1)
        * m
        - 2.499_999_4e-1)
        * m
        + 3.333_333_1e-1)
        * m
        * z;
    y += fe * C2;
    y += -0.5 * z;
    let r = m + y + fe * C1;
    if x > 0.0 && x < f32::INFINITY {
        r
    } else if x == 0.0 {
        f32::NEG_INFINITY
    } else if x == f32::INFINITY {
        x
    } else {
        f32::NAN
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Relative error against f64's libm, in units of f32 epsilon.
    fn ulps(ours: f32, exact: f64) -> f64 {
        if exact == 0.0 {
            return ours.abs() as f64 / f32::MIN_POSITIVE as f64;
        }
        ((ours as f64 - exact) / exact).abs() / f32::EPSILON as f64
    }

    #[test]
    fn exp_is_within_two_ulps_over_its_range() {
        let mut worst = 0.0f64;
        let mut x = -87.0f32;
        while x < 88.5 {
            worst = worst.max(ulps(exp(x), (x as f64).exp()));
            x += 0.000_731;
        }
        assert!(worst < 2.0, "worst error {worst} ulps");
    }

    #[test]
    fn exp_edges() {
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(f32::NEG_INFINITY), 0.0);
        assert_eq!(exp(-200.0), 0.0);
        assert_eq!(exp(89.0), f32::INFINITY);
        assert_eq!(exp(f32::INFINITY), f32::INFINITY);
        assert!(exp(f32::NAN).is_nan());
        // Into the subnormals, as libm goes.
        let s = exp(-100.0);
        assert!(s > 0.0 && s < f32::MIN_POSITIVE);
        let tiny = f32::from_bits(1) as f64;
        assert!(
            ((s as f64) - (-100.0f64).exp()).abs() <= tiny,
            "exp(-100) = {s:e}"
        );
    }

    #[test]
    fn ln_is_within_two_ulps_over_its_range() {
        let mut worst = 0.0f64;
        let mut x = 1e-30f32;
        while x < 1e30 {
            if (x - 1.0).abs() > 1e-3 {
                worst = worst.max(ulps(ln(x), (x as f64).ln()));
            }
            x *= 1.000_37;
        }
        assert!(worst < 2.0, "worst error {worst} ulps");
        // Near 1, where the result is small, relative to it too.
        let mut x = 0.999f32;
        while x < 1.001 {
            if x != 1.0 {
                let e = ulps(ln(x), (x as f64).ln());
                assert!(e < 2.0, "ln({x}) off by {e} ulps");
            }
            x += 1e-7;
        }
    }

    #[test]
    fn ln_edges() {
        assert_eq!(ln(1.0), 0.0);
        assert_eq!(ln(0.0), f32::NEG_INFINITY);
        assert_eq!(ln(f32::INFINITY), f32::INFINITY);
        assert!(ln(-1.0).is_nan());
        assert!(ln(f32::NAN).is_nan());
        let sub = f32::from_bits(1);
        assert!(ulps(ln(sub), (sub as f64).ln()) < 2.0);
        assert!(ulps(ln(f32::MAX), (f32::MAX as f64).ln()) < 2.0);
    }
}
