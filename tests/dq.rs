//! Float layers inside an int8 model (`kernels::dq`, mixed precision).
//!
//! The property of every `*_dq` kernel: its int8 output is bit-identical to
//! `quantize(f32_reference(dequantize(inputs)))`, the f32 reference kernel
//! of the same layer run on the dequantised int8 inputs, for 1, 2, 3 and 7
//! executor parts. Plus the residual-presence checks and NaN handling.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use fourd_core::arena::Arena;
use fourd_core::exec::Sequential;
use fourd_core::fixedpoint::{Activation, QuantParams};
use fourd_core::kernels::attention::{
    attention_f32, attention_f32_scratch_bytes, AttentionConfig, AttentionInputs, AttentionQuant,
};
use fourd_core::kernels::attention_dq::{attention_dq, attention_dq_scratch_bytes, AttentionDq};
use fourd_core::kernels::conv2d::{Conv2dF32, Conv2dShape};
use fourd_core::kernels::dq::DqIo;
use fourd_core::kernels::linear::{linear_f32, LinearF32};
use fourd_core::kernels::linear_dq::linear_dq;
use fourd_core::kernels::sparse::conv::{sparse_conv_f32_ref, SparseConvF32};
use fourd_core::kernels::sparse::conv_dq::{sparse_conv_dq, SparseConvDq};
use fourd_core::kernels::sparse::hash::{hash_slots, CoordHash};
use fourd_core::kernels::sparse::kernel_map::{build_subm3, subm3_table_len, KernelMap, MapKind};
use fourd_core::Error;
use fourd_testkit::rng::Rng;
use proptest::prelude::*;

const PARTS: [usize; 4] = [1, 2, 3, 7];

fn params(rng: &mut Rng) -> QuantParams {
    let scale = 0.002 + 0.1 * rng.unit() as f32;
    QuantParams::new(scale, rng.range_i64(-40, 40) as i32).unwrap()
}

fn deq(p: QuantParams, q: &[i8]) -> Vec<f32> {
    q.iter().map(|&v| p.dequantize(v)).collect()
}

fn quant(p: QuantParams, x: &[f32]) -> Vec<i8> {
    x.iter().map(|&v| p.quantize(v)).collect()
}

fn act_of(k: u8) -> Activation {
    if k % 2 == 0 {
        Activation::Identity
    } else {
        Activation::Relu
    }
}

fn check_linear(seed: u64, rows: usize, c_in: usize, c_out: usize, res: bool, act: Activation) {
    let mut rng = Rng::new(seed);
    let w = rng.vec_f32(c_in * c_out, -0.5, 0.5);
    let b = rng.vec_f32(c_out, -1.0, 1.0);
    let x = rng.vec_i8(rows * c_in);
    let r = rng.vec_i8(rows * c_out);
    let (pi, pr, po) = (params(&mut rng), params(&mut rng), params(&mut rng));
    let layer = LinearF32::new(c_in, c_out, &w, Some(&b), act).unwrap();
    let res_q = res.then_some(&r[..]);
    let res_f = res.then(|| deq(pr, &r));
    let mut want = vec![0.0f32; rows * c_out];
    linear_f32(
        &Sequential(1),
        &layer,
        rows,
        &deq(pi, &x),
        res_f.as_deref(),
        &mut want,
    )
    .unwrap();
    let want = quant(po, &want);
    let dq = layer.keep_float(DqIo::new(pi, res.then_some(pr), po).unwrap());
    for parts in PARTS {
        let mut got = vec![0i8; rows * c_out];
        linear_dq(&Sequential(parts), &dq, rows, &x, res_q, &mut got).unwrap();
        assert_eq!(got, want, "parts {parts}");
    }
}

