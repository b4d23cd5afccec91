//! `controller sweep`: the offline closed loop over a grid of laws × feedback delays × plant
//! model errors, one simulation per grid point, in parallel on all cores (rayon). Each point is
//! the same run `controller sim` does; the grid's rows go out as a table, CSV and a plot.

use std::path::Path;

use hil_report::plot::{write_figure, Figure, Line, Panel};
use bridge::Rig;
use rayon::prelude::*;

use crate::cycle::{ControlCycle, TrackingMetrics};
use crate::gains::Gains;
use crate::laws::{Law, LawKind};
use crate::sim::{self, SimOptions};
use crate::trajectory::PaperTrajectory;

/// One grid point: which law, how old its feedback, how far the plant is from the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridPoint {
    pub law: LawKind,
    pub delay_cycles: f64,
    /// The plant's masses and inertias over the rig file's (the laws keep the rig's).
    pub plant_mass_scale: f64,
}

/// The scenario every point runs (the paper's section 4 by default).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scenario {
    pub duration_s: f64,
    pub period_s: f64,
    /// Table 3 maxima over t ≥ this.
    pub after_s: f64,
    /// An actuator behind each drive (None: ideal).
    pub actuator: Option<hexapod_plant::LegActuators>,
}

impl Default for Scenario {
    fn default() -> Scenario {
        Scenario { duration_s: 6.0, period_s: 1e-3, after_s: 1.0, actuator: None }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct PointResult {
    pub point: GridPoint,
    pub metrics: TrackingMetrics,
    /// Why the run ended early (a law driven unstable by the delay), or None.
    pub stopped: Option<String>,
    /// Simulated time reached (s).
    pub ended_at_s: f64,
}

/// Every combination, law-major.
pub fn grid(laws: &[LawKind], delays: &[f64], mass_scales: &[f64]) -> Vec<GridPoint> {
    let mut points = Vec::with_capacity(laws.len() * delays.len() * mass_scales.len());
    for &law in laws {
        for &plant_mass_scale in mass_scales {
            for &delay_cycles in delays {
                points.push(GridPoint { law, delay_cycles, plant_mass_scale });
            }
        }
    }
    points
}

/// One point's run (the same as `controller sim --law L --feedback-delay-cycles D
/// --plant-mass-scale S`). A point the inputs exclude (a delay out of range) is an error; a
/// run that goes unstable is a result.
pub fn run_point(rig: &Rig, gains: &Gains, scenario: &Scenario, point: &GridPoint) -> Result<PointResult, String> {
    let cycles = (scenario.duration_s / scenario.period_s).round() as u64;
    let mut cycle = ControlCycle::new(rig.clone(), Law::new(point.law, gains, rig), PaperTrajectory::new(None), scenario.period_s, scenario.after_s);
    cycle.check_run(cycles).map_err(|e| e.to_string())?;
    let options = SimOptions { feedback_delay_cycles: point.delay_cycles, plant_mass_scale: point.plant_mass_scale, actuator: scenario.actuator, ..SimOptions::default() };
    let (stopped, ended_at_s) = match sim::run(&mut cycle, options, cycles) {
        Ok(_) => (None, scenario.duration_s),
        Err(sim::SimError::Stopped { t_s, stop }) => (Some(stop.to_string()), t_s),
        Err(e) => return Err(format!("{} at delay {} and mass {}: {e}", point.law.name(), point.delay_cycles, point.plant_mass_scale)),
    };
    Ok(PointResult { point: *point, metrics: cycle.metrics, stopped, ended_at_s })
}

/// Runs every point on rayon's pool (all cores unless `jobs` limits it); results in grid order.
pub fn run_grid(rig: &Rig, gains: &Gains, scenario: &Scenario, points: &[GridPoint], jobs: Option<usize>) -> Result<Vec<PointResult>, String> {
    let work = || points.par_iter().map(|p| run_point(rig, gains, scenario, p)).collect::<Result<Vec<_>, _>>();
    match jobs {
        Some(n) => rayon::ThreadPoolBuilder::new().num_threads(n).build().map_err(|e| format!("--jobs: {e}"))?.install(work),
        None => work(),
    }
}

fn largest(v: &[f64; 6]) -> f64 {
    v.iter().copied().fold(0.0, |m, x| if x.is_nan() || x > m { x } else { m })
}

/// A run's figures as a sweep's or a campaign's row has them: the largest over the legs (a NaN,
/// a run driven unstable, wins), the position error over x, y, z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Headline {
    pub mean_abs_force_step_n: f64,
    pub max_joint_error_m: f64,
    pub max_sync_error: f64,
    pub max_position_error_m: f64,
    pub max_force_n: f64,
}

impl Headline {
    pub fn of(m: &TrackingMetrics) -> Headline {
        Headline {
            mean_abs_force_step_n: m.mean_abs_force_step_n,
            max_joint_error_m: largest(&m.max_abs_joint_error_m),
            max_sync_error: largest(&m.max_abs_sync_error),
            max_position_error_m: m.max_abs_pose_error[..3].iter().copied().fold(0.0, f64::max),
            max_force_n: largest(&m.max_abs_force_n),
        }
    }
}

pub const CSV_HEADER: &str = "law,delay_cycles,plant_mass_scale,mean_abs_force_step_n,max_joint_error_m,max_sync_error,max_position_error_m,max_force_n,completed,ended_at_s,stop_reason";

/// One grid point's outcome as the CSV carries it: what a task of a distributed sweep writes,
/// and all that the merge step needs for the table and the plot.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepRow {
    pub law: LawKind,
    pub delay_cycles: f64,
    pub plant_mass_scale: f64,
    pub mean_abs_force_step_n: f64,
    pub max_joint_error_m: f64,
    pub max_sync_error: f64,
    pub max_position_error_m: f64,
    pub max_force_n: f64,
    pub completed: bool,
    pub ended_at_s: f64,
    pub stop_reason: String,
}

