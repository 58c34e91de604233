//! Image-encoder kernels: conv2d, max-pool and the FPN upsample-add, int8 and
//! f32, against direct f64 evaluations of the (dequantised) math.
//!
//! Error bounds (derived in the kernel module docs; restated where used):
//! - conv2d int8, no residual: one requant rounding (1/2 LSB) plus the Q0.31
//!   rounding of the multiplier (relative 2^-31 of |y|/s_out).
//! - conv2d int8 with residual: 1/2 (final rounding) + 2 * 2^-13 (each term
//!   rounded to Q19.12) + 2^-31 (|y_conv| + |y_res|)/s_out.
//! - upsample-add int8: 1/2 + 2 * 2^-13 + 2^-31 (|y_lat| + |y_coarse|)/s_out.
//! - max-pool int8 and f32: exact.
//! - f32 conv: gamma_n * sum|terms| with n = k*k*c_in + 2 terms (products,
//!   bias, residual), gamma_n = n u / (1 - n u), u = 2^-24 (Higham, recursive
//!   summation of rounded products).
//! - f32 upsample-add: one rounding, u * |y|.
//!
//! All comparisons are after the (1-Lipschitz) ReLU and int8 saturation
//! clamps, which cannot increase an error. The f64 evaluation itself is
//! exact to ~1e-12 LSB at these sizes (|y| < 2^20 LSB, 2^-52 relative per
//! operation); `F64_EVAL` covers it.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

#[macro_use]
#[path = "support/asserts.rs"]
mod asserts;
use asserts::bits;

use fourd_core::arena::{Arena, ArenaBuffer, ArenaPlan};
use fourd_core::exec::Sequential;
use fourd_core::fixedpoint::{Activation, Lut256, QuantParams, Requant};
use fourd_core::kernels::conv2d::{
    conv2d_i8_prepare_plan, conv_out_dim, Conv2dF32, Conv2dI8, Conv2dI8Config, Conv2dShape,
};
use fourd_core::kernels::epilogue::{ActI8, I8LayerConfig};
use fourd_core::kernels::pool::{max_pool2d_f32, max_pool2d_i8, MaxPool2dShape};
use fourd_core::kernels::upsample::{
    upsample2x_add, Upsample2xAddF32, Upsample2xAddI8, Upsample2xShape,
};
use fourd_core::Error;
use fourd_testkit::rng::Rng;
use proptest::prelude::*;

const F64_EVAL: f64 = 1e-9;
const Q31: f64 = 1.0 / 2_147_483_648.0; // 2^-31
const Q13: f64 = 1.0 / 8192.0; // 2^-13
const U32: f64 = 1.0 / 16_777_216.0; // 2^-24, f32 unit roundoff

// ---------------------------------------------------------------------------
// f64 references (signed coordinates, written independently of the kernels)
// ---------------------------------------------------------------------------

/// Direct convolution in f64. Returns (y = bias + conv [+ residual] before
/// activation, sum of |terms|). `x`: h*w*c_in, `w`: [c_out][k][k][c_in].
fn conv_ref(
    s: &Conv2dShape,
    x: &[f64],
    w: &[f64],
    b: Option<&[f64]>,
    r: Option<&[f64]>,
) -> (Vec<f64>, Vec<f64>) {
    let oh = conv_out_dim(s.h, s.k, s.stride, s.pad).unwrap();
    let ow = conv_out_dim(s.w, s.k, s.stride, s.pad).unwrap();
    let mut y = vec![0.0; oh * ow * s.c_out];
    let mut a = vec![0.0; oh * ow * s.c_out];
    for oy in 0..oh {
        for ox in 0..ow {
            for co in 0..s.c_out {
                let mut acc = b.map_or(0.0, |b| b[co]);
                let mut abs = acc.abs();
                for ky in 0..s.k {
                    for kx in 0..s.k {
                        let iy = (oy * s.stride + ky) as i64 - s.pad as i64;
                        let ix = (ox * s.stride + kx) as i64 - s.pad as i64;
                        if iy < 0 || ix < 0 || iy >= s.h as i64 || ix >= s.w as i64 {
                            continue;
                        }
                        for ci in 0..s.c_in {
                            let xv = x[(iy as usize * s.w + ix as usize) * s.c_in + ci];
                            let wv = w[((co * s.k + ky) * s.k + kx) * s.c_in + ci];
                            acc += xv * wv;
                            abs += (xv * wv).abs();
                        }
                    }
                }
                let i = (oy * ow + ox) * s.c_out + co;
                if let Some(r) = r {
                    acc += r[i];
                    abs += r[i].abs();
                }
                y[i] = acc;
                a[i] = abs;
            }
        }
    }
    (y, a)
}

/// Windows of a max-pool as lists of input pixel indices (signed coords).
fn pool_windows(s: &MaxPool2dShape) -> Vec<Vec<usize>> {
    let oh = conv_out_dim(s.h, s.k, s.stride, s.pad).unwrap();
    let ow = conv_out_dim(s.w, s.k, s.stride, s.pad).unwrap();
    let mut out = Vec::new();
    for oy in 0..oh {
        for ox in 0..ow {
            let mut win = Vec::new();
            for ky in 0..s.k {
                for kx in 0..s.k {
                    let iy = (oy * s.stride + ky) as i64 - s.pad as i64;
                    let ix = (ox * s.stride + kx) as i64 - s.pad as i64;
                    if iy >= 0 && ix >= 0 && iy < s.h as i64 && ix < s.w as i64 {
                        win.push(iy as usize * s.w + ix as usize);
                    }
                }
            }
            out.push(win);
        }
    }
    out
}

fn deq(q: i8, p: QuantParams) -> f64 {
    p.scale as f64 * (q as i32 - p.zero_point) as f64
}

