//! The boot: six drives from boot-up to Switched on, as CiA 302-2 has a master boot its slaves —
//! a state machine per drive (`drive.rs`) running the steps its plan (`plan.rs`) computed from
//! the bus file, all six advanced together by one loop (`run_plans`): each drive has at most one
//! SDO exchange outstanding (CiA 301 serialises SDO per server, not per bus), so six drives take
//! about as long as the slowest one. Every wait is on the bus clock (`Transport::now_ns`, a
//! modelled bus's virtual time included) with a deadline from the bus file. `controller check`
//! runs the same plans with uploads only (`survey`); the safe state at the end is `shut_down`.

mod drive;
mod error;
mod findings;
mod link;
mod pdo;
mod plan;
mod report;
mod survey;
mod walk;

use std::time::Duration;

use bridge::bus_file::BusSetup;
use bridge::canopen::{BusConfig, Message, NmtCommand, NmtState, NodeId};
use bridge::cia402::{command, State};
use bridge::frame::Frame;
use bridge::transport::{deadline_after, Transport, TransportError};
use bridge::LEGS;

use crate::bus_port::RunOptions;

pub use drive::{DriveBoot, Mode, Phase};
pub use pdo::PdoHeld;
pub use error::StartUpError;
pub use plan::{boot_plans, boot_up_plans, DrivePlan, Effect, Inspected, PdoTarget, Request, Setting, Step, GUARD_PROBE, POLL};
pub use report::{DriveIdentity, DriveReport, DriveSurvey, PdoSurvey, StepRecord};
pub use survey::describe_survey;

/// The period `survey` assumes the boot would write into 0x1006 (the controller's default rate).
pub const DEFAULT_PERIOD_S: f64 = 1e-3;

fn send(t: &mut dyn Transport, bus: &BusConfig, m: Message) -> Result<(), TransportError> {
    t.send(&bus.encode(&m))
}

/// Runs every drive's plan to its end, all at once, and returns what each found. The nodes must
/// be heard within `boot_timeout` (the error names every silent one); `heartbeat`: the
/// controller's node and period, produced from the first drive that consumes it. The first
/// refusal (in leg order when several come at one instant) ends the boot.
pub fn run_plans(t: &mut dyn Transport, bus: &BusConfig, plans: &[DrivePlan], mode: Mode, boot_timeout: Duration, heartbeat: Option<(NodeId, Duration)>) -> Result<Vec<DriveReport>, StartUpError> {
    let start_ns = t.now_ns();
    let boot_deadline = deadline_after(t, boot_timeout);
    let mut drives: Vec<DriveBoot> = plans.iter().map(|p| DriveBoot::new(p, mode, start_ns)).collect();
    let mut next_heartbeat_ns = None;
    loop {
        let now = t.now_ns();
        drives.iter_mut().for_each(|d| d.on_clock(now));
        let frames: Vec<Frame> = drives.iter_mut().flat_map(|d| d.take_frames()).map(|m| bus.encode(&m)).collect();
        if !frames.is_empty() {
            t.send_all(&frames)?;
        }
        if let Some(e) = drives.iter_mut().find_map(|d| d.take_failure()) {
            return Err(e);
        }
        if drives.iter().all(|d| d.is_ready()) {
            return Ok(drives.into_iter().map(|d| d.report).collect());
        }
        let waiting = drives.iter().any(|d| d.is_waiting_for_boot_up());
        if waiting && now >= boot_deadline {
            let silent = drives.iter().filter(|d| d.is_waiting_for_boot_up()).map(|d| d.node().get()).collect();
            return Err(StartUpError::Silent { silent, timeout: boot_timeout });
        }
        // The drives watch the controller's heartbeat from their 0x1016 on.
        if let Some((node, period)) = heartbeat.filter(|_| drives.iter().any(|d| d.watches_controller())) {
            if next_heartbeat_ns.is_none_or(|h| now >= h) {
                send(t, bus, Message::Heartbeat { node, state: NmtState::Operational })?;
                next_heartbeat_ns = Some(deadline_after(t, period));
            }
        }
        let due = drives.iter().filter_map(|d| d.next_due_ns()).chain(waiting.then_some(boot_deadline)).chain(next_heartbeat_ns).min().unwrap_or(now + POLL.as_nanos() as u64);
        let Some(rx) = t.recv(Duration::from_nanos(due.saturating_sub(now)))? else { continue };
        let now = t.now_ns();
        match bus.decode(&rx.frame) {
            Ok(Message::Heartbeat { node, state }) => drives.iter_mut().filter(|d| d.node() == node).for_each(|d| d.on_heard(state == NmtState::BootUp, now)),
            Ok(Message::GuardResponse { node, .. }) => drives.iter_mut().filter(|d| d.node() == node).for_each(|d| d.on_heard(false, now)),
            Ok(Message::SdoResponse { node, payload }) => drives.iter_mut().filter(|d| d.node() == node).for_each(|d| d.on_sdo_response(&payload, now)),
            _ => {}
        }
    }
}

