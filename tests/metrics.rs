//! The devkit metrics (harness::metrics) against hand-computed small cases,
//! invariants, a shard-merge property, and the real SemanticKITTI labels
//! against an independent brute-force re-implementation of the nuScenes
//! devkit's numpy code (tests/metrics/brute.rs).

#[path = "metrics/brute.rs"]
mod brute;

use fourd_core::config::ClassSet;
use fourd_harness::labels::{pack, read_labels};
use fourd_harness::metrics::{evaluate, Evaluator, MetricsReport};
use fourd_testkit::data::data_dir;
use proptest::prelude::*;

const NU: ClassSet = ClassSet::NuScenes;
// nuScenes class ids used below.
const CAR: u16 = 4;
const ROAD: u16 = 11; // driveable_surface
const SIDEWALK: u16 = 13;
const TERRAIN: u16 = 14;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

macro_rules! assert_close {
    ($a:expr, $b:expr) => {{
        let (a, b): (f64, f64) = ($a, $b);
        assert!(close(a, b), "{} = {a}, expected {b}", stringify!($a));
    }};
}

/// `n` points of (class, instance) in gt and (class, instance) in pred.
fn pts(frame: &mut (Vec<u32>, Vec<u32>), n: usize, gt: (u16, u16), pred: (u16, u16)) {
    frame.0.extend(std::iter::repeat_n(pack(gt.0, gt.1), n));
    frame.1.extend(std::iter::repeat_n(pack(pred.0, pred.1), n));
}

fn class<'a>(r: &'a MetricsReport, name: &str) -> &'a fourd_harness::metrics::ClassMetrics {
    r.per_class.iter().find(|c| c.name == name).unwrap()
}

/// Car A (10 pts): 6 predicted as car P1, 4 as road. Car B (10 pts): 4 as
/// car P2, 6 as road. Road (20 pts) all road. Sidewalk (10 pts): 4 sidewalk,
/// 6 terrain.
fn one_frame() -> (Vec<u32>, Vec<u32>) {
    let mut f = (Vec::new(), Vec::new());
    pts(&mut f, 6, (CAR, 1), (CAR, 1));
    pts(&mut f, 4, (CAR, 1), (ROAD, 0));
    pts(&mut f, 4, (CAR, 2), (CAR, 2));
    pts(&mut f, 6, (CAR, 2), (ROAD, 0));
    pts(&mut f, 20, (ROAD, 0), (ROAD, 0));
    pts(&mut f, 4, (SIDEWALK, 0), (SIDEWALK, 0));
    pts(&mut f, 6, (SIDEWALK, 0), (TERRAIN, 0));
    f
}

