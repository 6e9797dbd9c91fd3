//! `--fit`: the `[[can.motor]]` curves from the steady-state table, monotone piecewise linear
//! (the bench's `Curve`), and `--write`: into a scenario with toml_edit, comments kept.

use std::path::Path;

use anyhow::{Context, bail};
use hil_harness::Scenario;
use hil_harness::config::can::Curve;

use crate::can::esc_test::outputs::StepRow;

/// The fitted map of one ESC's motor.
#[derive(Debug, Clone, PartialEq)]
pub struct MotorFit {
    pub esc: u8,
    pub thrust_to_command: Curve,
    pub rpm_to_thrust: Curve,
}

fn round(v: f64, digits: i32) -> f64 {
    let s = 10f64.powi(digits);
    (v * s).round() / s
}

/// Points through the origin, x strictly increasing, y made monotone by pooling adjacent
/// violators (least squares under the constraint), rounded for the file.
fn monotone(mut pts: Vec<(f64, f64)>, dx: i32, dy: i32) -> Result<Curve, String> {
    pts.retain(|p| p.0.is_finite() && p.1.is_finite() && p.0 >= 0.0);
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Pool adjacent violators: blocks of (x sum, y sum, count).
    let mut blocks: Vec<(f64, f64, f64)> = Vec::new();
    for (x, y) in pts {
        blocks.push((x, y, 1.0));
        while blocks.len() >= 2 {
            let (b, a) = (blocks[blocks.len() - 1], blocks[blocks.len() - 2]);
            if a.1 / a.2 <= b.1 / b.2 {
                break;
            }
            blocks.pop();
            let last = blocks.len() - 1;
            blocks[last] = (a.0 + b.0, a.1 + b.1, a.2 + b.2);
        }
    }
    let mut out: Vec<[f64; 2]> = vec![[0.0, 0.0]];
    for (x, y, n) in blocks {
        let p = [round(x / n, dx), round(y / n, dy).max(0.0)];
        let last = out[out.len() - 1];
        if p[0] > last[0] {
            out.push([p[0], p[1].max(last[1])]);
        }
    }
    Curve::try_from(out)
}

/// The fits of every ESC in the table; an ESC needs two steps above zero.
pub fn fit(rows: &[StepRow]) -> anyhow::Result<Vec<MotorFit>> {
    let mut escs: Vec<u8> = rows.iter().map(|r| r.esc).collect();
    escs.dedup();
    escs.sort_unstable();
    escs.dedup();
    let mut out = Vec::new();
    for esc in escs {
        let mine: Vec<&StepRow> = rows.iter().filter(|r| r.esc == esc && r.command > 0.0).collect();
        if mine.len() < 2 {
            bail!("--fit: ESC {esc} has {} steady steps above zero; it needs at least 2", mine.len());
        }
        let thrust_to_command = monotone(mine.iter().map(|r| (r.thrust_n, r.command)).collect(), 4, 4)
            .map_err(|e| anyhow::anyhow!("--fit: ESC {esc} thrust_to_command: {e}"))?;
        let rpm_to_thrust = monotone(mine.iter().map(|r| (r.rpm, r.thrust_n)).collect(), 1, 4)
            .map_err(|e| anyhow::anyhow!("--fit: ESC {esc} rpm_to_thrust: {e}"))?;
        out.push(MotorFit { esc, thrust_to_command, rpm_to_thrust });
    }
    Ok(out)
}

fn array(c: &Curve) -> toml_edit::Array {
    let mut a = toml_edit::Array::new();
    for p in c.points() {
        let mut pair = toml_edit::Array::new();
        pair.push(p[0]);
        pair.push(p[1]);
        a.push(pair);
    }
    a
}

fn inline(c: &Curve) -> String {
    let pts: Vec<String> = c.points().iter().map(|p| format!("[{}, {}]", p[0], p[1])).collect();
    format!("[{}]", pts.join(", "))
}

/// The fits as `[[can.motor]]` tables.
pub fn as_toml(fits: &[MotorFit]) -> String {
    let mut s = String::new();
    for f in fits {
        s.push_str(&format!(
            "[[can.motor]]\nesc_index = {}\nthrust_to_command = {}\nrpm_to_thrust = {}\n\n",
            f.esc,
            inline(&f.thrust_to_command),
            inline(&f.rpm_to_thrust)
        ));
    }
    s
}

/// Puts the fitted curves into `path`'s `[[can.motor]]` tables: one fitted ESC's curves go to
/// every rotor (the same motor on every arm), several ESCs' each to the rotor with that ESC
/// index. Tables are made (ESC index i for rotor i) when the scenario has none.
pub fn write(path: &Path, fits: &[MotorFit]) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read scenario {}", path.display()))?;
    let s = Scenario::from_toml(path, &text)?;
    let Some(can) = &s.can else { bail!("--write {}: the scenario has no [can] table", path.display()) };
    let n = s.airframe.n_rotors();
    let mut doc: toml_edit::DocumentMut =
        text.parse().with_context(|| format!("{}: not valid TOML", path.display()))?;
    let can_t = doc
        .get_mut("can")
        .and_then(toml_edit::Item::as_table_mut)
        .with_context(|| format!("{}: `can` is not a table", path.display()))?;
    if can_t.get("motor").is_none() {
        let mut arr = toml_edit::ArrayOfTables::new();
        for m in &can.motors {
            let mut t = toml_edit::Table::new();
            t.insert("esc_index", toml_edit::value(i64::from(m.esc_index)));
            arr.push(t);
        }
        can_t.insert("motor", toml_edit::Item::ArrayOfTables(arr));
    }
    let motors = can_t
        .get_mut("motor")
        .and_then(toml_edit::Item::as_array_of_tables_mut)
        .with_context(|| format!("{}: `can.motor` is not an array of tables", path.display()))?;
    for (i, t) in motors.iter_mut().enumerate().take(n) {
        let f = if fits.len() == 1 {
            Some(&fits[0])
        } else {
            fits.iter().find(|f| can.motors.get(i).is_some_and(|m| m.esc_index == f.esc))
        };
        if let Some(f) = f {
            t.insert("thrust_to_command", toml_edit::value(array(&f.thrust_to_command)));
            t.insert("rpm_to_thrust", toml_edit::value(array(&f.rpm_to_thrust)));
        }
    }
    if fits.len() > 1 {
        for f in fits {
            if can.rotor_of_esc(f.esc).is_none() {
                bail!("--write {}: no rotor of the scenario has ESC {}", path.display(), f.esc);
            }
        }
    }
    let out = doc.to_string();
    Scenario::from_toml(path, &out).context("the edited scenario does not load")?;
    // Write beside and rename: an interrupted write never leaves half a file.
    let tmp = path.with_extension("toml.esc-test-tmp");
    std::fs::write(&tmp, &out).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot replace {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pooling_makes_a_monotone_curve_through_the_origin() {
        let c = monotone(vec![(1.0, 1.0), (2.0, 3.0), (3.0, 2.0), (4.0, 5.0)], 3, 3).expect("curve");
        assert_eq!(c.points(), &[[0.0, 0.0], [1.0, 1.0], [2.5, 2.5], [4.0, 5.0]]);
    }
}
