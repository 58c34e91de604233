//! Multi-head attention with soft mask: int8 and f32 against f64, self- and
//! cross-attention, partition invariance, bad shapes, empty inputs, NaN.

use fourd_core::arena::{Arena, ARENA_ALIGN};
use fourd_core::exec::{Executor, Sequential, MAX_PARTS};
use fourd_core::fixedpoint::QuantParams;
use fourd_core::kernels::attention::{
    attention_f32, attention_f32_scratch_bytes, attention_i8, attention_scratch_bytes,
    AttentionConfig, AttentionI8, AttentionInputs, AttentionQuant, ATTENTION_MAX_KEYS, QK_ROWS,
};
use fourd_core::Error;
use fourd_testkit::rng::Rng;
use proptest::prelude::*;

const Q31: f64 = (1u64 << 31) as f64;

/// Runs `f` on an arena of exactly `bytes` bytes from an aligned start.
fn with_arena<R>(bytes: usize, f: impl FnOnce(&mut Arena<'_>) -> R) -> R {
    let mut buf = vec![0u8; bytes + ARENA_ALIGN];
    let skip = buf.as_ptr().align_offset(ARENA_ALIGN);
    let mut arena = Arena::new(&mut buf[skip..skip + bytes]);
    f(&mut arena)
}

/// One precision of the attention kernel, for [`run`].
trait Kernel: Sized {
    /// The layer's parameters.
    type Params;
    /// Exact scratch bytes.
    const SCRATCH: fn(usize, usize) -> usize;
    /// The kernel.
    fn kernel<E: Executor>(
        ex: &E,
        p: &Self::Params,
        x: &AttentionInputs<'_, Self>,
        out: &mut [Self],
        a: &mut Arena<'_>,
    ) -> Result<(), Error>;
}

/// `impl Kernel for $t`: its parameters, scratch size and kernel.
macro_rules! kernel {
    ($t:ty, $params:ty, $scratch:path, $kernel:path) => {
        impl Kernel for $t {
            type Params = $params;
            const SCRATCH: fn(usize, usize) -> usize = $scratch;
            fn kernel<E: Executor>(
                ex: &E,
                p: &$params,
                x: &AttentionInputs<'_, $t>,
                out: &mut [$t],
                a: &mut Arena<'_>,
            ) -> Result<(), Error> {
                $kernel(ex, p, x, out, a)
            }
        }
    };
}
kernel!(i8, AttentionI8, attention_scratch_bytes, attention_i8);
kernel!(
    f32,
    AttentionConfig,
    attention_f32_scratch_bytes,
    attention_f32
);

/// Runs the kernel of precision `T` on an arena of exactly the scratch bytes
/// it needs for `nk` keys and the executor's part count over `tq` queries.
fn run<E: Executor, T: Kernel>(
    ex: &E,
    p: &T::Params,
    x: &AttentionInputs<'_, T>,
    out: &mut [T],
) -> Result<(), Error> {
    with_arena((T::SCRATCH)(x.nk, ex.part_count(x.tq)), |a| {
        T::kernel(ex, p, x, out, a)
    })
}

/// f64 attention on real values; also returns per (query, head, key) the
/// probability, the logit and `sum_c |q_c ke_c| + |alpha m|` (for f32 bounds).
struct Reference {
    out: Vec<f64>,
    p: Vec<f64>,
    logit: Vec<f64>,
    mag: Vec<f64>,
}

/// `AttentionInputs` over the given tensors.
fn inputs<'a, T>(
    tq: usize,
    nk: usize,
    [q, ke, v]: [&'a [T]; 3],
    mask: Option<&'a [T]>,
) -> AttentionInputs<'a, T> {
    AttentionInputs {
        tq,
        nk,
        q,
        ke,
        v,
        mask,
    }
}

fn reference(x: &AttentionInputs<'_, f64>, dm: usize, heads: usize, alpha: f64) -> Reference {
    let (tq, nk, q, ke, v, mask) = (x.tq, x.nk, x.q, x.ke, x.v, x.mask);
    let d = dm / heads;
    let sd = (d as f64).sqrt();
    let mut r = Reference {
        out: vec![0.0; tq * dm],
        p: vec![0.0; tq * heads * nk],
        logit: vec![0.0; tq * heads * nk],
        mag: vec![0.0; tq * heads * nk],
    };
    for i in 0..tq {
        for h in 0..heads {
            let base = (i * heads + h) * nk;
            for j in 0..nk {
                let (mut dot, mut mag) = (0.0, 0.0);
                for c in h * d..(h + 1) * d {
                    dot += q[i * dm + c] * ke[j * dm + c];
                    mag += (q[i * dm + c] * ke[j * dm + c]).abs();
                }
                if let Some(m) = mask {
                    dot += alpha * m[i * nk + j];
                    mag += (alpha * m[i * nk + j]).abs();
                }
                r.logit[base + j] = dot / sd;
                r.mag[base + j] = mag;
            }
            let lg = &r.logit[base..base + nk];
            let mx = lg.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let e: Vec<f64> = lg.iter().map(|l| (l - mx).exp()).collect();
            let s: f64 = e.iter().sum();
            for (j, ej) in e.iter().enumerate() {
                r.p[base + j] = ej / s;
            }
            for c in h * d..(h + 1) * d {
                r.out[i * dm + c] = (0..nk).map(|j| r.p[base + j] * v[j * dm + c]).sum();
            }
        }
    }
    r
}