#[test]
fn hand_computed_single_frame() {
    let r = evaluate(NU, Some(1), [one_frame()]).unwrap();
    // car: IoU(A,P1) = 6/10 = 0.6 -> TP; IoU(B,P2) = 4/10 = 0.4 -> B FN, P2 FP.
    // SQ 0.6, RQ 1 / (1 + 0.5 + 0.5) = 0.5, PQ 0.3.
    let car = class(&r, "car");
    assert_eq!((car.tp, car.fp, car.fn_), (1, 1, 1));
    assert_close!(car.sq, 0.6);
    assert_close!(car.rq, 0.5);
    assert_close!(car.pq, 0.3);
    // car IoU: 10 gt car points predicted car out of 20 -> 10 / 20.
    assert_close!(car.iou, 0.5);
    // road: pred 30 pts (20 road + 10 car) vs gt 20 -> IoU 2/3, TP, PQ 2/3.
    let road = class(&r, "driveable_surface");
    assert_eq!((road.tp, road.fp, road.fn_), (1, 0, 0));
    assert_close!(road.pq, 2.0 / 3.0);
    assert_close!(road.iou, 2.0 / 3.0);
    // sidewalk: segment IoU 0.4 -> FN + FP, PQ 0; semantic IoU 4/10.
    let sw = class(&r, "sidewalk");
    assert_eq!((sw.tp, sw.fp, sw.fn_), (0, 1, 1));
    assert_close!(sw.pq, 0.0);
    assert_close!(sw.iou, 0.4);
    // terrain: 6 pred, no gt -> FP, IoU 0.
    let t = class(&r, "terrain");
    assert_eq!((t.tp, t.fp, t.fn_), (0, 1, 0));
    // Means over all 16 classes, absent ones 0 (the devkit's include mean).
    assert_close!(r.pq, (0.3 + 2.0 / 3.0) / 16.0);
    assert_close!(r.sq, (0.6 + 2.0 / 3.0) / 16.0);
    assert_close!(r.rq, (0.5 + 1.0) / 16.0);
    let miou = (0.5 + 2.0 / 3.0 + 0.4) / 16.0;
    assert_close!(r.miou, miou);
    // PQ-dagger: thing PQ (car 0.3) + stuff IoU (road 2/3, sidewalk 0.4).
    assert_close!(r.pq_dagger, (0.3 + 2.0 / 3.0 + 0.4) / 16.0);
    // PTQ: no previous frame, so PTQ_c = PQ_c, averaged over the classes
    // with ground truth (car, road, sidewalk; not terrain).
    assert_close!(r.ptq, (0.3 + 2.0 / 3.0 + 0.0) / 3.0);
    assert_close!(r.sptq, r.ptq);
    // TQ: track A matched to P1 (agnostic IoU 0.6): AQ = 1^2/(1+0)/1 = 1,
    // IS = 1 -> 1. Track B: best agnostic IoU 4/10 (P2), 6/34 (road) -> no
    // match -> AQ 0. TQ = 0.5; PAT = 2 PQ TQ / (PQ + TQ).
    assert_close!(r.tq, 0.5);
    assert_close!(r.pat, 2.0 * r.pq * 0.5 / (r.pq + 0.5));
    // S_assoc: A: 6 * 6/(10+6-6) / 10 = 0.36 (road is no predicted tube);
    // B: 4 * 4/(10+4-4) / 10 = 0.16; mean 0.26. LSTQ = sqrt(0.26 mIoU).
    assert_close!(r.s_assoc, 0.26);
    assert_close!(r.s_cls, miou);
    assert_close!(r.lstq, (0.26 * miou).sqrt());
}

/// Frame 0: car A (20) all pred car 1; road (20) road. Frame 1: car A: 16
/// pred car `id1`, 4 road; road (20) road.
fn two_frames(id1: u16) -> Vec<(Vec<u32>, Vec<u32>)> {
    let mut f0 = (Vec::new(), Vec::new());
    pts(&mut f0, 20, (CAR, 1), (CAR, 1));
    pts(&mut f0, 20, (ROAD, 0), (ROAD, 0));
    let mut f1 = (Vec::new(), Vec::new());
    pts(&mut f1, 16, (CAR, 1), (CAR, id1));
    pts(&mut f1, 4, (CAR, 1), (ROAD, 0));
    pts(&mut f1, 20, (ROAD, 0), (ROAD, 0));
    vec![f0, f1]
}

