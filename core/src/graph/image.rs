//! The camera network (paper §3.1): a ResNet-18 (basic blocks `[2, 2, 2, 2]`)
//! or ResNet-50 (bottleneck blocks `[3, 4, 6, 3]`) with an FPN, giving the
//! `D`-channel maps I4 (stride 4) and I8 (stride 8) of one camera image.
//! Written once, generic over [`Numerics`], for the f32 reference and int8.
//!
//! # Structure (torchvision ResNet v1.5, BN folded into the convs)
//! - Stem: conv 7x7 s2 p3 (3 -> `W = config.image_width`) + ReLU, then
//!   max-pool 3x3 s2 p1.
//! - Stages 1-4 with `planes = W x [1, 2, 4, 8]`, output channels `planes`
//!   (basic) or `4 planes` (bottleneck). The first block of stages 2-4 has
//!   stride 2 (basic: on conv1; bottleneck: on the 3x3 conv2). A block whose
//!   stride is 2 or whose input width differs from its output width has a
//!   1x1 projection shortcut (`downsample`, stride = block stride, no
//!   activation); this includes ResNet-50's `layer1.0` (W -> 4W, stride 1).
//! - Basic block: `relu(conv1 3x3)`, `relu(conv2 3x3 + shortcut)`.
//!   Bottleneck: `relu(conv1 1x1)`, `relu(conv2 3x3)`,
//!   `relu(conv3 1x1 + shortcut)`. The residual add and the final ReLU are
//!   fused into the last conv through the conv kernel's residual input.
//! - FPN on C2..C5 (the stage outputs, strides 4..32): 1x1 lateral convs to
//!   `D` (no activation); `P5 = lateral5`, `P4 = lateral4 + up2(P5)`,
//!   `P3 = lateral3 + up2(P4)`, `P2 = lateral2 + up2(P3)` (nearest 2x,
//!   `kernels::upsample`); `I4 = conv 3x3(P2)`, `I8 = conv 3x3(P3)` (no
//!   activation).
//!
//! Every spatial step of 2 maps `n` to `ceil(n / 2)` (all stride-2 layers
//! here have `pad = k / 2`), which is the coarse size the upsample kernel
//! expects: stem `ceil(H/2)`, C2 `ceil(H/4)`, C3 `ceil(H/8)`, ...
//!
//! # Layer names (stable; every one is passed to the observer, in order)
//! `image.stem`, `image.pool`, then per stage `s` in 1..=4 and block `b`:
//! `image.layer{s}.{b}.downsample` (when present, run first),
//! `image.layer{s}.{b}.conv1`, `image.layer{s}.{b}.conv2`,
//! `image.layer{s}.{b}.conv3` (bottleneck only); the last conv of a block is
//! the block output. Then `image.fpn.lateral5`, `image.fpn.lateral4`,
//! `image.fpn.p4`, `image.fpn.lateral3`, `image.fpn.p3`,
//! `image.fpn.lateral2`, `image.fpn.p2`, `image.i4`, `image.i8`.
//! The image itself is named [`IMAGE_INPUT`] (`image.input`) in
//! [`ImageGraph`] (it is not observed: the caller owns it).
//!
//! # Weights
//! [`ImageWeights`] holds the prepared convolutions in execution order (the
//! order of [`image_graph`]'s `convs`: stem, per block `[downsample,] conv1,
//! conv2[, conv3]`, then lateral5, lateral4, lateral3, lateral2, i4, i8) and
//! the three upsample-adds (p4, p3, p2). Prepared layers are bound to the
//! image size (the conv kernels are); [`image_graph`] gives every shape.
//!
//! # Arena
//! [`image_encoder`] carves its scratch in one frame of the arena (released
//! on return): C2, C3, C4, C5 (kept for the FPN) and five work buffers of
//! `work` elements each (ping-pong block input/output, conv1 and conv2
//! intermediates, shortcut), where `work` is the largest other tensor of
//! the graph. [`image_encoder_scratch_bytes`] replays this exactly.

use crate::arena::{Arena, ArenaPlan};
use crate::config::{Config, ImageBackbone};
use crate::error::{check_capacity, check_len, checked_mul, Error, Result};
use crate::exec::Executor;
use crate::fixedpoint::Activation;
use crate::graph::backend::{Conv2dIn, Numerics, Observer, OutParams, UpsampleIn};
use crate::graph::ctx::Ctx;
use crate::graph::load::{conv2d_load_plan, Load};
use crate::kernels::conv2d::Conv2dShape;
use crate::kernels::pool::MaxPool2dShape;
use crate::kernels::upsample::Upsample2xShape;

/// Most convolutions of any image encoder (ResNet-50 + FPN has 59).
pub const MAX_IMAGE_CONVS: usize = 64;
/// Upsample-adds of the FPN (p4, p3, p2).
pub const FPN_UPSAMPLES: usize = 3;
/// Name of the image tensor in [`ImageGraph`].
pub const IMAGE_INPUT: &str = "image.input";
/// Input channels (RGB).
pub const IMAGE_CHANNELS: usize = 3;

