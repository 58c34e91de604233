//! The int8 spec: requantisation against exact i128 arithmetic and f64,
//! its edge cases (0, +-1, i32::MIN/MAX, shifts at the limits), saturating
//! casts and LUTs against f64 evaluations.

use fourd_core::fixedpoint::{
    requantize_i8, Activation, Lut256, QuantParams, Requant, REQUANT_MAX_SHIFT, REQUANT_MIN_SHIFT,
};
use fourd_core::Error;
use proptest::prelude::*;

/// The rounding rule, evaluated independently in i128:
/// floor((acc * M + 2^(n-1)) / 2^n) with n = 31 - shift, saturated to i32.
fn reference_i128(acc: i32, rq: Requant) -> i32 {
    let n = 31 - rq.shift;
    let num = acc as i128 * rq.multiplier as i128 + (1i128 << (n - 1));
    let q = num.div_euclid(1i128 << n); // floor division
    q.clamp(i32::MIN as i128, i32::MAX as i128) as i32
}

/// |apply(acc) - acc * r| <= 1/2 (output rounding) + |acc| * 2^(shift-32)
/// (Q0.31 rounding of the mantissa: |M/2^31 - m| <= 2^-32, times 2^shift),
/// plus f64's own rounding of acc * r (relative 2^-52, bounded by 1e-6 here).
fn f64_bound(acc: i32, rq: Requant) -> f64 {
    0.5 + (acc as f64).abs() * 2f64.powi(rq.shift - 32) + 1e-6
}

const EDGE_ACCS: [i32; 9] = [
    0,
    1,
    -1,
    2,
    -2,
    i32::MAX,
    i32::MIN,
    i32::MAX - 1,
    i32::MIN + 1,
];

#[test]
fn edge_accumulators_at_every_shift() {
    // Mantissas at both ends of [0.5, 1) and in between, at every shift.
    for shift in REQUANT_MIN_SHIFT..=REQUANT_MAX_SHIFT {
        for m in [
            0.5,
            0.5 + 2f64.powi(-31),
            0.75,
            0.999_999,
            1.0 - 2f64.powi(-31),
        ] {
            let r = m * 2f64.powi(shift);
            let rq = Requant::from_real(r).unwrap();
            assert!((REQUANT_MIN_SHIFT..=REQUANT_MAX_SHIFT + 1).contains(&rq.shift));
            if rq.multiplier != 0 {
                assert!((1 << 30..=i32::MAX).contains(&rq.multiplier), "{rq:?}");
            }
            for acc in EDGE_ACCS {
                let got = rq.apply(acc);
                assert_eq!(got, reference_i128(acc, rq), "acc {acc} r {r} {rq:?}");
                let exact = acc as f64 * r;
                if exact > i32::MAX as f64 + f64_bound(acc, rq) {
                    assert_eq!(got, i32::MAX); // saturation
                } else if exact < i32::MIN as f64 - f64_bound(acc, rq) {
                    assert_eq!(got, i32::MIN);
                } else {
                    let clamped = exact.clamp(i32::MIN as f64, i32::MAX as f64);
                    assert!(
                        (got as f64 - clamped).abs() <= f64_bound(acc, rq),
                        "acc {acc} r {r}"
                    );
                }
            }
        }
    }
}

#[test]
fn zero_and_tiny_multipliers() {
    assert_eq!(Requant::from_real(0.0).unwrap(), Requant::ZERO);
    // Below 2^-32 every i32 accumulator rounds to 0, so exact zero is exact.
    let tiny = Requant::from_real(2f64.powi(-33)).unwrap();
    assert_eq!(tiny, Requant::ZERO);
    for acc in EDGE_ACCS {
        assert_eq!(tiny.apply(acc), 0);
        // and the exact product really is within 1/2 of 0
        assert!((acc as f64 * 2f64.powi(-33)).abs() < 0.5);
    }
    // The smallest representable one: 2^-32 = 0.5 * 2^-31.
    let min = Requant::from_real(2f64.powi(-32)).unwrap();
    assert_eq!(
        min,
        Requant {
            multiplier: 1 << 30,
            shift: REQUANT_MIN_SHIFT
        }
    );
    assert_eq!(min.apply(i32::MAX), 0); // (2^31-1) / 2^32 < 1/2
    assert_eq!(min.apply(i32::MIN), 0); // -1/2 rounds up to 0
    assert_eq!(Requant::from_real(5e-324).unwrap(), Requant::ZERO); // subnormal
}

#[test]
fn mantissa_rounding_to_one_renormalises() {
    // m = 1 - 2^-40 rounds to 1.0 in Q0.31: stored as (2^30, shift + 1).
    let rq = Requant::from_real(1.0 - 2f64.powi(-40)).unwrap();
    assert_eq!(
        rq,
        Requant {
            multiplier: 1 << 30,
            shift: 1
        }
    );
    assert_eq!(rq.apply(1000), 1000);
}

#[test]
fn rejects_unrepresentable_multipliers() {
    for bad in [f64::NAN, f64::INFINITY, -1.0, -1e-9] {
        assert!(
            matches!(Requant::from_real(bad), Err(Error::InvalidParameter { .. })),
            "{bad}"
        );
    }
    // 2^30 needs shift 31.
    assert_eq!(
        Requant::from_real(2f64.powi(30)),
        Err(Error::OutOfRange {
            what: "requant shift",
            index: 0,
            value: 31,
            min: -31,
            max: 30
        })
    );
    // Just below 2^30 is fine, at shift 30.
    let rq = Requant::from_real(2f64.powi(30) * 0.75).unwrap();
    assert_eq!(rq.shift, 30);
    assert_eq!(rq.apply(1), 805_306_368);
    assert_eq!(rq.apply(3), i32::MAX); // saturates
    assert_eq!(rq.apply(-3), i32::MIN);
}

