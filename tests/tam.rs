//! The TAM scoring MLP (`graph::tam`) loaded through `load_tam` from the
//! fourd-quant pipeline: a seeded float model, `MinMax` ranges from
//! `tam_score_observed` over realistic pair rows, per-tensor int8.
//!
//! Pair rows are built with `track::pair_features`: centroids within 50 m
//! (z within 2 m), queries with unit-variance elements (the decoder's
//! queries leave a LayerNorm), gaps 1..=4, IoU in [0, 1]; half the rows
//! are "same object" pairs (centroid moved by < 1.5 m, query plus noise,
//! high IoU), half unrelated (mostly zero IoU).
//!
//! Checked for the tiny, embedded and paper widths (D = 16, 64, 128):
//! - every int8 layer output, given the int8 path's own input, is the f64
//!   evaluation of its dequantised math to within the one requantisation
//!   rounding (see [`check_row_layers`]), so the loader wires the right
//!   weights, biases and scales; and the int8 weights and biases are the
//!   float ones to half a step (each bias at the scale of its real input);
//! - int8 vs f32 scores agree within a stated bound (and the decisions at
//!   the bank's threshold agree outside it);
//! - per-layer SQNR over the held-out rows;
//! - `tam_load_plan` is exact (int8: exactly its bytes, one byte short is
//!   `ArenaTooSmall`; f32: nothing);
//! - load and row errors name what is wrong; NaN rows;
//! - the int8 MLP as the memory bank's scorer (`score_pairs`) gives exactly
//!   its own scores of the bank's pair rows.
//!
//! The bank's association logic itself (association, new ids, expiry,
//! capacity, a hand-built sequence keeping ids through occlusion) is tested
//! with given score matrices in tests/track.rs.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use fourd_core::arena::{Arena, ArenaPlan, ARENA_ALIGN};
use fourd_core::config::Config;
use fourd_core::fixedpoint::{QuantParams, Requant};
use fourd_core::graph::backend::{F32Backend, I8Backend};
use fourd_core::graph::load::Load;
use fourd_core::graph::tam::{
    load_tam, tam_load_plan, tam_score, tam_score_observed, tam_widths, TamWeights, TAM_INPUT,
    TAM_LAYERS,
};
use fourd_core::model::{Model, Precision, TensorName, TensorProblem};
use fourd_core::track::{
    pair_feature_len, pair_features, PairSide, TrackBank, TrackBankConfig, Tracklets,
};
use fourd_core::Error;
use fourd_quant::{quantise_per_tensor, seeded_float_model, MinMax, TensorMap};
use fourd_testkit::calib::Record;
use fourd_testkit::rng::Rng;
use fourd_testkit::sqnr_db;

const SEED: u64 = 0x7A3;
const CALIB_ROWS: usize = 400;
const TEST_ROWS: usize = 300;

fn configs() -> [Config; 3] {
    [Config::tiny(), Config::embedded(), Config::paper()]
}

/// The loader the pipeline records (its own arena, dropped after).
fn loader<B: Load>(m: &Model<'_>) -> fourd_core::Result<()> {
    let plan = tam_load_plan(ArenaPlan::new(), m.config().d_model, true);
    let mut buf = vec![0u8; plan.bytes_unaligned()];
    let mut arena = Arena::new(&mut buf);
    load_tam::<B>(m, &mut arena).map(|_| ())
}

fn normal_vec(rng: &mut Rng, n: usize, std: f64) -> Vec<f32> {
    (0..n).map(|_| (rng.normal() * std) as f32).collect()
}

/// `n` pair rows of width `pair_feature_len(d)` (see the module docs).
fn rows(d: usize, n: usize, seed: u64) -> Vec<Vec<f32>> {
    let mut rng = Rng::new(seed);
    (0..n)
        .map(|k| {
            let ca = [
                rng.uniform(-50.0, 50.0),
                rng.uniform(-50.0, 50.0),
                rng.uniform(-2.0, 2.0),
            ];
            let qa = normal_vec(&mut rng, d, 1.0);
            let (cb, qb, iou) = if k % 2 == 0 {
                let cb = [
                    ca[0] + rng.uniform(-1.5, 1.5),
                    ca[1] + rng.uniform(-1.5, 1.5),
                    ca[2] + rng.uniform(-0.2, 0.2),
                ];
                let qb: Vec<f32> = qa
                    .iter()
                    .map(|&x| x + (rng.normal() * 0.3) as f32)
                    .collect();
                (cb, qb, rng.uniform(0.2, 1.0))
            } else {
                let cb = [
                    rng.uniform(-50.0, 50.0),
                    rng.uniform(-50.0, 50.0),
                    rng.uniform(-2.0, 2.0),
                ];
                let iou = if rng.unit() < 0.7 {
                    0.0
                } else {
                    rng.uniform(0.0, 1.0)
                };
                (cb, normal_vec(&mut rng, d, 1.0), iou)
            };
            let gap = rng.range_i64(1, 4) as f32;
            let mut row = vec![0.0; pair_feature_len(d)];
            let sides = [
                PairSide {
                    centroid: ca,
                    query: &qa,
                },
                PairSide {
                    centroid: cb,
                    query: &qb,
                },
            ];
            pair_features(sides, gap, iou, &mut row).unwrap();
            row
        })
        .collect()
}