macro_rules! block_names {
    ($s:literal, $b:literal) => {
        [
            concat!("image.layer", $s, ".", $b, ".conv1"),
            concat!("image.layer", $s, ".", $b, ".conv2"),
            concat!("image.layer", $s, ".", $b, ".conv3"),
            concat!("image.layer", $s, ".", $b, ".downsample"),
        ]
    };
}
macro_rules! stage_names {
    ($s:literal) => {
        [
            block_names!($s, 0),
            block_names!($s, 1),
            block_names!($s, 2),
            block_names!($s, 3),
            block_names!($s, 4),
            block_names!($s, 5),
        ]
    };
}
/// `[stage][block][conv1, conv2, conv3, downsample]`.
const BLOCK_NAMES: [[[&str; 4]; 6]; 4] = [
    stage_names!(1),
    stage_names!(2),
    stage_names!(3),
    stage_names!(4),
];
const LATERAL_NAMES: [&str; 4] = [
    "image.fpn.lateral2",
    "image.fpn.lateral3",
    "image.fpn.lateral4",
    "image.fpn.lateral5",
];
/// p2, p3, p4 (index = level - 2).
const P_NAMES: [&str; 3] = ["image.fpn.p2", "image.fpn.p3", "image.fpn.p4"];

/// Blocks per stage.
pub const fn stage_blocks(backbone: ImageBackbone) -> [usize; 4] {
    match backbone {
        ImageBackbone::ResNet18 => [2, 2, 2, 2],
        ImageBackbone::ResNet50 => [3, 4, 6, 3],
    }
}

/// Output channels per `planes` (1 basic, 4 bottleneck).
pub const fn expansion(backbone: ImageBackbone) -> usize {
    match backbone {
        ImageBackbone::ResNet18 => 1,
        ImageBackbone::ResNet50 => 4,
    }
}

/// Number of convolutions (with the FPN's 6): 26 for ResNet-18, 59 for
/// ResNet-50.
pub const fn image_conv_count(backbone: ImageBackbone) -> usize {
    let per_block = match backbone {
        ImageBackbone::ResNet18 => 2,
        ImageBackbone::ResNet50 => 3,
    };
    let blocks = stage_blocks(backbone);
    let projections = match backbone {
        ImageBackbone::ResNet18 => 3,
        ImageBackbone::ResNet50 => 4,
    };
    1 + (blocks[0] + blocks[1] + blocks[2] + blocks[3]) * per_block + projections + 6
}

const fn half(n: usize) -> usize {
    n / 2 + n % 2
}

const fn max(a: usize, b: usize) -> usize {
    if a > b {
        a
    } else {
        b
    }
}

const fn vol(h: usize, w: usize, c: usize) -> usize {
    h.saturating_mul(w).saturating_mul(c)
}

/// The convolutions of one residual block.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BlockShapes {
    /// First conv (basic: 3x3 with the block stride; bottleneck: 1x1).
    pub conv1: Conv2dShape,
    /// Second conv (basic: 3x3, residual; bottleneck: 3x3 with the stride).
    pub conv2: Conv2dShape,
    /// Bottleneck only: the 1x1 expansion conv (residual).
    pub conv3: Option<Conv2dShape>,
    /// The 1x1 projection shortcut, when the block changes size or width.
    pub downsample: Option<Conv2dShape>,
    /// Output `(h, w, c)`.
    pub out: (usize, usize, usize),
}

const fn cs(h: usize, w: usize, c_in: usize, c_out: usize, k: usize, stride: usize) -> Conv2dShape {
    Conv2dShape {
        h,
        w,
        c_in,
        c_out,
        k,
        stride,
        pad: k / 2,
    }
}

/// Shapes of block `block` of stage `stage` (0-based) on an `h x w x c_in`
/// input for a stem width `width`.
pub const fn block_shapes(
    backbone: ImageBackbone,
    width: usize,
    stage: usize,
    block: usize,
    (h, w, c_in): (usize, usize, usize),
) -> BlockShapes {
    let planes = width.saturating_mul(1 << stage);
    let c_out = planes.saturating_mul(expansion(backbone));
    let stride = if stage > 0 && block == 0 { 2 } else { 1 };
    let (ho, wo) = if stride == 2 {
        (half(h), half(w))
    } else {
        (h, w)
    };
    let downsample = if stride != 1 || c_in != c_out {
        Some(cs(h, w, c_in, c_out, 1, stride))
    } else {
        None
    };
    match backbone {
        ImageBackbone::ResNet18 => BlockShapes {
            conv1: cs(h, w, c_in, planes, 3, stride),
            conv2: cs(ho, wo, planes, planes, 3, 1),
            conv3: None,
            downsample,
            out: (ho, wo, c_out),
        },
        ImageBackbone::ResNet50 => BlockShapes {
            conv1: cs(h, w, c_in, planes, 1, 1),
            conv2: cs(h, w, planes, planes, 3, stride),
            conv3: Some(cs(ho, wo, planes, c_out, 1, 1)),
            downsample,
            out: (ho, wo, c_out),
        },
    }
}

