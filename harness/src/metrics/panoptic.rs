//! PQ, SQ, RQ, PQ-dagger and mIoU as the nuScenes panoptic devkit computes
//! them (`panoptic_seg_evaluator.PanopticEval`, the SemanticKITTI API's
//! `eval_np.PanopticEval`; `evaluate.py` for PQ-dagger).
//!
//! Per frame and class `c` (points whose ground truth is ignore dropped
//! first): a ground-truth and a predicted segment of class `c` with
//! `IoU > 0.5` are a true positive (TP, its IoU summed); an unmatched
//! ground-truth segment of at least `min_points` points is a false negative
//! (FN), an unmatched predicted one of at least `min_points` a false
//! positive (FP); smaller unmatched segments count as neither.
//! `SQ_c = sum IoU / TP`, `RQ_c = TP / (TP + FP/2 + FN/2)`, `PQ_c = SQ_c
//! RQ_c`, each `0` when its denominator is 0 (the devkit's `eps`).
//!
//! IoU comes from the confusion matrix over *all* points with the
//! ground-truth-ignore column zeroed: predicting ignore on a car point is
//! a car FN, predicting car on an ignore point costs nothing. An absent
//! class has IoU 0.
//!
//! Means run over every class `1..=C` (only ignore is excluded), absent
//! classes counting 0, as the devkit's `include` mean does. PQ-dagger is
//! the mean of thing PQs and stuff IoUs over all classes. When the ground
//! truth comes from another dataset's labels mapped into `set`
//! ([`super::classes::map_labels`]), the means run over the classes the map
//! reaches ([`PanopticAcc::evaluate_only`]): a class no ground-truth point
//! can carry would count 0 whatever the model does.
//!
//! Merging adds counts; no sequence state.

use fourd_core::config::ClassSet;

use super::classes::{is_thing, segment_class};
use super::frame::{Fixed, FrameStats};

/// The devkit's `eps` guard: `x / max(d, eps)` is 0 for `x = d = 0`.
pub(crate) fn ratio(x: f64, d: f64) -> f64 {
    x / d.max(1e-15)
}

/// Accumulator of the single-frame panoptic metrics.
#[derive(Clone, Debug, PartialEq)]
pub struct PanopticAcc {
    set: ClassSet,
    min_points: u64,
    /// `confusion[pred * (C + 1) + gt]`.
    confusion: Vec<u64>,
    tp: Vec<u64>,
    fp: Vec<u64>,
    fn_: Vec<u64>,
    iou: Vec<Fixed>,
    /// Whether class id `c` enters the means (`evaluated[0]`, ignore, never).
    evaluated: Vec<bool>,
}

/// Per-class panoptic results.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PanopticClass {
    /// PQ.
    pub pq: f64,
    /// SQ.
    pub sq: f64,
    /// RQ.
    pub rq: f64,
    /// Semantic IoU.
    pub iou: f64,
    /// True positives.
    pub tp: u64,
    /// False positives.
    pub fp: u64,
    /// False negatives.
    pub fn_: u64,
    /// Summed IoU of the true positives.
    pub tp_iou: f64,
}

impl PanopticAcc {
    /// An empty accumulator.
    pub fn new(set: ClassSet, min_points: usize) -> Self {
        let n = set.classes() + 1;
        PanopticAcc {
            set,
            min_points: min_points as u64,
            confusion: vec![0; n * n],
            tp: vec![0; n],
            fp: vec![0; n],
            fn_: vec![0; n],
            iou: vec![Fixed::default(); n],
            evaluated: (0..n).map(|c| c != 0).collect(),
        }
    }

    /// Restricts the means to class ids `ids` (ids outside `1..=C` are
    /// ignored); per-class results stay available for every class.
    pub fn evaluate_only(&mut self, ids: &[u16]) {
        for (c, e) in self.evaluated.iter_mut().enumerate() {
            *e = c != 0 && ids.contains(&(c as u16));
        }
    }

    /// Whether class id `c` enters the means.
    pub fn is_evaluated(&self, c: usize) -> bool {
        self.evaluated.get(c).copied().unwrap_or(false)
    }

