//! conv2d benches (scalar reference kernels). Criterion reports elements/s
//! with elements = multiply-accumulates (padded taps included:
//! out_h * out_w * c_out * k * k * c_in), so "Gelem/s" reads as GMAC/s.
//!
//! - `conv2d_3x3_s1_120x214x64_to_64_GMACs/{int8,f32}`: a ResNet layer-1 conv on
//!   the stride-4 map of a 480 x 856 image (120*214*64*64*9 = 946.6 M MAC).
//! - `conv2d_stem_7x7_s2_480x856x3_to_64_GMACs/int8`: the ResNet stem
//!   (240*428*64*147 = 966.4 M MAC).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fourd_core::exec::SingleThread;
use fourd_core::fixedpoint::{Activation, QuantParams, Requant};
use fourd_core::kernels::conv2d::{Conv2dF32, Conv2dI8, Conv2dI8Config, Conv2dShape};
use fourd_core::kernels::epilogue::{ActI8, I8LayerConfig};
use fourd_testkit::rng::Rng;
use std::hint::black_box;

fn int8_case(c: &mut Criterion, group: &str, s: Conv2dShape) {
    let d = s.validate().unwrap();
    let mut rng = Rng::new(1);
    let x = rng.vec_i8(d.input_len);
    let w: Vec<i8> = (0..d.weights_len)
        .map(|_| rng.range_i64(-127, 127) as i8)
        .collect();
    let b: Vec<i32> = (0..s.c_out)
        .map(|_| rng.range_i64(-5000, 5000) as i32)
        .collect();
    let ws = vec![0.005f32; s.c_out];
    let cfg = Conv2dI8Config {
        shape: s,
        layer: I8LayerConfig {
            weights: &w,
            weight_scales: &ws,
            bias: Some(&b),
            input: QuantParams::new(0.05, -10).unwrap(),
            output: QuantParams::new(0.5, -128).unwrap(),
            residual: None,
            act: ActI8::relu(-128),
        },
    };
    let mut rq = vec![Requant::ZERO; s.c_out];
    let conv = Conv2dI8::prepare(&cfg, &mut rq).unwrap();
    let mut out = vec![0i8; d.output_len];
    let mut g = c.benchmark_group(group);
    g.sample_size(10);
    g.throughput(Throughput::Elements(s.macs()));
    g.bench_function("int8", |bch| {
        bch.iter(|| {
            conv.run(&SingleThread, black_box(&x), None, &mut out)
                .unwrap();
            black_box(&out);
        })
    });
    g.finish();
}

fn f32_case(c: &mut Criterion, group: &str, s: Conv2dShape) {
    let d = s.validate().unwrap();
    let mut rng = Rng::new(2);
    let x = rng.vec_f32(d.input_len, -1.0, 1.0);
    let w = rng.vec_f32(d.weights_len, -0.1, 0.1);
    let b = rng.vec_f32(s.c_out, -0.1, 0.1);
    let conv = Conv2dF32::new(s, &w, Some(&b), Activation::Relu).unwrap();
    let mut out = vec![0f32; d.output_len];
    let mut g = c.benchmark_group(group);
    g.sample_size(10);
    g.throughput(Throughput::Elements(s.macs()));
    g.bench_function("f32", |bch| {
        bch.iter(|| {
            conv.run(&SingleThread, black_box(&x), None, &mut out)
                .unwrap();
            black_box(&out);
        })
    });
    g.finish();
}

fn benches(c: &mut Criterion) {
    let layer = Conv2dShape {
        h: 120,
        w: 214,
        c_in: 64,
        c_out: 64,
        k: 3,
        stride: 1,
        pad: 1,
    };
    assert_eq!(layer.macs(), 120 * 214 * 64 * 64 * 9);
    int8_case(c, "conv2d_3x3_s1_120x214x64_to_64_GMACs", layer);
    f32_case(c, "conv2d_3x3_s1_120x214x64_to_64_GMACs", layer);
    let stem = Conv2dShape {
        h: 480,
        w: 856,
        c_in: 3,
        c_out: 64,
        k: 7,
        stride: 2,
        pad: 3,
    };
    int8_case(c, "conv2d_stem_7x7_s2_480x856x3_to_64_GMACs", stem);
}

criterion_group!(conv2d, benches);
criterion_main!(conv2d);
