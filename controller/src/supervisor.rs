//! The supervisor: every check that can end a run, as a pure function of its state and what the
//! port read this cycle. No I/O, no clock of its own (times come in with the readings), no
//! allocation: the same rules judge the simulation, lockstep and real time.
//!
//! Rules, each ending the run in the safe state with a typed [`Stop`]:
//! - an EMCY from any drive;
//! - an error frame of class bus-off (other error frames are counted);
//! - a drive's heartbeat silent for longer than its timeout; a guarded drive's node guarding
//!   failing (no answer, a wrong toggle or state: the port judges each answer);
//! - implausible feedback: a position step faster than the rig can move in the time since that
//!   leg's last accepted sample, or a velocity above the same limit (never applied to the law);
//! - a drive's feedback missing for more than `max_missed_cycles` consecutive cycles (held meanwhile);
//! - a drive that left Operation enabled (or never reached it within `enable_grace_cycles`).

use bridge::cia402::State;
use bridge::LEGS;

use crate::laws::Measurement;
use crate::port::{PortError, Readings};

/// Why the cyclic phase ended early, as a number (the final telemetry sample carries it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopCause {
    Signal = 1,
    FeedbackMissing = 2,
    Emcy = 3,
    HeartbeatLost = 4,
    FeedbackJump = 5,
    BusOff = 6,
    SendFailed = 7,
    ReceiveFailed = 8,
    DriveNotEnabled = 9,
    Law = 10,
    Plant = 11,
    ErrorPassive = 12,
    GuardingLost = 13,
}