/// Bound on `|e_j / S - p|` for one deferred-normalisation weight of the
/// int8 attention (no per-key rounding): the logit perturbation
/// `p (e^(2 eta) - 1)`, the exp error E = 3 LSB of Q0.31 in numerator and
/// sum `E (1 + n) / (1 - n E)`, and the -32 clamp `n e^-32`.
fn weight_tol(p: f64, n: usize, eta: f64) -> f64 {
    let e = 3.0 / Q31;
    let n = n as f64;
    p * ((2.0 * eta).exp() - 1.0) + e * (1.0 + n) / (1.0 - n * e) + n * (-32.0f64).exp()
}

fn log_uniform(rng: &mut Rng, lo: f64, hi: f64) -> f64 {
    (lo.ln() + (hi.ln() - lo.ln()) * rng.unit()).exp()
}

fn rand_params(rng: &mut Rng, lo: f64, hi: f64) -> QuantParams {
    QuantParams::new(
        log_uniform(rng, lo, hi) as f32,
        rng.range_i64(-128, 127) as i32,
    )
    .unwrap()
}

fn deq(p: QuantParams, x: &[i8]) -> Vec<f64> {
    x.iter()
        .map(|&q| p.scale as f64 * (q as i32 - p.zero_point) as f64)
        .collect()
}

/// One random int8 case checked against f64 of the dequantised math.
///
/// Error bound per output element, in output LSB (derived):
/// - logits: the Q.K term and the mask term are each rounded once to the
///   logit scale s_L (0.5 s_L) plus the Q0.31 mantissa error of their
///   multiplier (relative 2^-31 of a term <= 2^29 s_L: 0.25 s_L), so each
///   logit is off by <= 1.5 s_L; the softmax's Q5.26 conversion adds
///   2^-27 + 2^-26. `eta = 1.5 s_L + 2^-27 + 2^-26`;
/// - each normalised weight `e_j / S` is then within
///   `beta_j = weight_tol(p_j, nk, eta)` of `p_j`;
/// - P.V is exact in i64 and the normalisation `round(acc 2^16 / S)` is
///   within 2^-16 of `sum_j (e_j / S) (v_jc - zv)` (in v LSBs), so the output
///   before requantisation is off by `sum_j beta_j |v_jc| + 2^-16 s_v`
///   (real), i.e. that over s_out in LSB;
/// - requantisation: 0.5 LSB rounding plus the multiplier's mantissa
///   error, relative 2^-31 of the value (< 2^-31 * 400 LSB);
/// - saturation to [-128, 127] is applied to the reference too (clamping
///   is 1-Lipschitz, so the bound still holds).
fn check_i8_case(seed: u64, self_attn: bool) -> Result<(), TestCaseError> {
    let mut rng = Rng::new(seed);
    let heads = rng.range_i64(1, 4) as usize;
    // Up to 40 columns per head: several 16-column P.V blocks.
    let d_max = if rng.unit() < 0.7 { 8 } else { 40 };
    let d = rng.range_i64(1, d_max) as usize;
    let dm = heads * d;
    let tq_max = if self_attn { 24 } else { 5 };
    let tq = rng.range_i64(1, tq_max) as usize;
    let nk = if self_attn {
        tq
    } else {
        rng.range_i64(1, 64) as usize
    };
    let has_mask = rng.unit() < 0.7;
    let alpha = if rng.unit() < 0.2 {
        0.0
    } else {
        rng.uniform(-3.0, 3.0)
    };
    let qq = rand_params(&mut rng, 0.002, 0.05);
    let qk = if self_attn {
        qq
    } else {
        rand_params(&mut rng, 0.002, 0.05)
    };
    let qv = if self_attn {
        qq
    } else {
        rand_params(&mut rng, 0.005, 0.1)
    };
    let qm = rand_params(&mut rng, 0.01, 0.3);
    let range = qv.scale * 255.0 * rng.uniform(0.3, 1.2);
    let qo = QuantParams::new(range / 255.0, rng.range_i64(-20, 20) as i32).unwrap();
    let q = rng.vec_i8(tq * dm);
    let ke = if self_attn {
        q.clone()
    } else {
        rng.vec_i8(nk * dm)
    };
    let v = if self_attn {
        q.clone()
    } else {
        rng.vec_i8(nk * dm)
    };
    let m = rng.vec_i8(tq * nk);
    let cfg = AttentionConfig {
        d_model: dm,
        heads,
        alpha,
    };
    let quant = AttentionQuant {
        q: qq,
        ke: qk,
        v: qv,
        mask: has_mask.then_some(qm),
        out: qo,
    };
    let params = AttentionI8::new(&cfg, &quant).unwrap();
    let x = inputs(tq, nk, [&q, &ke, &v], has_mask.then_some(&m[..]));
    let mut out = vec![0i8; tq * dm];
    run(&Sequential(2), &params, &x, &mut out).unwrap();
    let (qr, kr, vr, mr) = (deq(qq, &q), deq(qk, &ke), deq(qv, &v), deq(qm, &m));
    let xr = inputs(tq, nk, [&qr, &kr, &vr], has_mask.then_some(&mr[..]));
    let r = reference(&xr, dm, heads, alpha as f64);
    let eta = 1.5 * params.logit_scale() + 2f64.powi(-27) + 2f64.powi(-26);
    let so = qo.scale as f64;
    for i in 0..tq {
        for h in 0..heads {
            let base = (i * heads + h) * nk;
            for c in h * d..(h + 1) * d {
                let spread: f64 = (0..nk)
                    .map(|j| weight_tol(r.p[base + j], nk, eta) * vr[j * dm + c].abs())
                    .sum::<f64>()
                    / so
                    + 2f64.powi(-16) * qv.scale as f64 / so;
                let want = r.out[i * dm + c] / so + qo.zero_point as f64;
                let tol = 0.5 + spread + 2f64.powi(-31) * (want.abs() + 400.0);
                let got = out[i * dm + c] as f64;
                let want = want.clamp(-128.0, 127.0);
                prop_assert!(
                    (got - want).abs() <= tol,
                    "q {i} head {h} col {c}: got {got}, want {want}, tol {tol}"
                );
            }
        }
    }
    Ok(())
}