impl From<&PointResult> for SweepRow {
    fn from(r: &PointResult) -> SweepRow {
        let h = Headline::of(&r.metrics);
        SweepRow {
            law: r.point.law,
            delay_cycles: r.point.delay_cycles,
            plant_mass_scale: r.point.plant_mass_scale,
            mean_abs_force_step_n: h.mean_abs_force_step_n,
            max_joint_error_m: h.max_joint_error_m,
            max_sync_error: h.max_sync_error,
            max_position_error_m: h.max_position_error_m,
            max_force_n: h.max_force_n,
            completed: r.stopped.is_none(),
            ended_at_s: r.ended_at_s,
            stop_reason: r.stopped.clone().unwrap_or_default(),
        }
    }
}

impl SweepRow {
    /// The row's CSV fields, in `CSV_HEADER` order (numbers at the precision the CSV keeps).
    fn fields(&self) -> [String; 11] {
        [
            self.law.name().to_string(),
            self.delay_cycles.to_string(),
            self.plant_mass_scale.to_string(),
            format!("{:.6}", self.mean_abs_force_step_n),
            format!("{:.6e}", self.max_joint_error_m),
            format!("{:.6e}", self.max_sync_error),
            format!("{:.6e}", self.max_position_error_m),
            format!("{:.1}", self.max_force_n),
            self.completed.to_string(),
            format!("{:.3}", self.ended_at_s),
            self.stop_reason.clone(),
        ]
    }

    /// A row from its CSV record; the error names the column.
    fn from_record(r: &csv::StringRecord) -> Result<SweepRow, String> {
        if r.len() != 11 {
            return Err(format!("{} columns, expected 11 ({CSV_HEADER})", r.len()));
        }
        let num = |i: usize, name: &str| r[i].parse::<f64>().map_err(|e| format!("{name}: {:?}: {e}", &r[i]));
        Ok(SweepRow {
            law: LawKind::parse(&r[0]).map_err(|e| format!("law: {e}"))?,
            delay_cycles: num(1, "delay_cycles")?,
            plant_mass_scale: num(2, "plant_mass_scale")?,
            mean_abs_force_step_n: num(3, "mean_abs_force_step_n")?,
            max_joint_error_m: num(4, "max_joint_error_m")?,
            max_sync_error: num(5, "max_sync_error")?,
            max_position_error_m: num(6, "max_position_error_m")?,
            max_force_n: num(7, "max_force_n")?,
            completed: r[8].parse().map_err(|e| format!("completed: {:?}: {e}", &r[8]))?,
            ended_at_s: num(9, "ended_at_s")?,
            stop_reason: r[10].to_string(),
        })
    }
}

/// The rows as CSV, header first (quoted where a field needs it: a stop reason keeps its
/// commas and quotes).
pub fn csv(rows: &[SweepRow]) -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    // Writing to memory fails only on a record of the wrong length, which `fields` rules out.
    w.write_record(CSV_HEADER.split(',')).expect("in memory");
    for r in rows {
        w.write_record(r.fields()).expect("in memory");
    }
    String::from_utf8(w.into_inner().expect("in memory")).expect("the fields are UTF-8")
}

/// The rows of sweep CSV files (each with or without the header), in the order given: the
/// merge step of a sweep run as one task per grid point. Errors name file, line and column.
pub fn merge(texts: &[(String, String)]) -> Result<Vec<SweepRow>, String> {
    let mut rows = Vec::new();
    let header = csv::StringRecord::from(CSV_HEADER.split(',').collect::<Vec<_>>());
    for (name, text) in texts {
        let mut reader = csv::ReaderBuilder::new().has_headers(false).flexible(true).from_reader(text.as_bytes());
        for record in reader.records() {
            let record = record.map_err(|e| format!("{name}: {e}"))?;
            let line = record.position().map_or(0, |p| p.line());
            if record == header || record.iter().all(|f| f.trim().is_empty()) {
                continue;
            }
            rows.push(SweepRow::from_record(&record).map_err(|e| format!("{name}:{line}: {e}"))?);
        }
    }
    Ok(rows)
}

