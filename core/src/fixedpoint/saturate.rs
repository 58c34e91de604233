//! Saturating narrowing casts.

/// Clamps to `[-128, 127]`.
#[inline(always)]
pub fn sat_i8(x: i32) -> i8 {
    x.clamp(i8::MIN as i32, i8::MAX as i32) as i8
}

/// Clamps to `[0, 255]`.
#[inline(always)]
pub fn sat_u8(x: i32) -> u8 {
    x.clamp(0, u8::MAX as i32) as u8
}

/// Clamps to `[-32768, 32767]`.
#[inline(always)]
pub fn sat_i16(x: i32) -> i16 {
    x.clamp(i16::MIN as i32, i16::MAX as i32) as i16
}

/// Clamps an i64 to the i32 range.
#[inline(always)]
pub fn sat_i32(x: i64) -> i32 {
    x.clamp(i32::MIN as i64, i32::MAX as i64) as i32
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn limits() {
        assert_eq!(sat_i8(i32::MAX), 127);
        assert_eq!(sat_i8(i32::MIN), -128);
        assert_eq!(sat_i8(-7), -7);
        assert_eq!(sat_u8(-1), 0);
        assert_eq!(sat_u8(300), 255);
        assert_eq!(sat_i16(40000), 32767);
        assert_eq!(sat_i32(i64::MIN), i32::MIN);
        assert_eq!(sat_i32(5), 5);
    }
}