#[test]
fn an_id_switch_lowers_ptq_tq_and_s_assoc_but_not_pq() {
    let switched = evaluate(NU, Some(1), two_frames(2)).unwrap();
    let kept = evaluate(NU, Some(1), two_frames(1)).unwrap();
    // car: TP 2, IoU sum 1 + 0.8 = 1.8, PQ 0.9 either way.
    for r in [&switched, &kept] {
        assert_close!(class(r, "car").pq, 0.9);
    }
    assert_eq!(switched.pq, kept.pq);
    assert_eq!(switched.miou, kept.miou);
    // road: IoU 1 and 20/24 -> PQ 11/12, PTQ 11/12 (no IDS for stuff).
    let road = 11.0 / 12.0;
    // Switched: 1 IDS (soft 0.8): PTQ_car = (1.8 - 1)/2 = 0.4, sPTQ_car =
    // (1.8 - 0.8)/2 = 0.5.
    let car = class(&switched, "car");
    assert_eq!(car.id_switches, 1);
    assert_close!(car.ptq, 0.4);
    assert_close!(car.sptq, 0.5);
    assert_close!(switched.ptq, (0.4 + road) / 2.0);
    assert_close!(switched.sptq, (0.5 + road) / 2.0);
    assert_close!(kept.ptq, (0.9 + road) / 2.0);
    // TQ: track [P1, P2]: AQ = (1/2 + 1/2)/2 = 0.5, IS = 1 - 1/1 = 0 -> 0;
    // track [P1, P1]: AQ = 2^2/2/2 = 1, IS = 1 -> 1.
    assert_close!(switched.tq, 0.0);
    assert_close!(kept.tq, 1.0);
    // S_assoc: tube A 40 pts. Switched: P1 20, P2 16:
    // (20*20/40 + 16*16/40) / 40 = 0.41. Kept: P1 36: 36*36/40/40 = 0.81.
    assert_close!(switched.s_assoc, 0.41);
    assert_close!(kept.s_assoc, 0.81);
    assert!(switched.lstq < kept.lstq);

    // A lost track: car A (20) predicted car 1, then road twice. Track
    // [P1, none, none]: AQ = 1^2/(3 + 0)/3 = 1/9; switches: P1 -> none and
    // none -> none (a step after "none" always counts) = 2, IS = 1 - 2/2 = 0.
    let mut frames = vec![(Vec::new(), Vec::new()); 3];
    for (i, f) in frames.iter_mut().enumerate() {
        pts(f, 20, (CAR, 1), if i == 0 { (CAR, 1) } else { (ROAD, 0) });
        pts(f, 20, (ROAD, 0), (ROAD, 0));
    }
    let lost = evaluate(NU, Some(1), frames.clone()).unwrap();
    assert_close!(lost.tq, 0.0);
    // Lost one frame later, [P1, P1, none]: AQ = 2^2/(3 + 0)/3 = 4/9, IS =
    // 1 - 1/2 -> TQ = sqrt(4/9 / 2).
    frames[1].1[..20].fill(pack(CAR, 1));
    let late = evaluate(NU, Some(1), frames).unwrap();
    assert_close!(late.tq, (4.0f64 / 9.0 / 2.0).sqrt());
}

#[test]
fn ignore_points_are_ignored() {
    let base = one_frame();
    let mut with = base.clone();
    // Ground-truth ignore points predicted as anything: no FP, no IoU cost,
    // no growth of the predicted segments they fall in.
    pts(&mut with, 7, (0, 0), (CAR, 1));
    pts(&mut with, 5, (0, 3), (TERRAIN, 0));
    pts(&mut with, 40, (0, 0), (CAR, 9));
    let a = evaluate(NU, Some(1), [base.clone()]).unwrap();
    let b = evaluate(NU, Some(1), [with]).unwrap();
    assert_eq!(a.to_json(), b.to_json());
    // Predicting ignore on a car point is a car FN (IoU 10/21 < 10/20).
    let mut miss = base;
    pts(&mut miss, 1, (CAR, 1), (0, 0));
    let c = evaluate(NU, Some(1), [miss]).unwrap();
    assert_close!(class(&c, "car").iou, 10.0 / 21.0);
}

#[test]
fn min_points_drops_small_segments_as_the_devkit() {
    // gt car (10 pts) predicted road; pred car (12 pts) on road; gt car C
    // (8 pts) predicted perfectly.
    let mut f = (Vec::new(), Vec::new());
    pts(&mut f, 10, (CAR, 1), (ROAD, 0));
    pts(&mut f, 30, (ROAD, 0), (ROAD, 0));
    pts(&mut f, 12, (ROAD, 0), (CAR, 5));
    pts(&mut f, 8, (CAR, 2), (CAR, 6));
    // min 15 (nuScenes default): the unmatched 10- and 12-point segments are
    // neither FN nor FP; the 8-point match still is a TP.
    let r = evaluate(NU, None, [f.clone()]).unwrap();
    assert_eq!(r.min_points, 15);
    let car = class(&r, "car");
    assert_eq!((car.tp, car.fp, car.fn_), (1, 0, 0));
    // Tracking counts segments of *more than* min points: none here.
    assert!(r.tq.is_nan() && r.s_assoc.is_nan());
    // min 10: FN 1 (10 >= 10), FP 1 (12); tracks need > 10: only none of
    // the gt cars (10, 8) -> still no tracks.
    let r = evaluate(NU, Some(10), [f.clone()]).unwrap();
    let car = class(&r, "car");
    assert_eq!((car.tp, car.fp, car.fn_), (1, 1, 1));
    assert!(r.tq.is_nan());
    // min 9: the 10-point car is a track, unmatched -> TQ 0, S_assoc 0.
    let r = evaluate(NU, Some(9), [f]).unwrap();
    assert_close!(r.tq, 0.0);
    assert_close!(r.s_assoc, 0.0);
}

