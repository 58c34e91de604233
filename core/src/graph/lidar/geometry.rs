//! The clip's LiDAR geometry, built once per clip into the arena and shared
//! by the f32 and int8 backbones (it does not depend on the backend) and by
//! the decoder (voxel centres, voxel -> points lists).
//!
//! From the `N` points of both scans (`xyz`, metres, frame t's sensor
//! frame), per stride index `i` in `0..5` (stride `2^i`, voxel edge
//! `voxel_size * 2^i`):
//! - `i = 0`: [`voxelize`] on the grid `[-max_range, max_range)^3`
//!   (first-seen voxel order, each point's voxel); `i > 0`: [`build_down2`]
//!   of stride `i - 1` (coarse voxels in first-seen order of the fine ones,
//!   with the k2 s2 down map whose transpose the up stages reuse), and each
//!   point's voxel by composing the parents;
//! - the submanifold k3 kernel map ([`build_subm3`]);
//! - the voxel -> points lists ([`VoxelPoints`], the p2v scatter-mean and
//!   the decoder's mask pooling use them);
//! - voxel centres `(c + 0.5) * voxel_size * 2^i` (f32 metres, for the
//!   decoder's positional encodings and camera projection);
//! - at the v2p strides [`V2P_STRIDES`] (1, 4, 16): the trilinear corner
//!   tables of every point, f32 and / or Q0.15 ([`CornerTables`]; the f32
//!   backbone uses the first, the int8 one the second).
//!
//! Points that are not voxelised (outside the grid; the caller is expected
//! to have filtered them, see [`LidarGeometry::dropped`]) belong to no voxel
//! at any stride: p2v skips them, v2p gives them the features of whatever
//! voxel centres surround them (usually none: real 0).
//!
//! Capacities: `N <= 2 * max_points` (`CapacityExceeded` "lidar.points") and
//! `capacities.max_voxels[i]` voxels at stride index `i`
//! (`CapacityExceeded` "voxels.s1", "voxels.s2", "voxels.s4", "voxels.s8",
//! "voxels.s16"; `requested` is then the capacity + 1, the voxel that did not
//! fit).
//!
//! Memory: every buffer is carved at capacity (so the plan depends only on
//! the config and `N`): [`lidar_geometry_plan`] replays it exactly; the two
//! coordinate hash tables live in a frame released before returning.

use crate::arena::{Arena, ArenaPlan};
use crate::config::Config;
use crate::error::{check_capacity, Error, Result};
use crate::exec::Executor;
use crate::kernels::scatter_mean::VoxelPoints;
use crate::kernels::sparse::hash::{hash_slots, CoordHash};
use crate::kernels::sparse::kernel_map::{
    build_down2, build_subm3, DownMap, KernelMap, K2_VOLUME, SUBM3_VOLUME,
};
use crate::kernels::sparse::voxelize::{voxelize, VoxelGrid, NO_VOXEL};
use crate::kernels::trilinear::{
    trilinear_q15_from_f32, trilinear_weights_f32, trilinear_weights_q15, TrilinearCorners,
    TrilinearCornersQ15,
};

/// Number of strides (1, 2, 4, 8, 16).
pub const N_STRIDES: usize = 5;

/// The stride indices at which points take voxel features (v2p): strides 1
/// (point stages 1 and 4), 16 (stage 2) and 4 (stage 3).
pub const V2P_STRIDES: [usize; 3] = [0, 2, 4];

/// The capacity names of the strides, for `CapacityExceeded`.
pub const VOXEL_CAPACITY_NAMES: [&str; N_STRIDES] = [
    "voxels.s1",
    "voxels.s2",
    "voxels.s4",
    "voxels.s8",
    "voxels.s16",
];

/// Which trilinear corner tables a geometry holds: the f32 backbone reads
/// the f32 ones, the int8 backbone the Q0.15 ones (`Numerics::INT8`
/// says which); `Both` serves both backends (e.g. a harness comparing
/// them) at 112 instead of 64 / 48 bytes per point and v2p stride.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CornerTables {
    /// f32 weights only.
    F32,
    /// Q0.15 weights only.
    Q15,
    /// Both.
    Both,
}