/// Brings every drive of `setup` to Switched on in pre-operational, then starts the nodes, just
/// before the first SYNC (some drives raise a SYNC alarm when operational without one).
/// Operation is enabled by the first cyclic RPDO, so the legs are released exactly when the
/// first law force arrives. Every refusal names the node, the object and the remedy.
pub(crate) fn start_up(t: &mut dyn Transport, setup: &BusSetup, max_force_n: f64, period_s: f64, opts: &RunOptions) -> Result<[State; LEGS], StartUpError> {
    let bus = &setup.bus;
    let controller = NodeId::new(opts.controller_node)?;
    let plans = boot_plans(setup, max_force_n, period_s, opts)?;
    run_plans(t, bus, &plans, Mode::Boot, setup.boot_timeout.unwrap_or(opts.boot_timeout), Some((controller, opts.heartbeat_period)))?;
    send(t, bus, Message::Heartbeat { node: controller, state: NmtState::Operational })?;
    send(t, bus, Message::Nmt { command: NmtCommand::Start, node: None })?;
    Ok([State::SwitchedOn; LEGS])
}

/// `controller check`: the boot's plans with uploads only (no SDO download, no NMT), for the
/// paper rig's peak force and the default period; what each step found and what the boot would
/// write or refuse.
pub fn survey(t: &mut dyn Transport, setup: &BusSetup, opts: &RunOptions) -> Result<Vec<DriveSurvey>, StartUpError> {
    survey_as(t, setup, opts, bridge::Rig::paper().max_force_n, DEFAULT_PERIOD_S)
}

/// As `survey`, for a rig's peak force and a period.
pub fn survey_as(t: &mut dyn Transport, setup: &BusSetup, opts: &RunOptions, max_force_n: f64, period_s: f64) -> Result<Vec<DriveSurvey>, StartUpError> {
    let plans = boot_plans(setup, max_force_n, period_s, opts)?;
    run_plans(t, &setup.bus, &plans, Mode::Dry, setup.boot_timeout.unwrap_or(opts.boot_timeout), None)
}

/// Waits for a boot-up or heartbeat of every node; the error names the silent ones.
pub fn wait_for_nodes(t: &mut dyn Transport, bus: &BusConfig, timeout: Duration) -> Result<(), StartUpError> {
    wait_for_nodes_guarding(t, bus, &vec![false; bus.nodes.len()], timeout)
}

/// As `wait_for_nodes`; the nodes marked `guarded` (no heartbeat, perhaps no boot-up: they were
/// already running) are also asked by node guarding every `GUARD_PROBE`, and an answer counts.
pub fn wait_for_nodes_guarding(t: &mut dyn Transport, bus: &BusConfig, guarded: &[bool], timeout: Duration) -> Result<(), StartUpError> {
    run_plans(t, bus, &boot_up_plans(bus, guarded, timeout), Mode::Dry, timeout, None).map(|_| ())
}

/// The safe state: quick stop, disable voltage, NMT stop. Best effort: every step is tried, and
/// every failure is returned. A SYNC follows each command so that drives with a synchronous
/// RPDO1 act on it (CiA 301: a synchronous RPDO takes effect at the next SYNC); its counter
/// continues from the cyclic phase's `syncs_sent`.
pub(crate) fn shut_down(t: &mut dyn Transport, bus: &BusConfig, sync_counter_overflow: u8, syncs_sent: u64) -> Vec<TransportError> {
    let mut errors = Vec::new();
    for (k, cw) in [command::QUICK_STOP, command::DISABLE_VOLTAGE].into_iter().enumerate() {
        for &node in &bus.nodes {
            if let Err(e) = send(t, bus, Message::Command { node, controlword: cw, target_torque: 0 }) {
                errors.push(e);
            }
        }
        if let Err(e) = send(t, bus, crate::bus_port::sync_message(sync_counter_overflow, syncs_sent + k as u64)) {
            errors.push(e);
        }
    }
    if let Err(e) = send(t, bus, Message::Nmt { command: NmtCommand::Stop, node: None }) {
        errors.push(e);
    }
    errors
}
