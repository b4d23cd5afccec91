//! The controller on a bus: start-up of the six drives, the 1 kHz cyclic phase, the safe stop.
//!
//! Cycle k: sleep until t_k (clock_nanosleep, absolute) → SYNC → collect the six TPDO1 until the
//! feedback deadline inside the period → law → six RPDO1. Missing feedback is counted and the
//! last value held; a drive missing for more than `max_missed_cycles` consecutive cycles, an EMCY,
//! or a drive leaving Operation enabled ends the run in the safe state (quick stop, disable
//! voltage, NMT stop). Nothing in the cyclic phase allocates or blocks without a deadline.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use bridge::canopen::{object, BusConfig, DecodeCounters, Message, NmtCommand, NodeId, PdoMapping, MODE_CYCLIC_SYNC_TORQUE};
use bridge::cia402::{command, State};
use bridge::scaling::PdoScaling;
use bridge::sdo::SdoClient;
use bridge::telemetry::{flag, ControllerSample};
use bridge::transport::Transport;
use bridge::LEGS;
use nalgebra::Vector6;

use crate::cycle::ControlCycle;
use crate::laws::Measurement;
use bridge::timing::{self as rt, Latencies};

#[derive(Debug, Clone)]
pub struct RunOptions {
    pub period_s: f64,
    pub cycles: u64,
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
}

impl Default for RunOptions {
    fn default() -> RunOptions {
        RunOptions {
            period_s: 1e-3,
            cycles: 6000,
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
        }
    }
}

/// Why the cyclic phase ended early (also in the final telemetry sample, as a number).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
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
}

/// SocketCAN error classes (linux/can/error.h) the controller tells apart.
pub mod can_error {
    pub const BUS_OFF: u32 = 0x40;
}

/// Most overrunning cycles listed by index (all are counted).
pub const MAX_LISTED_OVERRUNS: usize = 1000;

pub struct RunOutcome {
    pub cycles_run: u64,
    pub overruns: u64,
    pub overrun_cycles: Vec<u64>,
    pub missed_feedback: u64,
    pub late_feedback: u64,
    pub undecoded: DecodeCounters,
    pub latencies: Latencies,
    /// Why the cyclic phase ended early (None: it ran all its cycles).
    pub stop_reason: Option<String>,
    pub stop_cause: Option<StopCause>,
    /// Error frames received (SocketCAN), by any class.
    pub bus_errors: u64,
    pub emcy_received: u64,
    /// The last cycle in which every drive's feedback came in.
    pub last_complete_cycle: Option<u64>,
}

fn send(t: &mut dyn Transport, bus: &BusConfig, m: Message) -> Result<(), String> {
    t.send(&bus.encode(&m)).map_err(|e| e.to_string())
}

/// Waits for a boot-up or heartbeat of every node; the error names the silent ones.
pub fn wait_for_nodes(t: &mut dyn Transport, bus: &BusConfig, timeout: Duration) -> Result<(), String> {
    let deadline = Instant::now() + timeout;
    let mut seen = vec![false; bus.nodes.len()];
    while seen.iter().any(|s| !s) {
        let now = Instant::now();
        if now >= deadline {
            let silent: Vec<String> = bus.nodes.iter().zip(&seen).filter(|(_, s)| !**s).map(|(n, _)| n.get().to_string()).collect();
            return Err(format!("no boot-up or heartbeat from node(s) {} within {:.1} s", silent.join(", "), timeout.as_secs_f64()));
        }
        if let Some(rx) = t.recv(deadline - now).map_err(|e| e.to_string())? {
            if let Ok(Message::Heartbeat { node, .. }) = bus.decode(&rx.frame) {
                if let Some(leg) = bus.leg_of(node) {
                    seen[leg] = true;
                }
            }
        }
    }
    Ok(())
}