fn qp(rng: &mut Rng, lo: f32, hi: f32) -> QuantParams {
    QuantParams::new(rng.uniform(lo, hi), rng.range_i64(-128, 127) as i32).unwrap()
}

fn weights_i8(rng: &mut Rng, n: usize) -> Vec<i8> {
    (0..n).map(|_| rng.range_i64(-127, 127) as i8).collect()
}

// ---------------------------------------------------------------------------
// conv2d
// ---------------------------------------------------------------------------

const KS: [usize; 4] = [1, 3, 5, 7];
const PADS: [usize; 3] = [0, 1, 3];

/// A random valid shape: h, w >= max(1, k - 2 pad) so the kernel fits.
fn shape(
    k: usize,
    stride: usize,
    pad: usize,
    eh: usize,
    ew: usize,
    ci: usize,
    co: usize,
) -> Conv2dShape {
    let min = k.saturating_sub(2 * pad).max(1);
    Conv2dShape {
        h: min + eh,
        w: min + ew,
        c_in: ci,
        c_out: co,
        k,
        stride,
        pad,
    }
}

struct I8Case {
    shape: Conv2dShape,
    input: QuantParams,
    ws: Vec<f32>,
    output: QuantParams,
    residual: Option<QuantParams>,
    x: Vec<i8>,
    w: Vec<i8>,
    b: Vec<i32>,
    r: Vec<i8>,
}

fn i8_case(s: Conv2dShape, seed: u64, with_res: bool) -> I8Case {
    let mut rng = Rng::new(seed);
    let d = s.validate().unwrap();
    let input = qp(&mut rng, 0.01, 0.1);
    let ws: Vec<f32> = (0..s.c_out).map(|_| rng.uniform(0.002, 0.02)).collect();
    let w_avg = ws.iter().sum::<f32>() / ws.len().max(1) as f32;
    let taps = (s.k * s.k * s.c_in) as f32;
    // Typical |acc| ~ sqrt(taps) * 127/sqrt(3) * ~100 ~ sqrt(taps) * 7000:
    // this spreads y over ~10..200 LSB, so saturation and the interior both
    // occur.
    let s_out = input.scale * w_avg * taps.sqrt() * 180.0 * rng.uniform(0.3, 3.0);
    let output = QuantParams::new(s_out, rng.range_i64(-128, 127) as i32).unwrap();
    let residual = with_res.then(|| {
        QuantParams::new(
            s_out * rng.uniform(0.3, 2.0),
            rng.range_i64(-128, 127) as i32,
        )
        .unwrap()
    });
    I8Case {
        shape: s,
        input,
        output,
        residual,
        x: rng.vec_i8(d.input_len),
        w: weights_i8(&mut rng, d.weights_len),
        b: (0..s.c_out)
            .map(|_| rng.range_i64(-20000, 20000) as i32)
            .collect(),
        r: rng.vec_i8(d.output_len),
        ws,
    }
}

fn run_i8(c: &I8Case, act: ActI8, parts: usize) -> Vec<i8> {
    let cfg = Conv2dI8Config {
        shape: c.shape,
        layer: I8LayerConfig {
            weights: &c.w,
            weight_scales: &c.ws,
            bias: Some(&c.b),
            input: c.input,
            output: c.output,
            residual: c.residual,
            act,
        },
    };
    let mut rq = vec![Requant::ZERO; c.shape.c_out];
    let conv = Conv2dI8::prepare(&cfg, &mut rq).unwrap();
    let mut out = vec![0i8; conv.dims().output_len];
    let res = c.residual.map(|_| c.r.as_slice());
    conv.run(&Sequential(parts), &c.x, res, &mut out).unwrap();
    out
}

