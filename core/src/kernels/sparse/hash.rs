//! Coordinate hash table for voxel sets, living in arena memory.
//!
//! Open addressing with linear probing over a power-of-two number of slots,
//! at least twice the voxel capacity (load factor <= 1/2, so a probe always
//! meets an empty slot and terminates). Keys are integer voxel coordinates
//! `[x, y, z]` packed into a `u64`; values are voxel indices `u32`, assigned
//! in insertion order (0, 1, 2, ...), which is what makes voxel sets
//! "first-seen order". Everything is deterministic: the hash is a fixed
//! integer mixer, no seeds, no addresses.
//!
//! Key packing: each axis is offset by `2^20` and stored in 21 bits,
//! `key = (x + 2^20) << 42 | (y + 2^20) << 21 | (z + 2^20)`, so every axis
//! must lie in [`COORD_MIN`, `COORD_MAX`] = `[-2^20, 2^20 - 1]` (at 0.1 m,
//! +-104 km). Bit 63 of a packed key is always 0, so `u64::MAX` marks an
//! empty slot.

use crate::arena::{Arena, ArenaPlan};
use crate::error::{Error, Result};

/// Bits per packed axis.
pub const COORD_BITS: u32 = 21;
/// Smallest packable coordinate on every axis (`-2^20`).
pub const COORD_MIN: i32 = -(1 << (COORD_BITS - 1));
/// Largest packable coordinate on every axis (`2^20 - 1`).
pub const COORD_MAX: i32 = (1 << (COORD_BITS - 1)) - 1;
/// Largest voxel capacity a table accepts (`u32::MAX` is reserved as the
/// "no voxel" sentinel of the kernel maps).
pub const MAX_VOXELS: usize = (u32::MAX - 1) as usize;

/// Marks an empty slot (never a packed key: bit 63 of a key is 0).
const EMPTY: u64 = u64::MAX;
const AXIS_MASK: u64 = (1 << COORD_BITS) - 1;
const AXIS_NAMES: [&str; 3] = ["hash.coord.x", "hash.coord.y", "hash.coord.z"];

/// Packs `[x, y, z]` into a key, or `None` when an axis is outside
/// [`COORD_MIN`, `COORD_MAX`].
#[inline]
pub fn try_pack_key(c: [i32; 3]) -> Option<u64> {
    let mut key = 0u64;
    for v in c {
        if !(COORD_MIN..=COORD_MAX).contains(&v) {
            return None;
        }
        // v - COORD_MIN is in [0, 2^21): no overflow, fits 21 bits.
        key = (key << COORD_BITS) | (v - COORD_MIN) as u64;
    }
    Some(key)
}

/// Packs `[x, y, z]` into a key; `OutOfRange` names the first bad axis.
pub fn pack_key(c: [i32; 3]) -> Result<u64> {
    if let Some(key) = try_pack_key(c) {
        return Ok(key);
    }
    let axis = c
        .iter()
        .position(|v| !(COORD_MIN..=COORD_MAX).contains(v))
        .unwrap_or(0);
    Err(Error::OutOfRange {
        what: AXIS_NAMES[axis.min(2)],
        index: axis,
        value: c[axis.min(2)] as i64,
        min: COORD_MIN as i64,
        max: COORD_MAX as i64,
    })
}

/// Inverse of [`pack_key`] (for any 63-bit key).
#[inline]
pub fn unpack_key(key: u64) -> [i32; 3] {
    let axis = |shift: u32| ((key >> shift) & AXIS_MASK) as i32 + COORD_MIN;
    [axis(2 * COORD_BITS), axis(COORD_BITS), axis(0)]
}

/// SplitMix64 finaliser: a fixed, well-mixing bijection of the key.
#[inline(always)]
fn mix(key: u64) -> u64 {
    let mut z = key;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Slots of a table for `max_voxels` voxels: the next power of two at or
/// above `2 * max_voxels` (1 for 0 voxels). Saturates at `usize::MAX` (which
/// no arena satisfies) when that does not fit.
pub const fn hash_slots(max_voxels: usize) -> usize {
    if max_voxels > usize::MAX / 4 {
        return usize::MAX;
    }
    (2 * max_voxels).next_power_of_two()
}

/// Exact arena bytes (from an `ARENA_ALIGN`-aligned start, layout of
/// `ArenaPlan`) of [`CoordHash::in_arena`] for `max_voxels` voxels: the key
/// slice (`u64` per slot) followed by the value slice (`u32` per slot).
/// Saturates at `usize::MAX` for absurd capacities.
pub const fn hash_bytes(max_voxels: usize) -> usize {
    let slots = hash_slots(max_voxels);
    if slots > usize::MAX / 16 {
        return usize::MAX;
    }
    ArenaPlan::new()
        .slice::<u64>(slots)
        .slice::<u32>(slots)
        .bytes()
}

/// A voxel-coordinate -> voxel-index table over borrowed slots.
#[derive(Debug)]
pub struct CoordHash<'a> {
    keys: &'a mut [u64],
    vals: &'a mut [u32],
    mask: usize,
    len: usize,
    max_voxels: usize,
}

