//! Bird's-eye views of labelled scans, panels side by side with a legend.
//!
//! Layout (all pixels): a [`MARGIN`] around everything; panel `i` is the
//! `size_px` square at `x = MARGIN + i * (size_px + GAP)`, `y = TITLE_H`
//! (its title centred in the band above it); the legend column,
//! [`LEGEND_W`] wide, starts after the last panel's gap. The image is
//! `2 * MARGIN + n * (size_px + GAP) + LEGEND_W` wide and
//! `TITLE_H + max(size_px, legend height) + MARGIN` high.
//!
//! Inside a panel the sensor sits at the centre and forward points up
//! ([`screen_axes`]): metre `(right, forward)` lands on column
//! `floor((right + extent) * s)`, row `floor((extent - forward) * s)`
//! with `s = size_px / (2 * extent)`. Each point is a square of
//! `max(1, round(size_px / 300))` pixels whose top-left corner is that
//! pixel shifted up-left by `(side - 1) / 2`, so the pixel itself is
//! always covered. Points are drawn ignore first, then stuff, then things,
//! each lowest first, so the top-down view shows the highest surface and
//! objects stay on top of the ground around them.

use fourd_core::config::ClassSet;

use super::palette::{class_colour, instance_colour, IGNORE};
use super::text::{self, Anchor, Label};
use super::Canvas;
use crate::metrics::classes::{class_name, decode, is_thing};

/// Outer margin, pixels.
pub const MARGIN: u32 = 8;
/// Gap between panels (and before the legend), pixels.
pub const GAP: u32 = 8;
/// Height of the title band above the panels, pixels.
pub const TITLE_H: u32 = 30;
/// Width of the legend column, pixels.
pub const LEGEND_W: u32 = 196;
/// Smallest panel side, pixels.
pub const MIN_PANEL_PX: u32 = 64;
/// Largest panel side, pixels.
pub const MAX_PANEL_PX: u32 = 2048;
/// Most panels in one picture.
const MAX_PANELS: usize = 8;

const BACKGROUND: [u8; 3] = [34, 34, 40];
const PANEL: [u8; 3] = [10, 10, 14];
const RING: [u8; 3] = [58, 58, 70];
const RING_TEXT: [u8; 3] = [130, 130, 145];
const EGO: [u8; 3] = [245, 245, 245];
const TEXT: [u8; 3] = [230, 230, 235];
const DIM_TEXT: [u8; 3] = [150, 150, 160];
const ROW_H: u32 = 18;
const LEGEND_HEAD: u32 = 26;
const LEGEND_FOOT: u32 = 3 * 15 + 8;

/// One panel of [`bev_panel_png`]: title, points, packed labels (the same
/// tuple, named so callers can build panel lists without clippy's
/// `type_complexity`).
pub type Panel<'a> = (&'a str, &'a [[f32; 4]], &'a [u32]);

/// Sensor-frame `(x, y)` to screen metres `(right, forward)`.
///
/// nuScenes LIDAR_TOP (and the simulator) is x right, y forward;
/// SemanticKITTI's velodyne frame is x forward, y left. The class set
/// names the dataset, so it picks the convention.
pub fn screen_axes(set: ClassSet, x: f32, y: f32) -> (f32, f32) {
    match set {
        ClassSet::NuScenes => (x, y),
        ClassSet::SemanticKitti => (-y, x),
    }
}

