//! The static arena: typed, aligned slices carved out of one caller-provided
//! byte buffer, scoped frames for scratch, and a const planner that gives the
//! exact byte count a sequence of allocations needs.
//!
//! Layout rule (shared by [`Arena`] and [`ArenaPlan`], which is why the plan is
//! exact): the arena starts at the first [`ARENA_ALIGN`]-aligned byte of the
//! buffer; each allocation of `n` values of `T` starts at the current offset
//! rounded up to `align_of::<T>()`; a [`Arena::frame`] starts at the current
//! offset rounded up to `ARENA_ALIGN` and gives all its bytes back when it is
//! dropped (stack-like release, enforced by the borrow checker).
//!
//! No `unsafe` is needed: slices are split off with `split_at_mut` and cast
//! with `bytemuck`, which checks alignment.

use crate::error::{Error, Result};
use bytemuck::Pod;
use core::mem::{align_of, size_of};

/// Alignment of the arena start and of every frame start, in bytes. Covers
/// every element type fourd uses and a cache line.
pub const ARENA_ALIGN: usize = 64;

const fn round_up(x: usize, align: usize) -> usize {
    // `align` is a power of two (an alignment).
    (x + align - 1) & !(align - 1)
}

/// A byte buffer aligned to [`ARENA_ALIGN`], for declaring the arena as a
/// `static` (or in a linker section) sized by a plan:
///
/// ```
/// use fourd_core::arena::{ArenaBuffer, ArenaPlan};
/// const PLAN: ArenaPlan = ArenaPlan::new().slice::<i8>(1000).slice::<i32>(250);
/// static mut ARENA: ArenaBuffer<{ PLAN.bytes() }> = ArenaBuffer::new();
/// ```
#[repr(C, align(64))]
pub struct ArenaBuffer<const N: usize>(pub [u8; N]);

impl<const N: usize> ArenaBuffer<N> {
    /// A zeroed buffer (`const`, so it can initialise a `static`).
    pub const fn new() -> Self {
        Self([0; N])
    }
    /// The bytes, to hand to [`Arena::new`].
    pub fn as_mut_bytes(&mut self) -> &mut [u8] {
        &mut self.0
    }
}

impl<const N: usize> Default for ArenaBuffer<N> {
    fn default() -> Self {
        Self::new()
    }
}

/// Bump allocator over a borrowed byte buffer. Allocations live as long as
/// the buffer borrow `'a`; scratch that must be released goes in a
/// [`Arena::frame`].
pub struct Arena<'a> {
    /// The bytes not yet handed out.
    rest: &'a mut [u8],
    /// Offset of `rest` from the aligned arena start.
    offset: usize,
    /// Offset of the end of the buffer from the aligned arena start.
    capacity: usize,
    /// Offset of this arena's start within the root arena (0 for a root,
    /// the frame start for a frame), so errors report root-arena totals.
    base: usize,
}

impl<'a> Arena<'a> {
    /// An arena over `buf`, starting at its first `ARENA_ALIGN`-aligned byte
    /// (a buffer from [`ArenaBuffer`] loses nothing).
    pub fn new(buf: &'a mut [u8]) -> Self {
        let skip = buf.as_ptr().align_offset(ARENA_ALIGN).min(buf.len());
        let (_, rest) = buf.split_at_mut(skip);
        let capacity = rest.len();
        Arena {
            rest,
            offset: 0,
            capacity,
            base: 0,
        }
    }

    /// Bytes used so far, padding included, from this arena's aligned start
    /// (for a frame: from the frame start).
    pub fn used(&self) -> usize {
        self.offset
    }

    /// Bytes the arena holds in total (after aligning its start).
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Bytes still free (before any alignment padding).
    pub fn remaining(&self) -> usize {
        self.capacity - self.offset
    }

