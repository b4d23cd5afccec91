//! LSS, the layer setting services (CiA 305): how a master finds drives that have no node id (or
//! all the same one, as six identical drives come from the factory) by their identity, and gives
//! each its node id and bit rate. Pure: the frames and the slave's fastscan rule; the emulated
//! drives answer with them, the controller's commissioning asks with them.
//!
//! Every LSS frame is 8 bytes, master → slaves on 0x7E5, slaves → master on 0x7E4; byte 0 is the
//! command specifier.

/// COB-IDs of LSS.
pub const MASTER_TO_SLAVE: u16 = 0x7E5;
pub const SLAVE_TO_MASTER: u16 = 0x7E4;

/// A node id not configured (LSS: the slave answers only LSS until it gets one).
pub const UNCONFIGURED: u8 = 0xFF;

/// Command specifiers.
pub mod cs {
    pub const SWITCH_STATE_GLOBAL: u8 = 0x04;
    pub const CONFIGURE_NODE_ID: u8 = 0x11;
    pub const CONFIGURE_BIT_TIMING: u8 = 0x13;
    pub const ACTIVATE_BIT_TIMING: u8 = 0x15;
    pub const STORE_CONFIGURATION: u8 = 0x17;
    /// Switch state selective: vendor id, product code, revision, serial (0x40..=0x43); the
    /// slave whose identity matched all four answers 0x44.
    pub const SWITCH_STATE_SELECTIVE_VENDOR: u8 = 0x40;
    pub const SWITCH_STATE_SELECTIVE_SERIAL: u8 = 0x43;
    pub const SWITCH_STATE_SELECTIVE_ANSWER: u8 = 0x44;
    pub const IDENTIFY_NON_CONFIGURED: u8 = 0x4C;
    pub const IDENTIFY_SLAVE: u8 = 0x4F;
    pub const NON_CONFIGURED_SLAVE: u8 = 0x50;
    pub const FASTSCAN: u8 = 0x51;
    /// Inquire vendor id, product code, revision, serial (0x5A..=0x5D), node id (0x5E).
    pub const INQUIRE_VENDOR: u8 = 0x5A;
    pub const INQUIRE_SERIAL: u8 = 0x5D;
    pub const INQUIRE_NODE_ID: u8 = 0x5E;
}

/// Fastscan's BitChecked value that restarts the scan (every unconfigured slave answers).
pub const FASTSCAN_RESET: u8 = 0x80;

/// The parts of an LSS address (0x1018:1..=4), in fastscan's order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    Vendor = 0,
    Product = 1,
    Revision = 2,
    Serial = 3,
}

impl Part {
    pub const ALL: [Part; 4] = [Part::Vendor, Part::Product, Part::Revision, Part::Serial];
    pub fn from_index(i: u8) -> Option<Part> {
        Part::ALL.get(i as usize).copied()
    }
    pub fn name(self) -> &'static str {
        ["vendor id", "product code", "revision number", "serial number"][self as usize]
    }
}

/// An LSS address: vendor id, product code, revision, serial (a drive's 0x1018:1..=4).
pub type Address = [u32; 4];

/// What the master asks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// To every slave: waiting (false) or configuration (true).
    SwitchGlobal { configuration: bool },
    /// One part of the address of the slave to switch to configuration; after the serial the
    /// slave whose four parts matched answers.
    SwitchSelective { part: Part, value: u32 },
    ConfigureNodeId { node: u8 },
    /// `table` 0 is CiA 305's: `index` 0 = 1000 kbit/s … 8 = 10 kbit/s.
    ConfigureBitTiming { table: u8, index: u8 },
    ActivateBitTiming { delay_ms: u16 },
    StoreConfiguration,
    Inquire { part: Part },
    InquireNodeId,
    IdentifyNonConfigured,
    Fastscan { id: u32, bit_checked: u8, sub: u8, next: u8 },
}

/// What a slave answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Response {
    SelectiveAnswer,
    /// `error` 0: done; 1: node id out of range (configure node id) or table index not
    /// supported (bit timing) or storing not supported (store); 255: the vendor's `spec`.
    NodeIdConfigured { error: u8, spec: u8 },
    BitTimingConfigured { error: u8, spec: u8 },
    Stored { error: u8, spec: u8 },
    Identity { part: Part, value: u32 },
    NodeId { node: u8 },
    NonConfigured,
    /// A fastscan step matched (or a reset was heard).
    IdentifySlave,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum LssError {
    #[error("LSS frame with command specifier {0:#04x}: not one this implementation knows")]
    UnknownCommand(u8),
    #[error("LSS fastscan: BitChecked {bit_checked} (0..=31 or 0x80), LSSSub {sub}, LSSNext {next} (0..=3)")]
    BadFastscan { bit_checked: u8, sub: u8, next: u8 },
}

