//! The demo's decisions (`scripts/demo.sh`, README "The two commands"), pure: from one run's files
//! — the controller's summary and exit status, the drives' report (`plant-emulator
//! --report-json`), both programs' logs — what the run shows, whether the product behaved as
//! designed, and what the demo does next (`Next`): the run's Table 3 stands; a host-attributed
//! safe stop is run again in lockstep (the fallback); a stop that is not the host's fails the
//! demo. The drives' side of an attribution is the controller's own rule
//! (`bridge::stall_probe::attribute_stop`) applied to the drives' probe on their own CPU.
//! `controller judge-run` reads the files and prints these; the script only starts processes.

use bridge::stall_probe::{attribute_stop, stop_window, ProbeRecord, ProbeStall, SlowWork};
use serde::{Deserialize, Serialize};

use crate::summary::RunSummary;

/// The drives' report as the demo reads it (`plant-emulator --report-json`; the fields the
/// decisions use).
#[derive(Debug, Clone, Default, Deserialize)]
pub struct DrivesReport {
    pub realtime: Option<bridge::timing::RtSetup>,
    #[serde(default)]
    pub probe_stalls: Vec<Located<ProbeStall>>,
    #[serde(default)]
    pub probe_slow: Vec<Located<SlowWork>>,
    /// The probes that ran (their CPUs).
    #[serde(default)]
    pub probes: Vec<ProbeCpu>,
    /// A drive's longest time without a command while enabled (µs).
    #[serde(default)]
    pub max_command_gap_us: f64,
}

#[derive(Debug, Clone, Deserialize)]
pub struct ProbeCpu {
    pub cpu: Option<usize>,
}

/// An item of one probe, with the probe's CPU.
#[derive(Debug, Clone, Deserialize)]
pub struct Located<T> {
    pub cpu: Option<usize>,
    #[serde(flatten)]
    pub item: T,
}

impl DrivesReport {
    /// Parses a drives' report; the error names the file.
    pub fn parse(text: &str, file: &str) -> Result<DrivesReport, String> {
        serde_json::from_str(text).map_err(|e| format!("{file}: not a drives' report (plant-emulator --report-json): {e}"))
    }
}

/// What the drives' probes say about a real-time run's early stop.
#[derive(Debug, Clone, PartialEq)]
pub struct DrivesSide {
    /// One line: "drives' side (CPU N): …" or why they witness nothing.
    pub line: String,
    /// The attribution when the drives' probe makes the stop the host's ("host: …").
    pub host: Option<String>,
}

/// The drives' side of a real-time run's stop. The controller's own probes run above its loop,
/// so a hold they saw is the host's; the drives' probes run above the drives but below the
/// controller's loop, so only the probe on the CPU the drives were pinned to, where nothing of
/// the controller runs, is a witness of the host, by the same rule as the controller's own.
pub fn drives_side(run: &RunSummary, drives: &DrivesReport) -> DrivesSide {
    let none = |line: String| DrivesSide { line, host: None };
    let Some(stop_at_ns) = run.real.as_ref().and_then(|r| r.stop_at_ns) else {
        return none("drives' side: the run did not end early in real time".to_string());
    };
    let Some(cpu) = drives.realtime.as_ref().and_then(|r| r.cpu) else {
        return none("drives' side: not pinned to a CPU, so their probes shared CPUs with the controller's loop (above them) and witness nothing".to_string());
    };
    if drives.realtime.as_ref().is_some_and(|r| r.fifo_priority.is_none()) {
        return none("drives' side: no real-time priority, so their probes witness nothing".to_string());
    }
    let controller_cpu = run.real.as_ref().and_then(|r| r.realtime.cpu);
    if controller_cpu.is_none_or(|c| c == cpu) {
        return none(format!("drives' side: the controller's loop was not pinned to another CPU than the drives' ({cpu}), so it could hold their probe there: it witnesses nothing"));
    }
    if !drives.probes.iter().any(|p| p.cpu == Some(cpu)) {
        return none(format!("drives' side: no stall probe ran on the drives' CPU {cpu}"));
    }
    if run.rate_hz <= 0.0 {
        return none("drives' side: the run's rate is not positive".to_string());
    }
    let attribution = attribute_stop(&[witness(drives, cpu)], stop_at_ns, period_ns(run));
    let host = attribution.strip_prefix("host: ").map(|why| format!("host: on the drives' side, {why}"));
    DrivesSide { line: format!("drives' side (CPU {cpu}): {attribution}"), host }
}