fn check_conv2d(seed: u64, h: usize, w: usize, k: usize, stride: usize, res: bool) {
    let mut rng = Rng::new(seed);
    let (c_in, c_out) = (1 + (seed % 5) as usize, 1 + (seed % 3) as usize);
    let shape = Conv2dShape {
        h,
        w,
        c_in,
        c_out,
        k,
        stride,
        pad: k / 2,
    };
    let dims = shape.validate().unwrap();
    let wt = rng.vec_f32(dims.weights_len, -0.5, 0.5);
    let b = rng.vec_f32(c_out, -1.0, 1.0);
    let x = rng.vec_i8(dims.input_len);
    let r = rng.vec_i8(dims.output_len);
    let (pi, pr, po) = (params(&mut rng), params(&mut rng), params(&mut rng));
    let layer = Conv2dF32::new(shape, &wt, Some(&b), Activation::Relu).unwrap();
    let res_f = res.then(|| deq(pr, &r));
    let mut want = vec![0.0f32; dims.output_len];
    layer
        .run(&Sequential(1), &deq(pi, &x), res_f.as_deref(), &mut want)
        .unwrap();
    let want = quant(po, &want);
    let dq = layer.keep_float(DqIo::new(pi, res.then_some(pr), po).unwrap());
    for parts in PARTS {
        let mut got = vec![0i8; dims.output_len];
        dq.run(&Sequential(parts), &x, res.then_some(&r[..]), &mut got)
            .unwrap();
        assert_eq!(got, want, "parts {parts}");
    }
}

/// A random submanifold kernel map over `n` distinct voxels in a small box.
fn subm_map_table(rng: &mut Rng, n: usize) -> (usize, Vec<u32>) {
    let mut coords: Vec<[i32; 3]> = Vec::new();
    while coords.len() < n {
        let c = [
            rng.range_i64(0, 6) as i32,
            rng.range_i64(0, 6) as i32,
            rng.range_i64(0, 4) as i32,
        ];
        if !coords.contains(&c) {
            coords.push(c);
        }
        if coords.len() >= 6 * 6 * 4 {
            break;
        }
    }
    let s = hash_slots(coords.len().max(1));
    let (mut keys, mut vals) = (vec![0u64; s], vec![0u32; s]);
    let mut h = CoordHash::from_slices(&mut keys, &mut vals, coords.len().max(1)).unwrap();
    for c in &coords {
        h.insert_or_get(*c).unwrap();
    }
    let mut table = vec![0u32; subm3_table_len(coords.len())];
    build_subm3(&Sequential(1), &coords, &h, &mut table).unwrap();
    (coords.len(), table)
}

fn check_sparse(seed: u64, n: usize, c_in: usize, c_out: usize, res: bool, act: Activation) {
    let mut rng = Rng::new(seed);
    let (n, table) = subm_map_table(&mut rng, n);
    let map = KernelMap::from_table(MapKind::Subm3, n, &table).unwrap();
    let vol = 27;
    // Float-model layout [c_out][K][c_in], and the kernel layout
    // [K][c_out][c_in] the f32 reference takes.
    let w_model = rng.vec_f32(c_out * vol * c_in, -0.3, 0.3);
    let mut w_kernel = vec![0.0f32; w_model.len()];
    for co in 0..c_out {
        for k in 0..vol {
            for ci in 0..c_in {
                w_kernel[(k * c_out + co) * c_in + ci] = w_model[(co * vol + k) * c_in + ci];
            }
        }
    }
    let b = rng.vec_f32(c_out, -1.0, 1.0);
    let x = rng.vec_i8(n * c_in);
    let r = rng.vec_i8(n * c_out);
    let (pi, pr, po) = (params(&mut rng), params(&mut rng), params(&mut rng));
    let f = SparseConvF32::new(vol, c_in, c_out, &w_kernel, &b, act).unwrap();
    let res_f = res.then(|| deq(pr, &r));
    let mut want = vec![0.0f32; n * c_out];
    sparse_conv_f32_ref(
        &Sequential(1),
        &f,
        &map,
        &deq(pi, &x),
        res_f.as_deref(),
        &mut want,
    )
    .unwrap();
    let want = quant(po, &want);
    let io = DqIo::new(pi, res.then_some(pr), po).unwrap();
    let dq = SparseConvDq::new(vol, c_in, c_out, &w_model, &b, act, io).unwrap();
    for parts in PARTS {
        let mut got = vec![0i8; n * c_out];
        sparse_conv_dq(
            &Sequential(parts),
            &dq,
            &map,
            &x,
            res.then_some(&r[..]),
            &mut got,
        )
        .unwrap();
        assert_eq!(got, want, "parts {parts}");
    }
}

