//! Part models of the things and vegetation: cars, trucks, buses,
//! trailers, construction vehicles, motorcycles, pedestrians, cyclists,
//! traffic cones, barriers and trees as a few primitives each, in the
//! object's frame (x forward, y left, z up from the ground), with seeded
//! colours and each part's raw SemanticKITTI id.

use super::classes::kitti;
use super::rng::SplitMix64;
use super::world::{Local, Look, Part, Tex};

pub(crate) const CAR_COLOURS: [[f32; 3]; 8] = [
    [0.75, 0.08, 0.07],
    [0.08, 0.18, 0.55],
    [0.88, 0.88, 0.88],
    [0.07, 0.07, 0.08],
    [0.55, 0.56, 0.58],
    [0.22, 0.38, 0.25],
    [0.85, 0.68, 0.15],
    [0.35, 0.2, 0.12],
];
pub(crate) const FACADES: [[f32; 3]; 6] = [
    [0.76, 0.69, 0.57],
    [0.6, 0.33, 0.26],
    [0.68, 0.68, 0.7],
    [0.88, 0.86, 0.8],
    [0.52, 0.57, 0.63],
    [0.7, 0.55, 0.4],
];
const CLOTHES: [[f32; 3]; 7] = [
    [0.7, 0.1, 0.1],
    [0.1, 0.3, 0.6],
    [0.9, 0.9, 0.85],
    [0.15, 0.15, 0.15],
    [0.85, 0.6, 0.1],
    [0.3, 0.5, 0.3],
    [0.5, 0.2, 0.5],
];
const GLASS: [f32; 3] = [0.12, 0.15, 0.2];
const RUBBER: [f32; 3] = [0.06, 0.06, 0.06];
/// Construction-machine yellow.
const MACHINE: [f32; 3] = [0.9, 0.68, 0.08];

pub(crate) fn part(shape: Local, look: Look, kitti: u16) -> Part {
    Part { shape, look, kitti }
}

/// `parts` with every SemanticKITTI id set to `id`.
pub(crate) fn relabel(parts: Vec<Part>, id: u16) -> Vec<Part> {
    parts.into_iter().map(|p| Part { kitti: id, ..p }).collect()
}

/// An axis-aligned box part: centre, half extents, look.
type BoxPart = ([f64; 3], [f64; 3], Look);

/// The box parts `boxes` of one object, all with SemanticKITTI id `kitti`.
fn boxes(kitti: u16, boxes: &[BoxPart]) -> Vec<Part> {
    boxes
        .iter()
        .map(|&(c, half, look)| part(Local::Box(c, half, 0.0), look, kitti))
        .collect()
}

pub(crate) fn look(albedo: [f32; 3], reflectivity: f32, tex: Tex) -> Look {
    Look {
        albedo,
        reflectivity,
        tex,
    }
}

/// Per-object colour variation (seeded tint, +-12 %).
pub(crate) fn tint(rng: &mut SplitMix64, c: [f32; 3]) -> [f32; 3] {
    let k = rng.range(0.88, 1.12) as f32;
    c.map(|x| (x * k).min(1.0))
}

pub(crate) fn pick(rng: &mut SplitMix64, p: &[[f32; 3]]) -> [f32; 3] {
    let c = p[rng.index(p.len())];
    tint(rng, c)
}

pub(crate) fn car(rng: &mut SplitMix64) -> Vec<Part> {
    let (l, w) = (rng.range(3.9, 4.8), rng.range(1.7, 1.95));
    let paint = look(
        pick(rng, &CAR_COLOURS),
        0.3,
        Tex::TwoTone {
            split: 0.45,
            lower: RUBBER,
        },
    );
    let glass = look(GLASS, 0.08, Tex::Plain);
    boxes(
        kitti::CAR,
        &[
            ([0.0, 0.0, 0.575], [l / 2.0, w / 2.0, 0.375], paint),
            (
                [-0.05 * l, 0.0, 1.19],
                [0.27 * l, w / 2.0 - 0.06, 0.24],
                glass,
            ),
            // A painted roof over the glass cabin.
            (
                [-0.05 * l, 0.0, 1.455],
                [0.27 * l + 0.02, w / 2.0 - 0.04, 0.025],
                paint,
            ),
        ],
    )
}

