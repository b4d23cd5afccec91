//! The bus as a port of the one control loop, in lockstep or in real time.
//!
//! read(k): take what is queued (late feedback, statuses, EMCY, heartbeats, error frames; at most
//! `MAX_DRAINED_PER_CYCLE` frames) → the controller's heartbeat when due → SYNC → collect the six
//! TPDO1 until the feedback deadline. write(k): six RPDO1. In real time cycle k begins at
//! t0 + k·period (absolute sleeps) and the deadline sits inside the period; in lockstep the
//! emulator advances one period per SYNC and the loop runs as fast as the bus answers, each
//! cycle waiting for feedback up to `lockstep_feedback_timeout`.

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use bridge::canopen::{BusConfig, DecodeCounters, DecodeError, Message, NmtState, NodeId};
use bridge::cia402::command;
use bridge::scaling::PdoScaling;
use bridge::telemetry::ControllerSample;
use bridge::latency_model::LatencyModel;
use bridge::transport::Transport;
use bridge::LEGS;
use nalgebra::Vector6;

use crate::control_loop::{run_loop, LoopBounds, LoopController, LoopOutcome};
use crate::cycle::ControlCycle;
use crate::laws::Measurement;
use crate::port::{EmcyReading, GuardingFailure, GuardingFault, LegSample, PeriodClock, PlantPort, PortError, PortKind, Readings, SendWhat, Wake};
use crate::supervisor::{Supervisor, SupervisorConfig};
use bridge::can_error::ControllerState;

/// Most queued frames taken before a cycle's SYNC: a flood cannot hold the cycle.
pub const MAX_DRAINED_PER_CYCLE: usize = 256;

/// The bus run's options (the period is the control cycle's: `ControlCycle::period_s`).
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub lockstep: bool,
    /// Feedback must be in within this fraction of the period after t_k (real time).
    pub feedback_deadline_fraction: f64,
    /// Consecutive cycles a drive's feedback may be missing (held) before the safe stop.
    pub max_missed_cycles: u32,
    pub boot_timeout: Duration,
    pub sdo_timeout: Duration,
    /// Lockstep waits this long for feedback before calling it missing.
    pub lockstep_feedback_timeout: Duration,
    /// The controller's own node id, for its heartbeat (consumed by the drives).
    pub controller_node: u8,
    /// Heartbeat producer period of the controller.
    pub heartbeat_period: Duration,
    /// The drives treat the controller as lost after this long without its heartbeat (0x1016).
    pub controller_heartbeat_timeout: Duration,
    /// The controller treats a drive as lost after this long without its heartbeat.
    pub drive_heartbeat_timeout: Duration,
    /// Feedback faster than this (m/s), or a position step the rig cannot make in the time
    /// since the last sample, is implausible.
    pub max_leg_speed_m_s: f64,
    /// On a modelled bus (virtual clock): the controller node's wake-up latency and compute
    /// time. None on a real bus, where the host brings its own.
    pub modelled_controller: Option<ModelledControllerLatency>,
    /// What the port adds to the lag it measures (SYNC sent → RPDO1s sent) to tell the law how
    /// old its feedback is when the forces act (s): the RPDO1s' mean time to their drives less
    /// the SYNC's, which it cannot see (`BusProfile::command_transit_s` on a modelled bus;
    /// `--command-transit-us` on a real one; 0 by default).
    pub command_transit_s: f64,
    /// The SYNC carries a counter from 1 to this value (CiA 301 0x1019; 0: no counter).
    pub sync_counter_overflow: u8,
    /// RPDO1 is synchronous (transmission type 0..=240): the drives act on a command at the
    /// next SYNC, so in real time the forces act one period after the feedback's latch.
    pub commands_act_at_sync: bool,
}

/// The controller node's timing on a modelled bus, each fixed or drawn from a recorded run.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelledControllerLatency {
    /// From t_k to the cycle's start (its SYNC queued).
    pub wakeup: LatencyModel,
    /// From the feedback in (or the deadline) to the RPDO1s queued.
    pub compute: LatencyModel,
}

