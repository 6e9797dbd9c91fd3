//! The bench's config files, all TOML with `deny_unknown_fields`, and the shared helpers:
//! errors that carry file, line, column and field.

pub mod airframe;
pub mod budgets;
pub mod can;
pub mod cyphal;
pub mod ranges;
pub mod scenario;

use std::fmt;
use std::path::{Path, PathBuf};

/// Where in a config file something went wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Location {
    pub path: PathBuf,
    pub line: usize,
    pub column: usize,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}:{}", self.path.display(), self.line, self.column)
    }
}

/// 1-based line and column of a byte offset.
pub fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let column = before.rfind('\n').map_or(offset, |nl| offset - nl - 1) + 1;
    (line, column)
}

/// The largest config or campaign file read: the shipped ones are a few KB, and a file with
/// no end (`/dev/zero`) must not be read until memory runs out.
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// Reads a config file as UTF-8, refusing one over [`MAX_CONFIG_BYTES`] before it is parsed
/// (the error is the loader's `Read`, which names the file).
pub fn read_config(path: &Path) -> std::io::Result<String> {
    use std::io::Read;
    let mut text = String::new();
    let file = std::fs::File::open(path)?;
    file.take(MAX_CONFIG_BYTES + 1).read_to_string(&mut text)?;
    if text.len() as u64 > MAX_CONFIG_BYTES {
        let msg = format!("larger than {} KiB, the limit of a config file", MAX_CONFIG_BYTES / 1024);
        return Err(std::io::Error::new(std::io::ErrorKind::InvalidData, msg));
    }
    Ok(text)
}

/// Exactly `N` items, for `#[serde(deserialize_with = "exact")]`: serde's own arrays stop
/// after `N` and drop the rest silently, so too many would be cut where too few are refused.
pub fn exact<'de, D, T, const N: usize>(d: D) -> Result<[T; N], D::Error>
where
    D: serde::Deserializer<'de>,
    T: serde::Deserialize<'de>,
{
    serde::Deserialize::deserialize(d).map(|Exactly(a)| a)
}

/// [`exact`] for an optional array (with `#[serde(default)]`).
pub fn exact_opt<'de, D, T, const N: usize>(d: D) -> Result<Option<[T; N]>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: serde::Deserialize<'de>,
{
    let v: Option<Exactly<T, N>> = serde::Deserialize::deserialize(d)?;
    Ok(v.map(|Exactly(a)| a))
}

/// [`exact`] for each array of an optional list (with `#[serde(default)]`).
pub fn exact_each<'de, D, T, const N: usize>(d: D) -> Result<Option<Vec<[T; N]>>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: serde::Deserialize<'de>,
{
    let v: Option<Vec<Exactly<T, N>>> = serde::Deserialize::deserialize(d)?;
    Ok(v.map(|v| v.into_iter().map(|Exactly(a)| a).collect()))
}

/// An array of exactly `N` items; more or fewer is an error that counts them.
pub(crate) struct Exactly<T, const N: usize>(pub(crate) [T; N]);

impl<'de, T: serde::Deserialize<'de>, const N: usize> serde::Deserialize<'de> for Exactly<T, N> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Items<T, const N: usize>(std::marker::PhantomData<T>);
        impl<'de, T: serde::Deserialize<'de>, const N: usize> serde::de::Visitor<'de> for Items<T, N> {
            type Value = Exactly<T, N>;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "an array of {N} items")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
                let mut items = Vec::with_capacity(N);
                while items.len() < N {
                    match seq.next_element::<T>()? {
                        Some(v) => items.push(v),
                        None => break,
                    }
                }
                let mut n = items.len();
                // Counted, not kept: the rest may be a million items or of any type.
                while seq.next_element::<serde::de::IgnoredAny>()?.is_some() {
                    n += 1;
                }
                match items.try_into() {
                    Ok(a) if n == N => Ok(Exactly(a)),
                    _ => Err(serde::de::Error::custom(format!("{n} items given, {N} expected"))),
                }
            }
        }
        d.deserialize_seq(Items(std::marker::PhantomData))
    }
}

/// A TOML parse or schema error, located in its file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TomlError {
    pub location: Location,
    pub message: String,
}

