//! What the boot does with each drive, as data: the steps computed from the bus file, in order,
//! each with the values it writes and the deadline it waits by. The per-drive machine
//! (`drive.rs`) runs them; `controller check` runs the same steps with uploads only.

use std::time::Duration;

use bridge::bus_file::{AbortConnection, BusSetup, DriveSetup, ExpectedIdentity, FaultReaction, ForceSetup, Supervision};
use bridge::canopen::{object, BusConfig, MappedObject, NodeId, MODE_CYCLIC_SYNC_TORQUE};
use bridge::cia402::command;
use bridge::cob::PdoKind;

use super::error::StartUpError;
use crate::bus_port::RunOptions;

/// One drive's boot.
#[derive(Debug, Clone)]
pub struct DrivePlan {
    pub leg: usize,
    pub node: NodeId,
    /// How long each SDO answer may take (the node's `sdo_timeout_ms`, else `--sdo-timeout`).
    pub sdo_timeout: Duration,
    pub steps: Vec<Step>,
}

/// One step of a drive's boot.
#[derive(Debug, Clone)]
pub enum Step {
    /// The node's communication reset (CiA 302-2), then its boot-up; a heartbeat or guard answer
    /// counts from `GUARD_PROBE` after the reset (a guarded node is asked every `GUARD_PROBE`);
    /// then the node is sent to pre-operational (in case it did not reset). A dry run does not
    /// reset: any of the three counts at once.
    BootUp { guarded: bool },
    /// 0x1000 must name CiA 402; 0x1018:1–4 against the bus file; 0x1008 by segmented upload.
    Identify(ExpectedIdentity),
    /// Read the PDO; where it differs, write it by CiA 301's sequence and read it back.
    Pdo(PdoTarget),
    /// One object written.
    Write(Setting),
    /// 0x6076 must hold the bus file's rated force or torque.
    Rated { expected: u32, force: ForceSetup },
    /// 0x1017: the producer time, or 0 for a guarded node (which may lack the object).
    Heartbeat { producer_ms: u16, guarded: bool },
    /// Read only, for the report: what the drive supports.
    Inspect(Inspected),
    /// 0x6061 polled every `POLL` until it shows mode 10, up to `timeout` after 0x6060 was written.
    AwaitMode { timeout: Duration },
    /// CiA 402 to Switched on by SDO; a Fault gets `attempts` resets, each awaited `reset_timeout`.
    SwitchOn { attempts: u32, reset_timeout: Duration },
}

/// A PDO as the bus file wants it.
#[derive(Debug, Clone)]
pub struct PdoTarget {
    pub kind: &'static PdoKind,
    pub name: &'static str,
    pub objects: Vec<MappedObject>,
    pub transmission: u8,
    /// False: the bus file says `configure = false`: check only.
    pub configure: bool,
}

/// One SDO exchange a step asks of its drive.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Request {
    Upload { index: u16, subindex: u8 },
    Download { index: u16, subindex: u8, value: Vec<u8> },
}

/// An object the boot writes, and what writing it means for the boot.
#[derive(Debug, Clone)]
pub struct Setting {
    pub index: u16,
    pub subindex: u8,
    pub value: Vec<u8>,
    pub what: &'static str,
    pub effect: Effect,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Effect {
    None,
    /// 0x6060: the mode's switch time runs from here.
    ModeWritten,
    /// 0x1016: the drive watches the controller's heartbeat from here.
    WatchesController,
}

/// Objects read for the report only.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Inspected {
    /// 0x6502 (bit 9: cyclic synchronous torque).
    SupportedModes,
    /// 0x605A.
    QuickStopOption,
}

/// How often a guarded node not heard yet is asked by node guarding.
pub const GUARD_PROBE: Duration = Duration::from_millis(100);

/// How often a wait on a drive (its mode display, a fault reset, its power-up) asks again.
pub const POLL: Duration = Duration::from_millis(10);

/// How long the walk to Switched on may take beyond the fault resets' time.
pub const SWITCH_ON_MARGIN: Duration = Duration::from_secs(2);

fn setting(index: u16, subindex: u8, value: &[u8], what: &'static str) -> Step {
    Step::Write(Setting { index, subindex, value: value.to_vec(), what, effect: Effect::None })
}

/// The boot of every drive of `setup`: what is written comes from the bus file, the rig's peak
/// force, the cycle period and the controller's node id and heartbeat timeout.
pub fn boot_plans(setup: &BusSetup, max_force_n: f64, period_s: f64, opts: &RunOptions) -> Result<Vec<DrivePlan>, StartUpError> {
    let controller = NodeId::new(opts.controller_node)?;
    Ok(setup.drives.iter().enumerate().map(|(leg, drive)| drive_plan(setup, leg, drive, max_force_n, period_s, controller, opts)).collect())
}

