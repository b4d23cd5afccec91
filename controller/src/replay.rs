//! A real-time run's timing, replayed offline: the in-process plant latches each cycle's feedback
//! at the instant the drives latched it, each leg's force acts from the instant that leg's command
//! acted, and the law is told the age it was told (`controller sim --replay-timing`). Everything
//! else is the offline simulation's (the plant, its quantisation, the reference), so what a
//! replay changes in the forces is the timing's doing; with one jitter source taken out at a time
//! (`JitterSource`) the replay says which part of the timing made how much of the chatter.

use std::collections::VecDeque;

use bridge::cia402::State;
use bridge::loop_timing::{ControllerTimingRecord, DriveSyncTiming};
use bridge::LEGS;
use nalgebra::Vector6;
use hexapod_plant::dynamics::PlantState;
use hexapod_plant::Plant;

use crate::cycle::ControlCycle;
use crate::port::{LegSample, PlantPort, PortError, PortKind, Readings, Wake};
use crate::sim::{SimError, SimOptions};

/// One cycle's instants relative to its scheduled start t_k (s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayCycle {
    /// Where the drives latched the feedback.
    pub latch_s: f64,
    /// Where the law was told the feedback was latched (the SYNC's send).
    pub told_latch_s: f64,
    /// How old the law was told its feedback is when its forces act.
    pub told_age_s: f64,
    /// When each leg's command acted (None: it never did; the leg kept its force).
    pub actuation_s: [Option<f64>; LEGS],
    /// Legs whose feedback the controller did not get (bit per leg).
    pub missing_legs: u8,
}

impl ReplayCycle {
    /// The mean lag of the commands that acted behind the latch (s).
    pub fn true_age_s(&self) -> Option<f64> {
        let (sum, n) = self.actuation_s.iter().flatten().fold((0.0, 0usize), |(s, n), a| (s + (a - self.latch_s), n + 1));
        (n > 0).then(|| sum / n as f64)
    }
}

/// A run's timing, indexed by cycle from 0: None where the run missed the period (a stall
/// swallowed it), which the replay misses too.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayTiming {
    pub period_s: f64,
    pub cycles: Vec<Option<ReplayCycle>>,
}

/// A part of a real-time run's timing that a replay can take out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum JitterSource {
    /// The age told to the law varies: tell it the run's mean instead.
    ToldAge,
    /// The latch and age told to the law are not the true ones: tell it the true ones (of each
    /// cycle).
    AgeError,
    /// The latch's instant varies (the SYNC's lateness): latch, and tell the law so, at the
    /// run's mean offsets from t_k; the commands keep their lag behind the latch.
    Latch,
    /// The commands' lag behind the latch varies: each acts at the run's mean lag.
    Actuation,
    /// The force command's resolution (‰ of the rated force): continuous forces.
    Resolution,
    /// The run's misses (a period a stall swallowed, a leg's feedback or command that did not
    /// come): each filled in with the run's mean cycle.
    Misses,
}

impl JitterSource {
    pub const ALL: [JitterSource; 6] = [JitterSource::ToldAge, JitterSource::AgeError, JitterSource::Latch, JitterSource::Actuation, JitterSource::Resolution, JitterSource::Misses];

    pub fn name(self) -> &'static str {
        match self {
            JitterSource::ToldAge => "told-age",
            JitterSource::AgeError => "age-error",
            JitterSource::Latch => "latch",
            JitterSource::Actuation => "actuation",
            JitterSource::Resolution => "resolution",
            JitterSource::Misses => "misses",
        }
    }

    pub fn parse(text: &str) -> Result<JitterSource, String> {
        JitterSource::ALL.into_iter().find(|s| s.name() == text).ok_or_else(|| format!("{text:?}: one of {}", JitterSource::ALL.map(|s| s.name()).join(", ")))
    }
}

