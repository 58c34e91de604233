//! Calibration range methods (fourd-quant `calibrate`) on known
//! distributions, each checked against values derived independently here
//! (sorted-sample percentiles, a literal transcription of TensorRT's
//! entropy pseudocode, quantisation MSE measured on the samples, bins
//! computed per value), the exact re-binning rule, degenerate inputs, and
//! a whole-network comparison of calibrated vs naive min / max int8 models
//! on thinned real KITTI scans.

use fourd_core::config::{ClassSet, Config};
use fourd_core::exec::Sequential;
use fourd_core::fixedpoint::QuantParams;
use fourd_quant::calibrate::{
    entropy_threshold, network_ranges, observed, ranges, tensor_range, CalibWarning,
    HistogramObserver, MovingMinMax, RangeMethod, TensorHistogram, HIST_BINS,
};
use fourd_quant::{calibrate_engine, quantise_engine_model, seeded_engine_model, MinMax};
use fourd_testkit::clips::kitti_sequence;
use fourd_testkit::engine::{self as tk, Models};
use fourd_testkit::rng::Rng;

const FALLBACK: QuantParams = QuantParams {
    scale: 1.0 / 128.0,
    zero_point: 0,
};

fn gaussian(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.normal() as f32).collect()
}

fn laplace(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let u = rng.unit() - 0.5;
            let m = (1.0 - 2.0 * u.abs()).max(1e-300);
            (-u.signum() * m.ln()) as f32
        })
        .collect()
}

fn hist(values: &[f32]) -> TensorHistogram {
    let mut h = TensorHistogram::new();
    h.add(values);
    h
}

fn range(h: &TensorHistogram, m: RangeMethod) -> (f32, f32) {
    let (lo, hi, _) = tensor_range("t", h, m).unwrap();
    (lo, hi)
}

/// Mean squared error of quantising `x` with `from_range(lo, hi)`.
fn quant_mse(x: &[f32], lo: f32, hi: f32) -> f64 {
    let p = QuantParams::from_range(lo, hi);
    x.iter()
        .map(|&v| {
            let e = p.dequantize(p.quantize(v)) as f64 - v as f64;
            e * e
        })
        .sum::<f64>()
        / x.len() as f64
}

/// The `q`-quantile of a sorted sample (nearest rank).
fn quantile(sorted: &[f32], q: f64) -> f32 {
    let k = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[k - 1]
}

#[test]
fn minmax_takes_the_outlier() {
    let mut rng = Rng::new(1);
    let mut x = gaussian(&mut rng, 100_000);
    x.extend([40.0, -0.5, 39.0]);
    let h = hist(&x);
    let lo = x.iter().copied().fold(f32::INFINITY, f32::min);
    let (a, b) = range(&h, RangeMethod::MinMax);
    assert_eq!((a, b), (lo, 40.0));
    // The observer's min / max equals the MinMax observer's.
    let mut obs = HistogramObserver::new();
    obs.add("t", &x);
    let mut mm = MinMax::new();
    mm.add("t", &x);
    assert_eq!(obs.minmax().params("t"), mm.params("t"));
    let (r, w) = ranges(&obs, RangeMethod::MinMax).unwrap();
    assert_eq!(r.params("t"), mm.params("t"));
    assert!(w.is_empty());
}

/// TensorRT's pseudocode transcribed literally (O(n^2), float arrays,
/// normalise, sum of logs): reference for the prefix-sum implementation.
fn naive_entropy_bin(bins: &[u64]) -> usize {
    let n = bins.len();
    let mut best = (f64::INFINITY, n);
    for i in 128..=n {
        let mut p: Vec<f64> = bins[..i].iter().map(|&c| c as f64).collect();
        let outliers: f64 = bins[i..].iter().map(|&c| c as f64).sum();
        p[i - 1] += outliers;
        let mut q = vec![0.0f64; i];
        for g in 0..128 {
            let (a, b) = (g * i / 128, (g + 1) * i / 128);
            let total: f64 = bins[a..b].iter().map(|&c| c as f64).sum();
            let nonzero = bins[a..b].iter().filter(|&&c| c > 0).count();
            for j in a..b {
                if bins[j] > 0 {
                    q[j] = total / nonzero as f64;
                }
            }
        }
        let (sp, sq): (f64, f64) = (p.iter().sum(), q.iter().sum());
        let mut kl = 0.0;
        for j in 0..i {
            if p[j] > 0.0 {
                let (pj, qj) = (p[j] / sp, q[j] / sq);
                kl += if qj > 0.0 {
                    pj * (pj / qj).ln()
                } else {
                    f64::INFINITY
                };
            }
        }
        if kl < best.0 - 1e-12 {
            best = (kl, i);
        }
    }
    best.1
}

