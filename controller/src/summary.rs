//! The run summary, typed: what `controller sim --json` and `controller run --json` print, what a
//! report folder's `summary.json` holds, what `controller report` reads back, and what the
//! controller publishes at the end of a run. Each figure has one source: the loop's outcome, the
//! tracking metrics, the modelled bus's counters or the real-time run's probes, each filled in
//! once by the part that measured it.
//!
//! The JSON is flat (the parts are flattened), with the keys the summaries always had. No key
//! may be in two parts: serde reads a flattened part by taking its keys, so a part that is
//! absent would take a key its neighbour needs (the round-trip tests below catch it).

use serde::{Deserialize, Serialize};

use bridge::stall_probe::{OverrunBurst, Preflight, ProbeFigures};
use bridge::timing::{LatencyPercentiles, RtSetup};
use bridge::transport::FaultCounters;

use crate::control_loop::LoopOutcome;
use crate::cycle::TrackingMetrics;
use crate::supervisor::StopCause;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    pub law: String,
    pub duration_s: f64,
    pub rate_hz: f64,
    /// Cycles the loop ran (fewer than `duration_s · rate_hz` when it ended early).
    pub cycles: u64,
    /// When the last cycle ran (s of the scenario).
    pub ended_at_s: f64,
    #[serde(flatten)]
    pub tracking: TrackingSummary,
    /// Offline runs (`controller sim`): the conditions the plant was simulated under.
    #[serde(flatten)]
    pub conditions: Option<SimConditions>,
    /// Runs on a bus, modelled or real: what the loop and its supervisor counted.
    #[serde(flatten)]
    pub bus_loop: Option<BusLoopSummary>,
    /// Runs on the modelled bus in virtual time.
    #[serde(flatten)]
    pub modelled: Option<ModelledBusSummary>,
    /// Runs on a real bus (UDP, SocketCAN), in real time or lockstep.
    #[serde(flatten)]
    pub real: Option<RealBusSummary>,
    /// An offline run that ended early in the safe state (a drive's i²t tripped): why.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sim_stop_reason: Option<String>,
    /// An offline run through actuators: how long some drive was held at its peak force (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_at_force_limit_s: Option<f64>,
}

