//! The evaluation class sets of the two devkits, and how a packed `.label`
//! value becomes a devkit class id and segment id.
//!
//! Class ids are the devkits' "learning" / challenge ids: `0` is ignore,
//! `1..=C` the evaluated classes, things first (`1..=T`), so model class
//! `c` (0-based, [`ClassSet`]) is id `c + 1`.
//!
//! - **SemanticKITTI** (19 classes, 8 things): `.label` files hold *raw*
//!   ids (10 car, 40 road, 252 moving-car, ...), as the official evaluators
//!   expect; the `learning_map` of the SemanticKITTI API's
//!   `config/semantic-kitti.yaml` maps them to 0..=19 on both sides (moving
//!   classes merge into their static ones; outlier, other-structure,
//!   other-object to 0). A raw id missing from the map is an error rather
//!   than a silent 0. Instance ids are used as given, for stuff too, as
//!   `evaluate_panoptic.py` does.
//! - **nuScenes** (16 classes, 10 things): the low 16 bits hold the panoptic
//!   challenge class id 0..=16 directly (0 = void / ignore; 1 barrier ...
//!   10 truck things; 11 driveable_surface ... 16 vegetation stuff), the
//!   instance index the high 16. The devkit's files store `class * 1000 +
//!   instance` with instance 0 for every stuff (and void) point; here the
//!   instance of a stuff or void point is ignored (taken as 0), which is
//!   what the devkit evaluates for a well-formed file.
//!
//! Segment ids follow the nuScenes devkit, which evaluates the whole
//! panoptic value `class * 1000 + instance`, plus one: here
//! `((class << 16) | instance) + 1`, the same partition of points. Ids are
//! therefore never 0, carry their class, and the void prediction (class 0,
//! instance 0) is id 1, the devkit's "no match" marker in PAT.

use fourd_core::config::ClassSet;

/// SemanticKITTI raw id -> nuScenes panoptic class id (0: not evaluated),
/// for scoring a nuScenes-class model on SemanticKITTI ground truth. Our
/// choice, by the two datasets' class definitions: a class maps where the
/// nuScenes definition contains it (KITTI's road, parking and lane marking
/// are nuScenes driveable surface; building, fence, other-structure, pole
/// and traffic sign are nuScenes manmade; trunk is vegetation; a bicyclist
/// or motorcyclist is inside its cycle's nuScenes box, so it takes the
/// cycle's class). KITTI's on-rails, other-vehicle (a mix of trailers,
/// vans and trams) and other-object have no one nuScenes class and become
/// ignore. nuScenes barrier, construction vehicle, traffic cone and
/// trailer have no KITTI class: no ground-truth point carries them.
const KITTI_TO_NUSCENES: [(u16, u16); 34] = [
    (0, 0),
    (1, 0),
    (10, 4),
    (11, 2),
    (13, 3),
    (15, 6),
    (16, 0),
    (18, 10),
    (20, 0),
    (30, 7),
    (31, 2),
    (32, 6),
    (40, 11),
    (44, 11),
    (48, 13),
    (49, 12),
    (50, 15),
    (51, 15),
    (52, 15),
    (60, 11),
    (70, 16),
    (71, 16),
    (72, 14),
    (80, 15),
    (81, 15),
    (99, 0),
    (252, 4),
    (253, 2),
    (254, 7),
    (255, 6),
    (256, 0),
    (257, 3),
    (258, 10),
    (259, 0),
];

/// The table mapping `from`'s file semantic values to `to`'s class ids,
/// where fourd has one (SemanticKITTI -> nuScenes).
fn cross_map(from: ClassSet, to: ClassSet) -> Option<&'static [(u16, u16)]> {
    match (from, to) {
        (ClassSet::SemanticKitti, ClassSet::NuScenes) => Some(&KITTI_TO_NUSCENES),
        _ => None,
    }
}

/// The class ids of `to` that labels of `from` can carry through
/// [`map_labels`] (`to`'s every class when `from == to`); `None` when fourd
/// has no map between them.
pub fn reachable(from: ClassSet, to: ClassSet) -> Option<Vec<u16>> {
    if from == to {
        return Some((1..=to.classes() as u16).collect());
    }
    let mut ids: Vec<u16> = cross_map(from, to)?
        .iter()
        .map(|&(_, c)| c)
        .filter(|&c| c != 0)
        .collect();
    ids.sort_unstable();
    ids.dedup();
    Some(ids)
}

