//! Multi-head attention kept in f32 inside an int8 model (see
//! [`crate::kernels::dq`]): int8 Q, K+E, V and mask in, the f32 reference's
//! math on their dequantised values, int8 out at the layer's output
//! parameters.
//!
//! The order is [`attention_f32`](super::attention::attention_f32)'s: per
//! query and head, `logit_j = (sum_c q_c ke_jc + alpha m_j) * (1/sqrt(d))`
//! (dot in index order), [`softmax::softmax_row_f32`] in place (f64 exp
//! sum), then `out_c = sum_j p_j v_jc` in index order, blocks of 16
//! columns, accumulated in f64 and rounded once to f32. So the
//! output equals `quantize(attention_f32(dequantize(..)))` bit for bit.
//! Per part scratch: one row of `Nk` f32 logits, the same bytes as the
//! int8 kernel's `Nk` i32 logits ([`attention_dq_scratch_bytes`] ==
//! [`attention_scratch_bytes`]),
//! so a kept attention fits the all-int8 arena plan.

use crate::arena::Arena;
use crate::error::{check_capacity, checked_mul, Result};
use crate::exec::{for_each_row_part, Executor};
use crate::fmath;
use crate::kernels::attention::{
    attention_f32_scratch_bytes, attention_scratch_bytes, check_inputs, AttentionConfig,
    AttentionInputs, AttentionQuant, ATTENTION_MAX_KEYS, PV_BLOCK,
};
use crate::kernels::dq::{dequant_table, lookup};
use crate::kernels::linear::check_quant_params;
use crate::kernels::softmax;

/// Exact scratch bytes of [`attention_dq`]: `parts * nk` f32 logits.
pub const fn attention_dq_scratch_bytes(nk: usize, parts: usize) -> usize {
    attention_f32_scratch_bytes(nk, parts)
}

// A kept attention must fit the int8 arena plan.
const _: () = assert!(attention_dq_scratch_bytes(1000, 3) == attention_scratch_bytes(1000, 3));

/// A prepared float attention of an int8 model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttentionDq {
    config: AttentionConfig,
    quant: AttentionQuant,
    head_dim: usize,
}

impl AttentionDq {
    /// Checks the configuration ([`AttentionConfig::head_dim`]) and every
    /// quantisation parameter set.
    pub fn new(config: AttentionConfig, quant: AttentionQuant) -> Result<Self> {
        let head_dim = config.head_dim()?;
        for (what, p) in [
            ("attention_dq.q", quant.q),
            ("attention_dq.ke", quant.ke),
            ("attention_dq.v", quant.v),
            ("attention_dq.out", quant.out),
        ] {
            check_quant_params(what, p)?;
        }
        if let Some(m) = quant.mask {
            check_quant_params("attention_dq.mask", m)?;
        }
        Ok(AttentionDq {
            config,
            quant,
            head_dim,
        })
    }
    /// `d_model`, heads, alpha.
    pub fn config(&self) -> AttentionConfig {
        self.config
    }
    /// The int8 interface.
    pub fn quant(&self) -> AttentionQuant {
        self.quant
    }
}

/// Float attention on int8 tensors (see the module docs); scratch
/// ([`attention_dq_scratch_bytes`]) from a frame of `arena`.
///
/// Errors: as [`attention_i8`](super::attention::attention_i8).
pub fn attention_dq<E: Executor>(
    exec: &E,
    l: &AttentionDq,
    x: &AttentionInputs<'_, i8>,
    out: &mut [i8],
    arena: &mut Arena<'_>,
) -> Result<()> {
    let (cfg, qp, d) = (l.config, l.quant, l.head_dim);
    let dm = cfg.d_model;
    check_inputs(dm, x, out.len(), Some(qp.mask.is_some()))?;
    check_capacity("attention.keys", ATTENTION_MAX_KEYS, x.nk)?;
    if x.tq == 0 || dm == 0 {
        return Ok(());
    }
    if x.nk == 0 {
        // The f32 kernel writes 0 (no keys): its quantised value.
        out.fill(qp.out.quantize(0.0));
        return Ok(());
    }
    let n = exec.part_count(x.tq);
    let per = checked_mul("attention.scratch", n, x.nk)?;
    let mut frame = arena.frame();
    let logits = frame.alloc::<f32>(per)?;
    let nk = x.nk;
    let alpha = cfg.alpha;
    let inv_sqrt_d = (1.0 / fmath::sqrt64(d as f64)) as f32;
    let (tq_, tke, tv) = (
        dequant_table(qp.q),
        dequant_table(qp.ke),
        dequant_table(qp.v),
    );
    let tm = qp.mask.map(dequant_table);
    for_each_row_part(exec, x.tq, dm, out, logits, nk, |p| {
        // Lengths checked by check_inputs: q tq x D, ke / v nk x D, mask
        // tq x nk, out tq x D.
        for (i, out_row) in p.rows.clone().zip(p.out.chunks_exact_mut(dm)) {
            let q_row = &x.q[i * dm..(i + 1) * dm];
            let m_row = x.mask.map(|m| &m[i * nk..(i + 1) * nk]);
            for h in 0..cfg.heads {
                let c0 = h * d;
                let qh = &q_row[c0..c0 + d];
                for (j, l) in p.scratch.iter_mut().enumerate() {
                    let kh = &x.ke[j * dm + c0..j * dm + c0 + d];
                    let mut dot = 0.0f32;
                    for (&a, &b) in qh.iter().zip(kh) {
                        dot += lookup(&tq_, a) * lookup(&tke, b);
                    }
                    if let (Some(mr), Some(tm)) = (m_row, &tm) {
                        dot += alpha * lookup(tm, mr[j]);
                    }
                    *l = dot * inv_sqrt_d;
                }
                softmax::softmax_row_f32(p.scratch);
                let out_h = &mut out_row[c0..c0 + d];
                for (blk, ob) in out_h.chunks_mut(PV_BLOCK).enumerate() {
                    let cs = c0 + blk * PV_BLOCK;
                    // As attention_f32: exact f32 x f32 products summed in
                    // f64 in index order, rounded once to f32.
                    let mut acc = [0.0f64; PV_BLOCK];
                    for (j, &pj) in p.scratch.iter().enumerate() {
                        let vr = &x.v[j * dm + cs..j * dm + cs + ob.len()];
                        for (a, &vv) in acc.iter_mut().zip(vr) {
                            *a += pj as f64 * lookup(&tv, vv) as f64;
                        }
                    }
                    for (o, &a) in ob.iter_mut().zip(&acc) {
                        *o = qp.out.quantize(a as f32);
                    }
                }
            }
        }
    });
    Ok(())
}