pub fn table(rows: &[SweepRow]) -> String {
    let mut out = format!("{:<8} {:>6} {:>5} {:>14} {:>12} {:>10} {:>10}  {}\n", "law", "delay", "mass", "force step N", "joint mm", "sync e-3", "pos mm", "run");
    for r in rows {
        let run = if r.completed { "completed".to_string() } else { format!("stopped at {:.3} s: {}", r.ended_at_s, r.stop_reason) };
        out.push_str(&format!(
            "{:<8} {:>6} {:>5} {:>14.1} {:>12.3} {:>10.3} {:>10.3}  {run}\n",
            r.law.name(),
            r.delay_cycles,
            r.plant_mass_scale,
            r.mean_abs_force_step_n,
            r.max_joint_error_m * 1e3,
            r.max_sync_error * 1e3,
            r.max_position_error_m * 1e3
        ));
    }
    out
}

/// sweep.svg/.png: mean force step and max joint error against delay, one line per law, one
/// column per plant mass scale (log scale: chatter spans two decades).
pub fn write_plot(dir: &Path, results: &[SweepRow]) -> Result<(), hil_report::plot::PlotError> {
    let mut scales: Vec<f64> = Vec::new();
    let mut laws: Vec<LawKind> = Vec::new();
    for r in results {
        if !scales.contains(&r.plant_mass_scale) {
            scales.push(r.plant_mass_scale);
        }
        if !laws.contains(&r.law) {
            laws.push(r.law);
        }
    }
    let panel = |title: String, scale: f64, value: &dyn Fn(&SweepRow) -> f64| Panel {
        title,
        lines: laws
            .iter()
            .map(|law| {
                let mut points: Vec<(f64, f64)> = results
                    .iter()
                    .filter(|r| r.law == *law && r.plant_mass_scale == scale && r.completed)
                    .map(|r| (r.delay_cycles, value(r)))
                    .collect();
                points.sort_by(|a, b| a.0.total_cmp(&b.0));
                Line { label: law.name(), points }
            })
            .collect(),
    };
    let mut panels: Vec<Panel> = scales.iter().map(|&s| panel(format!("mean force step (N), plant mass x{s}"), s, &|r| r.mean_abs_force_step_n)).collect();
    panels.extend(scales.iter().map(|&s| panel(format!("max joint error (mm), plant mass x{s}"), s, &|r| r.max_joint_error_m * 1e3)));
    let fig = Figure {
        title: "Chatter and accuracy against feedback delay (runs that went unstable are left out)".into(),
        x_label: "feedback delay (periods)".into(),
        y_label: String::new(),
        panels,
        columns: scales.len().max(1),
        log_x: false,
        log_y: true,
    };
    write_figure(dir, "sweep", &fig)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(law: LawKind, delay: f64, stop: &str) -> SweepRow {
        SweepRow { law, delay_cycles: delay, plant_mass_scale: 0.8, mean_abs_force_step_n: 181.25, max_joint_error_m: 2.38e-3, max_sync_error: 4.1e-3, max_position_error_m: 1.2e-3, max_force_n: 3612.5, completed: stop.is_empty(), ended_at_s: 6.0, stop_reason: stop.into() }
    }

    #[test]
    fn rows_round_trip_through_the_csv_and_merge_in_the_order_given() {
        // A stop reason with a comma, quotes and a newline survives the CSV as it is.
        let reason = "node 3: EMCY 0x8611, \"following error\"\n(register 0x81)";
        let rows = vec![row(LawKind::Ftsm, 0.0, ""), row(LawKind::FtsmDc, 1.5, reason)];
        let text = csv(&rows);
        let body: Vec<&str> = text.splitn(3, '\n').collect();
        let halves = [("a.csv".to_string(), format!("{}\n{}\n", body[0], body[1])), ("b.csv".to_string(), body[2].to_string())];
        let merged = merge(&halves).unwrap();
        assert_eq!(csv(&merged), text);
        assert_eq!(merged[1].stop_reason, reason);
        assert_eq!(merged, rows);
    }

    #[test]
    fn a_bad_row_is_named_by_file_line_and_column() {
        let e = merge(&[("rows/7.csv".into(), "ftsm,0,1,x,1e-3,1e-3,1e-3,10.0,true,6.000,".into())]).unwrap_err();
        assert!(e.starts_with("rows/7.csv:1: mean_abs_force_step_n"), "{e}");
        let e = merge(&[("r.csv".into(), "ftsm,0,1\n".into())]).unwrap_err();
        assert!(e.contains("r.csv:1") && e.contains("stop_reason"), "{e}");
        let e = merge(&[("r.csv".into(), "nope,0,1,1,1,1,1,1,true,6,".into())]).unwrap_err();
        assert!(e.contains("law"), "{e}");
    }
}
