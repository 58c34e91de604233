//! Argmax / top-k helpers: sort-based references, NaN and tie rules,
//! partition invariance and bad input.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use fourd_core::exec::Sequential;
use fourd_core::kernels::argmax::{
    argmax_f32, argmax_i32, argmax_i8, argmax_rows_f32, argmax_rows_i32, argmax_rows_i8, topk_f32,
    topk_i32, topk_i8,
};
use fourd_core::quant::QuantParams;
use fourd_core::Error;
use fourd_testkit::rng::Rng;
use proptest::prelude::*;
use std::cmp::Ordering;

/// The documented order as a comparator: numbers before NaN, larger first,
/// then lower index first. (`total_cmp` would order -0.0 below +0.0 and
/// split NaNs by sign, so compare explicitly.)
fn rank_f32(a: (usize, f32), b: (usize, f32)) -> Ordering {
    match (a.1.is_nan(), b.1.is_nan()) {
        (false, true) => Ordering::Less,
        (true, false) => Ordering::Greater,
        (true, true) => a.0.cmp(&b.0),
        (false, false) => b.1.partial_cmp(&a.1).unwrap().then(a.0.cmp(&b.0)),
    }
}

/// Reference top-k: sort all (index, value) pairs by the order, keep k.
fn topk_ref_f32(v: &[f32], k: usize) -> Vec<(usize, f32)> {
    let mut all: Vec<(usize, f32)> = v.iter().copied().enumerate().collect();
    all.sort_by(|&a, &b| rank_f32(a, b));
    all.truncate(k);
    all
}

fn topk_ref_int<T: Copy + Ord>(v: &[T], k: usize) -> Vec<(usize, T)> {
    let mut all: Vec<(usize, T)> = v.iter().copied().enumerate().collect();
    // Stable sort, descending by value: equal values keep index order.
    all.sort_by_key(|p| std::cmp::Reverse(p.1));
    all.truncate(k);
    all
}

/// f32 values from a small set so ties, signed zeros, infinities and NaN
/// (of both signs) are common.
fn tie_heavy_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        prop::sample::select(vec![
            0.0f32,
            -0.0,
            1.0,
            -1.0,
            2.5,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            -f32::NAN,
        ]),
        -100.0f32..100.0,
    ]
}

fn f32_bits(v: &[(usize, f32)]) -> Vec<(usize, u32)> {
    v.iter().map(|&(i, x)| (i, x.to_bits())).collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn argmax_f32_matches_sort(v in prop::collection::vec(tie_heavy_f32(), 1..40)) {
        let want = topk_ref_f32(&v, 1)[0].0;
        prop_assert_eq!(argmax_f32(&v), Ok(want));
    }

    #[test]
    fn argmax_int_matches_sort(v in prop::collection::vec(-3i8..=3, 1..40),
                               w in prop::collection::vec(any::<i32>(), 1..40)) {
        prop_assert_eq!(argmax_i8(&v), Ok(topk_ref_int(&v, 1)[0].0));
        prop_assert_eq!(argmax_i32(&w), Ok(topk_ref_int(&w, 1)[0].0));
        let wide: Vec<i32> = v.iter().map(|&x| x as i32 * 1000).collect();
        prop_assert_eq!(argmax_i32(&wide), argmax_i8(&v));
    }

    /// Top-k vs the sort-based reference for every k in 0..=n+2 (k > n
    /// returns n items and leaves the rest of the outputs untouched).
    #[test]
    fn topk_f32_matches_sort(v in prop::collection::vec(tie_heavy_f32(), 0..24)) {
        for k in 0..=v.len() + 2 {
            let mut idx = vec![u32::MAX; k];
            let mut top = vec![-7.0f32; k];
            let m = topk_f32(&v, &mut idx, &mut top).unwrap();
            let want = topk_ref_f32(&v, k);
            prop_assert_eq!(m, want.len());
            let got: Vec<(usize, f32)> =
                idx[..m].iter().zip(&top[..m]).map(|(&i, &x)| (i as usize, x)).collect();
            prop_assert_eq!(f32_bits(&got), f32_bits(&want));
            prop_assert!(idx[m..].iter().all(|&i| i == u32::MAX));
            prop_assert!(top[m..].iter().all(|&x| x == -7.0));
        }
    }

    #[test]
    fn topk_int_matches_sort(v in prop::collection::vec(-4i8..=4, 0..24),
                             w in prop::collection::vec(-5i32..=5, 0..24)) {
        for k in 0..=v.len() + 2 {
            let mut idx = vec![0u32; k];
            let mut top = vec![0i8; k];
            let m = topk_i8(&v, &mut idx, &mut top).unwrap();
            let got: Vec<(usize, i8)> =
                idx[..m].iter().zip(&top[..m]).map(|(&i, &x)| (i as usize, x)).collect();
            prop_assert_eq!(got, topk_ref_int(&v, k));
        }
        for k in 0..=w.len() + 2 {
            let mut idx = vec![0u32; k];
            let mut top = vec![0i32; k];
            let m = topk_i32(&w, &mut idx, &mut top).unwrap();
            let got: Vec<(usize, i32)> =
                idx[..m].iter().zip(&top[..m]).map(|(&i, &x)| (i as usize, x)).collect();
            prop_assert_eq!(got, topk_ref_int(&w, k));
        }
    }

    /// Quantised logits: the argmax of the raw int8 values is the argmax of
    /// their dequantised f32 values (monotone map, scale > 0), ties included.
    #[test]
    fn int8_argmax_equals_dequantised(v in prop::collection::vec(any::<i8>(), 1..40),
                                      scale in 0.001f32..10.0, zp in -128i32..=127) {
        let p = QuantParams::new(scale, zp).unwrap();
        let deq: Vec<f32> = v.iter().map(|&q| p.dequantize(q)).collect();
        prop_assert_eq!(argmax_i8(&v), argmax_f32(&deq));
    }

    /// Row-wise argmax equals the per-row function and is identical for
    /// 1, 2, 3 and 7 parts (f32, i8, i32).
    #[test]
    fn argmax_rows_partition_invariant(rows in 0usize..30, cols in 1usize..12, seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let f: Vec<f32> = (0..rows * cols)
            .map(|_| match rng.range_i64(0, 5) {
                0 => f32::NAN,
                1 => 1.0,
                _ => rng.uniform(-2.0, 2.0),
            })
            .collect();
        let q: Vec<i8> = (0..rows * cols).map(|_| rng.range_i64(-3, 3) as i8).collect();
        let w: Vec<i32> = q.iter().map(|&x| x as i32 * 100_000).collect();
        let want_f: Vec<u32> =
            f.chunks(cols).map(|r| argmax_f32(r).unwrap() as u32).collect();
        let want_q: Vec<u32> =
            q.chunks(cols).map(|r| argmax_i8(r).unwrap() as u32).collect();
        for parts in [1, 2, 3, 7] {
            let ex = Sequential(parts);
            let mut of = vec![u32::MAX; rows];
            let mut oq = vec![u32::MAX; rows];
            let mut ow = vec![u32::MAX; rows];
            argmax_rows_f32(&ex, &f, cols, &mut of).unwrap();
            argmax_rows_i8(&ex, &q, cols, &mut oq).unwrap();
            argmax_rows_i32(&ex, &w, cols, &mut ow).unwrap();
            prop_assert_eq!(&of, &want_f);
            prop_assert_eq!(&oq, &want_q);
            prop_assert_eq!(&ow, &want_q);
        }
    }
}

