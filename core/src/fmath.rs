//! Accurate elementary functions for `no_std` (core has no `f32::exp`,
//! `sqrt`, `floor`...). Used by the f32 reference kernels, by LUT and
//! multiplier derivation at load time, and for coordinates and positional
//! encodings. Never in the int8 hot path.
//!
//! Each `f32` function evaluates in `f64` and rounds once, so it is within
//! 1 ulp of the exact value on the stated domain (tests check against std).
//! `micromath` is deliberately not used here: its approximations (percent-
//! level for `sqrt`, 1e-3 for `sin`) are too coarse for a float reference.
//! NaN in gives NaN out everywhere.

/// ln(2) split in a high part with trailing zero bits and a low correction,
/// so `n * LN2_HI` is exact for |n| < 2^11.
const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000); // 6.93147180369123816490e-1
const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76); // 1.90821492927058770002e-10
const FRAC_2_SQRT_PI: f64 = core::f64::consts::FRAC_2_SQRT_PI;

/// `2^n` for n in [-1022, 1023] built from the exponent bits.
fn pow2i(n: i32) -> f64 {
    f64::from_bits(((n + 1023) as u64) << 52)
}

/// Rounds half away from zero (f64), for |x| < 2^52 (larger values are
/// already integers and pass through, as does NaN).
pub fn round64(x: f64) -> f64 {
    let t = trunc64(x);
    let d = x - t;
    if d >= 0.5 {
        t + 1.0
    } else if d <= -0.5 {
        t - 1.0
    } else {
        t
    }
}

fn trunc64(x: f64) -> f64 {
    if x.is_nan() || x.abs() >= 4_503_599_627_370_496.0 {
        x
    } else {
        (x as i64) as f64
    }
}

/// `e^x` in f64, relative error below 1e-15 (Taylor on |r| <= ln2/2).
pub fn exp64(x: f64) -> f64 {
    if x.is_nan() {
        return x;
    }
    if x > 709.78 {
        return f64::INFINITY;
    }
    if x < -745.2 {
        return 0.0;
    }
    let n = round64(x / core::f64::consts::LN_2);
    let r = (x - n * LN2_HI) - n * LN2_LO;
    // Horner for sum_{k<=13} r^k / k!; truncation error < 4e-18 on |r| <= 0.347.
    let mut p = 1.0;
    let mut k = 13.0;
    while k >= 1.0 {
        p = 1.0 + p * r / k;
        k -= 1.0;
    }
    let n = n as i32;
    if n < -1020 {
        // Two steps keep the scale factors normal down to the subnormal range.
        p * pow2i(n + 60) * pow2i(-60)
    } else if n > 1020 {
        p * pow2i(n - 60) * pow2i(60)
    } else {
        p * pow2i(n)
    }
}

/// `e^x`.
pub fn exp(x: f32) -> f32 {
    exp64(x as f64) as f32
}

/// Square root in f64 (Newton from a bit-level estimate; correctly rounded
/// within 1 ulp). Negative input gives NaN.
pub fn sqrt64(x: f64) -> f64 {
    if x.is_nan() || x < 0.0 {
        return f64::NAN;
    }
    if x == 0.0 || x == f64::INFINITY {
        return x;
    }
    // Scale subnormals into the normal range first.
    let (x, scale) = if x < 1e-300 {
        (x * 1e300 * 1e300, 1e-300)
    } else {
        (x, 1.0)
    };
    let mut y = f64::from_bits((x.to_bits() >> 1) + (1023u64 << 51));
    for _ in 0..6 {
        y = 0.5 * (y + x / y);
    }
    y * scale
}

/// Square root (NaN for negative input).
pub fn sqrt(x: f32) -> f32 {
    sqrt64(x as f64) as f32
}