/// `fit_out`: output parameters fitted to the f32 output's range (scale
/// `max |out| / 127`, zero point 0) instead of random ones, so the int8
/// output resolves the f32 values to 1/127 of their range.
fn check_attention(seed: u64, tq: usize, nk: usize, heads: usize, masked: bool, fit_out: bool) {
    let mut rng = Rng::new(seed);
    let dm = heads * (1 + (seed % 20) as usize);
    let cfg = AttentionConfig {
        d_model: dm,
        heads,
        alpha: rng.uniform(-2.0, 2.0),
    };
    let (q, ke, v, m) = (
        rng.vec_i8(tq * dm),
        rng.vec_i8(nk * dm),
        rng.vec_i8(nk * dm),
        rng.vec_i8(tq * nk),
    );
    let mut quant_p = AttentionQuant {
        q: params(&mut rng),
        ke: params(&mut rng),
        v: params(&mut rng),
        mask: masked.then(|| params(&mut rng)),
        out: params(&mut rng),
    };
    let (qf, kef, vf) = (deq(quant_p.q, &q), deq(quant_p.ke, &ke), deq(quant_p.v, &v));
    let mf = quant_p.mask.map(|p| deq(p, &m));
    let mut buf = vec![0u8; attention_f32_scratch_bytes(nk, 7) + 64];
    let mut want = vec![0.0f32; tq * dm];
    attention_f32(
        &Sequential(1),
        &cfg,
        &AttentionInputs {
            tq,
            nk,
            q: &qf,
            ke: &kef,
            v: &vf,
            mask: mf.as_deref(),
        },
        &mut want,
        &mut Arena::new(&mut buf),
    )
    .unwrap();
    if fit_out {
        let top = want.iter().fold(0.0f32, |a, v| a.max(v.abs()));
        quant_p.out = QuantParams::new(top.max(1e-30) / 127.0, 0).unwrap();
    }
    let want = quant(quant_p.out, &want);
    let dq = AttentionDq::new(cfg, quant_p).unwrap();
    for parts in PARTS {
        let mut buf = vec![0u8; attention_dq_scratch_bytes(nk, parts) + 64];
        let mut got = vec![0i8; tq * dm];
        let x = AttentionInputs {
            tq,
            nk,
            q: &q[..],
            ke: &ke[..],
            v: &v[..],
            mask: masked.then_some(&m[..]),
        };
        attention_dq(
            &Sequential(parts),
            &dq,
            &x,
            &mut got,
            &mut Arena::new(&mut buf),
        )
        .unwrap();
        let diff: Vec<usize> = (0..got.len()).filter(|&i| got[i] != want[i]).collect();
        assert!(
            diff.is_empty(),
            "parts {parts}: {} of {} outputs differ, first at {:?}",
            diff.len(),
            got.len(),
            diff.first().map(|&i| (i, got[i], want[i]))
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    #[test]
    fn linear_dq_is_quantised_f32_reference(seed in any::<u64>(), rows in 0usize..20,
        c_in in 0usize..40, c_out in 1usize..20, res in any::<bool>(), a in 0u8..2) {
        check_linear(seed, rows, c_in, c_out, res, act_of(a));
    }

    #[test]
    fn conv2d_dq_is_quantised_f32_reference(seed in any::<u64>(), h in 1usize..12,
        w in 1usize..12, k in prop::sample::select(vec![1usize, 3, 5]), stride in 1usize..3,
        res in any::<bool>()) {
        check_conv2d(seed, h, w, k, stride, res);
    }

    #[test]
    fn sparse_conv_dq_is_quantised_f32_reference(seed in any::<u64>(), n in 1usize..80,
        c_in in 1usize..12, c_out in 1usize..10, res in any::<bool>(), a in 0u8..2) {
        check_sparse(seed, n, c_in, c_out, res, act_of(a));
    }

    #[test]
    fn attention_dq_is_quantised_f32_reference(seed in any::<u64>(), tq in 0usize..12,
        nk in 0usize..40, heads in 1usize..4, masked in any::<bool>()) {
        check_attention(seed, tq, nk, heads, masked, false);
    }
}

#[test]
fn attention_dq_follows_the_f32_accumulation_over_long_key_sets() {
    // Over 30k keys an f32 and an f64 accumulation of P.V (or of the
    // softmax denominator) differ by ~1e-5 relative, enough to move some of
    // these 2560 outputs across an int8 rounding boundary when the output
    // scale fits the output range: the kept attention must sum exactly as
    // attention_f32 does (f64) to stay bit-identical.
    for seed in [19u64, 39] {
        check_attention(seed, 32, 30_000, 4, true, true);
    }
}

#[test]
fn residual_presence_must_match_the_prepared_layer() {
    let p = QuantParams::new(0.1, 0).unwrap();
    let w = [0.5f32; 6];
    let layer = LinearF32::new(3, 2, &w, None, Activation::Identity).unwrap();
    let x = [1i8; 3];
    let r = [1i8; 2];
    let mut out = [0i8; 2];
    let without = layer.keep_float(DqIo::new(p, None, p).unwrap());
    let with = layer.keep_float(DqIo::new(p, Some(p), p).unwrap());
    let e = linear_dq(&Sequential(1), &without, 1, &x, Some(&r), &mut out).unwrap_err();
    assert!(matches!(e, Error::InvalidParameter { .. }), "{e:?}");
    let e = linear_dq(&Sequential(1), &with, 1, &x, None, &mut out).unwrap_err();
    assert!(matches!(e, Error::InvalidParameter { .. }), "{e:?}");
    let e = linear_dq(&Sequential(1), &without, 2, &x, None, &mut out).unwrap_err();
    assert!(matches!(e, Error::ShapeMismatch { .. }), "{e:?}");
    // 3 x 0.1 x 0.5 = 0.15 -> 1.5 LSB at 0.1 -> rounds half away to 2.
    linear_dq(&Sequential(1), &without, 1, &x, None, &mut out).unwrap();
    assert_eq!(out, [2, 2]);
}

#[test]
fn bad_quant_params_are_rejected() {
    let good = QuantParams::new(0.1, 0).unwrap();
    let bad = QuantParams {
        scale: 0.0,
        zero_point: 0,
    };
    assert!(DqIo::new(bad, None, good).is_err());
    assert!(DqIo::new(good, Some(bad), good).is_err());
    assert!(DqIo::new(good, None, bad).is_err());
}

#[test]
fn nan_weights_cannot_leave_a_float_layer() {
    // A NaN product quantises to the output zero point (QuantParams::quantize).
    let p = QuantParams::new(0.1, 3).unwrap();
    let w = [f32::NAN, 1.0, 1.0, 1.0];
    let layer = LinearF32::new(2, 2, &w, None, Activation::Relu).unwrap();
    let dq = layer.keep_float(DqIo::new(p, None, p).unwrap());
    let mut out = [0i8; 2];
    linear_dq(&Sequential(1), &dq, 1, &[13, 13], None, &mut out).unwrap();
    // Row 0 is NaN -> zp 3; row 1: 2 x (1.0 x 1.0) = 2.0 -> 20 + 3.
    assert_eq!(out, [3, 23]);
}
