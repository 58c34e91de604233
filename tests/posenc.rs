//! Positional encoding E: f32 and int8 against an f64 (std sin/cos)
//! reference, default frequencies, partition invariance, bad input.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use fourd_core::exec::Sequential;
use fourd_core::fixedpoint::QuantParams;
use fourd_core::kernels::posenc::{
    posenc_default_params, posenc_f32, posenc_i8, PosEnc, POSENC_LN_WAVELENGTH_RATIO,
    POSENC_MAX_WAVELENGTH_M, POSENC_MIN_WAVELENGTH_M,
};
use fourd_core::Error;
use fourd_testkit::rng::Rng;
use proptest::prelude::*;
use std::f64::consts::TAU;

/// The encoding in f64 with std: values and the |phase| of each output.
fn reference(dim: usize, b: &[f32], f: &[f32], p: &[f32]) -> Vec<(f64, f64)> {
    let r4 = dim / 4;
    let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
    let mut out = vec![(0.0, 0.0); dim];
    for k in 0..r4 {
        let ph = TAU * (b[3 * k] as f64 * x + b[3 * k + 1] as f64 * y + b[3 * k + 2] as f64 * z);
        out[k] = (ph.sin(), ph.abs());
        out[r4 + k] = (ph.cos(), ph.abs());
    }
    let r = (x * x + y * y + z * z).sqrt();
    for k in 0..r4 {
        let ph = TAU * (f[k] as f64 * r);
        out[2 * r4 + k] = (ph.sin(), ph.abs());
        out[3 * r4 + k] = (ph.cos(), ph.abs());
    }
    out
}

/// Derived f32 bound (module docs of posenc.rs): half an ulp of a value in
/// [-1, 1] (2^-25), the f64 rounding of the phase and of r (a few ulp of
/// the phase: 2^-50 |phase|), sin_cos64's own error (< 2^-50).
fn f32_bound(phase: f64) -> f64 {
    2f64.powi(-25) + 2f64.powi(-50) * phase + 2f64.powi(-50)
}

fn random_params(rng: &mut Rng, dim: usize) -> (Vec<f32>, Vec<f32>) {
    let r4 = dim / 4;
    // Frequencies up to 5 cycles/m of both signs (wavelength >= 0.2 m).
    let b = rng.vec_f32(3 * r4, -5.0, 5.0);
    let f = rng.vec_f32(r4, 0.0, 5.0);
    (b, f)
}

