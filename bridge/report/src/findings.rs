//! What a run knows beyond its samples (tracking, why it stopped, the host, the stall probes), in
//! the report's own vocabulary, and the words report.md and report.html both say it in (`Block`).

use bridge::stall_probe::{BurstCause, OverrunBurst, ProbeFigures};

/// Runs of overrunning cycles listed in the report (all are in summary.json).
pub(crate) const LISTED_RANGES: usize = 20;

/// What a run knows beyond its samples, for the report to say in words.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunFindings {
    pub tracking: Option<TrackingFinding>,
    /// Why the run ended early in the safe state, and who held the loop just before.
    pub stop: Option<StopFinding>,
    /// The machine's steal time over the run (%).
    pub steal_percent: Option<f64>,
    pub probes: Vec<ProbeFigures>,
    pub overrun_bursts: Vec<OverrunBurst>,
    /// Where the run's longest cycle went, in words.
    pub slowest_cycle: Option<String>,
    /// The host check before the run, in words.
    pub preflight: Option<String>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct TrackingFinding {
    /// The Table 3 window starts here (s).
    pub after_s: f64,
    /// Max |joint error| per leg in the window; None when the run ended before it.
    pub max_abs_joint_error_m: Option<[f64; 6]>,
    pub ended_at_s: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct StopFinding {
    pub reason: String,
    pub attribution: Option<String>,
}

/// One finding as the report says it: a paragraph, or an introduction and a list.
#[derive(Debug, Clone, PartialEq)]
pub enum Block {
    Text(String),
    List { intro: String, items: Vec<String> },
}

/// What a run knows beyond its samples, in the report's words (report.md and report.html say
/// the same).
pub fn findings_blocks(f: &RunFindings) -> Vec<Block> {
    let mut blocks = Vec::new();
    if let Some(t) = &f.tracking {
        blocks.push(Block::Text(match t.max_abs_joint_error_m {
            Some(joints) => {
                let mm: Vec<String> = joints.iter().map(|e| format!("{:.2}", e * 1e3)).collect();
                format!("Max |joint error| for t ≥ {} s (mm, legs 1–6): {}", t.after_s, mm.join(", "))
            }
            None => format!("Tracking: no data for t ≥ {} s: the run ended at {:.2} s.", t.after_s, t.ended_at_s),
        }));
    }
    if let Some(stop) = &f.stop {
        let by = stop.attribution.as_ref().map_or(String::new(), |a| format!("; stall attribution: {a}"));
        blocks.push(Block::Text(format!("The run ended in the safe state ({}){by}.", stop.reason)));
    }
    if let Some(p) = &f.preflight {
        blocks.push(Block::Text(format!("Before the run, the {p}.")));
    }
    if let Some(slowest) = &f.slowest_cycle {
        let mut words = slowest.clone();
        if let Some(first) = words.get_mut(..1) {
            first.make_ascii_uppercase();
        }
        blocks.push(Block::Text(format!("{words}.")));
    }
    if let Some(steal) = f.steal_percent {
        blocks.push(Block::Text(format!("Steal time over the run: {steal:.1} % of the machine's CPU time (the hypervisor ran something else while a vCPU wanted to run).")));
    }
    for p in &f.probes {
        let us = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.0}"));
        blocks.push(Block::Text(format!(
            "Stall probe ({}, {}, 1 ms grid): wake-up p99 {} µs, p99.9 {} µs, max {} µs; {} wake-ups over 3 ms.",
            p.cpu.map_or("not pinned".into(), |c| format!("CPU {c}")),
            p.priority.map_or("normal scheduling".into(), |c| format!("SCHED_FIFO {c}")),
            us(p.wakeup.p99),
            us(p.wakeup.p999),
            us(p.wakeup.max),
            p.over_3ms,
        )));
    }
    let bursts = &f.overrun_bursts;
    if !bursts.is_empty() {
        let host = bursts.iter().filter(|b| b.cause == BurstCause::Host).count();
        let intro = format!("Overrun bursts: {} — {host} while a probe above the loop's priority was held or slowed too (the host took a vCPU away or slowed it), {} ours:", bursts.len(), bursts.len() - host);
        let mut items: Vec<String> = bursts.iter().take(LISTED_RANGES).map(OverrunBurst::words).collect();
        if bursts.len() > LISTED_RANGES {
            items.push(format!("… {} more in the run's summary.json", bursts.len() - LISTED_RANGES));
        }
        blocks.push(Block::List { intro, items });
    }
    blocks
}

/// The findings as report.md's paragraphs and lists.
pub(crate) fn findings_md(f: &RunFindings) -> String {
    let mut md = String::new();
    for block in findings_blocks(f) {
        match block {
            Block::Text(text) => md.push_str(&format!("\n{text}\n")),
            Block::List { intro, items } => {
                md.push_str(&format!("\n{intro}\n\n"));
                for item in items {
                    md.push_str(&format!("- {item}\n"));
                }
            }
        }
    }
    md
}
