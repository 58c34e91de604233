//! Sparse conv benches on the real SemanticKITTI scan 0 voxel set at 0.1 m
//! (scalar reference kernels, one thread).
//!
//! - `sparse_conv_subm3_gmacs/{f32,i8}_c{32,64}`: submanifold k3 conv,
//!   c_in = c_out; throughput elements = MACs = active pairs x c_in x c_out,
//!   so criterion's elem/s reads as MAC/s (G elem/s = GMAC/s).
//! - `kernel_map_build/*`: voxelisation, subm k3 map and down k2 s2 map
//!   build times (elements = voxels, or points for voxelisation).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fourd_core::arena::Arena;
use fourd_core::exec::{Executor, SingleThread};
use fourd_core::fixedpoint::{Activation, QuantParams, Requant};
use fourd_core::kernels::epilogue::{ActI8, I8LayerConfig};
use fourd_core::kernels::sparse::conv::*;
use fourd_core::kernels::sparse::hash::{hash_slots, CoordHash};
use fourd_core::kernels::sparse::kernel_map::*;
use fourd_core::kernels::sparse::voxelize::{voxelize, VoxelGrid};
use fourd_testkit::rng::Rng;
use std::hint::black_box;

const CAP: usize = 1 << 17;

fn grid() -> VoxelGrid {
    VoxelGrid::new(0.1, [-100.0, -100.0, -20.0], [100.0, 100.0, 20.0]).unwrap()
}

fn benches(c: &mut Criterion) {
    let pts: Vec<f32> = fourd_testkit::data::kitti_scan(0)
        .iter()
        .flatten()
        .copied()
        .collect();
    let n_pts = pts.len() / 4;
    let (mut keys, mut vals) = (vec![0u64; hash_slots(CAP)], vec![0u32; hash_slots(CAP)]);
    let mut coords = vec![[0i32; 3]; CAP];
    let mut pv = vec![0u32; n_pts];
    let mut h = CoordHash::from_slices(&mut keys, &mut vals, CAP).unwrap();
    let st = voxelize(&pts, 4, &grid(), &mut h, &mut coords, &mut pv).unwrap();
    let vox = &coords[..st.voxels];
    let mut table = vec![0u32; subm3_table_len(vox.len())];
    let exec = SingleThread;

    {
        let mut g = c.benchmark_group("kernel_map_build");
        g.sample_size(20);
        g.throughput(Throughput::Elements(n_pts as u64));
        g.bench_function("voxelize_kitti0_points", |b| {
            let (mut k2, mut v2) = (vec![0u64; hash_slots(CAP)], vec![0u32; hash_slots(CAP)]);
            let mut h2 = CoordHash::from_slices(&mut k2, &mut v2, CAP).unwrap();
            let mut c2 = vec![[0i32; 3]; CAP];
            let mut p2 = vec![0u32; n_pts];
            b.iter(|| voxelize(black_box(&pts), 4, &grid(), &mut h2, &mut c2, &mut p2).unwrap())
        });
        g.throughput(Throughput::Elements(vox.len() as u64));
        g.bench_function("subm3_kitti0_voxels", |b| {
            b.iter(|| {
                build_subm3(&exec, black_box(vox), &h, &mut table)
                    .unwrap()
                    .total_pairs()
            })
        });
        g.bench_function("down2_kitti0_voxels", |b| {
            let (mut k2, mut v2) = (vec![0u64; hash_slots(CAP)], vec![0u32; hash_slots(CAP)]);
            let mut h2 = CoordHash::from_slices(&mut k2, &mut v2, CAP).unwrap();
            let n = vox.len();
            let (mut co, mut ch) = (vec![[0i32; 3]; n], vec![0u32; 8 * n]);
            let (mut pa, mut of) = (vec![0u32; n], vec![0u8; n]);
            b.iter(|| {
                build_down2(black_box(vox), &mut h2, &mut co, &mut ch, &mut pa, &mut of)
                    .unwrap()
                    .n_coarse()
            })
        });
        g.finish();
    }

    let map = build_subm3(&exec, vox, &h, &mut table).unwrap();
    eprintln!(
        "kitti scan 0 at 0.1 m: {} voxels, {} subm k3 pairs",
        map.n_out(),
        map.total_pairs()
    );
    let mut g = c.benchmark_group("sparse_conv_subm3_gmacs");
    g.sample_size(10);
    for ch in [32usize, 64] {
        let macs = (map.total_pairs() * ch * ch) as u64;
        g.throughput(Throughput::Elements(macs));
        let mut rng = Rng::new(ch as u64);
        let parts = exec.part_count(map.n_out());

        let w = rng.vec_f32(27 * ch * ch, -0.1, 0.1);
        let bias = rng.vec_f32(ch, -0.1, 0.1);
        let x = rng.vec_f32(map.n_in() * ch, -1.0, 1.0);
        let mut out = vec![0.0f32; map.n_out() * ch];
        let conv = SparseConvF32::new(27, ch, ch, &w, &bias, Activation::Relu).unwrap();
        let mut buf = vec![0u8; sparse_conv_f32_scratch_bytes(ch, parts) + 64];
        g.bench_function(format!("f32_c{ch}"), |b| {
            let mut arena = Arena::new(&mut buf);
            b.iter(|| {
                sparse_conv_f32(
                    &exec,
                    &conv,
                    &map,
                    black_box(&x),
                    None,
                    &mut out,
                    &mut arena,
                )
                .unwrap()
            })
        });

        let wi: Vec<i8> = (0..27 * ch * ch)
            .map(|_| rng.range_i64(-127, 127) as i8)
            .collect();
        let sw = vec![0.002f32; ch];
        let bi: Vec<i32> = (0..ch).map(|_| rng.range_i64(-1000, 1000) as i32).collect();
        let xi = rng.vec_i8(map.n_in() * ch);
        let mut oi = vec![0i8; map.n_out() * ch];
        let mut rq = vec![Requant::ZERO; ch];
        let spec = SparseConvI8Config {
            volume: 27,
            c_in: ch,
            c_out: ch,
            layer: I8LayerConfig {
                weights: &wi,
                weight_scales: &sw,
                bias: Some(&bi),
                input: QuantParams::new(0.05, -3).unwrap(),
                output: QuantParams::new(0.1, -20).unwrap(),
                residual: None,
                act: ActI8::relu(-20),
            },
        };
        let conv = SparseConvI8::prepare(&spec, &mut rq).unwrap();
        let mut buf = vec![0u8; sparse_conv_i8_scratch_bytes(ch, ch, parts) + 64];
        g.bench_function(format!("i8_c{ch}"), |b| {
            let mut arena = Arena::new(&mut buf);
            b.iter(|| {
                sparse_conv_i8(
                    &exec,
                    &conv,
                    &map,
                    black_box(&xi),
                    None,
                    &mut oi,
                    &mut arena,
                )
                .unwrap()
            })
        });
    }
    g.finish();
}

criterion_group!(sparse, benches);
criterion_main!(sparse);
