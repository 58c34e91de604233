//! The engine: the whole 4D-Former network on one caller-provided arena,
//! for one backend (`Engine<'m, F32Backend>` is the float reference,
//! `Engine<'m, I8Backend>` the int8 engine; both run the same graph code).
//!
//! ```text
//! Engine::new(&model, arena)      loads every layer (int8: derives every
//!                                 multiplier) and carves all state
//! engine.step(&clip, &exec)       one clip -> per point class, track id,
//!                                 confidence; the memory bank advances
//! engine.reset()                  a new sequence (tracks and ids restart)
//! ```
//!
//! A step runs: point preparation ([`points`]: NaN / out-of-range points
//! dropped and counted, scan t-1 moved into scan t's frame), the clip's
//! LiDAR geometry, the camera maps ([`cameras`]: the image encoder on RGB,
//! or precomputed I4 / I8), each point's projection, the LiDAR backbone
//! (with point-level image fusion), the panoptic decoder, panoptic
//! inference ([`crate::kernels::panoptic`]) and tracking ([`tracking`]: TAM + memory bank).
//!
//! # Memory
//! Everything lives in the arena given to [`Engine::new`]:
//! [`Engine::arena_bytes`] is a pure function of the config, the precision
//! and the executor part count, and `new` fails with the exact
//! `ArenaTooSmall { needed, available }` when the arena is smaller. Layout:
//! the loaded layers, the state (memory bank, the previous step's ids,
//! the output buffers), then one step frame planned at the capacities.
//!
//! # Errors
//! `step` checks the clip first (sizes, poses, cameras: named errors) and
//! changes no state (bank, ids, frame counter) unless it succeeds, so the
//! next `step` works after any error. `new` rejects a model whose
//! precision is not the backend's (`ConfigMismatch { field: "precision" }`).

pub mod cameras;
pub mod checksum;
pub mod clip;
pub mod points;
pub mod smoke;
pub mod tracking;

use crate::arena::{Arena, ArenaPlan};
use crate::config::{Config, MAX_CAMERAS};
use crate::error::{check_capacity, Error, Result};
use crate::exec::Executor;
use crate::graph::backend::{ClassLogitsIn, NoObserver, Observer, OutParams, PanopticPointsIn};
use crate::graph::ctx::Ctx;
use crate::graph::image::{image_load_plan, load_image_encoder, ImageWeights};
use crate::graph::lidar::{
    lidar_backbone, lidar_geometry_plan, lidar_load_plan, lidar_scratch_plan, load_lidar,
    CameraFeatures, LidarGeometry, LidarInputs, LidarOutputs, LidarWeights, PointPixel, NO_CAMERA,
    POINTS_INPUT,
};
use crate::graph::load::Load;
use crate::graph::panoptic_decoder::{
    load_panoptic_decoder, panoptic_decoder, panoptic_decoder_capacity_plan,
    panoptic_decoder_load_plan, DecoderCamera, DecoderStride, PanopticDecoderInputParams,
    PanopticDecoderInputs, PanopticDecoderOutputs, PanopticDecoderWeights,
};
use crate::graph::tam::{load_tam, tam_load_plan, TamWeights};
use crate::kernels::panoptic::{panoptic_instances, PanopticPoints, PANOPTIC_VOID};
use crate::kernels::projection::PinholeCamera;
use crate::model::{Model, Precision};
use crate::track::{Association, StepSummary, TrackBank, TrackView};

pub use cameras::{CameraParams, RGB_MEAN, RGB_STD};
pub use clip::{CameraData, CameraInput, Clip, Scan};
pub use points::{PointCounts, POINT_FEATURES};

/// Executor parts [`Engine::new`] plans scratch for (the 2-core budget).
pub const DEFAULT_PARTS: usize = 2;

/// Most classes of any class set (for the fixed thing-flag table).
const MAX_CLASSES: usize = 32;

/// What the engine runs on: a backend whose layers load from a model
/// ([`Load`], which brings its [`Numerics`](crate::graph::backend::Numerics));
/// the name callers (harness, quant, benches) bound their engines by.
pub use crate::graph::load::Load as NetBackend;