pub(crate) fn truck(rng: &mut SplitMix64) -> Vec<Part> {
    let (l, w) = (rng.range(6.0, 9.0), rng.range(2.3, 2.4));
    let cab = look(pick(rng, &CAR_COLOURS), 0.3, Tex::Plain);
    let cargo = look(pick(rng, &FACADES[2..4]), 0.35, Tex::Plain);
    let dark = look(RUBBER, 0.1, Tex::Plain);
    boxes(
        kitti::TRUCK,
        &[
            ([l / 2.0 - 1.1, 0.0, 1.75], [1.1, w / 2.0, 1.3], cab),
            ([-1.15, 0.0, 2.25], [(l - 2.3) / 2.0, w / 2.0, 1.35], cargo),
            ([0.0, 0.0, 0.625], [l / 2.0, w / 2.0 - 0.15, 0.275], dark),
        ],
    )
}

/// A city bus, 10.5 to 12.5 m long, 2.4 m wide, 3 m high: a painted lower
/// body, a band of windows, a painted roof, the wheels as a dark base.
pub(crate) fn bus(rng: &mut SplitMix64) -> Vec<Part> {
    let (l, w) = (rng.range(10.5, 12.5), 2.4);
    let paint = look(
        pick(
            rng,
            &[[0.8, 0.12, 0.1], [0.15, 0.35, 0.7], [0.9, 0.88, 0.85]],
        ),
        0.35,
        Tex::Plain,
    );
    let dark = look(RUBBER, 0.1, Tex::Plain);
    let glass = look(GLASS, 0.08, Tex::Plain);
    boxes(
        kitti::BUS,
        &[
            ([0.0, 0.0, 0.3], [l / 2.0 - 0.4, w / 2.0 - 0.15, 0.3], dark),
            ([0.0, 0.0, 1.05], [l / 2.0, w / 2.0, 0.45], paint),
            (
                [0.0, 0.0, 1.95],
                [l / 2.0 - 0.02, w / 2.0 - 0.02, 0.45],
                glass,
            ),
            ([0.0, 0.0, 2.7], [l / 2.0, w / 2.0, 0.3], paint),
        ],
    )
}

/// A box trailer without its tractor: cargo box on one axle, a drawbar
/// ahead; 5.5 to 7.5 m long overall, 2.3 to 2.4 m wide.
pub(crate) fn trailer(rng: &mut SplitMix64) -> Vec<Part> {
    let (l, w) = (rng.range(4.8, 6.8), rng.range(2.3, 2.4));
    let cargo = look(pick(rng, &FACADES[1..5]), 0.35, Tex::Plain);
    let dark = look(RUBBER, 0.1, Tex::Plain);
    boxes(
        kitti::OTHER_VEHICLE,
        &[
            ([-0.35, 0.0, 2.0], [l / 2.0, w / 2.0, 1.3], cargo),
            (
                [-0.35 - l / 6.0, 0.0, 0.36],
                [0.9, w / 2.0 - 0.15, 0.34],
                dark,
            ),
            ([l / 2.0, 0.0, 0.6], [0.35, 0.06, 0.06], dark),
        ],
    )
}

/// A tracked excavator, 5.3 m long with its arm down, 2.4 m wide: tracks,
/// the turntable body, a glass cab, boom, arm and bucket.
pub(crate) fn construction_vehicle(rng: &mut SplitMix64) -> Vec<Part> {
    let paint = look(tint(rng, MACHINE), 0.45, Tex::Plain);
    let dark = look(RUBBER, 0.1, Tex::Plain);
    let glass = look(GLASS, 0.08, Tex::Plain);
    boxes(
        kitti::OTHER_VEHICLE,
        &[
            ([0.0, 0.0, 0.45], [1.8, 1.2, 0.45], dark),
            ([-0.4, 0.0, 1.4], [1.4, 1.1, 0.5], paint),
            ([0.5, 0.5, 2.35], [0.5, 0.45, 0.45], glass),
            ([1.9, -0.3, 2.1], [1.2, 0.15, 0.15], paint),
            ([3.0, -0.3, 1.3], [0.12, 0.12, 0.9], paint),
            ([3.1, -0.3, 0.3], [0.4, 0.4, 0.3], dark),
        ],
    )
}

/// A motorcycle, with its rider when `ridden` (the nuScenes box includes
/// the rider, as for bicycles).
pub(crate) fn motorcycle(rng: &mut SplitMix64, ridden: bool) -> Vec<Part> {
    let paint = look(pick(rng, &CAR_COLOURS), 0.35, Tex::Plain);
    let wheel = look(RUBBER, 0.1, Tex::Plain);
    let id = if ridden {
        kitti::MOTORCYCLIST
    } else {
        kitti::MOTORCYCLE
    };
    let mut parts = boxes(
        id,
        &[
            ([0.72, 0.0, 0.32], [0.32, 0.07, 0.32], wheel),
            ([-0.72, 0.0, 0.32], [0.32, 0.07, 0.32], wheel),
            ([0.0, 0.0, 0.62], [0.6, 0.2, 0.22], paint),
        ],
    );
    if ridden {
        parts.extend(relabel(person(rng, [-0.2, 0.0, 0.7], 1.05), id));
    }
    parts
}