/// Spatial sizes and channels of the feature maps for an `h x w` image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImageDims {
    /// Stem output `(h, w)` (stride 2).
    pub stem: (usize, usize),
    /// C2..C5 `(h, w, c)` (strides 4, 8, 16, 32; C2 is also the pool size).
    pub stages: [(usize, usize, usize); 4],
    /// Element count of C2..C5.
    pub stage_lens: [usize; 4],
    /// Largest tensor other than C2..C5 (the work buffer length).
    pub work: usize,
    /// I4 `(h, w, D)`.
    pub i4: (usize, usize, usize),
    /// I8 `(h, w, D)`.
    pub i8: (usize, usize, usize),
}

/// [`ImageDims`] for a config and image size (saturating on overflow; the
/// forward rejects such sizes).
pub const fn image_dims(cfg: &Config, h: usize, w: usize) -> ImageDims {
    let (bb, width, d) = (cfg.backbone, cfg.image_width, cfg.d_model);
    let stem = (half(h), half(w));
    let mut work = vol(stem.0, stem.1, width);
    let (mut ch, mut cw, mut cc) = (half(stem.0), half(stem.1), width);
    work = max(work, vol(ch, cw, cc));
    let blocks = stage_blocks(bb);
    let mut stages = [(0, 0, 0); 4];
    let mut stage_lens = [0; 4];
    let mut s = 0;
    while s < 4 {
        let mut b = 0;
        while b < blocks[s] {
            let bs = block_shapes(bb, width, s, b, (ch, cw, cc));
            let (ho, wo, co) = bs.out;
            // conv1 output: at the output size for basic blocks, the input
            // size for bottlenecks (stride on conv2).
            let c1 = &bs.conv1;
            let c1_out = if c1.stride == 2 {
                vol(ho, wo, c1.c_out)
            } else {
                vol(c1.h, c1.w, c1.c_out)
            };
            work = max(work, c1_out);
            work = max(work, vol(ho, wo, bs.conv2.c_out));
            work = max(work, vol(ho, wo, co));
            ch = ho;
            cw = wo;
            cc = co;
            b += 1;
        }
        stages[s] = (ch, cw, cc);
        stage_lens[s] = vol(ch, cw, cc);
        work = max(work, vol(ch, cw, d));
        s += 1;
    }
    ImageDims {
        stem,
        stages,
        stage_lens,
        work,
        i4: (stages[0].0, stages[0].1, d),
        i8: (stages[1].0, stages[1].1, d),
    }
}

/// Exact scratch bytes [`image_encoder`] carves for element type `T`
/// (`f32` or `i8`), counted from an [`ARENA_ALIGN`](crate::arena::ARENA_ALIGN)
/// -aligned frame start: `C2 + C3 + C4 + C5 + 5 * work` elements in the
/// arena layout (see [`image_dims`]).
pub const fn image_encoder_scratch_bytes<T>(cfg: &Config, h: usize, w: usize) -> usize {
    image_encoder_plan::<T>(ArenaPlan::new(), cfg, h, w).bytes()
}

/// Appends [`image_encoder`]'s scratch frame to `plan` (for a component
/// that runs the encoder after allocating something else).
pub const fn image_encoder_plan<T>(plan: ArenaPlan, cfg: &Config, h: usize, w: usize) -> ArenaPlan {
    let d = image_dims(cfg, h, w);
    let inner = ArenaPlan::new()
        .slice::<T>(d.stage_lens[0])
        .slice::<T>(d.stage_lens[1])
        .slice::<T>(d.stage_lens[2])
        .slice::<T>(d.stage_lens[3])
        .slice::<T>(d.work)
        .slice::<T>(d.work)
        .slice::<T>(d.work)
        .slice::<T>(d.work)
        .slice::<T>(d.work);
    plan.frame(inner)
}

/// One convolution of the graph: what the weights loader / calibrator
/// needs to build the prepared layer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConvSpec {
    /// Layer (output) name.
    pub name: &'static str,
    /// Name of the input tensor.
    pub input: &'static str,
    /// Name of the fused residual tensor, if any.
    pub residual: Option<&'static str>,
    /// Geometry (bound to the image size).
    pub shape: Conv2dShape,
    /// Activation (ReLU or identity).
    pub act: Activation,
}

/// One FPN upsample-add of the graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UpsampleSpec {
    /// Output name.
    pub name: &'static str,
    /// Coarse input name.
    pub coarse: &'static str,
    /// Lateral input name.
    pub lateral: &'static str,
    /// Fine map size.
    pub shape: Upsample2xShape,
}

/// Every layer of the image encoder in execution order.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageGraph {
    /// Convolutions, in the order [`ImageWeights::convs`] must hold them.
    pub convs: heapless::Vec<ConvSpec, MAX_IMAGE_CONVS>,
    /// p4, p3, p2, in the order of [`ImageWeights::upsamples`].
    pub upsamples: [UpsampleSpec; FPN_UPSAMPLES],
    /// Sizes.
    pub dims: ImageDims,
}