/// Packed labels of `from` rewritten as labels of `to` (class by
/// [`reachable`]'s map, instance kept for things, 0 for stuff and ignore);
/// `what` names the labels in errors. Errors when fourd has no map or a
/// value is not one of `from`'s.
pub fn map_labels(
    from: ClassSet,
    to: ClassSet,
    labels: &[u32],
    what: &str,
) -> Result<Vec<u32>, String> {
    if from == to {
        return Ok(labels.to_vec());
    }
    let map = cross_map(from, to).ok_or_else(|| {
        format!(
            "{what}: no class map from {} to {}",
            dataset_name(from),
            dataset_name(to)
        )
    })?;
    labels
        .iter()
        .enumerate()
        .map(|(i, &l)| {
            let s = crate::labels::semantic(l);
            let &(_, c) = map.iter().find(|(raw, _)| *raw == s).ok_or_else(|| {
                format!(
                    "{what}: point {i} has semantic id {s}, not one of {}'s",
                    dataset_name(from)
                )
            })?;
            let inst = if is_thing(to, c) {
                crate::labels::instance(l)
            } else {
                0
            };
            file_label(to, c, inst).ok_or_else(|| format!("{what}: class {c} has no file value"))
        })
        .collect()
}

/// SemanticKITTI `learning_map` (raw id, learning id).
const KITTI_LEARNING_MAP: [(u16, u16); 34] = [
    (0, 0),
    (1, 0),
    (10, 1),
    (11, 2),
    (13, 5),
    (15, 3),
    (16, 5),
    (18, 4),
    (20, 5),
    (30, 6),
    (31, 7),
    (32, 8),
    (40, 9),
    (44, 10),
    (48, 11),
    (49, 12),
    (50, 13),
    (51, 14),
    (52, 0),
    (60, 9),
    (70, 15),
    (71, 16),
    (72, 17),
    (80, 18),
    (81, 19),
    (99, 0),
    (252, 1),
    (253, 7),
    (254, 6),
    (255, 8),
    (256, 5),
    (257, 5),
    (258, 4),
    (259, 5),
];

/// SemanticKITTI `learning_map_inv`: learning id -> raw id.
const KITTI_LEARNING_MAP_INV: [u16; 20] = [
    0, 10, 11, 15, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51, 70, 71, 72, 80, 81,
];

/// A dataset by its CLI name (`semantickitti` or `nuscenes`).
pub fn dataset_by_name(name: &str) -> Result<ClassSet, String> {
    match name.to_ascii_lowercase().as_str() {
        "semantickitti" | "semantic-kitti" | "kitti" => Ok(ClassSet::SemanticKitti),
        "nuscenes" => Ok(ClassSet::NuScenes),
        _ => Err(format!(
            "unknown dataset {name:?}: use semantickitti or nuscenes"
        )),
    }
}

/// The CLI / report name of a dataset.
pub const fn dataset_name(set: ClassSet) -> &'static str {
    match set {
        ClassSet::SemanticKitti => "semantickitti",
        ClassSet::NuScenes => "nuscenes",
    }
}

/// The devkit's default minimum points of a segment: 15 for nuScenes
/// (`evaluate.py --min_inst_points`), 50 for SemanticKITTI
/// (`evaluate_panoptic.py --min_inst_points`).
pub const fn default_min_points(set: ClassSet) -> usize {
    match set {
        ClassSet::NuScenes => 15,
        ClassSet::SemanticKitti => 50,
    }
}

/// Number of evaluated classes `C` (ids `1..=C`).
pub const fn num_classes(set: ClassSet) -> usize {
    set.classes()
}

/// Whether class id `id` is a thing (`1..=T`).
pub const fn is_thing(set: ClassSet, id: u16) -> bool {
    id >= 1 && (id as usize) <= set.things()
}

/// The devkit name of class id `id` (`0` is "ignore").
pub fn class_name(set: ClassSet, id: u16) -> &'static str {
    if id == 0 {
        return "ignore";
    }
    set.name(id as usize - 1).unwrap_or("?")
}

/// The class id of a file's semantic value, `None` when the dataset has
/// no such value.
pub fn class_id(set: ClassSet, semantic: u16) -> Option<u16> {
    match set {
        ClassSet::SemanticKitti => KITTI_LEARNING_MAP
            .iter()
            .find(|(raw, _)| *raw == semantic)
            .map(|&(_, l)| l),
        ClassSet::NuScenes => (semantic as usize <= set.classes()).then_some(semantic),
    }
}

