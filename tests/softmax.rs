//! Softmax: integer exp and reciprocal accuracy, int8 and f32 softmax against
//! f64, partition invariance, bad input, NaN.

use fourd_core::exec::Sequential;
use fourd_core::fixedpoint::QuantParams;
use fourd_core::kernels::softmax::{
    exp_q31, reciprocal, softmax, softmax_row_f32, softmax_row_i32, softmax_row_i8, SoftmaxF32,
    SoftmaxParams, SOFTMAX_OUTPUT,
};
use fourd_core::Error;
use fourd_testkit::rng::Rng;
use proptest::prelude::*;

const Q26: f64 = (1u64 << 26) as f64;
const Q31: f64 = (1u64 << 31) as f64;

/// Stated max error of `exp_q31`, in LSB of Q0.31 (derivation at `exp_q31`:
/// <= 2.2 LSB of arithmetic and truncation error, +1 for the saturation of
/// exp(0) = 1.0 to 2^31 - 1, +0.5 for the final shift's rounding).
const EXP_MAX_ERR_LSB: f64 = 3.0;
/// Stated relative error bound of `reciprocal`.
const RECIP_MAX_REL: f64 = 1.0 / (1u64 << 27) as f64;

fn exp_err_lsb(x: i32) -> f64 {
    let want = (x.min(0) as f64 / Q26).exp() * Q31;
    (exp_q31(x) as f64 - want).abs()
}

#[test]
fn exp_q31_accuracy_over_full_domain() {
    let mut worst = (0.0f64, 0i32);
    let mut check = |x: i32| {
        let e = exp_err_lsb(x);
        if e > worst.0 {
            worst = (e, x);
        }
    };
    // Every 61st Q5.26 value of [-32, 0] (35M points), every value of
    // [-2^-6, 0] (the region of the largest outputs), +-200 around every
    // point where n = round(-x/ln2) changes, and the end points.
    let mut x = i32::MIN as i64;
    while x <= 0 {
        check(x as i32);
        x += 61;
    }
    for x in -(1i32 << 20)..=0 {
        check(x);
    }
    for k in 0..47 {
        let c = -((k as f64 + 0.5) * std::f64::consts::LN_2 * Q26).round() as i64;
        for x in (c - 200)..=(c + 200) {
            if x >= i32::MIN as i64 && x <= 0 {
                check(x as i32);
            }
        }
    }
    check(i32::MIN);
    check(0);
    eprintln!(
        "exp_q31: max error {:.3} LSB of Q0.31 at x = {} ({})",
        worst.0,
        worst.1,
        worst.1 as f64 / Q26
    );
    assert!(
        worst.0 <= EXP_MAX_ERR_LSB,
        "exp_q31 error {} LSB at x = {}",
        worst.0,
        worst.1
    );
}

#[test]
fn exp_q31_edges() {
    assert_eq!(exp_q31(0), i32::MAX); // 1.0 saturated
    assert_eq!(exp_q31(5), i32::MAX); // positive inputs are treated as 0
    assert_eq!(exp_q31(i32::MAX), i32::MAX);
    assert_eq!(exp_q31(i32::MIN), 0); // e^-32 < 2^-32
                                      // e^-1 = 0.36788 in Q0.31.
    let e1 = exp_q31(-(1 << 26));
    assert!((e1 as f64 - (-1.0f64).exp() * Q31).abs() <= EXP_MAX_ERR_LSB);
    // Below -32.5 ln2 = -22.53 (n >= 33) every output is exactly 0.
    assert_eq!(exp_q31((-22.54 * Q26) as i32), 0);
    assert_eq!(exp_q31((-22.0 * Q26) as i32), 1); // e^-22 * 2^31 = 0.6
}