struct Pipeline {
    cfg: Config,
    float: TensorMap,
    quant: TensorMap,
}

fn pipeline(cfg: Config) -> Pipeline {
    let float = seeded_float_model(cfg, SEED, loader::<F32Backend>).unwrap();
    let mut ranges = MinMax::new();
    {
        let m = Model::new(cfg, Precision::F32, &float).unwrap();
        let w = load_tam::<F32Backend>(&m, &mut Arena::new(&mut [])).unwrap();
        for row in rows(cfg.d_model, CALIB_ROWS, 1) {
            tam_score_observed(&w, &row, &mut ranges).unwrap();
        }
    }
    assert!(ranges.contains(TAM_INPUT));
    assert!(ranges.warnings().is_empty(), "{:?}", ranges.warnings());
    let quant = quantise_per_tensor(cfg, &float, &ranges, loader::<I8Backend>).unwrap();
    Pipeline { cfg, float, quant }
}

fn load_i8<'m>(m: &Model<'m>, buf: &'m mut Vec<u8>) -> TamWeights<'m, I8Backend> {
    let plan = tam_load_plan(ArenaPlan::new(), m.config().d_model, true);
    buf.resize(plan.bytes_unaligned(), 0);
    load_tam::<I8Backend>(m, &mut Arena::new(buf)).unwrap()
}

fn f32_of<'a>(map: &'a TensorMap, name: &str) -> &'a [f32] {
    map.get(name)
        .unwrap_or_else(|| panic!("{name}"))
        .as_f32()
        .unwrap()
}

fn qp(map: &TensorMap, tensor: &str) -> QuantParams {
    let v = f32_of(map, &format!("{tensor}.qparams"));
    QuantParams::new(v[0], v[1] as i32).unwrap()
}

// ---------------------------------------------------------------------------
// The int8 layers against their own dequantised math
// ---------------------------------------------------------------------------

/// One int8 layer in real units: dequantised weights `wq = s_w[c] q` and
/// bias `bq = s_in s_w[c] b_q`, output parameters, whether ReLU follows.
struct BoundLayer {
    c_in: usize,
    wq: Vec<f64>,
    bq: Vec<f64>,
    out: QuantParams,
    relu: bool,
}

fn bound_layers(p: &Pipeline) -> (QuantParams, Vec<BoundLayer>) {
    let widths = tam_widths(p.cfg.d_model);
    let input = qp(&p.quant, TAM_INPUT);
    let mut s_in = input.scale as f64;
    let mut layers = Vec::new();
    for (i, name) in TAM_LAYERS.iter().enumerate() {
        let (c_in, c_out) = (widths[i], widths[i + 1]);
        let q = p
            .quant
            .get(&format!("{name}.weight"))
            .unwrap()
            .as_i8()
            .unwrap();
        let s = f32_of(&p.quant, &format!("{name}.weight_scale"));
        let bi = p
            .quant
            .get(&format!("{name}.bias"))
            .unwrap()
            .as_i32()
            .unwrap();
        assert_eq!((q.len(), s.len(), bi.len()), (c_in * c_out, c_out, c_out));
        // The int8 tensors represent the float ones: weights within half a
        // step of their channel scale, biases within half a step of
        // `s_in s_w[c]` with `s_in` the scale of this layer's real input
        // (so the loader asked for the bias with the right input scale).
        let w = f32_of(&p.float, &format!("{name}.weight"));
        let b = f32_of(&p.float, &format!("{name}.bias"));
        for (k, (&wf, &wi)) in w.iter().zip(q).enumerate() {
            let sw = s[k / c_in] as f64;
            assert!(
                (wi as f64 * sw - wf as f64).abs() <= sw * (0.5 + 1e-6),
                "{name}.weight[{k}]"
            );
        }
        for (c, (&bf, &b32)) in b.iter().zip(bi).enumerate() {
            let step = s_in * s[c] as f64;
            assert!(
                (b32 as f64 * step - bf as f64).abs() <= step * (0.5 + 1e-6),
                "{name}.bias[{c}]"
            );
        }
        let out = qp(&p.quant, name);
        layers.push(BoundLayer {
            c_in,
            wq: q
                .iter()
                .enumerate()
                .map(|(k, &x)| x as f64 * s[k / c_in] as f64)
                .collect(),
            bq: bi
                .iter()
                .zip(s)
                .map(|(&x, &sw)| x as f64 * s_in * sw as f64)
                .collect(),
            out,
            relu: i + 1 < TAM_LAYERS.len(),
        });
        s_in = out.scale as f64;
    }
    (input, layers)
}

