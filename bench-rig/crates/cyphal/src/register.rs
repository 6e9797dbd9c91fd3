//! Registers (uavcan.register.Access.1.0 and List.1.0): Cyphal's counterpart of DroneCAN's
//! params. A value keeps its type and length: a write is parsed as the register already is,
//! and a number that does not fit is refused, never clamped.

use canadensis_data_types::uavcan::primitive::array as arr;
use canadensis_data_types::uavcan::primitive::{empty_1_0, string_1_0, unstructured_1_0};
use canadensis_data_types::uavcan::register::access_1_0::{AccessRequest, AccessResponse};
use canadensis_data_types::uavcan::register::list_1_0::{ListRequest, ListResponse};
use canadensis_data_types::uavcan::register::name_1_0::Name;
use canadensis_data_types::uavcan::register::value_1_0::Value as CValue;
use canadensis_data_types::uavcan::time::synchronized_timestamp_1_0::SynchronizedTimestamp;

use crate::{DecodeError, EncodeError, decode, encode};

/// A register's value: its kind (with the bit width) and its elements.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Empty,
    /// UTF-8 text as sent; bytes that are not UTF-8 are kept (shown escaped).
    String(Vec<u8>),
    Unstructured(Vec<u8>),
    Bit(Vec<bool>),
    Integer {
        bits: u8,
        values: Vec<i64>,
    },
    Natural {
        bits: u8,
        values: Vec<u64>,
    },
    Real {
        bits: u8,
        values: Vec<f64>,
    },
}

/// One element array of canadensis's type from plain values, refusing what does not fit.
macro_rules! to_array {
    ($module:ident, $ty:ident, $variant:ident, $values:expr, $conv:expr) => {{
        let mut v = ::heapless::Vec::new();
        for x in $values {
            let y = $conv(*x).ok_or_else(|| too_big(stringify!($ty), &x.to_string()))?;
            v.push(y).map_err(|_| too_many(stringify!($ty)))?;
        }
        CValue::$variant(arr::$module::$ty { value: v })
    }};
}

fn too_big(ty: &str, v: &str) -> EncodeError {
    EncodeError::Value { field: "register value", why: format!("{v} does not fit {}", ty.to_lowercase()) }
}

fn too_many(ty: &str) -> EncodeError {
    EncodeError::Value { field: "register value", why: format!("more elements than {} holds", ty.to_lowercase()) }
}

impl Value {
    /// The DSDL kind, as yakut shows it: `natural16[2]`, `string`, `empty`.
    pub fn kind(&self) -> String {
        match self {
            Value::Empty => "empty".into(),
            Value::String(_) => "string".into(),
            Value::Unstructured(b) => format!("unstructured[{}]", b.len()),
            Value::Bit(b) => format!("bit[{}]", b.len()),
            Value::Integer { bits, values } => format!("integer{bits}[{}]", values.len()),
            Value::Natural { bits, values } => format!("natural{bits}[{}]", values.len()),
            Value::Real { bits, values } => format!("real{bits}[{}]", values.len()),
        }
    }