/// What one step returns: per input point of both scans (scan t's points
/// first, then scan t-1's, in input order) the class (`PANOPTIC_VOID` =
/// `u16::MAX` for void and dropped points), the track id (0 for stuff,
/// void and dropped points) and the confidence in `[0, 1]`.
#[derive(Debug)]
pub struct StepOutput<'e> {
    /// Semantic class per input point (model class index).
    pub class: &'e [u16],
    /// Track id per input point.
    pub track_id: &'e [u32],
    /// Confidence per input point.
    pub confidence: &'e [f32],
    /// Kept and dropped point counts.
    pub points: PointCounts,
    /// What the memory bank did.
    pub tracking: StepSummary,
    /// Frame index of this step in the sequence (0 after `new` / `reset`).
    pub frame: u64,
}

/// Every loaded layer of the network for one backend.
pub struct Network<'m, B: Load> {
    /// The camera network (bound to the config's image size).
    pub image: ImageWeights<'m, B>,
    /// `image.input`, `image.i4`, `image.i8` parameters.
    pub cam_params: CameraParams<B::Params>,
    /// The LiDAR backbone.
    pub lidar: LidarWeights<'m, B>,
    /// The panoptic decoder.
    pub decoder: PanopticDecoderWeights<'m, B>,
    /// The TAM scoring MLP.
    pub tam: TamWeights<'m, B>,
    /// `input.points` parameters.
    pub points_params: B::Params,
    /// Panoptic inference parameters.
    pub panoptic: B::Panoptic,
}

/// Exact arena bytes [`load_network`] carves for `cfg` (int8: the
/// multipliers; f32: only small tables).
pub const fn network_load_bytes(cfg: &Config, int8: bool) -> usize {
    load_plan(ArenaPlan::new(), cfg, int8).bytes()
}

/// Loads every layer of `model` for backend `B` from its tensors
/// ([`crate::model`] naming; the layer lists are in the graph modules).
/// Errors: `ConfigMismatch("precision")`, [`Error::Tensor`] naming a
/// missing or mis-shaped tensor, `ArenaTooSmall`, layer preparation errors.
pub fn load_network<'m, B: Load>(
    model: &Model<'m>,
    arena: &mut Arena<'m>,
) -> Result<Network<'m, B>> {
    if model.precision() != B::PRECISION {
        return Err(Error::ConfigMismatch { field: "precision" });
    }
    let cfg = *model.config();
    let (w, h) = cameras::camera_size(&cfg);
    let image = load_image_encoder::<B>(model, arena, h, w)?;
    let n_conv = image.convs.len();
    let conv_params = |i: usize| {
        image
            .convs
            .get(i)
            .map(|c| c.out_params())
            .ok_or(Error::InvalidParameter {
                what: "image.weights",
                reason: "image encoder has no output layers",
            })
    };
    let cam_params = CameraParams {
        input: <B as Load>::tensor_params(model, crate::graph::image::IMAGE_INPUT)?,
        i4: conv_params(n_conv.wrapping_sub(2))?,
        i8: conv_params(n_conv.wrapping_sub(1))?,
    };
    let lidar = load_lidar::<B>(model, arena)?;
    let heads = [
        &lidar.up[0].head,
        &lidar.up[1].head,
        &lidar.up[2].head,
        &lidar.up[3].head,
    ];
    let dec_in = PanopticDecoderInputParams {
        points: lidar.z.out_params(),
        voxels: heads.map(|h| h.out_params()),
        i4: cam_params.i4,
        i8: cam_params.i8,
    };
    let decoder = load_panoptic_decoder::<B>(model, arena, &dec_in)?;
    let tam = load_tam::<B>(model, arena)?;
    let points_params = <B as Load>::tensor_params(model, POINTS_INPUT)?;
    let out = decoder.output_params();
    let panoptic = B::panoptic(out.class_logits, out.mask_logits, cfg.score_threshold)?;
    Ok(Network {
        image,
        cam_params,
        lidar,
        decoder,
        tam,
        points_params,
        panoptic,
    })
}