/// Checks int8 conv output against the f64 evaluation within the derived
/// bound; returns the largest error seen (in LSB).
fn check_i8_conv(c: &I8Case, relu: bool, out: &[i8]) -> Result<f64, TestCaseError> {
    let s = &c.shape;
    let xf: Vec<f64> = c.x.iter().map(|&q| deq(q, c.input)).collect();
    let wf: Vec<f64> =
        c.w.iter()
            .enumerate()
            .map(|(i, &q)| q as f64 * c.ws[i / (s.k * s.k * s.c_in)] as f64)
            .collect();
    let bf: Vec<f64> =
        c.b.iter()
            .enumerate()
            .map(|(co, &b)| b as f64 * c.input.scale as f64 * c.ws[co] as f64)
            .collect();
    let (y, _) = conv_ref(s, &xf, &wf, Some(&bf), None);
    let s_out = c.output.scale as f64;
    let mut worst = 0.0f64;
    for (i, (&yc, &q)) in y.iter().zip(out).enumerate() {
        let (yr, bound) = match c.residual {
            Some(rp) => {
                let yr = deq(c.r[i], rp);
                let b = 0.5 + 2.0 * Q13 + Q31 * (yc.abs() + yr.abs()) / s_out;
                (yr, b)
            }
            None => (0.0, 0.5 + Q31 * yc.abs() / s_out),
        };
        let mut want = (yc + yr) / s_out + c.output.zero_point as f64;
        if relu {
            want = want.max(c.output.zero_point as f64);
        }
        let want = want.clamp(-128.0, 127.0);
        let err = (q as f64 - want).abs();
        worst = worst.max(err);
        prop_assert!(
            err <= bound + F64_EVAL,
            "out[{i}] = {q}, want {want} (err {err} > bound {bound}) in {s:?}"
        );
    }
    Ok(worst)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn conv2d_i8_matches_f64(
        ki in 0usize..4, stride in 1usize..=2, pi in 0usize..3,
        eh in 0usize..6, ew in 0usize..6, ci in 1usize..=5, co in 1usize..=4,
        seed in any::<u64>(), with_res in any::<bool>(), relu in any::<bool>(),
    ) {
        let s = shape(KS[ki], stride, PADS[pi], eh, ew, ci, co);
        let c = i8_case(s, seed, with_res);
        let act = if relu { ActI8::relu(c.output.zero_point as i8) } else { ActI8::identity() };
        let out = run_i8(&c, act, 1);
        check_i8_conv(&c, relu, &out)?;
    }

    #[test]
    fn conv2d_f32_matches_f64(
        ki in 0usize..4, stride in 1usize..=2, pi in 0usize..3,
        eh in 0usize..6, ew in 0usize..6, ci in 1usize..=5, co in 1usize..=4,
        seed in any::<u64>(), with_res in any::<bool>(), relu in any::<bool>(),
    ) {
        let s = shape(KS[ki], stride, PADS[pi], eh, ew, ci, co);
        let d = s.validate().unwrap();
        let mut rng = Rng::new(seed);
        let x = rng.vec_f32(d.input_len, -2.0, 2.0);
        let w = rng.vec_f32(d.weights_len, -1.0, 1.0);
        let b = rng.vec_f32(co, -1.0, 1.0);
        let r = rng.vec_f32(d.output_len, -3.0, 3.0);
        let act = if relu { Activation::Relu } else { Activation::Identity };
        let conv = Conv2dF32::new(s, &w, Some(&b), act).unwrap();
        let mut out = vec![0.0f32; d.output_len];
        let res = with_res.then_some(r.as_slice());
        conv.run(&Sequential(1), &x, res, &mut out).unwrap();
        let f = |v: &[f32]| v.iter().map(|&a| a as f64).collect::<Vec<_>>();
        let rf = f(&r);
        let (y, abs) = conv_ref(&s, &f(&x), &f(&w), Some(&f(&b)), with_res.then_some(rf.as_slice()));
        let n = (s.k * s.k * s.c_in + 2) as f64;
        let gamma = n * U32 / (1.0 - n * U32);
        for i in 0..y.len() {
            let want = if relu { y[i].max(0.0) } else { y[i] };
            let err = (out[i] as f64 - want).abs();
            prop_assert!(err <= gamma * abs[i], "out[{i}] {} vs {want}: err {err} > {}", out[i], gamma * abs[i]);
        }
    }

    #[test]
    fn max_pool_matches_reference(
        k in 1usize..=4, stride in 1usize..=3, pad_raw in 0usize..=2,
        eh in 0usize..7, ew in 0usize..7, c in 1usize..=4, seed in any::<u64>(),
    ) {
        let pad = pad_raw.min(k / 2);
        let min = k.saturating_sub(2 * pad).max(1);
        let s = MaxPool2dShape { h: min + eh, w: min + ew, c, k, stride, pad };
        let mut rng = Rng::new(seed);
        let xq = rng.vec_i8(s.h * s.w * c);
        let xf = rng.vec_f32(s.h * s.w * c, -5.0, 5.0);
        let (oh, ow, _, olen) = s.validate().unwrap();
        let mut oq = vec![0i8; olen];
        let mut of = vec![0f32; olen];
        max_pool2d_i8(&Sequential(1), &s, &xq, &mut oq).unwrap();
        max_pool2d_f32(&Sequential(1), &s, &xf, &mut of).unwrap();
        let wins = pool_windows(&s);
        prop_assert_eq!(wins.len(), oh * ow);
        for (o, win) in wins.iter().enumerate() {
            prop_assert!(!win.is_empty());
            for ch in 0..c {
                // int8: same params in and out, so the real max is the int max
                // (exact); f32: max is exact.
                let mq = win.iter().map(|&p| xq[p * c + ch]).max().unwrap();
                let mf = win.iter().map(|&p| xf[p * c + ch] as f64).fold(f64::MIN, f64::max);
                prop_assert_eq!(oq[o * c + ch], mq);
                prop_assert_eq!(of[o * c + ch] as f64, mf);
            }
        }
    }

    #[test]
    fn upsample_add_matches_f64(
        h in 1usize..12, w in 1usize..12, c in 1usize..=5, seed in any::<u64>(),
    ) {
        let s = Upsample2xShape { h, w, c };
        let (fine, coarse) = s.lens().unwrap();
        let (ch, cw) = (h.div_ceil(2), w.div_ceil(2));
        prop_assert_eq!(coarse, ch * cw * c);
        let mut rng = Rng::new(seed);
        let pl = qp(&mut rng, 0.01, 0.1);
        let pc = qp(&mut rng, 0.01, 0.1);
        let po = qp(&mut rng, 0.5 * (pl.scale + pc.scale), 2.0 * (pl.scale + pc.scale));
        let (lq, cq) = (rng.vec_i8(fine), rng.vec_i8(coarse));
        let (lf, cf) = (rng.vec_f32(fine, -4.0, 4.0), rng.vec_f32(coarse, -4.0, 4.0));
        let k = Upsample2xAddI8::prepare(pc, pl, po).unwrap();
        let mut oq = vec![0i8; fine];
        let mut of = vec![0f32; fine];
        upsample2x_add(&Sequential(1), &k, &s, &cq, &lq, &mut oq).unwrap();
        upsample2x_add(&Sequential(1), &Upsample2xAddF32, &s, &cf, &lf, &mut of).unwrap();
        for y in 0..h {
            for x in 0..w {
                for ch in 0..c {
                    let i = (y * w + x) * c + ch;
                    let j = ((y / 2) * cw + x / 2) * c + ch;
                    let (yl, yc) = (deq(lq[i], pl), deq(cq[j], pc));
                    let want = ((yl + yc) / po.scale as f64 + po.zero_point as f64).clamp(-128.0, 127.0);
                    let bound = 0.5 + 2.0 * Q13 + Q31 * (yl.abs() + yc.abs()) / po.scale as f64;
                    let err = (oq[i] as f64 - want).abs();
                    prop_assert!(err <= bound + F64_EVAL, "int8 ({y},{x},{ch}): {} vs {want}", oq[i]);
                    let yf = lf[i] as f64 + cf[j] as f64;
                    prop_assert!((of[i] as f64 - yf).abs() <= U32 * yf.abs());
                }
            }
        }
    }
}

