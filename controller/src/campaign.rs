//! `controller campaign`: the offline closed loop over an uncertain plant, many runs, each with
//! its own draw of the parameters a campaign file names. A run's draw comes from (seed, run
//! index, parameter) alone, so any run replays exactly (`controller sim --campaign DIR --run K`)
//! and the runs may go to any core in any order.
//!
//! ```toml
//! laws = ["ftsm", "asstc"]
//! duration_s = 6.0
//! runs = 200
//! seed = 1
//! actuator = "ballscrew-servo"      # the actuator the actuator.* parameters change (optional)
//! [parameters]
//! plant_mass_scale = { uniform = [0.8, 1.2] }
//! feedback_delay_cycles = { discrete = [0.0, 0.5, 1.0] }
//! actuator.coulomb_n = { normal = [150.0, 30.0], min = 0.0 }
//! actuator.screw_stiffness_n_per_m = { log_normal = [1.34e8, 0.2] }
//! [tolerance]                        # a run is inside when it ran to the end and each is at most
//! max_joint_error_m = 0.005          # its bound (report.html's fraction; optional)
//! ```

use std::collections::BTreeMap;

use bridge::Rig;
use hexapod_plant::ActuatorSpec;
use serde::Deserialize;

use crate::cycle::ControlCycle;
use crate::gains::Gains;
use crate::laws::{Law, LawKind};
pub use crate::campaign_draw::{Distribution, Parameter, RunSetup};
use crate::campaign_draw;
use crate::sim;
use hexapod_plant::dynamics::PlantState;
use crate::sweep::Headline;
use crate::trajectory::PaperTrajectory;

#[derive(Debug, Clone, PartialEq)]
pub struct Campaign {
    pub laws: Vec<LawKind>,
    pub duration_s: f64,
    pub runs: u64,
    pub seed: u64,
    pub actuator: Option<ActuatorSpec>,
    pub parameters: Vec<Parameter>,
    /// The bounds a run must keep to count as inside the tolerance (and run to the end).
    pub tolerance: Vec<(Metric, f64)>,
}

/// A run's figures, as runs.csv names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Metric {
    JointError,
    SyncError,
    PositionError,
    ForceStep,
    PeakForce,
    TimeAtForceLimit,
}

impl Metric {
    pub const ALL: [Metric; 6] = [Metric::JointError, Metric::SyncError, Metric::PositionError, Metric::ForceStep, Metric::PeakForce, Metric::TimeAtForceLimit];

    /// The column of runs.csv (and the key of a `[tolerance]` bound).
    pub fn name(self) -> &'static str {
        match self {
            Metric::JointError => "max_joint_error_m",
            Metric::SyncError => "max_sync_error",
            Metric::PositionError => "max_position_error_m",
            Metric::ForceStep => "mean_abs_force_step_n",
            Metric::PeakForce => "max_force_n",
            Metric::TimeAtForceLimit => "time_at_force_limit_s",
        }
    }

    pub fn parse(name: &str) -> Option<Metric> {
        Metric::ALL.into_iter().find(|m| m.name() == name)
    }

    pub fn of(self, row: &CampaignRow) -> f64 {
        match self {
            Metric::JointError => row.max_joint_error_m,
            Metric::SyncError => row.max_sync_error,
            Metric::PositionError => row.max_position_error_m,
            Metric::ForceStep => row.mean_abs_force_step_n,
            Metric::PeakForce => row.max_force_n,
            Metric::TimeAtForceLimit => row.time_at_force_limit_s,
        }
    }
}

/// `[tolerance]` entries (or `--tolerance NAME=BOUND`): each a metric's column and a bound > 0.
pub fn tolerance_bounds<'a>(entries: impl IntoIterator<Item = (&'a str, f64)>, field: &str) -> Result<Vec<(Metric, f64)>, String> {
    let mut bounds: Vec<(Metric, f64)> = Vec::new();
    for (name, bound) in entries {
        let names = Metric::ALL.map(Metric::name).join(", ");
        let m = Metric::parse(name).ok_or_else(|| format!("{field}.{name}: is not a metric ({names})"))?;
        if !(bound.is_finite() && bound > 0.0) {
            return Err(format!("{field}.{name}: the bound must be a finite number > 0, got {bound}"));
        }
        bounds.retain(|(other, _)| *other != m);
        bounds.push((m, bound));
    }
    bounds.sort_by_key(|(m, _)| *m);
    Ok(bounds)
}