/// One random f32 case against f64 on the same f32 inputs (u = 2^-24,
/// gamma_n = n u / (1 - n u)), per output element:
/// - each logit is off by `eta <= gamma_(d+4) * mag / sqrt(d)` (dot of d
///   terms, + alpha m, x 1/sqrt(d) which is itself rounded), so the softmax
///   of the f32 logits is within a factor `e^(2 eta_max)` of the exact one;
/// - the f32 softmax (f64 exp sum) adds a relative `a_j = u (|dl_j| +
///   dl_max + 4) + gamma64_nk` (tests/softmax.rs; gamma64 with 2^-53), so
///   `|p~_j - p_j| <= p_j rho_j` with `rho_j = (e^(2 eta) - 1) + a_j +
///   (e^(2 eta) - 1) a_j`;
/// - P.V: exact products summed in f64 in index order (`gamma64_nk sum_j
///   p~_j |v_jc|`), rounded once to f32 (`u sum_j p~_j |v_jc|`);
/// - x 1.001 covers dropped second-order terms and the f64 reference.
fn check_f32_case(seed: u64) -> Result<(), TestCaseError> {
    let mut rng = Rng::new(seed);
    let heads = rng.range_i64(1, 4) as usize;
    let d = rng.range_i64(1, 40) as usize;
    let dm = heads * d;
    let tq = rng.range_i64(1, 5) as usize;
    let nk = rng.range_i64(1, 64) as usize;
    let has_mask = rng.unit() < 0.7;
    let alpha = rng.uniform(-2.0, 2.0);
    let amp = rng.uniform(0.1, 3.0);
    let q = rng.vec_f32(tq * dm, -amp, amp);
    let ke = rng.vec_f32(nk * dm, -amp, amp);
    let v = rng.vec_f32(nk * dm, -1.0, 1.0);
    let m = rng.vec_f32(tq * nk, -5.0, 5.0);
    let cfg = AttentionConfig {
        d_model: dm,
        heads,
        alpha,
    };
    let x = inputs(tq, nk, [&q, &ke, &v], has_mask.then_some(&m[..]));
    let mut out = vec![0f32; tq * dm];
    run(&Sequential(3), &cfg, &x, &mut out).unwrap();
    let f = |s: &[f32]| s.iter().map(|&a| a as f64).collect::<Vec<f64>>();
    let (qr, kr, vr, mr) = (f(&q), f(&ke), f(&v), f(&m));
    let xr = inputs(tq, nk, [&qr, &kr, &vr], has_mask.then_some(&mr[..]));
    let r = reference(&xr, dm, heads, alpha as f64);
    let u = 2f64.powi(-24);
    let gamma = |n: usize| n as f64 * u / (1.0 - n as f64 * u);
    let w = 2f64.powi(-53);
    let gamma64 = |n: usize| n as f64 * w / (1.0 - n as f64 * w);
    let sd = (d as f64).sqrt();
    for i in 0..tq {
        for h in 0..heads {
            let base = (i * heads + h) * nk;
            let lg = &r.logit[base..base + nk];
            let lmax = lg.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let dl_max = lg.iter().map(|l| lmax - l).fold(0.0, f64::max);
            let eta = (0..nk)
                .map(|j| gamma(d + 4) * r.mag[base + j] / sd)
                .fold(0.0, f64::max);
            let pert = (2.0 * eta).exp() - 1.0;
            for c in h * d..(h + 1) * d {
                let mut tol = 0.0;
                for j in 0..nk {
                    let a = u * (lmax - lg[j] + 2.0 * eta + dl_max + 4.0) + gamma64(nk);
                    let rho = pert + a + pert * a;
                    let pv = r.p[base + j] * vr[j * dm + c].abs();
                    tol += pv * rho + (u + gamma64(nk)) * pv * (1.0 + rho);
                }
                let tol = 1.001 * tol + 1e-37;
                let (got, want) = (out[i * dm + c] as f64, r.out[i * dm + c]);
                prop_assert!(
                    (got - want).abs() <= tol,
                    "q {i} head {h} col {c}: got {got}, want {want}, tol {tol}"
                );
            }
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn attention_i8_cross_vs_f64(seed in any::<u64>()) {
        check_i8_case(seed, false)?;
    }

    #[test]
    fn attention_i8_self_vs_f64(seed in any::<u64>()) {
        check_i8_case(seed, true)?;
    }

    #[test]
    fn attention_f32_vs_f64(seed in any::<u64>()) {
        check_f32_case(seed)?;
    }
}

/// A fixed mid-size layer used by the invariance and bad-input tests.
struct Layer {
    cfg: AttentionConfig,
    quant: AttentionQuant,
    tq: usize,
    nk: usize,
    q: Vec<i8>,
    ke: Vec<i8>,
    v: Vec<i8>,
    m: Vec<i8>,
    qf: Vec<f32>,
    kef: Vec<f32>,
    vf: Vec<f32>,
    mf: Vec<f32>,
}

fn layer(tq: usize, nk: usize, dm: usize, heads: usize) -> Layer {
    let mut rng = Rng::new(1234 + (tq * 31 + nk * 7 + dm) as u64);
    let p = |s: f32, z: i32| QuantParams::new(s, z).unwrap();
    Layer {
        cfg: AttentionConfig {
            d_model: dm,
            heads,
            alpha: -1.3,
        },
        quant: AttentionQuant {
            q: p(0.02, 3),
            ke: p(0.03, -7),
            v: p(0.05, 11),
            mask: Some(p(0.1, -20)),
            out: p(0.04, 2),
        },
        tq,
        nk,
        q: rng.vec_i8(tq * dm),
        ke: rng.vec_i8(nk * dm),
        v: rng.vec_i8(nk * dm),
        m: rng.vec_i8(tq * nk),
        qf: rng.vec_f32(tq * dm, -1.0, 1.0),
        kef: rng.vec_f32(nk * dm, -1.0, 1.0),
        vf: rng.vec_f32(nk * dm, -1.0, 1.0),
        mf: rng.vec_f32(tq * nk, -3.0, 3.0),
    }
}

impl Layer {
    fn inputs_i8(&self) -> AttentionInputs<'_, i8> {
        let (t, n) = (self.tq, self.nk);
        inputs(t, n, [&self.q, &self.ke, &self.v], Some(&self.m))
    }
    fn inputs_f32(&self) -> AttentionInputs<'_, f32> {
        let (t, n) = (self.tq, self.nk);
        inputs(t, n, [&self.qf, &self.kef, &self.vf], Some(&self.mf))
    }
    fn params(&self) -> AttentionI8 {
        AttentionI8::new(&self.cfg, &self.quant).unwrap()
    }
}