/// Over many cases the int8 error must actually approach the 1/2 LSB bound
/// (so the bound is not vacuous) and never exceed it.
#[test]
fn conv2d_i8_error_is_tight() {
    let mut worst = 0.0f64;
    for seed in 0..20u64 {
        let s = shape(3, 1, 1, 6, 6, 8, 4);
        let c = i8_case(s, seed, seed % 2 == 0);
        let out = run_i8(&c, ActI8::identity(), 1);
        worst = worst.max(check_i8_conv(&c, false, &out).unwrap());
    }
    assert!(worst > 0.45, "worst error {worst}");
}

/// ReLU as a clamp equals ReLU as a LUT (in = out = output params).
#[test]
fn relu_clamp_equals_relu_lut() {
    for seed in 0..8u64 {
        let s = shape(3, 2, 1, 7, 5, 3, 5);
        let c = i8_case(s, seed, seed % 2 == 1);
        let lut = Lut256::for_activation(Activation::Relu, c.output, c.output);
        assert_eq!(
            run_i8(&c, ActI8::relu(c.output.zero_point as i8), 1),
            run_i8(&c, ActI8::Lut(&lut), 1)
        );
    }
}

// ---------------------------------------------------------------------------
// Partition invariance
// ---------------------------------------------------------------------------

const PARTS: [usize; 4] = [1, 2, 3, 7];

#[test]
fn conv2d_partition_invariant() {
    for (k, stride, pad, h, w) in [
        (3, 1, 1, 13, 11),
        (7, 2, 3, 17, 15),
        (1, 2, 0, 9, 8),
        (3, 2, 1, 8, 9),
    ] {
        let s = Conv2dShape {
            h,
            w,
            c_in: 5,
            c_out: 6,
            k,
            stride,
            pad,
        };
        for with_res in [false, true] {
            let c = i8_case(s, 77 + k as u64, with_res);
            let base = run_i8(&c, ActI8::relu(c.output.zero_point as i8), 1);
            for n in PARTS {
                assert_eq!(
                    run_i8(&c, ActI8::relu(c.output.zero_point as i8), n),
                    base,
                    "int8 {s:?} parts {n}"
                );
            }
            let d = s.validate().unwrap();
            let mut rng = Rng::new(5);
            let x = rng.vec_f32(d.input_len, -1.0, 1.0);
            let wt = rng.vec_f32(d.weights_len, -1.0, 1.0);
            let b = rng.vec_f32(6, -1.0, 1.0);
            let r = rng.vec_f32(d.output_len, -1.0, 1.0);
            let conv = Conv2dF32::new(s, &wt, Some(&b), Activation::Relu).unwrap();
            let run = |n: usize| {
                let mut o = vec![0f32; d.output_len];
                conv.run(&Sequential(n), &x, with_res.then_some(r.as_slice()), &mut o)
                    .unwrap();
                bits(&o)
            };
            let base = run(1);
            for n in PARTS {
                assert_eq!(run(n), base, "f32 {s:?} parts {n}");
            }
        }
    }
}

#[test]
fn pool_and_upsample_partition_invariant() {
    let mut rng = Rng::new(9);
    let s = MaxPool2dShape::resnet_stem(17, 13, 3);
    let (_, _, ilen, olen) = s.validate().unwrap();
    let xq = rng.vec_i8(ilen);
    let xf = rng.vec_f32(ilen, -1.0, 1.0);
    let pq = |n: usize| {
        let mut o = vec![0i8; olen];
        max_pool2d_i8(&Sequential(n), &s, &xq, &mut o).unwrap();
        o
    };
    let pf = |n: usize| {
        let mut o = vec![0f32; olen];
        max_pool2d_f32(&Sequential(n), &s, &xf, &mut o).unwrap();
        bits(&o)
    };
    let u = Upsample2xShape { h: 13, w: 9, c: 4 };
    let (fine, coarse) = u.lens().unwrap();
    let (lq, cq) = (rng.vec_i8(fine), rng.vec_i8(coarse));
    let (lf, cf) = (rng.vec_f32(fine, -1.0, 1.0), rng.vec_f32(coarse, -1.0, 1.0));
    let k = Upsample2xAddI8::prepare(
        QuantParams::new(0.03, 4).unwrap(),
        QuantParams::new(0.05, -9).unwrap(),
        QuantParams::new(0.07, 2).unwrap(),
    )
    .unwrap();
    let uq = |n: usize| {
        let mut o = vec![0i8; fine];
        upsample2x_add(&Sequential(n), &k, &u, &cq, &lq, &mut o).unwrap();
        o
    };
    let uf = |n: usize| {
        let mut o = vec![0f32; fine];
        upsample2x_add(&Sequential(n), &Upsample2xAddF32, &u, &cf, &lf, &mut o).unwrap();
        bits(&o)
    };
    for n in PARTS {
        assert_eq!(pq(n), pq(1), "pool i8 parts {n}");
        assert_eq!(pf(n), pf(1), "pool f32 parts {n}");
        assert_eq!(uq(n), uq(1), "upsample i8 parts {n}");
        assert_eq!(uf(n), uf(1), "upsample f32 parts {n}");
    }
}

// ---------------------------------------------------------------------------
// Bad input
// ---------------------------------------------------------------------------

fn what(e: Error) -> &'static str {
    match e {
        Error::ShapeMismatch { what, .. }
        | Error::CapacityExceeded { what, .. }
        | Error::InvalidParameter { what, .. }
        | Error::NonFinite { what, .. }
        | Error::OutOfRange { what, .. }
        | Error::Misaligned { what, .. }
        | Error::Singular { what } => what,
        Error::ArenaTooSmall { .. } => "arena",
        Error::Tensor { .. } => "tensor",
        Error::ConfigMismatch { field } => field,
        Error::Blob { .. } => "blob",
    }
}

