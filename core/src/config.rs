//! Network configuration: every size of the model (`D`, channel widths,
//! queries, heads, FFN width, image backbone, classes, tracking history,
//! thresholds) and every fixed capacity of the engine (points, voxels per
//! stride, cameras, image size, projections, tracks). The three presets are
//! DESIGN.md's `paper`, `embedded` (the default) and `tiny`.
//!
//! A model blob carries its `Config`; the engine checks it against its own at
//! load, and the arena size is a pure function of it (network issue).

use crate::error::{Error, Result};

/// Fusion blocks of the panoptic decoder (strides 8, 4, 2, 1; paper §3.2).
pub const FUSION_BLOCKS: usize = 4;
/// Voxel strides of the backbone (stride 16 is the bottleneck).
pub const STRIDES: [usize; 5] = [1, 2, 4, 8, 16];
/// Most cameras any config may have (nuScenes has six).
pub const MAX_CAMERAS: usize = 6;
/// Most points per scan any config may have: point indices are u32 and
/// point counts must stay exact in f32 (2^24).
pub const MAX_POINTS_LIMIT: usize = 1 << 24;
/// SPVCNN's channel widths before the width factor: stem, 4 down stages,
/// 4 up stages.
pub const SPVCNN_WIDTHS: [usize; 9] = [32, 32, 64, 128, 256, 256, 128, 96, 96];

/// The label set a model predicts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ClassSet {
    /// nuScenes panoptic: 16 classes, 10 things, 6 stuff.
    NuScenes,
    /// SemanticKITTI: 19 classes, 8 things, 11 stuff.
    SemanticKitti,
}

const NUSCENES_NAMES: [&str; 16] = [
    "barrier",
    "bicycle",
    "bus",
    "car",
    "construction_vehicle",
    "motorcycle",
    "pedestrian",
    "traffic_cone",
    "trailer",
    "truck",
    "driveable_surface",
    "other_flat",
    "sidewalk",
    "terrain",
    "manmade",
    "vegetation",
];

const KITTI_NAMES: [&str; 19] = [
    "car",
    "bicycle",
    "motorcycle",
    "truck",
    "other-vehicle",
    "person",
    "bicyclist",
    "motorcyclist",
    "road",
    "parking",
    "sidewalk",
    "other-ground",
    "building",
    "fence",
    "vegetation",
    "trunk",
    "terrain",
    "pole",
    "traffic-sign",
];

impl ClassSet {
    /// Number of classes `C` (the class head has `C + 1` outputs, the last
    /// one "no object").
    pub const fn classes(self) -> usize {
        match self {
            ClassSet::NuScenes => 16,
            ClassSet::SemanticKitti => 19,
        }
    }

    /// Number of thing classes; they are the first ones in both sets (model
    /// class `c` is learning id `c + 1` of the dataset's devkit).
    pub const fn things(self) -> usize {
        match self {
            ClassSet::NuScenes => 10,
            ClassSet::SemanticKitti => 8,
        }
    }

    /// Whether model class `c` (0-based) is a thing (gets track ids).
    pub const fn is_thing(self, c: usize) -> bool {
        c < self.things()
    }

    /// The devkit name of model class `c`, or `None` past the last class.
    pub fn name(self, c: usize) -> Option<&'static str> {
        match self {
            ClassSet::NuScenes => NUSCENES_NAMES.get(c).copied(),
            ClassSet::SemanticKitti => KITTI_NAMES.get(c).copied(),
        }
    }
}

/// The camera network: a ResNet + FPN giving D-channel maps I4 and I8.
/// Precomputed I4/I8 maps are accepted by every config (cameras whose
/// network runs on another chip).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageBackbone {
    /// ResNet-18 (basic blocks) + FPN.
    ResNet18,
    /// ResNet-50 (bottleneck blocks) + FPN.
    ResNet50,
}