#[test]
fn partition_invariance() {
    let l = layer(11, 53, 24, 3);
    let p = l.params();
    let dm = l.cfg.d_model;
    let mut r8 = vec![0i8; l.tq * dm];
    let mut rf = vec![0f32; l.tq * dm];
    run(&Sequential(1), &p, &l.inputs_i8(), &mut r8).unwrap();
    run(&Sequential(1), &l.cfg, &l.inputs_f32(), &mut rf).unwrap();
    // Not a degenerate output.
    assert!(r8.iter().any(|&v| v != r8[0]));
    for n in [2, 3, 7] {
        let mut o8 = vec![0i8; l.tq * dm];
        let mut of = vec![0f32; l.tq * dm];
        run(&Sequential(n), &p, &l.inputs_i8(), &mut o8).unwrap();
        run(&Sequential(n), &l.cfg, &l.inputs_f32(), &mut of).unwrap();
        assert_eq!(o8, r8, "int8, {n} parts");
        let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&of), bits(&rf), "f32, {n} parts");
    }
}

#[test]
fn bad_shapes_and_params() {
    let l = layer(3, 5, 8, 2);
    let p = l.params();
    let ex = Sequential(2);
    let mut out = vec![0i8; 3 * 8];
    let mut outf = vec![0f32; 3 * 8];
    let big = attention_scratch_bytes(5, MAX_PARTS) + attention_f32_scratch_bytes(5, MAX_PARTS);

    // D % H != 0, H = 0, non-finite alpha, head dim above the i32 bound.
    let bad = AttentionConfig {
        d_model: 8,
        heads: 3,
        alpha: 1.0,
    };
    let want = Error::ShapeMismatch {
        what: "attention.d_model % heads",
        expected: 0,
        got: 2,
    };
    assert_eq!(AttentionI8::new(&bad, &l.quant).err(), Some(want));
    let r = with_arena(big, |a| {
        attention_f32(&ex, &bad, &l.inputs_f32(), &mut outf, a)
    });
    assert_eq!(r.err(), Some(want));
    let zero = AttentionConfig { heads: 0, ..l.cfg };
    assert!(matches!(
        AttentionI8::new(&zero, &l.quant),
        Err(Error::InvalidParameter {
            what: "attention.heads",
            ..
        })
    ));
    let nan = AttentionConfig {
        alpha: f32::NAN,
        ..l.cfg
    };
    assert_eq!(
        AttentionI8::new(&nan, &l.quant),
        Err(Error::NonFinite {
            what: "attention.alpha",
            index: 0
        })
    );
    assert_eq!(
        with_arena(big, |a| attention_f32(
            &ex,
            &nan,
            &l.inputs_f32(),
            &mut outf,
            a
        )),
        Err(Error::NonFinite {
            what: "attention.alpha",
            index: 0
        })
    );
    let wide = AttentionConfig {
        d_model: 33_026,
        heads: 1,
        alpha: 1.0,
    };
    assert_eq!(
        AttentionI8::new(&wide, &l.quant),
        Err(Error::CapacityExceeded {
            what: "attention.head_dim",
            capacity: 33_025,
            requested: 33_026
        })
    );
    let badq = AttentionQuant {
        v: QuantParams {
            scale: -1.0,
            zero_point: 0,
        },
        ..l.quant
    };
    assert!(matches!(
        AttentionI8::new(&l.cfg, &badq),
        Err(Error::InvalidParameter {
            what: "quant.scale",
            ..
        })
    ));

    // Wrong lengths.
    let short = vec![0i8; 7];
    let cases: [(AttentionInputs<'_, i8>, &'static str, usize, usize); 4] = [
        (
            AttentionInputs {
                q: &short,
                ..l.inputs_i8()
            },
            "attention.q",
            24,
            7,
        ),
        (
            AttentionInputs {
                ke: &short,
                ..l.inputs_i8()
            },
            "attention.ke",
            40,
            7,
        ),
        (
            AttentionInputs {
                v: &short,
                ..l.inputs_i8()
            },
            "attention.v",
            40,
            7,
        ),
        (
            AttentionInputs {
                mask: Some(&short),
                ..l.inputs_i8()
            },
            "attention.mask",
            15,
            7,
        ),
    ];
    for (x, what, expected, got) in cases {
        let r = with_arena(big, |a| attention_i8(&ex, &p, &x, &mut out, a));
        assert_eq!(
            r,
            Err(Error::ShapeMismatch {
                what,
                expected,
                got
            })
        );
    }
    let r = with_arena(big, |a| {
        attention_i8(&ex, &p, &l.inputs_i8(), &mut out[..20], a)
    });
    assert_eq!(
        r,
        Err(Error::ShapeMismatch {
            what: "attention.out",
            expected: 24,
            got: 20
        })
    );
    let shortf = vec![0f32; 14];
    let x = AttentionInputs {
        mask: Some(&shortf),
        ..l.inputs_f32()
    };
    let r = with_arena(big, |a| attention_f32(&ex, &l.cfg, &x, &mut outf, a));
    assert_eq!(
        r,
        Err(Error::ShapeMismatch {
            what: "attention.mask",
            expected: 15,
            got: 14
        })
    );
    let x = AttentionInputs {
        v: &shortf,
        ..l.inputs_f32()
    };
    let r = with_arena(big, |a| attention_f32(&ex, &l.cfg, &x, &mut outf, a));
    assert_eq!(
        r,
        Err(Error::ShapeMismatch {
            what: "attention.v",
            expected: 40,
            got: 14
        })
    );

    // Mask presence must match the prepared layer.
    let x = AttentionInputs {
        mask: None,
        ..l.inputs_i8()
    };
    let r = with_arena(big, |a| attention_i8(&ex, &p, &x, &mut out, a));
    assert!(matches!(
        r,
        Err(Error::InvalidParameter {
            what: "attention.mask",
            ..
        })
    ));
    let unmasked = AttentionI8::new(
        &l.cfg,
        &AttentionQuant {
            mask: None,
            ..l.quant
        },
    )
    .unwrap();
    let r = with_arena(big, |a| {
        attention_i8(&ex, &unmasked, &l.inputs_i8(), &mut out, a)
    });
    assert!(matches!(
        r,
        Err(Error::InvalidParameter {
            what: "attention.mask",
            ..
        })
    ));

    // Scratch: exactly attention_scratch_bytes fits, one byte less does not.
    let parts = ex.part_count(l.tq);
    let need = attention_scratch_bytes(l.nk, parts);
    // QK_ROWS i32 logit rows per part, exps in place.
    assert_eq!(need, 2 * QK_ROWS * 5 * 4);
    assert!(with_arena(need, |a| attention_i8(&ex, &p, &l.inputs_i8(), &mut out, a)).is_ok());
    let r = with_arena(need - 1, |a| {
        attention_i8(&ex, &p, &l.inputs_i8(), &mut out, a)
    });
    assert_eq!(
        r,
        Err(Error::ArenaTooSmall {
            needed: need,
            available: need - 1
        })
    );
    let needf = attention_f32_scratch_bytes(l.nk, parts);
    assert!(with_arena(needf, |a| attention_f32(
        &ex,
        &l.cfg,
        &l.inputs_f32(),
        &mut outf,
        a
    ))
    .is_ok());
    let r = with_arena(needf - 1, |a| {
        attention_f32(&ex, &l.cfg, &l.inputs_f32(), &mut outf, a)
    });
    assert_eq!(
        r,
        Err(Error::ArenaTooSmall {
            needed: needf,
            available: needf - 1
        })
    );
}

