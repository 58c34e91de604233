//! Dense kernel benches at the sizes (one thread): linear 65536 rows
//! x 128 in x 128 out (int8 and f32) on every ISA this machine has
//! (`.../i8_relu/avx512` etc., through `WithIsa`), reported as elements/s
//! with one element = one MAC, so "Gelem/s" reads as GMAC/s; and LayerNorm
//! over 65536 x 128 (elements/s = normalised values per second).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fourd_core::exec::{SingleThread, WithIsa};
use fourd_core::fixedpoint::{Activation, QuantParams, Requant};
use fourd_core::isa::{Isa, IsaKind};
use fourd_core::kernels::epilogue::{ActI8, I8LayerConfig};
use fourd_core::kernels::layer_norm::{
    layer_norm_f32, layer_norm_i8, LayerNormChannelI8, LayerNormF32, LayerNormI8,
};
use fourd_core::kernels::linear::{linear_f32, linear_i8, LinearF32, LinearI8, LinearI8Config};
use fourd_testkit::rng::Rng;
use std::hint::black_box;

const ROWS: usize = 65536;
const C_IN: usize = 128;
const C_OUT: usize = 128;

fn bench_linear(c: &mut Criterion) {
    let mut rng = Rng::new(1);
    let macs = (ROWS * C_IN * C_OUT) as u64;
    let mut group = c.benchmark_group("linear_65536x128x128");
    group.sample_size(10);
    group.throughput(Throughput::Elements(macs));

    let w: Vec<i8> = (0..C_IN * C_OUT)
        .map(|_| rng.range_i64(-127, 127) as i8)
        .collect();
    let ws = vec![0.01f32; C_OUT];
    let bias: Vec<i32> = (0..C_OUT)
        .map(|_| rng.range_i64(-5000, 5000) as i32)
        .collect();
    let cfg = LinearI8Config {
        c_in: C_IN,
        c_out: C_OUT,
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
    let (mut rq, mut b) = (vec![Requant::ZERO; C_OUT], vec![0i32; C_OUT]);
    let layer = LinearI8::prepare(&cfg, &mut rq, &mut b).unwrap();
    let x = rng.vec_i8(ROWS * C_IN);
    let mut y = vec![0i8; ROWS * C_OUT];
    for isa in isas() {
        let exec = WithIsa {
            exec: SingleThread,
            isa,
        };
        let name = format!("i8_relu/{} (elem/s = MAC/s)", isa.name());
        group.bench_function(name, |bch| {
            bch.iter(|| {
                linear_i8(&exec, &layer, ROWS, black_box(&x), None, black_box(&mut y)).unwrap()
            })
        });
    }

    let wf = rng.vec_f32(C_IN * C_OUT, -0.1, 0.1);
    let bf = rng.vec_f32(C_OUT, -0.1, 0.1);
    let lf = LinearF32::new(C_IN, C_OUT, &wf, Some(&bf), Activation::Relu).unwrap();
    let xf = rng.vec_f32(ROWS * C_IN, -1.0, 1.0);
    let mut yf = vec![0f32; ROWS * C_OUT];
    for isa in isas() {
        let exec = WithIsa {
            exec: SingleThread,
            isa,
        };
        let name = format!("f32_relu/{} (elem/s = MAC/s)", isa.name());
        group.bench_function(name, |bch| {
            bch.iter(|| {
                linear_f32(&exec, &lf, ROWS, black_box(&xf), None, black_box(&mut yf)).unwrap()
            })
        });
    }
    group.finish();
}

/// Every ISA this machine has, scalar first.
fn isas() -> Vec<Isa> {
    IsaKind::ALL
        .into_iter()
        .filter_map(Isa::available)
        .collect()
}

fn bench_layer_norm(c: &mut Criterion) {
    let mut rng = Rng::new(2);
    let mut group = c.benchmark_group("layer_norm_65536x128");
    group.sample_size(10);
    group.throughput(Throughput::Elements((ROWS * C_IN) as u64));
    let gamma = rng.vec_f32(C_IN, 0.5, 1.5);
    let beta = rng.vec_f32(C_IN, -0.5, 0.5);
    let mut st = vec![LayerNormChannelI8::default(); C_IN];
    let ln = LayerNormI8::prepare(
        &gamma,
        &beta,
        1e-5,
        QuantParams::new(0.05, 4).unwrap(),
        QuantParams::new(4.0 / 127.0, 0).unwrap(),
        &mut st,
    )
    .unwrap();
    let x = rng.vec_i8(ROWS * C_IN);
    let mut y = vec![0i8; ROWS * C_IN];
    group.bench_function("i8 (elem/s)", |bch| {
        bch.iter(|| {
            layer_norm_i8(&SingleThread, &ln, ROWS, black_box(&x), black_box(&mut y)).unwrap()
        })
    });
    let lf = LayerNormF32::new(&gamma, &beta, 1e-5).unwrap();
    let xf = rng.vec_f32(ROWS * C_IN, -2.0, 2.0);
    let mut yf = vec![0f32; ROWS * C_IN];
    group.bench_function("f32 (elem/s)", |bch| {
        bch.iter(|| {
            layer_norm_f32(&SingleThread, &lf, ROWS, black_box(&xf), black_box(&mut yf)).unwrap()
        })
    });
    group.finish();
}

criterion_group!(benches, bench_linear, bench_layer_norm);
criterion_main!(benches);