/// Checks every int8 layer of one row against the f64 evaluation of its
/// own dequantised math and returns whether any layer saturated.
///
/// Layer input `xq` (the int8 path's dequantised input: `deq(q(row))` for
/// fc1, the previous int8 output after), pre-activation `y = wq.xq + bq` in
/// f64 (the integer accumulator is exact, so this is its real value). The
/// int8 output must be `clamp(act(y))` to the output grid within
///   `s_out / 2` (the single half-up rounding of `quant/requant.rs`)
///   `+ 2^-20 |y|` (the Q0.31 multiplier's `2^-31` relative error and the
///   f32 scales' rounding in forming `s_in s_w / s_out`, generously);
/// ReLU and the clamp are applied to exact values, so they add nothing.
fn check_row_layers(
    label: &str,
    input: QuantParams,
    layers: &[BoundLayer],
    row: &[f32],
    int8: &Record,
) -> bool {
    let mut xq: Vec<f64> = row
        .iter()
        .map(|&x| input.dequantize(input.quantize(x)) as f64)
        .collect();
    let mut saturated = false;
    for (layer, name) in layers.iter().zip(TAM_LAYERS) {
        assert_eq!(xq.len(), layer.c_in);
        let out = &int8.real[name];
        let s = layer.out.scale as f64;
        let (lo, hi) = (
            layer.out.dequantize(-128) as f64,
            layer.out.dequantize(127) as f64,
        );
        for (c, &got) in out.iter().enumerate() {
            let wq = &layer.wq[c * layer.c_in..(c + 1) * layer.c_in];
            let y: f64 = layer.bq[c] + wq.iter().zip(&xq).map(|(w, x)| w * x).sum::<f64>();
            let a = if layer.relu { y.max(0.0) } else { y };
            saturated |= a < lo - s / 2.0 || a > hi + s / 2.0;
            let want = a.clamp(lo, hi);
            let tol = s / 2.0 + 2f64.powi(-20) * y.abs();
            assert!(
                (got - want).abs() <= tol,
                "{label} {name}[{c}]: {got} vs {want} (tol {tol})"
            );
        }
        xq = out.clone();
    }
    saturated
}

/// Per-layer SQNR floors (dB) over the held-out rows, `(config, fc1..fc4)`:
/// the measured values (printed) minus ~4 dB. One int8 rounding of a
/// tensor of range `R` and RMS `sigma` alone gives `10 log10(12 sigma^2 /
/// (R / 255)^2)`. The pair row is quantised per tensor: its range is set by
/// the query tails (|x| up to ~4) while the encodings and the IoU live in
/// [-1, 1], so the input step is ~0.03 and fc1 starts near 37 dB; the
/// noise then propagates and each further rounding adds its own, ~31 dB at
/// the logit.
const SQNR_FLOORS_DB: [(&str, [f64; 4]); 3] = [
    ("tiny", [33.0, 32.0, 29.0, 27.0]),
    ("embedded", [33.0, 33.0, 29.0, 27.0]),
    ("paper", [33.0, 32.0, 32.0, 27.0]),
];

/// Stated bounds on `|int8 score - f32 score|` over the held-out rows:
/// `(all rows, rows where no layer saturates)`.
///
/// The score is `sigmoid(logit)`, 1/4-Lipschitz: `|d score| <= |d logit| /
/// 4`. Without saturation the logit error is rounding noise: with the logit
/// SQNR floor of 27 dB (asserted below) and logit RMS up to 0.6 (measured
/// 0.22-0.55) its RMS is at most `0.6 x 10^(-27/20) = 0.027`, and 3 of those
/// give `|d score| <= 0.08 / 4 = 0.02` (measured worst 0.0066). A row the
/// calibration did not cover can push a hidden unit past its calibrated
/// range (embedded: 4 of 300 rows; the worst has one fc3 unit at 2.13
/// against a range of 1.71); the clamped excess times the fc4 weight moves
/// the logit by 0.24, the score by 0.041 (sigmoid slope 0.17 there): the
/// bound for all rows, 0.06, covers it.
const SCORE_DIFF_MAX: (f64, f64) = (0.06, 0.02);

