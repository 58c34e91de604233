//! Tests of the dense kernels: linear (f32, int8) and element-wise add,
//! against f64 evaluations of the (dequantised) math with derived bounds,
//! plus partition invariance, bad input, empty input and NaN.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

#[macro_use]
#[path = "support/asserts.rs"]
mod asserts;
use asserts::bits;

use fourd_core::arena::{Arena, ArenaPlan};
use fourd_core::exec::{Sequential, SingleThread};
use fourd_core::fixedpoint::{Activation, Lut256, QuantParams, Requant};
use fourd_core::kernels::add::{add_f32, add_f32_inplace, add_i8, add_i8_inplace, AddI8};
use fourd_core::kernels::epilogue::{ActI8, AddTerm, EpilogueI8, I8LayerConfig};
use fourd_core::kernels::linear::{
    linear_f32, linear_i8, linear_i8_prepare_plan, LinearF32, LinearI8, LinearI8Config,
    LinearI8Parts,
};
use fourd_core::Error;
use fourd_testkit::rng::Rng;
use proptest::prelude::*;

const PARTS: [usize; 4] = [1, 2, 3, 7];
/// Relative precision of a few f64 operations in the reference (generous:
/// each reference value takes fewer than 16 roundings of 2^-53).
const F64_REL: f64 = 1.0 / (1u64 << 49) as f64;
/// 2^-12: the two Q19.12 term roundings (2^-13 each) of an int8 add.
const Q12: f64 = 1.0 / 4096.0;

fn log_uniform(rng: &mut Rng, lo: f64, hi: f64) -> f32 {
    (lo.ln() + (hi.ln() - lo.ln()) * rng.unit()).exp() as f32
}

fn qp(scale: f32, zp: i32) -> QuantParams {
    QuantParams::new(scale, zp).unwrap()
}

fn weights_i8(rng: &mut Rng, n: usize) -> Vec<i8> {
    (0..n).map(|_| rng.range_i64(-127, 127) as i8).collect()
}

/// Owned data of one int8 layer and its prepared storage.
struct I8Layer {
    c_in: usize,
    c_out: usize,
    w: Vec<i8>,
    ws: Vec<f32>,
    bias: Option<Vec<i32>>,
    input: QuantParams,
    output: QuantParams,
    pre: Option<QuantParams>,
    res: Option<QuantParams>,
    act: Activation,
    st_bias: Vec<i32>,
    st_rq: Vec<Requant>,
    st_lut: Lut256,
}

impl I8Layer {
    fn prepared(&mut self) -> LinearI8<'_> {
        // The layer takes the pre-activation domain as `output` (the output
        // domain itself for the clamps) and a ready ActI8.
        let pre = self.pre_params();
        let act = ActI8::for_activation(self.act, pre, self.output, &mut self.st_lut);
        let cfg = LinearI8Config {
            c_in: self.c_in,
            c_out: self.c_out,
            layer: I8LayerConfig {
                weights: &self.w,
                weight_scales: &self.ws,
                bias: self.bias.as_deref(),
                input: self.input,
                output: pre,
                residual: self.res,
                act,
            },
        };
        LinearI8::prepare(&cfg, &mut self.st_rq, &mut self.st_bias).unwrap()
    }
    /// The pre-activation parameters the kernel uses.
    fn pre_params(&self) -> QuantParams {
        match self.act {
            Activation::Identity | Activation::Relu => self.output,
            _ => self.pre.unwrap_or(self.output),
        }
    }
}

/// A random int8 layer. `act` picks the activation; output (and LUT
/// pre-activation) scales follow the typical pre-activation size so that
/// most values are not saturated.
fn gen_i8_layer(
    rng: &mut Rng,
    c_in: usize,
    c_out: usize,
    act: Activation,
    with_bias: bool,
    residual: bool,
    input: QuantParams,
) -> I8Layer {
    let w = weights_i8(rng, c_in * c_out);
    let ws: Vec<f32> = (0..c_out).map(|_| log_uniform(rng, 1e-3, 5e-2)).collect();
    let bias = with_bias.then(|| {
        let b = 3000 * (c_in as i64 + 1);
        (0..c_out).map(|_| rng.range_i64(-b, b) as i32).collect()
    });
    let ws_mean = if c_out == 0 {
        0.01
    } else {
        ws.iter().map(|&s| s as f64).sum::<f64>() / c_out as f64
    };
    // Typical |pre| ~ s_in * s_w * sqrt(c_in) * 100 * 73; spread by [1/3, 3].
    let typical = input.scale as f64 * ws_mean * ((c_in + 1) as f64).sqrt() * 7300.0;
    let pre_scale = (typical / 64.0) as f32 * log_uniform(rng, 1.0 / 3.0, 3.0);
    let zp = |rng: &mut Rng| rng.range_i64(-60, 60) as i32;
    let (output, pre) = match act {
        Activation::Identity | Activation::Relu => (qp(pre_scale, zp(rng)), None),
        Activation::Tanh => (qp(2.0 / 255.0, 0), Some(qp(pre_scale, zp(rng)))),
        Activation::Sigmoid => (qp(1.0 / 255.0, -128), Some(qp(pre_scale, zp(rng)))),
        _ => (qp(pre_scale, zp(rng)), Some(qp(pre_scale, zp(rng)))),
    };
    let res = residual.then(|| qp(pre_scale * log_uniform(rng, 0.25, 4.0), zp(rng)));
    I8Layer {
        c_in,
        c_out,
        w,
        ws,
        bias,
        input,
        output,
        pre,
        res,
        act,
        st_bias: vec![0; c_out],
        st_rq: vec![Requant::ZERO; c_out],
        st_lut: Lut256::identity(),
    }
}