fn u32_at(p: &[u8; 8]) -> u32 {
    u32::from_le_bytes([p[1], p[2], p[3], p[4]])
}

fn with_u32(cs: u8, v: u32) -> [u8; 8] {
    let b = v.to_le_bytes();
    [cs, b[0], b[1], b[2], b[3], 0, 0, 0]
}

impl Request {
    pub fn encode(&self) -> [u8; 8] {
        match *self {
            Request::SwitchGlobal { configuration } => [cs::SWITCH_STATE_GLOBAL, configuration as u8, 0, 0, 0, 0, 0, 0],
            Request::SwitchSelective { part, value } => with_u32(cs::SWITCH_STATE_SELECTIVE_VENDOR + part as u8, value),
            Request::ConfigureNodeId { node } => [cs::CONFIGURE_NODE_ID, node, 0, 0, 0, 0, 0, 0],
            Request::ConfigureBitTiming { table, index } => [cs::CONFIGURE_BIT_TIMING, table, index, 0, 0, 0, 0, 0],
            Request::ActivateBitTiming { delay_ms } => {
                let d = delay_ms.to_le_bytes();
                [cs::ACTIVATE_BIT_TIMING, d[0], d[1], 0, 0, 0, 0, 0]
            }
            Request::StoreConfiguration => [cs::STORE_CONFIGURATION, 0, 0, 0, 0, 0, 0, 0],
            Request::Inquire { part } => [cs::INQUIRE_VENDOR + part as u8, 0, 0, 0, 0, 0, 0, 0],
            Request::InquireNodeId => [cs::INQUIRE_NODE_ID, 0, 0, 0, 0, 0, 0, 0],
            Request::IdentifyNonConfigured => [cs::IDENTIFY_NON_CONFIGURED, 0, 0, 0, 0, 0, 0, 0],
            Request::Fastscan { id, bit_checked, sub, next } => {
                let b = id.to_le_bytes();
                [cs::FASTSCAN, b[0], b[1], b[2], b[3], bit_checked, sub, next]
            }
        }
    }

    pub fn decode(p: &[u8; 8]) -> Result<Request, LssError> {
        Ok(match p[0] {
            cs::SWITCH_STATE_GLOBAL => Request::SwitchGlobal { configuration: p[1] == 1 },
            c @ cs::SWITCH_STATE_SELECTIVE_VENDOR..=cs::SWITCH_STATE_SELECTIVE_SERIAL => Request::SwitchSelective { part: Part::from_index(c - cs::SWITCH_STATE_SELECTIVE_VENDOR).expect("0..=3"), value: u32_at(p) },
            cs::CONFIGURE_NODE_ID => Request::ConfigureNodeId { node: p[1] },
            cs::CONFIGURE_BIT_TIMING => Request::ConfigureBitTiming { table: p[1], index: p[2] },
            cs::ACTIVATE_BIT_TIMING => Request::ActivateBitTiming { delay_ms: u16::from_le_bytes([p[1], p[2]]) },
            cs::STORE_CONFIGURATION => Request::StoreConfiguration,
            c @ cs::INQUIRE_VENDOR..=cs::INQUIRE_SERIAL => Request::Inquire { part: Part::from_index(c - cs::INQUIRE_VENDOR).expect("0..=3") },
            cs::INQUIRE_NODE_ID => Request::InquireNodeId,
            cs::IDENTIFY_NON_CONFIGURED => Request::IdentifyNonConfigured,
            cs::FASTSCAN => {
                let (bit_checked, sub, next) = (p[5], p[6], p[7]);
                if !(bit_checked <= 31 || bit_checked == FASTSCAN_RESET) || sub > 3 || next > 3 {
                    return Err(LssError::BadFastscan { bit_checked, sub, next });
                }
                Request::Fastscan { id: u32_at(p), bit_checked, sub, next }
            }
            other => return Err(LssError::UnknownCommand(other)),
        })
    }
}

