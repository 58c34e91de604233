//! fourd-quant's weights pipeline on a mini network written with the
//! generic `Load` calls (the graph modules have no `Model` loaders yet):
//! `input.x [16 x 24] -> net.fc1 (linear 24 -> 48, ReLU) -> net.fc2 (linear
//! 48 -> 32, fused residual net.queries [16 x 32], a learned tensor) ->
//! net.norm (LayerNorm 32)`.
//!
//! Pipeline under test: record the wants, seed the float model, run it f32
//! with the `MinMax` observer over a calibration set, quantise, load the
//! int8 model through the same loader and run it. Checked: recorded wants ==
//! map keys (f32 and int8), determinism, int8 vs f32 SQNR on a held-out
//! input, the bias input-scale hint, errors naming the tensor, the
//! degenerate-range fallback and its warning.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use fourd_core::arena::Arena;
use fourd_core::config::Config;
use fourd_core::exec::Sequential;
use fourd_core::fixedpoint::{Activation, QuantParams};
use fourd_core::graph::backend::{
    F32Backend, I8Backend, LinearIn, NoObserver, Numerics, Observer, OutParams, RowsIn, TensorView,
};
use fourd_core::graph::load::Load;
use fourd_core::model::{DType, Model, Precision, TensorProblem};
use fourd_quant::{
    quantise_per_tensor, record_wants, seeded_float_model, seeded_tensor, Error, MinMax,
    RangeWarning, SplitMix64, TensorBuf, TensorMap, DEFAULT_QPARAMS, ZERO_ROW_WEIGHT_SCALE,
};
use fourd_testkit::rng::Rng;
use fourd_testkit::sqnr_db;

const ROWS: usize = 16;
const C_IN: usize = 24;
const HIDDEN: usize = 48;
const D: usize = 32;
const SEED: u64 = 0x4D_F0_12;
const ARENA_BYTES: usize = 1 << 16;

fn config() -> Config {
    Config::tiny()
}

/// The learned tensor of a backend (f32 values or int8 values).
trait Learned: Load {
    fn learned<'m>(
        m: &Model<'m>,
        name: &str,
        shape: &[usize],
    ) -> fourd_core::Result<&'m [Self::Elem]>;
}

impl Learned for F32Backend {
    fn learned<'m>(m: &Model<'m>, name: &str, shape: &[usize]) -> fourd_core::Result<&'m [f32]> {
        m.f32(name, shape)
    }
}

impl Learned for I8Backend {
    fn learned<'m>(m: &Model<'m>, name: &str, shape: &[usize]) -> fourd_core::Result<&'m [i8]> {
        m.i8(name, shape)
    }
}

struct Mini<'m, B: Numerics> {
    input: B::Params,
    queries: &'m [B::Elem],
    fc1: B::Linear<'m>,
    fc2: B::Linear<'m>,
    norm: B::LayerNorm<'m>,
}

fn load_mini<'m, B: Learned>(
    m: &Model<'m>,
    arena: &mut Arena<'m>,
) -> fourd_core::Result<Mini<'m, B>> {
    let input = B::tensor_params(m, "input.x")?;
    let queries = B::learned(m, "net.queries", &[ROWS, D])?;
    let qp = B::tensor_params(m, "net.queries")?;
    let fc1 = <B as Load>::linear(
        m,
        arena,
        "net.fc1",
        (C_IN, HIDDEN),
        true,
        input,
        None,
        Activation::Relu,
    )?;
    let fc2 = <B as Load>::linear(
        m,
        arena,
        "net.fc2",
        (HIDDEN, D),
        true,
        fc1.out_params(),
        Some(qp),
        Activation::Identity,
    )?;
    let norm = <B as Load>::layer_norm(m, arena, "net.norm", D, fc2.out_params())?;
    Ok(Mini {
        input,
        queries,
        fc1,
        fc2,
        norm,
    })
}

/// The loader closure the pipeline records (its own arena, dropped after).
fn loader<B: Learned>(m: &Model<'_>) -> fourd_core::Result<()> {
    let mut buf = vec![0u8; ARENA_BYTES];
    let mut arena = Arena::new(&mut buf);
    load_mini::<B>(m, &mut arena).map(|_| ())
}

