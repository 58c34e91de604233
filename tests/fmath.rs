//! fourd-core's no_std elementary functions against std's (which are
//! correctly rounded or within 1 ulp on glibc), over the domains fourd uses.

use fourd_core::fmath;
use proptest::prelude::*;

/// Distance in units in the last place between two f32 values.
fn ulps(a: f32, b: f32) -> u32 {
    if a == b {
        return 0;
    }
    let key = |x: f32| {
        let i = x.to_bits() as i32;
        if i < 0 {
            i32::MIN - i
        } else {
            i
        }
    };
    (key(a) as i64 - key(b) as i64)
        .unsigned_abs()
        .min(u32::MAX as u64) as u32
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(20_000))]

    #[test]
    fn exp_within_one_ulp(x in -87.0f32..88.0) {
        prop_assert!(ulps(fmath::exp(x), x.exp()) <= 1, "x {}", x);
    }

    #[test]
    fn sqrt_within_one_ulp(x in 0.0f32..1e30) {
        prop_assert!(ulps(fmath::sqrt(x), x.sqrt()) <= 1, "x {}", x);
    }

    #[test]
    fn floor_and_round_exact(x in -1e7f32..1e7) {
        prop_assert_eq!(fmath::floor(x), x.floor());
        prop_assert_eq!(fmath::round(x), x.round());
        let h = fmath::floor(x) + 0.5; // exact halves
        prop_assert_eq!(fmath::round(h), h.round());
    }

    #[test]
    fn tanh_sigmoid_within_two_ulp(x in -20.0f32..20.0) {
        prop_assert!(ulps(fmath::tanh(x), x.tanh()) <= 2, "tanh {}", x);
        let s = (1.0 / (1.0 + (-(x as f64)).exp())) as f32;
        prop_assert!(ulps(fmath::sigmoid(x), s) <= 1, "sigmoid {}", x);
    }

    /// sin/cos: absolute error below 2^-24 + 1e-13 |x| for |x| < 1e4 (the
    /// f64 reduction by pi/2 is exact to ~1e-16 |x|; the f32 rounding adds
    /// at most half an ulp of a value <= 1).
    #[test]
    fn sin_cos_accurate(x in -1e4f32..1e4) {
        let (s, c) = ((x as f64).sin(), (x as f64).cos());
        prop_assert!((fmath::sin(x) as f64 - s).abs() <= 6e-8 + 1e-13 * x.abs() as f64, "sin {}", x);
        prop_assert!((fmath::cos(x) as f64 - c).abs() <= 6e-8 + 1e-13 * x.abs() as f64, "cos {}", x);
    }
}

/// erfc(a), a >= 0, independently: Simpson integral of 2/sqrt(pi) e^{-t^2}
/// over [0, a] for a < 2, and for a >= 2 the Lentz-free continued fraction
/// evaluated bottom-up (200 terms).
fn erfc_ref(a: f64) -> f64 {
    if a < 2.0 {
        1.0 - erf_ref(a)
    } else {
        let mut cf = a;
        for k in (1..200).rev() {
            cf = a + (k as f64 / 2.0) / cf;
        }
        (-a * a).exp() / std::f64::consts::PI.sqrt() / cf
    }
}

/// erf against an independent reference.
fn erf_ref(x: f64) -> f64 {
    let a = x.abs();
    let r = if a < 2.0 {
        let n = 4000;
        let h = a / n as f64;
        let f = |t: f64| (-t * t).exp();
        let mut s = f(0.0) + f(a);
        for i in 1..n {
            s += f(i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
        }
        s * h / 3.0 * 2.0 / std::f64::consts::PI.sqrt()
    } else {
        1.0 - erfc_ref(a)
    };
    r.copysign(x)
}

#[test]
fn erf_and_gelu_match_references() {
    let mut worst = 0.0f64;
    for i in -8000..=8000 {
        let x = i as f64 / 1000.0;
        let e = fmath::erf64(x);
        let want = erf_ref(x);
        worst = worst.max((e - want).abs());
        assert!((e - want).abs() <= 1e-12, "erf({x}) = {e}, want {want}");
        let g = fmath::gelu(x as f32) as f64;
        let xf = x as f32 as f64;
        let t = xf / std::f64::consts::SQRT_2;
        let gw = if xf < 0.0 {
            0.5 * xf * erfc_ref(-t)
        } else {
            0.5 * xf * (1.0 + erf_ref(t))
        };
        if x >= 2.0 {
            let ec = fmath::erfc64(x);
            assert!((ec - erfc_ref(x)).abs() <= 1e-13 * erfc_ref(x), "erfc({x})");
        }
        assert!(
            (g - gw).abs() <= 1e-7 * gw.abs().max(1e-30) + 1e-38,
            "gelu({x}) {g} {gw}"
        );
    }
    eprintln!("erf max abs error {worst:e}");
}

#[test]
fn special_values() {
    assert!(fmath::exp(f32::NAN).is_nan());
    assert_eq!(fmath::exp(f32::INFINITY), f32::INFINITY);
    assert_eq!(fmath::exp(f32::NEG_INFINITY), 0.0);
    assert_eq!(fmath::exp(100.0), f32::INFINITY);
    assert_eq!(fmath::exp(-200.0), 0.0);
    assert!(fmath::sqrt(-1.0).is_nan());
    assert_eq!(fmath::sqrt(0.0), 0.0);
    assert_eq!(fmath::sqrt(f32::INFINITY), f32::INFINITY);
    assert_eq!(fmath::sqrt(1e-45), 1e-45f32.sqrt());
    assert!(fmath::tanh(f32::NAN).is_nan());
    assert_eq!(fmath::tanh(50.0), 1.0);
    assert_eq!(fmath::sigmoid(-200.0), 0.0);
    assert!(fmath::gelu(f32::NAN).is_nan());
    assert!(fmath::sin(f32::INFINITY).is_nan());
    assert_eq!(fmath::floor(-0.5), -1.0);
    assert_eq!(fmath::round(-2.5), -3.0);
    assert_eq!(fmath::erf(10.0), 1.0);
}