/// Checks the image size against the config (`CapacityExceeded` for
/// `"image.width"` / `"image.height"` beyond `capacities.max_image`) and
/// that no size overflows.
fn check_image_size(cfg: &Config, h: usize, w: usize) -> Result<ImageDims> {
    let (max_w, max_h) = cfg.capacities.max_image;
    check_capacity("image.width", max_w, w)?;
    check_capacity("image.height", max_h, h)?;
    // The largest per-pixel width is max(W * 8 * expansion, D, 3); with
    // h, w bounded by the config this only fails for absurd configs.
    let widest = cfg
        .image_width
        .saturating_mul(8 * expansion(cfg.backbone))
        .max(cfg.d_model)
        .max(IMAGE_CHANNELS);
    checked_mul("image.size", checked_mul("image.size", h, w)?, widest)?;
    Ok(image_dims(cfg, h, w))
}

/// Calls `f` on every convolution of the graph, in execution order (the
/// one list [`image_graph`] and the forward's up-front weight check share).
fn for_each_conv<F: FnMut(ConvSpec) -> Result<()>>(
    cfg: &Config,
    dims: &ImageDims,
    h: usize,
    w: usize,
    mut push: F,
) -> Result<()> {
    let (bb, width, d) = (cfg.backbone, cfg.image_width, cfg.d_model);
    push(ConvSpec {
        name: "image.stem",
        input: IMAGE_INPUT,
        residual: None,
        shape: cs(h, w, IMAGE_CHANNELS, width, 7, 2),
        act: Activation::Relu,
    })?;
    let mut cur = (dims.stages[0].0, dims.stages[0].1, width);
    let mut cur_name: &'static str = "image.pool";
    let mut c_names: [&'static str; 4] = [""; 4];
    let blocks = stage_blocks(bb);
    for (s, names) in BLOCK_NAMES.iter().enumerate() {
        for (b, n) in names.iter().enumerate().take(blocks[s]) {
            let bs = block_shapes(bb, width, s, b, cur);
            let shortcut = match bs.downsample {
                Some(shape) => {
                    push(ConvSpec {
                        name: n[3],
                        input: cur_name,
                        residual: None,
                        shape,
                        act: Activation::Identity,
                    })?;
                    n[3]
                }
                None => cur_name,
            };
            push(ConvSpec {
                name: n[0],
                input: cur_name,
                residual: None,
                shape: bs.conv1,
                act: Activation::Relu,
            })?;
            let last = match bs.conv3 {
                None => {
                    push(ConvSpec {
                        name: n[1],
                        input: n[0],
                        residual: Some(shortcut),
                        shape: bs.conv2,
                        act: Activation::Relu,
                    })?;
                    n[1]
                }
                Some(c3) => {
                    push(ConvSpec {
                        name: n[1],
                        input: n[0],
                        residual: None,
                        shape: bs.conv2,
                        act: Activation::Relu,
                    })?;
                    push(ConvSpec {
                        name: n[2],
                        input: n[1],
                        residual: Some(shortcut),
                        shape: c3,
                        act: Activation::Relu,
                    })?;
                    n[2]
                }
            };
            cur = bs.out;
            cur_name = last;
        }
        c_names[s] = cur_name;
    }
    for lvl in (0..4).rev() {
        let (sh, sw, sc) = dims.stages[lvl];
        push(ConvSpec {
            name: LATERAL_NAMES[lvl],
            input: c_names[lvl],
            residual: None,
            shape: cs(sh, sw, sc, d, 1, 1),
            act: Activation::Identity,
        })?;
    }
    for (name, input, lvl) in [("image.i4", P_NAMES[0], 0), ("image.i8", P_NAMES[1], 1)] {
        let (sh, sw, _) = dims.stages[lvl];
        push(ConvSpec {
            name,
            input,
            residual: None,
            shape: cs(sh, sw, d, d, 3, 1),
            act: Activation::Identity,
        })?;
    }
    Ok(())
}

/// The graph description for an `h x w` image (shapes, names, dataflow).
///
/// Errors: `CapacityExceeded` as [`image_encoder`] for a too-large image.
pub fn image_graph(cfg: &Config, h: usize, w: usize) -> Result<ImageGraph> {
    let dims = check_image_size(cfg, h, w)?;
    let d = cfg.d_model;
    let mut convs: heapless::Vec<ConvSpec, MAX_IMAGE_CONVS> = heapless::Vec::new();
    for_each_conv(cfg, &dims, h, w, |c| {
        convs.push(c).map_err(|_| Error::CapacityExceeded {
            what: "image.convs",
            capacity: MAX_IMAGE_CONVS,
            requested: MAX_IMAGE_CONVS + 1,
        })
    })?;
    let up = |lvl: usize, coarse: &'static str| {
        let (sh, sw, _) = dims.stages[lvl];
        UpsampleSpec {
            name: P_NAMES[lvl],
            coarse,
            lateral: LATERAL_NAMES[lvl],
            shape: Upsample2xShape { h: sh, w: sw, c: d },
        }
    };
    let upsamples = [
        up(2, LATERAL_NAMES[3]),
        up(1, P_NAMES[2]),
        up(0, P_NAMES[1]),
    ];
    Ok(ImageGraph {
        convs,
        upsamples,
        dims,
    })
}