impl CornerTables {
    /// Whether the f32 tables are built.
    pub const fn f32(self) -> bool {
        matches!(self, CornerTables::F32 | CornerTables::Both)
    }
    /// Whether the Q0.15 tables are built.
    pub const fn q15(self) -> bool {
        matches!(self, CornerTables::Q15 | CornerTables::Both)
    }
}

/// Position of stride index `i` in [`V2P_STRIDES`], if it is one.
pub const fn v2p_slot(i: usize) -> Option<usize> {
    match i {
        0 => Some(0),
        2 => Some(1),
        4 => Some(2),
        _ => None,
    }
}

/// One stride's voxels.
#[derive(Clone, Copy, Debug)]
pub struct StrideGeometry<'a> {
    coords: &'a [[i32; 3]],
    centres: &'a [[f32; 3]],
    point_voxel: &'a [u32],
    voxel_points: VoxelPoints<'a>,
    subm3: KernelMap<'a>,
}

impl<'a> StrideGeometry<'a> {
    /// Number of voxels.
    pub fn n_voxels(&self) -> usize {
        self.coords.len()
    }
    /// Integer voxel coordinates (units of this stride's voxel edge).
    pub fn coords(&self) -> &'a [[i32; 3]] {
        self.coords
    }
    /// Voxel centres in metres.
    pub fn centres(&self) -> &'a [[f32; 3]] {
        self.centres
    }
    /// Each point's voxel, or `NO_VOXEL` (`u32::MAX`).
    pub fn point_voxel(&self) -> &'a [u32] {
        self.point_voxel
    }
    /// The voxel -> points lists (p2v, mask pooling).
    pub fn voxel_points(&self) -> &VoxelPoints<'a> {
        &self.voxel_points
    }
    /// The submanifold k3 kernel map.
    pub fn subm3(&self) -> &KernelMap<'a> {
        &self.subm3
    }
}

