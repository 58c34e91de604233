//! Whether the tracker keeps ids from frame to frame (issue 12's tracking
//! check; not a devkit metric): over each pair of consecutive frames of
//! one sequence, every ground-truth thing instance that has at least
//! `min_points` points and is matched in both frames (a predicted segment
//! of its class with IoU > 0.5, the devkit's test) counts once; it is kept
//! when the two matched predicted segments carry the same instance id.
//! Instances missed in either frame do not count (that is recall, which PQ
//! and LSTQ measure).

use std::collections::HashMap;

use fourd_core::config::ClassSet;

use super::classes::{decode, is_thing, segment_class};
use super::frame::iou_above_half;

/// Kept and counted (instance, frame pair)s.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct IdKeeping {
    /// Pairs whose two matches have the same predicted id.
    pub kept: u64,
    /// Pairs matched in both frames.
    pub pairs: u64,
}

impl IdKeeping {
    /// `kept / pairs` (`None` without pairs).
    pub fn fraction(&self) -> Option<f64> {
        (self.pairs > 0).then(|| self.kept as f64 / self.pairs as f64)
    }
}

/// Ground-truth thing segment -> the predicted segment id it matches.
fn frame_matches(
    set: ClassSet,
    gt: &[u32],
    pred: &[u32],
    min_points: u64,
    k: usize,
) -> Result<HashMap<u64, u64>, String> {
    if gt.len() != pred.len() {
        return Err(format!(
            "frame {k}: {} ground-truth labels but {} predicted",
            gt.len(),
            pred.len()
        ));
    }
    let g = decode(set, gt, &format!("frame {k} ground truth"))?;
    let p = decode(set, pred, &format!("frame {k} predictions"))?;
    let (mut n_gt, mut n_pred, mut cross) = (HashMap::new(), HashMap::new(), HashMap::new());
    for (&(gc, gs), &(pc, ps)) in g.iter().zip(&p) {
        if gc == 0 {
            continue; // ignore points belong to no segment
        }
        *n_pred.entry(ps).or_insert(0u64) += 1;
        if is_thing(set, gc) {
            *n_gt.entry(gs).or_insert(0u64) += 1;
            if pc == gc && is_thing(set, pc) {
                *cross.entry((gs, ps)).or_insert(0u64) += 1;
            }
        }
    }
    let mut out = HashMap::new();
    for (&(gs, ps), &inter) in &cross {
        let (a, b) = (n_gt[&gs], n_pred[&ps]);
        if a >= min_points && segment_class(gs) == segment_class(ps) && iou_above_half(inter, a, b)
        {
            // IoU > 0.5 matches are unique on both sides.
            out.insert(gs, ps);
        }
    }
    Ok(out)
}

/// [`IdKeeping`] of one sequence: `gt[k]` and `pred[k]` are frame `k`'s
/// packed labels in the file encoding of `set` (predictions as
/// [`crate::eval::to_labels`] writes them: instance = track id).
pub fn id_keeping(
    set: ClassSet,
    gt: &[Vec<u32>],
    pred: &[Vec<u32>],
    min_points: usize,
) -> Result<IdKeeping, String> {
    if gt.len() != pred.len() {
        return Err(format!(
            "{} ground-truth frames but {} predicted",
            gt.len(),
            pred.len()
        ));
    }
    let mut acc = IdKeeping::default();
    let mut prev: Option<HashMap<u64, u64>> = None;
    for (k, (g, p)) in gt.iter().zip(pred).enumerate() {
        let cur = frame_matches(set, g, p, min_points as u64, k)?;
        if let Some(before) = &prev {
            for (gs, ps) in &cur {
                if let Some(ps0) = before.get(gs) {
                    acc.pairs += 1;
                    acc.kept += u64::from(ps0 == ps);
                }
            }
        }
        prev = Some(cur);
    }
    Ok(acc)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labels::pack;

    const S: ClassSet = ClassSet::NuScenes;

    #[test]
    fn counts_kept_and_switched_ids_of_matched_instances_only() {
        // Car (class 4) instance 7 and pedestrian (7) instance 9 on three
        // frames; road (11) elsewhere.
        let frame = |car: u16, ped: u16| -> Vec<u32> {
            let mut v = vec![pack(4, car); 20];
            v.extend(vec![pack(7, ped); 20]);
            v.extend(vec![pack(11, 0); 10]);
            v
        };
        let gt = vec![frame(7, 9), frame(7, 9), frame(7, 9)];
        // The car keeps id 1; the pedestrian switches 2 -> 3 -> 3.
        let pred = vec![frame(1, 2), frame(1, 3), frame(1, 3)];
        let r = id_keeping(S, &gt, &pred, 15).unwrap();
        assert_eq!(r, IdKeeping { kept: 3, pairs: 4 });
        assert_eq!(r.fraction(), Some(0.75));
        // Instances below min_points do not count.
        assert_eq!(id_keeping(S, &gt, &pred, 21).unwrap().pairs, 0);
        // A pedestrian predicted as a car is no match: only the car counts.
        let mut wrong = pred.clone();
        for l in wrong[1][20..40].iter_mut() {
            *l = pack(4, 3);
        }
        let r = id_keeping(S, &gt, &wrong, 15).unwrap();
        assert_eq!(r.pairs, 2, "{r:?}");
    }

    #[test]
    fn an_overlap_at_or_below_half_is_no_match() {
        // GT car of 20 points; the predicted car covers 10 of them plus
        // 10 road points: IoU 10 / 30.
        let gt = vec![
            vec![pack(4, 7); 20]
                .into_iter()
                .chain(vec![pack(11, 0); 10])
                .collect::<Vec<_>>();
            2
        ];
        let mut p = vec![pack(4, 1); 10];
        p.extend(vec![pack(11, 0); 10]);
        p.extend(vec![pack(4, 1); 10]);
        let r = id_keeping(S, &gt, &[p.clone(), p], 15).unwrap();
        assert_eq!(r.pairs, 0);
        assert_eq!(r.fraction(), None);
        let e = id_keeping(S, &gt, &gt[..1], 15).unwrap_err();
        assert!(e.contains("2 ground-truth frames but 1"), "{e}");
    }
}