    fn to_c(&self) -> Result<CValue, EncodeError> {
        Ok(match self {
            Value::Empty => CValue::Empty(empty_1_0::Empty {}),
            Value::String(s) => CValue::String(string_1_0::String { value: bytes(s, "string")? }),
            Value::Unstructured(b) => {
                CValue::Unstructured(unstructured_1_0::Unstructured { value: bytes(b, "unstructured")? })
            }
            Value::Bit(b) => {
                if b.len() > 2048 {
                    return Err(too_many("bit"));
                }
                let mut a = canadensis_encoding::bits::BitArray::new(b.len());
                for (i, x) in b.iter().enumerate() {
                    a.set(i, *x);
                }
                CValue::Bit(arr::bit_1_0::Bit { value: a })
            }
            Value::Integer { bits: 64, values } => to_array!(integer64_1_0, Integer64, Integer64, values, Some),
            Value::Integer { bits: 32, values } => {
                to_array!(integer32_1_0, Integer32, Integer32, values, |x| i32::try_from(x).ok())
            }
            Value::Integer { bits: 16, values } => {
                to_array!(integer16_1_0, Integer16, Integer16, values, |x| i16::try_from(x).ok())
            }
            Value::Integer { bits: 8, values } => {
                to_array!(integer8_1_0, Integer8, Integer8, values, |x| i8::try_from(x).ok())
            }
            Value::Natural { bits: 64, values } => to_array!(natural64_1_0, Natural64, Natural64, values, Some),
            Value::Natural { bits: 32, values } => {
                to_array!(natural32_1_0, Natural32, Natural32, values, |x| u32::try_from(x).ok())
            }
            Value::Natural { bits: 16, values } => {
                to_array!(natural16_1_0, Natural16, Natural16, values, |x| u16::try_from(x).ok())
            }
            Value::Natural { bits: 8, values } => {
                to_array!(natural8_1_0, Natural8, Natural8, values, |x| u8::try_from(x).ok())
            }
            Value::Real { bits: 64, values } => to_array!(real64_1_0, Real64, Real64, values, Some),
            Value::Real { bits: 32, values } => to_array!(real32_1_0, Real32, Real32, values, |x: f64| {
                (!x.is_finite() || x.abs() <= f64::from(f32::MAX)).then_some(x as f32)
            }),
            Value::Real { bits: 16, values } => to_array!(real16_1_0, Real16, Real16, values, |x: f64| {
                (!x.is_finite() || x.abs() <= 65504.0).then_some(half::f16::from_f64(x))
            }),
            v => {
                return Err(EncodeError::Value { field: "register value", why: format!("no such kind: {}", v.kind()) });
            }
        })
    }

    fn from_c(v: &CValue) -> Value {
        let i = |bits, vs: &[i64]| Value::Integer { bits, values: vs.to_vec() };
        let n = |bits, vs: &[u64]| Value::Natural { bits, values: vs.to_vec() };
        let r = |bits, vs: &[f64]| Value::Real { bits, values: vs.to_vec() };
        match v {
            CValue::Empty(_) => Value::Empty,
            CValue::String(s) => Value::String(s.value.to_vec()),
            CValue::Unstructured(u) => Value::Unstructured(u.value.to_vec()),
            CValue::Bit(b) => Value::Bit(b.value.iter().collect()),
            CValue::Integer64(a) => i(64, &a.value),
            CValue::Integer32(a) => i(32, &a.value.iter().map(|x| i64::from(*x)).collect::<Vec<_>>()),
            CValue::Integer16(a) => i(16, &a.value.iter().map(|x| i64::from(*x)).collect::<Vec<_>>()),
            CValue::Integer8(a) => i(8, &a.value.iter().map(|x| i64::from(*x)).collect::<Vec<_>>()),
            CValue::Natural64(a) => n(64, &a.value),
            CValue::Natural32(a) => n(32, &a.value.iter().map(|x| u64::from(*x)).collect::<Vec<_>>()),
            CValue::Natural16(a) => n(16, &a.value.iter().map(|x| u64::from(*x)).collect::<Vec<_>>()),
            CValue::Natural8(a) => n(8, &a.value.iter().map(|x| u64::from(*x)).collect::<Vec<_>>()),
            CValue::Real64(a) => r(64, &a.value),
            CValue::Real32(a) => r(32, &a.value.iter().map(|x| f64::from(*x)).collect::<Vec<_>>()),
            CValue::Real16(a) => r(16, &a.value.iter().map(|x| x.to_f64()).collect::<Vec<_>>()),
        }
    }