/// (f64 value, Lipschitz constant) of the activations tested with LUTs.
fn act64(act: Activation, x: f64) -> (f64, f64) {
    match act {
        Activation::Identity => (x, 1.0),
        Activation::Relu => (x.max(0.0), 1.0),
        Activation::Tanh => (x.tanh(), 1.0),
        Activation::Sigmoid => (1.0 / (1.0 + (-x).exp()), 0.25),
        _ => unreachable!(),
    }
}

const ACTS: [Activation; 4] = [
    Activation::Identity,
    Activation::Relu,
    Activation::Tanh,
    Activation::Sigmoid,
];

/// Checks an int8 linear output against the f64 dequantised math.
///
/// Bound (derived in `core/src/kernels/epilogue.rs`): the pre-activation
/// `q_pre` is within `e_pre = 1/2 (+ 2^-12 with residual: both terms
/// rounded to Q19.12, 2^-13 each, then one rounding of the sum; it was
/// `+1/2` with the former second requant) + 2^-31 (|acc r_o| + |res term|)`
/// LSB of the exact saturated `p = pre / s_pre + zp_pre`, plus `F64_REL`
/// for the reference's own rounding.
/// - Identity / ReLU (clamps, 1-Lipschitz): `|q - ref| <= e_pre`.
/// - LUT activation `f` with Lipschitz `L`: the LUT rounds once more
///   (1/2 LSB) and its f32 evaluation adds `(L |x| 2^-24 + |f| 2^-22) /
///   s_out` (dequantise 2^-24, f within 1 ulp = 2^-23, divide 2^-24):
///   `|q - ref| <= 1/2 + L s_pre / s_out e_pre + that`.
fn check_i8_output(l: &I8Layer, rows: usize, x: &[i8], r: Option<&[i8]>, y: &[i8]) {
    let pre = l.pre_params();
    let (s_in, zp_in) = (l.input.scale as f64, l.input.zero_point as i64);
    let (s_pre, zp_pre) = (pre.scale as f64, pre.zero_point as f64);
    let (s_out, zp_out) = (l.output.scale as f64, l.output.zero_point as f64);
    for row in 0..rows {
        for o in 0..l.c_out {
            let mut acc: i64 = l.bias.as_ref().map_or(0, |b| b[o] as i64);
            for c in 0..l.c_in {
                acc += (x[row * l.c_in + c] as i64 - zp_in) * l.w[o * l.c_in + c] as i64;
            }
            let acc_term = s_in * l.ws[o] as f64 * acc as f64 / s_pre;
            let res_term = match (l.res, r) {
                (Some(rp), Some(r)) => {
                    rp.scale as f64 * (r[row * l.c_out + o] as i64 - rp.zero_point as i64) as f64
                        / s_pre
                }
                _ => 0.0,
            };
            let p = (acc_term + res_term + zp_pre).clamp(-128.0, 127.0);
            let rounds = if l.res.is_some() { 0.5 + Q12 } else { 0.5 };
            let e_pre = rounds
                + (acc_term.abs() + res_term.abs()) * 2f64.powi(-31)
                + F64_REL * (1.0 + acc_term.abs() + res_term.abs());
            let q = y[row * l.c_out + o] as f64;
            let (want, bound) = match l.act {
                Activation::Identity => (p, e_pre),
                Activation::Relu => (p.max(zp_out), e_pre),
                act => {
                    let xr = s_pre * (p - zp_pre);
                    let (f, lip) = act64(act, xr);
                    let want = (f / s_out + zp_out).clamp(-128.0, 127.0);
                    let f32_err =
                        (lip * xr.abs() * 2f64.powi(-24) + f.abs() * 2f64.powi(-22)) / s_out;
                    (want, 0.5 + lip * s_pre / s_out * e_pre + f32_err)
                }
            };
            assert!(
                (q - want).abs() <= bound,
                "row {row} ch {o}: got {q}, want {want} +- {bound} (act {:?})",
                l.act
            );
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(160))]

    #[test]
    fn linear_i8_matches_f64(
        seed in any::<u64>(),
        c_in in 0usize..48,
        c_out in 1usize..24,
        rows in 0usize..9,
        act_i in 0usize..4,
        with_bias in any::<bool>(),
        residual in any::<bool>(),
    ) {
        let mut rng = Rng::new(seed);
        let input = qp(log_uniform(&mut rng, 5e-3, 0.1), rng.range_i64(-128, 127) as i32);
        let mut l = gen_i8_layer(&mut rng, c_in, c_out, ACTS[act_i], with_bias, residual, input);
        let x = rng.vec_i8(rows * c_in);
        let r = rng.vec_i8(rows * c_out);
        let rr = residual.then_some(&r[..]);
        let mut y = vec![0i8; rows * c_out];
        {
            let layer = l.prepared();
            linear_i8(&SingleThread, &layer, rows, &x, rr, &mut y).unwrap();
        }
        check_i8_output(&l, rows, &x, rr, &y);
    }

    /// f32 vs f64: recursive summation of `c_in` products, then bias, then
    /// residual: `|acc - exact| <= gamma_{c_in + 2} (sum |x w| + |b| + |r|)`
    /// with `gamma_k = k u / (1 - k u)`, `u = 2^-24` (Higham, inner products).
    /// The activation (Lipschitz `L`, evaluated within 1 ulp = 2^-23
    /// relative) gives `L E + 2^-23 (|ref| + L E)`.
    #[test]
    fn linear_f32_matches_f64(
        seed in any::<u64>(),
        c_in in 0usize..64,
        c_out in 0usize..16,
        rows in 0usize..8,
        act_i in 0usize..4,
        with_bias in any::<bool>(),
        residual in any::<bool>(),
    ) {
        let mut rng = Rng::new(seed);
        let w = rng.vec_f32(c_out * c_in, -1.0, 1.0);
        let b = rng.vec_f32(c_out, -2.0, 2.0);
        let x = rng.vec_f32(rows * c_in, -3.0, 3.0);
        let r = rng.vec_f32(rows * c_out, -3.0, 3.0);
        let act = ACTS[act_i];
        let layer = LinearF32::new(c_in, c_out, &w, with_bias.then_some(&b[..]), act).unwrap();
        let mut y = vec![0f32; rows * c_out];
        let rr = residual.then_some(&r[..]);
        linear_f32(&SingleThread, &layer, rows, &x, rr, &mut y).unwrap();
        let u = 2f64.powi(-24);
        let gamma = |k: usize| k as f64 * u / (1.0 - k as f64 * u);
        for row in 0..rows {
            for o in 0..c_out {
                let (mut acc, mut mag) = (0.0f64, 0.0f64);
                for c in 0..c_in {
                    let t = x[row * c_in + c] as f64 * w[o * c_in + c] as f64;
                    acc += t;
                    mag += t.abs();
                }
                if with_bias { acc += b[o] as f64; mag += (b[o] as f64).abs(); }
                if residual { acc += r[row * c_out + o] as f64; mag += (r[row * c_out + o] as f64).abs(); }
                let e = gamma(c_in + 2) * mag + F64_REL * mag;
                let (want, lip) = act64(act, acc);
                let bound = lip * e + 2f64.powi(-23) * (want.abs() + lip * e);
                let got = y[row * c_out + o] as f64;
                prop_assert!((got - want).abs() <= bound, "got {got} want {want} +- {bound}");
            }
        }
    }

    /// Bound (derived in `core/src/kernels/add.rs` / `epilogue.rs`): `1/2 +
    /// 2^-12 + 2^-31 (|a term| + |b term|)` output LSB (final rounding, two
    /// Q19.12 term roundings, two Q0.31 multipliers), plus `F64_REL` for the
    /// reference.
    #[test]
    fn add_i8_matches_f64(seed in any::<u64>(), n in 0usize..200, relu in any::<bool>()) {
        let mut rng = Rng::new(seed);
        let pa = qp(log_uniform(&mut rng, 1e-3, 1.0), rng.range_i64(-128, 127) as i32);
        let pb = qp(log_uniform(&mut rng, 1e-3, 1.0), rng.range_i64(-128, 127) as i32);
        let po = qp(
            (pa.scale.max(pb.scale) as f64 * log_uniform(&mut rng, 0.2, 4.0) as f64) as f32,
            rng.range_i64(-128, 127) as i32,
        );
        let act = if relu { Activation::Relu } else { Activation::Identity };
        let p = AddI8::prepare(pa, pb, po, act).unwrap();
        let a = rng.vec_i8(n);
        let b = rng.vec_i8(n);
        let mut y = vec![0i8; n];
        add_i8(&SingleThread, &p, &a, &b, &mut y).unwrap();
        for i in 0..n {
            let ta = pa.scale as f64 * (a[i] as i32 - pa.zero_point) as f64 / po.scale as f64;
            let tb = pb.scale as f64 * (b[i] as i32 - pb.zero_point) as f64 / po.scale as f64;
            let mut want = (ta + tb + po.zero_point as f64).clamp(-128.0, 127.0);
            if relu { want = want.max(po.zero_point as f64); }
            let mag = ta.abs() + tb.abs();
            let bound = 0.5 + Q12 + 2f64.powi(-31) * mag + F64_REL * (mag + 1.0);
            prop_assert!((y[i] as f64 - want).abs() <= bound, "i {i}: {} vs {want} +- {bound}", y[i]);
        }
        // In place gives the same bits.
        let mut a2 = a.clone();
        add_i8_inplace(&Sequential(3), &p, &mut a2, &b).unwrap();
        prop_assert_eq!(&a2, &y);
    }

    /// One correctly rounded f32 add: `|y - ref| <= 2^-24 |ref|` (+ the f64
    /// reference's own 2^-53); ReLU is 1-Lipschitz and exact.
    #[test]
    fn add_f32_matches_f64(seed in any::<u64>(), n in 0usize..200, relu in any::<bool>()) {
        let mut rng = Rng::new(seed);
        let a: Vec<f32> = (0..n).map(|_| (rng.normal() * 10f64.powi(rng.range_i64(-3, 3) as i32)) as f32).collect();
        let b: Vec<f32> = (0..n).map(|_| (rng.normal() * 10f64.powi(rng.range_i64(-3, 3) as i32)) as f32).collect();
        let act = if relu { Activation::Relu } else { Activation::Identity };
        let mut y = vec![0f32; n];
        add_f32(&Sequential(2), &a, &b, &mut y, act).unwrap();
        for i in 0..n {
            let mut want = a[i] as f64 + b[i] as f64;
            if relu { want = want.max(0.0); }
            let bound = (2f64.powi(-24) + 2f64.powi(-53)) * want.abs();
            prop_assert!((y[i] as f64 - want).abs() <= bound);
        }
        let mut a2 = a.clone();
        add_f32_inplace(&Sequential(7), &mut a2, &b, act).unwrap();
        prop_assert_eq!(bits(&a2), bits(&y));
    }
}

