//! Tests of LayerNorm (f32, int8) and the exact integer square root, against
//! f64 evaluations with derived bounds, plus partition invariance, constant
//! rows, bad input, empty input and NaN.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use fourd_core::exec::{Sequential, SingleThread};
use fourd_core::fixedpoint::QuantParams;
use fourd_core::kernels::layer_norm::{
    isqrt_u64, layer_norm_f32, layer_norm_i8, LayerNormChannelI8, LayerNormF32, LayerNormI8,
    LAYER_NORM_MAX_CHANNELS,
};
use fourd_core::Error;
use fourd_testkit::rng::Rng;
use proptest::prelude::*;

const PARTS: [usize; 4] = [1, 2, 3, 7];
/// Relative precision of the f64 reference's handful of roundings per value
/// (beyond the terms bounded explicitly).
const F64_REL: f64 = 1.0 / (1u64 << 49) as f64;

fn log_uniform(rng: &mut Rng, lo: f64, hi: f64) -> f64 {
    (lo.ln() + (hi.ln() - lo.ln()) * rng.unit()).exp()
}

fn qp(scale: f32, zp: i32) -> QuantParams {
    QuantParams::new(scale, zp).unwrap()
}

fn isqrt_ok(n: u64, r: u64) -> bool {
    let (n, r) = (n as u128, r as u128);
    r * r <= n && n < (r + 1) * (r + 1)
}

#[test]
fn isqrt_exhaustive_small() {
    for n in 0..(1u64 << 22) {
        let r = isqrt_u64(n);
        assert!(isqrt_ok(n, r), "isqrt({n}) = {r}");
    }
}

#[test]
fn isqrt_edges_and_random_large() {
    for n in [
        u64::MAX,
        u64::MAX - 1,
        1 << 62,
        (1 << 62) - 1,
        1 << 63,
        (1 << 63) - 1,
    ] {
        assert!(isqrt_ok(n, isqrt_u64(n)), "{n}");
        assert_eq!(isqrt_u64(n), n.isqrt());
    }
    assert_eq!(isqrt_u64(u64::MAX), (1 << 32) - 1);
    let mut rng = Rng::new(77);
    for _ in 0..200_000 {
        // Random magnitudes: shift a random word right by 0..63 bits.
        let n = rng.next_u64() >> (rng.next_u64() % 64);
        let r = isqrt_u64(n);
        assert!(isqrt_ok(n, r), "isqrt({n}) = {r}");
        // f64 sqrt is within one of the exact root (n rounds to 53 bits).
        assert!((r as f64 - (n as f64).sqrt()).abs() <= 1.0, "{n}");
        assert_eq!(r, n.isqrt());
        // Perfect squares and their neighbours.
        let k = rng.next_u64() >> 32;
        let sq = k * k;
        assert_eq!(isqrt_u64(sq), k);
        if sq > 0 {
            assert_eq!(isqrt_u64(sq - 1), k - 1);
        }
        assert_eq!(isqrt_u64(sq + 2 * k), k); // (k+1)^2 - 1
    }
}

/// Owned data of an int8 LayerNorm case.
struct I8Case {
    c: usize,
    gamma: Vec<f32>,
    beta: Vec<f32>,
    eps: f32,
    input: QuantParams,
    output: QuantParams,
    storage: Vec<LayerNormChannelI8>,
}

impl I8Case {
    fn prepared(&mut self) -> LayerNormI8<'_> {
        LayerNormI8::prepare(
            &self.gamma,
            &self.beta,
            self.eps,
            self.input,
            self.output,
            &mut self.storage,
        )
        .unwrap()
    }
}

fn gen_i8_case(rng: &mut Rng, c: usize) -> I8Case {
    let gamma: Vec<f32> = (0..c).map(|_| rng.uniform(-2.0, 2.0)).collect();
    let beta: Vec<f32> = (0..c).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let eps = if rng.unit() < 0.2 {
        0.0
    } else {
        log_uniform(rng, 1e-6, 1e-2) as f32
    };
    let input = qp(
        log_uniform(rng, 1e-3, 0.2) as f32,
        rng.range_i64(-128, 127) as i32,
    );
    // Outputs mostly in range: |y| <~ 3 |gamma| + |beta|.
    let out_scale = (7.0 / 127.0 * log_uniform(rng, 0.3, 3.0)) as f32;
    let output = qp(out_scale, rng.range_i64(-30, 30) as i32);
    I8Case {
        c,
        gamma,
        beta,
        eps,
        input,
        output,
        storage: vec![LayerNormChannelI8::default(); c],
    }
}