#[test]
fn reciprocal_accuracy() {
    let rel = |s: u64| {
        let r = reciprocal(s);
        let approx = r.mantissa as f64 * s as f64 / 2f64.powi(r.shift as i32);
        (approx - 1.0).abs()
    };
    let mut worst = (0.0f64, 0u64);
    let mut check = |s: u64| {
        let e = rel(s);
        if e > worst.0 {
            worst = (e, s);
        }
    };
    for s in 1..=(1u64 << 20) {
        check(s);
    }
    for b in 1..64 {
        check(1 << b);
        check((1 << b) - 1);
        check((1 << b) + 1);
    }
    check(u64::MAX);
    let mut rng = Rng::new(7);
    for _ in 0..1_000_000 {
        let bits = rng.range_i64(1, 64) as u32;
        let s = rng.next_u64() >> (64 - bits);
        check(s.max(1));
    }
    eprintln!(
        "reciprocal: max relative error {:.3e} (2^{:.1}) at s = {}",
        worst.0,
        worst.0.log2(),
        worst.1
    );
    assert!(worst.0 <= RECIP_MAX_REL, "reciprocal error {worst:?}");
    assert_eq!(reciprocal(0).mantissa, 0);
}

/// Error bound for one int8 probability `P/256` against the exact softmax
/// probability `p` of the dequantised logits, on a row of `n` logits:
/// - logit -> Q5.26: 0.5 LSB = 2^-27 rounding plus the Q0.31 mantissa error
///   of the multiplier (relative 2^-31) on |diff| <= 32: `eta = 2^-27 + 2^-26`;
///   perturbing every logit by at most `eta` moves each probability by at
///   most `p (e^(2 eta) - 1)`;
/// - exp: <= E = 3 LSB of Q0.31 per element; with the sum S >= 1 - E (the max
///   element has exp 1) the ratio moves by <= `E (1 + n) / (1 - n E)`;
/// - reciprocal: relative 2^-27 (`reciprocal_accuracy`);
/// - the clamp at -32 drops at most `n e^-32` of mass;
/// - output rounding half up: 0.5/256; and saturation of `P` at 255 when
///   `256 p > 255.5`, costing up to `p - 255.5/256` more.
fn prob_tol(p: f64, n: usize, eta: f64) -> f64 {
    let e = EXP_MAX_ERR_LSB / Q31;
    let n = n as f64;
    let gamma = p * ((2.0 * eta).exp() - 1.0)
        + e * (1.0 + n) / (1.0 - n * e)
        + RECIP_MAX_REL
        + n * (-32.0f64).exp();
    0.5 / 256.0 + gamma + (p + gamma - 255.5 / 256.0).max(0.0)
}

const ETA_SOFTMAX: f64 = 1.0 / (1u64 << 27) as f64 + 1.0 / (1u64 << 26) as f64;

fn softmax_f64(x: &[f64]) -> Vec<f64> {
    let m = x.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let e: Vec<f64> = x.iter().map(|v| (v - m).exp()).collect();
    let s: f64 = e.iter().sum();
    e.iter().map(|v| v / s).collect()
}

/// Random int8 logits around a random centre with a random spread, so rows
/// range from near-uniform to one-hot.
fn logits_i8(rng: &mut Rng, n: usize) -> Vec<i8> {
    let centre = rng.range_i64(-128, 127);
    let spread = rng.range_i64(0, 255);
    (0..n)
        .map(|_| (centre + rng.range_i64(-spread, spread)).clamp(-128, 127) as i8)
        .collect()
}