fn forward<B: Numerics>(
    exec: &Sequential,
    net: &Mini<'_, B>,
    x: &[B::Elem],
    obs: &mut impl Observer,
) -> Vec<B::Elem> {
    let mut h = vec![B::Elem::default(); ROWS * HIDDEN];
    let fc1_in = LinearIn {
        rows: ROWS,
        x,
        residual: None,
    };
    B::linear(exec, &net.fc1, fc1_in, &mut h).unwrap();
    obs.observe(
        "net.fc1",
        B::view(net.fc1.out_params(), &h, &[ROWS, HIDDEN]),
    );
    let mut y = vec![B::Elem::default(); ROWS * D];
    let fc2_in = LinearIn {
        rows: ROWS,
        x: &h,
        residual: Some(net.queries),
    };
    B::linear(exec, &net.fc2, fc2_in, &mut y).unwrap();
    obs.observe("net.fc2", B::view(net.fc2.out_params(), &y, &[ROWS, D]));
    let mut z = vec![B::Elem::default(); ROWS * D];
    B::layer_norm(exec, &net.norm, RowsIn { rows: ROWS, x: &y }, &mut z).unwrap();
    obs.observe("net.norm", B::view(net.norm.out_params(), &z, &[ROWS, D]));
    z
}

fn input(seed: u64) -> Vec<f32> {
    Rng::new(seed).vec_f32(ROWS * C_IN, -1.0, 1.0)
}

const CALIB_RUNS: u64 = 16;
const HELD_OUT: u64 = 1000;

fn float_map() -> TensorMap {
    seeded_float_model(config(), SEED, loader::<F32Backend>).unwrap()
}

/// The f32 model run over the calibration set with `MinMax`.
fn calibrate(float: &TensorMap) -> MinMax {
    let model = Model::new(config(), Precision::F32, float).unwrap();
    let mut buf = vec![0u8; ARENA_BYTES];
    let mut arena = Arena::new(&mut buf);
    let net = load_mini::<F32Backend>(&model, &mut arena).unwrap();
    let mut ranges = MinMax::new();
    for s in 0..CALIB_RUNS {
        let x = input(s);
        ranges.add("input.x", &x);
        forward(&Sequential(1), &net, &x, &mut ranges);
    }
    ranges
}

fn names(map: &TensorMap) -> Vec<String> {
    map.names().map(str::to_string).collect()
}

fn sorted(mut v: Vec<String>) -> Vec<String> {
    v.sort();
    v
}

#[test]
fn recorded_wants_round_trip_into_the_seeded_and_quantised_maps() {
    let wants = record_wants(config(), Precision::F32, None, loader::<F32Backend>).unwrap();
    let order: Vec<&str> = wants.iter().map(|w| w.name.as_str()).collect();
    assert_eq!(
        order,
        [
            "net.queries",
            "net.fc1.weight",
            "net.fc1.bias",
            "net.fc2.weight",
            "net.fc2.bias",
            "net.norm.weight",
            "net.norm.bias"
        ]
    );
    assert!(wants.iter().all(|w| w.dtype == DType::F32));
    assert_eq!(wants[1].shape, [HIDDEN, C_IN]);
    let float = float_map();
    let want_names: Vec<String> = wants.iter().map(|w| w.name.clone()).collect();
    assert_eq!(names(&float), sorted(want_names));
    for w in &wants {
        assert_eq!(
            float.get(&w.name).unwrap().shape(),
            &w.shape[..],
            "{}",
            w.name
        );
    }
    // 48*24 + 48 + 32*48 + 32 + 16*32 + 32 + 32 floats.
    assert_eq!(
        float.total_bytes(),
        4 * (HIDDEN * C_IN + HIDDEN + D * HIDDEN + D + ROWS * D + 2 * D)
    );

    let ranges = calibrate(&float);
    let q = quantise_per_tensor(config(), &float, &ranges, loader::<I8Backend>).unwrap();
    let wants8 = record_wants(
        config(),
        Precision::Int8,
        Some(&ranges),
        loader::<I8Backend>,
    )
    .unwrap();
    let order8: Vec<&str> = wants8.iter().map(|w| w.name.as_str()).collect();
    assert_eq!(
        order8,
        [
            "input.x.qparams",
            "net.queries",
            "net.queries.qparams",
            "net.fc1.weight",
            "net.fc1.weight_scale",
            "net.fc1.bias",
            "net.fc1.qparams",
            "net.fc2.weight",
            "net.fc2.weight_scale",
            "net.fc2.bias",
            "net.fc2.qparams",
            "net.norm.weight",
            "net.norm.bias",
            "net.norm.qparams"
        ]
    );
    let want8_names: Vec<String> = wants8.iter().map(|w| w.name.clone()).collect();
    assert_eq!(names(&q), sorted(want8_names));
    for w in &wants8 {
        // The map serves every recorded want as asked.
        assert!(fourd_core::model::TensorSource::tensor(&q, &w.as_want()).is_some());
        let t = q.get(&w.name).unwrap();
        assert_eq!(t.shape(), &w.shape[..], "{}", w.name);
        assert_eq!(t.dtype(), w.dtype, "{}", w.name);
    }
    // LayerNorm parameters are copied unchanged.
    assert_eq!(
        q.get("net.norm.weight").unwrap(),
        float.get("net.norm.weight").unwrap()
    );
}

