//! A campaign's parameters: what each may name (the plant, the actuators, timing, the sensors,
//! where the platform starts, the laws' gains), its distribution and a run's draw of it, and the
//! draw resolved into what that run is given. Pure arithmetic on the file's values: nothing runs.
//!
//! `[parameters]` keys (TOML's dotted keys, so `sensor.position_noise_m = { ... }` is the table
//! `sensor` with the entry `position_noise_m`):
//! - `plant_mass_scale`, `feedback_delay_cycles` (0..=64 periods, fractions allowed),
//!   `feedback_jitter_cycles` (0..=1: each period's latch moves by up to half this either way);
//! - `sensor.position_noise_m`, `sensor.velocity_noise_m_s` (the drives' reports' standard
//!   deviations), `sensor.lost_feedback_rate` (the share of the cycles whose report is lost),
//!   `sensor.resolution_m` (positions reported in whole steps of it: a coarser encoder);
//! - `start_offset.x_m`, `start_offset.y_m`, `start_offset.z_m`: the platform starts this far off
//!   the reference's first pose (at rest);
//! - `payload.mass_kg`, `payload.inertia_kg_m2` (each principal moment, about its centre),
//!   `payload.com_x_m`, `payload.com_y_m`, `payload.com_z_m` (its centre in the platform's frame):
//!   a body fixed to the plant's platform that the laws' model does not have;
//! - `actuator.FIELD` (every leg) and `actuator.leg.N.FIELD` (leg N, 1..=6, drawn apart);
//! - `gain_factor.LAW.FIELD`: that gain of that law (ftsm, ftsm_dc, asstc, pid: the gains file's
//!   tables) times the draw, its tolerance band.

use bridge::split_mix::SplitMix64;
use hexapod_plant::ActuatorSpec;
use nalgebra::Vector6;

use crate::gains::Gains;
use crate::sim::{SensorNoise, SimOptions, MAX_FEEDBACK_DELAY_CYCLES, PLANT_MASS_SCALE_RANGE};