impl fmt::Display for TomlError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.location, self.message)
    }
}

impl std::error::Error for TomlError {}

/// Deserialize `text` (read from `path`) with the toml crate, turning its span into a location.
pub fn from_toml_str<T: serde::de::DeserializeOwned>(path: &Path, text: &str) -> Result<T, TomlError> {
    toml::from_str(text).map_err(|e| {
        let (line, column) = e.span().map_or((1, 1), |s| line_col(text, s.start));
        TomlError {
            location: Location { path: path.to_path_buf(), line, column },
            message: e.message().trim().to_string(),
        }
    })
}

/// A finite, strictly positive number. Checked while parsing, so the error carries the span.
/// Where `field` (`fault[0].rotor`, `monitor.confirm_s`, `rotor[8]`) stands in a TOML text,
/// as "path:line:column": the value's position, or that of the deepest table of the path
/// that the text has (a key left at its default has no position of its own).
pub fn locate(path: &Path, text: &str, field: &str) -> String {
    use toml::de::{DeTable, DeValue};
    let Ok(doc) = DeTable::parse(text) else { return path.display().to_string() };
    let mut offset = None;
    let mut table: &DeTable<'_> = doc.get_ref();
    for part in field.split('.') {
        let (key, index) = match part.split_once('[') {
            Some((k, rest)) => (k, rest.trim_end_matches(']').parse::<usize>().ok()),
            None => (part, None),
        };
        let Some((_, mut value)) = table.iter().find(|(k, _)| k.get_ref().as_ref() == key) else { break };
        // Past the end: the last item; of an empty array (`rotor = []`), the array itself.
        if let (Some(i), DeValue::Array(items)) = (index, value.get_ref())
            && let Some(v) = items.get(i).or(items.last())
        {
            value = v;
        }
        offset = Some(value.span().start);
        match value.get_ref() {
            DeValue::Table(t) => table = t,
            _ => break,
        }
    }
    match offset {
        Some(o) => {
            let (line, column) = line_col(text, o);
            format!("{}:{line}:{column}", path.display())
        }
        None => path.display().to_string(),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, serde::Deserialize, serde::Serialize)]
#[serde(try_from = "f64", into = "f64")]
pub struct Positive(pub f64);

impl TryFrom<f64> for Positive {
    type Error = String;
    fn try_from(v: f64) -> Result<Self, Self::Error> {
        if v.is_finite() && v > 0.0 {
            Ok(Positive(v))
        } else {
            Err(format!("must be a finite number greater than 0, got {v}"))
        }
    }
}

impl From<Positive> for f64 {
    fn from(p: Positive) -> f64 {
        p.0
    }
}

/// A finite number.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, serde::Deserialize, serde::Serialize)]
#[serde(try_from = "f64", into = "f64")]
pub struct Finite(pub f64);

impl TryFrom<f64> for Finite {
    type Error = String;
    fn try_from(v: f64) -> Result<Self, Self::Error> {
        if v.is_finite() { Ok(Finite(v)) } else { Err(format!("must be a finite number, got {v}")) }
    }
}

impl From<Finite> for f64 {
    fn from(p: Finite) -> f64 {
        p.0
    }
}

/// A number in [0, 1): a safety threshold σ_th (eq. 14 needs σ_th < 1).
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, serde::Deserialize, serde::Serialize)]
#[serde(try_from = "f64", into = "f64")]
pub struct Threshold(pub f64);

impl TryFrom<f64> for Threshold {
    type Error = String;
    fn try_from(v: f64) -> Result<Self, Self::Error> {
        if (0.0..1.0).contains(&v) {
            Ok(Threshold(v))
        } else {
            Err(format!("a safety threshold must lie in [0, 1), got {v}"))
        }
    }
}

impl From<Threshold> for f64 {
    fn from(p: Threshold) -> f64 {
        p.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_col_counts_from_one() {
        let t = "a = 1\nbb = 2\n";
        assert_eq!(line_col(t, 0), (1, 1));
        assert_eq!(line_col(t, 6), (2, 1));
        assert_eq!(line_col(t, 11), (2, 6));
    }
}