fn period_ns(run: &RunSummary) -> u64 {
    (1e9 / run.rate_hz).round() as u64
}

/// The drives' probe on their own CPU, as a record: the only one that witnesses the host.
pub fn witness(drives: &DrivesReport, cpu: usize) -> ProbeRecord {
    let mut record = ProbeRecord::empty(Some(cpu));
    // Its priority: the drives' probe runs one above them (a witness, as `drives_side` checked).
    record.priority = drives.realtime.as_ref().and_then(|r| r.fifo_priority).map(|p| (p + 1).min(99));
    record.stalls = drives.probe_stalls.iter().filter(|s| s.cpu == Some(cpu)).map(|s| s.item).collect();
    record.slow = drives.probe_slow.iter().filter(|s| s.cpu == Some(cpu)).map(|s| s.item).collect();
    record
}

/// The drives' evidence around a stop that is not the host's (all their probes, witnesses or
/// not, in the window `attribute_stop` judges; a drive's longest command gap; the steal time).
pub fn drives_evidence(run: &RunSummary, drives: &DrivesReport) -> Vec<String> {
    let real = run.real.as_ref();
    let Some(stop) = real.and_then(|r| r.stop_at_ns) else { return Vec::new() };
    let mut out = Vec::new();
    if run.rate_hz > 0.0 {
        let (from, to) = stop_window(stop, period_ns(run));
        let near: Vec<String> = drives
            .probe_stalls
            .iter()
            .filter(|s| s.item.at_ns <= to && s.item.at_ns + s.item.late_ns >= from)
            .map(|s| {
                let cpu = s.cpu.map_or("?".to_string(), |c| c.to_string());
                format!("{:.1} ms on CPU {cpu}, {:.1} ms before the stop", s.item.late_ns as f64 / 1e6, (stop as f64 - s.item.at_ns as f64) / 1e6)
            })
            .collect();
        // On the controller's CPU its loop runs above these probes: there a hold may be the loop's.
        out.push(if near.is_empty() {
            "emulator: no stall probe beside the drives was held in the ten periods before the stop either".to_string()
        } else {
            format!("emulator: its stall probes (below the controller's loop) were held in the ten periods before the stop: {}", near.join(", "))
        });
    }
    out.push(format!("emulator: a drive's longest time without a command while enabled: {:.1} ms", drives.max_command_gap_us / 1e3));
    if let Some(steal) = real.and_then(|r| r.steal_percent) {
        out.push(format!("host: steal time over the run {steal:.1} % (the hypervisor running others on our vCPUs: slower, not stalled)"));
    }
    out
}

/// How the demo was asked to judge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Mode {
    /// `--strict`: the production bound, no fallback, any early end fails.
    pub strict: bool,
    /// `--lockstep` asked for: no fallback (the run was already lockstep), an early end fails.
    pub lockstep: bool,
}

/// What the demo does after a run; the exit status of `controller judge-run`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Next {
    /// The run's Table 3 stands: it completed, or it is the fallback and completed.
    Stands,
    /// The run's Table 3 is printed, and the demo fails: a stop that is not the host's, any early
    /// end under --strict or --lockstep, or the fallback ended early too.
    Fails,
    /// A host-attributed safe stop: the product behaved as designed; the same law again in
    /// lockstep over the same bus gives Table 3.
    Fallback,
    /// A step failed with nothing to judge (no summary): the demo stops.
    Abort,
}

