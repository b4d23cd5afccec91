//! The one control loop, for the simulation, lockstep and real time alike:
//!
//! wait → read → supervise → compute → write → record
//!
//! `wait` and `read`/`write` are the port's (the in-process plant, the bus in lockstep, the bus in
//! real time, or nothing at all); `supervise` is the pure [`Supervisor`]; `compute` is the law
//! through [`ControlCycle`]; `record` is the cycle's metrics, the latency histograms and one
//! telemetry sample, after the write (nothing in it changes what the drives get). Nothing
//! here allocates after the caller built the outcome, and nothing blocks but the port, which
//! waits only with a deadline.

use std::sync::atomic::{AtomicBool, Ordering};

use bridge::telemetry::{flag, ControllerSample};
use bridge::timing::{self as rt, Latencies};
use bridge::loop_timing::{ControllerCycleTiming, ControllerTimingRecord};
use bridge::LEGS;

use crate::cycle::ControlCycle;
use crate::laws::Measurement;
use crate::port::{PlantPort, PortKind, Readings, Wake};
use crate::supervisor::{Stop, StopCause, Supervisor, SupervisorCounts};

/// Most overrunning cycles listed by index (all are counted).
pub const MAX_LISTED_OVERRUNS: usize = 1000;
/// Most runs of consecutive overrunning cycles kept (a run of 6000 cycles has at most 3000).
pub const MAX_OVERRUN_RANGES: usize = 100_000;

/// Where one cycle's time went (ns, the port's clock): to tell, of a slow cycle, the part the
/// OS took (a late wake-up, a send or receive held in the kernel) from the law's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct CycleParts {
    pub cycle: u64,
    /// Woke this long after its scheduled start.
    pub wake_late_ns: u64,
    /// Woke → SYNC out: frames queued since the last cycle read, guarding, the SYNC's send.
    pub before_sync_ns: u64,
    /// SYNC out → the reading ended (the feedback's wait, up to its deadline).
    pub feedback_wait_ns: u64,
    /// The reading's end → the law's start (the supervisor).
    pub supervise_ns: u64,
    pub compute_ns: u64,
    /// The law's end → the last RPDO1 out (the commands' send).
    pub write_ns: u64,
    /// Woke → the last RPDO1 out.
    pub total_ns: u64,
}

/// What a run of the loop did. Allocated by the caller before the first cycle.
pub struct LoopOutcome {
    /// Cycles that completed (the index of the cycle that stopped the run, if one did).
    pub cycles_run: u64,
    pub overruns: u64,
    pub overrun_cycles: Vec<u64>,
    /// Every run of consecutive overrunning (or missed) cycles, first and last.
    pub overrun_ranges: Vec<(u64, u64)>,
    /// Periods that went by without a cycle (a stall longer than a period), counted as overruns.
    pub missed_periods: u64,
    /// When cycle 0 was scheduled (the port's clock, ns): cycle k is scheduled a k periods later.
    pub first_scheduled_ns: Option<u64>,
    pub latencies: Latencies,
    /// Why the loop ended early (None: it ran all its cycles).
    pub stop: Option<Stop>,
    /// When it stopped (the port's clock, ns). Not the scheduled start of cycle `cycles_run`:
    /// after a stall of several periods the stopping cycle is that many periods later, and a
    /// window before the stop placed by `cycles_run` missed the stall that caused it (seen: a
    /// 15 ms hold that ended in a stop was judged "held only 0.2 ms").
    pub stopped_at_ns: Option<u64>,
    pub counts: SupervisorCounts,
    /// The last cycle in which every drive's feedback came in.
    pub last_complete_cycle: Option<u64>,
    /// Periods a stall took whole since that cycle: cycle indices advanced by them, but no cycle
    /// ran (the supervisor counts cycles that ran).
    pub missed_since_complete: u64,
    /// The longest cycle (woke → last RPDO1 out) and where its time went.
    pub slowest_cycle: Option<CycleParts>,
    /// Each paced cycle's instants relative to its scheduled start, up to the capacity reserved
    /// (`recording_timing`): the replay's input (`bridge::loop_timing`).
    pub timing: Vec<ControllerCycleTiming>,
}

