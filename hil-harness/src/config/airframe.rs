//! Airframe configs: mass, inertia, rotor geometry and the effectiveness matrix B_f.

use std::path::{Path, PathBuf};

use nalgebra::SMatrix;
use serde::Deserialize;

use crate::MAX_ROTORS;
use crate::config::ranges::{self, Checks, Warning};
use crate::config::{Positive, Threshold, TomlError, from_toml_str};

/// Rotor spin direction seen from above.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Spin {
    /// Counter-clockwise: +k_mu in the yaw row (w_i = +1).
    Ccw,
    /// Clockwise: −k_mu in the yaw row (w_i = −1).
    Cw,
}

impl Spin {
    pub fn sign(self) -> f64 {
        match self {
            Spin::Ccw => 1.0,
            Spin::Cw => -1.0,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RotorToml {
    angle_deg: crate::config::Finite,
    arm_m: Positive,
    spin: Spin,
    max_thrust_n: Positive,
    torque_ratio_m: Positive,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct AirframeToml {
    name: String,
    mass_kg: Positive,
    #[serde(default = "default_gravity")]
    gravity_mps2: Positive,
    #[serde(deserialize_with = "crate::config::exact")]
    inertia_kgm2: [Positive; 3],
    #[serde(default = "default_sigma_th", deserialize_with = "crate::config::exact")]
    sigma_th: [Threshold; 3],
    rotor: Vec<RotorToml>,
}

fn default_gravity() -> Positive {
    Positive(9.81)
}

fn default_sigma_th() -> [Threshold; 3] {
    [Threshold(0.4); 3]
}

/// The ranges of [`ranges`], and what no rigid body or rotor set can be: the first refusal as
/// (field, why), else the warnings.
fn check(raw: &AirframeToml) -> Result<Checks, (String, String)> {
    let mut c = Checks::default();
    c.check("mass_kg", raw.mass_kg.0, ranges::MASS_KG)?;
    c.check("gravity_mps2", raw.gravity_mps2.0, ranges::GRAVITY_MPS2)?;
    let j = raw.inertia_kgm2.map(|p| p.0);
    c.check_each("inertia_kgm2", &j, |_| ranges::INERTIA_KGM2)?;
    // A rigid body's principal moments: each at most the sum of the other two (1 % left for
    // rounding; a flat body has J_z = J_x + J_y).
    for i in 0..3 {
        let others = j[(i + 1) % 3] + j[(i + 2) % 3];
        if j[i] > 1.01 * others {
            let m = format!("{} kg·m² exceeds the other two moments' sum {others} kg·m²: no rigid body has it", j[i]);
            return Err((format!("inertia_kgm2[{i}]"), m));
        }
    }
    for (i, r) in raw.rotor.iter().enumerate() {
        let f = |k: &str| format!("rotor[{i}].{k}");
        c.check(&f("angle_deg"), r.angle_deg.0, ranges::ANGLE_DEG)?;
        c.check(&f("arm_m"), r.arm_m.0, ranges::ARM_M)?;
        c.check(&f("max_thrust_n"), r.max_thrust_n.0, ranges::MAX_THRUST_N)?;
        c.check(&f("torque_ratio_m"), r.torque_ratio_m.0, ranges::TORQUE_RATIO_M)?;
    }
    let thrust: f64 = raw.rotor.iter().map(|r| r.max_thrust_n.0).sum();
    let weight = raw.mass_kg.0 * raw.gravity_mps2.0;
    if thrust < weight {
        c.warn(
            "rotor",
            format!("the rotors' total thrust {thrust:.3} N is below the weight {weight:.3} N: it cannot hover"),
        );
    }
    Ok(c)
}

/// One propulsor, in the body frame (x forward, y right, z down).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rotor {
    /// Angle from body x towards body y, degrees.
    pub angle_deg: f64,
    pub arm_m: f64,
    pub spin: Spin,
    /// K_i, the maximum thrust, N.
    pub max_thrust_n: f64,
    /// k_mu,i, yaw reaction torque per newton of thrust, m.
    pub torque_ratio_m: f64,
}

impl Rotor {
    /// Column b_i of B_f: [1, −r sin φ, r cos φ, w k_mu].
    pub fn effectiveness(&self) -> [f64; 4] {
        let phi = self.angle_deg.to_radians();
        [1.0, -self.arm_m * phi.sin(), self.arm_m * phi.cos(), self.spin.sign() * self.torque_ratio_m]
    }

    /// Rotor position in the body frame (x, y), m.
    pub fn position(&self) -> [f64; 2] {
        let phi = self.angle_deg.to_radians();
        [self.arm_m * phi.cos(), self.arm_m * phi.sin()]
    }
}

/// A validated airframe.
#[derive(Debug, Clone, PartialEq)]
pub struct Airframe {
    pub name: String,
    pub mass_kg: f64,
    pub gravity_mps2: f64,
    pub inertia_kgm2: [f64; 3],
    /// Safety thresholds σ_th for M1, M2, M3.
    pub sigma_th: [f64; 3],
    pub rotors: Vec<Rotor>,
    /// Values that loaded but are odd for a lab vehicle (the loader prints nothing).
    pub warnings: Vec<Warning>,
}

#[derive(Debug, thiserror::Error)]
pub enum AirframeError {
    #[error("cannot read airframe file {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("airframe {0}")]
    Toml(#[from] TomlError),
    /// `at`: "path:line:column" of the first rotor too many (or of the file).
    #[error("airframe {at}: field `rotor`: {count} rotors given, 1 to {MAX_ROTORS} supported")]
    RotorCount { path: PathBuf, at: String, count: usize },
    /// A value outside its physical range; `at` as for `RotorCount`.
    #[error("airframe {at}: field `{field}`: {message}")]
    Invalid { at: String, field: String, message: String },
}

impl Airframe {
    pub fn load(path: &Path) -> Result<Self, AirframeError> {
        let text = crate::config::read_config(path)
            .map_err(|source| AirframeError::Read { path: path.to_path_buf(), source })?;
        Self::from_toml(path, &text)
    }

    /// Parse an airframe; `path` only names the source in errors.
    pub fn from_toml(path: &Path, text: &str) -> Result<Self, AirframeError> {
        let raw: AirframeToml = from_toml_str(path, text)?;
        if raw.rotor.is_empty() || raw.rotor.len() > MAX_ROTORS {
            let at = crate::config::locate(path, text, &format!("rotor[{MAX_ROTORS}]"));
            return Err(AirframeError::RotorCount { path: path.to_path_buf(), at, count: raw.rotor.len() });
        }
        let checks = check(&raw).map_err(|(field, message)| AirframeError::Invalid {
            at: crate::config::locate(path, text, &field),
            field,
            message,
        })?;
        Ok(Airframe {
            name: raw.name,
            mass_kg: raw.mass_kg.0,
            gravity_mps2: raw.gravity_mps2.0,
            inertia_kgm2: raw.inertia_kgm2.map(|p| p.0),
            sigma_th: raw.sigma_th.map(|t| t.0),
            rotors: raw
                .rotor
                .iter()
                .map(|r| Rotor {
                    angle_deg: r.angle_deg.0,
                    arm_m: r.arm_m.0,
                    spin: r.spin,
                    max_thrust_n: r.max_thrust_n.0,
                    torque_ratio_m: r.torque_ratio_m.0,
                })
                .collect(),
            warnings: checks.located("airframe", path, text),
        })
    }

    pub fn n_rotors(&self) -> usize {
        self.rotors.len()
    }

    /// B_f, with zero columns beyond the last rotor.
    pub fn effectiveness(&self) -> SMatrix<f64, 4, MAX_ROTORS> {
        let mut b = SMatrix::<f64, 4, MAX_ROTORS>::zeros();
        for (i, r) in self.rotors.iter().enumerate() {
            b.set_column(i, &r.effectiveness().into());
        }
        b
    }

    /// K_i per rotor, zero beyond the last rotor.
    pub fn max_thrust(&self) -> [f64; MAX_ROTORS] {
        let mut k = [0.0; MAX_ROTORS];
        for (k, r) in k.iter_mut().zip(&self.rotors) {
            *k = r.max_thrust_n;
        }
        k
    }

    /// Weight m g, N.
    pub fn weight_n(&self) -> f64 {
        self.mass_kg * self.gravity_mps2
    }

    /// The lumped disturbance at nominal hover, [m g, 0, 0, 0].
    pub fn hover_disturbance(&self) -> [f64; 4] {
        [self.weight_n(), 0.0, 0.0, 0.0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEXA: &str = r#"
name = "t"
mass_kg = 1.535
gravity_mps2 = 9.80
inertia_kgm2 = [0.0411, 0.0478, 0.0599]
[[rotor]]
angle_deg = 90.0
arm_m = 0.275
spin = "cw"
max_thrust_n = 6.125
torque_ratio_m = 0.1
"#;

    fn parse(t: &str) -> Result<Airframe, AirframeError> {
        Airframe::from_toml(Path::new("x.toml"), t)
    }

    #[test]
    fn effectiveness_column_follows_design() {
        let a = parse(HEXA).expect("valid");
        let b = a.effectiveness();
        assert_eq!(b[(0, 0)], 1.0);
        assert!((b[(1, 0)] + 0.275).abs() < 1e-12);
        assert!(b[(2, 0)].abs() < 1e-12);
        assert_eq!(b[(3, 0)], -0.1);
        assert_eq!(b.column(1).norm(), 0.0);
        assert_eq!(a.sigma_th, [0.4; 3]);
    }

    #[test]
    fn negative_mass_names_line_and_field() {
        let t = HEXA.replace("mass_kg = 1.535", "mass_kg = -1.0");
        let e = parse(&t).expect_err("negative mass").to_string();
        assert!(e.contains("x.toml:3:"), "{e}");
        assert!(e.contains("greater than 0"), "{e}");
    }

    #[test]
    fn unknown_field_and_spin_are_rejected() {
        let e = parse(&HEXA.replace("arm_m", "arm_len")).expect_err("unknown").to_string();
        assert!(e.contains("arm_len"), "{e}");
        let e = parse(&HEXA.replace("\"cw\"", "\"left\"")).expect_err("spin").to_string();
        assert!(e.contains("left") && e.contains("x.toml:9:"), "{e}");
    }

    #[test]
    fn nan_inertia_is_rejected() {
        let t = HEXA.replace("0.0478", "nan");
        let e = parse(&t).expect_err("nan").to_string();
        assert!(e.contains("x.toml:5:") && e.contains("NaN"), "{e}");
    }

    #[test]
    fn rotor_count_is_bounded() {
        let one = &HEXA[HEXA.find("[[rotor]]").expect("rotor")..];
        let nine = format!("{}{}", &HEXA[..HEXA.find("[[rotor]]").expect("rotor")], one.repeat(9));
        let e = parse(&nine).expect_err("nine").to_string();
        assert!(e.contains("9 rotors"), "{e}");
    }

    #[test]
    fn threshold_must_be_below_one() {
        let t = HEXA.replace("inertia_kgm2", "sigma_th = [0.4, 1.0, 0.4]\ninertia_kgm2");
        let e = parse(&t).expect_err("σ_th = 1").to_string();
        assert!(e.contains("[0, 1)"), "{e}");
    }

    #[test]
    fn arrays_too_long_are_refused_like_too_short_ones() {
        for (from, to, at) in [
            ("[0.0411, 0.0478, 0.0599]", "[0.0411, 0.0478, 0.0599, 0.07]", "x.toml:5:16"),
            ("[0.0411, 0.0478, 0.0599]", "[0.0411, 0.0478, 0.0599, \"junk\", {a=1}]", "x.toml:5:16"),
            ("[0.0411, 0.0478, 0.0599]", "[0.0411, 0.0478]", "x.toml:5:16"),
            ("inertia_kgm2", "sigma_th = [0.4, 0.4, 0.4, 0.4]\ninertia_kgm2", "x.toml:5:12"),
        ] {
            let e = parse(&HEXA.replace(from, to)).expect_err(to).to_string();
            assert!(e.contains(at) && e.contains("3 expected"), "{to}: {e}");
        }
        let million = format!("[{}]", vec!["1.0"; 1_000_000].join(","));
        let e = parse(&HEXA.replace("[0.0411, 0.0478, 0.0599]", &million)).expect_err("10^6").to_string();
        assert!(e.contains("x.toml:5:16") && e.contains("1000000 items given, 3 expected"), "{e}");
    }

    #[test]
    fn no_rotor_is_refused_at_its_place() {
        let t = format!("{}rotor = []\n", &HEXA[..HEXA.find("[[rotor]]").expect("rotor")]);
        let e = parse(&t).expect_err("no rotor").to_string();
        assert!(e.contains("x.toml:6:9") && e.contains("0 rotors given"), "{e}");
    }

    #[test]
    fn a_file_without_end_is_refused_before_parsing() {
        let e = Airframe::load(Path::new("/dev/zero")).expect_err("/dev/zero").to_string();
        assert!(e.contains("/dev/zero") && e.contains("larger than 1024 KiB"), "{e}");
        let big = std::env::temp_dir().join(format!("hil-big-airframe-{}.toml", std::process::id()));
        std::fs::write(&big, format!("{HEXA}{}", "# padding\n".repeat(110_000))).expect("write");
        let e = Airframe::load(&big).expect_err("over 1 MiB").to_string();
        std::fs::remove_file(&big).ok();
        assert!(e.contains("larger than 1024 KiB"), "{e}");
    }

    #[test]
    fn a_ninth_rotor_is_named_at_its_line() {
        let rotor = &HEXA[HEXA.find("[[rotor]]").expect("rotor")..];
        let nine = format!("{HEXA}{}", rotor.repeat(8));
        let e = parse(&nine).expect_err("nine rotors").to_string();
        // HEXA's rotor table starts on line 6 and has 6 lines: the ninth is at line 54.
        assert!(e.contains("x.toml:54:1") && e.contains("9 rotors given"), "{e}");
    }

    /// Issue 27, item 15: a mass of 1e-300 kg was accepted (the vehicle fell at once, 498
    /// invalid verdicts). Refused at its line and column, as every value out of its range is.
    #[test]
    fn values_no_multicopter_has_are_refused_at_their_place() {
        for (from, to, at) in [
            (
                "mass_kg = 1.535",
                "mass_kg = 1e-300",
                "x.toml:3:11: field `mass_kg`: 1e-300 kg is outside 0.001 to 1000 kg",
            ),
            ("gravity_mps2 = 9.80", "gravity_mps2 = 1e300", "x.toml:4:16: field `gravity_mps2`"),
            ("0.0478", "1e30", "x.toml:5:25: field `inertia_kgm2[1]`"),
            ("arm_m = 0.275", "arm_m = 1e-300", "x.toml:8:9: field `rotor[0].arm_m`"),
            ("angle_deg = 90.0", "angle_deg = 1e300", "x.toml:7:13: field `rotor[0].angle_deg`"),
            ("max_thrust_n = 6.125", "max_thrust_n = 1e300", "x.toml:10:16: field `rotor[0].max_thrust_n`"),
            // J_z above J_x + J_y: no rigid body.
            ("0.0599", "0.2", "x.toml:5:33: field `inertia_kgm2[2]`: 0.2 kg·m² exceeds"),
        ] {
            let e = parse(&HEXA.replace(from, to)).expect_err(to).to_string();
            assert!(e.contains(at), "{to}: {e}");
        }
    }

    #[test]
    fn odd_values_load_with_a_warning_naming_the_field() {
        let six = HEXA.to_string() + &HEXA[HEXA.find("[[rotor]]").expect("rotor")..].repeat(5);
        assert_eq!(parse(&six).expect("valid").warnings, []);
        let a = parse(&six.replace("mass_kg = 1.535", "mass_kg = 4.0")).expect("too heavy to hover");
        let w: Vec<String> = a.warnings.iter().map(|w| w.to_string()).collect();
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(
            w[0].starts_with("airframe x.toml:")
                && w[0].contains("field `rotor`: the rotors' total thrust 36.750 N is below the weight 39.200 N"),
            "{w:?}"
        );
        let a = parse(
            &six.replace("mass_kg = 1.535", "mass_kg = 0.01").replace("max_thrust_n = 6.125", "max_thrust_n = 0.1"),
        )
        .expect("a 10-g quad");
        assert_eq!(a.warnings.len(), 1, "{:?}", a.warnings);
        assert_eq!(
            a.warnings[0].to_string(),
            "airframe x.toml:3:11: field `mass_kg`: 0.01 kg is outside the usual 0.02 to 50 kg; loaded as given"
        );
    }
}