/// The engine (see the module docs).
pub struct Engine<'m, B: Load> {
    cfg: Config,
    parts: usize,
    net: Network<'m, B>,
    is_thing: [bool; MAX_CLASSES],
    bank: TrackBank<'m>,
    /// Track id per input point of the previous step's scan t.
    prev_ids: &'m mut [u32],
    /// That scan's input point count (`None`: no previous step).
    prev_len: Option<usize>,
    frame: u64,
    association: Association,
    out_class: &'m mut [u16],
    out_id: &'m mut [u32],
    out_conf: &'m mut [f32],
    arena: Arena<'m>,
}

/// Load bytes of the whole network for `cfg` (int8: multipliers; f32:
/// none, every tensor is read in place from the model).
const fn load_plan(plan: ArenaPlan, cfg: &Config, int8: bool) -> ArenaPlan {
    let (w, h) = cameras::camera_size(cfg);
    let plan = image_load_plan(plan, cfg, h, w, int8);
    let plan = lidar_load_plan(plan, cfg, int8);
    let plan = panoptic_decoder_load_plan(plan, cfg, int8);
    tam_load_plan(plan, cfg.d_model, int8)
}

/// State carved after the layers: bank storage, previous ids, outputs.
const fn state_plan(plan: ArenaPlan, cfg: &Config) -> ArenaPlan {
    let cap = cfg.capacities.max_points;
    let bank = tracking::bank_config(cfg);
    plan.slice::<u32>(bank.capacity)
        .slice::<u64>(bank.capacity)
        .slice::<[f32; 3]>(bank.capacity)
        .slice::<f32>(bank.capacity * bank.d)
        .slice::<u32>(cap)
        .slice::<u16>(2 * cap)
        .slice::<u32>(2 * cap)
        .slice::<f32>(2 * cap)
}

const fn elem_slice(plan: ArenaPlan, n: usize, int8: bool) -> ArenaPlan {
    if int8 {
        plan.slice::<i8>(n)
    } else {
        plan.slice::<f32>(n)
    }
}

/// The step frame at the capacities, in [`Engine::step`]'s order.
const fn step_plan(plan: ArenaPlan, cfg: &Config, parts: usize, int8: bool) -> ArenaPlan {
    let n = 2 * cfg.capacities.max_points;
    let d = cfg.d_model;
    let t = cfg.queries;
    let c1 = cfg.classes.classes() + 1;
    let nv = cfg.capacities.max_voxels;
    let cams = cfg.capacities.max_cameras;
    let (l4, l8) = cameras::map_lens(cfg);
    let mut f = ArenaPlan::new()
        .slice::<[f32; 3]>(n)
        .slice::<[f32; 3]>(n)
        .slice::<f32>(n * POINT_FEATURES)
        .slice::<u32>(n);
    f = lidar_geometry_plan(f, cfg, n);
    f = elem_slice(f, cams * l4, int8);
    f = elem_slice(f, cams * l8, int8);
    f = if int8 {
        cameras::camera_maps_plan::<i8>(f, cfg)
    } else {
        cameras::camera_maps_plan::<f32>(f, cfg)
    };
    f = f.slice::<PointPixel>(n);
    f = elem_slice(f, n * POINT_FEATURES, int8);
    f = elem_slice(f, n * d, int8);
    f = elem_slice(f, nv[3] * d, int8);
    f = elem_slice(f, nv[2] * d, int8);
    f = elem_slice(f, nv[1] * d, int8);
    f = elem_slice(f, nv[0] * d, int8);
    f = lidar_scratch_plan(f, cfg, n, &nv, parts, int8);
    f = elem_slice(f, t * d, int8);
    f = elem_slice(f, n * t, int8);
    f = elem_slice(f, t * c1, int8);
    f = panoptic_decoder_capacity_plan(f, cfg, parts, int8);
    // Panoptic: query class + score, per point class, instance, conf, query.
    f = f.slice::<u16>(t);
    f = if int8 {
        f.slice::<u16>(t)
    } else {
        f.slice::<f32>(t)
    };
    f = f.slice::<u16>(n).slice::<u32>(n);
    f = if int8 {
        f.slice::<u16>(n)
    } else {
        f.slice::<f32>(n)
    };
    f = f.slice::<u16>(n).slice::<u32>(t);
    // Tracking: real queries, shared-frame ids, track ids, TAM + bank.
    f = f.slice::<f32>(t * d).slice::<u32>(n).slice::<u32>(t);
    f = tracking::track_step_plan(f, cfg, n);
    plan.frame(f)
}