#[test]
fn many_keys_and_key_count_limit() {
    // Attention over as many keys as a real stride-1 voxel set (~60k for a
    // SemanticKITTI scan at 0.1 m). With deferred normalisation, uniform
    // attention over values all 255 LSB above zp returns exactly that value
    // (1/256 int8 probabilities would have rounded every weight to 0), and
    // one key with a large logit among 60k dominates as in f64.
    let cfg = AttentionConfig {
        d_model: 1,
        heads: 1,
        alpha: 0.0,
    };
    let p = |s: f32, z: i32| QuantParams::new(s, z).unwrap();
    let quant = AttentionQuant {
        q: p(0.1, 0),
        ke: p(0.1, 0),
        v: p(1.0, -128),
        mask: None,
        out: p(1.0, -128),
    };
    let params = AttentionI8::new(&cfg, &quant).unwrap();
    let nk = 60_000;
    let run = |q: i8, ke: &[i8], v: &[i8]| {
        let qv = [q];
        let x = AttentionInputs {
            tq: 1,
            nk: ke.len(),
            q: &qv,
            ke,
            v,
            mask: None,
        };
        let mut out = [0i8; 1];
        run(&Sequential(1), &params, &x, &mut out).map(|_| out[0])
    };
    // Uniform (q = 0): every logit equal.
    assert_eq!(run(0, &vec![5i8; nk], &vec![127i8; nk]).unwrap(), 127);
    // Uniform over values alternating 0 and 200 above zp: mean 100 -> -28.
    let v: Vec<i8> = (0..nk)
        .map(|j| if j % 2 == 0 { -128 } else { 72 })
        .collect();
    assert_eq!(run(0, &vec![5i8; nk], &v).unwrap(), -28);
    // Needle: q.ke = 127 * 127 * 0.01 = 161 real (/sqrt(1)) for key 7, 0 for the
    // rest: weight of key 7 = 1 / (1 + 59999 e^-161) = 1 in f64.
    let mut ke = vec![0i8; nk];
    ke[7] = 127;
    let mut v = vec![-128i8; nk];
    v[7] = 77;
    assert_eq!(run(127, &ke, &v).unwrap(), 77);
    // One more than ATTENTION_MAX_KEYS is refused before any work.
    let big = ATTENTION_MAX_KEYS + 1;
    assert_eq!(
        run(0, &vec![0i8; big], &vec![0i8; big]),
        Err(Error::CapacityExceeded {
            what: "attention.keys",
            capacity: ATTENTION_MAX_KEYS,
            requested: big
        })
    );
}