/// One PNG with the panels side by side (e.g. "ground truth", "float",
/// "int8"), each a top-down view of `points` (`[x, y, z, intensity]`,
/// sensor frame) coloured by `labels` (packed `semantic | instance << 16`
/// in the dataset's file encoding: nuScenes 16-class ids 0..=16,
/// SemanticKITTI raw ids), `extent_m` metres each side of the sensor,
/// `size_px` pixels per panel side, with a title per panel and a class
/// legend. Layout and orientation: the module docs.
///
/// Errors (no panics): no or too many panels, a size outside
/// [`MIN_PANEL_PX`]`..=`[`MAX_PANEL_PX`], a non-finite or non-positive
/// extent, points and labels of different lengths, non-finite
/// coordinates, semantic ids the dataset does not have.
pub fn bev_panel_png(
    panels: &[Panel<'_>],
    set: ClassSet,
    extent_m: f32,
    size_px: u32,
) -> Result<Vec<u8>, String> {
    if panels.is_empty() {
        return Err("bird's-eye view: no panels to draw".into());
    }
    if panels.len() > MAX_PANELS {
        return Err(format!(
            "bird's-eye view: {} panels, at most {MAX_PANELS} fit side by side",
            panels.len()
        ));
    }
    if !(MIN_PANEL_PX..=MAX_PANEL_PX).contains(&size_px) {
        return Err(format!(
            "bird's-eye view: panel size {size_px} px, must be {MIN_PANEL_PX}..={MAX_PANEL_PX}"
        ));
    }
    if !(extent_m.is_finite() && extent_m > 0.0) {
        return Err(format!(
            "bird's-eye view: extent {extent_m} m, must be a finite number of metres > 0"
        ));
    }
    let n = panels.len() as u32;
    let legend = legend_rows(set);
    let legend_h = LEGEND_HEAD + legend.len() as u32 * ROW_H + LEGEND_FOOT;
    let width = 2 * MARGIN + n * (size_px + GAP) + LEGEND_W;
    let height = TITLE_H + size_px.max(legend_h) + MARGIN;
    let mut canvas = Canvas::new(width, height, BACKGROUND);
    let mut labels = Vec::new();
    for (i, &(title, points, packed)) in panels.iter().enumerate() {
        let what = format!("panel {i} ({title:?})");
        if points.len() != packed.len() {
            return Err(format!(
                "{what}: {} points but {} labels; each point needs one label",
                points.len(),
                packed.len()
            ));
        }
        if let Some((k, p)) = points
            .iter()
            .enumerate()
            .find(|(_, p)| !p[..3].iter().all(|v| v.is_finite()))
        {
            return Err(format!(
                "{what}: point {k} has non-finite coordinates {p:?}"
            ));
        }
        let decoded = decode(set, packed, &what)?;
        let x0 = MARGIN + i as u32 * (size_px + GAP);
        let drawn = draw_panel(
            &mut canvas,
            set,
            (x0, TITLE_H),
            size_px,
            extent_m,
            points,
            &decoded,
        );
        labels.push(Label {
            x: (x0 + size_px / 2) as i32,
            y: 7,
            size: 18.0,
            colour: TEXT,
            text: title.to_string(),
            anchor: Anchor::Centre,
        });
        let beyond = points.len() - drawn;
        let count = format!(
            "{} points, {} beyond {} m",
            thousands(points.len()),
            thousands(beyond),
            extent_m
        );
        // On a patch of panel background, clipped to the panel, so points
        // do not hide it.
        let (cx, cy) = (x0 as i64 + 4, (TITLE_H + size_px) as i64 - 18);
        let w = text::width(&count, 13.0)? as i64;
        canvas.fill(
            cx - 2,
            cy - 1,
            (cx + w + 3).min((x0 + size_px) as i64),
            cy + 16,
            PANEL,
        );
        labels.push(Label {
            x: cx as i32,
            y: cy as i32,
            size: 13.0,
            colour: DIM_TEXT,
            text: count,
            anchor: Anchor::Left,
        });
        ring_labels(&mut canvas, &mut labels, (x0, TITLE_H), size_px, extent_m)?;
    }
    let lx = MARGIN + n * (size_px + GAP);
    draw_legend(&mut canvas, &mut labels, set, &legend, (lx, TITLE_H));
    text::draw(&mut canvas, &labels)?;
    canvas.png()
}

/// Draws one panel (background, rings, points, ego) with its top-left at
/// `origin`; returns how many points fell inside it.
fn draw_panel(
    canvas: &mut Canvas,
    set: ClassSet,
    origin: (u32, u32),
    size: u32,
    extent: f32,
    points: &[[f32; 4]],
    decoded: &[(u16, u64)],
) -> usize {
    let (ox, oy) = (origin.0 as i64, origin.1 as i64);
    let side = size as i64;
    canvas.fill(ox, oy, ox + side, oy + side, PANEL);
    let scale = size as f64 / (2.0 * extent as f64);
    let (cx, cy) = (ox as f64 + size as f64 / 2.0, oy as f64 + size as f64 / 2.0);
    // Rings every 10 m out to the panel's corners, clipped to the panel.
    let corner = extent as f64 * std::f64::consts::SQRT_2;
    let mut r_m = 10.0;
    while r_m <= corner {
        let r = r_m * scale;
        let steps = (r * 2.0 * std::f64::consts::TAU).ceil().max(8.0) as usize;
        for k in 0..steps {
            let a = k as f64 / steps as f64 * std::f64::consts::TAU;
            let (x, y) = (
                (cx + r * a.cos()).floor() as i64,
                (cy + r * a.sin()).floor() as i64,
            );
            if (ox..ox + side).contains(&x) && (oy..oy + side).contains(&y) {
                canvas.put(x, y, RING);
            }
        }
        r_m += 10.0;
    }
    // Draw order: ignore, stuff, things; lowest first within each.
    let group = |c: u16| match c {
        0 => 0u8,
        c if is_thing(set, c) => 2,
        _ => 1,
    };
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_by(|&a, &b| {
        (group(decoded[a].0), points[a][2])
            .partial_cmp(&(group(decoded[b].0), points[b][2]))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let square = ((size as f64 / 300.0).round() as i64).max(1);
    let back = (square - 1) / 2;
    let mut inside = 0;
    for &k in &order {
        let (right, fwd) = screen_axes(set, points[k][0], points[k][1]);
        let col = ((right as f64 + extent as f64) * scale).floor();
        let row = ((extent as f64 - fwd as f64) * scale).floor();
        if !(0.0..size as f64).contains(&col) || !(0.0..size as f64).contains(&row) {
            continue;
        }
        inside += 1;
        let (class, segment) = decoded[k];
        let colour = point_colour(set, class, segment);
        let (x, y) = (ox + col as i64 - back, oy + row as i64 - back);
        canvas.fill(
            x.max(ox),
            y.max(oy),
            (x + square).min(ox + side),
            (y + square).min(oy + side),
            colour,
        );
    }
    // Ego: a white triangle at the sensor, apex forward (up).
    let (h, half) = (
        (size as f64 / 45.0).max(10.0),
        (size as f64 / 130.0).max(4.0),
    );
    let (top, bottom) = (cy - h * 0.6, cy + h * 0.4);
    for y in top.floor() as i64..=bottom.ceil() as i64 {
        let t = ((y as f64 - top) / h).clamp(0.0, 1.0);
        let w = half * t;
        for x in (cx - w).round() as i64..=(cx + w).round() as i64 {
            canvas.put(x, y, EGO);
        }
    }
    inside
}

/// The colour of a point of class id `class` with segment id `segment`.
fn point_colour(set: ClassSet, class: u16, segment: u64) -> [u8; 3] {
    let base = class_colour(set, class);
    if is_thing(set, class) {
        instance_colour(base, ((segment - 1) & 0xFFFF) as u16)
    } else {
        base
    }
}

/// "10 m", "20 m", ... on the forward axis, every ring as long as they
/// stay at least 40 px apart (otherwise every second, fifth, ...), each on
/// a patch of panel background so points do not hide it.
fn ring_labels(
    canvas: &mut Canvas,
    labels: &mut Vec<Label>,
    origin: (u32, u32),
    size: u32,
    extent: f32,
) -> Result<(), String> {
    const SIZE: f32 = 13.0;
    let scale = size as f64 / (2.0 * extent as f64);
    let every = [1u32, 2, 5, 10, 20, 50, 100]
        .into_iter()
        .find(|&k| 10.0 * k as f64 * scale >= 40.0)
        .unwrap_or(1000);
    let (cx, cy) = (
        origin.0 as f64 + size as f64 / 2.0,
        origin.1 as f64 + size as f64 / 2.0,
    );
    let mut k = every;
    while (10 * k) as f64 * scale < size as f64 / 2.0 - 16.0 {
        let text = format!("{} m", 10 * k);
        let (x, y) = (
            (cx + 4.0) as i64,
            (cy - (10 * k) as f64 * scale + 2.0) as i64,
        );
        let w = text::width(&text, SIZE)? as i64;
        canvas.fill(x - 2, y, x + w + 2, y + SIZE as i64, PANEL);
        labels.push(Label {
            x: x as i32,
            y: y as i32,
            size: SIZE,
            colour: RING_TEXT,
            text,
            anchor: Anchor::Left,
        });
        k += every;
    }
    Ok(())
}

/// Legend rows: class id, name, thing or not (ignore first).
fn legend_rows(set: ClassSet) -> Vec<(u16, &'static str, bool)> {
    (0..=set.classes() as u16)
        .map(|id| (id, class_name(set, id), is_thing(set, id)))
        .collect()
}

fn draw_legend(
    canvas: &mut Canvas,
    labels: &mut Vec<Label>,
    set: ClassSet,
    rows: &[(u16, &'static str, bool)],
    origin: (u32, u32),
) {
    let (x, y) = (origin.0 as i64, origin.1 as i64);
    labels.push(Label {
        x: x as i32,
        y: y as i32 + 2,
        size: 15.0,
        colour: TEXT,
        text: format!("classes ({})", crate::metrics::classes::dataset_name(set)),
        anchor: Anchor::Left,
    });
    for (k, &(id, name, thing)) in rows.iter().enumerate() {
        let ry = y + (LEGEND_HEAD + k as u32 * ROW_H) as i64;
        let base = if id == 0 {
            IGNORE
        } else {
            class_colour(set, id)
        };
        if thing {
            // Three shades: what different instances of the class look like.
            for (j, inst) in [1u16, 2, 3].into_iter().enumerate() {
                let sx = x + 5 * j as i64;
                canvas.fill(sx, ry + 2, sx + 5, ry + 14, instance_colour(base, inst));
            }
        } else {
            canvas.fill(x, ry + 2, x + 15, ry + 14, base);
        }
        labels.push(Label {
            x: x as i32 + 22,
            y: ry as i32,
            size: 14.0,
            colour: TEXT,
            text: name.replace('_', " "),
            anchor: Anchor::Left,
        });
    }
    let fy = y + (LEGEND_HEAD + rows.len() as u32 * ROW_H + 6) as i64;
    for (j, line) in [
        "things: one shade per instance",
        "top-down, forward up",
        "rings every 10 m",
    ]
    .into_iter()
    .enumerate()
    {
        labels.push(Label {
            x: x as i32,
            y: (fy + 15 * j as i64) as i32,
            size: 13.0,
            colour: DIM_TEXT,
            text: line.to_string(),
            anchor: Anchor::Left,
        });
    }
}

/// `1234567` as `1,234,567`.
fn thousands(n: usize) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, ch) in s.chars().enumerate() {
        if i > 0 && (s.len() - i) % 3 == 0 {
            out.push(',');
        }
        out.push(ch);
    }
    out
}