impl Next {
    /// The exit status `controller judge-run` gives the script for it.
    pub fn exit_code(self) -> u8 {
        match self {
            Next::Stands => 0,
            Next::Fails => 1,
            Next::Fallback => 3,
            Next::Abort => 4,
        }
    }

    /// Whether the product behaved as designed in this step (a host-attributed safe stop did).
    pub fn as_designed(self) -> bool {
        matches!(self, Next::Stands | Next::Fallback)
    }
}

/// One run as the demo judges it.
#[derive(Debug, Clone)]
pub struct RunFiles<'a> {
    /// The law's name (for the lines).
    pub law: &'a str,
    /// The controller's summary (None: it printed none).
    pub summary: Option<&'a RunSummary>,
    /// The controller's exit status.
    pub status: i32,
    pub drives: Option<&'a DrivesReport>,
    pub controller_log: &'a str,
    pub emulator_log: &'a str,
}

/// The demo's judgement of one run: the lines it prints and what comes next.
#[derive(Debug, Clone, PartialEq)]
pub struct Judgement {
    pub lines: Vec<String>,
    pub next: Next,
}

/// Lines of a log that carry one of `marks` (from the mark on; each line once, in order).
fn lines_from<'a>(log: &'a str, marks: &[&str]) -> Vec<&'a str> {
    let mut out: Vec<&str> = Vec::new();
    for line in log.lines() {
        if let Some(at) = marks.iter().filter_map(|m| line.find(m)).min() {
            let part = &line[at..];
            if !out.contains(&part) {
                out.push(part);
            }
        }
    }
    out
}

/// Judges a real-time run (or, with `--lockstep`, the lockstep run the demo was asked for).
pub fn judge_run(f: &RunFiles, mode: Mode, bus: &str) -> Judgement {
    let mut lines: Vec<String> = Vec::new();
    let Some(run) = f.summary else {
        lines.push(format!("controller run ({}) failed:", f.law));
        lines.extend(f.controller_log.lines().map(str::to_string));
        return Judgement { lines, next: Next::Abort };
    };
    // What both programs said about the host and their set-up.
    for l in f.controller_log.lines().filter(|l| l.contains("host check")) {
        lines.push(format!("   {l}"));
    }
    let mut warnings: Vec<&str> = f.controller_log.lines().filter(|l| l.contains("auto:") || l.contains("warning")).collect();
    warnings.sort_unstable();
    warnings.dedup();
    lines.extend(warnings.iter().map(|l| l.to_string()));
    if f.status == 0 {
        lines.push(format!("   {}: the run completed", f.law));
        return Judgement { lines, next: Next::Stands };
    }
    let real = run.real.as_ref();
    let mut by = real.and_then(|r| r.stop_attribution.clone());
    lines.push(format!("   {}: the run ended early in the safe state: {}", f.law, run.stop_reason().unwrap_or("")));
    lines.push(format!("   who held the loop: {}", by.as_deref().unwrap_or("no stall probes ran")));
    let host = |by: &Option<String>| by.as_deref().is_some_and(|b| b.starts_with("host:"));
    if !host(&by) {
        if let Some(drives) = f.drives {
            let side = drives_side(run, drives);
            lines.push(format!("   {}", side.line));
            if side.host.is_some() {
                by = side.host;
            }
        }
    }
    // A drive's i²t (EMCY 0x2310, continuous over-current): the law asked its actuator for more
    // force, longer, than it gives, and the drive stopped the rig. That is the drive's protection
    // working, not a fault of ours or a host stall; the Table 3 is the run's until the stop.
    if !mode.strict && run.stop_reason().is_some_and(|r| r.contains(&format!("EMCY error code {:#06x}", hexapod_plant::actuator::TRIP_EMCY_CODE))) {
        lines.push(format!("   a drive's i²t tripped: {} asked its actuator for more force, for longer, than it gives, and the drive stopped the rig as designed; its Table 3 is until the stop", f.law));
        return Judgement { lines, next: Next::Stands };
    }
    if mode.strict || mode.lockstep {
        return Judgement { lines, next: Next::Fails };
    }
    if host(&by) {
        lines.push(format!("   the host stalled, not the product: {} again in lockstep over {bus} for Table 3", f.law));
        return Judgement { lines, next: Next::Fallback };
    }
    lines.push("   the stop is not attributed to the host: it is ours (or the peer's)".to_string());
    // The drives' side of it: how late the emulator got to the frames the kernel stamped, and its
    // own stall probes (below the controller's priority) around the stop, on the same clock.
    let marks = ["receive stamp to handling: ", "stall probes beside the drives: ", "the longest SYNC handling: ", "the drives' thread used "];
    lines.extend(lines_from(f.emulator_log, &marks).into_iter().map(|l| format!("   emulator: {l}")));
    lines.extend(lines_from(f.controller_log, &["the slowest cycle, "]).into_iter().map(|l| format!("   controller: {l}")));
    if let Some(drives) = f.drives {
        lines.extend(drives_evidence(run, drives).into_iter().map(|l| format!("   {l}")));
    }
    Judgement { lines, next: Next::Fails }
}