#[test]
fn stuff_instances_are_ignored_for_nuscenes_but_not_semantickitti() {
    let mut f = (Vec::new(), Vec::new());
    pts(&mut f, 20, (ROAD, 0), (ROAD, 1));
    pts(&mut f, 20, (ROAD, 0), (ROAD, 2));
    let r = evaluate(NU, Some(1), [f]).unwrap();
    assert_close!(class(&r, "driveable_surface").pq, 1.0);
    // SemanticKITTI road (raw 40): instances split the prediction: two
    // segments of IoU 0.5 -> no TP (IoU must exceed 0.5).
    let mut k = (Vec::new(), Vec::new());
    pts(&mut k, 20, (40, 0), (40, 1));
    pts(&mut k, 20, (40, 0), (40, 2));
    let r = evaluate(ClassSet::SemanticKitti, Some(1), [k]).unwrap();
    let road = class(&r, "road");
    assert_eq!((road.tp, road.fp, road.fn_), (0, 2, 1));
}

#[test]
fn semantickitti_learning_map_on_both_sides_and_bad_ids_named() {
    // moving-car (252) vs car (10), lane-marking (60) vs road (40).
    let mut f = (Vec::new(), Vec::new());
    pts(&mut f, 60, (252, 7), (10, 3));
    pts(&mut f, 60, (60, 0), (40, 0));
    let r = evaluate(ClassSet::SemanticKitti, None, [f.clone()]).unwrap();
    assert_close!(class(&r, "car").pq, 1.0);
    assert_close!(class(&r, "road").iou, 1.0);
    f.1[3] = pack(7, 0);
    let e = evaluate(ClassSet::SemanticKitti, None, [f]).unwrap_err();
    assert!(
        e.contains("prediction of frame 0") && e.contains("point 3"),
        "{e}"
    );
    assert!(e.contains("semantic id 7"), "{e}");
    let mut n = (Vec::new(), Vec::new());
    pts(&mut n, 3, (17, 0), (4, 0));
    let e = evaluate(NU, None, [n]).unwrap_err();
    assert!(
        e.contains("ground truth of frame 0") && e.contains("17"),
        "{e}"
    );
}

#[test]
fn perfect_prediction_scores_one_on_every_present_class() {
    let frames = two_frames(1);
    let gt: Vec<_> = frames.iter().map(|f| (f.0.clone(), f.0.clone())).collect();
    let r = evaluate(NU, Some(1), gt).unwrap();
    for c in r.per_class.iter().filter(|c| c.tp > 0) {
        assert_close!(c.pq, 1.0);
        assert_close!(c.iou, 1.0);
        assert_close!(c.ptq, 1.0);
    }
    for v in [r.ptq, r.sptq, r.tq, r.s_assoc] {
        assert_close!(v, 1.0);
    }
    // The devkit's class means count absent classes as 0: 2 of 16 present.
    assert_close!(r.pq, 2.0 / 16.0);
    assert_close!(r.miou, 2.0 / 16.0);
}

