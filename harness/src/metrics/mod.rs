//! The task metrics exactly as the nuScenes panoptic devkit
//! (`nuscenes/eval/panoptic/`) defines them: PQ, SQ, RQ, PQ-dagger, mIoU
//! ([`panoptic`]), PTQ and sPTQ ([`tracking`]), PAT with TQ ([`pat`]),
//! LSTQ with S_assoc and S_cls ([`lstq`]), per class and averaged as the
//! devkit averages; SemanticKITTI and nuScenes class sets in [`classes`].
//!
//! Input is packed `.label` values (see [`crate::labels`]), one frame at a
//! time, sequence by sequence. Each metric family has an accumulator with
//! `add_frame`, `start_sequence` and `merge`; [`Evaluator`] drives all four.
//!
//! **Merging**: counts merge by addition, and every real-valued sum is kept
//! in fixed point ([`frame::Fixed`]), so merged shards give the same bits
//! as one pass over the same frames, in any merge order. Tracking state
//! (the previous frame, the open sequence's tubes and tracks) does not
//! cross a merge: merging ends both sides' open sequences, so shards must
//! split at sequence boundaries; a sequence split across two shards counts
//! as two sequences.
//!
//! Deviations from the Python, all below printing precision: IoUs are
//! summed in `f64` (the tracking evaluator uses float32), and the IoU > 0.5
//! test is done exactly in integers (the same test for unions below 2^24
//! points).

pub mod classes;
pub mod folders;
pub mod frame;
pub mod id_keeping;
pub mod lstq;
pub mod panoptic;
pub mod pat;
pub mod report;
pub mod tracking;

use fourd_core::config::ClassSet;

pub use classes::{dataset_by_name, dataset_name, default_min_points};
pub use folders::evaluate_dirs;
pub use id_keeping::{id_keeping, IdKeeping};
pub use report::{ClassMetrics, MetricsReport, CLASS_KEYS, METRIC_KEYS};

use frame::FrameStats;
use lstq::LstqAcc;
use panoptic::PanopticAcc;
use pat::PatAcc;
use tracking::PtqAcc;

/// All metric families over any number of sequences.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluator {
    set: ClassSet,
    min_points: usize,
    panoptic: PanopticAcc,
    ptq: PtqAcc,
    lstq: LstqAcc,
    pat: PatAcc,
    frames: u64,
    sequences: u64,
    /// Whether a sequence is open (has frames not yet ended).
    open: bool,
}

impl Evaluator {
    /// An evaluator for `set` counting segments of at least (PQ) / more
    /// than (tracking) `min_points` points, as the devkit does.
    pub fn new(set: ClassSet, min_points: usize) -> Self {
        Evaluator {
            set,
            min_points,
            panoptic: PanopticAcc::new(set, min_points),
            ptq: PtqAcc::new(set),
            lstq: LstqAcc::new(set, min_points),
            pat: PatAcc::new(set, min_points),
            frames: 0,
            sequences: 0,
            open: false,
        }
    }

    /// An evaluator with the devkit's default minimum points.
    pub fn with_default_min_points(set: ClassSet) -> Self {
        Self::new(set, default_min_points(set))
    }

    /// Restricts the class means (PQ, SQ, RQ, PQ-dagger, mIoU and so
    /// S_cls, LSTQ and PAT) to class ids `ids`: for ground truth mapped from
    /// another dataset, the classes its map reaches
    /// ([`classes::reachable`]).
    pub fn evaluate_only(mut self, ids: &[u16]) -> Self {
        self.panoptic.evaluate_only(ids);
        self
    }

    /// The class set.
    pub fn class_set(&self) -> ClassSet {
        self.set
    }

    /// The minimum points.
    pub fn min_points(&self) -> usize {
        self.min_points
    }

    /// Ends the current sequence (if any); the next frame starts a new one.
    pub fn start_sequence(&mut self) {
        self.ptq.start_sequence();
        self.lstq.start_sequence();
        self.pat.start_sequence();
        self.open = false;
    }

    /// Adds the next frame of the current sequence (the first frame opens
    /// one): packed ground-truth and predicted labels, one per point.
    pub fn add_frame(&mut self, gt: &[u32], pred: &[u32]) -> Result<(), String> {
        self.add_frame_named(gt, "ground truth", pred, "prediction")
    }

