//! Kernel maps, indexed by OUTPUT voxel so a convolution can be split by
//! output rows: for output `o` and kernel offset `k`, the input voxel that
//! contributes through weight slice `W_k` (or none).
//!
//! Offset order (also the weight order `[K][c_out][c_in]` of the convs):
//! - submanifold k3: `d = (dx, dy, dz)` in `{-1,0,1}^3`,
//!   `k = 9 * (dz + 1) + 3 * (dy + 1) + (dx + 1)` (dz-major, dx fastest, as
//!   torchsparse); the centre is `k = 13`. Input of output `c` at `k` is the
//!   voxel at `c + d` (correlation, not flipped).
//! - strided down k2 s2: `d` in `{0,1}^3`, `k = 4 * dz + 2 * dy + dx`.
//!   Input of coarse output `p` at `k` is the fine voxel `2p + d` (its child).
//! - transposed up k2 s2 (reuses the down map): fine output `f` has exactly
//!   one input, its parent `p = floor(f / 2)`, at `k = offset(f)` with
//!   `f = 2p + d`.
//!
//! Maps are built by [`build_subm3`] (partitioned by output rows through the
//! executor: the 27 lookups of every output are independent) and
//! [`build_down2`] (one sequential pass in fine-voxel order, like the
//! downsample itself). They are validated on construction (every stored
//! index is below the input count), so the conv kernels can index without
//! further checks.

use crate::arena::ArenaPlan;
use crate::error::{capacity_full, check_index, check_len, Error, Result};
use crate::exec::{for_each_row_part, Executor};
use crate::kernels::sparse::hash::{CoordHash, MAX_VOXELS};
use crate::kernels::sparse::voxelize::{child_offset, parent_coord};

/// "No input voxel" in a kernel-map table.
pub const NONE: u32 = u32::MAX;
/// Kernel volume of the submanifold k3 map.
pub const SUBM3_VOLUME: usize = 27;
/// Kernel volume of the k2 s2 down and up maps.
pub const K2_VOLUME: usize = 8;
/// Index of the centre offset (0, 0, 0) of the k3 map.
pub const SUBM3_CENTER: usize = 13;

/// The offset `(dx, dy, dz)` of k3 index `k` (`k < 27`).
pub const fn subm3_offset(k: usize) -> [i32; 3] {
    [
        (k % 3) as i32 - 1,
        ((k / 3) % 3) as i32 - 1,
        ((k / 9) % 3) as i32 - 1,
    ]
}

/// The offset `(dx, dy, dz)` in `{0,1}^3` of k2 index `k` (`k < 8`).
pub const fn k2_offset(k: usize) -> [i32; 3] {
    [(k & 1) as i32, ((k >> 1) & 1) as i32, ((k >> 2) & 1) as i32]
}

/// Which kind of map.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MapKind {
    /// Submanifold k3 s1: outputs = inputs, 27 offsets.
    Subm3,
    /// Strided k2 s2: fine inputs -> coarse outputs, 8 offsets.
    Down2,
    /// Transposed k2 s2: coarse inputs -> fine outputs, 8 offsets, one
    /// input per output.
    Up2,
}

impl MapKind {
    /// Kernel volume K.
    pub const fn volume(self) -> usize {
        match self {
            MapKind::Subm3 => SUBM3_VOLUME,
            MapKind::Down2 | MapKind::Up2 => K2_VOLUME,
        }
    }
}

/// A validated, output-indexed kernel map (borrowed tables).
#[derive(Clone, Copy, Debug)]
pub struct KernelMap<'a> {
    kind: MapKind,
    n_in: usize,
    n_out: usize,
    /// Subm3 / Down2: `table[o * K + k]` = input or NONE (`n_out * K`).
    /// Up2: `table[o]` = parent (`n_out`).
    table: &'a [u32],
    /// Up2: `offset[o]` = offset id of output `o` (`n_out`); else empty.
    offset: &'a [u8],
    /// Active pairs per offset (first K entries used).
    pairs: [usize; SUBM3_VOLUME],
}