#[test]
fn entropy_threshold_lands_in_the_bulk_minmax_takes_the_outlier() {
    // sigma 1, 0.01 % outliers at +-50 sigma.
    let mut rng = Rng::new(2);
    let mut x = gaussian(&mut rng, 1_000_000);
    for k in 0..100 {
        x[k * 9973] = if k % 2 == 0 { 50.0 } else { -50.0 };
    }
    let h = hist(&x);
    let (lo, hi) = range(&h, RangeMethod::Entropy);
    let (mlo, mhi) = range(&h, RangeMethod::MinMax);
    println!("entropy [{lo:.3}, {hi:.3}], min/max [{mlo}, {mhi}]");
    assert!((2.0..=8.0).contains(&hi), "entropy hi {hi}");
    assert!((-8.0..=-2.0).contains(&lo), "entropy lo {lo}");
    assert_eq!((mlo, mhi), (-50.0, 50.0));
    // The threshold is the literal pseudocode's, bin for bin.
    for side in [h.pos(), h.neg()] {
        let n = side.used_bins();
        let i = naive_entropy_bin(&side.bins()[..n]);
        let t = (i as f64 * side.bin_width()).min(side.max() as f64);
        let got = entropy_threshold(side, 0);
        assert!((got - t).abs() <= 1e-9, "side: {got} vs naive {t}");
    }
    // Clipping at the entropy range beats min/max on the bulk's MSE
    // (the outliers themselves are clipped, which KL accepts).
    let bulk: Vec<f32> = x.iter().copied().filter(|v| v.abs() < 10.0).collect();
    assert!(quant_mse(&bulk, lo, hi) < 0.1 * quant_mse(&bulk, mlo, mhi));

    // One-signed (ReLU) data: lo stays 0, hi in the bulk.
    let relu: Vec<f32> = x.iter().map(|v| v.max(0.0)).collect();
    let (rlo, rhi) = range(&hist(&relu), RangeMethod::Entropy);
    assert_eq!(rlo, 0.0);
    assert!((2.0..=8.0).contains(&rhi), "relu entropy hi {rhi}");
    // ... and is the pseudocode's on the histogram without its zeros.
    let rh = hist(&relu);
    let mut bins = rh.pos().bins()[..rh.pos().used_bins()].to_vec();
    bins[0] -= rh.zeros();
    let t = (naive_entropy_bin(&bins) as f64 * rh.pos().bin_width()).min(rh.pos().max() as f64);
    assert!((rhi as f64 - t).abs() <= 1e-6, "{rhi} vs naive {t}");
}

#[test]
fn percentile_of_uniform_is_the_sample_quantile_within_a_bin() {
    let mut rng = Rng::new(3);
    let x = rng.vec_f32(1_000_000, 0.0, 1.0);
    let h = hist(&x);
    let mut s = x.clone();
    s.sort_by(f32::total_cmp);
    // max < 1: bin width 2^-11 (the range is [0, 1)).
    let w = h.pos().bin_width();
    assert_eq!(w, 2f64.powi(-11));
    for p in [99.9, 99.99, 50.0] {
        let (lo, hi) = range(&h, RangeMethod::Percentile(p));
        let q = quantile(&s, p / 100.0);
        assert_eq!(lo, 0.0);
        assert!(
            (hi as f64 - q as f64).abs() <= w,
            "p {p}: {hi} vs sample {q}"
        );
    }
    let (_, hi) = range(&h, RangeMethod::Percentile(99.9));
    assert!((hi - 0.999).abs() <= 0.001 + w as f32, "{hi}");
    assert_eq!(range(&h, RangeMethod::Percentile(100.0)).1, s[s.len() - 1]);

    // Two-sided: each side clips its own tail.
    let y: Vec<f32> = x.iter().map(|v| 2.0 * v - 1.0).collect();
    let (lo, hi) = range(&hist(&y), RangeMethod::Percentile(99.0));
    let neg: Vec<f32> = {
        let mut v: Vec<f32> = y.iter().filter(|v| **v < 0.0).map(|v| -v).collect();
        v.sort_by(f32::total_cmp);
        v
    };
    let pos: Vec<f32> = {
        let mut v: Vec<f32> = y.iter().filter(|v| **v >= 0.0).copied().collect();
        v.sort_by(f32::total_cmp);
        v
    };
    assert!((hi - quantile(&pos, 0.99)).abs() <= 2f32.powi(-11));
    assert!((-lo - quantile(&neg, 0.99)).abs() <= 2f32.powi(-11));
}

