//! The bus configuration file (`--bus-config FILE`): the drives on the bus, in leg order, with
//! what the controller writes into each at boot (the PDO mapping and transmission types, the
//! heartbeat producer time) and how each counts (per-drive scaling: increments per metre, a
//! linear drive's rated force or a rotary drive's rated torque behind a screw, a polarity), plus
//! the bus's SYNC options. Every field is validated before anything moves; an error names the
//! file, the node and the field. An EDS may be given per node: it must describe every object the
//! boot reads or writes.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;

use crate::canopen::{object, BusConfig, MappedObject, NodeId, PdoMapping};
use crate::scaling::PdoScaling;
use hexapod_model::ConfigError;

/// The emulator's drives as the controller has always expected them (`controller run` without
/// `--bus-config`).
pub const DEFAULT_BUS_TOML: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/../../protocol/bus-default.toml"));
/// The worked example of docs/bus.md: six rotary drives behind 10 mm ball screws, starting from
/// CiA 402's predefined mappings (the python-canopen drives of the tests are exactly these).
pub const ROTARY_BUS_TOML: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/../../protocol/bus-rotary.toml"));

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct BusFile {
    nodes: Vec<u8>,
    bus: SyncFile,
    pdo: PdoFile,
    drive: DriveFile,
    #[serde(default)]
    node: HashMap<String, DriveFile>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct SyncFile {
    sync_counter_overflow: u8,
    sync_window_us: u32,
    /// How long the boot waits for every node's boot-up or first heartbeat (default: the
    /// controller's --boot-timeout).
    boot_timeout_ms: Option<u32>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct PdoFile {
    configure: bool,
    rpdo1: Vec<String>,
    tpdo1: Vec<String>,
    tpdo2: Vec<String>,
    rpdo1_transmission: u8,
    tpdo1_transmission: u8,
    tpdo2_transmission: u8,
}

/// Every field optional: `[drive]` must give them all, a `[node.N]` table any of them.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct DriveFile {
    heartbeat_producer_ms: Option<u16>,
    polarity: Option<i8>,
    increments_per_m: Option<f64>,
    increments_per_m_s: Option<f64>,
    force: Option<ForceFile>,
    eds: Option<PathBuf>,
    sdo_timeout_ms: Option<u32>,
    mode_switch_timeout_ms: Option<u32>,
    fault_reset_attempts: Option<u32>,
    fault_reset_timeout_ms: Option<u32>,
    vendor_id: Option<u32>,
    product_code: Option<u32>,
    revision: Option<u32>,
    supervision: Option<SupervisionFile>,
    guard_time_ms: Option<u16>,
    life_time_factor: Option<u8>,
    /// 0x1018:4, by which `controller commission` finds the drive (per node only).
    serial: Option<u32>,
    /// The RPDO1 event timer 0x1400:05: a command older than this is stale (ms).
    command_timeout_ms: Option<u16>,
    /// 0x6007: what the drive does on a stale command or SYNC, a lost heartbeat or guarding.
    abort_connection: Option<AbortConnection>,
    /// 0x605E: how the drive stops on a fault.
    fault_reaction: Option<FaultReaction>,
}

/// CiA 402 abort connection option code 0x6007.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AbortConnection {
    /// 0: nothing (the last command stays in force).
    None,
    /// 1: fault (then the fault reaction 0x605E).
    Fault,
    /// 2: disable voltage.
    DisableVoltage,
    /// 3: quick stop (as 0x605A says).
    QuickStop,
}

/// CiA 402 fault reaction option code 0x605E.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultReaction {
    /// 0: disable the drive function (the holding brake engages).
    Disable,
    /// 1: slow down ramp.
    SlowDown,
    /// 2: quick stop ramp.
    QuickStop,
}

/// What a drive does with a stale command, as the boot writes it (None: the drive's own value).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StaleCommand {
    pub command_timeout_ms: Option<u16>,
    pub abort_connection: Option<AbortConnection>,
    pub fault_reaction: Option<FaultReaction>,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(rename_all = "lowercase")]
