//! The rig description: geometry, inertia and actuator limits of the 6-SPS platform.
//!
//! A rig is read from TOML (`RigFile`, exactly the file's shape) and validated into a `Rig`
//! (the types the kinematics and dynamics use). Nothing constructs a `Rig` without validation.

use nalgebra::{Vector3, Vector6};
use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::kinematics::{self, JointGeometry};
pub use crate::kinematics::LEGS;

/// The paper's rig (Table 1), embedded so that every binary has it without a file.
pub const PAPER_RIG_TOML: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/../../rigs/paper.toml"));

/// Smallest distance (m) two joints of one side may be apart before the rig is rejected.
const MIN_JOINT_SEPARATION_M: f64 = 1e-3;
/// Largest Jacobian condition number accepted at the home pose.
const MAX_HOME_CONDITION: f64 = 1e6;

/// A rig file's error is the configuration error every file has.
pub type RigError = crate::config::ConfigError;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RigFile {
    pub name: String,
    pub gravity_m_s2: f64,
    pub geometry: GeometryFile,
    pub platform: PlatformFile,
    pub leg: LegFile,
    pub actuator: ActuatorFile,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GeometryFile {
    pub home_leg_length_m: f64,
    pub home_pose: [f64; 6],
    pub base_joints_m: [[f64; 3]; LEGS],
    pub platform_joints_m: [[f64; 3]; LEGS],
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PlatformFile {
    pub mass_kg: f64,
    pub inertia_kg_m2: [f64; 3],
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LegFile {
    pub lower: LegPartFile,
    pub upper: LegPartFile,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LegPartFile {
    pub mass_kg: f64,
    pub transverse_inertia_kg_m2: f64,
    pub axial_inertia_kg_m2: f64,
    pub com_from_joint_m: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ActuatorFile {
    pub stroke_min_m: f64,
    pub stroke_max_m: f64,
    pub rated_force_n: f64,
    pub max_force_n: f64,
}

/// One rigid part of a leg, turning with the leg axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegPart {
    pub mass_kg: f64,
    pub transverse_inertia_kg_m2: f64,
    pub axial_inertia_kg_m2: f64,
    /// Distance of the part's centre of mass from the joint it hinges on.
    pub com_from_joint_m: f64,
}

/// A validated rig.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    /// Names the telemetry services (letters, digits, '-', '_').
    pub name: String,
    pub gravity_m_s2: f64,
    pub home_leg_length_m: f64,
    pub home_pose: Vector6<f64>,
    pub base_joints: [Vector3<f64>; LEGS],
    pub platform_joints: [Vector3<f64>; LEGS],
    pub platform_mass_kg: f64,
    /// Principal inertia of the platform about its centre of mass, in the moving frame.
    pub platform_inertia_kg_m2: Vector3<f64>,
    pub lower: LegPart,
    pub upper: LegPart,
    pub stroke_min_m: f64,
    pub stroke_max_m: f64,
    pub rated_force_n: f64,
    pub max_force_n: f64,
}

impl JointGeometry for Rig {
    fn base_joints(&self) -> &[Vector3<f64>; LEGS] {
        &self.base_joints
    }
    fn platform_joints(&self) -> &[Vector3<f64>; LEGS] {
        &self.platform_joints
    }
    fn home_leg_length_m(&self) -> f64 {
        self.home_leg_length_m
    }
}

impl Rig {
    /// The paper's rig (Table 1).
    pub fn paper() -> Rig {
        Rig::from_toml_str(PAPER_RIG_TOML, "<built-in paper rig>").expect("the built-in rig is valid")
    }

    /// Reads and validates a rig file.
    pub fn load(path: &Path) -> Result<Rig, RigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| RigError::Io { file: file.clone(), source })?;
        Rig::from_toml_str(&text, &file)
    }

    /// `None` means the built-in paper rig.
    pub fn load_or_paper(path: Option<&Path>) -> Result<Rig, RigError> {
        match path {
            Some(p) => Rig::load(p),
            None => Ok(Rig::paper()),
        }
    }

    pub fn from_toml_str(text: &str, file: &str) -> Result<Rig, RigError> {
        let parsed: RigFile =
            toml::from_str(text).map_err(|e| RigError::Parse { file: file.to_string(), message: e.to_string() })?;
        Rig::from_file(&parsed, file)
    }

    /// Validates a parsed rig file, naming the file and the field of the first error found.
    pub fn from_file(f: &RigFile, file: &str) -> Result<Rig, RigError> {
        let check = FieldCheck { file };
        check.name(&f.name)?;
        let gravity = check.finite("gravity_m_s2", f.gravity_m_s2)?;
        if gravity < 0.0 {
            return Err(check.invalid("gravity_m_s2", format!("is the magnitude along -Z and must be >= 0, got {gravity}")));
        }
        let (l0, base, top) = check.geometry(&f.geometry)?;
        let (platform_mass, inertia) = check.platform(&f.platform)?;
        let lower = check.leg_part("lower", &f.leg.lower)?;
        let upper = check.leg_part("upper", &f.leg.upper)?;
        let actuator = check.actuator(&f.actuator, l0)?;
        let rig = Rig {
            name: f.name.clone(),
            gravity_m_s2: gravity,
            home_leg_length_m: l0,
            home_pose: Vector6::from(f.geometry.home_pose),
            base_joints: base,
            platform_joints: top,
            platform_mass_kg: platform_mass,
            platform_inertia_kg_m2: inertia,
            lower,
            upper,
            stroke_min_m: actuator.stroke_min_m,
            stroke_max_m: actuator.stroke_max_m,
            rated_force_n: actuator.rated_force_n,
            max_force_n: actuator.max_force_n,
        };
        check.home_pose(&rig)?;
        Ok(rig)
    }

    /// The same rig with every mass and inertia (platform and both leg parts) scaled by
    /// `factor`: a plant that differs from the model the controller was given.
    pub fn with_masses_scaled(&self, factor: f64) -> Rig {
        let part = |p: &LegPart| LegPart {
            mass_kg: p.mass_kg * factor,
            transverse_inertia_kg_m2: p.transverse_inertia_kg_m2 * factor,
            axial_inertia_kg_m2: p.axial_inertia_kg_m2 * factor,
            com_from_joint_m: p.com_from_joint_m,
        };
        Rig {
            platform_mass_kg: self.platform_mass_kg * factor,
            platform_inertia_kg_m2: self.platform_inertia_kg_m2 * factor,
            lower: part(&self.lower),
            upper: part(&self.upper),
            ..self.clone()
        }
    }

    /// Strokes of the legs at the rig's home pose.
    pub fn home_strokes(&self) -> Vector6<f64> {
        kinematics::inverse_kinematics(self, &self.home_pose).expect("validated").strokes
    }
}

/// The checks of a rig file's fields, each error naming the file and the field.
struct FieldCheck<'a> {
    file: &'a str,
}