/// Multiply-accumulates of one image through every convolution (padded
/// taps counted, as [`Conv2dShape::macs`]; pool and upsample-adds not
/// counted), for throughput reports. Errors as [`image_graph`].
pub fn image_encoder_macs(cfg: &Config, h: usize, w: usize) -> Result<u64> {
    let dims = check_image_size(cfg, h, w)?;
    let mut macs = 0u64;
    for_each_conv(cfg, &dims, h, w, |c| {
        macs = macs.saturating_add(c.shape.macs());
        Ok(())
    })?;
    Ok(macs)
}

/// The prepared image-encoder layers of one backend (see the module docs
/// for the order).
pub struct ImageWeights<'m, B: Numerics> {
    /// Convolutions in execution order ([`ImageGraph::convs`]).
    pub convs: heapless::Vec<B::Conv2d<'m>, MAX_IMAGE_CONVS>,
    /// Upsample-adds p4, p3, p2.
    pub upsamples: heapless::Vec<B::UpsampleAdd<'m>, FPN_UPSAMPLES>,
}

impl<'m, B: Numerics> ImageWeights<'m, B> {
    /// An empty view (fill `convs` and `upsamples` in graph order).
    pub const fn new() -> Self {
        ImageWeights {
            convs: heapless::Vec::new(),
            upsamples: heapless::Vec::new(),
        }
    }
}

impl<'m, B: Numerics> Default for ImageWeights<'m, B> {
    fn default() -> Self {
        Self::new()
    }
}

/// One camera image, `h x w x 3` NHWC (f32: normalised RGB; int8: quantised
/// with the stem's input parameters).
#[derive(Clone, Copy, Debug)]
pub struct ImageInput<'a, T> {
    /// Pixels, `h * w * 3`.
    pub data: &'a [T],
    /// Height.
    pub h: usize,
    /// Width.
    pub w: usize,
}

/// The encoder outputs: I4 (`ceil(h/4) x ceil(w/4) x D`) and I8
/// (`ceil(h/8) x ceil(w/8) x D`); see [`ImageDims::i4`].
#[derive(Debug)]
pub struct ImageOutputs<'a, T> {
    /// Stride-4 map.
    pub i4: &'a mut [T],
    /// Stride-8 map.
    pub i8: &'a mut [T],
}

/// `buf[..n]`, or `CapacityExceeded` (a work buffer shorter than a tensor
/// would be a bug in [`image_dims`]; reported, never a panic).
fn head<T>(buf: &[T], n: usize) -> Result<&[T]> {
    buf.get(..n).ok_or(Error::CapacityExceeded {
        what: "image.scratch",
        capacity: buf.len(),
        requested: n,
    })
}

fn head_mut<T>(buf: &mut [T], n: usize) -> Result<&mut [T]> {
    let capacity = buf.len();
    buf.get_mut(..n).ok_or(Error::CapacityExceeded {
        what: "image.scratch",
        capacity,
        requested: n,
    })
}

/// Hands out the prepared convolutions in order, checking each against the
/// shape the graph expects.
struct Convs<'w, 'm, B: Numerics> {
    layers: &'w [B::Conv2d<'m>],
    next: usize,
}

impl<'w, 'm, B: Numerics> Convs<'w, 'm, B> {
    fn take(&mut self, name: &'static str, shape: &Conv2dShape) -> Result<&'w B::Conv2d<'m>> {
        let want = shape.validate()?;
        let layer = self.layers.get(self.next).ok_or(Error::ShapeMismatch {
            what: "image.weights.convs",
            expected: self.next + 1,
            got: self.layers.len(),
        })?;
        let got = B::conv2d_dims(layer);
        // The layer name says which conv is wrong; the sizes which way.
        check_len(name, want.weights_len, got.weights_len)?;
        check_len(name, want.input_len, got.input_len)?;
        check_len(name, want.output_len, got.output_len)?;
        check_len(name, want.out_h, got.out_h)?;
        self.next += 1;
        Ok(layer)
    }
}

/// Runs one conv and reports its output; returns its output length.
fn conv<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    convs: &mut Convs<'_, '_, B>,
    name: &'static str,
    shape: &Conv2dShape,
    (input, residual): (&[B::Elem], Option<&[B::Elem]>),
    out: &mut [B::Elem],
) -> Result<usize> {
    let layer = convs.take(name, shape)?;
    let d = B::conv2d_dims(layer);
    let out = head_mut(out, d.output_len)?;
    B::conv2d(ctx.exec, layer, Conv2dIn { input, residual }, out)?;
    let shape = [d.out_h, d.out_w, shape.c_out];
    ctx.observe::<B>(name, layer.out_params(), out, &shape);
    Ok(d.output_len)
}

/// Scratch of one residual block.
struct BlockScratch<'s, T> {
    t1: &'s mut [T],
    t2: &'s mut [T],
    sc: &'s mut [T],
}