#[test]
fn int8_layers_exact_to_rounding_scores_agree_and_per_layer_sqnr() {
    for (cfg, (label, floors)) in configs().into_iter().zip(SQNR_FLOORS_DB) {
        assert_eq!(cfg.name, label);
        let p = pipeline(cfg);
        let fm = Model::new(cfg, Precision::F32, &p.float).unwrap();
        let fw = load_tam::<F32Backend>(&fm, &mut Arena::new(&mut [])).unwrap();
        let qm = Model::new(cfg, Precision::Int8, &p.quant).unwrap();
        let mut buf = Vec::new();
        let iw = load_i8(&qm, &mut buf);
        let (input, layers) = bound_layers(&p);
        assert_eq!(iw.input, input);

        let mut per_layer: Vec<(Vec<f64>, Vec<f64>)> = vec![(vec![], vec![]); 4];
        let (mut worst, mut worst_clean, mut mean) = (0.0f64, 0.0f64, 0.0f64);
        let (mut saturated_rows, mut decided, mut range) = (0, 0, (1.0f32, 0.0f32));
        for row in rows(cfg.d_model, TEST_ROWS, 2) {
            let (mut rf, mut ri) = (Record::default(), Record::default());
            let sf = tam_score_observed(&fw, &row, &mut rf).unwrap();
            let si = tam_score_observed(&iw, &row, &mut ri).unwrap();
            assert_eq!(sf, tam_score(&fw, &row).unwrap());
            assert_eq!(si, tam_score(&iw, &row).unwrap());
            assert_eq!(
                rf.order,
                [TAM_INPUT, "tam.fc1", "tam.fc2", "tam.fc3", "tam.fc4"]
            );
            assert_eq!(rf.order, ri.order);
            let saturated = check_row_layers(label, input, &layers, &row, &ri);
            for (l, name) in TAM_LAYERS.iter().enumerate() {
                per_layer[l].0.extend(&rf.real[*name]);
                per_layer[l].1.extend(&ri.real[*name]);
            }
            assert!(si > 0.0 && si < 1.0 && sf > 0.0 && sf < 1.0);
            let d = (sf as f64 - si as f64).abs();
            assert!(d <= SCORE_DIFF_MAX.0, "{label}: |{si} - {sf}| = {d}");
            if saturated {
                saturated_rows += 1;
            } else {
                assert!(d <= SCORE_DIFF_MAX.1, "{label}: |{si} - {sf}| = {d}");
                worst_clean = worst_clean.max(d);
            }
            worst = worst.max(d);
            mean += d / TEST_ROWS as f64;
            range = (range.0.min(sf), range.1.max(sf));
            // The association decision agrees wherever the f32 score is
            // farther from the threshold than the bound.
            if (sf as f64 - cfg.tam_threshold as f64).abs() > SCORE_DIFF_MAX.0 {
                decided += 1;
                assert_eq!(sf >= cfg.tam_threshold, si >= cfg.tam_threshold);
            }
        }
        println!(
            "{label} (D {}, P {}): |score int8 - f32| max {worst:.4} (rows without \
             saturation {worst_clean:.4}, {saturated_rows} saturated rows), mean {mean:.4}; \
             f32 scores in [{:.3}, {:.3}], {decided} decisions checked",
            cfg.d_model,
            pair_feature_len(cfg.d_model),
            range.0,
            range.1
        );
        let (lf, li) = &per_layer[3];
        let rms = |v: &mut dyn Iterator<Item = f64>| {
            let (s, n) = v.fold((0.0, 0.0), |(s, n), x| (s + x * x, n + 1.0));
            (s / n).sqrt()
        };
        println!(
            "  logit RMS {:.3}, logit error RMS {:.4}",
            rms(&mut lf.iter().copied()),
            rms(&mut lf.iter().zip(li).map(|(a, b)| a - b))
        );
        for (l, name) in TAM_LAYERS.iter().enumerate() {
            let s = sqnr_db(&per_layer[l].0, &per_layer[l].1);
            println!("  {name}  SQNR {s:5.1} dB (floor {})", floors[l]);
            assert!(s >= floors[l], "{label} {name}: {s:.1} dB < {}", floors[l]);
        }
    }
}