    /// Carves `n` values of `T`. Their contents are unspecified (whatever the
    /// bytes held; every bit pattern is a valid `T`): callers overwrite them.
    /// Fails with the total bytes needed when the arena is too small.
    pub fn alloc<T: Pod>(&mut self, n: usize) -> Result<&'a mut [T]> {
        let align = align_of::<T>();
        let size = size_of::<T>();
        let start = round_up(self.offset, align);
        let (base, capacity) = (self.base, self.capacity);
        let too_small = |needed: usize| Error::ArenaTooSmall {
            needed: needed.saturating_add(base),
            available: capacity + base,
        };
        let bytes = n.checked_mul(size).ok_or(too_small(usize::MAX))?;
        let end = start.checked_add(bytes).ok_or(too_small(usize::MAX))?;
        if end > self.capacity {
            return Err(too_small(end));
        }
        let rest = core::mem::take(&mut self.rest);
        let (_, rest) = rest.split_at_mut(start - self.offset);
        let (mine, rest) = rest.split_at_mut(bytes);
        self.rest = rest;
        self.offset = end;
        if bytes == 0 {
            // Empty (or zero-sized-type) slices need no aligned bytes.
            return Ok(&mut []);
        }
        bytemuck::try_cast_slice_mut(mine).map_err(|_| Error::Misaligned {
            what: "arena slice",
            align,
            addr: start,
        })
    }

    /// Carves `n` values of `T`, all set to `value`.
    pub fn alloc_fill<T: Pod>(&mut self, n: usize, value: T) -> Result<&'a mut [T]> {
        let s = self.alloc::<T>(n)?;
        s.fill(value);
        Ok(s)
    }

    /// Carves `n` zeroed values of `T`.
    pub fn alloc_zeroed<T: Pod>(&mut self, n: usize) -> Result<&'a mut [T]> {
        self.alloc_fill(n, T::zeroed())
    }

    /// A scoped sub-arena over the free bytes, starting `ARENA_ALIGN`-aligned.
    /// Everything carved from it is released when it is dropped; the borrow
    /// checker forbids using this arena until then.
    pub fn frame(&mut self) -> Arena<'_> {
        let start = round_up(self.offset, ARENA_ALIGN).min(self.capacity);
        let skip = start - self.offset;
        let rest: &mut [u8] = &mut self.rest[skip..];
        let capacity = rest.len();
        // The frame counts from its own aligned start, like a plan frame, and
        // reports root-arena totals in errors via `base`.
        Arena {
            rest,
            offset: 0,
            capacity,
            base: self.base + start,
        }
    }
}

/// A const planner mirroring [`Arena`]'s layout rule exactly: replay the
/// allocations a component will make and read [`ArenaPlan::bytes`].
///
/// `bytes()` is the peak offset, which is exactly the smallest arena (from an
/// aligned start) in which the same allocations succeed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ArenaPlan {
    offset: usize,
    peak: usize,
}

impl ArenaPlan {
    /// An empty plan.
    pub const fn new() -> Self {
        ArenaPlan { offset: 0, peak: 0 }
    }

    /// Adds an allocation of `n` values of `T` (as [`Arena::alloc`]).
    pub const fn slice<T>(self, n: usize) -> Self {
        let start = round_up(self.offset, align_of::<T>());
        let end = start + n * size_of::<T>();
        ArenaPlan {
            offset: end,
            peak: if end > self.peak { end } else { self.peak },
        }
    }

    /// Adds a scoped frame (as [`Arena::frame`]) whose own plan is `inner`:
    /// the frame's bytes count towards the peak but are released afterwards.
    pub const fn frame(self, inner: ArenaPlan) -> Self {
        self.frame_bytes(inner.bytes())
    }

    /// Adds a scoped frame needing `inner_bytes` from its aligned start (for
    /// example a kernel's `*_scratch_bytes()`).
    pub const fn frame_bytes(self, inner_bytes: usize) -> Self {
        if inner_bytes == 0 {
            // An empty frame touches no bytes (and is not aligned).
            return self;
        }
        let end = round_up(self.offset, ARENA_ALIGN) + inner_bytes;
        ArenaPlan {
            offset: self.offset,
            peak: if end > self.peak { end } else { self.peak },
        }
    }

    /// Exact bytes needed from an `ARENA_ALIGN`-aligned start.
    pub const fn bytes(&self) -> usize {
        self.peak
    }

    /// Bytes needed when the buffer's start may be unaligned (adds the
    /// worst-case `ARENA_ALIGN - 1` bytes of start padding).
    pub const fn bytes_unaligned(&self) -> usize {
        self.peak + ARENA_ALIGN - 1
    }
}

impl Default for ArenaPlan {
    fn default() -> Self {
        Self::new()
    }
}
