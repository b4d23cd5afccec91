//! CANopen (CiA 301) framing and the CiA 402 objects the bridge uses, for six drives.
//!
//! COB-IDs (11-bit): NMT 0x000, SYNC 0x080, EMCY 0x080+n, TPDO1 0x180+n, TPDO2 0x280+n,
//! RPDO1 0x200+n, SDO server→client 0x580+n, client→server 0x600+n, heartbeat 0x700+n.
//! The PDO mapping is one table (`PdoMapping`); every PDO encoder and decoder uses it.

use hexapod_model::ConfigError;
use crate::frame::Frame;

// COB-ID bases, from the one frame table (`cob`).
pub const NMT_ID: u16 = crate::cob::NMT.base;
pub const SYNC_ID: u16 = crate::cob::SYNC.base;
pub const EMCY_BASE: u16 = crate::cob::EMCY.base;
pub const TPDO1_BASE: u16 = crate::cob::TPDO1.base;
pub const RPDO1_BASE: u16 = crate::cob::RPDO1.base;
pub const TPDO2_BASE: u16 = crate::cob::TPDO2.base;
pub const SDO_TX_BASE: u16 = crate::cob::SDO_RESPONSE.base;
pub const SDO_RX_BASE: u16 = crate::cob::SDO_REQUEST.base;
pub const HEARTBEAT_BASE: u16 = crate::cob::HEARTBEAT.base;

/// CiA 402 / CiA 301 object indices used by the bridge.
pub mod object {
    pub const DEVICE_TYPE: u16 = 0x1000;
    pub const ERROR_REGISTER: u16 = 0x1001;
    /// Communication cycle period (µs): the SYNC interval, which the lockstep emulator steps by.
    pub const COMMUNICATION_CYCLE_PERIOD: u16 = 0x1006;
    /// Synchronous window length (µs).
    pub const SYNC_WINDOW: u16 = 0x1007;
    /// Synchronous counter overflow value: 0 = SYNC without a counter.
    pub const SYNC_COUNTER_OVERFLOW: u16 = 0x1019;
    /// VISIBLE_STRING objects a drive names itself by (read by segmented upload).
    pub const DEVICE_NAME: u16 = 0x1008;
    pub const HARDWARE_VERSION: u16 = 0x1009;
    pub const SOFTWARE_VERSION: u16 = 0x100A;
    pub const HEARTBEAT_CONSUMER_TIME: u16 = 0x1016;
    pub const HEARTBEAT_PRODUCER_TIME: u16 = 0x1017;
    pub const IDENTITY: u16 = 0x1018;
    pub const RPDO1_COMMUNICATION: u16 = 0x1400;
    pub const RPDO1_MAPPING: u16 = 0x1600;
    pub const TPDO1_COMMUNICATION: u16 = 0x1800;
    pub const TPDO2_COMMUNICATION: u16 = 0x1801;
    pub const TPDO1_MAPPING: u16 = 0x1A00;
    pub const TPDO2_MAPPING: u16 = 0x1A01;
    pub const CONTROLWORD: u16 = 0x6040;
    pub const STATUSWORD: u16 = 0x6041;
    pub const MODES_OF_OPERATION: u16 = 0x6060;
    pub const MODES_OF_OPERATION_DISPLAY: u16 = 0x6061;
    pub const POSITION_ACTUAL_VALUE: u16 = 0x6064;
    pub const VELOCITY_ACTUAL_VALUE: u16 = 0x606C;
    pub const TARGET_TORQUE: u16 = 0x6071;
    pub const MAX_TORQUE: u16 = 0x6072;
    pub const MOTOR_RATED_TORQUE: u16 = 0x6076;
    /// CiA 402 quick stop option code: what a quick stop ends in (0–4 Switch on disabled, 5–8 Quick stop active).
    pub const QUICK_STOP_OPTION_CODE: u16 = 0x605A;
    /// CiA 402 abort connection option code: what the drive does when its connection is lost
    /// (SYNC or RPDO timeout, heartbeat, guarding): 0 nothing, 1 fault, 2 disable voltage, 3 quick stop.
    pub const ABORT_CONNECTION_OPTION_CODE: u16 = 0x6007;
    /// CiA 402 fault reaction option code: how the drive stops on a fault (0 disable the drive
    /// function, 1 slow down ramp, 2 quick stop ramp).
    pub const FAULT_REACTION_OPTION_CODE: u16 = 0x605E;
    /// RPDO communication parameter sub-index 5: the event timer, on a receive PDO the deadline
    /// monitoring time (ms, 0: none), after which its data is stale.
    pub const PDO_EVENT_TIMER: u8 = 5;
    /// CiA 402 error code: the last fault's EMCY code.
    pub const ERROR_CODE: u16 = 0x603F;
    /// CiA 402 supported drive modes (bit 9: cyclic synchronous torque).
    pub const SUPPORTED_DRIVE_MODES: u16 = 0x6502;
    /// Node guarding (CiA 301): the master's guard time (ms) and the life time factor.
    pub const GUARD_TIME: u16 = 0x100C;
    pub const LIFE_TIME_FACTOR: u16 = 0x100D;
}

