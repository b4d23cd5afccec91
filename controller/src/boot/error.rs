//! Why the drives could not be started: each error names the node, the object and the bus-file
//! field that is the remedy.

use std::time::Duration;

use bridge::canopen::MappedObject;
use bridge::cia402::State;
use bridge::sdo_client::SdoError;
use bridge::transport::TransportError;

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
    #[error("node {node}: no heartbeat producer (0x1017 absent, abort 0x06020000): the drive supports node guarding only; set supervision = \"guarding\" for node {node} in the bus file")]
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

/// Why a step's own machine (a PDO's, the identification) ends without going on: an SDO error
/// (which the drive's machine words with the node's `sdo_timeout_ms`) or a refusal.
#[derive(Debug)]
pub enum StepFailure {
    Sdo(SdoError),
    Refused(StartUpError),
}

fn list(nodes: &[u8]) -> String {
    nodes.iter().map(|n| n.to_string()).collect::<Vec<_>>().join(", ")
}

/// An SDO timeout, with its remedy: the node's `sdo_timeout_ms` (other errors as they are).
pub(crate) fn late_answer(e: SdoError, node: u8, timeout_ms: u64) -> StartUpError {
    match e {
        source @ SdoError::Timeout { .. } => StartUpError::SdoTimeout { source, node, timeout_ms },
        e => StartUpError::Sdo(e),
    }
}
