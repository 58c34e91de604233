//! Seeded layout of one world: the road with paved patches in its terrain
//! strips, buildings, trees, hedges, poles and signs along both sides;
//! parked cars, trucks, buses, trailers and motorcycles and road-works
//! zones (a construction vehicle behind barriers and traffic cones) in the
//! parking strips; moving cars, motorcycles, trucks and buses in the
//! lanes; pedestrians on the sidewalks and cyclists at the lane edges. One
//! thing of every class is always placed near the start of the drive so
//! every drive shows all 16 nuScenes classes.

use std::f64::consts::PI;

use super::classes::kitti;
use super::classes::{
    BARRIER, BICYCLE, BUS, CAR, CONSTRUCTION_VEHICLE, MANMADE, MOTORCYCLE, PEDESTRIAN,
    TRAFFIC_CONE, TRAILER, TRUCK, VEGETATION,
};
use super::models::{
    barrier, bus, car, construction_vehicle, cyclist, look, motorcycle, part, person, pick, tint,
    traffic_cone, trailer, tree, truck, FACADES,
};
use super::rng::SplitMix64;
use super::road::{Road, LANE};
use super::world::{Local, Object, Part, Tex, World};

/// Collects objects, numbering things from instance id 1.
struct Placer {
    rng: SplitMix64,
    objects: Vec<Object>,
    next_instance: u32,
}

impl Placer {
    fn add(&mut self, class: u8, s0: f64, d: f64, speed: f64, yaw: f64, parts: Vec<Part>) {
        let instance = if super::classes::is_thing(class) {
            self.next_instance += 1;
            self.next_instance.min(u16::MAX as u32) as u16
        } else {
            0
        };
        self.objects.push(Object {
            class,
            instance,
            s0,
            d,
            speed,
            yaw,
            parts,
        });
    }
}

/// Facing for a mover: along the road when `speed >= 0`, else against it.
fn facing(speed: f64) -> f64 {
    if speed < 0.0 {
        PI
    } else {
        0.0
    }
}

/// A world for `seed` for a drive lasting `duration` seconds (the ego
/// drives `ego_speed * duration` metres; the world reaches 110 m beyond
/// both ends). Errors when it would need more than 65535 instance ids.
pub fn generate(seed: u64, duration: f64) -> Result<World, String> {
    let mut rng = SplitMix64::new(seed);
    let kappa = if rng.chance(0.35) {
        0.0
    } else {
        rng.range(1.0 / 600.0, 1.0 / 250.0) * if rng.chance(0.5) { 1.0 } else { -1.0 }
    };
    // Parking strips at least 2.4 m wide: parked trucks stay off the lane.
    let half_width = LANE + rng.range(2.4, 3.0);
    let sidewalk_edge = half_width + rng.range(2.5, 4.0);
    let frontage = sidewalk_edge + rng.range(2.5, 6.0);
    let ego_speed = rng.range(6.0, 10.0);
    let ego_travel = ego_speed * duration;
    // The world reaches 110 m beyond both ends (the HDL-64E sees 120 m,
    // but little beyond 110 m along a street of buildings).
    let (s_lo, s_hi) = (-110.0, ego_travel + 110.0);
    let other_flat = [0, 1].map(|_| paved_patches(&mut rng, s_lo, s_hi));
    let road = Road {
        kappa,
        half_width,
        sidewalk_edge,
        frontage,
        other_flat,
    };
    let mut p = Placer {
        rng,
        objects: Vec::new(),
        next_instance: 0,
    };
    for side in [-1.0, 1.0] {
        place_side(&mut p, &road, side, s_lo, s_hi);
    }
    place_traffic(&mut p, &road, ego_speed, duration, s_lo, s_hi);
    if p.next_instance > u16::MAX as u32 {
        return Err(format!(
            "sim: the drive needs {} instance ids, more than the 65535 a label holds; simulate fewer frames",
            p.next_instance
        ));
    }
    Ok(World {
        road,
        objects: p.objects,
        ego_speed,
        ego_d: -LANE / 2.0,
    })
}