/// A parameter's distribution; `min`/`max` cut a draw (a normal friction stays ≥ 0).
#[derive(Debug, Clone, PartialEq)]
pub enum Distribution {
    Fixed(f64),
    Uniform { lo: f64, hi: f64 },
    Normal { mean: f64, sd: f64 },
    /// exp(ln(median) + sigma · N(0, 1)).
    LogNormal { median: f64, sigma: f64 },
    Discrete(Vec<f64>),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Parameter {
    /// Its dotted name (`PARAMETERS`, `actuator.FIELD`, `actuator.leg.N.FIELD`,
    /// `gain_factor.LAW.FIELD`).
    pub name: String,
    pub distribution: Distribution,
    pub min: f64,
    pub max: f64,
}


fn number(v: &toml::Value) -> Option<f64> {
    v.as_float().or_else(|| v.as_integer().map(|i| i as f64)).filter(|x| x.is_finite())
}

fn numbers(v: &toml::Value, n: Option<usize>) -> Result<Vec<f64>, String> {
    let list = v.as_array().ok_or("must be an array of numbers")?;
    let xs: Vec<f64> = list.iter().map(number).collect::<Option<_>>().ok_or("must be an array of finite numbers")?;
    match n {
        Some(n) if xs.len() != n => Err(format!("must be {n} numbers, got {}", xs.len())),
        _ if xs.is_empty() => Err("must give at least one value".into()),
        _ => Ok(xs),
    }
}

/// One `[parameters]` entry: `{ uniform = [lo, hi] }`, `{ normal = [mean, sd] }`,
/// `{ log_normal = [median, sigma] }`, `{ discrete = [v, ...] }` or `{ fixed = v }`, with
/// optional `min` and `max`.
pub fn parameter(name: &str, value: &toml::Value) -> Result<Parameter, String> {
    let t = value.as_table().ok_or("must be a table: { uniform = [lo, hi] }, { normal = [mean, sd] }, { log_normal = [median, sigma] }, { discrete = [...] } or { fixed = v }")?;
    let bound = |key: &str, default: f64| t.get(key).map_or(Ok(default), |v| number(v).ok_or(format!("{key} must be a finite number")));
    let (min, max) = (bound("min", f64::NEG_INFINITY)?, bound("max", f64::INFINITY)?);
    if min > max {
        return Err(format!("min {min} is above max {max}"));
    }
    let kinds: Vec<&String> = t.keys().filter(|k| !["min", "max"].contains(&k.as_str())).collect();
    let [kind] = kinds[..] else { return Err(format!("must give one distribution (uniform, normal, log_normal, discrete, fixed), got {kinds:?}")) };
    let v = &t[kind];
    let distribution = match kind.as_str() {
        "fixed" => Distribution::Fixed(number(v).ok_or("fixed must be a finite number")?),
        "uniform" => match numbers(v, Some(2)).map_err(|e| format!("uniform {e}"))?[..] {
            [lo, hi] if lo <= hi => Distribution::Uniform { lo, hi },
            [lo, hi] => return Err(format!("uniform's bounds cross: {lo} > {hi}")),
            _ => unreachable!("two numbers"),
        },
        "normal" => match numbers(v, Some(2)).map_err(|e| format!("normal {e}"))?[..] {
            [mean, sd] if sd >= 0.0 => Distribution::Normal { mean, sd },
            [_, sd] => return Err(format!("normal's standard deviation {sd} must be >= 0")),
            _ => unreachable!("two numbers"),
        },
        "log_normal" => match numbers(v, Some(2)).map_err(|e| format!("log_normal {e}"))?[..] {
            [median, sigma] if median > 0.0 && sigma >= 0.0 => Distribution::LogNormal { median, sigma },
            [median, sigma] => return Err(format!("log_normal needs a median > 0 and a sigma >= 0, got {median} and {sigma}")),
            _ => unreachable!("two numbers"),
        },
        "discrete" => Distribution::Discrete(numbers(v, None).map_err(|e| format!("discrete {e}"))?),
        other => return Err(format!("{other:?} is not a distribution (uniform, normal, log_normal, discrete, fixed)")),
    };
    Ok(Parameter { name: name.to_string(), distribution, min, max })
}

impl Parameter {
    /// The value of run `run`: from (seed, run, index) alone.
    pub fn draw(&self, seed: u64, run: u64, index: u64) -> f64 {
        let mut rng = SplitMix64(seed ^ run.wrapping_mul(0xD1B5_4A32_D192_ED03) ^ (index + 1).wrapping_mul(0xABC9_8388_FB8F_AC03));
        let mut gauss = || rng.next_gaussian_pair().0;
        let x = match &self.distribution {
            Distribution::Fixed(x) => *x,
            Distribution::Uniform { lo, hi } => lo + (hi - lo) * rng.next_unit(),
            Distribution::Normal { mean, sd } => mean + sd * gauss(),
            Distribution::LogNormal { median, sigma } => (median.ln() + sigma * gauss()).exp(),
            Distribution::Discrete(values) => values[((rng.next_unit() * values.len() as f64) as usize).min(values.len() - 1)],
        };
        x.clamp(self.min, self.max)
    }
}


/// The parameters besides the actuators' and the gains'.
pub const PARAMETERS: [&str; 15] = [
    "plant_mass_scale",
    "feedback_delay_cycles",
    "feedback_jitter_cycles",
    "sensor.position_noise_m",
    "sensor.resolution_m",
    "sensor.velocity_noise_m_s",
    "sensor.lost_feedback_rate",
    "start_offset.x_m",
    "start_offset.y_m",
    "start_offset.z_m",
    "payload.mass_kg",
    "payload.inertia_kg_m2",
    "payload.com_x_m",
    "payload.com_y_m",
    "payload.com_z_m",
];

const DISTRIBUTIONS: [&str; 5] = ["uniform", "normal", "log_normal", "discrete", "fixed"];

/// `[parameters]` as (dotted name, distribution table), in the order of their names: a table
/// that names a distribution is one, any other is walked into.
pub fn flatten(table: &toml::Table, prefix: &str, out: &mut Vec<(String, toml::Value)>) -> Result<(), String> {
    for (key, value) in table {
        let name = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
        match value.as_table() {
            // A known name or a distribution's keys end the walk (its table is then checked as
            // a distribution, and names what is wrong with it).
            Some(t) if check_name(&name).is_err() && !t.keys().any(|k| DISTRIBUTIONS.contains(&k.as_str()) || k == "min" || k == "max") => flatten(t, &name, out)?,
            _ => out.push((name, value.clone())),
        }
    }
    Ok(())
}

/// Whether a parameter's name is one a campaign may draw, else why not.
pub fn check_name(name: &str) -> Result<(), String> {
    let parts: Vec<&str> = name.split('.').collect();
    let known = match parts[..] {
        ["actuator", field] => field != "leg",
        ["actuator", "leg", n, _] => matches!(n.parse::<usize>(), Ok(1..=6)),
        ["gain_factor", law, _] => ["ftsm", "ftsm_dc", "asstc", "pid"].contains(&law),
        _ => PARAMETERS.contains(&name),
    };
    match known {
        true => Ok(()),
        false => Err(format!("is not a parameter ({}, actuator.FIELD, actuator.leg.N.FIELD with N 1..6, gain_factor.LAW.FIELD with LAW ftsm, ftsm_dc, asstc or pid)", PARAMETERS.join(", "))),
    }
}

/// What one run is given: its simulation, its laws' gains, where the platform starts.
#[derive(Debug, Clone)]
pub struct RunSetup {
    pub options: SimOptions,
    pub gains: Gains,
    /// Off the reference's first pose (x, y, z in m; the angles stay).
    pub start_offset: Vector6<f64>,
}

/// A run's values (one per parameter, in `parameters`' order) resolved; an invalid draw names the
/// parameter and its value. `noise_seed` seeds the sensors' noise of this run.
pub fn resolve(parameters: &[Parameter], values: &[f64], actuator: Option<&ActuatorSpec>, gains: &Gains, noise_seed: u64) -> Result<RunSetup, String> {
    let mut options = SimOptions { sensor: SensorNoise { seed: noise_seed, ..SensorNoise::default() }, ..SimOptions::default() };
    let mut start_offset = Vector6::zeros();
    let (mut every_leg, mut legs) = (toml::Table::new(), vec![toml::Table::new(); 6]);
    let mut gain_table = toml::Table::try_from(gains).map_err(|e| e.to_string())?;
    let mut scaled_gains = Vec::new();
    for (p, &v) in parameters.iter().zip(values) {
        let name = p.name.as_str();
        let bad = |rule: &str| Err(format!("{name} {v} {rule}"));
        let non_negative = v.is_finite() && v >= 0.0;
        match name.split('.').collect::<Vec<_>>()[..] {
            ["plant_mass_scale"] if !(v > 0.0 && v.is_finite()) => return bad("must be > 0"),
            ["plant_mass_scale"] if !(PLANT_MASS_SCALE_RANGE.0..=PLANT_MASS_SCALE_RANGE.1).contains(&v) => return bad(&format!("is outside {}..={}", PLANT_MASS_SCALE_RANGE.0, PLANT_MASS_SCALE_RANGE.1)),
            ["plant_mass_scale"] => options.plant_mass_scale = v,
            ["feedback_delay_cycles"] if !(0.0..=MAX_FEEDBACK_DELAY_CYCLES as f64).contains(&v) => return bad(&format!("is outside 0..={MAX_FEEDBACK_DELAY_CYCLES}")),
            ["feedback_delay_cycles"] => options.feedback_delay_cycles = v,
            ["feedback_jitter_cycles"] if !(0.0..=1.0).contains(&v) => return bad("is outside 0..=1"),
            ["feedback_jitter_cycles"] => options.feedback_jitter_cycles = v,
            ["sensor", _] if !non_negative => return bad("must be >= 0"),
            ["sensor", "position_noise_m"] => options.sensor.position_sd_m = v,
            ["sensor", "velocity_noise_m_s"] => options.sensor.velocity_sd_m_s = v,
            ["sensor", "lost_feedback_rate"] if v > 1.0 => return bad("is a share: at most 1"),
            ["sensor", "resolution_m"] => options.sensor.resolution_m = v,
            ["sensor", _] => options.sensor.lost_rate = v,
            ["start_offset", axis] if !v.is_finite() => return bad(&format!("({axis}) must be finite")),
            ["start_offset", "x_m"] => start_offset[0] = v,
            ["start_offset", "y_m"] => start_offset[1] = v,
            ["start_offset", _] => start_offset[2] = v,
            ["payload", "mass_kg" | "inertia_kg_m2"] if !non_negative => return bad("must be >= 0"),
            ["payload", "mass_kg"] => options.payload.mass_kg = v,
            ["payload", "inertia_kg_m2"] => options.payload.inertia_kg_m2 = nalgebra::Vector3::from_element(v),
            ["payload", axis] if !v.is_finite() => return bad(&format!("({axis}) must be finite")),
            ["payload", "com_x_m"] => options.payload.com_m.x = v,
            ["payload", "com_y_m"] => options.payload.com_m.y = v,
            ["payload", _] => options.payload.com_m.z = v,
            ["actuator", field] => {
                every_leg.insert(field.to_string(), toml::Value::Float(v));
            }
            ["actuator", "leg", n, field] => {
                legs[n.parse::<usize>().map_err(|e| e.to_string())? - 1].insert(field.to_string(), toml::Value::Float(v));
            }
            ["gain_factor", law, field] => {
                let gain = gain_table.get_mut(law).and_then(|t| t.get_mut(field)).ok_or_else(|| format!("{name}: the {law} gains have no {field}"))?;
                let base = gain.as_float().ok_or_else(|| format!("{name}: {law}.{field} is not a number"))?;
                *gain = toml::Value::Float(base * v);
                scaled_gains.push(format!("{name} = {v}"));
            }
            _ => return Err(format!("{name}: not a parameter")),
        }
    }
    let gains = match scaled_gains.is_empty() {
        true => *gains,
        false => Gains::from_toml_str(&toml::to_string(&gain_table).map_err(|e| e.to_string())?, "parameters.gain_factor").map_err(|e| format!("{}: the gains it gives: {e}", scaled_gains.join(", ")))?,
    };
    options.actuator = match actuator {
        None => None,
        Some(spec) => {
            let overrides: Vec<_> = (0..6)
                .map(|leg| {
                    let mut t = every_leg.clone();
                    t.extend(legs[leg].clone());
                    (leg, "parameters.actuator".to_string(), t)
                })
                .filter(|(_, _, t)| !t.is_empty())
                .collect();
            spec.resolve(&overrides).map_err(|e| e.to_string())?
        }
    };
    Ok(RunSetup { options, gains, start_offset })
}

#[cfg(test)]
#[path = "campaign_draw_tests.rs"]
mod tests;
