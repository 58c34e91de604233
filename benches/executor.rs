//! Per-call executor overhead on 2 threads: the persistent pool
//! (`fourd_threads::ThreadPool`) against the scoped executor it replaced
//! (one `std::thread::scope` spawn per kernel call, kept here only as the
//! baseline) and the single-thread executor.
//!
//! - `executor_empty_2parts/*`: a batch of two parts that do nothing (pure
//!   dispatch cost: spawn or wake-up, and the join);
//! - `linear_i8_64x64x64/*`: a small int8 linear (262,144 MAC, tens of
//!   microseconds of scalar work), the size where the dispatch cost shows;
//! - `clip_tiny_kitti_int8/*`: one whole int8 `Engine::step` of the `tiny`
//!   config on SemanticKITTI scan 1 (with scan 0 as the previous one)
//!   thinned to 4096 points: hundreds of small kernel calls per step.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fourd_core::config::{ClassSet, Config};
use fourd_core::engine::{Clip, Engine};
use fourd_core::exec::{Executor, SingleThread};
use fourd_core::fixedpoint::{QuantParams, Requant};
use fourd_core::graph::backend::I8Backend;
use fourd_core::kernels::epilogue::{ActI8, I8LayerConfig};
use fourd_core::kernels::linear::{linear_i8, LinearI8, LinearI8Config};
use fourd_core::model::{Model, Precision};
use fourd_testkit::clips::kitti_sequence;
use fourd_testkit::engine as tk;
use fourd_testkit::rng::Rng;
use fourd_threads::ThreadPool;
use std::hint::black_box;

/// The executor before the pool: the caller plus `n - 1` threads spawned
/// (scoped) on every `run`.
struct Scoped(usize);

impl Executor for Scoped {
    fn parts(&self) -> usize {
        self.0.max(1)
    }

    fn run<P: Send, F: Fn(&mut P) + Sync>(&self, parts: &mut [P], task: F) {
        let n = self.0.max(1).min(parts.len().max(1));
        if n <= 1 {
            for p in parts {
                task(p);
            }
            return;
        }
        let per = parts.len().div_ceil(n);
        let task = &task;
        std::thread::scope(|s| {
            let mut groups = parts.chunks_mut(per);
            let first = groups.next();
            for g in groups {
                s.spawn(move || {
                    for p in g {
                        task(p);
                    }
                });
            }
            if let Some(g) = first {
                for p in g {
                    task(p);
                }
            }
        });
    }
}

fn bench_empty(c: &mut Criterion) {
    let pool = ThreadPool::new(2).unwrap();
    let scoped = Scoped(2);
    let mut g = c.benchmark_group("executor_empty_2parts");
    let mut parts = [0u64; 2];
    g.bench_function("pool_2threads", |b| {
        b.iter(|| pool.run(black_box(&mut parts), |p| *p += 1))
    });
    g.bench_function("scoped_2threads", |b| {
        b.iter(|| scoped.run(black_box(&mut parts), |p| *p += 1))
    });
    g.bench_function("single_thread", |b| {
        b.iter(|| SingleThread.run(black_box(&mut parts), |p| *p += 1))
    });
    g.finish();
}

fn bench_small_linear(c: &mut Criterion) {
    const ROWS: usize = 64;
    const C: usize = 64;
    let mut rng = Rng::new(2);
    let w: Vec<i8> = (0..C * C).map(|_| rng.range_i64(-127, 127) as i8).collect();
    let ws = vec![0.01f32; C];
    let bias: Vec<i32> = (0..C).map(|_| rng.range_i64(-5000, 5000) as i32).collect();
    let cfg = LinearI8Config {
        c_in: C,
        c_out: C,
        layer: I8LayerConfig {
            weights: &w,
            weight_scales: &ws,
            bias: Some(&bias),
            input: QuantParams::new(0.05, -3).unwrap(),
            output: QuantParams::new(0.5, 10).unwrap(),
            residual: None,
            act: ActI8::relu(10),
        },
    };
    let (mut rq, mut bq) = (vec![Requant::ZERO; C], vec![0i32; C]);
    let layer = LinearI8::prepare(&cfg, &mut rq, &mut bq).unwrap();
    let x = rng.vec_i8(ROWS * C);
    let mut y = vec![0i8; ROWS * C];
    let pool = ThreadPool::new(2).unwrap();
    let scoped = Scoped(2);
    let mut g = c.benchmark_group("linear_i8_64x64x64");
    g.throughput(Throughput::Elements((ROWS * C * C) as u64));
    g.bench_function("pool_2threads", |b| {
        b.iter(|| linear_i8(&pool, &layer, ROWS, black_box(&x), None, black_box(&mut y)).unwrap())
    });
    g.bench_function("scoped_2threads", |b| {
        b.iter(|| {
            linear_i8(
                &scoped,
                &layer,
                ROWS,
                black_box(&x),
                None,
                black_box(&mut y),
            )
            .unwrap()
        })
    });
    g.bench_function("single_thread", |b| {
        b.iter(|| {
            linear_i8(
                &SingleThread,
                &layer,
                ROWS,
                black_box(&x),
                None,
                black_box(&mut y),
            )
            .unwrap()
        })
    });
    g.finish();
}

fn bench_tiny_clip(c: &mut Criterion) {
    let cfg = Config::tiny().with_classes(ClassSet::SemanticKitti);
    let seq: Vec<_> = kitti_sequence().iter().map(|s| tk::thin(s, 32)).collect();
    let clips = tk::lidar_clips(&seq);
    let m = tk::models(&cfg, 9, &clips);
    let model = Model::new(cfg, Precision::Int8, &m.int8).unwrap();
    let mut buf = vec![0u8; Engine::<I8Backend>::arena_bytes_for(&cfg, 2) + 64];
    let mut engine = Engine::<I8Backend>::with_parts(&model, &mut buf, 2).unwrap();
    let clip: &Clip<'_> = &clips[1];
    let pool = ThreadPool::new(2).unwrap();
    let scoped = Scoped(2);
    let mut g = c.benchmark_group("clip_tiny_kitti_int8");
    g.sample_size(20);
    g.bench_function("pool_2threads", |b| {
        b.iter(|| {
            engine.reset();
            black_box(engine.step(clip, &pool).unwrap().class.len())
        })
    });
    g.bench_function("scoped_2threads", |b| {
        b.iter(|| {
            engine.reset();
            black_box(engine.step(clip, &scoped).unwrap().class.len())
        })
    });
    g.bench_function("single_thread", |b| {
        b.iter(|| {
            engine.reset();
            black_box(engine.step(clip, &SingleThread).unwrap().class.len())
        })
    });
    g.finish();
}

criterion_group!(benches, bench_empty, bench_small_linear, bench_tiny_clip);
criterion_main!(benches);
