//! The one frame table: every CANopen frame of this protocol, its COB-ID function, its name,
//! who sends it and, for the PDOs, their communication and mapping objects. The decoder, the
//! DBC and EDS files, the drive's dictionary, the bus-load count and fault injection all read
//! their lists of frames from here.

/// A node id, 1..=127: with a frame kind's base it makes the COB-ID.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId(u8);

impl NodeId {
    pub fn new(n: u8) -> Result<NodeId, InvalidNodeId> {
        if (1..=127).contains(&n) {
            Ok(NodeId(n))
        } else {
            Err(InvalidNodeId(n))
        }
    }
    pub fn get(self) -> u8 {
        self.0
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("node id {0} is outside 1..=127")]
pub struct InvalidNodeId(pub u8);

/// The function code of a COB-ID (its top four bits, CiA 301's predefined connection set).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Function {
    Nmt,
    /// SYNC (id 0x080 exactly) and EMCY (0x080 + node) share the function code.
    SyncOrEmcy,
    Tpdo1,
    Rpdo1,
    Tpdo2,
    SdoResponse,
    SdoRequest,
    Heartbeat,
}

/// Who sends a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sender {
    Controller,
    Drive,
}

/// One row of the table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameKind {
    pub function: Function,
    /// COB-ID of node 0 (the node id is added for per-node frames).
    pub base: u16,
    pub name: &'static str,
    pub sender: Sender,
    /// Sent in every control cycle (what the bus-load count adds up).
    pub cyclic: bool,
}

pub const NMT: FrameKind = FrameKind { function: Function::Nmt, base: 0x000, name: "NMT", sender: Sender::Controller, cyclic: false };
pub const SYNC: FrameKind = FrameKind { function: Function::SyncOrEmcy, base: 0x080, name: "SYNC", sender: Sender::Controller, cyclic: true };
pub const EMCY: FrameKind = FrameKind { function: Function::SyncOrEmcy, base: 0x080, name: "EMCY", sender: Sender::Drive, cyclic: false };
pub const TPDO1: FrameKind = FrameKind { function: Function::Tpdo1, base: 0x180, name: "TPDO1", sender: Sender::Drive, cyclic: true };
pub const RPDO1: FrameKind = FrameKind { function: Function::Rpdo1, base: 0x200, name: "RPDO1", sender: Sender::Controller, cyclic: true };
pub const TPDO2: FrameKind = FrameKind { function: Function::Tpdo2, base: 0x280, name: "TPDO2", sender: Sender::Drive, cyclic: false };
pub const SDO_RESPONSE: FrameKind = FrameKind { function: Function::SdoResponse, base: 0x580, name: "SDO response", sender: Sender::Drive, cyclic: false };
pub const SDO_REQUEST: FrameKind = FrameKind { function: Function::SdoRequest, base: 0x600, name: "SDO request", sender: Sender::Controller, cyclic: false };
pub const HEARTBEAT: FrameKind = FrameKind { function: Function::Heartbeat, base: 0x700, name: "heartbeat", sender: Sender::Drive, cyclic: false };

/// Every frame of the protocol.
pub const FRAMES: [FrameKind; 9] = [NMT, SYNC, EMCY, TPDO1, RPDO1, TPDO2, SDO_RESPONSE, SDO_REQUEST, HEARTBEAT];

impl Function {
    /// The function of an 11-bit COB-ID (None for the codes this protocol does not use).
    pub fn of(id: u32) -> Option<Function> {
        let code = (id & 0x780) as u16;
        FRAMES.iter().find(|k| k.base == code).map(|k| k.function)
    }

    /// The function code (COB-ID & 0x780).
    pub fn code(self) -> u16 {
        FRAMES.iter().find(|k| k.function == self).map_or(0, |k| k.base)
    }

    /// Names for `--faults only=…`, and the function each selects.
    pub const FAULT_NAMES: [(&'static str, Function); 7] = [
        ("nmt", Function::Nmt),
        ("sync", Function::SyncOrEmcy),
        ("emcy", Function::SyncOrEmcy),
        ("tpdo", Function::Tpdo1),
        ("rpdo", Function::Rpdo1),
        ("sdo", Function::SdoResponse),
        ("heartbeat", Function::Heartbeat),
    ];
}

impl FrameKind {
    /// The COB-ID of this frame from `node` (SYNC and NMT have no node).
    pub fn cob_id(&self, node: NodeId) -> u16 {
        match self.function {
            Function::Nmt => self.base,
            _ if *self == SYNC => self.base,
            _ => self.base + node.get() as u16,
        }
    }
}

/// A PDO's entry in the drive's dictionary: its frame, communication and mapping objects, its
/// CiA 301 transmission type, and what it carries. TPDO: 1 = sent at every SYNC, 255 = on change.
/// RPDO: 255 = acts on arrival, which is what the controller's timing assumes (the law's forces
/// act from the instant they reach the drive); 0..=240 would hold each command to the next SYNC,
/// one period more of delay.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdoKind {
    pub frame: FrameKind,
    pub communication: u16,
    pub mapping: u16,
    pub transmission_type: u8,
}

/// The three PDOs, in the order of the mapping file.
pub const PDOS: [PdoKind; 3] = [
    PdoKind { frame: RPDO1, communication: 0x1400, mapping: 0x1600, transmission_type: 255 },
    PdoKind { frame: TPDO1, communication: 0x1800, mapping: 0x1A00, transmission_type: 1 },
    PdoKind { frame: TPDO2, communication: 0x1801, mapping: 0x1A01, transmission_type: 255 },
];

#[cfg(test)]
mod tests {
    use super::*;

    /// CiA 301's predefined connection set, as the standard lists it.
    #[test]
    fn the_table_is_the_predefined_connection_set() {
        let n = NodeId::new(5).unwrap();
        let ids: Vec<(&str, u16)> = FRAMES.iter().map(|k| (k.name, k.cob_id(n))).collect();
        assert_eq!(ids, [("NMT", 0x000), ("SYNC", 0x080), ("EMCY", 0x085), ("TPDO1", 0x185), ("RPDO1", 0x205), ("TPDO2", 0x285), ("SDO response", 0x585), ("SDO request", 0x605), ("heartbeat", 0x705)]);
        assert_eq!(Function::of(0x705), Some(Function::Heartbeat));
        assert_eq!(Function::of(0x305), None, "TPDO3 is not used");
        assert_eq!(Function::Tpdo1.code(), 0x180);
        // Communication objects 0x1400 + PDO number − 1 (RPDOs) and 0x1800 + … (TPDOs); mapping + 0x200.
        for p in PDOS {
            assert_eq!(p.mapping, p.communication + 0x200);
        }
    }
}