fn log_uniform(rng: &mut Rng, lo: f64, hi: f64) -> f64 {
    (lo.ln() + (hi.ln() - lo.ln()) * rng.unit()).exp()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn softmax_i8_vs_f64(seed in any::<u64>(), rows in 1usize..5, cols in 1usize..65) {
        let mut rng = Rng::new(seed);
        let scale = log_uniform(&mut rng, 1.0 / 512.0, 15.9) as f32;
        let zp = rng.range_i64(-128, 127) as i32;
        let qp = QuantParams::new(scale, zp).unwrap();
        let params = SoftmaxParams::for_i8(qp).unwrap();
        let x: Vec<i8> = (0..rows).flat_map(|_| logits_i8(&mut rng, cols)).collect();
        let mut out = vec![0i8; rows * cols];
        softmax(&Sequential(1), &params, &x, rows, cols, &mut out).unwrap();
        for r in 0..rows {
            let real: Vec<f64> = x[r * cols..(r + 1) * cols]
                .iter()
                .map(|&q| qp.scale as f64 * (q as i32 - zp) as f64)
                .collect();
            let p = softmax_f64(&real);
            for c in 0..cols {
                let got = SOFTMAX_OUTPUT.dequantize(out[r * cols + c]) as f64;
                let tol = prob_tol(p[c], cols, ETA_SOFTMAX);
                prop_assert!((got - p[c]).abs() <= tol,
                    "row {r} col {c}: got {got}, want {}, tol {tol}", p[c]);
            }
        }
    }

    #[test]
    fn softmax_i32_vs_f64(seed in any::<u64>(), cols in 1usize..65) {
        let mut rng = Rng::new(seed);
        let scale = log_uniform(&mut rng, 1e-12, 15.9);
        let params = SoftmaxParams::for_i32(scale).unwrap();
        // Logits over the whole i32 range or in a random window (so that the
        // real differences span both tiny and huge values).
        let window = 1i64 << rng.range_i64(0, 32);
        let centre = rng.range_i64(i32::MIN as i64, i32::MAX as i64);
        let mut x: Vec<i32> = (0..cols)
            .map(|_| (centre + rng.range_i64(-window, window)).clamp(i32::MIN as i64, i32::MAX as i64) as i32)
            .collect();
        let max = *x.iter().max().unwrap() as i64;
        let real: Vec<f64> = x.iter().map(|&v| scale * (v as i64 - max) as f64).collect();
        let p = softmax_f64(&real);
        let mut out = vec![0i8; cols];
        softmax_row_i32(&params, &mut x, &mut out).unwrap();
        for c in 0..cols {
            let got = SOFTMAX_OUTPUT.dequantize(out[c]) as f64;
            let tol = prob_tol(p[c], cols, ETA_SOFTMAX);
            prop_assert!((got - p[c]).abs() <= tol, "col {c}: got {got}, want {}, tol {tol}", p[c]);
        }
        // The scratch now holds the Q0.31 exponentials.
        prop_assert!(x.iter().all(|&e| e >= 0));
        prop_assert!(x.contains(&i32::MAX));
    }

    #[test]
    fn softmax_i8_row_equals_i32_row(seed in any::<u64>(), cols in 0usize..80) {
        let mut rng = Rng::new(seed);
        let qp = QuantParams::new(log_uniform(&mut rng, 1e-3, 15.0) as f32, 3).unwrap();
        let params = SoftmaxParams::for_i8(qp).unwrap();
        let params32 = SoftmaxParams::for_i32(qp.scale as f64).unwrap();
        prop_assert_eq!(params, params32);
        let x = logits_i8(&mut rng, cols);
        let mut wide: Vec<i32> = x.iter().map(|&v| v as i32).collect();
        let (mut a, mut b) = (vec![0i8; cols], vec![0i8; cols]);
        softmax_row_i8(&params, &x, &mut a).unwrap();
        softmax_row_i32(&params, &mut wide, &mut b).unwrap();
        prop_assert_eq!(a, b);
    }

    /// f32 against f64 on the same f32 inputs, relative to each probability:
    /// `x - max` rounds (relative u = 2^-24, so absolute u |d|), fmath::exp
    /// rounds an accurate f64 once (<= 1.01 u), the index-order f64 sum of
    /// n positive terms is within gamma_n = n v / (1 - n v) (v = 2^-53) and
    /// inherits at most `u (max_k |d_k| + 1.01)` from its terms, the f64
    /// division rounded once to f32 adds u (+ v): `|p~/p - 1| <= u (|d_j| +
    /// max_k |d_k| + 3.1) + gamma_n` (first order; x 1.001 covers the
    /// dropped second-order terms and the f64 reference). An f32 sum would
    /// need gamma_n with v = u instead.
    #[test]
    fn softmax_f32_vs_f64(seed in any::<u64>(), rows in 1usize..4, cols in 1usize..100) {
        let mut rng = Rng::new(seed);
        let amp = rng.uniform(0.01, 20.0);
        let x = rng.vec_f32(rows * cols, -amp, amp);
        let mut out = vec![0f32; rows * cols];
        softmax(&Sequential(1), &SoftmaxF32, &x, rows, cols, &mut out).unwrap();
        let u = 2f64.powi(-24);
        let v = 2f64.powi(-53);
        let gamma = cols as f64 * v / (1.0 - cols as f64 * v);
        for r in 0..rows {
            let xr: Vec<f64> = x[r * cols..(r + 1) * cols].iter().map(|&v| v as f64).collect();
            let m = xr.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let dmax = xr.iter().map(|v| m - v).fold(0.0, f64::max);
            let p = softmax_f64(&xr);
            for c in 0..cols {
                let d = m - xr[c];
                let tol = 1.001 * p[c] * (u * (d + dmax + 3.1) + gamma);
                let got = out[r * cols + c] as f64;
                prop_assert!((got - p[c]).abs() <= tol, "got {got} want {} tol {tol}", p[c]);
            }
        }
    }
}