/// Modes of operation value for cyclic synchronous torque.
pub const MODE_CYCLIC_SYNC_TORQUE: i8 = 10;

pub use crate::cob::{InvalidNodeId, NodeId};

/// NMT commands (CiA 301).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtCommand {
    Start = 0x01,
    Stop = 0x02,
    EnterPreOperational = 0x80,
    ResetNode = 0x81,
    ResetCommunication = 0x82,
}

impl NmtCommand {
    fn from_byte(b: u8) -> Option<NmtCommand> {
        Some(match b {
            0x01 => NmtCommand::Start,
            0x02 => NmtCommand::Stop,
            0x80 => NmtCommand::EnterPreOperational,
            0x81 => NmtCommand::ResetNode,
            0x82 => NmtCommand::ResetCommunication,
            _ => return None,
        })
    }
}

/// NMT states as heartbeats report them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtState {
    BootUp = 0x00,
    Stopped = 0x04,
    Operational = 0x05,
    PreOperational = 0x7F,
}

impl NmtState {
    fn from_byte(b: u8) -> Option<NmtState> {
        Some(match b & 0x7F {
            0x00 => NmtState::BootUp,
            0x04 => NmtState::Stopped,
            0x05 => NmtState::Operational,
            0x7F => NmtState::PreOperational,
            _ => return None,
        })
    }
}

/// One object mapped into a PDO: index, subindex, length in bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MappedObject {
    pub index: u16,
    pub subindex: u8,
    pub bits: u8,
}

impl MappedObject {
    /// The 32-bit mapping entry of the 0x16xx/0x1Axx records.
    pub fn entry(&self) -> u32 {
        (self.index as u32) << 16 | (self.subindex as u32) << 8 | self.bits as u32
    }
    pub fn from_entry(e: u32) -> MappedObject {
        MappedObject { index: (e >> 16) as u16, subindex: (e >> 8) as u8, bits: e as u8 }
    }
}

/// The PDO mapping: the one table the drives and the controller share.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PdoMapping {
    /// RPDO1 (controller → drive, on every cycle).
    pub rpdo1: Vec<MappedObject>,
    /// TPDO1 (drive → controller, sent on every SYNC).
    pub tpdo1: Vec<MappedObject>,
    /// TPDO2 (drive → controller, sent on change).
    pub tpdo2: Vec<MappedObject>,
}

/// Byte offsets of the cyclic values inside the PDOs, resolved once from a mapping.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdoLayout {
    pub rpdo1_len: usize,
    pub controlword_at: usize,
    pub target_torque_at: usize,
    pub tpdo1_len: usize,
    pub position_at: usize,
    pub velocity_at: usize,
    pub tpdo2_len: usize,
    pub statusword_at: usize,
}

impl Default for PdoMapping {
    fn default() -> PdoMapping {
        use object::*;
        let m = |index, bits| MappedObject { index, subindex: 0, bits };
        PdoMapping {
            rpdo1: vec![m(CONTROLWORD, 16), m(TARGET_TORQUE, 16)],
            tpdo1: vec![m(POSITION_ACTUAL_VALUE, 32), m(VELOCITY_ACTUAL_VALUE, 32)],
            tpdo2: vec![m(STATUSWORD, 16)],
        }
    }
}

/// The default mapping as a file (`--mapping FILE` takes one like it).
pub const DEFAULT_MAPPING_TOML: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/../../protocol/default-mapping.toml"));

