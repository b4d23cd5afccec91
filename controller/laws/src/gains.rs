//! Control gains (Table 2 by default), read from TOML and validated before anything moves.

use serde::{Deserialize, Serialize};
use std::path::Path;

pub const PAPER_GAINS_TOML: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/../../gains/paper.toml"));

/// A gains file's error is the configuration error every file has.
pub type GainsError = hexapod_model::ConfigError;

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FtsmGains {
    pub gamma: f64,
    pub lambda1: f64,
    pub lambda2: f64,
    pub alpha: f64,
    pub k1: f64,
    pub k2: f64,
    pub beta: f64,
    pub km: f64,
    pub kc: f64,
    pub kg: f64,
    pub delta_m: f64,
    pub delta_c: f64,
    pub delta_g: f64,
    pub phi: f64,
}

/// The delay-compensated variant's own gains (`ftsm-dc` uses `[ftsm]` for law (20) itself).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FtsmDcGains {
    /// RK4 step of the nominal model over the delay (s).
    pub predictor_step_s: f64,
    /// κ: on the nominal model, law (20)'s sliding variable may cross its surface within one
    /// period by at most κ·|s|; beyond, the forces move toward the implicit (backward-Euler)
    /// step's. `inf`: law (20) as printed (explicit).
    pub max_overshoot: f64,
}

