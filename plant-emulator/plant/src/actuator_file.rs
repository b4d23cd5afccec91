//! Actuator files (`rigs/actuators/*.toml`, `--actuator NAME|FILE`, a drive profile's
//! `[actuator]`): the presets, the checks of the parameters, and the six legs' parameters, each
//! leg the file's with its own `[leg.N]` (or a drive profile's `[node.N.actuator]`) over it.
//!
//! ```toml
//! model = "two-mass"
//! coulomb_n = 150.0         # ... every field, for every leg
//! [leg.3]                   # leg 3's nut is worn: only what differs
//! coulomb_n = 400.0
//! ```

use hexapod_model::LEGS;

use crate::actuator::ActuatorParams;

/// The presets shipped, by name.
pub const PRESETS: [(&str, &str); 2] = [
    ("ideal", include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/../../rigs/actuators/ideal.toml"))),
    ("ballscrew-servo", include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/../../rigs/actuators/ballscrew-servo.toml"))),
];

/// The six legs' actuators, leg i behind the bus's i-th drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegActuators(pub [ActuatorParams; LEGS]);

impl LegActuators {
    /// The same actuator on every leg.
    pub fn uniform(p: ActuatorParams) -> LegActuators {
        LegActuators([p; LEGS])
    }

    pub fn leg(&self, i: usize) -> &ActuatorParams {
        &self.0[i]
    }

    /// True when every leg has the same parameters.
    pub fn is_uniform(&self) -> bool {
        self.0.iter().all(|p| p == &self.0[0])
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ActuatorError {
    #[error("{file}: cannot read: {source} (nor is it a preset: {presets})")]
    Io { file: String, source: std::io::Error, presets: String },
    #[error("{file}: {message}")]
    Parse { file: String, message: String },
    #[error("{file}: {field} {reason}")]
    Invalid { file: String, field: String, reason: String },
}

/// One leg's fields over the file's: the leg (0-based), the table's name in errors
/// (`leg.3`, `node.3.actuator`), and the fields.
pub type LegOverride = (usize, String, toml::Table);

/// An actuator description before its legs are resolved: the file's `model` and fields, its own
/// `[leg.N]` tables, and where it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct ActuatorSpec {
    file: String,
    base: toml::Table,
    legs: Vec<LegOverride>,
}

impl ActuatorSpec {
    /// A preset's name, else a file.
    pub fn load(name_or_file: &str) -> Result<ActuatorSpec, ActuatorError> {
        match PRESETS.iter().find(|(name, _)| *name == name_or_file) {
            Some((name, text)) => ActuatorSpec::from_toml_str(text, &format!("preset {name}")),
            None => {
                let text = std::fs::read_to_string(name_or_file).map_err(|source| ActuatorError::Io { file: name_or_file.to_string(), source, presets: PRESETS.map(|(name, _)| name).join(", ") })?;
                ActuatorSpec::from_toml_str(&text, name_or_file)
            }
        }
    }

    /// Where it came from: "preset NAME" or the file's path.
    pub fn source(&self) -> &str {
        &self.file
    }

    pub fn from_toml_str(text: &str, file: &str) -> Result<ActuatorSpec, ActuatorError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| ActuatorError::Parse { file: file.to_string(), message: e.to_string() })?;
        ActuatorSpec::from_table(table, file)
    }

    /// From a table already parsed (a drive profile's `[actuator]`); `file` names it in errors.
    pub fn from_table(mut base: toml::Table, file: &str) -> Result<ActuatorSpec, ActuatorError> {
        let invalid = |field: String, reason: String| ActuatorError::Invalid { file: file.to_string(), field, reason };
        let mut legs = Vec::new();
        match base.remove("leg") {
            None => {}
            Some(toml::Value::Table(per_leg)) => {
                for (key, fields) in per_leg {
                    let leg = key.parse::<usize>().ok().filter(|n| (1..=LEGS).contains(n)).ok_or_else(|| invalid(format!("leg.{key}"), format!("{key:?} is not a leg 1..={LEGS}")))?;
                    match fields {
                        toml::Value::Table(t) => legs.push((leg - 1, format!("leg.{key}"), t)),
                        other => return Err(invalid(format!("leg.{key}"), format!("must be a table of fields, got {}", other.type_str()))),
                    }
                }
            }
            Some(other) => return Err(invalid("leg".into(), format!("must be tables [leg.N], got {}", other.type_str()))),
        }
        Ok(ActuatorSpec { file: file.to_string(), base, legs })
    }

    /// The six legs' parameters (None: the ideal actuator): the file's fields, each leg's own
    /// table over them, then `more` (a drive profile's per-node tables) over those.
    pub fn resolve(&self, more: &[LegOverride]) -> Result<Option<LegActuators>, ActuatorError> {
        let invalid = |field: String, reason: String| ActuatorError::Invalid { file: self.file.clone(), field, reason };
        let mut base = self.base.clone();
        let model = match base.remove("model") {
            Some(toml::Value::String(m)) => m,
            Some(other) => return Err(invalid("model".into(), format!("must be \"ideal\" or \"two-mass\", got {}", other.type_str()))),
            None => return Err(invalid("model".into(), "is missing (\"ideal\" or \"two-mass\")".into())),
        };
        let overrides: Vec<&LegOverride> = self.legs.iter().chain(more).collect();
        if let Some((_, name, t)) = overrides.iter().find(|(_, _, t)| t.contains_key("model")) {
            return Err(invalid(format!("{name}.model"), format!("{:?}: a leg cannot change the model (the rig's legs are all of the file's model)", t["model"].to_string())));
        }
        match model.as_str() {
            "ideal" => match (base.keys().next(), overrides.first()) {
                (Some(key), _) => Err(invalid(key.clone(), "is not a field of the ideal actuator (a force source with exact sensors has none)".into())),
                (None, Some((_, name, _))) => Err(invalid(name.clone(), "sets fields of the ideal actuator, which has none".into())),
                (None, None) => Ok(None),
            },
            "two-mass" => {
                let mut legs = [None; LEGS];
                for (i, leg) in legs.iter_mut().enumerate() {
                    let mut fields = base.clone();
                    let mut named = String::new();
                    for (_, name, t) in overrides.iter().filter(|(l, _, _)| *l == i) {
                        fields.extend(t.clone());
                        named = format!("{name}: ");
                    }
                    let params: ActuatorParams = toml::Value::Table(fields).try_into().map_err(|e: toml::de::Error| ActuatorError::Parse { file: self.file.clone(), message: format!("{named}{}", e.message()) })?;
                    *leg = Some(params.checked(&self.file, named.strip_suffix(": ").map(|n| format!("{n}.")).unwrap_or_default())?);
                }
                Ok(Some(LegActuators(legs.map(|p| p.expect("every leg resolved above")))))
            }
            other => Err(invalid("model".into(), format!("{other:?} is not a model (\"ideal\" or \"two-mass\")"))),
        }
    }
}

/// `--actuator NAME|FILE`: a preset's name, else a file. None: the ideal actuator.
pub fn load_actuator(name_or_file: &str) -> Result<Option<LegActuators>, ActuatorError> {
    ActuatorSpec::load(name_or_file)?.resolve(&[])
}

/// The `--actuator NAME|FILE` flag of every program that takes it: absent, the ideal actuator.
pub fn actuator_flag(value: Option<&str>) -> Result<Option<LegActuators>, String> {
    value.map_or(Ok(None), |v| load_actuator(v).map_err(|e| format!("--actuator: {e}")))
}

/// Parses and checks an actuator file; the error names the file and the field.
pub fn parse_actuator(text: &str, file: &str) -> Result<Option<LegActuators>, ActuatorError> {
    ActuatorSpec::from_toml_str(text, file)?.resolve(&[])
}

impl ActuatorParams {
    /// The parameters checked; `prefix` (`leg.3.`) names the table a field came from.
    fn checked(self, file: &str, prefix: String) -> Result<ActuatorParams, ActuatorError> {
        let bad = |field: &str, reason: String| ActuatorError::Invalid { file: file.to_string(), field: format!("{prefix}{field}"), reason };
        let positive = [
            ("force_bandwidth_hz", self.force_bandwidth_hz),
            ("force_damping", self.force_damping),
            ("peak_force_n", self.peak_force_n),
            ("continuous_force_n", self.continuous_force_n),
            ("peak_time_s", self.peak_time_s),
            ("rotor_inertia_kg_m2", self.rotor_inertia_kg_m2),
            ("screw_lead_m", self.screw_lead_m),
            ("screw_efficiency", self.screw_efficiency),
            ("stribeck_velocity_m_s", self.stribeck_velocity_m_s),
            ("screw_stiffness_n_per_m", self.screw_stiffness_n_per_m),
            ("encoder_increments_per_m", self.encoder_increments_per_m),
            ("velocity_filter_hz", self.velocity_filter_hz),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(field, format!("must be a finite number > 0, got {v}")));
            }
        }
        for (field, v) in [("coulomb_n", self.coulomb_n), ("breakaway_n", self.breakaway_n), ("viscous_n_s_per_m", self.viscous_n_s_per_m), ("screw_damping_n_s_per_m", self.screw_damping_n_s_per_m)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(field, format!("must be a finite number >= 0, got {v}")));
            }
        }
        if self.screw_efficiency > 1.0 {
            return Err(bad("screw_efficiency", format!("is a fraction of at most 1, got {}", self.screw_efficiency)));
        }
        if self.breakaway_n < self.coulomb_n {
            return Err(bad("breakaway_n", format!("{} N is below coulomb_n {} N (the force to start moving is at least the force to keep moving)", self.breakaway_n, self.coulomb_n)));
        }
        if self.continuous_force_n > self.peak_force_n {
            return Err(bad("continuous_force_n", format!("{} N is above peak_force_n {} N", self.continuous_force_n, self.peak_force_n)));
        }
        Ok(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO_MASS: &str = PRESETS[1].1;

    #[test]
    fn a_leg_table_overrides_only_its_leg_and_only_the_fields_it_gives() {
        let text = format!("{TWO_MASS}\n[leg.3]\ncoulomb_n = 200.0\nbreakaway_n = 400.0\n");
        let legs = parse_actuator(&text, "worn.toml").unwrap().unwrap();
        let base = *load_actuator("ballscrew-servo").unwrap().unwrap().leg(0);
        assert_eq!(legs.leg(2), &ActuatorParams { coulomb_n: 200.0, breakaway_n: 400.0, ..base });
        for i in [0, 1, 3, 4, 5] {
            assert_eq!(legs.leg(i), &base, "leg {}", i + 1);
        }
        assert!(!legs.is_uniform());
        assert!(load_actuator("ballscrew-servo").unwrap().unwrap().is_uniform());
    }

    #[test]
    fn bad_leg_tables_are_refused_naming_the_table_and_field() {
        let with = |extra: &str| parse_actuator(&format!("{TWO_MASS}\n{extra}\n"), "w.toml").unwrap_err().to_string();
        assert!(with("[leg.7]\ncoulomb_n = 1.0").contains("w.toml: leg.7 \"7\" is not a leg 1..=6"), "{}", with("[leg.7]\ncoulomb_n = 1.0"));
        assert!(with("[leg.2]\ncoulomb_n = -1.0").contains("w.toml: leg.2.coulomb_n must be a finite number >= 0"), "{}", with("[leg.2]\ncoulomb_n = -1.0"));
        assert!(with("[leg.2]\nbreakaway_n = 100.0").contains("leg.2.breakaway_n 100 N is below coulomb_n 150 N"));
        assert!(with("[leg.2]\nstiction = 3.0").contains("leg.2: unknown field `stiction`"), "{}", with("[leg.2]\nstiction = 3.0"));
        assert!(with("[leg.2]\nmodel = \"ideal\"").contains("leg.2.model"));
        let ideal = parse_actuator("model = \"ideal\"\n[leg.1]\ncoulomb_n = 3.0\n", "i.toml").unwrap_err().to_string();
        assert!(ideal.contains("i.toml: leg.1 sets fields of the ideal actuator"), "{ideal}");
        let no_model = parse_actuator("coulomb_n = 3.0\n", "n.toml").unwrap_err().to_string();
        assert!(no_model.contains("n.toml: model is missing"), "{no_model}");
    }

    #[test]
    fn overrides_from_elsewhere_go_over_the_files_own() {
        let spec = ActuatorSpec::from_toml_str(&format!("{TWO_MASS}\n[leg.1]\ncoulomb_n = 200.0\n"), "f.toml").unwrap();
        let node: toml::Table = toml::from_str("coulomb_n = 220.0\nbreakaway_n = 300.0").unwrap();
        let legs = spec.resolve(&[(0, "node.1.actuator".into(), node)]).unwrap().unwrap();
        assert_eq!((legs.leg(0).coulomb_n, legs.leg(0).breakaway_n), (220.0, 300.0));
        assert_eq!(legs.leg(1).coulomb_n, 150.0);
    }
}