impl<'a> KernelMap<'a> {
    /// A map from an output-indexed table (`n_out * K` entries, K from
    /// `kind`, which must be `Subm3` or `Down2`), each entry `< n_in` or
    /// [`NONE`]. Checks everything and counts the pairs per offset.
    pub fn from_table(kind: MapKind, n_in: usize, table: &'a [u32]) -> Result<Self> {
        if kind == MapKind::Up2 {
            return Err(Error::InvalidParameter {
                what: "kernel_map.kind",
                reason: "the up map is built from parent and offset (from_parents)",
            });
        }
        check_counts(n_in)?;
        let vol = kind.volume();
        let n_out = table.len() / vol;
        check_len("kernel_map.table", n_out * vol, table.len())?;
        check_counts(n_out)?;
        let mut pairs = [0usize; SUBM3_VOLUME];
        for row in table.chunks_exact(vol) {
            for (k, &i) in row.iter().enumerate() {
                if i == NONE {
                    continue;
                }
                check_index("kernel_map.table", k, i as usize, n_in)?;
                pairs[k] += 1;
            }
        }
        Ok(KernelMap {
            kind,
            n_in,
            n_out,
            table,
            offset: &[],
            pairs,
        })
    }

    /// A transposed k2 s2 map: output `o` has the single input `parent[o]`
    /// (`< n_in`) at offset `offset[o]` (`< 8`).
    pub fn from_parents(n_in: usize, parent: &'a [u32], offset: &'a [u8]) -> Result<Self> {
        check_counts(n_in)?;
        check_len("kernel_map.offset", parent.len(), offset.len())?;
        check_counts(parent.len())?;
        let mut pairs = [0usize; SUBM3_VOLUME];
        for (o, (&p, &k)) in parent.iter().zip(offset).enumerate() {
            check_index("kernel_map.parent", o, p as usize, n_in)?;
            check_index("kernel_map.offset", o, k as usize, K2_VOLUME)?;
            pairs[k as usize] += 1;
        }
        Ok(KernelMap {
            kind: MapKind::Up2,
            n_in,
            n_out: parent.len(),
            table: parent,
            offset,
            pairs,
        })
    }

    /// The kind of map.
    pub fn kind(&self) -> MapKind {
        self.kind
    }
    /// Kernel volume K (27 or 8).
    pub fn volume(&self) -> usize {
        self.kind.volume()
    }
    /// Number of input voxels.
    pub fn n_in(&self) -> usize {
        self.n_in
    }
    /// Number of output voxels.
    pub fn n_out(&self) -> usize {
        self.n_out
    }
    /// Active (non-NONE) pairs per offset, `volume()` entries: the
    /// kernel-map size.
    pub fn pairs_per_offset(&self) -> &[usize] {
        &self.pairs[..self.volume()]
    }
    /// Total active pairs (MACs of a conv = this x c_in x c_out).
    pub fn total_pairs(&self) -> usize {
        self.pairs_per_offset().iter().sum()
    }

    /// The input voxel of output `o` at offset `k`, or `None` (also for
    /// `o >= n_out()` or `k >= volume()`).
    #[inline(always)]
    pub fn input(&self, o: usize, k: usize) -> Option<usize> {
        let i = match self.kind {
            MapKind::Up2 => {
                if *self.offset.get(o)? as usize != k {
                    return None;
                }
                *self.table.get(o)?
            }
            MapKind::Subm3 | MapKind::Down2 => {
                let vol = self.kind.volume();
                if k >= vol {
                    return None;
                }
                *self.table.get(o * vol + k)?
            }
        };
        if i == NONE {
            None
        } else {
            Some(i as usize)
        }
    }
}

fn check_counts(n: usize) -> Result<()> {
    crate::error::check_capacity("kernel_map.voxels", MAX_VOXELS, n)
}

/// Table entries of a submanifold k3 map over `n` voxels (`27 n`).
pub const fn subm3_table_len(n: usize) -> usize {
    n.saturating_mul(SUBM3_VOLUME)
}

/// Exact arena bytes (ArenaPlan layout) of a k3 table for up to `n` voxels.
pub const fn subm3_map_bytes(n: usize) -> usize {
    if n > usize::MAX / (4 * SUBM3_VOLUME) {
        return usize::MAX;
    }
    ArenaPlan::new().slice::<u32>(n * SUBM3_VOLUME).bytes()
}