#[test]
fn one_hot_and_uniform_rows() {
    let params = SoftmaxParams::for_i8(QuantParams::new(0.1, 0).unwrap()).unwrap();
    let mut out = [0i8; 1];
    softmax_row_i8(&params, &[42], &mut out).unwrap();
    assert_eq!(out[0], 127); // p = 1 saturates to 255/256
    let mut out = [0i8; 4];
    softmax_row_i8(&params, &[-7; 4], &mut out).unwrap();
    assert_eq!(out, [-64; 4]); // 1/4 = 64/256 exactly: 64 - 128
                               // Logit step 15.9 per LSB: the runner-up has e^-15.9 ~ 1.2e-7 -> 0.
    let hard = SoftmaxParams::for_i8(QuantParams::new(15.9, 0).unwrap()).unwrap();
    let mut out = [0i8; 3];
    softmax_row_i8(&hard, &[3, 4, 2], &mut out).unwrap();
    assert_eq!(out, [-128, 127, -128]);
}

#[test]
fn partition_invariance() {
    let (rows, cols) = (13, 37);
    let mut rng = Rng::new(99);
    let params = SoftmaxParams::for_i8(QuantParams::new(0.07, -5).unwrap()).unwrap();
    let x8: Vec<i8> = (0..rows).flat_map(|_| logits_i8(&mut rng, cols)).collect();
    let xf = rng.vec_f32(rows * cols, -6.0, 6.0);
    let mut ref8 = vec![0i8; rows * cols];
    let mut reff = vec![0f32; rows * cols];
    softmax(&Sequential(1), &params, &x8, rows, cols, &mut ref8).unwrap();
    softmax(&Sequential(1), &SoftmaxF32, &xf, rows, cols, &mut reff).unwrap();
    for n in [2, 3, 7] {
        let mut o8 = vec![0i8; rows * cols];
        let mut of = vec![0f32; rows * cols];
        softmax(&Sequential(n), &params, &x8, rows, cols, &mut o8).unwrap();
        softmax(&Sequential(n), &SoftmaxF32, &xf, rows, cols, &mut of).unwrap();
        assert_eq!(o8, ref8, "int8, {n} parts");
        let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&of), bits(&reff), "f32, {n} parts");
    }
}