#[test]
fn linear_relu_clamp_equals_relu_lut() {
    // ReLU is implemented as a clamp at zp_out; the ReLU LUT in the same
    // domain must give identical results.
    let mut rng = Rng::new(11);
    let input = qp(0.02, 7);
    for residual in [false, true] {
        let mut l = gen_i8_layer(&mut rng, 37, 13, Activation::Relu, true, residual, input);
        let rows = 20;
        let x = rng.vec_i8(rows * 37);
        let r = rng.vec_i8(rows * 13);
        let rr = residual.then_some(&r[..]);
        let out = l.output;
        let lut = Lut256::for_activation(Activation::Relu, out, out);
        let layer = l.prepared();
        assert_eq!(
            layer.parts().epilogue.act(),
            ActI8::Clamp {
                min: out.zero_point as i8,
                max: 127
            }
        );
        let mut parts = layer.parts();
        parts.epilogue = parts.epilogue.with_act(ActI8::Lut(&lut)).unwrap();
        let via_lut = LinearI8::new(parts).unwrap();
        let mut y1 = vec![0i8; rows * 13];
        let mut y2 = vec![0i8; rows * 13];
        linear_i8(&SingleThread, &layer, rows, &x, rr, &mut y1).unwrap();
        linear_i8(&SingleThread, &via_lut, rows, &x, rr, &mut y2).unwrap();
        assert_eq!(y1, y2);
        assert!(y1.iter().all(|&q| q as i32 >= out.zero_point));
    }
}