#[test]
fn recorder_dedups_grows_and_reports_conflicts() {
    // The same tensor twice is recorded once; buffers grow and earlier
    // slices stay valid; unknown qparams answer [1, 0].
    let wants = record_wants(config(), Precision::F32, None, |m: &Model<'_>| {
        let a = m.f32("t.small", &[10])?;
        let b = m.f32("t.big", &[300, 1000])?;
        let c = m.f32("t.small", &[10])?;
        let z = m.i8("t.z", &[5000])?;
        let bias = m.bias_i32("t.bias", 7, 0.25)?;
        let p = m.qparams("t")?;
        assert!(a.iter().chain(b).chain(c).all(|&v| v == 1.0));
        assert_eq!((a.len(), b.len()), (10, 300_000));
        assert!(z.iter().all(|&v| v == 0) && bias == [0; 7]);
        assert_eq!(p, QuantParams::new(DEFAULT_QPARAMS[0], 0).unwrap());
        Ok(())
    })
    .unwrap();
    let order: Vec<&str> = wants.iter().map(|w| w.name.as_str()).collect();
    assert_eq!(order, ["t.small", "t.big", "t.z", "t.bias", "t.qparams"]);
    assert_eq!(wants[3].input_scale, Some(0.25));
    assert_eq!(wants[3].dtype, DType::I32);

    let err = record_wants(config(), Precision::F32, None, |m: &Model<'_>| {
        m.f32("t.w", &[4, 4])?;
        m.f32("t.w", &[16])?; // same length, other shape
        Ok(())
    })
    .unwrap_err();
    assert_eq!(err, Error::ConflictingWant { name: "t.w".into() });

    // The loader's own error comes back as a core error.
    let err = record_wants(config(), Precision::F32, None, |_m: &Model<'_>| {
        Err(fourd_core::Error::Singular { what: "test" })
    })
    .unwrap_err();
    assert_eq!(
        err,
        Error::Core(fourd_core::Error::Singular { what: "test" })
    );
}

#[test]
fn seeded_model_is_deterministic_and_follows_the_rules() {
    let a = float_map();
    let b = float_map();
    let bits = |m: &TensorMap| -> Vec<(String, Vec<u32>)> {
        m.iter()
            .map(|(k, t)| {
                (
                    k.to_string(),
                    t.as_f32().unwrap().iter().map(|x| x.to_bits()).collect(),
                )
            })
            .collect()
    };
    assert_eq!(bits(&a), bits(&b));
    let c = seeded_float_model(config(), SEED + 1, loader::<F32Backend>).unwrap();
    for (name, t) in a.iter() {
        assert_ne!(
            t.as_f32().unwrap(),
            c.get(name).unwrap().as_f32().unwrap(),
            "{name}: seed must matter"
        );
    }
    // Platform-independent values: a fixed stream and a fixed tensor.
    let mut r = SplitMix64::new(0);
    assert_eq!(r.next_u64(), 0xE220_A839_7B1D_CDAF);
    let v = seeded_tensor(1, "x.bias", &[3]);
    assert!(v.iter().all(|x| x.abs() <= 0.1));
    assert_eq!(v, seeded_tensor(1, "x.bias", &[3]));
    assert_ne!(v, seeded_tensor(1, "y.bias", &[3]));

    let f = |n: &str| a.get(n).unwrap().as_f32().unwrap().to_vec();
    let bound = |fan_in: usize| (3.0f64 / fan_in as f64).sqrt() as f32;
    for (n, fan_in) in [("net.fc1.weight", C_IN), ("net.fc2.weight", HIDDEN)] {
        let w = f(n);
        assert!(w.iter().all(|x| x.abs() <= bound(fan_in)), "{n}");
        // Variance of U(+-b) is b^2/3 = 1/fan_in; 1152 / 1536 samples:
        // relative standard error of the variance estimate ~ sqrt(0.8/n) < 3%,
        // so +-15% cannot fail by chance.
        let var = w.iter().map(|&x| (x as f64).powi(2)).sum::<f64>() / w.len() as f64;
        assert!((var * fan_in as f64 - 1.0).abs() < 0.15, "{n}: var {var}");
    }
    assert!(f("net.norm.weight").iter().all(|x| (x - 1.0).abs() <= 0.1));
    for n in ["net.fc1.bias", "net.fc2.bias", "net.norm.bias"] {
        assert!(f(n).iter().all(|x| x.abs() <= 0.1), "{n}");
    }
    let q = f("net.queries");
    assert!(q.iter().all(|x| x.abs() <= 3.0f32.sqrt()));
    assert!(q.iter().any(|x| x.abs() > 1.0), "unit variance, not U(+-1)");

    // alpha: 1.0 exactly (a masked attention's only tensor).
    let att = seeded_float_model(config(), SEED, |m: &Model<'_>| {
        <F32Backend as Load>::attention(m, "net.attn", (D, 4), (), (), (), Some(())).map(|_| ())
    })
    .unwrap();
    assert_eq!(
        att.get("net.attn.alpha").unwrap().data(),
        &TensorBuf::F32(vec![1.0])
    );
}