/// Fixed capacities of one engine: exceeding any is an error naming it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Capacities {
    /// Points per scan (a clip holds two scans).
    pub max_points: usize,
    /// Non-empty voxels per stride of [`STRIDES`], over both scans of a clip.
    pub max_voxels: [usize; 5],
    /// Cameras per clip.
    pub max_cameras: usize,
    /// Camera network input size (width, height) in pixels; larger images
    /// are resized by the caller.
    pub max_image: (usize, usize),
    /// Valid voxel projections into the image feature maps per fusion
    /// stride, over all cameras and both maps (paper: `M_i <= 2 N_i` per
    /// camera).
    pub max_projections: usize,
    /// Tracks the memory bank holds.
    pub max_tracks: usize,
}

/// Every size of a fourd model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Config {
    /// Preset name, for reports.
    pub name: &'static str,
    /// Feature width `D` of the decoder, V_i, Z and the image maps.
    pub d_model: usize,
    /// Backbone channel widths (SPVCNN's times the width factor).
    pub widths: [usize; 9],
    /// Learned queries `T` (an upper bound on objects per scene).
    pub queries: usize,
    /// Attention heads `H`.
    pub heads: usize,
    /// FFN hidden width.
    pub ffn: usize,
    /// Camera network.
    pub backbone: ImageBackbone,
    /// Channels of the camera network's stem (64 in a standard ResNet; the
    /// four stages have 1x, 2x, 4x, 8x this, times 4 for ResNet-50's
    /// bottleneck outputs).
    pub image_width: usize,
    /// Label set.
    pub classes: ClassSet,
    /// Frames of tracking history `T_hist`.
    pub t_hist: usize,
    /// Voxel edge length at stride 1, metres.
    pub voxel_size: f32,
    /// Points farther than this from the sensor (metres) are dropped and
    /// counted.
    pub max_range: f32,
    /// Panoptic inference: queries scoring below this are dropped.
    pub score_threshold: f32,
    /// TAM: pairs scoring below this are never associated.
    pub tam_threshold: f32,
    /// Capacities.
    pub capacities: Capacities,
}

/// SPVCNN's widths times `num / den`, at least 1 channel each.
const fn scaled_widths(num: usize, den: usize) -> [usize; 9] {
    let mut w = [0; 9];
    let mut i = 0;
    while i < 9 {
        let v = SPVCNN_WIDTHS[i] * num / den;
        w[i] = if v == 0 { 1 } else { v };
        i += 1;
    }
    w
}

/// Capacities for scans of up to `points` points (voxels halve per stride).
const fn capacities(
    points: usize,
    cameras: usize,
    image: (usize, usize),
    tracks: usize,
) -> Capacities {
    Capacities {
        max_points: points,
        max_voxels: [points, points / 2, points / 4, points / 8, points / 16],
        max_cameras: cameras,
        max_image: image,
        max_projections: 2 * points,
        max_tracks: tracks,
    }
}

impl Config {
    /// The paper's model (nuScenes scale): D 128, widths x1, 100 queries,
    /// 8 heads, FFN 1024, ResNet-50 + FPN, six cameras at 856 x 480 (the
    /// paper resizes the short side to 480).
    pub const fn paper() -> Self {
        Config {
            name: "paper",
            image_width: 64,
            d_model: 128,
            widths: scaled_widths(1, 1),
            queries: 100,
            heads: 8,
            ffn: 1024,
            backbone: ImageBackbone::ResNet50,
            capacities: capacities(131_072, 6, (856, 480), 400),
            // nuScenes classes, T_hist 4, 0.1 m voxels, 80 m, thresholds
            // 0.3 / 0.5: as every preset.
            ..Self::embedded()
        }
    }