impl FieldCheck<'_> {
    fn invalid(&self, field: &str, reason: String) -> RigError {
        RigError::Invalid { file: self.file.to_string(), field: field.to_string(), reason }
    }

    fn positive(&self, field: &str, v: f64) -> Result<f64, RigError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.invalid(field, format!("must be a finite number > 0, got {v}")))
        }
    }

    fn finite(&self, field: &str, v: f64) -> Result<f64, RigError> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.invalid(field, format!("must be finite, got {v}")))
        }
    }

    /// The name the telemetry services take.
    fn name(&self, name: &str) -> Result<(), RigError> {
        if name.is_empty() || name.len() > 64 || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
            return Err(self.invalid("name", format!("{name:?} must be 1 to 64 letters, digits, '-' or '_'")));
        }
        Ok(())
    }

    /// The home leg length and the joints: finite, the base's in its plane, no two of one side
    /// in one place.
    fn geometry(&self, g: &GeometryFile) -> Result<(f64, [Vector3<f64>; LEGS], [Vector3<f64>; LEGS]), RigError> {
        let l0 = self.positive("geometry.home_leg_length_m", g.home_leg_length_m)?;
        for (k, v) in g.home_pose.iter().enumerate() {
            self.finite(&format!("geometry.home_pose[{k}]"), *v)?;
        }
        let mut base = [Vector3::zeros(); LEGS];
        let mut top = [Vector3::zeros(); LEGS];
        for i in 0..LEGS {
            for k in 0..3 {
                self.finite(&format!("geometry.base_joints_m[{i}][{k}]"), g.base_joints_m[i][k])?;
                self.finite(&format!("geometry.platform_joints_m[{i}][{k}]"), g.platform_joints_m[i][k])?;
            }
            base[i] = Vector3::from(g.base_joints_m[i]);
            top[i] = Vector3::from(g.platform_joints_m[i]);
            if base[i].z != 0.0 {
                return Err(self.invalid(
                    &format!("geometry.base_joints_m[{i}]"),
                    format!("base joints lie in the base plane z = 0, got z = {}", base[i].z),
                ));
            }
        }
        for (name, joints) in [("geometry.base_joints_m", &base), ("geometry.platform_joints_m", &top)] {
            for i in 0..LEGS {
                for j in (i + 1)..LEGS {
                    let d = (joints[i] - joints[j]).norm();
                    if d < MIN_JOINT_SEPARATION_M {
                        return Err(self.invalid(
                            &format!("{name}[{j}]"),
                            format!("coincides with joint {i} ({d:.3e} m apart)"),
                        ));
                    }
                }
            }
        }
        Ok((l0, base, top))
    }

    /// The platform's mass and principal inertia.
    fn platform(&self, p: &PlatformFile) -> Result<(f64, Vector3<f64>), RigError> {
        let platform_mass = self.positive("platform.mass_kg", p.mass_kg)?;
        let mut inertia = Vector3::zeros();
        for k in 0..3 {
            inertia[k] = self.positive(&format!("platform.inertia_kg_m2[{k}]"), p.inertia_kg_m2[k])?;
        }
        // Principal moments of a real body obey the triangle inequality.
        for k in 0..3 {
            let (a, b) = (inertia[(k + 1) % 3], inertia[(k + 2) % 3]);
            if inertia[k] > (a + b) * (1.0 + 1e-9) {
                return Err(self.invalid(
                    &format!("platform.inertia_kg_m2[{k}]"),
                    format!("{} exceeds the sum of the other two ({a} + {b}): no rigid body has it", inertia[k]),
                ));
            }
        }
        Ok((platform_mass, inertia))
    }

    fn leg_part(&self, name: &str, p: &LegPartFile) -> Result<LegPart, RigError> {
        Ok(LegPart {
            mass_kg: self.positive(&format!("leg.{name}.mass_kg"), p.mass_kg)?,
            transverse_inertia_kg_m2: self.positive(&format!("leg.{name}.transverse_inertia_kg_m2"), p.transverse_inertia_kg_m2)?,
            axial_inertia_kg_m2: self.positive(&format!("leg.{name}.axial_inertia_kg_m2"), p.axial_inertia_kg_m2)?,
            com_from_joint_m: self.positive(&format!("leg.{name}.com_from_joint_m"), p.com_from_joint_m)?,
        })
    }

    /// The stroke (a leg never shorter than zero, `l0` the home leg length) and the forces.
    fn actuator(&self, a: &ActuatorFile, l0: f64) -> Result<ActuatorFile, RigError> {
        let stroke_min = self.finite("actuator.stroke_min_m", a.stroke_min_m)?;
        let stroke_max = self.finite("actuator.stroke_max_m", a.stroke_max_m)?;
        if stroke_min >= stroke_max {
            return Err(self.invalid(
                "actuator.stroke_max_m",
                format!("must exceed actuator.stroke_min_m ({stroke_min}), got {stroke_max}"),
            ));
        }
        if stroke_min <= -l0 {
            return Err(self.invalid(
                "actuator.stroke_min_m",
                format!("{stroke_min} would make the leg length zero or negative (L0 = {l0})"),
            ));
        }
        let rated = self.positive("actuator.rated_force_n", a.rated_force_n)?;
        let max = self.positive("actuator.max_force_n", a.max_force_n)?;
        if max < rated {
            return Err(self.invalid("actuator.max_force_n", format!("{max} is below the rated force {rated}")));
        }
        Ok(ActuatorFile { stroke_min_m: stroke_min, stroke_max_m: stroke_max, rated_force_n: rated, max_force_n: max })
    }

    /// The home pose is reachable: every stroke within its limits, every part's centre of mass
    /// on its leg, the Jacobian far from singular.
    fn home_pose(&self, rig: &Rig) -> Result<(), RigError> {
        let (stroke_min, stroke_max) = (rig.stroke_min_m, rig.stroke_max_m);
        let legs = kinematics::inverse_kinematics(rig, &rig.home_pose)
            .map_err(|e| self.invalid("geometry.home_pose", e.to_string()))?;
        for i in 0..LEGS {
            let q = legs.strokes[i];
            if q < stroke_min || q > stroke_max {
                return Err(self.invalid(
                    "geometry.home_pose",
                    format!("leg {} stroke {q:.4} m at the home pose is outside [{stroke_min}, {stroke_max}]", i + 1),
                ));
            }
            let reach = rig.lower.com_from_joint_m.max(rig.upper.com_from_joint_m);
            if reach > legs.lengths[i] {
                return Err(self.invalid(
                    "leg",
                    format!(
                        "a part's centre of mass ({reach} m from its joint) lies beyond leg {} ({:.4} m long at home)",
                        i + 1,
                        legs.lengths[i]
                    ),
                ));
            }
        }
        let cond = kinematics::condition_number(&kinematics::jacobian(rig, &rig.home_pose));
        if !(cond < MAX_HOME_CONDITION) {
            return Err(self.invalid(
                "geometry.home_pose",
                format!("the Jacobian is singular there (condition number {cond:.3e})"),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_file() -> RigFile {
        toml::from_str(PAPER_RIG_TOML).unwrap()
    }

    fn reject(f: &RigFile) -> String {
        Rig::from_file(f, "test.toml").unwrap_err().to_string()
    }

    #[test]
    fn paper_rig_has_table_1_and_a_consistent_home_length() {
        let rig = Rig::paper();
        assert_eq!(rig.platform_mass_kg, 1216.9);
        // L0 must be the leg length at the home pose, otherwise q = l - L0 is not zero at home.
        for q in rig.home_strokes().iter() {
            assert!(q.abs() < 1e-4, "home stroke {q}");
        }
    }

    #[test]
    fn unknown_key_is_rejected_naming_it() {
        let text = PAPER_RIG_TOML.replace("[platform]", "[platform]\ncolour = 3");
        let e = Rig::from_toml_str(&text, "x.toml").unwrap_err().to_string();
        assert!(e.contains("colour") && e.contains("x.toml"), "{e}");
    }

    #[test]
    fn bad_fields_are_named() {
        let mut f = paper_file();
        f.platform.mass_kg = -1.0;
        assert!(reject(&f).contains("platform.mass_kg"));

        let mut f = paper_file();
        f.leg.upper.transverse_inertia_kg_m2 = 0.0;
        assert!(reject(&f).contains("leg.upper.transverse_inertia_kg_m2"));

        let mut f = paper_file();
        f.geometry.base_joints_m[3] = f.geometry.base_joints_m[1];
        let e = reject(&f);
        assert!(e.contains("geometry.base_joints_m[3]") && e.contains("coincides"), "{e}");

        let mut f = paper_file();
        f.actuator.stroke_max_m = -0.6;
        assert!(reject(&f).contains("actuator.stroke_max_m"));

        let mut f = paper_file();
        f.actuator.max_force_n = 5.0;
        assert!(reject(&f).contains("actuator.max_force_n"));

        let mut f = paper_file();
        f.platform.inertia_kg_m2 = [1.0, 1.0, 5.0];
        assert!(reject(&f).contains("platform.inertia_kg_m2[2]"));
    }

    #[test]
    fn singular_home_pose_is_rejected() {
        // All platform joints at one radius and angle as the base joints, platform in the base plane:
        // every leg is vertical of zero length... use a flat platform instead: Z = 0 makes all legs
        // lie in the base plane, where no leg can resist a vertical force.
        let mut f = paper_file();
        f.geometry.home_pose = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        f.actuator.stroke_min_m = -1.5;
        f.geometry.home_leg_length_m = 2.5;
        let e = reject(&f);
        assert!(e.contains("geometry.home_pose") && e.contains("singular"), "{e}");
    }
}

#[cfg(test)]
mod never_panics {
    use super::*;

    proptest::proptest! {
        #[test]
        fn any_text_is_a_rig_or_an_error(text in ".*") {
            let _ = Rig::from_toml_str(&text, "fuzz.toml");
        }

        /// The paper's rig with one value replaced by arbitrary text: an error or a rig, never a panic.
        #[test]
        fn the_paper_rig_with_one_value_garbled_is_a_rig_or_an_error(line in 0usize..200, value in "[-+0-9.eEinfNa\"\\[\\],]{0,12}") {
            let _ = Rig::from_toml_str(&crate::config::with_one_value_replaced(PAPER_RIG_TOML, line, &value), "fuzz.toml");
        }
    }
}
