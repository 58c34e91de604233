//! fourd-threads: a persistent std thread-pool [`Executor`] for fourd-core's
//! kernels, shared by the `fourd` harness, the benches and std integrators
//! (it depends on fourd-core and rayon-core alone, not on the harness).
//!
//! [`ThreadPool::new`]`(n)` starts `n - 1` worker threads once; they stay
//! alive, parked between calls, until the pool is dropped. Each
//! [`Executor::run`] splits the batch into up to `n` contiguous groups of
//! parts, hands groups 1.. to the workers and runs group 0 on the calling
//! thread (rayon's `in_place_scope`: the closure runs on the caller, only the
//! spawned groups go to the pool), then returns when every group is done.
//! A kernel call costs a queue push and a wake-up per worker instead of an
//! OS thread spawn.
//!
//! Kernels split their rows into parts and compute every row from its inputs
//! alone, so the results do not depend on the thread count (the tests check
//! 1, 2 and 3 threads). No `unsafe` here: the lifetime of the borrowed parts
//! across threads is rayon's scope's business.

use fourd_core::exec::{split_range, Executor, MAX_PARTS};
use fourd_core::isa::Isa;

/// Runs a kernel's parts on the calling thread plus `threads - 1` persistent
/// workers, and asks kernels for `threads` parts (the 2-core budget:
/// `ThreadPool::new(2)`, one worker). Kernels run on the CPU's best ISA
/// ([`Isa::detect`] at [`ThreadPool::new`]; [`ThreadPool::with_isa`]
/// picks another).
#[derive(Debug)]
pub struct ThreadPool {
    threads: usize,
    isa: Isa,
    /// `None` for one thread: everything runs on the caller.
    workers: Option<rayon_core::ThreadPool>,
}

/// The OS refused to start the pool's worker threads.
#[derive(Debug)]
pub struct BuildError(rayon_core::ThreadPoolBuildError);

impl core::fmt::Display for BuildError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "starting the executor's worker threads: {}", self.0)
    }
}

impl std::error::Error for BuildError {}

impl ThreadPool {
    /// A pool of `threads` threads in all (clamped to `1..=MAX_PARTS`): the
    /// caller and `threads - 1` workers, started now and kept until drop.
    pub fn new(threads: usize) -> Result<Self, BuildError> {
        let threads = threads.clamp(1, MAX_PARTS);
        let workers = if threads > 1 {
            let pool = rayon_core::ThreadPoolBuilder::new()
                .num_threads(threads - 1)
                .thread_name(|i| format!("fourd-worker-{i}"))
                .build()
                .map_err(BuildError)?;
            Some(pool)
        } else {
            None
        };
        Ok(Self {
            threads,
            isa: Isa::detect(),
            workers,
        })
    }

    /// This pool with its kernels on `isa` instead of the detected one.
    pub fn with_isa(self, isa: Isa) -> Self {
        Self { isa, ..self }
    }

    /// Threads in all (the caller included).
    pub fn threads(&self) -> usize {
        self.threads
    }
}

impl Executor for ThreadPool {
    fn parts(&self) -> usize {
        self.threads
    }

    fn isa(&self) -> Isa {
        self.isa
    }

    fn run<P: Send, F: Fn(&mut P) + Sync>(&self, parts: &mut [P], task: F) {
        let n = self.threads.min(parts.len());
        let workers = match &self.workers {
            Some(w) if n > 1 => w,
            _ => {
                for p in parts {
                    task(p);
                }
                return;
            }
        };
        let len = parts.len();
        let task = &task;
        workers.in_place_scope(|s| {
            // Contiguous, balanced groups (sizes differ by at most one); the
            // first stays on this thread and runs after the others are queued.
            let (first, mut rest) = parts.split_at_mut(split_range(len, n, 0).len());
            for i in 1..n {
                let (g, tail) =
                    core::mem::take(&mut rest).split_at_mut(split_range(len, n, i).len());
                rest = tail;
                s.spawn(move |_| {
                    for p in g {
                        task(p);
                    }
                });
            }
            for p in first {
                task(p);
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::Mutex;
    use std::thread::ThreadId;

    #[test]
    fn every_part_runs_exactly_once() {
        for threads in [1, 2, 3] {
            let pool = ThreadPool::new(threads).unwrap();
            // The same pool across calls: workers are reused.
            for len in [0usize, 1, 2, 3, 17] {
                let calls = AtomicUsize::new(0);
                let mut parts: Vec<(usize, usize)> = (0..len).map(|i| (i, 0)).collect();
                pool.run(&mut parts, |p| {
                    p.1 += 1;
                    calls.fetch_add(1, Ordering::Relaxed);
                });
                assert_eq!(
                    calls.load(Ordering::Relaxed),
                    len,
                    "{threads} threads, {len} parts"
                );
                for (i, (id, runs)) in parts.iter().enumerate() {
                    assert_eq!((*id, *runs), (i, 1), "{threads} threads, part {i} of {len}");
                }
            }
        }
    }

    #[test]
    fn caller_runs_the_first_group_and_workers_persist() {
        let pool = ThreadPool::new(2).unwrap();
        assert_eq!((pool.threads(), pool.parts()), (2, 2));
        let me = std::thread::current().id();
        let mut worker: Option<ThreadId> = None;
        for _ in 0..5 {
            let ids: Mutex<Vec<(usize, ThreadId)>> = Mutex::new(Vec::new());
            let mut parts = [0usize, 1];
            pool.run(&mut parts, |p| {
                ids.lock().unwrap().push((*p, std::thread::current().id()));
            });
            let mut ids = ids.into_inner().unwrap();
            ids.sort_by_key(|x| x.0);
            assert_eq!(ids[0].1, me, "part 0 runs on the caller");
            assert_ne!(ids[1].1, me, "part 1 runs on the worker");
            // One worker, started once: every call sees the same thread.
            assert_eq!(*worker.get_or_insert(ids[1].1), ids[1].1);
        }
    }

    #[test]
    fn isa_is_detected_and_overridable() {
        let pool = ThreadPool::new(1).unwrap();
        assert_eq!(pool.isa(), Isa::detect());
        assert_eq!(pool.with_isa(Isa::SCALAR).isa(), Isa::SCALAR);
    }

    #[test]
    fn thread_counts_are_clamped() {
        assert_eq!(ThreadPool::new(0).unwrap().threads(), 1);
        assert_eq!(ThreadPool::new(MAX_PARTS + 5).unwrap().threads(), MAX_PARTS);
    }
}