/// Exact arena bytes (ArenaPlan layout) of the buffers of [`build_down2`]
/// for `n_fine` fine and up to `max_coarse` coarse voxels, allocated in
/// this order: coarse coords `[i32; 3] x max_coarse`, children
/// `u32 x 8 max_coarse`, parent `u32 x n_fine`, offset `u8 x n_fine` (the
/// coarse hash is separate: `hash::hash_bytes`).
pub const fn down2_map_bytes(n_fine: usize, max_coarse: usize) -> usize {
    if n_fine > usize::MAX / 64 || max_coarse > usize::MAX / 64 {
        return usize::MAX;
    }
    ArenaPlan::new()
        .slice::<[i32; 3]>(max_coarse)
        .slice::<u32>(max_coarse * K2_VOLUME)
        .slice::<u32>(n_fine)
        .slice::<u8>(n_fine)
        .bytes()
}

/// Builds the submanifold k3 map of the voxel set `coords` whose `hash`
/// maps each coordinate to its index (as left by `voxelize` /
/// `downsample2` / [`build_down2`]) into `table` (exactly
/// [`subm3_table_len`]`(coords.len())` entries). Partitioned by output rows
/// through `exec`; the result does not depend on the number of parts.
///
/// Errors: wrong table length; `hash.len() != coords.len()`; a hash that
/// does not map `coords[i]` to `i` (InvalidParameter "kernel_map.subm3.hash").
pub fn build_subm3<'t>(
    exec: &impl Executor,
    coords: &[[i32; 3]],
    hash: &CoordHash<'_>,
    table: &'t mut [u32],
) -> Result<KernelMap<'t>> {
    let n = coords.len();
    check_counts(n)?;
    check_len("kernel_map.subm3.table", subm3_table_len(n), table.len())?;
    check_len("kernel_map.subm3.hash", n, hash.len())?;
    let mut no_scratch: [u8; 0] = [];
    for_each_row_part(exec, n, SUBM3_VOLUME, table, &mut no_scratch, 0, |part| {
        let rows = coords.get(part.rows.clone()).unwrap_or(&[]);
        for (c, out) in rows.iter().zip(part.out.chunks_exact_mut(SUBM3_VOLUME)) {
            for (k, slot) in out.iter_mut().enumerate() {
                let d = subm3_offset(k);
                // Saturation only happens far outside the packable
                // range, where `find` answers None anyway.
                let q = [
                    c[0].saturating_add(d[0]),
                    c[1].saturating_add(d[1]),
                    c[2].saturating_add(d[2]),
                ];
                *slot = hash.find(q).unwrap_or(NONE);
            }
        }
    });
    // The centre lookup of voxel i must find i itself: this checks that the
    // hash indexes `coords` (a hash of another set would give a wrong map).
    for (i, row) in table.chunks_exact(SUBM3_VOLUME).enumerate() {
        if row[SUBM3_CENTER] as usize != i {
            return Err(Error::InvalidParameter {
                what: "kernel_map.subm3.hash",
                reason: "hash does not map coords[i] to i",
            });
        }
    }
    KernelMap::from_table(MapKind::Subm3, n, table)
}

/// The strided k2 s2 map between a fine voxel set and its stride-2
/// downsample, with everything the transposed up conv needs.
#[derive(Clone, Copy, Debug)]
pub struct DownMap<'a> {
    /// Coarse voxels, first-seen order (`n_coarse`).
    pub coarse: &'a [[i32; 3]],
    /// `children[p * 8 + k]`: fine voxel at `2p + k2_offset(k)`, or NONE.
    pub children: &'a [u32],
    /// `parent[f]`: coarse index of fine voxel `f`.
    pub parent: &'a [u32],
    /// `offset[f]`: k2 offset id of fine voxel `f` in its parent.
    pub offset: &'a [u8],
    down: KernelMap<'a>,
    up: KernelMap<'a>,
}