    /// Adds one frame.
    pub fn add_frame(&mut self, f: &FrameStats) {
        for (a, b) in self.confusion.iter_mut().zip(&f.confusion) {
            *a += b;
        }
        let mut matched_gt = std::collections::HashSet::new();
        let mut matched_pred = std::collections::HashSet::new();
        for m in &f.matches {
            let c = segment_class(m.gt) as usize;
            self.tp[c] += 1;
            self.iou[c].add_f64(m.iou);
            matched_gt.insert(m.gt);
            matched_pred.insert(m.pred);
        }
        for (&g, &n) in &f.gt {
            if n >= self.min_points && !matched_gt.contains(&g) {
                self.fn_[segment_class(g) as usize] += 1;
            }
        }
        for (&p, &n) in &f.pred {
            let c = segment_class(p) as usize;
            // Predicted void segments (class 0) are not a class of their own.
            if c != 0 && n >= self.min_points && !matched_pred.contains(&p) {
                self.fp[c] += 1;
            }
        }
    }

    /// Adds another accumulator's counts.
    pub fn merge(&mut self, o: &PanopticAcc) {
        for (a, b) in self.confusion.iter_mut().zip(&o.confusion) {
            *a += b;
        }
        for c in 0..self.tp.len() {
            self.tp[c] += o.tp[c];
            self.fp[c] += o.fp[c];
            self.fn_[c] += o.fn_[c];
            self.iou[c].add(o.iou[c]);
        }
    }

    /// Semantic IoU of class id `c`: TP / (TP + FP + FN) from the confusion
    /// matrix with the ground-truth-ignore column zeroed.
    pub fn class_iou(&self, c: usize) -> f64 {
        let n = self.tp.len();
        let at = |p: usize, g: usize| if g == 0 { 0 } else { self.confusion[p * n + g] };
        let tp = at(c, c);
        let fp: u64 = (0..n).map(|g| at(c, g)).sum::<u64>() - tp;
        let fn_: u64 = (0..n).map(|p| at(p, c)).sum::<u64>() - tp;
        ratio(tp as f64, (tp + fp + fn_) as f64)
    }

    /// Results of class id `c` (`1..=C`).
    pub fn class(&self, c: usize) -> PanopticClass {
        let (tp, fp, fn_) = (self.tp[c], self.fp[c], self.fn_[c]);
        let tp_iou = self.iou[c].get();
        let sq = ratio(tp_iou, tp as f64);
        let rq = ratio(tp as f64, tp as f64 + 0.5 * fp as f64 + 0.5 * fn_ as f64);
        PanopticClass {
            pq: sq * rq,
            sq,
            rq,
            iou: self.class_iou(c),
            tp,
            fp,
            fn_,
            tp_iou,
        }
    }

    /// Mean of `f(class)` over the evaluated classes (all of `1..=C` unless
    /// [`PanopticAcc::evaluate_only`] said otherwise).
    fn mean(&self, f: impl Fn(usize, &PanopticClass) -> f64) -> f64 {
        let ids = (1..=self.set.classes()).filter(|&i| self.evaluated[i]);
        let (sum, n) = ids.fold((0.0, 0usize), |(s, n), i| (s + f(i, &self.class(i)), n + 1));
        ratio(sum, n as f64)
    }

    /// Mean PQ.
    pub fn pq(&self) -> f64 {
        self.mean(|_, k| k.pq)
    }

    /// Mean SQ.
    pub fn sq(&self) -> f64 {
        self.mean(|_, k| k.sq)
    }

    /// Mean RQ.
    pub fn rq(&self) -> f64 {
        self.mean(|_, k| k.rq)
    }

    /// mIoU (also LSTQ's S_cls).
    pub fn miou(&self) -> f64 {
        self.mean(|_, k| k.iou)
    }

    /// PQ-dagger: PQ for things, IoU for stuff, averaged.
    pub fn pq_dagger(&self) -> f64 {
        let set = self.set;
        self.mean(|i, k| if is_thing(set, i as u16) { k.pq } else { k.iou })
    }
}
