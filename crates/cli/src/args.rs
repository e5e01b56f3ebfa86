//! Parsing of comma-separated numeric arguments shared by the subcommands.

/// Parses exactly `n` comma-separated finite numbers; the error names `what`.
pub fn parse_floats(s: &str, n: usize, what: &str) -> Result<Vec<f64>, String> {
    let v: Result<Vec<f64>, _> = s.split(',').map(|t| t.trim().parse::<f64>()).collect();
    match v {
        Ok(v) if v.len() == n && v.iter().all(|x| x.is_finite()) => Ok(v),
        _ => Err(format!(
            "{what} must be {n} comma-separated finite numbers, got '{s}'"
        )),
    }
}
