//! The arena: alignment, no overlap, frames release stack-like, the plan is
//! exact, and too-small buffers give the exact shortfall.

use fourd_core::arena::{Arena, ArenaBuffer, ArenaPlan, ARENA_ALIGN};
use fourd_core::Error;
use proptest::prelude::*;

fn addr_range<T>(s: &[T]) -> (usize, usize) {
    let a = s.as_ptr() as usize;
    (a, a + std::mem::size_of_val(s))
}

/// A sequence of allocations described as (element kind, count).
#[derive(Clone, Copy, Debug)]
enum Kind {
    U8,
    I16,
    I32,
    U64,
    F32,
}

fn alloc_one<'a>(a: &mut Arena<'a>, k: Kind, n: usize) -> Result<(usize, usize, usize), Error> {
    Ok(match k {
        Kind::U8 => (addr_range(a.alloc::<u8>(n)?), 1).into_tuple(),
        Kind::I16 => (addr_range(a.alloc::<i16>(n)?), 2).into_tuple(),
        Kind::I32 => (addr_range(a.alloc::<i32>(n)?), 4).into_tuple(),
        Kind::U64 => (addr_range(a.alloc::<u64>(n)?), 8).into_tuple(),
        Kind::F32 => (addr_range(a.alloc::<f32>(n)?), 4).into_tuple(),
    })
}

trait IntoTuple {
    fn into_tuple(self) -> (usize, usize, usize);
}
impl IntoTuple for ((usize, usize), usize) {
    fn into_tuple(self) -> (usize, usize, usize) {
        (self.0 .0, self.0 .1, self.1)
    }
}

fn plan_one(p: ArenaPlan, k: Kind, n: usize) -> ArenaPlan {
    match k {
        Kind::U8 => p.slice::<u8>(n),
        Kind::I16 => p.slice::<i16>(n),
        Kind::I32 => p.slice::<i32>(n),
        Kind::U64 => p.slice::<u64>(n),
        Kind::F32 => p.slice::<f32>(n),
    }
}