#[test]
fn kitti_ground_truth_mapped_to_nuscenes_averages_over_the_reachable_classes() {
    use fourd_harness::metrics::classes::{map_labels, reachable};
    let kitti = ClassSet::SemanticKitti;
    let gt: Vec<Vec<u32>> = kitti_frames()
        .iter()
        .map(|g| map_labels(kitti, NU, g, "gt").unwrap())
        .collect();
    let reach = reachable(kitti, NU).unwrap();
    let mut ev = Evaluator::with_default_min_points(NU).evaluate_only(&reach);
    for g in &gt {
        ev.add_frame(g, g).unwrap();
    }
    let r = ev.report();
    // A perfect prediction scores 1 on the classes these frames hold and
    // 0 on the reachable classes they lack; the four unreachable ones do
    // not count.
    let present = r.per_class.iter().filter(|c| c.tp > 0).count();
    assert!(present >= 5, "{present} classes present");
    assert_close!(r.miou, present as f64 / reach.len() as f64);
    assert_close!(r.pq, present as f64 / reach.len() as f64);
    let all = evaluate(NU, None, gt.iter().map(|g| (g, g))).unwrap();
    assert_close!(all.miou, present as f64 / 16.0);
    // Evaluators averaging over different classes do not merge.
    let mut plain = Evaluator::with_default_min_points(NU);
    assert!(plain.merge(&ev).is_err());
}

fn kitti_frames() -> Vec<Vec<u32>> {
    (0..3)
        .map(|i| {
            read_labels(&data_dir().join(format!("semantickitti/sequences/00/labels/{i:06}.label")))
                .unwrap()
        })
        .collect()
}

/// A deterministic corruption of the real labels: an ID switch of car 212
/// in frame 1, car 213 merged into 211 in frame 2, car 210 lost (road) in
/// frames 1 and 2, every 11th point to
/// road, every 13th to unlabeled, a stray car instance on vegetation.
fn corrupt(frames: &[Vec<u32>]) -> Vec<Vec<u32>> {
    frames
        .iter()
        .enumerate()
        .map(|(f, labels)| {
            labels
                .iter()
                .enumerate()
                .map(|(i, &l)| {
                    let (s, inst) = (l & 0xFFFF, l >> 16);
                    match () {
                        _ if f == 1 && inst == 212 => pack(10, 300),
                        _ if f == 2 && inst == 213 => pack(10, 211),
                        _ if f >= 1 && inst == 210 => pack(40, 0),
                        _ if i % 11 == 0 => pack(40, 0),
                        _ if i % 13 == 0 => 0,
                        _ if s == 70 && i % 5 < 2 => pack(10, 400 + f as u16),
                        _ => l,
                    }
                })
                .collect()
        })
        .collect()
}

#[test]
fn real_semantickitti_labels_vs_themselves_and_a_corrupted_copy() {
    let gt = kitti_frames();
    let set = ClassSet::SemanticKitti;
    let same = evaluate(set, None, gt.iter().map(|g| (g, g))).unwrap();
    // 12 of the 19 classes occur in these frames: each is perfect; the
    // devkit means count the other 7 as 0.
    let present: Vec<_> = same.per_class.iter().filter(|c| c.tp > 0).collect();
    assert_eq!(present.len(), 12);
    for c in &present {
        assert!(
            close(c.pq, 1.0) && close(c.iou, 1.0) && close(c.ptq, 1.0),
            "{c:?}"
        );
    }
    assert_close!(same.pq, 12.0 / 19.0);
    assert_close!(same.miou, 12.0 / 19.0);
    for v in [same.ptq, same.sptq, same.tq, same.s_assoc] {
        assert_close!(v, 1.0);
    }

    let pred = corrupt(&gt);
    let r = evaluate(set, None, gt.iter().zip(&pred)).unwrap();
    let b = brute::evaluate(&gt, &pred, 50);
    for k in fourd_harness::metrics::METRIC_KEYS {
        let (ours, theirs) = (r.get(k).unwrap(), b[k]);
        assert!(
            ours < same.get(k).unwrap(),
            "{k}: {ours} not below the perfect score"
        );
        assert!(
            (ours - theirs).abs() < 1e-9,
            "{k}: {ours} vs brute force {theirs}"
        );
    }
    for (i, c) in r.per_class.iter().enumerate() {
        let k = &b.per_class[i];
        for (ours, theirs) in [(c.pq, k[0]), (c.sq, k[1]), (c.rq, k[2]), (c.iou, k[3])] {
            assert!(
                (ours - theirs).abs() < 1e-9,
                "{}: {ours} vs {theirs}",
                c.name
            );
        }
        assert!(
            (c.ptq - k[4]).abs() < 1e-9 && (c.sptq - k[5]).abs() < 1e-9,
            "{}",
            c.name
        );
    }
    // A consistent permutation of predicted instance ids changes nothing.
    let permuted: Vec<Vec<u32>> = pred
        .iter()
        .map(|f| {
            f.iter()
                .map(|&l| match l >> 16 {
                    0 => l,
                    i => (l & 0xFFFF) | (1 + ((i - 1) * 7 + 3) % 65535) << 16,
                })
                .collect()
        })
        .collect();
    let p = evaluate(set, None, gt.iter().zip(&permuted)).unwrap();
    assert_eq!(p.to_json(), r.to_json());
}