fn block<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    convs: &mut Convs<'_, '_, B>,
    (names, bs): (&[&'static str; 4], &BlockShapes),
    input: &[B::Elem],
    out: &mut [B::Elem],
    s: &mut BlockScratch<'_, B::Elem>,
) -> Result<()> {
    let shortcut: &[B::Elem] = match &bs.downsample {
        Some(ds) => {
            let n = conv(ctx, convs, names[3], ds, (input, None), s.sc)?;
            head(s.sc, n)?
        }
        None => input,
    };
    let n1 = conv(ctx, convs, names[0], &bs.conv1, (input, None), s.t1)?;
    let t1 = head(s.t1, n1)?;
    match &bs.conv3 {
        None => {
            conv(ctx, convs, names[1], &bs.conv2, (t1, Some(shortcut)), out)?;
        }
        Some(c3) => {
            let n2 = conv(ctx, convs, names[1], &bs.conv2, (t1, None), s.t2)?;
            let t2 = head(s.t2, n2)?;
            conv(ctx, convs, names[2], c3, (t2, Some(shortcut)), out)?;
        }
    }
    Ok(())
}

/// FPN level `lvl`'s `P = lateral + upsample2x(coarse)` with the next
/// prepared upsample-add, observed as `image.fpn.p{lvl + 2}`.
fn fpn_up<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    layer: Option<&B::UpsampleAdd<'_>>,
    (dims, lvl): (&ImageDims, usize),
    (coarse, lateral): (&[B::Elem], &[B::Elem]),
    out: &mut [B::Elem],
) -> Result<()> {
    let layer = layer.ok_or(Error::ShapeMismatch {
        what: "image.weights.upsamples",
        expected: FPN_UPSAMPLES,
        got: 0,
    })?;
    let (sh, sw, _) = dims.stages[lvl];
    let d = dims.i4.2;
    let shape = Upsample2xShape { h: sh, w: sw, c: d };
    let o = head_mut(out, sh * sw * d)?;
    let x = UpsampleIn {
        shape: &shape,
        coarse,
        lateral,
    };
    B::upsample2x_add(ctx.exec, layer, x, o)?;
    ctx.observe::<B>(P_NAMES[lvl], layer.out_params(), o, &[sh, sw, d]);
    Ok(())
}

#[derive(Clone, Copy)]
enum Src {
    A,
    B,
    Prev,
}