    /// `text` read as a value of this register's kind and length (elements separated by
    /// spaces or commas; a string is taken whole).
    pub fn parse_like(&self, text: &str) -> Result<Value, String> {
        let parts: Vec<&str> = text.split([',', ' ']).filter(|s| !s.is_empty()).collect();
        let want = |n: usize| {
            if parts.len() == n {
                Ok(())
            } else {
                Err(format!("{} holds {n} element(s), {} given", self.kind(), parts.len()))
            }
        };
        let num = |s: &str| format!("{s:?} is not a number of kind {}", self.kind());
        Ok(match self {
            Value::Empty => return Err("the register is empty (no such register, or it holds no value)".into()),
            Value::String(_) => Value::String(text.as_bytes().to_vec()),
            Value::Unstructured(_) => return Err("an unstructured register is not written from text".into()),
            Value::Bit(b) => {
                want(b.len())?;
                let bit = |s: &&str| match *s {
                    "1" | "true" => Ok(true),
                    "0" | "false" => Ok(false),
                    _ => Err(format!("{s:?} is not a bit (0, 1, true, false)")),
                };
                Value::Bit(parts.iter().map(bit).collect::<Result<_, _>>()?)
            }
            Value::Integer { bits, values } => {
                want(values.len())?;
                let v: Vec<i64> = parts.iter().map(|s| s.parse().map_err(|_| num(s))).collect::<Result<_, _>>()?;
                Value::Integer { bits: *bits, values: v }
            }
            Value::Natural { bits, values } => {
                want(values.len())?;
                let v: Vec<u64> = parts.iter().map(|s| s.parse().map_err(|_| num(s))).collect::<Result<_, _>>()?;
                Value::Natural { bits: *bits, values: v }
            }
            Value::Real { bits, values } => {
                want(values.len())?;
                let v: Vec<f64> = parts.iter().map(|s| s.parse().map_err(|_| num(s))).collect::<Result<_, _>>()?;
                // Refused beyond the kind's range (a finite value never becomes infinite), then
                // held as the node will hold it, so that reading it back compares equal.
                let max = match bits {
                    32 => f64::from(f32::MAX),
                    16 => 65504.0,
                    _ => f64::MAX,
                };
                if let Some(x) = v.iter().find(|x| x.is_finite() && x.abs() > max) {
                    return Err(format!("{x} does not fit {}", self.kind()));
                }
                let held = |x: f64| match bits {
                    32 => f64::from(x as f32),
                    16 => half::f16::from_f64(x).to_f64(),
                    _ => x,
                };
                Value::Real { bits: *bits, values: v.into_iter().map(held).collect() }
            }
        })
        .and_then(|v| v.to_c().map(|_| v).map_err(|e| e.to_string()))
    }
}

impl std::fmt::Display for Value {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        fn join<T: std::fmt::Display>(v: &[T]) -> String {
            v.iter().map(T::to_string).collect::<Vec<_>>().join(" ")
        }
        match self {
            Value::Empty => write!(f, "(empty)"),
            Value::String(s) => write!(f, "{:?}", String::from_utf8_lossy(s)),
            Value::Unstructured(b) => write!(f, "{}", b.iter().map(|x| format!("{x:02x}")).collect::<String>()),
            Value::Bit(b) => write!(f, "{}", join(&b.iter().map(|x| u8::from(*x)).collect::<Vec<_>>())),
            Value::Integer { values, .. } => write!(f, "{}", join(values)),
            Value::Natural { values, .. } => write!(f, "{}", join(values)),
            // A real32 shown as f32 prints as written (1047.2, not 1047.199951171875).
            Value::Real { bits: 64, values } => write!(f, "{}", join(values)),
            Value::Real { values, .. } => write!(f, "{}", join(&values.iter().map(|v| *v as f32).collect::<Vec<_>>())),
        }
    }
}

fn bytes(b: &[u8], what: &'static str) -> Result<heapless::Vec<u8, 256>, EncodeError> {
    heapless::Vec::from_slice(b)
        .map_err(|_| EncodeError::Value { field: what, why: format!("{} bytes, at most 256", b.len()) })
}

fn name(n: &str) -> Result<Name, EncodeError> {
    let name = heapless::Vec::from_slice(n.as_bytes())
        .map_err(|_| EncodeError::Value { field: "register name", why: format!("{} bytes, at most 255", n.len()) })?;
    Ok(Name { name })
}