impl CampaignRow {
    /// Ran to the end and kept every bound.
    pub fn inside(&self, tolerance: &[(Metric, f64)]) -> bool {
        self.stop_reason.is_empty() && tolerance.iter().all(|(m, bound)| m.of(self) <= *bound)
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CampaignFile {
    laws: Vec<String>,
    #[serde(default = "six_seconds")]
    duration_s: f64,
    #[serde(default = "one_run")]
    runs: u64,
    #[serde(default)]
    seed: u64,
    actuator: Option<String>,
    #[serde(default)]
    parameters: toml::Table,
    #[serde(default)]
    tolerance: BTreeMap<String, f64>,
}

fn six_seconds() -> f64 {
    6.0
}

fn one_run() -> u64 {
    1
}


impl Campaign {
    /// Parses and checks a campaign file, every run's draw included: nothing runs on a file
    /// with an error, which names the file and the field (or the run whose draw is invalid).
    pub fn from_toml_str(text: &str, file: &str) -> Result<Campaign, String> {
        let f: CampaignFile = toml::from_str(text).map_err(|e| format!("{file}: {e}"))?;
        let bad = |field: &str, reason: String| format!("{file}: {field}: {reason}");
        if f.laws.is_empty() {
            return Err(bad("laws", "names no law".into()));
        }
        let laws = f.laws.iter().enumerate().map(|(k, l)| LawKind::parse(l).map_err(|e| bad(&format!("laws[{k}]"), e.to_string()))).collect::<Result<Vec<_>, _>>()?;
        if !(f.duration_s.is_finite() && f.duration_s > 0.0) {
            return Err(bad("duration_s", format!("must be a finite number > 0, got {}", f.duration_s)));
        }
        if f.runs == 0 {
            return Err(bad("runs", "must be at least 1".into()));
        }
        let actuator = f.actuator.as_deref().map(ActuatorSpec::load).transpose().map_err(|e| bad("actuator", e.to_string()))?;
        let mut entries = Vec::new();
        campaign_draw::flatten(&f.parameters, "", &mut entries).map_err(|e| bad("parameters", e))?;
        entries.sort_by(|a, b| a.0.cmp(&b.0));
        let mut parameters = Vec::new();
        for (name, value) in &entries {
            let field = format!("parameters.{name}");
            campaign_draw::check_name(name).map_err(|e| bad(&field, e))?;
            parameters.push(campaign_draw::parameter(name, value).map_err(|e| bad(&field, e))?);
        }
        if actuator.is_none() && parameters.iter().any(|p| p.name.starts_with("actuator.")) {
            return Err(bad("actuator", "is missing: the actuator.* parameters change an actuator the file must name".into()));
        }
        let tolerance = tolerance_bounds(f.tolerance.iter().map(|(k, v)| (k.as_str(), *v)), "tolerance").map_err(|e| format!("{file}: {e}"))?;
        let c = Campaign { laws, duration_s: f.duration_s, runs: f.runs, seed: f.seed, actuator, parameters, tolerance };
        c.check_draws(file)?;
        Ok(c)
    }

    /// The duration against the metrics' window, and every run's draw resolved before anything runs (a drawn friction below zero, a delay
    /// beyond the simulation's, an unknown actuator field are refused here).
    pub fn check_draws(&self, file: &str) -> Result<(), String> {
        if self.duration_s <= METRICS_AFTER_S {
            return Err(format!("{file}: duration_s: {} s ends before the metrics' window (t ≥ {METRICS_AFTER_S} s) opens: a run must be longer", self.duration_s));
        }
        let (rig, start) = (Rig::paper(), PaperTrajectory::new(None).pose(0.0).pose);
        for run in 0..self.runs {
            let setup = self.setup(run, &Gains::paper()).map_err(|e| format!("{file}: run {run}: {e}"))?;
            // The start the platform must reach: every leg within its stroke.
            let pose = start + setup.start_offset;
            let strokes = bridge::kinematics::inverse_kinematics(&rig, &pose).map_err(|e| format!("{file}: run {run}: start_offset: {e}"))?.strokes;
            if let Some(leg) = (0..6).find(|&i| !(rig.stroke_min_m..=rig.stroke_max_m).contains(&strokes[i])) {
                return Err(format!("{file}: run {run}: start_offset: leg {} would start at a stroke of {:.4} m, outside [{}, {}] m", leg + 1, strokes[leg], rig.stroke_min_m, rig.stroke_max_m));
            }
        }
        Ok(())
    }

    /// Run `run`'s value of each parameter, in the order of their names.
    pub fn draw(&self, run: u64) -> Vec<f64> {
        self.parameters.iter().enumerate().map(|(j, p)| p.draw(self.seed, run, j as u64)).collect()
    }

    /// Run `run`'s setup from the campaign's gains (`gains`: the laws' own, the draws' factors
    /// on them).
    pub fn setup(&self, run: u64, gains: &Gains) -> Result<RunSetup, String> {
        let noise_seed = self.seed ^ run.wrapping_mul(0x94D0_49BB_1331_11EB) ^ 0x5E45_5E45;
        campaign_draw::resolve(&self.parameters, &self.draw(run), self.actuator.as_ref(), gains, noise_seed)
    }

    pub fn cycles(&self) -> u64 {
        (self.duration_s / PERIOD_S).round() as u64
    }
}

/// The campaign's control period (the paper's 1 kHz).
pub const PERIOD_S: f64 = 1e-3;

/// The metrics judge t ≥ 1 s, as Table 3 does (the start's transient left out).
pub const METRICS_AFTER_S: f64 = 1.0;

/// One (law, run): the draw and what came of it.
#[derive(Debug, Clone, PartialEq)]
pub struct CampaignRow {
    pub run: u64,
    pub law: LawKind,
    pub values: Vec<f64>,
    pub mean_abs_force_step_n: f64,
    pub max_joint_error_m: f64,
    pub max_sync_error: f64,
    pub max_position_error_m: f64,
    pub max_force_n: f64,
    pub time_at_force_limit_s: f64,
    pub ended_at_s: f64,
    pub stop_reason: String,
}

/// Run `run` of law `law` (the reference's assumptions are checked once per law beforehand,
/// `check_laws`, and again for a run whose gains a draw changed).
pub fn run_one(c: &Campaign, rig: &Rig, gains: &Gains, law: LawKind, run: u64) -> Result<CampaignRow, String> {
    let setup = c.setup(run, gains)?;
    let mut cycle = ControlCycle::new(rig.clone(), Law::new(law, &setup.gains, rig), PaperTrajectory::new(None), PERIOD_S, METRICS_AFTER_S);
    if setup.gains != *gains {
        // Gains a band reaches that break the law's assumptions are a result, not a crash of
        // the campaign: the run is a row that never started, saying why.
        if let Err(e) = cycle.check_run(c.cycles()) {
            let h = Headline::of(&cycle.metrics);
            let nothing = CampaignRow { run, law, values: c.draw(run), mean_abs_force_step_n: h.mean_abs_force_step_n, max_joint_error_m: h.max_joint_error_m, max_sync_error: h.max_sync_error, max_position_error_m: h.max_position_error_m, max_force_n: h.max_force_n, time_at_force_limit_s: 0.0, ended_at_s: 0.0, stop_reason: String::new() };
            return Ok(CampaignRow { stop_reason: format!("not run: its drawn gains break the law's assumptions: {e}"), ..nothing });
        }
    }
    let start = PlantState::at_rest(cycle.trajectory.pose(0.0).pose + setup.start_offset);
    let (plant, stopped) = sim::run_from_to_stop(&mut cycle, setup.options, c.cycles(), start).map_err(|e| format!("run {run}, {}: {e}", law.name()))?;
    let h = Headline::of(&cycle.metrics);
    Ok(CampaignRow {
        run,
        law,
        values: c.draw(run),
        mean_abs_force_step_n: h.mean_abs_force_step_n,
        max_joint_error_m: h.max_joint_error_m,
        max_sync_error: h.max_sync_error,
        max_position_error_m: h.max_position_error_m,
        max_force_n: h.max_force_n,
        time_at_force_limit_s: plant.time_at_force_limit_s().unwrap_or(0.0),
        ended_at_s: stopped.as_ref().map_or(c.duration_s, |(t, _)| *t),
        stop_reason: stopped.map(|(_, s)| s.to_string()).unwrap_or_default(),
    })
}

/// (A1) and (A3) along the reference for every law, once: the draws change neither.
pub fn check_laws(c: &Campaign, rig: &Rig, gains: &Gains) -> Result<(), String> {
    for &law in &c.laws {
        ControlCycle::new(rig.clone(), Law::new(law, gains, rig), PaperTrajectory::new(None), PERIOD_S, METRICS_AFTER_S).check_run(c.cycles()).map_err(|e| format!("{}: {e}", law.name()))?;
    }
    Ok(())
}

/// The CSV header: the run, the law, each parameter, the metrics.
pub fn csv_header(c: &Campaign) -> Vec<String> {
    let mut h = vec!["run".to_string(), "law".to_string()];
    h.extend(c.parameters.iter().map(|p| p.name.clone()));
    h.extend(["mean_abs_force_step_n", "max_joint_error_m", "max_sync_error", "max_position_error_m", "max_force_n", "time_at_force_limit_s", "completed", "ended_at_s", "stop_reason"].map(String::from));
    h
}

impl CampaignRow {
    /// The row's fields, numbers in their shortest exact form (a replay compares equal as text).
    pub fn fields(&self) -> Vec<String> {
        let mut f = vec![self.run.to_string(), self.law.name().to_string()];
        f.extend(self.values.iter().map(|v| v.to_string()));
        f.extend([self.mean_abs_force_step_n, self.max_joint_error_m, self.max_sync_error, self.max_position_error_m, self.max_force_n, self.time_at_force_limit_s].map(|v| v.to_string()));
        f.extend([self.stop_reason.is_empty().to_string(), self.ended_at_s.to_string(), self.stop_reason.clone()]);
        f
    }
}

/// The rows as CSV text, header first.
pub fn csv(c: &Campaign, rows: &[CampaignRow]) -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    // In memory, every record as long as the header: writing cannot fail.
    w.write_record(csv_header(c)).expect("in memory");
    for r in rows {
        w.write_record(r.fields()).expect("in memory");
    }
    String::from_utf8(w.into_inner().expect("in memory")).expect("the fields are UTF-8")
}

/// The merge of a campaign run in chunks (one file per task, in any order): every (run, law)
/// of runs 0..runs exactly once, else refused naming the duplicate or the gap; the rows sorted as
/// the one-process campaign writes them (by run, the laws in the file's order), its file to the
/// byte. A task that ran twice (a worker lost, its task rerun) gives the same rows twice: a
/// duplicate equal to the first is dropped, a different one refused.
pub fn merge(c: &Campaign, texts: &[(String, String)]) -> Result<String, String> {
    let header = csv_header(c);
    let mut rows: BTreeMap<(u64, usize), (csv::StringRecord, String)> = BTreeMap::new();
    for (name, text) in texts {
        let mut reader = csv::ReaderBuilder::new().has_headers(true).from_reader(text.as_bytes());
        let found: Vec<String> = reader.headers().map_err(|e| format!("{name}: {e}"))?.iter().map(String::from).collect();
        if found != header {
            return Err(format!("{name}: the header is not this campaign's ({})", header.join(",")));
        }
        for record in reader.records() {
            let record = record.map_err(|e| format!("{name}: {e}"))?;
            let at = format!("{name}:{}", record.position().map_or(0, |p| p.line()));
            let run: u64 = record[0].parse().map_err(|e| format!("{at}: run {:?}: {e}", &record[0]))?;
            let law = c.laws.iter().position(|l| l.name() == &record[1]).ok_or_else(|| format!("{at}: law {:?} is not one of the campaign's", &record[1]))?;
            if run >= c.runs {
                return Err(format!("{at}: run {run} is beyond the campaign's {} runs", c.runs));
            }
            match rows.get(&(run, law)) {
                Some((same, _)) if *same == record => {}
                Some((_, first)) => return Err(format!("{at}: run {run} of {} again, with other results than {first}'s", &record[1])),
                None => {
                    rows.insert((run, law), (record, at));
                }
            }
        }
    }
    let expected = c.runs as usize * c.laws.len();
    if rows.len() != expected {
        let missing = (0..c.runs).flat_map(|r| (0..c.laws.len()).map(move |l| (r, l))).find(|k| !rows.contains_key(k)).expect("fewer rows than keys");
        return Err(format!("{} of {expected} rows: run {} of {} is missing (and {} more)", rows.len(), missing.0, c.laws[missing.1].name(), expected - rows.len() - 1));
    }
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(&header).map_err(|e| e.to_string())?;
    for (record, _) in rows.values() {
        w.write_record(record).map_err(|e| e.to_string())?;
    }
    String::from_utf8(w.into_inner().map_err(|e| e.to_string())?).map_err(|e| e.to_string())
}

/// runs.csv's rows read back (a merged file's too), each number exactly as written.
pub fn rows_from_csv(c: &Campaign, text: &str, name: &str) -> Result<Vec<CampaignRow>, String> {
    let mut reader = csv::ReaderBuilder::new().has_headers(true).from_reader(text.as_bytes());
    let header = csv_header(c);
    let found: Vec<String> = reader.headers().map_err(|e| format!("{name}: {e}"))?.iter().map(String::from).collect();
    if found != header {
        return Err(format!("{name}: the header is not this campaign's ({})", header.join(",")));
    }
    let p = c.parameters.len();
    let mut rows = Vec::new();
    for record in reader.records() {
        let record = record.map_err(|e| format!("{name}: {e}"))?;
        let at = format!("{name}:{}", record.position().map_or(0, |p| p.line()));
        let number = |k: usize| record[k].parse::<f64>().map_err(|e| format!("{at}: {} {:?}: {e}", header[k], &record[k]));
        let metrics = (0..6).map(|k| number(2 + p + k)).collect::<Result<Vec<f64>, String>>()?;
        rows.push(CampaignRow {
            run: record[0].parse().map_err(|e| format!("{at}: run {:?}: {e}", &record[0]))?,
            law: LawKind::parse(&record[1]).map_err(|e| format!("{at}: law: {e}"))?,
            values: (0..p).map(|k| number(2 + k)).collect::<Result<_, _>>()?,
            mean_abs_force_step_n: metrics[0],
            max_joint_error_m: metrics[1],
            max_sync_error: metrics[2],
            max_position_error_m: metrics[3],
            max_force_n: metrics[4],
            time_at_force_limit_s: metrics[5],
            ended_at_s: number(2 + p + 7)?,
            stop_reason: record[2 + p + 8].to_string(),
        });
    }
    // Every (run, law) of the campaign exactly once: the report describes this campaign.
    let mut seen = std::collections::BTreeSet::new();
    for r in &rows {
        if !c.laws.contains(&r.law) || r.run >= c.runs || !seen.insert((r.run, r.law.name())) {
            return Err(format!("{name}: run {} of {} is not this campaign's, or there twice ({} runs of {})", r.run, r.law.name(), c.runs, c.laws.iter().map(|l| l.name()).collect::<Vec<_>>().join(", ")));
        }
    }
    if seen.len() as u64 != c.runs * c.laws.len() as u64 {
        return Err(format!("{name}: {} rows for {} runs of {} laws", seen.len(), c.runs, c.laws.len()));
    }
    Ok(rows)
}

/// A run's parameter names and values side by side, for a replay's words.
pub fn describe_draw(c: &Campaign, run: u64) -> String {
    c.parameters.iter().zip(c.draw(run)).map(|(p, v)| format!("{} = {v}", p.name)).collect::<Vec<_>>().join(", ")
}

#[cfg(test)]
#[path = "campaign_tests.rs"]
mod tests;