// ---------------------------------------------------------------------------
// Arena, errors
// ---------------------------------------------------------------------------

#[test]
fn tam_load_plan_is_exact() {
    for cfg in configs() {
        let p = pipeline(cfg);
        let d = cfg.d_model;
        assert_eq!(tam_load_plan(ArenaPlan::new(), d, false).bytes(), 0);
        let fm = Model::new(cfg, Precision::F32, &p.float).unwrap();
        load_tam::<F32Backend>(&fm, &mut Arena::new(&mut [])).unwrap();

        let qm = Model::new(cfg, Precision::Int8, &p.quant).unwrap();
        let bytes = tam_load_plan(ArenaPlan::new(), d, true).bytes();
        // Per linear: c_out Requant + c_out i32 (both 4-aligned, no padding).
        let w = tam_widths(d);
        assert_eq!(
            bytes,
            (w[1] + w[2] + w[3] + w[4]) * (size_of::<Requant>() + 4),
            "{}",
            cfg.name
        );
        let mut buf = vec![0u8; bytes + ARENA_ALIGN];
        let skip = buf.as_ptr().align_offset(ARENA_ALIGN);
        {
            let mut arena = Arena::new(&mut buf[skip..skip + bytes]);
            load_tam::<I8Backend>(&qm, &mut arena).unwrap();
            assert_eq!(arena.used(), bytes, "{}", cfg.name);
        }
        let mut arena = Arena::new(&mut buf[skip..skip + bytes - 1]);
        assert_eq!(
            load_tam::<I8Backend>(&qm, &mut arena).err(),
            Some(Error::ArenaTooSmall {
                needed: bytes,
                available: bytes - 1
            })
        );
    }
}

fn tensor_err(name: &str, problem: TensorProblem) -> Option<Error> {
    Some(Error::Tensor {
        name: TensorName::new(name),
        problem,
    })
}

fn load_err<B: Load>(cfg: Config, precision: Precision, map: &TensorMap) -> Option<Error> {
    let m = Model::new(cfg, precision, map).unwrap();
    let plan = tam_load_plan(ArenaPlan::new(), cfg.d_model, true);
    let mut buf = vec![0u8; plan.bytes_unaligned()];
    load_tam::<B>(&m, &mut Arena::new(&mut buf)).err()
}

#[test]
fn load_and_row_errors() {
    let cfg = Config::tiny();
    let p = pipeline(cfg);
    let fl = |m: &TensorMap| load_err::<F32Backend>(cfg, Precision::F32, m);
    let il = |m: &TensorMap| load_err::<I8Backend>(cfg, Precision::Int8, m);
    assert_eq!(fl(&p.float), None);
    assert_eq!(il(&p.quant), None);

    let mut m = p.float.clone();
    m.remove("tam.fc3.bias").unwrap();
    assert_eq!(fl(&m), tensor_err("tam.fc3.bias", TensorProblem::Missing));
    let mut m = p.float.clone();
    m.insert_f32("tam.fc1.weight", &[16, 224], vec![0.0; 16 * 224])
        .unwrap();
    assert_eq!(
        fl(&m),
        tensor_err(
            "tam.fc1.weight",
            TensorProblem::WrongLen {
                expected: 16 * 225,
                got: 16 * 224
            }
        )
    );
    for name in [
        "tam.input.qparams",
        "tam.fc4.qparams",
        "tam.fc2.weight_scale",
    ] {
        let mut m = p.quant.clone();
        m.remove(name).unwrap();
        assert_eq!(il(&m), tensor_err(name, TensorProblem::Missing));
    }
    let mut m = p.quant.clone();
    m.insert_i32("tam.fc4.bias", &[2], vec![0; 2]).unwrap();
    assert_eq!(
        il(&m),
        tensor_err(
            "tam.fc4.bias",
            TensorProblem::WrongLen {
                expected: 1,
                got: 2
            }
        )
    );

    // D = 160 gives a 513-wide pair row, beyond the stack buffers.
    let mut wide = Config::paper();
    wide.d_model = 160;
    wide.validate().unwrap();
    let m = TensorMap::new();
    assert!(matches!(
        load_err::<F32Backend>(wide, Precision::F32, &m),
        Some(Error::CapacityExceeded {
            what: "tam.row",
            capacity: 512,
            requested: 513
        })
    ));

    // Rows of the wrong length.
    let fm = Model::new(cfg, Precision::F32, &p.float).unwrap();
    let fw = load_tam::<F32Backend>(&fm, &mut Arena::new(&mut [])).unwrap();
    let qm = Model::new(cfg, Precision::Int8, &p.quant).unwrap();
    let mut buf = Vec::new();
    let iw = load_i8(&qm, &mut buf);
    let row = rows(cfg.d_model, 1, 3).remove(0);
    for r in [&row[1..], &[][..]] {
        let want = Some(Error::ShapeMismatch {
            what: "tam.row",
            expected: 225,
            got: r.len(),
        });
        assert_eq!(tam_score(&fw, r).err(), want);
        assert_eq!(tam_score(&iw, r).err(), want);
    }

    // NaN in a row: f32 propagates it to a NaN score (which the bank never
    // matches); int8 quantises NaN to the zero point (real 0), so its
    // score stays finite.
    let mut nan = row.clone();
    nan[130] = f32::NAN;
    assert!(tam_score(&fw, &nan).unwrap().is_nan());
    let s = tam_score(&iw, &nan).unwrap();
    let mut zero = row.clone();
    zero[130] = 0.0;
    assert_eq!(s, tam_score(&iw, &zero).unwrap());
}