const S33: Conv2dShape = Conv2dShape {
    h: 5,
    w: 4,
    c_in: 2,
    c_out: 3,
    k: 3,
    stride: 1,
    pad: 1,
};

fn p(scale: f32, zp: i32) -> QuantParams {
    QuantParams {
        scale,
        zero_point: zp,
    }
}

fn cfg<'s>(
    shape: Conv2dShape,
    ws: &'s [f32],
    zp_in: i32,
    residual: Option<QuantParams>,
) -> Conv2dI8Config<'s> {
    Conv2dI8Config {
        shape,
        layer: I8LayerConfig {
            weights: &[],
            weight_scales: ws,
            bias: None,
            input: p(0.05, zp_in),
            output: p(0.1, 0),
            residual,
            act: ActI8::identity(),
        },
    }
}

/// [`Conv2dI8::prepare`] of `c` with the given weights and bias.
fn prepare_wb<'s>(
    c: &Conv2dI8Config<'s>,
    weights: &'s [i8],
    bias: Option<&'s [i32]>,
    requant: &'s mut [Requant],
) -> Result<Conv2dI8<'s>, Error> {
    let c = Conv2dI8Config {
        layer: I8LayerConfig {
            weights,
            bias,
            ..c.layer
        },
        ..*c
    };
    Conv2dI8::prepare(&c, requant)
}

#[test]
fn conv2d_shape_errors() {
    let inv = |s: Conv2dShape| s.validate().unwrap_err();
    let e = inv(Conv2dShape { stride: 0, ..S33 });
    assert_err!(e, InvalidParameter, "conv2d.stride");
    for k in [0, 2, 4] {
        let e = inv(Conv2dShape { k, ..S33 });
        assert_err!(e, InvalidParameter, "conv2d.k");
    }
    // 7x7 without padding on a 5x4 image: kernel larger than the padded input.
    let e = inv(Conv2dShape {
        k: 7,
        pad: 0,
        ..S33
    });
    assert_err!(e, InvalidParameter, "conv2d.k");
    // ... but pad 1 is enough along h (5 + 2 = 7) and not along w (4 + 2 = 6).
    let e = inv(Conv2dShape {
        k: 7,
        pad: 1,
        ..S33
    });
    assert_err!(e, InvalidParameter, "conv2d.k");
    assert!(Conv2dShape {
        k: 7,
        pad: 2,
        ..S33
    }
    .validate()
    .is_ok());
    // Size overflow.
    let e = inv(Conv2dShape {
        h: usize::MAX / 2,
        w: 3,
        ..S33
    });
    assert!(matches!(e, Error::CapacityExceeded { .. }), "{e:?}");
    let e = inv(Conv2dShape {
        pad: usize::MAX / 2,
        ..S33
    });
    assert!(matches!(e, Error::CapacityExceeded { .. }), "{e:?}");
    // Output size formula.
    let d = S33.validate().unwrap();
    assert_eq!((d.out_h, d.out_w), (5, 4));
    let stem = Conv2dShape {
        h: 480,
        w: 856,
        c_in: 3,
        c_out: 64,
        k: 7,
        stride: 2,
        pad: 3,
    };
    let d = stem.validate().unwrap();
    assert_eq!((d.out_h, d.out_w), (240, 428));
    assert_eq!(
        Conv2dShape { stride: 2, ..S33 }.validate().unwrap().out_h,
        3
    );
}

#[test]
fn conv2d_f32_length_errors() {
    let d = S33.validate().unwrap();
    let w = vec![0.0f32; d.weights_len];
    let e = Conv2dF32::new(S33, &w[1..], None, Activation::Identity).unwrap_err();
    assert_eq!(
        e,
        Error::ShapeMismatch {
            what: "conv2d.weights",
            expected: d.weights_len,
            got: d.weights_len - 1
        }
    );
    let e = Conv2dF32::new(S33, &w, Some(&[0.0; 2]), Activation::Identity).unwrap_err();
    assert_eq!(
        e,
        Error::ShapeMismatch {
            what: "conv2d.bias",
            expected: 3,
            got: 2
        }
    );
    let conv = Conv2dF32::new(S33, &w, None, Activation::Identity).unwrap();
    let x = vec![0.0f32; d.input_len];
    let mut out = vec![0.0f32; d.output_len];
    let e = conv
        .run(&Sequential(1), &x[1..], None, &mut out)
        .unwrap_err();
    assert_err!(e, ShapeMismatch, "conv2d.input");
    let e = conv
        .run(&Sequential(1), &x, None, &mut out[1..])
        .unwrap_err();
    assert_eq!(
        e,
        Error::ShapeMismatch {
            what: "conv2d.output",
            expected: d.output_len,
            got: d.output_len - 1
        }
    );
    let e = conv
        .run(&Sequential(1), &x, Some(&x), &mut out)
        .unwrap_err();
    assert_err!(e, ShapeMismatch, "conv2d.residual");
}