/// Random small labels: classes {0, car, bus, road, sidewalk}, instances
/// 0..4, predictions a noisy copy.
fn random_frame(seed: u64, n: usize) -> (Vec<u32>, Vec<u32>) {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    let classes = [0u16, CAR, 3, ROAD, SIDEWALK];
    let mut f = (Vec::new(), Vec::new());
    for _ in 0..n {
        let g = pack(classes[(next() % 5) as usize], (next() % 4) as u16);
        let p = if next() % 3 == 0 {
            pack(classes[(next() % 5) as usize], (next() % 4) as u16)
        } else {
            g
        };
        f.0.push(g);
        f.1.push(p);
    }
    f
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    #[test]
    fn merged_shards_equal_one_pass(
        seqs in prop::collection::vec((1usize..5, any::<u64>()), 1..6),
        cuts in prop::collection::vec(any::<usize>(), 0..3),
        min_points in 0usize..4,
    ) {
        let data: Vec<Vec<(Vec<u32>, Vec<u32>)>> = seqs
            .iter()
            .map(|&(frames, seed)| {
                (0..frames).map(|f| random_frame(seed ^ (f as u64 * 977), 40)).collect()
            })
            .collect();
        let run = |range: std::ops::Range<usize>| {
            let mut ev = Evaluator::new(NU, min_points);
            for seq in &data[range] {
                ev.start_sequence();
                for (g, p) in seq {
                    ev.add_frame(g, p).unwrap();
                }
            }
            ev
        };
        let one = run(0..data.len()).report().to_json();
        // Shards of all but the last sequence, merged forwards and
        // backwards; the last sequence is then added to the merged result
        // (a merge ends the open sequences, no stale tracking state).
        let head = data.len() - 1;
        let mut bounds: Vec<usize> = cuts.iter().map(|c| c % (head + 1)).collect();
        bounds.extend([0, head]);
        bounds.sort();
        let mut shards: Vec<Evaluator> = bounds.windows(2).map(|w| run(w[0]..w[1])).collect();
        // Merge into the first (and the last) shard itself, whose own
        // sequence is still open; an empty shard at the end too.
        let empty = Evaluator::new(NU, min_points);
        let mut fwd = shards[0].clone();
        for s in shards[1..].iter().chain([&empty]) {
            fwd.merge(s).unwrap();
        }
        let mut back = shards.pop().unwrap();
        for s in shards.iter().rev().chain([&empty]) {
            back.merge(s).unwrap();
        }
        for ev in [&mut fwd, &mut back] {
            for (g, p) in &data[head] {
                ev.add_frame(g, p).unwrap();
            }
        }
        prop_assert_eq!(&fwd.report().to_json(), &one);
        prop_assert_eq!(&back.report().to_json(), &one);
    }
}

#[test]
fn report_json_round_trips_and_merge_checks_settings() {
    let r = evaluate(NU, Some(1), two_frames(2)).unwrap();
    let j = r.to_json();
    for k in fourd_harness::metrics::METRIC_KEYS {
        assert!(j[k].is_number(), "{k}");
    }
    let back = MetricsReport::from_json(&j, "test").unwrap();
    assert_eq!(back.to_json(), j);
    assert!(r.table().contains("driveable_surface"));
    let mut a = Evaluator::new(NU, 1);
    let e = a.merge(&Evaluator::new(NU, 2)).unwrap_err();
    assert!(e.contains("min points"), "{e}");
}