// ---------------------------------------------------------------------------
// The int8 MLP as the bank's scorer
// ---------------------------------------------------------------------------

/// `score_pairs` with the int8 MLP as scorer equals the MLP's score of the
/// bank's own pair rows, cell by cell (bit-exact), and the step consumes
/// those scores: each tracklet gets an existing or a new id, no id twice.
#[test]
fn int8_mlp_scores_the_bank_pairs() {
    let cfg = Config::embedded();
    let d = cfg.d_model;
    let p = pipeline(cfg);
    let qm = Model::new(cfg, Precision::Int8, &p.quant).unwrap();
    let mut wbuf = Vec::new();
    let iw = load_i8(&qm, &mut wbuf);
    let bc = TrackBankConfig {
        capacity: 16,
        max_tracklets: 4,
        d,
        t_hist: cfg.t_hist as u32,
        threshold: cfg.tam_threshold,
    };
    let mut store = vec![0u8; bc.storage_bytes() + ARENA_ALIGN];
    let mut st = Arena::new(&mut store);
    let mut bank = TrackBank::new(&mut st, bc).unwrap();
    let mut scratch = vec![0u8; bc.scratch_bytes() + ARENA_ALIGN];
    let mut sc = Arena::new(&mut scratch);
    let mut rng = Rng::new(9);
    let base: Vec<Vec<f32>> = (0..3).map(|_| normal_vec(&mut rng, d, 1.0)).collect();
    let mut all_ids = std::collections::BTreeSet::new();
    for f in 0..4u64 {
        let q: Vec<f32> = base
            .iter()
            .flat_map(|b| {
                b.iter()
                    .map(|&x| x + (rng.normal() * 0.1) as f32)
                    .collect::<Vec<_>>()
            })
            .collect();
        let ce: Vec<[f32; 3]> = (0..3)
            .map(|o| [10.0 * o as f32 + 0.5 * f as f32, 3.0, 0.0])
            .collect();
        let t = Tracklets {
            queries: &q,
            centroids: &ce,
        };
        let n = t.len();
        let mut scores = vec![0.0; bank.len() * n];
        bank.score_pairs(f, &t, None, |row| tam_score(&iw, row), &mut scores, &mut sc)
            .unwrap();
        let mut row = vec![0.0; pair_feature_len(d)];
        for i in 0..bank.len() {
            for j in 0..n {
                bank.pair_row(f, i, &t, j, 0.0, &mut row).unwrap();
                let s = scores[i * n + j];
                if bank.is_live(i, f) {
                    assert_eq!(s.to_bits(), tam_score(&iw, &row).unwrap().to_bits());
                } else {
                    assert!(s.is_nan());
                }
            }
        }
        let mut ids = vec![0u32; n];
        let before = bank.next_id();
        let sum = bank.step(f, &t, &scores, &mut ids, &mut sc).unwrap();
        assert_eq!(sum.matched + sum.new, n);
        let mut seen = std::collections::BTreeSet::new();
        for &id in &ids {
            assert!(id >= 1 && id < bank.next_id());
            assert!(seen.insert(id), "id {id} twice in frame {f}");
            assert!(id < before || all_ids.insert(id));
        }
        all_ids.extend(ids.iter().copied());
    }
}