impl LoopOutcome {
    pub fn new() -> LoopOutcome {
        LoopOutcome {
            cycles_run: 0,
            overruns: 0,
            overrun_cycles: Vec::with_capacity(MAX_LISTED_OVERRUNS),
            overrun_ranges: Vec::with_capacity(MAX_OVERRUN_RANGES),
            missed_periods: 0,
            first_scheduled_ns: None,
            latencies: Latencies::new(),
            stop: None,
            stopped_at_ns: None,
            counts: SupervisorCounts::default(),
            last_complete_cycle: None,
            missed_since_complete: 0,
            slowest_cycle: None,
            timing: Vec::new(),
        }
    }

    /// Records the instants of up to `cycles` paced cycles (room reserved now).
    pub fn recording_timing(mut self, cycles: u64) -> LoopOutcome {
        self.timing = Vec::with_capacity(cycles as usize);
        self
    }

    /// The recorded cycles as a timing file's contents (None: no cycle was paced).
    pub fn timing_record(&self, period_ns: u64) -> Option<ControllerTimingRecord> {
        Some(ControllerTimingRecord { t0_ns: self.first_scheduled_ns?, period_ns, cycles: self.timing.clone() })
    }

    /// Counts cycle `k` as overrun (listed, and in its range of consecutive ones).
    fn overrun(&mut self, k: u64) {
        self.overruns += 1;
        if self.overrun_cycles.len() < self.overrun_cycles.capacity() {
            self.overrun_cycles.push(k);
        }
        let room = self.overrun_ranges.len() < self.overrun_ranges.capacity();
        match self.overrun_ranges.last_mut() {
            Some(r) if r.1 + 1 == k => r.1 = k,
            _ if room => self.overrun_ranges.push((k, k)),
            _ => {}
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

/// What the loop runs: the control cycle (law, reference, metrics), the supervisor that judges
/// each cycle's readings, and what the law holds for a leg whose first feedback is missing.
pub struct LoopController<'a> {
    pub cycle: &'a mut ControlCycle,
    pub supervisor: &'a mut Supervisor,
    pub initial: Measurement,
}

/// How long the loop runs: cycles 0..`cycles`, or until `stop` is set.
#[derive(Clone, Copy)]
pub struct LoopBounds<'a> {
    pub cycles: u64,
    pub stop: &'a AtomicBool,
}

/// Runs the controller on `port` within `bounds` (or until a stop), filling `out`. `telemetry`
/// gets one sample per cycle and a last one flagged `FINAL` (with the index after the last
/// cycle); it must not block or allocate either.
pub fn run_loop<P: PlantPort + ?Sized>(port: &mut P, controller: LoopController<'_>, bounds: LoopBounds<'_>, out: &mut LoopOutcome, telemetry: &mut dyn FnMut(&ControllerSample)) {
    let LoopController { cycle, supervisor, initial } = controller;
    let cycles = bounds.cycles;
    let kind_flag = if port.kind() == PortKind::Lockstep { flag::LOCKSTEP } else { 0 };
    let mut record = LoopRecorder::new(out, telemetry, cycle.period_ns(), kind_flag);
    let mut held = initial;
    let mut readings = Readings::empty(0);
    let mut next = 0;
    while next < cycles {
        if bounds.stop.load(Ordering::Relaxed) {
            record.stop(Stop::Signal);
            break;
        }
        // wait
        let wake = port.wait(next);
        record.missed(next..wake.cycle.min(cycles), cycle);
        let k = wake.cycle;
        next = k + 1;
        if k >= cycles {
            break;
        }
        record.woke(wake);
        // read
        if let Err(source) = port.read(k, &mut readings) {
            record.stop(Stop::Port { cycle: k, source });
            break;
        }
        // supervise
        let fresh = match supervisor.supervise(k, &readings, &mut held) {
            Ok(f) => f,
            Err(s) => {
                record.stop(s);
                break;
            }
        };
        record.supervised(k, &fresh, &readings);
        // compute
        let compute_start = port.now_ns();
        let law = match cycle.compute_latched(k, readings.latched_cycle, readings.latched_lead_s, readings.actuation_lag_s, &held) {
            Ok(o) => o,
            Err(e) => {
                record.stop(Stop::Law(e));
                break;
            }
        };
        port.compute_done();
        record.computed(compute_start, port.now_ns());
        // write
        if let Err(source) = port.write(k, &law.forces) {
            record.stop(Stop::Port { cycle: k, source });
            break;
        }
        // record: the cycle's metrics, then its moments and telemetry sample
        let written_ns = port.now_ns();
        if let Err(e) = cycle.record_computed() {
            record.stop(Stop::Law(e));
            break;
        }
        record.written(k, written_ns, &readings, cycle, supervisor.counts);
    }
    record.finish(|| port.now_ns(), supervisor.counts, cycle);
}

/// The loop's instrumentation, beside it: the latency histograms, overruns, the slowest cycle,
/// the timing record and one telemetry sample per cycle, each taken at its moment of the cycle
/// (woke → supervised → computed → written). Allocates nothing.
struct LoopRecorder<'a> {
    out: &'a mut LoopOutcome,
    telemetry: &'a mut dyn FnMut(&ControllerSample),
    period_ns: u64,
    /// `flag::LOCKSTEP` on a lockstep port, on every sample.
    kind_flag: u32,
    previous_wake: Option<u64>,
    /// This cycle's moments (the port's clock, ns) and what the supervisor found.
    wake: Wake,
    period_of_this_cycle: u64,
    compute_start: u64,
    compute_end: u64,
    fresh: [bool; LEGS],
    complete: bool,
}