#[test]
fn mse_on_laplace_clips_below_the_max_and_beats_minmax() {
    let mut rng = Rng::new(4);
    let x = laplace(&mut rng, 400_000);
    let h = hist(&x);
    let (mlo, mhi) = range(&h, RangeMethod::MinMax);
    let (lo, hi) = range(&h, RangeMethod::Mse);
    let (e_mm, e_mse) = (quant_mse(&x, mlo, mhi), quant_mse(&x, lo, hi));
    println!("laplace: min/max [{mlo:.2}, {mhi:.2}] mse {e_mm:.3e}; MSE [{lo:.2}, {hi:.2}] mse {e_mse:.3e}");
    assert!(hi < 0.95 * mhi && lo > 0.95 * mlo);
    assert!(e_mse < 0.9 * e_mm, "{e_mse} vs {e_mm}");
    // Near the best symmetric clip measured by brute force on the sample
    // (thresholds every 0.25): within 5 % of its MSE.
    let best = (4..=64)
        .map(|k| quant_mse(&x, -(k as f32) * 0.25, k as f32 * 0.25))
        .fold(f64::INFINITY, f64::min);
    assert!(e_mse <= 1.05 * best, "{e_mse} vs brute force {best}");
    // Entropy and percentile also clip the Laplace tail.
    let (_, ehi) = range(&h, RangeMethod::Entropy);
    assert!(ehi < mhi);
}

#[test]
fn rebinning_is_exact_and_order_invariant() {
    // Wide dynamic range: the range doubles many times as chunks arrive.
    let mut rng = Rng::new(5);
    let x: Vec<f32> = (0..60_000)
        .map(|i| {
            let g = rng.normal() as f32;
            match i % 4 {
                0 => g * 1e-3,
                1 => g,
                2 => g * 300.0,
                _ => (rng.unit() as f32) * 7.0,
            }
        })
        .chain([f32::NAN, f32::INFINITY, 0.0, -0.0])
        .collect();
    let whole = hist(&x);
    // Ascending magnitude (many doublings), reversed, odd chunks, and two
    // halves merged.
    let mut sorted = x.clone();
    sorted.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    let mut asc = TensorHistogram::new();
    for c in sorted.chunks(1000) {
        asc.add(c);
    }
    let mut rev = TensorHistogram::new();
    for c in x.rchunks(7) {
        rev.add(c);
    }
    let (a, b) = x.split_at(12_345);
    let mut m1 = hist(b);
    m1.merge(&hist(a));
    assert_eq!(asc, whole);
    assert_eq!(rev, whole);
    assert_eq!(m1, whole);
    // Bins derived per value from the final width: floor(|v| / 2^e).
    for (side, neg) in [(whole.pos(), false), (whole.neg(), true)] {
        let w = side.bin_width();
        let mut bins = vec![0u64; HIST_BINS];
        for &v in x.iter().filter(|v| v.is_finite() && ((**v < 0.0) == neg)) {
            bins[((v.abs() as f64) / w).floor() as usize] += 1;
        }
        assert_eq!(side.bins(), &bins[..]);
        // e is the smallest with max / 2^e < 2048.
        assert!((side.max() as f64) / w < 2048.0 && (side.max() as f64) / w >= 1024.0);
    }
    assert_eq!(whole.non_finite(), 2);
    assert_eq!(whole.zeros(), 2);
    assert_eq!(whole.count(), 60_002);
}