/// Paved patches (`other flat`) of one terrain strip: 4 to 10 m long, 20
/// to 60 m apart, the first 3 to 12 m ahead of the start.
fn paved_patches(rng: &mut SplitMix64, s_lo: f64, s_hi: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let mut s = rng.range(3.0, 12.0);
    // Backwards from the first patch, then forwards.
    let mut back = s - rng.range(20.0, 60.0);
    while back > s_lo {
        let len = rng.range(4.0, 10.0);
        out.push((back - len, back));
        back -= len + rng.range(20.0, 60.0);
    }
    while s < s_hi {
        let len = rng.range(4.0, 10.0);
        out.push((s, s + len));
        s += len + rng.range(20.0, 60.0);
    }
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    out
}

/// What one parking-strip slot holds.
#[derive(Clone, Copy, PartialEq)]
enum Slot {
    Empty,
    Car,
    Truck,
    Bus,
    Trailer,
    Motorcycles,
    Works,
}

impl Slot {
    /// Slot length along the road, metres.
    fn length(self) -> f64 {
        match self {
            Slot::Empty | Slot::Car => 6.0,
            Slot::Truck => 10.0,
            Slot::Bus => 13.5,
            Slot::Trailer => 8.5,
            Slot::Motorcycles => 5.0,
            Slot::Works => 16.0,
        }
    }
}

/// A seeded part model of a thing ([`super::models`]).
type PartModel = fn(&mut SplitMix64) -> Vec<Part>;

/// Fills the parking slot starting at `s` on `side`.
fn park(p: &mut Placer, road: &Road, slot: Slot, s: f64, side: f64) {
    let park_d = side * (LANE + (road.half_width - LANE) / 2.0);
    let yaw = if side > 0.0 { PI } else { 0.0 };
    let mid = s + slot.length() / 2.0;
    // One parked vehicle: its class and part model.
    let vehicle: Option<(u8, PartModel)> = match slot {
        Slot::Car => Some((CAR, car)),
        Slot::Truck => Some((TRUCK, truck)),
        Slot::Bus => Some((BUS, bus)),
        Slot::Trailer => Some((TRAILER, trailer)),
        _ => None,
    };
    if let Some((class, model)) = vehicle {
        let parts = model(&mut p.rng);
        p.add(class, mid, park_d, 0.0, yaw, parts);
        return;
    }
    match slot {
        Slot::Empty | Slot::Car | Slot::Truck | Slot::Bus | Slot::Trailer => {}
        Slot::Motorcycles => {
            // Two motorcycles parked at an angle to the curb.
            for k in [-1.0, 1.0] {
                let parts = motorcycle(&mut p.rng, false);
                let angle = yaw + side * 0.6;
                p.add(MOTORCYCLE, mid + k * 1.2, park_d, 0.0, angle, parts);
            }
        }
        Slot::Works => {
            // Cones along the lane line at both ends, two barriers, the
            // construction vehicle behind them.
            let cone_d = side * (LANE + 0.3);
            for ds in [0.4, 1.6, 14.4, 15.6] {
                let parts = traffic_cone(&mut p.rng);
                p.add(TRAFFIC_CONE, s + ds, cone_d, 0.0, 0.0, parts);
            }
            for ds in [3.4, 5.6] {
                let parts = barrier(&mut p.rng);
                p.add(BARRIER, s + ds, park_d, 0.0, 0.0, parts);
            }
            let parts = construction_vehicle(&mut p.rng);
            p.add(CONSTRUCTION_VEHICLE, s + 10.2, park_d, 0.0, yaw, parts);
        }
    }
}