impl<'a> LoopRecorder<'a> {
    fn new(out: &'a mut LoopOutcome, telemetry: &'a mut dyn FnMut(&ControllerSample), period_ns: u64, kind_flag: u32) -> LoopRecorder<'a> {
        let wake = Wake { scheduled_ns: None, woke_ns: 0, cycle: 0 };
        LoopRecorder { out, telemetry, period_ns, kind_flag, previous_wake: None, wake, period_of_this_cycle: 0, compute_start: 0, compute_end: 0, fresh: [false; LEGS], complete: false }
    }

    fn stop(&mut self, stop: Stop) {
        self.out.stop = Some(stop);
    }

    /// A stall of a period or more: the periods it took are missed (overruns), not caught up;
    /// each still gets its telemetry sample, so a monitor sees the sequence whole.
    fn missed(&mut self, missed: std::ops::Range<u64>, cycle: &ControlCycle) {
        for k in missed {
            let out = &mut *self.out;
            out.missed_periods += 1;
            out.missed_since_complete += 1;
            out.overrun(k);
            (self.telemetry)(&ControllerSample {
                cycle: k,
                t_s: cycle.time_of(k),
                nominal_period_ns: self.period_ns,
                missed_feedback_total: out.counts.missed_feedback,
                overruns_total: out.overruns,
                bus_errors_total: out.counts.bus_errors,
                flags: flag::OVERRUN | flag::MISSED_PERIOD | self.kind_flag,
                ..ControllerSample::default()
            });
        }
    }

    /// The cycle woke: when cycle 0 was scheduled, the wake-up's lateness and the period.
    fn woke(&mut self, wake: Wake) {
        let out = &mut *self.out;
        if out.first_scheduled_ns.is_none() {
            out.first_scheduled_ns = wake.scheduled_ns.map(|s| s.saturating_sub(wake.cycle * self.period_ns));
        }
        self.period_of_this_cycle = self.previous_wake.map_or(0, |p| wake.woke_ns.saturating_sub(p));
        if let Some(scheduled) = wake.scheduled_ns {
            rt::record(&mut out.latencies.wakeup, wake.woke_ns.saturating_sub(scheduled));
            if self.previous_wake.is_some() {
                rt::record(&mut out.latencies.period, self.period_of_this_cycle);
            }
        }
        self.previous_wake = Some(wake.woke_ns);
        self.wake = wake;
    }

    /// The supervisor passed the readings: a cycle with every leg's feedback, and its round trip.
    fn supervised(&mut self, k: u64, fresh: &[bool; LEGS], readings: &Readings) {
        self.fresh = *fresh;
        self.complete = fresh.iter().all(|f| *f);
        if self.complete {
            self.out.last_complete_cycle = Some(k);
            self.out.missed_since_complete = 0;
            if let Some(rtt) = readings.bus_rtt_ns {
                rt::record(&mut self.out.latencies.bus_rtt, rtt);
            }
        }
    }

    fn computed(&mut self, start_ns: u64, end_ns: u64) {
        (self.compute_start, self.compute_end) = (start_ns, end_ns);
        rt::record(&mut self.out.latencies.compute, end_ns - start_ns);
    }

    /// The commands are out (at `end`): the cycle's time and where it went, its timing record,
    /// whether it overran, and its telemetry sample.
    fn written(&mut self, k: u64, end: u64, readings: &Readings, cycle: &ControlCycle, counts: SupervisorCounts) {
        let (wake, out) = (self.wake, &mut *self.out);
        let (compute_start, compute_end) = (self.compute_start, self.compute_end);
        rt::record(&mut out.latencies.cycle, end.saturating_sub(wake.woke_ns));
        if out.slowest_cycle.is_none_or(|c| end.saturating_sub(wake.woke_ns) > c.total_ns) {
            let sync_sent = readings.sync_sent_ns.unwrap_or(wake.woke_ns);
            out.slowest_cycle = Some(CycleParts {
                cycle: k,
                wake_late_ns: wake.scheduled_ns.map_or(0, |s| wake.woke_ns.saturating_sub(s)),
                before_sync_ns: sync_sent.saturating_sub(wake.woke_ns),
                feedback_wait_ns: readings.now_ns.saturating_sub(sync_sent),
                supervise_ns: compute_start.saturating_sub(readings.now_ns),
                compute_ns: compute_end - compute_start,
                write_ns: end.saturating_sub(compute_end),
                total_ns: end.saturating_sub(wake.woke_ns),
            });
        }
        let missing_legs = (0..LEGS).filter(|&l| !self.fresh[l]).fold(0u8, |m, l| m | 1 << l);
        if let Some(scheduled) = wake.scheduled_ns.filter(|_| out.timing.len() < out.timing.capacity()) {
            let since = |ns: u64| ns as i64 - scheduled as i64;
            out.timing.push(ControllerCycleTiming {
                cycle: k,
                sync_sent_ns: since(readings.sync_sent_ns.unwrap_or(wake.woke_ns)),
                feedback_in_ns: since(readings.now_ns),
                commands_sent_ns: since(end),
                told_age_ns: (cycle.last_feedback_age_s * 1e9).round() as i64,
                missing_legs,
            });
        }
        let overrun = wake.scheduled_ns.is_some_and(|s| end > s + self.period_ns);
        if overrun {
            out.overrun(k);
        }
        out.cycles_run = k + 1;
        out.counts = counts;
        let complete = self.complete;
        let mut sample = ControllerSample {
            cycle: k,
            t_s: cycle.time_of(k),
            wakeup_ns: wake.scheduled_ns.map_or(0, |s| wake.woke_ns.saturating_sub(s)),
            period_ns: self.period_of_this_cycle,
            compute_ns: compute_end - compute_start,
            bus_rtt_ns: if complete { readings.bus_rtt_ns.unwrap_or(0) } else { 0 },
            cycle_ns: end.saturating_sub(wake.woke_ns),
            nominal_period_ns: self.period_ns,
            missed_feedback_total: out.counts.missed_feedback,
            overruns_total: out.overruns,
            bus_errors_total: out.counts.bus_errors,
            missing_legs: missing_legs.into(),
            flags: if overrun { flag::OVERRUN } else { 0 } | if complete { 0 } else { flag::FEEDBACK_MISSING } | self.kind_flag,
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
        (self.telemetry)(&sample);
    }

    /// The loop ended: when it stopped (`now_ns`, asked only of a stopped run), the supervisor's
    /// counts, and the last sample, flagged `FINAL`.
    fn finish(self, now_ns: impl FnOnce() -> u64, counts: SupervisorCounts, cycle: &ControlCycle) {
        let out = self.out;
        if out.stop.is_some() {
            out.stopped_at_ns = Some(now_ns());
        }
        out.counts = counts;
        let last = ControllerSample {
            cycle: out.cycles_run,
            t_s: cycle.time_of(out.cycles_run),
            nominal_period_ns: self.period_ns,
            missed_feedback_total: out.counts.missed_feedback,
            overruns_total: out.overruns,
            bus_errors_total: out.counts.bus_errors,
            stop_cause: out.stop_cause().map_or(0, |c| c as u32),
            flags: flag::FINAL | if out.stop.is_some() { flag::SAFE_STOP } else { 0 } | self.kind_flag,
            ..ControllerSample::default()
        };
        (self.telemetry)(&last);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::port::{PeriodClock, PortError};
    use nalgebra::Vector6;

    /// The simulated plant behind a virtual period clock that the test stalls once.
    struct StallingPort {
        plant: crate::sim::SimulatedPlant,
        clock: PeriodClock,
        now_ns: u64,
        stall_at: u64,
        stall_ns: u64,
        ran: Vec<u64>,
        fail_read_at: Option<u64>,
        fail_write_at: Option<u64>,
    }

    impl PlantPort for StallingPort {
        fn kind(&self) -> PortKind {
            PortKind::RealTime
        }
        fn wait(&mut self, cycle: u64) -> Wake {
            if cycle == self.stall_at {
                self.now_ns += self.stall_ns;
            }
            let k = self.clock.resume_at(cycle, self.now_ns);
            self.now_ns = self.now_ns.max(self.clock.start_of(k));
            self.ran.push(k);
            Wake { scheduled_ns: Some(self.clock.start_of(k)), woke_ns: self.now_ns, cycle: k }
        }
        fn read(&mut self, cycle: u64, r: &mut Readings) -> Result<(), PortError> {
            if self.fail_read_at == Some(cycle) {
                return Err(PortError::Receive(bridge::transport::TransportError::QueueFull { bus: "test".into(), waited_us: 0 }));
            }
            self.plant.read(cycle, r)
        }
        fn write(&mut self, cycle: u64, forces: &Vector6<f64>) -> Result<(), PortError> {
            if self.fail_write_at == Some(cycle) {
                return Err(PortError::Receive(bridge::transport::TransportError::QueueFull { bus: "test".into(), waited_us: 0 }));
            }
            self.plant.write(cycle, forces)
        }
        fn now_ns(&self) -> u64 {
            self.now_ns
        }
    }

    /// 30 cycles of PID on the simulated plant, 1 ms periods from 1 ms, stalled 5.5 periods as
    /// cycle 10 is waited for (10 to 15.5 ms); the read of cycle `fail_read_at` fails.
    fn run_stalled(fail_read_at: Option<u64>, telemetry: &mut dyn FnMut(&ControllerSample)) -> (StallingPort, LoopOutcome) {
        let (port, out, _) = run_failing(fail_read_at, None, telemetry);
        (port, out)
    }

    /// As `run_stalled`, the write of cycle `fail_write_at` failing too; the control cycle with
    /// its trace.
    fn run_failing(fail_read_at: Option<u64>, fail_write_at: Option<u64>, telemetry: &mut dyn FnMut(&ControllerSample)) -> (StallingPort, LoopOutcome, ControlCycle) {
        let mut cycle = ControlCycle::new(bridge::Rig::paper(), crate::laws::Law::new(crate::laws::LawKind::Pid, &crate::gains::Gains::paper(), &bridge::Rig::paper()), crate::trajectory::PaperTrajectory::new(None), 1e-3, 1.0).with_trace(30);
        let initial = hexapod_plant::dynamics::PlantState::at_rest(cycle.trajectory.pose(0.0).pose);
        let plant = crate::sim::SimulatedPlant::new(&cycle.rig, initial, cycle.period_s, crate::sim::SimOptions::default()).unwrap();
        let clock = PeriodClock::starting_after(0, 1_000_000);
        let mut port = StallingPort { plant, clock, now_ns: 0, stall_at: 10, stall_ns: 5_500_000, ran: Vec::new(), fail_read_at, fail_write_at };
        let mut supervisor = crate::sim::supervisor_for(&cycle);
        let mut out = LoopOutcome::new();
        let initial = crate::bus_port::initial_measurement(&cycle);
        let controller = LoopController { cycle: &mut cycle, supervisor: &mut supervisor, initial };
        run_loop(&mut port, controller, LoopBounds { cycles: 30, stop: &AtomicBool::new(false) }, &mut out, telemetry);
        (port, out, cycle)
    }

    /// A cycle's metrics and trace row are taken after its commands are out (off the way from
    /// feedback to command): a cycle whose write failed computed its law but left no row, no
    /// metric sample and no telemetry sample of its own.
    #[test]
    fn a_cycles_record_follows_its_commands_out() {
        let mut seen = Vec::new();
        let (_, out, cycle) = run_failing(None, Some(7), &mut |s| seen.push(s.cycle));
        assert!(matches!(out.stop, Some(Stop::Port { cycle: 7, .. })), "{:?}", out.stop_reason());
        assert_eq!(cycle.trace().iter().map(|r| r.cycle).collect::<Vec<_>>(), (0..7).collect::<Vec<_>>());
        assert_eq!(cycle.last.map(|r| r.cycle), Some(6));
        assert_eq!(seen, [0, 1, 2, 3, 4, 5, 6, 7], "samples of cycles 0-6, then the final one (index 7)");
    }

    /// A stall of 5.5 periods after cycle 9 began (at 10 ms, to 15.5 ms): cycles 10–14, due at
    /// 11–15 ms, are missed and counted as one range of overruns, and the loop resumes on the
    /// grid with cycle 15 at 16 ms — no burst of back-to-back catch-up cycles.
    #[test]
    fn a_stall_longer_than_a_period_skips_to_the_grid_instead_of_catching_up() {
        let mut seen = Vec::new();
        let (port, out) = run_stalled(None, &mut |s| seen.push((s.cycle, s.flags)));
        let cycles_seen: Vec<u64> = seen.iter().map(|s| s.0).collect();
        assert_eq!(cycles_seen, (0..=30).collect::<Vec<_>>(), "one sample per period, then the final one");
        assert!(seen[10..15].iter().all(|s| s.1 & bridge::telemetry::flag::MISSED_PERIOD != 0));
        assert!(out.stop.is_none(), "{:?}", out.stop_reason());
        assert_eq!(&port.ran[8..12], [8, 9, 15, 16], "{:?}", port.ran);
        assert_eq!(out.missed_periods, 5);
        assert_eq!(out.overrun_ranges, [(10, 14)]);
        assert_eq!(out.overruns, 5);
        assert_eq!(out.cycles_run, 30);
        assert_eq!(out.first_scheduled_ns, Some(1_000_000));
    }

    /// A stall of 5.5 periods, and the cycle after it stops the run: the stop's instant is that
    /// cycle's (16 ms), not the start of the cycle after the last completed one (10 ms), so
    /// the stall lies inside the ten periods before the stop that attribution looks at.
    #[test]
    fn a_stop_after_a_stall_is_placed_at_the_stopping_cycle_not_after_the_last_completed_one() {
        let (_, out) = run_stalled(Some(15), &mut |_| {});
        assert!(matches!(out.stop, Some(Stop::Port { cycle: 15, .. })), "{:?}", out.stop_reason());
        assert_eq!(out.cycles_run, 10, "cycles 0-9 completed");
        assert_eq!(out.stopped_at_ns, Some(16_000_000), "cycle 15 (scheduled at 16 ms) stopped the run");
        let naive = out.first_scheduled_ns.unwrap() + out.cycles_run * 1_000_000;
        assert!(naive + 5_000_000 <= out.stopped_at_ns.unwrap(), "placed by cycles_run the stop would be {naive} ns, before the stall");
    }
}
