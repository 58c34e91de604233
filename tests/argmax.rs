//! Argmax (the panoptic query's class): sort-based references, NaN and tie
//! rules, bad input.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use fourd_core::fixedpoint::QuantParams;
use fourd_core::kernels::argmax::{argmax_f32, argmax_i8};
use fourd_core::Error;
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

/// Reference argmax: the first of all (index, value) pairs sorted by the
/// order.
fn argmax_ref_f32(v: &[f32]) -> usize {
    let mut all: Vec<(usize, f32)> = v.iter().copied().enumerate().collect();
    all.sort_by(|&a, &b| rank_f32(a, b));
    all[0].0
}

fn argmax_ref_i8(v: &[i8]) -> usize {
    let mut all: Vec<(usize, i8)> = v.iter().copied().enumerate().collect();
    // Stable sort, descending by value: equal values keep index order.
    all.sort_by_key(|p| std::cmp::Reverse(p.1));
    all[0].0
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

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn argmax_f32_matches_sort(v in prop::collection::vec(tie_heavy_f32(), 1..40)) {
        let (i, x) = argmax_f32(&v).unwrap();
        prop_assert_eq!(i, argmax_ref_f32(&v));
        prop_assert_eq!(x.to_bits(), v[i].to_bits());
    }

    #[test]
    fn argmax_i8_matches_sort(v in prop::collection::vec(-3i8..=3, 1..40)) {
        let i = argmax_ref_i8(&v);
        prop_assert_eq!(argmax_i8(&v), Ok((i, v[i])));
    }

    /// Quantised logits: the argmax of the raw int8 values is the argmax of
    /// their dequantised f32 values (monotone map, scale > 0), ties included.
    #[test]
    fn int8_argmax_equals_dequantised(v in prop::collection::vec(any::<i8>(), 1..40),
                                      scale in 0.001f32..10.0, zp in -128i32..=127) {
        let p = QuantParams::new(scale, zp).unwrap();
        let deq: Vec<f32> = v.iter().map(|&q| p.dequantize(q)).collect();
        prop_assert_eq!(argmax_i8(&v).map(|b| b.0), argmax_f32(&deq).map(|b| b.0));
    }
}

#[test]
fn documented_nan_and_tie_cases() {
    let nan = f32::NAN;
    let index = |v: &[f32]| argmax_f32(v).map(|b| b.0);
    assert_eq!(index(&[nan, nan, nan]), Ok(0));
    assert_eq!(index(&[nan, f32::NEG_INFINITY, nan]), Ok(1));
    assert_eq!(index(&[-0.0, 0.0]), Ok(0)); // signed zeros tie
    assert_eq!(index(&[0.0, -0.0]), Ok(0));
    assert_eq!(index(&[1.0, 3.0, nan, 3.0]), Ok(1));
    assert_eq!(argmax_i8(&[5, -128, 5]), Ok((0, 5)));
}

#[test]
fn empty_input() {
    let invalid = |r: Result<usize, Error>| {
        assert!(
            matches!(
                r,
                Err(Error::InvalidParameter {
                    what: "argmax.row",
                    ..
                })
            ),
            "{r:?}"
        )
    };
    invalid(argmax_f32(&[]).map(|b| b.0));
    invalid(argmax_i8(&[]).map(|b| b.0));
}
