//! What the Cortex-M4F smoke firmware (`firmware/`) must print (`fourd
//! firmware-expect`). Runs the smoke
//! clips of [`fourd_core::engine::smoke`] through the host int8 engine
//! with the same blob, the same engine setup (config check, one executor
//! part, `SingleThread`) and prints the same `checksum ...` lines, so
//! `firmware/run.sh` can compare them byte for byte.

use fourd_core::arena::ARENA_ALIGN;
use fourd_core::config::Config;
use fourd_core::engine::checksum::{combine_checksums, output_checksum, LayerChecksum};
use fourd_core::engine::smoke::{
    smoke_camera, smoke_camera_rgb, smoke_clip, smoke_fits, smoke_scan_points, SMOKE_CLIPS,
    SMOKE_POINTS, SMOKE_RGB_BYTES,
};
use fourd_core::engine::Engine;
use fourd_core::exec::{SingleThread, WithIsa};
use fourd_core::graph::backend::I8Backend;
use fourd_core::isa::Isa;
use fourd_core::model::Model;
use fourd_quant::AlignedBytes;

/// Executor parts the firmware plans for (one core).
pub const FIRMWARE_PARTS: usize = 1;

/// The smoke run's results.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SmokeRun {
    /// Output checksum per clip.
    pub clips: Vec<u32>,
    /// [`LayerChecksum`] (hash, layer count) of every layer output per clip.
    pub layers: Vec<(u32, usize)>,
    /// Their combined checksum.
    pub combined: u32,
    /// Exact arena bytes of the engine.
    pub arena_bytes: usize,
}

impl SmokeRun {
    /// The lines the firmware prints for the same run (per clip `checksum
    /// clip K: 0x........` and `checksum layers clip K: 0x........ (N
    /// layers)`, then `checksum combined: 0x........`).
    pub fn checksum_lines(&self) -> String {
        let mut s = String::new();
        for (k, (c, (l, n))) in self.clips.iter().zip(&self.layers).enumerate() {
            s.push_str(&format!("checksum clip {k}: {c:#010x}\n"));
            s.push_str(&format!(
                "checksum layers clip {k}: {l:#010x} ({n} layers)\n"
            ));
        }
        s.push_str(&format!("checksum combined: {:#010x}", self.combined));
        s
    }
}

/// Runs the smoke clips on the int8 engine of the blob `bytes` (any
/// alignment) built for `cfg`, its kernels on the compiled ISA (what the
/// firmware's `SingleThread` runs). Errors name the blob (`what`) and the
/// engine error.
pub fn run_smoke(bytes: &[u8], cfg: &Config, what: &str) -> Result<SmokeRun, String> {
    run_smoke_on(bytes, cfg, what, Isa::compiled())
}

/// [`run_smoke`] with the kernels on `isa` (one part on the calling thread,
/// as on the firmware): every ISA must give the same lines.
pub fn run_smoke_on(bytes: &[u8], cfg: &Config, what: &str, isa: Isa) -> Result<SmokeRun, String> {
    let exec = WithIsa {
        exec: SingleThread,
        isa,
    };
    let aligned = AlignedBytes::new(bytes);
    let model = Model::from_bytes(aligned.as_slice())
        .map_err(|e| format!("{what}: not a valid model blob: {e:?}"))?;
    if let Some(field) = cfg.first_difference(model.config()) {
        return Err(format!(
            "{what}: blob is for another config than {} ({field} differs): \
             calibrate it with --config {}",
            cfg.name, cfg.name
        ));
    }
    smoke_fits(cfg)
        .map_err(|e| format!("config {} cannot run the smoke clips: {e:?}", cfg.name))?;
    let arena_bytes = Engine::<I8Backend>::arena_bytes_for(cfg, FIRMWARE_PARTS);
    let mut arena = vec![0u8; arena_bytes + ARENA_ALIGN];
    let mut eng = Engine::<I8Backend>::with_parts(&model, &mut arena, FIRMWARE_PARTS)
        .map_err(|e| format!("{what}: engine: {e:?}"))?;
    let mut cur = vec![[0.0f32; 4]; SMOKE_POINTS];
    let mut prev = vec![[0.0f32; 4]; SMOKE_POINTS];
    let mut rgb = vec![0u8; SMOKE_RGB_BYTES];
    let mut clips = Vec::with_capacity(SMOKE_CLIPS);
    let mut layers = Vec::with_capacity(SMOKE_CLIPS);
    for k in 0..SMOKE_CLIPS {
        std::mem::swap(&mut cur, &mut prev);
        smoke_scan_points(k, &mut cur).map_err(|e| format!("smoke clip {k}: {e:?}"))?;
        smoke_camera_rgb(k, &mut rgb).map_err(|e| format!("smoke clip {k}: {e:?}"))?;
        let cams = [smoke_camera(&rgb)];
        let clip =
            smoke_clip(k, &cur, &prev, &cams).map_err(|e| format!("smoke clip {k}: {e:?}"))?;
        let mut obs = LayerChecksum::new();
        let out = eng
            .step_observed(&clip, &exec, &mut obs)
            .map_err(|e| format!("{what}: step {k}: {e:?}"))?;
        clips.push(output_checksum(&out));
        layers.push((obs.hash, obs.layers));
    }
    Ok(SmokeRun {
        combined: combine_checksums(&clips),
        clips,
        layers,
        arena_bytes,
    })
}
