//! The camera half of a step: checks each camera, builds its
//! [`PinholeCamera`], and gives its I4 / I8 maps as backend elements, from
//! the image encoder (RGB input) or from precomputed f32 maps.

use crate::arena::ArenaPlan;
use crate::config::Config;
use crate::engine::clip::{CameraData, CameraInput};
use crate::error::{check_len, Result};
use crate::exec::Executor;
use crate::graph::backend::{Numerics, Observer};
use crate::graph::ctx::Ctx;
use crate::graph::image::{
    image_dims, image_encoder, image_encoder_plan, ImageInput, ImageOutputs, ImageWeights,
    IMAGE_CHANNELS, IMAGE_INPUT,
};
use crate::kernels::bilinear::MapGeometry;
use crate::kernels::projection::PinholeCamera;

/// ImageNet mean of the RGB normalisation `(x / 255 - mean) / std`.
pub const RGB_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet standard deviation of the RGB normalisation.
pub const RGB_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// The parameters of the camera network's input and outputs.
#[derive(Clone, Copy, Debug)]
pub struct CameraParams<P> {
    /// `image.input`.
    pub input: P,
    /// `image.i4`.
    pub i4: P,
    /// `image.i8`.
    pub i8: P,
}

/// The image size every camera of an engine has (the config's
/// `capacities.max_image`, as `(width, height)`).
pub const fn camera_size(cfg: &Config) -> (usize, usize) {
    cfg.capacities.max_image
}

/// `(i4 geometry, i8 geometry)` of one camera's maps.
pub const fn map_geometry(cfg: &Config) -> (MapGeometry, MapGeometry) {
    let (w, h) = camera_size(cfg);
    let d = image_dims(cfg, h, w);
    (
        MapGeometry {
            height: d.i4.0,
            width: d.i4.1,
            channels: d.i4.2,
            stride: 4,
        },
        MapGeometry {
            height: d.i8.0,
            width: d.i8.1,
            channels: d.i8.2,
            stride: 8,
        },
    )
}

/// Element counts of one camera's I4 and I8 maps.
pub const fn map_lens(cfg: &Config) -> (usize, usize) {
    let (a, b) = map_geometry(cfg);
    (
        a.height * a.width * a.channels,
        b.height * b.width * b.channels,
    )
}

/// Exact scratch of [`camera_maps`] for element type `T` (one frame: the
/// quantised image, then the encoder's frame).
pub const fn camera_maps_plan<T>(plan: ArenaPlan, cfg: &Config) -> ArenaPlan {
    let (w, h) = camera_size(cfg);
    plan.frame(image_encoder_plan::<T>(
        ArenaPlan::new().slice::<T>(w * h * IMAGE_CHANNELS),
        cfg,
        h,
        w,
    ))
}

/// Checks a camera (size = the config's image size; a singular or
/// non-finite matrix or a non-rigid extrinsic is the projection module's
/// named error) and returns its projection.
pub fn check_camera(cfg: &Config, cam: &CameraInput<'_>) -> Result<PinholeCamera> {
    let (w, h) = camera_size(cfg);
    check_len("camera.width", w, cam.width as usize)?;
    check_len("camera.height", h, cam.height as usize)?;
    let (l4, l8) = map_lens(cfg);
    match cam.data {
        CameraData::Rgb(px) => check_len("camera.rgb", w * h * IMAGE_CHANNELS, px.len())?,
        CameraData::Features { i4, i8 } => {
            check_len("camera.i4", l4, i4.len())?;
            check_len("camera.i8", l8, i8.len())?;
        }
    }
    PinholeCamera::new(cam.intrinsic, cam.lidar_to_camera, cam.width, cam.height)
}

/// Fills `i4` / `i8` with the camera's maps: runs the image encoder on RGB
/// (the normalised image observed as `image.input`, then `image.*`, once
/// per camera in camera order) or converts
/// precomputed f32 maps with the `image.i4` / `image.i8` parameters
/// (observed under those names after conversion).
pub fn camera_maps<B: Numerics, E: Executor, O: Observer>(
    ctx: &mut Ctx<'_, '_, E, O>,
    cfg: &Config,
    (weights, params): (&ImageWeights<'_, B>, &CameraParams<B::Params>),
    cam: &CameraInput<'_>,
    (i4, i8): (&mut [B::Elem], &mut [B::Elem]),
) -> Result<()> {
    let (w, h) = camera_size(cfg);
    let (l4, l8) = map_lens(cfg);
    check_len("camera.i4", l4, i4.len())?;
    check_len("camera.i8", l8, i8.len())?;
    match cam.data {
        CameraData::Features { i4: f4, i8: f8 } => {
            check_len("camera.i4", l4, f4.len())?;
            check_len("camera.i8", l8, f8.len())?;
            for (q, &x) in i4.iter_mut().zip(f4) {
                *q = B::from_real(params.i4, x);
            }
            for (q, &x) in i8.iter_mut().zip(f8) {
                *q = B::from_real(params.i8, x);
            }
            // Observed as the encoder's outputs would be (calibration
            // ranges for the maps an external camera network delivers).
            let (g4, g8) = map_geometry(cfg);
            let shape = |g: MapGeometry| [g.height, g.width, g.channels];
            ctx.observe::<B>("image.i4", params.i4, i4, &shape(g4));
            ctx.observe::<B>("image.i8", params.i8, i8, &shape(g8));
            Ok(())
        }
        CameraData::Rgb(px) => {
            check_len("camera.rgb", w * h * IMAGE_CHANNELS, px.len())?;
            let mut f = ctx.arena.frame();
            let img = f.alloc::<B::Elem>(w * h * IMAGE_CHANNELS)?;
            for (k, (q, &p)) in img.iter_mut().zip(px).enumerate() {
                let c = k % IMAGE_CHANNELS;
                let x = (p as f32 / 255.0 - RGB_MEAN[c]) / RGB_STD[c];
                *q = B::from_real(params.input, x);
            }
            let ctx = &mut Ctx::new(ctx.exec, &mut f, &mut *ctx.obs);
            let shape = [h, w, IMAGE_CHANNELS];
            ctx.observe::<B>(IMAGE_INPUT, params.input, img, &shape);
            let input = ImageInput { data: img, h, w };
            image_encoder::<B, _, _>(ctx, cfg, weights, input, ImageOutputs { i4, i8 })
        }
    }
}