/// Relative RMS error `sqrt(sum (got - want)^2 / sum want^2)`.
fn rel_rms(got: &[f32], want: &[f64]) -> f64 {
    let (mut e, mut n) = (0.0f64, 0.0f64);
    for (&g, &w) in got.iter().zip(want) {
        e += (g as f64 - w) * (g as f64 - w);
        n += w * w;
    }
    (e / n).sqrt()
}

/// Largest relative RMS error of the f32 attention against f64 on the same
/// f32 inputs over long key sets (voxel cross-attention at stride 1 has
/// 10^4..10^5 keys).
const F32_LONG_REL_RMS: f64 = 1e-6;

#[test]
fn f32_long_key_set_vs_f64() {
    // Key counts of real strides (4k, a stride-1 set of 34.6k, a dense scan
    // pair of 68.6k). Values with a per-column offset (as projected
    // features have), logits spread over ~+-4 plus a mask term, so the
    // softmax is far from uniform but no key dominates. The error of the
    // two long sums (exp row sum, P.V) grows with the key count when they
    // are f32 (measured with f32 sums: 1.24e-6, 4.19e-6 and 5.05e-6 here;
    // on real decoder inputs 1.4e-6 / 4.6e-5 / 7.2e-5); in f64 what is left
    // is the f32 rounding of the logits and probabilities, independent of
    // the key count (measured 2.3e-8, 2.3e-8, 2.2e-8).
    let (tq, dm, heads) = (4usize, 64usize, 4usize);
    let mut errs = vec![];
    for (nk, seed) in [(4_096usize, 11u64), (34_600, 12), (68_600, 13)] {
        let mut rng = Rng::new(seed);
        let q = rng.vec_f32(tq * dm, -1.0, 1.0);
        let ke = rng.vec_f32(nk * dm, -1.0, 1.0);
        let offs = rng.vec_f32(dm, -1.0, 1.0);
        let mut v = rng.vec_f32(nk * dm, -1.0, 1.0);
        for (i, x) in v.iter_mut().enumerate() {
            *x += offs[i % dm];
        }
        let m = rng.vec_f32(tq * nk, -3.0, 3.0);
        let cfg = AttentionConfig {
            d_model: dm,
            heads,
            alpha: 0.7,
        };
        let x = AttentionInputs {
            tq,
            nk,
            q: &q,
            ke: &ke,
            v: &v,
            mask: Some(&m),
        };
        let mut out = vec![0f32; tq * dm];
        run(&Sequential(1), &cfg, &x, &mut out).unwrap();
        let mut out3 = vec![0f32; tq * dm];
        run(&Sequential(3), &cfg, &x, &mut out3).unwrap();
        let bits = |o: &[f32]| o.iter().map(|v| v.to_bits()).collect::<Vec<u32>>();
        assert_eq!(
            bits(&out),
            bits(&out3),
            "nk {nk}: part count changed the output"
        );
        let f = |s: &[f32]| s.iter().map(|&a| a as f64).collect::<Vec<f64>>();
        let mf = f(&m);
        let (qr, kr, vr) = (f(&q), f(&ke), f(&v));
        let r = reference(&inputs(tq, nk, [&qr, &kr, &vr], Some(&mf)), dm, heads, 0.7);
        let err = rel_rms(&out, &r.out);
        eprintln!("f32 attention, {nk} keys: relative RMS error vs f64 {err:.3e}");
        errs.push((nk, err));
    }
    for (nk, err) in errs {
        assert!(
            err <= F32_LONG_REL_RMS,
            "{nk} keys: relative RMS error {err:.3e} above {F32_LONG_REL_RMS:.0e}"
        );
    }
}