enum SupervisionFile {
    Heartbeat,
    Guarding,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum ForceFile {
    /// A linear drive: 0x6076 is the rated force in N.
    Linear { rated_force_n: f64 },
    /// A rotary drive behind a screw: 0x6076 is the rated torque in mNm.
    Rotary { rated_torque_mnm: f64, increments_per_rev: f64, lead_m: f64, efficiency: f64 },
}

/// One drive as the boot configures and the loop scales it.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveSetup {
    pub node: NodeId,
    pub heartbeat_producer_ms: u16,
    pub scaling: PdoScaling,
    /// What 0x6076 must hold (N for a linear drive, mNm for a rotary one).
    pub rated_object: u32,
    pub force: ForceSetup,
    pub eds: Option<PathBuf>,
    /// How long an SDO answer may take (None: the controller's --sdo-timeout).
    pub sdo_timeout: Option<Duration>,
    /// How long 0x6061 may take to show the mode written to 0x6060.
    pub mode_switch_timeout: Duration,
    /// A drive found in Fault at boot gets this many fault resets, each awaited this long.
    pub fault_reset_attempts: u32,
    pub fault_reset_timeout: Duration,
    /// What 0x1018 must hold (each checked where given).
    pub identity: ExpectedIdentity,
    /// How the controller knows the drive is alive.
    pub supervision: Supervision,
    /// Its serial number 0x1018:4, by which LSS commissioning gives it this node id.
    pub serial: Option<u32>,
    pub stale_command: StaleCommand,
}

/// How the controller watches a drive (CiA 301).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Supervision {
    /// The drive's heartbeat (0x1017), against the controller's heartbeat timeout.
    Heartbeat,
    /// Node guarding: the controller asks (a remote frame on 0x700 + id) every half guard time
    /// and stops when an answer is missing or wrong; the drive stops when no request came
    /// within guard time × life time factor (0x100C × 0x100D).
    Guarding { guard_time: Duration, life_time_factor: u8 },
}

impl Supervision {
    pub fn guard_time(&self) -> Option<Duration> {
        match self {
            Supervision::Heartbeat => None,
            Supervision::Guarding { guard_time, .. } => Some(*guard_time),
        }
    }
}

/// Node guarding defaults: the master asks every 100 ms, the node gives up after three missed.
pub const DEFAULT_GUARD_TIME_MS: u16 = 100;
pub const DEFAULT_LIFE_TIME_FACTOR: u8 = 3;

/// The identity a bus file expects of a drive (0x1018:1–3); None: not checked.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ExpectedIdentity {
    pub vendor_id: Option<u32>,
    pub product_code: Option<u32>,
    pub revision: Option<u32>,
}

/// Defaults of the optional per-drive fields: some drives take 3–6 s to switch modes (reported
/// against ros2_canopen), and a fault reset is tried three times, a second each.
pub const DEFAULT_MODE_SWITCH_TIMEOUT: Duration = Duration::from_millis(6000);
pub const DEFAULT_FAULT_RESET_ATTEMPTS: u32 = 3;
pub const DEFAULT_FAULT_RESET_TIMEOUT: Duration = Duration::from_millis(1000);