/// The Table 3 figures (t ≥ `after_s`); the maxima are null when the run ended before the window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackingSummary {
    pub after_s: f64,
    pub max_abs_joint_error_m: Option<[f64; 6]>,
    pub max_abs_sync_error: Option<[f64; 6]>,
    pub max_abs_pose_error: Option<[f64; 6]>,
    pub max_abs_force_n: Option<[f64; 6]>,
    /// Mean |τ_k − τ_k−1| (N per cycle): the chattering.
    pub mean_abs_force_step_n: Option<f64>,
    pub fk_failures: u64,
    /// The feedback's age when the forces computed from it act, as the law was told (µs).
    pub feedback_age_us: MeanMax,
    pub samples_after: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanMax {
    pub mean: f64,
    pub max: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimConditions {
    pub feedback_delay_cycles: f64,
    pub plant_mass_scale: f64,
    pub quantised: bool,
    pub smooth_corners_s: Option<f64>,
    /// A real-time run's timing replayed (`--replay-timing`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replay: Option<ReplayConditions>,
    /// The actuator behind each drive (`--actuator`); absent: ideal.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actuator: Option<String>,
}

/// What a replay replayed: the files, the sources taken out, the ages the timing holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayConditions {
    pub timing_file: String,
    pub drive_timing_file: Option<String>,
    /// Jitter sources taken out (`--replay-remove`).
    pub removed: Vec<String>,
    /// The mean age the law was told (s).
    pub mean_told_age_s: f64,
    /// The mean lag of the commands behind their feedback's latch (s).
    pub mean_true_age_s: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BusLoopSummary {
    /// Cycles that ended after the next cycle's start, the periods a stall swallowed included.
    pub overruns: u64,
    pub missed_feedback: u64,
    pub late_feedback: u64,
    pub completed: bool,
    pub stop_reason: Option<String>,
    pub stop_cause: Option<StopCause>,
    pub emcy_received: u64,
    pub undecoded_frames: u64,
    /// What `--faults` injected into the controller's frames.
    pub injected_faults: Option<FaultCounters>,
    pub latency_us: LatencyPercentiles,
    /// Steps of the safe stop that failed.
    pub shutdown_errors: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelledBusSummary {
    pub bus_model: String,
    /// The busiest bus's load over the cyclic phase (fraction).
    pub bus_load: f64,
    pub bus_load_per_bus: Vec<f64>,
    pub frames_per_bus: Vec<u64>,
    pub missed_feedback_by_node: Vec<NodeCount>,
    pub feedback_deadline: f64,
    /// Virtual time the start-up took (s).
    pub startup_s: f64,
    pub drive_faults: u64,
    pub drive_error: Option<String>,
    pub drive_queue_full: u64,
    pub bit_errors: Vec<u64>,
    pub error_states: Vec<ErrorStateChange>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct NodeCount {
    pub node: u8,
    pub missed: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorStateChange {
    pub bus: usize,
    pub node: u8,
    pub state: bridge::bus_model::ErrorState,
    pub t_s: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RealBusSummary {
    pub bus: String,
    pub lockstep: bool,
    /// Wall time of the drives' boot (every drive at once: survey, PDO writes, walk to Switched on).
    #[serde(default)]
    pub boot_wall_s: f64,
    pub cyclic_wall_s: f64,
    /// The first overrunning cycles (at most 1000) and every run of them.
    pub overrun_cycles: Vec<u64>,
    pub overrun_ranges: Vec<(u64, u64)>,
    /// Periods a stall took whole (counted in `overruns` too).
    pub missed_periods: u64,
    /// Each run of overruns with who held it (None without stall probes).
    pub overrun_bursts: Option<Vec<OverrunBurst>>,
    pub probes: Vec<ProbeFigures>,
    pub steal_percent: Option<f64>,
    /// Who held the loop just before an early stop.
    pub stop_attribution: Option<String>,
    /// When the stopping cycle was due, on CLOCK_MONOTONIC (ns; real time only): to line the
    /// stop up with another process's records on this host (the emulator's stall probes).
    #[serde(default)]
    pub stop_at_ns: Option<u64>,
    /// The run's longest cycle and where its time went (µs).
    #[serde(default)]
    pub slowest_cycle: Option<SlowestCycle>,
    pub bus_errors: u64,
    pub queue_full_waits: u64,
    pub telemetry: Option<TelemetryCounts>,
    pub realtime: RtSetup,
    /// The host check before the run (None: lockstep, or `--preflight-s 0`).
    pub preflight: Option<Preflight>,
}

/// `CycleParts` in µs, as the summary carries it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlowestCycle {
    pub cycle: u64,
    pub wake_late_us: f64,
    pub before_sync_us: f64,
    pub feedback_wait_us: f64,
    pub supervise_us: f64,
    pub compute_us: f64,
    pub write_us: f64,
    pub total_us: f64,
}

impl SlowestCycle {
    pub fn of(c: &crate::control_loop::CycleParts) -> SlowestCycle {
        let us = |ns: u64| ns as f64 * 1e-3;
        SlowestCycle {
            cycle: c.cycle,
            wake_late_us: us(c.wake_late_ns),
            before_sync_us: us(c.before_sync_ns),
            feedback_wait_us: us(c.feedback_wait_ns),
            supervise_us: us(c.supervise_ns),
            compute_us: us(c.compute_ns),
            write_us: us(c.write_ns),
            total_us: us(c.total_ns),
        }
    }

    /// In words, for the console and the report.
    pub fn words(&self) -> String {
        format!(
            "the slowest cycle, {}: {:.0} µs from its wake-up (woke {:.0} µs late) to its last command out: {:.0} µs to the SYNC's send, {:.0} µs waiting for feedback, {:.0} µs supervising, {:.0} µs in the law, {:.0} µs sending the commands",
            self.cycle, self.total_us, self.wake_late_us, self.before_sync_us, self.feedback_wait_us, self.supervise_us, self.compute_us, self.write_us
        )
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TelemetryCounts {
    pub service: String,
    pub published: u64,
    pub dropped: u64,
    pub failed: u64,
}

impl TrackingSummary {
    pub fn of(m: &TrackingMetrics) -> TrackingSummary {
        // A run that ended before the Table 3 window has no maxima: null, not zeros.
        let measured = |v: [f64; 6]| (m.samples > 0).then_some(v);
        TrackingSummary {
            after_s: m.after_s,
            max_abs_joint_error_m: measured(m.max_abs_joint_error_m),
            max_abs_sync_error: measured(m.max_abs_sync_error),
            max_abs_pose_error: measured(m.max_abs_pose_error),
            max_abs_force_n: measured(m.max_abs_force_n),
            mean_abs_force_step_n: (m.samples > 0).then_some(m.mean_abs_force_step_n),
            fk_failures: m.fk_failures,
            feedback_age_us: MeanMax { mean: m.mean_feedback_age_s * 1e6, max: m.max_feedback_age_s * 1e6 },
            samples_after: m.samples,
        }
    }
}

impl RunSummary {
    /// A run of `cycles` cycles of `law` at `rate_hz`, with its tracking metrics; the other
    /// parts are added by whoever measured them.
    pub fn new(law: &str, duration_s: f64, rate_hz: f64, cycles: u64, metrics: &TrackingMetrics) -> RunSummary {
        RunSummary {
            law: law.to_string(),
            duration_s,
            rate_hz,
            cycles,
            ended_at_s: cycles as f64 / rate_hz,
            tracking: TrackingSummary::of(metrics),
            conditions: None,
            bus_loop: None,
            modelled: None,
            real: None,
            sim_stop_reason: None,
            time_at_force_limit_s: None,
        }
    }

    pub fn stop_reason(&self) -> Option<&str> {
        self.bus_loop.as_ref().and_then(|b| b.stop_reason.as_deref()).or(self.sim_stop_reason.as_deref())
    }

    /// What the latency report says in words beyond the samples.
    pub fn findings(&self) -> hil_report::findings::RunFindings {
        use hil_report::findings::{RunFindings, StopFinding, TrackingFinding};
        let real = self.real.as_ref();
        RunFindings {
            tracking: Some(TrackingFinding { after_s: self.tracking.after_s, max_abs_joint_error_m: self.tracking.max_abs_joint_error_m, ended_at_s: self.ended_at_s }),
            stop: self.stop_reason().map(|r| StopFinding { reason: r.to_string(), attribution: real.and_then(|r| r.stop_attribution.clone()) }),
            steal_percent: real.and_then(|r| r.steal_percent),
            probes: real.map(|r| r.probes.clone()).unwrap_or_default(),
            overrun_bursts: real.and_then(|r| r.overrun_bursts.clone()).unwrap_or_default(),
            slowest_cycle: real.and_then(|r| r.slowest_cycle.as_ref()).map(SlowestCycle::words),
            preflight: real.and_then(|r| r.preflight.as_ref()).map(|p| p.verdict()),
        }
    }
}

impl BusLoopSummary {
    pub fn of(out: &LoopOutcome, undecoded_frames: u64, injected_faults: Option<FaultCounters>, shutdown_errors: Vec<String>) -> BusLoopSummary {
        BusLoopSummary {
            overruns: out.overruns,
            missed_feedback: out.counts.missed_feedback,
            late_feedback: out.counts.late_feedback,
            completed: out.stop.is_none(),
            stop_reason: out.stop_reason(),
            stop_cause: out.stop_cause(),
            emcy_received: out.counts.emcy_received,
            undecoded_frames,
            injected_faults,
            latency_us: out.latencies.percentiles(),
            shutdown_errors,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The summary reads back as it was written, every part present or absent as it was.
    #[test]
    fn a_summary_round_trips_through_json_with_its_parts() {
        let mut m = TrackingMetrics::new(1.0);
        let offline = RunSummary { conditions: Some(SimConditions { feedback_delay_cycles: 0.3, plant_mass_scale: 1.0, quantised: true, smooth_corners_s: None, replay: None, actuator: None }), ..RunSummary::new("ftsm", 6.0, 1000.0, 628, &m) };
        let text = serde_json::to_string(&offline).unwrap();
        let back: RunSummary = serde_json::from_str(&text).unwrap();
        assert_eq!(back, offline);
        assert!(back.bus_loop.is_none() && back.real.is_none() && back.modelled.is_none());
        // No data before the window: null maxima, not zeros.
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert!(v["max_abs_joint_error_m"].is_null() && v["cycles"] == 628, "{v}");
        m.samples = 5;
        let out = LoopOutcome::new();
        let on_bus = RunSummary { bus_loop: Some(BusLoopSummary::of(&out, 3, None, vec![])), ..RunSummary::new("pid", 6.0, 1000.0, 6000, &m) };
        let back: RunSummary = serde_json::from_str(&serde_json::to_string(&on_bus).unwrap()).unwrap();
        assert_eq!(back, on_bus);
        assert_eq!(back.bus_loop.unwrap().undecoded_frames, 3);
    }

    /// A recording's `/log` reads the bursts and the stop where a RunSummary's JSON has them.
    fn recorded_end_tells_the_bursts_and_the_stop(real: &RunSummary) {
        let stopped = RunSummary { bus_loop: Some(BusLoopSummary { stop_reason: Some("node 2: EMCY".into()), ..bus_loop() }), ..real.clone() };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        let setup = hil_report::recording::RecordingSetup { rig: bridge::Rig::paper(), bus: bridge::canopen::BusConfig::default_six(), node: "test".into(), timed: true };
        let rec = hil_report::recording::RunRecorder::create(&hil_report::recording::Outputs { mcap: Some(&path), live: None }, setup).unwrap();
        rec.finish(0, 1_000_000, 6_000_000_000, &serde_json::to_value(&stopped).unwrap(), None).unwrap();
        let log: Vec<String> = hil_report::mcap::read_messages(&std::fs::read(&path).unwrap()).unwrap().into_iter().filter(|(t, _, _)| t == "/log").map(|(_, _, m)| m["message"].as_str().unwrap().to_string()).collect();
        assert!(log.iter().any(|l| l.starts_with("overrun, cycles 71")), "{log:?}");
        assert_eq!(log.last().map(String::as_str), Some("ended early in the safe state after 6000 cycles: node 2: EMCY"), "{log:?}");
    }

    fn bus_loop() -> BusLoopSummary {
        BusLoopSummary::of(&LoopOutcome::new(), 0, Some(FaultCounters { sent: 9, dropped: 1, ..FaultCounters::default() }), vec!["node 3: send failed".into()])
    }

    /// Every part of a real-time run and of a modelled run reads back whole: no part takes a
    /// key that belongs to another.
    #[test]
    fn real_and_modelled_summaries_round_trip_with_every_part() {
        let mut m = TrackingMetrics::new(1.0);
        m.samples = 10;
        let real = RunSummary {
            bus_loop: Some(bus_loop()),
            real: Some(RealBusSummary {
                bus: "udp".into(),
                lockstep: false,
                boot_wall_s: 0.02,
                cyclic_wall_s: 6.01,
                overrun_cycles: vec![71, 72],
                overrun_ranges: vec![(71, 72)],
                missed_periods: 1,
                overrun_bursts: Some(vec![OverrunBurst { first: 71, last: 72, cause: bridge::stall_probe::BurstCause::Host, probe_held_us: Some(9800.0), probe_slowed_us: None }]),
                probes: vec![ProbeFigures { cpu: Some(1), priority: Some(81), wakeup: Default::default(), over_3ms: 2, stalls_over_0_5ms: 5, slow_wakeups: 0, work_fastest_us: 5.0 }],
                steal_percent: Some(0.5),
                stop_attribution: None,
                stop_at_ns: None,
                slowest_cycle: Some(SlowestCycle { cycle: 71, wake_late_us: 30.0, before_sync_us: 50.0, feedback_wait_us: 120.0, supervise_us: 1.0, compute_us: 25.0, write_us: 2500.0, total_us: 2726.0 }),
                bus_errors: 0,
                queue_full_waits: 0,
                telemetry: Some(TelemetryCounts { service: "hexapod/paper/controller".into(), published: 6000, dropped: 0, failed: 0 }),
                realtime: RtSetup { fifo_priority: Some(80), memory_locked: true, cpu: None, cpu_dma_latency_zero: true, kept_awake: vec![0, 1], warnings: vec![] },
                preflight: Some(Preflight { seconds: 1.0, cpus: 2, priority: Some(81), period_us: 1000.0, wakeup_p99_us: 42.0, wakeup_max_us: 256.0, late_fraction: 0.0, fit: true }),
            }),
            ..RunSummary::new("ftsm", 6.0, 1000.0, 6000, &m)
        };
        let back: RunSummary = serde_json::from_str(&serde_json::to_string(&real).unwrap()).unwrap();
        assert_eq!(back, real);
        recorded_end_tells_the_bursts_and_the_stop(&real);
        let modelled = RunSummary {
            conditions: Some(SimConditions { feedback_delay_cycles: 0.0, plant_mass_scale: 1.0, quantised: true, smooth_corners_s: Some(0.05), replay: None, actuator: None }),
            bus_loop: Some(bus_loop()),
            modelled: Some(ModelledBusSummary {
                bus_model: "fd:1000000:5000000".into(),
                bus_load: 0.6,
                bus_load_per_bus: vec![0.6],
                frames_per_bus: vec![79526],
                missed_feedback_by_node: vec![NodeCount { node: 1, missed: 0 }],
                feedback_deadline: 0.8,
                startup_s: 0.11,
                drive_faults: 0,
                drive_error: None,
                drive_queue_full: 0,
                bit_errors: vec![0],
                error_states: vec![ErrorStateChange { bus: 0, node: 3, state: bridge::bus_model::ErrorState::Passive, t_s: 1.5 }],
            }),
            ..RunSummary::new("ftsm", 6.0, 1000.0, 6000, &m)
        };
        let back: RunSummary = serde_json::from_str(&serde_json::to_string(&modelled).unwrap()).unwrap();
        assert_eq!(back, modelled);
    }
}
