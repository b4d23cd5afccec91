//! A run as an MCAP recording (`--mcap FILE`): each cycle's sample on `/controller`, the run's
//! summary as metadata and as `summary.json`. Log times are the cycle's t_k on the run's clock:
//! virtual from 0 in a simulation, the controller's CLOCK_MONOTONIC in real time.

use std::collections::BTreeMap;
use std::path::Path;

use hil_report::mcap::{McapError, McapRecording};
use serde::Serialize;

use crate::cycle::CycleRecord;
use crate::summary::RunSummary;

/// The `/controller` message: one cycle as the law saw it (SI units; the feedback's own instant
/// in `t_s`).
#[derive(Serialize)]
struct ControllerMessage {
    cycle: u64,
    t_s: f64,
    q: [f64; 6],
    qd: [f64; 6],
    q_desired: [f64; 6],
    joint_error: [f64; 6],
    sync_error: [f64; 6],
    sliding: [f64; 6],
    forces: [f64; 6],
    pose_error: [f64; 6],
}

fn six(what: &str) -> serde_json::Value {
    serde_json::json!({ "type": "array", "items": { "type": "number" }, "minItems": 6, "maxItems": 6, "description": what })
}

fn controller_schema() -> serde_json::Value {
    serde_json::json!({
        "title": "hexapod.ControllerCycle",
        "type": "object",
        "properties": {
            "cycle": { "type": "integer", "description": "cycle k (t_k = k·T)" },
            "t_s": { "type": "number", "description": "the feedback's latch instant (s)" },
            "q": six("leg lengths measured (m)"),
            "qd": six("leg rates measured (m/s)"),
            "q_desired": six("leg lengths of the reference (m)"),
            "joint_error": six("q − q_desired (m)"),
            "sync_error": six("synchronisation error ε (m)"),
            "sliding": six("sliding variable s"),
            "forces": six("leg forces commanded (N)"),
            "pose_error": six("platform pose error: x, y, z (m), α, β, γ (rad)"),
        },
        "required": ["cycle", "t_s", "q", "qd", "q_desired", "joint_error", "sync_error", "sliding", "forces", "pose_error"],
    })
}

/// Writes `trace` (cycle period `period_s`, cycle 0 at `t0_ns` on the run's clock) and `summary`
/// to `path`.
pub fn write_run(path: &Path, trace: &[CycleRecord], t0_ns: u64, period_s: f64, summary: &RunSummary) -> Result<(), McapError> {
    let mut rec = McapRecording::create(path)?;
    let controller = rec.json_topic("/controller", "hexapod.ControllerCycle", &controller_schema())?;
    let array = |v: &nalgebra::Vector6<f64>| -> [f64; 6] { (*v).into() };
    for r in trace {
        let message = ControllerMessage {
            cycle: r.cycle,
            t_s: r.t,
            q: array(&r.q),
            qd: array(&r.qd),
            q_desired: array(&r.q_desired),
            joint_error: array(&r.joint_error),
            sync_error: array(&r.sync_error),
            sliding: array(&r.sliding),
            forces: array(&r.forces),
            pose_error: array(&r.pose_error),
        };
        rec.write(controller, t0_ns + log_time_ns(r.cycle, period_s), &message)?;
    }
    let end_ns = t0_ns + trace.last().map_or(0, |r| log_time_ns(r.cycle, period_s));
    let mut run = BTreeMap::new();
    run.insert("law".to_string(), summary.law.clone());
    run.insert("cycles".to_string(), summary.cycles.to_string());
    run.insert("rate_hz".to_string(), summary.rate_hz.to_string());
    if let Some(step) = summary.tracking.mean_abs_force_step_n {
        run.insert("mean_abs_force_step_n".to_string(), step.to_string());
    }
    rec.metadata("run", run)?;
    rec.attach_json("summary.json", end_ns, summary)?;
    rec.finish()
}

/// t_k of cycle k (ns).
fn log_time_ns(cycle: u64, period_s: f64) -> u64 {
    (cycle as f64 * period_s * 1e9).round() as u64
}
