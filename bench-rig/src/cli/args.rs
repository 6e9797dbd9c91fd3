//! Parsers for CLI values that clap hands over as strings; errors say what was expected.

use hil_harness::MAX_ROTORS;

/// `T,TX,TY,TZ`: four finite numbers.
pub fn parse_vec4(s: &str) -> Result<[f64; 4], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 4 {
        return Err(format!("expected 4 comma-separated numbers T,TX,TY,TZ, got {} in `{s}`", parts.len()));
    }
    let mut v = [0.0; 4];
    for (slot, p) in v.iter_mut().zip(&parts) {
        let x: f64 = p.parse().map_err(|_| format!("`{p}` is not a number"))?;
        if !x.is_finite() {
            return Err(format!("`{p}` is not finite"));
        }
        *slot = x;
    }
    Ok(v)
}

/// `I=ETA`: a 1-based rotor index and an efficiency in [0, 1].
pub fn parse_efficiency(s: &str) -> Result<(usize, f64), String> {
    let (i, eta) = s.split_once('=').ok_or_else(|| format!("expected ROTOR=ETA such as 2=0.5, got `{s}`"))?;
    let i: usize = i.trim().parse().map_err(|_| format!("rotor `{}` is not a positive integer", i.trim()))?;
    if i == 0 || i > MAX_ROTORS {
        return Err(format!("rotor {i} outside 1..={MAX_ROTORS} (rotors are numbered from 1)"));
    }
    let eta: f64 = eta.trim().parse().map_err(|_| format!("efficiency `{}` is not a number", eta.trim()))?;
    if !(0.0..=1.0).contains(&eta) {
        return Err(format!("efficiency {eta} outside [0, 1] (1 healthy, 0 failed)"));
    }
    Ok((i, eta))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vec4() {
        assert_eq!(parse_vec4("15, 0,0,-0.1"), Ok([15.0, 0.0, 0.0, -0.1]));
        assert!(parse_vec4("1,2,3").is_err());
        assert!(parse_vec4("1,2,3,nan").is_err());
        assert!(parse_vec4("1,2,x,4").is_err());
    }

    #[test]
    fn efficiency() {
        assert_eq!(parse_efficiency("2=0"), Ok((2, 0.0)));
        assert_eq!(parse_efficiency("3 = 0.4"), Ok((3, 0.4)));
        assert!(parse_efficiency("0=0.5").is_err());
        assert!(parse_efficiency("9=0.5").is_err());
        assert!(parse_efficiency("2=1.5").is_err());
        assert!(parse_efficiency("2").is_err());
    }
}