impl<'a> DownMap<'a> {
    /// Number of coarse voxels.
    pub fn n_coarse(&self) -> usize {
        self.coarse.len()
    }
    /// Number of fine voxels.
    pub fn n_fine(&self) -> usize {
        self.parent.len()
    }
    /// The strided down conv map (inputs fine, outputs coarse).
    pub fn down(&self) -> KernelMap<'a> {
        self.down
    }
    /// The transposed up conv map (inputs coarse, outputs fine), reusing
    /// `parent` and `offset`.
    pub fn up(&self) -> KernelMap<'a> {
        self.up
    }
    /// Children per offset (= pairs per offset of both maps).
    pub fn children_per_offset(&self) -> &[usize] {
        self.down.pairs_per_offset()
    }
}

/// Builds the stride-2 downsample of `fine` and its k2 s2 kernel map in one
/// pass over the fine voxels (first-seen order): coarse voxel
/// `floor(c / 2)` (inserted into `coarse_hash`, cleared first, and written
/// to `coarse`), its child slot `children[p * 8 + offset]`, and the fine
/// voxel's `parent` and `offset`.
///
/// Shapes: `children.len() == 8 * coarse.len()` (coarse capacity is
/// `min(coarse.len(), coarse_hash.capacity())`), `parent.len() ==
/// offset.len() == fine.len()`. A duplicate fine coordinate is an error
/// (InvalidParameter "kernel_map.down2.fine"): it would claim a child slot
/// twice.
pub fn build_down2<'a>(
    fine: &[[i32; 3]],
    coarse_hash: &mut CoordHash<'_>,
    coarse: &'a mut [[i32; 3]],
    children: &'a mut [u32],
    parent: &'a mut [u32],
    offset: &'a mut [u8],
) -> Result<DownMap<'a>> {
    check_counts(fine.len())?;
    check_len(
        "kernel_map.down2.children",
        coarse.len().saturating_mul(K2_VOLUME),
        children.len(),
    )?;
    check_len("kernel_map.down2.parent", fine.len(), parent.len())?;
    check_len("kernel_map.down2.offset", fine.len(), offset.len())?;
    coarse_hash.clear();
    let cap = coarse.len().min(coarse_hash.capacity());
    let full = capacity_full("kernel_map.down2.coarse", cap);
    let mut n_coarse = 0usize;
    for (f, c) in fine.iter().enumerate() {
        let pc = parent_coord(*c);
        let (p, inserted) = match coarse_hash.insert_or_get(pc) {
            Ok(r) => r,
            Err(Error::CapacityExceeded { .. }) => return Err(full),
            Err(e) => return Err(e),
        };
        let p = p as usize;
        if inserted {
            *coarse.get_mut(p).ok_or(full)? = pc;
            children
                .get_mut(p * K2_VOLUME..(p + 1) * K2_VOLUME)
                .ok_or(full)?
                .fill(NONE);
            n_coarse += 1;
        }
        let k = child_offset(*c);
        let slot = children.get_mut(p * K2_VOLUME + k as usize).ok_or(full)?;
        if *slot != NONE {
            return Err(Error::InvalidParameter {
                what: "kernel_map.down2.fine",
                reason: "duplicate voxel coordinates",
            });
        }
        // f < fine.len() <= MAX_VOXELS < u32::MAX.
        *slot = f as u32;
        parent[f] = p as u32;
        offset[f] = k;
    }
    let coarse: &'a [[i32; 3]] = &coarse[..n_coarse];
    let children: &'a [u32] = &children[..n_coarse * K2_VOLUME];
    let parent: &'a [u32] = parent;
    let offset: &'a [u8] = offset;
    let down = KernelMap::from_table(MapKind::Down2, fine.len(), children)?;
    let up = KernelMap::from_parents(n_coarse, parent, offset)?;
    Ok(DownMap {
        coarse,
        children,
        parent,
        offset,
        down,
        up,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_are_z_major() {
        assert_eq!(subm3_offset(0), [-1, -1, -1]);
        assert_eq!(subm3_offset(1), [0, -1, -1]);
        assert_eq!(subm3_offset(SUBM3_CENTER), [0, 0, 0]);
        assert_eq!(subm3_offset(26), [1, 1, 1]);
        assert_eq!(k2_offset(5), [1, 0, 1]);
        for k in 0..8 {
            assert_eq!(child_offset(k2_offset(k)) as usize, k);
        }
    }
}
