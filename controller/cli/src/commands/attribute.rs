//! `controller attribute`: who held a real-time run that ended early, by the stall probes of the
//! drives' process too (the emulator's `--report-json`). The controller's own probes run above
//! its loop, so a hold they saw is the host's; the drives' probes run above the drives but below
//! the controller's loop, so only the probe on the CPU the drives were pinned to, where nothing
//! of the controller runs, is a witness of the host. The same rule as the controller's own
//! (`stall_probe::attribute_stop`).

use std::path::PathBuf;

use bridge::stall_probe::{attribute_stop, ProbeRecord, ProbeStall, SlowWork};
use controller::summary::RunSummary;

use super::Outcome;

#[derive(clap::Args)]
pub struct Args {
    /// The run's summary (`controller run --json`).
    summary: PathBuf,
    /// The drives' report (`plant-emulator --report-json`).
    #[arg(long)]
    drives: PathBuf,
}

#[derive(serde::Deserialize)]
struct DrivesReport {
    realtime: Option<bridge::timing::RtSetup>,
    #[serde(default)]
    probe_stalls: Vec<Located<ProbeStall>>,
    #[serde(default)]
    probe_slow: Vec<Located<SlowWork>>,
    /// The probes that ran (their CPUs).
    #[serde(default)]
    probes: Vec<ProbeCpu>,
}

#[derive(serde::Deserialize)]
struct ProbeCpu {
    cpu: Option<usize>,
}

#[derive(serde::Deserialize)]
struct Located<T> {
    cpu: Option<usize>,
    #[serde(flatten)]
    item: T,
}

pub fn main(a: Args) -> Outcome {
    let read = |p: &PathBuf| std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()));
    let run: RunSummary = serde_json::from_str(&read(&a.summary)?).map_err(|e| format!("{}: not a run summary: {e}", a.summary.display()))?;
    let drives: DrivesReport = serde_json::from_str(&read(&a.drives)?).map_err(|e| format!("{}: not a drives' report: {e}", a.drives.display()))?;
    println!("{}", drives_side(&run, &drives));
    Ok(())
}

/// One line: "drives' side: host: …" when the drives' probes make the stop the host's.
fn drives_side(run: &RunSummary, drives: &DrivesReport) -> String {
    let Some(stop_at_ns) = run.real.as_ref().and_then(|r| r.stop_at_ns) else {
        return "drives' side: the run did not end early in real time".to_string();
    };
    let Some(cpu) = drives.realtime.as_ref().and_then(|r| r.cpu) else {
        return "drives' side: not pinned to a CPU, so their probes shared CPUs with the controller's loop (above them) and witness nothing".to_string();
    };
    if drives.realtime.as_ref().is_some_and(|r| r.fifo_priority.is_none()) {
        return "drives' side: no real-time priority, so their probes witness nothing".to_string();
    }
    let controller_cpu = run.real.as_ref().and_then(|r| r.realtime.cpu);
    if controller_cpu.is_none_or(|c| c == cpu) {
        return format!("drives' side: the controller's loop was not pinned to another CPU than the drives' ({cpu}), so it could hold their probe there: it witnesses nothing");
    }
    if !drives.probes.iter().any(|p| p.cpu == Some(cpu)) {
        return format!("drives' side: no stall probe ran on the drives' CPU {cpu}");
    }
    if run.rate_hz <= 0.0 {
        return "drives' side: the run's rate is not positive".to_string();
    }
    let period_ns = (1e9 / run.rate_hz).round() as u64;
    format!("drives' side (CPU {cpu}): {}", attribute_stop(&[witness(drives, cpu)], stop_at_ns, period_ns))
}

/// The drives' probe on their own CPU, as a record: the only one that witnesses the host.
fn witness(drives: &DrivesReport, cpu: usize) -> ProbeRecord {
    let mut record = ProbeRecord::empty(Some(cpu));
    // Its priority: the drives' probe runs one above them (a witness, as `drives_side` checked).
    record.priority = drives.realtime.as_ref().and_then(|r| r.fifo_priority).map(|p| (p + 1).min(99));
    record.stalls = drives.probe_stalls.iter().filter(|s| s.cpu == Some(cpu)).map(|s| s.item).collect();
    record.slow = drives.probe_slow.iter().filter(|s| s.cpu == Some(cpu)).map(|s| s.item).collect();
    record
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Only the probe on the drives' own CPU witnesses: holds on the controller's CPU (its loop
    /// runs above the drives' probes there) do not make a stop the host's.
    #[test]
    fn the_drives_probe_on_their_own_cpu_is_the_witness() {
        let stop = 50_000_000u64;
        let held: Vec<String> = (1..=4).map(|k| format!(r#"{{"cpu": 1, "at_ns": {}, "late_ns": 700000}}"#, stop - k * 1_000_000)).collect();
        let text = format!(r#"{{"realtime": {{"fifo_priority": 70, "memory_locked": true, "cpu": 0, "cpu_dma_latency_zero": true, "warnings": []}}, "probe_stalls": [{}]}}"#, held.join(","));
        let drives: DrivesReport = serde_json::from_str(&text).unwrap();
        assert!(witness(&drives, 0).stalls.is_empty());
        assert!(!attribute_stop(&[witness(&drives, 0)], stop, 1_000_000).starts_with("host"));
        // The same holds on the drives' CPU: 2.8 ms of the last ten periods taken.
        assert!(attribute_stop(&[witness(&drives, 1)], stop, 1_000_000).starts_with("host: a stall probe on CPU 1 was held 2.8 ms in all"));
    }
}