#[test]
fn conv2d_i8_prepare_errors() {
    let d = S33.validate().unwrap();
    let w = vec![1i8; d.weights_len];
    let ws = [0.01f32; 3];
    let mut rq = [Requant::ZERO; 3];
    let c = cfg(S33, &ws, 0, None);
    let e = prepare_wb(&c, &w[2..], None, &mut rq).unwrap_err();
    assert_err!(e, ShapeMismatch, "conv2d.weights");
    let e = prepare_wb(&cfg(S33, &ws[..2], 0, None), &w, None, &mut rq).unwrap_err();
    assert_err!(e, ShapeMismatch, "conv2d.weight_scales");
    let e = prepare_wb(&c, &w, Some(&[0; 4]), &mut rq).unwrap_err();
    assert_err!(e, ShapeMismatch, "conv2d.bias");
    let e = prepare_wb(&c, &w, None, &mut rq[..1]).unwrap_err();
    assert_err!(e, ShapeMismatch, "conv2d.requant");
    let mut w128 = w.clone();
    w128[7] = -128;
    let e = prepare_wb(&c, &w128, None, &mut rq).unwrap_err();
    assert!(
        matches!(
            e,
            Error::OutOfRange {
                what: "conv2d.weights",
                index: 7,
                ..
            }
        ),
        "{e:?}"
    );
    let e = prepare_wb(
        &cfg(S33, &[0.01, f32::NAN, 0.01], 0, None),
        &w,
        None,
        &mut rq,
    )
    .unwrap_err();
    assert!(matches!(e, Error::NonFinite { index: 1, .. }), "{e:?}");
    let mut bad = c;
    bad.layer.output.scale = 0.0;
    let e = prepare_wb(&bad, &w, None, &mut rq).unwrap_err();
    assert_err!(e, InvalidParameter, "conv2d.output");
    let mut bad = c;
    bad.layer.input.zero_point = 200;
    assert!(matches!(
        prepare_wb(&bad, &w, None, &mut rq),
        Err(Error::OutOfRange { .. })
    ));
    // Residual scale far above the output scale breaks the add headroom.
    let e = prepare_wb(&cfg(S33, &ws, 0, Some(p(200.0, 0))), &w, None, &mut rq).unwrap_err();
    assert_err!(e, InvalidParameter, "add.scale_ratio");
    assert_eq!(
        conv2d_i8_prepare_plan(ArenaPlan::new(), 3).bytes(),
        3 * core::mem::size_of::<Requant>()
    );
    // prepare_in carves exactly that plan (from an aligned start); one byte
    // less is too small.
    let c = Conv2dI8Config {
        layer: I8LayerConfig {
            weights: &w,
            ..c.layer
        },
        ..c
    };
    let n = conv2d_i8_prepare_plan(ArenaPlan::new(), 3).bytes();
    let mut buf = ArenaBuffer::<64>::new();
    let conv = Conv2dI8::prepare_in(&c, &mut Arena::new(&mut buf.as_mut_bytes()[..n])).unwrap();
    assert_eq!(conv.dims(), d);
    assert!(matches!(
        Conv2dI8::prepare_in(&c, &mut Arena::new(&mut buf.as_mut_bytes()[..n - 1])),
        Err(Error::ArenaTooSmall { .. })
    ));
}

/// `max|bias| + k*k*c_in*127*X < 2^31`, X = max(127 - zp_in, 128 + zp_in):
/// checked exactly at the boundary on both sides.
#[test]
fn conv2d_i8_accumulator_bound() {
    let run = |c_in: usize, zp_in: i32, bias: Option<&[i32]>| {
        let s = Conv2dShape {
            h: 7,
            w: 7,
            c_in,
            c_out: 1,
            k: 7,
            stride: 1,
            pad: 0,
        };
        let w = vec![0i8; s.validate().unwrap().weights_len];
        let mut rq = [Requant::ZERO; 1];
        prepare_wb(&cfg(s, &[0.01], zp_in, None), &w, bias, &mut rq).map(|_| ())
    };
    // zp_in = 0: X = 128; 49 * 2696 * 127 * 128 = 2147482624 <= 2^31 - 1.
    assert!(run(2696, 0, None).is_ok());
    let e = run(2697, 0, None).unwrap_err();
    assert_eq!(
        e,
        Error::CapacityExceeded {
            what: "conv2d.accumulator",
            capacity: i32::MAX as usize,
            requested: 49 * 2697 * 127 * 128
        }
    );
    // The bias counts: 1023 more fits (2147482624 + 1023 = 2^31 - 1), 1024 does not.
    assert!(run(2696, 0, Some(&[-1023])).is_ok());
    assert!(matches!(
        run(2696, 0, Some(&[-1024])),
        Err(Error::CapacityExceeded { .. })
    ));
    // zp_in = -128: X = 255; 49 * 1353 * 127 * 255 fits, 49 * 1354 does not.
    assert!(run(1353, -128, None).is_ok());
    assert!(matches!(
        run(1354, -128, None),
        Err(Error::CapacityExceeded { .. })
    ));
}

#[test]
fn conv2d_i8_run_errors() {
    let d = S33.validate().unwrap();
    let w = vec![1i8; d.weights_len];
    let ws = [0.01f32; 3];
    let x = vec![0i8; d.input_len];
    let mut out = vec![0i8; d.output_len];
    let mut rq = [Requant::ZERO; 3];
    let conv = prepare_wb(&cfg(S33, &ws, 0, None), &w, None, &mut rq).unwrap();
    let e = conv
        .run(&Sequential(1), &x[1..], None, &mut out)
        .unwrap_err();
    assert_err!(e, ShapeMismatch, "conv2d.input");
    let e = conv
        .run(&Sequential(1), &x, None, &mut out[..d.output_len - 1])
        .unwrap_err();
    assert_eq!(
        e,
        Error::ShapeMismatch {
            what: "conv2d.output",
            expected: d.output_len,
            got: d.output_len - 1
        }
    );
    let e = conv
        .run(&Sequential(1), &x, Some(&out.clone()), &mut out)
        .unwrap_err();
    assert_err!(e, InvalidParameter, "conv2d.residual");
    let mut rq2 = [Requant::ZERO; 3];
    let conv = prepare_wb(&cfg(S33, &ws, 0, Some(p(0.1, 0))), &w, None, &mut rq2).unwrap();
    let e = conv.run(&Sequential(1), &x, None, &mut out).unwrap_err();
    assert_err!(e, InvalidParameter, "conv2d.residual");
    let e = conv
        .run(&Sequential(1), &x, Some(&x[..5]), &mut out)
        .unwrap_err();
    assert_err!(e, ShapeMismatch, "conv2d.residual");
    assert!(conv
        .run(&Sequential(1), &x, Some(&out.clone()), &mut out)
        .is_ok());
}

