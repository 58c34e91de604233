//! Argmax of one row, f32 and int8: the class of a panoptic query
//! ([`crate::kernels::panoptic`]) is the argmax of its class logits.
//!
//! **Order**: larger values rank first; equal values rank by **lower index
//! first** (so ties go to the lowest index). For f32, `-0.0 == +0.0` is a
//! tie, and **NaN ranks below every number** (including -inf): it never
//! wins against a number, and NaNs tie among themselves, so a row of all
//! NaN has argmax 0.
//!
//! int8: on quantised logits (`real = s (q - zp)`, `s > 0`) the raw int8
//! argmax equals that of the dequantised values, so no dequantisation is
//! needed.

use crate::error::{Error, Result};

/// A value type with the ranking described in the module doc.
trait Rank: Copy {
    /// Whether `self` ranks strictly before `other` (on a tie the earlier
    /// element wins, so this is strict).
    fn beats(self, other: Self) -> bool;
}

impl Rank for f32 {
    #[inline(always)]
    fn beats(self, other: f32) -> bool {
        // NaN never beats; any number beats NaN.
        !self.is_nan() && (other.is_nan() || self > other)
    }
}

impl Rank for i8 {
    #[inline(always)]
    fn beats(self, other: i8) -> bool {
        self > other
    }
}

/// The one loop: index and value of the best element, first on ties.
fn argmax<T: Rank>(row: &[T]) -> Result<(usize, T)> {
    let Some((&first, rest)) = row.split_first() else {
        return Err(Error::InvalidParameter {
            what: "argmax.row",
            reason: "an empty row has no argmax",
        });
    };
    let mut best = (0, first);
    for (i, &x) in rest.iter().enumerate() {
        if x.beats(best.1) {
            best = (i + 1, x);
        }
    }
    Ok(best)
}

/// Index and value of the largest element (lowest index on ties; NaN never
/// wins, all NaN gives index 0). `InvalidParameter("argmax.row")` for an
/// empty slice.
pub fn argmax_f32(row: &[f32]) -> Result<(usize, f32)> {
    argmax(row)
}

/// Index and value of the largest element (lowest index on ties).
/// `InvalidParameter("argmax.row")` for an empty slice.
pub fn argmax_i8(row: &[i8]) -> Result<(usize, i8)> {
    argmax(row)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nan_and_ties() {
        assert_eq!(argmax_f32(&[f32::NAN, 1.0, 3.0, 3.0]).map(|b| b.0), Ok(2));
        assert_eq!(argmax_f32(&[f32::NAN, f32::NAN]).map(|b| b.0), Ok(0));
        assert_eq!(
            argmax_f32(&[f32::NAN, f32::NEG_INFINITY]).map(|b| b.0),
            Ok(1)
        );
        assert_eq!(argmax_i8(&[-128, -128]), Ok((0, -128)));
    }
}