#[test]
fn empty_inputs() {
    for (tq, nk) in [(0, 0), (0, 6), (4, 0)] {
        let l = layer(tq, nk, 8, 2);
        let p = l.params();
        let mut out = vec![99i8; tq * 8];
        run(&Sequential(3), &p, &l.inputs_i8(), &mut out).unwrap();
        // Nk = 0: the empty sum, real 0 = the output zero point.
        assert!(out.iter().all(|&v| v == l.quant.out.zero_point as i8));
        let mut outf = vec![99f32; tq * 8];
        run(&Sequential(3), &l.cfg, &l.inputs_f32(), &mut outf).unwrap();
        assert!(outf.iter().all(|&v| v == 0.0));
    }
    // D = 0 (H = 1, d = 0): nothing to compute.
    let cfg = AttentionConfig {
        d_model: 0,
        heads: 1,
        alpha: 1.0,
    };
    let p = |s: f32| QuantParams::new(s, 0).unwrap();
    let quant = AttentionQuant {
        q: p(0.1),
        ke: p(0.1),
        v: p(0.1),
        mask: None,
        out: p(0.1),
    };
    let params = AttentionI8::new(&cfg, &quant).unwrap();
    let x = AttentionInputs::<i8> {
        tq: 3,
        nk: 4,
        q: &[],
        ke: &[],
        v: &[],
        mask: None,
    };
    run(&Sequential(2), &params, &x, &mut []).unwrap();
}