fn kind() -> impl Strategy<Value = Kind> {
    prop_oneof![
        Just(Kind::U8),
        Just(Kind::I16),
        Just(Kind::I32),
        Just(Kind::U64),
        Just(Kind::F32)
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    /// Random allocation sequences (with one scratch frame in the middle):
    /// every slice aligned, none overlapping a live one, all inside the
    /// buffer; the plan's byte count is exactly the peak use, so the same
    /// sequence fails in a buffer one byte smaller with that exact count.
    #[test]
    fn plan_is_exact_and_slices_are_aligned_and_disjoint(
        before in prop::collection::vec((kind(), 0usize..100), 0..8),
        inside in prop::collection::vec((kind(), 0usize..100), 0..8),
        after in prop::collection::vec((kind(), 0usize..100), 0..8),
        start_pad in 0usize..64,
    ) {
        let mut plan = ArenaPlan::new();
        for &(k, n) in &before { plan = plan_one(plan, k, n); }
        let mut inner = ArenaPlan::new();
        for &(k, n) in &inside { inner = plan_one(inner, k, n); }
        plan = plan.frame(inner);
        for &(k, n) in &after { plan = plan_one(plan, k, n); }
        let need = plan.bytes();

        // A buffer whose aligned start is `start_pad` bytes in.
        let mut backing = vec![0u8; need + 2 * ARENA_ALIGN + 64];
        let base = backing.as_ptr() as usize;
        let off = (ARENA_ALIGN - base % ARENA_ALIGN) % ARENA_ALIGN;
        let run = |buf: &mut [u8]| -> Result<(), Error> {
            let lo = buf.as_ptr() as usize;
            let hi = lo + buf.len();
            let mut arena = Arena::new(buf);
            let mut live: Vec<(usize, usize)> = Vec::new();
            let check = |live: &Vec<(usize, usize)>, (s, e, al): (usize, usize, usize)| {
                if s == e {
                    return; // empty slices may be dangling, by design
                }
                assert_eq!(s % al, 0, "misaligned");
                assert!(s >= lo && e <= hi, "outside buffer");
                for &(ls, le) in live {
                    assert!(e <= ls || s >= le, "overlap");
                }
            };
            for &(k, n) in &before {
                let r = alloc_one(&mut arena, k, n)?;
                check(&live, r);
                live.push((r.0, r.1));
            }
            {
                let mut frame = arena.frame();
                assert_eq!(frame.used(), 0);
                let mut inner_live = live.clone();
                for &(k, n) in &inside {
                    let r = alloc_one(&mut frame, k, n)?;
                    check(&inner_live, r);
                    inner_live.push((r.0, r.1));
                }
            }
            for &(k, n) in &after {
                let r = alloc_one(&mut arena, k, n)?;
                check(&live, r);
                live.push((r.0, r.1));
            }
            Ok(())
        };
        let slice = &mut backing[off + start_pad..];
        // Exactly `need` bytes after the aligned start succeed...
        let aligned_skip = (ARENA_ALIGN - (slice.as_ptr() as usize) % ARENA_ALIGN) % ARENA_ALIGN;
        let exact_len = aligned_skip + need;
        prop_assert!(run(&mut slice[..exact_len]).is_ok());
        // ...and one byte fewer fails with the exact total and capacity.
        if need > 0 {
            let err = run(&mut slice[..exact_len - 1]).unwrap_err();
            prop_assert_eq!(err, Error::ArenaTooSmall { needed: need, available: need - 1 });
        }
    }
}

#[test]
fn frame_releases_its_bytes() {
    let mut buf = ArenaBuffer::<4096>::new();
    let mut arena = Arena::new(buf.as_mut_bytes());
    let a = arena.alloc::<u32>(10).unwrap();
    a.fill(7);
    let used = arena.used();
    let first_scratch;
    {
        let mut f = arena.frame();
        let s = f.alloc::<u8>(1000).unwrap();
        first_scratch = s.as_ptr() as usize;
        s.fill(1);
    }
    assert_eq!(arena.used(), used);
    {
        let mut f = arena.frame();
        // the same bytes are handed out again
        assert_eq!(
            f.alloc::<u8>(1000).unwrap().as_ptr() as usize,
            first_scratch
        );
    }
    assert!(a.iter().all(|&x| x == 7));
}

#[test]
fn frame_errors_report_root_totals() {
    let mut buf = ArenaBuffer::<256>::new();
    let mut arena = Arena::new(buf.as_mut_bytes());
    arena.alloc::<u8>(10).unwrap();
    let mut f = arena.frame(); // starts at 64
    assert_eq!(f.capacity(), 192);
    assert_eq!(
        f.alloc::<u8>(200).unwrap_err(),
        Error::ArenaTooSmall {
            needed: 264,
            available: 256
        }
    );
}

#[test]
fn zero_sized_and_empty_allocations() {
    let mut empty: [u8; 0] = [];
    let mut arena = Arena::new(&mut empty);
    assert_eq!(arena.alloc::<i32>(0).unwrap().len(), 0);
    assert_eq!(
        arena.alloc::<i32>(1).unwrap_err(),
        Error::ArenaTooSmall {
            needed: 4,
            available: 0
        }
    );
    let mut buf = ArenaBuffer::<64>::new();
    let mut arena = Arena::new(buf.as_mut_bytes());
    assert!(arena.alloc::<u8>(usize::MAX).is_err());
    assert!(arena.alloc::<u64>(usize::MAX / 4).is_err());
    assert_eq!(arena.alloc_zeroed::<u16>(32).unwrap(), &[0u16; 32][..]);
}

const STATIC_PLAN: ArenaPlan = ArenaPlan::new()
    .slice::<i8>(1000)
    .slice::<i32>(250)
    .frame_bytes(512);
type StaticArena = ArenaBuffer<{ STATIC_PLAN.bytes() }>;

#[test]
fn static_buffer_sized_by_a_const_plan() {
    // 1000 i8, then 250 i32 at offset 1000 (aligned), then a 512-byte frame at 2048.
    assert_eq!(STATIC_PLAN.bytes(), 2048 + 512);
    // The type an ECU build would place in a `static` / linker section; boxed
    // here so the test needs no `static mut`.
    let mut buf = Box::new(StaticArena::new());
    assert_eq!(buf.0.as_ptr() as usize % ARENA_ALIGN, 0);
    let mut arena = Arena::new(buf.as_mut_bytes());
    arena.alloc::<i8>(1000).unwrap();
    arena.alloc::<i32>(250).unwrap();
    let mut f = arena.frame();
    f.alloc::<u8>(512).unwrap();
    assert!(f.alloc::<u8>(1).is_err());
}