/// Why the cyclic phase ended early, with what the operator needs to act on it.
#[derive(Debug, thiserror::Error)]
pub enum Stop {
    #[error("stopped by a signal")]
    Signal,
    #[error("node {node}: no feedback for {cycles} consecutive cycles (at cycle {cycle})")]
    FeedbackMissing { node: u8, cycles: u32, cycle: u64 },
    #[error("node {node}: EMCY error code {code:#06x}: {} (error register {register:#04x}: {})", bridge::emcy::describe_code(*.code), bridge::emcy::describe_register(*.register))]
    Emcy { node: u8, code: u16, register: u8 },
    #[error("node {node}: heartbeat lost (none for {silent_ms} ms) at cycle {cycle}")]
    HeartbeatLost { node: u8, silent_ms: u64, cycle: u64 },
    #[error("node {node}: node guarding lost at cycle {cycle}: {fault}")]
    GuardingLost { node: u8, fault: crate::port::GuardingFault, cycle: u64 },
    #[error("node {node}: implausible feedback at cycle {cycle}: position {from_m:.4} → {to_m:.4} m in {elapsed_ms:.1} ms, velocity {velocity_m_s:.3} m/s (the rig moves at most {max_speed_m_s} m/s)")]
    FeedbackJump { node: u8, cycle: u64, from_m: f64, to_m: f64, elapsed_ms: f64, velocity_m_s: f64, max_speed_m_s: f64 },
    #[error("bus-off (error frame class {class:#x})")]
    BusOff { class: u32 },
    #[error("the controller's CAN interface went error passive (controller status {status:#04x}): its error count passed 127, so the bus is damaged, unterminated or a node on it is faulty")]
    ErrorPassive { status: u8 },
    #[error("node {node}: drive left Operation enabled (now {state:?}) at cycle {cycle}")]
    DriveNotEnabled { node: u8, state: Option<State>, cycle: u64 },
    #[error("cycle {cycle}: {source}")]
    Port { cycle: u64, source: PortError },
    #[error("{0}")]
    Law(#[from] crate::cycle::CycleError),
}

impl Stop {
    pub fn cause(&self) -> StopCause {
        match self {
            Stop::Signal => StopCause::Signal,
            Stop::FeedbackMissing { .. } => StopCause::FeedbackMissing,
            Stop::Emcy { .. } => StopCause::Emcy,
            Stop::HeartbeatLost { .. } => StopCause::HeartbeatLost,
            Stop::GuardingLost { .. } => StopCause::GuardingLost,
            Stop::FeedbackJump { .. } => StopCause::FeedbackJump,
            Stop::BusOff { .. } => StopCause::BusOff,
            Stop::ErrorPassive { .. } => StopCause::ErrorPassive,
            Stop::DriveNotEnabled { .. } => StopCause::DriveNotEnabled,
            Stop::Port { source: PortError::Send { .. }, .. } => StopCause::SendFailed,
            Stop::Port { source: PortError::Receive(_), .. } => StopCause::ReceiveFailed,
            Stop::Port { source: PortError::Plant(_), .. } => StopCause::Plant,
            Stop::Law(_) => StopCause::Law,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisorConfig {
    /// Node id of each leg's drive (for the messages).
    pub nodes: [u8; LEGS],
    /// Control period (s): the shortest time between two samples of a leg.
    pub period_s: f64,
    /// Consecutive cycles a drive's feedback may be missing (held) before the safe stop.
    pub max_missed_cycles: u32,
    /// Feedback faster than this (m/s), or a position step the rig cannot make in the time since
    /// the last sample, is implausible.
    pub max_leg_speed_m_s: f64,
    /// A drive is lost after this long without its heartbeat; None where there are no heartbeats.
    pub drive_heartbeat_timeout_ns: Option<u64>,
    /// A drive never reported in Operation enabled gets this many cycles (its status frame may be
    /// lost; TPDO2 repeats every 100 ms).
    pub enable_grace_cycles: u64,
}

impl SupervisorConfig {
    pub fn new(nodes: [u8; LEGS], period_s: f64) -> SupervisorConfig {
        SupervisorConfig { nodes, period_s, max_missed_cycles: 3, max_leg_speed_m_s: 2.0, drive_heartbeat_timeout_ns: Some(350_000_000), enable_grace_cycles: 200 }
    }
}

/// Running counts of what the supervisor saw (all of a run's, not only what stopped it).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SupervisorCounts {
    pub missed_feedback: u64,
    /// Which drives' feedback missed, and how often (by leg).
    pub missed_feedback_by_leg: [u64; LEGS],
    pub late_feedback: u64,
    pub bus_errors: u64,
    pub emcy_received: u64,
}

pub struct Supervisor {
    cfg: SupervisorConfig,
    missing_for: [u32; LEGS],
    /// When each leg's last accepted sample was latched (port clock, ns); None before the first.
    last_sample_ns: [Option<u64>; LEGS],
    last_heartbeat_ns: [u64; LEGS],
    states: [Option<State>; LEGS],
    enabled_seen: [bool; LEGS],
    pub counts: SupervisorCounts,
}

impl Supervisor {
    /// `start_ns`: the port's clock when the cyclic phase begins (heartbeats are judged from it).
    pub fn new(cfg: SupervisorConfig, start_ns: u64) -> Supervisor {
        Supervisor {
            cfg,
            missing_for: [0; LEGS],
            last_sample_ns: [None; LEGS],
            last_heartbeat_ns: [start_ns; LEGS],
            states: [None; LEGS],
            enabled_seen: [false; LEGS],
            counts: SupervisorCounts::default(),
        }
    }

    pub fn config(&self) -> &SupervisorConfig {
        &self.cfg
    }

    /// Judges cycle `cycle`'s readings. Plausible fresh feedback is written into `held` (what the
    /// law sees); missing feedback leaves the held value. Returns which legs are fresh.
    pub fn supervise(&mut self, cycle: u64, r: &Readings, held: &mut Measurement) -> Result<[bool; LEGS], Stop> {
        self.counts.late_feedback += r.late_feedback;
        self.counts.bus_errors += r.error_frames;
        if let Some(e) = r.emcy {
            self.counts.emcy_received += 1;
            return Err(Stop::Emcy { node: e.node, code: e.code, register: e.register });
        }
        if let Some(class) = r.bus_off {
            return Err(Stop::BusOff { class });
        }
        if let Some(status) = r.error_passive {
            return Err(Stop::ErrorPassive { status });
        }
        if let Some(g) = r.guarding {
            return Err(Stop::GuardingLost { node: g.node, fault: g.fault, cycle });
        }
        for leg in 0..LEGS {
            if let Some(t) = r.heartbeat_ns[leg] {
                self.last_heartbeat_ns[leg] = self.last_heartbeat_ns[leg].max(t);
            }
            if let Some(sw) = r.statusword[leg] {
                self.states[leg] = State::from_statusword(sw);
            }
        }
        self.check_heartbeats(cycle, r.now_ns)?;
        let mut fresh = [false; LEGS];
        for leg in 0..LEGS {
            if let Some(s) = r.feedback[leg] {
                self.judge_feedback(cycle, leg, s.q, s.qd, s.received_ns, held.q[leg])?;
                held.q[leg] = s.q;
                held.qd[leg] = s.qd;
                self.last_sample_ns[leg] = Some(s.latched_ns);
                fresh[leg] = true;
            }
        }
        self.count_missing(cycle, &fresh)?;
        self.check_enabled(cycle)?;
        Ok(fresh)
    }

    fn check_heartbeats(&self, cycle: u64, now_ns: u64) -> Result<(), Stop> {
        let Some(timeout) = self.cfg.drive_heartbeat_timeout_ns else { return Ok(()) };
        match (0..LEGS).find(|&l| now_ns.saturating_sub(self.last_heartbeat_ns[l]) > timeout) {
            Some(leg) => Err(Stop::HeartbeatLost { node: self.cfg.nodes[leg], silent_ms: (now_ns - self.last_heartbeat_ns[leg]) / 1_000_000, cycle }),
            None => Ok(()),
        }
    }

    /// Faster than the rig can move in the longest time that can have passed between the two
    /// samples — from the previous one's SYNC (the earliest it was latched) to this one's arrival
    /// (the latest), never less than a period: a sensor or bus fault, never applied. A host
    /// stall between a SYNC and the drive's answer lengthens that time, so it is not judged a
    /// fault.
    fn judge_feedback(&self, cycle: u64, leg: usize, q: f64, qd: f64, received_ns: u64, previous_q: f64) -> Result<(), Stop> {
        let Some(last) = self.last_sample_ns[leg] else { return Ok(()) };
        let elapsed_s = (received_ns.saturating_sub(last) as f64 * 1e-9).max(self.cfg.period_s);
        let allowed = self.cfg.max_leg_speed_m_s * elapsed_s * 1.5 + 1e-4;
        if (q - previous_q).abs() > allowed || qd.abs() > self.cfg.max_leg_speed_m_s || !q.is_finite() || !qd.is_finite() {
            return Err(Stop::FeedbackJump {
                node: self.cfg.nodes[leg],
                cycle,
                from_m: previous_q,
                to_m: q,
                elapsed_ms: elapsed_s * 1e3,
                velocity_m_s: qd,
                max_speed_m_s: self.cfg.max_leg_speed_m_s,
            });
        }
        Ok(())
    }

    fn count_missing(&mut self, cycle: u64, fresh: &[bool; LEGS]) -> Result<(), Stop> {
        for leg in 0..LEGS {
            if fresh[leg] {
                self.missing_for[leg] = 0;
            } else {
                self.counts.missed_feedback += 1;
                self.counts.missed_feedback_by_leg[leg] += 1;
                self.missing_for[leg] += 1;
            }
        }
        match (0..LEGS).find(|&l| self.missing_for[l] > self.cfg.max_missed_cycles) {
            Some(leg) => Err(Stop::FeedbackMissing { node: self.cfg.nodes[leg], cycles: self.missing_for[leg], cycle }),
            None => Ok(()),
        }
    }

    /// A drive reported enabled must stay so; one never reported enabled gets the grace cycles.
    fn check_enabled(&mut self, cycle: u64) -> Result<(), Stop> {
        for leg in 0..LEGS {
            if self.states[leg] == Some(State::OperationEnabled) {
                self.enabled_seen[leg] = true;
            }
        }
        let bad = (0..LEGS).find(|&l| self.states[l] != Some(State::OperationEnabled) && (self.enabled_seen[l] || cycle >= self.cfg.enable_grace_cycles));
        match bad {
            Some(leg) => Err(Stop::DriveNotEnabled { node: self.cfg.nodes[leg], state: self.states[leg], cycle }),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::port::{EmcyReading, LegSample};
    use nalgebra::Vector6;

    const MS: u64 = 1_000_000;
    const ENABLED: u16 = 0x0237;

    fn supervisor() -> Supervisor {
        Supervisor::new(SupervisorConfig::new([1, 2, 3, 4, 5, 6], 1e-3), 0)
    }

    /// Cycle k's readings: every leg at q = 0.3 m, at rest, enabled, heartbeats fresh, at k ms.
    fn all_well(k: u64) -> Readings {
        let mut r = Readings::empty(k * MS);
        for leg in 0..LEGS {
            r.feedback[leg] = Some(LegSample { q: 0.3, qd: 0.0, latched_ns: k * MS, received_ns: k * MS + MS / 5 });
            r.statusword[leg] = Some(ENABLED);
            r.heartbeat_ns[leg] = Some(k * MS);
        }
        r
    }

    fn held() -> Measurement {
        Measurement { q: Vector6::from_element(0.3), qd: Vector6::zeros() }
    }

    #[test]
    fn a_healthy_cycle_passes_and_applies_the_feedback() {
        let mut s = supervisor();
        let mut m = Measurement { q: Vector6::zeros(), qd: Vector6::zeros() };
        for k in 0..300 {
            let fresh = s.supervise(k, &all_well(k), &mut m).unwrap();
            assert_eq!(fresh, [true; LEGS]);
        }
        assert_eq!(m.q, Vector6::from_element(0.3));
        assert_eq!(s.counts, SupervisorCounts::default());
    }

    #[test]
    fn an_emcy_stops_and_names_the_node_and_code() {
        let mut s = supervisor();
        let mut r = all_well(0);
        r.emcy = Some(EmcyReading { node: 4, code: 0x8100, register: 0x01 });
        let e = s.supervise(0, &r, &mut held()).unwrap_err();
        assert_eq!(e.cause(), StopCause::Emcy);
        assert!(e.to_string().contains("node 4") && e.to_string().contains("0x8100"), "{e}");
        assert_eq!(s.counts.emcy_received, 1);
    }

    #[test]
    fn a_failed_node_guarding_stops_the_run_naming_the_node_and_what_failed() {
        let mut s = supervisor();
        s.supervise(0, &all_well(0), &mut held()).unwrap();
        let mut r = all_well(1);
        r.guarding = Some(crate::port::GuardingFailure { node: 5, fault: crate::port::GuardingFault::WrongToggle });
        let e = s.supervise(1, &r, &mut held()).unwrap_err();
        assert_eq!(e.cause(), StopCause::GuardingLost);
        assert!(e.to_string().contains("node 5") && e.to_string().contains("toggle"), "{e}");
    }

    #[test]
    fn bus_off_stops_other_error_frames_are_counted() {
        let mut s = supervisor();
        let mut r = all_well(0);
        r.error_frames = 2;
        s.supervise(0, &r, &mut held()).unwrap();
        assert_eq!(s.counts.bus_errors, 2);
        r.bus_off = Some(bridge::can_error::BUSOFF);
        assert_eq!(s.supervise(1, &r, &mut held()).unwrap_err().cause(), StopCause::BusOff);
    }

    #[test]
    fn an_error_passive_interface_stops_the_run_and_says_why() {
        let mut s = supervisor();
        let mut r = all_well(0);
        r.error_passive = Some(bridge::can_error::crtl::TX_PASSIVE);
        let e = s.supervise(0, &r, &mut held()).unwrap_err();
        assert_eq!(e.cause(), StopCause::ErrorPassive);
        assert!(e.to_string().contains("error passive") && e.to_string().contains("0x20"), "{e}");
    }

    #[test]
    fn a_silent_heartbeat_stops_after_its_timeout_and_not_before() {
        let mut s = supervisor();
        let mut m = held();
        for k in 0..=350 {
            let mut r = all_well(k);
            r.heartbeat_ns[2] = None; // node 3 never beats after the start (t = 0)
            s.supervise(k, &r, &mut m).unwrap();
        }
        let mut r = all_well(351);
        r.heartbeat_ns[2] = None;
        let e = s.supervise(351, &r, &mut m).unwrap_err();
        assert!(matches!(e, Stop::HeartbeatLost { node: 3, silent_ms: 351, cycle: 351 }), "{e:?}");
        // Without heartbeats on the port (the simulation) the rule is off.
        let mut cfg = SupervisorConfig::new([1, 2, 3, 4, 5, 6], 1e-3);
        cfg.drive_heartbeat_timeout_ns = None;
        let mut s = Supervisor::new(cfg, 0);
        let mut r = all_well(10_000);
        r.heartbeat_ns = [None; LEGS];
        s.supervise(10_000, &r, &mut held()).unwrap();
    }

    #[test]
    fn feedback_missing_for_more_than_m_cycles_stops_and_is_held_meanwhile() {
        let mut s = supervisor();
        let mut m = held();
        s.supervise(0, &all_well(0), &mut m).unwrap();
        for k in 1..=3 {
            let mut r = all_well(k);
            r.feedback[5] = None;
            let fresh = s.supervise(k, &r, &mut m).unwrap();
            assert!(!fresh[5] && fresh[0]);
            assert_eq!(m.q[5], 0.3, "held");
        }
        let mut r = all_well(4);
        r.feedback[5] = None;
        let e = s.supervise(4, &r, &mut m).unwrap_err();
        assert!(matches!(e, Stop::FeedbackMissing { node: 6, cycles: 4, cycle: 4 }), "{e:?}");
        assert_eq!(s.counts.missed_feedback, 4);
        assert_eq!(s.counts.missed_feedback_by_leg.iter().sum::<u64>(), 4);
        // A sample in between resets the count.
        let mut s = supervisor();
        for k in 0..20 {
            let mut r = all_well(k);
            if k % 3 != 0 {
                r.feedback[0] = None;
            }
            s.supervise(k, &r, &mut m).unwrap();
        }
    }

    #[test]
    fn a_step_the_rig_cannot_make_is_rejected_and_never_applied() {
        let mut s = supervisor();
        let mut m = held();
        s.supervise(0, &all_well(0), &mut m).unwrap();
        // 2 m/s for 1 ms allows 3 mm + 0.1 mm: 2 mm passes.
        let mut r = all_well(1);
        r.feedback[1] = Some(LegSample { q: 0.302, qd: 1.0, latched_ns: MS, received_ns: MS });
        s.supervise(1, &r, &mut m).unwrap();
        assert_eq!(m.q[1], 0.302);
        let mut r = all_well(2);
        r.feedback[1] = Some(LegSample { q: 0.35, qd: 1.0, latched_ns: 2 * MS, received_ns: 2 * MS });
        let e = s.supervise(2, &r, &mut m).unwrap_err();
        assert_eq!(e.cause(), StopCause::FeedbackJump);
        assert_eq!(m.q[1], 0.302, "the implausible value did not reach the law");
        // A velocity above the limit is implausible by itself.
        let mut s = supervisor();
        let mut r = all_well(0);
        s.supervise(0, &r, &mut held()).unwrap();
        r.feedback[0] = Some(LegSample { q: 0.3, qd: 2.5, latched_ns: MS, received_ns: MS });
        assert_eq!(s.supervise(1, &r, &mut held()).unwrap_err().cause(), StopCause::FeedbackJump);
    }

    /// A stall of the host: 11 ms pass between two samples and the leg moved 4 mm at 0.35 m/s.
    /// Judged by the time between the samples (not one period), that is plausible.
    #[test]
    fn a_step_after_a_stall_is_judged_by_the_time_that_passed() {
        let mut s = supervisor();
        let mut m = held();
        s.supervise(0, &all_well(0), &mut m).unwrap();
        let mut r = all_well(11);
        r.feedback[5] = Some(LegSample { q: 0.304, qd: 0.35, latched_ns: 11 * MS, received_ns: 11 * MS });
        s.supervise(1, &r, &mut m).unwrap();
    }

    /// The stall seen in the demo: SYNCs 1 ms apart, but the host held both processes ~10 ms
    /// between the second SYNC and the drive's answer, and the plant (on CLOCK_MONOTONIC) moved
    /// 3.9 mm meanwhile. The sample arrived 10.5 ms after the previous SYNC: plausible. The same
    /// step arriving promptly is not.
    #[test]
    fn a_stall_between_sync_and_answer_is_not_a_fault() {
        let mut s = supervisor();
        let mut m = held();
        s.supervise(0, &all_well(0), &mut m).unwrap();
        let mut r = all_well(1);
        r.feedback[0] = Some(LegSample { q: 0.3039, qd: 0.41, latched_ns: MS, received_ns: 10 * MS + MS / 2 });
        s.supervise(1, &r, &mut m).unwrap();
        let mut s = supervisor();
        s.supervise(0, &all_well(0), &mut held()).unwrap();
        r.feedback[0] = Some(LegSample { q: 0.3039, qd: 0.41, latched_ns: MS, received_ns: MS + MS / 5 });
        assert_eq!(s.supervise(1, &r, &mut held()).unwrap_err().cause(), StopCause::FeedbackJump);
    }

    #[test]
    fn a_drive_that_leaves_operation_enabled_stops_the_run() {
        let mut s = supervisor();
        let mut m = held();
        s.supervise(0, &all_well(0), &mut m).unwrap();
        let mut r = all_well(1);
        r.statusword[3] = Some(0x0218); // Fault
        let e = s.supervise(1, &r, &mut m).unwrap_err();
        assert!(matches!(e, Stop::DriveNotEnabled { node: 4, state: Some(State::Fault), cycle: 1 }), "{e:?}");
    }

    #[test]
    fn a_drive_never_reported_enabled_gets_the_grace_cycles() {
        let mut s = supervisor();
        let mut m = held();
        for k in 0..200 {
            let mut r = all_well(k);
            r.statusword = [None; LEGS];
            s.supervise(k, &r, &mut m).unwrap();
        }
        let mut r = all_well(200);
        r.statusword = [None; LEGS];
        assert_eq!(s.supervise(200, &r, &mut m).unwrap_err().cause(), StopCause::DriveNotEnabled);
    }
}
