//! Attention at the network's size: 100 queries over 16384 keys, D = 128,
//! H = 8 (d = 16), with the soft mask term, int8 and f32, single thread.
//! Throughput is MACs = 2 * Tq * Nk * D (Q.K^T and P.V), so criterion's
//! elem/s reads as MAC/s (G elem/s = GMAC/s).

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fourd_core::arena::{Arena, ARENA_ALIGN};
use fourd_core::exec::SingleThread;
use fourd_core::fixedpoint::QuantParams;
use fourd_core::kernels::attention::{
    attention_f32, attention_f32_scratch_bytes, attention_i8, attention_scratch_bytes,
    AttentionConfig, AttentionI8, AttentionInputs, AttentionQuant,
};
use fourd_testkit::rng::Rng;
use std::hint::black_box;

const TQ: usize = 100;
const NK: usize = 16384;
const D: usize = 128;
const H: usize = 8;

fn bench(c: &mut Criterion) {
    let mut rng = Rng::new(2024);
    let q8 = rng.vec_i8(TQ * D);
    let ke8 = rng.vec_i8(NK * D);
    let v8 = rng.vec_i8(NK * D);
    let m8 = rng.vec_i8(TQ * NK);
    let qf = rng.vec_f32(TQ * D, -1.0, 1.0);
    let kef = rng.vec_f32(NK * D, -1.0, 1.0);
    let vf = rng.vec_f32(NK * D, -1.0, 1.0);
    let mf = rng.vec_f32(TQ * NK, -4.0, 4.0);
    let cfg = AttentionConfig {
        d_model: D,
        heads: H,
        alpha: 0.8,
    };
    let p = |s: f32, z: i32| QuantParams::new(s, z).unwrap();
    let quant = AttentionQuant {
        q: p(0.02, 1),
        ke: p(0.02, -3),
        v: p(0.05, 0),
        mask: Some(p(0.05, 0)),
        out: p(0.02, 0),
    };
    let params = AttentionI8::new(&cfg, &quant).unwrap();
    let x8 = AttentionInputs {
        tq: TQ,
        nk: NK,
        q: &q8,
        ke: &ke8,
        v: &v8,
        mask: Some(&m8[..]),
    };
    let xf = AttentionInputs {
        tq: TQ,
        nk: NK,
        q: &qf,
        ke: &kef,
        v: &vf,
        mask: Some(&mf[..]),
    };
    let bytes = attention_scratch_bytes(NK, 1).max(attention_f32_scratch_bytes(NK, 1));
    let mut buf = vec![0u8; bytes + ARENA_ALIGN];
    let mut out8 = vec![0i8; TQ * D];
    let mut outf = vec![0f32; TQ * D];

    let mut g = c.benchmark_group("attention_gmac");
    g.sample_size(10);
    g.throughput(Throughput::Elements((2 * TQ * NK * D) as u64));
    g.bench_function("int8_tq100_nk16384_d128_h8_mask", |b| {
        b.iter(|| {
            let mut arena = Arena::new(&mut buf);
            attention_i8(
                &SingleThread,
                &params,
                black_box(&x8),
                &mut out8,
                &mut arena,
            )
            .unwrap();
            black_box(&out8);
        })
    });
    g.bench_function("f32_tq100_nk16384_d128_h8_mask", |b| {
        b.iter(|| {
            let mut arena = Arena::new(&mut buf);
            attention_f32(&SingleThread, &cfg, black_box(&xf), &mut outf, &mut arena).unwrap();
            black_box(&outf);
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