/// Rows of `c` int8 values with a per-row spread (0 = constant row).
fn gen_rows(rng: &mut Rng, rows: usize, c: usize) -> Vec<i8> {
    let mut x = Vec::with_capacity(rows * c);
    for _ in 0..rows {
        let spread = [0i64, 1, 3, 20, 127][rng.range_i64(0, 4) as usize];
        let center = rng.range_i64(-128 + spread, 127 - spread);
        for _ in 0..c {
            x.push((center + rng.range_i64(-spread, spread)) as i8);
        }
    }
    x
}

/// int8 LayerNorm vs the f64 LayerNorm of the dequantised input.
///
/// Bound (derived in `core/src/kernels/layer_norm.rs`), output LSB, with
/// `g = |gamma| / s_out` and `n` the exact normalised value:
/// `1/2 + 2^-12 + g 2^-25 + g |n| 2^-21`, plus the reference's own f64
/// rounding: the dequantised values and their sum are exact in f64 (integer
/// sums below 2^21 times a 24-bit scale), the variance is a sum of `C`
/// positive rounded terms (`gamma_C` relative), so `n` is within
/// `|n| (C + 8) 2^-53`; the affine map adds `F64_REL (g + |beta / s_out|)`.
/// Both sides saturated to [-128, 127].
fn check_i8(case: &I8Case, rows: usize, x: &[i8], y: &[i8]) {
    let c = case.c;
    let (s_in, zp_in) = (case.input.scale as f64, case.input.zero_point);
    let (s_out, zp_out) = (case.output.scale as f64, case.output.zero_point as f64);
    for r in 0..rows {
        let xr: Vec<f64> = x[r * c..(r + 1) * c]
            .iter()
            .map(|&q| s_in * (q as i32 - zp_in) as f64)
            .collect();
        let mean = xr.iter().sum::<f64>() / c as f64;
        let var = xr.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / c as f64;
        let denom = var + case.eps as f64;
        for i in 0..c {
            let n = if denom > 0.0 {
                (xr[i] - mean) / denom.sqrt()
            } else {
                0.0
            };
            let yv = case.gamma[i] as f64 * n + case.beta[i] as f64;
            let want = (yv / s_out + zp_out).clamp(-128.0, 127.0);
            let g = (case.gamma[i] as f64).abs() / s_out;
            let bound = 0.5
                + 2f64.powi(-12)
                + g * 2f64.powi(-25)
                + g * n.abs() * 2f64.powi(-21)
                + g * n.abs() * (c + 8) as f64 * 2f64.powi(-53)
                + F64_REL * (g + (case.beta[i] as f64 / s_out).abs());
            let got = y[r * c + i] as f64;
            assert!(
                (got - want).abs() <= bound,
                "row {r} ch {i}: got {got}, want {want} +- {bound} (n {n}, g {g})"
            );
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn layer_norm_i8_matches_f64(seed in any::<u64>(), c in 1usize..80, rows in 0usize..7) {
        let mut rng = Rng::new(seed);
        let mut case = gen_i8_case(&mut rng, c);
        let x = gen_rows(&mut rng, rows, c);
        let mut y = vec![0i8; rows * c];
        {
            let ln = case.prepared();
            layer_norm_i8(&SingleThread, &ln, rows, &x, &mut y).unwrap();
        }
        check_i8(&case, rows, &x, &y);
    }

    /// f32 LayerNorm vs an independent f64 evaluation (reverse summation
    /// order). Both evaluate in f64; each is within
    /// `e64 = |gamma| (gamma_C Mabs / sigma + |n| gamma_{C+4}) + 2u (|gamma n| + |beta|)`
    /// of the exact value (`u = 2^-53`, `gamma_k = k u / (1 - k u)`,
    /// `Mabs = mean |x|`, `sigma = sqrt(var + eps)`: recursive sums for the
    /// mean and variance, one rounding each for the difference, sqrt,
    /// division and the affine map). The kernel then rounds once to f32:
    /// `|y - ref| <= 2^-24 |ref| + 2 e64 (1 + 2^-24)`.
    #[test]
    fn layer_norm_f32_matches_f64(seed in any::<u64>(), c in 1usize..100, rows in 0usize..6) {
        let mut rng = Rng::new(seed);
        let gamma: Vec<f32> = (0..c).map(|_| rng.uniform(-2.0, 2.0)).collect();
        let beta: Vec<f32> = (0..c).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let eps = if rng.unit() < 0.3 { 0.0 } else { log_uniform(&mut rng, 1e-8, 1e-3) as f32 };
        let mut x = Vec::new();
        for _ in 0..rows {
            let offset = rng.uniform(-10.0, 10.0) as f64;
            let scale = log_uniform(&mut rng, 1e-3, 10.0);
            for _ in 0..c {
                x.push((offset + scale * rng.normal()) as f32);
            }
        }
        let ln = LayerNormF32::new(&gamma, &beta, eps).unwrap();
        let mut y = vec![0f32; rows * c];
        layer_norm_f32(&Sequential(2), &ln, rows, &x, &mut y).unwrap();
        let u = 2f64.powi(-53);
        let gam = |k: usize| k as f64 * u / (1.0 - k as f64 * u);
        for r in 0..rows {
            let xr: Vec<f64> = x[r * c..(r + 1) * c].iter().map(|&v| v as f64).collect();
            let mean = xr.iter().rev().sum::<f64>() / c as f64;
            let var = xr.iter().rev().map(|v| (v - mean) * (v - mean)).sum::<f64>() / c as f64;
            let sigma = (var + eps as f64).sqrt();
            let mabs = xr.iter().map(|v| v.abs()).sum::<f64>() / c as f64;
            for i in 0..c {
                let n = if sigma > 0.0 { (xr[i] - mean) / sigma } else { 0.0 };
                let (g, b) = (gamma[i] as f64, beta[i] as f64);
                let want = g * n + b;
                let e64 = g.abs() * (gam(c) * mabs / sigma + n.abs() * gam(c + 4))
                    + 2.0 * u * (g.abs() * n.abs() + b.abs());
                let bound = 2f64.powi(-24) * want.abs() + 2.0 * e64 * (1.0 + 2f64.powi(-24));
                let got = y[r * c + i] as f64;
                prop_assert!((got - want).abs() <= bound, "row {r} ch {i}: {got} vs {want} +- {bound}");
            }
        }
    }
}

#[test]
fn layer_norm_i8_max_channels_extremes() {
    // The largest supported row with extreme alternating values and the
    // largest allowed gamma exercise every accumulator bound (overflow
    // checks are on in the test profile).
    let c = LAYER_NORM_MAX_CHANNELS;
    let mut rng = Rng::new(3);
    let mut case = gen_i8_case(&mut rng, c);
    case.eps = 0.0;
    for (i, g) in case.gamma.iter_mut().enumerate() {
        *g = if i % 2 == 0 { 1.0 } else { -1.0 };
    }
    case.output = qp(1.0 / 64.0, 0);
    let rows = 3;
    let mut x = vec![0i8; rows * c];
    for i in 0..c {
        x[i] = if i % 2 == 0 { -128 } else { 127 };
        x[c + i] = if i == 17 { 127 } else { -128 }; // one outlier: |n| = sqrt(C - 1)
        x[2 * c + i] = (i % 256) as i8;
    }
    let mut y = vec![0i8; rows * c];
    {
        let ln = case.prepared();
        layer_norm_i8(&Sequential(3), &ln, rows, &x, &mut y).unwrap();
    }
    check_i8(&case, rows, &x, &y);
    // The outlier saturates (n ~ 90.5, y ~ 5790 LSB).
    assert_eq!(y[c + 17], -128);
}

#[test]
fn constant_rows_give_beta() {
    let c = 16;
    let gamma = vec![1.5f32; c];
    let beta: Vec<f32> = (0..c).map(|i| i as f32 * 0.1 - 0.8).collect();
    for eps in [0.0f32, 1e-5] {
        // f32: exactly beta, never NaN.
        let ln = LayerNormF32::new(&gamma, &beta, eps).unwrap();
        let x = vec![3.25f32; 2 * c];
        let mut y = vec![f32::NAN; 2 * c];
        layer_norm_f32(&SingleThread, &ln, 2, &x, &mut y).unwrap();
        for (i, v) in y.iter().enumerate() {
            assert_eq!(*v, beta[i % c], "eps {eps}");
        }
        // int8: the quantised beta (within 1/2 + 2^-13 LSB).
        let out = qp(0.01, 3);
        let mut st = vec![LayerNormChannelI8::default(); c];
        let lni = LayerNormI8::prepare(&gamma, &beta, eps, qp(0.05, -7), out, &mut st).unwrap();
        for q in [-128i8, -7, 0, 127] {
            let xi = vec![q; c];
            let mut yi = vec![0i8; c];
            layer_norm_i8(&SingleThread, &lni, 1, &xi, &mut yi).unwrap();
            for i in 0..c {
                let want = beta[i] as f64 / out.scale as f64 + 3.0;
                assert!(
                    (yi[i] as f64 - want).abs() <= 0.5 + 2f64.powi(-13),
                    "{q} {i}"
                );
            }
        }
    }
}

#[test]
fn layer_norm_partition_invariance() {
    let mut rng = Rng::new(12);
    let (c, rows) = (48, 57);
    let mut case = gen_i8_case(&mut rng, c);
    let x = gen_rows(&mut rng, rows, c);
    let ln = case.prepared();
    let mut want = vec![0i8; rows * c];
    layer_norm_i8(&Sequential(1), &ln, rows, &x, &mut want).unwrap();
    let xf = rng.vec_f32(rows * c, -2.0, 5.0);
    let g = rng.vec_f32(c, -1.0, 1.0);
    let b = rng.vec_f32(c, -1.0, 1.0);
    let lf = LayerNormF32::new(&g, &b, 1e-5).unwrap();
    let mut wantf = vec![0f32; rows * c];
    layer_norm_f32(&Sequential(1), &lf, rows, &xf, &mut wantf).unwrap();
    for n in PARTS {
        let mut y = vec![0i8; rows * c];
        layer_norm_i8(&Sequential(n), &ln, rows, &x, &mut y).unwrap();
        assert_eq!(y, want, "{n} parts");
        let mut yf = vec![0f32; rows * c];
        layer_norm_f32(&Sequential(n), &lf, rows, &xf, &mut yf).unwrap();
        assert!(
            yf.iter()
                .zip(&wantf)
                .all(|(p, q)| p.to_bits() == q.to_bits()),
            "f32 {n} parts"
        );
    }
}

#[test]
fn layer_norm_bad_input() {
    let g = [1.0f32; 4];
    let b = [0.0f32; 4];
    let (pi, po) = (qp(0.1, 0), qp(0.05, 0));
    let mut st = vec![LayerNormChannelI8::default(); 4];
    assert_eq!(
        LayerNormI8::prepare(&g[..3], &b, 1e-5, pi, po, &mut st).err(),
        Some(Error::ShapeMismatch {
            what: "layer_norm.gamma",
            expected: 4,
            got: 3
        })
    );
    assert_eq!(
        LayerNormI8::prepare(&g, &b[..2], 1e-5, pi, po, &mut st).err(),
        Some(Error::ShapeMismatch {
            what: "layer_norm.beta",
            expected: 4,
            got: 2
        })
    );
    assert_eq!(
        LayerNormI8::prepare(&[1.0, f32::NAN, 1.0, 1.0], &b, 1e-5, pi, po, &mut st).err(),
        Some(Error::NonFinite {
            what: "layer_norm.gamma",
            index: 1
        })
    );
    assert_eq!(
        LayerNormI8::prepare(&g, &b, f32::INFINITY, pi, po, &mut st).err(),
        Some(Error::NonFinite {
            what: "layer_norm.eps",
            index: 0
        })
    );
    assert!(matches!(
        LayerNormI8::prepare(&g, &b, -1e-5, pi, po, &mut st),
        Err(Error::InvalidParameter {
            what: "layer_norm.eps",
            ..
        })
    ));
    // eps / s_in^2 * C^2 * 2^20 > 2^62.
    assert!(matches!(
        LayerNormI8::prepare(&g, &b, 1e10, qp(1e-6, 0), po, &mut st),
        Err(Error::InvalidParameter {
            what: "layer_norm.eps",
            ..
        })
    ));
    // gamma / s_out * (sqrt(C) + 1) >= 2^19.
    assert!(matches!(
        LayerNormI8::prepare(&[1.0, 1.0, 1.0, 1e5], &b, 1e-5, pi, qp(0.05, 0), &mut st),
        Err(Error::InvalidParameter {
            what: "layer_norm.gamma",
            ..
        })
    ));
    assert!(matches!(
        LayerNormI8::prepare(&g, &[0.0, 0.0, 1e5, 0.0], 1e-5, pi, po, &mut st),
        Err(Error::InvalidParameter {
            what: "layer_norm.beta",
            ..
        })
    ));
    assert!(matches!(
        LayerNormI8::prepare(
            &g,
            &b,
            1e-5,
            QuantParams {
                scale: -1.0,
                zero_point: 0
            },
            po,
            &mut st
        ),
        Err(Error::InvalidParameter {
            what: "layer_norm.input",
            ..
        })
    ));
    let big = LAYER_NORM_MAX_CHANNELS + 1;
    let mut st_big = vec![LayerNormChannelI8::default(); big];
    assert_eq!(
        LayerNormI8::prepare(&vec![1.0; big], &vec![0.0; big], 1e-5, pi, po, &mut st_big).err(),
        Some(Error::CapacityExceeded {
            what: "layer_norm.channels",
            capacity: LAYER_NORM_MAX_CHANNELS,
            requested: big
        })
    );
    assert!(matches!(
        LayerNormI8::new(&st, (1 << 62) + 1),
        Err(Error::InvalidParameter {
            what: "layer_norm.eps",
            ..
        })
    ));
    let ln = LayerNormI8::prepare(&g, &b, 1e-5, pi, po, &mut st).unwrap();
    assert_eq!(
        layer_norm_i8(&SingleThread, &ln, 2, &[0; 7], &mut [0; 8]),
        Err(Error::ShapeMismatch {
            what: "layer_norm.x",
            expected: 8,
            got: 7
        })
    );
    assert_eq!(
        layer_norm_i8(&SingleThread, &ln, 2, &[0; 8], &mut [0; 9]),
        Err(Error::ShapeMismatch {
            what: "layer_norm.out",
            expected: 8,
            got: 9
        })
    );
    assert_eq!(
        LayerNormF32::new(&g, &b[..3], 0.0).err(),
        Some(Error::ShapeMismatch {
            what: "layer_norm.beta",
            expected: 4,
            got: 3
        })
    );
    assert_eq!(
        LayerNormF32::new(&g, &b, f32::NAN).err(),
        Some(Error::NonFinite {
            what: "layer_norm.eps",
            index: 0
        })
    );
    let lf = LayerNormF32::new(&g, &b, 0.0).unwrap();
    assert_eq!(
        layer_norm_f32(&SingleThread, &lf, 1, &[0.0; 3], &mut [0.0; 4]),
        Err(Error::ShapeMismatch {
            what: "layer_norm.x",
            expected: 4,
            got: 3
        })
    );
}

#[test]
fn layer_norm_empty() {
    let mut st: Vec<LayerNormChannelI8> = vec![];
    let ln = LayerNormI8::prepare(&[], &[], 1e-5, qp(0.1, 0), qp(0.1, 0), &mut st).unwrap();
    // Zero channels: any number of (empty) rows.
    assert_eq!(layer_norm_i8(&Sequential(3), &ln, 5, &[], &mut []), Ok(()));
    let lf = LayerNormF32::new(&[], &[], 0.0).unwrap();
    assert_eq!(layer_norm_f32(&Sequential(3), &lf, 5, &[], &mut []), Ok(()));
    // Zero rows.
    let g = [1.0f32; 3];
    let lf = LayerNormF32::new(&g, &g, 0.0).unwrap();
    assert_eq!(layer_norm_f32(&Sequential(2), &lf, 0, &[], &mut []), Ok(()));
    let mut st = vec![LayerNormChannelI8::default(); 3];
    let ln = LayerNormI8::prepare(&g, &g, 0.0, qp(0.1, 0), qp(0.1, 0), &mut st).unwrap();
    assert_eq!(layer_norm_i8(&Sequential(2), &ln, 0, &[], &mut []), Ok(()));
}

#[test]
fn layer_norm_f32_nan_and_inf() {
    // A NaN or infinite element makes its whole row NaN; other rows are
    // unaffected.
    let c = 5;
    let g = [1.0f32; 5];
    let b = [0.5f32; 5];
    let lf = LayerNormF32::new(&g, &b, 1e-5).unwrap();
    let mut x: Vec<f32> = (0..3 * c).map(|i| i as f32).collect();
    x[1] = f32::NAN;
    x[2 * c + 3] = f32::INFINITY;
    let mut y = vec![0f32; 3 * c];
    layer_norm_f32(&Sequential(3), &lf, 3, &x, &mut y).unwrap();
    assert!(y[..c].iter().all(|v| v.is_nan()));
    assert!(y[c..2 * c].iter().all(|v| v.is_finite()));
    assert!(y[2 * c..].iter().all(|v| v.is_nan()));
    // Non-finite gamma propagates to its channel only.
    let g2 = [1.0, f32::NAN, 1.0, 1.0, 1.0];
    let lf2 = LayerNormF32::new(&g2, &b, 1e-5).unwrap();
    let mut y2 = vec![0f32; c];
    layer_norm_f32(&SingleThread, &lf2, 1, &x[c..2 * c], &mut y2).unwrap();
    assert!(y2[1].is_nan() && y2.iter().enumerate().all(|(i, v)| i == 1 || v.is_finite()));
}