/// Buildings, trees, hedges, poles, signs and parked vehicles on one side
/// (`side` = +1 left, -1 right).
fn place_side(p: &mut Placer, road: &Road, side: f64, s_lo: f64, s_hi: f64) {
    // Buildings along the frontage, with gaps (some wide).
    let mut s = s_lo + p.rng.range(0.0, 10.0);
    while s < s_hi {
        let w = p.rng.range(8.0, 22.0);
        let (depth, h) = (p.rng.range(8.0, 16.0), p.rng.range(5.0, 22.0));
        let setback = p.rng.range(0.0, 2.0);
        let facade = look(pick(&mut p.rng, &FACADES), 0.25, Tex::Windows);
        let d = side * (road.frontage + setback + depth / 2.0);
        let parts = vec![part(
            Local::Box([0.0, 0.0, h / 2.0], [w / 2.0, depth / 2.0, h / 2.0], 0.0),
            facade,
            kitti::BUILDING,
        )];
        p.add(MANMADE, s + w / 2.0, d, 0.0, 0.0, parts);
        let gap = if p.rng.chance(0.25) {
            p.rng.range(6.0, 15.0)
        } else {
            p.rng.range(0.0, 3.0)
        };
        s += w + gap;
    }
    // Trees and hedges on the terrain strip.
    let strip = road.frontage - road.sidewalk_edge;
    let mut s = s_lo + p.rng.range(0.0, 8.0);
    while s < s_hi {
        let d = side * (road.sidewalk_edge + strip * p.rng.range(0.35, 0.65));
        if p.rng.chance(0.7) {
            let parts = tree(&mut p.rng);
            p.add(VEGETATION, s, d, 0.0, 0.0, parts);
        } else {
            let half = [
                p.rng.range(0.8, 3.0),
                (strip * 0.2).min(0.8),
                p.rng.range(0.3, 0.6),
            ];
            let hedge = look(tint(&mut p.rng, [0.17, 0.38, 0.13]), 0.2, Tex::Foliage);
            p.add(
                VEGETATION,
                s,
                d,
                0.0,
                0.0,
                vec![part(
                    Local::Box([0.0, 0.0, half[2]], half, 0.0),
                    hedge,
                    kitti::VEGETATION,
                )],
            );
        }
        s += p.rng.range(7.0, 16.0);
    }
    // Street lights with an arm over the road, and sign posts, at the curb.
    let metal = look([0.45, 0.47, 0.5], 0.3, Tex::Plain);
    let mut s = s_lo + p.rng.range(0.0, 15.0);
    while s < s_hi {
        let d = side * (road.half_width + 0.4);
        if p.rng.chance(0.6) {
            let h = p.rng.range(6.0, 8.0);
            let parts = vec![
                part(Local::Cylinder([0.0; 3], 0.11, h), metal, kitti::POLE),
                part(
                    Local::Box([0.0, -side * 1.1, h - 0.1], [0.08, 1.1, 0.06], 0.0),
                    metal,
                    kitti::POLE,
                ),
            ];
            p.add(MANMADE, s, d, 0.0, 0.0, parts);
        } else {
            let h = p.rng.range(2.2, 2.8);
            let plate = [[0.1, 0.3, 0.75], [0.8, 0.1, 0.1], [0.9, 0.9, 0.9]];
            let plate = look(pick(&mut p.rng, &plate), 0.9, Tex::Plain);
            let parts = vec![
                part(Local::Cylinder([0.0; 3], 0.05, h), metal, kitti::POLE),
                part(
                    Local::Box([0.0, 0.0, h + 0.3], [0.03, 0.35, 0.3], 0.0),
                    plate,
                    kitti::TRAFFIC_SIGN,
                ),
            ];
            p.add(MANMADE, s, d, 0.0, 0.0, parts);
        }
        s += p.rng.range(18.0, 32.0);
    }
    // Parked vehicles and road works in the parking strip; right-hand
    // traffic parks facing the driving direction of its side. Near the
    // start: a road-works zone and a bus on the far (left) side, a trailer
    // and parked motorcycles on the ego's side, so every drive has them.
    let mut forced: Vec<Slot> = if side > 0.0 {
        vec![Slot::Works, Slot::Bus]
    } else {
        vec![Slot::Trailer, Slot::Motorcycles]
    };
    forced.reverse();
    let mut s = s_lo + p.rng.range(0.0, 6.0);
    while s < s_hi {
        let slot = if s >= 4.0 && !forced.is_empty() {
            forced.pop().unwrap_or(Slot::Empty)
        } else {
            let r = p.rng.unit();
            if r < 0.4 {
                Slot::Empty
            } else if r < 0.84 {
                Slot::Car
            } else if r < 0.9 {
                Slot::Truck
            } else if r < 0.93 {
                Slot::Bus
            } else if r < 0.96 {
                Slot::Trailer
            } else if r < 0.98 {
                Slot::Motorcycles
            } else {
                Slot::Works
            }
        };
        park(p, road, slot, s, side);
        s += slot.length() + p.rng.range(0.3, 1.5);
    }
}