impl PdoMapping {
    /// What `pdo` carries under this mapping.
    pub fn objects_of(&self, pdo: &crate::cob::PdoKind) -> &[MappedObject] {
        match pdo.frame.function {
            crate::cob::Function::Rpdo1 => &self.rpdo1,
            crate::cob::Function::Tpdo1 => &self.tpdo1,
            _ => &self.tpdo2,
        }
    }

    /// Reads and checks a mapping file; the error names the file, the PDO and the object.
    pub fn from_toml_str(text: &str, file: &str) -> Result<PdoMapping, ConfigError> {
        let m: PdoMapping = ConfigError::parse(text, file)?;
        m.layout().map_err(|e| ConfigError::Invalid { file: file.to_string(), field: e.pdo().to_string(), reason: e.to_string() })?;
        Ok(m)
    }

    /// `None`: the default mapping.
    pub fn load_or_default(path: Option<&std::path::Path>) -> Result<PdoMapping, ConfigError> {
        match path {
            None => Ok(PdoMapping::default()),
            Some(p) => PdoMapping::from_toml_str(&ConfigError::read(p)?, &p.display().to_string()),
        }
    }

    /// Checks the mapping and finds where each cyclic value sits. The error names the PDO.
    pub fn layout(&self) -> Result<PdoLayout, MappingError> {
        fn find(pdo: &'static str, list: &[MappedObject], index: u16, bits: u8) -> Result<(usize, usize), MappingError> {
            let mut offset_bits = 0usize;
            let mut found = None;
            for o in list {
                if o.bits % 8 != 0 || o.bits == 0 {
                    return Err(MappingError::NotWholeBytes { pdo, index: o.index, bits: o.bits });
                }
                if o.index == index {
                    if o.bits != bits {
                        return Err(MappingError::Width { pdo, index, expected: bits, mapped: o.bits });
                    }
                    found = Some(offset_bits / 8);
                }
                offset_bits += o.bits as usize;
            }
            if offset_bits > 64 {
                return Err(MappingError::TooLong { pdo, bytes: offset_bits / 8 });
            }
            let at = found.ok_or(MappingError::NotMapped { pdo, index })?;
            Ok((at, offset_bits / 8))
        }
        use object::*;
        let (controlword_at, rpdo1_len) = find("rpdo1", &self.rpdo1, CONTROLWORD, 16)?;
        let (target_torque_at, _) = find("rpdo1", &self.rpdo1, TARGET_TORQUE, 16)?;
        let (position_at, tpdo1_len) = find("tpdo1", &self.tpdo1, POSITION_ACTUAL_VALUE, 32)?;
        let (velocity_at, _) = find("tpdo1", &self.tpdo1, VELOCITY_ACTUAL_VALUE, 32)?;
        let (statusword_at, tpdo2_len) = find("tpdo2", &self.tpdo2, STATUSWORD, 16)?;
        Ok(PdoLayout { rpdo1_len, controlword_at, target_torque_at, tpdo1_len, position_at, velocity_at, tpdo2_len, statusword_at })
    }
}

/// A decoded CANopen message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Message {
    Nmt { command: NmtCommand, node: Option<NodeId> },
    Sync { counter: Option<u8> },
    Emcy { node: NodeId, code: u16, register: u8, vendor: [u8; 5] },
    /// TPDO1: position actual value and velocity actual value, in increments.
    Feedback { node: NodeId, position: i32, velocity: i32 },
    /// TPDO2: statusword.
    Status { node: NodeId, statusword: u16 },
    /// RPDO1: controlword and target torque (per mille of rated).
    Command { node: NodeId, controlword: u16, target_torque: i16 },
    /// Client → server SDO request (8 bytes).
    SdoRequest { node: NodeId, payload: [u8; 8] },
    /// Server → client SDO response (8 bytes).
    SdoResponse { node: NodeId, payload: [u8; 8] },
    Heartbeat { node: NodeId, state: NmtState },
    /// Node guarding (CiA 301): the master's remote frame on 0x700 + node id (DLC 1).
    GuardRequest { node: NodeId },
    /// A guarded node's answer: its NMT state and the toggle bit (bit 7), which alternates from
    /// 0 with every answer. With the toggle 0 it is the same frame as a heartbeat (decoded as one:
    /// the master knows which of its nodes it guards); with 1 it decodes as this.
    GuardResponse { node: NodeId, state: NmtState, toggle: bool },
    /// LSS (CiA 305), master → slaves on 0x7E5 and slaves → master on 0x7E4 (`crate::lss`
    /// reads the payload).
    LssRequest { payload: [u8; 8] },
    LssResponse { payload: [u8; 8] },
}

