//! The executor trait: how a kernel's rows are split into parts that may run
//! concurrently. fourd-core ships [`SingleThread`]; the harness ships a
//! 2-thread executor on std threads; an ECU integrator implements the trait on
//! its RTOS.
//!
//! Kernels split their *output* rows into contiguous ranges (see
//! [`split_range`]) and compute every output row from its inputs alone, in a
//! fixed order, so results are bit-identical for any number of parts.

use core::ops::Range;

use crate::isa::Isa;

/// Most parts a kernel will split into (bounds per-part scratch and the
/// fixed-capacity part lists kernels build on the stack).
pub const MAX_PARTS: usize = 16;

/// Runs a batch of independent parts, possibly concurrently.
pub trait Executor {
    /// How many parts kernels should split their rows into (1 ..= MAX_PARTS;
    /// values outside are clamped by [`Executor::part_count`]).
    fn parts(&self) -> usize;

    /// Calls `task` once on every element of `parts`, in any order and on any
    /// thread, and returns only when all calls have finished.
    fn run<P: Send, F: Fn(&mut P) + Sync>(&self, parts: &mut [P], task: F);

    /// Parts to use for `rows` rows: `parts()` clamped to `1..=MAX_PARTS` and
    /// to `rows` (at least 1, so empty inputs still run one empty part).
    fn part_count(&self, rows: usize) -> usize {
        self.parts().clamp(1, MAX_PARTS).min(rows.max(1))
    }

    /// The instruction set kernels run their micro-kernels on (every ISA
    /// gives identical results). Default: [`Isa::compiled`], the best one
    /// enabled at compile time (scalar for a baseline build); a std
    /// executor may detect the CPU's (`fourd_threads::ThreadPool` does),
    /// [`WithIsa`] overrides it.
    fn isa(&self) -> Isa {
        Isa::compiled()
    }
}

/// A reference to an executor is one (graph code passes `&E` down).
impl<E: Executor + ?Sized> Executor for &E {
    fn parts(&self) -> usize {
        (**self).parts()
    }
    fn run<P: Send, F: Fn(&mut P) + Sync>(&self, parts: &mut [P], task: F) {
        (**self).run(parts, task)
    }
    fn isa(&self) -> Isa {
        (**self).isa()
    }
}

/// An executor `exec` whose kernels run on `isa` (e.g. the scalar oracle,
/// or each ISA in turn in the cross-ISA tests); parts and threads are
/// `exec`'s.
#[derive(Clone, Copy, Debug)]
pub struct WithIsa<E> {
    /// The executor that runs the parts.
    pub exec: E,
    /// The instruction set its kernels use.
    pub isa: Isa,
}

impl<E: Executor> Executor for WithIsa<E> {
    fn parts(&self) -> usize {
        self.exec.parts()
    }
    fn run<P: Send, F: Fn(&mut P) + Sync>(&self, parts: &mut [P], task: F) {
        self.exec.run(parts, task)
    }
    fn isa(&self) -> Isa {
        self.isa
    }
}

/// Runs every part in order on the calling thread.
#[derive(Clone, Copy, Debug, Default)]
pub struct SingleThread;

impl Executor for SingleThread {
    fn parts(&self) -> usize {
        1
    }
    fn run<P: Send, F: Fn(&mut P) + Sync>(&self, parts: &mut [P], task: F) {
        for p in parts {
            task(p);
        }
    }
}

/// Runs parts in order on the calling thread but asks kernels for `n` parts:
/// the reference for partition-invariance tests (1, 2, 3, 7 parts must give
/// identical outputs).
#[derive(Clone, Copy, Debug)]
pub struct Sequential(pub usize);

impl Executor for Sequential {
    fn parts(&self) -> usize {
        self.0
    }
    fn run<P: Send, F: Fn(&mut P) + Sync>(&self, parts: &mut [P], task: F) {
        for p in parts {
            task(p);
        }
    }
}

/// Part `i` of `n` of `0..rows`: contiguous, balanced (sizes differ by at
/// most one), covering every row exactly once.
pub fn split_range(rows: usize, n: usize, i: usize) -> Range<usize> {
    let n = n.max(1);
    // rows * i fits: rows <= isize::MAX and i <= MAX_PARTS in practice; use
    // u128 so any inputs are exact.
    let at = |k: usize| ((rows as u128 * k as u128) / n as u128) as usize;
    at(i.min(n))..at((i + 1).min(n))
}

/// One part of a row-split kernel: its output rows and the matching chunk of
/// the output (`rows.len() * row_len` elements) and of per-part scratch.
pub struct RowPart<'a, T, S = u8> {
    /// The output rows this part computes (indices into the whole output).
    pub rows: Range<usize>,
    /// `out[rows.start * row_len .. rows.end * row_len]`.
    pub out: &'a mut [T],
    /// This part's own scratch (empty when the kernel needs none).
    pub scratch: &'a mut [S],
}

/// Splits `out` (`rows` rows of `row_len`) and `scratch` (`scratch_per_part`
/// elements per part) into parts and runs `task` on each through `exec`.
///
/// `out.len()` must be `rows * row_len` and `scratch.len()` at least
/// `exec.part_count(rows) * scratch_per_part`; kernels check both before
/// calling (a short slice here only yields shorter parts, never a panic).
pub fn for_each_row_part<E, T, S, F>(
    exec: &E,
    rows: usize,
    row_len: usize,
    out: &mut [T],
    scratch: &mut [S],
    scratch_per_part: usize,
    task: F,
) where
    E: Executor,
    T: Send,
    S: Send,
    F: Fn(&mut RowPart<'_, T, S>) + Sync,
{
    let n = exec.part_count(rows);
    let mut parts: heapless::Vec<RowPart<'_, T, S>, MAX_PARTS> = heapless::Vec::new();
    let mut out_rest = out;
    let mut scratch_rest = scratch;
    for i in 0..n {
        let r = split_range(rows, n, i);
        let take = (r.len() * row_len).min(out_rest.len());
        let (o, rest) = core::mem::take(&mut out_rest).split_at_mut(take);
        out_rest = rest;
        let stake = scratch_per_part.min(scratch_rest.len());
        let (s, srest) = core::mem::take(&mut scratch_rest).split_at_mut(stake);
        scratch_rest = srest;
        // n <= MAX_PARTS, so the push cannot fail.
        let _ = parts.push(RowPart {
            rows: r,
            out: o,
            scratch: s,
        });
    }
    exec.run(&mut parts, task);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_covers_rows_once() {
        for rows in 0..50 {
            for n in 1..=MAX_PARTS {
                let mut next = 0;
                for i in 0..n {
                    let r = split_range(rows, n, i);
                    assert_eq!(r.start, next);
                    assert!(r.len() <= rows / n + 1);
                    next = r.end;
                }
                assert_eq!(next, rows);
            }
        }
    }

    #[test]
    fn row_parts_write_disjoint_chunks() {
        let mut out = [0u32; 21];
        let mut scratch = [0u8; 0];
        for_each_row_part(&Sequential(4), 7, 3, &mut out, &mut scratch, 0, |p| {
            for (j, r) in p.rows.clone().enumerate() {
                for c in 0..3 {
                    p.out[j * 3 + c] = (r * 3 + c) as u32;
                }
            }
        });
        for (i, v) in out.iter().enumerate() {
            assert_eq!(*v as usize, i);
        }
    }
}