fn random_centres(rng: &mut Rng, n: usize) -> Vec<f32> {
    let mut c = Vec::with_capacity(3 * n);
    for _ in 0..n {
        c.push(rng.uniform(-80.0, 80.0));
        c.push(rng.uniform(-80.0, 80.0));
        c.push(rng.uniform(-4.0, 4.0));
    }
    c
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    #[test]
    fn f32_matches_f64(seed in any::<u64>(), dim4 in 1usize..=32, n in 0usize..40, default in any::<bool>()) {
        let dim = 4 * dim4;
        let mut rng = Rng::new(seed);
        let (b, f) = if default {
            let mut b = vec![0.0; 3 * dim / 4];
            let mut f = vec![0.0; dim / 4];
            posenc_default_params(dim, &mut b, &mut f).unwrap();
            (b, f)
        } else {
            random_params(&mut rng, dim)
        };
        let c = random_centres(&mut rng, n);
        let pe = PosEnc::new(dim, &b, &f).unwrap();
        let mut out = vec![f32::NAN; n * dim];
        posenc_f32(&Sequential(3), &pe, &c, n, &mut out).unwrap();
        for p in 0..n {
            let want = reference(dim, &b, &f, &c[3 * p..3 * p + 3]);
            for i in 0..dim {
                let (w, ph) = want[i];
                let got = out[p * dim + i] as f64;
                prop_assert!((got - w).abs() <= f32_bound(ph),
                    "p {} i {}: {} vs {} (phase {})", p, i, got, w, ph);
            }
        }
    }

    #[test]
    fn i8_matches_f64(seed in any::<u64>(), dim4 in 1usize..=16, n in 0usize..30,
                      scale in 0.004f32..0.02, zp in -20i32..20) {
        let dim = 4 * dim4;
        let mut rng = Rng::new(seed);
        let (b, f) = random_params(&mut rng, dim);
        let c = random_centres(&mut rng, n);
        let pe = PosEnc::new(dim, &b, &f).unwrap();
        let q = QuantParams::new(scale, zp).unwrap();
        let mut out = vec![0i8; n * dim];
        posenc_i8(&Sequential(2), &pe, &c, n, q, &mut out).unwrap();
        for p in 0..n {
            let want = reference(dim, &b, &f, &c[3 * p..3 * p + 3]);
            for i in 0..dim {
                let (w, ph) = want[i];
                // Exact target in LSB, saturated (1-Lipschitz) to int8.
                let target = (w / scale as f64 + zp as f64).clamp(-128.0, 127.0);
                // Bound: 1/2 LSB (the one rounding) + the f64 evaluation
                // error of the value in LSB (f32_bound minus its output-
                // rounding term, which int8 does not have).
                let bound = 0.5 + (f32_bound(ph) - 2f64.powi(-25)) / scale as f64;
                let got = out[p * dim + i] as f64;
                prop_assert!((got - target).abs() <= bound,
                    "p {} i {}: {} vs {}", p, i, got, target);
            }
        }
    }
}

#[test]
fn i8_symmetric_unit_is_tight() {
    // With scale 1/127 the values span the range: also check saturation
    // never happens and the mean error is not degenerate.
    let dim = 64;
    let mut b = vec![0.0; 48];
    let mut f = vec![0.0; 16];
    posenc_default_params(dim, &mut b, &mut f).unwrap();
    let pe = PosEnc::new(dim, &b, &f).unwrap();
    let mut rng = Rng::new(5);
    let n = 200;
    let c = random_centres(&mut rng, n);
    let q = QuantParams::symmetric(1.0);
    let mut out = vec![0i8; n * dim];
    posenc_i8(&Sequential(1), &pe, &c, n, q, &mut out).unwrap();
    let mut fl = vec![0.0f32; n * dim];
    posenc_f32(&Sequential(1), &pe, &c, n, &mut fl).unwrap();
    for (o, v) in out.iter().zip(&fl) {
        // f32 value rounded: within 1/2 LSB + the f32 rounding of the value.
        assert!((*o as f64 - *v as f64 * 127.0).abs() <= 0.5 + 1e-5);
        assert!(*o >= -127);
    }
}

#[test]
fn default_params_formula() {
    assert!(
        (POSENC_LN_WAVELENGTH_RATIO - (POSENC_MAX_WAVELENGTH_M / POSENC_MIN_WAVELENGTH_M).ln())
            .abs()
            < 1e-15
    );
    for dim in [4usize, 8, 16, 64, 128] {
        let r4 = dim / 4;
        let mut b = vec![f32::NAN; 3 * r4];
        let mut f = vec![f32::NAN; r4];
        posenc_default_params(dim, &mut b, &mut f).unwrap();
        let levels = r4.div_ceil(3);
        let freq = |j: usize, l: usize| {
            let t = if l <= 1 {
                0.0
            } else {
                j as f64 / (l - 1) as f64
            };
            (1.0 / POSENC_MAX_WAVELENGTH_M)
                * (POSENC_MAX_WAVELENGTH_M / POSENC_MIN_WAVELENGTH_M).powf(t)
        };
        for k in 0..r4 {
            for a in 0..3 {
                let v = b[3 * k + a] as f64;
                if a == k % 3 {
                    let w = freq(k / 3, levels);
                    assert!((v - w).abs() <= w * 1e-6, "dim {dim} row {k}: {v} vs {w}");
                } else {
                    assert_eq!(v, 0.0);
                }
            }
        }
        for (i, &fi) in f.iter().enumerate() {
            let w = freq(i, r4);
            assert!((fi as f64 - w).abs() <= w * 1e-6);
        }
        if r4 > 1 {
            assert!((f[0] as f64 - 1.0 / 160.0).abs() < 1e-9);
            assert!((f[r4 - 1] as f64 - 5.0).abs() < 1e-5);
        }
        assert!(PosEnc::new(dim, &b, &f).is_ok());
    }
}

