//! The pictures a control engineer looks at after a run: errors and forces over time.

use hil_report::plot::{write_figure, Figure, Line, Panel};
use nalgebra::Vector6;
use std::path::Path;

use crate::cycle::CycleRecord;
use crate::laws::LawKind;

type Extract = fn(&CycleRecord) -> Vector6<f64>;

fn figure<'a>(
    title: &str,
    y_label: &str,
    channel: &dyn Fn(usize) -> String,
    runs: &'a [(LawKind, Vec<CycleRecord>)],
    extract: Extract,
    scale: f64,
) -> Figure<'a> {
    let panels = (0..6)
        .map(|i| Panel {
            title: channel(i),
            lines: runs
                .iter()
                .map(|(law, trace)| Line {
                    label: law.name(),
                    points: trace.iter().map(|r| (r.t, extract(r)[i] * scale)).collect(),
                })
                .collect(),
        })
        .collect();
    Figure { title: title.into(), x_label: "t (s)".into(), y_label: y_label.into(), panels, columns: 3, log_x: false, log_y: false }
}

/// joint_errors, sync_errors, pose_errors, forces (.svg and .png), one panel per leg or axis,
/// one line per law.
pub fn write_run_plots(dir: &Path, runs: &[(LawKind, Vec<CycleRecord>)]) -> Result<(), hil_report::plot::PlotError> {
    let leg = |i: usize| format!("leg {}", i + 1);
    let axis = |i: usize| ["X (mm)", "Y (mm)", "Z (mm)", "alpha (mrad)", "beta (mrad)", "gamma (mrad)"][i].to_string();
    let eps = |i: usize| format!("epsilon {}", i + 1);
    write_figure(dir, "joint_errors", &figure("Joint errors e = q - q_d", "mm", &leg, runs, |r| r.joint_error, 1e3))?;
    write_figure(dir, "sync_errors", &figure("Synchronisation errors (eq. 8)", "x 1e-3", &eps, runs, |r| r.sync_error, 1e3))?;
    write_figure(dir, "pose_errors", &figure("Pose errors, FK of measured strokes", "mm / mrad", &axis, runs, |r| r.pose_error, 1e3))?;
    write_figure(dir, "forces", &figure("Leg forces", "kN", &leg, runs, |r| r.forces, 1e-3))?;
    Ok(())
}