impl<'a> CoordHash<'a> {
    /// A table over caller-provided slots, cleared. `keys` and `vals` must
    /// have the same power-of-two length of at least `2 * max_voxels`
    /// (see [`hash_slots`]), and `max_voxels <= MAX_VOXELS`.
    pub fn from_slices(
        keys: &'a mut [u64],
        vals: &'a mut [u32],
        max_voxels: usize,
    ) -> Result<Self> {
        if max_voxels > MAX_VOXELS {
            return Err(Error::CapacityExceeded {
                what: "hash.max_voxels",
                capacity: MAX_VOXELS,
                requested: max_voxels,
            });
        }
        crate::error::check_len("hash.vals", keys.len(), vals.len())?;
        let slots = keys.len();
        if !slots.is_power_of_two() {
            return Err(Error::InvalidParameter {
                what: "hash.slots",
                reason: "slot count must be a power of two",
            });
        }
        if slots / 2 < max_voxels {
            return Err(Error::ShapeMismatch {
                what: "hash.slots",
                expected: hash_slots(max_voxels),
                got: slots,
            });
        }
        let mut h = CoordHash {
            keys,
            vals,
            mask: slots - 1,
            len: 0,
            max_voxels,
        };
        h.clear();
        Ok(h)
    }

    /// A cleared table for `max_voxels` voxels carved from `arena`
    /// ([`hash_bytes`] bytes).
    pub fn in_arena(arena: &mut Arena<'a>, max_voxels: usize) -> Result<Self> {
        if max_voxels > MAX_VOXELS {
            return Err(Error::CapacityExceeded {
                what: "hash.max_voxels",
                capacity: MAX_VOXELS,
                requested: max_voxels,
            });
        }
        let slots = hash_slots(max_voxels);
        let keys = arena.alloc::<u64>(slots)?;
        let vals = arena.alloc::<u32>(slots)?;
        Self::from_slices(keys, vals, max_voxels)
    }

    /// Removes every entry (O(slots)).
    pub fn clear(&mut self) {
        self.keys.fill(EMPTY);
        self.len = 0;
    }

    /// Number of voxels stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when no voxel is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The voxel capacity (`max_voxels`).
    pub fn capacity(&self) -> usize {
        self.max_voxels
    }

    /// Number of slots (a power of two, >= 2 x capacity).
    pub fn slots(&self) -> usize {
        self.keys.len()
    }

    /// Slot holding `key`, or the empty slot where it would go.
    #[inline]
    fn probe(&self, key: u64) -> Option<usize> {
        let mut i = (mix(key) as usize) & self.mask;
        // len <= slots / 2 < slots, so an empty slot exists and the loop
        // ends within `slots` steps; the bound only guards the invariant.
        for _ in 0..self.keys.len() {
            let k = *self.keys.get(i)?;
            if k == key || k == EMPTY {
                return Some(i);
            }
            i = (i + 1) & self.mask;
        }
        None
    }

    /// The index of voxel `c`, inserting it with the next index (`len()`)
    /// when absent. Returns `(index, inserted)`. Errors: `OutOfRange` for an
    /// unpackable coordinate, `CapacityExceeded` ("hash.voxels") when a new
    /// voxel would exceed the capacity.
    pub fn insert_or_get(&mut self, c: [i32; 3]) -> Result<(u32, bool)> {
        let key = pack_key(c)?;
        let full = Error::CapacityExceeded {
            what: "hash.voxels",
            capacity: self.max_voxels,
            requested: self.len + 1,
        };
        let i = self.probe(key).ok_or(full)?;
        if self.keys[i] == key {
            return Ok((self.vals[i], false));
        }
        if self.len >= self.max_voxels {
            return Err(full);
        }
        // len < max_voxels <= MAX_VOXELS < u32::MAX: the index fits.
        let idx = self.len as u32;
        self.keys[i] = key;
        self.vals[i] = idx;
        self.len += 1;
        Ok((idx, true))
    }

    /// The index of voxel `c`, or `None` (also for unpackable coordinates,
    /// which can never be stored).
    #[inline]
    pub fn find(&self, c: [i32; 3]) -> Option<u32> {
        let key = try_pack_key(c)?;
        let i = self.probe(key)?;
        if *self.keys.get(i)? == key {
            self.vals.get(i).copied()
        } else {
            None
        }
    }
}

/// Voxel-to-point interpolation looks corners up in the same table the
/// kernel maps are built from.
impl crate::kernels::trilinear::VoxelLookup for CoordHash<'_> {
    #[inline]
    fn find(&self, c: [i32; 3]) -> Option<u32> {
        CoordHash::find(self, c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pack_roundtrip_and_limits() {
        for c in [[0, 0, 0], [-1, 2, -3], [COORD_MIN, COORD_MAX, 0]] {
            assert_eq!(unpack_key(pack_key(c).unwrap()), c);
        }
        assert!(pack_key([COORD_MAX + 1, 0, 0]).is_err());
        assert!(try_pack_key([0, 0, COORD_MIN - 1]).is_none());
        assert_eq!(pack_key([COORD_MAX; 3]).unwrap() >> 63, 0);
    }

    #[test]
    fn insert_find_capacity() {
        let mut keys = [0u64; 8];
        let mut vals = [0u32; 8];
        let mut h = CoordHash::from_slices(&mut keys, &mut vals, 4).unwrap();
        for (n, c) in [[1, 2, 3], [-1, 0, 0], [1, 2, 3], [5, 5, 5], [0, 0, 0]]
            .into_iter()
            .enumerate()
        {
            let r = h.insert_or_get(c).unwrap();
            if n == 2 {
                assert_eq!(r, (0, false));
            }
        }
        assert_eq!(h.len(), 4);
        assert_eq!(h.find([5, 5, 5]), Some(2));
        assert_eq!(h.find([9, 9, 9]), None);
        assert!(matches!(
            h.insert_or_get([7, 7, 7]),
            Err(Error::CapacityExceeded { .. })
        ));
        assert_eq!(h.insert_or_get([0, 0, 0]).unwrap(), (3, false));
    }
}