#[test]
fn pool_errors() {
    let ok = MaxPool2dShape::resnet_stem(6, 5, 2);
    let e = |s: MaxPool2dShape| what(s.validate().unwrap_err());
    assert_eq!(e(MaxPool2dShape { stride: 0, ..ok }), "max_pool2d.stride");
    assert_eq!(e(MaxPool2dShape { k: 0, pad: 0, ..ok }), "max_pool2d.k");
    assert_eq!(e(MaxPool2dShape { pad: 2, ..ok }), "max_pool2d.pad");
    assert_eq!(e(MaxPool2dShape { k: 9, pad: 1, ..ok }), "max_pool2d.k");
    assert!(matches!(
        MaxPool2dShape {
            h: usize::MAX,
            ..ok
        }
        .validate(),
        Err(Error::CapacityExceeded { .. })
    ));
    // Even windows are allowed for pooling (2x2 stride 2).
    assert_eq!(
        MaxPool2dShape {
            k: 2,
            stride: 2,
            pad: 1,
            ..ok
        }
        .validate()
        .unwrap()
        .0,
        4
    );
    let (_, _, ilen, olen) = ok.validate().unwrap();
    let x = vec![0i8; ilen];
    let mut o = vec![0i8; olen];
    let r = max_pool2d_i8(&Sequential(1), &ok, &x[1..], &mut o);
    assert_err!(r, ShapeMismatch, "max_pool2d.input");
    let r = max_pool2d_i8(&Sequential(1), &ok, &x, &mut o[1..]);
    assert_eq!(
        r,
        Err(Error::ShapeMismatch {
            what: "max_pool2d.output",
            expected: olen,
            got: olen - 1
        })
    );
    let xf = vec![0f32; ilen];
    let mut of = vec![0f32; olen + 1];
    let r = max_pool2d_f32(&Sequential(1), &ok, &xf, &mut of);
    assert_err!(r, ShapeMismatch, "max_pool2d.output");
}

#[test]
fn upsample_errors() {
    // Odd fine map 5x3: coarse must be 3x2 (ceil), not 2x1 (floor).
    let s = Upsample2xShape { h: 5, w: 3, c: 2 };
    let (fine, coarse) = s.lens().unwrap();
    assert_eq!((fine, coarse), (30, 12));
    let lat = vec![0f32; fine];
    let mut out = vec![0f32; fine];
    let r = upsample2x_add(
        &Sequential(1),
        &Upsample2xAddF32,
        &s,
        &[0f32; 4],
        &lat,
        &mut out,
    );
    assert_eq!(
        r,
        Err(Error::ShapeMismatch {
            what: "upsample2x_add.coarse",
            expected: 12,
            got: 4
        })
    );
    let cq = vec![0f32; coarse];
    let r = upsample2x_add(
        &Sequential(1),
        &Upsample2xAddF32,
        &s,
        &cq,
        &lat[1..],
        &mut out,
    );
    assert_err!(r, ShapeMismatch, "upsample2x_add.lateral");
    let r = upsample2x_add(
        &Sequential(1),
        &Upsample2xAddF32,
        &s,
        &cq,
        &lat,
        &mut out[..3],
    );
    assert_err!(r, ShapeMismatch, "upsample2x_add.output");
    let k = Upsample2xAddI8::prepare(p(0.1, 0), p(0.1, 0), p(0.1, 0)).unwrap();
    let mut oq = vec![0i8; fine];
    let r = upsample2x_add(
        &Sequential(1),
        &k,
        &s,
        &vec![0i8; coarse + 1],
        &vec![0i8; fine],
        &mut oq,
    );
    assert_err!(r, ShapeMismatch, "upsample2x_add.coarse");
    // Prepare: input/output ratio above ~1028, bad scales.
    let r = Upsample2xAddI8::prepare(p(2000.0, 0), p(0.1, 0), p(1.0, 0));
    assert_err!(r, InvalidParameter, "add.scale_ratio");
    assert!(Upsample2xAddI8::prepare(p(1000.0, 0), p(0.1, 0), p(1.0, 0)).is_ok());
    assert!(Upsample2xAddI8::prepare(p(0.1, 0), p(-0.1, 0), p(1.0, 0)).is_err());
    assert!(Upsample2xAddI8::prepare(p(0.1, 0), p(0.1, 0), p(1.0, -129)).is_err());
    assert!(matches!(
        Upsample2xShape {
            h: usize::MAX,
            w: 2,
            c: 1
        }
        .lens(),
        Err(Error::CapacityExceeded { .. })
    ));
}

// ---------------------------------------------------------------------------
// Empty images and zero-size dims
// ---------------------------------------------------------------------------