/// The file semantic value of class id `id` (SemanticKITTI:
/// `learning_map_inv`; nuScenes: the id itself), for writing predictions.
pub fn file_semantic(set: ClassSet, id: u16) -> Option<u16> {
    match set {
        ClassSet::SemanticKitti => KITTI_LEARNING_MAP_INV.get(id as usize).copied(),
        ClassSet::NuScenes => (id as usize <= set.classes()).then_some(id),
    }
}

/// The packed `.label` value for a point of class id `id` with `instance`.
pub fn file_label(set: ClassSet, id: u16, instance: u16) -> Option<u32> {
    file_semantic(set, id).map(|s| crate::labels::pack(s, instance))
}

/// The class of a segment id.
pub const fn segment_class(segment: u64) -> u16 {
    ((segment - 1) >> 16) as u16
}

/// The segment id of a point of class `id` with `instance`.
pub const fn segment_id(id: u16, instance: u16) -> u64 {
    (((id as u64) << 16) | instance as u64) + 1
}

/// Decodes packed labels into `(class id, segment id)` per point; `what`
/// names the labels in errors (a file name, "gt", ...).
pub fn decode(set: ClassSet, labels: &[u32], what: &str) -> Result<Vec<(u16, u64)>, String> {
    let mut table = vec![u16::MAX; 1 << 16];
    for (s, t) in table.iter_mut().enumerate() {
        if let Some(c) = class_id(set, s as u16) {
            *t = c;
        }
    }
    let stuff_instance_ignored = matches!(set, ClassSet::NuScenes);
    labels
        .iter()
        .enumerate()
        .map(|(i, &l)| {
            let (s, inst) = (crate::labels::semantic(l), crate::labels::instance(l));
            let c = table[s as usize];
            if c == u16::MAX {
                return Err(format!(
                    "{what}: point {i} has semantic id {s}, {}",
                    match set {
                        ClassSet::SemanticKitti =>
                            "not a raw SemanticKITTI id (semantic-kitti.yaml learning_map; \
                             write raw ids such as 10 car, 40 road, mapping learning ids \
                             back with learning_map_inv)",
                        ClassSet::NuScenes => "not a nuScenes panoptic class id (0 ignore, 1..=16)",
                    }
                ));
            }
            let inst = if stuff_instance_ignored && !is_thing(set, c) {
                0
            } else {
                inst
            };
            Ok((c, segment_id(c, inst)))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labels::pack;

    const K: ClassSet = ClassSet::SemanticKitti;
    const N: ClassSet = ClassSet::NuScenes;

    #[test]
    fn every_raw_kitti_id_has_a_nuscenes_class() {
        let raw = |t: &[(u16, u16)]| t.iter().map(|&(r, _)| r).collect::<Vec<_>>();
        assert_eq!(raw(&KITTI_TO_NUSCENES), raw(&KITTI_LEARNING_MAP));
    }

    #[test]
    fn kitti_labels_become_nuscenes_labels() {
        let kitti = [
            pack(10, 7),
            pack(252, 7),
            pack(40, 3),
            pack(20, 9),
            pack(71, 2),
        ];
        let nu = map_labels(K, N, &kitti, "t").unwrap();
        // car keeps its instance (static and moving alike); road is stuff
        // (instance 0); other-vehicle is ignore; trunk is vegetation.
        assert_eq!(
            nu,
            [pack(4, 7), pack(4, 7), pack(11, 0), pack(0, 0), pack(16, 0)]
        );
        let err = map_labels(K, N, &[pack(10, 1), pack(12, 0)], "gt.label").unwrap_err();
        assert!(
            err.contains("gt.label: point 1 has semantic id 12"),
            "{err}"
        );
        assert!(map_labels(N, K, &[pack(4, 0)], "x")
            .unwrap_err()
            .contains("no class map"));
    }

    #[test]
    fn four_nuscenes_classes_are_out_of_kittis_reach() {
        let ids = reachable(K, N).unwrap();
        assert_eq!(ids.len(), 12);
        for name in ["barrier", "construction_vehicle", "traffic_cone", "trailer"] {
            let id = (1..=16u16).find(|&c| class_name(N, c) == name).unwrap();
            assert!(!ids.contains(&id), "{name}");
        }
        assert_eq!(reachable(N, N).unwrap().len(), 16);
        assert!(reachable(N, K).is_none());
    }
}