#[test]
fn int8_path_tracks_f32_and_is_deterministic() {
    let float = float_map();
    let ranges = calibrate(&float);
    assert!(ranges.warnings().is_empty(), "{:?}", ranges.warnings());
    let q = quantise_per_tensor(config(), &float, &ranges, loader::<I8Backend>).unwrap();
    let q2 = quantise_per_tensor(config(), &float, &ranges, loader::<I8Backend>).unwrap();
    assert_eq!(q, q2, "quantisation is deterministic");

    let fm = Model::new(config(), Precision::F32, &float).unwrap();
    let qm = Model::new(config(), Precision::Int8, &q).unwrap();
    let (mut fb, mut qb) = (vec![0u8; ARENA_BYTES], vec![0u8; ARENA_BYTES]);
    let (mut fa, mut qa) = (Arena::new(&mut fb), Arena::new(&mut qb));
    let fnet = load_mini::<F32Backend>(&fm, &mut fa).unwrap();
    let qnet = load_mini::<I8Backend>(&qm, &mut qa).unwrap();

    let x = input(HELD_OUT);
    let reference = forward(&Sequential(1), &fnet, &x, &mut NoObserver);
    let xq: Vec<i8> = x.iter().map(|&v| qnet.input.quantize(v)).collect();
    let out = forward(&Sequential(1), &qnet, &xq, &mut NoObserver);
    let out3 = forward(&Sequential(3), &qnet, &xq, &mut NoObserver);
    assert_eq!(out, out3, "1 vs 3 executor parts");
    let p = qnet.norm.out_params();
    let r: Vec<f64> = reference.iter().map(|&v| v as f64).collect();
    let t: Vec<f64> = out.iter().map(|&v| p.dequantize(v) as f64).collect();
    let sqnr = sqnr_db(&r, &t);
    // Bound: a uniformly quantised signal of peak/rms ratio k has SQNR
    // 10 log10(12 * 127.5^2 / k^2) = 53.1 dB - 20 log10(k); with k <= 3.5
    // (LayerNorm output and pre-activations of a ~uniform input) every
    // activation quantisation (input, fc1, fc2, norm, queries) is >= 42 dB,
    // and the per-channel weights (uniform, k = sqrt 3) 48 dB. The
    // LayerNorm renormalises, so relative noise passes through unchanged:
    // 7 independent sources >= 42 dB give >= 42 - 10 log10(7) = 33.5 dB;
    // assert 30 dB (held-out input, the residual and ReLU correlate noise).
    assert!(sqnr > 30.0, "int8 vs f32 SQNR {sqnr:.1} dB");
    eprintln!("int8 vs f32 SQNR (net.norm, held out): {sqnr:.1} dB");
}

