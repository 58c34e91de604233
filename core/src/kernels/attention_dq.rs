//! Multi-head attention kept in f32 inside an int8 model (see
//! [`crate::kernels::dq`]): int8 Q, K+E, V and mask in, the f32 reference's
//! math on their dequantised values, int8 out at the layer's output
//! parameters.
//!
//! It is the attention skeleton over the f32 policy with dequantising
//! inputs, so the order is [`attention_f32`](super::attention::attention_f32)'s: per
//! query and head, `logit_j = (sum_c q_c ke_jc + alpha m_j) * (1/sqrt(d))`
//! (dot in index order), [`softmax_row_f32`](crate::kernels::softmax::softmax_row_f32) in place (f64 exp
//! sum), then `out_c = sum_j p_j v_jc` in index order, blocks of 16
//! columns, accumulated in f64 and rounded once to f32. So the
//! output equals `quantize(attention_f32(dequantize(..)))` bit for bit.
//! Per part scratch: `QK_ROWS` rows of `Nk` f32 logits, the same bytes as the
//! int8 kernel's i32 logits ([`attention_dq_scratch_bytes`] ==
//! [`attention_scratch_bytes`]),
//! so a kept attention fits the all-int8 arena plan.

use crate::error::Result;
use crate::fixedpoint::QuantParams;
#[cfg(doc)]
use crate::kernels::attention::attention;
use crate::kernels::attention::{
    attention_f32_scratch_bytes, attention_scratch_bytes, AttentionConfig, AttentionLayer,
    AttentionQuant, FloatAttention, FloatIo, Heads, ATTENTION_MAX_KEYS,
};
use crate::kernels::dq::{dequant_table, lookup};
use crate::kernels::epilogue::check_quant_params;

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
    shape: Heads,
}

impl AttentionDq {
    /// Checks the configuration ([`AttentionConfig::head_dim`]) and every
    /// quantisation parameter set.
    pub fn new(config: AttentionConfig, quant: AttentionQuant) -> Result<Self> {
        let shape = config.shape(Some(quant.mask.is_some()), ATTENTION_MAX_KEYS)?;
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
            shape,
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

/// The int8 interface of the float policy: each input dequantised through
/// its table as it is read, the output quantised once.
pub struct DqAttentionIo {
    q: [f32; 256],
    ke: [f32; 256],
    v: [f32; 256],
    m: Option<[f32; 256]>,
    out: QuantParams,
}

impl FloatIo for DqAttentionIo {
    type In = i8;
    type Out = i8;
    /// K+E tiles and V blocks are dequantised into stack buffers for the
    /// f32 micro-kernels (the same values the per-element lookups give).
    const COPIES: bool = true;
    #[inline(always)]
    fn q(&self, x: i8) -> f32 {
        lookup(&self.q, x)
    }
    #[inline(always)]
    fn ke(&self, x: i8) -> f32 {
        lookup(&self.ke, x)
    }
    #[inline(always)]
    fn v(&self, x: i8) -> f32 {
        lookup(&self.v, x)
    }
    #[inline(always)]
    fn m(&self, x: i8) -> Option<f32> {
        self.m.as_ref().map(|t| lookup(t, x))
    }
    #[inline(always)]
    fn out(&self, y: f32) -> i8 {
        self.out.quantize(y)
    }
}

/// A float layer of an int8 model: the f32 policy over its int8
/// interface (the dequantisation tables built per call).
impl AttentionLayer for AttentionDq {
    type Policy = FloatAttention<DqAttentionIo>;
    fn policy(&self) -> Result<(FloatAttention<DqAttentionIo>, Heads)> {
        let qp = self.quant;
        let io = DqAttentionIo {
            q: dequant_table(qp.q),
            ke: dequant_table(qp.ke),
            v: dequant_table(qp.v),
            m: qp.mask.map(dequant_table),
            out: qp.out,
        };
        let p = FloatAttention::new(self.config.alpha, self.shape.head_dim, io);
        Ok((p, self.shape))
    }
}

/// Float attention on int8 tensors (see the module docs): [`attention`]
/// of an [`AttentionDq`]; scratch ([`attention_dq_scratch_bytes`]) from a
/// frame of `arena`. Errors: as [`attention`] of an int8 layer.
pub use crate::kernels::attention::attention as attention_dq;