/// A traffic cone, 0.75 m: stacked cylinders narrowing upwards, orange
/// with a retro-reflective band.
pub(crate) fn traffic_cone(rng: &mut SplitMix64) -> Vec<Part> {
    let orange = look(tint(rng, [0.95, 0.35, 0.05]), 0.5, Tex::Plain);
    let band = look([0.92, 0.92, 0.9], 0.95, Tex::Plain);
    let id = kitti::OTHER_OBJECT;
    vec![
        part(Local::Cylinder([0.0; 3], 0.2, 0.04), orange, id),
        part(Local::Cylinder([0.0, 0.0, 0.04], 0.14, 0.26), orange, id),
        part(Local::Cylinder([0.0, 0.0, 0.3], 0.1, 0.22), band, id),
        part(Local::Cylinder([0.0, 0.0, 0.52], 0.06, 0.23), orange, id),
    ]
}

/// A concrete (or red-and-white plastic) barrier element, 2 m long,
/// 0.9 m high: a wide foot under a narrow wall.
pub(crate) fn barrier(rng: &mut SplitMix64) -> Vec<Part> {
    let colours = [[0.78, 0.78, 0.76], [0.85, 0.15, 0.12], [0.92, 0.92, 0.9]];
    let c = look(pick(rng, &colours), 0.4, Tex::Plain);
    boxes(
        kitti::FENCE,
        &[
            ([0.0, 0.0, 0.15], [1.0, 0.3, 0.15], c),
            ([0.0, 0.0, 0.6], [1.0, 0.12, 0.3], c),
        ],
    )
}

pub(crate) fn person(rng: &mut SplitMix64, base: [f64; 3], h: f64) -> Vec<Part> {
    let skin = pick(
        rng,
        &[[0.85, 0.65, 0.5], [0.55, 0.38, 0.25], [0.7, 0.5, 0.35]],
    );
    let shirt = pick(rng, &CLOTHES);
    let trousers = pick(rng, &CLOTHES[1..4]);
    let r = rng.range(0.17, 0.23);
    let split = (base[2] + 0.47 * h) as f32;
    vec![
        part(
            Local::Cylinder(base, r, h - 0.22),
            look(
                shirt,
                0.15,
                Tex::TwoTone {
                    split,
                    lower: trousers,
                },
            ),
            kitti::PERSON,
        ),
        part(
            Local::Sphere([base[0], base[1], base[2] + h - 0.11], 0.11),
            look(skin, 0.12, Tex::Plain),
            kitti::PERSON,
        ),
    ]
}

pub(crate) fn cyclist(rng: &mut SplitMix64) -> Vec<Part> {
    let frame = look(pick(rng, &CAR_COLOURS), 0.3, Tex::Plain);
    let wheel = look(RUBBER, 0.1, Tex::Plain);
    let id = kitti::BICYCLIST;
    let mut parts = boxes(
        id,
        &[
            ([0.55, 0.0, 0.34], [0.34, 0.03, 0.34], wheel),
            ([-0.55, 0.0, 0.34], [0.34, 0.03, 0.34], wheel),
            ([0.0, 0.0, 0.62], [0.45, 0.04, 0.1], frame),
        ],
    );
    // The rider sits from the saddle (0.75 m) up: a shortened person.
    parts.extend(relabel(person(rng, [-0.12, 0.0, 0.72], 1.0), id));
    parts
}

pub(crate) fn tree(rng: &mut SplitMix64) -> Vec<Part> {
    let (h, rc) = (rng.range(2.0, 3.5), rng.range(1.5, 2.8));
    let bark = look(tint(rng, [0.33, 0.24, 0.15]), 0.2, Tex::Plain);
    let leaves = look(tint(rng, [0.2, 0.42, 0.14]), 0.22, Tex::Foliage);
    vec![
        part(
            Local::Cylinder([0.0; 3], rng.range(0.12, 0.25), h + 0.3),
            bark,
            kitti::TRUNK,
        ),
        part(
            Local::Sphere([0.0, 0.0, h + 0.6 * rc], rc),
            leaves,
            kitti::VEGETATION,
        ),
    ]
}