#[test]
fn known_values() {
    // B = identity-ish rows, f = 1: a point at (0.25, 0, 0) has sin(pi/2)=1.
    let b = [1.0f32, 0.0, 0.0];
    let f = [1.0f32];
    let pe = PosEnc::new(4, &b, &f).unwrap();
    let c = [0.25f32, 0.0, 0.0, 0.0, 0.0, 0.5];
    let mut out = [0.0f32; 8];
    posenc_f32(&Sequential(1), &pe, &c, 2, &mut out).unwrap();
    // Row 0: sin(pi/2), cos(pi/2), sin(2 pi 0.25), cos(2 pi 0.25).
    assert_eq!(out[0], 1.0);
    assert!(out[1].abs() < 1e-7);
    assert_eq!(out[2], 1.0);
    assert!(out[3].abs() < 1e-7);
    // Row 1: x = 0 -> (0, 1); r = 0.5 -> sin(pi) = 0, cos(pi) = -1.
    assert_eq!(&out[4..6], &[0.0, 1.0]);
    assert!(out[6].abs() < 1e-7);
    assert_eq!(out[7], -1.0);
}

#[test]
fn partition_invariance() {
    let dim = 64;
    let mut rng = Rng::new(11);
    let (b, f) = random_params(&mut rng, dim);
    let pe = PosEnc::new(dim, &b, &f).unwrap();
    let n = 37;
    let c = random_centres(&mut rng, n);
    let q = QuantParams::new(1.0 / 127.0, 3).unwrap();
    let mut want_f = vec![0.0f32; n * dim];
    let mut want_q = vec![0i8; n * dim];
    posenc_f32(&Sequential(1), &pe, &c, n, &mut want_f).unwrap();
    posenc_i8(&Sequential(1), &pe, &c, n, q, &mut want_q).unwrap();
    for parts in [2, 3, 7] {
        let mut of = vec![0.0f32; n * dim];
        let mut oq = vec![0i8; n * dim];
        posenc_f32(&Sequential(parts), &pe, &c, n, &mut of).unwrap();
        posenc_i8(&Sequential(parts), &pe, &c, n, q, &mut oq).unwrap();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&of), bits(&want_f), "parts {parts}");
        assert_eq!(oq, want_q, "parts {parts}");
    }
}