    /// The ECU default: D 64, widths x0.5, 32 queries, 4 heads, FFN 256,
    /// ResNet-18 + FPN, 1 to 6 cameras at 428 x 240. Sized for full
    /// SemanticKITTI scans (~124.6k points; clips of two scans give ~120k
    /// voxels at stride 1).
    pub const fn embedded() -> Self {
        Config {
            name: "embedded",
            image_width: 64,
            d_model: 64,
            widths: scaled_widths(1, 2),
            queries: 32,
            heads: 4,
            ffn: 256,
            backbone: ImageBackbone::ResNet18,
            classes: ClassSet::NuScenes,
            t_hist: 4,
            voxel_size: 0.1,
            max_range: 80.0,
            score_threshold: 0.3,
            tam_threshold: 0.5,
            capacities: capacities(131_072, 6, (428, 240), 128),
        }
    }

    /// The trained model's preset (`models/small.safetensors`): D 32,
    /// widths x0.25, 64 queries (simulated and real scans hold 40 and more
    /// segments per clip, so `embedded`'s 32 cannot cover them), 4 heads,
    /// FFN 128, ResNet-18 of stem width 16, 16384 points per scan, 1 to 6
    /// cameras at 428 x 240, 256 tracks (4 x the queries, as the paper's
    /// 100 / 400: a bank holds up to T_hist frames of tracklets). Small
    /// enough to train on two CPU cores in 90 minutes and to ship (2.4 M
    /// parameters).
    pub const fn small() -> Self {
        Config {
            name: "small",
            image_width: 16,
            d_model: 32,
            widths: scaled_widths(1, 4),
            queries: 64,
            heads: 4,
            ffn: 128,
            capacities: Capacities {
                // A clip holds two scans (32,768 points): at most one voxel
                // per point at strides 1 and 2, half as many from stride 4
                // on. A real KITTI clip thinned to 16,384 points per scan
                // needs about 16.4 k / 9.5 k / 4.7 k / 2.1 k voxels at
                // strides 2 / 4 / 8 / 16 (1.33 x one scan's 12.3 k / 7.1 k /
                // 3.5 k / 1.6 k): the first sizing, [32 768, 16 384, 8 192,
                // 4 096, 2 048], overflowed at stride 2 by one voxel.
                max_voxels: [32_768, 32_768, 16_384, 8_192, 4_096],
                max_projections: 32_768,
                ..capacities(16_384, 6, (428, 240), 256)
            },
            // ResNet-18, nuScenes classes, T_hist 4, 0.1 m voxels, 80 m,
            // thresholds 0.3 / 0.5: as every preset.
            ..Self::embedded()
        }
    }

    /// The Cortex-M firmware smoke test: D 16, widths x0.125, 8 queries,
    /// 2 heads, FFN 32, one small camera (64 x 48) with a ResNet-18 of stem
    /// width 8, 4096 points per scan.
    pub const fn tiny() -> Self {
        Config {
            name: "tiny",
            image_width: 8,
            d_model: 16,
            widths: scaled_widths(1, 8),
            queries: 8,
            heads: 2,
            ffn: 32,
            capacities: Capacities {
                // Small sparse scenes: nearly one voxel per point at the
                // fine strides (a clip holds two scans).
                max_voxels: [8192; 5],
                ..capacities(4096, 1, (64, 48), 32)
            },
            // ResNet-18 and the rest: as `embedded`.
            ..Self::embedded()
        }
    }