#[test]
fn biases_use_the_real_input_scale_hint() {
    let float = float_map();
    let ranges = calibrate(&float);
    let q = quantise_per_tensor(config(), &float, &ranges, loader::<I8Backend>).unwrap();
    let wants = record_wants(
        config(),
        Precision::Int8,
        Some(&ranges),
        loader::<I8Backend>,
    )
    .unwrap();
    for (layer, input) in [("net.fc1", "input.x"), ("net.fc2", "net.fc1")] {
        let s_in = ranges.params(input).scale;
        let bias_name = format!("{layer}.bias");
        let want = wants.iter().find(|w| w.name == bias_name).unwrap();
        assert_eq!(want.input_scale, Some(s_in), "{layer}: hint");
        assert_ne!(s_in, DEFAULT_QPARAMS[0]);
        let b = float.get(&bias_name).unwrap().as_f32().unwrap();
        let s_w = q
            .get(&format!("{layer}.weight_scale"))
            .unwrap()
            .as_f32()
            .unwrap();
        let w = float
            .get(&format!("{layer}.weight"))
            .unwrap()
            .as_f32()
            .unwrap();
        let per = w.len() / s_w.len();
        for (c, s) in s_w.iter().enumerate() {
            let amax = w[c * per..(c + 1) * per]
                .iter()
                .fold(0.0f32, |m, x| m.max(x.abs()));
            assert_eq!(*s, amax / 127.0, "{layer}: s_w[{c}]");
        }
        let expect: Vec<i32> = b
            .iter()
            .zip(s_w)
            .map(|(&b, &s)| (b as f64 / (s_in as f64 * s as f64)).round() as i32)
            .collect();
        assert_eq!(q.get(&bias_name).unwrap().as_i32().unwrap(), &expect[..]);
        // Stored output parameters are the ranges'.
        let p = ranges.params(layer);
        assert_eq!(
            q.get(&format!("{layer}.qparams"))
                .unwrap()
                .as_f32()
                .unwrap(),
            [p.scale, p.zero_point as f32]
        );
    }
    // The learned tensor: per tensor from its own min/max.
    let fq = float.get("net.queries").unwrap().as_f32().unwrap();
    let lo = fq.iter().copied().fold(f32::INFINITY, f32::min);
    let hi = fq.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let p = QuantParams::from_range(lo, hi);
    let qq = q.get("net.queries").unwrap().as_i8().unwrap();
    assert!(fq.iter().zip(qq).all(|(&x, &v)| v == p.quantize(x)));
    let qp = q.get("net.queries.qparams").unwrap().as_f32().unwrap();
    assert_eq!(qp, [p.scale, p.zero_point as f32]);
}

#[test]
fn missing_float_tensor_or_range_is_named() {
    let float = float_map();
    let ranges = calibrate(&float);
    for missing in [
        "net.fc2.bias",
        "net.fc1.weight",
        "net.norm.weight",
        "net.queries",
    ] {
        let mut f = float.clone();
        f.remove(missing);
        let err = quantise_per_tensor(config(), &f, &ranges, loader::<I8Backend>).unwrap_err();
        assert!(
            matches!(&err, Error::MissingFloat { float, .. } if float == missing),
            "{missing}: {err}"
        );
        assert_eq!(err.tensor_name(), Some(missing));
    }
    // A float tensor of the wrong shape.
    let mut f = float.clone();
    f.insert_f32("net.fc2.bias", &[D + 1], vec![0.0; D + 1])
        .unwrap();
    let err = quantise_per_tensor(config(), &f, &ranges, loader::<I8Backend>).unwrap_err();
    assert!(matches!(err, Error::FloatMismatch { ref name, .. } if name == "net.fc2.bias"));

    for missing in ["net.fc1", "input.x", "net.norm"] {
        let mut r = ranges.clone();
        r.remove(missing);
        let err = quantise_per_tensor(config(), &float, &r, loader::<I8Backend>).unwrap_err();
        assert_eq!(
            err,
            Error::MissingRange {
                name: missing.into()
            }
        );
        assert!(err.to_string().contains(missing));
    }
}