impl Response {
    pub fn encode(&self) -> [u8; 8] {
        match *self {
            Response::SelectiveAnswer => [cs::SWITCH_STATE_SELECTIVE_ANSWER, 0, 0, 0, 0, 0, 0, 0],
            Response::NodeIdConfigured { error, spec } => [cs::CONFIGURE_NODE_ID, error, spec, 0, 0, 0, 0, 0],
            Response::BitTimingConfigured { error, spec } => [cs::CONFIGURE_BIT_TIMING, error, spec, 0, 0, 0, 0, 0],
            Response::Stored { error, spec } => [cs::STORE_CONFIGURATION, error, spec, 0, 0, 0, 0, 0],
            Response::Identity { part, value } => with_u32(cs::INQUIRE_VENDOR + part as u8, value),
            Response::NodeId { node } => [cs::INQUIRE_NODE_ID, node, 0, 0, 0, 0, 0, 0],
            Response::NonConfigured => [cs::NON_CONFIGURED_SLAVE, 0, 0, 0, 0, 0, 0, 0],
            Response::IdentifySlave => [cs::IDENTIFY_SLAVE, 0, 0, 0, 0, 0, 0, 0],
        }
    }

    pub fn decode(p: &[u8; 8]) -> Result<Response, LssError> {
        Ok(match p[0] {
            cs::SWITCH_STATE_SELECTIVE_ANSWER => Response::SelectiveAnswer,
            cs::CONFIGURE_NODE_ID => Response::NodeIdConfigured { error: p[1], spec: p[2] },
            cs::CONFIGURE_BIT_TIMING => Response::BitTimingConfigured { error: p[1], spec: p[2] },
            cs::STORE_CONFIGURATION => Response::Stored { error: p[1], spec: p[2] },
            c @ cs::INQUIRE_VENDOR..=cs::INQUIRE_SERIAL => Response::Identity { part: Part::from_index(c - cs::INQUIRE_VENDOR).expect("0..=3"), value: u32_at(p) },
            cs::INQUIRE_NODE_ID => Response::NodeId { node: p[1] },
            cs::NON_CONFIGURED_SLAVE => Response::NonConfigured,
            cs::IDENTIFY_SLAVE => Response::IdentifySlave,
            other => return Err(LssError::UnknownCommand(other)),
        })
    }
}

/// CiA 305's bit timing table (table 0): the index of a bit rate.
pub fn bit_timing_index(bitrate: u32) -> Option<u8> {
    BIT_TIMING_TABLE.iter().position(|r| *r == Some(bitrate)).map(|i| i as u8)
}

/// Table 0: index → bit rate (index 5 is reserved, 9 is automatic detection).
pub const BIT_TIMING_TABLE: [Option<u32>; 9] = [Some(1_000_000), Some(800_000), Some(500_000), Some(250_000), Some(125_000), None, Some(50_000), Some(20_000), Some(10_000)];

/// A slave's side of fastscan: where it is in its address (the part the master is scanning).
/// Only a slave without a node id (none configured nor pending) takes part.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FastscanSlave {
    position: u8,
}

/// What a fastscan step means to one slave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FastscanStep {
    /// It answers (identify slave, 0x4F).
    pub answer: bool,
    /// Its whole address matched: it switches to the configuration state.
    pub selected: bool,
}