impl DriveSetup {
    /// A linear drive like the emulator's: 0.1 µm increments, rated `rated_force_n`, the
    /// default timeouts, no identity checked.
    pub fn linear(node: NodeId, rated_force_n: f64, heartbeat_producer_ms: u16) -> DriveSetup {
        DriveSetup {
            node,
            heartbeat_producer_ms,
            scaling: PdoScaling::new(crate::scaling::DEFAULT_POSITION_M_PER_INCREMENT, rated_force_n),
            rated_object: rated_force_n.round() as u32,
            force: ForceSetup::Linear,
            eds: None,
            sdo_timeout: None,
            mode_switch_timeout: DEFAULT_MODE_SWITCH_TIMEOUT,
            fault_reset_attempts: DEFAULT_FAULT_RESET_ATTEMPTS,
            fault_reset_timeout: DEFAULT_FAULT_RESET_TIMEOUT,
            identity: ExpectedIdentity::default(),
            supervision: Supervision::Heartbeat,
            serial: None,
            stale_command: StaleCommand::default(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ForceSetup {
    Linear,
    Rotary,
}

impl ForceSetup {
    /// What 0x6076 holds, and in which unit.
    pub fn rated_object(self) -> (&'static str, &'static str) {
        match self {
            ForceSetup::Linear => ("force", "N"),
            ForceSetup::Rotary => ("torque", "mNm"),
        }
    }
}

/// Which transmission type each PDO gets (CiA 301: 1 = every SYNC, 255 = event-driven).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Transmission {
    pub rpdo1: u8,
    pub tpdo1: u8,
    pub tpdo2: u8,
}

/// A validated bus configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct BusSetup {
    pub bus: BusConfig,
    pub mapping: PdoMapping,
    /// Write the mapping at boot (false: only check the drives' own).
    pub configure_pdos: bool,
    pub transmission: Transmission,
    /// 0x1019: 0 = SYNC without a counter, else the counter's overflow value (2..=240).
    pub sync_counter_overflow: u8,
    /// 0x1007 (µs, 0 = none).
    pub sync_window_us: u32,
    /// How long the boot waits for the nodes (None: the controller's --boot-timeout).
    pub boot_timeout: Option<Duration>,
    pub drives: Vec<DriveSetup>,
}

fn invalid(file: &str, field: impl Into<String>, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid { file: file.to_string(), field: field.into(), reason: reason.into() }
}

/// `0x6040:0:16`: index (hex), sub-index, length in bits.
fn mapped_object(file: &str, field: &str, text: &str) -> Result<MappedObject, ConfigError> {
    let bad = || invalid(file, field, format!("{text:?} is not INDEX:SUBINDEX:BITS, e.g. \"0x6040:0:16\""));
    let parts: Vec<&str> = text.split(':').collect();
    let [index, sub, bits] = parts.as_slice() else { return Err(bad()) };
    let index = u16::from_str_radix(index.trim_start_matches("0x").trim_start_matches("0X"), 16).map_err(|_| bad())?;
    let subindex = sub.parse::<u8>().map_err(|_| bad())?;
    let bits = bits.parse::<u8>().map_err(|_| bad())?;
    Ok(MappedObject { index, subindex, bits })
}

fn transmission(file: &str, field: &str, v: u8) -> Result<u8, ConfigError> {
    // CiA 301: 0 acyclic synchronous, 1..=240 every n-th SYNC, 254/255 event-driven.
    if v <= 240 || v >= 254 {
        Ok(v)
    } else {
        Err(invalid(file, field, format!("{v} is reserved (0..=240 synchronous, 254 or 255 event-driven)")))
    }
}

impl BusSetup {
    /// The emulator's six drives (the built-in default file).
    pub fn default_six() -> BusSetup {
        BusSetup::from_toml_str(DEFAULT_BUS_TOML, "<built-in protocol/bus-default.toml>").expect("the built-in bus file is valid")
    }

    pub fn load(path: &Path) -> Result<BusSetup, ConfigError> {
        let mut setup = BusSetup::from_toml_str(&ConfigError::read(path)?, &path.display().to_string())?;
        // EDS paths are relative to the bus file.
        let dir = path.parent().unwrap_or(Path::new("."));
        for d in &mut setup.drives {
            if let Some(eds) = &d.eds {
                let eds_path = if eds.is_absolute() { eds.clone() } else { dir.join(eds) };
                check_eds(&path.display().to_string(), d.node, &eds_path, &setup.mapping)?;
                d.eds = Some(eds_path);
            }
        }
        Ok(setup)
    }

    pub fn from_toml_str(text: &str, file: &str) -> Result<BusSetup, ConfigError> {
        let f: BusFile = ConfigError::parse(text, file)?;
        let mut nodes = Vec::new();
        for (leg, &n) in f.nodes.iter().enumerate() {
            let id = NodeId::new(n).map_err(|e| invalid(file, format!("nodes[{leg}]"), e.to_string()))?;
            if nodes.contains(&id) {
                return Err(invalid(file, format!("nodes[{leg}]"), format!("node {n} appears twice")));
            }
            nodes.push(id);
        }
        if nodes.len() != crate::LEGS {
            return Err(invalid(file, "nodes", format!("a 6-SPS platform has six drives, the file lists {}", nodes.len())));
        }
        let objects = |field: &str, list: &[String]| list.iter().enumerate().map(|(k, o)| mapped_object(file, &format!("pdo.{field}[{k}]"), o)).collect::<Result<Vec<_>, _>>();
        let mapping = PdoMapping { rpdo1: objects("rpdo1", &f.pdo.rpdo1)?, tpdo1: objects("tpdo1", &f.pdo.tpdo1)?, tpdo2: objects("tpdo2", &f.pdo.tpdo2)? };
        let bus = BusConfig::new(nodes.clone(), &mapping).map_err(|e| invalid(file, "pdo", e.to_string()))?;
        let transmission = Transmission {
            rpdo1: transmission(file, "pdo.rpdo1_transmission", f.pdo.rpdo1_transmission)?,
            tpdo1: transmission(file, "pdo.tpdo1_transmission", f.pdo.tpdo1_transmission)?,
            tpdo2: transmission(file, "pdo.tpdo2_transmission", f.pdo.tpdo2_transmission)?,
        };
        let overflow = f.bus.sync_counter_overflow;
        if overflow == 1 || overflow > 240 {
            return Err(invalid(file, "bus.sync_counter_overflow", format!("0 (no counter) or 2..=240 (CiA 301 0x1019), got {overflow}")));
        }
        for key in f.node.keys() {
            if !key.parse::<u8>().is_ok_and(|n| f.nodes.contains(&n)) {
                return Err(invalid(file, format!("node.{key}"), format!("{key:?} is not one of the nodes {:?}", f.nodes)));
            }
        }
        if f.drive.serial.is_some() {
            return Err(invalid(file, "drive.serial", "a serial number names one drive: give it in its [node.N]"));
        }
        let mut drives: Vec<DriveSetup> = Vec::new();
        for &node in &nodes {
            let over = f.node.get(&node.get().to_string()).cloned().unwrap_or_default();
            let d = drive(file, node, &f.drive, &over)?;
            if let Some(other) = drives.iter().find(|o| o.serial.is_some() && o.serial == d.serial) {
                return Err(invalid(file, format!("node.{}.serial", node.get()), format!("{:#x} is node {}'s already", d.serial.unwrap_or(0), other.node.get())));
            }
            drives.push(d);
        }
        let boot_timeout = f.bus.boot_timeout_ms.map(|ms| milliseconds(file, "bus.boot_timeout_ms", ms, 1, 600_000)).transpose()?;
        Ok(BusSetup { bus, mapping, configure_pdos: f.pdo.configure, transmission, sync_counter_overflow: overflow, sync_window_us: f.bus.sync_window_us, boot_timeout, drives })
    }

    /// Linear drives like the emulator's on `bus` with `mapping`: 0.1 µm increments, rated
    /// `rated_force_n`, the PDO table's transmission types, configured at boot (what `--nodes`
    /// and `--mapping` describe without a bus file).
    pub fn linear(bus: BusConfig, mapping: PdoMapping, rated_force_n: f64, heartbeat_producer_ms: u16) -> BusSetup {
        let [rpdo1, tpdo1, tpdo2] = crate::cob::PDOS.map(|p| p.transmission_type);
        let drives = bus.nodes.iter().map(|&node| DriveSetup::linear(node, rated_force_n, heartbeat_producer_ms)).collect();
        BusSetup { bus, mapping, configure_pdos: true, transmission: Transmission { rpdo1, tpdo1, tpdo2 }, sync_counter_overflow: 0, sync_window_us: 0, boot_timeout: None, drives }
    }

    /// The drives' scaling in leg order.
    pub fn scaling(&self) -> [PdoScaling; crate::LEGS] {
        std::array::from_fn(|leg| self.drives[leg].scaling)
    }
}

/// One drive: `[drive]` with the node's own table over it.
fn drive(file: &str, node: NodeId, base: &DriveFile, over: &DriveFile) -> Result<DriveSetup, ConfigError> {
    let n = node.get();
    let field = |name: &str| if over_has(over, name) { format!("node.{n}.{name}") } else { format!("drive.{name} (node {n})") };
    let need = |name: &str| invalid(file, format!("drive.{name}"), "required (here or in every [node.N])");
    let heartbeat = over.heartbeat_producer_ms.or(base.heartbeat_producer_ms).ok_or_else(|| need("heartbeat_producer_ms"))?;
    if heartbeat == 0 {
        return Err(invalid(file, field("heartbeat_producer_ms"), "0 would switch the drive's heartbeat off: the controller watches it"));
    }
    let polarity = over.polarity.or(base.polarity).ok_or_else(|| need("polarity"))?;
    if polarity != 1 && polarity != -1 {
        return Err(invalid(file, field("polarity"), format!("1 or -1, got {polarity}")));
    }
    let positive = |name: &str, v: Option<f64>| -> Result<f64, ConfigError> {
        let v = v.ok_or_else(|| need(name))?;
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(invalid(file, field(name), format!("must be a finite number > 0, got {v}")))
        }
    };
    let increments_per_m = positive("increments_per_m", over.increments_per_m.or(base.increments_per_m))?;
    let increments_per_m_s = positive("increments_per_m_s", over.increments_per_m_s.or(base.increments_per_m_s))?;
    let force = over.force.or(base.force).ok_or_else(|| need("force"))?;
    let (rated_force_n, rated_object, kind) = match force {
        ForceFile::Linear { rated_force_n } => {
            let f = positive("force.rated_force_n", Some(rated_force_n))?;
            (f, f.round() as u32, ForceSetup::Linear)
        }
        ForceFile::Rotary { rated_torque_mnm, increments_per_rev, lead_m, efficiency } => {
            let t = positive("force.rated_torque_mnm", Some(rated_torque_mnm))?;
            positive("force.increments_per_rev", Some(increments_per_rev))?;
            let lead = positive("force.lead_m", Some(lead_m))?;
            if !(efficiency > 0.0 && efficiency <= 1.0) {
                return Err(invalid(file, field("force.efficiency"), format!("in (0, 1], got {efficiency}")));
            }
            // The screw's increments per metre must agree with the drive's per revolution.
            let per_m = increments_per_rev / lead;
            if (per_m - increments_per_m).abs() > 1e-6 * per_m {
                return Err(invalid(file, field("increments_per_m"), format!("{increments_per_m} does not match the screw: {increments_per_rev} per revolution / {lead_m} m lead = {per_m}")));
            }
            (2.0 * std::f64::consts::PI * efficiency * t * 1e-3 / lead, t.round() as u32, ForceSetup::Rotary)
        }
    };
    if rated_object == 0 || rated_force_n > 1e7 {
        return Err(invalid(file, field("force"), format!("a rated force of {rated_force_n} N is not a drive's")));
    }
    let scaling = PdoScaling { position_m_per_increment: 1.0 / increments_per_m, velocity_m_s_per_increment: 1.0 / increments_per_m_s, rated_force_n, polarity: polarity as f64 };
    let ms = |name: &str, v: Option<u32>, min: u32, max: u32| v.map(|v| milliseconds(file, &field(name), v, min, max)).transpose();
    let sdo_timeout = ms("sdo_timeout_ms", over.sdo_timeout_ms.or(base.sdo_timeout_ms), 1, 60_000)?;
    let mode_switch_timeout = ms("mode_switch_timeout_ms", over.mode_switch_timeout_ms.or(base.mode_switch_timeout_ms), 0, 600_000)?.unwrap_or(DEFAULT_MODE_SWITCH_TIMEOUT);
    let fault_reset_timeout = ms("fault_reset_timeout_ms", over.fault_reset_timeout_ms.or(base.fault_reset_timeout_ms), 1, 60_000)?.unwrap_or(DEFAULT_FAULT_RESET_TIMEOUT);
    let fault_reset_attempts = over.fault_reset_attempts.or(base.fault_reset_attempts).unwrap_or(DEFAULT_FAULT_RESET_ATTEMPTS);
    if fault_reset_attempts > 10 {
        return Err(invalid(file, field("fault_reset_attempts"), format!("0 (refuse a drive in Fault) to 10, got {fault_reset_attempts}")));
    }
    let identity = ExpectedIdentity { vendor_id: over.vendor_id.or(base.vendor_id), product_code: over.product_code.or(base.product_code), revision: over.revision.or(base.revision) };
    let guard_time_ms = over.guard_time_ms.or(base.guard_time_ms);
    let life_time_factor = over.life_time_factor.or(base.life_time_factor);
    let supervision = match over.supervision.or(base.supervision).unwrap_or(SupervisionFile::Heartbeat) {
        SupervisionFile::Heartbeat => {
            if guard_time_ms.is_some() || life_time_factor.is_some() {
                return Err(invalid(file, field("supervision"), "guard_time_ms and life_time_factor need supervision = \"guarding\""));
            }
            Supervision::Heartbeat
        }
        SupervisionFile::Guarding => {
            let guard = guard_time_ms.unwrap_or(DEFAULT_GUARD_TIME_MS);
            if !(10..=10_000).contains(&guard) {
                return Err(invalid(file, field("guard_time_ms"), format!("10..=10000 ms, got {guard}")));
            }
            let factor = life_time_factor.unwrap_or(DEFAULT_LIFE_TIME_FACTOR);
            if factor < 2 {
                return Err(invalid(file, field("life_time_factor"), format!("at least 2 (the controller asks every half guard time), got {factor}")));
            }
            Supervision::Guarding { guard_time: Duration::from_millis(guard as u64), life_time_factor: factor }
        }
    };
    Ok(DriveSetup {
        node,
        heartbeat_producer_ms: heartbeat,
        scaling,
        rated_object,
        force: kind,
        eds: over.eds.clone().or_else(|| base.eds.clone()),
        sdo_timeout,
        mode_switch_timeout,
        fault_reset_attempts,
        fault_reset_timeout,
        identity,
        supervision,
        serial: over.serial,
        stale_command: StaleCommand {
            command_timeout_ms: match over.command_timeout_ms.or(base.command_timeout_ms) {
                Some(0) => return Err(invalid(file, field("command_timeout_ms"), "1..=65535 ms (leave it out to keep the drive's own)")),
                v => v,
            },
            abort_connection: over.abort_connection.or(base.abort_connection),
            fault_reaction: over.fault_reaction.or(base.fault_reaction),
        },
    })
}

/// A time in ms within `min..=max`.
fn milliseconds(file: &str, field: &str, v: u32, min: u32, max: u32) -> Result<Duration, ConfigError> {
    if (min..=max).contains(&v) {
        Ok(Duration::from_millis(v as u64))
    } else {
        Err(invalid(file, field, format!("{min}..={max} ms, got {v}")))
    }
}

fn over_has(over: &DriveFile, name: &str) -> bool {
    match name.split('.').next().unwrap_or(name) {
        "heartbeat_producer_ms" => over.heartbeat_producer_ms.is_some(),
        "polarity" => over.polarity.is_some(),
        "increments_per_m" => over.increments_per_m.is_some(),
        "increments_per_m_s" => over.increments_per_m_s.is_some(),
        "force" => over.force.is_some(),
        "sdo_timeout_ms" => over.sdo_timeout_ms.is_some(),
        "mode_switch_timeout_ms" => over.mode_switch_timeout_ms.is_some(),
        "fault_reset_attempts" => over.fault_reset_attempts.is_some(),
        "fault_reset_timeout_ms" => over.fault_reset_timeout_ms.is_some(),
        "supervision" => over.supervision.is_some(),
        "guard_time_ms" => over.guard_time_ms.is_some(),
        "life_time_factor" => over.life_time_factor.is_some(),
        "command_timeout_ms" => over.command_timeout_ms.is_some(),
        "abort_connection" => over.abort_connection.is_some(),
        "fault_reaction" => over.fault_reaction.is_some(),
        _ => false,
    }
}

/// The objects the boot reads or writes, each of which the drive's EDS must describe.
pub fn objects_used(mapping: &PdoMapping) -> Vec<u16> {
    use object::*;
    let mut used = vec![
        DEVICE_TYPE, IDENTITY, HEARTBEAT_CONSUMER_TIME, HEARTBEAT_PRODUCER_TIME, COMMUNICATION_CYCLE_PERIOD, RPDO1_COMMUNICATION, RPDO1_MAPPING, TPDO1_COMMUNICATION, TPDO1_MAPPING,
        TPDO2_COMMUNICATION, TPDO2_MAPPING, CONTROLWORD, STATUSWORD, MODES_OF_OPERATION, MODES_OF_OPERATION_DISPLAY, MAX_TORQUE, MOTOR_RATED_TORQUE,
    ];
    used.extend(mapping.rpdo1.iter().chain(&mapping.tpdo1).chain(&mapping.tpdo2).map(|o| o.index));
    used.sort_unstable();
    used.dedup();
    used
}

/// Checks an EDS (INI: one `[XXXX]` section per object) against the objects the boot uses.
fn check_eds(file: &str, node: NodeId, eds: &Path, mapping: &PdoMapping) -> Result<(), ConfigError> {
    let field = format!("node {}: eds {}", node.get(), eds.display());
    let text = std::fs::read_to_string(eds).map_err(|e| invalid(file, &field, format!("cannot read: {e}")))?;
    let sections: Vec<u16> = text
        .lines()
        .filter_map(|l| l.trim().strip_prefix('[')?.strip_suffix(']').map(str::to_string))
        .filter_map(|s| u16::from_str_radix(&s, 16).ok())
        .collect();
    let missing: Vec<String> = objects_used(mapping).into_iter().filter(|o| !sections.contains(o)).map(|o| format!("{o:#06x}")).collect();
    if !missing.is_empty() {
        return Err(invalid(file, field, format!("does not describe {} (the boot reads or writes them)", missing.join(", "))));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_file_is_the_emulators_drives_as_before() {
        let s = BusSetup::default_six();
        assert_eq!(s, BusSetup::linear(BusConfig::default_six(), PdoMapping::default(), 10_000.0, 100));
        assert_eq!(s.bus, BusConfig::default_six());
        assert_eq!(s.mapping, PdoMapping::default());
        let rig = crate::Rig::paper();
        for d in &s.drives {
            assert_eq!(d.scaling, PdoScaling::for_rig(&rig), "node {}", d.node.get());
            assert_eq!((d.rated_object, d.heartbeat_producer_ms, d.force), (10_000, 100, ForceSetup::Linear));
        }
        assert_eq!(s.transmission, Transmission { rpdo1: 255, tpdo1: 1, tpdo2: 255 });
        assert_eq!((s.sync_counter_overflow, s.sync_window_us, s.configure_pdos), (0, 0, true));
    }

    #[test]
    fn the_rotary_example_scales_by_its_screw() {
        let s = BusSetup::from_toml_str(ROTARY_BUS_TOML, "bus-rotary.toml").unwrap();
        let expected = PdoScaling::rotary(131_072.0, 0.01, 2.5, 0.9);
        for d in &s.drives {
            assert!((d.scaling.position_m_per_increment - expected.position_m_per_increment).abs() < 1e-18);
            assert!((d.scaling.rated_force_n - expected.rated_force_n).abs() < 1e-9);
            assert_eq!((d.rated_object, d.force), (2500, ForceSetup::Rotary));
        }
    }

    /// A stale command's limit and the drive's reactions, for every drive and per node.
    #[test]
    fn the_stale_command_settings_are_read_for_every_drive_and_per_node() {
        let text = DEFAULT_BUS_TOML.replacen("heartbeat_producer_ms = 100", "heartbeat_producer_ms = 100\ncommand_timeout_ms = 10\nabort_connection = \"quick-stop\"", 1);
        let s = BusSetup::from_toml_str(&format!("{text}\n[node.3]\nabort_connection = \"fault\"\nfault_reaction = \"slow-down\"\n"), "b.toml").unwrap();
        assert_eq!(s.drives[0].stale_command, StaleCommand { command_timeout_ms: Some(10), abort_connection: Some(AbortConnection::QuickStop), fault_reaction: None });
        assert_eq!(s.drives[2].stale_command, StaleCommand { command_timeout_ms: Some(10), abort_connection: Some(AbortConnection::Fault), fault_reaction: Some(FaultReaction::SlowDown) });
        assert_eq!(BusSetup::default_six().drives[0].stale_command, StaleCommand::default(), "the drive's own values unless the file says");
    }

    #[test]
    fn every_bad_field_is_named_with_its_node() {
        let e = BusSetup::from_toml_str(&format!("{DEFAULT_BUS_TOML}\n[node.2]\nserial = 0x1001\n[node.5]\nserial = 0x1001\n"), "b.toml").unwrap_err().to_string();
        assert!(e.contains("node.5.serial") && e.contains("node 2"), "{e}");
        let e = BusSetup::from_toml_str(&DEFAULT_BUS_TOML.replacen("\n[drive]", "\n[drive]\nserial = 7", 1), "b.toml").unwrap_err().to_string();
        assert!(e.contains("drive.serial"), "{e}");
        let cases: [(&str, &str, &str); 17] = [
            ("heartbeat_producer_ms = 100", "heartbeat_producer_ms = 100\ncommand_timeout_ms = 0", "command_timeout_ms"),
            ("heartbeat_producer_ms = 100", "heartbeat_producer_ms = 100\nabort_connection = \"explode\"", "abort_connection"),
            ("heartbeat_producer_ms = 100", "heartbeat_producer_ms = 100\nguard_time_ms = 100", "supervision"),
            ("heartbeat_producer_ms = 100", "heartbeat_producer_ms = 100\nsupervision = \"guarding\"\nguard_time_ms = 5", "guard_time_ms"),
            ("heartbeat_producer_ms = 100", "heartbeat_producer_ms = 100\nsupervision = \"polling\"", "supervision"),
            ("sync_window_us = 0 ", "sync_window_us = 0\nboot_timeout_ms = 0", "bus.boot_timeout_ms"),
            ("heartbeat_producer_ms = 100", "heartbeat_producer_ms = 100\nsdo_timeout_ms = 0", "drive.sdo_timeout_ms (node 1)"),
            ("heartbeat_producer_ms = 100", "heartbeat_producer_ms = 100\nfault_reset_attempts = 11", "fault_reset_attempts"),
            ("nodes = [1, 2, 3, 4, 5, 6]", "nodes = [1, 2, 3, 4, 5]", "six drives"),
            ("nodes = [1, 2, 3, 4, 5, 6]", "nodes = [1, 2, 3, 4, 5, 5]", "nodes[5]"),
            ("nodes = [1, 2, 3, 4, 5, 6]", "nodes = [1, 2, 3, 4, 5, 0]", "nodes[5]"),
            ("sync_counter_overflow = 0", "sync_counter_overflow = 1", "bus.sync_counter_overflow"),
            ("tpdo1_transmission = 1", "tpdo1_transmission = 250", "pdo.tpdo1_transmission"),
            ("\"0x6064:0:32\"", "\"0x6064:0\"", "pdo.tpdo1[0]"),
            ("heartbeat_producer_ms = 100", "heartbeat_producer_ms = 0", "heartbeat_producer_ms"),
            ("polarity = 1", "polarity = 2", "drive.polarity (node 1)"),
            ("rated_force_n = 10000.0", "rated_force_n = -1.0", "force.rated_force_n"),
        ];
        for (from, to, field) in cases {
            let text = DEFAULT_BUS_TOML.replacen(from, to, 1);
            assert_ne!(text, DEFAULT_BUS_TOML, "{from}");
            let e = BusSetup::from_toml_str(&text, "b.toml").unwrap_err().to_string();
            assert!(e.contains(field) && e.contains("b.toml"), "{to}: {e}");
        }
        // A node's own table, and one for a node that is not on the bus.
        let e = BusSetup::from_toml_str(&format!("{DEFAULT_BUS_TOML}\n[node.4]\npolarity = 3\n"), "b.toml").unwrap_err().to_string();
        assert!(e.contains("node.4.polarity"), "{e}");
        let e = BusSetup::from_toml_str(&format!("{DEFAULT_BUS_TOML}\n[node.9]\npolarity = -1\n"), "b.toml").unwrap_err().to_string();
        assert!(e.contains("node.9"), "{e}");
        let s = BusSetup::from_toml_str(&format!("{DEFAULT_BUS_TOML}\n[node.4]\npolarity = -1\n"), "b.toml").unwrap();
        assert_eq!((s.drives[3].scaling.polarity, s.drives[2].scaling.polarity), (-1.0, 1.0));
        // A screw whose increments do not add up.
        let e = BusSetup::from_toml_str(&ROTARY_BUS_TOML.replacen("increments_per_m = 13107200.0", "increments_per_m = 1e7", 1), "r.toml").unwrap_err().to_string();
        assert!(e.contains("increments_per_m") && e.contains("does not match the screw"), "{e}");
    }

    #[test]
    fn an_eds_must_describe_every_object_the_boot_uses() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().to_path_buf();
        let shipped = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/../../protocol/hexapod-drive.eds"));
        std::fs::write(dir.join("drive.eds"), shipped).unwrap();
        std::fs::write(dir.join("thin.eds"), shipped.replace("[6072]", "[7072]")).unwrap();
        let with = |eds: &str| DEFAULT_BUS_TOML.replacen("\n[drive]", &format!("\n[drive]\neds = \"{eds}\""), 1);
        std::fs::write(dir.join("ok.toml"), with("drive.eds")).unwrap();
        std::fs::write(dir.join("thin.toml"), with("thin.eds")).unwrap();
        assert!(BusSetup::load(&dir.join("ok.toml")).is_ok());
        let e = BusSetup::load(&dir.join("thin.toml")).unwrap_err().to_string();
        assert!(e.contains("node 1") && e.contains("thin.eds") && e.contains("0x6072"), "{e}");
    }

    proptest::proptest! {
        #[test]
        fn any_garbled_value_is_a_setup_or_an_error(line in 0usize..60, value in "[-+0-9.eEinfNa\"\\[\\],x:]{0,14}") {
            let _ = BusSetup::from_toml_str(&hexapod_model::config::with_one_value_replaced(DEFAULT_BUS_TOML, line, &value), "fuzz.toml");
        }
    }
}
