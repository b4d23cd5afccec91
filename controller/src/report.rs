//! The paper's Table 3 and a side-by-side text table of a run's maxima.

use serde_json::{json, Value};

use crate::cycle::TrackingMetrics;

/// Table 3 of the paper: max |error| for t >= 1 s. Rows: X, Y, Z (m), α, β, γ (rad), joints 1–6 (m), ε1–ε6.
pub const PAPER_TABLE_3: [(&str, [f64; 18]); 3] = [
    ("ftsm", [0.0014, 0.0015, 0.0037, 0.0004, 0.0005, 0.0001, 0.0027, 0.0027, 0.0030, 0.0029, 0.0035, 0.0033, 0.0061, 0.0044, 0.0036, 0.0039, 0.0029, 0.0044]),
    ("asstc", [0.0033, 0.0031, 0.0088, 0.0010, 0.0006, 0.0001, 0.0060, 0.0063, 0.0069, 0.0064, 0.0078, 0.0079, 0.0029, 0.0051, 0.0028, 0.0038, 0.0022, 0.0051]),
    ("pid", [0.0074, 0.0076, 0.0095, 0.0014, 0.0014, 0.0001, 0.0073, 0.0072, 0.0075, 0.0077, 0.0072, 0.0072, 0.0069, 0.0099, 0.0054, 0.0118, 0.0049, 0.0139]),
];

pub const ROW_NAMES: [&str; 18] = [
    "X (m)", "Y (m)", "Z (m)", "alpha (rad)", "beta (rad)", "gamma (rad)",
    "joint 1 (m)", "joint 2 (m)", "joint 3 (m)", "joint 4 (m)", "joint 5 (m)", "joint 6 (m)",
    "eps 1", "eps 2", "eps 3", "eps 4", "eps 5", "eps 6",
];

/// The 18 Table 3 rows of one run's JSON summary.
pub fn rows_of(summary: &Value) -> Option<[f64; 18]> {
    let get = |key: &str| -> Option<Vec<f64>> { summary.get(key)?.as_array()?.iter().map(|v| v.as_f64()).collect() };
    let pose = get("max_abs_pose_error")?;
    let joints = get("max_abs_joint_error_m")?;
    let sync = get("max_abs_sync_error")?;
    let mut out = [0.0; 18];
    for i in 0..6 {
        out[i] = *pose.get(i)?;
        out[6 + i] = *joints.get(i)?;
        out[12 + i] = *sync.get(i)?;
    }
    Some(out)
}

pub fn paper_rows(law: &str) -> Option<[f64; 18]> {
    PAPER_TABLE_3.iter().find(|(l, _)| *l == law).map(|(_, r)| *r)
}

/// "ours | paper" columns for each law in `summaries`.
pub fn table3(summaries: &[Value]) -> String {
    let mut out = String::new();
    // A run that ended before `after_s` has no maxima: it says so instead of printing zeros.
    let laws: Vec<(String, Option<[f64; 18]>)> = summaries
        .iter()
        .filter_map(|s| {
            let empty = s.get("samples_after").and_then(Value::as_u64) == Some(0);
            Some((s.get("law")?.as_str()?.to_string(), if empty { None } else { Some(rows_of(s)?) }))
        })
        .collect();
    let after = summaries.first().and_then(|s| s.get("after_s")).and_then(Value::as_f64).unwrap_or(1.0);
    out.push_str(&format!("Max |error| for t >= {after} s (Table 3 analogue: this run | paper)\n"));
    out.push_str(&format!("{:<14}", "quantity"));
    for (law, _) in &laws {
        out.push_str(&format!("{:>22}", format!("{law} | paper")));
    }
    out.push('\n');
    for (law, ours) in &laws {
        if ours.is_none() {
            let ended = summaries.iter().find(|s| s.get("law").and_then(Value::as_str) == Some(law.as_str())).and_then(|s| s.get("ended_at_s")).and_then(Value::as_f64);
            match ended {
                Some(t) => out.push_str(&format!("{law}: no data for t >= {after} s: the run ended at {t:.2} s\n")),
                None => out.push_str(&format!("{law}: no data: the run ended before t = {after} s\n")),
            }
        }
    }
    for (row, name) in ROW_NAMES.iter().enumerate() {
        out.push_str(&format!("{name:<14}"));
        for (law, ours) in &laws {
            let paper = paper_rows(law).map(|p| format!("{:.4}", p[row])).unwrap_or_else(|| "-".into());
            let ours = ours.map_or_else(|| "no data".to_string(), |o| format!("{:.4}", o[row]));
            out.push_str(&format!("{:>22}", format!("{ours} | {paper}")));
        }
        out.push('\n');
    }
    out
}

/// The Table 3 metrics of a run, as `controller sim --json` and `controller run --json` print them.
pub fn metrics_json(law: &str, duration_s: f64, rate_hz: f64, cycles: u64, m: &TrackingMetrics) -> Value {
    // A run that ended before the Table 3 window has no maxima: null, not zeros.
    let measured = |v: Value| if m.samples > 0 { v } else { Value::Null };
    json!({
        "law": law,
        "duration_s": duration_s,
        "rate_hz": rate_hz,
        "cycles": cycles,
        "ended_at_s": cycles as f64 / rate_hz,
        "after_s": m.after_s,
        "max_abs_joint_error_m": measured(json!(m.max_abs_joint_error_m)),
        "max_abs_sync_error": measured(json!(m.max_abs_sync_error)),
        "max_abs_pose_error": measured(json!(m.max_abs_pose_error)),
        "max_abs_force_n": measured(json!(m.max_abs_force_n)),
        "mean_abs_force_step_n": measured(json!(m.mean_abs_force_step_n)),
        "fk_failures": m.fk_failures,
        "feedback_age_us": { "mean": m.mean_feedback_age_s * 1e6, "max": m.max_feedback_age_s * 1e6 },
        "samples_after": m.samples,
    })
}