/// The whole clip geometry (see the module doc).
#[derive(Clone, Copy, Debug)]
pub struct LidarGeometry<'a> {
    n_points: usize,
    dropped: usize,
    strides: [StrideGeometry<'a>; N_STRIDES],
    down: [DownMap<'a>; N_STRIDES - 1],
    tables: CornerTables,
    corners_f32: [&'a [TrilinearCorners]; 3],
    corners_q15: [&'a [TrilinearCornersQ15]; 3],
}

/// Appends the exact arena bytes of [`LidarGeometry::build`] (both corner
/// tables) for `cfg` and `n_points` points to `plan` (the buffers at
/// capacity, then the frame of the two hash tables).
pub const fn lidar_geometry_plan(plan: ArenaPlan, cfg: &Config, n_points: usize) -> ArenaPlan {
    lidar_geometry_plan_with(plan, cfg, n_points, CornerTables::Both)
}

/// [`lidar_geometry_plan`] of [`LidarGeometry::build_with`]`(.., tables, ..)`.
pub const fn lidar_geometry_plan_with(
    plan: ArenaPlan,
    cfg: &Config,
    n_points: usize,
    tables: CornerTables,
) -> ArenaPlan {
    let cap = cfg.capacities.max_voxels;
    let n = n_points;
    let mut p = plan.slice::<[i32; 3]>(cap[0]).slice::<u32>(n);
    let mut i = 1;
    while i < N_STRIDES {
        p = p
            .slice::<[i32; 3]>(cap[i])
            .slice::<u32>(cap[i] * K2_VOLUME)
            .slice::<u32>(cap[i - 1])
            .slice::<u8>(cap[i - 1])
            .slice::<u32>(n);
        i += 1;
    }
    i = 0;
    while i < N_STRIDES {
        p = p
            .slice::<[f32; 3]>(cap[i])
            .slice::<u32>(cap[i] * SUBM3_VOLUME)
            .slice::<u32>(n + cap[i] + 1);
        i += 1;
    }
    i = 0;
    while i < V2P_STRIDES.len() {
        if tables.f32() {
            p = p.slice::<TrilinearCorners>(n);
        }
        if tables.q15() {
            p = p.slice::<TrilinearCornersQ15>(n);
        }
        i += 1;
    }
    let (s0, s1) = (hash_slots(cap[0]), hash_slots(cap[1]));
    p.frame(
        ArenaPlan::new()
            .slice::<u64>(s0)
            .slice::<u32>(s0)
            .slice::<u64>(s1)
            .slice::<u32>(s1),
    )
}

/// Exact arena bytes of [`LidarGeometry::build`] from an aligned start.
pub const fn lidar_geometry_bytes(cfg: &Config, n_points: usize) -> usize {
    lidar_geometry_plan(ArenaPlan::new(), cfg, n_points).bytes()
}

/// Exact arena bytes of [`LidarGeometry::build_with`] from an aligned start.
pub const fn lidar_geometry_bytes_with(cfg: &Config, n_points: usize, t: CornerTables) -> usize {
    lidar_geometry_plan_with(ArenaPlan::new(), cfg, n_points, t).bytes()
}

/// Renames a kernel's capacity error to the stride's capacity.
fn voxel_capacity(i: usize, cap: usize, e: Error) -> Error {
    match e {
        Error::CapacityExceeded { .. } => Error::CapacityExceeded {
            what: VOXEL_CAPACITY_NAMES[i % N_STRIDES],
            capacity: cap,
            requested: cap.saturating_add(1),
        },
        other => other,
    }
}

/// The prefix `..k` of a buffer carved at capacity (`k <= len` by
/// construction; an error rather than a panic otherwise).
fn prefix<T>(s: &mut [T], k: usize) -> Result<&mut [T]> {
    let len = s.len();
    s.get_mut(..k).ok_or(Error::CapacityExceeded {
        what: "lidar.geometry",
        capacity: len,
        requested: k,
    })
}

/// Buffers of the strides `1..5` (the down maps and per-point voxels).
struct CoarseBufs<'a> {
    coords: &'a mut [[i32; 3]],
    children: &'a mut [u32],
    parent: &'a mut [u32],
    offset: &'a mut [u8],
    point_voxel: &'a mut [u32],
}

/// Buffers of every stride (centres, k3 table, voxel -> points scratch).
struct StrideBufs<'a> {
    centres: &'a mut [[f32; 3]],
    subm3: &'a mut [u32],
    csr: &'a mut [u32],
}

impl<'a> LidarGeometry<'a> {
    /// Builds the geometry of `xyz` (see the module doc) into `arena`
    /// ([`lidar_geometry_plan`] bytes; the hash frame is released on
    /// return). The k3 maps and trilinear tables are split into parts
    /// through `exec` (results do not depend on the part count).
    ///
    /// Errors: `cfg.validate()`'s; `CapacityExceeded` ("lidar.points",
    /// "voxels.s{stride}"); `NonFinite` ("lidar.xyz", naming the first
    /// non-finite point); `ArenaTooSmall`; the kernels' errors.
    pub fn build<E: Executor>(
        exec: &E,
        cfg: &Config,
        xyz: &[[f32; 3]],
        arena: &mut Arena<'a>,
    ) -> Result<Self> {
        Self::build_with(exec, cfg, xyz, CornerTables::Both, arena)
    }

    /// [`LidarGeometry::build`] with only the corner tables `tables`
    /// ([`lidar_geometry_plan_with`] bytes).
    pub fn build_with<E: Executor>(
        exec: &E,
        cfg: &Config,
        xyz: &[[f32; 3]],
        tables: CornerTables,
        arena: &mut Arena<'a>,
    ) -> Result<Self> {
        cfg.validate()?;
        let n = xyz.len();
        check_capacity(
            "lidar.points",
            cfg.capacities.max_points.saturating_mul(2),
            n,
        )?;
        if let Some(i) = xyz.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(Error::NonFinite {
                what: "lidar.xyz",
                index: i,
            });
        }
        let cap = cfg.capacities.max_voxels;
        let r = cfg.max_range;
        let grid = VoxelGrid::new(cfg.voxel_size, [-r; 3], [r; 3])?;

        // ---- buffers, in the order of lidar_geometry_plan ----
        let coords0 = arena.alloc::<[i32; 3]>(cap[0])?;
        let pv0 = arena.alloc::<u32>(n)?;
        let mut coarse: heapless::Vec<CoarseBufs<'a>, 4> = heapless::Vec::new();
        for i in 1..N_STRIDES {
            let b = CoarseBufs {
                coords: arena.alloc::<[i32; 3]>(cap[i])?,
                children: arena.alloc::<u32>(cap[i] * K2_VOLUME)?,
                parent: arena.alloc::<u32>(cap[i - 1])?,
                offset: arena.alloc::<u8>(cap[i - 1])?,
                point_voxel: arena.alloc::<u32>(n)?,
            };
            // 4 pushes into a Vec of capacity 4: cannot fail.
            let _ = coarse.push(b);
        }
        let mut per: heapless::Vec<StrideBufs<'a>, N_STRIDES> = heapless::Vec::new();
        for &c in cap.iter() {
            let b = StrideBufs {
                centres: arena.alloc::<[f32; 3]>(c)?,
                subm3: arena.alloc::<u32>(c * SUBM3_VOLUME)?,
                csr: arena.alloc::<u32>(n + c + 1)?,
            };
            let _ = per.push(b);
        }
        let mut cf: heapless::Vec<&'a mut [TrilinearCorners], 3> = heapless::Vec::new();
        let mut cq: heapless::Vec<&'a mut [TrilinearCornersQ15], 3> = heapless::Vec::new();
        for _ in V2P_STRIDES {
            let nf = if tables.f32() { n } else { 0 };
            let nq = if tables.q15() { n } else { 0 };
            let _ = cf.push(arena.alloc::<TrilinearCorners>(nf)?);
            let _ = cq.push(arena.alloc::<TrilinearCornersQ15>(nq)?);
        }

        // ---- hash tables in a frame: A for strides 0, 2, 4; B for 1, 3 ----
        let mut frame = arena.frame();
        let mut ha = CoordHash::in_arena(&mut frame, cap[0])?;
        let mut hb = CoordHash::in_arena(&mut frame, cap[1])?;
        let flat: &[f32] = bytemuck::cast_slice(xyz);

        let stats = voxelize(flat, 3, &grid, &mut ha, coords0, pv0)
            .map_err(|e| voxel_capacity(0, cap[0], e))?;
        let coords0: &'a [[i32; 3]] = coords0;
        let coords0 = coords0.get(..stats.voxels).unwrap_or(&[]);
        let pv0: &'a [u32] = pv0;

        let mut coords: [&'a [[i32; 3]]; N_STRIDES] = [&[]; N_STRIDES];
        let mut pvs: [&'a [u32]; N_STRIDES] = [&[]; N_STRIDES];
        coords[0] = coords0;
        pvs[0] = pv0;
        let missing = Error::InvalidParameter {
            what: "lidar.geometry",
            reason: "stride buffers missing",
        };
        let mut downs: heapless::Vec<DownMap<'a>, 4> = heapless::Vec::new();
        let mut strides: heapless::Vec<StrideGeometry<'a>, N_STRIDES> = heapless::Vec::new();
        let mut tf_out: [&'a [TrilinearCorners]; 3] = [&[]; 3];
        let mut tq_out: [&'a [TrilinearCornersQ15]; 3] = [&[]; 3];
        let mut coarse_iter = coarse.into_iter();
        let mut per_iter = per.into_iter();
        let mut cf_iter = cf.into_iter();
        let mut cq_iter = cq.into_iter();
        for i in 0..N_STRIDES {
            let h = if i % 2 == 0 { &mut ha } else { &mut hb };
            if i > 0 {
                let b = coarse_iter.next().ok_or(missing)?;
                let nf = coords[i - 1].len();
                let parent = prefix(b.parent, nf)?;
                let offset = prefix(b.offset, nf)?;
                let dm = build_down2(coords[i - 1], h, b.coords, b.children, parent, offset)
                    .map_err(|e| voxel_capacity(i, cap[i], e))?;
                // Each point's voxel at stride i: the parent of its voxel at
                // stride i - 1 (parent indices were validated < n_coarse).
                for (dst, &src) in b.point_voxel.iter_mut().zip(pvs[i - 1]) {
                    *dst = if src == NO_VOXEL {
                        NO_VOXEL
                    } else {
                        dm.parent.get(src as usize).copied().unwrap_or(NO_VOXEL)
                    };
                }
                coords[i] = dm.coarse;
                pvs[i] = b.point_voxel;
                let _ = downs.push(dm);
            }
            let h: &CoordHash<'_> = h;
            let nv = coords[i].len();
            let sb = per_iter.next().ok_or(missing)?;
            let table = prefix(sb.subm3, nv * SUBM3_VOLUME)?;
            let subm3 = build_subm3(exec, coords[i], h, table)?;
            let vs = cfg.voxel_size * (1u32 << i) as f32;
            let centres = prefix(sb.centres, nv)?;
            for (m, c) in centres.iter_mut().zip(coords[i]) {
                *m = [
                    (c[0] as f32 + 0.5) * vs,
                    (c[1] as f32 + 0.5) * vs,
                    (c[2] as f32 + 0.5) * vs,
                ];
            }
            let voxel_points = VoxelPoints::build(pvs[i], nv, sb.csr)?;
            if let Some(slot) = v2p_slot(i) {
                let tf = cf_iter.next().ok_or(missing)?;
                let tq = cq_iter.next().ok_or(missing)?;
                if tables.f32() {
                    trilinear_weights_f32(exec, flat, 3, vs, nv, h, tf)?;
                }
                if tables.f32() && tables.q15() {
                    // The same corners quantised, without a second lookup.
                    trilinear_q15_from_f32(exec, tf, tq)?;
                } else if tables.q15() {
                    trilinear_weights_q15(exec, flat, 3, vs, nv, h, tq)?;
                }
                tf_out[slot] = tf;
                tq_out[slot] = tq;
            }
            let _ = strides.push(StrideGeometry {
                coords: coords[i],
                centres,
                point_voxel: pvs[i],
                voxel_points,
                subm3,
            });
        }
        Ok(LidarGeometry {
            n_points: n,
            dropped: stats.dropped(),
            strides: strides.into_array().map_err(|_| missing)?,
            down: downs.into_array().map_err(|_| missing)?,
            tables,
            corners_f32: tf_out,
            corners_q15: tq_out,
        })
    }
}

impl<'a> LidarGeometry<'a> {
    /// Points `N` (both scans).
    pub fn n_points(&self) -> usize {
        self.n_points
    }
    /// Points that were not voxelised (outside the grid).
    pub fn dropped(&self) -> usize {
        self.dropped
    }
    /// Stride index `i` (stride `2^i`), `None` for `i >= 5`.
    pub fn stride(&self, i: usize) -> Option<&StrideGeometry<'a>> {
        self.strides.get(i)
    }
    /// Voxels per stride index.
    pub fn n_voxels(&self) -> [usize; N_STRIDES] {
        let mut n = [0; N_STRIDES];
        for (d, s) in n.iter_mut().zip(&self.strides) {
            *d = s.n_voxels();
        }
        n
    }
    /// The k2 s2 down map from stride index `i` to `i + 1` (its `up()` is
    /// the transposed map), `None` for `i >= 4`.
    pub fn down(&self, i: usize) -> Option<&DownMap<'a>> {
        self.down.get(i)
    }
    /// Which corner tables were built.
    pub fn tables(&self) -> CornerTables {
        self.tables
    }
    /// The f32 trilinear corners of every point at stride index `i` (one of
    /// [`V2P_STRIDES`]; `None` otherwise or when not built).
    pub fn corners_f32(&self, i: usize) -> Option<&'a [TrilinearCorners]> {
        if !self.tables.f32() {
            return None;
        }
        v2p_slot(i).and_then(|s| self.corners_f32.get(s).copied())
    }
    /// The Q0.15 trilinear corners at stride index `i` (as
    /// [`LidarGeometry::corners_f32`]).
    pub fn corners_q15(&self, i: usize) -> Option<&'a [TrilinearCornersQ15]> {
        if !self.tables.q15() {
            return None;
        }
        v2p_slot(i).and_then(|s| self.corners_q15.get(s).copied())
    }
}