#[test]
fn bad_input() {
    let params = SoftmaxParams::for_i8(QuantParams::new(0.1, 0).unwrap()).unwrap();
    let ex = Sequential(2);
    let mut out = vec![0i8; 6];
    assert_eq!(
        softmax(&ex, &params, &[0; 5], 2, 3, &mut out),
        Err(Error::ShapeMismatch {
            what: "softmax.x",
            expected: 6,
            got: 5
        })
    );
    assert_eq!(
        softmax(&ex, &params, &[0; 6], 2, 3, &mut out[..4]),
        Err(Error::ShapeMismatch {
            what: "softmax.out",
            expected: 6,
            got: 4
        })
    );
    let mut outf = vec![0f32; 6];
    assert_eq!(
        softmax(&ex, &SoftmaxF32, &[0.0; 7], 2, 3, &mut outf),
        Err(Error::ShapeMismatch {
            what: "softmax.x",
            expected: 6,
            got: 7
        })
    );
    assert_eq!(
        softmax(&ex, &SoftmaxF32, &[0.0; 6], 3, 2, &mut outf[..5]),
        Err(Error::ShapeMismatch {
            what: "softmax.out",
            expected: 6,
            got: 5
        })
    );
    assert!(matches!(
        softmax_row_i8(&params, &[1, 2, 3], &mut [0; 2]),
        Err(Error::ShapeMismatch {
            what: "softmax.out",
            ..
        })
    ));
    assert!(matches!(
        softmax_row_i32(&params, &mut [1, 2, 3], &mut [0; 4]),
        Err(Error::ShapeMismatch {
            what: "softmax.out",
            ..
        })
    ));
    // Scales: non-positive, non-finite, too large.
    for s in [0.0, -1.0, f64::NAN, f64::INFINITY, 16.0, 1e9] {
        assert!(
            matches!(
                SoftmaxParams::for_i32(s),
                Err(Error::InvalidParameter {
                    what: "softmax.input_scale",
                    ..
                })
            ),
            "scale {s}"
        );
    }
    assert!(SoftmaxParams::for_i8(QuantParams {
        scale: 0.0,
        zero_point: 0
    })
    .is_err());
    assert!(SoftmaxParams::for_i8(QuantParams {
        scale: 0.1,
        zero_point: 300
    })
    .is_err());
    assert!(SoftmaxParams::for_i8(QuantParams {
        scale: 16.0,
        zero_point: 0
    })
    .is_err());
}

#[test]
fn empty_inputs() {
    let params = SoftmaxParams::for_i8(QuantParams::new(0.1, 0).unwrap()).unwrap();
    for (rows, cols) in [(0, 0), (0, 5), (4, 0)] {
        let mut o8: Vec<i8> = vec![];
        let mut of: Vec<f32> = vec![];
        softmax(&Sequential(3), &params, &[], rows, cols, &mut o8).unwrap();
        softmax(&Sequential(3), &SoftmaxF32, &[], rows, cols, &mut of).unwrap();
    }
    softmax_row_i8(&params, &[], &mut []).unwrap();
    softmax_row_i32(&params, &mut [], &mut []).unwrap();
    let mut empty: [f32; 0] = [];
    softmax_row_f32(&mut empty);
}

#[test]
fn nan_and_infinities_f32() {
    let cols = 4;
    let x = [
        1.0,
        f32::NAN,
        2.0,
        3.0, // NaN -> whole row NaN
        0.5,
        1.5,
        -0.5,
        0.0, // finite row: unaffected
        1.0,
        f32::INFINITY,
        0.0,
        0.0, // +inf -> NaN (inf - inf)
        f32::NEG_INFINITY,
        0.0,
        0.0,
        f32::NEG_INFINITY, // -inf -> probability 0
        f32::NEG_INFINITY,
        f32::NEG_INFINITY,
        f32::NEG_INFINITY,
        f32::NEG_INFINITY,
    ];
    let rows = x.len() / cols;
    let mut out = vec![0f32; x.len()];
    softmax(&Sequential(2), &SoftmaxF32, &x, rows, cols, &mut out).unwrap();
    assert!(out[0..4].iter().all(|v| v.is_nan()));
    let s: f32 = out[4..8].iter().sum();
    assert!((s - 1.0).abs() < 1e-6 && out[4..8].iter().all(|v| v.is_finite()));
    assert!(out[8..12].iter().all(|v| v.is_nan()));
    assert_eq!(&out[12..16], &[0.0, 0.5, 0.5, 0.0]);
    assert!(out[16..20].iter().all(|v| v.is_nan()));
}