/// Missed periods in a row a timing file may have (the replay holds a slot for each).
pub const MAX_MISSED_PERIODS: u64 = 10_000;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayError {
    #[error("cycle {cycle} follows cycle {previous}: the controller's timing file must be in cycle order")]
    OutOfOrder { cycle: u64, previous: u64 },
    #[error("cycle {cycle}: the drives' timing has no SYNC latched within half a period of the controller's SYNC (sent at {sync_sent_ns} ns): are the two files from one run?")]
    NoDriveSync { cycle: u64, sync_sent_ns: u64 },
    #[error("cycle {cycle} follows cycle {previous}: {MAX_MISSED_PERIODS} missed periods in a row at most (a run that lost its loop that long stopped)")]
    Gap { cycle: u64, previous: i64 },
    #[error("the timing file has {have} cycles; the run needs {need}")]
    TooShort { have: usize, need: u64 },
}

/// Why a replay did not run: its timing, or the offline simulation it runs on.
#[derive(Debug, thiserror::Error)]
pub enum ReplayRunError {
    #[error("--replay-timing: {0}")]
    Timing(#[from] ReplayError),
    #[error(transparent)]
    Sim(#[from] SimError),
}

impl ReplayTiming {
    /// The run's timing from the controller's file, with the drives' instants from theirs (each
    /// cycle joined to the drives' SYNC latched nearest its send); without the drives' file the
    /// latch is taken as the SYNC's send and every command as acting when the last was sent.
    pub fn join(controller: &ControllerTimingRecord, drives: Option<&[DriveSyncTiming]>) -> Result<ReplayTiming, ReplayError> {
        let period_ns = controller.period_ns as i64;
        let mut cycles: Vec<Option<ReplayCycle>> = Vec::with_capacity(controller.cycles.len());
        let mut next_drive_sync = 0;
        for c in &controller.cycles {
            if (c.cycle as usize) < cycles.len() {
                return Err(ReplayError::OutOfOrder { cycle: c.cycle, previous: cycles.len() as u64 - 1 });
            }
            if c.cycle - cycles.len() as u64 > MAX_MISSED_PERIODS {
                return Err(ReplayError::Gap { cycle: c.cycle, previous: cycles.len() as i64 - 1 });
            }
            cycles.resize(c.cycle as usize, None);
            let start = controller.start_ns(c.cycle) as i64;
            let s = |ns: i64| ns as f64 * 1e-9;
            let (latch_ns, actuation_ns) = match drives {
                None => (c.sync_sent_ns, [Some(c.commands_sent_ns); LEGS]),
                Some(syncs) => {
                    let sync_sent = start + c.sync_sent_ns;
                    // The drives' SYNCs are in order: walk them alongside, to the nearest.
                    let distance = |i: usize| (syncs[i].latch_ns as i64 - sync_sent).abs();
                    while next_drive_sync + 1 < syncs.len() && distance(next_drive_sync + 1) <= distance(next_drive_sync) {
                        next_drive_sync += 1;
                    }
                    if next_drive_sync >= syncs.len() || distance(next_drive_sync) > period_ns / 2 {
                        return Err(ReplayError::NoDriveSync { cycle: c.cycle, sync_sent_ns: sync_sent.max(0) as u64 });
                    }
                    let d = &syncs[next_drive_sync];
                    (d.latch_ns as i64 - start, d.actuation_ns.map(|a| a.map(|a| a as i64 - start)))
                }
            };
            cycles.push(Some(ReplayCycle { latch_s: s(latch_ns), told_latch_s: s(c.sync_sent_ns), told_age_s: s(c.told_age_ns), actuation_s: actuation_ns.map(|a| a.map(s)), missing_legs: c.missing_legs }));
        }
        Ok(ReplayTiming { period_s: controller.period_ns as f64 * 1e-9, cycles })
    }

    fn mean(&self, f: impl Fn(&ReplayCycle) -> Option<f64>) -> f64 {
        let (sum, n) = self.cycles.iter().flatten().filter_map(f).fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
        if n == 0 { 0.0 } else { sum / n as f64 }
    }

    /// The run's mean age told to the law (s).
    pub fn mean_told_age_s(&self) -> f64 {
        self.mean(|c| Some(c.told_age_s))
    }

    /// The run's mean true lag of the commands behind the latch (s).
    pub fn mean_true_age_s(&self) -> f64 {
        self.mean(ReplayCycle::true_age_s)
    }

    /// The same timing with `sources` taken out (each replaced by the run's mean; see
    /// `JitterSource`). `Resolution` is the plant's, not the timing's: `ReplayPlant` takes it.
    pub fn without(&self, sources: &[JitterSource]) -> ReplayTiming {
        let has = |s| sources.contains(&s);
        let mean_latch = self.mean(|c| Some(c.latch_s));
        let mean_told_latch = self.mean(|c| Some(c.told_latch_s));
        let mean_lag = self.mean_true_age_s();
        let mean_told = self.mean_told_age_s();
        let mean_cycle = ReplayCycle { latch_s: mean_latch, told_latch_s: mean_told_latch, told_age_s: mean_told, actuation_s: [Some(mean_latch + mean_lag); LEGS], missing_legs: 0 };
        let cycles = self
            .cycles
            .iter()
            .map(|c| {
                let filled;
                let c = match c {
                    Some(c) if has(JitterSource::Misses) => {
                        filled = ReplayCycle { missing_legs: 0, actuation_s: std::array::from_fn(|leg| c.actuation_s[leg].or(Some(c.latch_s + mean_lag))), ..*c };
                        &filled
                    }
                    Some(c) => c,
                    None if has(JitterSource::Misses) => &mean_cycle,
                    None => return None,
                };
                let latch_s = if has(JitterSource::Latch) { mean_latch } else { c.latch_s };
                let actuation_s = c.actuation_s.map(|a| a.map(|a| latch_s + if has(JitterSource::Actuation) { mean_lag } else { a - c.latch_s }));
                let told_latch_s = if has(JitterSource::Latch) { mean_told_latch } else { c.told_latch_s };
                let mut out = ReplayCycle { latch_s, told_latch_s, actuation_s, ..*c };
                if has(JitterSource::AgeError) {
                    out.told_latch_s = latch_s;
                    out.told_age_s = out.true_age_s().unwrap_or(c.told_age_s);
                } else if has(JitterSource::ToldAge) {
                    out.told_age_s = mean_told;
                }
                Some(out)
            })
            .collect();
        ReplayTiming { period_s: self.period_s, cycles }
    }
}

/// Commands queued per leg at most (a command normally acts within its period: a few suffice).
const PENDING_PER_LEG: usize = 16;

/// The simulated plant driven by a recorded timing.
pub struct ReplayPlant {
    pub plant: Plant,
    timing: ReplayTiming,
    period_s: f64,
    /// The plant's time (t_k = k·T).
    plant_time_s: f64,
    /// The force each leg carries now (as applied: quantised, clamped).
    acting: Vector6<f64>,
    /// Each leg's commands still to act, in order: (instant, force).
    pending: [VecDeque<(f64, f64)>; LEGS],
}

impl ReplayPlant {
    /// `options.quantise_forces` false takes the force resolution out.
    pub fn new(cycle: &ControlCycle, initial: PlantState, options: SimOptions, timing: ReplayTiming, cycles: u64) -> Result<ReplayPlant, ReplayRunError> {
        if (timing.cycles.len() as u64) < cycles {
            return Err(ReplayError::TooShort { have: timing.cycles.len(), need: cycles }.into());
        }
        let mut plant = Plant::new(&cycle.rig, initial, options.integrator_step_s, options.quantise);
        plant.measure().map_err(SimError::Initial)?;
        plant.forces_quantised = options.quantise_forces;
        Ok(ReplayPlant { plant, timing, period_s: cycle.period_s, plant_time_s: 0.0, acting: Vector6::zeros(), pending: std::array::from_fn(|_| VecDeque::with_capacity(PENDING_PER_LEG)) })
    }

    pub fn state(&self) -> PlantState {
        self.plant.state
    }

    /// Carries the plant to `t_s`, each queued command acting at its instant.
    fn advance_to(&mut self, t_s: f64) -> Result<(), PortError> {
        loop {
            let next = (0..LEGS).filter_map(|leg| self.pending[leg].front().map(|&(at, _)| (at, leg))).min_by(|a, b| a.0.total_cmp(&b.0));
            match next {
                Some((at, leg)) if at <= t_s => {
                    self.plant.advance(&self.acting, at - self.plant_time_s)?;
                    self.plant_time_s = self.plant_time_s.max(at);
                    if let Some((_, force)) = self.pending[leg].pop_front() {
                        self.acting[leg] = force;
                    }
                }
                _ => break,
            }
        }
        self.plant.advance(&self.acting, t_s - self.plant_time_s)?;
        self.plant_time_s = self.plant_time_s.max(t_s);
        Ok(())
    }
}

impl PlantPort for ReplayPlant {
    fn kind(&self) -> PortKind {
        PortKind::Simulation
    }

    /// The run's missed periods are missed again: the next cycle the run had.
    fn wait(&mut self, cycle: u64) -> Wake {
        let had = (cycle as usize..self.timing.cycles.len()).find(|&k| self.timing.cycles[k].is_some()).map_or(u64::MAX, |k| k as u64);
        Wake { scheduled_ns: None, woke_ns: bridge::timing::now_ns(), cycle: had }
    }

    fn read(&mut self, cycle: u64, r: &mut Readings) -> Result<(), PortError> {
        let Some(c) = self.timing.cycles[cycle as usize] else { unreachable!("wait skips the run's missed periods") };
        let latch_s = cycle as f64 * self.period_s + c.latch_s;
        self.advance_to(latch_s)?;
        let m = self.plant.measure()?;
        let latched_ns = (self.plant_time_s * 1e9).round() as u64;
        r.clear(latched_ns);
        // What the port told the law: its latch and when the forces act, from t_k.
        r.latched_cycle = cycle;
        r.latched_lead_s = -c.told_latch_s;
        r.actuation_lag_s = c.told_latch_s + c.told_age_s;
        for leg in 0..LEGS {
            if c.missing_legs >> leg & 1 == 0 {
                r.feedback[leg] = Some(LegSample { q: m.q[leg], qd: m.qd[leg], latched_ns, received_ns: latched_ns });
            }
            r.statusword[leg] = Some(State::OperationEnabled.statusword_bits());
        }
        Ok(())
    }

    fn write(&mut self, cycle: u64, forces: &Vector6<f64>) -> Result<(), PortError> {
        let applied = self.plant.applied_forces(forces);
        let start_s = cycle as f64 * self.period_s;
        for leg in 0..LEGS {
            let Some(at) = self.timing.cycles[cycle as usize].and_then(|c| c.actuation_s[leg]) else { continue };
            // A drive acts on its commands in order, and none before the plant's present.
            let not_before = self.pending[leg].back().map_or(self.plant_time_s, |&(last, _)| last.max(self.plant_time_s));
            if self.pending[leg].len() == PENDING_PER_LEG {
                self.pending[leg].pop_front();
            }
            self.pending[leg].push_back(((start_s + at).max(not_before), applied[leg]));
        }
        Ok(())
    }
}

/// Runs `cycles` cycles of `timing` from rest at the reference pose of t = 0, as `sim::run` does.
pub fn run(cycle: &mut ControlCycle, options: SimOptions, timing: ReplayTiming, cycles: u64) -> Result<ReplayPlant, ReplayRunError> {
    let initial = PlantState::at_rest(cycle.trajectory.pose(0.0).pose);
    let mut plant = ReplayPlant::new(cycle, initial, options, timing, cycles)?;
    let m = plant.plant.measure().map_err(SimError::Initial)?;
    crate::sim::run_on(&mut plant, cycle, cycles, crate::laws::Measurement { q: m.q, qd: m.qd })?;
    Ok(plant)
}

#[cfg(test)]
mod tests {
    use super::*;
    use bridge::loop_timing::ControllerCycleTiming;

    const T_NS: u64 = 1_000_000;
    const T0_NS: u64 = 5_000_000_000;

    fn controller_cycle(cycle: u64, sync_sent_ns: i64, commands_sent_ns: i64, told_age_ns: i64) -> ControllerCycleTiming {
        ControllerCycleTiming { cycle, sync_sent_ns, feedback_in_ns: commands_sent_ns - 10_000, commands_sent_ns, told_age_ns, missing_legs: 0 }
    }

    fn controller(cycles: Vec<ControllerCycleTiming>) -> ControllerTimingRecord {
        ControllerTimingRecord { t0_ns: T0_NS, period_ns: T_NS, cycles }
    }

    fn drive_sync(cycle: u64, latch_after_tk_ns: u64, lag_ns: u64) -> DriveSyncTiming {
        let latch_ns = T0_NS + cycle * T_NS + latch_after_tk_ns;
        DriveSyncTiming { latch_ns, actuation_ns: [Some(latch_ns + lag_ns); LEGS] }
    }

    #[test]
    fn each_cycle_takes_the_drives_sync_nearest_its_send_and_a_missed_period_stays_missed() {
        let c = controller(vec![controller_cycle(0, 20_000, 90_000, 70_000), controller_cycle(2, 40_000, 120_000, 80_000)]);
        // A SYNC the drives saw that the controller did not record (cycle 1 was missed) is passed by.
        let drives = [drive_sync(0, 25_000, 60_000), drive_sync(1, 30_000, 60_000), drive_sync(2, 46_000, 75_000)];
        let t = ReplayTiming::join(&c, Some(&drives)).unwrap();
        assert_eq!(t.cycles.len(), 3);
        assert!(t.cycles[1].is_none(), "the missed period");
        let c2 = t.cycles[2].unwrap();
        assert!((c2.latch_s - 46e-6).abs() < 1e-12 && (c2.told_latch_s - 40e-6).abs() < 1e-12);
        assert!((c2.true_age_s().unwrap() - 75e-6).abs() < 1e-12 && (c2.told_age_s - 80e-6).abs() < 1e-12);
        // Without the drives' file: latched at the SYNC's send, acting when the commands went out.
        let alone = ReplayTiming::join(&c, None).unwrap().cycles[0].unwrap();
        assert!((alone.latch_s - 20e-6).abs() < 1e-12 && (alone.true_age_s().unwrap() - 70e-6).abs() < 1e-12);
    }

    #[test]
    fn files_that_do_not_belong_together_are_refused() {
        let c = controller(vec![controller_cycle(0, 20_000, 90_000, 70_000), controller_cycle(1, 20_000, 90_000, 70_000)]);
        let far = [drive_sync(0, 25_000, 60_000), drive_sync(5, 25_000, 60_000)];
        assert_eq!(ReplayTiming::join(&c, Some(&far)), Err(ReplayError::NoDriveSync { cycle: 1, sync_sent_ns: T0_NS + T_NS + 20_000 }));
        let backwards = controller(vec![controller_cycle(3, 0, 1, 1), controller_cycle(2, 0, 1, 1)]);
        assert_eq!(ReplayTiming::join(&backwards, None), Err(ReplayError::OutOfOrder { cycle: 2, previous: 3 }));
        let far = controller(vec![controller_cycle(0, 0, 1, 1), controller_cycle(u32::MAX as u64, 0, 1, 1)]);
        assert_eq!(ReplayTiming::join(&far, None), Err(ReplayError::Gap { cycle: u32::MAX as u64, previous: 0 }));
    }

    /// Each source taken out is constant afterwards, and the others are left as they were.
    #[test]
    fn each_source_taken_out_is_its_mean_and_leaves_the_rest() {
        let c = controller((0..4).map(|k| controller_cycle(k, 10_000 + 10_000 * k as i64, 100_000, 60_000 + 4_000 * k as i64)).collect());
        let drives: Vec<DriveSyncTiming> = (0..4).map(|k| drive_sync(k, 15_000 + 10_000 * k, 50_000 + 2_000 * k)).collect();
        let t = ReplayTiming::join(&c, Some(&drives)).unwrap();
        let all = |t: &ReplayTiming, f: fn(&ReplayCycle) -> f64| t.cycles.iter().flatten().map(f).collect::<Vec<f64>>();
        let constant = |v: &[f64]| v.iter().all(|x| (x - v[0]).abs() < 1e-12);
        let lag = |c: &ReplayCycle| c.true_age_s().unwrap();
        assert!(!constant(&all(&t, |c| c.latch_s)) && !constant(&all(&t, lag)) && !constant(&all(&t, |c| c.told_age_s)));

        let told = t.without(&[JitterSource::ToldAge]);
        assert!(constant(&all(&told, |c| c.told_age_s)) && (told.mean_told_age_s() - t.mean_told_age_s()).abs() < 1e-12);
        assert_eq!(all(&told, |c| c.latch_s), all(&t, |c| c.latch_s));

        let latch = t.without(&[JitterSource::Latch]);
        assert!(constant(&all(&latch, |c| c.latch_s)) && constant(&all(&latch, |c| c.told_latch_s)));
        assert_eq!(all(&latch, lag), all(&t, lag), "the commands keep their lag behind the latch");

        let actuation = t.without(&[JitterSource::Actuation]);
        assert!(constant(&all(&actuation, lag)) && (actuation.mean_true_age_s() - t.mean_true_age_s()).abs() < 1e-12);
        assert_eq!(all(&actuation, |c| c.told_age_s), all(&t, |c| c.told_age_s));

        let mut holey = t.clone();
        holey.cycles[1] = None;
        if let Some(c) = holey.cycles[2].as_mut() {
            c.missing_legs = 0b100;
            c.actuation_s[2] = None;
        }
        let filled = holey.without(&[JitterSource::Misses]);
        assert!(filled.cycles.iter().all(|c| c.is_some_and(|c| c.missing_legs == 0 && c.actuation_s.iter().all(Option::is_some))));
        assert_eq!(filled.cycles[0], holey.cycles[0], "a whole cycle stays as it was");

        let truth = t.without(&[JitterSource::AgeError]);
        for c in truth.cycles.iter().flatten() {
            assert!((c.told_age_s - lag(c)).abs() < 1e-12 && c.told_latch_s == c.latch_s);
        }
    }

    fn cycle_of(kind: crate::laws::LawKind) -> ControlCycle {
        let rig = bridge::Rig::paper();
        ControlCycle::new(rig.clone(), crate::laws::Law::new(kind, &crate::gains::Gains::paper(), &rig), crate::trajectory::PaperTrajectory::new(None), 1e-3, 0.1)
    }

    /// A replay of the offline simulation's own timing (latched f·T before t_k, acting at t_k,
    /// the law told so) is the offline simulation: the replay adds nothing of its own.
    #[test]
    fn replaying_the_offline_timing_is_the_offline_simulation() {
        const CYCLES: u64 = 400;
        for (kind, f) in [(crate::laws::LawKind::Ftsm, 0.0), (crate::laws::LawKind::FtsmDc, 0.3)] {
            let at = -f * 1e-3;
            let ideal = ReplayCycle { latch_s: at, told_latch_s: at, told_age_s: -at, actuation_s: [Some(0.0); LEGS], missing_legs: 0 };
            let mut timing = ReplayTiming { period_s: 1e-3, cycles: vec![Some(ideal); CYCLES as usize] };
            // Offline, the first feedback is the initial state, of t = 0.
            timing.cycles[0] = Some(ReplayCycle { latch_s: 0.0, told_latch_s: 0.0, told_age_s: 0.0, ..ideal });
            let mut replayed = cycle_of(kind);
            run(&mut replayed, SimOptions::default(), timing, CYCLES).unwrap();
            let mut offline = cycle_of(kind);
            crate::sim::run(&mut offline, SimOptions { feedback_delay_cycles: f, ..SimOptions::default() }, CYCLES).unwrap();
            let (a, b) = (replayed.metrics, offline.metrics);
            let close = |x: f64, y: f64| (x - y).abs() <= 0.01 * y.abs();
            assert!(close(a.mean_abs_force_step_n, b.mean_abs_force_step_n), "{kind:?}: force step {} replayed, {} offline", a.mean_abs_force_step_n, b.mean_abs_force_step_n);
            for i in 0..LEGS {
                assert!(close(a.max_abs_joint_error_m[i], b.max_abs_joint_error_m[i]), "{kind:?} leg {i}: {} replayed, {} offline", a.max_abs_joint_error_m[i], b.max_abs_joint_error_m[i]);
            }
        }
    }

    #[test]
    fn sources_are_named_as_on_the_command_line() {
        for s in JitterSource::ALL {
            assert_eq!(JitterSource::parse(s.name()), Ok(s));
        }
        assert!(JitterSource::parse("latency").unwrap_err().contains("told-age, age-error, latch, actuation, resolution, misses"));
    }
}