#[test]
fn nan_propagation_f32() {
    let (tq, nk, dm, heads) = (4, 6, 8, 2);
    let d = dm / heads;
    let base = layer(tq, nk, dm, heads);
    let run = |q: &[f32], ke: &[f32], v: &[f32], m: &[f32]| {
        let x = AttentionInputs {
            tq,
            nk,
            q,
            ke,
            v,
            mask: Some(m),
        };
        let mut out = vec![0f32; tq * dm];
        run(&Sequential(2), &base.cfg, &x, &mut out).unwrap();
        out
    };
    let is_nan_slice = |o: &[f32], i: usize, h: usize| {
        o[i * dm + h * d..i * dm + (h + 1) * d]
            .iter()
            .all(|v| v.is_nan())
    };
    let finite_elsewhere = |o: &[f32], nan: &dyn Fn(usize, usize) -> bool| {
        (0..tq * dm).all(|k| nan(k / dm, k % dm) || o[k].is_finite())
    };
    // NaN in Q[1], head 1: only that query's head-1 slice.
    let mut q = base.qf.clone();
    q[dm + d + 2] = f32::NAN;
    let o = run(&q, &base.kef, &base.vf, &base.mf);
    assert!(is_nan_slice(&o, 1, 1));
    assert!(finite_elsewhere(&o, &|i, c| i == 1 && c / d == 1));
    // NaN in K+E[3], head 0: head 0 of every query.
    let mut ke = base.kef.clone();
    ke[3 * dm + 1] = f32::NAN;
    let o = run(&base.qf, &ke, &base.vf, &base.mf);
    assert!((0..tq).all(|i| is_nan_slice(&o, i, 0)));
    assert!(finite_elsewhere(&o, &|_, c| c / d == 0));
    // NaN in M[2][4]: every head of query 2.
    let mut m = base.mf.clone();
    m[2 * nk + 4] = f32::NAN;
    let o = run(&base.qf, &base.kef, &base.vf, &m);
    assert!(is_nan_slice(&o, 2, 0) && is_nan_slice(&o, 2, 1));
    assert!(finite_elsewhere(&o, &|i, _| i == 2));
    // NaN in V[5][6]: column 6 of every query.
    let mut v = base.vf.clone();
    v[5 * dm + 6] = f32::NAN;
    let o = run(&base.qf, &base.kef, &v, &base.mf);
    assert!((0..tq).all(|i| o[i * dm + 6].is_nan()));
    assert!(finite_elsewhere(&o, &|_, c| c == 6));
}

#[test]
fn mask_steers_attention_int8() {
    // Sanity of the soft mask term: with Q = 0 the logits are alpha M / sqrt(d);
    // a large mask logit on key 2 and alpha > 0 selects V[2]; alpha < 0 avoids it.
    let (tq, nk, dm) = (1, 4, 2);
    let p = |s: f32, z: i32| QuantParams::new(s, z).unwrap();
    let v: Vec<i8> = vec![10, -10, 20, -20, 100, 50, 30, -30];
    let m: Vec<i8> = vec![0, 0, 127, 0];
    let (q, ke) = (vec![0i8; tq * dm], vec![0i8; nk * dm]);
    let x = AttentionInputs {
        tq,
        nk,
        q: &q,
        ke: &ke,
        v: &v,
        mask: Some(&m[..]),
    };
    for (alpha, want) in [(1.0f32, [100i8, 50]), (-1.0, [20, -20])] {
        let cfg = AttentionConfig {
            d_model: dm,
            heads: 1,
            alpha,
        };
        let quant = AttentionQuant {
            q: p(0.1, 0),
            ke: p(0.1, 0),
            v: p(0.1, 0),
            mask: Some(p(0.2, 0)),
            out: p(0.1, 0),
        };
        let params = AttentionI8::new(&cfg, &quant).unwrap();
        let mut out = [0i8; 2];
        run(&Sequential(1), &params, &x, &mut out).unwrap();
        if alpha > 0.0 {
            // alpha M / sqrt 2 = 17.96 above the rest: p(key 2) = 255/256 (saturated).
            assert!(
                (out[0] as i32 - want[0] as i32).abs() <= 1
                    && (out[1] as i32 - want[1] as i32).abs() <= 1,
                "{out:?}"
            );
        } else {
            // Key 2 gets e^-18 ~ 0: the mean of the other three values.
            assert_eq!(
                out,
                [((10 + 20 + 30) / 3) as i8, ((-10 - 20 - 30) / 3) as i8]
            );
        }
    }
}