fn drive_plan(setup: &BusSetup, leg: usize, drive: &DriveSetup, max_force_n: f64, period_s: f64, controller: NodeId, opts: &RunOptions) -> DrivePlan {
    let guarded = drive.supervision.guard_time().is_some();
    let mut steps = vec![Step::BootUp { guarded }, Step::Identify(drive.identity)];
    let pdos = &bridge::cob::PDOS;
    let tx = setup.transmission;
    for (kind, objects, transmission, name) in [(&pdos[0], &setup.mapping.rpdo1, tx.rpdo1, "RPDO1"), (&pdos[1], &setup.mapping.tpdo1, tx.tpdo1, "TPDO1"), (&pdos[2], &setup.mapping.tpdo2, tx.tpdo2, "TPDO2")] {
        steps.push(Step::Pdo(PdoTarget { kind, name, objects: objects.clone(), transmission, configure: setup.configure_pdos }));
    }
    // What the drive does with a stale command (CiA 402 0x6007, 0x605E; the RPDO1 event timer).
    let stale = drive.stale_command;
    if let Some(ms) = stale.command_timeout_ms {
        steps.push(setting(object::RPDO1_COMMUNICATION, object::PDO_EVENT_TIMER, &ms.to_le_bytes(), "RPDO1 event timer (ms)"));
    }
    if let Some(option) = stale.abort_connection {
        let code: i16 = match option { AbortConnection::None => 0, AbortConnection::Fault => 1, AbortConnection::DisableVoltage => 2, AbortConnection::QuickStop => 3 };
        steps.push(setting(object::ABORT_CONNECTION_OPTION_CODE, 0, &code.to_le_bytes(), "abort connection option"));
    }
    if let Some(reaction) = stale.fault_reaction {
        let code: i16 = match reaction { FaultReaction::Disable => 0, FaultReaction::SlowDown => 1, FaultReaction::QuickStop => 2 };
        steps.push(setting(object::FAULT_REACTION_OPTION_CODE, 0, &code.to_le_bytes(), "fault reaction option"));
    }
    // Disable voltage: from any state but Fault the drive is in Switch on disabled, and a halt
    // bit (8) a previous master left is cleared before the mode is written (some drives refuse
    // a mode change while halted; some ignore Shutdown until a mode was written).
    steps.push(setting(object::CONTROLWORD, 0, &command::DISABLE_VOLTAGE.to_le_bytes(), "controlword"));
    steps.push(Step::Write(Setting { index: object::MODES_OF_OPERATION, subindex: 0, value: vec![MODE_CYCLIC_SYNC_TORQUE as u8], what: "modes of operation", effect: Effect::ModeWritten }));
    steps.push(Step::Rated { expected: drive.rated_object, force: drive.force });
    // The drive's own limit at the rig's peak force, in ‰ of its rated torque.
    let max_per_mille = (max_force_n / drive.scaling.rated_force_n * 1000.0).round().clamp(1.0, u16::MAX as f64) as u16;
    steps.push(setting(object::MAX_TORQUE, 0, &max_per_mille.to_le_bytes(), "maximum torque (‰ of rated)"));
    steps.push(Step::Heartbeat { producer_ms: drive.heartbeat_producer_ms, guarded });
    // The SYNC options only where the bus file asks for them (a drive without a counter need
    // not have the objects).
    if setup.sync_counter_overflow > 0 {
        steps.push(setting(object::SYNC_COUNTER_OVERFLOW, 0, &[setup.sync_counter_overflow], "SYNC counter overflow"));
    }
    if setup.sync_window_us > 0 {
        steps.push(setting(object::SYNC_WINDOW, 0, &setup.sync_window_us.to_le_bytes(), "SYNC window (µs)"));
    }
    let period_us = (period_s * 1e6).round() as u32;
    steps.push(setting(object::COMMUNICATION_CYCLE_PERIOD, 0, &period_us.to_le_bytes(), "communication cycle period (µs)"));
    // The drive watches the controller's heartbeat (0x1016:1 = producer node << 16 | time in
    // ms); a guarded drive watches the controller by life guarding instead.
    if !guarded {
        let consumer = (controller.get() as u32) << 16 | (opts.controller_heartbeat_timeout.as_millis().min(0xFFFF) as u32);
        steps.push(Step::Write(Setting { index: object::HEARTBEAT_CONSUMER_TIME, subindex: 1, value: consumer.to_le_bytes().to_vec(), what: "heartbeat consumer (node << 16 | ms)", effect: Effect::WatchesController }));
    }
    steps.push(Step::Inspect(Inspected::SupportedModes));
    steps.push(Step::Inspect(Inspected::QuickStopOption));
    steps.push(Step::AwaitMode { timeout: drive.mode_switch_timeout });
    steps.push(Step::SwitchOn { attempts: drive.fault_reset_attempts, reset_timeout: drive.fault_reset_timeout });
    // Node guarding last: a drive's life time runs from the first request once set, and the
    // cyclic phase's requests begin a period after the boot.
    if let Supervision::Guarding { guard_time, life_time_factor } = drive.supervision {
        let ms = guard_time.as_millis().min(u16::MAX as u128) as u16;
        steps.push(setting(object::GUARD_TIME, 0, &ms.to_le_bytes(), "guard time (ms)"));
        steps.push(setting(object::LIFE_TIME_FACTOR, 0, &[life_time_factor], "life time factor"));
    }
    DrivePlan { leg, node: drive.node, sdo_timeout: drive.sdo_timeout.unwrap_or(opts.sdo_timeout), steps }
}

/// Only the first step: every node heard (the `guarded` ones also asked by node guarding).
pub fn boot_up_plans(bus: &BusConfig, guarded: &[bool], sdo_timeout: Duration) -> Vec<DrivePlan> {
    let plan = |(leg, &node): (usize, &NodeId)| DrivePlan { leg, node, sdo_timeout, steps: vec![Step::BootUp { guarded: guarded.get(leg) == Some(&true) }] };
    bus.nodes.iter().enumerate().map(plan).collect()
}