#[test]
fn documented_nan_and_tie_cases() {
    let nan = f32::NAN;
    assert_eq!(argmax_f32(&[nan, nan, nan]), Ok(0));
    assert_eq!(argmax_f32(&[nan, f32::NEG_INFINITY, nan]), Ok(1));
    assert_eq!(argmax_f32(&[-0.0, 0.0]), Ok(0)); // signed zeros tie
    assert_eq!(argmax_f32(&[0.0, -0.0]), Ok(0));
    assert_eq!(argmax_f32(&[1.0, 3.0, nan, 3.0]), Ok(1));
    assert_eq!(argmax_i8(&[5, -128, 5]), Ok(0));
    assert_eq!(argmax_i32(&[i32::MIN, i32::MAX, i32::MAX]), Ok(1));

    let mut idx = [0u32; 5];
    let mut top = [0f32; 5];
    assert_eq!(
        topk_f32(&[nan, 2.0, nan, 2.0, 7.0], &mut idx, &mut top),
        Ok(5)
    );
    assert_eq!(idx, [4, 1, 3, 0, 2]);
    assert_eq!(top[..3], [7.0, 2.0, 2.0]);
    assert!(top[3].is_nan() && top[4].is_nan());
}

#[test]
fn bad_and_empty_input() {
    let invalid = |r: Result<usize, Error>, what: &str| {
        assert!(
            matches!(r, Err(Error::InvalidParameter { what: w, .. }) if w == what),
            "{r:?}"
        )
    };
    invalid(argmax_f32(&[]), "argmax.row");
    invalid(argmax_i8(&[]), "argmax.row");
    invalid(argmax_i32(&[]), "argmax.row");

    let ex = Sequential(3);
    let mut out = [0u32; 2];
    assert_eq!(
        argmax_rows_f32(&ex, &[1.0; 5], 3, &mut out),
        Err(Error::ShapeMismatch {
            what: "argmax.data",
            expected: 6,
            got: 5
        })
    );
    assert_eq!(
        argmax_rows_i8(&ex, &[1; 7], 3, &mut out),
        Err(Error::ShapeMismatch {
            what: "argmax.data",
            expected: 6,
            got: 7
        })
    );
    assert!(matches!(
        argmax_rows_i32(&ex, &[], 0, &mut out),
        Err(Error::InvalidParameter {
            what: "argmax.cols",
            ..
        })
    ));
    // Zero rows: nothing to do, whatever cols is (data must be empty).
    assert_eq!(argmax_rows_f32(&ex, &[], 0, &mut []), Ok(()));
    assert_eq!(argmax_rows_f32(&Sequential(7), &[], 9, &mut []), Ok(()));
    assert!(argmax_rows_f32(&ex, &[1.0], 1, &mut []).is_err());
    assert!(argmax_rows_f32(&ex, &[], usize::MAX, &mut out).is_err()); // 2 * MAX overflows

    let mut idx = [0u32; 3];
    let mut top = [0i32; 2];
    assert_eq!(
        topk_i32(&[1, 2, 3], &mut idx, &mut top),
        Err(Error::ShapeMismatch {
            what: "topk.values_out",
            expected: 3,
            got: 2
        })
    );
    assert_eq!(topk_i32(&[], &mut idx[..2], &mut top), Ok(0));
    assert_eq!(topk_i8(&[1, 2], &mut [], &mut []), Ok(0));
    assert_eq!(topk_f32(&[], &mut [], &mut []), Ok(0));
}