#[test]
fn hand_built_out_of_range_shift_does_not_panic() {
    for shift in [-100, -32, 31, 100] {
        let rq = Requant {
            multiplier: 1 << 30,
            shift,
        };
        for acc in EDGE_ACCS {
            let _ = rq.apply(acc);
        }
    }
}

#[test]
fn requantize_i8_saturates_and_adds_zero_point() {
    let rq = Requant::from_real(0.25).unwrap();
    assert_eq!(requantize_i8(0, rq, -5), -5);
    assert_eq!(requantize_i8(400, rq, 10), 110);
    assert_eq!(requantize_i8(4000, rq, 10), 127);
    assert_eq!(requantize_i8(-4000, rq, 10), -128);
    assert_eq!(
        requantize_i8(i32::MAX, Requant::from_real(1.0).unwrap(), 127),
        127
    );
    assert_eq!(
        requantize_i8(i32::MIN, Requant::from_real(1.0).unwrap(), -128),
        -128
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4096))]

    /// Random accumulators and log-uniform multipliers over the whole range.
    #[test]
    fn matches_i128_and_f64(acc in any::<i32>(), log2r in -34.0f64..29.9) {
        let r = 2f64.powf(log2r);
        let rq = Requant::from_real(r).unwrap();
        let got = rq.apply(acc);
        if rq.multiplier != 0 {
            prop_assert_eq!(got, reference_i128(acc, rq));
        } else {
            prop_assert_eq!(got, 0);
        }
        let exact = acc as f64 * r;
        if exact.abs() < 2_147_483_000.0 {
            prop_assert!((got as f64 - exact).abs() <= f64_bound(acc, rq));
        }
        // The stored pair represents r to 2^-32 relative of its power of two.
        prop_assert!((rq.to_real() - r).abs() <= 2f64.powi(rq.shift - 32) + r * 1e-15);
    }

    /// Small accumulators with small multipliers: the common layer case.
    #[test]
    fn small_layer_multipliers(acc in -2_000_000i32..2_000_000, r in 1e-6f64..1.0) {
        let rq = Requant::from_real(r).unwrap();
        let got = rq.apply(acc) as f64;
        prop_assert!((got - acc as f64 * r).abs() <= f64_bound(acc, rq));
    }

    /// QuantParams round trip: dequantize(quantize(x)) is within half a step
    /// of x inside the representable range.
    #[test]
    fn quantize_round_trip(lo in -50.0f32..0.0, hi in 0.01f32..50.0, t in 0.0f32..1.0) {
        let q = QuantParams::from_range(lo, hi);
        let x = lo + (hi - lo) * t;
        let back = q.dequantize(q.quantize(x));
        // from_range may clamp the zero point by <= 1 step at the range ends.
        prop_assert!((back - x).abs() <= q.scale * 1.5 + 1e-6, "x {} back {} {:?}", x, back, q);
    }
}

/// An activation in f64, independent of fourd's fmath.
fn activation_f64(act: Activation, x: f64) -> f64 {
    match act {
        Activation::Identity => x,
        Activation::Relu => x.max(0.0),
        Activation::Gelu => 0.5 * x * (1.0 + erf_ref(x / std::f64::consts::SQRT_2)),
        Activation::Sigmoid => 1.0 / (1.0 + (-x).exp()),
        Activation::Tanh => x.tanh(),
        Activation::Exp => x.exp(),
    }
}

/// erf by Simpson integration of 2/sqrt(pi) e^{-t^2} (independent of fmath).
fn erf_ref(x: f64) -> f64 {
    let n = 20_000;
    let h = x / n as f64;
    let f = |t: f64| (-t * t).exp();
    let mut s = f(0.0) + f(x);
    for i in 1..n {
        s += f(i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
    }
    s * h / 3.0 * 2.0 / std::f64::consts::PI.sqrt()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// Every LUT entry is the output quantisation of the exact f64 function of
    /// the dequantised input: within 1/2 LSB of y/s_out + zp (the rounding),
    /// plus 1e-3 LSB for the f32 evaluation of f and of the dequantisation,
    /// or saturated at -128/127 when y is outside the output range.
    #[test]
    fn lut_entries_match_f64(
        act_i in 0usize..6,
        s_in in 0.005f32..0.2, zp_in in -128i32..=127,
        s_out in 0.002f32..0.2, zp_out in -128i32..=127,
    ) {
        let acts = [Activation::Identity, Activation::Relu, Activation::Gelu,
                    Activation::Sigmoid, Activation::Tanh, Activation::Exp];
        let act = acts[act_i];
        let pin = QuantParams::new(s_in, zp_in).unwrap();
        let pout = QuantParams::new(s_out, zp_out).unwrap();
        let lut = Lut256::for_activation(act, pin, pout);
        for q in -128i32..=127 {
            let x = s_in as f64 * (q - zp_in) as f64;
            let y = activation_f64(act, x) / s_out as f64 + zp_out as f64;
            let got = lut.get(q as i8) as f64;
            if y <= -128.5 { prop_assert_eq!(got, -128.0); }
            else if y >= 127.5 { prop_assert_eq!(got, 127.0); }
            else { prop_assert!((got - y).abs() <= 0.5 + 1e-3, "{:?} q {} got {} want {}", act, q, got, y); }
        }
    }
}
