//! The shipped trained model (`models/small.safetensors`, see
//! models/README.md) through `Engine::step`, f32 and int8, on a simulated
//! drive of a seed it never saw in training or calibration: it segments
//! (mIoU well above an untrained model's ~0), and its learned TAM keeps
//! the id of matched instances from frame to frame (issue 12, item 5).
//! The mask-IoU association (the paper's ablation baseline) is compared
//! with it in models/README.md (`fourd eval --association iou`). On the
//! real KITTI frames, scored through the SemanticKITTI -> nuScenes class
//! map, it gives the figures the model card states (the domain gap).

use fourd_core::track::Association;
use fourd_harness::eval::sources::{read_semantickitti, simulate_sequence, Sequence};
use fourd_harness::eval::{calibrated_int8, run_pipeline, PipelineArgs};
use fourd_harness::models::{read_float_model, shipped_model_path};
use fourd_quant::RangeMethod;
use fourd_testkit::data::data_dir;

/// Held-out drive (the model card's held-out seeds are 1001..=1003),
/// simulated as long as the card's held-out files (the simulated street
/// depends on the drive's length) and cut to the frames the card scores:
/// the protocol, at least 20 (8 frames gave about 26 matched
/// pairs, where 3 misses already fall below 90 %).
const SEED: u64 = 1002;
const DRIVE_FRAMES: usize = 30;
const FRAMES: usize = 20;
/// Calibration as the card's table: the first 8 frames of training drive 1
/// (100 frames long), minmax ranges (its best calibrator).
const CALIB_SEED: u64 = 1;
const CALIB_DRIVE_FRAMES: usize = 100;
const CALIB_FRAMES: usize = 8;

/// The first `n` frames of `seq`.
fn first_frames(mut seq: Sequence, n: usize) -> Sequence {
    seq.scans.truncate(n);
    seq.cameras.truncate(n);
    if let Some(gt) = seq.gt.as_mut() {
        gt.truncate(n);
    }
    seq
}

/// The share of matched (instance, frame pair)s whose id the learned TAM
/// keeps (models/README.md), f32 and int8: issue 12's 90 %.
const MIN_KEPT: f64 = 0.90;
/// mIoU floor (percent) on this drive, f32 and int8 (the README's
/// held-out table has the measured values).
const MIN_MIOU: f64 = 30.0;

#[test]
fn shipped_model_segments_and_its_tam_keeps_ids_on_a_held_out_drive() {
    let (cfg, float) = read_float_model(&shipped_model_path()).unwrap();
    assert_eq!(cfg.name, "small");
    let (w, h) = cfg.capacities.max_image;
    let image = (w as u32, h as u32);
    let calib = simulate_sequence(CALIB_SEED, CALIB_DRIVE_FRAMES, 1, image).unwrap();
    let mut calib = first_frames(calib, CALIB_FRAMES);
    calib.thin_to(cfg.capacities.max_points);
    let (int8, _) = calibrated_int8(&cfg, &float, &calib, RangeMethod::MinMax, 2, false).unwrap();
    let seq = simulate_sequence(SEED, DRIVE_FRAMES, 1, image).unwrap();
    let mut seq = first_frames(seq, FRAMES);
    seq.thin_to(cfg.capacities.max_points);
    let args = PipelineArgs {
        config: cfg,
        float: &float,
        int8: &int8,
        model: "models/small.safetensors".into(),
        threads: 2,
        association: Association::Learned,
        per_layer: false,
        progress: false,
    };
    let run = run_pipeline(&seq, &args).unwrap();
    let truth = run
        .report
        .truth
        .as_ref()
        .expect("a simulated drive has ground truth");
    let [f, q] = truth.ids_kept;
    let miou = |m: &fourd_harness::metrics::MetricsReport| 100.0 * m.get("mIoU").unwrap();
    let (mf, mq) = (miou(&truth.float), miou(&truth.int8));
    eprintln!("ids kept f32 {f:?} int8 {q:?}; mIoU f32 {mf:.1} int8 {mq:.1}");
    assert!(mf >= MIN_MIOU && mq >= MIN_MIOU, "mIoU f32 {mf} int8 {mq}");
    for (what, k) in [("f32", f), ("int8", q)] {
        assert!(
            k.pairs >= 50,
            "{what}: too few matched pairs to judge: {k:?}"
        );
        let frac = k.fraction().unwrap();
        assert!(
            frac >= MIN_KEPT,
            "{what} learned TAM kept {:.1} % of ids ({k:?})",
            100.0 * frac
        );
    }

    // The real KITTI frames: float metrics as models/README.md states them
    // (f32 does not depend on the calibration).
    let mut kitti =
        read_semantickitti(&data_dir().join("semantickitti/sequences/00"), None).unwrap();
    kitti.thin_to(cfg.capacities.max_points);
    let run = run_pipeline(&kitti, &args).unwrap();
    let note = run
        .report
        .notes
        .iter()
        .find(|n| n.contains("mapped to nuscenes"));
    assert!(
        note.is_some_and(|n| n.contains("over the 12 classes")),
        "{:?}",
        run.report.notes
    );
    let f = &run
        .report
        .truth
        .as_ref()
        .expect("KITTI labels are mapped")
        .float;
    let (pq, miou) = (100.0 * f.pq, 100.0 * f.miou);
    eprintln!("KITTI float PQ {pq:.2} mIoU {miou:.2}");
    assert!((pq - CARD_KITTI_PQ).abs() < 0.01, "KITTI float PQ {pq}");
    assert!(
        (miou - CARD_KITTI_MIOU).abs() < 0.01,
        "KITTI float mIoU {miou}"
    );
}

/// models/README.md's float PQ and mIoU on the three real KITTI frames.
const CARD_KITTI_PQ: f64 = 4.44;
const CARD_KITTI_MIOU: f64 = 9.71;
