//! The one control loop, for the simulation, lockstep and real time alike:
//!
//! wait → read → supervise → compute → write → record
//!
//! `wait` and `read`/`write` are the port's (the in-process plant, the bus in lockstep, the bus in
//! real time, or nothing at all); `supervise` is the pure [`Supervisor`]; `compute` is the law
//! through [`ControlCycle`]; `record` is the latency histograms and one telemetry sample. Nothing
//! here allocates after the caller built the outcome, and nothing blocks but the port, which
//! waits only with a deadline.

use std::sync::atomic::{AtomicBool, Ordering};

use bridge::telemetry::{flag, ControllerSample};
use bridge::timing::{self as rt, Latencies};
use bridge::LEGS;

use crate::cycle::ControlCycle;
use crate::laws::Measurement;
use crate::port::{PlantPort, PortKind, Readings};
use crate::supervisor::{Stop, StopCause, Supervisor, SupervisorCounts};

/// Most overrunning cycles listed by index (all are counted).
pub const MAX_LISTED_OVERRUNS: usize = 1000;

/// What a run of the loop did. Allocated by the caller before the first cycle.
pub struct LoopOutcome {
    /// Cycles that completed (the index of the cycle that stopped the run, if one did).
    pub cycles_run: u64,
    pub overruns: u64,
    pub overrun_cycles: Vec<u64>,
    pub latencies: Latencies,
    /// Why the loop ended early (None: it ran all its cycles).
    pub stop: Option<Stop>,
    pub counts: SupervisorCounts,
    /// The last cycle in which every drive's feedback came in.
    pub last_complete_cycle: Option<u64>,
}

impl LoopOutcome {
    pub fn new() -> LoopOutcome {
        LoopOutcome {
            cycles_run: 0,
            overruns: 0,
            overrun_cycles: Vec::with_capacity(MAX_LISTED_OVERRUNS),
            latencies: Latencies::new(),
            stop: None,
            counts: SupervisorCounts::default(),
            last_complete_cycle: None,
        }
    }

    pub fn stop_cause(&self) -> Option<StopCause> {
        self.stop.as_ref().map(Stop::cause)
    }

    /// The stop as text (allocates: for reports after the run).
    pub fn stop_reason(&self) -> Option<String> {
        self.stop.as_ref().map(|s| s.to_string())
    }
}

impl Default for LoopOutcome {
    fn default() -> LoopOutcome {
        LoopOutcome::new()
    }
}

/// Runs cycles 0..`cycles` (or until a stop) on `port`. `initial` is what the law holds for a leg
/// whose first feedback is missing. `telemetry` gets one sample per cycle and a last one flagged
/// `FINAL` (with the index after the last cycle); it must not block or allocate either.
#[allow(clippy::too_many_arguments)]
pub fn run_loop<P: PlantPort + ?Sized>(
    port: &mut P,
    cycle: &mut ControlCycle,
    supervisor: &mut Supervisor,
    initial: Measurement,
    cycles: u64,
    stop: &AtomicBool,
    out: &mut LoopOutcome,
    telemetry: &mut dyn FnMut(&ControllerSample),
) {
    let period_ns = cycle.period_ns();
    let kind_flag = if port.kind() == PortKind::Lockstep { flag::LOCKSTEP } else { 0 };
    let mut held = initial;
    let mut readings = Readings::empty(0);
    let mut previous_wake: Option<u64> = None;
    for k in 0..cycles {
        if stop.load(Ordering::Relaxed) {
            out.stop = Some(Stop::Signal);
            break;
        }
        // wait
        let wake = port.wait(k);
        let period_of_this_cycle = previous_wake.map_or(0, |p| wake.woke_ns.saturating_sub(p));
        if let Some(scheduled) = wake.scheduled_ns {
            rt::record(&mut out.latencies.wakeup, wake.woke_ns.saturating_sub(scheduled));
            if previous_wake.is_some() {
                rt::record(&mut out.latencies.period, period_of_this_cycle);
            }
        }
        previous_wake = Some(wake.woke_ns);
        // read
        if let Err(source) = port.read(k, &mut readings) {
            out.stop = Some(Stop::Port { cycle: k, source });
            break;
        }
        // supervise
        let fresh = match supervisor.supervise(k, &readings, &mut held) {
            Ok(f) => f,
            Err(s) => {
                out.stop = Some(s);
                break;
            }
        };
        let complete = fresh.iter().all(|f| *f);
        if complete {
            out.last_complete_cycle = Some(k);
            if let Some(rtt) = readings.bus_rtt_ns {
                rt::record(&mut out.latencies.bus_rtt, rtt);
            }
        }
        // compute
        let compute_start = port.now_ns();
        let law = match cycle.compute(k, readings.latched_cycle, &held) {
            Ok(o) => o,
            Err(e) => {
                out.stop = Some(Stop::Law(e));
                break;
            }
        };
        port.compute_done();
        let compute_end = port.now_ns();
        rt::record(&mut out.latencies.compute, compute_end - compute_start);
        // write
        if let Err(source) = port.write(k, &law.forces) {
            out.stop = Some(Stop::Port { cycle: k, source });
            break;
        }
        // record
        let end = port.now_ns();
        rt::record(&mut out.latencies.cycle, end.saturating_sub(wake.woke_ns));
        let overrun = wake.scheduled_ns.is_some_and(|s| end > s + period_ns);
        if overrun {
            out.overruns += 1;
            if out.overrun_cycles.len() < out.overrun_cycles.capacity() {
                out.overrun_cycles.push(k);
            }
        }
        out.cycles_run = k + 1;
        out.counts = supervisor.counts;
        let mut sample = ControllerSample {
            cycle: k,
            t_s: cycle.time_of(k),
            wakeup_ns: wake.scheduled_ns.map_or(0, |s| wake.woke_ns.saturating_sub(s)),
            period_ns: period_of_this_cycle,
            compute_ns: compute_end - compute_start,
            bus_rtt_ns: if complete { readings.bus_rtt_ns.unwrap_or(0) } else { 0 },
            cycle_ns: end.saturating_sub(wake.woke_ns),
            nominal_period_ns: period_ns,
            missed_feedback_total: out.counts.missed_feedback,
            overruns_total: out.overruns,
            bus_errors_total: out.counts.bus_errors,
            missing_legs: (0..LEGS).filter(|&l| !fresh[l]).fold(0, |m, l| m | 1 << l),
            flags: if overrun { flag::OVERRUN } else { 0 } | if complete { 0 } else { flag::FEEDBACK_MISSING } | kind_flag,
            ..ControllerSample::default()
        };
        if let Some(r) = &cycle.last {
            sample.q = r.q.into();
            sample.qd = r.qd.into();
            sample.q_desired = r.q_desired.into();
            sample.joint_error = r.joint_error.into();
            sample.sync_error = r.sync_error.into();
            sample.sliding = r.sliding.into();
            sample.forces = r.forces.into();
            sample.pose_error = r.pose_error.into();
        }
        telemetry(&sample);
    }
    out.counts = supervisor.counts;
    let last = ControllerSample {
        cycle: out.cycles_run,
        t_s: cycle.time_of(out.cycles_run),
        nominal_period_ns: period_ns,
        missed_feedback_total: out.counts.missed_feedback,
        overruns_total: out.overruns,
        bus_errors_total: out.counts.bus_errors,
        stop_cause: out.stop_cause().map_or(0, |c| c as u32),
        flags: flag::FINAL | if out.stop.is_some() { flag::SAFE_STOP } else { 0 } | kind_flag,
        ..ControllerSample::default()
    };
    telemetry(&last);
}