#[test]
fn degenerate_ranges_fall_back_and_warn() {
    let float = float_map();
    let mut ranges = calibrate(&float);
    let fallback = QuantParams::from_range(0.0, 0.0);
    assert_eq!(fallback, QuantParams::new(1.0 / 128.0, 0).unwrap());

    // fc1 output all zero (a dead ReLU layer): the fallback, and a warning.
    ranges.remove("net.fc1");
    ranges.add("net.fc1", &[0.0; 8]);
    let q = quantise_per_tensor(config(), &float, &ranges, loader::<I8Backend>).unwrap();
    assert_eq!(
        q.get("net.fc1.qparams").unwrap().as_f32().unwrap(),
        [fallback.scale, 0.0]
    );
    // ... and fc2's bias is quantised against that fallback scale.
    let w = record_wants(
        config(),
        Precision::Int8,
        Some(&ranges),
        loader::<I8Backend>,
    )
    .unwrap();
    let bias = w.iter().find(|w| w.name == "net.fc2.bias").unwrap();
    assert_eq!(bias.input_scale, Some(fallback.scale));
    let warnings = ranges.warnings();
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert!(matches!(&warnings[0], RangeWarning::Degenerate { name, .. } if name == "net.fc1"));

    // Never seen, empty, non-finite.
    assert_eq!(ranges.params("net.never"), fallback);
    ranges.add("net.empty", &[]);
    ranges.add("net.nan", &[f32::NAN, 2.0, f32::INFINITY, -1.0]);
    assert_eq!(ranges.params("net.nan"), QuantParams::from_range(-1.0, 2.0));
    let w = ranges.warnings();
    let has = |pred: &dyn Fn(&RangeWarning) -> bool| w.iter().any(pred);
    assert!(has(
        &|x| matches!(x, RangeWarning::NeverSeen { name } if name == "net.never")
    ));
    assert!(has(
        &|x| matches!(x, RangeWarning::Degenerate { name, .. } if name == "net.empty")
    ));
    assert!(has(
        &|x| matches!(x, RangeWarning::NonFinite { name, count: 2 } if name == "net.nan")
    ));
    assert_eq!(w.len(), 4, "{w:?}");

    // int8 views are observed dequantised.
    let p = QuantParams::new(0.5, 10).unwrap();
    let mut mm = MinMax::new();
    mm.observe(
        "t",
        TensorView::I8 {
            data: &[-128, 10, 127],
            params: p,
            shape: &[3],
        },
    );
    let r = mm.range("t").unwrap();
    assert_eq!((r.min, r.max, r.count), (-69.0, 58.5, 3));
    assert_eq!(mm.params("t"), QuantParams::from_range(-69.0, 58.5));
}

#[test]
fn weight_edge_cases_and_tensor_map_contract() {
    // An all-zero weight row gets ZERO_ROW_WEIGHT_SCALE, its int8 row is 0.
    let cw = fourd_quant::quantise_weights_per_channel("w", &[0.0, 0.0, 0.5, -1.0], 2).unwrap();
    assert_eq!(cw.scales, [ZERO_ROW_WEIGHT_SCALE, 1.0 / 127.0]);
    assert_eq!(cw.q, [0, 0, 64, -127]);
    let err = fourd_quant::quantise_weights_per_channel("w", &[0.0, f32::NAN], 1).unwrap_err();
    assert_eq!(
        err,
        Error::NonFinite {
            name: "w".into(),
            index: 1
        }
    );
    // Bias saturates to i32.
    let b = fourd_quant::quantise_bias("b", &[1e30, -1e30, 0.5], 1e-3, &[1e-3; 3]).unwrap();
    assert_eq!(b, [i32::MAX, i32::MIN, 500_000]);

    // TensorMap: checked inserts, sorted iteration, bytes, Model checks.
    let mut m = TensorMap::new();
    assert!(matches!(
        m.insert_f32("a", &[2, 3], vec![0.0; 5]),
        Err(Error::ShapeData {
            shape_len: 6,
            data_len: 5,
            ..
        })
    ));
    m.insert_i8("z.w", &[4], vec![1; 4]).unwrap();
    m.insert_i32("b.b", &[2], vec![3; 2]).unwrap();
    m.insert_f32("a.x", &[3], vec![1.0; 3]).unwrap();
    assert_eq!(names(&m), ["a.x", "b.b", "z.w"]);
    assert_eq!(m.total_bytes(), 12 + 8 + 4);
    let model = Model::new(config(), Precision::Int8, &m).unwrap();
    assert_eq!(model.i8("z.w", &[4]).unwrap(), [1; 4]);
    let tp = |r: fourd_core::Result<&[f32]>| match r {
        Err(fourd_core::Error::Tensor { name, problem }) => (name.as_str().to_string(), problem),
        other => panic!("{other:?}"),
    };
    assert_eq!(
        tp(model.f32("nope", &[1])),
        ("nope".into(), TensorProblem::Missing)
    );
    assert_eq!(
        tp(model.f32("z.w", &[4])),
        (
            "z.w".into(),
            TensorProblem::WrongDType {
                expected: DType::F32,
                got: DType::I8
            }
        )
    );
    assert_eq!(
        tp(model.f32("a.x", &[4])),
        (
            "a.x".into(),
            TensorProblem::WrongLen {
                expected: 4,
                got: 3
            }
        )
    );
}
