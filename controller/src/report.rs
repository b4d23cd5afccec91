//! The paper's Table 3 and the text tables of run summaries: tracking beside the paper's,
//! latency percentiles, the modelled bus.

use crate::summary::RunSummary;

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

/// The 18 Table 3 rows of one run (None when it has no data for the window).
pub fn rows_of(summary: &RunSummary) -> Option<[f64; 18]> {
    let t = &summary.tracking;
    let (pose, joints, sync) = (t.max_abs_pose_error?, t.max_abs_joint_error_m?, t.max_abs_sync_error?);
    let mut out = [0.0; 18];
    for i in 0..6 {
        out[i] = pose[i];
        out[6 + i] = joints[i];
        out[12 + i] = sync[i];
    }
    Some(out)
}

pub fn paper_rows(law: &str) -> Option<[f64; 18]> {
    PAPER_TABLE_3.iter().find(|(l, _)| *l == law).map(|(_, r)| *r)
}

/// "ours | paper" columns for each law in `summaries`.
pub fn table3(summaries: &[RunSummary]) -> String {
    let mut out = String::new();
    let after = summaries.first().map_or(1.0, |s| s.tracking.after_s);
    out.push_str(&format!("Max |error| for t >= {after} s (Table 3 analogue: this run | paper)\n"));
    out.push_str(&format!("{:<14}", "quantity"));
    // A lockstep run over a real bus is marked: its timing is the controller's, not the clock's.
    let headers: Vec<String> = summaries.iter().map(|s| format!("{}{} | paper", s.law, if s.real.as_ref().is_some_and(|r| r.lockstep) { " (lockstep)" } else { "" })).collect();
    let widths: Vec<usize> = headers.iter().map(|h| (h.chars().count() + 2).max(22)).collect();
    for (h, w) in headers.iter().zip(&widths) {
        out.push_str(&format!("{h:>w$}"));
    }
    out.push('\n');
    // A run that ended before `after_s` has no maxima: it says so instead of printing zeros.
    for s in summaries.iter().filter(|s| rows_of(s).is_none()) {
        out.push_str(&format!("{}: no data for t >= {after} s: the run ended at {:.2} s\n", s.law, s.ended_at_s));
    }
    for s in summaries.iter().filter(|s| rows_of(s).is_some() && s.sim_stop_reason.is_some()) {
        out.push_str(&format!("{}: its maxima are until it ended early, {}\n", s.law, s.sim_stop_reason.as_deref().unwrap_or_default()));
    }
    for (row, name) in ROW_NAMES.iter().enumerate() {
        out.push_str(&format!("{name:<14}"));
        for (s, w) in summaries.iter().zip(&widths) {
            let paper = paper_rows(&s.law).map(|p| format!("{:.4}", p[row])).unwrap_or_else(|| "-".into());
            let ours = rows_of(s).map_or_else(|| "no data".to_string(), |o| format!("{:.4}", o[row]));
            out.push_str(&format!("{:>w$}", format!("{ours} | {paper}")));
        }
        out.push('\n');
    }
    out
}

/// Latency percentiles (µs) and loop health of runs on a bus (offline runs have none).
pub fn latency_table(summaries: &[RunSummary]) -> String {
    let mut out = String::new();
    for s in summaries {
        let Some(b) = &s.bus_loop else { continue };
        let (bus, lockstep) = match (&s.real, &s.modelled) {
            (Some(r), _) => (r.bus.as_str(), r.lockstep),
            (None, Some(m)) => (m.bus_model.as_str(), false),
            (None, None) => ("?", false),
        };
        out.push_str(&format!(
            "\n{} on {bus}{}: {} cycles, {} overruns, {} missed feedback, mean force step {:.0} N/cycle{}\n",
            s.law,
            if lockstep { " (lockstep)" } else { "" },
            s.cycles,
            b.overruns,
            b.missed_feedback,
            s.tracking.mean_abs_force_step_n.unwrap_or(f64::NAN),
            match &b.stop_reason { Some(r) => format!(", ENDED EARLY: {r}"), None => String::new() },
        ));
        out.push_str(&format!("  {:<9}{:>10}{:>10}{:>10}{:>10}\n", "µs", "p50", "p99", "p99.9", "max"));
        for (name, p) in b.latency_us.rows() {
            let f = |v: Option<f64>| v.map(|v| format!("{v:.1}")).unwrap_or_else(|| "-".into());
            out.push_str(&format!("  {:<9}{:>10}{:>10}{:>10}{:>10}\n", name, f(p.p50), f(p.p99), f(p.p999), f(p.max)));
        }
    }
    out
}

/// One line per law of a run on a modelled bus: load, feedback, round trip, force step.
pub fn bus_table(summaries: &[RunSummary]) -> String {
    let mut out = String::from("law      bus model                  load   missed   late  bus_rtt p50/p99/max (µs)  mean force step (N)  completed\n");
    for s in summaries {
        let (Some(m), Some(b)) = (&s.modelled, &s.bus_loop) else { continue };
        let rtt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.0}"));
        let r = &b.latency_us.bus_rtt;
        out.push_str(&format!(
            "{:<8} {:<24} {:>6.1}% {:>7} {:>6}  {:>22}  {:>19.0}  {}\n",
            s.law,
            m.bus_model,
            100.0 * m.bus_load,
            b.missed_feedback,
            b.late_feedback,
            format!("{}/{}/{}", rtt(r.p50), rtt(r.p99), rtt(r.max)),
            s.tracking.mean_abs_force_step_n.unwrap_or(f64::NAN),
            match &b.stop_reason {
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
    use crate::cycle::TrackingMetrics;

    #[test]
    fn a_run_that_ended_before_the_window_says_no_data_instead_of_zeros() {
        let mut m = TrackingMetrics::new(1.0);
        let empty = RunSummary::new("ftsm", 6.0, 1000.0, 628, &m);
        assert!(empty.tracking.max_abs_joint_error_m.is_none() && empty.tracking.mean_abs_force_step_n.is_none());
        let t = table3(&[empty]);
        assert!(t.contains("no data for t >= 1 s: the run ended at 0.63 s"), "{t}");
        assert!(!t.contains("0.0000 |"), "{t}");
        m.samples = 10;
        m.max_abs_joint_error_m = [0.0027; 6];
        let t = table3(&[RunSummary::new("ftsm", 6.0, 1000.0, 6000, &m)]);
        assert!(t.contains("0.0027 | 0.0027") && !t.contains("no data"), "{t}");
    }
}