#[test]
fn linear_i8_folds_input_zero_point_exactly() {
    // A layer with unit scales: acc is the exact integer sum and the output
    // (no saturation) must equal bias + sum (x - zp) w exactly.
    let (c_in, c_out, rows) = (5, 3, 4);
    let w: Vec<i8> = vec![1, -2, 3, 0, 1, 0, 1, 1, -1, 0, 2, 0, 0, 0, -3];
    let ws = vec![1.0f32; c_out];
    let bias = vec![5, -7, 0];
    let cfg = LinearI8Config {
        c_in,
        c_out,
        layer: I8LayerConfig {
            weights: &w,
            weight_scales: &ws,
            bias: Some(&bias),
            input: qp(1.0, -3),
            output: qp(1.0, 2),
            residual: None,
            act: ActI8::identity(),
        },
    };
    let mut buf = vec![0u8; linear_i8_prepare_plan(ArenaPlan::new(), c_out).bytes_unaligned()];
    let mut arena = Arena::new(&mut buf);
    let layer = LinearI8::prepare_in(&cfg, &mut arena).unwrap();
    let x: Vec<i8> = vec![
        0, 1, -1, 4, 9, -3, -3, -3, -3, -3, 10, -10, 7, 2, 0, 1, 1, 1, 1, 1,
    ];
    let mut y = vec![0i8; rows * c_out];
    linear_i8(&SingleThread, &layer, rows, &x, None, &mut y).unwrap();
    for r in 0..rows {
        for o in 0..c_out {
            let mut want = bias[o] as i64 + 2;
            for c in 0..c_in {
                want += (x[r * c_in + c] as i64 + 3) * w[o * c_in + c] as i64;
            }
            assert_eq!(y[r * c_out + o] as i64, want.clamp(-128, 127));
        }
    }
}