impl Default for ModelledControllerLatency {
    /// The bus timeline's documented defaults (`bus_timeline::NodeTiming`).
    fn default() -> ModelledControllerLatency {
        let n = bridge::bus_timeline::NodeTiming::default();
        ModelledControllerLatency { wakeup: LatencyModel::fixed_s(n.controller_wakeup_s), compute: LatencyModel::fixed_s(n.controller_compute_s) }
    }
}

impl Default for RunOptions {
    fn default() -> RunOptions {
        RunOptions {
            lockstep: false,
            feedback_deadline_fraction: 0.8,
            max_missed_cycles: 3,
            boot_timeout: Duration::from_secs(5),
            sdo_timeout: Duration::from_millis(300),
            lockstep_feedback_timeout: Duration::from_secs(1),
            controller_node: 127,
            heartbeat_period: Duration::from_millis(100),
            controller_heartbeat_timeout: Duration::from_millis(300),
            drive_heartbeat_timeout: Duration::from_millis(350),
            max_leg_speed_m_s: 2.0,
            modelled_controller: None,
            command_transit_s: 0.0,
            sync_counter_overflow: 0,
            commands_act_at_sync: false,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunError {
    #[error("controller node id: {0}")]
    ControllerNode(#[from] bridge::canopen::InvalidNodeId),
    #[error("the bus has {0} drives; the platform has six legs")]
    NotSixDrives(usize),
}

enum Pacing {
    Lockstep { feedback_timeout_ns: u64 },
    /// `modelled`: the bus's clock is virtual and the node's latencies are modelled.
    RealTime { clock: PeriodClock, window_ns: u64, modelled: Option<ModelledControllerLatency> },
}

pub struct BusPort<'a> {
    t: &'a mut dyn Transport,
    bus: &'a BusConfig,
    /// Each leg's drive counts in its own units (the bus configuration file's scaling).
    scaling: [PdoScaling; LEGS],
    pacing: Pacing,
    controller_node: NodeId,
    /// Lockstep: a heartbeat every this many cycles (no clock to go by).
    heartbeat_every: u64,
    /// Real time: the heartbeat is due at this time (the port's clock), whatever cycles a stall
    /// skipped.
    next_heartbeat_ns: u64,
    heartbeat_period_ns: u64,
    scheduled_ns: Option<u64>,
    /// Send times of the last SYNCs, and how many were sent.
    sync_times: [u64; SYNC_HISTORY],
    syncs_sent: u64,
    /// TPDO1 received from each leg (in a window or late).
    answered: [u64; LEGS],
    /// Frames of no known kind, counted by why they did not decode.
    pub undecoded: DecodeCounters,
    /// When this cycle's SYNC went out and when its reading ended (port clock, ns).
    sync_sent_ns: u64,
    read_end_ns: u64,
    /// Reading's end → RPDO1s sent (s): the law's compute and the send, smoothed over the cycles
    /// so far (real time only).
    read_to_write: Option<f64>,
    command_transit_s: f64,
    sync_counter_overflow: u8,
    commands_act_at_sync: bool,
    period_s: f64,
    /// Node guarding of the guarded legs (None: the leg's heartbeat is watched).
    guards: [Option<GuardWatch>; LEGS],
}

/// The controller's side of node guarding for one drive: a request every half guard time, each
/// answered before the next is due, the toggle alternating (the first answer of the phase sets
/// it: the boot's probes may have left the drive's toggle at either value).
#[derive(Debug, Clone, Copy)]
struct GuardWatch {
    every_ns: u64,
    next_ns: u64,
    asked_ns: Option<u64>,
    toggle: Option<bool>,
}

/// Weight of a new measurement in the smoothed read-to-write time (a time constant of 16
/// cycles: one slow cycle moves it little).
const LAG_SMOOTHING: f64 = 1.0 / 16.0;

/// SYNCs remembered to date a drive's answers (a drive that fell this far behind is judged
/// against the oldest).
const SYNC_HISTORY: usize = 64;

impl<'a> BusPort<'a> {
    pub fn new(t: &'a mut dyn Transport, bus: &'a BusConfig, scaling: [PdoScaling; LEGS], guard_times: &[Option<Duration>; LEGS], period_s: f64, opts: &RunOptions) -> Result<BusPort<'a>, RunError> {
        if bus.nodes.len() != LEGS {
            return Err(RunError::NotSixDrives(bus.nodes.len()));
        }
        let controller_node = NodeId::new(opts.controller_node)?;
        let period_ns = (period_s * 1e9).round() as u64;
        let pacing = if opts.lockstep {
            Pacing::Lockstep { feedback_timeout_ns: opts.lockstep_feedback_timeout.as_nanos() as u64 }
        } else {
            let clock = PeriodClock::starting_after(t.now_ns(), period_ns);
            Pacing::RealTime { clock, window_ns: (opts.feedback_deadline_fraction * period_ns as f64) as u64, modelled: opts.modelled_controller.clone() }
        };
        let heartbeat_every = ((opts.heartbeat_period.as_secs_f64() / period_s).round() as u64).max(1);
        let heartbeat_period_ns = opts.heartbeat_period.as_nanos() as u64;
        let next_heartbeat_ns = t.now_ns();
        let guards = guard_times.map(|g| g.map(|g| GuardWatch { every_ns: g.as_nanos() as u64 / 2, next_ns: next_heartbeat_ns, asked_ns: None, toggle: None }));
        Ok(BusPort { t, bus, scaling, pacing, controller_node, heartbeat_every, next_heartbeat_ns, heartbeat_period_ns, scheduled_ns: None, sync_times: [0; SYNC_HISTORY], syncs_sent: 0, answered: [0; LEGS], undecoded: DecodeCounters::default(), sync_sent_ns: 0, read_end_ns: 0, read_to_write: None, command_transit_s: opts.command_transit_s, sync_counter_overflow: opts.sync_counter_overflow, commands_act_at_sync: opts.commands_act_at_sync, period_s, guards })
    }

    /// The earliest a leg's next answer can have been latched. A drive answers the SYNCs in
    /// order, one TPDO1 each: after a stall it may still be answering older ones, and then its
    /// answer is as old as the oldest SYNC it has not answered (lost frames only make this
    /// earlier, so the judgement more lenient, never stricter).
    fn earliest_latch(&self, leg: usize, sync_sent: u64) -> u64 {
        let oldest = self.syncs_sent.saturating_sub(SYNC_HISTORY as u64);
        let index = self.answered[leg].max(oldest);
        if index + 1 >= self.syncs_sent {
            sync_sent
        } else {
            self.sync_times[(index % SYNC_HISTORY as u64) as usize].min(sync_sent)
        }
    }

    /// A guarded drive answered: the awaited answer, with the toggle alternating, from an
    /// operational node; anything else is a guarding failure.
    fn guard_answer(&mut self, leg: usize, state: NmtState, toggle: bool, r: &mut Readings) {
        let node = self.bus.nodes[leg].get();
        let Some(g) = self.guards[leg].as_mut() else { return };
        if g.asked_ns.is_none() {
            // Not asked (a heartbeat the drive still sends): no answer to judge.
            return;
        }
        let fault = if g.toggle.is_some_and(|expected| expected != toggle) {
            Some(GuardingFault::WrongToggle)
        } else if state != NmtState::Operational {
            Some(GuardingFault::NotOperational { state: state as u8 | (toggle as u8) << 7 })
        } else {
            None
        };
        g.asked_ns = None;
        g.toggle = Some(!toggle);
        if let Some(fault) = fault {
            r.guarding.get_or_insert(GuardingFailure { node, fault });
        }
    }

    /// Node guarding's due work: a request to each guarded drive whose turn it is; one still
    /// unanswered when the next is due is a failure. A drive whose guarding holds counts as heard.
    fn guard(&mut self, r: &mut Readings) -> Result<(), PortError> {
        let now = self.t.now_ns();
        for leg in 0..LEGS {
            let Some(g) = self.guards[leg].as_mut() else { continue };
            if now >= g.next_ns {
                if let Some(asked) = g.asked_ns {
                    r.guarding.get_or_insert(GuardingFailure { node: self.bus.nodes[leg].get(), fault: GuardingFault::NoAnswer { waited_ms: (now - asked) / 1_000_000 } });
                    continue;
                }
                g.asked_ns = Some(now);
                g.next_ns = now + g.every_ns;
                let request = self.bus.encode(&Message::GuardRequest { node: self.bus.nodes[leg] });
                self.t.send(&request).map_err(|source| PortError::Send { what: SendWhat::GuardRequest, source })?;
            }
            r.heartbeat_ns[leg] = Some(now);
        }
        Ok(())
    }

    /// Sorts one frame into the readings; feedback counts as this cycle's when `sync_sent` is set.
    fn take(&mut self, frame: &bridge::frame::Frame, r: &mut Readings, sync_sent: Option<u64>) {
        match self.bus.decode(frame) {
            Ok(Message::Feedback { node, position, velocity }) => match (self.bus.leg_of(node), sync_sent) {
                (Some(leg), Some(sync_sent)) if r.feedback[leg].is_none() => {
                    let latched_ns = self.earliest_latch(leg, sync_sent);
                    self.answered[leg] += 1;
                    let (q, qd) = (self.scaling[leg].decode_position(position), self.scaling[leg].decode_velocity(velocity));
                    r.feedback[leg] = Some(LegSample { q, qd, latched_ns, received_ns: self.t.now_ns() });
                }
                (Some(leg), None) => {
                    self.answered[leg] += 1;
                    r.late_feedback += 1;
                }
                (Some(leg), Some(_)) => self.answered[leg] += 1,
                _ => {}
            },
            Ok(Message::Status { node, statusword }) => {
                if let Some(leg) = self.bus.leg_of(node) {
                    r.statusword[leg] = Some(statusword);
                }
            }
            Ok(Message::Emcy { node, code, register, .. }) => {
                if r.emcy.is_none() {
                    r.emcy = Some(EmcyReading { node: node.get(), code, register });
                }
            }
            Ok(Message::Heartbeat { node, state }) => match self.bus.leg_of(node) {
                // A guard answer with the toggle 0 is the same frame as a heartbeat.
                Some(leg) if self.guards[leg].is_some() => self.guard_answer(leg, state, false, r),
                Some(leg) => r.heartbeat_ns[leg] = Some(self.t.now_ns()),
                None => {}
            },
            Ok(Message::GuardResponse { node, state, toggle }) => {
                if let Some(leg) = self.bus.leg_of(node).filter(|&leg| self.guards[leg].is_some()) {
                    self.guard_answer(leg, state, toggle, r);
                }
            }
            Ok(_) => {}
            Err(DecodeError::ErrorFrame { id }) => {
                r.error_frames += 1;
                match ControllerState::of(frame) {
                    Some(ControllerState::BusOff) => r.bus_off = Some(id),
                    Some(ControllerState::Passive) if r.error_passive.is_none() => r.error_passive = Some(frame.data()[1]),
                    _ => {}
                }
            }
            Err(e) => self.undecoded.count(&e),
        }
    }
}

impl PlantPort for BusPort<'_> {
    fn kind(&self) -> PortKind {
        match self.pacing {
            Pacing::Lockstep { .. } => PortKind::Lockstep,
            Pacing::RealTime { modelled: None, .. } => PortKind::RealTime,
            Pacing::RealTime { modelled: Some(_), .. } => PortKind::Modelled,
        }
    }

    fn wait(&mut self, cycle: u64) -> Wake {
        let wake = match &mut self.pacing {
            Pacing::Lockstep { .. } => Wake { scheduled_ns: None, woke_ns: self.t.now_ns(), cycle },
            Pacing::RealTime { clock, modelled, .. } => {
                let latency = modelled.as_mut().map_or(0, |m| m.wakeup.draw());
                clock.wait_on(cycle, self.t, latency)
            }
        };
        self.scheduled_ns = wake.scheduled_ns;
        wake
    }

    fn read(&mut self, cycle: u64, r: &mut Readings) -> Result<(), PortError> {
        r.clear(self.t.now_ns());
        r.latched_cycle = cycle;
        // Anything still queued belongs to earlier cycles: statuses count, feedback is late.
        for _ in 0..MAX_DRAINED_PER_CYCLE {
            match self.t.recv(Duration::ZERO).map_err(PortError::Receive)? {
                Some(rx) => self.take(&rx.frame, r, None),
                None => break,
            }
        }
        self.guard(r)?;
        let heartbeat_due = match self.pacing {
            Pacing::Lockstep { .. } => cycle % self.heartbeat_every == 0,
            Pacing::RealTime { .. } => {
                let now = self.t.now_ns();
                let due = now >= self.next_heartbeat_ns;
                if due {
                    self.next_heartbeat_ns = now + self.heartbeat_period_ns;
                }
                due
            }
        };
        // SYNC and, when due, the heartbeat as one burst, SYNC first (on CAN it wins the
        // arbitration anyway). The counter runs 1..=overflow (CiA 301), from 1 at the first SYNC.
        let sync = self.bus.encode(&sync_message(self.sync_counter_overflow, self.syncs_sent));
        // The SYNC's instant is taken as the send begins: the drives latch while the call is
        // still under way (loopback) or a frame time after, never after it returns, and the call's
        // return can be held (the measured after-send stamp lagged the drives' latch by 3–25 µs).
        let sync_sent = self.t.now_ns();
        let sent = if heartbeat_due {
            let heartbeat = self.bus.encode(&Message::Heartbeat { node: self.controller_node, state: NmtState::Operational });
            self.t.send_all(&[sync, heartbeat])
        } else {
            self.t.send(&sync)
        };
        sent.map_err(|source| PortError::Send { what: SendWhat::Sync, source })?;
        self.sync_sent_ns = sync_sent;
        r.sync_sent_ns = Some(sync_sent);
        self.sync_times[(self.syncs_sent % SYNC_HISTORY as u64) as usize] = sync_sent;
        self.syncs_sent += 1;
        let deadline = match &self.pacing {
            Pacing::Lockstep { feedback_timeout_ns } => sync_sent + feedback_timeout_ns,
            // A cycle that woke late (the OS held it) still gets half the window, so one late
            // wake-up costs one late cycle, not a run of missed ones.
            Pacing::RealTime { window_ns, .. } => (self.scheduled_ns.unwrap_or(sync_sent) + window_ns).max(sync_sent + window_ns / 2),
        };
        let mut last_in = sync_sent;
        while r.feedback.iter().any(Option::is_none) && r.emcy.is_none() && r.bus_off.is_none() && r.error_passive.is_none() {
            let now = self.t.now_ns();
            if now >= deadline {
                break;
            }
            let left = Duration::from_nanos(deadline - now);
            let received = match self.pacing {
                Pacing::Lockstep { .. } => bridge::transport::recv_spinning(&mut *self.t, bridge::transport::LOCKSTEP_SPIN, left),
                Pacing::RealTime { .. } => self.t.recv(left),
            };
            match received.map_err(PortError::Receive)? {
                Some(rx) => {
                    self.take(&rx.frame, r, Some(sync_sent));
                    last_in = self.t.now_ns();
                }
                None => break,
            }
        }
        if r.feedback.iter().all(Option::is_some) {
            r.bus_rtt_ns = Some(last_in - sync_sent);
        }
        r.now_ns = self.t.now_ns();
        self.read_end_ns = r.now_ns;
        // Where the drives latched (at the SYNC: after t_k by its lateness) and when this
        // cycle's forces act, both from t_k: the lag measured up to now, the compute and send as
        // they took lately, the RPDO1s' transit. In lockstep the forces act over the next SYNC's
        // period as if from t_k: no lag.
        let sync_late_s = self.scheduled_ns.map_or(0.0, |t_k| sync_sent.saturating_sub(t_k) as f64 * 1e-9);
        r.latched_lead_s = -sync_late_s;
        r.actuation_lag_s = match self.pacing {
            Pacing::Lockstep { .. } => 0.0,
            // A synchronous RPDO1 acts at the next SYNC, one period after this one's latch.
            Pacing::RealTime { .. } if self.commands_act_at_sync => sync_late_s + self.period_s,
            Pacing::RealTime { .. } => sync_late_s + r.now_ns.saturating_sub(sync_sent) as f64 * 1e-9 + self.read_to_write.unwrap_or(0.0) + self.command_transit_s,
        }
        .max(0.0);
        Ok(())
    }

    fn now_ns(&self) -> u64 {
        self.t.now_ns()
    }

    fn compute_done(&mut self) {
        if let Pacing::RealTime { modelled: Some(m), .. } = &mut self.pacing {
            let until = self.t.now_ns() + m.compute.draw();
            self.t.sleep_until_ns(until);
        }
    }

    fn write(&mut self, _cycle: u64, forces: &Vector6<f64>) -> Result<(), PortError> {
        // The six RPDO1 as one burst (one sendmmsg on the UDP bus).
        let mut frames = [bridge::frame::Frame::standard(0, &[]); LEGS];
        for (leg, f) in frames.iter_mut().enumerate() {
            let node = self.bus.nodes[leg];
            *f = self.bus.encode(&Message::Command { node, controlword: command::ENABLE_OPERATION, target_torque: self.scaling[leg].encode_force(forces[leg]) });
        }
        self.t.send_all(&frames).map_err(|source| PortError::Send { what: SendWhat::Rpdo1, source })?;
        if let Pacing::RealTime { .. } = self.pacing {
            let took = self.t.now_ns().saturating_sub(self.read_end_ns) as f64 * 1e-9;
            self.read_to_write = Some(match self.read_to_write {
                Some(smoothed) => smoothed + LAG_SMOOTHING * (took - smoothed),
                None => took,
            });
        }
        Ok(())
    }
}

/// The supervisor of a bus run, from the run's options; `now_ns` on the bus's clock.
pub fn supervisor_for(bus: &BusConfig, period_s: f64, opts: &RunOptions, now_ns: u64) -> Supervisor {
    let mut nodes = [0u8; LEGS];
    for (leg, n) in bus.nodes.iter().take(LEGS).enumerate() {
        nodes[leg] = n.get();
    }
    let cfg = SupervisorConfig {
        nodes,
        period_s,
        max_missed_cycles: opts.max_missed_cycles,
        max_leg_speed_m_s: opts.max_leg_speed_m_s,
        drive_heartbeat_timeout_ns: Some(opts.drive_heartbeat_timeout.as_nanos() as u64),
        enable_grace_cycles: 200,
    };
    Supervisor::new(cfg, now_ns)
}

/// The SYNC after `syncs_sent` others: its counter runs 1..=overflow (CiA 301 0x1019), from 1
/// at the first SYNC; none where `overflow` is 0.
pub fn sync_message(overflow: u8, syncs_sent: u64) -> Message {
    Message::Sync { counter: (overflow > 0).then(|| (syncs_sent % overflow as u64) as u8 + 1) }
}

/// What the cyclic phase leaves behind: the frames that did not decode, and the SYNCs sent (the
/// safe stop's SYNCs continue their count).
#[derive(Debug, Clone, Default)]
pub struct CyclicEnd {
    pub undecoded: DecodeCounters,
    pub syncs_sent: u64,
    /// Sends that found the transmit queue full and waited for room (`Transport::queue_full_waits`).
    pub queue_full_waits: u64,
}

/// The measurement the first cycle holds if a drive's first feedback is missing: the reference.
pub fn initial_measurement(cycle: &ControlCycle) -> Measurement {
    match cycle.reference(0) {
        Ok(r) => Measurement { q: r.q, qd: r.qd },
        Err(_) => Measurement { q: Vector6::zeros(), qd: Vector6::zeros() },
    }
}

/// The cyclic phase on a bus: the one control loop with a bus port. `out` is allocated by the
/// caller; the phase allocates nothing.
#[allow(clippy::too_many_arguments)]
pub fn cyclic(
    t: &mut dyn Transport,
    bus: &BusConfig,
    scaling: &[PdoScaling; LEGS],
    guard_times: &[Option<Duration>; LEGS],
    cycle: &mut ControlCycle,
    opts: &RunOptions,
    cycles: u64,
    stop: &AtomicBool,
    out: &mut LoopOutcome,
    telemetry: &mut dyn FnMut(&ControllerSample),
) -> Result<CyclicEnd, RunError> {
    let period_s = cycle.period_s;
    let mut supervisor = supervisor_for(bus, period_s, opts, t.now_ns());
    let waits_before = t.queue_full_waits();
    let mut port = BusPort::new(t, bus, *scaling, guard_times, period_s, opts)?;
    let initial = initial_measurement(cycle);
    run_loop(&mut port, LoopController { cycle, supervisor: &mut supervisor, initial }, LoopBounds { cycles, stop }, out, telemetry);
    Ok(CyclicEnd { undecoded: port.undecoded, syncs_sent: port.syncs_sent, queue_full_waits: port.t.queue_full_waits() - waits_before })
}