/// Runs the camera network on one image: `out.i4` and `out.i8` receive the
/// FPN maps; every layer output is reported to `ctx.obs` (names in the
/// module docs). Scratch comes from one frame of `ctx.arena`, released on
/// return ([`image_encoder_scratch_bytes`] bytes).
///
/// Errors (all checked before any work): `CapacityExceeded` for
/// `"image.width"` / `"image.height"` beyond `config.capacities.max_image`;
/// `ShapeMismatch` for `"image.input"` (`h * w * 3`), `"image.i4"`,
/// `"image.i8"`, `"image.weights.convs"` / `"image.weights.upsamples"`
/// (layer counts), and, named after the layer, a prepared layer whose sizes
/// do not match the graph; `ArenaTooSmall` with the exact total; the
/// kernels' errors (e.g. an int8 residual that was not prepared).
pub fn image_encoder<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    cfg: &Config,
    weights: &ImageWeights<'_, B>,
    image: ImageInput<'_, B::Elem>,
    out: ImageOutputs<'_, B::Elem>,
) -> Result<()> {
    let (h, w) = (image.h, image.w);
    let dims = check_image_size(cfg, h, w)?;
    check_len("image.input", h * w * IMAGE_CHANNELS, image.data.len())?;
    let (i4h, i4w, d) = dims.i4;
    let (i8h, i8w, _) = dims.i8;
    check_len("image.i4", i4h * i4w * d, out.i4.len())?;
    check_len("image.i8", i8h * i8w * d, out.i8.len())?;
    check_len(
        "image.weights.convs",
        image_conv_count(cfg.backbone),
        weights.convs.len(),
    )?;
    check_len(
        "image.weights.upsamples",
        FPN_UPSAMPLES,
        weights.upsamples.len(),
    )?;
    // Every prepared layer against the graph, before any work.
    let mut pre = Convs::<B> {
        layers: &weights.convs,
        next: 0,
    };
    for_each_conv(cfg, &dims, h, w, |c| pre.take(c.name, &c.shape).map(|_| ()))?;
    let (bb, width) = (cfg.backbone, cfg.image_width);

    let mut frame = ctx.arena.frame();
    let mut cbuf = [
        frame.alloc::<B::Elem>(dims.stage_lens[0])?,
        frame.alloc::<B::Elem>(dims.stage_lens[1])?,
        frame.alloc::<B::Elem>(dims.stage_lens[2])?,
        frame.alloc::<B::Elem>(dims.stage_lens[3])?,
    ];
    let a = frame.alloc::<B::Elem>(dims.work)?;
    let b = frame.alloc::<B::Elem>(dims.work)?;
    let mut s = BlockScratch {
        t1: frame.alloc::<B::Elem>(dims.work)?,
        t2: frame.alloc::<B::Elem>(dims.work)?,
        sc: frame.alloc::<B::Elem>(dims.work)?,
    };
    let ctx = &mut Ctx::new(ctx.exec, &mut frame, &mut *ctx.obs);
    let mut convs = Convs::<B> {
        layers: &weights.convs,
        next: 0,
    };

    // Stem: conv 7x7 s2 + ReLU into t1, max-pool into a (the pool keeps
    // the stem's output parameters).
    let stem_shape = cs(h, w, IMAGE_CHANNELS, width, 7, 2);
    let stem_len = conv(
        ctx,
        &mut convs,
        "image.stem",
        &stem_shape,
        (image.data, None),
        s.t1,
    )?;
    // Checked above: the first layer is the stem.
    let (sd, stem_params) = match weights.convs.first() {
        Some(l) => (B::conv2d_dims(l), l.out_params()),
        None => {
            return Err(Error::InvalidParameter {
                what: "image.weights.convs",
                reason: "no stem",
            })
        }
    };
    let pool = MaxPool2dShape::resnet_stem(sd.out_h, sd.out_w, width);
    let (ph, pw, _, plen) = pool.validate()?;
    {
        let p = head_mut(a, plen)?;
        B::max_pool(ctx.exec, &pool, head(s.t1, stem_len)?, p)?;
        ctx.observe::<B>("image.pool", stem_params, p, &[ph, pw, width]);
    }

    // Stages: block outputs ping-pong between a and b; the last block of
    // stage s writes C_{s+2} (cbuf[s]).
    let blocks = stage_blocks(bb);
    let mut cur = (ph, pw, width);
    for (st, names) in BLOCK_NAMES.iter().enumerate() {
        let (lo, hi) = cbuf.split_at_mut(st);
        let prev: &[B::Elem] = match lo.last() {
            Some(p) => p,
            None => &[],
        };
        let cbuf_cur: &mut [B::Elem] = match hi.first_mut() {
            Some(c) => c,
            None => &mut [],
        };
        let mut src = if st == 0 { Src::A } else { Src::Prev };
        let n = blocks[st];
        for (bi, bn) in names.iter().enumerate().take(n) {
            let bs = block_shapes(bb, width, st, bi, cur);
            let in_len = cur.0 * cur.1 * cur.2;
            let last = bi + 1 == n;
            let (input, out): (&[B::Elem], &mut [B::Elem]) = match (src, last) {
                (Src::A, false) => (head(a, in_len)?, &mut b[..]),
                (Src::A, true) => (head(a, in_len)?, &mut cbuf_cur[..]),
                (Src::B, false) => (head(b, in_len)?, &mut a[..]),
                (Src::B, true) => (head(b, in_len)?, &mut cbuf_cur[..]),
                (Src::Prev, false) => (head(prev, in_len)?, &mut a[..]),
                (Src::Prev, true) => (head(prev, in_len)?, &mut cbuf_cur[..]),
            };
            block(ctx, &mut convs, (bn, &bs), input, out, &mut s)?;
            src = match src {
                Src::A => Src::B,
                Src::B | Src::Prev => Src::A,
            };
            cur = bs.out;
        }
    }

    // FPN. lateral5 (= P5) -> a; lateral4 -> t1, P4 -> b; lateral3 -> t1,
    // P3 -> t2; lateral2 -> t1, P2 -> sc; I4 = out(P2), I8 = out(P3).
    let [c2, c3, c4, c5] = cbuf;
    let lat = |lvl: usize| {
        let (sh, sw, sc) = dims.stages[lvl];
        cs(sh, sw, sc, d, 1, 1)
    };
    let len = |lvl: usize| dims.stages[lvl].0 * dims.stages[lvl].1 * d;
    let ups = &mut weights.upsamples.iter();
    let c5v = head(c5, dims.stage_lens[3])?;
    conv(ctx, &mut convs, LATERAL_NAMES[3], &lat(3), (c5v, None), a)?;
    let c4v = head(c4, dims.stage_lens[2])?;
    conv(
        ctx,
        &mut convs,
        LATERAL_NAMES[2],
        &lat(2),
        (c4v, None),
        s.t1,
    )?;
    let io = (head(a, len(3))?, head(s.t1, len(2))?);
    fpn_up::<B, _, _>(ctx, ups.next(), (&dims, 2), io, b)?;
    let c3v = head(c3, dims.stage_lens[1])?;
    conv(
        ctx,
        &mut convs,
        LATERAL_NAMES[1],
        &lat(1),
        (c3v, None),
        s.t1,
    )?;
    let io = (head(b, len(2))?, head(s.t1, len(1))?);
    fpn_up::<B, _, _>(ctx, ups.next(), (&dims, 1), io, s.t2)?;
    let c2v = head(c2, dims.stage_lens[0])?;
    conv(
        ctx,
        &mut convs,
        LATERAL_NAMES[0],
        &lat(0),
        (c2v, None),
        s.t1,
    )?;
    let io = (head(s.t2, len(1))?, head(s.t1, len(0))?);
    fpn_up::<B, _, _>(ctx, ups.next(), (&dims, 0), io, s.sc)?;
    let p2 = head(s.sc, len(0))?;
    let p3 = head(s.t2, len(1))?;
    let (s2h, s2w, _) = dims.stages[0];
    let (s3h, s3w, _) = dims.stages[1];
    let i4 = cs(s2h, s2w, d, d, 3, 1);
    conv(ctx, &mut convs, "image.i4", &i4, (p2, None), out.i4)?;
    let i8 = cs(s3h, s3w, d, d, 3, 1);
    conv(ctx, &mut convs, "image.i8", &i8, (p3, None), out.i8)?;
    Ok(())
}