/// Judges the lockstep run after a host-attributed stop: its Table 3 stands either way; the demo
/// fails when it ended early too.
pub fn judge_fallback(law: &str, summary: Option<&RunSummary>, status: i32, controller_log: &str) -> Judgement {
    let Some(run) = summary else {
        let mut lines = vec![format!("controller run ({law}-lockstep) failed:")];
        lines.extend(controller_log.lines().map(str::to_string));
        return Judgement { lines, next: Next::Abort };
    };
    if status == 0 {
        return Judgement { lines: Vec::new(), next: Next::Stands };
    }
    Judgement { lines: vec![format!("   {law} in lockstep ended early too: {}", run.stop_reason().unwrap_or(""))], next: Next::Fails }
}

/// One judged step of a demo, as `controller judge-run --record` keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Step {
    pub law: String,
    /// Whether it was the lockstep fallback of a host-attributed stop.
    pub fallback: bool,
    pub next: Next,
}

/// The demo's exit status from its steps: 0 when the product behaved as designed in every step
/// (a host-attributed safe stop included, when its lockstep run completed), 1 otherwise or when
/// nothing was judged.
pub fn exit_status(steps: &[Step]) -> u8 {
    let failed = steps.is_empty() || steps.iter().any(|s| !s.next.as_designed());
    u8::from(failed)
}