#[test]
fn linear_partition_invariance() {
    let mut rng = Rng::new(5);
    let (c_in, c_out, rows) = (33, 19, 61);
    let input = qp(0.03, -11);
    for act in ACTS {
        let mut l = gen_i8_layer(&mut rng, c_in, c_out, act, true, true, input);
        let x = rng.vec_i8(rows * c_in);
        let r = rng.vec_i8(rows * c_out);
        let layer = l.prepared();
        let mut want = vec![0i8; rows * c_out];
        linear_i8(&Sequential(1), &layer, rows, &x, Some(&r), &mut want).unwrap();
        for n in PARTS {
            let mut y = vec![0i8; rows * c_out];
            linear_i8(&Sequential(n), &layer, rows, &x, Some(&r), &mut y).unwrap();
            assert_eq!(y, want, "int8, {n} parts, {act:?}");
        }
        let w = rng.vec_f32(c_in * c_out, -1.0, 1.0);
        let b = rng.vec_f32(c_out, -1.0, 1.0);
        let xf = rng.vec_f32(rows * c_in, -1.0, 1.0);
        let rf = rng.vec_f32(rows * c_out, -1.0, 1.0);
        let lf = LinearF32::new(c_in, c_out, &w, Some(&b), act).unwrap();
        let mut wantf = vec![0f32; rows * c_out];
        linear_f32(&Sequential(1), &lf, rows, &xf, Some(&rf), &mut wantf).unwrap();
        for n in PARTS {
            let mut y = vec![0f32; rows * c_out];
            linear_f32(&Sequential(n), &lf, rows, &xf, Some(&rf), &mut y).unwrap();
            assert_eq!(bits(&y), bits(&wantf), "f32, {n} parts");
        }
    }
}

#[test]
fn add_partition_invariance() {
    let mut rng = Rng::new(8);
    let n = 1001;
    let p = AddI8::prepare(qp(0.05, 3), qp(0.2, -9), qp(0.1, 0), Activation::Identity).unwrap();
    let a = rng.vec_i8(n);
    let b = rng.vec_i8(n);
    let af = rng.vec_f32(n, -1.0, 1.0);
    let bf = rng.vec_f32(n, -1.0, 1.0);
    let mut want = vec![0i8; n];
    let mut wantf = vec![0f32; n];
    add_i8(&Sequential(1), &p, &a, &b, &mut want).unwrap();
    add_f32(&Sequential(1), &af, &bf, &mut wantf, Activation::Relu).unwrap();
    for parts in PARTS {
        let mut y = vec![0i8; n];
        add_i8(&Sequential(parts), &p, &a, &b, &mut y).unwrap();
        assert_eq!(y, want);
        let mut yf = vec![0f32; n];
        add_f32(&Sequential(parts), &af, &bf, &mut yf, Activation::Relu).unwrap();
        assert_eq!(bits(&yf), bits(&wantf));
    }
}