/// Appends the int8 load bytes of the image encoder for `h x w` images to
/// `plan` (one conv load per convolution; f32 loads carve nothing).
pub const fn image_load_plan(
    plan: ArenaPlan,
    cfg: &Config,
    h: usize,
    w: usize,
    int8: bool,
) -> ArenaPlan {
    if !int8 {
        return plan;
    }
    // Replays `for_each_conv`'s c_out sequence with const arithmetic
    // (saturating, as `block_shapes`: no overflow for absurd widths).
    let d = cfg.d_model;
    let width = cfg.image_width;
    let mut plan = conv2d_load_plan(plan, width);
    let blocks = stage_blocks(cfg.backbone);
    let exp = expansion(cfg.backbone);
    let mut c_prev = width;
    let mut s = 0;
    while s < 4 {
        let planes = width.saturating_mul(1 << s);
        let c_out = planes.saturating_mul(exp);
        let mut b = 0;
        while b < blocks[s] {
            let stride = if s > 0 && b == 0 { 2 } else { 1 };
            if stride != 1 || c_prev != c_out {
                plan = conv2d_load_plan(plan, c_out);
            }
            plan = conv2d_load_plan(plan, planes);
            if exp == 1 {
                plan = conv2d_load_plan(plan, c_out);
            } else {
                plan = conv2d_load_plan(plan, planes);
                plan = conv2d_load_plan(plan, c_out);
            }
            c_prev = c_out;
            b += 1;
        }
        s += 1;
    }
    // 4 laterals + I4 + I8, all D wide.
    let mut i = 0;
    while i < 6 {
        plan = conv2d_load_plan(plan, d);
        i += 1;
    }
    let _ = (h, w);
    plan
}

/// Loads the image encoder for `h x w` images from `m` (tensor names =
/// layer names + `.weight` / `.bias`, see [`crate::model`]; the int8
/// image input parameters are `image.input.qparams`). Prepared convs are
/// bound to `h x w` ([`image_graph`]).
pub fn load_image_encoder<'m, B: Load>(
    m: &crate::model::Model<'m>,
    arena: &mut Arena<'m>,
    h: usize,
    w: usize,
) -> Result<ImageWeights<'m, B>> {
    let cfg = *m.config();
    let graph = image_graph(&cfg, h, w)?;
    let mut weights = ImageWeights::<B>::new();
    // Output params by tensor name, in graph order (a short linear list).
    let mut params: heapless::Vec<(&'static str, B::Params), { MAX_IMAGE_CONVS + 8 }> =
        heapless::Vec::new();
    let full = |what| Error::CapacityExceeded {
        what,
        capacity: MAX_IMAGE_CONVS + 8,
        requested: MAX_IMAGE_CONVS + 9,
    };
    let push = |params: &mut heapless::Vec<_, { MAX_IMAGE_CONVS + 8 }>, name, p| {
        params.push((name, p)).map_err(|_| full("image.load"))
    };
    push(
        &mut params,
        IMAGE_INPUT,
        <B as Load>::tensor_params(m, IMAGE_INPUT)?,
    )?;
    let find = |params: &[(&'static str, B::Params)], name: &str| {
        params
            .iter()
            .rev()
            .find(|(n, _)| *n == name)
            .map(|(_, p)| *p)
            .ok_or(Error::InvalidParameter {
                what: "image.load",
                reason: "a layer input is not produced before it",
            })
    };
    let mut up = 0usize;
    for c in graph.convs.iter() {
        // The max-pool keeps the stem's parameters.
        if c.input == "image.pool" && find(&params, "image.pool").is_err() {
            let p = find(&params, "image.stem")?;
            push(&mut params, "image.pool", p)?;
        }
        // FPN: p4 / p3 / p2 are produced between the laterals.
        while up < FPN_UPSAMPLES && find(&params, c.input).is_err() {
            let u = &graph.upsamples[up];
            let (coarse, lateral) = (find(&params, u.coarse)?, find(&params, u.lateral)?);
            let layer = <B as Load>::upsample_add(m, u.name, coarse, lateral)?;
            push(&mut params, u.name, layer.out_params())?;
            let full = |_| full("image.weights.upsamples");
            weights.upsamples.push(layer).map_err(full)?;
            up += 1;
        }
        let input = find(&params, c.input)?;
        let residual = match c.residual {
            Some(r) => Some(find(&params, r)?),
            None => None,
        };
        let layer = <B as Load>::conv2d(m, arena, c.name, c.shape, input, residual, c.act)?;
        push(&mut params, c.name, layer.out_params())?;
        let full = |_| full("image.weights.convs");
        weights.convs.push(layer).map_err(full)?;
    }
    // I4 and I8 read p2 and p3, so every upsample-add was loaded above.
    check_len("image.weights.upsamples", FPN_UPSAMPLES, up)?;
    Ok(weights)
}