#[test]
fn degenerate_inputs_get_the_fallback_and_a_warning() {
    let methods = [
        RangeMethod::MinMax,
        RangeMethod::Percentile(99.99),
        RangeMethod::Entropy,
        RangeMethod::Mse,
    ];
    let mut obs = HistogramObserver::new();
    obs.add("zeros", &[0.0; 1000]);
    obs.add("const", &[3.0; 500]);
    obs.add("negconst", &[-2.0; 10]);
    obs.add("empty", &[]);
    obs.add("nan", &[f32::NAN, f32::NEG_INFINITY]);
    obs.add("mostly_zero", &{
        let mut v = vec![0.0f32; 100_000];
        v[7] = 5.0;
        v
    });
    for m in methods {
        let (r, w) = ranges(&obs, m).unwrap();
        for t in ["zeros", "empty", "nan"] {
            assert_eq!(r.params(t), FALLBACK, "{t} {m:?}");
        }
        for (t, v) in [("const", 3.0f32), ("negconst", -2.0)] {
            let p = r.params(t);
            assert!(p.scale > 0.0 && p.scale.is_finite());
            assert!((p.dequantize(p.quantize(v)) - v).abs() <= 1e-6, "{t} {m:?}");
        }
        let has = |f: &dyn Fn(&CalibWarning) -> bool| w.iter().any(f);
        assert!(has(
            &|x| matches!(x, CalibWarning::AllZero { name, count: 1000 } if name == "zeros")
        ));
        assert!(has(
            &|x| matches!(x, CalibWarning::Empty { name } if name == "empty")
        ));
        assert!(has(
            &|x| matches!(x, CalibWarning::Empty { name } if name == "nan")
        ));
        assert!(has(
            &|x| matches!(x, CalibWarning::NonFinite { name, count: 2 } if name == "nan")
        ));
        assert!(has(
            &|x| matches!(x, CalibWarning::Constant { name, value, count: 500 } if name == "const" && *value == 3.0)
        ));
        assert!(has(
            &|x| matches!(x, CalibWarning::Constant { name, .. } if name == "negconst")
        ));
        let p = r.params("mostly_zero");
        assert!(p.scale > 0.0 && p.scale.is_finite());
    }
    // 99.99 % zeros: the 99th percentile is 0, so percentile falls back
    // to min/max and says so.
    let (r, w) = ranges(&obs, RangeMethod::Percentile(99.0)).unwrap();
    assert_eq!(r.range("mostly_zero").map(|g| g.max), Some(5.0));
    assert!(w.iter().any(|x| matches!(x,
        CalibWarning::MethodFallback { name, .. } if name == "mostly_zero")));
    // Bad parameters are errors, not panics.
    for p in [0.0, -1.0, 100.5, f64::NAN] {
        assert!(ranges(&obs, RangeMethod::Percentile(p)).is_err(), "{p}");
    }
}

#[test]
fn moving_average_minmax_follows_ort_rule() {
    let mut m = MovingMinMax::new(0.5).unwrap();
    m.add("t", &[0.0, 1.0, 0.5]);
    m.add("t", &[-2.0, 3.0]);
    m.add("t", &[f32::NAN]); // no finite value: no change
    m.add("t", &[1.0, 1.0]);
    // min: 0 -> 0 + .5 (-2 - 0) = -1 -> -1 + .5 (1 + 1) = 0
    // max: 1 -> 1 + .5 (3 - 1) = 2 -> 2 + .5 (1 - 2) = 1.5
    let r = m.range("t").unwrap();
    assert_eq!(
        (r.min, r.max, r.batches, r.count, r.non_finite),
        (0.0, 1.5, 3, 7, 1)
    );
    assert_eq!(m.to_minmax().params("t"), QuantParams::from_range(0.0, 1.5));
    // c = 1: the last batch.
    let mut last = MovingMinMax::new(1.0).unwrap();
    last.add("t", &[-5.0, 5.0]);
    last.add("t", &[-1.0, 2.0]);
    let r = last.range("t").unwrap();
    assert_eq!((r.min, r.max), (-1.0, 2.0));
    for c in [0.0, -0.1, 1.5, f64::NAN] {
        assert!(MovingMinMax::new(c).is_err());
    }
}