#[test]
fn linear_bad_input() {
    let w = vec![0f32; 6];
    assert_eq!(
        LinearF32::new(2, 4, &w, None, Activation::Identity).err(),
        Some(Error::ShapeMismatch {
            what: "linear.weights",
            expected: 8,
            got: 6
        })
    );
    assert_eq!(
        LinearF32::new(3, 2, &w, Some(&[0.0]), Activation::Identity).err(),
        Some(Error::ShapeMismatch {
            what: "linear.bias",
            expected: 2,
            got: 1
        })
    );
    let l = LinearF32::new(3, 2, &w, None, Activation::Identity).unwrap();
    let e = &SingleThread;
    assert_eq!(
        linear_f32(e, &l, 2, &[0.0; 5], None, &mut [0.0; 4]),
        Err(Error::ShapeMismatch {
            what: "linear.x",
            expected: 6,
            got: 5
        })
    );
    assert_eq!(
        linear_f32(e, &l, 2, &[0.0; 6], None, &mut [0.0; 3]),
        Err(Error::ShapeMismatch {
            what: "linear.out",
            expected: 4,
            got: 3
        })
    );
    assert_eq!(
        linear_f32(e, &l, 2, &[0.0; 6], Some(&[0.0; 5]), &mut [0.0; 4]),
        Err(Error::ShapeMismatch {
            what: "linear.residual",
            expected: 4,
            got: 5
        })
    );

    // int8 prepare.
    let wi = vec![1i8; 6];
    let ws = vec![0.01f32; 2];
    let base = LinearI8Config {
        c_in: 3,
        c_out: 2,
        layer: I8LayerConfig {
            weights: &wi,
            weight_scales: &ws,
            bias: None,
            input: qp(0.1, 0),
            output: qp(0.1, 0),
            residual: None,
            act: ActI8::identity(),
        },
    };
    let prep = |cfg: &LinearI8Config<'_>| {
        let (mut r, mut b) = (vec![Requant::ZERO; cfg.c_out], vec![0i32; cfg.c_out]);
        LinearI8::prepare(cfg, &mut r, &mut b).map(|_| ())
    };
    assert_eq!(prep(&base), Ok(()));
    assert_eq!(
        prep(&LinearI8Config { c_in: 4, ..base }),
        Err(Error::ShapeMismatch {
            what: "linear.weights",
            expected: 8,
            got: 6
        })
    );
    assert_eq!(
        prep(&LinearI8Config {
            layer: I8LayerConfig {
                weight_scales: &ws[..1],
                ..base.layer
            },
            ..base
        }),
        Err(Error::ShapeMismatch {
            what: "linear.weight_scales",
            expected: 2,
            got: 1
        })
    );
    assert_eq!(
        prep(&LinearI8Config {
            layer: I8LayerConfig {
                bias: Some(&[1]),
                ..base.layer
            },
            ..base
        }),
        Err(Error::ShapeMismatch {
            what: "linear.bias",
            expected: 2,
            got: 1
        })
    );
    assert_eq!(
        prep(&LinearI8Config {
            layer: I8LayerConfig {
                weight_scales: &[0.01, f32::NAN],
                ..base.layer
            },
            ..base
        }),
        Err(Error::NonFinite {
            what: "linear.weight_scales",
            index: 1
        })
    );
    assert_err!(
        prep(&LinearI8Config {
            layer: I8LayerConfig {
                weight_scales: &[0.01, -1.0],
                ..base.layer
            },
            ..base
        }),
        InvalidParameter,
        "linear.weight_scales"
    );
    let bad_scale = QuantParams {
        scale: 0.0,
        zero_point: 0,
    };
    assert_err!(
        prep(&LinearI8Config {
            layer: I8LayerConfig {
                input: bad_scale,
                ..base.layer
            },
            ..base
        }),
        InvalidParameter,
        "linear.input"
    );
    let bad_zp = QuantParams {
        scale: 1.0,
        zero_point: 300,
    };
    assert!(matches!(
        prep(&LinearI8Config {
            layer: I8LayerConfig {
                output: bad_zp,
                ..base.layer
            },
            ..base
        }),
        Err(Error::OutOfRange {
            what: "linear.output",
            value: 300,
            ..
        })
    ));
    assert_err!(
        prep(&LinearI8Config {
            layer: I8LayerConfig {
                residual: Some(bad_zp),
                ..base.layer
            },
            ..base
        }),
        OutOfRange,
        "linear.residual"
    );
    let wneg = vec![1i8, 1, 1, 1, -128, 1];
    assert_eq!(
        prep(&LinearI8Config {
            layer: I8LayerConfig {
                weights: &wneg,
                ..base.layer
            },
            ..base
        }),
        Err(Error::OutOfRange {
            what: "linear.weights",
            index: 4,
            value: -128,
            min: -127,
            max: 127
        })
    );
    // Accumulator bound: c_in * 128 * 127 + |bias| must stay below 2^31.
    let big = 132_105usize; // 132105 * 16256 > 2^31 - 1
    let wbig = vec![0i8; big];
    let cfg_big = LinearI8Config {
        c_in: big,
        c_out: 1,
        layer: I8LayerConfig {
            weights: &wbig,
            weight_scales: &ws[..1],
            ..base.layer
        },
    };
    assert_eq!(
        prep(&cfg_big),
        Err(Error::OutOfRange {
            what: "linear.c_in",
            index: 0,
            value: big as i64,
            min: 0,
            max: 132_104
        })
    );
    assert_eq!(
        prep(&LinearI8Config {
            c_in: big - 1,
            layer: I8LayerConfig {
                weights: &wbig[1..],
                ..cfg_big.layer
            },
            ..cfg_big
        }),
        Ok(())
    );
    let cfg_bias = LinearI8Config {
        layer: I8LayerConfig {
            bias: Some(&[i32::MAX - 100, 0]),
            ..base.layer
        },
        ..base
    };
    assert!(matches!(
        prep(&cfg_bias),
        Err(Error::OutOfRange {
            what: "linear.c_in",
            max: 0,
            ..
        })
    ));
    // Folding the zero point into a bias near i32::MIN overflows i32.
    let cfg_fold = LinearI8Config {
        layer: I8LayerConfig {
            bias: Some(&[i32::MIN, 0]),
            input: qp(0.1, 5),
            ..base.layer
        },
        ..base
    };
    assert!(matches!(
        prep(&cfg_fold),
        Err(Error::OutOfRange {
            what: "linear.bias",
            index: 0,
            ..
        })
    ));
    // A clamp with min > max.
    assert_err!(
        prep(&LinearI8Config {
            layer: I8LayerConfig {
                act: ActI8::Clamp { min: 3, max: 2 },
                ..base.layer
            },
            ..base
        }),
        InvalidParameter,
        "epilogue.act"
    );
    // Storage of the wrong size.
    let (mut r, mut b) = (vec![Requant::ZERO; 2], vec![0i32; 1]);
    assert_eq!(
        LinearI8::prepare(&base, &mut r, &mut b).err(),
        Some(Error::ShapeMismatch {
            what: "linear.folded_bias",
            expected: 2,
            got: 1
        })
    );
    let (mut r, mut b) = (vec![Requant::ZERO; 1], vec![0i32; 2]);
    assert_eq!(
        LinearI8::prepare(&base, &mut r, &mut b).err(),
        Some(Error::ShapeMismatch {
            what: "linear.requant",
            expected: 2,
            got: 1
        })
    );
    // Too small an arena for prepare_in.
    let mut small = vec![0u8; 16];
    assert!(matches!(
        LinearI8::prepare_in(&base, &mut Arena::new(&mut small)),
        Err(Error::ArenaTooSmall { .. })
    ));

    // Raw parts.
    let rq = [Requant::from_real(0.5).unwrap(); 2];
    let epi = EpilogueI8::new(&rq, 0, None, ActI8::identity()).unwrap();
    let parts = LinearI8Parts {
        c_in: 3,
        c_out: 2,
        weights: &wi,
        bias: &[0, 0],
        epilogue: epi,
    };
    assert!(LinearI8::new(parts).is_ok());
    assert_eq!(
        LinearI8::new(LinearI8Parts {
            epilogue: EpilogueI8::new(&rq[..1], 0, None, ActI8::identity()).unwrap(),
            ..parts
        })
        .err(),
        Some(Error::ShapeMismatch {
            what: "linear.requant",
            expected: 2,
            got: 1
        })
    );
    assert_err!(
        epi.with_act(ActI8::Clamp { min: 5, max: 4 }),
        InvalidParameter,
        "epilogue.act"
    );
    assert_err!(
        EpilogueI8::new(&rq, -129, None, ActI8::identity()),
        OutOfRange,
        "epilogue.zero_point"
    );

    // Run-time checks of the int8 kernel.
    let layer = LinearI8::new(parts).unwrap();
    assert_eq!(
        linear_i8(e, &layer, 2, &[0; 7], None, &mut [0; 4]),
        Err(Error::ShapeMismatch {
            what: "linear.x",
            expected: 6,
            got: 7
        })
    );
    assert_err!(
        linear_i8(e, &layer, 2, &[0; 6], Some(&[0; 4]), &mut [0; 4]),
        InvalidParameter,
        "linear.residual"
    );
    let res_term = AddTerm::from_parts(rq[0], 0).unwrap();
    let with_res = LinearI8::new(LinearI8Parts {
        epilogue: EpilogueI8::new(&rq, 0, Some(res_term), ActI8::identity()).unwrap(),
        ..parts
    })
    .unwrap();
    assert_err!(
        linear_i8(e, &with_res, 2, &[0; 6], None, &mut [0; 4]),
        InvalidParameter,
        "linear.residual"
    );
    assert_eq!(
        linear_i8(e, &with_res, 2, &[0; 6], Some(&[0; 3]), &mut [0; 4]),
        Err(Error::ShapeMismatch {
            what: "linear.residual",
            expected: 4,
            got: 3
        })
    );
}