fn check_mapping(sdo: &mut SdoClient, t: &mut dyn Transport, node: NodeId, index: u16, expected: &[bridge::canopen::MappedObject], what: &str) -> Result<(), String> {
    let n = sdo.upload(t, node, index, 0).map_err(|e| e.to_string())?;
    let mut found = Vec::new();
    for sub in 1..=n.min(8) as u8 {
        found.push(bridge::canopen::MappedObject::from_entry(sdo.upload(t, node, index, sub).map_err(|e| e.to_string())?));
    }
    if found != expected {
        return Err(format!("node {}: {what} mapping {index:#06x} is {found:?}, the controller expects {expected:?}", node.get()));
    }
    Ok(())
}

/// Checks every drive over SDO (mode 10, rated force, PDO mappings), sets the cycle period,
/// starts the nodes and walks every drive to Switched on. Operation is enabled by the first
/// cyclic RPDO, so the legs are released exactly when the first law force arrives.
pub fn start_up(t: &mut dyn Transport, bus: &BusConfig, mapping: &PdoMapping, rated_force_n: f64, opts: &RunOptions) -> Result<[State; LEGS], String> {
    wait_for_nodes(t, bus, opts.boot_timeout)?;
    let mut sdo = SdoClient::new(bus, opts.sdo_timeout);
    let mut states = [State::NotReadyToSwitchOn; LEGS];
    for (leg, &node) in bus.nodes.iter().enumerate() {
        let err = |e: bridge::sdo::SdoError| e.to_string();
        sdo.download(t, node, object::MODES_OF_OPERATION, 0, &[MODE_CYCLIC_SYNC_TORQUE as u8]).map_err(err)?;
        let mode = sdo.upload(t, node, object::MODES_OF_OPERATION_DISPLAY, 0).map_err(err)? as u8 as i8;
        if mode != MODE_CYCLIC_SYNC_TORQUE {
            return Err(format!("node {}: modes of operation display is {mode}, not 10 (cyclic synchronous torque)", node.get()));
        }
        let rated = sdo.upload(t, node, object::MOTOR_RATED_TORQUE, 0).map_err(err)? as f64;
        if (rated - rated_force_n).abs() > 0.5 {
            return Err(format!("node {}: rated force 0x6076 is {rated} N, the rig file says {rated_force_n} N", node.get()));
        }
        check_mapping(&mut sdo, t, node, object::RPDO1_MAPPING, &mapping.rpdo1, "RPDO1")?;
        check_mapping(&mut sdo, t, node, object::TPDO1_MAPPING, &mapping.tpdo1, "TPDO1")?;
        check_mapping(&mut sdo, t, node, object::TPDO2_MAPPING, &mapping.tpdo2, "TPDO2")?;
        let period_us = (opts.period_s * 1e6).round() as u32;
        sdo.download(t, node, object::COMMUNICATION_CYCLE_PERIOD, 0, &period_us.to_le_bytes()).map_err(err)?;
        // The drive watches the controller's heartbeat (0x1016:1 = producer node << 16 | time in ms).
        let consumer = (opts.controller_node as u32) << 16 | (opts.controller_heartbeat_timeout.as_millis() as u32 & 0xFFFF);
        sdo.download(t, node, object::HEARTBEAT_CONSUMER_TIME, 1, &consumer.to_le_bytes()).map_err(err)?;
        let sw = sdo.upload(t, node, object::STATUSWORD, 0).map_err(err)? as u16;
        states[leg] = State::from_statusword(sw).ok_or_else(|| format!("node {}: statusword {sw:#06x} is no CiA 402 state", node.get()))?;
    }
    let controller_node = NodeId::new(opts.controller_node)?;
    let heartbeat = Message::Heartbeat { node: controller_node, state: bridge::canopen::NmtState::Operational };
    send(t, bus, heartbeat)?;
    send(t, bus, Message::Nmt { command: NmtCommand::Start, node: None })?;
    let deadline = Instant::now() + Duration::from_secs(2);
    let mut controlwords = [0u16; LEGS];
    while states.iter().any(|s| *s != State::SwitchedOn) {
        if Instant::now() >= deadline {
            let stuck: Vec<String> = bus.nodes.iter().zip(&states).filter(|(_, s)| **s != State::SwitchedOn).map(|(n, s)| format!("node {} in {s:?}", n.get())).collect();
            return Err(format!("drives did not reach Switched on within 2 s: {}", stuck.join(", ")));
        }
        for (leg, &node) in bus.nodes.iter().enumerate() {
            let cw = match states[leg] {
                State::SwitchedOn => continue,
                State::OperationEnabled => command::DISABLE_OPERATION,
                // A fault reset needs a rising edge of bit 7.
                State::Fault if controlwords[leg] & 0x80 != 0 => command::DISABLE_VOLTAGE,
                s => s.command_towards_operation().unwrap_or(command::DISABLE_VOLTAGE),
            };
            controlwords[leg] = cw;
            send(t, bus, Message::Command { node, controlword: cw, target_torque: 0 })?;
        }
        send(t, bus, heartbeat)?;
        let until = Instant::now() + Duration::from_millis(50);
        while let Some(rx) = t.recv(until.saturating_duration_since(Instant::now())).map_err(|e| e.to_string())? {
            if let Ok(Message::Status { node, statusword }) = bus.decode(&rx.frame) {
                if let (Some(leg), Some(s)) = (bus.leg_of(node), State::from_statusword(statusword)) {
                    states[leg] = s;
                }
            }
        }
    }
    Ok(states)
}

