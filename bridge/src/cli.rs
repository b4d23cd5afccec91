//! Small parsers shared by the command-line tools.

use nalgebra::Vector6;

/// Parses six comma-separated numbers ("X,Y,Z,α,β,γ" or "q1,...,q6"); `what` names the flag.
pub fn parse_six(text: &str, what: &str) -> Result<Vector6<f64>, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 6 {
        return Err(format!("{what}: expected 6 comma-separated numbers, got {} in {text:?}", parts.len()));
    }
    let mut v = Vector6::zeros();
    for (k, p) in parts.iter().enumerate() {
        v[k] = p
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("{what}: element {} ({p:?}) is not a finite number", k + 1))?;
    }
    Ok(v)
}

/// `--nodes` and `--mapping`: the bus of six drives, checked (node ids 1..=127, no repeats, six
/// of them; the mapping carrying the cyclic objects). Errors name the flag.
pub fn bus_from_flags(nodes: &str, mapping: Option<&std::path::Path>) -> Result<(crate::canopen::BusConfig, crate::canopen::PdoMapping), String> {
    use crate::canopen::{BusConfig, NodeId, PdoMapping};
    let nodes = nodes
        .split(',')
        .map(|n| n.trim().parse::<u8>().map_err(|_| format!("--nodes: {n:?} is not a node id")).and_then(|n| NodeId::new(n).map_err(|e| format!("--nodes: {e}"))))
        .collect::<Result<Vec<_>, _>>()?;
    if nodes.len() != crate::LEGS {
        return Err(format!("--nodes: a 6-SPS platform has six drives, got {}", nodes.len()));
    }
    let mapping = PdoMapping::load_or_default(mapping).map_err(|e| format!("--mapping: {e}"))?;
    let bus = BusConfig::new(nodes, &mapping).map_err(|e| format!("--nodes: {e}"))?;
    Ok((bus, mapping))
}

/// A flag that must be a finite number > 0; the error names the flag.
pub fn positive(flag: &str, v: f64) -> Result<f64, String> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(format!("{flag}: must be a positive number, got {v}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_six_and_names_bad_elements() {
        assert_eq!(parse_six("1,2,3,4,5,6", "--pose").unwrap()[5], 6.0);
        assert!(parse_six("1,2,3", "--pose").unwrap_err().contains("expected 6"));
        let e = parse_six("1,2,x,4,5,6", "--q").unwrap_err();
        assert!(e.contains("--q") && e.contains("element 3"), "{e}");
        assert!(parse_six("1,2,3,4,5,NaN", "--q").is_err());
    }
}
