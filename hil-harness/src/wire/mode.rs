//! The switching framework's two vocabularies, each defined once (seed Table 1): the model
//! whose attainable set is analysed, and the control mode the vehicle flies.
//! Scenario files, samples, the monitor and Algorithm 1 all use these two types.

use std::fmt;
use std::str::FromStr;

/// The three models of the seed: M1 4-DoF, M2 yaw given up, M3 level only.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Model {
    M1,
    M2,
    M3,
}

impl Model {
    pub const ALL: [Model; 3] = [Model::M1, Model::M2, Model::M3];

    /// Rows of B_f (and of d) that the model keeps.
    pub fn rows(self) -> &'static [usize] {
        match self {
            Model::M1 => &[0, 1, 2, 3],
            Model::M2 => &[0, 1, 2],
            Model::M3 => &[1, 2],
        }
    }

    /// Index into the per-model arrays of a verdict (`s[0]` is M1).
    pub fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        match self {
            Model::M1 => "m1",
            Model::M2 => "m2",
            Model::M3 => "m3",
        }
    }

    /// The mode that flies with this model's controller.
    pub fn mode(self) -> Mode {
        match self {
            Model::M1 => Mode::M1,
            Model::M2 => Mode::M2,
            Model::M3 => Mode::M3,
        }
    }
}

impl fmt::Display for Model {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Model {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "m1" => Ok(Model::M1),
            "m2" => Ok(Model::M2),
            "m3" => Ok(Model::M3),
            _ => Err(format!("unknown model `{s}`: expected m1, m2 or m3")),
        }
    }
}

/// Wire code of a verdict the monitor could not decide (stale or NaN input).
pub const MODE_INVALID: u32 = 0;

/// Control mode of the switching framework.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Mode {
    /// Full 4-DoF control.
    M1,
    /// Yaw given up.
    M2,
    /// Level only, controlled descent.
    M3,
    /// No model is safe: land or terminate.
    Land,
}

impl Mode {
    pub const ALL: [Mode; 4] = [Mode::M1, Mode::M2, Mode::M3, Mode::Land];

    pub fn name(self) -> &'static str {
        match self {
            Mode::M1 => "M1",
            Mode::M2 => "M2",
            Mode::M3 => "M3",
            Mode::Land => "LAND",
        }
    }

    /// Wire code: 1..=3 for M1..M3, 4 for land ([`MODE_INVALID`] is 0).
    pub fn code(self) -> u32 {
        self as u32 + 1
    }

    pub fn from_code(code: u32) -> Option<Mode> {
        Mode::ALL.into_iter().find(|m| m.code() == code)
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_uppercase().as_str() {
            "M1" => Ok(Mode::M1),
            "M2" => Ok(Mode::M2),
            "M3" => Ok(Mode::M3),
            "LAND" => Ok(Mode::Land),
            _ => Err(format!("unknown mode `{s}`: expected M1, M2, M3 or LAND")),
        }
    }
}

/// Serde through `FromStr`/`Display`, so a file and the CLI accept the same spellings and an
/// unknown one is a load-time error at its line and column.
macro_rules! serde_by_str {
    ($t:ty) => {
        impl<'de> serde::Deserialize<'de> for $t {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let s = <std::borrow::Cow<'de, str>>::deserialize(d)?;
                s.parse().map_err(serde::de::Error::custom)
            }
        }
        impl serde::Serialize for $t {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(self.name())
            }
        }
    };
}
serde_by_str!(Model);
serde_by_str!(Mode);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_back() {
        for m in Mode::ALL {
            assert_eq!(m.name().parse::<Mode>(), Ok(m));
            assert_eq!(m.name().to_lowercase().parse::<Mode>(), Ok(m));
        }
        for m in Model::ALL {
            assert_eq!(m.name().parse::<Model>(), Ok(m));
            assert_eq!(m.mode().code(), m.index() as u32 + 1);
        }
        assert!("M4".parse::<Mode>().is_err());
    }
}