/// The five latency histograms of a run as percentiles (µs), as every summary carries them.
pub fn latencies_json(lat: &bridge::timing::Latencies) -> Value {
    json!({
        "wakeup": bridge::timing::percentiles_us(&lat.wakeup),
        "period": bridge::timing::percentiles_us(&lat.period),
        "compute": bridge::timing::percentiles_us(&lat.compute),
        "bus_rtt": bridge::timing::percentiles_us(&lat.bus_rtt),
        "cycle": bridge::timing::percentiles_us(&lat.cycle),
    })
}

/// Adds fields to a JSON object.
pub fn extend(v: &mut Value, extra: Value) {
    if let (Some(a), Value::Object(b)) = (v.as_object_mut(), extra) {
        a.extend(b);
    }
}

/// Latency percentiles (µs) and loop health of `run` summaries (sim summaries have none).
pub fn latency_table(summaries: &[Value]) -> String {
    let mut out = String::new();
    for s in summaries {
        let Some(lat) = s.get("latency_us") else { continue };
        let law = s.get("law").and_then(Value::as_str).unwrap_or("?");
        out.push_str(&format!(
            "\n{law} on {}{}: {} cycles, {} overruns, {} missed feedback, mean force step {:.0} N/cycle{}\n",
            s.get("bus").and_then(Value::as_str).unwrap_or("?"),
            if s.get("lockstep").and_then(Value::as_bool).unwrap_or(false) { " (lockstep)" } else { "" },
            s.get("cycles").and_then(Value::as_u64).unwrap_or(0),
            s.get("overruns").and_then(Value::as_u64).unwrap_or(0),
            s.get("missed_feedback").and_then(Value::as_u64).unwrap_or(0),
            s.get("mean_abs_force_step_n").and_then(Value::as_f64).unwrap_or(f64::NAN),
            match s.get("stop_reason").and_then(Value::as_str) { Some(r) => format!(", ENDED EARLY: {r}"), None => String::new() },
        ));
        out.push_str(&format!("  {:<9}{:>10}{:>10}{:>10}{:>10}\n", "µs", "p50", "p99", "p99.9", "max"));
        for name in ["wakeup", "period", "compute", "bus_rtt", "cycle"] {
            let h = &lat[name];
            let f = |k: &str| h.get(k).and_then(Value::as_f64).map(|v| format!("{v:.1}")).unwrap_or_else(|| "-".into());
            out.push_str(&format!("  {:<9}{:>10}{:>10}{:>10}{:>10}\n", name, f("p50"), f("p99"), f("p999"), f("max")));
        }
    }
    out
}

/// One line per law of a run on a modelled bus: load, feedback, round trip, force step.
pub fn bus_table(summaries: &[Value]) -> String {
    let mut out = String::from("law      bus model                  load   missed   late  bus_rtt p50/p99/max (µs)  mean force step (N)  completed\n");
    for s in summaries {
        let f = |k: &str| s.get(k).and_then(Value::as_f64).unwrap_or(f64::NAN);
        let rtt = |p: &str| s.pointer(&format!("/latency_us/bus_rtt/{p}")).and_then(Value::as_f64).map_or("-".to_string(), |v| format!("{v:.0}"));
        out.push_str(&format!(
            "{:<8} {:<24} {:>6.1}% {:>7} {:>6}  {:>22}  {:>19.0}  {}\n",
            s.get("law").and_then(Value::as_str).unwrap_or("?"),
            s.get("bus_model").and_then(Value::as_str).unwrap_or("-"),
            100.0 * f("bus_load"),
            s.get("missed_feedback").and_then(Value::as_u64).unwrap_or(0),
            s.get("late_feedback").and_then(Value::as_u64).unwrap_or(0),
            format!("{}/{}/{}", rtt("p50"), rtt("p99"), rtt("max")),
            f("mean_abs_force_step_n"),
            match s.get("stop_reason").and_then(Value::as_str) {
                None => "yes".to_string(),
                Some(r) => format!("no: {r}"),
            }
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_that_ended_before_the_window_says_no_data_instead_of_zeros() {
        let mut m = TrackingMetrics::new(1.0);
        let empty = metrics_json("ftsm", 6.0, 1000.0, 628, &m);
        assert!(empty["max_abs_joint_error_m"].is_null() && empty["mean_abs_force_step_n"].is_null(), "{empty}");
        let t = table3(&[empty]);
        assert!(t.contains("no data for t >= 1 s: the run ended at 0.63 s"), "{t}");
        assert!(!t.contains("0.0000 |"), "{t}");
        m.samples = 10;
        m.max_abs_joint_error_m = [0.0027; 6];
        let t = table3(&[metrics_json("ftsm", 6.0, 1000.0, 6000, &m)]);
        assert!(t.contains("0.0027 | 0.0027") && !t.contains("no data"), "{t}");
    }
}