impl FastscanSlave {
    /// A step of the scan: a reset puts the slave at the vendor id and it answers; otherwise it
    /// answers when the master scans its current part and the bits from `bit_checked` up equal
    /// its own; with `bit_checked` 0 that part is found and the slave moves to `next`, or, when
    /// `next` is before `sub` (the serial was the last part: `next` 0), it is selected. (While
    /// the master scans a part's bits it sends `next` = `sub`, so bit 0 moves nothing.)
    pub fn step(&mut self, address: &Address, id: u32, bit_checked: u8, sub: u8, next: u8) -> FastscanStep {
        let none = FastscanStep { answer: false, selected: false };
        if bit_checked == FASTSCAN_RESET {
            self.position = 0;
            return FastscanStep { answer: true, selected: false };
        }
        if bit_checked > 31 || sub != self.position || sub > 3 {
            return none;
        }
        let mask = u32::MAX << bit_checked;
        if (id ^ address[sub as usize]) & mask != 0 {
            return none;
        }
        if bit_checked == 0 {
            if next < sub {
                self.position = 0;
                return FastscanStep { answer: true, selected: true };
            }
            self.position = next;
        }
        FastscanStep { answer: true, selected: false }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_and_responses_round_trip() {
        let requests = [
            Request::SwitchGlobal { configuration: true },
            Request::SwitchSelective { part: Part::Serial, value: 0x1003 },
            Request::ConfigureNodeId { node: 5 },
            Request::ConfigureBitTiming { table: 0, index: 0 },
            Request::ActivateBitTiming { delay_ms: 100 },
            Request::StoreConfiguration,
            Request::Inquire { part: Part::Product },
            Request::InquireNodeId,
            Request::IdentifyNonConfigured,
            Request::Fastscan { id: 0xDEAD_BEEF, bit_checked: 31, sub: 3, next: 0 },
        ];
        for r in requests {
            assert_eq!(Request::decode(&r.encode()), Ok(r));
        }
        let responses = [
            Response::SelectiveAnswer,
            Response::NodeIdConfigured { error: 1, spec: 0 },
            Response::BitTimingConfigured { error: 0, spec: 0 },
            Response::Stored { error: 0, spec: 0 },
            Response::Identity { part: Part::Vendor, value: 0xE55 },
            Response::NodeId { node: 0xFF },
            Response::NonConfigured,
            Response::IdentifySlave,
        ];
        for r in responses {
            assert_eq!(Response::decode(&r.encode()), Ok(r));
        }
        // CiA 305's bytes, as a master puts them on the wire.
        assert_eq!(Request::Fastscan { id: 0x0102_0304, bit_checked: 0x80, sub: 0, next: 0 }.encode(), [0x51, 4, 3, 2, 1, 0x80, 0, 0]);
        assert_eq!(Request::SwitchSelective { part: Part::Vendor, value: 0xE55 }.encode()[..5], [0x40, 0x55, 0x0E, 0, 0]);
        assert!(Request::decode(&[0x51, 0, 0, 0, 0, 40, 0, 0]).is_err());
        assert!(Request::decode(&[0x99, 0, 0, 0, 0, 0, 0, 0]).is_err());
        assert_eq!(bit_timing_index(1_000_000), Some(0));
        assert_eq!(bit_timing_index(125_000), Some(4));
        assert_eq!(bit_timing_index(100_000), None);
    }

    /// The binary search a master makes, against a set of slaves, finds each slave's address in
    /// 32 steps per part plus one per part to move on: the slaves' rule alone decides.
    #[test]
    fn a_fastscan_against_the_slave_rule_finds_every_address_one_by_one() {
        let addresses: Vec<Address> = (0..6u32).map(|k| [0xE55, 0x6402, 0x1_0000, 0x1001 + k * 0x1111]).collect();
        let mut slaves = vec![FastscanSlave::default(); addresses.len()];
        let mut found_by_scan = Vec::new();
        let mut taken = vec![false; addresses.len()];
        loop {
            let ask = |id: u32, bit: u8, sub: u8, next: u8, slaves: &mut Vec<FastscanSlave>, taken: &mut Vec<bool>| -> bool {
                let mut any = false;
                for (k, s) in slaves.iter_mut().enumerate() {
                    if taken[k] {
                        continue;
                    }
                    let step = s.step(&addresses[k], id, bit, sub, next);
                    any |= step.answer;
                    if step.selected {
                        taken[k] = true;
                    }
                }
                any
            };
            if !ask(0, FASTSCAN_RESET, 0, 0, &mut slaves, &mut taken) {
                break;
            }
            let mut address = [0u32; 4];
            for sub in 0..4u8 {
                let mut id = 0u32;
                for bit in (0..32u8).rev() {
                    // Does a slave have 0 at this bit (the bits above as found)?
                    if !ask(id, bit, sub, sub, &mut slaves, &mut taken) {
                        id |= 1 << bit;
                    }
                }
                let next = if sub == 3 { 0 } else { sub + 1 };
                assert!(ask(id, 0, sub, next, &mut slaves, &mut taken), "part {sub} confirmed");
                address[sub as usize] = id;
            }
            found_by_scan.push(address);
            assert!(found_by_scan.len() <= addresses.len(), "a scan found more slaves than there are");
        }
        let mut expected = addresses.clone();
        expected.sort();
        found_by_scan.sort();
        assert_eq!(found_by_scan, expected);
    }
}