/// Largest integer not above `x` (NaN and |x| >= 2^23 pass through).
pub fn floor(x: f32) -> f32 {
    if x.is_nan() || x.abs() >= 8_388_608.0 {
        return x;
    }
    let t = (x as i32) as f32;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

/// Rounds half away from zero, as `f32::round`.
pub fn round(x: f32) -> f32 {
    if x.is_nan() || x.abs() >= 8_388_608.0 {
        return x;
    }
    round64(x as f64) as f32
}

/// Logistic sigmoid `1 / (1 + e^-x)`.
pub fn sigmoid(x: f32) -> f32 {
    (1.0 / (1.0 + exp64(-(x as f64)))) as f32
}

/// Hyperbolic tangent.
pub fn tanh(x: f32) -> f32 {
    let a = (x as f64).abs();
    if x.is_nan() {
        return x;
    }
    // 1 - e^{-2a} loses at most ~3e-14 relative for a >= 1e-3; below use
    // the series, whose next term is < 1e-16 relative.
    let t = if a < 1e-3 {
        a - a * a * a / 3.0 + 2.0 * a * a * a * a * a / 15.0
    } else {
        let e = exp64(-2.0 * a);
        (1.0 - e) / (1.0 + e)
    };
    (if x < 0.0 { -t } else { t }) as f32
}

/// Error function in f64, by the all-positive-terms series
/// `erf(x) = 2/sqrt(pi) e^{-x^2} sum (2x^2)^n x / (2n+1)!!` (no cancellation);
/// |x| > 6 returns +-1 (erfc(6) < 3e-17).
pub fn erf64(x: f64) -> f64 {
    if x.is_nan() {
        return x;
    }
    let a = x.abs();
    if a > 6.0 {
        return if x < 0.0 { -1.0 } else { 1.0 };
    }
    let two_a2 = 2.0 * a * a;
    let mut term = a;
    let mut sum = a;
    let mut n = 0.0;
    // The ratio 2a^2/(2n+3) falls below 1/2 after n = 2a^2, so 200 terms
    // bound the tail below 1e-17 for a <= 6.
    while n < 200.0 {
        term *= two_a2 / (2.0 * n + 3.0);
        sum += term;
        if term < sum * 1e-17 {
            break;
        }
        n += 1.0;
    }
    let r = FRAC_2_SQRT_PI * exp64(-a * a) * sum;
    let r = if r > 1.0 { 1.0 } else { r };
    if x < 0.0 {
        -r
    } else {
        r
    }
}

/// Complementary error function `1 - erf(x)` in f64, without the
/// cancellation of `1 - erf`: for x >= 2 by its continued fraction
/// `e^{-x^2}/sqrt(pi) / (x + (1/2)/(x + 1/(x + (3/2)/(x + ...))))`
/// (120 terms: converged to ~1e-16 relative for x >= 2); below, `1 - erf`
/// loses at most ~2e-14 relative because erfc(2) > 4e-3.
pub fn erfc64(x: f64) -> f64 {
    if x.is_nan() {
        return x;
    }
    if x < 2.0 {
        return 1.0 - erf64(x);
    }
    if x > 27.0 {
        return 0.0; // below the f64 range
    }
    let mut cf = x;
    let mut k = 120;
    while k > 0 {
        cf = x + (k as f64 / 2.0) / cf;
        k -= 1;
    }
    // 2 / FRAC_2_SQRT_PI = sqrt(pi).
    exp64(-x * x) * FRAC_2_SQRT_PI / (2.0 * cf)
}

/// Error function.
pub fn erf(x: f32) -> f32 {
    erf64(x as f64) as f32
}

/// GELU, exact (erf) form as PyTorch's default: `x/2 (1 + erf(x/sqrt 2))`.
/// For x < 0 it uses `x/2 erfc(-x/sqrt 2)`, keeping full relative precision
/// in the tail.
pub fn gelu(x: f32) -> f32 {
    let x = x as f64;
    let t = x * core::f64::consts::FRAC_1_SQRT_2;
    let g = if x < 0.0 {
        0.5 * x * erfc64(-t)
    } else {
        0.5 * x * (1.0 + erf64(t))
    };
    g as f32
}

/// `(sin x, cos x)` in f64: reduction by pi/2 (two-part constant), Taylor on
/// |r| <= pi/4. Accurate to ~1e-15 for |x| < 1e6; used for positional
/// encodings, whose arguments are far smaller.
pub fn sin_cos64(x: f64) -> (f64, f64) {
    if !x.is_finite() {
        return (f64::NAN, f64::NAN);
    }
    const PIO2_HI: f64 = f64::from_bits(0x3ff9_21fb_5440_0000); // first 33 bits of pi/2
    const PIO2_LO: f64 = f64::from_bits(0x3dd0_b461_1a62_6331); // pi/2 - PIO2_HI
    let k = round64(x / core::f64::consts::FRAC_PI_2);
    let r = (x - k * PIO2_HI) - k * PIO2_LO;
    let r2 = r * r;
    // sin: r - r^3/3! + ..., cos: 1 - r^2/2! + ...; 10 terms each give
    // truncation < 1e-19 on |r| <= pi/4.
    let (mut s, mut c) = (0.0, 0.0);
    let mut i = 10;
    while i > 0 {
        let n = i as f64;
        s = 1.0 - s * r2 / ((2.0 * n) * (2.0 * n + 1.0));
        c = 1.0 - c * r2 / ((2.0 * n - 1.0) * (2.0 * n));
        i -= 1;
    }
    let s = s * r;
    match (k as i64).rem_euclid(4) {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// Sine.
pub fn sin(x: f32) -> f32 {
    sin_cos64(x as f64).0 as f32
}

/// Cosine.
pub fn cos(x: f32) -> f32 {
    sin_cos64(x as f64).1 as f32
}