/// Longest predictor step accepted (s): beyond it RK4 of the platform is no longer accurate.
pub const MAX_PREDICTOR_STEP_S: f64 = 0.01;

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AsstcGains {
    pub mu: f64,
    pub lambda: f64,
    pub km: f64,
    pub kc: f64,
    pub kg: f64,
    pub dm: f64,
    pub dc: f64,
    pub dg: f64,
    pub kr: f64,
    pub keps: f64,
    pub phi: f64,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PidGains {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    pub ftsm: FtsmGains,
    pub ftsm_dc: FtsmDcGains,
    pub asstc: AsstcGains,
    pub pid: PidGains,
}

impl Gains {
    pub fn paper() -> Gains {
        Gains::from_toml_str(PAPER_GAINS_TOML, "<built-in Table 2 gains>").expect("built-in gains are valid")
    }

    pub fn load_or_paper(path: Option<&Path>) -> Result<Gains, GainsError> {
        match path {
            None => Ok(Gains::paper()),
            Some(p) => {
                let file = p.display().to_string();
                let text = std::fs::read_to_string(p).map_err(|source| GainsError::Io { file: file.clone(), source })?;
                Gains::from_toml_str(&text, &file)
            }
        }
    }

    pub fn from_toml_str(text: &str, file: &str) -> Result<Gains, GainsError> {
        let g: Gains =
            toml::from_str(text).map_err(|e| GainsError::Parse { file: file.to_string(), message: e.to_string() })?;
        g.validate(file)?;
        Ok(g)
    }

    /// Checks every gain; the trajectory-dependent condition (I + γT non-singular) is checked
    /// against the reference by `laws::check_reference`.
    pub fn validate(&self, file: &str) -> Result<(), GainsError> {
        let bad = |field: &str, reason: String| GainsError::Invalid { file: file.into(), field: field.into(), reason };
        let non_negative = |field: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(bad(field, format!("must be a finite number >= 0, got {v}")))
            }
        };
        let positive = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(field, format!("must be a finite number > 0, got {v}")))
            }
        };
        let f = &self.ftsm;
        for (name, v) in [
            ("ftsm.gamma", f.gamma),
            ("ftsm.km", f.km),
            ("ftsm.kc", f.kc),
            ("ftsm.kg", f.kg),
            ("ftsm.delta_m", f.delta_m),
            ("ftsm.delta_c", f.delta_c),
            ("ftsm.delta_g", f.delta_g),
        ] {
            non_negative(name, v)?;
        }
        for (name, v) in [("ftsm.lambda1", f.lambda1), ("ftsm.lambda2", f.lambda2), ("ftsm.k1", f.k1), ("ftsm.k2", f.k2), ("ftsm.phi", f.phi)] {
            positive(name, v)?;
        }
        if !(f.alpha > 0.5 && f.alpha < 1.0) {
            return Err(bad("ftsm.alpha", format!("must lie in (1/2, 1) for a non-singular fast TSM, got {}", f.alpha)));
        }
        if !(f.beta > 0.0 && f.beta < 1.0) {
            return Err(bad("ftsm.beta", format!("must lie in (0, 1), got {}", f.beta)));
        }
        let step = self.ftsm_dc.predictor_step_s;
        if !(step.is_finite() && step > 0.0 && step <= MAX_PREDICTOR_STEP_S) {
            return Err(bad("ftsm_dc.predictor_step_s", format!("must lie in (0, {MAX_PREDICTOR_STEP_S}] s, got {step}")));
        }
        let kappa = self.ftsm_dc.max_overshoot;
        if kappa.is_nan() || kappa < 0.0 {
            return Err(bad("ftsm_dc.max_overshoot", format!("must be >= 0 (inf: law (20) as printed), got {kappa}")));
        }
        let a = &self.asstc;
        for (name, v) in [("asstc.km", a.km), ("asstc.kc", a.kc), ("asstc.kg", a.kg), ("asstc.dm", a.dm), ("asstc.dc", a.dc), ("asstc.dg", a.dg), ("asstc.mu", a.mu)] {
            non_negative(name, v)?;
        }
        for (name, v) in [("asstc.lambda", a.lambda), ("asstc.kr", a.kr), ("asstc.keps", a.keps), ("asstc.phi", a.phi)] {
            positive(name, v)?;
        }
        let p = &self.pid;
        non_negative("pid.ki", p.ki)?;
        non_negative("pid.kd", p.kd)?;
        positive("pid.kp", p.kp)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_2_is_the_default() {
        let g = Gains::paper();
        assert_eq!(g.ftsm.k1, 50_000.0);
        assert_eq!(g.asstc.kr, 100_000.0);
        assert_eq!(g.pid.kp, 2_000_000.0);
    }

    #[test]
    fn bad_gains_are_rejected_naming_the_field() {
        let cases = [
            ("alpha = 0.6 ", "alpha = 0.4 ", "ftsm.alpha"),
            ("k2 = 50000.0", "k2 = -1.0", "ftsm.k2"),
            ("kr = 100000.0", "kr = 0.0", "asstc.kr"),
            ("kd = 4500.0", "kd = -4500.0", "pid.kd"),
            ("beta = 0.6", "beta = 1.5", "ftsm.beta"),
            ("predictor_step_s = 0.001", "predictor_step_s = 0.0", "ftsm_dc.predictor_step_s"),
            ("predictor_step_s = 0.001", "predictor_step_s = 1.0", "ftsm_dc.predictor_step_s"),
            ("max_overshoot = 2.0", "max_overshoot = -0.5", "ftsm_dc.max_overshoot"),
            ("max_overshoot = 2.0", "max_overshoot = nan", "ftsm_dc.max_overshoot"),
        ];
        for (from, to, field) in cases {
            let text = PAPER_GAINS_TOML.replacen(from, to, 1);
            assert_ne!(text, PAPER_GAINS_TOML, "{from}");
            let e = Gains::from_toml_str(&text, "g.toml").unwrap_err().to_string();
            assert!(e.contains(field) && e.contains("g.toml"), "{e}");
        }
        let e = Gains::from_toml_str(&PAPER_GAINS_TOML.replace("[pid]", "[pid]\nkf = 1.0"), "g.toml").unwrap_err();
        assert!(e.to_string().contains("kf"), "{e}");
    }
}

#[cfg(test)]
mod never_panics {
    use super::*;

    proptest::proptest! {
        #[test]
        fn any_text_is_gains_or_an_error(text in ".*") {
            let _ = Gains::from_toml_str(&text, "fuzz.toml");
        }

        #[test]
        fn table_2_with_one_value_garbled_is_gains_or_an_error(line in 0usize..80, value in "[-+0-9.eEinfNa\"\\[\\],]{0,12}") {
            let _ = Gains::from_toml_str(&hexapod_model::config::with_one_value_replaced(PAPER_GAINS_TOML, line, &value), "fuzz.toml");
        }

        #[test]
        fn any_law_name_is_a_law_or_an_error(text in ".*") {
            let _ = crate::laws::LawKind::parse(&text);
        }
    }
}