/// The demo's last line.
pub fn conclusion(steps: &[Step]) -> String {
    let laws: Vec<&str> = steps.iter().filter(|s| !s.fallback).map(|s| s.law.as_str()).collect();
    let host_stops = steps.iter().filter(|s| s.next == Next::Fallback).count();
    let failed: Vec<String> = steps.iter().filter(|s| !s.next.as_designed()).map(|s| if s.fallback { format!("{} (lockstep)", s.law) } else { s.law.clone() }).collect();
    if steps.is_empty() {
        return "demo: nothing was judged".to_string();
    }
    let stops = match host_stops {
        0 => String::new(),
        1 => ", 1 safe stop on a host stall (Table 3 from lockstep)".to_string(),
        n => format!(", {n} safe stops on host stalls (Table 3 from lockstep)"),
    };
    if failed.is_empty() {
        format!("demo: {}: the product behaved as designed{stops}", laws.join(", "))
    } else {
        format!("demo: {}: NOT as designed: {}{stops}", laws.join(", "), failed.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::summary::{BusLoopSummary, RealBusSummary};

    fn summary(stop_at_ns: Option<u64>, attribution: Option<&str>, controller_cpu: Option<usize>) -> RunSummary {
        let mut bus = BusLoopSummary::of(&crate::control_loop::LoopOutcome::new(), 0, None, vec![]);
        bus.completed = stop_at_ns.is_none();
        bus.stop_reason = stop_at_ns.map(|_| "5 missed periods".to_string());
        let real = RealBusSummary {
            bus: "udp".into(),
            lockstep: false,
            boot_wall_s: 0.02,
            cyclic_wall_s: 0.05,
            overrun_cycles: vec![],
            overrun_ranges: vec![],
            missed_periods: 0,
            overrun_bursts: None,
            probes: vec![],
            steal_percent: Some(0.5),
            stop_attribution: attribution.map(str::to_string),
            stop_at_ns,
            slowest_cycle: None,
            bus_errors: 0,
            queue_full_waits: 0,
            telemetry: None,
            realtime: bridge::timing::RtSetup { fifo_priority: Some(80), memory_locked: true, cpu: controller_cpu, cpu_dma_latency_zero: true, kept_awake: vec![], warnings: vec![] },
            preflight: None,
        };
        RunSummary { bus_loop: Some(bus), real: Some(real), ..RunSummary::new("ftsm", 6.0, 1000.0, 50, &crate::cycle::TrackingMetrics::new(1.0)) }
    }

    const STOP: u64 = 50_000_000;

    /// Drives pinned to CPU 0 at priority 70, their probes on CPUs 0 and 1, holds of 0.7 ms at
    /// `at` (ns before the stop) on `cpu`.
    fn drives(holds: &[(usize, u64)]) -> DrivesReport {
        let stalls: Vec<String> = holds.iter().map(|(cpu, before)| format!(r#"{{"cpu": {cpu}, "at_ns": {}, "late_ns": 700000}}"#, STOP - before)).collect();
        let text = format!(
            r#"{{"realtime": {{"fifo_priority": 70, "memory_locked": true, "cpu": 0, "cpu_dma_latency_zero": true, "warnings": []}}, "probes": [{{"cpu": 0}}, {{"cpu": 1}}], "probe_stalls": [{}], "max_command_gap_us": 5200}}"#,
            stalls.join(",")
        );
        DrivesReport::parse(&text, "emulator.json").unwrap()
    }

    fn files<'a>(s: &'a RunSummary, status: i32, d: Option<&'a DrivesReport>) -> RunFiles<'a> {
        RunFiles { law: "ftsm", summary: Some(s), status, drives: d, controller_log: "controller: host check (1.0 s): fit\ncontroller: warning: no real-time priority\ncontroller: warning: no real-time priority\n", emulator_log: "plant-emulator: receive stamp to handling: SYNC p50 1 µs\n" }
    }

    /// Four holds of 0.7 ms in the ten periods before the stop on the drives' own CPU.
    fn held_on(cpu: usize) -> Vec<(usize, u64)> {
        (1..=4).map(|k| (cpu, k * 1_000_000)).collect()
    }

    #[test]
    fn only_the_drives_probe_on_their_own_cpu_witnesses_the_host() {
        let run = summary(Some(STOP), None, Some(1));
        // Holds on the controller's CPU 1: its loop runs above the drives' probes there.
        let side = drives_side(&run, &drives(&held_on(1)));
        assert_eq!(side.host, None, "{}", side.line);
        let side = drives_side(&run, &drives(&held_on(0)));
        assert_eq!(side.line, "drives' side (CPU 0): host: a stall probe on CPU 0 was held 2.8 ms in all in the ten periods before the stop");
        assert_eq!(side.host.as_deref(), Some("host: on the drives' side, a stall probe on CPU 0 was held 2.8 ms in all in the ten periods before the stop"));
        // The controller on the drives' CPU: their probe there witnesses nothing.
        let side = drives_side(&summary(Some(STOP), None, Some(0)), &drives(&held_on(0)));
        assert!(side.host.is_none() && side.line.contains("witnesses nothing"), "{}", side.line);
        // The rule is the controller's own: the same record judged by attribute_stop directly.
        assert!(attribute_stop(&[witness(&drives(&held_on(0)), 0)], STOP, 1_000_000).starts_with("host: "));
    }

    #[test]
    fn a_completed_run_stands() {
        let run = summary(None, None, Some(1));
        let j = judge_run(&files(&run, 0, None), Mode::default(), "udp");
        assert_eq!(j.next, Next::Stands);
        assert_eq!(j.lines, ["   controller: host check (1.0 s): fit", "controller: warning: no real-time priority", "   ftsm: the run completed"]);
    }

    #[test]
    fn a_host_attributed_stop_falls_back_to_lockstep_by_either_side() {
        let run = summary(Some(STOP), Some("host: a stall probe on CPU 1 was held 3.0 ms in all in the ten periods before the stop"), Some(1));
        let j = judge_run(&files(&run, 1, None), Mode::default(), "udp:239.74.163.1:20001");
        assert_eq!(j.next, Next::Fallback);
        assert!(j.lines.iter().any(|l| l == "   the host stalled, not the product: ftsm again in lockstep over udp:239.74.163.1:20001 for Table 3"), "{:?}", j.lines);
        // The controller's probes saw nothing; the drives' probe on their own CPU did.
        let run = summary(Some(STOP), Some("no probe on this host was held or slowed in the ten periods before the stop (the peer's host, or ours)"), Some(1));
        let d = drives(&held_on(0));
        let j = judge_run(&files(&run, 1, Some(&d)), Mode::default(), "udp");
        assert_eq!(j.next, Next::Fallback, "{:?}", j.lines);
        assert!(j.lines.iter().any(|l| l.starts_with("   drives' side (CPU 0): host: ")), "{:?}", j.lines);
    }

    #[test]
    fn a_stop_that_is_not_the_hosts_fails_with_the_drives_evidence() {
        let run = summary(Some(STOP), Some("no probe on this host was held or slowed in the ten periods before the stop (the peer's host, or ours)"), Some(1));
        // Held on the controller's CPU only, and once 20 periods before the stop (outside the window).
        let d = drives(&[(1, 2_000_000), (0, 20_000_000)]);
        let j = judge_run(&files(&run, 1, Some(&d)), Mode::default(), "udp");
        assert_eq!(j.next, Next::Fails);
        assert!(j.lines.contains(&"   the stop is not attributed to the host: it is ours (or the peer's)".to_string()), "{:?}", j.lines);
        assert!(j.lines.contains(&"   emulator: receive stamp to handling: SYNC p50 1 µs".to_string()), "{:?}", j.lines);
        assert!(j.lines.contains(&"   emulator: its stall probes (below the controller's loop) were held in the ten periods before the stop: 0.7 ms on CPU 1, 2.0 ms before the stop".to_string()), "{:?}", j.lines);
        assert!(j.lines.contains(&"   emulator: a drive's longest time without a command while enabled: 5.2 ms".to_string()), "{:?}", j.lines);
        let none = drives(&[]);
        let j = judge_run(&files(&run, 1, Some(&none)), Mode::default(), "udp");
        assert!(j.lines.contains(&"   emulator: no stall probe beside the drives was held in the ten periods before the stop either".to_string()), "{:?}", j.lines);
    }

    /// A drive that tripped its i²t stopped the rig as designed (its actuator's limit, not a
    /// fault): the run stands, in lockstep too; under --strict any early end fails.
    #[test]
    fn an_i2t_trip_stands_as_the_drives_protection_unless_strict() {
        let mut run = summary(Some(STOP), Some("no probe on this host was held or slowed in the ten periods before the stop (the peer's host, or ours)"), Some(1));
        if let Some(b) = run.bus_loop.as_mut() {
            b.stop_reason = Some("node 5: EMCY error code 0x2310: continuous over-current (output side) (error register 0x01: generic)".into());
        }
        for (mode, next) in [(Mode::default(), Next::Stands), (Mode { strict: false, lockstep: true }, Next::Stands), (Mode { strict: true, lockstep: false }, Next::Fails)] {
            let j = judge_run(&files(&run, 1, None), mode, "udp");
            assert_eq!(j.next, next, "{mode:?}: {:?}", j.lines);
        }
        let j = judge_run(&files(&run, 1, None), Mode::default(), "udp");
        assert!(j.lines.iter().any(|l| l.contains("a drive's i²t tripped: ftsm asked its actuator")), "{:?}", j.lines);
    }

    #[test]
    fn strict_and_lockstep_fail_on_any_early_end_without_a_fallback() {
        let run = summary(Some(STOP), Some("host: a stall probe on CPU 1 was held 3.0 ms in all in the ten periods before the stop"), Some(1));
        for mode in [Mode { strict: true, lockstep: false }, Mode { strict: false, lockstep: true }] {
            let j = judge_run(&files(&run, 1, None), mode, "udp");
            assert_eq!(j.next, Next::Fails, "{mode:?}");
            assert!(j.lines.iter().any(|l| l.starts_with("   who held the loop: host: ")), "{:?}", j.lines);
        }
        assert_eq!(judge_run(&files(&summary(None, None, Some(1)), 0, None), Mode { strict: true, lockstep: false }, "udp").next, Next::Stands);
    }

    #[test]
    fn no_summary_aborts_the_demo_with_the_controllers_log() {
        let f = RunFiles { law: "pid", summary: None, status: 1, drives: None, controller_log: "controller: error: --bus: no such interface", emulator_log: "" };
        let j = judge_run(&f, Mode::default(), "udp");
        assert_eq!(j.next, Next::Abort);
        assert_eq!(j.lines, ["controller run (pid) failed:", "controller: error: --bus: no such interface"]);
        assert_eq!(judge_fallback("pid", None, 1, "boom").next, Next::Abort);
    }

    #[test]
    fn the_fallback_stands_or_fails_by_its_own_end() {
        assert_eq!(judge_fallback("ftsm", Some(&summary(None, None, None)), 0, "").next, Next::Stands);
        let j = judge_fallback("ftsm", Some(&summary(Some(STOP), None, None)), 1, "");
        assert_eq!(j.next, Next::Fails);
        assert_eq!(j.lines, ["   ftsm in lockstep ended early too: 5 missed periods"]);
    }

    #[test]
    fn the_exit_status_is_0_only_when_every_step_behaved_as_designed() {
        let step = |law: &str, fallback, next| Step { law: law.into(), fallback, next };
        assert_eq!(exit_status(&[step("ftsm", false, Next::Stands), step("pid", false, Next::Stands)]), 0);
        // A host-attributed safe stop whose lockstep run completed: as designed.
        let host_stop = [step("ftsm", false, Next::Fallback), step("ftsm", true, Next::Stands)];
        assert_eq!(exit_status(&host_stop), 0);
        assert_eq!(conclusion(&host_stop), "demo: ftsm: the product behaved as designed, 1 safe stop on a host stall (Table 3 from lockstep)");
        let bad = [step("ftsm", false, Next::Fallback), step("ftsm", true, Next::Fails), step("pid", false, Next::Fails)];
        assert_eq!(exit_status(&bad), 1);
        assert_eq!(conclusion(&bad), "demo: ftsm, pid: NOT as designed: ftsm (lockstep), pid, 1 safe stop on a host stall (Table 3 from lockstep)");
        assert_eq!(exit_status(&[step("ftsm", false, Next::Abort)]), 1);
        assert_eq!(exit_status(&[]), 1, "nothing judged is not a pass");
    }
}