fn class_count(cfg: &Config) -> Result<usize> {
    let c = cfg.classes.classes();
    check_capacity("config.classes", MAX_CLASSES, c)?;
    Ok(c)
}

impl<'m, B: Load> Engine<'m, B> {
    /// Exact arena bytes (from an aligned start) of an engine for `cfg`
    /// whose steps use executors of at most `parts` parts.
    pub const fn arena_bytes_for(cfg: &Config, parts: usize) -> usize {
        let int8 = matches!(B::PRECISION, Precision::Int8);
        let plan = load_plan(ArenaPlan::new(), cfg, int8);
        let plan = state_plan(plan, cfg);
        step_plan(plan, cfg, parts, int8).bytes()
    }

    /// [`Engine::arena_bytes_for`] with [`DEFAULT_PARTS`].
    pub const fn arena_bytes(cfg: &Config) -> usize {
        Self::arena_bytes_for(cfg, DEFAULT_PARTS)
    }

    /// An engine over `arena` planned for [`DEFAULT_PARTS`] executor parts.
    pub fn new(model: &Model<'m>, arena: &'m mut [u8]) -> Result<Self> {
        Self::with_parts(model, arena, DEFAULT_PARTS)
    }

    /// An engine whose steps may use executors of up to `parts` parts
    /// (scratch is planned for that many).
    ///
    /// Errors: `ConfigMismatch("precision")`; `CapacityExceeded` for
    /// `parts` above `exec::MAX_PARTS`; `ArenaTooSmall` with the exact
    /// total ([`Engine::arena_bytes_for`]) when `arena` is smaller; model
    /// tensor errors ([`Error::Tensor`]) and layer preparation errors.
    pub fn with_parts(model: &Model<'m>, arena: &'m mut [u8], parts: usize) -> Result<Self> {
        if model.precision() != B::PRECISION {
            return Err(Error::ConfigMismatch { field: "precision" });
        }
        check_capacity("engine.parts", crate::exec::MAX_PARTS, parts)?;
        let parts = parts.max(1);
        let cfg = *model.config();
        let classes = class_count(&cfg)?;
        let total = Self::arena_bytes_for(&cfg, parts);
        let mut arena = Arena::new(arena);
        // Fail up front with the exact total rather than part-way.
        if arena.capacity() < total {
            return Err(Error::ArenaTooSmall {
                needed: total,
                available: arena.capacity(),
            });
        }
        let net = load_network::<B>(model, &mut arena)?;
        let mut is_thing = [false; MAX_CLASSES];
        for (c, t) in is_thing.iter_mut().enumerate().take(classes) {
            *t = cfg.classes.is_thing(c);
        }
        let bank = TrackBank::new(&mut arena, tracking::bank_config(&cfg))?;
        let cap = cfg.capacities.max_points;
        let prev_ids = arena.alloc_fill::<u32>(cap, 0)?;
        let out_class = arena.alloc_fill::<u16>(2 * cap, PANOPTIC_VOID)?;
        let out_id = arena.alloc_fill::<u32>(2 * cap, 0)?;
        let out_conf = arena.alloc_fill::<f32>(2 * cap, 0.0)?;
        Ok(Engine {
            cfg,
            parts,
            net,
            is_thing,
            bank,
            prev_ids,
            prev_len: None,
            frame: 0,
            association: Association::Learned,
            out_class,
            out_id,
            out_conf,
            arena,
        })
    }