    /// A preset by name (`paper`, `embedded`, `small`, `tiny`).
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "embedded" => Some(Self::embedded()),
            "small" => Some(Self::small()),
            "tiny" => Some(Self::tiny()),
            _ => None,
        }
    }

    /// The same config with another label set.
    pub const fn with_classes(mut self, classes: ClassSet) -> Self {
        self.classes = classes;
        self
    }

    /// The first field (as `"config.<field>"`) in which `other` differs,
    /// or `None` when both describe the same model and capacities (the
    /// preset name is not compared).
    pub fn first_difference(&self, other: &Config) -> Option<&'static str> {
        let checks: [(&'static str, bool); 16] = [
            ("config.d_model", self.d_model == other.d_model),
            ("config.widths", self.widths == other.widths),
            ("config.queries", self.queries == other.queries),
            ("config.heads", self.heads == other.heads),
            ("config.ffn", self.ffn == other.ffn),
            ("config.backbone", self.backbone == other.backbone),
            ("config.image_width", self.image_width == other.image_width),
            ("config.classes", self.classes == other.classes),
            ("config.t_hist", self.t_hist == other.t_hist),
            (
                "config.voxel_size",
                self.voxel_size.to_bits() == other.voxel_size.to_bits(),
            ),
            (
                "config.max_range",
                self.max_range.to_bits() == other.max_range.to_bits(),
            ),
            (
                "config.score_threshold",
                self.score_threshold.to_bits() == other.score_threshold.to_bits(),
            ),
            (
                "config.tam_threshold",
                self.tam_threshold.to_bits() == other.tam_threshold.to_bits(),
            ),
            (
                "config.capacities.max_points",
                self.capacities.max_points == other.capacities.max_points,
            ),
            (
                "config.capacities.max_image",
                self.capacities.max_image == other.capacities.max_image,
            ),
            ("config.capacities", self.capacities == other.capacities),
        ];
        checks.iter().find(|(_, same)| !same).map(|(f, _)| *f)
    }

    /// Head width `D / H`.
    pub const fn head_dim(&self) -> usize {
        match self.d_model.checked_div(self.heads) {
            Some(d) => d,
            None => 0,
        }
    }

    /// Checks every size and capacity for consistency; the error names the
    /// first field that is wrong.
    pub fn validate(&self) -> Result<()> {
        let bad = |what, reason| Err(Error::InvalidParameter { what, reason });
        if self.d_model == 0 || self.d_model % 4 != 0 {
            // The positional encoding splits D into four sin/cos quarters.
            return bad("config.d_model", "must be a positive multiple of 4");
        }
        if self.heads == 0 || self.d_model % self.heads != 0 {
            return bad("config.heads", "must be positive and divide d_model");
        }
        if self.image_width == 0 {
            return bad("config.image_width", "must be positive");
        }
        if self.widths.contains(&0) {
            return bad("config.widths", "every width must be positive");
        }
        if self.queries == 0 || self.ffn == 0 || self.t_hist == 0 {
            return bad("config.queries/ffn/t_hist", "must be positive");
        }
        if !(self.voxel_size.is_finite() && self.voxel_size > 0.0) {
            return bad("config.voxel_size", "must be finite and > 0");
        }
        if !(self.max_range.is_finite() && self.max_range > 0.0) {
            return bad("config.max_range", "must be finite and > 0");
        }
        for (what, t) in [
            ("config.score_threshold", self.score_threshold),
            ("config.tam_threshold", self.tam_threshold),
        ] {
            if !(0.0..=1.0).contains(&t) {
                return bad(what, "must be in [0, 1]");
            }
        }
        let c = &self.capacities;
        if c.max_points == 0 || c.max_points > MAX_POINTS_LIMIT {
            return Err(Error::OutOfRange {
                what: "config.max_points",
                index: 0,
                value: c.max_points as i64,
                min: 1,
                max: MAX_POINTS_LIMIT as i64,
            });
        }
        for (i, &v) in c.max_voxels.iter().enumerate() {
            // Each stride's voxels come from the finer stride's (or from the
            // points of both scans at stride 1).
            let bound = if i == 0 {
                2 * c.max_points
            } else {
                c.max_voxels[i - 1]
            };
            if v == 0 || v > bound {
                return Err(Error::OutOfRange {
                    what: "config.max_voxels",
                    index: i,
                    value: v as i64,
                    min: 1,
                    max: bound as i64,
                });
            }
        }
        if c.max_cameras > MAX_CAMERAS {
            return Err(Error::CapacityExceeded {
                what: "config.max_cameras",
                capacity: MAX_CAMERAS,
                requested: c.max_cameras,
            });
        }
        if c.max_cameras > 0 && (c.max_image.0 < 32 || c.max_image.1 < 32) {
            // Stride-8 maps of at least 4 x 4 pixels.
            return bad("config.max_image", "width and height must be >= 32");
        }
        if c.max_tracks < self.queries {
            return bad(
                "config.max_tracks",
                "must hold at least one frame of queries",
            );
        }
        Ok(())
    }
}