#[test]
fn add_bad_input() {
    let p = AddI8::prepare(qp(0.1, 0), qp(0.1, 0), qp(0.1, 0), Activation::Identity).unwrap();
    let e = &SingleThread;
    assert_eq!(
        add_i8(e, &p, &[0; 3], &[0; 2], &mut [0; 3]),
        Err(Error::ShapeMismatch {
            what: "add.b",
            expected: 3,
            got: 2
        })
    );
    assert_eq!(
        add_i8(e, &p, &[0; 3], &[0; 3], &mut [0; 4]),
        Err(Error::ShapeMismatch {
            what: "add.out",
            expected: 3,
            got: 4
        })
    );
    assert_eq!(
        add_i8_inplace(e, &p, &mut [0; 3], &[0; 1]),
        Err(Error::ShapeMismatch {
            what: "add.b",
            expected: 3,
            got: 1
        })
    );
    assert_err!(
        AddI8::prepare(qp(0.1, 0), qp(0.1, 0), qp(0.1, 0), Activation::Gelu),
        InvalidParameter,
        "add.act"
    );
    assert_err!(
        AddI8::prepare(
            qp(0.1, 0),
            QuantParams {
                scale: f32::NAN,
                zero_point: 0
            },
            qp(0.1, 0),
            Activation::Relu
        ),
        InvalidParameter,
        "add.b"
    );
    assert_err!(
        AddI8::prepare(
            qp(0.1, 0),
            qp(0.1, 0),
            QuantParams {
                scale: 0.1,
                zero_point: -200
            },
            Activation::Relu
        ),
        OutOfRange,
        "add.out"
    );
    assert_err!(
        add_f32(e, &[0.0], &[0.0], &mut [0.0], Activation::Sigmoid),
        InvalidParameter,
        "add.act"
    );
    assert_eq!(
        add_f32(e, &[0.0; 2], &[0.0; 2], &mut [0.0; 1], Activation::Identity),
        Err(Error::ShapeMismatch {
            what: "add.out",
            expected: 2,
            got: 1
        })
    );
    assert_eq!(add_i8(e, &p, &[], &[], &mut []), Ok(()));
    assert_eq!(add_f32_inplace(e, &mut [], &[], Activation::Relu), Ok(()));
}