/// The safe state: quick stop, disable voltage, NMT stop. Best effort: every step is tried.
pub fn shut_down(t: &mut dyn Transport, bus: &BusConfig) -> Vec<String> {
    let mut errors = Vec::new();
    for cw in [command::QUICK_STOP, command::DISABLE_VOLTAGE] {
        for &node in &bus.nodes {
            if let Err(e) = send(t, bus, Message::Command { node, controlword: cw, target_torque: 0 }) {
                errors.push(e);
            }
        }
    }
    if let Err(e) = send(t, bus, Message::Nmt { command: NmtCommand::Stop, node: None }) {
        errors.push(e);
    }
    errors
}

/// Per-cycle bookkeeping that lives outside the loop, so the loop allocates nothing.
struct CycleIo {
    measurement: Measurement,
    have: [bool; LEGS],
    missing_for: [u32; LEGS],
    states: [State; LEGS],
    last_heartbeat_ns: [u64; LEGS],
    /// Whether a leg has reported at least once (jumps are judged from the second report).
    reported: [bool; LEGS],
    enabled_seen: [bool; LEGS],
    /// When the SYNC of each leg's last accepted sample was sent.
    last_sample_sync_ns: [u64; LEGS],
}

impl RunOutcome {
    /// Everything the cyclic phase records into, allocated up front.
    fn stop(&mut self, cause: StopCause, reason: String) {
        self.stop_cause = Some(cause);
        self.stop_reason = Some(reason);
    }

    pub fn new() -> RunOutcome {
        RunOutcome {
            cycles_run: 0,
            overruns: 0,
            overrun_cycles: Vec::with_capacity(MAX_LISTED_OVERRUNS),
            missed_feedback: 0,
            late_feedback: 0,
            undecoded: DecodeCounters::default(),
            latencies: Latencies::new(),
            stop_reason: None,
            stop_cause: None,
            bus_errors: 0,
            emcy_received: 0,
            last_complete_cycle: None,
        }
    }
}

impl Default for RunOutcome {
    fn default() -> RunOutcome {
        RunOutcome::new()
    }
}