#[test]
fn empty_inputs() {
    // conv: h = 0, w = 0, c_out = 0 give empty outputs; c_in = 0 gives bias.
    for s in [
        Conv2dShape { h: 0, ..S33 },
        Conv2dShape { w: 0, ..S33 },
        Conv2dShape { c_out: 0, ..S33 },
    ] {
        let d = s.validate().unwrap();
        assert_eq!(d.output_len, 0, "{s:?}");
        let wf = vec![0.5f32; d.weights_len];
        let conv = Conv2dF32::new(s, &wf, None, Activation::Relu).unwrap();
        let x = vec![1.0f32; d.input_len];
        conv.run(&Sequential(3), &x, None, &mut []).unwrap();
        let wq = vec![1i8; d.weights_len];
        let ws = vec![0.01f32; s.c_out];
        let mut rq = vec![Requant::ZERO; s.c_out];
        let conv = prepare_wb(&cfg(s, &ws, 0, Some(p(0.1, 0))), &wq, None, &mut rq).unwrap();
        conv.run(&Sequential(3), &vec![0i8; d.input_len], Some(&[]), &mut [])
            .unwrap();
    }
    let s = Conv2dShape { c_in: 0, ..S33 };
    let d = s.validate().unwrap();
    assert_eq!(d.weights_len, 0);
    let conv = Conv2dF32::new(s, &[], Some(&[1.0, -2.0, 3.0]), Activation::Relu).unwrap();
    let mut out = vec![9.0f32; d.output_len];
    conv.run(&Sequential(2), &[], None, &mut out).unwrap();
    assert!(out.chunks(3).all(|c| c == [1.0, 0.0, 3.0]));
    let ws = [0.01f32; 3];
    let mut rq = [Requant::ZERO; 3];
    // s_in * s_w / s_out = 0.05 * 0.01 / 0.1 = 0.005: bias 1000 -> 5.
    let conv = prepare_wb(&cfg(s, &ws, 3, None), &[], Some(&[1000, -1000, 0]), &mut rq).unwrap();
    let mut out = vec![9i8; d.output_len];
    conv.run(&Sequential(2), &[], None, &mut out).unwrap();
    assert!(out.chunks(3).all(|c| c == [5, -5, 0]));

    // pool and upsample.
    for s in [
        MaxPool2dShape::resnet_stem(0, 5, 2),
        MaxPool2dShape::resnet_stem(5, 0, 2),
        MaxPool2dShape::resnet_stem(5, 5, 0),
    ] {
        let (_, _, ilen, olen) = s.validate().unwrap();
        assert_eq!(olen, 0);
        max_pool2d_i8(&Sequential(7), &s, &vec![0; ilen], &mut []).unwrap();
        max_pool2d_f32(&Sequential(7), &s, &vec![0.0; ilen], &mut []).unwrap();
    }
    let k = Upsample2xAddI8::prepare(p(0.1, 0), p(0.1, 0), p(0.1, 0)).unwrap();
    for s in [
        Upsample2xShape { h: 0, w: 4, c: 2 },
        Upsample2xShape { h: 3, w: 0, c: 2 },
        Upsample2xShape { h: 3, w: 4, c: 0 },
    ] {
        let (fine, coarse) = s.lens().unwrap();
        assert_eq!((fine, coarse), (0, 0));
        upsample2x_add(&Sequential(3), &k, &s, &[], &[], &mut []).unwrap();
        upsample2x_add(&Sequential(3), &Upsample2xAddF32, &s, &[], &[], &mut []).unwrap();
    }
}

// ---------------------------------------------------------------------------
// NaN in f32
// ---------------------------------------------------------------------------

#[test]
fn nan_propagates_to_covering_outputs_only() {
    // conv 3x3 stride 2 pad 1, NaN at input pixel (3, 2), ReLU (keeps NaN).
    let s = Conv2dShape {
        h: 7,
        w: 6,
        c_in: 2,
        c_out: 2,
        k: 3,
        stride: 2,
        pad: 1,
    };
    let d = s.validate().unwrap();
    let mut rng = Rng::new(3);
    let mut x = rng.vec_f32(d.input_len, -1.0, 1.0);
    let (ny, nx) = (3usize, 2usize);
    x[(ny * s.w + nx) * s.c_in + 1] = f32::NAN;
    let w = rng.vec_f32(d.weights_len, -1.0, 1.0);
    let conv = Conv2dF32::new(s, &w, None, Activation::Relu).unwrap();
    let mut out = vec![0f32; d.output_len];
    conv.run(&Sequential(2), &x, None, &mut out).unwrap();
    // k3 s2 p1: output o covers input rows 2o-1 ..= 2o+1.
    let covers = |o: usize, i: usize| 2 * o <= i + 1 && i <= 2 * o + 1;
    for oy in 0..d.out_h {
        for ox in 0..d.out_w {
            for co in 0..2 {
                let v = out[(oy * d.out_w + ox) * 2 + co];
                assert_eq!(
                    v.is_nan(),
                    covers(oy, ny) && covers(ox, nx),
                    "({oy},{ox},{co}) = {v}"
                );
            }
        }
    }
    // pool: the stem pool, NaN at (3, 2): windows rows 2*oy-1..=2*oy+1.
    let ps = MaxPool2dShape::resnet_stem(7, 6, 2);
    let (oh, ow, _, olen) = ps.validate().unwrap();
    let mut out = vec![0f32; olen];
    max_pool2d_f32(&Sequential(3), &ps, &x, &mut out).unwrap();
    for oy in 0..oh {
        for ox in 0..ow {
            assert_eq!(
                out[(oy * ow + ox) * 2 + 1].is_nan(),
                covers(oy, ny) && covers(ox, nx)
            );
            assert!(!out[(oy * ow + ox) * 2].is_nan());
        }
    }
    // NaN first in the window, then larger values: still NaN.
    let one = MaxPool2dShape {
        h: 2,
        w: 2,
        c: 1,
        k: 2,
        stride: 1,
        pad: 0,
    };
    let mut o = [0f32];
    max_pool2d_f32(&Sequential(1), &one, &[f32::NAN, 5.0, 7.0, -1.0], &mut o).unwrap();
    assert!(o[0].is_nan());
    // upsample: NaN coarse (1, 1) of a 5x5 map reaches fine (2..4, 2..4).
    let u = Upsample2xShape { h: 5, w: 5, c: 1 };
    let mut coarse = vec![1.0f32; 9];
    coarse[4] = f32::NAN;
    let mut out = vec![0f32; 25];
    upsample2x_add(
        &Sequential(2),
        &Upsample2xAddF32,
        &u,
        &coarse,
        &[0.0; 25],
        &mut out,
    )
    .unwrap();
    for y in 0..5 {
        for x in 0..5 {
            assert_eq!(
                out[y * 5 + x].is_nan(),
                (2..4).contains(&y) && (2..4).contains(&x)
            );
        }
    }
}