    /// [`Engine::new`] for a build whose arena (and everything else) was
    /// sized for `expected`: a model with another config is
    /// `ConfigMismatch` naming the first differing field.
    pub fn new_for(expected: &Config, model: &Model<'m>, arena: &'m mut [u8]) -> Result<Self> {
        if let Some(field) = expected.first_difference(model.config()) {
            return Err(Error::ConfigMismatch { field });
        }
        Self::new(model, arena)
    }

    /// How tracklets are associated from the next step on (default
    /// [`Association::Learned`], the TAM).
    pub fn set_association(&mut self, association: Association) {
        self.association = association;
    }

    /// The association mode.
    pub fn association(&self) -> Association {
        self.association
    }

    /// The engine's config (the model's).
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// Starts a new sequence: no tracks, ids restart at 1, frame 0.
    pub fn reset(&mut self) {
        self.bank.reset();
        self.prev_len = None;
        self.frame = 0;
    }

    /// The loaded layers (the TAM MLP, parameters, ...).
    pub fn network(&self) -> &Network<'m, B> {
        &self.net
    }

    /// The tracks in the memory bank.
    pub fn tracks(&self) -> impl Iterator<Item = TrackView<'_>> + '_ {
        self.bank.tracks()
    }

    /// One clip without an observer.
    pub fn step<E: Executor>(&mut self, clip: &Clip<'_>, exec: &E) -> Result<StepOutput<'_>> {
        self.step_observed(clip, exec, &mut NoObserver)
    }

    /// One clip; every named layer output goes to `obs` (the points'
    /// input as `input.points`; image layers once per RGB camera, in camera
    /// order).
    pub fn step_observed<E: Executor, O: Observer>(
        &mut self,
        clip: &Clip<'_>,
        exec: &E,
        obs: &mut O,
    ) -> Result<StepOutput<'_>> {
        let (counts, summary, total) = self.run(clip, exec, obs)?;
        let frame = self.frame - 1;
        Ok(StepOutput {
            class: &self.out_class[..total],
            track_id: &self.out_id[..total],
            confidence: &self.out_conf[..total],
            points: counts,
            tracking: summary,
            frame,
        })
    }

    #[allow(clippy::too_many_lines)]
    fn run<E: Executor, O: Observer>(
        &mut self,
        clip: &Clip<'_>,
        exec: &E,
        obs: &mut O,
    ) -> Result<(PointCounts, StepSummary, usize)> {
        let cfg = self.cfg;
        check_capacity(
            "engine.parts",
            self.parts,
            exec.parts().clamp(1, crate::exec::MAX_PARTS),
        )?;
        check_capacity(
            "clip.cameras",
            cfg.capacities.max_cameras,
            clip.cameras.len(),
        )?;
        let mut pinholes: heapless::Vec<PinholeCamera, MAX_CAMERAS> = heapless::Vec::new();
        for cam in clip.cameras {
            let p = cameras::check_camera(&cfg, cam)?;
            pinholes.push(p).map_err(|_| Error::CapacityExceeded {
                what: "clip.cameras",
                capacity: MAX_CAMERAS,
                requested: clip.cameras.len(),
            })?;
        }
        let cap2 = 2 * cfg.capacities.max_points;
        let (d, t) = (cfg.d_model, cfg.queries);
        let classes = cfg.classes.classes();
        let is_thing = &self.is_thing[..classes];
        let mut f = self.arena.frame();
        let ctx = &mut Ctx::new(exec, &mut f, obs);

        // Points.
        let xyz = ctx.arena.alloc::<[f32; 3]>(cap2)?;
        let world = ctx.arena.alloc::<[f32; 3]>(cap2)?;
        let feats = ctx.arena.alloc::<f32>(cap2 * POINT_FEATURES)?;
        let src = ctx.arena.alloc::<u32>(cap2)?;
        let (n, counts) = points::prepare_points(&cfg, clip, xyz, world, feats, src)?;
        let n_cur = counts.kept[0];
        let in_cur = counts.input[0];
        let total = counts.input[0] + counts.input[1];
        let geom = LidarGeometry::build(exec, &cfg, &xyz[..n], ctx.arena)?;

        // Cameras.
        let ncam = clip.cameras.len();
        let (l4, l8) = cameras::map_lens(&cfg);
        let (g4, g8) = cameras::map_geometry(&cfg);
        let maps4 = ctx.arena.alloc::<B::Elem>(ncam * l4)?;
        let maps8 = ctx.arena.alloc::<B::Elem>(ncam * l8)?;
        for (k, cam) in clip.cameras.iter().enumerate() {
            let maps = (
                &mut maps4[k * l4..(k + 1) * l4],
                &mut maps8[k * l8..(k + 1) * l8],
            );
            let net = (&self.net.image, &self.net.cam_params);
            cameras::camera_maps::<B, _, _>(ctx, &cfg, net, cam, maps)?;
        }
        // Each point's projection: the first camera that sees it.
        let pixels = ctx.arena.alloc::<PointPixel>(n)?;
        for (px, p) in pixels.iter_mut().zip(xyz.iter()) {
            *px = PointPixel {
                camera: NO_CAMERA,
                u: 0.0,
                v: 0.0,
            };
            for (k, cam) in pinholes.iter().enumerate() {
                let pr = cam.project(*p);
                if pr.is_valid() {
                    let [u, v] = pr.position();
                    *px = PointPixel {
                        camera: k as u32,
                        u,
                        v,
                    };
                    break;
                }
            }
        }
        let mut cam_feats: heapless::Vec<CameraFeatures<'_, B::Elem>, MAX_CAMERAS> =
            heapless::Vec::new();
        let mut dec_cams: heapless::Vec<DecoderCamera<'_, B::Elem>, MAX_CAMERAS> =
            heapless::Vec::new();
        for (k, cam) in pinholes.iter().enumerate() {
            let i4 = &maps4[k * l4..(k + 1) * l4];
            let i8 = &maps8[k * l8..(k + 1) * l8];
            // Capacity MAX_CAMERAS >= pinholes.len(): cannot fail.
            let _ = cam_feats.push(CameraFeatures { map: i4, geom: g4 });
            let _ = dec_cams.push(DecoderCamera {
                camera: cam,
                i4,
                i4_geom: g4,
                i8,
                i8_geom: g8,
            });
        }

        // LiDAR backbone.
        let pts = ctx.arena.alloc::<B::Elem>(n * POINT_FEATURES)?;
        for (q, &x) in pts.iter_mut().zip(feats.iter()) {
            *q = B::from_real(self.net.points_params, x);
        }
        let shape = [n, POINT_FEATURES];
        ctx.observe::<B>(POINTS_INPUT, self.net.points_params, pts, &shape);
        let nv = geom.n_voxels();
        let z = ctx.arena.alloc::<B::Elem>(n * d)?;
        let v8 = ctx.arena.alloc::<B::Elem>(nv[3] * d)?;
        let v4 = ctx.arena.alloc::<B::Elem>(nv[2] * d)?;
        let v2 = ctx.arena.alloc::<B::Elem>(nv[1] * d)?;
        let v1 = ctx.arena.alloc::<B::Elem>(nv[0] * d)?;
        let inputs = LidarInputs {
            points: pts,
            pixels,
            cameras: &cam_feats,
        };
        let outputs = LidarOutputs { z, v8, v4, v2, v1 };
        lidar_backbone::<B, _, _>(ctx, &self.net.lidar, &geom, &inputs, outputs)?;

        // Decoder.
        let stride = |i: usize| {
            geom.stride(i).ok_or(Error::InvalidParameter {
                what: "engine.geometry",
                reason: "missing stride",
            })
        };
        let (s8, s4, s2, s1) = (stride(3)?, stride(2)?, stride(1)?, stride(0)?);
        let q = ctx.arena.alloc::<B::Elem>(t * d)?;
        let mp = ctx.arena.alloc::<B::Elem>(n * t)?;
        let cls = ctx.arena.alloc::<B::Elem>(t * (classes + 1))?;
        panoptic_decoder::<B, _, _>(
            ctx,
            &self.net.decoder,
            &PanopticDecoderInputs {
                n_points: n,
                points: z,
                strides: [(v8, s8), (v4, s4), (v2, s2), (v1, s1)].map(|(voxels, s)| {
                    DecoderStride {
                        voxels,
                        centres: s.centres(),
                        map: *s.voxel_points(),
                    }
                }),
                cameras: &dec_cams,
            },
            &mut PanopticDecoderOutputs {
                queries: q,
                mask_logits: mp,
                class_logits: cls,
            },
        )?;

        // Panoptic inference (track ids filled in after TAM).
        let qc = ctx.arena.alloc::<u16>(t)?;
        let qs = ctx.arena.alloc::<B::Score>(t)?;
        let logits = ClassLogitsIn {
            logits: cls,
            classes,
        };
        B::panoptic_queries(&self.net.panoptic, logits, (qc, qs))?;
        let pc = ctx.arena.alloc::<u16>(n)?;
        let pi = ctx.arena.alloc::<u32>(n)?;
        let pconf = ctx.arena.alloc::<B::Score>(n)?;
        let pq = ctx.arena.alloc::<u16>(n)?;
        let no_ids = ctx.arena.alloc_fill::<u32>(t, 0)?;
        B::panoptic_points(
            exec,
            &self.net.panoptic,
            PanopticPointsIn {
                mask_logits: mp,
                points: n,
                query_class: qc,
                query_score: qs,
                is_thing,
                track_ids: no_ids,
            },
            PanopticPoints {
                class: pc,
                instance: pi,
                confidence: pconf,
                query: pq,
            },
        )?;

        // Tracking.
        let q_params = self.net.decoder.output_params().queries;
        let qreal = ctx.arena.alloc::<f32>(t * d)?;
        for (r, &e) in qreal.iter_mut().zip(q.iter()) {
            *r = B::to_real(q_params, e);
        }
        let shared = ctx.arena.alloc_fill::<u32>(n - n_cur, 0)?;
        let shared_ok = match (&clip.previous, self.prev_len) {
            (Some(p), Some(len)) => p.points.len() == len,
            _ => false,
        };
        if shared_ok {
            for (s, &i) in shared.iter_mut().zip(&src[n_cur..n]) {
                let k = (i as usize).wrapping_sub(in_cur);
                *s = self.prev_ids.get(k).copied().unwrap_or(0);
            }
        }
        let track_ids = ctx.arena.alloc_fill::<u32>(t, 0)?;
        let summary = tracking::track_step(
            ctx,
            (&cfg, self.association),
            (&mut self.bank, &self.net.tam),
            &tracking::TrackInputs {
                frame: self.frame,
                queries: qreal,
                query_class: qc,
                point_query: pq,
                n_current: n_cur,
                world: &world[..n],
                shared_prev_ids: if shared_ok { Some(shared) } else { None },
            },
            track_ids,
        )?;
        // The bank has advanced: from here on the step must complete.
        self.frame += 1;
        panoptic_instances(exec, pq, qc, is_thing, track_ids, pi)?;

        // Outputs per input point; the ids of scan t for the next step.
        self.out_class[..total].fill(PANOPTIC_VOID);
        self.out_id[..total].fill(0);
        self.out_conf[..total].fill(0.0);
        self.prev_ids[..in_cur].fill(0);
        for p in 0..n {
            let i = src[p] as usize;
            self.out_class[i] = pc[p];
            self.out_id[i] = pi[p];
            self.out_conf[i] = B::confidence_real(pconf[p]);
            if p < n_cur {
                self.prev_ids[i] = pi[p];
            }
        }
        self.prev_len = Some(in_cur);
        Ok((counts, summary, total))
    }
}
