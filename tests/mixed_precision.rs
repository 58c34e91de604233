//! Mixed precision: layers kept in f32 inside the int8 model (markers,
//! loaders, blob), and the one-layer-at-a-time sensitivity sweep, on the
//! seeded tiny network and thinned real KITTI scans.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeSet;

use fourd_core::arena::ARENA_ALIGN;
use fourd_core::config::{ClassSet, Config};
use fourd_core::engine::{Clip, Engine};
use fourd_core::exec::Sequential;
use fourd_core::graph::backend::I8Backend;
use fourd_core::model::{Model, Precision, TensorProblem};
use fourd_core::Error as CoreError;
use fourd_quant::{
    float_candidates, quantise_engine_mixed, read_blob, sensitivity_sweep, write_blob, Error,
    TensorMap,
};
use fourd_testkit::clips::kitti_sequence;
use fourd_testkit::engine::{self as tk, Models};

fn cfg() -> Config {
    Config {
        score_threshold: 0.05,
        ..Config::tiny().with_classes(ClassSet::SemanticKitti)
    }
}

/// Mean SQNR (dB) of the final outputs over all steps, int8 map vs f32.
fn final_sqnr(m: &Models, clips: &[Clip<'_>]) -> f64 {
    let (_, _, stats) = tk::lockstep(m, clips, 2);
    let mut v = Vec::new();
    for step in &stats {
        for l in step {
            if fourd_quant::FINAL_OUTPUTS.contains(&l.name.as_str()) {
                v.push(l.sqnr_db);
            }
        }
    }
    assert!(!v.is_empty(), "final outputs observed");
    v.iter().sum::<f64>() / v.len() as f64
}

/// SQNR (dB) of layer `name` over all steps, int8 map vs f32 engine.
fn layer_sqnr(m: &Models, clips: &[Clip<'_>], name: &str) -> f64 {
    let (_, _, stats) = tk::lockstep(m, clips, 2);
    let (mut e, mut n) = (0.0, 0.0);
    for l in stats.iter().flatten().filter(|l| l.name == name) {
        e += l.energy;
        n += l.noise;
    }
    assert!(e > 0.0, "{name} observed");
    10.0 * (e / n).log10()
}

fn with_int8(m: &Models, int8: TensorMap) -> Models {
    Models {
        cfg: m.cfg,
        float: m.float.clone(),
        ranges: m.ranges.clone(),
        int8,
        fallback: m.fallback.clone(),
    }
}

fn run_outputs(
    cfg: &Config,
    map: &dyn fourd_core::model::TensorSource,
    clips: &[Clip<'_>],
) -> Vec<(Vec<u16>, Vec<u32>)> {
    let model = Model::new(*cfg, Precision::Int8, map).unwrap();
    let mut buf = vec![0u8; Engine::<I8Backend>::arena_bytes(cfg) + ARENA_ALIGN];
    let mut e = Engine::<I8Backend>::new(&model, &mut buf).unwrap();
    clips
        .iter()
        .map(|c| {
            let o = e.step(c, &Sequential(2)).unwrap();
            (o.class.to_vec(), o.track_id.to_vec())
        })
        .collect()
}

#[test]
fn every_weighted_layer_and_attention_is_a_candidate() {
    let cfg = cfg();
    let cands = float_candidates(&cfg).unwrap();
    let float = fourd_quant::seeded_engine_model(&cfg, 3).unwrap();
    // Every float weight of rank >= 2 (linear, conv2d, sparse conv) is
    // a candidate, and every candidate without weights is an attention.
    for (name, t) in float.iter() {
        if let Some(layer) = name.strip_suffix(".weight") {
            if t.shape().len() >= 2 {
                assert!(cands.iter().any(|c| c == layer), "{layer} is a candidate");
            }
        }
    }
    let attn: Vec<&String> = cands
        .iter()
        .filter(|c| float.get(&format!("{c}.weight")).is_none())
        .collect();
    assert!(!attn.is_empty());
    for a in &attn {
        assert!(
            a.contains("attn"),
            "{a}: a weightless candidate is an attention"
        );
    }
    let unique: BTreeSet<&String> = cands.iter().collect();
    assert_eq!(unique.len(), cands.len(), "each candidate once");
    println!("{} candidates, {} attentions", cands.len(), attn.len());
}

#[test]
fn kept_layers_load_run_and_round_trip_through_the_blob() {
    let cfg = cfg();
    let seq: Vec<_> = kitti_sequence().iter().map(|s| tk::thin(s, 32)).collect();
    let clips = tk::lidar_clips(&seq);
    let m = tk::models(&cfg, 3, &clips);
    let cands = float_candidates(&cfg).unwrap();
    let pick = |pat: &str| cands.iter().find(|c| c.contains(pat)).unwrap().clone();
    let keep: BTreeSet<String> = [
        pick("lidar.stem"),
        pick("attn"),
        pick("tam.fc"),
        pick("image.stem"),
    ]
    .into_iter()
    .collect();
    let (mixed, _) = quantise_engine_mixed(&cfg, &m.float, &m.ranges, &keep).unwrap();
    for k in &keep {
        assert_eq!(
            mixed.get(&format!("{k}.float")).unwrap().as_f32(),
            Some(&[1.0f32][..])
        );
        assert!(
            mixed.get(&format!("{k}.weight_scale")).is_none(),
            "{k}: no int8 weights"
        );
        if let Some(w) = mixed.get(&format!("{k}.weight")) {
            assert_eq!(
                w.as_f32(),
                m.float.get(&format!("{k}.weight")).unwrap().as_f32()
            );
        }
        assert!(
            mixed.get(&format!("{k}.qparams")).is_some(),
            "{k}: int8 output params stay"
        );
    }
    // The blob holds the same tensors and runs bit-identically.
    let blob = write_blob(&cfg, Precision::Int8, &mixed).unwrap();
    let (_, _, back) = read_blob(&blob).unwrap();
    let a = run_outputs(&cfg, &mixed, &clips);
    let b = run_outputs(&cfg, &back, &clips);
    assert_eq!(a, b);
    // Keeping layers in f32 changes the final outputs (the layers really
    // run differently; the per-point classes of the seeded tiny net are
    // constant, so compare the logits) ...
    let s_kept = final_sqnr(&with_int8(&m, mixed.clone()), &clips);
    // ... and the all-f32-layers model is closer to the float engine at
    // the final outputs than the all-int8 one: only activation rounding
    // is left.
    let all: BTreeSet<String> = cands.iter().cloned().collect();
    let (all_f, _) = quantise_engine_mixed(&cfg, &m.float, &m.ranges, &all).unwrap();
    let s_int8 = final_sqnr(&m, &clips);
    let s_float = final_sqnr(&with_int8(&m, all_f), &clips);
    println!(
        "final outputs vs f32: all int8 {s_int8:.2} dB, 4 kept {s_kept:.2} dB, \
         all layers f32 {s_float:.2} dB"
    );
    assert_ne!(s_kept, s_int8);
    // (Seeded tiny net: 34.27 vs 34.60 dB. The int8 arithmetic costs
    // little there; the activation roundings, which both keep, dominate.)
    assert!(s_float > s_int8, "{s_float} vs {s_int8}");
}

#[test]
fn bad_keep_names_and_markers_are_errors() {
    let cfg = cfg();
    let float = fourd_quant::seeded_engine_model(&cfg, 3).unwrap();
    let seq: Vec<_> = kitti_sequence()
        .iter()
        .take(1)
        .map(|s| tk::thin(s, 64))
        .collect();
    let clips = tk::lidar_clips(&seq);
    let ranges = fourd_quant::calibrate_engine(&cfg, &float, &clips, &Sequential(2)).unwrap();
    let keep: BTreeSet<String> = ["lidar.no_such_layer".to_string()].into();
    match quantise_engine_mixed(&cfg, &float, &ranges, &keep) {
        Err(Error::Unsupported { name, .. }) => assert_eq!(name, "lidar.no_such_layer"),
        other => panic!("{other:?}"),
    }
    let cands = float_candidates(&cfg).unwrap();
    let layer = cands
        .iter()
        .find(|c| c.starts_with("lidar."))
        .unwrap()
        .clone();
    let keep: BTreeSet<String> = [layer.clone()].into();
    let (mixed, _) = quantise_engine_mixed(&cfg, &float, &ranges, &keep).unwrap();
    let load = |map: &TensorMap| {
        let model = Model::new(cfg, Precision::Int8, map).unwrap();
        let mut buf = vec![0u8; Engine::<I8Backend>::arena_bytes(&cfg) + ARENA_ALIGN];
        Engine::<I8Backend>::new(&model, &mut buf).map(|_| ())
    };
    load(&mixed).unwrap();
    // `{name}.float` = `value` added to the mixed model: the tensor error.
    let marker_err = |name: &str, value: f32| {
        let mut bad = mixed.clone();
        bad.insert_f32(&format!("{name}.float"), &[1], vec![value])
            .unwrap();
        match load(&bad) {
            Err(CoreError::Tensor { name, problem }) => (name.as_str().to_string(), problem),
            other => panic!("{other:?}"),
        }
    };
    // A marker that is not 1.0.
    let (name, problem) = marker_err(&layer, 2.0);
    assert_eq!(name, format!("{layer}.float"));
    assert_eq!(problem, TensorProblem::BadValue);
    // A marker on a layer whose weights are int8.
    let other = cands
        .iter()
        .find(|c| c.starts_with("lidar.") && **c != layer)
        .unwrap();
    let (name, problem) = marker_err(other, 1.0);
    assert_eq!(name, format!("{other}.weight"));
    assert!(
        matches!(problem, TensorProblem::WrongDType { .. }),
        "{problem:?}"
    );
}

/// The seeded float model with one layer made hostile to per-channel int8
/// weights: every output row gets one weight 1024x its largest, so the
/// row's scale is set by the outlier and the other weights round to a few
/// levels (the float layer is unaffected).
fn with_outlier_layer(float: &TensorMap, layer: &str) -> TensorMap {
    let mut f = float.clone();
    let name = format!("{layer}.weight");
    let t = f.get(&name).unwrap();
    let shape = t.shape().to_vec();
    let mut w = t.as_f32().unwrap().to_vec();
    let per = w.len() / shape[0];
    for row in w.chunks_mut(per) {
        let amax = row.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        row[0] = 1024.0 * amax;
    }
    f.insert_f32(&name, &shape, w).unwrap();
    f
}

#[test]
fn sweep_finds_the_layer_int8_hurts() {
    let cfg = cfg();
    let seq: Vec<_> = kitti_sequence().iter().map(|s| tk::thin(s, 32)).collect();
    let clips = tk::lidar_clips(&seq);
    let bad = "lidar.down2.res1.conv1";
    let float = with_outlier_layer(&fourd_quant::seeded_engine_model(&cfg, 3).unwrap(), bad);
    let ranges = fourd_quant::calibrate_engine(&cfg, &float, &clips, &Sequential(2)).unwrap();
    let (int8, fallback) = fourd_quant::quantise_engine_model(&cfg, &float, &ranges).unwrap();
    let m = Models {
        cfg,
        float,
        ranges,
        int8,
        fallback,
    };
    // One thinner clip for the sweep (one engine run per candidate).
    let sweep_seq = [tk::thin(&kitti_sequence()[0], 64)];
    let sweep_clips = tk::lidar_clips(&sweep_seq);
    let t0 = std::time::Instant::now();
    let mut calls = 0;
    let s = sensitivity_sweep(
        &cfg,
        &m.float,
        &m.ranges,
        &sweep_clips,
        &Sequential(2),
        |_, _| calls += 1,
    )
    .unwrap();
    println!(
        "sweep: {} layers in {:.1} s",
        calls,
        t0.elapsed().as_secs_f64()
    );
    let cands = float_candidates(&cfg).unwrap();
    assert_eq!(calls, cands.len());
    assert_eq!(s.layers.len(), cands.len());
    for l in &s.layers {
        if l.name.starts_with("image.") {
            // No cameras: the image encoder never runs.
            assert_eq!(l.own_sqnr_db, None, "{}", l.name);
            assert!(l.final_sqnr_db.is_infinite(), "{}", l.name);
        }
        if l.name.starts_with("lidar.") || l.name.starts_with("decoder.block0") {
            assert!(l.own_sqnr_db.is_some(), "{} ran", l.name);
        }
    }
    let mut by_own: Vec<_> = s
        .layers
        .iter()
        .filter(|l| l.own_sqnr_db.is_some())
        .collect();
    by_own.sort_by(|a, b| a.own_sqnr_db.unwrap().total_cmp(&b.own_sqnr_db.unwrap()));
    for l in by_own.iter().take(5) {
        println!(
            "{:<44} own {:>7.2} dB  final {:>7.2} dB",
            l.name,
            l.own_sqnr_db.unwrap(),
            l.final_sqnr_db
        );
    }
    // The outlier layer has the worst own error by a margin, and hurts the
    // final outputs more than the typical LiDAR layer. (The final outputs
    // of the seeded decoder react to any small change by a few dB, so the
    // rank among all layers is not a stable property; the median is.)
    assert_eq!(by_own[0].name, bad);
    assert!(by_own[0].own_sqnr_db.unwrap() + 3.0 < by_own[1].own_sqnr_db.unwrap());
    let mut lidar_final: Vec<f64> = s
        .layers
        .iter()
        .filter(|l| l.name.starts_with("lidar.") && l.final_sqnr_db.is_finite())
        .map(|l| l.final_sqnr_db)
        .collect();
    lidar_final.sort_by(f64::total_cmp);
    let median = lidar_final[lidar_final.len() / 2];
    let bad_final = s.get(bad).unwrap().final_sqnr_db;
    println!(
        "{bad}: final {bad_final:.2} dB, LiDAR median {median:.2} dB; worst 5 {:?}",
        s.worst(5)
    );
    assert!(bad_final + 1.0 < median, "{bad_final} vs median {median}");
    let worst = s.worst(6);
    assert_eq!(worst.len(), 6);
    for w in worst.windows(2) {
        let (a, b) = (s.get(&w[0]).unwrap(), s.get(&w[1]).unwrap());
        assert!(a.final_sqnr_db <= b.final_sqnr_db, "worst() is sorted");
    }
    // Keeping the outlier layer in f32 changes its output in the mixed
    // model (printed: the accumulated error there is dominated by the
    // upstream activation noise the outlier weight amplifies, which
    // keeping the layer in f32 does not remove).
    let keep: BTreeSet<String> = [bad.to_string()].into();
    let (mixed, _) = quantise_engine_mixed(&cfg, &m.float, &m.ranges, &keep).unwrap();
    let s_int8 = layer_sqnr(&m, &clips, bad);
    let s_mixed = layer_sqnr(&with_int8(&m, mixed), &clips, bad);
    println!("{bad} vs f32: all int8 {s_int8:.2} dB, kept in f32 {s_mixed:.2} dB");
    assert!(s_mixed > s_int8, "{s_mixed} vs {s_int8}");
}
