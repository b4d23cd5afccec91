//! `controller sweep`: the offline closed loop over a grid of laws × feedback delays × plant
//! model errors, one simulation per grid point, in parallel on all cores (rayon). Each point is
//! the same run `controller sim` does; the grid's rows go out as a table, CSV and a plot.

use std::path::Path;

use bridge::plot::{write_figure, Figure, Line, Panel};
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
}

impl Default for Scenario {
    fn default() -> Scenario {
        Scenario { duration_s: 6.0, period_s: 1e-3, after_s: 1.0 }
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
    let options = SimOptions { feedback_delay_cycles: point.delay_cycles, plant_mass_scale: point.plant_mass_scale, ..SimOptions::default() };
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

/// The columns of a result row: mean force step (N), max joint, sync and pose-position error.
fn summary(r: &PointResult) -> (f64, f64, f64, f64) {
    let m = &r.metrics;
    let pose_position = m.max_abs_pose_error[..3].iter().copied().fold(0.0, f64::max);
    (m.mean_abs_force_step_n, largest(&m.max_abs_joint_error_m), largest(&m.max_abs_sync_error), pose_position)
}

pub const CSV_HEADER: &str = "law,delay_cycles,plant_mass_scale,mean_abs_force_step_n,max_joint_error_m,max_sync_error,max_position_error_m,max_force_n,completed,ended_at_s,stop_reason";

/// One CSV row per point (a HyperQueue task writes one such row; `merge` is concatenation).
pub fn csv_row(r: &PointResult) -> String {
    let (step, joint, sync, position) = summary(r);
    let reason = r.stopped.as_deref().unwrap_or("").replace('"', "'");
    format!(
        "{},{},{},{step:.6},{joint:.6e},{sync:.6e},{position:.6e},{:.1},{},{:.3},\"{reason}\"",
        r.point.law.name(),
        r.point.delay_cycles,
        r.point.plant_mass_scale,
        largest(&r.metrics.max_abs_force_n),
        r.stopped.is_none(),
        r.ended_at_s
    )
}

pub fn csv(results: &[PointResult]) -> String {
    let mut out = String::from(CSV_HEADER);
    out.push('\n');
    for r in results {
        out.push_str(&csv_row(r));
        out.push('\n');
    }
    out
}

/// The text table: one row per point.
pub fn table(results: &[PointResult]) -> String {
    let mut out = format!("{:<8} {:>6} {:>5} {:>14} {:>12} {:>10} {:>10}  {}\n", "law", "delay", "mass", "force step N", "joint mm", "sync e-3", "pos mm", "run");
    for r in results {
        let (step, joint, sync, position) = summary(r);
        let run = match &r.stopped {
            None => "completed".to_string(),
            Some(why) => format!("stopped at {:.3} s: {why}", r.ended_at_s),
        };
        out.push_str(&format!(
            "{:<8} {:>6} {:>5} {:>14.1} {:>12.3} {:>10.3} {:>10.3}  {run}\n",
            r.point.law.name(),
            r.point.delay_cycles,
            r.point.plant_mass_scale,
            step,
            joint * 1e3,
            sync * 1e3,
            position * 1e3
        ));
    }
    out
}

/// sweep.svg/.png: mean force step and max joint error against delay, one line per law, one
/// column per plant mass scale (log scale: chatter spans two decades).
pub fn write_plot(dir: &Path, results: &[PointResult]) -> Result<(), bridge::plot::PlotError> {
    let mut scales: Vec<f64> = Vec::new();
    let mut laws: Vec<LawKind> = Vec::new();
    for r in results {
        if !scales.contains(&r.point.plant_mass_scale) {
            scales.push(r.point.plant_mass_scale);
        }
        if !laws.contains(&r.point.law) {
            laws.push(r.point.law);
        }
    }
    let panel = |title: String, scale: f64, value: &dyn Fn(&PointResult) -> f64| Panel {
        title,
        lines: laws
            .iter()
            .map(|law| {
                let mut points: Vec<(f64, f64)> = results
                    .iter()
                    .filter(|r| r.point.law == *law && r.point.plant_mass_scale == scale && r.stopped.is_none())
                    .map(|r| (r.point.delay_cycles, value(r)))
                    .collect();
                points.sort_by(|a, b| a.0.total_cmp(&b.0));
                Line { label: law.name(), points }
            })
            .collect(),
    };
    let mut panels: Vec<Panel> = scales.iter().map(|&s| panel(format!("mean force step (N), plant mass x{s}"), s, &|r| summary(r).0)).collect();
    panels.extend(scales.iter().map(|&s| panel(format!("max joint error (mm), plant mass x{s}"), s, &|r| summary(r).1 * 1e3)));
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