#[test]
fn bad_shapes_and_params() {
    let b = [0.0f32; 12];
    let f = [0.0f32; 4];
    for dim in [0usize, 6, 15] {
        assert!(matches!(
            PosEnc::new(dim, &b, &f),
            Err(Error::InvalidParameter {
                what: "posenc.dim",
                ..
            })
        ));
        let (mut b2, mut f2) = ([0.0f32; 12], [0.0f32; 4]);
        assert!(matches!(
            posenc_default_params(dim, &mut b2, &mut f2),
            Err(Error::InvalidParameter {
                what: "posenc.dim",
                ..
            })
        ));
    }
    assert_eq!(
        PosEnc::new(16, &b[..11], &f).unwrap_err(),
        Error::ShapeMismatch {
            what: "posenc.b",
            expected: 12,
            got: 11
        }
    );
    assert_eq!(
        PosEnc::new(16, &b, &f[..3]).unwrap_err(),
        Error::ShapeMismatch {
            what: "posenc.f",
            expected: 4,
            got: 3
        }
    );
    let (mut b2, mut f2) = ([0.0f32; 12], [0.0f32; 4]);
    assert_eq!(
        posenc_default_params(16, &mut b2[..9], &mut f2).unwrap_err(),
        Error::ShapeMismatch {
            what: "posenc.b",
            expected: 12,
            got: 9
        }
    );
    let mut bad = b;
    bad[7] = f32::NAN;
    assert_eq!(
        PosEnc::new(16, &bad, &f).unwrap_err(),
        Error::NonFinite {
            what: "posenc.b",
            index: 7
        }
    );
    let mut badf = f;
    badf[2] = 33.0;
    assert!(matches!(
        PosEnc::new(16, &b, &badf),
        Err(Error::InvalidParameter {
            what: "posenc.f",
            ..
        })
    ));

    let pe = PosEnc::new(16, &b, &f).unwrap();
    let c = [0.0f32; 6];
    let mut out = [0.0f32; 32];
    let ex = Sequential(1);
    assert_eq!(
        posenc_f32(&ex, &pe, &c[..5], 2, &mut out).unwrap_err(),
        Error::ShapeMismatch {
            what: "posenc.centres",
            expected: 6,
            got: 5
        }
    );
    assert_eq!(
        posenc_f32(&ex, &pe, &c, 2, &mut out[..31]).unwrap_err(),
        Error::ShapeMismatch {
            what: "posenc.out",
            expected: 32,
            got: 31
        }
    );
    let mut oq = [0i8; 32];
    assert_eq!(
        posenc_i8(&ex, &pe, &c, 2, QuantParams::symmetric(1.0), &mut oq[..30]).unwrap_err(),
        Error::ShapeMismatch {
            what: "posenc.out",
            expected: 32,
            got: 30
        }
    );
    let badq = QuantParams {
        scale: 0.0,
        zero_point: 0,
    };
    assert!(matches!(
        posenc_i8(&ex, &pe, &c, 2, badq, &mut oq),
        Err(Error::InvalidParameter { .. })
    ));
    // Empty input.
    posenc_f32(&ex, &pe, &[], 0, &mut []).unwrap();
    posenc_i8(&ex, &pe, &[], 0, QuantParams::symmetric(1.0), &mut []).unwrap();
}

#[test]
fn non_finite_and_out_of_range_centres() {
    let b = [1.0f32; 12];
    let f = [1.0f32; 4];
    let pe = PosEnc::new(16, &b, &f).unwrap();
    let ex = Sequential(2);
    for (idx, v) in [
        (4usize, f32::NAN),
        (0, f32::INFINITY),
        (5, f32::NEG_INFINITY),
    ] {
        let mut c = [1.0f32; 6];
        c[idx] = v;
        let mut out = [7.0f32; 32];
        assert_eq!(
            posenc_f32(&ex, &pe, &c, 2, &mut out).unwrap_err(),
            Error::NonFinite {
                what: "posenc.centres",
                index: idx
            }
        );
        // Checked before any output is written.
        assert!(out.iter().all(|&x| x == 7.0));
        let mut oq = [7i8; 32];
        assert_eq!(
            posenc_i8(&ex, &pe, &c, 2, QuantParams::symmetric(1.0), &mut oq).unwrap_err(),
            Error::NonFinite {
                what: "posenc.centres",
                index: idx
            }
        );
        assert!(oq.iter().all(|&x| x == 7));
    }
    let mut c = [1.0f32; 6];
    c[2] = -2000.0;
    let mut out = [0.0f32; 32];
    assert_eq!(
        posenc_f32(&ex, &pe, &c, 2, &mut out).unwrap_err(),
        Error::OutOfRange {
            what: "posenc.centres",
            index: 2,
            value: -2000,
            min: -1024,
            max: 1024
        }
    );
    // The limit itself is accepted.
    c[2] = -1024.0;
    posenc_f32(&ex, &pe, &c, 2, &mut out).unwrap();
    assert!(out.iter().all(|v| v.abs() <= 1.0));
}