#[test]
fn empty_and_zero_width() {
    let e = &Sequential(3);
    // rows == 0.
    let w = vec![1.0f32; 6];
    let l = LinearF32::new(3, 2, &w, None, Activation::Relu).unwrap();
    assert_eq!(linear_f32(e, &l, 0, &[], None, &mut []), Ok(()));
    // c_in == 0: output = act(bias [+ residual]).
    let b = [-1.0f32, 2.0];
    let l0 = LinearF32::new(0, 2, &[], Some(&b), Activation::Relu).unwrap();
    let mut y = [9.0f32; 6];
    linear_f32(e, &l0, 3, &[], Some(&[0.5; 6]), &mut y).unwrap();
    assert_eq!(y, [0.0, 2.5, 0.0, 2.5, 0.0, 2.5]);
    // c_out == 0.
    let lz = LinearF32::new(4, 0, &[], None, Activation::Identity).unwrap();
    assert_eq!(linear_f32(e, &lz, 5, &[0.0; 20], None, &mut []), Ok(()));
    // int8 c_in == 0: output = requant(bias) + zp.
    let ws = [0.1f32, 0.1];
    let cfg = LinearI8Config {
        c_in: 0,
        c_out: 2,
        layer: I8LayerConfig {
            weights: &[],
            weight_scales: &ws,
            bias: Some(&[30, -30]),
            input: qp(0.1, 4),
            output: qp(0.01, 1),
            residual: None,
            act: ActI8::identity(),
        },
    };
    let (mut rr, mut bb) = (vec![Requant::ZERO; 2], vec![0; 2]);
    let li = LinearI8::prepare(&cfg, &mut rr, &mut bb).unwrap();
    let mut yi = [0i8; 4];
    linear_i8(e, &li, 2, &[], None, &mut yi).unwrap();
    // 30 * 0.1 * 0.1 / 0.01 = 30 -> 31 with zp 1.
    assert_eq!(yi, [31, -29, 31, -29]);
    assert_eq!(linear_i8(e, &li, 0, &[], None, &mut []), Ok(()));
}

#[test]
fn f32_nan_propagates() {
    // NaN in x row 1 -> row 1 all NaN (ReLU of NaN is NaN); NaN in weight
    // row 0 -> output channel 0 NaN in every row; others finite.
    let (c_in, c_out, rows) = (4, 3, 3);
    let mut w = vec![0.25f32; c_in * c_out];
    w[2] = f32::NAN;
    let mut x = vec![1.0f32; rows * c_in];
    x[c_in + 1] = f32::NAN;
    let l = LinearF32::new(c_in, c_out, &w, None, Activation::Relu).unwrap();
    let mut y = vec![0f32; rows * c_out];
    linear_f32(&Sequential(2), &l, rows, &x, None, &mut y).unwrap();
    for r in 0..rows {
        for o in 0..c_out {
            let v = y[r * c_out + o];
            assert_eq!(v.is_nan(), r == 1 || o == 0, "row {r} ch {o}: {v}");
            if !v.is_nan() {
                assert_eq!(v, 1.0);
            }
        }
    }
    // add: NaN + x = NaN, ReLU keeps it.
    let mut ya = [0f32; 3];
    add_f32(
        &SingleThread,
        &[f32::NAN, 1.0, -1.0],
        &[1.0, f32::NAN, 0.5],
        &mut ya,
        Activation::Relu,
    )
    .unwrap();
    assert!(ya[0].is_nan() && ya[1].is_nan() && ya[2] == 0.0);
}