    /// [`Evaluator::add_frame`] with the names errors use (file names).
    pub fn add_frame_named(
        &mut self,
        gt: &[u32],
        gt_name: &str,
        pred: &[u32],
        pred_name: &str,
    ) -> Result<(), String> {
        if gt.len() != pred.len() {
            return Err(format!(
                "{pred_name}: {} labels, but {gt_name} has {} points",
                pred.len(),
                gt.len()
            ));
        }
        let g = classes::decode(self.set, gt, gt_name)?;
        let p = classes::decode(self.set, pred, pred_name)?;
        let f = FrameStats::new(self.set.classes(), &g, &p);
        self.panoptic.add_frame(&f);
        self.ptq.add_frame(&f);
        self.lstq.add_frame(&f);
        self.pat.add_frame(&f);
        self.frames += 1;
        if !self.open {
            self.open = true;
            self.sequences += 1;
        }
        Ok(())
    }

    /// Adds the results of `other` (another shard). Both sides' open
    /// sequences end. Errors when the class sets or minimum points differ.
    pub fn merge(&mut self, other: &Evaluator) -> Result<(), String> {
        let same_means = (0..=self.set.classes())
            .all(|c| self.panoptic.is_evaluated(c) == other.panoptic.is_evaluated(c));
        if !same_means {
            return Err("cannot merge evaluators that average over different classes".into());
        }
        if other.set != self.set || other.min_points != self.min_points {
            return Err(format!(
                "cannot merge {} / min points {} into {} / min points {}",
                dataset_name(other.set),
                other.min_points,
                dataset_name(self.set),
                self.min_points
            ));
        }
        self.start_sequence();
        self.panoptic.merge(&other.panoptic);
        self.ptq.merge(&other.ptq);
        self.lstq.merge(&other.lstq);
        self.pat.merge(&other.pat);
        self.frames += other.frames;
        self.sequences += other.sequences;
        Ok(())
    }

    /// The metrics of everything added so far (the open sequence included).
    pub fn report(&self) -> MetricsReport {
        let pan = &self.panoptic;
        let (ptq, sptq) = self.ptq.means(pan);
        let (s_assoc, _) = self.lstq.s_assoc();
        let s_cls = pan.miou();
        let (tq, _) = self.pat.tq();
        let pq = pan.pq();
        let per_class = (1..=self.set.classes())
            .map(|c| {
                let k = pan.class(c);
                let (cptq, csptq) = self.ptq.class(pan, c);
                ClassMetrics {
                    name: classes::class_name(self.set, c as u16).to_string(),
                    thing: classes::is_thing(self.set, c as u16),
                    pq: k.pq,
                    sq: k.sq,
                    rq: k.rq,
                    iou: k.iou,
                    ptq: cptq,
                    sptq: csptq,
                    tp: k.tp,
                    fp: k.fp,
                    fn_: k.fn_,
                    id_switches: self.ptq.id_switches(c),
                }
            })
            .collect();
        MetricsReport {
            dataset: dataset_name(self.set).to_string(),
            min_points: self.min_points,
            frames: self.frames,
            sequences: self.sequences,
            pq,
            sq: pan.sq(),
            rq: pan.rq(),
            pq_dagger: pan.pq_dagger(),
            miou: s_cls,
            ptq,
            sptq,
            pat: PatAcc::pat(pq, tq),
            tq,
            lstq: (s_assoc * s_cls).sqrt(),
            s_assoc,
            s_cls,
            per_class,
        }
    }
}

/// Evaluates one sequence of `(ground truth, prediction)` frames of packed
/// labels (`min_points` `None`: the devkit default for `set`).
pub fn evaluate<G, P>(
    set: ClassSet,
    min_points: Option<usize>,
    frames: impl IntoIterator<Item = (G, P)>,
) -> Result<MetricsReport, String>
where
    G: AsRef<[u32]>,
    P: AsRef<[u32]>,
{
    let mut ev = Evaluator::new(set, min_points.unwrap_or(default_min_points(set)));
    for (i, (g, p)) in frames.into_iter().enumerate() {
        ev.add_frame_named(
            g.as_ref(),
            &format!("ground truth of frame {i}"),
            p.as_ref(),
            &format!("prediction of frame {i}"),
        )?;
    }
    Ok(ev.report())
}