/// Every (layer, step) SQNR of int8 vs f32 with non-zero float energy,
/// in lockstep order (the same sequence for every model of one float).
fn layer_sqnr(m: &Models, clips: &[fourd_core::engine::Clip<'_>]) -> Vec<(String, f64)> {
    let (_, _, stats) = tk::lockstep(m, clips, 2);
    stats
        .iter()
        .flatten()
        .filter(|l| l.energy > 0.0)
        .map(|l| (l.name.clone(), l.sqnr_db.min(200.0)))
        .collect()
}

fn mean(v: &[(String, f64)]) -> f64 {
    v.iter().map(|p| p.1).sum::<f64>() / v.len().max(1) as f64
}

#[test]
fn calibrated_tiny_network_vs_naive_minmax_on_kitti() {
    let cfg = Config {
        score_threshold: 0.05,
        ..Config::tiny().with_classes(ClassSet::SemanticKitti)
    };
    let seq: Vec<_> = kitti_sequence().iter().map(|s| tk::thin(s, 32)).collect();
    let clips = tk::lidar_clips(&seq);
    let exec = Sequential(2);
    let float = seeded_engine_model(&cfg, 3).unwrap();
    let h: HistogramObserver = observed(&cfg, &float, &clips, &exec).unwrap();
    // The histogram observer's min/max is calibrate_engine's, exactly.
    let naive = calibrate_engine(&cfg, &float, &clips, &exec).unwrap();
    assert_eq!(
        ranges(&h, RangeMethod::MinMax).unwrap().0.table(),
        naive.table()
    );

    // Tail ratio of a layer: max |x| over its 99.9th percentile (per side,
    // the larger): ~1.1-1.3 for bounded or Gaussian-like data, large
    // with outliers.
    let tail = |name: &str| {
        let Some(t) = h.get(name) else { return 0.0 };
        let (lo, hi) = range(t, RangeMethod::Percentile(99.9));
        let amax = t.max().abs().max(t.min().abs()) as f64;
        amax / (lo.abs().max(hi.abs()) as f64).max(1e-30)
    };
    let build = |ranges: MinMax| {
        let (int8, fallback) = quantise_engine_model(&cfg, &float, &ranges).unwrap();
        Models {
            cfg,
            float: float.clone(),
            ranges,
            int8,
            fallback,
        }
    };
    let base_layers = layer_sqnr(&build(naive.clone()), &clips);
    let base = mean(&base_layers);
    println!(
        "min/max: mean per-layer SQNR {base:.2} dB over {} layer-steps",
        base_layers.len()
    );
    // (method, mean over all layer-steps, mean gain and share of better
    // layer-steps on the LiDAR backbone, mean gain on heavy-tailed layers)
    let mut results = Vec::new();
    for m in [
        RangeMethod::Entropy,
        RangeMethod::Percentile(99.99),
        RangeMethod::Mse,
    ] {
        let (r, w) = network_ranges(&h, m).unwrap();
        // Graph inputs keep min / max.
        assert_eq!(r.params("input.points"), naive.params("input.points"));
        let layers = layer_sqnr(&build(r), &clips);
        assert_eq!(layers.len(), base_layers.len());
        let pairs: Vec<(&str, f64)> = layers
            .iter()
            .zip(&base_layers)
            .map(|(a, b)| {
                assert_eq!(a.0, b.0);
                (a.0.as_str(), a.1 - b.1)
            })
            .collect();
        let group = |f: &dyn Fn(&str) -> bool| {
            let g: Vec<f64> = pairs.iter().filter(|p| f(p.0)).map(|p| p.1).collect();
            let better = g.iter().filter(|d| **d > 0.0).count();
            (
                g.iter().sum::<f64>() / g.len().max(1) as f64,
                better as f64 / g.len().max(1) as f64,
                g.len(),
            )
        };
        let all = mean(&layers);
        let lidar = group(&|n| n.starts_with("lidar."));
        let decoder = group(&|n| n.starts_with("decoder."));
        let tailed = group(&|n| tail(n) > 1.5);
        println!(
            "{m:?}: mean {all:.2} dB ({:+.2} vs min/max, better on {:.0} % of {} layer-steps); \
             lidar.* {:+.2} dB ({:.0} % better); decoder.* {:+.2} dB ({:.0} % better); \
             tail > 1.5 ({} layer-steps) {:+.2} dB; {} warnings",
            all - base,
            100.0 * group(&|_| true).1,
            layers.len(),
            lidar.0,
            100.0 * lidar.1,
            decoder.0,
            100.0 * decoder.1,
            tailed.2,
            tailed.0,
            w.len()
        );
        results.push((m, all, lidar));
    }
    // Measured on this seeded model (numbers in the commit / report): the
    // seeded activations are near-Gaussian or bounded, so min / max is
    // already close to optimal and only MSE improves on it: over all
    // layers (barely) and clearly on the LiDAR backbone (most layer-steps
    // better). Entropy clips ReLU tails that per-layer SQNR (an MSE
    // measure) values, and is worse; percentile 99.99 slightly worse.
    let (_, mse_all, mse_lidar) = results[2];
    assert!(
        mse_all >= base,
        "MSE {mse_all:.2} dB < min/max {base:.2} dB"
    );
    assert!(mse_lidar.0 > 0.0 && mse_lidar.1 > 0.6, "{mse_lidar:?}");
}
