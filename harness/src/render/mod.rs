//! Pictures for the `fourd demo` / `fourd eval` reports: bird's-eye views
//! of labelled scans side by side ([`bev_panel_png`]) and a per-layer SQNR
//! bar chart ([`sqnr_chart_png`]), both as PNG bytes.
//!
//! Points, rings and bars are rasterised exactly (no anti-aliasing, so a
//! pixel's colour is a class colour and tests can sample it); the chart's
//! axes, grid and bars are plotters' bitmap backend. Text is drawn with
//! ab_glyph from the embedded DejaVu Sans Condensed font
//! (`harness/assets`, Bitstream Vera licence): nothing depends on system
//! fonts or fontconfig. Not through plotters' text: its `ttf` fonts come
//! from the system (fontconfig), and its `ab_glyph` renderer (0.3.7) drops
//! each glyph's left side bearing, which spaces digits unevenly ("1 0 m").

mod bev;
mod chart;
pub mod palette;
pub mod pictures;

pub use bev::{
    bev_panel_png, screen_axes, Panel, GAP, LEGEND_W, MARGIN, MAX_PANEL_PX, MIN_PANEL_PX, TITLE_H,
};
pub use chart::{sqnr_chart_png, BAR, EXACT, HIGHLIGHT, THRESHOLD_LINE};

use std::sync::OnceLock;

/// The embedded font (DejaVu Sans Condensed).
static FONT_BYTES: &[u8] = include_bytes!("../../assets/DejaVuSansCondensed.ttf");

/// The parsed embedded font.
pub(crate) fn font() -> Result<&'static ab_glyph::FontRef<'static>, String> {
    static FONT: OnceLock<Result<ab_glyph::FontRef<'static>, String>> = OnceLock::new();
    FONT.get_or_init(|| {
        ab_glyph::FontRef::try_from_slice(FONT_BYTES)
            .map_err(|_| "the embedded font DejaVuSansCondensed.ttf does not parse".to_string())
    })
    .as_ref()
    .map_err(Clone::clone)
}

/// An RGB image being drawn: row-major, 3 bytes a pixel.
pub(crate) struct Canvas {
    pub(crate) width: u32,
    pub(crate) height: u32,
    pub(crate) rgb: Vec<u8>,
}

impl Canvas {
    pub(crate) fn new(width: u32, height: u32, fill: [u8; 3]) -> Self {
        let rgb = fill.repeat(width as usize * height as usize);
        Canvas { width, height, rgb }
    }

    /// Sets pixel `(x, y)`; outside the image does nothing (callers clip
    /// to their own regions first).
    pub(crate) fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u64) < self.width as u64 && (y as u64) < self.height as u64 {
            let i = (y as usize * self.width as usize + x as usize) * 3;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Fills the rectangle `[x0, x1) x [y0, y1)` (clipped to the image).
    pub(crate) fn fill(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
        for y in y0.max(0)..y1.min(self.height as i64) {
            for x in x0.max(0)..x1.min(self.width as i64) {
                self.put(x, y, c);
            }
        }
    }

    /// Mixes `c` into pixel `(x, y)` with weight `alpha` (outside: nothing).
    pub(crate) fn blend(&mut self, x: i64, y: i64, c: [u8; 3], alpha: f32) {
        if x >= 0 && y >= 0 && (x as u64) < self.width as u64 && (y as u64) < self.height as u64 {
            let i = (y as usize * self.width as usize + x as usize) * 3;
            for (d, s) in self.rgb[i..i + 3].iter_mut().zip(c) {
                *d = (*d as f32 * (1.0 - alpha) + s as f32 * alpha).round() as u8;
            }
        }
    }

    /// Encodes the canvas as PNG.
    pub(crate) fn png(self) -> Result<Vec<u8>, String> {
        let img = image::RgbImage::from_raw(self.width, self.height, self.rgb)
            .ok_or("internal: canvas buffer does not match its size")?;
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Png)
            .map_err(|e| format!("encoding PNG: {e}"))?;
        Ok(out.into_inner())
    }
}

/// Text drawing onto a [`Canvas`] (ab_glyph, embedded font, coverage
/// blended over what is there).
pub(crate) mod text {
    use ab_glyph::{point, Font, PxScale, ScaleFont};

    use super::{font, Canvas};

    /// Horizontal anchor of a [`Label`]'s `x`.
    #[derive(Clone, Copy, PartialEq, Eq)]
    pub(crate) enum Anchor {
        Left,
        Centre,
        Right,
    }

    /// One piece of text: `x` per `anchor`, `y` the top of the line.
    pub(crate) struct Label {
        pub(crate) x: i32,
        pub(crate) y: i32,
        /// Pixel height of the line (ascent + descent).
        pub(crate) size: f32,
        pub(crate) colour: [u8; 3],
        pub(crate) text: String,
        pub(crate) anchor: Anchor,
    }

    /// Width in pixels of `text` at `size` (advances and kerning).
    pub(crate) fn width(text: &str, size: f32) -> Result<u32, String> {
        let f = font()?.as_scaled(PxScale::from(size));
        let mut w = 0.0;
        let mut prev = None;
        for c in text.chars() {
            let id = f.glyph_id(c);
            if let Some(p) = prev {
                w += f.kern(p, id);
            }
            w += f.h_advance(id);
            prev = Some(id);
        }
        Ok(w.ceil().max(0.0) as u32)
    }

    /// Draws `labels` onto `canvas` (clipped to it).
    pub(crate) fn draw(canvas: &mut Canvas, labels: &[Label]) -> Result<(), String> {
        for l in labels {
            let (x, y) = (l.x as i64, l.y as i64);
            render(l, |dx, dy, cov| canvas.blend(x + dx, y + dy, l.colour, cov))?;
        }
        Ok(())
    }

    /// Draws `label` turned a quarter left (reading upwards): `x` is the
    /// left edge of the line, `y` where the anchor falls along it.
    pub(crate) fn draw_vertical(canvas: &mut Canvas, label: &Label) -> Result<(), String> {
        let (x, y) = (label.x as i64, label.y as i64);
        render(label, |dx, dy, cov| {
            canvas.blend(x + dy, y - dx, label.colour, cov)
        })
    }

    /// Rasterises `l` with its anchor at the origin, the line's top at
    /// y = 0; calls `put(dx, dy, coverage)` per covered pixel.
    fn render(l: &Label, mut put: impl FnMut(i64, i64, f32)) -> Result<(), String> {
        let raw = font()?;
        let f = raw.as_scaled(PxScale::from(l.size));
        let w = width(&l.text, l.size)? as f32;
        let mut pen = match l.anchor {
            Anchor::Left => 0.0,
            Anchor::Centre => -(w / 2.0).round(),
            Anchor::Right => -w,
        };
        let baseline = f.ascent().round();
        let mut prev = None;
        for c in l.text.chars() {
            let id = f.glyph_id(c);
            if let Some(p) = prev {
                pen += f.kern(p, id);
            }
            let glyph = id.with_scale_and_position(l.size, point(pen, baseline));
            if let Some(outline) = raw.outline_glyph(glyph) {
                let b = outline.px_bounds();
                outline.draw(|x, y, cov| {
                    put(
                        b.min.x as i64 + x as i64,
                        b.min.y as i64 + y as i64,
                        cov.clamp(0.0, 1.0),
                    )
                });
            }
            pen += f.h_advance(id);
            prev = Some(id);
        }
        Ok(())
    }
}