/// Why a frame did not decode. Every kind is counted (`DecodeCounters`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("frame {id:#x}: extended ids are not used by this protocol")]
    ExtendedId { id: u32 },
    #[error("frame {id:#x}: remote frames are not used by this protocol")]
    Remote { id: u32 },
    #[error("frame {id:#x}: CAN FD frames are not used by this protocol")]
    Fd { id: u32 },
    #[error("error frame {id:#x}")]
    ErrorFrame { id: u32 },
    #[error("frame {id:#x}: not a CANopen id of this bus")]
    UnknownId { id: u32 },
    #[error("frame {id:#x}: {what} from node {node}, which is not on this bus")]
    UnknownNode { id: u32, node: u8, what: &'static str },
    #[error("frame {id:#x} ({what}): {got} data bytes, expected {expected}")]
    WrongLength { id: u32, what: &'static str, expected: usize, got: usize },
    #[error("frame {id:#x} (NMT): unknown command {command:#04x}")]
    BadNmtCommand { id: u32, command: u8 },
    #[error("frame {id:#x} (heartbeat): unknown state {state:#04x}")]
    BadHeartbeatState { id: u32, state: u8 },
}

impl DecodeError {
    pub const KINDS: usize = 9;
    pub fn kind_index(&self) -> usize {
        match self {
            DecodeError::ExtendedId { .. } => 0,
            DecodeError::Remote { .. } => 1,
            DecodeError::Fd { .. } => 2,
            DecodeError::ErrorFrame { .. } => 3,
            DecodeError::UnknownId { .. } => 4,
            DecodeError::UnknownNode { .. } => 5,
            DecodeError::WrongLength { .. } => 6,
            DecodeError::BadNmtCommand { .. } => 7,
            DecodeError::BadHeartbeatState { .. } => 8,
        }
    }
    pub const KIND_NAMES: [&'static str; DecodeError::KINDS] =
        ["extended_id", "remote", "fd", "error_frame", "unknown_id", "unknown_node", "wrong_length", "bad_nmt_command", "bad_heartbeat_state"];
}

/// Counts of frames dropped by the decoder, per kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeCounters {
    pub by_kind: [u64; DecodeError::KINDS],
}

impl DecodeCounters {
    pub fn count(&mut self, e: &DecodeError) {
        self.by_kind[e.kind_index()] += 1;
    }
    pub fn total(&self) -> u64 {
        self.by_kind.iter().sum()
    }
}


/// What is wrong with a PDO mapping; each names the PDO and the object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum MappingError {
    #[error("{pdo}: object {index:#06x} has {bits} bits; only whole bytes are supported")]
    NotWholeBytes { pdo: &'static str, index: u16, bits: u8 },
    #[error("{pdo}: object {index:#06x} must be {expected} bits, mapped as {mapped}")]
    Width { pdo: &'static str, index: u16, expected: u8, mapped: u8 },
    #[error("{pdo}: {bytes} bytes do not fit a classic CAN frame")]
    TooLong { pdo: &'static str, bytes: usize },
    #[error("{pdo}: object {index:#06x} is not mapped")]
    NotMapped { pdo: &'static str, index: u16 },
}

impl MappingError {
    pub fn pdo(&self) -> &'static str {
        match *self {
            MappingError::NotWholeBytes { pdo, .. } | MappingError::Width { pdo, .. } | MappingError::TooLong { pdo, .. } | MappingError::NotMapped { pdo, .. } => pdo,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum BusConfigError {
    #[error("nodes: at least one drive is needed")]
    NoDrives,
    #[error("nodes: node id {0} appears twice")]
    Repeated(u8),
    #[error(transparent)]
    Mapping(#[from] MappingError),
}

/// The bus's node set and PDO layout: what a decoder needs to know.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusConfig {
    pub nodes: Vec<NodeId>,
    pub layout: PdoLayout,
}

impl BusConfig {
    pub fn new(nodes: Vec<NodeId>, mapping: &PdoMapping) -> Result<BusConfig, BusConfigError> {
        if nodes.is_empty() {
            return Err(BusConfigError::NoDrives);
        }
        for (i, a) in nodes.iter().enumerate() {
            if nodes[..i].contains(a) {
                return Err(BusConfigError::Repeated(a.get()));
            }
        }
        Ok(BusConfig { nodes, layout: mapping.layout()? })
    }

    /// Six drives with node ids 1..6 and the default mapping.
    pub fn default_six() -> BusConfig {
        BusConfig::new((1..=6).map(|n| NodeId::new(n).expect("1..=6 are node ids")).collect(), &PdoMapping::default()).expect("default is valid")
    }

    /// Position of a node in the leg order, if it is on this bus.
    pub fn leg_of(&self, node: NodeId) -> Option<usize> {
        self.nodes.iter().position(|n| *n == node)
    }

    /// Decodes a frame; never panics, whatever the id, length or data.
    pub fn decode(&self, f: &Frame) -> Result<Message, DecodeError> {
        let id = f.id;
        if f.error {
            return Err(DecodeError::ErrorFrame { id });
        }
        if f.extended {
            return Err(DecodeError::ExtendedId { id });
        }
        if f.remote {
            // The one remote frame CANopen still uses: a node guarding request.
            let n = (id & 0x7F) as u8;
            return match NodeId::new(n) {
                Ok(node) if id & 0x780 == HEARTBEAT_BASE as u32 && f.len() == 1 && self.nodes.contains(&node) => Ok(Message::GuardRequest { node }),
                _ => Err(DecodeError::Remote { id }),
            };
        }
        if f.fd {
            return Err(DecodeError::Fd { id });
        }
        let d = f.data();
        let need = |what: &'static str, expected: usize| -> Result<(), DecodeError> {
            if d.len() == expected {
                Ok(())
            } else {
                Err(DecodeError::WrongLength { id, what, expected, got: d.len() })
            }
        };
        if id == NMT_ID as u32 {
            need("NMT", 2)?;
            let command = NmtCommand::from_byte(d[0]).ok_or(DecodeError::BadNmtCommand { id, command: d[0] })?;
            let node = if d[1] == 0 { None } else { Some(NodeId::new(d[1]).map_err(|_| DecodeError::UnknownNode { id, node: d[1], what: "NMT" })?) };
            return Ok(Message::Nmt { command, node });
        }
        if id == crate::lss::MASTER_TO_SLAVE as u32 || id == crate::lss::SLAVE_TO_MASTER as u32 {
            need("LSS", 8)?;
            let mut payload = [0u8; 8];
            payload.copy_from_slice(d);
            return Ok(if id == crate::lss::MASTER_TO_SLAVE as u32 { Message::LssRequest { payload } } else { Message::LssResponse { payload } });
        }
        if id == SYNC_ID as u32 {
            return match d.len() {
                0 => Ok(Message::Sync { counter: None }),
                1 => Ok(Message::Sync { counter: Some(d[0]) }),
                _ => Err(DecodeError::WrongLength { id, what: "SYNC", expected: 0, got: d.len() }),
            };
        }
        let function = (id & 0x780) as u16;
        let n = (id & 0x7F) as u8;
        // The per-node frames of the table (NMT and SYNC were handled above).
        let what = match crate::cob::FRAMES.iter().find(|k| k.base == function && k.function != crate::cob::Function::Nmt && **k != crate::cob::SYNC) {
            Some(kind) => kind.name,
            None => return Err(DecodeError::UnknownId { id }),
        };
        let node = match NodeId::new(n) {
            Ok(node) if self.nodes.contains(&node) => node,
            _ => return Err(DecodeError::UnknownNode { id, node: n, what }),
        };
        let l = &self.layout;
        let u16_at = |at: usize| u16::from_le_bytes([d[at], d[at + 1]]);
        let i32_at = |at: usize| i32::from_le_bytes([d[at], d[at + 1], d[at + 2], d[at + 3]]);
        let eight = |d: &[u8]| {
            let mut p = [0u8; 8];
            p.copy_from_slice(d);
            p
        };
        match function {
            EMCY_BASE => {
                need(what, 8)?;
                Ok(Message::Emcy { node, code: u16_at(0), register: d[2], vendor: [d[3], d[4], d[5], d[6], d[7]] })
            }
            TPDO1_BASE => {
                need(what, l.tpdo1_len)?;
                Ok(Message::Feedback { node, position: i32_at(l.position_at), velocity: i32_at(l.velocity_at) })
            }
            TPDO2_BASE => {
                need(what, l.tpdo2_len)?;
                Ok(Message::Status { node, statusword: u16_at(l.statusword_at) })
            }
            RPDO1_BASE => {
                need(what, l.rpdo1_len)?;
                Ok(Message::Command { node, controlword: u16_at(l.controlword_at), target_torque: u16_at(l.target_torque_at) as i16 })
            }
            SDO_TX_BASE => {
                need(what, 8)?;
                Ok(Message::SdoResponse { node, payload: eight(d) })
            }
            SDO_RX_BASE => {
                need(what, 8)?;
                Ok(Message::SdoRequest { node, payload: eight(d) })
            }
            _ => {
                need(what, 1)?;
                let state = NmtState::from_byte(d[0]).ok_or(DecodeError::BadHeartbeatState { id, state: d[0] })?;
                if d[0] & 0x80 != 0 {
                    Ok(Message::GuardResponse { node, state, toggle: true })
                } else {
                    Ok(Message::Heartbeat { node, state })
                }
            }
        }
    }

    /// Encodes a message; PDOs use the mapping's layout (unmapped bytes are zero).
    pub fn encode(&self, m: &Message) -> Frame {
        let l = &self.layout;
        match *m {
            Message::Nmt { command, node } => Frame::standard(NMT_ID, &[command as u8, node.map_or(0, |n| n.get())]),
            Message::Sync { counter: None } => Frame::standard(SYNC_ID, &[]),
            Message::Sync { counter: Some(c) } => Frame::standard(SYNC_ID, &[c]),
            Message::Emcy { node, code, register, vendor } => {
                let c = code.to_le_bytes();
                Frame::standard(EMCY_BASE + node.get() as u16, &[c[0], c[1], register, vendor[0], vendor[1], vendor[2], vendor[3], vendor[4]])
            }
            Message::Feedback { node, position, velocity } => {
                let mut d = [0u8; 8];
                d[l.position_at..l.position_at + 4].copy_from_slice(&position.to_le_bytes());
                d[l.velocity_at..l.velocity_at + 4].copy_from_slice(&velocity.to_le_bytes());
                Frame::standard(TPDO1_BASE + node.get() as u16, &d[..l.tpdo1_len])
            }
            Message::Status { node, statusword } => {
                let mut d = [0u8; 8];
                d[l.statusword_at..l.statusword_at + 2].copy_from_slice(&statusword.to_le_bytes());
                Frame::standard(TPDO2_BASE + node.get() as u16, &d[..l.tpdo2_len])
            }
            Message::Command { node, controlword, target_torque } => {
                let mut d = [0u8; 8];
                d[l.controlword_at..l.controlword_at + 2].copy_from_slice(&controlword.to_le_bytes());
                d[l.target_torque_at..l.target_torque_at + 2].copy_from_slice(&target_torque.to_le_bytes());
                Frame::standard(RPDO1_BASE + node.get() as u16, &d[..l.rpdo1_len])
            }
            Message::SdoRequest { node, payload } => Frame::standard(SDO_RX_BASE + node.get() as u16, &payload),
            Message::SdoResponse { node, payload } => Frame::standard(SDO_TX_BASE + node.get() as u16, &payload),
            Message::Heartbeat { node, state } => Frame::standard(HEARTBEAT_BASE + node.get() as u16, &[state as u8]),
            Message::GuardRequest { node } => Frame::remote_request((HEARTBEAT_BASE + node.get() as u16) as u32, false, 1).expect("a standard id with DLC 1 is a valid remote frame"),
            Message::LssRequest { payload } => Frame::standard(crate::lss::MASTER_TO_SLAVE, &payload),
            Message::LssResponse { payload } => Frame::standard(crate::lss::SLAVE_TO_MASTER, &payload),
            Message::GuardResponse { node, state, toggle } => Frame::standard(HEARTBEAT_BASE + node.get() as u16, &[state as u8 | (toggle as u8) << 7]),
        }
    }

    /// Human-readable name of a frame for `dump --decode`.
    /// A frame in words (EMCY with its code and error register spelled out).
    pub fn describe(&self, f: &Frame) -> String {
        match self.decode(f) {
            Ok(Message::Emcy { node, code, register, vendor }) => format!(
                "EMCY node {}: {code:#06x} {} (error register {register:#04x}: {}) vendor {vendor:02x?}",
                node.get(),
                crate::emcy::describe_code(code),
                crate::emcy::describe_register(register)
            ),
            Ok(m) => format!("{m:?}"),
            Err(e) => format!("undecoded: {e}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn bus() -> BusConfig {
        BusConfig::default_six()
    }

    #[test]
    fn messages_round_trip_with_the_standard_ids() {
        let b = bus();
        let n3 = NodeId::new(3).unwrap();
        let cases = [
            (Message::Nmt { command: NmtCommand::Start, node: None }, 0x000),
            (Message::Sync { counter: None }, 0x080),
            (Message::Emcy { node: n3, code: 0x8611, register: 0x81, vendor: [1, 2, 3, 4, 5] }, 0x083),
            (Message::Feedback { node: n3, position: -1234567, velocity: 89 }, 0x183),
            (Message::Status { node: n3, statusword: 0x1237 }, 0x283),
            (Message::Command { node: n3, controlword: 0x000F, target_torque: -394 }, 0x203),
            (Message::SdoRequest { node: n3, payload: [0x40, 0x41, 0x60, 0, 0, 0, 0, 0] }, 0x603),
            (Message::SdoResponse { node: n3, payload: [0x4B, 0x41, 0x60, 0, 0x37, 0x12, 0, 0] }, 0x583),
            (Message::Heartbeat { node: n3, state: NmtState::Operational }, 0x703),
            (Message::GuardRequest { node: n3 }, 0x703),
            (Message::LssRequest { payload: [0x51, 0, 0, 0, 0, 0x80, 0, 0] }, 0x7E5),
            (Message::LssResponse { payload: [0x4F, 0, 0, 0, 0, 0, 0, 0] }, 0x7E4),
            (Message::GuardResponse { node: n3, state: NmtState::PreOperational, toggle: true }, 0x703),
        ];
        for (m, id) in cases {
            let f = b.encode(&m);
            assert_eq!(f.id, id, "{m:?}");
            assert_eq!(b.decode(&f).unwrap(), m);
        }
        // Default mapping sizes: RPDO1 4 bytes, TPDO1 8 bytes, TPDO2 2 bytes.
        assert_eq!((b.layout.rpdo1_len, b.layout.tpdo1_len, b.layout.tpdo2_len), (4, 8, 2));
    }

    #[test]
    fn wrong_length_unknown_node_and_foreign_frames_are_typed_errors() {
        let b = bus();
        let short = Frame::new(0x181, &[0, 1, 2]).unwrap();
        assert!(matches!(b.decode(&short), Err(DecodeError::WrongLength { expected: 8, got: 3, .. })));
        let stranger = Frame::new(0x189, &[0; 8]).unwrap();
        assert!(matches!(b.decode(&stranger), Err(DecodeError::UnknownNode { node: 9, .. })));
        assert!(matches!(b.decode(&Frame::new(0x77F, &[0x05]).unwrap()), Err(DecodeError::UnknownNode { node: 127, .. })));
        assert!(matches!(b.decode(&Frame::new(0x7FF, &[]).unwrap()), Err(DecodeError::UnknownId { .. })));
        assert!(matches!(b.decode(&Frame::new(0x100, &[]).unwrap()), Err(DecodeError::UnknownId { .. })));
        assert!(matches!(b.decode(&Frame::build(0x181, true, false, &[0; 8]).unwrap()), Err(DecodeError::ExtendedId { .. })));
        assert!(matches!(b.decode(&Frame::new(0x000, &[0x33, 0]).unwrap()), Err(DecodeError::BadNmtCommand { .. })));
    }

    #[test]
    fn the_shipped_mapping_file_is_the_default_and_bad_files_are_named() {
        assert_eq!(PdoMapping::from_toml_str(DEFAULT_MAPPING_TOML, "default-mapping.toml").unwrap(), PdoMapping::default());
        let e = PdoMapping::from_toml_str(&DEFAULT_MAPPING_TOML.replace("bits = 32", "bits = 24"), "m.toml").unwrap_err().to_string();
        assert!(e.contains("m.toml") && e.contains("tpdo1"), "{e}");
        let e = PdoMapping::from_toml_str(&DEFAULT_MAPPING_TOML.replacen("subindex = 0", "subindex = 0\ncolour = 1", 1), "m.toml").unwrap_err().to_string();
        assert!(e.contains("m.toml") && e.contains("colour"), "{e}");
    }

    #[test]
    fn mapping_must_carry_the_cyclic_objects() {
        let mut m = PdoMapping::default();
        m.tpdo1.retain(|o| o.index != object::VELOCITY_ACTUAL_VALUE);
        assert_eq!(m.layout().unwrap_err(), MappingError::NotMapped { pdo: "tpdo1", index: object::VELOCITY_ACTUAL_VALUE });
        let mut m = PdoMapping::default();
        m.rpdo1[1].bits = 32;
        assert!(m.layout().unwrap_err().to_string().contains("0x6071"));
        // Reordering is allowed and moves the offsets.
        let mut m = PdoMapping::default();
        m.tpdo1.reverse();
        let l = m.layout().unwrap();
        assert_eq!((l.position_at, l.velocity_at), (4, 0));
        assert_eq!(MappedObject::from_entry(0x6064_0020), MappedObject { index: 0x6064, subindex: 0, bits: 32 });
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: crate::fuzz_cases(20_000), ..ProptestConfig::default() })]
        #[test]
        fn decoder_never_panics(id in 0u32..0x2000_0000, extended: bool, remote: bool, fd: bool, data in proptest::collection::vec(any::<u8>(), 0..=64)) {
            let b = bus();
            let len = if fd { crate::frame::FD_LENGTHS.iter().copied().filter(|l| *l <= data.len()).max().unwrap_or(0) } else { data.len().min(8) };
            let id = if extended { id } else { id & 0x7FF };
            if let Ok(mut f) = Frame::build(id, extended, fd, &data[..len]) {
                f.remote = remote && !fd;
                match b.decode(&f) {
                    Ok(m) => prop_assert_eq!(b.decode(&b.encode(&m)).unwrap(), m),
                    // Every rejection's reason is true of the frame.
                    Err(e) => match e {
                        DecodeError::ExtendedId { id } => prop_assert!(f.extended && id == f.id),
                        DecodeError::Remote { .. } => prop_assert!(f.remote && !f.extended && !(f.id & 0x780 == 0x700 && f.len() == 1 && (1..=6).contains(&(f.id & 0x7F)))),
                        DecodeError::Fd { .. } => prop_assert!(f.fd && !f.extended && !f.remote),
                        DecodeError::ErrorFrame { .. } => prop_assert!(f.error),
                        DecodeError::UnknownId { id } => prop_assert_eq!(id, f.id),
                        DecodeError::UnknownNode { node, .. } => {
                            prop_assert_eq!(node as u32, f.id & 0x7F);
                            prop_assert!(!b.nodes.iter().any(|n| n.get() == node));
                        }
                        DecodeError::WrongLength { expected, got, .. } => prop_assert!(got == f.len() && expected != got),
                        DecodeError::BadNmtCommand { command, .. } => prop_assert!(f.id == 0 && f.data().first() == Some(&command)),
                        DecodeError::BadHeartbeatState { state, .. } => prop_assert!(f.id & 0x780 == 0x700 && f.data().first() == Some(&state)),
                    },
                }
            }
        }
    }

    proptest::proptest! {
        #[test]
        fn any_text_is_a_mapping_or_an_error(text in ".*") {
            let _ = PdoMapping::from_toml_str(&text, "fuzz.toml");
        }

        #[test]
        fn the_default_mapping_with_one_value_garbled_is_a_mapping_or_an_error(line in 0usize..60, value in "[-+0-9xa-f.\"\\[\\],]{0,12}") {
            let _ = PdoMapping::from_toml_str(&hexapod_model::config::with_one_value_replaced(DEFAULT_MAPPING_TOML, line, &value), "fuzz.toml");
        }
    }

}