impl Default for Config {
    /// The `embedded` preset.
    fn default() -> Self {
        Self::embedded()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_match_design_table() {
        let p = Config::paper();
        assert_eq!((p.d_model, p.queries, p.heads, p.ffn), (128, 100, 8, 1024));
        assert_eq!(p.widths, SPVCNN_WIDTHS);
        assert_eq!(p.backbone, ImageBackbone::ResNet50);
        let e = Config::embedded();
        assert_eq!((e.d_model, e.queries, e.heads, e.ffn), (64, 32, 4, 256));
        assert_eq!(e.widths, [16, 16, 32, 64, 128, 128, 64, 48, 48]);
        let t = Config::tiny();
        assert_eq!((t.d_model, t.queries, t.heads, t.ffn), (16, 8, 2, 32));
        assert_eq!(t.widths, [4, 4, 8, 16, 32, 32, 16, 12, 12]);
        assert_eq!(t.capacities.max_cameras, 1);
        for c in [p, e, t] {
            c.validate().unwrap();
            assert_eq!(c.t_hist, 4);
            assert_eq!(Config::preset(c.name), Some(c));
        }
        assert_eq!(Config::default(), e);
        assert_eq!(Config::preset("huge"), None);
    }

    #[test]
    fn class_sets() {
        assert_eq!(ClassSet::NuScenes.classes(), 16);
        assert_eq!(ClassSet::SemanticKitti.classes(), 19);
        assert!(ClassSet::NuScenes.is_thing(9) && !ClassSet::NuScenes.is_thing(10));
        assert!(ClassSet::SemanticKitti.is_thing(7) && !ClassSet::SemanticKitti.is_thing(8));
        assert_eq!(ClassSet::SemanticKitti.name(7), Some("motorcyclist"));
        assert_eq!(ClassSet::NuScenes.name(16), None);
    }

    /// The `what` of a validation error.
    fn bad_field(c: Config) -> &'static str {
        match c.validate() {
            Err(Error::InvalidParameter { what, .. })
            | Err(Error::OutOfRange { what, .. })
            | Err(Error::CapacityExceeded { what, .. }) => what,
            other => panic!("expected a named error, got {other:?}"),
        }
    }

    #[test]
    fn validate_names_the_bad_field() {
        let e = Config::embedded();
        assert_eq!(bad_field(Config { heads: 3, ..e }), "config.heads");
        assert_eq!(bad_field(Config { d_model: 66, ..e }), "config.d_model");
        assert_eq!(
            bad_field(Config {
                widths: [0; 9],
                ..e
            }),
            "config.widths"
        );
        assert_eq!(
            bad_field(Config {
                score_threshold: f32::NAN,
                ..e
            }),
            "config.score_threshold"
        );
        assert_eq!(
            bad_field(Config {
                voxel_size: 0.0,
                ..e
            }),
            "config.voxel_size"
        );
        let mut c = e;
        c.capacities.max_voxels[2] = c.capacities.max_voxels[1] + 1;
        assert!(matches!(
            c.validate(),
            Err(Error::OutOfRange { index: 2, .. })
        ));
        c = e;
        c.capacities.max_cameras = 7;
        assert_eq!(bad_field(c), "config.max_cameras");
        c = e;
        c.capacities.max_points = MAX_POINTS_LIMIT + 1;
        assert_eq!(bad_field(c), "config.max_points");
        c = e;
        c.capacities.max_tracks = e.queries - 1;
        assert_eq!(bad_field(c), "config.max_tracks");
    }
}
