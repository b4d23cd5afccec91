//! Bringing six drives from boot-up to Switched on, and the safe state at the end.

use std::time::Duration;

use bridge::bus_file::{BusSetup, Supervision};
use bridge::canopen::{object, BusConfig, MappedObject, Message, NmtCommand, NmtState, NodeId, MODE_CYCLIC_SYNC_TORQUE};
use bridge::cob::PdoKind;
use bridge::cia402::{command, State};
use bridge::sdo_client::{SdoClient, SdoError};
use bridge::transport::{deadline_after, time_left, Transport, TransportError};
use bridge::LEGS;

use crate::bus_port::RunOptions;

/// Why the drives could not be started; each names the node and the object.
#[derive(Debug, thiserror::Error)]
pub enum StartUpError {
    #[error("no boot-up or heartbeat from node(s) {} within {:.1} s: check power and wiring; a drive that boots late needs a longer bus.boot_timeout_ms in the bus file", list(.silent), .timeout.as_secs_f64())]
    Silent { silent: Vec<u8>, timeout: Duration },
    #[error(transparent)]
    Sdo(#[from] SdoError),
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error("node {node}: modes of operation display 0x6061 is {mode}, not 10 (cyclic synchronous torque), {waited_ms} ms after 10 was written to 0x6060{}", if *.mode == -1 { format!(": the drive is still switching modes; raise mode_switch_timeout_ms for node {node} in the bus file") } else { String::from(": the drive does not run that mode (see 0x6502, its supported modes)") })]
    Mode { node: u8, mode: i8, waited_ms: u64 },
    #[error("node {node}: identity 0x1018:{sub} ({what}) is {found:#x}, the bus file expects {expected:#x}: if this is the drive you mean, set {what} = {found:#x} for node {node} in the bus file")]
    Identity { node: u8, sub: u8, what: &'static str, found: u32, expected: u32 },
    #[error("node {node}: {pdo} mapping {index:#06x} is fixed (read only, abort 0x06010002) as {found:?}; the bus file asks for {wanted:?}: set pdo.{} to the drive's mapping", .pdo.to_lowercase())]
    FixedMapping { node: u8, pdo: &'static str, index: u16, found: Vec<MappedObject>, wanted: Vec<MappedObject> },
    #[error("{source}: if node {node} answers late, raise sdo_timeout_ms for it in the bus file ([node.{node}] or [drive]; now {timeout_ms} ms)")]
    SdoTimeout { source: SdoError, node: u8, timeout_ms: u64 },
    #[error("node {node}: no heartbeat producer (0x1017 absent, abort 0x06020000): the drive supports node guarding only; give it supervision = \"guarding\" in the bus file")]
    NoHeartbeat { node: u8 },
    #[error("node {node}: still in Fault after {attempts} fault reset(s) (rising edges of 0x6040 bit 7), each awaited {timeout_ms} ms; error code 0x603F {}: clear the drive's fault, or raise fault_reset_attempts / fault_reset_timeout_ms for node {node} in the bus file", match .error_code { Some(c) => format!("{c:#06x} ({})", bridge::emcy::describe_code(*c)), None => String::from("unknown") })]
    FaultPersists { node: u8, attempts: u32, timeout_ms: u64, error_code: Option<u16> },
    #[error("node {node}: rated {what} 0x6076 is {drive} {unit}, the bus configuration says {configured} {unit}")]
    Rated { node: u8, what: &'static str, unit: &'static str, drive: u32, configured: u32 },
    #[error("node {node}: {pdo} transmission type {index:#06x}:2 is {found}, the bus configuration says {expected}")]
    Transmission { node: u8, pdo: &'static str, index: u16, found: u32, expected: u8 },
    #[error("node {node}: {pdo} mapping {index:#06x} is {found:?}, the controller expects {expected:?}")]
    Mapping { node: u8, pdo: &'static str, index: u16, found: Vec<MappedObject>, expected: Vec<MappedObject> },
    #[error("node {node}: statusword {statusword:#06x} is no CiA 402 state")]
    Statusword { node: u8, statusword: u16 },
    #[error("drives did not reach Switched on within {:.1} s: {}", .waited.as_secs_f64(), .stuck.iter().map(|(n, s)| format!("node {n} in {s:?}")).collect::<Vec<_>>().join(", "))]
    NotSwitchedOn { stuck: Vec<(u8, State)>, waited: Duration },
    #[error("the controller's node id: {0}")]
    ControllerNode(#[from] bridge::canopen::InvalidNodeId),
    #[error("node {node}: device type 0x1000 is {device_type:#010x}, not a CiA 402 drive (profile {} in its low word)", .device_type & 0xFFFF)]
    NotCia402 { node: u8, device_type: u32 },
}

/// What a drive says it is, read before anything is written to it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct DriveIdentity {
    pub node: u8,
    /// 0x1000: the profile (402) in the low word, the drive kind in the high word.
    pub device_type: u32,
    /// 0x1018:1–4 (0 where the drive has fewer entries).
    pub vendor_id: u32,
    pub product_code: u32,
    pub revision: u32,
    pub serial: u32,
    /// 0x1008 by segmented upload (None: the drive has no such object).
    pub name: Option<String>,
}

/// Reads a drive's identity (0x1000, 0x1018, 0x1008) and refuses a device that is not a
/// CiA 402 drive.
pub fn identify(sdo: &mut SdoClient, t: &mut dyn Transport, node: NodeId) -> Result<DriveIdentity, StartUpError> {
    let device_type = sdo.upload(t, node, object::DEVICE_TYPE, 0)?;
    if device_type & 0xFFFF != 402 {
        return Err(StartUpError::NotCia402 { node: node.get(), device_type });
    }
    let entries = sdo.upload(t, node, object::IDENTITY, 0)?.min(4) as u8;
    let mut identity = [0u32; 4];
    for sub in 1..=entries {
        identity[sub as usize - 1] = sdo.upload(t, node, object::IDENTITY, sub)?;
    }
    let name = match sdo.upload_string(t, node, object::DEVICE_NAME, 0) {
        Ok(name) => Some(name),
        Err(SdoError::Aborted { code, .. }) if code == bridge::sdo::AbortCode::NoObject as u32 => None,
        Err(e) => return Err(e.into()),
    };
    let [vendor_id, product_code, revision, serial] = identity;
    Ok(DriveIdentity { node: node.get(), device_type, vendor_id, product_code, revision, serial, name })
}

fn list(nodes: &[u8]) -> String {
    nodes.iter().map(|n| n.to_string()).collect::<Vec<_>>().join(", ")
}

fn send(t: &mut dyn Transport, bus: &BusConfig, m: Message) -> Result<(), TransportError> {
    t.send(&bus.encode(&m))
}

/// Waits for a boot-up or heartbeat of every node; the error names the silent ones.
pub fn wait_for_nodes(t: &mut dyn Transport, bus: &BusConfig, timeout: Duration) -> Result<(), StartUpError> {
    wait_for_nodes_guarding(t, bus, &vec![false; bus.nodes.len()], timeout)
}

/// How often the boot asks a guarded node that has not been heard yet.
const GUARD_PROBE: Duration = Duration::from_millis(100);

/// As `wait_for_nodes`; the nodes marked `guarded` (no heartbeat, perhaps no boot-up: they were
/// already running) are also asked by node guarding every `GUARD_PROBE`, and an answer counts.
pub fn wait_for_nodes_guarding(t: &mut dyn Transport, bus: &BusConfig, guarded: &[bool], timeout: Duration) -> Result<(), StartUpError> {
    let deadline = deadline_after(t, timeout);
    let mut seen = vec![false; bus.nodes.len()];
    let mut next_probe = t.now_ns();
    while seen.iter().any(|s| !s) {
        let left = time_left(t, deadline);
        if left.is_zero() {
            let silent = bus.nodes.iter().zip(&seen).filter(|(_, s)| !**s).map(|(n, _)| n.get()).collect();
            return Err(StartUpError::Silent { silent, timeout });
        }
        if t.now_ns() >= next_probe {
            for (leg, &node) in bus.nodes.iter().enumerate() {
                if guarded.get(leg) == Some(&true) && !seen[leg] {
                    send(t, bus, Message::GuardRequest { node })?;
                }
            }
            next_probe = t.now_ns() + GUARD_PROBE.as_nanos() as u64;
        }
        let wait = left.min(Duration::from_nanos(next_probe.saturating_sub(t.now_ns())));
        if let Some(rx) = t.recv(wait)? {
            if let Ok(Message::Heartbeat { node, .. } | Message::GuardResponse { node, .. }) = bus.decode(&rx.frame) {
                if let Some(leg) = bus.leg_of(node) {
                    seen[leg] = true;
                }
            }
        }
    }
    Ok(())
}

/// A PDO as a drive holds it.
#[derive(Debug, Clone, PartialEq)]
pub struct PdoHeld {
    pub cob_id: u32,
    pub transmission: u32,
    pub mapped: Vec<MappedObject>,
}

impl PdoHeld {
    /// Enabled on its predefined identifier, with this transmission type and these objects.
    fn is(&self, pdo: &PdoKind, node: NodeId, objects: &[MappedObject], transmission: u8) -> bool {
        self.cob_id & 0x8000_0000 == 0 && self.cob_id & 0x7FF == pdo.frame.cob_id(node) as u32 && self.transmission == transmission as u32 && self.mapped == objects
    }
}

/// Reads a PDO's COB-ID, transmission type and mapped objects.
pub fn read_pdo(sdo: &mut SdoClient, t: &mut dyn Transport, node: NodeId, pdo: &PdoKind) -> Result<PdoHeld, StartUpError> {
    let cob_id = sdo.upload(t, node, pdo.communication, 1)?;
    let transmission = sdo.upload(t, node, pdo.communication, 2)?;
    let n = sdo.upload(t, node, pdo.mapping, 0)?;
    let mut mapped = Vec::new();
    for sub in 1..=n.min(64) as u8 {
        mapped.push(MappedObject::from_entry(sdo.upload(t, node, pdo.mapping, sub)?));
    }
    Ok(PdoHeld { cob_id, transmission, mapped })
}

/// Gives one PDO its mapping and transmission type, writing only what differs, by CiA 301's
/// sequence: disable the PDO (bit 31 of its COB-ID), clear the number of mapped objects, write
/// the entries, set the number, set the transmission type, enable the PDO on its predefined
/// identifier. Then reads it all back. A drive whose mapping is fixed (read only) and already
/// right is left alone; one whose fixed mapping differs is refused with its mapping named.
pub fn configure_pdo(sdo: &mut SdoClient, t: &mut dyn Transport, node: NodeId, pdo: &PdoKind, objects: &[MappedObject], transmission: u8, name: &'static str) -> Result<(), StartUpError> {
    let held = read_pdo(sdo, t, node, pdo)?;
    if held.is(pdo, node, objects, transmission) {
        return Ok(());
    }
    let cob = pdo.frame.cob_id(node) as u32;
    sdo.download(t, node, pdo.communication, 1, &(cob | 0x8000_0000).to_le_bytes())?;
    if held.mapped != objects {
        match sdo.download(t, node, pdo.mapping, 0, &[0]) {
            Err(SdoError::Aborted { code, .. }) if code == bridge::sdo::AbortCode::ReadOnly as u32 => {
                return Err(StartUpError::FixedMapping { node: node.get(), pdo: name, index: pdo.mapping, found: held.mapped, wanted: objects.to_vec() });
            }
            r => r?,
        }
        for (k, o) in objects.iter().enumerate() {
            sdo.download(t, node, pdo.mapping, k as u8 + 1, &o.entry().to_le_bytes())?;
        }
        sdo.download(t, node, pdo.mapping, 0, &[objects.len() as u8])?;
    }
    sdo.download(t, node, pdo.communication, 2, &[transmission])?;
    sdo.download(t, node, pdo.communication, 1, &cob.to_le_bytes())?;
    let now = read_pdo(sdo, t, node, pdo)?;
    if now.mapped != objects {
        return Err(StartUpError::Mapping { node: node.get(), pdo: name, index: pdo.mapping, found: now.mapped, expected: objects.to_vec() });
    }
    if now.transmission != transmission as u32 {
        return Err(StartUpError::Transmission { node: node.get(), pdo: name, index: pdo.communication, found: now.transmission, expected: transmission });
    }
    Ok(())
}

/// What a drive holds now, read without writing anything (`controller check`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DriveSurvey {
    pub identity: DriveIdentity,
    /// Where 0x1018:1–3 differ from what the bus file expects: (field, drive's, file's).
    pub identity_differs: Vec<(&'static str, u32, u32)>,
    /// RPDO1, TPDO1, TPDO2: the COB-ID, the transmission type and the mapped objects as the drive
    /// has them (index, subindex, bits).
    pub pdos: Vec<PdoSurvey>,
    pub rated_object: u32,
    pub mode_display: i8,
    /// 0x6502 (None: the drive has no such object).
    pub supported_modes: Option<u32>,
    /// 0x605A (None: absent).
    pub quick_stop_option: Option<i16>,
    /// 0x1017 (None: absent: the drive can be watched by node guarding only).
    pub heartbeat_producer_ms: Option<u32>,
    /// 0x100C and 0x100D (None: absent).
    pub guard_time_ms: Option<u32>,
    pub life_time_factor: Option<u32>,
    /// The longest the drive took to answer one of the survey's SDO requests (ms).
    pub slowest_sdo_answer_ms: f64,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PdoSurvey {
    pub name: &'static str,
    pub cob_id: u32,
    pub transmission: u32,
    pub mapped: Vec<(u16, u8, u8)>,
    /// What the boot would write here (None: the drive already has it).
    pub boot_writes: Option<Vec<(u16, u8, u8)>>,
}

/// An SDO timeout, with its remedy: the node's `sdo_timeout_ms` (other errors as they are).
fn late_answer(e: StartUpError, node: NodeId, timeout_ms: u64) -> StartUpError {
    match e {
        StartUpError::Sdo(source @ SdoError::Timeout { .. }) => StartUpError::SdoTimeout { source, node: node.get(), timeout_ms },
        e => e,
    }
}

/// An upload of an object a drive need not have: None when it has not.
fn optional(r: Result<u32, SdoError>) -> Result<Option<u32>, StartUpError> {
    match r {
        Ok(v) => Ok(Some(v)),
        Err(SdoError::Aborted { code, .. }) if code == bridge::sdo::AbortCode::NoObject as u32 || code == bridge::sdo::AbortCode::NoSubindex as u32 => Ok(None),
        Err(e) => Err(e.into()),
    }
}

/// Finds the nodes (guarded ones by node guarding), identifies each and reads its PDO
/// parameters, rated torque or force, mode, supported modes, quick stop option, heartbeat or
/// guarding objects, and how long it takes to answer; says what the boot would change or refuse.
/// Reads only: no SDO download, no NMT.
pub fn survey(t: &mut dyn Transport, setup: &BusSetup, opts: &RunOptions) -> Result<Vec<DriveSurvey>, StartUpError> {
    let bus = &setup.bus;
    let guarded: Vec<bool> = setup.drives.iter().map(|d| d.supervision.guard_time().is_some()).collect();
    wait_for_nodes_guarding(t, bus, &guarded, setup.boot_timeout.unwrap_or(opts.boot_timeout))?;
    let mut sdo = SdoClient::new(bus, opts.sdo_timeout);
    let mut out = Vec::new();
    for (leg, &node) in bus.nodes.iter().enumerate() {
        let drive = &setup.drives[leg];
        sdo.timeout = drive.sdo_timeout.unwrap_or(opts.sdo_timeout);
        sdo.slowest_answer = Duration::ZERO;
        let timeout_ms = sdo.timeout.as_millis() as u64;
        let survey = survey_drive(&mut sdo, t, setup, leg).map_err(|e| late_answer(e, node, timeout_ms))?;
        out.push(survey);
    }
    Ok(out)
}

fn survey_drive(sdo: &mut SdoClient, t: &mut dyn Transport, setup: &BusSetup, leg: usize) -> Result<DriveSurvey, StartUpError> {
    let drive = &setup.drives[leg];
    let node = drive.node;
    let identity = identify(sdo, t, node)?;
    let expected = drive.identity;
    let identity_differs = [("vendor_id", identity.vendor_id, expected.vendor_id), ("product_code", identity.product_code, expected.product_code), ("revision", identity.revision, expected.revision)]
        .into_iter()
        .filter_map(|(what, found, wanted)| wanted.filter(|w| *w != found).map(|w| (what, found, w)))
        .collect();
    let mut pdos = Vec::new();
    let tx = setup.transmission;
    for (pdo, wanted, transmission, name) in [(&bridge::cob::PDOS[0], &setup.mapping.rpdo1, tx.rpdo1, "RPDO1"), (&bridge::cob::PDOS[1], &setup.mapping.tpdo1, tx.tpdo1, "TPDO1"), (&bridge::cob::PDOS[2], &setup.mapping.tpdo2, tx.tpdo2, "TPDO2")] {
        let held = read_pdo(sdo, t, node, pdo)?;
        let same = held.is(pdo, node, wanted, transmission);
        let triple = |list: &[MappedObject]| list.iter().map(|o| (o.index, o.subindex, o.bits)).collect::<Vec<_>>();
        pdos.push(PdoSurvey { name, cob_id: held.cob_id, transmission: held.transmission, mapped: triple(&held.mapped), boot_writes: (!same).then(|| triple(wanted)) });
    }
    let rated_object = sdo.upload(t, node, object::MOTOR_RATED_TORQUE, 0)?;
    let mode_display = sdo.upload(t, node, object::MODES_OF_OPERATION_DISPLAY, 0)? as u8 as i8;
    let supported_modes = optional(sdo.upload(t, node, object::SUPPORTED_DRIVE_MODES, 0))?;
    let quick_stop_option = optional(sdo.upload(t, node, object::QUICK_STOP_OPTION_CODE, 0))?.map(|v| v as u16 as i16);
    let heartbeat_producer_ms = optional(sdo.upload(t, node, object::HEARTBEAT_PRODUCER_TIME, 0))?;
    let guard_time_ms = optional(sdo.upload(t, node, object::GUARD_TIME, 0))?;
    let life_time_factor = optional(sdo.upload(t, node, object::LIFE_TIME_FACTOR, 0))?;
    let slowest_sdo_answer_ms = sdo.slowest_answer.as_secs_f64() * 1e3;
    Ok(DriveSurvey { identity, identity_differs, pdos, rated_object, mode_display, supported_modes, quick_stop_option, heartbeat_producer_ms, guard_time_ms, life_time_factor, slowest_sdo_answer_ms })
}

/// CiA 402 0x6502 bit 9: cyclic synchronous torque.
const SUPPORTS_CYCLIC_SYNC_TORQUE: u32 = 1 << 9;

/// A survey in words: per node what it is, what it holds, what the boot would do, and the
/// vendor behaviours a dry run can see (the quick stop option, the supported modes, heartbeat or
/// node guarding only, a slow SDO server, an identity the bus file does not expect).
pub fn describe_survey(setup: &BusSetup, drives: &[DriveSurvey]) -> String {
    use std::fmt::Write;
    let objects = |list: &[(u16, u8, u8)]| list.iter().map(|(i, s, b)| format!("{i:#06x}:{s}/{b}")).collect::<Vec<_>>().join(" ");
    let mut out = String::new();
    for (leg, d) in drives.iter().enumerate() {
        let id = &d.identity;
        let want = &setup.drives[leg];
        let n = id.node;
        let _ = writeln!(out, "node {} (leg {}): {} — device type {:#010x}, vendor {:#010x}, product {:#010x}, revision {:#010x}, serial {}",
            n, leg + 1, id.name.as_deref().unwrap_or("(no name, 0x1008 absent)"), id.device_type, id.vendor_id, id.product_code, id.revision, id.serial);
        for (what, found, wanted) in &d.identity_differs {
            let _ = writeln!(out, "  identity: {what} is {found:#x}, the bus file expects {wanted:#x}: the boot would refuse this drive (set {what} = {found:#x} if it is the one you mean)");
        }
        for p in &d.pdos {
            let state = if p.cob_id & 0x8000_0000 != 0 { "disabled" } else { "enabled" };
            let _ = writeln!(out, "  {}: COB-ID {:#x} ({state}), transmission {}, mapped [{}]", p.name, p.cob_id & 0x7FF, p.transmission, objects(&p.mapped));
            match &p.boot_writes {
                Some(w) if setup.configure_pdos => { let _ = writeln!(out, "    boot would write [{}], transmission {} (a fixed mapping shows only then: the boot names it)", objects(w), match p.name { "RPDO1" => setup.transmission.rpdo1, "TPDO1" => setup.transmission.tpdo1, _ => setup.transmission.tpdo2 }); }
                Some(_) => { let _ = writeln!(out, "    differs from the bus file, which says not to configure: the boot would refuse this drive"); }
                None => { let _ = writeln!(out, "    as the bus file says"); }
            }
        }
        let (_, unit) = want.force.rated_object();
        let ok = d.rated_object == want.rated_object;
        let _ = writeln!(out, "  rated 0x6076 = {} {unit} ({}), mode display {}",
            d.rated_object, if ok { "as the bus file says".to_string() } else { format!("the bus file says {}: the boot would refuse this drive", want.rated_object) }, d.mode_display);
        let modes = match d.supported_modes {
            Some(m) if m & SUPPORTS_CYCLIC_SYNC_TORQUE != 0 => format!("{m:#010x}: cyclic synchronous torque supported"),
            Some(m) => format!("{m:#010x}: NO cyclic synchronous torque (bit 9): the boot would refuse this drive"),
            None => "absent (the boot will see whether mode 10 is shown)".to_string(),
        };
        let _ = writeln!(out, "  supported modes 0x6502 {modes}");
        let quick_stop = match d.quick_stop_option {
            Some(q @ 0..=4) => format!("{q}: a quick stop ends in Switch on disabled by itself"),
            Some(q @ 5..=8) => format!("{q}: a quick stop stays in Quick stop active until disabled"),
            Some(q) => format!("{q}: a vendor's code"),
            None => "absent".to_string(),
        };
        let _ = writeln!(out, "  quick stop option 0x605A {quick_stop} (the safe stop disables voltage after it either way)");
        let supervision = match (d.heartbeat_producer_ms, want.supervision) {
            (Some(ms), Supervision::Heartbeat) => format!("heartbeat producer {ms} ms now (boot sets {} ms)", want.heartbeat_producer_ms),
            (None, Supervision::Heartbeat) => "no heartbeat producer (0x1017 absent): node guarding only; the bus file says heartbeat: the boot would refuse this drive (set supervision = \"guarding\")".to_string(),
            (_, Supervision::Guarding { guard_time, life_time_factor }) => format!(
                "node guarding as the bus file says (guard time 0x100C {} now, life time factor 0x100D {} now; the boot sets {} ms × {})",
                d.guard_time_ms.map_or("absent".into(), |v| format!("{v} ms")),
                d.life_time_factor.map_or("absent".into(), |v| v.to_string()),
                guard_time.as_millis(),
                life_time_factor
            ),
        };
        let _ = writeln!(out, "  supervision: {supervision}");
        let sdo_timeout_ms = want.sdo_timeout.map(|t| t.as_millis() as f64);
        let _ = writeln!(out, "  slowest SDO answer {:.1} ms{}", d.slowest_sdo_answer_ms, match sdo_timeout_ms {
            Some(t) if d.slowest_sdo_answer_ms > t / 2.0 => format!(" — more than half its sdo_timeout_ms ({t:.0} ms): raise it"),
            Some(t) => format!(" (sdo_timeout_ms {t:.0})"),
            None => String::new(),
        });
    }
    out.push_str("nothing was written and no node was started\n");
    out
}

/// Identifies every drive (a CiA 402 drive, its identity and name, checked against the bus file),
/// configures its PDOs (or, with `configure = false` in the bus file, checks them), clears its
/// controlword (a halt bit a previous master left blocks a mode change on some drives), writes
/// mode 10 and waits for 0x6061 to show it, checks the rated torque or force, sets the maximum
/// force, the heartbeat and the cycle period, and walks every drive to Switched on (fault resets
/// included), all in pre-operational; then starts the nodes, just before the first SYNC (some
/// drives raise a SYNC alarm when operational without one). Operation is enabled by the first
/// cyclic RPDO, so the legs are released exactly when the first law force arrives. Every wait
/// has a deadline from the bus file; every refusal names the node, the object and the remedy.
pub(crate) fn start_up(t: &mut dyn Transport, setup: &BusSetup, max_force_n: f64, period_s: f64, opts: &RunOptions) -> Result<[State; LEGS], StartUpError> {
    let bus = &setup.bus;
    let controller_node = NodeId::new(opts.controller_node)?;
    let guarded: Vec<bool> = setup.drives.iter().map(|d| d.supervision.guard_time().is_some()).collect();
    wait_for_nodes_guarding(t, bus, &guarded, setup.boot_timeout.unwrap_or(opts.boot_timeout))?;
    // PDO parameters are written in pre-operational: a drive a previous controller left
    // operational is brought back there first (its PDOs stop until NMT start).
    send(t, bus, Message::Nmt { command: NmtCommand::EnterPreOperational, node: None })?;
    let mut sdo = SdoClient::new(bus, opts.sdo_timeout);
    let mut states = [State::NotReadyToSwitchOn; LEGS];
    let mut mode_written_ns = [0u64; LEGS];
    for (leg, &node) in bus.nodes.iter().enumerate() {
        let drive = &setup.drives[leg];
        sdo.timeout = drive.sdo_timeout.unwrap_or(opts.sdo_timeout);
        let timeout_ms = sdo.timeout.as_millis() as u64;
        (states[leg], mode_written_ns[leg]) = configure_drive(&mut sdo, t, setup, leg, max_force_n, period_s, controller_node, opts).map_err(|e| late_answer(e, node, timeout_ms))?;
    }
    // The drives switch modes meanwhile (seconds, on some): all awaited together.
    wait_for_modes(&mut sdo, t, setup, opts, &mode_written_ns).map_err(|(node, timeout_ms, e)| late_answer(e, node, timeout_ms))?;
    let heartbeat = Message::Heartbeat { node: controller_node, state: NmtState::Operational };
    walk_to_switched_on(t, setup, &mut sdo, opts, heartbeat, &mut states)?;
    // Node guarding last: a drive's life time runs from the first request once set, and the
    // cyclic phase's requests begin a period after this.
    for drive in &setup.drives {
        if let Supervision::Guarding { guard_time, life_time_factor } = drive.supervision {
            sdo.timeout = drive.sdo_timeout.unwrap_or(opts.sdo_timeout);
            let ms = guard_time.as_millis() as u16;
            sdo.download(t, drive.node, object::GUARD_TIME, 0, &ms.to_le_bytes())?;
            sdo.download(t, drive.node, object::LIFE_TIME_FACTOR, 0, &[life_time_factor])?;
        }
    }
    send(t, bus, heartbeat)?;
    send(t, bus, Message::Nmt { command: NmtCommand::Start, node: None })?;
    Ok(states)
}

/// One drive, in pre-operational: identity, PDOs, mode written, limits, heartbeat, period. Its
/// state after, and when the mode was written (bus clock, ns).
#[allow(clippy::too_many_arguments)]
fn configure_drive(sdo: &mut SdoClient, t: &mut dyn Transport, setup: &BusSetup, leg: usize, max_force_n: f64, period_s: f64, controller_node: NodeId, opts: &RunOptions) -> Result<(State, u64), StartUpError> {
    let drive = &setup.drives[leg];
    let node = drive.node;
    let identity = identify(sdo, t, node)?;
    let expected = drive.identity;
    for (sub, what, found, wanted) in [(1, "vendor_id", identity.vendor_id, expected.vendor_id), (2, "product_code", identity.product_code, expected.product_code), (3, "revision", identity.revision, expected.revision)] {
        if let Some(wanted) = wanted.filter(|w| *w != found) {
            return Err(StartUpError::Identity { node: node.get(), sub, what, found, expected: wanted });
        }
    }
    let pdos = bridge::cob::PDOS;
    let tx = setup.transmission;
    for (pdo, objects, transmission, name) in [(&pdos[0], &setup.mapping.rpdo1, tx.rpdo1, "RPDO1"), (&pdos[1], &setup.mapping.tpdo1, tx.tpdo1, "TPDO1"), (&pdos[2], &setup.mapping.tpdo2, tx.tpdo2, "TPDO2")] {
        if setup.configure_pdos {
            configure_pdo(sdo, t, node, pdo, objects, transmission, name)?;
        } else {
            let held = read_pdo(sdo, t, node, pdo)?;
            if held.mapped != *objects {
                return Err(StartUpError::Mapping { node: node.get(), pdo: name, index: pdo.mapping, found: held.mapped, expected: objects.to_vec() });
            }
        }
    }
    // What the drive does with a stale command (CiA 402 0x6007, 0x605E; the RPDO1 event timer).
    let stale = drive.stale_command;
    if let Some(ms) = stale.command_timeout_ms {
        sdo.download(t, node, object::RPDO1_COMMUNICATION, object::PDO_EVENT_TIMER, &ms.to_le_bytes())?;
    }
    if let Some(option) = stale.abort_connection {
        use bridge::bus_file::AbortConnection::*;
        let code: i16 = match option { None => 0, Fault => 1, DisableVoltage => 2, QuickStop => 3 };
        sdo.download(t, node, object::ABORT_CONNECTION_OPTION_CODE, 0, &code.to_le_bytes())?;
    }
    if let Some(reaction) = stale.fault_reaction {
        use bridge::bus_file::FaultReaction::*;
        let code: i16 = match reaction { Disable => 0, SlowDown => 1, QuickStop => 2 };
        sdo.download(t, node, object::FAULT_REACTION_OPTION_CODE, 0, &code.to_le_bytes())?;
    }
    // Disable voltage: from any state but Fault the drive is in Switch on disabled, and a halt
    // bit (8) a previous master left is cleared before the mode is written.
    sdo.download(t, node, object::CONTROLWORD, 0, &command::DISABLE_VOLTAGE.to_le_bytes())?;
    sdo.download(t, node, object::MODES_OF_OPERATION, 0, &[MODE_CYCLIC_SYNC_TORQUE as u8])?;
    let mode_written_ns = t.now_ns();
    let rated = sdo.upload(t, node, object::MOTOR_RATED_TORQUE, 0)?;
    if rated != drive.rated_object {
        let (what, unit) = drive.force.rated_object();
        return Err(StartUpError::Rated { node: node.get(), what, unit, drive: rated, configured: drive.rated_object });
    }
    // The drive's own limit at the rig's peak force, in ‰ of its rated torque.
    let max_per_mille = (max_force_n / drive.scaling.rated_force_n * 1000.0).round().clamp(1.0, u16::MAX as f64) as u16;
    sdo.download(t, node, object::MAX_TORQUE, 0, &max_per_mille.to_le_bytes())?;
    let guarded = drive.supervision.guard_time().is_some();
    // A guarded drive's heartbeat is switched off where it has one (CiA 301: one or the other).
    let heartbeat_ms = if guarded { 0 } else { drive.heartbeat_producer_ms };
    match sdo.download(t, node, object::HEARTBEAT_PRODUCER_TIME, 0, &heartbeat_ms.to_le_bytes()) {
        Err(SdoError::Aborted { code, .. }) if code == bridge::sdo::AbortCode::NoObject as u32 && guarded => {}
        Err(SdoError::Aborted { code, .. }) if code == bridge::sdo::AbortCode::NoObject as u32 => return Err(StartUpError::NoHeartbeat { node: node.get() }),
        r => r?,
    }
    // The SYNC options only where the bus file asks for them (a drive without a counter
    // need not have the objects).
    if setup.sync_counter_overflow > 0 {
        sdo.download(t, node, object::SYNC_COUNTER_OVERFLOW, 0, &[setup.sync_counter_overflow])?;
    }
    if setup.sync_window_us > 0 {
        sdo.download(t, node, object::SYNC_WINDOW, 0, &setup.sync_window_us.to_le_bytes())?;
    }
    let period_us = (period_s * 1e6).round() as u32;
    sdo.download(t, node, object::COMMUNICATION_CYCLE_PERIOD, 0, &period_us.to_le_bytes())?;
    // The drive watches the controller's heartbeat (0x1016:1 = producer node << 16 | time in
    // ms); a guarded drive watches the controller by life guarding instead.
    if !guarded {
        let consumer = (controller_node.get() as u32) << 16 | (opts.controller_heartbeat_timeout.as_millis().min(0xFFFF) as u32);
        sdo.download(t, node, object::HEARTBEAT_CONSUMER_TIME, 1, &consumer.to_le_bytes())?;
    }
    Ok((read_state(sdo, t, node)?, mode_written_ns))
}

fn read_state(sdo: &mut SdoClient, t: &mut dyn Transport, node: NodeId) -> Result<State, StartUpError> {
    let sw = sdo.upload(t, node, object::STATUSWORD, 0)? as u16;
    State::from_statusword(sw).ok_or(StartUpError::Statusword { node: node.get(), statusword: sw })
}

/// How often a wait on a drive (its mode display, a fault reset) asks again.
const POLL: Duration = Duration::from_millis(10);

/// Lets `wait` pass on the bus clock, reading (and dropping) what arrives meanwhile: the start-up
/// has no cyclic traffic to lose.
fn pause(t: &mut dyn Transport, wait: Duration) -> Result<(), TransportError> {
    let deadline = deadline_after(t, wait);
    while !time_left(t, deadline).is_zero() {
        t.recv(time_left(t, deadline))?;
    }
    Ok(())
}

/// Waits for every drive's 0x6061 to show cyclic synchronous torque (a drive may show −1 or its
/// old mode for seconds after 0x6060 is written), asking every `POLL`, each drive up to its
/// mode_switch_timeout from when its mode was written. An error names the node and its SDO timeout.
fn wait_for_modes(sdo: &mut SdoClient, t: &mut dyn Transport, setup: &BusSetup, opts: &RunOptions, written_ns: &[u64; LEGS]) -> Result<(), (NodeId, u64, StartUpError)> {
    let mut shown = [false; LEGS];
    while shown.iter().any(|s| !s) {
        for (leg, drive) in setup.drives.iter().enumerate() {
            if shown[leg] {
                continue;
            }
            sdo.timeout = drive.sdo_timeout.unwrap_or(opts.sdo_timeout);
            let timeout_ms = sdo.timeout.as_millis() as u64;
            let fail = |e: StartUpError| (drive.node, timeout_ms, e);
            let mode = sdo.upload(t, drive.node, object::MODES_OF_OPERATION_DISPLAY, 0).map_err(|e| fail(e.into()))? as u8 as i8;
            shown[leg] = mode == MODE_CYCLIC_SYNC_TORQUE;
            let waited_ns = t.now_ns().saturating_sub(written_ns[leg]);
            if !shown[leg] && waited_ns >= drive.mode_switch_timeout.as_nanos() as u64 {
                return Err(fail(StartUpError::Mode { node: drive.node.get(), mode, waited_ms: waited_ns / 1_000_000 }));
            }
        }
        if shown.iter().any(|s| !s) {
            pause(t, POLL).map_err(|e| (setup.drives[0].node, 0, e.into()))?;
        }
    }
    Ok(())
}

/// Walks every drive to Switched on by SDO (0x6040 written, 0x6041 read back), which acts at
/// once whatever RPDO1's transmission type. A drive in Fault gets a fault reset (a rising edge
/// of bit 7) and `fault_reset_timeout` to leave Fault, `fault_reset_attempts` times; it is
/// refused with its error code 0x603F after that.
fn walk_to_switched_on(t: &mut dyn Transport, setup: &BusSetup, sdo: &mut SdoClient, opts: &RunOptions, heartbeat: Message, states: &mut [State; LEGS]) -> Result<(), StartUpError> {
    let bus = &setup.bus;
    let resets_take = setup.drives.iter().map(|d| d.fault_reset_timeout * d.fault_reset_attempts).max().unwrap_or_default();
    let waited = resets_take + Duration::from_secs(2);
    let deadline = deadline_after(t, waited);
    let mut resets = [0u32; LEGS];
    let mut reset_until: [Option<u64>; LEGS] = [None; LEGS];
    loop {
        if states.iter().all(|s| *s == State::SwitchedOn) {
            return Ok(());
        }
        if time_left(t, deadline).is_zero() {
            let stuck = bus.nodes.iter().zip(states.iter()).filter(|(_, s)| **s != State::SwitchedOn).map(|(n, s)| (n.get(), *s)).collect();
            return Err(StartUpError::NotSwitchedOn { stuck, waited });
        }
        send(t, bus, heartbeat)?;
        let mut waiting = false;
        for (leg, &node) in bus.nodes.iter().enumerate() {
            let drive = &setup.drives[leg];
            sdo.timeout = drive.sdo_timeout.unwrap_or(opts.sdo_timeout);
            let cw = match states[leg] {
                State::SwitchedOn => continue,
                State::OperationEnabled => command::DISABLE_OPERATION,
                State::Fault => {
                    if reset_until[leg].is_some_and(|until| t.now_ns() < until) {
                        waiting = true;
                        states[leg] = read_state(sdo, t, node)?;
                        continue;
                    }
                    if resets[leg] == drive.fault_reset_attempts {
                        let error_code = sdo.upload(t, node, object::ERROR_CODE, 0).ok().map(|c| c as u16);
                        return Err(StartUpError::FaultPersists { node: node.get(), attempts: resets[leg], timeout_ms: drive.fault_reset_timeout.as_millis() as u64, error_code });
                    }
                    // A rising edge of bit 7: low first, whatever the drive last had.
                    sdo.download(t, node, object::CONTROLWORD, 0, &command::DISABLE_VOLTAGE.to_le_bytes())?;
                    resets[leg] += 1;
                    reset_until[leg] = Some(deadline_after(t, drive.fault_reset_timeout));
                    waiting = true;
                    command::FAULT_RESET
                }
                // The drive moves by itself (power-up, fault reaction): wait for it.
                State::NotReadyToSwitchOn | State::FaultReactionActive => {
                    waiting = true;
                    states[leg] = read_state(sdo, t, node)?;
                    continue;
                }
                s => s.command_towards_operation().unwrap_or(command::DISABLE_VOLTAGE),
            };
            sdo.download(t, node, object::CONTROLWORD, 0, &cw.to_le_bytes())?;
            states[leg] = read_state(sdo, t, node)?;
        }
        if waiting {
            pause(t, POLL)?;
        }
    }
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
