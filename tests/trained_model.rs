//! The shipped trained model (`models/small.safetensors`, see
//! models/README.md) through `Engine::step`, f32 and int8, on a simulated
//! drive of a seed it never saw in training or calibration: it segments
//! (mIoU well above an untrained model's ~0), and its learned TAM keeps
//! the id of matched instances from frame to frame (issue 12, item 5).
//! The mask-IoU association (the paper's ablation baseline) runs too; its
//! figures are printed for comparison, not asserted.

use fourd_core::track::Association;
use fourd_harness::demo_cmd::{read_float_model, shipped_model_path};
use fourd_harness::eval::sources::simulate_sequence;
use fourd_harness::eval::{calibrated_int8, run_pipeline, PipelineArgs};
use fourd_quant::RangeMethod;

/// Held-out drive (the model card's held-out seeds are 1001..=1003).
const SEED: u64 = 1002;
const FRAMES: usize = 8;
/// Training drive used for calibration (as `fourd demo`).
const CALIB_SEED: u64 = 1;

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
    let mut calib = simulate_sequence(CALIB_SEED, 4, 1, (w as u32, h as u32)).unwrap();
    calib.thin_to(cfg.capacities.max_points);
    let (int8, _) = calibrated_int8(&cfg, &float, &calib, RangeMethod::Mse, 2, false).unwrap();
    let mut seq = simulate_sequence(SEED, FRAMES, 1, (w as u32, h as u32)).unwrap();
    seq.thin_to(cfg.capacities.max_points);
    let mut kept = Vec::new();
    for association in [Association::Learned, Association::MaskIou] {
        let run = run_pipeline(
            &seq,
            &PipelineArgs {
                config: cfg,
                float: &float,
                int8: &int8,
                model: "models/small.safetensors".into(),
                threads: 2,
                association,
                per_layer: false,
                progress: false,
            },
        )
        .unwrap();
        let [f, q] = run
            .report
            .ids_kept
            .expect("a simulated drive has ground truth");
        assert!(
            f.pairs >= 20,
            "{association:?}: too few matched pairs to judge: {f:?}"
        );
        let miou = |m: &Option<fourd_harness::metrics::MetricsReport>| {
            100.0 * m.as_ref().unwrap().get("mIoU").unwrap()
        };
        let (mf, mq) = (miou(&run.report.float), miou(&run.report.int8));
        eprintln!("{association:?}: ids kept f32 {f:?} int8 {q:?}; mIoU f32 {mf:.1} int8 {mq:.1}");
        assert!(mf >= MIN_MIOU && mq >= MIN_MIOU, "mIoU f32 {mf} int8 {mq}");
        kept.push((f, q));
    }
    let (f, q) = kept[0];
    for (what, k) in [("f32", f), ("int8", q)] {
        let frac = k.fraction().unwrap();
        assert!(
            frac >= MIN_KEPT,
            "{what} learned TAM kept {:.1} % of ids ({k:?})",
            100.0 * frac
        );
    }
}
