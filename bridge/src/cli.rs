//! Small parsers shared by the command-line tools; every error names the flag.

use nalgebra::Vector6;

/// Parses six comma-separated numbers ("X,Y,Z,α,β,γ" or "q1,...,q6"); `what` names the flag.
pub fn parse_six(text: &str, what: &str) -> Result<Vector6<f64>, FlagError> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 6 {
        return Err(FlagError::new(what, format!("expected 6 comma-separated numbers, got {} in {text:?}", parts.len())));
    }
    let mut v = Vector6::zeros();
    for (k, p) in parts.iter().enumerate() {
        v[k] = p
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| FlagError::new(what, format!("element {} ({p:?}) is not a finite number", k + 1)))?;
    }
    Ok(v)
}

/// `--nodes` and `--mapping`: the bus of six drives, checked (node ids 1..=127, no repeats, six
/// of them; the mapping carrying the cyclic objects). Errors name the flag.
pub fn bus_from_flags(nodes: &str, mapping: Option<&std::path::Path>) -> Result<(crate::canopen::BusConfig, crate::canopen::PdoMapping), FlagError> {
    use crate::canopen::{BusConfig, NodeId, PdoMapping};
    let nodes = nodes
        .split(',')
        .map(|n| n.trim().parse::<u8>().map_err(|_| FlagError::new("--nodes", format!("{n:?} is not a node id"))).and_then(|n| NodeId::new(n).map_err(|e| FlagError::new("--nodes", format!("{e}")))))
        .collect::<Result<Vec<_>, _>>()?;
    if nodes.len() != crate::LEGS {
        return Err(FlagError::new("--nodes", format!("a 6-SPS platform has six drives, got {}", nodes.len())));
    }
    let mapping = PdoMapping::load_or_default(mapping).map_err(|e| FlagError::new("--mapping", format!("{e}")))?;
    let bus = BusConfig::new(nodes, &mapping).map_err(|e| FlagError::new("--nodes", format!("{e}")))?;
    Ok((bus, mapping))
}

/// A flag that must be a finite number > 0; the error names the flag.
pub fn positive(flag: &str, v: f64) -> Result<f64, FlagError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(FlagError::new(flag, format!("must be a positive number, got {v}")))
    }
}

/// Longest time any flag accepts (s): a year, beyond any run, and far inside what `Duration`
/// and `Instant` arithmetic can hold.
pub const MAX_SECONDS: f64 = 366.0 * 86_400.0;

/// A flag that is a time in seconds: finite, > 0 and at most `MAX_SECONDS`; the error names the flag.
pub fn seconds(flag: &str, v: f64) -> Result<std::time::Duration, FlagError> {
    let v = positive(flag, v)?;
    if v > MAX_SECONDS {
        return Err(FlagError::new(flag, format!("at most {MAX_SECONDS} s (a year), got {v}")));
    }
    Ok(std::time::Duration::from_secs_f64(v))
}

/// A rate in Hz between `min` and `max`; the error names the flag.
pub fn rate(flag: &str, v: f64, min: f64, max: f64) -> Result<f64, FlagError> {
    let v = positive(flag, v)?;
    if !(min..=max).contains(&v) {
        return Err(FlagError::new(flag, format!("must be between {min} and {max} Hz, got {v}")));
    }
    Ok(v)
}

/// A command-line value that is not acceptable: the flag and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{flag}: {reason}")]
pub struct FlagError {
    pub flag: String,
    pub reason: String,
}

impl FlagError {
    pub fn new(flag: &str, reason: String) -> FlagError {
        FlagError { flag: flag.to_string(), reason }
    }
}

/// The tools' top level reports errors as text.
impl From<FlagError> for String {
    fn from(e: FlagError) -> String {
        e.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_and_rates_are_bounded_and_name_the_flag() {
        for bad in [f64::INFINITY, f64::NAN, 0.0, -1.0, 1e300] {
            let e = seconds("--boot-timeout", bad).unwrap_err().to_string();
            assert!(e.starts_with("--boot-timeout:"), "{e}");
        }
        assert_eq!(seconds("--d", 1.5).unwrap(), std::time::Duration::from_millis(1500));
        assert!(rate("--rate", 1e-300, 1.0, 1e5).unwrap_err().to_string().contains("between"));
        assert_eq!(rate("--rate", 250.0, 1.0, 1e5).unwrap(), 250.0);
    }

    proptest::proptest! {
        #[test]
        fn parse_six_never_panics(text in ".*") {
            let _ = parse_six(&text, "--pose");
        }

        #[test]
        fn bus_from_flags_never_panics(text in ".*") {
            let _ = bus_from_flags(&text, None);
        }
    }

    #[test]
    fn parses_six_and_names_bad_elements() {
        assert_eq!(parse_six("1,2,3,4,5,6", "--pose").unwrap()[5], 6.0);
        assert!(parse_six("1,2,3", "--pose").unwrap_err().to_string().contains("expected 6"));
        let e = parse_six("1,2,x,4,5,6", "--q").unwrap_err().to_string();
        assert!(e.contains("--q") && e.contains("element 3"), "{e}");
        assert!(parse_six("1,2,3,4,5,NaN", "--q").is_err());
    }
}