/// An Access request: `value` Empty reads, anything else writes.
pub fn access_request(register: &str, value: &Value) -> Result<Vec<u8>, EncodeError> {
    Ok(encode(&AccessRequest { name: name(register)?, value: value.to_c()? }))
}

/// An Access answer: the register's value after the request, and whether it is mutable and
/// persistent.
#[derive(Debug, Clone, PartialEq)]
pub struct Access {
    pub mutable: bool,
    pub persistent: bool,
    pub value: Value,
}

pub fn decode_access(payload: &[u8]) -> Result<Access, DecodeError> {
    let r: AccessResponse = decode("uavcan.register.Access.1.0 response", payload)?;
    Ok(Access { mutable: r.mutable, persistent: r.persistent, value: Value::from_c(&r.value) })
}

pub fn encode_access_response(a: &Access) -> Result<Vec<u8>, EncodeError> {
    Ok(encode(&AccessResponse {
        timestamp: SynchronizedTimestamp { microsecond: 0 },
        mutable: a.mutable,
        persistent: a.persistent,
        value: a.value.to_c()?,
    }))
}

/// A request's register name and value (what a drive's side reads).
pub fn decode_access_request(payload: &[u8]) -> Result<(Vec<u8>, Value), DecodeError> {
    let r: AccessRequest = decode("uavcan.register.Access.1.0 request", payload)?;
    Ok((r.name.name.to_vec(), Value::from_c(&r.value)))
}

pub fn list_request(index: u16) -> Vec<u8> {
    encode(&ListRequest { index })
}

/// The name of register `index`; empty past the last one.
pub fn decode_list(payload: &[u8]) -> Result<Vec<u8>, DecodeError> {
    let r: ListResponse = decode("uavcan.register.List.1.0 response", payload)?;
    Ok(r.name.name.to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_write_keeps_the_registers_kind_and_refuses_what_does_not_fit() {
        let id = Value::Natural { bits: 16, values: vec![1100] };
        assert_eq!(id.parse_like("1200").expect("fits"), Value::Natural { bits: 16, values: vec![1200] });
        assert!(id.parse_like("70000").expect_err("too big").contains("does not fit"));
        assert!(id.parse_like("-1").is_err());
        assert!(id.parse_like("1 2").expect_err("two").contains("holds 1"));
        let r = Value::Real { bits: 32, values: vec![0.0] };
        assert!(r.parse_like("1e39").is_err(), "beyond f32: refused");
        assert_eq!(r.parse_like("nan").map(|v| v.kind()), Ok("real32[1]".into()));
        let held = r.parse_like("1047.2").expect("real32");
        assert_eq!(held, Value::Real { bits: 32, values: vec![f64::from(1047.2f32)] }, "as a real32 holds it");
        assert_eq!(held.to_string(), "1047.2");
        let s = Value::String(b"x".to_vec());
        assert_eq!(s.parse_like("two words").expect("string"), Value::String(b"two words".to_vec()));
    }

    #[test]
    fn access_round_trips_every_kind() {
        for v in [
            Value::Empty,
            Value::String(b"reg.udral.service.actuator.common.sp.Vector31".to_vec()),
            Value::Bit(vec![true, false, true]),
            Value::Integer { bits: 8, values: vec![-128, 127] },
            Value::Natural { bits: 16, values: vec![65535] },
            Value::Natural { bits: 64, values: vec![u64::MAX] },
            Value::Real { bits: 32, values: vec![1.5, -2.0] },
            Value::Real { bits: 16, values: vec![0.5] },
        ] {
            let a = Access { mutable: true, persistent: false, value: v.clone() };
            let back = decode_access(&encode_access_response(&a).expect("encodes")).expect("decodes");
            assert_eq!(back, a, "{}", v.kind());
            let (n, w) = decode_access_request(&access_request("esc.index", &v).expect("req")).expect("dec");
            assert_eq!((n.as_slice(), w), (&b"esc.index"[..], v));
        }
    }
}