/// Moving vehicles, cyclists and pedestrians, plus the always-present
/// motorcycle, cyclist, pedestrians, truck and bus near the start.
fn place_traffic(p: &mut Placer, road: &Road, ego_speed: f64, duration: f64, s_lo: f64, s_hi: f64) {
    // One speed per stream, so movers of a stream keep their spacing.
    let lead_speed = ego_speed + p.rng.range(0.3, 1.5);
    let oncoming = -p.rng.range(7.0, 12.0);
    let bike_speed = p.rng.range(3.0, 5.0);
    let (ego_lane, other_lane) = (-LANE / 2.0, LANE / 2.0);
    // Ego lane, ahead only (the ego never reaches them: they are
    // faster): cars and motorcycles, the first one a motorcycle.
    let mut s = p.rng.range(18.0, 35.0);
    let mut first = true;
    while s < s_hi {
        let (class, parts) = if first || p.rng.chance(0.12) {
            (MOTORCYCLE, motorcycle(&mut p.rng, true))
        } else {
            (CAR, car(&mut p.rng))
        };
        p.add(class, s, ego_lane, lead_speed, 0.0, parts);
        s += p.rng.range(20.0, 45.0);
        first = false;
    }
    // Oncoming lane: cars, trucks and buses; the first one near the ego is
    // a truck, the second a bus.
    let mut s = p.rng.range(30.0, 55.0);
    let mut n = 0;
    // Spawn far enough ahead that oncoming traffic lasts the whole drive.
    while s < s_hi - oncoming * duration {
        let r = p.rng.unit();
        let (class, parts) = if n == 1 || (n > 1 && r < 0.08) {
            (BUS, bus(&mut p.rng))
        } else if n == 0 || r < 0.3 {
            (TRUCK, truck(&mut p.rng))
        } else {
            (CAR, car(&mut p.rng))
        };
        p.add(class, s, other_lane, oncoming, PI, parts);
        s += p.rng.range(15.0, 40.0);
        n += 1;
    }
    // Cyclists at the lane edges: one ahead of the ego on its side.
    // Cyclists keep 0.27 m from the lane line; trucks and buses are at
    // most 2.4 m wide, so an oncoming one passes a cyclist of its lane.
    let edge = LANE - 0.3;
    let s_first = p.rng.range(10.0, 22.0);
    let mut spots = vec![(s_first, -edge, bike_speed)];
    let mut s = s_lo + p.rng.range(0.0, 30.0);
    while s < s_hi + bike_speed * duration {
        spots.push((s, edge, -bike_speed));
        s += p.rng.range(30.0, 70.0);
    }
    for (s, d, v) in spots {
        let parts = cyclist(&mut p.rng);
        p.add(BICYCLE, s, d, v, facing(v), parts);
    }
    // Pedestrians on the sidewalks: one near the start on each side, then
    // spread over the whole road.
    let (lo, hi) = (road.half_width + 0.9, road.sidewalk_edge - 0.4);
    for side in [-1.0, 1.0] {
        let mut s = p.rng.range(2.0, 25.0);
        let mut next = s_lo + p.rng.range(0.0, 20.0);
        while s < s_hi {
            let v = if p.rng.chance(0.3) {
                0.0
            } else {
                p.rng.range(0.8, 1.6) * if p.rng.chance(0.5) { 1.0 } else { -1.0 }
            };
            let h = p.rng.range(1.55, 1.9);
            let d = side * p.rng.range(lo, hi.max(lo + 0.1));
            let yaw = facing(v) + if v == 0.0 { p.rng.range(-PI, PI) } else { 0.0 };
            let parts = person(&mut p.rng, [0.0; 3], h);
            p.add(PEDESTRIAN, s, d, v, yaw, parts);
            s = next;
            next += p.rng.range(10.0, 30.0);
        }
    }
}
