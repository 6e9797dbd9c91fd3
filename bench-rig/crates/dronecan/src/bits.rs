//! Bit packing in libcanard's scheme, the fixed-size payload buffer, range checks for
//! narrow integer fields, and IEEE 754 float16.

use std::fmt;

use super::errors::EncodeError;

/// Largest payload of the fixed-size message types (RPMCommand: 20 × int18 = 360 bits); the
/// node services' longer transfers go through [`crate::node`] instead.
pub const MAX_PAYLOAD_LEN: usize = 45;

/// A serialized payload in a fixed buffer, so encoding allocates nothing.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Payload {
    pub(super) len: u8,
    pub(super) bytes: [u8; MAX_PAYLOAD_LEN],
}

impl Payload {
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..self.len as usize]
    }

    pub(super) fn from_bits(buf: [u8; MAX_PAYLOAD_LEN], bits: usize) -> Self {
        Self { len: bits.div_ceil(8) as u8, bytes: buf }
    }
}

impl fmt::Debug for Payload {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Payload(")?;
        self.as_bytes().iter().try_for_each(|b| write!(f, "{b:02X}"))?;
        f.write_str(")")
    }
}

/// `canardEncodeScalar`: the value's little-endian bytes, the last partial byte shifted up to
/// its top bits, then copied MSB-first into the stream at `offset`.
pub(super) fn put_bits(buf: &mut [u8], offset: usize, bit_len: usize, value: u64) {
    let mut storage = value.to_le_bytes();
    if !bit_len.is_multiple_of(8) {
        storage[bit_len / 8] <<= 8 - bit_len % 8;
    }
    for i in 0..bit_len {
        let bit = storage[i / 8] >> (7 - i % 8) & 1;
        let at = offset + i;
        let mask = 0x80 >> (at % 8);
        if bit == 1 {
            buf[at / 8] |= mask;
        } else {
            buf[at / 8] &= !mask;
        }
    }
}

/// `canardDecodeScalar` without sign extension; the caller checked the bits are there.
pub(super) fn get_bits(buf: &[u8], offset: usize, bit_len: usize) -> u64 {
    let mut storage = [0u8; 8];
    for i in 0..bit_len {
        let at = offset + i;
        let bit = buf[at / 8] >> (7 - at % 8) & 1;
        storage[i / 8] |= bit << (7 - i % 8);
    }
    if !bit_len.is_multiple_of(8) {
        storage[bit_len / 8] >>= 8 - bit_len % 8;
    }
    u64::from_le_bytes(storage)
}

pub(super) fn get_signed(buf: &[u8], offset: usize, bit_len: usize) -> i64 {
    let raw = get_bits(buf, offset, bit_len);
    let shift = 64 - bit_len as u32;
    ((raw << shift) as i64) >> shift
}

pub(super) fn check_range(
    type_name: &'static str,
    field: &'static str,
    value: i64,
    bits: u32,
    signed: bool,
) -> Result<u64, EncodeError> {
    let (min, max) = if signed { (-(1i64 << (bits - 1)), (1i64 << (bits - 1)) - 1) } else { (0, (1i64 << bits) - 1) };
    if value < min || value > max {
        return Err(EncodeError::OutOfRange { type_name, field, value, min, max });
    }
    Ok(value as u64 & ((1u64 << bits) - 1))
}

pub(super) const F16_MAX: f32 = 65504.0;

/// IEEE 754 binary16 bits from f32, round to nearest, ties to even.
///
/// libcanard and pydronecan round ties away from zero instead; the two differ only for
/// values exactly halfway between two halves.
pub fn f16_from_f32(value: f32) -> u16 {
    let x = value.to_bits();
    let sign = ((x >> 16) & 0x8000) as u16;
    let exp = ((x >> 23) & 0xFF) as i32;
    let man = x & 0x7F_FFFF;
    if exp == 0xFF {
        // Keep NaN a (quiet) NaN, infinity an infinity.
        return sign | if man == 0 { 0x7C00 } else { 0x7E00 | (man >> 13) as u16 };
    }
    let e = exp - 127 + 15;
    if e >= 0x1F {
        return sign | 0x7C00;
    }
    let (mantissa, shift) = if e <= 0 {
        // Subnormal half (or zero): shift the full 24-bit significand further right.
        if e < -10 {
            return sign;
        }
        (man | 0x80_0000, (14 - e) as u32)
    } else {
        (man, 13)
    };
    let kept = mantissa >> shift;
    let rest = mantissa & ((1 << shift) - 1);
    let half = 1 << (shift - 1);
    let base = if e <= 0 { kept } else { ((e as u32) << 10) | kept };
    // A carry out of the mantissa correctly bumps the exponent (up to infinity).
    let rounded = if rest > half || (rest == half && base & 1 == 1) { base + 1 } else { base };
    sign | rounded as u16
}