/// The cyclic phase. Returns when all cycles ran, on a fault, or when `stop` is set. `out` is
/// allocated by the caller: the phase itself allocates nothing (until it writes a stop reason).
#[allow(clippy::too_many_arguments)]
///
/// `telemetry` gets one sample per cycle (after the cycle's RPDOs are out) and a last one flagged
/// `FINAL` (with the index after the last cycle); it must not block or allocate either.
pub fn cyclic(
    t: &mut dyn Transport,
    bus: &BusConfig,
    scaling: &PdoScaling,
    cycle: &mut ControlCycle,
    initial: Measurement,
    opts: &RunOptions,
    stop: &AtomicBool,
    out: &mut RunOutcome,
    telemetry: &mut dyn FnMut(&ControllerSample),
) {
    let period_ns = (opts.period_s * 1e9).round() as u64;
    let mut io = CycleIo { measurement: initial, have: [false; LEGS], missing_for: [0; LEGS], states: [State::SwitchedOn; LEGS], last_heartbeat_ns: [rt::now_ns(); LEGS], reported: [false; LEGS], enabled_seen: [false; LEGS], last_sample_sync_ns: [0; LEGS] };
    let heartbeat_every = ((opts.heartbeat_period.as_secs_f64() / opts.period_s).round() as u64).max(1);
    let controller_node = NodeId::new(opts.controller_node).unwrap_or(bus.nodes[0]);
    let t0 = rt::now_ns() + period_ns;
    let mut previous_wake = 0u64;
    for k in 0..opts.cycles {
        if stop.load(Ordering::Relaxed) {
            out.stop(StopCause::Signal, "stopped by a signal".into());
            break;
        }
        let target = t0 + k * period_ns;
        rt::sleep_until_ns(target);
        let wake = rt::now_ns();
        rt::record(&mut out.latencies.wakeup, wake.saturating_sub(target));
        let period_of_this_cycle = if previous_wake > 0 { wake - previous_wake } else { 0 };
        if previous_wake > 0 {
            rt::record(&mut out.latencies.period, period_of_this_cycle);
        }
        previous_wake = wake;

        // Anything still queued belongs to earlier cycles: statuses count, feedback is late.
        if let Err((cause, reason)) = drain(t, bus, &mut io, out) {
            out.stop(cause, reason);
            break;
        }
        if k % heartbeat_every == 0 {
            if let Err(e) = t.send(&bus.encode(&Message::Heartbeat { node: controller_node, state: bridge::canopen::NmtState::Operational })) {
                out.stop(StopCause::SendFailed, format!("cycle {k}: heartbeat not sent: {e}"));
                break;
            }
        }
        // A drive whose heartbeat stopped is gone, even if frames of it are still queued.
        let now = rt::now_ns();
        if let Some(leg) = (0..LEGS).find(|&l| now.saturating_sub(io.last_heartbeat_ns[l]) > opts.drive_heartbeat_timeout.as_nanos() as u64) {
            out.stop(StopCause::HeartbeatLost, format!("node {}: heartbeat lost (none for {} ms) at cycle {k}", bus.nodes[leg].get(), (now - io.last_heartbeat_ns[leg]) / 1_000_000));
            break;
        }
        if let Err(e) = t.send(&bus.encode(&Message::Sync { counter: None })) {
            out.stop(StopCause::SendFailed, format!("cycle {k}: SYNC not sent: {e}"));
            break;
        }
        let sync_sent = rt::now_ns();
        // The deadline sits inside the period; a cycle that woke late (the OS held it) still gets
        // half the window, so one late wake-up costs one late cycle, not a run of missed ones.
        let window = (opts.feedback_deadline_fraction * period_ns as f64) as u64;
        let deadline = if opts.lockstep { sync_sent + opts.lockstep_feedback_timeout.as_nanos() as u64 } else { (target + window).max(sync_sent + window / 2) };
        io.have = [false; LEGS];
        let mut count = 0;
        let mut last_in = sync_sent;
        while count < LEGS {
            let now = rt::now_ns();
            if now >= deadline {
                break;
            }
            let rx = match t.recv(Duration::from_nanos(deadline - now)) {
                Ok(Some(rx)) => rx,
                Ok(None) => break,
                Err(e) => {
                    out.stop(StopCause::ReceiveFailed, format!("cycle {k}: receive failed: {e}"));
                    break;
                }
            };
            match bus.decode(&rx.frame) {
                Ok(Message::Feedback { node, position, velocity }) => {
                    if let Some(leg) = bus.leg_of(node) {
                        if !io.have[leg] {
                            let q = scaling.decode_position(position);
                            let qd = scaling.decode_velocity(velocity);
                            // Faster than the rig can move in the time since this leg's last sample
                            // (latched at SYNC times, so the SYNC interval is the elapsed time): a
                            // sensor or bus fault, never applied.
                            let elapsed_s = (sync_sent.saturating_sub(io.last_sample_sync_ns[leg])) as f64 * 1e-9;
                            let allowed = opts.max_leg_speed_m_s * elapsed_s.max(opts.period_s) * 1.5 + 1e-4;
                            if io.reported[leg] && ((q - io.measurement.q[leg]).abs() > allowed || qd.abs() > opts.max_leg_speed_m_s) {
                                out.stop(StopCause::FeedbackJump, format!(
                                    "node {}: implausible feedback at cycle {k}: position {:.4} → {q:.4} m, velocity {qd:.3} m/s (the rig moves at most {} m/s)",
                                    node.get(), io.measurement.q[leg], opts.max_leg_speed_m_s));
                                break;
                            }
                            io.reported[leg] = true;
                            io.last_sample_sync_ns[leg] = sync_sent;
                            io.measurement.q[leg] = q;
                            io.measurement.qd[leg] = qd;
                            io.have[leg] = true;
                            count += 1;
                            last_in = rt::now_ns();
                        }
                    }
                }
                other => {
                    if let Err((cause, reason)) = handle_async(bus, other, &mut io, out) {
                        out.stop(cause, reason);
                        break;
                    }
                }
            }
        }
        if out.stop_reason.is_some() {
            break;
        }
        if count == LEGS {
            rt::record(&mut out.latencies.bus_rtt, last_in - sync_sent);
            out.last_complete_cycle = Some(k);
        }
        for leg in 0..LEGS {
            if io.have[leg] {
                io.missing_for[leg] = 0;
            } else {
                out.missed_feedback += 1;
                io.missing_for[leg] += 1;
            }
        }
        if let Some(leg) = (0..LEGS).find(|&l| io.missing_for[l] > opts.max_missed_cycles) {
            out.stop(StopCause::FeedbackMissing, format!("node {}: no feedback for {} consecutive cycles (at cycle {k})", bus.nodes[leg].get(), io.missing_for[leg]));
            break;
        }
        // A drive reported enabled must stay so; one never reported enabled gets 200 cycles (its
        // status frame may be lost; TPDO2 repeats every 100 ms).
        for leg in 0..LEGS {
            if io.states[leg] == State::OperationEnabled {
                io.enabled_seen[leg] = true;
            }
        }
        {
            if let Some(leg) = (0..LEGS).find(|&l| io.states[l] != State::OperationEnabled && (io.enabled_seen[l] || k >= 200)) {
                out.stop(StopCause::DriveNotEnabled, format!("node {}: drive left Operation enabled (now {:?}) at cycle {k}", bus.nodes[leg].get(), io.states[leg]));
                break;
            }
        }
        let compute_start = rt::now_ns();
        let law = match cycle.compute(k, k, &io.measurement) {
            Ok(o) => o,
            Err(e) => {
                out.stop(StopCause::Law, e.to_string());
                break;
            }
        };
        let compute_end = rt::now_ns();
        rt::record(&mut out.latencies.compute, compute_end - compute_start);
        let mut send_failed = None;
        for (leg, &node) in bus.nodes.iter().enumerate() {
            let m = Message::Command { node, controlword: command::ENABLE_OPERATION, target_torque: scaling.encode_force(law.forces[leg]) };
            if let Err(e) = t.send(&bus.encode(&m)) {
                send_failed = Some((node, e));
                break;
            }
        }
        if let Some((node, e)) = send_failed {
            out.stop(StopCause::SendFailed, format!("cycle {k}: RPDO1 to node {} not sent: {e}", node.get()));
            break;
        }
        let end = rt::now_ns();
        rt::record(&mut out.latencies.cycle, end - wake);
        let overrun = end > target + period_ns;
        if overrun {
            out.overruns += 1;
            if out.overrun_cycles.len() < out.overrun_cycles.capacity() {
                out.overrun_cycles.push(k);
            }
        }
        out.cycles_run = k + 1;
        let mut sample = ControllerSample {
            cycle: k,
            t_s: cycle.time_of(k),
            wakeup_ns: wake.saturating_sub(target),
            period_ns: period_of_this_cycle,
            compute_ns: compute_end - compute_start,
            bus_rtt_ns: if count == LEGS { last_in - sync_sent } else { 0 },
            cycle_ns: end - wake,
            nominal_period_ns: period_ns,
            missed_feedback_total: out.missed_feedback,
            overruns_total: out.overruns,
            bus_errors_total: out.bus_errors,
            missing_legs: (0..LEGS).filter(|&l| !io.have[l]).fold(0, |m, l| m | 1 << l),
            flags: if overrun { flag::OVERRUN } else { 0 } | if count < LEGS { flag::FEEDBACK_MISSING } else { 0 } | if opts.lockstep { flag::LOCKSTEP } else { 0 },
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
    let last = ControllerSample {
        cycle: out.cycles_run,
        t_s: cycle.time_of(out.cycles_run),
        nominal_period_ns: period_ns,
        missed_feedback_total: out.missed_feedback,
        overruns_total: out.overruns,
        bus_errors_total: out.bus_errors,
        stop_cause: out.stop_cause.map_or(0, |c| c as u32),
        flags: flag::FINAL | if out.stop_reason.is_some() { flag::SAFE_STOP } else { 0 },
        ..ControllerSample::default()
    };
    telemetry(&last);
}

/// Reads whatever is queued without waiting.
fn drain(t: &mut dyn Transport, bus: &BusConfig, io: &mut CycleIo, out: &mut RunOutcome) -> Result<(), (StopCause, String)> {
    while let Some(rx) = t.recv(Duration::ZERO).map_err(|e| (StopCause::ReceiveFailed, format!("receive failed: {e}")))? {
        match bus.decode(&rx.frame) {
            Ok(Message::Feedback { .. }) => out.late_feedback += 1,
            other => handle_async(bus, other, io, out)?,
        }
    }
    Ok(())
}

/// Statuses, EMCY, heartbeats, error frames and undecodable frames, whenever they arrive.
fn handle_async(bus: &BusConfig, m: Result<Message, bridge::canopen::DecodeError>, io: &mut CycleIo, out: &mut RunOutcome) -> Result<(), (StopCause, String)> {
    match m {
        Ok(Message::Status { node, statusword }) => {
            if let Some(leg) = bus.leg_of(node) {
                io.states[leg] = State::from_statusword(statusword).unwrap_or(State::NotReadyToSwitchOn);
            }
        }
        Ok(Message::Emcy { node, code, register, .. }) => {
            out.emcy_received += 1;
            return Err((StopCause::Emcy, format!("node {}: EMCY error code {code:#06x} (error register {register:#04x})", node.get())));
        }
        Ok(Message::Heartbeat { node, .. }) => {
            if let Some(leg) = bus.leg_of(node) {
                io.last_heartbeat_ns[leg] = rt::now_ns();
            }
        }
        Ok(_) => {}
        Err(bridge::canopen::DecodeError::ErrorFrame { id }) => {
            out.bus_errors += 1;
            if id & can_error::BUS_OFF != 0 {
                return Err((StopCause::BusOff, format!("bus-off (error frame class {id:#x})")));
            }
        }
        Err(e) => out.undecoded.count(&e),
    }
    Ok(())
}

/// The measurement the first cycle holds if a drive's first feedback is missing: the reference.
pub fn initial_measurement(cycle: &ControlCycle) -> Measurement {
    match cycle.reference(0) {
        Ok(r) => Measurement { q: r.q, qd: r.qd },
        Err(_) => Measurement { q: Vector6::zeros(), qd: Vector6::zeros() },
    }
}
