//! The whole engine, f32 reference and int8, on real data: the
//! SemanticKITTI three-frame sequence (no cameras) and the nuScenes sample
//! (six cameras), on the seeded model and its per-tensor int8
//! quantisation; determinism and partition invariance; bad input.
//!
//! Per-layer SQNR bound. Every int8 layer output carries at least the
//! rounding of its own per-tensor quantisation (a uniform 8-bit grid over
//! the calibrated range: ~40 dB for the peak-to-rms ratios seen here) plus
//! the error it inherits from its inputs, which compounds along the graph:
//! the decoder helper measured 31-44 dB for the first fusion block falling
//! to ~19 dB in the last masked attentions on synthetic inputs (peaked
//! softmax rows amplify score errors). We assert 10 dB for every layer (the
//! int8 output still explains 90 % of the float layer's energy at the end
//! of the deepest chain) and 20 dB for the first layers of each branch,
//! and print every layer's value so regressions are visible.

use fourd_core::config::{ClassSet, Config};
use fourd_core::engine::{CameraData, CameraInput, Clip, Engine, Scan, StepOutput};
use fourd_core::exec::Sequential;
use fourd_core::graph::backend::{F32Backend, I8Backend, Numerics};
use fourd_core::kernels::panoptic::PANOPTIC_VOID;
use fourd_core::model::{Model, Precision};
use fourd_core::Error;
use fourd_quant::TensorMap;
use fourd_testkit::clips::{kitti_sequence, nuscenes_sample, OwnedScan};
use fourd_testkit::engine::{self as tk, LayerStat, Out, RecordAll};

fn own(o: &StepOutput<'_>) -> Out {
    Out::of(o)
}

fn buffer<B: fourd_core::engine::NetBackend>(cfg: &Config, parts: usize) -> Vec<u8> {
    vec![0u8; Engine::<B>::arena_bytes_for(cfg, parts) + 64]
}