/// f32 from IEEE 754 binary16 bits; exact.
pub fn f32_from_f16(bits: u16) -> f32 {
    let sign = ((bits & 0x8000) as u32) << 16;
    let exp = ((bits >> 10) & 0x1F) as u32;
    let man = (bits & 0x3FF) as u32;
    let magnitude = match exp {
        0 => return signed_subnormal(sign, man),
        0x1F => 0x7F80_0000 | (man << 13),
        _ => ((exp + 112) << 23) | (man << 13),
    };
    f32::from_bits(sign | magnitude)
}

fn signed_subnormal(sign: u32, man: u32) -> f32 {
    // man × 2^-24 is exact in f32; keeps the sign of zero.
    let v = man as f32 * f32::from_bits(0x3380_0000);
    if sign != 0 { -v } else { v }
}

/// DSDL's default "saturated" cast for float16: finite values clamp to ±65504, infinities and
/// NaN pass (as libuavcan does).
pub(super) fn f16_saturated(value: f32) -> u16 {
    let v = if value.is_finite() { value.clamp(-F16_MAX, F16_MAX) } else { value };
    f16_from_f32(v)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // in a test, a failed unwrap is a failed test
mod tests {
    use super::*;
    use crate::EscStatus;
    use crate::fixtures::*;
    use proptest::prelude::*;

    #[test]
    fn f16_known_values() {
        // pydronecan's f16_from_f32 gives the same bits for these (none is a tie).
        for (v, bits) in [
            (0.0f32, 0x0000u16),
            (-0.0, 0x8000),
            (1.0, 0x3C00),
            (0.1, 0x2E66),
            (65504.0, 0x7BFF),
            (1e-5, 0x00A8),
            (6e-8, 0x0001),
            (std::f32::consts::PI, 0x4248),
            (-1234.5678, 0xE4D3),
            (0.33333, 0x3555),
        ] {
            assert_eq!(f16_from_f32(v), bits, "{v}");
        }
        assert_eq!(f16_from_f32(f32::INFINITY), 0x7C00);
        assert_eq!(f16_from_f32(65520.0), 0x7C00); // rounds up past the largest finite
        assert!(f32_from_f16(f16_from_f32(f32::NAN)).is_nan());
        // Saturated cast: finite values clamp, infinity stays infinity.
        assert_eq!(f16_saturated(1e9), 0x7BFF);
        assert_eq!(f16_saturated(-1e9), 0xFBFF);
        assert_eq!(f16_saturated(f32::NEG_INFINITY), 0xFC00);
    }

    #[test]
    fn f16_round_trip_and_round_to_nearest_even_everywhere() {
        for bits in 0..=0xFFFFu16 {
            let v = f32_from_f16(bits);
            if v.is_nan() {
                assert!(f32_from_f16(f16_from_f32(v)).is_nan());
                continue;
            }
            assert_eq!(f16_from_f32(v), bits, "{bits:#06x}");
        }
        // Between each pair of neighbouring positive halves, the midpoint is exact in f32.
        for bits in 0..0x7BFFu16 {
            let (lo, hi) = (f32_from_f16(bits) as f64, f32_from_f16(bits + 1) as f64);
            let mid = ((lo + hi) / 2.0) as f32;
            let even = if bits % 2 == 0 { bits } else { bits + 1 };
            assert_eq!(f16_from_f32(mid), even, "tie above {bits:#06x}");
            assert_eq!(f16_from_f32(f32::from_bits(mid.to_bits() - 1)), bits);
            assert_eq!(f16_from_f32(f32::from_bits(mid.to_bits() + 1)), bits + 1);
            assert_eq!(f16_from_f32(-mid), 0x8000 | even);
        }
    }

    proptest! {
        #[test]
        fn any_float_encodes_to_nearest_half(v in any::<f32>()) {
            let s = EscStatus { voltage: v, ..esc_status() };
            let back = EscStatus::decode(s.encode().unwrap().as_bytes()).unwrap().voltage;
            if v.is_nan() {
                prop_assert!(back.is_nan());
            } else if v.abs() >= F16_MAX {
                prop_assert_eq!(back, if v.is_infinite() { v } else { F16_MAX.copysign(v) });
            } else {
                // Within half a unit in the last place of float16.
                let ulp = f32_from_f16(f16_from_f32(v.abs()) | 1) - f32_from_f16(f16_from_f32(v.abs()) & !1);
                prop_assert!((back - v).abs() <= ulp.abs(), "{} -> {}", v, back);
            }
        }
    }
}