/// Runs `clips` in order through a fresh engine of `B` over `tensors`,
/// recording every layer of every step.
fn run<B: fourd_core::engine::NetBackend>(
    cfg: &Config,
    tensors: &TensorMap,
    clips: &[Clip<'_>],
    parts: usize,
) -> (Vec<Out>, Vec<RecordAll>) {
    run_only::<B>(cfg, tensors, clips, parts, &[])
}

/// [`run`] recording only `only` (every layer when empty).
fn run_only<B: fourd_core::engine::NetBackend>(
    cfg: &Config,
    tensors: &TensorMap,
    clips: &[Clip<'_>],
    parts: usize,
    only: &[&str],
) -> (Vec<Out>, Vec<RecordAll>) {
    let precision = if B::PRECISION == Precision::Int8 {
        Precision::Int8
    } else {
        Precision::F32
    };
    let model = Model::new(*cfg, precision, tensors).unwrap();
    let mut buf = buffer::<B>(cfg, parts);
    let mut engine = Engine::<B>::with_parts(&model, &mut buf, parts).unwrap();
    let exec = Sequential(parts);
    let mut outs = Vec::new();
    let mut recs = Vec::new();
    for clip in clips {
        let mut rec = if only.is_empty() {
            RecordAll::default()
        } else {
            RecordAll::only(only)
        };
        let o = engine.step_observed(clip, &exec, &mut rec).unwrap();
        outs.push(own(&o));
        recs.push(rec);
    }
    (outs, recs)
}

/// Checks one step's outputs and returns (void fraction, distinct
/// classes, distinct track ids).
fn check_outputs(cfg: &Config, o: &Out, n_input: usize) -> (f64, usize, usize) {
    assert_eq!(o.class.len(), n_input);
    let classes = cfg.classes.classes() as u16;
    let mut seen = std::collections::BTreeSet::new();
    let mut ids = std::collections::BTreeSet::new();
    let mut void = 0usize;
    for (i, (&c, &id)) in o.class.iter().zip(&o.id).enumerate() {
        assert!(c == PANOPTIC_VOID || c < classes, "point {i}: class {c}");
        if c == PANOPTIC_VOID {
            void += 1;
        } else {
            seen.insert(c);
        }
        if c == PANOPTIC_VOID || !cfg.classes.is_thing(c as usize) {
            assert_eq!(id, 0, "point {i}: stuff / void with track id {id}");
        } else {
            assert!(id >= 1, "point {i}: thing without a track id");
            ids.insert(id);
        }
    }
    for &b in &o.conf_bits {
        let c = f32::from_bits(b);
        assert!((0.0..=1.0).contains(&c), "confidence {c}");
    }
    (void as f64 / n_input.max(1) as f64, seen.len(), ids.len())
}

/// The seeded model's class logits are random, so most queries' best
/// probability is far below the deployed 0.3: a lower threshold keeps
/// queries, so panoptic inference, tracking and the int8-vs-f32 class
/// agreement are exercised on non-void output.
fn seeded_thresholds(cfg: Config) -> Config {
    Config {
        score_threshold: 0.05,
        ..cfg
    }
}

/// Asserts the per-layer bound for every layer of one step and returns
/// the worst (name, dB).
fn check_layers(stats: &[LayerStat]) -> (String, f64) {
    let mut worst = (String::new(), f64::INFINITY);
    let mut line = String::new();
    for l in stats {
        if l.energy == 0.0 {
            assert!(
                l.sqnr_db.is_infinite(),
                "{}: float all zero, int8 not",
                l.name
            );
            continue;
        }
        line.push_str(&format!("{} {:.1}; ", l.name, l.sqnr_db));
        let first = l.name == "input.points"
            || l.name.ends_with("point_stem.fc1")
            || l.name == "image.stem"
            || l.name == "decoder.queries";
        let bound = if first { 20.0 } else { 10.0 };
        assert!(
            l.sqnr_db >= bound,
            "{}: SQNR {:.1} dB < {bound} dB",
            l.name,
            l.sqnr_db
        );
        if l.sqnr_db < worst.1 {
            worst = (l.name.clone(), l.sqnr_db);
        }
    }
    println!("per-layer SQNR (dB): {line}");
    worst
}

fn agreement(f: &Out, q: &Out) -> f64 {
    let same = f.class.iter().zip(&q.class).filter(|(a, b)| a == b).count();
    same as f64 / f.class.len().max(1) as f64
}

#[test]
fn kitti_sequence_full_scans_both_paths() {
    let cfg = seeded_thresholds(Config::embedded().with_classes(ClassSet::SemanticKitti));
    let seq = kitti_sequence();
    let clips = tk::lidar_clips(&seq);
    let m = tk::models(&cfg, 7, &clips);
    let (fo, qo, stats) = tk::lockstep(&m, &clips, 2);
    for (k, clip) in clips.iter().enumerate() {
        let n_in = clip.current.points.len() + clip.previous.map_or(0, |p| p.points.len());
        let sf = check_outputs(&cfg, &fo[k], n_in);
        let sq = check_outputs(&cfg, &qo[k], n_in);
        println!("clip {k}: f32 (void, classes, ids) {sf:?}, int8 {sq:?}");
        assert!(sf.0 < 0.5 && sf.1 >= 1, "f32 output is all void: {sf:?}");
        assert_eq!(fo[k].kept, qo[k].kept);
        let (name, db) = check_layers(&stats[k]);
        println!(
            "clip {k}: {n_in} points, kept {:?}, {} layers, worst {name} {db:.1} dB, class agreement {:.3}",
            fo[k].kept,
            stats[k].len(),
            agreement(&fo[k], &qo[k])
        );
        for l in [
            "input.points",
            "lidar.z",
            "lidar.v1",
            "decoder.head4.class_logits",
        ] {
            assert!(stats[k].iter().any(|s| s.name == l), "{l} not observed");
        }
    }
}

#[test]
fn nuscenes_six_cameras_both_paths_and_precomputed_maps() {
    let cfg = seeded_thresholds(Config::embedded());
    let (w, h) = cfg.capacities.max_image;
    let (scan, cams) = nuscenes_sample(w as u32, h as u32);
    assert_eq!(cams.len(), 6);
    let cam_inputs = tk::cameras(&cams);
    let clip = Clip {
        current: tk::scan(&scan),
        previous: None,
        cameras: &cam_inputs,
    };
    let clips = [clip];
    let m = tk::models(&cfg, 11, &clips);
    let (fo, qo, stats) = tk::lockstep(&m, &clips, 2);
    let sf = check_outputs(&cfg, &fo[0], scan.points.len());
    let sq = check_outputs(&cfg, &qo[0], scan.points.len());
    println!("nuScenes: f32 (void, classes, ids) {sf:?}, int8 {sq:?}");
    assert!(sf.0 < 0.5 && sf.1 >= 1, "f32 output is all void: {sf:?}");
    let (name, db) = check_layers(&stats[0]);
    println!(
        "nuScenes: {} layers, worst {name} {db:.1} dB, class agreement {:.3}",
        stats[0].len(),
        agreement(&fo[0], &qo[0])
    );
    // Six image encoders ran (each layer observed once per camera) and
    // image features reached the decoder.
    assert_eq!(stats[0].iter().filter(|s| s.name == "image.i4").count(), 6);
    assert!(stats[0]
        .iter()
        .any(|s| s.name == "decoder.image.s1" && s.len > 0));
    // The f32 maps, for the precomputed-input run below.
    let (_, fr) = run_only::<F32Backend>(&cfg, &m.float, &clips, 2, &["image.i4", "image.i8"]);
    assert_eq!(
        fr[0].real["image.i4"].len(),
        6 * fourd_core::engine::cameras::map_lens(&cfg).0
    );

    // The f32 engine on the f32 encoder's own maps as precomputed input
    // gives bit-identical outputs.
    let (l4, l8) = fourd_core::engine::cameras::map_lens(&cfg);
    let i4: Vec<f32> = fr[0].real["image.i4"].iter().map(|&x| x as f32).collect();
    let i8: Vec<f32> = fr[0].real["image.i8"].iter().map(|&x| x as f32).collect();
    let pre: Vec<CameraInput<'_>> = cam_inputs
        .iter()
        .enumerate()
        .map(|(k, c)| CameraInput {
            data: CameraData::Features {
                i4: &i4[k * l4..(k + 1) * l4],
                i8: &i8[k * l8..(k + 1) * l8],
            },
            ..*c
        })
        .collect();
    let pre_clip = [Clip {
        current: tk::scan(&scan),
        previous: None,
        cameras: &pre,
    }];
    let (po, _) = run::<F32Backend>(&cfg, &m.float, &pre_clip, 2);
    assert_eq!(po[0], fo[0], "precomputed maps == RGB path (f32)");
}

fn tiny_setup() -> (Config, Vec<OwnedScan>) {
    let cfg = seeded_thresholds(Config::tiny().with_classes(ClassSet::SemanticKitti));
    // Real scans thinned to the tiny capacity (4096 points per scan).
    let seq: Vec<OwnedScan> = kitti_sequence().iter().map(|s| tk::thin(s, 32)).collect();
    assert!(seq.iter().all(|s| s.points.len() <= 4096));
    (cfg, seq)
}

#[test]
fn determinism_and_partition_invariance() {
    let (cfg, seq) = tiny_setup();
    let clips = tk::lidar_clips(&seq);
    let m = tk::models(&cfg, 3, &clips);
    let (q1, _) = run::<I8Backend>(&cfg, &m.int8, &clips, 1);
    let (q1b, _) = run::<I8Backend>(&cfg, &m.int8, &clips, 1);
    assert_eq!(q1, q1b, "two int8 runs");
    for parts in [2, 3] {
        let (qp, _) = run::<I8Backend>(&cfg, &m.int8, &clips, parts);
        assert_eq!(q1, qp, "int8, {parts} parts");
    }
    let (f1, _) = run::<F32Backend>(&cfg, &m.float, &clips, 1);
    let (f3, _) = run::<F32Backend>(&cfg, &m.float, &clips, 3);
    assert_eq!(f1, f3, "f32, 3 parts");
    // Track ids are consistent types: every thing point of the last clip
    // has an id >= 1.
    for o in &q1 {
        for (&c, &id) in o.class.iter().zip(&o.id) {
            if c != PANOPTIC_VOID && cfg.classes.is_thing(c as usize) {
                assert!(id >= 1);
            }
        }
    }
}

#[test]
fn bad_input_is_named_and_the_engine_stays_usable() {
    let (cfg, seq) = tiny_setup();
    let clips = tk::lidar_clips(&seq);
    let m = tk::models(&cfg, 5, &clips);
    let model = Model::new(cfg, Precision::Int8, &m.int8).unwrap();
    let bytes = Engine::<I8Backend>::arena_bytes(&cfg);
    let exec = Sequential(2);

    // Arena one byte short: the exact total.
    let mut small = vec![0u8; bytes + 63];
    let start = small.as_ptr().align_offset(64);
    let e = Engine::<I8Backend>::new(&model, &mut small[start..start + bytes - 1]).err();
    assert_eq!(
        e,
        Some(Error::ArenaTooSmall {
            needed: bytes,
            available: bytes - 1
        })
    );
    // Precision and config mismatches.
    let mut buf = buffer::<I8Backend>(&cfg, 2);
    let fmodel = Model::new(cfg, Precision::F32, &m.float).unwrap();
    assert_eq!(
        Engine::<I8Backend>::new(&fmodel, &mut buf).err(),
        Some(Error::ConfigMismatch { field: "precision" })
    );
    let other = Config::tiny();
    assert_eq!(
        Engine::<I8Backend>::new_for(&other, &model, &mut buf).err(),
        Some(Error::ConfigMismatch {
            field: "config.classes"
        })
    );

    // Reference: a clean run of clips 0 and 1.
    let (reference, _) = run::<I8Backend>(&cfg, &m.int8, &clips[..2], 2);
    let mut engine = Engine::<I8Backend>::new(&model, &mut buf).unwrap();
    let o0 = own(&engine.step(&clips[0], &exec).unwrap());
    assert_eq!(o0, reference[0]);

    // NaN / infinite / far points are dropped and counted, never propagated.
    let mut dirty = seq[1].clone();
    dirty.points.truncate(4000);
    dirty.points[0] = [f32::NAN, 0.0, 0.0, 0.5];
    dirty.points[1] = [1.0, f32::INFINITY, 0.0, 0.5];
    dirty.points[2] = [500.0, 0.0, 0.0, 0.5];
    dirty.points[3] = [1.0, 2.0, 0.5, f32::NAN];
    // Errors first (each must leave the engine as it was).
    let over = OwnedScan {
        points: vec![[1.0, 1.0, 0.0, 0.1]; cfg.capacities.max_points + 1],
        ..seq[1].clone()
    };
    let bad_clips: Vec<(Clip<'_>, &str)> = vec![
        (
            Clip {
                current: tk::scan(&over),
                previous: None,
                cameras: &[],
            },
            "clip.current.points",
        ),
        (
            Clip {
                current: Scan {
                    pose: [
                        [2.0, 0.0, 0.0, 0.0],
                        [0.0, 1.0, 0.0, 0.0],
                        [0.0, 0.0, 1.0, 0.0],
                        [0.0, 0.0, 0.0, 1.0],
                    ],
                    ..tk::scan(&seq[1])
                },
                previous: Some(tk::scan(&seq[0])),
                cameras: &[],
            },
            "clip.current.pose",
        ),
    ];
    for (clip, what) in &bad_clips {
        match engine.step(clip, &exec) {
            Err(Error::CapacityExceeded { what: w, .. })
            | Err(Error::InvalidParameter { what: w, .. }) => {
                assert_eq!(w, *what)
            }
            other => panic!("{what}: {other:?}"),
        }
    }
    // A singular camera matrix and a camera of the wrong size.
    let (cw, ch) = cfg.capacities.max_image;
    let rgb = vec![128u8; cw * ch * 3];
    let mut k = [
        [50.0, 0.0, cw as f32 / 2.0],
        [0.0, 50.0, ch as f32 / 2.0],
        [0.0, 0.0, 1.0],
    ];
    k[2][2] = 0.0;
    let ident = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let cam = [CameraInput {
        intrinsic: k,
        lidar_to_camera: ident,
        width: cw as u32,
        height: ch as u32,
        data: CameraData::Rgb(&rgb),
    }];
    let clip = Clip {
        current: tk::scan(&seq[1]),
        previous: Some(tk::scan(&seq[0])),
        cameras: &cam,
    };
    assert!(matches!(
        engine.step(&clip, &exec),
        Err(Error::Singular { .. })
    ));
    let cam = [CameraInput {
        width: cw as u32 + 1,
        ..cam[0]
    }];
    let clip = Clip {
        cameras: &cam,
        ..clip
    };
    assert!(matches!(
        engine.step(&clip, &exec),
        Err(Error::ShapeMismatch {
            what: "camera.width",
            ..
        })
    ));

    // After the errors, clip 1 gives exactly what a clean run gives.
    let o1 = own(&engine.step(&clips[1], &exec).unwrap());
    assert_eq!(o1, reference[1], "errors left state behind");

    // Dirty points: dropped, counted, void.
    let clip = Clip {
        current: tk::scan(&dirty),
        previous: None,
        cameras: &[],
    };
    let o = engine.step(&clip, &exec).unwrap();
    assert_eq!(o.points.non_finite[0], 3);
    assert_eq!(o.points.out_of_range[0], 1);
    assert_eq!(o.points.kept[0], dirty.points.len() - 4);
    for i in 0..4 {
        assert_eq!(o.class[i], PANOPTIC_VOID);
        assert_eq!(o.track_id[i], 0);
    }
    // reset starts a new sequence.
    engine.reset();
    let o0b = own(&engine.step(&clips[0], &exec).unwrap());
    assert_eq!(o0b, reference[0], "reset");
}

#[test]
fn arena_bytes_is_a_pure_function_of_the_config() {
    for cfg in [Config::tiny(), Config::embedded(), Config::paper()] {
        let a = Engine::<I8Backend>::arena_bytes(&cfg);
        let b = Engine::<I8Backend>::arena_bytes(&cfg);
        let f = Engine::<F32Backend>::arena_bytes(&cfg);
        assert_eq!(a, b);
        assert!(f > a, "{}: f32 {f} <= int8 {a}", cfg.name);
        println!("{}: int8 {a} bytes, f32 {f} bytes", cfg.name);
    }
    let _ = <I8Backend as Numerics>::confidence_real(65535);
}

/// One engine run over `clips` on a persistent `ThreadPool` of `threads`
/// (one pool for all the steps, as the harness builds it).
fn run_pool<B: fourd_core::engine::NetBackend>(
    cfg: &Config,
    tensors: &TensorMap,
    clips: &[Clip<'_>],
    threads: usize,
) -> Vec<Out> {
    let model = Model::new(*cfg, B::PRECISION, tensors).unwrap();
    let mut buf = buffer::<B>(cfg, threads);
    let mut engine = Engine::<B>::with_parts(&model, &mut buf, threads).unwrap();
    let exec = fourd_threads::ThreadPool::new(threads).unwrap();
    clips
        .iter()
        .map(|c| own(&engine.step(c, &exec).unwrap()))
        .collect()
}

#[test]
fn thread_pool_gives_identical_outputs() {
    let (cfg, seq) = tiny_setup();
    let clips = tk::lidar_clips(&seq);
    let m = tk::models(&cfg, 9, &clips);
    // int8: 1, 2, 3 threads and the single-threaded Sequential reference.
    let i8s: Vec<Vec<Out>> = [1usize, 2, 3]
        .iter()
        .map(|&t| run_pool::<I8Backend>(&cfg, &m.int8, &clips, t))
        .collect();
    assert_eq!(i8s[0], i8s[1], "int8, 1 vs 2 threads");
    assert_eq!(i8s[0], i8s[2], "int8, 1 vs 3 threads");
    let (seq_out, _) = run::<I8Backend>(&cfg, &m.int8, &clips, 1);
    assert_eq!(i8s[0], seq_out, "int8, pool vs Sequential(1)");
    // f32: the same (every output row is computed in a fixed order).
    let f32s: Vec<Vec<Out>> = [1usize, 2, 3]
        .iter()
        .map(|&t| run_pool::<F32Backend>(&cfg, &m.float, &clips, t))
        .collect();
    assert_eq!(f32s[0], f32s[1], "f32, 1 vs 2 threads");
    assert_eq!(f32s[0], f32s[2], "f32, 1 vs 3 threads");
    let (seq_f, _) = run::<F32Backend>(&cfg, &m.float, &clips, 1);
    assert_eq!(f32s[0], seq_f, "f32, pool vs Sequential(1)");
}
